"""The robustness protocol: grids of perturbed physics, deterministic tables, summaries, the CLI."""

from __future__ import annotations

import math
import os

import numpy as np
import pandas as pd
import pytest
from gymnasium.envs.classic_control import CartPoleEnv
from scipy import stats

from robustdrl.agents.qrdqn import QRDQN
from robustdrl.cli import run
from robustdrl.envs import make_env
from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import (
    RESULT_COLUMNS,
    _malloc_trim,
    as_batch_policy,
    evaluate_robustness,
    parse_values,
    run_episodes,
    summarize,
    summarize_curves,
)

THETA_LIMIT = 12 * 2 * math.pi / 360
X_LIMIT = 2.4


def lean_policy(obs):
    """Push towards the side the pole leans to, ignoring velocities: falls after tens of steps."""
    return int(obs[2] > 0)


def cartpole_return_by_hand(seed, pole_length, max_steps=500):
    """CartPole episode return of ``lean_policy``, simulated from the cart-pole equations (Euler,
    0.02 s). Only the initial state comes from Gymnasium (its reset distribution)."""
    x, x_dot, theta, theta_dot = initial_cartpole_state(seed)
    half, pole_mass, total, gravity = pole_length / 2, 0.1, 1.1, 9.8
    for step in range(1, max_steps + 1):
        force = 10.0 if lean_policy(np.array([x, x_dot, theta, theta_dot], np.float32)) == 1 else -10.0
        sin, cos = math.sin(theta), math.cos(theta)
        theta_acc = (gravity * sin + cos * (-force - pole_mass * half * theta_dot**2 * sin) / total) / (
            half * (4 / 3 - pole_mass * cos**2 / total))
        x_acc = (force + pole_mass * half * (theta_dot**2 * sin - theta_acc * cos)) / total
        x, x_dot = x + 0.02 * x_dot, x_dot + 0.02 * x_acc
        theta, theta_dot = theta + 0.02 * theta_dot, theta_dot + 0.02 * theta_acc
        if abs(x) > X_LIMIT or abs(theta) > THETA_LIMIT:
            return float(step)
    return float(max_steps)


def initial_cartpole_state(seed):
    env = CartPoleEnv()
    env.reset(seed=seed)
    return tuple(float(v) for v in env.state)


@pytest.fixture(scope="module")
def agent():
    return QRDQN("CartPole-v1", seed=0)  # untrained, but a valid policy


# ----------------------------------------------------------------------------------------------
# The table
# ----------------------------------------------------------------------------------------------


def test_scripted_policy_returns_match_the_hand_computed_ones():
    values = [0.5, 1.0, 2.0]
    table = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", values, episodes=4, seed=10)
    expected = [cartpole_return_by_hand(10 + i, value) for value in values for i in range(4)]
    assert table["return"].tolist() == expected
    assert table["length"].tolist() == [int(r) for r in expected]
    assert len(set(expected)) > 3  # the returns vary, so the check has teeth


def test_table_layout_for_a_policy_that_is_not_a_run():
    table = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", [0.5, 1.5], episodes=3)
    assert list(table.columns) == RESULT_COLUMNS
    assert table["value"].tolist() == [0.5] * 3 + [1.5] * 3
    assert table["episode"].tolist() == [0, 1, 2] * 2
    assert set(table["env"]) == {"CartPole-v1"} and set(table["param"]) == {"pole_length"}
    assert table["algo"].isna().all() and table["alpha"].isna().all() and table["seed"].isna().all()


def test_agent_metadata_and_run_folder_policy(agent, tmp_path):
    table = evaluate_robustness(agent, "CartPole-v1", "pole_length", [1.0, 2.0], episodes=2)
    assert set(table["algo"]) == {"qrdqn"} and set(table["alpha"]) == {0.0}
    assert set(table["penalize"]) == {"both"} and set(table["seed"]) == {0}
    agent.save(tmp_path / "run")
    from_folder = evaluate_robustness(str(tmp_path / "run"), None, "pole_length", [1.0, 2.0], episodes=2)
    pd.testing.assert_frame_equal(from_folder, table)


def test_sb3_style_predict_policy():
    class Pushy:
        def predict(self, obs, deterministic=True):
            assert deterministic and obs.ndim == 2  # called once per step on the whole batch
            return (obs[:, 2] > 0).astype(np.int64), None

    scripted = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", [0.7, 1.3], episodes=3)
    predicted = evaluate_robustness(Pushy(), "CartPole-v1", "pole_length", [0.7, 1.3], episodes=3)
    pd.testing.assert_frame_equal(predicted, scripted)


def test_same_call_same_table_and_seed_matters(agent):
    first = evaluate_robustness(agent, "CartPole-v1", "pole_length", [0.5, 1.0, 2.0], episodes=5, seed=7)
    again = evaluate_robustness(agent, "CartPole-v1", "pole_length", [0.5, 1.0, 2.0], episodes=5, seed=7)
    pd.testing.assert_frame_equal(first, again)
    other = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", [1.0], episodes=5, seed=8)
    base = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", [1.0], episodes=5, seed=7)
    assert other["return"].tolist() != base["return"].tolist()


def test_episode_i_starts_from_seed_plus_i_at_every_value():
    seen = []

    def recording_policy(obs):
        seen.append(np.array(obs))
        return 0

    evaluate_robustness(recording_policy, "CartPole-v1", "pole_length", [0.5, 1.0, 2.0], episodes=3, seed=4)
    first_obs = np.stack(seen[:9])  # the first policy call sees every env's reset observation
    for value_index in range(3):
        for i in range(3):
            np.testing.assert_array_equal(first_obs[value_index * 3 + i], CartPoleEnv().reset(seed=4 + i)[0])


def test_other_params_are_held_fixed_and_default_to_the_runs():
    heavy = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", [1.0], episodes=3, env_params={"cart_mass": 5.0})
    nominal = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", [1.0], episodes=3)
    assert heavy["return"].tolist() != nominal["return"].tolist()


def test_scalar_actions_for_a_one_dimensional_box():
    table = evaluate_robustness(lambda obs: 0.5, "Pendulum-v1", "mass", [1.0, 2.0], episodes=1)
    assert (table["length"] == 200).all() and table["return"].nunique() == 2


def test_mujoco_grid_runs():
    table = evaluate_robustness(lambda obs: np.zeros(3), "Hopper-v5", "mass_scale", [1.0, 2.0], episodes=2)
    assert len(table) == 4 and (table["length"] > 0).all()
    assert table.loc[table["value"] == 1.0, "return"].tolist() != table.loc[table["value"] == 2.0, "return"].tolist()



def _resident_mib() -> float:
    with open("/proc/self/statm") as handle:
        return int(handle.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


@pytest.mark.skipif(_malloc_trim() is None, reason="needs glibc's malloc_trim")
def test_closed_mujoco_envs_give_their_memory_back():
    # Without the heap trim, each batch of 80 closed Hopper envs left about 40 MiB in the process.
    policy, _ = as_batch_policy(lambda obs: np.ones(3, np.float32))

    def batch() -> None:
        fns = [lambda i=i: make_env("Hopper-v5", friction_scale=1.0 + 0.01 * i) for i in range(80)]
        run_episodes(policy, fns, list(range(80)))

    batch()
    before = _resident_mib()
    for _ in range(3):
        batch()
    assert _resident_mib() - before < 20


# ----------------------------------------------------------------------------------------------
# Grids
# ----------------------------------------------------------------------------------------------


def test_parse_values():
    grid = parse_values("0.5:2.0:16")
    assert len(grid) == 16 and grid[0] == 0.5 and grid[-1] == 2.0
    np.testing.assert_allclose(np.diff(grid), 0.1)
    assert grid[2] == 0.7  # linspace's last-bit noise is cleaned
    assert parse_values("0.5, 1,2") == [0.5, 1.0, 2.0]
    assert parse_values("1.5") == [1.5]
    assert parse_values("2:1:3") == [2.0, 1.5, 1.0]


@pytest.mark.parametrize("spec", ["", "  ", "0.5:2.0", "0.5:2.0:16:1", "a:2:3", "0.5:2:x", "0.5:2:2.5", "0.5:2:1",
                                  "0.5:2:0", "1:1:3", "1,,2", "1,a", "nan", "1,inf", "1,1", "nan:1:3"])
def test_parse_values_rejects_malformed_specs(spec):
    with pytest.raises(InvalidInputError) as info:
        parse_values(spec)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"param": "pole_lenght"}, r"unknown parameter 'pole_lenght'.*valid: pole_length"),
    ({"values": [1.0, 50.0]}, "outside its valid range"),
    ({"values": [-1.0]}, "must be > 0"),
    ({"param": "pole_mass", "values": [0.0]}, "is a mass and must be > 0"),
    ({"values": [float("nan")]}, "finite"),
    ({"values": []}, "empty"),
    ({"values": "0.5:2"}, "malformed"),
    ({"episodes": 0}, "episodes"),
    ({"seed": -1}, "seed"),
    ({"env_params": {"cart_mass": -2.0}}, "cart_mass"),
])
def test_bad_inputs(kwargs, match):
    call = {"policy": lean_policy, "env_id": "CartPole-v1", "param": "pole_length", "values": [1.0], "episodes": 2, **kwargs}
    with pytest.raises(InvalidInputError, match=match):
        evaluate_robustness(**call)


def test_agent_on_an_env_with_other_observations(agent):
    with pytest.raises(InvalidInputError, match="observations of shape"):
        evaluate_robustness(agent, "Acrobot-v1", "link_mass_1", [1.0], episodes=1)


# ----------------------------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------------------------


def _table(values_returns):
    rows = [{"env": "CartPole-v1", "algo": "qrdqn", "alpha": 1.0, "penalize": "both", "seed": 0, "param": "pole_length",
             "value": value, "episode": i, "return": r, "length": int(r)}
            for value, returns in values_returns.items() for i, r in enumerate(returns)]
    return pd.DataFrame(rows, columns=RESULT_COLUMNS)


def test_summarize_statistics():
    returns = {0.5: [10.0, 20.0, 30.0, 40.0, 200.0], 1.0: [500.0] * 5, 2.0: [100.0, 150.0, 120.0, 90.0, 140.0]}
    summary = summarize(_table(returns))
    assert summary["value"].tolist() == [0.5, 1.0, 2.0]
    first = summary.iloc[0]
    assert first["mean"] == 60.0 and first["episodes"] == 5
    assert first["std"] == pytest.approx(np.std(returns[0.5], ddof=1))
    assert first["iqm"] == pytest.approx(stats.trim_mean(returns[0.5], 0.25))
    assert first["ci_low"] < first["mean"] < first["ci_high"]
    assert summary.iloc[1][["ci_low", "ci_high"]].tolist() == [500.0, 500.0]  # no spread, no interval
    np.testing.assert_allclose(summary["normalized_mean"], [60 / 500, 1.0, 120 / 500])
    pd.testing.assert_frame_equal(summarize(_table(returns)), summary)  # the bootstrap is seeded


def test_summarize_keeps_policies_without_metadata():
    table = evaluate_robustness(lean_policy, "CartPole-v1", "pole_length", [0.5, 1.0], episodes=3)
    summary = summarize(table)
    assert len(summary) == 2 and summary["normalized_mean"].max() == 1.0


def test_summarize_curves():
    curves = summarize_curves(_table({0.5: [10.0, 30.0], 1.0: [500.0, 500.0], 2.0: [100.0, 80.0]}))
    assert len(curves) == 1
    curve = curves.iloc[0]
    assert (curve["worst_mean"], curve["worst_value"]) == (20.0, 0.5)
    assert (curve["best_mean"], curve["best_value"]) == (500.0, 1.0)
    assert curve["mean_over_grid"] == pytest.approx((20 + 500 + 90) / 3)


def test_summaries_need_the_columns():
    with pytest.raises(InvalidInputError, match="lacks column"):
        summarize(pd.DataFrame({"value": [1.0], "return": [1.0]}))


# ----------------------------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_folder(agent, tmp_path_factory):
    return agent.save(tmp_path_factory.mktemp("runs") / "cartpole")


def test_cli_evaluate_writes_the_table(run_folder, tmp_path, capsys):
    out = tmp_path / "results.csv"
    code = run(["evaluate", str(run_folder), "--param", "pole_length", "--values", "0.5:1.5:3", "--episodes", "2",
                "--out", str(out)])
    assert code == 0
    table = pd.read_csv(out)
    assert list(table.columns) == RESULT_COLUMNS and len(table) == 6
    assert table["value"].tolist() == [0.5, 0.5, 1.0, 1.0, 1.5, 1.5]
    assert "wrote 6 rows" in capsys.readouterr().out


def test_cli_evaluate_default_out_is_in_the_run_folder(run_folder, capsys):
    assert run(["evaluate", str(run_folder), "--param", "pole_mass", "--values", "0.1,0.2", "--episodes", "1"]) == 0
    assert len(pd.read_csv(run_folder / "evaluation" / "pole_mass.csv")) == 2


@pytest.mark.parametrize(("args", "match"), [
    (["--param", "pole_lenght", "--values", "1,2"], "valid: pole_length"),
    (["--param", "pole_length", "--values", "0.5:50:3"], "outside its valid range"),
    (["--param", "pole_length", "--values", "-1,1"], "length and must be > 0"),
    (["--param", "pole_mass", "--values", "0,1"], "mass and must be > 0"),
    (["--param", "pole_length", "--values", "nan"], "finite"),
    (["--param", "pole_length", "--values", ""], "empty"),
    (["--param", "pole_length", "--values", "0.5:2.0"], "malformed"),
    (["--param", "pole_length", "--values", "0.5:2.0:x"], "malformed"),
    (["--param", "pole_length"], "needs --values"),
    (["--values", "1,2"], "need --param"),
    (["--param", "pole_length", "--values", "1,2", "--episodes", "0"], "episodes"),
])
def test_cli_evaluate_bad_input(run_folder, tmp_path, capsys, args, match):
    out = tmp_path / "results.csv"
    code = run(["evaluate", str(run_folder), *args, "--out", str(out)])
    captured = capsys.readouterr()
    assert code == 2
    assert captured.err.startswith("error: ") and captured.err.count("\n") == 1 and "Traceback" not in captured.err
    assert match in captured.err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_evaluate_missing_run(tmp_path, capsys):
    out = tmp_path / "results.csv"
    assert run(["evaluate", str(tmp_path / "nope"), "--param", "pole_length", "--values", "1,2", "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err and not out.exists()
