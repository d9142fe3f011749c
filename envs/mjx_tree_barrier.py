"""Stop XLA from fusing MJX's kinematic-tree levels into each other.

MJX's `scan.body_tree` (kinematics, com, crb, rne, com_vel, ...) evaluates the body tree one depth
after another, as a Python loop of vmapped level functions; under `jit` that is one straight-line
program. XLA's fusion then duplicates each level's cheap elementwise producers into every consumer
of the next level, so the work grows geometrically with the tree's depth. The door scene (Jaco
arm + three-finger gripper, 12 levels deep) paid for it: `mjx.kinematics` alone ran 293 ms for
one env on the CPU, `BatchedEnv(Door(), 2).step` about 14 s; with an optimisation barrier on each
level's output, 0.20 ms and 3 ms per vmapped physics step of 8 envs (bring_ball, 7 levels: 0.16 ms
either way). The barrier changes no value, only what XLA may fuse.

`install()` wraps `mujoco.mjx._src.scan._nvmap` (the per-level call) once; the env constructors
call it. `SEQSOAC_MJX_TREE_BARRIER=0` leaves MJX untouched (to measure the difference).
"""

from __future__ import annotations

import os
import warnings

import jax


def install() -> bool:
    """Apply the barrier to MJX's tree scans; returns whether it is active."""
    from mujoco.mjx._src import scan

    if os.environ.get("SEQSOAC_MJX_TREE_BARRIER", "1") == "0":
        return False
    if getattr(scan, "_seqsoac_tree_barrier", False):
        return True
    level = getattr(scan, "_nvmap", None)
    if level is None:
        warnings.warn("mjx's scan._nvmap not found: tree scans stay unbarriered", stacklevel=2)
        return False

    def barriered(f, *args):
        out = level(f, *args)
        return None if out is None else jax.lax.optimization_barrier(out)

    scan._nvmap = barriered
    scan._nvmap_unbarriered = level  # for the test that the values are unchanged
    scan._seqsoac_tree_barrier = True
    return True
