"""`BraxEnv`: any `envs.base.Env` (BringBall, Door, Switches) as a `brax.envs.base.Env`.

So Brax's trainers, `brax.training.agents.sac.train(environment=BraxEnv(env), ...)` and
`brax.training.agents.ppo.train(...)`, train on it unchanged:
`reset(rng)` / `step(state, action)` return a brax `State` whose `pipeline_state` is the env's
data (an `mjx.Data`), `reward` = Φ_task(s') - Φ_task(s) (the SAC baseline's flat reward),
`done` = 0 (no terminal states; brax's EpisodeWrapper adds the time limit), and the env's
metrics and info.

Brax's AutoResetWrapper resets by copying the *first* state of the batch's episode back
(`first_pipeline_state`) without touching `info`, so `info["stage_values"]` would still hold the
finished episode's values. `step` therefore recomputes the stage values of s from the
`pipeline_state` it is given, which keeps the reward right after such a reset. That wrapper
also replays one initial state per env, the pitfall DESIGN.md warns of: `wrap_for_training`
(pass it as the trainers' `wrap_env_fn`) puts `ResamplingAutoReset` in its place, which starts
each finished episode from a fresh reset, as our BatchedEnv does, at the same cost (one batched
reset, under a `cond`, at the steps where an episode ends).

Brax's APG differentiates through `step`: bring_ball's `fidelity` and the door's `thesis` and
`robosuite` physics run MJX's line search as a `while_loop` (envs/mjx_linesearch.py), which has
no reverse-mode derivative; the `fast` configs keep MJX's differentiable scan.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from brax.envs.base import Env as _BraxBase
from brax.envs.base import State as BraxState
from brax.envs.wrappers import training as _training

from envs.base import Env, State
from envs.wrappers import TRANSITION_KEYS


class BraxEnv(_BraxBase):
    """A brax view of `env`; `env` must offer `stage_values(data)` (every env here does)."""

    def __init__(self, env: Env):
        self.env = env

    def reset(self, rng: jax.Array) -> BraxState:
        return self._to_brax(self.env.reset(rng))

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        info = dict(state.info)
        info["stage_values"] = self.env.stage_values(state.pipeline_state)
        ours = State(state.pipeline_state, state.obs, state.reward, state.done, state.metrics, info)
        out = self._to_brax(self.env.step(ours, action))
        # Brax's wrappers add their own metrics (e.g. "reward") and expect them to persist.
        return out.replace(metrics={**state.metrics, **out.metrics})

    @staticmethod
    def _to_brax(s: State) -> BraxState:
        return BraxState(
            pipeline_state=s.data, obs=s.obs, reward=s.reward, done=s.done,
            metrics=s.metrics, info=s.info,
        )  # fmt: skip

    @property
    def observation_size(self) -> int:
        return self.env.observation_size

    @property
    def action_size(self) -> int:
        return self.env.action_size

    @property
    def backend(self) -> str:
        return "mjx"


class ResamplingAutoReset(_training.Wrapper):
    """Brax's AutoResetWrapper with a fresh reset for each finished episode (a new key per env
    and episode) instead of the episode's first state. The step that ends an episode keeps its
    own `done` and `truncation` (Brax's SAC drops truncated transitions from its critic loss, so
    the reset obs it sees as s' there is never learnt from), as with Brax's wrapper."""

    # Brax's episode bookkeeping, and the entries that describe the transition s -> s' rather
    # than the state (envs.wrappers.TRANSITION_KEYS, which our BatchedEnv keeps too).
    _OWN = ("steps", "episode_done", "episode_metrics", "reset_key", *TRANSITION_KEYS)

    def reset(self, rng: jax.Array) -> BraxState:
        state = self.env.reset(rng)
        state.info["reset_key"] = jax.vmap(lambda k: jax.random.fold_in(k, 1))(rng)
        return state

    def step(self, state: BraxState, action: jax.Array) -> BraxState:
        if "steps" in state.info:
            state.info.update(steps=jnp.where(state.done, 0, state.info["steps"]))
        state = self.env.step(state.replace(done=jnp.zeros_like(state.done)), action)

        def fresh(s: BraxState) -> BraxState:
            keys = jax.vmap(jax.random.split)(s.info["reset_key"])
            new = self.env.reset(keys[:, 0])
            done = s.done.astype(bool)

            def pick(x, y):
                return jnp.where(done.reshape(done.shape + (1,) * (x.ndim - 1)), x, y)

            info = dict(s.info)
            for k, v in new.info.items():
                if k not in self._OWN and k in info:
                    info[k] = jax.tree.map(pick, v, info[k])
            info["reset_key"] = pick(keys[:, 1], s.info["reset_key"])
            return s.replace(
                pipeline_state=jax.tree.map(pick, new.pipeline_state, s.pipeline_state),
                obs=pick(new.obs, s.obs),
                info=info,
            )

        return jax.lax.cond(jnp.any(state.done), fresh, lambda s: s, state)


def wrap_for_training(
    env, episode_length: int = 1000, action_repeat: int = 1, randomization_fn=None
):
    """Brax's `envs.training.wrap` with `ResamplingAutoReset` for its AutoResetWrapper: the
    trainers' `wrap_env_fn`, so that Brax's agents see the reset distribution ours do."""
    if randomization_fn is None:
        env = _training.VmapWrapper(env)
    else:
        env = _training.DomainRandomizationVmapWrapper(env, randomization_fn)
    return ResamplingAutoReset(_training.EpisodeWrapper(env, episode_length, action_repeat))


def brax_jax_compat() -> None:
    """brax 0.14.2 (the newest) still calls `jax.device_put_replicated`, which jax 0.10 turned
    into an error: give it the documented replacement (a copy per device on a leading axis; its
    pmap places them)."""
    if "device_put_replicated" in vars(jax):
        return

    def device_put_replicated(x, devices):
        return jax.tree.map(lambda a: jnp.stack([jnp.asarray(a)] * len(devices)), x)

    jax.device_put_replicated = device_put_replicated
