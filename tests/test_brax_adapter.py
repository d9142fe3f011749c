"""envs.brax_adapter: Brax's own trainers and wrappers run on our envs unchanged (on `switches`,
which compiles in seconds; bring_ball's shapes are checked in test_bring_ball)."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from envs.brax_adapter import BraxEnv, brax_jax_compat, wrap_for_training
from envs.switches import Switches


def test_flat_reward_telescopes_across_braxs_auto_reset():
    """The adapter's reward is Φ_task(s') - Φ_task(s). Brax's AutoResetWrapper puts the episode's
    first state back without its info: each episode's rewards must still sum to the change of
    Φ_task from that first state, the second episode's included."""
    from brax.envs.wrappers import training

    length, n = 10, 4
    env = training.wrap(BraxEnv(Switches()), episode_length=length)
    state = env.reset(jax.random.split(jax.random.PRNGKey(0), n))
    phi0 = np.asarray(state.metrics["task_potential"])
    step = jax.jit(env.step)
    keys = jax.random.split(jax.random.PRNGKey(1), 2 * length)
    rewards, potentials = [], []
    for k in keys:
        state = step(state, jax.random.uniform(k, (n, 3), minval=-1.0, maxval=1.0))
        rewards.append(np.asarray(state.reward))
        potentials.append(np.asarray(state.metrics["task_potential"]))
    rewards, potentials = np.array(rewards), np.array(potentials)
    assert np.abs(potentials[length - 1] - phi0).min() > 1e-3  # every env's first episode moved
    for episode in (0, 1):
        summed = rewards[episode * length : (episode + 1) * length].sum(0)
        np.testing.assert_allclose(summed, potentials[(episode + 1) * length - 1] - phi0, atol=1e-4)


def test_resampling_auto_reset_starts_each_episode_afresh():
    """`wrap_for_training` (the trainers' `wrap_env_fn`): an episode ends with done and
    truncation set, and the next starts from a fresh reset, not from the first episode's state
    (Brax's own AutoResetWrapper's replay); each episode's rewards telescope from its start."""
    length, n = 10, 4
    inner = Switches()
    env = wrap_for_training(BraxEnv(inner), episode_length=length)
    state = env.reset(jax.random.split(jax.random.PRNGKey(0), n))
    step = jax.jit(env.step)
    keys = jax.random.split(jax.random.PRNGKey(1), 3 * length)
    starts, rewards, potentials, done, trunc = [state.pipeline_state], [], [], [], []
    for t, k in enumerate(keys):
        state = step(state, jax.random.uniform(k, (n, 3), minval=-1.0, maxval=1.0))
        rewards.append(np.asarray(state.reward))
        potentials.append(np.asarray(state.metrics["task_potential"]))
        done.append(np.asarray(state.done))
        trunc.append(np.asarray(state.info["truncation"]))
        if (t + 1) % length == 0:
            starts.append(state.pipeline_state)
    done, trunc = np.array(done), np.array(trunc)
    ends = np.arange(length - 1, 3 * length, length)
    np.testing.assert_array_equal(done[ends], 1.0)
    np.testing.assert_array_equal(trunc[ends], 1.0)
    assert done.sum() == 3 * n  # only there
    layouts = [np.stack([np.asarray(s["switch_1"]), np.asarray(s["flag"])], 1) for s in starts]
    for a in range(len(layouts)):
        for b in range(a):  # every env's every episode has a layout of its own
            assert np.abs(layouts[a] - layouts[b]).max(axis=(1, 2)).min() > 1e-3, (a, b)
    phi = [np.asarray(jax.vmap(inner.task.potential)(s)) for s in starts]
    rewards, potentials = np.array(rewards), np.array(potentials)
    for e in range(3):
        summed = rewards[e * length : (e + 1) * length].sum(0)
        np.testing.assert_allclose(summed, potentials[ends[e]] - phi[e], atol=1e-4)


@pytest.mark.parametrize("agent", ["ppo", "sac"])
def test_braxs_trainers_train_on_the_adapter(agent):
    brax_jax_compat()
    env = BraxEnv(Switches())
    evals = []
    common = dict(
        environment=env,
        wrap_env_fn=wrap_for_training,
        episode_length=env.env.episode_length,
        num_envs=16,
        num_evals=2,
        num_eval_envs=16,
        progress_fn=lambda step, metrics: evals.append(metrics),
    )
    if agent == "ppo":
        from brax.training.agents.ppo import train as ppo

        kw = dict(batch_size=16, num_minibatches=4, unroll_length=10, num_updates_per_batch=2)
        _, params, _ = ppo.train(num_timesteps=20_000, **kw, **common)
    else:
        from brax.training.agents.sac import train as sac

        kw = dict(batch_size=64, min_replay_size=256, max_replay_size=10_000)
        _, params, _ = sac.train(num_timesteps=10_000, grad_updates_per_step=1, **kw, **common)
    assert len(evals) == 2
    for key in ("eval/episode_reward", "eval/episode_task_potential"):
        assert np.isfinite(evals[-1][key]), key
    assert all(np.all(np.isfinite(x)) for x in jax.tree.leaves(params))
