"""The fast path: whole training runs as one XLA program on JAX-native envs, vmapped over agents.

``train_many`` compiles env steps, replay (or rollouts), exploration and every update of a run
into a single jitted function and vmaps it over seeds × α × penalize modes, so a sweep costs one
compilation and runs as batched matmuls. ``evaluate_many`` runs agents × parameter values ×
episodes in one program and returns the same tidy table as the Gymnasium evaluation.

Both paths run the same agent code: the loops below call each algorithm's own functional core —
:func:`robustdrl.agents.qrdqn.act` and :func:`~robustdrl.agents.qrdqn.train_phase`,
:func:`robustdrl.agents.soft_actor_critic.sample_action` and
:func:`~robustdrl.agents.soft_actor_critic.train_phase` (TQC and SAC),
:func:`robustdrl.agents.ppo.update` — exactly the functions the Gymnasium host loops call.
Only the env (JAX-native instead of Gymnasium) and the bookkeeping around it differ.

Off-policy schedule (QR-DQN, TQC, SAC), as the host loop: ``train_freq`` env steps, then (once
past ``learning_starts``) ``gradient_steps`` updates; random actions before ``learning_starts``.
Transitions collected after the last training phase cannot influence the agent, so a run of T
steps collects ``(T // train_freq) * train_freq`` of them. PPO, as its host loop: whole rollouts of
``n_envs × n_steps`` steps while fewer than T were collected, running observation/return
statistics updated at every step, linear schedules over the run.
"""

from __future__ import annotations

import functools
import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robustdrl import signals
from robustdrl.agents import ppo, qrdqn, tqc
from robustdrl.agents import soft_actor_critic as sac_core
from robustdrl.configs import check_alpha, check_penalize, check_seed, config_to_dict
from robustdrl.envs.native import NativeEnv, make_native
from robustdrl.errors import InvalidInputError
from robustdrl.randomize import Randomization, draw, episode_key_from, make_randomization
from robustdrl.replay import Transition, replay_add, replay_init
from robustdrl.risk import DEFAULT_RISK, check_risk_param

FAST_ALGOS = ("qrdqn", "tqc", "sac", "ppo")
# Where ``--backend auto`` and sweeps take the fast path. TQC, SAC and PPO run on it through
# ``train_many`` and ``train --backend jax``; auto keeps their host loops so that the shipped
# experiments' PPO cells (docs/results, pretrained models) are what ``reproduce`` recomputes.
AUTO_FAST_ALGOS = ("qrdqn",)
# Agent-steps per compiled chunk (agents vmapped together x env steps): small enough that control
# comes back to Python within about a second on a CPU, large enough that the calls cost nothing.
CHUNK_AGENT_STEPS = 1024


@dataclass
class SweepResult:
    """Stacked states of every agent, their learning curves and the (seed, α, penalize) of each."""

    algo: str
    env_id: str
    config: Any
    config_name: str
    total_timesteps: int
    agents: list[dict[str, Any]]  # [{"seed", "alpha", "penalize"}], in stacking order
    states: Any  # pytree with a leading agent axis
    curve_steps: np.ndarray  # (n_phases,) env step at the end of each phase (rollout for PPO)
    curve_returns: np.ndarray  # (n_agents, n_phases) mean return of episodes ending in the phase (NaN if none)
    curve_episodes: np.ndarray  # (n_agents, n_phases) episodes ending in the phase
    env_params: dict[str, Any] = field(default_factory=dict)  # the training physics (nominal if empty)
    randomize: Randomization = Randomization()  # domain randomisation of the training physics

    def state(self, index: int) -> Any:
        return jax.tree.map(lambda x: x[index], self.states)

    def to_agent(self, index: int):
        """Agent ``index`` as an instance of its algorithm's class, ready to save or evaluate."""
        from robustdrl.agents.base import agent_class

        spec = self.agents[index]
        agent = agent_class(self.algo)(self.env_id, alpha=spec["alpha"], penalize=spec["penalize"],
                                       seed=spec["seed"], config=self.config, env_params=self.env_params,
                                       randomize=self.randomize or None)
        agent.config_name = self.config_name
        agent.state = self.state(index)
        agent.num_timesteps = int(self.curve_steps[-1]) if len(self.curve_steps) else 0
        cumulative = np.cumsum(self.curve_episodes[index])
        # One row per phase in which episodes ended: the mean return of those episodes.
        agent.metrics = [
            {"step": int(step), "episode": int(n), "episode_return": float(ret), "episode_length": float("nan"),
             "loss": float("nan"), "exploration": float("nan"), "time": float("nan")}
            for step, n, ret in zip(self.curve_steps, cumulative, self.curve_returns[index], strict=True)
            if not np.isnan(ret)
        ]
        return agent


# ----------------------------------------------------------------------------------------------
# Per-algorithm pieces: initial state, behaviour action, training phase, evaluation policy
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class OffPolicyPieces:
    """What the shared off-policy loop needs from one algorithm (all pure functions)."""

    init: Callable[[jax.Array, jax.Array, jax.Array], Any]  # (key, α_train, α_test) -> state
    behaviour: Callable[[Any, jax.Array, jax.Array, jax.Array], jax.Array]  # (state, obs, key, step) -> stored action
    train: Callable[[Any, Any, jax.Array, jax.Array], Any]  # (state, buffer, phase start, phase end) -> state
    to_env: Callable[[jax.Array], jax.Array]  # stored action -> env action
    action_shape: tuple[int, ...]
    action_dtype: Any
    train_freq: int
    learning_starts: int
    buffer_size: int


def _box(env: NativeEnv) -> tuple[float, float]:
    return float(env.action_low), float(env.action_high)


def _qrdqn_pieces(env: NativeEnv, config: qrdqn.QRDQNConfig, total_timesteps: int) -> OffPolicyPieces:
    n_actions = env.n_actions
    interval = config.target_update_interval

    def init(key, alpha_train, alpha_test):
        state = qrdqn.init(key, (env.obs_dim,), n_actions, config)
        return state.replace(risk=qrdqn.RiskParams(alpha_train=alpha_train, alpha_test=alpha_test))

    def behaviour(state, obs, key, step):
        epsilon = jnp.where(step < config.learning_starts, 1.0, qrdqn.epsilon_schedule(step, total_timesteps, config))
        return qrdqn.act(state, obs[None], key, explore=True, epsilon=epsilon, config=config, n_actions=n_actions)[0]

    def train(state, buffer, start, end):
        n_target = end // interval - start // interval  # target-update events at steps in (start, end]
        state, _ = qrdqn.train_phase(state, buffer, n_target.astype(jnp.int32), n_updates=config.updates_per_phase,
                                     config=config, n_actions=n_actions)
        return state

    return OffPolicyPieces(init, behaviour, train, lambda a: a, (), jnp.int32, config.train_freq,
                           config.learning_starts, config.buffer_size)


def _soft_actor_critic_pieces(env: NativeEnv, config: Any, head: sac_core.CriticHead, total_timesteps: int) -> OffPolicyPieces:
    action_dim = env.action_dim
    low, high = _box(env)

    def init(key, alpha_train, alpha_test):
        return sac_core.init(key, env.obs_dim, action_dim, config, head, alpha=alpha_train)

    def behaviour(state, obs, key, step):
        random_key, sample_key = jax.random.split(key)
        uniform = jax.random.uniform(random_key, (action_dim,), jnp.float32, -1.0, 1.0)
        sampled = sac_core.sample_action(state.actor_params, obs[None], sample_key, config=config, action_dim=action_dim)[0][0]
        return jnp.where(step < config.learning_starts, uniform, sampled)

    def train(state, buffer, start, end):
        progress = 1.0 - end.astype(jnp.float32) / total_timesteps  # the host loop's progress_remaining
        state, _ = sac_core.train_phase(state, buffer, progress, n_updates=config.updates_per_phase, config=config,
                                        head=head, action_dim=action_dim)
        return state

    return OffPolicyPieces(init, behaviour, train, lambda a: low + 0.5 * (a + 1.0) * (high - low), (action_dim,),
                           jnp.float32, config.train_freq, config.learning_starts, config.buffer_size)


@dataclass(frozen=True)
class RunProgram:
    """One agent's run as pure functions, for ``train_many`` to jit, vmap and drive in chunks.

    ``init(key, α_train, α_test) -> state``; ``begin(state, key, α_train, α_test, physics) -> carry``
    (the loop's whole state: agent, replay or envs, keys); ``advance(carry, indices, physics, train)
    -> (carry, (mean_return, episodes))`` runs the phases (rollouts for PPO) ``indices``; the run is
    ``begin`` then ``advance`` over each segment ``(first, end, train)`` in turn, so running a
    segment in several chunks computes the same numbers. ``steps``: the env step ending each phase.
    """

    init: Callable[..., Any]
    begin: Callable[..., Any]
    advance: Callable[..., Any]
    segments: tuple[tuple[int, int, bool], ...]
    steps: np.ndarray
    steps_per_phase: int


@dataclass(frozen=True)
class EpisodePhysics:
    """The training physics of each episode: the run's constant physics, or, with domain
    randomisation, a draw per episode (:mod:`robustdrl.randomize`) carried in the loop's state as
    ``(agent key, physics, episodes started)`` per env. Without randomisation that state is None
    and the program is exactly the one of constant physics."""

    env: NativeEnv
    randomization: Randomization = Randomization()
    base: tuple[tuple[str, float], ...] = ()  # user-facing values besides the randomised ones

    def _physics(self, drawn: dict[str, jax.Array]) -> dict[str, jax.Array]:
        values = {**self.env.family.defaults(), **dict(self.base), **drawn}
        return {k: jnp.asarray(v, jnp.float32) for k, v in self.env.family.physics(values).items()}

    def _draw(self, key: jax.Array, env_index: Any, episode: Any) -> dict[str, jax.Array]:
        return self._physics(draw(self.randomization, episode_key_from(key, env_index, episode)))

    def first(self, key: jax.Array, n_envs: int | None = None) -> Any:
        """The state at the first reset: episode 0 of every env drawn."""
        if not self.randomization:
            return None
        if n_envs is None:
            return (key, self._draw(key, 0, 0), jnp.int32(1))
        indices = jnp.arange(n_envs)
        return (key, jax.vmap(lambda i: self._draw(key, i, 0))(indices), jnp.ones(n_envs, jnp.int32))

    def current(self, episodes: Any, physics: dict[str, jax.Array]) -> dict[str, jax.Array]:
        """The physics to step with now."""
        return physics if episodes is None else episodes[1]

    def after(self, episodes: Any, done: jax.Array) -> Any:
        """Where an episode ended, the next one's draw."""
        if episodes is None:
            return None
        key, physics, started = episodes
        if done.ndim == 0:
            fresh = self._draw(key, 0, started)
        else:
            fresh = jax.vmap(lambda i, n: self._draw(key, i, n))(jnp.arange(done.shape[0]), started)
        pick = lambda new, old: jnp.where(done.reshape(done.shape + (1,) * (new.ndim - done.ndim)), new, old)  # noqa: E731
        return (key, jax.tree.map(pick, fresh, physics), started + done.astype(jnp.int32))


def _off_policy_run(env: NativeEnv, pieces: OffPolicyPieces, total_timesteps: int,
                    episode_physics: EpisodePhysics) -> RunProgram:
    """The off-policy loop of one agent: a warm segment of phases without training, then phases
    of ``train_freq`` env steps each followed by a training phase."""
    freq = pieces.train_freq
    n_phases = total_timesteps // freq
    if n_phases < 1:
        raise InvalidInputError(f"total_timesteps {total_timesteps} is less than one train_freq ({freq})")
    # Phase p (1-based) ends at env step p·freq; it trains iff p·freq > learning_starts.
    warm_phases = min(pieces.learning_starts // freq, n_phases)
    capacity = min(pieces.buffer_size, n_phases * freq)

    def init(key, alpha_train, alpha_test):
        return pieces.init(jax.random.split(key, 3)[0], alpha_train, alpha_test)

    def begin(state, key, alpha_train, alpha_test, physics):
        _, env_key, loop_key = jax.random.split(key, 3)
        buffer = replay_init(capacity, (env.obs_dim,), pieces.action_shape, pieces.action_dtype)
        env_state, obs = env.reset(env_key, physics)
        return (state, buffer, env_state, obs, jnp.float32(0.0), loop_key, episode_physics.first(key))

    def env_step(carry, physics):
        state, env_state, obs, episode_return, key, step, drawn = carry
        key, act_key, reset_key = jax.random.split(key, 3)
        action = pieces.behaviour(state, obs, act_key, step)
        next_state, next_obs, reward, terminated, truncated = env.step(
            env_state, pieces.to_env(action), episode_physics.current(drawn, physics))
        done = terminated | truncated
        transition = Transition(obs, action, reward, next_obs, terminated, truncated)
        reset_state, reset_obs = env.reset(reset_key, physics)
        env_state = jax.tree.map(lambda r, n: jnp.where(done, r, n), reset_state, next_state)
        finished_return = episode_return + reward
        carry = (state, env_state, jnp.where(done, reset_obs, next_obs),
                 jnp.where(done, 0.0, finished_return), key, step + 1, episode_physics.after(drawn, done))
        return carry, (transition, done, finished_return)

    def phase(carry, phase_index, physics, train: bool):
        state, buffer, env_state, obs, episode_return, key, drawn = carry
        start = phase_index * freq
        (state, env_state, obs, episode_return, key, _, drawn), (transitions, done, returns) = jax.lax.scan(
            lambda c, _: env_step(c, physics), (state, env_state, obs, episode_return, key, start, drawn), None,
            length=freq)
        buffer = replay_add(buffer, transitions)
        if train:
            state = pieces.train(state, buffer, start, start + freq)
        episodes = done.sum()
        mean_return = jnp.where(episodes > 0, (returns * done).sum() / jnp.maximum(episodes, 1), jnp.nan)
        return (state, buffer, env_state, obs, episode_return, key, drawn), (mean_return, episodes)

    def advance(carry, indices, physics, train: bool):
        return jax.lax.scan(lambda c, i: phase(c, i, physics, train), carry, indices)

    steps = (np.arange(n_phases) + 1) * freq
    return RunProgram(init, begin, advance, ((0, warm_phases, False), (warm_phases, n_phases, True)), steps, freq)


def _ppo_run(env: NativeEnv, config: ppo.PPOConfig, total_timesteps: int,
             episode_physics: EpisodePhysics) -> RunProgram:
    """PPO's host loop as a :class:`RunProgram` of rollouts (one segment); α unused."""
    n_envs, n_steps = config.n_envs, config.n_steps
    n_rollouts = math.ceil(total_timesteps / (n_envs * n_steps))
    continuous = not env.discrete
    action_dim = env.action_dim if continuous else env.n_actions
    net = ppo.make_network(config, action_dim, continuous)
    reset_many = jax.vmap(env.reset, in_axes=(0, None))
    # With domain randomisation every env steps at its own episode's physics.
    step_many = jax.vmap(env.step, in_axes=(0, 0, 0 if episode_physics.randomization else None))

    def policy_obs(stats, raw):
        return ppo.normalize(stats, raw, config.clip_obs) if config.normalize_obs else raw

    def scheduled(initial: float, kind: str, progress_remaining):
        return initial * jnp.maximum(progress_remaining, 0.0) if kind == "linear" else jnp.float32(initial)

    def init(key, alpha_train, alpha_test):
        return ppo.init(jax.random.split(key, 3)[0], (env.obs_dim,), action_dim, continuous, config)

    def begin(state, key, alpha_train, alpha_test, physics):
        _, env_key, loop_key = jax.random.split(key, 3)
        env_states, raw_obs = reset_many(jax.random.split(env_key, n_envs), physics)
        obs_stats = state.obs_stats
        if config.normalize_obs:  # the reset observations enter the statistics first, as on the host
            obs_stats = ppo.running_stats_update(obs_stats, raw_obs)
        zeros = jnp.zeros(n_envs, jnp.float32)
        return (state, env_states, raw_obs, obs_stats, zeros, zeros, loop_key, episode_physics.first(key, n_envs))

    def advance(carry, indices, physics, train: bool):
        def env_step(carry, _):
            params, env_states, raw_obs, obs_stats, return_stats, discounted, episode_returns, key, drawn = carry
            key, sample_key, reset_key = jax.random.split(key, 3)
            obs = policy_obs(obs_stats, raw_obs)
            dist = net.apply(params, obs, method=ppo.ActorCritic.policy)
            actions = ppo.sample(sample_key, dist, continuous)
            log_probs = ppo.log_prob(dist, actions, continuous)
            env_actions = jnp.clip(actions, env.action_low, env.action_high) if continuous else actions
            next_states, next_raw, rewards, terminated, truncated = step_many(
                env_states, env_actions, episode_physics.current(drawn, physics))
            done = terminated | truncated
            reset_states, reset_raw = reset_many(jax.random.split(reset_key, n_envs), physics)
            env_states = jax.tree.map(lambda r, n: jnp.where(done.reshape(-1, *[1] * (n.ndim - 1)), r, n),
                                      reset_states, next_states)
            returned_raw = jnp.where(done[:, None], reset_raw, next_raw)  # what a Gymnasium vector env returns
            if config.normalize_obs:
                obs_stats = ppo.running_stats_update(obs_stats, returned_raw)
            train_rewards = rewards
            if config.normalize_reward:
                discounted = discounted * config.gamma + rewards
                return_stats = ppo.running_stats_update(return_stats, discounted)
                train_rewards = jnp.clip(rewards / jnp.sqrt(return_stats.var + 1e-8), -config.clip_reward,
                                         config.clip_reward)
                discounted = jnp.where(done, 0.0, discounted)
            finished = episode_returns + rewards
            step = ppo.Rollout(obs=obs, actions=actions, log_probs=log_probs, rewards=train_rewards.astype(jnp.float32),
                               terminated=terminated, truncated=truncated,
                               next_obs=policy_obs(obs_stats, next_raw))  # the true successor (final obs at an end)
            carry = (params, env_states, returned_raw, obs_stats, return_stats, discounted,
                     jnp.where(done, 0.0, finished), key, episode_physics.after(drawn, done))
            return carry, (step, done, finished)

        def rollout(carry, index):
            state, env_states, raw_obs, obs_stats, discounted, episode_returns, key, drawn = carry
            (_, env_states, raw_obs, obs_stats, return_stats, discounted, episode_returns, key, drawn), (batch, done, finished) = (
                jax.lax.scan(env_step, (state.params, env_states, raw_obs, obs_stats, state.return_stats, discounted,
                                        episode_returns, key, drawn), None, length=n_steps))
            progress = 1.0 - (index + 1).astype(jnp.float32) * (n_envs * n_steps) / total_timesteps
            lr = scheduled(config.learning_rate, config.lr_schedule, progress)
            clip = jnp.maximum(scheduled(config.clip_range, config.clip_schedule, progress), 1e-8)
            state = state.replace(obs_stats=obs_stats, return_stats=return_stats)
            state, _ = ppo.update(state, batch, lr, clip, config=config, action_dim=action_dim, continuous=continuous)
            episodes = done.sum()
            mean_return = jnp.where(episodes > 0, (finished * done).sum() / jnp.maximum(episodes, 1), jnp.nan)
            return (state, env_states, raw_obs, obs_stats, discounted, episode_returns, key, drawn), (mean_return, episodes)

        return jax.lax.scan(rollout, carry, indices)

    steps = (np.arange(n_rollouts) + 1) * n_envs * n_steps
    return RunProgram(init, begin, advance, ((0, n_rollouts, True),), steps, n_envs * n_steps)


def _policy(algo: str, env: NativeEnv, config: Any) -> Callable[[Any, jax.Array], jax.Array]:
    """(agent state, one observation) -> the evaluation policy's env action, per algorithm."""
    if algo == "qrdqn":
        net = qrdqn.make_network(config, env.n_actions)
        return lambda state, obs: qrdqn.greedy_action(
            net.apply(state.params, obs[None]), state.risk.alpha_test, config.risk)[0]
    if algo in ("tqc", "sac"):
        low, high = _box(env)

        def soft_actor_critic(state, obs):
            action = sac_core.deterministic_action(state.actor_params, obs[None], config=config, action_dim=env.action_dim)[0]
            return low + 0.5 * (action + 1.0) * (high - low)

        return soft_actor_critic
    continuous = not env.discrete
    action_dim = env.action_dim if continuous else env.n_actions

    def proximal(state, obs):
        action = ppo.act(state, obs[None], jax.random.PRNGKey(0), explore=False, config=config,
                         action_dim=action_dim, continuous=continuous)[0][0]
        return jnp.clip(action, env.action_low, env.action_high) if continuous else action

    return proximal


def _make_run(algo: str, env: NativeEnv, config: Any, total_timesteps: int,
              episode_physics: EpisodePhysics | None = None):
    episode_physics = episode_physics or EpisodePhysics(env)
    if algo == "qrdqn":
        return _off_policy_run(env, _qrdqn_pieces(env, config, total_timesteps), total_timesteps, episode_physics)
    if algo in ("tqc", "sac"):
        from robustdrl.agents.sac import sac_head

        head = tqc.tqc_head(config) if algo == "tqc" else sac_head()
        return _off_policy_run(env, _soft_actor_critic_pieces(env, config, head, total_timesteps), total_timesteps,
                               episode_physics)
    return _ppo_run(env, config, total_timesteps, episode_physics)


# ----------------------------------------------------------------------------------------------
# Public API
# ----------------------------------------------------------------------------------------------


def agent_grid(seeds: Sequence[int], alphas: Sequence[float], penalize: str | Sequence[str],
               risk: str = DEFAULT_RISK) -> list[dict[str, Any]]:
    """Agents penalize-major, then α (the parameter of measure ``risk``), then seed."""
    modes = [penalize] if isinstance(penalize, str) else list(penalize)
    if not seeds or not alphas or not modes:
        raise InvalidInputError("seeds, alphas and penalize modes must be non-empty")
    check = check_alpha if risk == DEFAULT_RISK else (lambda a: check_risk_param(risk, a))
    return [{"seed": check_seed(s), "alpha": check(a), "penalize": check_penalize(m)}
            for m, a, s in itertools.product(modes, alphas, seeds)]


def train_many(
    algo: str,
    env_id: str,
    config: str | Any | None = None,
    seeds: Sequence[int] = (0,),
    alphas: Sequence[float] = (0.0,),
    penalize: str | Sequence[str] = "both",
    total_timesteps: int = 50_000,
    env_params: dict[str, Any] | None = None,
    agents: list[dict[str, Any]] | None = None,
    group_size: int | None = None,
    checkpoint: str | Path | None = None,
    checkpoint_every: int | None = None,
    risk: str | None = None,
    progress: bool = False,
    randomize: Any = None,
    **overrides: Any,
) -> SweepResult:
    """Train every (seed, α, penalize) combination in one jitted, vmapped program.

    Args:
      algo: one of :data:`FAST_ALGOS` (``qrdqn``, ``tqc``, ``sac``, ``ppo``).
      env_id: a JAX-native env (``CartPole-v1``, ``Acrobot-v1``, ``Pendulum-v1``; see
        :mod:`robustdrl.envs.native`): discrete for QR-DQN, continuous for TQC/SAC, either for PPO.
      config: a named config or config instance, as for the agent classes.
      seeds: the grid's seeds; agents are ordered penalize-major, then α, then seed.
      alphas: the grid's α values. SAC and PPO have no return distribution: α must be 0.
      penalize: the grid's penalize modes (recorded, not used, for SAC and PPO).
      agents: an explicit list of {"seed", "alpha", "penalize"} instead of the grid.
      risk: the risk measure of QR-DQN and TQC (the config's ``risk`` field; ``mean_std`` by
        default), shared by all agents of the call; ``alphas`` are then its parameters (β, η).
      total_timesteps: env steps per agent.
      env_params: training physics (nominal by default).
      group_size: how many agents run side by side in the vmapped program; groups of that size
        then run one after another through the same compiled program (a smaller last group
        compiles once more). None: all agents at once, the right choice on a GPU. On a CPU, where
        vmapping buys no parallelism, 1 is fastest for networks whose per-agent working set
        (weights, Adam moments, replay) overflows the cache when many agents are interleaved:
        the 25-agent CartPole sweep trains about 15% faster than with 13 agents vmapped per core
        (see ``bench/sweep_cartpole.py``). An agent's numbers do not depend on the group it ran in
        beyond float rounding.
      checkpoint: a file to checkpoint the run in: the run goes in chunks of ``checkpoint_every``
        env steps (whole phases; rollouts for PPO), the loop's whole state written there after
        each. If the file exists, the run resumes from it (after checking it is this run's) and
        ends with the numbers of an uninterrupted run.
      progress: show a progress bar (tqdm) of env steps per agent.
      randomize: domain randomisation (:mod:`robustdrl.randomize`): the physics of each episode
        drawn inside the compiled program, with the same draws as the host loop's for each seed.

    The program runs in chunks of about :data:`CHUNK_AGENT_STEPS` agent-steps, so that control
    comes back to Python between them (the progress bar, checkpoints, and SIGINT/SIGTERM within
    :func:`robustdrl.signals.stop_on_signals`); chunking does not change the numbers.
    """
    from robustdrl.agents.base import agent_class
    from robustdrl.configs import replace_config, resolve_named_config

    if algo not in FAST_ALGOS:
        raise InvalidInputError(f"the fast path supports algo {', '.join(FAST_ALGOS)}; got {algo!r}")
    if not isinstance(total_timesteps, int) or isinstance(total_timesteps, bool) or total_timesteps <= 0:
        raise InvalidInputError(f"total_timesteps must be an integer > 0, got {total_timesteps!r}")
    env = make_native(env_id)
    if algo == "qrdqn" and not env.discrete:
        raise InvalidInputError(f"QR-DQN needs a discrete action space; {env_id} has continuous actions "
                                "(use tqc or sac)")
    if algo in ("tqc", "sac") and env.discrete:
        raise InvalidInputError(f"{algo.upper()} needs a continuous action space; {env_id} has discrete actions "
                                "(use qrdqn)")
    cls = agent_class(algo)
    config_name, base = resolve_named_config(config, cls.named_configs, cls.config_class, cls.default_config_name(env_id))
    if risk is not None and getattr(cls, "uses_risk", True):
        overrides = {**overrides, "risk": risk}
    elif risk not in (None, DEFAULT_RISK):
        raise InvalidInputError(f"{algo} has no return distribution: risk measures need qrdqn or tqc, got {risk!r}")
    config = replace_config(base, overrides) if overrides else base
    risk = getattr(config, "risk", DEFAULT_RISK)
    agents = agents if agents is not None else agent_grid(seeds, alphas, penalize, risk)
    for spec in agents:
        cls.valid_penalize(spec["penalize"])  # as the agent classes check it (TQC refuses "test")
    if group_size is not None and (not isinstance(group_size, int) or isinstance(group_size, bool) or group_size < 1):
        raise InvalidInputError(f"group_size must be an integer >= 1 or None, got {group_size!r}")
    if not getattr(cls, "uses_risk", True):
        if any(a["alpha"] != 0 for a in agents):
            raise InvalidInputError(f"{algo} has no return distribution to penalise: alphas must be [0]")
        agents = [{**a, "penalize": "none"} for a in agents]  # as the sweep records these agents
    physics = env.physics(**(env_params or {}))
    randomization = make_randomization(randomize, env.family, env_id)
    base = tuple(env.family.validate(env_params or {}, env_id).items())
    program = _make_run(algo, env, config, total_timesteps, EpisodePhysics(env, randomization, base))
    keys = jnp.stack([jax.random.PRNGKey(a["seed"]) for a in agents])
    params = [qrdqn.risk_params(a["alpha"], a["penalize"], risk) for a in agents]
    inputs = (keys, jnp.stack([r.alpha_train for r in params]), jnp.stack([r.alpha_test for r in params]))
    size = len(agents) if group_size is None else group_size
    groups = [slice(i, i + size) for i in range(0, len(agents), size)]
    every = None if checkpoint is None else _check_checkpoint_every(checkpoint_every, program)
    identity = {"algo": algo, "env_id": env_id, "env_params": dict(env_params or {}),
                "config": config_to_dict(config), "agents": agents, "total_timesteps": total_timesteps,
                "group_size": size, **({"randomize": randomization.to_json()} if randomization else {})}
    target = None if checkpoint is None else _Checkpoint(Path(checkpoint), every, identity)
    bar = _progress_bar(progress, program, algo, env_id, len(agents), len(groups))
    try:
        outputs = _run_in_chunks(program, inputs, physics, groups, target, bar)
    finally:
        if bar is not None:
            bar.close()
    if len(outputs) > 1:
        outputs = [jax.tree.map(lambda *parts: jnp.concatenate(parts), *outputs)]
    states, (returns, episodes) = outputs[0]
    states = jax.block_until_ready(states)
    return SweepResult(algo, env_id, config, config_name, total_timesteps, agents, states, program.steps,
                       np.asarray(returns, np.float64), np.asarray(episodes), dict(env_params or {}),
                       randomization)


def _vmapped_start(program: RunProgram):
    def start(keys, alpha_train, alpha_test, physics):
        # Initial states one agent at a time: XLA:CPU (jaxlib 0.10) can deadlock when two batched
        # QR decompositions (PPO's orthogonal initialisation vmapped over several agents; 8 hang)
        # run concurrently in one program. Initialisation is a negligible part of a run.
        states = jax.lax.map(lambda xs: program.init(*xs), (keys, alpha_train, alpha_test))
        return jax.vmap(program.begin, in_axes=(0, 0, 0, 0, None))(states, keys, alpha_train, alpha_test, physics)

    return start


def _vmapped_advance(program: RunProgram):
    return jax.vmap(program.advance, in_axes=(0, None, None, None))


def _one_shot_program(program: RunProgram):
    """A whole group's run, every segment, as one compiled program: the reference that the chunked
    driver is tested (same numbers) and benchmarked (same speed) against."""
    start, advance = _vmapped_start(program), _vmapped_advance(program)

    def group(keys, alpha_train, alpha_test, physics):
        carry = start(keys, alpha_train, alpha_test, physics)
        curves = []
        for first, end, train in program.segments:
            carry, curve = advance(carry, jnp.arange(first, end), physics, train)
            curves.append(curve)
        return carry[0], jax.tree.map(lambda *parts: jnp.concatenate(parts, axis=1), *curves)

    return jax.jit(group)


def _check_checkpoint_every(checkpoint_every: Any, program: RunProgram) -> int:
    """Phases per chunk: the checkpoint interval in env steps, in whole phases (rollouts for PPO)."""
    if isinstance(checkpoint_every, bool) or not isinstance(checkpoint_every, int) or checkpoint_every <= 0:
        raise InvalidInputError(f"checkpoint_every must be an integer > 0 with a checkpoint, got {checkpoint_every!r}")
    return max(1, checkpoint_every // program.steps_per_phase)


def _chunks(program: RunProgram, chunk: int, start: int = 0) -> list[tuple[int, int, bool]]:
    """The phases from ``start`` on as ``(first, end, train)`` chunks: each segment cut into chunks
    of ``chunk`` phases from its first, a remainder of one phase joined to the chunk before it. A
    chunk is never a one-phase scan inside a longer segment: XLA removes a loop of one iteration
    and fuses its body with what surrounds it, which changes the float rounding (the one-shot
    program runs each segment as one scan)."""
    chunk = max(2, chunk)
    chunks = []
    for first, end, train in program.segments:
        bounds = list(range(first, end, chunk)) + [end]
        if len(bounds) > 2 and bounds[-1] - bounds[-2] == 1:
            del bounds[-2]
        chunks += [(lo, hi, train) for lo, hi in itertools.pairwise(bounds) if hi > start]
    if chunks and chunks[0][0] < start:  # a checkpoint taken elsewhere than on this grid
        lo, hi, train = chunks[0]
        chunks[0] = (start, hi, train)
    return chunks


def _chunk_phases(program: RunProgram, agents: int) -> int:
    return max(1, CHUNK_AGENT_STEPS // (agents * program.steps_per_phase))


@dataclass
class _Checkpoint:
    """Where and how often (in phases) a chunked run writes its carry, and whose run it is."""

    path: Path
    every: int
    identity: dict[str, Any]


def _progress_bar(progress: bool, program: RunProgram, algo: str, env_id: str, agents: int, groups: int):
    if not progress:
        return None
    import sys

    from tqdm.auto import tqdm

    return tqdm(total=int(program.steps[-1]) * groups, desc=f"{algo} {env_id} x{agents} (jit)", unit="step",
                unit_scale=True, file=sys.stderr, dynamic_ncols=True, smoothing=0.1)


def _run_in_chunks(program: RunProgram, inputs: tuple, physics: Any, groups: list[slice],
                   checkpoint: _Checkpoint | None, bar: Any) -> list[Any]:
    """Each group through one compiled chunk program, chunk after chunk; between chunks, the
    progress bar, a checkpoint every ``checkpoint.every`` phases (an existing checkpoint of the
    same run is resumed), and :func:`robustdrl.signals.check` (on SIGTERM, a checkpoint first)."""
    start = jax.jit(_vmapped_start(program))
    # The carry (replay buffer included) is donated: a chunk updates it in place instead of copying.
    advance = jax.jit(_vmapped_advance(program), static_argnums=3, donate_argnums=0)
    outputs, position = [], None
    if checkpoint is not None and checkpoint.path.exists():
        shapes = [jax.eval_shape(start, *(x[g] for x in inputs), physics) for g in groups]
        outputs, position = _read_fast_checkpoint(checkpoint.path, checkpoint.identity, shapes)
    per_group = int(program.steps[-1])
    for index in range(len(outputs), len(groups)):
        group = groups[index]
        if position is not None:
            (carry, curves, next_phase), position = position, None
        else:
            carry, curves, next_phase = start(*(x[group] for x in inputs), physics), [], 0
        written = next_phase
        size = len(range(*group.indices(len(inputs[0]))))
        for lo, hi, train in _chunks(program, _chunk_phases(program, size), next_phase):
            carry, curve = advance(carry, jnp.arange(lo, hi), physics, train)
            curves.append(curve)
            # Wait for the chunk: dispatched asynchronously, every chunk would be queued at once and
            # a signal answered only when the whole run had finished.
            jax.block_until_ready(curve)
            if bar is not None:
                bar.n = index * per_group + int(program.steps[hi - 1])
                bar.refresh()
            save = None if checkpoint is None else functools.partial(_write_fast_checkpoint, checkpoint, outputs,
                                                                     (carry, curves, hi))
            if save is not None and hi - written >= checkpoint.every:
                written = hi
                save()
            if signals.requested() is not None:
                signals.check(save)
        outputs.append((carry[0], _joined(curves)))
    return outputs


def _joined(curves: list[Any]) -> Any:
    return jax.tree.map(lambda *parts: jnp.concatenate(parts, axis=1), *curves)


def _write_fast_checkpoint(checkpoint: _Checkpoint, finished: list[Any], position: tuple) -> Path:
    from robustdrl.checkpoint import prefixed, write_checkpoint
    from robustdrl.runs import flatten_pytree

    carry, curves, next_phase = position
    arrays = {**prefixed(flatten_pytree(carry), "carry"), **prefixed(flatten_pytree(_joined(curves)), "curve")}
    for i, output in enumerate(finished):
        arrays.update(prefixed(flatten_pytree(output), f"finished/{i}"))
    write_checkpoint(checkpoint.path, arrays, {"fast": checkpoint.identity, "finished_groups": len(finished),
                                               "next_phase": next_phase})
    return checkpoint.path


def _read_fast_checkpoint(path: Path, identity: dict[str, Any], carry_shapes: list[Any]) -> tuple[list[Any], tuple]:
    """The finished groups' outputs and the current group's (carry, curves, next phase), checked
    to belong to the run ``identity`` describes."""
    from robustdrl.checkpoint import CheckpointError, read_checkpoint, restore_pytree, subtree

    arrays, meta = read_checkpoint(path)
    expected = json.loads(json.dumps(identity))
    stored = meta.get("fast") or {}
    if stored != expected:
        differing = sorted(k for k in expected if stored.get(k) != expected[k])
        raise CheckpointError(f"checkpoint {path} is of another run ({', '.join(differing) or 'format'} differ); "
                              "delete it to train from step 0")
    try:
        done = int(meta["finished_groups"])
        finished = []
        for i in range(done):
            part = subtree(arrays, f"finished/{i}")
            curve = (jnp.asarray(part["1/0"]), jnp.asarray(part["1/1"]))
            finished.append((restore_pytree(subtree(part, "0"), carry_shapes[i][0], "agent states"), curve))
        carry = restore_pytree(subtree(arrays, "carry"), carry_shapes[done], "loop state")
        curve = (jnp.asarray(arrays["curve/0"]), jnp.asarray(arrays["curve/1"]))
        return finished, (carry, [curve], int(meta["next_phase"]))
    except (KeyError, IndexError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {path} is incomplete ({exc}); delete it to train from step 0") from None


def _episode_fn(env: NativeEnv, policy: Callable[[Any, jax.Array], jax.Array]):
    """(agent state, physics, reset key) -> (return, length) of one whole episode, as a scan."""
    def one_episode(state, phys, key):
        env_state, obs = env.reset(key, phys)

        def body(carry, _):
            env_state, obs, done, total, length = carry
            env_state, obs, reward, terminated, truncated = env.step(env_state, policy(state, obs), phys)
            total = total + jnp.where(done, 0.0, reward)
            length = length + jnp.where(done, 0, 1)
            return (env_state, obs, done | terminated | truncated, total, length), None

        init = (env_state, obs, jnp.bool_(False), jnp.float32(0.0), jnp.int32(0))
        (_, _, _, total, length), _ = jax.lax.scan(body, init, None, length=env.max_episode_steps)
        return total, length

    return one_episode


_POINTS_PROGRAMS: dict[tuple[str, str, str], Any] = {}


def _points_program(algo: str, env: NativeEnv, config: Any):
    """The jitted (state, stacked physics, keys) -> (points, episodes) program, compiled once per agent kind."""
    key = (algo, env.env_id, repr(config))
    if key not in _POINTS_PROGRAMS:
        per_key = jax.vmap(_episode_fn(env, _policy(algo, env, config)), in_axes=(None, None, 0))
        _POINTS_PROGRAMS[key] = jax.jit(jax.vmap(per_key, in_axes=(None, 0, None)))
    return _POINTS_PROGRAMS[key]


def evaluate_points(agent: Any, points: Sequence[dict[str, Any]], seeds: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Returns and lengths (points, seeds) of one agent, episode ``j`` reset from ``PRNGKey(seeds[j])``
    at every physics point (each point: user-facing parameters, the others nominal)."""
    env = make_native(agent.env_id)
    physics = jax.tree.map(lambda *xs: jnp.stack(xs), *[env.physics(**p) for p in points])
    keys = jnp.stack([jax.random.PRNGKey(int(s)) for s in seeds])
    returns, lengths = _points_program(agent.algo, env, agent.config)(agent.state, physics, keys)
    return np.asarray(returns, np.float64), np.asarray(lengths, np.int64)


def evaluate_many(result: SweepResult, param: str | None = None, values: Sequence[float] | None = None,
                  episodes: int = 20, seed: int = 0, env_params: dict[str, Any] | None = None):
    """Every agent × parameter value × episode in one program; the tidy table of the Gymnasium path.

    Episode ``i`` starts from ``reset(PRNGKey(seed + i))`` at every value and for every agent, so
    curves are compared on the same initial states.
    """
    import pandas as pd

    env = make_native(result.env_id)
    if param is None:
        values = [None]
        physics = jax.tree.map(lambda x: x[None], env.physics(**(env_params or {})))
    else:
        if values is None or len(values) == 0:
            raise InvalidInputError("evaluate_many needs a non-empty list of values")
        physics = env.physics_grid(param, list(values), **(env_params or {}))
    if not isinstance(episodes, int) or episodes < 1:
        raise InvalidInputError(f"episodes must be an integer >= 1, got {episodes!r}")
    policy = _policy(result.algo, env, result.config)
    reset_keys = jnp.stack([jax.random.PRNGKey(seed + i) for i in range(episodes)])
    per_key = jax.vmap(_episode_fn(env, policy), in_axes=(None, None, 0))
    per_value = jax.vmap(per_key, in_axes=(None, 0, None))
    per_agent = jax.jit(jax.vmap(per_value, in_axes=(0, None, None)))
    risk = getattr(result.config, "risk", DEFAULT_RISK)
    returns, lengths = per_agent(result.states, physics, reset_keys)
    returns, lengths = np.asarray(returns), np.asarray(lengths)  # (agents, values, episodes)
    rows = []
    for a, spec in enumerate(result.agents):
        for v, value in enumerate(values):
            for e in range(episodes):
                rows.append({
                    "env": result.env_id, "algo": result.algo, "alpha": spec["alpha"], "penalize": spec["penalize"],
                    "seed": spec["seed"], "param": param if param is not None else "nominal",
                    "value": float(value) if value is not None else float("nan"),
                    "episode": e, "return": float(returns[a, v, e]), "length": int(lengths[a, v, e]),
                    "risk": risk,
                })
    return pd.DataFrame(rows)


__all__ = ["AUTO_FAST_ALGOS", "FAST_ALGOS", "SweepResult", "agent_grid", "evaluate_many", "evaluate_points", "train_many"]
