"""On-device replay: a ring buffer per option, stacked on a leading option axis (Algorithm 5 l. 9).

A vectorised env step yields one transition per env, each under that env's current option. They
are written with a single scatter: a transition's slot is its option's write pointer plus its rank
among the step's transitions of the same option. Sampling draws each option's batch from its own
buffer; `vmap` over the option axis does every option in one call.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class Replay:
    data: dict[str, jax.Array]  # each [N, C, ...]
    ptr: jax.Array  # [N] int32: next write slot
    size: jax.Array  # [N] int32: filled slots

    @property
    def capacity(self) -> int:
        return next(iter(self.data.values())).shape[1]


def init_replay(num_options: int, capacity: int, example: dict[str, jax.Array]) -> Replay:
    """An empty buffer per option with room for `capacity` transitions shaped like `example`."""
    data = {k: jnp.zeros((num_options, capacity, *v.shape), v.dtype) for k, v in example.items()}
    zeros = jnp.zeros((num_options,), jnp.int32)
    return Replay(data, zeros, zeros)


def insert(replay: Replay, option: jax.Array, batch: dict[str, jax.Array]) -> Replay:
    """Append a batch of transitions [E, ...], each to the buffer of its option [E]."""
    n, cap = replay.ptr.shape[0], replay.capacity
    onehot = jax.nn.one_hot(option, n, dtype=jnp.int32)  # [E, N]
    rank = jnp.sum((jnp.cumsum(onehot, axis=0) - onehot) * onehot, axis=1)
    slot = (replay.ptr[option] + rank) % cap
    data = {k: replay.data[k].at[option, slot].set(v) for k, v in batch.items()}
    added = onehot.sum(0)
    return Replay(
        data, (replay.ptr + added) % cap, jnp.minimum(replay.size + added, cap).astype(jnp.int32)
    )


def sample(replay: Replay, key: jax.Array, batch_size: int) -> dict[str, Any]:
    """A uniform batch [N, B, ...] from each option's own filled slots (garbage where empty)."""
    n = replay.ptr.shape[0]
    keys = jax.random.split(key, n)

    def one(k, size, data):
        idx = jax.random.randint(k, (batch_size,), 0, jnp.maximum(size, 1))
        return jax.tree.map(lambda x: x[idx], data)

    return jax.vmap(one)(keys, replay.size, replay.data)
