"""Training throughput: env steps/s and gradient steps/s of the learner against num_envs.

    python -m benchmarks.train_throughput --env bring_ball --num-envs 1024 4096 \
        --agents options-chain option-critic sac brax-sac

For each agent and num_envs, one jitted chunk is compiled (timed apart), run once to warm up, then
timed over `--chunks` chunks; one gradient step per option per vectorised step at `--batch-size`
(the issue's setting). `brax-sac` trains Brax's own SAC on the same env through its adapter with
the same num_envs, batch and update ratio, timed from Brax's reported training steps/s. Every
figure is printed and appended as one JSON line to `benchmarks/results.jsonl`.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from benchmarks.record import append_result, device_name
from seqsoac_jax import distributed
from seqsoac_jax.config import TrainConfig
from seqsoac_jax.presets import preset
from seqsoac_jax.train import Learner


def compiled_chunk(env, env_name, agent_name, num_envs, batch, chunk_steps, preset_name):
    """(fresh state, compiled chunk, compile seconds) of the issue's setting: one gradient step
    per option per vectorised step at `batch`, learning from the first step, and the same program
    the experiment commands run ([devices = 1, seeds = 1] state)."""
    agent = preset(
        env_name,
        preset_name,
        agent_name,
        batch_size=batch,
        buffer_size=max(batch, 4 * num_envs * chunk_steps, 100_000),
        learning_starts=0,
        updates_per_step=1,
    )
    learner = Learner(env, agent, TrainConfig(num_envs=num_envs, chunk_steps=chunk_steps))
    t0 = time.time()
    ts = distributed.init_fn(learner)(jax.random.split(jax.random.PRNGKey(0), 1))
    compiled = distributed.chunk_fn(learner).lower(ts, jnp.int32(0)).compile()
    return ts, compiled, time.time() - t0


def time_learner(env, env_name, agent_name, num_envs, batch, chunk_steps, chunks, preset_name):
    ts, compiled, compile_s = compiled_chunk(
        env, env_name, agent_name, num_envs, batch, chunk_steps, preset_name
    )
    ts, m = compiled(ts, jnp.int32(0))  # warm-up (fills the buffers so every option updates)
    jax.block_until_ready(ts)
    t = time.time()
    for c in range(1, chunks + 1):
        ts, m = compiled(ts, jnp.int32(c * chunk_steps))
    jax.block_until_ready(ts)
    dt = time.time() - t
    steps = chunks * chunk_steps
    return {
        "env_steps_per_s": steps * num_envs / dt,
        "grad_steps_per_s": steps / dt,
        "compile_s": compile_s,
        "updated_options": float(np.asarray(m["train/updates"]).reshape(-1)[0]) / chunk_steps,
    }


def time_brax_sac(env, num_envs, batch, chunk_steps, chunks):
    from envs.brax_adapter import BraxEnv, brax_jax_compat, wrap_for_training

    brax_jax_compat()
    from brax.training.agents.sac import train as brax_sac

    adapter = BraxEnv(env)
    sps = []
    start = time.perf_counter()

    def progress(step, metrics):
        # Printed as it comes, so that a run cut short by its time limit still shows how far it got
        # (Brax's first epoch includes its compile; the figure is the fastest epoch).
        rate = metrics.get("training/sps")
        print(
            f"  brax-sac: {step:,} env steps at {time.perf_counter() - start:.0f} s"
            + (f", {float(rate):,.0f} env steps/s" if rate is not None else ""),
            flush=True,
        )
        if rate is not None:
            sps.append(float(rate))

    total = chunks * chunk_steps * num_envs
    brax_sac.train(
        environment=adapter,
        wrap_env_fn=wrap_for_training,  # fresh resets, as ours (not the first state replayed)
        num_timesteps=total * 2,
        episode_length=env.episode_length,
        num_envs=num_envs,
        batch_size=batch,
        grad_updates_per_step=1,
        min_replay_size=batch * 2,
        max_replay_size=max(100_000, 4 * num_envs * chunk_steps),
        num_evals=3,
        num_eval_envs=min(128, num_envs),
        progress_fn=progress,
        action_repeat=1,
        normalize_observations=False,
    )
    rate = max(sps) if sps else float("nan")
    # One gradient step per vectorised env step (grad_updates_per_step=1), as ours.
    return {"env_steps_per_s": rate, "grad_steps_per_s": rate / num_envs}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="switches")
    p.add_argument("--physics", default="fast")
    p.add_argument("--models", default=None, help="exported models (envs.make_simulated)")
    p.add_argument("--num-envs", type=int, nargs="+", default=[256, 1024, 4096])
    p.add_argument("--agents", nargs="+", default=["options-chain", "option-critic", "sac"])
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--chunk-steps", type=int, default=50)
    p.add_argument("--chunks", type=int, default=4)
    p.add_argument("--preset", default="thesis")
    p.add_argument("--no-record", action="store_true")
    a = p.parse_args()

    env = envs.make_simulated(a.env, a.physics, a.models)
    device = device_name()
    print(f"device: {device}")
    print(
        f"{'agent':>14} {'num_envs':>9} {'env steps/s':>13} {'grad steps/s':>13} {'compile s':>10}"
    )
    for agent in a.agents:
        for n in a.num_envs:
            if agent == "brax-sac":
                r = time_brax_sac(env, n, a.batch_size, a.chunk_steps, a.chunks)
            else:
                preset_name = a.preset if a.env != "switches" else "fast"
                r = time_learner(
                    env, a.env, agent, n, a.batch_size, a.chunk_steps, a.chunks, preset_name
                )
            print(
                f"{agent:>14} {n:>9} {r['env_steps_per_s']:>13,.0f} "
                f"{r['grad_steps_per_s']:>13,.1f} {r.get('compile_s', float('nan')):>10.1f}"
            )
            if not a.no_record:
                append_result(
                    "train_throughput",
                    a.env,
                    agent,
                    n,
                    r["env_steps_per_s"],
                    "env_steps_per_s",
                    device,
                    extra={
                        "physics": a.physics,
                        "batch_size": a.batch_size,
                        "grad_steps_per_s": r["grad_steps_per_s"],
                    },
                )


if __name__ == "__main__":
    main()
