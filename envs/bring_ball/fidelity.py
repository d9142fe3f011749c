"""How far the MJX physics configs drift: `fast` vs `fidelity`, and MJX vs CPU MuJoCo.

From identical initial states (one reset key drives both configs' identical reset) and one
i.i.d. uniform action sequence in [-1, 1]^5, the trajectories of the arm joint angles, the
gripper joint angles and the ball position (x, z) are compared step by step.

    python -m envs.bring_ball.fidelity --num-envs 8 --steps 100     # prints the table
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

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
    args = parser.parse_args(argv)

    kw = dict(model_dir=args.model_dir, ball_speed=args.ball_speed)
    fid, fast = BringBall(physics="fidelity", **kw), BringBall(physics="fast", **kw)
    k_reset, k_act = jax.random.split(jax.random.PRNGKey(args.seed))
    keys = jax.random.split(k_reset, args.num_envs)
    actions = random_actions(k_act, args.num_envs, args.steps)
    q_fid, q_fast = mjx_rollout(fid, keys, actions), mjx_rollout(fast, keys, actions)
    assert np.array_equal(q_fid[0], q_fast[0]), "the two configs must reset identically"
    print(f"{args.num_envs} envs, {args.steps} control steps, ball speed {args.ball_speed}")
    print(summarize("fast vs fidelity (MJX)", deviation(fid, q_fast, q_fid)))

    states = jax.jit(jax.vmap(fid.reset))(keys)
    n = min(args.cpu_envs, args.num_envs)
    q_cpu = {"fidelity": [], "fast": []}
    for i in range(n):
        data0 = {
            f: np.asarray(getattr(states.data, f)[i])
            for f in ("qpos", "qvel", "mocap_pos", "mocap_quat")
        }
        q_cpu["fidelity"].append(cpu_rollout(fid.mj_model, data0, np.asarray(actions[:, i])))
        q_cpu["fast"].append(cpu_rollout(fast.mj_model, data0, np.asarray(actions[:, i])))
    q_cpu = {k: np.stack(v, axis=1) for k, v in q_cpu.items()}
    print(
        summarize("MJX fidelity vs CPU fidelity", deviation(fid, q_fid[:, :n], q_cpu["fidelity"]))
    )
    print(summarize("MJX fast vs CPU fast", deviation(fid, q_fast[:, :n], q_cpu["fast"])))
    print(summarize("CPU fast vs CPU fidelity", deviation(fid, q_cpu["fast"], q_cpu["fidelity"])))


if __name__ == "__main__":
    main()
