"""envs.wrappers: an outer vmap folds into the inner batch (folded_vmap); BatchedEnv's time
limit, final state and resampling auto-reset."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.wrappers import folded_vmap


def _f(x, scale):
    """A per-env function with a batch-shaped jaxpr: the fold may only change the batch axis."""
    return {"y": jnp.sin(x["a"]) * scale + x["b"].sum(), "n": x["b"] * 2}


def _inputs(key, *batch):
    ka, kb = jax.random.split(key)
    return {"a": jax.random.normal(ka, batch), "b": jax.random.normal(kb, (*batch, 3))}


def test_outer_vmap_folds_into_one_batch():
    x = _inputs(jax.random.PRNGKey(0), 2, 5)  # 2 seeds x 5 envs
    scale = jnp.arange(5.0)  # per env, shared by the seeds (unbatched under the outer vmap)
    folded = jax.vmap(folded_vmap(_f), in_axes=(0, None))(x, scale)
    nested = jax.vmap(jax.vmap(_f), in_axes=(0, None))(x, scale)
    for k in ("y", "n"):
        np.testing.assert_allclose(folded[k], nested[k], rtol=1e-6)
    jaxpr = str(jax.make_jaxpr(jax.vmap(folded_vmap(_f), in_axes=(0, None)))(x, scale))
    assert "f32[10" in jaxpr  # the inner function ran on one flat batch of 2*5
    assert folded["n"].shape == (2, 5, 3)


def test_two_outer_vmaps_and_jit():
    x = _inputs(jax.random.PRNGKey(1), 3, 2, 4)
    scale = jnp.ones((4,))
    outer = jax.vmap(jax.vmap(folded_vmap(_f), in_axes=(0, None)), in_axes=(0, None))
    nested = jax.vmap(jax.vmap(jax.vmap(_f), in_axes=(0, None)), in_axes=(0, None))
    got, want = jax.jit(outer)(x, scale), nested(x, scale)
    np.testing.assert_allclose(got["y"], want["y"], rtol=1e-6)
    assert got["y"].shape == (3, 2, 4)


def test_time_limit_truncates_keeps_the_last_state_and_resamples():
    """BatchedEnv: no episode ends before `episode_length`; at it the step is done and
    truncated, `final_obs` / `final_stage_values` are those of the true last state (what
    stepping the env alone gives), and each env restarts from a fresh reset, not its first
    state, under both reset conditions (the learner's `t`, and `t` None under an outer vmap)."""
    from envs.switches import Switches
    from envs.wrappers import BatchedEnv

    length, n = 4, 6
    env = Switches()
    benv = BatchedEnv(env, n, episode_length=length)
    actions = jax.random.uniform(jax.random.PRNGKey(2), (3 * length, n, 3), minval=-1, maxval=1)
    for use_t in (True, False):
        state = benv.reset(jax.random.PRNGKey(0))
        starts = [state.obs]
        step = jax.jit(lambda s, a, t, use_t=use_t: benv.step(s, a, t if use_t else None))
        for t in range(3 * length):
            alone = jax.vmap(env.step)(state, actions[t])  # no time limit, no reset
            state = step(state, actions[t], jnp.int32(t))
            end = (t + 1) % length == 0
            np.testing.assert_array_equal(state.done, float(end))
            np.testing.assert_array_equal(state.info["truncation"], float(end))
            np.testing.assert_allclose(state.info["final_obs"], alone.obs, rtol=1e-6, atol=1e-6)
            np.testing.assert_allclose(
                state.info["final_stage_values"], alone.info["stage_values"], rtol=1e-6, atol=1e-6
            )
            if end:
                assert not np.allclose(state.obs, alone.obs)  # the state moved on
                starts.append(state.obs)
                np.testing.assert_array_equal(state.info["step"], 0)
            else:
                np.testing.assert_allclose(state.obs, alone.obs, rtol=1e-6, atol=1e-6)
        for a in range(len(starts)):
            for b in range(a):  # every env's every episode starts from a state of its own
                assert np.abs(starts[a] - starts[b]).max(axis=1).min() > 1e-3, (use_t, a, b)

    # Under an outer vmap (seeds) with `t` None the condition is batched: the reset branch is
    # vmapped plainly. Each seed's batch ends and resamples as one alone does.
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    state = jax.vmap(benv.reset)(keys)
    step = jax.jit(jax.vmap(lambda s, a: benv.step(s, a, None), in_axes=(0, None)))
    for t in range(length):
        state = step(state, actions[t])
    np.testing.assert_array_equal(state.info["truncation"], 1.0)
    np.testing.assert_array_equal(state.info["step"], 0)
    alone = benv.reset(keys[1])
    for t in range(length):
        alone = benv.step(alone, actions[t], jnp.int32(t))
    np.testing.assert_allclose(state.obs[1], alone.obs, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(state.info["final_obs"][1], alone.info["final_obs"], atol=1e-6)
