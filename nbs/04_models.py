# %% [markdown]
# # Models
#
# > The dynamics (and reward) model of MPC-PSRL and KSRL: a network whose last hidden layer gives features $z(s,a)$, and a conjugate Bayesian linear regression on those features whose posterior is sampled once per episode.

# %%
#| default_exp models

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import dataclasses, math, numbers
from dataclasses import dataclass
import numpy as np
import torch
from torch import nn

# %%
import time
import matplotlib.pyplot as plt
import pytest
torch.set_num_threads(1)  # small ops on a loaded 2-core machine collapse with 2 threads (03_envs, 05_planning)
from ksrl.envs import ENVS, make_env


# %% [markdown]
# ## What the model is
#
# MPC-PSRL (Fan & Ming 2021), and KSRL after it, model the transition $s\to s'$ under action $a$ as
#
# $$s' = s + \beta^\top z(s,a) + \varepsilon,\qquad \varepsilon\sim N(0,\operatorname{diag}\sigma^2),$$
#
# where $z(s,a)\in\mathbb R^{p}$ is the last hidden layer of a network trained by ordinary regression on
# $(s,a)\mapsto\Delta s = s'-s$, and $\beta\in\mathbb R^{p\times d_s}$ gets a Gaussian prior, so that its posterior
# given the dictionary is Gaussian in closed form (one independent regression per output dimension). At the start of
# each episode one $\beta$ is drawn from the posterior — Thompson sampling — and the planner acts optimally for the
# model it defines. The network is the *feature map*; the posterior lives on the last layer only. That is what makes
# the method cheap, and what makes the KSRL question concrete: the posterior is the BLR's, and its cost grows with the
# number of transitions it is conditioned on.
#
# This notebook builds, in order: the conjugate BLR (checked against the closed form, against least squares, against
# its own samples), the network (normalised inputs and outputs, minibatch Adam), the two together as `NeuralBLR`,
# and `NeuralBLR` as a dynamics model and as a learned reward model; shows what the BLR draws with fewer points than
# features; then measures the one-step and 30-step prediction
# error of the dynamics model on held-out transitions of each of the four environments.

# %% [markdown]
# ## Bayesian linear regression
#
# One output $y\in\mathbb R$ at a time. With features $Z\in\mathbb R^{n\times p}$, targets $y\in\mathbb R^n$, prior
# $\beta\sim N(0,\tau^2 I)$ and noise $y_i = z_i^\top\beta + \varepsilon_i$, $\varepsilon_i\sim N(0,\sigma^2)$, Bayes' rule
# multiplies two Gaussians in $\beta$, so the posterior is Gaussian with
#
# $$\Sigma = \Big(\tfrac{1}{\sigma^2}Z^\top Z + \tfrac{1}{\tau^2}I\Big)^{-1},\qquad \mu = \tfrac{1}{\sigma^2}\,\Sigma Z^\top y,$$
#
# and the predictive distribution of a new output at features $z$ is $N\big(z^\top\mu,\ \sigma^2 + z^\top\Sigma z\big)$: the
# noise plus the *epistemic* part $z^\top\Sigma z$, which is what shrinks with data and what Thompson sampling explores
# with. As $\tau^2\to\infty$, $\mu\to(Z^\top Z)^{-1}Z^\top y$, least squares.
#
# **Many outputs, one eigendecomposition.** Every output dimension $j$ shares $Z$ and differs only in $\sigma_j^2$. With
# $Z^\top Z = V\Lambda V^\top$ (computed once),
# $\Sigma_j = V\,\operatorname{diag}\big(1/(\lambda_i/\sigma_j^2+1/\tau^2)\big)V^\top$ and
# $\mu_j = V\operatorname{diag}\big(1/(\lambda_i+\sigma_j^2/\tau^2)\big)V^\top Z^\top y_j$: $O(np^2 + p^3)$ once, then $O(p^2)$ per output,
# and a posterior sample is $\mu_j + V\operatorname{diag}(\sqrt{c_{ij}})\,\xi$, $\xi\sim N(0,I)$.
#
# **The noise variance.** MPC-PSRL's public run scripts fix it per task: on the reacher $\sigma^2=10^{-8}$ (prior variance
# $10^{-6}$), a posterior that sure of itself hardly explores; on cart-pole $\sigma^2=0.01^2$ on the raw $\Delta s$ — the
# environments' true noise, $N(0,0.01^2)$ per state component (the paper writes $N(0, 0.01)$; its code uses 0.01 as the
# standard deviation) — and its `predict` adds that noise to the rollouts. Here $\sigma^2$ is a hyperparameter, and `noise_var=None`
# estimates it per output from the data by the **evidence (type-II maximum likelihood) fixed point** for the noise with
# the prior held fixed (MacKay 1992; Bishop, *PRML* §3.5.2):
#
# $$\sigma^2 \leftarrow \frac{\lVert y - Z\mu\rVert^2}{n-\gamma},\qquad \gamma=\sum_i\frac{\lambda_i}{\lambda_i+\sigma^2/\tau^2},$$
#
# $\gamma$ being the effective number of parameters the data determine. It is the residual variance corrected for
# the degrees of freedom the fit used; iterated from the sample variance of $y$ it converges in a few steps. Below
# it is checked to be a stationary point of the log evidence (its derivative, by autograd, is zero there).

# %%
#| export
def _check_positive(name, v, allow_none=False):
    if v is None and allow_none: return
    ok = isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) and math.isfinite(v) and v > 0
    if not ok:
        raise ValueError(f"`{name}` must be a positive finite number{' or None' if allow_none else ''}, got {v!r}")

def _check_int(name, v, lo=1):
    if not (isinstance(v, numbers.Integral) and not isinstance(v, (bool, np.bool_)) and v >= lo):
        raise ValueError(f"`{name}` must be an integer >= {lo}, got {v!r}")

def _check_matrix(name, a, rows=None, dtype=torch.float64, device=None, cols=None):
    "`a` as a finite 2-D float tensor with at least one row (numpy accepted); clear error naming `name` otherwise."
    if isinstance(a, np.ndarray): a = torch.from_numpy(np.ascontiguousarray(a))
    if not torch.is_tensor(a):
        raise TypeError(f"`{name}` must be a numpy array or torch tensor, got {type(a).__name__}")
    if not a.is_floating_point(): raise TypeError(f"`{name}` must hold floating-point numbers, got dtype {a.dtype}")
    if a.ndim != 2: raise ValueError(f"`{name}` must be 2-D (rows, columns), got shape {tuple(a.shape)}")
    if len(a) == 0: raise ValueError(f"`{name}` must have at least one row, got shape {tuple(a.shape)}")
    if rows is not None and len(a) != rows: raise ValueError(f"`{name}` must have {rows} rows, got {len(a)}")
    if cols is not None and a.shape[1] != cols: raise ValueError(f"`{name}` must have {cols} columns, got {a.shape[1]}")
    if not torch.isfinite(a).all(): raise ValueError(f"`{name}` contains NaN or inf")
    return a.to(dtype=dtype, device=device if device is not None else a.device)

class BayesianLinearRegression:
    """Conjugate Gaussian BLR, one independent regression per output
    column, prior N(0, prior_var I); noise_var=None: evidence estimate."""
    def __init__(self, prior_var: float = 1.0, noise_var: float | None = None, min_noise_var: float = 1e-10,
                 max_iter: int = 100, tol: float = 1e-8):
        _check_positive("prior_var", prior_var)
        _check_positive("noise_var", noise_var, allow_none=True)
        _check_positive("min_noise_var", min_noise_var)
        _check_int("max_iter", max_iter)
        _check_positive("tol", tol)
        self.prior_var, self.noise_var, self.min_noise_var = prior_var, noise_var, min_noise_var
        self.max_iter, self.tol = max_iter, tol
        self.fitted, self.constant = False, None

    def fit(self, Z, Y, constant=None):
        """Posterior given features `Z` (n, p) and targets `Y` (n, m), in float64; returns self. `constant`: a bool
        mask (m,) of outputs known to be constant (zero after standardisation): their weights are pinned to exactly
        0, no posterior spread."""
        Z = _check_matrix("Z", Z)
        Y = _check_matrix("Y", Y, rows=len(Z), device=Z.device)
        n, m = Y.shape
        if constant is not None:
            constant = torch.as_tensor(constant, device=Z.device)
            if constant.dtype != torch.bool or constant.shape != (m,):
                raise ValueError(f"`constant` must be a bool mask of shape ({m},), "
                                 f"got {constant.dtype} {tuple(constant.shape)}")
            constant = constant if bool(constant.any()) else None
        self.constant = constant
        lam, V = torch.linalg.eigh(Z.T @ Z)
        lam = lam.clamp(min=0)
        B = V.T @ (Z.T @ Y)                                   # (p, m): Vᵀ Zᵀ y_j, one column per output
        tau2 = self.prior_var
        if self.noise_var is not None: s2 = torch.full((m,), float(self.noise_var), dtype=Z.dtype, device=Z.device)
        else:
            s2 = Y.var(0, unbiased=False).clamp(min=self.min_noise_var)  # start: all variance is noise
            for self.iterations in range(1, self.max_iter + 1):
                mean = V @ (B / (lam[:, None] + s2 / tau2))
                rss = ((Y - Z @ mean) ** 2).sum(0)
                gamma = (lam[:, None] / (lam[:, None] + s2 / tau2)).sum(0)
                new = (rss / (n - gamma).clamp(min=1e-12)).clamp(min=self.min_noise_var)
                done = ((new - s2).abs() <= self.tol * s2).all()
                s2 = new
                if done: break
        self.V, self.lam, self.B, self.n, self.fitted = V, lam, B, n, True
        return self.set_noise(s2)

    def set_noise(self, noise):
        "The posterior for per-output noise variances `noise` (m,) on the data last fitted; returns self."
        self._need_fit()
        s2 = torch.as_tensor(noise, dtype=self.B.dtype, device=self.B.device)
        if s2.ndim > 1 or (s2.ndim == 1 and len(s2) not in (1, self.B.shape[1])):
            raise ValueError(f"`noise` must be a number or {self.B.shape[1]} values (one per output), "
                             f"got shape {tuple(s2.shape)}")
        s2 = s2.expand(self.B.shape[1]).clone()
        if not (torch.isfinite(s2).all() and (s2 > 0).all()):
            raise ValueError(f"`noise` must be positive and finite, got {s2}")
        tau2, lam = self.prior_var, self.lam[:, None]
        self.noise = s2
        self.cdiag = 1 / (lam / s2 + 1 / tau2)                      # (p, m): eigenvalues of Σ_j in the basis V
        self.mean = self.V @ (self.B / (lam + s2 / tau2))         # (p, m): posterior means μ_j
        c = getattr(self, "constant", None)
        if c is not None:  # constant outputs: predicted exactly, no spread
            self.cdiag[:, c] = 0
            self.mean[:, c] = 0
        return self

    def _need_fit(self):
        if not self.fitted: raise RuntimeError("call `fit(Z, Y)` first")

    def cov(self) -> torch.Tensor:
        "Posterior covariances Σ_j, shape (m, p, p)."
        self._need_fit()
        return torch.einsum("ik,km,jk->mij", self.V, self.cdiag, self.V)

    def epistemic_var(self, Z) -> torch.Tensor:
        "zᵀ Σ_j z for each row of `Z` and output j, shape (n, m): the posterior's own uncertainty."
        self._need_fit()
        ZV = _check_matrix("Z", Z, device=self.V.device, cols=self.V.shape[0]) @ self.V
        return (ZV ** 2) @ self.cdiag

    def predict(self, Z):
        "Posterior predictive (mean, variance), each (n, m); the variance includes the noise."
        self._need_fit()
        Zt = _check_matrix("Z", Z, device=self.V.device)
        if Zt.shape[1] != self.V.shape[0]:
            raise ValueError(f"`Z` must have {self.V.shape[0]} columns, got {Zt.shape[1]}")
        return Zt @ self.mean, self.noise + self.epistemic_var(Zt)

    def sample(self, generator: torch.Generator | None = None, n: int | None = None) -> torch.Tensor:
        "One weight draw β ~ posterior, shape (p, m) (or `n` draws, (n, p, m)): Thompson sampling."
        self._need_fit()
        if n is not None: _check_int("n", n)
        shape = (n,) + tuple(self.mean.shape) if n is not None else tuple(self.mean.shape)
        xi = torch.randn(shape, generator=generator, dtype=self.mean.dtype, device="cpu").to(self.mean.device)
        return self.mean + self.V @ (self.cdiag.sqrt() * xi)

    def log_evidence(self, Z, Y, noise_var) -> torch.Tensor:
        "log p(Y | Z, prior_var, noise_var) per output (m,), differentiable in `noise_var` (a tensor (m,))."
        Z = _check_matrix("Z", Z)
        Y = _check_matrix("Y", Y, rows=len(Z), device=Z.device)
        noise_var = torch.as_tensor(noise_var, dtype=Z.dtype, device=Z.device)
        if not (torch.isfinite(noise_var.detach()).all() and (noise_var.detach() > 0).all()):
            raise ValueError(f"`noise_var` must be positive and finite, got {noise_var.detach().tolist()}")
        n = len(Z)
        lam, V = torch.linalg.eigh(Z.T @ Z)
        lam = lam.clamp(min=0)
        B = V.T @ (Z.T @ Y)
        tau2 = self.prior_var
        # y ~ N(0, σ² I + τ² Z Zᵀ): log det and quadratic form through the eigenvalues of ZᵀZ
        logdet = (n - len(lam)) * torch.log(noise_var) + torch.log(noise_var + tau2 * lam[:, None]).sum(0)
        quad = ((Y ** 2).sum(0) - (tau2 * B ** 2 / (noise_var + tau2 * lam[:, None])).sum(0)) / noise_var
        return -0.5 * (logdet + quad + n * math.log(2 * math.pi))

    def state_dict(self) -> dict:
        keys = ["V", "lam", "B", "noise", "cdiag", "mean", "n", "constant"] if self.fitted else []
        return dict(prior_var=self.prior_var, noise_var=self.noise_var, fitted=self.fitted,
                    **{k: getattr(self, k) for k in keys})

    def load_state_dict(self, d: dict):
        need = ({"prior_var", "noise_var", "fitted"}
                | ({"V", "lam", "B", "noise", "cdiag", "mean", "n"} if d.get("fitted") else set()))
        if not isinstance(d, dict) or need - set(d):
            raise ValueError("`d` must be a BLR state dict; "
                             f"missing {sorted(need - set(d)) if isinstance(d, dict) else need}")
        for k, v in d.items(): setattr(self, k, v)
        return self


# %% [markdown]
# ### Checks
#
# **Against the closed form.** On random data, with both variances given, the mean and covariance must equal the
# textbook formulas written with an explicit inverse, and `predict` the predictive $N(z^\top\mu,\sigma^2+z^\top\Sigma z)$:

# %%
g = np.random.default_rng(0)
n, p, m = 40, 6, 3
Z = torch.from_numpy(g.normal(size=(n, p))); Y = torch.from_numpy(g.normal(size=(n, m)))
tau2, s2 = 0.7, 0.3
blr = BayesianLinearRegression(prior_var=tau2, noise_var=s2).fit(Z, Y)
Sigma = torch.linalg.inv(Z.T @ Z / s2 + torch.eye(p, dtype=Z.dtype) / tau2)
torch.testing.assert_close(blr.mean, Sigma @ Z.T @ Y / s2, rtol=1e-10, atol=1e-12)
torch.testing.assert_close(blr.cov(), Sigma.expand(m, p, p), rtol=1e-10, atol=1e-12)
Znew = torch.from_numpy(g.normal(size=(5, p)))
mu, var = blr.predict(Znew)
torch.testing.assert_close(mu, Znew @ Sigma @ Z.T @ Y / s2)
torch.testing.assert_close(var, (s2 + ((Znew @ Sigma) * Znew).sum(1))[:, None].expand(5, m))

# %% [markdown]
# **Towards least squares.** As the prior widens, the posterior mean tends to the least-squares solution; the gap falls
# like $1/\tau^2$:

# %%
beta_ls = torch.linalg.lstsq(Z, Y).solution
gaps = [float((BayesianLinearRegression(t, s2).fit(Z, Y).mean - beta_ls).abs().max()) for t in [1e0, 1e2, 1e4, 1e6]]
print("max |mu - beta_LS| for prior_var 1, 1e2, 1e4, 1e6:", " ".join(f"{x:.1e}" for x in gaps))
assert all(b < a / 50 for a, b in zip(gaps, gaps[1:])) and gaps[-1] < 1e-6

# %% [markdown]
# **Samples.** The empirical mean and covariance of many draws from `sample` must match the posterior (Monte Carlo error
# of 20,000 draws: about $1/\sqrt{20000}\approx 0.7\%$ of the scale):

# %%
draws = blr.sample(torch.Generator().manual_seed(1), n=20_000)           # (20000, p, m)
for j in range(m):
    emp = torch.cov(draws[:, :, j].T)
    scale = blr.cov()[j].diagonal().sqrt()
    assert ((emp - blr.cov()[j]).abs() / torch.outer(scale, scale)).max() < 0.05
    assert ((draws[:, :, j].mean(0) - blr.mean[:, j]).abs() / scale).max() < 0.05
assert torch.equal(blr.sample(torch.Generator().manual_seed(3)), blr.sample(torch.Generator().manual_seed(3)))

# %% [markdown]
# **The noise estimate.** On data with a known noise level the evidence estimate recovers it, and at the estimate the
# derivative of the log evidence with respect to $\sigma^2$ is zero (checked by autograd on `log_evidence`, which is
# written independently of the fixed point, as the Gaussian marginal $y\sim N(0,\sigma^2 I+\tau^2 ZZ^\top)$; its value is also
# checked against a dense multivariate-normal log density):

# %%
n, p = 500, 8
Zb = torch.from_numpy(g.normal(size=(n, p)))
true_sd = torch.tensor([0.05, 0.3, 1.0], dtype=torch.float64)
Yb = Zb @ torch.from_numpy(g.normal(size=(p, 3))) + true_sd * torch.from_numpy(g.normal(size=(n, 3)))
est = BayesianLinearRegression(prior_var=1.0).fit(Zb, Yb)
print("true noise sd:", true_sd.tolist(), " estimated:", [round(v, 4) for v in est.noise.sqrt().tolist()],
      f"({est.iterations} iterations)")
assert ((est.noise.sqrt() / true_sd - 1).abs() < 0.1).all()
nv = est.noise.clone().requires_grad_(True)
grad, = torch.autograd.grad(est.log_evidence(Zb, Yb, nv).sum(), nv)
assert (grad.abs() * est.noise < 1e-4 * n).all(), grad            # stationary (relative to the evidence's scale)
C = 0.3 * torch.eye(n, dtype=torch.float64) + 1.0 * Zb @ Zb.T
ref = torch.distributions.MultivariateNormal(torch.zeros(n, dtype=torch.float64), C).log_prob(Yb[:, 0])
torch.testing.assert_close(est.log_evidence(Zb, Yb, torch.full((3,), 0.3, dtype=torch.float64))[0], ref)


# %% [markdown]
# **The predictive variance shrinks with data**, on a 1-D toy: $y = \sin 3x + 0.1\,\varepsilon$ with random Fourier
# features $z(x)$ (fixed, so only the BLR learns). With 5, 20 and 200 points the epistemic band narrows where data
# are and stays wide where they are not; the total predictive std never falls below the estimated noise:

# %%
def rff(x, w=torch.from_numpy(np.random.default_rng(5).normal(size=(1, 50)) * 2.0),
        b=torch.from_numpy(np.random.default_rng(6).uniform(0, 2 * np.pi, 50))):
    return torch.cos(x[:, None] * w + b) * math.sqrt(2 / 50)

xs = torch.linspace(-3, 3, 300, dtype=torch.float64)
fig, ax = plt.subplots(1, 3, figsize=(13, 3.2), sharey=True)
widths = []
for axi, nn_ in zip(ax, [5, 20, 200]):
    x = torch.from_numpy(g.uniform(-2, 1, nn_)); y = torch.sin(3 * x) + 0.1 * torch.from_numpy(g.normal(size=nn_))
    b1 = BayesianLinearRegression(prior_var=1.0).fit(rff(x), y[:, None])
    mu, var = b1.predict(rff(xs)); epi = b1.epistemic_var(rff(xs))[:, 0]
    widths.append(float(epi[(xs > -2) & (xs < 1)].mean()))
    assert (var[:, 0] >= b1.noise[0] - 1e-12).all()
    axi.fill_between(xs, mu[:, 0] - 2 * var[:, 0].sqrt(), mu[:, 0] + 2 * var[:, 0].sqrt(), alpha=0.2, label="±2 sd predictive")
    axi.fill_between(xs, mu[:, 0] - 2 * epi.sqrt(), mu[:, 0] + 2 * epi.sqrt(), alpha=0.4, label="±2 sd epistemic")
    axi.plot(xs, torch.sin(3 * xs), "k--", lw=1, label="truth"); axi.plot(x, y, ".", ms=4)
    axi.set(title=f"n = {nn_}, noise sd est. {b1.noise.sqrt().item():.2f}", xlabel="x", ylim=(-3, 3))
ax[0].legend(fontsize=7, loc="lower left"); fig.tight_layout()
print("mean epistemic variance inside the data range:", " ".join(f"{w:.4f}" for w in widths))
assert widths[0] > widths[1] > widths[2]

# %%
for bad, match in [(dict(prior_var=0), "`prior_var`"), (dict(noise_var=-1.0), "`noise_var`"), (dict(prior_var=True), "`prior_var`")]:
    with pytest.raises(ValueError, match=match): BayesianLinearRegression(**bad)
with pytest.raises(ValueError, match="`Y` must have 40 rows"): BayesianLinearRegression().fit(Z, Y[:5])
with pytest.raises(TypeError, match="`Z` must hold floating-point"): BayesianLinearRegression().fit(Z.long(), Y)
with pytest.raises(RuntimeError, match="fit"): BayesianLinearRegression().sample()

# %% [markdown]
# ## The feature network
#
# An MLP from the input $x$ (here $(s,a)$) to the target $y$ (here $\Delta s$), inputs and targets standardised by the
# training set's mean and standard deviation (the state components differ in scale by orders of magnitude: joint
# angles against velocities), trained by minibatch Adam on the squared error. Its **last hidden layer** $z(x)$ is the
# feature map of the BLR. Sizes from the paper's table: 2 hidden layers of 200 for cart-pole and pendulum, 4 for the
# reacher and the pusher. SiLU activations (smooth, so the paper-literal score of `06_agent`, which differentiates the
# model in $s$ and $a$, is defined everywhere).
#
# The network is kept and trained further each episode (warm start, its optimiser state too), as in MPC-PSRL.
# Normalisation statistics are refitted to each training set; the network then adapts within its epochs.

# %%
#| export
ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh}

class FeatureNet(nn.Module):
    "MLP x -> y with standardised inputs and outputs; `features(x)` is the last hidden layer z(x)."
    def __init__(self, d_in: int, d_out: int, hidden: int = 200, layers: int = 2, activation: str = "silu"):
        super().__init__()
        for name, v in [("d_in", d_in), ("d_out", d_out), ("hidden", hidden), ("layers", layers)]:
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
                raise ValueError(f"`{name}` must be a positive integer, got {v!r}")
        if activation not in ACTIVATIONS:
            raise ValueError(f"`activation` must be one of {sorted(ACTIVATIONS)}, got {activation!r}")
        mods, width = [], d_in
        for _ in range(layers):
            mods += [nn.Linear(width, hidden), ACTIVATIONS[activation]()]
            width = hidden
        self.body, self.head = nn.Sequential(*mods), nn.Linear(hidden, d_out)
        for k, dim in [("x_mean", d_in), ("x_std", d_in), ("y_mean", d_out), ("y_std", d_out)]:
            self.register_buffer(k, torch.zeros(dim) if "mean" in k else torch.ones(dim))

    def set_normalization(self, X: torch.Tensor, Y: torch.Tensor):
        "Standardise by the mean and std of X and Y (a constant column gets std 1)."
        for k, a in [("x", X), ("y", Y)]:
            sd = a.std(0, unbiased=False) if len(a) > 1 else torch.ones(a.shape[1], dtype=a.dtype)
            getattr(self, f"{k}_mean").copy_(a.mean(0))
            getattr(self, f"{k}_std").copy_(torch.where(sd > 1e-8, sd, torch.ones_like(sd)))

    def features(self, x): return self.body((x - self.x_mean) / self.x_std)
    def forward(self, x): return self.head(self.features(x))          # standardised prediction
    def predict(self, x): return self.forward(x) * self.y_std + self.y_mean

def train_net(net: FeatureNet, X, Y, optimizer, epochs: int = 5, batch_size: int = 32, min_steps: int = 0,
              generator: torch.Generator | None = None) -> float:
    """`epochs` passes (at least `min_steps` steps) of minibatch Adam
    on the standardised squared error; the last epoch's mean loss."""
    n = len(X)
    Yn = (Y - net.y_mean) / net.y_std
    steps_per_epoch = max(1, math.ceil(n / batch_size))
    epochs = max(epochs, math.ceil(min_steps / steps_per_epoch))
    net.train()
    for _ in range(epochs):
        perm, total = torch.randperm(n, generator=generator), 0.0
        for i in range(0, n, batch_size):
            idx = perm[i:i + batch_size]
            loss = ((net(X[idx]) - Yn[idx]) ** 2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            total += loss.item() * len(idx)
    net.eval()
    return total / n


# %% [markdown]
# ## Network + BLR: `NeuralBLR`
#
# One object holds the network, its optimiser and the BLR on $[z(x), 1]$ (a bias feature, so the posterior also covers
# the offset). The BLR is fitted to the *standardised* targets; `predict` maps mean and variance back
# ($\mu\,\sigma_y + m_y$, $v\,\sigma_y^2$). `sampler(generator)` draws one $\beta$ and returns the function
# $x\mapsto z(x)^\top\beta$ in original units, batched — what the planner calls $H\times$iterations times per step, so it is
# kept lean (float32, no autograd).

# %%
#| export
@dataclass(frozen=True)
class ModelConfig:
    "Hyperparameters of one network + BLR model (dynamics or reward)."
    hidden: int = 200
    layers: int = 2
    activation: str = "silu"
    epochs: int = 5             # passes over the training set per episode (network carried over between episodes)
    min_steps: int = 200        # ... but at least this many Adam steps (the first episodes have few points)
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    prior_var: float = 1.0      # BLR prior variance of each weight (standardised targets)
    noise_var: float | None = None  # None: evidence estimate per output; else fixed (standardised units)
    noise_scale: float = 1.0    # multiply the (estimated or fixed) noise variance by this before sampling/predicting

    def __post_init__(self):
        for k in ["hidden", "layers", "epochs", "batch_size"]:
            v = getattr(self, k)
            if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < 1:
                raise ValueError(f"`{k}` must be a positive integer, got {v!r}")
        if not isinstance(self.min_steps, numbers.Integral) or isinstance(self.min_steps, bool) or self.min_steps < 0:
            raise ValueError(f"`min_steps` must be an integer >= 0, got {self.min_steps!r}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"`activation` must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}")
        for k in ["lr", "prior_var", "noise_scale"]: _check_positive(k, getattr(self, k))
        _check_positive("noise_var", self.noise_var, allow_none=True)
        if (not isinstance(self.weight_decay, numbers.Real) or isinstance(self.weight_decay, bool)
                or not 0 <= self.weight_decay < math.inf):
            raise ValueError(f"`weight_decay` must be a finite number >= 0, got {self.weight_decay!r}")

class NeuralBLR:
    "A FeatureNet x -> y and a BLR on its features [z(x), 1]: fit, predict (mean, var), sample one model."
    def __init__(self, d_in: int, d_out: int, config: ModelConfig = ModelConfig(), seed: int = 0, device="cpu"):
        if not isinstance(config, ModelConfig):
            raise TypeError(f"`config` must be a ModelConfig, got {type(config).__name__}")
        self.config, self.device, self.d_in, self.d_out = config, torch.device(device), d_in, d_out
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net = FeatureNet(d_in, d_out, config.hidden, config.layers, config.activation).to(self.device)
        self.opt = torch.optim.Adam(self.net.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.blr = BayesianLinearRegression(config.prior_var, config.noise_var)
        self.train_loss = math.nan

    def _x(self, X, name="X"):
        X = _check_matrix(name, X, dtype=torch.float32, device=self.device)
        if X.shape[1] != self.d_in: raise ValueError(f"`{name}` must have {self.d_in} columns, got {X.shape[1]}")
        return X

    def feats(self, X) -> torch.Tensor:
        "[z(x), 1] in float64 for the BLR, shape (n, hidden + 1)."
        with torch.no_grad(): z = self.net.features(X).double()
        return torch.cat([z, torch.ones(len(z), 1, dtype=z.dtype, device=z.device)], 1)

    def fit(self, X, Y, generator: torch.Generator | None = None):
        "Refit normalisation, train the network further on (X, Y), then the BLR on its features; returns self."
        X = self._x(X)
        Y = _check_matrix("Y", Y, rows=len(X), dtype=torch.float32, device=self.device)
        if Y.shape[1] != self.d_out: raise ValueError(f"`Y` must have {self.d_out} columns, got {Y.shape[1]}")
        c = self.config
        self.net.set_normalization(X, Y)
        self.train_loss = train_net(self.net, X, Y, self.opt, c.epochs, c.batch_size, c.min_steps, generator)
        return self.fit_posterior(X, Y)

    def fit_posterior(self, X, Y):
        """Refit only the BLR on (X, Y) with the network and its
        normalisation as they are (the posterior given other data)."""
        X = self._x(X)
        Y = _check_matrix("Y", Y, rows=len(X), dtype=torch.float32, device=self.device)
        if Y.shape[1] != self.d_out: raise ValueError(f"`Y` must have {self.d_out} columns, got {Y.shape[1]}")
        self.blr.fit(self.feats(X), ((Y - self.net.y_mean) / self.net.y_std).double(),
                     constant=self.constant_outputs(Y))
        if self.config.noise_scale != 1: self.blr.set_noise(self.blr.noise * self.config.noise_scale)
        return self

    def constant_outputs(self, Y) -> torch.Tensor:
        """Outputs that do not move in `Y` (std <= 1e-8, the rule that gives them `y_std = 1`): predicted as the
        constant they are. Without this, their weights keep the N(0, prior_var) prior in *original* units wherever
        the data do not pin them (fewer points than features): a reacher's goal would drift in every sampled model."""
        if len(Y) < 2: return torch.zeros(Y.shape[1], dtype=torch.bool, device=Y.device)
        return Y.double().std(0, unbiased=False) <= 1e-8

    def predict(self, X):
        "Posterior predictive (mean, var) of y at X in original units, float64, each (n, d_out)."
        X = self._x(X)
        mu, var = self.blr.predict(self.feats(X))
        sd, m = self.net.y_std.double(), self.net.y_mean.double()
        return mu * sd + m, var * sd ** 2

    def predictive_torch(self, X):
        """Predictive (mean, var) of y at X (float64 tensor) in original
        units, differentiable in X through the network and the BLR."""
        z = self.net.features(X.float()).double()                        # autograd flows through the casts
        F = torch.cat([z, torch.ones(len(z), 1, dtype=z.dtype, device=z.device)], 1)
        b = self.blr
        sd, m = self.net.y_std.double(), self.net.y_mean.double()
        return (F @ b.mean) * sd + m, (b.noise + ((F @ b.V) ** 2) @ b.cdiag) * sd ** 2

    def epistemic_var(self, X) -> torch.Tensor:
        "Epistemic predictive variance zᵀΣz at X in original units, (n, d_out)."
        return self.blr.epistemic_var(self.feats(self._x(X))) * self.net.y_std.double() ** 2

    def sampler(self, generator: torch.Generator | None = None, mean: bool = False):
        "One posterior draw (or the posterior mean) as a batched float32 function x -> y (original units), no autograd."
        W = self.blr.mean if mean else self.blr.sample(generator)               # (hidden + 1, d_out), standardised
        W = (W * self.net.y_std.double()).float()                               # fold the output scale into β
        Wz, b = W[:-1].contiguous(), W[-1] + self.net.y_mean
        net = self.net
        @torch.no_grad()
        def f(x):
            if x.dtype != torch.float32: raise TypeError(f"the sampled model takes float32 inputs, got {x.dtype}")
            z = net.features(x)
            return torch.addmm(b, z, Wz) if z.ndim == 2 else z @ Wz + b
        return f

    def state_dict(self) -> dict:
        return dict(net=self.net.state_dict(), opt=self.opt.state_dict(), blr=self.blr.state_dict(),
                    train_loss=self.train_loss)

    def load_state_dict(self, d: dict):
        if not isinstance(d, dict) or {"net", "opt", "blr", "train_loss"} - set(d):
            raise ValueError("`d` must be a model state dict with net, opt, blr and train_loss; "
                             f"got keys {sorted(d) if isinstance(d, dict) else type(d).__name__}")
        self.net.load_state_dict(d["net"])
        self.opt.load_state_dict(d["opt"])
        self.blr.load_state_dict(d["blr"])
        self.train_loss = d["train_loss"]
        return self


# %%
show_doc(NeuralBLR.predict)

# %%
show_doc(NeuralBLR.constant_outputs)

# %% [markdown]
# `noise_scale` multiplies the noise variance and the posterior is recomputed with it (the BLR's posterior depends on
# $\sigma^2$), so a scaled model is the exact conjugate posterior for the scaled noise. Check: `NeuralBLR.predict` is the
# BLR's predictive on the network's features, mapped back to original units; a fixed-noise fit equals a fresh
# `BayesianLinearRegression` on the same features; and the sampler's function at the posterior mean equals `predict`'s mean:

# %%
Xs = torch.from_numpy(g.normal(size=(300, 3))).float()
Ys = torch.stack([torch.sin(Xs[:, 0]) + 0.1 * Xs[:, 1], Xs[:, 2] ** 2], 1) * torch.tensor([10.0, 0.1]) + 3.0
cfg = ModelConfig(hidden=32, layers=2, epochs=80, noise_var=0.05)
mdl = NeuralBLR(3, 2, cfg, seed=0).fit(Xs, Ys, torch.Generator().manual_seed(0))
F = mdl.feats(Xs); Yn = ((Ys - mdl.net.y_mean) / mdl.net.y_std).double()
ref = BayesianLinearRegression(cfg.prior_var, 0.05).fit(F, Yn)
mu, var = mdl.predict(Xs[:7])
sd = mdl.net.y_std.double()
torch.testing.assert_close(mu, ref.predict(F[:7])[0] * sd + mdl.net.y_mean.double())
torch.testing.assert_close(var, ref.predict(F[:7])[1] * sd ** 2)
torch.testing.assert_close(mdl.sampler(mean=True)(Xs[:7]).double(), mu, rtol=1e-4, atol=1e-4)
print(f"train loss (standardised MSE) {mdl.train_loss:.4f}; predictive sd of y: {var.sqrt().mean(0).tolist()}")
assert mdl.train_loss < 0.1


# %% [markdown]
# ## As a dynamics model and as a reward model
#
# `DynamicsModel` is a `NeuralBLR` on $x=(s,a)\mapsto y=\Delta s$. Its predictive is $p(s'\mid s,a)=N(s+\mu(s,a), v(s,a))$,
# diagonal, and its **score in $s'$** is $\nabla_{s'}\log p(s'\mid s,a) = -(s'-s-\mu(s,a))/v(s,a)$ — what KSD thinning needs
# (`06_agent`). `log_prob` is the same density as a differentiable torch function of $(s,a,s')$, for the paper-literal
# score in every coordinate of $h=(s,a,s')$ by autograd.
#
# The **learned reward** (the paper's runs "without oracle rewards") is a `NeuralBLR` on $x=(s,a,s')\mapsto r$. The
# pendulum's, the reacher's and the pusher's rewards, and cart-pole's shaped planning reward, are smooth functions of
# $(a, s')$, so a model that sees $s'$ can represent them; cart-pole's *environment* reward is not: it is 1 until the pole
# first leaves its bounds and 0 for the rest of the episode (absorbing), which depends on the history, not on $s'$ alone, and
# jumps at the bounds. The agent samples the reward model once per episode like the dynamics (MPC-PSRL learned $r(s,a)$ instead; with a reward on the next state that
# would have to average over the transition noise).

# %%
#| export
class DynamicsModel(NeuralBLR):
    "NeuralBLR on (s, a) -> Δs = s' - s: predictive N(s + μ(s,a), v(s,a)), its score in s', one sampled step function."
    def __init__(self, obs_dim: int, act_dim: int, config: ModelConfig = ModelConfig(), seed: int = 0, device="cpu"):
        _check_int("obs_dim", obs_dim)
        _check_int("act_dim", act_dim)
        super().__init__(obs_dim + act_dim, obs_dim, config, seed, device)
        self.obs_dim, self.act_dim = obs_dim, act_dim

    def _sa(self, S, A):
        S = torch.as_tensor(S)
        A = torch.as_tensor(A)
        for name, v, d in [("S", S, self.obs_dim), ("A", A, self.act_dim)]:
            if v.ndim != 2 or v.shape[1] != d:
                raise ValueError(f"`{name}` must be 2-D with {d} columns (rows, {d}), got shape {tuple(v.shape)}")
        if len(S) != len(A):
            raise ValueError(f"`S` and `A` must have the same number of rows, got {len(S)} and {len(A)}")
        return torch.cat([S, A], -1)

    def fit_transitions(self, S, A, S2, generator=None):
        "Fit on transitions (s, a, s'), each (n, ·)."
        S, A, S2 = self._transitions(S, A, S2)
        return self.fit(self._sa(S, A), S2 - S, generator)

    def _transitions(self, S, A, S2):
        S, A, S2 = (torch.as_tensor(np.asarray(v) if not torch.is_tensor(v) else v) for v in (S, A, S2))
        if S2.shape != S.shape:
            raise ValueError(f"`S2` must have the shape of `S` {tuple(S.shape)}, got {tuple(S2.shape)}")
        return S, A, S2

    def fit_posterior_transitions(self, S, A, S2):
        "Refit only the BLR on transitions (s, a, s'), keeping the network: the posterior given these transitions."
        S, A, S2 = self._transitions(S, A, S2)
        return self.fit_posterior(self._sa(S, A), S2 - S)

    def predict_next(self, S, A):
        "Predictive (mean, var) of s' given (s, a), float64, each (n, d_s)."
        mu, var = self.predict(self._sa(S, A))
        return torch.as_tensor(S, dtype=torch.float64) + mu, var

    def score_next(self, S, A, S2) -> torch.Tensor:
        "∇_{s'} log p(s' | s, a) = -(s' - mean) / var, (n, d_s), float64."
        mu, var = self.predict_next(S, A)
        return -(torch.as_tensor(S2, dtype=torch.float64) - mu) / var

    def predict_torch(self, S, A):
        "Predictive (mean, var) of s', differentiable in S and A (float64 tensors) through the network and the BLR."
        mu, var = self.predictive_torch(torch.cat([S, A], -1))
        return S + mu, var

    def log_prob(self, S, A, S2) -> torch.Tensor:
        "log p(s' | s, a) per row, differentiable in S, A, S2 (float64 tensors)."
        mean, var = self.predict_torch(S, A)
        return (-0.5 * ((S2 - mean) ** 2 / var + torch.log(2 * math.pi * var))).sum(-1)

    def step_sampler(self, generator=None, mean: bool = False):
        "One posterior draw as a batched step function (s, a) -> s' (float32, no autograd): the episode's model."
        f = self.sampler(generator, mean)
        return lambda s, a: s + f(torch.cat([s, a], -1))

class RewardModel(NeuralBLR):
    "NeuralBLR on (s, a, s') -> r: the learned reward of the runs without oracle rewards."
    def __init__(self, obs_dim: int, act_dim: int, config: ModelConfig = ModelConfig(), seed: int = 0, device="cpu"):
        _check_int("obs_dim", obs_dim)
        _check_int("act_dim", act_dim)
        super().__init__(2 * obs_dim + act_dim, 1, config, seed, device)

    def fit_rewards(self, S, A, S2, R, generator=None):
        X = torch.cat([torch.as_tensor(np.asarray(v) if not torch.is_tensor(v) else v).float() for v in (S, A, S2)], -1)
        return self.fit(X, torch.as_tensor(np.asarray(R), dtype=torch.float32).reshape(-1, 1), generator)

    def reward_sampler(self, generator=None, mean: bool = False, bounds: tuple[float, float] | None = None):
        """One posterior draw as a batched reward function r(s, a, s') -> (...,). `bounds=(lo, hi)` clips it to [lo,
        hi] (the range of the rewards seen): a linear draw on features far from the data is unbounded, and a planner
        chases it."""
        f = self.sampler(generator, mean)
        if bounds is None: return lambda s, a, s2: f(torch.cat([s, a, s2], -1))[..., 0]
        try: lo, hi = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise TypeError(f"`bounds` must be None or a pair (lo, hi) of numbers, got {bounds!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"`bounds` must be finite with lo <= hi, got {bounds!r}")
        return lambda s, a, s2: f(torch.cat([s, a, s2], -1))[..., 0].clamp(lo, hi)


# %% [markdown]
# Checks on a small cart-pole data set (random actions): the closed-form score in $s'$ equals autograd of `log_prob`;
# `log_prob` is the predictive density; a saved and reloaded model predicts the same; the learned reward model fits the
# cart-pole's planning reward, a smooth function of $s'$.

# %%
from ksrl.envs import random_transitions, reward_fn

# %%
S, A, S2, R = random_transitions("cartpole", 600, seed=0)
dm = DynamicsModel(4, 1, ModelConfig(hidden=64, epochs=10), seed=0).fit_transitions(S, A, S2, torch.Generator().manual_seed(0))
St, At, S2t = (torch.from_numpy(v[:50]).requires_grad_(True) for v in (S, A, S2))
lp = dm.log_prob(St, At, S2t)
g_s2, = torch.autograd.grad(lp.sum(), S2t)
torch.testing.assert_close(g_s2, dm.score_next(S[:50], A[:50], S2[:50]), rtol=1e-4, atol=1e-3)
mu, var = dm.predict_next(S[:50], A[:50])
torch.testing.assert_close(lp.detach(), torch.distributions.Normal(mu, var.sqrt()).log_prob(torch.from_numpy(S2[:50])).sum(1),
                           rtol=1e-4, atol=1e-3)
dm2 = DynamicsModel(4, 1, ModelConfig(hidden=64, epochs=10), seed=1).load_state_dict(dm.state_dict())
torch.testing.assert_close(dm2.predict_next(S[:50], A[:50]), dm.predict_next(S[:50], A[:50]))
print("noise sd estimated per state dim:", (dm.blr.noise.sqrt() * dm.net.y_std.double()).numpy().round(4),
      "(true 0.01; the estimate also holds what this small network does not fit)")
rm = RewardModel(4, 1, ModelConfig(hidden=64, epochs=30), seed=0)
rp = reward_fn("cartpole", planning=True)(*(torch.from_numpy(v) for v in (S, A, S2)))
rm.fit_rewards(S, A, S2, rp.numpy(), torch.Generator().manual_seed(0))
rhat = rm.reward_sampler(mean=True)(*(torch.from_numpy(v).float() for v in (S, A, S2)))
rel = float(((rhat - rp.float()) ** 2).mean() / rp.float().var())
print(f"learned reward: MSE / Var(r) = {rel:.4f}")
assert rel < 0.05
# bounds: the same draw (same generator state), clipped, equals the unclipped draw clamped; bad bounds are refused
X3 = [torch.from_numpy(v).float() * 3 for v in (S, A, S2)]       # far from the data too: where a linear draw runs off
r_free = rm.reward_sampler(torch.Generator().manual_seed(5))(*X3)
r_clip = rm.reward_sampler(torch.Generator().manual_seed(5), bounds=(-0.5, 0.8))(*X3)
torch.testing.assert_close(r_clip, r_free.clamp(-0.5, 0.8), rtol=0, atol=0)
assert (r_free < -0.5).any() and (r_free > 0.8).any() and r_clip.min() >= -0.5 and r_clip.max() <= 0.8
for bad in [(1.0, 0.0), (0.0, math.inf), "ab", 3]:
    try: rm.reward_sampler(bounds=bad); raise AssertionError(bad)
    except (TypeError, ValueError) as e: assert "bounds" in str(e)

# %% [markdown]
# ## Fewer points than features
#
# A network of 200 hidden units gives $p=201$ features (with the bias). Early in a run — and for a small dictionary — the BLR
# sees fewer points than that. What does its posterior draw then?
#
# With $n<p$, $Z^\top Z=V\Lambda V^\top$ has at least $p-n$ zero eigenvalues. In those directions
# $c_i=1/(\lambda_i/\sigma^2+1/\tau^2)=\tau^2$ and $\mu$ has no component: **the posterior is the prior** on the null space of $Z$.
# A draw $\beta=\mu+V\operatorname{diag}(\sqrt c)\,\xi$ therefore predicts, at a new input with features $z$,
#
# $$z^\top\beta \;=\; z_\parallel^\top\beta + z_\perp^\top\beta,\qquad \operatorname{Var}(z_\perp^\top\beta)=\tau^2\lVert z_\perp\rVert^2,$$
#
# where $z_\perp$ is the part of $z$ outside the span of the data's features. Two more things happen at the same time:
#
# * *the noise estimate loses its footing.* The fixed point divides the residual by $n-\gamma$, the degrees of freedom the
#   fit leaves; with more parameters than points the features can nearly interpolate, $\gamma\to n$ and the estimate rests on
#   almost nothing. For an output the features fit exactly — one that does not move at all — the residual is 0 and the
#   estimate runs down to its floor (`min_noise_var` $=10^{-10}$): the posterior is then certain in the spanned directions and
#   as wide as the prior in the others;
# * *an output that never moves* (a reacher's goal coordinates, a pusher's object before the arm touches it) has
#   $\operatorname{std}=0$, so its standardisation keeps $y_{\rm std}=1$ and the prior $N(0,\tau^2)$ acts in **original units**:
#   each sampled model moves the goal by $\tau\lVert z_\perp\rVert$ per step.
#
# The fixes, used by the agents: an output that is constant in the data is **predicted as the constant it is** (its weights
# pinned to exactly 0, `NeuralBLR.constant_outputs`); and KSRL's dictionary is never smaller than the feature count
# (`ThinConfig.feature_floor`, `06_agent`), so that every sampled model is conditioned on at least as many points as it has
# weights. Checks on random features: the posterior on the null space equals the prior, the noise estimate hits its floor,
# and the epistemic variance at a new input is $\tau^2\lVert z_\perp\rVert^2$ up to the pinned part:

# %%
gq = np.random.default_rng(11)
n_few, p_many = 30, 64
Zf = torch.from_numpy(gq.normal(size=(n_few, p_many)) / math.sqrt(p_many))
Yf = torch.from_numpy(np.c_[gq.normal(size=(n_few, 2)), np.zeros(n_few)])       # two outputs that move, one that does not
few = BayesianLinearRegression(prior_var=1.0).fit(Zf, Yf)
null = few.lam < 1e-9 * few.lam.max()
print(f"n = {n_few} points, p = {p_many} features: {int(null.sum())} null directions; "
      f"estimated noise variances {[f'{v:.3g}' for v in few.noise.tolist()]}")
assert int(null.sum()) == p_many - n_few and few.noise[2] == few.min_noise_var          # the constant output: at the floor
torch.testing.assert_close(few.cdiag[null], torch.ones_like(few.cdiag[null]), rtol=1e-4, atol=0)            # prior variance τ² = 1 there
znew = torch.from_numpy(gq.normal(size=(200, p_many)) / math.sqrt(p_many))
P = Zf.T @ torch.linalg.pinv(Zf.T)                                                                         # projector on the data's span
perp2 = ((znew - znew @ P) ** 2).sum(1)
torch.testing.assert_close(few.epistemic_var(znew)[:, 2], perp2, rtol=1e-4, atol=1e-8)   # the output whose noise hit the floor
print(f"epistemic variance at new inputs = ||z_perp||^2 (prior variance 1): mean {perp2.mean():.3f}; "
      f"at the data points themselves: {float(few.epistemic_var(Zf)[:, 2].max()):.1e}")

# %% [markdown]
# The same on the reacher, with the network's own features: a model fitted on 52 random transitions (KSRL's dictionary
# after its first thinning, before the fixes) against one fitted on 600, and the goal coordinate (constant in the data)
# with and without pinning. The spread is the standard deviation over 20 posterior draws of the predicted $\Delta s$ at
# held-out state-actions, in units of the data's standard deviation of $\Delta s$ (for the goal, in original units):

# %%
Sr, Ar, S2r, _ = random_transitions("reacher", 800, seed=3)
held = slice(600, 800)
def draw_spread(n, pin=True, seed=0):
    m = DynamicsModel(17, 7, ModelConfig(layers=4, epochs=5, min_steps=200), seed=seed)
    m.fit_transitions(Sr[:n], Ar[:n], S2r[:n], torch.Generator().manual_seed(seed))
    if not pin: m.blr.constant = None; m.blr.set_noise(m.blr.noise)        # what the BLR did before: the goal keeps its prior
    X = torch.from_numpy(np.hstack([Sr[held], Ar[held]])).float()
    g_ = torch.Generator().manual_seed(1)
    D = torch.stack([m.sampler(g_)(X) for _ in range(20)]).double()        # (draws, points, 17) predicted Δs
    sd = D.std(0).mean(0).numpy()
    dsd = np.maximum((S2r[:n] - Sr[:n]).std(0), 1e-12)
    moving = (S2r[:n] - Sr[:n]).std(0) > 1e-8
    return float((sd[moving] / dsd[moving]).mean()), float(sd[~moving].max()), float(m.blr.noise[moving].sqrt().mean())
spreads = {(n, pin): draw_spread(n, pin) for n in (52, 600) for pin in (False, True)}
print(f"{'points':>6} {'pinned':>6} {'spread of moving outputs (sd units)':>36} {'goal drift per step':>20} {'noise sd (std. units)':>22}")
for (n, pin), (mv, goal, nsd) in spreads.items(): print(f"{n:6d} {str(pin):>6} {mv:36.3f} {goal:20.3g} {nsd:22.2e}")
assert spreads[52, False][1] > 1e-2 and spreads[52, True][1] == 0 and spreads[600, True][1] == 0   # the goal moves only unpinned
assert spreads[52, True][0] > 3 * spreads[600, True][0]           # with fewer points than features the draws spread far wider
assert spreads[52, True][2] < spreads[600, True][2] / 5         # and the noise estimate shrinks with the degrees of freedom left


# %% [markdown]
# ## Prediction error on held-out transitions
#
# For each environment: fit on random-action transitions (the data the agent has after its first, random episode,
# and a few more), then on *held-out* random episodes measure the **one-step** error of the posterior-mean model, and
# the **30-step** open-loop error (start at a true state, feed the recorded actions, compare after 30 steps).
# Errors are root-mean-square per state dimension divided by that dimension's standard deviation in the data (1.0 is
# as bad as predicting the mean). A real agent trains on its own, better-targeted data; this only shows that the
# machinery learns each environment's dynamics.

# %%
def prediction_errors(name: str, train_steps: int = 2000, test_steps: int = 300, rollout: int = 30,
                      config: ModelConfig | None = None, seed: int = 0):
    "One-step and `rollout`-step normalised RMSE of a DynamicsModel fitted on random transitions of task `name`."
    t = ENVS[name]
    config = config or ModelConfig(layers=2 if t.obs_dim < 10 else 4, epochs=20)
    S, A, S2, _ = random_transitions(name, train_steps, seed)
    m = DynamicsModel(t.obs_dim, t.act_dim, config, seed=seed).fit_transitions(
        S, A, S2, torch.Generator().manual_seed(seed))
    Ts, Ta, Ts2, _ = random_transitions(name, test_steps, seed + 10_000)
    scale = np.maximum(S2.std(0), 1e-8)
    mu, _ = m.predict_next(Ts, Ta)
    one = float(np.sqrt((((mu.numpy() - Ts2) / scale) ** 2).mean()))
    step = m.step_sampler(mean=True)
    with torch.inference_mode():  # open loop from states that start a window of `rollout` steps within one episode
        starts = [i for i in range(0, test_steps - rollout, rollout) if (i % t.horizon) + rollout <= t.horizon]
        s = torch.from_numpy(Ts[starts]).float()
        for k in range(rollout): s = step(s, torch.from_numpy(Ta[[i + k for i in starts]]).float())
    end = Ts2[[i + rollout - 1 for i in starts]]
    multi = float(np.sqrt((((s.double().numpy() - end) / scale) ** 2).mean()))
    return dict(env=name, train=train_steps, one_step=one, multi_step=multi, rollout=rollout, windows=len(starts))


# %%
t0 = time.time()
errs = [prediction_errors(n, train_steps=1000, test_steps=300, config=ModelConfig(layers=2 if ENVS[n].obs_dim < 10 else 4, epochs=10))
        for n in ENVS]
print(f"{'env':9} {'one-step':>9} {'30-step':>8}   (RMSE / std of s'; 1000 random training transitions)")
for e in errs: print(f"{e['env']:9} {e['one_step']:9.3f} {e['multi_step']:8.3f}")
assert all(e["one_step"] < 0.3 for e in errs)  # far better than predicting the mean (1.0)

# %% [markdown]
# ## Summary
#
# ```text
#   (s, a) ──► network ──► z(s, a) ∈ R^p ──► BLR per output j:  β_j ~ N(μ_j, Σ_j)  ──► Δs_j = z·β_j      s' = s + Δs
#              trained by     last hidden      posterior given the dictionary;        one draw per episode
#              regression     layer (+ bias)   noise σ_j² by the evidence             (Thompson sampling): the
#              on Δs                            fixed point                            planner's model P^k
# ```
#
# * The BLR's posterior is Gaussian in closed form, $\Sigma=(Z^\top Z/\sigma^2+I/\tau^2)^{-1}$, $\mu=\Sigma Z^\top y/\sigma^2$; one
#   eigendecomposition of $Z^\top Z$ serves every output. Checked against the textbook inverse, least squares and its own samples.
# * The noise variance is estimated by the evidence fixed point $\sigma^2=\lVert y-Z\mu\rVert^2/(n-\gamma)$, a stationary point
#   of the log evidence (checked by autograd).
# * `NeuralBLR` = a network whose last hidden layer is the feature map, and a BLR on those features in standardised units;
#   `DynamicsModel` predicts $s'=s+\Delta s$ with a closed-form score in $s'$, `RewardModel` predicts $r$ from $(s,a,s')$.
# * With fewer points than features the posterior **is the prior** on the data's null space: draws spread by
#   $\tau\lVert z_\perp\rVert$ at new inputs, and an output that never moves would drift in original units. Constant outputs are
#   pinned, and KSRL's dictionary never goes below the feature count.
#
# ## Exercises
#
# 1. Take one feature, $z_i=1$ for every point (the BLR then estimates a mean), prior variance $\tau^2$ and noise $\sigma^2$,
#    $n$ points. Derive the posterior variance of $\beta$ and its mean in terms of $\bar y$. For $\tau^2=2$, $\sigma^2=0.5$,
#    $n=8$, what is the variance? (Checked below.)
# 2. With $n=10$ points and $p=25$ features in general position, how many directions of $\beta$ does the data leave at the
#    prior, and what is the posterior variance along them for $\tau^2=2$? (Checked below.)
# 3. A reacher's goal coordinate is constant in the data. Suppose it were *not* pinned and the BLR had 600 points for its
#    201 features, as in the table above. Why does an unpinned draw then move the goal by almost nothing at a new input,
#    while with 52 points it moves it by several units? Answer with $z_\perp$. (Checked below: the drift with 600 points is
#    below $10^{-3}$ of the drift with 52.)

# %%
#| hide
# Exercise 1: Var = 1 / (n/σ² + 1/τ²) = 1/(16 + 0.5) = 0.0606..., mean = Var · n ȳ / σ²
y1 = torch.from_numpy(np.random.default_rng(21).normal(size=(8, 1)))
b1 = BayesianLinearRegression(prior_var=2.0, noise_var=0.5).fit(torch.ones(8, 1, dtype=torch.float64), y1)
torch.testing.assert_close(b1.cov()[0, 0, 0], torch.tensor(1 / (8 / 0.5 + 1 / 2.0), dtype=torch.float64))
torch.testing.assert_close(b1.mean[0, 0], b1.cov()[0, 0, 0] * 8 * y1.mean() / 0.5)
# Exercise 2: p - n = 15 null directions, each with the prior variance 2
b2 = BayesianLinearRegression(prior_var=2.0, noise_var=0.1).fit(torch.from_numpy(np.random.default_rng(22).normal(size=(10, 25))),
                                                                torch.from_numpy(np.random.default_rng(23).normal(size=(10, 1))))
null2 = b2.lam < 1e-9 * b2.lam.max()
assert int(null2.sum()) == 15 and torch.allclose(b2.cdiag[null2], torch.full_like(b2.cdiag[null2], 2.0))
# Exercise 3: with n > p the data span every feature direction, z_perp = 0, so only the (tiny) noise-level spread is left
assert spreads[600, False][1] < 1e-3 * spreads[52, False][1]
