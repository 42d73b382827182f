"""A uniform replay buffer that lives on the device: a flax.struct of fixed-capacity arrays.

``init(example, capacity)`` allocates a buffer shaped like one transition (any pytree of arrays);
``add`` writes a batch of B transitions at the write pointer (circular, overwriting the
oldest); ``sample`` draws a batch uniformly from the filled part. All three are pure and
jittable, so collection, storage and updates stay inside one compiled training step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class ReplayBuffer:
    data: dict  # pytree of (capacity, ...) arrays
    ptr: jax.Array  # () int32: next row to write
    size: jax.Array  # () int32: rows filled so far (<= capacity)

    @property
    def capacity(self) -> int:
        return jax.tree_util.tree_leaves(self.data)[0].shape[0]


def init(example, capacity: int) -> ReplayBuffer:
    """An empty buffer for transitions shaped like ``example`` (one unbatched transition)."""
    if capacity < 1:
        raise ValueError(f"replay capacity must be >= 1, got {capacity}")
    data = jax.tree_util.tree_map(
        lambda x: jnp.zeros((capacity,) + jnp.shape(x), jnp.asarray(x).dtype), example)
    return ReplayBuffer(data, jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))


def add(buf: ReplayBuffer, batch, valid=None) -> ReplayBuffer:
    """Write the B transitions of ``batch`` (leading axis B <= capacity) at the pointer, in
    order, wrapping around; rows with ``valid`` (B,) false are skipped (not written)."""
    cap = buf.capacity
    b = jax.tree_util.tree_leaves(batch)[0].shape[0]
    if b > cap:
        raise ValueError(f"a batch of {b} transitions does not fit a buffer of {cap}")
    valid = jnp.ones(b, bool) if valid is None else jnp.asarray(valid, bool)
    n = jnp.sum(valid.astype(jnp.int32))
    rows = jnp.where(valid, (buf.ptr + jnp.cumsum(valid) - 1) % cap, cap)  # cap = dropped
    data = jax.tree_util.tree_map(
        lambda d, x: d.at[rows].set(x.astype(d.dtype), mode="drop"), buf.data, batch)
    return ReplayBuffer(data, (buf.ptr + n) % cap, jnp.minimum(buf.size + n, cap))


def sample(buf: ReplayBuffer, rng, batch_size: int):
    """``batch_size`` transitions drawn uniformly (with replacement) from the filled rows."""
    idx = jax.random.randint(rng, (batch_size,), 0, jnp.maximum(buf.size, 1))
    return jax.tree_util.tree_map(lambda d: d[idx], buf.data)
