# %% [markdown]
# # Planning
#
# > The cross-entropy-method (CEM) model-predictive-control planner: box-bounded action sequences, warm-started from one step to the next, checked against the LQR optimum, a plain reference implementation and its own bounds.

# %%
#| default_exp planning

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import math, numbers, os, statistics, subprocess, sys, time
from dataclasses import dataclass, replace
from typing import Callable
import numpy as np
import torch
from ksrl.checks import is_int, is_real

# %%
import heapq, timeit
import matplotlib.pyplot as plt
import pytest
import scipy.linalg
from scipy import stats
torch.set_num_threads(1)  # small kernels: a second thread gains little and collapses on a loaded machine (see Speed)

# %% [markdown]
# ## Why
#
# The agent (`06_agent`) acts by model-predictive control on the model it sampled from its posterior: at every
# environment step it looks for the action sequence $a_{0:T-1}$ in the box $[\text{low}, \text{high}]^{T}$ that
# maximises the *predicted* return of the next $T$ steps,
#
# $$J(a_{0:T-1}) = \sum_{t=0}^{T-1} r(s_t, a_t, s_{t+1}),\qquad s_{t+1} = f(s_t, a_t),\ s_0 = \text{the current state},$$
#
# executes the first action, observes the real next state and plans again. The planner only sees $J$ as a black box
# that scores a batch of sequences at once; the paper (like MPC-PSRL and PETS before it) maximises it with the
# cross-entropy method.
#
# ## CEM, and the choices made here
#
# CEM keeps a Gaussian with diagonal covariance over the sequence — a mean $\mu\in\mathbb R^{T\times d_a}$ and a variance
# $\sigma^2\in\mathbb R^{T\times d_a}$ — and repeats, at most `iterations` times:
#
# ```text
# sample popsize sequences from N(mu, sigma^2), truncated so that every action lies in [low, high]
# score them with the objective J (higher is better)
# E <- the `elites` best sequences
# mu      <- smoothing * mu      + (1 - smoothing) * mean(E)
# sigma^2 <- smoothing * sigma^2 + (1 - smoothing) * var(E)        (per coordinate, population variance)
# stop early when max(sigma^2 / ((high - low)/4)^2) < min_var
# ```
#
# and then **executes $\mu_0$**, the first action of the final mean. Each choice:
#
# * **Truncation (`sampler="pets"`, the default).** PETS' CEM (Chua et al. 2018), whose sampler the public MPC-PSRL
#   planner reuses, samples $x = \mu + \tilde\sigma z$ with $z\sim N(0,1)$ truncated to $[-2, 2]$ and the variance
#   *constrained* to $\tilde\sigma^2 = \min\big(\sigma^2, \tfrac14\min(\mu-\text{low}, \text{high}-\mu)^2\big)$.
#   Then $|x-\mu| \le 2\tilde\sigma \le \min(\mu-\text{low}, \text{high}-\mu)$, so **every sample is inside the box**, provided
#   that $\mu$ is: it is, since $\mu$ starts at the middle of the box and every update is a convex combination of the
#   old mean and an average of samples inside the box. $z$ is drawn by inverting the CDF,
#   $z = \Phi^{-1}\big(\Phi(-2) + (\Phi(2)-\Phi(-2))\,u\big)$, $u\sim U(0,1)$, which is exactly the truncated normal.
#   The price: near a bound the sampling spread collapses with the distance to it, so a mean that has been pushed
#   against a bound leaves it only slowly (measured below).
# * **Truncation (`sampler="truncnorm"`).** $N(\mu,\sigma^2)$ truncated to $[\text{low}, \text{high}]$, exactly, by the
#   same inverse-CDF construction with $\Phi((\text{low}-\mu)/\sigma)$ and $\Phi((\text{high}-\mu)/\sigma)$ (computed in
#   float64; tails beyond about $8\sigma$, of probability $<10^{-15}$, are cut). The spread does not shrink near a
#   bound. It is there for comparison and for the agent to choose; the paper's planner is the default.
# * **Rounding.** In floating point, $\mu + \tilde\sigma z$ can land one unit in the last place outside the box; a final
#   clamp moves such a sample by that much. The bounds themselves are stored in the planner's dtype **rounded
#   towards the inside** (`low` up, `high` down, to the nearest representable number), so a sample inside the
#   stored bounds is inside the bounds the caller gave, exactly.
# * **Smoothing** ($\alpha$ in PETS): the new mean and variance keep a fraction `smoothing` of the old ones, which
#   damps the jump of the first iterations.
# * **Elites and ties.** The returns are sorted with a *stable* descending sort and the first `elites` taken: among
#   equal returns the sequence sampled first wins; a NaN (or $-\infty$) return ranks last, and they are ranked in the precision
#   the objective returns them in, whatever the planner's dtype. An objective that returns $+\infty$, complex numbers or
#   `None` is an error. One with no finite return at all in an iteration is an error too, unless the caller asks
#   `plan(..., none_finite="keep")`: then that iteration changes nothing (mean, spread and carried elites stay, the next
#   iteration samples afresh), and if no iteration ranked anything the executed action is the warm-start plan's. Either
#   way `last_info["nonfinite"]` counts the step's non-finite returns. The agent plans with "keep" and records the share
#   (a sampled model whose rollouts all overflow is a fact about the model, not a programming error; `06_agent`).
#   (Selecting the elites by looking up
#   each of the largest returns' first occurrence, as `list.index` after `heapq.nlargest` does, picks a repeated
#   return's sequence twice.)
# * **The elites' mean is executed, not the best sample.** The objective is a model's prediction; the single best
#   sample is the one whose predicted return is highest, errors of the prediction included, while the elites' mean
#   averages over the `elites` best. PETS and MPC-PSRL both act with the mean.
# * **Warm start.** After acting, the final mean is shifted by one step, $\mu \leftarrow (\mu_1, \dots, \mu_{T-1},
#   \text{mid})$, so the next planning step starts from the rest of this step's plan; the variance is reset to the
#   initial one, $\big((\text{high}-\text{low})/4\big)^2$ unless `init_std` is given, so that every step explores afresh.
# * **Early stop (`min_var`).** PETS stops when $\max\sigma^2 < \varepsilon = 0.001$ in absolute units. Here `min_var` is a
#   **fraction of $((\text{high}-\text{low})/4)^2$**, per action dimension, so that one value means the same for the
#   cart-pole's $[-1,1]$ and the reacher's $[-20,20]^7$. The test comes after an iteration: at least one runs.
#
# `rollout_return` builds the objective from a one-step model and a reward. The reward of step $t$ is scored on the
# **predicted next state** $s_{t+1}$ (the convention of `03_envs`). The public MPC-PSRL planner scored each step's reward
# on the *current* state $s_t$ instead, which never scores the last predicted state and does score the known $s_0$;
# the LQR check below shows that this changes the optimal first action, and that the test would catch it.

# %% [markdown]
# ## Configuration
#
# The paper's hyperparameter table gives, per environment, the population size, the number of elites and the
# planning horizon; the iteration count (5) and the smoothing (0.1) follow PETS' CEM settings.
#
# | env | popsize | elites | horizon | iterations |
# |---|---|---|---|---|
# | `cartpole` | 500 | 50 | 30 | 5 |
# | `pendulum` | 100 | 5 | 20 | 5 |
# | `reacher` | 400 | 40 | 25 | 5 |
# | `pusher` | 500 | 50 | 25 | 5 |
#
# The paper says the pendulum's horizon is 20; MPC-PSRL's public code used 30. We follow the paper's table.

# %%
#| export

SAMPLERS = ("pets", "truncnorm")
MAX_HORIZON = 1000             # steps; the longest episode of the four tasks is 200
MAX_ITERATIONS = 1000          # planning iterations per step; the paper runs 5
MAX_SAMPLE_ELEMENTS = 2 ** 24  # popsize * horizon * act_dim: 64 MB per float32 tensor, 160x the paper's largest

def check_shared_fields(config):
    """ValueError naming the field for the settings CEM and iCEM share: the four sizes (positive integers), elites <=
    popsize, smoothing in [0, 1), init_std None or finite > 0."""
    for f in ("popsize", "elites", "horizon", "iterations"):
        v = getattr(config, f)
        if not is_int(v) or v < 1:
            raise ValueError(f"`{f}` must be a positive integer, got {v!r}")
    if config.elites > config.popsize:
        raise ValueError(f"`elites` must be <= `popsize` ({config.popsize}), got {config.elites}")
    if not is_real(config.smoothing) or not 0 <= config.smoothing < 1:
        raise ValueError(f"`smoothing` must be a number in [0, 1), got {config.smoothing!r}")
    if config.init_std is not None and not (is_real(config.init_std) and math.isfinite(config.init_std)
                                            and config.init_std > 0):
        raise ValueError(f"`init_std` must be None or a finite number > 0, got {config.init_std!r}")

def check_sizes(config, act_dim: int = 1, max_horizon: int | None = None, prefix: str = ""):
    "ValueError naming the field when a planner config's sizes exceed the documented maxima (or `max_horizon`)."
    if max_horizon is not None and (not is_int(max_horizon) or max_horizon < 1):
        raise ValueError(f"`max_horizon` must be None or a positive integer, got {max_horizon!r}")
    limit = MAX_HORIZON if max_horizon is None else min(MAX_HORIZON, max_horizon)
    why = "the task's episode length" if max_horizon is not None and max_horizon < MAX_HORIZON else "MAX_HORIZON"
    if config.horizon > limit:
        raise ValueError(f"`{prefix}horizon` must be <= {limit} ({why}), got {config.horizon}")
    if config.iterations > MAX_ITERATIONS:
        raise ValueError(f"`{prefix}iterations` must be <= {MAX_ITERATIONS} (MAX_ITERATIONS), got {config.iterations}")
    n = config.popsize * config.horizon * act_dim
    if n > MAX_SAMPLE_ELEMENTS:
        raise ValueError(f"`{prefix}popsize` * `{prefix}horizon` * act_dim = "
                         f"{config.popsize} * {config.horizon} * {act_dim} = {n:,} "
                         f"must be <= {MAX_SAMPLE_ELEMENTS:,} (MAX_SAMPLE_ELEMENTS): one tensor of samples")

@dataclass(frozen=True)
class CEMConfig:
    "Settings of one CEM planning step; validated on construction (ValueError naming the field)."
    popsize: int = 500             # sequences sampled per iteration
    elites: int = 50               # best sequences the mean and variance are refitted to
    horizon: int = 30              # planning horizon T (steps)
    iterations: int = 5            # at most this many CEM iterations per planning step
    smoothing: float = 0.1         # mean <- smoothing*old + (1-smoothing)*elite mean;
                                   # same for the variance (PETS' alpha)
    init_std: float | None = None  # initial std per action dim; None -> (high - low) / 4
    min_var: float = 1e-3          # stop when max var < min_var * ((high-low)/4)^2 (checked after each iteration)
    sampler: str = "pets"          # "pets": 2-std truncation, variance constrained by the bounds; "truncnorm": exact

    def __post_init__(self):
        check_shared_fields(self)
        if not is_real(self.min_var) or not (math.isfinite(self.min_var) and self.min_var >= 0):
            raise ValueError(f"`min_var` must be a finite number >= 0, got {self.min_var!r}")
        if self.sampler not in SAMPLERS: raise ValueError(f"`sampler` must be one of {SAMPLERS}, got {self.sampler!r}")
        check_sizes(self)

CEM_DEFAULTS = {"cartpole": CEMConfig(500, 50, 30, 5), "pendulum": CEMConfig(100, 5, 20, 5),
                "reacher": CEMConfig(400, 40, 25, 5), "pusher": CEMConfig(500, 50, 25, 5)}

# %%
show_doc(CEMConfig)

# %%
from ksrl.envs import ENVS
assert set(CEM_DEFAULTS) == set(ENVS)
assert {k: (c.popsize, c.elites, c.horizon, c.iterations) for k, c in CEM_DEFAULTS.items()} == {
    "cartpole": (500, 50, 30, 5), "pendulum": (100, 5, 20, 5), "reacher": (400, 40, 25, 5), "pusher": (500, 50, 25, 5)}
assert all(c.smoothing == 0.1 and c.init_std is None and c.sampler == "pets" for c in CEM_DEFAULTS.values())
for field, bad in [("popsize", 0), ("popsize", 2.5), ("popsize", True), ("elites", 0), ("horizon", -3), ("iterations", 0)]:
    with pytest.raises(ValueError, match=f"`{field}` must be a positive integer"): CEMConfig(**{field: bad})
with pytest.raises(ValueError, match=r"`elites` must be <= `popsize` \(10\)"): CEMConfig(popsize=10, elites=11)
for bad in (1.0, -0.1, float("nan"), "0.1"):
    with pytest.raises(ValueError, match=r"`smoothing` must be a number in \[0, 1\)"): CEMConfig(smoothing=bad)
for bad in (0, -1.0, float("inf"), "1"):
    with pytest.raises(ValueError, match="`init_std` must be None or a finite number > 0"): CEMConfig(init_std=bad)
for bad in (-1e-3, float("nan"), None):
    with pytest.raises(ValueError, match="`min_var` must be a finite number >= 0"): CEMConfig(min_var=bad)
with pytest.raises(ValueError, match="`sampler` must be one of"): CEMConfig(sampler="gauss")
with pytest.raises(ValueError, match="`elites` must be <= `popsize`"): replace(CEM_DEFAULTS["pendulum"], popsize=4)  # replace re-validates

# %% [markdown]
# ## The planner

# %%
#| export
_PHI2 = 0.5 * math.erfc(-math.sqrt(2))  # Phi(2), the standard normal CDF at 2

def _inward(x: np.ndarray, dtype, device, up: bool) -> torch.Tensor:
    "The float64 bounds `x` in `dtype`, rounded towards the inside of the box: up for `low`, down for `high`."
    x64 = torch.as_tensor(x, dtype=torch.float64)
    t = x64.to(dtype)
    outside = t.double() < x64 if up else t.double() > x64
    t = torch.where(outside, torch.nextafter(t, torch.full_like(t, math.inf if up else -math.inf)), t)
    return t.to(device)

NONE_FINITE = ("raise", "keep")   # what `plan` does when no return of an iteration is finite

def _check_returns(r, n: int, device, none_finite: str = "raise") -> torch.Tensor:
    """The objective's `n` returns as a real tensor in their own precision,
    NaN and -inf as -inf (ranked last); errors say what is wrong."""
    if r is None: raise TypeError(f"`objective` must return {n} returns (a tensor or array), got None")
    if not isinstance(r, torch.Tensor):
        a = np.asarray(r)  # numpy keeps float64 (torch.as_tensor of a list would make float32)
        if a.dtype.kind not in "biufc":
            raise TypeError(f"`objective` must return {n} numbers, got {type(r).__name__} of {a.dtype}")
        r = torch.from_numpy(a)
    if r.shape != (n,):
        raise ValueError(f"`objective` must return one return per sequence, shape ({n},), got shape {tuple(r.shape)}")
    if r.is_complex(): raise TypeError(f"`objective` must return real returns, got {r.dtype}")
    if r.dtype == torch.bool: raise TypeError("`objective` must return numbers, got torch.bool")
    r = r.to(device)
    if not r.is_floating_point(): return r  # integers rank exactly as they are
    if (r == math.inf).any():
        raise ValueError(f"`objective` returned +inf for {int((r == math.inf).sum())} of {n} sequences: "
                         "a return must be finite (NaN or -inf rank last)")
    r = torch.where(torch.isnan(r), -math.inf, r)  # a NaN return ranks last
    if none_finite == "raise" and not torch.isfinite(r).any():
        raise ValueError(f"`objective` returned no finite return: all {n} are NaN or -inf, "
                         "so no sequence can be ranked (`none_finite='keep'` keeps the plan instead)")
    return r

def _nonfinite(r: torch.Tensor) -> int:
    "How many of the checked returns `r` are -inf (NaN became -inf)."
    return int((r == -math.inf).sum()) if r.is_floating_point() else 0

def _bound(name: str, v, act_dim: int) -> np.ndarray:
    "`v` (a number or `act_dim` numbers) as a float64 array of shape (act_dim,); errors name the argument."
    if isinstance(v, torch.Tensor): v = v.detach().cpu()
    try: a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"`{name}` must be a number or {act_dim} numbers, got {v!r}") from None
    if a.ndim > 1 or (a.ndim == 1 and a.shape != (act_dim,)):
        raise ValueError(f"`{name}` must be a number or have shape ({act_dim},), got shape {a.shape}")
    if not np.isfinite(a).all(): raise ValueError(f"`{name}` must be finite, got {a.tolist()}")
    return np.broadcast_to(a, (act_dim,)).copy()


# %%
#| export
class _BoxPlanner:
    """What every planner here shares: its config, the box [low, high]
    rounded inwards, the initial std, the warm-start mean."""
    config_class = None
    def __init__(self, config, act_dim: int, low, high, device="cpu", dtype=torch.float32):
        name = self.config_class.__name__
        if not isinstance(config, self.config_class):
            raise TypeError(f"`config` must be a {name}, got {type(config).__name__}")
        if not is_int(act_dim) or act_dim < 1:
            raise ValueError(f"`act_dim` must be a positive integer, got {act_dim!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"`dtype` must be torch.float32 or torch.float64, got {dtype}")
        check_sizes(config, act_dim)
        lo, hi = _bound("low", low, act_dim), _bound("high", high, act_dim)
        if not (lo < hi).all():
            raise ValueError(f"`low` must be < `high` in every dimension, got low={lo.tolist()}, high={hi.tolist()}")
        self.config, self.act_dim, self.device, self.dtype = config, act_dim, torch.device(device), dtype
        self.low, self.high = _inward(lo, dtype, self.device, up=True), _inward(hi, dtype, self.device, up=False)
        self.mid = ((self.low.double() + self.high.double()) / 2).to(dtype)
        self.scale = (self.high - self.low) / 4  # the default initial std, and the unit of `min_var`
        std = self.scale if config.init_std is None else torch.full_like(self.scale, config.init_std)
        self.init_std = std.expand(config.horizon, act_dim).clone()
        self.last_plan, self.last_info = None, {}
        self.reset()

    def reset(self):
        "Forget the warm start: the mean is the middle of the box at every horizon step."
        self.mean = self.mid.expand(self.config.horizon, self.act_dim).clone()

    @property
    def evaluations_per_step(self) -> int:
        "Sequences the objective scores in one (warm-started, full) planning step: `evaluations_per_step(config)`."
        return evaluations_per_step(self.config)

    def _check_plan_args(self, objective, generator, none_finite="raise"):
        if not callable(objective): raise TypeError(f"`objective` must be callable, got {type(objective).__name__}")
        if not (isinstance(none_finite, str) and none_finite in NONE_FINITE):
            raise ValueError(f"`none_finite` must be one of {NONE_FINITE}, got {none_finite!r}")
        if not isinstance(generator, torch.Generator):
            raise TypeError(f"`generator` must be a torch.Generator, got {type(generator).__name__}")

    def _load_mean(self, d: dict, key: str = "mean", shape=None) -> torch.Tensor:
        "`d[key]` checked: present, of `shape` (default the mean's), finite and inside the box."
        m = torch.as_tensor(d[key]).to(self.device, self.dtype)
        shape = tuple(self.mean.shape) if shape is None else shape
        if tuple(m.shape) != shape: raise ValueError(f"`d['{key}']` must have shape {shape}, got {tuple(m.shape)}")
        if not (torch.isfinite(m).all() and (m >= self.low).all() and (m <= self.high).all()):
            raise ValueError(f"`d['{key}']` must be finite and inside [low, high]")
        return m.clone()

class CEMPlanner(_BoxPlanner):
    "CEM model-predictive control over action sequences in the box [low, high], warm-started from the previous step."
    config_class = CEMConfig
    def __init__(self, config: CEMConfig, act_dim: int, low, high, device="cpu", dtype=torch.float32):
        super().__init__(config, act_dim, low, high, device, dtype)
        self.init_var = self.init_std ** 2

    def _sample(self, mean: torch.Tensor, var: torch.Tensor, g: torch.Generator) -> torch.Tensor:
        "popsize sequences (popsize, horizon, act_dim), every action inside [low, high]."
        c, shape = self.config, (self.config.popsize, *mean.shape)
        if c.sampler == "pets":  # z ~ N(0,1) truncated to [-2, 2], scaled by the std the bounds allow
            u = torch.rand(shape, generator=g, device=self.device, dtype=self.dtype)
            cvar = torch.minimum(torch.minimum(mean - self.low, self.high - mean).square() / 4, var)
            z = torch.special.ndtri((1 - _PHI2) + (2 * _PHI2 - 1) * u).clamp_(-2, 2)
            x = mean + cvar.sqrt() * z
        else:  # N(mean, var) truncated to [low, high], inverse CDF in float64
            u = torch.rand(shape, generator=g, device=self.device, dtype=torch.float64)
            m, s, lo, hi = mean.double(), var.double().sqrt(), self.low.double(), self.high.double()
            fa, fb = torch.special.ndtr((lo - m) / s), torch.special.ndtr((hi - m) / s)
            x = torch.where(s > 0, m + s * torch.special.ndtri(fa + (fb - fa) * u), m).clamp_(lo, hi).to(self.dtype)
        return x.clamp_(self.low, self.high)  # moves a sample only where rounding put it an ulp outside

    def _returns(self, r, none_finite: str = "raise") -> torch.Tensor:
        return _check_returns(r, self.config.popsize, self.device, none_finite)

    def plan(self, objective: Callable, generator: torch.Generator, none_finite: str = "raise") -> torch.Tensor:
        """First action (act_dim,) of the final CEM mean for `objective`
        (actions -> returns, higher is better); then warm-start shift.
        An iteration with no finite return raises, or with `none_finite="keep"` changes nothing."""
        self._check_plan_args(objective, generator, none_finite)
        c, nonfinite, ranked = self.config, 0, None
        with torch.inference_mode():
            mean, var = self.mean.clone(), self.init_var.clone()
            for it in range(1, c.iterations + 1):
                x = self._sample(mean, var, generator)
                r = self._returns(objective(x), none_finite)
                bad = _nonfinite(r)
                nonfinite += bad
                if bad == len(r): continue    # "keep": nothing to rank, so mean and variance stay
                top = torch.sort(r, descending=True, stable=True).indices[:c.elites]  # ties: the earlier sample first
                elites, ranked = x[top], r[top]
                mean = (c.smoothing * mean + (1 - c.smoothing) * elites.mean(0)).clamp_(self.low, self.high)
                var = c.smoothing * var + (1 - c.smoothing) * elites.var(0, unbiased=False)
                if (var / self.scale ** 2).max().item() < c.min_var: break
            info = dict(iterations=it, evaluations=it * c.popsize, nonfinite=nonfinite,
                        best_return=ranked[0].item() if ranked is not None else math.nan,
                        elite_return=ranked.double().mean().item() if ranked is not None else math.nan)
            self.mean = torch.cat([mean[1:], self.mid[None]])  # warm start; the variance restarts from init_var
        self.last_plan, self.last_info = mean.clone(), info   # clones outside inference mode: ordinary tensors
        return mean[0].clamp(self.low, self.high).clone()

    def state_dict(self) -> dict:
        "The warm-start mean (horizon, act_dim), to resume a run."
        return {"mean": self.mean.clone()}

    def load_state_dict(self, d: dict):
        "Restore the warm-start mean saved by `state_dict` (checked: shape, finite, inside the bounds)."
        if not isinstance(d, dict) or "mean" not in d:
            raise ValueError("`d` must be a dict with key 'mean', as state_dict() returns")
        self.mean = self._load_mean(d)


# %%
show_doc(CEMPlanner.plan)


# %% [markdown]
# After `plan`, `last_plan` holds the final mean (the whole planned sequence, before the shift) and `last_info` the
# number of iterations run and the best and mean elite return of the last iteration, for logging.
#
# ## Building the objective: `rollout_return`
#
# `step(s, a)` maps $P$ states $(P, d_s)$ and actions $(P, d_a)$ to next states $(P, d_s)$; the reward is evaluated
# **once**, on all $P\times T$ transitions stacked as $(P, T, \cdot)$ tensors — the batched rewards of `03_envs` take any
# leading axes — which costs one call instead of $T$ (measured below). `batched_reward=False` calls
# `reward(s_t, a_t, s_{t+1})` per step with $(P, \cdot)$ tensors instead, for a reward that only takes those.

# %%
#| export
def rollout_return(step: Callable, reward: Callable, s0, actions, batched_reward: bool = True) -> torch.Tensor:
    "Predicted returns (P,): sum_t reward(s_t, a_t, s_{t+1}) along s_{t+1} = step(s_t, a_t), for actions (P, T, d_a)."
    actions = torch.as_tensor(actions)
    if actions.ndim != 3: raise ValueError(f"`actions` must have shape (P, T, d_a), got {tuple(actions.shape)}")
    P, T, _ = actions.shape
    s = torch.as_tensor(s0, device=actions.device, dtype=actions.dtype)
    if s.ndim == 1: s = s.expand(P, -1)
    elif s.ndim != 2 or s.shape[0] != P:
        raise ValueError(f"`s0` must have shape (d_s,) or ({P}, d_s), got {tuple(s.shape)}")
    states, total = [s], actions.new_zeros(P)
    for t in range(T):
        a = actions[:, t]
        s2 = step(s, a)
        if s2.shape != s.shape:
            raise ValueError(f"`step` must return next states of shape {tuple(s.shape)}, got {tuple(s2.shape)}")
        if not batched_reward:
            r = reward(s, a, s2)  # scored on the predicted next state s2
            if r.shape != (P,): raise ValueError(f"`reward` must return shape ({P},), got {tuple(r.shape)}")
            total = total + r
        states.append(s2)
        s = s2
    if not batched_reward: return total
    S = torch.stack(states, 1)  # (P, T + 1, d_s): s_0 .. s_T
    r = reward(S[:, :-1], actions, S[:, 1:])
    if r.shape != (P, T):
        raise ValueError(f"`reward` must return shape ({P}, {T}) on (P, T, d) inputs, got {tuple(r.shape)} "
                         "(batched_reward=False calls it per step on (P, d) inputs)")
    return r.sum(1)


# %% [markdown]
# ### Check: the reward is scored on the next state
#
# With $s' = s + a$ from $s_0 = 0$ and $r(s, a, s') = -{s'}^2$, the sequence $(a_0, a_1) = (1, 2)$ visits $s_1 = 1$, $s_2 = 3$ and
# returns $-(1 + 9) = -10$; scored on the current state it would be $-(0 + 1) = -1$. Both reward modes must agree, and
# `reward_fn`'s rewards from `03_envs` must work in the batched mode:

# %%
step_add = lambda s, a: s + a
neg_sq = lambda s, a, s2: -(s2 ** 2).sum(-1)
U = torch.tensor([[[1.0], [2.0]], [[0.0], [-1.0]]])
for batched in (True, False):
    np.testing.assert_array_equal(rollout_return(step_add, neg_sq, torch.zeros(1), U, batched_reward=batched), [-10.0, -1.0])
from ksrl.envs import reward_fn
s0, U = torch.tensor([0.0, 0.0, 0.1, 0.0]), torch.rand(7, 5, 1, generator=torch.Generator().manual_seed(0)) * 2 - 1
toy_step = lambda s, a: s + 0.1 * a  # the one action moves every state component
for name in ("cartpole", "pendulum"):
    s_init = s0 if name == "cartpole" else s0[:3]
    torch.testing.assert_close(rollout_return(toy_step, reward_fn(name, planning=True), s_init, U),
                               rollout_return(toy_step, reward_fn(name, planning=True), s_init, U, batched_reward=False))
with pytest.raises(ValueError, match=r"`actions` must have shape \(P, T, d_a\)"): rollout_return(step_add, neg_sq, torch.zeros(1), torch.zeros(2, 3))
with pytest.raises(ValueError, match=r"`s0` must have shape \(d_s,\) or \(2, d_s\)"): rollout_return(step_add, neg_sq, torch.zeros(3, 1), U[:2])
with pytest.raises(ValueError, match=r"`step` must return next states of shape \(2, 1\)"):
    rollout_return(lambda s, a: s[:, :0], neg_sq, torch.zeros(1), torch.zeros(2, 3, 1))
with pytest.raises(ValueError, match=r"`reward` must return shape \(2, 3\)"):
    rollout_return(step_add, lambda s, a, s2: s2, torch.zeros(1), torch.zeros(2, 3, 1))
with pytest.raises(ValueError, match=r"`reward` must return shape \(2,\)"):
    rollout_return(step_add, lambda s, a, s2: s2, torch.zeros(1), torch.zeros(2, 3, 1), batched_reward=False)

# %% [markdown]
# The cost of the two modes for the pendulum's reward at its planning size, popsize 100 and horizon 20 (the same
# values; per planning iteration, one thread), against one forward pass of the pendulum's network of 2×200 units on
# 100 rows — the batched call is what makes the small-network case meet its overhead target (see Speed):

# %%
rew = reward_fn("pendulum")
S, Ar = torch.randn(100, 21, 3), torch.randn(100, 20, 1)
per_step = lambda: sum(rew(S[:, t], Ar[:, t], S[:, t + 1]) for t in range(20))
batched = lambda: rew(S[:, :-1], Ar, S[:, 1:]).sum(1)
net = torch.nn.Sequential(torch.nn.Linear(4, 200), torch.nn.SiLU(), torch.nn.Linear(200, 200), torch.nn.SiLU(), torch.nn.Linear(200, 3))
x_in = torch.randn(100, 4)
torch.testing.assert_close(per_step(), batched())
with torch.inference_mode():
    t_step, t_batch, t_net = (min(timeit.repeat(f, number=20, repeat=3)) / 20 for f in (per_step, batched, lambda: net(x_in)))
print(f"reward per iteration: {1e6 * t_step:.0f} µs called per step, {1e6 * t_batch:.0f} µs batched; "
      f"one forward pass {1e6 * t_net:.0f} µs (20 per iteration)")


# %% [markdown]
# ## Check: the same algorithm written plainly
#
# A reference written from the pseudo-code above in numpy/scipy, in float64: `scipy.stats.truncnorm` for the
# truncated normals, `np.argsort(kind="stable")` for the elites, its own shift. It draws the same uniforms from the
# same generator (`torch.rand`, in the same order), so with a float64 planner the two must give the same actions —
# over several planning steps (warm start and variance reset included), with both samplers, a smoothing that is not
# the default, an objective whose optimum is partly outside the box, and a fixed `init_std`.

# %%
def reference_cem(cfg, low, high, objective, seed, steps):
    "PETS-style CEM read literally (numpy float64), on the same uniforms as the planner; returns the actions it executes."
    g, T, d = torch.Generator().manual_seed(seed), cfg.horizon, len(low)
    low, high = np.asarray(low, float), np.asarray(high, float)
    init_var = np.tile(((high - low) / 4 if cfg.init_std is None else np.full(d, cfg.init_std)) ** 2, (T, 1))
    mean, acts = np.tile((low + high) / 2, (T, 1)), []
    for _ in range(steps):
        var = init_var.copy()
        for _ in range(cfg.iterations):
            u = torch.rand((cfg.popsize, T, d), generator=g, dtype=torch.float64).numpy()
            if cfg.sampler == "pets":
                cvar = np.minimum(np.minimum(mean - low, high - mean) ** 2 / 4, var)
                x = mean + np.sqrt(cvar) * stats.truncnorm(-2, 2).ppf(u)
            else:
                sd = np.sqrt(var)
                x = stats.truncnorm((low - mean) / sd, (high - mean) / sd, loc=mean, scale=sd).ppf(u)
            r = objective(torch.from_numpy(x)).numpy()
            elites = x[np.argsort(-r, kind="stable")[:cfg.elites]]
            mean = cfg.smoothing * mean + (1 - cfg.smoothing) * elites.mean(0)
            var = cfg.smoothing * var + (1 - cfg.smoothing) * elites.var(0)
            if (var / ((high - low) / 4) ** 2).max() < cfg.min_var: break
        acts.append(mean[0].copy())
        mean = np.concatenate([mean[1:], ((low + high) / 2)[None]])
    return np.array(acts)

target = torch.tensor([[1.6, -0.3], [0.2, 0.9], [-1.4, 0.0], [0.5, 0.5]], dtype=torch.float64)
bumpy = lambda U: -((U - target) ** 2).sum((1, 2)) + 0.3 * torch.sin(5 * U).sum((1, 2))
for cfg in [CEMConfig(60, 6, 4, 4, smoothing=0.25), CEMConfig(60, 6, 4, 4, sampler="truncnorm"),
            CEMConfig(40, 8, 4, 3, init_std=0.3, min_var=0.0)]:
    pl, g = CEMPlanner(cfg, 2, [-1.0, -0.5], [1.0, 1.0], dtype=torch.float64), torch.Generator().manual_seed(7)
    ours = np.array([pl.plan(bumpy, g).numpy() for _ in range(5)])
    ref = reference_cem(cfg, [-1.0, -0.5], [1.0, 1.0], bumpy, 7, 5)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9)
    print(f"{cfg.sampler:9} smoothing={cfg.smoothing} init_std={cfg.init_std}: 5 actions equal to the reference, "
          f"max |diff| {np.abs(ours - ref).max():.1e}")

# %% [markdown]
# ## Check: the executed action is the elites' mean, not the best sample
#
# One iteration, horizon 1, on a return with two equal peaks at $a=\pm0.6$: the elites split between the peaks, so
# their mean lies near 0 while the best sample lies near a peak. With `smoothing` $=0.3$ the executed action must be
# $0.3\cdot\text{mid} + 0.7\cdot$(mean of the 10 best recorded samples), and `last_plan` must
# agree with it. A constant objective shows how ties go: the elites are the first samples drawn, each once.

# %%
seen = []
def two_peaks(U):
    seen.append(U.clone()); return -torch.minimum((U - 0.6).abs(), (U + 0.6).abs()).sum((1, 2))
pl = CEMPlanner(CEMConfig(200, 10, 1, 1, smoothing=0.3), 1, -1.0, 1.0)
act = pl.plan(two_peaks, torch.Generator().manual_seed(0))
x, r = seen[0][:, 0, 0], two_peaks(seen[0])
elite_mean = x[torch.argsort(r, descending=True, stable=True)[:10]].mean()
best = x[r.argmax()]
torch.testing.assert_close(act, (0.3 * 0.0 + 0.7 * elite_mean).reshape(1))
torch.testing.assert_close(pl.last_plan[0], act)
print(f"executed {act.item():+.4f} = 0.7 x elite mean {elite_mean.item():+.4f}; best sample {best.item():+.4f}")
assert (best.abs() - 0.6).abs() < 0.02 and (act - best).abs() > 0.3  # the best sample sits on a peak, the action does not

seen.clear()
pl = CEMPlanner(CEMConfig(50, 7, 3, 1, smoothing=0.0), 2, -1.0, 1.0)
act = pl.plan(lambda U: (seen.append(U.clone()), torch.zeros(50))[1], torch.Generator().manual_seed(1))
torch.testing.assert_close(act, seen[0][:7, 0].mean(0))  # all returns tied: the 7 first samples are the elites
returns = [1.0, 3.0, 3.0]  # the list.index-after-heapq.nlargest selection picks the sequence of a repeated return twice
assert list(map(returns.index, heapq.nlargest(2, returns))) == [1, 1]
assert torch.sort(torch.tensor(returns), descending=True, stable=True).indices[:2].tolist() == [1, 2]

# %% [markdown]
# ## Check: warm start, reset, state_dict
#
# After `plan`, the stored mean is the final mean shifted by one step with the middle of the box appended, and the
# next step starts from it; `reset` puts the middle everywhere; `state_dict`/`load_state_dict` carry the warm start to
# a fresh planner, which then plans exactly as the original does.

# %%
cfg = CEMConfig(100, 10, 6, 3)
pl = CEMPlanner(cfg, 2, [-1.0, 0.0], [1.0, 4.0]); g = torch.Generator().manual_seed(3)
mid = torch.tensor([0.0, 2.0])
torch.testing.assert_close(pl.state_dict()["mean"], mid.expand(6, 2))
obj = lambda U: -((U - torch.tensor([0.7, 3.1])) ** 2).sum((1, 2))
a1 = pl.plan(obj, g); plan1 = pl.last_plan
torch.testing.assert_close(a1, plan1[0])
torch.testing.assert_close(pl.state_dict()["mean"], torch.cat([plan1[1:], mid[None]]))
pl2 = CEMPlanner(cfg, 2, [-1.0, 0.0], [1.0, 4.0]); pl2.load_state_dict(pl.state_dict())
g2 = torch.Generator().set_state(g.get_state())
torch.testing.assert_close(pl2.plan(obj, g2), pl.plan(obj, g))  # resumed run = original run
pl.reset(); torch.testing.assert_close(pl.mean, mid.expand(6, 2))
with pytest.raises(ValueError, match=r"`d\['mean'\]` must have shape \(6, 2\)"): pl.load_state_dict({"mean": torch.zeros(5, 2)})
with pytest.raises(ValueError, match=r"`d\['mean'\]` must be finite and inside"): pl.load_state_dict({"mean": torch.full((6, 2), 5.0)})
with pytest.raises(ValueError, match="`d` must be a dict with key 'mean'"): pl.load_state_dict(torch.zeros(6, 2))


# %% [markdown]
# ## Check: determinism
#
# The planner draws all its randomness from the generator it is given: the same seed gives the same actions, bit for
# bit, another seed other actions.

# %%
def actions_for(seed, cfg=CEM_DEFAULTS["pendulum"], steps=3):
    pl, g = CEMPlanner(cfg, 1, -2.0, 2.0), torch.Generator().manual_seed(seed)
    return torch.stack([pl.plan(lambda U: -((U - 1.3) ** 2).sum((1, 2)) + torch.cos(3 * U).sum((1, 2)), g) for _ in range(steps)])
assert torch.equal(actions_for(0), actions_for(0)) and not torch.equal(actions_for(0), actions_for(1))
assert torch.equal(actions_for(5, replace(CEM_DEFAULTS["pendulum"], sampler="truncnorm")),
                   actions_for(5, replace(CEM_DEFAULTS["pendulum"], sampler="truncnorm")))

# %% [markdown]
# ## Check: no action ever leaves the box
#
# Tight bounds — dimension 1 in $[-1, 1]$, dimension 2 in $[0.1, 0.1001]$, neither end representable in float32 — and
# an objective that pushes the mean against the upper bound of both dimensions for 30 planning steps, then against
# the lower bound for 30 more. Every sequence the planner proposes is recorded: all must lie inside the planner's
# float32 bounds and, in float64, inside the bounds as given; so must every executed action.

# %%
low, high = np.array([-1.0, 0.1]), np.array([1.0, 0.1001])
def push_run(sampler, steps=60, flip=30, seed=0):
    "Proposed sequences and executed actions while the objective pushes up for `flip` steps, then down."
    pl, g, seen, sign = CEMPlanner(CEMConfig(100, 10, 8, 5, sampler=sampler), 2, low, high), torch.Generator().manual_seed(seed), [], [1.0]
    def obj(U): seen.append(U.clone()); return sign[0] * U.sum((1, 2))
    acts = []
    for k in range(steps):
        if k == flip: sign[0] = -1.0
        acts.append(pl.plan(obj, g))
    return pl, torch.stack(seen), torch.stack(acts)

near = {}
for sampler in SAMPLERS:
    pl, X, A = push_run(sampler)
    assert pl.low.dtype == torch.float32 and (pl.low.double() >= torch.from_numpy(low)).all() and (pl.high.double() <= torch.from_numpy(high)).all()
    assert (torch.nextafter(pl.high, torch.tensor(np.inf)).double() > torch.from_numpy(high)).all()  # the largest float32 <= high
    for Z in (X, A):
        assert ((Z >= pl.low) & (Z <= pl.high)).all() and ((Z.double() >= torch.from_numpy(low)) & (Z.double() <= torch.from_numpy(high))).all()
    near[sampler] = (1 - A[20:30, 0]).max().item(), (A[50:, 0] + 1).max().item()
    print(f"{sampler:9}: {X.numel() // 2:,} proposed actions, all inside; executed actions of steps 20-29 within "
          f"{near[sampler][0]:.1e} of high, of steps 50-59 within {near[sampler][1]:.1e} of low")
assert max(near["pets"]) < 1e-2 and 1e-2 < min(near["truncnorm"]) and max(near["truncnorm"]) < 0.3

# %% [markdown]
# Both samplers stay inside, but they do not behave alike at a bound. PETS' sampler executes actions within $10^{-2}$ of
# the bound the objective pushes towards; the exact truncated normal stays 0.1 to 0.2 short of it: its spread does not
# shrink near the bound, so the elites — the samples nearest the bound — still average to a point inside.
#
# ### How fast a mean leaves a bound
#
# The same run, read differently: how many planning steps after the flip does the executed action take to cross to
# the other half of the box? With PETS' sampler a mean pressed against a bound can only sample within twice its
# (tiny) distance to the bound, and that distance grows geometrically per iteration; the exact truncated normal keeps
# its spread.

# %%
fig, ax = plt.subplots(figsize=(7, 3))
lag = {}
for sampler in SAMPLERS:
    _, _, A = push_run(sampler)
    lag[sampler] = int(np.argmax(A[30:, 0].numpy() < 0))
    ax.plot(A[:, 0], ".-", label=f"{sampler} (crosses 0 {lag[sampler]} steps after the flip)")
ax.axvline(30, color="k", lw=0.5); ax.set(xlabel="planning step", ylabel="executed action, dim 1", title="objective pushes up, then down from step 30")
ax.legend(); plt.tight_layout(); plt.show()
print(lag)
assert lag["truncnorm"] <= 1 < lag["pets"]

# %% [markdown]
# So each sampler has its cost at a bound: the paper's replans sluggishly — here it keeps executing actions near $+1$
# for several steps after the objective has turned — while the exact one never quite reaches a bound that is optimal.
# The paper's stays the default; `sampler="truncnorm"` is there for the agent to compare.
#
# ## Check: the LQR optimum
#
# A double integrator with $\Delta t = 0.1$: state $x = (\text{position}, \text{velocity})$, control $u$ a force,
#
# $$x_{t+1} = A x_t + B u_t,\qquad A = \begin{pmatrix}1 & \Delta t\\ 0 & 1\end{pmatrix},\quad B = \begin{pmatrix}\Delta t^2/2\\ \Delta t\end{pmatrix},$$
#
# and the objective is minus the quadratic cost scored on the next state, as `rollout_return` scores rewards:
#
# $$\begin{gathered}J(u_{0:T-1}) = -\sum_{t=0}^{T-1}\big(x_{t+1}^\top Q x_{t+1} + u_t^\top R u_t\big),\\ Q = \mathrm{diag}(1, 0.1),\quad R = 0.1,\quad T = 10 .\end{gathered}$$
#
# **Riccati recursion.** Let $V_t(x) = x^\top P_t x$ be the optimal cost still to come from $x$ at step $t$, with $P_T = 0$
# (no terminal cost). Writing $x' = Ax + Bu$ and $S_t = Q + P_{t+1}$,
#
# $$V_t(x) = \min_u\ {x'}^\top S_t\, x' + u^\top R u .$$
#
# The gradient in $u$ vanishes at $u = -K_t x$ with $K_t = (R + B^\top S_t B)^{-1} B^\top S_t A$, and substituting gives
# $P_t = A^\top S_t (A - B K_t)$. The optimal first action is $u_0^\star = -K_0 x_0$.
#
# **Long horizon.** $S_{t-1} = Q + P_t = Q + A^\top S_t A - A^\top S_t B (R + B^\top S_t B)^{-1} B^\top S_t A$ is the standard Riccati
# recursion, so as $T\to\infty$, $S_0$ tends to the solution $P$ of the discrete algebraic Riccati equation and $K_0$ to
# $(R + B^\top P B)^{-1} B^\top P A$, which `scipy.linalg.solve_discrete_are` gives independently.
#
# **Scoring the current state instead** (the MPC-PSRL bug) gives $-\sum_{t=0}^{T-1}(x_t^\top Q x_t + u_t^\top R u_t)$: $x_0$ is fixed,
# $x_T$ is never scored, so $u_{T-1} = 0$ and the first action is the optimal first action of horizon $T-1$.
#
# The first action is also the first entry of the batch least-squares solution: with $X = G x_0 + F U$ the stacked
# states $x_{1:T}$, $-J = U^\top (F^\top \bar Q F + \bar R) U + 2 U^\top F^\top \bar Q G x_0 + \text{const}$, minimised by
# $U^\star = -(F^\top \bar Q F + \bar R)^{-1} F^\top \bar Q G x_0$.

# %%
dt, T_lqr = 0.1, 10
A_ = np.array([[1.0, dt], [0.0, 1.0]]); B_ = np.array([[dt * dt / 2], [dt]]); Q_ = np.diag([1.0, 0.1]); R_ = np.array([[0.1]])

def riccati_gains(T, A=A_, B=B_, Q=Q_, R=R_):
    "Finite-horizon gains K_0..K_{T-1} (u_t = -K_t x_t) for cost sum_t x_{t+1}'Q x_{t+1} + u_t'R u_t, no terminal cost."
    P, gains = np.zeros_like(Q), []
    for _ in range(T):
        S = Q + P
        K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A)
        P = A.T @ S @ (A - B @ K)
        gains.append(K)
    return gains[::-1]

def batch_lqr(T, x0, A=A_, B=B_, Q=Q_, R=R_):
    "The optimal sequence U* (T,) by least squares on the stacked states."
    n, m = B.shape
    F, G = np.zeros((T * n, T * m)), np.zeros((T * n, n))
    for t in range(T):
        G[t * n:(t + 1) * n] = np.linalg.matrix_power(A, t + 1)
        for k in range(t + 1): F[t * n:(t + 1) * n, k * m:(k + 1) * m] = np.linalg.matrix_power(A, t - k) @ B
    Qb, Rb = np.kron(np.eye(T), Q), np.kron(np.eye(T), R)
    return -np.linalg.solve(F.T @ Qb @ F + Rb, F.T @ Qb @ G @ x0)

K0, K0_bug = riccati_gains(T_lqr)[0], riccati_gains(T_lqr - 1)[0]
starts = [np.array(p) for p in [(1.0, 0.0), (-0.8, 0.3), (0.3, -1.0), (0.0, 1.0), (-0.5, -0.5), (0.4, 0.4)]]
for x0 in starts:
    U_star = batch_lqr(T_lqr, x0)
    np.testing.assert_allclose(U_star[0], -(K0 @ x0)[0], rtol=1e-10)
    assert np.abs(U_star).max() < 3  # the optimal sequences are far inside the box [-5, 5] used below: it does not bind

P_are = scipy.linalg.solve_discrete_are(A_, B_, Q_, R_)
K_are = np.linalg.solve(R_ + B_.T @ P_are @ B_, B_.T @ P_are @ A_)
np.testing.assert_allclose(riccati_gains(500)[0], K_are, rtol=1e-10)
print(f"K_0 (T={T_lqr}) = {K0.round(4)}, K_0 (T=500) = {riccati_gains(500)[0].round(4)} = DARE gain {K_are.round(4)}")

# %% [markdown]
# Now CEM on the same problem: `rollout_return` with a torch step function, bounds $[-5, 5]$ (the optimum is inside,
# so the box-constrained optimum is the unconstrained one), popsize 500 and 50 elites as the cart-pole uses, but up to
# 20 iterations and `min_var` $=10^{-5}$ so that it converges. The tolerance is **0.01** (force units, on actions of
# size up to 2.5): at the stop every coordinate's std is below $\sqrt{10^{-5}}\cdot(10/4) \approx 0.008$, so the mean
# can still be off by about that much; over 5 seeds, these 6 start states and both samplers the largest error we
# measured was 0.0018. The current-state scoring moves the optimal first action, $|u_0^\star(T) - u_0^\star(T-1)|$, by
# more than 5 times the tolerance for every one of these start states, and a CEM run with that scoring must match *its*
# optimum $u_0^\star(T-1)$ and miss $u_0^\star(T)$: the check tells the two scorings apart.

# %%
At, Bt, Qt, Rt = (torch.tensor(m, dtype=torch.float32) for m in (A_, B_, Q_, R_))
lin_step = lambda s, a: s @ At.T + a @ Bt.T
lqr_reward = lambda s, a, s2: -((s2 @ Qt) * s2).sum(-1) - ((a @ Rt) * a).sum(-1)          # scored on the next state
lqr_reward_bug = lambda s, a, s2: -((s @ Qt) * s).sum(-1) - ((a @ Rt) * a).sum(-1)        # on the current state
lqr_cfg, tol = CEMConfig(500, 50, T_lqr, 20, min_var=1e-5), 0.01

def cem_first_action(x0, reward=lqr_reward, seed=0, sampler="pets"):
    pl = CEMPlanner(replace(lqr_cfg, sampler=sampler), 1, -5.0, 5.0)
    x0t = torch.tensor(x0, dtype=torch.float32)
    u = pl.plan(lambda U: rollout_return(lin_step, reward, x0t, U), torch.Generator().manual_seed(seed)).item()
    assert pl.last_info["iterations"] < lqr_cfg.iterations  # stopped by min_var: every std below 0.008
    return u

for x0 in starts:
    u_star, u_bug = -(K0 @ x0).item(), -(K0_bug @ x0).item()
    assert abs(u_star - u_bug) > 5 * tol
    u = {sampler: cem_first_action(x0, sampler=sampler) for sampler in SAMPLERS}
    assert all(abs(v - u_star) < tol for v in u.values()), (x0, u, u_star)
    u_b = cem_first_action(x0, reward=lqr_reward_bug)
    assert abs(u_b - u_bug) < tol and abs(u_b - u_star) > tol
    print(f"x0={x0}: Riccati {u_star:+.4f}, CEM {u['pets']:+.4f} (pets) {u['truncnorm']:+.4f} (truncnorm)  |  "
          f"current-state scoring: Riccati(T-1) {u_bug:+.4f}, CEM {u_b:+.4f}")

# %% [markdown]
# The first action over a range of start states (position swept at zero velocity, and velocity swept at zero
# position): CEM's executed action on the Riccati line, the current-state scoring visibly off it.

# %%
fig, axes = plt.subplots(1, 2, figsize=(11, 3.6), sharey=True)
grid = np.linspace(-1, 1, 9)
for ax, k, name in zip(axes, (0, 1), ("position", "velocity")):
    X0 = [np.eye(2)[k] * v for v in grid]
    u_cem = [cem_first_action(x0, seed=i) for i, x0 in enumerate(X0)]
    ax.plot(grid, [-(K0 @ x0).item() for x0 in X0], "-", label=f"Riccati, horizon {T_lqr}")
    ax.plot(grid, [-(K0_bug @ x0).item() for x0 in X0], "--", label="Riccati, current-state scoring")
    ax.plot(grid, u_cem, "o", mfc="none", label="CEM (executed action)")
    ax.set(xlabel=f"start {name} (other component 0)", title=f"first action vs start {name}")
    np.testing.assert_allclose(u_cem, [-(K0 @ x0).item() for x0 in X0], atol=tol)
axes[0].set_ylabel("first action $u_0$"); axes[0].legend(); plt.tight_layout(); plt.show()


# %% [markdown]
# ### At the settings the runs use
#
# Twenty iterations with a tiny `min_var` show that CEM converges to the optimum; the agents run far fewer. So the same
# problem, now with the planner's horizon as the LQR horizon ($T = 20$ or $30$), the default `min_var` and smoothing, at
# the three settings the runs use (popsize / elites / horizon / iterations): the sweeps' light planner 100/10/20/3, the
# pendulum's 100/10/30/3 of MPC-PSRL's code, and the paper's 500/50/30/5. Each runs as the agent runs it, as
# model-predictive control: 10 steps from each of the 6 start states on the true linear system, warm-started from step
# to step, 3 seeds. At every step the executed action is compared with the optimal first action $u^\star = -K_0 x_t$ at
# the state reached. The first step starts cold (the mean in the middle of the box), the 9 others warm. Over the 10
# steps, the cost of the closed loop is also compared with that of the optimal controller run the same way,
# $u_t = -K_0 x_t$.

# %%
def mpc_errors(cfg, seeds=range(3), steps=10, box=5.0, planner=CEMPlanner):
    "|u_t - u*(x_t)| at the cold first step and the warm later ones, and closed-loop cost / optimal cost, over `starts`."
    K = riccati_gains(cfg.horizon)[0]
    cost = lambda x, u: (x2 := A_ @ x + B_[:, 0] * u) @ Q_ @ x2 + R_[0, 0] * u * u
    cold, warm, ratio = [], [], []
    for seed in seeds:
        for x0 in starts:
            pl, g = planner(cfg, 1, -box, box), torch.Generator().manual_seed(seed)
            x, x_opt, c, c_opt = x0.copy(), x0.copy(), 0.0, 0.0
            for k in range(steps):
                xt = torch.tensor(x, dtype=torch.float32)
                u = pl.plan(lambda U: rollout_return(lin_step, lqr_reward, xt, U), g).item()
                (cold if k == 0 else warm).append(abs(u + (K @ x).item()))
                c, x = c + cost(x, u), A_ @ x + B_[:, 0] * u
                u_opt = -(K @ x_opt).item()
                c_opt, x_opt = c_opt + cost(x_opt, u_opt), A_ @ x_opt + B_[:, 0] * u_opt
            ratio.append(c / c_opt)
    return np.array(cold), np.array(warm), np.array(ratio)

run_settings = {"light 100/10/20/3": CEMConfig(100, 10, 20, 3), "pendulum 100/10/30/3": CEMConfig(100, 10, 30, 3),
                "paper 500/50/30/5": CEMConfig(500, 50, 30, 5)}
mpc = {name: mpc_errors(cfg) for name, cfg in run_settings.items()}
print(f"{'setting':21} {'|u0 - u*| cold: median':>23} {'max':>6} {'warm: median':>13} {'max':>6} {'cost / optimal: median':>23} {'max':>6}")
for name, (cold, warm, ratio) in mpc.items():
    print(f"{name:21} {np.median(cold):23.3f} {cold.max():6.3f} {np.median(warm):13.3f} {warm.max():6.3f} "
          f"{np.median(ratio):23.3f} {ratio.max():6.3f}")
print(f"for scale: |u*| at the start states is {min(abs((riccati_gains(20)[0] @ x).item()) for x in starts):.2f} to "
      f"{max(abs((riccati_gains(20)[0] @ x).item()) for x in starts):.2f}; the box is [-5, 5]")
med = {name: np.median(w) for name, (_, w, _) in mpc.items()}
cost_med = {name: np.median(r) for name, (_, _, r) in mpc.items()}
assert 0.15 < med["light 100/10/20/3"] < 0.4 and 0.2 < med["pendulum 100/10/30/3"] < 0.6 and med["paper 500/50/30/5"] < 0.2
assert med["paper 500/50/30/5"] < 0.6 * min(med["light 100/10/20/3"], med["pendulum 100/10/30/3"])
assert cost_med["paper 500/50/30/5"] < 1.03 and cost_med["light 100/10/20/3"] < 1.15 and cost_med["pendulum 100/10/30/3"] < 1.3

# %% [markdown]
# None of the three settings reaches the optimum, unlike the 20-iteration check above. Measured over 4 sets of 3 seeds
# (seeds 0–11), the warm-started light planner executes actions a median 0.25–0.29 away from the optimal action, the
# pendulum's 0.33–0.46 (its 30-step horizon is more to search with the same 100 samples), and the paper's 0.11–0.14,
# against optimal actions of 1.4 to 2.8. Started cold, the first action is off by 0.2 to 0.6. What this costs the
# controller is smaller: over 10 steps its cost is a median 5–7% above the optimal controller's with the light
# planner, 8–19% with the pendulum's and about 1% with the paper's. The bounds asserted above (warm median error —
# light: 0.15 to 0.4; pendulum: 0.2 to 0.6; paper: below 0.2 and below 0.6 times the other two; cost ratios below
# 1.15, 1.3 and 1.03) put the upper bounds at 1.3 to 1.5 times the largest of those 12 seeds' medians (for the cost
# ratios, 1.6 to 2.5 times the largest excess over 1), so a planner that got worse at these settings fails them, and
# the lower bounds fail if the light settings were suddenly converged — a sign that the check no longer runs what the
# agents run. A sampled model's own errors come on top of this planning error.

# %% [markdown]
# ## Check: early stop and bad input
#
# A sharp optimum makes the variance collapse; with `min_var` $=10^{-3}$ the planner stops before its 20 iterations,
# with `min_var=0` it runs them all. Then every validation of the planner's arguments and of the objective's output:

# %%
sharp = lambda U: -1e3 * ((U - 0.3) ** 2).sum((1, 2))
pl = CEMPlanner(CEMConfig(200, 20, 5, 20), 1, -1.0, 1.0); pl.plan(sharp, torch.Generator().manual_seed(0))
early = pl.last_info["iterations"]
pl = CEMPlanner(CEMConfig(200, 20, 5, 20, min_var=0.0), 1, -1.0, 1.0); pl.plan(sharp, torch.Generator().manual_seed(0))
print(f"iterations run: {early} with min_var=1e-3, {pl.last_info['iterations']} with min_var=0")
assert early < 20 and pl.last_info["iterations"] == 20

cfg, g = CEMConfig(20, 4, 3, 2), torch.Generator().manual_seed(0)
with pytest.raises(TypeError, match="`config` must be a CEMConfig"): CEMPlanner({"popsize": 20}, 1, -1, 1)
for bad in (0, -2, 1.5, True):
    with pytest.raises(ValueError, match="`act_dim` must be a positive integer"): CEMPlanner(cfg, bad, -1, 1)
with pytest.raises(ValueError, match="`low` must be < `high` in every dimension"): CEMPlanner(cfg, 2, [-1, 1], [1, 1])
with pytest.raises(ValueError, match="`low` must be < `high`"): CEMPlanner(cfg, 1, 2.0, -2.0)
with pytest.raises(ValueError, match=r"`high` must be a number or have shape \(2,\)"): CEMPlanner(cfg, 2, -1, [1, 1, 1])
with pytest.raises(ValueError, match="`low` must be finite"): CEMPlanner(cfg, 1, -np.inf, 1)
with pytest.raises(TypeError, match="`low` must be a number or 1 numbers"): CEMPlanner(cfg, 1, "low", 1)
with pytest.raises(ValueError, match="`dtype` must be torch.float32 or torch.float64"): CEMPlanner(cfg, 1, -1, 1, dtype=torch.float16)
pl = CEMPlanner(cfg, 1, -1, 1)
with pytest.raises(ValueError, match=r"`objective` must return one return per sequence, shape \(20,\), got shape \(20, 1\)"):
    pl.plan(lambda U: U.sum(1), g)
with pytest.raises(ValueError, match=r"`objective` must return one return per sequence, shape \(20,\), got shape \(\)"):
    pl.plan(lambda U: U.sum(), g)
with pytest.raises(TypeError, match="`objective` must be callable"): pl.plan(None, g)
with pytest.raises(TypeError, match="`generator` must be a torch.Generator"): pl.plan(lambda U: U.sum((1, 2)), 0)
with pytest.raises(TypeError, match="`objective` must return 20 returns .* got None"): pl.plan(lambda U: None, g)
with pytest.raises(TypeError, match="`objective` must return real returns, got torch.complex64"):
    pl.plan(lambda U: U.sum((1, 2)) * (1 + 1j), g)
with pytest.raises(TypeError, match="`objective` must return 20 numbers"): pl.plan(lambda U: ["a"] * 20, g)
with pytest.raises(ValueError, match="`objective` returned no finite return: all 20 are NaN or -inf"):
    pl.plan(lambda U: torch.full((20,), float("nan")), g)
with pytest.raises(ValueError, match=r"`objective` returned \+inf for 1 of 20 sequences"):
    pl.plan(lambda U: torch.where(torch.arange(20) == 3, math.inf, 0.0), g)
one_nan = lambda U: torch.where(torch.arange(20) == 0, math.nan, -(U ** 2).sum((1, 2)))  # some NaN: they rank last
assert pl.plan(one_nan, g).abs().item() < 1
with pytest.raises(ValueError, match=r"`none_finite` must be one of \('raise', 'keep'\), got 'skip'"):
    pl.plan(one_nan, g, none_finite="skip")

# %% [markdown]
# The sizes a setting can make explode are bounded before any work: the horizon by `MAX_HORIZON` (or, through
# `check_sizes(config, act_dim, max_horizon=...)`, by a task's episode length, which the agent passes), the iterations by
# `MAX_ITERATIONS`, and one tensor of samples, popsize × horizon × act_dim numbers, by `MAX_SAMPLE_ELEMENTS`:

# %%
print(f"MAX_HORIZON = {MAX_HORIZON}, MAX_ITERATIONS = {MAX_ITERATIONS}, MAX_SAMPLE_ELEMENTS = {MAX_SAMPLE_ELEMENTS:,} "
      f"(the paper's largest plan: {max(c.popsize * c.horizon for c in CEM_DEFAULTS.values()) * 7:,})")
with pytest.raises(ValueError, match=r"`horizon` must be <= 1000 \(MAX_HORIZON\), got 1000000000"): CEMConfig(horizon=10 ** 9)
with pytest.raises(ValueError, match=r"`iterations` must be <= 1000"): CEMConfig(iterations=10 ** 6)
with pytest.raises(ValueError, match=r"`popsize` \* `horizon` \* act_dim = 1000000 \* 30 \* 1"): CEMConfig(popsize=10 ** 6)
with pytest.raises(ValueError, match=r"= 100000 \* 30 \* 7 = 21,000,000 must be <= 16,777,216"): CEMPlanner(CEMConfig(100_000), 7, -1, 1)
with pytest.raises(ValueError, match=r"`cem.horizon` must be <= 200 \(the task's episode length\), got 300"):
    check_sizes(CEMConfig(horizon=300), 1, max_horizon=200, prefix="cem.")
check_sizes(CEMConfig(horizon=200), 1, max_horizon=200)
with pytest.raises(ValueError, match="`max_horizon` must be None or a positive integer"): check_sizes(CEMConfig(), 1, max_horizon=0)

# %% [markdown]
# ### Check: returns are ranked in their own precision
#
# The planner's dtype is that of the actions; the objective may compute its returns in another. They are ranked as
# they come: float32 has 24 bits, so near $10^8$ it cannot tell returns apart that differ by less than 8, and casting
# float64 returns of $10^8 - \sum_t (a_t - 0.5)^2$ to float32 would make every sequence tie (the planner then acts on
# the first samples drawn). Ranked in float64, the float32 planner finds the optimum $0.5$ as well as without the offset:

# %%
offset_obj = lambda U, c: c - ((U.double() - 0.5) ** 2).sum((1, 2))  # float64 returns from float32 actions
for c in (0.0, 1e8):
    u = CEMPlanner(CEMConfig(500, 50, 5, 5), 1, -1.0, 1.0).plan(lambda U: offset_obj(U, c), torch.Generator().manual_seed(0))
    print(f"return offset {c:.0e}: executed action {u.item():+.4f} (optimum +0.5)")
    assert abs(u.item() - 0.5) < 0.02
assert torch.tensor(1e8 - 0.25, dtype=torch.float32) == torch.tensor(1e8, dtype=torch.float32)  # why a cast would fail


# %% [markdown]
# ## iCEM: the same search with fewer samples
#
# A planning step costs `popsize` × `iterations` model rollouts, and planning is almost all of an agent's wall-clock
# (see Speed below: a step already costs little more than its bare forward passes). So the only way to plan faster is
# to score fewer sequences. The *improved* cross-entropy method (iCEM; Pinneri et al., "Sample-efficient
# Cross-Entropy Method for Real-time Planning", CoRL 2020) keeps CEM's loop and changes what is sampled:
#
# 1. **Coloured noise.** CEM draws every action of a sequence independently, so its samples are white noise around
#    the mean: they jitter from step to step, and a jittering force moves a mechanical system little. iCEM draws
#    noise whose power spectrum falls as $1/f^\beta$ along the time axis ($\beta = 0$: white; $\beta = 2$: "brown",
#    a random walk's spectrum), so that a sample explores slow, coherent deviations of the plan.
# 2. **Elites kept.** A fraction $\xi$ of the elites of one iteration is added to the next iteration's samples, so a
#    good sequence once found is not lost to sampling noise; after acting, the last step's elites, shifted by one
#    step like the mean, seed the first iteration of the next step.
# 3. **A shrinking population.** Iteration $i$ samples $N_i = \max(N\gamma^{-i}, 2K)$ sequences: the later iterations,
#    which refine a distribution that has already narrowed, need fewer.
# 4. **The mean tried.** In the last iteration the mean itself is one of the samples.
# 5. **The best sequence executed.** iCEM executes the first action of the best elite sequence, not of the mean
#    (with elites kept, the best sequence is never lost); `execute="mean"` acts with the mean as CEM does.
#
# | symbol | field | meaning | default |
# |---|---|---|---|
# | $N$ | `popsize` | sequences sampled in the first iteration | 100 |
# | $K$ | `elites` | elites per iteration | 10 |
# | $T$ | `horizon` | planning horizon | 30 |
# | | `iterations` | iterations per planning step | 3 |
# | $\beta$ | `noise_beta` | exponent of the noise's power spectrum $1/f^\beta$ | 2.0 |
# | $\gamma$ | `decay` | population decay per iteration, $\gamma \ge 1$ | 1.25 |
# | $\xi$ | `keep_elites` | fraction of the elites carried to the next iteration, $\lfloor\xi K\rfloor$ of them | 0.3 |
# | $\alpha$ | `smoothing` | mean and **std** keep a fraction $\alpha$ of their old value | 0.1 |
#
# ```text
# mu <- the warm-start mean (the last step's, shifted); sigma <- sigma_init; C <- the last step's kept elites, shifted
# for i = 0 .. iterations-1:
#     X <- clip(mu + sigma * coloured_noise(beta, N_i sequences), low, high)
#     X <- X + C                                  (the kept elites: the last step's at i = 0, the last iteration's after)
#     if i is the last iteration: X <- X + {mu}
#     E <- the K best of X (stable sort, NaN last);  C <- the floor(xi K) best of E
#     mu    <- alpha * mu    + (1 - alpha) * mean(E)
#     sigma <- alpha * sigma + (1 - alpha) * std(E)
# execute the first action of E's best (or of mu); shift mu and C by one step, the middle of the box appended
# ```
#
# Samples are clipped to the box (as iCEM does), not truncated: the clip puts mass exactly on a bound, where an
# optimal bang-bang action lies. With the default 100/10/30/3 the population is 100, 80, 64, so a warm step scores
# $100 + 80 + 64$ samples, $3\times 3$ kept elites and the mean: 254 sequences, a tenth of the paper's cart-pole CEM
# (500 × 5 = 2,500).
#
# ### Coloured noise
#
# A stationary Gaussian sequence $x_0, \dots, x_{T-1}$ is built from its discrete Fourier transform: draw independent
# coefficients $X_k = s_k (a_k + i b_k)$, $a_k, b_k \sim N(0, 1)$, for the frequencies $f_k = k/T$, $k = 0, \dots,
# \lfloor T/2\rfloor$, with amplitude $s_k = (k_\ast)^{-\beta/2}$ (power $|X_k|^2 \propto f^{-\beta}$; $k_\ast = \max(k,
# 1)$ gives the constant term the weight of the lowest frequency), and invert the transform,
#
# $$x_t = \frac1T\sum_{k=0}^{T-1} X_k e^{2\pi i k t/T},\qquad X_{T-k} = \overline{X_k}.$$
#
# $X_0$ (and $X_{T/2}$ for even $T$) must be real: their imaginary part is dropped and their real part scaled by
# $\sqrt2$, so that every coefficient carries the same expected power $2s_k^2$. A pair $k, T-k$ contributes
# $\tfrac2T\mathrm{Re}(X_k e^{2\pi i kt/T})$, of variance $\tfrac{4 s_k^2}{T^2}$ whatever $t$, so
#
# $$\mathrm{Var}\,x_t = \frac{2}{T^2}\Big(s_0^2 + 2\!\!\sum_{0<k<T/2}\!\! s_k^2 + [T \text{ even}]\, s_{T/2}^2\Big)$$
#
# at every step; dividing by its square root gives unit variance. `torch.fft.irfft` is the inverse transform.

# %%
#| export
def colored_noise(beta: float, n: int, horizon: int, act_dim: int, generator: torch.Generator) -> torch.Tensor:
    """n sequences (n, horizon, act_dim) of Gaussian noise, power
    spectrum ~ 1/f^beta along time, unit variance (float64)."""
    T, F = horizon, horizon // 2 + 1
    k = torch.arange(F, dtype=torch.float64).clamp_(min=1)      # the constant term weighted as the lowest frequency
    s = k ** (-beta / 2)
    w = torch.randn((2, n, act_dim, F), generator=generator, dtype=torch.float64, device=generator.device)
    real, imag = w[0] * s, w[1] * s
    real_only = [0, F - 1] if T % 2 == 0 else [0]              # f = 0 and, for even T, the Nyquist frequency
    real[..., real_only] *= math.sqrt(2)
    imag[..., real_only] = 0
    x = torch.fft.irfft(torch.complex(real, imag), n=T)          # (n, act_dim, T)
    pairs = torch.full((F,), 2.0, dtype=torch.float64)
    pairs[real_only] = 1.0
    var = 2 / T ** 2 * (pairs * s ** 2).sum()
    return (x / var.sqrt()).transpose(1, 2)


# %% [markdown]
# Check: the power spectrum. For $\beta = 0, 1, 2, 2.5$, 4,000 sequences of length 64: the mean periodogram
# $|\mathrm{DFT}(x)_k|^2$ against $k$ on log-log axes has slope $-\beta$ (fitted over $k = 1, \dots, 31$), every time step
# has mean 0 and variance 1, and $\beta = 0$ is white noise (neighbouring steps uncorrelated). A short horizon
# ($T = 5$ and $T = 6$, odd and even) keeps unit variance too.

# %%
g_noise = torch.Generator().manual_seed(0)
fig, ax = plt.subplots(figsize=(6, 3.4))
for beta in (0.0, 1.0, 2.0, 2.5):
    x = colored_noise(beta, 4000, 64, 1, g_noise)[..., 0]           # (4000, 64)
    power = (torch.fft.rfft(x, dim=1).abs() ** 2).mean(0)[1:32]     # k = 1 .. 31
    k = np.arange(1, 32)
    slope = np.polyfit(np.log(k), np.log(power.numpy()), 1)[0]
    lag1 = (x[:, 1:] * x[:, :-1]).mean().item()
    print(f"beta {beta}: fitted slope {slope:+.3f}, per-step mean within {x.mean(0).abs().max():.3f} of 0, "
          f"variance {x.var(0).min():.3f} to {x.var(0).max():.3f}, lag-1 correlation {lag1:+.3f}")
    assert abs(slope + beta) < 0.05 and x.mean(0).abs().max() < 0.1 and (x.var(0) - 1).abs().max() < 0.1
    if beta == 0: assert abs(lag1) < 0.02
    else: assert lag1 > 0.3                                         # coloured: neighbouring steps move together
    ax.loglog(k, power.numpy(), ".-", label=f"β = {beta}: slope {slope:+.2f}")
ax.set(xlabel="frequency index k", ylabel="mean |DFT|²", title="coloured noise, T = 64"); ax.legend(); plt.tight_layout(); plt.show()
for T in (5, 6, 1):
    x = colored_noise(2.0, 20000, T, 2, g_noise)
    assert x.shape == (20000, T, 2) and (x.var(0) - 1).abs().max() < 0.05, (T, x.var(0))

# %% [markdown]
# ### The configuration

# %%
#| export
EXECUTE = ("best", "mean")

@dataclass(frozen=True)
class ICEMConfig:
    "Settings of one iCEM planning step (Pinneri et al. 2020); validated on construction (ValueError naming the field)."
    popsize: int = 100             # N: sequences sampled in the first iteration
    elites: int = 10               # K: best sequences the mean and std are refitted to
    horizon: int = 30              # planning horizon T (steps)
    iterations: int = 3            # iterations per planning step
    smoothing: float = 0.1         # mean <- smoothing*old + (1-smoothing)*elite mean; the same for the std
    init_std: float | None = None  # initial std per action dim; None -> (high - low) / 4
    noise_beta: float = 2.0        # power spectrum of the sampling noise ~ 1/f^noise_beta along time (0: white)
    decay: float = 1.25            # gamma: iteration i samples max(popsize * decay^-i, 2 * elites) sequences
    keep_elites: float = 0.3       # xi: floor(keep_elites * elites) elites carried to the next iteration and step
    execute: str = "best"          # "best": first action of the best elite (iCEM); "mean": of the mean (as CEM)

    def __post_init__(self):
        check_shared_fields(self)
        if not is_real(self.noise_beta) or not (math.isfinite(self.noise_beta) and self.noise_beta >= 0):
            raise ValueError(f"`noise_beta` must be a finite number >= 0, got {self.noise_beta!r}")
        if not is_real(self.decay) or not (math.isfinite(self.decay) and self.decay >= 1):
            raise ValueError(f"`decay` must be a finite number >= 1, got {self.decay!r}")
        if not is_real(self.keep_elites) or not 0 <= self.keep_elites <= 1:
            raise ValueError(f"`keep_elites` must be a fraction in [0, 1], got {self.keep_elites!r}")
        if self.execute not in EXECUTE: raise ValueError(f"`execute` must be one of {EXECUTE}, got {self.execute!r}")
        check_sizes(self)

    def population(self, i: int) -> int:
        "Sequences sampled in iteration i: max(popsize * decay^-i, 2 * elites), at most popsize."
        return min(self.popsize, max(round(self.popsize * self.decay ** -i), 2 * self.elites))

    @property
    def kept(self) -> int:
        "Elites carried to the next iteration (and, shifted, to the next step)."
        return math.floor(self.keep_elites * self.elites)

def evaluations_per_step(config) -> int:
    "Sequences the objective scores in one warm-started planning step run to its last iteration (CEM or iCEM)."
    if isinstance(config, CEMConfig): return config.popsize * config.iterations
    if isinstance(config, ICEMConfig):
        return sum(config.population(i) for i in range(config.iterations)) + config.kept * config.iterations + 1
    raise TypeError(f"`config` must be a CEMConfig or an ICEMConfig, got {type(config).__name__}")


# %%
show_doc(ICEMConfig)

# %%
c = ICEMConfig()
assert [c.population(i) for i in range(3)] == [100, 80, 64] and c.kept == 3
assert evaluations_per_step(c) == 100 + 80 + 64 + 3 * 3 + 1 == 254
assert evaluations_per_step(CEM_DEFAULTS["cartpole"]) == 2500 and evaluations_per_step(CEMConfig(100, 10, 20, 3)) == 300
assert [ICEMConfig(50, 20, 5, 4).population(i) for i in range(4)] == [50, 40, 40, 40]   # never below 2K (nor above N)
print({f"iCEM {n}/{k}/{it}": evaluations_per_step(ICEMConfig(n, k, 30, it)) for n, k, it in [(100, 10, 3), (200, 20, 3), (50, 5, 3)]})
for field, bad in [("popsize", 0), ("elites", 2.5), ("horizon", True), ("iterations", -1)]:
    with pytest.raises(ValueError, match=f"`{field}` must be a positive integer"): ICEMConfig(**{field: bad})
with pytest.raises(ValueError, match=r"`elites` must be <= `popsize` \(8\), got 10"): ICEMConfig(popsize=8)
for field, bad, match in [("smoothing", 1.0, r"in \[0, 1\)"), ("keep_elites", 1.5, r"a fraction in \[0, 1\]"),
                          ("keep_elites", -0.1, "a fraction"), ("keep_elites", float("nan"), "a fraction"),
                          ("decay", 0.9, ">= 1"), ("decay", float("inf"), ">= 1"), ("noise_beta", -1.0, ">= 0"),
                          ("noise_beta", float("nan"), ">= 0"), ("noise_beta", "2", ">= 0"), ("init_std", 0.0, "> 0"),
                          ("execute", "first", "one of")]:
    with pytest.raises(ValueError, match=f"`{field}` must be .*{match}"): ICEMConfig(**{field: bad})
with pytest.raises(ValueError, match=r"`horizon` must be <= 1000"): ICEMConfig(horizon=10 ** 9)
with pytest.raises(TypeError, match="must be a CEMConfig or an ICEMConfig"): evaluations_per_step({"popsize": 5})


# %% [markdown]
# ### The planner

# %%
#| export
class ICEMPlanner(_BoxPlanner):
    """iCEM model-predictive control in the box [low, high]:
    coloured noise, elites kept and shifted, a shrinking population."""
    config_class = ICEMConfig
    def reset(self):
        "Forget the warm start: the mean is the middle of the box, and no elites are carried."
        super().reset()
        self.kept = self.mean.new_zeros((0, self.config.horizon, self.act_dim))

    def _shift(self, x: torch.Tensor) -> torch.Tensor:
        "Sequences (..., T, d) moved one step earlier, the middle of the box appended."
        return torch.cat([x[..., 1:, :], self.mid.expand(*x.shape[:-2], 1, self.act_dim)], -2)

    def plan(self, objective: Callable, generator: torch.Generator, none_finite: str = "raise") -> torch.Tensor:
        """First action (act_dim,) of the best elite (or of the mean)
        for `objective` (actions -> returns); then warm-start shift.
        An iteration with no finite return raises, or with `none_finite="keep"` changes nothing."""
        self._check_plan_args(objective, generator, none_finite)
        c, evaluations, nonfinite, ranked = self.config, 0, 0, None
        with torch.inference_mode():
            mean, std, carried = self.mean.clone(), self.init_std.clone(), self.kept
            for i in range(c.iterations):
                noise = colored_noise(c.noise_beta, c.population(i), c.horizon, self.act_dim, generator)
                x = (mean + std * noise.to(self.device, self.dtype)).clamp_(self.low, self.high)
                parts = [x, carried] + ([mean[None]] if i == c.iterations - 1 else [])
                x = torch.cat(parts)
                r = _check_returns(objective(x), len(x), self.device, none_finite)
                evaluations += len(x)
                bad = _nonfinite(r)
                nonfinite += bad
                if bad == len(r): continue    # "keep": nothing to rank, so mean, std and the carried elites stay
                top = torch.sort(r, descending=True, stable=True).indices[:c.elites]   # ties: the earlier sample first
                elites, ranked = x[top], r[top]
                carried = elites[:c.kept]
                mean = (c.smoothing * mean + (1 - c.smoothing) * elites.mean(0)).clamp_(self.low, self.high)
                std = c.smoothing * std + (1 - c.smoothing) * elites.std(0, unbiased=False)
            plan = elites[0] if c.execute == "best" and ranked is not None else mean
            info = dict(iterations=c.iterations, evaluations=evaluations, nonfinite=nonfinite,
                        best_return=ranked[0].item() if ranked is not None else math.nan,
                        elite_return=ranked.double().mean().item() if ranked is not None else math.nan)
            self.mean, self.kept = self._shift(mean), self._shift(carried)
        self.last_plan, self.last_info = plan.clone(), info   # clones outside inference mode: ordinary tensors
        return plan[0].clone()

    def state_dict(self) -> dict:
        "The warm-start mean (horizon, act_dim) and the carried elites (kept, horizon, act_dim), to resume a run."
        return {"mean": self.mean.clone(), "kept": self.kept.clone()}

    def load_state_dict(self, d: dict):
        "Restore what `state_dict` saved (checked: shapes, finite, inside the bounds)."
        if not isinstance(d, dict) or not {"mean", "kept"} <= set(d):
            raise ValueError("`d` must be a dict with keys 'mean' and 'kept', as state_dict() returns")
        kept = torch.as_tensor(d["kept"])
        if kept.ndim != 3 or len(kept) not in (0, self.config.kept):
            raise ValueError(f"`d['kept']` must hold 0 or {self.config.kept} sequences of shape "
                             f"({self.config.horizon}, {self.act_dim}), got shape {tuple(kept.shape)}")
        mean, kept = self._load_mean(d), self._load_mean(d, "kept", (len(kept), self.config.horizon, self.act_dim))
        self.mean, self.kept = mean, kept


# %%
show_doc(ICEMPlanner.plan)

# %% [markdown]
# For the agent, `make_planner(name, config, act_dim, low, high)` builds either planner by its name, `"cem"` or
# `"icem"`, from its config or from a dict of the config's fields:

# %%
#| export
PLANNERS = {"cem": (CEMConfig, CEMPlanner), "icem": (ICEMConfig, ICEMPlanner)}

def make_planner(name: str, config, act_dim: int, low, high, device="cpu", dtype=torch.float32):
    "The planner `name` ('cem' or 'icem') with `config` (its config class, or a dict of its fields)."
    if name not in PLANNERS: raise ValueError(f"`planner` must be one of {tuple(PLANNERS)}, got {name!r}")
    config_class, planner_class = PLANNERS[name]
    if isinstance(config, dict): config = config_class(**config)
    if not isinstance(config, config_class):
        raise TypeError(f"planner {name!r} needs a {config_class.__name__} (or a dict of its fields), "
                        f"got {type(config).__name__}")
    return planner_class(config, act_dim, low, high, device=device, dtype=dtype)


# %%
assert isinstance(make_planner("icem", {"popsize": 20, "elites": 4}, 2, -1, 1), ICEMPlanner)
assert isinstance(make_planner("cem", CEMConfig(20, 4, 3, 2), 1, -1, 1), CEMPlanner)
with pytest.raises(ValueError, match="`planner` must be one of \\('cem', 'icem'\\), got 'mppi'"): make_planner("mppi", {}, 1, -1, 1)
with pytest.raises(TypeError, match="planner 'icem' needs a ICEMConfig"): make_planner("icem", CEMConfig(), 1, -1, 1)
with pytest.raises(TypeError, match="unexpected keyword argument 'sampler'"): make_planner("icem", {"sampler": "pets"}, 1, -1, 1)


# %% [markdown]
# ### Check: the same algorithm written plainly
#
# A reference read from the pseudo-code above, in numpy float64: the noise by the inverse transform written out as a sum
# of cosines and sines (no FFT), from the same normal draws of the same generator; `np.argsort(kind="stable")` for
# the elites; its own shifts of the mean and of the kept elites. With a float64 planner both must execute the same
# actions over several planning steps, for both execution rules, white and coloured noise, an even and an odd horizon,
# and an objective whose optimum is partly outside the box.

# %%
def reference_noise(beta, n, T, d, g):
    "Coloured noise read from its definition: x_t = (1/T) sum_k X_k exp(2 pi i k t / T), normalised to unit variance."
    F = T // 2 + 1
    w = torch.randn((2, n, d, F), generator=g, dtype=torch.float64).numpy()
    s = np.maximum(np.arange(F), 1.0) ** (-beta / 2)
    X = (w[0] + 1j * w[1]) * s
    real_only = [0, F - 1] if T % 2 == 0 else [0]
    X[..., real_only] = np.sqrt(2) * X[..., real_only].real
    x = np.zeros((n, d, T))
    for t in range(T):
        for k in range(F):
            term = X[..., k] * np.exp(2j * np.pi * k * t / T)
            x[..., t] += (term.real if k in real_only else 2 * term.real) / T   # k and T - k together: twice the real part
    var = 2 / T ** 2 * sum((1 if k in real_only else 2) * s[k] ** 2 for k in range(F))
    return (x / np.sqrt(var)).transpose(0, 2, 1)

def reference_icem(cfg, low, high, objective, seed, steps):
    "iCEM read literally (numpy float64), on the same normal draws as the planner; returns the actions it executes."
    g, T, d = torch.Generator().manual_seed(seed), cfg.horizon, len(low)
    low, high = np.asarray(low, float), np.asarray(high, float)
    mid = (low + high) / 2
    sd0 = np.tile((high - low) / 4 if cfg.init_std is None else np.full(d, cfg.init_std), (T, 1))
    mean, kept, acts = np.tile(mid, (T, 1)), np.zeros((0, T, d)), []
    keep = int(np.floor(cfg.keep_elites * cfg.elites))
    for _ in range(steps):
        sd = sd0.copy()
        for i in range(cfg.iterations):
            n = min(cfg.popsize, max(round(cfg.popsize * cfg.decay ** -i), 2 * cfg.elites))
            x = np.clip(mean + sd * reference_noise(cfg.noise_beta, n, T, d, g), low, high)
            x = np.concatenate([x, kept] + ([mean[None]] if i == cfg.iterations - 1 else []))
            r = objective(torch.from_numpy(x)).numpy()
            elites = x[np.argsort(-r, kind="stable")[:cfg.elites]]
            kept = elites[:keep]
            mean = cfg.smoothing * mean + (1 - cfg.smoothing) * elites.mean(0)
            sd = cfg.smoothing * sd + (1 - cfg.smoothing) * elites.std(0)
        acts.append((elites[0] if cfg.execute == "best" else mean)[0].copy())
        mean = np.concatenate([mean[1:], mid[None]])
        kept = np.concatenate([kept[:, 1:], np.tile(mid, (len(kept), 1, 1))], 1)
    return np.array(acts)

bumpy5 = lambda U: bumpy(U[:, :4]) - U[:, 4].square().sum(1)   # the same landscape, one step longer (odd horizon)
for cfg in [ICEMConfig(40, 6, 4, 3, smoothing=0.25), ICEMConfig(40, 6, 5, 4, execute="mean", noise_beta=0.0),
            ICEMConfig(30, 5, 4, 3, init_std=0.3, keep_elites=1.0, decay=2.0, noise_beta=2.5)]:
    obj = bumpy if cfg.horizon == 4 else bumpy5
    pl, g = ICEMPlanner(cfg, 2, [-1.0, -0.5], [1.0, 1.0], dtype=torch.float64), torch.Generator().manual_seed(7)
    ours = np.array([pl.plan(obj, g).numpy() for _ in range(5)])
    ref = reference_icem(cfg, [-1.0, -0.5], [1.0, 1.0], obj, 7, 5)
    np.testing.assert_allclose(ours, ref, rtol=0, atol=1e-9)
    print(f"execute={cfg.execute} beta={cfg.noise_beta} T={cfg.horizon} kept={cfg.kept}: 5 actions equal to the reference, "
          f"max |diff| {np.abs(ours - ref).max():.1e}")

# %% [markdown]
# ### Check: what each ingredient does
#
# Every call of the objective is recorded during two planning steps with the default 100/10/30/3: the batch sizes
# follow the shrinking population plus the kept elites (none in the very first iteration, three after), the mean is
# the last sequence of the last iteration, the kept elites are the previous iteration's best, shifted by one step
# across planning steps, and, since they are scored again, the best return never falls from one iteration to the next
# (the objective is deterministic). The executed action is the first action of the best sequence scored.

# %%
calls = []
def recorded(U):
    r = bumpy5(U[:, :5]) - 0.1 * U[:, 5:].square().sum((1, 2))
    calls.append((U.clone(), r.clone())); return r
pl, g = ICEMPlanner(ICEMConfig(), 2, [-1.0, -0.5], [1.0, 1.0]), torch.Generator().manual_seed(0)
a1 = pl.plan(recorded, g); info1 = pl.last_info; kept1, mean1 = pl.kept.clone(), pl.mean.clone()
a2 = pl.plan(recorded, g)
assert [len(U) for U, _ in calls] == [100, 80 + 3, 64 + 3 + 1, 100 + 3, 80 + 3, 64 + 3 + 1]
assert info1["evaluations"] == 100 + 83 + 68 and pl.last_info["evaluations"] == pl.evaluations_per_step == 254
best = [r.max().item() for _, r in calls]
assert best[0] <= best[1] <= best[2] and best[3] <= best[4] <= best[5], best
for i in (1, 2, 4, 5):   # the kept elites: the previous iteration's three best, in order, after the fresh samples
    prev_U, prev_r = calls[i - 1]
    n_fresh = [100, 80, 64][i % 3]
    torch.testing.assert_close(calls[i][0][n_fresh:n_fresh + 3], prev_U[torch.sort(prev_r, descending=True, stable=True).indices[:3]])
torch.testing.assert_close(calls[3][0][100:], kept1)    # the next step starts from the last elites, shifted:
torch.testing.assert_close(kept1[:, :-1], calls[2][0][torch.sort(calls[2][1], descending=True, stable=True).indices[:3], 1:])
torch.testing.assert_close(kept1[:, -1], pl.mid.expand(3, 2))
U2, r2 = calls[2]
torch.testing.assert_close(a1, U2[r2.argmax()][0])      # executed: the best sequence's first action
assert (U2[-1] - U2[:-1]).abs().amax((1, 2)).min() > 0  # the mean is a sample of its own, distinct from the others
print(f"batch sizes {[len(U) for U, _ in calls]}; best return per iteration {np.round(best, 3).tolist()}")

# %% [markdown]
# ### Check: warm start, state_dict, determinism, bad input

# %%
pl, g = ICEMPlanner(ICEMConfig(40, 6, 5, 3), 2, [-1.0, -0.5], [1.0, 1.0]), torch.Generator().manual_seed(3)
pl.plan(bumpy5, g)
pl2 = ICEMPlanner(ICEMConfig(40, 6, 5, 3), 2, [-1.0, -0.5], [1.0, 1.0]); pl2.load_state_dict(pl.state_dict())
g2 = torch.Generator().set_state(g.get_state())
assert torch.equal(pl2.plan(bumpy5, g2), pl.plan(bumpy5, g))   # a resumed run = the original run
pl.reset(); assert pl.kept.shape == (0, 5, 2) and torch.equal(pl.mean, pl.mid.expand(5, 2))
def icem_actions(seed):
    pl, g = ICEMPlanner(ICEMConfig(40, 6, 5, 3), 2, [-1.0, -0.5], [1.0, 1.0]), torch.Generator().manual_seed(seed)
    return torch.stack([pl.plan(bumpy5, g) for _ in range(3)])
assert torch.equal(icem_actions(0), icem_actions(0)) and not torch.equal(icem_actions(0), icem_actions(1))
with pytest.raises(ValueError, match=r"`d\['kept'\]` must hold 0 or 1 sequences"): pl.load_state_dict({"mean": pl.mean, "kept": torch.zeros(4, 5, 2)})
with pytest.raises(ValueError, match=r"`d\['kept'\]` must be finite and inside"): pl.load_state_dict({"mean": pl.mean, "kept": torch.full((1, 5, 2), 9.0)})
with pytest.raises(ValueError, match="`d` must be a dict with keys 'mean' and 'kept'"): pl.load_state_dict({"mean": pl.mean})
with pytest.raises(TypeError, match="`config` must be a ICEMConfig, got CEMConfig"): ICEMPlanner(CEMConfig(), 1, -1, 1)
with pytest.raises(ValueError, match=r"100000 \* 30 \* 7 = 21,000,000"): ICEMPlanner(ICEMConfig(100_000), 7, -1, 1)
with pytest.raises(ValueError, match="`low` must be < `high`"): ICEMPlanner(ICEMConfig(), 1, 1, -1)
for bad, err, match in [(lambda U: None, TypeError, "got None"), (lambda U: torch.full((len(U),), math.nan), ValueError, "no finite return"),
                        (lambda U: U.sum((1, 2)).to(torch.complex64), TypeError, "real returns"),
                        (lambda U: U.sum(1), ValueError, r"one return per sequence, shape \(40,\)")]:
    with pytest.raises(err, match=match): pl.plan(bad, g)


# %% [markdown]
# ### Check: `none_finite="keep"` changes nothing where nothing can be ranked, and only there
#
# Both planners, fresh random objectives. (1) Every return NaN or $-\infty$: the executed action is the warm-start
# plan's first (the middle of the box after `reset`), the warm start is shifted as after any step, and `nonfinite` counts every
# return. (2) The first iteration all NaN, the rest a quadratic: the planner ranks from the second iteration on and
# still finds the optimum. (3) Some NaN in every iteration: "keep" and "raise" give the same action bit for bit (the
# fallback never fires), and `nonfinite` counts the NaN returns.

# %%
def keep_checks(make, seed):
    g0 = torch.Generator().manual_seed(seed)
    target = torch.rand(1, generator=g0).item() * 1.2 - 0.6
    quad = lambda U: -((U - target) ** 2).sum((1, 2))
    pl = make()
    pl.reset()
    u = pl.plan(lambda U: torch.full((len(U),), math.nan), torch.Generator().manual_seed(seed), none_finite="keep")
    n = pl.last_info["evaluations"]
    assert u.item() == 0.0 and pl.last_info["nonfinite"] == n > 0, (u, pl.last_info)
    assert math.isnan(pl.last_info["best_return"]) and torch.equal(pl.mean, torch.zeros_like(pl.mean))
    calls = []
    def late(U):
        calls.append(len(U))
        return torch.full((len(U),), -math.inf) if len(calls) == 1 else quad(U)
    pl = make()
    u = pl.plan(late, torch.Generator().manual_seed(seed), none_finite="keep")
    assert abs(u.item() - target) < 0.1 and pl.last_info["nonfinite"] == calls[0], (u, target, pl.last_info)
    sizes = []
    def some(U):
        sizes.append(len(U))
        return torch.where(torch.arange(len(U)) % 3 == 0, math.nan, quad(U))
    a, b = make(), make()
    ua = a.plan(some, torch.Generator().manual_seed(seed))
    ub = b.plan(some, torch.Generator().manual_seed(seed), none_finite="keep")
    assert torch.equal(ua, ub) and torch.equal(a.mean, b.mean) and a.last_info == b.last_info
    assert b.last_info["nonfinite"] == sum((n + 2) // 3 for n in sizes[len(sizes) // 2:]), (b.last_info, sizes)

for seed in range(3):
    keep_checks(lambda: CEMPlanner(CEMConfig(200, 20, 5, 4), 1, -1, 1), seed)
    keep_checks(lambda: ICEMPlanner(ICEMConfig(200, 20, 5, 4), 1, -1, 1), seed)
print("none_finite='keep': checked on CEM and iCEM, 3 seeds each")


# %% [markdown]
# ### Check: no action ever leaves the box
#
# The tight box of the CEM check (dimension 2 in $[0.1, 0.1001]$, neither end representable in float32), pushed up for
# 30 steps and down for 30, in float32 and float64, for both execution rules: every proposed sequence, the mean, the
# kept elites and every executed action lie inside the bounds as given. Clipping puts samples exactly on the bound, so
# the best sequence's actions in dimension 1 reach it exactly, and the mean comes within a few hundredths of it.

# %%
def icem_push_run(dtype, execute, steps=60, flip=30, seed=0):
    pl = ICEMPlanner(ICEMConfig(60, 6, 8, 3, execute=execute), 2, low, high, dtype=dtype)
    g, seen, sign, acts = torch.Generator().manual_seed(seed), [], [1.0], []
    def obj(U): seen.append(U.clone()); return sign[0] * U.sum((1, 2))
    for k in range(steps):
        if k == flip: sign[0] = -1.0
        acts.append(pl.plan(obj, g))
        seen += [pl.mean[None], pl.kept]
    return pl, torch.cat(seen), torch.stack(acts)

for dtype in (torch.float32, torch.float64):
    for execute in EXECUTE:
        pl, X, A = icem_push_run(dtype, execute)
        lo, hi = torch.from_numpy(low), torch.from_numpy(high)
        for Z in (X, A):
            assert Z.dtype == dtype and ((Z >= pl.low) & (Z <= pl.high)).all()
            assert ((Z.double() >= lo) & (Z.double() <= hi)).all()
        gap = pl.high[0] - A[20:30, 0]   # dimension 1, pushed up for 30 steps
        assert (gap == 0).all() if execute == "best" else gap.max() < 0.05
        print(f"{str(dtype):13} execute={execute}: {len(X):,} sequences inside; steps 20-29 within "
              f"{(pl.high - A[20:30]).max().item():.1e} of high, steps 50-59 within {(A[50:] - pl.low).max().item():.1e} of low")

# %% [markdown]
# ### Check: the LQR optimum
#
# The LQR problem of the CEM checks, run the same way (model-predictive control, 10 warm-started steps from the 6
# start states, 3 seeds), at iCEM's default 100/10/30/3 and with the light planner's horizon, 100/10/20/3: 254
# sequences per step each, against CEM's 300 at 100/10/·/3 and 2,500 at the paper's setting.

# %%
icem_settings = {"iCEM 100/10/30/3": ICEMConfig(100, 10, 30, 3), "iCEM 100/10/20/3": ICEMConfig(100, 10, 20, 3)}
mpc_icem = {name: mpc_errors(cfg, planner=ICEMPlanner) for name, cfg in icem_settings.items()}
print(f"{'setting':21} {'evals':>5} {'|u0 - u*| cold: median':>23} {'warm: median':>13} {'max':>6} {'cost / optimal: median':>23}")
for name, (cold, warm, ratio) in {**mpc_icem, **mpc}.items():
    cfg = {**icem_settings, **run_settings}[name]
    print(f"{name:21} {evaluations_per_step(cfg):5} {np.median(cold):23.3f} {np.median(warm):13.3f} {warm.max():6.3f} {np.median(ratio):23.3f}")
med_i = {name: np.median(w) for name, (_, w, _) in mpc_icem.items()}
cold_i = {name: np.median(c) for name, (c, _, _) in mpc_icem.items()}
cost_i = {name: np.median(r) for name, (_, _, r) in mpc_icem.items()}
assert 0.15 < med_i["iCEM 100/10/30/3"] < 0.55 and 0.1 < med_i["iCEM 100/10/20/3"] < 0.4
assert cost_i["iCEM 100/10/30/3"] < 1.25 and cost_i["iCEM 100/10/20/3"] < 1.15
assert min(cold_i.values()) > 0.6   # started cold, coloured noise misses the optimum's sharp first steps (below)

# %% [markdown]
# Warm-started, as the agent runs it, iCEM with 254 sequences a step plans about as well as CEM with 300: over the 4
# sets of 3 seeds (seeds 0–11) its executed actions are a median 0.30–0.40 off the optimum at horizon 30 (CEM
# 100/10/30/3: 0.33–0.46) and 0.21–0.27 at horizon 20 (CEM 100/10/20/3: 0.25–0.29), and the closed loop costs 8–15% and
# 5–7% more than the optimal controller (CEM: 8–19% and 5–7%). The bounds asserted above are 1.3 to 1.5 times the
# largest of those medians. Started cold, though, its first action is off by about 1 (0.9 to 1.3 over the 12 seeds;
# CEM's 0.3 to 0.6). The optimal sequence here starts with a sharp step, $u^\star_{0:4} = (-2.76, -2.03, -1.42, -0.91,
# -0.50)$ from $x_0 = (1, 0)$, and noise with a $1/f^2$ spectrum has little power at the high frequencies such a step needs:
# even with 500 samples and 20 iterations (below) the coloured search settles on a smoother sequence whose first action
# is $-1.55$, and white noise ($\beta = 0$) gets closer. The warm start supplies the shape that the noise cannot, which is
# why the warm steps recover. So $\beta$ is a setting to choose per task, as Pinneri et al. did; a task whose good
# actions change quickly wants a smaller $\beta$.

# %%
x0 = np.array([1.0, 0.0])
lqr_objective = lambda U: rollout_return(lin_step, lqr_reward, torch.tensor(x0, dtype=torch.float32), U)
u_star = -(riccati_gains(30)[0] @ x0).item()
first = {}
for beta in (2.0, 0.0):
    pl = ICEMPlanner(ICEMConfig(500, 50, 30, 20, noise_beta=beta), 1, -5.0, 5.0)
    first[beta] = pl.plan(lqr_objective, torch.Generator().manual_seed(0)).item()
    print(f"iCEM 500/50/30/20, beta {beta}: first action {first[beta]:+.3f} (optimum {u_star:+.3f}), best return "
          f"{pl.last_info['best_return']:.3f}")
assert abs(first[2.0] - u_star) > 0.5 > abs(first[0.0] - u_star)

# %% [markdown]
# ## Speed
#
# One planning step costs `iterations` × `horizon` sequential model calls on `popsize` rows. `bench_planning` times a
# step with the paper's settings whose objective rolls out a plain torch MLP of the paper's size — 2 hidden layers of
# 200 SiLU units for the cart-pole and the pendulum, 4 for the reacher and the pusher, input $d_s + d_a$, output the
# change of state, the planning reward of `03_envs` — against a **bare** forward pass of the same network: the same
# number of sequential calls (iterations × horizon) on the same batch (popsize rows), nothing else. The ratio is the
# planner's overhead: sampling, sorting, the rollout's concatenations and the reward. Target: $\le 1.5\times$.
# It can be measured with 1 and 2 torch threads and, with `busy=True`, again while a background process spins a numpy
# matrix product on one core. Planning and bare passes alternate, and the median of `steps` steps is reported.
# `bench_planning` itself lives with the other benchmarks in `ksrl.bench` ([91_bench](91_bench.ipynb)): it needs the
# tasks, and the planner does not.

# %%
#| export
_MLP_LAYERS = {"cartpole": 2, "pendulum": 2, "reacher": 4, "pusher": 4}  # hidden layers of the paper's networks

def _bench_mlp(d_in: int, d_out: int, hidden: int, layers: int, seed: int = 0) -> torch.nn.Module:
    "A plain MLP: `layers` hidden layers of `hidden` SiLU units."
    torch.manual_seed(seed)
    mods, d = [], d_in
    for _ in range(layers):
        mods += [torch.nn.Linear(d, hidden), torch.nn.SiLU()]
        d = hidden
    return torch.nn.Sequential(*mods, torch.nn.Linear(d, d_out)).eval()


# %% [markdown]
# A short run (2 steps, cart-pole, 1 thread — 2 threads can take seconds per step on a loaded machine; its ratio is
# printed, not asserted: it depends on the machine and its load):

# %%
from ksrl.bench import bench_planning

# %%
rows = bench_planning("cartpole", steps=2, threads=(1,))
assert [(r["threads"], r["load"], r["iterations"]) for r in rows] == [(1, "idle", 5)]
assert all(r["plan_ms"] > 0 and r["bare_ms"] > 0 for r in rows)
with pytest.raises(ValueError, match="`env` must be 'all' or among"): bench_planning("acrobot")


# %% [markdown]
# ### How far from this CPU's limit
#
# A bare forward pass is itself a few matrix products: `popsize` rows of $d_s + d_a$ inputs into 200 units, then
# 200 × 200 per further hidden layer, then into $d_s$ outputs, $2P\,(d_{in}\cdot 200 + (L-1)\cdot 200^2 + 200\,d_s)$
# floating-point operations. `bench_forward` times the network's forward pass, the same matrix products alone (no bias,
# no activation, into preallocated outputs), and one large square product (1024 × 1024 × 1024), this machine's
# matrix-product rate when nothing but arithmetic limits it, all in one run, and reports their rates and ratios: the
# forward pass over the bare products is the cost of biases, activations and allocation; the bare products over the
# large one is what the small shapes cost in arithmetic efficiency.

# %%
#| export
def _median_time(f, repeats: int, number: int) -> float:
    "Median over `repeats` of the time of one call of `f` (averaged over `number` calls)."
    f()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(number): f()
        times.append((time.perf_counter() - t0) / number)
    return statistics.median(times)

def bench_forward(popsize: int = 500, d_in: int = 5, d_out: int = 4, hidden: int = 200, layers: int = 2,
                  repeats: int = 7, number: int = 20, square: int = 1024) -> dict:
    """GFLOP/s of an MLP forward pass on popsize rows, of its bare
    matrix products, and of a square product; ratios printed."""
    for name, v in dict(popsize=popsize, d_in=d_in, d_out=d_out, hidden=hidden, layers=layers, repeats=repeats,
                        number=number, square=square).items():
        if not is_int(v) or v < 1: raise ValueError(f"`{name}` must be a positive integer, got {v!r}")
    net = _bench_mlp(d_in, d_out, hidden, layers)
    weights = [m.weight.detach().T.contiguous() for m in net if isinstance(m, torch.nn.Linear)]
    x = torch.randn(popsize, d_in, generator=torch.Generator().manual_seed(0))
    outs = [torch.empty(popsize, w.shape[1]) for w in weights]
    def bare():
        h = x
        for w, o in zip(weights, outs): h = torch.mm(h, w, out=o)
    big = torch.randn(square, square, generator=torch.Generator().manual_seed(1))
    big_out = torch.empty(square, square)
    flops = 2 * popsize * sum(w.shape[0] * w.shape[1] for w in weights)
    with torch.inference_mode():
        t_net = _median_time(lambda: net(x), repeats, number)
        t_mm = _median_time(bare, repeats, number)
        t_big = _median_time(lambda: torch.mm(big, big, out=big_out), repeats, max(1, number // 10))
    res = dict(popsize=popsize, d_in=d_in, layers=layers, threads=torch.get_num_threads(),
               net_gflops=flops / t_net / 1e9, bare_gflops=flops / t_mm / 1e9,
               square_gflops=2 * square ** 3 / t_big / 1e9, net_us=1e6 * t_net, bare_us=1e6 * t_mm)
    res.update(net_over_bare=t_net / t_mm, square_over_bare=res["square_gflops"] / res["bare_gflops"])
    print(f"popsize {popsize} x {d_in} -> {layers} x {hidden} -> {d_out}, {res['threads']} thread(s): "
          f"forward {res['net_us']:.0f} µs "
          f"({res['net_gflops']:.1f} GFLOP/s), bare products {res['bare_us']:.0f} µs ({res['bare_gflops']:.1f}), "
          f"{square}^3 product {res['square_gflops']:.1f} GFLOP/s; forward / bare {res['net_over_bare']:.2f}, "
          f"square rate / bare rate {res['square_over_bare']:.2f}")
    return res


# %% [markdown]
# At the light planner's population (100 rows) and the paper's cart-pole population (500 rows), cart-pole's input
# $d_s + d_a = 5$ and 2 hidden layers; small repeat counts, so the numbers are printed, not asserted — only that the
# measurement ran:

# %%
fw = [bench_forward(P, repeats=3, number=10, square=512) for P in (100, 500)]
assert all(r["net_gflops"] > 0 and r["bare_gflops"] > 0 and r["square_gflops"] > 0 for r in fw)
with pytest.raises(ValueError, match="`popsize` must be a positive integer"): bench_forward(0)

# %% [markdown]
# The full measurement (every task's shapes, more repeats) is
# `.venv/bin/python -c "from ksrl.planning import bench_forward; [bench_forward(P, d, o, layers=L, repeats=21) for P, d, o, L in [(500, 5, 4, 2), (100, 4, 3, 2), (400, 24, 17, 4), (500, 27, 20, 4)]]"`.
# Run once with 11 repeats on the 2-core development machine (1 thread, other sessions' jobs running), it gave:
#
# | shapes (popsize × input → layers × 200 → output) | forward pass | bare products | 1024³ product | forward / bare | square / bare |
# |---|---|---|---|---|---|
# | cart-pole 500 × 5 → 2 → 4 | 796 µs, 53 GFLOP/s | 656 µs, 64 GFLOP/s | 79 GFLOP/s | 1.21 | 1.24 |
# | pendulum 100 × 4 → 2 → 3 | 218 µs, 38 GFLOP/s | 153 µs, 54 GFLOP/s | 80 GFLOP/s | 1.42 | 1.47 |
# | reacher 400 × 24 → 4 → 17 | 1,785 µs, 57 GFLOP/s | 1,279 µs, 80 GFLOP/s | 84 GFLOP/s | 1.40 | 1.05 |
# | pusher 500 × 27 → 4 → 20 | 2,144 µs, 60 GFLOP/s | 1,603 µs, 81 GFLOP/s | 83 GFLOP/s | 1.34 | 1.02 |
#
# So at these shapes the matrix products already run at 65–98% of the rate of a large product; biases, activations
# and allocation add 21–42%; and the planner adds its own 3–39% on top (with 1 thread, in the benchmark notebook's table). A planning step is within about a
# factor 2 of what this CPU's arithmetic allows for the samples it scores: fewer samples (iCEM) is the remaining lever.

# %% [markdown]
# Measured on the 2-core development machine with 1 and 2 torch threads, quiet and beside a busy process, a planning
# step stays within the 1.5× target with 1 thread and collapses with 2 when the other core is taken, which is why the
# agents plan with one thread; the table and its reading are in [the benchmark notebook](91_bench.ipynb).

# %% [markdown]
# ## The comparison on the four tasks
#
# The planners above, in the agent they were built for: MPC-PSRL with the oracle reward on the four tasks, tuning seeds
# 0–2, the paper's episode budgets (the pusher: 50 episodes), with
#
# * `cem-paper`: CEM at the paper's settings (`CEM_DEFAULTS`: 500/50/30/5 on the cart-pole, 400/40/25/5 on the reacher);
# * `cem-light`: CEM at 100/10/20/3;
# * `icem-100` and `icem-50`: iCEM at the paper's horizon with a first population of 100 (10 elites) or 50 (5 elites),
#   3 iterations;
# * on the 7-DOF tasks also `icem-200` (200, 20 elites: 507 sequences a step), added once the reacher had shown that
#   `icem-100` falls short there.
#
# The runs are two specs, `specs/planners.toml` (cart-pole, pendulum) and `specs/planners-7dof.toml` (reacher, pusher):
# `ksrl sweep specs/planners.toml` writes each run to `results/agents/planners/<task>/<variant>/s<seed>/`. The paper's
# CEM costs hours a run on the 7-DOF tasks, so it has 2 seeds there. This section reads whatever runs are finished when
# the notebook is executed — a run counts once its `metrics.csv` holds every planned episode (episode 0 is the random
# one, then `episodes` planned ones, the count read from its `config.json`) — and prints the rest as not run yet.
#
# "Model evaluations per step" is the agent's `evaluations` column: the action sequences the planner scored per step,
# each one rollout of `horizon` model steps (so the model's forward passes per step, `fwd/step` in the table, are that
# times the horizon $T$). The return of a seed is its mean over all planned episodes; "last 5" is the mean of its
# last 5 planned episodes; the planning time is the episode's `plan_s` over its `steps`, the median over the planned
# episodes of every finished seed, measured in the same runs (on a shared 2-core machine, so comparable within a task
# only roughly).
#
# **The rule.** A cheaper planner should give MPC-PSRL "a return within the seeds' spread of the paper-CEM runs, or
# better" at no more than a third of the paper CEM's model evaluations per step. We read that as follows. Let
# $\bar R$ be a variant's mean over its $n$ seeds of their returns $R_i$, and $\bar R_c$, $n_c$, $R_{c,j}$ the paper
# CEM's. The variant **keeps MPC-PSRL's return** when
# $$\bar R \ge \bar R_c - s_p, \qquad
#   s_p^2 = \frac{\sum_i (R_i - \bar R)^2 + \sum_j (R_{c,j} - \bar R_c)^2}{n + n_c - 2},$$
# the pooled standard deviation over seeds of the two groups (undefined, and so not met, with fewer than three seeds
# in all). It **qualifies** when it keeps the return at $\le \tfrac13$ of the paper CEM's evaluations per step. The
# planner chosen on a task is the cheapest qualifying one (ties: the higher return); when none qualifies, or the paper
# CEM has not run there yet, the paper CEM stays. The claims experiments use this choice, the same planner for every
# algorithm on a task.

# %%
#| export
import csv, json
from pathlib import Path

PAPER_CEM = "cem-paper"  # the comparison's run folder name of CEM at the paper's settings (CEM_DEFAULTS)

def read_planner_run(folder) -> dict | None:
    """A run folder's planned episodes (metrics.csv, config.json): returns, sequences scored and planning ms per step.
    `finished` when metrics.csv holds episodes 1 .. the config's `episodes`; None when either file is missing or
    unreadable."""
    folder = Path(folder)
    try:
        meta = json.loads((folder / "config.json").read_text())
        with open(folder / "metrics.csv", newline="") as f: rows = list(csv.DictReader(f))
        cfg = meta.get("config", meta)
        n = int(cfg["episodes"])
        episode = lambda r: int(float(r["episode"]))
        planned = sorted((r for r in rows if 1 <= episode(r) <= n), key=episode)
        returns = [float(r["return"]) for r in planned]
        evals = [float(r["evaluations"]) for r in planned]
        plan_ms = [1e3 * float(r["plan_s"]) / float(r["steps"]) for r in planned]
    except (OSError, ValueError, KeyError, TypeError, ZeroDivisionError): return None
    planner = cfg.get("planner", "cem")
    sub = cfg.get(planner) or {}
    finished = [episode(r) for r in planned] == list(range(1, n + 1))
    return dict(folder=str(folder), seed=cfg.get("seed"), episodes=n, done=len(planned), finished=finished,
                planner=planner, popsize=sub.get("popsize"), elites=sub.get("elites"), horizon=sub.get("horizon"),
                iterations=sub.get("iterations"), returns=returns, plan_ms=plan_ms,
                mean=float(np.mean(returns)) if returns else math.nan,
                last5=float(np.mean(returns[-5:])) if returns else math.nan,
                evaluations=float(np.median(evals)) if evals else math.nan)

def planner_runs(root) -> dict:
    "{task: {variant: [runs, by seed]}} of every readable run folder `root`/<task>/<variant>/s<seed>/, finished or not."
    out = {}
    for m in sorted(Path(root).glob("*/*/s*/metrics.csv")):
        run = read_planner_run(m.parent)
        if run is not None: out.setdefault(m.parents[2].name, {}).setdefault(m.parents[1].name, []).append(run)
    for variants in out.values():
        for runs in variants.values(): runs.sort(key=lambda r: (r["seed"] is None, r["seed"]))
    return out

def planner_table(root, expected: dict | None = None) -> dict:
    """{task: [one row per variant]} from the finished runs under `root` (`planner_runs`): seeds finished, the seeds'
    returns (mean over planned episodes), their mean and sd (ddof 1), last-5 mean, evaluations and planning ms per step.
    Variants of `expected` ({task: [variants]}) with no finished run get a row with `seeds == []` (not run yet);
    unfinished runs are listed in `running` as (seed, episodes done, episodes planned). Rows: most evaluations first."""
    runs, table = planner_runs(root), {}
    for task in dict.fromkeys([*(expected or {}), *runs]):
        variants = runs.get(task, {})
        rows = []
        for v in dict.fromkeys([*(expected or {}).get(task, []), *variants]):
            fin = [r for r in variants.get(v, []) if r["finished"]]
            means = [r["mean"] for r in fin]
            first = fin[0] if fin else {}
            running = [(r["seed"], r["done"], r["episodes"]) for r in variants.get(v, []) if not r["finished"]]
            rows.append(dict(variant=v, seeds=[r["seed"] for r in fin], seed_means=means,
                             mean=float(np.mean(means)) if fin else math.nan,
                             sd=float(np.std(means, ddof=1)) if len(fin) > 1 else math.nan,
                             last5=float(np.mean([r["last5"] for r in fin])) if fin else math.nan,
                             evaluations=float(np.median([r["evaluations"] for r in fin])) if fin else math.nan,
                             plan_ms=float(np.median([t for r in fin for t in r["plan_ms"]])) if fin else math.nan,
                             episodes=first.get("episodes"), planner=first.get("planner"),
                             settings=tuple(first.get(k) for k in ("popsize", "elites", "horizon", "iterations")),
                             running=running))
        rows.sort(key=lambda r: (not r["seeds"], -r["evaluations"] if r["seeds"] else 0))
        table[task] = rows
    return table

def pooled_sd(a, b) -> float:
    "Pooled sd of two samples: sqrt((both groups' squared deviations) / (n_a + n_b - 2)); nan below 3 values."
    a, b = np.asarray(a, float), np.asarray(b, float)
    dof = len(a) + len(b) - 2
    if dof < 1 or len(a) == 0 or len(b) == 0: return math.nan
    return math.sqrt((((a - a.mean()) ** 2).sum() + ((b - b.mean()) ** 2).sum()) / dof)

def choose_planner(rows, reference: str = PAPER_CEM, share: float = 1 / 3) -> dict:
    """The planner for one task from its `planner_table` rows. A variant keeps the return when its mean is at least the
    reference's mean minus the pooled seed sd of the two; it qualifies when it also scores <= `share` of the reference's
    evaluations per step. The choice: the cheapest qualifying variant (ties: the higher mean), else the reference.
    Returns dict(choice, decided (False: the reference has not run), reason,
    checks {variant: dict(threshold, keeps, cheap, qualifies)})."""
    if not (isinstance(share, numbers.Real) and 0 < share <= 1):
        raise ValueError(f"`share` must be in (0, 1], got {share!r}")
    ref = next((r for r in rows if r["variant"] == reference and r["seeds"]), None)
    if ref is None:
        return dict(choice=reference, decided=False, checks={},
                    reason=f"{reference} has not run here yet: no decision, {reference} kept")
    checks = {}
    for r in rows:
        if r is ref or not r["seeds"]: continue
        threshold = ref["mean"] - pooled_sd(r["seed_means"], ref["seed_means"])   # nan (not met) below 3 seeds in all
        cheap = bool(r["evaluations"] <= share * ref["evaluations"] * (1 + 1e-12))           # to float rounding
        keeps = bool(r["mean"] >= threshold)
        checks[r["variant"]] = dict(threshold=threshold, keeps=keeps, cheap=cheap, qualifies=keeps and cheap)
    good = [r for r in rows if checks.get(r["variant"], {}).get("qualifies")]
    if not good:
        return dict(choice=reference, decided=True, checks=checks,
                    reason=f"no variant keeps the return at <= {share:.3g} of {reference}'s evaluations: "
                           f"{reference} kept")
    best = min(good, key=lambda r: (r["evaluations"], -r["mean"]))
    return dict(choice=best["variant"], decided=True, checks=checks,
                reason=f"the cheapest qualifying: {best['evaluations']:.0f} evaluations per step, "
                       f"{best['evaluations'] / ref['evaluations']:.1%} of {reference}'s {ref['evaluations']:.0f}")


# %% [markdown]
# ### Check: the reading and the rule on a synthetic folder
#
# Fresh run folders in a temporary directory, with returns chosen so that each branch of the rule is taken: on the
# first task iCEM at 126 evaluations keeps the return (the pooled sd of seeds (98, 104) and (100, 110) is
# $\sqrt{(18 + 50)/2} = 5.83$, so the bar is $105 - 5.83 = 99.17$, and its mean is 101), a variant at 900 evaluations
# keeps it but costs more than a third of 2,500, one at exactly a third qualifies but costs more than the cheapest, and
# an unfinished run and a run without its config are not counted; on the second the paper CEM has not run; on the
# third nothing keeps the return.

# %%
def fake_run(root, task, variant, seed, returns, evaluations, episodes=None, planner="cem", plan_s=2.0, steps=200):
    "A run folder with metrics.csv (episode 0 random, then `returns`) and config.json planning `episodes` episodes."
    d = Path(root) / task / variant / f"s{seed}"
    d.mkdir(parents=True)
    lines = ["episode,return,plan_s,steps,evaluations", f"0,-1.0,0.0,{steps},0.0"]
    lines += [f"{k},{r},{plan_s},{steps},{evaluations}" for k, r in enumerate(returns, 1)]
    (d / "metrics.csv").write_text("\n".join(lines) + "\n")
    sub = dict(popsize=50, elites=5, horizon=30, iterations=3)
    (d / "config.json").write_text(json.dumps(dict(config=dict(episodes=episodes or len(returns), seed=seed,
                                                               planner=planner, **{planner: sub}))))

import tempfile
with tempfile.TemporaryDirectory() as tmp:
    for s, m in enumerate((100, 110)): fake_run(tmp, "a", "cem-paper", s, [m, m - 1, m + 1] * 2, 2500)
    for s, m in enumerate((98, 104)): fake_run(tmp, "a", "icem-50", s, [m] * 6, 126, planner="icem", plan_s=s + 1)
    fake_run(tmp, "a", "icem-50", 2, [0.0] * 3, 126, episodes=6, planner="icem")   # unfinished: not counted
    for s, m in enumerate((120, 130)): fake_run(tmp, "a", "third", s, [m] * 6, 2500 / 3)
    for s, m in enumerate((120, 130)): fake_run(tmp, "a", "cem-900", s, [m] * 6, 900)
    fake_run(tmp, "a", "broken", 0, [1.0] * 6, 100)
    (Path(tmp) / "a" / "broken" / "s0" / "config.json").unlink()
    for s in range(2): fake_run(tmp, "b", "icem-50", s, [1.0] * 4, 126, planner="icem")
    for s, m in enumerate((-60, -64)): fake_run(tmp, "c", "cem-paper", s, [m] * 5, 2000)
    for s, m in enumerate((-80, -90)): fake_run(tmp, "c", "icem-50", s, [m] * 5, 126, planner="icem")
    syn = planner_table(tmp, expected={"a": ["cem-paper", "icem-100"], "d": ["cem-paper"]})
a = {r["variant"]: r for r in syn["a"]}
assert list(syn) == ["a", "d", "b", "c"]
assert [r["variant"] for r in syn["a"]][:4] == ["cem-paper", "cem-900", "third", "icem-50"]
assert a["icem-50"]["seeds"] == [0, 1] and a["icem-50"]["running"] == [(2, 3, 6)] and a["icem-100"]["seeds"] == []
assert "broken" not in a and syn["d"][0]["seeds"] == []                                # no config / nothing run
assert a["cem-paper"]["seed_means"] == [100, 110] and a["cem-paper"]["last5"] == 105 and a["icem-50"]["mean"] == 101
assert abs(a["cem-paper"]["sd"] - math.sqrt(50)) < 1e-12 and a["icem-50"]["plan_ms"] == 1e3 * 1.5 / 200
assert abs(pooled_sd([98, 104], [100, 110]) - math.sqrt(34)) < 1e-12 and math.isnan(pooled_sd([1.0], [2.0]))
ca, cb, cc = (choose_planner(syn[t]) for t in "abc")
assert ca["choice"] == "icem-50" and ca["checks"]["third"]["qualifies"] and not ca["checks"]["cem-900"]["cheap"]
assert abs(ca["checks"]["icem-50"]["threshold"] - (105 - math.sqrt(34))) < 1e-12
assert cb == dict(choice="cem-paper", decided=False, checks={}, reason=cb["reason"]) and "not run" in cb["reason"]
assert cc["choice"] == "cem-paper" and cc["decided"] and not cc["checks"]["icem-50"]["keeps"]
just_below = [dict(r, seed_means=[98 - 1.9, 104 - 1.9], mean=101 - 1.9) if r["variant"] == "icem-50" else r
              for r in syn["a"] if r["variant"] in ("cem-paper", "icem-50")]                # 99.1 < 105 - 5.83
assert choose_planner(just_below)["choice"] == "cem-paper"
with pytest.raises(ValueError, match="`share` must be in"): choose_planner(syn["a"], share=0)
print({t: (c["choice"], c["reason"]) for t, c in zip("abc", (ca, cb, cc))})

# %% [markdown]
# ### The runs
#
# The tables, the choice on each task and one figure per task, from the committed runs (`planned_variants` reads the
# two specs, so that a variant nobody has run yet still gets its row):

# %%
import subprocess, tomllib
import matplotlib.ticker
import ksrl

REPO = Path(ksrl.__file__).resolve().parents[1]
TASKS = ["cartpole", "pendulum", "reacher", "pusher"]

def planned_variants(specs) -> dict:
    "{task: {variant: seeds planned}} over the grids of the sweep specs `specs` (TOML files)."
    planned = {}
    for spec in specs:
        for grid in tomllib.loads(Path(spec).read_text())["grid"]:
            for task in grid["tasks"]:
                for v in grid["variants"]:
                    planned.setdefault(task, {}).setdefault(v["name"], 0)
                    planned[task][v["name"]] += len(grid["seeds"])
    return planned

def print_planner_table(task: str, rows: list, choice: dict, planned: dict):
    "One task's table (finished runs; the rest `not run yet`) and its decision."
    print(f"{task}: MPC-PSRL, oracle reward; return = mean over the planned episodes of each seed")
    print(f"  {'variant':10} {'planner N/K/T/it':18} {'seeds':>6} {'eval/step':>9} {'fwd/step':>8}"
          f" {'return mean ± sd':>18}"
          f"  {'each seed':26} {'last 5':>8} {'ms/step':>8}  rule")
    for r in rows:
        head = f"  {r['variant']:10}"
        if not r["seeds"]:
            run = "; running: " + ", ".join(f"s{s} at {d}/{n}" for s, d, n in r["running"]) if r["running"] else ""
            print(f"{head} not run yet ({planned.get(r['variant'], '?')} seeds planned{run})")
            continue
        c = choice["checks"].get(r["variant"])
        rule = ("paper CEM" if r["variant"] == PAPER_CEM else "-" if c is None else
                f"{'keeps' if c['keeps'] else 'below'} (bar {c['threshold']:.1f}), {'<=' if c['cheap'] else '>'} 1/3")
        sd = f"{r['sd']:.1f}" if math.isfinite(r["sd"]) else "-"
        n, k, t, it = r["settings"]
        extra = f" (+{len(r['running'])} running)" if r["running"] else ""
        print(f"{head} {r['planner'] + f' {n}/{k}/{t}/{it}':18} {len(r['seeds'])}/{planned.get(r['variant'], '?'):<4}"
              f" {r['evaluations']:9.0f} {r['evaluations'] * t:8.0f} {r['mean']:10.1f} ± {sd:>6}"
              f"  {' '.join(f'{m:.1f}' for m in r['seed_means']):26} {r['last5']:8.1f} {r['plan_ms']:8.1f}"
              f"  {rule}{extra}")
    short = [f"{r['variant']} {len(r['seeds'])} of {planned[r['variant']]}" for r in rows
             if r["seeds"] and len(r["seeds"]) < planned.get(r["variant"], 0)]
    note = f"; provisional, seeds finished: {', '.join(short)}" if short and choice["decided"] else ""
    print(f"  choice: {choice['choice']} ({choice['reason']}{note})")

def plot_planners(task: str, rows: list, share: float = 1 / 3):
    "Return (seeds: dots; mean ± sd: a marker, a bar) against model evaluations per step, log x; paper CEM marked."
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    ref = next((r for r in rows if r["variant"] == PAPER_CEM and r["seeds"]), None)
    done = [r for r in rows if r["seeds"]]
    for i, r in enumerate(done):
        is_ref = r is ref
        colour = {PAPER_CEM: "C3", "cem-light": "C2", "icem-100": "C0", "icem-50": "C1"}.get(r["variant"], f"C{4 + i}")
        ax.scatter([r["evaluations"]] * len(r["seeds"]), r["seed_means"], s=16, color=colour, alpha=0.45, zorder=2)
        ax.errorbar(r["evaluations"], r["mean"], yerr=r["sd"] if math.isfinite(r["sd"]) else None,
                    fmt="D" if is_ref else "o", ms=9 if is_ref else 7, capsize=4, color=colour, zorder=3,
                    label=f"{r['variant']}{' (the paper CEM)' if is_ref else ''}, {len(r['seeds'])} seeds")
        ax.annotate(f"{r['evaluations']:,.0f}", (r["evaluations"], r["mean"]), xytext=(6, 4),
                    textcoords="offset points", fontsize=7, color=colour)
    if ref is not None:
        ax.axvline(share * ref["evaluations"], color="grey", ls="--", lw=1, label="1/3 of the paper CEM's evaluations")
        ax.axhline(ref["mean"], color="C3", ls=":", lw=1)
    else:
        ax.text(0.02, 0.03, f"the paper CEM ({PAPER_CEM}): not run yet", transform=ax.transAxes, fontsize=8, color="C3")
    ax.set_xscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlim(min(r["evaluations"] for r in done) / 1.5, max(r["evaluations"] for r in done) * 1.5)
    ax.set_xlabel("model evaluations per step (sequences scored), log scale")
    ax.set_ylabel("return, mean over planned episodes")
    ax.set_title(f"{task}: MPC-PSRL's return against the planner's model evaluations per step\n"
                 f"(dots: seeds; markers and bars: mean ± sd over seeds)", fontsize=10)
    ax.legend(fontsize=7, loc="best", framealpha=0.8)
    plt.show()

planned = planned_variants([REPO / "specs" / "planners.toml", REPO / "specs" / "planners-7dof.toml"])
table = planner_table(REPO / "results" / "agents" / "planners", expected={t: list(planned.get(t, {})) for t in TASKS})
choices = {}
for task in TASKS:
    rows = table.get(task, [])
    if not any(r["seeds"] for r in rows):
        print(f"{task}: not run yet (no finished run)\n")
        continue
    choices[task] = choose_planner(rows)
    print_planner_table(task, rows, choices[task], planned.get(task, {}))
    print()
tracked = set(subprocess.run(["git", "ls-files", "results/agents/planners"], cwd=REPO, capture_output=True,
                             text=True).stdout.split())
new = [f"{t}/{r['variant']}/s{s}" for t in TASKS for r in table.get(t, []) for s in r["seeds"]
       if f"results/agents/planners/{t}/{r['variant']}/s{s}/metrics.csv" not in tracked]
print(f"finished runs read: {sum(len(r['seeds']) for rows in table.values() for r in rows)}; not yet committed: "
      f"{', '.join(new) if new else 'none'}")
print("planner per task:", {t: choices[t]["choice"] if t in choices else f"{PAPER_CEM} (not run yet)" for t in TASKS})

# %%
for task in TASKS:
    if any(r["seeds"] for r in table.get(task, [])): plot_planners(task, table[task])
    else: print(f"{task}: not run yet, no figure")

# %% [markdown]
# What the runs read at this execution say (all of them committed, as printed above the choice):
#
# * **Cart-pole.** The paper CEM's 3 seeds return 186.5, 186.3 and 172.7 (mean 181.8 ± 7.9). Every lighter planner
#   keeps the return: the bar for iCEM at 126 sequences a step is 174.6 and its mean 181.9 (last 5: 200.0, the paper
#   CEM's 199.8). The cheapest, iCEM 50/5/30/3 at 126 sequences a step (5.0% of the paper CEM's 2,500, a twentieth), is
#   chosen.
# * **Pendulum.** The paper's CEM here is 100/5/20/5 and its early stop (`min_var`) ends some steps before the fifth
#   iteration: 480 sequences a step. Its 3 seeds return −1222.3, −1021.4 and −944.4 (mean −1062.7 ± 143.5), below every
#   lighter planner (CEM light −896.0, iCEM −494.0 and −454.3). CEM light, at 300, costs more than a third of 480; iCEM
#   at 126 (26.2%) qualifies and is chosen.
# * **Reacher.** The paper's CEM (400/40/25/5, 2,000 sequences a step) returns −46.1 and −39.7 on its 2 seeds (mean
#   −42.9 ± 4.5). The two iCEM budgets first planned fall short of it: iCEM at 254 sequences returns −55.8 ± 5.9 (bar
#   −48.4), iCEM at 126 −99.4, and the light CEM, which beats the paper CEM on the cart-pole, fails here (−138.7). The
#   third budget, iCEM at 507 sequences a step (200/20/25/3, 25.3% of the paper CEM's evaluations — a quarter, not the
#   tenth the issue aimed for), returns −37.7 ± 4.6 (−42.9, −36.0, −34.3), above the paper CEM on both seeds both ran
#   (−42.9 against −46.1, −36.0 against −39.7), at 74 ms a step against 305: it is chosen.
# * **Pusher** (50 episodes, the issue's minimum). The paper's CEM (500/50/25/5, 2,500 sequences a step) returns −115.7
#   and −102.1 (mean −108.9 ± 9.7), at 331 ms a step. iCEM at 254 sequences a step (100/10/25/3, 10.2% of the paper
#   CEM's evaluations: the tenth the issue aimed for) returns −113.3 ± 3.3 (−114.6, −115.9, −109.6), above the bar
#   of −115.1, at 54 ms a step, and is chosen; iCEM at 507 also keeps the return (−112.5), while iCEM at 126 (−121.8)
#   and the light CEM (−121.1) fall below it. The caveat: with 2 paper-CEM seeds 13.6 apart the pooled spread is wide;
#   every iCEM-254 seed lies between the paper CEM's two, and its mean is 4.4 below theirs (the last 5 episodes:
#   −104.8 against −102.3).

# %%
#| hide
# the numbers the text above quotes (it must change when the committed runs do)
_r = {t: {r["variant"]: r for r in table.get(t, [])} for t in TASKS}
assert [round(x, 1) for x in _r["cartpole"][PAPER_CEM]["seed_means"]] == [186.5, 186.3, 172.7]
assert round(_r["cartpole"]["icem-50"]["mean"], 1) == 181.9 and choices["cartpole"]["choice"] == "icem-50"
assert round(choices["cartpole"]["checks"]["icem-50"]["threshold"], 1) == 174.6
assert [round(x, 1) for x in _r["pendulum"][PAPER_CEM]["seed_means"]] == [-1222.3, -1021.4, -944.4]
assert round(_r["pendulum"][PAPER_CEM]["evaluations"]) == 480 and choices["pendulum"]["choice"] == "icem-50"
assert [round(_r["pendulum"][v]["mean"], 1) for v in ("cem-light", "icem-100", "icem-50")] == [-896.0, -494.0, -454.3]
assert [round(x, 1) for x in _r["reacher"][PAPER_CEM]["seed_means"]] == [-46.1, -39.7]
assert [round(_r["reacher"][v]["mean"], 1) for v in ("icem-100", "icem-50", "cem-light")] == [-55.8, -99.4, -138.7]
assert [round(x, 1) for x in _r["reacher"]["icem-200"]["seed_means"]] == [-42.9, -36.0, -34.3]
assert choices["reacher"]["choice"] == "icem-200" and round(choices["reacher"]["checks"]["icem-100"]["threshold"], 1) == -48.4
assert round(_r["reacher"]["icem-200"]["evaluations"] / _r["reacher"][PAPER_CEM]["evaluations"], 3) == 0.253
assert [round(x, 1) for x in _r["pusher"][PAPER_CEM]["seed_means"]] == [-115.7, -102.1]
assert [round(x, 1) for x in _r["pusher"]["icem-100"]["seed_means"]] == [-114.6, -115.9, -109.6]
assert choices["pusher"]["choice"] == "icem-100" and round(choices["pusher"]["checks"]["icem-100"]["threshold"], 1) == -115.1
assert [round(_r["pusher"][v]["mean"], 1) for v in ("icem-200", "icem-50", "cem-light")] == [-112.5, -121.8, -121.1]
assert [choices["pusher"]["checks"][v]["keeps"] for v in ("icem-200", "icem-50", "cem-light")] == [True, False, False]
assert round(_r["pusher"]["icem-100"]["evaluations"] / _r["pusher"][PAPER_CEM]["evaluations"], 3) == 0.102
assert round(_r["pusher"]["icem-100"]["last5"], 1) == -104.8 and round(_r["pusher"][PAPER_CEM]["last5"], 1) == -102.3

# %% [markdown]
# ## Summary
#
# * The agent plans by model-predictive control: at every step it maximises the predicted return of the next $T$ steps
#   under its sampled model, executes the first action and plans again from the real next state.
# * CEM keeps a diagonal Gaussian over the action sequence and refits it to the elite samples; PETS' truncated sampler
#   keeps every sample in the box, bounds are stored rounded inwards, and the plan is warm-started by shifting the last
#   mean one step. Checked against a plain reference implementation (equal to float precision), the LQR optimum at the
#   settings the runs use, and the box in float32 and float64.
# * Returns are ranked in their own precision; NaN ranks last; `None`, complex, $+\infty$ and all-NaN objectives are
#   errors (all-NaN only by default: `none_finite="keep"`, which the agent uses, keeps the plan and counts them).
# * iCEM samples temporally correlated (coloured, $1/f^\beta$) noise, keeps a share of the elites across iterations and steps,
#   shrinks its population, and tries the mean: at a tenth of the paper's evaluations per step it plans the LQR problem
#   about as well as CEM at its light setting.
# * The comparison on the four tasks reads the finished runs of MPC-PSRL at each planner (`planner_table`) and picks,
#   per task, the cheapest planner whose return stays within the pooled seed spread of the paper CEM's at no more than
#   a third of its model evaluations per step (`choose_planner`); without such a planner, or without paper-CEM runs, the
#   paper CEM stays. The claims experiments use that choice: iCEM at 126 sequences a step on cart-pole and the pendulum
#   (5% and 26% of the paper CEM's evaluations), at 507 on the reacher (25%) and at 254 on the pusher (10%).
#
# ## Exercises
#
# 1. With `popsize=100`, `elites=10`, `iterations=3` and no early stop, how many sequences does one CEM planning step score?
#    And the paper's cart-pole planner, 500/50/30/5? (Checked below against `evaluations_per_step`.)
# 2. PETS' sampler draws $x=\mu+\tilde\sigma z$ with $|z|\le2$ and $\tilde\sigma^2=\min(\sigma^2,\tfrac14\min(\mu-\text{low},\text{high}-\mu)^2)$.
#    For $\mu=0.9$ in the box $[-1,1]$ and $\sigma=0.5$, what is the largest distance a sample can land from $\mu$? (Checked below
#    by sampling.)
# 3. Coloured noise with $\beta=2$ has a power spectrum $\propto1/f^2$. Is a sequence of such noise smoother or rougher than white
#    noise, in the sense of the mean squared difference between consecutive steps at unit variance? Predict the order for
#    $\beta=0,1,2$. (Checked below.)

# %%
#| hide
# Exercise 1: popsize x iterations = 300; the paper's cart-pole 500 x 5 = 2,500
assert evaluations_per_step(CEMConfig(100, 10, 20, 3)) == 300 and evaluations_per_step(CEMConfig(500, 50, 30, 5)) == 2500
# Exercise 2: sigma-tilde = min(0.5, 0.1/2) = 0.05, so |x - mu| <= 2 * 0.05 = 0.1 (the distance to the upper bound)
pl_ = CEMPlanner(CEMConfig(popsize=4000, elites=10, horizon=1, iterations=1), 1, -1.0, 1.0, dtype=torch.float64)
pl_.mean = torch.full((1, 1), 0.9, dtype=torch.float64); pl_.init_var = torch.full((1, 1), 0.25, dtype=torch.float64)
x_ = pl_._sample(pl_.mean, pl_.init_var, torch.Generator().manual_seed(0))
assert float((x_ - 0.9).abs().max()) <= 0.1 + 1e-12 and float((x_ - 0.9).abs().max()) > 0.09
# Exercise 3: the larger beta, the smoother: the mean squared step difference falls from about 2 (white) down
d_ = [float((colored_noise(b, 2000, 30, 1, torch.Generator().manual_seed(1)).diff(dim=1) ** 2).mean()) for b in (0, 1, 2)]
assert d_[0] > d_[1] > d_[2] and abs(d_[0] - 2) < 0.1
