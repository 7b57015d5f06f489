"""A training run as pure functions over a JAX-native env, for the fast path to jit, vmap and drive.

Each algorithm file defines its run once, from its own step functions: QR-DQN, TQC and SAC give
:class:`OffPolicyPieces` (initial state, behaviour action, training phase, action rescaling) to the
one off-policy loop :func:`off_policy_program`; PPO gives :class:`OnPolicyPieces` (initial state,
behaviour policy, update on a rollout) to the rollout loop :func:`on_policy_program`. Both are
:class:`RunProgram` values, which :func:`robustdrl.fastpath.train_many` compiles, vmaps over agents
and runs in chunks. The host loops (:meth:`robustdrl.agents.off_policy.OffPolicyAgent.learn`,
:meth:`robustdrl.agents.on_policy.OnPolicyAgent.learn`) call the same step functions on Gymnasium
envs.

Off-policy schedule, as the host loop: ``train_freq`` env steps, then (once past
``learning_starts``) ``gradient_steps`` updates; random actions before ``learning_starts``.
A run of T steps that is not a multiple of ``train_freq`` ends, as on the host, with a tail of
``T % train_freq`` env steps and no training after them: they change no weight, but they are
steps and episodes of the run, and the run reports them.

Every phase also returns its *record*: per env step whether an episode ended there and its
return, and the training metrics in force when the phase began (those of the latest training
phase before it, NaN before the first), from which :mod:`robustdrl.fastpath` writes one
``metrics.csv`` row per episode, as the host loop does.

``env`` is a :class:`robustdrl.envs.native.NativeEnv` and ``episode_physics`` a
:class:`robustdrl.randomize.EpisodePhysics` (the training physics of each episode).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from robustdrl.errors import InvalidInputError
from robustdrl.normalization import observe, policy_obs, scale_rewards
from robustdrl.replay import Transition, replay_add, replay_init


@dataclass(frozen=True, eq=False)  # compared and hashed by identity: the key of its compiled programs
class RunProgram:
    """One agent's run as pure functions, for ``train_many`` to jit, vmap and drive in chunks.

    ``init(key, α_train, α_test) -> state``; ``begin(state, key, α_train, α_test, physics) -> carry``
    (the loop's whole state: agent, replay or envs, keys); ``phase(carry, index, physics, train)
    -> (carry, (mean_return, episodes))`` runs phase ``index`` (a rollout for PPO), with a training
    step iff the boolean ``train`` (a traced value in the chunk program); the run is
    ``begin`` then the phases of each segment ``(first, end, train)`` in turn, so running a
    segment in several chunks computes the same numbers. ``steps``: the env step ending each phase.
    """

    init: Callable[..., Any]
    begin: Callable[..., Any]
    phase: Callable[..., Any]
    segments: tuple[tuple[int, int, bool], ...]
    steps: np.ndarray
    steps_per_phase: int
    # ``tail(carry, physics) -> (carry, record)``: the last ``tail_steps`` env steps, after the
    # last phase and with no training (off-policy runs of T steps, T not a multiple of train_freq).
    tail: Callable[..., Any] | None = None
    tail_steps: int = 0
    n_envs: int = 1  # envs stepped side by side (PPO's n_envs): a record's step covers all of them

    @property
    def total_steps(self) -> int:
        """Env steps of the whole run (all envs together)."""
        return int(self.steps[-1]) + self.tail_steps


@dataclass(frozen=True)
class OffPolicyPieces:
    """What the shared off-policy loop needs from one algorithm (all pure functions)."""

    init: Callable[[jax.Array, jax.Array, jax.Array], Any]  # (key, α_train, α_test) -> state
    behaviour: Callable[[Any, jax.Array, jax.Array, jax.Array], jax.Array]  # (state, obs, key, step) -> stored action
    # (state, buffer, phase start, phase end) -> (state, metrics) or (state, metrics, present): the
    # phase's scalar metrics, and for a phase that computes only some of them (RARL's players in
    # turn) which ones it computed, the others keeping their latest values.
    train: Callable[[Any, Any, jax.Array, jax.Array], Any]
    to_env: Callable[[jax.Array], jax.Array]  # stored action -> env action
    action_shape: tuple[int, ...]
    action_dtype: Any
    train_freq: int
    learning_starts: int
    buffer_size: int
    # Agents that choose their training physics (M2TD3 per episode, RARL's adversary per step):
    # ``step_physics(state, stored action, physics) -> the physics to step with`` and
    # ``episode_start(state, key, step, last episode's length) -> state`` before every episode.
    step_physics: Callable[[Any, jax.Array, Any], Any] | None = None
    episode_start: Callable[[Any, jax.Array, jax.Array, jax.Array], Any] | None = None


def trained_metrics(output: tuple) -> tuple[dict[str, Any], dict[str, Any]]:
    """A training function's ``(state, metrics[, present])`` as (metrics, which of them it computed)."""
    metrics = output[1]
    present = output[2] if len(output) > 2 else {name: jnp.bool_(True) for name in metrics}
    return metrics, present


def merge_metrics(last: dict[str, Any], metrics: dict[str, Any], present: dict[str, Any]) -> dict[str, Any]:
    """The latest value of every metric: those computed now replace the ones before (as the host
    loops merge each phase's metrics into the last ones)."""
    return {name: jnp.where(present[name], metrics[name].astype(jnp.float32), value) for name, value in last.items()}


def no_metrics(train_output_shape: Any) -> dict[str, Any]:
    """NaN for every metric of a training function's output shape: none computed yet."""
    return {name: jnp.float32(jnp.nan) for name in train_output_shape[1]}


def episode_record(done: jax.Array, returns: jax.Array, metrics: dict[str, Any]) -> dict[str, Any]:
    """A phase's record: where episodes ended and their returns, and the metrics then in force."""
    return {"done": done, "return": returns.astype(jnp.float32), "metrics": metrics}


def off_policy_program(env: Any, pieces: OffPolicyPieces, total_timesteps: int, episode_physics: Any) -> RunProgram:
    """The off-policy loop of one agent: a warm segment of phases without training, then phases
    of ``train_freq`` env steps each followed by a training phase, then the tail."""
    freq = pieces.train_freq
    n_phases, tail_steps = divmod(total_timesteps, freq)
    if n_phases < 1:
        raise InvalidInputError(f"total_timesteps {total_timesteps} is less than one train_freq ({freq})")
    # Phase p (1-based) ends at env step p·freq; it trains iff p·freq > learning_starts.
    warm_phases = min(pieces.learning_starts // freq, n_phases)
    capacity = min(pieces.buffer_size, n_phases * freq)

    def init(key, alpha_train, alpha_test):
        return pieces.init(jax.random.split(key, 3)[0], alpha_train, alpha_test)

    step_physics = pieces.step_physics or (lambda state, action, physics: physics)
    chosen = pieces.episode_start is not None  # then the carry counts the episode's steps as well

    def begin(state, key, alpha_train, alpha_test, physics):
        _, env_key, loop_key = jax.random.split(key, 3)
        buffer = replay_init(capacity, (env.obs_dim,), pieces.action_shape, pieces.action_dtype)
        env_state, obs = env.reset(env_key, physics)
        drawn = episode_physics.first(key)
        if chosen:
            state = pieces.episode_start(state, jax.random.fold_in(loop_key, 2**31), jnp.int32(0),
                                         jnp.int32(env.max_episode_steps))
            drawn = (drawn, jnp.int32(0))
        last = no_metrics(jax.eval_shape(pieces.train, state, buffer, jnp.int32(0), jnp.int32(freq)))
        return (state, buffer, env_state, obs, jnp.float32(0.0), loop_key, drawn, last)

    def env_step(carry, physics):
        state, env_state, obs, episode_return, key, step, drawn = carry
        if chosen:
            drawn, length = drawn
        key, act_key, reset_key = jax.random.split(key, 3)
        action = pieces.behaviour(state, obs, act_key, step)
        next_state, next_obs, reward, terminated, truncated = env.step(
            env_state, pieces.to_env(action), step_physics(state, action, episode_physics.current(drawn, physics)))
        done = terminated | truncated
        transition = Transition(obs, action, reward, next_obs, terminated, truncated)
        reset_state, reset_obs = env.reset(reset_key, physics)
        env_state = jax.tree.map(lambda r, n: jnp.where(done, r, n), reset_state, next_state)
        finished_return = episode_return + reward
        drawn = episode_physics.after(drawn, done)
        if chosen:
            # A key of its own: the reset's key already drew the next initial state.
            state = jax.lax.cond(done, lambda s: pieces.episode_start(s, jax.random.fold_in(reset_key, 1), step + 1,
                                                                      length + 1),
                                 lambda s: s, state)
            drawn = (drawn, jnp.where(done, 0, length + 1))
        carry = (state, env_state, jnp.where(done, reset_obs, next_obs),
                 jnp.where(done, 0.0, finished_return), key, step + 1, drawn)
        return carry, (transition, done, finished_return)

    def collect(carry, start, length, physics):
        """``length`` env steps from env step ``start``: (the loop's carry, transitions, done, returns)."""
        state, buffer, env_state, obs, episode_return, key, drawn, last = carry
        (state, env_state, obs, episode_return, key, _, drawn), (transitions, done, returns) = jax.lax.scan(
            lambda c, _: env_step(c, physics), (state, env_state, obs, episode_return, key, start, drawn), None,
            length=length)
        return (state, buffer, env_state, obs, episode_return, key, drawn, last), transitions, done, returns

    def train_step(state, buffer, start, last):
        metrics, present = trained_metrics(output := pieces.train(state, buffer, start, start + freq))
        return output[0], merge_metrics(last, metrics, present)

    def phase(carry, phase_index, physics, train):
        start = phase_index * freq
        carry, transitions, done, returns = collect(carry, start, freq, physics)
        state, buffer, env_state, obs, episode_return, key, drawn, last = carry
        buffer = replay_add(buffer, transitions)
        # ``train`` is traced in the chunk program: one compiled program runs both segments.
        state, trained = jax.lax.cond(train, lambda s, m: train_step(s, buffer, start, m), lambda s, m: (s, m),
                                      state, last)
        episodes = done.sum()
        mean_return = jnp.where(episodes > 0, (returns * done).sum() / jnp.maximum(episodes, 1), jnp.nan)
        record = episode_record(done, returns, last)
        return (state, buffer, env_state, obs, episode_return, key, drawn, trained), (mean_return, episodes, record)

    def tail(carry, physics):
        # Nothing trains after these steps: their transitions are not stored.
        carry, _, done, returns = collect(carry, jnp.int32(n_phases * freq), tail_steps, physics)
        return carry, episode_record(done, returns, carry[-1])

    steps = (np.arange(n_phases) + 1) * freq
    return RunProgram(init, begin, phase, ((0, warm_phases, False), (warm_phases, n_phases, True)), steps, freq,
                      tail if tail_steps else None, tail_steps)


# ----------------------------------------------------------------------------------------------
# The on-policy loop: rollouts of n_envs envs side by side
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class Rollout:
    """T steps of N envs, time-major (T, N, ...). ``next_obs[t]`` is the true successor of ``obs[t]``:
    the env's final observation where the episode ended at t, else ``obs[t + 1]``. Observations are
    stored already normalised; rewards are the (normalised, if configured) training rewards."""

    obs: jax.Array
    actions: jax.Array
    log_probs: jax.Array
    rewards: jax.Array
    terminated: jax.Array
    truncated: jax.Array
    next_obs: jax.Array


@dataclass(frozen=True)
class OnPolicyPieces:
    """What the rollout loop needs from one on-policy algorithm (all pure functions). Its state has
    ``params``, ``obs_stats`` and ``return_stats`` (:mod:`robustdrl.normalization`), which
    ``normalization`` (a config with the normalisation fields) says how to keep."""

    init: Callable[[jax.Array], Any]  # key -> state
    behaviour: Callable[[Any, jax.Array, jax.Array], tuple[jax.Array, jax.Array]]  # (params, obs, key) -> (a, log π)
    # (state, rollout, the fraction of training left after it) -> (state, metrics)
    train: Callable[[Any, Rollout, jax.Array], tuple[Any, dict[str, Any]]]
    to_env: Callable[[jax.Array], jax.Array]  # stored action -> env action
    action_shape: tuple[int, ...]
    action_dtype: Any
    n_envs: int
    n_steps: int
    normalization: Any


def on_policy_program(env: Any, pieces: OnPolicyPieces, total_timesteps: int, episode_physics: Any) -> RunProgram:
    """The host loop of :class:`robustdrl.agents.on_policy.OnPolicyAgent` on ``n_envs`` copies of
    JAX-native env ``env``: whole rollouts of ``n_steps`` steps (the last may overshoot
    ``total_timesteps``, SB3's rule), each followed by the update; one segment; α unused."""
    n_envs, n_steps = pieces.n_envs, pieces.n_steps
    n_rollouts = -(-total_timesteps // (n_envs * n_steps))
    reset_many = jax.vmap(env.reset, in_axes=(0, None))
    env_step = _rollout_step(env, pieces, reset_many, episode_physics)
    config = pieces.normalization

    def init_state(key, alpha_train, alpha_test):
        return pieces.init(jax.random.split(key, 3)[0])

    def rollout_shape() -> Rollout:
        # To name the update's metrics before the first update.
        column = jax.ShapeDtypeStruct((n_steps, n_envs), jnp.float32)
        observations = jax.ShapeDtypeStruct((n_steps, n_envs, env.obs_dim), jnp.float32)
        actions = jax.ShapeDtypeStruct((n_steps, n_envs, *pieces.action_shape), pieces.action_dtype)
        flags = jax.ShapeDtypeStruct((n_steps, n_envs), jnp.bool_)
        return Rollout(obs=observations, actions=actions, log_probs=column, rewards=column, terminated=flags,
                       truncated=flags, next_obs=observations)

    def begin(state, key, alpha_train, alpha_test, physics):
        _, env_key, loop_key = jax.random.split(key, 3)
        env_states, raw_obs = reset_many(jax.random.split(env_key, n_envs), physics)
        obs_stats = observe(state.obs_stats, raw_obs, config)  # the reset observations first, as on the host
        zeros = jnp.zeros(n_envs, jnp.float32)
        last = no_metrics(jax.eval_shape(lambda s, r: pieces.train(s, r, jnp.float32(1.0)), state, rollout_shape()))
        return (state, env_states, raw_obs, obs_stats, zeros, zeros, loop_key, episode_physics.first(key, n_envs), last)

    def rollout(carry, index, physics):
        state, env_states, raw_obs, obs_stats, discounted, episode_returns, key, drawn, last = carry
        (_, env_states, raw_obs, obs_stats, return_stats, discounted, episode_returns, key, drawn), (batch, done, finished) = (
            jax.lax.scan(lambda c, _: env_step(c, physics),
                         (state.params, env_states, raw_obs, obs_stats, state.return_stats, discounted,
                          episode_returns, key, drawn), None, length=n_steps))
        progress = 1.0 - (index + 1).astype(jnp.float32) * (n_envs * n_steps) / total_timesteps
        state, metrics = pieces.train(state.replace(obs_stats=obs_stats, return_stats=return_stats), batch, progress)
        episodes = done.sum()
        mean_return = jnp.where(episodes > 0, (finished * done).sum() / jnp.maximum(episodes, 1), jnp.nan)
        # This rollout's episodes were logged before its update: the metrics of the update before.
        record = episode_record(done, finished, last)
        last = merge_metrics(last, *trained_metrics((state, metrics)))
        return ((state, env_states, raw_obs, obs_stats, discounted, episode_returns, key, drawn, last),
                (mean_return, episodes, record))

    def phase(carry, index, physics, train: bool):
        return rollout(carry, index, physics)

    steps = (np.arange(n_rollouts) + 1) * n_envs * n_steps
    return RunProgram(init_state, begin, phase, ((0, n_rollouts, True),), steps, n_envs * n_steps, n_envs=n_envs)


def _rollout_step(env: Any, pieces: OnPolicyPieces, reset_many: Any, episode_physics: Any) -> Callable[..., Any]:
    """One step of the ``n_envs`` envs with the behaviour policy, as a ``lax.scan`` body: the
    vector env's same-step autoreset, the running statistics, and the rollout's row."""
    n_envs, config = pieces.n_envs, pieces.normalization
    # With domain randomisation every env steps at its own episode's physics.
    step_many = jax.vmap(env.step, in_axes=(0, 0, 0 if episode_physics.randomization else None))

    def env_step(carry, physics):
        params, env_states, raw_obs, obs_stats, return_stats, discounted, episode_returns, key, drawn = carry
        key, sample_key, reset_key = jax.random.split(key, 3)
        obs = policy_obs(obs_stats, raw_obs, config)
        actions, log_probs = pieces.behaviour(params, obs, sample_key)
        next_states, next_raw, rewards, terminated, truncated = step_many(
            env_states, pieces.to_env(actions), episode_physics.current(drawn, physics))
        done = terminated | truncated
        reset_states, reset_raw = reset_many(jax.random.split(reset_key, n_envs), physics)
        env_states = jax.tree.map(lambda r, n: jnp.where(done.reshape(-1, *[1] * (n.ndim - 1)), r, n),
                                  reset_states, next_states)
        returned_raw = jnp.where(done[:, None], reset_raw, next_raw)  # what a Gymnasium vector env returns
        obs_stats = observe(obs_stats, returned_raw, config)
        train_rewards, discounted, return_stats = scale_rewards(return_stats, discounted, rewards, done, config)
        finished = episode_returns + rewards
        step = Rollout(obs=obs, actions=actions, log_probs=log_probs, rewards=train_rewards.astype(jnp.float32),
                       terminated=terminated, truncated=truncated,
                       next_obs=policy_obs(obs_stats, next_raw, config))  # the true successor (final obs at an end)
        carry = (params, env_states, returned_raw, obs_stats, return_stats, discounted,
                 jnp.where(done, 0.0, finished), key, episode_physics.after(drawn, done))
        return carry, (step, done, finished)

    return env_step


__all__ = ["OffPolicyPieces", "OnPolicyPieces", "Rollout", "RunProgram", "episode_record", "merge_metrics",
           "no_metrics", "off_policy_program", "on_policy_program", "trained_metrics"]
