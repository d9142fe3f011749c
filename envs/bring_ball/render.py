"""Frames of a trajectory with `mujoco.Renderer` (CPU: MUJOCO_GL=osmesa or egl)."""

from __future__ import annotations

import mujoco
import numpy as np

from envs.bring_ball.env import BringBall


def render(
    env: BringBall,
    data,
    camera: str = "fixed",
    height: int = 240,
    width: int = 320,
) -> list[np.ndarray]:
    """One RGB frame [H, W, 3] per state of env data stacked along time: [T] (or a batch of one,
    [T, 1]); of its fields only qpos, qvel, mocap_pos and mocap_quat are read."""
    fields = {f: np.asarray(getattr(data, f)) for f in ("qpos", "qvel", "mocap_pos", "mocap_quat")}
    if fields["qpos"].ndim == 3:  # [T, 1, nq]: a batch of one
        if fields["qpos"].shape[1] != 1:
            raise ValueError(f"render takes one env's trajectory, got {fields['qpos'].shape}")
        fields = {k: v[:, 0] for k, v in fields.items()}
    m = env.mj_model
    d = mujoco.MjData(m)
    frames = []
    with mujoco.Renderer(m, height=height, width=width) as renderer:
        for t in range(fields["qpos"].shape[0]):
            for name, value in fields.items():
                getattr(d, name)[:] = value[t]
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=camera)
            frames.append(renderer.render().copy())
    return frames
