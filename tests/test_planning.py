"Tests of ksrl.planning: the CEM planner's bounds, determinism, warm start, LQR optimum and input validation."
from dataclasses import replace
import numpy as np, pytest, torch
import math
from ksrl.planning import (CEMConfig, CEMPlanner, CEM_DEFAULTS, SAMPLERS, MAX_HORIZON, MAX_ITERATIONS,
                           MAX_SAMPLE_ELEMENTS, check_sizes, rollout_return, ICEMConfig, ICEMPlanner, colored_noise,
                           evaluations_per_step, make_planner, PLANNERS, bench_forward)

torch.set_num_threads(1)

def random_case(seed):
    "A random config, action dimension and box (some boxes tight, some with ends not representable in float32)."
    r = np.random.default_rng(seed)
    pop = int(r.integers(5, 80)); cfg = CEMConfig(pop, int(r.integers(1, pop + 1)), int(r.integers(1, 8)), int(r.integers(1, 5)),
                                                  smoothing=float(r.uniform(0, 0.9)), sampler=SAMPLERS[seed % 2],
                                                  init_std=None if seed % 3 else float(r.uniform(0.01, 5)))
    d = int(r.integers(1, 4))
    low = r.uniform(-3, 3, d); high = low + 10.0 ** r.uniform(-5, 1, d)
    return cfg, d, low, high, r

@pytest.mark.parametrize("seed", range(12))
def test_bounds_never_violated(seed):
    cfg, d, low, high, r = random_case(seed)
    pl, g, seen = CEMPlanner(cfg, d, low, high), torch.Generator().manual_seed(seed), []
    w = torch.from_numpy(r.normal(size=d)).float() * 10
    def obj(U):
        seen.append(U.clone())
        return (U * w).sum((1, 2)) + torch.sin(50 * U).sum((1, 2))  # pushes towards a corner, bumpy
    acts = torch.stack([pl.plan(obj, g) for _ in range(15)])
    lo64, hi64 = torch.from_numpy(low), torch.from_numpy(high)
    for Z in (torch.cat(seen), acts, pl.mean):
        assert ((Z >= pl.low) & (Z <= pl.high)).all()
        assert ((Z.double() >= lo64) & (Z.double() <= hi64)).all()  # inside the bounds as given, in float64 too
    assert acts.shape == (15, d) and acts.dtype == torch.float32

@pytest.mark.parametrize("sampler", SAMPLERS)
def test_same_seed_same_actions(sampler):
    cfg = replace(CEM_DEFAULTS["pendulum"], sampler=sampler)
    obj = lambda U: -((U - 1.3) ** 2).sum((1, 2)) + torch.cos(3 * U).sum((1, 2))
    def run(seed):
        pl, g = CEMPlanner(cfg, 1, -2.0, 2.0), torch.Generator().manual_seed(seed)
        return torch.stack([pl.plan(obj, g) for _ in range(3)])
    assert torch.equal(run(0), run(0))
    assert not torch.equal(run(0), run(1))

def test_warm_start_shift_and_state_dict():
    pl, g = CEMPlanner(CEMConfig(50, 5, 4, 2), 2, [-1.0, 0.0], [1.0, 2.0]), torch.Generator().manual_seed(0)
    obj = lambda U: -((U - torch.tensor([0.5, 1.5])) ** 2).sum((1, 2))
    a = pl.plan(obj, g)
    torch.testing.assert_close(a, pl.last_plan[0])
    torch.testing.assert_close(pl.state_dict()["mean"], torch.cat([pl.last_plan[1:], torch.tensor([[0.0, 1.0]])]))
    other = CEMPlanner(CEMConfig(50, 5, 4, 2), 2, [-1.0, 0.0], [1.0, 2.0]); other.load_state_dict(pl.state_dict())
    g2 = torch.Generator().set_state(g.get_state())
    assert torch.equal(other.plan(obj, g2), pl.plan(obj, g))
    pl.reset(); torch.testing.assert_close(pl.mean, torch.tensor([[0.0, 1.0]]).expand(4, 2))

def test_executes_elite_mean_not_best_sample():
    seen = []
    def two_peaks(U):
        seen.append(U.clone()); return -torch.minimum((U - 0.6).abs(), (U + 0.6).abs()).sum((1, 2))
    pl = CEMPlanner(CEMConfig(200, 10, 1, 1, smoothing=0.0), 1, -1.0, 1.0)
    act = pl.plan(two_peaks, torch.Generator().manual_seed(0))
    x, r = seen[0][:, 0, 0], two_peaks(seen[0])
    torch.testing.assert_close(act, x[torch.argsort(r, descending=True, stable=True)[:10]].mean().reshape(1))
    assert (act - x[r.argmax()]).abs() > 0.3

def test_lqr_first_action():
    dt, T = 0.1, 10
    A = np.array([[1.0, dt], [0.0, 1.0]]); B = np.array([[dt * dt / 2], [dt]]); Q = np.diag([1.0, 0.1]); R = np.array([[0.1]])
    P = np.zeros((2, 2))
    for _ in range(T):  # backward Riccati, cost on the next state, no terminal cost
        S = Q + P; K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A); P = A.T @ S @ (A - B @ K)
    x0 = np.array([1.0, 0.0]); u_star = -(K @ x0).item()
    At, Bt, Qt, Rt = (torch.tensor(m, dtype=torch.float32) for m in (A, B, Q, R))
    step = lambda s, a: s @ At.T + a @ Bt.T
    reward = lambda s, a, s2: -((s2 @ Qt) * s2).sum(-1) - ((a @ Rt) * a).sum(-1)
    pl = CEMPlanner(CEMConfig(500, 50, T, 20, min_var=1e-5), 1, -5.0, 5.0)
    u = pl.plan(lambda U: rollout_return(step, reward, torch.tensor(x0, dtype=torch.float32), U), torch.Generator().manual_seed(0))
    assert abs(u.item() - u_star) < 0.01, (u.item(), u_star)

def test_lqr_first_action_at_the_light_setting():
    "The sweeps' planner 100/10/20/3, warm-started over 10 MPC steps: off the optimum by a median 0.25-0.29 (seeds 0-11)."
    dt, T = 0.1, 20
    A = np.array([[1.0, dt], [0.0, 1.0]]); B = np.array([[dt * dt / 2], [dt]]); Q = np.diag([1.0, 0.1]); R = np.array([[0.1]])
    P = np.zeros((2, 2))
    for _ in range(T):
        S = Q + P; K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A); P = A.T @ S @ (A - B @ K)
    At, Bt, Qt, Rt = (torch.tensor(m, dtype=torch.float32) for m in (A, B, Q, R))
    step = lambda s, a: s @ At.T + a @ Bt.T
    reward = lambda s, a, s2: -((s2 @ Qt) * s2).sum(-1) - ((a @ Rt) * a).sum(-1)
    errors = []
    for seed, x0 in [(s, x) for s in range(3) for x in [(1.0, 0.0), (-0.8, 0.3), (0.3, -1.0), (0.0, 1.0), (-0.5, -0.5), (0.4, 0.4)]]:
        pl, g, x = CEMPlanner(CEMConfig(100, 10, 20, 3), 1, -5.0, 5.0), torch.Generator().manual_seed(seed), np.array(x0)
        for k in range(10):
            xt = torch.tensor(x, dtype=torch.float32)
            u = pl.plan(lambda U: rollout_return(step, reward, xt, U), g).item()
            if k: errors.append(abs(u + (K @ x).item()))
            x = A @ x + B[:, 0] * u
    assert 0.15 < np.median(errors) < 0.4, np.median(errors)

def test_rollout_scores_the_next_state():
    U = torch.tensor([[[1.0], [2.0]]])
    for batched in (True, False):
        out = rollout_return(lambda s, a: s + a, lambda s, a, s2: -(s2 ** 2).sum(-1), torch.zeros(1), U, batched_reward=batched)
        assert out.tolist() == [-10.0]  # s1 = 1, s2 = 3: -(1 + 9); the current state would give -(0 + 1)

@pytest.mark.parametrize("kw, match", [
    (dict(popsize=0), "`popsize` must be a positive integer"), (dict(popsize=3.0), "`popsize` must be a positive integer"),
    (dict(elites=0), "`elites` must be a positive integer"), (dict(popsize=5, elites=6), "`elites` must be <= `popsize`"),
    (dict(horizon=0), "`horizon` must be a positive integer"), (dict(iterations=True), "`iterations` must be a positive integer"),
    (dict(smoothing=1.0), "`smoothing` must be a number in"), (dict(smoothing=-0.5), "`smoothing` must be a number in"),
    (dict(init_std=0.0), "`init_std` must be None or a finite number > 0"), (dict(min_var=-1.0), "`min_var` must be a finite number >= 0"),
    (dict(sampler="normal"), "`sampler` must be one of")])
def test_config_errors_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match): CEMConfig(**kw)

def test_planner_errors_name_the_argument():
    cfg, g = CEMConfig(10, 2, 3, 1), torch.Generator()
    with pytest.raises(ValueError, match="`act_dim` must be a positive integer"): CEMPlanner(cfg, 0, -1, 1)
    with pytest.raises(ValueError, match="`low` must be < `high`"): CEMPlanner(cfg, 2, [0, 0], [1, 0])
    with pytest.raises(ValueError, match=r"`low` must be a number or have shape \(2,\)"): CEMPlanner(cfg, 2, [0, 0, 0], 1)
    with pytest.raises(ValueError, match="`high` must be finite"): CEMPlanner(cfg, 1, 0, np.nan)
    with pytest.raises(TypeError, match="`config` must be a CEMConfig"): CEMPlanner(None, 1, -1, 1)
    pl = CEMPlanner(cfg, 1, -1, 1)
    with pytest.raises(ValueError, match=r"`objective` must return one return per sequence, shape \(10,\), got shape \(10, 3\)"):
        pl.plan(lambda U: U.sum(2), g)
    with pytest.raises(TypeError, match="`generator` must be a torch.Generator"): pl.plan(lambda U: U.sum((1, 2)), 123)
    with pytest.raises(ValueError, match=r"`d\['mean'\]` must have shape \(3, 1\)"): pl.load_state_dict({"mean": torch.zeros(3)})
    with pytest.raises(ValueError, match=r"`actions` must have shape \(P, T, d_a\)"):
        rollout_return(lambda s, a: s, lambda s, a, s2: s2.sum(-1), torch.zeros(1), torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"`reward` must return shape \(4, 2\)"):
        rollout_return(lambda s, a: s, lambda s, a, s2: s2, torch.zeros(1), torch.zeros(4, 2, 1))


# ------------------------------------------------------------------ faults and bad input: the objective's returns
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_float64_returns_ranked_in_float64_not_cast_to_the_planner_dtype(dtype):
    "A return offset of 1e8 made a float32 planner tie every sequence (it picked 0.029 where the optimum is 0.5)."
    obj = lambda U: 1e8 - ((U.double() - 0.5) ** 2).sum((1, 2))
    u = CEMPlanner(CEMConfig(500, 50, 5, 5), 1, -1.0, 1.0, dtype=dtype).plan(obj, torch.Generator().manual_seed(0))
    assert abs(u.item() - 0.5) < 0.02, u
    np_obj = lambda U: 1e8 - ((U.double().numpy() - 0.5) ** 2).sum((1, 2))   # a numpy float64 array, too
    u = CEMPlanner(CEMConfig(500, 50, 5, 5), 1, -1.0, 1.0, dtype=dtype).plan(np_obj, torch.Generator().manual_seed(0))
    assert abs(u.item() - 0.5) < 0.02, u

def test_all_nan_returns_raise_instead_of_acting():
    pl, g = CEMPlanner(CEMConfig(10, 2, 3, 1), 1, -1, 1), torch.Generator()
    for bad in (torch.full((10,), math.nan), torch.full((10,), -math.inf), torch.tensor([math.nan] * 5 + [-math.inf] * 5)):
        with pytest.raises(ValueError, match="`objective` returned no finite return: all 10 are NaN or -inf"):
            pl.plan(lambda U: bad, g)

def test_some_nan_returns_rank_last():
    pl = CEMPlanner(CEMConfig(10, 9, 1, 1, smoothing=0.0), 1, -1, 1)
    seen = []
    def obj(U):
        seen.append(U.clone()); return torch.where(torch.arange(10) == 9, math.nan, torch.zeros(10, dtype=torch.float64))
    act = pl.plan(obj, torch.Generator().manual_seed(0))
    torch.testing.assert_close(act, seen[0][:9, 0].mean(0))   # the NaN sequence (the last) is the one left out

def test_plus_inf_return_is_an_error():
    pl, g = CEMPlanner(CEMConfig(10, 2, 3, 1), 1, -1, 1), torch.Generator()
    with pytest.raises(ValueError, match=r"`objective` returned \+inf for 2 of 10 sequences"):
        pl.plan(lambda U: torch.tensor([math.inf, math.inf] + [0.0] * 8), g)

@pytest.mark.parametrize("dtype", [torch.complex64, torch.complex128])
def test_complex_returns_refused(dtype):
    pl, g = CEMPlanner(CEMConfig(10, 2, 3, 1), 1, -1, 1), torch.Generator()
    with pytest.raises(TypeError, match="`objective` must return real returns, got torch.complex"):
        pl.plan(lambda U: torch.zeros(10, dtype=dtype), g)
    with pytest.raises(TypeError, match="`objective` must return real returns"):
        pl.plan(lambda U: np.zeros(10, dtype=complex), g)

def test_objective_returning_none_is_a_clear_error():
    pl, g = CEMPlanner(CEMConfig(10, 2, 3, 1), 1, -1, 1), torch.Generator()
    with pytest.raises(TypeError, match="`objective` must return 10 returns \\(a tensor or array\\), got None"):
        pl.plan(lambda U: None, g)
    with pytest.raises(TypeError, match="`objective` must return 10 numbers, got list of <U"):
        pl.plan(lambda U: ["x"] * 10, g)
    with pytest.raises(TypeError, match="`objective` must return numbers, got torch.bool"):
        pl.plan(lambda U: torch.ones(10, dtype=torch.bool), g)

def test_integer_returns_rank_exactly():
    pl = CEMPlanner(CEMConfig(10, 1, 1, 1, smoothing=0.0), 1, -1, 1)
    seen = []
    def obj(U): seen.append(U.clone()); return torch.arange(10) + 2 ** 60   # distinct only in int64, not in float64
    act = pl.plan(obj, torch.Generator().manual_seed(0))
    torch.testing.assert_close(act, seen[0][9, 0])

# ------------------------------------------------------------------ sizes a setting can make explode
@pytest.mark.parametrize("kw, match", [
    (dict(horizon=10 ** 9), r"`horizon` must be <= 1000 \(MAX_HORIZON\), got 1000000000"),
    (dict(iterations=10 ** 9), r"`iterations` must be <= 1000 \(MAX_ITERATIONS\)"),
    (dict(popsize=10 ** 9, elites=5), r"`popsize` \* `horizon` \* act_dim = 1000000000 \* 30 \* 1"),
    (dict(popsize=600_000, horizon=30, elites=5), r"must be <= 16,777,216 \(MAX_SAMPLE_ELEMENTS\)")])
def test_huge_sizes_refused_before_any_work(kw, match):
    with pytest.raises(ValueError, match=match): CEMConfig(**kw)

def test_sample_tensor_cap_counts_the_action_dimension():
    cfg = CEMConfig(popsize=100_000, elites=10, horizon=30)    # 3M elements for one action dimension: allowed
    assert cfg.popsize * cfg.horizon <= MAX_SAMPLE_ELEMENTS
    with pytest.raises(ValueError, match=r"100000 \* 30 \* 7 = 21,000,000 must be <= 16,777,216"): CEMPlanner(cfg, 7, -1, 1)
    CEMPlanner(cfg, 5, -1, 1)   # 15M: allowed

def test_horizon_bounded_by_the_tasks_episode_length():
    with pytest.raises(ValueError, match=r"`cem.horizon` must be <= 150 \(the task's episode length\), got 200"):
        check_sizes(CEMConfig(horizon=200), 1, max_horizon=150, prefix="cem.")
    check_sizes(CEMConfig(horizon=150), 1, max_horizon=150)
    for bad in (0, 2.5, True):
        with pytest.raises(ValueError, match="`max_horizon` must be None or a positive integer"): check_sizes(CEMConfig(), 1, max_horizon=bad)
    assert MAX_HORIZON >= 200 and MAX_ITERATIONS >= 20   # every task's episode and the LQR check's iterations fit


# ------------------------------------------------------------------ iCEM
@pytest.mark.parametrize("beta", [0.0, 1.0, 2.0, 2.5])
def test_colored_noise_power_spectrum_and_unit_variance(beta):
    x = colored_noise(beta, 3000, 64, 1, torch.Generator().manual_seed(1))[..., 0]
    power = (torch.fft.rfft(x, dim=1).abs() ** 2).mean(0)[1:32]
    slope = np.polyfit(np.log(np.arange(1, 32)), np.log(power.numpy()), 1)[0]
    assert abs(slope + beta) < 0.06, slope
    assert (x.var(0) - 1).abs().max() < 0.1 and x.mean(0).abs().max() < 0.1

@pytest.mark.parametrize("T", [1, 2, 5, 6])
def test_colored_noise_short_horizons(T):
    x = colored_noise(2.0, 20000, T, 3, torch.Generator().manual_seed(0))
    assert x.shape == (20000, T, 3) and x.dtype == torch.float64
    assert (x.var(0) - 1).abs().max() < 0.05

def icem_random_case(seed):
    r = np.random.default_rng(100 + seed)
    pop = int(r.integers(5, 60)); k = int(r.integers(1, pop + 1))
    cfg = ICEMConfig(pop, k, int(r.integers(1, 8)), int(r.integers(1, 5)), smoothing=float(r.uniform(0, 0.9)),
                     noise_beta=float(r.uniform(0, 3)), decay=float(r.uniform(1, 2)), keep_elites=float(r.uniform(0, 1)),
                     execute=("best", "mean")[seed % 2], init_std=None if seed % 3 else float(r.uniform(0.01, 5)))
    d = int(r.integers(1, 4))
    low = r.uniform(-3, 3, d); high = low + 10.0 ** r.uniform(-5, 1, d)
    return cfg, d, low, high, r

@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("seed", range(6))
def test_icem_bounds_never_violated(seed, dtype):
    cfg, d, low, high, r = icem_random_case(seed)
    pl, g, seen = ICEMPlanner(cfg, d, low, high, dtype=dtype), torch.Generator().manual_seed(seed), []
    w = torch.from_numpy(r.normal(size=d)).to(dtype) * 10
    def obj(U):
        seen.append(U.clone()); return (U * w).sum((1, 2)) + torch.sin(50 * U).sum((1, 2))
    acts = torch.stack([pl.plan(obj, g) for _ in range(12)])
    lo64, hi64 = torch.from_numpy(low), torch.from_numpy(high)
    for Z in (torch.cat(seen), acts, pl.mean, pl.kept):
        assert Z.dtype == dtype and ((Z >= pl.low) & (Z <= pl.high)).all()
        assert ((Z.double() >= lo64) & (Z.double() <= hi64)).all()

def test_icem_evaluations_counted_as_the_objective_sees_them():
    for cfg in [ICEMConfig(), ICEMConfig(50, 20, 5, 4), ICEMConfig(30, 7, 4, 2, keep_elites=0.0)]:
        sizes = []
        pl, g = ICEMPlanner(cfg, 2, -1, 1), torch.Generator().manual_seed(0)
        obj = lambda U: (sizes.append(len(U)), -(U ** 2).sum((1, 2)))[1]
        pl.plan(obj, g); first = sum(sizes); sizes.clear()
        pl.plan(obj, g)
        assert sum(sizes) == pl.last_info["evaluations"] == evaluations_per_step(cfg) == pl.evaluations_per_step
        assert first == evaluations_per_step(cfg) - cfg.kept      # the very first step has no elites of a previous step
    pl = CEMPlanner(CEMConfig(20, 4, 3, 4, min_var=0.0), 1, -1, 1)
    pl.plan(lambda U: -(U ** 2).sum((1, 2)), torch.Generator())
    assert pl.last_info["evaluations"] == evaluations_per_step(pl.config) == pl.evaluations_per_step == 80

def test_icem_keeps_elites_and_never_loses_the_best():
    best = []
    def obj(U):
        r = -((U - 0.3) ** 2).sum((1, 2)); best.append(r.max().item()); return r
    pl, g = ICEMPlanner(ICEMConfig(40, 8, 6, 5), 1, -1, 1), torch.Generator().manual_seed(0)
    for _ in range(3): pl.plan(obj, g)
    for step in range(3):
        b = best[5 * step:5 * step + 5]
        assert all(b[i] <= b[i + 1] for i in range(4)), b
    assert pl.kept.shape == (2, 6, 1) and torch.equal(pl.kept[:, -1], torch.zeros(2, 1))

def test_icem_same_seed_same_actions_and_resume():
    obj = lambda U: -((U - 0.4) ** 2).sum((1, 2)) + torch.cos(3 * U).sum((1, 2))
    def run(seed):
        pl, g = ICEMPlanner(ICEMConfig(30, 5, 5, 3), 1, -2.0, 2.0), torch.Generator().manual_seed(seed)
        return torch.stack([pl.plan(obj, g) for _ in range(3)])
    assert torch.equal(run(0), run(0)) and not torch.equal(run(0), run(1))
    pl, g = ICEMPlanner(ICEMConfig(30, 5, 5, 3), 1, -2.0, 2.0), torch.Generator().manual_seed(2)
    pl.plan(obj, g)
    other = ICEMPlanner(ICEMConfig(30, 5, 5, 3), 1, -2.0, 2.0); other.load_state_dict(pl.state_dict())
    g2 = torch.Generator().set_state(g.get_state())
    assert torch.equal(other.plan(obj, g2), pl.plan(obj, g))

def test_icem_lqr_warm_started_at_its_default():
    "iCEM 100/10/30/3 as MPC on the double integrator: warm median |u0 - u*| 0.30-0.40 over seeds 0-11."
    dt, T = 0.1, 30
    A = np.array([[1.0, dt], [0.0, 1.0]]); B = np.array([[dt * dt / 2], [dt]]); Q = np.diag([1.0, 0.1]); R = np.array([[0.1]])
    P = np.zeros((2, 2))
    for _ in range(T):
        S = Q + P; K = np.linalg.solve(R + B.T @ S @ B, B.T @ S @ A); P = A.T @ S @ (A - B @ K)
    At, Bt, Qt, Rt = (torch.tensor(m, dtype=torch.float32) for m in (A, B, Q, R))
    step = lambda s, a: s @ At.T + a @ Bt.T
    reward = lambda s, a, s2: -((s2 @ Qt) * s2).sum(-1) - ((a @ Rt) * a).sum(-1)
    errors = []
    for seed, x0 in [(s, x) for s in range(3) for x in [(1.0, 0.0), (-0.8, 0.3), (0.3, -1.0), (0.0, 1.0), (-0.5, -0.5), (0.4, 0.4)]]:
        pl, g, x = ICEMPlanner(ICEMConfig(), 1, -5.0, 5.0), torch.Generator().manual_seed(seed), np.array(x0)
        for k in range(10):
            xt = torch.tensor(x, dtype=torch.float32)
            u = pl.plan(lambda U: rollout_return(step, reward, xt, U), g).item()
            if k: errors.append(abs(u + (K @ x).item()))
            x = A @ x + B[:, 0] * u
    assert 0.15 < np.median(errors) < 0.55, np.median(errors)

@pytest.mark.parametrize("kw, match", [
    (dict(popsize=5, elites=6), r"`elites` must be <= `popsize` \(5\)"), (dict(elites=0), "`elites` must be a positive integer"),
    (dict(keep_elites=1.01), r"`keep_elites` must be a fraction in \[0, 1\]"), (dict(keep_elites=None), "`keep_elites` must be a fraction"),
    (dict(decay=0.5), "`decay` must be a finite number >= 1"), (dict(decay=math.nan), "`decay` must be a finite number >= 1"),
    (dict(noise_beta=-0.1), "`noise_beta` must be a finite number >= 0"), (dict(noise_beta=math.inf), "`noise_beta` must be"),
    (dict(smoothing=1.0), r"`smoothing` must be a number in \[0, 1\)"), (dict(execute="median"), "`execute` must be one of"),
    (dict(horizon=2000), r"`horizon` must be <= 1000"), (dict(iterations=5000), r"`iterations` must be <= 1000")])
def test_icem_config_errors_name_the_field(kw, match):
    with pytest.raises(ValueError, match=match): ICEMConfig(**kw)

def test_icem_non_finite_objective_is_an_error_before_acting():
    pl, g = ICEMPlanner(ICEMConfig(20, 4, 3, 2), 1, -1, 1), torch.Generator()
    with pytest.raises(ValueError, match="no finite return: all 20 are NaN or -inf"): pl.plan(lambda U: torch.full((len(U),), math.nan), g)
    with pytest.raises(ValueError, match=r"\+inf for 1 of 20"): pl.plan(lambda U: torch.where(torch.arange(len(U)) == 0, math.inf, 0.0), g)
    with pytest.raises(TypeError, match="got None"): pl.plan(lambda U: None, g)
    with pytest.raises(TypeError, match="`objective` must be callable"): pl.plan(3, g)
    torch.testing.assert_close(pl.mean, torch.zeros(3, 1))   # nothing was planned: the warm start is untouched

def test_make_planner_by_name():
    assert set(PLANNERS) == {"cem", "icem"}
    pl = make_planner("icem", dict(popsize=30, elites=3, horizon=4, iterations=2), 2, [-1, 0], [1, 2], dtype=torch.float64)
    assert isinstance(pl, ICEMPlanner) and pl.config == ICEMConfig(30, 3, 4, 2) and pl.dtype == torch.float64
    assert isinstance(make_planner("cem", CEM_DEFAULTS["pendulum"], 1, -2, 2), CEMPlanner)
    with pytest.raises(ValueError, match="`planner` must be one of"): make_planner("CEM", {}, 1, -1, 1)
    with pytest.raises(TypeError, match="planner 'cem' needs a CEMConfig"): make_planner("cem", ICEMConfig(), 1, -1, 1)

def test_bench_forward_reports_rates():
    r = bench_forward(20, 3, 2, hidden=16, layers=2, repeats=1, number=2, square=32)
    assert r["net_gflops"] > 0 and r["bare_gflops"] > 0 and r["square_gflops"] > 0 and r["net_over_bare"] > 0
    with pytest.raises(ValueError, match="`layers` must be a positive integer"): bench_forward(layers=0)

# --- the planner comparison's reading (planner_table) and its decision rule (choose_planner), on fresh run folders ---
import json
from ksrl.planning import read_planner_run, planner_runs, planner_table, pooled_sd, choose_planner, PAPER_CEM

def write_run(root, task, variant, seed, returns, evaluations, episodes=None, plan_s=3.0, steps=150, planner="cem"):
    "A run folder: metrics.csv (episode 0 random, then `returns`), config.json planning `episodes` episodes."
    d = root / task / variant / f"s{seed}"
    d.mkdir(parents=True)
    rows = ["episode,return,dictionary_size,plan_s,steps,evaluations", f"0,-5.0,10,0.0,{steps},0.0"]
    rows += [f"{k},{r},10,{plan_s},{steps},{evaluations}" for k, r in enumerate(returns, 1)]
    (d / "metrics.csv").write_text("\n".join(rows) + "\n")
    cfg = dict(episodes=episodes or len(returns), seed=seed, planner=planner,
               **{planner: dict(popsize=40, elites=4, horizon=25, iterations=3)})
    (d / "config.json").write_text(json.dumps(dict(config=cfg, commit="x")))
    return d

def test_read_planner_run_finished_and_statistics(tmp_path):
    d = write_run(tmp_path, "t", "v", 3, [1, 2, 3, 4, 5, 6, 7], 126.5, plan_s=1.5, steps=150)
    r = read_planner_run(d)
    assert r["finished"] and r["seed"] == 3 and r["done"] == 7 and r["mean"] == 4 and r["last5"] == 5
    assert r["evaluations"] == 126.5 and r["plan_ms"] == [10.0] * 7 and r["horizon"] == 25
    part = write_run(tmp_path, "t", "v", 4, [1, 2], 126, episodes=7)               # 2 of 7 episodes: not finished
    assert not read_planner_run(part)["finished"] and read_planner_run(part)["done"] == 2
    gap = write_run(tmp_path, "t", "v", 5, [1, 2, 3], 126)                         # episode 2 missing
    (gap / "metrics.csv").write_text("\n".join(l for l in (gap / "metrics.csv").read_text().splitlines()
                                               if not l.startswith("2,")) + "\n")
    assert not read_planner_run(gap)["finished"]
    (gap / "config.json").unlink()
    assert read_planner_run(gap) is None and read_planner_run(tmp_path / "nowhere") is None

def test_planner_table_counts_finished_runs_only(tmp_path):
    for s, m in enumerate((10, 20)): write_run(tmp_path, "t", PAPER_CEM, s, [m] * 4, 2000, plan_s=s + 1)
    write_run(tmp_path, "t", PAPER_CEM, 2, [0] * 2, 2000, episodes=4)              # still running
    write_run(tmp_path, "u", "icem-50", 0, [1.0] * 4, 126, planner="icem")
    table = planner_table(tmp_path, expected={"t": ["icem-50", PAPER_CEM], "w": [PAPER_CEM]})
    assert list(table) == ["t", "w", "u"]
    ref, missing = table["t"]
    assert ref["variant"] == PAPER_CEM and ref["seeds"] == [0, 1] and ref["seed_means"] == [10, 20]
    assert ref["mean"] == 15 and ref["last5"] == 15
    assert abs(ref["sd"] - math.sqrt(50)) < 1e-12 and ref["running"] == [(2, 2, 4)]
    assert ref["settings"] == (40, 4, 25, 3) and ref["evaluations"] == 2000
    assert ref["plan_ms"] == 1e3 * 1.5 / 150                                       # median over both seeds' episodes
    assert missing["variant"] == "icem-50" and missing["seeds"] == [] and math.isnan(missing["mean"])
    assert table["w"][0]["seeds"] == [] and table["u"][0]["planner"] == "icem" and math.isnan(table["u"][0]["sd"])
    assert set(planner_runs(tmp_path)) == {"t", "u"}

def test_pooled_sd():
    assert abs(pooled_sd([1, 3], [10, 14, 18]) - math.sqrt((2 + 32) / 3)) < 1e-12
    assert pooled_sd([5.0], [7.0, 7.0]) == 0
    assert math.isnan(pooled_sd([5.0], [7.0])) and math.isnan(pooled_sd([], [1, 2, 3]))

def rows_for(ref_means, ref_evals, **variants):
    "Table rows: the paper CEM's seeds `ref_means`, then name=(seed means, evaluations)."
    def row(name, means, ev):
        return dict(variant=name, seeds=list(range(len(means))), seed_means=list(means), evaluations=ev,
                    mean=float(np.mean(means)) if means else math.nan)
    return [row(PAPER_CEM, ref_means, ref_evals)] + [row(k, m, e) for k, (m, e) in variants.items()]

def test_choose_planner_the_cheapest_that_keeps_the_return():
    # bar: 105 - pooled sd of (100, 110) and the variant's seeds
    rows = rows_for([100, 110], 3000, light=([104, 106], 300), tiny=([99, 101], 100), costly=([120, 130], 1001),
                    edge=([120, 130], 1000), low=([80, 82], 50))
    c = choose_planner(rows)
    assert c["decided"] and c["choice"] == "tiny" and "100 evaluations" in c["reason"]
    ch = c["checks"]
    assert ch["tiny"]["keeps"] and abs(ch["tiny"]["threshold"] - (105 - math.sqrt(26))) < 1e-12   # 99.9 <= 100
    assert ch["edge"]["qualifies"] and not ch["costly"]["cheap"] and ch["costly"]["keeps"]       # 1000 = 3000 / 3
    assert not ch["low"]["keeps"] and not ch["low"]["qualifies"]
    one = choose_planner(rows_for([100, 110], 3000, one=([101], 10)))   # 1 + 2 seeds: the reference's spread alone
    assert one["choice"] == "one" and abs(one["checks"]["one"]["threshold"] - (105 - math.sqrt(50))) < 1e-12
    rows2 = rows_for([100, 110], 3000, tiny=([97, 99], 100), light=([104, 106], 300))            # 98 < 105 - 5.10
    assert choose_planner(rows2)["choice"] == "light"
    tie = rows_for([100, 110], 3000, a=([104, 106], 300), b=([108, 110], 300))
    assert choose_planner(tie)["choice"] == "b"

def test_choose_planner_keeps_the_paper_cem_when_nothing_qualifies_or_it_has_not_run():
    none = choose_planner(rows_for([100, 110], 3000, low=([50, 60], 100), costly=([200, 210], 2000)))
    assert none["decided"] and none["choice"] == PAPER_CEM and "no variant" in none["reason"]
    norun = [r for r in rows_for([], math.nan, v=([1, 2], 10)) if r["variant"] != PAPER_CEM]
    c = choose_planner(norun)
    assert not c["decided"] and c["choice"] == PAPER_CEM and "not run" in c["reason"] and c["checks"] == {}
    notrun_row = rows_for([], math.nan, v=([1, 2], 10))                                          # a row with no seeds
    assert not choose_planner(notrun_row)["decided"]
    for bad in (0, 1.5, "1/3", None):
        with pytest.raises(ValueError, match="`share` must be in"): choose_planner(notrun_row, share=bad)

def test_the_planning_benchmark_runs_as_a_command(tmp_path):
    "`python -m ksrl.bench planning --quick` runs (main is called once every benchmark is defined) and writes its rows."
    import json, os, subprocess, sys
    out = tmp_path / "planning.json"
    r = subprocess.run([sys.executable, "-m", "ksrl.bench", "planning", "--quick", "--json", str(out)],
                       capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"}, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = json.loads(out.read_text())["results"]
    assert [(x["env"], x["threads"], x["load"]) for x in rows] == [("cartpole", 1, "idle"), ("cartpole", 2, "idle")]
    assert all(x["plan_ms"] > 0 and x["bare_ms"] > 0 for x in rows)

@pytest.mark.parametrize("make", [lambda: CEMPlanner(CEMConfig(50, 5, 4, 3), 2, -1, 1),
                                  lambda: ICEMPlanner(ICEMConfig(50, 5, 4, 3), 2, -1, 1)])
def test_keep_executes_the_warm_start_when_nothing_is_finite(make):
    pl, g = make(), torch.Generator().manual_seed(5)
    pl.plan(lambda U: -((U - 0.4) ** 2).sum((1, 2)), g)     # a first step leaves a warm start away from the middle
    warm = pl.mean.clone()
    assert warm.abs().max() > 0.1
    u = pl.plan(lambda U: torch.full((len(U),), -math.inf), g, none_finite="keep")
    torch.testing.assert_close(u, warm[0])
    assert pl.last_info["nonfinite"] == pl.last_info["evaluations"]
    with pytest.raises(ValueError, match="no finite return"): pl.plan(lambda U: torch.full((len(U),), math.nan), g)
