"""robosuite-side scripts for the Door env: OSC fixture recorder and robosuite CPU throughput.

Both drive robosuite 1.5's own `Door` (Jaco, JacoThreeFingerGripper, composite BASIC controller =
OSC_POSE with its default config), with `macros.SIMULATION_TIMESTEP = 0.005` so that one action is
10 physics steps at control_freq 20 (the thesis's 10 controller outputs per action).

    python -m benchmarks.door_reference fixtures   # rewrites tests/fixtures/door_osc.npz
    python -m benchmarks.door_reference throughput [--steps 500]   # appends to results.jsonl

The fixture holds, for states along a random-action trajectory: the arm/gripper/hinge joint
positions and velocities, the door's root pose, the controller's nullspace posture
(initial_joint), the 6-D pose action, the arm torques robosuite's OSC_POSE applies at the
first physics step of that action (after set_goal, clipped to the actuator ctrlrange), and
robosuite's observation of the state with the door at one of OBSERVED_HINGE, in Table 4.10's
order (OBSERVATION). robosuite's Python imports and runs with mujoco 3.8.1 here, so these are
robosuite's own numbers.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

FIXTURE = os.path.join(os.path.dirname(__file__), "..", "tests", "fixtures", "door_osc.npz")
ARM = [f"robot0_j2s7s300_joint_{i}" for i in range(1, 8)]
GRIP = [
    f"gripper0_right_joint_{f}{s}" for f in ("thumb", "index", "pinky") for s in ("", "_distal")
]

# robosuite's observables in the order of Table 4.10 (envs/door/observation.py's OBS_LAYOUT).
OBSERVATION = (
    "robot0_joint_pos_sin",
    "robot0_joint_pos_cos",
    "robot0_gripper_qpos",
    "robot0_joint_vel",
    "robot0_gripper_qvel",
    "robot0_eef_pos",
    "robot0_eef_quat",
    "door_pos",
    "handle_pos",
    "hinge_qpos",
    "door_to_eef_pos",
    "handle_to_eef_pos",
)

OBSERVED_HINGE = (0.0, 0.3, 0.8, 1.3)  # door angles (rad) the observations are taken at


def make_env(seed: int = 0):
    import robosuite
    from robosuite import macros
    from robosuite.controllers import load_composite_controller_config

    macros.SIMULATION_TIMESTEP = 0.005
    np.random.seed(seed)  # noqa: NPY002 (robosuite samples from the global numpy RNG)
    cfg = load_composite_controller_config(controller="BASIC", robot="Jaco")
    return robosuite.make(
        "Door",
        robots="Jaco",
        use_latch=False,
        has_renderer=False,
        has_offscreen_renderer=False,
        use_camera_obs=False,
        controller_configs=cfg,
        control_freq=20,
        horizon=10_000,
        ignore_done=True,
    )


def _addr(sim, names, kind):
    model = sim.model
    if kind == "qpos":
        return np.array([model.get_joint_qpos_addr(n) for n in names])
    return np.array([model.get_joint_qvel_addr(n) for n in names])


def record_fixtures(path: str = FIXTURE, num_states: int = 24, seed: int = 0) -> str:
    env = make_env(seed)
    env.reset()
    sim, robot = env.sim, env.robots[0]
    ctrl = robot.composite_controller.part_controllers["right"]
    arm_q, arm_v = _addr(sim, ARM, "qpos"), _addr(sim, ARM, "qvel")
    grip_q, grip_v = _addr(sim, GRIP, "qpos"), _addr(sim, GRIP, "qvel")
    hinge_q = sim.model.get_joint_qpos_addr("Door_hinge")
    hinge_v = sim.model.get_joint_qvel_addr("Door_hinge")
    root = sim.model.body_name2id("Door_main")
    arm_act = robot._ref_actuators_indexes_dict["right"]
    rng = np.random.default_rng(seed)
    rows = {k: [] for k in ("arm_qpos", "arm_qvel", "gripper_qpos", "gripper_qvel", "hinge",
                            "door_pos", "door_quat", "posture", "action", "torques",
                            "observation", "observed_hinge")}  # fmt: skip
    for i in range(num_states):
        # 1-3 random actions between recorded states, so velocities are nonzero and varied
        for _ in range(1 + i % 3):
            env.step(np.r_[rng.uniform(-1, 1, 6), rng.choice([-1.0, 1.0])])
        action = rng.uniform(-1, 1, 6) * (0.2 if i % 4 == 0 else 1.0)
        sim.forward()
        rows["arm_qpos"].append(sim.data.qpos[arm_q].copy())
        rows["arm_qvel"].append(sim.data.qvel[arm_v].copy())
        rows["gripper_qpos"].append(sim.data.qpos[grip_q].copy())
        rows["gripper_qvel"].append(sim.data.qvel[grip_v].copy())
        rows["hinge"].append(np.array([sim.data.qpos[hinge_q], sim.data.qvel[hinge_v]]))
        rows["door_pos"].append(sim.model.body_pos[root].copy())
        rows["door_quat"].append(sim.model.body_quat[root].copy())
        rows["posture"].append(np.array(ctrl.initial_joint).copy())
        rows["action"].append(action)
        # The observation with the door swung to an angle of its own (the states' door stays
        # shut), then the state as it was: the arm's torques and trajectory do not change.
        shut = sim.data.qpos[hinge_q]
        sim.data.qpos[hinge_q] = OBSERVED_HINGE[i % 4]
        sim.forward()
        obs = env._get_observations(force_update=True)
        rows["observation"].append(np.concatenate([np.ravel(obs[k]) for k in OBSERVATION]))
        rows["observed_hinge"].append(sim.data.qpos[hinge_q])
        sim.data.qpos[hinge_q] = shut
        sim.forward()
        robot.control(np.r_[action, 0.0], policy_step=True)
        rows["torques"].append(sim.data.ctrl[arm_act].copy())
    arrays = {k: np.array(v) for k, v in rows.items()}
    arrays["timestep"] = np.array(sim.model.opt.timestep)
    os.makedirs(os.path.dirname(path), exist_ok=True)
    np.savez_compressed(path, **arrays)
    env.close()
    return path


def throughput(steps: int = 500, seed: int = 0) -> float:
    """robosuite Door env steps per second (one process, random actions, 10 physics steps each)."""
    env = make_env(seed)
    env.reset()
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1, 1, (steps, 7))
    for a in actions[:20]:  # warm-up
        env.step(a)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    rate = steps / (time.perf_counter() - t0)
    env.close()
    return rate


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("what", choices=("fixtures", "throughput"))
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--no-record", action="store_true", help="print, do not append results.jsonl")
    args = p.parse_args(argv)
    if args.what == "fixtures":
        print(record_fixtures())
        return
    rate = throughput(args.steps)
    print(f"robosuite Door (Jaco, OSC_POSE, 10 physics steps/action): {rate:.1f} env steps/s")
    if not args.no_record:
        from benchmarks.record import append_result, device_name

        append_result(
            "env_throughput", "door", "robosuite-1proc", 1, rate, "env_steps_per_s", device_name(),
            extra={"physics_steps_per_action": 10, "timestep": 0.005, "steps": args.steps},
        )  # fmt: skip


if __name__ == "__main__":
    main()
