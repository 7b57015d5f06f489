"""Every shipped model of the given experiments under action noise, observation noise and the
observation attack on its actor (evaluation only): one grid per (model, perturbation), resumable.

    python scripts/perturbation_study.py hopper walker2d halfcheetah pendulum cartpole acrobot \\
        --episodes 10 --out results/perturbations

For each model (``robustdrl pretrained EXPERIMENT``) and each axis it evaluates ``--episodes``
episodes at every strength (the same episode seeds at every strength, so strength 0 is the
model's clean return) and writes ``OUT/EXPERIMENT/MODEL__AXIS.csv`` atomically; a rerun skips the
grids already written. Then, per experiment, ``OUT/EXPERIMENT.png`` (one panel per axis, the mean
over seeds of each seed's mean return with its 95% CI over seeds) and ``OUT/EXPERIMENT.csv`` (the
data drawn). The axes: ``action_noise`` (Box actions) or ``action_replace_prob`` (Discrete),
``obs_noise`` and ``obs_attack_mad`` (the MAD attack: a shipped model stores only its actor, so the
critic attack does not apply). Strengths are in the perturbation's units (robustdrl.perturb).
"""

from __future__ import annotations

import argparse
import fnmatch
import sys
from pathlib import Path

import gymnasium as gym
import pandas as pd

from robustdrl.evaluation import evaluate_robustness
from robustdrl.plots import plot_robustness
from robustdrl.pretrained import list_pretrained, load_pretrained
from robustdrl.runs import atomic_write_text

STRENGTHS = {
    "action_noise": [0.0, 0.1, 0.2, 0.4],
    "action_replace_prob": [0.0, 0.1, 0.2, 0.4],
    "obs_noise": [0.0, 0.05, 0.1, 0.2],
    "obs_attack_mad": [0.0, 0.02, 0.05, 0.1],
}


def axes_for(agent) -> list[str]:
    action = "action_replace_prob" if isinstance(agent.action_space, gym.spaces.Discrete) else "action_noise"
    return [action, "obs_noise", "obs_attack_mad"]


def evaluate_model(name: str, folder: Path, episodes: int) -> list[Path]:
    """The model's grids, each written once (a rerun reads the files back)."""
    agent, written = None, []
    for axis in STRENGTHS:
        path = folder / f"{name.split('/', 1)[1]}__{axis}.csv"
        if path.exists():
            written.append(path)
            continue
        agent = agent or load_pretrained(name)
        if axis not in axes_for(agent):
            continue
        table = evaluate_robustness(agent, None, axis, STRENGTHS[axis], episodes=episodes, seed=0)
        atomic_write_text(path, table.to_csv(index=False))
        written.append(path)
        print(f"{name} {axis}: " + ", ".join(f"{v:g}: {m:.1f}" for v, m in table.groupby("value")["return"].mean().items()),
              flush=True)
    return written


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiments", nargs="+")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("results/perturbations"))
    parser.add_argument("--models", default="*", help="only the models matching this glob, e.g. 'hopper/tqc-*'")
    args = parser.parse_args(argv)
    for experiment in args.experiments:
        folder = args.out / experiment
        folder.mkdir(parents=True, exist_ok=True)
        names = [n for n in list_pretrained(experiment) if fnmatch.fnmatch(n.removeprefix("pretrained:"), args.models)]
        paths = [p for name in names for p in evaluate_model(name, folder, args.episodes)]
        table = pd.concat([pd.read_csv(p) for p in paths], ignore_index=True)
        plot_robustness(table, args.out / f"{experiment}.png")
        print(f"{experiment}: {len(paths)} grids, figure {args.out / f'{experiment}.png'}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
