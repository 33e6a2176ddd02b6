# %% [markdown]
# # Model-free baselines: SAC and DDPG
#
# > Stable-baselines3's SAC and DDPG on the four tasks, with the model-based runs' environment-step budget, written as the same run folders (metrics.csv, config.json), seeded, and resumable at episode boundaries.

# %%
#| default_exp baselines

# %%
#| export
from __future__ import annotations
import csv, io, json, math, os, random, sys, time
from dataclasses import dataclass, asdict
from pathlib import Path
import numpy as np
import torch
import gymnasium
from ksrl.checks import is_int
from ksrl.runs import METRICS, provenance, read_metrics
from ksrl.agent import EPISODES, episode_seed
from ksrl.envs import ENVS, make_env

# %%
import tempfile
import pytest

# %% [markdown]
# ## Why, and what is held equal
#
# The paper compares KSRL with model-based agents only. A model-free agent answers a different question — how much does a
# model buy at this budget — and the field's standard ones are SAC (Haarnoja et al. 2018) and DDPG (Lillicrap et al. 2016).
# We do not write them: stable-baselines3's implementations are used at their defaults. What is held equal is the budget:
# a model-based run of $K$ planned episodes sees $(K + 1) H$ environment steps (its first episode is random), so a baseline
# run gets $K + 1$ episodes of $H$ steps, one metrics row per episode, numbered $0 \ldots K$ like the agents'. The baselines'
# own warm-up (`learning_starts`, 100 random steps in SB3) sits inside the first episode.
#
# Two settings differ from SB3's defaults, neither changing what the algorithm does:
#
# - the replay buffer holds the whole budget, $(K + 1) H$ transitions, instead of $10^6$: no budget here reaches $10^6$, so no
#   transition is ever evicted either way, and the buffer saved with each checkpoint stays the size of the data;
# - torch runs on one thread (as the agents do: on two busy cores small operations collapse with two).
#
# One is added: DDPG explores with Gaussian action noise of standard deviation 0.1 of the action bound (SB3's own DDPG
# example). SB3's default is no noise, which leaves a deterministic policy to explore only in its first 100 random steps.
#
# Each row has the columns of the agents' `metrics.csv` where they mean the same: `episode`, `return`, `steps`, `wall_s`
# (the episode's time, acting and learning), `transitions` (environment steps so far) and `dictionary_size` (transitions
# in the replay buffer: what the baseline keeps). The model-based columns (KSD, posterior variance, planning and training
# splits) are empty.

# %%
#| export
BASELINES = ("sac", "ddpg")

@dataclass(frozen=True)
class BaselineConfig:
    "Every setting of one baseline run (SB3 defaults for the rest)."
    env: str = "cartpole"
    algo: str = "sac"
    episodes: int = 15               # K: the run has K + 1 episodes of H steps, the model-based runs' budget
    seed: int = 0
    max_steps: int | None = None     # cut episodes to this many steps (tiny test runs); None: the task's horizon H
    learning_starts: int | None = None   # None: SB3's default (100 steps)
    action_noise: float = 0.1        # DDPG only: Gaussian exploration noise,
                                     # sd as a fraction of the action bound (below)
    threads: int = 1
    device: str = "cpu"

    def __post_init__(self):
        if self.env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {self.env!r}")
        if self.algo not in BASELINES:
            raise ValueError(f"`algo` must be one of {BASELINES}, got {self.algo!r}")
        for k in ["episodes", "threads"]:
            if not is_int(getattr(self, k)) or getattr(self, k) < 1:
                raise ValueError(f"`{k}` must be a positive integer, got {getattr(self, k)!r}")
        if not is_int(self.seed) or not 0 <= self.seed < 2 ** 32:
            raise ValueError(f"`seed` must be an integer in [0, 2**32), got {self.seed!r}")
        for k in ["max_steps", "learning_starts"]:
            v = getattr(self, k)
            if v is not None and not (is_int(v) and v >= (1 if k == "max_steps" else 0)):
                raise ValueError(f"`{k}` must be None or an integer >= {1 if k == 'max_steps' else 0}, got {v!r}")
        if not (isinstance(self.action_noise, (int, float)) and not isinstance(self.action_noise, bool)
                and 0 <= self.action_noise <= 1):
            raise ValueError(f"`action_noise` must be a number in [0, 1], got {self.action_noise!r}")
        if not isinstance(self.device, str):
            raise TypeError(f"`device` must be a string such as 'cpu', got {self.device!r}")

    @property
    def horizon(self) -> int: return min(self.max_steps or ENVS[self.env].horizon, ENVS[self.env].horizon)

    @property
    def budget(self) -> int: return (self.episodes + 1) * self.horizon


def baseline_config(env: str = "cartpole", algo: str = "sac", **settings) -> BaselineConfig:
    "The run's configuration: the paper's episode budget for `env`, then `settings`; an unknown setting is named."
    known = set(BaselineConfig.__dataclass_fields__) - {"env", "algo"}
    for k, v in settings.items():
        if k not in known:
            raise ValueError(f"unknown setting `{k}` for a {algo} baseline; known: {sorted(known)}")
        if isinstance(v, dict): raise TypeError(f"`{k}` must be a value, not a table {v!r}")
    if env not in ENVS: raise ValueError(f"`env` must be one of {sorted(ENVS)}, got {env!r}")
    return BaselineConfig(env=env, algo=algo, **{"episodes": EPISODES[env], **settings})


# %%
c = baseline_config("reacher", "ddpg", seed=2)
assert (c.episodes, c.horizon, c.budget) == (30, 150, 31 * 150)
assert baseline_config("cartpole", max_steps=20, episodes=2).budget == 60
with pytest.raises(ValueError, match="unknown setting `cem`"): baseline_config("cartpole", cem={"popsize": 3})
with pytest.raises(ValueError, match="`algo`"): baseline_config("cartpole", "ppo")
with pytest.raises(ValueError, match="`episodes`"): baseline_config("cartpole", episodes=0)
with pytest.raises(ValueError, match="`max_steps`"): baseline_config("cartpole", max_steps=2.5)


# %% [markdown]
# ## Seeds, episode by episode
#
# SB3 resets the environment itself when an episode ends. So that a baseline's episode $k$ starts where an agent's does, a
# small wrapper reseeds every reset with the agents' `episode_seed(seed, k)`; it also counts episodes, so that a resumed
# run continues the same sequence. SB3's `seed` sets torch, numpy and the action space. The wrapper also records each episode's return and length.

# %%
#| export
class EpisodeSeeds(gymnasium.Wrapper):
    "Reset episode k with `episode_seed(seed, k)` (k counted by the wrapper, settable when a run resumes)."
    def __init__(self, env, seed: int, episode: int = 0):
        super().__init__(env)
        self.run_seed, self.episode = seed, episode
        self.returns, self.lengths, self._ret, self._len = [], [], 0.0, 0

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=episode_seed(self.run_seed, self.episode), options=options)
        self.episode += 1
        self._ret, self._len = 0.0, 0
        return obs, info

    def step(self, action):
        obs, r, term, trunc, info = self.env.step(action)
        self._ret += float(r)
        self._len += 1
        if term or trunc:
            self.returns.append(self._ret)
            self.lengths.append(self._len)
        return obs, r, term, trunc, info

def make_baseline_env(cfg: BaselineConfig, episode: int = 0):
    "The task with its (possibly cut) time limit, seeded per episode."
    return EpisodeSeeds(make_env(cfg.env, max_episode_steps=cfg.horizon), cfg.seed, episode)


# %%
e = make_baseline_env(baseline_config("pendulum", max_steps=5))
first = e.reset()[0]
for _ in range(5): *_, trunc, _ = e.step(e.action_space.sample())
assert trunc                                               # the cut time limit
np.testing.assert_allclose(make_baseline_env(baseline_config("pendulum"), episode=0).reset()[0], first)
assert not np.allclose(e.reset()[0], first)                # episode 1: another seed
assert len(e.returns) == 1 and e.lengths == [5]


# %% [markdown]
# ## The run
#
# One `learn` call per episode: SB3 continues from the last observation when `reset_num_timesteps=False`, and an episode is
# exactly $H$ steps (no task terminates early), so each call is one episode. A run extended to more episodes on resume keeps
# the buffer size it was started with. After each episode the model, its replay buffer,
# the random-number states and the rows are written to `checkpoint.pt` (one file, written atomically), then `metrics.csv`.
# A resumed run loads them and goes on from the next episode.

# %%
#| export
def _sb3_class(algo: str):
    from stable_baselines3 import SAC, DDPG
    return {"sac": SAC, "ddpg": DDPG}[algo]

def make_model(cfg: BaselineConfig, env):
    "SB3's SAC or DDPG at its defaults, with the whole budget as its buffer and `cfg`'s seed."
    kw = dict(buffer_size=cfg.budget, seed=cfg.seed, device=cfg.device, verbose=0)
    if cfg.learning_starts is not None: kw["learning_starts"] = cfg.learning_starts
    if cfg.algo == "ddpg" and cfg.action_noise > 0:
        from stable_baselines3.common.noise import NormalActionNoise
        d, bound = env.action_space.shape[0], float(env.action_space.high[0])
        kw["action_noise"] = NormalActionNoise(np.zeros(d), cfg.action_noise * bound * np.ones(d))
    return _sb3_class(cfg.algo)("MlpPolicy", env, **kw)

HYPERPARAMETERS = ("learning_rate", "buffer_size", "learning_starts", "batch_size", "tau", "gamma", "train_freq",
                   "gradient_steps")

def hyperparameters(model) -> dict:
    "The SB3 settings the run used (for config.json)."
    out = {k: getattr(model, k) for k in HYPERPARAMETERS}
    out["train_freq"] = [model.train_freq.frequency, model.train_freq.unit.value]
    out["policy_kwargs"] = {k: str(v) for k, v in model.policy_kwargs.items()}
    out["net_arch"] = str(getattr(model.policy, "net_arch", None))
    return json.loads(json.dumps(out, default=str))


# %%
#| export
def _rng_state() -> dict:
    return dict(torch=torch.get_rng_state(), numpy=np.random.get_state(), python=random.getstate())

def _set_rng_state(s: dict):
    torch.set_rng_state(s["torch"])
    np.random.set_state(s["numpy"])
    random.setstate(s["python"])

def _save_checkpoint(model, rows, out: Path):
    "model, replay buffer, RNG states and rows in one file, written atomically."
    zbuf, rbuf = io.BytesIO(), io.BytesIO()
    model.save(zbuf)
    model.save_replay_buffer(rbuf)
    state = dict(model=zbuf.getvalue(), buffer=rbuf.getvalue(), rng=_rng_state(), rows=rows, env_episode=len(rows))
    tmp = out / "checkpoint.pt.tmp"
    torch.save(state, tmp)
    os.replace(tmp, out / "checkpoint.pt")

def _load_checkpoint(cfg, out: Path):
    "(model, its env wrapper, rows) of the checkpoint in `out`."
    state = torch.load(out / "checkpoint.pt", weights_only=False)
    env = make_baseline_env(cfg, episode=state["env_episode"])
    model = _sb3_class(cfg.algo).load(io.BytesIO(state["model"]), env=env, device=cfg.device)
    model.load_replay_buffer(io.BytesIO(state["buffer"]))
    _set_rng_state(state["rng"])
    return model, env, state["rows"]

def write_metrics(rows, out: Path):
    "metrics.csv in the agents' columns (`METRICS`); the columns a baseline has no value for are left empty."
    tmp = out / "metrics.csv.tmp"
    with open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=METRICS, restval="", lineterminator="\r\n")
        w.writeheader()
        w.writerows(rows)
    os.replace(tmp, out / "metrics.csv")


# %%
#| export
def _episode(model, env: EpisodeSeeds, k: int, horizon: int) -> dict:
    "One learn call of `horizon` steps: episode k's row."
    t0 = time.perf_counter()
    n = len(env.returns)
    model.learn(total_timesteps=horizon, reset_num_timesteps=False, progress_bar=False)
    if len(env.returns) != n + 1:
        raise RuntimeError(f"episode {k}: {len(env.returns) - n} episodes ended in {horizon} steps, not one")
    return {"episode": k, "return": env.returns[-1], "steps": env.lengths[-1], "wall_s": time.perf_counter() - t0,
            "transitions": int(model.num_timesteps), "dictionary_size": int(model.replay_buffer.size())}

def _prepare(cfg, out: Path, resume: bool, force: bool) -> list | None:
    "Check the run folder; the finished rows of a finished run whose checkpoint is gone, else None."
    if resume and force: raise ValueError("give `resume` or `force`, not both")
    out.mkdir(parents=True, exist_ok=True)
    files = [out / f for f in ("checkpoint.pt", "metrics.csv", "config.json")]
    if force:
        for f in files: f.unlink(missing_ok=True)
    elif not resume and any(f.exists() for f in files):
        raise ValueError(f"`out` {str(out)!r} already holds a run: "
                         "pass `resume` to continue it or `force` to start over")
    if not resume: return None
    if not (out / "config.json").exists():
        raise ValueError(f"cannot resume: {str(out)!r} holds no run (no config.json)")
    saved = json.loads((out / "config.json").read_text())["config"]
    diff = sorted(k for k in saved if k != "episodes" and saved[k] != asdict(cfg).get(k))
    if diff:
        raise ValueError(f"cannot resume {str(out)!r}: it was made with other settings ({diff}); "
                         "use a new `out` or `force`")
    rows = read_metrics(out) if (out / "metrics.csv").exists() else []
    if not (out / "checkpoint.pt").exists():
        if len(rows) >= cfg.episodes + 1: return rows[:cfg.episodes + 1]
        if rows:
            raise ValueError(f"cannot resume {str(out)!r}: "
                             f"checkpoint.pt is missing while metrics.csv holds {len(rows)} episodes")
    return None


# %%
#| export
def train_baseline(env: str = "cartpole", algo: str = "sac", out=None, resume: bool = False, force: bool = False,
                   progress: bool = True, callback=None, **settings) -> list[dict]:
    """Train SB3's `algo` on `env` for the model-based budget; one metrics row per episode (in `out`, resumable).
    `callback(rows)` is called after each episode is saved."""
    from tqdm import tqdm
    cfg = baseline_config(env, algo, **settings)
    out = Path(out) if out is not None else None
    if out is not None and (done := _prepare(cfg, out, resume, force)) is not None: return done
    old = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        if out is not None and resume and (out / "checkpoint.pt").exists():
            model, env_, rows = _load_checkpoint(cfg, out)
        else:
            env_, rows = make_baseline_env(cfg), []
            model = make_model(cfg, env_)
        if out is not None and not resume:
            meta = dict(config=asdict(cfg), sb3=hyperparameters(model), **provenance())
            (out / "config.json").write_text(json.dumps(meta, indent=1))
        bar = tqdm(total=cfg.episodes + 1, initial=len(rows), desc=f"{algo} {env} seed {cfg.seed}",
                   disable=not progress)
        while len(rows) < cfg.episodes + 1:
            rows.append(_episode(model, env_, len(rows), cfg.horizon))
            if out is not None:
                _save_checkpoint(model, rows, out)
                write_metrics(rows, out)
            bar.update(1)
            bar.set_postfix(ret=f"{rows[-1]['return']:.0f}")
            if callback is not None: callback(rows)
        bar.close()
        return rows
    finally: torch.set_num_threads(old)


# %% [markdown]
# Two short episodes of each, in a folder; then the run is interrupted after one episode and resumed: the finished episode
# is kept, and the resumed run's rows equal the straight run's.

# %%
TINY = dict(episodes=2, max_steps=20, learning_starts=10)

def strip(rows): return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]

for algo in BASELINES:
    with tempfile.TemporaryDirectory() as tmp:
        rows = train_baseline("cartpole", algo, out=tmp, progress=False, **TINY)
        assert [r["episode"] for r in rows] == [0, 1, 2] and [r["transitions"] for r in rows] == [20, 40, 60]
        saved = read_metrics(tmp)
        assert [r["return"] for r in saved] == [r["return"] for r in rows] and math.isnan(saved[0]["ksd_kept"])
        meta = json.loads((Path(tmp) / "config.json").read_text())
        assert meta["config"]["algo"] == algo and meta["sb3"]["buffer_size"] == 60 and "commit" in meta
        with pytest.raises(ValueError, match="already holds a run"): train_baseline("cartpole", algo, out=tmp, progress=False, **TINY)
        part = Path(tmp) / "part"
        def stop(rows):
            if len(rows) == 1: raise KeyboardInterrupt    # the run is stopped after its first episode
        with pytest.raises(KeyboardInterrupt): train_baseline("cartpole", algo, out=part, progress=False, callback=stop, **TINY)
        assert len(read_metrics(part)) == 1 and (part / "checkpoint.pt").exists()
        resumed = train_baseline("cartpole", algo, out=part, resume=True, progress=False, **TINY)
        print(algo, [round(r["return"], 3) for r in rows], [round(r["return"], 3) for r in resumed])
        assert strip(resumed) == strip(rows)
