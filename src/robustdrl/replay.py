"""A ring replay buffer as a pytree.

The buffer is a fixed-capacity set of arrays plus an insertion pointer and a size, so it can live
on the device, be updated inside ``jit`` (functionally, in place when donated) and be vmapped over
agents. ``terminated`` and ``truncated`` are stored separately: the TD target bootstraps through a
time-limit truncation and stops only at a true termination.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax import Array


class Transition(NamedTuple):
    """One transition or a batch of them (leading axes are batch axes)."""

    obs: Array
    action: Array
    reward: Array
    next_obs: Array
    terminated: Array
    truncated: Array


@struct.dataclass
class ReplayBuffer:
    data: Transition
    position: Array  # next index to write, int32 scalar
    size: Array  # number of valid entries, int32 scalar

    @property
    def capacity(self) -> int:
        return int(self.data.reward.shape[0])


def replay_init(
    capacity: int,
    obs_shape: tuple[int, ...],
    action_shape: tuple[int, ...] = (),
    action_dtype=jnp.int32,
    obs_dtype=jnp.float32,
) -> ReplayBuffer:
    """An empty buffer holding ``capacity`` transitions."""
    if capacity < 1:
        raise ValueError(f"buffer capacity must be >= 1, got {capacity}")
    data = Transition(
        obs=jnp.zeros((capacity, *obs_shape), obs_dtype),
        action=jnp.zeros((capacity, *action_shape), action_dtype),
        reward=jnp.zeros((capacity,), jnp.float32),
        next_obs=jnp.zeros((capacity, *obs_shape), obs_dtype),
        terminated=jnp.zeros((capacity,), jnp.bool_),
        truncated=jnp.zeros((capacity,), jnp.bool_),
    )
    return ReplayBuffer(data=data, position=jnp.int32(0), size=jnp.int32(0))


def replay_add(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Insert a batch of n transitions (leading axis n), wrapping around the end.

    When n exceeds the capacity only the last ``capacity`` transitions are kept, as if they had
    been added one at a time.
    """
    capacity = buffer.capacity
    n = batch.reward.shape[0]
    if n > capacity:
        batch = jax.tree.map(lambda x: x[n - capacity :], batch)
        buffer = buffer.replace(position=(buffer.position + (n - capacity)) % capacity)
        n = capacity
    idx = (buffer.position + jnp.arange(n)) % capacity
    data = jax.tree.map(lambda store, new: store.at[idx].set(new.astype(store.dtype)), buffer.data, batch)
    return ReplayBuffer(
        data=data,
        position=((buffer.position + n) % capacity).astype(jnp.int32),
        size=jnp.minimum(buffer.size + n, capacity).astype(jnp.int32),
    )


def replay_sample_indices(buffer: ReplayBuffer, key: Array, shape: tuple[int, ...]) -> Array:
    """Uniform indices into the filled part of the buffer."""
    return jax.random.randint(key, shape, 0, jnp.maximum(buffer.size, 1))


def replay_gather(buffer: ReplayBuffer, indices: Array) -> Transition:
    return jax.tree.map(lambda x: x[indices], buffer.data)


def replay_sample(buffer: ReplayBuffer, key: Array, batch_size: int) -> Transition:
    """A uniformly sampled batch of ``batch_size`` transitions (with replacement)."""
    return replay_gather(buffer, replay_sample_indices(buffer, key, (batch_size,)))


def transitions_from_numpy(obs, action, reward, next_obs, terminated, truncated) -> Transition:
    """Stack host-side lists/arrays into a Transition of numpy arrays (for ``replay_add``)."""
    return Transition(
        obs=np.asarray(obs, np.float32),
        action=np.asarray(action),
        reward=np.asarray(reward, np.float32),
        next_obs=np.asarray(next_obs, np.float32),
        terminated=np.asarray(terminated, np.bool_),
        truncated=np.asarray(truncated, np.bool_),
    )
