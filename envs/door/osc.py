"""robosuite's OSC_POSE operational-space controller as pure JAX (Section 4.2's controller).

The same semantics as robosuite 1.5's `controllers/parts/arm/osc.py` with its default config
(`osc_pose` in composite `BASIC`): fixed impedance, kp = 150, kd = 2·sqrt(kp)·damping_ratio
(damping_ratio 1, critically damped), position/orientation uncoupled, delta input in the robot
base frame, "achieved" goal update, no interpolator, no position/orientation limits.

- `set_goal` (once per action): the action in [-1, 1]^6 is clipped and scaled to ±0.05 m and
  ±0.5 rad (Section 4.2.2); goal = current eef position + R_base·Δp, and for the orientation
  R_base·R(Δa)·R_baseᵀ·R_eef with R(Δa) the rotation of the axis-angle Δa.
- `torques` (every physics step): τ = Jᵀ[Λ_pos·F, Λ_ori·T] + qfrc_bias + Nᵀ·M·(kp_null·(q0 - q) -
  kd_null·q̇), Λ = (J M⁻¹ Jᵀ)⁺ per block, N = I - M⁻¹Jᵀ Λ_full J, kp_null = 10, then clipped
  to the actuator ctrlrange (robosuite's Robot.control). qfrc_bias is robosuite's gravity (and
  Coriolis) compensation.

Everything works on plain arrays, so the same functions serve MJX data (`arm_state`) and CPU
MuJoCo data (the scripted opener and the fixture recorder).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs.small_linalg import spd_inverse
from envs.solver_options import CONTROLLER_PRECISION, matmul_precision


@dataclasses.dataclass(frozen=True)
class OscConfig:
    kp: float = 150.0
    damping_ratio: float = 1.0
    pos_scale: float = 0.05  # m per unit action (output_max)
    ori_scale: float = 0.5  # rad per unit action
    nullspace_kp: float = 10.0

    @property
    def kd(self) -> float:
        return 2.0 * self.kp**0.5 * self.damping_ratio


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class ArmState:
    """What the controller reads from one simulation state (arm dofs only)."""

    mass: jax.Array  # [7, 7] block of the full mass matrix
    jac_pos: jax.Array  # [3, 7]
    jac_rot: jax.Array  # [3, 7]
    bias: jax.Array  # [7] qfrc_bias
    eef_pos: jax.Array  # [3]
    eef_rot: jax.Array  # [3, 3]
    qpos: jax.Array  # [7]
    qvel: jax.Array  # [7]


def axis_angle_to_matrix(v: jax.Array) -> jax.Array:
    """Rodrigues' formula; the identity for |v| ≈ 0 (robosuite's axisangle2quat + quat2mat)."""
    angle = jnp.linalg.norm(v)
    safe = jnp.where(angle < 1e-8, 1.0, angle)
    k = v / safe
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    rot = jnp.eye(3) + jnp.sin(angle) * kx + (1.0 - jnp.cos(angle)) * kx @ kx
    return jnp.where(angle < 1e-8, jnp.eye(3), rot)


def orientation_error(desired: jax.Array, current: jax.Array) -> jax.Array:
    """0.5 Σ_i current[:, i] × desired[:, i] (robosuite's control_utils.orientation_error)."""
    return 0.5 * jnp.sum(jnp.cross(current.T, desired.T), axis=0)


def set_goal(
    cfg: OscConfig, action: jax.Array, eef_pos: jax.Array, eef_rot: jax.Array, base_rot: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """World-frame goal (position [3], rotation [3, 3]) from a 6-D delta action in [-1, 1]; its
    products in float32 on every backend, as `torques`' are."""
    a = jnp.clip(action, -1.0, 1.0)
    dpos, dori = cfg.pos_scale * a[:3], cfg.ori_scale * a[3:6]
    with matmul_precision(CONTROLLER_PRECISION):
        goal_pos = eef_pos + base_rot @ dpos
        goal_rot = base_rot @ axis_angle_to_matrix(dori) @ base_rot.T @ eef_rot
    return goal_pos, goal_rot


def _pinv(a: jax.Array) -> jax.Array:
    return jnp.linalg.pinv(a, hermitian=True)


# The relative pivot floor of the task-space inertias' inverse. At a kinematic singularity (the
# arm stretched out, joints 4 and 6 at π) J M⁻¹ Jᵀ loses rank: its smallest eigenvalue falls to
# float32's rounding noise (1e-8 of the largest), robosuite's float64 pinv still inverts it, and
# a float32 Cholesky floored at that noise level (1e-7) turned the noise into torques that flip
# sign between physics steps and, in about 1 % of nearby states, into NaN (a training run's door
# went NaN so: tests/test_door.py replays that state). Floored at 1e-3 the torques there are
# finite and steady and agree with float32's pinv; every fixture state's smallest pivot ratio
# is above 0.13, so away from singularities nothing changes.
TASK_INERTIA_FLOOR = 1e-3


def _task_inertia_inverse(a: jax.Array) -> jax.Array:
    return spd_inverse(a, TASK_INERTIA_FLOOR)


# (inverse of M, inverse of a task-space inertia): ours, and robosuite's own (inv, pinv). All four
# matrices are symmetric positive definite away from singularities, where the two agree.
UNROLLED_INVERSES = (spd_inverse, _task_inertia_inverse)
ROBOSUITE_INVERSES = (jnp.linalg.inv, _pinv)


def torques(
    cfg: OscConfig,
    s: ArmState,
    goal_pos: jax.Array,
    goal_rot: jax.Array,
    posture: jax.Array,
    low: jax.Array,
    high: jax.Array,
    inverses=UNROLLED_INVERSES,
) -> jax.Array:
    """Arm torques [7] toward the goal (robosuite OSC_POSE.run_controller + Robot.control clip).

    robosuite inverts M and pseudo-inverts the three task-space inertias (J M⁻¹ Jᵀ for the full
    Jacobian and its position and rotation blocks). By default the four inverses are
    `spd_inverse`'s unrolled Cholesky (elementwise under vmap, not a batched library call each);
    `inverses=ROBOSUITE_INVERSES` takes robosuite's own, the reference tests/test_door.py compares
    with. Its products are float32 on every backend, whatever the physics' `matmul_precision`:
    near a singularity J M⁻¹ Jᵀ has eigenvalues 1e-8 of its largest, and TF32's 10-bit inputs
    (a GPU's default) would put errors of 1e-3 of the largest into them, at the pivot floor."""
    with matmul_precision(CONTROLLER_PRECISION):
        return _torques(cfg, s, goal_pos, goal_rot, posture, low, high, inverses)


def _torques(cfg, s, goal_pos, goal_rot, posture, low, high, inverses):
    inv_m, inv_inertia = inverses
    kp, kd = cfg.kp, cfg.kd
    vel_pos, vel_rot = s.jac_pos @ s.qvel, s.jac_rot @ s.qvel
    force = kp * (goal_pos - s.eef_pos) - kd * vel_pos
    torque = kp * orientation_error(goal_rot, s.eef_rot) - kd * vel_rot

    m_inv = inv_m(s.mass)
    jac = jnp.concatenate([s.jac_pos, s.jac_rot])
    inertia_inv = jac @ m_inv @ jac.T  # [6, 6]; its diagonal blocks are the pos / rot ones
    lam_full = inv_inertia(inertia_inv)
    lam_pos, lam_rot = inv_inertia(inertia_inv[:3, :3]), inv_inertia(inertia_inv[3:, 3:])
    wrench = jnp.concatenate([lam_pos @ force, lam_rot @ torque])
    tau = jac.T @ wrench + s.bias

    jbar = m_inv @ jac.T @ lam_full
    null = jnp.eye(s.mass.shape[0]) - jbar @ jac
    kd_null = 2.0 * cfg.nullspace_kp**0.5
    pose_torque = s.mass @ (cfg.nullspace_kp * (posture - s.qpos) - kd_null * s.qvel)
    tau = tau + null.T @ pose_torque
    return jnp.clip(tau, low, high)


def arm_state(m: mjx.Model, d: mjx.Data, ix) -> ArmState:
    """`ArmState` of an mjx.Data whose position and velocity stages are up to date."""
    dof = jnp.asarray(ix.arm_dof)
    mass = mjx.full_m(m, d)[dof][:, dof]
    site_pos = d.site_xpos[ix.eef_site]
    jacp, jacr = mjx.jac(m, d, site_pos, int(m.site_bodyid[ix.eef_site]))
    return ArmState(
        mass=mass,
        jac_pos=jacp[dof].T,
        jac_rot=jacr[dof].T,
        bias=d.qfrc_bias[dof],
        eef_pos=site_pos,
        eef_rot=d.site_xmat[ix.eef_site].reshape(3, 3),
        qpos=d.qpos[jnp.asarray(ix.arm_qpos)],
        qvel=d.qvel[dof],
    )


def arm_state_mujoco(m, d, ix) -> ArmState:
    """`ArmState` of a CPU `mujoco.MjData` after `mj_forward` / `mj_step1` (numpy arrays)."""
    import mujoco
    import numpy as np

    full = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, full, d.qM)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, jacp, jacr, ix.eef_site)
    dof = ix.arm_dof
    return ArmState(
        mass=full[np.ix_(dof, dof)],
        jac_pos=jacp[:, dof],
        jac_rot=jacr[:, dof],
        bias=d.qfrc_bias[dof].copy(),
        eef_pos=d.site_xpos[ix.eef_site].copy(),
        eef_rot=d.site_xmat[ix.eef_site].reshape(3, 3).copy(),
        qpos=d.qpos[ix.arm_qpos].copy(),
        qvel=d.qvel[dof].copy(),
    )
