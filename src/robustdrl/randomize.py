"""Domain randomisation: training physics drawn afresh for every episode.

The standard robust-RL baseline (Tobin et al. 2017; RRLS's domain-randomisation wrapper): instead
of a risk-averse objective at nominal physics, train over a distribution of physics. A
:class:`Randomization` names, for each perturbable parameter, a box ``low:high`` (uniform) or a
list of values (uniform over the list); the other parameters stay at the run's ``env_params``. A
named uncertainty set (``hopper-2d``, :data:`robustdrl.envs.params.UNCERTAINTY_SETS`) stands for
a box per parameter of the set: every parameter drawn uniformly within its bounds each episode, the
field's "DR over the set" baseline (Tanabe et al. 2022).

Episode ``k`` of env ``i`` of a run with seed ``s`` uses the draw of
``fold_in(fold_in(fold_in(PRNGKey(s), STREAM), i), k)``: a pure function of the seed and the
episode's index, so the same seed gives the same physics sequence on the host loop (Gymnasium envs,
:class:`RandomizedEnv`) and on the fast path (JAX-native envs, drawn inside the compiled program),
and a resumed run goes on with the draws of an uninterrupted one. Evaluation is unaffected: the
robustness grid is the same as for every other agent.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np

from robustdrl.envs.params import UNCERTAINTY_SETS, ParamFamily, get_uncertainty_set, uncertainty_sets
from robustdrl.errors import InvalidInputError
from robustdrl.validation import show

STREAM = 0x52414E44  # "RAND": the randomisation's own random stream, apart from the agent's
MAX_CHOICES = 10_000


@dataclass(frozen=True)
class Randomization:
    """Per parameter, a box ``(low, high)`` or a tuple of values; in the order given."""

    boxes: tuple[tuple[str, float, float], ...] = ()
    choices: tuple[tuple[str, tuple[float, ...]], ...] = ()

    @property
    def names(self) -> list[str]:
        return [name for name, _, _ in self.boxes] + [name for name, _ in self.choices]

    def __bool__(self) -> bool:
        return bool(self.boxes or self.choices)

    def to_json(self) -> dict[str, Any]:
        """``{name: [low, high]}`` for a box, ``{name: {"values": [...]}}`` for a list."""
        data: dict[str, Any] = {name: [low, high] for name, low, high in self.boxes}
        data.update({name: {"values": list(values)} for name, values in self.choices})
        return data

    def describe(self) -> str:
        parts = [f"{name}={low:g}:{high:g}" for name, low, high in self.boxes]
        parts += [f"{name}={','.join(f'{v:g}' for v in values)}" for name, values in self.choices]
        return " ".join(parts)


def _spec_text(name: str, spec: Any) -> str:
    shown = show(name).strip("'\"") if isinstance(name, str) else show(name)
    return f"--randomize {shown}={show(spec)}" if isinstance(spec, str) else f"randomize {shown}: {show(spec)}"


def _number(text: Any, name: str, spec: Any) -> float:
    try:
        value = float(text)
    except (TypeError, ValueError):
        value = math.nan
    if isinstance(text, bool) or not math.isfinite(value):
        raise InvalidInputError(f"{_spec_text(name, spec)}: bounds and values must be finite numbers, "
                                "e.g. pole_length=0.5:2.0 (a box) or pole_length=0.5,1,2 (a list)")
    return value


def _one_parameter(name: str, spec: Any, family: ParamFamily | None, env_id: str) -> tuple[str, Any]:
    """``("box", (low, high))`` or ``("choices", values)``, every number checked against the parameter's range."""
    if isinstance(spec, str):
        text = spec.strip()
        if ":" in text:
            parts = text.split(":")
            if len(parts) != 2:
                raise InvalidInputError(f"{_spec_text(name, spec)}: a box is low:high, e.g. pole_length=0.5:2.0")
            kind, numbers = "box", [_number(p, name, spec) for p in parts]
        else:
            kind, numbers = "choices", [_number(p, name, spec) for p in text.split(",")]
    elif isinstance(spec, Sequence) and len(spec) == 2:
        kind, numbers = "box", [_number(p, name, spec) for p in spec]
    elif isinstance(spec, Mapping) and set(spec) == {"values"} and isinstance(spec["values"], Sequence) \
            and not isinstance(spec["values"], str):
        kind, numbers = "choices", [_number(p, name, spec) for p in spec["values"]]
    else:
        raise InvalidInputError(f"{_spec_text(name, spec)}: expected low:high or v1,v2,... (in a file: "
                                "[low, high] or {values: [v1, v2, ...]})")
    checked = numbers if family is None else [family.validate({name: v}, env_id)[name] for v in numbers]
    if kind == "box":
        low, high = checked
        if not low < high:
            raise InvalidInputError(f"{_spec_text(name, spec)}: a box needs low < high, got {low:g}:{high:g}")
        return kind, (low, high)
    if not 1 <= len(checked) <= MAX_CHOICES:
        raise InvalidInputError(f"{_spec_text(name, spec)}: a list needs 1 to {MAX_CHOICES} values")
    return kind, tuple(checked)


def set_boxes(set_name: str, family: ParamFamily | None, env_id: str) -> dict[str, list[float]]:
    """``{parameter: [low, high]}`` of the named uncertainty set, checked against ``env_id``'s
    parameters (without a family, only the name is checked)."""
    chosen = get_uncertainty_set(set_name, env_id or None)
    if family is not None:
        chosen.check(family, env_id)
    return {name: [low, high] for name, low, high in chosen.bounds}


def _cli_items(spec: Sequence[Any], family: ParamFamily | None, env_id: str) -> dict[str, Any]:
    """The CLI's ``["name=low:high", "SET-NAME", ...]`` as ``{name: spec}``."""
    items: dict[str, Any] = {}
    for item in spec:
        if isinstance(item, str) and "=" not in item and item.strip() in UNCERTAINTY_SETS:
            parts = set_boxes(item.strip(), family, env_id).items()
        elif isinstance(item, str) and "=" in item:
            parts = [tuple(part.strip() for part in item.split("=", 1))]
        else:
            sets = ", ".join(s.name for s in uncertainty_sets(env_id)) if env_id else ", ".join(UNCERTAINTY_SETS)
            raise InvalidInputError(f"--randomize expects NAME=LOW:HIGH, NAME=V1,V2,... or an uncertainty set's "
                                    f"name (e.g. pole_length=0.5:2.0; sets: {sets or 'none'}), got {show(item)}")
        for name, value in parts:
            if name in items:
                raise InvalidInputError(f"--randomize names {show(name)} twice")
            items[name] = value
    return items


def make_randomization(spec: Randomization | Mapping[str, Any] | Sequence[str] | str | None,
                       family: ParamFamily | None, env_id: str = "") -> Randomization:
    """A checked :class:`Randomization` from ``{name: "low:high" | "v1,v2" | [low, high] |
    {"values": [...]}}``, from the CLI's ``["name=low:high", ...]``, from a named uncertainty set
    (``"hopper-2d"``, also among the CLI's items), or an existing one (rechecked). Names and values
    are checked against ``family``'s parameters; without a family (an agent loaded without its env,
    which will not train) only the form is."""
    if spec is None:
        return Randomization()
    if isinstance(spec, Randomization):
        spec = spec.to_json()
    if isinstance(spec, str):
        spec = [spec]
    if not isinstance(spec, Mapping):
        spec = _cli_items(spec, family, env_id)
    boxes, choices = [], []
    for name, value in spec.items():
        if not isinstance(name, str) or not name or len(name) > 100:
            raise InvalidInputError(f"randomize: parameter names must be short strings, got {show(name)}")
        kind, data = _one_parameter(name, value, family, env_id)
        if kind == "box":
            boxes.append((name, *data))
        else:
            choices.append((name, data))
    return Randomization(tuple(boxes), tuple(choices))


def episode_key_from(agent_key: jax.Array, env_index: Any, episode: Any) -> jax.Array:
    """The key of episode ``episode`` of env ``env_index`` of the run whose key is ``agent_key``
    (``PRNGKey(seed)``; traceable)."""
    key = jax.random.fold_in(agent_key, STREAM)
    return jax.random.fold_in(jax.random.fold_in(key, env_index), episode)


def episode_key(seed: Any, env_index: Any, episode: Any) -> jax.Array:
    """The key of episode ``episode`` of env ``env_index`` of a run with ``seed`` (traceable)."""
    return episode_key_from(jax.random.PRNGKey(seed), env_index, episode)


def draw(randomization: Randomization, key: jax.Array) -> dict[str, jax.Array]:
    """One draw of every randomised parameter (float32 scalars; pure, jit/vmap friendly)."""
    values: dict[str, jax.Array] = {}
    for index, (name, low, high) in enumerate(randomization.boxes):
        values[name] = jax.random.uniform(jax.random.fold_in(key, index), (), jnp.float32, low, high)
    offset = len(randomization.boxes)
    for index, (name, options) in enumerate(randomization.choices):
        pick = jax.random.randint(jax.random.fold_in(key, offset + index), (), 0, len(options))
        values[name] = jnp.asarray(options, jnp.float32)[pick]
    return values


_DRAW = jax.jit(draw, static_argnums=0)


def host_draw(randomization: Randomization, seed: int, env_index: int, episode: int) -> dict[str, float]:
    """:func:`draw` for one episode, as Python floats (for a Gymnasium env's ``set_params``)."""
    values = _DRAW(randomization, episode_key(seed, env_index, episode))
    bounds = {name: (low, high) for name, low, high in randomization.boxes}
    # float32 draws, kept inside the box as given (its bounds need not be float32 numbers)
    return {name: min(max(float(np.float32(value)), bounds[name][0]), bounds[name][1]) if name in bounds
            else float(np.float32(value)) for name, value in values.items()}


@dataclass(frozen=True)
class EpisodePhysics:
    """The training physics of each episode: the run's constant physics, or, with domain
    randomisation, a draw per episode inside the compiled program (the draws of the module
    docstring), carried in the loop's state as ``(agent key, physics, episodes started)`` per env. Without randomisation that state is None
    and the program is exactly the one of constant physics."""

    env: Any  # a robustdrl.envs.native.NativeEnv
    randomization: Randomization = Randomization()
    base: tuple[tuple[str, float], ...] = ()  # user-facing values besides the randomised ones

    def _physics(self, drawn: dict[str, jax.Array]) -> dict[str, jax.Array]:
        values = {**self.env.family.defaults(), **dict(self.base), **drawn}
        return {k: jnp.asarray(v, jnp.float32) for k, v in self.env.family.physics(values).items()}

    def with_values(self, values: dict[str, Any]) -> dict[str, jax.Array]:
        """The physics with the user-facing ``values`` (traced or not) over the run's own."""
        return self._physics(values)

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


class RandomizedEnv(gym.Wrapper):
    """A :class:`robustdrl.envs.PerturbableEnv` whose randomised parameters are redrawn at every reset.

    ``randomized_episodes`` counts the resets so far: it is saved in a checkpoint (with the other wrappers'
    counters) and :meth:`reapply` restores the current episode's physics after a restore.
    """

    def __init__(self, env: gym.Env, randomization: Randomization, seed: int, env_index: int = 0) -> None:
        super().__init__(env)
        self.randomization, self.seed, self.env_index = randomization, int(seed), int(env_index)
        self.randomized_episodes = 0
        self.current: dict[str, float] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
        self.current = host_draw(self.randomization, self.seed, self.env_index, self.randomized_episodes)
        self.randomized_episodes += 1
        self.env.set_params(**self.current)
        return self.env.reset(seed=seed, options=options)

    def reapply(self) -> None:
        """Set the physics of the episode in progress again (after its state was restored)."""
        if self.randomized_episodes:
            self.current = host_draw(self.randomization, self.seed, self.env_index, self.randomized_episodes - 1)
            self.env.set_params(**self.current)


def uncertainty_box(spec: Any, family: ParamFamily | None, env_id: str = "") -> Randomization:
    """The box an adversarial trainer (M2TD3, RARL) chooses physics in: a named uncertainty set
    (``"hopper-2d"``) or boxes ``"NAME=LOW:HIGH NAME=LOW:HIGH"`` (whitespace-separated), every bound
    checked against ``family``'s parameters (without a family, only the form)."""
    if not isinstance(spec, str) or not spec.strip():
        sets = ", ".join(s.name for s in uncertainty_sets(env_id)) if env_id else ", ".join(UNCERTAINTY_SETS)
        raise InvalidInputError(f"this algorithm trains over an uncertainty set: give --uncertainty with a set's name "
                                f"(for {env_id or 'this env'}: {sets or 'none'}) or NAME=LOW:HIGH boxes, got {show(spec)}")
    for item in spec.split():
        if "=" not in item:
            get_uncertainty_set(item, env_id or None)  # a one-line error naming the known sets
    box = make_randomization(spec.split(), family, env_id)
    if box.choices:
        raise InvalidInputError(f"--uncertainty {show(spec)}: every parameter needs a box LOW:HIGH, not a list of values")
    return box


class ChosenPhysicsEnv(gym.Wrapper):
    """A :class:`robustdrl.envs.PerturbableEnv` whose physics the training agent chooses inside a box
    (M2TD3 once per episode, RARL's adversary every step). ``chosen_params`` is saved in a checkpoint
    with the other wrappers' fields; :meth:`reapply` sets it again after a restore."""

    def __init__(self, env: gym.Env, box: Randomization) -> None:
        super().__init__(env)
        self.box = box
        self.bounds = {name: (low, high) for name, low, high in box.boxes}
        self.chosen_params: dict[str, float] = {}

    def choose(self, values: Mapping[str, float]) -> None:
        """Set the box's parameters to ``values`` (each inside its bounds) for the next steps."""
        chosen = {name: float(values[name]) for name in self.bounds}
        for name, value in chosen.items():
            low, high = self.bounds[name]
            if not low <= value <= high:
                raise ValueError(f"{name}={value!r} is outside the uncertainty box [{low:g}, {high:g}]")
        self.chosen_params = chosen
        self.env.set_params(**chosen)

    def get_params(self) -> dict[str, float]:
        """The current value of every perturbable parameter (as the wrapped env's)."""
        return self.env.get_params()

    def reapply(self) -> None:
        """Set the chosen physics again (after the wrapper's fields were restored)."""
        if self.chosen_params:
            self.env.set_params(**self.chosen_params)


__all__ = ["ChosenPhysicsEnv", "EpisodePhysics", "RandomizedEnv", "Randomization", "draw", "episode_key", "episode_key_from", "host_draw",
           "make_randomization", "uncertainty_box"]
