"""The three options of the Door task: default actions (Section 4.2.2), masks (Tables 4.11-4.13).

Action = [Δx, Δy, Δz, Δax, Δay, Δaz, grip] in [-1, 1]; grip +1 closes, -1 opens (robosuite's
JacoThreeFingerGripper: "-1 => open, 1 => closed").

- reach: the 6 pose dims learned; grip fixed at maximum opening (-1).
- grasp: nothing learned (no actor, "-" in Table 4.11); pose deltas 0, grip maximum closing (+1).
- pull: the 6 pose dims learned; grip +1 while the grasp gate holds (stage_values[1] > 0.5),
  else 0 (no change of the finger command).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import OptionSpec, option_specs

ACTION_SIZE = 7
POSE_DIMS = (0, 1, 2, 3, 4, 5)
GRIP_DIM = 6
OPEN, CLOSE = -1.0, 1.0

ACTOR_INPUTS = {  # Table 4.11
    "reach": ("arm_qpos", "arm_qvel", "handle_pos", "handle_to_eef"),
    "grasp": (),
    "pull": (
        "arm_qpos", "gripper_qpos", "arm_qvel", "gripper_qvel", "handle_pos", "door_angle",
        "handle_to_eef",
    ),
}  # fmt: skip
_CRITIC_BASE = ("arm_qpos", "gripper_qpos", "arm_qvel", "handle_pos", "door_angle", "handle_to_eef")
CRITIC_INPUTS = {  # Table 4.12
    "reach": _CRITIC_BASE,
    "grasp": _CRITIC_BASE,
    "pull": (*_CRITIC_BASE, "gripper_qvel"),
}
TERMINATION_INPUTS = {  # Table 4.13
    "reach": ("arm_qpos", "arm_qvel", "handle_pos", "handle_to_eef"),
    "grasp": ("gripper_qpos", "gripper_qvel", "handle_to_eef"),
    "pull": ("gripper_qpos", "handle_to_eef"),
}


def _grip(value) -> jax.Array:
    return jnp.zeros((ACTION_SIZE,), jnp.float32).at[GRIP_DIM].set(value)


def reach_default(obs: jax.Array, stage_values: jax.Array) -> jax.Array:
    del obs, stage_values
    return _grip(OPEN)


def grasp_default(obs: jax.Array, stage_values: jax.Array) -> jax.Array:
    del obs, stage_values
    return _grip(CLOSE)


def pull_default(obs: jax.Array, stage_values: jax.Array, grasp_stage: int = 1) -> jax.Array:
    del obs
    return _grip(jnp.where(stage_values[grasp_stage] > 0.5, CLOSE, 0.0).astype(jnp.float32))


def make_options() -> tuple[OptionSpec, ...]:
    """OptionSpecs reach, grasp, pull in chain order."""
    defaults = {
        "reach": (POSE_DIMS, reach_default),
        "grasp": ((), grasp_default),
        "pull": (POSE_DIMS, pull_default),
    }
    return option_specs(defaults, ACTOR_INPUTS, CRITIC_INPUTS, TERMINATION_INPUTS)
