"""Policy evaluation: episodes run in a vectorized env with batched inference.

A *policy* is one of our agents, a run folder path, an object with an SB3-style
``.predict(obs, deterministic=True)``, or any callable ``obs -> action``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from robustdrl.errors import InvalidInputError

BatchPolicy = Callable[[np.ndarray], np.ndarray]


def as_batch_policy(policy: Any) -> tuple[BatchPolicy, dict[str, Any]]:
    """A function from a batch of observations to a batch of actions, plus run metadata if any."""
    from robustdrl.agents.base import Agent

    if isinstance(policy, str | Path):
        policy = Agent.load(policy)
    if isinstance(policy, Agent):
        meta = {"algo": policy.algo, "alpha": policy.alpha, "penalize": policy.penalize, "seed": policy.seed}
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


def run_episodes(policy: BatchPolicy, env_fns: list[Callable[[], gym.Env]], seeds: list[int]) -> tuple[np.ndarray, np.ndarray]:
    """One episode in each env (reset with its seed), stepped together; returns (returns, lengths)."""
    n = len(env_fns)
    envs = gym.vector.SyncVectorEnv(env_fns)
    try:
        obs, _ = envs.reset(seed=[int(s) for s in seeds])
        returns = np.zeros(n, np.float64)
        lengths = np.zeros(n, np.int64)
        done = np.zeros(n, bool)
        while not done.all():
            actions = policy(np.asarray(obs, np.float32))
            obs, rewards, terminated, truncated, _ = envs.step(actions)
            active = ~done
            returns[active] += rewards[active]
            lengths[active] += 1
            done |= active & (terminated | truncated)
        return returns, lengths
    finally:
        envs.close()


def evaluate_policy(policy: Any, env_id: str, episodes: int = 20, seed: int = 0,
                    env_params: dict[str, Any] | None = None) -> dict[str, Any]:
    """Return statistics of ``episodes`` episodes (episode i reset with seed ``seed + i``)."""
    from robustdrl.envs import make_env

    if not isinstance(episodes, int) or episodes < 1:
        raise InvalidInputError(f"episodes must be an integer >= 1, got {episodes!r}")
    batch_policy, meta = as_batch_policy(policy)
    params = dict(env_params or {})
    make_env(env_id, **params).close()  # validate id and params before building the vector env
    returns, lengths = run_episodes(
        batch_policy, [lambda: make_env(env_id, **params) for _ in range(episodes)], [seed + i for i in range(episodes)]
    )
    return {
        "env": env_id, **meta, "episodes": episodes, "mean": float(returns.mean()), "std": float(returns.std()),
        "min": float(returns.min()), "max": float(returns.max()), "mean_length": float(lengths.mean()),
        "returns": returns.tolist(),
    }
