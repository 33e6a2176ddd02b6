"""The Stein-matrix build of the engine before issue 11 (commit aca391f's ksrl/stein.py) beside this one, in one run.

    .venv/bin/python tools/compare_previous_engine.py     # n = 10,000, d = 20, one thread, fresh outputs, best of 3

KSRL_NUMBA=0 times this engine's torch passes instead of its compiled loop.
"""
import importlib.util, subprocess, sys, tempfile, time
from pathlib import Path
import torch
from ksrl.stein import stein_kernel_matrix, USE_NUMBA

OLD = "aca391f"
root = Path(__file__).resolve().parents[1]
src = subprocess.run(["git", "show", f"{OLD}:ksrl/stein.py"], cwd=root, capture_output=True, text=True, check=True).stdout
path = Path(tempfile.mkdtemp()) / "old_stein.py"; path.write_text(src)
spec = importlib.util.spec_from_file_location("old_stein", path); old = importlib.util.module_from_spec(spec)
sys.modules["old_stein"] = old; spec.loader.exec_module(old)
torch.set_num_threads(1)
n, d = 10_000, 20
for dt in (torch.float64, torch.float32):
    x = torch.randn(n, d, generator=torch.Generator().manual_seed(0), dtype=dt); s = -x
    best = {"old": float("inf"), "new": float("inf")}
    for _ in range(3):
        for key, f in (("old", lambda: old.stein_kernel_matrix(x, s, dtype=dt)), ("new", lambda: stein_kernel_matrix(x, s, dtype=dt))):
            t = time.perf_counter(); f(); best[key] = min(best[key], time.perf_counter() - t)
    print(f"{dt}: commit {OLD} {best['old']:.3f} s, this engine ({'compiled loop' if USE_NUMBA else 'torch passes'}) "
          f"{best['new']:.3f} s: {best['old'] / best['new']:.2f}x faster")
