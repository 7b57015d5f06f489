"""The fast path: whole training runs as one XLA program on JAX-native envs, vmapped over agents.

``train_many`` compiles env steps, replay, ε-greedy exploration and every training phase of a run
into a single jitted function and vmaps it over seeds × α × penalize modes, so a sweep costs one
compilation and runs as batched matmuls. ``evaluate_many`` runs agents × parameter values ×
episodes in one program and returns the same tidy table as the Gymnasium evaluation.

Both paths run the same agent code: the loop below calls :func:`robustdrl.agents.qrdqn.act` and
:func:`robustdrl.agents.qrdqn.train_phase`, exactly the functions the Gymnasium host loop calls.
The schedule is the host loop's too: ``train_freq`` env steps, then (once past ``learning_starts``)
``gradient_steps`` updates, with the pending target updates of the window applied first.
Transitions collected after the last training phase cannot influence the agent, so a run of T
steps collects ``(T // train_freq) * train_freq`` of them.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from robustdrl.agents import qrdqn
from robustdrl.configs import check_alpha, check_penalize
from robustdrl.envs.native import NativeEnv, make_native
from robustdrl.errors import InvalidInputError
from robustdrl.replay import Transition, replay_add, replay_init

FAST_ALGOS = ("qrdqn",)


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
    curve_steps: np.ndarray  # (n_phases,) env step at the end of each phase
    curve_returns: np.ndarray  # (n_agents, n_phases) mean return of episodes ending in the phase (NaN if none)
    curve_episodes: np.ndarray  # (n_agents, n_phases) episodes ending in the phase

    def state(self, index: int) -> Any:
        return jax.tree.map(lambda x: x[index], self.states)

    def to_agent(self, index: int):
        """Agent ``index`` as a :class:`robustdrl.agents.qrdqn.QRDQN`, ready to save or evaluate."""
        from robustdrl.agents.qrdqn import QRDQN

        spec = self.agents[index]
        agent = QRDQN(self.env_id, alpha=spec["alpha"], penalize=spec["penalize"], seed=spec["seed"], config=self.config)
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


def _qrdqn_run(env: NativeEnv, config: qrdqn.QRDQNConfig, total_timesteps: int):
    """A pure function (key, α_train, α_test, physics) -> (final state, curve) for one agent."""
    n_actions = env.n_actions
    freq = config.train_freq
    n_updates = config.updates_per_phase
    n_phases = total_timesteps // freq
    if n_phases < 1:
        raise InvalidInputError(f"total_timesteps {total_timesteps} is less than one train_freq ({freq})")
    # Phase p (1-based) ends at env step p·freq; it trains iff p·freq > learning_starts.
    warm_phases = min(config.learning_starts // freq, n_phases)
    capacity = min(config.buffer_size, n_phases * freq)
    interval = config.target_update_interval

    def run(key, alpha_train, alpha_test, physics):
        init_key, env_key, loop_key = jax.random.split(key, 3)
        state = qrdqn.init(init_key, (env.obs_dim,), n_actions, config)
        state = state.replace(risk=qrdqn.RiskParams(alpha_train=alpha_train, alpha_test=alpha_test))
        buffer = replay_init(capacity, (env.obs_dim,), (), jnp.int32)
        env_state, obs = env.reset(env_key, physics)

        def env_step(carry, _):
            state, env_state, obs, episode_return, key, step = carry
            key, act_key, reset_key = jax.random.split(key, 3)
            epsilon = jnp.where(step < config.learning_starts, 1.0,
                                qrdqn.epsilon_schedule(step, total_timesteps, config))
            action = qrdqn.act(state, obs[None], act_key, explore=True, epsilon=epsilon,
                               config=config, n_actions=n_actions)[0]
            next_state, next_obs, reward, terminated, truncated = env.step(env_state, action, physics)
            done = terminated | truncated
            transition = Transition(obs, action, reward, next_obs, terminated, truncated)
            reset_state, reset_obs = env.reset(reset_key, physics)
            env_state = jax.tree.map(lambda r, n: jnp.where(done, r, n), reset_state, next_state)
            finished_return = episode_return + reward
            carry = (state, env_state, jnp.where(done, reset_obs, next_obs),
                     jnp.where(done, 0.0, finished_return), key, step + 1)
            return carry, (transition, done, finished_return)

        def phase(carry, phase_index, train: bool):
            state, buffer, env_state, obs, episode_return, key = carry
            start = phase_index * freq
            (state, env_state, obs, episode_return, key, _), (transitions, done, returns) = jax.lax.scan(
                env_step, (state, env_state, obs, episode_return, key, start), None, length=freq)
            buffer = replay_add(buffer, transitions)
            if train:
                n_target = (start + freq) // interval - start // interval
                state, _ = qrdqn.train_phase(state, buffer, n_target.astype(jnp.int32), n_updates=n_updates,
                                             config=config, n_actions=n_actions)
            episodes = done.sum()
            mean_return = jnp.where(episodes > 0, (returns * done).sum() / jnp.maximum(episodes, 1), jnp.nan)
            return (state, buffer, env_state, obs, episode_return, key), (mean_return, episodes)

        carry = (state, buffer, env_state, obs, jnp.float32(0.0), loop_key)
        carry, warm_curve = jax.lax.scan(lambda c, i: phase(c, i, False), carry, jnp.arange(warm_phases))
        carry, train_curve = jax.lax.scan(lambda c, i: phase(c, i, True), carry, jnp.arange(warm_phases, n_phases))
        curve = jax.tree.map(lambda a, b: jnp.concatenate([a, b]), warm_curve, train_curve)
        return carry[0], curve

    steps = (np.arange(n_phases) + 1) * freq
    return run, steps


def agent_grid(seeds: Sequence[int], alphas: Sequence[float], penalize: str | Sequence[str]) -> list[dict[str, Any]]:
    modes = [penalize] if isinstance(penalize, str) else list(penalize)
    if not seeds or not alphas or not modes:
        raise InvalidInputError("seeds, alphas and penalize modes must be non-empty")
    return [{"seed": int(s), "alpha": check_alpha(a), "penalize": check_penalize(m)}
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
    **overrides: Any,
) -> SweepResult:
    """Train every (seed, α, penalize) combination in one jitted, vmapped program.

    Args:
      algo: ``"qrdqn"`` (the fast path's algorithms are listed in :data:`FAST_ALGOS`).
      env_id: a JAX-native env (``CartPole-v1``, ``Acrobot-v1``; see :mod:`robustdrl.envs.native`).
      config: a named config or config instance, as for the agent classes.
      seeds, alphas, penalize: the grid; agents are ordered penalize-major, then α, then seed.
      agents: an explicit list of {"seed", "alpha", "penalize"} instead of the grid.
      total_timesteps: env steps per agent.
      env_params: training physics (nominal by default).
    """
    if algo not in FAST_ALGOS:
        raise InvalidInputError(f"the fast path supports algo {', '.join(FAST_ALGOS)}; got {algo!r}")
    if not isinstance(total_timesteps, int) or total_timesteps <= 0:
        raise InvalidInputError(f"total_timesteps must be an integer > 0, got {total_timesteps!r}")
    env = make_native(env_id)
    if not env.discrete:
        raise InvalidInputError(f"QR-DQN needs a discrete action space; {env_id} has continuous actions")
    from robustdrl.agents.qrdqn import QRDQN
    from robustdrl.configs import replace_config, resolve_named_config

    config_name, base = resolve_named_config(config, qrdqn.CONFIGS, qrdqn.QRDQNConfig, QRDQN.default_config_name(env_id))
    config = replace_config(base, overrides) if overrides else base
    agents = agents if agents is not None else agent_grid(seeds, alphas, penalize)
    physics = env.physics(**(env_params or {}))
    run, steps = _qrdqn_run(env, config, total_timesteps)
    keys = jnp.stack([jax.random.PRNGKey(a["seed"]) for a in agents])
    risk = [qrdqn.risk_params(a["alpha"], a["penalize"]) for a in agents]
    alpha_train = jnp.stack([r.alpha_train for r in risk])
    alpha_test = jnp.stack([r.alpha_test for r in risk])
    program = jax.jit(jax.vmap(run, in_axes=(0, 0, 0, None)))
    states, (returns, episodes) = program(keys, alpha_train, alpha_test, physics)
    states = jax.block_until_ready(states)
    return SweepResult(algo, env_id, config, config_name, total_timesteps, agents, states, steps,
                       np.asarray(returns, np.float64), np.asarray(episodes))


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
    config, n_actions = result.config, env.n_actions
    net = qrdqn.make_network(config, n_actions)
    reset_keys = jnp.stack([jax.random.PRNGKey(seed + i) for i in range(episodes)])

    def one_episode(params, alpha_test, phys, key):
        env_state, obs = env.reset(key, phys)

        def body(carry, _):
            env_state, obs, done, total, length = carry
            action = qrdqn.greedy_action(net.apply(params, obs[None]), alpha_test)[0]
            env_state, obs, reward, terminated, truncated = env.step(env_state, action, phys)
            total = total + jnp.where(done, 0.0, reward)
            length = length + jnp.where(done, 0, 1)
            return (env_state, obs, done | terminated | truncated, total, length), None

        init = (env_state, obs, jnp.bool_(False), jnp.float32(0.0), jnp.int32(0))
        (_, _, _, total, length), _ = jax.lax.scan(body, init, None, length=env.max_episode_steps)
        return total, length

    per_key = jax.vmap(one_episode, in_axes=(None, None, None, 0))
    per_value = jax.vmap(per_key, in_axes=(None, None, 0, None))
    per_agent = jax.jit(jax.vmap(per_value, in_axes=(0, 0, None, None)))
    returns, lengths = per_agent(result.states.params, result.states.risk.alpha_test, physics, reset_keys)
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
                })
    return pd.DataFrame(rows)


__all__ = ["FAST_ALGOS", "SweepResult", "agent_grid", "evaluate_many", "train_many"]
