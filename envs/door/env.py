"""`Door`: robosuite's Door with a Jaco and its three-finger gripper under OSC_POSE (Section 4.2).

One control step = `n_substeps` physics steps (10 by default: the thesis's 10 controller outputs
per action at robosuite's 20 Hz). The OSC goal is set once per action from the current
end-effector pose; at every physics step the torques are re-evaluated on fresh kinematics,
as robosuite's `lite_physics` loop does (mj_step1 -> controller -> mj_step2), here with MJX's
fwd_position / fwd_velocity, then actuation, acceleration, constraint solve and Euler.

The finger command c in [-1, 1] lives in `data.ctrl` (ctrl = 0.755 + 0.755·c on the three
finger position servos) and moves by `grip_speed`·sign(grip) per physics step (robosuite's
JacoThreeFingerGripper.format_action, which up to robosuite 1.4 ran every physics step: 0.005).

Time limit and auto-reset are `envs.wrappers.BatchedEnv`'s; no terminal states.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from mujoco import mjx

from envs import mjx_linesearch, mjx_small_cholesky, mjx_tree_barrier
from envs.base import (
    Env,
    State,
    at_cap_metric,
    check_count_xi,
    contact_cap,
    contacts_within_margin,
    replace_config,
)
from envs.door import options as options_lib
from envs.door import osc
from envs.door import task as task_lib
from envs.door.model import ModelIndex, load_model, physics_config, posed_model
from envs.door.observation import OBS_LAYOUT, GraspGeometry, observe, task_state
from envs.door.reset import ResetConfig, initial_data
from envs.solver_options import RESET_PRECISION, matmul_precision


@dataclasses.dataclass(frozen=True)
class DoorConfig:
    """Settings of `Door`; `Door(**overrides)` / `envs.make("door", **overrides)` replace fields."""

    physics: str = "fast"  # "fast" (0.005 s x 10) or "robosuite" (0.002 s x 25); see model.py
    model_dir: str | None = None  # an exported model folder; None composes from robosuite
    latch: bool = False  # robosuite's spring-loaded handle + latch (door_lock.xml)
    episode_length: int = 500
    init_noise: float = 0.02
    grip_speed: float = 0.005  # finger command change per physics step
    grasp_closed_below: float = task_lib.GRASP_CLOSED_BELOW
    theta_max: float = task_lib.THETA_MAX
    kp: float = 150.0
    damping_ratio: float = 1.0
    count_xi: float = task_lib.COUNT_XI  # ξ of the grasp option's count bonus (Eq. 2.16)


class Door(Env):
    """The door-opening env of Section 4.2; see the module docstring and envs/base.py."""

    def __init__(self, config: DoorConfig | None = None, **overrides):
        mjx_tree_barrier.install()  # see envs/mjx_tree_barrier.py
        mjx_small_cholesky.install()  # see envs/mjx_small_cholesky.py
        cfg = replace_config(config or DoorConfig(), overrides, "Door")
        physics = physics_config(cfg.physics)
        self.n_substeps, self.linesearch = physics.substeps, physics.linesearch
        self.matmul_precision = physics.matmul_precision
        if cfg.episode_length <= 0 or cfg.init_noise < 0 or cfg.grip_speed < 0:
            raise ValueError(f"episode_length > 0, init_noise >= 0, grip_speed >= 0 needed: {cfg}")
        check_count_xi("Door", cfg.count_xi)
        self.config = cfg

        self.mj_model = load_model(cfg.physics, cfg.model_dir, cfg.latch)
        self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
        self.contact_cap = contact_cap(self.mj_model)
        self._data0 = mjx.make_data(self.mjx_model)
        self.ix = ModelIndex.from_model(self.mj_model)
        self.geometry = GraspGeometry(self.mj_model, self.ix)
        self.osc = osc.OscConfig(kp=cfg.kp, damping_ratio=cfg.damping_ratio)
        self._reset_cfg = ResetConfig(noise=cfg.init_noise)
        m, ix = self.mj_model, self.ix
        self._torque_low = jnp.asarray(m.actuator_ctrlrange[ix.arm_actuators, 0], jnp.float32)
        self._torque_high = jnp.asarray(m.actuator_ctrlrange[ix.arm_actuators, 1], jnp.float32)
        grip_range = m.actuator_ctrlrange[ix.gripper_actuators]
        self._grip_bias = jnp.asarray(grip_range.mean(-1), jnp.float32)
        self._grip_weight = jnp.asarray(0.5 * (grip_range[:, 1] - grip_range[:, 0]), jnp.float32)
        base = m.body_rootid[m.jnt_bodyid[m.dof_jntid[ix.arm_dof[0]]]]
        self._base_rot = jnp.asarray(np.reshape(_body_rot(m, base), (3, 3)), jnp.float32)

        self.task = task_lib.make_task(cfg.grasp_closed_below, cfg.theta_max)
        self.obs_layout = dict(OBS_LAYOUT)
        self.options = options_lib.make_options()
        self.action_size = options_lib.ACTION_SIZE
        self.episode_length = cfg.episode_length
        self.count_bins = task_lib.COUNT_BINS
        self.count_xi = cfg.count_xi
        self.bonus_option = task_lib.GRASP_OPTION
        self.validate()

    # --- pure functions ---------------------------------------------------------------------

    def reset(self, key: jax.Array) -> State:
        key, rng = jax.random.split(key)
        with matmul_precision(RESET_PRECISION):
            data, posture = initial_data(self.ix, self._reset_cfg, self.mjx_model, self._data0, key)
            reward, metrics, info = self.arrive(data, {"rng": rng, "posture": posture})
            obs = observe(self.ix, data)
        metrics["door_angle"] = data.qpos[self.ix.hinge_qpos]
        metrics.update(at_cap_metric(jnp.int32(0), self.contact_cap))  # nothing touches at reset
        zero = jnp.zeros((), jnp.float32)
        return State(data, obs, reward, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        data, _ = self.physics_step(state.data, action, state.info["posture"])
        with matmul_precision(self.matmul_precision):
            reward, metrics, info = self.arrive(data, state.info, state.info["stage_values"])
            obs = observe(self.ix, data)
        metrics["door_angle"] = data.qpos[self.ix.hinge_qpos]
        metrics.update(at_cap_metric(contacts_within_margin(data), self.contact_cap))
        done = jnp.zeros((), jnp.float32)
        return state.replace(
            data=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info
        )

    def physics_step(
        self, d: mjx.Data, action: jax.Array, posture: jax.Array, count_contacts: bool = False
    ) -> tuple[mjx.Data, jax.Array]:
        """One action: OSC goal once, then `n_substeps` x (kinematics, OSC torques, step), all
        traced under the config's line search and product precision (`MjxStepDoor` calls it
        directly, not through `step`). Returns (data, peak): with `count_contacts`, peak is the
        most contacts within margin at once over the substeps, of those MJX kept; else 0."""
        with mjx_linesearch.mode(self.linesearch), matmul_precision(self.matmul_precision):
            return self._physics_step(d, action, posture, count_contacts)

    def _physics_step(
        self, d: mjx.Data, action: jax.Array, posture: jax.Array, count_contacts: bool = False
    ) -> tuple[mjx.Data, jax.Array]:
        ix = self.ix
        m = self.model_for(d)
        action = jnp.clip(action, -1.0, 1.0)
        eef_rot = d.site_xmat[ix.eef_site].reshape(3, 3)
        goal = osc.set_goal(self.osc, action[:6], d.site_xpos[ix.eef_site], eef_rot, self._base_rot)
        grip_delta = -self.config.grip_speed * jnp.sign(action[6])
        arm_act, grip_act = jnp.asarray(ix.arm_actuators), jnp.asarray(ix.gripper_actuators)

        def substep(_, carry):
            d, peak = carry
            d = mjx.fwd_position(m, d)
            if count_contacts:  # the contacts this substep's solve sees
                peak = jnp.maximum(peak, contacts_within_margin(d))
            d = mjx.fwd_velocity(m, d)
            tau = osc.torques(
                self.osc, osc.arm_state(m, d, ix), *goal, posture,
                self._torque_low, self._torque_high,
            )  # fmt: skip
            command = (d.ctrl[grip_act] - self._grip_bias) / self._grip_weight
            command = jnp.clip(command + grip_delta, -1.0, 1.0)
            ctrl = (
                d.ctrl.at[arm_act]
                .set(tau)
                .at[grip_act]
                .set(self._grip_bias + self._grip_weight * command)
            )
            d = d.replace(ctrl=ctrl.astype(d.ctrl.dtype))
            d = mjx.fwd_actuation(m, d)
            d = mjx.fwd_acceleration(m, d)
            d = mjx.solve(m, d)
            return mjx.euler(m, d), peak

        d, peak = jax.lax.fori_loop(0, self.n_substeps, substep, (d, jnp.int32(0)))
        d = mjx.kinematics(m, d)
        return d, peak

    def model_for(self, d: mjx.Data) -> mjx.Model:
        """The MJX model with the door where `d` placed it (model.posed_model: under vmap, only
        body_pos and body_quat are batched)."""
        return posed_model(self.mjx_model, self.ix, d)

    # --- readouts of one mjx.Data -----------------------------------------------------------

    def task_state(self, data) -> dict[str, jax.Array]:
        return task_state(self.ix, self.geometry, data)

    def count_features(self, task_state) -> jax.Array:
        return task_lib.count_features(task_state)


def _body_rot(m, body: int) -> np.ndarray:
    import mujoco

    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    return d.xmat[body].copy()
