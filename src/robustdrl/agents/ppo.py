"""PPO, the paper's baseline for the discrete comparisons (CartPole-v1, Acrobot-v1).

Proximal Policy Optimization (Schulman et al. 2017, arXiv:1707.06347), in the form of
Stable-Baselines3's implementation, which the paper's baselines used (paper §5, appendix D).
Equation numbers below are the PPO paper's.

- Probability ratio r_t(θ) = π_θ(a_t|s_t) / π_θold(a_t|s_t), computed as exp(log π_θ − log π_θold).
- Clipped surrogate (eq. 7):  L^CLIP(θ) = Ê_t[ min( r_t(θ) Â_t, clip(r_t(θ), 1 − ε, 1 + ε) Â_t ) ].
- Combined objective (eq. 9): L^{CLIP+VF+S}(θ) = Ê_t[ L^CLIP_t(θ) − c_1 L^VF_t(θ) + c_2 S[π_θ(·|s_t)] ],
  with L^VF_t = (V_θ(s_t) − V_t^targ)² and S the policy entropy. We *minimise* its negative:
  ``loss = −L^CLIP + vf_coef · mean((V − V^targ)²) − ent_coef · mean(S)``. The actor and the critic
  are separate networks (SB3's default), but one optimiser steps both, so the loss is one sum.
- Generalised advantage estimation (eq. 11–12, Schulman et al. 2016):
  δ_t = r_t + γ V(s_{t+1}) − V(s_t),   Â_t = δ_t + (γλ) Â_{t+1},  value targets V_t^targ = Â_t + V(s_t).
  Episode ends: at a *termination* s_{t+1} is terminal, V(s_{t+1}) = 0; at a *time-limit
  truncation* the episode was cut, not ended, so δ_t bootstraps with V(final_obs). In both cases the
  trace Â_{t+1} of the next episode is not carried back.
- Advantages are normalised per minibatch (zero mean, unit std), as in SB3 and the PPO reference code.
- Algorithm 1: N actors (``n_envs``) collect T (``n_steps``) steps each; K (``n_epochs``) epochs of
  minibatch Adam on the N·T samples. The whole update — advantages, every epoch and every minibatch —
  is one jitted function (``lax.scan`` over epochs, inside it over minibatches).

Details that follow SB3 (and the PPO reference implementation): orthogonal initialisation (hidden
layers gain √2, policy head 0.01, value head 1, biases 0); Adam ε = 1e-5; global gradient-norm
clipping at 0.5; linear schedules of the learning rate and ε computed once per rollout from the
fraction of training left. Discrete actions use a Categorical over logits; continuous actions a
diagonal Gaussian with a state-independent log std, sampled unclipped and clipped to the action box
only when sent to the env (so log-probabilities stay those of the sampled actions).

PPO has no distributional critic: ``alpha``, ``penalize``, ``risk`` and ``risk_param`` are refused
unless left at their defaults (:class:`robustdrl.agents.base.DistributionalAgent`).

The functional core is ``init``, ``act``, ``gae``, ``clipped_surrogate``, ``ppo_loss`` and
``update``; :class:`PPO` is the SB3-shaped face, whose host loop of rollouts in a vectorized
Gymnasium env is :class:`robustdrl.agents.on_policy.OnPolicyAgent`; the running statistics are
:mod:`robustdrl.normalization`'s, the network :class:`robustdrl.networks.ActorCritic`.
"""

from __future__ import annotations

import functools
import numbers
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax import Array

from robustdrl.agents.actor_critic import partial_kw
from robustdrl.agents.base import CompiledFunctions, compiled_first
from robustdrl.agents.on_policy import OnPolicyAgent, OnPolicyLoop, Rollout
from robustdrl.agents.program import OnPolicyPieces, RunProgram, on_policy_program
from robustdrl.errors import InvalidInputError
from robustdrl.networks import ACTIVATIONS, ActorCritic, entropy, log_prob, mode, sample
from robustdrl.normalization import RunningStats, normalize, running_stats_init
from robustdrl.validation import check_fields, choice, require

SCHEDULES = ("constant", "linear")


@dataclass(frozen=True)
class PPOConfig:
    """Hyperparameters of PPO.

    The named configs take every value the paper's tables give (appendix D, PPO columns) and complete
    them with RL Zoo's tuned PPO settings (``hyperparams/ppo.yml``) where the tables are silent.

    ``ppo-cartpole`` — from the paper: learning rate 3e-4, γ = 0.99, minibatch 256, GAE λ = 0.8,
    entropy coefficient 0, 256:256 ReLU for the policy and the critic. From RL Zoo (CartPole-v1):
    8 envs × 32 steps (so a rollout of 256 samples is exactly one minibatch), 20 epochs, linear
    decay of the learning rate and of ε = 0.2 to 0 (``lin_0.001``, ``lin_0.2``). Conflicts: RL Zoo
    uses lr ``lin_0.001`` and γ = 0.98; we keep the paper's 3e-4 and 0.99 and take only the linear
    *schedule* from RL Zoo (the table states one number, the value at the start).

    ``ppo-acrobot`` — from the paper: learning rate 3e-4, γ = 0.99, minibatch 64, GAE λ = 0.95
    (RL Zoo: 0.94), entropy 0, 256:256 ReLU. From RL Zoo (Acrobot-v1): 16 envs × 256 steps, 4 epochs,
    ``normalize: true`` — running normalisation of observations *and* rewards (SB3's VecNormalize:
    clip 10, ε = 1e-8, reward scaled by the std of the discounted return). The running statistics are
    part of the state pytree, so ``save``/``load`` restore them. ε = 0.2 constant, lr constant
    (SB3's defaults, which RL Zoo does not override for Acrobot).

    Both: SB3's defaults for what neither source sets — value coefficient 0.5, max gradient norm 0.5,
    Adam ε = 1e-5, per-minibatch advantage normalisation, orthogonal initialisation, no value
    clipping, no KL early stopping. The tables' "gradient steps per iteration 1" has no meaning for
    PPO (the schedule is epochs × minibatches) and is not used.
    """

    learning_rate: float = 3e-4
    lr_schedule: str = choice("linear", SCHEDULES)
    n_envs: int = 8
    n_steps: int = 32
    batch_size: int = 256
    n_epochs: int = 20
    gamma: float = 0.99
    gae_lambda: float = 0.8
    clip_range: float = 0.2
    clip_schedule: str = choice("linear", SCHEDULES)
    normalize_advantage: bool = True
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float | None = 0.5
    adam_eps: float = 1e-5
    hidden: tuple[int, ...] = (256, 256)
    activation: str = choice("relu", ACTIVATIONS)
    ortho_init: bool = True
    log_std_init: float = 0.0
    normalize_obs: bool = False
    normalize_reward: bool = False
    clip_obs: float = 10.0
    clip_reward: float = 10.0

    def __post_init__(self) -> None:
        check_fields(self)
        require(self.learning_rate > 0, f"learning_rate must be > 0, got {self.learning_rate!r}")
        for name in ("n_envs", "n_steps", "batch_size", "n_epochs"):
            value = getattr(self, name)
            require(value >= 1, f"{name} must be an integer >= 1, got {value!r}")
        rollout = self.n_envs * self.n_steps
        require(rollout % self.batch_size == 0,
                f"batch_size ({self.batch_size}) must divide the rollout size n_envs * n_steps = {rollout}")
        require(0.0 <= self.gamma <= 1.0, f"gamma must be in [0, 1], got {self.gamma!r}")
        require(0.0 <= self.gae_lambda <= 1.0, f"gae_lambda must be in [0, 1], got {self.gae_lambda!r}")
        require(self.clip_range > 0, f"clip_range must be > 0, got {self.clip_range!r}")
        require(self.ent_coef >= 0, f"ent_coef must be >= 0, got {self.ent_coef!r}")
        require(self.vf_coef >= 0, f"vf_coef must be >= 0, got {self.vf_coef!r}")
        require(self.max_grad_norm is None or self.max_grad_norm > 0,
                f"max_grad_norm must be > 0 or null, got {self.max_grad_norm!r}")
        require(self.adam_eps > 0, f"adam_eps must be > 0, got {self.adam_eps!r}")
        require(len(self.hidden) >= 1 and all(h >= 1 for h in self.hidden),
                f"hidden must be a non-empty list of positive integer widths, got {self.hidden!r}")
        require(self.clip_obs > 0, f"clip_obs must be > 0, got {self.clip_obs!r}")
        require(self.clip_reward > 0, f"clip_reward must be > 0, got {self.clip_reward!r}")

    @property
    def rollout_size(self) -> int:
        return self.n_envs * self.n_steps

    @property
    def n_minibatches(self) -> int:
        return self.rollout_size // self.batch_size


CONFIGS: dict[str, PPOConfig] = {
    # Paper appendix D, PPO column of "best hyperparameters for CartPole-v1" + RL Zoo (see docstring).
    "ppo-cartpole": PPOConfig(),
    # ppo-cartpole on 64 x 64 hidden layers (RL Zoo's CartPole network, SB3's default) instead of
    # 256 x 256, for the quick study (``reproduce cartpole --quick``).
    "ppo-cartpole-small": PPOConfig(hidden=(64, 64)),
    # Paper appendix D, PPO column of "best hyperparameters for Acrobot-v1" + RL Zoo (see docstring).
    "ppo-acrobot": PPOConfig(
        lr_schedule="constant",
        n_envs=16,
        n_steps=256,
        batch_size=64,
        n_epochs=4,
        gae_lambda=0.95,
        clip_schedule="constant",
        normalize_obs=True,
        normalize_reward=True,
    ),
}


# ----------------------------------------------------------------------------------------------
# Functional core
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class PPOState:
    params: Any
    opt_state: Any
    obs_stats: RunningStats  # used only with ``normalize_obs``
    return_stats: RunningStats  # used only with ``normalize_reward`` (scalar statistics)
    key: Array
    n_updates: Array


def make_network(config: PPOConfig, action_dim: int, continuous: bool) -> ActorCritic:
    return ActorCritic(action_dim, continuous, tuple(config.hidden), config.activation, config.ortho_init,
                       config.log_std_init)


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Gradient clipping and Adam's moment scaling; the (scheduled) learning rate is applied by
    :func:`update`, so it can change between rollouts without living in the optimiser state."""
    adam = optax.scale_by_adam(eps=config.adam_eps)
    if config.max_grad_norm is None:
        return adam
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), adam)


def init(key: Array, obs_shape: tuple[int, ...], action_dim: int, continuous: bool, config: PPOConfig) -> PPOState:
    """Fresh agent state: orthogonally initialised networks, zero Adam moments, prior statistics."""
    init_key, state_key = jax.random.split(key)
    params = make_network(config, action_dim, continuous).init(init_key, jnp.zeros((1, *obs_shape), jnp.float32))
    return PPOState(
        params=params,
        opt_state=make_optimizer(config).init(params),
        obs_stats=running_stats_init(obs_shape),
        return_stats=running_stats_init(()),
        key=state_key,
        n_updates=jnp.int32(0),
    )


def act(state: PPOState, obs: Array, key: Array, *, explore: bool, config: PPOConfig, action_dim: int,
        continuous: bool) -> tuple[Array, Array]:
    """Actions and their log-probabilities for a batch of *raw* observations.

    ``explore=True`` samples from π_θ (the behaviour policy); ``explore=False`` is the deterministic
    evaluation policy: the most probable action (discrete) or the Gaussian mean (continuous). Actions
    are not clipped here; clip continuous actions to the box before stepping the env.
    """
    if config.normalize_obs:
        obs = normalize(state.obs_stats, obs, config.clip_obs)
    net = make_network(config, action_dim, continuous)
    dist = net.apply(state.params, obs, method=ActorCritic.policy)
    action = sample(key, dist, continuous) if explore else mode(dist, continuous)
    return action, log_prob(dist, action, continuous)


def behaviour_action(params: Any, obs: Array, key: Array, *, config: PPOConfig, action_dim: int,
                     continuous: bool) -> tuple[Array, Array]:
    """The behaviour policy on already normalised observations: actions sampled from π_θ and their
    log-probabilities (both loops)."""
    dist = make_network(config, action_dim, continuous).apply(params, obs, method=ActorCritic.policy)
    action = sample(key, dist, continuous)
    return action, log_prob(dist, action, continuous)


def gae(rewards: Array, values: Array, next_values: Array, terminated: Array, truncated: Array,
        gamma: float, gae_lambda: float) -> tuple[Array, Array]:
    """Generalised advantage estimates and value targets (PPO eq. 11–12), time-major (T, ...).

    ``next_values[t]`` = V(s_{t+1}) of the true successor of s_t (V(final_obs) where the episode was
    truncated at t). δ_t = r_t + γ (1 − terminated_t) V(s_{t+1}) − V(s_t): a terminal state has value
    0, a truncated one is bootstrapped. Â_t = δ_t + γλ (1 − done_t) Â_{t+1} with done = terminated or
    truncated: the trace stops at every episode end. After the last step Â_T = 0 (the rollout
    boundary is bootstrapped through ``next_values[T − 1]``, not cut). Returns (Â, Â + V).
    """
    terminated = terminated.astype(values.dtype)
    done = jnp.maximum(terminated, truncated.astype(values.dtype))
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values

    def backward(next_advantage, xs):
        delta, done_t = xs
        advantage = delta + gamma * gae_lambda * (1.0 - done_t) * next_advantage
        return advantage, advantage

    _, advantages = jax.lax.scan(backward, jnp.zeros_like(values[0]), (deltas, done), reverse=True)
    return advantages, advantages + values


def clipped_surrogate(log_ratio: Array, advantages: Array, clip_range: Array | float) -> Array:
    """L^CLIP (PPO eq. 7): mean over samples of min(r Â, clip(r, 1 − ε, 1 + ε) Â), r = exp(log_ratio).

    Its gradient with respect to the new log-probability is r Â where the unclipped term is the
    minimum and 0 where the clipped term is (r outside [1 − ε, 1 + ε] on the side that Â favours).
    """
    ratio = jnp.exp(log_ratio)
    unclipped = ratio * advantages
    clipped = jnp.clip(ratio, 1.0 - clip_range, 1.0 + clip_range) * advantages
    return jnp.minimum(unclipped, clipped).mean()


class Minibatch(struct.PyTreeNode):
    obs: Array
    actions: Array
    old_log_probs: Array
    advantages: Array
    returns: Array


def ppo_loss(params: Any, batch: Minibatch, clip_range: Array | float, *, config: PPOConfig, action_dim: int,
             continuous: bool) -> tuple[Array, dict[str, Array]]:
    """The negated combined objective of PPO eq. 9 on one minibatch, and diagnostics.

    loss = −L^CLIP + c_1 · mean((V_θ(s) − V^targ)²) − c_2 · mean(S[π_θ(·|s)]), with the advantages
    normalised over the minibatch first when ``normalize_advantage`` (std with Bessel's correction,
    + 1e-8, as SB3 does with torch's ``std``).
    """
    net = make_network(config, action_dim, continuous)
    dist, values = net.apply(params, batch.obs)
    new_log_probs = log_prob(dist, batch.actions, continuous)
    advantages = batch.advantages
    if config.normalize_advantage and advantages.shape[0] > 1:
        advantages = (advantages - advantages.mean()) / (advantages.std(ddof=1) + 1e-8)
    log_ratio = new_log_probs - batch.old_log_probs
    policy_objective = clipped_surrogate(log_ratio, advantages, clip_range)
    value_loss = ((batch.returns - values) ** 2).mean()
    entropy_mean = entropy(dist, continuous).mean()
    loss = -policy_objective + config.vf_coef * value_loss - config.ent_coef * entropy_mean
    ratio = jnp.exp(log_ratio)
    diagnostics = {
        "loss": loss,
        "policy_loss": -policy_objective,
        "value_loss": value_loss,
        "entropy": entropy_mean,
        "approx_kl": ((ratio - 1.0) - log_ratio).mean(),  # the low-variance k3 estimator, as SB3
        "clip_fraction": (jnp.abs(ratio - 1.0) > clip_range).astype(jnp.float32).mean(),
    }
    return loss, diagnostics


def update(state: PPOState, rollout: Rollout, learning_rate: Array | float, clip_range: Array | float, *,
           config: PPOConfig, action_dim: int, continuous: bool) -> tuple[PPOState, dict[str, Array]]:
    """The whole PPO update on one rollout (Algorithm 1's inner loop), meant to be jitted as a unit.

    Values of every observation and of every true successor come from one batched critic pass with
    the pre-update parameters; then GAE; then ``n_epochs`` passes over a fresh random permutation of
    the N·T samples in ``batch_size`` minibatches, each one Adam step on :func:`ppo_loss`. Returns the
    new state and the diagnostics averaged over all minibatch steps.
    """
    net = make_network(config, action_dim, continuous)
    values = net.apply(state.params, rollout.obs, method=ActorCritic.value)
    next_values = net.apply(state.params, rollout.next_obs, method=ActorCritic.value)
    advantages, returns = gae(rollout.rewards, values, next_values, rollout.terminated, rollout.truncated,
                              config.gamma, config.gae_lambda)
    n = config.rollout_size
    flat = Minibatch(
        obs=rollout.obs.reshape(n, *rollout.obs.shape[2:]),
        actions=rollout.actions.reshape(n, *rollout.actions.shape[2:]),
        old_log_probs=rollout.log_probs.reshape(n),
        advantages=advantages.reshape(n),
        returns=returns.reshape(n),
    )
    optimizer = make_optimizer(config)
    grad_fn = jax.grad(ppo_loss, has_aux=True)

    def minibatch_step(carry, batch):
        params, opt_state = carry
        grads, diagnostics = grad_fn(params, batch, clip_range, config=config, action_dim=action_dim,
                                     continuous=continuous)
        updates, opt_state = optimizer.update(grads, opt_state, params)
        params = optax.apply_updates(params, jax.tree.map(lambda u: -learning_rate * u, updates))
        return (params, opt_state), diagnostics

    def epoch(carry, key):
        order = jax.random.permutation(key, n)
        batches = jax.tree.map(
            lambda x: x[order].reshape(config.n_minibatches, config.batch_size, *x.shape[1:]), flat)
        return jax.lax.scan(minibatch_step, carry, batches)

    key, epoch_key = jax.random.split(state.key)
    (params, opt_state), diagnostics = jax.lax.scan(
        epoch, (state.params, state.opt_state), jax.random.split(epoch_key, config.n_epochs))
    metrics = jax.tree.map(jnp.mean, diagnostics)
    # Fraction of the returns' variance the pre-update critic explains (SB3's explained_variance).
    metrics["explained_variance"] = 1.0 - jnp.var(returns - values) / (jnp.var(returns) + 1e-12)
    state = state.replace(params=params, opt_state=opt_state, key=key,
                          n_updates=state.n_updates + config.n_epochs * config.n_minibatches)
    return state, metrics


def _maximum(x: Any, floor: float) -> Any:
    return max(x, floor) if isinstance(x, numbers.Real) else jnp.maximum(x, floor)


def schedule(initial: float, kind: str, progress_remaining: float | Array) -> float | Array:
    """SB3's schedules: ``constant``, or ``linear`` from ``initial`` (progress 1) to 0 (progress 0).
    A Python progress gives a Python float (the host loop), a traced one a traced value."""
    return initial if kind == "constant" else initial * _maximum(progress_remaining, 0.0)


def schedules(config: PPOConfig, progress_remaining: float | Array) -> tuple[Any, Any]:
    """The learning rate and the clip range ε (floored at 1e-8) of the update at ``progress_remaining``."""
    lr = schedule(config.learning_rate, config.lr_schedule, progress_remaining)
    clip = _maximum(schedule(config.clip_range, config.clip_schedule, progress_remaining), 1e-8)
    return lr, clip


@functools.lru_cache(maxsize=16)
def compiled_functions(config: PPOConfig, action_dim: int, continuous: bool) -> CompiledFunctions:
    """The jitted host-side calls for one (config, action space): the behaviour policy's sampler,
    the deterministic policy and the whole-rollout update. Cached, so agents that share a config
    (seeds of a sweep, agents loaded for evaluation) share the compiled code."""
    net = make_network(config, action_dim, continuous)

    def behaviour(params, obs, key):
        key, sample_key = jax.random.split(key)
        return key, *behaviour_action(params, obs, sample_key, config=config, action_dim=action_dim,
                                      continuous=continuous)

    def deterministic(params, obs_stats, obs):
        if config.normalize_obs:
            obs = normalize(obs_stats, obs, config.clip_obs)
        return mode(net.apply(params, obs, method=ActorCritic.policy), continuous)

    def whole_update(state, rollout, lr, clip):
        return update(state, rollout, lr, clip, config=config, action_dim=action_dim, continuous=continuous)

    # Host-side policy calls take only what they need (params, not the optimiser moments): a small
    # pytree keeps the per-step dispatch cost down.
    return CompiledFunctions(policy=jax.jit(deterministic), behaviour=jax.jit(behaviour),
                             train=jax.jit(whole_update, donate_argnums=0))


# ----------------------------------------------------------------------------------------------
# The run on a JAX-native env (the fast path drives it)
# ----------------------------------------------------------------------------------------------


def native_program(env: Any, config: PPOConfig, total_timesteps: int, episode_physics: Any) -> RunProgram:
    """PPO's host loop on ``n_envs`` copies of JAX-native env ``env``: the rollout loop
    :func:`~robustdrl.agents.program.on_policy_program` over PPO's step functions; α unused."""
    continuous = not env.discrete
    action_dim = env.action_dim if continuous else env.n_actions
    kw = dict(config=config, action_dim=action_dim, continuous=continuous)

    def train(state, rollout, progress):
        lr, clip = schedules(config, progress)
        return update(state, rollout, jnp.float32(lr), jnp.float32(clip), **kw)

    pieces = OnPolicyPieces(
        init=lambda key: init(key, (env.obs_dim,), action_dim, continuous, config),
        behaviour=partial_kw(behaviour_action, **kw), train=train,
        to_env=(lambda a: jnp.clip(a, env.action_low, env.action_high)) if continuous else (lambda a: a),
        action_shape=(action_dim,) if continuous else (), action_dtype=jnp.float32 if continuous else jnp.int32,
        n_envs=config.n_envs, n_steps=config.n_steps, normalization=config)
    return on_policy_program(env, pieces, total_timesteps, episode_physics)


def native_policy(env: Any, config: PPOConfig):
    """(state, one observation) -> the deterministic action (mode or mean), clipped to the box."""
    continuous = not env.discrete
    action_dim = env.action_dim if continuous else env.n_actions

    def proximal(state, obs):
        action = act(state, obs[None], jax.random.PRNGKey(0), explore=False, config=config,
                     action_dim=action_dim, continuous=continuous)[0][0]
        return jnp.clip(action, env.action_low, env.action_high) if continuous else action

    return proximal


# ----------------------------------------------------------------------------------------------
# User API
# ----------------------------------------------------------------------------------------------


class PPO(OnPolicyAgent):
    """PPO in Stable-Baselines3's shape, trained on ``n_envs`` copies of the env.

    >>> model = PPO("CartPole-v1", seed=0, config="ppo-cartpole")
    >>> model.learn(100_000)
    >>> action, _ = model.predict(obs, deterministic=True)

    Args:
      env: a Gymnasium env id (the training envs are built from it with
        :func:`robustdrl.envs.make_env` and ``env_params``) with a ``Discrete`` or ``Box`` action
        space. An env instance is accepted for prediction; training needs its registered id.
      alpha: refused unless 0 (PPO has no return distribution).
      penalize: refused unless ``both`` or ``none``.
      seed: seeds the initialisation, action sampling, minibatch order and env resets
        (env i of the vector env is reset with ``seed + i``).
      config: a name in :data:`CONFIGS`, a :class:`PPOConfig`, or None for the config named after the
        env family (``ppo-acrobot`` for Acrobot, otherwise ``ppo-cartpole``).
      **overrides: any :class:`PPOConfig` field, e.g. ``n_epochs=10``.

    ``learn`` collects whole rollouts of ``n_envs × n_steps`` steps while fewer than
    ``total_timesteps`` have been collected (SB3's rule, so the last rollout may overshoot). The
    metrics rows' ``exploration`` column holds the policy entropy of the latest update.
    """

    algo = "ppo"
    native_program = staticmethod(native_program)
    native_policy = staticmethod(native_policy)
    display_name = "PPO"
    policy_fields = ("params", "obs_stats")
    config_class = PPOConfig
    named_configs = CONFIGS

    @staticmethod
    def default_config_name(env_id: str | None) -> str:
        return "ppo-acrobot" if env_id and env_id.lower().startswith("acrobot") else "ppo-cartpole"

    @classmethod
    def check_spaces(cls, observation_space: gym.Space, action_space: gym.Space, env_id: str | None = None) -> None:
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 1:
            raise InvalidInputError(f"PPO needs a flat Box observation space, got {observation_space}")
        if isinstance(action_space, gym.spaces.Box):
            if len(action_space.shape) != 1:
                raise InvalidInputError(f"PPO needs a flat Box action space, got {action_space}")
        elif not isinstance(action_space, gym.spaces.Discrete):
            raise InvalidInputError(f"PPO needs a Discrete or Box action space, got {action_space}")

    def _build(self) -> None:
        config = self.config
        self.continuous = isinstance(self.action_space, gym.spaces.Box)
        self.action_dim = int(self.action_space.shape[0]) if self.continuous else int(self.action_space.n)
        if self.continuous:
            self._action_low = np.asarray(self.action_space.low, np.float32)
            self._action_high = np.asarray(self.action_space.high, np.float32)
        functions = compiled_functions(config, self.action_dim, self.continuous)
        self._behaviour, self._deterministic, self._update = functions.behaviour, functions.policy, functions.train

    def _init_state(self, key: Array) -> PPOState:
        return init(key, self.obs_shape, self.action_dim, self.continuous, self.config)

    def _env_actions(self, actions: np.ndarray) -> np.ndarray:
        if self.continuous:
            return np.clip(actions, self._action_low, self._action_high)
        return actions

    def _policy_action(self, obs: np.ndarray) -> np.ndarray:
        actions = np.asarray(self._deterministic(self.state.params, self.state.obs_stats, obs))
        return self._env_actions(actions)

    def logged_exploration(self, step: int, total_timesteps: int, last_metrics: dict[str, float]) -> float:
        return last_metrics.get("entropy", float("nan"))  # the policy's entropy at the latest update

    def _update_on(self, loop: OnPolicyLoop, rollout: Rollout, writer: Any) -> None:
        """One PPO update on the rollout, at the schedules' values for the steps collected so far."""
        config = self.config
        lr, clip = schedules(config, 1.0 - (self.num_timesteps - loop.start_step) / loop.total_timesteps)
        stats = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32), (loop.obs_stats, loop.return_stats))
        self.last_rollout = rollout  # numpy buffers, overwritten by the next rollout; for inspection
        state = self.state.replace(obs_stats=stats[0], return_stats=stats[1])
        args = (state, rollout, jnp.float32(lr), jnp.float32(clip))
        compiled_first(self, self._update, *args)
        self.state, metrics = self._update(*args)
        loop.last_metrics = {k: float(v) for k, v in jax.device_get(metrics).items()}
        if writer is not None:
            for k, v in loop.last_metrics.items():
                writer.add_scalar(f"train/{k}", v, self.num_timesteps)
            writer.add_scalar("train/learning_rate", lr, self.num_timesteps)
            writer.add_scalar("train/clip_range", clip, self.num_timesteps)

    def value(self, obs: np.ndarray) -> np.ndarray:
        """The critic's V(s) for a batch of raw observations."""
        obs = jnp.asarray(obs, jnp.float32)
        if self.config.normalize_obs:
            obs = normalize(self.state.obs_stats, obs, self.config.clip_obs)
        net = make_network(self.config, self.action_dim, self.continuous)
        return np.asarray(net.apply(self.state.params, obs, method=ActorCritic.value))


__all__ = [
    "CONFIGS", "PPO", "Minibatch", "PPOConfig", "PPOState", "act", "behaviour_action", "clipped_surrogate", "compiled_functions", "gae",
    "init", "native_policy", "native_program", "ppo_loss", "schedule", "schedules", "update",
]
