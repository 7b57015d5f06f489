"""The robust-RL field's evaluation protocol (Tanabe et al. 2022, M2TD3; reused by IWOCS and TCRMDP):
a named uncertainty set's grid, the worst case and average over it, and normalised scores.

- **Grid**: ``points`` values per dimension of the set (M2TD3: 10), evenly spaced with both ends
  included (:meth:`robustdrl.envs.params.UncertaintySet.grid`), so a d-dimensional set has
  ``points**d`` physics points; ``episodes`` episodes at each (M2TD3: 30), the same episode seeds at
  every point (common random numbers).
- **Worst case and average** of one trained agent (one seed): the minimum and the mean over the
  grid's points of the mean return at each point (:func:`grid_scores`).
- **Normalised score** of a value v: (v − v_TD3) / |v_ref − v_TD3| (:func:`normalized_score`), with
  v_TD3 the study's own TD3 and v_ref a named reference agent (M2TD3 in the field's tables): 0 is
  TD3, 1 the reference.

Across seeds the unit is the seed: tables give the IQM over seeds with a 95% bootstrap CI over seeds.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from typing import Any

import numpy as np
import pandas as pd

from robustdrl.agents.base import Agent
from robustdrl.envs.params import UncertaintySet, get_uncertainty_set
from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import coordinate_columns, evaluate_robustness
from robustdrl.stats import iqm_ci
from robustdrl.tables import grid_points
from robustdrl.validation import check_int

FIELD_POINTS = 10  # per dimension (M2TD3)
FIELD_EPISODES = 30  # per point (M2TD3)


def protocol_grid(uncertainty_set: UncertaintySet | str, points: int = FIELD_POINTS,
                  env_id: str | None = None) -> list[dict[str, float]]:
    """The ``points**d`` physics points of the set's grid (the first parameter varying slowest)."""
    chosen = uncertainty_set if isinstance(uncertainty_set, UncertaintySet) else get_uncertainty_set(uncertainty_set, env_id)
    return grid_points(chosen.grid(points))


def _evaluate_share(policy: str, env_id: str, axes: dict[str, list[float]], episodes: int, seed: int,
                    backend: str) -> pd.DataFrame:
    # The worker process loads the policy itself.
    return evaluate_robustness(Agent.load(policy), env_id, axes, episodes=episodes, seed=seed, backend=backend)


def evaluate_on_set(policy: Any, set_name: str, points: int = FIELD_POINTS, episodes: int = FIELD_EPISODES,
                    seed: int = 0, backend: str = "gymnasium", workers: int = 1) -> pd.DataFrame:
    """Every episode of ``policy`` on the set's grid: the tidy table of
    :func:`robustdrl.evaluation.evaluate_robustness`, one column per parameter of the set.

    ``workers`` > 1 splits the grid's first dimension between that many processes (``policy`` must
    then be a run folder or ``pretrained:NAME``, which each process loads); the episodes, hence the
    table, are the same as with one.
    """

    agent = Agent.load(policy) if isinstance(policy, str | os.PathLike) else policy
    env_id = getattr(agent, "env_id", None)
    if env_id is None:
        raise InvalidInputError("evaluate_on_set needs a policy that records its env id (a run folder, a pretrained model)")
    chosen = get_uncertainty_set(set_name, env_id)
    axes = chosen.grid(points)
    workers = check_int(workers, "workers", 1)
    first, *rest = axes
    if workers == 1 or not isinstance(policy, str | os.PathLike):
        return evaluate_robustness(agent, env_id, axes, episodes=episodes, seed=seed, backend=backend)
    shares = [values for values in np.array_split(np.asarray(axes[first]), min(workers, len(axes[first]))) if len(values)]
    jobs = [{first: [float(v) for v in share], **{name: axes[name] for name in rest}} for share in shares]
    with ProcessPoolExecutor(len(jobs), mp_context=get_context("spawn")) as pool:
        parts = list(pool.map(_evaluate_share, [str(policy)] * len(jobs), [env_id] * len(jobs), jobs,
                              [episodes] * len(jobs), [seed] * len(jobs), [backend] * len(jobs)))
    return pd.concat(parts, ignore_index=True)


def grid_scores(table: pd.DataFrame, keys: Sequence[str] = ("agent", "seed")) -> pd.DataFrame:
    """Per ``keys`` (an agent and its seed): ``worst``, the minimum over the grid's points of the mean
    return there, ``average``, the mean over the points of those means, and ``points``."""
    keys = [k for k in keys if k in table.columns]
    coords = coordinate_columns(table)
    means = table.groupby([*keys, *coords], dropna=False)["return"].mean()
    grouped = means.groupby(keys, dropna=False)
    return pd.DataFrame({"worst": grouped.min(), "average": grouped.mean(), "points": grouped.size()}).reset_index()


def normalized_score(value: Any, baseline: float, reference: float) -> Any:
    """(v − v_baseline) / |v_reference − v_baseline|: 0 at the baseline (TD3), 1 at the reference
    (M2TD3 in the field's tables); NaN where the two coincide."""
    scale = abs(float(reference) - float(baseline))
    if scale == 0 or not np.isfinite(scale):
        return np.full_like(np.asarray(value, np.float64), np.nan) if np.ndim(value) else float("nan")
    return (np.asarray(value, np.float64) - float(baseline)) / scale if np.ndim(value) else (float(value) - float(baseline)) / scale


def normalized_table(summary: pd.DataFrame, baseline: str, reference: str,
                     columns: Sequence[str] = ("worst", "average"), agent: str = "agent") -> pd.DataFrame:
    """``summary`` (one row per agent, a column per statistic) with ``<column>_normalized`` added,
    scored against the rows whose ``agent`` is ``baseline`` and ``reference``."""
    index = summary.set_index(agent)
    for name in (baseline, reference):
        if name not in index.index:
            raise InvalidInputError(f"normalised scores need a {name!r} row; the table has {', '.join(map(str, index.index))}")
    out = summary.copy()
    for column in columns:
        out[f"{column}_normalized"] = normalized_score(out[column].to_numpy(np.float64), index.loc[baseline, column],
                                                       index.loc[reference, column])
    return out


def seed_summary(scores: pd.DataFrame, columns: Sequence[str] = ("worst", "average"), agent: str = "agent"
                 ) -> pd.DataFrame:
    """One row per agent: ``seeds`` and, per column, the IQM over seeds with its 95% bootstrap CI
    over seeds (``<column>``, ``<column>_ci_low``, ``<column>_ci_high``; :func:`robustdrl.report.iqm_ci`,
    a fresh generator per statistic, so a row does not change when another agent is added)."""
    rows: list[Mapping[str, Any]] = []
    for name, group in scores.groupby(agent, sort=False):
        row: dict[str, Any] = {agent: name, "seeds": len(group)}
        for column in columns:
            centre, low, high = iqm_ci(group[column].to_numpy(np.float64))
            row.update({column: centre, f"{column}_ci_low": low, f"{column}_ci_high": high})
        rows.append(row)
    return pd.DataFrame(rows)


def protocol_summary(scores: pd.DataFrame, baseline: str = "TD3", reference: str | None = None,
                     agent: str = "agent") -> tuple[pd.DataFrame, str | None]:
    """:func:`seed_summary` of per-seed :func:`grid_scores`, normalised against ``baseline`` and
    ``reference`` where the table has both, and the reference used (None: not normalised).

    Without a ``reference``: M2TD3, as in the field's tables, else ``TD3 + DR``, whichever is there."""
    summary = seed_summary(scores, agent=agent)
    names = set(summary[agent])
    if reference is None:
        reference = next((name for name in ("M2TD3", "TD3 + DR") if name in names), None)
    if reference is None or not {baseline, reference} <= names or reference == baseline:
        return summary, None
    return normalized_table(summary, baseline, reference, agent=agent), reference


def ci_text(row: Mapping[str, Any], name: str) -> str:
    """``row[name]`` with its CI, "308.4 [275.7, 364.6]" (no CI from one seed: the value alone)."""
    if pd.isna(row[f"{name}_ci_low"]):
        return f"{row[name]:.1f}"
    return f"{row[name]:.1f} [{row[f'{name}_ci_low']:.1f}, {row[f'{name}_ci_high']:.1f}]"


def summary_markdown(summary: pd.DataFrame, reference: str | None, points: int, episodes: int,
                     baseline: str = "TD3", agent: str = "agent") -> list[str]:
    """The field's table of a :func:`protocol_summary`: per agent its seeds, the worst case and
    the average over the grid (IQM [95% CI] over seeds) and, when normalised, both scores."""
    normalized = reference is not None and "worst_normalized" in summary.columns
    head = "| agent | seeds | worst case | average |" + (" worst case, normalised | average, normalised |" if normalized else "")
    lines = [head, "| --- | ---: | --- | --- |" + (" ---: | ---: |" if normalized else "")]
    for _, row in summary.iterrows():
        cells = [str(row[agent]), str(int(row["seeds"])), ci_text(row, "worst"), ci_text(row, "average")]
        if normalized:
            cells += [f"{row['worst_normalized']:.2f}", f"{row['average_normalized']:.2f}"]
        lines.append("| " + " | ".join(cells) + " |")
    scores = (f"; normalised as (v − v_{baseline}) / |v_{reference} − v_{baseline}| on the IQMs" if normalized else "")
    note = (f"IQM over seeds [95% bootstrap CI over seeds]; {points} points per dimension, {episodes} "
            f"episodes per point{scores}.")
    unresolved = unresolved_scales(summary, baseline, reference, agent=agent) if normalized else []
    if unresolved:
        note += (f" {reference}'s and {baseline}'s CIs overlap on the {' and the '.join(unresolved)}: "
                 "there the normalised scores' unit is not resolved from zero.")
    return [*lines, "", note]


def unresolved_scales(summary: pd.DataFrame, baseline: str, reference: str,
                      columns: Sequence[str] = ("worst", "average"), agent: str = "agent") -> list[str]:
    """The statistics ("worst case", "average") on which ``baseline``'s and ``reference``'s CIs
    overlap: the normalised score's unit, |v_reference − v_baseline|, is then within noise."""
    index = summary.set_index(agent)
    names = {"worst": "worst case", "average": "average"}
    overlapping = []
    for column in columns:
        low = max(index.loc[baseline, f"{column}_ci_low"], index.loc[reference, f"{column}_ci_low"])
        high = min(index.loc[baseline, f"{column}_ci_high"], index.loc[reference, f"{column}_ci_high"])
        if not (low > high):  # NaN (one seed) counts as unresolved too
            overlapping.append(names.get(column, column))
    return overlapping


__all__ = ["FIELD_EPISODES", "FIELD_POINTS", "ci_text", "evaluate_on_set", "grid_scores", "normalized_score",
           "normalized_table", "protocol_grid", "protocol_summary", "seed_summary", "summary_markdown",
           "unresolved_scales"]
