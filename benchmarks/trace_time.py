"""Host time to trace and lower the training programs against the number of vmapped seeds.

    python -m benchmarks.trace_time --env bring_ball --num-envs 8 --chunk-steps 10 --seeds 1 2 3

Tracing the MJX step in Python is most of a run's compile time on either platform; this times it
apart from XLA's compile, for `distributed.init_fn` and `distributed.chunk_fn` (what the
experiment commands run) at each seed count. The seeds should cost no extra tracing: the learner
folds them into the env batch (`Learner.chunk_seeds`), so the env step is traced once, at S x E
envs. Every figure is printed and appended as one JSON line to `benchmarks/results.jsonl`.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp

import envs
from benchmarks.record import append_result, device_name
from seqsoac_jax import distributed
from seqsoac_jax.config import TrainConfig
from seqsoac_jax.presets import preset
from seqsoac_jax.train import Learner


def trace_seconds(env, env_name, agent_name, num_envs, chunk_steps, seeds) -> dict:
    """Seconds to trace and to lower `init_fn` and `chunk_fn` at `seeds` seeds (no XLA compile)."""
    agent = preset(env_name, "fast", agent_name, buffer_size=10_000, learning_starts=0)
    train = TrainConfig(num_envs=num_envs, chunk_steps=chunk_steps, num_seeds=seeds)
    learner = Learner(env, agent, train)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    out = {}
    t = time.perf_counter()
    traced = distributed.init_fn(learner).trace(keys)
    out["init_trace_s"] = time.perf_counter() - t
    t = time.perf_counter()
    traced.lower()
    out["init_lower_s"] = time.perf_counter() - t
    ts = jax.eval_shape(distributed.init_fn(learner), keys)
    t = time.perf_counter()
    traced = distributed.chunk_fn(learner).trace(ts, jnp.int32(0))
    out["chunk_trace_s"] = time.perf_counter() - t
    t = time.perf_counter()
    traced.lower()
    out["chunk_lower_s"] = time.perf_counter() - t
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="bring_ball", choices=("bring_ball", "door", "switches"))
    p.add_argument("--agent", default="options-chain")
    p.add_argument("--physics", default="fast")
    p.add_argument("--models", default=None, help="folder of exported models (bring_ball/, door/)")
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--chunk-steps", type=int, default=10)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2])
    a = p.parse_args()
    env = envs.make_simulated(a.env, a.physics, a.models)
    for s in a.seeds:
        r = trace_seconds(env, a.env, a.agent, a.num_envs, a.chunk_steps, s)
        line = ", ".join(f"{k} {v:.1f}" for k, v in r.items())
        print(f"{a.env} {a.agent} seeds {s} x {a.num_envs} envs: {line}", flush=True)
        append_result(
            "trace_time",
            a.env,
            f"{a.agent}/{a.physics}/seeds{s}",
            a.num_envs,
            r["init_trace_s"] + r["chunk_trace_s"],
            "s traced",
            device_name(),
            {"seeds": s, "chunk_steps": a.chunk_steps, **{k: round(v, 2) for k, v in r.items()}},
        )


if __name__ == "__main__":
    main()
