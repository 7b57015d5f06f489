"""What a sweep will cost before it starts: per-step costs measured on a reference CPU, projected
over the cells still to run and scheduled on the workers as the sweep schedules them.

The costs (``data/step_costs.json``) are seconds per env step for training (behaviour action, env
step and the update, one single-threaded worker per core, both cores busy) and per evaluation env
step, per (env family, algorithm, config), measured by the benchmarks (``bench/``) or from
finished sweep cells. Other CPUs differ: the projection is a guide, said as such.
"""

from __future__ import annotations

import heapq
import json
from collections.abc import Collection
from dataclasses import dataclass
from importlib import resources
from typing import Any

from robustdrl.envs.params import get_uncertainty_set
from robustdrl.experiments.spec import DEFAULT_BATCH, DEFAULT_LOOP, Cell
from robustdrl.experiments.sweep import build_units

COSTS_FILE = "step_costs.json"


@dataclass(frozen=True)
class Projection:
    """Projected wall time of the cells to run, on ``workers`` workers."""

    duration_s: float  # projected wall time
    cells: int
    workers: int
    cores: int | None  # the cores the workers share (None: one core per worker)
    unknown: tuple[str, ...]  # cell ids with no measured cost (left out of ``seconds``)
    machine: str

    def describe(self) -> str:
        if not self.cells:
            return "nothing to run: every cell is finished"
        if len(self.unknown) == self.cells:
            return (f"{self.cells} cells to run; no projected wall time: their per-step costs have not been "
                    f"measured (bench them, or add finished cells' costs to {COSTS_FILE})")
        known = self.cells - len(self.unknown)
        text = f"projected wall time {format_duration(self.duration_s)} for {known} cells on {self.workers} worker{'s' if self.workers != 1 else ''}"
        if self.cores is not None and self.workers > self.cores:
            text += f" sharing {self.cores} cores"
        if self.unknown:
            text += f" (and {len(self.unknown)} cells with no measured cost, not projected)"
        return text + f"; per-step costs measured on {self.machine}, other CPUs differ"


def format_duration(seconds: float) -> str:
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def load_costs() -> dict[str, Any]:
    return json.loads((resources.files("robustdrl.experiments") / "data" / COSTS_FILE).read_text())


def cost_key(cell: Cell) -> str:
    """``family/algo/config``, e.g. ``CartPole/qrdqn/cartpole``; a cell on a non-default loop or
    batch (see :mod:`robustdrl.experiments.spec`) adds them (``:jax``, ``:jax:entry``), since they
    change its cost."""
    key = f"{cell.env.split('-')[0]}/{cell.algo}/{cell.config}"
    if cell.loop != DEFAULT_LOOP or cell.batch != DEFAULT_BATCH:
        key += f":{cell.loop}"
    if cell.batch != DEFAULT_BATCH:
        key += f":{cell.batch}"
    return key


def evaluation_episodes(cell: Cell) -> int:
    """The episodes a cell is evaluated on: its grid's, its uncertainty set's grid's
    (``set_points`` per dimension) and its worst-case search's (the budget and the fresh episodes
    at the two points it re-scores)."""
    ev = cell.evaluation
    episodes = len(ev.values) * ev.episodes
    if ev.set_name is not None:
        dimensions = len(get_uncertainty_set(ev.set_name, cell.env).bounds)
        episodes += ev.set_points ** dimensions * ev.episodes
        if ev.search_budget is not None:
            episodes += ev.search_budget + 2 * ev.search_fresh
    return episodes


def cell_seconds(cell: Cell, costs: dict[str, Any]) -> float | None:
    """Training steps × the training cost + the evaluation's env steps (each episode at the env's
    step limit, an upper bound) × the evaluation cost; None when the cost was never measured."""
    entry = costs["costs"].get(cost_key(cell))
    if entry is None:
        return None
    return cell.steps * entry["train_step_s"] + evaluation_episodes(cell) * entry["episode_steps"] * entry["eval_step_s"]


def project(cells: list[Cell], workers: int, costs: dict[str, Any] | None = None, cores: int | None = None,
            finished: Collection[str] = ()) -> Projection:
    """List-schedule the cells' work units (:func:`~robustdrl.experiments.sweep.build_units`: a
    vmapped batch of fast-path cells runs on one worker), in the order given, on ``workers`` workers
    (each takes the next unit when it is free, as the process pool does) and return when the last
    one ends. A unit costs the sum of its cells' costs, which are per cell of such a unit.

    ``finished`` names cells already done: a unit with none left is skipped, and one with some
    left runs whole (as the sweep reruns it), so give ``cells`` with the finished ones included.

    With more workers than ``cores``, each worker gets cores/workers of a core while all are busy,
    so every unit takes workers/cores times its measured time (the per-step costs are of one worker
    per core)."""
    costs = costs if costs is not None else load_costs()
    slowdown = max(1.0, workers / cores) if cores else 1.0
    free_at = [0.0] * max(workers, 1)
    unknown = []
    by_id = {cell.cell_id: cell for cell in cells}
    units = [u for u in build_units(cells) if set(u.cell_ids) - set(finished)]
    for unit in units:
        members = [by_id[cell_id] for cell_id in unit.cell_ids]
        seconds = [cell_seconds(cell, costs) for cell in members]
        unknown += [cell.cell_id for cell, s in zip(members, seconds, strict=True) if s is None]
        known = [s for s in seconds if s is not None]
        if known:
            heapq.heappush(free_at, heapq.heappop(free_at) + sum(known) * slowdown)
    pending = sum(1 for u in units for cell_id in u.cell_ids if cell_id not in finished)
    return Projection(max(free_at), pending, workers, cores, tuple(unknown), costs.get("machine", "an unnamed CPU"))


__all__ = ["Projection", "cell_seconds", "evaluation_episodes", "format_duration", "load_costs", "project"]
