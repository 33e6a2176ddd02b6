# %% [markdown]
# # The four environments
#
# > Continuous cart-pole, pendulum swing-up, 7-DOF reacher and 7-DOF pusher as Gymnasium environments, each with a batched torch reward function $r(s, a, s')$ for the planner.

# %%
#| default_exp envs

# %%
#| hide
from nbdev.showdoc import show_doc

# %%
#| export
from __future__ import annotations
import math, numbers, os, time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Callable
import numpy as np
import torch
import gymnasium
from gymnasium import spaces

# %%
import copy, re, warnings
import matplotlib.pyplot as plt
import pytest
from gymnasium.utils.env_checker import check_env


# %% [markdown]
# MuJoCo picks its OpenGL backend when it is imported, from `MUJOCO_GL`; we default it to `egl` (headless). If the
# backend's library is missing, `import mujoco` itself raises (PyOpenGL's `AttributeError` escapes MuJoCo's
# `except ImportError`), which would take the physics down with the pictures. So the import falls back to
# `MUJOCO_GL=disable`: physics works, rendering reports why it cannot (see `can_render`).

# %%
#| export
def _import_mujoco():
    "Import mujoco with MUJOCO_GL (default egl); on a broken GL backend, import it without rendering and say why."
    import sys
    os.environ.setdefault("MUJOCO_GL", "egl")
    try:
        import mujoco
        return mujoco, None
    except (AttributeError, ImportError, OSError) as e:
        for k in [k for k in sys.modules if k == "mujoco" or k.startswith(("mujoco.", "OpenGL"))]: del sys.modules[k]
        gl, os.environ["MUJOCO_GL"] = os.environ["MUJOCO_GL"], "disable"
        try: import mujoco
        finally: os.environ["MUJOCO_GL"] = gl
        return mujoco, (f"MUJOCO_GL={gl!r} failed when mujoco was imported ({type(e).__name__}: {e}); "
                        "physics only, no rendering")

mujoco, _GL_IMPORT_ERROR = _import_mujoco()


# %% [markdown]
# ## Why
#
# The paper evaluates KSRL on four continuous-control tasks (§"Additional Experiments and Analysis"): two
# low-dimensional ones with Gaussian process noise and two 7-DOF arm tasks from PETS (Chua et al. 2018).
# The agent (`06_agent`) plans with CEM on a *learned* dynamics model, so besides the environment itself it
# needs the reward as a function it can evaluate on thousands of *predicted* transitions at once. That is why
# every batched reward below is a function of the observations $(s, a, s')$ alone, and why the reacher's observation
# carries its goal and the pusher's carries the tip and object positions. (The one reward `step` returns that is not
# Markov in the observation is the cart-pole's, whose failure is absorbing; see its section.)
#
# | short name | Gymnasium id | $d_s$ | $d_a$ | $H$ | action bounds | noise |
# |---|---|---|---|---|---|---|
# | `cartpole` | `ksrl/CartPole-v0` | 4 | 1 | 200 | $[-1,1]$ (force $10a$ N) | $N(0,0.01^2)$ on every state component, each step |
# | `pendulum` | `ksrl/PendulumSwingUp-v0` | 3 | 1 | 200 | $[-2,2]$ N·m | $N(0,0.01^2)$ on $\theta$ and $\dot\theta$, each step |
# | `reacher` | `ksrl/Reacher7DOF-v0` | 17 | 7 | 150 | $[-20,20]^7$ | random goal; optional `noise_std` on the arm state |
# | `pusher` | `ksrl/Pusher7DOF-v0` | 20 | 7 | 150 | $[-2,2]^7$ | random object start; optional `noise_std` on the arm state |
#
# Conventions shared by all four (units SI: metres, radians, seconds):
#
# * **reward on the next state**: the reward of step $t$ is $r(s_t, a_t, s_{t+1})$ and is computed from the
#   *observations*; none depends on $s_t$, all on $s_{t+1}$; the pendulum, reacher and pusher rewards also depend on
#   $a_t$ (their control cost), neither cart-pole reward does (balance nor planning reward).
#   (Gymnasium's Pendulum-v1 and Pusher-v5 score the state *before* the step; MPC-PSRL's planner scores the current
#   instead of the predicted state — a bug of the public MPC-PSRL code, not copied here.)
# * **actions** outside the bounds are **clipped** to them (by `step` and by the reward functions alike); an action
#   of the wrong shape, or containing NaN or inf, raises `ValueError`; one of bools, complex numbers or strings
#   raises `TypeError`.
# * **no early termination**: every episode runs $H$ steps (`terminated` is always `False`, the `TimeLimit` wrapper
#   truncates at $H$).
# * every random draw (start state, goal, object start, noise) comes from the environment's own generator
#   `self.np_random`, seeded by `reset(seed=...)` (numpy integers accepted); `step()` before the first `reset()` raises.
#
# Two implementations of every reward exist: the plain one inside `step` (numpy/MuJoCo, one transition) and the
# batched torch one for the planner; a check below (and `tests/test_envs.py`) shows they agree.

# %% [markdown]
# ## Actions: shape, NaN, bounds
#
# One helper validates every action that enters `step`. Booleans and complex numbers are refused with a `TypeError`,
# not cast: numpy would silently turn `True` into 1.0 and drop an imaginary part, and neither is ever a meant torque.

# %%
#| export
def _leaves(x):
    "The elements of nested lists and tuples."
    if isinstance(x, (list, tuple)):
        for v in x: yield from _leaves(v)
    else: yield x

def _real_array(name: str, x, what: str) -> np.ndarray:
    "`x` as a float64 array; TypeError (naming `name`) for bool, complex, strings, None and ragged nesting."
    bad = [v for v in (_leaves(x) if isinstance(x, (list, tuple)) else [x])
           if np.asarray(v).dtype.kind not in "iuf"][:1]
    msg = f"`{name}` must be {what} real numbers (not bool, complex or str), got {type(x).__name__}"
    if bad: raise TypeError(msg + (f" of dtype {x.dtype}" if hasattr(x, "dtype") else f" containing {bad[0]!r}"))
    try: return np.asarray(x, dtype=np.float64)
    except ValueError: raise TypeError(msg + " of ragged shape") from None

def check_action(action, space: spaces.Box) -> np.ndarray:
    """`action` as a float64 array of `space`'s shape, clipped to its bounds;
    TypeError unless real numbers, ValueError on wrong shape, NaN or inf."""
    a = _real_array("action", action, f"an array of {space.shape[0]}")
    if a.shape != space.shape: raise ValueError(f"`action` must have shape {space.shape}, got {a.shape}")
    if not np.isfinite(a).all(): raise ValueError(f"`action` must be finite, got {a} (NaN or inf)")
    return np.clip(a, space.low, space.high)


# %%
box = spaces.Box(-2.0, 2.0, (3,), np.float32)
np.testing.assert_array_equal(check_action([0.5, -7.0, 3.0], box), [0.5, -2.0, 2.0])
with pytest.raises(ValueError, match=r"`action` must have shape \(3,\), got \(2,\)"): check_action([1.0, 2.0], box)
with pytest.raises(ValueError, match="`action` must be finite"): check_action([1.0, np.nan, 0.0], box)
with pytest.raises(TypeError, match="`action` must be an array"): check_action(["a", None, 1], box)
for bad in (np.array([True, False, True]), [0.5, True, 1.0], np.array([1, 2, 3j]), [1.0, 2.0, 1j], ["1", "2", "3"],
            [0.1, [0.2], 0.3]):
    with pytest.raises(TypeError, match=r"`action` must be an array of 3 real numbers \(not bool, complex or str\)"):
        check_action(bad, box)
np.testing.assert_array_equal(check_action(np.array([1, -3, 0]), box), [1.0, -2.0, 0.0])   # integers are numbers
np.testing.assert_array_equal(check_action([np.float32(0.5), np.int64(1), 0.25], box), [0.5, 1.0, 0.25])


# %% [markdown]
# Every environment takes a process-noise scale `noise_std`; one helper checks it. `bool` is a subclass of `int`,
# so `True` would otherwise pass as $\sigma=1$; it is refused, as are strings, `None` and other non-real values.

# %%
#| export
def check_noise_std(noise_std) -> float:
    "`noise_std` as a float; TypeError unless a real number (not bool), ValueError unless finite and >= 0."
    if isinstance(noise_std, (bool, np.bool_)) or not isinstance(noise_std, numbers.Real):
        raise TypeError(f"`noise_std` must be a real number (not bool), got {type(noise_std).__name__} {noise_std!r}")
    if not (math.isfinite(noise_std) and noise_std >= 0):
        raise ValueError(f"`noise_std` must be finite and >= 0, got {noise_std!r}")
    return float(noise_std)


# %%
assert check_noise_std(0) == 0.0 and check_noise_std(np.float32(0.5)) == 0.5 and type(check_noise_std(np.int64(1))) is float
for bad in ["0.01", None, True, np.bool_(False), 1j, [0.1]]:
    with pytest.raises(TypeError, match="`noise_std` must be a real number"): check_noise_std(bad)
for bad in [-0.1, float("nan"), float("inf")]:
    with pytest.raises(ValueError, match="`noise_std` must be finite and >= 0"): check_noise_std(bad)


# %% [markdown]
# Seeds get the same treatment: Gymnasium's `reset(seed=...)` accepts only a Python `int`, so `np.int64(3)` — what
# `np.arange` and `rng.integers` hand out — would be refused while the budget functions take it. `check_seed` accepts any
# integer $\ge0$ (numpy's included), passes it on as a Python `int`, and refuses bools, floats and negative numbers.

# %%
#| export
def check_seed(seed, name: str = "seed", allow_none: bool = True) -> int | None:
    "`seed` as a Python int >= 0 (numpy integers accepted), or None when `allow_none`; TypeError/ValueError otherwise."
    if seed is None and allow_none: return None
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"`{name}` must be {'None or ' if allow_none else ''}an integer >= 0, "
                        f"got {type(seed).__name__} {seed!r}")
    if seed < 0: raise ValueError(f"`{name}` must be >= 0, got {seed!r}")
    return int(seed)


# %%
assert check_seed(np.int64(3)) == 3 and type(check_seed(np.uint8(3))) is int and check_seed(None) is None
for bad in (True, 2.0, "3", np.float64(1.0)):
    with pytest.raises(TypeError, match="`seed` must be None or an integer >= 0"): check_seed(bad)
with pytest.raises(ValueError, match="`seed` must be >= 0"): check_seed(-1)
with pytest.raises(TypeError, match="`seed` must be an integer >= 0"): check_seed(None, allow_none=False)


# %% [markdown]
# The batched reward functions take torch tensors (or numpy arrays, converted) whose **last** axis is the state or
# action dimension; any leading batch axes broadcast, e.g. `(popsize, horizon, d)` from the planner, and the reward has
# the broadcast batch shape. They run on the device and in the dtype of their input (integers become the default float
# dtype). All three arguments are checked, the ones a reward does not use included (the cart-pole rewards ignore `s`
# and `a`, but an `s` of the wrong shape is still the caller's bug): the last dimension, the batch shapes broadcasting
# together, and real values (bool and complex tensors are refused, not cast). There is no NaN check: it would force a
# device synchronisation on every call of the planner's inner loop.

# %%
#| export
def _as_batch(name: str, x, dim: int, like: torch.Tensor | None = None) -> torch.Tensor:
    "`x` as a floating torch tensor whose last axis has size `dim` (on `like`'s device/dtype when given)."
    try: t = torch.as_tensor(x)
    except (TypeError, ValueError, RuntimeError):
        raise TypeError(f"`{name}` must be a tensor or array of real numbers, got {type(x).__name__}") from None
    if t.dtype == torch.bool or t.is_complex():
        raise TypeError(f"`{name}` must hold real numbers (not bool or complex), got dtype {t.dtype}")
    if like is not None: t = t.to(device=like.device, dtype=like.dtype)
    elif not t.is_floating_point(): t = t.to(torch.get_default_dtype())
    if t.ndim == 0 or t.shape[-1] != dim:
        raise ValueError(f"`{name}` must have last dimension {dim}, got shape {tuple(t.shape)}")
    return t

def _sas(s, a, s_next, d_s: int, d_a: int):
    """Validated (s, a, s') batch of tensors on one device and dtype
    (that of `s_next`), `s_next` expanded to the common batch shape."""
    s_next = _as_batch("s_next", s_next, d_s)
    s, a = _as_batch("s", s, d_s, s_next), _as_batch("a", a, d_a, s_next)
    batch, seen = tuple(s_next.shape[:-1]), "`s_next`"
    for name, t in (("s", s), ("a", a)):
        try: batch = tuple(torch.broadcast_shapes(batch, t.shape[:-1]))
        except RuntimeError:
            raise ValueError(f"`{name}` has batch shape {tuple(t.shape[:-1])} (all axes but the last), which does not "
                             f"broadcast with {seen}'s {batch}") from None
        seen += f" and `{name}`"
    return s, a, s_next.expand(*batch, d_s)


# %% [markdown]
# ## Continuous cart-pole
#
# Classic cart-pole physics (Barto, Sutton & Anderson 1983, as in Gymnasium's CartPole-v1) with a continuous force
# $F = 10a$, $a\in[-1,1]$. Cart mass $m_c=1$, pole mass $m_p=0.1$, half-length $l=0.5$, $g=9.8$, $M=m_c+m_p$:
#
# $$\ddot\theta = \frac{g\sin\theta - \cos\theta\,\frac{F + m_p l\dot\theta^2\sin\theta}{M}}{l\left(\frac43 - \frac{m_p\cos^2\theta}{M}\right)},\qquad
#   \ddot x = \frac{F + m_p l\dot\theta^2\sin\theta}{M} - \frac{m_p l\,\ddot\theta\cos\theta}{M}.$$
#
# Explicit Euler with $\tau=0.02$ s (positions advance with the old velocities), then independent $N(0,0.01^2)$
# noise on each of $x,\dot x,\theta,\dot\theta$. Start: each component $\sim U(-0.05,0.05)$.
#
# **Observation** $s=(x,\dot x,\theta,\dot\theta)$ in m, m/s, rad (not wrapped), rad/s.
#
# **Rewards** (both functions of $s'$ only):
# * the *environment* reward — what `step` returns and what the experiments report — is the balance reward with an
#   **absorbing failure**, as in the classic task and in MPC-PSRL's public code (reward 1 while $|x|\le2.4$ and $|\theta|\le12^\circ$, 0
#   after; 200 steps, no early reset). Step $t$ *fails* when its next state leaves the bounds,
#   $|x_{t+1}|>2.4$ or $|\theta_{t+1}|>12^\circ$ (unwrapped angle, so a pole that has spun once around,
#   $\theta\approx2\pi$, has not been balanced). The env keeps a flag `failed`, cleared by `reset()`, and
#
# $$r_t = \mathbb{1}\big[\text{no step } \le t \text{ has failed}\big].$$
#
#   **Decision:** the step that first leaves the bounds scores **0** — the reward, like all rewards here, is scored on
#   the next state, and that state is outside, so "1 while inside" gives 0. Every later step scores 0 as well, even if
#   the cart and pole come back inside; the episode still runs its 200 steps (no early reset), and `info["failed"]`
#   reports the flag. The return is therefore the number of steps before the first failure.
# * the batched `cartpole_reward` $\mathbb{1}[\,|x'|\le 2.4 \text{ and } |\theta'|\le 12^\circ]$ stays a function of
#   $s'$ alone (Markov): it cannot see the history. It **equals the step reward up to and including the first
#   failure**, and may be 1 again afterwards where the step reward is 0. A NaN in $x'$ or $\theta'$ (a diverged model
#   prediction) gives NaN, not 0: 0 would read as a failure of a state nobody knows (the planner ranks a NaN return last).
#   The planner does not use this reward anyway:
# * the *planning* reward $\cos\theta' - 0.01\,x'^2$ (MPC-PSRL's), smooth, so that CEM gets a gradient of
#   preference even when every sampled plan has already failed. Use `reward_fn("cartpole", planning=True)`; it is
#   reported by `step` in `info["planning_reward"]`.

# %%
#| export
class _Raster:
    "A tiny rasteriser for the 2-D classic-control pictures (no pygame): thick segments and discs on an RGB canvas."
    def __init__(self, width: int, height: int, xlim, ylim):
        self.img = np.full((height, width, 3), 255, np.uint8)
        self.w, self.h, self.xlim, self.ylim = width, height, xlim, ylim
        self.px = (xlim[1] - xlim[0]) / width  # metres per pixel
        self.yy, self.xx = np.mgrid[0:height, 0:width]
    def _pix(self, p):
        return ((p[0] - self.xlim[0]) / self.px, (self.ylim[1] - p[1]) / self.px)
    def segment(self, p0, p1, width, color):
        "Draw a segment from `p0` to `p1` (world units) of `width` world units."
        (x0, y0), (x1, y1) = self._pix(p0), self._pix(p1)
        dx, dy = x1 - x0, y1 - y0
        t = np.clip(((self.xx - x0) * dx + (self.yy - y0) * dy) / max(dx * dx + dy * dy, 1e-12), 0, 1)
        near = (self.xx - x0 - t * dx) ** 2 + (self.yy - y0 - t * dy) ** 2 <= (width / 2 / self.px) ** 2
        self.img[near] = color
    def disc(self, p, radius, color): self.segment(p, p, 2 * radius, color)


# %% [markdown]
# All four environments share a small base. `gymnasium.make` wraps an environment in an order check, but the classes
# themselves would happily `step()` from the zero state their constructor leaves — a rollout that silently skips the
# start-state distribution. So `step()` before the first `reset()` raises Gymnasium's own `ResetNeeded`, whether the
# class is used directly or through `make_env`; and `reset(seed=...)` takes numpy integers (`check_seed`).

# %%
#| export
class _Env(gymnasium.Env):
    """Base of the four tasks: `step` before the first `reset`
    raises ResetNeeded; `reset(seed=...)` accepts numpy integers."""
    _was_reset = False

    def reset(self, *, seed=None, options=None):
        super().reset(seed=check_seed(seed))
        self._was_reset = True

    def _check_reset(self):
        if not self._was_reset:
            raise gymnasium.error.ResetNeeded(f"Cannot call {type(self).__name__}.step() before calling reset()")


# %%
#| export
class CartPoleEnv(_Env):
    """Continuous cart-pole balance with N(0, noise_std^2) process noise; obs
    (x, x_dot, theta, theta_dot); reward 1 until the first failure, 0 after."""
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}
    gravity, masscart, masspole, half_length, force_mag, tau = 9.8, 1.0, 0.1, 0.5, 10.0, 0.02
    x_threshold, theta_threshold = 2.4, 12 * math.pi / 180

    def __init__(self, render_mode: str | None = None, noise_std: float = 0.01):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"`render_mode` must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode, self.noise_std = render_mode, check_noise_std(noise_std)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.state, self.failed = np.zeros(4), False

    def inside(self, s) -> bool:
        "Whether state `s` is inside the bounds |x| <= 2.4, |theta| <= 12 deg (theta unwrapped)."
        return bool(abs(s[0]) <= self.x_threshold and abs(s[2]) <= self.theta_threshold)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.state, self.failed = self.np_random.uniform(-0.05, 0.05, 4), False
        return self.state.copy(), {"failed": False}

    def step(self, action):
        self._check_reset()
        a = check_action(action, self.action_space)
        x, x_dot, th, th_dot = self.state
        force = self.force_mag * a[0]
        total, polemass_length = self.masscart + self.masspole, self.masspole * self.half_length
        cos, sin = math.cos(th), math.sin(th)
        temp = (force + polemass_length * th_dot ** 2 * sin) / total
        th_acc = (self.gravity * sin - cos * temp) / (self.half_length * (4 / 3 - self.masspole * cos ** 2 / total))
        x_acc = temp - polemass_length * th_acc * cos / total
        s = np.array([x + self.tau * x_dot, x_dot + self.tau * x_acc,
                      th + self.tau * th_dot, th_dot + self.tau * th_acc])
        self.state = s + self.noise_std * self.np_random.standard_normal(4)
        self.failed = self.failed or not self.inside(self.state)  # absorbing: cleared only by reset()
        x, th = self.state[0], self.state[2]
        reward = 0.0 if self.failed else 1.0  # the step that first leaves the bounds scores 0
        return self.state.copy(), reward, False, False, {"planning_reward": math.cos(th) - 0.01 * x * x,
                                                          "failed": self.failed}

    def render(self):
        if self.render_mode != "rgb_array": return None
        x, _, th, _ = self.state
        r = _Raster(600, 300, (-3.0, 3.0), (-0.6, 2.4))
        r.segment((-2.4, 0), (2.4, 0), 0.02, (80, 80, 80))
        r.segment((x - 0.25, 0), (x + 0.25, 0), 0.25, (40, 40, 40))
        r.segment((x, 0), (x + 2 * self.half_length * math.sin(th), 2 * self.half_length * math.cos(th)),
                  0.08, (202, 152, 101))
        r.disc((x, 0), 0.05, (129, 132, 203))
        return r.img


# %%
#| export
def cartpole_reward(s, a, s_next) -> torch.Tensor:
    """Markov cart-pole balance reward 1[|x'| <= 2.4 and |theta'| <= 12 deg]
    (theta unwrapped), batched; = `step`'s until the first failure."""
    s, a, s_next = _sas(s, a, s_next, 4, 1)
    x, th = s_next[..., 0], s_next[..., 2]
    ok = ((x.abs() <= CartPoleEnv.x_threshold) & (th.abs() <= CartPoleEnv.theta_threshold)).to(s_next.dtype)
    return torch.where(torch.isnan(x) | torch.isnan(th), torch.nan, ok)  # NaN in, NaN out: not a failure (0)

def cartpole_planning_reward(s, a, s_next) -> torch.Tensor:
    "Cart-pole smooth planning reward cos(theta') - 0.01 x'^2 (MPC-PSRL's), batched over leading axes."
    s, a, s_next = _sas(s, a, s_next, 4, 1)
    return torch.cos(s_next[..., 2]) - 0.01 * s_next[..., 0] ** 2


# %% [markdown]
# ### Check: a step by hand, and the batched reward equals `step`'s
#
# With `noise_std=0` one step from a known state must equal the equations above evaluated by hand:

# %%
env = CartPoleEnv(noise_std=0.0); env.reset(seed=0)
env.state = np.array([0.1, -0.2, 0.05, 0.3])
obs, rew, *_ = env.step(np.array([0.5]))
th, thd, F, M = 0.05, 0.3, 5.0, 1.1
temp = (F + 0.05 * thd ** 2 * np.sin(th)) / M
th_acc = (9.8 * np.sin(th) - np.cos(th) * temp) / (0.5 * (4 / 3 - 0.1 * np.cos(th) ** 2 / M))
x_acc = temp - 0.05 * th_acc * np.cos(th) / M
np.testing.assert_allclose(obs, [0.1 - 0.02 * 0.2, -0.2 + 0.02 * x_acc, 0.05 + 0.02 * 0.3, 0.3 + 0.02 * th_acc], rtol=1e-14)
assert rew == 1.0

# %% [markdown]
# ### Check: failure is absorbing
#
# Put the cart just outside the track: that step scores 0 (as does the Markov batched reward). Then put the cart and
# pole back upright in the middle by setting the state directly: the step reward stays 0 — the batched reward, which
# sees only $s'$, says 1 — until `reset()` clears the flag.

# %%
env = CartPoleEnv(noise_std=0.0); _, info = env.reset(seed=0); assert info == {"failed": False}
env.state = np.array([2.39, 1.0, 0.0, 0.0])           # x' = 2.39 + 0.02 * 1.0 = 2.41 > 2.4
s, (s2, rew, term, trunc, info) = env.state.copy(), env.step(np.zeros(1))
assert rew == 0.0 and info["failed"] and not term and cartpole_reward(s, np.zeros(1), s2).item() == 0.0  # first failure: 0 in both
env.state = np.zeros(4)                                # back inside, at rest
rews = [env.step(np.zeros(1))[1] for _ in range(5)]
assert rews == [0.0] * 5 and env.failed and env.inside(env.state)
assert cartpole_reward(np.zeros(4), np.zeros(1), env.state).item() == 1.0  # the Markov reward cannot see the failure
env.reset(seed=0); assert not env.failed and env.step(np.zeros(1))[1] == 1.0
with pytest.raises(TypeError, match="`noise_std` must be a real number"): CartPoleEnv(noise_std=True)


# %% [markdown]
# ## Pendulum swing-up
#
# Gymnasium's pendulum (Pendulum-v1): $g=10$, $m=l=1$, $\Delta t=0.05$ s, torque $|u|\le2$, speed $|\dot\theta|\le 8$,
# $\theta=0$ upright. Semi-implicit Euler:
#
# $$\dot\theta' = \operatorname{clip}\Big(\dot\theta + \big(\tfrac{3g}{2l}\sin\theta + \tfrac{3}{ml^2}u\big)\Delta t,\ \pm 8\Big),\qquad \theta' = \theta + \dot\theta'\Delta t,$$
#
# then independent $N(0,0.01^2)$ noise on $\theta'$ and $\dot\theta'$ (and $\dot\theta'$ clipped to $\pm8$ again, so that the
# observation stays in its space). The swing-up start is **hanging down**: $\theta_0 = \pi + N(0,0.01^2)$,
# $\dot\theta_0\sim N(0,0.01^2)$ (Pendulum-v1 starts anywhere in $[-\pi,\pi]$, which makes exploration easy).
#
# **Observation** $s=(\cos\theta,\sin\theta,\dot\theta)$. **Reward** from $s'$ and $a$:
# $r = -(\bar\theta'^2 + 0.1\,\dot\theta'^2 + 0.001\,u^2)$ with $\bar\theta'=\operatorname{atan2}(\sin\theta',\cos\theta')\in(-\pi,\pi]$,
# so a random policy near the bottom collects about $-\pi^2$ per step.

# %%
#| export
class PendulumSwingUpEnv(_Env):
    "Pendulum swing-up from hanging down, N(0, noise_std^2) noise on theta and theta_dot; obs (cos, sin, theta_dot)."
    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}
    g, m, l, dt, max_speed, max_torque = 10.0, 1.0, 1.0, 0.05, 8.0, 2.0

    def __init__(self, render_mode: str | None = None, noise_std: float = 0.01):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"`render_mode` must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode, self.noise_std = render_mode, check_noise_std(noise_std)
        self.action_space = spaces.Box(-self.max_torque, self.max_torque, (1,), np.float32)
        high = np.array([1.0, 1.0, self.max_speed])
        self.observation_space = spaces.Box(-high, high, dtype=np.float64)
        self.theta = self.theta_dot = 0.0

    def _obs(self): return np.array([math.cos(self.theta), math.sin(self.theta), self.theta_dot])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.theta = math.pi + 0.01 * self.np_random.standard_normal()
        self.theta_dot = 0.01 * self.np_random.standard_normal()
        return self._obs(), {}

    def step(self, action):
        self._check_reset()
        u = check_action(action, self.action_space)[0]
        thd = self.theta_dot + (3 * self.g / (2 * self.l) * math.sin(self.theta)
                                + 3 / (self.m * self.l ** 2) * u) * self.dt
        thd = min(max(thd, -self.max_speed), self.max_speed)
        th = self.theta + thd * self.dt
        noise = self.noise_std * self.np_random.standard_normal(2)
        self.theta, self.theta_dot = th + noise[0], min(max(thd + noise[1], -self.max_speed), self.max_speed)
        wrapped = (self.theta + math.pi) % (2 * math.pi) - math.pi
        reward = -(wrapped ** 2 + 0.1 * self.theta_dot ** 2 + 0.001 * u ** 2)
        return self._obs(), reward, False, False, {}

    def render(self):
        if self.render_mode != "rgb_array": return None
        r = _Raster(400, 400, (-1.3, 1.3), (-1.3, 1.3))
        r.segment((0, 0), (math.sin(self.theta), math.cos(self.theta)), 0.2, (204, 77, 77))
        r.disc((0, 0), 0.06, (0, 0, 0))
        return r.img


# %%
#| export
def pendulum_reward(s, a, s_next) -> torch.Tensor:
    "Pendulum reward -(theta'^2 + 0.1 theta_dot'^2 + 0.001 u^2), theta' wrapped to (-pi, pi], from s' and a; batched."
    s, a, s_next = _sas(s, a, s_next, 3, 1)
    th = torch.atan2(s_next[..., 1], s_next[..., 0])
    u = a[..., 0].clamp(-PendulumSwingUpEnv.max_torque, PendulumSwingUpEnv.max_torque)
    return -(th ** 2 + 0.1 * s_next[..., 2] ** 2 + 0.001 * u ** 2)


# %% [markdown]
# Check a noise-free step against Gymnasium's own `Pendulum-v1` from the same state (its reward scores the state
# *before* the step, ours the state after, so we compare the next states and our reward on them):

# %%
gym_pend = gymnasium.make("Pendulum-v1").unwrapped; gym_pend.reset(seed=0)
ours = PendulumSwingUpEnv(noise_std=0.0); ours.reset(seed=0)
for th0, thd0, u in [(2.0, -1.0, 1.5), (-0.3, 7.9, 2.0), (3.1, 0.0, -2.0)]:
    gym_pend.state = np.array([th0, thd0]); ours.theta, ours.theta_dot = th0, thd0
    g_obs, *_ = gym_pend.step(np.array([u], np.float32))
    o_obs, o_rew, *_ = ours.step(np.array([u]))
    np.testing.assert_allclose(o_obs, g_obs, rtol=1e-6, atol=1e-6)  # Gymnasium computes in float32
    th1 = np.arctan2(o_obs[1], o_obs[0])
    np.testing.assert_allclose(o_rew, -(th1 ** 2 + 0.1 * o_obs[2] ** 2 + 0.001 * u ** 2), rtol=1e-12)


# %% [markdown]
# ## The 7-DOF arm
#
# Both arm tasks use the 7-joint arm (shoulder pan/lift, upper-arm roll, elbow flex, forearm roll, wrist flex/roll)
# of the model that Gymnasium ships for Pusher-v5 (`gymnasium/envs/mujoco/assets/pusher_v5.xml`: zero gravity,
# Euler integrator, $\Delta t = 0.01$ s, the object-density fix that MuJoCo $\ge 3$ needs). No XML is copied: both
# models are **derived from that file at run time** with `mujoco.MjSpec`, which edits a parsed model before it is
# compiled. The changes are listed in the two builders below.

# %%
#| export
def arm_spec() -> mujoco.MjSpec:
    "A fresh MjSpec of Gymnasium's Pusher-v5 model (the 7-DOF arm, a table, an object and a goal)."
    import gymnasium.envs.mujoco as gym_mujoco
    return mujoco.MjSpec.from_file(str(Path(gym_mujoco.__file__).parent / "assets" / "pusher_v5.xml"))

@lru_cache(maxsize=None)
def reacher_model() -> mujoco.MjModel:
    "The 7-DOF reacher (PETS reacher3d): the arm alone at the origin, zero gravity, motors +-20, a mocap goal sphere."
    spec = arm_spec()
    for name in ("object", "goal"): spec.delete(spec.body(name))
    spec.delete(spec.geom("table"))                      # nothing to collide with: a free-space reaching task
    spec.body("r_shoulder_pan_link").pos = [0, 0, 0]     # shoulder at the origin:
                                                         # goal coordinates are world coordinates
    spec.option.gravity = [0, 0, 0]
    for act in spec.actuators: act.ctrlrange = [-20.0, 20.0]
    spec.body("tips_arm").add_site(name="fingertip", pos=[0.1, 0, 0], size=[0.015, 0, 0], rgba=[0.2, 0.3, 1, 1])
    goal = spec.worldbody.add_body(name="goal", mocap=True, pos=[0.0, 0.25, 0.0])  # drawn per episode by ReacherEnv
    goal.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.03, 0, 0], rgba=[1, 0.1, 0.1, 0.8],
                  contype=0, conaffinity=0)
    return spec.compile()

@lru_cache(maxsize=None)
def pusher_model() -> mujoco.MjModel:
    "The 7-DOF pusher (PETS): Pusher-v5's model with a fixed goal (its slide joints removed) and a `tip` site."
    spec = arm_spec()
    for name in ("goal_slidey", "goal_slidex"): spec.delete(spec.joint(name))  # the goal never moves
    spec.option.gravity = [0, 0, 0]
    spec.body("tips_arm").add_site(name="tip", pos=[0.1, 0, 0], size=[0.015, 0, 0], rgba=[0.2, 0.3, 1, 1])
    return spec.compile()


# %% [markdown]
# The `fingertip`/`tip` site sits at the mouth of the gripper, midway between its two finger spheres — the centre
# of mass of Gymnasium's `tips_arm` body. (Gymnasium's and PETS's `get_body_com("tips_arm")` actually returns that
# body's *origin*, the wrist; we name the point we mean.)

# %%
rm, pm = reacher_model(), pusher_model()
print("reacher: nq", rm.nq, "nu", rm.nu, "ctrl", rm.actuator_ctrlrange[0], "gravity", rm.opt.gravity, "dt", rm.opt.timestep)
print("pusher:  nq", pm.nq, "nu", pm.nu, "ctrl", pm.actuator_ctrlrange[0], "joints", [pm.joint(i).name for i in range(pm.njnt)][-2:])
assert (rm.nq, rm.nu, rm.nmocap, pm.nq, pm.nu) == (7, 7, 1, 9, 7)
d = mujoco.MjData(rm); mujoco.mj_forward(rm, d)
np.testing.assert_allclose(rm.body_subtreemass[0] > 0, True)
np.testing.assert_allclose(d.site("fingertip").xpos, [0.1 + 0.4 + 0.321 + 0.1, 0, 0], atol=1e-12)  # arm stretched along +x


# %% [markdown]
# ### Forward kinematics in torch
#
# The reacher's reward needs the end-effector position $p(q)$ of predicted joint angles $q\in\mathbb{R}^7$, for thousands
# of them at once, so MuJoCo (one state at a time) will not do. MuJoCo's kinematics of a serial chain is simple to
# restate. Each body $b$ has a fixed offset $(\mathbf{t}_b, R_b)$ in its parent's frame; a hinge joint with axis
# $\mathbf{n}$ through anchor $\mathbf{c}$ (body frame) and angle $q-q_0$ rotates the body about that anchor:
#
# $$\begin{gathered}p_b = p_{\rm parent} + R_{\rm parent}\mathbf{t}_b,\quad R \leftarrow R_{\rm parent}R_b,\\
#   \text{per joint: } p_b \leftarrow p_b + R\,(\mathbf{c} - J\mathbf{c}),\ R\leftarrow R J,\end{gathered}$$
#
# with Rodrigues' formula $J = I + \sin\phi\,[\mathbf{n}]_\times + (1-\cos\phi)[\mathbf{n}]_\times^2$, $\phi = q-q_0$; the site
# is at $p_b + R\,\mathbf{t}_{\rm site}$. All offsets, axes, anchors and reference angles are **read from the compiled
# `MjModel`**, so the torch code follows the model if it changes.
#
# `frames` is the plain version: it composes the $3\times3$ rotations from the world outwards, as MuJoCo does, and
# gives every body's frame. The planner only needs the site, and batched $3\times3$ products are slow for tiny
# matrices, so `__call__` runs the same composition *backwards* on a vector: starting from $\mathbf{t}_{\rm site}$,
# each joint maps $v\mapsto \mathbf{c} + J(v-\mathbf{c})$ with $Jv = v\cos\phi + (\mathbf{n}\times v)\sin\phi + \mathbf{n}(\mathbf{n}^\top v)(1-\cos\phi)$
# (a plane rotation of two components when $\mathbf{n}$ is a coordinate axis, as all seven are here), and each body
# $v\mapsto \mathbf{t}_b + R_b v$ — elementwise operations on the three components only, all sines and cosines in one call.
# The constants are cast to the dtype of `q`, so integer angles are first converted to the default float dtype (cast
# the other way, the offsets would be truncated to whole metres); bool and complex angles are refused.

# %%
#| export
def _rodrigues(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    "Rotation matrices (..., 3, 3) about unit `axis` (3,) by `angle` (...)."
    K = torch.zeros(3, 3, dtype=axis.dtype, device=axis.device)
    K[0, 1], K[0, 2], K[1, 0], K[1, 2], K[2, 0], K[2, 1] = -axis[2], axis[1], axis[2], -axis[0], -axis[1], axis[0]
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    return torch.eye(3, dtype=axis.dtype, device=axis.device) + s * K + (1 - c) * (K @ K)

def _rotate_components(axis_np: np.ndarray, axis: torch.Tensor, c, s, v):
    "Components (x, y, z) of v rotated about unit `axis` by the angle with cosine `c` and sine `s` (Rodrigues)."
    k = np.flatnonzero(axis_np)
    if len(k) == 1:  # axis = +-e_k: a plane rotation of the other two components
        i, j = (k[0] + 1) % 3, (k[0] + 2) % 3
        s = s * float(np.sign(axis_np[k[0]]))
        out = list(v)
        out[i], out[j] = c * v[i] - s * v[j], s * v[i] + c * v[j]
        return out
    n = axis
    cross = (n[1] * v[2] - n[2] * v[1], n[2] * v[0] - n[0] * v[2], n[0] * v[1] - n[1] * v[0])
    dot = n[0] * v[0] + n[1] * v[1] + n[2] * v[2]
    return [v[m] * c + cross[m] * s + n[m] * dot * (1 - c) for m in range(3)]

class ArmKinematics:
    "Batched torch forward kinematics of the serial hinge chain from the world to `site` of a compiled MjModel."
    def __init__(self, model: mujoco.MjModel, site: str):
        sid = model.site(site).id
        chain, b = [], int(model.site_bodyid[sid])
        while b != 0:
            chain.append(b)
            b = int(model.body_parentid[b])
        self.bodies, self.links = chain[::-1], []
        for b in self.bodies:
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.body_quat[b])
            joints = []
            for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b]):
                if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
                    raise ValueError(f"joint {model.joint(j).name!r} is not a hinge")
                adr = int(model.jnt_qposadr[j])
                joints.append((adr, model.jnt_axis[j].copy(), model.jnt_pos[j].copy(), float(model.qpos0[adr])))
            self.links.append((model.body_pos[b].copy(), rot.reshape(3, 3), joints))
        self.site_pos, self.nq = model.site_pos[sid].copy(), max(j[0] for _, _, js in self.links for j in js) + 1
        self._q0 = model.qpos0[:self.nq].copy()
        self._cache = {}

    def _consts(self, dtype, device):
        key = (dtype, device)
        if key not in self._cache:
            t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)
            self._cache[key] = ([(t(p), t(R), bool(np.any(p)), not np.allclose(R, np.eye(3)),
                                  [(adr, t(ax), t(c), q0, bool(np.any(c))) for adr, ax, c, q0 in js])
                                 for p, R, js in self.links],
                                t(self.site_pos))
        return self._cache[key]

    def _angles(self, q) -> torch.Tensor:
        "`q` as a floating tensor (integers in the default float dtype) with last dimension >= nq."
        q = torch.as_tensor(q)
        if q.dtype == torch.bool or q.is_complex():
            raise TypeError(f"`q` must hold real joint angles (not bool or complex), got dtype {q.dtype}")
        if not q.is_floating_point(): q = q.to(torch.get_default_dtype())  # else the offsets would be cast to integers
        if q.ndim == 0 or q.shape[-1] < self.nq:
            raise ValueError(f"`q` must have last dimension >= {self.nq}, got shape {tuple(q.shape)}")
        return q

    def frames(self, q: torch.Tensor):
        "World positions (..., 3) and rotations (..., 3, 3) of every body of the chain, for joint angles `q` (..., nq)."
        q = self._angles(q)
        links, _ = self._consts(q.dtype, q.device)
        p = torch.zeros(*q.shape[:-1], 3, dtype=q.dtype, device=q.device)
        R = torch.eye(3, dtype=q.dtype, device=q.device).expand(*q.shape[:-1], 3, 3)
        out = []
        for pos, rot, has_pos, has_rot, joints in links:
            if has_pos: p = p + R @ pos
            if has_rot: R = R @ rot
            for adr, axis, anchor, q0, has_anchor in joints:
                J = _rodrigues(axis, q[..., adr] - q0)
                if has_anchor: p = p + R @ (anchor - J @ anchor)
                R = R @ J
            out.append((p, R))
        return out

    def site_from_frames(self, q: torch.Tensor) -> torch.Tensor:
        "World position (..., 3) of the site from the composed frames (plain version of `__call__`)."
        q = self._angles(q)
        p, R = self.frames(q)[-1]
        return p + R @ self._consts(q.dtype, q.device)[1]

    def __call__(self, q: torch.Tensor) -> torch.Tensor:
        """World position (..., 3) of the site for joint angles `q`
        (..., nq): matrix-free, from the site back to the world."""
        q = self._angles(q)
        links, site = self._consts(q.dtype, q.device)
        q0 = torch.as_tensor(self._q0, dtype=q.dtype, device=q.device)
        phi = q[..., :self.nq] - q0
        cos, sin = torch.cos(phi), torch.sin(phi)
        v = [site[0], site[1], site[2]]                      # components, broadcast against the batch as they meet it
        for (pos, rot, has_pos, has_rot, joints), plain in zip(reversed(links), reversed(self.links)):
            for (adr, axis, anchor, _, has_anchor), (_, ax_np, c_np, _) in zip(reversed(joints), reversed(plain[2])):
                if has_anchor: v = [v[k] - anchor[k] for k in range(3)]
                v = _rotate_components(ax_np, axis, cos[..., adr], sin[..., adr], v)
                if has_anchor: v = [v[k] + anchor[k] for k in range(3)]
            if has_rot: v = [rot[k, 0] * v[0] + rot[k, 1] * v[1] + rot[k, 2] * v[2] for k in range(3)]
            if has_pos: v = [v[k] + pos[k] if plain[0][k] != 0 else v[k] for k in range(3)]
        return torch.stack(torch.broadcast_tensors(*v), -1)


# %% [markdown]
# Check against MuJoCo's own kinematics on random joint angles (far outside the joint ranges too — the formula
# must hold for any angle), for the site and for every body's position and orientation:

# %%
def check_kinematics(model, site, n=200, seed=0):
    fk, data, rng = ArmKinematics(model, site), mujoco.MjData(model), np.random.default_rng(seed)
    q = rng.uniform(-np.pi, np.pi, (n, fk.nq))
    got_site = fk(torch.from_numpy(q)).numpy()
    np.testing.assert_allclose(fk.site_from_frames(torch.from_numpy(q)).numpy(), got_site, atol=1e-13)  # fast = plain
    got_frames = [(p.numpy(), R.numpy()) for p, R in fk.frames(torch.from_numpy(q))]
    worst = 0.0
    for i in range(n):
        data.qpos[:fk.nq] = q[i]; mujoco.mj_kinematics(model, data)
        np.testing.assert_allclose(got_site[i], data.site(site).xpos, atol=1e-12)
        for b, (p, R) in zip(fk.bodies, got_frames):
            np.testing.assert_allclose(p[i], data.xpos[b], atol=1e-12)
            np.testing.assert_allclose(R[i].ravel(), data.xmat[b], atol=1e-12)
        worst = max(worst, np.abs(got_site[i] - data.site(site).xpos).max())
    return worst
print(f"largest |torch FK - MuJoCo| (reacher fingertip): {check_kinematics(reacher_model(), 'fingertip'):.1e} m")
print(f"largest |torch FK - MuJoCo| (pusher tip):        {check_kinematics(pusher_model(), 'tip'):.1e} m")
fk = ArmKinematics(reacher_model(), "fingertip")
q_int = torch.tensor([[0, 1, 0, -1, 0, 1, 0], [0, 0, 0, 0, 0, 0, 0]])
torch.testing.assert_close(fk(q_int), fk(q_int.to(torch.get_default_dtype())), rtol=0, atol=0)   # integers: float maths
torch.testing.assert_close(fk.site_from_frames(q_int), fk(q_int.double()).to(torch.get_default_dtype()), rtol=1e-6, atol=1e-6)
assert fk(q_int)[1, 0].item() == pytest.approx(0.921)   # q = 0: stretched along +x (not 0, as with integer offsets)
with pytest.raises(TypeError, match="`q` must hold real joint angles"): fk(torch.zeros(7, dtype=torch.bool))
with pytest.raises(TypeError, match="`q` must hold real joint angles"): fk.frames(torch.zeros(7, dtype=torch.complex64))
with pytest.raises(ValueError, match=r"`q` must have last dimension >= 7"): fk(torch.zeros(6))

# %% [markdown]
# The arm's axes are all coordinate axes, so the general branch of `_rotate_components` is not exercised by the
# model; check it against the Rodrigues matrix on random axes:

# %%
g = torch.Generator().manual_seed(0)
for _ in range(5):
    n = torch.nn.functional.normalize(torch.randn(3, generator=g, dtype=torch.float64), dim=0)
    phi, v = torch.randn(10, generator=g, dtype=torch.float64), torch.randn(10, 3, generator=g, dtype=torch.float64)
    got = torch.stack(_rotate_components(n.numpy(), n, torch.cos(phi), torch.sin(phi), list(v.unbind(-1))), -1)
    torch.testing.assert_close(got, (_rodrigues(n, phi) @ v[..., None])[..., 0], rtol=1e-12, atol=1e-12)
    for e in torch.eye(3, dtype=torch.float64):  # the plane-rotation branch, both signs
        for sign in (1.0, -1.0):
            got = torch.stack(_rotate_components((sign * e).numpy(), sign * e, torch.cos(phi), torch.sin(phi), list(v.unbind(-1))), -1)
            torch.testing.assert_close(got, (_rodrigues(sign * e, phi) @ v[..., None])[..., 0], rtol=1e-12, atol=1e-12)


# %% [markdown]
# ### The MuJoCo environment base
#
# A small base class steps the simulation `frame_skip` times per action, then runs `mj_forward` so that the
# positions it reports (`site_xpos`, `xpos`) belong to the *new* joint state — after `mj_step` alone they lag one
# physics step behind, and the reward computed from the observation would not match. Optional process noise
# $N(0,\sigma^2)$ (`noise_std`, default 0 as in PETS and MPC-PSRL's code) is added to the arm's joint angles and
# velocities after each step. Rendering is off-screen (`mujoco.Renderer`; `MUJOCO_GL=egl` by default, `osmesa` also works).
# The renderer holds a GL context, which can be neither copied nor pickled, so `copy.deepcopy` and `pickle` leave it
# behind (`__getstate__`) and a copy makes its own at its first `render()` (checked under *Pictures*).

# %%
#| export
class _ArmEnv(_Env):
    "Base of the 7-DOF arm tasks: frame skip, optional process noise on the arm state, off-screen rendering."
    metadata = {"render_modes": ["rgb_array"]}
    n_arm = 7
    camera = dict(lookat=(0.3, -0.2, -0.2), distance=2.3, azimuth=135.0, elevation=-30.0)

    def __init__(self, model, frame_skip, render_mode=None, noise_std=0.0, width=480, height=480):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"`render_mode` must be None or 'rgb_array', got {render_mode!r}")
        self.model, self.data, self.frame_skip = model, mujoco.MjData(model), frame_skip
        self.render_mode, self.noise_std = render_mode, check_noise_std(noise_std)
        self.width, self.height = width, height
        self.dt = model.opt.timestep * frame_skip
        assert self.metadata["render_fps"] == round(1 / self.dt), "class metadata must match the time step"
        low, high = model.actuator_ctrlrange.T.astype(np.float32)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self._renderer = None

    def _reset_arm(self):
        mujoco.mj_resetData(self.model, self.data)  # arm at rest at q = 0 (stretched along +x)

    def _simulate(self, ctrl):
        self.data.ctrl[:] = ctrl
        mujoco.mj_step(self.model, self.data, nstep=self.frame_skip)
        if self.noise_std > 0:
            self.data.qpos[:self.n_arm] += self.noise_std * self.np_random.standard_normal(self.n_arm)
            self.data.qvel[:self.n_arm] += self.noise_std * self.np_random.standard_normal(self.n_arm)
        mujoco.mj_forward(self.model, self.data)

    def render(self):
        if self.render_mode != "rgb_array": return None
        if self._renderer is None:
            self._renderer = mujoco.Renderer(self.model, self.height, self.width)
            self._cam = mujoco.MjvCamera()
            for k, v in self.camera.items(): setattr(self._cam, k, v)
        self._renderer.update_scene(self.data, camera=self._cam)
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self):
        """Copies and pickles leave the off-screen renderer (a GL context)
        behind; a copy makes its own at its first render()."""
        state = self.__dict__.copy()
        state["_renderer"] = None
        state.pop("_cam", None)
        return state


# %% [markdown]
# ## 7-DOF reacher
#
# PETS's *reacher3d*: move the fingertip to a goal in free space. Model: the arm alone with its shoulder at the
# origin, zero gravity, motors $\pm20$, $\Delta t=0.01$ s, frame skip 2 (so one step is 0.02 s). Each episode draws a goal
# $g = (0, 0.25, 0) + N(0, 0.1^2 I_3)$; the arm starts at rest at $q=0$.
#
# **Observation** (17) $s = (q_{1..7},\ g_{x,y,z},\ \dot q_{1..7})$: joint angles (rad), goal (m, world frame), joint
# velocities (rad/s). **Reward** from $s'$ and $a$: $r = -\lVert p(q') - g\rVert^2 - 0.01\lVert a\rVert^2$, with $p$ the
# fingertip position (MuJoCo's in `step`, `ArmKinematics` in the batched function).

# %%
#| export
class ReacherEnv(_ArmEnv):
    "7-DOF reacher (PETS reacher3d): obs (q[7], goal[3], q_dot[7]); reward -|fingertip - goal|^2 - 0.01|a|^2."
    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}  # 0.01 s x frame skip 2
    goal_mean, goal_std, ctrl_cost = (0.0, 0.25, 0.0), 0.1, 0.01
    camera = dict(lookat=(0.3, 0.1, 0.0), distance=1.8, azimuth=120.0, elevation=-35.0)

    def __init__(self, render_mode=None, noise_std=0.0, width=480, height=480):
        super().__init__(reacher_model(), 2, render_mode, noise_std, width, height)
        self.observation_space = spaces.Box(-np.inf, np.inf, (17,), np.float64)
        self.goal = np.array(self.goal_mean)

    def _obs(self): return np.concatenate([self.data.qpos[:7], self.goal, self.data.qvel[:7]])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._reset_arm()
        self.goal = np.array(self.goal_mean) + self.goal_std * self.np_random.standard_normal(3)
        self.data.mocap_pos[0] = self.goal
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), {}

    def step(self, action):
        self._check_reset()
        a = check_action(action, self.action_space)
        self._simulate(a)
        dist2 = float(np.sum((self.data.site("fingertip").xpos - self.goal) ** 2))
        reward = -dist2 - self.ctrl_cost * float(a @ a)
        return self._obs(), reward, False, False, {"distance": math.sqrt(dist2)}


# %%
#| export
REACHER_KINEMATICS = ArmKinematics(reacher_model(), "fingertip")

def reacher_reward(s, a, s_next) -> torch.Tensor:
    "Reacher reward -|p(q') - goal'|^2 - 0.01|a|^2 with p the torch forward kinematics; batched."
    s, a, s_next = _sas(s, a, s_next, 17, 7)
    a = a.clamp(-20.0, 20.0)
    tip = REACHER_KINEMATICS(s_next[..., :7])
    return -((tip - s_next[..., 7:10]) ** 2).sum(-1) - ReacherEnv.ctrl_cost * (a ** 2).sum(-1)


# %% [markdown]
# ## 7-DOF pusher
#
# PETS's *pusher*: push a cylinder (radius 5 cm, sliding on the table in $x,y$) to a fixed goal with the gripper.
# Model: Pusher-v5's, goal fixed at $(0.45,-0.05,-0.323)$, $\Delta t = 0.01$ s, frame skip 4 (0.04 s per step), actions $\pm2$.
# Each episode starts the object with slide offsets $(\Delta y, \Delta x) = (-0.25, 0.15) + N(0, 0.025^2 I_2)$ from its
# body position $(0.45, -0.05)$ — i.e. around $(0.60, -0.30, -0.275)$ in the world — and the arm at rest at $q=0$.
#
# **Observation** (20) $s = (q_{1..7},\ \dot q_{1..7},\ \text{tip}_{x,y,z},\ \text{obj}_{x,y,z})$ (rad, rad/s, m, m; world frame).
# **Reward** from $s'$ and $a$: $r = -\big(1.25\,\lVert \text{obj}'-\text{goal}\rVert_1 + 0.5\,\lVert\text{obj}'-\text{tip}'\rVert_1 + 0.1\lVert a\rVert^2\big)$.
# The object's centre is 4.8 cm above the goal disc's, so the first term never drops below $1.25\times0.048=0.06$
# (PETS's cost has the same constant).

# %%
#| export
class PusherEnv(_ArmEnv):
    """7-DOF pusher (PETS): obs (q[7], q_dot[7], tip[3], object[3]);
    reward -(1.25 L1(obj-goal) + 0.5 L1(obj-tip) + 0.1|a|^2)."""
    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}  # 0.01 s x frame skip 4
    goal = np.array([0.45, -0.05, -0.323])
    object_start, object_std = (-0.25, 0.15), 0.025  # (obj_slidey, obj_slidex) offsets
    camera = dict(lookat=(0.45, -0.25, -0.3), distance=2.0, azimuth=160.0, elevation=-45.0)

    def __init__(self, render_mode=None, noise_std=0.0, width=480, height=480):
        super().__init__(pusher_model(), 4, render_mode, noise_std, width, height)
        self.observation_space = spaces.Box(-np.inf, np.inf, (20,), np.float64)
        np.testing.assert_allclose(self.model.body("goal").pos, self.goal)  # the model and the reward agree on the goal

    def _obs(self):
        d = self.data
        return np.concatenate([d.qpos[:7], d.qvel[:7], d.site("tip").xpos, d.body("object").xpos])

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self._reset_arm()
        dy, dx = np.array(self.object_start) + self.object_std * self.np_random.standard_normal(2)
        self.data.joint("obj_slidey").qpos, self.data.joint("obj_slidex").qpos = dy, dx
        mujoco.mj_forward(self.model, self.data)
        return self._obs(), {}

    def step(self, action):
        self._check_reset()
        a = check_action(action, self.action_space)
        self._simulate(a)
        obj, tip = self.data.body("object").xpos, self.data.site("tip").xpos
        dist, near = np.abs(obj - self.goal).sum(), np.abs(obj - tip).sum()
        reward = -(1.25 * dist + 0.5 * near + 0.1 * float(a @ a))
        return self._obs(), float(reward), False, False, {"object_to_goal": float(dist)}


# %%
#| export
def pusher_reward(s, a, s_next) -> torch.Tensor:
    "Pusher reward -(1.25 L1(obj' - goal) + 0.5 L1(obj' - tip') + 0.1|a|^2) from s' and a; batched."
    s, a, s_next = _sas(s, a, s_next, 20, 7)
    a = a.clamp(-2.0, 2.0)
    goal = torch.as_tensor(PusherEnv.goal, dtype=s_next.dtype, device=s_next.device)
    tip, obj = s_next[..., 14:17], s_next[..., 17:20]
    return -(1.25 * (obj - goal).abs().sum(-1) + 0.5 * (obj - tip).abs().sum(-1) + 0.1 * (a ** 2).sum(-1))


# %% [markdown]
# ## The public API: `ENVS`, `make_env`, `reward_fn`
#
# Registration happens when `ksrl.envs` is imported. `ENVS` maps the CLI's short names to a `TaskSpec` with
# everything the planner and the agent need.

# %%
#| export
@dataclass(frozen=True)
class TaskSpec:
    "What the agent needs to know about one task: ids, sizes, horizon, action bounds, reward functions, obs layout."
    name: str
    id: str
    env_class: type
    horizon: int
    obs_dim: int
    act_dim: int
    action_low: float
    action_high: float
    reward_fn: Callable
    planning_reward_fn: Callable
    obs_labels: tuple
    reward_uses: str
    doc: str = ""

_arm = lambda kind: tuple(f"q{i}" + kind for i in range(1, 8))
ENVS = {t.name: t for t in [
    TaskSpec("cartpole", "ksrl/CartPole-v0", CartPoleEnv, 200, 4, 1, -1.0, 1.0,
             cartpole_reward, cartpole_planning_reward,
             ("x", "x_dot", "theta", "theta_dot"), "s'",
             "env reward 1 until |x'|>2.4 or |theta'|>12deg, then 0 (absorbing); "
             "planning reward cos(theta') - 0.01 x'^2"),
    TaskSpec("pendulum", "ksrl/PendulumSwingUp-v0", PendulumSwingUpEnv, 200, 3, 1, -2.0, 2.0,
             pendulum_reward, pendulum_reward,
             ("cos_theta", "sin_theta", "theta_dot"), "s', a",
             "-(theta'^2 + 0.1 theta_dot'^2 + 0.001 u^2)"),
    TaskSpec("reacher", "ksrl/Reacher7DOF-v0", ReacherEnv, 150, 17, 7, -20.0, 20.0,
             reacher_reward, reacher_reward,
             _arm("") + ("goal_x", "goal_y", "goal_z") + _arm("_dot"), "s', a",
             "-|fingertip(q') - goal|^2 - 0.01|a|^2"),
    TaskSpec("pusher", "ksrl/Pusher7DOF-v0", PusherEnv, 150, 20, 7, -2.0, 2.0,
             pusher_reward, pusher_reward,
             _arm("") + _arm("_dot") + ("tip_x", "tip_y", "tip_z", "obj_x", "obj_y", "obj_z"), "s', a",
             "-(1.25 L1(obj'-goal) + 0.5 L1(obj'-tip') + 0.1|a|^2)"),
]}

for _t in ENVS.values():
    if _t.id not in gymnasium.registry:
        gymnasium.register(id=_t.id, entry_point=_t.env_class, max_episode_steps=_t.horizon)


# %%
#| export
def _task(name: str) -> TaskSpec:
    if name not in ENVS: raise ValueError(f"`name` must be one of {sorted(ENVS)}, got {name!r}")
    return ENVS[name]

def make_env(name: str, seed: int | None = None, **kwargs) -> gymnasium.Env:
    "gymnasium.make of task `name` (short name) with its time limit H; reset once with `seed` when given."
    t, seed = _task(name), check_seed(seed)
    env = gymnasium.make(t.id, **kwargs)
    if seed is not None:
        env.reset(seed=seed)
        env.action_space.seed(seed)
    return env

def reward_fn(name: str, planning: bool = False) -> Callable:
    "Batched torch reward r(s, a, s_next) -> (...,) of task `name`; `planning=True` gives the planner's reward."
    t = _task(name)
    return t.planning_reward_fn if planning else t.reward_fn


# %%
show_doc(make_env)

# %%
show_doc(reward_fn)


# %%
def task_table():
    "The tasks as a plain-text table."
    rows = [f"{'name':9} {'id':24} {'H':>4} {'d_s':>4} {'d_a':>4}  {'bounds':11} {'uses':6} reward"]
    for t in ENVS.values():
        rows.append(f"{t.name:9} {t.id:24} {t.horizon:4} {t.obs_dim:4} {t.act_dim:4}  [{t.action_low:g}, {t.action_high:g}]".ljust(60)
                    + f" {t.reward_uses:6} {t.doc}")
    return "\n".join(rows)
print(task_table())

# %%
for t in ENVS.values():
    env = make_env(t.name, seed=0)
    assert env.spec.max_episode_steps == t.horizon and env.observation_space.shape == (t.obs_dim,) == (len(t.obs_labels),)
    assert env.action_space.shape == (t.act_dim,)
    np.testing.assert_array_equal(env.action_space.low, t.action_low); np.testing.assert_array_equal(env.action_space.high, t.action_high)
    env.close()
with pytest.raises(ValueError, match="`name` must be one of"): make_env("acrobot")
with pytest.raises(ValueError, match="`render_mode`"): CartPoleEnv(render_mode="human")
for t in ENVS.values():   # step() before reset(): refused by the class itself, not only by gymnasium.make's wrapper
    env = t.env_class()
    with pytest.raises(gymnasium.error.ResetNeeded, match=rf"Cannot call {t.env_class.__name__}.step\(\) before calling reset"):
        env.step(np.zeros(t.act_dim))
    env.reset(seed=np.int64(1)); env.step(np.zeros(t.act_dim)); env.close()   # numpy seeds are seeds
for seed in (np.int64(3), np.uint32(3)):   # make_env takes numpy integers, and they seed exactly as 3 does
    np.testing.assert_array_equal(make_env("pendulum", seed=seed).unwrapped._obs(), make_env("pendulum", seed=3).unwrapped._obs())
for bad in (3.0, True, "3"):
    with pytest.raises(TypeError, match="`seed` must be None or an integer >= 0"): make_env("cartpole", seed=bad)
with pytest.raises(ValueError, match="`seed` must be >= 0"): make_env("cartpole", seed=-1)

# %% [markdown]
# ### Check: Gymnasium's environment checker
#
# It warns about two things on purpose: unbounded observation boxes (cart position, joint velocities, … have no
# physical bound here) and action boxes other than $[-1,1]$ (the paper's bounds, kept so that actions are in N·m).
# The cell ignores exactly these two messages and fails on any other warning; the action-box warning must appear for
# the three tasks whose bounds are not $[-1,1]$, and only for them.

# %%
EXPECTED_CHECK_ENV = {"unbounded obs": r".*A Box observation space (minimum|maximum) value is -?infinity",
                      "action box": r".*For Box action spaces, we recommend using a symmetric and normalized space"}
for t in ENVS.values():
    env = t.env_class()
    with warnings.catch_warnings(record=True) as caught:   # recorded, not printed: the two known ones are by design
        warnings.simplefilter("always")
        check_env(env, skip_render_check=True)
    env.close()
    kinds = set()
    for w in caught:
        kind = next((k for k, pat in EXPECTED_CHECK_ENV.items() if re.match(pat, str(w.message))), None)
        assert kind is not None, f"{t.name}: unexpected check_env warning: {w.message}"   # only the two known ones
        kinds.add(kind)
    assert ("action box" in kinds) == ((t.action_low, t.action_high) != (-1.0, 1.0)), (t.name, kinds)
print("check_env passed for", list(ENVS), "(only the expected warnings: unbounded observations, non-[-1, 1] actions)")


# %% [markdown]
# ### Check: the batched reward equals the reward `step` returns
#
# Roll each task out with random actions, sampled from a box *twice* as wide as the bounds so that clipping is
# exercised, collect $(s, a, s', r)$, and evaluate the batched function on the whole batch at once in float64
# (and once in float32, looser), with the noise on and off. For the cart-pole the two agree only up to and including
# the first failure (the batched reward is Markov, the step reward's failure absorbing), so the comparison stops
# there, and the step reward must be 0 from there on:

# %%
def rollout(name, seed=0, steps=None, scale=2.0, **kw):
    "One random-action episode of task `name`: arrays s, a, s_next, r (actions drawn from `scale` x the bounds)."
    env, rng, t = make_env(name, **kw), np.random.default_rng(seed), ENVS[name]
    obs, _ = env.reset(seed=seed)
    S, A, S2, R = [], [], [], []
    for _ in range(steps or t.horizon):
        a = rng.uniform(scale * t.action_low, scale * t.action_high, t.act_dim)
        obs2, r, term, trunc, _ = env.step(a)
        S.append(obs); A.append(a); S2.append(obs2); R.append(r); obs = obs2
        if term or trunc: break
    env.close()
    return tuple(map(np.array, (S, A, S2, R)))

def upto_first_failure(name, s, a, s2, r):
    "The transitions up to and including the cart-pole's first failure (all of them for the other tasks)."
    if name != "cartpole": return s, a, s2, r
    n = int(np.argmin(r)) + 1 if (r == 0).any() else len(r)
    assert (r[n:] == 0).all(), "step reward must stay 0 after the first failure"
    return s[:n], a[:n], s2[:n], r[:n]

def check_reward_fn(name, **kw):
    s, a, s2, r = upto_first_failure(name, *rollout(name, **kw))
    for fn in {reward_fn(name), reward_fn(name, planning=True)}:
        if fn is cartpole_planning_reward: continue  # not what step returns; checked below
        got = fn(torch.from_numpy(s), torch.from_numpy(a), torch.from_numpy(s2))
        np.testing.assert_allclose(got.numpy(), r, rtol=1e-10, atol=1e-10)
        got32 = fn(*(torch.from_numpy(x).float() for x in (s, a, s2)))
        assert got32.dtype == torch.float32
        np.testing.assert_allclose(got32.numpy(), r, rtol=1e-4, atol=1e-4 * np.abs(r).max())
    return len(r)
for name in ENVS:
    for noise in (0.0, 0.01):
        check_reward_fn(name, noise_std=noise)
print("batched reward = step reward on random transitions of all four tasks, with and without noise")

# %% [markdown]
# (For the cart-pole, float32 could in principle flip the 0/1 reward for a state within $10^{-7}$ of the boundary;
# these rollouts have none.) How many cart-pole steps the comparison covered, and that it includes a failure:

# %%
for noise in (0.0, 0.01):
    s, a, s2, r_all = rollout("cartpole", noise_std=noise); n = len(upto_first_failure("cartpole", s, a, s2, r_all)[3])
    print(f"cart-pole, noise_std={noise}: first failure at step {n - 1}, compared {n} of {len(r_all)} steps")
    assert r_all[n - 1] == 0 and (r_all[:n - 1] == 1).all()

# %% [markdown]
# The cart-pole's planning reward is reported by `step` in `info["planning_reward"]`:

# %%
env = make_env("cartpole", seed=3); obs, _ = env.reset(seed=3)
obs2, r, *_, info = env.step(np.array([0.3]))
np.testing.assert_allclose(cartpole_planning_reward(torch.tensor(obs), torch.tensor([0.3]), torch.tensor(obs2)).item(), info["planning_reward"], rtol=1e-12)

# %% [markdown]
# Broadcasting over leading axes, and bad input — the arguments a reward ignores included — and NaN:

# %%
fn = reward_fn("reacher")
out = fn(torch.zeros(17), torch.zeros(5, 30, 7), torch.zeros(5, 30, 17))
assert out.shape == (5, 30)
assert reward_fn("pusher")(np.zeros((2, 20)), np.zeros((2, 7)), np.zeros((2, 20))).shape == (2,)
with pytest.raises(ValueError, match=r"`s_next` must have last dimension 17"): fn(torch.zeros(17), torch.zeros(7), torch.zeros(16))
with pytest.raises(ValueError, match=r"`a` must have last dimension 7"): fn(torch.zeros(17), torch.zeros(6), torch.zeros(17))
# every argument is checked, also those a reward ignores (the cart-pole rewards read s' only):
for f in (cartpole_reward, cartpole_planning_reward):
    assert f(torch.zeros(5, 4), torch.zeros(1), torch.zeros(4)).shape == (5,)     # the broadcast batch shape
    with pytest.raises(ValueError, match=r"`s` has batch shape \(5,\) .* broadcast with `s_next`'s \(3,\)"):
        f(torch.zeros(5, 4), torch.zeros(1), torch.zeros(3, 4))
    with pytest.raises(ValueError, match=r"`a` has batch shape \(2,\) .* `s_next` and `s`'s \(3,\)"):
        f(torch.zeros(4), torch.zeros(2, 1), torch.zeros(3, 4))
    with pytest.raises(ValueError, match="`s` must have last dimension 4"): f(torch.zeros(3), torch.zeros(1), torch.zeros(4))
    with pytest.raises(ValueError, match="`a` must have last dimension 1"): f(torch.zeros(4), torch.zeros(2), torch.zeros(4))
    with pytest.raises(TypeError, match="`a` must hold real numbers"): f(torch.zeros(4), torch.zeros(1, dtype=torch.bool), torch.zeros(4))
    with pytest.raises(TypeError, match="`s` must hold real numbers"): f(torch.zeros(4, dtype=torch.complex64), torch.zeros(1), torch.zeros(4))
with pytest.raises(TypeError, match="`s_next` must hold real numbers"): pendulum_reward(np.zeros(3), np.zeros(1), np.ones(3, dtype=bool))
with pytest.raises(TypeError, match="`s_next` must be a tensor or array of real numbers"): pendulum_reward(np.zeros(3), np.zeros(1), "abc")
# NaN in x' or theta' propagates (it is not a failure); NaN in the velocities, which the reward ignores, does not matter
nan = float("nan")
got = cartpole_reward(torch.zeros(4), torch.zeros(1), torch.tensor([[nan, 0, 0, 0], [0, 0, nan, 0], [0, nan, 0, nan], [3.0, 0, nan, 0]]))
assert torch.isnan(got[[0, 1, 3]]).all() and got[2].item() == 1.0
assert cartpole_reward(torch.zeros(4), torch.zeros(1), torch.tensor([float("inf"), 0, 0, 0])).item() == 0.0   # inf is outside
env = make_env("pusher", seed=0)
with pytest.raises(ValueError, match=r"`action` must have shape \(7,\)"): env.step(np.zeros(6))
with pytest.raises(ValueError, match="`action` must be finite"): env.step(np.full(7, np.nan))

# %% [markdown]
# ### Check: seeding
#
# The same seed gives the same trajectory (noise, goal and object start included), a different seed a different one:

# %%
for name in ENVS:
    s_a, *_ = rollout(name, seed=5, steps=20); s_b, *_ = rollout(name, seed=5, steps=20); s_c, *_ = rollout(name, seed=6, steps=20)
    np.testing.assert_array_equal(s_a, s_b)
    assert np.abs(s_a - s_c).max() > 1e-3, name


# %% [markdown]
# ### Check: the pusher's object is moved by contact
#
# A scripted push: a Jacobian-transpose controller drives the tip towards the object's centre ($\tau = J^\top k_p(\text{obj}-\text{tip}) - k_d\dot q$,
# clipped to the bounds). With the object's collisions switched off the same script leaves it in place, so
# the displacement comes from contact and nothing else.

# %%
def scripted_push(steps=150, contact=True, seed=0):
    "Object displacement (m, in the table plane) after `steps` steps of a tip-to-object Jacobian-transpose controller."
    env = PusherEnv()
    if not contact:  # a private copy of the model in which the object collides with nothing
        env.model = copy.copy(env.model); env.model.geom_contype[env.model.body("object").geomadr[0]] = 0
        env.data = mujoco.MjData(env.model)
    start, _ = env.reset(seed=seed); obs = start
    m, d, jac = env.model, env.data, np.zeros((3, env.model.nv))
    for _ in range(steps):
        mujoco.mj_jacSite(m, d, jac, None, m.site("tip").id)
        obs, *_ = env.step(np.clip(jac[:, :7].T @ (20 * (obs[17:20] - obs[14:17])) - 0.5 * obs[7:14], -2, 2))
    return float(np.linalg.norm(obs[17:19] - start[17:19]))

moved, moved_ghost = scripted_push(), scripted_push(contact=False)
print(f"object moved {100 * moved:.2f} cm with contact, {100 * moved_ghost:.2g} cm without")
assert moved > 0.01 and moved_ghost < 1e-9

# %% [markdown]
# ## Random policy: the order of the returns
#
# Uniform random actions within the bounds, five episodes per task. These are the floors the learning curves of
# `06_agent` start from; `tests/test_envs.py` checks that they stay in the bands printed here. `episodes` must be at
# least 1: an empty array of returns has no mean, and a band check on it would compare NaN.

# %%
#| export
RANDOM_RETURN_BANDS = {"cartpole": (5, 60), "pendulum": (-2100, -1500),
                       "reacher": (-2000, -1200), "pusher": (-450, -200)}

def random_returns(name: str, episodes: int = 5, seed: int = 0) -> np.ndarray:
    "Undiscounted returns of `episodes` (>= 1) episodes of uniform random actions within the bounds of task `name`."
    t, seed = _task(name), check_seed(seed, allow_none=False)
    if isinstance(episodes, (bool, np.bool_)) or not isinstance(episodes, numbers.Integral):
        raise TypeError(f"`episodes` must be an integer >= 1, got {type(episodes).__name__} {episodes!r}")
    if episodes < 1:
        raise ValueError(f"`episodes` must be >= 1 (an empty set of returns has no mean), got {episodes!r}")
    rng, out = np.random.default_rng(seed), []
    env = make_env(name)
    for ep in range(episodes):
        env.reset(seed=seed + ep)
        total, done = 0.0, False
        while not done:
            _, r, term, trunc, _ = env.step(rng.uniform(t.action_low, t.action_high, t.act_dim))
            total += r
            done = term or trunc
        out.append(total)
    env.close()
    return np.array(out)


# %%
for name in ENVS:
    R = random_returns(name)
    lo, hi = RANDOM_RETURN_BANDS[name]
    print(f"{name:9} random-policy return {R.mean():9.1f} ± {R.std():6.1f}   (band {lo}..{hi})")
    assert lo < R.mean() < hi
for bad in (0, -1, np.int64(0)):
    with pytest.raises(ValueError, match="`episodes` must be >= 1"): random_returns("cartpole", episodes=bad)
for bad in (2.0, True, None):
    with pytest.raises(TypeError, match="`episodes` must be an integer >= 1"): random_returns("cartpole", episodes=bad)
with pytest.raises(TypeError, match="`seed` must be an integer >= 0"): random_returns("cartpole", episodes=1, seed=None)
assert random_returns("cartpole", episodes=np.int64(2), seed=np.int64(7)).tolist() == random_returns("cartpole", 2, 7).tolist()


# %% [markdown]
# The same random policy as data: `random_transitions` returns `steps` transitions $(s, a, s', r)$ of uniform random
# actions, episodes back to back (the model chapter fits its first models on them, the agent's first episode is one).

# %%
#| export
def random_transitions(name: str, steps: int, seed: int = 0):
    "(S, A, S2, R) float64 arrays of `steps` uniform-random-action steps of task `name` (episodes back to back)."
    t, rng = ENVS[name], np.random.default_rng(seed)
    env = make_env(name)
    obs, _ = env.reset(seed=seed)
    out = []
    for i in range(steps):
        a = rng.uniform(t.action_low, t.action_high, t.act_dim)
        obs2, r, term, trunc, _ = env.step(a)
        out.append((obs, a, obs2, r))
        obs = obs2
        if term or trunc:
            obs, _ = env.reset(seed=seed + i + 1)
    env.close()
    return tuple(np.array(v, dtype=np.float64) for v in zip(*out))


# %%
S_, A_, S2_, R_ = random_transitions("pendulum", 450, seed=3)
t_ = ENVS["pendulum"]
assert S_.shape == S2_.shape == (450, t_.obs_dim) and A_.shape == (450, t_.act_dim) and R_.shape == (450,)
assert ((A_ >= t_.action_low) & (A_ <= t_.action_high)).all()
joined = np.abs(S2_[:-1] - S_[1:]).max(1) == 0      # s' of one step is s of the next, except where an episode ends
assert joined.sum() == 450 - 1 - (450 - 1) // t_.horizon and not joined[t_.horizon - 1]
for x, y in zip(random_transitions("pendulum", 450, seed=3), (S_, A_, S2_, R_)):
    np.testing.assert_array_equal(x, y)                # the seed fixes the data
print(f"pendulum: 450 random transitions, {int((~joined).sum())} episode boundaries, mean reward {R_.mean():.2f}")

# %% [markdown]
# The cart-pole's random-policy return is the number of steps before the first failure. Over 100 episodes, compare
# it with what the Markov indicator would have summed (which counts steps back inside the bounds after a failure):

# %%
ret = [rollout("cartpole", seed=ep, scale=1.0) for ep in range(100)]
absorbing = np.array([r.sum() for *_, r in ret])
markov = np.array([cartpole_reward(s, a, s2).sum().item() for s, a, s2, _ in ret])
print(f"cart-pole, 100 random episodes: return {absorbing.mean():.2f} ± {absorbing.std():.2f} (min {absorbing.min():.0f}, "
      f"max {absorbing.max():.0f}); Markov sum {markov.mean():.2f}; {(markov != absorbing).sum()} episodes differ, "
      f"by at most {(markov - absorbing).max():.0f} steps")
assert (markov >= absorbing).all() and RANDOM_RETURN_BANDS["cartpole"][0] < absorbing.mean() < RANDOM_RETURN_BANDS["cartpole"][1]


# %% [markdown]
# ## Pictures
#
# A frame of each task after 30 random steps (MuJoCo renders off-screen; the two classic tasks are drawn by `_Raster`):

# %%
#| export
def can_render() -> tuple[bool, str]:
    "Whether MuJoCo can render off-screen here, and why not (MUJOCO_GL backend, EGL/OSMesa libraries)."
    if _GL_IMPORT_ERROR: return False, _GL_IMPORT_ERROR
    try:
        m = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom type='sphere' size='.1'/></worldbody></mujoco>")
        with mujoco.Renderer(m, 8, 8) as r:
            r.update_scene(mujoco.MjData(m))
            r.render()
        return True, f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}"
    except Exception as e:  # no display, no EGL/OSMesa library, ...
        return False, f"MuJoCo cannot render with MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}: {type(e).__name__}: {e}"


# %%
ok, why = can_render(); print(why)
if ok:
    fig, axes = plt.subplots(1, 4, figsize=(16, 4))
    for ax, name in zip(axes, ENVS):
        env = make_env(name, render_mode="rgb_array"); env.reset(seed=1); rng = np.random.default_rng(1)
        for _ in range(30): env.step(rng.uniform(ENVS[name].action_low, ENVS[name].action_high, ENVS[name].act_dim))
        img = env.render(); env.close()
        assert img.dtype == np.uint8 and img.ndim == 3 and img.std() > 5, name  # a picture, not a blank frame
        ax.imshow(img); ax.set_title(ENVS[name].id); ax.axis("off")
    plt.tight_layout(); plt.show()

# %% [markdown]
# Copies and pickles of an environment that has rendered: the arm environments' `mujoco.Renderer` (a GL context) stays
# behind, and the copy renders the same picture with a renderer of its own and continues from the same state (random
# generator included). Where MuJoCo cannot render, a stand-in renderer that refuses to be copied (a lock) checks the same:

# %%
import pickle, threading

# %%
for name in ENVS:
    arm, a = name in ("reacher", "pusher"), np.full(ENVS[name].act_dim, 0.1)
    env = make_env(name, seed=0, render_mode="rgb_array"); env.step(np.zeros(ENVS[name].act_dim))
    img = env.render() if ok else None
    if arm and not ok: env.unwrapped._renderer = threading.Lock()   # unpicklable, like the GL context
    for twin in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        if arm: assert twin.unwrapped._renderer is None
        if ok: np.testing.assert_array_equal(twin.render(), img)   # its own renderer, the same picture
        (o1, r1, *_), (o2, r2, *_) = copy.deepcopy(env).step(a), twin.step(a)
        np.testing.assert_array_equal(o1, o2); assert r1 == r2
        twin.close()
    if arm and not ok: env.unwrapped._renderer = None
    env.close()
print("deepcopy and pickle after render():", list(ENVS), "(real renderer)" if ok else "(stand-in renderer)")


# %% [markdown]
# A short rollout of each task under random actions: the observation components and the reward per step, with the part
# of the reward that is control cost. That part is measured with the batched reward itself, as $r(s,0,s')-r(s,a,s')$ (all four
# rewards are a state term minus a control term, so this isolates the control term without restating its constant):

# %%
def control_cost(name, s, a, s2):
    "The control-cost part of task `name`'s reward on each transition: r(s, 0, s') - r(s, a, s') (>= 0)."
    fn, t = reward_fn(name), lambda x: torch.from_numpy(x)
    return (fn(t(s), torch.zeros_like(t(a)), t(s2)) - fn(t(s), t(a), t(s2))).numpy()

fig, axes = plt.subplots(2, 4, figsize=(18, 6), sharex="col")
shares = {}
for j, name in enumerate(ENVS):
    t = ENVS[name]
    s, a, s2, r = rollout(name, seed=2, scale=1.0)
    ctrl = control_cost(name, s, a, s2); shares[name] = (r, ctrl)
    show = range(t.obs_dim) if t.obs_dim <= 4 else ([7, 8, 9] if name == "reacher" else [14, 15, 16, 17, 18, 19])
    for k in show: axes[0, j].plot(s2[:, k], label=t.obs_labels[k])
    if name == "reacher":
        tip = REACHER_KINEMATICS(torch.from_numpy(s2[:, :7])).numpy()
        for k, c in enumerate("xyz"): axes[0, j].plot(tip[:, k], "--", label=f"tip_{c}")
    axes[0, j].set_title(t.id); axes[0, j].legend(fontsize=7, ncol=2)
    axes[1, j].plot(r, label="reward"); axes[1, j].plot(-ctrl, "--", label="− control cost")
    axes[1, j].set(xlabel="step", ylabel="reward"); axes[1, j].legend(fontsize=7)
plt.tight_layout(); plt.show()

# %% [markdown]
# Reading the figure. The cart-pole scores 1 until the pole passes 12° or the cart the track's end (here at step 14, printed below), then 0; its reward has
# no control term. The pendulum hangs and swings a little: its reward is almost all angle cost ($-\theta^2\approx-\pi^2$ when
# hanging). The reacher's random-action reward is **mostly control cost**: $0.01\lVert a\rVert^2$ with $a\sim U(-20,20)^7$ has mean
# $0.01\cdot7\cdot20^2/3=9.33$ per step, against a distance term of well under one. So the reacher's random-policy return mostly
# measures how hard the motors push, and a planner gains most of it by pushing less. The pusher's control cost is about half its
# reward. Measured on the rollouts above, against the expected control cost $c\,d_a\,a_{\max}^2/3$ for uniform actions, with the
# coefficient $c$ read off the reward at a unit action:

# %%
share = {}
for name, (r, ctrl) in shares.items():
    t = ENVS[name]; e1 = np.eye(t.act_dim)[:1]; z = np.zeros((1, t.obs_dim))
    coef = control_cost(name, z, e1, z)[0]                          # c: the cost of a unit action
    expected, se = coef * t.act_dim * t.action_high ** 2 / 3, ctrl.std(ddof=1) / np.sqrt(len(ctrl))
    share[name] = ctrl.sum() / -r.sum() if r.sum() < 0 else 0.0
    print(f"{name:9} reward per step {r.mean():7.3f}; control cost {ctrl.mean():.3f} ± {se:.3f} per step "
          f"(expected {expected:.3f}): {100 * share[name]:.1f}% of the cost")
    assert abs(ctrl.mean() - expected) <= 4 * se + 1e-12
print("cart-pole: first failure at step", int(np.argmin(shares["cartpole"][0])))
assert share["reacher"] > 0.8 and 0.3 < share["pusher"] < 0.7 and share["pendulum"] < 0.01
assert (shares["cartpole"][1] == 0).all()                           # no control term


# %% [markdown]
# ## Speed
#
# The planner evaluates the reward on `(popsize, horizon)` predicted transitions per CEM iteration — $500\times30$ for
# the cart-pole, up to 5 iterations per step — and one planning step should cost about 50 ms (measured on a 2-core machine before this package existed). So a
# reward call on $500\times30$ states must take a small fraction of that. `benchmark_envs` measures both the
# environments (steps per second through `gymnasium.make`'s wrappers, random actions) and the batched rewards.
#
# `threads=1` by default: these are small kernels (15 000 × 3 floats), for which extra torch intra-op threads cost
# more in synchronisation than they gain, especially on a machine whose cores are shared. The cell below measures
# the same calls with `threads=2` in the same run and prints the ratio; it is a property of the machine and its
# load at the time (the saved output is from the shared 2-core development machine), so it is printed, not
# asserted. The planner should measure before raising `torch.set_num_threads`.

# %%
#| export
def benchmark_envs(n_steps: int = 2000, batch: tuple = (500, 30), repeats: int = 20, device: str = "cpu",
                   dtype=torch.float32, budget_s: float = 0.05, names=None, threads: int | None = 1,
                   verbose: bool = True) -> list[dict]:
    """Steps/s of each environment and evaluations/s of each batched
    reward on `batch` states (torch `threads`); prints a table."""
    rows, old_threads = [], torch.get_num_threads()
    if threads: torch.set_num_threads(threads)
    try: rows = _bench(n_steps, batch, repeats, device, dtype, budget_s, names)
    finally: torch.set_num_threads(old_threads)
    if verbose: print(_bench_table(rows, batch, dtype, device, threads or old_threads, budget_s))
    return rows

def _bench(n_steps, batch, repeats, device, dtype, budget_s, names):
    rows = []
    for name in names or ENVS:
        t, rng = _task(name), np.random.default_rng(0)
        env = make_env(name, seed=0)
        acts = rng.uniform(t.action_low, t.action_high, (n_steps, t.act_dim))
        t0 = time.perf_counter()
        for a in acts:
            *_, term, trunc, _ = env.step(a)
            if term or trunc: env.reset()
        env_sps = n_steps / (time.perf_counter() - t0)
        env.close()
        g = torch.Generator().manual_seed(0)
        s, s2 = (torch.randn(*batch, t.obs_dim, generator=g).to(device, dtype) for _ in range(2))
        a = torch.rand(*batch, t.act_dim, generator=g).to(device, dtype) * (t.action_high - t.action_low) + t.action_low
        for fn_name, fn in {"reward": t.reward_fn, "planning_reward": t.planning_reward_fn}.items():
            if fn_name == "planning_reward" and fn is t.reward_fn: continue
            with torch.inference_mode():
                fn(s, a, s2)  # warm-up
                if device != "cpu": torch.cuda.synchronize()
                t0 = time.perf_counter()
                for _ in range(repeats): fn(s, a, s2)
                if device != "cpu": torch.cuda.synchronize()
                per_call = (time.perf_counter() - t0) / repeats
            rows.append(dict(env=name, fn=fn_name, env_steps_per_s=env_sps, reward_call_ms=1e3 * per_call,
                             reward_states_per_s=math.prod(batch) / per_call, share_of_budget=per_call / budget_s))
    return rows

def _bench_table(rows, batch, dtype, device, threads, budget_s):
    out = [f"batch {batch}, {dtype}, {device}, torch threads {threads}",
           f"{'env':9} {'function':16} {'env steps/s':>12} {'reward call (ms)':>17} {'states/s':>12} "
           f"{'of ' + str(int(budget_s * 1e3)) + ' ms':>9}"]
    for r in rows:
        out.append(f"{r['env']:9} {r['fn']:16} {r['env_steps_per_s']:12,.0f} {r['reward_call_ms']:17.2f} "
                   f"{r['reward_states_per_s']:12,.0f} {100 * r['share_of_budget']:8.1f}%")
    return "\n".join(out)


# %%
bench = benchmark_envs(n_steps=1000, repeats=10)
assert {r["env"] for r in bench} == set(ENVS) and all(r["reward_call_ms"] > 0 for r in bench)  # timings: printed, never asserted (noisy machines)
bench2 = benchmark_envs(n_steps=1000, repeats=10, threads=2)
for r1, r2 in zip(bench, bench2):
    print(f"{r1['env']:9} {r1['fn']:16} 2 threads / 1 thread, reward call time: {r2['reward_call_ms'] / r1['reward_call_ms']:5.2f}x")

# %% [markdown]
# ## Summary
#
# * Four tasks as Gymnasium environments with shared conventions: the reward of a step is scored on the next state (and the
#   action's control cost), out-of-bounds actions are clipped, episodes never end early, and every random draw comes from the
#   environment's seeded generator.
# * Each reward exists twice — inside `step`, and as a batched torch function of $(s,a,s')$ for the planner — and the two agree
#   on random rollouts (the cart-pole's only up to its first failure, because its step reward is absorbing).
# * Under random actions the reacher's reward is mostly control cost, the pusher's about half, the pendulum's almost all
#   angle cost: keep that in mind when reading learning curves that start from these returns.
#
# ## Exercises
#
# 1. Cart-pole without noise, released at rest from $\theta=0.05$ rad with $x=\dot x=0$, no force. At which step (counting from 0)
#    does the step reward first become 0?
# 2. What is the expected control cost per step of the reacher and of the pusher under uniform random actions within *half*
#    the bounds (each coordinate uniform on $[\frac12\text{low},\frac12\text{high}]$)?
# 3. The planner calls `reacher_reward` with `s` of shape `(500, 30, 17)`, `a` of shape `(500, 30, 7)` and `s_next` of shape
#    `(500, 30, 17)`. What shape comes back? And with `a` of shape `(7,)` (one action for every state)?
#
# The hidden cell below checks the answers.

# %%
#| hide
env = CartPoleEnv(noise_std=0.0); env.reset(seed=0); env.state = np.array([0.0, 0.0, 0.05, 0.0])
first = next(t for t in range(200) if env.step(np.zeros(1))[1] == 0.0)
assert first == 27 and abs(env.state[2]) > CartPoleEnv.theta_threshold and abs(env.state[0]) < 0.1   # exercise 1
rng = np.random.default_rng(0)
# exercise 2: 0.01 · 7 · 10²/3 = 2.33 (reacher) and 0.1 · 7 · 1²/3 = 0.233 (pusher); on the full bounds it would be 4 times that
for name, answer in (("reacher", 2.33), ("pusher", 0.233)):
    t = ENVS[name]; a = rng.uniform(t.action_low / 2, t.action_high / 2, (200_000, t.act_dim)); z = np.zeros((len(a), t.obs_dim))
    c = control_cost(name, z, a, z)
    assert abs(c.mean() - answer) < 4 * c.std() / np.sqrt(len(c)) + 0.005 * answer, (name, c.mean())
g = torch.Generator().manual_seed(0)
s_b, a_b = torch.randn(500, 30, 17, generator=g), torch.randn(500, 30, 7, generator=g)                 # exercise 3
assert reacher_reward(s_b, a_b, s_b).shape == (500, 30) == reacher_reward(s_b, a_b[0, 0], s_b).shape
