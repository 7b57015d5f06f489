"""Robustness beyond physics: perturbed actions and observations, as axes of the evaluation grid.

Each perturbation is a Gymnasium wrapper parametrised by one number, so that it is an axis of
:func:`robustdrl.evaluation.evaluate_robustness` (and ``robustdrl evaluate --param NAME=VALUES``,
or its other name ``--axis``) beside the physics parameters, for any policy: our agents, SB3 models,
plain callables. The axes (:data:`PERTURBATIONS`; 0 is always the unperturbed env, bit for bit):

Action perturbations (Tessler, Efroni & Mannor 2019, "Action Robust Reinforcement Learning and
Applications in Continuous Control", ICML):

- ``action_noise`` σ ≥ 0: the executed action is clip(a + σ·h·z, low, high), z ~ N(0, I), h the
  half-width (high − low)/2 of the action box, so σ is in units of the box's half-width. Box actions
  only: a Discrete action has no scale to add noise in (``action_replace_prob`` is the discrete
  analogue), so it is refused.
- ``action_replace_prob`` p ∈ [0, 1], the probabilistic action robust MDP (PR-MDP): with
  probability p the executed action is replaced by ā drawn uniformly from the action space (Box or
  Discrete). Tessler et al.'s adversary ā is a *trained* policy: that game is
  ``adversary_replace_prob``; the uniform adversary needs no training, and measures the policy
  rather than an opponent.
- ``action_mix`` α ∈ [0, 1], the noisy action robust MDP (NR-MDP): the executed action is
  (1 − α)·a + α·ā with ā uniform in the box (Box only; the trained adversary's is ``adversary_mix``).
- ``adversary_mix`` α ∈ [0, 1] and ``adversary_replace_prob`` p ∈ [0, 1]: the same two games with
  Tessler et al.'s *trained* adversary, ā = π̄(s) at the env's true observation s — the adversary an
  NR-MDP or PR-MDP agent trained beside its protagonist (:func:`action_adversary`; ``adversary=``
  of the evaluation functions, ``robustdrl evaluate --adversary RUN``). An NR-MDP or PR-MDP agent
  evaluated without one faces its own. Box actions only.

Observation perturbations (Zhang et al. 2020, "Robust Deep Reinforcement Learning against
Adversarial Perturbations on State Observations", NeurIPS: the state-adversarial MDP, SA-MDP). The
policy sees a perturbed observation; the env's state, its reward and its dynamics are untouched.

- ``obs_noise`` σ ≥ 0: s + σ·z, z ~ N(0, I), σ in the observation's own units (absolute, the same
  σ for every component; an observation normalised by the policy sees the noise through its own
  normalisation).
- ``obs_uniform`` ε ≥ 0: s + u, u uniform in [−ε, ε] per component (the observation's units).
- ``obs_attack`` ε ≥ 0: an ε-bounded (L∞) adversarial observation s̃ found by projected gradient
  descent on the agent's own networks (:func:`observation_attack`): SA-MDP's critic attack for
  agents with a critic (QR-DQN, TQC, SAC, TD3, M2TD3, RARL: minimise the critic's value of the
  action the policy takes at s̃), SA-MDP's maximal action difference (MAD) for PPO, whose actor is
  stochastic (maximise KL(π(·|s) ‖ π(·|s̃))). Only for robustdrl agents: a policy without gradients
  (an SB3 model, a callable) is refused in one line, naming ``obs_noise``.
- ``obs_attack_mad`` ε ≥ 0: the MAD attack for any robustdrl agent (the actor alone: the shift of
  the deterministic action, or the KL of PPO's and QR-DQN's action distributions). A pretrained
  model (``pretrained:NAME``) stores only its actor, so its critic cannot be attacked: use this.

Values outside these ranges, a perturbation the env's spaces cannot take and an attack on a policy
without gradients are refused in one line (:class:`~robustdrl.errors.InvalidInputError`) before any
episode runs.

Reproducibility. Every wrapper draws from its own generator, seeded at each ``reset(seed=s)`` from
``(its stream, s)`` — the evaluation resets episode ``i`` with seed ``seed + i`` at every grid point
(:mod:`robustdrl.evaluation`) — so the same call gives the same episodes, and the draws are common
random numbers along an axis: at σ = 0.1 and σ = 0.2 episode ``i`` sees the same z at the same
step, scaled. A reset without a seed goes on with the generator (a first one without a seed draws
from fresh entropy, as Gymnasium's own ``np_random`` does). Several perturbations at once apply
in the order of :data:`PERTURBATIONS` (to the action: noise, then mix, then replacement; to the
observation: noise, uniform, then the attack).

This module imports only NumPy and Gymnasium; JAX loads when an attack is built.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from robustdrl.errors import InvalidInputError


@dataclass(frozen=True)
class Perturbation:
    """One perturbation axis: its name, the valid range of its strength (inclusive), the unit of
    the strength and what it does. ``target`` is ``action`` or ``observation``; ``stream`` seeds
    its generator apart from the others'."""

    name: str
    low: float
    high: float
    unit: str
    description: str
    target: str
    stream: int

    def check(self, value: Any) -> float:
        """``value`` as a float in range, or a one-line :class:`InvalidInputError`."""
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise InvalidInputError(f"{self.name} must be a number, got {value!r}")
        number = float(value)
        if not math.isfinite(number):
            raise InvalidInputError(f"{self.name} must be a finite number, got {number}")
        if not self.low <= number <= self.high:
            raise InvalidInputError(f"{self.name}={number:g} is outside its valid range {self.range_text()}")
        return number

    def range_text(self) -> str:
        high = "inf)" if math.isinf(self.high) else f"{self.high:g}]"
        return f"[{self.low:g}, {high}" + (f" ({self.unit})" if self.unit else "")


PERTURBATIONS: dict[str, Perturbation] = {p.name: p for p in (
    Perturbation("action_noise", 0.0, math.inf, "std, in half-widths of the action box",
                 "Gaussian noise added to the action, clipped to the box (Box actions)", "action", 0x414E4F49),
    Perturbation("action_mix", 0.0, 1.0, "weight of the uniform action",
                 "NR-MDP: (1 - alpha) a + alpha u, u uniform in the box (Box actions)", "action", 0x414D4958),
    Perturbation("action_replace_prob", 0.0, 1.0, "probability",
                 "PR-MDP: the action replaced by a uniform one with this probability", "action", 0x41524550),
    Perturbation("adversary_mix", 0.0, 1.0, "weight of the adversary's action",
                 "NR-MDP: (1 - alpha) a + alpha adversary(s), a trained adversary (Box actions)", "action",
                 0x41444D58),
    Perturbation("adversary_replace_prob", 0.0, 1.0, "probability",
                 "PR-MDP: the action replaced by a trained adversary's with this probability (Box actions)",
                 "action", 0x41445250),
    Perturbation("obs_noise", 0.0, math.inf, "std, in the observation's units",
                 "Gaussian noise added to the observation the policy sees", "observation", 0x4F4E4F49),
    Perturbation("obs_uniform", 0.0, math.inf, "bound, in the observation's units",
                 "uniform noise in [-eps, eps] added to each observation component", "observation", 0x4F554E49),
    Perturbation("obs_attack", 0.0, math.inf, "L-inf bound, in the observation's units",
                 "PGD attack on the agent's critic (PPO: MAD), robustdrl agents only", "observation", 0x4F415441),
    Perturbation("obs_attack_mad", 0.0, math.inf, "L-inf bound, in the observation's units",
                 "PGD attack maximising the action's deviation (MAD), robustdrl agents only", "observation",
                 0x4F414D41),
)}

ATTACKS = ("obs_attack", "obs_attack_mad")
ADVERSARIES = ("adversary_mix", "adversary_replace_prob")


def is_perturbation(name: Any) -> bool:
    """Whether ``name`` is one of :data:`PERTURBATIONS` (not a physics parameter)."""
    return isinstance(name, str) and name in PERTURBATIONS


def perturbations_text() -> str:
    """The axes with their ranges, for error messages."""
    return ", ".join(f"{p.name} {p.range_text()}" for p in PERTURBATIONS.values())


def nominal_perturbation(name: str) -> float | None:
    """The unperturbed strength of axis ``name`` (0), or None for a name that is not a perturbation."""
    return 0.0 if is_perturbation(name) else None


def split_params(params: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """``params`` as (physics parameters, perturbations), each in the given order."""
    physics = {k: v for k, v in params.items() if not is_perturbation(k)}
    return physics, {k: v for k, v in params.items() if is_perturbation(k)}


# ----------------------------------------------------------------------------------------------
# Checks against the env and the policy
# ----------------------------------------------------------------------------------------------


def _bounded_box(space: gym.Space) -> bool:
    return (isinstance(space, gym.spaces.Box) and bool(np.all(np.isfinite(space.low)))
            and bool(np.all(np.isfinite(space.high))))


def check_space(name: str, env: gym.Env, env_id: str = "") -> None:
    """Refuse, in one line, a perturbation that ``env``'s spaces cannot take."""
    where = env_id or "this env"
    action_space, observation_space = env.action_space, env.observation_space
    if name in ("action_noise", "action_mix", *ADVERSARIES):
        if isinstance(action_space, gym.spaces.Discrete):
            raise InvalidInputError(f"{name} needs continuous (Box) actions; {where} has {action_space}: "
                                    "use action_replace_prob (a uniform action with probability p) for discrete actions")
        if not _bounded_box(action_space):
            raise InvalidInputError(f"{name} needs a bounded Box action space; {where} has {action_space}")
    elif name == "action_replace_prob":
        if not (isinstance(action_space, gym.spaces.Discrete) or _bounded_box(action_space)):
            raise InvalidInputError(f"{name} needs a Discrete or bounded Box action space; {where} has {action_space}")
    elif not isinstance(observation_space, gym.spaces.Box):
        raise InvalidInputError(f"{name} needs Box observations; {where} has {observation_space}")


def check_perturbations(axes: Mapping[str, Any], env: gym.Env, env_id: str = "", policy: Any = None,
                        adversary: Any = None) -> None:
    """Every value of every perturbation axis (``{name: values}``), the env's spaces and, for the
    attacks, the policy (:func:`check_attack`), for the trained adversaries the adversary
    (:func:`action_adversary`), before any episode runs."""
    for name, values in axes.items():
        spec = PERTURBATIONS.get(name)
        if spec is None:
            raise InvalidInputError(f"unknown perturbation {name!r}; perturbations: {perturbations_text()}")
        for value in values:
            spec.check(value)
        check_space(name, env, env_id)
        if name in ATTACKS:
            check_attack(policy, name)
        if name in ADVERSARIES:
            action_adversary(adversary, policy, name).check_fits(env, env_id)


# ----------------------------------------------------------------------------------------------
# Wrappers
# ----------------------------------------------------------------------------------------------


class _SeededPerturbation(gym.Wrapper):
    """A wrapper whose draws come from a generator seeded at every seeded reset (module docstring)."""

    perturbation: str

    def __init__(self, env: gym.Env, strength: float) -> None:
        super().__init__(env)
        self.strength = PERTURBATIONS[self.perturbation].check(strength)
        self._stream = PERTURBATIONS[self.perturbation].stream
        self.rng: np.random.Generator | None = None

    def _seed(self, seed: int | None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng([self._stream, int(seed)])
        elif self.rng is None:
            self.rng = np.random.default_rng()

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self._seed(seed)
        obs, info = self.env.reset(seed=seed, options=options)
        return self._observe(obs), info

    def step(self, action: Any) -> tuple[Any, Any, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(self._act(action))
        return self._observe(obs), reward, terminated, truncated, info

    def _act(self, action: Any) -> Any:
        return action

    def _observe(self, obs: Any) -> Any:
        return obs

    def _generator(self) -> np.random.Generator:
        if self.rng is None:  # stepped before any reset: Gymnasium forbids it, the inner env will refuse
            self._seed(None)
        assert self.rng is not None
        return self.rng


class _ActionPerturbation(_SeededPerturbation):
    def __init__(self, env: gym.Env, strength: float) -> None:
        super().__init__(env, strength)
        check_space(self.perturbation, env)

    def _uniform_action(self) -> Any:
        """ā uniform in the action space, from this wrapper's generator."""
        space, rng = self.action_space, self._generator()
        if isinstance(space, gym.spaces.Discrete):
            return np.int64(space.start + rng.integers(space.n))
        return rng.uniform(np.asarray(space.low, np.float64), np.asarray(space.high, np.float64))

    def _in_box(self, action: np.ndarray) -> np.ndarray:
        space = self.action_space
        return np.clip(action, space.low, space.high).astype(space.dtype)


class ActionNoise(_ActionPerturbation):
    """``action_noise`` σ: the executed action is clip(a + σ·h·z, low, high), z ~ N(0, I), h the
    box's half-width (Tessler et al. 2019's noise robustness, here without an adversary). σ = 0
    passes the action through untouched and draws nothing."""

    perturbation = "action_noise"

    def _act(self, action: Any) -> Any:
        if self.strength == 0.0:
            return action
        space = self.action_space
        a = np.asarray(action, np.float64).reshape(space.shape)
        half = (np.asarray(space.high, np.float64) - np.asarray(space.low, np.float64)) / 2.0
        return self._in_box(a + self.strength * half * self._generator().standard_normal(space.shape))


class ActionMix(_ActionPerturbation):
    """``action_mix`` α, the NR-MDP of Tessler et al. 2019: the executed action is
    (1 − α)·a + α·ā, ā uniform in the box (their ā is a trained adversary's: :class:`AdversaryAction`).
    α = 0 passes the action through untouched; α = 1 executes ā."""

    perturbation = "action_mix"

    def _act(self, action: Any) -> Any:
        if self.strength == 0.0:
            return action
        space = self.action_space
        uniform = self._uniform_action()
        if self.strength == 1.0:
            return np.asarray(uniform).astype(space.dtype)
        a = np.asarray(action, np.float64).reshape(space.shape)
        return self._in_box((1.0 - self.strength) * a + self.strength * uniform)


class ActionReplace(_ActionPerturbation):
    """``action_replace_prob`` p, the PR-MDP of Tessler et al. 2019: with probability p the
    executed action is ā, drawn uniformly from the action space (Box or Discrete); their ā is a
    trained adversary's (:class:`AdversaryAction`). Every step draws u ~ U[0, 1) and ā
    whether or not ā is taken, so the draws stay aligned across values of p. p = 0 passes the
    action through untouched and draws nothing; p = 1 always executes ā."""

    perturbation = "action_replace_prob"

    def _act(self, action: Any) -> Any:
        if self.strength == 0.0:
            return action
        replace = self._generator().random() < self.strength
        uniform = self._uniform_action()
        if not replace:
            return action
        return uniform if isinstance(self.action_space, gym.spaces.Discrete) else uniform.astype(self.action_space.dtype)


class AdversaryAction(_ActionPerturbation):
    """``adversary_mix`` α or ``adversary_replace_prob`` p with a trained adversary ā = π̄(s), s the
    env's true observation (before any observation perturbation): the executed action is
    (1 − α)·a + α·ā, or ā with probability p (u ~ U[0, 1) drawn every step, as ``action_replace_prob``).
    Strength 0 passes the action through untouched, draws nothing and never calls the adversary."""

    def __init__(self, env: gym.Env, strength: float, adversary: ActionAdversary, perturbation: str) -> None:
        if perturbation not in ADVERSARIES:
            raise InvalidInputError(f"unknown adversary perturbation {perturbation!r}; allowed: {', '.join(ADVERSARIES)}")
        self.perturbation = perturbation
        super().__init__(env, strength)
        self.adversary = adversary
        self._obs: Any = None

    def _observe(self, obs: Any) -> Any:
        self._obs = obs
        return obs

    def _act(self, action: Any) -> Any:
        if self.strength == 0.0:
            return action
        if self.perturbation == "adversary_replace_prob":
            if not self._generator().random() < self.strength:
                return action
            return self._in_box(self.adversary(self._obs))
        if self.strength == 1.0:
            return self._in_box(self.adversary(self._obs))
        a = np.asarray(action, np.float64).reshape(self.action_space.shape)
        return self._in_box((1.0 - self.strength) * a + self.strength * self.adversary(self._obs))


@dataclass(frozen=True)
class ActionAdversary:
    """A trained action adversary: ``act(obs batch) -> actions`` in the env's box, for observations
    of ``obs_shape`` and actions of ``action_shape``; ``name`` says whose it is."""

    act: Callable[[np.ndarray], np.ndarray]
    obs_shape: tuple[int, ...]
    action_shape: tuple[int, ...]
    name: str

    def __call__(self, obs: Any) -> np.ndarray:
        return np.asarray(self.act(np.asarray(obs, np.float32)[None]), np.float64)[0]

    def check_fits(self, env: gym.Env, env_id: str = "") -> None:
        """Refuse, in one line, an adversary whose spaces are not ``env``'s."""
        obs, act = tuple(env.observation_space.shape or ()), tuple(env.action_space.shape or ())
        if (obs, act) != (self.obs_shape, self.action_shape):
            raise InvalidInputError(f"the adversary ({self.name}) takes observations {self.obs_shape} and gives actions "
                                    f"{self.action_shape}; {env_id or 'this env'} has {obs} and {act}")


def action_adversary(source: Any = None, policy: Any = None, kind: str = "adversary_mix") -> ActionAdversary:
    """The trained adversary of ``source``: an NR-MDP or PR-MDP agent (:mod:`robustdrl.agents.nrmdp`),
    its run folder or a ``pretrained:`` name, or an :class:`ActionAdversary`; with no ``source``, the
    evaluated ``policy``'s own when it is such an agent. Anything else is refused in one line."""
    from robustdrl.agents.base import Agent

    if isinstance(source, ActionAdversary):
        return source
    if source is None:
        source = policy if hasattr(policy, "adversary_action") and isinstance(policy, Agent) else None
        if source is None:
            raise InvalidInputError(f"{kind} needs a trained action adversary: pass adversary= (evaluate --adversary "
                                    "RUN), an NR-MDP or PR-MDP agent's run folder or pretrained model, or evaluate an "
                                    "NR-MDP or PR-MDP agent, which faces its own")
    if isinstance(source, str | Path):
        source = Agent.load(source)
    if not (isinstance(source, Agent) and hasattr(source, "adversary_action")):
        what = getattr(source, "display_name", type(source).__name__)
        raise InvalidInputError(f"{kind}'s adversary must be an NR-MDP or PR-MDP agent (it acts on the action); "
                                f"got {what}")
    return ActionAdversary(source.adversary_action, tuple(source.obs_shape), tuple(source.action_space.shape),
                           f"{source.display_name} seed {source.seed}")


class _ObservationPerturbation(_SeededPerturbation):
    def __init__(self, env: gym.Env, strength: float) -> None:
        super().__init__(env, strength)
        check_space(self.perturbation, env)

    def _observe(self, obs: Any) -> Any:
        if self.strength == 0.0:
            return obs
        obs = np.asarray(obs)
        return (obs + self._offset(obs)).astype(obs.dtype)

    def _offset(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError


class ObservationNoise(_ObservationPerturbation):
    """``obs_noise`` σ: the policy sees s + σ·z, z ~ N(0, I), σ in the observation's own units
    (the SA-MDP of Zhang et al. 2020 with a random, not adversarial, perturbation). σ = 0 returns
    the observation untouched and draws nothing."""

    perturbation = "obs_noise"

    def _offset(self, obs: np.ndarray) -> np.ndarray:
        return self.strength * self._generator().standard_normal(obs.shape)


class ObservationUniform(_ObservationPerturbation):
    """``obs_uniform`` ε: the policy sees s + u, u uniform in [−ε, ε] per component (the random
    baseline of an ε-bounded SA-MDP attack, Zhang et al. 2020). ε = 0 returns the observation
    untouched and draws nothing."""

    perturbation = "obs_uniform"

    def _offset(self, obs: np.ndarray) -> np.ndarray:
        return self._generator().uniform(-self.strength, self.strength, obs.shape)


class ObservationAttack(_ObservationPerturbation):
    """``obs_attack`` / ``obs_attack_mad`` ε: the policy sees ``attack(s, ε, generator)``, an
    adversarial observation within ε of s in L∞ (:class:`Attack`, the SA-MDP of Zhang et al. 2020).
    ε = 0 returns the observation untouched, calls nothing and draws nothing."""

    def __init__(self, env: gym.Env, strength: float, attack: Attack, perturbation: str = "obs_attack") -> None:
        self.perturbation = perturbation
        super().__init__(env, strength)
        self.attack = attack

    def _observe(self, obs: Any) -> Any:
        if self.strength == 0.0:
            return obs
        return self.attack(np.asarray(obs), self.strength, self._generator())


WRAPPERS: dict[str, type[_SeededPerturbation]] = {
    "action_noise": ActionNoise, "action_mix": ActionMix, "action_replace_prob": ActionReplace,
    "obs_noise": ObservationNoise, "obs_uniform": ObservationUniform,
}


def perturb_env(env: gym.Env, perturbations: Mapping[str, float],
                attack: Attack | Mapping[str, Attack] | None = None,
                adversary: ActionAdversary | None = None) -> gym.Env:
    """``env`` wrapped with the named perturbations (``{name: strength}``), applied in the order of
    :data:`PERTURBATIONS`; a strength of 0 adds no wrapper. ``attack`` (from
    :func:`observation_attack`, or a mapping kind -> attack as :func:`attacks_for` gives) is needed
    for ``obs_attack`` and ``obs_attack_mad``, ``adversary`` (:func:`action_adversary`) for
    ``adversary_mix`` and ``adversary_replace_prob``.

    >>> env = perturb_env(make_env("Hopper-v5", torso_mass_scale=1.5), {"action_noise": 0.2})
    """
    attacks = {attack.kind: attack} if isinstance(attack, Attack) else dict(attack or {})
    for name in perturbations:
        if name not in PERTURBATIONS:
            raise InvalidInputError(f"unknown perturbation {name!r}; perturbations: {perturbations_text()}")
    # Outermost first on the action path: the wrapper made last sees the policy's action first.
    for name in reversed([n for n in PERTURBATIONS if PERTURBATIONS[n].target == "action"]):
        if name not in perturbations or PERTURBATIONS[name].check(perturbations[name]) == 0.0:
            continue
        if name in ADVERSARIES:
            if adversary is None:
                raise InvalidInputError(f"{name} needs its adversary: pass adversary=action_adversary(agent)")
            env = AdversaryAction(env, perturbations[name], adversary, name)
        else:
            env = WRAPPERS[name](env, perturbations[name])
    for name in [n for n in PERTURBATIONS if PERTURBATIONS[n].target == "observation"]:
        if name not in perturbations or PERTURBATIONS[name].check(perturbations[name]) == 0.0:
            continue
        if name in ATTACKS:
            if name not in attacks:
                raise InvalidInputError(f"{name} needs its attack: pass attack=observation_attack(agent, {name!r})")
            env = ObservationAttack(env, perturbations[name], attacks[name], name)
        else:
            env = WRAPPERS[name](env, perturbations[name])
    return env


# ----------------------------------------------------------------------------------------------
# The adversarial attack (PGD in JAX)
# ----------------------------------------------------------------------------------------------

ATTACK_STEPS = 10


@dataclass
class Attack:
    """An ε-bounded observation attack on one agent: ``attack(obs, eps, rng)`` → the perturbed
    observation (same shape and dtype, within ``eps`` of ``obs`` in every component).

    ``kind`` is ``obs_attack`` (the critic attack; PPO's is MAD) or ``obs_attack_mad``;
    ``objective`` names what is minimised (``critic`` or ``mad``); ``random_start`` says whether
    PGD starts at a uniform point of the ball (drawn from ``rng``) rather than at ``obs``."""

    kind: str
    objective: str
    params: Any
    run: Callable[..., Any]  # jitted (params, obs (N, d), start (N, d), eps) -> perturbed (N, d)
    value_fn: Callable[..., Any]  # jitted (params, obs (N, d), perturbed (N, d)) -> (N,) objective
    random_start: bool
    steps: int

    def __call__(self, obs: np.ndarray, eps: float, rng: np.random.Generator) -> np.ndarray:
        obs = np.asarray(obs)
        if eps == 0.0:
            return obs
        x = obs.astype(np.float32).reshape(1, -1)
        start = x + rng.uniform(-eps, eps, x.shape).astype(np.float32) if self.random_start else x
        found = np.asarray(self.run(self.params, x, start, np.float32(eps)), np.float64)
        delta = np.clip(found - x.astype(np.float64), -eps, eps).reshape(obs.shape)
        return (obs + delta).astype(obs.dtype)

    def batch(self, obs: np.ndarray, eps: float, start: np.ndarray | None = None) -> np.ndarray:
        """The attack on a batch of observations (N, d) at once, from ``start`` (default: the
        observations themselves); float32, for analysis and tests."""
        x = np.asarray(obs, np.float32)
        if eps == 0.0:
            return x
        begin = x if start is None else np.asarray(start, np.float32)
        return np.asarray(self.run(self.params, x, begin, np.float32(eps)))

    def value(self, obs: np.ndarray, perturbed: np.ndarray) -> np.ndarray:
        """The objective the attack minimises, per row: the critic's value at the true observation of
        the action taken at the perturbed one (``critic``), or minus the action's deviation (``mad``)."""
        return np.asarray(self.value_fn(self.params, np.asarray(obs, np.float32), np.asarray(perturbed, np.float32)))


def attacks_for(policy: Any, names: Any) -> dict[str, Attack]:
    """The attacks among ``names`` (axis or parameter names) built for ``policy``, by kind; empty
    when none is named (nothing is built, JAX is not imported)."""
    return {kind: observation_attack(policy, kind) for kind in ATTACKS if kind in set(names)}


def adversary_for(policy: Any, names: Any, adversary: Any = None) -> ActionAdversary | None:
    """The trained adversary (:func:`action_adversary`) when ``names`` (axis or parameter names)
    include ``adversary_mix`` or ``adversary_replace_prob``; None otherwise (nothing is loaded)."""
    named = [kind for kind in ADVERSARIES if kind in set(names)]
    return action_adversary(adversary, policy, named[0]) if named else None


def _algo_family(agent: Any) -> str | None:
    """Which attack ``agent`` takes: ``qrdqn``, ``soft`` (TQC, SAC), ``m2td3``, ``td3`` (TD3 and the
    agents built on it, RARL among them), ``ppo``, or None for any other policy."""
    from robustdrl.agents.base import Agent

    if not isinstance(agent, Agent):
        return None
    from robustdrl.agents.actor_critic import SoftActorCriticAgent
    from robustdrl.agents.m2td3 import M2TD3
    from robustdrl.agents.ppo import PPO
    from robustdrl.agents.qrdqn import QRDQN
    from robustdrl.agents.td3 import TD3

    for cls, family in ((QRDQN, "qrdqn"), (SoftActorCriticAgent, "soft"), (M2TD3, "m2td3"), (TD3, "td3"),
                        (PPO, "ppo")):
        if isinstance(agent, cls):
            return family
    return None


def _critic_untrained(agent: Any) -> bool:
    """An actor-critic whose critics never took a gradient step: a pretrained model (only its actor
    is stored; the critics are freshly initialised) or an agent that never learned."""
    return int(np.asarray(agent.state.n_updates)) == 0


def check_attack(policy: Any, kind: str = "obs_attack") -> str:
    """The attack's objective for ``policy`` (``critic`` or ``mad``), or a one-line refusal: a
    policy without gradients (not a robustdrl agent), or a critic attack on an actor-critic whose
    critics are untrained (a pretrained model stores only its actor)."""
    family = _algo_family(policy)
    if family is None:
        what = type(policy).__name__ if policy is not None else "no policy"
        raise InvalidInputError(f"{kind} needs one of robustdrl's agents (it follows the gradients of their "
                                f"networks); this policy ({what}) has none: use obs_noise or obs_uniform instead")
    if kind == "obs_attack_mad" or family == "ppo":
        return "mad"
    if family != "qrdqn" and _critic_untrained(policy):
        raise InvalidInputError(f"obs_attack minimises {policy.display_name}'s critic, and this agent's critics are "
                                "untrained (a pretrained model stores only its actor; or it never learned): use "
                                "obs_attack_mad (the action-deviation attack on the actor) or a run folder")
    return "critic"


def observation_attack(agent: Any, kind: str = "obs_attack", steps: int = ATTACK_STEPS) -> Attack:
    """The ε-bounded L∞ attack on ``agent``'s observations, by projected gradient descent (PGD) in JAX.

    SA-MDP's attacks (Zhang et al. 2020, "Robust Deep Reinforcement Learning against Adversarial
    Perturbations on State Observations", §6 and appendix): ``steps`` signed-gradient steps of fixed
    size ε/``steps`` (their critic attack's step), each followed by the projection onto
    [s − ε, s + ε]; the iterate with the lowest objective, the start included, is returned (so the
    attack never does worse than its start).

    ``kind="obs_attack"``, the critic attack (Pattanaik et al. 2018's, as SA-MDP runs it), starts at
    s and minimises the critic's value at the true observation s of the action the policy takes at
    the perturbed one s̃:

    - TQC, SAC: the mean over critics and atoms of Z(s, π(s̃)), π the deterministic actor tanh(μ);
    - TD3 and the agents built on it (RARL's and NR-MDP's protagonist): the mean of the twin
      critics Q_c(s, μ(s̃));
    - M2TD3: the same with its ω-conditioned critics at the nominal physics (each parameter's
      nominal value, clipped into the agent's uncertainty set);
    - QR-DQN: the mean over quantiles of θ(s, a(s̃)), a(s̃) the greedy action on the policy's
      ranking (ξ_α with the test α). The greedy action is piecewise constant in s̃, so the gradient
      follows the cross-entropy of the policy's softmax toward the action the critic values least
      at s (Pattanaik et al.'s targeted loss); iterates are kept by the true objective.
    - PPO (a stochastic actor): MAD, as ``obs_attack_mad``.

    ``kind="obs_attack_mad"``, maximal action difference, starts at a uniform point of the ball
    (drawn from the episode's generator: a zero deviation has a zero gradient) and maximises the
    deviation of the policy at s̃ from the policy at s: KL(π(·|s) ‖ π(·|s̃)) for PPO (categorical, or
    Gaussian with the state-independent std: Σ (μ − μ̃)² / 2σ²) and for QR-DQN (the softmax of its
    ranking), the squared L2 distance of the deterministic actions in [−1, 1] units otherwise.

    Refused in one line (:func:`check_attack`) for a policy that is not one of our agents, and the
    critic attack for an actor-critic whose critics are untrained (a pretrained model).
    """
    import jax
    import jax.numpy as jnp

    if kind not in ATTACKS:
        raise InvalidInputError(f"unknown attack {kind!r}; attacks: {', '.join(ATTACKS)}")
    if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 1:
        raise InvalidInputError(f"attack steps must be an integer >= 1, got {steps!r}")
    objective = check_attack(agent, kind)
    family = _algo_family(agent)
    params, value, surrogate = _objective(agent, family, objective)
    n_steps = int(steps)

    def run(params, obs, start, eps):
        lo, hi = obs - eps, obs + eps
        step = eps / n_steps
        grad = jax.grad(lambda x: jnp.sum(surrogate(params, obs, x)))

        def body(_, carry):
            x, best_x, best_v = carry
            x = jnp.clip(x - step * jnp.sign(grad(x)), lo, hi)
            v = value(params, obs, x)
            better = v <= best_v  # ties move on: a piecewise-constant objective (QR-DQN) keeps descending
            return x, jnp.where(better[:, None], x, best_x), jnp.where(better, v, best_v)

        x0 = jnp.clip(start, lo, hi)
        _, best_x, _ = jax.lax.fori_loop(0, n_steps, body, (x0, x0, value(params, obs, x0)))
        return best_x

    return Attack(kind, objective, params, jax.jit(run), jax.jit(value), objective == "mad", n_steps)


def _objective(agent: Any, family: str | None, objective: str) -> tuple[Any, Callable, Callable]:
    """(params, value(params, s, s̃) → (N,) to minimise, surrogate(params, s, s̃) → (N,) whose
    gradient in s̃ PGD follows) for ``agent``."""
    import jax
    import jax.numpy as jnp

    if family == "qrdqn":
        from robustdrl.agents.qrdqn import make_network
        from robustdrl.risk import risk_value

        net, risk = make_network(agent.config, agent.n_actions), agent.config.risk

        def scores(p, x):
            return risk_value(net.apply(p[0], x), p[1], risk)  # (N, A): the policy's ranking

        params = (agent.state.params, agent.state.risk.alpha_test)
        if objective == "mad":
            def mad(p, s, x):
                return -_categorical_kl(scores(p, s), scores(p, x))
            return params, mad, mad

        def value(p, s, x):
            q = net.apply(p[0], s).mean(-1)  # (N, A): the critic's mean value at the true s
            chosen = jnp.argmax(scores(p, x), axis=-1)
            return jnp.take_along_axis(q, chosen[:, None], axis=-1)[:, 0]

        def surrogate(p, s, x):
            worst = jnp.argmin(jax.lax.stop_gradient(net.apply(p[0], s).mean(-1)), axis=-1)
            log_p = jax.nn.log_softmax(scores(p, x), axis=-1)
            return -jnp.take_along_axis(log_p, worst[:, None], axis=-1)[:, 0]

        return params, value, surrogate

    if family == "ppo":
        from robustdrl.agents.ppo import make_network
        from robustdrl.networks import ActorCritic
        from robustdrl.normalization import policy_obs

        config, continuous = agent.config, agent.continuous
        net = make_network(config, agent.action_dim, continuous)

        def dist(p, x):
            return net.apply(p[0], policy_obs(p[1], x, config), method=ActorCritic.policy)

        def kl_loss(p, s, x):
            (loc_s, log_std), (loc_x, _) = dist(p, s), dist(p, x)
            if continuous:
                return -0.5 * jnp.sum(((loc_s - loc_x) * jnp.exp(-log_std)) ** 2, axis=-1)
            return -_categorical_kl(loc_s, loc_x)

        return (agent.state.params, agent.state.obs_stats), kl_loss, kl_loss

    actor, critic, params = _actor_critic(agent, family)
    if objective == "mad":
        def deviation(p, s, x):
            return -jnp.sum((actor(p, x) - actor(p, s)) ** 2, axis=-1)
        return params, deviation, deviation

    def critic_value(p, s, x):
        return critic(p, s, actor(p, x))

    return params, critic_value, critic_value


def _categorical_kl(logits_p: Any, logits_q: Any) -> Any:
    import jax
    import jax.numpy as jnp

    log_p, log_q = jax.nn.log_softmax(logits_p, axis=-1), jax.nn.log_softmax(logits_q, axis=-1)
    return jnp.sum(jnp.exp(log_p) * (log_p - log_q), axis=-1)


def _actor_critic(agent: Any, family: str | None) -> tuple[Callable, Callable, Any]:
    """(actor(params, x) → actions in [−1, 1], critic(params, s, a) → (N,) mean value, params)."""
    import jax.numpy as jnp

    state = agent.state
    if family == "soft":
        from robustdrl.agents.actor_critic import deterministic_action, make_critic

        config, dim, net = agent.config, agent.action_dim, make_critic(agent.config, agent.head)

        def actor(p, x):
            return deterministic_action(p[0], x, config=config, action_dim=dim)

        def critic(p, s, a):
            return net.apply(p[1], s, a).mean(axis=(-2, -1))  # (N, C, M) -> (N,)

        return actor, critic, (state.actor_params, state.critic_params)

    from robustdrl.agents import td3

    config, dim, net = agent.config, agent.action_dim, td3.make_critic(agent.config)

    def td3_actor(p, x):
        return td3.policy_action(p[0], x, config=config, action_dim=dim)

    if family == "m2td3":
        omega = jnp.asarray(_nominal_omega(agent), jnp.float32)

        def omega_critic(p, s, a):
            return net.apply(p[1], s, jnp.concatenate([a, jnp.broadcast_to(omega, (a.shape[0], omega.shape[0]))], -1)
                             ).mean(axis=(-2, -1))

        return td3_actor, omega_critic, (state.actor_params, state.critic_params)

    def td3_critic(p, s, a):
        return net.apply(p[1], s, a).mean(axis=(-2, -1))

    return td3_actor, td3_critic, (state.actor_params, state.critic_params)


def _nominal_omega(agent: Any) -> np.ndarray:
    """M2TD3's ω for the attack's critic: each parameter's nominal value, clipped into Ω."""
    from robustdrl.envs.params import nominal_value

    box = agent.box
    values = []
    for name, low, high in zip(box.names, box.low, box.high, strict=True):
        nominal = agent.env_params.get(name, nominal_value(agent.env_id or "", name))
        values.append(min(max(float(nominal if nominal is not None else (low + high) / 2), low), high))
    return np.asarray(values, np.float32)


__all__ = [
    "ADVERSARIES", "ActionAdversary", "AdversaryAction", "action_adversary", "adversary_for", "ATTACKS", "ATTACK_STEPS", "ActionMix", "ActionNoise", "ActionReplace", "Attack", "ObservationAttack", "attacks_for",
    "ObservationNoise", "ObservationUniform", "PERTURBATIONS", "Perturbation", "check_attack", "check_perturbations",
    "check_space", "is_perturbation", "nominal_perturbation", "observation_attack", "perturb_env",
    "perturbations_text", "split_params",
]
