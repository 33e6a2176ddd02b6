# %% [markdown]
# # Command line
#
# > The `ksrl` command: `ksrl demo` (a short KSRL-vs-MPC-PSRL cart-pole run), `ksrl train`, `ksrl plot`, `ksrl sweep`, and `ksrl thin-demo` (KSD thinning of a synthetic stream).

# %%
#| default_exp cli

# %%
#| export
from __future__ import annotations
import argparse, csv, json, math, numbers, os, sys
from pathlib import Path
import numpy as np
from tqdm import tqdm
from ksrl.core import ksd, ksd_thin
from ksrl.stein import IMQ, prepare, as_points_and_scores, stein_row_blocks
from ksrl.budget import thinning_budget, coreset_floor, budget_scale, _check_alpha

# %% [markdown]
# ## The thinning demo: KSD thinning of a stream
#
# The outer loop of KSRL without the RL: episode $k$ brings $H$ new points from a target $p$, the dictionary
# $\widetilde{\mathcal D}_{k}=\mathcal D_{k-1}\cup\mathcal C_k$ is thinned with budget $\epsilon_k=\epsilon_0 k^{-(1+\alpha)}$ and floor
# $\lceil f(k)\rceil$ (`ksrl.budget`), and the dictionary's size and KSD are recorded next to the dense stream's.
# The target is a two-component Gaussian mixture in 2-D (the paper claims its method suits multimodal posteriors),
# whose score is available in closed form. $\epsilon_0$ is set to the data's own KSD² scale, `budget_scale`: the mean Stein-kernel
# diagonal $\overline{k_0(x,x)}$ of the first episode (for an i.i.d. sample, $\mathbb{E}\,\mathrm{KSD}_V^2=\mathbb{E}[k_0(x,x)]/n$; see `02_budget`).

# %%
#| export
MIX_MEANS = np.array([[-2.0, 0.0], [2.0, 0.0]])
MIX_STD = 0.8

def mixture_sample(rng: np.random.Generator, n: int) -> np.ndarray:
    "n points from the equal-weight 2-component Gaussian mixture target."
    comp = rng.integers(0, len(MIX_MEANS), size=n)
    return MIX_MEANS[comp] + MIX_STD * rng.normal(size=(n, 2))

def mixture_score(x: np.ndarray) -> np.ndarray:
    "∇ log p(x) of the mixture: responsibilities times each component's score (stable log-sum-exp)."
    diff = x[:, None, :] - MIX_MEANS[None]                   # (n, K, 2)
    logw = -0.5 * (diff ** 2).sum(-1) / MIX_STD ** 2         # equal weights
    resp = np.exp(logw - logw.max(1, keepdims=True))
    resp /= resp.sum(1, keepdims=True)
    return -(resp[..., None] * diff).sum(1) / MIX_STD ** 2


# %%
import torch
x = mixture_sample(np.random.default_rng(0), 5)
xt = torch.tensor(x, requires_grad=True)
logp = torch.logsumexp(-0.5 * ((xt[:, None] - torch.tensor(MIX_MEANS)) ** 2).sum(-1) / MIX_STD ** 2, 1).sum()
np.testing.assert_allclose(mixture_score(x), torch.autograd.grad(logp, xt)[0].numpy(), rtol=1e-10)


# %%
#| export
def _check_out(out) -> Path:
    "`out` as a folder we can write (created); ValueError naming `out` otherwise, before any work."
    if not isinstance(out, (str, os.PathLike)) or str(out).strip() == "":
        raise ValueError(f"`out` must be a folder path, got {out!r}")
    out = Path(out)
    if out.exists() and not out.is_dir(): raise ValueError(f"`out` {str(out)!r} exists and is not a folder")
    try: out.mkdir(parents=True, exist_ok=True)
    except OSError as e: raise ValueError(f"cannot create `out` {str(out)!r}: {e}") from None
    if not os.access(out, os.W_OK): raise ValueError(f"`out` {str(out)!r} is not writable")
    return out

def _cross_sum(x, sx, y, sy) -> float:
    "Σ_ij k0(x_i, y_j) (IMQ) over row blocks: never more than a block of the (len(x), len(y)) matrix in memory."
    xt, st, kern = prepare(x, sx, IMQ())
    yt, syt = as_points_and_scores(y, sy)
    return sum(b.sum().item() for _, b in stein_row_blocks(kern, xt, st, yt, syt))

MAX_DEMO_POINTS, MAX_DEMO_HORIZON = 200_000, 5_000

def run_demo(episodes=30, horizon=50, alpha=0.5, seed=0, out="results/thin-demo", progress=True):
    "Thin a stream of `episodes` × `horizon` mixture points; write steps.csv and demo.png to `out`; return the rows."
    for name, v in [("episodes", episodes), ("horizon", horizon)]:
        if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
            raise ValueError(f"`{name}` must be a positive integer, got {v!r}")
    if horizon > MAX_DEMO_HORIZON:   # each episode thins (kept + horizon) candidates: a (kept + horizon)² Stein matrix
        raise ValueError(f"`horizon` must be at most {MAX_DEMO_HORIZON:,} "
                         f"(its thinning builds a (kept + horizon)² matrix), got {horizon:,}")
    if episodes * horizon > MAX_DEMO_POINTS:
        raise ValueError(f"`episodes` × `horizon` = {episodes * horizon:,} points; "
                         f"the demo allows at most {MAX_DEMO_POINTS:,}")
    if not isinstance(seed, numbers.Integral) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"`seed` must be an integer >= 0, got {seed!r}")
    _check_alpha(alpha)                                    # before any work or progress bar
    out = _check_out(out)
    rng = np.random.default_rng(seed)
    stream, keep, rows, eps0 = np.empty((0, 2)), np.empty(0, dtype=np.int64), [], None
    stream_sum = 0.0                                       # Σ_ij k0 over the stream, updated per episode:
                                                           # O((kH) H), not O((kH)²)
    bar = tqdm(range(1, episodes + 1), desc="demo episodes", disable=not progress)
    for k in bar:
        new = mixture_sample(rng, horizon)
        s_new = mixture_score(new)
        if len(stream): stream_sum += 2 * _cross_sum(stream, mixture_score(stream), new, s_new)
        stream_sum += _cross_sum(new, s_new, new, s_new)
        stream = np.vstack([stream, new])
        cand = np.concatenate([keep, np.arange(len(stream) - horizon, len(stream))])  # D_{k-1} ∪ C_k
        x, s = stream[cand], mixture_score(stream[cand])
        if eps0 is None: eps0 = budget_scale(x, s)  # mean k0(x, x) of the first episode
        eps, floor = thinning_budget(k, alpha, eps0), min(coreset_floor(k, alpha), len(cand))
        keep = cand[ksd_thin(x, s, eps, min_size=floor)]
        row = dict(episode=k, stream=len(stream), candidates=len(cand), kept=len(keep), floor=floor, eps=eps,
                   ksd_dictionary=ksd(stream[keep], mixture_score(stream[keep])),
                   ksd_stream=math.sqrt(max(stream_sum, 0.0)) / len(stream))
        rows.append(row)
        bar.set_postfix(kept=row["kept"], ksd=f"{row['ksd_dictionary']:.3f}")
        if progress:
            tqdm.write(f"episode {k:3d}: stream {row['stream']:5d}  "
                       f"dictionary {row['kept']:4d} (floor {floor:3d})  "
                       f"KSD dictionary {row['ksd_dictionary']:.4f}  stream {row['ksd_stream']:.4f}")
        with open(out / "steps.csv", "w", newline="") as f:  # rewritten every episode: an interruption loses nothing
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(rows)
    fig = plot_demo(rows, stream, keep, out / "demo.png", alpha=alpha, seed=seed)
    if "ipykernel" not in sys.modules:
        import matplotlib.pyplot as plt
        plt.close(fig)
    left = float(np.mean(stream[keep, 0] < 0))
    rows[-1]["left_mode_fraction"] = left
    if progress:
        tqdm.write(f"final dictionary: {left:.0%} of its points in the left mode "
                   f"(stream: {np.mean(stream[:, 0] < 0):.0%})")
    return rows

def plot_demo(rows, stream, keep, path, alpha, seed):
    "Dictionary size and KSD against the episode, and the final dictionary over the stream."
    import matplotlib
    if "ipykernel" not in sys.modules: matplotlib.use("Agg")  # headless when run as a command
    import matplotlib.pyplot as plt
    k = [r["episode"] for r in rows]
    fig, ax = plt.subplots(1, 3, figsize=(14, 4))
    ax[0].plot(k, [r["stream"] for r in rows], label="dense (all points)")
    ax[0].plot(k, [r["kept"] for r in rows], label="KSD-thinned dictionary")
    ax[0].plot(k, [r["floor"] for r in rows], ":", label=r"floor $\lceil f(k)\rceil$")
    ax[0].set(xlabel="episode k", ylabel="points", yscale="log", title="dictionary size")
    ax[0].legend()
    ax[1].plot(k, [r["ksd_stream"] for r in rows], label="dense")
    ax[1].plot(k, [r["ksd_dictionary"] for r in rows], label="thinned")
    ax[1].set(xlabel="episode k", ylabel="KSD", yscale="log", title="KSD to the target")
    ax[1].legend()
    ax[2].scatter(*stream.T, s=2, c="lightgray", label="stream")
    ax[2].scatter(*stream[keep].T, s=6, c="C1", label=f"dictionary ({len(keep)})")
    ax[2].set(title="final dictionary", aspect="equal")
    ax[2].legend(loc="upper left", fontsize=8)
    fig.suptitle(f"ksrl demo: alpha={alpha}, seed={seed}")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    return fig


# %% [markdown]
# A small run (the default `ksrl demo` is 30 episodes × 50 points):

# %%
import tempfile
import pytest

# %%
with tempfile.TemporaryDirectory() as tmp:
    rows = run_demo(episodes=8, horizon=30, out=tmp, progress=False)
    assert (Path(tmp) / "demo.png").exists() and len(open(Path(tmp) / "steps.csv").readlines()) == 9
assert all(r["floor"] <= r["kept"] <= r["candidates"] for r in rows)
assert rows[-1]["kept"] < rows[-1]["stream"]

# %% [markdown]
# **What the demo shows** (`python3 dev.py demo`, seed 0, 30 episodes × 50 points, α = ½): the dictionary sits on its floor
# $\lceil f(k)\rceil$ (24 points after 1,500), because each episode's budget is relative to the KSD of the dictionary *being
# thinned*, not of the whole stream — so its KSD stays about three times the dense stream's (0.19 against 0.06) instead of
# tracking it. And its points are not split evenly between the two modes (75% in the left mode in that run): the Stein score
# of a well-separated mixture barely depends on the mixing weights, a known blindness of score-based discrepancies to
# mixing proportions (Wenliang & Kanagawa 2020). Here is the same measurement on a longer run:

# %%
rows = run_demo(episodes=30, horizon=50, out=tempfile.mkdtemp(), progress=False)
print(f"dictionary {rows[-1]['kept']} of {rows[-1]['stream']}, KSD {rows[-1]['ksd_dictionary']:.3f} vs dense "
      f"{rows[-1]['ksd_stream']:.3f}; {rows[-1]['left_mode_fraction']:.0%} of the dictionary in the left mode")
assert rows[-1]["kept"] == rows[-1]["floor"] and rows[-1]["ksd_dictionary"] > rows[-1]["ksd_stream"]

# %% [markdown]
# ## The demo: KSRL against MPC-PSRL on cart-pole
#
# `ksrl demo` (what `python3 dev.py demo` runs) trains both agents for a few episodes on cart-pole with the oracle
# reward, a lighter planner than the paper's (popsize 200, 20 elites, horizon 20, 3 iterations) so that it fits in a
# few minutes on two cores, then prints the comparison and writes the figure of `ksrl plot`. The full-budget runs are
# `ksrl train` (defaults: the paper's settings) and the sweeps of `06_agent`.

# %%
#| export
DEMO_SETTINGS = dict(cem=dict(popsize=200, elites=20, horizon=20, iterations=3))

def run_rl_demo(episodes: int = 5, seed: int = 0, out="results/demo", progress: bool = True, **overrides):
    """KSRL and MPC-PSRL on cart-pole for `episodes` episodes each;
    writes runs, summary and figure under `out`; returns the summary."""
    from ksrl.runs import train
    from ksrl.report import summarize, format_summary, plot_runs
    out = _check_out(out)
    dirs, marker = [out / algo for algo in ("mpc-psrl", "ksrl")], out / "demo.json"
    ours = set(json.loads(marker.read_text()).get("runs", [])) if marker.exists() else set()
    for d in dirs:    # the demo starts its own runs over, and never deletes a run it did not write
        if (d.exists() and any((d / f).exists() for f in ("config.json", "metrics.csv", "checkpoint.pt"))
                and d.name not in ours):
            raise ValueError(f"`out` {str(out)!r}: {str(d)!r} holds a run the demo did not write; "
                             "give the demo another `out` folder")
    marker.write_text(json.dumps(dict(runs=[d.name for d in dirs])))
    for d in dirs:
        train("cartpole", d.name, episodes=episodes, seed=seed, out=d, force=True, progress=progress,
              **{**DEMO_SETTINGS, **overrides})
    summary = summarize(dirs, last=min(3, episodes))
    text = format_summary(summary)
    (out / "summary.txt").write_text(text + "\n")
    fig = plot_runs(dirs, out / "demo.png", title=f"ksrl demo: cart-pole, {episodes} episodes, seed {seed}")
    if "ipykernel" not in sys.modules:
        import matplotlib.pyplot as plt
        plt.close(fig)
    if progress: print(text)
    return summary



# %% [markdown]
# A tiny run of the same code path (2 episodes of 30 steps, a very small planner), as the test suite runs it:

# %%
with tempfile.TemporaryDirectory() as tmp:
    summ = run_rl_demo(episodes=2, out=tmp, progress=False, max_steps=30, cem=dict(popsize=20, elites=4, horizon=5, iterations=2),
                       model=dict(hidden=16, epochs=1, min_steps=10))
    assert {r["label"].split()[0] for r in summ} == {"ksrl", "mpc-psrl"} and (Path(tmp) / "demo.png").exists()
    assert (Path(tmp) / "mpc-psrl" / "metrics.csv").exists() and (Path(tmp) / "summary.txt").read_text().startswith("run")
with pytest.raises(ValueError, match="`out`"): run_rl_demo(out="", progress=False)
with tempfile.TemporaryDirectory() as tmp:      # a run the demo did not write is never deleted
    (Path(tmp) / "ksrl").mkdir(); (Path(tmp) / "ksrl" / "metrics.csv").write_text("precious")
    with pytest.raises(ValueError, match="holds a run the demo did not write"): run_rl_demo(out=tmp, progress=False)
    assert (Path(tmp) / "ksrl" / "metrics.csv").read_text() == "precious"


# %% [markdown]
# ## The `ksrl` command

# %%
#| export
def _positive_int(text):
    try: v = int(text)
    except ValueError: raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1: raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v

def _nonneg_int(text):
    try: v = int(text)
    except ValueError: raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if v < 0: raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {v}")
    return v

TRAIN_ARGS = {"seed", "episodes", "env", "algo", "oracle_reward", "device", "out", "resume", "force", "progress"}

def _settings(items, reserved) -> dict:
    """`--set KEY=VALUE` items as a dict; a key that has its own
    option (or is the sweep's) is refused, naming the option."""
    from ksrl.agent import parse_setting
    out = dict(parse_setting(s) for s in items)
    for k in out:
        if k in reserved:
            opt = "--no-oracle-reward" if k == "oracle_reward" else f"--{k.replace('_', '-')}"
            raise ValueError(f"`--set {k}=...`: `{k}` has its own option, use {opt} instead")
    return out

def _figure_path(path) -> str:
    "A figure path whose extension matplotlib writes, in a folder that exists and is writable; ValueError otherwise."
    import matplotlib
    matplotlib.use("Agg") if "ipykernel" not in sys.modules else None
    from matplotlib.figure import Figure
    kinds = sorted(Figure().canvas.get_supported_filetypes())
    p = Path(path)
    if p.suffix.lstrip(".").lower() not in kinds:
        raise ValueError(f"`--out` {str(p)!r} must end in a figure extension matplotlib writes "
                         f"({', '.join('.' + k for k in kinds)})")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.is_dir(): raise ValueError(f"`--out` {str(p)!r}: folder {str(parent)!r} does not exist")
    if not os.access(parent, os.W_OK): raise ValueError(f"`--out` {str(p)!r}: folder {str(parent)!r} is not writable")
    return str(p)

def _sweep(a):
    "`ksrl sweep`: a spec file on Ray (ksrl.experiments)."
    from ksrl.experiments import sweep_spec
    res = sweep_spec(a.spec, a.root, dry_run=a.dry_run, workers=a.workers, address=a.address, history=a.history)
    if not a.dry_run and res["failed"]: raise SystemExit(1)
    return 0

def main(argv=None):
    "Entry point of the `ksrl` command (and of `python -m ksrl.cli`)."
    from ksrl.envs import ENVS
    p = argparse.ArgumentParser(prog="ksrl", description="KSRL: posterior coresets by kernelized Stein discrepancy")
    sub = p.add_subparsers(dest="cmd", required=True)
    dm = sub.add_parser("demo", help="KSRL vs MPC-PSRL on cart-pole, a few episodes each: table and figure")
    dm.add_argument("--episodes", type=_positive_int, default=5, help="planned episodes per agent (default 5)")
    dm.add_argument("--seed", type=_nonneg_int, default=0, help="random seed (default 0)")
    dm.add_argument("--out", default="results/demo", help="output folder (default results/demo)")
    t = sub.add_parser("train", help="train one agent; one row per episode in OUT/metrics.csv, resumable")
    t.add_argument("--env", required=True, choices=sorted(ENVS))
    from ksrl.agent import ALGOS
    t.add_argument("--algo", required=True, choices=list(ALGOS))
    t.add_argument("--episodes", type=_positive_int, default=None,
                   help="planned episodes after the random one (default: the paper's)")
    t.add_argument("--seed", type=_nonneg_int, default=0)
    t.add_argument("--no-oracle-reward", action="store_true", help="learn the reward (a second network + BLR)")
    t.add_argument("--out", required=True, help="run folder")
    g = t.add_mutually_exclusive_group()
    g.add_argument("--resume", action="store_true", help="continue the run in OUT from its last finished episode")
    g.add_argument("--force", action="store_true", help="start over in OUT, deleting its run")
    t.add_argument("--device", default="cpu", help="torch device (default cpu)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a setting, e.g. --set thin.alpha=0 --set cem.popsize=200 (repeatable)")
    pl = sub.add_parser("plot",
                        help="figures of run folders: return, dictionary size, wall-clock, KSD, posterior variance")
    pl.add_argument("dirs", nargs="+", help="run folders (or folders holding run folders)")
    pl.add_argument("--out", default=None, help="figure path (default: DIRS[0]/runs.png)")
    ps = sub.add_parser("plot-sweep", help="the floor sweep's figure: return against final dictionary size")
    ps.add_argument("dir", help="root folder of the floor sweep (e.g. results/agents/cartpole-floor)")
    ps.add_argument("--out", default=None, help="figure path (default: DIR/floor_sweep.png)")
    from ksrl.experiments import SWEEP_HELP
    sw = sub.add_parser("sweep",
                        help="run a spec (TOML) of runs on Ray: finished runs skipped, unfinished ones resumed",
                        description=SWEEP_HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    sw.add_argument("spec", help="a spec file (TOML), e.g. specs/floor.toml")
    sw.add_argument("--dry-run", action="store_true",
                    help="list the jobs, their state and an estimated time; run nothing")
    sw.add_argument("--workers", type=_positive_int, default=None,
                    help="jobs at once (default: the local CPUs, or the cluster's)")
    sw.add_argument("--address", default=None, help="join the Ray cluster at HOST:PORT instead of starting a local Ray")
    sw.add_argument("--root", default=None, help="run folders under ROOT instead of the spec's `root`")
    sw.add_argument("--history", action="append", default=None, metavar="DIR",
                    help="folders of earlier runs the estimate reads (default: the spec's root; repeatable)")
    d = sub.add_parser("thin-demo", help="KSD thinning of a synthetic stream: sizes and KSD per episode, and a figure")
    d.add_argument("--episodes", type=int, default=30, help="number of episodes K (default 30)")
    d.add_argument("--horizon", type=int, default=50, help="points per episode H (default 50)")
    d.add_argument("--alpha", type=float, default=0.5, help="budget exponent alpha in [0, 1] (default 0.5)")
    d.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    d.add_argument("--out", default="results/thin-demo", help="output folder (default results/thin-demo)")
    a = p.parse_args(argv)
    try:
        if a.cmd == "thin-demo":
            rows = run_demo(a.episodes, a.horizon, a.alpha, a.seed, a.out)
            print(f"wrote {a.out}/steps.csv and {a.out}/demo.png; "
                  f"final dictionary {rows[-1]['kept']} of {rows[-1]['stream']} points")
        elif a.cmd == "demo":
            run_rl_demo(a.episodes, a.seed, a.out)
            print(f"wrote {a.out}/summary.txt and {a.out}/demo.png")
        elif a.cmd == "train":
            from ksrl.runs import train
            from ksrl.agent import nest, parse_setting
            over = nest(_settings(a.set, TRAIN_ARGS))
            rows = train(a.env, a.algo, a.episodes, a.seed, not a.no_oracle_reward, a.out, a.resume, a.force,
                         device=a.device, **over)
            print(f"wrote {a.out}/metrics.csv: {len(rows)} episodes, last return {rows[-1]['return']:.1f}, "
                  f"dictionary {rows[-1]['dictionary_size']}")
        elif a.cmd == "plot":
            from ksrl.report import plot_runs, summarize, format_summary
            dirs = [q.parent for d in a.dirs for q in sorted(Path(d).rglob("metrics.csv"))]
            if not dirs: raise ValueError(f"no run folders (with metrics.csv) under {a.dirs}")
            path = _figure_path(a.out or str(Path(a.dirs[0]) / "runs.png"))
            plot_runs(dirs, path)
            print(format_summary(summarize(dirs)))
            print(f"wrote {path}")
        elif a.cmd == "plot-sweep":
            from ksrl.report import plot_floor_sweep, run_dirs
            if not run_dirs(a.dir): raise ValueError(f"no run folders (with metrics.csv) under {a.dir!r}")
            path = _figure_path(a.out or str(Path(a.dir) / "floor_sweep.png"))
            plot_floor_sweep(a.dir, path)
            print(f"wrote {path}")
        elif a.cmd == "sweep":
            return _sweep(a)
    except RuntimeError as e:   # Ray did not start: one line, no traceback
        print(f"ksrl: error: {e}", file=sys.stderr)
        raise SystemExit(1)
    except (ValueError, TypeError) as e: p.error(str(e))  # bad values: a usage error, not a traceback

# not in notebooks/nbdev
if __name__ == "__main__" and "ipykernel" not in sys.modules and not os.environ.get("IN_TEST"):
    main()

# %%
with pytest.raises(SystemExit): main(["thin-demo", "--episodes", "x"])  # argparse refuses a non-integer
with pytest.raises(ValueError, match="`episodes`"): run_demo(episodes=0, progress=False)
with pytest.raises(ValueError, match="`out` must be a folder path"): run_demo(episodes=2, out="", progress=False)
with pytest.raises(ValueError, match="`horizon` must be at most 5,000"): run_demo(episodes=2, horizon=30_000, progress=False)  # before any allocation
with pytest.raises(ValueError, match="at most 200,000"): run_demo(episodes=100, horizon=5_000, progress=False)
with pytest.raises(ValueError, match="`alpha`"): run_demo(episodes=2, alpha=2.0, out=tempfile.mkdtemp(), progress=True)  # before the bar
# the stream's KSD is updated incrementally (O((kH) H) per episode); it must equal the KSD recomputed from scratch
gen = np.random.default_rng(0); pts = mixture_sample(gen, 90)
inc = _cross_sum(pts[:60], mixture_score(pts[:60]), pts[:60], mixture_score(pts[:60])) + 2 * _cross_sum(pts[:60], mixture_score(pts[:60]), pts[60:], mixture_score(pts[60:])) \
      + _cross_sum(pts[60:], mixture_score(pts[60:]), pts[60:], mixture_score(pts[60:]))
np.testing.assert_allclose(math.sqrt(inc) / 90, ksd(pts, mixture_score(pts)), rtol=1e-10)
with pytest.raises(SystemExit): main(["thin-demo", "--alpha", "2"])  # out of [0, 1]: argparse-style usage error
for bad in [["train", "--env", "mountaincar", "--algo", "ksrl", "--out", "x"], ["train", "--env", "cartpole", "--algo", "sac", "--out", "x"],
            ["train", "--env", "cartpole", "--algo", "ksrl", "--episodes", "0", "--out", "x"],
            ["train", "--env", "cartpole", "--algo", "ksrl", "--out", "x", "--resume", "--force"],
            ["train", "--env", "cartpole", "--algo", "ksrl", "--out", tempfile.mkdtemp(), "--set", "cem.popsize=2.5"],
            ["train", "--env", "cartpole", "--algo", "ksrl", "--out", tempfile.mkdtemp(), "--resume"],
            ["demo", "--episodes", "-1"]]:
    with pytest.raises(SystemExit): main(bad)   # each a usage error before any work

# %% [markdown]
# `ksrl sweep` runs a spec (see `08_experiments` for the format and `ksrl sweep --help`).
# Bad input is a usage error before any job starts:

# %%
with tempfile.TemporaryDirectory() as tmp:
    spec = Path(tmp) / "s.toml"
    spec.write_text('root = "r"\n[[grid]]\ntasks = ["cartpole"]\nalgos = ["ksrl", "sac"]\nseeds = [0]\n')
    assert main(["sweep", str(spec), "--dry-run", "--root", str(Path(tmp) / "r")]) == 0
    spec.write_text(spec.read_text().replace('"sac"', '"sacc"'))
    with pytest.raises(SystemExit): main(["sweep", str(spec), "--dry-run"])      # unknown algorithm, its line named
    with pytest.raises(SystemExit): main(["sweep", "floor", "--dry-run"])         # not a spec file: the old sweep names are gone
    with pytest.raises(SystemExit): main(["sweep", str(spec), "--out", tmp])      # a spec names its root (or --root)
    assert main(["sweep", "../specs/ablations.toml", "--root", tmp, "--dry-run"]) == 0   # the old `ablations` sweep, a spec now
    assert not (Path(tmp) / "cartpole-conditional-score").exists()             # a dry run makes no folder
