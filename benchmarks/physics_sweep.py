"""What each MJX physics option costs on bring_ball or the door: env steps/s per variant.

Each variant is a base config (bring_ball: `fast` or `fidelity`, envs/bring_ball/model.py; door:
`fast` or `thesis`, envs/door/model.py) with some settings changed, named in those modules'
`VARIANTS` (so that every command, training and evaluation too, takes one as a physics name);
all are timed by
`env_throughput.mjx_steps_per_second` (the full env step, random actions) in one process, so the
ratios between them are like for like. The variants:

- `elliptic` (dm_control's cone; `fast` uses pyramidal): MJX's Newton solver with elliptic
  cones builds a per-contact cone Hessian; pyramidal cones have more rows (2·(condim-1) per
  contact) but only scalar constraints.
- `capK` / `uncapped` (`max_contact_points`; bring_ball's `fast` keeps 8, 16 until 2026-12-17,
  so its earlier rows named `fast` kept 16 and `fast+cap8` is the `fast` of now; `fidelity`
  keeps 10, 12 from 2026-12-21 to 12-24 and 24 before, so its earlier rows kept 12 or 24 and
  `fidelity+cap10` is the `fidelity` of now): MJX tests
  every pair but passes only the K nearest contacts to the solver. Exact while at most K
  contacts are within margin at once (`--variants fast+uncapped --steps 0 --grasp N` counts
  them without a cap).
- `itI/L`: Newton iterations / line-search iterations (`fast`: 5/5; 10/10 until 2026-12-15, so
  earlier rows named `fast` and `fast+dt5` in results.jsonl ran 10/10, and `fast+it5/5` is the
  `fast` of now).
- `dt5`, `dt2`, `dt2.5`: a 0.005, 0.002 or 0.0025 s timestep, 2, 5 or 4 physics steps per 0.01 s
  control step (`fast`: 0.0025 s, 4; `fidelity`: 0.001 s, 10).
- `arm-walls`: the arm links' pairs with the walls kept (`fast` prunes those that
  `envs.bring_ball.model.arm_reach` proves cannot touch; the same physics).
- `while-ls` / `scan-ls`: MJX's line search as a loop that stops when the batch has converged,
  or as MJX's fixed-length scan (envs/mjx_linesearch.py; the same values). `fast` and the
  door's `fast` scan (5 iterations), `fidelity` and the door's `thesis` loop (50).
- `dm-lstol`: dm_control's line-search tolerance (0.01; `fidelity` asks 100 since
  2026-12-21, night, the slope float32 resolves: envs/bring_ball/model.py). Every earlier row
  of `fidelity` or a `fidelity+...` variant ran 0.01.
- `highest` / `tf32`: the physics' matrix products at float32 or at JAX's default, which an
  NVIDIA GPU from Ampere on runs in TF32 (envs/solver_options.py; a CPU computes float32 either
  way). `fidelity` and the door's `thesis` ask for float32 (since 2026-12-16, evening: earlier
  GPU rows of `fidelity` ran TF32), `fast` keeps the default.

The door's `fast` keeps 8 contacts and 5/5 iterations at 0.005 s x 10 (the thesis's 10
controller outputs per action, so the timestep is not swept); until 2026-12-15 it ran 10/10, so
earlier door rows named `fast` in results.jsonl ran 10/10 and `fast+it5/5` is the `fast` of
then; until that evening it kept 12 contacts (`fast+cap12`), so `fast+cap8` rows are the `fast`
of now.
`--grasp N` then runs the scripted controller under each variant from N initial states:
bring_ball's grasps in MJX, the door's openings on CPU MuJoCo with the same solver options
(`envs.door.scripted.opener_table`), or with `--mjx-opener` in MJX, where the contact cap applies.

    python -m benchmarks.physics_sweep --model-dir exported_models/bring_ball --num-envs 4096
    python -m benchmarks.physics_sweep --env door --model-dir exported_models/door --num-envs 8192

One JSON line per figure goes to benchmarks/results.jsonl (config = the variant's name).
"""

from __future__ import annotations

import argparse
import datetime

from benchmarks.env_throughput import RESULTS, append, mjx_steps_per_second
from benchmarks.record import DEVICE_LOOPS_HELP, device_loops_suffix, device_name, git_commit
from envs import mjx_small_cholesky, mjx_tree_barrier
from envs.bring_ball import model as bring_ball_model
from envs.bring_ball.fidelity import grasp_table
from envs.door import model as door_model
from envs.door.scripted import opener_table

VARIANTS = {"bring_ball": bring_ball_model.VARIANTS, "door": door_model.VARIANTS}


def register(env: str, name: str) -> str:
    """Register the variant `name` ("<base>+<changes>") of `env` as a physics config (every
    command resolves a variant's name by itself; this makes it appear in PHYSICS now)."""
    (bring_ball_model if env == "bring_ball" else door_model).physics_config(name)
    return name


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="bring_ball", choices=list(VARIANTS))
    p.add_argument("--variants", nargs="+", default=None, help="default: all of the env's")
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096])
    p.add_argument("--steps", type=int, default=100, help="steps per timed scan; 0: none")
    p.add_argument("--model-dir", default=None)
    p.add_argument(
        "--grasp",
        type=int,
        default=0,
        help="then the scripted controller's table over N initial states (bring_ball: grasps, "
        "MJX; door: openings, CPU MuJoCo, or MJX with --mjx-opener)",
    )
    p.add_argument(
        "--mjx-opener",
        action="store_true",
        help="door: run the scripted opener's control steps in MJX (so the contact cap applies)",
    )
    p.add_argument("--no-record", action="store_true")
    p.add_argument("--device-loops", action="store_true", help=DEVICE_LOOPS_HELP)
    args = p.parse_args(argv)
    variants = VARIANTS[args.env]
    names = args.variants or list(variants)
    unknown = [n for n in names if n not in variants]
    if unknown:
        p.error(f"unknown {args.env} variants {unknown}; valid: {list(variants)}")
    # `SEQSOAC_MJX_TREE_BARRIER=0` times MJX without envs/mjx_tree_barrier.py's barrier,
    # `SEQSOAC_MJX_SMALL_CHOLESKY=1` with envs/mjx_small_cholesky.py's unrolled factorizations.
    suffix = device_loops_suffix(args.device_loops)
    suffix += "" if mjx_tree_barrier.install() else "+no-tree-barrier"
    suffix += "+small-cholesky" if mjx_small_cholesky.install() else ""
    base = {
        "benchmark": "physics_sweep",
        "env": args.env,
        "device": device_name(),
        "date": datetime.date.today().isoformat(),
        "commit": git_commit(),
        "unit": "env_steps_per_s",
    }
    for name in names:
        for n in args.num_envs if args.steps > 0 else ():
            physics = register(args.env, name)
            value = mjx_steps_per_second(physics, n, args.steps, args.model_dir, args.env)
            row = {**base, "config": name + suffix, "num_envs": n, "value": value}
            append(row, None if args.no_record else RESULTS)
            print(f"{name + suffix:<40} num_envs={n:>6}: {value:>12,.0f} env steps/s", flush=True)
    physics = [register(args.env, n) for n in names] if args.grasp else []
    if physics and args.env == "door":
        opener_table(physics, args.grasp, model_dir=args.model_dir, mjx=args.mjx_opener)
    elif physics:
        grasp_table(physics, args.grasp, 450, seed=0, model_dir=args.model_dir)


if __name__ == "__main__":
    main()
