"""Environments: creation by id, with perturbable physics parameters (DESIGN.md §3)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from robustdrl.errors import InvalidInputError


def make_env(env_id: str, **params: Any) -> gym.Env:
    """Create a Gymnasium env by id; unknown ids raise a one-line :class:`InvalidInputError`."""
    if not isinstance(env_id, str) or not env_id:
        raise InvalidInputError(f"env id must be a non-empty string, got {env_id!r}")
    try:
        env = gym.make(env_id)
    except gym.error.Error as exc:
        raise InvalidInputError(f"unknown env id {env_id!r} ({exc}); e.g. CartPole-v1, Acrobot-v1, Pendulum-v1, Hopper-v5") from None
    except ImportError as exc:
        raise InvalidInputError(f"env {env_id!r} needs a missing dependency ({exc})") from None
    if params:
        raise InvalidInputError(f"{env_id} has no perturbable parameters {sorted(params)}")
    return env


__all__ = ["make_env"]
