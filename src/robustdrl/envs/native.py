"""JAX-native perturbable CartPole, Acrobot and Pendulum: pure functions that jit, vmap and scan.

They reproduce Gymnasium's ``CartPole-v1``, ``Acrobot-v1`` and ``Pendulum-v1`` step for step (same
equations, integrators, termination and time limits; float32 instead of float64), with the same
user-facing parameters, units and validation as the Gymnasium wrappers: both read the one
definition in :mod:`robustdrl.envs.params`. gymnax was not enough here: its ``step`` folds the time
limit into ``done`` and auto-resets, which hides the true final observation and the difference
between ``terminated`` and ``truncated`` that the TD target needs.

An env is a :class:`NativeEnv`: ``reset(key, physics) -> (state, obs)`` and
``step(state, action, physics) -> (state, obs, reward, terminated, truncated)``, where ``physics``
is a dict of float32 scalars (vmap over it to evaluate a grid of perturbed dynamics at once).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct
from jax import Array

from robustdrl.envs.params import ACROBOT, CARTPOLE, PENDULUM, ParamFamily
from robustdrl.errors import InvalidInputError


@struct.dataclass
class EnvState:
    physical: Array  # the simulator's state vector
    time: Array  # steps taken in this episode, int32


@dataclass(frozen=True)
class NativeEnv:
    """A JAX-native environment with perturbable physics (see module docstring)."""

    env_id: str
    family: ParamFamily
    obs_dim: int
    max_episode_steps: int
    n_actions: int | None  # discrete envs
    action_low: float | None = None  # continuous envs (one action dimension)
    action_high: float | None = None
    _reset: Callable[[Array], Array] | None = None
    _dynamics: Callable[[Array, Array, dict], tuple[Array, Array, Array]] | None = None
    _observe: Callable[[Array], Array] | None = None

    @property
    def discrete(self) -> bool:
        return self.n_actions is not None

    @property
    def action_dim(self) -> int:
        return 1

    def physics(self, **params: Any) -> dict[str, Array]:
        """Validated physics for the given user-facing parameters (others at their defaults)."""
        values = self.family.defaults()
        values.update(self.family.validate(params, self.env_id))
        return {k: jnp.float32(v) for k, v in self.family.physics(values).items()}

    def physics_grid(self, param: str, values: list[float], **fixed: Any) -> dict[str, Array]:
        """Physics dicts stacked along a leading axis, one per value of ``param``."""
        grids = [self.physics(**{**fixed, param: v}) for v in values]
        return jax.tree.map(lambda *xs: jnp.stack(xs), *grids)

    def reset(self, key: Array, physics: dict[str, Array] | None = None) -> tuple[EnvState, Array]:
        physical = self._reset(key)
        return EnvState(physical, jnp.int32(0)), self._observe(physical)

    def step(self, state: EnvState, action: Array, physics: dict[str, Array]
             ) -> tuple[EnvState, Array, Array, Array, Array]:
        physical, reward, terminated = self._dynamics(state.physical, action, physics)
        time = state.time + 1
        truncated = time >= self.max_episode_steps  # Gymnasium's TimeLimit
        return EnvState(physical, time), self._observe(physical), reward, terminated, truncated


# ----------------------------------------------------------------------------------------------
# CartPole-v1 (Gymnasium's classic_control/cartpole.py, Euler integrator)
# ----------------------------------------------------------------------------------------------

CARTPOLE_TAU = 0.02
CARTPOLE_X_THRESHOLD = 2.4
CARTPOLE_THETA_THRESHOLD = 12 * 2 * math.pi / 360


def cartpole_reset(key: Array) -> Array:
    return jax.random.uniform(key, (4,), jnp.float32, -0.05, 0.05)


def cartpole_dynamics(s: Array, action: Array, p: dict) -> tuple[Array, Array, Array]:
    x, x_dot, theta, theta_dot = s
    force = jnp.where(action == 1, p["force_mag"], -p["force_mag"])
    costheta, sintheta = jnp.cos(theta), jnp.sin(theta)
    temp = (force + p["polemass_length"] * theta_dot**2 * sintheta) / p["total_mass"]
    thetaacc = (p["gravity"] * sintheta - costheta * temp) / (
        p["length"] * (4.0 / 3.0 - p["masspole"] * costheta**2 / p["total_mass"])
    )
    xacc = temp - p["polemass_length"] * thetaacc * costheta / p["total_mass"]
    new = jnp.stack([
        x + CARTPOLE_TAU * x_dot, x_dot + CARTPOLE_TAU * xacc,
        theta + CARTPOLE_TAU * theta_dot, theta_dot + CARTPOLE_TAU * thetaacc,
    ])
    terminated = (jnp.abs(new[0]) > CARTPOLE_X_THRESHOLD) | (jnp.abs(new[2]) > CARTPOLE_THETA_THRESHOLD)
    return new, jnp.float32(1.0), terminated


# ----------------------------------------------------------------------------------------------
# Acrobot-v1 (Gymnasium's classic_control/acrobot.py, "book" dynamics, one RK4 step of 0.2 s)
# ----------------------------------------------------------------------------------------------

ACROBOT_DT = 0.2
ACROBOT_MAX_VEL_1 = 4 * math.pi
ACROBOT_MAX_VEL_2 = 9 * math.pi
ACROBOT_TORQUES = (-1.0, 0.0, 1.0)
ACROBOT_COM_POS = 0.5  # both links' centre of mass, fixed in Gymnasium
ACROBOT_MOI = 1.0


def acrobot_reset(key: Array) -> Array:
    return jax.random.uniform(key, (4,), jnp.float32, -0.1, 0.1)


def acrobot_observe(s: Array) -> Array:
    return jnp.stack([jnp.cos(s[0]), jnp.sin(s[0]), jnp.cos(s[1]), jnp.sin(s[1]), s[2], s[3]])


def acrobot_derivatives(s: Array, torque: Array, p: dict) -> Array:
    m1, m2, l1 = p["LINK_MASS_1"], p["LINK_MASS_2"], p["LINK_LENGTH_1"]
    lc1 = lc2 = ACROBOT_COM_POS
    i1 = i2 = ACROBOT_MOI
    g = 9.8
    theta1, theta2, dtheta1, dtheta2 = s
    d1 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * jnp.cos(theta2)) + i1 + i2
    d2 = m2 * (lc2**2 + l1 * lc2 * jnp.cos(theta2)) + i2
    phi2 = m2 * lc2 * g * jnp.cos(theta1 + theta2 - math.pi / 2.0)
    phi1 = (
        -m2 * l1 * lc2 * dtheta2**2 * jnp.sin(theta2)
        - 2 * m2 * l1 * lc2 * dtheta2 * dtheta1 * jnp.sin(theta2)
        + (m1 * lc1 + m2 * l1) * g * jnp.cos(theta1 - math.pi / 2)
        + phi2
    )
    ddtheta2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * dtheta1**2 * jnp.sin(theta2) - phi2) / (
        m2 * lc2**2 + i2 - d2**2 / d1
    )
    ddtheta1 = -(d2 * ddtheta2 + phi1) / d1
    return jnp.stack([dtheta1, dtheta2, ddtheta1, ddtheta2])


def wrap_angle(x: Array) -> Array:
    """Gymnasium's ``wrap(x, -π, π)``: shift by whole turns into [−π, π]."""
    diff = 2 * math.pi
    return jnp.where(x > math.pi, x - diff * jnp.ceil((x - math.pi) / diff),
                     jnp.where(x < -math.pi, x + diff * jnp.ceil((-math.pi - x) / diff), x))


def acrobot_dynamics(s: Array, action: Array, p: dict) -> tuple[Array, Array, Array]:
    torque = jnp.asarray(ACROBOT_TORQUES, jnp.float32)[action]
    dt, dt2 = ACROBOT_DT, ACROBOT_DT / 2
    k1 = acrobot_derivatives(s, torque, p)
    k2 = acrobot_derivatives(s + dt2 * k1, torque, p)
    k3 = acrobot_derivatives(s + dt2 * k2, torque, p)
    k4 = acrobot_derivatives(s + dt * k3, torque, p)
    ns = s + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    ns = jnp.stack([
        wrap_angle(ns[0]), wrap_angle(ns[1]),
        jnp.clip(ns[2], -ACROBOT_MAX_VEL_1, ACROBOT_MAX_VEL_1), jnp.clip(ns[3], -ACROBOT_MAX_VEL_2, ACROBOT_MAX_VEL_2),
    ])
    terminated = -jnp.cos(ns[0]) - jnp.cos(ns[1] + ns[0]) > 1.0
    reward = jnp.where(terminated, 0.0, -1.0).astype(jnp.float32)
    return ns, reward, terminated


# ----------------------------------------------------------------------------------------------
# Pendulum-v1 (Gymnasium's classic_control/pendulum.py)
# ----------------------------------------------------------------------------------------------

PENDULUM_DT = 0.05
PENDULUM_MAX_SPEED = 8.0
PENDULUM_MAX_TORQUE = 2.0


def pendulum_reset(key: Array) -> Array:
    return jax.random.uniform(key, (2,), jnp.float32, -1.0, 1.0) * jnp.asarray([math.pi, 1.0], jnp.float32)


def pendulum_observe(s: Array) -> Array:
    return jnp.stack([jnp.cos(s[0]), jnp.sin(s[0]), s[1]])


def pendulum_dynamics(s: Array, action: Array, p: dict) -> tuple[Array, Array, Array]:
    th, thdot = s
    g, m, length = p["g"], p["m"], p["l"]
    u = jnp.clip(jnp.reshape(action, (-1,))[0], -PENDULUM_MAX_TORQUE, PENDULUM_MAX_TORQUE)
    normalized = ((th + math.pi) % (2 * math.pi)) - math.pi
    costs = normalized**2 + 0.1 * thdot**2 + 0.001 * u**2
    newthdot = thdot + (3 * g / (2 * length) * jnp.sin(th) + 3.0 / (m * length**2) * u) * PENDULUM_DT
    newthdot = jnp.clip(newthdot, -PENDULUM_MAX_SPEED, PENDULUM_MAX_SPEED)
    newth = th + newthdot * PENDULUM_DT
    return jnp.stack([newth, newthdot]), -costs.astype(jnp.float32), jnp.bool_(False)


NATIVE_ENVS: dict[str, NativeEnv] = {
    "CartPole-v1": NativeEnv("CartPole-v1", CARTPOLE, 4, 500, 2, _reset=cartpole_reset,
                             _dynamics=cartpole_dynamics, _observe=lambda s: s),
    "Acrobot-v1": NativeEnv("Acrobot-v1", ACROBOT, 6, 500, 3, _reset=acrobot_reset,
                            _dynamics=acrobot_dynamics, _observe=acrobot_observe),
    "Pendulum-v1": NativeEnv("Pendulum-v1", PENDULUM, 3, 200, None, -PENDULUM_MAX_TORQUE, PENDULUM_MAX_TORQUE,
                             _reset=pendulum_reset, _dynamics=pendulum_dynamics, _observe=pendulum_observe),
}


def is_native(env_id: str) -> bool:
    return env_id in NATIVE_ENVS


def make_native(env_id: str) -> NativeEnv:
    try:
        return NATIVE_ENVS[env_id]
    except KeyError:
        raise InvalidInputError(
            f"{env_id!r} has no JAX-native version; JAX-native envs: {', '.join(NATIVE_ENVS)}"
        ) from None


__all__ = ["NATIVE_ENVS", "EnvState", "NativeEnv", "is_native", "make_native"]
