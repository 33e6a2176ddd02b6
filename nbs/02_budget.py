# %% [markdown]
# # The regret / coreset-size trade-off
#
# > The thinning budget $\epsilon_k$ and the size floor $f(k)$ as functions of one knob $\alpha$, the proof's bound chain made executable, the paper's errata fixed, Lemma 1 tested, and the schedule run through the real thinning code.

# %%
#| default_exp budget

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import decimal, math, numbers
from fractions import Fraction
import numpy as np
from ksrl.stein import IMQ, RadialKernel, prepare, stein_kernel, _check_positive  # shared argument check

# %%
import time, tracemalloc
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D
import torch
import pytest
from scipy import integrate
from tqdm import tqdm
from ksrl.core import ksd, ksd_u, ksd_thin


# %% [markdown]
# ## Why
#
# KSRL thins its dictionary $\mathcal{D}_k$ after every episode: points are removed while the KSD² of what is left stays
# below the reference plus a **thinning budget** $\epsilon_k$. A large budget gives a small dictionary and a poor posterior,
# a small one the reverse. Theorem 1 of the paper ties both ends to one knob $\alpha\in[0,1]$: the dictionary must grow at
# least like $f(k)$, the budget must shrink like $\epsilon_k$, and then regret is $\mathcal{O}(dH^{1+\alpha/2}T^{1-\alpha/2})$
# while the dictionary is $\tilde\Omega(T^{(1+\alpha)/2})$. This notebook writes the schedule as code that the agent
# calls, checks each step of the proof numerically (saying so where a check only confirms our own algebra), fixes what the
# paper gets wrong, collects where the proof breaks, and then runs the schedule with the real `ksd_thin` to see which of the
# theory's orders show up.
#
# > **Key facts**
# >
# > * **The schedule.** $f(k)=\sqrt{k^{1+\alpha}\log k}$, floor $|\mathcal D_k|\ge\lceil c\,f(k)\rceil$, budget
# >   $\epsilon_k=\epsilon_0\log k/f(k)^2=\epsilon_0\,k^{-(1+\alpha)}$ with $\epsilon_0=\bar k_0=\mathbb E\,k_0(x,x)$, the data's KSD² scale
# >   (*The schedule*, *The scale $\epsilon_0$*).
# > * **The trade-off.** The regret's $T$-exponent $1-\alpha/2$ plus the dictionary's $T$-exponent $\frac{1+\alpha}2$ is $\frac32$ for every
# >   $\alpha$: what one gains, the other pays (*The trade-off, drawn*).
# > * **What is proved**, given the paper's assumptions: $\mathbb E[\mathrm{Regret}_T]=\mathcal O(dH^{1+\alpha/2}T^{1-\alpha/2})$ and
# >   $M(T)=\tilde\Omega(T^{(1+\alpha)/2})$; the episode sum's constant is 1 in $K$ (the paper's 2 is needed only in $T/H$); Table 2's row
# >   $\alpha=\frac12$ is $\mathcal O(dH^{5/4}T^{3/4})$.
# > * **What breaks.** Lemma 1 (TV ≤ KSD) is false in general; Lemma 2's one-episode expansion drops cross terms and its printed
# >   $T_1$ bound is larger than claimed by $k/\log k$; the two lemmas' KSDs are different quantities; the proof analyses another
# >   algorithm; at the paper's scales the bound is vacuous (*Where the proof breaks*). Run on i.i.d. points from a fixed target,
# >   the floor, not the budget, sets the dictionary's size (*Empirical check*).
#
# | symbol | meaning | code |
# |---|---|---|
# | $\alpha\in[0,1]$ | the trade-off knob | `alpha` |
# | $k$, $K=\lceil T/H\rceil$ | episode index (from 1), number of episodes | `k`, `K` |
# | $H$, $T$ | episode length, total time steps | `H`, `T` |
# | $f(k)=\sqrt{k^{1+\alpha}\log k}$ | dictionary growth: Lemma 2 assumes $\lvert\mathcal{D}_k\rvert\ge f(k)$ | `growth` |
# | $\epsilon_k$ | thinning budget (an additive slack on KSD²) | `thinning_budget` |
# | $\epsilon_0$ | the budget's scale, in units of KSD² | `eps0` |
# | $c$ | constant in the size floor $\lceil c\,f(k)\rceil$ (not the IMQ constant of `00_stein`, which this chapter calls so only in *Scale and oscillation*) | `c` |
# | $\bar k_0=\mathbb{E}_p[k_0(x,x)]$ | the natural KSD² scale of the data | `budget_scale` |
# | $M(T)$ | the paper's "coreset size", $\lvert\mathcal{D}_K\rvert$ | — |
# | $d$, $R_{\max}$ | dimension of $h=(s,a,s')$ ($2d_s+d_a$); bound on the mean reward per step, $\lvert\bar r\rvert\le R_{\max}$ | `d` |
#
# The proof of Lemma 2 needs a few more symbols; they are defined where it is quoted (*The bound chain*). Where this chapter
# departs from the paper's names: the paper's base kernel is $\bar k_0$, here $k$ as in `00_stein`, and $\bar k_0$ is our own name for
# $\mathbb E_p k_0(x,x)$; the paper's number of batches $M$ is $G$ here (because $M(T)$ is the coreset size), and the number of points
# that join per episode in the proof, which the paper writes $H/M$, is $\nu$ here (`q` in the code); the constants of the proof's
# recursion are $A_k$, $C_k$ (capitals, apart from the floor's $c$); $q$ is only ever a distribution.

# %% [markdown]
# ## The schedule
#
# The paper (Theorem 1) sets
#
# $$f(k)=\sqrt{k^{1+\alpha}\log k},\qquad \epsilon_k=\frac{\log k}{f(k)^2}=\frac{\log k}{k^{1+\alpha}\log k}=k^{-(1+\alpha)}\quad(k\ge2).$$
#
# So the budget does not involve the logarithm at all: it is a plain power law, steepest ($k^{-2}$) at $\alpha=1$ and
# $k^{-1}$ at $\alpha=0$. (The paper's Theorem says $\alpha\in(0,1]$, its proof uses $[0,1]$; every formula here is finite on
# the closed interval, and the edges are discussed below.)
#
# **At $k=1$** $\log 1=0$, so $f(1)=0$ and $\log k/f(k)^2=0/0$. We define the values by continuity and sense:
#
# * $\epsilon_1=\epsilon_0$ — the limit of $\log k/f(k)^2=k^{-(1+\alpha)}$ as $k\to1$;
# * the floor at $k=1$ is **1 point**: $\lceil c\,f(1)\rceil=0$, but a dictionary with no point has no KSD and no posterior,
#   so the floor is $\max(1,\lceil c\,f(k)\rceil)$ for every $k$. This changes only $k=1$: for $k\ge2$, $c\,f(k)>0$, so
#   $\lceil c\,f(k)\rceil\ge1$ already, however small $c$ is (checked below with $c=10^{-9}$).
#
# Inputs are checked first; the messages name the argument:

# %%
#| export
def _check_alpha(alpha):
    ok = isinstance(alpha, numbers.Real) and not isinstance(alpha, bool) and math.isfinite(alpha) and 0 <= alpha <= 1
    if not ok: raise ValueError(f"`alpha` must be a number in [0, 1], got {alpha!r}")


def _check_k(k):
    if isinstance(k, numbers.Integral) and not isinstance(k, (bool, np.bool_)) and np.ndim(k) == 0:
        if k < 1: raise ValueError(f"`k` must be >= 1 (episodes are counted from 1), got {k!r}")
        if k >= 2 ** 1024:
            raise OverflowError(f"`k` (an integer of {len(str(k))} digits) is beyond the float range: "
                                "f(k) cannot be represented")
        return np.float64(k)  # a Python int of any size (numpy would make it an object array)
    a = np.asarray(k)
    if a.dtype == bool or not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"`k` must be an integer episode index >= 1 (or an integer array), got {k!r}")
    if (a < 1).any(): raise ValueError(f"`k` must be >= 1 (episodes are counted from 1), got {k!r}")
    return a.astype(np.float64)

def _check_episodes(K):
    "A scalar integer number of episodes K >= 1 (numpy integers accepted), as a Python int."
    if isinstance(K, (bool, np.bool_)) or not isinstance(K, numbers.Integral):
        raise TypeError(f"`K` must be a scalar integer number of episodes >= 1, got {K!r}")
    if K < 1: raise ValueError(f"`K` must be >= 1 (episodes are counted from 1), got {K!r}")
    return int(K)

def _out(a, k, cast=float):
    "A Python scalar for a scalar `k`, an array otherwise."
    return cast(a) if np.ndim(k) == 0 else a


# %%
#| export
def growth(k, alpha: float):
    "The paper's dictionary growth f(k) = sqrt(k^(1+alpha) · log k); f(1) = 0."
    _check_alpha(alpha)
    kf = _check_k(k)
    return _out(np.sqrt(kf ** (1 + alpha) * np.log(kf)), k)

def thinning_budget(k, alpha: float, eps0: float = 1.0):
    "Thinning budget eps0 · log k / f(k)² = eps0 · k^-(1+alpha); eps0 at k = 1 (the limit)."
    _check_alpha(alpha)
    _check_positive("eps0", eps0)
    kf = _check_k(k)
    return _out(eps0 * kf ** -(1 + float(alpha)), k)

def _exact_ceil(k: int, alpha: float, c: float) -> int:
    "ceil(c · sqrt(k^(1+alpha) · log k)) for the exact values of the (binary) float arguments, in decimal arithmetic."
    D = decimal.Decimal
    with decimal.localcontext() as ctx:
        # 40 digits past the units
        ctx.prec = 40 + max(0, int(math.log10(c * math.sqrt(k ** (1 + alpha) * math.log(k)))))
        x = D(c) * (D(k) ** (1 + D(alpha)) * D(k).ln()).sqrt()
        return int(x.to_integral_value(rounding=decimal.ROUND_CEILING))

def coreset_floor(k, alpha: float, c: float = 1.0):
    """Smallest dictionary size the theory allows after episode k:
    max(1, ceil(c · f(k))), exact; a Python int for scalar `k`."""
    _check_positive("c", c)
    c = float(c)
    with np.errstate(over="ignore"): cf = np.atleast_1d(c * np.asarray(growth(k, alpha), dtype=np.float64))
    if not np.isfinite(cf).all():
        raise OverflowError(f"`c` · f(`k`) overflows a float (c={c!r}, k up to {int(np.max(k))}): "
                            "no floor can be represented")
    fl = np.maximum(1.0, np.ceil(cf))
    # the float c·f(k) is within ~15 ulp of the true value (pow, log, sqrt, and 1+alpha's rounding times log k <= 45);
    # where an integer lies within 1e-13 (450 ulp) of it, and so always from c·f(k) ~ 5e12 on, recompute in decimal
    near = np.flatnonzero((np.abs(cf - np.round(cf)) <= 1e-13 * cf) & (cf > 0))
    exact = {i: max(1, _exact_ceil(int(np.ravel(k)[i]), float(alpha), c)) for i in near}
    if np.ndim(k) == 0: return exact.get(0, int(fl[0]))  # an exact Python int: no int64 overflow
    if fl.max(initial=0) >= 2.0 ** 63 or max(exact.values(), default=0) >= 2 ** 63:
        raise OverflowError(f"the floor for `k` up to {int(np.max(k))} with `c`={c!r} "
                            f"is beyond int64 ({fl.max():.3g}): "
                            "call coreset_floor with a scalar `k` to get a Python int")
    out = fl.astype(np.int64)
    for i, v in exact.items(): out[i] = v
    return out.reshape(np.shape(k))


# %% [markdown]
# The values, and the check that the budget really is the paper's $\log k/f(k)^2$ for every $k\ge2$ and every $\alpha$:

# %%
print("k     f(k) a=0.5   eps_k a=0.5   floor a=0   floor a=0.5   floor a=1")
for k in (1, 2, 3, 10, 100, 1000):
    print(f"{k:<5} {growth(k, .5):11.3f}   {thinning_budget(k, .5):.3e}     {coreset_floor(k, 0):<9}   "
          f"{coreset_floor(k, .5):<11}   {coreset_floor(k, 1)}")

ks = np.arange(2, 5001)
for a in np.linspace(0, 1, 11):
    np.testing.assert_allclose(thinning_budget(ks, a), np.log(ks) / growth(ks, a) ** 2, rtol=1e-12)
    np.testing.assert_allclose(thinning_budget(ks, a, eps0=3.5), 3.5 * ks ** -(1 + a), rtol=1e-12)
    fl = coreset_floor(ks, a, c=0.7)
    assert (fl >= 0.7 * growth(ks, a)).all() and (fl - 1 < 0.7 * growth(ks, a)).all() and (fl >= 1).all()
assert thinning_budget(1, 0.3, eps0=2.0) == 2.0 and growth(1, 0.3) == 0.0 and coreset_floor(1, 0.3) == 1
assert coreset_floor(2, 0) == 2 and coreset_floor(2, 0, c=0.1) == 1   # f(2) = sqrt(2 log 2) = 1.18 at alpha = 0
tiny = 1e-9 * growth(ks, 0.5)                                         # max(1, .) changes only k = 1: for k >= 2, ceil > 0
assert (tiny > 0).all() and (coreset_floor(ks, 0.5, c=1e-9) == np.ceil(tiny)).all()
assert isinstance(coreset_floor(7, 0.5), int) and isinstance(thinning_budget(7, 0.5), float)


# %% [markdown]
# **Large $k$.** The floor is an exact integer: a Python `int` for a scalar `k` (an `int64` array for an array, and an
# `OverflowError` naming `k` when the array would not fit in `int64`). The float $c\,f(k)$ is accurate to about 15 ulp; where an
# integer lies within $10^{-13}$ relative of it — always once $c\,f(k)\gtrsim5\cdot10^{12}$, where that is half a point — the
# ceiling is recomputed in 40-digit decimal arithmetic. (Rounding $c\,f(k)(1-10^{-12})$ up instead, to absorb float round-up,
# undercounts by up to $10^{-12}c\,f(k)$ points, i.e. several points from $c\,f(k)\approx10^{12}$ on; and casting to `int64` wraps
# round beyond $9.2\cdot10^{18}$.) Checked against the defining inequality $(n-1)^2<c^2k^{1+\alpha}\log k\le n^2$, evaluated with
# 60 digits:

# %%
def floor_ok(n, k, alpha, c):
    "Whether n is the ceiling of c·sqrt(k^(1+alpha) log k): (n-1)^2 < c^2 k^(1+alpha) log k <= n^2 (60-digit decimals)."
    D = decimal.Decimal
    with decimal.localcontext() as ctx:
        ctx.prec = 60
        v = D(c) ** 2 * D(k) ** (1 + D(alpha)) * D(k).ln()
        return D(n - 1) ** 2 < v <= D(n) ** 2

short = {}
for k in (10 ** 6 + 3, 10 ** 12, 10 ** 13, 10 ** 15, 10 ** 18):
    for a in (0, 0.5, 1):
        for c in (1.0, 2.0):
            n = coreset_floor(k, a, c=c)
            assert type(n) is int and n > 0 and floor_ok(n, k, a, c), (k, a, c, n)
            short[k, a, c] = n - int(np.ceil(c * growth(k, a) * (1 - 1e-12)))   # what the 1e-12 rounding drops
print("points the (1 - 1e-12) rounding would drop:", {f"k=1e{round(math.log10(k))}": v for (k, a, c), v in short.items()
                                                      if a == 1 and c == 1.0})
assert short[10 ** 13, 1, 1.0] >= 5 and all(v >= 0 for v in short.values())
assert coreset_floor(10 ** 18, 1.0, c=2.0) == 12_875_796_157_736_083_438 > 2 ** 63   # int64 would wrap round
big = np.array([10 ** 12, 10 ** 18])
assert coreset_floor(big, 1.0).dtype == np.int64 and coreset_floor(big, 1.0).tolist() == [coreset_floor(int(k), 1.0) for k in big]
with pytest.raises(OverflowError, match="`k` up to 1000000000000000000 .* beyond int64"): coreset_floor(big, 1.0, c=2.0)
with pytest.raises(OverflowError, match="overflows a float"): coreset_floor(10 ** 18, 1.0, c=1e300)

# %%
show_doc(thinning_budget)

# %%
show_doc(coreset_floor)


# %% [markdown]
# ## The scale $\epsilon_0$
#
# The paper's $\epsilon_k=\log k/f(k)^2$ is a pure number, but it is compared with KSD², which has units: $k_0$ is a score
# times a score (1/length²) for the IMQ kernel, and multiplying the kernel by $\lambda$ multiplies every KSD² by $\lambda$.
# So "$\epsilon_k=k^{-2}$" means something different for every data set. We need $\epsilon_k=\epsilon_0\,k^{-(1+\alpha)}$ with
# $\epsilon_0$ measured in the data's own KSD² unit. The derivation picks that unit.
#
# **The natural unit.** For $n$ independent points from the target, the cross terms of the V-statistic have mean zero (Stein's
# identity) and only the diagonal survives:
#
# $$\mathbb{E}\,\mathrm{KSD}_V^2=\frac{1}{n^2}\sum_i\mathbb{E}\,k_0(x_i,x_i)=\frac{\bar k_0}{n},\qquad \bar k_0:=\mathbb{E}_{x\sim p}\,k_0(x,x).$$
#
# $\bar k_0$ is the KSD² of a single perfect point: the scale of every KSD² this dictionary will ever see. For $N(0,I_d)$ with
# IMQ$(c{=}1,\beta{=}-\tfrac12,\ell{=}1)$, $k_0(x,x)=\lVert x\rVert^2+d$, so $\bar k_0=2d$.
#
# **Why $\epsilon_0=\bar k_0$.** In the proof of Lemma 2 the budget enters as the term $T_2\le\frac1{k^2}\sum_i\epsilon_i i^2$,
# next to the sampling term $T_1$ whose constants are $S_i^2\ge k_0(x,x)$ — the diagonal of the Stein kernel, i.e. the
# scale $\bar k_0$. The design rule of the proof is "$T_2$ no larger than $T_1$"; in units, that is $\epsilon_0\propto\bar k_0$. With
# $\epsilon_0=\bar k_0$,
#
# $$\epsilon_k=\bar k_0\frac{\log k}{f(k)^2}=\underbrace{\frac{\bar k_0}{f(k)}}_{\text{KSD}^2\text{ of }f(k)\text{ i.i.d. points}}\cdot\frac{\log k}{f(k)},$$
#
# a vanishing fraction ($\log k/f(k)\to0$) of the statistical error of a dictionary at the floor size. Another reading, in
# points: removing one *random* point from $n$ perfect ones turns $\mathbb{E}\,\mathrm{KSD}_V^2=\bar k_0/n$ into $\bar k_0/(n-1)$, so it
# raises KSD² by $\bar k_0/(n(n-1))$ on average (measured below). At $n=f(k)$, $\epsilon_k=\bar k_0\log k/f(k)^2\approx\log k\cdot\bar k_0/(n(n-1))$:
# the budget pays for about $\log k$ random removals. A *greedy* removal — the one `ksd_thin` makes — *lowers* KSD² on average,
# so most removals cost nothing; the budget is only spent once the remaining removals start to raise KSD². What the scale does in practice is measured, and the numbers of this paragraph asserted, far below (*Sensitivity to $\epsilon_0$*, $\alpha=0.5$,
# $K=50$, $H=30$): with the floor, $\epsilon_0=\bar k_0$ and $\epsilon_0=100\bar k_0$ give identical runs — the dictionary sits on the
# floor in every episode — so a larger scale changes nothing once the floor is reached. The *smaller* scale $\bar k_0/100$ is the
# only one tested where the budget binds: the dictionary stays above the floor in 18 episodes, the last at $k=26$. Without a
# floor, $100\bar k_0$ collapses the dictionary to 2 points. $\bar k_0$ needs only the score, so it can be estimated from the points
# themselves — no knowledge of the target beyond what thinning already uses:

# %%
#| export
def budget_scale(x, score, kernel: RadialKernel = IMQ()) -> float:
    "kappa = mean_i k0(x_i, x_i): the KSD² scale of the data, a natural `eps0` for `thinning_budget`."
    xt, st, kern = prepare(x, score, kernel)
    return float(stein_kernel(kern, xt, xt, st, st).mean())


# %% [markdown]
# Check: $\bar k_0=2d$ for the standard normal (Monte Carlo). ($\mathbb{E}\,\mathrm{KSD}_V^2=\bar k_0/n$ itself is checked once, in `01_core`.)

# %%
rng = np.random.default_rng(0)
for d in (1, 2, 5):
    x = rng.normal(size=(200_000, d))
    kappa = budget_scale(x, -x)
    print(f"d = {d}: kappa = {kappa:.4f} (2d = {2 * d})")
    np.testing.assert_allclose(kappa, 2 * d, rtol=0.01)

# %% [markdown]
# The cost of one removal, measured: $n=60$ points from $N(0,I_2)$ ($\bar k_0=4$), 2000 independent samples. For each, the change of
# KSD² (V-statistic, `ksd`) when one point chosen at random is removed, and when the greedy point is removed (`ksd_thin` with an
# unlimited budget and `min_size=n-1` removes exactly one point, the best):

# %%
n, reps, kappa = 60, 2000, 4.0
rng = np.random.default_rng(6)
rand_cost, greedy_cost = [], []
for x in rng.normal(size=(reps, n, 2)):
    v2 = ksd(x, -x) ** 2
    rest = np.delete(x, rng.integers(n), 0)
    rand_cost.append(ksd(rest, -rest) ** 2 - v2)
    keep = ksd_thin(x, -x, eps=1e9, min_size=n - 1)
    greedy_cost.append(ksd(x[keep], -x[keep]) ** 2 - v2)
rand_cost, greedy_cost = np.array(rand_cost), np.array(greedy_cost)
se_r, se_g = rand_cost.std(ddof=1) / np.sqrt(reps), greedy_cost.std(ddof=1) / np.sqrt(reps)
print(f"random removal: KSD² change {rand_cost.mean():.5f} ± {se_r:.5f}; kappa/(n(n-1)) = {kappa / (n * (n - 1)):.5f}, "
      f"2 kappa/n² = {2 * kappa / n ** 2:.5f}")
print(f"greedy removal: KSD² change {greedy_cost.mean():.5f} ± {se_g:.5f}")
assert abs(rand_cost.mean() - kappa / (n * (n - 1))) < 4 * se_r      # the prediction kappa/(n(n-1)) ...
assert abs(rand_cost.mean() - 2 * kappa / n ** 2) > 4 * se_r          # ... not 2 kappa/n²
assert greedy_cost.mean() < -10 * se_g                                # a greedy removal lowers KSD² on average
print("k      floor n   eps_k / (kappa/(n(n-1)))   log k")
for k in (10, 100, 1000, 10_000):
    m = coreset_floor(k, 0.5)
    allowed = thinning_budget(k, 0.5, eps0=kappa) / (kappa / (m * (m - 1)))
    print(f"{k:<6} {m:<9} {allowed:<26.2f} {math.log(k):.2f}")
    assert 0.9 < allowed / math.log(k) < 1.1                          # eps_k pays for about log k random removals at n = floor

# %% [markdown]
# ## The bound chain, step by step
#
# The proof of Theorem 1 (appendix) runs: Lemma 1 bounds the value error by KSD; Lemma 2 bounds
# $\mathbb{E}\,\mathrm{KSD}(\mathcal{D}_k)\le\mathcal{O}(\sqrt{k\log k}/f(k))$; summing over $K=\lceil T/H\rceil$ episodes,
#
# $$\begin{aligned}\mathbb{E}[\mathrm{Regret}_T]&\le dH^2R_{\max}\sum_{k=1}^{K}\frac{\sqrt{k\log k}}{f(k)}=dH^2R_{\max}\sum_{k=1}^{K}k^{-\alpha/2}\\
#   &\le dH^2R_{\max}\frac{K^{1-\alpha/2}}{1-\alpha/2}.\end{aligned}$$
#
# This display is the chain's *shape*, not the whole bound. It drops two things: the constant $C$ hidden in Lemma 2's
# $\mathcal O(\cdot)$ (it carries $e$, $S_k$, $b$, $\gamma$ and $\nu$ of the proof), which multiplies every term, and the regret's
# reward-model term, a second sum of the same form. Both change constants, not the exponents this chapter is about.
#
# We check each step numerically on a grid of $K$, $H$ and $\alpha$, starting inside Lemma 2. First what the paper states, and
# what its proofs assume.

# %% [markdown]
# ### The statements
#
# > **Lemma 2** (KSD upper bound). *Under the Assumptions of Lemma 1 and thinning budget $\epsilon_k=\frac{\log(k)}{f(k)^2}$, for
# > the iterates of proposed Algorithm 1, it holds that $\mathbb{E}\big[\mathrm{KSD}(\Lambda_{\mathcal{D}_k})\big]=\mathcal{O}\big(\frac{\sqrt{k\log(k)}}{f(k)}\big)$,
# > where $f(k)$ lower-bounds the growth rate of the posterior's parameterization complexity (coreset size) as $|\mathcal{D}_k|\ge f(k)$.*
#
# > **Theorem 1** (Regret and coreset size trade-off). *Under the thinning budget $\epsilon_k=\frac{\log(k)}{f(k)^2}$ and coreset size
# > growth condition $f(k)=\sqrt{k^{\alpha+1}\log(k)}$ where $\alpha\in(0,1]$, the total Bayes regret for our KSD based posterior
# > thinning algorithm for model-based RL (cf. Algorithm 1) is given by $\mathbb{E}[\mathrm{Regret}_T]=\mathcal{O}\big(dT^{1-\frac\alpha2}H^{1+\frac\alpha2}\big)$
# > and coreset size ($M(T)$) order is given by $M(T)=\tilde\Omega\big(\sqrt{T^{1+\alpha}}\big)$.*
#
# The assumptions, collected from these statements and the appendix proofs:
#
# 1. *Lemma 1's*: the posteriors are continuously differentiable, and (inside its proof) $\mathrm{TV}(P^k,P^*)\le\mathrm{KSD}$ — tested in
#    *Lemma 1* below: false in general.
# 2. *Size*: $|\mathcal{D}_k|\ge f(k)$ in every episode. Algorithm 1 does not ensure it; `coreset_floor` does.
# 3. *Bounded diagonal*: $k_0(x,x)\le S_k^2$ for every candidate point of episode $k$ (the proof "restricts attention to regions"
#    where this holds).
# 4. *Exponential moment*: $b:=\mathbb{E}_{y\sim P}\big[e^{\gamma k_0(y,y)}\big]<\infty$ for some $\gamma>0$.
# 5. *Selection*: the episode's $H$ points are split into batches, and the best point of each batch (Stein-point MCMC's
#    choice) joins the dictionary. (The paper writes $M$ for $G$; we write $G$ because $M(T)$ is the coreset size.) The two
#    readings disagree: its text says "$G$ batches" (of $H/G$ candidates), so **$G$ points** join per episode; its formulas use
#    $H/G$ batches of $G$ candidates, so $\nu:=H/G$ points join, $\nu$ an integer. The proof's algebra is written with
#    $\nu=H/G$, and we follow the formulas.
# 6. *Dimension* (Theorem 1): Lemma 1 is proved for $d=1$ and extended to $d$ dimensions "assuming that the variables are
#    independent of each other in all the dimensions"; that is where the factor $d$ comes from.
#

# %% [markdown]
# Symbols of the proof:
#
# | symbol | meaning |
# |---|---|
# | $\Lambda_{\mathcal{D}_k}$ | the posterior (transition and reward model) represented by dictionary $\mathcal{D}_k$; $\mathrm{KSD}(\Lambda_{\mathcal{D}_k})$ is the V-statistic KSD of $\mathcal{D}_k$'s points |
# | $n_j=\lvert\mathcal{D}_j\rvert$ | dictionary size after episode $j$ ($n_0=0$) |
# | $G$, $\nu=H/G$ | the proof's split of an episode (the paper's $M$); points added per episode in the proof (`q` in the code) |
# | $S_k$, $b$, $\gamma$ | assumptions 3 and 4 |
# | $r_k>0$ | free constants of a Young-type inequality taken from Hawkins et al. (2022, Thm 5), one per episode |
# | $f_k$, $\lVert\cdot\rVert_{\mathcal{K}_0}$ | an element of $\mathcal{K}_0$, the RKHS of $k_0$, from that inequality, and the norm of $\mathcal{K}_0$; the proof uses only a bound on $\mathbb{E}\lVert f_k\rVert^2_{\mathcal{K}_0}$. Not the growth $f(k)$ |
#

# %% [markdown]
# ### The recursion, unrolled
#
# Adding episode $k$'s $\nu$ points and thinning with budget $\epsilon_k$ gives the proof's one-episode recursion (its eq. *recursion*)
# for $x_k:=\mathrm{KSD}^2(\Lambda_{\mathcal{D}_k})$:
#
# $$\begin{gathered}x_k\le A_k\,x_{k-1}+C_k+\epsilon_k,\\ A_k=\Big(\frac{n_{k-1}}{n_{k-1}+\nu }\Big)^2\Big(1+\frac \nu {r_k}\Big),\qquad C_k=\frac{\nu \,(S_k^2+r_k\lVert f_k\rVert^2_{\mathcal{K}_0})}{(n_{k-1}+\nu )^2}.\end{gathered}$$
#
# Unrolled from $x_0=0$ (induction on $k$: substitute the bound for $x_{k-1}$ into the one for $x_k$),
#
# $$x_k\le\sum_{i=1}^{k}(C_i+\epsilon_i)\prod_{j=i+1}^{k}A_j=\sum_{i=1}^{k}(C_i+\epsilon_i)\prod_{j=i}^{k-1}\Big(\frac{n_j}{n_j+\nu }\Big)^2\Big(1+\frac \nu {r_{j+1}}\Big).$$
#
# With $1+u\le e^u$, every product of the $(1+\nu /r_{j+1})$ is at most $\exp\big(\nu \sum_{j\le k}1/r_j\big)$, which comes out of the sum:
#
# $$\begin{gathered}\mathbb{E}\,x_k\le e^{\,\nu \sum_{j\le k}1/r_j}\,(T_1+T_2),\\ T_1=\mathbb{E}\sum_{i=1}^{k}C_i\prod_{j=i}^{k-1}\Big(\frac{n_j}{n_j+\nu }\Big)^2,\qquad
#   T_2=\mathbb{E}\sum_{i=1}^{k}\epsilon_i\prod_{j=i}^{k-1}\Big(\frac{n_j}{n_j+\nu }\Big)^2.\end{gathered}$$
#
# $T_1$ is the sampling term, $T_2$ the price of thinning. Check of the unrolling: iterate the recursion with equality on random
# coefficients and compare with the closed sum (an off-by-one in the product's range would fail), then the exponential bound:

# %%
rng = np.random.default_rng(7)
for k in (1, 2, 5, 40):
    a, c, eps = rng.uniform(0.2, 1.5, k + 1), rng.uniform(0, 1, k + 1), rng.uniform(0, 1, k + 1)   # index 1..k used
    x = 0.0
    for j in range(1, k + 1): x = a[j] * x + c[j] + eps[j]
    unrolled = sum((c[i] + eps[i]) * np.prod(a[i + 1:k + 1]) for i in range(1, k + 1))
    np.testing.assert_allclose(x, unrolled, rtol=1e-12)
q, r = 5.0, rng.uniform(0.5, 20, 41)
for i in range(1, 41):   # the product of (1 + q/r_{j+1}) over j = i..k-1 is at most exp(q Σ_{j<=k} 1/r_j), k = 40
    assert np.prod(1 + q / r[i + 1:41]) <= math.exp(q * (1 / r[1:41]).sum())
print("unrolled recursion = iterated recursion; exponential factor bounds every product")

# %% [markdown]
# ### The one-episode expansion: an erratum
#
# The recursion starts from the KSD² of $\mathcal D_{k-1}\cup\mathcal C$, where $\mathcal C$ holds the episode's new points. Its double
# sum splits into three parts:
#
# $$\begin{aligned}\sum_{i,j\in\mathcal D_{k-1}\cup\mathcal C}k_0(h_i,h_j)={}&\sum_{i,j\in\mathcal D_{k-1}}k_0(h_i,h_j)
#   +\sum_{m\in\mathcal C}\Big(k_0(h_m,h_m)+2\sum_{i\in\mathcal D_{k-1}}k_0(h_i,h_m)\Big)\\
#   &+\sum_{m\ne m'\in\mathcal C}k_0(h_m,h_{m'}).\end{aligned}$$
#
# The paper's expansion keeps the first two parts only. With one new point that is exact; with more it drops the new–new
# cross terms (the last sum), which have no sign. Its next line also writes the first sum as $\mathrm{KSD}^2(\mathcal D_{k-1})$,
# but that sum is $|\mathcal D_{k-1}|^2\,\mathrm{KSD}^2(\mathcal D_{k-1})$. A seeded example: 40 old points from the target $N(0,I_2)$
# and 10 new ones from $N(0.5,\,1.3^2I_2)$. The exact sum and the typeset one must differ by the cross terms, and the gap
# must be more than rounding:

# %%
rng = np.random.default_rng(25)
old = rng.normal(size=(40, 2))
new = rng.normal(size=(10, 2)) * 1.3 + 0.5
W = np.vstack([old, new])
Kw = stein_kernel(IMQ(), torch.from_numpy(W)[:, None], torch.from_numpy(W)[None],
                  torch.from_numpy(-W)[:, None], torch.from_numpy(-W)[None]).numpy()
exact = Kw.sum()
typeset = Kw[:40, :40].sum() + sum(Kw[m, m] + 2 * Kw[:40, m].sum() for m in range(40, 50))
cross = Kw[40:, 40:].sum() - np.trace(Kw[40:, 40:])
print(f"40 old + 10 new points: exact Σ k0 = {exact:.2f}, as typeset {typeset:.2f}, new–new cross terms {cross:+.2f}")
print(f"as KSD² (divided by 50²): exact {exact / 50 ** 2:.4f}, as typeset {typeset / 50 ** 2:.4f}")
np.testing.assert_allclose(exact, typeset + cross, rtol=1e-12)
assert abs(exact - typeset) > 0.02 * abs(exact)                               # the dropped terms matter
one = Kw[:41, :41]                                                            # one new point: the typeset expansion is exact
np.testing.assert_allclose(one.sum(), Kw[:40, :40].sum() + Kw[40, 40] + 2 * Kw[:40, 40].sum(), rtol=1e-12)
np.testing.assert_allclose(Kw[:40, :40].sum(), 40 ** 2 * ksd(old, -old) ** 2, rtol=1e-10)   # the |D_{k-1}|² factor

# %% [markdown]
# ### Lemma 2, the budget term $T_2$
#
# The proof bounds $T_2$ in three steps:
# (a) $\frac{n_j}{n_j+\nu }\le\frac{j}{j+1}$ because $n_j\le \nu \,j$ ($x/(x+\nu )$ increases in $x$);
# (b) $\prod_{j=i}^{k-1}\frac{j}{j+1}=\frac ik$ (telescoping); (c) with $\epsilon_i=i^{-(1+\alpha)}$,
# $\frac1{k^2}\sum_{i\le k}\epsilon_i i^2=\frac1{k^2}\sum_i i^{1-\alpha}\le k^{-\alpha}=\frac{k\log k}{f(k)^2}$, because $i^{1-\alpha}$ is
# non-decreasing for $\alpha\le1$. Step (b) exactly, in fractions; (c) on random dictionary-size sequences and a grid. Step (a) is
# algebra once its premise $n_j\le \nu j$ holds, and the sequences below are built to satisfy it, so the `# (a)` line only confirms
# the transcription; whether the premise holds for Algorithm 1 is point (e) of *Where the proof breaks* below.

# %%
for i, k in ((1, 7), (3, 12), (5, 5), (2, 40)):
    assert math.prod(Fraction(j, j + 1) for j in range(i, k)) == Fraction(i, k)

def T2_terms(sizes, q, alpha):
    "T_2 for one dictionary-size sequence |D_1..D_k|, the proof's bound (1/k²) Σ eps_i i², and k^-alpha."
    k = len(sizes); eps = thinning_budget(np.arange(1, k + 1), alpha)
    ratio = sizes / (sizes + q)
    T2 = sum(eps[i] * np.prod(ratio[i:k - 1]) ** 2 for i in range(k))
    return T2, (eps * np.arange(1, k + 1) ** 2).sum() / k ** 2, float(k) ** -alpha

rng, worst = np.random.default_rng(1), 0.0
for alpha in np.linspace(0, 1, 9):
    for q in (1, 5, 50):
        for k in (2, 10, 60, 300):
            step = rng.integers(0, q + 1, size=k); step[0] = max(step[0], 1)
            sizes = np.cumsum(step).astype(float)   # any thinning: grows by at most q per episode (the premise of (a))
            assert (sizes / (sizes + q) <= np.arange(1, k + 1) / np.arange(2, k + 2) + 1e-15).all()  # (a): illustration, true by construction
            T2, bound, rate = T2_terms(sizes, q, alpha)
            assert T2 <= bound * (1 + 1e-12) and bound <= rate * (1 + 1e-12)                             # (c)
            worst = max(worst, bound / rate)
print(f"T_2 chain holds on the grid; largest (1/k²)Σ eps_i i² / k^-alpha = {worst:.3f} (<= 1)")


# %% [markdown]
# ### Lemma 2, the sampling term $T_1$: a step that does not go through
#
# The printed bound on $T_1$ is (appendix, before "After simplification"; $H/M$ there is our $\nu$)
#
# $$T_1\le\frac{1}{f(k)^2}\sum_{i=1}^{k}\Big((\nu +4r_i)S_i^2+\frac{4b\,r_i\,\nu }{\gamma}e^{-\gamma S_i^2/2}\Big),$$
#
# with $r_j=\nu k$ chosen so that the factor $\exp(\nu \sum_{j\le k}1/r_j)$ equals $e$. The paper then states
# $T_1\le\mathcal{O}(k\log k/f(k)^2)$. But every summand is at least $r_i\,m$, where $m=\min_{s\ge0}\big(4s+\frac{4bq}{\gamma}e^{-\gamma s/2}\big)>0$,
# whatever $S_i$ is; with $r_i=\nu k$ the sum is at least $k\cdot \nu k\cdot m$, so the right-hand side is at least
# $mq\frac{k^2}{f(k)^2}$ — a factor $mq\frac{k}{\log k}$ more than claimed. No other choice of $r_j$ helps:
# by Cauchy–Schwarz $\sum_j r_j\cdot\sum_j 1/r_j\ge k^2$, so keeping the exponential bounded forces $\sum_j r_j\gtrsim \nu k^2$.
# Followed literally, the chain gives $\mathbb{E}\,\mathrm{KSD}^2=\mathcal{O}(\nu k^2/f(k)^2)=\mathcal{O}(k^{1-\alpha}/\log k)$, which does not
# vanish for $\alpha<1$. We state this as a gap in the proof (we could not reproduce the "simplification"), not as a
# disproof of the rate; the experiment below measures what actually happens.
#
# The cell evaluates *our transcription* of the printed bound, minimised over $S_i$, at two values of $\nu$. It is an
# illustration of the argument above (the ratio to the claimed order grows like $k/\log k$), not an independent test of the paper:

# %%
def T1_printed_min(k, q, b=1.0, gamma=1.0):
    "The printed T_1 bound times f(k)², minimised over S_i² >= 0, with r_i = qk (q = H/G points per episode)."
    r = q * k
    s = np.linspace(0, 50, 20001)
    per_term = ((q + 4 * r) * s + 4 * b * r * q / gamma * np.exp(-gamma * s / 2)).min()
    return k * per_term

kk = np.array([10, 100, 1000, 10000])
for q in (10, 20):
    ratios = np.array([T1_printed_min(k, q) / (k * math.log(k)) for k in kk])
    print(f"q={q:<3} (printed T_1 bound)/(k log k/f(k)^2) at k = 10..10^4:", np.round(ratios, 1),
          "  divided by k/log k:", np.round(ratios / (kk / np.log(kk)), 2))
    # an illustration of the argument above (our transcription of the printed bound), not a test of the paper
    assert (np.diff(ratios) > 0).all() and np.ptp(ratios / (kk / np.log(kk))) < 0.05 * ratios[0] / (10 / math.log(10))

# %% [markdown]
# ### Theorem 1: the sum and its integral bound
#
# $\sqrt{k\log k}/f(k)=k^{-\alpha/2}$ exactly for $k\ge2$ (at $k=1$ it is $0/0$; Lemma 2's $\mathcal{O}(\cdot)$ does not bound the first
# episode anyway, and we count it as $1^{-\alpha/2}=1$, which only makes the sum larger). Since $x^{-\alpha/2}$ is non-increasing,
# $k^{-\alpha/2}\le\int_{k-1}^{k}x^{-\alpha/2}dx$ and
#
# $$\sum_{k=1}^{K}k^{-\alpha/2}\le\int_0^K x^{-\alpha/2}dx=\frac{K^{1-\alpha/2}}{1-\alpha/2},$$
#
# finite for all $\alpha\in[0,1]$ ($1-\alpha/2\ge\tfrac12$), with equality at $\alpha=0$ (both sides are $K$). **Erratum.** The
# paper (eq. integral_bound) writes $\frac{2}{1-\alpha/2}$. That is still an upper bound — just twice the needed constant,
# and asymptotically loose by exactly 2, since $\sum_{k\le K}k^{-\alpha/2}\ge\int_1^{K+1}x^{-\alpha/2}dx$ and the ratio tends to 1.
# The same equation also writes the integral as $T^{1-\alpha/2}H^{1+\alpha/2}$: the integral is
# $(T/H)^{1-\alpha/2}/(1-\alpha/2)$; the $H^{1+\alpha/2}$ appears only after multiplying by the prefactor $dH^2R_{\max}$.

# %%
#| export
_EXACT_TERMS = 10 ** 6  # regret_sum adds this many terms one by one; the rest by Euler–Maclaurin

def _power_sum(n: int, s: float) -> float:
    "Σ_{k=1}^n k^-s term by term (n <= _EXACT_TERMS: one float64 array of at most 8 MB)."
    return float((np.arange(1, n + 1, dtype=np.float64) ** -s).sum())

def _em_tail(K: int, s: float, N: int = _EXACT_TERMS) -> float:
    """Σ_{k=N+1}^K k^-s by Euler–Maclaurin up to the B_4 term;
    |error| <= s(s+1)(s+2) N^-(s+3) / 720 (< 1e-22 at N = 10^6)."""
    Kf, Nf = float(K), float(N)                     # OverflowError beyond 1.8e308
    Ks, Ns = Kf ** -s, Nf ** -s                     # -s is exact;
                                                    # K^(1-s) = K · K^-s keeps 1-s's rounding out of the power
    x = lambda m: Ks * Kf ** m - Ns * Nf ** m       # K^(m-s) - N^(m-s), m integer
    return x(1) / (1 - s) + x(0) / 2 - s * x(-1) / 12 + s * (s + 1) * (s + 2) * x(-3) / 720

def regret_sum(K, alpha: float) -> float:
    """Σ_{k=1}^K sqrt(k log k) / f(k) = Σ_{k=1}^K k^(-alpha/2): the
    episode sum in the proof of Theorem 1 (bounded memory, any K)."""
    _check_alpha(alpha)
    K = _check_episodes(K)
    s = float(alpha) / 2
    if K <= _EXACT_TERMS: return _power_sum(K, s)
    try: return _power_sum(_EXACT_TERMS, s) + _em_tail(K, s)
    except OverflowError: raise OverflowError(f"`K` ({len(str(K))} digits) is too large for a float") from None

def regret_sum_bound(K, alpha: float) -> float:
    "The integral bound K^(1-alpha/2) / (1-alpha/2) on `regret_sum` (no factor 2)."
    _check_alpha(alpha)
    K = _check_episodes(K)
    a = float(alpha)
    try: return float(K) ** (1 - a / 2) / (1 - a / 2)
    except OverflowError: raise OverflowError(f"`K` ({len(str(K))} digits) is too large for a float") from None


# %%
ks = np.arange(2, 3001)
for a in np.linspace(0, 1, 11):   # sqrt(k log k)/f(k) = k^-alpha/2 exactly
    np.testing.assert_allclose(np.sqrt(ks * np.log(ks)) / growth(ks, a), ks ** (-a / 2), rtol=1e-12)
rows = []
for a in (0, 0.25, 0.5, 0.75, 1):
    for K in (1, 2, 3, 10, 100, 10_000, 1_000_000):
        s, b = regret_sum(K, a), regret_sum_bound(K, a)
        lower = ((K + 1) ** (1 - a / 2) - 1) / (1 - a / 2)        # the integral from 1 to K+1
        assert lower - 1e-9 <= s <= b * (1 + 1e-12), (a, K)
        rows.append((a, K, s / b))
    assert rows[-1][2] > 0.998   # the constant 1 is sharp as K grows: the paper's 2 is loose by a factor 2
assert all(abs(r - 1) < 1e-12 for a, K, r in rows if a == 0)   # equality at alpha = 0
print("sum / integral bound at K = 10^6:", {a: round(r, 5) for a, K, r in rows if K == 1_000_000})


# %% [markdown]
# **Any $K$, in bounded memory.** Adding $K$ terms one by one in one array needs $16K$ bytes ($K=10^9$: 16 GB). So
# `regret_sum` adds the first $N=10^6$ terms that way and the rest by the Euler–Maclaurin formula with $f(x)=x^{-s}$, $s=\alpha/2$:
#
# $$\begin{aligned}\sum_{k=N+1}^{K}f(k)&=\int_N^K f+\frac{f(K)-f(N)}2+\frac{f'(K)-f'(N)}{12}\\ &\quad-\frac{f'''(K)-f'''(N)}{720}+R,\\
#   |R|&\le\frac{1}{720}\int_N^K|f^{(4)}|\le\frac{s(s+1)(s+2)}{720\,N^{s+3}}\end{aligned}$$
#
# (the periodic Bernoulli function $\tilde B_4$ is bounded by $|B_4|=1/30$), below $10^{-22}$ for every $\alpha$ — far below the float
# rounding of a sum that exceeds $10^3$. Checked against the exact sum (added in blocks of $10^6$, `math.fsum` over the blocks) at
# moderate $K$ just past and well past $N$, and for time and peak memory at $K=10^9$ and $10^{18}$:

# %%
def regret_sum_blocks(K, alpha, block=10 ** 6):
    "Σ_{k<=K} k^(-alpha/2) term by term, in blocks (the reference; slow for large K)."
    return math.fsum(float((np.arange(i, min(i + block, K + 1), dtype=np.float64) ** (-alpha / 2)).sum())
                     for i in range(1, K + 1, block))

s_grid = np.linspace(0, 0.5, 501)[1:]
R_bound = (s_grid * (s_grid + 1) * (s_grid + 2) / (720 * float(_EXACT_TERMS) ** (s_grid + 3))).max()
print(f"Euler–Maclaurin remainder bound at N = 10^6, worst alpha: {R_bound:.1e}")
assert R_bound < 1e-22
worst = 0.0
for a in (0, 0.1, 0.5, 0.9, 1):
    for K in (_EXACT_TERMS, _EXACT_TERMS + 1, 2 * _EXACT_TERMS + 7, 12_345_678):
        exact = regret_sum_blocks(K, a)
        worst = max(worst, abs(regret_sum(K, a) - exact) / exact)
print(f"largest relative difference from the block sum, K up to 1.2e7: {worst:.1e}")
assert worst < 1e-14
for K in (10 ** 9, 10 ** 18):
    tracemalloc.start(); t0 = time.perf_counter(); v = regret_sum(K, 0.5); dt = time.perf_counter() - t0
    peak = tracemalloc.get_traced_memory()[1]; tracemalloc.stop()
    print(f"regret_sum({K:.0e}, 0.5) = {v:.10e} in {1e3 * dt:.0f} ms, peak memory {peak / 1e6:.0f} MB; "
          f"bound {regret_sum_bound(K, 0.5):.10e}")
    assert peak < 20e6 and v <= regret_sum_bound(K, 0.5)
assert regret_sum(10 ** 18, 0) == 1e18 and regret_sum(10 ** 300, 0) == 1e300
with pytest.raises(OverflowError, match="`K` .* too large"): regret_sum(10 ** 400, 0.5)
with pytest.raises(OverflowError, match="`K` .* too large"): regret_sum_bound(10 ** 400, 0.5)

# %% [markdown]
# **Where the factor 2 is useful after all.** The regret is summed over $K=\lceil T/H\rceil$ episodes, but the paper states the
# bound in terms of $T/H$. When $H$ does not divide $T$, $\lceil T/H\rceil>T/H$ and the sharp form
# $\frac{(T/H)^{1-\alpha/2}}{1-\alpha/2}$ can be *violated* (e.g. $\alpha=0$, $T=H+1$: the sum is 2, the bound $1+1/H$). The
# paper's $\frac{2}{1-\alpha/2}(T/H)^{1-\alpha/2}$ covers it, because $\lceil x\rceil\le2x$ for $x\ge1$ and $(2x)^p\le2x^p$ for $p\le1$. So:
# with $K$ episodes the constant is 1; in terms of $T/H$ with a ceiling, the 2 is needed. Checked on a grid of $T$, $H$, $\alpha$:

# %%
violations = 0
for a in (0, 0.25, 0.5, 0.75, 1):
    for H in (1, 7, 50, 200):
        for T in (H, H + 1, 2 * H - 1, 10 * H + 3, 1000 * H + 1):
            K, x = math.ceil(T / H), T / H
            s = regret_sum(K, a)
            assert s <= regret_sum_bound(K, a) * (1 + 1e-12)                     # sharp, in K
            assert s <= 2 * x ** (1 - a / 2) / (1 - a / 2) * (1 + 1e-12)        # the paper's form, in T/H
            violations += s > x ** (1 - a / 2) / (1 - a / 2) * (1 + 1e-12)      # sharp form in T/H: can fail
print(f"the constant-1 bound written in T/H fails in {violations} grid cells (so the paper's 2 is needed there)")
assert violations > 0 and regret_sum(2, 0) > (1 + 1 / 7) / 1   # T = H + 1, H = 7, alpha = 0


# %% [markdown]
# ### The orders
#
# Multiplying by $dH^2R_{\max}$: $dH^2R_{\max}\frac{(T/H)^{1-\alpha/2}}{1-\alpha/2}=\frac{dR_{\max}}{1-\alpha/2}T^{1-\alpha/2}H^{1+\alpha/2}$, so
#
# $$\begin{gathered}\mathbb{E}[\mathrm{Regret}_T]=\mathcal{O}\big(dH^{1+\alpha/2}T^{1-\alpha/2}\big),\\ M(T)\ge f(K)=\Big(\frac TH\Big)^{\frac{1+\alpha}{2}}\sqrt{\log\tfrac TH}=\tilde\Omega\big(T^{\frac{1+\alpha}2}\big).\end{gathered}$$
#
# No logarithm survives in the regret for any $\alpha\in[0,1]$ (the $\log k$ of $f$ cancels against Lemma 2's); the coreset
# order keeps $\sqrt{\log}$, hence the tilde, and hides $H^{-(1+\alpha)/2}$. Exact exponents come back as fractions for
# rational input:

# %%
#| export
def regret_exponents(alpha):
    """(exponent of T, exponent of H) in the regret order O(d H^(1+alpha/2) T^(1-alpha/2));
    Fractions for int/Fraction alpha."""
    _check_alpha(alpha)
    a = (Fraction(int(alpha)) if isinstance(alpha, numbers.Integral)
         else Fraction(alpha) if isinstance(alpha, Fraction)
         else float(alpha))
    return 1 - a / 2, 1 + a / 2

def coreset_exponents(alpha):
    """(exponent of T, exponent of H) in the floor f(T/H) ~ (T/H)^((1+alpha)/2) (up to sqrt log):
    M(T) = Ω̃(T^((1+alpha)/2))."""
    _check_alpha(alpha)
    a = (Fraction(int(alpha)) if isinstance(alpha, numbers.Integral)
         else Fraction(alpha) if isinstance(alpha, Fraction)
         else float(alpha))
    return (1 + a) / 2, -(1 + a) / 2


# %%
assert regret_exponents(Fraction(1, 2)) == (Fraction(3, 4), Fraction(5, 4))
assert regret_exponents(1) == (Fraction(1, 2), Fraction(3, 2)) and regret_exponents(0) == (1, 1)
np.testing.assert_allclose(regret_exponents(0.3), (0.85, 1.15))
assert coreset_exponents(Fraction(1, 2)) == (Fraction(3, 4), Fraction(-3, 4))

# %% [markdown]
# ### The trade-off, drawn
#
# The chapter's title in one line: for every $\alpha$, the $T$-exponent of the regret plus the $T$-exponent of the dictionary size is
#
# $$\Big(1-\frac\alpha2\Big)+\frac{1+\alpha}2=\frac32 .$$
#
# Every unit of $\alpha$ buys half a unit of regret exponent and costs half a unit of dictionary exponent. The two ends: $\alpha=0$
# keeps $\sqrt T$ points and has linear (vacuous) regret; $\alpha=1$ has MPC-PSRL's $\sqrt T$ regret and keeps $T$ points, no
# compression in order. Checked exactly on rational $\alpha$ and in floats on a grid:

# %%
for a in [Fraction(i, 12) for i in range(13)]:
    assert regret_exponents(a)[0] + coreset_exponents(a)[0] == Fraction(3, 2)
a_grid = np.linspace(0, 1, 101)
e_reg = np.array([regret_exponents(float(a))[0] for a in a_grid])
e_size = np.array([coreset_exponents(float(a))[0] for a in a_grid])
np.testing.assert_allclose(e_reg + e_size, 1.5, rtol=1e-15)
fig, ax = plt.subplots(figsize=(6, 3.6))
ax.plot(a_grid, e_reg, "C3", label=r"regret: $T^{1-\alpha/2}$")
ax.plot(a_grid, e_size, "C0", label=r"dictionary size: $T^{(1+\alpha)/2}$")
ax.plot(a_grid, e_reg + e_size, "k--", label="sum = 3/2")
ax.axhline(1, color="grey", lw=0.8, ls=":")
ax.text(0.02, 1.02, "linear in T", color="grey", fontsize=8)
ax.set(xlabel=r"$\alpha$", ylabel="exponent of T", ylim=(0.4, 1.6),
       title="Theorem 1's trade-off: the two T-exponents always add to 3/2")
ax.legend(fontsize=8, loc="center right")
plt.tight_layout(); plt.show()


# %% [markdown]
# The exponents are *asymptotic* slopes of the bound. Check them against the bound itself, not only the algebra: the bound
# $B(T,H)=dH^2\sum_{k\le\lceil T/H\rceil}k^{-\alpha/2}$ is computed exactly and its log–log slope in $T$ (at fixed $H$) and in $H$
# (at fixed $T$) is fitted; the floor $f(\lceil T/H\rceil)$ likewise, where the $\sqrt{\log}$ adds $\frac{1}{2\log K}$ to the local slope.

# %%
def loglog_slope(x, y): return np.polyfit(np.log(x), np.log(y), 1)[0]

def B(T, H, a): return H ** 2 * regret_sum(math.ceil(T / H), a)

Ts, Hs = np.logspace(6, 7, 5).astype(int), np.array([10, 20, 40, 80])
for a in (0, 0.25, 0.5, 0.75, 1):
    eT, eH = regret_exponents(a)
    sT = loglog_slope(Ts, [B(T, 50, a) for T in Ts])
    sH = loglog_slope(Hs, [B(10 ** 7, H, a) for H in Hs])
    cT = loglog_slope(Ts, [growth(math.ceil(T / 50), a) for T in Ts])
    log_corr = 1 / (2 * math.log(Ts.mean() / 50))
    assert abs(sT - eT) < 0.01 and abs(sH - eH) < 0.01, (a, sT, sH)
    assert abs(cT - coreset_exponents(a)[0] - log_corr) < 0.01, (a, cT)
print("fitted slopes of the exact bound match regret_exponents and coreset_exponents (tolerance 0.01)")


# %% [markdown]
# ### Table 2, regenerated
#
# The paper's Table 2 ("Tradeoff for different values of α"), from the code, with the two rows it omits. **Erratum:** its row
# $\alpha=0.5$ says $\mathcal{O}(dH^{7/4}T^{1/4})$; Theorem 1 gives $T^{1-1/4}=T^{3/4}$ and $H^{1+1/4}=H^{5/4}$. (The printed row would be a
# regret that *improves* on $\alpha=1$ in $T$ — $T^{1/4}$ versus $T^{1/2}$ — while keeping fewer points, contradicting the trade-off
# the table is meant to show.)

# %%
def power(base, e):
    if e == 0: return ""
    if e == 1: return base
    return f"{base}^{{{e}}}" if e.denominator == 1 else f"{base}^{{{e.numerator}/{e.denominator}}}"

def table2_rows(alphas=(Fraction(0), Fraction(1, 4), Fraction(1, 2), Fraction(3, 4), Fraction(1))):
    rows = []
    for a in alphas:
        eT, eH = regret_exponents(a)
        cT, _ = coreset_exponents(a)
        rows.append((a, f"O(d{power('H', eH)}{power('T', eT)})", f"Ω̃({power('T', cT)})"))
    return rows

paper_table2 = {Fraction(0): ("O(dHT)", "Ω̃(T^{1/2})"), Fraction(1, 2): ("O(dH^{7/4}T^{1/4})", "Ω̃(T^{3/4})"),
                Fraction(1): ("O(dH^{3/2}T^{1/2})", "Ω̃(T)")}
print(f"{'alpha':<6} {'regret (theorem)':<22} {'M(T)':<14} paper's Table 2")
for a, reg, size in table2_rows():
    paper = paper_table2.get(a)
    note = "" if paper is None else ("same" if paper == (reg, size) else f"DIFFERS: paper says {paper[0]}")
    print(f"{str(a):<6} {reg:<22} {size:<14} {note}")
ours = {a: (r, s) for a, r, s in table2_rows()}
assert ours[Fraction(1, 2)] == ("O(dH^{5/4}T^{3/4})", "Ω̃(T^{3/4})") != paper_table2[Fraction(1, 2)]
assert ours[Fraction(0)] == paper_table2[Fraction(0)] and ours[Fraction(1)] == paper_table2[Fraction(1)]

# %% [markdown]
# ### Table 1, checked
#
# The paper's Table 1 compares Bayes regret and "coreset size" with earlier posterior-sampling methods: tabular PSRL variants
# ($\tilde{\mathcal{O}}(HS\sqrt{AT})$, $\tilde{\mathcal{O}}(H\sqrt{SAT})$, …) and MPC-PSRL ($\tilde{\mathcal{O}}(H^{3/2}d\sqrt T)$), all with coreset
# $\Omega(T)$ because they keep every point. Its KSRL row reads $\tilde{\mathcal{O}}(dH^{1+\alpha/2}T^{1-\alpha/2})$ and $\Omega(\sqrt{T^{1+\alpha}})$;
# the caption claims sublinear regret *and* coreset size "for any $\alpha\in(0,1]$", and that $\alpha=1$ recovers MPC-PSRL. Against
# Theorem 1 and the derivation above:
#
# * **regret**: the theorem's $\mathcal{O}$ has no logarithm (*The orders*); the table's $\tilde{\mathcal{O}}$ is looser, not wrong.
# * **coreset**: the theorem's $\tilde\Omega$ carries $\sqrt{\log}$; the table drops the tilde. Either way it is a *lower* bound — the
#   size the dictionary must at least have (assumption 2) — while the other rows' $\Omega(T)$ is what those methods store. The
#   column compares a required minimum with actual storage.
# * **"sublinear for any $\alpha\in(0,1]$"**: the regret exponent $1-\alpha/2$ is below 1 for every $\alpha>0$; the coreset exponent
#   $\frac{1+\alpha}2$ is below 1 only for $\alpha<1$. At $\alpha=1$ the coreset is $\tilde\Omega(T)$, the dense methods' order.
# * **$\alpha=1$ recovers MPC-PSRL's exponents** $dH^{3/2}T^{1/2}$ — with no compression in order.

# %%
for a in (Fraction(1, 4), Fraction(1, 2), Fraction(3, 4), Fraction(1)):
    (eT, eH), (cT, _) = regret_exponents(a), coreset_exponents(a)
    print(f"alpha = {str(a):<4}: regret T^{eT} H^{eH}, coreset T^{cT}: regret sublinear {eT < 1}, coreset sublinear {cT < 1}")
    assert eT < 1 and (cT < 1) == (a < 1)
assert regret_exponents(1) == (Fraction(1, 2), Fraction(3, 2))   # MPC-PSRL's H^{3/2} T^{1/2}

# %% [markdown]
# ### The edges, honestly
#
# * **$\alpha=0$**: regret $\mathcal{O}(dHT)$ is vacuous — the mean reward per step lies in $[-R_{\max},R_{\max}]$, so each step's
#   regret is at most $2R_{\max}$ and $\mathrm{Regret}_T\le2TR_{\max}$ whatever the algorithm does; $dHT$ is larger. Lemma 2 then gives $\mathbb{E}\,\mathrm{KSD}=\mathcal{O}(1)$: no consistency.
#   $f(k)=\sqrt{k\log k}$ and $\epsilon_k=1/k$.
# * **$\alpha=1$**: $f(k)=k\sqrt{\log k}$ and $M(T)=\tilde\Omega(T)$, i.e. *no* sublinear coreset (Table 1's "sublinear ... coreset
#   size for any $\alpha\in(0,1]$" fails at $\alpha=1$). Worse, the floor is eventually infeasible: the dictionary can hold at most
#   $kH$ points (the proof's accounting: $k\nu$), and $f(k)\le kH$ needs $\sqrt{\log k}\le H$, i.e. $k\le e^{H^2}$ — harmless for
#   $H=200$, binding for small $H$. For $\alpha<1$, $f(k)\le k\nu$ holds for all large $k$. The experiment below caps the floor at the
#   number of points available.
# * The coreset order is a **floor the theory requires**, not a saving it proves: nothing in Theorem 1 bounds $|\mathcal{D}_k|$
#   from above. Whether thinning actually keeps the dictionary near $f(k)$ is an empirical question (next sections).
# * **At the paper's scales the bound is vacuous for every $\alpha$.** Take the pusher: $d=2d_s+d_a=47$, $H=150$, and
#   $T=30{,}000$ steps (200 episodes). Per step and per unit $R_{\max}$, the order $dH^{1+\alpha/2}T^{1-\alpha/2}/T$ and the proof's own
#   bound $dH^2\sum_{k\le K}k^{-\alpha/2}/T$ are computed in the next cell: both are in the hundreds or thousands, against the trivial 2.
#   The order drops below 2 only at $T>(dH^{1+\alpha/2}/2)^{2/\alpha}$, e.g. about $2\cdot10^{16}$ steps at $\alpha=\tfrac12$.

# %%
d_p, H_p, T_p = 2 * 20 + 7, 150, 30_000
for a in (0.25, 0.5, 1.0):
    order = d_p * H_p ** (1 + a / 2) * T_p ** (1 - a / 2) / T_p
    proof = d_p * H_p ** 2 * regret_sum(math.ceil(T_p / H_p), a) / T_p
    T_useful = (d_p * H_p ** (1 + a / 2) / 2) ** (2 / a)
    print(f"pusher, alpha = {a}: bound per step / R_max: order {order:,.0f}, proof's bound {proof:,.0f} (trivial: 2); "
          f"order < 2 from T = {T_useful:.1e}")
    assert min(order, proof) > 100 * 2       # vacuous by more than two orders of magnitude
    if a == 0.5: assert 1800 < order < 1950  # "about 1,900 R_max per step" (summary)
    assert d_p * H_p ** (1 + a / 2) * (2 * T_useful) ** (-a / 2) < 2 < d_p * H_p ** (1 + a / 2) * (T_useful / 2) ** (-a / 2)

# %%
for H in (1, 2, 3):   # the alpha = 1 floor exceeds the kH points that exist once sqrt(log k) > H
    k_bad = next(k for k in range(2, 10 ** 6) if coreset_floor(k, 1) > k * H)
    print(f"H = {H}: ceil(f(k)) > kH first at k = {k_bad} (e^(H^2) = {math.exp(H * H):.0f})")
    assert 0.5 * math.exp(H * H) < k_bad < 2 * math.exp(H * H) + 3

# %% [markdown]
# ## Lemma 1 (TV ≤ KSD): an assumption, not a fact
#
# Lemma 1 bounds the value error by $HR_{\max}\,\mathrm{KSD}$ via $\mathrm{TV}(P^k,P^*)\le\mathrm{KSD}$. Its proof writes
# $\mathrm{TV}=\sup_{\|f\|_\infty\le1}|\int f\,dp-\int f\,dq|$ (that is *twice* the usual TV, $\int|p-q|$), restricts to bounded RKHS
# functions, and then claims this set sits inside the Stein class, whose members have $\int f\,dp=0$. Two steps fail:
#
# * Restricting the supremum to bounded RKHS functions can only lower it: TV $\ge$ the supremum over that smaller set, not $=$.
#   A bound on the smaller supremum does not bound TV.
# * The inclusion is false. Constants are not a counterexample (the IMQ and RBF kernels' RKHS lies in $C_0$, the functions that
#   vanish at infinity, and holds no constant), but $f=k(0,\cdot)$ is: it is in the RKHS with $\|f\|_{\mathcal H}=\sqrt{k(0,0)}=1$,
#   bounded by $k(0,0)=1$, and for $p=N(0,1)$ and IMQ$(1,-\frac12,1)$, $\int f\,dp=\mathbb E_p(1+X^2)^{-1/2}\approx0.79\ne0$ (computed
#   below), while every member of the Stein class has mean 0 under $p$.
#
# The KSD is a supremum over a *different* set, $\{\mathcal{A}_pg:\|g\|_{\mathcal{H}}\le1\}$, and the two cannot be compared in
# general. The conclusion stands on two counterexamples, not on the failed inclusion:
#
# 1. **Scale.** Multiply the base kernel by $\lambda>0$: every KSD is multiplied by $\sqrt\lambda$, TV is unchanged. For any $p\ne q$, a
#    small enough $\lambda$ gives TV > KSD. The same happens when the data are measured in other units at a fixed lengthscale.
# 2. **Oscillation.** KSD with an IMQ kernel detects non-convergence and is controlled by Wasserstein convergence (Gorham &
#    Mackey 2017, for targets with a Lipschitz score that are distantly dissipative, as $N(0,1)$ is): both are much weaker than convergence in TV. $q_n(x)=p(x)(1+a\sin nx)$ converges to $p$ weakly and in
#    Wasserstein distance, and $\mathrm{KSD}(q_n)\to0$ (computed below), while $\mathrm{TV}(q_n,p)\to a/\pi$. No constant $C$ gives
#    $\mathrm{TV}\le C\cdot\mathrm{KSD}$.
#
# So the regret theorem stands on Lemma 1 only as an **assumption** ("the posterior family is one where TV is controlled by
# KSD, with constant 1 in these units"). Below: where it holds and where it fails for shifted Gaussians, and the two
# counterexamples, with KSDs computed by the package's own code and checked against closed forms. First $f=k(0,\cdot)$: its
# mean under $p=N(0,1)$ by quadrature and by Monte Carlo, its sup norm, and its RKHS norm:

# %%
mean_f = integrate.quad(lambda z: (1 + z * z) ** -0.5 * math.exp(-z * z / 2) / math.sqrt(2 * math.pi), -np.inf, np.inf)[0]
zs = np.random.default_rng(12).normal(size=(200_000, 1))
f_vals = IMQ()(torch.zeros(1, 1, dtype=torch.float64), torch.from_numpy(zs)).numpy()      # k(0, z)
print(f"E_p k(0, X) = {mean_f:.4f} (quadrature), {f_vals.mean():.4f} ± {f_vals.std() / math.sqrt(len(zs)):.4f} (Monte Carlo)")
np.testing.assert_allclose(mean_f, 0.79, atol=0.005)
assert abs(f_vals.mean() - mean_f) < 4 * f_vals.std() / math.sqrt(len(zs))
assert f_vals.max() <= 1.0 and IMQ()(torch.zeros(1, 1), torch.zeros(1, 1)).item() == 1.0   # sup |f| = k(0, 0) = 1 = ||f||²_H


# %% [markdown]
# ### Shifted Gaussians
#
# $p=N(0,1)$, $q=N(\mu,1)$. $\mathrm{TV}=2\Phi(|\mu|/2)-1$ (usual, $\sup_A|P(A)-Q(A)|$). Because $s_p-s_q=-\mu$ is constant,
# $\mathrm{KSD}^2=\mathbb{E}_{x,y\sim q}[(s_p-s_q)(x)(s_p-s_q)(y)k(x,y)]=\mu^2\,\mathbb{E}_{z\sim N(0,2)}\big[(1+z^2/\ell^2)^{-1/2}\big]$ for IMQ$(1,-\tfrac12,\ell)$.
# First the closed form against the sample estimate (`ksd_u`, unbiased for KSD²) and the known 2-D value of `01_core`,
# $\frac{\sqrt\pi}2e^{1/4}\mathrm{erfc}(\frac12)$. (In the first case, $\mu=\ell=1$, the closed form is $\mathrm{KSD}^2=0.71$.)

# %%
def imq_mean_n02(ell, d=1):
    "E_{z ~ N(0, 2 I_d)} (1 + |z|²/ell²)^(-1/2), by quadrature (d = 1, or d = 2 via |z|² ~ Exp(mean 4))."
    if d == 1: f = lambda z: (1 + z * z / ell ** 2) ** -0.5 * np.exp(-z * z / 4) / math.sqrt(4 * math.pi)
    else: f = lambda t: (1 + t / ell ** 2) ** -0.5 * np.exp(-t / 4) / 4
    return integrate.quad(f, -np.inf if d == 1 else 0, np.inf, epsabs=1e-13, epsrel=1e-12, limit=200)[0]

def tv_shift(mu): return math.erf(abs(mu) / (2 * math.sqrt(2)))   # 2 Phi(|mu|/2) - 1

def ksd_shift(mu, ell): return abs(mu) * math.sqrt(imq_mean_n02(ell))

np.testing.assert_allclose(imq_mean_n02(1.0, d=2), math.sqrt(math.pi) / 2 * math.exp(0.25) * math.erfc(0.5), rtol=1e-9)
rng = np.random.default_rng(2)
for mu, ell in ((1.0, 1.0), (0.5, 0.3), (2.0, 3.0)):
    kern = IMQ(lengthscale=ell)
    samples = rng.normal(mu, 1, size=(10, 1000, 1))                 # 10 independent samples of n = 1000
    u2 = np.array([ksd_u(x, -x, kern) for x in samples])
    se = u2.std(ddof=1) / np.sqrt(len(u2))
    print(f"mu={mu}, ell={ell}: closed form KSD^2 = {ksd_shift(mu, ell) ** 2:.4f}, ksd_u {u2.mean():.4f} ± {se:.4f}")
    assert abs(u2.mean() - ksd_shift(mu, ell) ** 2) < 4 * se
np.testing.assert_allclose(ksd_shift(1.0, 1.0) ** 2, 0.71, atol=0.005)

# %% [markdown]
# The V-statistic `ksd` is biased: $\mathbb E\,\mathrm{KSD}_V^2=\mathrm{KSD}^2+\frac1n\big(\mathbb E_q k_0(x,x)-\mathrm{KSD}^2\big)$, since its $n$ diagonal
# terms have mean $\mathbb E_qk_0(x,x)$ and its $n(n-1)$ off-diagonal ones have mean $\mathrm{KSD}^2$. For $q=N(1,1)$, $\ell=1$:
# $k_0(x,x)=x^2+1$, so $\mathbb E_qk_0(x,x)=3$. At $n=4$ the bias is $(3-0.71)/4=0.57$, against $3/4$ for the cruder
# "$\mathbb E k_0(x,x)/n$"; 20,000 samples of 4 points tell the two apart:

# %%
Xb = torch.from_numpy(np.random.default_rng(13).normal(1.0, 1, size=(20_000, 4, 1)))
V2 = stein_kernel(IMQ(), Xb[:, :, None], Xb[:, None], -Xb[:, :, None], -Xb[:, None]).sum((1, 2)).numpy() / 16
se_v = V2.std(ddof=1) / math.sqrt(len(V2))
k2 = ksd_shift(1.0, 1.0) ** 2
print(f"mean V² at n = 4: {V2.mean():.4f} ± {se_v:.4f};  KSD² + (3 - KSD²)/4 = {k2 + (3 - k2) / 4:.4f};  KSD² + 3/4 = {k2 + 0.75:.4f}")
assert abs(V2.mean() - (k2 + (3 - k2) / 4)) < 4 * se_v and abs(V2.mean() - (k2 + 0.75)) > 10 * se_v

# %% [markdown]
# Now the grid: TV against KSD over $\mu$ and the lengthscale $\ell$ (and the paper's doubled TV). For $\mu\to0$ both are linear in
# $|\mu|$, with $\mathrm{TV}/\mathrm{KSD}\to\big(\sqrt{2\pi\,\mathbb{E}k(z)}\big)^{-1}$; for small $\ell$, $\mathbb{E}k(z)\to0$ (roughly like $\ell\log(1/\ell)$), so KSD
# shrinks while TV does not and the inequality fails; for large $|\mu|$, TV saturates at 1 while KSD grows, so it holds:

# %%
mus, ells = np.logspace(-2, 1, 40), np.logspace(-2, 1, 40)
Ek = np.array([imq_mean_n02(l) for l in ells])
TV = np.array([tv_shift(m) for m in mus])[:, None]
KSD = mus[:, None] * np.sqrt(Ek)[None, :]
holds, holds_paper = TV <= KSD, 2 * TV <= KSD
print(f"TV <= KSD holds in {holds.mean():.0%} of the (mu, ell) grid; the paper's 2·TV <= KSD in {holds_paper.mean():.0%}")
print("at ell = 1 (the default IMQ):", "holds for every mu" if holds[:, np.argmin(abs(ells - 1))].all() else "fails somewhere")
assert holds.any() and not holds.all() and not holds_paper.all()
assert not holds[0, 0] and holds[-1, -1]   # small mu, small ell: fails; large mu, large ell: holds

fig, ax = plt.subplots(figsize=(6.5, 4.2))
cs = ax.contourf(ells, mus, KSD / TV, levels=[0, 0.5, 1, 2, 1e9], colors=["#d7301f", "#fc8d59", "#91bfdb", "#4575b4"])
ax.contour(ells, mus, KSD / TV, levels=[1], colors="k"); ax.contour(ells, mus, KSD / (2 * TV), levels=[1], colors="k", linestyles="--")
cb = fig.colorbar(cs, ax=ax, spacing="uniform", ticks=[0, 0.5, 1, 2, 1e9])
cb.ax.set_yticklabels(["0", "0.5", "1", "2", "∞"]); cb.set_label("KSD / TV")
ax.set(xscale="log", yscale="log", xlabel=r"IMQ lengthscale $\ell$", ylabel=r"shift $\mu$",
       title="KSD / TV for N(μ,1) vs N(0,1)\nred and orange (< 1): TV > KSD, Lemma 1 fails\nsolid: TV = KSD; dashed: paper's 2TV = KSD")
plt.tight_layout(); plt.show()

# %% [markdown]
# ### Scale and oscillation
#
# The same $q=N(1,1)$ against $p=N(0,1)$, with the kernel multiplied by $\lambda$: the IMQ with constant $1/\lambda$ and
# lengthscale $\lambda$ is $(\lambda^{-2}+\lambda^{-2}\lVert u\rVert^2)^{-1/2}=\lambda(1+\lVert u\rVert^2)^{-1/2}$, the unit IMQ times $\lambda$. Then the oscillating family. For $q_n=p(1+a\sin nx)$ with score of the target $s_p=-x$:
# $q_n(s_p-s_{q_n})=-a\,n\,p(x)\cos nx$, so $\mathrm{KSD}^2=a^2n^2\iint p(x)p(y)\cos(nx)\cos(ny)\,k(x,y)\,dx\,dy$ — computed on a grid, checked once
# against `ksd_u` on a sample drawn from $q_n$ by rejection.

# %%
x = np.random.default_rng(3).normal(1.0, 1, size=(3000, 1))
for lam in (1.0, 0.1, 0.01):
    ksd2_lam = ksd_u(x, -x, IMQ(c=1 / lam, lengthscale=lam))   # = lambda · KSD² of the unit kernel
    print(f"kernel scaled by lambda = {lam:g}: KSD ≈ {math.sqrt(max(ksd2_lam, 0)):.4f}, TV = {tv_shift(1.0):.4f}")
assert math.sqrt(ksd_u(x, -x, IMQ(c=100.0, lengthscale=0.01))) < tv_shift(1.0) < math.sqrt(ksd_u(x, -x, IMQ()))

a_osc = 0.5
grid = np.linspace(-8, 8, 1601); dx = grid[1] - grid[0]
p_grid = np.exp(-grid ** 2 / 2) / math.sqrt(2 * math.pi)
Kgrid = (1 + (grid[:, None] - grid[None, :]) ** 2) ** -0.5

def osc_tv(n): return 0.5 * (a_osc * p_grid * np.abs(np.sin(n * grid))).sum() * dx

def osc_ksd2(n):
    g = a_osc * n * p_grid * np.cos(n * grid) * dx
    return float(g @ Kgrid @ g)

def sample_osc(n, size, rng):
    out = []
    while sum(map(len, out)) < size:
        z = rng.normal(size=4 * size)
        out.append(z[rng.uniform(size=z.size) < (1 + a_osc * np.sin(n * z)) / (1 + a_osc)])
    return np.concatenate(out)[:size, None]

rng = np.random.default_rng(4)
xs = sample_osc(2, 4000, rng)
print(f"n = 2: grid KSD^2 = {osc_ksd2(2):.4f}, ksd_u on 4000 samples = {ksd_u(xs, -xs):.4f}")
np.testing.assert_allclose(ksd_u(xs, -xs), osc_ksd2(2), rtol=0.15)
ns = np.array([1, 2, 4, 6, 8, 12, 16, 24])
tv_n, ksd_n = np.array([osc_tv(n) for n in ns]), np.sqrt([max(osc_ksd2(n), 0) for n in ns])
for n, t, k in zip(ns, tv_n, ksd_n): print(f"n = {n:>2}: TV = {t:.4f}   KSD = {k:.2e}")
assert (tv_n[2:] > 0.15).all() and ksd_n[-1] < 1e-3 * tv_n[-1] and (np.diff(ksd_n[2:]) < 0).all()

# %% [markdown]
# ## Where the proof breaks
#
# The chain above is *not* sound link by link. Three links fail as printed: the one-episode expansion drops the new–new
# cross terms and a factor $|\mathcal D_{k-1}|^2$ (*The one-episode expansion*); the printed $T_1$ bound does not give the claimed
# order (*the sampling term*); Lemma 1's TV ≤ KSD is false in general (*Lemma 1*). A fourth is ours: the displayed chain drops
# Lemma 2's constant and the reward term, which changes constants only. Beyond the links, five of the inputs do not hold
# as written:
#
# **(a) Two different KSDs are chained as one.** Lemma 1's KSD stands in for $\mathrm{TV}(P^k,P^*)$: it compares the sampled model
# with the *true* transition law. Lemma 2's KSD is that of the dictionary's points against the *current posterior's* score: how
# well the points represent $\Lambda_{\mathcal{D}_k}$. Theorem 1 inserts the second into the first; nothing in the proofs relates them.
# A dictionary can represent a wrong model perfectly: points drawn from $P^k=N(1,1)$ have KSD² ≈ 0 against $P^k$'s own score, and
# KSD² $=\mu^2\,\mathbb{E}k(z)$ (the closed form above) against that of $P^*=N(0,1)$.

# %%
rng = np.random.default_rng(8)
pts = rng.normal(1.0, 1.0, size=(10, 2000, 1))                          # 10 samples of n = 2000 from P^k = N(1, 1)
own = np.array([ksd_u(x, -(x - 1.0)) for x in pts])                     # against P^k's score: Lemma 2's quantity
true = np.array([ksd_u(x, -x) for x in pts])                            # against P*'s score: what Lemma 1 needs
se_own, se_true = own.std(ddof=1) / np.sqrt(10), true.std(ddof=1) / np.sqrt(10)
print(f"KSD² vs P^k's score {own.mean():+.4f} ± {se_own:.4f};  vs P*'s score {true.mean():.4f} ± {se_true:.4f} "
      f"(closed form {ksd_shift(1.0, 1.0) ** 2:.4f})")
assert abs(own.mean()) < 4 * se_own and abs(true.mean() - ksd_shift(1.0, 1.0) ** 2) < 4 * se_true

# %% [markdown]
# **(b) "The score of the conditional equals the score of the joint" is false.** The paper justifies using the joint KSD of
# $h=(s,a,s')$ with the model's conditional score by this sentence. What is true is that $\log p(s'|s)$ and $\log p(s,s')$ differ
# by $\log p(s)$, which does not depend on $s'$: the scores agree in the $s'$ coordinates and differ by $\nabla_s\log p(s)$ in the
# others. Check: $s\sim N(0,1)$, $s'|s\sim N(s,1)$, perfect samples, $n=2000$, eight seeds. The joint score is
# $\big(-s+(s'-s),\,-(s'-s)\big)$, the conditional score in every coordinate $\big(s'-s,\,-(s'-s)\big)$. With the joint score the
# U-statistic is unbiased for 0 (Stein's identity); with the conditional score it is not:

# %%
n, seeds = 2000, range(8)
u_cond, u_joint = [], []
for seed in seeds:
    rng = np.random.default_rng(100 + seed)
    s = rng.normal(size=n); s2 = s + rng.normal(size=n)
    h = np.stack([s, s2], 1)
    u_cond.append(ksd_u(h, np.stack([s2 - s, -(s2 - s)], 1)))
    u_joint.append(ksd_u(h, np.stack([-s + (s2 - s), -(s2 - s)], 1)))
u_cond, u_joint = np.array(u_cond), np.array(u_joint)
se_c, se_j = u_cond.std(ddof=1) / np.sqrt(len(u_cond)), u_joint.std(ddof=1) / np.sqrt(len(u_joint))
print(f"U-statistic KSD², n = {n}, {len(u_cond)} seeds: conditional score in every coordinate {u_cond.mean():+.4f} ± {se_c:.4f}; "
      f"joint score {u_joint.mean():+.4f} ± {se_j:.4f}")
assert u_cond.mean() > 20 * se_c and (u_cond > 0).all()    # biased away from 0: the conditional score is not the joint's
assert abs(u_joint.mean()) < 4 * se_j                      # the joint score: zero mean, as Stein's identity says
assert 0.08 < u_cond.mean() < 0.10                         # the value the summary quotes


# %% [markdown]
# So the paper-literal KSD of a perfect dictionary does not vanish. The *conditional* alternative — the Stein operator on the
# $s'$ block only, base kernel over all of $h$ — keeps the zero mean for any distribution of $(s,a)$. `00_stein` defines
# it (`conditional_stein_kernel_matrix`); `06_agent` offers both scores.
#
# **(c) $\mathbb{E}[\Delta_k^I]=0$ needs the posterior given the full history.** The PSRL identity behind it (Osband et al. 2013):
# if $M^k$ is drawn from the posterior given everything observed before episode $k$, then $M^k$ and $M^*$ have the same law given
# that history, so the optimism term vanishes in expectation. KSRL draws $M^k$ from the posterior given the *thinned* dictionary;
# $M^*$ given the full history is not distributed like that, and the difference is a term the proof does not bound.
#
# **(d) The factor $d$** comes only from Lemma 1's last step: proved for $d=1$, it is extended by "assuming that the variables are
# independent of each other in all the dimensions". That is not proved, and its premise — independent coordinates of
# $h=(s,a,s')$ — fails whenever $s'$ depends on $s$, i.e. for every dynamics worth learning.
#
# **(e) Lemma 2 analyses a different algorithm.** Its proof adds $\nu=H/G$ points per episode (by its formulas; $G$ by its text), each the best (Stein-point) choice
# from a batch of candidates, and thins after that (assumption 5). Algorithm 1 adds all $H$ points, unselected, and then
# thins. The proof covers Algorithm 1 only as $G=1$, where the selection step selects nothing — and the proof asks for $G>1$. The premise $n_j\le qj$ of step (a)
# of $T_2$ holds for Algorithm 1 with $q=H$ and no smaller $q$ in general.

# %% [markdown]
# ## Empirical check with the real thinning code
#
# The theory's claims, for a dictionary thinned after every episode with $\epsilon_k=\bar k_0\,k^{-(1+\alpha)}$ and floor
# $\lceil c\,f(k)\rceil$: $|\mathcal{D}_k|$ grows like $f(k)$ (slope $\tfrac{1+\alpha}2$ in $\log k$, plus $\frac1{2\log k}$ from the $\sqrt{\log k}$),
# and $\mathbb{E}\,\mathrm{KSD}(\mathcal{D}_k)=\mathcal{O}(\sqrt{k\log k}/f(k))=\mathcal{O}(k^{-\alpha/2})$ — an upper bound, so the measured slope should
# be at most $-\alpha/2$. For comparison: $f(k)$ i.i.d. points would give KSD $\approx\sqrt{\bar k_0/f(k)}$, slope $-\tfrac{1+\alpha}{4}$.
#
# The stream: in episode $k$, $H$ fresh points $x_t\sim p$ join the dictionary, $\mathcal{W}\leftarrow\mathcal{D}_{k-1}\cup\{x_t\}$, then
# `keep = ksd_thin(W, score(W), eps=thinning_budget(k, alpha, kappa), min_size=min(|W|, coreset_floor(k, alpha, c)))`.
# Targets: $N(0,I_2)$ and a two-component mixture (the paper claims mixtures), whose score is computed stably as
# $s(x)=\sum_i w_i(x)\,\nabla\log N_i(x)$ with responsibilities $w_i(x)=\mathrm{softmax}_i(\log\pi_i+\log N_i(x))$.

# %%
class Gaussian:
    "N(0, I_d): sampler and score."
    def __init__(self, d=2): self.d = d
    def sample(self, n, rng): return rng.normal(size=(n, self.d))
    def score(self, x): return -x

class Mixture:
    "Mixture of isotropic Gaussians sum_i pi_i N(mu_i, sigma_i² I): sampler and a logsumexp-stable score."
    def __init__(self, weights, means, sigmas):
        self.w, self.mu, self.sd = np.asarray(weights, float), np.asarray(means, float), np.asarray(sigmas, float)
    def sample(self, n, rng):
        comp = rng.choice(len(self.w), size=n, p=self.w)
        return self.mu[comp] + self.sd[comp, None] * rng.normal(size=(n, self.mu.shape[1]))
    def score(self, x):
        diff = x[:, None, :] - self.mu[None]                                   # (n, components, d)
        logp = np.log(self.w) - (diff ** 2).sum(-1) / (2 * self.sd ** 2) - self.mu.shape[1] * np.log(self.sd)
        resp = np.exp(logp - logp.max(1, keepdims=True)); resp /= resp.sum(1, keepdims=True)
        return (resp[..., None] * (-diff / self.sd[None, :, None] ** 2)).sum(1)

mixture = Mixture([0.3, 0.7], [[-2.0, 0.0], [1.5, 1.0]], [0.6, 1.0])


# %% [markdown]
# Check the mixture score against autograd of the log-density, including far-out points where a naive ratio of densities
# would underflow to 0/0:

# %%
def mixture_logpdf_torch(m, x):
    diff = x[:, None, :] - torch.as_tensor(m.mu)[None]
    sd = torch.as_tensor(m.sd)
    logp = torch.log(torch.as_tensor(m.w)) - (diff ** 2).sum(-1) / (2 * sd ** 2) - m.mu.shape[1] * torch.log(sd)
    return torch.logsumexp(logp, 1)

xq = np.vstack([np.random.default_rng(5).normal(size=(50, 2)) * 3, [[60.0, -40.0], [-200.0, 5.0]]])
xt = torch.tensor(xq, requires_grad=True)
auto = torch.autograd.grad(mixture_logpdf_torch(mixture, xt).sum(), xt)[0].numpy()
np.testing.assert_allclose(mixture.score(xq), auto, rtol=1e-10, atol=1e-10)
assert np.isfinite(mixture.score(np.array([[1e3, 1e3]]))).all()


# %% [markdown]
# The stream itself. $\bar k_0$ is estimated once, from the first episode's points (`budget_scale`), as an agent would:

# %%
def thinning_stream(target, K, H, alpha, c=1.0, eps0=None, floor=True, seed=0):
    "Run K episodes of H points through ksd_thin; returns dict of per-episode size, KSD, floor, and eps0 used."
    rng = np.random.default_rng(seed)
    W = np.empty((0, target.sample(1, rng).shape[1]))
    sizes, ksds, floors = [], [], []
    for k in range(1, K + 1):
        new = target.sample(H, rng)
        if eps0 is None: eps0 = budget_scale(new, target.score(new))
        W = np.vstack([W, new])
        m = min(len(W), coreset_floor(k, alpha, c)) if floor else 1
        keep = ksd_thin(W, target.score(W), eps=thinning_budget(k, alpha, eps0), min_size=m)
        W = W[keep]
        sizes.append(len(W)); ksds.append(ksd(W, target.score(W))); floors.append(m)
    return dict(size=np.array(sizes), ksd=np.array(ksds), floor=np.array(floors), eps0=eps0)

def later_half_slope(y):
    k = np.arange(1, len(y) + 1); half = slice(len(y) // 2, None)
    return loglog_slope(k[half], y[half])

r = thinning_stream(Gaussian(), K=5, H=10, alpha=0.5)
assert (r["size"] >= r["floor"]).all() and (r["size"] <= 10 * np.arange(1, 6)).all() and (r["ksd"] > 0).all()

# %% [markdown]
# Default run: $K=50$ episodes of $H=30$ points in $d=2$, one seed, five values of $\alpha$, both targets, with the floor
# ($c=1$) and without it (`min_size=1`, the paper's Algorithm 2 as printed, which has no floor). Seeds are fixed; a larger
# sweep is at the end, behind the `slow` flag.

# %%
ALPHAS, TARGETS = (0, 0.25, 0.5, 0.75, 1), {"gaussian": Gaussian(), "mixture": mixture}
def sweep(K, H, seeds, c=1.0, eps0=None, progress=True):
    "All streams: targets × ALPHAS × (floor, no floor) × seeds; a tqdm bar unless progress=False."
    runs = {}
    for (name, tgt), alpha, floor, seed in tqdm([(t, a, f, s) for t in TARGETS.items() for a in ALPHAS
                                                 for f in (True, False) for s in seeds], desc="streams", disable=not progress):
        runs[name, alpha, floor, seed] = thinning_stream(tgt, K, H, alpha, c=c, eps0=eps0, floor=floor, seed=seed)
    return runs

t0 = time.time()
K_DEF, H_DEF = 50, 30
runs = sweep(K_DEF, H_DEF, seeds=(0,), progress=False)   # no bar in the saved outputs
print(f"{len(runs)} streams in {time.time() - t0:.1f} s; kappa estimates: gaussian {runs['gaussian', 0, True, 0]['eps0']:.2f} "
      f"(exact 4), mixture {runs['mixture', 0, True, 0]['eps0']:.2f}")


# %%
def plot_runs(runs, K, H, seeds=(0,)):
    "Size and KSD per episode, with and without the floor, against i.i.d. and dense (no thinning) references."
    fig, axes = plt.subplots(3, 2, figsize=(11, 10), sharex=True)
    k = np.arange(1, K + 1); colors = plt.cm.viridis(np.linspace(0, 0.9, len(ALPHAS)))
    for col, name in enumerate(TARGETS):
        kappa = runs[name, ALPHAS[0], True, seeds[0]]["eps0"]
        mean = lambda a, floor, key: np.mean([runs[name, a, floor, s][key] for s in seeds], 0)
        for a, colr in zip(ALPHAS, colors):
            axes[0, col].loglog(k, mean(a, True, "size"), "-", color=colr, lw=1.5)
            axes[0, col].loglog(k, mean(a, False, "size"), "--", color=colr, lw=1.5)
            axes[1, col].loglog(k, mean(a, True, "ksd"), "-", color=colr, lw=1.5)
            axes[1, col].loglog(k, np.sqrt(kappa / mean(a, True, "floor")), ":", color=colr, lw=1)
            axes[2, col].loglog(k, mean(a, False, "ksd"), "--", color=colr, lw=1.5)
        axes[0, col].loglog(k, k * H, "k-.", lw=1)
        for row in (1, 2): axes[row, col].loglog(k, np.sqrt(kappa / (k * H)), "k-.", lw=1)
        axes[0, col].set(title=f"{name}: dictionary size", ylabel=r"$|\mathcal{D}_k|$")
        axes[1, col].set(title=f"{name}: KSD, with the floor", ylabel="KSD")
        axes[2, col].set(title=f"{name}: KSD, without the floor", xlabel="episode k", ylabel="KSD")
    handles = [Line2D([], [], color=c, lw=2, label=f"α = {a}") for a, c in zip(ALPHAS, colors)] + [
        Line2D([], [], color="grey", ls="-", label="with floor ⌈f(k)⌉ (size = floor)"),
        Line2D([], [], color="grey", ls="--", label="without floor"),
        Line2D([], [], color="grey", ls=":", label="√(κ/n): n = ⌈f(k)⌉ i.i.d. points"),
        Line2D([], [], color="k", ls="-.", label="dense: all kH points (size kH, KSD √(κ/kH))")]
    fig.legend(handles=handles, loc="lower center", ncol=5, fontsize=8, frameon=False)
    fig.suptitle(f"Thinning streams: K = {K} episodes of H = {H} points, seeds {list(seeds)}")
    plt.tight_layout(rect=(0, 0.06, 1, 1)); plt.show()
plot_runs(runs, K_DEF, H_DEF)
dense_ratio = [K_DEF * H_DEF / runs[t, a, True, 0]["size"][-1] for t in TARGETS for a in ALPHAS]
iid_ratio = [runs[t, a, True, 0]["ksd"][-1] / math.sqrt(runs[t, a, True, 0]["eps0"] / runs[t, a, True, 0]["size"][-1])
             for t in TARGETS for a in ALPHAS]
dense_ksd = [runs[t, a, True, 0]["ksd"][-1] / math.sqrt(runs[t, a, True, 0]["eps0"] / (K_DEF * H_DEF)) for t in TARGETS for a in ALPHAS]
ksd_nf = [runs[t, a, False, 0]["ksd"][-1] for t in TARGETS for a in ALPHAS]
print(f"at k = {K_DEF}: the dense dictionary holds {min(dense_ratio):.0f}–{max(dense_ratio):.0f}x the floor's points; KSD with the floor "
      f"/ sqrt(kappa/n) = {min(iid_ratio):.2f}–{max(iid_ratio):.2f}, / dense sqrt(kappa/kH) = {min(dense_ksd):.2f}–{max(dense_ksd):.2f}; "
      f"KSD without the floor {min(ksd_nf):.2f}–{max(ksd_nf):.2f}")
assert max(iid_ratio) < 1    # thinned beats i.i.d. points of the same number, for every alpha and both targets


# %% [markdown]
# Reading the figure: with the floor (solid) the size is the floor, and by the last episode the KSD is below that of as many
# i.i.d. points (dotted; 0.27–0.48 times their KSD) — greedy selection beats random points of the same number — and above the
# dense dictionary's (dash-dot; 1.07–4.96 times), which keeps all $kH$ points, 15–107 times more. At $\alpha=1$ the thinned
# dictionary almost matches the dense one with a fifteenth of its points. Without the floor (dashed) the sizes flatten out and
# the KSD stalls near 0.26–0.40, for every $\alpha$.

# %% [markdown]
# The slopes, fitted on the later half of the episodes, beside the theory's orders (the size slope of $f(k)$ itself over the
# same window includes the $\sqrt{\log k}$ term):

# %%
def slope_table(runs, K, seeds=(0,)):
    half = np.arange(K // 2 + 1, K + 1)
    rows = []
    for name in TARGETS:
        for a in ALPHAS:
            s_f = np.mean([later_half_slope(runs[name, a, True, s]["size"]) for s in seeds])
            k_f = np.mean([later_half_slope(runs[name, a, True, s]["ksd"]) for s in seeds])
            s_n = np.mean([later_half_slope(runs[name, a, False, s]["size"]) for s in seeds])
            k_n = np.mean([later_half_slope(runs[name, a, False, s]["ksd"]) for s in seeds])
            rows.append(dict(target=name, alpha=a, size_theory=(1 + a) / 2, size_f=loglog_slope(half, coreset_floor(half, a)),
                             size_floor=s_f, size_nofloor=s_n, ksd_bound=-a / 2, ksd_iid=-(1 + a) / 4,
                             ksd_floor=k_f, ksd_nofloor=k_n))
    print(f"{'target':<9} {'α':<5} | size: {'(1+α)/2':>7} {'⌈f⌉ fit':>8} {'floor':>6} {'no floor':>8} | "
          f"KSD: {'bound -α/2':>10} {'iid':>6} {'floor':>6} {'no floor':>8}")
    for r in rows:
        print(f"{r['target']:<9} {r['alpha']:<5} | {r['size_theory']:>13.3f} {r['size_f']:>8.3f} {r['size_floor']:>6.3f} "
              f"{r['size_nofloor']:>8.3f} | {r['ksd_bound']:>15.3f} {r['ksd_iid']:>6.3f} {r['ksd_floor']:>6.3f} {r['ksd_nofloor']:>8.3f}")
    return rows

def nofloor_slopes(rows, name): return np.array([r["size_nofloor"] for r in rows if r["target"] == name])

def check_nofloor(rows):
    "What the text says about the size slope without the floor, asserted from the table."
    for r in rows:
        assert -0.2 < r["size_nofloor"] < 0.4, r                      # roughly between -0.2 and 0.4 ...
        assert r["size_theory"] - r["size_nofloor"] > 0.15, r         # ... far below (1+α)/2 for every α
    for name in TARGETS:
        s = nofloor_slopes(rows, name)
        assert s[-1] < s[0], (name, s)                                # α = 1 below α = 0: no rise of +0.5 as f(k) has
        print(f"{name}: no-floor size slope α=0..1: {np.round(s, 3)}, change α=0 -> 1: {s[-1] - s[0]:+.3f} "
              f"(theory +0.5); monotone decreasing: {bool((np.diff(s) < 0).all())}")
rows = slope_table(runs, K_DEF)
check_nofloor(rows)

# %% [markdown]
# Checks that can fail — they encode what the table shows, and the next paragraph says what it means:

# %%
for r in rows:
    assert abs(r["size_floor"] - r["size_f"]) < 1e-9, r         # with the floor, the size IS the floor
    assert r["ksd_floor"] < r["ksd_iid"], r                     # KSD decays faster than f(k) i.i.d. points would
    assert r["ksd_floor"] < r["ksd_nofloor"], r                 # ... and faster than without the floor
    assert r["size_nofloor"] < 0.4 < r["size_theory"], r        # without the floor the size does not follow f(k)
for name in TARGETS:
    for a in ALPHAS:
        run = runs[name, a, True, 0]
        at_floor = run["size"] == run["floor"]
        assert at_floor[K_DEF // 2:].all() and at_floor.mean() >= 0.95   # thinning went down to the floor (almost) always
        assert runs[name, a, False, 0]["size"][-1] < run["size"][-1]

# %% [markdown]
# **What the measurements say, and where they disagree with the theory.**
#
# * **With the floor, the dictionary size is the floor, exactly**, for every $\alpha$ and both targets, at every episode of the
#   later half (the budget stopped thinning above the floor only in one or two early episodes): `ksd_thin` practically
#   never stops because of the budget. The measured size slope equals the slope of $\lceil f(k)\rceil$ over the same window, which is
#   above $\tfrac{1+\alpha}2$ by about $\frac1{2\log k}\approx0.14$ — the tilde of $\tilde\Omega$ is not negligible at these $k$ (and the
#   ceiling pulls it back a little for small floors). So the "coreset order" of the table is an input, not an outcome.
# * **Why the budget never binds.** Thinning compares with the reference $\rho^2=\mathrm{KSD}^2(\mathcal{D}_{k-1}\cup\text{new})$, and the $H$
#   fresh i.i.d. points make $\rho^2$ large; greedy removal first *lowers* KSD² (it drops the worst new points), so removals go on
#   well below $\rho^2$ before any budget is used. Even $\epsilon_k=0$ thins hard *in the package's reading of Algorithm 2*
#   (`ksd_thin` tests each removal against $\rho^2+\epsilon$; read literally, the paper's `while` test $\mathrm{KSD}^2<\rho^2+0$ fails on
#   entry and removes nothing — see `01_core`): the run after this list, with no slack at all ($K=50$, $H=30$, no floor), keeps
#   8–26 points per episode, on average a third of the working set. The budget only matters at the stopping point, and the floor is
#   reached first.
# * **Without the floor** (the paper's Algorithm 2 as printed, which has no floor) the later-half size slope lies between
#   $-0.175$ and $0.360$ (roughly $-0.2$ to $0.4$), far below the theory's $\tfrac{1+\alpha}2\in[0.5,1]$ for every $\alpha$ (by at
#   least 0.17). $\alpha$ has a weak, noisy effect, and not the theory's: from $\alpha=0$ to $\alpha=1$ the slope *drops*
#   ($0.324\to0.273$ for the Gaussian, $0.326\to0.002$ for the mixture) instead of rising by $0.5$; with one seed the order in
#   between is noise (the printed "monotone decreasing" flags; the three-seed slow sweep at the end is cleaner). The dictionary ends far below the floor and its KSD
#   decays much more slowly than with the floor. The size settles near the point where adding $H$ fresh points no longer lowers
#   the best subset's KSD, whatever $\alpha$ asks for. Lemma 2's hypothesis $|\mathcal{D}_k|\ge f(k)$ does not follow from the
#   algorithm; an implementation has to enforce it (`coreset_floor` is there for the agent to do so).
# * **KSD with the floor decays faster than the bound** $k^{-\alpha/2}$ for every $\alpha$, and faster than $f(k)$ i.i.d. points would
#   ($-\tfrac{1+\alpha}4$, asserted): greedy selection from a pool of fresh points behaves like Stein points or herding. The
#   comparison with the bound's slope $-\alpha/2$ is an illustration only: the bound is an $\mathcal O(\cdot)$ with an unknown
#   constant, so no measured slope can contradict it (at $\alpha=0$ any decay at all "passes"), and it is not asserted.
# * **What these runs are not.** The points here are i.i.d. draws from one fixed, known target. In KSRL the target — the model's
#   posterior — moves every episode, and the new points follow the policy, not the target. So "the schedule behaves better
#   than its proof" is a statement about this stream, not about the agent; `06_agent` measures the agent.
# * The Gaussian and the mixture behave alike; nothing measured here depends on the target being Gaussian, consistent with
#   the paper's claim that mixtures are covered.

# %% [markdown]
# The zero-budget run behind the second point: Gaussian target, $K=50$ episodes of $H=30$ points, `ksd_thin(..., eps=0.0)`, no
# floor. Every removal must keep KSD² strictly below the reference $\rho^2$ (checked, per episode, with `ksd`), and still most points go:

# %%
rng = np.random.default_rng(0)
W, kept0, pool0, rise0 = np.empty((0, 2)), [], [], []
for k in range(1, K_DEF + 1):
    W = np.vstack([W, Gaussian().sample(H_DEF, rng)]); pool0.append(len(W)); rho2 = ksd(W, -W) ** 2
    W = W[ksd_thin(W, -W, eps=0.0)]; kept0.append(len(W)); rise0.append(ksd(W, -W) ** 2 - rho2)
kept0, pool0, rise0 = np.array(kept0), np.array(pool0), np.array(rise0)
print("eps = 0, kept per episode:", kept0.tolist())
print(f"kept {kept0.min()}–{kept0.max()} points (mean {kept0.mean():.1f}) of the {pool0.min()}–{pool0.max()} in the working set; "
      f"kept fraction: mean {(kept0 / pool0).mean():.2f}, max {(kept0 / pool0).max():.2f}; largest KSD² - rho² {rise0.max():.1e}")
assert (rise0 < 0).all()                                   # eps = 0: the kept set's KSD² is below the reference, every episode
assert (kept0 / pool0).mean() < 0.4 and (kept0 / pool0).max() < 0.6   # ... and about two thirds of the points go

# %% [markdown]
# ### Sensitivity to $\epsilon_0$
#
# How much does the budget's scale matter? One stream per $\epsilon_0\in\{\bar k_0/100,\bar k_0,100\bar k_0\}$ at $\alpha=0.5$ (Gaussian,
# $\bar k_0=4$), with and without the floor:

# %%
sens = {}
for scale in (0.01, 1.0, 100.0):
    r_f = thinning_stream(Gaussian(), K_DEF, H_DEF, 0.5, eps0=4.0 * scale, floor=True)
    r_n = thinning_stream(Gaussian(), K_DEF, H_DEF, 0.5, eps0=4.0 * scale, floor=False)
    off = np.nonzero(r_f["size"] != r_f["floor"])[0]
    sens[scale] = (off, r_f, r_n)
    print(f"eps0 = {scale:g}·kappa: with floor, size > floor in {len(off)} episodes (last k = {off.max() + 1 if len(off) else '-'}), "
          f"final {r_f['size'][-1]} = floor {r_f['floor'][-1]}, KSD {r_f['ksd'][-1]:.3f} | "
          f"without floor: final size {r_n['size'][-1]}, KSD {r_n['ksd'][-1]:.3f}")
for scale, (off, r_f, r_n) in sens.items():
    assert (r_f["size"] == r_f["floor"])[K_DEF // 2 + 1:].all()            # the later half sits on the floor, any eps0
    assert r_n["size"][-1] < r_f["floor"][-1]                              # without the floor: far below f(k)
assert len(sens[0.01][0]) > 5 and sens[100.0][2]["size"][-1] <= 3          # small eps0 binds early; huge eps0 collapses
assert len(sens[1.0][0]) == 0 == len(sens[100.0][0])                       # from kappa up, the floor binds in every episode
np.testing.assert_array_equal(sens[1.0][1]["size"], sens[100.0][1]["size"])  # ... so kappa and 100 kappa are identical
np.testing.assert_allclose(sens[1.0][1]["ksd"], sens[100.0][1]["ksd"], rtol=1e-12)
# the numbers quoted in *The scale eps0* and below: 18 episodes above the floor, the last at k = 26; 38 points at the end;
# without the floor 14, 12 and 2 points
assert len(sens[0.01][0]) == 18 and sens[0.01][0].max() + 1 == 26 and sens[1.0][1]["size"][-1] == 38
assert [sens[sc][2]["size"][-1] for sc in (0.01, 1.0, 100.0)] == [14, 12, 2]
assert sens[0.01][1]["ksd"][-1] > sens[1.0][1]["ksd"][-1]                  # the binding budget costs KSD at equal size
n_star = {sc: sens[sc][2]["size"][K_DEF // 2:] for sc in sens}             # no floor, later half
print("no floor, later-half size range:", {sc: (int(v.min()), int(v.max())) for sc, v in n_star.items()})
assert n_star[0.01].min() >= 8 and max(n_star[0.01].max(), n_star[1.0].max()) <= 21 and n_star[100.0].max() <= 2

# %% [markdown]
# The picture. **With the floor**, $\epsilon_0=\bar k_0$ and $100\bar k_0$ give identical runs (size = floor in all 50 episodes, final
# 38 points, KSD 0.098): the budget allows thinning down to the floor every time, so its scale no longer matters.
# $\bar k_0/100$ is the only scale where the budget binds — the dictionary stays above the floor in 18 episodes, the last at
# $k=26$ (where $\lceil f(k)\rceil$ passes the size that thinning with almost no slack settles at) — and it ends on the floor too,
# with a slightly larger KSD (0.112). **Without the floor**, $\bar k_0/100$ behaves like $\epsilon_k=0$ (final size 14),
# $\bar k_0$ ends at 12 points, and $100\bar k_0$ collapses the dictionary to 1–2 points (KSD 0.962). $\epsilon_0=\bar k_0$ is the
# tested scale that does both jobs: with the floor, the size is the floor the theory assumes; without it, the dictionary
# does not collapse. It is the default the agent should use (`thinning_budget(k, alpha, eps0=budget_scale(x, score))`).

# %% [markdown]
# ### Bigger sweep (slow)
#
# $K=200$ episodes of $H=50$ points, three seeds, same table and figure. Flagged `slow`: skipped by the default test run.
#
# With three seeds and four times the episodes, the no-floor size slope has a clearer dependence on $\alpha$, still nowhere near the
# theory's: for the Gaussian it falls steadily, $0.272, 0.162, 0.093, 0.062, -0.017$ for $\alpha=0,\dots,1$; for the mixture it
# falls from $0.156$ to between $-0.14$ and $-0.02$ for $\alpha\ge0.25$ ($-0.087$ at $\alpha=1$). The theory asks for a *rise* from
# $0.5$ to $1$. Without the floor the KSD stops decaying (Gaussian, $\alpha=1$: slope $-0.004$) or even creeps up (mixture,
# $\alpha\ge0.5$: up to $+0.094$). The cell asserts these orderings from its own table.

# %%
#| slow
t0 = time.time()
K_BIG, H_BIG, SEEDS = 200, 50, (0, 1, 2)
runs_big = sweep(K_BIG, H_BIG, seeds=SEEDS, progress=False)
print(f"{len(runs_big)} streams in {time.time() - t0:.0f} s")
plot_runs(runs_big, K_BIG, H_BIG, SEEDS)
rows_big = slope_table(runs_big, K_BIG, SEEDS)
for r in rows_big:
    assert abs(r["size_floor"] - r["size_f"]) < 0.05 and r["ksd_floor"] < r["ksd_iid"], r
check_nofloor(rows_big)
g, m = nofloor_slopes(rows_big, "gaussian"), nofloor_slopes(rows_big, "mixture")
assert (np.diff(g) < 0).all()                     # three seeds: the Gaussian no-floor slope falls steadily with α
assert (m[1:] < m[0] - 0.1).all() and (m[1:] < 0).all()   # the mixture's drops below 0 after α = 0
assert max(r["ksd_nofloor"] for r in rows_big) > 0 and max(r["ksd_nofloor"] for r in rows_big if r["target"] == "gaussian") > -0.01

# %% [markdown]
# ## Summary
#
# * The budget $\epsilon_k=\log k/f(k)^2$ is the power law $k^{-(1+\alpha)}$. It needs a scale: $\epsilon_0=\bar k_0=\mathbb{E}\,k_0(x,x)$
#   (`budget_scale`), with which $\epsilon_k$ pays for about $\log k$ random removals at the floor size (one costs $\bar k_0/(n(n-1))$;
#   a greedy removal usually lowers KSD²).
# * Theorem 1's chain: Lemma 1 (value error $\le HR_{\max}\,\mathrm{KSD}$), Lemma 2 (a one-episode recursion, unrolled into $T_1+T_2$),
#   and a sum over episodes bounded by $K^{1-\alpha/2}/(1-\alpha/2)$ (constant 1 in $K$; the paper's 2 is needed only in $T/H$).
#   Errata fixed: Table 2's row $\alpha=\tfrac12$ is $\mathcal{O}(dH^{5/4}T^{3/4})$.
# * The proof does not go through as written: the printed $T_1$ bound is larger than claimed by $k/\log k$; Lemma 1's TV ≤ KSD
#   fails in general; the two lemmas' KSDs are different quantities; the conditional score is not the joint score (KSD² ≈ 0.09
#   instead of ≈ 0); $\mathbb{E}[\Delta^I_k]=0$ and the factor $d$ rest on unproved steps; Lemma 2 analyses another algorithm.
#   At the paper's scales the bound is vacuous anyway (pusher, $\alpha=\tfrac12$: about 1,900 $R_{\max}$ per step, against 2).
# * Run through `ksd_thin` on i.i.d. points from a fixed target, the schedule behaves better than its proof: with the floor the
#   size *is* the floor and KSD decays faster than i.i.d. points of the same number; without the floor the size does not follow
#   $f(k)$. KSRL's target moves and its points follow the policy, so this says nothing yet about the agent.
# * The trade-off: the regret's and the dictionary's $T$-exponents add to $\frac32$ for every $\alpha$.
#
# ## Exercises
#
# 1. How many random removals does $\epsilon_k$ (with $\epsilon_0=\bar k_0$) pay for at $k=5000$, $\alpha=\tfrac14$, for a dictionary at the
#    floor size $n=\lceil f(k)\rceil$? Compare with $\log k$.
# 2. The reacher has $d_s=17$, $d_a=7$, $H=150$. At $\alpha=1$, from which $T$ on is the order $dH^{3/2}T^{1/2}$ below the trivial
#    bound $2T$ (both per unit $R_{\max}$)?
# 3. Repeat check (b) of *Where the proof breaks* for $s'|s\sim N(2s,1)$: write down the joint and the conditional score of
#    $h=(s,s')$ and show that only the joint one gives a U-statistic KSD² with mean 0.
#
# The hidden cell below checks the answers.

# %%
#| hide
# exercise 1: n = 599 points; eps_k n(n-1) / k0bar = 8.52 removals, and log 5000 = 8.52
m = coreset_floor(5000, 0.25)
assert m == 599 and abs(thinning_budget(5000, 0.25, eps0=4.0) * m * (m - 1) / 4.0 - 8.52) < 0.01
assert abs(math.log(5000) - 8.52) < 0.01
# exercise 2: d = 2·17 + 7 = 41; the order is below 2T from T = (d H^{3/2} / 2)² ≈ 1.4e9 steps
# exercise 3: joint score (-s + 2(s' - 2s), -(s' - 2s)), conditional (2(s' - 2s), -(s' - 2s)); they differ by -s
d_r, H_r = 2 * 17 + 7, 150
T_star = (d_r * H_r ** 1.5 / 2) ** 2
assert 1.3e9 < T_star < 1.5e9 and d_r * H_r ** 1.5 * math.sqrt(1.01 * T_star) < 2 * 1.01 * T_star   # exercise 2
assert d_r * H_r ** 1.5 * math.sqrt(0.99 * T_star) > 2 * 0.99 * T_star
uc, uj = [], []                                                                                    # exercise 3
for seed in range(6):
    rng = np.random.default_rng(200 + seed)
    s = rng.normal(size=1500); s2 = 2 * s + rng.normal(size=1500); h = np.stack([s, s2], 1)
    uc.append(ksd_u(h, np.stack([2 * (s2 - 2 * s), -(s2 - 2 * s)], 1)))
    uj.append(ksd_u(h, np.stack([-s + 2 * (s2 - 2 * s), -(s2 - 2 * s)], 1)))
uc, uj = np.array(uc), np.array(uj)
assert uc.mean() > 10 * uc.std(ddof=1) / np.sqrt(6) and abs(uj.mean()) < 4 * uj.std(ddof=1) / np.sqrt(6)

# %% [markdown]
# ## Appendix: argument checks
#
# The exported functions refuse bad input with messages that name the argument, and accept numpy scalars wherever Python
# numbers are accepted. (Kept here, out of the maths; `tests/test_budget.py` repeats the main ones.)

# %%
for bad in (-0.1, 1.5, float("nan"), True, "0.5", None):
    with pytest.raises(ValueError, match="`alpha` must be a number in \\[0, 1\\]"): thinning_budget(3, bad)
with pytest.raises(ValueError, match="`k` must be >= 1"): thinning_budget(0, 0.5)
with pytest.raises(ValueError, match="`k` must be >= 1"): coreset_floor(np.array([3, 0]), 0.5)
with pytest.raises(TypeError, match="`k` must be an integer"): coreset_floor(2.5, 0.5)
with pytest.raises(TypeError, match="`k` must be an integer"): thinning_budget(True, 0.5)
for bad in (0, -1.0, float("inf"), False, np.bool_(True), np.float64("nan")):
    with pytest.raises(ValueError, match="`eps0` must be a positive"): thinning_budget(3, 0.5, eps0=bad)
    with pytest.raises(ValueError, match="`c` must be a positive"): coreset_floor(3, 0.5, c=bad)
with pytest.raises(ValueError, match="`alpha` must be a number"): thinning_budget(3, np.bool_(False))
with pytest.raises(TypeError, match="`k` must be an integer"): thinning_budget(np.float64(3.0), 0.5)
# a Python int of any size is an integer (numpy alone would hold 10**30 as an object array); beyond floats: OverflowError
n30 = coreset_floor(10**30, 0.5)
assert type(n30) is int and floor_ok(n30, 10**30, 0.5, 1.0) and coreset_floor(10**18, 0.5) == coreset_floor(np.int64(10**18), 0.5)
with pytest.raises(OverflowError, match="`k`"): coreset_floor(10**400, 0.5)
# numpy scalars (np.float64, np.float32, np.int64) are accepted wherever Python numbers are:
assert thinning_budget(np.int64(10), np.float64(0.5), eps0=np.float32(4.0)) == pytest.approx(4 * 10 ** -1.5, rel=1e-7)
assert coreset_floor(np.int64(100), np.float32(0.5), c=np.int64(1)) == coreset_floor(100, 0.5) == 68
assert growth(np.int32(100), np.int64(1)) == growth(100, 1)
x = np.random.default_rng(0).normal(size=(10, 2))
with pytest.raises(ValueError, match="`score` must have the shape"): budget_scale(x, -x[:, :1])
assert regret_sum(np.int64(10), np.float64(0.5)) == regret_sum(10, 0.5)            # numpy scalars are numbers too
assert regret_sum_bound(np.int32(10), np.float32(0.5)) == pytest.approx(regret_sum_bound(10, 0.5), rel=1e-7)
for bad in (np.array([3, 4]), np.array(3), 2.0, np.float64(3.0), True, np.bool_(True), "3", None):   # K is one integer
    with pytest.raises(TypeError, match="`K` must be a scalar integer"): regret_sum(bad, 0.5)
    with pytest.raises(TypeError, match="`K` must be a scalar integer"): regret_sum_bound(bad, 0.5)
for bad in (0, -2, np.int64(0)):
    with pytest.raises(ValueError, match="`K` must be >= 1"): regret_sum(bad, 0.5)
    with pytest.raises(ValueError, match="`K` must be >= 1"): regret_sum_bound(bad, 0.5)
with pytest.raises(ValueError, match="`alpha`"): regret_exponents(2)
with pytest.raises(ValueError, match="`alpha`"): coreset_exponents(-1)
assert regret_exponents(np.int64(1)) == (Fraction(1, 2), Fraction(3, 2)) and regret_exponents(np.float64(0.5)) == (0.75, 1.25)
