# %% [markdown]
# # The agents: MPC-PSRL and KSRL
#
# > The paper's Algorithm 1 in code: one random episode, then per episode sample a model from the posterior, plan every step with CEM, append the episode to the dictionary, and — for KSRL — thin the dictionary by KSD; with resumable runs, per-episode metrics and the `ksrl train` command.

# %%
#| default_exp agent

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import csv, dataclasses, hashlib, json, math, numbers, os, platform, subprocess, sys, time, types, warnings
from dataclasses import dataclass, field, asdict
from pathlib import Path
import numpy as np
import torch
from tqdm import tqdm
from ksrl.stein import IMQ, conditional_stein_kernel_matrix, stein_kernel_matrix, median_heuristic, _check_device
from ksrl.core import thin_kernel_matrix
from ksrl.budget import thinning_budget, coreset_floor
from ksrl.envs import ENVS, make_env, reward_fn
from ksrl.models import ModelConfig, DynamicsModel, RewardModel
from ksrl.planning import CEMConfig, CEM_DEFAULTS, CEMPlanner, ICEMConfig, PLANNERS, make_planner, evaluations_per_step, rollout_return

# %%
import tempfile
import matplotlib.pyplot as plt
import pytest
torch.set_num_threads(1)  # small ops on a loaded 2-core machine collapse with 2 threads (03_envs, 05_planning)

# %% [markdown]
# ## Algorithm 1, as the paper writes it
#
# ```
# Input: episode length H, episodes K, prior φ, planning horizon τ, thinning budgets ε_k
# D_1 ← H transitions of random actions; posterior φ_{D_1}
# for k = 1 … K:
#     sample a transition model P^k ~ P_{D_k} (and a reward model r^k ~ R_{D_k}); C ← []
#     for i = 1 … H:
#         a* ← argmax over action sequences of Σ_{t=i}^{i+τ} E[r(s_t, a_t)]      (MPC with CEM, `05_planning`)
#         execute a*_i; C ← C ∪ {(s_i, a_i, s_{i+1}, r_i)}
#     D̃_{k+1} ← D_k ∪ C
#     (φ_{D_{k+1}}, D_{k+1}) ← KSD-Thinning(φ_{D̃_{k+1}}, D̃_{k+1}, ε_k)             (Algorithm 2, `01_core`)
# ```
#
# MPC-PSRL (Fan & Ming 2021) is the same loop without the thinning line: $\mathcal D_{k+1}=\widetilde{\mathcal D}_{k+1}$.
# The code below uses the same names: `sample_models` (line 4), `plan` (6–7), `append` (10), `thin` (11). Two more
# dictionaries of the same sizes as KSRL's serve as ablations: `random` keeps a uniformly random subset of
# $\widetilde{\mathcal D}_{k+1}$ and `fifo` the newest points, each exactly as many as KSRL's size floor allows.
#
# **What the paper leaves open, and what this package decides** (each measured below or in the sweep):
#
# * *Which points, which score.* A point is $h=(s,a,s')$. The model's predictive $p(s'\mid s,a)=N(s+\mu(s,a),v(s,a))$ has a
#   score in $s'$ only; nobody has $\nabla\log p(s,a)$. Two options: **conditional** — the Stein operator on the $s'$ block
#   (`conditional_stein_kernel_matrix`, `00_stein`), whose KSD has mean zero under the model whatever the state-action
#   distribution — and **joint**, the paper's literal reading: the conditional's gradient in every coordinate of $h$
#   (by autograd through the network). Default: **joint** — its KSD is biased, the conditional one is not, yet the
#   conditional KSD keeps clustered points and its agent learns worse; both measured below.
# * *Coordinates.* In raw units the predictive std of $s'$ is about the noise level (0.01 for cart-pole) while $s'$ itself
#   spreads over units: scores are in the hundreds and the Stein kernel is dominated by them (measured here first: the
#   U-statistic KSD² of model-sampled cart-pole transitions was 1116 ± 635, noise far larger than any signal). So each point is written
#   as $h=(s,a,e)$ with $e=(s'-m(s,a))/\sigma$ the model's **scaled residual** ($m$ the predictive mean, $\sigma$ one
#   constant per dimension, the root mean predictive variance over the points). For fixed $(s,a)$ this is an affine
#   bijection of $s'$, so the conditional Stein identity carries over to $e$, with score $-e\,\sigma^2/v(s,a)$, $O(1)$.
# * *Which posterior scores the points.* Algorithm 2 takes $q_W$, the posterior given $W=\widetilde{\mathcal D}_{k+1}$: the BLR
#   is refitted on $\widetilde{\mathcal D}_{k+1}$ (on the current network's features, a closed-form step) before the scores
#   are computed.
# * *Units.* $h$ is standardised column by column (mean absolute deviation, the scores scaled by the chain rule), the
#   base kernel is IMQ ($\beta=-\tfrac12$) with the median-heuristic lengthscale, and the budget is relative:
#   $\epsilon_k = \epsilon_0\,k^{-(1+\alpha)}$ with $\epsilon_0$ = `eps_scale` × the mean Stein-kernel diagonal of the points
#   being thinned (the data's own KSD² scale, `02_budget`).
# * *The size floor* $|\mathcal D_k|\ge \lceil c\,f(\cdot)\rceil$, with $f(t)=\sqrt{t^{1+\alpha}\log t}$, is what the theory
#   assumes and what, in practice, sets the size (`02_budget`). Its unit is a choice: `floor_unit="transitions"` evaluates
#   $f$ at the number of transitions seen, `"episodes"` at the episode index. The constant $c$ and $\alpha$ are swept below.
# * *Fitted on what.* KSRL's network and BLR are trained on the dictionary only — the paper's model complexity is
#   $|\mathcal D_k|$. `net_data="all"` trains the network on everything seen and keeps only the BLR on the dictionary.
# * *Noise and prior* of the BLR are hyperparameters (`04_models`); the noise variance is estimated from the data.
# * *Never fewer points than features.* With a dictionary smaller than the BLR's $p$ = hidden + 1 features, the posterior
#   is the prior in every direction the data leave free (`04_models`, "Fewer points than features"): on the reacher and
#   the pusher, KSRL's first thinned dictionaries (52 points against 201 features) made every sampled model drift, and
#   KSRL did as badly as random actions until its dictionary passed 201 points. So the floor is
#   $\max(\lceil c\,f(\cdot)\rceil,\ p)$ (`ThinConfig.feature_floor`, on by default), and outputs that never move in the
#   data (a goal, an untouched object) are predicted as the constants they are. Cart-pole's longer runs never showed it:
#   with $c=0.3$ its floor passes 201 points from the second episode on (363 at the end).
# * *The training schedule* is a stated decision. `schedule="light"` (the default, every result here unless it says
#   otherwise): the network is carried over and trained 5 epochs (at least 200 Adam steps) after each episode.
#   `schedule="public"`: MPC-PSRL's public scripts, 100 epochs over the training set after every episode on cart-pole
#   and 50 on the reacher (the pendulum and pusher take their siblings' numbers: the public code has no script for them).
#   Under the public schedule training cost grows with the dictionary, which is where a smaller dictionary can save time.
# * *Metrics that compare.* `ksd_dense` is the like-for-like KSD: every algorithm's dictionary under the same kernel,
#   posterior and reference — the posterior given *all* transitions seen, the conditional score, the standardisation and
#   lengthscale of all transitions. `ksd_kept` is KSRL's own thinning value (the kept subset under the candidates' kernel and
#   posterior), a different number. `post_var` is the epistemic variance of $\Delta s$ at the episode's state-actions
#   relative to $\operatorname{Var}(\Delta s)$ in the random first episode (the same reference for every algorithm of a
#   seed), averaged over the outputs that move; `epistemic_to_noise` divides by the model's own noise variance instead.
# * *Seeds.* Choices (the floor, the learned-reward recipe, the planner) are made on the tuning seeds 0–2
#   (`TUNING_SEEDS`); headline numbers are reported on seeds nobody tuned on (`EVAL_SEEDS`, 100–104), with paired
#   differences and 95% intervals (`paired_difference`: the runs of one seed share the env seeds and the random first
#   episode, so they pair). Tuning runs stay, labelled as tuning.

# %% [markdown]
# ## Configuration
#
# One frozen dataclass per part, each validating its fields (a wrong type or value is an error naming the field,
# raised before any work starts), and `default_config(env, algo)` with the paper's settings per environment: episode
# budgets 15 / 15 / 30 / 200, networks 2×200 / 2×200 / 4×200 / 4×200, CEM from `CEM_DEFAULTS`.

# %%
#| export
ALGOS = ("mpc-psrl", "ksrl", "random", "fifo", "kcenter")
SCORES = ("conditional", "joint", "zero_sa")
# Which points KSRL keeps once KSD thinning has set the size: "ksd_thin" (Algorithm 2 itself) or, at exactly that size
# on the same Stein kernel matrix, greedy Stein thinning, kernel thinning, Compress++ or a random subset (08_experiments)
DICTIONARY_RULES = ("ksd_thin", "stein_thin", "kernel_thinning", "compress++", "random")
EPISODES = {"cartpole": 15, "pendulum": 15, "reacher": 30, "pusher": 200}
LAYERS = {"cartpole": 2, "pendulum": 2, "reacher": 4, "pusher": 4}
# Training schedules: "light" (this package's default: 5 epochs, at least 200 Adam steps, per episode, network carried over)
# and "public" (MPC-PSRL's public run scripts: 100 epochs over the training set after every episode on cart-pole, 50 on the
# reacher; pendulum and pusher take their sibling's number, an assumption: the public code has no script for them)
PUBLIC_EPOCHS = {"cartpole": 100, "pendulum": 100, "reacher": 50, "pusher": 50}
SCHEDULES = ("light", "public")
def schedule_epochs(schedule: str, env: str) -> dict:
    "The network-training fields (`epochs`, `min_steps`) that `schedule` sets for task `env`."
    if schedule not in SCHEDULES: raise ValueError(f"`schedule` must be one of {SCHEDULES}, got {schedule!r}")
    if env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {env!r}")
    return dict(epochs=5, min_steps=200) if schedule == "light" else dict(epochs=PUBLIC_EPOCHS[env], min_steps=0)

def _is_int(v): return isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_))
def _is_real(v): return isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_))

@dataclass(frozen=True)
class ThinConfig:
    "How KSRL (and the same-size ablations) size and choose the dictionary."
    alpha: float = 0.5            # the paper's knob: eps_k = eps0 k^-(1+alpha), floor c f(.) with f(t) = sqrt(t^(1+alpha) log t)
    floor_c: float = 0.3          # the floor's constant c: the floor sweep's choice (below)
    floor_unit: str = "transitions"   # f evaluated at the transitions seen ("transitions") or at the episode index ("episodes")
    eps_scale: float = 1.0        # eps0 = eps_scale * mean Stein-kernel diagonal of the points being thinned
    score: str = "joint"          # "joint": the paper-literal score on all of h (default, see below); "conditional": s' only
    lengthscale: float | str = "median"
    net_data: str = "dictionary"  # train the network on the "dictionary" (paper) or on "all" transitions seen
    reward_in_h: bool = False     # learned reward only: add the reward model's scaled residual of r to h (below)
    rule: str = "ksd_thin"        # which points at KSRL's size (`DICTIONARY_RULES`); the size is always KSD thinning's
    feature_floor: bool = True    # the floor is never below the dynamics model's feature count (hidden + 1): fewer points
                                  # than features leave the posterior at its prior in the directions the data do not pin

    def __post_init__(self):
        if not (_is_real(self.alpha) and 0 <= self.alpha <= 1): raise ValueError(f"`alpha` must be in [0, 1], got {self.alpha!r}")
        for k in ["floor_c", "eps_scale"]:
            v = getattr(self, k)
            if not (_is_real(v) and math.isfinite(v) and v > 0): raise ValueError(f"`{k}` must be a positive number, got {v!r}")
        for k, allowed in [("floor_unit", ("transitions", "episodes")), ("score", SCORES), ("net_data", ("dictionary", "all")),
                           ("rule", DICTIONARY_RULES)]:
            if getattr(self, k) not in allowed: raise ValueError(f"`{k}` must be one of {allowed}, got {getattr(self, k)!r}")
        for k in ["reward_in_h", "feature_floor"]:
            if not isinstance(getattr(self, k), bool): raise TypeError(f"`{k}` must be True or False, got {getattr(self, k)!r}")
        if self.lengthscale != "median" and not (_is_real(self.lengthscale) and 1e-6 <= self.lengthscale <= 1e6):
            raise ValueError(f"`lengthscale` must be 'median' or a number in [1e-6, 1e6] (standardised units), got {self.lengthscale!r}")

@dataclass(frozen=True)
class AgentConfig:
    "Every hyperparameter of one run."
    env: str = "cartpole"
    algo: str = "ksrl"
    episodes: int = 15               # planned episodes after the random one
    seed: int = 0
    oracle_reward: bool = True       # plan with the known reward; False: learn it (a second network + BLR)
    planning_reward: bool = True     # cart-pole only: plan with cos(theta) - 0.01 x^2 (MPC-PSRL's), not the 0/1 env reward
    max_steps: int | None = None     # cut episodes to this many steps (tiny test runs); None: the task's horizon H
    reward_data: str = "dictionary"  # fit the learned reward on the "dictionary" (paper) or on "all" transitions seen
    reward_target: str = "env"       # learned reward only: fit the env's reward ("env", the paper's r ~ R*(s, a)) or the reward the
                                     # oracle planner is given ("planning": cart-pole's cos(theta) - 0.01 x^2; elsewhere the same)
    reward_clip: bool = False        # learned reward only: clip each sampled reward function to the range of the rewards seen so far
    schedule: str = "light"          # network training per episode: "light" or "public" (MPC-PSRL's; `SCHEDULES`)
    threads: int = 1                 # torch threads (1: small ops on 2 loaded cores collapse with 2, see 03_envs)
    device: str = "cpu"
    model: ModelConfig = ModelConfig()
    reward_model: ModelConfig = ModelConfig()
    cem: CEMConfig = CEMConfig()
    planner: str = "cem"             # "cem" (settings in `cem`) or "icem" (settings in `icem`, 05_planning)
    icem: ICEMConfig = ICEMConfig()
    thin: ThinConfig = ThinConfig()

    def __post_init__(self):
        for k in ["episodes", "threads", "seed", "max_steps"]:   # numpy integers are integers: stored as Python ints (JSON, torch)
            v = getattr(self, k)
            if isinstance(v, np.integer): object.__setattr__(self, k, int(v))
        if self.env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {self.env!r}")
        if self.algo not in ALGOS: raise ValueError(f"`algo` must be one of {ALGOS}, got {self.algo!r}")
        if self.schedule not in SCHEDULES: raise ValueError(f"`schedule` must be one of {SCHEDULES}, got {self.schedule!r}")
        for k in ["episodes", "threads"]:
            if not (_is_int(getattr(self, k)) and getattr(self, k) >= 1): raise ValueError(f"`{k}` must be a positive integer, got {getattr(self, k)!r}")
        if not (_is_int(self.seed) and 0 <= self.seed < 2 ** 32): raise ValueError(f"`seed` must be an integer in [0, 2**32), got {self.seed!r}")
        if self.max_steps is not None and not (_is_int(self.max_steps) and self.max_steps >= 1):
            raise ValueError(f"`max_steps` must be None or a positive integer, got {self.max_steps!r}")
        if self.reward_data not in ("dictionary", "all"): raise ValueError(f"`reward_data` must be 'dictionary' or 'all', got {self.reward_data!r}")
        if self.reward_target not in ("planning", "env"): raise ValueError(f"`reward_target` must be 'planning' or 'env', got {self.reward_target!r}")
        for k in ["oracle_reward", "planning_reward", "reward_clip"]:
            if not isinstance(getattr(self, k), bool): raise TypeError(f"`{k}` must be True or False, got {getattr(self, k)!r}")
        if self.planner not in PLANNERS: raise ValueError(f"`planner` must be one of {tuple(PLANNERS)}, got {self.planner!r}")
        for k, cls in [("model", ModelConfig), ("reward_model", ModelConfig), ("cem", CEMConfig), ("icem", ICEMConfig), ("thin", ThinConfig)]:
            if not isinstance(getattr(self, k), cls): raise TypeError(f"`{k}` must be a {cls.__name__}, got {type(getattr(self, k)).__name__}")
        if self.thin.reward_in_h and self.oracle_reward: raise ValueError("`thin.reward_in_h` needs a learned reward: set `oracle_reward=False`")
        for k in ("cem", "icem"):
            if getattr(self, k).horizon > ENVS[self.env].horizon:
                raise ValueError(f"`{k}.horizon` must be at most the task's episode length {ENVS[self.env].horizon} on {self.env}, got {getattr(self, k).horizon}")
        for k in ["model", "reward_model"]:     # the schedule is a decision stated once: the networks' fields must agree with it
            want, m = schedule_epochs(self.schedule, self.env), getattr(self, k)
            if self.schedule == "public" and (m.epochs, m.min_steps) != (want["epochs"], want["min_steps"]):
                raise ValueError(f"`schedule='public'` trains {want['epochs']} epochs (min_steps 0) on {self.env}, but `{k}` has "
                                 f"epochs={m.epochs}, min_steps={m.min_steps}: drop the `{k}.epochs`/`{k}.min_steps` settings")
        if not isinstance(self.device, str): raise TypeError(f"`device` must be a string such as 'cpu' or 'cuda', got {self.device!r}")
        dev = _check_device(self.device)          # the Stein engine's check: a torch device, and one this machine has
        if dev.type not in ("cpu", "cuda", "mps"): raise ValueError(f"`device` must be 'cpu', 'cuda' or 'mps', got {self.device!r}")


# %% [markdown]
# Overrides come as keyword arguments: top-level fields by name (`episodes=3`), sub-configs as a dataclass or a dict of
# their fields (`thin=dict(alpha=0.0)`, `cem=dict(popsize=50)`), and on the command line as `--set thin.alpha=0`.
# Every value is type-checked against the field's annotation — an `int` field refuses `2.5` and `True`, a `float`
# field takes `1` — before the dataclass checks its range.

# %%
#| export
def _check_type(cls, name, value):
    "Raise TypeError unless `value` fits the annotation of field `name` of dataclass `cls` (annotations are strings)."
    ann = {f.name: f.type for f in dataclasses.fields(cls)}[name]
    if not isinstance(ann, str): ann = ann.__name__ if isinstance(ann, type) else str(ann)
    ok = False
    for t in (a.strip() for a in str(ann).split("|")):
        ok |= ((t == "int" and _is_int(value)) or (t == "float" and _is_real(value)) or (t == "bool" and isinstance(value, bool))
               or (t == "str" and isinstance(value, str)) or (t == "None" and value is None)
               or (t not in ("int", "float", "bool", "str", "None") and type(value).__name__ == t))
    if not ok: raise TypeError(f"`{name}` must be of type {ann}, got {type(value).__name__} {value!r}")

def _replace(obj, updates: dict):
    "dataclasses.replace with unknown names refused and every value type-checked; nested dicts update sub-configs."
    names = {f.name for f in dataclasses.fields(obj)}
    out = {}
    for k, v in updates.items():
        if k not in names: raise ValueError(f"unknown setting `{k}` for {type(obj).__name__}; known: {sorted(names)}")
        cur = getattr(obj, k)
        if dataclasses.is_dataclass(cur) and isinstance(v, dict): v = _replace(cur, v)
        _check_type(type(obj), k, v)
        out[k] = v
    return dataclasses.replace(obj, **out)

def default_config(env: str = "cartpole", algo: str = "ksrl", **overrides) -> AgentConfig:
    "The paper's settings for `env` (episodes, network, CEM), then `overrides` (type-checked)."
    if env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {env!r}")
    sched = schedule_epochs(overrides.get("schedule", "light"), env)
    base = AgentConfig(env=env, algo=algo, episodes=EPISODES[env], model=ModelConfig(layers=LAYERS[env], **sched),
                       reward_model=ModelConfig(layers=LAYERS[env], **sched), cem=CEM_DEFAULTS[env],
                       schedule=overrides.get("schedule", "light"))
    return _replace(base, overrides)

def parse_setting(text: str) -> tuple[str, object]:
    "'thin.alpha=0.5' -> ('thin.alpha', 0.5): JSON values (numbers, true/false, null, strings) or bare strings."
    if "=" not in text: raise ValueError(f"`--set` takes KEY=VALUE, got {text!r}")
    key, raw = text.split("=", 1)
    try: value = json.loads(raw)
    except json.JSONDecodeError: value = raw
    return key.strip(), value

def nest(settings: dict) -> dict:
    "{'thin.alpha': 0} -> {'thin': {'alpha': 0}}."
    out = {}
    for k, v in settings.items():
        *path, last = k.split(".")
        d = out
        for p in path: d = d.setdefault(p, {})
        d[last] = v
    return out


# %%
c = default_config("pusher", "mpc-psrl")
assert (c.episodes, c.model.layers, c.cem.popsize, c.cem.horizon) == (200, 4, 500, 25)
c = default_config("cartpole", thin=dict(alpha=0.0), cem=dict(popsize=50), episodes=3)
assert (c.thin.alpha, c.cem.popsize, c.episodes, c.cem.elites) == (0.0, 50, 3, 50)
assert nest(dict([parse_setting("thin.alpha=0"), parse_setting("model.noise_var=null")])) == {"thin": {"alpha": 0}, "model": {"noise_var": None}}
with pytest.raises(TypeError, match="`episodes` must be of type int"): default_config(episodes=2.5)
with pytest.raises(TypeError, match="`episodes` must be of type int"): default_config(episodes=True)
with pytest.raises(ValueError, match="`episodes` must be a positive"): default_config(episodes=0)
with pytest.raises(ValueError, match="`env` must be one of"): default_config("mountaincar")
with pytest.raises(ValueError, match="`algo` must be one of"): default_config(algo="sac")
with pytest.raises(ValueError, match="unknown setting `popsize`"): default_config(popsize=3)
with pytest.raises(TypeError, match="`oracle_reward` must be of type bool"): default_config(oracle_reward="no")
with pytest.raises(ValueError, match="`score` must be one of"): default_config(thin=dict(score="full"))
with pytest.raises(TypeError, match="`alpha` must be of type float"): default_config(thin=dict(alpha="0.5"))
assert default_config(thin=dict(alpha=1)).thin.alpha == 1  # an int is a fine float


# %% [markdown]
# ## Thinning the dictionary
#
# `thin` takes the candidate transitions $\widetilde{\mathcal D}_{k+1}$ (indices into everything seen), refits the BLR on them
# (so the scores are those of $\phi_{\widetilde{\mathcal D}_{k+1}}$), builds the Stein kernel matrix of the standardised points,
# and calls `thin_kernel_matrix` (`01_core`: Algorithm 2 with the row-sum cache) with budget $\epsilon_k$ and the floor.
# `stein_matrix` is shared by the metric: the KSD of a dictionary is $\sqrt{\sum_{ij}K_{ij}}/n$ of the same matrix.

# %%
#| export
def size_floor(tc: ThinConfig, k: int, transitions: int, features: int = 0) -> int:
    """The dictionary's minimum size after episode index k with `transitions` seen: ceil(c f(.)) in the configured unit, and
    never below `features` (the BLR's feature count) when `tc.feature_floor`."""
    f = int(coreset_floor(max(2, transitions if tc.floor_unit == "transitions" else k), tc.alpha, tc.floor_c))
    return max(f, int(features)) if tc.feature_floor else f

def k_center(X, m: int) -> np.ndarray:
    """Farthest-point (k-center) selection of `m` rows of X, columns standardised: start at the row nearest the mean, then
    repeatedly add the row farthest from those chosen (ties: the lowest index). Sorted positions."""
    X = np.asarray(X, dtype=np.float64)
    if not (_is_int(m) and 1 <= m): raise ValueError(f"`m` must be a positive integer, got {m!r}")
    n = len(X)
    if m >= n: return np.arange(n)
    sd = X.std(0); Xs = (X - X.mean(0)) / np.where(sd > 1e-12, sd, 1.0)
    first = int(np.argmin((Xs ** 2).sum(1)))
    chosen, d = [first], ((Xs - Xs[first]) ** 2).sum(1)
    for _ in range(m - 1):
        j = int(np.argmax(d)); chosen.append(j)
        d = np.minimum(d, ((Xs - Xs[j]) ** 2).sum(1))
    return np.sort(np.array(chosen))

def points_and_scores(model: DynamicsModel, S, A, S2, score: str, reward=None):
    """h = (s, a, e), e = (s' - mean(s, a)) / σ the model's scaled residual, and the score of p(e | s, a): e block or all of h.
    `reward=(reward_model, R)` appends e_r = (r - mean(s, a, s')) / σ_r, the reward model's scaled residual, to h; the
    score is then that of p(e, e_r | s, a) = p(e | s, a) p(e_r | s, a, s'(s, a, e))."""
    if score not in SCORES: raise ValueError(f"`score` must be one of {SCORES}, got {score!r}")
    if score == "zero_sa":       # the joint kernel's form with an exactly-zero (s, a) score: what is left when that block is ~0
        H, sc = points_and_scores(model, S, A, S2, "conditional", reward)
        return H, np.hstack([np.zeros((len(S), S.shape[1] + A.shape[1])), sc])
    St, At = torch.from_numpy(S), torch.from_numpy(A)
    if score == "joint": St.requires_grad_(True); At.requires_grad_(True)
    mu, var = model.predict_torch(St, At)                # predictive of s' given (s, a)
    sig = var.detach().mean(0).sqrt()                    # one scale per s' dimension
    E = (torch.from_numpy(S2) - mu.detach()) / sig
    sE = -E * sig ** 2 / var.detach()                    # ∇_e log p(e | s, a)
    if reward is None:
        H = np.hstack([S, A, E.numpy()])
        if score == "conditional": return H, sE.numpy()
        logp = (-0.5 * ((sig * E) ** 2 / var + torch.log(var))).sum()   # log p(e | s, a) + const, e held fixed
        gS, gA = torch.autograd.grad(logp, (St, At))
        return H, np.hstack([gS.numpy(), gA.numpy(), sE.numpy()])
    rm, R = reward
    R = torch.as_tensor(np.asarray(R, dtype=np.float64)).reshape(-1, 1)
    Et = E.clone().requires_grad_(True)
    S2t = mu + sig * Et if score == "joint" else torch.from_numpy(S2)     # s' as a function of (s, a, e)
    mr, vr = rm.predictive_torch(torch.cat([St, At, S2t], 1))
    sr = vr.detach().mean(0).sqrt()
    Er = (R - mr.detach()) / sr
    H = np.hstack([S, A, E.numpy(), Er.numpy()])
    sEr = -Er * sr ** 2 / vr.detach()                    # ∇_{e_r} log p(e_r | s, a, s')
    if score == "conditional": return H, np.hstack([sE.numpy(), sEr.numpy()])
    # e_r held fixed: r = mean_r + σ_r e_r moves with (s, a, e) through the reward model's mean
    logp = (-0.5 * ((sig * Et) ** 2 / var + torch.log(var))).sum() + (-0.5 * ((sr * Er) ** 2 / vr + torch.log(vr))).sum()
    gS, gA, gE = torch.autograd.grad(logp, (St, At, Et))
    return H, np.hstack([gS.numpy(), gA.numpy(), gE.numpy(), sEr.numpy()])

def standardisation(H) -> np.ndarray:
    "Per-column scale of points H: the mean absolute deviation (1 for a column that does not move)."
    scale = np.abs(H - H.mean(0)).mean(0)
    return np.where(scale > 1e-12, scale, 1.0)

def stein_matrix(H, score, d_next: int, tc: ThinConfig, scale=None, lengthscale=None) -> torch.Tensor:
    """Stein kernel matrix of standardised points H (the last `d_next` columns are s') with scores `score`. `scale` and
    `lengthscale` default to H's own (standardisation, median heuristic of `tc.lengthscale`); pass a reference's to compare sets."""
    scale = standardisation(H) if scale is None else np.asarray(scale, dtype=np.float64)
    Hs = H / scale
    dims = np.arange(H.shape[1] - d_next, H.shape[1])
    if lengthscale is None: lengthscale = median_heuristic(Hs) if tc.lengthscale == "median" else tc.lengthscale
    kern = IMQ(lengthscale=lengthscale)
    if tc.score == "conditional":
        return conditional_stein_kernel_matrix(Hs, score * scale[dims], dims, kern)
    return stein_kernel_matrix(torch.from_numpy(Hs), torch.from_numpy(score * scale), kern)

def thin(model: DynamicsModel, S, A, S2, tc: ThinConfig, k: int, floor: int, reward=None, seed: int = 0):
    """KSD-Thinning of the candidates (S, A, S2): (kept positions, KSD of the kept, KSD of all candidates, eps_k). With
    `tc.rule` other than "ksd_thin", that rule picks as many points as KSD thinning kept, on the same matrix (`seed`: its draws)."""
    model.fit_posterior_transitions(S, A, S2)                  # φ_{D̃}: the posterior given the candidates
    if reward is not None: reward[0].fit_posterior(np.hstack([S, A, S2]), np.asarray(reward[1]).reshape(-1, 1))
    H, sc = points_and_scores(model, S, A, S2, tc.score, reward)
    K = stein_matrix(H, sc, S.shape[1] + (reward is not None), tc)
    n = len(K)
    eps = thinning_budget(k, tc.alpha, tc.eps_scale * float(K.diagonal().mean()))
    keep, ksd2 = thin_kernel_matrix(K, eps, min_size=min(floor, n))
    if tc.rule != "ksd_thin":
        from ksrl.experiments import keep_indices     # the other rules live with the experiments (goodpoints)
        keep = keep_indices(K.numpy(), len(keep), tc.rule, seed)
        ksd2 = float(K[keep][:, keep].sum()) / len(keep) ** 2
    return keep, math.sqrt(max(ksd2, 0.0)), math.sqrt(max(K.sum().item(), 0.0)) / n, eps


# %% [markdown]
# ## The agent
#
# `PSRLAgent` holds everything a run needs and nothing else: the data seen (float64 arrays), the dictionary (indices
# into them), the dynamics model (and the reward model without oracle rewards), the planner, one `torch.Generator`
# for every draw (training shuffles, posterior samples, CEM samples) and one numpy generator (random actions, the
# random ablation). Episode $k$'s environment is reset with its own seed, so resuming needs no environment state.
#
# Per episode it records: the return (the environment's own reward: for cart-pole the 0/1 balance reward, whatever
# the planner used), the dictionary size after thinning, the dictionary's KSD (and the candidates'), the
# posterior variance (mean epistemic variance $z^\top\Sigma z$ of the refitted model on the episode's state-actions,
# relative to the variance of $\Delta s$), the model error (normalised RMSE of the *pre-episode* model's predictive mean
# on the episode's transitions: a held-out error), and the time split: planning, training (network + BLR), thinning
# (scores, kernel matrix, Algorithm 2), and `wall_s`, the whole episode without the metric-only computations.

# %%
#| export
class PSRLAgent:
    "State and loop of one MPC-PSRL / KSRL run (Algorithm 1)."
    def __init__(self, cfg: AgentConfig):
        self.cfg, self.task = cfg, ENVS[cfg.env]
        t = self.task
        self.H = min(cfg.max_steps or t.horizon, t.horizon)
        self.device = torch.device(cfg.device)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.rng = np.random.default_rng(cfg.seed)
        self.model = DynamicsModel(t.obs_dim, t.act_dim, cfg.model, seed=cfg.seed, device=self.device)
        self.reward_model = None if cfg.oracle_reward else RewardModel(t.obs_dim, t.act_dim, cfg.reward_model, seed=cfg.seed + 1, device=self.device)
        self.planner = make_planner(cfg.planner, getattr(cfg, cfg.planner), t.act_dim, t.action_low, t.action_high, device=self.device)
        self.data = {k: np.zeros((0, d)) for k, d in [("S", t.obs_dim), ("A", t.act_dim), ("S2", t.obs_dim), ("R", 1)]}
        self.dictionary = np.zeros(0, dtype=np.int64)
        self.rows, self.episode = [], -1                      # episode 0 is the random one

    # -- Algorithm 1, line by line --------------------------------------------------------------------------------
    def sample_models(self):
        "Line 4: one dynamics model (and reward model) from the posterior, as batched functions."
        step = self.model.step_sampler(self.gen)
        if self.cfg.oracle_reward:
            rew = reward_fn(self.cfg.env, planning=self.plans_shaped())
        else:
            bounds = None
            if self.cfg.reward_clip:                   # the range of every reward observed so far (two numbers, whatever the dictionary)
                seen = self.reward_signal(slice(None)); bounds = (float(seen.min()), float(seen.max()))
            rew = self.reward_model.reward_sampler(self.gen, bounds=bounds)
        return step, rew

    def plans_shaped(self) -> bool:
        "Whether the planner's reward is cart-pole's shaped cos(theta) - 0.01 x^2 instead of the env's 0/1 reward."
        return self.cfg.planning_reward and self.cfg.env == "cartpole"

    def reward_signal(self, idx) -> np.ndarray:
        """The rewards a learned reward model fits for transitions `idx`: the reward the oracle planner would be given
        (`reward_target="planning"`, as observed on each transition), or the env's reward ("env"). Returns are always the env's."""
        D = self.data
        if self.cfg.reward_target == "env" or not self.plans_shaped(): return D["R"][idx]
        f = reward_fn(self.cfg.env, planning=True)
        with torch.inference_mode():
            return f(*(torch.from_numpy(D[k][idx]) for k in ("S", "A", "S2"))).numpy().reshape(-1, 1)

    def act(self, obs, step, rew):
        "Lines 6-7: plan from `obs` with CEM on the sampled model; the first action of the plan."
        s0 = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return self.planner.plan(lambda acts: rollout_return(step, rew, s0, acts), self.gen).cpu().numpy().astype(np.float64)

    def rollout(self, k: int, progress: bool = False):
        "One episode in the real environment (random actions for k = 0); returns its transitions and the plan time."
        t, env = self.task, make_env(self.cfg.env)
        obs, _ = env.reset(seed=episode_seed(self.cfg.seed, k))
        out, plan_s = [], 0.0
        self.evaluations = 0                                   # sequences the planner scored this episode
        if k > 0: step, rew = self.sample_models(); self.planner.reset()
        for i in tqdm(range(self.H), desc=f"episode {k} steps", leave=False, disable=not progress):
            if k == 0: a = self.rng.uniform(t.action_low, t.action_high, t.act_dim)
            else:
                t0 = time.perf_counter(); a = self.act(obs, step, rew); plan_s += time.perf_counter() - t0
                self.evaluations += self.planner.last_info.get("evaluations", 0)
            obs2, r, term, trunc, _ = env.step(a)
            check_step(self.cfg.env, k, i, obs2, r)
            out.append((obs, a, obs2, [r])); obs = obs2
            if term: break
        env.close()
        return {k_: np.array(v, dtype=np.float64) for k_, v in zip(["S", "A", "S2", "R"], zip(*out))}, plan_s

    def append(self, ep):
        "Line 10: D̃ = D ∪ C; returns the candidates (indices into the data)."
        n0 = len(self.data["S"])
        for k in self.data: self.data[k] = np.vstack([self.data[k], ep[k]])
        return np.concatenate([self.dictionary, np.arange(n0, n0 + len(ep["S"]))])

    def thin(self, cand, k):
        "Line 11: the new dictionary from the candidates (all of them for MPC-PSRL); (dictionary, info dict)."
        cfg, n = self.cfg, len(self.data["S"])
        floor = size_floor(cfg.thin, k + 1, n, features=cfg.model.hidden + 1)
        info = dict(floor=floor, eps=math.nan, ksd_kept=math.nan, ksd_candidates=math.nan)
        if cfg.algo == "mpc-psrl" or k == 0: return cand, info
        if cfg.algo == "random": return np.sort(self.rng.choice(cand, size=min(floor, len(cand)), replace=False)), info
        if cfg.algo == "fifo": return cand[-floor:], info
        D = self.data
        if cfg.algo == "kcenter": return cand[k_center(np.hstack([D["S"][cand], D["A"][cand]]), min(floor, len(cand)))], info
        reward = (self.reward_model, self.reward_signal(cand)) if cfg.thin.reward_in_h else None
        seed = int(self.rng.integers(2 ** 31)) if cfg.thin.rule != "ksd_thin" else 0   # drawn only then: default runs unchanged
        keep, info["ksd_kept"], info["ksd_candidates"], info["eps"] = thin(self.model, D["S"][cand], D["A"][cand], D["S2"][cand],
                                                                           cfg.thin, k + 1, floor, reward, seed)
        return cand[keep], info

    def fit(self):
        "Train the network (warm start) and the BLR on the dictionary (or the network on all data, `net_data='all'`)."
        D, idx = self.data, self.dictionary
        if self.cfg.thin.net_data == "all" and len(idx) < len(D["S"]):
            self.model.fit_transitions(D["S"], D["A"], D["S2"], self.gen)
            self.model.fit_posterior_transitions(D["S"][idx], D["A"][idx], D["S2"][idx])
        else: self.model.fit_transitions(D["S"][idx], D["A"][idx], D["S2"][idx], self.gen)
        if self.reward_model is not None:
            r = idx if self.cfg.reward_data == "dictionary" else slice(None)
            self.reward_model.fit_rewards(D["S"][r], D["A"][r], D["S2"][r], self.reward_signal(r), self.gen)

    # -- metrics ----------------------------------------------------------------------------------------------------
    def model_error(self, ep) -> float:
        "Normalised RMSE of the current model's predictive mean of s' on an episode it has not seen."
        mu, _ = self.model.predict_next(ep["S"], ep["A"])
        return float(np.sqrt((((mu.numpy() - ep["S2"]) / self.scale) ** 2).mean()))

    def posterior_var(self, ep) -> tuple[float, float]:
        """(post_var, epistemic_to_noise) on the episode's state-actions, averaged over the outputs that move in the random
        episode: the epistemic variance of Δs relative to Var(Δs) of the random episode (the same reference for every
        algorithm of a seed), and relative to the model's own noise variance."""
        v = self.model.epistemic_var(torch.from_numpy(np.hstack([ep["S"], ep["A"]])).float()).numpy()
        moving = self.dvar > 1e-12            # outputs constant in the random episode (a goal, an untouched object): left out
        noise = (self.model.blr.noise * self.model.net.y_std.double() ** 2).numpy()
        return float((v[:, moving] / self.dvar[moving]).mean()), float((v[:, moving] / noise[moving]).mean())

    def dense_ksd(self, max_points: int = 2000) -> float:
        """Like-for-like KSD of the dictionary, the same for every algorithm: its points (a fixed-seed subsample of at most
        `max_points`) under the posterior given *all* transitions seen (this episode's network), the conditional score, and
        the standardisation and median lengthscale of all transitions. The BLR is refitted on the dictionary afterwards."""
        D, n = self.data, len(self.data["S"])
        sub = lambda idx: np.sort(np.random.default_rng(self.episode + 1).choice(idx, max_points, replace=False)) if len(idx) > max_points else idx
        tc = dataclasses.replace(self.cfg.thin, score="conditional")
        try:
            self.model.fit_posterior_transitions(D["S"], D["A"], D["S2"])
            ref = sub(np.arange(n))
            Href, _ = points_and_scores(self.model, D["S"][ref], D["A"][ref], D["S2"][ref], "conditional")
            scale = standardisation(Href)
            ell = median_heuristic(Href / scale) if tc.lengthscale == "median" else tc.lengthscale
            idx = sub(self.dictionary)
            H, sc = points_and_scores(self.model, D["S"][idx], D["A"][idx], D["S2"][idx], "conditional")
            K = stein_matrix(H, sc, self.task.obs_dim, tc, scale=scale, lengthscale=ell)
        finally: self.fit_blr_only()
        return math.sqrt(max(K.sum().item(), 0.0)) / len(K)

    def fit_blr_only(self):
        D, idx = self.data, self.dictionary
        self.model.fit_posterior_transitions(D["S"][idx], D["A"][idx], D["S2"][idx])

    # -- one episode ------------------------------------------------------------------------------------------------
    def run_episode(self, progress: bool = False) -> dict:
        "Run the next episode (the random one first), update the dictionary and the models; return its metrics row."
        k = self.episode + 1
        t_start = time.perf_counter()
        ep, plan_s = self.rollout(k, progress)
        if k == 0:
            self.scale = np.maximum(ep["S2"].std(0), 1e-8)
            self.dvar = (ep["S2"] - ep["S"]).var(0)         # 0 for outputs that do not move: left out of post_var
        t0 = time.perf_counter()
        model_error = self.model_error(ep) if k > 0 else math.nan
        metric_s = time.perf_counter() - t0
        cand = self.append(ep)
        t0 = time.perf_counter(); self.dictionary, info = self.thin(cand, k); thin_s = time.perf_counter() - t0
        t0 = time.perf_counter(); self.fit(); train_s = time.perf_counter() - t0
        wall_s = time.perf_counter() - t_start - metric_s
        t0 = time.perf_counter()
        ksd_dense = self.dense_ksd() if k > 0 else math.nan
        post, epi_noise = self.posterior_var(ep)
        metric_s += time.perf_counter() - t0
        noise_sd = float((self.model.blr.noise.sqrt() * self.model.net.y_std.double()).mean())
        row = dict(episode=k, **{"return": float(ep["R"].sum())}, dictionary_size=len(self.dictionary), ksd_kept=info["ksd_kept"],
                   ksd_dense=ksd_dense, post_var=post, epistemic_to_noise=epi_noise, model_error=model_error, plan_s=plan_s,
                   train_s=train_s, thin_s=thin_s, wall_s=wall_s, transitions=len(self.data["S"]), floor=info["floor"],
                   eps=info["eps"], ksd_candidates=info["ksd_candidates"], noise_sd=noise_sd, train_loss=self.model.train_loss,
                   metric_s=metric_s, steps=len(ep["S"]), evaluations=self.evaluations / len(ep["S"]) if k > 0 else 0.0)
        self.rows.append(row); self.episode = k
        return row

    # -- resume -----------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        "Everything a run needs to continue: episode, rows, data, dictionary, both models (network, optimiser, BLR), every RNG state."
        return dict(episode=self.episode, rows=self.rows, data=self.data, dictionary=self.dictionary,
                    scale=getattr(self, "scale", None), dvar=getattr(self, "dvar", None),
                    model=self.model.state_dict(), reward_model=None if self.reward_model is None else self.reward_model.state_dict(),
                    gen=self.gen.get_state(), rng=self.rng.bit_generator.state, torch_rng=torch.get_rng_state())

    def load_state_dict(self, d: dict):
        self.episode, self.rows, self.data, self.dictionary = d["episode"], d["rows"], d["data"], d["dictionary"]
        self.scale, self.dvar = d["scale"], d["dvar"]
        self.model.load_state_dict(d["model"])
        if self.reward_model is not None: self.reward_model.load_state_dict(d["reward_model"])
        self.gen.set_state(d["gen"]); self.rng.bit_generator.state = d["rng"]; torch.set_rng_state(d["torch_rng"])
        return self

OBS_LIMIT = 1e6   # no task's state comes near this (cart-pole O(10), the 7-DOF joint velocities O(100)): beyond it, a diverged simulation

class EnvironmentError_(ValueError):
    "The environment returned a non-finite or diverged observation or reward."

def check_step(env: str, k: int, i: int, obs, r):
    "Stop the run at the first step whose observation or reward is NaN, infinite or beyond `OBS_LIMIT`, naming where."
    obs = np.asarray(obs, dtype=np.float64)
    where = f"task {env!r}, episode {k}, step {i}"
    if not np.isfinite(obs).all(): raise EnvironmentError_(f"{where}: the observation holds NaN or inf ({obs.tolist()}); the run stops, its last checkpoint (the last finished episode) is kept")
    if np.abs(obs).max() > OBS_LIMIT: raise EnvironmentError_(f"{where}: the observation reaches {np.abs(obs).max():.3g} > {OBS_LIMIT:g}, a diverged simulation; the run stops, its last checkpoint is kept")
    if not (isinstance(r, numbers.Real) and not isinstance(r, bool) or (isinstance(r, np.ndarray) and r.size == 1)) or not math.isfinite(float(r)):
        raise EnvironmentError_(f"{where}: the reward is {r!r}, not a finite number; the run stops, its last checkpoint is kept")

def episode_seed(seed: int, k: int) -> int:
    "The environment seed of episode k of run `seed` (distinct across runs and episodes)."
    return 1_000_003 * seed + k


# %%
show_doc(PSRLAgent.state_dict)

# %% [markdown]
# ## Runs on disk: metrics, config, commit, resume
#
# A run folder holds `config.json` (the whole `AgentConfig`, the git commit and versions of the run's first episode, and
# under `resumed` those of each later resume that had work left), `metrics.csv` (one row per
# finished episode) and `checkpoint.pt` (everything `PSRLAgent.state_dict` holds: data, dictionary, network and
# optimiser state, BLR state, every RNG state). After each episode the checkpoint is written first (to a temporary
# file, then renamed: atomic), then `metrics.csv` is rewritten from the rows *in* the checkpoint — so the two always
# agree, and an interruption at any moment loses at most the episode in progress, never a row, and never duplicates one.
#
# An existing folder is refused unless `resume` (continue; the config must be the same except for `episodes`, which
# may grow) or `force` (start over). All checks happen before any work. On `resume` the checkpoint's rows are the truth:
# a short or garbled `metrics.csv` (a kill between the two writes of the last episode leaves one) is rewritten from them;
# a missing checkpoint is refused unless `metrics.csv` shows a finished run; a broken `config.json` or `checkpoint.pt` is
# named, with what `force` would delete. Every step's observation and reward are checked: NaN, inf or a state beyond
# $10^6$ stops the run naming the task, episode and step, and the last finished episode's checkpoint stays.
#
# **Provenance.** Besides the git commit, `config.json` records `code_hash` (a hash of the `ksrl/*.py` that ran) and
# `code_differs_from_head`: a run started from a tree whose `ksrl/` differs from its commit says so in `config.json` and
# prints a warning — such a run cannot be rerun from the commit it names. Runs meant to be kept are made from committed code.

# %%
#| export
METRICS = ["episode", "return", "dictionary_size", "ksd_kept", "ksd_dense", "post_var", "epistemic_to_noise", "model_error",
           "plan_s", "train_s", "thin_s", "wall_s", "transitions", "floor", "eps", "ksd_candidates", "noise_sd", "train_loss",
           "metric_s", "steps", "evaluations"]
# `evaluations`: model rollouts (action sequences scored) per planning step, mean over the episode.
# Columns of runs written before these definitions: `ksd` (KSRL: the kept subset under the candidates' kernel and
# posterior, now `ksd_kept`; the other algorithms: a subsample of the dictionary under its own posterior, not comparable)
# and `posterior_var` (epistemic variance over Var(Δs) floored at 1e-12, which reads 1e10 and more for outputs that never
# move; equal to `post_var` on cart-pole and pendulum, where every output moves). `read_metrics` maps them (below).
OLD_METRICS = ["episode", "return", "dictionary_size", "ksd", "posterior_var", "model_error", "plan_s", "train_s", "thin_s",
               "wall_s", "transitions", "floor", "eps", "ksd_candidates", "noise_sd", "train_loss", "metric_s", "steps"]

def git_commit() -> str:
    "The package's git commit (with '+dirty' if the tree has changes), or 'unknown'."
    root = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
    try:
        h = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                               text=True, timeout=10).stdout.strip()
        return (h + ("+dirty" if dirty else "")) if h else "unknown"
    except (OSError, subprocess.SubprocessError): return "unknown"

def _package_dir() -> Path:
    import ksrl
    return Path(ksrl.__file__).resolve().parent

def code_hash() -> str:
    "sha256 (first 16 hex digits) of the package's modules `ksrl/*.py` as they are on disk: the code that runs, whatever git says."
    h = hashlib.sha256()
    for f in sorted(_package_dir().glob("*.py")): h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]

def code_differs_from_head() -> bool | None:
    "Whether `ksrl/` differs from the git HEAD it sits in (changed, added or removed files); None outside a git checkout."
    pkg = _package_dir()
    try:
        r = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=pkg, capture_output=True, text=True, timeout=10)
        return bool(r.stdout.strip()) if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError): return None

def provenance() -> dict:
    "What a run records about the code and machine that made it."
    return dict(commit=git_commit(), code_hash=code_hash(), code_differs_from_head=code_differs_from_head(),
                python=platform.python_version(), torch=torch.__version__, machine=platform.machine(),
                written=time.strftime("%Y-%m-%d %H:%M:%S"))

_FORCE = "`force` (--force) starts the run over, deleting its checkpoint.pt, metrics.csv and config.json"

def read_config(run_dir) -> dict:
    "A run folder's config.json as a dict with its `config`; a clear error naming the file when it is missing or broken."
    f = Path(run_dir) / "config.json"
    try: meta = json.loads(f.read_text())
    except FileNotFoundError: raise ValueError(f"{str(f)!r} is missing: {str(run_dir)!r} holds no run") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{str(f)!r} is broken ({type(e).__name__}: {e}); {_FORCE}") from None
    if not isinstance(meta, dict) or not isinstance(meta.get("config"), dict):
        raise ValueError(f"{str(f)!r} is broken: it holds no `config` object; {_FORCE}")
    return meta

def read_checkpoint(run_dir) -> dict:
    "A run folder's checkpoint.pt; a clear error naming the file when it is broken."
    f = Path(run_dir) / "checkpoint.pt"
    try: d = torch.load(f, weights_only=False)
    except FileNotFoundError: raise ValueError(f"{str(f)!r} is missing") from None
    except Exception as e: raise ValueError(f"{str(f)!r} is broken ({type(e).__name__}: {str(e)[:200]}); {_FORCE}") from None
    if not isinstance(d, dict): raise ValueError(f"{str(f)!r} is broken: not a checkpoint dict; {_FORCE}")
    return d

def _atomic_write(path: Path, write):
    tmp = path.with_name(path.name + ".tmp")
    write(tmp); os.replace(tmp, path)

def _with_new_fields(d: dict, base: dict) -> dict:
    "`d` with the fields it lacks (settings added after it was saved) taken from `base`, the dataclass defaults."
    return {k: (_with_new_fields(d[k], v) if isinstance(v, dict) and isinstance(d.get(k), dict) else d.get(k, v)) for k, v in base.items()} | \
           {k: v for k, v in d.items() if k not in base}

def _comparable(cfg_dict: dict) -> dict:
    d = _with_new_fields(json.loads(json.dumps(cfg_dict)), json.loads(json.dumps(asdict(AgentConfig()))))
    d.pop("episodes", None); return d

def prepare_run_dir(cfg: AgentConfig, out, resume: bool = False, force: bool = False) -> Path | None:
    "Check the run folder before any work; returns it (None when `out` is None). Raises ValueError with the reason."
    if resume and force: raise ValueError("give `resume` or `force`, not both")
    if out is None:
        if resume: raise ValueError("`resume` needs an `out` folder")
        return None
    if not isinstance(out, (str, os.PathLike)) or str(out) == "": raise ValueError(f"`out` must be a folder path, got {out!r}")
    out = Path(out)
    if out.exists() and not out.is_dir(): raise ValueError(f"`out` {str(out)!r} exists and is not a folder")
    cfg_file = out / "config.json"
    if resume:
        if not cfg_file.exists(): raise ValueError(f"cannot resume: {str(out)!r} holds no run (no config.json)")
        saved = read_config(out)["config"]
        if _comparable(saved) != _comparable(asdict(cfg)):
            diff = sorted(k for k in set(saved) | set(asdict(cfg)) if k != "episodes" and json.dumps(saved.get(k)) != json.dumps(asdict(cfg).get(k)))
            raise ValueError(f"cannot resume {str(out)!r}: it was made with another config (differs in {diff}); use a new `out` or `force`")
        return out
    if out.exists() and any(out.iterdir()) and not force:
        raise ValueError(f"`out` {str(out)!r} already holds files: pass `resume` to continue the run or `force` to start over")
    try: out.mkdir(parents=True, exist_ok=True)
    except OSError as e: raise ValueError(f"cannot create `out` {str(out)!r}: {e}") from None
    if not os.access(out, os.W_OK): raise ValueError(f"`out` {str(out)!r} is not writable")
    if force:
        for f in ["checkpoint.pt", "metrics.csv", "config.json"]: (out / f).unlink(missing_ok=True)
    return out

def metrics_text(rows) -> str:
    "metrics.csv's text for `rows` (the columns of their own definitions: `METRICS`, or `OLD_METRICS` for older runs)."
    import io
    buf = io.StringIO()
    have = list(rows[0]) if rows else METRICS      # the rows' own columns, in METRICS order: a column added later is not invented
    fields = [k for k in METRICS if k in have] + [k for k in have if k not in METRICS] if "ksd_kept" in have or not rows else OLD_METRICS
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\r\n")
    w.writeheader(); w.writerows(rows)
    return buf.getvalue()

def write_metrics(rows, out: Path) -> bool:
    "Rewrite `out`/metrics.csv from `rows` (atomic) unless it already holds exactly that; whether it was written."
    f, text = Path(out) / "metrics.csv", metrics_text(rows)
    try:
        if f.read_bytes().decode() == text: return False
    except (OSError, UnicodeDecodeError): pass
    _atomic_write(f, lambda p: p.write_bytes(text.encode()))
    return True

def save_run(agent: PSRLAgent, out: Path):
    "Checkpoint first (atomic), then metrics.csv rewritten from the checkpoint's rows (atomic)."
    _atomic_write(out / "checkpoint.pt", lambda p: torch.save(agent.state_dict(), p))
    write_metrics(agent.rows, out)

def _load_agent_state(agent: PSRLAgent, out: Path):
    try: agent.load_state_dict(read_checkpoint(out))
    except ValueError: raise
    except Exception as e:
        raise ValueError(f"{str(out / 'checkpoint.pt')!r} does not fit this run's config ({type(e).__name__}: {str(e)[:200]}); {_FORCE}") from None

def train(env: str = "cartpole", algo: str = "ksrl", episodes: int | None = None, seed: int = 0, oracle_reward: bool = True,
          out=None, resume: bool = False, force: bool = False, progress: bool = True, **overrides) -> list[dict]:
    "Train `algo` on `env` for `episodes` planned episodes (after one random); per-episode metrics rows. See `AgentConfig`."
    kw = dict(seed=seed, oracle_reward=oracle_reward, **overrides)
    if episodes is not None: kw["episodes"] = episodes
    cfg = default_config(env, algo, **kw)
    out = prepare_run_dir(cfg, out, resume, force)
    old_threads = torch.get_num_threads(); torch.set_num_threads(cfg.threads)
    try:
        agent = PSRLAgent(cfg)
        if out is not None:
            if resume and (out / "checkpoint.pt").exists():
                _load_agent_state(agent, out)
                if agent.rows and "ksd_kept" not in agent.rows[0] and agent.episode < cfg.episodes:
                    raise ValueError(f"cannot resume {str(out)!r}: its rows use the old metric definitions (`OLD_METRICS`); "
                                     f"continuing would mix two definitions in one file. Start a new run folder")
                if write_metrics(agent.rows, out) and progress:     # the checkpoint's rows are the truth: a short or garbled csv is repaired
                    print(f"repaired {out / 'metrics.csv'} from the checkpoint ({len(agent.rows)} episodes)", file=sys.stderr)
            elif resume:
                try: done = read_metrics(out) if (out / "metrics.csv").exists() else []
                except Exception as e: raise ValueError(f"cannot resume {str(out)!r}: checkpoint.pt is missing and metrics.csv is unreadable ({e}); {_FORCE}") from None
                if done and len(done) >= cfg.episodes + 1 and [int(r["episode"]) for r in done] == list(range(len(done))):
                    return done[:cfg.episodes + 1]                 # a finished run whose checkpoint was removed: nothing to do
                if done: raise ValueError(f"cannot resume {str(out)!r}: checkpoint.pt is missing while metrics.csv holds {len(done)} "
                                          f"episodes (of {cfg.episodes + 1}); {_FORCE}")
            now = provenance()
            if now["code_differs_from_head"]:
                msg = (f"WARNING: ksrl/ differs from git HEAD {now['commit']}: run {str(out)!r} is made by uncommitted code "
                       f"(code hash {now['code_hash']}, recorded in config.json); commit first for runs others can rerun")
                warnings.warn(msg, stacklevel=2); print(msg, file=sys.stderr, flush=True)
            if not resume: meta = dict(config=asdict(cfg), **now)
            elif agent.episode < cfg.episodes:   # the run's first commit stays; each resume that has work left is recorded
                meta = {**read_config(out), "config": asdict(cfg)}   # `episodes` may have grown
                meta.setdefault("resumed", []).append(dict(from_episode=agent.episode + 1, **now))
            else: meta = None                    # a finished run: its config.json is left as it is
            if meta is not None: _atomic_write(out / "config.json", lambda p: p.write_text(json.dumps(meta, indent=1)))
        bar = tqdm(total=cfg.episodes + 1, initial=agent.episode + 1, desc=f"{cfg.algo} {cfg.env} seed {cfg.seed}", disable=not progress)
        while agent.episode < cfg.episodes:
            row = agent.run_episode(progress)
            if out is not None: save_run(agent, out)
            bar.update(1); bar.set_postfix(ret=f"{row['return']:.0f}", size=row["dictionary_size"])
        bar.close()
        return agent.rows
    finally: torch.set_num_threads(old_threads)

def read_metrics(path) -> list[dict]:
    """Rows of a run's metrics.csv (`path`: the file or its folder), numbers parsed. Runs written with the old columns
    (`OLD_METRICS`) get the new ones where they mean the same: `ksd_kept` from KSRL's `ksd`, `post_var` from `posterior_var`
    on cart-pole and pendulum (no constant outputs there); otherwise NaN (`ksd_dense` needs the run's models)."""
    p = Path(path); p = p / "metrics.csv" if p.is_dir() else p
    def num(v, i, k):
        try: return float(v) if v not in ("", None) else math.nan
        except (TypeError, ValueError): raise ValueError(f"{str(p)!r}: row {i + 1}, column {k!r} holds {v!r}, not a number") from None
    try:
        with open(p, newline="") as f: rows = [{k: num(v, i, k) for k, v in r.items()} for i, r in enumerate(csv.DictReader(f))]
    except (OSError, UnicodeDecodeError, csv.Error) as e: raise ValueError(f"{str(p)!r} is unreadable ({type(e).__name__}: {e})") from None
    if rows and "ksd" in rows[0] and "ksd_kept" not in rows[0]:
        cf = p.parent / "config.json"
        cfg = json.loads(cf.read_text()).get("config", {}) if cf.exists() else {}
        for r in rows:
            r["ksd_kept"] = r["ksd"] if cfg.get("algo") == "ksrl" else math.nan
            r["ksd_dense"], r["epistemic_to_noise"] = math.nan, math.nan
            r["post_var"] = r["posterior_var"] if cfg.get("env") in ("cartpole", "pendulum") else math.nan
    return rows

# The return a task counts as solved (first episode at threshold, in tables): cart-pole balances 150 of 200 steps; the
# pendulum's -400 is about 20 steps of swing-up then holding; the 7-DOF tasks' thresholds sit near where the paper's
# MPC-PSRL curves flatten (reacher -150 with the light planner's reach; pusher -150)
THRESHOLDS = {"cartpole": 150.0, "pendulum": -400.0, "reacher": -150.0, "pusher": -150.0}

def mean_return(rows) -> float:
    "Mean return over the planned episodes (1..K): the per-episode regret the theory bounds, up to the optimum's return."
    return float(np.mean([r["return"] for r in rows[1:]])) if len(rows) > 1 else math.nan

def first_at(rows, threshold: float) -> float:
    "The first planned episode whose return reaches `threshold` (NaN if none)."
    hit = [int(r["episode"]) for r in rows[1:] if r["return"] >= threshold]
    return float(hit[0]) if hit else math.nan

def paired_difference(a, b, level: float = 0.95) -> dict:
    """Mean of the paired differences a_i - b_i (runs that share a seed: the same env seeds and random first episode) with
    its Student-t `level` interval."""
    from scipy import stats
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if d.ndim != 1 or len(d) < 2: raise ValueError(f"`a` and `b` must be two equal-length lists of at least 2 values, got {len(d)}")
    m, se = float(d.mean()), float(d.std(ddof=1) / math.sqrt(len(d)))
    h = float(stats.t.ppf(0.5 + level / 2, len(d) - 1) * se)
    return dict(n=len(d), mean=m, lo=m - h, hi=m + h)

TUNING_SEEDS = (0, 1, 2)                  # every choice (floor, recipe, planner) was made on these
EVAL_SEEDS = (100, 101, 102, 103, 104)    # headline numbers are reported on these, on which nothing was tuned

def last_return(rows, last: int = 3) -> float:
    "Mean return of a run's last `last` episodes (`rows` as `read_metrics` gives them)."
    return float(np.mean([r["return"] for r in rows[-last:]]))


# %% [markdown]
# ### Checks of the machinery (tiny budgets)
#
# Every algorithm runs; KSRL's dictionary never falls below its floor nor grows beyond the candidates; MPC-PSRL keeps
# everything; the metrics file has one row per episode; and an interrupted run, resumed, gives **the same rows** as one
# that ran straight through (timings aside) — the checkpoint holds every RNG state.

# %%
tiny = dict(max_steps=25, cem=dict(popsize=30, elites=5, horizon=8, iterations=2), model=dict(hidden=32, epochs=2, min_steps=20),
            reward_model=dict(hidden=32, epochs=2, min_steps=20), thin=dict(floor_c=0.05))
TIMING = {"plan_s", "train_s", "thin_s", "wall_s", "metric_s"}
def same_rows(a, b): return json.dumps([{k: v for k, v in r.items() if k not in TIMING} for r in a]) == json.dumps([{k: v for k, v in r.items() if k not in TIMING} for r in b])  # NaN == NaN here

with tempfile.TemporaryDirectory() as tmp:
    for algo in ALGOS:
        rows = train("cartpole", algo, episodes=3, out=f"{tmp}/{algo}", progress=False, **tiny)
        assert [r["episode"] for r in rows] == [0, 1, 2, 3] and len(read_metrics(f"{tmp}/{algo}")) == 4
        sizes = [r["dictionary_size"] for r in rows]
        if algo == "mpc-psrl": assert sizes == [25, 50, 75, 100]
        else: assert all(min(r["floor"], r["transitions"]) <= r["dictionary_size"] <= r["transitions"] for r in rows) and sizes[-1] < 100
    straight = read_metrics(f"{tmp}/ksrl")
    train("cartpole", "ksrl", episodes=1, out=f"{tmp}/resumed", progress=False, **tiny)
    rows = train("cartpole", "ksrl", episodes=3, out=f"{tmp}/resumed", resume=True, progress=False, **tiny)
    assert same_rows(read_metrics(f"{tmp}/resumed"), straight) and len(rows) == 4
    print("resumed run = straight run:", same_rows(read_metrics(f"{tmp}/resumed"), straight))
    with pytest.raises(ValueError, match="already holds files"): train("cartpole", "ksrl", episodes=3, out=f"{tmp}/ksrl", progress=False, **tiny)
    with pytest.raises(ValueError, match="another config"):
        train("cartpole", "ksrl", episodes=3, out=f"{tmp}/ksrl", resume=True, progress=False, **{**tiny, "seed": 1})
    before = (Path(tmp) / "ksrl" / "metrics.csv").read_text()
    with pytest.raises(TypeError): train("cartpole", "ksrl", episodes=3, out=f"{tmp}/ksrl", resume=True, progress=False, **{**tiny, "thin": dict(alpha="x")})
    assert (Path(tmp) / "ksrl" / "metrics.csv").read_text() == before     # nothing written is lost
    rows = train("cartpole", "ksrl", episodes=2, oracle_reward=False, out=f"{tmp}/learned", progress=False, **tiny)
    assert len(rows) == 3
    for env in ["pendulum", "reacher", "pusher"]:
        for algo in ["mpc-psrl", "ksrl"]:
            rows = train(env, algo, episodes=1, progress=False, **{**tiny, "max_steps": 10})
            assert len(rows) == 2 and all(math.isfinite(r["return"]) for r in rows)


# %% [markdown]
# ## Which score: conditional or paper-literal
#
# On transitions whose $s'$ is drawn *from the model itself* (so the model is exactly right), the conditional KSD must
# average to zero and the paper-literal one need not. Take a model fitted on a random cart-pole episode, the episode's
# $(s,a)$, and fresh $s'\sim p(\cdot\mid s,a)$ from its predictive; compute the U-statistic KSD² of each kind over replicates:

# %%
#| export
def u_statistic(K) -> float:
    "Σ_{i≠j} K_ij / (n(n-1)): the unbiased estimate of KSD²."
    n = len(K); return float((K.sum() - K.diagonal().sum()) / (n * (n - 1)))

def score_bias(env: str = "cartpole", n: int = 200, replicates: int = 20, seed: int = 0) -> dict:
    "U-statistic KSD² of both score options on transitions sampled from a fitted model (mean and s.e. over replicates)."
    from ksrl.models import random_transitions
    t = ENVS[env]
    S, A, S2, _ = random_transitions(env, 2 * n, seed)
    m = DynamicsModel(t.obs_dim, t.act_dim, ModelConfig(hidden=64, layers=LAYERS[env], epochs=10), seed=seed)
    m.fit_transitions(S, A, S2, torch.Generator().manual_seed(seed))
    S, A = S[:n], A[:n]
    mu, var = m.predict_next(S, A)
    g, out = torch.Generator().manual_seed(seed + 1), {}
    for score in SCORES:
        tc, vals = ThinConfig(score=score), []
        for r in range(replicates):
            S2s = (mu + var.sqrt() * torch.randn(mu.shape, generator=g, dtype=mu.dtype)).numpy()
            vals.append(u_statistic(stein_matrix(*points_and_scores(m, S, A, S2s, score), t.obs_dim, tc)))
        out[score] = (float(np.mean(vals)), float(np.std(vals, ddof=1) / math.sqrt(replicates)))
    return out


# %%
bias = score_bias("cartpole", n=200, replicates=20)
for k, (mean, se) in bias.items(): print(f"{k:12s} U-statistic KSD² = {mean:+.4f} ± {se:.4f} (s.e., 20 replicates of 200 model-sampled transitions)")
assert abs(bias["conditional"][0]) < 3 * bias["conditional"][1] + 1e-3       # mean zero: the model is right
assert bias["joint"][0] > 3 * bias["joint"][1]                              # biased although the model is right

# %% [markdown]
# ### What the joint score is, in $(s,a,e)$ coordinates
#
# Hold the scaled residual $e$ fixed and write $s'=m(s,a)+\sigma\odot e$. The density of $e$ given $(s,a)$ is that of
# $s'$ times the constant Jacobian $\prod_j\sigma_j$, so
#
# $$\log p(e\mid s,a)=\sum_j\Big[-\frac{\sigma_j^2e_j^2}{2\,v_j(s,a)}-\tfrac12\log v_j(s,a)\Big]+\text{const}.$$
#
# The predictive mean $m(s,a)$ has dropped out: with $e$ fixed, $s'$ moves with it. Differentiating,
#
# $$\nabla_{(s,a)}\log p(e\mid s,a)=\sum_j\tfrac12\Big(\frac{\sigma_j^2e_j^2}{v_j}-1\Big)\nabla_{(s,a)}\log v_j(s,a).$$
#
# Two facts follow. Under the model $\sigma_je_j/\sqrt{v_j}\sim N(0,1)$, so the bracket has mean zero at every $(s,a)$; and
# inside the data the predictive variance $v_j$ is nearly the noise, flat in $(s,a)$, so $\nabla\log v_j\approx0$. The
# $(s,a)$ block of the joint score is therefore close to zero where the data are, and large only at the data's edge where
# the epistemic part of $v$ grows. A Stein kernel whose score vanishes on a block keeps, on that block, only the base
# kernel's own terms ($\sum_l\partial^2k/\partial x_l\partial y_l$ and the cross terms with $e$); they reward points that are
# far apart, so thinning by this KSD acts as a **space-filling criterion on $(s,a)$**, not as a test of the model's fit.
# Nor is it the paper-literal KSD in raw $(s,a,s')$: there $s'$ is held fixed, and the $(s,a)$ score carries the mean's
# gradient, $\sum_j (s'_j-m_j)/v_j\,\nabla m_j$ — large, because $v$ is tiny.
#
# Checked: the $(s,a)$ block that `points_and_scores` computes by autograd equals the formula, and its size against the
# $e$ block and against the raw-coordinate score:

# %%
from ksrl.models import random_transitions
S_, A_, S2_, _ = random_transitions("cartpole", 400, seed=0)
m_ = DynamicsModel(4, 1, ModelConfig(hidden=64, epochs=10), seed=0).fit_transitions(S_, A_, S2_, torch.Generator().manual_seed(0))
H_, sc_ = points_and_scores(m_, S_, A_, S2_, "joint")
St_, At_ = torch.from_numpy(S_).requires_grad_(True), torch.from_numpy(A_).requires_grad_(True)
mu_, v_ = m_.predict_torch(St_, At_)
sig_ = v_.detach().mean(0).sqrt(); e_ = torch.from_numpy(H_[:, -4:])
w_ = 0.5 * (sig_ ** 2 * e_ ** 2 / v_.detach() - 1)                 # the bracket, held fixed: its gradient is Σ_j w_j ∇ log v_j
gS_, gA_ = torch.autograd.grad((w_ * torch.log(v_)).sum(), (St_, At_))
np.testing.assert_allclose(sc_[:, :5], np.hstack([gS_.numpy(), gA_.numpy()]), rtol=1e-6, atol=1e-9)
raw = m_.log_prob(St_, At_, torch.from_numpy(S2_))                    # the score in raw (s, a, s'), s' held fixed
gS_raw, gA_raw = torch.autograd.grad(raw.sum(), (St_, At_))
size = lambda a: float(np.abs(a).mean())
sa_block, e_block, raw_block = size(sc_[:, :5]), size(sc_[:, 5:]), size(np.hstack([gS_raw.numpy(), gA_raw.numpy()]) * H_[:, :5].std(0))
print(f"mean |score|, (s, a) block in (s, a, e): {sa_block:.3f};  e block: {e_block:.3f};  "
      f"(s, a) block in raw (s, a, s') (times the data's sd): {raw_block:.1f}")
assert sa_block < e_block / 3 and raw_block > 10 * e_block


# %% [markdown]
# So in these coordinates the "joint" score is almost the conditional one with a zero $(s,a)$ block, plus a kernel that
# spreads points over $(s,a)$. Two dictionary rules of the same size isolate those two parts: `score="zero_sa"` (the joint
# kernel's form with an exactly-zero $(s,a)$ score) and `algo="kcenter"` (farthest-point selection on standardised
# $(s,a)$, no Stein kernel at all); the runs are in the results below (`results/agents/corrected.sh`, item 3). If they do
# as well as the joint score, the paper's score works as a *design* criterion — keep a spread of state-actions — not as a
# Stein discrepancy.
#
# **Selection by residuals.** Both scores select on $e$, the response. The BLR fitted on the kept set is then not the
# posterior of a random subsample: KSD removal keeps the points whose residuals cancel each other and drops the typical
# ones, which moves the noise estimate. The committed cart-pole runs (oracle reward, floor $c=0.3$, 3 seeds) show it in
# the final noise standard deviation the BLR estimates (the true one is 0.01):

# %%
def final_noise_sd(sub):    # the committed runs, from the notebook's folder nbs/
    runs = [read_metrics(f.parent) for f in sorted((Path("..") / "results" / "agents" / sub).rglob("metrics.csv"))]
    return float(np.mean([r[-1]["noise_sd"] for r in runs])), len(runs)
nsd = {name: final_noise_sd(sub) for name, sub in [("KSRL (joint)", "cartpole-floor/ksrl/c0.3_a0.5"), ("MPC-PSRL", "cartpole-floor/mpc-psrl"),
                                                   ("random, same size", "cartpole-floor/random/c0.3_a0.5")]}
for name, (v, n) in nsd.items(): print(f"{name:18} final noise sd {v:.4f} ({n} seeds)")
assert nsd["KSRL (joint)"][0] > 1.3 * max(nsd["MPC-PSRL"][0], nsd["random, same size"][0])


# %% [markdown]
# KSRL's dictionary over-states the noise by half again against the dense and the random dictionary of the same size, whose
# estimates are near the truth: its posterior is a posterior of a *selected* sample. A simple variant would estimate the
# noise on all transitions and keep only the posterior on the dictionary; it is not run here.

# %% [markdown]
# ## Figures and summaries of runs
#
# `plot_runs` draws, for a list of run folders grouped by label, the five per-episode curves the paper shows: return,
# dictionary size, return against cumulative wall-clock, the dictionary's KSD, and the posterior variance (mean ±
# std over the seeds in each group). `summarize` gives one line per group.

# %%
#| export
def run_label(cfg: dict) -> str:
    "A short label of a run's config: algorithm, and for the sized ones the floor (c, alpha)."
    t = cfg["thin"]
    base = cfg["algo"] + ("" if cfg["oracle_reward"] else " (learned r)")
    return base if cfg["algo"] == "mpc-psrl" else f"{base} c={t['floor_c']:g} α={t['alpha']:g}"

def load_runs(dirs, envs: dict | None = None) -> dict:
    "{label: [rows of each run]} for run folders `dirs` (label from each config.json); `envs`, if given, gets {label: task}."
    groups = {}
    for d in dirs:
        d = Path(d)
        if not (d / "metrics.csv").exists(): continue
        cfg, rows = read_config(d)["config"], read_metrics(d)
        if not rows: continue                               # a header-only file: no episode finished yet
        groups.setdefault(run_label(cfg), []).append(rows)
        if envs is not None: envs[run_label(cfg)] = cfg["env"]
    return groups

def _curve(runs, key, cumulative=False):
    "(episodes, values (runs × episodes)) of `key`, cut to the shortest run."
    n = min(len(r) for r in runs)
    a = np.array([[row[key] for row in r[:n]] for r in runs], dtype=float)
    if cumulative: a = np.cumsum(np.nan_to_num(a), 1)
    return np.arange(n), a

def plot_runs(dirs, path=None, title: str = ""):
    "Return, dictionary size, return vs wall-clock, KSD and posterior variance per episode (mean ± std over seeds)."
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    groups = load_runs(dirs)
    if not groups: raise ValueError(f"no finished episodes in {list(map(str, dirs))}: nothing to plot")
    fig, ax = plt.subplots(1, 5, figsize=(22, 4))
    for i, (label, runs) in enumerate(sorted(groups.items())):
        col = f"C{i % 10}"
        for a, key, ylabel in [(ax[0], "return", "return"), (ax[1], "dictionary_size", "dictionary size"),
                               (ax[3], "ksd_dense", "KSD of the dictionary, all-data posterior"),
                               (ax[4], "post_var", "epistemic var. of Δs / Var(Δs), random ep.")]:
            x, y = _curve(runs, key)
            with warnings.catch_warnings():   # episode 0 has no KSD: an all-NaN column is expected
                warnings.simplefilter("ignore", RuntimeWarning); m, s = np.nanmean(y, 0), np.nanstd(y, 0)
            a.plot(x, m, color=col, label=f"{label} ({len(runs)})"); a.fill_between(x, m - s, m + s, color=col, alpha=0.15)
            a.set(xlabel="episode", ylabel=ylabel)
        _, w = _curve(runs, "wall_s", cumulative=True); _, r = _curve(runs, "return")
        ax[2].plot(w.mean(0) / 60, r.mean(0), color=col); ax[2].set(xlabel="wall-clock (min, mean over seeds)", ylabel="return")
    for a in ax[1:2].tolist() + ax[3:].tolist():   # log scale where there is something positive to show (old runs: NaN columns)
        ys = np.concatenate([np.asarray(l.get_ydata(), dtype=float) for l in a.get_lines()] or [np.zeros(0)])
        if (np.isfinite(ys) & (ys > 0)).any(): a.set_yscale("log")
        else: a.text(0.5, 0.5, "not recorded by these runs", ha="center", va="center", transform=a.transAxes, color="gray")
    ax[0].legend(fontsize=7)
    fig.suptitle(title); fig.tight_layout()
    if path is not None: fig.savefig(path, dpi=90)
    return fig

def summarize(dirs, last: int = 3) -> list[dict]:
    "Per label: seeds, mean return of the last `last` episodes (mean and min over seeds), final size, total wall-clock."
    out = []
    envs = {}
    for label, runs in sorted(load_runs(dirs, envs).items()):
        lastret = [last_return(rows, last) for rows in runs]
        firsts = [first_at(rows, THRESHOLDS[envs[label]]) for rows in runs]
        out.append(dict(label=label, seeds=len(runs), episodes=min(len(r) for r in runs) - 1,
                        last_return=float(np.mean(lastret)), last_return_min=float(np.min(lastret)),
                        mean_return=float(np.mean([mean_return(rows) for rows in runs])),
                        first_at=float(np.nanmean(firsts)) if not all(map(math.isnan, firsts)) else math.nan,
                        final_size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                        wall_min=float(np.mean([sum(r["wall_s"] for r in rows) for rows in runs]) / 60),
                        plan_s=float(np.mean([sum(r["plan_s"] for r in rows) for rows in runs])),
                        train_s=float(np.mean([sum(r["train_s"] for r in rows) for rows in runs])),
                        thin_s=float(np.mean([sum(r["thin_s"] for r in rows) for rows in runs]))))
    return out

def format_summary(rows) -> str:
    head = (f"{'run':34} {'seeds':>5} {'ep':>3} {'last-3 return':>14} {'(min)':>7} {'mean, all ep.':>13} {'first at thr.':>13} "
            f"{'final |D|':>9} {'wall min':>8} {'plan s':>7} {'train s':>7} {'thin s':>6}")
    return "\n".join([head] + [f"{r['label']:34} {r['seeds']:5d} {r['episodes']:3d} {r['last_return']:14.1f} {r['last_return_min']:7.1f} "
                               f"{r['mean_return']:13.1f} {r['first_at']:13.1f} "
                               f"{r['final_size']:9.0f} {r['wall_min']:8.2f} {r['plan_s']:7.1f} {r['train_s']:7.1f} {r['thin_s']:6.1f}" for r in rows])


# %% [markdown]
# ## Many runs: jobs on local processes
#
# `run_jobs` runs a list of `(folder, train kwargs)` jobs on `workers` local processes (each with its own torch
# threads). A finished run is skipped, an interrupted one resumed, so rerunning the same command after an interruption
# only does what is missing. (The experiments' sweeps move this onto Ray.)

# %%
#| export
def run_finished(folder, episodes: int) -> bool:
    p = Path(folder) / "metrics.csv"
    return p.exists() and len(read_metrics(p)) >= episodes + 1

def _job(args):
    folder, kw = args
    resume = (Path(folder) / "config.json").exists()
    t0 = time.time()
    train(out=folder, resume=resume, progress=False, **kw)
    return folder, time.time() - t0

def run_jobs(jobs, workers: int = 2, progress: bool = True):
    "Run `(folder, kwargs)` jobs not yet finished on `workers` processes; skip finished ones, resume interrupted ones."
    todo = [(f, kw) for f, kw in jobs if not run_finished(f, default_config(kw.get("env", "cartpole"), kw.get("algo", "ksrl"),
                                                                              **{k: v for k, v in kw.items() if k not in ("env", "algo")}).episodes)]
    if progress: print(f"{len(jobs) - len(todo)} of {len(jobs)} runs already finished; {len(todo)} to run on {workers} processes", flush=True)
    if not todo: return []
    if workers == 1: return [_job(j) for j in tqdm(todo, desc="runs", disable=not progress)]
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    done = []
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as ex:
        futs = [ex.submit(_job, j) for j in todo]
        for f in tqdm(as_completed(futs), total=len(futs), desc="runs", disable=not progress):
            done.append(f.result())
            if progress: tqdm.write(f"finished {done[-1][0]} in {done[-1][1]:.0f} s")
    return done

LIGHT_CEM = dict(popsize=100, elites=10, horizon=20, iterations=3)   # the sweeps' planner: ~10x cheaper than the paper's

def floor_sweep_jobs(root, env: str = "cartpole", seeds=(0, 1, 2), floor_cs=(0.1, 0.3, 0.5, 1.0), alphas=(0.0, 0.5, 1.0),
                     random_alpha: float = 0.5, **overrides) -> list:
    "Jobs of the floor sweep: KSRL over floor_c × alpha, the random same-size buffer at `random_alpha`, and MPC-PSRL."
    root, jobs = Path(root), []
    overrides = {"cem": LIGHT_CEM, **overrides}
    cfg0 = default_config(env, "ksrl", **overrides)
    K, H = cfg0.episodes, min(cfg0.max_steps or ENVS[env].horizon, ENVS[env].horizon)
    def never_thins(c, a):  # the floor is at least the data at every episode: the run is MPC-PSRL's, RNG draw for RNG draw
        tc = ThinConfig(floor_c=c, alpha=a)
        return all(size_floor(tc, k + 1, (k + 1) * H) >= (k + 1) * H for k in range(1, K + 1))
    for seed in seeds:
        jobs.append((root / f"mpc-psrl/s{seed}", dict(env=env, algo="mpc-psrl", seed=seed, **overrides)))
        for c in floor_cs:
            for a in alphas:
                if never_thins(c, a): continue
                th = dict(floor_c=c, alpha=a)
                jobs.append((root / f"ksrl/c{c:g}_a{a:g}/s{seed}", dict(env=env, algo="ksrl", seed=seed, thin=th, **overrides)))
            jobs.append((root / f"random/c{c:g}_a{random_alpha:g}/s{seed}",
                         dict(env=env, algo="random", seed=seed, thin=dict(floor_c=c, alpha=random_alpha), **overrides)))
    return jobs

def agent_jobs(root, seeds=(0, 1, 2), envs=("cartpole", "pendulum", "reacher", "pusher"), **overrides) -> list:
    "Jobs of the per-environment targets: MPC-PSRL and KSRL (defaults), oracle reward, and cart-pole with the learned reward (cart-pole's oracle runs are the floor sweep's)."
    root, jobs = Path(root), []
    overrides = {"cem": LIGHT_CEM, **overrides}
    for seed in seeds:
        for env in envs:
            extra = dict(episodes=20) if env == "pusher" else {}
            if env == "pusher" and seed > 0: continue   # the pusher's curve: one seed here (its 200 episodes: the experiments)
            for algo in ("mpc-psrl", "ksrl"):
                if env != "cartpole":   # cart-pole with the oracle reward: the floor sweep's runs (its defaults are one point)
                    jobs.append((root / f"{env}/{algo}/s{seed}", dict(env=env, algo=algo, seed=seed, **extra, **overrides)))
                else:   # the learned reward fitting the env's 0/1 reward (the default), and fitting the planner's reward
                    jobs.append((root / f"{env}-learned-reward/{algo}/s{seed}",
                                 dict(env=env, algo=algo, seed=seed, oracle_reward=False, **overrides)))
                    jobs.append((root / f"{env}-learned-planning-reward/{algo}/s{seed}",
                                 dict(env=env, algo=algo, seed=seed, oracle_reward=False, reward_target="planning", **overrides)))
    return jobs

def ablation_jobs(root, seeds=(0, 1, 2), **overrides) -> list:
    "KSRL on cart-pole (defaults): the conditional score instead of the joint one; the network on all data; the learned reward on all data."
    root, overrides = Path(root), {"cem": LIGHT_CEM, **overrides}
    jobs = [(root / f"cartpole-{name}/ksrl/s{seed}", dict(env="cartpole", algo="ksrl", seed=seed, thin=th, **overrides))
            for seed in seeds for name, th in [("conditional-score", dict(score="conditional")), ("net-on-all-data", dict(net_data="all"))]]
    return jobs + [(root / f"cartpole-learned-reward-on-all-data/ksrl/s{seed}",   # the learned reward fitted on all data
                    dict(env="cartpole", algo="ksrl", seed=seed, oracle_reward=False, reward_data="all", **overrides)) for seed in seeds]


# %% [markdown]
# ## Summary
#
# * Algorithm 1 in code: one random episode; then per episode draw one model (and reward model) from the posterior,
#   plan every step with CEM or iCEM on it (`05_planning`), append the episode, and — for KSRL — thin the candidates
#   $\widetilde{\mathcal D}_{k+1}=\mathcal D_k\cup C$ by Algorithm 2 with budget $\epsilon_k=\epsilon_0k^{-(1+\alpha)}$ down to at
#   most the floor $\max(\lceil c\,f(\cdot)\rceil, p)$.
# * A transition is the point $h=(s,a,e)$, $e=(s'-m(s,a))/\sigma$ the model's scaled residual; the **conditional** score
#   acts on $e$ only (an unbiased KSD under the model), the **joint** score adds $\nabla_{(s,a)}\log p(e\mid s,a)=
#   \sum_j\tfrac12(\sigma_j^2e_j^2/v_j-1)\nabla\log v_j$, near zero inside the data, so in practice a space-filling term.
# * The posterior is scored on the candidates (the BLR refitted on $\widetilde{\mathcal D}_{k+1}$), the BLR never sees fewer
#   points than features, and outputs that never move are pinned.
# * Runs are folders: the checkpoint is the truth, written before the csv; resuming repairs, never loses, a row; every
#   step's observation and reward are checked; `config.json` records the commit and a hash of the code that ran.
# * Metrics compare across algorithms: `ksd_dense` (every dictionary under the all-data posterior), `post_var` (epistemic
#   over the random episode's variance of $\Delta s$, outputs that move), and the mean return over all planned episodes.
#
# ## Exercises
#
# 1. Cart-pole runs 15 planned episodes of 200 steps after the random one. With $c=0.3$, $\alpha=\tfrac12$ and $f$ evaluated at
#    the transitions seen, what is KSRL's floor after the last episode? Does the feature floor (201) matter there, and after
#    the first planned episode? (Checked below.)
# 2. Under the model, $s'_j\sim N(m_j,v_j)$ given $(s,a)$. What is $\mathbb E[\sigma_j^2e_j^2/v_j]$, and what does it say about
#    the mean of the joint score's $(s,a)$ block at a fixed $(s,a)$? (Checked below by sampling from a fitted model.)
# 3. MPC-PSRL and KSRL with the same seed see the same first episode. Why does the code guarantee it, and why do paired
#    differences between the two need it? (Checked below on tiny runs.)

# %%
#| hide
# Exercise 1: ceil(0.3 sqrt(3200^1.5 log 3200)) = 363 > 201; after the first planned episode (400 seen) the floor is 201
assert size_floor(ThinConfig(), 16, 3200, features=201) == size_floor(ThinConfig(), 16, 3200) == 363
assert size_floor(ThinConfig(), 2, 400, features=201) == 201 > size_floor(ThinConfig(), 2, 400)
# Exercise 2: E[σ² e²/v] = 1, so the bracket (σ² e²/v - 1)/2 has mean 0 and so does the (s, a) block, point by point
mu2, v2 = m_.predict_next(S_[:50], A_[:50])
S2_draw = (mu2 + v2.sqrt() * torch.randn(2000, *mu2.shape, generator=torch.Generator().manual_seed(3), dtype=mu2.dtype)).numpy()
sig2 = v2.mean(0)
ratio = (((S2_draw - mu2.numpy()) ** 2 / sig2.numpy()) * sig2.numpy() / v2.numpy()).mean((0, 1))
assert np.allclose(ratio, 1, atol=0.02), ratio
# Exercise 3: the random first episode is drawn from the run's own seed (env seed episode_seed(seed, 0) and the run's rng)
ra = train("cartpole", "mpc-psrl", episodes=1, seed=4, progress=False, **tiny)
rb = train("cartpole", "ksrl", episodes=1, seed=4, progress=False, **tiny)
assert ra[0]["return"] == rb[0]["return"] and ra[0]["transitions"] == rb[0]["transitions"]

# %% [markdown]
# ## Appendix: the runs, and how the configuration was found
#
# Everything below is drawn from run folders committed under `results/agents/` (their `metrics.csv` and `config.json`,
# which records the commit that made them), produced by two commands:
#
# ```bash
# .venv/bin/ksrl sweep floor  --out results/agents/cartpole-floor --workers 2   # cart-pole, oracle reward: the floor sweep
# .venv/bin/ksrl sweep agents --out results/agents/envs --workers 2             # the other environments, the learned reward
# bash results/agents/fixes.sh                                                   # the fixes tried for the targets first missed
# ```
#
# Both use a lighter planner than the paper's (`LIGHT_CEM`: popsize 100, 10 elites, horizon 20, 3 iterations, against
# 500/50/30/5 for cart-pole): one planning step then costs ≈ 20 ms instead of ≈ 210 ms on one core of this machine,
# which is what makes ~65 runs fit on two cores. Rerunning a command skips finished runs and resumes interrupted ones.

# %%
#| export
import ksrl as _ksrl
RESULTS = Path(_ksrl.__file__).resolve().parents[1] / "results" / "agents"

def run_dirs(root) -> list[Path]:
    "Every run folder (holding metrics.csv) under `root`."
    return sorted(p.parent for p in Path(root).rglob("metrics.csv"))

def floor_sweep_table(root, last: int = 3) -> list[dict]:
    "Per config of the floor sweep: algo, c, alpha, seeds, final dictionary size and last-`last` return per seed."
    groups = {}
    for d in run_dirs(root):
        cfg, rows = json.loads((d / "config.json").read_text())["config"], read_metrics(d)
        key = (cfg["algo"], cfg["thin"]["floor_c"] if cfg["algo"] != "mpc-psrl" else None, cfg["thin"]["alpha"] if cfg["algo"] != "mpc-psrl" else None)
        groups.setdefault(key, []).append(dict(size=rows[-1]["dictionary_size"], ret=last_return(rows, last),
                                               episodes=len(rows) - 1, wall=sum(r["wall_s"] for r in rows),
                                               mean_ret=mean_return(rows), first=first_at(rows, THRESHOLDS[cfg["env"]])))
    return [dict(algo=a, c=c, alpha=al, seeds=len(v), size=float(np.mean([x["size"] for x in v])), ret=float(np.mean([x["ret"] for x in v])),
                 mean_ret=float(np.mean([x["mean_ret"] for x in v])),
                 first_at=float(np.nanmean([x["first"] for x in v])) if any(not math.isnan(x["first"]) for x in v) else math.nan,
                 ret_min=float(min(x["ret"] for x in v)), ret_max=float(max(x["ret"] for x in v)),
                 episodes=min(x["episodes"] for x in v), wall=float(np.mean([x["wall"] for x in v])))
            for (a, c, al), v in sorted(groups.items(), key=lambda kv: (kv[0][0], kv[0][1] or 0, kv[0][2] or 0))]

def plot_floor_sweep(root, path=None, last: int = 3):
    "Return (mean of the last episodes) against final dictionary size: KSRL per (c, alpha), the random buffer, MPC-PSRL."
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    tab = floor_sweep_table(root, last)
    fig, ax = plt.subplots(figsize=(8, 5))
    marks = {0.0: "o", 0.5: "s", 1.0: "^"}
    for r in tab:
        err = [[r["ret"] - r["ret_min"]], [r["ret_max"] - r["ret"]]]
        if r["algo"] == "ksrl":
            col = {0.0: "C0", 0.5: "C2", 1.0: "C3"}.get(r["alpha"], "C4")
            ax.errorbar(r["size"], r["ret"], yerr=err, fmt=marks.get(r["alpha"], "o"), color=col, capsize=3, ms=7,
                        label=f"KSRL α={r['alpha']:g}")
            ax.annotate(f"c={r['c']:g}", (r["size"], r["ret"]), textcoords="offset points", xytext=(6, -10), fontsize=7, color=col)
        elif r["algo"] == "random":
            ax.errorbar(r["size"] * 1.04, r["ret"], yerr=err, fmt="x", color="C1", capsize=3, ms=8, label="random buffer, same size (α=½)")
        elif r["algo"] == "mpc-psrl":
            ax.errorbar(r["size"], r["ret"], yerr=err, fmt="*", color="k", capsize=3, ms=14, label="MPC-PSRL (all data)")
    h, l = ax.get_legend_handles_labels(); uniq = dict(zip(l, h))
    ax.legend(uniq.values(), uniq.keys(), fontsize=8, loc="lower right")
    ax.set(xscale="log", xlabel="final dictionary size (transitions kept)", ylabel=f"return, mean of the last {last} episodes",
           title="cart-pole, oracle reward: return against dictionary size\n(marker: mean over seeds; bar: min-max over seeds)")
    ax.axhline(150, color="gray", ls=":", lw=1)
    fig.tight_layout()
    if path is not None: fig.savefig(path, dpi=100)
    return fig, tab


# %%
sweep_root = RESULTS / "cartpole-floor"
if run_dirs(sweep_root):
    fig, tab = plot_floor_sweep(sweep_root)
    print(f"{'algo':9} {'c':>5} {'α':>4} {'seeds':>5} {'ep':>3} {'final |D|':>9} {'last-3 return (min..max)':>26} "
          f"{'mean, all ep.':>13} {'first ≥ 150':>11} {'wall min':>8}")
    for r in tab:
        print(f"{r['algo']:9} {r['c'] if r['c'] is not None else '':>5} {r['alpha'] if r['alpha'] is not None else '':>4} {r['seeds']:5d} "
              f"{r['episodes']:3d} {r['size']:9.0f} {r['ret']:10.1f} ({r['ret_min']:5.1f}..{r['ret_max']:5.1f}) "
              f"{r['mean_ret']:13.1f} {r['first_at']:11.1f} {r['wall'] / 60:8.2f}")
    on = [(r["dictionary_size"] == min(r["floor"], r["transitions"])) for d in run_dirs(sweep_root / "ksrl") for r in read_metrics(d)[1:]]
    print(f"KSRL episodes that ended on the size floor: {sum(on)} of {len(on)}")
else: print(f"no runs under {sweep_root} yet: run the sweep command above")

# %% [markdown]
# **What the floor sweep shows** (cart-pole, oracle reward, 15 episodes after the random one, 3 seeds; MPC-PSRL ends with
# all 3,200 transitions):
#
# * **The floor's constant and α set the size, and the size sets the return.** Every KSRL run ended exactly on its floor:
#   the KSD budget never stopped thinning earlier. Below ≈ 150 points the agent does not learn to balance (α = 0:
#   17–81 points, returns 14–63); from ≈ 360 points on it matches MPC-PSRL.
# * **KSRL reaches MPC-PSRL's return with 11% of its data**: $c=0.3$, $\alpha=\tfrac12$ keeps 363 transitions and returned
#   200 over the last 3 episodes on all 3 seeds, as MPC-PSRL did. That is the default (`ThinConfig`): the smallest
#   dictionary in the sweep whose every seed matched MPC-PSRL. The paper's "≈ 80% smaller model at equal return"
#   holds here, and more — *if* the floor is set for it; the theory's own floor ($c=1$ with $f$ in episodes, evaluated at
#   $k+1=16$: 14 points after 15 episodes) is far too small to learn from.
# * **Which points KSD keeps matters, a little, at and above ≈ 360 points**: at the same sizes, a random subset returned
#   186 (min 157 over seeds) at 363 points and 183 (min 149) at 605, against KSRL's 200 and 192. At 121 points
#   random did better (145 vs 114): there KSRL's seeds split (24 to 164).
# * **α matters only through the size it implies.** Points of different α at similar sizes (α = 0, $c=1$: 161 points,
#   178; α = ½, $c=0.1$: 121 points, 114) lie on one noisy curve.
#
# The next cell shows *why* the score matters this much: on the data of a finished MPC-PSRL run, the **conditional**
# (unbiased) KSD keeps a tight cluster of states (spread about half the data's) and a model refitted on it is
# 15–150 times worse (one-step error) than one refitted on a random subset of the same size; the **joint** (paper-literal, biased)
# score keeps points spread *wider* than the data and its refitted model is as good as or better than random. The
# reason is in the Stein kernel: with the operator on $e$ only, isolated points cost their diagonal $k_0(h,h)>0$ while
# neighbours can cancel each other (negative cross terms), so greedy removal strips the periphery first. The joint
# score's $(s,a)$ part, $\nabla_{s,a}\log p(e\mid s,a)$, is large where the predictive variance changes fast — at the edge
# of the data — so it protects exactly those points. An unbiased discrepancy is not what makes a good coreset for
# *learning*; the partial sweep with the conditional score (seed 0, `results/agents/cartpole-floor-conditional`)
# returned 34 at 121 points and 119 at 363, against the joint score's 114 and 200.

# %% [markdown]
# ### Every environment: returns against the targets, and where the time goes
#
# The targets this package set its agents, each over the last episodes of 3 seeds (mean over seeds): cart-pole
# ≥ 150 over the last 3 with the oracle and with the learned reward; pendulum better than −400 over the last 3; reacher
# better than −60 over the last 5 (30 episodes); the pusher's learning curve over 20 episodes (one seed; its 200 episodes
# belong to the experiments). The time split is the total over a run, mean over seeds. Beside last-$k$, every table
# reports the mean return over all planned episodes (cart-pole's oracle return saturates at 200, so last-3 cannot rank
# methods; the mean over episodes is the regret the theory bounds) and the first episode at the task's threshold
# (`THRESHOLDS`). On cart-pole, **oracle and learned rewards are not the same task**: the oracle planner is given the
# shaped $\cos\theta-0.01x^2$, the learned reward model fits the sparse 0/1 env reward; returns are always the env's.

# %%
#| export
TARGETS = {"cartpole": (3, 150.0), "cartpole-learned-reward": (3, 150.0), "cartpole-learned-reward-r-in-h": (3, 150.0),
           "cartpole-learned-reward-net-on-all-data": (3, 150.0), "cartpole-learned-reward-conditional": (3, 150.0),
           "cartpole-learned-planning-reward": (3, 150.0),
           "pendulum": (3, -400.0), "pendulum-horizon-30": (3, -400.0), "reacher": (5, -60.0), "pusher": (5, None)}

def env_table(roots) -> list[dict]:
    "One row per (task, algo) over the run folders under `roots`: last-episodes return vs target, size, time split."
    out = []
    for task, (last, target) in TARGETS.items():
        for algo in ("mpc-psrl", "ksrl"):
            dirs = [d for root in roots for d in run_dirs(Path(root) / task / algo)]
            if task == "cartpole":
                dirs = [d for root in roots for d in run_dirs(Path(root) / "cartpole-floor" / algo)
                        if algo == "mpc-psrl" or d.parent.name == f"c{ThinConfig().floor_c:g}_a{ThinConfig().alpha:g}"]  # the defaults
            if not dirs: continue
            runs = [read_metrics(d) for d in dirs]
            lastret = [last_return(rows, last) for rows in runs]
            tot = lambda key: float(np.mean([sum(r[key] for r in rows) for rows in runs]))
            env_ = task.split("-")[0]
            out.append(dict(task=task, algo=algo, seeds=len(runs), episodes=min(len(r) for r in runs) - 1, last=last,
                            ret=float(np.mean(lastret)), ret_min=min(lastret), target=target,
                            mean_ret=float(np.mean([mean_return(r) for r in runs])),
                            first_at=float(np.nanmean([first_at(r, THRESHOLDS[env_]) for r in runs]))
                            if any(not math.isnan(first_at(r, THRESHOLDS[env_])) for r in runs) else math.nan,
                            met=None if target is None else bool(np.mean(lastret) >= target),
                            size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                            plan_s=tot("plan_s"), train_s=tot("train_s"), thin_s=tot("thin_s"), wall_s=tot("wall_s")))
    return out

def format_env_table(rows) -> str:
    head = (f"{'task':40} {'algo':9} {'seeds':>5} {'ep':>3} {'return (last n)':>16} {'min':>7} {'target':>7} {'met':>4} "
            f"{'mean, all':>9} {'first at':>8} {'final |D|':>9} {'plan s':>7} {'train s':>7} {'thin s':>6} {'wall min':>8}")
    lines = [head]
    for r in rows:
        tgt = "" if r["target"] is None else f"{r['target']:g}"
        met = "" if r["met"] is None else ("yes" if r["met"] else "NO")
        lines.append(f"{r['task']:40} {r['algo']:9} {r['seeds']:5d} {r['episodes']:3d} {r['ret']:9.1f} (n={r['last']}) {r['ret_min']:7.1f} "
                     f"{tgt:>7} {met:>4} {r['mean_ret']:9.1f} {r['first_at']:8.1f} {r['size']:9.0f} {r['plan_s']:7.0f} {r['train_s']:7.1f} {r['thin_s']:6.1f} {r['wall_s'] / 60:8.2f}")
    return "\n".join(lines)


# %%
tab = env_table([RESULTS, RESULTS / "envs"])
print(format_env_table(tab) if tab else "no runs yet: run the commands above")


# %% [markdown]
# **What the table shows** (3 seeds, the pusher and the paper-CEM reacher 1; `LIGHT_CEM` planner unless said; the
# tables are recomputed from the committed runs each time this notebook runs):
#
# * **Cart-pole, oracle reward: both targets met.** KSRL 200 over the last 3 episodes on every seed with 363 of 3,200
#   transitions (11%; target ≤ 25%), MPC-PSRL 200.
# * **Pendulum: met with a 30-step look-ahead.** With MPC-PSRL's public horizon of 30 (`pendulum-horizon-30`, `fixes.sh`
#   item 2) MPC-PSRL reaches −362 and KSRL −379 over the last 3 (worst seeds −366 and −395), KSRL with 363 of 3,200
#   transitions. With 20 steps (1 s of look-ahead) neither did (−615 and −770), nor with the paper's pendulum CEM
#   (100/5/20/5: −942 and −881): a swing-up needs more than a second of planning, whatever the population.
# * **Reacher: met with the paper's CEM** (400/40/25/5, seed 0, `envs-paper-cem/reacher`, `fixes.sh` item 3): MPC-PSRL
#   −40.6 and KSRL −43.1 over the last 5 of 30 (MPC-PSRL's public log: −30.5 over its last 10), KSRL with 491 of 4,650
#   transitions (11%). With `LIGHT_CEM` (100 samples for a 7 × 20-dimensional plan) both plateaued at −136 and −142: the
#   planner was the limit. One seed only: a 30-episode run at the paper's CEM costs 28–42 minutes on one core.
# * **Cart-pole, learned reward: MPC-PSRL 150 (just at the target; worst seed 113); KSRL met only with its networks trained
#   on all data** — 174 (seeds 121–200) with the conditional score, 363 of 3,200 transitions (11%) holding the dynamics
#   posterior. With every model on the dictionary, as the paper defines KSRL, not met: 16 at the defaults, at best 113 (the
#   conditional score at the floor $c=1$, 38% of the data, over the 25% allowed). The
#   figure at the end of this notebook has every configuration; the probe there locates the cause: refitting on a
#   finished MPC-PSRL run's data, planning with dynamics *and* reward fitted on a KSD-thinned subset of 363 returns 23
#   (KSRL's own level), dynamics on the subset and the reward on all data 53, the reward on the subset 97, and a *random*
#   subset of the same size for the dynamics 138, against 158 with everything. KSD thinning (joint score) keeps the
#   spread-out, post-failure states: 1.1% of its points carry reward 1 against 43% of the data. So both halves of the
#   model suffer, the dynamics most: a coreset chosen for the dynamics' KSD is a bad coreset for finding the reward.
# * **Pusher (20 episodes, 1 seed):** both learn (−280 random to −117 MPC-PSRL, −138 KSRL, mean of the last 5); KSRL
#   starts learning later (episode ≈ 11), as on the reacher.
# * **Wall-clock: KSRL is not faster.** Planning is 85–90% of every run and costs the same whatever the dictionary.
#   KSRL's training is cheaper (reacher: 18 s against 33 s in total), its thinning costs 1–2 s per run, and the totals
#   come out about equal (reacher 3.92 against 3.93 minutes; pendulum, horizon 30: 1.97 against 2.14). Where KSRL's
#   planning looked slower (cart-pole 1.57 against 1.27 minutes in the sweep; the paper-CEM reacher 2,459 s against 1,616 s),
#   the runs shared the machine with other work: within one sweep KSRL's step varied from 15 to 57 ms between episodes and
#   seeds, and on the same states, interleaved, KSRL's and MPC-PSRL's sampled models plan in the same time
#   (`tools/plan_step_probe.py` on the learned-reward checkpoints prints the per-step times; no cell here reruns it). The paper's "up to 50% less wall-clock" does not hold here: the
#   model's size is not what the time is spent on.
#
# Two ablations of KSRL on cart-pole at the defaults (`ksrl sweep ablations`, 3 seeds): the conditional score instead of
# the joint one returned 156 (worst seed 119) against 200; training the network on all data, the BLR on the dictionary
# (`net_data="all"`), returned 177 (worst 159) — it did not help, so the results use the dictionary for both, as the paper does.

# %% [markdown]
# ### The training schedule, and where the time goes
#
# Under the light schedule training is a few seconds per run, and planning — the same for any dictionary — is nearly all
# the time. Under the public schedule (100 epochs on cart-pole, 50 on the 7-DOF tasks, over the training set after every
# episode) training grows with the dictionary, and the pusher's MPC-PSRL trains on up to 30,000 transitions. `schedule_split`
# measures one episode's parts at given data sizes, for MPC-PSRL (trained on all $n$ transitions) and for KSRL (trained on
# its floor, thinning $|\mathcal D|+H$ candidates): network and BLR training under each schedule, KSD thinning, and the
# planning of one episode ($H$ steps at the measured time per step). The metrics (`ksd_dense`, `post_var`) are excluded
# from the run's wall-clock. Rows are appended to a JSON file as they finish, so an interrupted measurement resumes.

# %%
#| export
def schedule_split(env: str = "pusher", sizes=(1500, 7500, 30000), schedules=SCHEDULES, plan_steps: int = 10,
                   cem: dict | None = None, seed: int = 0, out=None, progress: bool = True) -> list[dict]:
    """Per data size n and schedule: one episode's train (MPC-PSRL on n transitions, KSRL on its floor), thin (KSRL) and plan
    (H steps, from `plan_steps` timed steps with planner settings `cem`, default LIGHT_CEM) seconds, measured on random transitions.
    Rows are appended to the JSON file `out` as they finish (resumable)."""
    from ksrl.models import random_transitions
    if env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {env!r}")
    if not (sizes and all(_is_int(n) and n >= 2 for n in sizes)): raise ValueError(f"`sizes` must be integers >= 2, got {sizes!r}")
    for sch in schedules: schedule_epochs(sch, env)
    out = Path(out) if out is not None else None
    rows = json.loads(out.read_text()) if out is not None and out.exists() else []
    done = {(r["n"], r["schedule"], r["algo"]) for r in rows}
    t, H = ENVS[env], ENVS[env].horizon
    S, A, S2, _ = random_transitions(env, max(sizes), seed)
    cfg0 = default_config(env, "ksrl", cem={**LIGHT_CEM, **(cem or {})})
    features = cfg0.model.hidden + 1
    jobs = [(n, sch, algo) for n in sizes for sch in schedules for algo in ("mpc-psrl", "ksrl") if (n, sch, algo) not in done]
    plan_s = None
    if jobs:   # compile and warm up the thinning path once, so that no timed call pays for it
        thin(DynamicsModel(t.obs_dim, t.act_dim, cfg0.model, seed=seed).fit_transitions(S[:60], A[:60], S2[:60]),
             S[:60], A[:60], S2[:60], cfg0.thin, 2, 30)
    for n, sch, algo in tqdm(jobs, desc=f"schedule split, {env}", disable=not progress):
        cfg = default_config(env, algo, schedule=sch, cem=dataclasses.asdict(cfg0.cem))
        size = n if algo == "mpc-psrl" else min(n, size_floor(cfg.thin, n // H, n, features))
        m = DynamicsModel(t.obs_dim, t.act_dim, cfg.model, seed=seed)
        g = torch.Generator().manual_seed(seed)
        t0 = time.perf_counter(); m.fit_transitions(S[:size], A[:size], S2[:size], g); train_s = time.perf_counter() - t0
        thin_s = 0.0
        if algo == "ksrl":
            c = min(n, size + H)
            t0 = time.perf_counter(); thin(m, S[:c], A[:c], S2[:c], cfg.thin, max(2, n // H), size); thin_s = time.perf_counter() - t0
            m.fit_posterior_transitions(S[:size], A[:size], S2[:size])
        if plan_s is None:                       # the planning of one episode does not depend on the data: timed once
            planner = make_planner(cfg.planner, getattr(cfg, cfg.planner), t.act_dim, t.action_low, t.action_high)
            step, rew = m.step_sampler(g), reward_fn(env, planning=True)
            t0 = time.perf_counter()
            for s0 in S[:plan_steps]:
                s0t = torch.as_tensor(s0, dtype=torch.float32)
                planner.plan(lambda acts: rollout_return(step, rew, s0t, acts), g)
            plan_s = (time.perf_counter() - t0) / plan_steps * H
        rows.append(dict(env=env, n=n, schedule=sch, algo=algo, dictionary=size, epochs=cfg.model.epochs, train_s=train_s,
                         thin_s=thin_s, plan_s=plan_s, threads=torch.get_num_threads(), planner=dataclasses.asdict(cfg0.cem),
                         load=os.getloadavg()[0], commit=git_commit()))
        if out is not None: _atomic_write(out, lambda p: p.write_text(json.dumps(rows, indent=1)))
    return rows

def format_schedule_split(rows) -> str:
    "One line per (n, schedule): MPC-PSRL's and KSRL's per-episode seconds and KSRL's share of MPC-PSRL's episode."
    by = {(r["n"], r["schedule"], r["algo"]): r for r in rows}
    lines = [f"{'n seen':>7} {'schedule':>8} | {'MPC-PSRL: train':>15} {'plan':>6} {'total':>6} | {'KSRL |D|':>8} {'train':>6} "
             f"{'thin':>5} {'plan':>6} {'total':>6} | {'KSRL / MPC-PSRL':>15}"]
    for (n, sch) in sorted({(r["n"], r["schedule"]) for r in rows}):
        a, b = by.get((n, sch, "mpc-psrl")), by.get((n, sch, "ksrl"))
        if a is None or b is None: continue
        ta, tb = a["train_s"] + a["plan_s"], b["train_s"] + b["thin_s"] + b["plan_s"]
        lines.append(f"{n:7d} {sch:>8} | {a['train_s']:15.1f} {a['plan_s']:6.1f} {ta:6.1f} | {b['dictionary']:8d} {b['train_s']:6.1f} "
                     f"{b['thin_s']:5.1f} {b['plan_s']:6.1f} {tb:6.1f} | {tb / ta:15.2f}")
    return "\n".join(lines)


# %%
tiny_split = schedule_split("cartpole", sizes=(400,), plan_steps=2, cem=dict(popsize=20, elites=4, horizon=5, iterations=2), progress=False)
print(format_schedule_split(tiny_split))
assert {(r["schedule"], r["algo"]) for r in tiny_split} == {(a, b) for a in SCHEDULES for b in ("mpc-psrl", "ksrl")}
assert all(r["dictionary"] <= r["n"] for r in tiny_split) and {r["epochs"] for r in tiny_split} == {5, 100}
split_file = Path("..") / "results" / "bench" / "schedule_split.json"   # python tools/schedule_split.py (full sizes)
if split_file.exists():
    split = json.loads(split_file.read_text())
    print(f"\n{split[0]['env']}, random transitions, 1 torch thread, planner {split[0]['planner']} "
          f"(tools/schedule_split.py):"); print(format_schedule_split(split))

# %% [markdown]
# **What it shows** (the pusher, `tools/schedule_split.py` at commit 03e1f22, 1 torch thread, `LIGHT_CEM`; the machine was
# shared, load average 3.9–6.6 on 2 cores, so absolute seconds are 2–3× a quiet machine's; each MPC-PSRL row and its KSRL
# row ran back to back at the same load). Planning costs the same for both, 22 s an episode here. Training does not:
#
# * under the **light** schedule MPC-PSRL's training grows from 2.5 s (1,500 transitions) to 90 s (30,000), KSRL's from
#   2.2 to 4.8 s on its floor of 201 to 2,196 points, so late in a pusher run KSRL's episode costs **25%** of MPC-PSRL's;
# * under the **public** schedule (50 epochs over the training set) MPC-PSRL trains 27 s at 1,500 and 622 s at 30,000
#   transitions an episode, KSRL 6 and 34 s: KSRL's episode costs 58%, 34% and **9%** of MPC-PSRL's at the three sizes.
#
# So the wall-clock claim ("up to 50% less") can hold — but only where training, not planning, dominates: on long runs
# with growing data, and more so under the public schedule. On cart-pole's 3,200 transitions, under the light schedule,
# training is a few seconds a run (6.5 s for MPC-PSRL, seed 0) and planning is everything. Under the public schedule the
# cart-pole pair (`corrected.sh` item 4, seed 0, the two runs side by side on the two cores) trained 106 s (MPC-PSRL)
# against 20 s (KSRL) and planned 61 against 70 s: KSRL's run took 92 s, **55%** of MPC-PSRL's 168 s — but returned a mean
# of 98 over the 15 episodes against 173: 100 epochs an episode on 363 points fit the dictionary, not the task. The claims'
# runs measure both schedules side by side on every task.

# %%
paper_cem = env_table([RESULTS / "envs-paper-cem"])
if paper_cem: print("with the paper's CEM (pendulum 100/5/20/5, reacher 400/40/25/5):"); print(format_env_table(paper_cem))
for name in ["cartpole-conditional-score", "cartpole-net-on-all-data", "cartpole-learned-reward-on-all-data",
             "cartpole-learned-reward-r-in-h", "cartpole-learned-reward-net-on-all-data"]:
    rows = summarize(run_dirs(RESULTS / "envs" / name))
    if rows: print(name); print(format_summary(rows))

# %%
for task in ["cartpole-learned-reward", "pendulum", "pendulum-horizon-30", "reacher", "pusher", "../envs-paper-cem/reacher"]:
    dirs = run_dirs(RESULTS / "envs" / task)
    if dirs: plot_runs(dirs, title=f"{task} (commands above; mean ± std over seeds)"); plt.show()


# %% [markdown]
# ### The 7-DOF tasks before and after the posterior fixes
#
# Before the fixes, KSRL's first thinned dictionaries on the reacher and the pusher held 52 points for 201 features, and
# outputs that never move (the goal, the untouched object) kept their prior in original units (`04_models`): KSRL did as
# badly as random actions in episodes 2–10 and recovered in the first episode whose model saw more than 201 points. The
# same runs with both fixes (`results/agents/corrected.sh`, item 1: oracle reward, `LIGHT_CEM`, seeds 0–2; MPC-PSRL is
# re-run too, since the pinned constant outputs change its model as well). *Which code made them:* every run of
# `results/agents/corrected/` records its commit and `code_differs_from_head: false`; 19 of them record "<commit>+dirty"
# because files outside `ksrl/` (notebooks, tests) had uncommitted edits when they started, and their `code_hash` equals
# the hash of that commit's `ksrl/*.py` (checked by `tests/test_repo.py`), so each ran exactly its commit's package code:

# %%
def run_returns(sub) -> dict:
    return {d.name: [r["return"] for r in read_metrics(d)] for d in run_dirs(RESULTS / sub)}

fig, ax = plt.subplots(1, 2, figsize=(13, 4))
early = {}
for a, env, K in [(ax[0], "reacher", 30), (ax[1], "pusher", 20)]:
    for label, sub, style in [("KSRL, before the fixes", f"envs/{env}/ksrl", "C1--"), ("MPC-PSRL, before", f"envs/{env}/mpc-psrl", "k--"),
                              ("KSRL, corrected", f"corrected/{env}/ksrl", "C1-"), ("MPC-PSRL, corrected", f"corrected/{env}/mpc-psrl", "k-")]:
        runs = {sd: v for sd, v in run_returns(sub).items() if len(v) >= K + 1}
        if not runs: continue
        y = np.array([v[:K + 1] for v in runs.values()])
        a.plot(range(K + 1), y.mean(0), style, label=f"{label} ({len(runs)} seeds)")
        a.fill_between(range(K + 1), y.min(0), y.max(0), color="C1" if style.startswith("C1") else "k", alpha=0.08)
        early[env, label] = {sd: (float(np.mean(v[2:11])), v[0]) for sd, v in runs.items()}
    a.axvspan(2, 10, color="gray", alpha=0.07)
    a.set(title=f"{env}, oracle reward: return per episode (mean over seeds, band min–max)", xlabel="episode (0: random actions)",
          ylabel="return", yscale="symlog" if env == "reacher" else "linear")
    a.legend(fontsize=7)
fig.tight_layout(); plt.show()
print(f"{'task':8} {'run':24} " + " ".join(f"{'seed ' + sd[1:]:>9}" for sd in ("s0", "s1", "s2")) + "   (mean return of episodes 2-10)")
for (env, label), v in early.items(): print(f"{env:8} {label:24} " + " ".join(f"{v[sd][0]:9.1f}" if sd in v else f"{'':9}" for sd in ("s0", "s1", "s2")))
for env in ("reacher", "pusher"):   # the corrected KSRL is more than halfway from random actions to MPC-PSRL, on every seed
    ks, mp = early.get((env, "KSRL, corrected"), {}), early.get((env, "MPC-PSRL, corrected"), {})
    assert len(ks) == 3 and len(mp) == 3, (env, len(ks), len(mp))
    assert all(ks[sd][0] > (ks[sd][1] + mp[sd][0]) / 2 for sd in ks), (env, ks, mp)
    old = early[env, "KSRL, before the fixes"]
    assert not all(old[sd][0] > (old[sd][1] + mp[sd][0]) / 2 for sd in old)   # ... which the runs before the fixes were not

# %% [markdown]
# **What the re-runs show.** The collapse is gone. Over episodes 2–10 KSRL now averages −192 / −169 / −170 on the
# reacher (seeds 0–2; before the fixes −1,421 / −1,457 / −1,455, about the random episode's −1,400) against MPC-PSRL's
# −147 / −146 / −146, and −184 / −187 / −182 on the pusher (before: −284 on its one seed; the random episode −280)
# against MPC-PSRL's −154 / −139 / −137. KSRL still trails: with 491 of 4,650 transitions on the reacher its mean over all
# 30 planned episodes is −156 against −139 (mean over the seeds), and with 359 of 3,150 on the pusher −164 against −135 —
# these are tuning seeds, and the claims' runs report on evaluation seeds. The demo (`python3 dev.py demo`, cart-pole, 5 episodes,
# seed 0) now keeps the feature floor of 201 points from the second episode on and returns 83, 147, 34, 148, 46 (last 3:
# 76) against MPC-PSRL's 83, 200, 187, 200, 200 (196): no longer the collapse to 13, but 201 points for 201 features is
# the least a BLR can be fitted on, and five episodes are too few for the size floor to rise above it.

# %% [markdown]
# **Posterior variance and KSD, like for like.** The paper claims KSRL's posterior variance "converges like the dense
# model's". For an unweighted coreset of $n$ of the $N$ transitions, the BLR's epistemic variance scales like $1/n$
# ($\Sigma\approx\sigma^2(Z^\top Z)^{-1}$ and $Z^\top Z$ grows with the points), so it should sit near $N/n$ times the dense
# model's: the claim can only mean the same *decay* at a level $N/n$ higher, not the same value (a weighted coreset, each
# point counted $N/n$ times, would aim at the same value). On the corrected reacher runs, at the last episode:

# %%
print(f"{'seed':>4} {'post_var KSRL / MPC-PSRL':>25} {'N / n':>6} {'ksd_dense KSRL':>15} {'MPC-PSRL':>9} {'KSRL post_var, episode 1 -> 30':>31}")
pv = []
for sd in ("s0", "s1", "s2"):
    k, m = read_metrics(RESULTS / "corrected/reacher/ksrl" / sd), read_metrics(RESULTS / "corrected/reacher/mpc-psrl" / sd)
    ratio, Nn = k[-1]["post_var"] / m[-1]["post_var"], m[-1]["dictionary_size"] / k[-1]["dictionary_size"]
    pv.append((ratio, Nn, k[1]["post_var"] / k[-1]["post_var"], m[1]["post_var"] / m[-1]["post_var"]))
    print(f"{sd:>4} {ratio:25.2f} {Nn:6.2f} {k[-1]['ksd_dense']:15.4f} {m[-1]['ksd_dense']:9.4f} {k[1]['post_var']:14.4f} -> {k[-1]['post_var']:.5f}")
assert all(Nn / 3 < ratio < 3 * Nn for ratio, Nn, _, _ in pv)          # an unweighted coreset: about N/n times the dense variance
assert all(dk > 3 and dm > 3 for _, _, dk, dm in pv)                  # and both decay over the run


# %% [markdown]
# ### A KSD budget that binds
#
# Every run above used `eps_scale = 1`, and every KSRL episode ended on its size floor: as run, KSRL was greedy KSD removal
# down to a size schedule. Here the budget $\epsilon_k=\epsilon_0k^{-(1+\alpha)}$, $\epsilon_0$ = `eps_scale` × the mean Stein
# diagonal, goes over five decades at the lowest floor ($c=0.05$, so the feature floor of 201 points is the real minimum),
# on cart-pole with the oracle reward, 3 tuning seeds (`results/agents/corrected.sh`, item 2), beside the floor-set default
# ($c=0.3$) and MPC-PSRL:

# %%
def group_stats(sub, env="cartpole") -> dict:
    "Summary of the finished runs (all the task's planned episodes) under `sub`."
    runs = [rows for rows in (read_metrics(d) for d in run_dirs(RESULTS / sub)) if len(rows) >= EPISODES[env] + 1]
    if not runs: return {}
    on_floor = [r["dictionary_size"] == min(r["floor"], r["transitions"]) for rows in runs for r in rows[1:]]
    return dict(seeds=len(runs), size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                last3=float(np.mean([last_return(rows, 3) for rows in runs])), mean_all=float(np.mean([mean_return(rows) for rows in runs])),
                first=float(np.nanmean([first_at(rows, THRESHOLDS[env]) for rows in runs])) if any(not math.isnan(first_at(rows, THRESHOLDS[env])) for rows in runs) else math.nan,
                on_floor=float(np.mean(on_floor)), ksd_dense=float(np.mean([rows[-1]["ksd_dense"] for rows in runs])),
                mean_all_seeds=[mean_return(rows) for rows in runs], wall=float(np.mean([sum(r["wall_s"] for r in rows) for rows in runs])))

EPS = [0.0001, 0.001, 0.01, 0.1, 1]
eps_rows = {f"eps_scale {e:g}": group_stats(f"corrected/cartpole-eps/ksrl-eps{e:g}") for e in EPS}
eps_rows["floor-set default, c = 0.3"] = group_stats("corrected/cartpole-eps/ksrl-c0.3")
eps_rows["MPC-PSRL"] = group_stats("corrected/cartpole-eps/mpc-psrl")
print(f"{'KSRL (c = 0.05 unless said)':28} {'seeds':>5} {'final |D|':>9} {'episodes on the floor':>21} {'last-3':>7} {'mean, all':>9} {'first ≥ 150':>11}")
for name, r in eps_rows.items():
    if r: print(f"{name:28} {r['seeds']:5d} {r['size']:9.0f} {r['on_floor']:21.0%} {r['last3']:7.1f} {r['mean_all']:9.1f} {r['first']:11.1f}")
done_eps = [e for e in EPS if eps_rows[f"eps_scale {e:g}"]]
print("budgets with finished runs:", done_eps, "seeds:", {e: eps_rows[f"eps_scale {e:g}"]["seeds"] for e in done_eps})
# the budget never binds: every run ends every episode on its floor, and runs of one seed are the same run, draw for draw
assert len(done_eps) >= 2 and all(eps_rows[f"eps_scale {e:g}"]["on_floor"] == 1.0 for e in done_eps)
for sd in range(3):
    per = [read_metrics(RESULTS / f"corrected/cartpole-eps/ksrl-eps{e:g}/s{sd}") for e in done_eps
           if (RESULTS / f"corrected/cartpole-eps/ksrl-eps{e:g}/s{sd}/metrics.csv").exists()]
    per = [rows for rows in per if len(rows) == 16]
    assert len({tuple(r["return"] for r in rows) for rows in per}) <= 1


# %% [markdown]
# Every budget gives **the same run**, draw for draw (five budgets × 3 seeds): the budget never stopped a removal. The reason is in what
# greedy removal does to the V-statistic. The budget lets thinning go on while $\mathrm{KSD}^2$ of the rest stays below
# $\rho^2+\epsilon$, $\rho^2$ the candidates' own $\mathrm{KSD}^2$; but each greedy step removes the point whose removal
# *lowers* $\mathrm{KSD}^2$ most, and on these data that lowers it all the way down to the floor. So no $\epsilon\ge0$ can
# bind above the floor: the path of $\mathrm{KSD}^2$ against the size, on the candidates of a short cart-pole run, falls
# below $\rho^2$ at once and climbs back above it only far below the feature floor:

# %%
def ksd2_path(K) -> np.ndarray:
    "KSD² (V-statistic) of the rest after each greedy removal, from all n points down to 2: entry i is the size n - i."
    K = np.asarray(K, dtype=np.float64); n = len(K)
    r, diag, alive = K.sum(1), np.diag(K).copy(), np.ones(n, dtype=bool)
    total, out = r.sum(), [r.sum() / n ** 2]
    for size in range(n - 1, 1, -1):
        gain = np.where(alive, 2 * r - diag, -np.inf)            # Σ' = Σ - (2 r_j - K_jj): remove the largest gain
        j = int(np.argmax(gain)); total -= gain[j]; alive[j] = False; r = r - K[:, j]
        out.append(total / size ** 2)
    return np.array(out)

ag_path = PSRLAgent(default_config("cartpole", "mpc-psrl", episodes=3, cem=dict(popsize=30, elites=5, horizon=10, iterations=2)))
for _ in range(4): ag_path.run_episode()                  # the random episode and 3 planned ones: 800 candidates
D_ = ag_path.data
ag_path.model.fit_posterior_transitions(D_["S"], D_["A"], D_["S2"])
K_path = stein_matrix(*points_and_scores(ag_path.model, D_["S"], D_["A"], D_["S2"], "joint"), 4, ThinConfig()).numpy()
path = ksd2_path(K_path)
sizes = len(K_path) - np.arange(len(path))
above = sizes[path > path[0]]
first_above = int(above.max()) if len(above) and above.max() < len(K_path) else None
floor_here = size_floor(ThinConfig(), 4, len(K_path), features=201)
fig, ax = plt.subplots(figsize=(7, 3.6))
ax.plot(sizes, path, label="KSD² of the rest, greedy removal")
ax.axhline(path[0], color="k", ls="--", lw=1, label="ρ², the candidates' KSD²")
ax.axvline(floor_here, color="C2", ls=":", label=f"KSRL's floor here ({floor_here})")
ax.set(xscale="log", yscale="log", xlabel="dictionary size (points kept)", ylabel="KSD² (V-statistic)",
       title=f"cart-pole, {len(K_path)} candidates: KSD² along greedy removal")
ax.legend(fontsize=7); fig.tight_layout(); plt.show()
print(f"KSD² of all {len(K_path)} candidates {path[0]:.4f}; minimum {path.min():.4f} at {sizes[path.argmin()]} points; "
      f"at the floor ({floor_here}) {path[sizes == floor_here][0]:.4f}; above ρ² again only below {first_above} points")
assert path[sizes == floor_here][0] < path[0]          # at the floor the rest's KSD² is still below the candidates': no ε ≥ 0 binds
assert first_above is not None and first_above < floor_here / 2

# %% [markdown]
# ### Which points: the joint score against what it reduces to
#
# At KSRL's size (the floor-set default, $c=0.3$: 363 of 3,200 transitions at the end), five ways to choose the dictionary
# (`results/agents/corrected.sh`, item 3; cart-pole, oracle reward, 3 tuning seeds): the joint score (KSRL's default), the
# same kernel with an exactly-zero $(s,a)$ score, farthest-point selection on $(s,a)$ with no Stein kernel, the conditional
# score, and a uniformly random subset. `ksd_dense` is the like-for-like KSD of each final dictionary:

# %%
rule_rows = {"KSRL, joint score": group_stats("corrected/cartpole-eps/ksrl-c0.3"),
             "zero (s, a) score": group_stats("corrected/cartpole-rules/zero-sa"),
             "k-center on (s, a)": group_stats("corrected/cartpole-rules/kcenter"),
             "conditional score": group_stats("corrected/cartpole-rules/conditional"),
             "random subset": group_stats("corrected/cartpole-rules/random"), "MPC-PSRL (all data)": eps_rows["MPC-PSRL"]}
print(f"{'rule':22} {'seeds':>5} {'final |D|':>9} {'last-3':>7} {'mean, all':>9} {'first ≥ 150':>11} {'ksd_dense':>9} {'vs joint: paired diff. of mean, all [95%]':>42}")
for name, r in rule_rows.items():
    if not r: continue
    j = rule_rows["KSRL, joint score"]
    pd_ = paired_difference(r["mean_all_seeds"], j["mean_all_seeds"]) if j and r is not j and len(r["mean_all_seeds"]) == len(j["mean_all_seeds"]) >= 2 else None
    diff = f"{pd_['mean']:+7.1f} [{pd_['lo']:+7.1f}, {pd_['hi']:+7.1f}]" if pd_ else ""
    print(f"{name:22} {r['seeds']:5d} {r['size']:9.0f} {r['last3']:7.1f} {r['mean_all']:9.1f} {r['first']:11.1f} {r['ksd_dense']:9.4f} {diff:>42}")
if all(rule_rows[k] and rule_rows[k]["seeds"] == 3 for k in rule_rows):
    assert len({round(rule_rows[k]["size"]) for k in rule_rows if k != "MPC-PSRL (all data)"}) == 1     # every rule at the same size
else: print("not every rule has its 3 finished runs yet:", {k: v.get("seeds", 0) for k, v in rule_rows.items()})


# %% [markdown]
# **What the rules show** (tuning seeds, 363 of 3,200 transitions for every rule): the joint score — KSRL's default —
# does *not* beat what it reduces to. Over all 15 planned episodes it averages 121 (174, 41, 149: seed 1 never balances),
# the zero-$(s,a)$-score kernel 141, the conditional score 140, while farthest-point selection on $(s,a)$, with no Stein
# kernel at all, averages 162 and a uniformly random subset 161, against MPC-PSRL's 181 on all the data. With three seeds
# the paired intervals are wide (k-center minus joint: +40, 95% interval −139 to +220), so the ranking is a tendency, not
# a result; what they do rule out is that KSD's choice of points is what makes a 363-point dictionary work. The paper's
# score is, at best, a space-filling design criterion here — and a plain space-filling rule does as well without it.

# %% [markdown]
# ### Which points does KSD thinning keep?
#
# A controlled look at one thinning step, free of the feedback loop of a run: take the data and the model of a finished
# MPC-PSRL run (all 3,200 transitions, the model fitted on all of them), thin the data to a given size with KSD
# thinning (the agent's `thin`) and, for comparison, uniformly at random; then compare the kept points' residuals
# $|e|$ and states with the data's, and refit a fresh model on each subset and measure its one-step error on all the
# data (the subset's own points included, so the random subset is not favoured by seeing more of the data's regions).

# %%
#| export
def load_agent(run_dir) -> PSRLAgent:
    "The agent of a run folder as its checkpoint left it."
    run_dir = Path(run_dir)
    meta = read_config(run_dir)["config"]
    cfg = default_config(meta["env"], meta["algo"], **{k: v for k, v in meta.items() if k not in ("env", "algo")})
    agent = PSRLAgent(cfg); _load_agent_state(agent, run_dir)
    return agent

def which_points(run_dir, size: int, seed: int = 0, tc: ThinConfig | None = None) -> dict:
    "KSD thinning vs a random subset of `size` points of a run's data: residuals, states, and refitted models' errors."
    ag = load_agent(run_dir); D = ag.data; n = len(D["S"])
    tc = tc or ag.cfg.thin
    m = ag.model
    m.fit_posterior_transitions(D["S"], D["A"], D["S2"])
    H, _ = points_and_scores(m, D["S"], D["A"], D["S2"], "conditional")
    absE = np.abs(H[:, -ag.task.obs_dim:]).mean(1)
    keep_ksd, *_ = thin(m, D["S"], D["A"], D["S2"], tc, k=len(ag.rows), floor=size)
    keep_rand = np.sort(np.random.default_rng(seed).choice(n, len(keep_ksd), replace=False))
    out = dict(n=n, size=len(keep_ksd), absE_all=float(absE.mean()))
    for name, idx in [("ksd", keep_ksd), ("random", keep_rand)]:
        fresh = DynamicsModel(ag.task.obs_dim, ag.task.act_dim, ag.cfg.model, seed=seed)
        fresh.fit_transitions(D["S"][idx], D["A"][idx], D["S2"][idx], torch.Generator().manual_seed(seed))
        mu, _ = fresh.predict_next(D["S"], D["A"])
        out[f"absE_{name}"] = float(absE[idx].mean())
        out[f"state_spread_{name}"] = (np.abs(D["S"][idx] - D["S"].mean(0)) / D["S"].std(0)).mean(0).round(3).tolist()
        out[f"refit_error_{name}"] = float(np.sqrt((((mu.numpy() - D["S2"]) / ag.scale) ** 2).mean()))
    out["state_spread_all"] = (np.abs(D["S"] - D["S"].mean(0)) / D["S"].std(0)).mean(0).round(3).tolist()
    return out


# %%
def saved_summary(path, compute):
    """A small JSON summary of runs: read from `path` when it is there, else `compute()`d (which needs the runs' checkpoints,
    kept only while a run is unfinished) and saved. Finished runs keep metrics.csv, config.json and such summaries."""
    path = Path(path)
    if path.exists(): return json.loads(path.read_text())
    out = compute(); _atomic_write(path, lambda p: p.write_text(json.dumps(out, indent=1)))
    return out

ckpt_run = RESULTS / "cartpole-floor" / "mpc-psrl" / "s0"
wp_rows = saved_summary(RESULTS / "cartpole-floor" / "which_points.json",    # computed from ckpt_run's checkpoint
                        lambda: [{**which_points(ckpt_run, size, tc=ThinConfig(score=score)), "score": score, "requested": size}
                                 for score in ("conditional", "joint") for size in (121, 605)])
wp = {(r["score"], r["requested"]): r for r in wp_rows}
print(f"{'score':12} {'size':>5} {'mean |e| kept':>13} {'(all)':>6} {'state spread kept (x, xdot, th, thdot)':>40} {'refit error':>11}")
for (score, size), r in wp.items():
    print(f"{score:12} {size:5d} {r['absE_ksd']:13.3f} {r['absE_all']:6.3f} {str(r['state_spread_ksd']):>40} {r['refit_error_ksd']:11.4f}")
    if score == "joint":
        print(f"{'random':12} {size:5d} {r['absE_random']:13.3f} {r['absE_all']:6.3f} {str(r['state_spread_random']):>40} {r['refit_error_random']:11.4f}")
print(f"{'all data':12} {r['n']:5d} {'':13} {'':6} {str(r['state_spread_all']):>40}")
for size in (121, 605):   # the conditional KSD keeps a cluster; its refitted model is far worse than a random subset's
    assert wp["conditional", size]["refit_error_ksd"] > wp["conditional", size]["refit_error_random"]
    assert np.mean(wp["conditional", size]["state_spread_ksd"]) < np.mean(wp["conditional", size]["state_spread_all"])

# %% [markdown]
# **KSRL with the learned reward.** KSD thinning looks at the dynamics only. In cart-pole the reward is 1 until the pole
# falls or the cart leaves the track and 0 afterwards (absorbing), and most of what an agent that fails sees is the
# far-away drift after a failure — exactly the spread-out points the joint score keeps. A reward model fitted on the
# dictionary sees almost nothing but zeros (below); one fitted on all data did no better (the ablation above), so this
# is a symptom of the failure, not its only cause:

# %%
learned = RESULTS / "envs" / "cartpole-learned-reward"
def zero_shares():
    out = []
    for algo in ("ksrl", "mpc-psrl"):
        for d in run_dirs(learned / algo):
            ag = load_agent(d); R = ag.data["R"][:, 0]
            out.append(dict(algo=algo, seed=d.name, all=float(np.mean(R == 0)), dictionary=float(np.mean(R[ag.dictionary] == 0)),
                            size=len(ag.dictionary)))
    return out
for z in saved_summary(learned / "zero_reward_share.json", zero_shares):   # computed from the runs' checkpoints
    print(f"{z['algo']:9} {z['seed']}: share of zero-reward transitions — all data {z['all']:.3f}, "
          f"dictionary {z['dictionary']:.3f} ({z['size']} points)")
    if z["algo"] == "ksrl": assert z["dictionary"] >= z["all"]


# %% [markdown]
# **Which dictionary breaks planning with the learned reward?** A controlled probe on the data of a finished MPC-PSRL run
# with the learned reward (seed 0, 3,200 transitions; its policy balances): refit fresh models on parts of those data and
# plan one episode with each, 3 seeds per condition. KSD thinning of all the data to the KSRL dictionary's size (363)
# with the agent's `thin`, against all the data and against a random subset of the same size:

# %%
#| export
def learned_reward_probe(run_dir, size: int, out=None, seeds=(0, 1, 2), steps: int = 4000) -> list:
    """Plan one episode with models refitted on parts of a learned-reward run's data: dynamics and reward on all data, on a
    KSD-thinned subset of `size`, or on a random subset. Every fresh network gets the same `steps` Adam steps (about what the
    run's warm-started network had in total). Rows are appended to the JSON file `out` as they finish (resumable)."""
    out = Path(out) if out is not None else None
    rows = json.loads(out.read_text()) if out is not None and out.exists() else []
    names = ["dynamics all, reward all", "dynamics KSD, reward all", "dynamics all, reward KSD", "dynamics random, reward all",
             "dynamics KSD, reward KSD"]
    done = {(r["condition"], r["seed"]) for r in rows}
    if all((c, sd) in done for c in names for sd in seeds): return rows      # nothing left to compute
    ag0 = load_agent(run_dir); D = ag0.data; n = len(D["S"])
    if ag0.cfg.oracle_reward: raise ValueError(f"`run_dir` must hold a run with the learned reward, got oracle_reward=True in {run_dir}")
    ag0.model.fit_posterior_transitions(D["S"], D["A"], D["S2"])
    keep_ksd, *_ = thin(ag0.model, D["S"], D["A"], D["S2"], ag0.cfg.thin, k=len(ag0.rows), floor=size)
    keep_rand = np.sort(np.random.default_rng(0).choice(n, len(keep_ksd), replace=False))
    every = np.arange(n)
    conditions = dict(zip(names, [(every, every), (keep_ksd, every), (every, keep_ksd), (keep_rand, every), (keep_ksd, keep_ksd)]))
    for name, (i_dyn, i_rew) in tqdm(list(conditions.items()), desc="probe conditions", leave=False):
        for seed in seeds:
            if (name, seed) in done: continue
            fixed = lambda m: dataclasses.replace(m, epochs=1, min_steps=steps)     # the same number of steps on any subset
            ag = PSRLAgent(dataclasses.replace(ag0.cfg, seed=seed, model=fixed(ag0.cfg.model), reward_model=fixed(ag0.cfg.reward_model)))
            g = torch.Generator().manual_seed(seed)
            ag.model.fit_transitions(D["S"][i_dyn], D["A"][i_dyn], D["S2"][i_dyn], g)
            ag.reward_model.fit_rewards(D["S"][i_rew], D["A"][i_rew], D["S2"][i_rew], ag0.reward_signal(i_rew), g)
            ep, _ = ag.rollout(k=len(ag0.rows))
            rows.append(dict(condition=name, seed=seed, **{"return": float(ep["R"].sum())}, dynamics_points=len(i_dyn),
                             reward_points=len(i_rew), reward_ones_share=float((D["R"][i_rew] > 0).mean())))
            if out is not None: _atomic_write(out, lambda p: p.write_text(json.dumps(rows, indent=1)))
    return rows


# %%
probe_file = RESULTS / "envs" / "cartpole-learned-reward" / "probe.json"
probe_run = RESULTS / "envs" / "cartpole-learned-reward" / "mpc-psrl" / "s0"
if probe_file.exists() or (probe_run / "checkpoint.pt").exists():   # the committed rows; the checkpoint only for missing ones
    probe = learned_reward_probe(probe_run, 363, out=probe_file)   # loads the committed rows; computes only what is missing
    by = {}
    for r in probe: by.setdefault(r["condition"], []).append(r["return"])
    print(f"{'condition':30} {'returns (3 seeds)':>22} {'mean':>6}")
    for name, v in by.items(): print(f"{name:30} {str([round(x) for x in v]):>22} {np.mean(v):6.1f}")
else: print(f"{probe_run}/checkpoint.pt is not there: run `ksrl sweep agents` first")


# %% [markdown]
# **What the learned reward tells the planner.** Each run's reward model as its last episode left it, five posterior
# draws evaluated on every transition of that run: the mean draw where the env's reward was 1, and the 99th percentile
# where the next state had left the bounds (true reward 0); also the share of reward-1 transitions in the dictionary the
# reward model is fitted on. The planner keeps the action sequence whose predicted states score highest, so a draw that
# scores failure states above balancing ones steers the pole over.

# %%
def reward_draws(run_dir, draws: int = 5, seed: int = 0, prior_var: float | None = None) -> dict:
    """A learned-reward run's final reward model: the mean draw on its reward-1 transitions, the 99th percentile on those that
    left the bounds. `prior_var`: first refit the reward BLR (network kept) on the same data with this prior variance."""
    ag = load_agent(run_dir); D = ag.data; R = D["R"].ravel()
    X = [torch.from_numpy(D[k]).float() for k in ("S", "A", "S2")]
    if prior_var is not None:
        idx = ag.dictionary if ag.cfg.reward_data == "dictionary" else np.arange(len(R))
        ag.reward_model.blr.prior_var = prior_var
        ag.reward_model.fit_posterior(torch.cat([x[idx] for x in X], -1), torch.from_numpy(ag.reward_signal(idx)).float())
    with torch.inference_mode():
        outside = reward_fn("cartpole")(*X).numpy() == 0             # the Markov 0/1 reward of s': 0 once out of bounds
        g = torch.Generator().manual_seed(seed)
        P = np.stack([ag.reward_model.reward_sampler(g)(*X).numpy() for _ in range(draws)])
    return dict(size=len(ag.dictionary), ones_share=float(R[ag.dictionary].mean()), on_ones=float(P[:, R == 1].mean()),
                outside_99=float(np.percentile(P[:, outside], 99)))

print(f"{'run (learned reward, LIGHT_CEM)':30} {'seed':>4} {'dictionary':>10} {'r = 1 in it':>11} {'draw on r = 1':>13} "
      f"{'outside, 99%':>12} | {'refit, prior var 1 / 0.01: r = 1, outside 99%':>45}")
def all_reward_draws():
    return [dict(label=label, seed=d.name, own=reward_draws(d), refit1=reward_draws(d, prior_var=1.0), refit001=reward_draws(d, prior_var=0.01))
            for label, sub in [("MPC-PSRL", "cartpole-learned-reward/mpc-psrl"), ("KSRL, joint score (default)", "cartpole-learned-reward/ksrl"),
                               ("KSRL, conditional score", "cartpole-learned-reward-conditional/ksrl")]
            for d in run_dirs(RESULTS / "envs" / sub)]
for row in saved_summary(RESULTS / "envs" / "reward_draws.json", all_reward_draws):   # computed from the runs' checkpoints
        label, r, r1, r01 = row["label"], row["own"], row["refit1"], row["refit001"]
        d = types.SimpleNamespace(name=row["seed"])
        # refitting with the run's own prior changes nothing, up to the arithmetic's precision: the draws go through float32
        # features (a sum of 200 float32 products per entry, whose rounding differs between CPUs' vector units) and an
        # iterated noise estimate stopped at a relative change of 1e-8; the 99th percentile of a heavy tail amplifies both.
        # Measured on two x86-64 machines: at most 8e-5; a wrong prior or the wrong data moves these numbers by 1e-2 or more.
        assert all(np.isclose(r[k], r1[k], rtol=1e-3, atol=1e-3) for k in r), (r, r1)
        print(f"{label:30} {d.name:>4} {r['size']:10d} {r['ones_share']:11.1%} {r['on_ones']:13.2f} {r['outside_99']:12.2f} | "
              f"{r1['on_ones']:13.2f} {r1['outside_99']:6.2f} / {r01['on_ones']:6.2f} {r01['outside_99']:6.2f}")

# %% [markdown]
# On MPC-PSRL's 3,200 transitions every draw scores the failure states (99th percentile 0.68–0.80) below the states
# it should keep (0.89–0.95). The joint score's dictionaries hold 0–2% reward-1 transitions, so their reward model has
# hardly seen a reward and its draws stay near 0 everywhere: the planner has nothing to aim at. The conditional score keeps
# 11–24%, but on 363 points its draws reach 0.92–2.60 on failure states, at or above what they give the states to keep.
# That looked like the cause, and it is not: a reward prior variance of 0.01 instead of 1 brings those draws below the
# reward-1 ones (last column), yet the runs with that prior (and each draw clipped to the range of the rewards seen)
# returned *less* (29 against 77, the figure below), and clipping alone did not help either.

# %% [markdown]
# **Every fix tried for the learned reward, in one figure.** Each row is one configuration on cart-pole with the learned
# reward (3 seeds, `LIGHT_CEM` unless the label says "paper's planner"): the mean over seeds of the return over the last 3
# episodes (bar: min–max over seeds), best on top, the final dictionary size in brackets. The commands: `ksrl sweep agents` (the defaults),
# `results/agents/fixes.sh` (items 1 and 4–9), `planning_reward.sh` (the reward model fitting the planner's cos θ − 0.01x²
# instead of the env's 0/1 reward), `paper_cem_learned.sh` (CEM 500/50/30/5, seed 0 only), `reward_clip.sh`,
# `reward_prior.sh`, `conditional_more.sh` and `all_data_networks.sh`, all in `results/agents/`. Configurations with fewer
# than 3 finished seeds are drawn hollow. "Networks on all data": both networks (dynamics and reward) and the reward BLR are
# fitted on every transition seen; only the dynamics BLR — the posterior that Thompson sampling draws from — is on the
# dictionary.

# %%
LEARNED_VARIANTS = [   # (label, folder under results/agents/envs)
    ("MPC-PSRL", "cartpole-learned-reward/mpc-psrl"), ("KSRL (defaults)", "cartpole-learned-reward/ksrl"),
    ("KSRL, reward residual in h", "cartpole-learned-reward-r-in-h/ksrl"),
    ("KSRL, network on all data", "cartpole-learned-reward-net-on-all-data/ksrl"),
    ("KSRL, reward model on all data", "cartpole-learned-reward-on-all-data/ksrl"),
    ("KSRL, conditional score", "cartpole-learned-reward-conditional/ksrl"),
    ("KSRL, conditional, reward on all data", "cartpole-learned-reward-conditional-reward-on-all-data/ksrl"),
    ("KSRL, conditional, reward residual in h", "cartpole-learned-reward-conditional-r-in-h/ksrl"),
    ("KSRL, floor c = 0.5", "cartpole-learned-reward-floor/ksrl-c0.5"), ("KSRL, floor c = 1", "cartpole-learned-reward-floor/ksrl-c1"),
    ("KSRL, conditional, floor c = 1", "cartpole-learned-reward-floor/ksrl-conditional-c1"),
    ("random dictionary, KSRL's size", "cartpole-learned-reward-floor/random-c0.3"),
    ("MPC-PSRL, planner's reward learned", "cartpole-learned-planning-reward/mpc-psrl"),
    ("KSRL, planner's reward learned", "cartpole-learned-planning-reward/ksrl"),
    ("MPC-PSRL, paper's planner", "../envs-paper-cem/cartpole-learned-reward/mpc-psrl"),
    ("KSRL, conditional, paper's planner", "../envs-paper-cem/cartpole-learned-reward/ksrl-conditional"),
    ("MPC-PSRL, reward clipped", "cartpole-learned-reward-clip/mpc-psrl"),
    ("KSRL, conditional, reward clipped", "cartpole-learned-reward-clip/ksrl-conditional"),
    ("KSRL, conditional, reward prior 0.01, clipped", "cartpole-learned-reward-prior/ksrl-conditional"),
    ("KSRL, conditional, floor c = 0.6", "cartpole-learned-reward-conditional-more/c0.6"),
    ("KSRL, conditional, networks on all data", "cartpole-learned-reward-conditional-more/net-all"),
    ("KSRL, conditional, dynamics network on all data", "cartpole-learned-reward-all-data-networks/cond-net-all"),
    ("KSRL, joint, networks on all data", "cartpole-learned-reward-all-data-networks/joint-all"),
    ("KSRL, conditional, 500 steps per fit", "cartpole-learned-reward-all-data-networks/cond-steps")]

def variant_rows(root, last=3, episodes=15):
    out = []
    for label, sub in LEARNED_VARIANTS:
        runs = [read_metrics(d) for d in run_dirs(Path(root) / sub)]
        runs = [rows for rows in runs if len(rows) == episodes + 1]          # finished runs only
        if not runs: continue
        ret = [last_return(rows, last) for rows in runs]
        total = lambda key: float(np.mean([sum(r[key] for r in rows) for rows in runs]))    # seconds over the run, mean over seeds
        out.append(dict(label=label, seeds=len(runs), size=float(np.mean([rows[-1]["dictionary_size"] for rows in runs])),
                        ret=float(np.mean(ret)), lo=min(ret), hi=max(ret), train_s=total("train_s"), wall_s=total("wall_s")))
    return out

vrows = variant_rows(RESULTS / "envs")
print(f"{'configuration':48} {'seeds':>5} {'size':>6} {'last-3 return':>13} {'min':>5} {'max':>5} {'train s':>8} {'wall s':>7}")
for v in vrows: print(f"{v['label']:48} {v['seeds']:5d} {v['size']:6.0f} {v['ret']:13.1f} {v['lo']:5.0f} {v['hi']:5.0f} "
                      f"{v['train_s']:8.1f} {v['wall_s']:7.0f}")
if vrows:   # one row per configuration, best return on top; the final dictionary size is in the label
    order = sorted(vrows, key=lambda v: v["ret"])
    fig, ax = plt.subplots(figsize=(11, 0.32 * len(order) + 1.2))
    for y, v in enumerate(order):
        c = "C1" if v["label"].startswith("MPC") else ("C2" if v["label"].startswith("random") else "C0")
        ax.errorbar(v["ret"], y, xerr=[[v["ret"] - v["lo"]], [v["hi"] - v["ret"]]], fmt="o", color=c, capsize=2,
                    elinewidth=0.8, mfc=c if v["seeds"] >= 3 else "white")
    tick = lambda v: f"{v['label']}  [{v['size']:,.0f} pts" + ("" if v["seeds"] >= 3 else f", {v['seeds']} seed") + "]"
    ax.set_yticks(range(len(order)), [tick(v) for v in order], fontsize=8)
    ax.axvline(150, color="k", ls=":", lw=1, label="target: 150")
    ax.legend(loc="lower right", fontsize=8); ax.set_xlim(0, 210); ax.set_ylim(-0.7, len(order) - 0.3)
    ax.set_xlabel("return, mean of the last 3 episodes (marker: mean over seeds; bar: min–max; hollow: < 3 seeds)", fontsize=9)
    ax.set_title("cart-pole, learned reward: every configuration tried [final dictionary size; all data = 3,200]", fontsize=10)
    fig.tight_layout(); plt.show()
    mpc = next(v for v in vrows if v["label"] == "MPC-PSRL")
    full = [v for v in vrows if v["label"].startswith("KSRL") and v["seeds"] >= 3]
    on_dict = [v for v in full if "on all data" not in v["label"]]      # every model fitted on the dictionary (the paper's KSRL)
    best, best_dict = max(full, key=lambda v: v["ret"]), max(on_dict, key=lambda v: v["ret"])
    print(f"best KSRL configuration: {best['label']} ({best['ret']:.0f} at {best['size']:.0f} points); "
          f"with every model on the dictionary: {best_dict['label']} ({best_dict['ret']:.0f}); MPC-PSRL {mpc['ret']:.0f}")
    # what the text below says: only the networks-on-all-data configuration reaches the target, under 25% of MPC-PSRL's size
    assert best_dict["ret"] < 150 <= best["ret"] and best["label"] == "KSRL, conditional, networks on all data"
    assert best["size"] <= 0.25 * mpc["size"]

# %% [markdown]
# **What the figure says.** With everything fitted on the dictionary, as the paper's model complexity $|\mathcal D_k|$
# asks, no KSRL configuration reaches the target of 150 with the learned reward; MPC-PSRL, with all 3,200 transitions, is
# just at it (150; seeds 113–193). One configuration does reach it: **the conditional score with both networks trained on
# all the data**, the dictionary (363 of 3,200 transitions, 11%) holding only the dynamics posterior — 174 (seeds 121–200).
# Three more seeds (below) temper it: 122 on seeds 3–5 (35–194), against MPC-PSRL's 152 there, so over six seeds this KSRL
# averages 148 and MPC-PSRL 151 — it matches the dense model, and both sit at the threshold.
#
# * **The data the networks learn from is what the learned reward needs, and both networks need it.** The dynamics network
#   on all data alone gives 68, the reward model on all data alone 87; together 174. Giving the dictionary-trained networks
#   the same number of Adam steps instead (500 an episode, what the all-data networks get at the end) does not help (see
#   "500 steps per fit"): it is the data, not the optimisation. With the joint score the same change gives 96 (seeds 20–146).
# * **The score matters next.** The conditional score does better than the joint one at every size tried — 77 at 363 points,
#   113 at 1,209 — and beats a random dictionary of the same size (29 at 363). The joint score's dictionaries hold almost no
#   reward-1 transitions (the table above), so its reward model learns next to nothing.
# * **More points on the dictionary alone are not enough within the 25% the target allows**: the conditional score at
#   $c=0.6$ (726 points, 23%) gives 72; at $c=1$ (1,209, 38%) 113.
# * **Not the planner, not the reward's extrapolation.** The paper's planner (CEM 500/50/30/5, seed 0) was worse than the
#   light one for both algorithms (MPC-PSRL 76 against 193, KSRL 17 against 42) at 8× and 18× the planning time (below).
#   Bounding the reward draws (clipping, a smaller prior) did not help, above.
# * Learning the planner's shaped reward ($\cos\theta-0.01x^2$) instead of the env's 0/1 reward is worse for both algorithms
#   (MPC-PSRL 70, KSRL 11): after a failure the cart drifts far, and the $-0.01x^2$ term, large there, dominates the fit.
#   So the learned reward fits the env's reward (`reward_target="env"`, the default, as the paper's $r\sim R^*(s,a)$).
#
# So the coreset carries the *posterior* well — a BLR on 11% of the transitions matches the dense model — but not the
# *representation*: networks trained on 363 points do not learn features a planner can use with a sparse learned reward.
# (With the oracle reward they do, above.) The defaults stay as the paper defines KSRL — every model on the
# dictionary, the joint score — and the learned-reward recipe that works is
# `--set thin.score=conditional --set thin.net_data=all --set reward_data=all`. Its networks cost what MPC-PSRL's do to
# train (19.5 s a run against 19.5 s; 14.0 s at KSRL's defaults; the table's "train s"), so it gives up the paper's compute
# argument — which planning, ~85% of the wall-clock, dominates anyway (above) — but not its model-size one. The clipped
# reward (`reward_clip=True`) stays an option, off by default: it left MPC-PSRL where it was (157 against 150, within the
# seeds' spread) and KSRL lower (45 against 77).

# %% [markdown]
# **Three more seeds** (3–5, `results/agents/extra_seeds.sh`) of MPC-PSRL and of the configuration that reached the target,
# to check that seeds 0–2 were not lucky (reported beside them; the figure and the target use seeds 0–2). They were, in
# part: seed 5 is KSRL's worst run (35), while MPC-PSRL's three stay above 100.

# %%
extra = RESULTS / "envs" / "cartpole-learned-reward-extra-seeds"
for label, sub in [("MPC-PSRL", "mpc-psrl"), ("KSRL, conditional, networks on all data", "ksrl-net-all")]:
    runs = [(d.name, read_metrics(d)) for d in run_dirs(extra / sub)]
    runs = [(n, rows) for n, rows in runs if len(rows) == 16]                   # finished runs only
    if runs:
        ret = [last_return(rows) for _, rows in runs]
        first = next(v for v in vrows if v["label"] == label)                    # seeds 0-2, from the figure's table
        print(f"{label:40} seeds {', '.join(n for n, _ in runs)}: last-3 returns {[round(r) for r in ret]}, mean {np.mean(ret):.1f}; "
              f"final dictionary {runs[0][1][-1]['dictionary_size']:.0f}; over seeds 0-2 and these: "
              f"{(3 * first['ret'] + sum(ret)) / (3 + len(ret)):.1f}")

# %% [markdown]
# The paper's planner against the light one, seed 0, both with the learned reward (`paper_cem_learned.sh` against
# `ksrl sweep agents` and `fixes.sh` item 5): the return over the last 3 episodes and the planning time of the run.

# %%
for label, paper, light in [("MPC-PSRL", "cartpole-learned-reward/mpc-psrl/s0", "cartpole-learned-reward/mpc-psrl/s0"),
                            ("KSRL, conditional", "cartpole-learned-reward/ksrl-conditional/s0", "cartpole-learned-reward-conditional/ksrl/s0")]:
    a, b = read_metrics(RESULTS / "envs-paper-cem" / paper), read_metrics(RESULTS / "envs" / light)
    pa, pb = sum(r["plan_s"] for r in a), sum(r["plan_s"] for r in b)
    print(f"{label:18} paper's CEM 500/50/30/5: {last_return(a):5.1f} ({pa:5.0f} s planning); "
          f"LIGHT_CEM 100/10/20/3: {last_return(b):5.1f} ({pb:4.0f} s); planning time x{pa / pb:.1f}")

# %% [markdown]
# **Longer runs?** One seed of each over 30 episodes instead of 15 (`fixes.sh` item 10: MPC-PSRL, and KSRL with the
# conditional score at the default floor), to test the guess above:

# %%
long = RESULTS / "envs" / "cartpole-learned-reward-30-episodes"
for algo in ("mpc-psrl", "ksrl"):
    for d in run_dirs(long / algo):
        rows = read_metrics(d); ret = [r["return"] for r in rows]
        print(f"{algo:9} {d.name}: {len(rows) - 1} episodes; mean return over episodes 13-15 {np.mean(ret[13:16]):5.1f}, "
              f"over the last 3 {np.mean(ret[-3:]):5.1f}, the last 10 {np.mean(ret[-10:]):5.1f}; "
              f"final dictionary {rows[-1]['dictionary_size']} of {rows[-1]['transitions']}")

# %% [markdown]
# With twice the episodes KSRL (conditional score) keeps learning but stays below MPC-PSRL. The dense model returns 200 in
# 5 of its last 6 episodes and averages 191 over the last 10. KSRL averages 98 over the last 10, ranging from 24 to 189,
# with 620 of 6,200 transitions. One seed only: more episodes help KSRL here but do not close the gap.
