"""Checkpoints that resume a training run exactly: one safetensors file per run, never pickle.

A checkpoint holds everything that decides the rest of a run — the agent state (networks,
optimiser moments, PRNG keys), the replay buffer, the loop's own random streams and counters, the
episode in progress and the env's internal state (MuJoCo's integration state, the env's
``np_random``, the time-limit counter) — so that a run killed at any moment and resumed from its
last checkpoint ends bit for bit where the uninterrupted run ends.

Layout of the file: the arrays under slash-separated names (``agent/...``, ``replay/...``,
``env/...``) and, in the safetensors header's metadata, one JSON document with the scalars, the
numpy bit-generator states, the metrics rows so far and a SHA-256 of every array, checked on
load: a truncated or altered file is refused with a one-line :class:`CheckpointError`, never
silently replaced by a fresh start.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from robustdrl.errors import RunFolderError
from robustdrl.runs import _path_key, atomic_write_bytes
from robustdrl.validation import show

CHECKPOINT_FILE = "checkpoint.safetensors"
# Format 2's SHA-256 covers the arrays and the JSON document; format 1's (still read) the arrays only.
CHECKPOINT_FORMAT = 2
_META_KEY = "robustdrl_checkpoint"
# Wrapper attributes that decide what an env does next (Gymnasium's TimeLimit, OrderEnforcing,
# PassiveEnvChecker).
_WRAPPER_FIELDS = ("_elapsed_steps", "_has_reset", "checked_reset", "checked_step", "checked_render",
                   "randomized_episodes", "chosen_params")  # the last two: robustdrl.randomize's wrappers
# Classic-control simulator state (CartPole, Acrobot, Pendulum and their kin).
_CLASSIC_FIELDS = ("state", "steps_beyond_terminated", "last_u")


class CheckpointError(RunFolderError):
    """A checkpoint is missing, truncated, corrupted or belongs to another run."""


# ----------------------------------------------------------------------------------------------
# The file
# ----------------------------------------------------------------------------------------------


def _digest(arrays: Mapping[str, np.ndarray], document: Mapping[str, Any] | None = None) -> str:
    """SHA-256 of the arrays (names, dtypes, shapes, bytes) and, given, of the document without its
    ``sha256`` field (canonical JSON), so that neither can be edited into something else that loads."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        value = np.asarray(arrays[name], order="C")
        h.update(f"{name}|{value.dtype.str}|{value.shape}|".encode())
        h.update(value.tobytes())
    if document is not None:
        body = {k: v for k, v in document.items() if k != "sha256"}
        h.update(json.dumps(body, sort_keys=True, allow_nan=False, separators=(",", ":")).encode())
    return h.hexdigest()


def _json_safe(value: Any) -> Any:
    """Non-finite floats as strings, so the document stays strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return {"__float__": repr(value)}
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_safe(v) for v in value]
    return value


def _json_restore(value: Any) -> Any:
    if isinstance(value, dict):
        if set(value) == {"__float__"}:
            return float(value["__float__"])
        return {k: _json_restore(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_restore(v) for v in value]
    return value


def write_checkpoint(path: str | os.PathLike, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Write ``arrays`` and the JSON document ``meta`` atomically to ``path``."""
    from safetensors.numpy import save

    arrays = {name: np.asarray(value, order="C") for name, value in arrays.items()}  # keeps 0-d arrays 0-d
    document = {"format": CHECKPOINT_FORMAT, **_json_safe(dict(meta))}
    document["sha256"] = _digest(arrays, document)
    atomic_write_bytes(path, save(arrays, metadata={_META_KEY: json.dumps(document, allow_nan=False)}))


def read_checkpoint(path: str | os.PathLike) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The arrays and the document of a checkpoint, after checking its integrity."""
    from safetensors import SafetensorError
    from safetensors.numpy import load

    path = Path(path)
    hint = "delete it to train from step 0"
    if not path.is_file():
        raise CheckpointError(f"no checkpoint {path}")
    try:
        data = path.read_bytes()
        arrays = load(data)
        header_size = int.from_bytes(data[:8], "little")
        header = json.loads(data[8:8 + header_size])
        document = json.loads(header["__metadata__"][_META_KEY])
    except (SafetensorError, ValueError, KeyError, TypeError, OSError) as exc:
        reason = " ".join(str(exc).split())[:120]
        raise CheckpointError(f"checkpoint {path} is truncated or corrupted ({reason}); {hint}") from None
    if not isinstance(document, dict) or document.get("format") not in (1, CHECKPOINT_FORMAT):
        raise CheckpointError(f"checkpoint {path} has an unknown format; {hint}")
    if document.get("sha256") != _digest(arrays, document if document["format"] == CHECKPOINT_FORMAT else None):
        raise CheckpointError(f"checkpoint {path} is corrupted (its arrays or document do not match their SHA-256); "
                              f"{hint}")
    return arrays, _json_restore(document)


# What makes a host run's checkpoint this run's: these keys of ``Agent.describe()`` (the config
# holds the risk measure and an adversarial trainer's uncertainty set).
RUN_IDENTITY_KEYS = ("algo", "env_id", "env_params", "alpha", "penalize", "seed", "config", "randomize")


def identity_mismatch(stored: Mapping[str, Any], wanted: Mapping[str, Any], keys: Sequence[str] | None = None) -> str:
    """How a checkpoint's run description ``stored`` differs from the run ``wanted`` ("" if it does
    not): ``"KEY X there, Y asked"`` for the first differing key of ``keys`` (default: every key).
    The one test of "is this checkpoint this run's", for the CLI, the sweep workers and the fast path."""
    wanted = json.loads(json.dumps(wanted, default=str))  # JSON's types, as the checkpoint stores them
    for key in keys if keys is not None else sorted(set(stored) | set(wanted)):
        if stored.get(key) != wanted.get(key):
            return f"{key} {show(stored.get(key))} there, {show(wanted.get(key))} asked"
    return ""


def subtree(arrays: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    """The arrays under ``prefix/``, with the prefix removed."""
    start = prefix + "/"
    return {name[len(start):]: value for name, value in arrays.items() if name.startswith(start)}


def prefixed(arrays: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    return {f"{prefix}/{name}": value for name, value in arrays.items()}


def restore_pytree(arrays: Mapping[str, np.ndarray], template: Any, what: str) -> Any:
    """``template`` with its leaves taken from ``arrays`` (names, shapes and dtypes checked)."""
    import jax

    leaves_with_path, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for leaf_path, leaf in leaves_with_path:
        key = _path_key(leaf_path)
        shape, dtype = tuple(leaf.shape), np.dtype(leaf.dtype)  # arrays or jax.ShapeDtypeStruct
        value = arrays.get(key)
        if value is None or value.shape != shape or value.dtype != dtype:
            raise CheckpointError(f"checkpoint's {what} does not match this agent ({key!r}); it belongs to another run")
        leaves.append(jax.numpy.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, leaves)


def generator_state(rng: np.random.Generator) -> dict[str, Any]:
    return {"bit_generator": type(rng.bit_generator).__name__, "state": rng.bit_generator.state}


def generator_from_state(data: Mapping[str, Any]) -> np.random.Generator:
    bit_generator = getattr(np.random, data["bit_generator"])()
    bit_generator.state = data["state"]
    return np.random.Generator(bit_generator)


# ----------------------------------------------------------------------------------------------
# Env state
# ----------------------------------------------------------------------------------------------


def _chain(env: Any) -> list[Any]:
    """The wrappers from the outside in, then the unwrapped env."""
    chain = [env]
    while hasattr(chain[-1], "env") and chain[-1] is not getattr(chain[-1], "unwrapped", chain[-1]):
        chain.append(chain[-1].env)
    return chain


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    return value


def env_snapshot(env: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Everything that decides the env's next steps: the arrays and a JSON document.

    Supports MuJoCo envs (the full integration state, ``mj_getState(mjSTATE_INTEGRATION)``: time,
    qpos, qvel, actuator state, the constraint solver's warm start, controls and applied forces)
    and classic-control envs (their ``state`` and step counters), behind any of Gymnasium's
    standard wrappers. Raises :class:`CheckpointError` for an env it cannot capture.
    """
    chain = _chain(env)
    unwrapped = chain[-1]
    arrays: dict[str, np.ndarray] = {}
    meta: dict[str, Any] = {"type": type(unwrapped).__name__, "wrappers": []}
    for wrapper in chain[:-1]:
        meta["wrappers"].append({f: _plain(getattr(wrapper, f)) for f in _WRAPPER_FIELDS if hasattr(wrapper, f)})
    rng = getattr(unwrapped, "_np_random", None)
    meta["np_random"] = generator_state(rng) if rng is not None else None
    meta["np_random_seed"] = _plain(getattr(unwrapped, "_np_random_seed", None))
    if hasattr(unwrapped, "model") and hasattr(unwrapped, "data"):
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(unwrapped.model, spec), np.float64)
        mujoco.mj_getState(unwrapped.model, unwrapped.data, state, spec)
        arrays["mujoco_state"] = state
        meta["kind"] = "mujoco"
        return arrays, meta
    fields = [f for f in _CLASSIC_FIELDS if hasattr(unwrapped, f)]
    if "state" not in fields:
        raise CheckpointError(f"cannot checkpoint env {meta['type']}: robustdrl captures MuJoCo and "
                              "classic-control envs (an env with a `state` attribute)")
    meta["kind"] = "classic"
    meta["fields"] = {}
    for name in fields:
        value = getattr(unwrapped, name)
        if isinstance(value, np.ndarray):
            arrays[name] = value
            meta["fields"][name] = {"array": True}
        elif value is None or isinstance(value, int | float | bool | np.generic):
            meta["fields"][name] = {"value": _plain(value)}
        else:
            arrays[name] = np.asarray(value)
            meta["fields"][name] = {"array": True, "tuple": isinstance(value, tuple)}
    return arrays, meta


def restore_env(env: Any, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> None:
    """Put ``env`` (built like the one captured) into the captured state."""
    chain = _chain(env)
    unwrapped = chain[-1]
    if meta.get("type") != type(unwrapped).__name__ or len(meta.get("wrappers", [])) != len(chain) - 1:
        raise CheckpointError(f"checkpoint's env is a {meta.get('type')}, not this {type(unwrapped).__name__}")
    for wrapper, fields in zip(chain[:-1], meta["wrappers"], strict=True):
        for name, value in fields.items():
            setattr(wrapper, name, value)
    for wrapper in chain[:-1]:
        if hasattr(wrapper, "reapply"):  # a randomised env: the physics of the episode in progress
            wrapper.reapply()
    if meta.get("np_random") is not None:
        unwrapped._np_random = generator_from_state(meta["np_random"])
        unwrapped._np_random_seed = meta.get("np_random_seed")
    if meta.get("kind") == "mujoco":
        import mujoco

        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = arrays.get("mujoco_state")
        if state is None or state.shape != (mujoco.mj_stateSize(unwrapped.model, spec),):
            raise CheckpointError("checkpoint's MuJoCo state does not match this env's model")
        mujoco.mj_setState(unwrapped.model, unwrapped.data, np.asarray(state, np.float64), spec)
        return
    for name, info in meta.get("fields", {}).items():
        if info.get("array"):
            value = np.array(arrays[name])
            setattr(unwrapped, name, tuple(value.tolist()) if info.get("tuple") else value)
        else:
            setattr(unwrapped, name, info["value"])


__all__ = [
    "CHECKPOINT_FILE", "CheckpointError", "env_snapshot", "generator_from_state", "generator_state",
    "read_checkpoint", "restore_env", "restore_pytree", "write_checkpoint",
]
