"""Frames of a Door trajectory with `mujoco.Renderer` (states of a batch of one, or a sequence)."""

from __future__ import annotations

import copy

import jax
import mujoco
import numpy as np
from mujoco import mjx

from envs.door.model import set_door_pose_mujoco


def render(env, datas, camera: str = "frontview", height: int = 240, width: int = 320):
    """RGB frames [T, H, W, 3] of mjx.Data stacked along a leading axis (e.g. a rollout)."""
    m = copy.copy(env.mj_model)  # each frame poses the door in it (model.set_door_pose_mujoco)
    leaves = jax.tree.leaves(datas.qpos)
    n = leaves[0].shape[0]
    d = mujoco.MjData(m)
    frames = []
    with mujoco.Renderer(m, height=height, width=width) as renderer:
        for t in range(n):
            one = jax.tree.map(lambda x, t=t: x[t], datas)
            mjx.get_data_into(d, m, one)
            set_door_pose_mujoco(m, d, env.ix, d.mocap_pos[0].copy(), d.mocap_quat[0].copy())
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=camera)
            frames.append(renderer.render().copy())
    return np.stack(frames)
