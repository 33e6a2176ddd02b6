"Tests of ksrl.models: the conjugate BLR against its closed form, the evidence noise estimate, the network + BLR model."
import math
import numpy as np, pytest, torch
from ksrl.models import BayesianLinearRegression, ModelConfig, NeuralBLR, DynamicsModel, RewardModel
from ksrl.envs import random_transitions

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_blr_matches_closed_form_on_fresh_inputs(seed):
    g = np.random.default_rng(seed)
    n, p, m = g.integers(5, 60), g.integers(1, 10), g.integers(1, 4)
    Z, Y = torch.from_numpy(g.normal(size=(n, p))), torch.from_numpy(g.normal(size=(n, m)))
    tau2, s2 = float(g.uniform(0.1, 3)), float(g.uniform(0.05, 2))
    b = BayesianLinearRegression(tau2, s2).fit(Z, Y)
    Sigma = torch.linalg.inv(Z.T @ Z / s2 + torch.eye(p, dtype=Z.dtype) / tau2)
    torch.testing.assert_close(b.mean, Sigma @ Z.T @ Y / s2)
    torch.testing.assert_close(b.cov()[0], Sigma)
    z = torch.from_numpy(g.normal(size=(3, p)))
    mu, var = b.predict(z)
    torch.testing.assert_close(var[:, 0], s2 + ((z @ Sigma) * z).sum(1))

def test_evidence_noise_is_stationary_point():
    g = np.random.default_rng(4)
    Z = torch.from_numpy(g.normal(size=(300, 5)))
    Y = Z @ torch.from_numpy(g.normal(size=(5, 2))) + 0.2 * torch.from_numpy(g.normal(size=(300, 2)))
    b = BayesianLinearRegression(1.0).fit(Z, Y)
    assert ((b.noise.sqrt() - 0.2).abs() < 0.03).all()
    nv = b.noise.clone().requires_grad_(True)
    grad, = torch.autograd.grad(b.log_evidence(Z, Y, nv).sum(), nv)
    assert (grad.abs() * b.noise < 1e-3).all()

def test_sample_is_reproducible_and_centred():
    g = np.random.default_rng(5)
    Z, Y = torch.from_numpy(g.normal(size=(30, 4))), torch.from_numpy(g.normal(size=(30, 1)))
    b = BayesianLinearRegression(1.0, 0.5).fit(Z, Y)
    assert torch.equal(b.sample(torch.Generator().manual_seed(0)), b.sample(torch.Generator().manual_seed(0)))
    d = b.sample(torch.Generator().manual_seed(1), n=20000)
    assert ((d.mean(0) - b.mean).abs() / b.cov()[0].diagonal().sqrt()[:, None]).max() < 0.05

def test_noise_scale_gives_the_scaled_posterior():
    S, A, S2, _ = random_transitions("pendulum", 300, seed=0)
    base = DynamicsModel(3, 1, ModelConfig(hidden=16, epochs=2), seed=0).fit_transitions(S, A, S2, torch.Generator().manual_seed(0))
    scaled = DynamicsModel(3, 1, ModelConfig(hidden=16, epochs=2, noise_scale=4.0), seed=0).fit_transitions(S, A, S2, torch.Generator().manual_seed(0))
    torch.testing.assert_close(scaled.blr.noise, 4 * base.blr.noise)
    ref = BayesianLinearRegression(1.0).fit(scaled.feats(torch.from_numpy(np.hstack([S, A])).float()),
                                         ((torch.from_numpy(S2 - S).float() - scaled.net.y_mean) / scaled.net.y_std).double()).set_noise(scaled.blr.noise)
    torch.testing.assert_close(scaled.blr.mean, ref.mean)

def test_score_next_is_autograd_of_log_prob():
    S, A, S2, _ = random_transitions("cartpole", 200, seed=1)
    m = DynamicsModel(4, 1, ModelConfig(hidden=16, epochs=2), seed=0).fit_transitions(S, A, S2, torch.Generator().manual_seed(0))
    s2 = torch.from_numpy(S2[:20]).requires_grad_(True)
    g, = torch.autograd.grad(m.log_prob(torch.from_numpy(S[:20]), torch.from_numpy(A[:20]), s2).sum(), s2)
    torch.testing.assert_close(g, m.score_next(S[:20], A[:20], S2[:20]), rtol=1e-4, atol=1e-3)

def test_state_dict_round_trip_and_sampler_shapes():
    S, A, S2, R = random_transitions("reacher", 100, seed=0)
    m = DynamicsModel(17, 7, ModelConfig(hidden=16, layers=4, epochs=1), seed=0).fit_transitions(S, A, S2)
    m2 = DynamicsModel(17, 7, ModelConfig(hidden=16, layers=4, epochs=1), seed=3).load_state_dict(m.state_dict())
    torch.testing.assert_close(m.predict_next(S, A), m2.predict_next(S, A))
    step = m.step_sampler(torch.Generator().manual_seed(0))
    assert step(torch.zeros(5, 17), torch.zeros(5, 7)).shape == (5, 17)
    r = RewardModel(17, 7, ModelConfig(hidden=16, epochs=1)).fit_rewards(S, A, S2, R)
    assert r.reward_sampler(torch.Generator().manual_seed(0))(torch.zeros(5, 3, 17), torch.zeros(5, 3, 7), torch.zeros(5, 3, 17)).shape == (5, 3)

@pytest.mark.parametrize("kw,match", [(dict(hidden=0), "`hidden`"), (dict(lr=-1.0), "`lr`"), (dict(activation="gelu"), "`activation`"),
                                      (dict(noise_var=0.0), "`noise_var`"), (dict(epochs=True), "`epochs`")])
def test_bad_config(kw, match):
    with pytest.raises(ValueError, match=match): ModelConfig(**kw)

def test_bad_data():
    m = NeuralBLR(3, 1, ModelConfig(hidden=8, epochs=1))
    with pytest.raises(ValueError, match="`X` must have 3 columns"): m.fit(torch.zeros(10, 2), torch.zeros(10, 1))
    with pytest.raises(ValueError, match="`Y` must have 10 rows"): m.fit(torch.zeros(10, 3), torch.zeros(9, 1))
    with pytest.raises(ValueError, match="NaN"): m.fit(torch.full((10, 3), math.nan), torch.zeros(10, 1))


# -- bad input to the models: each call gives one sentence naming the argument (faults review, item 14) -------------------
import math as _math

def _fitted():
    g = torch.Generator().manual_seed(0)
    Z, Y = torch.randn(20, 5, dtype=torch.float64, generator=g), torch.randn(20, 2, dtype=torch.float64, generator=g)
    dm = DynamicsModel(3, 1, ModelConfig(hidden=8, epochs=1, min_steps=1))
    S = np.random.default_rng(0).normal(size=(30, 3)); A = np.random.default_rng(1).normal(size=(30, 1))
    dm.fit_transitions(S, A, S + 0.1)
    return BayesianLinearRegression().fit(Z, Y), Z, Y, dm, S, A

BAD_MODEL_CALLS = {
    "empty data": (lambda b, Z, Y, dm, S, A: BayesianLinearRegression().fit(Z[:0], Y[:0]), "`Z` must have at least one row"),
    "1-D actions": (lambda b, Z, Y, dm, S, A: dm.fit_transitions(S, A[:, 0], S), "`A` must be 2-D"),
    "wrong next-state columns": (lambda b, Z, Y, dm, S, A: dm.fit_transitions(S, A, S[:, :2]), "`S2` must have the shape"),
    "wrong state columns": (lambda b, Z, Y, dm, S, A: dm.fit_transitions(S[:, :2], A, S[:, :2]), "`S` must be 2-D with 3 columns"),
    "wrong row counts": (lambda b, Z, Y, dm, S, A: dm.fit_transitions(S, A[:20], S), "same number of rows"),
    "float64 into the float32 sampler": (lambda b, Z, Y, dm, S, A: dm.sampler()(torch.zeros(4, 4, dtype=torch.float64)), "float32 inputs"),
    "epistemic_var of the wrong width": (lambda b, Z, Y, dm, S, A: b.epistemic_var(torch.zeros(3, 4, dtype=torch.float64)), "`Z` must have 5 columns"),
    "sample(n=-1)": (lambda b, Z, Y, dm, S, A: b.sample(n=-1), "`n` must be an integer >= 1"),
    "set_noise of the wrong length": (lambda b, Z, Y, dm, S, A: b.set_noise(torch.ones(3)), "`noise` must be a number or 2 values"),
    "DynamicsModel(2.5, 1)": (lambda b, Z, Y, dm, S, A: DynamicsModel(2.5, 1), "`obs_dim` must be an integer"),
    "RewardModel(3, 0)": (lambda b, Z, Y, dm, S, A: RewardModel(3, 0), "`act_dim` must be an integer"),
    "max_iter=0": (lambda b, Z, Y, dm, S, A: BayesianLinearRegression(max_iter=0), "`max_iter`"),
    "max_iter=2.5": (lambda b, Z, Y, dm, S, A: BayesianLinearRegression(max_iter=2.5), "`max_iter`"),
    "max_iter=-1": (lambda b, Z, Y, dm, S, A: BayesianLinearRegression(max_iter=-1), "`max_iter`"),
    "tol=nan": (lambda b, Z, Y, dm, S, A: BayesianLinearRegression(tol=float("nan")), "`tol`"),
    "log_evidence with zero noise": (lambda b, Z, Y, dm, S, A: b.log_evidence(Z, Y, torch.zeros(2, dtype=torch.float64)), "`noise_var` must be positive"),
    "partial model state dict": (lambda b, Z, Y, dm, S, A: dm.load_state_dict({"net": dm.net.state_dict()}), "`d` must be a model state dict"),
    "partial BLR state dict": (lambda b, Z, Y, dm, S, A: BayesianLinearRegression().load_state_dict({"fitted": True}), "`d` must be a BLR state dict"),
    "infinite weight decay": (lambda b, Z, Y, dm, S, A: ModelConfig(weight_decay=_math.inf), "`weight_decay` must be a finite"),
}

@pytest.mark.parametrize("case", sorted(BAD_MODEL_CALLS))
def test_bad_model_input_names_the_argument(case):
    call, match = BAD_MODEL_CALLS[case]
    with pytest.raises((ValueError, TypeError), match=match): call(*_fitted())

def test_constant_outputs_are_predicted_as_constant():
    "An output that never moves in the data (a reacher's goal) is pinned: no draw moves it, even off the data, with p > n."
    rng = np.random.default_rng(0)
    S = rng.normal(size=(40, 3)); S[:, 2] = 0.7; A = rng.normal(size=(40, 1))
    S2 = S + np.c_[0.1 * S[:, :1] + A, 0.05 * S[:, 1:2], np.zeros(40)]
    dm = DynamicsModel(3, 1, ModelConfig(hidden=64, epochs=2, min_steps=20)).fit_transitions(S, A, S2)   # 65 features, 40 points
    assert dm.blr.constant.tolist() == [False, False, True]
    far = torch.from_numpy(rng.normal(size=(50, 4)) * 5).float()
    for seed in range(5):
        f = dm.sampler(torch.Generator().manual_seed(seed))
        assert torch.equal(f(far)[:, 2], torch.zeros(50))
    assert (dm.epistemic_var(far)[:, 2] == 0).all() and (dm.epistemic_var(far)[:, :2] > 0).all()
