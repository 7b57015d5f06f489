"""One validation of (algo, env, α, penalize, env_params, randomize) behind every entry point: the
agent classes, the fast path, experiment files and the command line refuse the same runs with the
same message."""

from __future__ import annotations

import pytest

from robustdrl.agents.base import agent_class
from robustdrl.cli import run
from robustdrl.errors import InvalidInputError
from robustdrl.experiments import load_experiment
from robustdrl.fastpath import train_many

# (algo, env, alpha, penalize, env_params, randomize) -> a fragment of the one message
BAD = {
    "unknown algo": (("dqn", "CartPole-v1", 0.0, "both", {}, None), "unknown algo 'dqn'"),
    "qrdqn on a continuous env": (("qrdqn", "Pendulum-v1", 0.0, "both", {}, None), "discrete"),
    "tqc on a discrete env": (("tqc", "CartPole-v1", 0.0, "both", {}, None), "continuous"),
    "negative alpha": (("qrdqn", "CartPole-v1", -1.0, "both", {}, None), "alpha"),
    "unknown penalize": (("qrdqn", "CartPole-v1", 1.0, "sometimes", {}, None), "penalize"),
    "penalize test for tqc": (("tqc", "Pendulum-v1", 1.0, "test", {}, None), "penalize='test' has no meaning for TQC"),
    "sac with alpha": (("sac", "Pendulum-v1", 1.0, "both", {}, None), "alpha"),
    "bad physics": (("qrdqn", "CartPole-v1", 0.0, "both", {"pole_length": -1.0}, None), "pole_length"),
    "unknown physics": (("qrdqn", "CartPole-v1", 0.0, "both", {"pole_len": 1.0}, None), "unknown parameter 'pole_len'"),
    "bad randomisation": (("qrdqn", "CartPole-v1", 0.0, "both", {}, {"pole_length": "2:1"}), "low < high"),
}


def constructor(algo, env, alpha, penalize, env_params, randomize):
    agent_class(algo)(env, alpha=alpha, penalize=penalize, env_params=env_params, randomize=randomize)


def fast_path(algo, env, alpha, penalize, env_params, randomize):
    train_many(algo, env, alphas=[alpha], penalize=penalize, env_params=env_params, randomize=randomize,
               total_timesteps=64)


def experiment_file(algo, env, alpha, penalize, env_params, randomize, tmp_path=None):
    import yaml

    entry = {"algo": algo, "alpha": [alpha], "penalize": [penalize], **({"randomize": randomize} if randomize else {})}
    if algo == "sac":
        entry.pop("penalize")
    spec = {"name": "bad", "envs": [env], "seeds": [0], "steps": 64,
            "evaluation": {"param": "pole_length" if env == "CartPole-v1" else "mass", "values": [1.0], "episodes": 1},
            "algos": [entry]}
    if env_params:  # an experiment trains at nominal physics; bad physics appear as bad grid values
        spec["evaluation"] = {"param": next(iter(env_params)), "values": list(env_params.values()), "episodes": 1}
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(spec))
    load_experiment(path)


def command_line(algo, env, alpha, penalize, env_params, randomize, tmp_path=None, capsys=None):
    if env_params:
        pytest.skip("the CLI trains at nominal physics (env_params enter through evaluation)")
    arguments = ["train", "--algo", algo, "--env", env, "--alpha", str(alpha), "--penalize", penalize,
                 "--steps", "64", "--out", str(tmp_path / "run")]
    for name, value in (randomize or {}).items():
        arguments += ["--randomize", f"{name}={value}"]
    code = run(arguments)
    err = capsys.readouterr().err
    assert code == 2 and len(err.strip().splitlines()) == 1 and not (tmp_path / "run").exists()
    raise InvalidInputError(err)


ENTRY_POINTS = {"constructor": constructor, "fast path": fast_path, "experiment file": experiment_file,
                "command line": command_line}


@pytest.mark.parametrize("entry", sorted(ENTRY_POINTS))
@pytest.mark.parametrize("case", sorted(BAD))
def test_every_entry_point_refuses_the_same_runs(case, entry, tmp_path, capsys):
    arguments, fragment = BAD[case]
    call = ENTRY_POINTS[entry]
    if entry == "fast path" and arguments[0] == "dqn":
        fragment = "the fast path supports algo"
    extra = {"tmp_path": tmp_path} if entry in ("experiment file", "command line") else {}
    if entry == "command line":
        extra["capsys"] = capsys
    with pytest.raises(InvalidInputError) as info:
        call(*arguments, **extra)
    assert fragment in str(info.value), str(info.value)


def test_one_integer_rule_accepts_numpy_integers_and_refuses_bools_everywhere():
    import numpy as np

    from robustdrl.fastpath import train_many
    from robustdrl.validation import check_int

    assert check_int(np.int64(5), "x", 1) == 5 and isinstance(check_int(np.int64(5), "x", 1), int)
    assert check_int(None, "x", 1, optional=True) is None
    for bad in (True, 2.0, "3", 0, None):
        with pytest.raises(InvalidInputError, match="x must be an integer >= 1"):
            check_int(bad, "x", 1)
    # The fast path and the host loop take the same integers (a numpy one included).
    result = train_many("qrdqn", "CartPole-v1", "cartpole", seeds=[0], total_timesteps=np.int64(128), hidden=(8,),
                        learning_starts=64, train_freq=64, gradient_steps=1, batch_size=8, buffer_size=200)
    assert result.total_timesteps == 128
