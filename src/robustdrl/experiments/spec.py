"""Experiment files: what a robustness study is, read from YAML and checked before anything runs.

A study is a grid — envs × algorithms (with config names and overrides) × α × penalize modes ×
seeds — where every *cell* is trained once and then evaluated on a grid of perturbed physics. The
file is read with ``yaml.safe_load`` (no tags, no code) and validated completely up front, because
a typo found after three hours of training costs three hours: every error names the file, the key
path (``algos[1].alpha[0]``) and what is allowed.

Format (see ``experiments/cartpole.yaml`` for a full example)::

    name: cartpole                     # optional, default: the file's stem
    description: ...                   # optional
    envs: [CartPole-v1]
    seeds: [0, 1, 2, 3, 4]
    steps: 50000                       # default env steps per cell
    evaluation:
      param: pole_length
      values: "0.5:2.0:16"             # start:stop:count (inclusive) or a list of numbers
      episodes: 20                     # default 20
      seed: 0                          # episode i starts from reset(seed + i); default 0
      set: cartpole-2d                 # optional: also a named uncertainty set's grid (set_points per dimension,
      set_points: 10                   #   default 10; see `robustdrl params ENV --sets`)
      search: {budget: 2000}           # optional, with set: a worst-case search over it (also
                                       #   episodes_per_candidate, default 10; fresh_episodes, default 100)
    algos:
      - algo: qrdqn
        config: cartpole               # default: the algo's config named after the env
        alpha: [0, 1, 3, 5, 7]         # default [0]
        penalize: [both]               # default [both]
      - algo: qrdqn
        risk: cvar                     # a measure of robustdrl.risk (default mean_std: mean - alpha*std);
        alpha: [0.1, 0.25]             #   alpha then lists its parameters (required): here CVaR's beta
      - algo: ppo                      # no distributional critic: runs once per seed,
        config: ppo-cartpole           #   with alpha 0 and penalize none (no alpha/penalize keys)
        steps: 100000                  # per-entry steps / seeds override the top level
        overrides: {n_epochs: 10}      # any field of the algo's config class
        label: ppo10                   # optional name in cell ids (default: the config name)
    quick:                             # optional, used by --quick: a smaller version of the study
      seeds: [0, 1]
      steps: 30000                     # replaces every entry's steps
      alpha: [0, 1, 3]                 # keeps only these α (entries left with none are dropped)
      penalize: [both]                 # keeps only these modes
      values: "0.5:2.0:8"
      episodes: 10
    checkpoint_every: 10000            # optional: env steps between the checkpoints of a cell in progress (a fast-path unit: per agent)
    loop: auto                         # optional (also per entry): auto, jax (the fast path) or gymnasium
    batch: seeds                       # optional (also per entry): which fast-path cells share one
                                       #   vmapped program: seeds (an entry's seeds at each α and
                                       #   penalize mode, the default) or entry (all of an entry's cells)
                                       #   (--only a part of such a program trains that part alone,
                                       #   which can change its numbers: select whole programs)
    tiers:                             # optional, used by --tier NAME: named versions of the study
      cpu:                             #   with the keys of quick:, which may also hold
        description: why it departs    #   how it departs from the full study (shown in reports)
        configs: {tqc: tqc-default}    #   config swaps per algo (cell ids follow the config name)
        steps: 150000                  #   (and loop, batch: replacing every entry's)

Algorithms without a distributional critic (``uses_risk = False``: SAC, PPO) ignore α and
penalize, so multiplying them over the α grid would only repeat the same run: they run once per
seed with α = 0 and penalize ``none``, and an ``alpha`` or ``penalize`` key on them is refused.
"""

from __future__ import annotations

import dataclasses
import json
import numbers
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from robustdrl.agents import ALGOS
from robustdrl.agents.base import agent_class
from robustdrl.envs import make_env
from robustdrl.envs.params import get_uncertainty_set
from robustdrl.errors import InvalidInputError
from robustdrl.evaluation import parse_values
from robustdrl.experiments.files import find_experiment, shipped_experiments
from robustdrl.fastpath import FAST_ALGOS
from robustdrl.loops import LOOPS, takes_fast_path
from robustdrl.perturb import ADVERSARIES, PERTURBATIONS, check_space, is_perturbation
from robustdrl.randomize import make_randomization
from robustdrl.risk import DEFAULT_RISK, RISK_MEASURES, check_risk_param
from robustdrl.search import plan_budget
from robustdrl.validation import INT_LIMIT, PENALIZE_MODES, SEED_LIMIT, finite_float, replace_config, show

TOP_KEYS = ("name", "description", "envs", "seeds", "steps", "evaluation", "algos", "quick", "tiers",
            "checkpoint_every", "loop", "batch")
DEFAULT_CHECKPOINT_EVERY = 10_000
ALGO_KEYS = ("algo", "config", "label", "risk", "alpha", "penalize", "steps", "seeds", "overrides", "randomize", "loop",
             "batch")
# Which training loop a cell takes (robustdrl.loops.LOOPS, decided by robustdrl.loops.takes_fast_path):
# auto (the fast path for the algorithms in robustdrl.fastpath.AUTO_FAST_ALGOS on JAX-native envs,
# else the host loop), jax (the fast path: an entry's seeds vmapped in one program; see batch) or
# gymnasium (the host loop). A cell's numbers depend on its loop, so a non-default loop is part of
# the experiment's normal form.
DEFAULT_LOOP = "auto"
# Which fast-path cells train side by side in one vmapped program: seeds (an entry's seeds at each
# (α, penalize), the default) or entry (every cell of the entry, one compilation for all; entries
# that differ only in α and penalize share it). A cell's numbers depend on the batch it ran in
# (float rounding, compounded over training), so a non-default batch is part of the experiment's
# normal form.
BATCHES = ("seeds", "entry")
DEFAULT_BATCH = "seeds"
EVALUATION_KEYS = ("param", "values", "episodes", "seed", "set", "set_points", "search")
SEARCH_KEYS = ("budget", "episodes_per_candidate", "fresh_episodes")
QUICK_KEYS = ("seeds", "steps", "alpha", "penalize", "values", "episodes")
# A tier (quick: included) may also swap configs (``configs: {tqc: tqc-default}``), move every
# entry to another loop or batch, and say how it departs from the full study (``description``,
# shown in reports).
TIER_KEYS = (*QUICK_KEYS, "configs", "loop", "batch", "description")
_TIER_NAME = re.compile(r"^[a-z][a-z0-9-]*$")
_ID_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")


@dataclass(frozen=True)
class EvaluationSpec:
    """The robustness grid every cell is tested on: ``episodes`` episodes at each value of ``param``."""

    param: str
    values: tuple[float, ...]
    episodes: int = 20
    seed: int = 0
    set_name: str | None = None  # a named uncertainty set, evaluated on its grid as well
    set_points: int = 10
    search_budget: int | None = None  # a worst-case search over the set, with this many episodes
    search_episodes: int = 10  # per candidate
    search_fresh: int = 100

    def to_json(self) -> dict[str, Any]:
        """The fields, leaving out the optional set and search ones when unused (so the normal form
        of an experiment without them is what it always was)."""
        data = {**dataclasses.asdict(self), "values": list(self.values)}
        if self.set_name is None:
            data = {k: v for k, v in data.items() if not k.startswith(("set_", "search_"))}
        elif self.search_budget is None:
            data = {k: v for k, v in data.items() if not k.startswith("search_")}
        return data


@dataclass(frozen=True)
class AlgoSpec:
    """One entry of ``algos:``. ``config`` is ``None`` when the file leaves it to the env's default."""

    algo: str
    config: str | None
    label: str | None
    alphas: tuple[float, ...]
    penalize: tuple[str, ...]
    steps: int
    seeds: tuple[int, ...]
    overrides: dict[str, Any] = field(default_factory=dict)
    uses_risk: bool = True
    risk: str = DEFAULT_RISK  # the risk measure; ``alphas`` are its parameters
    randomize: dict[str, Any] | str | None = None  # domain randomisation of the training physics (or a set name)
    loop: str = DEFAULT_LOOP  # one of LOOPS
    batch: str = DEFAULT_BATCH  # one of BATCHES


@dataclass(frozen=True)
class Cell:
    """One trained agent and its evaluation: the unit of results (one run folder, one row set)."""

    env: str
    algo: str
    config: str
    label: str
    alpha: float
    penalize: str
    seed: int
    steps: int
    overrides: dict[str, Any]
    evaluation: EvaluationSpec
    risk: str = DEFAULT_RISK  # the risk measure; ``alpha`` is its parameter
    randomize: dict[str, Any] | str | None = None  # {name: [low, high] | "low:high" | {values: [...]}} or a set name
    loop: str = DEFAULT_LOOP  # one of LOOPS
    batch: str = DEFAULT_BATCH  # one of BATCHES

    @property
    def cell_id(self) -> str:
        """E.g. ``CartPole-v1__qrdqn__cartpole__a1__both__s0``: readable and safe as a folder name.

        Another measure than mean − α·std replaces ``a1`` by its name and parameter (``cvar0.25``)."""
        measure = f"a{self.alpha:g}" if self.risk == DEFAULT_RISK else f"{self.risk}{self.alpha:g}"
        parts = [self.env, self.algo, self.label, measure, self.penalize, f"s{self.seed}"]
        return "__".join(_ID_UNSAFE.sub("-", p) for p in parts)

    def to_json(self) -> dict[str, Any]:
        data = _without_default_risk(dataclasses.asdict(self))
        data["evaluation"] = self.evaluation.to_json()
        data["cell_id"] = self.cell_id
        return data

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> Cell:
        evaluation = dict(data["evaluation"])
        evaluation["values"] = tuple(evaluation["values"])
        fields = {k: v for k, v in data.items() if k not in ("cell_id", "evaluation")}
        return cls(**fields, evaluation=EvaluationSpec(**evaluation))


@dataclass(frozen=True)
class Experiment:
    """A validated experiment file. :meth:`cells` expands it; :meth:`to_json` is its normal form."""

    name: str
    description: str
    envs: tuple[str, ...]
    algos: tuple[AlgoSpec, ...]
    evaluation: EvaluationSpec
    source: str
    quick: bool = False
    tier: str | None = None  # a named tier of the file (``quick`` for --quick), None for the full study
    tier_description: str = ""
    # Env steps between a host cell's checkpoints; not part of the normal form (it decides no number).
    checkpoint_every: int = DEFAULT_CHECKPOINT_EVERY

    def cells(self) -> list[Cell]:
        """envs × algos × α × penalize × seeds, in that nesting order (the order of every table)."""
        return [cell for env in self.envs for spec in self.algos for cell in _entry_cells(env, spec, self.evaluation)]

    def to_json(self) -> dict[str, Any]:
        """Everything that decides the results (not the file's location): compared on resume."""
        return {
            "name": self.name,
            "description": self.description,
            "quick": self.quick,
            "envs": list(self.envs),
            "evaluation": self.evaluation.to_json(),
            "algos": [{**_without_default_risk(dataclasses.asdict(a)), "alphas": list(a.alphas),
                       "penalize": list(a.penalize), "seeds": list(a.seeds)} for a in self.algos],
            "cells": [c.cell_id for c in self.cells()],
            # Only named tiers add the key, so the normal form of full and quick studies is unchanged.
            **({"tier": self.tier} if self.tier not in (None, "quick") else {}),
        }


def _without_default_risk(data: dict[str, Any]) -> dict[str, Any]:
    """The normal form of mean − α·std entries and cells has no ``risk`` key, of entries and cells
    without domain randomisation no ``randomize`` key, and of those on the default loop or batch no
    ``loop`` or ``batch`` key (as before any of them existed)."""
    return {k: v for k, v in data.items()
            if not ((k == "risk" and v == DEFAULT_RISK) or (k == "randomize" and v is None)
                    or (k == "loop" and v == DEFAULT_LOOP) or (k == "batch" and v == DEFAULT_BATCH))}


def _entry_cells(env: str, spec: AlgoSpec, evaluation: EvaluationSpec) -> list[Cell]:

    config = spec.config or agent_class(spec.algo).default_config_name(env)
    return [Cell(env, spec.algo, config, spec.label or config, alpha, penalize, seed, spec.steps,
                 dict(spec.overrides), evaluation, spec.risk, spec.randomize, spec.loop, spec.batch)
            for penalize in spec.penalize for alpha in spec.alphas for seed in spec.seeds]


# ----------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------


class _Checker:
    """Type checks that raise one-line errors naming the file and the key path."""

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, key: str, message: str) -> None:
        where = f"{self.source}: {key}" if key else self.source
        raise InvalidInputError(f"{where}: {message}")

    def mapping(self, value: Any, key: str, allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> dict[str, Any]:
        if not isinstance(value, dict):
            self.fail(key, f"must be a mapping with keys {', '.join(allowed)}; got {_kind(value)}")
        for name in value:
            if not isinstance(name, str) or name not in allowed:
                self.fail(_join(key, str(name)), f"unknown key; allowed here: {', '.join(allowed)}")
        for name in required:
            if name not in value:
                self.fail(_join(key, name), f"is required (allowed keys here: {', '.join(allowed)})")
        return value

    def string(self, value: Any, key: str) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(key, f"must be a non-empty string; got {_kind(value)}")
        return value

    def integer(self, value: Any, key: str, minimum: int, limit: int = INT_LIMIT) -> int:
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or not minimum <= value < limit:
            self.fail(key, f"must be an integer >= {minimum} and < 2**{limit.bit_length() - 1}; got {show(value)}")
        return int(value)

    def number(self, value: Any, key: str, minimum: float | None = None) -> float:
        number = finite_float(value)
        if number is None:
            self.fail(key, f"must be a finite number; got {show(value)}")
        if minimum is not None and number < minimum:
            self.fail(key, f"must be >= {minimum:g}; got {show(value)}")
        return number

    def items(self, value: Any, key: str, what: str) -> list[Any]:
        if not isinstance(value, list):
            self.fail(key, f"must be a list of {what}; got {_kind(value)}")
        if not value:
            self.fail(key, f"must not be empty (a list of {what})")
        return value

    def unique(self, values: list[Any], key: str) -> None:
        seen = set()
        for i, v in enumerate(values):
            if v in seen:
                self.fail(f"{key}[{i}]", f"repeats {v!r}; every entry must be distinct")
            seen.add(v)

    def seeds(self, value: Any, key: str) -> tuple[int, ...]:
        seeds = [self.integer(s, f"{key}[{i}]", 0, SEED_LIMIT) for i, s in enumerate(self.items(value, key, "integers >= 0"))]
        self.unique(seeds, key)
        return tuple(seeds)

    def alphas(self, value: Any, key: str) -> tuple[float, ...]:
        items = self.items(value, key, "numbers >= 0")
        alphas = [self.number(a, f"{key}[{i}]", 0.0) for i, a in enumerate(items)]
        self.unique(alphas, key)
        return tuple(alphas)

    def penalize(self, value: Any, key: str) -> tuple[str, ...]:

        modes = []
        for i, mode in enumerate(self.items(value, key, f"modes ({', '.join(PENALIZE_MODES)})")):
            if mode not in PENALIZE_MODES:
                self.fail(f"{key}[{i}]", f"must be one of {', '.join(PENALIZE_MODES)}; got {mode!r}")
            modes.append(mode)
        self.unique(modes, key)
        return tuple(modes)

    def values(self, value: Any, key: str) -> tuple[float, ...]:

        if isinstance(value, str):
            try:
                return tuple(parse_values(value))
            except InvalidInputError as exc:
                self.fail(key, str(exc))
        items = self.items(value, key, "numbers, or a string start:stop:count")
        values = [self.number(v, f"{key}[{i}]") for i, v in enumerate(items)]
        self.unique(values, key)
        return tuple(values)


def _kind(value: Any) -> str:
    if value is None:
        return "nothing (null)"
    names = {str: "a string", bool: "a boolean", int: "an integer", float: "a number", list: "a list", dict: "a mapping"}
    if isinstance(value, dict | list):
        return names[type(value)]
    return f"{names.get(type(value), type(value).__name__)} {show(value)}"


def _join(prefix: str, key: str) -> str:
    return f"{prefix}.{key}" if prefix else key


def load_experiment(path: str | Path, quick: bool = False, tier: str | None = None) -> Experiment:
    """Read and fully validate an experiment file (see the module docstring for the format).

    Args:
      path: a YAML file, or the name of a shipped experiment (:func:`shipped_experiments`).
      quick: apply the file's ``quick:`` section (an error if it has none); the same as ``tier="quick"``.
      tier: apply the named section of the file's ``tiers:`` (an error if it has none of that name).

    Every env is built once and every (env, algo entry, penalize mode) agent is constructed once,
    so everything the agent classes refuse (an unknown config field, a discrete algo on a continuous
    env, TQC with ``penalize: test``) is refused here, before any cell trains.
    Raises :class:`InvalidInputError` naming the file and the key.
    """
    file = find_experiment(path)
    check = _Checker(str(path) if Path(path).is_file() else str(file))
    top = check.mapping(_read_yaml(check, file), "", TOP_KEYS, required=("envs", "seeds", "evaluation", "algos"))
    name, description, envs, seeds, steps, checkpoint_every = _read_header(check, top, file)
    evaluation = _read_evaluation(check, top)
    tier = "quick" if _check_tier_flags(quick, tier) else tier
    tiers = _read_tiers(check, top)
    reduction = _chosen_tier(check, tiers, tier)
    loop = _read_loop(check, top, "loop", DEFAULT_LOOP)
    batch = _read_batch(check, top, "batch", DEFAULT_BATCH)
    algos = [_algo_entry(check, entry, f"algos[{i}]", seeds, steps, loop, batch)
             for i, entry in enumerate(check.items(top["algos"], "algos", "algorithm entries"))]
    _check_envs(check, envs, algos, evaluation, tiers)
    _check_distinct_cells(check, envs, algos, evaluation)
    if tier is not None:
        algos = _tier_algos(check, envs, algos, reduction, tier)
        evaluation = dataclasses.replace(evaluation, values=reduction.get("values") or evaluation.values,
                             episodes=reduction.get("episodes") or evaluation.episodes)
    _check_learning_starts(check, algos, _tier_key(tier) if tier is not None else "algos")
    experiment = Experiment(name, description, tuple(envs), tuple(algos), evaluation, check.source, tier == "quick",
                            tier, reduction.get("description", ""), checkpoint_every)
    ids = [c.cell_id for c in experiment.cells()]
    if len(set(ids)) != len(ids):
        check.fail(_tier_key(tier), "makes two algos entries give the same cells; give them distinct labels")
    return experiment


def _check_learning_starts(check: _Checker, algos: list[AlgoSpec], where: str) -> None:
    """Every cell trains past its config's ``learning_starts``: one that does not would make no
    gradient step and still be reported as trained."""
    for spec in algos:
        cls = agent_class(spec.algo)
        config = replace_config(cls.named_configs[spec.config], spec.overrides) if spec.config else None
        starts = getattr(config, "learning_starts", None)
        if spec.steps is not None and starts is not None and spec.steps <= starts:
            check.fail(where, f"trains {spec.algo} ({spec.config}) for {spec.steps} steps, which do not exceed its "
                       f"learning_starts = {starts}: no gradient step would be made; give more steps, another "
                       "config (configs:) or overrides: {learning_starts: N}")


def _read_yaml(check: _Checker, file: Path) -> Any:
    """The file's YAML document (safe loader: plain data, nothing constructed)."""
    import yaml

    try:
        return yaml.safe_load(file.read_text(encoding="utf-8"))
    except (ValueError, RecursionError) as exc:  # an over-long integer literal; nesting too deep
        check.fail("", f"is not valid YAML ({exc.__class__.__name__}: {show(str(exc), 80)})")
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        check.fail("", f"is not valid YAML{where} ({getattr(exc, 'problem', None) or exc.__class__.__name__})")
    except (OSError, UnicodeDecodeError) as exc:
        check.fail("", f"cannot be read ({exc.__class__.__name__}: {exc})")


def _read_header(check: _Checker, top: dict[str, Any], file: Path) -> tuple:
    """name, description, envs, seeds, steps (None: each config's own) and checkpoint_every."""
    name = check.string(top.get("name", file.stem), "name")
    if _ID_UNSAFE.search(name):
        check.fail("name", f"may hold only letters, digits, '.', '_' and '-'; got {name!r}")
    description = top.get("description", "")
    if not isinstance(description, str):
        check.fail("description", f"must be a string; got {_kind(description)}")
    envs = [check.string(e, f"envs[{i}]") for i, e in enumerate(check.items(top["envs"], "envs", "env ids"))]
    check.unique(envs, "envs")
    seeds = check.seeds(top["seeds"], "seeds")
    steps = check.integer(top["steps"], "steps", 1) if "steps" in top else None
    checkpoint_every = check.integer(top.get("checkpoint_every", DEFAULT_CHECKPOINT_EVERY), "checkpoint_every", 1)
    return name, description, envs, seeds, steps, checkpoint_every


def _read_evaluation(check: _Checker, top: dict[str, Any]) -> EvaluationSpec:
    """The ``evaluation:`` section (the full grid; a tier may shorten it)."""
    ev = check.mapping(top["evaluation"], "evaluation", EVALUATION_KEYS, required=("param", "values"))
    return EvaluationSpec(check.string(ev["param"], "evaluation.param"), check.values(ev["values"], "evaluation.values"),
                          check.integer(ev.get("episodes", 20), "evaluation.episodes", 1),
                          check.integer(ev.get("seed", 0), "evaluation.seed", 0, SEED_LIMIT), **_set_and_search(check, ev))


def _check_tier_flags(quick: bool, tier: str | None) -> bool:
    """Whether the quick tier is asked for; ``quick`` with another tier is refused."""
    if quick and tier not in (None, "quick"):
        raise InvalidInputError(f"--quick and --tier {tier} are exclusive: --quick is the tier 'quick'")
    return quick


def _tier_key(tier: str | None) -> str:
    return "quick" if tier == "quick" else f"tiers.{tier}"


def _chosen_tier(check: _Checker, tiers: dict[str, dict[str, Any]], tier: str | None) -> dict[str, Any]:
    """The reduction of the tier asked for ({} for the full experiment); an unknown tier is refused."""
    if tier is None:
        return {}
    if tier not in tiers:
        if tier == "quick":
            check.fail("quick", "--quick needs a quick: section in the file (allowed keys: " + ", ".join(TIER_KEYS) + ")")
        allowed = ", ".join(sorted(tiers)) or "none (the file has no tiers: section)"
        check.fail("tiers", f"has no tier {tier!r}; allowed: {allowed}")
    return tiers[tier]


def _check_envs(check: _Checker, envs: list[str], algos: list[AlgoSpec], evaluation: EvaluationSpec,
                tiers: dict[str, dict[str, Any]]) -> None:
    """Each env is built once: the grids (full and every tier's) fit its parameter space, every
    algos entry's agent can be built on it, and the uncertainty set (if any) exists there."""

    grids = [("evaluation.values", evaluation.values)] + [
        (f"{_tier_key(name)}.values", t["values"]) for name, t in tiers.items() if "values" in t]
    for i, env_id in enumerate(envs):
        try:
            env = make_env(env_id)
        except InvalidInputError as exc:
            check.fail(f"envs[{i}]", str(exc))
        try:
            for key, grid in grids:
                _check_grid(check, env, env_id, f"envs[{i}]", evaluation.param, key, grid)
            for j, spec in enumerate(algos):
                _check_agent(check, spec, f"algos[{j}]", env_id, env)
                _check_loop(check, spec, f"algos[{j}]", env_id)
            if evaluation.set_name is not None:
                _check_set(check, evaluation, env_id, env)
        finally:
            env.close()


def _check_loop(check: _Checker, spec: AlgoSpec, key: str, env_id: str) -> None:
    """``loop: jax`` needs an algorithm with a fast path and a JAX-native env; ``batch: entry``
    needs cells that take the fast path (host cells train one by one)."""
    try:
        fast = takes_fast_path(spec.algo, env_id, spec.loop)
    except InvalidInputError as exc:
        check.fail(f"{key}.loop", str(exc))
    if spec.batch != DEFAULT_BATCH and not fast:
        check.fail(f"{key}.batch", f"batch {spec.batch} needs the fast path, and {spec.algo} on {env_id} with loop "
                   f"{spec.loop} takes the host loop; use loop jax ({', '.join(FAST_ALGOS)} on a JAX-native env) "
                   f"or batch {DEFAULT_BATCH}")


def _check_perturbation_grid(check: _Checker, env: Any, env_id: str, param: str, key: str,
                             grid: Sequence[float]) -> None:
    """An action or observation perturbation as the evaluation axis: its values in range and the
    env's spaces able to take it; the trained-adversary axes need an adversary no file names."""
    if param in ADVERSARIES:
        check.fail("evaluation.param", f"{param} needs a trained adversary, which an experiment file does not name; "
                   "evaluate the cells with robustdrl evaluate --adversary RUN")
    try:
        check_space(param, env, env_id)
    except InvalidInputError as exc:
        check.fail("evaluation.param", str(exc))
    for j, value in enumerate(grid):
        try:
            PERTURBATIONS[param].check(value)
        except InvalidInputError as exc:
            check.fail(f"{key}[{j}]", str(exc))


def _check_grid(check: _Checker, env: Any, env_id: str, env_key: str, param: str, key: str, grid: Sequence[float]) -> None:
    if is_perturbation(param):
        _check_perturbation_grid(check, env, env_id, param, key, grid)
        return
    if not env.family.specs:
        check.fail(env_key, f"{env_id} has no perturbable parameters to evaluate on")
    if env.family.spec(param) is None:
        try:
            env.family.validate({param: 1.0}, env_id)
        except InvalidInputError as exc:
            check.fail("evaluation.param", str(exc))
    for j, value in enumerate(grid):
        try:
            env.family.validate({param: value}, env_id)
        except InvalidInputError as exc:
            check.fail(f"{key}[{j}]", str(exc))


def _check_distinct_cells(check: _Checker, envs: list[str], algos: list[AlgoSpec], evaluation: EvaluationSpec) -> None:
    """No two algos entries give the same cell id."""
    seen: dict[str, int] = {}
    for env_id in envs:
        for j, spec in enumerate(algos):
            for cell in _entry_cells(env_id, spec, evaluation):
                if cell.cell_id in seen:
                    check.fail(f"algos[{j}]", f"gives cell {cell.cell_id} a second time (also from algos[{seen[cell.cell_id]}]); "
                               "give one of the two entries a distinct label:")
                seen[cell.cell_id] = j


def _tier_algos(check: _Checker, envs: list[str], algos: list[AlgoSpec], reduction: dict[str, Any],
                tier: str) -> list[AlgoSpec]:
    """The algos entries the tier keeps, with its configs and steps; its configs checked on every env."""

    kept = [a for a in (_tier_entry(a, reduction) for a in algos) if a is not None]
    where = _tier_key(tier)
    if not kept:
        check.fail(where, "leaves no cell to run (its alpha/penalize lists match no algos entry)")
    if reduction.get("configs"):
        for env_id in envs:
            env = make_env(env_id)
            try:
                for spec in kept:
                    _check_agent(check, spec, f"{where}.configs ({spec.algo})", env_id, env)
            finally:
                env.close()
    for env_id in envs:
        for spec in kept:
            _check_loop(check, spec, f"{where} ({spec.algo})", env_id)
    return kept


def _set_and_search(check: _Checker, ev: dict[str, Any]) -> dict[str, Any]:
    """The optional ``set``, ``set_points`` and ``search`` keys of ``evaluation:`` as EvaluationSpec fields."""
    if "set" not in ev:
        for key in ("set_points", "search"):
            if key in ev:
                check.fail(f"evaluation.{key}", "needs evaluation.set (a named uncertainty set)")
        return {}
    extras: dict[str, Any] = {"set_name": check.string(ev["set"], "evaluation.set"),
                              "set_points": check.integer(ev.get("set_points", 10), "evaluation.set_points", 2)}
    if "search" in ev:
        search = check.mapping(ev["search"], "evaluation.search", SEARCH_KEYS, required=("budget",))
        extras["search_budget"] = check.integer(search["budget"], "evaluation.search.budget", 1)
        extras["search_episodes"] = check.integer(search.get("episodes_per_candidate", 10),
                                                  "evaluation.search.episodes_per_candidate", 1)
        extras["search_fresh"] = check.integer(search.get("fresh_episodes", 100), "evaluation.search.fresh_episodes", 2)
    return extras


def _check_set(check: _Checker, evaluation: EvaluationSpec, env_id: str, env: Any) -> None:
    """The set exists for the env, its bounds are valid there, and the search budget is enough."""

    try:
        chosen = get_uncertainty_set(evaluation.set_name, env_id)
        chosen.check(env.family, env_id)
    except InvalidInputError as exc:
        check.fail("evaluation.set", str(exc))
    if evaluation.search_budget is not None:
        try:
            plan_budget(evaluation.search_budget, len(chosen.bounds), evaluation.search_episodes)
        except InvalidInputError as exc:
            check.fail("evaluation.search.budget", str(exc))


def _read_loop(check: _Checker, mapping: dict[str, Any], key: str, default: str) -> str:
    """A ``loop:`` key (one of :data:`LOOPS`), ``default`` where the mapping has none."""
    return _read_choice(check, mapping, "loop", LOOPS, key, default)


def _read_batch(check: _Checker, mapping: dict[str, Any], key: str, default: str) -> str:
    """A ``batch:`` key (one of :data:`BATCHES`), ``default`` where the mapping has none."""
    return _read_choice(check, mapping, "batch", BATCHES, key, default)


def _read_choice(check: _Checker, mapping: dict[str, Any], name: str, allowed: tuple[str, ...], key: str,
                 default: str) -> str:
    if name not in mapping:
        return default
    value = mapping[name]
    if value not in allowed:
        check.fail(key, f"must be one of {', '.join(allowed)}; got {show(value)}")
    return value


def _algo_entry(check: _Checker, entry: Any, key: str, seeds: tuple[int, ...], steps: int | None,
                loop: str = DEFAULT_LOOP, batch: str = DEFAULT_BATCH) -> AlgoSpec:

    entry = check.mapping(entry, key, ALGO_KEYS, required=("algo",))
    algo = check.string(entry["algo"], f"{key}.algo")
    try:
        cls = agent_class(algo)
    except InvalidInputError as exc:
        check.fail(f"{key}.algo", str(exc))
    config = None
    if "config" in entry:
        config = check.string(entry["config"], f"{key}.config")
        if config not in cls.named_configs:
            check.fail(f"{key}.config", f"unknown config {config!r} for {algo}; allowed: {', '.join(sorted(cls.named_configs))}")
    label = None
    if "label" in entry:
        label = check.string(entry["label"], f"{key}.label")
        if _ID_UNSAFE.search(label) or "__" in label:
            check.fail(f"{key}.label", f"may hold only letters, digits, '.', '_' (not '__') and '-'; got {label!r}")
    uses_risk = bool(getattr(cls, "uses_risk", True))
    risk = _read_risk(check, entry, key, uses_risk)
    if not uses_risk:
        for name in ("alpha", "penalize"):
            if name in entry:
                check.fail(f"{key}.{name}", f"{algo} has no distributional critic and ignores {name}: it runs once per "
                           "seed with alpha 0 and penalize none; remove the key")
        alphas, penalize = (0.0,), ("none",)
    else:
        alphas = _read_params(check, entry, key, risk)
        penalize = check.penalize(entry["penalize"], f"{key}.penalize") if "penalize" in entry else ("both",)
    if "steps" in entry:
        entry_steps = check.integer(entry["steps"], f"{key}.steps", 1)
    elif steps is None:
        check.fail(f"{key}.steps", "is required when the file has no top-level steps:")
    else:
        entry_steps = steps
    entry_seeds = check.seeds(entry["seeds"], f"{key}.seeds") if "seeds" in entry else seeds
    overrides = entry.get("overrides", {})
    if overrides is None:
        overrides = {}
    if not isinstance(overrides, dict):
        check.fail(f"{key}.overrides", f"must be a mapping of {cls.config_class.__name__} fields to values; got {_kind(overrides)}")
    fields = {f.name for f in dataclasses.fields(cls.config_class)}
    for name in overrides:
        if name not in fields:
            check.fail(f"{key}.overrides.{name}", f"unknown {cls.config_class.__name__} field; allowed: {', '.join(sorted(fields))}")
    try:
        json.dumps(overrides, allow_nan=False)
    except (TypeError, ValueError):
        check.fail(f"{key}.overrides", "values must be plain numbers, strings, booleans, lists or null")
    if "risk" in overrides:
        check.fail(f"{key}.overrides.risk", "name the measure with the entry's risk: key (its cell ids say it)")
    randomize = entry.get("randomize")
    if randomize is not None and (not isinstance(randomize, dict | str) or not randomize):
        check.fail(f"{key}.randomize", "must be a named uncertainty set (e.g. hopper-2d) or a mapping of parameter "
                   "names to low:high (or [low, high]) or {values: [...]}, e.g. {pole_length: 0.5:2.0}")
    loop = _read_loop(check, entry, f"{key}.loop", loop)
    batch = _read_batch(check, entry, f"{key}.batch", batch)
    return AlgoSpec(algo, config, label, alphas, penalize, entry_steps, entry_seeds, dict(overrides), uses_risk, risk,
                    randomize, loop, batch)


def _read_risk(check: _Checker, entry: dict[str, Any], key: str, uses_risk: bool) -> str:
    """The entry's ``risk:`` (default mean − α·std), a name in :data:`robustdrl.risk.RISK_MEASURES`."""
    if "risk" not in entry:
        return DEFAULT_RISK
    if not uses_risk:
        check.fail(f"{key}.risk", f"{entry['algo']} has no distributional critic and no risk measure; remove the key")
    risk = check.string(entry["risk"], f"{key}.risk")
    if risk not in RISK_MEASURES:
        check.fail(f"{key}.risk", f"unknown risk measure {show(risk)}; allowed: {', '.join(sorted(RISK_MEASURES))}")
    return risk


def _read_params(check: _Checker, entry: dict[str, Any], key: str, risk: str) -> tuple[float, ...]:
    """``alpha:``: α ≥ 0 for mean − α·std (default [0]); required and checked by the measure otherwise."""
    if risk == DEFAULT_RISK:
        return check.alphas(entry["alpha"], f"{key}.alpha") if "alpha" in entry else (0.0,)
    if "alpha" not in entry:
        check.fail(f"{key}.alpha", f"is required with risk {risk}: the list of its parameters")
    params = []
    for i, value in enumerate(check.items(entry["alpha"], f"{key}.alpha", f"{risk} parameters")):
        try:
            params.append(check_risk_param(risk, value))
        except InvalidInputError as exc:
            check.fail(f"{key}.alpha[{i}]", str(exc))
    check.unique(params, f"{key}.alpha")
    return tuple(params)


def _check_agent(check: _Checker, spec: AlgoSpec, key: str, env_id: str, env: Any) -> None:
    """What only the agent class knows: its spaces, config field values, modes it refuses."""

    cls = agent_class(spec.algo)
    try:
        cls.check_spaces(env.observation_space, env.action_space, env_id)
    except InvalidInputError as exc:
        check.fail(f"{key}.algo", f"{spec.algo} cannot run on {env_id}: {exc}")
    config = spec.config or cls.default_config_name(env_id)
    try:
        replace_config(cls.named_configs[config], spec.overrides)
    except (InvalidInputError, TypeError, ValueError) as exc:
        check.fail(f"{key}.overrides", f"{exc}")
    if spec.randomize is not None:

        try:
            make_randomization(spec.randomize, env.family, env_id)
        except InvalidInputError as exc:
            check.fail(f"{key}.randomize", str(exc))
    for penalize in spec.penalize:
        try:
            cls(env_id, alpha=max(spec.alphas), penalize=penalize, seed=spec.seeds[0], config=config,
                risk=spec.risk, **spec.overrides)
        except (InvalidInputError, TypeError, ValueError) as exc:
            check.fail(key, f"{spec.algo} on {env_id} with penalize={penalize}: {exc}")


def _read_tiers(check: _Checker, top: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """Every reduction of the file, validated: ``quick:`` as the tier ``quick``, then ``tiers:``."""
    sections: dict[str, tuple[str, Any]] = {}
    if "quick" in top:
        sections["quick"] = ("quick", check.mapping(top["quick"], "quick", TIER_KEYS))
    if "tiers" in top:
        named = top["tiers"]
        if not isinstance(named, dict) or not named:
            check.fail("tiers", f"must be a non-empty mapping of tier names to sections; got {_kind(named)}")
        for name, section in named.items():
            if not isinstance(name, str) or not _TIER_NAME.match(name) or name == "quick":
                check.fail(f"tiers.{name}", "tier names are lower-case letters, digits and '-', and not 'quick' "
                           "(the quick: section is that tier)")
            sections[name] = (f"tiers.{name}", check.mapping(section, f"tiers.{name}", TIER_KEYS))
    tiers: dict[str, dict[str, Any]] = {}
    for name, (key, section) in sections.items():
        tier: dict[str, Any] = {}
        if "seeds" in section:
            tier["seeds"] = check.seeds(section["seeds"], f"{key}.seeds")
        if "steps" in section:
            tier["steps"] = check.integer(section["steps"], f"{key}.steps", 1)
        if "alpha" in section:
            # A filter over every entry's parameters: finite numbers (Wang's and power's η may be < 0).
            items = check.items(section["alpha"], f"{key}.alpha", "finite numbers")
            tier["alpha"] = tuple(check.number(a, f"{key}.alpha[{i}]") for i, a in enumerate(items))
        if "penalize" in section:
            tier["penalize"] = check.penalize(section["penalize"], f"{key}.penalize")
        if "values" in section:
            tier["values"] = check.values(section["values"], f"{key}.values")
        if "episodes" in section:
            tier["episodes"] = check.integer(section["episodes"], f"{key}.episodes", 1)
        if "description" in section:
            tier["description"] = " ".join(check.string(section["description"], f"{key}.description").split())
        if "configs" in section:
            tier["configs"] = _tier_configs(check, section["configs"], f"{key}.configs")
        if "loop" in section:
            tier["loop"] = _read_loop(check, section, f"{key}.loop", DEFAULT_LOOP)
        if "batch" in section:
            tier["batch"] = _read_batch(check, section, f"{key}.batch", DEFAULT_BATCH)
        tiers[name] = tier
    return tiers


def _tier_configs(check: _Checker, value: Any, key: str) -> dict[str, str]:

    configs = check.mapping(value, key, tuple(sorted(ALGOS)))
    for algo, config in configs.items():
        check.string(config, f"{key}.{algo}")
        if config not in ALGOS[algo].named_configs:
            check.fail(f"{key}.{algo}", f"unknown config {config!r} for {algo}; "
                       f"allowed: {', '.join(sorted(ALGOS[algo].named_configs))}")
    return dict(configs)


def _tier_entry(spec: AlgoSpec, tier: dict[str, Any]) -> AlgoSpec | None:
    """One algos entry reduced by a tier: α and penalize kept only where the tier lists them, seeds,
    steps, config, loop and batch replaced where it gives them."""
    alphas, penalize = tier.get("alpha"), tier.get("penalize")
    keep_alphas = spec.alphas if (alphas is None or not spec.uses_risk) else tuple(a for a in spec.alphas if a in alphas)
    keep_modes = spec.penalize if (penalize is None or not spec.uses_risk) else tuple(p for p in spec.penalize if p in penalize)
    if not keep_alphas or not keep_modes:
        return None
    return dataclasses.replace(spec, alphas=keep_alphas, penalize=keep_modes,
                               seeds=tier.get("seeds", spec.seeds), steps=tier.get("steps", spec.steps),
                               config=tier.get("configs", {}).get(spec.algo, spec.config),
                               loop=tier.get("loop", spec.loop), batch=tier.get("batch", spec.batch))


__all__ = ["AlgoSpec", "Cell", "EvaluationSpec", "Experiment", "find_experiment", "load_experiment", "shipped_experiments"]
