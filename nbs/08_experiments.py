# %% [markdown]
# # Experiments as data
#
# > An experiment is a TOML file: a grid of tasks × algorithms × reward modes × seeds × settings and a root folder. `ksrl sweep SPEC` expands it into run folders, skips finished runs, resumes unfinished ones and runs the rest on Ray; results are aggregated with rliable's interquartile mean and stratified-bootstrap intervals.

# %%
#| default_exp experiments

# %%
#| export
from __future__ import annotations
import contextlib, dataclasses, json, math, numbers, os, re, string, sys, time, tomllib, traceback, warnings
from dataclasses import dataclass, field, asdict
from pathlib import Path
import numpy as np
from tqdm import tqdm
from ksrl.agent import ALGOS, default_config, nest
from ksrl.runs import config_differences, read_metrics
from ksrl.envs import ENVS

# %%
import socket, tempfile, textwrap
import pytest, torch
from ksrl.core import stein_thin, thin_kernel_matrix
from ksrl.stein import IMQ, stein_kernel_matrix


# %% [markdown]
# ## Why a spec
#
# A run is defined by its task, its algorithm, whether the reward is known (the *oracle* reward) or *learned*, its seed, and the
# settings that differ from the defaults (the `--set` keys of `ksrl train`). A shell script that loops over flags defines the
# same runs, but it cannot be checked before it starts, diffed as data, or scaled out. A spec names the grid; this module
# expands it into jobs, one run folder each, checks every job's configuration before any job starts, and runs the jobs.
#
# The format, in full:
#
# ```toml
# name = "example"                 # optional: a label for reports
# description = "what and why"     # optional
# root = "results/example"         # run folders live under it (relative: to the folder `ksrl sweep` runs in)
#
# [set]                            # optional: settings of every job (nested tables or dotted keys)
# cem = {popsize = 100, elites = 10, horizon = 20, iterations = 3}
#
# [[grid]]                         # one or more blocks; each expands to the product of its lists
# tasks = ["cartpole", "pendulum"] # ksrl/ tasks: cartpole, pendulum, reacher, pusher
# algos = ["mpc-psrl", "ksrl"]     # agent algorithms, or the baselines sac, ddpg
# rewards = ["oracle", "learned"]  # optional, default ["oracle"]
# seeds = [0, 1, 2]
# episodes = 15                    # optional: planned episodes (default: the paper's per task)
# folder = "{task}{learned}/{name}/s{seed}"   # optional; this is the default layout
# set = {"thin.floor_c" = 0.5}     # optional: settings of this block's jobs
# together = true                  # optional: the block's jobs run side by side (see "Side by side" below)
#
# [[grid.variants]]                # optional, instead of `algos`: named variants of an algorithm
# name = "ksrl-conditional"
# algo = "ksrl"
# set = {thin = {score = "conditional"}}
# ```
#
# Settings merge key by key: the spec's `[set]`, then the block's `set`, then the variant's. The folder template knows
# `{task}`, `{algo}`, `{name}` (the variant's name, or the algorithm's), `{seed}`, `{reward}` (`oracle` or `learned`) and
# `{learned}` (`-learned` for the learned reward, empty otherwise). `episodes`, `seed`, the task, the algorithm and the
# reward mode have their own keys and are refused inside `set`.

# %% [markdown]
# ## Parsing, with the line of every entry
#
# `tomllib` gives values without positions, so an error names its line by finding the entry in the file's text: the block's
# `[[grid]]` header, the variant's `[[grid.variants]]` header inside it, then the key.

# %%
#| export
class SpecError(ValueError):
    "A spec that cannot be run: the message names the file, the line and the entry."

REWARDS = ("oracle", "learned")
BASELINE_ALGOS = ("sac", "ddpg")
SPEC_KEYS = {"name", "description", "root", "set", "grid"}
GRID_KEYS = {"tasks", "algos", "variants", "rewards", "seeds", "episodes", "set", "folder", "together"}
VARIANT_KEYS = {"name", "algo", "set"}
OWN_KEYS = {"env": "tasks", "algo": "algos", "seed": "seeds", "oracle_reward": "rewards", "episodes": "episodes"}
DEFAULT_FOLDER = "{task}{learned}/{name}/s{seed}"
FOLDER_FIELDS = {"task", "algo", "name", "seed", "reward", "learned"}

def flatten(d: dict, prefix: str = "") -> dict:
    "{'thin': {'alpha': 0}} -> {'thin.alpha': 0} (dotted keys kept as they are)."
    out = {}
    for k, v in d.items():
        if isinstance(v, dict): out.update(flatten(v, f"{prefix}{k}."))
        else: out[f"{prefix}{k}"] = v
    return out


# %%
assert flatten({"thin": {"alpha": 0, "score": "joint"}, "cem.popsize": 5, "seed": 1}) == \
       {"thin.alpha": 0, "thin.score": "joint", "cem.popsize": 5, "seed": 1}
assert nest(flatten({"thin": {"alpha": 0}, "model.hidden": 3})) == {"thin": {"alpha": 0}, "model": {"hidden": 3}}

# %%
#| export
_GRID_HEAD = re.compile(r"^\s*\[\[\s*grid\s*\]\]")
_VARIANT_HEAD = re.compile(r"^\s*\[\[\s*grid\s*\.\s*variants\s*\]\]")

def _block_range(lines, heads, i, end):
    "Line indices [start, stop) of the i-th header among `heads` (positions), stopping at the next one or `end`."
    start = heads[i]
    stop = heads[i + 1] if i + 1 < len(heads) else end
    return start, stop

def find_line(text: str, block: int | None = None, variant: int | None = None, key: str | None = None) -> int | None:
    "1-based line of `key` in grid block `block` (None: the top level), variant `variant`; None if it is not there."
    lines = text.splitlines()
    grids = [i for i, l in enumerate(lines) if _GRID_HEAD.match(l)]
    if block is None: start, stop = 0, (grids[0] if grids else len(lines))
    else: start, stop = _block_range(lines, grids, block, len(lines))
    if variant is not None:
        heads = [i for i in range(start, stop) if _VARIANT_HEAD.match(lines[i])]
        if variant < len(heads): start, stop = _block_range(lines, heads, variant, stop)
    if key is None: return start + 1
    last = re.escape(key.split(".")[-1])
    for name in (re.escape(key), last):
        pat = rf'(^|[\s{{,."]){name}"?\s*='
        for i in range(start, stop):
            if re.search(pat, lines[i].split("#")[0]): return i + 1
    return None

def entry_line(text: str, block: int | None = None, variant: int | None = None, key: str | None = None) -> int:
    "The line of `key` (`find_line`), or of its block's header when the key is not written there."
    return find_line(text, block, variant, key) or find_line(text, block, variant)


# %%
_demo = textwrap.dedent("""\
    root = "r"
    [set]
    cem = {popsize = 10}
    [[grid]]
    tasks = ["cartpole"]
    seeds = [0]
    [[grid]]
    tasks = ["pendulum"]
    [[grid.variants]]
    name = "a"
    algo = "ksrl"
    [[grid.variants]]
    name = "b"
    set = {"thin.floor_c" = 2}
    """)
assert entry_line(_demo, None, None, "cem.popsize") == 3
assert entry_line(_demo, 0, None, "seeds") == 6 and entry_line(_demo, 1, None, "tasks") == 8
assert entry_line(_demo, 1, 1, "thin.floor_c") == 14 and entry_line(_demo, 1, 1, "algo") == 12  # not found: the variant's header
assert entry_line(_demo, 1, 0, "algo") == 11


# %% [markdown]
# ## Jobs
#
# A job is one run folder and the arguments of the run that belongs in it. `job_config` builds the run's configuration the
# way the run itself will (the agent's `default_config`, or the baselines' `baseline_config`), so every unknown setting and
# every value of the wrong type is found before anything runs.

# %%
#| export
@dataclass(frozen=True)
class Job:
    """One run: its folder, task, algorithm, variant name, reward
    mode, seed, planned episodes and settings (dotted keys)."""
    folder: Path
    task: str
    algo: str
    name: str
    reward: str = "oracle"
    seed: int = 0
    episodes: int | None = None
    settings: dict = field(default_factory=dict)
    where: str = ""          # "spec.toml:12": where the job was defined
    together: int | None = None   # the grid block's index when its jobs run side by side (`together = true`)

    def kwargs(self) -> dict:
        "The keyword arguments of `train` (or `train_baseline`) for this job, without its folder."
        kw = dict(env=self.task, algo=self.algo, seed=self.seed, oracle_reward=self.reward == "oracle")
        kw.update(nest(self.settings))
        if self.episodes is not None: kw["episodes"] = self.episodes
        return kw

def is_baseline(algo: str) -> bool: return algo in BASELINE_ALGOS

def job_config(job: Job):
    """The run's configuration (AgentConfig or BaselineConfig):
    ValueError/TypeError for an unknown setting or a wrong type."""
    kw = job.kwargs()
    if is_baseline(job.algo):
        from ksrl.baselines import baseline_config
        if not kw.pop("oracle_reward"):
            raise ValueError(f"`rewards`: {job.algo} learns from the env's reward; give 'oracle' only")
        return baseline_config(kw.pop("env"), kw.pop("algo"), **kw)
    return default_config(kw.pop("env"), kw.pop("algo"), **kw)


# %%
j = Job(Path("r/cartpole/ksrl/s0"), "cartpole", "ksrl", "ksrl", seed=3, settings={"thin.floor_c": 0.5})
assert j.kwargs() == dict(env="cartpole", algo="ksrl", seed=3, oracle_reward=True, thin={"floor_c": 0.5})
assert job_config(j).thin.floor_c == 0.5 and job_config(j).seed == 3
with pytest.raises(ValueError, match="flor_c"): job_config(dataclasses.replace(j, settings={"thin.flor_c": 1}))
with pytest.raises(TypeError, match="popsize"): job_config(dataclasses.replace(j, settings={"cem.popsize": "big"}))


# %% [markdown]
# Expanding a spec: every block is the product of its tasks, variants, reward modes and seeds. Each list is checked for
# its type and its names (an unknown task or algorithm is named with its line), then each job's configuration is built.
# Two jobs that would share one folder are refused.

# %%
#| export
def _fail(path, text, msg, block=None, variant=None, key=None):
    raise SpecError(f"{path}:{entry_line(text, block, variant, key)}: {msg}")

def _names(value, allowed, what, fail):
    "A list of names from `allowed` (a bare string is a list of one)."
    if isinstance(value, str): value = [value]
    if not isinstance(value, list) or not value or not all(isinstance(v, str) for v in value):
        fail(f"`{what}` must be a non-empty list of names, got {value!r}")
    for v in value:
        if v not in allowed: fail(f"`{what}`: unknown {what[:-1]} {v!r}; known: {', '.join(allowed)}")
    return value

def _seeds(value, fail):
    if isinstance(value, numbers.Integral) and not isinstance(value, bool): value = [value]
    is_seed = lambda s: isinstance(s, int) and not isinstance(s, bool) and s >= 0
    ok = isinstance(value, list) and value and all(is_seed(s) for s in value)
    if not ok: fail(f"`seeds` must be a non-empty list of integers >= 0, got {value!r}")
    if len(set(value)) < len(value): fail(f"`seeds` lists a seed twice: {value!r}")
    return value

def _settings(value, what, fail):
    "A settings table as dotted keys; a key with its own grid entry is refused."
    if not isinstance(value, dict): fail(f"`{what}` must be a table of settings, got {value!r}")
    flat = flatten(value)
    for k in flat:
        if k in OWN_KEYS: fail(f"`{what}`: `{k}` has its own entry, use `{OWN_KEYS[k]}`", key=k)
    return flat


# %%
#| export
def _variants(g, i, path, text):
    "The block's (name, algo, settings, variant index) from `algos` or `variants`."
    fail = lambda msg, key=None, v=None: _fail(path, text, f"grid block {i + 1}: {msg}", i, v, key)
    if ("algos" in g) == ("variants" in g): fail("give `algos` or `variants` (one of them)")
    known = ALGOS + BASELINE_ALGOS
    if "algos" in g:
        return [(a, a, {}, None) for a in _names(g["algos"], known, "algos", lambda m: fail(m, "algos"))]
    if not isinstance(g["variants"], list) or not g["variants"]:
        fail("`variants` must be a list of tables", "variants")
    out = []
    for j, v in enumerate(g["variants"]):
        vfail = lambda msg, key=None: fail(f"variant {j + 1}: {msg}", key, j)
        if not isinstance(v, dict): vfail(f"must be a table, got {v!r}")
        for k in v:
            if k not in VARIANT_KEYS:
                vfail(f"unknown entry `{k}`; known: {', '.join(sorted(VARIANT_KEYS))}", k)
        if not isinstance(v.get("name"), str) or not v["name"].strip():
            vfail("needs a `name` (a non-empty string)", "name")
        algo = _names(v.get("algo", ""), known, "algos", lambda m: vfail(m.replace("`algos`", "`algo`"), "algo"))[0]
        out.append((v["name"], algo, _settings(v.get("set", {}), "set", lambda m, key=None: vfail(m, key)), j))
    if len({n for n, *_ in out}) < len(out): fail("two variants share a `name`", "variants")
    return out

def _folder(template, fail):
    if not isinstance(template, str) or not template.strip():
        fail(f"`folder` must be a path template, got {template!r}")
    fields = {f for _, f, _, _ in string.Formatter().parse(template) if f is not None}
    if fields - FOLDER_FIELDS:
        fail(f"`folder` uses unknown fields {sorted(fields - FOLDER_FIELDS)}; "
             f"known: {', '.join(sorted(FOLDER_FIELDS))}")
    if "seed" not in fields: fail("`folder` must contain {seed}: every seed needs its own folder")
    return template


# %%
#| export
def _block_jobs(g, i, root, top, path, text):
    "The jobs of grid block i, each configuration built (the first error is raised with its line)."
    fail = lambda msg, key=None: _fail(path, text, f"grid block {i + 1}: {msg}", i, None, key)
    if not isinstance(g, dict): fail(f"must be a table, got {g!r}")
    for k in g:
        if k not in GRID_KEYS: fail(f"unknown entry `{k}`; known: {', '.join(sorted(GRID_KEYS))}", k)
    tasks = _names(g.get("tasks"), tuple(ENVS), "tasks", lambda m: fail(m, "tasks"))
    rewards = _names(g.get("rewards", ["oracle"]), REWARDS, "rewards", lambda m: fail(m, "rewards"))
    seeds = _seeds(g.get("seeds"), lambda m: fail(m, "seeds"))
    episodes = g.get("episodes")
    if episodes is not None and not (isinstance(episodes, int) and not isinstance(episodes, bool) and episodes >= 1):
        fail(f"`episodes` must be a positive integer, got {episodes!r}", "episodes")
    template = _folder(g.get("folder", DEFAULT_FOLDER), lambda m: fail(m, "folder"))
    block_set = _settings(g.get("set", {}), "set", fail)
    together = g.get("together", False)
    if not isinstance(together, bool): fail(f"`together` must be true or false, got {together!r}", "together")
    jobs = []
    for name, algo, vset, j in _variants(g, i, path, text):
        for task in tasks:
            for reward in rewards:
                for seed in seeds:
                    names = dict(task=task, algo=algo, name=name, seed=seed, reward=reward,
                                 learned="-learned" if reward == "learned" else "")
                    job = Job(root / template.format(**names), task, algo, name, reward, seed, episodes,
                              {**top, **block_set, **vset}, f"{path}:{entry_line(text, i, j)}",
                              i if together else None)
                    _check_job(job, i, j, path, text)
                    jobs.append(job)
    return jobs

def _check_job(job, i, j, path, text):
    "Build the job's configuration; an error names the setting's line (variant, then block, then top level)."
    try: job_config(job)
    except (ValueError, TypeError) as e:
        keys = re.findall(r"`([^`]+)`", str(e))
        hits = [k for name in keys for k in job.settings if k == name or name.split(".")[-1] in k.split(".")]
        key = hits[0] if hits else ("rewards" if "rewards" in keys else None)
        places = ([(i, j)] if j is not None else []) + [(i, None), (None, None)]
        line = next((n for b, v in places if key and (n := find_line(text, b, v, key))), entry_line(text, i, j))
        where = f"grid block {i + 1}" + (f", variant {j + 1}" if j is not None else "")
        raise SpecError(f"{path}:{line}: {where}, "
                        f"job {job.task}/{job.name}/{job.reward}/seed {job.seed}: {e}") from None


# %%
#| export
def load_spec(path, root=None, base=None) -> tuple[dict, list[Job]]:
    """Read and expand the spec at `path`: (its top-level table, its jobs). `root`
    overrides the spec's; relative roots join `base` (default: the working folder)."""
    path = Path(path)
    try: text = path.read_text()
    except OSError as e: raise SpecError(f"cannot read spec {str(path)!r}: {e}") from None
    try: spec = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e: raise SpecError(f"{path}: not valid TOML: {e}") from None
    for k in spec:
        if k not in SPEC_KEYS:
            _fail(path, text, f"unknown top-level entry `{k}`; known: {', '.join(sorted(SPEC_KEYS))}", key=k)
    root = spec.get("root") if root is None else root
    if not isinstance(root, (str, os.PathLike)) or not str(root).strip():
        _fail(path, text, f"`root` must be a folder path, got {root!r}", key="root")
    root = Path(base or Path.cwd()) / root
    top = _settings(spec.get("set", {}), "set", lambda m, key=None: _fail(path, text, m, key=key or "set"))
    grids = spec.get("grid")
    if not isinstance(grids, list) or not grids: _fail(path, text, "a spec needs at least one [[grid]] block")
    jobs = [job for i, g in enumerate(grids) for job in _block_jobs(g, i, root, top, path, text)]
    seen = {}
    for job in jobs:
        if job.folder in seen:
            raise SpecError(f"{job.where}: job folder {str(job.folder)!r} "
                            f"is also the folder of the job at {seen[job.folder]}")
        seen[job.folder] = job.where
    return spec, jobs


# %% [markdown]
# A two-block spec: the default layout, variants with their own settings, and the errors it can make, each naming its line.

# %%
def write_spec(text, folder=None):
    p = Path(folder or tempfile.mkdtemp()) / "spec.toml"
    p.write_text(textwrap.dedent(text))
    return p

_ok = write_spec("""\
    root = "runs"
    [set]
    cem = {popsize = 20, elites = 4, horizon = 5, iterations = 2}
    [[grid]]
    tasks = ["cartpole"]
    algos = ["mpc-psrl", "ksrl"]
    rewards = ["oracle", "learned"]
    seeds = [0, 1]
    [[grid]]
    tasks = "pendulum"
    seeds = [0]
    episodes = 3
    folder = "pend/{name}/s{seed}"
    [[grid.variants]]
    name = "ksrl-c0.5"
    algo = "ksrl"
    set = {"thin.floor_c" = 0.5}
    """)
spec, jobs = load_spec(_ok, base="/tmp/x")
assert len(jobs) == 2 * 2 * 2 + 1
assert jobs[0].folder == Path("/tmp/x/runs/cartpole/mpc-psrl/s0") and jobs[3].folder == Path("/tmp/x/runs/cartpole-learned/mpc-psrl/s1")
assert jobs[-1].folder == Path("/tmp/x/runs/pend/ksrl-c0.5/s0") and jobs[-1].episodes == 3
assert job_config(jobs[-1]).thin.floor_c == 0.5 and job_config(jobs[-1]).cem.popsize == 20 and not job_config(jobs[3]).oracle_reward
assert load_spec(_ok, root="elsewhere", base="/b")[1][0].folder == Path("/b/elsewhere/cartpole/mpc-psrl/s0")


# %%
def spec_error(text):
    with pytest.raises(SpecError) as e: load_spec(write_spec(text))
    return str(e.value).split("spec.toml")[1]

_base = 'root = "r"\n[[grid]]\ntasks = ["cartpole"]\nalgos = ["ksrl"]\nseeds = [0]\n'
assert spec_error(_base.replace('"cartpole"', '"cartpol"')).startswith(":3: grid block 1: `tasks`: unknown task 'cartpol'")
assert spec_error(_base.replace('"ksrl"', '"sax"')).startswith(":4: grid block 1: `algos`: unknown algo 'sax'")
assert spec_error(_base + 'set = {"thin.flor_c" = 1}\n').startswith(":6:")
assert "unknown setting `flor_c`" in spec_error(_base + 'set = {"thin.flor_c" = 1}\n')
assert spec_error(_base + "[grid.set]\ncem.popsize = 'big'\n").startswith(":7:")      # a wrong type, its line
assert spec_error(_base + "set = {seed = 3}\n").startswith(":6: grid block 1: `set`: `seed` has its own entry, use `seeds`")
assert spec_error(_base.replace("[0]", "[0, -1]")).startswith(":5: grid block 1: `seeds` must be")
assert spec_error(_base + "folder = '{task}/x'\n").startswith(":6: grid block 1: `folder` must contain {seed}")
assert spec_error(_base + "folder = 'x/s{seed}'\n[[grid]]\ntasks = 'cartpole'\nalgos = 'random'\nseeds = 0\nfolder = 'x/s{seed}'\n"
                  ).startswith(":7: job folder")                                        # two jobs, one folder
assert spec_error(_base + "colour = 1\n").startswith(":6: grid block 1: unknown entry `colour`")
assert spec_error('root = "r"\n').startswith(":1: a spec needs at least one [[grid]]")
assert "not valid TOML" in spec_error('root = "r\n')
assert spec_error(_base + "[[grid.variants]]\nname = 'v'\nalgo = 'ksrl'\n").startswith(":2: grid block 1: give `algos` or `variants`")
_variant = _base.replace('algos = ["ksrl"]\n', "") + "[[grid.variants]]\nname = 'v'\nalgo = 'ksrl'\nset = {thin = {score = 'sideways'}}\n"
assert spec_error(_variant).startswith(":8: grid block 1, variant 1, job cartpole/v/oracle/seed 0: `score` must be one of")
assert spec_error(_base + "together = 'yes'\n").startswith(":6: grid block 1: `together` must be true or false, got 'yes'")
_pair = load_spec(write_spec(_base.replace('["ksrl"]', '["mpc-psrl", "ksrl"]') + "together = true\n" + _base.split("\n", 1)[1].replace("[0]", "[1]")))[1]
assert [j.together for j in _pair] == [0, 0, None]      # block 1's jobs run side by side, block 2's as they come

# %% [markdown]
# ## The state of a job, and what it will cost
#
# A job's folder is *finished* when its `metrics.csv` holds every planned episode (the random one and the $K$ planned ones),
# *partial* when it holds a run that has not finished (a `config.json`, a checkpoint or some rows), and *new* otherwise.
# A folder whose run was made with another configuration is reported with the settings that differ: a finished one is
# never touched, and a partial one cannot be resumed (the run refuses; the spec or the folder is wrong).
#
# The comparison reads the saved configuration as the run will: settings the saved run does not name (added to the
# package after it was made) are not compared, the planned episodes are not compared (a run can be extended).

# %%
#| export


def _config_dict(cfg) -> dict: return asdict(cfg)

def job_state(job: Job, cfg=None) -> dict:
    """state ('finished' | 'partial' | 'new'), episodes done,
    episodes planned and the settings that differ from a saved run."""
    cfg = cfg or job_config(job)
    folder, planned = Path(job.folder), cfg.episodes + 1
    rows = read_metrics(folder) if (folder / "metrics.csv").exists() else []
    saved = folder / "config.json"
    differs = []
    if saved.exists(): differs = config_differences(json.loads(saved.read_text()).get("config", {}), _config_dict(cfg))
    has_run = rows or saved.exists() or (folder / "checkpoint.pt").exists()
    state = "finished" if len(rows) >= planned else "partial" if has_run else "new"
    return dict(state=state, done=min(len(rows), planned), planned=planned, differs=differs)


# %%
_t = Path(tempfile.mkdtemp())
_job = Job(_t / "run", "cartpole", "ksrl", "ksrl", episodes=2)
assert job_state(_job) == dict(state="new", done=0, planned=3, differs=[])
(_t / "run").mkdir()
(_t / "run" / "config.json").write_text(json.dumps(dict(config=asdict(default_config("cartpole", "ksrl", episodes=2, thin=dict(floor_c=0.9))))))
assert job_state(_job) == dict(state="partial", done=0, planned=3, differs=["thin.floor_c"])
assert config_differences({"thin": {"alpha": 1}, "episodes": 3}, {"thin": {"alpha": 1.0, "score": "joint"}, "episodes": 9}) == []

# %% [markdown]
# **The estimate.** A job's remaining time is estimated from runs already on disk (by default those under the spec's root):
# for each episode index $k$ it has left, the median over earlier runs with the same task, algorithm and planner settings of
# their seconds per environment step in episode $k$ (`wall_s` + `metric_s` over `steps`), times the job's steps per episode.
# Without such runs it uses those with the same task and algorithm whatever the planner, and says so (`basis`); past the
# last episode any earlier run reached, that run's last episode stands in. Training cost grows with the data, so an episode
# index's own time is better than a mean over the run; the machine's load is not known, so the estimate is only as good as
# the load was the same. Where the earlier runs trained for other epochs per episode (the light schedule's 5 against the
# public schedule's 50 or 100), their training seconds are scaled by the ratio and the basis says so; a same-size
# ablation (random, FIFO, k-center) with no run of its own takes KSRL's runs on its task, and a model-free job with no
# run on its task the same algorithm's seconds per step on the other tasks.

# %%
#| export
SAME_SIZE = ("random", "fifo", "kcenter")     # the algorithms that keep KSRL's number of points, chosen another way

def _planner_key(c: dict) -> str:
    "The planner and its settings ('' for a model-free baseline, which has none)."
    if c.get("algo") in BASELINE_ALGOS: return ""
    planner = c.get("planner", "cem")
    return planner + json.dumps(c.get(planner, {}), sort_keys=True)

def _reward_mode(c: dict) -> str:
    "'oracle' or 'learned': what the planner scores with ('' for a model-free baseline, which plans nothing)."
    if c.get("algo") in BASELINE_ALGOS: return ""
    return "oracle" if c.get("oracle_reward", True) else "learned"

def episode_times(roots) -> dict:
    """Seconds per env step per episode index of every run under `roots`: {(task, algo): [dict(planner=planner key,
    epochs=network epochs per episode, total=[s/step, ...], train=[training s/step, ...], reward='oracle' or
    'learned'), ...]}."""
    out = {}
    for root in [roots] if isinstance(roots, (str, os.PathLike)) else roots:
        for m in sorted(Path(root).rglob("metrics.csv")):
            try: cfg, rows = json.loads((m.parent / "config.json").read_text())["config"], read_metrics(m)
            except (OSError, ValueError, KeyError): continue
            seconds = [r.get("wall_s", math.nan) + np.nan_to_num(r.get("metric_s", 0.0)) for r in rows]
            steps = [max(r.get("steps", math.nan), 1) for r in rows]
            per = [t / n for t, n in zip(seconds, steps)]
            train = [np.nan_to_num(r.get("train_s", 0.0)) / n for r, n in zip(rows, steps)]
            if rows and all(math.isfinite(p) for p in per):
                out.setdefault((cfg["env"], cfg["algo"]), []).append(
                    dict(planner=_planner_key(cfg), epochs=cfg.get("model", {}).get("epochs"), total=per, train=train,
                         reward=_reward_mode(cfg)))
    return out

def _per_step(run: dict, epochs) -> list:
    """An earlier run's seconds per step, its training part scaled to `epochs` network epochs per episode (training
    time is about proportional to the epochs over the same data; a model-free run, with `epochs` None, is unscaled)."""
    if epochs is None or not run["epochs"] or run["epochs"] == epochs: return run["total"]
    return [t + (epochs / run["epochs"] - 1) * tr for t, tr in zip(run["total"], run["train"])]

def estimate_seconds(job: Job, cfg, state: dict, times: dict) -> tuple[float, str]:
    """(estimated seconds left, basis): earlier runs of the same task and algorithm with the same planner ('same
    planner'), else with any planner ('same task and algo'); among them those with the job's reward mode (else any, ',
    other reward') and then its epochs per episode (else any, their training time scaled to the job's: ', epochs
    xN'); a same-size ablation (random, FIFO, k-center) without any takes KSRL's on its
    task ('KSRL's, same size': the same planner and dictionary size) and a model-free job the same algorithm's on
    other tasks ('same algo, other task': its cost per step is the networks', not the task's); else NaN ('no earlier
    runs')."""
    c = _config_dict(cfg)
    mine, epochs = _planner_key(c), (None if is_baseline(job.algo) else c["model"]["epochs"])
    runs = times.get((job.task, job.algo), [])
    if not runs and job.algo in SAME_SIZE and times.get((job.task, "ksrl")):
        return estimate_seconds(dataclasses.replace(job, algo="ksrl"), cfg, state, times)[0], "KSRL's, same size"
    same = [r for r in runs if r["planner"] == mine]
    basis, runs = ("same planner", same) if same and mine else ("same task and algo", runs)
    if not runs and is_baseline(job.algo):
        basis, runs = "same algo, other task", [r for (t, a), rs in times.items() if a == job.algo for r in rs]
    if not runs: return math.nan, "no earlier runs"
    # the closest runs among these: the same reward mode (a learned reward is one more model to train and query each
    # step), then the same epochs per episode (so the training part needs no scaling), each where any exists
    reward = _reward_mode(c)
    if any(r.get("reward") == reward for r in runs):
        runs = [r for r in runs if r.get("reward") == reward]
    elif reward and any(r.get("reward") for r in runs): basis += ", other reward"
    if epochs is not None and any(r["epochs"] == epochs for r in runs):
        runs = [r for r in runs if r["epochs"] == epochs]
    factors = {epochs / r["epochs"] for r in runs if epochs is not None and r["epochs"] and r["epochs"] != epochs}
    if factors: basis += f", epochs x{max(factors):g}" if len(factors) == 1 else ", epochs scaled"
    pers = [_per_step(r, epochs) for r in runs]
    steps = min(cfg.max_steps or ENVS[job.task].horizon, ENVS[job.task].horizon)
    at = lambda k: float(np.median([per[min(k, len(per) - 1)] for per in pers]))
    return sum(at(k) * steps for k in range(state["done"], state["planned"])), basis


# %%
_key = _planner_key(asdict(default_config("cartpole", "ksrl")))
_times = {("cartpole", "ksrl"): [dict(planner="other", epochs=5, total=[0.01, 0.02, 0.03], train=[0, 0, 0]),
                                 dict(planner=_key, epochs=5, total=[0.1, 0.2], train=[0.02, 0.05])]}
_cfg = default_config("cartpole", "ksrl", episodes=3)
sec, basis = estimate_seconds(_job, _cfg, dict(done=1, planned=4), _times)
np.testing.assert_allclose(sec, (0.2 + 0.2 + 0.2) * 200)    # episodes 1, 2, 3; past the last known index, the last one
assert basis == "same planner"
assert estimate_seconds(_job, default_config("cartpole", "ksrl", cem=dict(popsize=70)), dict(done=0, planned=2), _times)[1] == "same task and algo"
assert math.isnan(estimate_seconds(dataclasses.replace(_job, task="pusher"), default_config("pusher"), dict(done=0, planned=2), _times)[0])
# the public schedule (100 epochs on cart-pole) from light-schedule runs (5 epochs): the training part x20
_pub = default_config("cartpole", "ksrl", episodes=1, schedule="public")           # sets 100 epochs itself
sec, basis = estimate_seconds(_job, _pub, dict(done=0, planned=2), _times)
np.testing.assert_allclose(sec, (0.1 + 19 * 0.02 + 0.2 + 19 * 0.05) * 200)
assert basis == "same planner, epochs x20"
# a model-free job with no run on its task: the same algorithm's runs elsewhere, per step, unscaled
_times[("reacher", "sac")] = [dict(planner="", epochs=5, total=[0.004, 0.006], train=[0.003, 0.005])]
_sac = dataclasses.replace(_job, task="pusher", algo="sac")
sec, basis = estimate_seconds(_sac, job_config(_sac), dict(done=0, planned=3), _times)
np.testing.assert_allclose(sec, (0.004 + 0.006 + 0.006) * 150)
assert basis == "same algo, other task"
# a same-size ablation with no run of its own: KSRL's runs on its task, with their planner
_kc = dataclasses.replace(_job, algo="kcenter")
_kcfg = default_config("cartpole", "kcenter", episodes=3)
_ksrl_s = estimate_seconds(_job, _cfg, dict(done=1, planned=4), _times)[0]
assert estimate_seconds(_kc, _kcfg, dict(done=1, planned=4), _times) == (_ksrl_s, "KSRL's, same size")
_ddpg = dataclasses.replace(_job, task="pusher", algo="ddpg")
assert math.isnan(estimate_seconds(_ddpg, job_config(_ddpg), dict(done=0, planned=2), _times)[0])
# the closest runs first: a learned-reward job from the learned-reward runs, a public-schedule job from the runs with
# its epochs (unscaled), each falling back to the others (and saying so) only where none match
_rt = {("cartpole", "ksrl"): [dict(planner=_key, epochs=5, total=[0.1, 0.1], train=[0.02, 0.02], reward="oracle"),
                              dict(planner=_key, epochs=5, total=[0.3, 0.3], train=[0.05, 0.05], reward="learned"),
                              dict(planner=_key, epochs=100, total=[0.5, 0.7], train=[0.4, 0.6], reward="oracle")]}
_learned = default_config("cartpole", "ksrl", episodes=1, oracle_reward=False)
np.testing.assert_allclose(estimate_seconds(_job, _learned, dict(done=0, planned=2), _rt)[0], (0.3 + 0.3) * 200)
assert estimate_seconds(_job, _learned, dict(done=0, planned=2), _rt)[1] == "same planner"
np.testing.assert_allclose(estimate_seconds(_job, _cfg, dict(done=0, planned=2), _rt)[0], (0.1 + 0.1) * 200)
sec, basis = estimate_seconds(_job, _pub, dict(done=0, planned=2), _rt)
np.testing.assert_allclose(sec, (0.5 + 0.7) * 200)          # the 100-epoch run as it is, not a 5-epoch one x20
assert basis == "same planner"
_pub_l = default_config("cartpole", "ksrl", episodes=1, schedule="public", oracle_reward=False)
sec, basis = estimate_seconds(_job, _pub_l, dict(done=0, planned=2), _rt)
np.testing.assert_allclose(sec, (0.3 + 19 * 0.05) * 2 * 200)               # the learned one, its training x20
assert basis == "same planner, epochs x20"
_rt[("cartpole", "ksrl")] = _rt[("cartpole", "ksrl")][:1]                   # no learned-reward run at all
_est = estimate_seconds(_job, _learned, dict(done=0, planned=2), _rt)
assert _est == ((0.1 + 0.1) * 200, "same planner, other reward")
_hl = Path("..") / "results" / "claims" / "pusher" / "headline-learned"       # committed runs: read as learned
_n_hl = len(list(_hl.glob("ksrl/s*/metrics.csv")))
assert [r["reward"] for r in episode_times(_hl)[("pusher", "ksrl")]] == ["learned"] * _n_hl and _n_hl > 0


# %% [markdown]
# ## Planning a sweep
#
# `plan_sweep` puts the pieces together: every job's configuration, state and estimate. A finished job stays as it is; a job
# whose folder holds a run of another configuration stops the sweep before anything runs (a finished run is never
# overwritten, a partial run of another configuration cannot be resumed), naming the settings that differ.

# %%
#| export
def plan_sweep(jobs, history=None) -> list[dict]:
    """One row per job: job, config, state, done, planned, differs,
    est_s, basis. `history`: folders of earlier runs for the estimate."""
    times = episode_times(history) if history is not None else {}
    rows = []
    for job in jobs:
        cfg = job_config(job)
        st = job_state(job, cfg)
        est, basis = (0.0, "finished") if st["state"] == "finished" else estimate_seconds(job, cfg, st, times)
        rows.append(dict(job=job, config=cfg, **st, est_s=est, basis=basis))
    return rows

def _hours(s: float) -> str:
    if not math.isfinite(s): return "?"
    return f"{s / 3600:.1f} h" if s >= 3600 else f"{s / 60:.0f} min" if s >= 60 else f"{s:.0f} s"

def format_plan(rows, root=None) -> str:
    "The dry run's table: state, episodes done, estimate and folder of every job, then the totals."
    lines = [f"{'state':9} {'done':>9} {'estimate':>9}  {'basis':26} folder"]
    for r in rows:
        folder = r["job"].folder
        if root and folder.is_relative_to(root): folder = folder.relative_to(root)
        flag = f"  (differs from the saved run in {', '.join(r['differs'])})" if r["differs"] else ""
        done = f"{r['done']:>4}/{r['planned']:<4}"
        lines.append(f"{r['state']:9} {done} {_hours(r['est_s']):>9}  {r['basis']:26} {folder}{flag}")
    counts = {s: sum(r["state"] == s for r in rows) for s in ("finished", "partial", "new")}
    left = [r["est_s"] for r in rows if r["state"] != "finished"]
    unknown = sum(not math.isfinite(s) for s in left)
    total = sum(s for s in left if math.isfinite(s))
    tail = f" (+ {unknown} jobs with no estimate)" if unknown else ""
    lines.append(f"{len(rows)} jobs: {counts['finished']} finished, {counts['partial']} partial, {counts['new']} new; "
                 f"estimated {_hours(total)} of single-core run time left{tail}")
    return "\n".join(lines)

def check_plan(rows):
    "SpecError naming every job whose folder holds a run of another configuration."
    bad = [r for r in rows if r["differs"]]
    if bad:
        raise SpecError("these job folders hold runs made with other settings (fix the spec or move the folders):\n" +
                        "\n".join(f"  {r['job'].where}: {r['job'].folder} ({r['state']}): {', '.join(r['differs'])}"
                                  for r in bad))


# %% [markdown]
# ## Running the jobs on Ray
#
# Each job is one Ray task with one CPU, and its run uses one torch thread (the runs' default `threads=1`: on a busy
# two-core machine small torch operations collapse with two; a spec that sets `threads` gets as many CPUs). A local Ray starts with as many CPUs as `workers` (default:
# the machine's); `address` joins a running cluster instead, and `workers` then caps the jobs in flight. Every job writes its
# output (progress bars, warnings, the traceback of a failure) to `run.log` in its folder; a job that fails is reported at
# the end and the others go on. When a run finishes, its checkpoint is deleted: a finished run keeps `metrics.csv` and
# `config.json`, an unfinished one its checkpoint, so that another machine can resume it.

# %%
#| export
LOG = "run.log"

def finish_run(folder, planned: int) -> bool:
    "Delete the checkpoint of a finished run (metrics.csv holds `planned` rows); whether the run is finished."
    folder = Path(folder)
    done = (folder / "metrics.csv").exists() and len(read_metrics(folder)) >= planned
    if done: (folder / "checkpoint.pt").unlink(missing_ok=True)
    return done

def _train_job(job: Job):
    """Resume the run the folder holds, or start one in a folder
    that holds no run (only its log: `force` deletes no file there)."""
    kw, folder = job.kwargs(), Path(job.folder)
    resume = (folder / "config.json").exists()
    force = not resume and not any((folder / f).exists() for f in ("metrics.csv", "checkpoint.pt"))
    if is_baseline(job.algo):
        from ksrl.baselines import train_baseline
        kw.pop("oracle_reward")
        return train_baseline(out=folder, resume=resume, force=force, progress=True, **kw)
    from ksrl.runs import train
    return train(out=folder, resume=resume, force=force, progress=True, **kw)

def run_job(job: Job) -> dict:
    "Run one job in its folder (resuming a run it holds), its output appended to `run.log`; never raises."
    folder = Path(job.folder)
    folder.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    with open(folder / LOG, "a") as log, contextlib.redirect_stdout(log), contextlib.redirect_stderr(log):
        what = f"{job.task} {job.name} ({job.algo}) {job.reward} seed {job.seed} [{job.where}]"
        gap = "\n" if log.tell() else ""     # a run cut off mid-episode left its progress bar's line unterminated
        print(f"{gap}== {time.strftime('%Y-%m-%d %H:%M:%S')} {what}", flush=True)
        try:
            _train_job(job)
            status, error = ("finished" if finish_run(folder, job_config(job).episodes + 1) else "partial"), ""
        except Exception as e:
            traceback.print_exc()
            status, error = "failed", f"{type(e).__name__}: {str(e)[:300]}"
        print(f"== {status} after {time.time() - t0:.0f} s", flush=True)
    return dict(folder=str(folder), status=status, error=error, seconds=time.time() - t0)


# %% [markdown]
# ## Side by side
#
# A wall-clock comparison means something only if its runs share the machine's load: MPC-PSRL and KSRL of one seed
# should run at the same time, on the two workers, each with one neighbour from start to end. A plain queue does not keep
# them together: a pair resumed after an interruption, or one whose first job takes the last free worker, starts apart.
# A block with `together = true` starts its unfinished jobs at one moment, once as many workers are free as it has jobs;
# the jobs behind it in the queue wait until it has started (they do not pass it, so it is never starved). Once it has
# started, a worker its faster run frees takes the next job, so the slower run keeps one neighbour to its end, as the
# faster one had, and no worker idles. (An earlier rule also kept every other job out until the whole group had
# finished: on the pusher's public-schedule pairs, where MPC-PSRL's run is estimated at 3.5 h and KSRL's at 45 min, that
# left one of the two workers idle for most of every pair, and gave the slower run the machine to itself.)
# `next_jobs` is that rule, without Ray, so it can be checked by simulating a queue.

# %%
#| export
def next_jobs(queue: list, running: list, workers: int) -> list:
    """Pop from `queue` the jobs to start now, given the jobs `running` and `workers` slots. A `together` group at the
    queue's head starts whole, once as many workers are free as it has jobs; until then nothing behind it starts."""
    start = []
    while queue and len(running) + len(start) < workers:
        group = queue[0].together
        if group is None:
            start.append(queue.pop(0))
            continue
        n = next((k for k, j in enumerate(queue) if j.together != group), len(queue))
        if n > workers:
            raise ValueError(f"{queue[0].where}: the block's {n} unfinished jobs run `together` "
                             f"and need {n} workers; got {workers}")
        if len(running) + len(start) + n > workers: break           # the group waits for free workers
        start.extend(queue[:n])
        del queue[:n]
    return start


# %% [markdown]
# A simulated sweep: jobs of one time unit each, except the pair's first job, which takes three. Three plain jobs, a
# `together` pair, two plain jobs, on two workers. The pair starts only when both workers are free (at t = 2: `c` runs
# alone from t = 1, since the pair may not be passed), both of its jobs start at the same step, and the worker the
# faster one frees takes `d` and then `e` beside the slower one.

# %%
def _simulate(jobs, workers, length):
    "Start times of `jobs` under `next_jobs`, each taking length(job) time units."
    queue, running, t, starts = list(jobs), [], 0, {}          # running: (end time, job) pairs
    while queue or running:
        for j in next_jobs(queue, [j for _, j in running], workers):
            running.append((t + length(j), j))
            starts[j.name] = t
        t = min(end for end, _ in running)
        running = [(end, j) for end, j in running if end > t]
    return starts

_mk = lambda name, together=None: Job(Path(name), "cartpole", "ksrl", name, where="spec.toml:9", together=together)
_q = [_mk("a"), _mk("b"), _mk("c"), _mk("p1", 3), _mk("p2", 3), _mk("d"), _mk("e")]
_len = lambda j: 3 if j.name == "p1" else 1
_starts = _simulate(_q, 2, _len)
print(_starts)
assert _starts == {"a": 0, "b": 0, "c": 1, "p1": 2, "p2": 2, "d": 3, "e": 4}
# without `together` the pair starts apart (p1 beside c, p2 a step later)
_plain = _simulate([Job(j.folder, j.task, j.algo, j.name) for j in _q], 2, _len)
assert _plain["p1"] != _plain["p2"]
# two pairs in a row: the second waits until both workers are free, then starts at one moment
_q2 = [_mk("p1", 1), _mk("p2", 1), _mk("q1", 2), _mk("q2", 2), _mk("f")]
_s2 = _simulate(_q2, 2, _len)
assert _s2 == {"p1": 0, "p2": 0, "q1": 3, "q2": 3, "f": 4}
# a pair resumed with one job left runs as a group of one: it starts at once, and the next job beside it
assert _simulate([_mk("p1", 1), _mk("g")], 2, _len) == {"p1": 0, "g": 0}
# a group that does not fit the workers is refused before anything of it starts
with pytest.raises(ValueError, match=r"spec.toml:9: the block's 3 unfinished jobs run `together` and need 3 workers; got 2"):
    next_jobs([_mk("x", 0), _mk("y", 0), _mk("z", 0)], [], 2)


# %%
#| export
class RayStartError(RuntimeError):
    "Ray could not start (or join the cluster): one message, no traceback."

def _check_reachable(address: str, timeout: float = 5.0):
    """For a HOST:PORT (or ray://HOST:PORT) address, RayStartError
    unless something listens there: Ray itself retries for a minute."""
    import socket
    m = re.fullmatch(r"(?:ray://)?([^:/]+):(\d+)", address.strip())
    if m is None: return                                   # "auto" and other forms: left to Ray
    try:
        with socket.create_connection((m.group(1), int(m.group(2))), timeout=timeout): pass
    except OSError as e:
        raise RayStartError(f"Ray did not start (joining the cluster at {address!r}): nothing answers there ({e}); "
                            f"start the head with `ray start --head` and pass its address") from None

def start_ray(address: str | None = None, workers: int | None = None, object_store_memory: int | None = None):
    """A local Ray with `workers` CPUs (default: the machine's), or
    the cluster at `address`; RayStartError if it does not start."""
    if address: _check_reachable(address)
    try:
        import logging
        # "missing ipywidgets", logged as Ray is imported
        logging.getLogger("ray.widgets.util").setLevel(logging.WARNING)
        with warnings.catch_warnings():     # tqdm.auto's notice, in a notebook without ipywidgets, when Ray imports it
            warnings.simplefilter("ignore")
            import ray
        if ray.is_initialized(): return ray, False
        kw = dict(include_dashboard=False, log_to_driver=False, logging_level="ERROR", configure_logging=True)
        if address: ray.init(address=address, **kw)
        else: ray.init(num_cpus=workers or os.cpu_count(), object_store_memory=object_store_memory, **kw)
        return ray, True
    except Exception as e:
        where = f"joining the cluster at {address!r}" if address else "a local Ray"
        first = (str(e).strip().splitlines() or [""])[0][:300]
        raise RayStartError(f"Ray did not start ({where}): {type(e).__name__}: {first}. "
                            f"A local Ray needs free ports and memory for its object store; "
                            f"on a cluster, check `--address` (host:port of a running head)") from None

def _submit_all(ray, todo, workers, progress):
    "Run `todo` with at most `workers` in flight (`next_jobs` decides when); results in completion order."
    remote = ray.remote(num_cpus=1, max_retries=0)(run_job)
    queue, flight, results = list(todo), {}, []
    bar = tqdm(total=len(todo), desc="jobs", disable=not progress)
    while queue or flight:
        for job in next_jobs(queue, list(flight.values()), workers):
            cpus = job_config(job).threads          # one CPU per torch thread (1 unless a spec says otherwise)
            flight[remote.options(num_cpus=cpus).remote(job)] = job
        ready, _ = ray.wait(list(flight), num_returns=1)
        job = flight.pop(ready[0])
        try: r = ray.get(ready[0])
        except Exception as e:    # the worker itself died (killed for memory, a crash): the job's log may hold the rest
            error = f"{type(e).__name__}: {(str(e).strip().splitlines() or [''])[0][:300]}"
            r = dict(folder=str(job.folder), status="failed", error=error, seconds=math.nan)
        results.append(r)
        bar.update(1)
        if progress: tqdm.write(f"{r['status']:8} {r['folder']}" + (f"  ({r['error']})" if r["error"] else ""))
    bar.close()
    return results


# %%
#| export
def run_sweep(jobs, workers: int | None = None, address: str | None = None, progress: bool = True,
              history=None) -> dict:
    """Plan `jobs`, refuse conflicting folders, run the unfinished
    ones on Ray; {'skipped', 'finished', 'partial', 'failed'} lists."""
    if workers is not None and not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
        raise ValueError(f"`workers` must be a positive integer, got {workers!r}")
    plan = plan_sweep(jobs, history)
    check_plan(plan)
    todo = [r["job"] for r in plan if r["state"] != "finished"]
    skipped = [str(r["job"].folder) for r in plan if r["state"] == "finished"]
    out = dict(skipped=skipped, finished=[], partial=[], failed=[])
    if progress: print(f"{len(out['skipped'])} of {len(plan)} jobs already finished; {len(todo)} to run", flush=True)
    if not todo: return out
    ray, started = start_ray(address, workers)
    try:
        cap = workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
        for g in {j.together for j in todo} - {None}:     # a side-by-side block that cannot fit: refused before any job
            next_jobs([j for j in todo if j.together == g], [], cap)
        for r in _submit_all(ray, todo, cap, progress): out[r["status"]].append(r)
    finally:
        if started: ray.shutdown()
    if progress and out["failed"]:
        print(f"{len(out['failed'])} jobs failed (each folder's {LOG} has the traceback):\n" +
              "\n".join(f"  {r['folder']}: {r['error']}" for r in out["failed"]), flush=True)
    return out

def sweep_spec(path, root=None, base=None, dry_run=False, workers=None, address=None, progress=True, history=None):
    """`ksrl sweep SPEC`: expand and check the spec, then print the
    plan (`dry_run`) or run it. Returns the plan or the results."""
    spec, jobs = load_spec(path, root, base)
    root_dir = Path(base or Path.cwd()) / (root or spec["root"])
    if dry_run:
        plan = plan_sweep(jobs, root_dir if history is None else history)
        if progress: print(format_plan(plan, root_dir))
        return plan
    return run_sweep(jobs, workers, address, progress, history)


# %% [markdown]
# A two-job spec through a local Ray, with tiny budgets (20-step episodes, a small planner and networks). Then the same spec
# again: both runs are finished, so nothing runs and nothing is rewritten. Then a job whose checkpoint is broken: it fails,
# its log keeps the traceback, and the other job of the sweep still runs.

# %%
TINY_SET = """\
    [set]
    max_steps = 20
    cem = {popsize = 20, elites = 4, horizon = 5, iterations = 2}
    model = {hidden = 16, epochs = 1, min_steps = 10}
    thin = {floor_c = 0.05}
    """
_two = write_spec('root = "runs"\n' + textwrap.dedent(TINY_SET) + textwrap.dedent("""\
    [[grid]]
    tasks = ["cartpole"]
    algos = ["mpc-psrl", "ksrl"]
    seeds = [0]
    episodes = 2
    """))
_base_dir = _two.parent
t0 = time.time()
res = sweep_spec(_two, base=_base_dir, workers=2, progress=False)
print(f"two jobs on a local Ray: {time.time() - t0:.0f} s")
assert [len(res[k]) for k in ("skipped", "finished", "partial", "failed")] == [0, 2, 0, 0], res
for algo in ("mpc-psrl", "ksrl"):
    run = _base_dir / "runs" / "cartpole" / algo / "s0"
    assert len(read_metrics(run)) == 3 and (run / "config.json").exists() and (run / LOG).exists()
    assert not (run / "checkpoint.pt").exists()          # finished: the checkpoint is gone
_before = {p: p.stat().st_mtime_ns for p in (_base_dir / "runs").rglob("*")}
again = sweep_spec(_two, base=_base_dir, workers=2, progress=False)
assert len(again["skipped"]) == 2 and not again["finished"]
assert {p: p.stat().st_mtime_ns for p in (_base_dir / "runs").rglob("*")} == _before   # nothing touched
plan = sweep_spec(_two, base=_base_dir, dry_run=True, progress=False)
assert [r["state"] for r in plan] == ["finished", "finished"]

# %%
_fail_spec = write_spec('root = "runs"\n' + textwrap.dedent(TINY_SET) + textwrap.dedent("""\
    [[grid]]
    tasks = ["cartpole"]
    algos = ["random", "ksrl"]
    seeds = [0]
    episodes = 1
    """))
_broken = _fail_spec.parent / "runs" / "cartpole" / "random" / "s0"
_broken.mkdir(parents=True)
_, _fjobs = load_spec(_fail_spec, base=_fail_spec.parent)
(_broken / "config.json").write_text(json.dumps(dict(config=asdict(job_config(_fjobs[0])))))
(_broken / "checkpoint.pt").write_bytes(b"not a checkpoint")
plan = sweep_spec(_fail_spec, base=_fail_spec.parent, dry_run=True, progress=False, history=_base_dir / "runs")
assert [r["state"] for r in plan] == ["partial", "new"] and plan[1]["basis"] == "same planner" and plan[1]["est_s"] > 0
res = sweep_spec(_fail_spec, base=_fail_spec.parent, workers=2, progress=False)
assert [r["folder"] for r in res["failed"]] == [str(_broken)] and "checkpoint.pt" in res["failed"][0]["error"]
assert "Traceback" in (_broken / LOG).read_text() and len(res["finished"]) == 1
print(format_plan(plan, _fail_spec.parent / "runs"))

# %% [markdown]
# Ray that cannot start is one message: here a local Ray asked for more object-store memory than any machine has, and a
# cluster address where nothing listens (checked before Ray is asked, which would retry for about a minute). A folder
# that holds a run of other settings stops the sweep before it starts, naming the settings.

# %%
with pytest.raises(RayStartError, match="Ray did not start \\(a local Ray\\): ValueError"):
    start_ray(workers=1, object_store_memory=10 ** 15)
with socket.socket() as _s:                               # a port that nothing listens on
    _s.bind(("127.0.0.1", 0))
    _free = _s.getsockname()[1]
with pytest.raises(RayStartError, match="nothing answers there"): start_ray(address=f"127.0.0.1:{_free}")
assert not sys.modules["ray"].is_initialized()
_other = _two.parent / "runs" / "cartpole" / "ksrl" / "s0" / "config.json"
_saved = json.loads(_other.read_text())
_other.write_text(json.dumps({**_saved, "config": {**_saved["config"], "thin": {**_saved["config"]["thin"], "floor_c": 0.7}}}))
with pytest.raises(SpecError, match="other settings[\\s\\S]*thin.floor_c"): sweep_spec(_two, base=_base_dir, progress=False)

# %% [markdown]
# ## The command
#
# `ksrl sweep SPEC` runs a spec; `--dry-run` prints the plan. The three sweeps the command knew before specs (`floor`,
# `agents`, `ablations`, hard-coded job lists on a process pool) are now specs like the others: `specs/floor.toml`,
# `specs/agents.toml`, `specs/ablations.toml`. The help text is the spec format above.

# %%
#| export
SWEEP_HELP = """Run an experiment spec: a TOML file naming a grid of tasks x algorithms x reward modes x seeds x settings.

  root = "results/example"                 # run folders live under it (relative to the working folder; --root overrides)
  [set]                                    # settings of every job: the `ksrl train --set` keys, as tables or dotted keys
  cem = {popsize = 100, elites = 10, horizon = 20, iterations = 3}
  [[grid]]                                 # one or more blocks, each the product of its lists
  tasks = ["cartpole", "pendulum"]         # cartpole, pendulum, reacher, pusher
  algos = ["mpc-psrl", "ksrl", "sac"]      # agent algorithms, or the baselines sac, ddpg
  rewards = ["oracle", "learned"]          # default ["oracle"]
  seeds = [0, 1, 2]
  episodes = 15                            # optional: planned episodes (default: the paper's per task)
  folder = "{task}{learned}/{name}/s{seed}"   # optional (the default); fields task algo name seed reward learned
  together = true                          # optional: the block's jobs start at once, alone, and finish before the rest
  set = {"thin.floor_c" = 0.5}             # optional: this block's settings
  [[grid.variants]]                        # instead of `algos`: named variants, each with an algo and settings
  name = "ksrl-conditional"
  algo = "ksrl"
  set = {thin = {score = "conditional"}}

Every job's configuration is built before any job starts: an unknown task, algorithm or setting, or a value of the wrong
type, is an error naming the spec's line. A job is finished (metrics.csv holds every episode: never run again, never
overwritten), partial (resumed from its checkpoint) or new. A folder holding a run of other settings stops the sweep.
--dry-run lists the jobs, their state and an estimate: per episode index, the median seconds per env step of earlier runs
(under the spec's root, or --history) with the same task, algorithm and planner settings (else same task and algorithm),
times the job's steps.

Ray: a local Ray by default, one CPU per job and one torch thread per run, at most --workers jobs at once (default: the
CPUs); --address HOST:PORT joins a running cluster. Each job's output goes to run.log in its folder; a failed job is
reported at the end and the others go on; a finished run's checkpoint.pt is deleted. Exit status 1 if any job failed."""


# %% [markdown]
# ## Aggregating runs with rliable
#
# With three to five seeds a mean ± standard deviation says little, and a median throws most runs away. Agarwal et al.
# (2021, rliable) recommend the **interquartile mean** (IQM: the mean of the middle 50% of the runs' scores, a 25% trimmed
# mean) with **stratified-bootstrap** 95% intervals (resampling runs within each task), and the **probability of
# improvement** $P(X > Y)$: the chance that a run of $X$ scores above a run of $Y$ (the Mann–Whitney statistic over
# $n_X n_Y$, ties counting ½), averaged over tasks. We report them beside mean ± std, never instead.
#
# For $n$ scores sorted $x_{(1)} \le \dots \le x_{(n)}$ and $g = \lfloor n/4 \rfloor$:
# $\mathrm{IQM} = \frac{1}{n - 2g}\sum_{i=g+1}^{n-g} x_{(i)}$ (scipy's `trim_mean`, which rliable calls).
#
# What a run scores, each labelled where it is shown:
# - **return of episode $k$** — the per-episode curve;
# - **best return up to episode $k$** — PETS' "max so far" curve, which never falls: it flatters an unstable learner;
# - **mean return over the planned episodes** $1..K$ (`mean_return`: the per-episode regret the theory bounds, up to the
#   optimum's return);
# - **first episode at the threshold** (`first_at` with the task's `THRESHOLDS`); a run that never gets there scores $K + 1$.

# %%
#| export
def iqm(scores) -> float:
    "Interquartile mean of all `scores` (runs × tasks): rliable's aggregate_iqm."
    from rliable import metrics
    return float(metrics.aggregate_iqm(np.asarray(scores, dtype=float)))

def _scores_2d(x, name: str) -> np.ndarray:
    x = np.asarray(x, dtype=float)
    if x.ndim == 1: x = x[:, None]
    if x.ndim != 2 or len(x) < 2:
        raise ValueError(f"`{name}` must be at least 2 runs (runs × tasks), got shape {x.shape}")
    if not np.isfinite(x).all(): raise ValueError(f"`{name}` holds NaN or infinite scores")
    return x

@contextlib.contextmanager
def _numpy_seeded(seed: int):
    """numpy's global RNG seeded for the block, and restored after it. rliable draws part of its stratified bootstrap from
    the global RNG whatever `random_state` says (measured: two calls with the same RandomState gave different intervals),
    so an interval is reproducible only with both."""
    state = np.random.get_state()
    np.random.seed(seed)
    try: yield
    finally: np.random.set_state(state)

def interval_estimates(score_dict: dict, reps: int = 2000, seed: int = 0, level: float = 0.95) -> dict:
    "Per algorithm: IQM with its stratified-bootstrap interval, and mean ± std, of scores (runs × tasks)."
    from rliable import library as rly, metrics
    data = {k: _scores_2d(v, k) for k, v in score_dict.items()}
    both = lambda x: np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])
    with warnings.catch_warnings(), _numpy_seeded(seed):    # the warning: arch's RandomState will give way to Generator
        warnings.simplefilter("ignore", FutureWarning)
        point, ci = rly.get_interval_estimates(data, both, reps=reps, confidence_interval_size=level,
                                               random_state=np.random.RandomState(seed))
    out = {}
    for k, x in data.items():
        lo, hi = ci[k]
        out[k] = dict(n=len(x), iqm=float(point[k][0]), iqm_lo=float(lo[0]), iqm_hi=float(hi[0]),
                      mean=float(x.mean()), std=float(x.std(ddof=1)), mean_lo=float(lo[1]), mean_hi=float(hi[1]))
    return out

def improvement_probability(x, y, reps: int = 2000, seed: int = 0, level: float = 0.95) -> dict:
    "P(X > Y) of runs' scores (runs × tasks, averaged over tasks) with its stratified-bootstrap interval."
    from rliable import library as rly, metrics
    x, y = _scores_2d(x, "x"), _scores_2d(y, "y")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"`x` and `y` must have the same tasks (columns), got {x.shape[1]} and {y.shape[1]}")
    pi = lambda a, b: np.array([metrics.probability_of_improvement(a, b)])
    with warnings.catch_warnings(), _numpy_seeded(seed):
        warnings.simplefilter("ignore", FutureWarning)
        point, ci = rly.get_interval_estimates({"xy": (x, y)}, pi, reps=reps, confidence_interval_size=level,
                                               random_state=np.random.RandomState(seed))
    return dict(p=float(point["xy"][0]), lo=float(ci["xy"][0, 0]), hi=float(ci["xy"][1, 0]))


# %% [markdown]
# Checks: the IQM against a plain numpy computation on fresh random inputs (every size mod 4, with ties); the probability of
# improvement against a direct count of pairs; and the interval's coverage on a known distribution — for a normal
# population the IQM's true value is its centre, so about 95% of intervals from fresh samples should hold it (the
# percentile bootstrap runs a little short at small $n$).

# %%
_x = np.random.default_rng(7).normal(size=(9, 2))      # the same seed gives the same interval, call after call,
_a, _b = interval_estimates({"x": _x}, reps=300), interval_estimates({"x": _x}, reps=300)   # whatever the global RNG did
np.random.seed(123)
assert _a == _b == interval_estimates({"x": _x}, reps=300)
assert interval_estimates({"x": _x}, reps=300, seed=1) != _a                          # and another seed another one
_y = _x + 0.3
assert improvement_probability(_y, _x, reps=300) == improvement_probability(_y, _x, reps=300)


# %%
def iqm_plain(x):
    x = np.sort(np.ravel(x))
    g = len(x) // 4
    return x[g:len(x) - g].mean()

rng = np.random.default_rng(1)
for n in range(4, 41):
    x = rng.normal(size=(n, 1)) * rng.uniform(0.1, 10)
    if n % 3 == 0: x = np.round(x)                          # ties
    np.testing.assert_allclose(iqm(x), iqm_plain(x), rtol=1e-12)
x, y = rng.normal(size=(6, 1)), rng.normal(0.5, 1, size=(5, 1))
pairs = np.mean([(a > b) + 0.5 * (a == b) for a in x[:, 0] for b in y[:, 0]])
np.testing.assert_allclose(improvement_probability(x, y, reps=200)["p"], pairs)
np.testing.assert_allclose(improvement_probability(np.ones((3, 1)), np.ones((3, 1)), reps=50)["p"], 0.5)
with pytest.raises(ValueError, match="at least 2 runs"): interval_estimates({"a": [1.0]})
with pytest.raises(ValueError, match="NaN"): interval_estimates({"a": [1.0, np.nan]})

# %%
t0 = time.time()
hits, trials = 0, 120
for t in range(trials):
    sample = rng.normal(3.0, 2.0, size=(20, 1))
    e = interval_estimates({"a": sample}, reps=400, seed=t)["a"]
    hits += e["iqm_lo"] <= 3.0 <= e["iqm_hi"]
print(f"95% IQM intervals holding the true value: {hits}/{trials} ({hits / trials:.0%}), {time.time() - t0:.0f} s")
assert 0.85 <= hits / trials <= 1.0


# %% [markdown]
# Runs become score arrays: `returns_matrix` reads the per-episode returns of run folders (every run must have as many
# episodes, or the shortest is named), `max_so_far` makes PETS' curve of them, and `run_scores` gives each run's mean
# return over the planned episodes and its first episode at the threshold.

# %%
#| export
def returns_matrix(dirs) -> np.ndarray:
    "Per-episode returns of run folders: (runs, episodes); ValueError naming a run with fewer episodes than the others."
    rows = [read_metrics(d) for d in dirs]
    if not rows: raise ValueError("`dirs` names no run folders")
    n = max(len(r) for r in rows)
    for d, r in zip(dirs, rows):
        if len(r) < n:
            raise ValueError(f"run {str(d)!r} has {len(r)} episodes, the others up to {n}: compare finished runs")
    return np.array([[x["return"] for x in r] for r in rows])

def max_so_far(returns) -> np.ndarray:
    "PETS' curve: the best return up to each episode (runs, episodes)."
    return np.maximum.accumulate(np.asarray(returns, dtype=float), axis=1)

def run_scores(dirs, threshold: float) -> dict:
    """Per run: `mean_return` over the planned episodes, `first_at` the
    threshold (K + 1 for a run that never reaches it), `final` return."""
    from ksrl.runs import mean_return, first_at
    rows = [read_metrics(d) for d in dirs]
    never = lambda r, v: float(len(r)) if math.isnan(v) else v
    return dict(mean_return=np.array([mean_return(r) for r in rows]), final=np.array([r[-1]["return"] for r in rows]),
                first_at=np.array([never(r, first_at(r, threshold)) for r in rows]))

CURVES = {"return": "return of episode k", "max_so_far": "best return up to episode k (PETS' max so far)"}

def curve(returns, kind: str = "return", reps: int = 1000, seed: int = 0) -> dict:
    """IQM and its 95% interval at every episode of `returns` (runs,
    episodes), as the per-episode or max-so-far curve, labelled."""
    if kind not in CURVES: raise ValueError(f"`kind` must be one of {tuple(CURVES)}, got {kind!r}")
    R = np.asarray(returns, dtype=float)
    R = max_so_far(R) if kind == "max_so_far" else R
    est = [interval_estimates({"k": R[:, k]}, reps, seed)["k"] for k in range(R.shape[1])]
    return dict(label=CURVES[kind], episode=np.arange(R.shape[1]), iqm=np.array([e["iqm"] for e in est]),
                lo=np.array([e["iqm_lo"] for e in est]), hi=np.array([e["iqm_hi"] for e in est]))


# %%
R = np.array([[0, 5, 3, 8], [1, 1, 9, 2], [2, 7, 4, 4]], dtype=float)
np.testing.assert_array_equal(max_so_far(R), [[0, 5, 5, 8], [1, 1, 9, 9], [2, 7, 7, 7]])
c = curve(R, "max_so_far", reps=200)
assert c["label"].startswith("best return") and np.all(np.diff(c["iqm"]) >= 0) and np.all(c["lo"] <= c["iqm"]) and np.all(c["iqm"] <= c["hi"])
with pytest.raises(ValueError, match="`kind`"): curve(R, "best")

# %% [markdown]
# The summary of a comparison: for each group of runs (an algorithm on one task and reward mode), IQM [95% interval] and
# mean ± std of the three scores, and the probability that the first group improves on each other one. Here on committed
# runs: KSRL at its floor-set default against MPC-PSRL on cart-pole with the oracle reward, LIGHT_CEM, seeds 0-2 (the floor
# sweep of the agent chapter; three tuning seeds, so the intervals are wide and the numbers are an illustration, not a result).

# %%
#| export
SCORES = ("mean_return", "final", "first_at")

def compare(groups: dict, threshold: float, reps: int = 2000, seed: int = 0) -> dict:
    """{score: {group: interval estimates}} for `SCORES`, and
    `improvement` {other: P(first group > other)} on the mean return."""
    scores = {g: run_scores(d, threshold) for g, d in groups.items()}
    out = {s: interval_estimates({g: v[s] for g, v in scores.items()}, reps, seed) for s in SCORES}
    first, *others = list(groups)
    mine = scores[first]["mean_return"]
    out["improvement"] = {o: improvement_probability(mine, scores[o]["mean_return"], reps, seed) for o in others}
    return out

def format_compare(result: dict) -> str:
    "The comparison as text: one line per group and score, then the probabilities of improvement."
    lines = [f"{'score':12} {'group':12} {'n':>2}  {'IQM [95% CI]':>26}  {'mean ± std':>18}"]
    for s in SCORES:
        for g, e in result[s].items():
            ci = f"{e['iqm']:9.1f} [{e['iqm_lo']:7.1f}, {e['iqm_hi']:7.1f}]"
            lines.append(f"{s:12} {g:12} {e['n']:>2}  {ci}  {e['mean']:9.1f} ± {e['std']:6.1f}")
    first = next(iter(result["mean_return"]))
    for o, p in result["improvement"].items():
        lines.append(f"P({first} > {o}) on the mean return: {p['p']:.2f} [{p['lo']:.2f}, {p['hi']:.2f}]")
    return "\n".join(lines)


# %%
FLOOR = Path("../results/agents/cartpole-floor")
_g = {"ksrl": [FLOOR / "ksrl" / "c0.3_a0.5" / f"s{i}" for i in range(3)], "mpc-psrl": [FLOOR / "mpc-psrl" / f"s{i}" for i in range(3)]}
res = compare(_g, threshold=150.0, reps=2000)
print(format_compare(res))
assert set(res["improvement"]) == {"mpc-psrl"} and 0 <= res["improvement"]["mpc-psrl"]["p"] <= 1
np.testing.assert_allclose(res["mean_return"]["ksrl"]["mean"], np.mean([np.mean([r["return"] for r in read_metrics(d)[1:]]) for d in _g["ksrl"]]))
for k, e in res["mean_return"].items(): assert e["iqm_lo"] <= e["iqm"] <= e["iqm_hi"]


# %% [markdown]
# With three runs the IQM trims nothing ($\lfloor 3/4 \rfloor = 0$) and equals the mean; the interval still comes from
# resampling the runs. The curves, each with its label, as a figure:

# %%
#| export
def plot_curves(groups: dict, path=None, kinds=("return", "max_so_far"), reps: int = 1000, title: str = ""):
    """Per-episode and max-so-far return curves (IQM and 95%
    band) of each group of run folders; saved to `path` if given."""
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(kinds), figsize=(6 * len(kinds), 4), squeeze=False)
    for ax, kind in zip(axes[0], kinds):
        for g, dirs in groups.items():
            c = curve(returns_matrix(dirs), kind, reps)
            ax.plot(c["episode"], c["iqm"], label=f"{g} ({len(dirs)} runs)")
            ax.fill_between(c["episode"], c["lo"], c["hi"], alpha=0.25)
        ax.set(xlabel="episode k (0: random)", ylabel=f"{c['label']}: IQM, 95% CI", title=c["label"])
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    if path is not None: fig.savefig(path, dpi=100)
    return fig


# %%
fig = plot_curves(_g, reps=500, title="cart-pole, oracle reward, LIGHT_CEM, seeds 0-2 (floor sweep)")
assert len(fig.axes) == 2 and fig.axes[1].get_title().startswith("best return")

# %% [markdown]
# ## Which points, at KSRL's size
#
# KSRL keeps the points that KSD thinning (Algorithm 2, `thin_kernel_matrix`) leaves; its size is set by the budget and the
# floor. Whether *which* points it keeps matters, or only *how many*, is asked by other rules that keep exactly as many of
# the same candidates, chosen on the same Stein kernel matrix $K$ (the candidates' `points_and_scores` → `stein_matrix`):
#
# | rule | what it keeps | notes |
# |---|---|---|
# | `ksd_thin` | KSD thinning forced to size $m$ | KSRL's rule with the budget switched off |
# | `stein_thin` | greedy Stein thinning (Riabiz et al.): add the point that lowers $\sum_{ij}K_{ij}$ most | without replacement, so the $m$ points are distinct |
# | `kernel_thinning` | target-directed kernel thinning (`goodpoints.kt.thin_K`, $k_0$ as split and swap kernel, `mean0`) | halves $r$ times: runs on $m 2^r$ evenly spaced candidates, $r = \lfloor\log_2(n/m)\rfloor$ |
# | `compress++` | Compress++ (kernel-thinning halving, then target-directed kernel thinning to $m$) | Compress works on the largest power of four $\le n$ candidates (evenly spaced), with the smallest oversampling $g$ whose $2^g\sqrt{n'}$ reaches $m$ |
# | `random` | a uniform subset | the same-size control |
#
# Greedy Stein thinning with replacement (`ksrl.core.stein_thin`) can pick a point twice; a dictionary is a set, so the rule
# here never repeats a point, and its choices equal `stein_thin`'s up to the first repeat (checked below). Kernel thinning and
# Compress++ halve, so at sizes that are not $n/2^r$ they first drop candidates by even spacing, as `goodpoints` itself does
# for Compress; at KSRL's sizes ($m \approx n/9$ on cart-pole) that is where most of their freedom goes.

# %%
#| export
RULES = ("ksd_thin", "stein_thin", "kernel_thinning", "compress++", "random")

def _check_rule_input(K, m: int, rule: str) -> np.ndarray:
    if rule not in RULES: raise ValueError(f"`rule` must be one of {RULES}, got {rule!r}")
    K = np.asarray(K.numpy() if hasattr(K, "numpy") else K, dtype=np.float64)
    if K.ndim != 2 or K.shape[0] != K.shape[1] or len(K) < 1:
        raise ValueError(f"`K` must be a square matrix, got shape {K.shape}")
    if not np.isfinite(K).all(): raise ValueError("`K` holds NaN or infinite entries")
    if not (isinstance(m, numbers.Integral) and not isinstance(m, bool) and 1 <= m <= len(K)):
        raise ValueError(f"`m` must be an integer in [1, {len(K)}] (the candidates), got {m!r}")
    return np.ascontiguousarray(K)

def greedy_stein(K: np.ndarray, m: int) -> np.ndarray:
    "Greedy Stein thinning on K without replacement: m distinct indices in selection order (ties: the lowest index)."
    acc, chosen = K.diagonal().copy(), np.zeros(len(K), dtype=bool)
    out = np.empty(m, dtype=np.int64)
    for t in range(m):
        j = int(np.argmin(np.where(chosen, np.inf, acc)))
        out[t], chosen[j] = j, True
        acc += 2 * K[j]
    return out

def _even(idx: np.ndarray, size: int) -> np.ndarray:
    "`size` of `idx`, evenly spaced, counted back from the last (as goodpoints' Compress does)."
    return idx[np.linspace(len(idx) - 1, 0, size).round().astype(int)[::-1]]

def _kt_to(K, idx, m, seed, mean0=True) -> np.ndarray:
    "Kernel thinning of K[idx, idx] to exactly m points of idx (distinct)."
    from goodpoints import kt
    r = int(math.floor(math.log2(len(idx) / m)))
    sub = _even(idx, m * 2 ** r)
    if r == 0: return sub
    Ks = np.ascontiguousarray(K[np.ix_(sub, sub)])
    return sub[kt.thin_K(Ks, Ks, r, seed=seed, unique=True, mean0=mean0)]


# %%
#| export
def _compresspp_to(K, m, seed) -> np.ndarray:
    "Compress++ on K to exactly m points: Compress with KT halving, then target-directed KT to m."
    from goodpoints import compress, kt
    n4 = compress.largest_power_of_four(len(K))
    g = max(0, math.ceil(math.log2(m / math.sqrt(n4)))) if m > math.sqrt(n4) else 0
    if 4 ** g > n4 or 2 ** g * math.isqrt(n4) < m:
        return _kt_to(K, np.arange(len(K)), m, seed)   # m too near n: KT alone
    X = np.arange(len(K), dtype=np.float64)[:, None]         # points are their own indices into K
    def halve(Y):
        idx = Y[:, 0].astype(int)
        Ks = np.ascontiguousarray(K[np.ix_(idx, idx)])
        return kt.thin_K(Ks, Ks, 1, seed=seed, unique=True)
    mid = compress.compress(X, halve, g)
    return _kt_to(K, mid, m, seed + 1)

def keep_indices(K, m: int, rule: str, seed: int = 0) -> np.ndarray:
    "The m candidates (ascending, distinct) that `rule` keeps, chosen on the Stein kernel matrix K of the candidates."
    K = _check_rule_input(K, m, rule)
    n = len(K)
    if m == n: return np.arange(n)
    if rule == "ksd_thin":
        from ksrl.core import thin_kernel_matrix
        import torch
        keep = thin_kernel_matrix(torch.from_numpy(K), math.inf, min_size=m)[0]
    elif rule == "stein_thin": keep = greedy_stein(K, m)
    elif rule == "kernel_thinning": keep = _kt_to(K, np.arange(n), m, seed)
    elif rule == "compress++": keep = _compresspp_to(K, m, seed)
    else: keep = np.random.default_rng(seed).choice(n, size=m, replace=False)
    return np.sort(np.asarray(keep, dtype=np.int64))


# %% [markdown]
# Checks, on a sample whose KSD is far from zero (a chain for $N(0, I_2)$ started at $(4, -4)$ with its burn-in kept, the
# score $-x$, the IMQ Stein kernel): every rule keeps exactly $m$ distinct candidates for sizes on and off the halving grid;
# `ksd_thin` equals `thin_kernel_matrix`'s selection at that floor; the greedy rule equals `ksrl.core.stein_thin` up to its
# first repeat; and every Stein rule reaches a lower KSD than random subsets of the same size.

# %%
def chain(n, rho=0.9, seed=0):
    r = np.random.default_rng(seed)
    x = np.empty((n, 2))
    x[0] = [4.0, -4.0]
    for t in range(1, n): x[t] = rho * x[t - 1] + math.sqrt(1 - rho ** 2) * r.normal(size=2)
    return x

xs = chain(600)
Kc = stein_kernel_matrix(torch.from_numpy(xs), torch.from_numpy(-xs), IMQ()).numpy()
ksd2 = lambda idx: Kc[np.ix_(idx, idx)].sum() / len(idx) ** 2
rand = np.median([ksd2(keep_indices(Kc, 66, "random", seed=s)) for s in range(30)])
t_rule = {}
for m in (66, 75, 150, 599):
    for rule in RULES:
        t0 = time.time()
        idx = keep_indices(Kc, m, rule, seed=1)
        t_rule[rule, m] = time.time() - t0
        assert len(idx) == m == len(np.unique(idx)) and idx.min() >= 0 and idx.max() < 600, (rule, m)
        if m == 66: print(f"{rule:16s} m={m}: KSD² {ksd2(idx):.4f} (random subsets, median: {rand:.4f}), {t_rule[rule, m]:.2f} s")
        if m == 66 and rule != "random": assert ksd2(idx) < rand, rule
np.testing.assert_array_equal(keep_indices(Kc, 75, "ksd_thin"), thin_kernel_matrix(torch.from_numpy(Kc), math.inf, min_size=75)[0])
ref = stein_thin(xs, -xs, 66)
first_repeat = next((t for t in range(1, 66) if ref[t] in ref[:t]), 66)
np.testing.assert_array_equal(greedy_stein(Kc, 66)[:first_repeat], ref[:first_repeat])
print(f"greedy rule = stein_thin for its first {first_repeat} picks (stein_thin repeats a point at pick {first_repeat + 1})")
for bad, match in [((Kc, 0, "random"), "`m`"), ((Kc, 601, "random"), "`m`"), ((Kc[:3], 2, "random"), "`K` must be a square"),
                   ((Kc, 5, "fps"), "`rule`"), ((np.full((3, 3), np.nan), 2, "random"), "NaN")]:
    with pytest.raises(ValueError, match=match): keep_indices(*bad)

# %% [markdown]
# In the agent, the rule replaces only the selection: the candidates, their posterior, $h$, the scores and $K$ are KSRL's,
# the size $m$ is what KSD thinning keeps at that episode (budget and floor), and the rule's seed comes from the run's
# random-number generator, so a run stays reproducible.
#
# What the check above measured (600 chain points, $m = 66$): kernel thinning, greedy Stein thinning and forced KSD thinning
# reach KSD² 0.004–0.005, against 0.096 for the median random subset; Compress++ only 0.072. Its Compress stage runs on
# the 256 evenly spaced candidates (the largest power of four), and its last step goes from $2^g\sqrt{n'} = 128$ to 66 points,
# which kernel thinning cannot halve to, so it is even spacing. Compress++ is built for $m \approx \sqrt n$; at KSRL's sizes
# it is mostly a spaced subsample, and that is the rule the experiments test under its name.

# %% [markdown]
# ## The package's specs
#
# Every experiment of this package is a spec in `specs/`: the runs of the agent chapter (each file names the question it
# asks in its comments, and its folders are those of the committed runs under `results/agents/`), and the grids still to run.
# Their state now, as `ksrl sweep SPEC --dry-run` reports it (run from the repository's root):

# %%
SPEC_DIR, REPO = Path("../specs"), Path("..")
for p in sorted(SPEC_DIR.glob("*.toml")):
    spec, jobs = load_spec(p, base=REPO)
    plan = plan_sweep(jobs)
    counts = {s: sum(r["state"] == s for r in plan) for s in ("finished", "partial", "new")}
    print(f"{p.name:24} {len(jobs):3} jobs: {counts['finished']:3} finished, {counts['partial']:2} partial, {counts['new']:3} new   root {spec['root']}")
    assert not any(r["differs"] for r in plan), p.name
