"""Batching, time limit and auto-reset, applied to a whole batch of envs at once.

Episodes end by time limit only (no terminal states): at `episode_length` the step is flagged
`done = truncation = 1`, the true last observation is kept in `info["final_obs"]` (the learner
stores it as s' and bootstraps through it), the other transition entries (`TRANSITION_KEYS`:
subtask rewards, count cell of s') keep the values of that last step, and the env is reset with a
fresh key, so the initial state is resampled (never a cached first state).

The reset runs under one `lax.cond` on "did any env of the batch finish": with synchronous
episodes it is paid once per episode, not at every step as a per-env select would.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import Env, State


def folded_vmap(f):
    """`jax.vmap(f)` over a leading batch axis, which an outer vmap (seeds, shards) folds into.

    Under `vmap(vmap(f))` XLA sees every op of the MJX step with two batch dimensions: it runs
    them slower than the same ops with one (about 2x on the CPU, one seed) and its CPU backend
    miscompiles one of them (an HLO verifier error in MJX's touch sensor, jax 0.10). The custom
    batching rule turns an outer vmap of size S over an inner batch of E into one vmap over S*E,
    so MJX only ever sees one batch axis. The inputs are pure pytrees; unbatched ones are
    broadcast."""

    @jax.custom_batching.custom_vmap
    def g(*args):
        return jax.vmap(f)(*args)

    @g.def_vmap
    def rule(axis_size, in_batched, *args):
        def flat(x, batched):
            x = x if batched else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))
            return x.reshape((x.shape[0] * x.shape[1], *x.shape[2:]))

        out = g(*jax.tree.map(flat, list(args), list(in_batched)))
        unflat = lambda x: x.reshape((axis_size, x.shape[0] // axis_size, *x.shape[1:]))  # noqa: E731
        out = jax.tree.map(unflat, out)
        return out, jax.tree.map(lambda _: True, out)

    return g


def _where(mask: jax.Array, a, b):
    def pick(x, y):
        m = mask.reshape(mask.shape + (1,) * (x.ndim - mask.ndim))
        return jnp.where(m, x, y)

    return jax.tree.map(pick, a, b)


# Info entries that describe the transition s -> s' rather than the state: an auto-reset keeps the
# values of the episode's true last state for them.
TRANSITION_KEYS = (
    "truncation",
    "final_obs",
    "final_stage_values",
    "subtask_rewards",
    "count_cell",
)


class BatchedEnv:
    """`num_envs` copies of `env` with time limit and resampling auto-reset; pure and jittable."""

    def __init__(self, env: Env, num_envs: int, episode_length: int | None = None):
        if num_envs <= 0:
            raise ValueError(f"num_envs must be positive, got {num_envs}")
        self.env = env
        self.num_envs = num_envs
        self.episode_length = episode_length or env.episode_length
        if self.episode_length <= 0:
            raise ValueError(f"episode_length must be positive, got {self.episode_length}")

    def _decorate(self, state: State, step: jax.Array, trunc: jax.Array) -> State:
        info = dict(state.info)
        info["step"] = step
        info["truncation"] = trunc.astype(jnp.float32)
        info["final_obs"] = state.obs
        info["final_stage_values"] = state.info["stage_values"]
        return state.replace(info=info, done=trunc.astype(jnp.float32))

    def reset(self, key: jax.Array) -> State:
        return self.reset_from_keys(self.env_keys(key))

    def env_keys(self, key: jax.Array) -> jax.Array:
        """The per-env reset keys [num_envs] that `reset(key)` uses."""
        return jax.random.split(key, self.num_envs)

    def reset_from_keys(self, keys: jax.Array) -> State:
        """Reset one env per key: `reset` with its keys given (any number of envs)."""
        state = folded_vmap(self.env.reset)(keys)
        zeros = jnp.zeros(keys.shape[:1], jnp.int32)
        return self._decorate(state, zeros, zeros.astype(bool))

    def step(self, state: State, action: jax.Array, t: jax.Array | None = None) -> State:
        """One step of every env. `t`, the batch's step index since the first reset, makes the
        reset condition static-shaped and unbatched ((t + 1) % episode_length == 0): episodes are
        synchronous, and under vmap a `cond` on a batched condition would run both branches.
        It must count from the reset that started every env's episode (the learner passes chunk
        index × chunk_steps, and a resume keeps chunk_steps): with an offset `t` the reset would
        not come at the step where the envs' own counters end their episodes."""
        nxt = folded_vmap(self.env.step)(state, action)
        count = state.info["step"] + 1
        trunc = count >= self.episode_length
        nxt = self._decorate(nxt, count, trunc)

        # A cond on a batched condition (t None under an outer vmap) hands its branches batched
        # constants, which a custom batching rule refuses: its reset is vmapped plainly.
        batched_reset = jax.vmap if t is None else folded_vmap

        def reset_finished(s: State) -> State:
            keys = jax.vmap(lambda k: jax.random.split(k)[1])(s.info["rng"])
            fresh = batched_reset(self.env.reset)(keys)
            info = dict(fresh.info)
            info.update({k: s.info[k] for k in TRANSITION_KEYS})
            info["step"] = jnp.zeros_like(count)
            # The transition's own reward and metrics stay; the state moves on to the new episode.
            fresh = fresh.replace(info=info, reward=s.reward, done=s.done, metrics=s.metrics)
            return _where(trunc, fresh, s)

        if t is None:
            any_done = jnp.any(trunc)
        else:
            any_done = (t + 1) % self.episode_length == 0
        return jax.lax.cond(any_done, reset_finished, lambda s: s, nxt)
