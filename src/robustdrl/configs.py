"""Shared helpers for the frozen-dataclass configs of the agents."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, TypeVar

from robustdrl.errors import InvalidInputError

C = TypeVar("C")

PENALIZE_MODES = ("none", "train", "test", "both")


def check_alpha(alpha: Any) -> float:
    try:
        value = float(alpha)
    except (TypeError, ValueError):
        raise InvalidInputError(f"alpha must be a number >= 0, got {alpha!r}") from None
    if math.isnan(value) or value < 0 or math.isinf(value):
        raise InvalidInputError(f"alpha must be a finite number >= 0, got {alpha!r}")
    return value


def check_penalize(penalize: Any) -> str:
    if penalize not in PENALIZE_MODES:
        raise InvalidInputError(f"penalize must be one of {', '.join(PENALIZE_MODES)}; got {penalize!r}")
    return penalize


def replace_config(config: C, overrides: dict[str, Any]) -> C:
    """``dataclasses.replace`` with a clear error for unknown field names and list→tuple coercion."""
    names = {f.name: f for f in dataclasses.fields(config)}
    unknown = sorted(set(overrides) - set(names))
    if unknown:
        raise InvalidInputError(
            f"unknown {type(config).__name__} field(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}"
        )
    coerced = {k: tuple(v) if isinstance(v, list) else v for k, v in overrides.items()}
    return dataclasses.replace(config, **coerced)


def config_to_dict(config: Any) -> dict[str, Any]:
    return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(config).items()}


def resolve_named_config(config: Any, named: dict[str, C], cls: type[C], default: str) -> tuple[str, C]:
    """Accept a config name, a config instance or None (-> ``default``)."""
    if config is None:
        config = default
    if isinstance(config, cls):
        return "custom", config
    if isinstance(config, str):
        if config not in named:
            raise InvalidInputError(f"unknown config {config!r}; allowed: {', '.join(sorted(named))}")
        return config, named[config]
    raise InvalidInputError(f"config must be a name ({', '.join(sorted(named))}) or a {cls.__name__}")


def require(condition: bool, message: str) -> None:
    if not condition:
        raise InvalidInputError(message)
