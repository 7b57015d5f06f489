"""The action-robust MDPs of Tessler, Efroni & Mannor 2019 ("Action Robust Reinforcement Learning
and Applications in Continuous Control", ICML; arXiv:1901.09184) with TD3 players: a protagonist π
and an adversary π̄ play the zero-sum game max_π min_π̄ of the return, the adversary acting on the
action, never on the physics (neither has an uncertainty set). α ∈ [0, 1] (``mix_alpha``, the
paper's α for both) is the adversary's power, and ``action_robust`` names the game:

- ``noisy`` (NR-MDP, :class:`NRMDP`): the action executed is the mixture
  ā(s) = (1 − α)·π(s) + α·π̄(s);
- ``probabilistic`` (PR-MDP, :class:`PRMDP`): the action executed is π̄(s) with probability α and
  π(s) otherwise.

α = 0 leaves the protagonist alone (a TD3 whose adversary's turns change nothing), α = 1 hands the
action over. What follows describes NR-MDP; PR-MDP differs where its section says.

Both players are TD3 actors (:mod:`robustdrl.agents.td3`, as RARL's players are) around one pair
of twin critics Q(s, ā) of the executed mixture, as Tessler et al.'s Action Robust DDPG has one
critic of the mixed action. The replay buffer stores the executed mixture ā (in [−1, 1], the
actors' units), which is all the critics and both actors' updates need: the actors are trained on
states only. Every update, on a batch (s, ā, r, s'):

- Target: ā' = (1 − α)·ã' + α·b̃', each player's TD3-smoothed target action at s'
  (ã' = clip(π_φ̄(s') + clip(ε, −c, c), −1, 1), likewise b̃' with π̄'s target), and
  y = r + γ (1 − terminated) min_c Q_ψ̄c(s', ā').
- Critics: TD3's, on the stored mixture.
- Every ``policy_delay``-th update one actor step, against the freshly updated first critic at the
  mixture of both actors' current actions (the other player's held fixed, ``stop_gradient``): the
  protagonist ascends E[Q_ψ1(s, (1 − α)π(s) + α·π̄(s))], the adversary descends it. Of every
  ``protagonist_steps`` + 1 actor steps, the first ``protagonist_steps`` are the protagonist's and
  the last the adversary's (the paper's alternation: N policy steps, then one adversary step);
  ``protagonist_steps = 0`` updates both at every actor step, the protagonist first. Then all
  targets (critics, both actors) move by Polyak averaging.

Behaviour actions are the mixture of both players' TD3 behaviour actions (each
clip(μ(s) + N(0, σ²), −1, 1)), uniform in [−1, 1] before ``learning_starts`` as every TD3 here.
Evaluation uses the protagonist alone (no adversary at test time); :meth:`NRMDP.adversary_action`
and :meth:`NRMDP.mixture_action` give the trained adversary's and the mixture's actions.

Named configs (:data:`CONFIGS`), with the source of every setting:

- ``nrmdp`` (the default): Tessler et al.'s settings where TD3 has the field. α = 0.1 and N = 1,
  one protagonist step per adversary step, with OU exploration noise of scale 0.2: the authors'
  released NR-MDP runs (tesslerc/ActionRobustRL ``models/<env>/ou_noise/nr_mdp_0.1_1`` for Ant,
  HalfCheetah, Hopper, Humanoid and Walker2d, i.e. ``--alpha 0.1 --ratio 1``; the code's
  ``--ratio`` default of 10 is their PR-MDP runs', ``param_noise/pr_mdp_0.1_10``). The rest is
  their DDPG's (``main.py`` and ``ddpg.py`` defaults): Adam at 1e-3 for the critic and 1e-4 for
  both actors (``actor_learning_rate``), batch 64, τ 0.01, γ 0.99, a buffer of 1e6, actor and
  critic of two hidden layers of 64 tanh units, 50 updates after every 100 env steps
  (``--num_rollout_steps``, ``--number_of_train_steps``), updates from the first step past one
  batch (64); the exploration noise σ 0.2 is Gaussian here. TD3's own fields (twin critics,
  policy delay 2, target smoothing 0.2 clipped at 0.5) are TD3's; the reference's critic L2
  penalty (1e-2), critic layer norm, observation normalisation and custom layer initialisation
  have no counterpart here (PyTorch's initialisation instead).
- ``nrmdp-sb3``: both players on ``td3-default`` (Stable-Baselines3's TD3 defaults: lr 1e-3 for
  all, 400:300, batch 256, learning starts 100), with α = 0.1 and N = 1, for comparisons beside
  TD3 at that config: the adversary is the only difference.

PR-MDP, as the reference code's ``pr_mdp`` method: the executed (and stored) action is the
adversary's noisy TD3 action with probability α (one uniform draw per env step), else the
protagonist's. The critics' target is the expectation over who acts at s',
y = r + γ (1 − terminated) [(1 − α) min_c Q_ψ̄c(s', ã') + α min_c Q_ψ̄c(s', b̃')]; the protagonist
ascends (1 − α)·E[Q_ψ1(s, π(s))] and the adversary descends α·E[Q_ψ1(s, π̄(s))]. Named configs:

- ``prmdp`` (the default): ``nrmdp``'s settings with α = 0.1 and N = 10, the authors' released PR-MDP
  runs (``models/<env>/param_noise/pr_mdp_0.1_10``: ``--alpha 0.1``, the code's ``--ratio``
  default of 10); their exploration there is adaptive parameter noise, Gaussian action noise
  (σ 0.2) here.
- ``prmdp-sb3``: both players on ``td3-default`` with α = 0.1 and N = 10.

Where this differs from the reference code beyond TD3 itself: each actor's step is taken against
the other player's current actor (the reference uses the other's target network) at the batch's
states s (the reference feeds s' to the actors, s to the critic); both players explore with their
own noise (the reference's adversary acts noise-free); and the steps before ``learning_starts``
are uniform.
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct
from jax import Array

from robustdrl.agents import td3
from robustdrl.agents.actor_critic import (
    apply_adam,
    box_program,
    make_optimizer,
    partial_kw,
    progress_remaining,
    scale_to_box,
)
from robustdrl.agents.base import CompiledFunctions
from robustdrl.agents.off_policy import OffPolicyLoop
from robustdrl.agents.program import RunProgram
from robustdrl.errors import InvalidInputError
from robustdrl.networks import ACTIVATIONS
from robustdrl.replay import ReplayBuffer, Transition
from robustdrl.validation import choice, require


@dataclass(frozen=True)
class NRMDPConfig(td3.TD3Config):
    """TD3's fields (for both players and the critics; the defaults are the ``nrmdp`` config's) and
    NR-MDP's own:

    - ``mix_alpha`` α = 0.1: the adversary's weight in the executed action (1 − α)·π(s) + α·π̄(s),
      in [0, 1] (the paper's α; ``alpha`` itself is the risk penalty, which NR-MDP does not take).
    - ``protagonist_steps`` N = 1: protagonist actor steps per adversary actor step (the paper's
      N, the reference code's ``--ratio``); 0: both actors at every actor step.
    - ``actor_learning_rate`` = 1e-4: the initial rate of both actors' Adam (scheduled as
      ``learning_rate``, which stays the critics'); None: ``learning_rate`` for all.

    ``action_robust`` (a class constant, not a field) names the game: ``noisy`` here,
    ``probabilistic`` in :class:`PRMDPConfig`.

    See the module docstring for the source of each default.
    """

    learning_rate: float = 1e-3
    learning_starts: int = 64
    batch_size: int = 64
    tau: float = 0.01
    train_freq: int = 100
    gradient_steps: int = 50
    actor_hidden: tuple[int, ...] = (64, 64)
    critic_hidden: tuple[int, ...] = (64, 64)
    activation: str = choice("tanh", ACTIVATIONS)
    action_noise: float = 0.2
    network_init: str = "torch"
    mix_alpha: float = 0.1
    protagonist_steps: int = 1
    actor_learning_rate: float | None = 1e-4
    action_robust: ClassVar[str] = "noisy"

    def __post_init__(self) -> None:
        super().__post_init__()
        require(0.0 <= self.mix_alpha <= 1.0, f"mix_alpha (the adversary's weight α in (1 − α)·π(s) + α·π̄(s)) "
                                              f"must be in [0, 1], got {self.mix_alpha}")
        require(self.protagonist_steps >= 0, f"protagonist_steps must be >= 0 (0: both actors every actor step), "
                                             f"got {self.protagonist_steps}")
        require(self.actor_learning_rate is None or self.actor_learning_rate > 0,
                f"actor_learning_rate must be > 0 (or null: learning_rate), got {self.actor_learning_rate}")


@dataclass(frozen=True)
class PRMDPConfig(NRMDPConfig):
    """NR-MDP's fields for PR-MDP, whose adversary acts with probability ``mix_alpha`` α; the
    defaults are the ``prmdp`` config's (``protagonist_steps`` N = 10, the authors' PR-MDP runs)."""

    protagonist_steps: int = 10
    action_robust: ClassVar[str] = "probabilistic"


_SB3_FIELDS = {f.name: getattr(td3.CONFIGS["td3-default"], f.name) for f in dataclasses.fields(td3.TD3Config)}

CONFIGS: dict[str, NRMDPConfig] = {
    "nrmdp": NRMDPConfig(),
    "nrmdp-sb3": NRMDPConfig(**_SB3_FIELDS, actor_learning_rate=None),
}

PR_CONFIGS: dict[str, PRMDPConfig] = {
    "prmdp": PRMDPConfig(),
    "prmdp-sb3": PRMDPConfig(**_SB3_FIELDS, actor_learning_rate=None),
}


# ----------------------------------------------------------------------------------------------
# Functional core
# ----------------------------------------------------------------------------------------------


@struct.dataclass
class NRMDPState(td3.TD3State):
    """The protagonist's TD3 state with the shared critics (so the evaluation policy is
    ``actor_params``), and the adversary's actor, its target and its Adam state."""

    adversary_params: Any
    target_adversary_params: Any
    adversary_opt_state: Any


def init(key: Array, obs_dim: int, action_dim: int, config: NRMDPConfig) -> NRMDPState:
    """Fresh state: the protagonist's TD3 state (actor, critics, targets) and the adversary's actor
    (its own initialisation) with its target equal to it."""
    protagonist_key, adversary_key = jax.random.split(key)
    protagonist = td3.init(protagonist_key, obs_dim, action_dim, config)
    adversary = td3.make_actor(config, action_dim).init(adversary_key, jnp.zeros((1, obs_dim), jnp.float32))
    return NRMDPState(**{f.name: getattr(protagonist, f.name) for f in dataclasses.fields(td3.TD3State)},
                      adversary_params=adversary, target_adversary_params=jax.tree.map(jnp.copy, adversary),
                      adversary_opt_state=make_optimizer(config).init(adversary))


def mixed_action(protagonist: Any, adversary: Any, alpha: float) -> Any:
    """The executed action (1 − α)·a + α·b of the protagonist's a and the adversary's b (numpy or
    jax arrays): a exactly at α = 0, b exactly at α = 1."""
    return (1.0 - alpha) * protagonist + alpha * adversary


def replaced_action(protagonist: Array, adversary: Array, key: Array, alpha: float) -> Array:
    """PR-MDP's executed action: the adversary's with probability α (one uniform draw per action
    row), else the protagonist's; exactly the protagonist's at α = 0 and the adversary's at α = 1."""
    taken = jax.random.uniform(key, protagonist.shape[:-1]) < alpha
    return jnp.where(taken[..., None], adversary, protagonist)


def executed_action(protagonist: Array, adversary: Array, key: Array, config: NRMDPConfig) -> Array:
    """The action the env receives from the players' actions: the mixture (``noisy``) or the
    replacement drawn with ``key`` (``probabilistic``)."""
    if config.action_robust == "noisy":
        return mixed_action(protagonist, adversary, config.mix_alpha)
    return replaced_action(protagonist, adversary, key, config.mix_alpha)


def policy_mixture(actor_params: Any, adversary_params: Any, obs: Array, *, config: NRMDPConfig,
                   action_dim: int) -> Array:
    """The noise-free executed action (1 − α)·π(s) + α·π̄(s) in [−1, 1]."""
    protagonist = td3.policy_action(actor_params, obs, config=config, action_dim=action_dim)
    adversary = td3.policy_action(adversary_params, obs, config=config, action_dim=action_dim)
    return mixed_action(protagonist, adversary, config.mix_alpha)


def behaviour_action(actor_params: Any, adversary_params: Any, obs: Array, key: Array, *, config: NRMDPConfig,
                     action_dim: int) -> Array:
    """The executed (and stored) action from both players' noisy TD3 actions: their mixture
    (NR-MDP) or one of them, the adversary's with probability α (PR-MDP)."""
    protagonist_key, adversary_key = jax.random.split(key)
    protagonist = td3.behaviour_action(actor_params, obs, protagonist_key, config=config, action_dim=action_dim)
    adversary = td3.behaviour_action(adversary_params, obs, adversary_key, config=config, action_dim=action_dim)
    return executed_action(protagonist, adversary, jax.random.fold_in(key, 1), config)


def target_actions(state: NRMDPState, batch: Transition, key: Array, *, config: NRMDPConfig,
                   action_dim: int) -> tuple[Array, Array]:
    """Both players' smoothed target actions ã', b̃' at s'."""
    protagonist_key, adversary_key = jax.random.split(key)
    protagonist = td3.smoothed_target_action(state, batch, protagonist_key, config=config, action_dim=action_dim)
    adversary = td3.smoothed_target_action(state.replace(target_actor_params=state.target_adversary_params), batch,
                                           adversary_key, config=config, action_dim=action_dim)
    return protagonist, adversary


def target_action(state: NRMDPState, batch: Transition, key: Array, *, config: NRMDPConfig, action_dim: int) -> Array:
    """ā' = (1 − α)·ã' + α·b̃': the mixture of both players' smoothed target actions at s' (NR-MDP)."""
    return mixed_action(*target_actions(state, batch, key, config=config, action_dim=action_dim), config.mix_alpha)


def expected_targets(state: NRMDPState, batch: Transition, key: Array, *, config: NRMDPConfig,
                     action_dim: int) -> Array:
    """PR-MDP's y = r + γ (1 − terminated) [(1 − α) min_c Q_ψ̄c(s', ã') + α min_c Q_ψ̄c(s', b̃')]:
    TD3's target at each player's action, weighted by the probability that the player acts."""
    protagonist, adversary = target_actions(state, batch, key, config=config, action_dim=action_dim)
    alpha = config.mix_alpha
    return ((1.0 - alpha) * td3.critic_targets(state, batch, protagonist, config=config)
            + alpha * td3.critic_targets(state, batch, adversary, config=config))


def protagonist_loss(actor_params: Any, state: NRMDPState, obs: Array, *, config: NRMDPConfig,
                     action_dim: int) -> Array:
    """NR-MDP: −E[Q_ψ1(s, (1 − α)·π(s) + α·π̄(s))], the adversary's action held fixed; PR-MDP:
    −(1 − α)·E[Q_ψ1(s, π(s))], the protagonist's share of the expected value."""
    if config.action_robust == "probabilistic":
        return (1.0 - config.mix_alpha) * td3.actor_loss_fn(actor_params, state.critic_params, obs, config=config,
                                                            action_dim=action_dim)
    adversary = jax.lax.stop_gradient(td3.policy_action(state.adversary_params, obs, config=config,
                                                        action_dim=action_dim))
    return td3.actor_loss_fn(actor_params, state.critic_params, obs, config=config, action_dim=action_dim,
                             critic_action=lambda _, action: mixed_action(action, adversary, config.mix_alpha))


def adversary_loss(adversary_params: Any, state: NRMDPState, obs: Array, *, config: NRMDPConfig,
                   action_dim: int) -> Array:
    """NR-MDP: +E[Q_ψ1(s, (1 − α)·π(s) + α·π̄(s))], the protagonist's action held fixed: the
    adversary descends the critic the protagonist ascends. PR-MDP: +α·E[Q_ψ1(s, π̄(s))]."""
    if config.action_robust == "probabilistic":
        return -config.mix_alpha * td3.actor_loss_fn(adversary_params, state.critic_params, obs, config=config,
                                                     action_dim=action_dim)
    protagonist = jax.lax.stop_gradient(td3.policy_action(state.actor_params, obs, config=config,
                                                          action_dim=action_dim))
    return -td3.actor_loss_fn(adversary_params, state.critic_params, obs, config=config, action_dim=action_dim,
                              critic_action=lambda _, action: mixed_action(protagonist, action, config.mix_alpha))


def protagonist_step(state: NRMDPState, obs: Array, lr: Array, *, config: NRMDPConfig, action_dim: int) -> NRMDPState:
    """One Adam step of the protagonist's actor on :func:`protagonist_loss`."""
    grads = jax.grad(protagonist_loss)(state.actor_params, state, obs, config=config, action_dim=action_dim)
    params, opt_state = apply_adam(config, grads, state.actor_opt_state, state.actor_params, lr)
    return state.replace(actor_params=params, actor_opt_state=opt_state)


def adversary_step(state: NRMDPState, obs: Array, lr: Array, *, config: NRMDPConfig, action_dim: int) -> NRMDPState:
    """One Adam step of the adversary's actor on :func:`adversary_loss`."""
    grads = jax.grad(adversary_loss)(state.adversary_params, state, obs, config=config, action_dim=action_dim)
    params, opt_state = apply_adam(config, grads, state.adversary_opt_state, state.adversary_params, lr)
    return state.replace(adversary_params=params, adversary_opt_state=opt_state)


def actor_rate(config: NRMDPConfig, lr: Array) -> Array:
    """Both actors' rate from the critics' scheduled rate ``lr``: ``actor_learning_rate`` on the
    same schedule, or ``lr`` itself."""
    if config.actor_learning_rate is None:
        return lr
    return lr * (config.actor_learning_rate / config.learning_rate)


def adversary_turn(n_updates: Any, config: NRMDPConfig) -> Any:
    """Whether the actor step at critic update ``n_updates`` (counted from 1, a multiple of
    ``policy_delay``) is the adversary's: the (N + 1)-th of every N + 1 actor steps. Never with
    N = 0, where both players step."""
    if config.protagonist_steps == 0:
        return False
    return (n_updates // config.policy_delay) % (config.protagonist_steps + 1) == 0


def delayed_update(state: NRMDPState, obs: Array, lr: Array, *, config: NRMDPConfig, action_dim: int) -> NRMDPState:
    """The actor step whose turn it is (both players' with N = 0), then every target's Polyak step."""
    rate = actor_rate(config, lr)
    kw = dict(config=config, action_dim=action_dim)
    if config.protagonist_steps == 0:
        state = adversary_step(protagonist_step(state, obs, rate, **kw), obs, rate, **kw)
    else:
        state = jax.lax.cond(adversary_turn(state.n_updates, config), lambda s: adversary_step(s, obs, rate, **kw),
                             lambda s: protagonist_step(s, obs, rate, **kw), state)
    state = td3.polyak_targets(state, config=config)
    return state.replace(target_adversary_params=optax.incremental_update(
        state.adversary_params, state.target_adversary_params, config.tau))


def value_metrics(state: NRMDPState, obs: Array, *, config: NRMDPConfig, action_dim: int) -> dict[str, Array]:
    """The first critic's mean value of the protagonist acting alone (``protagonist_q``) and of the
    executed action (``mixture_q``: NR-MDP's mixture; PR-MDP's expectation
    (1 − α)·Q(s, π(s)) + α·Q(s, π̄(s))) at the batch's states: their gap is what the adversary costs."""
    critic = td3.make_critic(config)
    alone = td3.policy_action(state.actor_params, obs, config=config, action_dim=action_dim)
    alone_q = critic.apply(state.critic_params, obs, alone)[..., 0, 0].mean()
    if config.action_robust == "probabilistic":
        adversary = td3.policy_action(state.adversary_params, obs, config=config, action_dim=action_dim)
        adversary_q = critic.apply(state.critic_params, obs, adversary)[..., 0, 0].mean()
        return {"protagonist_q": alone_q, "mixture_q": (1.0 - config.mix_alpha) * alone_q + config.mix_alpha * adversary_q}
    mixture = policy_mixture(state.actor_params, state.adversary_params, obs, config=config, action_dim=action_dim)
    return {"protagonist_q": alone_q, "mixture_q": critic.apply(state.critic_params, obs, mixture)[..., 0, 0].mean()}


def update(state: NRMDPState, batch: Transition, lr: Array, *, config: NRMDPConfig,
           action_dim: int) -> tuple[NRMDPState, dict[str, Array]]:
    """One NR-MDP (PR-MDP) update: TD3's critic step at the mixed target action (toward the expected
    target), then (every ``policy_delay``-th) the actor step of the player whose turn it is and the
    targets."""
    kw = dict(config=config, action_dim=action_dim)
    targets = partial_kw(expected_targets, **kw) if config.action_robust == "probabilistic" else None
    state, metrics = td3.update(state, batch, lr, **kw, target_action=partial_kw(target_action, **kw),
                                delayed=partial_kw(delayed_update, **kw), targets=targets)
    return state, {**metrics, **value_metrics(state, batch.obs, **kw)}


def train_phase(state: NRMDPState, buffer: ReplayBuffer, progress: Array, *, n_updates: int, config: NRMDPConfig,
                action_dim: int) -> tuple[NRMDPState, dict[str, Array]]:
    """``n_updates`` NR-MDP updates in TD3's ``lax.scan``; the metrics are ``loss``, ``mean_q``,
    ``protagonist_q`` and ``mixture_q``, each the phase's mean."""
    return td3.train_phase(state, buffer, progress, n_updates=n_updates, config=config, action_dim=action_dim,
                           step=partial_kw(update, config=config, action_dim=action_dim))


# ----------------------------------------------------------------------------------------------
# The run on a JAX-native env (the fast path drives it)
# ----------------------------------------------------------------------------------------------


def native_program(env: Any, config: NRMDPConfig, total_timesteps: int, episode_physics: Any) -> RunProgram:
    """NR-MDP's run on JAX-native env ``env``: uniform actions in [−1, 1] before ``learning_starts``,
    then the mixture of both players' noisy actions; the mixture stored in [−1, 1] and rescaled to
    the env's box for the step, as on the host."""
    action_dim = env.action_dim

    def init_state(key, alpha_train, alpha_test):
        return init(key, env.obs_dim, action_dim, config)

    def behaviour(state, obs, key, step):
        return td3.warm_behaviour(key, step, action_dim, config.learning_starts, lambda noise_key: behaviour_action(
            state.actor_params, state.adversary_params, obs[None], noise_key, config=config, action_dim=action_dim)[0])

    def train(state, buffer, start, end):
        progress = progress_remaining(end, 0, total_timesteps)
        return train_phase(state, buffer, progress, n_updates=config.updates_per_phase, config=config,
                           action_dim=action_dim)

    return box_program(env, config, init_state, behaviour, train, total_timesteps, episode_physics)


native_policy = td3.native_policy  # the protagonist alone


# ----------------------------------------------------------------------------------------------
# User API
# ----------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=16)
def compiled_functions(config: NRMDPConfig, obs_dim: int, action_dim: int) -> CompiledFunctions:
    """The jitted host-side calls: the protagonist's policy, the mixed behaviour action, the
    training phase and the initialisation."""

    # Only the two actors' parameters: the smallest pytree keeps the per-env-step dispatch cheap.
    def behaviour(actor_params, adversary_params, obs, base_key, step):
        return behaviour_action(actor_params, adversary_params, obs, jax.random.fold_in(base_key, step), config=config,
                                action_dim=action_dim)

    phase = partial_kw(train_phase, n_updates=config.updates_per_phase, config=config, action_dim=action_dim)
    return CompiledFunctions(policy=jax.jit(partial_kw(td3.policy_action, config=config, action_dim=action_dim)),
                             behaviour=jax.jit(behaviour), train=jax.jit(phase, donate_argnums=0),
                             init=jax.jit(lambda key: init(key, obs_dim, action_dim, config)))


class NRMDP(td3.TD3):
    """NR-MDP with TD3 players, in Stable-Baselines3's shape.

    >>> model = NRMDP("Hopper-v5", mix_alpha=0.1)
    >>> model.learn(1_000_000)

    The arguments are :class:`~robustdrl.agents.td3.TD3`'s; ``config`` is a name in :data:`CONFIGS`
    or an :class:`NRMDPConfig` (default ``nrmdp``), and the keywords override its fields. The
    adversary's weight is the config field ``mix_alpha``: ``alpha`` is the risk penalty, refused.
    ``predict`` and ``evaluate`` use the protagonist alone.
    """

    algo = "nrmdp"
    native_program = staticmethod(native_program)
    native_policy = staticmethod(native_policy)
    display_name = "NR-MDP"
    config_class = NRMDPConfig
    named_configs = CONFIGS
    extra_metric_fields = ("mean_q", "protagonist_q", "mixture_q")

    @staticmethod
    def default_config_name(env_id: str | None) -> str:
        return "nrmdp"

    def _refuse_risk_arguments(self, alpha: Any, penalize: str, risk: Any, risk_param: Any) -> None:
        try:
            super()._refuse_risk_arguments(alpha, penalize, risk, risk_param)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{exc} ({self.display_name}'s adversary weight α is the config field mix_alpha)") from None

    def _build(self) -> None:
        action_dim = self._build_box()
        self._take(compiled_functions(self.config, self.obs_shape[0], action_dim))

    def _behaviour_action(self, obs: np.ndarray, loop: OffPolicyLoop, key: Array) -> np.ndarray:
        return np.asarray(self._sample(self.state.actor_params, self.state.adversary_params, obs, key,
                                       self.num_timesteps))

    def adversary_action(self, obs: Any) -> np.ndarray:
        """The adversary's noise-free action π̄(s) at observations ``obs`` (a batch), in the env's box
        (the trained adversary of :func:`robustdrl.perturb.action_adversary`)."""
        u = self._mean_action(self.state.adversary_params, jnp.asarray(obs, jnp.float32))  # the same actor network
        return scale_to_box(np.asarray(u), self._low, self._high)

    def mixture_action(self, obs: Any) -> np.ndarray:
        """The noise-free executed action (1 − α)·π(s) + α·π̄(s) at observations ``obs`` (a batch), in
        the env's box: the protagonist under its trained adversary."""
        if self.config.action_robust != "noisy":
            raise InvalidInputError(f"{self.display_name}'s executed action is drawn, not mixed: the adversary's "
                                    f"(adversary_action) with probability mix_alpha = {self.config.mix_alpha:g}, "
                                    f"else the protagonist's (predict)")
        u = policy_mixture(self.state.actor_params, self.state.adversary_params, jnp.asarray(obs, jnp.float32),
                           config=self.config, action_dim=self.action_dim)
        return scale_to_box(np.asarray(u), self._low, self._high)


class PRMDP(NRMDP):
    """PR-MDP with TD3 players: the adversary's action is executed with probability ``mix_alpha``
    α, the protagonist's otherwise (the module docstring's PR-MDP section).

    >>> model = PRMDP("Hopper-v5", mix_alpha=0.1)
    >>> model.learn(1_000_000)

    ``config`` is a name in :data:`PR_CONFIGS` or a :class:`PRMDPConfig` (default ``prmdp``); the
    rest is :class:`NRMDP`'s. ``predict`` and ``evaluate`` use the protagonist alone.
    """

    algo = "prmdp"
    display_name = "PR-MDP"
    config_class = PRMDPConfig
    named_configs = PR_CONFIGS

    @staticmethod
    def default_config_name(env_id: str | None) -> str:
        return "prmdp"


__all__ = ["CONFIGS", "NRMDP", "NRMDPConfig", "NRMDPState", "PRMDP", "PRMDPConfig", "PR_CONFIGS",
           "executed_action", "expected_targets", "replaced_action", "target_actions", "actor_rate", "adversary_loss", "adversary_step",
           "adversary_turn", "behaviour_action", "compiled_functions", "delayed_update", "init", "mixed_action",
           "native_policy", "native_program", "policy_mixture", "protagonist_loss", "protagonist_step",
           "target_action", "train_phase", "update", "value_metrics"]
