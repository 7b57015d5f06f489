"""What the agents' code looks up by name, filled in by the modules that provide it.

The agent classes (core) must not import the modules built on them (evaluation, the pretrained
models: the shell), yet ``Agent.load("pretrained:NAME")`` and ``agent.evaluate()`` reach them. They
meet here: ``robustdrl.agents`` registers the algorithms, ``robustdrl.pretrained`` the
``pretrained:`` loader and ``robustdrl.evaluation`` the episode runner, each when it is imported
(``import robustdrl`` imports all three). This module imports nothing of robustdrl but its errors.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from robustdrl.errors import InvalidInputError

ALGOS: dict[str, type] = {}  # --algo name -> agent class
_LOADERS: dict[str, Callable[..., Any]] = {}  # path prefix -> loader(path, env=...)
_EVALUATOR: list[Callable[..., dict[str, Any]]] = []


def register_algo(name: str, cls: type) -> None:
    ALGOS[name] = cls


def agent_class(algo: str) -> type:
    """The agent class of ``--algo`` name ``algo``."""
    try:
        return ALGOS[algo]
    except (KeyError, TypeError):
        raise InvalidInputError(f"unknown algo {algo!r}; allowed: {', '.join(sorted(ALGOS))}") from None


def register_loader(prefix: str, loader: Callable[..., Any]) -> None:
    """``loader(path, env=None)`` builds the agent of a path starting with ``prefix`` (``pretrained:``)."""
    _LOADERS[prefix] = loader


def loader_for(path: Any) -> Callable[..., Any] | None:
    text = str(path)
    for prefix, loader in _LOADERS.items():
        if text.startswith(prefix):
            return loader
    return None


def register_evaluator(evaluate: Callable[..., dict[str, Any]]) -> None:
    """``evaluate(policy, env_id, episodes, seed, env_params)``: :func:`robustdrl.evaluation.evaluate_policy`."""
    _EVALUATOR[:] = [evaluate]


def evaluator() -> Callable[..., dict[str, Any]]:
    # Always set: importing any robustdrl module first runs robustdrl/__init__, which imports evaluation.
    return _EVALUATOR[0]


__all__ = ["ALGOS", "agent_class", "evaluator", "loader_for", "register_algo", "register_evaluator", "register_loader"]
