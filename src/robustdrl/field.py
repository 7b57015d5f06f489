"""The field's protocol (:mod:`robustdrl.protocol`, M2TD3's) over the shipped studies: every agent of
a study evaluated on a named set's grid, or searched for its worst case there, then the results
page's tables, verdicts and heatmaps (``robustdrl protocol SET``).

- **Agents.** Each env's study (:data:`STUDIES`: the experiment, its sweep folder and the labels of
  the field's table, in order) names its agents through its cells
  (:class:`robustdrl.experiments.spec.Cell`, read from the sweep folder's ``experiment.json``),
  labelled as the reports label them (:func:`robustdrl.report.agent_label`). An (agent, seed) is
  the cell's shipped model ``pretrained:EXPERIMENT/MODEL`` where there is one, else the finished
  cell's run folder ``RESULTS/SWEEP/cells/CELL_ID``, else it is not trained yet and skipped.
- **Grids, resumable.** Each (agent, seed) grid is one file,
  ``RESULTS/field_protocol/SET/<agent>-s<seed>.csv.gz`` (every episode), written atomically and
  skipped when present: an interrupted run keeps what it finished and goes on from there. Sets a
  study's sweep evaluated itself (``evaluation.set`` of its experiment file: ``pendulum-2d``) are
  read from the sweep's ``set_results.csv`` instead, and nothing is evaluated.
- **Tables.** Per agent the IQM over seeds of the worst case (scored on fresh episodes, the
  in-sample minimum beside it) and of the average over the grid, with their intervals over
  seeds, normalised against the study's TD3 and a reference agent (:func:`~robustdrl.protocol.protocol_summary`);
  below it the set's headline family of verdicts (:data:`HEADLINES`, named before the results,
  Holm-adjusted) and the exploratory pairs. Written to ``OUT/SET.csv``, ``OUT/SET_seeds.csv``,
  ``OUT/SET_verdicts.csv``, ``RESULTS/field_protocol/SET/table.md`` and, for a 2-D set, the
  heatmap ``OUT/SET_heatmap.png`` (each agent's mean return per point, seeds pooled).
- **Searches** (``search=True``): per (agent, seed) a worst-case search over the set
  (:func:`robustdrl.search.worst_case_search`), one JSON file each under
  ``RESULTS/field_protocol/SET/search/``, tabulated as ``search.md`` there and
  ``OUT/SET_search.csv``, ``OUT/SET_search_verdicts.csv``: the affordable form of the protocol on a
  3-D set, whose 10 × 10 × 10 grid is 1000 points.

The markdown tables are also written into the results page (by default ``OUT.md`` beside ``OUT``)
between its markers ``<!-- BEGIN results/field_protocol/SET/table.md ... -->`` and
``<!-- END results/field_protocol/SET/table.md -->``, so that the page shows them wherever
markdown is read. Importing this module is cheap (pandas, JAX and the agents are imported where used).
"""

from __future__ import annotations

import gzip
import io
import json
import re
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from robustdrl.errors import InvalidInputError
from robustdrl.runs import atomic_write_bytes, atomic_write_text

if TYPE_CHECKING:
    import pandas as pd

    from robustdrl.experiments.spec import Cell

DEFAULT_SEEDS = (0, 1, 2)
SEARCH_BUDGET = 1000  # episodes per (agent, seed): 10 per candidate, 50 fresh ones at each worst point
SEARCH_EPISODES = 10
SEARCH_FRESH = 50
SEARCH_SETTINGS = ("budget", "episodes_per_candidate", "fresh_episodes", "grid_points", "seed")
OPTIMUM_LABEL = "optimal control, physics known"
GENERATOR = "robustdrl protocol"

# The field's nine agents and TQC at α = 5, in the order of its tables.
FIELD_AGENTS = ("TD3", "TD3 + DR", "SAC", "TQC α = 0", "TQC α = 2", "TQC α = 5", "TQC α = 0 + DR", "TQC α = 2 + DR",
                "M2TD3", "RARL")


@dataclass(frozen=True)
class Study:
    """The agents of one env's sets: the shipped ``experiment`` (its pretrained models'
    prefix) and ``tier``, its sweep folder under the results folder, the labels of the field's
    table in order, and the sets the sweep evaluated its cells on itself."""

    experiment: str
    tier: str | None
    sweep: str
    agents: tuple[str, ...]
    sweep_sets: tuple[str, ...] = ()


STUDIES = {
    "Hopper": Study("hopper", "cpu", "hopper-cpu", FIELD_AGENTS),
    # The shipped Walker2d and HalfCheetah agents (trained at nominal physics) on those envs' sets.
    "Walker2d": Study("walker2d", "cpu", "walker2d-cpu", ("SAC", "TQC α = 0", "TQC α = 2", "TQC α = 5")),
    # The Pendulum study (experiments/pendulum.yaml, 10 seeds) evaluates every cell on pendulum-2d itself.
    "Pendulum": Study("pendulum", None, "pendulum", FIELD_AGENTS, sweep_sets=("pendulum-2d",)),
    "HalfCheetah": Study("halfcheetah", "cpu", "halfcheetah-cpu", ("SAC", "TQC α = 0", "TQC α = 0.5", "TQC α = 2")),
    # The InvertedPendulum-2 comparison (experiments/invertedpendulum.yaml, its study tier: 10 seeds
    # per agent at 100k steps; docs/results/invertedpendulum.md for how the budget was chosen).
    "InvertedPendulum": Study("invertedpendulum", "study", "invertedpendulum-study",
                              ("TD3", "TD3 + DR", "SAC", "TQC α = 0", "TQC α = 2", "TQC α = 5", "TQC α = 2 + DR",
                               "M2TD3", "RARL", "NR-MDP")),
}
# The named sets (robustdrl.envs.params.UNCERTAINTY_SETS) of the studies' envs, in that table's order.
FIELD_SETS = ("invertedpendulum-1d", "invertedpendulum-2d", "hopper-1d", "hopper-2d", "hopper-3d", "walker2d-1d", "walker2d-2d", "walker2d-3d", "halfcheetah-1d",
              "halfcheetah-2d", "halfcheetah-3d", "pendulum-2d")

# The headline family of each set's worst-case verdicts, named before the results: the paper's
# penalty with DR against the field's set-trained baselines and against each of its two factors
# alone (DR without the penalty, the penalty without DR); with nominal-trained agents only, every
# penalised α against α = 0. Every other pair is reported as exploratory.
_DR_FAMILY = [("TQC α = 2 + DR", other) for other in ("M2TD3", "TD3 + DR", "TQC α = 0 + DR", "TQC α = 2")]
HEADLINES: dict[str, list[tuple[str, str]]] = {
    "hopper-2d": _DR_FAMILY, "hopper-3d": _DR_FAMILY, "pendulum-2d": _DR_FAMILY,
    "walker2d-2d": [("TQC α = 2", "TQC α = 0"), ("TQC α = 5", "TQC α = 0")],
    "halfcheetah-2d": [("TQC α = 0.5", "TQC α = 0"), ("TQC α = 2", "TQC α = 0")],
}
HEADLINES["walker2d-3d"], HEADLINES["halfcheetah-3d"] = HEADLINES["walker2d-2d"], HEADLINES["halfcheetah-2d"]
# InvertedPendulum-2 has no TQC α = 0 + DR; its family takes the action-robust NR-MDP and RARL in
# its place (five comparisons: at 10 seeds the smallest permutation p is about 1e-5).
HEADLINES["invertedpendulum-2d"] = [("TQC α = 2 + DR", other)
                                    for other in ("M2TD3", "TD3 + DR", "TQC α = 2", "RARL", "NR-MDP")]
# A controller that knows the physics at every point (scripts/pendulum_optimum.py): the heatmap's
# last panel where OUT holds its grid.
OPTIMUM_FILES = {"pendulum-2d": "pendulum-2d_optimum.csv"}


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def check_set(set_name: str) -> Study:
    """The study of a field set, or a one-line error listing the sets."""
    if set_name not in FIELD_SETS:
        raise InvalidInputError(f"unknown set {set_name!r}; the field's sets: {', '.join(FIELD_SETS)}")
    from robustdrl.envs.params import UNCERTAINTY_SETS

    return STUDIES[UNCERTAINTY_SETS[set_name].env]


def family_name(set_name: str, what: str) -> str:
    """The headline family's name: "hopper-2d worst case (...): TQC α = 2 + DR against M2TD3, ..."."""
    pairs = HEADLINES.get(set_name, [])
    if not pairs:
        return f"{set_name} {what}: none named"
    heads = list(dict.fromkeys(x for x, _ in pairs))
    if len(heads) == 1:
        return f"{set_name} {what}: {heads[0]} against {', '.join(y for _, y in pairs)}"
    return f"{set_name} {what}: " + ", ".join(f"{x} against {y}" for x, y in pairs)


def agent_slug(label: str) -> str:
    """The file-name form of an agent's label: ``TQC α = 2 + DR`` -> ``tqc-a2-dr``."""
    return re.sub(r"[^a-z0-9]+", "-", label.lower().replace("α = ", "a").replace(" + ", "-")).strip("-")


# ----------------------------------------------------------------------------------------------
# Agents
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FieldAgent:
    """One (agent, seed) of a study: its table label, its cell, the name its shipped model has
    (``EXPERIMENT/MODEL``, shipped or not), its sweep run folder, and the set it trained over
    ("" at fixed physics)."""

    label: str
    cell: Cell
    pretrained: str
    folder: Path
    trained_over: str

    @property
    def seed(self) -> int:
        return self.cell.seed

    def source(self, shipped: set[str]) -> str | None:
        """``pretrained:NAME`` when shipped, else the finished cell's run folder, else None."""
        if self.pretrained in shipped:
            return f"pretrained:{self.pretrained}"
        done = (self.folder / "model.safetensors").is_file() and (self.folder / "complete.json").is_file()
        return str(self.folder) if done else None


def sweep_cells(folder: Path) -> tuple[str, list[Cell]]:
    """The experiment's name and its cells, from a sweep folder's ``experiment.json`` (its
    normal form; no validation run, nothing compiled); each cell id is checked against the file's."""
    from robustdrl.experiments.spec import AlgoSpec, EvaluationSpec, Experiment

    path = folder / "experiment.json"
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        evaluation = EvaluationSpec(**{**data["evaluation"], "values": tuple(data["evaluation"]["values"])})
        algos = tuple(AlgoSpec(**{**entry, **{k: tuple(entry[k]) for k in ("alphas", "penalize", "seeds")}})
                      for entry in data["algos"])
        experiment = Experiment(data["name"], data["description"], tuple(data["envs"]), algos, evaluation, str(path),
                                quick=bool(data["quick"]), tier=data.get("tier"))
        cells = experiment.cells()
        listed = list(data["cells"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise InvalidInputError(f"{path}: not a sweep's experiment.json ({type(exc).__name__}: "
                                f"{' '.join(str(exc).split())})") from None
    if [c.cell_id for c in cells] != listed:
        raise InvalidInputError(f"{path}: its cells are not those its entries expand to")
    return experiment.name, cells


def study_agents(study: Study, results: Path) -> list[FieldAgent]:
    """The study's (agent, seed)s in its table's order: the cells of its sweep folder's
    ``experiment.json`` (else of the shipped experiment file) whose label is one of the table's."""
    from robustdrl.agents.base import agent_class
    from robustdrl.pretrained import model_name
    from robustdrl.report import agent_label

    sweep = results / study.sweep
    if (sweep / "experiment.json").is_file():
        name, cells = sweep_cells(sweep)
    else:
        from robustdrl.experiments import load_experiment

        experiment = load_experiment(study.experiment, tier=study.tier)
        name, cells = experiment.name, experiment.cells()
    alpha_free = {c.algo for c in cells if not agent_class(c.algo).uses_risk}
    found = []
    for cell in cells:
        label = agent_label(cell.algo, cell.alpha, cell.risk, cell.penalize, "dr" if cell.randomize else "", alpha_free)
        if label in study.agents:
            over = cell.randomize if isinstance(cell.randomize, str) else cell.overrides.get("uncertainty", "")
            found.append(FieldAgent(label, cell, f"{name}/{model_name(cell.to_json())}", sweep / "cells" / cell.cell_id,
                                    over if isinstance(over, str) else ""))
    return sorted(found, key=lambda a: (study.agents.index(a.label), a.seed))


def recorded(policy: str, results: Path) -> str:
    """A policy as the result files name it: ``pretrained:NAME``, or its run folder as
    ``RESULTS_NAME/SWEEP/cells/CELL_ID`` (``results/hopper-cpu/cells/...``)."""
    if policy.startswith("pretrained:"):
        return policy
    return (Path(results.name) / Path(policy).relative_to(results)).as_posix()


def pending(set_name: str, results: Path, seeds: Sequence[int], only: Sequence[str] | None, folder: Path, suffix: str,
            log: Callable[[str], None] = _log) -> Iterator[tuple[FieldAgent, str, Path]]:
    """(agent, policy, target file) of every trained (agent, seed) of the set whose result file
    under ``folder`` is missing; the untrained ones are named and skipped. The shipped models are
    reread after each agent (a model shipped while a long run goes is used)."""
    from robustdrl.pretrained import list_pretrained

    study = check_set(set_name)
    agents: dict[tuple[str, int], FieldAgent] | None = None  # read at the first missing file
    shipped = set(list_pretrained())
    for label in study.agents:
        if only and label not in only:
            continue
        for seed in seeds:
            target = folder / f"{agent_slug(label)}-s{seed}{suffix}"
            if target.is_file():
                continue
            if agents is None:
                agents = {(a.label, a.seed): a for a in study_agents(study, results)}
            agent = agents.get((label, seed))
            policy = agent.source(shipped) if agent is not None else None
            if agent is None or policy is None:
                log(f"{label} s{seed}: not trained yet, skipped")
                continue
            yield agent, policy, target
        shipped = set(list_pretrained())


def evaluate_missing(set_name: str, results: Path, episodes: int, workers: int = 1, only: Sequence[str] | None = None,
                     seeds: Sequence[int] = DEFAULT_SEEDS, log: Callable[[str], None] = _log) -> list[Path]:
    """Evaluate every (agent, seed) whose grid file is missing on the set's grid
    (:func:`robustdrl.protocol.evaluate_on_set`, ``episodes`` per point), each written atomically
    as soon as it is done; the files written."""
    from robustdrl.protocol import FIELD_POINTS, evaluate_on_set

    written = []
    for agent, policy, target in pending(set_name, results, seeds, only, results / "field_protocol" / set_name,
                                         ".csv.gz", log):
        began = time.perf_counter()
        table = evaluate_on_set(policy, set_name, FIELD_POINTS, episodes=episodes, workers=workers)
        table.insert(0, "agent", agent.label)
        table["randomize"] = agent.trained_over
        table["source"] = recorded(policy, results)
        buffer = io.BytesIO()
        with gzip.GzipFile(fileobj=buffer, mode="wb", mtime=0) as handle:
            handle.write(table.to_csv(index=False).encode())
        atomic_write_bytes(target, buffer.getvalue())
        written.append(target)
        log(f"{agent.label} s{agent.seed}: {len(table)} episodes ({int(table['length'].sum())} env steps) in "
            f"{time.perf_counter() - began:.0f} s on {workers} worker(s); from {policy}")
    return written


def search_missing(set_name: str, results: Path, budget: int = SEARCH_BUDGET, seeds: Sequence[int] = DEFAULT_SEEDS,
                   only: Sequence[str] | None = None, log: Callable[[str], None] = _log) -> list[Path]:
    """One worst-case search per (agent, seed) not yet done, each on the same episode seeds; the
    files written. A file's training seed is its name's; its ``seed`` is the search's episode seed."""
    from robustdrl.search import worst_case_search

    written = []
    for agent, policy, target in pending(set_name, results, seeds, only, results / "field_protocol" / set_name / "search",
                                         ".json", log):
        began = time.perf_counter()
        result = worst_case_search(policy, set_name, budget=budget, episodes_per_candidate=SEARCH_EPISODES,
                                   fresh_episodes=SEARCH_FRESH)
        seconds = time.perf_counter() - began
        data = {"agent": agent.label, "source": recorded(policy, results), "seconds": round(seconds, 1), **result.to_dict()}
        atomic_write_text(target, json.dumps(data, indent=1) + "\n")
        written.append(target)
        log(f"{agent.label} s{agent.seed}: worst found {result.fresh_mean:.1f} at {_where(result.params)} "
            f"(grid {result.grid_fresh_mean:.1f}) in {seconds:.0f} s; from {policy}")
    return written


# ----------------------------------------------------------------------------------------------
# Tables
# ----------------------------------------------------------------------------------------------


def read_grids(set_name: str, results: Path) -> pd.DataFrame:
    """Every episode of the set's grids, each row labelled with its agent: the grid files, or the
    sweep's own set evaluations (``set_results.csv``, rebuilt from its cells where behind)."""
    import pandas as pd

    study = check_set(set_name)
    if set_name in study.sweep_sets:
        from robustdrl.report import label_agents, read_set_results, read_sweep_results

        read_sweep_results(results / study.sweep)  # rebuilds the derived tables from the cells where they are behind
        table = read_set_results(results / study.sweep)
        if table is None or table.empty:
            raise InvalidInputError(f"the sweep {results / study.sweep} has no evaluations on {set_name} yet")
        table.insert(0, "agent", label_agents(table))
        return table
    files = sorted((results / "field_protocol" / set_name).glob("*.csv.gz"))
    if not files:
        raise InvalidInputError(f"no grids under {results / 'field_protocol' / set_name} yet")
    return pd.concat([pd.read_csv(f, dtype={"algo": str, "penalize": str, "randomize": str}).fillna({"randomize": ""})
                      for f in files], ignore_index=True)


def inline_into_page(page: Path, key: str, text: str) -> bool:
    """Write ``text`` into ``page`` between the markers of ``key`` (``results/field_protocol/SET/table.md``);
    whether the page has them."""
    begin = re.compile(rf"<!-- BEGIN {re.escape(key)}(?: \(generated by [^)]*\))? -->")
    end = f"<!-- END {key} -->"
    content = page.read_text(encoding="utf-8")
    found = begin.search(content)
    if found is None or end not in content[found.end():]:
        return False
    tail = content[found.end():].split(end, 1)[1]
    atomic_write_text(page, f"{content[:found.start()]}<!-- BEGIN {key} (generated by {GENERATOR}) -->\n\n"
                            f"{text.strip()}\n\n{end}{tail}")
    return True


def field_heatmap(grids: pd.DataFrame, target: Path, x: str, y: str, optimum: Path | None = None) -> Path:
    """The heatmap of the grids, one panel per agent titled by its label (seeds pooled), and the
    optimum's mean return per point as a last panel (:data:`OPTIMUM_LABEL`) where given."""
    import pandas as pd

    from robustdrl.plots import plot_heatmap

    heat = grids.copy()
    # plot_heatmap titles a panel by its algorithm and α: the label as the algorithm, no α.
    heat["algo"] = heat["agent"]
    heat["alpha"] = float("nan")
    if optimum is not None:
        template = heat.iloc[0]
        best = pd.read_csv(optimum).rename(columns={"mean_return": "return"})
        best = best.assign(env=template["env"], param=template["param"], algo=OPTIMUM_LABEL, alpha=float("nan"),
                           risk=template.get("risk"), penalize=template["penalize"], randomize="", seed=0, episode=0)
        heat = pd.concat([heat, best], ignore_index=True)
    return plot_heatmap(heat, target, x, y)


def tabulate(set_name: str, results: Path, out: Path, page: Path | None = None, reference: str | None = None) -> str:
    """The set's grid table (see the module's docstring): its files written, its markdown returned."""
    import pandas as pd

    from robustdrl.envs.params import UNCERTAINTY_SETS
    from robustdrl.protocol import (
        FIELD_POINTS,
        comparison_families,
        grid_scores,
        protocol_summary,
        summary_markdown,
        verdict_markdown,
    )

    study = check_set(set_name)
    grids = read_grids(set_name, results)
    scores = grid_scores(grids)
    scores["agent"] = pd.Categorical(scores["agent"], list(study.agents), ordered=True)
    scores = scores.sort_values(["agent", "seed"])
    scores["agent"] = scores["agent"].astype(str)
    summary, reference = protocol_summary(scores, reference=reference)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / f"{set_name}_seeds.csv", scores.to_csv(index=False, float_format="%.6g"))
    atomic_write_text(out / f"{set_name}.csv", summary.to_csv(index=False, float_format="%.6g"))
    episodes = int(grids.groupby(["agent", "seed"])["episode"].nunique().min())
    verdict_scores = grid_scores(grids)
    main, explored = comparison_families(verdict_scores, HEADLINES.get(set_name, []),
                                         family_name(set_name, "worst case (fresh episodes)"))
    atomic_write_text(out / f"{set_name}_verdicts.csv",
                      pd.DataFrame([*main.rows(), *explored.rows()]).to_csv(index=False, float_format="%.6g"))
    text = "\n".join([*summary_markdown(summary, reference, FIELD_POINTS, episodes), "",
                      *verdict_markdown(main, explored, verdict_scores), ""])
    atomic_write_text(results / "field_protocol" / set_name / "table.md", text)
    if page is not None:
        inline_into_page(page, f"results/field_protocol/{set_name}/table.md", text)
    coords = list(UNCERTAINTY_SETS[set_name].names)
    if len(coords) == 2:
        optimum = out / OPTIMUM_FILES[set_name] if set_name in OPTIMUM_FILES else None
        field_heatmap(grids, out / f"{set_name}_heatmap.png", coords[0], coords[1],
                      optimum if optimum is not None and optimum.is_file() else None)
    return text


def _where(params: dict[str, float]) -> str:
    return ", ".join(f"{name} {value:.3g}" for name, value in params.items())


def _by_grid(d: dict[str, Any]) -> bool:
    """Whether a seed's worst case is the grid's point: chosen on the search-time estimates (the
    search's best candidate and the grid's worst point, each on its own episodes), so that the
    fresh episodes that then score it played no part in the choice."""
    return d["grid_mean"] < d["search_mean"]


def _search_rows(found: list[dict[str, Any]]) -> pd.DataFrame:
    """Per (agent, seed): the search's and the grid's worst points re-scored on the fresh episodes,
    and the worst case — the one of the two with the lower search-time estimate, scored fresh —
    with the physics and fresh-episode CI of each."""
    import pandas as pd

    rows = []
    for d in found:
        by_grid = _by_grid(d)
        rows.append({"agent": d["agent"], "seed": d["training_seed"], "search": d["fresh_mean"], "grid": d["grid_fresh_mean"],
                     "lower": d["grid_fresh_mean"] if by_grid else d["fresh_mean"],
                     "lower_from": "grid" if by_grid else "search",
                     "search_ci_low": d["fresh_ci"][0], "search_ci_high": d["fresh_ci"][1],
                     "grid_ci_low": d["grid_fresh_ci"][0], "grid_ci_high": d["grid_fresh_ci"][1],
                     **{f"search_{k}": v for k, v in d["params"].items()},
                     **{f"grid_{k}": v for k, v in d["grid_params"].items()}})
    return pd.DataFrame(rows)


def _training_seed(path: Path) -> int:
    """The training seed of a search file, from its name (``<agent>-s<seed>.json``): the file's own
    ``seed`` is the search's episode seed."""
    match = re.search(r"-s(\d+)$", path.stem)
    if match is None:
        raise InvalidInputError(f"{path}: a search file is named <agent>-s<seed>.json")
    return int(match.group(1))


def search_table(set_name: str, results: Path, out: Path, page: Path | None = None) -> str:
    """The worst case per agent over its seeds' searches (IQM over seeds [interval]): per seed the
    lower of the search's and the same-budget grid's worst points, both re-scored on fresh
    episodes; its files written, its markdown returned."""
    import pandas as pd

    from robustdrl.protocol import (
        comparison_families,
        interval_note,
        interval_text,
        seed_summary,
        verdict_markdown,
    )
    from robustdrl.search import plan_budget

    study = check_set(set_name)
    folder = results / "field_protocol" / set_name / "search"
    files = sorted(folder.glob("*.json"))
    if not files:
        raise InvalidInputError(f"no searches under {folder} yet")
    found = [{**json.loads(f.read_text()), "training_seed": _training_seed(f)} for f in files]
    settings = {tuple(d[k] for k in SEARCH_SETTINGS) for d in found}
    if len(settings) > 1:  # pooling searches of different budgets would mix estimates of different quality
        raise InvalidInputError(f"the searches under {folder} differ in {', '.join(SEARCH_SETTINGS)}: "
                                f"{sorted(settings)}; remove the files of the settings not wanted")
    order = {label: i for i, label in enumerate(study.agents)}
    found.sort(key=lambda d: (order.get(d["agent"], len(order)), d["training_seed"]))
    scores = _search_rows(found)
    summary = seed_summary(scores, columns=("lower", "search", "grid"))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / f"{set_name}_search.csv", scores.to_csv(index=False, float_format="%.6g"))
    first = found[0]
    lines = ["| agent | seeds | worst case | found by the search | on the grid | the worst case's physics, per seed |",
             "| --- | ---: | --- | --- | --- | --- |"]
    for _, row in summary.iterrows():
        where = "; ".join(f"s{d['training_seed']} ({'grid' if _by_grid(d) else 'search'}): "
                          + _where(d["grid_params"] if _by_grid(d) else d["params"])
                          for d in found if d["agent"] == row["agent"])
        lines.append(f"| {row['agent']} | {int(row['seeds'])} | {interval_text(row, 'lower')} | "
                     f"{interval_text(row, 'search')} | {interval_text(row, 'grid')} | {where} |")
    plan = plan_budget(first["budget"], len(first["params"]), first["episodes_per_candidate"])
    evolved = plan.population * (plan.generations + 1)
    k = first["grid_points"]
    note = (f"{interval_note(summary)}, of each seed's return at its worst point, re-estimated on "
            f"{first['fresh_episodes']} fresh episodes (the same for every agent); the worst case is, per seed, the "
            f"search's or the grid's point, whichever has the lower search-time estimate, scored on the fresh episodes "
            f"(which played no part in the choice). Search: "
            f"{first['budget']} episodes, {evolved} candidates of differential evolution at "
            f"{first['episodes_per_candidate']} episodes each (the same episode seeds for every candidate and agent), "
            f"then the {plan.finalists} best re-scored on {plan.extra} more episodes each. Grid: the largest full grid "
            f"within the budget, {k}^{len(first['params'])} = {k ** len(first['params'])} points at "
            f"{first['episodes_per_candidate']} episodes each. Each seed's CIs over the fresh episodes: "
            f"`{set_name}_search.csv`.")
    worst = scores.rename(columns={"lower": "worst"})
    main, explored = comparison_families(worst, HEADLINES.get(set_name, []),
                                         family_name(set_name, "worst case (search, fresh episodes)"))
    atomic_write_text(out / f"{set_name}_search_verdicts.csv",
                      pd.DataFrame([*main.rows(), *explored.rows()]).to_csv(index=False, float_format="%.6g"))
    text = "\n".join([*lines, "", note, "", *verdict_markdown(main, explored, worst), ""])
    atomic_write_text(results / "field_protocol" / set_name / "search.md", text)
    if page is not None:
        inline_into_page(page, f"results/field_protocol/{set_name}/search.md", text)
    return text


# ----------------------------------------------------------------------------------------------
# The command
# ----------------------------------------------------------------------------------------------


def run_field_protocol(set_name: str, results: str | Path = "results", out: str | Path = "docs/results/field_protocol",
                       page: str | Path | None = None, *, search: bool = False, table_only: bool = False,
                       episodes: int | None = None, workers: int = 1, only: Sequence[str] | None = None,
                       reference: str | None = None, budget: int = SEARCH_BUDGET,
                       seeds: Sequence[int] = DEFAULT_SEEDS, log: Callable[[str], None] = _log) -> str:
    """``robustdrl protocol SET``: evaluate (or, with ``search``, search) every trained (agent,
    seed) of the set still missing, unless ``table_only``, then write the tables and return the
    markdown. ``page`` (default: ``OUT.md`` beside ``OUT`` where it exists) receives the tables
    between its markers; ``episodes`` per grid point default to M2TD3's 30; ``reference`` is the
    agent scored 1 (default: M2TD3, else TD3 + DR)."""
    from robustdrl.validation import check_int, check_seed

    study = check_set(set_name)
    results, out = Path(results), Path(out)
    if not results.is_dir():
        raise InvalidInputError(f"results folder {results} does not exist" if not results.exists()
                                else f"results folder {results} is not a folder")
    if page is None:
        beside = out.parent / f"{out.name}.md"
        page = beside if beside.is_file() else None
    elif not Path(page).is_file():
        raise InvalidInputError(f"page {page} does not exist")
    page = Path(page) if page is not None else None
    check_int(workers, "workers", 1)
    check_int(budget, "budget", 1)
    if episodes is not None:
        check_int(episodes, "episodes", 2)
    seeds = [check_seed(s, "seeds") for s in seeds]
    unknown = [label for label in only or () if label not in study.agents]
    if unknown:
        raise InvalidInputError(f"no agent {unknown[0]!r} in the {set_name} table; its agents: {', '.join(study.agents)}")
    if search:
        if not table_only:
            search_missing(set_name, results, budget, seeds, only, log)
        return search_table(set_name, results, out, page)
    if not table_only and set_name not in study.sweep_sets:
        from robustdrl.protocol import FIELD_EPISODES

        evaluate_missing(set_name, results, FIELD_EPISODES if episodes is None else episodes, workers, only, seeds, log)
    return tabulate(set_name, results, out, page, reference)


__all__ = ["DEFAULT_SEEDS", "FIELD_AGENTS", "FIELD_SETS", "HEADLINES", "OPTIMUM_LABEL", "SEARCH_BUDGET", "STUDIES",
           "FieldAgent", "Study", "agent_slug", "check_set", "evaluate_missing", "family_name", "field_heatmap",
           "inline_into_page", "pending", "read_grids", "recorded", "run_field_protocol", "search_missing",
           "search_table", "study_agents", "sweep_cells", "tabulate"]
