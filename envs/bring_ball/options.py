"""The three options of bring_ball: default actions (Section 4.1.2) and masks (Tables 4.2-4.4).

Action = [root, shoulder, elbow, wrist, grasp] in [-1, 1] (ctrlrange of every motor; gears
12, 8, 4, 2, 2). The grasp motor drives the tendon 0.5·(thumb + finger): +1 closes the fingers
(fingertips 0.014 m apart when closed on nothing), -1 opens them fully (0.104 m).

- reach: arm torques learned (dims 0-3); gripper at maximum opening (-1).
- grasp: nothing learned (no actor); arm torques 0, gripper at maximum closing (+1).
- place: arm torques learned; gripper `PLACE_CLOSING` = 0.5 (a moderate closing torque, half
  the maximum: our choice, the thesis gives no number) while grasped (stage_values[1] > 0.5),
  else 0.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import OptionSpec, option_specs

ACTION_SIZE = 5
ARM_DIMS = (0, 1, 2, 3)
GRIPPER_DIM = 4
OPEN, CLOSE = -1.0, 1.0
PLACE_CLOSING = 0.5

# Tables 4.2 (actors), 4.3 (critics), 4.4 (terminations), by observation names.
ACTOR_INPUTS = {
    "reach": ("arm_pos", "gripper_pos", "arm_vel", "hand_pose", "object_pos"),
    "grasp": (),
    "place": ("arm_pos", "gripper_pos", "arm_vel", "object_pos", "target_pos"),
}
CRITIC_INPUTS = {
    "reach": ("arm_pos", "gripper_pos", "arm_vel", "hand_pose", "object_pos", "target_pos"),
    "grasp": ("gripper_pos", "hand_pose", "object_pos", "target_pos"),
    "place": ("gripper_pos", "arm_vel", "hand_pose", "object_pos", "target_pos"),
}
TERMINATION_INPUTS = {
    "reach": ("gripper_pos", "arm_vel", "gripper_vel", "hand_pose", "object_pos"),
    "grasp": ("gripper_pos", "hand_pose", "object_pos"),
    "place": ("gripper_pos", "hand_pose", "object_pos"),
}


def _with_gripper(value: jax.Array) -> jax.Array:
    return jnp.zeros((ACTION_SIZE,), jnp.float32).at[GRIPPER_DIM].set(value)


def reach_default(obs: jax.Array, stage_values: jax.Array) -> jax.Array:
    del obs, stage_values
    return _with_gripper(jnp.float32(OPEN))


def grasp_default(obs: jax.Array, stage_values: jax.Array) -> jax.Array:
    del obs, stage_values
    return _with_gripper(jnp.float32(CLOSE))


def make_place_default(closing: float = PLACE_CLOSING, grasp_stage: int = 1):
    def place_default(obs: jax.Array, stage_values: jax.Array) -> jax.Array:
        del obs
        held = stage_values[grasp_stage] > 0.5
        return _with_gripper(jnp.where(held, closing, 0.0).astype(jnp.float32))

    return place_default


def make_options(place_closing: float = PLACE_CLOSING) -> tuple[OptionSpec, ...]:
    """OptionSpecs reach, grasp, place in chain order."""
    defaults = {
        "reach": (ARM_DIMS, reach_default),
        "grasp": ((), grasp_default),
        "place": (ARM_DIMS, make_place_default(place_closing)),
    }
    return option_specs(defaults, ACTOR_INPUTS, CRITIC_INPUTS, TERMINATION_INPUTS)
