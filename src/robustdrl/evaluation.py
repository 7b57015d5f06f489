"""Policy evaluation: nominal statistics and the paper's robustness protocol.

The paper's claims are about robustness: train at nominal physics, then run 20 episodes at every
value of a grid of perturbed physics and plot return against the value. :func:`evaluate_robustness`
runs the whole grid at once (one env per (value, episode), stepped together, one batched policy call
per step) and returns a tidy table; :func:`summarize` and :func:`summarize_curves` reduce it.

A *policy* is one of our agents, a run folder path, an object with an SB3-style
``.predict(obs, deterministic=True)``, or any callable ``obs -> action`` — so policies trained with
other libraries are measured by the same protocol.

Episode seeds are deterministic: episode ``i`` is reset with seed ``seed + i`` at *every* value of
the grid, so a change of return along the grid comes from the physics, not from different initial
states, and the same call gives the same table.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pandas as pd

from robustdrl.errors import InvalidInputError
from robustdrl.risk import DEFAULT_RISK

BatchPolicy = Callable[[np.ndarray], np.ndarray]

# ``risk`` (the measure whose parameter ``alpha`` is) comes last: tables written before it existed
# keep their column positions, and read as mean − α·std.
RESULT_COLUMNS = ["env", "algo", "alpha", "penalize", "seed", "param", "value", "episode", "return", "length", "risk"]
CURVE_KEYS = ["env", "algo", "alpha", "risk", "penalize", "param"]
POINT_KEYS = [*CURVE_KEYS, "value"]


def as_batch_policy(policy: Any) -> tuple[BatchPolicy, dict[str, Any]]:
    """A function from a batch of observations to a batch of actions, plus run metadata if any."""
    from robustdrl.agents.base import Agent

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


def _check_episodes_and_seed(episodes: Any, seed: Any) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, numbers.Integral) or episodes < 1:
        raise InvalidInputError(f"episodes must be an integer >= 1, got {episodes!r}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise InvalidInputError(f"seed must be an integer >= 0, got {seed!r}")


def evaluate_policy(policy: Any, env_id: str, episodes: int = 20, seed: int = 0,
                    env_params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Return statistics of ``episodes`` episodes (episode i reset with seed ``seed + i``)."""
    from robustdrl.envs import make_env

    _check_episodes_and_seed(episodes, seed)
    batch_policy, meta = as_batch_policy(policy)
    params = dict(env_params or {})
    make_env(env_id, **params).close()  # validate id and params before building the other envs
    returns, lengths = run_episodes(
        batch_policy, [lambda: make_env(env_id, **params) for _ in range(episodes)], [seed + i for i in range(episodes)]
    )
    return {
        "env": env_id, **meta, "episodes": episodes, "mean": float(returns.mean()), "std": float(returns.std()),
        "min": float(returns.min()), "max": float(returns.max()), "mean_length": float(lengths.mean()),
        "returns": returns.tolist(),
    }


# ----------------------------------------------------------------------------------------------
# Robustness grids
# ----------------------------------------------------------------------------------------------


def _clean_float(value: float) -> float:
    """Drop linspace's last-bit noise (0.7000000000000001 -> 0.7) so tables and legends read cleanly."""
    return float(f"{value:.12g}")


def _check_values(values: Sequence[float], source: str) -> list[float]:
    if len(values) == 0:
        raise InvalidInputError(f"the value list {source} is empty; give start:stop:count or a comma list")
    checked = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
            raise InvalidInputError(f"values must be finite numbers, got {value!r} in {source}")
        checked.append(float(value))
    repeated = sorted({v for v in checked if checked.count(v) > 1})
    if repeated:
        raise InvalidInputError(f"values repeat {', '.join(f'{v:g}' for v in repeated)} in {source}")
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
            raise InvalidInputError(f"malformed range {spec!r}: expected start:stop:count, e.g. 0.5:2.0:16")
        try:
            start, stop = float(parts[0]), float(parts[1])
        except ValueError:
            raise InvalidInputError(f"malformed range {spec!r}: start and stop must be numbers, e.g. 0.5:2.0:16") from None
        try:
            count = int(parts[2])
        except ValueError:
            raise InvalidInputError(f"malformed range {spec!r}: count must be an integer >= 2, e.g. 0.5:2.0:16") from None
        if not (math.isfinite(start) and math.isfinite(stop)):
            raise InvalidInputError(f"malformed range {spec!r}: start and stop must be finite")
        if count < 2:
            raise InvalidInputError(f"malformed range {spec!r}: count must be >= 2 (for one value, give just the value)")
        if start == stop:
            raise InvalidInputError(f"malformed range {spec!r}: start and stop are equal")
        return [_clean_float(v) for v in np.linspace(start, stop, count)]
    items = [p.strip() for p in text.split(",")]
    if any(not p for p in items):
        raise InvalidInputError(f"malformed value list {spec!r}: empty item; e.g. 0.5,1,2")
    try:
        values = [float(p) for p in items]
    except ValueError:
        raise InvalidInputError(f"malformed value list {spec!r}: every item must be a number, e.g. 0.5,1,2") from None
    return _check_values(values, repr(spec))


def evaluate_robustness(policy: Any, env_id: str | None, param: str, values: Sequence[float] | str,
                        episodes: int = 20, seed: int = 0,
                        env_params: dict[str, Any] | None = None) -> pd.DataFrame:
    """The paper's test protocol: ``episodes`` episodes at every value of ``param``.

    Args:
      policy: an agent, a run folder, an object with SB3's ``.predict`` or a callable ``obs -> action``.
      env_id: the env to test on; ``None`` means the agent's own env.
      param: the physics parameter to vary (see :func:`robustdrl.envs.param_specs`).
      values: the grid, a sequence of numbers or a string for :func:`parse_values`.
      episodes: episodes per value; episode ``i`` is reset with seed ``seed + i`` at every value.
      env_params: the other parameters, held fixed over the grid; by default the agent's training
        params (nominal physics for other policies).

    Returns one row per episode: ``env, algo, alpha, penalize, seed, param, value, episode, return,
    length, risk``. ``algo, alpha, risk, penalize, seed`` describe the run (``seed`` is its training
    seed; ``alpha`` the parameter of the measure ``risk``) and are missing (NaN) for policies that are
    not ours. Every input is checked before any episode runs.
    """
    from robustdrl.agents.base import Agent
    from robustdrl.envs import make_env

    _check_episodes_and_seed(episodes, seed)
    grid = parse_values(values) if isinstance(values, str) else _check_values(list(values), "given")
    if not isinstance(param, str) or not param:
        raise InvalidInputError(f"param must be a parameter name, got {param!r}")
    if isinstance(policy, str | Path):
        policy = Agent.load(policy)
    if isinstance(policy, Agent):
        if env_id is None:
            env_id = policy.env_id
        if env_params is None:
            env_params = policy.env_params
    if env_id is None:
        raise InvalidInputError("evaluate_robustness needs an env id (the policy records none)")
    batch_policy, meta = as_batch_policy(policy)
    fixed = {k: v for k, v in dict(env_params or {}).items() if k != param}

    probe = make_env(env_id, **fixed)  # checks the id and the fixed params
    try:
        for value in grid:
            probe.family.validate({param: value}, env_id)
        if isinstance(policy, Agent) and tuple(probe.observation_space.shape) != tuple(policy.obs_shape):
            raise InvalidInputError(
                f"the policy expects observations of shape {tuple(policy.obs_shape)}, {env_id} gives {probe.observation_space.shape}"
            )
    finally:
        probe.close()

    envs: list[gym.Env] = []
    try:
        for value in grid:
            for _ in range(episodes):
                envs.append(make_env(env_id, **fixed, **{param: value}))
        seeds = [seed + i for _ in grid for i in range(episodes)]
        returns, lengths = _run_envs(batch_policy, envs, seeds)
    finally:
        for env in envs:
            env.close()

    n = len(envs)
    table = pd.DataFrame({
        "env": [env_id] * n,
        "algo": [meta.get("algo")] * n,
        "alpha": np.full(n, meta.get("alpha", np.nan), np.float64),
        "risk": [meta.get("risk")] * n,
        "penalize": [meta.get("penalize")] * n,
        "seed": np.full(n, meta["seed"], np.int64) if "seed" in meta else np.full(n, np.nan),
        "param": [param] * n,
        "value": np.repeat(np.asarray(grid, np.float64), episodes),
        "episode": np.tile(np.arange(episodes, dtype=np.int64), len(grid)),
        "return": returns,
        "length": lengths,
    })
    return table[RESULT_COLUMNS]


# ----------------------------------------------------------------------------------------------
# Summaries
# ----------------------------------------------------------------------------------------------


def with_risk_column(table: pd.DataFrame) -> pd.DataFrame:
    """``table`` with a ``risk`` column: tables written before measures other than mean − α·std
    existed have none, and their runs are all mean − α·std."""
    if "risk" in table.columns:
        return table
    return table.assign(risk=DEFAULT_RISK)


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
    _require_columns(table, POINT_KEYS + ["return"])
    rng = np.random.default_rng(seed)
    rows = []
    for key, group in table.groupby(POINT_KEYS, dropna=False, sort=True):
        returns = group["return"].to_numpy(np.float64)
        ci_low, ci_high = _bootstrap_ci(returns, confidence, n_resamples, rng)
        rows.append({
            **dict(zip(POINT_KEYS, key, strict=True)),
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
    and the mean over the grid (every value weighted equally) — the paper's robustness in one number."""
    table = with_risk_column(table)
    _require_columns(table, POINT_KEYS + ["return"])
    means = table.groupby(POINT_KEYS, dropna=False, sort=True)["return"].mean().reset_index(name="mean")
    rows = []
    for key, curve in means.groupby(CURVE_KEYS, dropna=False, sort=True):
        worst = curve.loc[curve["mean"].idxmin()]
        best = curve.loc[curve["mean"].idxmax()]
        rows.append({
            **dict(zip(CURVE_KEYS, key, strict=True)),
            "values": len(curve),
            "worst_mean": float(worst["mean"]),
            "worst_value": float(worst["value"]),
            "mean_over_grid": float(curve["mean"].mean()),
            "best_mean": float(best["mean"]),
            "best_value": float(best["value"]),
        })
    return pd.DataFrame(rows)


__all__ = [
    "RESULT_COLUMNS", "as_batch_policy", "evaluate_policy", "evaluate_robustness", "parse_values", "run_episodes",
    "summarize", "summarize_curves", "with_risk_column",
]
