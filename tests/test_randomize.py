"""Domain randomisation: draws stay in the box, follow the seed, set the env's real physics, and
are the same on the host loop and the fast path; bad specifications are refused up front."""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest

from robustdrl import QRDQN, load
from robustdrl.cli import run
from robustdrl.envs import make_env, param_family
from robustdrl.envs.native import make_native
from robustdrl.errors import InvalidInputError
from robustdrl.experiments import load_experiment
from robustdrl.fastpath import EpisodePhysics, train_many
from robustdrl.randomize import RandomizedEnv, host_draw, make_randomization
from robustdrl.runs import flatten_pytree

CARTPOLE = param_family("CartPole-v1")


def cartpole(spec):
    return make_randomization(spec, CARTPOLE, "CartPole-v1")


def test_draws_stay_in_the_box_and_lists_give_only_their_values():
    r = cartpole(["pole_length=0.5:2.0", "pole_mass=0.05,0.1,0.4"])
    draws = [host_draw(r, 7, 0, k) for k in range(400)]
    lengths = np.array([d["pole_length"] for d in draws])
    assert lengths.min() >= 0.5 and lengths.max() <= 2.0
    assert abs(lengths.mean() - 1.25) < 0.1 and lengths.std() > 0.3  # uniform over the box, not a point
    masses = {d["pole_mass"] for d in draws}
    assert masses == {float(np.float32(v)) for v in (0.05, 0.1, 0.4)}


def test_the_seed_decides_the_draws():
    r = cartpole({"pole_length": [0.5, 2.0]})
    same = [host_draw(r, 3, 1, k) for k in range(5)]
    assert same == [host_draw(r, 3, 1, k) for k in range(5)]
    assert same != [host_draw(r, 4, 1, k) for k in range(5)]  # another seed
    assert same != [host_draw(r, 3, 2, k) for k in range(5)]  # another env of a vector env
    assert len({d["pole_length"] for d in same}) == 5


def test_the_env_really_runs_at_each_draw():
    r = cartpole(["pole_length=0.5:2.0", "force_mag=5,20"])
    env = RandomizedEnv(make_env("CartPole-v1"), r, seed=0)
    for k in range(4):
        env.reset(seed=k)
        assert env.current == host_draw(r, 0, 0, k)
        assert env.unwrapped.length == pytest.approx(env.current["pole_length"] / 2)  # Gymnasium's half length
        assert env.unwrapped.force_mag == env.current["force_mag"]
        assert env.unwrapped.polemass_length == pytest.approx(0.1 * env.current["pole_length"] / 2)


def test_a_mujoco_env_runs_at_each_draw():
    family = param_family("Hopper-v5")
    r = make_randomization({"mass_scale": "0.5:2.0"}, family, "Hopper-v5")
    env = RandomizedEnv(make_env("Hopper-v5"), r, seed=1)
    nominal = make_env("Hopper-v5").unwrapped.model.body_mass.copy()
    for k in range(3):
        env.reset(seed=k)
        np.testing.assert_allclose(env.unwrapped.model.body_mass, nominal * env.current["mass_scale"], rtol=1e-12)


def test_host_loop_and_fast_path_draw_alike():
    r = cartpole(["pole_length=0.5:2.0", "gravity=5,9.8,15"])
    physics = EpisodePhysics(make_native("CartPole-v1"), r, (("cart_mass", 2.0),))
    for seed, env_index, episode in [(0, 0, 0), (0, 0, 7), (5, 3, 2), (11, 0, 100)]:
        drawn = physics._draw(jax.random.PRNGKey(seed), env_index, episode)
        host = host_draw(r, seed, env_index, episode)
        assert float(drawn["length"]) * 2 == pytest.approx(host["pole_length"], rel=1e-6)
        assert float(drawn["gravity"]) == np.float32(host["gravity"])
        assert float(drawn["masscart"]) == 2.0 and float(drawn["total_mass"]) == pytest.approx(2.1)


@pytest.mark.slow  # compiles several programs: the second tier (the default tier stays under 5 min cold)
def test_fast_path_trains_at_the_drawn_physics():
    kwargs = dict(seeds=[0, 1], alphas=[0.0], total_timesteps=640, learning_starts=256, hidden=[16])
    constant = train_many("qrdqn", "CartPole-v1", "cartpole", env_params={"pole_length": 2.0}, **kwargs)
    one_value = train_many("qrdqn", "CartPole-v1", "cartpole", randomize=["pole_length=2.0"], **kwargs)
    drawn = train_many("qrdqn", "CartPole-v1", "cartpole", randomize=["pole_length=0.5:2.0"], **kwargs)
    a, b, c = (flatten_pytree(x.states) for x in (constant, one_value, drawn))
    for name in a:  # a one-value list is the constant physics, exactly
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert any(not np.array_equal(a[name], c[name]) for name in a)
    agent = drawn.to_agent(1)
    assert agent.describe()["randomize"] == {"pole_length": [0.5, 2.0]}


def test_ppo_fast_path_draws_per_env():
    result = train_many("ppo", "CartPole-v1", "ppo-cartpole", total_timesteps=256, n_envs=2, n_steps=64, batch_size=64, hidden=(16,),
                        randomize={"pole_length": {"values": [0.5, 2.0]}})
    assert result.curve_returns.shape == (1, 2) and result.randomize


def test_host_loop_draws_once_per_episode_and_the_run_folder_records_it(tmp_path):
    agent = QRDQN("CartPole-v1", seed=2, randomize={"pole_length": "0.5:2.0"}, learning_starts=100)
    agent.learn(1500)
    # One draw per reset: the first reset and one after each finished episode.
    assert agent.env.randomized_episodes == len(agent.metrics) + 1
    assert agent.env.current == host_draw(agent.randomization, 2, 0, len(agent.metrics))
    agent.save(tmp_path / "run")
    assert json.loads((tmp_path / "run" / "config.json").read_text())["randomize"] == {"pole_length": [0.5, 2.0]}
    loaded = load(tmp_path / "run")
    assert loaded.randomization == agent.randomization
    # Evaluation is unchanged: nominal physics unless asked otherwise.
    assert loaded.evaluate(episodes=1)["episodes"] == 1


@pytest.mark.parametrize("spec, message", [
    (["pole_len=0.5:2"], "unknown parameter 'pole_len'"),
    (["pole_length=2:0.5"], "a box needs low < high"),
    (["pole_length=0.5:nan"], "finite numbers"),
    (["pole_length=0.5:1:2"], "a box is low:high"),
    (["pole_length=0:1"], "must be > 0"),
    (["pole_length"], "expects NAME=LOW:HIGH"),
    (["pole_length=1:2", "pole_length=2:3"], "names 'pole_length' twice"),
])
def test_bad_specifications_are_refused(spec, message, tmp_path, capsys):
    with pytest.raises(InvalidInputError, match=message):
        cartpole(spec)
    arguments = [item for part in spec for item in ("--randomize", part)]
    assert run(["train", "--steps", "100", "--out", str(tmp_path / "run"), *arguments]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and len(err.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == []


EXPERIMENT = """\
name: dr
envs: [CartPole-v1]
seeds: [0]
steps: 1000
evaluation: {{param: pole_length, values: [0.5, 2.0], episodes: 1}}
algos:
  - algo: qrdqn
    overrides: {{learning_starts: 100}}
  - algo: qrdqn
    label: cartpole-dr
    randomize: {randomize}
    overrides: {{learning_starts: 100}}
"""


def test_experiment_files_carry_randomisation_into_their_cells(tmp_path):
    path = tmp_path / "dr.yaml"
    path.write_text(EXPERIMENT.format(randomize="{pole_length: '0.5:2.0'}"))
    cells = load_experiment(path).cells()
    assert [c.randomize for c in cells] == [None, {"pole_length": "0.5:2.0"}]
    assert "randomize" not in cells[0].to_json() and cells[1].cell_id.startswith("CartPole-v1__qrdqn__cartpole-dr")
    path.write_text(EXPERIMENT.format(randomize="{pole_length: '0.5:20'}"))
    with pytest.raises(InvalidInputError, match=r"algos\[1\]\.randomize.*outside its valid range"):
        load_experiment(path)


@pytest.mark.slow  # compiles several programs: the second tier (the default tier stays under 5 min cold)
def test_a_sweep_reports_the_randomised_agent_as_its_own_row(tmp_path):
    from robustdrl.experiments import run_sweep
    from robustdrl.report import make_report

    path = tmp_path / "dr.yaml"
    path.write_text(EXPERIMENT.format(randomize="{pole_length: '0.5:2.0'}").replace("steps: 1000", "steps: 600"))
    summary = run_sweep(path, tmp_path / "out", executor="inline", progress=False)
    assert summary.ok and summary.completed == 2
    table = (tmp_path / "out" / "results.csv").read_text().splitlines()
    assert table[0].endswith(",risk,randomize,cell_id")
    assert sum(",pole_length=0.5:2," in line for line in table) == 2  # the DR cell's two episodes
    report = (make_report(tmp_path / "out") / "report.md").read_text()
    assert "| CartPole-v1 | pole_length | qrdqn + DR pole_length=0.5:2 | 0 | both | 1 |" in report
    assert "| CartPole-v1 | pole_length | qrdqn | 0 | both | 1 |" in report


def test_tables_name_a_named_set_by_its_name_and_a_box_by_its_bounds(tmp_path):
    from robustdrl.experiments.sweep import _randomize_text

    hopper = {c.label: c for c in load_experiment("hopper", tier="cpu").cells() if c.randomize}
    assert _randomize_text(hopper["dr-hopper-2d"]) == "hopper-2d"
    path = tmp_path / "dr.yaml"
    path.write_text(EXPERIMENT.format(randomize="{pole_length: '0.5:2.0'}"))
    assert [_randomize_text(c) for c in load_experiment(path).cells()] == ["", "pole_length=0.5:2"]
