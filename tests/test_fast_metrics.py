"""The fast path trains exactly the steps asked and logs one metrics.csv row per episode, as the
host loop does: the tail after the last whole phase, the episodes' lengths and returns, the
training metrics in force when each episode ended."""

from __future__ import annotations

import numpy as np
import pytest

from robustdrl.agents.base import METRIC_FIELDS
from robustdrl.agents.qrdqn import epsilon_schedule
from robustdrl.fastpath import train_many

TINY_QRDQN = {"learning_starts": 500, "train_freq": 256, "gradient_steps": 8, "batch_size": 32, "hidden": (16,)}


@pytest.fixture(scope="module")
def qrdqn_run():
    # 1000 = 3 x 256 + 232: a tail of 232 steps after the last training phase.
    return train_many("qrdqn", "CartPole-v1", "cartpole", seeds=[0, 1], total_timesteps=1000, **TINY_QRDQN)


def test_the_run_has_every_step_asked_and_its_tail(qrdqn_run):
    assert list(qrdqn_run.curve_steps) == [256, 512, 768, 1000]
    for index in range(2):
        agent = qrdqn_run.to_agent(index)
        assert agent.num_timesteps == 1000
        rows = agent.metrics
        assert len(rows) == qrdqn_run.curve_episodes[index].sum() > 10
        assert rows[-1]["step"] > 768  # episodes end in the tail too
        # Consecutive episodes: each starts where the one before ended, and none runs past the run.
        steps = np.array([row["step"] for row in rows])
        lengths = np.array([row["episode_length"] for row in rows])
        np.testing.assert_array_equal(np.diff(np.concatenate([[0], steps])), lengths)
        assert steps[-1] <= 1000 and 1000 - steps[-1] < 500  # CartPole's episodes end in 500 steps


def test_rows_are_the_host_loops_columns_and_cartpole_returns_equal_lengths(qrdqn_run):
    rows = qrdqn_run.to_agent(0).metrics
    assert list(rows[0]) == METRIC_FIELDS
    assert [row["episode"] for row in rows] == list(range(1, len(rows) + 1))
    # CartPole pays 1 per step: an episode's return is its length.
    assert all(row["episode_return"] == row["episode_length"] for row in rows)
    assert all(np.isfinite(row["time"]) and np.isfinite(row["exploration"]) for row in rows)


def test_loss_is_the_latest_training_phases_and_exploration_the_schedule(qrdqn_run):
    rows = qrdqn_run.to_agent(0).metrics
    # The first training phase ends at step 512 (> learning_starts 500); an episode ending at or
    # before it is logged before it trained, as on the host.
    assert all(np.isnan(row["loss"]) for row in rows if row["step"] <= 512)
    assert all(np.isfinite(row["loss"]) for row in rows if row["step"] > 512)
    assert len({row["loss"] for row in rows if row["step"] > 512}) >= 2  # phases 3 and 4 differ
    config = qrdqn_run.config
    for row in rows:
        assert row["exploration"] == pytest.approx(epsilon_schedule(row["step"] - 1, 1000, config))


def test_ppo_rows_count_each_envs_steps():
    result = train_many("ppo", "CartPole-v1", "ppo-cartpole", seeds=[0], total_timesteps=600, n_envs=2,
                        n_steps=64, n_epochs=1, batch_size=64)
    agent = result.to_agent(0)
    assert agent.num_timesteps == 640  # whole rollouts, rounded up as on the host
    rows = agent.metrics
    assert len(rows) == result.curve_episodes[0].sum() > 10
    assert all(row["step"] % 2 == 0 and row["episode_return"] == row["episode_length"] for row in rows)
    assert sum(row["episode_length"] for row in rows) <= 640
    # Loss and entropy from the latest update: none before the first rollout's end.
    assert all(np.isnan(row["loss"]) == (row["step"] <= 128) for row in rows)
    assert all(np.isfinite(row["exploration"]) for row in rows if row["step"] > 128)


@pytest.mark.slow  # compiles several programs: the second tier (the default tier stays under 5 min cold)
def test_rarl_rows_keep_each_players_latest_losses():
    result = train_many("rarl", "Pendulum-v1", "rarl", seeds=[0], total_timesteps=1000, alternate_every=200,
                        learning_starts=200, batch_size=32, actor_hidden=[16], critic_hidden=[16],
                        uncertainty="pendulum-2d")
    rows = result.to_agent(0).metrics
    assert [row["step"] for row in rows] == [200, 400, 600, 800, 1000]
    # Steps 200-400 train the adversary, 400-600 the protagonist: from step 600 on both have losses,
    # the adversary's kept from its last turn while the protagonist trains (not NaN).
    assert np.isnan(rows[1]["protagonist_loss"]) and np.isfinite(rows[1]["adversary_loss"])
    assert all(np.isfinite(row["protagonist_loss"]) and np.isfinite(row["adversary_loss"]) for row in rows[2:])



def test_the_cli_reports_the_steps_and_episodes_of_a_fast_run(tmp_path, capsys):
    import csv
    import json

    from robustdrl.cli import run

    out = tmp_path / "run"
    assert run(["train", "--algo", "qrdqn", "--env", "CartPole-v1", "--steps", "1000", "--out", str(out),
                "--loop", "jax", *[f"--set={k}={v}" for k, v in TINY_QRDQN.items() if k != "hidden"],
                "--set=hidden=[16]"]) == 0
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert json.loads((out / "config.json").read_text())["num_timesteps"] == 1000
    line = capsys.readouterr().out
    assert "for 1000 steps in" in line and f"; {len(rows)} episodes" in line
    assert all(row["episode_length"] and row["time"] for row in rows)


def test_the_run_description_records_the_loop_that_trained_it(qrdqn_run, tmp_path):
    from robustdrl.agents.base import Agent
    from robustdrl.agents.qrdqn import QRDQN

    assert qrdqn_run.to_agent(0).describe()["loop"] == "jax"
    host = QRDQN("CartPole-v1", config="cartpole", **{**TINY_QRDQN, "learning_starts": 100})
    assert "loop" not in host.describe()  # not trained yet
    host.learn(300)
    assert host.describe()["loop"] == "gymnasium"
    assert Agent.load(host.save(tmp_path / "run")).describe()["loop"] == "gymnasium"
