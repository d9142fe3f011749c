"""Where an MJX env step spends its time: each stage of `mjx.step`, timed alone, batched.

    python -m benchmarks.step_breakdown --env bring_ball --physics fast --num-envs 16384

Each stage of MuJoCo's forward pass (`mjx._src.forward`: kinematics, com_pos, crb, factor_m,
collision, make_constraint, transmission, the velocity stage, actuation, acceleration, the
constraint solver, the Euler integrator) is jitted and vmapped on its own, and run on the batch
of states that the previous stages produce from a short random rollout (so contacts and
constraint rows are those of a running episode). Then the whole `mjx.step`, and the env's whole
control step (substeps, observation, rewards, count cell) for reference. The stages add up to
more than the fused step (XLA fuses across stage boundaries), but their ratios say which stage to
shrink. Prints a table; nothing is recorded.
"""

from __future__ import annotations

import argparse
import time

import jax
import jax.numpy as jnp
from mujoco.mjx._src import collision_driver, constraint, forward, smooth, solver

import envs
from benchmarks.env_throughput import random_rollout
from benchmarks.record import device_name
from envs import mjx_linesearch
from envs.solver_options import matmul_precision
from envs.wrappers import BatchedEnv

STAGES = (
    ("kinematics", smooth.kinematics),
    ("com_pos", smooth.com_pos),
    ("crb", smooth.crb),
    ("factor_m", smooth.factor_m),
    ("collision", collision_driver.collision),
    ("make_constraint", constraint.make_constraint),
    ("transmission", smooth.transmission),
    ("fwd_velocity", forward.fwd_velocity),
    ("fwd_actuation", forward.fwd_actuation),
    ("fwd_acceleration", forward.fwd_acceleration),
    ("solve", solver.solve),
    ("euler", forward.euler),
)


def _time(f, x, repeats: int) -> float:
    """Seconds per call of the jitted `f(x)` after a compile-and-warm-up call."""
    jax.block_until_ready(f(x))
    start = time.perf_counter()
    for _ in range(repeats):
        out = f(x)
    jax.block_until_ready(out)
    return (time.perf_counter() - start) / repeats


def _time_osc(env, data, repeats: int) -> None:
    """The door's OSC torques on the batch, with the unrolled SPD inverses and with robosuite's
    inv / pinv (`osc.ROBOSUITE_INVERSES`), each with the `arm_state` it reads."""
    from envs.door import osc

    ix = env.ix
    goal_pos, goal_rot = data.site_xpos[:, ix.eef_site], data.site_xmat[:, ix.eef_site]
    posture = data.qpos[:, jnp.asarray(ix.arm_qpos)]
    lo, hi = env._torque_low, env._torque_high
    for name, inv in (
        ("osc (unrolled)", osc.UNROLLED_INVERSES),
        ("osc (inv, pinv)", osc.ROBOSUITE_INVERSES),
    ):

        def one(d, gp, gr, q, inv=inv):
            s = osc.arm_state(env.model_for(d), d, ix)
            return osc.torques(env.osc, s, gp, gr.reshape(3, 3), q, lo, hi, inverses=inv)

        f = jax.jit(jax.vmap(one))
        dt = _time(lambda x, f=f: f(x, goal_pos, goal_rot, posture), data, repeats)
        print(f"{name:>18} {dt * 1e3:>9.3f}  (x{env.n_substeps} per control step)")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="bring_ball", choices=envs.SIMULATED)
    p.add_argument("--physics", default="fast")
    p.add_argument("--models", default=None, help="exported models (envs.make_simulated)")
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--warm-steps", type=int, default=20, help="random steps before timing")
    p.add_argument("--repeats", type=int, default=20)
    a = p.parse_args()

    env = envs.make_simulated(a.env, a.physics, a.models)
    # The stages traced as the env's step traces them: its line search and product precision.
    with mjx_linesearch.mode(env.linesearch), matmul_precision(env.matmul_precision):
        _breakdown(env, a)


def _breakdown(env, a) -> None:
    benv = BatchedEnv(env, a.num_envs)
    model = env.model_for  # each env's own model (the door's pose is a model field)

    start = jax.jit(benv.reset)(jax.random.PRNGKey(0))
    rollout = jax.jit(lambda s, k: random_rollout(benv, s, k, a.warm_steps))
    state = jax.block_until_ready(rollout(start, jax.random.PRNGKey(1)))
    d = state.data
    print(f"device: {device_name()}; {a.env} {a.physics}, {a.num_envs} envs, {env.linesearch} ls")
    print(f"nefc {d._impl.efc_J.shape[-2]}, ncon {d._impl.contact.dist.shape[-1]}")
    print(f"{'stage':>18} {'ms':>9} {'share':>7}")
    rows, total = [], 0.0
    for name, fn in STAGES:
        f = jax.jit(jax.vmap(lambda x, fn=fn: fn(model(x), x)))
        dt = _time(f, d, a.repeats)
        rows.append((name, dt))
        total += dt
        d = f(d)
    for name, dt in rows:
        print(f"{name:>18} {dt * 1e3:>9.3f} {dt / total:>7.1%}")
    print(f"{'sum of stages':>18} {total * 1e3:>9.3f}")
    step = jax.jit(jax.vmap(lambda x: forward.step(model(x), x)))
    print(f"{'mjx.step':>18} {_time(step, state.data, a.repeats) * 1e3:>9.3f}")
    if a.env == "door":  # the OSC runs at every substep: its inverses, timed apart
        _time_osc(env, state.data, a.repeats)
    act = jnp.zeros((a.num_envs, env.action_size))
    env_step = jax.jit(lambda s: benv.step(s, act))
    dt = _time(env_step, state, a.repeats)
    print(f"{'env control step':>18} {dt * 1e3:>9.3f}  ({env.n_substeps} substeps)")
    print(f"{'env steps/s':>18} {a.num_envs / dt:>9,.0f}")


if __name__ == "__main__":
    main()
