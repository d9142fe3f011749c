"""A scripted reach-grasp-carry controller on the MJX state: proof that the task is solvable.

Resolved-rate control of the grasp site (x, z) and the hand angle (pointing down, θ = π):
q̇* = J⁺ e + (I - J⁺J)(-k q) with the planar Jacobian of the four arm hinges (axis -y, so a
joint at anchor a moves point p at q̇ · (-(p_z - a_z), p_x - a_x); the hand angle is Σq), a
damped pseudo-inverse J⁺ and a null-space pull of the limited joints towards 0 (keeps them off
their limits). Torque = k_v (q̇* - q̇) + gravity/Coriolis (`qfrc_bias`), divided by the gears.
Phases are read off the state: grasped (the task's gate) -> carry the ball to the target with
the gripper closed; within 0.025 m of the ball -> close on it; else -> open, hover 0.08 m over
the ball until aligned, then descend.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import State
from envs.bring_ball.env import BringBall
from envs.bring_ball.options import grasp_default

CLOSE_DISTANCE = 0.025
HOVER = 0.08
KP, KA, KN = 8.0, 4.0, 2.0
KV = (1.5, 1.0, 0.5, 0.2)


def scripted_action(env: BringBall, state: State, grasp_option=False) -> jax.Array:
    """The controller's action [5] for one (unbatched) state.

    With `grasp_option` (a bool, traced or not) the closing phase is the grasp option's default
    action instead (Section 4.1.2: arm torques 0, gripper fully closing), as under the options
    chain once reach hands over: whether that fixed action closes on the ball."""
    ix, data = env.ix, state.data
    s = env.task_state(data)
    p, ball, target = s["grasp"], s["ball"], s["target"]
    grasped = state.info["stage_values"][1] > 0.5
    near = jnp.linalg.norm(p - ball) < CLOSE_DISTANCE
    aligned = jnp.abs(ball[0] - p[0]) < 0.01
    over_ball = ball + jnp.stack([0.0, jnp.where(aligned, 0.0, HOVER)])
    goal = jnp.where(grasped, target, jnp.where(near, ball, over_ball))
    grip = jnp.where(grasped | near, 1.0, -1.0)

    q, qvel = data.qpos[ix.arm_qpos], data.qvel[ix.arm_qvel]
    r = p - data.xanchor[ix.arm_joints][:, jnp.array([0, 2])]
    jac = jnp.stack([-r[:, 1], r[:, 0], jnp.ones(4)])
    err_angle = jnp.angle(jnp.exp(1j * (jnp.pi - jnp.sum(q))))
    err = jnp.concatenate([jnp.clip(KP * (goal - p), -1.0, 1.0), KA * err_angle[None]])
    pinv = jac.T @ jnp.linalg.inv(jac @ jac.T + 1e-3 * jnp.eye(3))
    null = (jnp.eye(4) - pinv @ jac) @ (-KN * jnp.array([0.0, 1.0, 1.0, 1.0]) * q)
    qd_target = pinv @ err + null
    tau = jnp.asarray(KV) * (qd_target - qvel) + data.qfrc_bias[ix.arm_qvel]
    arm = jnp.clip(tau / jnp.asarray(ix.arm_gear), -1.0, 1.0)
    action = jnp.concatenate([arm, grip[None]]).astype(jnp.float32)
    option = grasp_default(state.obs, state.info["stage_values"])
    return jnp.where(grasp_option & near & ~grasped, option, action)
