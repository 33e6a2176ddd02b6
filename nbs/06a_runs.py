# %% [markdown]
# # Runs on disk
#
# > One run of Algorithm 1 is a folder: `config.json` (the configuration, the commit and a hash of the code that ran), `metrics.csv` (one row per episode) and, while it is unfinished, `checkpoint.pt`. `train` makes, resumes and checks it; `read_metrics` reads it, in the columns every table and figure of the package uses.

# %%
#| default_exp runs

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import csv, hashlib, json, math, os, platform, subprocess, sys, time, warnings
from dataclasses import asdict
from pathlib import Path
import numpy as np
import torch
from tqdm import tqdm
from ksrl.agent import AgentConfig, PSRLAgent, default_config

# %%
import tempfile
import pytest
from ksrl.agent import ALGOS
torch.set_num_threads(1)  # small ops on a loaded 2-core machine collapse with 2 threads (03_envs, 05_planning)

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
# may grow) or `force` (start over). All checks happen before any work. On `resume` the checkpoint's rows are the
# truth: a short or garbled `metrics.csv` (a kill between the two writes of the last episode leaves one) is rewritten
# from them; a missing checkpoint is refused unless `metrics.csv` shows a finished run; a broken `config.json` or
# `checkpoint.pt` is named, with what `force` would delete. Every step's observation and reward are checked: NaN, inf
# or a state beyond $10^6$ stops the run naming the task, episode and step, and the last finished episode's checkpoint
# stays.
#
# **Provenance.** Besides the git commit, `config.json` records `code_hash` (a hash of the `ksrl/*.py` that ran) and
# `code_differs_from_head`: a run started from a tree whose `ksrl/` differs from its commit says so in `config.json` and
# prints a warning — such a run cannot be rerun from the commit it names. Runs meant to be kept are made from
# committed code.

# %%
#| export
METRICS = ["episode", "return", "dictionary_size", "ksd_kept", "ksd_dense", "post_var", "epistemic_to_noise",
           "model_error", "plan_s", "train_s", "thin_s", "wall_s", "transitions", "floor", "eps", "ksd_candidates",
           "noise_sd", "train_loss", "metric_s", "steps", "evaluations", "diverged"]
# `evaluations`: model rollouts (action sequences scored) per planning step, mean over the episode. `diverged`: the
# share of them whose predicted return was NaN or -inf (the sampled model's states overflowed along the rollout).
# Columns of runs written before these definitions: `ksd` (KSRL: the kept subset under the candidates' kernel and
# posterior, now `ksd_kept`; the other algorithms: a subsample of the dictionary under its own posterior, not
# comparable) and `posterior_var` (epistemic variance over Var(Δs) floored at 1e-12, which reads 1e10 and more for
# outputs that never move; equal to `post_var` on cart-pole and pendulum, where every output moves). `read_metrics`
# maps them (below).
OLD_METRICS = ["episode", "return", "dictionary_size", "ksd", "posterior_var", "model_error", "plan_s", "train_s",
               "thin_s", "wall_s", "transitions", "floor", "eps", "ksd_candidates", "noise_sd", "train_loss",
               "metric_s", "steps"]

def git_commit() -> str:
    "The package's git commit (with '+dirty' if the tree has changes), or 'unknown'."
    root = Path(__file__).resolve().parents[1] if "__file__" in globals() else Path.cwd()
    try:
        h = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                           timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True,
                               text=True, timeout=10).stdout.strip()
        return (h + ("+dirty" if dirty else "")) if h else "unknown"
    except (OSError, subprocess.SubprocessError): return "unknown"

def _package_dir() -> Path:
    import ksrl
    return Path(ksrl.__file__).resolve().parent

def code_hash() -> str:
    """sha256 (first 16 hex digits) of the package's modules `ksrl/*.py` as they are on disk: the code that runs,
    whatever git says."""
    h = hashlib.sha256()
    for f in sorted(_package_dir().glob("*.py")): h.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]

def code_differs_from_head() -> bool | None:
    """Whether `ksrl/` differs from the git HEAD it sits in (changed, added or removed files); None outside a git
    checkout."""
    pkg = _package_dir()
    try:
        r = subprocess.run(["git", "status", "--porcelain", "--", "."], cwd=pkg, capture_output=True, text=True,
                           timeout=10)
        return bool(r.stdout.strip()) if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError): return None

def provenance() -> dict:
    "What a run records about the code and machine that made it."
    return dict(commit=git_commit(), code_hash=code_hash(), code_differs_from_head=code_differs_from_head(),
                python=platform.python_version(), torch=torch.__version__, machine=platform.machine(),
                written=time.strftime("%Y-%m-%d %H:%M:%S"))

_FORCE = "`force` (--force) starts the run over, deleting its checkpoint.pt, metrics.csv and config.json"

def read_config(run_dir) -> dict:
    """A run folder's config.json as a dict with its `config`; a clear error naming the file when it is missing or
    broken."""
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
    except Exception as e:
        raise ValueError(f"{str(f)!r} is broken ({type(e).__name__}: {str(e)[:200]}); {_FORCE}") from None
    if not isinstance(d, dict): raise ValueError(f"{str(f)!r} is broken: not a checkpoint dict; {_FORCE}")
    return d

def _atomic_write(path: Path, write):
    tmp = path.with_name(path.name + ".tmp")
    write(tmp)
    os.replace(tmp, path)

def _with_new_fields(d: dict, base: dict) -> dict:
    "`d` with the fields it lacks (settings added after it was saved) taken from `base`, the dataclass defaults."
    return {k: (_with_new_fields(d[k], v) if isinstance(v, dict) and isinstance(d.get(k), dict) else d.get(k, v))
            for k, v in base.items()} | \
           {k: v for k, v in d.items() if k not in base}

def _dotted(d: dict, prefix: str = "") -> dict:
    "{'thin': {'alpha': 0}} -> {'thin.alpha': 0}."
    out = {}
    for k, v in d.items():
        if isinstance(v, dict): out.update(_dotted(v, f"{prefix}{k}."))
        else: out[f"{prefix}{k}"] = v
    return out

def config_differences(saved: dict, current: dict, defaults: dict | None = None) -> list[str]:
    """Dotted keys whose values differ between a saved configuration and the current one (`episodes` left out: it may
    grow). With `defaults`, a setting the saved one lacks (added after it was written) takes its default, and every
    key is compared; without, only keys named in both. Used by `train` on resume and by `ksrl sweep` before it starts
    a job."""
    plain = lambda d: json.loads(json.dumps(d))
    s, c = plain(saved), plain(current)
    if defaults is not None: s = _with_new_fields(s, plain(defaults))
    a, b = _dotted(s), _dotted(c)
    keys = (a.keys() | b.keys()) if defaults is not None else (a.keys() & b.keys())
    missing = object()
    return sorted(k for k in keys if k != "episodes" and a.get(k, missing) != b.get(k, missing))

def prepare_run_dir(cfg: AgentConfig, out, resume: bool = False, force: bool = False) -> Path | None:
    "Check the run folder before any work; returns it (None when `out` is None). Raises ValueError with the reason."
    if resume and force: raise ValueError("give `resume` or `force`, not both")
    if out is None:
        if resume: raise ValueError("`resume` needs an `out` folder")
        return None
    if not isinstance(out, (str, os.PathLike)) or str(out) == "":
        raise ValueError(f"`out` must be a folder path, got {out!r}")
    out = Path(out)
    if out.exists() and not out.is_dir(): raise ValueError(f"`out` {str(out)!r} exists and is not a folder")
    cfg_file = out / "config.json"
    if resume:
        if not cfg_file.exists(): raise ValueError(f"cannot resume: {str(out)!r} holds no run (no config.json)")
        saved = read_config(out)["config"]
        diff = config_differences(saved, asdict(cfg), defaults=asdict(AgentConfig()))
        if diff:
            raise ValueError(f"cannot resume {str(out)!r}: it was made with another config (differs in {diff}); "
                             "use a new `out` or `force`")
        return out
    if out.exists() and any(out.iterdir()) and not force:
        raise ValueError(f"`out` {str(out)!r} already holds files: "
                         "pass `resume` to continue the run or `force` to start over")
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
    # the rows' own columns, in METRICS order: a column added later is not invented; a run resumed by newer code
    # has it from the episode on where it was recorded (empty before: not recorded, read as NaN)
    have = list(dict.fromkeys(k for r in rows for k in r)) if rows else METRICS
    fields = ([k for k in METRICS if k in have] + [k for k in have if k not in METRICS]
              if "ksd_kept" in have or not rows else OLD_METRICS)
    w = csv.DictWriter(buf, fieldnames=fields, restval="", lineterminator="\r\n")
    w.writeheader()
    w.writerows(rows)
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
        raise ValueError(f"{str(out / 'checkpoint.pt')!r} does not fit this run's config "
                         f"({type(e).__name__}: {str(e)[:200]}); {_FORCE}") from None

def load_agent(run_dir) -> PSRLAgent:
    "The agent of a run folder as its checkpoint left it."
    run_dir = Path(run_dir)
    meta = read_config(run_dir)["config"]
    cfg = default_config(meta["env"], meta["algo"], **{k: v for k, v in meta.items() if k not in ("env", "algo")})
    agent = PSRLAgent(cfg)
    _load_agent_state(agent, run_dir)
    return agent

def train(env: str = "cartpole", algo: str = "ksrl", episodes: int | None = None, seed: int = 0,
          oracle_reward: bool = True, out=None, resume: bool = False, force: bool = False, progress: bool = True,
          **overrides) -> list[dict]:
    """Train `algo` on `env` for `episodes` planned episodes (after one random); per-episode metrics rows.
    See `AgentConfig`."""
    kw = dict(seed=seed, oracle_reward=oracle_reward, **overrides)
    if episodes is not None: kw["episodes"] = episodes
    cfg = default_config(env, algo, **kw)
    out = prepare_run_dir(cfg, out, resume, force)
    old_threads = torch.get_num_threads()
    torch.set_num_threads(cfg.threads)
    try:
        agent = PSRLAgent(cfg)
        if out is not None:
            if resume and (out / "checkpoint.pt").exists():
                _load_agent_state(agent, out)
                if agent.rows and "ksd_kept" not in agent.rows[0] and agent.episode < cfg.episodes:
                    raise ValueError(f"cannot resume {str(out)!r}: its rows use the old metric definitions "
                                     f"(`OLD_METRICS`); continuing would mix two definitions in one file. "
                                     f"Start a new run folder")
                # the checkpoint's rows are the truth: a short or garbled csv is repaired
                if write_metrics(agent.rows, out) and progress:
                    print(f"repaired {out / 'metrics.csv'} from the checkpoint ({len(agent.rows)} episodes)",
                          file=sys.stderr)
            elif resume:
                try: done = read_metrics(out) if (out / "metrics.csv").exists() else []
                except Exception as e:
                    raise ValueError(f"cannot resume {str(out)!r}: checkpoint.pt is missing "
                                     f"and metrics.csv is unreadable ({e}); {_FORCE}") from None
                if (done and len(done) >= cfg.episodes + 1
                        and [int(r["episode"]) for r in done] == list(range(len(done)))):
                    return done[:cfg.episodes + 1]  # a finished run whose checkpoint was removed: nothing to do
                if done:
                    raise ValueError(f"cannot resume {str(out)!r}: checkpoint.pt is missing "
                                     f"while metrics.csv holds {len(done)} episodes (of {cfg.episodes + 1}); {_FORCE}")
            now = provenance()
            if now["code_differs_from_head"]:
                msg = (f"WARNING: ksrl/ differs from git HEAD {now['commit']}: run {str(out)!r} is made by "
                       f"uncommitted code (code hash {now['code_hash']}, recorded in config.json); "
                       f"commit first for runs others can rerun")
                warnings.warn(msg, stacklevel=2)
                print(msg, file=sys.stderr, flush=True)
            if not resume: meta = dict(config=asdict(cfg), **now)
            elif agent.episode < cfg.episodes:
                # the run's first commit stays; each resume that has work left is recorded
                meta = {**read_config(out), "config": asdict(cfg)}   # `episodes` may have grown
                meta.setdefault("resumed", []).append(dict(from_episode=agent.episode + 1, **now))
            else: meta = None                    # a finished run: its config.json is left as it is
            if meta is not None: _atomic_write(out / "config.json", lambda p: p.write_text(json.dumps(meta, indent=1)))
        bar = tqdm(total=cfg.episodes + 1, initial=agent.episode + 1, desc=f"{cfg.algo} {cfg.env} seed {cfg.seed}",
                   disable=not progress)
        while agent.episode < cfg.episodes:
            steps = tqdm(total=agent.H, desc=f"episode {agent.episode + 1} steps", leave=False, disable=not progress)
            row = agent.run_episode(steps.update)
            steps.close()
            if out is not None: save_run(agent, out)
            bar.update(1)
            bar.set_postfix(ret=f"{row['return']:.0f}", size=row["dictionary_size"])
        bar.close()
        return agent.rows
    finally: torch.set_num_threads(old_threads)

def read_metrics(path) -> list[dict]:
    """Rows of a run's metrics.csv (`path`: the file or its folder), numbers parsed. Runs written with the old columns
    (`OLD_METRICS`) get the new ones where they mean the same: `ksd_kept` from KSRL's `ksd`, `post_var` from
    `posterior_var` on cart-pole and pendulum (no constant outputs there); otherwise NaN (`ksd_dense` needs the run's
    models)."""
    p = Path(path)
    p = p / "metrics.csv" if p.is_dir() else p
    def num(v, i, k):
        try: return float(v) if v not in ("", None) else math.nan
        except (TypeError, ValueError):
            raise ValueError(f"{str(p)!r}: row {i + 1}, column {k!r} holds {v!r}, not a number") from None
    try:
        with open(p, newline="") as f:
            rows = [{k: num(v, i, k) for k, v in r.items()} for i, r in enumerate(csv.DictReader(f))]
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"{str(p)!r} is unreadable ({type(e).__name__}: {e})") from None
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
    """Mean return over the planned episodes (1..K): the per-episode regret the theory bounds, up to the optimum's
    return."""
    return float(np.mean([r["return"] for r in rows[1:]])) if len(rows) > 1 else math.nan

def first_at(rows, threshold: float) -> float:
    "The first planned episode whose return reaches `threshold` (NaN if none)."
    hit = [int(r["episode"]) for r in rows[1:] if r["return"] >= threshold]
    return float(hit[0]) if hit else math.nan

def paired_difference(a, b, level: float = 0.95) -> dict:
    """Mean of the paired differences a_i - b_i (runs that share a seed: the same env seeds and random first episode)
    with its Student-t `level` interval."""
    from scipy import stats
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if d.ndim != 1 or len(d) < 2:
        raise ValueError(f"`a` and `b` must be two equal-length lists of at least 2 values, got {len(d)}")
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
tiny = dict(max_steps=25, cem=dict(popsize=30, elites=5, horizon=8, iterations=2),
            model=dict(hidden=32, epochs=2, min_steps=20),
            reward_model=dict(hidden=32, epochs=2, min_steps=20), thin=dict(floor_c=0.05))
TIMING = {"plan_s", "train_s", "thin_s", "wall_s", "metric_s"}
def same_rows(a, b):  # NaN == NaN here
    return (json.dumps([{k: v for k, v in r.items() if k not in TIMING} for r in a])
            == json.dumps([{k: v for k, v in r.items() if k not in TIMING} for r in b]))

with tempfile.TemporaryDirectory() as tmp:
    for algo in ALGOS:
        rows = train("cartpole", algo, episodes=3, out=f"{tmp}/{algo}", progress=False, **tiny)
        assert [r["episode"] for r in rows] == [0, 1, 2, 3] and len(read_metrics(f"{tmp}/{algo}")) == 4
        sizes = [r["dictionary_size"] for r in rows]
        if algo == "mpc-psrl": assert sizes == [25, 50, 75, 100]
        else:
            assert (all(min(r["floor"], r["transitions"]) <= r["dictionary_size"] <= r["transitions"] for r in rows)
                    and sizes[-1] < 100)
    straight = read_metrics(f"{tmp}/ksrl")
    train("cartpole", "ksrl", episodes=1, out=f"{tmp}/resumed", progress=False, **tiny)
    rows = train("cartpole", "ksrl", episodes=3, out=f"{tmp}/resumed", resume=True, progress=False, **tiny)
    assert same_rows(read_metrics(f"{tmp}/resumed"), straight) and len(rows) == 4
    print("resumed run = straight run:", same_rows(read_metrics(f"{tmp}/resumed"), straight))
    with pytest.raises(ValueError, match="already holds files"):
        train("cartpole", "ksrl", episodes=3, out=f"{tmp}/ksrl", progress=False, **tiny)
    with pytest.raises(ValueError, match="another config"):
        train("cartpole", "ksrl", episodes=3, out=f"{tmp}/ksrl", resume=True, progress=False, **{**tiny, "seed": 1})
    before = (Path(tmp) / "ksrl" / "metrics.csv").read_text()
    with pytest.raises(TypeError):
        train("cartpole", "ksrl", episodes=3, out=f"{tmp}/ksrl", resume=True, progress=False,
              **{**tiny, "thin": dict(alpha="x")})
    assert (Path(tmp) / "ksrl" / "metrics.csv").read_text() == before     # nothing written is lost
    rows = train("cartpole", "ksrl", episodes=2, oracle_reward=False, out=f"{tmp}/learned", progress=False, **tiny)
    assert len(rows) == 3
    for env in ["pendulum", "reacher", "pusher"]:
        for algo in ["mpc-psrl", "ksrl"]:
            rows = train(env, algo, episodes=1, progress=False, **{**tiny, "max_steps": 10})
            assert len(rows) == 2 and all(math.isfinite(r["return"]) for r in rows)

# %% [markdown]
#

# %% [markdown]
# ## Summary
#
# * A run is a folder: `config.json` (the whole configuration, the commit, a hash of the `ksrl/*.py` that ran and whether
#   it differed from the commit), `metrics.csv` (one row per finished episode, the columns `METRICS`) and, while the run
#   is unfinished, `checkpoint.pt` (every array, network, optimiser and RNG state).
# * The checkpoint is written first, atomically, then the csv from the checkpoint's rows: an interruption loses at most
#   the episode in flight, and `train(..., resume=True)` gives the same rows as a run that never stopped.
# * Every check happens before any work: an existing folder needs `resume` or `force`, a resumed config must match, and
#   broken files are named with what `force` would delete.
# * `read_metrics` reads every run in the same columns (old runs mapped); `mean_return`, `first_at` and
#   `paired_difference` are the scores the reports use.
#
# ## Exercises
#
# 1. A run planned for 3 episodes is killed after its checkpoint of episode 2 is written but before `metrics.csv` is
#    rewritten. How many rows does `metrics.csv` hold, and how many after `resume`? (Checked below.)
# 2. Two runs of cart-pole, one MPC-PSRL and one KSRL, seed 7, tiny budgets, one planned episode. Which of their metrics
#    rows' entries must agree, and why? (Checked below on the episode-0 row.)

# %%
#| hide
# Exercise 1: the csv holds the rows of the last rewrite (episodes 0-1: 2 rows); resume rewrites it from the checkpoint
# (0-2: 3 rows) and runs episode 3 (4 rows)
with tempfile.TemporaryDirectory() as tmp:
    train("cartpole", "ksrl", episodes=2, out=tmp, progress=False, **tiny)
    full = (Path(tmp) / "metrics.csv").read_text()
    (Path(tmp) / "metrics.csv").write_text("".join(full.splitlines(True)[:3]))    # header + episodes 0-1
    assert len(read_metrics(tmp)) == 2
    rows = train("cartpole", "ksrl", episodes=3, out=tmp, resume=True, progress=False, **tiny)
    assert len(rows) == 4 and (Path(tmp) / "metrics.csv").read_text().startswith(full)
# Exercise 2: episode 0 is random actions from the run's own seed: the same return, transitions and steps for both
ra = train("cartpole", "mpc-psrl", episodes=1, seed=7, progress=False, **tiny)
rb = train("cartpole", "ksrl", episodes=1, seed=7, progress=False, **tiny)
assert ((ra[0]["return"], ra[0]["transitions"], ra[0]["steps"])
        == (rb[0]["return"], rb[0]["transitions"], rb[0]["steps"]))
