"""Each RARL player's TD3 critic loss per 25k env steps, from the run folders' ``metrics.csv``.

    python scripts/rarl_losses.py results/hopper-cpu/cells/Hopper-v5__rarl__hopper-2d__a0__none__s*

A run folder written with per-player columns (``protagonist_loss``, ``adversary_loss``: every
episode's row carries each player's latest phase) is read from them. An older one has a single
``loss`` column, the loss of the last training phase before the episode ended; with turns of
``alternate_every`` steps (read from its config.json), that phase belongs to the player whose turn
the episode's last step was in. Prints one markdown table: the median loss per player and bin.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

BIN = 25_000


def player_losses(folder: Path) -> pd.DataFrame:
    """Rows (player, step, loss) of one run folder."""
    metrics = pd.read_csv(folder / "metrics.csv")
    if "adversary_loss" in metrics:
        return pd.concat([metrics[["step"]].assign(player=p, loss=metrics[f"{p}_loss"])
                          for p in ("protagonist", "adversary")], ignore_index=True).dropna()
    every = json.loads((folder / "config.json").read_text())["config"].get("alternate_every", 1000)
    metrics = metrics.dropna(subset=["loss"])
    turn = ((metrics["step"] - 1) // every) % 2
    return metrics[["step", "loss"]].assign(player=np.where(turn == 1, "adversary", "protagonist"))


def main(folders: list[str]) -> int:
    """One row per (run, player); one column per 25k-step bin of any run, empty where a run has no
    training in that bin (a run whose updates start later)."""
    tables = {}
    for folder in sorted(folders):
        rows = player_losses(Path(folder))
        rows["bin"] = (rows["step"] // BIN) * BIN // 1000
        tables[folder] = rows.groupby(["player", "bin"])["loss"].median().unstack("bin")
    if not tables:
        print("no run folders")
        return 0
    bins = sorted({b for table in tables.values() for b in table.columns})
    lines = ["| run | player | " + " | ".join(f"{b}k–{b + BIN // 1000}k" for b in bins) + " |",
             "| --- | --- |" + " ---: |" * len(bins)]
    for folder, table in tables.items():
        for player in ("protagonist", "adversary"):
            values = " | ".join(f"{table.loc[player, b]:.0f}" if b in table.columns and not np.isnan(table.loc[player, b])
                                else "" for b in bins)
            lines.append(f"| {Path(folder).parent.parent.name}/{Path(folder).name} | {player} | {values} |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
