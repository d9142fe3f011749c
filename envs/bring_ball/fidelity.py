"""How far the MJX physics configs drift: `fast` vs `fidelity`, and MJX vs CPU MuJoCo.

From identical initial states (one reset key drives both configs' identical reset) and one
i.i.d. uniform action sequence in [-1, 1]^5, the trajectories of the arm joint angles, the
gripper joint angles and the ball position (x, z) are compared step by step.

    python -m envs.bring_ball.fidelity --num-envs 8 --steps 100     # prints the table

`--grasp N` also runs the scripted controller (`scripted.py`) from N reset states with the ball
at rest, in MJX, under each named physics config, and reports its success rate (Φ_task > 100
within the episode) and the most contacts within margin at once (what a `max_contact_points`
cap must leave room for; counted on configs without a cap).
"""

from __future__ import annotations

import argparse
import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.base import contacts_within_margin
from envs.bring_ball.env import BringBall
from envs.bring_ball.model import n_substeps


def random_actions(key: jax.Array, num_envs: int, steps: int) -> jax.Array:
    """[steps, num_envs, 5] i.i.d. uniform actions in [-1, 1]."""
    return jax.random.uniform(key, (steps, num_envs, 5), minval=-1.0, maxval=1.0)


def mjx_rollout(env: BringBall, keys: jax.Array, actions: jax.Array) -> np.ndarray:
    """qpos [steps + 1, num_envs, nq] of `env` from `reset(keys)` under `actions` (jitted)."""

    def run(keys, actions):
        state = jax.vmap(env.reset)(keys)

        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, s.data.qpos

        _, qpos = jax.lax.scan(body, state, actions)
        return jnp.concatenate([state.data.qpos[None], qpos])

    return np.asarray(jax.jit(run)(keys, actions))


def scripted_rollout(
    env: BringBall,
    keys: jax.Array,
    steps: int,
    scripted: bool = True,
    place_grip: float | None = None,
    grasp_option: bool = False,
) -> dict[str, np.ndarray]:
    """From `reset(keys)`, under the scripted controller (or uniform random actions): per env
    the max Φ_task, the most contacts within margin at once, and how often the grasp gate
    closed again after it had first opened.

    With `place_grip`, once the gate has opened the gripper follows the place option's default
    action (`make_place_default(place_grip)`: that closing command while the gate is open, 0
    otherwise) instead of the controller's full closing, as it does under the options chain;
    with `grasp_option` the closing phase is the grasp option's default action (arm torques 0)."""
    from envs.bring_ball.options import GRIPPER_DIM, make_place_default
    from envs.bring_ball.scripted import scripted_action

    place = None if place_grip is None else jax.vmap(make_place_default(place_grip))

    def run(keys):
        state = jax.vmap(env.reset)(keys)
        opened = jnp.zeros((keys.shape[0],), bool)

        def body(carry, k):
            s, opened = carry
            if scripted:
                a = jax.vmap(lambda st: scripted_action(env, st, grasp_option))(s)
            else:
                a = jax.random.uniform(k, (keys.shape[0], 5), minval=-1.0, maxval=1.0)
            if place is not None:
                grip = place(s.obs, s.info["stage_values"])[:, GRIPPER_DIM]
                a = a.at[:, GRIPPER_DIM].set(jnp.where(opened, grip, a[:, GRIPPER_DIM]))
            was_open = s.info["stage_values"][:, 1] > 0.5
            s = jax.vmap(env.step)(s, a)
            is_open = s.info["stage_values"][:, 1] > 0.5
            active = jax.vmap(contacts_within_margin)(s.data)
            drop = was_open & ~is_open
            return (s, opened | is_open), (s.metrics["task_potential"], active, drop)

        ks = jax.random.split(jax.random.fold_in(keys[0], 1), steps)
        _, (phi, active, drop) = jax.lax.scan(body, (state, opened), ks)
        return {
            "max_phi": phi.max(0),
            "max_active_contacts": active.max(0),
            "gate_drops": drop.sum(0),
        }

    return jax.tree.map(np.asarray, jax.jit(run)(keys))


def grasp_table(
    physics: list[str],
    num_envs: int,
    steps: int,
    seed: int,
    model_dir,
    place_grips: tuple[float | None, ...] = (None,),
    grasp_option: bool = False,
) -> None:
    """Print the scripted controller's success rate, grasp-gate drops and peak contact count
    per config (and per place-option gripper command, and with the grasp option's own closing
    action if `grasp_option`: see `scripted_rollout`)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), num_envs)
    for name in physics:
        env = BringBall(physics=name, model_dir=model_dir, ball_speed=0.0)
        rand = scripted_rollout(env, keys, steps, scripted=False)
        closings = ("controller", "grasp option") if grasp_option else ("controller",)
        for closing, grip in itertools.product(closings, place_grips):
            out = scripted_rollout(
                env, keys, steps, place_grip=grip, grasp_option=closing == "grasp option"
            )
            ok = int((out["max_phi"] > 100.0).sum())
            drops = out["gate_drops"]
            carry = "full closing" if grip is None else f"place default {grip:g}"
            print(
                f"{name:<24} close by {closing:<12} carry grip {carry:<18} scripted success "
                f"{ok}/{num_envs}; gate "
                f"drops {int(drops.sum())} in {int((drops > 0).sum())} envs; peak contacts "
                f"within margin: scripted {out['max_active_contacts'].max()}, "
                f"random actions {rand['max_active_contacts'].max()}",
                flush=True,
            )


def cpu_rollout(m: mujoco.MjModel, data0: dict[str, np.ndarray], actions: np.ndarray):
    """qpos [steps + 1, nq] of CPU MuJoCo (`mj_step`, float64) from one initial state.

    `data0` holds qpos, qvel, mocap_pos, mocap_quat; each action is held for the model's substeps.
    """
    d = mujoco.MjData(m)
    for name, value in data0.items():
        getattr(d, name)[:] = value
    mujoco.mj_forward(m, d)
    out = [d.qpos.copy()]
    for a in np.asarray(actions, np.float64):
        d.ctrl[:] = np.clip(a, -1.0, 1.0)
        mujoco.mj_step(m, d, n_substeps(m))
        out.append(d.qpos.copy())
    return np.stack(out)


def deviation(env: BringBall, qpos_a: np.ndarray, qpos_b: np.ndarray) -> dict[str, np.ndarray]:
    """Per env: max over time of |Δ| of arm angles, gripper angles (rad), ball x-z (m)."""
    ix = env.ix
    diff = np.abs(qpos_a - qpos_b)
    ball = np.linalg.norm((qpos_a - qpos_b)[..., ix.ball_qpos[:2]], axis=-1)
    return {
        "arm_rad": diff[..., ix.arm_qpos].max(axis=(0, -1)),
        "gripper_rad": diff[..., ix.gripper_qpos].max(axis=(0, -1)),
        "ball_m": ball.max(axis=0),
    }


def summarize(name: str, dev: dict[str, np.ndarray]) -> str:
    cells = [f"{k} median {np.median(v):.2e} max {np.max(v):.2e}" for k, v in sorted(dev.items())]
    return f"{name:<28} " + " | ".join(cells)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--ball-speed", type=float, default=5.0)
    parser.add_argument("--model-dir", default=None)
    parser.add_argument("--cpu-envs", type=int, default=4, help="envs also run on CPU MuJoCo")
    parser.add_argument("--grasp", type=int, default=0, help="scripted-grasp reset states")
    parser.add_argument("--grasp-steps", type=int, default=450)
    parser.add_argument("--physics", nargs="+", default=["fidelity", "fast"], help="for --grasp")
    parser.add_argument("--compare", default="fast", help="the config compared with fidelity")
    parser.add_argument(
        "--place-grip",
        type=float,
        nargs="+",
        default=None,
        help="for --grasp: also carry with the place option's default gripper command(s)",
    )
    parser.add_argument(
        "--grasp-option",
        action="store_true",
        help="for --grasp: also close with the grasp option's default action (arm torques 0)",
    )
    args = parser.parse_args(argv)
    if args.grasp:
        grips = (None, *(args.place_grip or ()))
        grasp_table(
            args.physics, args.grasp, args.grasp_steps, args.seed, args.model_dir, grips,
            args.grasp_option,
        )  # fmt: skip
        return

    kw = dict(model_dir=args.model_dir, ball_speed=args.ball_speed)
    fid, other = BringBall(physics="fidelity", **kw), BringBall(physics=args.compare, **kw)
    k_reset, k_act = jax.random.split(jax.random.PRNGKey(args.seed))
    keys = jax.random.split(k_reset, args.num_envs)
    actions = random_actions(k_act, args.num_envs, args.steps)
    q_fid, q_other = mjx_rollout(fid, keys, actions), mjx_rollout(other, keys, actions)
    assert np.array_equal(q_fid[0], q_other[0]), "the two configs must reset identically"
    print(f"{args.num_envs} envs, {args.steps} control steps, ball speed {args.ball_speed}")
    name = args.compare
    print(summarize(f"{name} vs fidelity (MJX)", deviation(fid, q_other, q_fid)))

    states = jax.jit(jax.vmap(fid.reset))(keys)
    n = min(args.cpu_envs, args.num_envs)
    q_cpu = {"fidelity": [], "other": []}
    for i in range(n):
        data0 = {
            f: np.asarray(getattr(states.data, f)[i])
            for f in ("qpos", "qvel", "mocap_pos", "mocap_quat")
        }
        q_cpu["fidelity"].append(cpu_rollout(fid.mj_model, data0, np.asarray(actions[:, i])))
        q_cpu["other"].append(cpu_rollout(other.mj_model, data0, np.asarray(actions[:, i])))
    q_cpu = {k: np.stack(v, axis=1) for k, v in q_cpu.items()}
    print(
        summarize("MJX fidelity vs CPU fidelity", deviation(fid, q_fid[:, :n], q_cpu["fidelity"]))
    )
    print(summarize(f"MJX {name} vs CPU {name}", deviation(fid, q_other[:, :n], q_cpu["other"])))
    print(
        summarize(f"CPU {name} vs CPU fidelity", deviation(fid, q_cpu["other"], q_cpu["fidelity"]))
    )


if __name__ == "__main__":
    main()
