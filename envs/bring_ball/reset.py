"""Initial states of bring_ball: dm_control's `Bring.initialize_episode`, bounded and vectorised.

As dm_control: arm and finger angles uniform in their joint ranges (the unlimited root in
[-π, π]), then finger = thumb (a symmetric hand); target x ~ U(-0.4, 0.4), z ~ U(0.1, 0.4),
angle ~ U(-π, π); ball angle ~ U(0, 2π) and x-velocity ~ U(-`ball_speed`, `ball_speed`)
(dm_control's 5 m/s by default). Unlike dm_control (and as the thesis, Section 4.1) the ball
always starts on the floor, away from the gripper: x ~ U(±`BALL_X`), z = radius + 1 mm
(clear of the floor, so no contact at t = 0), never in the hand nor at the target (the target is
>= 0.1 m high).

dm_control loops until `ncon == 0`; here `num_candidates` candidates are drawn at once, each
put through `mjx.kinematics` and the exact distance of every contact pair of the full-contact
(`fidelity`) model (`contact_check`), so both physics configs draw from one distribution; the
first one with no contact (every distance > 0) and the ball more than `min_gripper_distance`
from the grasp site is taken. If
none passes (about 0.58^K of resets: 1.6e-4 at K = 16) a known-valid state is used: the arm
upright and the ball at rest at x = ±0.3 on the floor, with the first candidate's target.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs.bring_ball.contact_check import ContactPairs, min_distance
from envs.bring_ball.model import ModelIndex

BALL_X = 0.38  # the 45° walls meet the floor at |x| = 0.4; a resting ball touches them at 0.39
FALLBACK_BALL_X = 0.3


@dataclasses.dataclass(frozen=True)
class ResetConfig:
    num_candidates: int = 16
    ball_speed: float = 5.0
    min_gripper_distance: float = 0.1
    drop_height: float = 1e-3


def sample_candidate(ix: ModelIndex, cfg: ResetConfig, qpos0: jax.Array, key: jax.Array):
    """One candidate (qpos, qvel, target_pos, target_quat), dm_control's draws (see module doc)."""
    k_arm, k_tx, k_tz, k_ta, k_bx, k_ba, k_bv = jax.random.split(key, 7)
    lo, hi = ix.arm_range[:, 0], ix.arm_range[:, 1]
    angles = jax.random.uniform(k_arm, lo.shape, minval=lo, maxval=hi)
    angles = angles.at[4].set(angles[6])  # finger = thumb (GRIPPER_JOINTS order)
    ball = jnp.stack(
        [
            jax.random.uniform(k_bx, (), minval=-BALL_X, maxval=BALL_X),
            jnp.float32(ix.ball_radius + cfg.drop_height),
            jax.random.uniform(k_ba, (), minval=0.0, maxval=2 * jnp.pi),
        ]
    )
    qpos = qpos0.at[jnp.concatenate([ix.arm_qpos, ix.gripper_qpos])].set(angles)
    qpos = qpos.at[ix.ball_qpos].set(ball)
    speed = jax.random.uniform(k_bv, (), minval=-cfg.ball_speed, maxval=cfg.ball_speed)
    qvel = jnp.zeros_like(qpos0).at[ix.ball_qvel[0]].set(speed)  # nq == nv in this model
    tx = jax.random.uniform(k_tx, (), minval=-0.4, maxval=0.4)
    tz = jax.random.uniform(k_tz, (), minval=0.1, maxval=0.4)
    ta = jax.random.uniform(k_ta, (), minval=-jnp.pi, maxval=jnp.pi)
    target_pos = jnp.stack([tx, jnp.float32(0.001), tz])  # y as the XML's body pos
    target_quat = jnp.stack([jnp.cos(ta / 2), 0.0, jnp.sin(ta / 2), 0.0])
    return qpos, qvel, target_pos, target_quat


def fallback_candidate(ix: ModelIndex, qpos0: jax.Array, side: jax.Array) -> jax.Array:
    """qpos: arm upright, fingers at 0, ball at rest on the floor at x = ±0.3 (sign of `side`)."""
    x = jnp.where(side >= 0, FALLBACK_BALL_X, -FALLBACK_BALL_X)
    qpos = qpos0.at[ix.ball_qpos].set(jnp.stack([x, jnp.float32(ix.ball_radius + 1e-3), 0.0]))
    return qpos.at[jnp.concatenate([ix.arm_qpos, ix.gripper_qpos])].set(0.0)


def is_valid(ix: ModelIndex, cfg: ResetConfig, pairs: ContactPairs, data) -> jax.Array:
    """No contact at all (dm_control's `ncon == 0`) and the ball away from the grasp site.

    `data` has `mjx.kinematics` done for the candidate.
    """
    clear = min_distance(pairs, data.geom_xpos, data.geom_xmat) > 0
    grasp_ball = jnp.linalg.norm(data.site_xpos[ix.grasp_site] - data.xpos[ix.ball])
    return clear & (grasp_ball > cfg.min_gripper_distance)


def initial_data(ix: ModelIndex, cfg: ResetConfig, pairs: ContactPairs, model, data0, key):
    """The mjx.Data of one reset, kinematics done, and whether a sampled candidate passed.

    `model` is the env's mjx.Model (kinematics is the same in both configs, and on every backend:
    resets run at float32, `solver_options.RESET_PRECISION`), `data0` its blank data. The
    fallback rides along as candidate K, always valid, so `argmax` picks it only when no sampled
    candidate passes; one vmapped `mjx.kinematics` serves all K + 1. Pure, vmappable.
    """
    qpos0 = data0.qpos
    keys = jax.random.split(key, cfg.num_candidates)
    qpos, qvel, tpos, tquat = jax.vmap(lambda k: sample_candidate(ix, cfg, qpos0, k))(keys)
    fallback = fallback_candidate(ix, qpos0, qpos[0, ix.ball_qpos[0]])
    qpos = jnp.concatenate([qpos, fallback[None]])
    qvel = jnp.concatenate([qvel, jnp.zeros_like(qvel[:1])])
    tpos, tquat = jnp.concatenate([tpos, tpos[:1]]), jnp.concatenate([tquat, tquat[:1]])

    def candidate(q, v, tp, tq):
        d = data0.replace(qpos=q, qvel=v, mocap_pos=tp[None], mocap_quat=tq[None])
        return mjx.kinematics(model, d)

    datas = jax.vmap(candidate)(qpos, qvel, tpos, tquat)
    valid = jax.vmap(lambda d: is_valid(ix, cfg, pairs, d))(datas)
    valid = valid.at[-1].set(True)
    first = jnp.argmax(valid)
    return jax.tree.map(lambda x: x[first], datas), first < cfg.num_candidates
