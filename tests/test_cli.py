import json
import os

import pytest

from robustdrl.cli import run

TINY = ["--set", "hidden=[16]", "--set", "learning_starts=50", "--set", "train_freq=50", "--set", "gradient_steps=5"]


def train_args(out, *extra):
    return ["train", "--algo", "qrdqn", "--env", "CartPole-v1", "--steps", "200", "--seed", "0",
            "--out", str(out), "--no-progress", *TINY, *extra]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("runs") / "cp"
    assert run(train_args(out, "--alpha", "1")) == 0
    return out


def one_line_error(capsys):
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    return err


def test_train_writes_a_complete_run_folder(trained_run):
    names = set(os.listdir(trained_run))
    assert {"config.json", "model.safetensors", "metrics.csv", "tb"} <= names
    config = json.loads((trained_run / "config.json").read_text())
    assert config["algo"] == "qrdqn" and config["alpha"] == 1.0 and config["penalize"] == "both"
    assert config["config"]["hidden"] == [16] and config["num_timesteps"] == 200
    assert "jax" in config["versions"] and "gymnasium" in config["versions"]
    header = (trained_run / "metrics.csv").read_text().splitlines()[0].split(",")
    assert {"step", "episode_return", "loss", "exploration"} <= set(header)
    assert not [p for p in os.listdir(trained_run.parent) if p.startswith(".")]  # no staging leftovers


def test_evaluate_json(trained_run, capsys):
    capsys.readouterr()
    assert run(["evaluate", str(trained_run), "--episodes", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["episodes"] == 3 and len(result["returns"]) == 3
    assert result["mean"] == pytest.approx(sum(result["returns"]) / 3)
    assert {"mean", "std", "episodes"} <= set(result)


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--env", "NoSuchEnv-v0"], "unknown env id"),
        (["--algo", "dqn"], "unknown algo"),
        (["--env", "Pendulum-v1"], "discrete"),
        (["--alpha", "-1"], "alpha"),
        (["--alpha", "nan"], "alpha"),
        (["--penalize", "sometimes"], "penalize"),
        (["--config", "atari"], "unknown config"),
        (["--steps", "0"], "--steps"),
        (["--steps", "-5"], "--steps"),
        (["--set", "gamma=2"], "gamma"),
        (["--set", "no_such_field=1"], "unknown QRDQNConfig field"),
        # Steps that never pass learning_starts would train nothing: refused, both numbers named.
        (["--set", "learning_starts=100", "--loop", "gymnasium"], "100 env steps do not exceed qrdqn's learning_starts = 100"),
        (["--algo", "m2td3", "--env", "Pendulum-v1", "--uncertainty", "pendulum-2d", "--loop", "gymnasium"],
         "learning_starts = 100000"),
        (["--algo", "m2td3", "--env", "Pendulum-v1", "--uncertainty", "pendulum-2d", "--loop", "jax"],
         "--set learning_starts=N"),
    ],
)
def test_train_bad_input(tmp_path, capsys, args, needle):
    out = tmp_path / "run"
    base = ["train", "--out", str(out), "--no-progress", "--steps", "100"]
    assert run(base + args) == 2
    assert needle in one_line_error(capsys)
    assert not out.exists() and os.listdir(tmp_path) == []


def test_refuses_to_overwrite_a_run_unless_asked(trained_run, tmp_path, capsys):
    before = (trained_run / "model.safetensors").read_bytes()
    assert run(train_args(trained_run)) == 2
    assert "already holds a run" in one_line_error(capsys)
    assert (trained_run / "model.safetensors").read_bytes() == before
    copy = tmp_path / "copy"
    assert run(train_args(copy)) == 0
    assert run(train_args(copy, "--overwrite", "--seed", "1")) == 0
    assert json.loads((copy / "config.json").read_text())["seed"] == 1


def test_evaluate_bad_runs(trained_run, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run(["evaluate", str(empty)]) == 2
    assert "holds no run" in one_line_error(capsys)
    assert run(["evaluate", str(tmp_path / "missing")]) == 2
    assert "does not exist" in one_line_error(capsys)
    assert run(["evaluate", str(trained_run), "--episodes", "0"]) == 2
    one_line_error(capsys)

    import shutil

    truncated = tmp_path / "truncated"
    shutil.copytree(trained_run, truncated)
    weights = (truncated / "model.safetensors").read_bytes()
    (truncated / "model.safetensors").write_bytes(weights[: len(weights) // 2])
    assert run(["evaluate", str(truncated)]) == 2
    assert "truncated or corrupted" in one_line_error(capsys)

    corrupted = tmp_path / "corrupted"
    shutil.copytree(trained_run, corrupted)
    (corrupted / "model.safetensors").write_bytes(b"\x00" * 16 + weights[16:])
    assert run(["evaluate", str(corrupted)]) == 2
    one_line_error(capsys)

    bad_config = tmp_path / "badconfig"
    shutil.copytree(trained_run, bad_config)
    (bad_config / "config.json").write_text("{not json")
    assert run(["evaluate", str(bad_config)]) == 2
    assert "not valid JSON" in one_line_error(capsys)


def test_unknown_option_is_one_line(capsys):
    assert run(["train", "--bogus"]) == 2
    one_line_error(capsys)


@pytest.mark.slow  # compiles several programs: the second tier (the default tier stays under 5 min cold)
def test_loop_jax_trains_ppo_on_the_fast_path(tmp_path, capsys):
    out = tmp_path / "ppo"
    args = ["train", "--algo", "ppo", "--env", "CartPole-v1", "--steps", "64", "--loop", "jax", "--out", str(out),
            "--no-progress", "--set", "n_envs=4", "--set", "n_steps=16", "--set", "n_epochs=1",
            "--set", "batch_size=32", "--set", "hidden=[16]"]
    assert run(args) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "ppo" and config["num_timesteps"] == 64 and config["config"]["n_envs"] == 4
    assert run(["evaluate", str(out), "--episodes", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["episodes"] == 2


def test_loop_jax_needs_a_native_env(tmp_path, capsys):
    out = tmp_path / "h"
    assert run(["train", "--algo", "tqc", "--env", "Hopper-v5", "--loop", "jax", "--steps", "10", "--out", str(out)]) == 2
    assert "JAX-native" in one_line_error(capsys) and not out.exists()


def test_a_bad_loop_or_executor_names_the_allowed_words(tmp_path, capsys):
    out = tmp_path / "h"
    assert run(["train", "--loop", "fast", "--steps", "10", "--out", str(out)]) == 2
    assert "loop must be one of auto, jax, gymnasium; got 'fast'" in one_line_error(capsys) and not out.exists()
    assert run(["train", "--backend", "jax", "--steps", "10", "--out", str(out)]) == 2  # no longer an option
    assert "--backend" in one_line_error(capsys) and not out.exists()
    assert run(["sweep", "cartpole", "--quick", "--executor", "slurm", "--out", str(out)]) == 2
    assert "--executor must be one of local, ray, inline; got 'slurm'" in one_line_error(capsys) and not out.exists()


def test_learn_refuses_steps_that_never_pass_learning_starts():
    from robustdrl import TD3
    from robustdrl.errors import InvalidInputError
    from robustdrl.fastpath import train_many

    agent = TD3("Pendulum-v1", learning_starts=300, actor_hidden=[8], critic_hidden=[8])
    with pytest.raises(InvalidInputError, match="300 env steps do not exceed td3's learning_starts = 300"):
        agent.learn(300)
    assert agent.num_timesteps == 0
    with pytest.raises(InvalidInputError, match="learning_starts = 300"):
        train_many("td3", "Pendulum-v1", total_timesteps=200, learning_starts=300, actor_hidden=[8], critic_hidden=[8])


def test_the_trained_line_reports_what_the_run_did(tmp_path):
    from types import SimpleNamespace

    from robustdrl.cli import _trained_line

    agent = SimpleNamespace(num_timesteps=3072, metrics=[{"episode": 86, "episode_return": 20.0},
                                                         {"episode": 87, "episode_return": 30.0}])
    line = _trained_line(agent, "ppo", "CartPole-v1", 3000, 2.0, tmp_path)
    assert "for 3072 steps (3000 asked, rounded up to whole rollouts)" in line and "87 episodes" in line
    assert "last 2 25.0" in line
    resumed = _trained_line(SimpleNamespace(num_timesteps=3000, metrics=[]), "m2td3", "Hopper-v5", 3000, 2.0,
                            tmp_path, from_step=2000)
    assert "for 3000 steps (1000 of them in this run, resumed at step 2000) in 2.0 s (500 steps/s)" in resumed
    exact = _trained_line(SimpleNamespace(num_timesteps=500, metrics=[]), "td3", "Pendulum-v1", 500, 1.0, tmp_path)
    assert "for 500 steps in" in exact and "0 episodes" in exact


@pytest.mark.parametrize("args", [["--points", "0"], ["--episodes", "0"], ["--seed", "-1"], ["--workers", "2"],
                                  ["--set-name", "no-such-set"]])
def test_evaluate_checks_every_argument_before_loading_the_model(args, monkeypatch, capsys):
    import robustdrl.cli as cli

    def never(*_args, **_kwargs):
        raise AssertionError("the model was loaded before the arguments were checked")

    monkeypatch.setattr(cli, "load_policy", never)
    assert run(["evaluate", "pretrained:cartpole/qrdqn-a1-s0", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error:") and "\n" not in err


def test_search_refuses_a_missing_run_before_loading_anything(monkeypatch, capsys):
    import robustdrl.cli as cli

    monkeypatch.setattr(cli, "load_policy", lambda *a, **k: (_ for _ in ()).throw(AssertionError("loaded")))
    assert run(["search", "runs/no-such-run", "--set-name", "hopper-2d"]) == 2
    assert capsys.readouterr().err.strip() == "error: run folder runs/no-such-run does not exist"
