"""What runs inside a worker process (local pool or Ray task): train and evaluate one work unit.

A *unit* is one cell, or — on the fast path (the cell's ``loop`` jax, or auto with a JAX-native
env and an algo in :data:`robustdrl.fastpath.AUTO_FAST_ALGOS`) — every seed of one (env, algo,
config, label, steps, overrides, risk, randomisation, α, penalize) trained as one vmapped program
(with ``batch: entry``, every α and penalize mode as well). The driver builds units the same way for every executor,
so a cell's rows do not depend on the executor.

Units arrive as :class:`WorkUnit` values (their cells :class:`~robustdrl.experiments.spec.Cell`
values), pickled to the worker; results go back as files. Each cell folder is
written under a hidden staging name, its completion marker last, then renamed into place: a cell
folder either is complete or does not exist, whenever the process dies. A host cell trains in
``.partial-<cell_id>/`` with a checkpoint every ``checkpoint_every`` steps (the experiment's), which a rerun
of the sweep resumes (exactly: the cell's numbers are those of an uninterrupted run).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import time
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd

from robustdrl import runs, signals
from robustdrl.agents.base import agent_class
from robustdrl.checkpoint import (
    CHECKPOINT_FILE,
    RUN_IDENTITY_KEYS,
    CheckpointError,
    identity_mismatch,
    read_checkpoint,
)
from robustdrl.envs.params import get_uncertainty_set
from robustdrl.evaluation import evaluate_robustness
from robustdrl.experiments.spec import DEFAULT_CHECKPOINT_EVERY, Cell
from robustdrl.fastpath import AgentSpec, evaluate_many, train_many
from robustdrl.perturb import is_perturbation
from robustdrl.risk import DEFAULT_RISK
from robustdrl.search import worst_case_search

MARKER = "complete.json"
EVALUATION_FILE = "evaluation.csv"
SET_FILE = "set_evaluation.csv"  # with evaluation.set: the set's grid, one column per parameter
SEARCH_FILE = "search.json"  # with evaluation.search: the worst-case search's result
CELL_FILE = "cell.json"
ERROR_FILE = "error.txt"
STAGING_PREFIX = ".staging-"
PARTIAL_PREFIX = ".partial-"

# docs/design.md §5: one single-threaded XLA process per core is twice the throughput of one process
# using both cores. Set in every worker (before jax creates its backend) on every executor, so that
# every cell runs the same XLA code whatever the executor or worker count.
WORKER_ENV = {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"}


UNIT_KINDS = ("fast", "host")


@dataclass(frozen=True)
class WorkUnit:
    """What one worker trains at once: ``fast``, the cells of one vmapped fast-path program (same
    run but for seed, and with ``batch: entry`` α and penalize), or ``host``, one cell on the host
    loop; checkpointed every ``checkpoint_every`` env steps (None: the default)."""

    kind: str
    cells: tuple[Cell, ...]
    checkpoint_every: int | None = None

    def __post_init__(self) -> None:
        if self.kind not in UNIT_KINDS or not self.cells or (self.kind == "host" and len(self.cells) != 1):
            raise ValueError(f"a work unit is fast (cells of one program) or host (one cell); got {self.kind} "
                             f"with {len(self.cells)} cells")

    @property
    def cell_ids(self) -> tuple[str, ...]:
        return tuple(cell.cell_id for cell in self.cells)


def _risk(cell: Cell) -> str | None:
    """The cell's risk measure as the agents take it: None for the default (mean − α·std)."""
    return None if cell.risk == DEFAULT_RISK else cell.risk


def configure_worker(core: int | None = None) -> None:
    """Process setup: single-threaded XLA, optionally pinned to one CPU core."""
    for key, value in WORKER_ENV.items():
        os.environ[key] = value
    if core is not None and hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[core % len(cores)]})


def is_complete(folder: Path) -> bool:
    """A cell folder whose marker exists and whose evaluation table has the rows the marker says."""
    try:
        marker = json.loads((folder / MARKER).read_text())
        with open(folder / EVALUATION_FILE, encoding="utf-8") as handle:
            rows = sum(1 for _ in handle) - 1
    except (OSError, ValueError):
        return False
    return isinstance(marker, dict) and marker.get("rows") == rows


def set_outputs(agent: Any, cell: Cell) -> dict[str, str]:
    """The optional uncertainty-set files of a cell: its set's grid and the worst-case search."""

    ev = cell.evaluation
    if ev.set_name is None:
        return {}
    chosen = get_uncertainty_set(ev.set_name, cell.env)
    grid = evaluate_robustness(agent, cell.env, chosen.grid(ev.set_points), episodes=ev.episodes, seed=ev.seed,
                               loop="auto")
    files = {SET_FILE: grid.to_csv(index=False)}
    if ev.search_budget is not None:
        result = worst_case_search(agent, chosen, budget=ev.search_budget, episodes_per_candidate=ev.search_episodes,
                                   seed=ev.seed, fresh_episodes=ev.search_fresh, env_id=cell.env)
        data = {k: v for k, v in result.to_dict().items() if k != "history"}
        files[SEARCH_FILE] = json.dumps(data, indent=2, sort_keys=True) + "\n"
    return files


def write_cell(cells_dir: Path, cell: Cell, agent: Any, table: Any, seconds: float,
               extras: dict[str, str] | None = None, resumed_from: int = 0) -> None:
    """Stage the run folder + evaluation rows (+ set files) + marker, then rename the folder into place."""

    with runs.staged_folder(cells_dir / cell.cell_id, prefix=f"{STAGING_PREFIX}{cell.cell_id}-") as staging:
        agent.save(staging)
        runs.atomic_write_text(staging / EVALUATION_FILE, table.to_csv(index=False))
        for name, text in (extras or {}).items():
            runs.atomic_write_text(staging / name, text)
        runs.atomic_write_json(staging / CELL_FILE, cell.to_json())
        # seconds: this process's time on the cell; resumed_from: the env step its checkpoint held.
        runs.atomic_write_json(staging / MARKER, {"rows": len(table), "seconds": round(seconds, 3),
                                                   "resumed_from": resumed_from,
                                                   "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")})


def write_error(cells_dir: Path, cell_id: str, text: str) -> None:

    folder = cells_dir / cell_id
    if folder.exists() and is_complete(folder):
        return
    runs.atomic_write_text(folder / ERROR_FILE, text)


def partial_folder(cells_dir: Path, cell_id: str) -> Path:
    """Where a host cell trains and keeps its checkpoint until it is complete."""
    return cells_dir / f"{PARTIAL_PREFIX}{cell_id}"


def _cell_agent(cell: Cell, checkpoint: Path):
    """The cell's agent: resumed from its checkpoint if one exists (checked to be this cell's run),
    otherwise fresh. A corrupted checkpoint raises: the cell fails, it is not restarted from zero."""

    cls = agent_class(cell.algo)
    agent = cls(cell.env, alpha=cell.alpha, penalize=cell.penalize, seed=cell.seed, config=cell.config,
                risk=_risk(cell), randomize=cell.randomize, **cell.overrides)
    if not checkpoint.exists():
        return agent
    _, meta = read_checkpoint(checkpoint)
    mismatch = identity_mismatch(meta.get("run", {}), agent.describe(), RUN_IDENTITY_KEYS)
    if mismatch:
        raise CheckpointError(f"checkpoint {checkpoint} is not of this cell ({mismatch}); "
                              "delete it to train the cell from step 0")
    resumed = cls.from_checkpoint(checkpoint)
    resumed.config_name = agent.config_name
    return resumed


def _host_cell(cell: Cell, cells_dir: Path, checkpoint_every: int | None):

    partial = partial_folder(cells_dir, cell.cell_id)
    agent = _cell_agent(cell, partial / CHECKPOINT_FILE)
    resumed_from = agent.num_timesteps
    partial.mkdir(exist_ok=True)
    agent.learn(cell.steps, log_dir=partial, checkpoint_every=checkpoint_every)
    ev = cell.evaluation
    table = evaluate_robustness(agent, cell.env, ev.param, list(ev.values), episodes=ev.episodes, seed=ev.seed)
    return agent, table, resumed_from


def _fast_unit(unit: WorkUnit, cells_path: Path, started: float) -> list[dict[str, Any]]:
    """A fast unit's cells trained as one vmapped program and evaluated in another."""
    cells, first = unit.cells, unit.cells[0]
    partial = partial_folder(cells_path, first.cell_id)
    partial.mkdir(exist_ok=True)
    result = train_many(first.algo, first.env, first.config,
                        agents=[AgentSpec(c.seed, c.alpha, c.penalize) for c in cells],
                        total_timesteps=first.steps, risk=_risk(first), randomize=first.randomize,
                        checkpoint=partial / CHECKPOINT_FILE,
                        checkpoint_every=unit.checkpoint_every or DEFAULT_CHECKPOINT_EVERY, **first.overrides)
    ev = first.evaluation
    agents = [result.to_agent(index) for index in range(len(cells))]
    if is_perturbation(ev.param):  # perturbed episodes run on the Gymnasium loop, agent by agent
        table = pd.concat([evaluate_robustness(agent, first.env, ev.param, list(ev.values), episodes=ev.episodes,
                                               seed=ev.seed) for agent in agents], ignore_index=True)
    else:
        table = evaluate_many(result, ev.param, list(ev.values), episodes=ev.episodes, seed=ev.seed)
    seconds = (time.perf_counter() - started) / len(cells)
    statuses = []
    for index, cell in enumerate(cells):
        if is_complete(cells_path / cell.cell_id):
            continue
        agent = agents[index]
        agent.config_name = cell.config
        # A unit's cells differ in seed, and with ``batch: entry`` in α and penalize too.
        mine = (table["seed"] == cell.seed) & (table["alpha"] == cell.alpha) & (table["penalize"] == cell.penalize)
        rows = table[mine].reset_index(drop=True)
        write_cell(cells_path, cell, agent, rows, seconds, set_outputs(agent, cell), int(result.resumed_from[index]))
        statuses.append({"cell_id": cell.cell_id, "ok": True, "seconds": seconds})
    shutil.rmtree(partial, ignore_errors=True)
    return statuses


def run_unit(unit: WorkUnit, cells_dir: str) -> list[dict[str, Any]]:
    """Train and evaluate a unit's cells; write their folders. Returns one status per cell.

    Never raises for a failing cell: the error (with its traceback) goes to ``cells/<id>/error.txt``
    and the status, so one bad cell does not stop the sweep. Cells already complete are not
    rewritten (a unit is rerun whole after a crash so that its vmapped batch, hence its numbers,
    stay the same).
    """
    cells_path = Path(cells_dir)
    statuses: list[dict[str, Any]] = []
    started = time.perf_counter()
    try:
        if unit.kind == "fast":
            statuses = _fast_unit(unit, cells_path, started)
        else:
            (cell,) = unit.cells
            agent, table, resumed_from = _host_cell(cell, cells_path, unit.checkpoint_every)
            extras = set_outputs(agent, cell)
            seconds = time.perf_counter() - started
            write_cell(cells_path, cell, agent, table, seconds, extras, resumed_from)
            shutil.rmtree(partial_folder(cells_path, cell.cell_id), ignore_errors=True)
            statuses.append({"cell_id": cell.cell_id, "ok": True, "seconds": seconds})
    except Exception as exc:  # recorded, the sweep goes on
        text = traceback.format_exc()
        message = " ".join(f"{type(exc).__name__}: {exc}".split())
        done = {s["cell_id"] for s in statuses}
        for cell_id in unit.cell_ids:
            if cell_id in done or is_complete(cells_path / cell_id):
                continue
            write_error(cells_path, cell_id, text)
            statuses.append({"cell_id": cell_id, "ok": False, "error": message,
                             "seconds": time.perf_counter() - started})
    return statuses


def run_unit_in_worker(unit: WorkUnit, cells_dir: str) -> list[dict[str, Any]]:
    """:func:`run_unit` in a pool's worker process: stopped by a signal (the cell's checkpoint
    written first), the process exits with 130 / 143 rather than take the next unit."""

    try:
        return run_unit(unit, cells_dir)
    except signals.Interrupted as exc:
        sys.stderr.flush()
        os._exit(exc.exit_code)


__all__ = ["MARKER", "UNIT_KINDS", "WORKER_ENV", "WorkUnit", "configure_worker", "is_complete", "run_unit", "run_unit_in_worker"]
