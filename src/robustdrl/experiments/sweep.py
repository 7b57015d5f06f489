"""Run an experiment: expand its cells, group them into work units, run the units on an executor,
and rebuild one tidy results table from the finished cell folders.

Layout of ``--out`` (``results/NAME``)::

    experiment.json          the normalised experiment (a rerun with a different one is refused)
    cells/<cell_id>/         one run folder per cell: config.json, model.safetensors, metrics.csv,
                             evaluation.csv, cell.json and the completion marker complete.json
    cells/<cell_id>/error.txt  instead, for a cell that failed (retried on the next run)
    results.csv, results.parquet   every finished cell's rows + cell_id, in the experiment's order
    failures.csv             cell_id, error for the cells that failed in the latest run

Why the results table is *rebuilt* from the cell folders rather than appended to: a sweep killed
at any moment then never leaves duplicate or half-written rows, and a rerun that skips finished
cells yields the same table as one uninterrupted run.
"""

from __future__ import annotations

import csv
import fcntl
import fnmatch
import io
import json
import os
import shutil
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robustdrl import runs, signals
from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import RESULT_COLUMNS, with_risk_column
from robustdrl.experiments.spec import Cell, Experiment, load_experiment
from robustdrl.experiments.worker import (
    CELL_FILE,
    EVALUATION_FILE,
    PARTIAL_PREFIX,
    SEARCH_FILE,
    SET_FILE,
    STAGING_PREFIX,
    WORKER_ENV,
    WorkUnit,
    configure_worker,
    is_complete,
    run_unit,
    run_unit_in_worker,
    write_error,
)
from robustdrl.loops import takes_fast_path
from robustdrl.randomize import make_randomization
from robustdrl.validation import check_int

EXECUTORS = ("local", "ray", "inline")  # where the units run: run_local, run_ray, run_inline
EXPERIMENT_FILE = "experiment.json"
RESULTS_CSV = "results.csv"
RESULTS_PARQUET = "results.parquet"
SET_RESULTS_CSV = "set_results.csv"  # with evaluation.set: every cell's set-grid rows + cell_id
SEARCH_CSV = "search.csv"  # with evaluation.search: one row per cell
FAILURES_CSV = "failures.csv"
LOCK_FILE = ".lock"
SIGNAL_POLL_S = 0.25  # how often the driver looks for SIGINT/SIGTERM while cells run
WORKER_GRACE_S = 60.0  # how long stopped workers may take to write their checkpoints
REBUILD_EVERY_S = 30.0


@dataclass
class SweepSummary:
    """What a sweep did: cell counts, the failures (cell_id -> one-line error) and where things are."""

    out: Path
    cells: int
    skipped: int  # already complete before this run
    completed: int  # finished by this run
    failures: dict[str, str] = field(default_factory=dict)
    seconds: float = 0.0
    rows: int = 0

    @property
    def ok(self) -> bool:
        return not self.failures


# ----------------------------------------------------------------------------------------------
# Work units
# ----------------------------------------------------------------------------------------------


def build_units(cells: list[Cell], checkpoint_every: int | None = None) -> list[WorkUnit]:
    """Deterministic work units, in the cells' order: fast-path cells grouped over seeds by
    (env, algo, config, label, steps, overrides, risk, α, penalize, randomisation, loop), or with
    ``batch: entry`` over α and penalize as well; every other cell alone.

    The grouping depends only on the experiment, never on the executor or on which cells are already
    finished, so a cell is always trained in the same vmapped batch and gives the same numbers.
    """
    order: list[tuple | int] = []
    groups: dict[tuple | int, list[Cell]] = {}
    for index, cell in enumerate(cells):
        key: tuple | int = index  # a host cell alone
        if takes_fast_path(cell.algo, cell.env, cell.loop):  # the training rule (robustdrl.loops)
            per_cell = () if cell.batch == "entry" else (cell.alpha, cell.penalize)
            key = (cell.env, cell.algo, cell.config, cell.label, cell.steps,
                   json.dumps(cell.overrides, sort_keys=True), cell.risk, *per_cell,
                   json.dumps(cell.randomize, sort_keys=True), cell.loop, cell.batch)
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append(cell)
    return [WorkUnit("host" if isinstance(key, int) else "fast", tuple(groups[key]), checkpoint_every)
            for key in order]


# ----------------------------------------------------------------------------------------------
# Executors: each yields the statuses of every unit as it finishes
# ----------------------------------------------------------------------------------------------


def _die_with_parent(parent: int) -> None:
    """Linux: the kernel SIGKILLs this worker when the driver dies, even by SIGKILL, so no orphan
    keeps writing into the sweep folder behind a rerun's back."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            return
    if os.getppid() != parent:  # the driver died before prctl took effect
        os._exit(1)


def _init_local_worker(counter: Any, pin: bool, parent: int) -> None:

    _die_with_parent(parent)
    signals.install()  # the driver forwards SIGINT/SIGTERM: stop at the next safe point
    core = None
    if pin:
        with counter.get_lock():
            core = counter.value
            counter.value += 1
    configure_worker(core)


def _unit_failure(unit: WorkUnit, cells_dir: Path, message: str) -> list[dict[str, Any]]:

    statuses = []
    for cell_id in unit.cell_ids:
        if is_complete(cells_dir / cell_id):
            continue
        write_error(cells_dir, cell_id, message + "\n")
        statuses.append({"cell_id": cell_id, "ok": False, "error": message})
    return statuses


def run_local(units: list[WorkUnit], cells_dir: Path, workers: int) -> Iterator[list[dict[str, Any]]]:
    """A ``spawn`` process pool of ``workers`` single-threaded XLA processes, one core each when
    there are no more workers than cores (docs/design.md §5)."""
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    pin = 1 < workers <= cores
    counter = context.Value("i", 0)
    with ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_init_local_worker,
                             initargs=(counter, pin, os.getpid())) as pool:
        futures = {pool.submit(run_unit_in_worker, unit, str(cells_dir)): unit for unit in units}
        try:
            while futures:
                done, _ = wait(futures, timeout=SIGNAL_POLL_S, return_when=FIRST_COMPLETED)
                if signals.requested() is not None:
                    _stop_local_workers(pool, signals.requested())
                    signals.check()
                for future in done:
                    unit = futures.pop(future)
                    try:
                        yield future.result()
                    except BrokenProcessPool:
                        yield _unit_failure(unit, cells_dir, "the worker process died (killed or crashed); rerun to retry")
                    except Exception as exc:  # a unit that could not even be sent or run
                        yield _unit_failure(unit, cells_dir, " ".join(f"{type(exc).__name__}: {exc}".split()))
        except BaseException:
            for future in futures:
                future.cancel()
            raise


def _stop_local_workers(pool: Any, signum: int) -> None:
    """Forward the signal to every worker (each stops at its next safe point, writing a checkpoint
    where it has one), give them ``WORKER_GRACE_S`` to do so, then kill what is left."""
    processes = list(getattr(pool, "_processes", {}).values())
    for process in processes:
        try:
            os.kill(process.pid, signum)
        except (OSError, TypeError):
            pass
    deadline = time.monotonic() + WORKER_GRACE_S
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
    for process in processes:
        if process.is_alive():
            process.kill()
            process.join(5)
    pool.shutdown(wait=False, cancel_futures=True)


def run_inline(units: list[WorkUnit], cells_dir: Path) -> Iterator[list[dict[str, Any]]]:
    """Every unit in this process, one after another: no worker to start, for small sweeps and
    debugging. The cells run with this process's XLA threads, not a worker's single thread, so
    their last float bits can differ from a pool's."""

    for unit in units:
        yield run_unit(unit, str(cells_dir))


def run_ray(units: list[WorkUnit], cells_dir: Path, workers: int,
            address: str | None) -> Iterator[list[dict[str, Any]]]:
    """The same units as Ray tasks (one CPU each), on the cluster at ``address`` or on a local Ray
    instance with ``workers`` CPUs. On a cluster, ``--out`` must be on a filesystem every node sees
    (cells come back as files) and every node needs robustdrl installed."""
    try:
        import ray
    except ImportError:
        raise InvalidInputError("--executor ray needs Ray: pip install 'robustdrl[ray]'") from None

    started_here = not ray.is_initialized()
    if started_here:
        if address:
            ray.init(address=address, logging_level="ERROR", log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, logging_level="ERROR", log_to_driver=False)
    try:
        task = ray.remote(num_cpus=1, max_retries=0)(run_unit).options(runtime_env={"env_vars": dict(WORKER_ENV)})
        refs = {task.remote(unit, str(cells_dir)): unit for unit in units}
        while refs:
            ready, _ = ray.wait(list(refs), num_returns=1, timeout=SIGNAL_POLL_S)
            if signals.requested() is not None:
                for ref in refs:  # tasks cannot checkpoint on the way out: they resume from the last one
                    ray.cancel(ref, force=True)
                signals.check()
            for ref in ready:
                unit = refs.pop(ref)
                try:
                    yield ray.get(ref)
                except Exception as exc:  # the task's worker died, or Ray could not run it
                    yield _unit_failure(unit, cells_dir, " ".join(f"{type(exc).__name__}: {exc}".split())[:2000])
    finally:
        if started_here:
            ray.shutdown()


# ----------------------------------------------------------------------------------------------
# Results
# ----------------------------------------------------------------------------------------------


def read_cell_rows(folder: Path):
    import pandas as pd

    table = pd.read_csv(folder / EVALUATION_FILE, keep_default_na=False, na_values=["", "nan", "NaN"],
                        dtype={"env": str, "algo": str, "penalize": str, "param": str})
    return table


def rebuild_results(experiment: Experiment, out: Path) -> int:
    """Write results.csv and results.parquet (and set_results.csv, search.csv) from the complete
    cell folders; returns the row count."""
    cells = experiment.cells()
    # Sweeps with domain-randomised cells add the training distribution ("" for fixed physics).
    return _write_tables(cells, experiment.evaluation.set_name, out, randomised=any(c.randomize for c in cells))


def rebuild_tables(out: str | Path) -> int:
    """results.csv, results.parquet and set_results.csv (derived copies of the cells' rows, which a
    repository need not keep) rebuilt from a sweep folder's experiment.json and complete cells."""
    out = Path(out)
    try:
        spec = json.loads((out / EXPERIMENT_FILE).read_text(encoding="utf-8"))
        cells = [Cell.from_json(json.loads((out / "cells" / cell_id / CELL_FILE).read_text(encoding="utf-8")))
                 for cell_id in spec["cells"] if is_complete(out / "cells" / cell_id)]
        set_name = spec["evaluation"].get("set_name")
        # From the entries, as rebuild_results decides it from every cell, finished or not.
        randomised = any("randomize" in entry for entry in spec["algos"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InvalidInputError(f"sweep folder {out}: cannot rebuild its tables from experiment.json and the cells "
                                f"({type(exc).__name__}: {' '.join(str(exc).split())})") from None
    return _write_tables(cells, set_name, out, randomised)


def _write_tables(cells: list[Cell], set_name: str | None, out: Path, randomised: bool) -> int:
    import pandas as pd

    columns = [*RESULT_COLUMNS, *(["randomize"] if randomised else []), "cell_id"]
    frames = []
    for cell in cells:
        folder = out / "cells" / cell.cell_id
        if is_complete(folder):
            table = with_risk_column(read_cell_rows(folder))
            table["randomize"] = _randomize_text(cell)
            table["cell_id"] = cell.cell_id
            frames.append(table[columns])
    if frames:
        table = pd.concat(frames, ignore_index=True)
    else:
        table = pd.DataFrame({c: pd.Series(dtype=object) for c in columns})
    runs.atomic_write_text(out / RESULTS_CSV, table.to_csv(index=False))
    buffer = io.BytesIO()
    table.to_parquet(buffer, index=False)
    runs.atomic_write_bytes(out / RESULTS_PARQUET, buffer.getvalue())
    rebuild_set_results(cells, set_name, out)
    return len(table)


def _search_row(cell: Cell, data: dict[str, Any]) -> dict[str, Any]:
    row: dict[str, Any] = {"cell_id": cell.cell_id, "env": cell.env, "algo": cell.algo, "alpha": cell.alpha,
                           "penalize": cell.penalize, "seed": cell.seed, "set": data["set_name"]}
    row.update({f"found_{k}": v for k, v in data["params"].items()})
    row.update({key: data[key] for key in ("search_mean", "fresh_mean", "episodes", "episodes_to_best", "grid_points",
                                           "grid_episodes", "grid_mean", "grid_fresh_mean", "fresh_episodes")})
    row["fresh_ci_low"], row["fresh_ci_high"] = data["fresh_ci"]
    row.update({f"grid_{k}": v for k, v in data["grid_params"].items()})
    row["grid_fresh_ci_low"], row["grid_fresh_ci_high"] = data["grid_fresh_ci"]
    row["risk"] = cell.risk  # last, as in the results tables
    row["randomize"] = _randomize_text(cell)
    return row


def _randomize_text(cell: Cell) -> str:
    """The cell's training distribution as the tables show it: a named set by its name
    ("hopper-2d"), any other box by its bounds ("pole_length=0.5:2"); "" for fixed physics."""

    if not cell.randomize:
        return ""
    if isinstance(cell.randomize, str):
        return cell.randomize  # a named uncertainty set (the file's checks have found it)
    return make_randomization(cell.randomize, None).describe()


def rebuild_set_results(cells: list[Cell], set_name: str | None, out: Path) -> None:
    """set_results.csv and search.csv from the complete cells that have them (none: no file)."""
    import pandas as pd

    if set_name is None:
        return
    frames, searches = [], []
    for cell in cells:
        folder = out / "cells" / cell.cell_id
        if not is_complete(folder):
            continue
        if (folder / SET_FILE).is_file():
            frames.append(pd.read_csv(folder / SET_FILE, dtype={"algo": str, "penalize": str})
                          .assign(randomize=_randomize_text(cell), cell_id=cell.cell_id))
        if (folder / SEARCH_FILE).is_file():
            searches.append(_search_row(cell, json.loads((folder / SEARCH_FILE).read_text())))
    if frames:
        runs.atomic_write_text(out / SET_RESULTS_CSV, pd.concat(frames, ignore_index=True).to_csv(index=False))
    if searches:
        runs.atomic_write_text(out / SEARCH_CSV, pd.DataFrame(searches).to_csv(index=False))


def write_failures(out: Path, failures: dict[str, str]) -> None:

    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(["cell_id", "error"])
    for cell_id, message in failures.items():
        writer.writerow([cell_id, message])
    runs.atomic_write_text(out / FAILURES_CSV, buffer.getvalue())


# ----------------------------------------------------------------------------------------------
# The driver
# ----------------------------------------------------------------------------------------------


def _prepare_out(experiment: Experiment, out: Path) -> None:

    spec = json.loads(json.dumps(experiment.to_json()))
    target = out / EXPERIMENT_FILE
    if target.is_file():
        try:
            existing = json.loads(target.read_text())
        except (OSError, ValueError):
            raise InvalidInputError(f"--out {out}: {EXPERIMENT_FILE} is unreadable; choose another --out") from None
        if existing != spec:
            raise InvalidInputError(
                f"--out {out} holds results of a different experiment ({existing.get('name')!r}"
                f"{', quick' if existing.get('quick') else ''}); choose another --out or remove it")
    else:
        if any(p.name not in (LOCK_FILE, "cells") for p in out.iterdir()):
            raise InvalidInputError(f"--out {out} is not empty and holds no {EXPERIMENT_FILE}; choose another --out")
        runs.atomic_write_json(target, spec)


def _unit_order(unit: WorkUnit) -> int:
    return min(cell.seed for cell in unit.cells)


def select_cells(experiment: Experiment, only: Sequence[str] = ()) -> list[Cell]:
    """The cells whose id matches one of the ``fnmatch`` patterns ``only`` (all cells when empty)."""
    cells = experiment.cells()
    if isinstance(only, str):
        only = (only,)
    if not only:
        return cells
    for pattern in only:
        if not any(fnmatch.fnmatchcase(c.cell_id, pattern) for c in cells):
            raise InvalidInputError(f"--only {pattern!r} matches no cell of {experiment.name!r}; "
                                    f"cell ids look like {cells[0].cell_id!r}")
    return [c for c in cells if any(fnmatch.fnmatchcase(c.cell_id, p) for p in only)]


def pending_cells(experiment: Experiment, out: str | Path, only: Sequence[str] = ()) -> list[Cell]:
    """The cells of ``experiment`` not finished in ``out``, in the order the sweep runs them
    (seed-major: a sweep stopped part-way has whole seeds of every variant)."""
    cells_dir = Path(out) / "cells"
    todo = [c for c in select_cells(experiment, only) if not is_complete(cells_dir / c.cell_id)]
    return sorted(todo, key=lambda c: c.seed)


def _discard_incomplete(experiment: Experiment, cells_dir: Path) -> None:
    """Staging folders and cells without a valid marker come from a killed or failed run: rerun them.
    Checkpoints of unfinished cells (``.partial-*``) stay: the rerun resumes them."""
    cells_dir.mkdir(parents=True, exist_ok=True)
    for path in cells_dir.iterdir():
        if path.name.startswith(PARTIAL_PREFIX):
            continue
        if path.name.startswith(STAGING_PREFIX) or (path.is_dir() and not is_complete(path)):
            shutil.rmtree(path, ignore_errors=True)


def _collect_statuses(runner: Iterator[list[dict[str, Any]]], summary: SweepSummary, bar: Any,
                      on_unit: Callable[[list[dict[str, Any]]], None] | None, rebuild: Callable[[], Any]) -> None:
    """Count each finished unit's statuses into ``summary``; results.csv rebuilt every few minutes."""
    last_rebuild = time.perf_counter()
    for statuses in runner:
        for status in statuses:
            if status["ok"]:
                summary.completed += 1
            else:
                summary.failures[status["cell_id"]] = status.get("error", "failed")
        if bar is not None:
            bar.update(len(statuses))
            bar.set_postfix(failed=len(summary.failures), refresh=False)
        if on_unit is not None:
            on_unit(statuses)
        if time.perf_counter() - last_rebuild > REBUILD_EVERY_S:
            rebuild()
            last_rebuild = time.perf_counter()


def _remove_staging(cells_dir: Path) -> None:
    """Staging folders of cells a stopped worker was writing (their checkpoints stay)."""
    for path in cells_dir.glob(f"{STAGING_PREFIX}*"):
        shutil.rmtree(path, ignore_errors=True)


def run_sweep(
    experiment: Experiment | str | Path,
    out: str | Path,
    executor: str = "local",
    workers: int | None = None,
    address: str | None = None,
    quick: bool = False,
    tier: str | None = None,
    progress: bool = True,
    on_unit: Callable[[list[dict[str, Any]]], None] | None = None,
    only: Sequence[str] = (),
) -> SweepSummary:
    """Train and evaluate every cell of ``experiment`` not already finished in ``out``.

    Args:
      experiment: an :class:`Experiment` or a path / shipped name for :func:`load_experiment`.
      out: the sweep folder (created); rerunning with the same experiment resumes it.
      executor: ``local`` (a spawn process pool), ``ray``, or ``inline`` (this process, unit after
        unit: no workers to start; for small sweeps and debugging).
      workers: processes (local) or CPUs of a local Ray instance; default min(2, cpu count).
      address: a Ray cluster address (``ray`` executor only).
      quick: with a path, load the file's ``quick:`` version.
      tier: with a path, load the file's named tier (``tiers:``).
      progress: show a progress bar on stderr.
      on_unit: called with the statuses of each finished unit (for callers that report progress).
      only: cell-id patterns (``fnmatch``, e.g. ``*__s2``): run only the matching cells, leaving
        the others pending, to share one sweep among machines whose ``cells/`` folders are then
        copied together. The folder still belongs to the whole experiment.

    Returns a :class:`SweepSummary`; failing cells are recorded there, in ``failures.csv`` and in
    ``cells/<id>/error.txt``, never raised. Bad input raises :class:`InvalidInputError` before
    anything is written.
    """
    workers = _check_executor(executor, workers, address)
    if not isinstance(experiment, Experiment):
        experiment = load_experiment(experiment, quick=quick, tier=tier)
    selected = select_cells(experiment, only)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"--out {out} exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)

    started = time.perf_counter()
    with open(out / LOCK_FILE, "w") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            raise InvalidInputError(f"--out {out} is in use by another running sweep") from None
        _prepare_out(experiment, out)
        cells_dir = out / "cells"
        _discard_incomplete(experiment, cells_dir)
        units, summary, todo = _plan(experiment, out, selected)
        bar = _sweep_bar(progress, todo, experiment.name)
        try:
            if units:
                runner = (run_local(units, cells_dir, workers) if executor == "local"
                          else run_inline(units, cells_dir) if executor == "inline"
                          else run_ray(units, cells_dir, workers, address))
                _run_units(runner, experiment, out, summary, bar, on_unit, executor)
        finally:
            if bar is not None:
                bar.close()
        summary.rows = rebuild_results(experiment, out)
        write_failures(out, summary.failures)
        summary.seconds = time.perf_counter() - started
    return summary


def _check_executor(executor: str, workers: int | None, address: str | None) -> int:
    """The number of workers (default min(2, usable cores)); a bad executor, worker count or address is refused."""
    if executor not in EXECUTORS:
        raise InvalidInputError(f"--executor must be one of {', '.join(EXECUTORS)}; got {executor!r}")
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    if workers is None:
        workers = min(2, cores)
    workers = check_int(workers, "--workers", 1)
    if address is not None and executor != "ray":
        raise InvalidInputError("--address is for --executor ray")
    if executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise InvalidInputError("--executor ray needs Ray: pip install 'robustdrl[ray]'") from None
    return workers


def _plan(experiment: Experiment, out: Path, selected: list[Cell]) -> tuple[list[WorkUnit], SweepSummary, int]:
    """The units still to run (those with an unfinished selected cell), seed-major, the summary so
    far and the number of cells to run."""
    cells_dir = out / "cells"
    cells = experiment.cells()
    finished = {c.cell_id for c in cells if is_complete(cells_dir / c.cell_id)}
    units = [u for u in build_units(selected, experiment.checkpoint_every) if set(u.cell_ids) - set(finished)]
    # Seed-major order (stable): a sweep stopped part-way has whole seeds of every variant
    # rather than every seed of the first variants. Units are independent, so the order
    # changes no cell's numbers.
    units.sort(key=_unit_order)
    todo = sum(1 for u in units for cell_id in u.cell_ids if cell_id not in finished)
    return units, SweepSummary(out, len(cells), len(finished), 0), todo


def _sweep_bar(progress: bool, todo: int, name: str) -> Any:
    if not progress:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=todo, desc=f"sweep {name}", unit="cell", file=sys.stderr, dynamic_ncols=True, smoothing=0.0)


def _run_units(runner: Iterator[list[dict[str, Any]]], experiment: Experiment, out: Path, summary: SweepSummary,
               bar: Any, on_unit: Callable[[list[dict[str, Any]]], None] | None, executor: str) -> None:
    """Collect the units' statuses as they finish. On a signal, the workers have stopped
    (checkpointing on either signal): finished cells stay, nothing half-written is left, and the
    interruption goes on up. A broken executor (not a cell) keeps what finished and says what happened."""
    cells_dir = out / "cells"
    try:
        with signals.stop_on_signals():
            _collect_statuses(runner, summary, bar, on_unit, lambda: rebuild_results(experiment, out))
    except signals.Interrupted as exc:
        _remove_staging(cells_dir)
        rebuild_results(experiment, out)
        write_failures(out, summary.failures)
        exc.checkpoint = exc.checkpoint or cells_dir
        raise
    except Exception:
        rebuild_results(experiment, out)
        raise RuntimeError(f"the {executor} executor failed:\n{traceback.format_exc()}") from None

__all__ = ["EXECUTORS", "SweepSummary", "build_units", "pending_cells", "select_cells", "rebuild_results", "run_inline", "run_local", "run_ray", "run_sweep"]
