# %% [markdown]
# # KSD, KSD thinning and Stein thinning
#
# > The kernelized Stein discrepancy of a set of points, the paper's KSD-thinning (Algorithm 2) written plainly and then fast, and Riabiz et al.'s greedy Stein thinning — each checked against closed forms, known values and the `stein-thinning` package.

# %%
#| default_exp core

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import math, numbers, os, time
import numpy as np
import torch
from ksrl.stein import (IMQ, RBF, RadialKernel, median_heuristic, stein_kernel, stein_kernel_matrix,
                        stein_row_blocks, prepare, as_points_and_scores, thread_limit, _needs_grad,
                        _not_finite, _stein_matrix, _row_blocks, _Factors, _fast_block, _plain_block, _fused_ok,
                        _panels, _tile_args, HAVE_NUMBA)
from ksrl.checks import is_real
from ksrl import stein as _stein                  # read `_stein.USE_NUMBA` at call time (KSRL_NUMBA=0, tests)
if HAVE_NUMBA: import numba

# %%
#| export
_all_ = ["IMQ", "RBF", "stein_kernel_matrix", "median_heuristic"]  # re-exported: `from ksrl.core import IMQ, ...`

# %%
import matplotlib.pyplot as plt
import pytest
from ksrl.stein import _numba_switch                # the checks compare the compiled loops with the torch passes
from scipy import integrate, special
from goodpoints import kt as gp_kt, compress as gp_compress


# %% [markdown]
# ## KSD of a set of points
#
# For points $\mathcal{W}=\{h_1,\dots,h_n\}$ and the target's score $s_p$, the paper's estimator (eq. KSD_estimate) is the
# **V-statistic**
#
# $$\mathrm{KSD}(\mathcal{W}) = \frac{1}{|\mathcal{W}|}\sqrt{\sum_{i,j\in\mathcal{W}} k_0(h_i,h_j)} .$$
#
# It is the RKHS norm of $\frac1n\sum_i k_0(h_i,\cdot)$, so the double sum is never negative; it is biased upwards
# ($\mathbb{E}\,\mathrm{KSD}_V^2 = \mathrm{KSD}^2 + \frac{1}{n}(\mathbb{E}k_0(x,x) - \mathrm{KSD}^2)$). Dropping the diagonal
# gives the **U-statistic** $\frac{1}{n(n-1)}\sum_{i\ne j}k_0(h_i,h_j)$, unbiased for the population $\mathrm{KSD}^2$, which can be
# negative. The sum is accumulated over row blocks, so memory stays $O(n\cdot\text{block})$, never $n^2$.

# %%
#| export
def stein_kernel_sum(x, score, kernel: RadialKernel = IMQ(), *, standardize=False, dtype=torch.float64, device=None):
    """(Σ_ij k0(x_i, x_j), Σ_i k0(x_i, x_i), n), accumulated over row blocks
    without forming the n×n matrix (0-d tensors when grad is needed)."""
    with thread_limit():
        xt, st, kern = prepare(x, score, kernel, standardize, dtype, device)
        grad = _needs_grad(xt, st)
        total = diag = 0.0
        for i, block in stein_row_blocks(kern, xt, st):
            total = total + (block.sum() if grad else block.sum().item())
            diag = diag + (block.diagonal(offset=i).sum() if grad else block.diagonal(offset=i).sum().item())
    if not all(math.isfinite(float(v.detach()) if torch.is_tensor(v) else v) for v in (total, diag)):
        raise _not_finite()
    return total, diag, len(xt)

def ksd(x, score, kernel: RadialKernel = IMQ(), *, standardize=False, dtype=torch.float64, device=None):
    """The paper's KSD (V-statistic): sqrt(Σ_ij k0(x_i, x_j)) / n; a float,
    or a differentiable 0-d tensor when `x` or `score` requires grad."""
    total, _, n = stein_kernel_sum(x, score, kernel, standardize=standardize, dtype=dtype, device=device)
    if torch.is_tensor(total): return total.clamp(min=0).sqrt() / n
    return math.sqrt(max(total, 0.0)) / n

def ksd_u(x, score, kernel: RadialKernel = IMQ(), *, standardize=False, dtype=torch.float64, device=None):
    """U-statistic estimate of KSD²: Σ_{i≠j} k0(x_i, x_j) / (n(n-1));
    unbiased, can be negative (a 0-d tensor when grad is needed)."""
    total, diag, n = stein_kernel_sum(x, score, kernel, standardize=standardize, dtype=dtype, device=device)
    if n < 2: raise ValueError(f"`x` needs at least 2 points for the U-statistic, got {n}")
    return (total - diag) / (n * (n - 1))


# %%
show_doc(ksd)

# %% [markdown]
# ### Known values
#
# **Diagonal.** For $p=N(0,I_d)$ ($s_p(x)=-x$) and IMQ with $c=1,\beta=-\frac12,\ell=1$: at $x=y$ the radial variable $\lVert x-y\rVert^2/\ell^2$ is 0, $\varphi=1$, $\varphi'=-\frac12$, so
# the boxed formula of `00_stein` gives $k_0(x,x)=\lVert x\rVert^2 + d$. Hence $\mathbb{E}_p[k_0(x,x)]=2d$, and since
# $\mathbb{E}[k_0(x,y)]=0$ for independent $x,y\sim p$, $\mathbb{E}[\mathrm{KSD}_V^2]=\frac{1}{n^2}\cdot n\cdot 2d = 2d/n$.

# %%
rng = np.random.default_rng(0)
for d in (1, 3, 10):
    x = rng.normal(size=(50, d))
    np.testing.assert_allclose(np.diag(stein_kernel_matrix(x, -x)), (x ** 2).sum(1) + d, rtol=1e-12)
n, reps = 100, 400
for d in (2, 5):
    vals = np.array([ksd(x, -x) ** 2 for x in rng.normal(size=(reps, n, d))])
    se = vals.std() / np.sqrt(reps)
    print(f"d={d}: mean KSD_V^2 = {vals.mean():.5f} ± {se:.5f}, theory 2d/n = {2 * d / n:.5f}")
    assert abs(vals.mean() - 2 * d / n) < 4 * se

# %% [markdown]
# **Mean shift.** First an identity for any $q$ with a score $s_q$ (and $q f\to0$ at infinity): Stein's identity *under $q$*
# says $\mathbb E_q[\mathcal A_qf]=0$, and $\mathcal A_pf-\mathcal A_qf=(s_p-s_q)^\top f$, so
# $\mathbb E_q[\mathcal A_pf]=\mathbb E_q[(s_p-s_q)^\top f]$. The three RKHS steps of `00_stein`, now with
# $\xi'(x)=(s_p-s_q)(x)\,k(x,\cdot)$, give
# $\mathrm{KSD}^2 = \mathbb{E}_{x,y\sim q}[(s_p-s_q)(x)^\top(s_p-s_q)(y)\,k(x,y)]$ (Liu, Lee & Jordan 2016, Thm 3.6).
# For data from $q=N(\mu,I)$ against the target $p=N(0,I)$, $s_p - s_q = -x + (x-\mu) = -\mu$ is constant and $x-y\sim N(0,2I)$, so
# $\mathrm{KSD}^2 = \lVert\mu\rVert^2\,\mathbb{E}_{z\sim N(0,2I)}[k(z)]$.
# For IMQ in $d=2$, $\lVert z\rVert^2\sim\mathrm{Exp}(\text{mean }4)$, and
# $\mathbb{E}(1+\lVert z\rVert^2)^{-1/2} = \int_0^\infty \tfrac14 e^{-w/4}(1+w)^{-1/2}dw = \tfrac{\sqrt\pi}{2}e^{1/4}\,\mathrm{erfc}(\tfrac12)\approx 0.54564$.
# The U-statistic of a large sample must agree (it is unbiased; its standard error is estimated from 10 independent batches):

# %%
closed = math.sqrt(math.pi) / 2 * math.exp(0.25) * special.erfc(0.5)
quad = integrate.quad(lambda w: 0.25 * math.exp(-w / 4) / math.sqrt(1 + w), 0, np.inf)[0]
mu = np.array([0.6, 0.8])  # |mu| = 1
batches = [ksd_u(x, -x) for x in (rng.normal(size=(10, 2000, 2)) + mu)]
est, se = np.mean(batches), np.std(batches) / np.sqrt(len(batches))
print(f"closed form {closed:.5f}  quadrature {quad:.5f}  U-statistic {est:.5f} ± {se:.5f}")
np.testing.assert_allclose(closed, 0.54564, atol=5e-6); np.testing.assert_allclose(quad, closed, rtol=1e-8)
assert abs(est - closed) < 4 * se + 1e-3

# %% [markdown]
# ### Check against `stein-thinning`
#
# The `stein-thinning` package (Riabiz et al.) implements the IMQ Stein kernel with $c=1,\beta=-\frac12$ and identity
# preconditioner; its kernel matrix and its cumulative KSD sequence must equal ours on random problems:

# %%
from stein_thinning.kernel import make_imq
from stein_thinning.stein import kmat, ksd as st_ksd
from stein_thinning.thinning import _make_stein_integrand
for seed in range(3):
    r = np.random.default_rng(seed)
    n, d = r.integers(20, 60), r.integers(1, 8)
    x, s = r.normal(size=(n, d)) * r.uniform(0.5, 2), r.normal(size=(n, d))
    ref_K = kmat(_make_stein_integrand(x, s, standardize=False, preconditioner="id"), n)
    np.testing.assert_allclose(stein_kernel_matrix(x, s), ref_K, rtol=1e-10, atol=1e-10)
    ref_ksd = st_ksd(_make_stein_integrand(x, s, standardize=False, preconditioner="id"), n)
    np.testing.assert_allclose([ksd(x[:m], s[:m]) for m in (1, n // 2, n)], ref_ksd[[0, n // 2 - 1, n - 1]], rtol=1e-10)
    ref_std = kmat(_make_stein_integrand(x, s, standardize=True, preconditioner="id"), n)
    np.testing.assert_allclose(stein_kernel_matrix(x, s, standardize=True), ref_std, rtol=1e-10, atol=1e-10)
    ref_med = kmat(_make_stein_integrand(x, s, standardize=False, preconditioner="med"), n)
    np.testing.assert_allclose(stein_kernel_matrix(x, s, IMQ(lengthscale="median")), ref_med, rtol=1e-10, atol=1e-10)
print("kernel matrix, KSD, standardisation and median heuristic agree with stein-thinning")


# %% [markdown]
#
# ## KSD thinning (paper Algorithm 2)
#
# After episode $k$ the dictionary $\widetilde{\mathcal D}_{k+1}=\mathcal D_k\cup\mathcal C$ is thinned: with the reference
# $\rho^2=\mathrm{KSD}^2(\widetilde{\mathcal D}_{k+1})$ (the paper calls it $\alpha^2$; we keep $\alpha$ for the budget knob of `02_budget`),
#
# ```text
# KSD-Thinning(W, eps):
#     rho2 <- KSD(W)^2
#     while |W| > min_size:
#         j <- the point whose removal leaves the smallest KSD(W \ {j})^2      # "least influential"
#         if KSD(W \ {j})^2 < rho2 + eps:  W <- W \ {j}
#         else: break
#     return W
# ```
#
# Two departures from the typeset Algorithm 2, both deliberate. (i) We add the size floor `min_size` that the theory's
# $|\mathcal D_k|\ge f(k)$ needs. (ii) The paper's loop is guarded by `while KSD(W)^2 < rho2 + eps`. For $\epsilon>0$ that guard
# is implied by the inner test (true on entry since $\mathrm{KSD}^2(\mathcal W)=\rho^2$, and after each removal by the test that allowed it),
# so the two are **equivalent for $\epsilon>0$** (checked below against an independent literal implementation). At $\epsilon=0$
# the literal guard $\rho^2<\rho^2$ fails on entry and Algorithm 2 removes nothing; here $\epsilon=0$ instead means "remove while
# the KSD stays *below* the reference", which greedy removal often achieves (it can lower the V-statistic), so `ksd_thin` with
# $\epsilon=0$ does thin. So whenever a point is removed, the result has
# $\mathrm{KSD}^2<\rho^2+\epsilon$, and unless the floor was reached, no single further removal stays within the budget.
# Ties go to the lowest index; sums over many entries are only equal up to rounding, so candidates whose sums differ by
# less than $10^{-9}\max_j|K_{jj}|$ count as tied (`tie_tolerance`). First the plainest code — a full recount for every
# candidate, $O(n^3)$ per removal:

# %%
#| export
def tie_tolerance(K) -> float:
    "Gains closer than this are ties (rounding of sums over n entries): 1e-9 · max_j |K_jj|."
    return 1e-9 * float(abs(K.diagonal()).max())

def ksd_thin_plain(x, score, eps: float, kernel: RadialKernel = IMQ(), min_size: int = 1):
    "Algorithm 2 read literally, recomputing every candidate's KSD² from the matrix (slow reference)."
    xt, st = as_points_and_scores(x, score)
    K = stein_kernel_matrix(xt, st, kernel).numpy()
    W, tol = list(range(len(K))), tie_tolerance(K)
    total = lambda idx: K[np.ix_(idx, idx)].sum()
    rho2 = total(W) / len(W) ** 2
    while len(W) > min_size:
        sums = [total(W[:p] + W[p + 1:]) for p in range(len(W))]  # Σ of the rest, for each candidate
        best = min(sums)  # the smallest KSD² after removal; ties (equal up to rounding) -> lowest index
        j = next(W[p] for p, v in enumerate(sums) if v <= best + tol)
        if best / (len(W) - 1) ** 2 < rho2 + eps: W.remove(j)
        else: break
    return np.array(W, dtype=np.int64)


# %% [markdown]
# ### The fast version: row sums
#
# Let $K$ be the Stein kernel matrix of $\mathcal W$, $\Sigma=\sum_{i,j\in\mathcal W}K_{ij}$ and $r_i=\sum_{j\in\mathcal W}K_{ij}$.
# Removing $j$ removes row $j$ and column $j$, which share the entry $K_{jj}$:
#
# $$\Sigma_{\setminus j} = \Sigma - 2r_j + K_{jj}, \qquad \mathrm{KSD}^2(\mathcal W\setminus\{j\}) = \frac{\Sigma - 2r_j + K_{jj}}{(|\mathcal W|-1)^2}.$$
#
# All candidates share the denominator, so the least influential point is $\arg\max_j\,g_j$ with $g_j = 2r_j - K_{jj}$: $O(n)$.
# After removing $j^\star$, every remaining row sum loses one entry, $r_i \leftarrow r_i - K_{ij^\star}$, so the cached gains lose
# **twice** that entry, $g_i \leftarrow g_i - 2K_{ij^\star}$ (the public KSD-Thinning code subtracts it from its cached $2r-K_{jj}$
# only once, and drifts), and $g_{j^\star}\leftarrow-\infty$ marks the removed point. Each removal is
# $O(n)$; the total is one kernel-matrix build $O(n^2d)$ plus $O(n)$ per removal, instead of $O(n^3)$ per removal.
#
# `ksd_thin` builds the matrix once (`00_stein`) and runs this loop. When the $n\times n$ matrix would not fit in memory
# it takes a *lean path* instead — row sums by blocks, each removed point's row recomputed in $O(nd)$ — that selects
# the same points; it is engineering, described and checked in [the appendix](#appendix-the-lean-path-and-the-rows).

# %%
#| export
def _check_eps(eps):
    if not is_real(eps) or not math.isfinite(eps) or eps < 0:
        raise ValueError(f"`eps` must be a finite number >= 0, got {eps!r}")

def _check_int(name, v, lo, hi=None):
    if not isinstance(v, numbers.Integral) or isinstance(v, (bool, np.bool_)) or v < lo or (hi is not None and v > hi):
        raise ValueError(f"`{name}` must be an integer in [{lo}, {hi if hi is not None else 'inf'}], got {v!r}")

def _removals(gain, total, n, row, eps, min_size, tol):
    "The removal loop on float64 gains: `row(j)` gives row j of K; returns (kept mask as gains > -inf, total, size)."
    rho2, size = total / n ** 2, n
    if gain.device.type == "cpu":                          # numpy: a few µs per step instead of torch's per-op overhead
        g = gain.numpy()
        while size > min_size:
            # ties (up to rounding) -> lowest index
            j = int(g.argmax())
            cut = g[j] - tol
            if j:
                first = int(np.argmax(g[:j] >= cut))
                j = first if g[first] >= cut else j
            new_total = total - g[j]
            if not new_total / (size - 1) ** 2 < rho2 + eps: break
            rj = row(j)
            rj = rj.numpy() if torch.is_tensor(rj) else rj
            # every r_i loses K_ij, so every g_i loses 2 K_ij
            g -= rj
            g -= rj
            g[j] = -math.inf                               # j is gone
            total, size = new_total, size - 1
        return torch.from_numpy(g), total, size
    while size > min_size:
        j = int(torch.argmax(gain.ge(gain.max() - tol).view(torch.int8)))
        new_total = total - gain[j].item()
        if not new_total / (size - 1) ** 2 < rho2 + eps: break
        gain.sub_(row(j).double(), alpha=2)
        gain[j] = -math.inf
        total, size = new_total, size - 1
    return gain, total, size

def thin_kernel_matrix(K: torch.Tensor, eps: float, min_size: int = 1, row_sums=None):
    "KSD thinning on a precomputed Stein kernel matrix `K` (not modified); returns (kept indices, KSD² of kept)."
    n = len(K)
    with torch.inference_mode():
        r = (K.sum(1) if row_sums is None else row_sums).double()
        gain = 2 * r - K.diagonal().double()               # g_j = 2 r_j - K_jj: how much removing j lowers Σ
        if not torch.isfinite(gain).all(): raise _not_finite("Stein kernel matrix entries")
        Kn = K.numpy() if K.device.type == "cpu" else None         # numpy rows: no per-step torch indexing
        gain, total, size = _removals(gain, r.sum().item(), n,
                                      (lambda j: Kn[j]) if Kn is not None else (lambda j: K[j]),
                                      eps, min_size, tie_tolerance(K))
    return _kept(gain, min_size), total / size ** 2

def _kept(gain, min_size) -> np.ndarray:
    "Ascending int64 indices of the points not removed (finite gain); an error if fewer than `min_size` survive."
    keep = torch.isfinite(gain).nonzero().flatten().cpu().numpy().astype(np.int64)
    if len(keep) < min(min_size, len(gain)):
        raise RuntimeError(f"KSD thinning kept {len(keep)} points, fewer than `min_size` {min_size}")
    return keep

def _available_bytes() -> int:
    "Memory available to this process now (Linux MemAvailable; else half the physical memory)."
    try:
        for line in open("/proc/meminfo"):
            if line.startswith("MemAvailable:"): return int(line.split()[1]) * 1024
    except OSError: pass
    try: return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2
    except (ValueError, OSError, AttributeError): return 2**31

def ksd_thin(x, score, eps: float, kernel: RadialKernel = IMQ(), min_size: int = 1, *, standardize: bool = False,
             dtype=torch.float64, device=None, max_matrix_bytes: int | None = None, threads: int | None = None):
    """Indices (ascending int64) of the points KSD thinning keeps: remove least-influential points while
    KSD² < ρ² + eps. ρ² = ksd(x, score)**2 is the KSD² of all the points; `eps` >= 0 is an *absolute* amount of KSD²
    (take a fraction of ρ², e.g. eps=0.05 * ksd(x, score)**2); at least `min_size` points are kept. The n×n matrix
    is built when it fits `max_matrix_bytes` (default: half the memory available now); otherwise the lean path
    (row sums by blocks, rows recomputed) gives the same selection in O(n) memory. `threads`: torch threads for the
    call (default `THREADS`, 1)."""
    with thread_limit(threads):
        xt, st, kern = prepare(x, score, kernel, standardize, dtype, device)
        _check_eps(eps)
        _check_int("min_size", min_size, 1, len(xt))
        limit = _available_bytes() // 2 if max_matrix_bytes is None else max_matrix_bytes
        if len(xt) ** 2 * xt.element_size() > limit: return _thin_lean(kern, xt, st, eps, min_size)[0]   # appendix
        K, r = _stein_matrix(xt, st, kern, row_sums=True)
        return thin_kernel_matrix(K, eps, min_size, row_sums=r)[0]


# %%
show_doc(ksd_thin)


# %% [markdown]
# ### Check: fast = plain, and the guarantees hold
#
# On fresh random problems (random $n$, $d$, $\epsilon$, floor, kernel; targets a standard normal with samples that are
# shifted and scaled so that thinning has something to do), the fast version must keep exactly the plain version's points:

# %%
def random_problem(r):
    n, d = int(r.integers(5, 40)), int(r.integers(1, 5))
    x = r.normal(size=(n, d)) * r.uniform(0.5, 2.0) + r.normal(size=d) * r.uniform(0, 1)
    kern = [IMQ(), IMQ(c=0.8, beta=-0.3, lengthscale=1.5), RBF(lengthscale=1.2)][int(r.integers(3))]
    rho2 = ksd(x, -x, kern) ** 2
    eps = float(r.choice([0.0, 0.01, 0.1, 1.0, 10.0])) * rho2
    return x, -x, eps, kern, int(r.integers(1, n + 1))

r = np.random.default_rng(42)
sizes = []
for trial in range(60):
    x, s, eps, kern, floor = random_problem(r)
    fast, plain = ksd_thin(x, s, eps, kern, floor), ksd_thin_plain(x, s, eps, kern, floor)
    np.testing.assert_array_equal(fast, plain)
    sizes.append((len(x), len(fast)))
print(f"60 random problems: identical selections; kept {sum(k for _, k in sizes)} of {sum(n for n, _ in sizes)} points")

# %% [markdown]
# Ties: duplicated points have equal gains only up to rounding (BLAS treats rows at block edges differently, and the
# updates accumulate), which is why both versions use `tie_tolerance`. Two copies of an outlier (rows 3 and 7) — the first
# removal must take row 3 — and fast must equal plain on samples made of many exact duplicates:

# %%
r = np.random.default_rng(5)
x = r.normal(size=(10, 2)); x[3] = x[7] = [4.0, -3.0]
first = ksd_thin(x, -x, eps=1e6, min_size=9)
np.testing.assert_array_equal(first, np.delete(np.arange(10), 3))
np.testing.assert_array_equal(ksd_thin_plain(x, -x, eps=1e6, min_size=9), first)
for trial in range(40):
    base = r.normal(size=(int(r.integers(3, 10)), 2)) * 1.5
    x = base[r.integers(0, len(base), size=int(r.integers(4, 20)))]  # many exact duplicates
    eps, floor = float(r.choice([0.0, 0.1, 1.0])) * ksd(x, -x) ** 2, int(r.integers(1, len(x) + 1))
    np.testing.assert_array_equal(ksd_thin(x, -x, eps, min_size=floor), ksd_thin_plain(x, -x, eps, min_size=floor))


# %% [markdown]
# ### Check: the paper's Algorithm 2, read literally and independently
#
# `ksd_thin_plain` shares the package's reading of Algorithm 2, so fast = plain cannot catch a misreading. Here is a literal
# transcription written apart from both — the `while` guard as typeset, no floor (it stops at one point), no tie tolerance,
# its kernel from the per-pair closed form `stein_kernel` rather than the matrix code. On random problems with $\epsilon>0$ it must
# keep exactly what `ksd_thin` keeps; at $\epsilon=0$ it keeps everything, while `ksd_thin` does not:

# %%
def ksd_thin_paper(x, score, eps, kernel=IMQ()):
    "Algorithm 2 as typeset: while KSD(W)² < α² + ε, remove the least influential point if that stays < α² + ε."
    X, S = torch.as_tensor(x, dtype=torch.float64), torch.as_tensor(score, dtype=torch.float64)
    K = stein_kernel(kernel, X[:, None], X[None], S[:, None], S[None]).numpy()
    ksd2 = lambda W: K[np.ix_(W, W)].mean()          # Σ_{i,j ∈ W} k0 / |W|²
    W = list(range(len(K))); alpha2 = ksd2(W)
    while ksd2(W) < alpha2 + eps and len(W) > 1:
        after = [ksd2(W[:p] + W[p + 1:]) for p in range(len(W))]
        p = int(np.argmin(after))
        if after[p] < alpha2 + eps: del W[p]
        else: break
    return np.array(W, dtype=np.int64)

r = np.random.default_rng(8)
same, zero_removes = 0, 0
for trial in range(120):
    x, s, _, kern, _ = random_problem(r)
    eps = float(r.choice([0.01, 0.1, 1.0, 10.0])) * ksd(x, s, kern) ** 2
    same += np.array_equal(ksd_thin_paper(x, s, eps, kern), ksd_thin(x, s, eps, kern, min_size=1))
for trial in range(60):
    x, s, _, kern, _ = random_problem(r)
    assert len(ksd_thin_paper(x, s, 0.0, kern)) == len(x)          # literal: nothing at eps = 0
    zero_removes += len(ksd_thin(x, s, 0.0, kern)) < len(x)
print(f"eps > 0: literal Algorithm 2 = ksd_thin on {same} of 120 problems;  eps = 0: literal removes nothing, ksd_thin removes points on {zero_removes} of 60")
assert same == 120 and zero_removes > 30

# %% [markdown]
# ### A worked example: six points
#
# Five points from $p=N(0,1)$ and one at $x=3.5$, floor 2. Each step prints the gains $g_j=2r_j-K_{jj}$ (removed points:
# $-\infty$), the point removed, and the KSD² it leaves against the budget $\rho^2+\epsilon$. Thinning stops for one of two
# reasons, and the example shows both: with a tight budget, $\epsilon=0.1\,\rho^2$, the *budget* stops it at three points,
# above the floor; with a loose one, $\epsilon=5\rho^2$, every removal is within budget and the *floor* stops it at two:

# %%
x6 = np.array([[-1.1], [-0.4], [0.1], [0.7], [1.3], [3.5]]); s6 = -x6
K6 = torch.from_numpy(stein_kernel_matrix(x6, s6))
rho2_6 = K6.sum().item() / 36
print("K =\n", K6.numpy().round(3))
print(f"rho² = {rho2_6:.4f}")

def walk(eps, floor):
    "Algorithm 2 on the six points, step by step; returns the kept indices and what stopped it."
    gain, total, size = 2 * K6.sum(1) - K6.diagonal(), K6.sum().item(), 6
    print(f"eps = {eps / rho2_6:g} rho², floor {floor}: budget rho² + eps = {rho2_6 + eps:.4f}")
    stop = "floor"
    while size > floor:
        j = int(torch.argmax(gain))
        new_total = total - gain[j].item()
        after = new_total / (size - 1) ** 2
        ok = after < rho2_6 + eps
        print(f"  gains {np.array2string(gain.numpy(), precision=3, floatmode='fixed')} -> x={x6[j, 0]:+.1f}: "
              f"KSD² after {after:.4f}", "(within budget: removed)" if ok else "(over budget: stop)")
        if not ok:
            stop = "budget"
            break
        gain.sub_(K6[j], alpha=2)
        gain[j] = -math.inf
        total, size = new_total, size - 1
    kept = torch.isfinite(gain).nonzero().flatten().numpy()
    print(f"  kept x = {x6[kept, 0]}: stopped by the {stop}")
    np.testing.assert_array_equal(kept, ksd_thin(x6, s6, eps, min_size=floor))   # the package agrees
    return kept, stop

kept_b, stop_b = walk(0.1 * rho2_6, floor=2)
kept_f, stop_f = walk(5 * rho2_6, floor=2)
assert stop_b == "budget" and len(kept_b) == 3                 # the tight budget stops above the floor
assert stop_f == "floor" and len(kept_f) == 2                  # the loose one reaches the floor ...
assert len(ksd_thin(x6, s6, 5 * rho2_6, min_size=1)) == 1      # ... which alone stopped it
assert 5 not in kept_b and 5 not in kept_f                     # the far point goes first


# %%
def check_guarantees(x, s, eps, kern, floor, keep):
    K = stein_kernel_matrix(x, s, kern)
    rho2 = K.sum() / len(x) ** 2
    ksd2 = lambda idx: K[np.ix_(idx, idx)].sum() / len(idx) ** 2
    assert np.all(np.diff(keep) > 0) and keep.dtype == np.int64 and len(keep) >= floor
    if len(keep) < len(x): assert ksd2(keep) < rho2 + eps + 1e-12 * abs(rho2)
    if len(keep) > floor:  # no single further removal fits the budget
        assert all(ksd2(np.delete(keep, p)) >= rho2 + eps - 1e-12 * abs(rho2) for p in range(len(keep)))

for trial in range(60):
    x, s, eps, kern, floor = random_problem(r)
    check_guarantees(x, s, eps, kern, floor, ksd_thin(x, s, eps, kern, floor))

# %% [markdown]
# The engineering behind `ksd_thin` and `stein_thin` — the lean path for dictionaries whose matrix does not fit in
# memory, the compiled rows, their float32 accuracy, shifts, overflow and gradients — is in
# [the appendix](#appendix-the-lean-path-and-the-rows), where each is checked to give the same selections as the code
# above.

# %% [markdown]
# ## Greedy Stein thinning (Riabiz et al. 2022)
#
# The other direction: instead of removing points, *select* $m$ points greedily, each step the one that minimises the
# KSD of the selection so far (with replacement — a point may be chosen again):
#
# $$\pi_t = \arg\min_i\Big[k_0(x_i,x_i) + 2\sum_{t'<t}k_0(x_i,x_{\pi_{t'}})\Big].$$
#
# The bracket is the increment of $t^2\,\mathrm{KSD}^2$: with $\Sigma_t=\sum_{a,b\le t}k_0(x_{\pi_a},x_{\pi_b})$, adding $x_i$ at step $t$ gives
# $\Sigma_t=\Sigma_{t-1}+k_0(x_i,x_i)+2\sum_{t'<t}k_0(x_i,x_{\pi_{t'}})$, and since $\mathrm{KSD}^2_t=\Sigma_t/t^2$ has the same denominator for
# every candidate, minimising the bracket minimises the new KSD. *With replacement* because the selection is an empirical
# measure: choosing a point twice doubles its weight, which is how a small selection puts more mass where $p$ has more mass
# than the candidates happen to (the greedy step would otherwise be forced onto worse points once the best are used), and it
# is the algorithm whose convergence Riabiz et al. prove.
#
# Keeping the bracket as a running vector, each step adds one row of $K$. Rows are computed on demand, $O(nd)$ per
# step (`_row_function` below), which beats building the $n\times n$ matrix unless $m$ is a
# sizeable fraction of $n$ (then the matrix is built once, if it fits `max_matrix_bytes`).

# %% [markdown]
# Rows on demand come from `_row_function`: with numba, the fused pass of the matrix build (`00_stein`) run for one row;
# without it, three products against the fast build's factors. The greedy step adds twice the row and finds the next
# minimum in one compiled pass (`_add_twice_argmin`; numpy without numba). The appendix checks the rows against the
# matrix build.

# %%
#| export
if HAVE_NUMBA:
    @numba.njit(cache=True, nogil=True, error_model="numpy")
    def _add_twice_argmin(a, r):
        "a <- a + 2 r (2 r is exact: one rounding, as numpy's a + 2 * r), and the first index of the new minimum."
        best, at = math.inf, 0
        for i in range(a.shape[0]):
            a[i] += 2.0 * r[i]
            if a[i] < best: best, at = a[i], i
        return at

def _add_twice_argmin_numpy(a, r):
    "What `_add_twice_argmin` computes, with numpy (numba missing or KSRL_NUMBA=0)."
    a += 2 * r
    return int(a.argmin())

def _row_function(kern, xt, st, numpy: bool = False):
    """j -> row j of the Stein kernel matrix of (xt, st), recomputed in O(nd) (a reused buffer: use it before the
    next call). `numpy=True` (CPU): j, out=None -> the row as a numpy array, written into `out` when given (no torch
    round trip)."""
    c = xt.mean(0)
    xc = xt - c
    if _fused_ok(xt, st) and type(kern) in (IMQ, RBF):    # the fused pass of the matrix build, for one row
        X, S, pan = xc.contiguous().numpy(), st.contiguous().numpy(), _panels(xc, st)
        imq, consts = _tile_args(kern, X.shape[1], X.dtype.type)
        buf, rs = np.empty(len(xt), dtype=X.dtype), np.zeros(1)
        def f(j, out=None):
            o = buf if out is None else out
            rs[0] = 0.0
            _stein._tiles(X, S, pan, o.reshape(1, -1), rs, j, j + 1, imq, consts, 0)
            if not math.isfinite(rs[0]):   # the row's sum: finite iff every entry is (up to overflow of the sum)
                raise _not_finite()
            return o
        return f if numpy else (lambda j: torch.from_numpy(f(j)))
    if type(kern) not in (IMQ, RBF): g = lambda j: _plain_block(kern, xc[j:j + 1], st[j:j + 1], xc, st)[0]
    else:
        L, R = _Factors(kern, xc, st, right=False), _Factors(kern, xc, st, right=True)
        B, T1, T2 = (torch.empty(1, len(xt), dtype=xt.dtype, device=xt.device) for _ in range(3))
        g0 = lambda j: _fast_block(kern, L, R, j, j + 1, B, T1, T2)[0]
        def g(j):
            row = g0(j)
            if not math.isfinite(row.sum().item()): raise _not_finite()
            return row
    if not numpy: return g
    return lambda j, out=None: g(j).numpy() if out is None else np.copyto(out, g(j).numpy()) or out


# %%
#| export
def stein_thin(x, score, m: int, kernel: RadialKernel = IMQ(), *, standardize: bool = False,
               dtype=torch.float64, device=None, max_matrix_bytes: int = 2**30, threads: int | None = None):
    "Riabiz et al.'s greedy Stein thinning: `m` indices (int64, selection order, with replacement)."
    with thread_limit(threads):
        xt, st, kern = prepare(x, score, kernel, standardize, dtype, device)
        _check_int("m", m, 1)
        n = len(xt)
        # a full matrix pays off when the steps revisit many rows; rows on demand cost O(nd) each and are cached
        full = m > n // 4 and n * n * xt.element_size() <= max_matrix_bytes
        with torch.inference_mode():
            cpu = xt.device.type == "cpu"                     # CPU: numpy rows, a few µs of overhead per step
            if full:
                K = _stein_matrix(xt, st, kern)[0]
                Kn = K.numpy() if cpu else None
                row = (lambda j: Kn[j]) if cpu else (lambda j: K[j])
            else:
                fresh, cache = _row_function(kern, xt, st, numpy=cpu), {}
                cap = max(1, max_matrix_bytes // (n * xt.element_size()))
                np_dtype = xt.numpy().dtype if cpu else None
                def row(j):
                    if j not in cache:
                        if len(cache) >= cap: return fresh(j)
                        # written in place
                        cache[j] = fresh(j, np.empty(n, dtype=np_dtype)) if cpu else fresh(j).clone()
                    return cache[j]
            acc = stein_kernel(kern, xt, xt, st, st).double()  # the diagonal k0(x_i, x_i)
            if not math.isfinite(acc.sum().item()):   # a finite sum: every entry finite (no overflow in float64)
                raise _not_finite()
            idx = np.empty(m, dtype=np.int64)
            if cpu:                                          # first minimum: ties -> lowest index
                step = _add_twice_argmin if _stein.USE_NUMBA else _add_twice_argmin_numpy
                a = acc.numpy()
                j = int(a.argmin())
                for t in range(m):
                    idx[t] = j
                    # a + 2 k0(x_j, .), one rounding as in the reference; next argmin
                    j = step(a, row(j))
            else:
                for t in range(m):
                    idx[t] = j = int(torch.argmin(acc))
                    acc.add_(row(j).double(), alpha=2)
    return idx


# %% [markdown]
# ### Check: the same indices as `stein_thinning.thin`
#
# With IMQ($c=1,\beta=-\frac12,\ell=1$), no standardisation and the identity preconditioner, our selection must equal the
# package's, index for index, on several random problems — the full-matrix path and the on-demand rows, compiled and (`KSRL_NUMBA=0`) from the product factors:

# %%
from stein_thinning.thinning import thin as st_thin
for seed in range(5):
    r = np.random.default_rng(100 + seed)
    n, d, m = int(r.integers(50, 300)), int(r.integers(1, 10)), int(r.integers(5, 40))
    x = r.normal(size=(n, d)) * 1.3 + 0.4
    s = -x / 1.5
    ref = st_thin(x, s, m, standardize=False, preconditioner="id").astype(np.int64)
    np.testing.assert_array_equal(stein_thin(x, s, m), ref)
    np.testing.assert_array_equal(stein_thin(x, s, m, max_matrix_bytes=0), ref)
    with _numba_switch(False):                         # the product-factor rows (KSRL_NUMBA=0) select the same
        np.testing.assert_array_equal(stein_thin(x, s, m, max_matrix_bytes=0), ref)
    np.testing.assert_array_equal(stein_thin(x, s, n // 3 + 1), st_thin(x, s, n // 3 + 1, standardize=False, preconditioner="id"))
    np.testing.assert_array_equal(stein_thin(x, s, m, standardize=True),
                                  st_thin(x, s, m, standardize=True, preconditioner="id").astype(np.int64))
print("stein_thin selects the same indices as stein_thinning.thin on 5 random problems")
with pytest.raises(ValueError, match="`m`"): stein_thin(x, s, 0)
for on in (True, False):                             # rows that overflow while the diagonal does not: an error, not wrong indices
    with _numba_switch(on), pytest.raises(ValueError, match="overflowed"): stein_thin(x * 1e80, -x * 1e80, 10)

# %% [markdown]
# ## Pictures: which points thinning keeps
#
# A 2-D target $p=N(0,\Sigma)$ with correlation 0.8, 400 points thinned with a budget of 5% of their own $\rho^2$ and a
# floor of 100 points. Left: a sample from $p$. Middle: the same sample with 10% outliers from a far-away blob. Right:
# greedy Stein thinning selects 40 points from the contaminated sample.

# %%
Sig = np.array([[1.0, 0.8], [0.8, 1.0]]); P = np.linalg.inv(Sig)
kappa = np.trace(P) + 2           # E_p k0(x, x) = E|P x|² + d = tr(P) + d for IMQ(1, -1/2, 1)
r = np.random.default_rng(7)
clean = r.multivariate_normal(np.zeros(2), Sig, size=400)
dirty = np.vstack([clean[:360], r.normal(size=(40, 2)) * 0.4 + np.array([3.0, -2.5])])
fig, axes = plt.subplots(1, 4, figsize=(18, 4.2))
res = {}
for ax, pts, title in ((axes[0], clean, "sample from p"), (axes[1], dirty, "10% outliers")):
    sc = -pts @ P
    rho = ksd(pts, sc)
    keep = ksd_thin(pts, sc, eps=0.05 * rho ** 2, min_size=100)
    res[title] = (rho, len(keep), ksd(pts[keep], sc[keep]))
    ax.scatter(*pts.T, s=6, c="lightgray", label=f"all {len(pts)}: KSD {rho:.3f}")
    ax.scatter(*pts[keep].T, s=10, c="C0", label=f"kept {len(keep)}: KSD {ksd(pts[keep], sc[keep]):.3f}")
    ax.set(title=f"KSD thinning, {title}", aspect="equal"); ax.legend(loc="upper left", fontsize=8)
    print(f"{title}: kept {len(keep)} of {len(pts)}, KSD {rho:.4f} -> {res[title][2]:.4f}")
    if pts is dirty:
        out_kept = np.isin(np.arange(360, 400), keep).sum()
        print(f"  outliers kept: {out_kept} of 40")
        assert out_kept == 0 and res[title][2] < 0.5 * rho
sel = stein_thin(dirty, -dirty @ P, 40)
assert not np.isin(sel, np.arange(360, 400)).any()
axes[2].scatter(*dirty.T, s=6, c="lightgray")
axes[2].scatter(*dirty[sel].T, s=14, c="C3", label=f"Stein thinning, m=40 ({len(set(sel.tolist()))} distinct)")
axes[2].set(title="greedy Stein thinning, 10% outliers", aspect="equal"); axes[2].legend(loc="upper left", fontsize=8)
# the reference: KSD of m i.i.d. points from p, against thinning the clean sample down to m
ms = [25, 50, 100, 200, 400]
iid = {m: np.array([ksd(z, -z @ P) for z in r.multivariate_normal(np.zeros(2), Sig, size=(200, m))]) for m in ms}
thinned = {m: ksd(clean[k], -clean[k] @ P) for m in ms for k in [ksd_thin(clean, -clean @ P, eps=1e9, min_size=m)]}
axes[3].fill_between(ms, [np.quantile(iid[m], 0.1) for m in ms], [np.quantile(iid[m], 0.9) for m in ms], color="C7", alpha=0.3,
                     label="m i.i.d. points: 10–90%")
axes[3].plot(ms, [np.median(iid[m]) for m in ms], "C7", label="m i.i.d. points: median")
axes[3].plot(ms, np.sqrt(kappa / np.array(ms)), "k:", label=r"$\sqrt{\bar{k}_0/m}$, $\bar{k}_0=\mathbb{E}_p k_0(x,x)$")
axes[3].plot(ms[:-1], [thinned[m] for m in ms[:-1]], "C0o-", label="the clean sample (400) thinned to m")
axes[3].plot([400], [res["sample from p"][0]], "C0x", ms=9, label="the clean sample itself")
axes[3].set(xscale="log", yscale="log", xlabel="points m", ylabel="KSD", title="thinning vs i.i.d. at equal size")
axes[3].set_xticks(ms, [str(m) for m in ms]); axes[3].xaxis.set_minor_formatter(plt.NullFormatter())
axes[3].set_ylim(0.012, 1.0); axes[3].legend(fontsize=7, loc="lower left")
plt.tight_layout(); plt.show()
print(f"sqrt(kappa/400) = {np.sqrt(kappa / 400):.3f};  i.i.d. 400: median KSD {np.median(iid[400]):.3f}, seed 7's clean sample {res['sample from p'][0]:.3f} "
      f"(share of i.i.d. draws at least as large: {np.mean(iid[400] >= res['sample from p'][0]):.2f})")
print("m:", ms[:-1], "\nthinned KSD:", [round(thinned[m], 3) for m in ms[:-1]], "\ni.i.d. median:", [round(float(np.median(iid[m])), 3) for m in ms[:-1]])
for m in ms[:-1]: assert thinned[m] < np.quantile(iid[m], 0.1)      # greedy removal beats 90% of i.i.d. sets of the same size


# %% [markdown]
# **What the panels show.** The outliers have a large $k_0(x,x)$ and are the first to go, so the contaminated set's KSD
# drops sharply (middle: 1.909 → 0.056). But the clean panel ends just as low (0.301 → 0.065) — so removing outliers is not the main effect. The
# fourth panel says what is: a set of $m$ points *chosen* by greedy removal has a far smaller KSD than $m$ i.i.d. points
# from $p$ itself (whose KSD follows $\sqrt{\bar k_0/m}$), at every $m$. The selection cancels the sample's fluctuations:
# like kernel herding (which *adds* points greedily), greedy removal keeps points whose errors cancel; an i.i.d. sample cannot. Note also that seed 7's clean sample is an atypical draw: its KSD is
# larger than most i.i.d. samples of 400 (printed above). (Without the floor the contaminated sample would be thinned to a
# handful of points: its reference $\rho^2$ is so large that almost any subset stays within the budget — the budget is relative
# to the dictionary being thinned.) Greedy Stein thinning (right) avoids the outliers too.

# %% [markdown]
# ## Speed and memory
#
# `python -m ksrl.bench core` (see `ksrl.bench`) measures, in one run on the same machine: the Stein kernel matrix build
# against the machine's bound (target $\le2\times$), `ksd_thin` on $n=10{,}000$, $d=20$ removing about half (target: at most
# $1.2\times$ one build), `stein_thin` against `stein_thinning.thin` at $n=2{,}000$ and $5{,}000$, $m=200$ (target: at least $20\times$,
# same indices), the default threads beside busy processes, and peak memory (the lean path at $n=100{,}000$: target 2 GB).
# A small version runs here:

# %%
#| export
def time_call(f, *args, repeat=3, **kw):
    "Best wall-clock time of `repeat` calls of f(*args, **kw), and the last result."
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = f(*args, **kw)
        best = min(best, time.perf_counter() - t0)
    return best, out

def bench_thin(n=10_000, d=20, seed=0, repeat=3):
    """Time one Stein-kernel-matrix build against ksd_thin removing
    about half the points (interleaved, best of `repeat`)."""
    r = np.random.default_rng(seed)
    x = torch.from_numpy(r.normal(size=(n, d)))
    s = -x
    rho2 = ksd(x, s) ** 2
    t_build = t_thin = math.inf
    for _ in range(repeat):  # interleaved, so that a burst of load on a shared machine hits both
        t, K = time_call(stein_kernel_matrix, x, s, repeat=1)
        t_build = min(t_build, t)
        del K
        # eps = rho² removes about half: greedy removal keeps KSD² low until the set is small
        t, keep = time_call(ksd_thin, x, s, rho2, repeat=1)
        t_thin = min(t_thin, t)
    return dict(n=n, d=d, build_s=t_build, thin_s=t_thin, ratio=t_thin / t_build, kept=len(keep))

def bench_stein_thin(n=2_000, d=20, m=200, seed=0, repeat=3):
    "Time stein_thin against stein_thinning.thin on the same input; returns a dict with the speed-up."
    from stein_thinning.thinning import thin as reference
    r = np.random.default_rng(seed)
    x = r.normal(size=(n, d))
    s = -x
    t_ours, ours = time_call(stein_thin, x, s, m, repeat=repeat)
    t_ref, ref = time_call(reference, x, s, m, standardize=False, preconditioner="id", repeat=repeat)
    return dict(n=n, d=d, m=m, ours_s=t_ours, ref_s=t_ref, speedup=t_ref / t_ours,
                same=bool(np.array_equal(ours, ref.astype(np.int64))))


# %%
threads = torch.get_num_threads(); torch.set_num_threads(1)   # one thread: the numbers do not depend on other processes' load
try:
    small = bench_thin(n=2000, d=20, repeat=3)
    small_st = bench_stein_thin(n=500, d=20, m=50, repeat=3)
finally: torch.set_num_threads(threads)
removed = small["n"] - small["kept"]
per_removal_us = (small["thin_s"] - small["build_s"]) / removed * 1e6
print(f"n = 2,000, d = 20, 1 thread: build {small['build_s'] * 1e3:.1f} ms, ksd_thin {small['thin_s'] * 1e3:.1f} ms "
      f"(ratio {small['ratio']:.2f}), {removed} removals at {per_removal_us:.0f} µs each")
print(f"stein_thin n = 500, m = 50: {small_st['speedup']:.1f}x faster than stein-thinning, same indices: {small_st['same']}")
assert small_st["same"]
assert per_removal_us < 200      # a numpy step of a few µs, not a millisecond: the overhead is per removal, not per entry


# %% [markdown]
# At this small size the ratio can exceed the $1.2\times$ target, and that is expected: the build is $O(n^2d)$, but the removal
# loop (numpy on the CPU: an `argmax`, the tie test and two row updates) pays a fixed cost per removal, 12–15 µs in three runs on
# this machine (printed above), about $n/2$ times, which the build does not amortise until $n$ is large.
# The target is for $n=10{,}000$ and is measured by `python -m ksrl.bench core`.

# %% [markdown]
# ## Against kernel thinning and Compress++ (`goodpoints`)
#
# Kernel thinning (Dwivedi & Mackey) and Compress++ (Shetty, Dwivedi & Mackey) compress a sample with guarantees on the
# kernel discrepancy of the result. Run with the Stein kernel $k_0$ as both the split and the swap kernel, and with the swap
# step aimed at $p$ rather than at the sample (`meanK = 0`, because $\mathbb E_{y\sim p}k_0(x,y)=0$: the "target-directed"
# variant), they minimise the same KSD as the two greedy methods above. The sample: a burn-in-biased chain for
# $p=N(0,I_2)$ (an AR(1) chain with coefficient 0.95 started at $(6,-6)$), $n=2^{12}$, compressed to $\sqrt n=64$ points by
# each method; i.i.d. random subsets of the same size for reference. Seed 0, one thread.

# %%
def burn_in_chain(n, d=2, rho=0.95, start=6.0, seed=0):
    "An AR(1) chain with stationary law N(0, I_d), started far away at (start, -start, ...)."
    r = np.random.default_rng(seed); x = np.empty((n, d)); x[0] = start * np.resize([1.0, -1.0], d)
    for t in range(1, n): x[t] = rho * x[t - 1] + math.sqrt(1 - rho ** 2) * r.normal(size=d)
    return x

def compare_coresets(n=2**12, d=2, seed=0):
    "KSD and time of stein_thin, ksd_thin, target-directed kernel thinning and Compress++ at size sqrt(n), and of random subsets."
    x = burn_in_chain(n, d, seed=seed); s = -x; m = int(math.isqrt(n))
    k0 = lambda y, X: stein_kernel(IMQ(), np.atleast_2d(y)[:, :d], X[:, :d], np.atleast_2d(y)[:, d:], X[:, d:])   # rows are [x, s]
    XS = np.hstack([x, s])
    runs = {"stein_thin": lambda: stein_thin(x, s, m),
            "ksd_thin (floor m)": lambda: ksd_thin(x, s, 1e12, min_size=m),
            "kernel thinning": lambda: gp_kt.thin(XS, int(math.log2(n // m)), k0, k0, seed=seed, meanK=np.zeros(n)),
            "Compress++ (g=1)": lambda: gp_compress.compresspp(XS, lambda Y: gp_kt.thin(Y, 1, k0, k0, seed=seed + 1),
                                                            lambda Y: gp_kt.thin(Y, 1, k0, k0, seed=seed + 2, meanK=np.zeros(len(Y))), 1)}
    out = {}
    with thread_limit(1):
        for name, f in runs.items():
            t, idx = time_call(f, repeat=1)
            out[name] = dict(size=len(idx), ksd=ksd(x[idx], s[idx]), seconds=t)
    r = np.random.default_rng(seed + 3)
    out["random subsets (median of 50)"] = dict(size=m, ksd=float(np.median([ksd(x[j], s[j]) for j in (r.choice(n, m, replace=False) for _ in range(50))])), seconds=0.0)
    out["the whole sample"] = dict(size=n, ksd=ksd(x, s), seconds=0.0)
    return out

cmp_ = compare_coresets()
for name, v in cmp_.items(): print(f"{name:30s} {v['size']:5d} points  KSD {v['ksd']:.4f}  {v['seconds']:7.3f} s")
assert all(v["size"] == 64 for k, v in cmp_.items() if k != "the whole sample")
ksd_of = {k: v["ksd"] for k, v in cmp_.items()}
kt_vs_st = ksd_of["kernel thinning"] / ksd_of["stein_thin"]
cost_kt = cmp_["kernel thinning"]["seconds"] / cmp_["stein_thin"]["seconds"]
print(f"kernel thinning / stein_thin: KSD {kt_vs_st:.2f}, time {cost_kt:,.0f}x")
assert max(ksd_of[k] for k in ("stein_thin", "ksd_thin (floor m)", "kernel thinning", "Compress++ (g=1)")) < ksd_of["the whole sample"]
assert ksd_of["the whole sample"] < ksd_of["random subsets (median of 50)"]
assert 0.75 < kt_vs_st < 0.95 and cost_kt > 100                                # about 15% lower, at a far higher cost
assert ksd_of["stein_thin"] < ksd_of["ksd_thin (floor m)"] < 1.25 * ksd_of["stein_thin"]   # removal slightly worse than selection
assert ksd_of["stein_thin"] < ksd_of["Compress++ (g=1)"] < ksd_of["random subsets (median of 50)"]
assert abs(ksd_of["Compress++ (g=1)"] / ksd_of["ksd_thin (floor m)"] - 1) < 0.1   # Compress++ lands near ksd_thin

# %% [markdown]
# What this run shows (numbers above, each asserted): all four methods land far below random subsets of the same size (and below the
# whole, biased sample). Target-directed kernel thinning reaches the lowest KSD, about 15% below greedy Stein thinning, at
# some two thousand times its cost (1,700× and 2,900× in two runs on this machine; the cell asserts more than 100×); Compress++ cuts kernel thinning's time but, at this $n$, lands near `ksd_thin`, between Stein thinning and the
# random subsets. Greedy removal (`ksd_thin` forced down to the same size) is slightly worse than greedy selection here.
# KSRL thins with `ksd_thin` because it needs a *budget* test (stop while the KSD stays within $\epsilon$), which the others do not have.

# %% [markdown]
# ## Summary
#
# * $\mathrm{KSD}^2$ of a point set is the double sum of $k_0$ over $n^2$ (V-statistic, $\ge0$, biased up by $(\mathbb E k_0(x,x)-\mathrm{KSD}^2)/n$); the
#   U-statistic drops the diagonal and is unbiased for the population $\mathbb E_{q\otimes q}k_0$. Checked: $2d/n$, the mean-shift
#   closed form, and `stein-thinning`'s matrix and KSD to $10^{-10}$.
# * KSD thinning (Algorithm 2) removes the least influential point while the KSD² stays under $\rho^2+\epsilon$. With the row sums
#   cached, the gain of every candidate is $g_j=2r_j-K_{jj}$ and a removal costs $O(n)$. It equals an independent literal
#   transcription of the paper for $\epsilon>0$; at $\epsilon=0$ the literal algorithm does nothing and ours still thins.
# * Like herding, greedy removal keeps points whose errors cancel: at equal size the thinned set beats i.i.d. samples from $p$ itself.
# * Stein thinning selects instead of removing; its greedy bracket is the increment of $t^2\mathrm{KSD}^2$, and it matches
#   `stein-thinning` index for index. Target-directed kernel thinning reaches a lower KSD at equal size, at a far higher cost.
#
# ## Exercises
#
# 1. Removing point $j$ changes $\Sigma$ by $-(2r_j-K_{jj})$; adding a point $z$ changes it by $2\sum_i k_0(x_i,z)+k_0(z,z)$. Using
#    only the matrix $K$ printed in the six-point example (no call to `stein_thin`), which two points does greedy Stein
#    thinning select first, in order? Then check with `stein_thin(x6, s6, 2)`.
# 2. Run the six-point example with floor 1. What is the smallest budget $\epsilon/\rho^2$ at which thinning goes down to a
#    single point, and which point is it? Is it the single point with the smallest KSD?
# 3. For $p=N(0,1)$ and $q=N(\mu,1)$ with the RBF kernel ($\ell=1$), use the mean-shift identity to show $\mathrm{KSD}^2=\mu^2/\sqrt3$.

# %%
#| hide
# Exercise 1: first the smallest diagonal, x = +0.1 (K_22 = 1.01); then argmin of K_ii + 2 K_i2: x = -1.1
K6n = K6.numpy()
first = int(np.argmin(K6n.diagonal()))
second = int(np.argmin(K6n.diagonal() + 2 * K6n[first]))
assert (x6[first, 0], x6[second, 0]) == (0.1, -1.1)
assert stein_thin(x6, s6, 2).tolist() == [first, second]
# Exercise 2: greedy removal ends at x = +0.7, whose KSD² is K_33; it gets there once rho² + eps > K_33,
# i.e. eps / rho² > K_33 / rho² - 1 = 2.72. The best single point is x = +0.1 (K_22 / rho² - 1 = 1.52): greedy removal misses it
f_star = K6n[3, 3] / rho2_6 - 1
np.testing.assert_allclose(f_star, 2.72, atol=0.005)
assert x6[ksd_thin(x6, s6, (f_star + 1e-6) * rho2_6, min_size=1), 0].tolist() == [0.7]
assert len(ksd_thin(x6, s6, (f_star - 1e-6) * rho2_6, min_size=1)) == 2
assert x6[int(np.argmin(K6n.diagonal())), 0] == 0.1 != 0.7
# Exercise 3: KSD² = μ² E_{z ~ N(0, 2)} exp(-z²/2) = μ² / sqrt(3)
mu_e = 0.8
ue = [ksd_u(z, -z, RBF()) for z in np.random.default_rng(3).normal(size=(10, 2000, 1)) + mu_e]
assert abs(np.mean(ue) - mu_e ** 2 / math.sqrt(3)) < 4 * np.std(ue) / math.sqrt(10) + 1e-3


# %% [markdown]
# ## Appendix: the lean path and the rows
#
# The main text's `ksd_thin` and `stein_thin` rest on two pieces of engineering: the lean path, for dictionaries whose
# $n\times n$ matrix does not fit in memory, and the rows recomputed on demand. Both are checked here to select exactly
# what the full-matrix code selects; then shifts, overflow and gradients, and the refusal of bad input.
#
# ### The lean path
#
# Without the matrix, the gains $g_j=2r_j-K_{jj}$ need only the row sums and the diagonal, which the blocked build of
# `00_stein` yields block by block; each removal then needs the removed point's row, recomputed in $O(nd)$. Memory is
# $O(n)$ (plus one block), time one build plus $O(nd)$ per removal.

# %%
#| export
def _thin_lean(kern, xt, st, eps, min_size, block_bytes=2**26):
    """KSD thinning without the n×n matrix: row sums by blocks,
    each removed row recomputed. Same selections as the full path."""
    n = len(xt)
    r, diag = torch.empty(n, dtype=torch.float64), torch.empty(n, dtype=torch.float64)
    with torch.inference_mode():
        for i, block, rs in _row_blocks(kern, xt, st, block_bytes=block_bytes):   # the full build's row sums, exactly
            r[i:i + len(block)] = block.sum(1) if rs is None else rs
            diag[i:i + len(block)] = block.diagonal(offset=i)
        gain = 2 * r - diag
        if not torch.isfinite(gain).all(): raise _not_finite()
        gain, total, size = _removals(gain, r.sum().item(), n, _row_function(kern, xt, st), eps, min_size,
                                      1e-9 * float(diag.abs().max()))
    return _kept(gain, min_size), total / size ** 2


# %% [markdown]
# #### Check: the lean path keeps the same points
#
# When the $n\times n$ matrix would not fit (`max_matrix_bytes`, by default half the memory available), `ksd_thin` keeps only
# row sums, computed by blocks, and recomputes each removed point's row in $O(nd)$. Forced here with `max_matrix_bytes=0`, it
# must select exactly what the full-matrix path selects:

# %%
r = np.random.default_rng(9)
for trial in range(40):
    x, s, eps, kern, floor = random_problem(r)
    np.testing.assert_array_equal(ksd_thin(x, s, eps, kern, floor, max_matrix_bytes=0), ksd_thin(x, s, eps, kern, floor))
xl = r.normal(size=(3000, 6)) * 1.4 + 0.3
for dt in (torch.float64, torch.float32):
    full_keep = ksd_thin(xl, -xl, ksd(xl, -xl) ** 2, dtype=dt)
    np.testing.assert_array_equal(ksd_thin(xl, -xl, ksd(xl, -xl) ** 2, dtype=dt, max_matrix_bytes=0), full_keep)
print(f"lean = full on 40 random problems and on n = 3,000 (float64 and float32; kept {len(full_keep)})")

# %% [markdown]
# ### Check: the compiled row equals the product-factor row
#
# A removed point's row (lean path) and each greedy step's row (`stein_thin`) are one row of $K$: three dot products per
# column and the boxed formula. With numba, `_row_function` computes them with the fused pass of the matrix build
# (`00_stein`), run for one row — no product factors, no per-operation overhead — instead of three products against the
# factors of the fast build. Either way the row's entries are checked to be finite (as the matrix build checks its row
# sums): with points and scores of size $10^{80}$ the diagonal $\lVert s\rVert^2\approx10^{160}$ is finite but the rows
# overflow, and a greedy step on such a row would pick a meaningless index. Both must give the same row up to rounding,
# for IMQ with any $\beta$ and $c$, for RBF, in float64 and float32, and `ksd_thin`'s lean path must select the same
# points either way (`KSRL_NUMBA=0` selects the factor row; `stein_thin`'s check in the main text does the same). The
# compiled row takes the differences $x_j-x_i$ directly, so in float32 it is also far more accurate than the factor row,
# whose expanded $|x|^2+|y|^2-2x\cdot y$ cancels (measured below):

# %%
r = np.random.default_rng(21)
worst = {(dt, fl): 0.0 for dt in (torch.float64, torch.float32) for fl in ("compiled", "factors")}
for trial in range(30):
    n, d = int(r.integers(2, 400)), int(r.integers(1, 12))
    kern = (IMQ(c=float(r.uniform(0.3, 2)), beta=float(r.choice([-0.5, -0.3, -0.8])), lengthscale=float(r.uniform(0.5, 3)))
            if trial % 3 else RBF(lengthscale=float(r.uniform(0.5, 3))))
    x = r.normal(size=(n, d)) * r.uniform(0.5, 2) + r.normal(size=d); s = -x + 0.3 * r.normal(size=(n, d))
    for dt in (torch.float64, torch.float32):
        xt, st = torch.from_numpy(x).to(dt), torch.from_numpy(s).to(dt)
        rows = {}
        for flag in (True, False):
            with _numba_switch(flag):
                f = _row_function(kern, xt, st); rows["compiled" if flag else "factors"] = torch.stack([f(j).clone() for j in range(0, n, max(1, n // 7))])
        ref = stein_kernel_matrix(xt.double(), st.double(), kern)[::max(1, n // 7)]   # float64 build as the reference
        for fl in rows: worst[dt, fl] = max(worst[dt, fl], float((rows[fl].double() - ref).abs().max() / ref.abs().max()))
assert max(worst[torch.float64, fl] for fl in ("compiled", "factors")) < 1e-12, worst
assert max(worst[torch.float32, fl] for fl in ("compiled", "factors")) < 1e-3, worst
for trial in range(10):
    x, s, eps, kern, floor = random_problem(r)
    picks = {}
    for flag in (True, False):
        with _numba_switch(flag): picks[flag] = ksd_thin(x, s, eps, kern, floor, max_matrix_bytes=0)
    np.testing.assert_array_equal(picks[True], picks[False])
print("worst error against the float64 build, relative to the row's largest entry: " +
      ", ".join(f"{fl} {str(dt)[6:]} {v:.1e}" for (dt, fl), v in worst.items()))
print("the compiled and the factor rows agree; the lean path selects the same points with either on 10 problems")

# %% [markdown]
# ### Check: shifts, overflow and gradients
#
# A common shift of the points changes neither the KSD nor the selection; overflow is an error, never an empty or short
# selection; and the KSD is differentiable (`gradcheck` against finite differences), so it can serve as a loss:

# %%
xs_ = np.random.default_rng(10).normal(size=(400, 3))
base, keep0 = ksd(xs_, -xs_), ksd_thin(xs_, -xs_, 0.05 * ksd(xs_, -xs_) ** 2)
for sh in (1e3, 1e6):
    assert abs(ksd(xs_ + sh, -xs_) - base) <= 1e-8 * base
    np.testing.assert_array_equal(ksd_thin(xs_ + sh, -xs_, 0.05 * base ** 2), keep0)
assert abs(ksd(torch.from_numpy(xs_ + 1e3).float(), torch.from_numpy(-xs_).float(), dtype=torch.float32) - base) <= 1e-3 * base
with pytest.raises(ValueError, match="overflowed"): ksd_thin(xs_ * 1e160, -xs_ * 1e160, 0.1, min_size=10)
with pytest.raises(ValueError, match="overflowed"): ksd(xs_ * 1e160, -xs_ * 1e160)
with pytest.raises(TypeError, match="`dtype`"): ksd_thin(xs_, -xs_, 0.1, dtype=torch.int64)
gx = torch.randn(6, 2, generator=torch.Generator().manual_seed(1), dtype=torch.float64, requires_grad=True)
gsc = torch.randn(6, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64, requires_grad=True)
assert torch.autograd.gradcheck(lambda a, b: ksd(a, b), (gx, gsc))
assert torch.autograd.gradcheck(lambda a, b: ksd_u(a, b, RBF(lengthscale=0.9)), (gx, gsc))
assert isinstance(ksd(gx.detach(), gsc.detach()), float)      # no grad wanted: a plain float, the fast path

# %% [markdown]
# ### Argument checks
#
# Numpy or torch inputs give the same result; inputs are not modified; bad input is refused:

# %%
x = np.random.default_rng(1).normal(size=(30, 2)); x0 = x.copy()
np.testing.assert_array_equal(ksd_thin(x, -x, 0.01), ksd_thin(torch.from_numpy(x), torch.from_numpy(-x), 0.01))
np.testing.assert_array_equal(x, x0)
assert ksd(x, -x) == ksd(torch.from_numpy(x), -torch.from_numpy(x))
with pytest.raises(ValueError, match="`eps`"): ksd_thin(x, -x, -1.0)
with pytest.raises(ValueError, match="`eps`"): ksd_thin(x, -x, float("nan"))
with pytest.raises(ValueError, match="`eps`"): ksd_thin(x, -x, True)
assert len(ksd_thin(x, -x, np.float32(0.01), min_size=np.int64(3))) >= 3  # numpy scalars are fine
with pytest.raises(ValueError, match="`min_size`"): ksd_thin(x, -x, 0.1, min_size=0)
with pytest.raises(ValueError, match="`min_size`"): ksd_thin(x, -x, 0.1, min_size=31)
with pytest.raises(ValueError, match="`score` must have the shape"): ksd_thin(x, -x[:, :1], 0.1)
with pytest.raises(ValueError, match="`x` contains NaN"): ksd(np.full((3, 2), np.inf), x[:3])
with pytest.raises(ValueError, match="n >= 1"): ksd(x[:0], x[:0])
