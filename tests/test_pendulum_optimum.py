"""scripts/pendulum_optimum.py: the reference controller for the pendulum-2d table."""

import importlib.util
import math
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest

from robustdrl.envs.native import make_native, pendulum_dynamics
from robustdrl.evaluation import evaluate_robustness

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "pendulum_optimum.py"


@pytest.fixture(scope="module")
def optimum():
    spec = importlib.util.spec_from_file_location("pendulum_optimum", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_its_transition_is_the_native_envs(optimum):
    # Broadcast arrays in, element by element the native env's step out.
    rng = np.random.default_rng(0)
    for mass, length in [(1.0, 1.0), (2.0, 0.5), (0.5, 2.0)]:
        physics = make_native("Pendulum-v1").physics(mass=mass, pendulum_length=length)
        theta, speed, torque = rng.uniform(-4, 4, (5, 1)), rng.uniform(-8, 8, (5, 1)), rng.uniform(-2, 2, (1, 4))
        next_theta, next_speed, mine = optimum.step(theta, speed, torque, physics)
        assert next_theta.shape == next_speed.shape == mine.shape == (5, 4)
        for i, j in np.ndindex(5, 4):
            state, reward, _ = pendulum_dynamics(jnp.asarray([theta[i, 0], speed[i, 0]], jnp.float32),
                                                 jnp.asarray([torque[0, j]]), physics)
            np.testing.assert_allclose([next_theta[i, j], next_speed[i, j], mine[i, j]],
                                       [*np.asarray(state), float(reward)], rtol=1e-5, atol=1e-5)
            # and the formula of Gymnasium's Pendulum-v1 (g = 10)
            accel = 15.0 / length * np.sin(theta[i, 0]) + 3.0 / (mass * length**2) * torque[0, j]
            np.testing.assert_allclose(next_speed[i, j], np.clip(speed[i, 0] + 0.05 * accel, -8, 8), rtol=1e-4, atol=1e-4)


def test_interpolation_is_exact_at_nodes_and_weights_sum_to_one(optimum):
    grid = optimum.StateGrid(12, 9)
    values = np.random.default_rng(1).normal(size=grid.size)
    theta, speed = np.meshgrid(grid.angles, grid.speeds, indexing="ij")
    np.testing.assert_allclose(grid.interpolate(values, theta, speed).ravel(), values, atol=1e-12)
    _, weight = grid.neighbours(np.array([0.3, -3.0, math.pi - 1e-3]), np.array([7.99, -8.5, 0.1]))
    np.testing.assert_allclose(weight.sum(-1), 1.0)
    assert (weight >= -1e-12).all()


def test_the_controller_swings_up_at_nominal_physics(optimum):
    # A coarse grid is enough to swing up and balance; a wrong value or a wrong sign would not be.
    grid = optimum.StateGrid(91, 61)
    torques = np.linspace(-2.0, 2.0, 11)
    physics = make_native("Pendulum-v1").physics()
    values = optimum.policy_iteration(physics, grid, torques, 0.99)
    controller = optimum.greedy_controller(values, physics, grid, torques, 0.99)
    table = evaluate_robustness(controller, "Pendulum-v1", {"mass": [1.0], "pendulum_length": [1.0]}, episodes=4)
    assert table["return"].mean() > -250  # TD3 after 20k steps: about -165; no torque: below -1000
    zero = evaluate_robustness(lambda obs: np.zeros(1, np.float32), "Pendulum-v1",
                               {"mass": [1.0], "pendulum_length": [1.0]}, episodes=4)
    assert zero["return"].mean() < -500
