"""Data-parallel training: 4 simulated host devices give the single-device program's numbers."""

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_sharded_program_matches_single_device_program():
    out = subprocess.run(
        [sys.executable, os.path.join(ROOT, "tests", "sharded_run.py")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": ROOT},
        timeout=900,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 4
    assert r["updates"] > 0 and r["moved"] > 1e-4  # the run really trained
    assert r["param_diff"] <= 1e-5 * max(1.0, r["param_scale"])
    assert r["replica_spread"] == 0.0  # parameters identical on every device
    # Eq. 2.16's counts through shard_map's all_gather (the order across shards is
    # test_sharded_visits_count_as_the_unsharded_batch's).
    assert r["counts_equal"] and r["counted"] > 0 and r["bonus_diff"] <= 1e-5
    assert r["episodes"] > 0  # the last chunk (steps 16-23) ends an episode in every env
    assert r["episodes_equal"] and r["env_obs_diff"] <= 1e-5
    assert r["shard_obs_differ"]  # shards run different envs


def test_one_seed_one_shard_chunk_is_the_vmapped_chunk():
    """`chunk_fn` runs a single seed on a single device unbatched (`vmap_leading`), not as a
    vmap of size 1: the same state and metrics, with the leading [1, 1] axes in place."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from envs.switches import Switches
    from seqsoac_jax import distributed
    from seqsoac_jax.config import AgentConfig, TrainConfig
    from seqsoac_jax.train import SHARD_AXIS, Learner

    agent = AgentConfig(batch_size=8, buffer_size=64, learning_starts=8)
    learner = Learner(Switches(episode_length=5), agent, TrainConfig(num_envs=4, chunk_steps=6))
    ts = distributed.init_fn(learner)(jax.random.split(jax.random.PRNGKey(3), 1))
    vmapped = jax.jit(
        jax.vmap(
            jax.vmap(learner.chunk, in_axes=(0, None)), in_axes=(0, None), axis_name=SHARD_AXIS
        )
    )
    for t0 in (0, 6):
        ours, want = distributed.chunk_fn(learner)(ts, jnp.int32(t0)), vmapped(ts, jnp.int32(t0))
        for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(want), strict=True):
            assert a.shape == b.shape and a.shape[:2] == (1, 1)
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        ts = ours[0]
    assert int(ts.grad_steps.max()) > 0  # the chunks really updated
