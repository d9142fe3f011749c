"""Env steps per second of bring_ball (or `--env door`): MJX configs vs dm_control (robosuite).

MJX: `BatchedEnv(BringBall(physics=...), N).step` with uniform random actions under `jax.jit` +
`lax.scan`, per num_envs. Each figure times one scan of `--steps` steps after a warm-up scan
of the same length (compile + first run) that it continues from, so with the default 500 steps
every timed window holds exactly one batch auto-reset, as training would.
dm_control: `suite.load("manipulator", "bring_ball")` stepped with random actions, in one
process and in one process per core (multiprocessing); skipped when dm_control is missing.
The door's reference is robosuite's own Door (Jaco, OSC_POSE, 10 physics steps per action,
`benchmarks.door_reference.throughput`) in one process; skipped when robosuite is missing.

    python -m benchmarks.env_throughput --model-dir exported_model/ --num-envs 256 1024 4096
    python -m envs.bring_ball.model --export exported_model/   # on a machine with dm_control

One JSON line per figure is appended to `--out` (benchmarks/results.jsonl by default).
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import multiprocessing
import os
import pathlib
import time

import jax
import numpy as np

from benchmarks.record import (
    DEVICE_LOOPS_HELP,
    cpu_name,
    device_loops_suffix,
    device_name,
    git_commit,
    write_row,
)

DEFAULT_NUM_ENVS = (256, 1024, 4096, 16384)
RESULTS = pathlib.Path(
    os.environ.get("SEQSOAC_RESULTS", pathlib.Path(__file__).with_name("results.jsonl"))
)


def random_rollout(env, state, key: jax.Array, steps: int):
    """`steps` steps of the batched env `env` (a `BatchedEnv`) under uniform random actions in
    one `lax.scan`; returns the last state."""

    def body(s, k):
        a = jax.random.uniform(k, (env.num_envs, env.env.action_size), minval=-1.0, maxval=1.0)
        return env.step(s, a), None

    return jax.lax.scan(body, state, jax.random.split(key, steps))[0]


def mjx_steps_per_second(
    physics: str, num_envs: int, steps: int, model_dir: str | None, env_name: str = "bring_ball"
) -> float:
    """Env steps/s of one timed scan of `steps` batched steps (after an equal warm-up scan)."""
    import envs
    from envs.wrappers import BatchedEnv

    env = BatchedEnv(envs.make(env_name, physics=physics, model_dir=model_dir), num_envs)
    run = jax.jit(lambda state, key: random_rollout(env, state, key, steps))
    state = jax.block_until_ready(jax.jit(env.reset)(jax.random.PRNGKey(0)))
    state = jax.block_until_ready(run(state, jax.random.PRNGKey(1)))  # compile + warm-up
    start = time.perf_counter()
    jax.block_until_ready(run(state, jax.random.PRNGKey(2)))
    return num_envs * steps / (time.perf_counter() - start)


def _dm_control_worker(seed: int, steps: int, barrier=None, results=None) -> tuple[int, float]:
    """Step dm_control's bring_ball `steps` times; (steps, seconds), load time excluded."""
    from dm_control import suite

    env = suite.load("manipulator", "bring_ball", task_kwargs={"random": seed})
    spec, rng = env.action_spec(), np.random.default_rng(seed)
    ts = env.reset()
    if barrier is not None:
        barrier.wait()  # all processes step at the same time
    start = time.perf_counter()
    for _ in range(steps):
        if ts.last():
            ts = env.reset()
        ts = env.step(rng.uniform(spec.minimum, spec.maximum))
    out = (steps, time.perf_counter() - start)
    if results is not None:
        results.put(out)
    return out


def dm_control_steps_per_second(num_procs: int, steps: int) -> float:
    """Env steps/s of dm_control's bring_ball over `num_procs` concurrent processes.

    Total steps / the slowest process's stepping time (model loading and process start-up are
    not counted; the episode resets dm_control does every 1000 steps are).
    """
    if num_procs == 1:
        n, seconds = _dm_control_worker(0, steps)
        return n / seconds
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(num_procs), ctx.Queue()
    procs = [
        ctx.Process(target=_dm_control_worker, args=(i, steps, barrier, results))
        for i in range(num_procs)
    ]
    for p in procs:
        p.start()
    outs = [results.get() for _ in procs]
    for p in procs:
        p.join()
    return sum(n for n, _ in outs) / max(t for _, t in outs)


def append(row: dict, out: pathlib.Path | None) -> None:
    """Write one figure as soon as it is measured, so a run cut short keeps what it measured."""
    if out is not None:
        write_row(row, out)


def record(rows: list[dict], out: pathlib.Path | None) -> None:
    print(f"\n{'config':<18}{'num_envs':>10}{'env steps/s':>16}   device")
    for r in rows:
        print(f"{r['config']:<18}{r['num_envs']:>10}{r['value']:>16,.0f}   {r['device']}")
    if out is not None:
        print(f"\nappended {len(rows)} lines to {out}")


DEFAULT_CONFIGS = {"bring_ball": ("fast", "fidelity"), "door": ("fast", "thesis")}


def _physics_configs(env: str) -> list[str]:
    """The env's physics configs and their variants (envs/<env>/model.py: any command takes
    either by name)."""
    if env == "bring_ball":
        from envs.bring_ball.model import PHYSICS, VARIANTS
    else:
        from envs.door.model import PHYSICS, VARIANTS
    return sorted(set(PHYSICS) | set(VARIANTS))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="bring_ball", choices=["bring_ball", "door"])
    parser.add_argument("--num-envs", type=int, nargs="+", default=list(DEFAULT_NUM_ENVS))
    parser.add_argument(
        "--configs", nargs="*", default=None,
        help="physics configs (default bring_ball: fast fidelity; door: fast thesis); none: no MJX",
    )  # fmt: skip
    parser.add_argument("--steps", type=int, default=500, help="steps per timed scan")
    parser.add_argument("--model-dir", default=None, help="exported model (no dm_control needed)")
    parser.add_argument(
        "--reference-steps", "--dm-control-steps", dest="reference_steps", type=int, default=2000,
        help="steps per process of the CPU reference (dm_control; robosuite for the door); 0: skip",
    )  # fmt: skip
    parser.add_argument(
        "--dm-control-procs", type=int, default=os.cpu_count() or 1,
        help="processes of the N-process dm_control figure (bring_ball; robosuite runs one)",
    )  # fmt: skip
    parser.add_argument("--out", type=pathlib.Path, default=RESULTS)
    parser.add_argument("--no-record", action="store_true", help="print only")
    parser.add_argument("--device-loops", action="store_true", help=DEVICE_LOOPS_HELP)
    args = parser.parse_args(argv)
    suffix = device_loops_suffix(args.device_loops)
    physics_configs = _physics_configs(args.env)
    if args.configs is None:
        args.configs = list(DEFAULT_CONFIGS[args.env])
    unknown = [c for c in args.configs if c not in physics_configs]
    if unknown:  # before anything compiles
        parser.error(f"{args.env} has no physics config {unknown}; choose from {physics_configs}")

    base = {
        "benchmark": "env_throughput",
        "env": args.env,
        "device": device_name(),
        "date": datetime.date.today().isoformat(),
        "commit": git_commit(),
        "unit": "env_steps_per_s",
    }
    rows = []
    for physics in args.configs:
        for n in args.num_envs:
            value = mjx_steps_per_second(physics, n, args.steps, args.model_dir, args.env)
            rows.append({**base, "config": physics + suffix, "num_envs": n, "value": value})
            append(rows[-1], None if args.no_record else args.out)
            print(f"{physics + suffix} num_envs={n}: {value:,.0f} env steps/s", flush=True)

    reference = "dm_control" if args.env == "bring_ball" else "robosuite"
    if args.reference_steps > 0 and importlib.util.find_spec(reference) is not None:
        cpu = cpu_name()
        if args.env == "bring_ball":
            runs = [(1, "dm_control-1proc"), (args.dm_control_procs, "dm_control-Nproc")]
        else:
            runs = [(1, "robosuite-1proc")]
        for procs, name in runs:
            if args.env == "bring_ball":
                value = dm_control_steps_per_second(procs, args.reference_steps)
            else:
                from benchmarks.door_reference import throughput

                value = throughput(args.reference_steps)
            extra = {}
            if args.env == "door":  # as benchmarks.door_reference records them
                extra = {"physics_steps_per_action": 10, "timestep": 0.005}
                extra["steps"] = args.reference_steps
            rows.append(
                {**base, "config": name, "num_envs": procs, "value": value, "device": cpu, **extra}
            )
            append(rows[-1], None if args.no_record else args.out)
            print(f"{name}: {value:,.0f} env steps/s", flush=True)
    elif args.reference_steps > 0:
        print(f"{reference} is not installed: skipping the {reference} comparison")
    record(rows, None if args.no_record else args.out)


if __name__ == "__main__":
    main()
