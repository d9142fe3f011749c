"""The 44 observations of Table 4.1 and the positions the task reads, from one `mjx.Data`.

Matches dm_control's `Bring.get_observation` (fully observable) value for value:
`bounded_joint_pos` = (sin, cos) per joint, interleaved; `joint_vel`; `touch` = log1p of the
five touch sensors; `body_2d_pose` = (x, z, qw, qy). dm_control's `arm_pos` / `arm_vel` cover
eight joints; Table 4.1 splits them into the four arm joints and the four gripper joints
(finger, fingertip, thumb, thumbtip, dm_control's order).

`data` must have its position-dependent fields up to date with `qpos` (the env runs
`mjx.kinematics` after the substeps, as dm_control runs `mj_step1` after `mj_step2`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import layout_from_sizes
from envs.bring_ball.model import ModelIndex

OBS_SIZES = (
    ("arm_pos", 8),
    ("gripper_pos", 8),
    ("arm_vel", 4),
    ("gripper_vel", 4),
    ("touch", 5),
    ("hand_pose", 4),
    ("object_pos", 2),
    ("object_ori", 2),
    ("object_vel", 3),
    ("target_pos", 2),
    ("target_ori", 2),
)
OBS_LAYOUT = layout_from_sizes(OBS_SIZES)
OBS_SIZE = sum(n for _, n in OBS_SIZES)  # 44


def _bounded(q: jax.Array) -> jax.Array:
    return jnp.stack([jnp.sin(q), jnp.cos(q)], -1).reshape(-1)


def _xz(v: jax.Array) -> jax.Array:
    return v[..., jnp.array([0, 2])]  # x, z of a position; qw, qy of a quaternion


def observe(ix: ModelIndex, data) -> jax.Array:
    """Table 4.1, in its order (`OBS_LAYOUT`); float32 [44]."""
    parts = (
        _bounded(data.qpos[ix.arm_qpos]),
        _bounded(data.qpos[ix.gripper_qpos]),
        data.qvel[ix.arm_qvel],
        data.qvel[ix.gripper_qvel],
        jnp.log1p(data.sensordata[ix.touch]),
        _xz(data.xpos[ix.hand]),
        _xz(data.xquat[ix.hand]),
        _xz(data.xpos[ix.ball]),
        _xz(data.xquat[ix.ball]),
        data.qvel[ix.ball_qvel],
        _xz(data.xpos[ix.target]),
        _xz(data.xquat[ix.target]),
    )
    return jnp.concatenate(parts).astype(jnp.float32)


def task_state(ix: ModelIndex, data) -> dict[str, jax.Array]:
    """The positions the stage and count-feature functions read (x-z plane), once per step."""
    hand_q = data.xquat[ix.hand]
    return {
        "grasp": _xz(data.site_xpos[ix.grasp_site]),
        "ball": _xz(data.xpos[ix.ball]),
        "target": _xz(data.xpos[ix.target]),
        "fingertip_distance": jnp.linalg.norm(
            _xz(data.xpos[ix.fingertip]) - _xz(data.xpos[ix.thumbtip])
        ),
        # Rotation of the hand about +y: q = (cos θ/2, 0, sin θ/2, 0).
        "hand_angle": 2.0 * jnp.arctan2(hand_q[2], hand_q[0]),
    }
