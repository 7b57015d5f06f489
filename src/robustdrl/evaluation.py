"""Policy evaluation: nominal statistics and the paper's robustness protocol.

The paper's claims are about robustness: train at nominal physics, then run 20 episodes at every
value of a grid of perturbed physics and plot return against the value. :func:`evaluate_robustness`
runs the whole grid at once (one env per (value, episode), stepped together, one batched policy call
per step) and returns a tidy table; :func:`summarize` and :func:`summarize_curves` reduce it. It
also takes several parameters at once and evaluates the product of their values (one column per
parameter), e.g. a named uncertainty set's grid (:mod:`robustdrl.envs.params`); the worst case
*between* grid points is :mod:`robustdrl.search`'s job. Beside the physics, an axis may be a
perturbation of the actions or observations (``action_noise``, ``action_replace_prob``,
``action_mix``, ``adversary_mix``, ``adversary_replace_prob``, ``obs_noise``, ``obs_uniform``,
``obs_attack``, ``obs_attack_mad``:
:mod:`robustdrl.perturb`), on its own or in a product with physics axes; its episodes run on the
Gymnasium loop.

A *policy* is one of our agents, a run folder path, an object with an SB3-style
``.predict(obs, deterministic=True)``, or any callable ``obs -> action`` — so policies trained with
other libraries are measured by the same protocol.

Episode seeds are deterministic: episode ``i`` is reset with seed ``seed + i`` at *every* value of
the grid, so a change of return along the grid comes from the physics, not from different initial
states, and the same call gives the same table. A perturbation's draws come from generators seeded
by the same episode seeds (:mod:`robustdrl.perturb`), so they too are common random numbers.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import math
import numbers
import sys
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

from robustdrl import signals
from robustdrl.agents.base import Agent
from robustdrl.envs import make_env
from robustdrl.errors import InvalidInputError
from robustdrl.fastpath import evaluate_points
from robustdrl.loops import check_loop, takes_fast_path
from robustdrl.perturb import (
    adversary_for,
    attacks_for,
    check_perturbations,
    is_perturbation,
    perturb_env,
    perturbations_text,
    split_params,
)
from robustdrl.risk import DEFAULT_RISK
from robustdrl.tables import grid_points, result_table
from robustdrl.validation import check_seed, finite_float, show

BatchPolicy = Callable[[np.ndarray], np.ndarray]

# ``risk`` (the measure whose parameter ``alpha`` is) comes last: tables written before it existed
# keep their column positions, and read as mean − α·std.
RESULT_COLUMNS = ["env", "algo", "alpha", "penalize", "seed", "param", "value", "episode", "return", "length", "risk"]
# ``randomize``: a domain-randomised agent's training distribution ("" for fixed training physics).
CURVE_KEYS = ["env", "algo", "alpha", "risk", "penalize", "randomize", "param"]
POINT_KEYS = [*CURVE_KEYS, "value"]


def as_batch_policy(policy: Any) -> tuple[BatchPolicy, dict[str, Any]]:
    """A function from a batch of observations to a batch of actions, plus run metadata if any."""

    if isinstance(policy, str | Path):
        policy = Agent.load(policy)
    if isinstance(policy, Agent):
        meta = {"algo": policy.algo, "alpha": policy.alpha, "risk": policy.risk, "penalize": policy.penalize,
                "seed": policy.seed}
        return policy._policy_action, meta
    if hasattr(policy, "predict"):
        def predict_batch(obs: np.ndarray) -> np.ndarray:
            return np.asarray(policy.predict(obs, deterministic=True)[0])

        return predict_batch, {}
    if callable(policy):
        def call_each(obs: np.ndarray) -> np.ndarray:
            return np.stack([np.asarray(policy(o)) for o in obs])

        return call_each, {}
    raise InvalidInputError(
        f"policy must be an agent, a run folder, an object with .predict or a callable; got {type(policy).__name__}"
    )


def _run_envs(policy: BatchPolicy, envs: Sequence[gym.Env], seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """One episode per env, all stepped together.

    The policy always sees the full batch (rows of finished episodes keep their last observation and
    their actions are discarded): a constant batch shape means a jitted policy compiles once, while
    finished envs are no longer stepped, so one long episode costs only its own steps.
    """
    n = len(envs)
    first = [env.reset(seed=int(s))[0] for env, s in zip(envs, seeds, strict=True)]
    obs = np.stack([np.asarray(o, np.float32) for o in first])
    returns = np.zeros(n, np.float64)
    lengths = np.zeros(n, np.int64)
    active = np.ones(n, bool)
    box_shape = envs[0].action_space.shape if isinstance(envs[0].action_space, gym.spaces.Box) else None
    while active.any():
        signals.check()  # SIGINT/SIGTERM inside signals.stop_on_signals: stop between steps
        actions = np.asarray(policy(obs))
        if actions.shape[:1] != (n,):
            raise InvalidInputError(f"the policy returned actions of shape {actions.shape} for {n} observations")
        if box_shape is not None and actions.shape[1:] != box_shape and actions[0].size == math.prod(box_shape):
            actions = actions.reshape((n, *box_shape))  # e.g. a scalar torque for Pendulum's (1,) action
        for i in np.flatnonzero(active):
            next_obs, reward, terminated, truncated, _ = envs[i].step(actions[i])
            returns[i] += float(reward)
            lengths[i] += 1
            if terminated or truncated:
                active[i] = False
            else:
                obs[i] = next_obs
    return returns, lengths


def run_episodes(policy: BatchPolicy, env_fns: list[Callable[[], gym.Env]], seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """One episode in each env (reset with its seed), stepped together; returns (returns, lengths)."""
    envs: list[gym.Env] = []
    try:
        for make in env_fns:
            envs.append(make())
        return _run_envs(policy, envs, seeds)
    finally:
        for env in envs:
            env.close()
        del envs
        release_freed_heap()


@functools.cache
def _malloc_trim() -> Callable[[int], int] | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6").malloc_trim
    except (OSError, AttributeError):  # not glibc (musl has no malloc_trim)
        return None


def release_freed_heap() -> None:
    """Hand the memory of closed envs back to the system (glibc's ``malloc_trim``; elsewhere nothing).

    MuJoCo envs allocate their model and data in many aligned blocks; once closed, glibc keeps the
    freed blocks fragmented in its heap, so a process evaluating grid after grid (thousands of
    HalfCheetah envs each) grew by about 1 GB per grid without this.
    """
    trim = _malloc_trim()
    if trim is not None:
        trim(0)


def _check_fits(policy: Any, env: gym.Env, env_id: str) -> None:
    """An agent's spaces against the env it is about to be evaluated on."""

    if not isinstance(policy, Agent):
        return
    if tuple(env.observation_space.shape) != tuple(policy.obs_shape):
        raise InvalidInputError(
            f"the policy expects observations of shape {tuple(policy.obs_shape)}, {env_id} gives {env.observation_space.shape}"
        )
    mine, theirs = policy.action_space, env.action_space
    if type(mine) is not type(theirs) or mine.shape != theirs.shape or getattr(mine, "n", None) != getattr(theirs, "n", None):
        raise InvalidInputError(f"the policy acts in {policy.action_space}, {env_id} takes {env.action_space}")


def _check_episodes_and_seed(episodes: Any, seed: Any) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, numbers.Integral) or episodes < 1:
        raise InvalidInputError(f"episodes must be an integer >= 1, got {episodes!r}")
    check_seed(seed)


def evaluate_policy(policy: Any, env_id: str, episodes: int = 20, seed: int = 0,
                    env_params: dict[str, Any] | None = None, adversary: Any = None) -> dict[str, Any]:
    """Return statistics of ``episodes`` episodes (episode i reset with seed ``seed + i``).

    ``env_params`` holds physics parameters and perturbations (:mod:`robustdrl.perturb`), e.g.
    ``{"mass_scale": 1.5, "action_noise": 0.1}``; ``adversary`` is the trained action adversary of
    ``adversary_mix`` and ``adversary_replace_prob`` (:func:`robustdrl.perturb.action_adversary`)."""

    _check_episodes_and_seed(episodes, seed)
    if isinstance(policy, str | Path):
        policy = Agent.load(policy)
    batch_policy, meta = as_batch_policy(policy)
    params, perturbations = split_params(dict(env_params or {}))
    opponent = adversary_for(policy, perturbations, adversary)  # loaded once, if a run folder
    probe = make_env(env_id, **params)  # validate id and params before building the other envs
    try:
        _check_fits(policy, probe, env_id)
        check_perturbations({k: [v] for k, v in perturbations.items()}, probe, env_id, policy, opponent)
    finally:
        probe.close()
    attacks = attacks_for(policy, perturbations)
    returns, lengths = run_episodes(
        batch_policy, [lambda: perturb_env(make_env(env_id, **params), perturbations, attacks, opponent)
                       for _ in range(episodes)],
        [seed + i for i in range(episodes)]
    )
    return {
        "env": env_id, **meta, "episodes": episodes, "mean": float(returns.mean()), "std": float(returns.std()),
        "min": float(returns.min()), "max": float(returns.max()), "mean_length": float(lengths.mean()),
        "returns": returns.tolist(),
    }


# ----------------------------------------------------------------------------------------------
# Robustness grids
# ----------------------------------------------------------------------------------------------


MAX_GRID_POINTS = 10_000  # a grid is evaluated with episodes x points envs at once


def _clean_float(value: float) -> float:
    """Drop linspace's last-bit noise (0.7000000000000001 -> 0.7) so tables and legends read cleanly."""
    return float(f"{value:.12g}")


def _check_values(values: Sequence[float], source: str) -> list[float]:
    if len(values) == 0:
        raise InvalidInputError(f"the value list {source} is empty; give start:stop:count or a comma list")
    if len(values) > MAX_GRID_POINTS:
        raise InvalidInputError(f"the value list {source} has {len(values)} values; at most {MAX_GRID_POINTS}")
    checked = []
    for value in values:
        number = finite_float(value)
        if number is None:
            raise InvalidInputError(f"values must be finite numbers, got {show(value)} in {source}")
        checked.append(number)
    repeated = sorted(v for v, n in Counter(checked).items() if n > 1)
    if repeated:
        shown = ", ".join(f"{v:g}" for v in repeated[:5]) + (", ..." if len(repeated) > 5 else "")
        raise InvalidInputError(f"values repeat {shown} in {source}")
    return checked


def parse_values(spec: str) -> list[float]:
    """``"start:stop:count"`` (inclusive linspace, count >= 2) or a comma list ``"0.5,1,2"``."""
    if not isinstance(spec, str):
        raise InvalidInputError(f"values must be a string like 0.5:2.0:16 or 0.5,1,2; got {type(spec).__name__}")
    text = spec.strip()
    if not text:
        raise InvalidInputError("the value list is empty; give start:stop:count (e.g. 0.5:2.0:16) or a comma list (e.g. 0.5,1,2)")
    if ":" in text:
        parts = [p.strip() for p in text.split(":")]
        if len(parts) != 3:
            raise InvalidInputError(f"malformed range {show(spec)}: expected start:stop:count, e.g. 0.5:2.0:16")
        try:
            start, stop = float(parts[0]), float(parts[1])
        except ValueError:
            raise InvalidInputError(f"malformed range {show(spec)}: start and stop must be numbers, e.g. 0.5:2.0:16") from None
        try:
            count = int(parts[2])
        except ValueError:
            raise InvalidInputError(f"malformed range {show(spec)}: count must be an integer >= 2, e.g. 0.5:2.0:16") from None
        if not (math.isfinite(start) and math.isfinite(stop)):
            raise InvalidInputError(f"malformed range {show(spec)}: start and stop must be finite")
        if count < 2:
            raise InvalidInputError(f"malformed range {show(spec)}: count must be >= 2 (for one value, give just the value)")
        if count > MAX_GRID_POINTS:
            raise InvalidInputError(f"malformed range {show(spec)}: count must be <= {MAX_GRID_POINTS}")
        if start == stop:
            raise InvalidInputError(f"malformed range {show(spec)}: start and stop are equal")
        # Through the list check: the grid of a range overflowing to inf, or of points too close to
        # tell apart, is refused like the same list typed out.
        with np.errstate(over="ignore", invalid="ignore"):
            grid = np.linspace(start, stop, count)
        return _check_values([_clean_float(v) for v in grid], show(spec))
    items = [p.strip() for p in text.split(",")]
    if any(not p for p in items):
        raise InvalidInputError(f"malformed value list {show(spec)}: empty item; e.g. 0.5,1,2")
    try:
        values = [float(p) for p in items]
    except ValueError:
        raise InvalidInputError(f"malformed value list {show(spec)}: every item must be a number, e.g. 0.5,1,2") from None
    return _check_values(values, show(spec))


def parse_param_specs(items: Sequence[str]) -> dict[str, list[float]]:
    """``["NAME=VALUES", ...]`` (VALUES as :func:`parse_values`) as ordered axes; a name given twice is an error."""
    axes: dict[str, list[float]] = {}
    for item in items:
        if not isinstance(item, str) or "=" not in item:
            raise InvalidInputError(f"--param expects NAME=VALUES (e.g. pole_length=0.5:2.0:16), got {item!r}")
        name, spec = (part.strip() for part in item.split("=", 1))
        if not name:
            raise InvalidInputError(f"--param {item!r} names no parameter; expected NAME=VALUES")
        if name in axes:
            raise InvalidInputError(f"parameter {name} is given twice; give each parameter once")
        axes[name] = parse_values(spec)
    return axes


def _check_axes(param: str | Mapping[str, Any], values: Sequence[float] | str | None) -> dict[str, list[float]]:
    """One parameter with its values, or a mapping parameter -> values, as checked ordered axes."""
    if isinstance(param, Mapping):
        if values is not None:
            raise InvalidInputError("give the values inside the parameter mapping, not as values=")
        if not param:
            raise InvalidInputError("the parameter mapping is empty; name at least one parameter")
        raw = dict(param)
    else:
        if values is None:
            raise InvalidInputError(f"param {param!r} needs values")
        raw = {param: values}
    axes = {}
    for name, grid in raw.items():
        if not isinstance(name, str) or not name:
            raise InvalidInputError(f"param must be a parameter name, got {name!r}")
        axes[name] = parse_values(grid) if isinstance(grid, str) else _check_values(list(grid), f"of {name}")
    return axes


def _resolve_policy(policy: Any, env_id: str | None, env_params: dict[str, Any] | None
                    ) -> tuple[Any, str, dict[str, Any]]:
    """A loaded policy, its env id (the agent's by default) and the fixed params (its training ones)."""

    if isinstance(policy, str | Path):
        policy = Agent.load(policy)
    if isinstance(policy, Agent):
        env_id = policy.env_id if env_id is None else env_id
        env_params = policy.env_params if env_params is None else env_params
    if env_id is None:
        raise InvalidInputError("evaluate_robustness needs an env id (the policy records none)")
    return policy, env_id, dict(env_params or {})


def _check_axis_name(family: Any, name: str, env_id: str) -> None:
    """A physics axis the env has (or one it refuses with a reason), else a one-line error listing
    the env's parameters and the perturbations, which every env takes."""
    if family.spec(name) is not None or name in family.refused:
        return
    physics = f"valid: {family.valid_text()}" if family.specs else f"{env_id} has no perturbable physics parameters"
    raise InvalidInputError(f"unknown parameter {name!r} for {env_id}; {physics}; or a perturbation: {perturbations_text()}")


def check_physics(policy: Any, env_id: str, fixed: Mapping[str, Any], axes: Mapping[str, Sequence[float]],
                  adversary: Any = None) -> None:
    """The env id, the fixed params and every value of every axis — physics parameters and
    perturbations (:mod:`robustdrl.perturb`: their ranges, the env's spaces, an attack's policy, a
    trained adversary) — before any episode runs."""

    fixed_physics, fixed_perturbations = split_params(fixed)
    physics_axes, perturbation_axes = split_params(axes)
    probe = make_env(env_id, **fixed_physics)
    try:
        for name, grid in physics_axes.items():
            _check_axis_name(probe.family, name, env_id)
            for value in grid:
                probe.family.validate({name: value}, env_id)
        _check_fits(policy, probe, env_id)
        check_perturbations({**{k: [v] for k, v in fixed_perturbations.items()}, **perturbation_axes}, probe, env_id,
                            policy, adversary)
    finally:
        probe.close()


def uses_jax(policy: Any, env_id: str, loop: str) -> bool:
    """Whether ``policy``'s episodes on ``env_id`` run JAX-native: :func:`robustdrl.loops.takes_fast_path`
    for evaluation (``jax`` demands it, ``auto`` takes it for our agents with a fast path on native envs)."""

    return takes_fast_path(policy.algo if isinstance(policy, Agent) else None, env_id, loop, training=False)


MAX_BATCH_ENVS = 4096  # Gymnasium envs alive at once (MuJoCo envs hold their own model and data)


def episode_returns(policy: Any, env_id: str, points: Sequence[Mapping[str, float]], seeds: Sequence[int],
                    fixed: Mapping[str, Any] | None = None, loop: str = "gymnasium",
                    adversary: Any = None) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths, shape (points, seeds): one episode per (physics point, episode seed).

    The same seeds at every point (common random numbers). On the Gymnasium loop episode ``j``
    is reset with ``seeds[j]``; on the JAX-native one with ``PRNGKey(seeds[j])``. A point (or
    ``fixed``) may hold perturbations (:mod:`robustdrl.perturb`), whose episodes run on the
    Gymnasium loop (``auto`` takes it; ``jax`` is refused); ``adversary`` is the trained action
    adversary of ``adversary_mix`` and ``adversary_replace_prob``.
    """

    fixed = dict(fixed or {})
    names = set(fixed).union(*points) if points else set(fixed)
    perturbed = sorted(n for n in names if is_perturbation(n))
    if perturbed:
        if check_loop(loop) == "jax":
            raise InvalidInputError(f"perturbations ({', '.join(perturbed)}) run on the Gymnasium loop only; "
                                    "use loop gymnasium or auto")
    elif uses_jax(policy, env_id, loop):

        return evaluate_points(policy, [{**fixed, **p} for p in points], seeds)
    batch_policy, _ = as_batch_policy(policy)
    attacks, opponent = attacks_for(policy, perturbed), adversary_for(policy, perturbed, adversary)

    def make(point: Mapping[str, Any]) -> gym.Env:
        physics, perturbations = split_params({**fixed, **point})
        env = make_env(env_id, **physics)
        try:
            return perturb_env(env, perturbations, attacks, opponent) if perturbations else env
        except BaseException:
            env.close()
            raise

    pairs = [(p, s) for p in points for s in seeds]
    returns, lengths = np.zeros(len(pairs)), np.zeros(len(pairs), np.int64)
    for lo in range(0, len(pairs), MAX_BATCH_ENVS):
        chunk = pairs[lo:lo + MAX_BATCH_ENVS]
        fns = [lambda p=p: make(p) for p, _ in chunk]
        returns[lo:lo + len(chunk)], lengths[lo:lo + len(chunk)] = run_episodes(batch_policy, fns, [s for _, s in chunk])
    return returns.reshape(len(points), len(seeds)), lengths.reshape(len(points), len(seeds))


def evaluate_robustness(policy: Any, env_id: str | None, param: str | Mapping[str, Any],
                        values: Sequence[float] | str | None = None, episodes: int = 20, seed: int = 0,
                        env_params: dict[str, Any] | None = None, loop: str = "gymnasium",
                        adversary: Any = None) -> pd.DataFrame:
    """The paper's test protocol: ``episodes`` episodes at every value of ``param`` — or at every
    point of the product of several parameters' values.

    Args:
      policy: an agent, a run folder, an object with SB3's ``.predict`` or a callable ``obs -> action``.
      env_id: the env to test on; ``None`` means the agent's own env.
      param: the physics parameter to vary (see :func:`robustdrl.envs.param_specs`) or a
        perturbation (:data:`robustdrl.perturb.PERTURBATIONS`: ``action_noise``, ``obs_attack``, ...),
        or a mapping ``{name: values}`` of either kind whose product is evaluated (the first varies
        slowest), e.g. ``{"torso_mass_scale": [0.5, 1, 2], "action_noise": [0, 0.1, 0.2]}``.
      values: the grid of ``param``, a sequence of numbers or a string for :func:`parse_values`
        (with a mapping, each value list sits in the mapping).
      episodes: episodes per point; episode ``i`` is reset with seed ``seed + i`` at every point.
      env_params: the other parameters, held fixed over the grid; by default the agent's training
        params (nominal physics for other policies). A perturbation may be held fixed here too.
      loop: ``gymnasium`` (the reference), ``jax`` (JAX-native envs, our agents) or ``auto``
        (see :mod:`robustdrl.loops`); grids with a perturbation run on the Gymnasium loop.
      adversary: the trained action adversary of ``adversary_mix`` and ``adversary_replace_prob``
        (an NR-MDP or PR-MDP agent or its run folder, :func:`robustdrl.perturb.action_adversary`);
        by default an NR-MDP or PR-MDP policy's own.

    Returns one row per episode: ``env, algo, alpha, penalize, seed, param, value, episode, return,
    length, risk`` for one parameter; for several, ``param`` holds their names joined by commas and
    ``value`` gives way to one column per parameter. ``algo, alpha, risk, penalize, seed`` describe
    the run (``seed`` is its training seed; ``alpha`` the parameter of the measure ``risk``) and are
    missing (NaN) for policies that are not ours. A perturbation's strength is a coordinate like a
    physics parameter's value. Every input is checked before any episode runs: an unknown name (the
    message lists the env's parameters and the perturbations), a value out of range, a perturbation
    the env's spaces cannot take, an attack on a policy without gradients.
    """
    _check_episodes_and_seed(episodes, seed)
    axes = _check_axes(param, values)
    policy, env_id, env_params = _resolve_policy(policy, env_id, env_params)
    fixed = {k: v for k, v in env_params.items() if k not in axes}
    adversary = adversary_for(policy, [*axes, *fixed], adversary)  # loaded once, if a run folder
    check_physics(policy, env_id, fixed, axes, adversary)
    _, meta = as_batch_policy(policy)
    seeds = [seed + i for i in range(episodes)]
    returns, lengths = episode_returns(policy, env_id, grid_points(axes), seeds, fixed, loop, adversary)
    return result_table(env_id, meta, axes, returns, lengths)


# ----------------------------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------------------------


def with_risk_column(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with a ``risk`` column (tables written before measures other than mean − α·std
    existed have none, and their runs are all mean − α·std) and a ``randomize`` column (only
    sweeps with domain-randomised agents write one; "" for fixed training physics)."""
    if "risk" not in table.columns:
        table = table.assign(risk=DEFAULT_RISK)
    if "randomize" not in table.columns:
        return table.assign(randomize="")
    return table.assign(randomize=table["randomize"].astype(object).fillna("").astype(str))


def _require_columns(table: pd.DataFrame, columns: Sequence[str], what: str = "the table") -> None:
    missing = [c for c in columns if c not in table.columns]
    if missing:
        raise InvalidInputError(f"{what} lacks column(s) {', '.join(missing)}; needs {', '.join(columns)}")
    if table.empty:
        raise InvalidInputError(f"{what} has no rows")


def _bootstrap_ci(returns: np.ndarray, confidence: float, n_resamples: int, rng: np.random.Generator) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean (percentile, not BCa: BCa is undefined when every episode
    has the same return, as at CartPole's 500 cap)."""
    from scipy import stats

    if len(returns) < 2:
        return math.nan, math.nan
    if np.all(returns == returns[0]):
        return float(returns[0]), float(returns[0])
    result = stats.bootstrap((returns,), np.mean, n_resamples=n_resamples, confidence_level=confidence,
                             method="percentile", vectorized=True, rng=rng)
    return float(result.confidence_interval.low), float(result.confidence_interval.high)


def coordinate_columns(table: pd.DataFrame) -> list[str]:
    """Where a table's physics points live: ``value`` (one parameter), else one column per parameter
    named in ``param`` (comma-joined names), in order of first appearance."""
    if "value" in table.columns or "param" not in table.columns:
        return ["value"]
    names: list[str] = []
    for joined in pd.unique(table["param"].astype(str)):
        names += [n for n in joined.split(",") if n not in names]
    return names


def summarize(table: pd.DataFrame, confidence: float = 0.95, n_resamples: int = 2000, seed: int = 0) -> pd.DataFrame:
    """Per (env, algo, alpha, penalize, param, value): episodes, mean, std, CI of the mean, IQM, normalized mean.

    Training seeds of the same (algo, alpha, penalize) are pooled. ``std`` is the sample standard
    deviation (ddof = 1) of the episode returns; ``ci_low``/``ci_high`` a percentile bootstrap
    (scipy.stats.bootstrap, deterministic through ``seed``); ``iqm`` the interquartile mean
    (scipy.stats.trim_mean, 25 % cut each side), robust to a few outlier episodes;
    ``normalized_mean`` the mean divided by the curve's largest mean in absolute value (the paper's
    normalised figures: 1 at the curve's best value when returns are positive).
    """
    from scipy import stats

    table = with_risk_column(table)
    point_keys = [*CURVE_KEYS, *coordinate_columns(table)]
    _require_columns(table, point_keys + ["return"])
    rng = np.random.default_rng(seed)
    rows = []
    for key, group in table.groupby(point_keys, dropna=False, sort=True):
        returns = group["return"].to_numpy(np.float64)
        ci_low, ci_high = _bootstrap_ci(returns, confidence, n_resamples, rng)
        rows.append({
            **dict(zip(point_keys, key, strict=True)),
            "episodes": len(returns),
            "mean": float(returns.mean()),
            "std": float(returns.std(ddof=1)) if len(returns) > 1 else math.nan,
            "ci_low": ci_low,
            "ci_high": ci_high,
            "iqm": float(stats.trim_mean(returns, 0.25)),
        })
    summary = pd.DataFrame(rows)
    curve_best = summary.groupby(CURVE_KEYS, dropna=False)["mean"].transform(lambda m: m.abs().max())
    summary["normalized_mean"] = summary["mean"] / curve_best.where(curve_best > 0)
    return summary


def summarize_curves(table: pd.DataFrame) -> pd.DataFrame:
    """Per curve (env, algo, alpha, penalize, param): the worst and best mean over the grid and where,
    and the mean over the grid (every point weighted equally) — the paper's robustness in one number.

    Where is ``worst_value``/``best_value`` for one parameter, ``worst_NAME``/``best_NAME`` per
    parameter for several.
    """
    table = with_risk_column(table)
    coords = coordinate_columns(table)
    _require_columns(table, [*CURVE_KEYS, *coords, "return"])
    means = table.groupby([*CURVE_KEYS, *coords], dropna=False, sort=True)["return"].mean().reset_index(name="mean")
    rows = []
    for key, curve in means.groupby(CURVE_KEYS, dropna=False, sort=True):
        worst = curve.loc[curve["mean"].idxmin()]
        best = curve.loc[curve["mean"].idxmax()]
        rows.append({
            **dict(zip(CURVE_KEYS, key, strict=True)),
            "values": len(curve),
            "worst_mean": float(worst["mean"]),
            **{f"worst_{c}": float(worst[c]) for c in coords},
            "mean_over_grid": float(curve["mean"].mean()),
            "best_mean": float(best["mean"]),
            **{f"best_{c}": float(best[c]) for c in coords},
        })
    return pd.DataFrame(rows)



__all__ = [
    "RESULT_COLUMNS", "as_batch_policy", "coordinate_columns", "episode_returns", "evaluate_policy",
    "evaluate_robustness", "grid_points", "parse_param_specs", "parse_values", "run_episodes", "summarize",
    "summarize_curves", "with_risk_column",
]
