"""Run by test_distributed.py in a fresh process (the device count is fixed at JAX start-up):
the sharded program on 4 host devices against the same shards vmapped on one device."""

import os

os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
os.environ["JAX_PLATFORMS"] = "cpu"

import json

import jax
import jax.numpy as jnp
import numpy as np
from counted_switches import CountedSwitches

from seqsoac_jax import distributed
from seqsoac_jax.config import AgentConfig, TrainConfig
from seqsoac_jax.train import Learner

TINY = AgentConfig(
    actor_hidden=(16,),
    critic_hidden=(16,),
    termination_hidden=(8,),
    batch_size=4,
    buffer_size=128,
    learning_starts=4,
)

# Episodes of 10 steps: the 24 steps below cross two auto-resets on every shard.
env = CountedSwitches(episode_length=10)
learner = Learner(env, TINY, TrainConfig(num_envs=8, chunk_steps=8), num_shards=4)
ts = distributed.init(learner, jax.random.split(jax.random.PRNGKey(0), 1))
reference = distributed.chunk_fn(learner, None)
sharded = distributed.chunk_fn(learner, distributed.make_mesh(4))
a, b = ts, ts
p0 = ts.params
for c in range(3):
    a, ma = reference(a, jnp.int32(c * 8))
    b, mb = sharded(b, jnp.int32(c * 8))
pa, pb = jax.tree.leaves(a.params), jax.tree.leaves(b.params)
p0 = jax.tree.leaves(p0)
print(
    json.dumps(
        {
            "devices": len(jax.devices()),
            "param_diff": max(
                float(np.abs(np.asarray(x) - np.asarray(y)).max())
                for x, y in zip(pa, pb, strict=True)
            ),
            "param_scale": max(float(np.abs(np.asarray(x)).max()) for x in pa),
            "moved": max(
                float(np.abs(np.asarray(x) - np.asarray(y)).max())
                for x, y in zip(pa, p0, strict=True)
            ),
            "replica_spread": max(
                float(np.abs(np.asarray(x) - np.asarray(x)[:1]).max()) for x in pb
            ),
            "updates": float(np.asarray(mb["train/updates"])[0, 0]),
            "counts_equal": bool(np.array_equal(a.counts, b.counts)),
            "counted": int(np.asarray(b.counts)[0, 0].sum()),
            "bonus_diff": float(
                np.abs(
                    np.asarray(ma["train/episode_bonus"]) - np.asarray(mb["train/episode_bonus"])
                ).max()
            ),
            "episodes_equal": bool(np.array_equal(ma["train/episodes"], mb["train/episodes"])),
            "episodes": float(np.asarray(mb["train/episodes"]).sum()),
            "env_obs_diff": float(
                np.abs(np.asarray(a.env_state.obs) - np.asarray(b.env_state.obs)).max()
            ),
            "shard_obs_differ": bool(
                np.abs(np.asarray(b.env_state.obs)[0] - np.asarray(b.env_state.obs)[1]).max() > 0
            ),
        }
    )
)
