"""`BringBall`: DM Control's manipulator bring_ball as the thesis modified it (Section 4.1), in MJX.

One control step is 0.01 s: the action (5 motors, [-1, 1], clipped) is held for the physics
config's substeps (the touch sensors evaluated in the last one only: they are read once), then
`mjx.kinematics` brings positions up to date with the new `qpos` (as dm_control's `mj_step1`
after `mj_step2`), and the observation (Table 4.1), the stage values of s' and the count cell are
read once. Time limit and auto-reset are `envs.wrappers.BatchedEnv`'s.
"""

from __future__ import annotations

import copy
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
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
from envs.bring_ball import options as options_lib
from envs.bring_ball import task as task_lib
from envs.bring_ball.contact_check import ContactPairs
from envs.bring_ball.model import ModelIndex, load_model, n_substeps, physics_config
from envs.bring_ball.observation import OBS_LAYOUT, observe, task_state
from envs.bring_ball.reset import ResetConfig, initial_data
from envs.solver_options import RESET_PRECISION, matmul_precision


@dataclasses.dataclass(frozen=True)
class BringBallConfig:
    """Settings of `BringBall`; `envs.make("bring_ball", **overrides)` replaces fields."""

    physics: str = "fidelity"  # "fidelity" (dm_control's options, model.py says which differ)
    # or "fast" (see model.py)
    episode_length: int = 500
    model_dir: str | None = None  # an exported model folder; None reads dm_control's XML
    ball_speed: float = 5.0  # initial |x-velocity| bound of the ball (dm_control's)
    num_reset_candidates: int = 16
    min_gripper_ball_distance: float = 0.1  # m, at reset
    grasp_radius: float = task_lib.GRASP_RADIUS
    grasp_width: float = task_lib.GRASP_WIDTH
    place_closing: float = options_lib.PLACE_CLOSING
    count_xi: float = task_lib.COUNT_XI  # ξ of the grasp option's count bonus (Eq. 2.16)


def default_config() -> BringBallConfig:
    return BringBallConfig()


class BringBall(Env):
    """The bring_ball env of Section 4.1; see the module docstring and envs/base.py."""

    def __init__(self, config: BringBallConfig | None = None, **overrides):
        mjx_tree_barrier.install()  # see envs/mjx_tree_barrier.py
        mjx_small_cholesky.install()  # see envs/mjx_small_cholesky.py
        cfg = replace_config(config or default_config(), overrides, "BringBall")
        physics = physics_config(cfg.physics)  # ValueError if unknown
        self.linesearch, self.matmul_precision = physics.linesearch, physics.matmul_precision
        if cfg.episode_length <= 0 or cfg.num_reset_candidates <= 0:
            raise ValueError(f"episode_length and num_reset_candidates must be positive: {cfg}")
        check_count_xi("BringBall", cfg.count_xi)
        self.config = cfg

        self.mj_model = load_model(cfg.physics, cfg.model_dir)
        self.mjx_model = mjx.put_model(self.mj_model, impl="jax")
        # The touch sensors are read once per control step, after the last physics step: the
        # others run with sensors off (they are readouts; the dynamics do not depend on them).
        quiet = copy.copy(self.mj_model)
        quiet.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
        self._mjx_model_no_sensors = mjx.put_model(quiet, impl="jax")
        self._data0 = mjx.make_data(self.mjx_model)
        # Reset candidates are checked against every pair of the full-contact model (one
        # distribution for both physics configs).
        full = self.mj_model if cfg.physics == "fidelity" else load_model("fidelity", cfg.model_dir)
        self._reset_pairs = ContactPairs.from_model(full)
        self.n_substeps = n_substeps(self.mj_model)
        self.contact_cap = contact_cap(self.mj_model)
        self.ix = ModelIndex.from_model(self.mj_model)
        self._reset_cfg = ResetConfig(
            num_candidates=cfg.num_reset_candidates,
            ball_speed=cfg.ball_speed,
            min_gripper_distance=cfg.min_gripper_ball_distance,
        )

        self.task = task_lib.make_task(cfg.grasp_radius, cfg.grasp_width)
        self.obs_layout = dict(OBS_LAYOUT)
        self.options = options_lib.make_options(cfg.place_closing)
        self.action_size = options_lib.ACTION_SIZE
        self.episode_length = cfg.episode_length
        self.count_bins = task_lib.COUNT_BINS
        self.count_xi = cfg.count_xi
        self.bonus_option = task_lib.GRASP_OPTION
        self.validate()

    # --- pure functions ---------------------------------------------------------------------

    def reset(self, key: jax.Array) -> State:
        key, rng = jax.random.split(key)
        # Positions only (kinematics): nothing touches at reset, so touch = 0, and the first
        # mjx.step runs the full forward pass anyway.
        with matmul_precision(RESET_PRECISION):
            data, _ = initial_data(
                self.ix, self._reset_cfg, self._reset_pairs, self.mjx_model, self._data0, key
            )
            reward, metrics, info = self.arrive(data, {"rng": rng})
            obs = observe(self.ix, data)
        metrics.update(at_cap_metric(jnp.int32(0), self.contact_cap))  # nothing touches at reset
        zero = jnp.zeros((), jnp.float32)
        return State(data, obs, reward, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        ctrl = jnp.clip(action, -1.0, 1.0).astype(state.data.ctrl.dtype)
        data = state.data.replace(ctrl=ctrl)
        quiet = lambda _, d: mjx.step(self._mjx_model_no_sensors, d)  # noqa: E731
        with mjx_linesearch.mode(self.linesearch), matmul_precision(self.matmul_precision):
            data = jax.lax.fori_loop(0, self.n_substeps - 1, quiet, data)
            data = mjx.step(self.mjx_model, data)
            data = mjx.kinematics(self.mjx_model, data)
            reward, metrics, info = self.arrive(data, state.info, state.info["stage_values"])
            obs = observe(self.ix, data)
        metrics.update(at_cap_metric(contacts_within_margin(data), self.contact_cap))
        done = jnp.zeros((), jnp.float32)
        return state.replace(
            data=data, obs=obs, reward=reward, done=done, metrics=metrics, info=info
        )

    def model_for(self, d: mjx.Data) -> mjx.Model:
        """The MJX model every env shares (the target's pose lives in `d`'s mocap fields)."""
        del d
        return self.mjx_model

    # --- readouts of one mjx.Data -----------------------------------------------------------

    def task_state(self, data) -> dict[str, jax.Array]:
        return task_state(self.ix, data)

    def count_features(self, task_state) -> jax.Array:
        return task_lib.count_features(task_state)
