"""TD3, the robust-RL field's base learner (Fujimoto et al. 2018, "Addressing Function Approximation
Error in Actor-Critic Methods"): its config, its pure step functions and the agent class.

A deterministic actor μ_φ(s) = tanh(MLP(s)), C = 2 mean critics Q_ψc(s, a) and target networks
φ̄, ψ̄_c for both. Every update, on a batch (s, a, r, s', terminated):

- Target policy smoothing: a' = clip(μ_φ̄(s') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ̃²)
  (``target_policy_noise`` σ̃ = 0.2, ``target_noise_clip`` c = 0.5).
- Clipped double Q: y = r + γ (1 − terminated) min_c Q_ψ̄c(s', a').
- Critic loss: Σ_c E[(Q_ψc(s, a) − y)²] (Stable-Baselines3's sum of MSEs).
- Delayed policy updates: every ``policy_delay``-th update (counted from 1) the actor minimises
  −E[Q_ψ1(s, μ_φ(s))] against the freshly updated first critic, and only then do the targets move,
  φ̄ ← τ φ + (1 − τ) φ̄ and ψ̄ ← τ ψ + (1 − τ) ψ̄.

Behaviour actions are clip(μ_φ(s) + N(0, σ²), −1, 1) with σ = ``action_noise`` (in the actor's
[−1, 1] units, as SB3's ``NormalActionNoise`` on its rescaled actions), uniform before
``learning_starts``. Bootstrapping goes through time-limit truncations and stops only at
``terminated``. The update is the order of SB3's ``TD3.train``; everything around it (the Box
rescaling, the host loop, the learning-rate schedule, Adam, the critic ensemble) is the shared
actor-critic machinery of :mod:`robustdrl.agents.actor_critic`, and on JAX-native envs the run
is the shared off-policy program of :mod:`robustdrl.agents.program`. TD3 has mean critics and no
return distribution: it takes no risk penalty (α must be 0).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax import Array

from robustdrl.agents.actor_critic import (
    ActorCriticAgent,
    ActorCriticConfig,
    apply_adam,
    box_policy,
    box_program,
    learning_rate,
    make_optimizer,
    partial_kw,
    progress_remaining,
)
from robustdrl.agents.base import CompiledFunctions
from robustdrl.agents.off_policy import OffPolicyLoop
from robustdrl.agents.program import RunProgram
from robustdrl.networks import INITS, CriticEnsemble, DeterministicActor
from robustdrl.replay import ReplayBuffer, Transition, replay_gather, replay_sample_indices
from robustdrl.validation import require


@dataclass(frozen=True)
class TD3Config(ActorCriticConfig):
    """Hyperparameters of TD3 (the actor-critic fields and TD3's own three, SB3's names).

    Named configs (:data:`CONFIGS`):

    - ``td3-default``: Stable-Baselines3's ``TD3`` defaults (lr 1e-3, buffer 1e6, learning starts
      100, batch 256, τ 0.005, γ 0.99, one gradient step per env step, actor and critics 400:300,
      policy delay 2, target smoothing noise 0.2 clipped at 0.5, PyTorch's layer initialisation),
      with Gaussian exploration noise σ = 0.1: SB3's own default has none, RL Zoo's MuJoCo settings
      and Fujimoto et al. use 0.1.
    - ``m2td3``: the TD3 of M2TD3's public code (Tanabe et al. 2022, akimotolab/M2TD3
      ``configs/algorithm/m2td3.yaml`` and ``configs/default.yaml``): lr 3e-4, batch 100, learning
      starts 1e5, actor and critics 256:256, exploration noise 0.1, smoothing 0.2 clipped at 0.5,
      policy delay 2, τ 5e-3, PyTorch's layer initialisation.

    ``network_init``: how the layers start, ``torch`` (PyTorch's ``nn.Linear`` default, kernel and
    bias U(±1/√fan_in), which SB3 and the reference TD3 implementations inherit) in the named
    configs, ``lecun`` (Flax's default, LeCun-normal kernels and zero biases) in the dataclass
    default, which is what a run folder written before the field existed was trained with. With
    ``lecun`` the deterministic tanh actor starts with about 5× larger pre-activations and at
    lr 1e-3 can saturate at ±1 for good (a Hopper TD3 + DR seed did, its every action at a bound).
    """

    learning_rate: float = 1e-3
    actor_hidden: tuple[int, ...] = (400, 300)
    critic_hidden: tuple[int, ...] = (400, 300)
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5
    action_noise: float = 0.1
    network_init: str = "lecun"

    def __post_init__(self) -> None:
        super().__post_init__()
        require(self.network_init in INITS, f"network_init must be one of {', '.join(INITS)}, got {self.network_init!r}")
        require(self.policy_delay >= 1, f"policy_delay must be >= 1, got {self.policy_delay}")
        require(self.target_policy_noise >= 0, f"target_policy_noise must be >= 0, got {self.target_policy_noise}")
        require(self.target_noise_clip >= 0, f"target_noise_clip must be >= 0, got {self.target_noise_clip}")
        require(self.action_noise >= 0, f"action_noise must be >= 0, got {self.action_noise}")


CONFIGS: dict[str, TD3Config] = {
    "td3-default": TD3Config(network_init="torch"),
    "m2td3": TD3Config(learning_rate=3e-4, batch_size=100, learning_starts=100_000, actor_hidden=(256, 256),
                       critic_hidden=(256, 256), network_init="torch"),
}


# ----------------------------------------------------------------------------------------------
# Functional core
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class TD3State:
    actor_params: Any
    target_actor_params: Any
    critic_params: Any
    target_critic_params: Any
    actor_opt_state: Any
    critic_opt_state: Any
    key: Array
    n_updates: Array


def make_actor(config: TD3Config, action_dim: int) -> DeterministicActor:
    return DeterministicActor(action_dim, tuple(config.actor_hidden), config.activation, config.network_init)


def make_critic(config: TD3Config) -> CriticEnsemble:
    return CriticEnsemble(config.n_critics, 1, tuple(config.critic_hidden), config.activation, config.network_init)


def init(key: Array, obs_dim: int, action_dim: int, config: TD3Config, critic_action_dim: int | None = None
         ) -> TD3State:
    """Fresh state: the target networks equal the online ones. ``critic_action_dim`` (default
    ``action_dim``) is the width of what the critics take beside the observation (M2TD3's critics
    take the action and the uncertainty parameter ω)."""
    actor_key, critic_key, state_key = jax.random.split(key, 3)
    obs = jnp.zeros((1, obs_dim), jnp.float32)
    critic_input = jnp.zeros((1, critic_action_dim or action_dim), jnp.float32)
    actor_params = make_actor(config, action_dim).init(actor_key, obs)
    critic_params = make_critic(config).init(critic_key, obs, critic_input)
    optimizer = make_optimizer(config)
    return TD3State(
        actor_params=actor_params,
        target_actor_params=jax.tree.map(jnp.copy, actor_params),  # distinct buffers: donatable
        critic_params=critic_params,
        target_critic_params=jax.tree.map(jnp.copy, critic_params),
        actor_opt_state=optimizer.init(actor_params),
        critic_opt_state=optimizer.init(critic_params),
        key=state_key,
        n_updates=jnp.int32(0),
    )


def policy_action(actor_params: Any, obs: Array, *, config: TD3Config, action_dim: int) -> Array:
    """The evaluation policy μ_φ(s) in [−1, 1]^dim(A)."""
    return make_actor(config, action_dim).apply(actor_params, obs)


def behaviour_action(actor_params: Any, obs: Array, key: Array, *, config: TD3Config, action_dim: int) -> Array:
    """clip(μ_φ(s) + N(0, σ²), −1, 1), σ = ``action_noise``."""
    action = policy_action(actor_params, obs, config=config, action_dim=action_dim)
    noise = config.action_noise * jax.random.normal(key, action.shape, action.dtype)
    return jnp.clip(action + noise, -1.0, 1.0)


def smoothed_target_action(state: TD3State, batch: Transition, key: Array, *, config: TD3Config,
                           action_dim: int) -> Array:
    """a' = clip(μ_φ̄(s') + clip(ε, −c, c), −1, 1), ε ~ N(0, σ̃²): target policy smoothing."""
    target_action = policy_action(state.target_actor_params, batch.next_obs, config=config, action_dim=action_dim)
    noise = jnp.clip(config.target_policy_noise * jax.random.normal(key, target_action.shape, target_action.dtype),
                     -config.target_noise_clip, config.target_noise_clip)
    return jnp.clip(target_action + noise, -1.0, 1.0)


def critic_targets(state: TD3State, batch: Transition, next_action: Array, *, config: TD3Config) -> Array:
    """y = r + γ (1 − terminated) min_c Q_ψ̄c(s', a'), a' = ``next_action``; shape (B,).

    ``truncated`` is deliberately unused: a time limit is not a terminal state.
    """
    next_q = make_critic(config).apply(state.target_critic_params, batch.next_obs, next_action)[..., 0]
    not_done = 1.0 - batch.terminated.astype(jnp.float32)
    return jax.lax.stop_gradient(batch.reward + config.gamma * not_done * next_q.min(axis=-1))


def critic_loss_fn(critic_params: Any, batch: Transition, targets: Array, *, config: TD3Config) -> tuple[Array, Array]:
    """Σ_c E[(Q_ψc(s, a) − y)²] and the mean Q (for the logs)."""
    q = make_critic(config).apply(critic_params, batch.obs, batch.action)[..., 0]  # (B, C)
    return jnp.sum(jnp.mean((q - targets[:, None]) ** 2, axis=0)), q.mean()


def actor_loss_fn(actor_params: Any, critic_params: Any, obs: Array, *, config: TD3Config, action_dim: int,
                  critic_action: Any = None) -> Array:
    """−E[Q_ψ1(s, μ_φ(s))]: the first critic only, as Fujimoto et al. and SB3.

    ``critic_action(obs, action)`` (default: the action itself) is what the critic takes beside the
    observation (RARL's omniscient adversary: the protagonist's action, then its own)."""
    action = policy_action(actor_params, obs, config=config, action_dim=action_dim)
    if critic_action is not None:
        action = critic_action(obs, action)
    return -jnp.mean(make_critic(config).apply(critic_params, obs, action)[..., 0, 0])


def polyak_targets(state: TD3State, *, config: TD3Config) -> TD3State:
    """φ̄ ← τ φ + (1 − τ) φ̄ and ψ̄ ← τ ψ + (1 − τ) ψ̄."""
    return state.replace(
        target_actor_params=optax.incremental_update(state.actor_params, state.target_actor_params, config.tau),
        target_critic_params=optax.incremental_update(state.critic_params, state.target_critic_params, config.tau),
    )


def delayed_update(state: TD3State, obs: Array, lr: Array, *, config: TD3Config, action_dim: int,
                   critic_action: Any = None) -> TD3State:
    """The actor's gradient step against the (already updated) critics, then both targets' Polyak
    step (``critic_action``: see :func:`actor_loss_fn`)."""
    actor_grads = jax.grad(actor_loss_fn)(state.actor_params, state.critic_params, obs, config=config,
                                          action_dim=action_dim, critic_action=critic_action)
    actor_params, actor_opt_state = apply_adam(config, actor_grads, state.actor_opt_state, state.actor_params, lr)
    return polyak_targets(state.replace(actor_params=actor_params, actor_opt_state=actor_opt_state), config=config)


def update(state: TD3State, batch: Transition, lr: Array, *, config: TD3Config, action_dim: int,
           target_action: Any = None, delayed: Any = None, targets: Any = None) -> tuple[TD3State, dict[str, Array]]:
    """One TD3 update on ``batch``: the critics, then (every ``policy_delay``-th) actor and targets.

    ``target_action(state, batch, key) -> a'`` (default :func:`smoothed_target_action`) and
    ``delayed(state, obs, lr) -> state`` (default :func:`delayed_update`) are the two steps a
    variant replaces (M2TD3 smooths ω as well, and its actor faces the worst ω candidate);
    ``targets(state, batch, key) -> y`` replaces the whole target (default :func:`critic_targets`
    at ``target_action``'s a'; PR-MDP's is an expectation over two players' actions)."""
    target_action = target_action or partial_kw(smoothed_target_action, config=config, action_dim=action_dim)
    delayed = delayed or partial_kw(delayed_update, config=config, action_dim=action_dim)
    key, noise_key = jax.random.split(state.key)
    if targets is None:
        targets = critic_targets(state, batch, target_action(state, batch, noise_key), config=config)
    else:
        targets = targets(state, batch, noise_key)
    (critic_loss, mean_q), critic_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(
        state.critic_params, batch, targets, config=config)
    critic_params, critic_opt_state = apply_adam(config, critic_grads, state.critic_opt_state, state.critic_params, lr)
    n_updates = state.n_updates + 1
    state = state.replace(critic_params=critic_params, critic_opt_state=critic_opt_state, key=key, n_updates=n_updates)
    state = jax.lax.cond(n_updates % config.policy_delay == 0, lambda s: delayed(s, batch.obs, lr), lambda s: s, state)
    return state, {"loss": critic_loss, "mean_q": mean_q}


def train_phase(state: TD3State, buffer: ReplayBuffer, progress: Array, *, n_updates: int, config: TD3Config,
                action_dim: int, step: Any = None) -> tuple[TD3State, dict[str, Array]]:
    """``n_updates`` updates in a ``lax.scan``, each on a fresh uniform batch sampled inside the scan.

    ``step(state, batch, lr) -> (state, metrics)`` is one update (default :func:`update`)."""
    lr = learning_rate(config, progress)
    step = step or partial_kw(update, config=config, action_dim=action_dim)

    def body(carry: TD3State, _):
        key, sample_key = jax.random.split(carry.key)
        batch = replay_gather(buffer, replay_sample_indices(buffer, sample_key, (config.batch_size,)))
        return step(carry.replace(key=key), batch, lr)

    state, metrics = jax.lax.scan(body, state, None, length=n_updates)
    return state, jax.tree.map(jnp.mean, metrics)


# ----------------------------------------------------------------------------------------------
# The run on a JAX-native env (the fast path drives it)
# ----------------------------------------------------------------------------------------------


def warm_behaviour(key: Array, step: Array, size: int, learning_starts: int, noisy: Callable[[Array], Array]) -> Array:
    """The fast path's behaviour action of the TD3 family: ``size`` uniform values in [−1, 1]
    before ``learning_starts`` (as the host loop's random actions), then ``noisy(noise key)``."""
    random_key, noise_key = jax.random.split(key)
    uniform = jax.random.uniform(random_key, (size,), jnp.float32, -1.0, 1.0)
    return jnp.where(step < learning_starts, uniform, noisy(noise_key))


def native_program(env: Any, config: TD3Config, total_timesteps: int, episode_physics: Any) -> RunProgram:
    """TD3's run on JAX-native env ``env``: uniform actions in [−1, 1] before ``learning_starts``,
    then the noisy actor's; stored in [−1, 1] and rescaled to the env's box for the step, as on the host."""
    action_dim = env.action_dim

    def init_state(key, alpha_train, alpha_test):
        return init(key, env.obs_dim, action_dim, config)

    def behaviour(state, obs, key, step):
        return warm_behaviour(key, step, action_dim, config.learning_starts, lambda noise_key: behaviour_action(
            state.actor_params, obs[None], noise_key, config=config, action_dim=action_dim)[0])

    def train(state, buffer, start, end):
        progress = progress_remaining(end, 0, total_timesteps)
        return train_phase(state, buffer, progress, n_updates=config.updates_per_phase, config=config,
                           action_dim=action_dim)

    return box_program(env, config, init_state, behaviour, train, total_timesteps, episode_physics)


def native_policy(env: Any, config: TD3Config):
    """(state, one observation) -> the deterministic action μ_φ(s) in the env's box."""
    return box_policy(env, partial_kw(policy_action, config=config, action_dim=env.action_dim))


# ----------------------------------------------------------------------------------------------
# User API
# ----------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def compiled_functions(config: TD3Config, obs_dim: int, action_dim: int) -> CompiledFunctions:
    """The jitted host-side calls for one (config, spaces): the policy, the noisy behaviour action,
    the training phase and the initialisation; shared by every agent of that config."""

    def behaviour(actor_params, obs, base_key, step):
        return behaviour_action(actor_params, obs, jax.random.fold_in(base_key, step), config=config,
                                action_dim=action_dim)

    phase = partial_kw(train_phase, n_updates=config.updates_per_phase, config=config, action_dim=action_dim)
    return CompiledFunctions(policy=jax.jit(partial_kw(policy_action, config=config, action_dim=action_dim)),
                             behaviour=jax.jit(behaviour), train=jax.jit(phase, donate_argnums=0),
                             init=jax.jit(lambda key: init(key, obs_dim, action_dim, config)))


class TD3(ActorCriticAgent):
    """TD3 in Stable-Baselines3's shape.

    >>> model = TD3("Pendulum-v1", seed=0)
    >>> model.learn(20_000)

    Args:
      env: a Gymnasium env id or an env instance with a bounded 1-D ``Box`` action space.
      alpha: must be 0 (TD3's critics are means; there is no std to penalise).
      seed: seeds the network initialisation, the exploration and smoothing noise, replay sampling
        and env resets.
      config: a name in :data:`CONFIGS`, a :class:`TD3Config`, or None (``td3-default``).
      overrides: keywords overriding any :class:`TD3Config` field.
    """

    algo = "td3"
    native_program = staticmethod(native_program)
    native_policy = staticmethod(native_policy)
    display_name = "TD3"
    config_class = TD3Config
    named_configs = CONFIGS
    policy_fields = ("actor_params",)

    @staticmethod
    def default_config_name(env_id: str | None) -> str:
        return "td3-default"

    def _build(self) -> None:
        action_dim = self._build_box()
        self._take(compiled_functions(self.config, self.obs_shape[0], action_dim))

    def _init_state(self, key: Array) -> TD3State:
        return self._init(key)

    def _behaviour_action(self, obs: np.ndarray, loop: OffPolicyLoop, key: Array) -> np.ndarray:
        return np.asarray(self._sample(self.state.actor_params, obs, key, self.num_timesteps))


__all__ = [
    "CONFIGS", "TD3", "TD3Config", "TD3State", "actor_loss_fn", "behaviour_action", "compiled_functions", "critic_loss_fn",
    "critic_targets", "delayed_update", "init", "native_policy", "native_program", "policy_action", "polyak_targets",
    "smoothed_target_action", "train_phase", "update",
]
