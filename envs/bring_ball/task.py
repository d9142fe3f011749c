"""The bring_ball task of Section 4.1.1: reach -> grasp -> place, and its count-bonus features.

Φ_task = Φ_reach + g_grasp · Φ_place (Eq. 4.2), upper bound 25 + 100 = 125, with
- Φ_reach = 25 · Φ(|grasp site - ball|), Φ_place = 100 · Φ(|ball - target|), Φ of Eq. (4.1) in
  its DM Control reading (`tolerance_potential`, scale 0.8);
- g_grasp (our thresholds, from the model's geometry; the thesis gives none):
  * the ball's centre is within `GRASP_RADIUS` = 0.015 m of the `grasp` site, the point between
    the fingers 0.065 m out of the hand: less than the ball's radius (0.022 m), so the ball is
    inside the hand; a held ball sits ~2 mm from the site, while a ball on the floor under the
    open gripper stays >= 0.019 m away (the open fingertips touch the floor first);
  * the fingertips are closer than `GRASP_WIDTH` = 2·(ball radius + fingertip radius) = 0.060 m:
    closer than they would be touching the ball's widest part, so they wrap around it (a held
    ball measures ~0.030 m; an open gripper 0.080 m at rest, 0.104 m fully open).

Count features (Section 4.1.1, Eq. 2.16 with ξ = 10): gripper-ball distance (20 log bins over
[0.01, 0.1] m), gripper angle (10° bins), fingertip distance (10 bins over [0, 0.08] m).
All functions take the `task_state` dict of one state (`observation.task_state`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from seqsoac_jax.tasks import (
    AngleBins,
    FeatureBins,
    Gate,
    LogBins,
    Potential,
    SequentialTask,
    UniformBins,
    tolerance_potential,
)

SCALE = 0.8
REACH_MULTIPLIER = 25.0
PLACE_MULTIPLIER = 100.0
UPPER_BOUND = REACH_MULTIPLIER + PLACE_MULTIPLIER  # 125
GRASP_RADIUS = 0.015
GRASP_WIDTH = 2 * (0.022 + 0.008)
COUNT_XI = 10.0
GRASP_OPTION = 1


def gripper_ball_distance(s) -> jax.Array:
    return jnp.linalg.norm(s["grasp"] - s["ball"])


def ball_target_distance(s) -> jax.Array:
    return jnp.linalg.norm(s["ball"] - s["target"])


def reach_potential(s) -> jax.Array:
    """Φ_reach (Eq. 4.1 with multiplier 25)."""
    return tolerance_potential(gripper_ball_distance(s), SCALE, REACH_MULTIPLIER)


def place_potential(s) -> jax.Array:
    """Φ_place (Eq. 4.1 with multiplier 100)."""
    return tolerance_potential(ball_target_distance(s), SCALE, PLACE_MULTIPLIER)


def make_grasp_gate(radius: float = GRASP_RADIUS, width: float = GRASP_WIDTH):
    """g_grasp: ball centre near the grasp site and the fingertips closed around it."""

    def grasped(s) -> jax.Array:
        return (gripper_ball_distance(s) < radius) & (s["fingertip_distance"] < width)

    return grasped


def make_task(grasp_radius: float = GRASP_RADIUS, grasp_width: float = GRASP_WIDTH):
    """SequentialTask([Potential(reach), Gate(grasp), Potential(place)]) of Eq. (4.2)."""
    return SequentialTask(
        [
            Potential(reach_potential, "reach"),
            Gate(make_grasp_gate(grasp_radius, grasp_width), "grasp"),
            Potential(place_potential, "place"),
        ]
    )


COUNT_BINS = FeatureBins(
    [
        LogBins(0.01, 0.1, 20, base=10.0),
        AngleBins(math.radians(10.0)),
        UniformBins(0.0, 0.08, 10),
    ]
)


def count_features(s) -> jax.Array:
    """[gripper-ball distance, gripper angle, fingertip distance] (Section 4.1.1)."""
    return jnp.stack([gripper_ball_distance(s), s["hand_angle"], s["fingertip_distance"]])
