"""The training curves of a sweep's cells, to choose a study's budget: one line per cell (its
training episodes' return, rolling mean over 10 episodes, against the env step), labelled as the
field's tables name the agents, and a table of where each curve levels off.

    python scripts/learning_curves.py results/invertedpendulum-pilot [more sweep folders] \\
        --level 950 --out docs/results/invertedpendulum_pilot

Writes OUT.png (the figure) and OUT.csv (the table) and prints the table as markdown: per cell,
its steps, the first step at which the rolling return reaches ``--level``, the step from which it
stays at or above it to the end of the run (empty where it never does), the mean return of the
last 10 training episodes, and the cell's wall time. These are training episodes (exploration
noise, and for domain-randomised agents the randomised physics), for choosing a budget only.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from robustdrl.experiments.spec import Cell  # noqa: E402
from robustdrl.registry import agent_class  # noqa: E402

WINDOW = 10


def cell_label(cell: Cell) -> str:
    """"TQC α = 2 + DR", "M2TD3 over invertedpendulum-2d", "TD3": the field's names."""
    cls = agent_class(cell.algo)
    label = cls.display_name + (f" α = {cell.alpha:g}" if cls.uses_risk else "")
    trained_over = cell.overrides.get("uncertainty")
    if trained_over:
        label += f" over {trained_over}"
    return label + (" + DR" if cell.randomize else "")


def level_steps(steps: np.ndarray, rolling: np.ndarray, level: float) -> tuple[float, float]:
    """The first step where ``rolling`` reaches ``level``, and the first from which it stays there."""
    above = rolling >= level
    first = float(steps[np.argmax(above)]) if above.any() else np.nan
    below = np.flatnonzero(~above)
    if not above.any() or (below.size and below[-1] == len(above) - 1):
        return first, np.nan
    return first, float(steps[below[-1] + 1] if below.size else steps[0])


def read_cells(folders: list[Path]) -> list[tuple[Cell, pd.DataFrame, float]]:
    cells = []
    for folder in folders:
        for cell_dir in sorted((folder / "cells").iterdir()):
            if cell_dir.name.startswith(".") or not (cell_dir / "complete.json").is_file():
                continue
            cell = Cell.from_json(json.loads((cell_dir / "cell.json").read_text()))
            metrics = pd.read_csv(cell_dir / "metrics.csv")
            seconds = float(json.loads((cell_dir / "complete.json").read_text())["seconds"])
            cells.append((cell, metrics, seconds))
    return cells


def markdown(table: pd.DataFrame) -> str:
    """The table as markdown, missing steps left empty."""
    def text(value: object) -> str:
        return "" if isinstance(value, float) and np.isnan(value) else (f"{value:.0f}" if isinstance(value, float)
                                                                          else str(value))
    lines = ["| " + " | ".join(table.columns) + " |", "|" + " --- |" * len(table.columns)]
    lines += ["| " + " | ".join(text(v) for v in row) + " |" for row in table.itertuples(index=False)]
    return "\n".join(lines)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("folders", nargs="+", type=Path)
    parser.add_argument("--level", type=float, required=True, help="the return a levelled-off curve holds")
    parser.add_argument("--out", type=Path, required=True, help="OUT.png and OUT.csv")
    args = parser.parse_args(argv)
    rows = []
    fig, ax = plt.subplots(figsize=(8.0, 4.6), constrained_layout=True)
    ax.set_prop_cycle(color=plt.cm.tab20.colors)  # up to 20 curves, each its own colour
    for cell, metrics, seconds in read_cells(args.folders):
        steps = metrics["step"].to_numpy(np.float64)
        rolling = metrics["episode_return"].rolling(WINDOW, min_periods=1).mean().to_numpy(np.float64)
        first, stays = level_steps(steps, rolling, args.level)
        label = cell_label(cell)
        name = f"{label} (seed {cell.seed}, {cell.steps // 1000}k)"
        ax.plot(steps, rolling, linewidth=1.2, label=name)
        rows.append({"agent": label, "seed": cell.seed, "steps": cell.steps, "config": cell.config,
                     "first_at_level": first, "stays_from": stays,
                     "last_10_mean": round(float(metrics["episode_return"].tail(WINDOW).mean()), 1),
                     "wall_s": round(seconds)})
    ax.axhline(args.level, color="grey", linewidth=0.8, linestyle=":")
    ax.set_xlabel("env step")
    ax.set_ylabel(f"training episode return (rolling mean of {WINDOW})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="x-small", loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.savefig(args.out.with_suffix(".png"), dpi=130)
    table = pd.DataFrame(rows)
    table.to_csv(args.out.with_suffix(".csv"), index=False)
    print(markdown(table))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
