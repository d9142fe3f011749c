"""Initial states: robosuite's Door placement and Jaco's initial joints with robosuite's noise.

- Door (robosuite Door._load_model's UniformRandomSampler, reference = table offset
  (-0.2, -0.35, 0.8), on top: z = 0.8 + 0.3 for the door's bottom site at -0.3): x offset
  U(0.07, 0.09), y offset U(-0.01, 0.01), yaw U(-π/2 - 0.25, -π/2) about z. It is written to
  the door's pose marker (mocap) in mjx.Data (model.set_door_pose), which `model.posed_model`
  turns into the door root's body_pos/quat inside the step.
- Arm: Jaco's init_qpos + N(0, 0.02²) per joint (initialization_noise "default": magnitude
  0.02, gaussian); gripper joints at the gripper's init_qpos; velocities 0. The finger command
  starts at 0 (robosuite's gripper current_action = 0, i.e. ctrl at the middle of 0..1.51).
- The noisy arm configuration is also the nullspace posture of the controller (robosuite makes
  its controller at reset, with initial_joint = the joint positions then).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs.door.model import (
    ARM_INIT_QPOS,
    DOOR_Z,
    GRIPPER_INIT_QPOS,
    TABLE_OFFSET,
    posed_model,
    set_door_pose,
)


@dataclasses.dataclass(frozen=True)
class ResetConfig:
    noise: float = 0.02  # std of the arm joint noise (rad)
    x_range: tuple[float, float] = (0.07, 0.09)
    y_range: tuple[float, float] = (-0.01, 0.01)
    yaw_range: tuple[float, float] = (-np.pi / 2 - 0.25, -np.pi / 2)
    door_z: float = DOOR_Z  # fixed: robosuite samples x, y and yaw only


def sample_door_pose(cfg: ResetConfig, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    kx, ky, kr = jax.random.split(key, 3)
    x = TABLE_OFFSET[0] + jax.random.uniform(kx, (), minval=cfg.x_range[0], maxval=cfg.x_range[1])
    y = TABLE_OFFSET[1] + jax.random.uniform(ky, (), minval=cfg.y_range[0], maxval=cfg.y_range[1])
    yaw = jax.random.uniform(kr, (), minval=cfg.yaw_range[0], maxval=cfg.yaw_range[1])
    pos = jnp.stack([x, y, jnp.float32(cfg.door_z)])
    quat = jnp.stack([jnp.cos(yaw / 2), 0.0, 0.0, jnp.sin(yaw / 2)])
    return pos, quat


def initial_data(ix, cfg: ResetConfig, m: mjx.Model, data0: mjx.Data, key: jax.Array):
    """(mjx.Data after kinematics, arm posture [7]) of a freshly sampled initial state."""
    k_door, k_arm = jax.random.split(key)
    door_pos, door_quat = sample_door_pose(cfg, k_door)
    arm = jnp.asarray(ARM_INIT_QPOS) + cfg.noise * jax.random.normal(k_arm, (7,))
    qpos = data0.qpos.at[ix.arm_qpos].set(arm).at[ix.gripper_qpos].set(GRIPPER_INIT_QPOS)
    ctrl = data0.ctrl.at[ix.gripper_actuators].set(0.5 * 1.51)
    d = data0.replace(
        qpos=qpos.astype(data0.qpos.dtype),
        qvel=jnp.zeros_like(data0.qvel),
        ctrl=ctrl.astype(data0.ctrl.dtype),
    )
    d = set_door_pose(d, door_pos, door_quat)
    return mjx.kinematics(posed_model(m, ix, d), d), arm.astype(jnp.float32)
