"""TQC with the standard-deviation penalty (continuous actions), and the soft actor-critic machinery
it shares with the SAC baseline (:mod:`robustdrl.agents.sac`).

The paper's continuous algorithm (§4, "TQC with Standard Deviation penalisation"): Truncated
Quantile Critics (Kuznetsov et al. 2020) whose actor maximises the critics' risk-adjusted value

    ξ_α(θ) = mean_m θ_m − α · std_m θ_m                                  (paper §4, ξ; 1/M std)

instead of their mean. C critics θ_ψc(s, a) ∈ R^M with atoms at τ_m = (2m − 1)/(2M), target critics
θ_ψ̄c, a tanh-squashed Gaussian actor π_φ and a temperature η learned through log η.

- Target (paper eq. for y_i): pool the C·M atoms of the target critics at (s', a' ~ π_φ(s')), sort
  them, keep the k·C = C·(M − d) smallest z_(1) ≤ … ≤ z_(kC), and set
      y_i = r + γ (1 − terminated) (z_(i) − η log π_φ(a'|s')).
- Critic loss (paper's J_Z): J_Z(ψ_c) = E[ 1/(M k C) Σ_j Σ_i ρ^H_τj(y_i − θ^j_ψc(s, a)) ], for
  every critic against all kept atoms (the quantile Huber loss averaged over both atom axes, and
  over the critics, as sb3-contrib does).
- Actor loss (paper's J_π,α): J_π,α(φ) = E_s~D, a~π_φ[ η log π_φ(a|s) − (1/C) Σ_c ξ_α(θ_ψc(s, a)) ]
  on the *untruncated* atoms ("to avoid a double truncation").
- Temperature loss (paper's J(η), in log η as in SAC/sb3-contrib): E[ −log η · (log π_φ(a|s) + H) ]
  with H = −dim(A): η falls when the policy's entropy is above H and rises below it.
- Target critics: ψ̄_c ← β ψ_c + (1 − β) ψ̄_c after every gradient step.

α = 0 is TQC exactly (the std term is multiplied by an exact zero). Bootstrapping goes through
time-limit truncations and stops only at ``terminated``. Each update follows sb3-contrib's order:
the temperature, the critic target and the actor's sample use the values at the start of the step;
the actor's loss is evaluated with the freshly updated critics.

The soft actor-critic core here is parametrised by a :class:`CriticHead` (how a critic's output
becomes target atoms, a critic loss and the actor's value); TQC's head is :data:`TQC_HEAD`, SAC's
(twin mean critics, min-over-critics target) lives in ``sac.py``. The whole update (critics, actor,
temperature, targets) is one jitted function; a training phase of ``gradient_steps`` updates is a
``lax.scan`` that samples its batches inside.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial
from typing import Any, ClassVar

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax import Array

from robustdrl.agents.base import OffPolicyAgent
from robustdrl.configs import check_fields, choice, require
from robustdrl.errors import InvalidInputError
from robustdrl.losses import quantile_huber_loss
from robustdrl.networks import ACTIVATIONS, CriticEnsemble, SquashedGaussianActor, sample_squashed
from robustdrl.replay import ReplayBuffer, Transition, replay_gather, replay_sample_indices
from robustdrl.risk import DEFAULT_RISK, neutral_param, quantile_fractions, risk_measure, risk_value

# The paper's α grids (paper appendix B.1): "α is chosen in {0,1,...,5} for Hopper-v3 and Walker2d-v3
# whereas values of α are chosen smaller in {0,0.1,0.5,1,1.5,2}" for HalfCheetah-v3.
PAPER_ALPHAS: dict[str, tuple[float, ...]] = {
    "Hopper": (0.0, 1.0, 2.0, 3.0, 4.0, 5.0),
    "Walker2d": (0.0, 1.0, 2.0, 3.0, 4.0, 5.0),
    "HalfCheetah": (0.0, 0.1, 0.5, 1.0, 1.5, 2.0),
}

LR_SCHEDULES = ("constant", "linear")


# ----------------------------------------------------------------------------------------------
# Configs
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SoftActorCriticConfig:
    """Fields shared by TQC and SAC (Stable-Baselines3's names and semantics where they exist).

    ``learning_rate`` is the initial rate of all three Adam optimisers (actor, critics,
    temperature); ``lr_schedule="linear"`` decays it linearly to 0 over each ``learn`` call, as
    RL Zoo's ``lin_<lr>`` (SB3 updates it once per training phase from the progress remaining).
    ``target_entropy=None`` means H = −dim(A). Every ``train_freq`` env steps, ``gradient_steps``
    updates (−1: as many as env steps collected); no updates before ``learning_starts`` env steps,
    whose actions are uniform in the action box.
    """

    learning_rate: float = 3e-4
    lr_schedule: str = choice("constant", LR_SCHEDULES)
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    train_freq: int = 1
    gradient_steps: int = 1
    n_critics: int = 2
    actor_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    activation: str = choice("relu", ACTIVATIONS)
    initial_temperature: float = 1.0
    target_entropy: float | None = None
    adam_eps: float = 1e-8

    def __post_init__(self) -> None:
        check_fields(self)
        require(self.learning_rate > 0, f"learning_rate must be > 0, got {self.learning_rate}")
        require(self.buffer_size >= 1, f"buffer_size must be >= 1, got {self.buffer_size}")
        require(self.learning_starts >= 0, f"learning_starts must be >= 0, got {self.learning_starts}")
        require(self.batch_size >= 1, f"batch_size must be >= 1, got {self.batch_size}")
        require(0.0 <= self.gamma <= 1.0, f"gamma must be in [0, 1], got {self.gamma}")
        require(0.0 < self.tau <= 1.0, f"tau must be in (0, 1], got {self.tau}")
        require(self.train_freq >= 1, f"train_freq must be >= 1, got {self.train_freq}")
        require(self.gradient_steps >= 1 or self.gradient_steps == -1,
                "gradient_steps must be >= 1, or -1 for 'as many as env steps collected'")
        require(self.n_critics >= 1, f"n_critics must be >= 1, got {self.n_critics}")
        for name in ("actor_hidden", "critic_hidden"):
            widths = getattr(self, name)
            require(len(widths) >= 1 and all(h >= 1 for h in widths),
                    f"{name} must be a non-empty list of positive widths, got {widths}")
        require(self.initial_temperature > 0, f"initial_temperature must be > 0, got {self.initial_temperature}")
        require(self.adam_eps > 0, f"adam_eps must be > 0, got {self.adam_eps}")

    @property
    def updates_per_phase(self) -> int:
        return self.train_freq if self.gradient_steps == -1 else self.gradient_steps


@dataclass(frozen=True)
class TQCConfig(SoftActorCriticConfig):
    """Hyperparameters of TQC with the std penalty: C = ``n_critics`` critics of M = ``n_quantiles``
    atoms; ``drop_per_critic`` = d atoms dropped per critic from the pooled target (C·d in all).

    Named configs (:data:`CONFIGS`):

    - ``continuous-paper``: the paper's continuous table (appendix D, "best hyperparameters for all
      continuous environments"). Readings we chose where the table is silent:
      *number of critics* 5 — the table's critic (three hidden layers of 512, 25 atoms, 2 atoms
      dropped per critic) is TQC's own MuJoCo architecture, which comes with C = 5 (Kuznetsov et al.
      2020, and sb3-contrib's documented example); with C = 2 the same d would drop a different
      fraction of the pool (4/50 rather than 10/125). *learning starts* 10 000 — RL Zoo's setting for
      TQC and SAC on MuJoCo, which the table's other values come from. *Huber κ* 1 as in the table.
    - ``tqc-default``: sb3-contrib's ``TQC`` defaults (2 critics of 256:256, 25 atoms, drop 2, lr
      3e-4 constant, batch 256, buffer 1e6, learning starts 100, train freq 1, 1 gradient step,
      τ 0.005, γ 0.99, learned temperature from 1, H = −dim(A)).

    ``risk`` (not in the paper) names the measure of :mod:`robustdrl.risk` the actor maximises,
    ``mean_std`` (ξ_α) by default; α then holds that measure's parameter.
    """

    n_quantiles: int = 25
    drop_per_critic: int = 2
    kappa: float = 1.0
    risk: str = DEFAULT_RISK

    def __post_init__(self) -> None:
        super().__post_init__()
        risk_measure(self.risk)
        require(self.n_quantiles >= 1, f"n_quantiles must be >= 1, got {self.n_quantiles}")
        require(0 <= self.drop_per_critic < self.n_quantiles,
                f"drop_per_critic must be in [0, n_quantiles), got {self.drop_per_critic} with n_quantiles={self.n_quantiles}")
        require(self.kappa >= 0, f"kappa must be >= 0, got {self.kappa}")

    @property
    def n_target_atoms(self) -> int:
        """k·C = C·(M − d): the pooled target atoms kept after truncation."""
        return self.n_critics * (self.n_quantiles - self.drop_per_critic)


CONFIGS: dict[str, TQCConfig] = {
    "tqc-default": TQCConfig(),
    "continuous-paper": TQCConfig(
        learning_rate=7.3e-4,
        lr_schedule="linear",
        learning_starts=10_000,
        n_critics=5,
        critic_hidden=(512, 512, 512),
        n_quantiles=25,
        drop_per_critic=2,
    ),
}

# The paper's MuJoCo envs default to the paper's config; anything else to sb3-contrib's defaults.
PAPER_ENV_FAMILIES = tuple(PAPER_ALPHAS)


def default_config_for(env_id: str | None, default: str) -> str:
    if env_id and env_id.split("-")[0] in PAPER_ENV_FAMILIES:
        return "continuous-paper"
    return default


# ----------------------------------------------------------------------------------------------
# Critic heads: what distinguishes TQC from SAC
# ----------------------------------------------------------------------------------------------


def truncated_atoms(next_quantiles: Array, n_keep: int) -> Array:
    """Pool the C·M atoms of each row of ``(B, C, M)`` target quantiles, sort them ascending and keep
    the ``n_keep`` = k·C smallest: z_(1) ≤ … ≤ z_(kC) (paper §4, the truncated mixture). Shape (B, kC)."""
    pooled = next_quantiles.reshape(next_quantiles.shape[0], -1)
    # A partial sort: top_k of the negated atoms is the k smallest, ascending (2x faster than
    # jnp.sort on CPU at these sizes, same numbers).
    return -jax.lax.top_k(-pooled, n_keep)[0]


LOSS_METRIC_ROWS = 32


@partial(jax.custom_vjp, nondiff_argnums=(3,))
def pairwise_quantile_huber(quantiles: Array, targets: Array, taus: Array, kappa: float) -> Array:
    """The quantile Huber loss averaged over the batch, current atoms i and target atoms j, with a
    hand-written gradient; equal in value and gradient to
    ``quantile_huber_loss(quantiles, targets, taus, kappa, reduction="mean")`` (tested).

    Why: the loss touches B·I·J pairs (256·50·46 for sb3-contrib's defaults, 256·125·115 for the
    paper's critics) and autodiff materialises that tensor several times. Per pair,
    dρ/dθ_i = −|τ_i − 1{u < 0}| · c(u), c(u) = clip(u, −κ, κ)/κ, and
    |τ − 1{u<0}| · c = τ·c + (1 − 2τ)·min(c, 0), so the gradient is two sums over j of cheap
    elementwise terms, computed in one fused pass. The returned value (a training metric only) is
    evaluated on the first ``LOSS_METRIC_ROWS`` rows of the batch: computing it on all rows costs as
    much again as the gradient.
    """
    rows = min(quantiles.shape[0], LOSS_METRIC_ROWS)
    return quantile_huber_loss(quantiles[:rows], targets[:rows], taus, kappa, reduction="mean")


def _pairwise_grad(quantiles: Array, targets: Array, taus: Array, kappa: float) -> Array:
    u = jax.lax.stop_gradient(targets)[:, None, :] - quantiles[:, :, None]
    c = jnp.sign(u) if kappa == 0 else jnp.clip(u, -kappa, kappa) / kappa
    sum_c, sum_neg = c.sum(-1), jnp.minimum(c, 0.0).sum(-1)
    return -(taus * sum_c + (1.0 - 2.0 * taus) * sum_neg) / u.size


def _pairwise_fwd(quantiles, targets, taus, kappa):
    return pairwise_quantile_huber(quantiles, targets, taus, kappa), _pairwise_grad(quantiles, targets, taus, kappa)


def _pairwise_bwd(kappa, grad, cotangent):
    return cotangent * grad, None, None


pairwise_quantile_huber.defvjp(_pairwise_fwd, _pairwise_bwd)


@dataclass(frozen=True)
class CriticHead:
    """How an ensemble's output ``(B, C, M)`` is used. Static (hashable), so it is part of the trace.

    - ``target_atoms(next_q)`` → the atoms z of the target at (s', a'), shape (B, K), before the
      entropy term and the Bellman backup.
    - ``critic_loss(q, targets)`` → scalar loss of the online critics' output against (B, K) targets.
    - ``actor_value(q, alpha)`` → (B,) the value the actor maximises at (s, a ~ π): for TQC the
      measure ``risk`` at parameter α (ξ_α by default) of each critic's atoms.
    """

    n_quantiles: int
    n_keep: int  # K
    kappa: float = 1.0
    kind: str = "tqc"
    risk: str = DEFAULT_RISK

    def target_atoms(self, next_q: Array) -> Array:
        if self.kind == "tqc":
            return truncated_atoms(next_q, self.n_keep)
        # Clipped double Q (SAC): the min over critics of their single atom.
        return next_q[..., 0].min(axis=-1, keepdims=True)

    def critic_loss(self, q: Array, targets: Array) -> Array:
        if self.kind == "tqc":
            batch, n_critics, n_quantiles = q.shape
            # Every critic against all kept atoms, averaged over critics, atoms and targets (J_Z):
            # the C critics are laid side by side on the current-atom axis with their τ's tiled.
            taus = jnp.tile(quantile_fractions(n_quantiles), n_critics)
            return pairwise_quantile_huber(q.reshape(batch, n_critics * n_quantiles), targets, taus, self.kappa)
        # SAC (SB3): 0.5 Σ_c MSE(Q_c(s, a), y).
        return 0.5 * jnp.sum(jnp.mean((q[..., 0] - jax.lax.stop_gradient(targets)) ** 2, axis=0))

    def actor_value(self, q: Array, alpha: Array) -> Array:
        if self.kind == "tqc":
            # (1/C) Σ_c ξ_α(θ_c(s, a)) on the untruncated atoms (or ρ(θ_c) of another measure).
            return risk_value(q, alpha, self.risk).mean(axis=-1)
        return q[..., 0].min(axis=-1)


def tqc_head(config: TQCConfig) -> CriticHead:
    return CriticHead(config.n_quantiles, config.n_target_atoms, config.kappa, "tqc", config.risk)


# ----------------------------------------------------------------------------------------------
# Functional core (shared with SAC)
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class SoftActorCriticState:
    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    log_temperature: Array  # log η
    actor_opt_state: Any
    critic_opt_state: Any
    temperature_opt_state: Any
    alpha: Array  # the risk penalty α of ξ_α (0 for SAC); a leaf so it vmaps
    key: Array
    n_updates: Array


# Kept for readability at call sites: TQC's state is the shared soft actor-critic state.
TQCState = SoftActorCriticState


def make_actor(config: SoftActorCriticConfig, action_dim: int) -> SquashedGaussianActor:
    return SquashedGaussianActor(action_dim, tuple(config.actor_hidden), config.activation)


def make_critic(config: SoftActorCriticConfig, head: CriticHead) -> CriticEnsemble:
    return CriticEnsemble(config.n_critics, head.n_quantiles, tuple(config.critic_hidden), config.activation)


def make_optimizer(config: SoftActorCriticConfig) -> optax.GradientTransformation:
    """Adam without its learning rate: the (scheduled) rate is applied in :func:`apply_adam`."""
    return optax.scale_by_adam(eps=config.adam_eps)


def apply_adam(config: SoftActorCriticConfig, grads: Any, opt_state: Any, params: Any, lr: Array) -> tuple[Any, Any]:
    updates, opt_state = make_optimizer(config).update(grads, opt_state, params)
    return jax.tree.map(lambda p, u: p - lr * u, params, updates), opt_state


def target_entropy(config: SoftActorCriticConfig, action_dim: int) -> float:
    return -float(action_dim) if config.target_entropy is None else float(config.target_entropy)


def init(key: Array, obs_dim: int, action_dim: int, config: SoftActorCriticConfig, head: CriticHead,
         alpha: float = 0.0) -> SoftActorCriticState:
    """Fresh state: target critics equal to the online critics, log η = log(initial temperature)."""
    actor_key, critic_key, state_key = jax.random.split(key, 3)
    obs, action = jnp.zeros((1, obs_dim), jnp.float32), jnp.zeros((1, action_dim), jnp.float32)
    actor_params = make_actor(config, action_dim).init(actor_key, obs)
    critic_params = make_critic(config, head).init(critic_key, obs, action)
    log_temperature = jnp.log(jnp.float32(config.initial_temperature))
    optimizer = make_optimizer(config)
    return SoftActorCriticState(
        actor_params=actor_params,
        critic_params=critic_params,
        target_critic_params=jax.tree.map(jnp.copy, critic_params),  # distinct buffers: donatable
        log_temperature=log_temperature,
        actor_opt_state=optimizer.init(actor_params),
        critic_opt_state=optimizer.init(critic_params),
        temperature_opt_state=optimizer.init(log_temperature),
        alpha=jnp.float32(alpha),
        key=state_key,
        n_updates=jnp.int32(0),
    )


def deterministic_action(actor_params: Any, obs: Array, *, config: SoftActorCriticConfig, action_dim: int) -> Array:
    """The evaluation policy: tanh(μ_φ(s)) in [−1, 1]^dim(A)."""
    mean, _ = make_actor(config, action_dim).apply(actor_params, obs)
    return jnp.tanh(mean)


def sample_action(actor_params: Any, obs: Array, key: Array, *, config: SoftActorCriticConfig,
                  action_dim: int) -> tuple[Array, Array]:
    """a ~ π_φ(·|s) in [−1, 1]^dim(A) (reparameterised) and log π_φ(a|s)."""
    mean, log_std = make_actor(config, action_dim).apply(actor_params, obs)
    return sample_squashed(key, mean, log_std)


def critic_targets(state: SoftActorCriticState, batch: Transition, key: Array, *, config: SoftActorCriticConfig,
                   head: CriticHead, action_dim: int) -> Array:
    """y_i = r + γ (1 − terminated) (z_i − η log π_φ(a'|s')), a' ~ π_φ(s') (paper §4); shape (B, K).

    ``truncated`` is deliberately unused: a time limit is not a terminal state.
    """
    next_action, next_log_prob = sample_action(state.actor_params, batch.next_obs, key, config=config,
                                               action_dim=action_dim)
    next_q = make_critic(config, head).apply(state.target_critic_params, batch.next_obs, next_action)
    atoms = head.target_atoms(next_q)
    temperature = jnp.exp(state.log_temperature)
    not_done = 1.0 - batch.terminated.astype(jnp.float32)
    y = batch.reward[:, None] + config.gamma * not_done[:, None] * (atoms - temperature * next_log_prob[:, None])
    return jax.lax.stop_gradient(y)


def critic_loss_fn(critic_params: Any, batch: Transition, targets: Array, *, config: SoftActorCriticConfig,
                   head: CriticHead) -> tuple[Array, Array]:
    q = make_critic(config, head).apply(critic_params, batch.obs, batch.action)
    return head.critic_loss(q, targets), q.mean()


def actor_loss_fn(actor_params: Any, critic_params: Any, obs: Array, key: Array, temperature: Array, alpha: Array, *,
                  config: SoftActorCriticConfig, head: CriticHead, action_dim: int) -> tuple[Array, Array]:
    """J_π,α(φ) = E[η log π_φ(a|s) − value(θ_ψ(s, a))], a ~ π_φ(s); TQC's value is (1/C) Σ_c ξ_α(θ_c).

    Returns the loss and log π(a|s) of the same sample (for the temperature loss).
    """
    action, log_prob = sample_action(actor_params, obs, key, config=config, action_dim=action_dim)
    q = make_critic(config, head).apply(critic_params, obs, action)
    loss = jnp.mean(temperature * log_prob - head.actor_value(q, alpha))
    return loss, log_prob


def temperature_loss_fn(log_temperature: Array, log_prob: Array, entropy_target: float) -> Array:
    """J(η) = E[−log η · (log π(a|s) + H)] (gradient through log η only)."""
    return -jnp.mean(log_temperature * jax.lax.stop_gradient(log_prob + entropy_target))


def update(state: SoftActorCriticState, batch: Transition, lr: Array, *, config: SoftActorCriticConfig,
           head: CriticHead, action_dim: int) -> tuple[SoftActorCriticState, dict[str, Array]]:
    """One full update on ``batch``: critics, actor (against the updated critics), temperature, targets."""
    key, target_key, actor_key = jax.random.split(state.key, 3)
    temperature = jnp.exp(state.log_temperature)

    targets = critic_targets(state, batch, target_key, config=config, head=head, action_dim=action_dim)
    (critic_loss, mean_q), critic_grads = jax.value_and_grad(critic_loss_fn, has_aux=True)(
        state.critic_params, batch, targets, config=config, head=head)
    critic_params, critic_opt_state = apply_adam(config, critic_grads, state.critic_opt_state, state.critic_params, lr)

    (actor_loss, log_prob), actor_grads = jax.value_and_grad(actor_loss_fn, has_aux=True)(
        state.actor_params, critic_params, batch.obs, actor_key, temperature, state.alpha,
        config=config, head=head, action_dim=action_dim)
    actor_params, actor_opt_state = apply_adam(config, actor_grads, state.actor_opt_state, state.actor_params, lr)

    entropy_target = target_entropy(config, action_dim)
    temperature_loss, temperature_grad = jax.value_and_grad(temperature_loss_fn)(
        state.log_temperature, log_prob, entropy_target)
    log_temperature, temperature_opt_state = apply_adam(
        config, temperature_grad, state.temperature_opt_state, state.log_temperature, lr)

    target_critic_params = optax.incremental_update(critic_params, state.target_critic_params, config.tau)
    state = state.replace(
        actor_params=actor_params, critic_params=critic_params, target_critic_params=target_critic_params,
        log_temperature=log_temperature, actor_opt_state=actor_opt_state, critic_opt_state=critic_opt_state,
        temperature_opt_state=temperature_opt_state, key=key, n_updates=state.n_updates + 1,
    )
    metrics = {
        "loss": critic_loss, "actor_loss": actor_loss, "temperature_loss": temperature_loss,
        "temperature": temperature, "mean_q": mean_q, "entropy": -jnp.mean(log_prob),
    }
    return state, metrics


def learning_rate(config: SoftActorCriticConfig, progress_remaining: Array | float) -> Array:
    """The scheduled rate: constant, or SB3's linear schedule lr · progress_remaining."""
    lr = jnp.float32(config.learning_rate)
    return lr * progress_remaining if config.lr_schedule == "linear" else lr


def train_phase(state: SoftActorCriticState, buffer: ReplayBuffer, progress_remaining: Array, *, n_updates: int,
                config: SoftActorCriticConfig, head: CriticHead, action_dim: int
                ) -> tuple[SoftActorCriticState, dict[str, Array]]:
    """``n_updates`` updates in a ``lax.scan``, each on a fresh uniform batch sampled inside the scan."""
    lr = learning_rate(config, progress_remaining)

    def body(carry: SoftActorCriticState, _):
        key, sample_key = jax.random.split(carry.key)
        indices = replay_sample_indices(buffer, sample_key, (config.batch_size,))
        batch = replay_gather(buffer, indices)
        return update(carry.replace(key=key), batch, lr, config=config, head=head, action_dim=action_dim)

    state, metrics = jax.lax.scan(body, state, None, length=n_updates)
    return state, jax.tree.map(jnp.mean, metrics)


# ----------------------------------------------------------------------------------------------
# User API
# ----------------------------------------------------------------------------------------------


def scale_to_box(action: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """[−1, 1] → [low, high], as SB3's ``unscale_action``."""
    return low + 0.5 * (action + 1.0) * (high - low)


class SoftActorCriticAgent(OffPolicyAgent):
    """The shared shell of TQC and SAC: continuous Box actions, rescaled to [−1, 1] for the actor
    and the replay buffer (as SB3), and back to the env's box for ``env.step`` and ``predict``."""

    algo_label: ClassVar[str] = "this agent"
    policy_fields = ("actor_params", "alpha")

    def _head(self) -> CriticHead:
        raise NotImplementedError

    def _check_spaces(self, observation_space: gym.Space, action_space: gym.Space) -> None:
        name = self.algo_label
        if not isinstance(action_space, gym.spaces.Box):
            raise InvalidInputError(
                f"{name} needs a continuous (Box) action space; {self.env_id or 'this env'} has {action_space} "
                "(use --algo qrdqn for discrete actions)"
            )
        if len(action_space.shape) != 1:
            raise InvalidInputError(f"{name} needs a 1-D Box action space, got shape {action_space.shape}")
        if not (np.all(np.isfinite(action_space.low)) and np.all(np.isfinite(action_space.high))):
            raise InvalidInputError(f"{name} needs a bounded action box (the actor is tanh-squashed), got {action_space}")
        if not isinstance(observation_space, gym.spaces.Box) or len(observation_space.shape) != 1:
            raise InvalidInputError(f"{name} needs a 1-D Box observation space, got {observation_space}")

    def _build(self) -> None:
        config, head = self.config, self._head()
        self.head = head
        self.action_dim = action_dim = int(self.action_space.shape[0])
        self._low = np.asarray(self.action_space.low, np.float32)
        self._high = np.asarray(self.action_space.high, np.float32)
        # Host-side policy calls take only the actor's parameters: the smallest pytree keeps the
        # per-env-step dispatch cheap.
        self._mean_action = jax.jit(partial_kw(deterministic_action, config=config, action_dim=action_dim))

        def behaviour(actor_params, obs, base_key, step):
            key = jax.random.fold_in(base_key, step)
            return sample_action(actor_params, obs, key, config=config, action_dim=action_dim)[0]

        self._sample = jax.jit(behaviour)
        self._train_phase = jax.jit(
            partial_kw(train_phase, n_updates=config.updates_per_phase, config=config, head=head,
                       action_dim=action_dim),
            donate_argnums=0,
        )

    def _init_state(self, key: Array) -> SoftActorCriticState:
        return self._jitted_init(key, self.alpha)

    def _jitted_init(self, key: Array, alpha: float) -> SoftActorCriticState:
        # One compiled call instead of Flax's op-by-op initialisation (seconds saved per agent).
        init_fn = jax.jit(init, static_argnums=(1, 2, 3, 4))
        return init_fn(key, self.obs_shape[0], self.action_dim, self.config, self.head, jnp.float32(alpha))

    def _action_spec(self) -> tuple[tuple[int, ...], Any]:
        return (self.action_dim,), jnp.float32

    # -- hooks used by the shared off-policy host loop -------------------------------------------

    def _behaviour_action(self, obs: np.ndarray, key: Array, step: int, total_timesteps: int) -> np.ndarray:
        return np.asarray(self._sample(self.state.actor_params, obs, key, step))

    def _random_action(self, rng: np.random.Generator, n_envs: int) -> np.ndarray:
        return rng.uniform(-1.0, 1.0, size=(n_envs, self.action_dim)).astype(np.float32)

    def _env_action(self, action: np.ndarray) -> np.ndarray:
        return scale_to_box(np.asarray(action, np.float32), self._low, self._high)

    def _policy_action(self, obs: np.ndarray) -> np.ndarray:
        action = np.asarray(self._mean_action(self.state.actor_params, obs))
        return scale_to_box(action, self._low, self._high)

    def _run_train_phase(self, buffer: ReplayBuffer, start_step: int, end_step: int) -> dict[str, Any]:
        progress = self._progress_remaining(end_step)
        self.state, metrics = self._train_phase(self.state, buffer, progress)
        return metrics

    def _progress_remaining(self, step: int) -> np.float32:
        start, total = getattr(self, "_learn_span", (0, max(step, 1)))
        return np.float32(1.0 - (step - start) / total)

    def temperature(self) -> float:
        """The current entropy temperature η."""
        return float(jnp.exp(self.state.log_temperature))


def partial_kw(fn, **kwargs):
    """``functools.partial`` over keyword arguments, with a name for profiles."""

    def bound(*args):
        return fn(*args, **kwargs)

    bound.__name__ = fn.__name__
    return bound


class TQC(SoftActorCriticAgent):
    """TQC with the std-penalised actor, in Stable-Baselines3's shape.

    >>> model = TQC("Hopper-v5", alpha=2.0, seed=0, config="tqc-default")
    >>> model.learn(100_000)
    >>> action, _ = model.predict(obs)

    Args:
      env: a Gymnasium env id or an env instance with a bounded 1-D ``Box`` action space.
      alpha: the penalty α ≥ 0 of ξ_α = mean − α·std in the actor's objective (0: plain TQC); with
        ``risk=NAME`` (the config field of that name) another measure of :mod:`robustdrl.risk`
        replaces ξ_α and ``alpha`` (or ``risk_param``) is its parameter, e.g.
        ``risk="cvar", risk_param=0.25``.
      penalize: ``both`` (default) or ``train`` — the penalty acts only through the actor's training
        loss, the evaluation policy being the actor's mean action; ``none`` trains plain TQC
        whatever α; ``test`` alone has no meaning for TQC and is refused.
      seed: seeds the network initialisation, the actor's sampling, replay sampling and env resets.
      config: a name in :data:`CONFIGS`, a :class:`TQCConfig`, or None (``continuous-paper`` for the
        paper's Hopper, Walker2d and HalfCheetah, otherwise ``tqc-default``).
      **overrides: overrides of any :class:`TQCConfig` field, e.g. ``n_critics=5``.
    """

    algo = "tqc"
    algo_label = "TQC"
    config_class = TQCConfig
    named_configs = CONFIGS

    @classmethod
    def valid_penalize(cls, penalize: Any) -> str:
        if penalize == "test":
            raise InvalidInputError(
                "penalize='test' has no meaning for TQC: the penalty acts through the actor's training loss "
                "and the evaluation policy is the actor's mean action; use 'both' (or 'train'), or 'none'")
        return super().valid_penalize(penalize)

    @property
    def effective_alpha(self) -> float:
        """The actor's parameter: α (or β, η), the measure's neutral one with ``penalize="none"``."""
        return neutral_param(self.config.risk) if self.penalize == "none" else self.alpha

    @staticmethod
    def default_config_name(env_id: str | None) -> str:
        return default_config_for(env_id, "tqc-default")

    def _head(self) -> CriticHead:
        return tqc_head(self.config)

    def _init_state(self, key: Array) -> SoftActorCriticState:
        return self._jitted_init(key, self.effective_alpha)

    def quantiles(self, obs: np.ndarray, action: np.ndarray) -> np.ndarray:
        """The online critics' atoms θ_c(s, a), shape (N, C, M), for env-scale actions."""
        scaled = 2.0 * (np.asarray(action, np.float32) - self._low) / (self._high - self._low) - 1.0
        critic = make_critic(self.config, self.head)
        return np.asarray(critic.apply(self.state.critic_params, jnp.asarray(obs, jnp.float32), jnp.asarray(scaled)))


__all__ = [
    "CONFIGS", "PAPER_ALPHAS", "TQC", "CriticHead", "SoftActorCriticAgent", "SoftActorCriticConfig",
    "SoftActorCriticState", "TQCConfig", "TQCState", "actor_loss_fn", "critic_loss_fn", "critic_targets",
    "deterministic_action", "init", "learning_rate", "sample_action", "temperature_loss_fn", "tqc_head",
    "train_phase", "truncated_atoms", "update",
]
