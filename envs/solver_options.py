"""Simulation options shared by the MuJoCo envs' physics configs (`None` keeps the model's)."""

from __future__ import annotations

import mujoco

CONES = ("pyramidal", "elliptic")


def set_options(
    m: mujoco.MjModel,
    timestep: float | None = None,
    iterations: int | None = None,
    ls_iterations: int | None = None,
    cone: str | None = None,
) -> mujoco.MjModel:
    """Write the given solver options into `m` (in place; returns it)."""
    if timestep is not None:
        m.opt.timestep = timestep
    if iterations is not None:
        m.opt.iterations = iterations
    if ls_iterations is not None:
        m.opt.ls_iterations = ls_iterations
    if cone is not None:
        if cone not in CONES:
            raise ValueError(f"unknown cone {cone!r}; valid: {CONES}")
        m.opt.cone = getattr(mujoco.mjtCone, f"mjCONE_{cone.upper()}")
    return m
