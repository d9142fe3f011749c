"""Table 4.10's 53 observations and the task state, read from one mjx.Data (after kinematics).

Order and names (Table 4.10): arm_qpos = [sin θ (7), cos θ (7)], gripper_qpos (6), arm_qvel (7),
gripper_qvel (6), eef_pos (grip_site), eef_quat (the right_hand body, qx qy qz qw as robosuite's
robot0_eef_quat), door_pos (door body), handle_pos (handle site), door_angle (hinge), door_to_eef
= door_pos - eef_pos, handle_to_eef = handle_pos - eef_pos (robosuite's sign).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import layout_from_sizes

OBS_LAYOUT = layout_from_sizes(
    [
        ("arm_qpos", 14),
        ("gripper_qpos", 6),
        ("arm_qvel", 7),
        ("gripper_qvel", 6),
        ("eef_pos", 3),
        ("eef_quat", 4),
        ("door_pos", 3),
        ("handle_pos", 3),
        ("door_angle", 1),
        ("door_to_eef", 3),
        ("handle_to_eef", 3),
    ]
)
NUM_HANDLE_POINTS = 7


def observe(ix, d) -> jax.Array:
    q = d.qpos[ix.arm_qpos]
    eef = d.site_xpos[ix.eef_site]
    door = d.xpos[ix.door_body]
    handle = d.site_xpos[ix.handle_site]
    quat = d.xquat[ix.hand_body]
    return jnp.concatenate(
        [
            jnp.sin(q),
            jnp.cos(q),
            d.qpos[ix.gripper_qpos],
            d.qvel[ix.arm_dof],
            d.qvel[ix.gripper_dof],
            eef,
            jnp.concatenate([quat[1:], quat[:1]]),
            door,
            handle,
            d.qpos[ix.hinge_qpos][None],
            door - eef,
            handle - eef,
        ]
    ).astype(jnp.float32)


def _frame_points(d, bodies, local):
    """World positions of points given in body frames: bodies [K], local [K, 3]."""
    return d.xpos[bodies] + jnp.einsum("kij,kj->ki", d.xmat[bodies], local)


def task_state(ix, geo, d) -> dict[str, jax.Array]:
    """What the task's stage functions read (see task.py); `geo` holds the fixed local points."""
    tips = _frame_points(d, ix.distal_bodies, geo.tip_offsets)
    finger_points = jnp.concatenate([d.xpos[ix.proximal_bodies], d.xpos[ix.distal_bodies], tips])
    handle_points = _frame_points(d, np.full(NUM_HANDLE_POINTS, ix.latch_body), geo.handle_line)
    return {
        "eef": d.site_xpos[ix.eef_site],
        "handle": d.site_xpos[ix.handle_site],
        "door_angle": d.qpos[ix.hinge_qpos],
        "finger_joints": d.qpos[ix.gripper_qpos[::2]],
        "finger_points": finger_points,
        "handle_points": handle_points,
    }


class GraspGeometry:
    """Fixed local points of the grasp gate, from the compiled model.

    tip_offsets [3, 3]: each distal finger capsule's fingertip point, in its distal body frame: on
    the capsule's axis, half a radius into its far end cap (inside the finger, not on its skin).
    handle_line [7, 3]: points on the handle box's long axis (its centre line), in the latch
    body frame, spread over 90 % of its length.
    """

    def __init__(self, m, ix):
        import mujoco

        def geom(name):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)

        from envs.door.model import DOOR, FINGERS, GRIPPER

        tips = []
        for f in FINGERS:
            g = geom(f"{GRIPPER}{f}_distal_collision")
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, m.geom_quat[g])
            axis = rot.reshape(3, 3)[:, 2] * (m.geom_size[g, 1] + m.geom_size[g, 0] * 0.5)
            ends = [m.geom_pos[g] + axis, m.geom_pos[g] - axis]
            tips.append(max(ends, key=np.linalg.norm))
        self.tip_offsets = np.array(tips)
        h = geom(f"{DOOR}handle_collision")
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, m.geom_quat[h])
        long_axis = rot.reshape(3, 3)[:, 0] * m.geom_size[h, 0] * 0.9
        t = np.linspace(-1.0, 1.0, NUM_HANDLE_POINTS)[:, None]
        self.handle_line = m.geom_pos[h] + t * long_axis
