"""``robustdrl report RESULTS_DIR``: a sweep's figures and tables, with statistics across seeds.

A sweep folder holds ``results.csv`` (tidy evaluation rows: env, algo, alpha, penalize, seed, param,
value, episode, return, length, risk, cell_id; a table without ``risk`` is all mean − α·std, and
``alpha`` is the parameter of the row's measure), ``experiment.json`` and one run folder per cell
under ``cells/<cell_id>/`` (``config.json``, ``metrics.csv``). Rows of another measure than
mean − α·std are curves and table rows of their own (``cvar β=0.25``), judged against α = 0. The
report goes to ``RESULTS_DIR/report/``:

    robustness.{png,pdf}             return against the perturbed parameter (the paper's figure)
    robustness_normalized.{png,pdf}  the same, each curve divided by its largest mean in absolute value
                                     (for negative returns, that is its worst point)
    mean_performance.{png,pdf}       mean return over the grid against α (mean − α·std rows), IQM over seeds
    ablation.{png,pdf}               QR-DQN penalize train / test / both at one α (if the sweep has it)
    training_curves.{png,pdf}        episode return against env step, mean over seeds, 95% CI over seeds
    set_heatmap.{png,pdf}            mean return over a 2-parameter uncertainty set (evaluation.set)
    set_summary.csv                  worst case and average over that set's grid per agent, normalised
    summary.csv                      the numbers of the tables below
    per_seed.csv                     nominal / worst-case / grid-mean return of every seed
    verdicts.csv                     every comparison behind the verdicts (robustdrl.compare)
    report.md                        tables and the "does the penalty buy robustness" verdicts

Why these statistics: the paper reports single runs; the unit of replication is the *training
seed*, so every number here is first reduced per seed (mean over that seed's episodes at each grid
value), then summarised over seeds by the interquartile mean (IQM, ``scipy.stats.trim_mean(x,
0.25)``: robust to one diverged seed, as rliable recommends) with a 95 % percentile-bootstrap CI
over seeds from 5 seeds on, and the seeds' range (so named) below that. A seed's worst case over
the grid is chosen on half its episodes and scored on the other half
(:func:`robustdrl.compare.cross_fitted_min`); the in-sample minimum is kept beside it. Verdicts
come from tests of differences (:mod:`robustdrl.compare`): every α against α = 0, and every α
against each baseline, each a family Holm-adjusted within itself. Every file is written
atomically (temporary name, then rename).
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from robustdrl.agents.base import agent_class
from robustdrl.compare import MIN_CI_SEEDS, Family, compare, cross_fitted_min, seed_interval
from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import coordinate_columns, with_risk_column
from robustdrl.experiments.spec import load_experiment
from robustdrl.experiments.sweep import rebuild_tables
from robustdrl.plots import nominal_value, plot_heatmap, plot_robustness, read_results
from robustdrl.protocol import grid_scores, interval_note, protocol_summary, summary_markdown
from robustdrl.risk import DEFAULT_RISK, risk_label
from robustdrl.runs import atomic_write_bytes, atomic_write_text
from robustdrl.stats import iqm, iqm_ci, seed_band  # noqa: F401 (iqm, iqm_ci: re-exported)

REPORT_COLUMNS = ["env", "algo", "alpha", "penalize", "seed", "param", "value", "return"]
METRICS_COLUMNS = ["step", "episode_return"]
CURVE_KEYS = ["env", "algo", "alpha", "risk", "penalize", "randomize", "param"]
STAT_NAMES = ("nominal", "worst", "worst_in_sample", "grid_mean")
ABLATION_MODES = ("train", "test", "both")


# ----------------------------------------------------------------------------------------------
# Statistics
# ----------------------------------------------------------------------------------------------


def nominal_grid_value(env: str, param: str, values: np.ndarray) -> float:
    """The grid value closest to the parameter's nominal (training) value (0 for an action or
    observation perturbation); the middle one if unknown."""

    grid = np.unique(np.asarray(values, np.float64))
    target = nominal_value(str(env), str(param))
    if target is None:
        return float(grid[len(grid) // 2])
    return float(grid[int(np.argmin(np.abs(grid - target)))])


def per_seed_stats(table: pd.DataFrame) -> pd.DataFrame:
    """One row per (env, algo, alpha, penalize, param, seed): nominal, worst and grid-mean return.

    Each is computed on that seed's curve (mean over its episodes at every grid value), so a seed
    counts once whatever its number of episodes. ``worst`` is the worst grid value's return scored
    on fresh episodes (chosen on the even-numbered episodes, scored on the odd ones, and the other
    way round; NaN with a single episode per value), ``worst_in_sample`` the minimum of the curve
    (biased low), ``worst_value`` where that minimum is.
    """
    folds = table.assign(fold=table["episode"].astype(int) % 2)
    point_means = (table.groupby([*CURVE_KEYS, "seed", "value"], dropna=False, sort=True)["return"]
                   .mean().reset_index(name="mean"))
    fold_means = folds.groupby([*CURVE_KEYS, "seed", "value", "fold"], dropna=False, sort=True)["return"].mean()
    rows = []
    for key, curve in point_means.groupby([*CURVE_KEYS, "seed"], dropna=False, sort=True):
        fields = dict(zip([*CURVE_KEYS, "seed"], key, strict=True))
        grid = curve["value"].to_numpy(np.float64)
        means = curve["mean"].to_numpy(np.float64)
        nominal_at = nominal_grid_value(fields["env"], fields["param"], grid)
        worst = int(np.argmin(means))
        rows.append({**fields, "nominal_value": nominal_at,
                     "nominal": float(means[grid == nominal_at][0]),
                     "worst": _fresh_worst(fold_means, key, grid), "worst_in_sample": float(means[worst]),
                     "worst_value": float(grid[worst]), "grid_mean": float(means.mean()), "values": len(grid)})
    return pd.DataFrame(rows)


def _fresh_worst(fold_means: pd.Series, key: tuple, grid: np.ndarray) -> float:
    """One seed's cross-fitted worst case over its curve (NaN where a value has one episode)."""
    try:
        folds = np.stack([[fold_means.loc[(*key, value, fold)] for value in grid] for fold in (0, 1)])
    except KeyError:
        return math.nan
    return cross_fitted_min(folds)[0]


def summary_table(seeds: pd.DataFrame) -> pd.DataFrame:
    """Per (env, algo, alpha, penalize, param): IQM over seeds of each per-seed statistic with its
    interval (``<stat>_low``, ``<stat>_high``; ``interval``: "ci", a 95% percentile bootstrap over
    seeds, or "range", the lowest and highest seed, below 5 seeds)."""
    rows = []
    for key, group in seeds.groupby(CURVE_KEYS, dropna=False, sort=True):
        row: dict[str, Any] = dict(zip(CURVE_KEYS, key, strict=True))
        row["seeds"] = len(group)
        row["nominal_value"] = float(group["nominal_value"].iloc[0])
        for name in STAT_NAMES:
            values = group[name].dropna().to_numpy(np.float64)
            if values.size == 0:
                row[f"{name}_iqm"] = row[f"{name}_low"] = row[f"{name}_high"] = math.nan
                continue
            interval = seed_interval(values, key=(key, name))
            row[f"{name}_iqm"], row[f"{name}_low"], row[f"{name}_high"] = interval.centre, interval.low, interval.high
            row["interval"] = interval.kind
        rows.append(row)
    return pd.DataFrame(rows)


# ----------------------------------------------------------------------------------------------
# Inputs
# ----------------------------------------------------------------------------------------------


def read_sweep_results(results_dir: str | os.PathLike) -> pd.DataFrame:
    """``results.csv`` checked for the columns the report needs; penalize filled as text. In a sweep
    folder (``experiment.json`` and its cells) it is rebuilt from the cells first when it is
    missing or older than a finished cell."""

    folder = Path(results_dir)
    if not folder.is_dir():
        raise InvalidInputError(f"results folder {folder} does not exist" if not folder.exists()
                                else f"results folder {folder} is not a folder")
    path = folder / "results.csv"
    if (folder / "experiment.json").is_file() and _tables_behind_cells(folder, path):
        # A sweep folder kept without its derived tables (as the repository keeps the studies), or
        # with a cell finished since they were written.
        rebuild_tables(folder)
    if not path.exists():
        raise InvalidInputError(f"results folder {folder} has no results.csv (run `robustdrl sweep` first)")
    table = read_results(path)
    missing = [c for c in REPORT_COLUMNS if c not in table.columns]
    if missing:
        raise InvalidInputError(f"results file {path} lacks column(s) {', '.join(missing)}; needs {', '.join(REPORT_COLUMNS)}")
    seeds = pd.to_numeric(table["seed"], errors="coerce")
    if seeds.isna().any():
        raise InvalidInputError(f"results file {path}: column seed holds a non-number (row {int(np.flatnonzero(seeds.isna())[0]) + 2})")
    table["seed"] = seeds.astype(np.int64)
    table["alpha"] = table["alpha"].fillna(0.0)
    table["penalize"] = table["penalize"].fillna("none").astype(str)
    table["risk"] = table["risk"].fillna(DEFAULT_RISK).astype(str)
    table["algo"] = table["algo"].astype(str)
    # A domain-randomised agent is reported as an algorithm of its own (an α-free baseline, like
    # PPO and SAC), named after its training distribution.
    randomised = table["randomize"] != ""
    table.loc[randomised, "algo"] = table.loc[randomised, "algo"] + " + DR " + table.loc[randomised, "randomize"]
    return table.drop(columns=["source"])


def _tables_behind_cells(folder: Path, table: Path) -> bool:
    """Whether ``table`` (or the set's table, where cells have set evaluations) is missing, older
    than a complete cell's marker, or lacks a complete cell of the experiment (a cell copied or
    moved in from another machine keeps its older marker)."""
    if not table.exists():
        return True
    markers = list(folder.glob("cells/*/complete.json"))
    if not (folder / "set_results.csv").exists() and any((m.parent / "set_evaluation.csv").is_file() for m in markers):
        return True
    written = table.stat().st_mtime
    if any(marker.stat().st_mtime > written for marker in markers):
        return True
    try:
        cells = set(json.loads((folder / "experiment.json").read_text(encoding="utf-8"))["cells"])
        built = set(pd.read_csv(table, usecols=["cell_id"], dtype=str)["cell_id"])
    except (OSError, ValueError, KeyError, TypeError):
        return False  # not a sweep's table: nothing to compare it with
    return bool({marker.parent.name for marker in markers} & cells - built)


def _cell_keys(table: pd.DataFrame, cells_dir: Path) -> dict[str, dict[str, Any]]:
    """cell_id -> (env, algo, alpha, penalize, seed): from results.csv, else the cell's config.json."""
    keys: dict[str, dict[str, Any]] = {}
    if "cell_id" in table.columns:
        for cell_id, group in table.groupby("cell_id", sort=True):
            first = group.iloc[0]
            keys[str(cell_id)] = {k: first[k] for k in ("env", "algo", "alpha", "risk", "penalize", "seed")}
    if cells_dir.is_dir():
        for folder in sorted(cells_dir.iterdir()):
            if folder.name in keys or folder.name.startswith(".") or not (folder / "config.json").is_file():
                continue
            try:
                info = json.loads((folder / "config.json").read_text())
                keys[folder.name] = {"env": info["env_id"], "algo": info["algo"], "alpha": float(info.get("alpha", 0.0)),
                                     "risk": str((info.get("config") or {}).get("risk", DEFAULT_RISK)),
                                     "penalize": str(info.get("penalize", "both")), "seed": int(info.get("seed", 0))}
            except (OSError, ValueError, KeyError, TypeError, AttributeError):
                continue
    return keys


def read_training_curves(table: pd.DataFrame, results_dir: Path) -> tuple[pd.DataFrame, list[str]]:
    """Every cell's metrics.csv (step, episode_return) with its keys; and the cells that had none."""
    cells_dir = results_dir / "cells"
    frames, skipped = [], []
    for cell_id, keys in _cell_keys(table, cells_dir).items():
        path = cells_dir / cell_id / "metrics.csv"
        try:
            metrics = pd.read_csv(path)
        except (OSError, pd.errors.EmptyDataError, pd.errors.ParserError, UnicodeDecodeError):
            skipped.append(cell_id)
            continue
        if any(c not in metrics.columns for c in METRICS_COLUMNS) or metrics.empty:
            skipped.append(cell_id)
            continue
        metrics = metrics[METRICS_COLUMNS].apply(pd.to_numeric, errors="coerce").dropna()
        frames.append(metrics.assign(cell_id=cell_id, **keys))
    curves = pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()
    return curves, skipped


# ----------------------------------------------------------------------------------------------
# Figures
# ----------------------------------------------------------------------------------------------


def _new_figure(panels: int, width: float = 5.0, height: float = 3.8):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ncols = min(3, panels)
    nrows = math.ceil(panels / ncols)
    fig = Figure(figsize=(width * ncols, height * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax in axes[panels:]:
        ax.set_visible(False)
    return fig, axes


def _save_figure(fig, stem: Path, data: pd.DataFrame | None = None) -> list[Path]:
    """PNG and PDF, each rendered in memory and renamed into place, and the data drawn as CSV."""

    if data is not None:
        atomic_write_text(stem.with_suffix(".csv"), data.to_csv(index=False, float_format="%.6g"))
    written = []
    for fmt in ("png", "pdf"):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=fmt, dpi=150)
        path = stem.with_suffix(f".{fmt}")
        atomic_write_bytes(path, buffer.getvalue())
        written.append(path)
    return written


def _robustness_figures(table: pd.DataFrame, stem: Path, normalize: bool) -> list[Path]:

    return [plot_robustness(table, stem.with_suffix(ext), normalize=normalize) for ext in (".png", ".pdf")]


def _label(algo: str, alpha: float, penalize: str, risk: str = DEFAULT_RISK) -> str:
    label = f"{algo} {risk_label(risk, alpha)}"
    penalised = alpha > 0 or risk != DEFAULT_RISK
    return label + (f" ({penalize})" if penalize not in ("both", "none") and penalised else "")


def _mean_std(frame: pd.DataFrame) -> pd.DataFrame:
    """The rows of mean − α·std runs (and of the α-free baselines): the ones with an α axis."""
    return frame[frame["risk"] == DEFAULT_RISK]


def _mean_performance_data(seeds: pd.DataFrame, baselines: set[str]) -> pd.DataFrame:
    """Per (env, param, algo, α): seeds, the IQM over seeds of the grid-mean return (as the tables
    give it) with its interval over seeds (what the mean-performance figure draws)."""
    seeds = _mean_std(seeds)
    seeds = seeds[~seeds["penalize"].isin(["train", "test"]) | (seeds["alpha"] == 0)]
    rows = []
    for key, group in seeds.groupby(["env", "param", "algo", "alpha"], sort=True, dropna=False):
        interval = seed_interval(group["grid_mean"].to_numpy(np.float64), key=key)
        rows.append({**dict(zip(["env", "param", "algo", "alpha"], key, strict=True)), "seeds": len(group),
                     "mean": interval.centre, "ci_low": interval.low, "ci_high": interval.high,
                     "interval": interval.kind, "baseline": key[2] in baselines})
    return pd.DataFrame(rows)


def _interval_axis_label(panel: pd.DataFrame) -> str:
    kinds = set(panel["interval"])
    what = ("95% CI over seeds" if kinds == {"ci"} else "range of the seeds" if kinds == {"range"}
            else f"95% CI over seeds; range below {MIN_CI_SEEDS} seeds")
    return f"mean return over the grid, IQM ({what})"


def _mean_performance_figure(seeds: pd.DataFrame, baselines: set[str], stem: Path) -> list[Path]:
    """Grid-mean return against α per algo (IQM over seeds with its interval over seeds: a 95% CI
    from 5 seeds on, the seeds' range below); α-free baselines as bands."""
    data = _mean_performance_data(seeds, baselines)
    panels = sorted(data.groupby(["env", "param"]).groups)
    fig, axes = _new_figure(len(panels))
    for ax, (env, param) in zip(axes, panels, strict=False):
        panel = data[(data["env"] == env) & (data["param"] == param)]
        alphas = sorted(panel.loc[~panel["baseline"], "alpha"].unique())
        for index, (algo, stats) in enumerate(panel.groupby("algo", sort=True)):
            color = f"C{index % 10}"
            if algo in baselines:
                row = stats.iloc[0]
                span = (min(alphas), max(alphas)) if alphas else (-0.5, 0.5)
                ax.axhline(row["mean"], color=color, linestyle="--", label=f"{algo} (no α), n={int(row['seeds'])}")
                ax.fill_between(span, row["ci_low"], row["ci_high"], color=color, alpha=0.15, linewidth=0)
            else:
                error = np.nan_to_num(np.stack([stats["mean"] - stats["ci_low"], stats["ci_high"] - stats["mean"]]))
                ax.errorbar(stats["alpha"], stats["mean"], yerr=error, marker="o", capsize=4, color=color,
                            label=f"{algo}, n={int(stats['seeds'].max())} seeds")
        ax.set_title(f"{env}: mean over the {param} grid")
        ax.set_xlabel("α")
        ax.set_ylabel(_interval_axis_label(panel))
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    return _save_figure(fig, stem, data)


def _ablation_rows(table: pd.DataFrame) -> tuple[pd.DataFrame, float] | None:
    """QR-DQN rows at the α > 0 that has the most penalize modes (at least 2), plus its α = 0 rows."""
    qr = _mean_std(table[table["algo"] == "qrdqn"])
    modes = qr[(qr["alpha"] > 0) & qr["penalize"].isin(ABLATION_MODES)].groupby("alpha")["penalize"].nunique()
    modes = modes[modes >= 2]
    if modes.empty:
        return None
    alpha = float(modes[modes == modes.max()].index.max())  # the most modes; ties: the largest α
    chosen = qr[((qr["alpha"] == alpha) & qr["penalize"].isin(ABLATION_MODES)) | (qr["alpha"] == 0)]
    return chosen, alpha


def _training_figure(curves: pd.DataFrame, baselines: set[str], stem: Path, points: int = 100,
                     window: int = 10) -> list[Path]:
    """Episode return against env step: each seed smoothed (rolling mean over ``window`` episodes)
    and interpolated onto a common step grid, then the mean over seeds and its 95% CI over seeds."""
    envs = sorted(curves["env"].unique())
    fig, axes = _new_figure(len(envs), width=6.0)
    drawn = []
    for ax, env in zip(axes, envs, strict=False):
        panel = curves[curves["env"] == env]
        for (algo, alpha, risk, penalize), group in panel.groupby(["algo", "alpha", "risk", "penalize"], sort=True):
            seeds = [g.sort_values("step") for _, g in group.groupby("cell_id")]
            end = min(float(g["step"].max()) for g in seeds)
            start = max(float(g["step"].min()) for g in seeds)
            if not end > start:
                continue
            steps = np.linspace(start, end, points)
            smoothed = np.stack([
                np.interp(steps, g["step"].to_numpy(np.float64),
                          g["episode_return"].rolling(window, min_periods=1).mean().to_numpy(np.float64))
                for g in seeds])
            mean, low, high = seed_band(smoothed, (env, algo, alpha, risk, penalize))
            name = str(algo) if algo in baselines else _label(algo, alpha, penalize, risk)
            (line,) = ax.plot(steps, mean, linewidth=1.5, label=f"{name}, n={len(seeds)}")
            ax.fill_between(steps, low, high, color=line.get_color(), alpha=0.15, linewidth=0)
            drawn.append(pd.DataFrame({"env": env, "algo": algo, "alpha": alpha, "risk": risk, "penalize": penalize,
                                       "seeds": len(seeds), "step": steps, "mean": mean, "ci_low": low, "ci_high": high}))
        ax.set_title(f"{env}: training")
        ax.set_xlabel("env step")
        ax.set_ylabel(f"episode return (rolling {window}, 95% CI over seeds)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="x-small")
    return _save_figure(fig, stem, pd.concat(drawn, ignore_index=True) if drawn else None)


# ----------------------------------------------------------------------------------------------
# Uncertainty sets (evaluation.set and evaluation.search)
# ----------------------------------------------------------------------------------------------

# What identifies an agent in the set and search tables: a domain-randomised agent is not its
# fixed-physics namesake.
AGENT_KEYS = ["env", "algo", "alpha", "risk", "penalize", "randomize"]


def _with_agent_keys(table: pd.DataFrame) -> pd.DataFrame:
    """``penalize`` and ``randomize`` filled ("none", ""), the latter added to tables written without it."""
    table["penalize"] = table["penalize"].astype(object).fillna("none")
    table["randomize"] = table["randomize"].astype(object).fillna("").astype(str) if "randomize" in table else ""
    return table


def _set_heatmap(results_dir: Path, baselines: set[str], stem: Path) -> list[Path]:
    """The heatmap of set_results.csv when its set has two parameters (else nothing)."""

    path = results_dir / "set_results.csv"
    if not path.is_file():
        return []
    table = pd.read_csv(path, dtype={"algo": str, "penalize": str, "randomize": str})
    coords = coordinate_columns(table)
    if len(coords) != 2 or table.empty:
        return []
    table.loc[table["algo"].isin(baselines), "alpha"] = np.nan
    return [plot_heatmap(table, stem.with_suffix(ext), *coords) for ext in (".png", ".pdf")]


def read_set_results(results_dir: Path) -> pd.DataFrame | None:
    """set_results.csv with its ``risk``, ``penalize`` and ``randomize`` columns filled (None without one)."""
    path = results_dir / "set_results.csv"
    if not path.is_file():
        return None
    return _with_agent_keys(with_risk_column(pd.read_csv(path, dtype={"algo": str, "penalize": str, "randomize": str})))


def _set_grid_worst(results_dir: Path) -> pd.DataFrame | None:
    """Per agent and seed: the worst mean over the set's grid (in-sample)."""

    table = read_set_results(results_dir)
    if table is None:
        return None
    means = table.groupby([*AGENT_KEYS, "seed", *coordinate_columns(table)], dropna=False)["return"].mean()
    return means.groupby([*AGENT_KEYS, "seed"], dropna=False).min().reset_index(name="set_grid_worst")


def agent_label(algo: str, alpha: float, risk: str, penalize: str, randomize: str, baselines: set[str]) -> str:
    """An agent as the field's tables name it: "TQC α = 2", "TD3 + DR", "QR-DQN cvar β=0.25 (penalize test)"."""
    label = agent_class(algo).display_name
    if algo not in baselines:
        label += f" α = {alpha:g}" if risk == DEFAULT_RISK else f" {risk_label(risk, alpha)}"
        if penalize not in ("both", "none") and alpha > 0:
            label += f" (penalize {penalize})"
    return label + (" + DR" if randomize else "")


def label_agents(table: pd.DataFrame) -> list[str]:
    """Each row's agent as :func:`agent_label` names it, α shown for the algorithms with a
    distributional critic (TQC at α = 0 is "TQC α = 0", whatever else the table holds)."""
    alpha_free = {str(a) for a in table["algo"].unique() if not agent_class(str(a)).uses_risk}
    return [agent_label(*key, alpha_free) for key in
            table[["algo", "alpha", "risk", "penalize", "randomize"]].itertuples(index=False)]


def set_protocol(results_dir: Path) -> tuple[pd.DataFrame, list[str]] | None:
    """The field's protocol (:mod:`robustdrl.protocol`) over set_results.csv: per env and agent, the
    worst case and average over the set's grid, IQM [95% CI] over seeds, normalised against TD3
    (fixed physics) and M2TD3 where both are there. The summary rows and the report's section."""
    table = read_set_results(results_dir)
    if table is None or table.empty:
        return None
    table["agent"] = label_agents(table)
    coords = coordinate_columns(table)
    training = sorted(set(table.loc[table["randomize"] != "", "randomize"]))
    lines = ["## The field's protocol over the uncertainty set", "",
             f"Each seed's worst case and average over the set's grid ({' × '.join(coords)}): the minimum and the "
             "mean of its mean return per grid point (in-sample), then summarised over seeds."
             + (f" DR: training physics drawn uniformly from {'; '.join(training)} every episode." if training else ""), ""]
    summaries = []
    for env, rows in table.groupby("env", sort=True):
        summary, reference = protocol_summary(grid_scores(rows))
        points = int(rows[coords[0]].nunique())
        episodes = int(rows.groupby(["agent", "seed", *coords])["episode"].nunique().min())
        lines += [f"### {env}", "", *summary_markdown(summary, reference, points, episodes), ""]
        summaries.append(summary.assign(env=env, reference=reference or ""))
    return pd.concat(summaries, ignore_index=True), [*lines, "Machine-readable: `set_summary.csv`.", ""]


def search_lines(results_dir: Path) -> list[str]:
    """The "worst case found by search" / "worst case on the grid" table (none without search.csv)."""
    path = results_dir / "search.csv"
    if not path.is_file():
        return []

    search = _with_agent_keys(with_risk_column(pd.read_csv(path, dtype={"algo": str, "penalize": str, "randomize": str})))
    grid = _set_grid_worst(results_dir)
    if grid is not None:
        search = search.merge(grid, on=[*AGENT_KEYS, "seed"], how="left")
    first = search.iloc[0]
    lines = [f"## Worst case over the uncertainty set {first['set']}", "",
             f"Differential evolution with {int(first['episodes'])} episodes per seed (common random numbers), against "
             f"the worst point of a {int(first['grid_points'])}-per-dimension grid of the same budget; both re-estimated "
             f"on {int(first['fresh_episodes'])} fresh episodes. IQM [95% CI] over seeds.", "",
             "| env | algo | α | penalize | seeds | worst case found by search | worst case on the grid (same budget) |"
             + (" worst case on the set's grid (in-sample) |" if grid is not None else ""),
             "| --- | --- | ---: | --- | ---: | --- | --- |" + (" --- |" if grid is not None else "")]
    for key, group in search.groupby(AGENT_KEYS, dropna=False, sort=True):
        cells = [_ci_text(group["fresh_mean"]), _ci_text(group["grid_fresh_mean"])]
        if grid is not None:
            cells.append(_ci_text(group["set_grid_worst"]))
        param = f"{key[2]:g}" if key[3] == DEFAULT_RISK else risk_label(key[3], key[2])
        algo = f"{key[1]} + DR {key[5]}" if key[5] else key[1]
        lines.append(f"| {key[0]} | {algo} | {param} | {key[4]} | {len(group)} | " + " | ".join(cells) + " |")
    note = ("Per seed: `search.csv` (the parameters found, both estimates and their CIs). The first two "
            "columns are re-estimated on fresh episodes; the set's grid column is the minimum of the grid's "
            "own means (in-sample, so biased low)." if grid is not None else
            "Per seed: `search.csv` (the parameters found, both estimates and their CIs).")
    return [*lines, "", note, ""]


def _ci_text(values: pd.Series) -> str:
    return seed_interval(values.dropna().to_numpy(np.float64)).text()


# ----------------------------------------------------------------------------------------------
# report.md
# ----------------------------------------------------------------------------------------------


def fmt(value: float) -> str:
    """Returns at a readable precision: one decimal from 10 up, three significant digits below."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "–"
    return f"{value:.1f}" if abs(value) >= 10 else f"{value:.3g}"


def fmt_ci(row: pd.Series, name: str) -> str:
    """A statistic's IQM with its interval: "[a, b]" a 95% CI, "[a, b] range" the seeds' range."""
    if int(row["seeds"]) < 2:
        return f"{fmt(row[f'{name}_iqm'])} (1 seed)"
    text = f"{fmt(row[f'{name}_iqm'])} [{fmt(row[f'{name}_low'])}, {fmt(row[f'{name}_high'])}]"
    return text if row.get("interval", "ci") == "ci" else f"{text} range"


def _agent_name(algo: str, alpha: float, risk: str, penalize: str) -> str:
    if risk == DEFAULT_RISK:
        name = f"{algo} α = {alpha:g}"
    else:
        name = f"{algo} {risk_label(risk, alpha)}"
    return name + (f" ({penalize})" if penalize not in ("both", "none") else "")


def _scores(seeds: pd.DataFrame, row: pd.Series) -> np.ndarray:
    keys = ["env", "param", "algo", "alpha", "risk", "penalize", "randomize"]
    mask = np.logical_and.reduce([(seeds[k] == row[k]) | (seeds[k].isna() & pd.isna(row[k])) for k in keys])
    return seeds.loc[mask, "worst"].dropna().to_numpy(np.float64)


def verdict_families(seeds: pd.DataFrame, summary: pd.DataFrame, baselines: set[str]) -> list[tuple[str, Family]]:
    """Per (env, param) and penalised algorithm: every penalised parameter against α = 0 (the
    risk-neutral agent of the same algorithm), one family; and every penalised parameter against
    each α-free baseline, another. No parameter is picked first: each is tested, and Holm's
    correction within the family pays for their number. Compared on the fresh worst case per seed."""
    families = []
    for (env, param), panel in summary.groupby(["env", "param"], sort=True):
        base_rows = panel[panel["algo"].isin(baselines)]
        for algo, rows in panel[~panel["algo"].isin(baselines)].groupby("algo", sort=True):
            neutral = (rows["alpha"] == 0) & (rows["risk"] == DEFAULT_RISK) & (rows["randomize"].fillna("") == "")
            penalised = rows[~neutral & (rows["randomize"].fillna("") == "")]
            if penalised.empty:
                continue
            names = {i: _agent_name(algo, r["alpha"], r["risk"], r["penalize"]) for i, r in penalised.iterrows()}
            if neutral.any():
                zero = rows[neutral].iloc[0]
                family = Family(f"{env}, {param}, worst case: each penalised {algo} against {algo} α = 0")
                for i, r in penalised.iterrows():
                    x, y = _scores(seeds, r), _scores(seeds, zero)
                    if x.size and y.size:
                        family.add(compare(x, y, names[i], f"{algo} α = 0"))
                families.append((env, family))
            if not base_rows.empty:
                family = Family(f"{env}, {param}, worst case: each penalised {algo} against "
                                f"{', '.join(map(str, base_rows['algo']))}")
                for i, r in penalised.iterrows():
                    for _, b in base_rows.iterrows():
                        x, y = _scores(seeds, r), _scores(seeds, b)
                        if x.size and y.size:
                            family.add(compare(x, y, names[i], str(b["algo"])))
                families.append((env, family))
    return [(env, f) for env, f in families if f.comparisons]


def verdicts(seeds: pd.DataFrame, summary: pd.DataFrame, baselines: set[str]) -> list[str]:
    """The report's verdict lines: per family its name and size, then one sentence per comparison
    (:func:`robustdrl.compare.verdict_sentence`: the word from the Holm-adjusted permutation p)."""
    lines = []
    for _, family in verdict_families(seeds, summary, baselines):
        lines += [f"- **{family.name}** ({family.size} comparisons, Holm-adjusted within the family):"]
        lines += [f"    - {sentence}." for sentence in family.verdicts(decimals=1, named=False)]
    return lines


def _ablation_lines(summary: pd.DataFrame, alpha: float) -> list[str]:
    lines = []
    for (env, param), panel in _mean_std(summary[summary["algo"] == "qrdqn"]).groupby(["env", "param"], sort=True):
        modes = panel[(panel["alpha"] == alpha) & panel["penalize"].isin(ABLATION_MODES)].set_index("penalize")
        zero = panel[panel["alpha"] == 0]
        parts = [f"{mode} {fmt_ci(modes.loc[mode], 'worst')}" for mode in ABLATION_MODES if mode in modes.index]
        if not zero.empty:
            parts.append(f"α = 0 {fmt_ci(zero.iloc[0], 'worst')}")
        if len(modes) >= 2:
            lines.append(f"- {env}, {param}: " + "; ".join(parts) + ".")
    return lines


def _markdown_table(summary: pd.DataFrame) -> list[str]:
    lines = ["| env | param | algo | α | penalize | seeds | nominal return (at) | worst case over the grid (fresh episodes) "
             "| worst case (in-sample) | mean over the grid |",
             "| --- | --- | --- | ---: | --- | ---: | --- | --- | --- | --- |"]
    for _, row in summary.iterrows():
        param = f"{row['alpha']:g}" if row["risk"] == DEFAULT_RISK else risk_label(row["risk"], row["alpha"])
        lines.append(f"| {row['env']} | {row['param']} | {row['algo']} | {param} | {row['penalize']} | "
                     f"{row['seeds']} | {fmt_ci(row, 'nominal')} ({row['nominal_value']:g}) | {fmt_ci(row, 'worst')} | "
                     f"{fmt_ci(row, 'worst_in_sample')} | {fmt_ci(row, 'grid_mean')} |")
    return lines


def _few_seeds_caveat(summary: pd.DataFrame) -> str:
    if int(summary["seeds"].max()) == 1:
        return "With 1 seed per row there is no interval and no comparison is resolved: the numbers are that seed's."
    text = interval_note(summary) + "."
    if int(summary["seeds"].min()) < 5:
        text += (" With n seeds per agent the smallest two-sided permutation p is 2 / C(2n, n): 0.10 at 3 seeds, "
                 "0.029 at 4, 0.008 at 5, so below 5 seeds no comparison can reach p < 0.05 after a correction.")
    return text


def _seed_range(summary: pd.DataFrame) -> str:
    low, high = int(summary["seeds"].min()), int(summary["seeds"].max())
    return str(low) if low == high else f"{low}–{high}"


def _tier_name(experiment: dict[str, Any]) -> str | None:
    """The tier a sweep ran (``quick`` or a named one), None for a full study."""
    return experiment.get("tier") or ("quick" if experiment.get("quick") else None)


def _tier_description(experiment: dict[str, Any]) -> str:
    """The description of the quick or a named tier of a shipped (or still present) experiment file, if any."""
    tier = _tier_name(experiment)
    if tier is None or not experiment.get("name"):
        return ""

    try:
        spec = load_experiment(experiment["name"], tier=tier)
    except InvalidInputError:
        return ""
    # Only where the file still describes these results (not an older version of the tier).
    return spec.tier_description if spec.to_json() == experiment else ""


def _markdown(results_dir: Path, table: pd.DataFrame, seeds: pd.DataFrame, summary: pd.DataFrame, baselines: set[str],
              figures: dict[str, str], skipped: list[str], ablation_alpha: float | None,
              set_section: list[str]) -> str:
    experiment: dict[str, Any] = {}
    try:
        experiment = json.loads((results_dir / "experiment.json").read_text())
    except (OSError, ValueError):
        pass
    name = experiment.get("name") or results_dir.name
    lines = [f"# Report: {name}", ""]
    if experiment.get("description"):
        lines += [str(experiment["description"]), ""]
    departure = _tier_description(experiment)
    if departure:
        lines += [f"**Tier `{_tier_name(experiment)}`** — how it departs from the paper: {departure}", ""]
    lines += [
        f"From `{results_dir / 'results.csv'}`: {len(table)} episodes, {table.groupby(CURVE_KEYS[:-1] + ['seed']).ngroups} "
        f"trained agents. Regenerate with `robustdrl report {results_dir}`.",
        "",
        "Every number is first computed per training seed (mean over that seed's episodes at each grid value: "
        "the return at the grid value closest to the nominal, the worst value over the grid, the mean over the grid), "
        "then summarised over seeds as the IQM (interquartile mean, the mean of the seeds left after trimming a "
        "quarter from each end) with its interval over seeds. The worst case per seed is chosen on the even-numbered "
        "episodes and scored on the odd ones, and the other way round (fresh episodes); the in-sample minimum, "
        f"biased low, is in the tables beside it. {_few_seeds_caveat(summary)}",
        "",
        "## Does the penalty buy robustness?",
        "",
        "Every penalised α is compared with α = 0 (no α is picked first), and with each α-free baseline, on the "
        "fresh worst case per seed: the difference of the IQMs with its bootstrap interval, P(X > Y) (rliable's "
        "probability of improvement) and a two-sided exact permutation test, Holm-adjusted within each family. "
        "\"Better\" or \"worse\" only where the adjusted p < 0.05; otherwise \"not distinguished\", which is "
        "not a claim that the two are equal. Every comparison: `verdicts.csv`.",
        "",
    ]
    lines += verdicts(seeds, summary, baselines) or ["- No algorithm with α > 0 in these results: nothing to compare."]
    lines += ["", "## Figures", ""]
    for title, path in figures.items():
        lines += [f"### {title}", "", f"![{title}]({path})", ""]
        if path == "ablation.png" and ablation_alpha is not None:
            lines += [f"QR-DQN with the penalty at α = {ablation_alpha:g} applied in training only, at test only, and in "
                      "both phases (the paper's \"full penalization\"), with α = 0 for reference. Worst case over the grid:", ""]
            lines += _ablation_lines(summary, ablation_alpha) + [""]
    lines += set_section
    lines += search_lines(results_dir)
    lines += ["## Tables", ""]
    for (env, param), panel in summary.groupby(["env", "param"], sort=True):
        lines += [f"### {env}, {param}", "", *_markdown_table(panel), ""]
    lines += ["Machine-readable: `summary.csv` (these tables), `per_seed.csv` (every seed's numbers).", ""]
    if skipped:
        lines += [f"Training curves leave out {len(skipped)} cell(s) without a readable metrics.csv: "
                  + ", ".join(f"`{c}`" for c in skipped[:10]) + (" …" if len(skipped) > 10 else "") + ".", ""]
    return "\n".join(lines)


# ----------------------------------------------------------------------------------------------
# Entry point
# ----------------------------------------------------------------------------------------------


def make_report(results_dir: str | os.PathLike, out_dir: str | os.PathLike | None = None) -> Path:
    """Write the figures (PNG and PDF), ``summary.csv``, ``per_seed.csv`` and ``report.md``; return the folder.

    ``out_dir`` defaults to ``RESULTS_DIR/report``. Missing or malformed inputs raise
    :class:`~robustdrl.errors.InvalidInputError` before anything is written.
    """

    results_dir = Path(results_dir)
    table = read_sweep_results(results_dir)
    out = Path(out_dir) if out_dir is not None else results_dir / "report"
    if out.exists() and not out.is_dir():
        raise InvalidInputError(f"report folder {out} exists and is not a folder")
    seeds = per_seed_stats(table)
    summary = summary_table(seeds)
    curves, skipped = read_training_curves(table, results_dir)
    # Algorithms never run with α > 0 are the α-free baselines (PPO, SAC: α = 0, penalize none).
    baselines = {str(a) for a, g in table.groupby("algo")
                 if not ((g["alpha"] > 0) | (g["risk"] != DEFAULT_RISK)).any()}

    out.mkdir(parents=True, exist_ok=True)
    figures: dict[str, str] = {}
    # The main figures show the paper's algorithm; the train/test-only variants go to the ablation.
    main = table[~table["penalize"].isin(["train", "test"]) | ((table["alpha"] == 0) & (table["risk"] == DEFAULT_RISK))]
    main = (main if not main.empty else table).copy()
    main.loc[main["algo"].isin(baselines), "alpha"] = np.nan  # α means nothing to PPO/SAC: no "α=0" label
    _robustness_figures(main, out / "robustness", normalize=False)
    figures["Return against the perturbed parameter"] = "robustness.png"
    _robustness_figures(main, out / "robustness_normalized", normalize=True)
    figures["Normalised return against the perturbed parameter"] = "robustness_normalized.png"
    _mean_performance_figure(seeds, baselines, out / "mean_performance")
    figures["Mean performance over the grid against α"] = "mean_performance.png"
    ablation = _ablation_rows(table)
    if ablation is not None:
        rows = ablation[0].copy()
        # plots.py names only non-"both" modes; in the ablation "both" must be named too.
        rows.loc[rows["alpha"] > 0, "penalize"] = rows.loc[rows["alpha"] > 0, "penalize"].replace({"both": "both, full"})
        _robustness_figures(rows, out / "ablation", normalize=False)
        figures[f"Ablation: where the penalty applies (QR-DQN, α = {ablation[1]:g})"] = "ablation.png"
    if not curves.empty:
        _training_figure(curves, baselines, out / "training_curves")
        figures["Training curves"] = "training_curves.png"
    if _set_heatmap(results_dir, baselines, out / "set_heatmap"):
        figures["Mean return over the uncertainty set"] = "set_heatmap.png"

    on_set = set_protocol(results_dir)
    if on_set is not None:
        atomic_write_text(out / "set_summary.csv", on_set[0].to_csv(index=False, float_format="%.6g"))
    atomic_write_text(out / "per_seed.csv", seeds.to_csv(index=False))
    atomic_write_text(out / "summary.csv", summary.to_csv(index=False))
    families = verdict_families(seeds, summary, baselines)
    verdict_rows = [{"env": env, **row} for env, family in families for row in family.rows()]
    atomic_write_text(out / "verdicts.csv", pd.DataFrame(verdict_rows, columns=None if verdict_rows else ["env", "family"])
                      .to_csv(index=False))
    atomic_write_text(out / "report.md", _markdown(results_dir, table, seeds, summary, baselines, figures, skipped,
                                                   ablation[1] if ablation is not None else None,
                                                   on_set[1] if on_set is not None else []))
    return out


__all__ = ["iqm", "iqm_ci", "make_report", "nominal_grid_value", "per_seed_stats", "read_sweep_results", "summary_table"]
