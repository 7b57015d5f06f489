"""The host training loop of on-policy agents (PPO) on ``n_envs`` copies of a Gymnasium env:
:class:`~robustdrl.agents.program.Rollout` (one rollout's arrays), :class:`OnPolicyLoop` (what a checkpoint must hold between
rollouts) and :class:`OnPolicyAgent` (collect a rollout with the behaviour policy, then the
algorithm's update on it). The fast path runs the same rollouts compiled
(:func:`robustdrl.agents.program.on_policy_program`).

A subclass sets, in its ``_build``, ``_behaviour(params, obs, key) -> (key, actions, log_probs)``
and implements ``_env_actions`` (stored actions -> env actions) and :meth:`OnPolicyAgent._update_on`;
its config has ``n_envs``, ``n_steps`` and the normalisation fields of
:mod:`robustdrl.normalization`.
"""

from __future__ import annotations

import abc
import functools
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from robustdrl.agents.base import Agent, CheckpointSchedule
from robustdrl.agents.program import Rollout
from robustdrl.errors import InvalidInputError
from robustdrl.normalization import RunningStats, observe, policy_obs, scale_rewards
from robustdrl.randomize import RandomizedEnv


@dataclass
class OnPolicyLoop:
    """The host loop's state between rollouts, beyond the agent state and the training envs."""

    start_step: int
    total_timesteps: int
    key: Array  # the behaviour policy's sampling key
    obs_stats: RunningStats  # float64 on the host; float32 copies go into the state per update
    return_stats: RunningStats
    last_metrics: dict[str, float] = field(default_factory=dict)
    elapsed: float = 0.0


class OnPolicyAgent(Agent):
    """Agents trained on rollouts of ``n_envs × n_steps`` steps (PPO): the host loop, its
    checkpoints and its episode log; the update on each rollout is the subclass's."""

    @abc.abstractmethod
    def _env_actions(self, actions: np.ndarray) -> np.ndarray:
        """The behaviour policy's actions as the envs take them (clipped to a Box)."""

    @abc.abstractmethod
    def _update_on(self, loop: OnPolicyLoop, rollout: Rollout, writer: Any) -> None:
        """The algorithm's update on one rollout: the new state in ``self.state``, its metrics in
        ``loop.last_metrics``."""

    def _make_vector_env(self) -> gym.vector.SyncVectorEnv:
        from robustdrl.envs import make_env

        if self.env_id is None:
            raise InvalidInputError(f"{self.display_name} trains on copies of the env and needs a registered env id, "
                                    "not an instance")
        env_id, params, randomization, seed = self.env_id, dict(self.env_params), self.randomization, self.seed

        def make(index: int) -> gym.Env:
            env = make_env(env_id, **params)
            # Each of the n_envs envs draws its own physics stream (robustdrl.randomize).
            return RandomizedEnv(env, randomization, seed, index) if randomization else env

        return gym.vector.SyncVectorEnv([functools.partial(make, i) for i in range(self.config.n_envs)],
                                        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)

    def learn(self, total_timesteps: int, progress_bar: bool = False, log_dir: str | Path | None = None,
              checkpoint_every: int | None = None) -> OnPolicyAgent:
        """Train for at least ``total_timesteps`` env steps (all envs together).

        Args:
          total_timesteps: env steps to collect (> 0); rounded up to whole rollouts. An agent made
            by :meth:`from_checkpoint` finishes the checkpointed call and needs its ``total_timesteps``.
          progress_bar: show a progress bar (tqdm).
          log_dir: if given, write TensorBoard events to ``log_dir/tb`` and, with ``checkpoint_every``,
            save the run folder and a resumable checkpoint there every ``checkpoint_every`` steps
            (at the end of the rollout that passes them).

        Calling ``learn`` again continues the same episodes; schedules restart from their initial
        value for every call (they run over that call's ``total_timesteps``).
        """
        loop, writer, bar = self._begin_learn(total_timesteps, checkpoint_every, progress_bar, log_dir)
        buffers = self._rollout_buffers()
        checkpoints = CheckpointSchedule(loop.start_step, checkpoint_every if log_dir is not None else None,
                                         self.num_timesteps)
        started = time.perf_counter() - loop.elapsed
        try:
            while self.num_timesteps - loop.start_step < loop.total_timesteps:
                rollout = self._collect_rollout(loop, buffers, writer, started)
                self._update_on(loop, rollout, writer)
                self._show_progress(bar, min(self.num_timesteps - loop.start_step, loop.total_timesteps))
                if checkpoints.due(self.num_timesteps):
                    self._checkpoint_into(log_dir, loop, started)
                self._stop_if_signalled(log_dir if checkpoint_every else None, loop, started)
        finally:
            self._close_logging(writer, bar)
        self.last_train_metrics = loop.last_metrics
        self.trained_loop = "gymnasium"
        jax.block_until_ready(self.state)
        return self

    def _start_loop(self, total_timesteps: int) -> OnPolicyLoop:
        """A fresh learn call: the vector env (reset on the first call), host statistics, the key."""
        if getattr(self, "_envs", None) is None:
            self._envs = self._make_vector_env()
            seed = self.seed if self.num_timesteps == 0 else self.seed + self.num_timesteps
            raw_obs, _ = self._envs.reset(seed=seed)
            self._raw_obs = np.asarray(raw_obs, np.float32)
            self._reset_pending = True  # the reset obs still has to enter the running statistics
            self._episode_returns = np.zeros(self.config.n_envs)
            self._episode_lengths = np.zeros(self.config.n_envs, np.int64)
            self._discounted_returns = np.zeros(self.config.n_envs)
        # Running statistics live on the host (float64) during the call and go back into the state
        # before every update, so the state — and a checkpoint — always holds the current ones.
        obs_stats = jax.tree.map(lambda x: np.asarray(x, np.float64), self.state.obs_stats)
        return_stats = jax.tree.map(lambda x: np.asarray(x, np.float64), self.state.return_stats)
        if self._reset_pending:
            obs_stats = observe(obs_stats, self._raw_obs.astype(np.float64), self.config)
        self._reset_pending = False
        key = jax.random.fold_in(self.state.key, 0x5EED)
        return OnPolicyLoop(self.num_timesteps, total_timesteps, key, obs_stats, return_stats)

    def _rollout_buffers(self) -> dict[str, np.ndarray]:
        T, N = self.config.n_steps, self.config.n_envs
        action_shape = (N, self.action_dim) if self.continuous else (N,)
        return {
            "obs": np.zeros((T, N, *self.obs_shape), np.float32),
            "next_obs": np.zeros((T, N, *self.obs_shape), np.float32),
            "actions": np.zeros((T, *action_shape), np.float32 if self.continuous else np.int32),
            "log_probs": np.zeros((T, N), np.float32),
            "rewards": np.zeros((T, N), np.float32),
            "terminated": np.zeros((T, N), bool),
            "truncated": np.zeros((T, N), bool),
        }

    def _policy_obs(self, loop: OnPolicyLoop, raw: np.ndarray) -> np.ndarray:
        return policy_obs(loop.obs_stats, raw, self.config).astype(np.float32)

    def _collect_rollout(self, loop: OnPolicyLoop, buffers: dict[str, np.ndarray], writer: Any, started: float) -> Rollout:
        """``n_steps`` steps of the ``n_envs`` envs with the behaviour policy, into ``buffers``."""
        config = self.config
        obs = self._policy_obs(loop, self._raw_obs)
        for t in range(config.n_steps):
            loop.key, actions, log_probs = self._behaviour(self.state.params, obs, loop.key)
            actions = np.asarray(actions)
            raw_next, rewards, terminated, truncated, info = self._envs.step(self._env_actions(actions))
            raw_next = np.asarray(raw_next, np.float32)
            rewards = np.asarray(rewards, np.float64)
            done = terminated | truncated
            self.num_timesteps += config.n_envs
            true_next_raw = raw_next.copy()  # successor of obs: the final obs where an episode ended
            if done.any():
                for i in np.flatnonzero(info["_final_obs"]):
                    true_next_raw[i] = info["final_obs"][i]
            loop.obs_stats = observe(loop.obs_stats, raw_next.astype(np.float64), config)
            buffers["rewards"][t], self._discounted_returns, loop.return_stats = scale_rewards(
                loop.return_stats, self._discounted_returns, rewards, done, config)
            buffers["obs"][t] = obs
            buffers["actions"][t] = actions
            buffers["log_probs"][t] = np.asarray(log_probs)
            buffers["terminated"][t] = terminated
            buffers["truncated"][t] = truncated
            next_obs = self._policy_obs(loop, raw_next)
            buffers["next_obs"][t] = self._policy_obs(loop, true_next_raw) if done.any() else next_obs
            obs = next_obs
            self._log_episodes(loop, rewards, done, writer, started)
        self._raw_obs = raw_next
        return Rollout(**buffers)

    def _log_episodes(self, loop: OnPolicyLoop, rewards: np.ndarray, done: np.ndarray, writer: Any, started: float) -> None:
        self._episode_returns += rewards
        self._episode_lengths += 1
        for i in np.flatnonzero(done):
            row = self.metrics_row(
                step=self.num_timesteps, episode=len(self.metrics) + 1, episode_return=float(self._episode_returns[i]),
                episode_length=int(self._episode_lengths[i]), last_metrics=loop.last_metrics,
                exploration=self.logged_exploration(self.num_timesteps, loop.total_timesteps, loop.last_metrics),
                time=round(time.perf_counter() - started, 3))
            self.metrics.append(row)
            if writer is not None:
                writer.add_scalar("rollout/episode_return", row["episode_return"], self.num_timesteps)
                writer.add_scalar("rollout/episode_length", row["episode_length"], self.num_timesteps)
        self._episode_returns[done] = 0.0
        self._episode_lengths[done] = 0

    def _loop_checkpoint(self, loop: OnPolicyLoop) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        from robustdrl.checkpoint import env_snapshot, prefixed
        from robustdrl.runs import flatten_pytree

        arrays = {
            **prefixed(flatten_pytree({"obs_stats": loop.obs_stats, "return_stats": loop.return_stats}), "loop"),
            "loop/key": np.asarray(jax.device_get(loop.key)), "loop/raw_obs": self._raw_obs,
            "loop/episode_returns": self._episode_returns, "loop/episode_lengths": self._episode_lengths,
            "loop/discounted_returns": self._discounted_returns,
        }
        envs = []
        for i, env in enumerate(self._envs.envs):
            env_arrays, env_meta = env_snapshot(env)
            arrays.update(prefixed(env_arrays, f"env/{i}"))
            envs.append(env_meta)
        meta = {"loop": {"start_step": loop.start_step, "total_timesteps": loop.total_timesteps,
                         "last_metrics": loop.last_metrics, "elapsed": loop.elapsed}, "envs": envs}
        return arrays, meta

    def _restore_loop(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> OnPolicyLoop:
        from robustdrl.checkpoint import CheckpointError, restore_env, subtree

        self._envs = self._make_vector_env()
        self._envs.reset(seed=self.seed)  # every wrapper and sub-env initialised, then overwritten
        if len(meta["envs"]) != len(self._envs.envs):
            raise CheckpointError(f"checkpoint holds {len(meta['envs'])} envs, this config {len(self._envs.envs)}")
        for i, (env, env_meta) in enumerate(zip(self._envs.envs, meta["envs"], strict=True)):
            restore_env(env, subtree(arrays, f"env/{i}"), env_meta)
        self._raw_obs = np.array(arrays["loop/raw_obs"])
        self._episode_returns = np.array(arrays["loop/episode_returns"])
        self._episode_lengths = np.array(arrays["loop/episode_lengths"])
        self._discounted_returns = np.array(arrays["loop/discounted_returns"])
        self._reset_pending = False
        stats = subtree(arrays, "loop")
        obs_stats = RunningStats(**{k: np.array(stats[f"obs_stats/{k}"]) for k in ("mean", "var", "count")})
        return_stats = RunningStats(**{k: np.array(stats[f"return_stats/{k}"]) for k in ("mean", "var", "count")})
        loop = meta["loop"]
        return OnPolicyLoop(int(loop["start_step"]), int(loop["total_timesteps"]), jnp.asarray(arrays["loop/key"]),
                       obs_stats, return_stats, dict(loop["last_metrics"]), float(loop["elapsed"]))

    def close(self) -> None:
        """Close the training envs (they are kept between ``learn`` calls to continue episodes)."""
        if getattr(self, "_envs", None) is not None:
            self._envs.close()
            self._envs = None


__all__ = ["OnPolicyAgent", "OnPolicyLoop", "Rollout"]
