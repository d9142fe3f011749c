"""Simulation options shared by the MuJoCo envs' physics configs (`None` keeps the model's).

`matmul_precision` is the precision of the physics' matrix products. A CPU computes them in
float32 whatever is asked; an NVIDIA GPU from Ampere on computes float32 products at JAX's
default precision in TF32 (10-bit mantissa inputs), MJX's solver and the door's controller
included. `None` keeps JAX's default (the throughput configs); "highest" asks for float32 on
every backend, so that a config meant to match the reference simulator (bring_ball `fidelity`,
the door's `thesis` and `robosuite`) computes on a GPU what the CPU fidelity tests measured.

`named_config` picks an env's physics config by name, variants ("<base>+<change>") included.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Any

import jax
import mujoco

CONES = ("pyramidal", "elliptic")
MATMUL_PRECISIONS = (None, "highest")


def check_matmul_precision(value: str | None, owner: str) -> str | None:
    """`value` if it is one of `MATMUL_PRECISIONS`; a ValueError naming `owner` otherwise."""
    if value not in MATMUL_PRECISIONS:
        raise ValueError(f"{owner}: unknown matmul_precision {value!r}; valid: {MATMUL_PRECISIONS}")
    return value


# Resets run at float32 under every config: once per episode, so cheap, and the reset
# distribution (which candidate passes the penetration test, the arm's kinematics) is then the
# same for every physics config on every backend; envs.bring_ball.fidelity relies on it.
RESET_PRECISION = "highest"
# The door's controller is float32 under every config: near a singularity TF32 inputs would put
# errors at its pivot floor (envs/door/osc.py: `torques`).
CONTROLLER_PRECISION = "highest"


def matmul_precision(value: str | None):
    """Trace the block's matrix products at `value` (None: JAX's default, no context)."""
    return contextlib.nullcontext() if value is None else jax.default_matmul_precision(value)


def set_options(
    m: mujoco.MjModel,
    timestep: float | None = None,
    iterations: int | None = None,
    ls_iterations: int | None = None,
    cone: str | None = None,
    ls_tolerance: float | None = None,
) -> mujoco.MjModel:
    """Write the given solver options into `m` (in place; returns it)."""
    if timestep is not None:
        m.opt.timestep = timestep
    if iterations is not None:
        m.opt.iterations = iterations
    if ls_iterations is not None:
        m.opt.ls_iterations = ls_iterations
    if ls_tolerance is not None:
        m.opt.ls_tolerance = ls_tolerance
    if cone is not None:
        if cone not in CONES:
            raise ValueError(f"unknown cone {cone!r}; valid: {CONES}")
        m.opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{cone.upper()}")
    return m


def named_config(name: str, configs: dict, variants: dict[str, dict], derive: Callable) -> Any:
    """`configs[name]`. A `variants` name ("<base>+<change>") is derived from its base config on
    first use, `derive(base, name, changes)`, and added to `configs`, so that every command
    takes it by name. `ValueError` naming the valid ones otherwise."""
    if name not in configs and name in variants:
        configs[name] = derive(configs[name.split("+", 1)[0]], name, variants[name])
    if name not in configs:
        bases = sorted(k for k in configs if "+" not in k)
        raise ValueError(
            f"unknown physics {name!r}; valid choices: {bases}, or a variant: "
            f"{sorted((set(variants) | set(configs)) - set(bases))}"
        )
    return configs[name]
