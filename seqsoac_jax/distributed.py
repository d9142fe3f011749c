"""Data-parallel training over devices with JAX's own sharding (`jax.shard_map`).

A sharded run's `TrainState` has a leading shard axis [D, S, ...] (shards, then seeds): each
shard holds its own envs (num_envs / D), its own slice of every option's replay and its own
rollout RNG; the parameters, optimiser states, target critics and count table are identical on
every shard. Inside `Learner` the collectives run over `SHARD_AXIS`: gradients and losses are
averaged (`pmean`), rollout statistics summed (`psum`), count increments gathered (`all_gather`:
each shard's visits are counted after the lower shards', as the unsharded batch counts them), and
update readiness agreed (`pmin`), so the parameters never drift apart.

The same function runs two ways:
- `mesh=None`: the D shards are vmapped on one device under the axis name — the single-device
  reference, same total envs, same numbers;
- a mesh of D devices: `shard_map` puts one shard on each device; XLA turns the collectives into
  NCCL all-reduces on GPUs (or the host platform's on `--xla_force_host_platform_device_count`).
Multi-host runs call `jax.distributed.initialize()` first (see the README) and build the mesh
from `jax.devices()`, which then spans every host's GPUs.
"""

from __future__ import annotations

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from seqsoac_jax.train import SHARD_AXIS, Learner, vmap_leading


def make_mesh(num_devices: int | None = None) -> Mesh:
    """A 1-D mesh over the first `num_devices` devices (all by default) along `SHARD_AXIS`."""
    devices = jax.devices()
    n = len(devices) if num_devices is None else num_devices
    if not 1 <= n <= len(devices):
        raise ValueError(f"asked for {n} devices; {len(devices)} are visible: {devices}")
    return Mesh(np.array(devices[:n]), (SHARD_AXIS,))


def init(learner: Learner, keys: jax.Array) -> object:
    """A [D, S, ...] state for seed keys [S]: shard d of seed s = `learner.init(keys[s], d)`."""
    shards = np.arange(learner.num_shards)

    per_shard = lambda d: learner.init_seeds(keys, d)  # noqa: E731
    return vmap_leading(per_shard, learner.num_shards)(shards)


def init_fn(learner: Learner, mesh: Mesh | None = None):
    """Jitted `init` whose output is laid out on the mesh (shard d on device d) when given."""
    f = lambda keys: init(learner, keys)  # noqa: E731
    if mesh is None or learner.num_shards == 1:
        return jax.jit(f)
    return jax.jit(f, out_shardings=NamedSharding(mesh, PartitionSpec(SHARD_AXIS)))


def chunk_fn(learner: Learner, mesh: Mesh | None = None):
    """(state [D, S, ...], t0) -> (state, metrics [D, S, ...]): one chunk of every shard and
    seed; `t0` (int32 scalar) is the vectorised-step index at the chunk's start. The input is not
    donated: a fresh state holds aliased leaves (the target critics are the critics, the reset's
    `final_obs` is its `obs`), which XLA refuses to donate twice."""
    per_shard = learner.chunk_seeds  # the seeds folded into the env batch
    if mesh is None or learner.num_shards == 1:
        f = vmap_leading(per_shard, learner.num_shards, (0, None), axis_name=SHARD_AXIS)
        return jax.jit(f)
    if mesh.devices.size != learner.num_shards:
        raise ValueError(
            f"the mesh has {mesh.devices.size} devices for {learner.num_shards} shards"
        )

    def local(ts, t0):  # this device's block [1, S, ...]
        ts, metrics = per_shard(jax.tree.map(lambda x: x[0], ts), t0)
        return jax.tree.map(lambda x: x[None], (ts, metrics))

    spec = PartitionSpec(SHARD_AXIS)
    f = jax.shard_map(
        local, mesh=mesh, in_specs=(spec, PartitionSpec()), out_specs=spec, check_vma=False
    )
    return jax.jit(f)
