# %% [markdown]
# # Benchmarks
#
# > `python -m ksrl.bench core` (and `envs`, `planning`): speed and memory targets, measured as ratios within one run.

# %% [markdown]
# Timings on shared machines are noisy, so targets are never asserted in timed tests. Instead this module measures
# *ratios* within one run on the same machine — our code against a reference measured seconds apart — and prints them
# with the target beside each. Peak memory is measured in a fresh subprocess (its `VmHWM` on Linux, not `ru_maxrss`: the
# kernel carries the parent's peak across fork and exec into the child's `ru_maxrss`), so that nothing else the parent
# process allocated counts against it.
#
# | target | measured by |
# |---|---|
# | IMQ and RBF Stein matrix, $n=10{,}000$, $d=20$: $\le 2\times$ the machine's bound (max of flops / big-GEMM rate and bytes / write bandwidth, both measured in the same run at the build's thread count), float64 and float32; the split (products, combine, writes) each against its own bound | `bench_build` |
# | `ksd_thin` removing about half: $\le 1.2\times$ one build | `bench_thin` |
# | `stein_thin`, $n=2{,}000$ and $5{,}000$, $m=200$: $\ge 20\times$ faster than `stein_thinning.thin`, same indices | `bench_stein_thin` |
# | beside two busy processes, the default threads no more than $1.3\times$ slower than one thread | `bench_threads_under_load` |
# | `ksd_thin` at $n=100{,}000$, $d=20$ within 2 GB peak (lean path); $n=20{,}000$, $d=47$ (full matrix) reported | `peak_memory_thin` |

# %%
#| default_exp bench

# %%
#| export
import argparse, json, math, os, statistics, subprocess, sys, time
from dataclasses import replace
import torch
from ksrl.checks import is_int
from ksrl.envs import ENVS, reward_fn
from ksrl.planning import CEM_DEFAULTS, CEMPlanner, rollout_return, _bench_mlp, _MLP_LAYERS
from ksrl.stein import IMQ, RBF, stein_kernel_matrix, thread_limit, THREADS, _fused_ok, _fused_matrix, _numba_switch
from ksrl.core import bench_thin, bench_stein_thin, ksd_thin, time_call

# %%
#| export
_MEM_SNIPPET = """
import resource, sys, time, numpy as np, torch
from ksrl.core import ksd_thin, ksd
n, d, removals, limit = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
x = torch.from_numpy(np.random.default_rng(0).normal(size=(n, d)))
t0 = time.perf_counter()
keep = ksd_thin(x, -x, eps=ksd(x, -x) ** 2, min_size=n - removals if removals else 1,
                max_matrix_bytes=None if limit == "auto" else int(limit))
try: kb = int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM:")).split()[1])   # this image's own peak
except (OSError, StopIteration): kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(len(keep), time.perf_counter() - t0, kb)
"""

def peak_memory_thin(n=20_000, d=47, removals=0, max_matrix_bytes=None):
    """Peak resident memory (GB) of a fresh process that thins n points in d dims (at most `removals` removals;
    0: no limit). On Linux the peak is the child's VmHWM: its `ru_maxrss` also counts the parent's peak, which the
    kernel carries across the fork and exec that start it."""
    out = subprocess.run([sys.executable, "-c", _MEM_SNIPPET, str(n), str(d), str(removals),
                          "auto" if max_matrix_bytes is None else str(max_matrix_bytes)],
                         capture_output=True, text=True, check=True)
    kept, secs, kb = out.stdout.split()
    return dict(n=n, d=d, kept=int(kept), seconds=float(secs), peak_gb=int(kb) / 2**20,
                lean=max_matrix_bytes is not None or n * n * 8 > 2**34)

def _split_parts(kern, x, s, out):
    "Callables timing the fused build's phases alone: the three sums, the combine, the writes (None without numba)."
    if not _fused_ok(x, s): return None
    xc = x - x.mean(0)
    part = lambda mode: lambda: _fused_matrix(kern, xc, s, xc, s, out, threads=1, mode=mode)
    return dict(products=part(1), combine=part(2), writes=part(3))

def _torch_build(x, s, kern, dt, out):
    "The build without the compiled pass (three products and torch passes, as with KSRL_NUMBA=0), into `out`."
    with _numba_switch(False): return stein_kernel_matrix(x, s, kern, dtype=dt, out=out)

def _combine_reference(kern, n, dt, block=2**16):
    """Callable: torch's vectorised passes for the combine's costly operations
    (1/b and sqrt for IMQ, exp for RBF) on n² entries of cached data."""
    t = torch.rand(block, dtype=dt) + 1
    u = torch.empty_like(t)
    reps = max(1, n * n // block)
    def run():
        for _ in range(reps):
            if type(kern) is IMQ:
                torch.reciprocal(t, out=u)
                torch.sqrt(u, out=u)
            else: torch.exp(t, out=u)
    return run

def bench_build(n=10_000, d=20, repeat=3, seed=0, kernels=(IMQ(), RBF())):
    """Stein-matrix build (into a reused buffer and fresh) against the measured bound, IMQ and RBF, float64 and float32,
    one thread; and its split (products, combine, writes; numba only), each phase against its own bound."""
    res = {}
    with thread_limit(1):
        for kern in kernels:
            for dt in (torch.float64, torch.float32):
                g = torch.Generator().manual_seed(seed)
                x = torch.randn(n, d, generator=g, dtype=dt)
                s = -x
                # faulted in once
                out = torch.empty(n, n, dtype=dt)
                out.fill_(0)
                A = torch.randn(2048, 2048, generator=g, dtype=dt)
                C = torch.empty_like(A)
                calls = {"gemm": lambda: torch.mm(A, A, out=C), "fill": lambda: out.fill_(1.0),
                         "build": lambda: stein_kernel_matrix(x, s, kern, dtype=dt, out=out),
                         "fresh": lambda: stein_kernel_matrix(x, s, kern, dtype=dt),
                         "torch": lambda: _torch_build(x, s, kern, dt, out)}
                parts = _split_parts(kern, x, s, out)
                stein_kernel_matrix(x[:300], s[:300], kern, dtype=dt)   # compiled (or loaded from numba's cache)
                                                                        # before timing
                if parts: calls.update(parts, combine_ref=_combine_reference(kern, n, dt))
                best = {k: math.inf for k in calls}
                for _ in range(repeat):                                   # interleaved:
                                                                          # a burst of load hits all of them
                    for key, f in calls.items(): best[key] = min(best[key], time_call(f, repeat=1)[0])
                rate = 2 * 2048 ** 3 / best["gemm"]
                flops = 2 * n * n * (4 * d + 4)                           # the three products: inner sizes d+2, 2d+2, d
                bound = max(flops / rate, best["fill"])
                r = dict(kernel=type(kern).__name__, dtype=str(dt).split(".")[1], n=n, d=d, build_s=best["build"],
                         fresh_s=best["fresh"], bound_s=bound, gflops=rate / 1e9,
                         write_gbs=n * n * out.element_size() / best["fill"] / 1e9,
                         ratio=best["build"] / bound, fresh_ratio=best["fresh"] / bound,
                         torch_s=best["torch"], torch_ratio=best["torch"] / bound)
                if parts:
                    r["split"] = {"products": (best["products"], flops / rate),
                                  "combine": (best["combine"], best["combine_ref"]),
                                  "writes": (best["writes"], best["fill"])}
                res[f"{r['kernel']} {r['dtype']}"] = r
    return res

_BUSY = "import time\nt = time.time()\nwhile time.time() - t < 600: pass\n"

def bench_threads_under_load(n=4_000, d=20, repeat=3, busy=2):
    "Build time with the default threads, 1 thread and 2 threads, each beside `busy` spinning processes (interleaved)."
    x = torch.randn(n, d, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    s = -x
    procs = [subprocess.Popen([sys.executable, "-c", _BUSY]) for _ in range(busy)]
    try:
        time.sleep(0.5)
        best = {"default": math.inf, "1": math.inf, "2": math.inf}
        for _ in range(repeat):
            for key, th in [("default", None), ("1", 1), ("2", 2)]:
                best[key] = min(best[key], time_call(stein_kernel_matrix, x, s, threads=th, repeat=1)[0])
    finally:
        for p_ in procs: p_.kill()
    return dict(n=n, d=d, busy=busy, default_threads=THREADS,
                default_s=best["default"], one_s=best["1"], two_s=best["2"],
                ratio=best["default"] / best["1"], two_ratio=best["2"] / best["1"])

def bench_core(quick=False):
    "Run the core benchmarks (small sizes when `quick`), print each against its target, return the results."
    load0 = os.getloadavg()[0]
    res = dict(build=bench_build(n=2_000 if quick else 10_000, repeat=1 if quick else 3))
    with thread_limit(1): res["thin"] = bench_thin(n=2_000 if quick else 10_000, d=20, repeat=1 if quick else 3)
    with thread_limit(1):
        res["stein_thin"] = [bench_stein_thin(n=n, d=20, m=50 if quick else 200, repeat=2 if quick else 3)
                             for n in ((500,) if quick else (2_000, 5_000))]
    res["load"] = bench_threads_under_load(n=1_000 if quick else 4_000, repeat=1 if quick else 5)
    res["memory"] = peak_memory_thin(n=2_000 if quick else 20_000, d=47)
    res["lean_memory"] = peak_memory_thin(n=5_000 if quick else 100_000, d=20, removals=200 if quick else 1_000,
                                          max_matrix_bytes=0)
    res["machine"] = dict(cpu=_cpu_name(), cores=os.cpu_count(), load=[round(load0, 2), round(os.getloadavg()[0], 2)])
    report_core(res)
    return res

def _cpu_name() -> str:
    "The CPU's model name (Linux), else the platform's processor string."
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"): return line.split(":", 1)[1].strip()
    except OSError: pass
    import platform
    return platform.processor() or "unknown"

def core_targets(res) -> dict:
    "Each target of the core benchmark: met or not."
    return {"build <= 2x bound (IMQ and RBF, float64 and float32)": all(b["ratio"] <= 2 for b in res["build"].values()),
            "ksd_thin <= 1.2x one build": res["thin"]["ratio"] <= 1.2,
            "stein_thin >= 20x stein-thinning, same indices":
                all(st["speedup"] >= 20 and st["same"] for st in res["stein_thin"]),
            # with the default of 1 thread the two timings are of one configuration: their ratio is the load's noise
            "default threads under load <= 1.3x one thread":
                res["load"]["ratio"] <= 1.3 or res["load"]["default_threads"] == 1,
            "lean ksd_thin <= 2 GB": res["lean_memory"]["peak_gb"] <= 2}

def report_core(res):
    "Print the core benchmark's results against the targets."
    if "load" in res.get("machine", {}):
        print(f"machine: {res['machine']['cpu']}, load average before/after {res['machine']['load']}")
    for key, b in res["build"].items():
        print(f"build {key} n={b['n']} d={b['d']}: {b['build_s']:.3f} s into a buffer ({b['fresh_s']:.3f} s fresh), "
              f"bound {b['bound_s']:.3f} s "
              f"({b['gflops']:.0f} GFLOP/s, {b['write_gbs']:.1f} GB/s) = {b['ratio']:.2f}x   (target <= 2x)"
              + (f"; torch passes (KSRL_NUMBA=0) {b['torch_s']:.3f} s = {b['torch_ratio']:.2f}x"
                 if "torch_s" in b else ""))
        if "split" in b:
            names = {"products": "flops at the GEMM rate",
                     "combine": "torch's vectorised 1/b, sqrt" if key.startswith("IMQ") else "torch's vectorised exp",
                     "writes": "one fill of the matrix"}
            print("    split: " + "; ".join(f"{k} {t:.3f} s vs {names[k]} {ref:.3f} s = {t / ref:.2f}x"
                                        for k, (t, ref) in b["split"].items()))
    t = res["thin"]
    print(f"ksd_thin n={t['n']} d={t['d']}: kept {t['kept']}, "
          f"thin {t['thin_s']:.2f} s / build {t['build_s']:.2f} s = {t['ratio']:.2f}x   (target <= 1.2x)")
    for st in res["stein_thin"]:
        print(f"stein_thin n={st['n']} m={st['m']}: ours {st['ours_s'] * 1e3:.1f} ms, "
              f"stein-thinning {st['ref_s'] * 1e3:.1f} ms, "
              f"speed-up {st['speedup']:.1f}x, same indices: {st['same']}   (target >= 20x, same)")
    ld = res["load"]
    print(f"beside {ld['busy']} busy processes, n={ld['n']}: "
          f"default ({ld['default_threads']} thread) {ld['default_s']:.3f} s, "
          f"1 thread {ld['one_s']:.3f} s, 2 threads {ld['two_s']:.3f} s: "
          f"default/1 = {ld['ratio']:.2f}x (target <= 1.3x), 2/1 = {ld['two_ratio']:.2f}x"
          + ("   (the default is 1 thread: default/1 compares one configuration with itself, so it is the load's noise)"
             if ld["default_threads"] == 1 else ""))
    m, lm = res["memory"], res["lean_memory"]
    print(f"ksd_thin n={m['n']} d={m['d']} (full matrix): "
          f"peak memory {m['peak_gb']:.2f} GB in {m['seconds']:.1f} s, kept {m['kept']}")
    print(f"ksd_thin n={lm['n']} d={lm['d']} (lean path, {lm['n'] - lm['kept']} removals): "
          f"peak memory {lm['peak_gb']:.2f} GB "
          f"in {lm['seconds']:.1f} s   (target <= 2 GB)")
    for k, ok in core_targets(res).items(): print(f"  {'met    ' if ok else 'NOT met'}  {k}")

def git_commit() -> str:
    "The checkout's commit (with '+dirty' if it has uncommitted changes), or 'unknown' outside git."
    try:
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"],
                             capture_output=True, text=True, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--", "ksrl", "nbs"],
                               capture_output=True, text=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError): return "unknown"

def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m ksrl.bench", description="ksrl benchmarks (ratios measured in one run)")
    p.add_argument("what", choices=["core", "envs", "planning"],
                   help="which benchmark (planning: CEM step vs bare forward passes, 1 and 2 threads, "
                        "quiet and beside a busy process)")
    p.add_argument("--quick", action="store_true", help="small sizes (seconds, for smoke tests)")
    p.add_argument("--json", metavar="PATH", help="also write the results as JSON")
    a = p.parse_args(argv)
    if a.what == "core": res = bench_core(a.quick)
    elif a.what == "planning":
        res = bench_planning("cartpole" if a.quick else "all", steps=2 if a.quick else 20, busy=not a.quick)
    else:
        from ksrl.envs import benchmark_envs
        res = benchmark_envs()
    if a.json:
        with open(a.json, "w") as f: json.dump(dict(results=res, commit=git_commit()), f, indent=2, default=str)
    return res


# %% [markdown]
# A quick run (small sizes, so the ratios here are only indicative; the full sizes are `python -m ksrl.bench core`):

# %%
res = bench_core(quick=True)
assert all(st["same"] for st in res["stein_thin"]) and res["lean_memory"]["peak_gb"] < 2

# %% [markdown]
# At these small sizes the ratios are not the targets' (fixed per-call costs weigh more when the work is small, and the
# notebook runs beside whatever else the machine does); the targets are judged on the full sizes below.

# %% [markdown]
# ## Full-size results
#
# Saved by `.venv/bin/python -m ksrl.bench core --json results/bench/core.json` (printed output in `results/bench/core.txt`),
# one thread; rerun the command to refresh them. The run records the CPU and the load average before and after it, because
# on a shared machine the load decides how much the ratios can be trusted. Two machines have measured this engine:
#
# * **The first development machine** (the saved run of commit 56a4272, before the fused pass; its bound was 0.314 s in
#   float64). The build was 2.76× its bound in float64 and 2.17× in float32 — three thin products per block of rows
#   (inner dimension $d$), then one compiled combine loop; `stein_thin` was 16.7× (n = 2,000) and 16.1× (n = 5,000) faster
#   than `stein-thinning`; `ksd_thin` 1.18× one build; the lean path 1.94 GB at $n=100{,}000$.
# * **A 2-core AMD EPYC with AVX2 and no AVX-512** (this kind of machine saved the run below). Quiet, it measures a square
#   float64 GEMM at 38 GFLOP/s on one thread and 53 on two, and writes at 8.3 GB/s. The engine of commit 56a4272 took
#   1.65–2.53 s for the float64 IMQ build, 3.5× the one-thread bound: 1.70 s of 2.04 s was in 579 thin `torch.mm` products
#   (193 row blocks × 3), each bound by writing its $n\times n$ result (a single $n\times20\times n$ product ran at
#   15.7 GFLOP/s there, against 38 for a square one). `stein_thin` was 14.3–16.6× `stein-thinning`.
#
# The fused pass (`00_stein`) forms the three sums of each entry in cache, combines them and writes the entry once. What the
# saved run on the AMD EPYC says (numbers printed below). It ran beside other sessions' work — load average 3.9 before and
# 4.7 after, on 2 cores — so every timing is a share of a contended core, and the ratios move by ±25% between runs: in this
# run the same square GEMM measured 58 and 85 GFLOP/s in float32 a minute apart, and the sums of the IMQ and RBF builds,
# which are the same compiled loop, took 0.34 and 0.42 s.
#
# * **Build.** IMQ float64 2.04× the bound (0.882 s into a reused buffer), IMQ float32 1.95×, RBF float64 2.17×, RBF float32
#   3.26×. In the same run the torch passes (`KSRL_NUMBA=0`, the three-product path) were 3.89×, 2.34×, 2.24× and 3.10×.
#   So the target ($\le2\times$) is met for IMQ float32 only and missed narrowly (2.04×, 2.17×) or clearly (3.26×, where
#   the GEMM happened to run fast) for the rest; the aim of 1.5× is not reached. An earlier run of the same commit (load
#   5.4–6.7) gave 2.02×, 1.89×, 2.01× and 3.19×, and `bench_build` alone in quieter minutes 1.74–2.28×.
# * **Where the time goes** (the split, each phase timed alone): the three sums take 1.2–2.1× the flops at the GEMM rate,
#   the combine 0.5–1.2× torch's own vectorised `1/b, sqrt` or `exp` on cached data, the writes 1.2–2.3× one fill of the
#   matrix. The sums are the phase to work on next (the loop issues about twice the loads and fused multiply-adds it needs;
#   the GEMM keeps its operands in registers), then the writes (row segments of one panel, where a fill streams).
# * **`stein_thin`** is 261× (n = 2,000) and 84× (n = 5,000) faster than `stein-thinning`, same indices (target
#   $\ge20\times$). These ratios are inflated by the load, which slowed the reference far more than ours (2.9 s at
#   n = 2,000, against 0.18 s on the first machine); ours takes 11 and 31 ms.
# * **`ksd_thin`** removing about half costs 0.77× one fresh build (target $\le1.2\times$). The default thread count beside
#   two busy processes is 1.00× a one-thread run (one configuration against itself: the load's noise).
# * **Memory.** The lean path thins $n=100{,}000$, $d=20$ within 0.66 GB (target 2 GB); the full matrix at
#   $n=20{,}000$, $d=47$ peaks at 3.48 GB. Earlier runs reported 1.94 GB and 2.06 GB for the lean path: the child's
#   `ru_maxrss` carried the benchmark process's own peak (its $n\times n$ buffers) across fork and exec; the child's `VmHWM`
#   does not.

# %%
from pathlib import Path
import ksrl

# %%
saved = Path(ksrl.__file__).resolve().parents[1] / "results" / "bench" / "core.json"  # from the repo root
if saved.exists():
    saved_run = json.loads(saved.read_text())
    print(f"saved by commit {saved_run['commit']}")
    if "build" in saved_run["results"]: report_core(saved_run["results"])
    else: print("saved by an older version of this benchmark: rerun `python -m ksrl.bench core --json results/bench/core.json`")

# %% [markdown]
# ## Planning: 1 and 2 threads, quiet and beside a busy core
#
# `bench_planning` (described in [the planning chapter](05_planning.ipynb), its Speed section) times one CEM planning
# step at the paper's settings, whose objective rolls out a plain torch MLP of the paper's size, against a bare forward
# pass of the same network: the same number of sequential calls (iterations × horizon) on the same batch (popsize
# rows). The ratio is the planner's overhead (target $\le 1.5\times$). It is measured with 1 and 2 torch threads and, with `busy=True`,
# again while a background process spins a numpy matrix product on one core (the machine the numbers below come from
# has 2 cores), to see whether 2 threads collapse when a core is taken. `python -m ksrl.bench planning` runs the same.

# %%
#| export
_BUSY_MATMUL = "import numpy as np\na = np.random.rand(400, 400)\nwhile True: a = a @ a; a /= a.max()"

def _time_env(name: str, steps: int, hidden: int, layers: int | None) -> dict:
    t, cfg = ENVS[name], replace(CEM_DEFAULTS[name], min_var=0.0)  # min_var=0: always all iterations
    layers = layers or _MLP_LAYERS[name]
    net, rew = _bench_mlp(t.obs_dim + t.act_dim, t.obs_dim, hidden, layers), reward_fn(name, planning=True)
    step = lambda s, a: s + net(torch.cat([s, a], -1))
    s0 = torch.randn(t.obs_dim, generator=torch.Generator().manual_seed(1))
    pl, g = CEMPlanner(cfg, t.act_dim, t.action_low, t.action_high), torch.Generator().manual_seed(0)
    objective = lambda U: rollout_return(step, rew, s0, U)
    x = torch.randn(cfg.popsize, t.obs_dim + t.act_dim, generator=torch.Generator().manual_seed(2))
    def bare():
        with torch.inference_mode():
            for _ in range(cfg.iterations * cfg.horizon): net(x)
    # warm-up
    pl.plan(objective, g)
    bare()
    plan_s, bare_s = [], []
    for _ in range(steps):  # alternate, so that a change of load hits both alike
        t0 = time.perf_counter()
        pl.plan(objective, g)
        plan_s.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        bare()
        bare_s.append(time.perf_counter() - t0)
    p, b = statistics.median(plan_s), statistics.median(bare_s)
    return dict(env=name, popsize=cfg.popsize, horizon=cfg.horizon, iterations=pl.last_info["iterations"],
                hidden=hidden, layers=layers, plan_ms=1e3 * p, bare_ms=1e3 * b, ratio=p / b)

def bench_planning(env="cartpole", steps: int = 20, threads=(1, 2), busy: bool = False, hidden: int = 200,
                   layers: int | None = None) -> list[dict]:
    "Time of one CEM planning step (paper settings, MLP model) / a bare forward pass of the same calls; prints a table."
    names = list(CEM_DEFAULTS) if env == "all" else [env] if isinstance(env, str) else list(env)
    for n in names:
        if n not in CEM_DEFAULTS: raise ValueError(f"`env` must be 'all' or among {sorted(CEM_DEFAULTS)}, got {n!r}")
    if not is_int(steps) or steps < 1: raise ValueError(f"`steps` must be a positive integer, got {steps!r}")
    rows, old = [], torch.get_num_threads()
    for load in ("idle", "busy") if busy else ("idle",):
        proc = None
        if load == "busy":
            one = {k: "1" for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}
            proc = subprocess.Popen([sys.executable, "-c", _BUSY_MATMUL], env={**os.environ, **one})
            time.sleep(0.5)
        try:
            for th in threads:
                torch.set_num_threads(th)
                rows += [dict(_time_env(n, steps, hidden, layers), threads=th, load=load) for n in names]
        finally:
            torch.set_num_threads(old)
            if proc is not None:
                proc.kill()
                proc.wait()
    print(f"{'env':9} {'load':5} {'threads':>7} {'popsize x T x it':>17} "
          f"{'plan (ms)':>10} {'bare (ms)':>10} {'ratio':>6}  (target <= 1.5)")
    for r in rows:
        print(f"{r['env']:9} {r['load']:5} {r['threads']:7} {r['popsize']:>8} x {r['horizon']} x {r['iterations']} "
              f"{r['plan_ms']:10.1f} {r['bare_ms']:10.1f} {r['ratio']:6.2f}")
    return rows


# %% [markdown]
# The full measurement, not run by the tests (a `slow` cell):
#
# ```
# .venv/bin/python -c "from ksrl.bench import bench_planning; bench_planning('all', steps=20, busy=True)"
# ```
#
# We ran it twice on the 2-core development machine (torch 2.13 CPU, float32), which other sessions share: run A
# started with a 1-minute load average of 0.8; run B is the saved output of the cell below, made while two sweep
# workers and a training run of other sessions kept the load average at 5 to 6. Each entry is the median time of one
# planning step in ms, and in brackets its ratio to the bare forward passes:
#
# | env | threads | A, idle | A, busy | B, idle | B, busy |
# |---|---|---|---|---|---|
# | cartpole | 1 | 171 (1.10) | 165 (1.19) | 155 (1.22) | 303 (1.03) |
# | pendulum | 1 | 37 (1.27) | 32 (1.26) | 28 (1.35) | 75 (1.39) |
# | reacher | 1 | 359 (1.23) | 533 (1.12) | 339 (1.20) | 519 (1.17) |
# | pusher | 1 | 391 (1.27) | 775 (1.17) | 374 (1.08) | 630 (1.13) |
# | cartpole | 2 | 140 (1.18) | 490 (1.13) | 575 (1.13) | 3498 (0.68) |
# | pendulum | 2 | 49 (1.41) | 137 (2.00) | 102 (1.24) | 365 (1.37) |
# | reacher | 2 | 305 (1.32) | 653 (1.19) | 727 (1.32) | 1999 (1.45) |
# | pusher | 2 | 379 (1.16) | 2111 (1.14) | 808 (1.06) | 3081 (1.13) |
#
# What this says:
#
# * **Overhead.** With 1 thread the planner costs 1.03 to 1.39 times the bare forward passes in all 16 rows: within the
#   1.5× target. With 2 threads one row misses it (pendulum under load, 2.00 — its network and batch are the smallest,
#   popsize 100, so fixed costs weigh most) and one is below 1 (0.68: the bare passes of that row were slowed more by
#   the load than the planning steps; under such load single rows are noise).
# * **Threads.** On the quiet machine 2 threads gain little (cart-pole 171 → 140 ms, reacher 359 → 305 ms) or lose
#   (pendulum 37 → 49 ms). When the second core is taken they **collapse**: across the four columns a 2-thread step's
#   slowest time is 6.6 to 25 times its fastest (cart-pole: 140 ms idle in run A, 3.5 s busy in run B), a 1-thread step's
#   at most 2.7 times (pendulum: 28 vs 75 ms). So plan with `torch.set_num_threads(1)` on a shared machine.
# * **Absolute cost.** A cart-pole planning step takes about 0.16 s with one thread, so the planning of one 200-step
#   episode about 30 s; a pendulum step about 30 ms; a reacher or pusher step about 0.37 s (150 steps: about 55 s).

# %%
#| slow
rows = bench_planning("all", steps=20, busy=True)

# %% [markdown]
# `python -m ksrl.bench` runs `main`, once every benchmark above is defined:

# %%
#| export
# not in notebooks/nbdev
if __name__ == "__main__" and "ipykernel" not in sys.modules and not os.environ.get("IN_TEST"):
    main()
