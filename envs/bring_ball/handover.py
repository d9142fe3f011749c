"""What the options chain's terminations must learn on bring_ball: the hand-over, scripted.

Under the options chain (Section 3.5) reach hands over to grasp at a termination, and grasp's
fixed action (arm torques 0, gripper fully closing; Section 4.1.2) must then run for many steps
in a row before the fingers close on the ball and the grasp gate opens: a termination sample
ends it early, and reach's default action (gripper fully open) undoes the closing. How long the
terminations must hold is a property of the task, not of a learner, so it is measured here
without one. The chain runs with the scripted controller's arm (`scripted.py`) as reach's and
place's learned arm torques, every option's own default action for the rest (the gripper of
reach and place, all of grasp), and fixed termination probabilities:

- β = 0.5 for every option: where the thesis initialises β and where the termination entropy
  κ_ω H(β) (Eq. 3.9) pulls it wherever the option values agree;
- reach's β an oracle (1 within `CLOSE_DISTANCE` of the ball, else 0: hand over at the ball),
  with grasp's β constant, from 0.5 down to 0 (grasp never ends: the gate's closing time), and
  then place's β lowered too (place carries the ball only while it lasts).

Per setting: the envs whose gate opened, those that brought the ball (max Φ_task > 100, as the
scripted controller's success in `fidelity.py`), the mean max Φ_task, the grasp option's runs
(mean and longest), and how many grasp steps in a row the gate took to open where it did.

    python -m envs.bring_ball.handover --num-envs 16 --steps 500
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from envs.bring_ball.env import BringBall, BringBallConfig
from envs.bring_ball.scripted import CLOSE_DISTANCE, scripted_action
from seqsoac_jax.options import AgentSpec, chain_next

# (name, β_reach away from the ball, β_reach at the ball, β_grasp, β_place)
SETTINGS = (
    ("beta 0.5 everywhere", 0.5, 0.5, 0.5, 0.5),
    ("reach oracle, grasp 0.5", 0.0, 1.0, 0.5, 0.5),
    ("reach oracle, grasp 0.2", 0.0, 1.0, 0.2, 0.5),
    ("reach oracle, grasp 0.1", 0.0, 1.0, 0.1, 0.5),
    ("reach oracle, grasp 0.05", 0.0, 1.0, 0.05, 0.5),
    ("reach oracle, grasp 0", 0.0, 1.0, 0.0, 0.5),
    ("reach oracle, grasp 0.05, place 0.05", 0.0, 1.0, 0.05, 0.05),
    ("reach oracle, grasp 0.05, place 0", 0.0, 1.0, 0.05, 0.0),
)


def chain_rollout(env: BringBall, keys: jax.Array, betas: jax.Array, steps: int) -> dict:
    """The scripted chain from `reset(keys)` [E] under each row of `betas` [S, 4] (β_reach far,
    β_reach near, β_grasp, β_place): per setting and env [S, E], whether the gate opened, the
    max Φ_task, the grasp runs' count, total and longest length, and the length of the grasp run
    in which the gate first opened under grasp (0 where it never did)."""
    spec = AgentSpec.from_env(env, "options-chain")  # the learner's masks and default actions
    grasp, place = spec.names.index("grasp"), spec.names.index("place")
    gate_stage = env.task.names.index("grasp")  # the grasp gate's column of stage_values
    e = jnp.arange(keys.shape[0])

    def actions(s, option):
        """Algorithm 4 line 2 with the controller's action in the actors' place."""
        script = jax.vmap(lambda st: scripted_action(env, st))(s)
        defaults = jax.vmap(spec.default_actions)(s.obs, s.info["stage_values"])  # [E, N, A]
        return spec.combine(option, script, defaults[e, option])

    def one_setting(beta):
        state = jax.vmap(env.reset)(keys)
        zeros = jnp.zeros(keys.shape[:1], jnp.int32)
        no = jnp.zeros(keys.shape[:1], bool)
        carry0 = (state, zeros, zeros, zeros, zeros, zeros, zeros, no, jnp.zeros(keys.shape[:1]))

        def body(carry, k):
            s, option, run, runs, total, longest, opened_at, opened, max_phi = carry
            s2 = jax.vmap(env.step)(s, actions(s, option))
            task = jax.vmap(env.task_state)(s2.data)
            near = jnp.linalg.norm(task["grasp"] - task["ball"], axis=-1) < CLOSE_DISTANCE
            b = jnp.where(near, beta[1], beta[0])
            b = jnp.where(option == grasp, beta[2], jnp.where(option == place, beta[3], b))
            terminate = jax.random.uniform(k, b.shape) < b
            in_grasp = option == grasp
            run = jnp.where(in_grasp, run + 1, 0)
            gate = s2.info["stage_values"][:, gate_stage] > 0.5
            was = s.info["stage_values"][:, gate_stage] > 0.5
            first = in_grasp & gate & ~was & (opened_at == 0)
            opened_at = jnp.where(first, run, opened_at)
            opened = opened | gate
            ended = in_grasp & terminate
            runs, total = runs + ended, total + ended * run
            longest = jnp.maximum(longest, run)
            run = jnp.where(ended, 0, run)
            option = jnp.where(terminate, chain_next(option, spec.num_options), option)
            max_phi = jnp.maximum(max_phi, s2.metrics["task_potential"])
            return (s2, option, run, runs, total, longest, opened_at, opened, max_phi), None

        ks = jax.random.split(jax.random.fold_in(keys[0], 7), steps)
        out, _ = jax.lax.scan(body, carry0, ks)
        _, _, run, runs, total, longest, opened_at, opened, max_phi = out
        # A grasp run still going at the end counts as a run.
        going = run > 0
        return {
            "opened": opened,
            "opened_after": opened_at,
            "max_phi": max_phi,
            "grasp_runs": runs + going,
            "grasp_steps": total + run,
            "longest_grasp_run": longest,
        }

    return jax.tree.map(np.asarray, jax.jit(jax.vmap(one_setting))(betas))


def table(out: dict, names: list[str]) -> str:
    rows = [
        "| termination probabilities | envs with a grasp | envs bringing the ball (max Φ_task > "
        "100) | mean max Φ_task | grasp runs: mean, longest | grasp steps in a row to the gate "
        "(median) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for i, name in enumerate(names):
        opened, n = out["opened"][i], out["opened"][i].size
        mean_run = out["grasp_steps"][i].sum() / max(1, out["grasp_runs"][i].sum())
        at = out["opened_after"][i][out["opened_after"][i] > 0]
        after = np.median(at) if at.size else float("nan")
        rows.append(
            f"| {name} | {int(opened.sum())}/{n} | {int((out['max_phi'][i] > 100).sum())}/{n} | "
            f"{out['max_phi'][i].mean():.1f} | "
            f"{mean_run:.1f}, {int(out['longest_grasp_run'][i].max())} | {after:.0f} |"
        )
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=500, help="one episode (the thesis's 500)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--physics", default="fast")
    p.add_argument("--model-dir", default=None)
    speed = BringBallConfig.ball_speed
    p.add_argument("--ball-speed", type=float, default=speed, help="as in training")
    a = p.parse_args(argv)
    if a.num_envs <= 0 or a.steps <= 0:
        raise SystemExit(f"error: --num-envs and --steps must be > 0, got {a.num_envs}, {a.steps}")
    env = BringBall(physics=a.physics, model_dir=a.model_dir, ball_speed=a.ball_speed)
    keys = jax.random.split(jax.random.PRNGKey(a.seed), a.num_envs)
    betas = jnp.asarray([s[1:] for s in SETTINGS], jnp.float32)
    out = chain_rollout(env, keys, betas, a.steps)
    print(
        f"bring_ball {a.physics}, {a.num_envs} envs, {a.steps} steps, seed {a.seed}, "
        f"ball speed {a.ball_speed:g}"
    )
    print(table(out, [s[0] for s in SETTINGS]))


if __name__ == "__main__":
    main()
