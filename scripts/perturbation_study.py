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
from robustdrl.pretrained import list_pretrained, load_pretrained, pretrained_info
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


PAGE_HEAD = """# Under perturbed actions and observations

The shipped models each section's tables list, evaluated (not trained) under three perturbations of
[robustdrl.perturb](../usage.md#action-and-observation-perturbations), at four strengths each:
`action_noise` (Gaussian, in half-widths of the action box) or, for discrete actions,
`action_replace_prob` (a uniform action with this probability); `obs_noise` (Gaussian, in the
observation's units); `obs_attack_mad` (the ε-bounded PGD attack on the actor, SA-MDP's maximal
action difference; the shipped models store only their actors, so the critic attack does not
apply). {episodes} episodes per strength and model, the same episode seeds at every strength (strength 0 is
the model's clean return). The figures: the mean over training seeds of each seed's mean return,
95% bootstrap CI over seeds. The tables: the IQM over seeds of each seed's mean return [95%
bootstrap CI over seeds], or below five seeds [the seeds' range], marked "range". The physics are
each env's nominal ones. These are descriptions, not comparisons: no difference between agents is
claimed here (a claim needs a test of the difference, as the study pages make them).

    python scripts/perturbation_study.py {experiments} --episodes {episodes} \\
        --out results/perturbations --page docs/results/perturbations.md
"""


def agent_name(row: pd.Series) -> str:
    """The curve's agent as the figures name it: algo, α where it has one, penalize, DR."""
    from robustdrl.registry import agent_class

    cls = agent_class(str(row["algo"]))
    name = cls.display_name + (f" α = {row['alpha']:g}" if cls.uses_risk else "")
    if cls.uses_risk and str(row["risk"]) != "mean_std":
        name = f"{cls.display_name} {row['risk']} {row['alpha']:g}"
    if str(row["penalize"]) in ("train", "test"):
        name += f" (penalize {row['penalize']})"
    return name + (" + DR" if row["randomize"] else "")


def page_section(experiment: str, grids: pd.DataFrame) -> list[str]:
    """The experiment's figure and, per axis, each agent's IQM over seeds of its per-seed mean
    return at every strength, with its 95% bootstrap CI over seeds (the seeds' range, marked, below
    five seeds)."""
    from robustdrl.compare import seed_interval

    lines = [f"## {experiment}", "", f"![{experiment} under perturbations](perturbations/{experiment}.png)", ""]
    grids = grids.assign(agent=grids.apply(agent_name, axis=1))
    per_seed = grids.groupby(["param", "agent", "value", "seed"])["return"].mean().reset_index()
    for axis, panel in per_seed.groupby("param", sort=True):
        strengths = sorted(panel["value"].unique())
        lines += [f"**{axis}**", "", "| agent | seeds | " + " | ".join(f"{v:g}" for v in strengths) + " |",
                  "| --- | ---: |" + " ---: |" * len(strengths)]
        for agent, rows in panel.groupby("agent", sort=True):
            cells = []
            for value in strengths:
                interval = seed_interval(rows[rows["value"] == value]["return"].to_numpy(), (axis, agent, value))
                mark = " range" if interval.kind == "range" else ""
                cells.append(f"{interval.centre:.1f} [{interval.low:.1f}, {interval.high:.1f}]{mark}")
            lines.append(f"| {agent} | {rows['seed'].nunique()} | " + " | ".join(cells) + " |")
        lines.append("")
    return lines


def write_page(out: Path, experiments: list[str], page: Path, episodes: int) -> None:
    """The page: per experiment its figure (copied beside the page) and one table per axis."""
    figures = page.parent / "perturbations"
    figures.mkdir(parents=True, exist_ok=True)
    lines = PAGE_HEAD.format(episodes=episodes, experiments=" ".join(experiments)).splitlines()
    for experiment in experiments:
        (figures / f"{experiment}.png").write_bytes((out / f"{experiment}.png").read_bytes())
        lines += [""] + page_section(experiment, read_grids(experiment, sorted((out / experiment).glob("*.csv"))))
    atomic_write_text(page, "\n".join(lines).rstrip("\n") + "\n")


def randomize_text(randomize: object, env_id: str) -> str:
    """A model's training randomisation as the figures' legends name it: the named set whose box it
    is ("over hopper-2d"), else "DR"; "" without one."""
    if not randomize:
        return ""
    from robustdrl.envs.params import uncertainty_sets

    box = {k: tuple(v) for k, v in randomize.items()} if isinstance(randomize, dict) else None
    for named in uncertainty_sets(env_id):
        if box is not None and box == {name: (low, high) for name, low, high in named.bounds}:
            return named.name
    return "DR"


def read_grids(experiment: str, paths: list[Path]) -> pd.DataFrame:
    """The grids with each model's name and training randomisation (from the models' index), so
    that a domain-randomised agent is not pooled with its fixed-physics namesake."""
    frames = []
    for path in paths:
        model = path.name.split("__")[0]
        run = pretrained_info(f"pretrained:{experiment}/{model}")["run"]
        frames.append(pd.read_csv(path).assign(model=model, randomize=randomize_text(run.get("randomize"), run["env_id"])))
    return pd.concat(frames, ignore_index=True)


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("experiments", nargs="+")
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", type=Path, default=Path("results/perturbations"))
    parser.add_argument("--models", default="*", help="only the models matching this glob, e.g. 'hopper/tqc-*'")
    parser.add_argument("--page", type=Path, help="also write this markdown page (its figures beside it)")
    parser.add_argument("--page-only", action="store_true",
                        help="evaluate nothing: the figures and the page from the grids already written")
    args = parser.parse_args(argv)
    for experiment in args.experiments:
        folder = args.out / experiment
        folder.mkdir(parents=True, exist_ok=True)
        names = [n for n in list_pretrained(experiment) if fnmatch.fnmatch(n.removeprefix("pretrained:"), args.models)]
        paths = (sorted(folder.glob("*.csv")) if args.page_only
                 else [p for name in names for p in evaluate_model(name, folder, args.episodes)])
        plot_robustness(read_grids(experiment, paths), args.out / f"{experiment}.png")
        print(f"{experiment}: {len(paths)} grids, figure {args.out / f'{experiment}.png'}", flush=True)
    if args.page is not None:
        write_page(args.out, args.experiments, args.page, args.episodes)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
