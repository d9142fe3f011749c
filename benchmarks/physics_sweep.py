"""What each MJX physics option costs on bring_ball: env steps/s per variant, side by side.

Each variant is `fast` or `fidelity` (envs/bring_ball/model.py) with some settings changed; all
are timed by `env_throughput.mjx_steps_per_second` (the full env step, random actions) in one
process, so the ratios between them are like for like. The variants:

- `elliptic` (dm_control's cone; `fast` uses pyramidal): MJX's Newton solver with elliptic
  cones builds a per-contact cone Hessian; pyramidal cones have more rows (2·(condim-1) per
  contact) but only scalar constraints.
- `capK` / `uncapped` (`max_contact_points`; `fast` keeps 16): MJX tests every pair but passes
  only the K nearest contacts to the solver. Exact while at most K contacts are within margin at
  once (`python -m envs.bring_ball.fidelity --grasp N` counts them).
- `itI/L`: Newton iterations / line-search iterations (`fast`: 10/10).
- `dt5`: a 0.005 s timestep, 2 physics steps per 0.01 s control step (`fast`: 0.0025 s, 4).

    python -m benchmarks.physics_sweep --model-dir exported_models/bring_ball --num-envs 4096

One JSON line per figure goes to benchmarks/results.jsonl (config = the variant's name).
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime

from benchmarks.env_throughput import RESULTS, append, mjx_steps_per_second
from benchmarks.record import device_name, git_commit
from envs import mjx_tree_barrier
from envs.bring_ball.fidelity import grasp_table
from envs.bring_ball.model import PHYSICS, register_physics

VARIANTS = {
    "fast": {},
    "fast+elliptic+uncapped": {"cone": "elliptic", "max_contact_points": None},  # `fast` before
    "fast+elliptic": {"cone": "elliptic"},
    "fast+uncapped": {"max_contact_points": None},
    "fast+cap8": {"max_contact_points": 8},
    "fast+it5/5": {"iterations": 5, "ls_iterations": 5},
    "fast+dt5": {"timestep": 0.005},
    "fast+dt5+it5/5": {"timestep": 0.005, "iterations": 5, "ls_iterations": 5},
    "fidelity": {},
    "fidelity+cap24": {"max_contact_points": 24},
}


def register(name: str) -> str:
    """Register the variant `name` ("<base>+<changes>") as a physics config; returns its name."""
    base = PHYSICS[name.split("+", 1)[0]]
    if name != base.name:
        register_physics(dataclasses.replace(base, name=name, **VARIANTS[name]))
    return name


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096])
    p.add_argument("--steps", type=int, default=100, help="steps per timed scan; 0: none")
    p.add_argument("--model-dir", default=None)
    p.add_argument("--grasp", type=int, default=0, help="then the scripted-grasp table, N envs")
    p.add_argument("--no-record", action="store_true")
    args = p.parse_args(argv)
    # `SEQSOAC_MJX_TREE_BARRIER=0` times MJX without envs/mjx_tree_barrier.py's barrier.
    suffix = "" if mjx_tree_barrier.install() else "+no-tree-barrier"
    base = {
        "benchmark": "physics_sweep",
        "env": "bring_ball",
        "device": device_name(),
        "date": datetime.date.today().isoformat(),
        "commit": git_commit(),
        "unit": "env_steps_per_s",
    }
    for name in args.variants:
        for n in args.num_envs if args.steps > 0 else ():
            value = mjx_steps_per_second(register(name), n, args.steps, args.model_dir)
            row = {**base, "config": name + suffix, "num_envs": n, "value": value}
            append(row, None if args.no_record else RESULTS)
            print(f"{name + suffix:<40} num_envs={n:>6}: {value:>12,.0f} env steps/s", flush=True)
    if args.grasp:
        names = [register(name) for name in args.variants]
        grasp_table(names, args.grasp, 450, seed=0, model_dir=args.model_dir)


if __name__ == "__main__":
    main()
