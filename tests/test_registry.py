"""The registry: each entry named by where it lives and imported when first looked up, so no
lookup depends on which modules happen to have been imported."""

from __future__ import annotations

import subprocess
import sys

import pytest

from robustdrl import registry
from robustdrl.agents.base import Agent
from robustdrl.agents.td3 import TD3
from robustdrl.errors import InvalidInputError


def test_every_algo_path_names_its_agent_class():
    assert list(registry.ALGOS) == list(registry.ALGO_PATHS)
    for name in registry.ALGOS:
        cls = registry.agent_class(name)
        assert issubclass(cls, Agent) and cls.algo == name, name
    with pytest.raises(InvalidInputError, match="unknown algo 'dqn'; allowed: m2td3, nrmdp, ppo, prmdp, qrdqn"):
        registry.agent_class("dqn")


def test_loader_and_evaluator_are_the_shell_functions():
    from robustdrl.evaluation import evaluate_policy
    from robustdrl.pretrained import PREFIX, load_pretrained

    assert registry.loader_for(PREFIX + "cartpole/qrdqn-a0-s0") is load_pretrained
    assert registry.loader_for("runs/cartpole") is None
    assert registry.evaluator() is evaluate_policy


def test_an_algorithm_from_outside_the_package_joins_by_registering(monkeypatch):
    class MyTD3(TD3):
        algo = "my-td3"

    monkeypatch.setattr(registry, "ALGO_PATHS", dict(registry.ALGO_PATHS))
    monkeypatch.setattr(registry.ALGOS, "_classes", dict(registry.ALGOS._classes))
    registry.register_algo("my-td3", MyTD3)
    assert registry.agent_class("my-td3") is MyTD3 and "my-td3" in registry.ALGOS


@pytest.mark.slow  # a child interpreter: the second tier
def test_pretrained_loads_without_importing_the_shell_first():
    # A fresh interpreter that imports only an agent module: the pretrained: loader and the
    # episode runner are found all the same (nothing had to register itself by being imported).
    code = ("import sys; from robustdrl.agents.qrdqn import QRDQN; "
            "assert 'robustdrl.pretrained' not in sys.modules; "
            "agent = QRDQN.load('pretrained:cartpole/qrdqn-a1-s0'); "
            "print(agent.evaluate(episodes=1)['episodes'])")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.strip() == "1"


def test_every_algorithm_names_itself_and_only_distributional_agents_take_a_penalty():
    import inspect

    import pytest

    from robustdrl.agents.base import Agent, DistributionalAgent
    from robustdrl.registry import ALGOS

    for name in ALGOS:
        cls = ALGOS.get(name)
        assert isinstance(cls.display_name, str) and cls.display_name.strip(), name
        assert not inspect.isabstract(cls), name  # every hook implemented
        assert cls.uses_risk == issubclass(cls, DistributionalAgent), name
    assert {n for n in ALGOS if ALGOS.get(n).uses_risk} == {"qrdqn", "tqc"}
    with pytest.raises(TypeError, match="abstract"):
        Agent("CartPole-v1")
