"""What the agents' code looks up by name, each entry named by where it lives.

The agent classes (core) must not import the modules built on them (evaluation, the pretrained
models: the shell), yet ``Agent.load("pretrained:NAME")`` and ``agent.evaluate()`` reach them. They
meet here: this module names each algorithm's class, the ``pretrained:`` loader and the episode
runner as ``"module:attribute"`` and imports one the first time it is looked up. Nothing registers
itself by being imported, so whichever module a program imports first, the lookups give the same
answers. An algorithm joins by its own file and one line in :data:`ALGO_PATHS`; code outside the
package adds one with :func:`register_algo`. This module imports nothing of robustdrl but its errors.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterator, Mapping
from typing import Any

from robustdrl.errors import InvalidInputError

# --algo name -> the agent class, in the order the CLI lists them.
ALGO_PATHS: dict[str, str] = {
    "qrdqn": "robustdrl.agents.qrdqn:QRDQN",
    "tqc": "robustdrl.agents.tqc:TQC",
    "sac": "robustdrl.agents.sac:SAC",
    "td3": "robustdrl.agents.td3:TD3",
    "m2td3": "robustdrl.agents.m2td3:M2TD3",
    "rarl": "robustdrl.agents.rarl:RARL",
    "nrmdp": "robustdrl.agents.nrmdp:NRMDP",
    "prmdp": "robustdrl.agents.nrmdp:PRMDP",
    "ppo": "robustdrl.agents.ppo:PPO",
}
# Path prefix -> loader(path, env=...).
LOADER_PATHS: dict[str, str] = {"pretrained:": "robustdrl.pretrained:load_pretrained"}
# evaluate(policy, env_id, episodes, seed, env_params).
EVALUATOR_PATH = "robustdrl.evaluation:evaluate_policy"


def resolve(path: str) -> Any:
    """The object a ``"module:attribute"`` path names, importing its module."""
    module, _, attribute = path.partition(":")
    return getattr(importlib.import_module(module), attribute)


class _Algos(Mapping[str, type]):
    """``--algo`` name -> agent class, each class imported when first looked up."""

    def __init__(self) -> None:
        self._classes: dict[str, type] = {}

    def __getitem__(self, name: str) -> type:
        if name not in self._classes:
            if not isinstance(name, str) or name not in ALGO_PATHS:
                raise KeyError(name)
            self._classes[name] = resolve(ALGO_PATHS[name])
        return self._classes[name]

    def __iter__(self) -> Iterator[str]:
        return iter(ALGO_PATHS)

    def __len__(self) -> int:
        return len(ALGO_PATHS)

    def __repr__(self) -> str:
        return f"ALGOS({', '.join(ALGO_PATHS)})"


ALGOS: Mapping[str, type] = _Algos()


def register_algo(name: str, cls: type) -> None:
    """Add an algorithm defined outside the package (``cls`` an :class:`~robustdrl.agents.base.Agent`)."""
    ALGO_PATHS[name] = f"{cls.__module__}:{cls.__qualname__}"
    ALGOS._classes[name] = cls  # type: ignore[attr-defined]


def agent_class(algo: str) -> type:
    """The agent class of ``--algo`` name ``algo``."""
    try:
        return ALGOS[algo]
    except (KeyError, TypeError):
        raise InvalidInputError(f"unknown algo {algo!r}; allowed: {', '.join(sorted(ALGOS))}") from None


def loader_for(path: Any) -> Callable[..., Any] | None:
    """The loader of a path starting with one of :data:`LOADER_PATHS`' prefixes, else None."""
    text = str(path)
    for prefix, where in LOADER_PATHS.items():
        if text.startswith(prefix):
            return resolve(where)
    return None


def evaluator() -> Callable[..., dict[str, Any]]:
    """:func:`robustdrl.evaluation.evaluate_policy`."""
    return resolve(EVALUATOR_PATH)


__all__ = ["ALGOS", "ALGO_PATHS", "EVALUATOR_PATH", "LOADER_PATHS", "agent_class", "evaluator", "loader_for",
           "register_algo", "resolve"]
