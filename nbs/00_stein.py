# %% [markdown]
# # The Stein kernel
#
# > Base kernels, Stein's identity and the Stein kernel $k_0$: derived by hand, checked against autograd, then vectorised.

# %%
#| default_exp stein

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import concurrent.futures, contextlib, dataclasses, math, numbers, os
from dataclasses import dataclass
import numpy as np
import torch
from ksrl.checks import is_real

# %%
import matplotlib.pyplot as plt
import pytest

# %% [markdown]
# ## Why
#
# KSRL keeps the model's posterior on a small *coreset* of transitions. To decide which transitions the
# posterior can do without, it needs a number that says how well a finite set of points represents a
# distribution $p$ **that we can only evaluate up to a constant** — the model's posterior predictive.
# The kernelized Stein discrepancy (KSD) is that number: it needs only the *score* $s_p(x)=\nabla_x\log p(x)$,
# never the normalising constant, and it is a double sum of one function $k_0(x,y)$, the **Stein kernel**.
# This notebook builds $k_0$; `01_core` builds the KSD and the thinning algorithm on top of it.
#
# | symbol | meaning | code |
# |---|---|---|
# | $p$ | target density (the model's posterior predictive in KSRL) | — |
# | $q$ | the distribution of the points being tested (an empirical one for a sample) | rows of `x` |
# | $s_p(x)=\nabla_x \log p(x)$ | score of the target; $s_x=s_p(x)$, $s_i=s_p(x_i)$ | `score` |
# | $k(x,y)$ | base kernel (IMQ or RBF) | `IMQ`, `RBF` |
# | $u=x-y$, $\ \tau=\lVert u\rVert^2/\ell^2$ | difference of two points, and the radial variable of the base kernel | `u`, `tau` |
# | $\varphi(\tau)$ | profile of a radial kernel, $k(x,y)=\varphi(\tau)$ | `profile` |
# | $\ell$; $c,\beta$ | lengthscale; IMQ's constant and exponent | `lengthscale`; `c`, `beta` |
# | $k_0(x,y)$ | Stein kernel | `stein_kernel`, `stein_kernel_matrix` |
# | $h_i$ | the paper's name for a point (a transition $(s,a,s')$) | rows of `x` |
# | $d$ | dimension of a point | `x.shape[1]` |
# | $L$, $d_L$ | the coordinates a conditional Stein operator acts on, and their number | `dims`, `len(dims)` |
#
# **Where the notation departs from the paper.** The paper writes the target $P$, its score $s_P$ and the base kernel
# $\kappa$; here they are $p$, $s_p$ and $k$, as in Liu, Lee & Jordan (2016), and two generic points are $x,y$ (the
# paper's $h_i,h_j$; $h$ stays the name of a transition). In the paper $s$ is also a state, as in $(s,a,s')$; here a
# score always carries a subscript ($s_p$, $s_x$, $s_i$, $s_L$). The radial variable, often written $q$ or $r^2$, is
# $\tau$, so that $q$ is only ever a distribution.

# %% [markdown]
# ## Stein's identity
#
# For a smooth density $p$ on $\mathbb{R}^d$ and a smooth vector field $f:\mathbb R^d\to\mathbb R^d$, the Langevin Stein
# operator is $\mathcal{A}_p f(x) = s_p(x)^\top f(x) + \nabla\cdot f(x)$. The identity is one product rule and one
# divergence theorem. Since $\nabla p = p\,s_p$,
#
# $$\nabla\cdot\big(p f\big) = p\,\nabla\cdot f + f^\top\nabla p = p\,\big(s_p^\top f + \nabla\cdot f\big) = p\,\mathcal A_p f ,$$
#
# so integrating over a ball $B_R$ and applying the divergence theorem,
#
# $$\begin{gathered}\int_{B_R} p\,\mathcal A_p f\,dx = \oint_{\partial B_R} p\,f^\top n\,dS \;\xrightarrow[R\to\infty]{}\; 0\\
# \text{whenever } p\,f\to0 \text{ fast enough } \big(R^{d-1}\sup_{|x|=R} p|f| \to 0\big)\text{ and } \mathbb E_p|\mathcal A_pf|<\infty .\end{gathered}$$
#
# Hence $\mathbb{E}_{x\sim p}[\mathcal A_p f(x)] = 0$. Under any other distribution $q$ the expectation is generally not
# zero. A Monte Carlo check for a standard normal target ($s_p(x)=-x$), $f(x)=\sin(x)$ coordinate-wise and $d=3$, under
# $p$ and under $q=N(\mu\mathbf 1, I)$. The exact value under $q$: with $x=\mu+z$, $\mathbb E\sin x = e^{-1/2}\sin\mu$,
# $\mathbb E\cos x = e^{-1/2}\cos\mu$ and $\mathbb E[z\sin x] = \mathbb E\cos x$ (Stein's identity for $z$), so each coordinate
# gives $-\mathbb E[x\sin x] + \mathbb E\cos x = -\mu e^{-1/2}\sin\mu$, and $\mathbb E_q[\mathcal A_p f] = -3\mu e^{-1/2}\sin\mu$
# ($-1.531$ at $\mu=1$). Both are asserted within four standard errors:

# %%
g = torch.Generator().manual_seed(0)
def stein_operator_sin(x):  # s_p(x)^T f(x) + div f(x) for p = N(0, I), f = sin
    return (-x * torch.sin(x)).sum(-1) + torch.cos(x).sum(-1)
xp = torch.randn(200_000, 3, generator=g, dtype=torch.float64)
vp, vq = stein_operator_sin(xp), stein_operator_sin(xp + 1.0)
exact_q = -3 * 1.0 * math.exp(-0.5) * math.sin(1.0)
se_p, se_q = vp.std().item() / len(xp) ** 0.5, vq.std().item() / len(xp) ** 0.5
print(f"E_p[A f] = {vp.mean().item():+.4f} ± {se_p:.4f} (exact 0)   E_q[A f] = {vq.mean().item():+.4f} ± {se_q:.4f} "
      f"(exact {exact_q:+.4f}, q = N(1, I))")
assert abs(vp.mean().item()) < 4 * se_p and abs(vq.mean().item() - exact_q) < 4 * se_q


# %% [markdown]
# ## The Stein kernel
#
# Applying the operator to both arguments of a base kernel $k$ gives (Liu, Lee & Jordan 2016)
#
# $$\begin{aligned}k_0(x,y) = {}& s_p(x)^\top s_p(y)\,k(x,y) + s_p(x)^\top \nabla_y k(x,y)\\ &+ s_p(y)^\top \nabla_x k(x,y) + \sum_{l=1}^d \frac{\partial^2 k(x,y)}{\partial x_l\,\partial y_l}.\end{aligned}$$
#
# Side by side, the paper's typeset formula (§"Posterior Coreset Construction via KSD", eq. `stein kernel`) and the
# corrected one this package implements:
#
# | term | paper, as typeset | corrected (Liu, Lee & Jordan 2016) |
# |---|---|---|
# | 1 | $s_P(h_i)^\top s_P(h_j)\,\kappa(h_i,h_i)$ | $s_P(h_i)^\top s_P(h_j)\,\kappa(h_i,h_j)$ |
# | 2 | $s_P(h_j)^\top\nabla_{h_i}\kappa(h_i,h_j)$ | same |
# | 3 | $s_P(h_i)^\top\nabla_{h_j}\kappa(h_i,h_j)$ | same |
# | 4 | $\sum_l \partial^2\kappa(h_i,h_j)/\partial h_j(l)\,\partial h_j(l)$ | $\sum_l \partial^2\kappa(h_i,h_j)/\partial h_i(l)\,\partial h_j(l)$ |
#
# **Errata.** The paper's typeset formula has two typos:
# its first term reads $k(h_i,h_i)$ — it must be $k(h_i,h_j)$ — and its last term reads
# $\partial^2 k/\partial h_j(l)\,\partial h_j(l)$, a second derivative in one argument — it must be the *mixed*
# derivative $\partial^2 k/\partial h_i(l)\,\partial h_j(l)$. Below, `stein_kernel_autograd` computes the
# definition above literally, and a check shows that the paper's literal version is a different function
# (for the radial kernels used here it stays symmetric, but it breaks Stein's identity).
#
# The plainest implementation differentiates the base kernel with autograd, for one pair of points:

# %%
#| export
def stein_kernel_autograd(k, x, y, sx, sy):
    "k0(x, y) by autograd of the definition, for one pair of 1-D tensors (reference implementation, slow)."
    x = x.detach().clone().requires_grad_(True)
    y = y.detach().clone().requires_grad_(True)
    kxy = k(x, y)
    gx, gy = torch.autograd.grad(kxy, (x, y), create_graph=True)
    trace = sum(torch.autograd.grad(gx[l], y, retain_graph=True)[0][l] for l in range(len(x)))
    return (sx @ sy * kxy + sx @ gy + sy @ gx + trace).detach()


# %% [markdown]
# ## From Stein's identity to the KSD: where $k_0$ comes from
#
# Why this particular function of two points? Let $\mathcal H$ be the RKHS of the base kernel $k$ and take test functions
# $f=(f_1,\dots,f_d)\in\mathcal H^d$, with $\lVert f\rVert^2=\sum_l\lVert f_l\rVert_{\mathcal H}^2$. Three steps:
#
# 1. **Reproducing property.** $f_l(x)=\langle f_l, k(x,\cdot)\rangle$, and for a differentiable kernel also
#    $\partial_{x_l}f_l(x)=\langle f_l,\partial_{x_l}k(x,\cdot)\rangle$. So the Stein operator is an inner product,
#
# $$\begin{gathered}\mathcal A_pf(x)=\sum_l\big(s_{p,l}(x)f_l(x)+\partial_{x_l}f_l(x)\big)=\langle f,\xi(x)\rangle,\\
# \xi_l(x)=s_{p,l}(x)\,k(x,\cdot)+\partial_{x_l}k(x,\cdot)\in\mathcal H .\end{gathered}$$
#
# 2. **Expectation inside.** If $\mathbb E_q\lVert\xi(x)\rVert<\infty$ the expectation passes into the inner product:
#    $\mathbb E_q[\mathcal A_pf]=\langle f,\mathbb E_q\xi\rangle$.
# 3. **Supremum over the unit ball.** By Cauchy–Schwarz, attained at $f^\star=\mathbb E_q\xi/\lVert\mathbb E_q\xi\rVert$,
#
# $$\begin{gathered}\mathrm{KSD}(q,p)=\sup_{\lVert f\rVert\le1}\mathbb E_q[\mathcal A_pf]=\lVert\mathbb E_q\xi\rVert,\\
# \mathrm{KSD}^2=\langle\mathbb E_{x\sim q}\xi(x),\mathbb E_{y\sim q}\xi(y)\rangle=\mathbb E_{x,y\sim q}\,k_0(x,y),\qquad
# k_0(x,y)=\langle\xi(x),\xi(y)\rangle .\end{gathered}$$
#
#    Expanding $\langle\xi(x),\xi(y)\rangle$ with the reproducing property once more ($\langle k(x,\cdot),k(y,\cdot)\rangle=k(x,y)$,
#    $\langle\partial_{x_l}k(x,\cdot),k(y,\cdot)\rangle=\partial_{x_l}k(x,y)$, $\langle\partial_{x_l}k(x,\cdot),\partial_{y_l}k(y,\cdot)\rangle=\partial_{x_l}\partial_{y_l}k(x,y)$)
#    gives exactly the four terms of $k_0$ above.
#
# This is what the estimators of `01_core` estimate: for $n$ points, $q$ is their empirical distribution and
# $\mathrm{KSD}^2=\frac1{n^2}\sum_{ij}k_0(x_i,x_j)$ (the V-statistic); the U-statistic drops the diagonal to estimate the
# population $\mathbb E_{x,y\sim q}k_0(x,y)$ for independent $x,y$. Stein's identity says $\mathbb E_{y\sim p}k_0(x,y)=0$ for every $x$, so the
# population KSD is zero when $q=p$.
#
# **Check: the supremum is attained and is the KSD.** For an empirical $q$ on $n$ points,
# $f^\star=\frac1Z\sum_i\xi(x_i)$ with $Z=\sqrt{\sum_{ij}k_0(x_i,x_j)}$ is an explicit function; evaluate
# $\mathcal A_pf^\star$ at the points *by autograd* (no $k_0$ involved) and average: it must equal
# $\sqrt{\sum_{ij}k_0}/n$. Random $f$ of unit RKHS norm ($f_l=\sum_m C_{ml}k(\zeta_m,\cdot)$ for 20 fixed centres
# $\zeta_m$, $\lVert f\rVert^2=\sum_l C_{:l}^\top K_\zeta C_{:l}$) stay below it — an illustration only: Cauchy–Schwarz
# guarantees it, so no code could fail it. This check appears after the closed form below (it needs `stein_kernel`).

# %% [markdown]
# ## Base kernels and their closed forms
#
# Both base kernels used here are *radial*: $k(x,y)=\varphi(\tau)$ with the radial variable
# $\tau=\lVert x-y\rVert^2/\ell^2$. Write $u=x-y$. With
# $\partial \tau/\partial x = 2u/\ell^2 = -\partial \tau/\partial y$:
#
# $$\nabla_x k = \frac{2\varphi'(\tau)}{\ell^2}\,u,\qquad \nabla_y k = -\frac{2\varphi'(\tau)}{\ell^2}\,u,$$
#
# $$\sum_l \frac{\partial^2 k}{\partial x_l\partial y_l} = \sum_l \frac{\partial}{\partial y_l}\Big(\frac{2\varphi'(\tau)}{\ell^2}u_l\Big)
#   = -\frac{2}{\ell^2}\Big(d\,\varphi'(\tau) + 2\tau\,\varphi''(\tau)\Big).$$
#
# So for **any** radial base kernel
#
# $$\boxed{k_0(x,y) = \varphi(\tau)\,s_x^\top s_y + \frac{2\varphi'(\tau)}{\ell^2}\big(s_y^\top u - s_x^\top u\big) - \frac{2}{\ell^2}\big(d\,\varphi'(\tau) + 2\tau\,\varphi''(\tau)\big)}$$
#
# with $s_x=s_p(x)$, $s_y=s_p(y)$. Each kernel only has to supply $\varphi,\varphi',\varphi''$:
#
# * **IMQ** $k=(c^2+\tau)^\beta$: $\varphi'=\beta(c^2+\tau)^{\beta-1}$,
#   $\varphi''=\beta(\beta-1)(c^2+\tau)^{\beta-2}$, so
#
# $$\begin{aligned}k_0^{\rm IMQ} = {}&(c^2+\tau)^\beta s_x^\top s_y + \frac{2\beta(c^2+\tau)^{\beta-1}}{\ell^2}(s_y-s_x)^\top u\\ &- \frac{2\beta d}{\ell^2}(c^2+\tau)^{\beta-1} - \frac{4\beta(\beta-1)\tau}{\ell^2}(c^2+\tau)^{\beta-2}.\end{aligned}$$
#
#   Default $c=1,\beta=-\tfrac12$: Gorham & Mackey (2017) show that KSDs with a Gaussian kernel fail to detect
#   non-convergence for $d\ge3$, while IMQ with $-1<\beta<0$ does detect it — for targets whose score is Lipschitz and
#   which are *distantly dissipative* ($\langle s_p(x)-s_p(y),x-y\rangle\le-\lambda\lVert x-y\rVert^2$ for some
#   $\lambda>0$ once $\lVert x-y\rVert$ is large; e.g. targets strongly log-concave outside a ball, and Gaussian
#   mixtures with a common covariance). For other targets the result says nothing.
# * **RBF** $k=e^{-\tau/2}$: $\varphi'=-\tfrac12 e^{-\tau/2}$, $\varphi''=\tfrac14e^{-\tau/2}$, so
#
# $$k_0^{\rm RBF} = e^{-\tau/2}\Big(s_x^\top s_y + \frac{(s_x-s_y)^\top u}{\ell^2} + \frac{d-\tau}{\ell^2}\Big).$$
#

# %%
#| export
def _check_positive(name, value):
    if not is_real(value) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"`{name}` must be a positive finite number, got {value!r}")

def _check_squarable(name, value):
    "A positive number whose square is a positive finite float (the kernels use c² and ℓ²)."
    _check_positive(name, value)
    if not 0 < float(value) * float(value) < math.inf:
        raise ValueError(f"`{name}` = {value!r} overflows or underflows when squared; rescale the data instead")

def _check_lengthscale(value):
    if value == "median": return
    _check_squarable("lengthscale", value)

class RadialKernel:
    "Base class: k(x, y) = phi(||x - y||^2 / lengthscale^2); subclasses give phi and its first two derivatives."
    lengthscale: float | str
    def profile(self, tau):
        "(phi(tau), phi'(tau), phi''(tau)), derivatives with respect to the radial variable tau = |x - y|²/ℓ²."
        raise NotImplementedError
    def __call__(self, x, y):
        "k(x, y) for points along the last axis (broadcasts)."
        if self.lengthscale == "median": raise ValueError("resolve `lengthscale='median'` first: kernel.resolve(x)")
        return self.profile(((x - y) ** 2).sum(-1) / self.lengthscale ** 2)[0]
    def stein_combine(self, tau, ss, su, d):
        """k0 from tau = |x-y|²/ℓ², ss = s_x.s_y and su = (s_y - s_x).(x - y): the boxed formula, plainly (out of place;
        the fast build of the appendix rearranges it)."""
        phi, phi1, phi2 = self.profile(tau)
        ell2 = self.lengthscale ** 2
        return phi * ss + (2 / ell2) * phi1 * su - (2 / ell2) * (d * phi1 + 2 * tau * phi2)
    def resolve(self, x):
        "This kernel with a numeric lengthscale (the median heuristic applied to `x` if requested)."
        if self.lengthscale != "median": return self
        return dataclasses.replace(self, lengthscale=median_heuristic(x))

@dataclass(frozen=True)
class IMQ(RadialKernel):
    "Inverse multiquadric kernel k(x, y) = (c^2 + ||x - y||^2 / lengthscale^2)^beta."
    c: float = 1.0
    beta: float = -0.5
    lengthscale: float | str = 1.0
    def __post_init__(self):
        _check_squarable("c", self.c)
        _check_lengthscale(self.lengthscale)
        if not is_real(self.beta) or not -math.inf < self.beta < 0:
            raise ValueError(f"`beta` must be a negative number (-1 < beta < 0 recommended), got {self.beta!r}")
        if not math.isfinite(4 * float(self.beta) * (float(self.beta) - 1) * float(self.c) * float(self.c)):
            raise ValueError(f"`beta` = {self.beta!r} with `c` = {self.c!r} "
                             "makes the Stein kernel's constants overflow")
    def profile(self, tau):
        omega = tau + self.c ** 2                          # k = omega^beta
        phi1 = self.beta * omega ** (self.beta - 1)
        return phi1 * omega / self.beta, phi1, phi1 * (self.beta - 1) / omega

@dataclass(frozen=True)
class RBF(RadialKernel):
    "Gaussian kernel k(x, y) = exp(-||x - y||^2 / (2 lengthscale^2))."
    lengthscale: float | str = 1.0
    def __post_init__(self): _check_lengthscale(self.lengthscale)
    def profile(self, tau):
        phi = torch.exp(-tau / 2) if torch.is_tensor(tau) else np.exp(-tau / 2)
        return phi, -phi / 2, phi / 4


# %% [markdown]
# The median heuristic (a common default when the data's scale is unknown) sets $\ell$ to the median
# pairwise distance, computed on at most `max_points` evenly spaced points as `stein-thinning` does. It is a *choice of
# lengthscale* made from the data, like picking $\ell$ by hand after looking at them, so gradients treat it as a constant:
# the median is computed from detached points, and the gradient of a kernel built with `lengthscale='median'` is the
# gradient at that fixed $\ell$ (checked with `gradcheck` below). Differentiating through it would not give a smoother
# loss either: the median is one particular pairwise distance, and which one jumps as the points move.

# %%
#| export
def median_heuristic(x, max_points: int = 1000) -> float:
    """Median pairwise Euclidean distance of the rows of `x` (on at most `max_points` evenly spaced rows);
    a float, constant for autograd."""
    # a constant for autograd
    x = torch.as_tensor(x, dtype=torch.float64) if not torch.is_tensor(x) else x.detach().to(torch.float64)
    if x.ndim != 2 or len(x) < 2: raise ValueError(f"`x` must be 2-D with at least 2 rows, got shape {tuple(x.shape)}")
    if len(x) > max_points: x = x[torch.linspace(0, len(x) - 1, max_points).long()]
    med = float(np.median(torch.pdist(x).cpu().numpy()))
    if not med > 0: raise ValueError("median heuristic needs at least two distinct rows in `x`")
    return med


# %%
show_doc(IMQ)

# %%
show_doc(RadialKernel.stein_combine)


# %% [markdown]
# The closed form for one pair of points, straight from the boxed formula:

# %%
#| export
def stein_kernel(kernel: RadialKernel, x, y, sx, sy):
    "k0(x, y) in closed form for points along the last axis (broadcasts); `sx`, `sy` are the scores."
    ell2 = kernel.lengthscale ** 2
    u = x - y
    tau = (u ** 2).sum(-1) / ell2
    phi, phi1, phi2 = kernel.profile(tau)
    d = x.shape[-1]
    return (phi * (sx * sy).sum(-1) + 2 * phi1 / ell2 * ((sy - sx) * u).sum(-1)
            - 2 / ell2 * (d * phi1 + 2 * tau * phi2))


# %% [markdown]
# ### Check: closed form = autograd of the definition
#
# On fresh random points and scores (scores need not come from any density for this identity), several
# dimensions, both kernels, several hyperparameters, float64:

# %%
def check_closed_form(seed=0, n_pairs=20):
    g = torch.Generator().manual_seed(seed)
    kernels = [IMQ(), IMQ(c=0.5, beta=-0.3, lengthscale=2.0), IMQ(c=2.0, beta=-0.9, lengthscale=0.7),
               RBF(), RBF(lengthscale=0.5), RBF(lengthscale=3.0)]
    worst = 0.0
    for kern in kernels:
        for d in (1, 2, 5, 17):
            for _ in range(n_pairs // 4):
                x, y, sx, sy = (torch.randn(d, generator=g, dtype=torch.float64) * 1.5 for _ in range(4))
                ref = stein_kernel_autograd(kern, x, y, sx, sy)
                got = stein_kernel(kern, x, y, sx, sy)
                torch.testing.assert_close(got, ref, rtol=1e-10, atol=1e-12)
                worst = max(worst, abs(got - ref).item())
    return worst
print(f"largest |closed form - autograd| = {check_closed_form():.2e}")


# %% [markdown]
# **Check: the supremum of the derivation is attained, and it is the KSD** (the step-3 claim above). Points from
# $q=N(0.5, 1.2^2I_2)$, target $p=N(0,I_2)$, IMQ:

# %%
def stein_operator(f, x, score_fn):
    "A_p f at each row of x, by autograd of the vector field f (rows independent): s_p(x).f(x) + div f(x)."
    x = x.detach().clone().requires_grad_(True)
    F = f(x)
    div = sum(torch.autograd.grad(F[:, l].sum(), x, retain_graph=True)[0][:, l] for l in range(x.shape[1]))
    return ((score_fn(x) * F).sum(1) + div).detach()

kern = IMQ()
gq = torch.Generator().manual_seed(3)
Xq = 0.5 + 1.2 * torch.randn(30, 2, generator=gq, dtype=torch.float64); Sq = -Xq
K0 = stein_kernel(kern, Xq[:, None], Xq[None], Sq[:, None], Sq[None])     # (30, 30) from the closed form
ksd_v = K0.sum().sqrt().item() / len(Xq)

def f_star(x):   # (1/Z) Σ_i ξ(x_i) evaluated at the rows of x: ξ_l(x_i)(x) = s_il k(x_i, x) + ∂k(x_i, x)/∂x_il
    u = Xq[:, None] - x[None]                                     # (n, m, d): x_i - x
    tau = (u ** 2).sum(-1) / kern.lengthscale ** 2
    phi, phi1, _ = kern.profile(tau)
    return (Sq[:, None] * phi[..., None] + (2 * phi1 / kern.lengthscale ** 2)[..., None] * u).sum(0) / K0.sum().sqrt()

attained = stein_operator(f_star, Xq, lambda x: -x).mean().item()
zeta = torch.randn(20, 2, generator=gq, dtype=torch.float64) * 1.5      # the centres ζ_m
K_zeta = kern(zeta[:, None], zeta[None])
best_random = -math.inf
for _ in range(300):                  # random unit-norm f_l = Σ_m C_ml k(ζ_m, .)
    C = torch.randn(20, 2, generator=gq, dtype=torch.float64)
    C = C / torch.sqrt(sum(C[:, l] @ K_zeta @ C[:, l] for l in range(2)))
    f = lambda x, C=C: kern(zeta[:, None], x[None]).T @ C
    best_random = max(best_random, stein_operator(f, Xq, lambda x: -x).mean().item())
print(f"KSD_V = sqrt(Σ k0)/n = {ksd_v:.6f};  E_q[A_p f*] by autograd = {attained:.6f}")
print(f"illustration: the best of 300 random unit f reaches {best_random:.6f}, {best_random / ksd_v:.0%} of the supremum")
assert abs(attained - ksd_v) < 1e-10 * ksd_v         # the check: f* attains the KSD (autograd, no k0 involved)


# %% [markdown]
# ### The paper's typeset formula is a different function
#
# Taking the paper literally — $k(h_i,h_i)$ in the first term and $\partial^2k/\partial h_j(l)^2$ in the last —
# gives a different function. For a radial kernel $\partial^2 k/\partial y_l^2 = -\partial^2 k/\partial x_l\partial y_l$, so the
# literal last term has the wrong sign, and $k(h_i,h_i)=c^{2\beta}$ is a constant. The true $k_0$ satisfies
# $\mathbb{E}_{x,y\sim p}[k_0(x,y)]=0$ for independent $x,y$ (Stein's identity applied in $x$); the literal one does not,
# so its "KSD" would not vanish even for a perfect sample. Monte Carlo for $p=N(0,I_2)$:

# %%
def paper_literal_k0(k, x, y, sx, sy):
    "The paper's typeset formula, typos included: k(x, x) in term 1, d^2k/dy_l^2 in term 4."
    x = x.detach().clone().requires_grad_(True); y = y.detach().clone().requires_grad_(True)
    kxy = k(x, y)
    gx, gy = torch.autograd.grad(kxy, (x, y), create_graph=True)
    hess_yy = sum(torch.autograd.grad(gy[l], y, retain_graph=True)[0][l] for l in range(len(x)))
    return (sx @ sy * k(x, x) + sx @ gy + sy @ gx + hess_yy).detach()

g = torch.Generator().manual_seed(1)
pairs = torch.randn(1000, 2, 2, generator=g, dtype=torch.float64)  # independent x, y ~ N(0, I_2); score -x
true_vals = np.array([stein_kernel_autograd(IMQ(), x, y, -x, -y).item() for x, y in pairs])
paper_vals = np.array([paper_literal_k0(IMQ(), x, y, -x, -y).item() for x, y in pairs])
se = true_vals.std() / np.sqrt(len(pairs))
print(f"E[k0]: correct {true_vals.mean():+.3f}, paper-literal {paper_vals.mean():+.3f}  (Monte Carlo s.e. ~{se:.3f})")
assert abs(true_vals.mean()) < 4 * se and abs(paper_vals.mean()) > 10 * se


# %% [markdown]
# ## The Stein kernel matrix, vectorised
#
# For $n$ points $X\in\mathbb{R}^{n\times d}$ with scores $S$ against $m$ points $Y$ with scores $S_Y$, every term of the boxed
# formula is a matrix product: $s_i^\top s_j = (SS_Y^\top)_{ij}$, $\lVert x_i-y_j\rVert^2 = \lVert x_i\rVert^2+\lVert y_j\rVert^2-2(XY^\top)_{ij}$,
# and with $u=x_i-y_j$,
#
# $$ (s_j - s_i)^\top u = x_i^\top s_j + s_i^\top y_j - s_j^\top y_j - s_i^\top x_i .$$
#
# So the whole $n\times m$ block costs three matrix products ($XY^\top$; $[X\ S][S_Y\ Y]^\top$ for the cross terms; $SS_Y^\top$),
# $O(nmd)$, and no Python loop over pairs.
#
# **Centre first.** The expansion $\lVert x\rVert^2+\lVert y\rVert^2-2x^\top y$ subtracts large numbers when the points
# sit far from the origin: at a common shift of $10^8$ in float64 the squared norms are $\approx10^{16}$ and their
# difference keeps no digits of a unit-scale $\lVert x-y\rVert^2$. Every term of $k_0$ depends on $x$ and $y$ only
# through differences and the scores (the cross term above is $(s_j-s_i)^\top(x_i-y_j)$), so subtracting one common
# centre $\bar x$ from both sets changes nothing mathematically and removes the cancellation. The centre is the mean of
# $X$ (the first argument), used for $Y$ too (measured on both builds in the appendix's shift check).
#
# Inputs are checked once here and reused by every public function of the package. Numpy layouts that numpy users have —
# reversed views, non-native byte order — are copied to a native contiguous array; `longdouble` is computed in float64
# (torch has no wider type; the conversion is stated, not silent, in the docstring). An integer `dtype=` is refused: it would
# round the data.

# %%
#| export
def _check_dtype(dtype):
    if dtype is not None and not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
        raise TypeError(f"`dtype` must be a floating torch dtype such as torch.float64 or torch.float32, got {dtype!r}")

def _check_device(device):
    if device is None: return None
    try: dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(f"`device` must be a torch device such as 'cpu' or 'cuda', got {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"`device` {device!r} is not available: no CUDA device on this machine")
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"`device` {device!r} is not available on this machine")
    return dev

def as_points(name: str, a, dtype=None, device=None) -> torch.Tensor:
    """`a` (numpy array or torch tensor) as a 2-D finite torch tensor; a clear
    error naming `name` otherwise. numpy longdouble is computed in float64."""
    _check_dtype(dtype)
    device = _check_device(device)
    if isinstance(a, np.ndarray):
        if a.dtype.kind not in "fiu": raise TypeError(f"`{name}` must hold real numbers, got numpy dtype {a.dtype}")
        if a.dtype == np.longdouble and np.longdouble != np.float64: a = a.astype(np.float64)
        if not a.dtype.isnative: a = a.astype(a.dtype.newbyteorder("="))
        if any(st < 0 for st in a.strides): a = np.ascontiguousarray(a)
        t = torch.from_numpy(a)
    elif torch.is_tensor(a): t = a
    else: raise TypeError(f"`{name}` must be a numpy array or torch tensor, got {type(a).__name__}")
    if t.is_complex() or t.dtype == torch.bool: raise TypeError(f"`{name}` must hold real numbers, got dtype {t.dtype}")
    if t.ndim != 2: raise ValueError(f"`{name}` must be 2-D (n points, d dims), got shape {tuple(t.shape)}")
    if t.shape[0] == 0 or t.shape[1] == 0:
        raise ValueError(f"`{name}` must have n >= 1 points and d >= 1 dims, got shape {tuple(t.shape)}")
    t = t.to(device=device if device is not None else t.device,
             dtype=dtype or (t.dtype if t.is_floating_point() else torch.float64))
    # a finite sum means no NaN and no inf (either would make the sum non-finite): one cheap pass; else the exact check
    if not math.isfinite(t.detach().sum().item()) and not torch.isfinite(t).all():
        raise ValueError(f"`{name}` contains NaN or inf")
    return t

def as_points_and_scores(x, score, dtype=torch.float64, device=None):
    "Validated (x, score) pair of the same shape, as torch tensors of `dtype` on `device`."
    xt = as_points("x", x, dtype, device)
    st = as_points("score", score, dtype, xt.device)
    if st.shape != xt.shape:
        raise ValueError(f"`score` must have the shape of `x` {tuple(xt.shape)}, got {tuple(st.shape)}")
    return xt, st

def check_kernel(kernel):
    if not isinstance(kernel, RadialKernel):
        raise TypeError(f"`kernel` must be an IMQ or RBF kernel, got {type(kernel).__name__}")

def prepare(x, score, kernel: RadialKernel, standardize: bool = False, dtype=torch.float64, device=None):
    "Validated, optionally standardised (x, score) tensors and the kernel with its lengthscale resolved."
    check_kernel(kernel)
    xt, st = as_points_and_scores(x, score, dtype, device)
    if standardize: xt, st = standardize_pair(xt, st, ref=xt)
    return xt, st, kernel.resolve(xt)


# %% [markdown]
# The plain vectorised block — centred, the three products, then the boxed formula as written (`RadialKernel.stein_combine`),
# out of place. It is the reference for the fast build of the appendix, and the path autograd takes:

# %%
#| export
def _plain_block(kernel, x, s, y, sy):
    """k0 between rows of (x, s) and rows of (y, sy), both already
    centred: three products and the boxed formula, out of place."""
    ell2 = kernel.lengthscale ** 2
    tau = ((x * x).sum(1)[:, None] + (y * y).sum(1)[None, :] - 2 * x @ y.T) / ell2
    su = x @ sy.T + s @ y.T - (sy * y).sum(1)[None, :] - (s * x).sum(1)[:, None]   # (s_j - s_i) . (x_i - y_j)
    return RadialKernel.stein_combine(kernel, tau, s @ sy.T, su, x.shape[1])


# %% [markdown]
# ### Check: the plain block = the double loop
#
# Before anything is made fast: the plain block (centred at the mean of the first set) against `stein_kernel` evaluated pair by
# pair in a Python double loop, on fresh random inputs, rectangular blocks, three kernel settings:

# %%
def plain_matrix(kern, x, s, y, sy):
    "The plain block for (x, s) against (y, sy), both centred at the mean of x."
    centre = x.mean(0)
    return _plain_block(kern, x - centre, s, y - centre, sy)

def double_loop(kern, X, S, Y, SY):
    return np.array([[stein_kernel(kern, X[i], Y[j], S[i], SY[j]).item() for j in range(len(Y))] for i in range(len(X))])

rng_p = np.random.default_rng(0)
for kern in (IMQ(), IMQ(c=0.7, beta=-0.4, lengthscale=1.7), RBF(lengthscale=0.8)):
    for n, m, d in ((7, 7, 1), (9, 5, 3), (12, 12, 8)):
        X, S, Y, SY = (torch.from_numpy(rng_p.normal(size=(k, d)) + 2.0) for k in (n, n, m, m))
        np.testing.assert_allclose(plain_matrix(kern, X, S, Y, SY).numpy(), double_loop(kern, X, S, Y, SY), rtol=1e-10, atol=1e-12)
print("plain block = double loop on 9 random problems")

# %% [markdown]
# ### The public build: `stein_kernel_matrix`
#
# `stein_kernel_matrix` is what the rest of the package calls. It validates its input (above), resolves a `'median'`
# lengthscale, centres both sets at the mean of the first, fills the $n\times m$ matrix by blocks of rows (`block_bytes`
# each, so that the temporaries stay in cache), takes the row sums of each block while it is in cache (KSD thinning
# needs them) and refuses a non-finite entry (overflow is an error, not a silent NaN). `stein_row_blocks` yields the
# same blocks one at a time, so that `01_core` can sum a KSD without holding the matrix. Written this way, every block
# is `_plain_block`.
#
# **The fast build.** For IMQ and RBF without gradients the blocks come instead from a fast build: on the CPU one
# compiled pass per tile of the matrix (numba), else the three products with the constants folded in and a few in-place
# passes. It computes the same numbers faster; [the appendix](#appendix-the-fast-build) describes it and checks it
# against the plain block and the double loop entry by entry. In this notebook the fast build is registered only by the
# appendix's cells, so until they run, `stein_kernel_matrix` uses the plain block for every kernel (the module
# `ksrl.stein` has both).

# %%
#| export
THREADS = int(os.environ.get("KSRL_THREADS", "1"))   # torch threads per build; why 1 by default: the appendix

@contextlib.contextmanager
def thread_limit(n: int | None = None):
    "Run the body on `n` torch threads (default `THREADS`), restoring the previous count afterwards."
    n = THREADS if n is None else n
    old = torch.get_num_threads()
    if n == old:
        yield
        return
    torch.set_num_threads(n)
    try: yield
    finally: torch.set_num_threads(old)

def _not_finite(what="Stein kernel values"):
    return ValueError(f"{what} overflowed (not finite): "
                      "the points or scores are too large for this dtype at this lengthscale; "
                      "rescale `x` and `score`, use standardize=True or a larger lengthscale")

def _needs_grad(*ts): return torch.is_grad_enabled() and any(t.requires_grad for t in ts)

# the kernel types the fast build serves; the appendix registers IMQ and RBF. Any other kernel: the plain block
_FAST_KERNELS: tuple = ()

def stein_row_blocks(kernel, x, s, y=None, sy=None, block_bytes: int = 2**22, out=None):
    """Yield (start, block): k0 of rows start:start+len(block) of x against all of y
    (y = x by default), centred; `block` may be a reused buffer (or rows of `out`)."""
    for i, block, _ in _row_blocks(kernel, x, s, y, sy, block_bytes, out): yield i, block

def _row_blocks(kernel, x, s, y=None, sy=None, block_bytes: int = 2**22, out=None):
    """As `stein_row_blocks`, yielding (start, block, float64 row sums of the block or None):
    the fused pass sums rows as it writes them."""
    y, sy = (x, s) if y is None else (y, sy)
    centre = x.detach().mean(0)
    xc, yc = x - centre, y - centre
    rows = max(1, min(len(x), block_bytes // (len(y) * x.element_size())))
    if _needs_grad(x, s, y, sy) or type(kernel) not in _FAST_KERNELS:   # the plain block (written into `out` if given)
        for i in range(0, len(x), rows):
            B = _plain_block(kernel, xc[i:i + rows], s[i:i + rows], yc, sy)
            yield i, (B if out is None else out[i:i + len(B)].copy_(B)), None
        return
    # the fast build (appendix): the fused compiled pass, else the product factors and in-place passes
    buf = None if out is not None else torch.empty(rows, len(y), dtype=x.dtype, device=x.device)
    if _fused_ok(x, s, y, sy):                             # one compiled pass per block
        X, S, pan = xc.contiguous().numpy(), s.contiguous().numpy(), _panels(yc, sy)
        for i in range(0, len(x), rows):
            j = min(i + rows, len(x))
            B = out[i:j] if out is not None else buf[:j - i]
            rs = np.zeros(j - i)
            _fused_rows(kernel, X, S, pan, B.numpy(), rs, i, j)
            yield i, B, torch.from_numpy(rs)
        return
    L, R = _Factors(kernel, xc, s, right=False), _Factors(kernel, yc, sy, right=True)
    T1, T2 = (torch.empty(rows, len(y), dtype=x.dtype, device=x.device) for _ in range(2))
    for i in range(0, len(x), rows):
        j = min(i + rows, len(x))
        B = out[i:j] if out is not None else buf[:j - i]
        yield i, _fast_block(kernel, L, R, i, j, B, T1[:j - i], T2[:j - i]), None

def stein_kernel_matrix(x, score, kernel: RadialKernel = IMQ(), y=None, score_y=None, *, standardize: bool = False,
                        dtype=torch.float64, device=None, block_bytes: int = 2**22, out=None,
                        threads: int | None = None):
    """The (n, m) Stein kernel matrix k0(x_i, y_j) (y = x by default),
    in the type of `x` (numpy or torch); `out`: a torch buffer to fill."""
    with thread_limit(threads):
        K, _ = _stein_matrix(x, score, kernel, y, score_y, standardize=standardize, dtype=dtype, device=device,
                             block_bytes=block_bytes, out=out)
    return K.detach().cpu().numpy() if isinstance(x, np.ndarray) and not K.requires_grad else K

def _stein_matrix(x, score, kernel, y=None, score_y=None, *, standardize=False, dtype=torch.float64, device=None,
                  block_bytes=2**22, out=None, row_sums=False):
    "(K, row sums of K or None): the engine behind `stein_kernel_matrix` (validated input, blocks, finite check)."
    if (y is None) != (score_y is None): raise ValueError("give both `y` and `score_y`, or neither")
    check_kernel(kernel)
    xt, st = as_points_and_scores(x, score, dtype, device)
    yt, syt = (xt, st) if y is None else as_points_and_scores(y, score_y, dtype, xt.device)
    if yt.shape[1] != xt.shape[1]: raise ValueError(f"`y` must have {xt.shape[1]} columns like `x`, got {yt.shape[1]}")
    if standardize: (xt, st), (yt, syt) = standardize_pair(xt, st, ref=xt), standardize_pair(yt, syt, ref=xt)
    kern = kernel.resolve(xt)
    shape = (len(xt), len(yt))
    if out is not None:
        if not (torch.is_tensor(out) and out.shape == shape and out.dtype == xt.dtype and out.device == xt.device
                and out.is_contiguous()):
            raise ValueError(
                f"`out` must be a contiguous torch tensor of shape {shape}, dtype {xt.dtype} on {xt.device}, got "
                f"{type(out).__name__ if not torch.is_tensor(out) else (tuple(out.shape), out.dtype, str(out.device))}")
    if _needs_grad(xt, st, yt, syt):
        K = torch.cat([b for _, b in stein_row_blocks(kern, xt, st, yt, syt, block_bytes)])
        rs = K.sum(1)
    else:                                                  # row sums per block, while it is in cache
        K = out if out is not None else torch.empty(shape, dtype=xt.dtype, device=xt.device)
        if type(kern) in _FAST_KERNELS and _fused_ok(xt, st, yt, syt):   # fast build (appendix): one call, all rows
            centre = xt.mean(0)
            rs = _fused_matrix(kern, xt - centre, st, yt - centre, syt, K, threads=torch.get_num_threads())
        else:
            rs = torch.cat([b.sum(1) if r is None else r
                            for _, b, r in _row_blocks(kern, xt, st, yt, syt, block_bytes, out=K)])
    if not torch.isfinite(rs.detach()).all(): raise _not_finite()
    return K, (rs if row_sums else None)


# %% [markdown]
# **Standardisation** (optional, as in `stein-thinning`): divide each coordinate by its mean absolute deviation $D_l$
# and multiply the score by it (chain rule: if $\tilde x_l = x_l/D_l$ then
# $\partial_{\tilde x_l}\log \tilde p = D_l\,\partial_{x_l} \log p$), so that a unit lengthscale means "one typical
# deviation" in every coordinate. The scales come from `ref` (the dictionary), so that cross blocks are consistent.

# %%
#| export
def standardize_pair(x: torch.Tensor, score: torch.Tensor, ref: torch.Tensor):
    "(x / scale, score * scale) with scale = mean absolute deviation of each column of `ref`."
    scale = (ref - ref.mean(0)).abs().mean(0)
    if not (scale > 0).all(): raise ValueError("standardize=True needs every column of `x` to vary")
    return x / scale, score * scale


# %% [markdown]
# ### Check: the public build = the double loop
#
# The public build against the same double loop: fresh random inputs, rectangular blocks, one row per block (to exercise
# the blocking), numpy and torch inputs. Here it runs the plain block; the appendix runs the same function again on the
# fast build:

# %%
def check_matrix(seed=0):
    rng = np.random.default_rng(seed)
    for kern in (IMQ(), IMQ(c=0.7, beta=-0.4, lengthscale=1.7), RBF(lengthscale=0.8)):
        for n, m, d in ((7, 7, 1), (9, 5, 3), (12, 12, 8)):
            x, s = rng.normal(size=(n, d)), rng.normal(size=(n, d))
            y, sy = rng.normal(size=(m, d)), rng.normal(size=(m, d))
            X, S, Y, SY = map(torch.from_numpy, (x, s, y, sy))
            loop = double_loop(kern, X, S, Y, SY)
            built = stein_kernel_matrix(x, s, kern, y, sy, block_bytes=1)  # one row per block
            np.testing.assert_allclose(built, loop, rtol=1e-10, atol=1e-12)
            np.testing.assert_allclose(stein_kernel_matrix(X, S, kern, Y, SY).numpy(), loop, rtol=1e-10, atol=1e-12)
    return "ok"
assert _FAST_KERNELS == ()                      # the fast build is not registered yet: the plain block
check_matrix()

# %% [markdown]
# ### Check: gradients
#
# With inputs that require grad the build takes the plain, out-of-place path (also once the fast build is registered),
# so $k_0$ (and the KSD of `01_core`) can be a loss; `torch.autograd.gradcheck` compares its gradients in $x$, the
# scores and $y$ with finite differences:

# %%
gg = torch.Generator().manual_seed(7)
for kern in (IMQ(), IMQ(beta=-0.3, lengthscale=1.4), RBF(lengthscale=0.8)):
    X, S, Y, SY = (torch.randn(k, 3, generator=gg, dtype=torch.float64, requires_grad=True) for k in (5, 5, 4, 4))
    assert torch.autograd.gradcheck(lambda a, b, c, e: stein_kernel_matrix(a, b, kern, c, e), (X, S, Y, SY))
    assert torch.autograd.gradcheck(lambda a: stein_kernel_matrix(a, -a, kern).sum(), (X,))

# %% [markdown]
# With `lengthscale='median'` the lengthscale is computed from the detached points, so the gradient is that of the kernel
# at the fixed $\ell$ the median gave: `gradcheck` in the scores and in $y$ (with $x$ requiring grad, so the median is taken
# from a tensor in the graph), and the gradient in $x$ equal to the gradient at that numeric $\ell$:

# %%
for kern_m in (IMQ(lengthscale="median"), RBF(lengthscale="median")):
    X, S, Y, SY = (torch.randn(k, 3, generator=gg, dtype=torch.float64, requires_grad=True) for k in (6, 6, 4, 4))
    assert torch.autograd.gradcheck(lambda b, c, e: stein_kernel_matrix(X, b, kern_m, c, e), (S, Y, SY))
    fixed = dataclasses.replace(kern_m, lengthscale=median_heuristic(X))
    g_median = torch.autograd.grad(stein_kernel_matrix(X, S, kern_m, Y, SY).sum(), X)[0]
    g_fixed = torch.autograd.grad(stein_kernel_matrix(X, S, fixed, Y, SY).sum(), X)[0]
    torch.testing.assert_close(g_median, g_fixed, rtol=0, atol=0)
    assert torch.autograd.gradcheck(lambda a: stein_kernel_matrix(a, S, fixed, Y, SY), (X,))

# %% [markdown]
# ## Pictures: $k_0$ for a 1-D target
#
# For $p=N(0,1)$, $k_0(x,y)$ as a function of $y$ for a few fixed $x$ (left), the IMQ and RBF Stein kernels against each
# other away from the diagonal (middle), and the diagonal (right). At $x=y$, $\tau=0$ and the boxed formula leaves
# $k_0(x,x)=\varphi(0)\lVert s_p(x)\rVert^2-\tfrac{2d}{\ell^2}\varphi'(0)$. IMQ with $c=1,\beta=-\tfrac12$ and RBF share
# $\varphi(0)=1$, $\varphi'(0)=-\tfrac12$, so **their diagonals are the same function**, $\lVert s_p(x)\rVert^2+d/\ell^2$
# ($=x^2+1$ here): one curve, drawn for two lengthscales, with RBF dashed on top (asserted equal). Points far in the tails
# have a large $k_0(x,x)$: a sample point far from where $p$ puts its mass is expensive for the KSD — which is what lets
# thinning spot outliers. The kernels differ off the diagonal (middle, log scale): RBF's $k_0(1,y)$ dies like
# $e^{-(1-y)^2/2}$, while IMQ's does not decay at all — its base kernel's $1/|x-y|$ tail times the growing score
# $s_p(y)=-y$ stays of order one. This long reach is what lets an IMQ KSD notice mass that has drifted far away, which an
# RBF KSD can miss (Gorham & Mackey 2017).

# %%
ys = torch.linspace(-4, 4, 401, dtype=torch.float64)[:, None]
fig, axes = plt.subplots(1, 3, figsize=(14, 3.5))
for x0 in (-2.0, 0.0, 1.0, 3.0):
    xs = torch.full_like(ys, x0)
    axes[0].plot(ys[:, 0], stein_kernel(IMQ(), xs, ys, -xs, -ys), label=f"x = {x0:g}")
axes[0].set(xlabel="y", ylabel=r"$k_0(x, y)$", title=r"IMQ Stein kernel, $p = N(0,1)$"); axes[0].legend()
yw = torch.linspace(-10, 10, 801, dtype=torch.float64)[:, None]; x1 = torch.full_like(yw, 1.0)
for kern, name, ls in ((IMQ(), "IMQ", "-"), (RBF(), "RBF", "--")):
    axes[1].plot(yw[:, 0], stein_kernel(kern, x1, yw, -x1, -yw).abs(), ls, label=name)
axes[1].set(xlabel="y", ylabel=r"$|k_0(1, y)|$", yscale="log", ylim=(1e-8, 10), title="off the diagonal: tails"); axes[1].legend()
for ell in (1.0, 0.5):
    imq_d = stein_kernel(IMQ(lengthscale=ell), ys, ys, -ys, -ys); rbf_d = stein_kernel(RBF(lengthscale=ell), ys, ys, -ys, -ys)
    torch.testing.assert_close(imq_d, rbf_d, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(imq_d, ys[:, 0] ** 2 + 1 / ell ** 2, rtol=1e-12, atol=1e-12)
    axes[2].plot(ys[:, 0], imq_d, lw=3, alpha=0.5, label=fr"IMQ, $\ell={ell:g}$")
    axes[2].plot(ys[:, 0], rbf_d, "k--", lw=1, label=fr"RBF, $\ell={ell:g}$ (same)")
axes[2].set(xlabel="x", ylabel=r"$k_0(x, x)$", title=r"diagonal: $x^2 + 1/\ell^2$ for both"); axes[2].legend(fontsize=8)
plt.tight_layout(); plt.show()


# %% [markdown]
# ## The conditional Stein kernel: the operator on a block of coordinates
#
# In RL the points are transitions $h=(s,a,s')$ and the model gives a *conditional* density $p(s'\mid s,a)$; nobody has
# the density of $(s,a)$. Stein's operator can be applied to the $s'$ block alone. Write $h=(v,w)$ with $w=s'$ the block
# of $d_L$ coordinates (their indices: the set $L$) the operator acts on, $v=(s,a)$ the rest, and
# $s_L(h)=\nabla_w\log p(w\mid v)$ the conditional score. For a test function $g:\mathbb R^d\to\mathbb R^{d_L}$,
#
# $$\mathcal A g(h) = s_L(h)^\top g(h) + \nabla_w\!\cdot g(h),\qquad \mathbb E_{w\sim p(\cdot\mid v)}[\mathcal A g(v,w)] = 0\ \text{for every } v,$$
#
# by the same integration by parts as Stein's identity, now in $w$ only with $v$ held fixed. Averaging over *any*
# distribution of $v$ keeps the zero: the identity holds whatever the state-action distribution, which is exactly what
# the RL dictionary needs (its $(s,a)$ come from a changing policy). Taking the supremum over $g$ in the unit ball of the
# RKHS of $k$ gives, with the same steps as for the full kernel, the **conditional Stein kernel**
#
# $$\begin{aligned}k_0^L(h,h') = {}& s_L(h)^\top s_L(h')\,k(h,h') + s_L(h)^\top\nabla_{w'}k(h,h')\\ &+ s_L(h')^\top\nabla_{w}k(h,h') + \sum_{l\in L}\frac{\partial^2 k(h,h')}{\partial h_l\,\partial h'_l}.\end{aligned}$$
#
# The base kernel still sees all of $h$ (so the discrepancy compares transitions from similar state-actions); only the
# derivatives are restricted. For a radial kernel $k=\varphi(\tau)$, $\tau=\lVert h-h'\rVert^2/\ell^2$, the first three
# terms are the full formula's with the score padded by zeros outside $L$, and the trace runs over $L$ only:
#
# $$\sum_{l\in L}\partial_{h_l}\partial_{h'_l}k = -\frac{2}{\ell^2}\big(d_L\,\varphi'(\tau) + 2\,\tau_L\,\varphi''(\tau)\big),\qquad \tau_L = \lVert w-w'\rVert^2/\ell^2 .$$
#
# So `conditional_stein_kernel_matrix` pads the score, runs the vectorised full kernel, and corrects the trace term — a
# correction of $-\tfrac{2}{\ell^2}\big((d_L-d)\varphi' + 2(\tau_L-\tau)\varphi''\big)$. Checked below against autograd
# of the definition, and its identity (mean zero) on samples from a conditional model.

# %%
#| export
def _check_dims(dims, d):
    idx = np.asarray(dims)
    if idx.ndim != 1 or len(idx) == 0 or not np.issubdtype(idx.dtype, np.integer) or idx.dtype == bool:
        raise ValueError(f"`dims` must be a non-empty 1-D sequence of column indices, got {dims!r}")
    if (idx < 0).any() or (idx >= d).any() or len(np.unique(idx)) != len(idx):
        raise ValueError(f"`dims` must be distinct column indices in [0, {d}), got {dims!r}")
    return torch.from_numpy(idx.astype(np.int64))

def conditional_stein_kernel_matrix(x, score, dims, kernel: RadialKernel = IMQ(), *, dtype=torch.float64, device=None,
                                    rows=None) -> torch.Tensor:
    """k0 with the Stein operator on the columns `dims` of `x` only; `score`
    (n, len(dims)) is ∇ log p(x_dims | rest). Rows `rows` (default all) × all."""
    check_kernel(kernel)
    xt = as_points("x", x, dtype, device)
    idx = _check_dims(dims, xt.shape[1])
    st = as_points("score", score, dtype, xt.device)
    if st.shape != (len(xt), len(idx)):
        raise ValueError(f"`score` must have shape {(len(xt), len(idx))}, got {tuple(st.shape)}")
    full = torch.zeros_like(xt)
    full[:, idx] = st
    kern = kernel.resolve(xt)
    r = slice(None) if rows is None else rows
    K = stein_kernel_matrix(xt[r], full[r], kern, xt, full)
    ell2, d, dL = kern.lengthscale ** 2, xt.shape[1], len(idx)
    xr = xt[r]
    tau = torch.cdist(xr, xt).pow_(2).div_(ell2)            # differences, not the |x|²+|y|²-2xy expansion
    tauL = torch.cdist(xr[:, idx], xt[:, idx]).pow_(2).div_(ell2)
    _, phi1, phi2 = kern.profile(tau)
    return K.sub_((2 / ell2) * ((dL - d) * phi1 + 2 * (tauL - tau) * phi2))   # the trace over L only

def conditional_stein_kernel_autograd(k, x, y, sx, sy, dims):
    "k0^L(x, y) by autograd of the definition for one pair (scores sx, sy on the block `dims`); slow reference."
    x = x.detach().clone().requires_grad_(True)
    y = y.detach().clone().requires_grad_(True)
    kxy = k(x, y)
    gx, gy = torch.autograd.grad(kxy, (x, y), create_graph=True)
    trace = sum(torch.autograd.grad(gx[l], y, retain_graph=True)[0][l] for l in dims)
    return (sx @ sy * kxy + sx @ gy[dims] + sy @ gx[dims] + trace).detach()


# %% [markdown]
# **Check against autograd**, for IMQ (two exponents and lengthscales) and RBF, on random points and scores in 5-D with
# the operator on two different blocks; and with the block equal to all coordinates it is the full Stein kernel:

# %%
gen = np.random.default_rng(11)
for kern in [IMQ(), IMQ(c=0.5, beta=-0.3, lengthscale=1.7), RBF(lengthscale=1.3)]:
    for dims in ([3, 4], [0, 2, 4]):
        X = torch.from_numpy(gen.normal(size=(6, 5))); Sc = torch.from_numpy(gen.normal(size=(6, len(dims))))
        Kc = conditional_stein_kernel_matrix(X, Sc, dims, kern)
        ref = torch.tensor([[conditional_stein_kernel_autograd(kern, X[i], X[j], Sc[i], Sc[j], dims).item()
                             for j in range(6)] for i in range(6)], dtype=torch.float64)
        torch.testing.assert_close(Kc, ref, rtol=1e-9, atol=1e-11)
    S5 = torch.from_numpy(gen.normal(size=(6, 5)))
    torch.testing.assert_close(conditional_stein_kernel_matrix(X, S5, range(5), kern), stein_kernel_matrix(X, S5, kern))
torch.testing.assert_close(conditional_stein_kernel_matrix(X, Sc, [0, 2, 4], IMQ(), rows=[1, 3]),
                           conditional_stein_kernel_matrix(X, Sc, [0, 2, 4], IMQ())[[1, 3]])
for bad in ([], [5], [1, 1], [0.5]):
    with pytest.raises(ValueError, match="`dims`"): conditional_stein_kernel_matrix(X, Sc[:, :1], bad)
with pytest.raises(ValueError, match="`score` must have shape"): conditional_stein_kernel_matrix(X, Sc, [0])


# %% [markdown]
# **Its Stein identity holds for any distribution of the conditioning block.** In one dimension each, take $v\sim$ a
# skewed, bimodal mixture (no density anyone supplies) and $w\mid v\sim N(\sin 2v,\ 0.3^2)$. With the conditional score
# $-(w-\sin 2v)/0.3^2$, the U-statistic of the conditional kernel averages to zero over replicates; the full kernel
# cannot even be formed without $\nabla_v\log p(v)$, and using the conditional score in every coordinate instead (the
# paper's reading, see `06_agent`) is biased:

# %%
def cond_sample(rng, n):
    "n points h = (v, w): v from a skewed mixture, w | v ~ N(sin 2v, 0.3²); with the conditional score and v."
    v = np.where(rng.random((n, 1)) < 0.7, rng.gamma(2.0, 0.5, (n, 1)), -2 + 0.3 * rng.normal(size=(n, 1)))
    w = np.sin(2 * v) + 0.3 * rng.normal(size=(n, 1))
    return np.hstack([v, w]), -(w - np.sin(2 * v)) / 0.09, v

def u_stat(K): n = len(K); return float((K.sum() - K.diagonal().sum()) / (n * (n - 1)))

r_ = np.random.default_rng(3)
cond, lit = [], []
for _ in range(40):
    H_, sw_, v_ = cond_sample(r_, 200)
    cond.append(u_stat(conditional_stein_kernel_matrix(H_, sw_, [1])))
    s_full = np.hstack([(H_[:, 1:] - np.sin(2 * v_)) / 0.09 * 2 * np.cos(2 * v_), sw_])  # ∇_(v,w) log p(w|v)
    lit.append(u_stat(stein_kernel_matrix(H_, s_full)))
cond, lit = np.array(cond), np.array(lit)
print(f"U-statistic KSD² over 40 replicates of n=200: conditional {cond.mean():+.4f} ± {cond.std(ddof=1) / 40 ** .5:.4f} (s.e.), "
      f"paper-literal {lit.mean():+.4f} ± {lit.std(ddof=1) / 40 ** .5:.4f}")
assert abs(cond.mean()) < 3 * cond.std(ddof=1) / 40 ** .5 + 1e-3
assert lit.mean() > 5 * lit.std(ddof=1) / 40 ** .5

# %% [markdown]
# ## Summary
#
# * Stein's identity $\mathbb E_p[s_p^\top f+\nabla\cdot f]=0$ is a product rule and a divergence theorem; it needs $p f\to0$ at infinity and only the *score* of $p$.
# * Taking test functions in the unit ball of an RKHS turns the worst-case Stein expectation into a norm:
#   $\mathrm{KSD}^2(q,p)=\mathbb E_{x,y\sim q}k_0(x,y)$ with $k_0(x,y)=\langle\xi(x),\xi(y)\rangle$ — checked above: the maximiser
#   $f^\star$ attains $\sqrt{\sum k_0}/n$ (evaluated by autograd, without $k_0$).
# * For a radial base kernel, $k_0$ has one closed form (boxed) needing $\varphi,\varphi',\varphi''$; it matches autograd of the
#   definition to $10^{-10}$. The paper's typeset $k_0$ has two typos, and the literal version breaks $\mathbb E_pk_0=0$.
# * The $n\times m$ matrix is three matrix products and the boxed formula; the fast build (appendix) does both in one
#   compiled pass per tile (the three sums from the differences, combined and written once), checked against the formula
#   entry by entry. The conditional kernel restricts the operator to a block (the $s'$ of a transition) and keeps its
#   mean zero for any distribution of the rest.
#
# ## Exercises
#
# 1. For $p=N(\mu,\sigma^2)$ in one dimension and IMQ ($c=1,\beta=-\tfrac12,\ell=1$), what is $k_0(x,x)$? (Answer hidden
#    below, checked.)
# 2. Repeat the exact computation of *Stein's identity* with $f=\cos$ coordinate-wise: what is $\mathbb E_q[\mathcal A_pf]$ for
#    $p=N(0,I_d)$, $q=N(\mu\mathbf 1,I_d)$, as a function of $\mu$ and $d$? What is the smallest $\mu>0$ at which this test function
#    cannot tell $q$ from $p$? (Hint: $\mathbb E[z\,g(z)]=\mathbb E[g'(z)]$ for $z\sim N(0,1)$.) Why does this make the KSD take a supremum?
# 3. In the last check, replace the mixture for $v$ by $v\sim\mathrm{Uniform}(-2,2)$ with the same $w\mid v$. Without
#    running it: what is the mean of the conditional U-statistic, and why does the argument not care how $v$ is
#    distributed? (Checked below.)

# %%
#| hide
# Exercise 1: k0(x, x) = ((x - μ)/σ²)² + 1
mean_, sig_ = 0.7, 1.8
xx = torch.linspace(-3, 3, 13, dtype=torch.float64)[:, None]
torch.testing.assert_close(stein_kernel(IMQ(), xx, xx, -(xx - mean_) / sig_ ** 2, -(xx - mean_) / sig_ ** 2)[:, None],
                           ((xx - mean_) / sig_ ** 2) ** 2 + 1)
# Exercise 2: A_p cos = Σ_l (-x_l cos x_l - sin x_l); E_q = -d μ e^{-1/2} cos μ, first zero at μ = π/2 (not π)
def answer_cos(mu, d): return -d * mu * math.exp(-0.5) * math.cos(mu)
for mu_, d_ in ((1.0, 2), (2.5, 3), (math.pi / 2, 3), (math.pi, 2)):
    xq_ = torch.randn(400_000, d_, generator=torch.Generator().manual_seed(9), dtype=torch.float64) + mu_
    v = (-xq_ * torch.cos(xq_) - torch.sin(xq_)).sum(1)
    assert abs(v.mean().item() - answer_cos(mu_, d_)) < 4 * v.std().item() / 400_000 ** 0.5
assert abs(answer_cos(math.pi / 2, 3)) < 1e-12 and abs(answer_cos(math.pi, 2)) > 1
# Exercise 3: the conditional U-statistic has mean zero for u ~ Uniform(-2, 2) too
r3, c3 = np.random.default_rng(4), []
for _ in range(30):
    v3 = r3.uniform(-2, 2, (200, 1))
    w3 = np.sin(2 * v3) + 0.3 * r3.normal(size=(200, 1))
    c3.append(u_stat(conditional_stein_kernel_matrix(np.hstack([v3, w3]), -(w3 - np.sin(2 * v3)) / 0.09, [1])))
assert abs(np.mean(c3)) < 3 * np.std(c3, ddof=1) / 30 ** 0.5 + 1e-3

# %% [markdown]
# ## Appendix: the fast build
#
# The main text builds the Stein kernel matrix with `_plain_block`: three products and the boxed formula, out of place.
# This appendix is the engineering that makes the same numbers cheap, for IMQ and RBF: the rearranged torch passes, the
# fused compiled pass (numba), threads, reusable buffers, and the checks that tie each of them to the plain block, to
# the double loop and to the textbook formula.
#
# ### Constants folded into the products, a few in-place passes
#
# The plain block writes five $n\times m$ temporaries and makes about a dozen elementwise passes; at $n=10{,}000$ each pass moves
# 800 MB. Two rearrangements remove most of that traffic:
#
# * **Fold the affine parts into the products.** Append columns so that one product returns the affine combination
#   directly: $[x_i,\ \lVert x_i\rVert^2,\ 1]\cdot[-2y_j/\ell^2,\ 1/\ell^2,\ \lVert y_j\rVert^2/\ell^2+c^2]$ is
#   $\omega_{ij}=c^2+\tau_{ij}$ (IMQ), and
#   $[x_i,\ s_i,\ -s_i^\top x_i,\ 1]\cdot\gamma_1[s_j,\ y_j,\ 1,\ -s_j^\top y_j+\gamma_2/\gamma_1]$ is
#   $\gamma_1(s_j-s_i)^\top u+\gamma_2$.
# * **Rewrite the combine for few passes.** With $\omega=c^2+\tau$ (so $k=\omega^\beta$) and $\tau/\omega=1-c^2/\omega$,
#   the IMQ line of the boxed formula is
#
# $$\begin{gathered}k_0=\omega^{\beta-1}\Big[\omega\,s_x^\top s_y+\gamma_1(s_y-s_x)^\top u+\gamma_2+\frac{\gamma_3}{\omega}\Big],\\
# \gamma_1=\frac{2\beta}{\ell^2},\quad \gamma_2=-\frac{2\beta d+4\beta(\beta-1)}{\ell^2},\quad \gamma_3=\frac{4\beta(\beta-1)c^2}{\ell^2},\end{gathered}$$
#
#   which for $\beta=-\tfrac12$ is six cheap passes: bracket $\leftarrow$ ss$\cdot \omega$ $+$ lin, $1/\omega$, bracket
#   $+=\gamma_3/\omega$, $\omega^{-3/2}=\sqrt{1/\omega}\cdot(1/\omega)$, out $=\omega^{-3/2}\cdot$bracket (measured:
#   `rsqrt` and `addcmul` are slower in float64 than these). RBF: one product gives $\eta=-\tau/2$, another
#   $s_x^\top s_y-(s_y-s_x)^\top u/\ell^2+d/\ell^2$, and $k_0=e^{\eta}\,[\,\cdot+2\eta/\ell^2]$ is three passes.
#
# Rows go in blocks of `block_bytes` (the temporaries stay in cache), each written straight into its rows of the output — no
# block copy — and the output can be a caller's buffer (`out=`), so that repeated builds do not pay the page faults of a fresh
# $n\times m$ allocation. Row sums are taken per block while it is in cache (KSD thinning needs them). Any non-finite entry
# (overflow) is an error, not a silent NaN (as in the plain build).

# %% [markdown]
# ### Fused: one compiled pass per tile
#
# The products above have an inner dimension of only $d$ (20 in the benchmark), so
# each of them is bound by *writing* its $n\times m$ result, and the build writes three such blocks before combining them.
# When `numba` is installed (a dependency of the package; wheels exist for the usual platforms), the CPU build instead
# forms the three sums of the boxed formula for each entry while the data for it is in cache, combines them and writes
# $k_0$ once:
#
# $$\begin{gathered}\lVert x_i-y_j\rVert^2=\sum_l u_l^2,\qquad s_i^\top s_j=\sum_l s_{il}s_{jl},\\ (s_j-s_i)^\top u=\sum_l (s_{jl}-s_{il})\,u_l,\qquad u=x_i-y_j .\end{gathered}$$
#
# The columns go in *panels* of $W$ points (the points and scores of a panel transposed into one small contiguous block,
# so that the loop over the panel's columns is one vector loop); for each row $i$ the loop over coordinates $l$ keeps
# the three running sums of the panel in L1 cache, four coordinates per pass. Then the combine (the IMQ bracket of the
# fast build above, or the RBF line) writes the panel's entries of row $i$ and adds them to the row sum in float64. The
# squared distance is summed from the differences $u=x_i-y_j$, so it has no cancellation at all, even before centring.
# RBF needs $e^{\eta}$ for every entry; a library `exp` is a scalar call per entry, so the pass uses its own:
# $e^\eta=2^\nu\,\mathrm{poly}(\delta)$ with $\nu=\mathrm{round}(\eta/\ln2)$, $\delta=\eta-\nu\ln2$ and $\mathrm{poly}$
# the Taylor polynomial (degree 13 in float64, 7 in float32; checked below against `numpy.exp` to about one ulp).
# Without numba (or with `KSRL_NUMBA=0`, or on a GPU) the three products and the torch passes above run instead. Both
# are checked against the plain block below.

# %%
#| export
# Every constant reaches the loops as an argument of the arrays' type (`one` = 1 as a float32 for float32 arrays):
# a literal such as 1.0 is a float64 in numba and would promote every float32 operation to float64.
try:
    import numba
    from numba.core import types as _nbtypes
    from numba.core.extending import intrinsic as _intrinsic, overload as _overload
    from llvmlite import ir as _llvm_ir
    HAVE_NUMBA = True
except ImportError:                                        # numba missing: the torch passes do the same work
    HAVE_NUMBA = False
_NP_FLOAT = {torch.float64: np.float64, torch.float32: np.float32}
USE_NUMBA = HAVE_NUMBA and os.environ.get("KSRL_NUMBA", "1") != "0"
_PANEL = {torch.float64: 256, torch.float32: 512}          # columns per panel: 2·d·W values stay in L1/L2 cache
_TILE_ROWS = 32                                            # rows per tile: each panel is read once per tile

@contextlib.contextmanager
def _numba_switch(on: bool):
    """Within the block the compiled loops are used if `on` (and numba is installed),
    else the torch passes; restored after."""
    global USE_NUMBA
    old, USE_NUMBA = USE_NUMBA, bool(on) and HAVE_NUMBA
    try: yield
    finally: USE_NUMBA = old


# %%
#| export
if HAVE_NUMBA:
    _JIT = dict(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})   # contract: a*b+c may be one FMA

    @_intrinsic
    def _f64_from_bits(typingctx, i):
        "The float64 whose IEEE-754 bits are the int64 `i` (an LLVM bitcast: free, and it vectorises)."
        return (_nbtypes.float64(_nbtypes.int64),
                lambda context, builder, sig, args: builder.bitcast(args[0], _llvm_ir.DoubleType()))

    @_intrinsic
    def _f32_from_bits(typingctx, i):
        "The float32 whose IEEE-754 bits are the int32 `i`."
        return (_nbtypes.float32(_nbtypes.int32),
                lambda context, builder, sig, args: builder.bitcast(args[0], _llvm_ir.FloatType()))

    @numba.njit(inline="always", **_JIT)
    def _exp64(eta):
        """exp(eta), eta <= 0, in float64 (0 below -745.5, NaN taken as -745.5):
        2^nu poly(delta), |delta| <= ln2/2; vectorises."""
        etac = eta if eta > -745.5 else -745.5
        nuf = np.floor(etac * 1.4426950408889634 + 0.5)         # np.floor stays a float (math.floor gives an int)
        delta = (etac - nuf * 0.6931471803691238) - nuf * 1.9082149292705877e-10     # ln 2 in two parts: delta is exact
        p = 1.6059043836821613e-10                          # Horner: 1/13!, 1/12!, ..., 1/1!, 1/0!
        p = p * delta + 2.08767569878681e-09
        p = p * delta + 2.505210838544172e-08
        p = p * delta + 2.755731922398589e-07
        p = p * delta + 2.7557319223985893e-06
        p = p * delta + 2.48015873015873e-05
        p = p * delta + 0.0001984126984126984
        p = p * delta + 0.001388888888888889
        p = p * delta + 0.008333333333333333
        p = p * delta + 0.041666666666666664
        p = p * delta + 0.16666666666666666
        p = p * delta + 0.5
        p = p * delta + 1.0
        p = p * delta + 1.0
        nu = np.int64(np.int32(nuf))                         # via int32: AVX2 converts doubles to int32 in vectors only
        nu1 = nu >> 1                                        # 2^nu = 2^nu1 · 2^(nu-nu1): both normal down to nu = -1076
        return p * _f64_from_bits((nu1 + 1023) << 52) * _f64_from_bits((nu - nu1 + 1023) << 52)

    @numba.njit(inline="always", **_JIT)
    def _exp32(eta):
        "exp(eta) for eta <= 0 in float32 (0 below -104): 2^nu poly(delta), degree 7."
        lo = np.float32(-104.0)
        etac = eta if eta > lo else lo
        nuf = np.floor(etac * np.float32(1.442695) + np.float32(0.5))
        delta = (etac - nuf * np.float32(0.693359375)) + nuf * np.float32(2.12194440e-4)
        p = np.float32(1.9875691e-4)
        p = p * delta + np.float32(1.3981999e-3)
        p = p * delta + np.float32(8.3334519e-3)
        p = p * delta + np.float32(4.1665795e-2)
        p = p * delta + np.float32(1.6666665e-1)
        p = p * delta + np.float32(5.0000001e-1)
        p = p * delta + np.float32(1.0)
        p = p * delta + np.float32(1.0)
        nu = np.int32(nuf)
        nu1 = nu >> np.int32(1)
        e23 = np.int32(23)
        return p * _f32_from_bits((nu1 + np.int32(127)) << e23) * _f32_from_bits((nu - nu1 + np.int32(127)) << e23)

    def _vexp(eta): return math.exp(eta)                   # typed below: _exp64 or _exp32 by the argument's type

    @_overload(_vexp, jit_options=dict(inline="always", **_JIT))
    def _vexp_typed(eta):
        if isinstance(eta, _nbtypes.Float) and eta.bitwidth == 32: return lambda eta: _exp32(eta)
        return lambda eta: _exp64(eta)

    @numba.njit(**_JIT)
    def _panel_sums(X, S, P, i, Q, A, B):
        """For row i against one panel P (d, 2, W) of transposed points (P[:, 0]) and
        scores (P[:, 1]): Q = |u|², A = s_i.s_j, B = (s_j - s_i).u, u = x_i - y_j."""
        d, W = X.shape[1], P.shape[2]
        for j in range(W):
            Q[j] = 0
            A[j] = 0
            B[j] = 0
        t = 0
        while t + 3 < d:                                   # four coordinates per pass over the sums
            xa, xb, xc, xd = X[i, t], X[i, t + 1], X[i, t + 2], X[i, t + 3]
            sa, sb, sc, sd = S[i, t], S[i, t + 1], S[i, t + 2], S[i, t + 3]
            for j in range(W):
                ua, ub, uc, ud = xa - P[t, 0, j], xb - P[t + 1, 0, j], xc - P[t + 2, 0, j], xd - P[t + 3, 0, j]
                za, zb, zc, zd = P[t, 1, j], P[t + 1, 1, j], P[t + 2, 1, j], P[t + 3, 1, j]
                q = Q[j] + ua * ua                         # chains of fused multiply-adds
                q += ub * ub
                q += uc * uc
                Q[j] = q + ud * ud
                a = A[j] + sa * za
                a += sb * zb
                a += sc * zc
                A[j] = a + sd * zd
                b = B[j] + (za - sa) * ua
                b += (zb - sb) * ub
                b += (zc - sc) * uc
                B[j] = b + (zd - sd) * ud
            t += 4
        while t < d:
            xa, sa = X[i, t], S[i, t]
            for j in range(W):
                ua, za = xa - P[t, 0, j], P[t, 1, j]
                Q[j] += ua * ua
                A[j] += sa * za
                B[j] += (za - sa) * ua
            t += 1

    @numba.njit(**_JIT)
    def _panel_sums2(X, S, P, i, Q, A, B, Q2, A2, B2):
        """`_panel_sums` for rows i and i+1 at once (into Q, A, B and Q2, A2, B2):
        each load of the panel serves two rows."""
        d, W = X.shape[1], P.shape[2]
        for j in range(W):
            Q[j] = 0
            A[j] = 0
            B[j] = 0
            Q2[j] = 0
            A2[j] = 0
            B2[j] = 0
        t = 0
        while t + 1 < d:                                   # two coordinates per pass
            xa, xb, sa, sb = X[i, t], X[i, t + 1], S[i, t], S[i, t + 1]
            ya, yb, ta, tb = X[i + 1, t], X[i + 1, t + 1], S[i + 1, t], S[i + 1, t + 1]
            for j in range(W):
                pa, pb, za, zb = P[t, 0, j], P[t + 1, 0, j], P[t, 1, j], P[t + 1, 1, j]
                ua, ub = xa - pa, xb - pb
                va, vb = ya - pa, yb - pb
                Q[j] = Q[j] + ua * ua + ub * ub
                A[j] = A[j] + sa * za + sb * zb
                B[j] = B[j] + (za - sa) * ua + (zb - sb) * ub
                Q2[j] = Q2[j] + va * va + vb * vb
                A2[j] = A2[j] + ta * za + tb * zb
                B2[j] = B2[j] + (za - ta) * va + (zb - tb) * vb
            t += 2
        if t < d:
            xa, sa, ya, ta = X[i, t], S[i, t], X[i + 1, t], S[i + 1, t]
            for j in range(W):
                pa, za = P[t, 0, j], P[t, 1, j]
                ua, va = xa - pa, ya - pa
                Q[j] += ua * ua
                A[j] += sa * za
                B[j] += (za - sa) * ua
                Q2[j] += va * va
                A2[j] += ta * za
                B2[j] += (za - ta) * va

    @numba.njit(nogil=True, error_model="numpy", fastmath=True)
    def _sum64(R, w):
        "Σ R[:w] in float64 (reassociated, so it vectorises; the order is fixed by w, so the result is reproducible)."
        acc = 0.0
        for j in range(w): acc += R[j]
        return acc

    @numba.njit(**_JIT)
    def _imq_combine(Q, A, B, o, R, w, write, c2, inv_ell2, g1, g2, g3, beta, one, root):
        "R[:w] (and o[:w] if `write`) <- ω^(β-1) [ω A + γ1 B + γ2 + γ3/ω], ω = c² + Q/ℓ² (the fast build's bracket)."
        # β = -1/2: ω^(-3/2) = sqrt(1/ω)/ω; one loop a case: each vectorises
        if root:
            for j in range(w):
                omega = c2 + Q[j] * inv_ell2
                inv = one / omega
                R[j] = math.sqrt(inv) * inv * (A[j] * omega + g1 * B[j] + g2 + g3 * inv)
        else:
            for j in range(w):
                omega = c2 + Q[j] * inv_ell2
                R[j] = omega ** (beta - one) * (A[j] * omega + g1 * B[j] + g2 + g3 / omega)
        if write:
            for j in range(w): o[j] = R[j]

    @numba.njit(**_JIT)
    def _rbf_combine(Q, A, B, o, R, w, write, inv_ell2, dl, half):
        "R[:w] (and o[:w] if `write`) <- e^η [A - B/ℓ² + d/ℓ² + 2η/ℓ²], η = -Q/(2ℓ²)."
        for j in range(w):
            eta = -(Q[j] * inv_ell2) * half
            R[j] = _vexp(eta) * (A[j] - B[j] * inv_ell2 + dl + (eta + eta) * inv_ell2)
        if write:
            for j in range(w): o[j] = R[j]

    @numba.njit(**_JIT)
    def _finish(Q, A, B, o, R, w, imq, consts, mode):
        """Combine the sums of one row's panel into o[:w] (mode 0), and
        return the float64 sum of its entries; modes 1-3: see `_tiles`."""
        if mode == 1: return Q[0] + A[0] + B[0]             # only the sums: keep them alive
        if mode == 3:
            for j in range(w): o[j] = R[j]
        elif imq: _imq_combine(Q, A, B, o, R, w, mode == 0, *consts)
        else: _rbf_combine(Q, A, B, o, R, w, mode == 0, consts[0], consts[1], consts[2])
        return _sum64(R, w)

    @numba.njit(**_JIT)
    def _tiles(X, S, PAN, out, rs, i0, i1, imq, consts, mode):
        """Rows i0:i1 of the Stein kernel matrix into out[i - i0] and their float64 sums into rs[i - i0] (added);
        `consts`: (c², 1/ℓ², γ1, γ2, γ3, β, 1, β == -1/2) for IMQ, (1/ℓ², d/ℓ², 1/2, 0, 0, 0, 1, False) for RBF
        (one tuple type). `mode` (the benchmark's split): 0 the build; 1 only the sums; 2 only the combine
        (no sums, no writes); 3 only the writes."""
        W, m = PAN.shape[3], out.shape[1]
        Q, A, B = np.ones(W, X.dtype), np.ones(W, X.dtype), np.ones(W, X.dtype)
        Q2, A2, B2 = np.ones(W, X.dtype), np.ones(W, X.dtype), np.ones(W, X.dtype)
        R = np.zeros(W, X.dtype)
        for r0 in range(i0, i1, _TILE_ROWS):               # tiles of rows: their pages of `out` stay in the TLB
            r1 = min(r0 + _TILE_ROWS, i1)
            for p in range(PAN.shape[0]):
                j0 = p * W
                w = min(m, j0 + W) - j0
                for i in range(r0, r1, 2):                 # two rows at a time, the last one alone if the count is odd
                    pair = i + 1 < r1
                    if mode == 0 or mode == 1:
                        if pair: _panel_sums2(X, S, PAN[p], i, Q, A, B, Q2, A2, B2)
                        else: _panel_sums(X, S, PAN[p], i, Q, A, B)
                    rs[i - i0] += _finish(Q, A, B, out[i - i0, j0:j0 + w], R, w, imq, consts, mode)
                    if pair: rs[i + 1 - i0] += _finish(Q2, A2, B2, out[i + 1 - i0, j0:j0 + w], R, w, imq, consts, mode)


# %%
#| export
class _Factors:
    "The product factors of one point set for the fast build: left (rows) or right (columns, transposed, contiguous)."
    def __init__(self, kernel, x, s, right: bool):
        one = torch.ones(len(x), 1, dtype=x.dtype, device=x.device)
        nx, sx = (x * x).sum(1, keepdim=True), (s * x).sum(1, keepdim=True)
        ell2, d = kernel.lengthscale ** 2, x.shape[1]
        self.kind = "imq" if type(kernel) is IMQ else "rbf"
        if not right:
            self.q = torch.cat([x, nx, one], 1)
            self.lin = torch.cat([x, s, -sx, one], 1) if self.kind == "imq" else torch.cat([s, x, s, sx, one], 1)
            self.s = s
            return
        if self.kind == "imq":
            be, c2 = kernel.beta, kernel.c ** 2
            g1, g2 = 2 * be / ell2, -(2 * be * d + 4 * be * (be - 1)) / ell2
            self.q = torch.cat([-2 * x / ell2, one / ell2, nx / ell2 + c2], 1).T.contiguous()
            self.lin = torch.cat([g1 * s, g1 * x, g1 * one, -g1 * sx + g2], 1).T.contiguous()
            self.s = s.T.contiguous()
        else:
            self.q = torch.cat([x / ell2, -0.5 * one / ell2, -0.5 * nx / ell2], 1).T.contiguous()
            self.lin = torch.cat([s, -s / ell2, -x / ell2, one / ell2, sx / ell2 + d / ell2], 1).T.contiguous()

def _fast_block(kernel, L, R, i, j, B, T1, T2):
    "k0 of left rows i:j against all right columns, written into B (rows j-i); T1, T2 scratch of B's shape."
    if L.kind == "imq":
        torch.mm(L.q[i:j], R.q, out=B)                    # ω = c² + τ
        torch.mm(L.lin[i:j], R.lin, out=T1)               # γ1 (s_y - s_x).u + γ2
        torch.mm(L.s[i:j], R.s, out=T2)                   # s_x . s_y
        g3 = 4 * kernel.beta * (kernel.beta - 1) * kernel.c ** 2 / kernel.lengthscale ** 2
        T2.mul_(B).add_(T1)                               # bracket without γ3/ω (mul_ + add_ beat addcmul here)
        torch.reciprocal(B, out=T1)                       # 1/ω
        T2.add_(T1, alpha=g3)                             # the bracket
        if kernel.beta == -0.5: torch.sqrt(T1, out=B).mul_(T1)   # ω^(-3/2) = sqrt(1/ω)/ω (cheaper than rsqrt, float64)
        else: B.pow_(kernel.beta - 1)
        B.mul_(T2)
    else:
        torch.mm(L.q[i:j], R.q, out=B)                    # η = -τ/2
        torch.mm(L.lin[i:j], R.lin, out=T1)               # s_x.s_y - (s_y - s_x).u/ℓ² + d/ℓ²
        T1.add_(B, alpha=2 / kernel.lengthscale ** 2)     # ... - τ/ℓ²
        B.exp_().mul_(T1)
    return B


# %%
#| export
def _fused_ok(*ts) -> bool:
    "Whether the fused compiled build applies: numba on, CPU float64/float32 tensors, no gradient wanted."
    return USE_NUMBA and all(t.device.type == "cpu" and t.dtype in _NP_FLOAT for t in ts) and not _needs_grad(*ts)

def _panels(y, sy, width=None):
    """The panels of the fused build: (ceil(m/W), d, 2, W) with [p, :, 0]
    = y[pW:(p+1)W].T and [p, :, 1] the scores, zero-padded."""
    m, d = y.shape
    W = width or _PANEL[y.dtype]
    P = -(-m // W)
    pad = torch.zeros(P * W, 2, d, dtype=y.dtype)
    pad[:m, 0], pad[:m, 1] = y, sy
    return pad.view(P, W, 2, d).permute(0, 3, 2, 1).contiguous().numpy()

def _tile_args(kernel, d: int, dt):
    "(is IMQ, the constants tuple) that `_tiles` takes for this kernel in dimension d, typed as numpy `dt`."
    ell2 = float(kernel.lengthscale) ** 2
    if type(kernel) is IMQ:
        be, c2 = float(kernel.beta), float(kernel.c) ** 2
        g1, g2, g3 = 2 * be / ell2, -(2 * be * d + 4 * be * (be - 1)) / ell2, 4 * be * (be - 1) * c2 / ell2
        return True, tuple(dt(v) for v in (c2, 1 / ell2, g1, g2, g3, be, 1.0)) + (be == -0.5,)
    return False, tuple(dt(v) for v in (1 / ell2, d / ell2, 0.5, 0, 0, 0, 1.0)) + (False,)

def _fused_rows(kernel, X, S, pan, out, rs, i0, i1, mode=0):
    "Rows i0:i1 of k0 into out (numpy, row i at out[i - i0]) and their sums added into rs (float64): one compiled pass."
    imq, consts = _tile_args(kernel, X.shape[1], X.dtype.type)   # np.float64 or np.float32: the constants' type
    _tiles(X, S, pan, out, rs, i0, i1, imq, consts, mode)

def _fused_matrix(kernel, xc, s, yc, sy, out, threads=1, mode=0):
    """k0 of all rows of (xc, s) against (yc, sy), centred, into
    `out` (torch); float64 row sums. `threads` split the rows."""
    X, S, O = xc.contiguous().numpy(), s.contiguous().numpy(), out.numpy()
    pan = _panels(yc, sy)
    rs = np.zeros(len(X))
    if threads <= 1 or len(X) < 2 * 64:
        _fused_rows(kernel, X, S, pan, O, rs, 0, len(X), mode)
    else:                                                  # the loops release the GIL: threads take 64-row tiles
        starts = range(0, len(X), 64)
        def tile(i): _fused_rows(kernel, X, S, pan, O[i:i + 64], rs[i:i + 64], i, min(i + 64, len(X)), mode)
        with concurrent.futures.ThreadPoolExecutor(threads) as pool: list(pool.map(tile, starts))
    return torch.from_numpy(rs)


# %% [markdown]
# ### Threads
#
# Small operations that fan out over two threads wait for each other whenever another process holds a core — on a shared
# 2-core machine a 2-thread build measured 5–10× *slower* than a 1-thread one. The public build (main text) therefore
# runs on `THREADS` torch threads (1 unless the environment variable `KSRL_THREADS` says otherwise), restoring the
# caller's setting afterwards; with more than one, the fused pass hands tiles of 64 rows to that many threads (its loops
# release Python's lock), so a thread that is held up delays only its own tiles. `python -m ksrl.bench core` measures
# both beside busy processes.

# %% [markdown]
# The fast build is registered for the two kernels it knows; any other `RadialKernel` (a subclass, say) keeps the plain
# block:

# %%
#| export
_FAST_KERNELS = (IMQ, RBF)

# %% [markdown]
# ### Check: the fast build = the double loop
#
# The public build's check of the main text, run again now that it takes the fast path:

# %%
assert _FAST_KERNELS == (IMQ, RBF)
check_matrix()

# %% [markdown]
# ### Check: fast = plain
#
# The fast build against the plain block on fresh random problems — both kernels, $\beta=-\tfrac12$ and the general power,
# rectangular blocks, one-row blocks, float32 against float64; and a kernel the fast build does not serve (a subclass of
# `IMQ`) takes the plain block and gets the same matrix:

# %%
gf = np.random.default_rng(5)
for kern in (IMQ(), IMQ(c=0.7, beta=-0.4, lengthscale=1.7), IMQ(beta=-0.9, lengthscale=0.3), RBF(), RBF(lengthscale=2.5)):
    for n, m, d in ((40, 30, 4), (7, 50, 1), (33, 33, 9)):
        X, S, Y, SY = (torch.from_numpy(gf.normal(size=(k, d)) * 1.3) for k in (n, n, m, m))
        ref = plain_matrix(kern, X, S, Y, SY)
        torch.testing.assert_close(stein_kernel_matrix(X, S, kern, Y, SY), ref, rtol=1e-11, atol=1e-12)
        torch.testing.assert_close(stein_kernel_matrix(X, S, kern, Y, SY, block_bytes=1), ref, rtol=1e-11, atol=1e-12)
        K32 = stein_kernel_matrix(X, S, kern, Y, SY, dtype=torch.float32)
        assert K32.dtype == torch.float32 and (K32.double() - ref).abs().max() < 1e-4 * ref.abs().max()


@dataclass(frozen=True)
class PlainIMQ(IMQ):
    "An IMQ kernel that the fast build does not serve (`type(k) not in _FAST_KERNELS`): the plain block."

x_sub = gf.normal(size=(30, 3))
for kern in (IMQ(), IMQ(c=0.7, beta=-0.4, lengthscale=1.7)):
    plain_kern = PlainIMQ(c=kern.c, beta=kern.beta, lengthscale=kern.lengthscale)
    np.testing.assert_allclose(stein_kernel_matrix(x_sub, -x_sub, plain_kern), stein_kernel_matrix(x_sub, -x_sub, kern),
                               rtol=1e-11, atol=1e-12)


# %% [markdown]
# **The fused pass against the textbook formula.** The same kind of check for the compiled pass, against the boxed formula
# evaluated pair by pair with broadcasting (`stein_kernel`: differences, no products, no rearrangement), with the compiled
# pass on and off (`_numba_switch`, as `KSRL_NUMBA=0` does): every kernel setting, float64 and float32 (float32 against the
# formula evaluated in float64 on the same float32 inputs), column counts below, at and above a panel's width and
# dimensions that are not a multiple of four (the remainder loop), and the float64 row sums the pass returns:

# %%
def textbook(kern, x, s, y, sy):
    "The boxed formula for every pair, by broadcasting, in float64."
    x, s, y, sy = (t.double() for t in (x, s, y, sy))
    return stein_kernel(kern, x[:, None], y[None], s[:, None], sy[None])

gf2 = np.random.default_rng(15)
settings = [IMQ(), IMQ(c=0.7, beta=-0.4, lengthscale=1.7), IMQ(c=2.0, beta=-0.9, lengthscale=0.3), IMQ(beta=-0.5, lengthscale=3.0),
            RBF(), RBF(lengthscale=0.4), RBF(lengthscale=2.5)]
worst = {}
for kern in settings:
    for n, m, d in ((5, 3, 1), (9, 256, 3), (17, 513, 6), (6, 1100, 23)):
        X, S, Y, SY = (torch.from_numpy(gf2.normal(size=(k, d)) * 1.3 + 0.5) for k in (n, n, m, m))
        for dt in (torch.float64, torch.float32):
            Xd, Sd, Yd, SYd = (t.to(dt) for t in (X, S, Y, SY))
            ref = textbook(kern, Xd, Sd, Yd, SYd)
            for on in (True, False):
                with _numba_switch(on):
                    K, rs = _stein_matrix(Xd, Sd, kern, Yd, SYd, dtype=dt, row_sums=True)
                    blocks = torch.cat([b.clone() for _, b in stein_row_blocks(kern, Xd, Sd, Yd, SYd, block_bytes=1)])
                err = float((K.double() - ref).abs().max() / ref.abs().max())
                worst[str(dt)[6:], on] = max(worst.get((str(dt)[6:], on), 0.0), err)
                tol = 1e-12 if dt == torch.float64 else 2e-5
                assert K.dtype == dt and err < tol, (kern, n, m, d, dt, on, err)
                torch.testing.assert_close(blocks, K, rtol=0, atol=tol * float(ref.abs().max()))
                torch.testing.assert_close(rs.double(), K.double().sum(1), rtol=1e-6 if dt == torch.float32 else 1e-12, atol=1e-9)
print("compiled pass (numba):", "used" if USE_NUMBA else "not available: the torch passes are used")
print("worst |K - formula| / max |formula|:", {f"{dt}, {'compiled' if on else 'torch passes'}": f"{v:.1e}" for (dt, on), v in worst.items()})

# %% [markdown]
# The pass's own `exp` against `numpy.exp`, over the whole range it meets ($\eta=-\tau/2\le0$, down to underflow), in
# units of the result's last place:

# %%
if HAVE_NUMBA:
    @numba.njit
    def _exp_all(eta, out):
        for i in range(len(eta)): out[i] = _vexp(eta[i])
        return out
    etas = -np.concatenate([np.linspace(0, 1, 1001), np.geomspace(1e-300, 800.0, 20001), [np.inf]])
    for dt, lo in ((np.float64, 1e-300), (np.float32, 1e-37)):
        eta = etas.astype(dt)
        got, ref = _exp_all(eta, np.empty_like(eta)).astype(np.float64), np.exp(eta.astype(np.float64))
        normal = ref > lo
        ulps = np.abs(got - ref)[normal] / (np.spacing(ref[normal].astype(dt)).astype(np.float64))
        print(f"{dt.__name__}: largest error {ulps.max():.2f} ulp; below the normal range {np.abs(got - ref)[~normal].max():.1e} absolute")
        assert ulps.max() < 2 and np.abs(got - ref)[~normal].max() < 2 * lo

# %% [markdown]
# **Shifts.** A common shift of the points (scores unchanged) must not change $k_0$. Measured for both kernels, with the
# compiled pass and with the torch passes, on a square matrix and on a cross block against 200 other points, at shifts up
# to $10^8$ in float64 and $10^3$ in float32, against the unshifted float64 matrix:

# %%
gs = np.random.default_rng(6)
x0 = gs.normal(size=(300, 5)); s0 = -x0
y0 = gs.normal(size=(200, 5)) * 1.5; sy0 = -y0
shift_err = {}
for kern in (IMQ(), RBF(lengthscale=1.5)):
    K_ref, C_ref = stein_kernel_matrix(x0, s0, kern), stein_kernel_matrix(x0, s0, kern, y0, sy0)
    for on in (True, False):
        for dt, shifts in ((torch.float64, (1e2, 1e4, 1e6, 1e8)), (torch.float32, (0.0, 1e1, 1e2, 1e3))):
            T = lambda a: torch.from_numpy(a).to(dt)
            for sh in shifts:
                with _numba_switch(on):
                    K_sh = stein_kernel_matrix(T(x0 + sh), T(s0), kern, dtype=dt).double().numpy()
                    C_sh = stein_kernel_matrix(T(x0 + sh), T(s0), kern, T(y0 + sh), T(sy0), dtype=dt).double().numpy()
                key = (type(kern).__name__, "compiled" if on else "torch", str(dt)[6:], sh)
                shift_err[key] = max(float(np.abs(K_sh - K_ref).max() / np.abs(K_ref).max()),
                                     float(np.abs(C_sh - C_ref).max() / np.abs(C_ref).max()))
for kern_name in ("IMQ", "RBF"):
    print(f"{kern_name}: max |K(x + shift) - K(x)| / max |K(x)|:",
          {f"{p} {dt} {sh:g}": f"{v:.0e}" for (k, p, dt, sh), v in shift_err.items() if k == kern_name})
assert all(v < 1e-8 for (k, p, dt, sh), v in shift_err.items() if dt == "float64" and sh <= 1e6)
assert all(v < 1e-3 for (k, p, dt, sh), v in shift_err.items() if dt == "float32")

# %% [markdown]
# At a shift of $10^8$ the float64 input itself carries only about $10^{-8}$ of absolute resolution per coordinate, which bounds
# what any method can recover; the remaining error is that of the input, not of the expansion (or of the compiled pass,
# which needs no centring for its distances but keeps it, so that both paths see the same inputs).

# %% [markdown]
# ### Argument checks
#
# **A reusable buffer.** A build into `out=` returns that buffer, filled (repeated builds then do not pay the page
# faults of a fresh $n\times m$ allocation); it must be a contiguous tensor of the right shape and dtype:

# %%
buf = torch.empty(300, 300, dtype=torch.float64)
assert stein_kernel_matrix(torch.from_numpy(x0), torch.from_numpy(s0), out=buf) is buf
np.testing.assert_array_equal(buf.numpy(), stein_kernel_matrix(x0, s0))
with pytest.raises(ValueError, match="`out` must be a contiguous torch tensor of shape"): stein_kernel_matrix(torch.from_numpy(x0), torch.from_numpy(s0), out=buf[:10])

# %% [markdown]
# **Bad input** is refused with an error that names the argument; inputs are never modified:

# %%
x = np.random.default_rng(0).normal(size=(5, 2)); x_copy = x.copy()
K = stein_kernel_matrix(x, -x)
np.testing.assert_array_equal(x, x_copy)
with pytest.raises(ValueError, match="`score` must have the shape"): stein_kernel_matrix(x, -x[:4])
with pytest.raises(ValueError, match="`x` must be 2-D"): stein_kernel_matrix(x[0], -x[0])
with pytest.raises(ValueError, match="`x` contains NaN"): stein_kernel_matrix(np.where(x > 1, np.nan, x), -x)
with pytest.raises(ValueError, match="n >= 1"): stein_kernel_matrix(x[:0], -x[:0])
with pytest.raises(TypeError, match="`x` must be a numpy array"): stein_kernel_matrix(x.tolist(), -x)
with pytest.raises(TypeError, match="`x` must hold real numbers"): stein_kernel_matrix(x.astype(object), -x)
with pytest.raises(TypeError, match="`score` must hold real numbers"): stein_kernel_matrix(x, -x > 0)
np.testing.assert_allclose(stein_kernel_matrix(np.int16([[1, 2], [3, 4]]), np.float32([[0.5, 1], [1, 2]]), IMQ(lengthscale=np.float32(2))),
                           stein_kernel_matrix(np.array([[1., 2], [3, 4]]), np.array([[0.5, 1], [1, 2]]), IMQ(lengthscale=2.0)))
with pytest.raises(ValueError, match="`lengthscale`"): IMQ(lengthscale=0.0)
with pytest.raises(ValueError, match="`lengthscale`"): RBF(lengthscale=-1)
with pytest.raises(ValueError, match="`beta`"): IMQ(beta=0.5)
with pytest.raises(TypeError, match="`kernel`"): stein_kernel_matrix(x, -x, kernel="imq")
with pytest.raises(TypeError, match="`dtype` must be a floating"): stein_kernel_matrix(x, -x, dtype=torch.int64)
with pytest.raises(ValueError, match="`device` 'cuda' is not available") if not torch.cuda.is_available() else contextlib.nullcontext():
    stein_kernel_matrix(x, -x, device="cuda")
with pytest.raises(ValueError, match="`c`"): IMQ(c=1e200)
with pytest.raises(ValueError, match="`beta`"): IMQ(beta=-1e200)
for on in (True, False):                                   # overflow is an error, never NaN: compiled pass and torch passes
    for kern in (IMQ(), IMQ(beta=-0.3), RBF()):
        with _numba_switch(on):
            with pytest.raises(ValueError, match="overflowed"): stein_kernel_matrix(x * 1e160, -x * 1e160, kern)
            with pytest.raises(ValueError, match="overflowed"): stein_kernel_matrix(x * 1e20, -x * 1e20, kern, dtype=torch.float32)
            with pytest.raises(ValueError, match="overflowed"): stein_kernel_matrix(x, -x * 1e300, kern, x * 1e160, -x)
# numpy layouts numpy users have: reversed views, big-endian, longdouble (computed in float64)
np.testing.assert_allclose(stein_kernel_matrix(x[::-1], -x[::-1]), K[::-1, ::-1], rtol=1e-12)
np.testing.assert_allclose(stein_kernel_matrix(x.astype(">f8"), (-x).astype(">f8")), K, rtol=1e-12)
np.testing.assert_allclose(stein_kernel_matrix(x.astype(np.longdouble), (-x).astype(np.longdouble)), K, rtol=1e-12)
