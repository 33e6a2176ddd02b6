"Tests of ksrl.envs: the four environments of the paper and their batched reward functions."
import copy, os
os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np, pytest, torch
import gymnasium
from gymnasium.utils.env_checker import check_env
import ksrl.envs as E
from ksrl.envs import mujoco  # imported by ksrl.envs, which falls back to physics-only if MUJOCO_GL is broken

NAMES = ["cartpole", "pendulum", "reacher", "pusher"]
IDS = {"cartpole": "ksrl/CartPole-v0", "pendulum": "ksrl/PendulumSwingUp-v0",
       "reacher": "ksrl/Reacher7DOF-v0", "pusher": "ksrl/Pusher7DOF-v0"}
DIMS = {"cartpole": (4, 1, 200), "pendulum": (3, 1, 200), "reacher": (17, 7, 150), "pusher": (20, 7, 150)}

def rollout(name, seed, steps, scale=1.0, **kw):
    "s, a, s_next, r of `steps` random-action steps (actions from `scale` x the bounds)."
    t, rng = E.ENVS[name], np.random.default_rng(seed)
    env = E.make_env(name, **kw); obs, _ = env.reset(seed=seed)
    S, A, S2, R = [], [], [], []
    for _ in range(steps):
        a = rng.uniform(scale * t.action_low, scale * t.action_high, t.act_dim)
        obs2, r, term, trunc, _ = env.step(a)
        S.append(obs); A.append(a); S2.append(obs2); R.append(r); obs = obs2
    env.close()
    return tuple(map(np.array, (S, A, S2, R)))

@pytest.mark.parametrize("name", NAMES)
def test_registered_with_spaces_and_horizon(name):
    d_s, d_a, H = DIMS[name]
    assert IDS[name] in gymnasium.registry and E.ENVS[name].id == IDS[name]
    env = gymnasium.make(IDS[name])
    assert env.spec.max_episode_steps == H
    assert env.observation_space.shape == (d_s,) and env.action_space.shape == (d_a,)
    obs, _ = env.reset(seed=0); env.action_space.seed(0)
    assert obs.shape == (d_s,) and env.observation_space.contains(obs)
    n = 0
    while True:
        *_, term, trunc, _ = env.step(env.action_space.sample()); n += 1
        if term or trunc: break
    assert n == H and not term
    env.close()

@pytest.mark.parametrize("name", NAMES)
def test_check_env(name):
    env = E.ENVS[name].env_class()
    check_env(env, skip_render_check=True)
    env.close()

@pytest.mark.parametrize("name", NAMES)
def test_seeding(name):
    a, *_ = rollout(name, 11, 15); b, *_ = rollout(name, 11, 15); c, *_ = rollout(name, 12, 15)
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 1e-3

def upto_first_failure(name, s, a, s2, r):
    "Transitions up to and including the cart-pole's first failure (where the Markov batched reward stops equalling it)."
    if name != "cartpole": return s, a, s2, r
    n = int(np.argmin(r)) + 1 if (r == 0).any() else len(r)
    assert (r[n:] == 0).all()  # absorbing failure
    return s[:n], a[:n], s2[:n], r[:n]

@pytest.mark.parametrize("noise", [0.0, 0.01])
@pytest.mark.parametrize("name", NAMES)
def test_batched_reward_equals_step_reward(name, noise):
    s, a, s2, r = rollout(name, 3, 60, scale=2.0, noise_std=noise)  # scale 2: clipping is exercised too
    if name == "cartpole":  # compare only up to the first failure, and make sure there is one
        assert (r == 0).any() and r[0] == 1
        s, a, s2, r = upto_first_failure(name, s, a, s2, r)
    got = E.reward_fn(name)(torch.from_numpy(s), torch.from_numpy(a), torch.from_numpy(s2))
    assert got.shape == r.shape and got.dtype == torch.float64
    np.testing.assert_allclose(got.numpy(), r, rtol=1e-10, atol=1e-10)
    got32 = E.reward_fn(name)(*(torch.from_numpy(x).float() for x in (s, a, s2)))
    np.testing.assert_allclose(got32.numpy(), r, rtol=1e-4, atol=1e-4 * np.abs(r).max())

def test_cartpole_planning_reward_is_smooth_and_reported():
    env = E.make_env("cartpole"); obs, _ = env.reset(seed=0)
    obs2, r, *_, info = env.step(np.array([0.2]))
    plan = E.reward_fn("cartpole", planning=True)
    assert plan is E.cartpole_planning_reward and E.reward_fn("cartpole") is E.cartpole_reward
    np.testing.assert_allclose(plan(torch.tensor(obs), torch.tensor([0.2]), torch.tensor(obs2)).item(),
                               np.cos(obs2[2]) - 0.01 * obs2[0] ** 2, rtol=1e-12)
    np.testing.assert_allclose(info["planning_reward"], np.cos(obs2[2]) - 0.01 * obs2[0] ** 2, rtol=1e-12)
    assert E.cartpole_reward(torch.zeros(4), torch.zeros(1), torch.tensor([2.5, 0, 0, 0.0])).item() == 0.0
    assert E.cartpole_reward(torch.zeros(4), torch.zeros(1), torch.tensor([0, 0, 2 * np.pi, 0.0])).item() == 0.0  # fell, spun round
    assert E.cartpole_reward(torch.zeros(4), torch.zeros(1), torch.tensor([2.3, 0, -0.2, 0.0])).item() == 1.0

def test_cartpole_failure_is_absorbing():
    env = E.make_env("cartpole", noise_std=0.0); _, info = env.reset(seed=0)
    inner = env.unwrapped; assert info["failed"] is False and not inner.failed
    inner.state = np.array([0.0, 0.0, 0.2, 0.0])  # theta 11.5 deg, falling: a few steps until it leaves 12 deg
    rews = []
    while not inner.failed: rews.append(env.step(np.zeros(1))[1])
    assert rews[-1] == 0.0 and set(rews[:-1]) == {1.0} and len(rews) > 1  # the step that first leaves scores 0
    inner.state = np.zeros(4)  # back inside, upright and at rest (stays there with no noise and no force)
    for _ in range(10):
        s2, r, term, trunc, info = env.step(np.zeros(1))
        assert r == 0.0 and info["failed"] and not term and inner.inside(s2)
        assert E.cartpole_reward(np.zeros(4), np.zeros(1), s2).item() == 1.0  # the Markov function cannot know
    _, info = env.reset(seed=0); assert not info["failed"] and env.step(np.zeros(1))[1] == 1.0

def test_cartpole_step_reward_counts_steps_before_first_failure():
    for seed in range(5):
        s, a, s2, r = rollout("cartpole", seed, 200, noise_std=0.01)
        inside = E.cartpole_reward(s, a, s2).numpy()
        n = int(np.argmin(inside)) if (inside == 0).any() else len(inside)
        np.testing.assert_array_equal(r, (np.arange(len(r)) < n).astype(float))

@pytest.mark.parametrize("name", NAMES)
def test_noise_std_is_checked(name):
    cls = E.ENVS[name].env_class
    for bad in ["0.01", None, True, False, np.bool_(True), 1j]:
        with pytest.raises(TypeError, match="`noise_std` must be a real number"): cls(noise_std=bad)
    for bad in [-0.01, float("nan"), float("inf")]:
        with pytest.raises(ValueError, match="`noise_std` must be finite and >= 0"): cls(noise_std=bad)
    for ok in [0, 0.02, np.float32(0.02), np.int64(1)]:
        env = cls(noise_std=ok); assert type(env.noise_std) is float and env.noise_std == float(ok); env.close()

@pytest.mark.parametrize("model,site", [(E.reacher_model(), "fingertip"), (E.pusher_model(), "tip")], ids=["reacher", "pusher"])
def test_torch_forward_kinematics_equals_mujoco(model, site):
    fk, data, rng = E.ArmKinematics(model, site), mujoco.MjData(model), np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (100, 7))
    got = fk(torch.from_numpy(q)).numpy()
    got32 = fk(torch.from_numpy(q).float()).numpy()
    for i in range(len(q)):
        data.qpos[:7] = q[i]; mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(got[i], data.site(site).xpos, atol=1e-6)
        np.testing.assert_allclose(got32[i], data.site(site).xpos, atol=1e-5)

def test_reacher_reward_uses_forward_kinematics_in_batches():
    z = dict(dtype=torch.float64)
    out = E.reward_fn("reacher")(torch.zeros(17, **z), torch.zeros(4, 30, 7, **z), torch.zeros(4, 30, 17, **z))
    tip = np.array([0.921, 0.0, 0.0])  # q = 0: the arm stretched along +x from the origin, goal at 0
    np.testing.assert_allclose(out.numpy(), np.full((4, 30), -tip @ tip), rtol=1e-12)

RANDOM_BANDS = {"cartpole": (5, 60), "pendulum": (-2100, -1500), "reacher": (-2000, -1200), "pusher": (-450, -200)}

@pytest.mark.parametrize("name", NAMES)
def test_random_policy_return_order(name):
    R = E.random_returns(name, episodes=3, seed=7)
    lo, hi = RANDOM_BANDS[name]
    assert lo < R.mean() < hi, (name, R)

def _push(contact, steps=150):
    env = E.PusherEnv()
    if not contact:
        env.model = copy.copy(env.model); env.model.geom_contype[env.model.body("object").geomadr[0]] = 0
        env.data = mujoco.MjData(env.model)
    start, _ = env.reset(seed=0); obs = start
    jac = np.zeros((3, env.model.nv))
    for _ in range(steps):
        mujoco.mj_jacSite(env.model, env.data, jac, None, env.model.site("tip").id)
        obs, *_ = env.step(np.clip(jac[:, :7].T @ (20 * (obs[17:20] - obs[14:17])) - 0.5 * obs[7:14], -2, 2))
    return np.linalg.norm(obs[17:19] - start[17:19])

def test_pusher_object_is_moved_by_contact():
    assert _push(contact=True) > 0.01
    assert _push(contact=False) < 1e-9
    env = E.PusherEnv(); obs, _ = env.reset(seed=0)
    for _ in range(30): obs2, *_ = env.step(np.zeros(7))
    np.testing.assert_allclose(obs2[17:20], obs[17:20], atol=1e-12)  # no push, no motion

@pytest.mark.parametrize("name", NAMES)
def test_bad_actions(name):
    env = E.make_env(name, seed=0); d_a = DIMS[name][1]
    with pytest.raises(ValueError, match=rf"`action` must have shape \({d_a},\)"): env.step(np.zeros(d_a + 1))
    with pytest.raises(ValueError, match="`action` must be finite"): env.step(np.full(d_a, np.nan))
    with pytest.raises(ValueError, match="`action` must be finite"): env.step(np.full(d_a, np.inf))
    env.close()

@pytest.mark.parametrize("name", NAMES)
def test_out_of_range_actions_are_clipped(name):
    t = E.ENVS[name]
    envs = [E.make_env(name, noise_std=0.0) for _ in range(2)]
    for e in envs: e.reset(seed=4)
    a = np.linspace(-3, 3, t.act_dim) * t.action_high
    o1, r1, *_ = envs[0].step(a)
    o2, r2, *_ = envs[1].step(np.clip(a, t.action_low, t.action_high))
    np.testing.assert_array_equal(o1, o2); assert r1 == r2

def test_reward_fn_bad_input_and_names():
    with pytest.raises(ValueError, match="`name` must be one of"): E.reward_fn("acrobot")
    with pytest.raises(ValueError, match="`s_next` must have last dimension 20"):
        E.pusher_reward(torch.zeros(20), torch.zeros(7), torch.zeros(19))
    with pytest.raises(ValueError, match="`render_mode`"): E.ReacherEnv(render_mode="human")

@pytest.mark.parametrize("name", NAMES)
def test_render(name):
    ok, why = E.can_render()
    if not ok and name in ("reacher", "pusher"): pytest.skip(why)
    env = E.make_env(name, seed=0, render_mode="rgb_array", width=96, height=96) if name in ("reacher", "pusher") \
        else E.make_env(name, seed=0, render_mode="rgb_array")
    env.action_space.seed(0); env.step(env.action_space.sample())
    img = env.render(); env.close()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3 and img.std() > 5

def test_benchmark_runs():
    rows = E.benchmark_envs(n_steps=50, batch=(20, 5), repeats=2, verbose=False)
    assert {r["env"] for r in rows} == set(NAMES) and all(r["env_steps_per_s"] > 0 for r in rows)

def test_cartpole_reward_propagates_nan():
    "A NaN in x' or theta' is NaN (not 0, a failure); NaN in the velocities, which the reward ignores, changes nothing."
    nan = float("nan")
    s2 = torch.tensor([[nan, 0, 0, 0], [0, 0, nan, 0], [0, nan, 0, nan], [3.0, 0, 0, 0], [0.0, 0, 0, 0]], dtype=torch.float64)
    r = E.cartpole_reward(torch.zeros(4), torch.zeros(1), s2)
    assert torch.isnan(r[:2]).all() and r[2:].tolist() == [1.0, 0.0, 1.0] and r.dtype == torch.float64
    assert torch.isnan(E.cartpole_planning_reward(torch.zeros(4), torch.zeros(1), s2[:2])).all()

@pytest.mark.parametrize("name", NAMES)
def test_batched_reward_checks_every_argument(name):
    "Unused arguments too: their last dimension, that all batch shapes broadcast, and real (not bool/complex) values."
    d_s, d_a, _ = DIMS[name]; fn = E.reward_fn(name)
    assert fn(torch.zeros(5, d_s), torch.zeros(d_a), torch.zeros(d_s)).shape == (5,)   # the broadcast batch shape
    assert fn(torch.zeros(d_s), torch.zeros(2, 1, d_a), torch.zeros(3, d_s)).shape == (2, 3)
    with pytest.raises(ValueError, match=r"`s` has batch shape \(5,\) .* broadcast with `s_next`'s \(3,\)"):
        fn(torch.zeros(5, d_s), torch.zeros(d_a), torch.zeros(3, d_s))
    with pytest.raises(ValueError, match=r"`a` has batch shape \(4,\) .* with `s_next` and `s`'s \(3,\)"):
        fn(torch.zeros(3, d_s), torch.zeros(4, d_a), torch.zeros(3, d_s))
    with pytest.raises(ValueError, match=rf"`s` must have last dimension {d_s}"): fn(torch.zeros(d_s + 1), torch.zeros(d_a), torch.zeros(d_s))
    with pytest.raises(ValueError, match=rf"`a` must have last dimension {d_a}"): fn(torch.zeros(d_s), torch.zeros(d_a + 1), torch.zeros(d_s))
    for arg in range(3):
        args = [torch.zeros(d_s), torch.zeros(d_a), torch.zeros(d_s)]
        for bad in (args[arg].bool(), args[arg].to(torch.complex64)):
            args_bad = list(args); args_bad[arg] = bad
            with pytest.raises(TypeError, match=rf"`{['s', 'a', 's_next'][arg]}` must hold real numbers"): fn(*args_bad)
    assert fn(np.zeros(d_s, dtype=np.int64), np.zeros(d_a, dtype=np.int32), np.zeros(d_s, dtype=np.int64)).dtype == torch.get_default_dtype()

@pytest.mark.parametrize("name", NAMES)
def test_bool_complex_and_string_actions_are_refused(name):
    env = E.make_env(name, seed=0); d_a = DIMS[name][1]
    for bad in (np.ones(d_a, dtype=bool), [True] * d_a, np.full(d_a, 0.5 + 1j), [0.1] * (d_a - 1) + [1j], ["0.1"] * d_a,
                torch.zeros(d_a, dtype=torch.bool), [None] * d_a):
        with pytest.raises(TypeError, match=rf"`action` must be an array of {d_a} real numbers \(not bool, complex or str\)"):
            env.step(bad)
    env.step(np.zeros(d_a, dtype=np.int64)); env.step([0] * d_a); env.step(torch.zeros(d_a))   # integers, tensors: fine
    env.close()

@pytest.mark.parametrize("name", NAMES)
def test_step_before_reset_raises_and_numpy_seeds_work(name):
    env = E.ENVS[name].env_class(); d_a = DIMS[name][1]
    with pytest.raises(gymnasium.error.ResetNeeded, match=r"step\(\) before calling reset"): env.step(np.zeros(d_a))
    obs_np, _ = env.reset(seed=np.int64(5)); obs_int, _ = env.reset(seed=5)
    np.testing.assert_array_equal(obs_np, obs_int); env.step(np.zeros(d_a)); env.close()
    a, b = E.make_env(name, seed=np.int64(3)), E.make_env(name, seed=3)
    np.testing.assert_array_equal(a.step(np.zeros(d_a))[0], b.step(np.zeros(d_a))[0])
    for bad in (3.0, True, "3", np.float64(3)):
        with pytest.raises(TypeError, match="`seed` must be None or an integer >= 0"): E.make_env(name, seed=bad)
    with pytest.raises(ValueError, match="`seed` must be >= 0"): E.make_env(name, seed=np.int64(-1))

def test_random_returns_needs_at_least_one_episode():
    for bad in (0, -2, np.int64(0)):
        with pytest.raises(ValueError, match="`episodes` must be >= 1"): E.random_returns("cartpole", episodes=bad)
    for bad in (1.0, True, None, "2"):
        with pytest.raises(TypeError, match="`episodes` must be an integer >= 1"): E.random_returns("cartpole", episodes=bad)
    with pytest.raises(TypeError, match="`seed` must be an integer >= 0"): E.random_returns("cartpole", 1, seed=None)
    assert E.random_returns("pendulum", np.int64(1), np.int64(2)).tolist() == E.random_returns("pendulum", 1, 2).tolist()

@pytest.mark.parametrize("fk", [E.REACHER_KINEMATICS, E.ArmKinematics(E.pusher_model(), "tip")], ids=["reacher", "pusher"])
def test_kinematics_of_integer_angles_is_computed_in_floating_point(fk):
    q = torch.tensor([[0, 1, 0, -1, 0, 1, 0], [0, 0, 0, 0, 0, 0, 0]])
    for f in (fk, fk.site_from_frames):
        got = f(q)
        assert got.dtype == torch.get_default_dtype()
        torch.testing.assert_close(got, f(q.double()).to(got.dtype), rtol=1e-6, atol=1e-6)
        assert got[1].abs().sum() > 0.5   # q = 0, arm stretched out: not the zero that integer offsets gave
    np.testing.assert_allclose(fk(np.zeros(7, dtype=np.int64)).numpy(), fk(torch.zeros(7, dtype=torch.float64)).numpy(), atol=1e-6)
    for bad in (torch.zeros(7, dtype=torch.bool), torch.zeros(7, dtype=torch.complex128)):
        with pytest.raises(TypeError, match="`q` must hold real joint angles"): fk(bad)
        with pytest.raises(TypeError, match="`q` must hold real joint angles"): fk.frames(bad)
    with pytest.raises(ValueError, match="`q` must have last dimension >= 7"): fk(torch.zeros(6))

class _Unpicklable:
    "Stands in for mujoco.Renderer (a GL context) where MuJoCo cannot render: refuses to be copied or pickled."
    def __reduce__(self): raise TypeError("cannot pickle a GL context")
    def close(self): pass

@pytest.mark.parametrize("renderer", ["real", "stand-in"])
@pytest.mark.parametrize("name", NAMES)
def test_deepcopy_and_pickle_after_render(name, renderer):
    "The renderer stays behind (the copy makes its own: the same picture), the copy steps exactly as the original would."
    import pickle
    ok, why = E.can_render(); arm = name in ("reacher", "pusher")
    if renderer == "real" and arm and not ok: pytest.skip(why)
    kw = dict(width=64, height=64) if arm else {}
    env = E.make_env(name, seed=0, render_mode="rgb_array", **kw); d_a = DIMS[name][1]
    env.step(np.full(d_a, 0.1))
    img = env.render() if renderer == "real" else None
    if renderer == "stand-in" and arm: env.unwrapped._renderer = _Unpicklable()
    for twin in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        if arm: assert twin.unwrapped._renderer is None   # left behind; the original keeps its own
        if img is not None: np.testing.assert_array_equal(twin.render(), img)
        o1, r1, *_ = copy.deepcopy(env).step(np.full(d_a, -0.2)); o2, r2, *_ = twin.step(np.full(d_a, -0.2))
        np.testing.assert_array_equal(o1, o2); assert r1 == r2
        twin.close()
    if arm: assert env.unwrapped._renderer is not None
    env.close()
