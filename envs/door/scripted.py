"""A scripted door opener on `CpuDoor`: reach the handle, close the fingers, pull along the arc.

Phases (one action each step, OSC pose deltas as in the env):
1. approach: the grip site to `standoff` in front of the handle centre, the palm's approach axis
   turned to face the door (-n, n = the handle's outward normal) and the finger closing axis to
   vertical (the handle bar is horizontal); grip -1 (open);
2. insert: the grip site onto the handle centre, same orientation; grip -1;
3. close: hold the pose, grip +1 for `close_steps` steps;
4. pull: the goal is the handle's current position turned by `lead` rad further about the hinge
   axis (the door's arc), orientation turned with the door; grip +1. With `hold_at_limit`, the
   lead shrinks to what is left to the hinge's limit, so that the hand holds the open door
   instead of pulling on against the limit (which loses the bar there).
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs.door.osc import OscConfig


def _rot(axis, angle):
    axis = axis / np.linalg.norm(axis)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def _ori_error(desired, current):
    return 0.5 * np.sum(np.cross(current.T, desired.T), axis=0)


class ScriptedOpener:
    def __init__(self, cpu, standoff=0.08, close_steps=25, lead=0.1, gain=1.0, hold_at_limit=False):
        self.cpu, self.standoff, self.close_steps, self.lead, self.gain = (
            cpu, standoff, close_steps, lead, gain,
        )  # fmt: skip
        self.hold_at_limit = hold_at_limit
        m = cpu.m
        self.hinge = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "door_hinge")
        self.hinge_qpos, self.hinge_limit = m.jnt_qposadr[self.hinge], m.jnt_range[self.hinge, 1]
        self.cfg = OscConfig()
        self.phase, self.t_phase, self.phases = "approach", 0, []

    def _frames(self):
        d, ix = self.cpu.d, self.cpu.ix
        eef = d.site_xpos[ix.eef_site].copy()
        rot = d.site_xmat[ix.eef_site].reshape(3, 3).copy()
        approach = eef - d.xpos[ix.palm_body]
        approach /= np.linalg.norm(approach)
        prox = d.xpos[ix.proximal_bodies]
        closing = prox[0] - 0.5 * (prox[1] + prox[2])  # thumb -> the other two
        closing -= approach * (closing @ approach)
        closing /= np.linalg.norm(closing)
        return eef, rot, approach, closing

    def _target_rot(self, rot, approach, closing, normal):
        want_a = -normal
        want_c = np.array([0.0, 0.0, 1.0])
        want_c -= want_a * (want_c @ want_a)
        want_c /= np.linalg.norm(want_c)
        if want_c @ closing < 0:
            want_c = -want_c
        cur = np.stack([approach, closing, np.cross(approach, closing)], 1)
        want = np.stack([want_a, want_c, np.cross(want_a, want_c)], 1)
        return want @ cur.T @ rot

    def _action(self, eef, rot, goal_pos, goal_rot, grip):
        dpos = np.clip(self.gain * (goal_pos - eef) / self.cfg.pos_scale, -1, 1)
        dori = np.clip(_ori_error(goal_rot, rot) / self.cfg.ori_scale, -1, 1)
        return np.r_[dpos, dori, grip]

    def __call__(self) -> np.ndarray:
        d, ix = self.cpu.d, self.cpu.ix
        eef, rot, approach, closing = self._frames()
        handle = d.site_xpos[ix.handle_site].copy()
        normal = d.xmat[ix.latch_body].reshape(3, 3) @ np.array([0.0, -1.0, 0.0])
        goal_rot = self._target_rot(rot, approach, closing, normal)
        self.t_phase += 1
        if self.phase == "approach":
            goal = handle + self.standoff * normal
            if (
                np.linalg.norm(goal - eef) < 0.01
                and np.linalg.norm(_ori_error(goal_rot, rot)) < 0.05
            ):
                self._next("insert")
            action = self._action(eef, rot, goal, goal_rot, -1.0)
        elif self.phase == "insert":
            if np.linalg.norm(handle - eef) < 0.008 or self.t_phase > 40:
                self._next("close")
            action = self._action(eef, rot, handle, goal_rot, -1.0)
        elif self.phase == "close":
            if self.t_phase >= self.close_steps:
                self._next("pull")
            action = self._action(eef, rot, handle, goal_rot, 1.0)
        else:
            pivot, axis = d.xanchor[self.hinge], d.xaxis[self.hinge]
            lead = self.lead
            if self.hold_at_limit:
                lead = float(np.clip(self.hinge_limit - d.qpos[self.hinge_qpos], 0.0, lead))
            turn = _rot(axis, lead)
            goal = pivot + turn @ (handle - pivot)
            action = self._action(eef, rot, goal, turn @ goal_rot, 1.0)
        self.phases.append(self.phase)
        return action

    def _next(self, phase):
        self.phase, self.t_phase = phase, 0


def run(cpu, door_pos, door_quat, steps=200, **kw):
    """Reset `cpu`, run the opener; returns (actions [T, 7], stage values [T+1, 3], phases)."""
    cpu.reset(door_pos, door_quat)
    opener = ScriptedOpener(cpu, **kw)
    actions, values = [], [cpu.stage_values()]
    for _ in range(steps):
        a = opener()
        cpu.step(a)
        actions.append(a)
        values.append(cpu.stage_values())
    return np.array(actions), np.array(values), opener.phases


def opener_table(
    physics_names, n: int, steps: int = 150, seed: int = 0, model_dir=None, mjx: bool = False
):
    """The scripted opener under each physics config (CPU MuJoCo, or MJX with `mjx`), from the
    same `n` door poses sampled as the env's reset samples them (the arm at Jaco's initial
    joints, without the reset's joint noise): how many reach Φ_task > 100 and fire g_grasp, the
    mean of the episodes' max Φ_task, and the most contacts at once (MJX's `max_contact_points`
    keeps the deepest that many: a cap at or above it changes nothing here). A faster config
    keeps the task only if these hold. With `mjx`, each control step is the MJX env's
    (`MjxStepDoor`: its contact cap applies, so the count is at most the cap)."""
    import jax

    from envs.door.cpu import CpuDoor, MjxStepDoor
    from envs.door.reset import ResetConfig, sample_door_pose

    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    poses = [tuple(np.asarray(x) for x in sample_door_pose(ResetConfig(), k)) for k in keys]
    print(f"scripted opener, {n} door poses, {steps} steps, {'MJX' if mjx else 'CPU MuJoCo'}:")
    print(
        f"{'physics':<20} {'opened (Φ_task > 100)':>22} {'grasped':>8} {'mean max Φ_task':>16} "
        f"{'peak contacts':>14}"
    )
    for name in physics_names:
        cpu = (MjxStepDoor if mjx else CpuDoor)(physics=name, model_dir=model_dir)
        best = []
        for pos, quat in poses:
            _, values, _ = run(cpu, pos, quat, steps=steps)
            phi = jax.vmap(cpu.task.potential_from_values)(values)  # Φ_task (Def. 5)
            best.append((float(phi.max()), values[:, 1].max(), cpu.peak_contacts))
        phi, grasp, contacts = np.array(best).T
        print(f"{name:<20} {f'{np.sum(phi > 100)}/{n}':>22} {f'{np.sum(grasp == 1)}/{n}':>8} "
              f"{phi.mean():>16.1f} {int(contacts.max()):>14}", flush=True)  # fmt: skip


def held_grip_angles(cpu, poses, steps: int = 150) -> np.ndarray:
    """The mean proximal finger joint at each step of the opener's pull phase in which the handle
    bar lies between the fingers (some point of its centre line in the hull of the finger
    points, g_grasp's geometric half), over the door `poses` [(pos, quat)]: the angles at which
    the fingers hold the bar, from which g_grasp's "closed below" threshold is chosen
    (envs/door/task.py)."""
    from envs.door.task import bar_between_fingers

    angles = []
    for pos, quat in poses:
        cpu.reset(pos, quat)
        opener = ScriptedOpener(cpu)
        for _ in range(steps):
            cpu.step(opener())
            s = cpu.task_state()
            if opener.phase == "pull" and bool(bar_between_fingers(s)):
                angles.append(float(np.mean(s["finger_joints"])))
    return np.array(angles)


def pull_rewards(task, values, phases, gamma: float) -> dict:
    """Def. 7's rewards to the pull option over the opener's pull phase, from `run`'s stage
    values: what a pull option as good as the script may expect, to hold a learnt pull critic's
    values against. "own" is R_pull summed, "grasp_charge" and "reach_charge" the losses of the
    other subtasks charged to pull (a grasp lost at Φ_pull costs Φ_pull), "drops" / "rises" the
    g_grasp changes, and "return" pull's discounted Def. 7 return from its first held step (NaN
    if the gate never held in the pull phase)."""
    import jax
    import jax.numpy as jnp

    from seqsoac_jax.tasks.stages import all_option_rewards

    v = jnp.asarray(values)
    rewards = np.asarray(jax.vmap(task.subtask_rewards_from_values)(v[:-1], v[1:]))
    k = {name: i for i, name in enumerate(task.names)}
    pull_reward = np.asarray(all_option_rewards(jnp.asarray(rewards)))[:, k["pull"]]
    in_pull = np.array(phases) == "pull"
    held = np.asarray(values)[:, k["grasp"]] > 0.5
    first = np.flatnonzero(in_pull & held[:-1])
    if len(first):
        r = pull_reward[first[0] :][in_pull[first[0] :]]
        ret = float(np.sum(r * gamma ** np.arange(len(r))))
    else:
        ret = float("nan")
    charge = np.minimum(rewards[in_pull], 0.0)
    return {
        "pull_steps": int(in_pull.sum()),
        "held": int(held[:-1][in_pull].sum()),
        "own": float(rewards[in_pull, k["pull"]].sum()),
        "grasp_charge": float(charge[:, k["grasp"]].sum()),
        "reach_charge": float(charge[:, k["reach"]].sum()),
        "drops": int((held[:-1] & ~held[1:])[in_pull].sum()),
        "rises": int((~held[:-1] & held[1:])[in_pull].sum()),
        "return": ret,
        "total": float(pull_reward[in_pull].sum()),
    }


def main(argv=None):
    """`python -m envs.door.scripted --poses 16`: how often each "closed below" threshold of
    g_grasp holds while the scripted opener pulls the door with the bar between its fingers;
    with `--pull-rewards`, what Def. 7 pays the pull option for the opener's pull phase."""
    import argparse

    import jax

    from envs.door.cpu import CpuDoor
    from envs.door.reset import ResetConfig, sample_door_pose

    p = argparse.ArgumentParser(description=main.__doc__)
    p.add_argument("--poses", type=int, default=16)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--model-dir", default=None)
    p.add_argument("--thresholds", type=float, nargs="+", default=[0.55, 0.7, 0.8, 0.9])
    p.add_argument(
        "--mesh-fingers",
        action="store_true",
        help="the finger links collide as robosuite's meshes, not the fitted capsules "
        "(composed from robosuite's assets, so no --model-dir)",
    )
    p.add_argument(
        "--pull-rewards",
        action="store_true",
        help="Def. 7's rewards to the pull option over the opener's pull phase, per door pose",
    )
    p.add_argument("--gamma", type=float, default=0.95, help="discount of --pull-rewards' return")
    p.add_argument(
        "--hold-at-limit",
        action="store_true",
        help="--pull-rewards: the opener stops turning at the hinge's limit and holds the door",
    )
    a = p.parse_args(argv)
    if a.hold_at_limit and not a.pull_rewards:
        p.error("--hold-at-limit is an opener of --pull-rewards: give both")
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.poses)
    poses = [tuple(np.asarray(x) for x in sample_door_pose(ResetConfig(), k)) for k in keys]
    cpu = CpuDoor(model_dir=None if a.mesh_fingers else a.model_dir, mesh_fingers=a.mesh_fingers)
    if a.pull_rewards:
        cols = ("pull_steps", "held", "drops", "rises", "own", "grasp_charge", "reach_charge")
        print(" ".join(f"{c:>12}" for c in (*cols, "return")))
        rows = []
        for pos, quat in poses:
            _, values, phases = run(cpu, pos, quat, steps=150, hold_at_limit=a.hold_at_limit)
            rows.append(pull_rewards(cpu.task, values, phases, a.gamma))
            print(" ".join(f"{rows[-1][c]:>12.4g}" for c in (*cols, "return")), flush=True)
        ret = np.array([r["return"] for r in rows])
        mean = np.nanmean(ret)
        print(f"pull's return (gamma {a.gamma}) from its first held step: mean {mean:.2f}")
        return
    angles = held_grip_angles(cpu, poses)
    print(f"{len(angles)} pull steps with the bar between the fingers, {a.poses} door poses;")
    median, p95, top = np.median(angles), np.percentile(angles, 95), angles.max()
    print(f"mean proximal finger joint: median {median:.3f}, 95th pct {p95:.3f}, max {top:.3f}")
    for t in a.thresholds:
        print(f"  closed below {t:.2f} rad: g_grasp holds on {np.mean(angles < t):6.1%} of them")


if __name__ == "__main__":
    main()
