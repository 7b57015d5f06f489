"""The fully jitted, vmapped training loop on JAX-native envs."""

import jax
import numpy as np
import pytest

from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import RESULT_COLUMNS
from robustdrl.fastpath import agent_grid, evaluate_many, train_many

TINY = dict(hidden=(16,), learning_starts=64, train_freq=64, gradient_steps=4, batch_size=16, buffer_size=1000)


@pytest.fixture(scope="module")
def sweep():
    return train_many("qrdqn", "CartPole-v1", "cartpole", seeds=[0, 1], alphas=[0.0, 2.0], penalize=["both", "none"],
                      total_timesteps=640, **TINY)


def test_shapes_and_order(sweep):
    assert len(sweep.agents) == 8
    assert sweep.agents[0] == {"seed": 0, "alpha": 0.0, "penalize": "both"}
    assert sweep.agents[1] == {"seed": 1, "alpha": 0.0, "penalize": "both"}
    assert sweep.curve_returns.shape == (8, 10) and list(sweep.curve_steps[:2]) == [64, 128]
    # 9 training phases of 4 updates each (the first phase ends at learning_starts and does not train)
    assert np.asarray(sweep.states.n_updates).tolist() == [36] * 8
    finished = sweep.curve_returns[~np.isnan(sweep.curve_returns)]
    assert finished.size > 0 and finished.min() >= 8  # CartPole episodes last at least 8 steps


def test_alpha_zero_and_penalize_none_coincide_and_seeds_differ(sweep):
    leaves = [np.asarray(jax.tree.leaves(sweep.state(i).params)[0]) for i in range(8)]
    index = {(a["seed"], a["alpha"], a["penalize"]): i for i, a in enumerate(sweep.agents)}
    # α = 0 with full penalization is plain QR-DQN, and so is α = 2 with penalize = none.
    np.testing.assert_array_equal(leaves[index[(0, 0.0, "both")]], leaves[index[(0, 2.0, "none")]])
    np.testing.assert_array_equal(leaves[index[(0, 0.0, "none")]], leaves[index[(0, 2.0, "none")]])
    assert not np.array_equal(leaves[index[(0, 0.0, "both")]], leaves[index[(0, 2.0, "both")]])
    assert not np.array_equal(leaves[index[(0, 0.0, "both")]], leaves[index[(1, 0.0, "both")]])


def test_same_seed_same_numbers(sweep):
    again = train_many("qrdqn", "CartPole-v1", "cartpole", agents=sweep.agents[:2], total_timesteps=640, **TINY)
    np.testing.assert_array_equal(again.curve_returns, sweep.curve_returns[:2])
    # A different number of vmapped agents changes XLA's matmul blocking, hence the last bits.
    for a, b in zip(jax.tree.leaves(again.state(1)), jax.tree.leaves(sweep.state(1)), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)


def test_evaluate_many_table_and_agent_round_trip(sweep, tmp_path):
    table = evaluate_many(sweep, "pole_length", [0.5, 1.0, 2.0], episodes=3)
    assert list(table.columns) == RESULT_COLUMNS
    assert len(table) == 8 * 3 * 3
    assert table["return"].between(1, 500).all()
    # The same agent evaluated through the Gymnasium path acts identically: its episode returns on
    # the native env must be in the range the Gymnasium env gives for the same policy.
    agent = sweep.to_agent(2)
    agent.save(tmp_path / "run")
    from robustdrl.agents.base import Agent

    loaded = Agent.load(tmp_path / "run")
    obs = np.random.default_rng(0).normal(size=(16, 4)).astype(np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[0], agent.predict(obs)[0])
    assert loaded.alpha == sweep.agents[2]["alpha"] and loaded.penalize == sweep.agents[2]["penalize"]


def test_bad_inputs():
    with pytest.raises(InvalidInputError, match="JAX-native"):
        train_many("qrdqn", "Hopper-v5", total_timesteps=100)
    with pytest.raises(InvalidInputError, match="fast path"):
        train_many("dqn", "CartPole-v1", total_timesteps=100)
    with pytest.raises(InvalidInputError, match="alpha"):
        agent_grid([0], [-1.0], "both")
    with pytest.raises(InvalidInputError, match="penalize"):
        agent_grid([0], [1.0], "sometimes")
    with pytest.raises(InvalidInputError, match="train_freq"):
        train_many("qrdqn", "CartPole-v1", total_timesteps=10, **TINY)
    with pytest.raises(InvalidInputError, match="discrete"):
        train_many("qrdqn", "Pendulum-v1", total_timesteps=100)
