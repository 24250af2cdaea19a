"""Replay ring buffer as a pytree, so it lives inside the jitted train step.

All shapes are static (capacity is the leading axis of every field); only
`insert_pos` and `size` change. Shape errors are raised as ValueError while
tracing, i.e. before anything runs on the device.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Transition:
    """A batch of transitions, leading axis B. `terminated` is float: 1 stops bootstrapping."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


@struct.dataclass
class ReplayBuffer:
    obs: jax.Array  # (capacity, obs_dim)
    action: jax.Array  # (capacity, act_dim)
    reward: jax.Array  # (capacity,)
    next_obs: jax.Array  # (capacity, obs_dim)
    terminated: jax.Array  # (capacity,)
    insert_pos: jax.Array  # int32 scalar: slot the next transition goes to
    size: jax.Array  # int32 scalar: filled slots, saturates at capacity

    @property
    def capacity(self) -> int:
        return self.reward.shape[-1]


def init(capacity: int, obs_dim: int, act_dim: int) -> ReplayBuffer:
    """An empty buffer (zeros, so memory is committed up front, not on first fill)."""
    for name, value in (("capacity", capacity), ("obs_dim", obs_dim), ("act_dim", act_dim)):
        if int(value) <= 0:
            raise ValueError(f"{name} must be positive, got {value}")
    f32 = jnp.float32
    return ReplayBuffer(
        obs=jnp.zeros((capacity, obs_dim), f32),
        action=jnp.zeros((capacity, act_dim), f32),
        reward=jnp.zeros((capacity,), f32),
        next_obs=jnp.zeros((capacity, obs_dim), f32),
        terminated=jnp.zeros((capacity,), f32),
        insert_pos=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def insert(buffer: ReplayBuffer, batch: Transition) -> ReplayBuffer:
    """Write B transitions at insert_pos, wrapping around; the oldest are overwritten.

    B need not divide the capacity: slots are (insert_pos + arange(B)) % capacity.
    B > capacity is refused because the scatter would write one slot twice and
    XLA does not define which write wins.
    """
    b = batch.reward.shape[0]
    if b > buffer.capacity:
        raise ValueError(f"cannot insert {b} transitions into a buffer of capacity {buffer.capacity}")
    if batch.obs.shape[1:] != buffer.obs.shape[1:] or batch.action.shape[1:] != buffer.action.shape[1:]:
        raise ValueError(
            f"transition shapes obs {batch.obs.shape}, action {batch.action.shape} do not match "
            f"buffer obs {buffer.obs.shape[1:]}, action {buffer.action.shape[1:]}"
        )
    idx = (buffer.insert_pos + jnp.arange(b, dtype=jnp.int32)) % buffer.capacity

    def put(store: jax.Array, new: jax.Array) -> jax.Array:
        return store.at[idx].set(new.astype(store.dtype))

    return buffer.replace(
        obs=put(buffer.obs, batch.obs),
        action=put(buffer.action, batch.action),
        reward=put(buffer.reward, batch.reward),
        next_obs=put(buffer.next_obs, batch.next_obs),
        terminated=put(buffer.terminated, batch.terminated),
        insert_pos=(buffer.insert_pos + b) % buffer.capacity,
        size=jnp.minimum(buffer.size + b, buffer.capacity),
    )


def sample(buffer: ReplayBuffer, key: jax.Array, batch_size: int) -> Transition:
    """batch_size transitions drawn uniformly, with replacement, from the filled slots.

    The caller must ensure size > 0 (the training loop waits for learning_starts).
    """
    if batch_size <= 0:
        raise ValueError(f"batch_size must be positive, got {batch_size}")
    if batch_size > buffer.capacity:
        raise ValueError(f"batch_size {batch_size} exceeds buffer capacity {buffer.capacity}")
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buffer.size, 1))
    return Transition(
        obs=buffer.obs[idx],
        action=buffer.action[idx],
        reward=buffer.reward[idx],
        next_obs=buffer.next_obs[idx],
        terminated=buffer.terminated[idx],
    )
