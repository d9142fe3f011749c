"""The Door task (Section 4.2.1): Φ_reach, g_grasp, Φ_pull, Eqs. (4.4)/(4.5), count features.

- Φ_reach = tolerance_potential(|eef - handle centre|, 0.8, 25): eef = robosuite's grip_site,
  handle centre = the door's `handle` site: the thesis's "center of the door handle" read as
  the point robosuite's own Door reward reaches for (`handle_pos`), near the bar's free end
  rather than at the middle of its length.
- g_grasp: some test point on the handle's centre line lies in the convex hull of the finger
  points (`hull.in_hull`), and the mean of the three proximal (actuated) finger joints is below
  `GRASP_CLOSED_BELOW` = 0.8 rad (the thesis: 0.55; see there why). Sign convention (checked on
  the model): a finger joint at 0 is closed, 1.51 open (the fingertips meet near the grip site
  as q -> 0); grip action +1 drives q toward 0.
- Φ_pull = tolerance_potential(θ_max - θ, 0.8, 100) with θ the hinge angle and θ_max = 0.4 rad,
  the hinge's range limit in robosuite's door.xml.
- Count features (Section 4.2.1): [eef-handle distance, mean proximal finger joint], binned
  log2 over [2^-5, 2^-3] m and uniformly over [0, 1.51] rad, 10 bins each; ξ = 10, bonus on
  the grasp option.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.door.hull import in_hull
from seqsoac_jax.tasks import (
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
PULL_MULTIPLIER = 100.0
THETA_MAX = 0.4  # rad, the hinge range limit
# rad, mean proximal finger joint. The thesis states 0.55, and robosuite's finger meshes do
# close on the handle bar below that (median 0.453 while the scripted opener pulls with the bar
# between them; 0.55 holds on 84.8 % of those steps: `python -m envs.door.scripted
# --mesh-fingers`). This model's finger capsule chains (model._fit_finger_profiles) stop the
# fingers a little higher (median 0.507): 0.55 holds on 62.9 % of those steps, 0.8 on all (16
# door poses, 2026-12-18; docs/door.md, "Task"). A gate that drops while the bar is held charges
# the option in use Φ_pull (Def. 7) for a grasp it still has, so the default is 0.8;
# `Door(grasp_closed_below=THESIS_GRASP_CLOSED_BELOW)` is the thesis's value.
GRASP_CLOSED_BELOW = 0.8
THESIS_GRASP_CLOSED_BELOW = 0.55
COUNT_XI = 10.0
GRASP_OPTION = 1
COUNT_BINS = FeatureBins(
    [LogBins(2**-5, 2**-3, 10, base=2), UniformBins(0.0, 1.51, 10)],
)


def handle_distance(s) -> jax.Array:
    return jnp.linalg.norm(s["handle"] - s["eef"])


def reach_potential(s) -> jax.Array:
    return tolerance_potential(handle_distance(s), SCALE, REACH_MULTIPLIER)


def bar_between_fingers(s) -> jax.Array:
    """g_grasp's geometric half: some point of the handle's centre line in the finger hull."""
    return jnp.any(in_hull(s["finger_points"], s["handle_points"]))


def grasped(s, closed_below: float = GRASP_CLOSED_BELOW) -> jax.Array:
    return bar_between_fingers(s) & (jnp.mean(s["finger_joints"]) < closed_below)


def make_pull_potential(theta_max: float = THETA_MAX):
    def pull_potential(s) -> jax.Array:
        return tolerance_potential(theta_max - s["door_angle"], SCALE, PULL_MULTIPLIER)

    return pull_potential


def make_task(
    closed_below: float = GRASP_CLOSED_BELOW, theta_max: float = THETA_MAX
) -> SequentialTask:
    """SequentialTask([Potential reach, Gate grasp, Potential pull]): Eq. (4.4)."""
    return SequentialTask(
        [
            Potential(reach_potential, "reach"),
            Gate(lambda s: grasped(s, closed_below), "grasp"),
            Potential(make_pull_potential(theta_max), "pull"),
        ]
    )


def count_features(s) -> jax.Array:
    return jnp.stack([handle_distance(s), jnp.mean(s["finger_joints"])])
