# %% [markdown]
# # Benchmarks
#
# > `python -m ksrl.bench core` (and `envs`, `planning`): speed and memory targets, measured as ratios within one run.

# %% [markdown]
# Timings on shared machines are noisy, so targets are never asserted in timed tests. Instead this module measures
# *ratios* within one run on the same machine — our code against a reference measured seconds apart — and prints them
# with the target beside each. Peak memory is measured in a fresh subprocess (its `ru_maxrss`), so that nothing else
# the parent process allocated counts against it.
#
# | target (issue "core maths") | measured by |
# |---|---|
# | `ksd_thin`, $n=10{,}000$, $d=20$, removing about half: $\le 1.5\times$ one kernel-matrix build | `bench_thin` |
# | `stein_thin`, $n=2{,}000$, $d=20$, $m=200$: $\ge 5\times$ faster than `stein_thinning.thin`, same indices | `bench_stein_thin` |
# | $n=20{,}000$, $d=47$ thinned within 8 GB peak memory | `peak_memory_thin` |

# %%
#| default_exp bench

# %%
#| export
import argparse, json, os, subprocess, sys
from ksrl.core import bench_thin, bench_stein_thin

# %%
#| export
_MEM_SNIPPET = """
import resource, sys, time, numpy as np, torch
from ksrl.core import ksd_thin, ksd
n, d = int(sys.argv[1]), int(sys.argv[2])
x = torch.from_numpy(np.random.default_rng(0).normal(size=(n, d)))
t0 = time.perf_counter()
keep = ksd_thin(x, -x, eps=ksd(x, -x) ** 2)
print(len(keep), time.perf_counter() - t0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""

def peak_memory_thin(n=20_000, d=47):
    "Peak resident memory (GB) of a fresh process that thins n points in d dims; returns a dict."
    out = subprocess.run([sys.executable, "-c", _MEM_SNIPPET, str(n), str(d)], capture_output=True, text=True, check=True)
    kept, secs, kb = out.stdout.split()
    return dict(n=n, d=d, kept=int(kept), seconds=float(secs), peak_gb=int(kb) / 2**20)


# %%
#| export
def bench_core(quick=False):
    "Run the core benchmarks (small sizes when `quick`), print each against its target, return the results."
    thin = bench_thin(n=2_000 if quick else 10_000, d=20, repeat=1 if quick else 2)
    print(f"ksd_thin n={thin['n']} d={thin['d']}: kept {thin['kept']}, thin {thin['thin_s']:.2f} s / build "
          f"{thin['build_s']:.2f} s = {thin['ratio']:.2f}x   (target <= 1.5x)")
    st = bench_stein_thin(n=500 if quick else 2_000, d=20, m=50 if quick else 200, repeat=2 if quick else 5)
    print(f"stein_thin n={st['n']} m={st['m']}: ours {st['ours_s'] * 1e3:.1f} ms, stein-thinning {st['ref_s'] * 1e3:.1f} ms, "
          f"speed-up {st['speedup']:.1f}x, same indices: {st['same']}   (target >= 5x, same)")
    mem = peak_memory_thin(n=2_000 if quick else 20_000, d=47)
    print(f"ksd_thin n={mem['n']} d={mem['d']}: peak memory {mem['peak_gb']:.2f} GB in {mem['seconds']:.1f} s, "
          f"kept {mem['kept']}   (target <= 8 GB)")
    return dict(thin=thin, stein_thin=st, memory=mem)

def git_commit() -> str:
    "The checkout's commit (with '+dirty' if it has uncommitted changes), or 'unknown' outside git."
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "ksrl", "nbs"], capture_output=True, text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError): return "unknown"

def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m ksrl.bench", description="ksrl benchmarks (ratios measured in one run)")
    p.add_argument("what", choices=["core", "envs", "planning"], help="which benchmark (planning: CEM step vs bare forward passes, 1 and 2 threads, quiet and beside a busy process)")
    p.add_argument("--quick", action="store_true", help="small sizes (seconds, for smoke tests)")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    a = p.parse_args(argv)
    if a.what == "core": res = bench_core(a.quick)
    elif a.what == "planning":
        from ksrl.planning import bench_planning
        res = bench_planning("cartpole" if a.quick else "all", steps=2 if a.quick else 20, busy=not a.quick)
    else:
        from ksrl.envs import benchmark_envs
        res = benchmark_envs()
    if a.json:
        with open(a.json, "w") as f: json.dump(dict(results=res, commit=git_commit()), f, indent=2, default=str)
    return res

if __name__ == "__main__" and "ipykernel" not in sys.modules and not os.environ.get("IN_TEST"): main()  # not in notebooks/nbdev

# %% [markdown]
# A quick run (small sizes, so the ratios here are only indicative; the full sizes are `python -m ksrl.bench core`):

# %%
res = bench_core(quick=True)
assert res["stein_thin"]["same"] and res["memory"]["peak_gb"] < 8

# %% [markdown]
# ## Full-size results
#
# Saved by `python -m ksrl.bench core --json results/bench/core.json` (and `envs`) on the 2-core development machine;
# rerun the command to refresh them. The targets are met: `ksd_thin` costs about 1.2× one kernel-matrix build (removing
# 5,872 of 10,000 points), `stein_thin` is about 6× faster than `stein-thinning` with the same indices, and thinning the
# pusher-sized problem peaks at about 3.3 GB.

# %%
from pathlib import Path
import ksrl

# %%
saved = Path(ksrl.__file__).resolve().parents[1] / "results" / "bench" / "core.json"  # from the repo root
if saved.exists():
    saved_run = json.loads(saved.read_text())
    res = saved_run["results"]
    print(f"saved by commit {saved_run['commit']}")
    t, st_, m = res["thin"], res["stein_thin"], res["memory"]
    print(f"ksd_thin   n={t['n']:>6} d={t['d']}: {t['ratio']:.2f}x one build ({t['thin_s']:.2f} s / {t['build_s']:.2f} s), kept {t['kept']}")
    print(f"stein_thin n={st_['n']:>6} m={st_['m']}: {st_['speedup']:.1f}x faster than stein-thinning, same indices {st_['same']}")
    print(f"memory     n={m['n']:>6} d={m['d']}: peak {m['peak_gb']:.2f} GB")
    met = t["ratio"] <= 1.5 and st_["speedup"] >= 5 and st_["same"] and m["peak_gb"] <= 8
    print("all targets met" if met else "NOT all targets met in this saved run")
