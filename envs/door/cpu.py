"""The Door env's physics on CPU MuJoCo: same model, same JAX OSC, same finger command, same task.

For exploration, the scripted opener and cross-checks against the MJX env (one `mujoco.mj_step1`
-> OSC torques -> `mj_step2` per physics step, exactly the MJX env's order). Not batched, not
jitted end to end: a tool, not a training env. `MjxStepDoor` is the same tool with the MJX env's
own control step in place of CPU MuJoCo's, for what only MJX does (its contact cap, its solver).
"""

from __future__ import annotations

import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from envs.door import osc
from envs.door.env import Door, DoorConfig
from envs.door.model import (
    ARM_INIT_QPOS,
    GRIPPER_INIT_QPOS,
    ModelIndex,
    load_model,
    physics_config,
    set_door_pose_mujoco,
)
from envs.door.observation import GraspGeometry, observe, task_state
from envs.solver_options import matmul_precision


class CpuDoor:
    def __init__(
        self, env=None, physics: str = "fast", model_dir=None, latch: bool = False,
        mesh_fingers: bool = False,
    ):  # fmt: skip
        """From a `Door` env (its model and settings) or from the same arguments; with
        `mesh_fingers`, the finger links collide as robosuite's meshes (`model.compose`)."""
        if env is not None:
            physics, model_dir, latch = env.config.physics, env.config.model_dir, env.config.latch
            self.task, self.osc_cfg = env.task, env.osc
            self.grip_speed = env.config.grip_speed
        else:
            from envs.door import task as task_lib

            self.task, self.osc_cfg, self.grip_speed = task_lib.make_task(), osc.OscConfig(), 0.005
        self.m = load_model(physics, model_dir, latch, mesh_fingers)
        self.d = mujoco.MjData(self.m)
        self.ix = ModelIndex.from_model(self.m)
        self.geometry = GraspGeometry(self.m, self.ix)
        self.n_substeps = physics_config(physics).substeps
        ix = self.ix
        self.low = self.m.actuator_ctrlrange[ix.arm_actuators, 0]
        self.high = self.m.actuator_ctrlrange[ix.arm_actuators, 1]
        rng = self.m.actuator_ctrlrange[ix.gripper_actuators]
        self.grip_bias, self.grip_weight = rng.mean(-1), 0.5 * (rng[:, 1] - rng[:, 0])
        cfg = self.osc_cfg
        self._torques = jax.jit(
            lambda s, g, r, p: osc.torques(cfg, s, g, r, p, self.low, self.high)
        )
        self._goal = jax.jit(lambda a, p, r: osc.set_goal(cfg, a, p, r, jnp.eye(3)))
        self._values = jax.jit(lambda s: self.task.stage_values(s))
        self.posture = ARM_INIT_QPOS.copy()

    def reset(self, door_pos, door_quat, arm_qpos=ARM_INIT_QPOS) -> None:
        m, d, ix = self.m, self.d, self.ix
        mujoco.mj_resetData(m, d)
        set_door_pose_mujoco(m, d, ix, door_pos, door_quat)
        d.qpos[ix.arm_qpos] = arm_qpos
        d.qpos[ix.gripper_qpos] = GRIPPER_INIT_QPOS
        d.ctrl[ix.gripper_actuators] = self.grip_bias
        self.posture = np.array(arm_qpos, np.float64)
        mujoco.mj_forward(m, d)
        self.peak_contacts = d.ncon  # the most contacts at once since the reset (MJX caps them)

    def step(self, action) -> None:
        m, d, ix = self.m, self.d, self.ix
        a = np.clip(np.asarray(action, np.float64), -1.0, 1.0)
        goal = self._goal(a[:6], d.site_xpos[ix.eef_site], d.site_xmat[ix.eef_site].reshape(3, 3))
        for _ in range(self.n_substeps):
            mujoco.mj_step1(m, d)
            tau = self._torques(osc.arm_state_mujoco(m, d, ix), *goal, self.posture)
            command = (d.ctrl[ix.gripper_actuators] - self.grip_bias) / self.grip_weight
            command = np.clip(command - self.grip_speed * np.sign(a[6]), -1.0, 1.0)
            d.ctrl[ix.arm_actuators] = np.asarray(tau)
            d.ctrl[ix.gripper_actuators] = self.grip_bias + self.grip_weight * command
            mujoco.mj_step2(m, d)
            self.peak_contacts = max(self.peak_contacts, d.ncon)  # those mj_step1 detected
        mujoco.mj_kinematics(m, d)

    def _view(self):
        d = self.d
        return types.SimpleNamespace(
            qpos=jnp.asarray(d.qpos), qvel=jnp.asarray(d.qvel), xpos=jnp.asarray(d.xpos),
            xmat=jnp.asarray(d.xmat.reshape(-1, 3, 3)), xquat=jnp.asarray(d.xquat),
            site_xpos=jnp.asarray(d.site_xpos),
        )  # fmt: skip

    def task_state(self):
        return task_state(self.ix, self.geometry, self._view())

    def stage_values(self) -> np.ndarray:
        return np.asarray(self._values(self.task_state()))

    def potential(self) -> float:
        return float(self.task.potential_from_values(jnp.asarray(self.stage_values())))

    def obs(self) -> np.ndarray:
        return np.asarray(observe(self.ix, self._view()))


class MjxStepDoor(CpuDoor):
    """`CpuDoor` whose control step is the MJX env's (`Door.physics_step`, one env, jitted): the
    state (qpos, qvel, ctrl, the door's pose marker, the solver's warm start) goes to MJX and back
    at every step, and CPU MuJoCo recomputes what the scripted opener reads from it. So a physics
    config's MJX-only settings (`max_contact_points`) are judged on the task."""

    STATE = ("qpos", "qvel", "ctrl", "mocap_pos", "mocap_quat", "qacc_warmstart")

    def __init__(self, physics: str = "fast", model_dir=None, latch: bool = False):
        env = Door(DoorConfig(physics=physics, model_dir=model_dir, latch=latch))
        super().__init__(env)
        data0 = mjx.make_data(env.mjx_model)

        def step(state, action, posture):
            d = data0.replace(**state)
            with matmul_precision(env.matmul_precision):  # as Door.step would have left it
                d = mjx.kinematics(env.model_for(d), d)  # the goal reads the eef
            d, within = env.physics_step(d, action, posture, count_contacts=True)
            return {k: getattr(d, k) for k in self.STATE}, within

        self._mjx_step = jax.jit(step)

    def step(self, action) -> None:
        m, d = self.m, self.d
        state = {k: jnp.asarray(getattr(d, k), jnp.float32) for k in self.STATE}
        a = jnp.asarray(np.clip(action, -1.0, 1.0), jnp.float32)
        state, within = self._mjx_step(state, a, jnp.asarray(self.posture, jnp.float32))
        for k, v in state.items():
            getattr(d, k)[:] = np.asarray(v)
        d.time += self.n_substeps * m.opt.timestep
        mujoco.mj_kinematics(m, d)  # as `CpuDoor.step` ends
        # Counted at every physics step, as CPU MuJoCo's count is (of the contacts MJX kept).
        self.peak_contacts = max(self.peak_contacts, int(within))
