"""The tidy results table, one row per episode, that every evaluation path returns
(:func:`robustdrl.evaluation.evaluate_robustness` on Gymnasium or JAX-native envs,
:func:`robustdrl.fastpath.evaluate_many` for a whole vmapped sweep)."""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd


def grid_points(axes: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """The product of the axes, the first parameter varying slowest."""
    names = list(axes)
    return [dict(zip(names, combo, strict=True)) for combo in itertools.product(*(axes[n] for n in names))]



# The columns of a results table, as written here and added by sweeps and reports: a parameter
# of the physics may not take one of these names, or its column would overwrite one of them.
RESERVED_COLUMNS = frozenset({"env", "algo", "alpha", "penalize", "seed", "param", "value", "episode", "return",
                              "length", "risk", "randomize", "cell_id", "source", "agent", "points"})


def result_table(env_id: str, meta: dict[str, Any], axes: Mapping[str, Sequence[float]],
                  returns: np.ndarray, lengths: np.ndarray) -> pd.DataFrame:
    """The tidy table of one policy's episodes, ``returns`` and ``lengths`` of shape (points,
    episodes) over the product of ``axes``: ``param, value`` for one axis (the paper's grid), one
    column per parameter otherwise; ``meta`` gives the ``algo, alpha, penalize, seed, risk`` columns."""
    clashing = sorted(RESERVED_COLUMNS.intersection(axes)) if len(axes) > 1 else []
    if clashing:
        raise ValueError(f"parameter name(s) {', '.join(clashing)} would overwrite the results table's columns")
    points, episodes = returns.shape
    n = points * episodes
    columns: dict[str, Any] = {
        "env": [env_id] * n,
        "algo": [meta.get("algo")] * n,
        "alpha": np.full(n, meta.get("alpha", np.nan), np.float64),
        "penalize": [meta.get("penalize")] * n,
        "seed": np.full(n, meta["seed"], np.int64) if "seed" in meta else np.full(n, np.nan),
        "param": [",".join(axes)] * n,
    }
    if len(axes) == 1:
        columns["value"] = np.repeat(np.asarray(next(iter(axes.values())), np.float64), episodes)
    else:
        for name, column in zip(axes, zip(*(p.values() for p in grid_points(axes)), strict=True), strict=True):
            columns[name] = np.repeat(np.asarray(column, np.float64), episodes)
    columns["episode"] = np.tile(np.arange(episodes, dtype=np.int64), points)
    columns["return"] = returns.reshape(-1)
    columns["length"] = lengths.reshape(-1)
    columns["risk"] = [meta.get("risk")] * n  # last, as in RESULT_COLUMNS
    return pd.DataFrame(columns)


__all__ = ["RESERVED_COLUMNS", "grid_points", "result_table"]
