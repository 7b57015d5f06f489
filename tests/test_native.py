"""JAX-native envs reproduce the Gymnasium ones step for step (perturbed physics included)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from robustdrl.envs import make_env
from robustdrl.envs.native import NATIVE_ENVS, EnvState, make_native, wrap_angle
from robustdrl.errors import InvalidInputError

CASES = [
    ("CartPole-v1", {}, [0.01, 0.02, -0.03, 0.01], "discrete"),
    ("CartPole-v1", {"pole_length": 1.7, "cart_mass": 0.6, "force_mag": 7.0}, [0.02, -0.1, 0.04, 0.2], "discrete"),
    ("Acrobot-v1", {}, [0.05, -0.05, 0.02, 0.01], "discrete"),
    ("Acrobot-v1", {"link_length_1": 1.3, "link_mass_2": 1.4}, [0.08, 0.03, -0.05, 0.1], "discrete"),
    ("Pendulum-v1", {}, [2.0, 0.5], "continuous"),
    ("Pendulum-v1", {"mass": 1.3, "pendulum_length": 0.8, "gravity": 9.0}, [-1.0, -0.4], "continuous"),
]


def actions_for(env, kind, n, rng):
    if kind == "discrete":
        return rng.integers(0, env.action_space.n, n)
    return rng.uniform(-2.5, 2.5, (n, 1)).astype(np.float32)  # includes out-of-range torques (clipped)


@pytest.mark.parametrize("env_id, params, initial, kind", CASES)
def test_same_trajectory_as_gymnasium(env_id, params, initial, kind):
    rng = np.random.default_rng(0)
    native = make_native(env_id)
    physics = native.physics(**params)
    gym_env = make_env(env_id, **params)
    gym_env.reset(seed=0)
    gym_env.unwrapped.state = np.asarray(initial, np.float64)
    state = EnvState(jnp.asarray(initial, jnp.float32), jnp.int32(0))
    step = jax.jit(native.step)
    # Acrobot is chaotic: float32 vs float64 separates after ~100 steps, so compare a horizon over
    # which rounding has not been amplified; CartPole and Pendulum are compared over whole episodes.
    horizon = 60 if env_id.startswith("Acrobot") else native.max_episode_steps
    actions = actions_for(gym_env, kind, horizon, rng)
    for t in range(horizon):
        g_obs, g_reward, g_terminated, g_truncated, _ = gym_env.step(actions[t])
        state, obs, reward, terminated, truncated = step(state, jnp.asarray(actions[t]), physics)
        np.testing.assert_allclose(np.asarray(obs), g_obs, rtol=1e-3, atol=1e-3, err_msg=f"step {t}")
        assert float(reward) == pytest.approx(float(g_reward), rel=1e-3, abs=1e-3)
        assert bool(terminated) == g_terminated and bool(truncated) == g_truncated, f"step {t}"
        if g_terminated or g_truncated:
            break


def test_time_limit_is_truncation_not_termination():
    native = make_native("Pendulum-v1")
    physics = native.physics()
    state, _ = native.reset(jax.random.PRNGKey(0), physics)
    for _ in range(native.max_episode_steps):
        state, _, _, terminated, truncated = native.step(state, jnp.zeros((1,)), physics)
    assert bool(truncated) and not bool(terminated)


def test_a_longer_pole_changes_the_dynamics_the_same_way():
    native = make_native("CartPole-v1")
    start = EnvState(jnp.asarray([0.0, 0.0, 0.1, 0.0]), jnp.int32(0))
    short = native.step(start, jnp.int32(1), native.physics(pole_length=0.5))[1]
    long = native.step(start, jnp.int32(1), native.physics(pole_length=2.0))[1]
    # Angular acceleration of the cart-pole equations at θ = 0.1 rad, pushing right:
    # θ̈ = (g sinθ − cosθ·temp) / (l (4/3 − m_p cos²θ / M)), temp = F / M, l = half length.
    def expected(half_length):
        temp = 10.0 / 1.1
        c, s = np.cos(0.1), np.sin(0.1)
        return (9.8 * s - c * temp) / (half_length * (4 / 3 - 0.1 * c**2 / 1.1))

    assert float(short[3]) == pytest.approx(0.02 * expected(0.25), rel=1e-4)
    assert float(long[3]) == pytest.approx(0.02 * expected(1.0), rel=1e-4)
    assert abs(float(long[3])) < abs(float(short[3]))  # a longer pole turns more slowly


def test_parameters_are_validated_like_gymnasium():
    native = make_native("CartPole-v1")
    with pytest.raises(InvalidInputError, match="pole_length"):
        native.physics(pole_len=1.0)
    with pytest.raises(InvalidInputError):
        native.physics(pole_mass=-1.0)
    with pytest.raises(InvalidInputError):
        native.physics(pole_length=float("nan"))
    with pytest.raises(InvalidInputError, match="no effect"):
        make_native("Acrobot-v1").physics(link_length_2=2.0)
    with pytest.raises(InvalidInputError, match="JAX-native"):
        make_native("Hopper-v5")
    assert set(NATIVE_ENVS) == {"CartPole-v1", "Acrobot-v1", "Pendulum-v1"}


def test_wrap_angle_matches_the_while_loop():
    def wrap(x):
        while x > np.pi:
            x -= 2 * np.pi
        while x < -np.pi:
            x += 2 * np.pi
        return x

    for x in [-10.0, -3.2, -1.0, 0.0, 3.1, 3.2, 7.0, 12.6]:
        assert float(wrap_angle(jnp.float32(x))) == pytest.approx(wrap(x), abs=1e-5)


def test_physics_grid_stacks_values():
    grid = make_native("CartPole-v1").physics_grid("pole_length", [0.5, 1.0, 2.0])
    np.testing.assert_allclose(np.asarray(grid["length"]), [0.25, 0.5, 1.0])
    np.testing.assert_allclose(np.asarray(grid["polemass_length"]), [0.025, 0.05, 0.1], rtol=1e-6)
