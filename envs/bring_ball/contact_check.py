"""Analytic "is anything touching?" for reset candidates: dm_control's `ncon == 0`, cheaply.

Every geom of a collision pair here is a plane, a sphere or a capsule, so each pair's distance
is exact and closed-form: a sphere is a capsule of zero length, a capsule is a segment with a
radius, and the distance of two is the distance of their segments minus both radii (of a plane
and a capsule: the lower end's height over the plane minus the radius). The pairs are MuJoCo's
own (`mjx` collision_driver.geom_pairs of the full-contact model: contype/conaffinity, parent
and same-body filtering), fixed at construction. It needs only `mjx.kinematics`, which compiles
far faster than `mjx.collision` over the 133 pairs of the full model.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco.mjx._src import collision_driver

_PLANE, _SPHERE, _CAPSULE = (
    mujoco.mjtGeom.mjGEOM_PLANE,
    mujoco.mjtGeom.mjGEOM_SPHERE,
    (mujoco.mjtGeom.mjGEOM_CAPSULE),
)


@dataclasses.dataclass(frozen=True)
class ContactPairs:
    """Static pair lists of a model: (plane, round geom) and (round geom, round geom)."""

    plane_pairs: np.ndarray  # [P, 2] geom ids: plane, sphere/capsule
    round_pairs: np.ndarray  # [Q, 2] geom ids
    radius: np.ndarray  # [ngeom]
    half_length: np.ndarray  # [ngeom] (0 for spheres)

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> ContactPairs:
        plane, rnd = [], []
        for g1, g2, _ in collision_driver.geom_pairs(m):
            t1, t2 = m.geom_type[g1], m.geom_type[g2]
            if {t1, t2} - {_PLANE, _SPHERE, _CAPSULE}:
                raise NotImplementedError(f"geom types {t1}, {t2} in the reset contact check")
            if t1 == _PLANE:
                plane.append((g1, g2))
            elif t2 == _PLANE:
                plane.append((g2, g1))
            else:
                rnd.append((g1, g2))
        half = np.where(m.geom_type == _CAPSULE, m.geom_size[:, 1], 0.0)
        return cls(
            np.array(plane, np.int32).reshape(-1, 2),
            np.array(rnd, np.int32).reshape(-1, 2),
            m.geom_size[:, 0].astype(np.float32),
            half.astype(np.float32),
        )


def _segment_distance(p1, q1, p2, q2) -> jax.Array:
    """Distance between segments [p1, q1] and [p2, q2] (Ericson, Real-Time Collision Det. 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    c, b = d1 @ r, d1 @ d2
    eps = 1e-12
    denom = a * e - b * b
    s = jnp.where(denom > eps, jnp.clip((b * f - c * e) / jnp.maximum(denom, eps), 0, 1), 0.0)
    t = jnp.where(e > eps, (b * s + f) / jnp.maximum(e, eps), 0.0)
    # Re-clamp t, then recompute s for the clamped t.
    s = jnp.where(t < 0, jnp.where(a > eps, jnp.clip(-c / jnp.maximum(a, eps), 0, 1), 0.0), s)
    s = jnp.where(t > 1, jnp.where(a > eps, jnp.clip((b - c) / jnp.maximum(a, eps), 0, 1), 0.0), s)
    t = jnp.clip(t, 0, 1)
    return jnp.linalg.norm((p1 + d1 * s) - (p2 + d2 * t))


def min_distance(pairs: ContactPairs, geom_xpos: jax.Array, geom_xmat: jax.Array) -> jax.Array:
    """The smallest signed distance over all pairs (< 0: penetration, 0: touching)."""
    axis = geom_xmat.reshape(-1, 3, 3)[:, :, 2]
    half = jnp.asarray(pairs.half_length)[:, None] * axis
    ends0, ends1 = geom_xpos - half, geom_xpos + half
    radius = jnp.asarray(pairs.radius)
    out = [jnp.float32(jnp.inf)]
    if len(pairs.plane_pairs):
        pl, g = pairs.plane_pairs[:, 0], pairs.plane_pairs[:, 1]
        normal, origin = axis[pl], geom_xpos[pl]
        h0 = jnp.sum((ends0[g] - origin) * normal, -1)
        h1 = jnp.sum((ends1[g] - origin) * normal, -1)
        out.append(jnp.min(jnp.minimum(h0, h1) - radius[g]))
    if len(pairs.round_pairs):
        g1, g2 = pairs.round_pairs[:, 0], pairs.round_pairs[:, 1]
        seg = jax.vmap(_segment_distance)(ends0[g1], ends1[g1], ends0[g2], ends1[g2])
        out.append(jnp.min(seg - radius[g1] - radius[g2]))
    return jnp.min(jnp.stack(out))
