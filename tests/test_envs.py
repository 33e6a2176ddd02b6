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
