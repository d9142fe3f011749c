"""Where a training step spends its time: the env step, the rollout around it, the update.

    python -m benchmarks.learner_breakdown --env bring_ball --physics fast --num-envs 4096

For each agent, each piece of `Learner.step` is jitted and scanned on its own over the same
number of vectorised steps, from a state whose replay counts as full (so every option updates;
the sampled transitions are zeros, which costs the same):
- `env step`: the batched env step alone, random actions;
- `collect`: the whole rollout step (actions from every option's actor, the env step, Def. 7
  rewards, the count bonus, terminations, the next option, the replay insert);
- `update`: one gradient step of every option (replay samples, losses, Adam, targets);
- `step`: collect + `updates_per_step` updates, as training runs it.
`collect - env step` is the rollout's own cost, `step - collect` the learning's. Prints a
table of milliseconds per vectorised step; nothing is recorded.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

import envs
from benchmarks.env_throughput import random_rollout
from benchmarks.record import device_name
from seqsoac_jax.config import TrainConfig
from seqsoac_jax.presets import preset
from seqsoac_jax.train import Learner


def _ms_per_step(run, state, steps: int) -> float:
    """Milliseconds per scanned step of `run(state)` after a compile-and-warm-up call.

    `run` is jitted with its state donated, as training donates it: else every call copies the
    replay buffers once in and once out, which at 10^5-10^6 transitions outweighs a step."""
    run = jax.jit(run, donate_argnums=0)
    state = jax.block_until_ready(run(jax.tree.map(jnp.copy, state)))
    start = time.perf_counter()
    jax.block_until_ready(run(state))
    return 1e3 * (time.perf_counter() - start) / steps


def breakdown(learner: Learner, steps: int) -> dict[str, float]:
    """ms per vectorised step of each piece (see the module docstring)."""
    ts = jax.jit(learner.init)(jax.random.PRNGKey(0))
    full = jnp.full_like(ts.replay.size, ts.replay.capacity)
    ts = ts.replace(replay=ts.replay.replace(size=full))  # every option updates (on zeros)

    def scan(f):
        return lambda ts: jax.lax.scan(lambda s, _: (f(s), None), ts, None, steps)[0]

    def env_only(env_state):
        return random_rollout(learner.benv, env_state, jax.random.PRNGKey(1), steps)

    def collect(ts):
        rng, k = jax.random.split(ts.rng)
        return learner.collect(ts.replace(rng=rng), k)[0]

    def update(ts):
        rng, k = jax.random.split(ts.rng)
        return learner.update(ts.replace(rng=rng), k)[0]

    return {
        "env step": _ms_per_step(env_only, ts.env_state, steps),
        "collect": _ms_per_step(scan(collect), ts, steps),
        "update": _ms_per_step(scan(update), ts, steps),
        "step": _ms_per_step(scan(lambda s: learner.step(s)[0]), ts, steps),
    }


def learner_arguments(description: str, num_envs: bool = True) -> argparse.ArgumentParser:
    """The arguments the learner diagnostics share: env, physics, models, envs (where the
    diagnostic steps envs), batch, agents."""
    p = argparse.ArgumentParser(description=description)
    p.add_argument("--env", default="bring_ball", choices=sorted(envs.REGISTRY))
    p.add_argument("--physics", default="fast")
    p.add_argument("--models", default=None, help="exported models (envs.make_simulated)")
    if num_envs:
        p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--batch-size", type=int, default=4096)
    p.add_argument("--agents", nargs="+", default=["options-chain", "sac"])
    return p


def main(argv: list[str] | None = None) -> None:
    p = learner_arguments(__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=20, help="vectorised steps per timed scan")
    p.add_argument("--preset", default="fast")
    args = p.parse_args(argv)
    env = envs.make_simulated(args.env, args.physics, args.models)
    print(f"device: {device_name()}; {args.env} {args.physics}, {args.num_envs} envs", flush=True)
    for name in args.agents:
        agent = preset(
            args.env,
            args.preset,
            name,
            batch_size=args.batch_size,
            buffer_size=max(4 * args.batch_size, 100_000),
            learning_starts=0,
            updates_per_step=1,
        )
        learner = Learner(env, agent, TrainConfig(num_envs=args.num_envs, chunk_steps=args.steps))
        ms = breakdown(learner, args.steps)
        rate = args.num_envs / ms["step"] * 1e3
        cells = "  ".join(f"{k} {v:8.2f}" for k, v in ms.items())
        print(f"{name:<14} ms per vectorised step: {cells}  ({rate:,.0f} env steps/s)", flush=True)


if __name__ == "__main__":
    main()
