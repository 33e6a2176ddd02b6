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
import dataclasses, json, math, numbers, time
from dataclasses import dataclass
import numpy as np
import torch
from ksrl.checks import is_int, is_real
from ksrl.stein import IMQ, conditional_stein_kernel_matrix, stein_kernel_matrix, median_heuristic, _check_device
from ksrl.core import thin_kernel_matrix
from ksrl.budget import thinning_budget, coreset_floor
from ksrl.envs import ENVS, make_env, reward_fn
from ksrl.models import ModelConfig, DynamicsModel, RewardModel
from ksrl.planning import CEMConfig, CEM_DEFAULTS, ICEMConfig, PLANNERS, make_planner, rollout_return

# %%
import sys, tempfile
from pathlib import Path
import matplotlib.pyplot as plt
from ksrl.runs import read_metrics, mean_return, train   # run folders (06a_runs): the checks below read committed runs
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
# **What the paper leaves open, and what this package decides** (each measured below or in `10_cartpole`'s appendix):
#
# * *Which points, which score.* A point is $h=(s,a,s')$. The model's predictive $p(s'\mid s,a)=N(s+\mu(s,a),v(s,a))$ has a
#   score in $s'$ only; nobody has $\nabla\log p(s,a)$. Two options: **conditional** — the Stein operator on the $s'$ block
#   (`conditional_stein_kernel_matrix`, `00_stein`), whose KSD has mean zero under the model whatever the state-action
#   distribution — and **joint**, the paper's literal reading: the conditional's gradient in every coordinate of $h$
#   (by autograd through the network). Default: **joint** — its KSD is biased, the conditional one is not, yet the
#   conditional KSD keeps clustered points and its agent learns worse; measured below and in `10_cartpole`.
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
#   $f$ at the number of transitions seen, `"episodes"` at the episode index. The constant $c$ and $\alpha$ are swept in `10_cartpole`'s appendix.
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
# Which points KSRL keeps once KSD thinning has set the size: "ksd_thin" (Algorithm 2 itself) or, at exactly that
# size on the same Stein kernel matrix, greedy Stein thinning, kernel thinning, Compress++ or a random subset
# (08_experiments)
DICTIONARY_RULES = ("ksd_thin", "stein_thin", "kernel_thinning", "compress++", "random")
EPISODES = {"cartpole": 15, "pendulum": 15, "reacher": 30, "pusher": 200}
# the tuning sweeps' planner: ~10x cheaper than the paper's
LIGHT_CEM = dict(popsize=100, elites=10, horizon=20, iterations=3)
LAYERS = {"cartpole": 2, "pendulum": 2, "reacher": 4, "pusher": 4}
# Training schedules: "light" (this package's default: 5 epochs, at least 200 Adam steps, per episode, network
# carried over) and "public" (MPC-PSRL's public run scripts: 100 epochs over the training set after every episode
# on cart-pole, 50 on the reacher; pendulum and pusher take their sibling's number, an assumption: the public code
# has no script for them)
PUBLIC_EPOCHS = {"cartpole": 100, "pendulum": 100, "reacher": 50, "pusher": 50}
SCHEDULES = ("light", "public")
def schedule_epochs(schedule: str, env: str) -> dict:
    "The network-training fields (`epochs`, `min_steps`) that `schedule` sets for task `env`."
    if schedule not in SCHEDULES: raise ValueError(f"`schedule` must be one of {SCHEDULES}, got {schedule!r}")
    if env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {env!r}")
    return dict(epochs=5, min_steps=200) if schedule == "light" else dict(epochs=PUBLIC_EPOCHS[env], min_steps=0)


@dataclass(frozen=True)
class ThinConfig:
    "How KSRL (and the same-size ablations) size and choose the dictionary."
    alpha: float = 0.5            # the paper's knob: eps_k = eps0 k^-(1+alpha), floor c f(.)
                                  # with f(t) = sqrt(t^(1+alpha) log t)
    floor_c: float = 0.3          # the floor's constant c: the floor sweep's choice (10_cartpole)
    floor_unit: str = "transitions"   # f evaluated at the transitions seen ("transitions")
                                      # or at the episode index ("episodes")
    eps_scale: float = 1.0        # eps0 = eps_scale * mean Stein-kernel diagonal of the points being thinned
    score: str = "joint"          # "joint": the paper-literal score on all of h (default, see below);
                                  # "conditional": s' only
    lengthscale: float | str = "median"
    net_data: str = "dictionary"  # train the network on the "dictionary" (paper) or on "all" transitions seen
    reward_in_h: bool = False     # learned reward only: add the reward model's scaled residual of r to h (below)
    rule: str = "ksd_thin"        # which points at KSRL's size (`DICTIONARY_RULES`); the size is always KSD thinning's
    feature_floor: bool = True    # the floor is never below the dynamics model's feature count (hidden + 1):
                                  # fewer points than features leave the posterior at its prior in the directions
                                  # the data do not pin

    def __post_init__(self):
        if not (is_real(self.alpha) and 0 <= self.alpha <= 1):
            raise ValueError(f"`alpha` must be in [0, 1], got {self.alpha!r}")
        for k in ["floor_c", "eps_scale"]:
            v = getattr(self, k)
            if not (is_real(v) and math.isfinite(v) and v > 0):
                raise ValueError(f"`{k}` must be a positive number, got {v!r}")
        for k, allowed in [("floor_unit", ("transitions", "episodes")), ("score", SCORES),
                           ("net_data", ("dictionary", "all")), ("rule", DICTIONARY_RULES)]:
            if getattr(self, k) not in allowed:
                raise ValueError(f"`{k}` must be one of {allowed}, got {getattr(self, k)!r}")
        for k in ["reward_in_h", "feature_floor"]:
            if not isinstance(getattr(self, k), bool):
                raise TypeError(f"`{k}` must be True or False, got {getattr(self, k)!r}")
        if self.lengthscale != "median" and not (is_real(self.lengthscale) and 1e-6 <= self.lengthscale <= 1e6):
            raise ValueError(f"`lengthscale` must be 'median' or a number in [1e-6, 1e6] (standardised units), "
                             f"got {self.lengthscale!r}")

@dataclass(frozen=True)
class AgentConfig:
    "Every hyperparameter of one run."
    env: str = "cartpole"
    algo: str = "ksrl"
    episodes: int = 15               # planned episodes after the random one
    seed: int = 0
    oracle_reward: bool = True       # plan with the known reward; False: learn it (a second network + BLR)
    planning_reward: bool = True     # cart-pole only: plan with cos(theta) - 0.01 x^2 (MPC-PSRL's),
                                     # not the 0/1 env reward
    max_steps: int | None = None     # cut episodes to this many steps (tiny test runs); None: the task's horizon H
    reward_data: str = "dictionary"  # fit the learned reward on the "dictionary" (paper) or on "all" transitions seen
    reward_target: str = "env"       # learned reward only: fit the env's reward ("env", the paper's r ~ R*(s, a))
                                     # or the reward the oracle planner is given ("planning": cart-pole's
                                     # cos(theta) - 0.01 x^2; elsewhere the same)
    reward_clip: bool = False        # learned reward only: clip each sampled reward function to the range of the
                                     # rewards seen so far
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
        # numpy integers are integers: stored as Python ints (JSON, torch)
        for k in ["episodes", "threads", "seed", "max_steps"]:
            v = getattr(self, k)
            if isinstance(v, np.integer): object.__setattr__(self, k, int(v))
        if self.env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {self.env!r}")
        if self.algo not in ALGOS: raise ValueError(f"`algo` must be one of {ALGOS}, got {self.algo!r}")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"`schedule` must be one of {SCHEDULES}, got {self.schedule!r}")
        for k in ["episodes", "threads"]:
            if not (is_int(getattr(self, k)) and getattr(self, k) >= 1):
                raise ValueError(f"`{k}` must be a positive integer, got {getattr(self, k)!r}")
        if not (is_int(self.seed) and 0 <= self.seed < 2 ** 32):
            raise ValueError(f"`seed` must be an integer in [0, 2**32), got {self.seed!r}")
        if self.max_steps is not None and not (is_int(self.max_steps) and self.max_steps >= 1):
            raise ValueError(f"`max_steps` must be None or a positive integer, got {self.max_steps!r}")
        if self.reward_data not in ("dictionary", "all"):
            raise ValueError(f"`reward_data` must be 'dictionary' or 'all', got {self.reward_data!r}")
        if self.reward_target not in ("planning", "env"):
            raise ValueError(f"`reward_target` must be 'planning' or 'env', got {self.reward_target!r}")
        for k in ["oracle_reward", "planning_reward", "reward_clip"]:
            if not isinstance(getattr(self, k), bool):
                raise TypeError(f"`{k}` must be True or False, got {getattr(self, k)!r}")
        if self.planner not in PLANNERS:
            raise ValueError(f"`planner` must be one of {tuple(PLANNERS)}, got {self.planner!r}")
        for k, cls in [("model", ModelConfig), ("reward_model", ModelConfig), ("cem", CEMConfig), ("icem", ICEMConfig),
                       ("thin", ThinConfig)]:
            if not isinstance(getattr(self, k), cls):
                raise TypeError(f"`{k}` must be a {cls.__name__}, got {type(getattr(self, k)).__name__}")
        if self.thin.reward_in_h and self.oracle_reward:
            raise ValueError("`thin.reward_in_h` needs a learned reward: set `oracle_reward=False`")
        for k in ("cem", "icem"):
            if getattr(self, k).horizon > ENVS[self.env].horizon:
                raise ValueError(f"`{k}.horizon` must be at most the task's episode length {ENVS[self.env].horizon} "
                                 f"on {self.env}, got {getattr(self, k).horizon}")
        # the schedule is a decision stated once: the networks' fields must agree with it
        for k in ["model", "reward_model"]:
            want, m = schedule_epochs(self.schedule, self.env), getattr(self, k)
            if self.schedule == "public" and (m.epochs, m.min_steps) != (want["epochs"], want["min_steps"]):
                raise ValueError(f"`schedule='public'` trains {want['epochs']} epochs (min_steps 0) on {self.env}, "
                                 f"but `{k}` has epochs={m.epochs}, min_steps={m.min_steps}: "
                                 f"drop the `{k}.epochs`/`{k}.min_steps` settings")
        if not isinstance(self.device, str):
            raise TypeError(f"`device` must be a string such as 'cpu' or 'cuda', got {self.device!r}")
        dev = _check_device(self.device)          # the Stein engine's check: a torch device, and one this machine has
        if dev.type not in ("cpu", "cuda", "mps"):
            raise ValueError(f"`device` must be 'cpu', 'cuda' or 'mps', got {self.device!r}")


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
        ok |= ((t == "int" and is_int(value)) or (t == "float" and is_real(value))
               or (t == "bool" and isinstance(value, bool))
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
assert nest(dict([parse_setting("thin.alpha=0"), parse_setting("model.noise_var=null")])) == {
    "thin": {"alpha": 0}, "model": {"noise_var": None}}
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
    """The dictionary's minimum size after episode index k with `transitions` seen: ceil(c f(.)) in the configured
    unit, and never below `features` (the BLR's feature count) when `tc.feature_floor`."""
    f = int(coreset_floor(max(2, transitions if tc.floor_unit == "transitions" else k), tc.alpha, tc.floor_c))
    return max(f, int(features)) if tc.feature_floor else f

def k_center(X, m: int) -> np.ndarray:
    """Farthest-point (k-center) selection of `m` rows of X, columns standardised: start at the row nearest the mean,
    then repeatedly add the row farthest from those chosen (ties: the lowest index). Sorted positions."""
    X = np.asarray(X, dtype=np.float64)
    if not (is_int(m) and 1 <= m): raise ValueError(f"`m` must be a positive integer, got {m!r}")
    n = len(X)
    if m >= n: return np.arange(n)
    sd = X.std(0)
    Xs = (X - X.mean(0)) / np.where(sd > 1e-12, sd, 1.0)
    first = int(np.argmin((Xs ** 2).sum(1)))
    chosen, d = [first], ((Xs - Xs[first]) ** 2).sum(1)
    for _ in range(m - 1):
        j = int(np.argmax(d))
        chosen.append(j)
        d = np.minimum(d, ((Xs - Xs[j]) ** 2).sum(1))
    return np.sort(np.array(chosen))

def points_and_scores(model: DynamicsModel, S, A, S2, score: str, reward=None):
    """h = (s, a, e), e = (s' - mean(s, a)) / σ the model's scaled residual, and the score of p(e | s, a): e block or
    all of h. `reward=(reward_model, R)` appends e_r = (r - mean(s, a, s')) / σ_r, the reward model's scaled residual,
    to h; the score is then that of p(e, e_r | s, a) = p(e | s, a) p(e_r | s, a, s'(s, a, e))."""
    if score not in SCORES: raise ValueError(f"`score` must be one of {SCORES}, got {score!r}")
    # the joint kernel's form with an exactly-zero (s, a) score: what is left when that block is ~0
    if score == "zero_sa":
        H, sc = points_and_scores(model, S, A, S2, "conditional", reward)
        return H, np.hstack([np.zeros((len(S), S.shape[1] + A.shape[1])), sc])
    St, At = torch.from_numpy(S), torch.from_numpy(A)
    if score == "joint":
        St.requires_grad_(True)
        At.requires_grad_(True)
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
    logp = ((-0.5 * ((sig * Et) ** 2 / var + torch.log(var))).sum()
            + (-0.5 * ((sr * Er) ** 2 / vr + torch.log(vr))).sum())
    gS, gA, gE = torch.autograd.grad(logp, (St, At, Et))
    return H, np.hstack([gS.numpy(), gA.numpy(), gE.numpy(), sEr.numpy()])

def standardisation(H) -> np.ndarray:
    "Per-column scale of points H: the mean absolute deviation (1 for a column that does not move)."
    scale = np.abs(H - H.mean(0)).mean(0)
    return np.where(scale > 1e-12, scale, 1.0)

def stein_matrix(H, score, d_next: int, tc: ThinConfig, scale=None, lengthscale=None) -> torch.Tensor:
    """Stein kernel matrix of standardised points H (the last `d_next` columns are s') with scores `score`. `scale`
    and `lengthscale` default to H's own (standardisation, median heuristic of `tc.lengthscale`); pass a reference's
    to compare sets."""
    scale = standardisation(H) if scale is None else np.asarray(scale, dtype=np.float64)
    Hs = H / scale
    dims = np.arange(H.shape[1] - d_next, H.shape[1])
    if lengthscale is None: lengthscale = median_heuristic(Hs) if tc.lengthscale == "median" else tc.lengthscale
    kern = IMQ(lengthscale=lengthscale)
    if tc.score == "conditional":
        return conditional_stein_kernel_matrix(Hs, score * scale[dims], dims, kern)
    return stein_kernel_matrix(torch.from_numpy(Hs), torch.from_numpy(score * scale), kern)

def thin(model: DynamicsModel, S, A, S2, tc: ThinConfig, k: int, floor: int, reward=None, seed: int = 0):
    """KSD-Thinning of the candidates (S, A, S2): (kept positions, KSD of the kept, KSD of all candidates, eps_k).
    With `tc.rule` other than "ksd_thin", that rule picks as many points as KSD thinning kept, on the same matrix
    (`seed`: its draws)."""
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
        self.reward_model = None if cfg.oracle_reward else RewardModel(t.obs_dim, t.act_dim, cfg.reward_model,
                                                                       seed=cfg.seed + 1, device=self.device)
        self.planner = make_planner(cfg.planner, getattr(cfg, cfg.planner), t.act_dim, t.action_low, t.action_high,
                                    device=self.device)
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
            # the range of every reward observed so far (two numbers, whatever the dictionary)
            if self.cfg.reward_clip:
                seen = self.reward_signal(slice(None))
                bounds = (float(seen.min()), float(seen.max()))
            rew = self.reward_model.reward_sampler(self.gen, bounds=bounds)
        return step, rew

    def plans_shaped(self) -> bool:
        "Whether the planner's reward is cart-pole's shaped cos(theta) - 0.01 x^2 instead of the env's 0/1 reward."
        return self.cfg.planning_reward and self.cfg.env == "cartpole"

    def reward_signal(self, idx) -> np.ndarray:
        """The rewards a learned reward model fits for transitions `idx`: the reward the oracle planner would be given
        (`reward_target="planning"`, as observed on each transition), or the env's reward ("env"). Returns are always
        the env's."""
        D = self.data
        if self.cfg.reward_target == "env" or not self.plans_shaped(): return D["R"][idx]
        f = reward_fn(self.cfg.env, planning=True)
        with torch.inference_mode():
            return f(*(torch.from_numpy(D[k][idx]) for k in ("S", "A", "S2"))).numpy().reshape(-1, 1)

    def act(self, obs, step, rew):
        """Lines 6-7: plan from `obs` with CEM on the sampled model; the first action of the plan. A rollout whose
        predicted states overflow scores NaN and ranks last; where every rollout of an iteration does, the planner
        keeps its plan (`none_finite="keep"`) and `rollout` counts them (the `diverged` column)."""
        s0 = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        return (self.planner.plan(lambda acts: rollout_return(step, rew, s0, acts), self.gen, none_finite="keep")
                .cpu().numpy().astype(np.float64))

    def rollout(self, k: int, on_step=None):
        "One episode in the real environment (random actions for k = 0); returns its transitions and the plan time."
        t, env = self.task, make_env(self.cfg.env)
        obs, _ = env.reset(seed=episode_seed(self.cfg.seed, k))
        out, plan_s = [], 0.0
        self.evaluations = 0                                   # sequences the planner scored this episode
        self.nonfinite = 0                                     # ... and those whose predicted return was not finite
        if k > 0:
            step, rew = self.sample_models()
            self.planner.reset()
        for i in range(self.H):
            if k == 0: a = self.rng.uniform(t.action_low, t.action_high, t.act_dim)
            else:
                t0 = time.perf_counter()
                a = self.act(obs, step, rew)
                plan_s += time.perf_counter() - t0
                self.evaluations += self.planner.last_info.get("evaluations", 0)
                self.nonfinite += self.planner.last_info.get("nonfinite", 0)
            obs2, r, term, trunc, _ = env.step(a)
            check_step(self.cfg.env, k, i, obs2, r)
            out.append((obs, a, obs2, [r]))
            obs = obs2
            if on_step is not None: on_step()                  # progress is the caller's (runs.train draws the bar)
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
        if cfg.algo == "kcenter":
            return cand[k_center(np.hstack([D["S"][cand], D["A"][cand]]), min(floor, len(cand)))], info
        reward = (self.reward_model, self.reward_signal(cand)) if cfg.thin.reward_in_h else None
        # drawn only then: default runs unchanged
        seed = int(self.rng.integers(2 ** 31)) if cfg.thin.rule != "ksd_thin" else 0
        keep, info["ksd_kept"], info["ksd_candidates"], info["eps"] = thin(self.model, D["S"][cand], D["A"][cand],
                                                                           D["S2"][cand], cfg.thin, k + 1, floor,
                                                                           reward, seed)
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
        """(post_var, epistemic_to_noise) on the episode's state-actions, averaged over the outputs that move in the
        random episode: the epistemic variance of Δs relative to Var(Δs) of the random episode (the same reference for
        every algorithm of a seed), and relative to the model's own noise variance."""
        v = self.model.epistemic_var(torch.from_numpy(np.hstack([ep["S"], ep["A"]])).float()).numpy()
        # outputs constant in the random episode (a goal, an untouched object): left out
        moving = self.dvar > 1e-12
        noise = (self.model.blr.noise * self.model.net.y_std.double() ** 2).numpy()
        return float((v[:, moving] / self.dvar[moving]).mean()), float((v[:, moving] / noise[moving]).mean())

    def dense_ksd(self, max_points: int = 2000) -> float:
        """Like-for-like KSD of the dictionary, the same for every algorithm: its points (a fixed-seed subsample of at
        most `max_points`) under the posterior given *all* transitions seen (this episode's network), the conditional
        score, and the standardisation and median lengthscale of all transitions. The BLR is refitted on the dictionary
        afterwards."""
        D, n = self.data, len(self.data["S"])
        sub = lambda idx: (np.sort(np.random.default_rng(self.episode + 1).choice(idx, max_points, replace=False))
                           if len(idx) > max_points else idx)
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
    def run_episode(self, on_step=None) -> dict:
        "Run the next episode (the random one first), update the dictionary and the models; return its metrics row."
        k = self.episode + 1
        t_start = time.perf_counter()
        ep, plan_s = self.rollout(k, on_step)
        if k == 0:
            self.scale = np.maximum(ep["S2"].std(0), 1e-8)
            self.dvar = (ep["S2"] - ep["S"]).var(0)         # 0 for outputs that do not move: left out of post_var
        t0 = time.perf_counter()
        model_error = self.model_error(ep) if k > 0 else math.nan
        metric_s = time.perf_counter() - t0
        cand = self.append(ep)
        t0 = time.perf_counter()
        self.dictionary, info = self.thin(cand, k)
        thin_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        self.fit()
        train_s = time.perf_counter() - t0
        wall_s = time.perf_counter() - t_start - metric_s
        t0 = time.perf_counter()
        ksd_dense = self.dense_ksd() if k > 0 else math.nan
        post, epi_noise = self.posterior_var(ep)
        metric_s += time.perf_counter() - t0
        noise_sd = float((self.model.blr.noise.sqrt() * self.model.net.y_std.double()).mean())
        row = dict(episode=k, **{"return": float(ep["R"].sum())}, dictionary_size=len(self.dictionary),
                   ksd_kept=info["ksd_kept"], ksd_dense=ksd_dense, post_var=post, epistemic_to_noise=epi_noise,
                   model_error=model_error, plan_s=plan_s,
                   train_s=train_s, thin_s=thin_s, wall_s=wall_s, transitions=len(self.data["S"]), floor=info["floor"],
                   eps=info["eps"], ksd_candidates=info["ksd_candidates"], noise_sd=noise_sd,
                   train_loss=self.model.train_loss,
                   metric_s=metric_s, steps=len(ep["S"]), evaluations=self.evaluations / len(ep["S"]) if k > 0 else 0.0,
                   diverged=self.nonfinite / self.evaluations if k > 0 and self.evaluations else 0.0)
        self.rows.append(row)
        self.episode = k
        return row

    # -- resume -----------------------------------------------------------------------------------------------------
    def state_dict(self) -> dict:
        """Everything a run needs to continue: episode, rows, data, dictionary, both models (network, optimiser, BLR),
        every RNG state."""
        return dict(episode=self.episode, rows=self.rows, data=self.data, dictionary=self.dictionary,
                    scale=getattr(self, "scale", None), dvar=getattr(self, "dvar", None),
                    model=self.model.state_dict(),
                    reward_model=None if self.reward_model is None else self.reward_model.state_dict(),
                    gen=self.gen.get_state(), rng=self.rng.bit_generator.state, torch_rng=torch.get_rng_state())

    def load_state_dict(self, d: dict):
        self.episode, self.rows, self.data, self.dictionary = d["episode"], d["rows"], d["data"], d["dictionary"]
        self.scale, self.dvar = d["scale"], d["dvar"]
        self.model.load_state_dict(d["model"])
        if self.reward_model is not None: self.reward_model.load_state_dict(d["reward_model"])
        self.gen.set_state(d["gen"])
        self.rng.bit_generator.state = d["rng"]
        torch.set_rng_state(d["torch_rng"])
        return self

# no task's state comes near this (cart-pole O(10), the 7-DOF joint velocities O(100)): beyond it, a diverged simulation
OBS_LIMIT = 1e6

class EnvironmentError_(ValueError):
    "The environment returned a non-finite or diverged observation or reward."

def check_step(env: str, k: int, i: int, obs, r):
    "Stop the run at the first step whose observation or reward is NaN, infinite or beyond `OBS_LIMIT`, naming where."
    obs = np.asarray(obs, dtype=np.float64)
    where = f"task {env!r}, episode {k}, step {i}"
    if not np.isfinite(obs).all():
        raise EnvironmentError_(f"{where}: the observation holds NaN or inf ({obs.tolist()}); "
                                "the run stops, its last checkpoint (the last finished episode) is kept")
    if np.abs(obs).max() > OBS_LIMIT:
        raise EnvironmentError_(f"{where}: the observation reaches {np.abs(obs).max():.3g} > {OBS_LIMIT:g}, "
                                "a diverged simulation; the run stops, its last checkpoint is kept")
    if (not (isinstance(r, numbers.Real) and not isinstance(r, bool) or (isinstance(r, np.ndarray) and r.size == 1))
            or not math.isfinite(float(r))):
        raise EnvironmentError_(f"{where}: the reward is {r!r}, not a finite number; "
                                "the run stops, its last checkpoint is kept")

def episode_seed(seed: int, k: int) -> int:
    "The environment seed of episode k of run `seed` (distinct across runs and episodes)."
    return 1_000_003 * seed + k


# %%
show_doc(PSRLAgent.state_dict)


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
    n = len(K)
    return float((K.sum() - K.diagonal().sum()) / (n * (n - 1)))


# %%
def score_bias(env: str = "cartpole", n: int = 200, replicates: int = 20, seed: int = 0) -> dict:
    """U-statistic KSD² of both score options on transitions sampled from a fitted model
    (mean and s.e. over replicates)."""
    from ksrl.envs import random_transitions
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
for k, (mean, se) in bias.items():
    print(f"{k:12s} U-statistic KSD² = {mean:+.4f} ± {se:.4f} (s.e., 20 replicates of 200 model-sampled transitions)")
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
from ksrl.envs import random_transitions
S_, A_, S2_, _ = random_transitions("cartpole", 400, seed=0)
m_ = DynamicsModel(4, 1, ModelConfig(hidden=64, epochs=10), seed=0).fit_transitions(S_, A_, S2_,
                                                                                   torch.Generator().manual_seed(0))
H_, sc_ = points_and_scores(m_, S_, A_, S2_, "joint")
St_, At_ = torch.from_numpy(S_).requires_grad_(True), torch.from_numpy(A_).requires_grad_(True)
mu_, v_ = m_.predict_torch(St_, At_)
sig_ = v_.detach().mean(0).sqrt()
e_ = torch.from_numpy(H_[:, -4:])
# the bracket, held fixed: its gradient is Σ_j w_j ∇ log v_j
w_ = 0.5 * (sig_ ** 2 * e_ ** 2 / v_.detach() - 1)
gS_, gA_ = torch.autograd.grad((w_ * torch.log(v_)).sum(), (St_, At_))
np.testing.assert_allclose(sc_[:, :5], np.hstack([gS_.numpy(), gA_.numpy()]), rtol=1e-6, atol=1e-9)
raw = m_.log_prob(St_, At_, torch.from_numpy(S2_))                    # the score in raw (s, a, s'), s' held fixed
gS_raw, gA_raw = torch.autograd.grad(raw.sum(), (St_, At_))
size = lambda a: float(np.abs(a).mean())
sa_block, e_block, raw_block = (size(sc_[:, :5]), size(sc_[:, 5:]),
                                size(np.hstack([gS_raw.numpy(), gA_raw.numpy()]) * H_[:, :5].std(0)))
print(f"mean |score|, (s, a) block in (s, a, e): {sa_block:.3f};  e block: {e_block:.3f};  "
      f"(s, a) block in raw (s, a, s') (times the data's sd): {raw_block:.1f}")
assert sa_block < e_block / 3 and raw_block > 10 * e_block

# %% [markdown]
# **The scaled residual, derived.** Under the model, given $(s,a)$ each output is $s'_j\sim N(m_j(s,a),v_j(s,a))$. The map
# $s'\mapsto e=(s'-m(s,a))/\sigma$ is affine with a constant Jacobian (the product of the $1/\sigma_j$), so given $(s,a)$
# each $e_j$ is normal with mean 0 and variance $v_j(s,a)/\sigma_j^2$, and its score is
#
# $$\nabla_{e}\log p(e\mid s,a)=-\,e\odot\frac{\sigma^2}{v(s,a)},$$
#
# whose size is $O(1)$ when $\sigma^2$ is of the order of $v$ — against $(s'-m)/v$, of order $1/\sqrt{v}$ (a hundred for
# cart-pole's noise 0.01), in raw units. Stein's identity, the expectation of $\nabla_{e}\log p(e\mid s,a)\,g(e)+\nabla_{e}g(e)$
# being zero, holds for any smooth bounded $g$, because $e$ given $(s,a)$ has exactly that density. Both are checked on
# the fitted model: the e block of `points_and_scores` is $-e\,\sigma^2/v$, and with $e$ drawn from the model at fixed
# $(s,a)$ the identity holds for $g=\tanh$ to Monte Carlo error, while a wrong scale ($2\sigma^2$ for $\sigma^2$) breaks it.

# %%
Hc, scc = points_and_scores(m_, S_[:100], A_[:100], S2_[:100], "conditional")
mu_c, v_c = m_.predict_next(S_[:100], A_[:100])
sig_c = v_c.mean(0).sqrt()
e_c = (torch.from_numpy(S2_[:100]) - mu_c) / sig_c
np.testing.assert_allclose(Hc[:, 5:], e_c.numpy(), rtol=1e-10, atol=1e-12)
np.testing.assert_allclose(scc, (-e_c * sig_c ** 2 / v_c).numpy(), rtol=1e-10, atol=1e-12)
g_e = torch.Generator().manual_seed(11)
e_draw = torch.randn(20000, *v_c.shape, generator=g_e, dtype=v_c.dtype) * (v_c / sig_c ** 2).sqrt()   # e | s, a
def stein_mean(scale2):   # E[score(e) tanh(e) + tanh'(e)] per (s, a, output), averaged; its Monte Carlo s.e.
    t = -e_draw * scale2 / v_c * torch.tanh(e_draw) + (1 - torch.tanh(e_draw) ** 2)
    return float(t.mean()), float(t.mean((1, 2)).std() / math.sqrt(len(t)))
right, se_r = stein_mean(sig_c ** 2)
wrong, _ = stein_mean(2 * sig_c ** 2)
print(f"Stein identity in e: {right:+.5f} ± {se_r:.5f} (s.e.); with the score's scale doubled: {wrong:+.4f}")
assert abs(right) < 4 * se_r and abs(wrong) > 20 * se_r


# %% [markdown]
# So in these coordinates the "joint" score is almost the conditional one with a zero $(s,a)$ block, plus a kernel that
# spreads points over $(s,a)$. Two dictionary rules of the same size isolate those two parts: `score="zero_sa"` (the joint
# kernel's form with an exactly-zero $(s,a)$ score) and `algo="kcenter"` (farthest-point selection on standardised
# $(s,a)$, no Stein kernel at all); the runs are in `10_cartpole`'s appendix (`specs/corrected.toml`, `cartpole-rules`). If they do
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
nsd = {name: final_noise_sd(sub) for name, sub in [("KSRL (joint)", "cartpole-floor/ksrl/c0.3_a0.5"),
                                                   ("MPC-PSRL", "cartpole-floor/mpc-psrl"),
                                                   ("random, same size", "cartpole-floor/random/c0.3_a0.5")]}
for name, (v, n) in nsd.items(): print(f"{name:18} final noise sd {v:.4f} ({n} seeds)")
assert nsd["KSRL (joint)"][0] > 1.3 * max(nsd["MPC-PSRL"][0], nsd["random, same size"][0])

# %% [markdown]
# KSRL's dictionary over-states the noise by half again against the dense and the random dictionary of the same size, whose
# estimates are near the truth: its posterior is a posterior of a *selected* sample. A simple variant would estimate the
# noise on all transitions and keep only the posterior on the dictionary; it is not run here.

# %% [markdown]
# ## One result: cart-pole
#
# KSRL at its defaults against MPC-PSRL on cart-pole with the oracle reward, the light CEM planner and the tuning seeds 0–2
# (`specs/corrected.toml`, the `cartpole-eps` block: its `ksrl-c0.3` variant is the default configuration). The claims on
# the evaluation seeds, every task, both reward modes and the baselines are in the per-task notebooks (`10_cartpole` …
# `13_pusher`); how the configuration was found is the appendix of `10_cartpole`.
#
# *Which code made them.* Some of these runs record "<commit>+dirty": files outside `ksrl/` (notebooks, tests) had
# uncommitted edits when they started. Each records `code_differs_from_head: false` and a `code_hash` equal to the hash
# of its commit's `ksrl/*.py` (recomputed from git history by
# `tests/test_repo.py::test_runs_with_a_dirty_commit_were_made_by_that_commits_ksrl`), so each ran exactly the package
# code of the commit it names. The cell lists them.

# %%
for cfg_path in sorted((Path("..") / "results" / "agents" / "corrected").glob("cartpole-eps/ksrl-c0.3/s*/config.json")):
    meta = json.loads(cfg_path.read_text())
    if meta["commit"].endswith("+dirty"):
        assert meta["code_differs_from_head"] is False
        print(f"{cfg_path.parent.relative_to(Path('..') / 'results' / 'agents')}: {meta['commit'][:8]}+dirty, "
              f"code hash {meta['code_hash']}")

# %%
one_root = Path("..") / "results" / "agents" / "corrected" / "cartpole-eps"
one = {name: [read_metrics(one_root / sub / f"s{s}") for s in (0, 1, 2)]
       for name, sub in [("MPC-PSRL", "mpc-psrl"), ("KSRL", "ksrl-c0.3")]}
fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
for (name, runs), col in zip(one.items(), ["k", "C0"]):
    ep = [r["episode"] for r in runs[0]]
    for key, ax in zip(["return", "dictionary_size"], axes):
        y = np.array([[r[key] for r in rows] for rows in runs])
        ax.plot(ep, y.mean(0), color=col, label=f"{name} (mean of 3 seeds)")
        ax.fill_between(ep, y.min(0), y.max(0), color=col, alpha=0.15, lw=0)
axes[0].set(xlabel="episode (0: random actions)", ylabel="return", title="Cart-pole, oracle reward: return per episode")
axes[1].set(xlabel="episode (0: random actions)", ylabel="transitions kept", yscale="log",
            title="Dictionary size per episode (band: min–max over seeds)")
axes[0].legend(fontsize=8)
fig.tight_layout()
one_tab = {name: (np.mean([mean_return(r) for r in runs]), np.mean([r[-1]["dictionary_size"] for r in runs]))
           for name, runs in one.items()}
for name, (ret, size) in one_tab.items():
    print(f"{name:9} mean return over the 15 planned episodes {ret:6.1f}   final dictionary {size:6.0f} transitions")
share = one_tab["KSRL"][1] / one_tab["MPC-PSRL"][1]
print(f"KSRL keeps {share:.1%} of the transitions; "
      f"its mean return is {one_tab['KSRL'][0] / one_tab['MPC-PSRL'][0]:.0%} of MPC-PSRL's")
assert one_tab["KSRL"][1] == 363 and one_tab["MPC-PSRL"][1] == 3200   # the floor at 3,200 transitions (Exercise 1)

# %% [markdown]
# KSRL keeps about a ninth of the transitions (its size floor: KSD thinning stops there every episode) and learns
# the swing-up more slowly than MPC-PSRL on these seeds. Whether that gap holds on seeds nobody tuned on, with the
# learned reward, and on the other tasks is what `10_cartpole` to `13_pusher` measure.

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
S2_draw = (mu2 + v2.sqrt() * torch.randn(2000, *mu2.shape, generator=torch.Generator().manual_seed(3),
                                         dtype=mu2.dtype)).numpy()
sig2 = v2.mean(0)
ratio = (((S2_draw - mu2.numpy()) ** 2 / sig2.numpy()) * sig2.numpy() / v2.numpy()).mean((0, 1))
assert np.allclose(ratio, 1, atol=0.02), ratio
# Exercise 3: the random first episode is drawn from the run's own seed
# (env seed episode_seed(seed, 0) and the run's rng)
tiny = dict(max_steps=25, cem=dict(popsize=30, elites=5, horizon=8, iterations=2),
            model=dict(hidden=32, epochs=2, min_steps=20),
            reward_model=dict(hidden=32, epochs=2, min_steps=20), thin=dict(floor_c=0.05))
ra = train("cartpole", "mpc-psrl", episodes=1, seed=4, progress=False, **tiny)
rb = train("cartpole", "ksrl", episodes=1, seed=4, progress=False, **tiny)
assert ra[0]["return"] == rb[0]["return"] and ra[0]["transitions"] == rb[0]["transitions"]

# %% [markdown]
#
