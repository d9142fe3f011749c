"""What one gradient step costs in arithmetic: our agents' update against Brax's SAC's.

    python -m benchmarks.learner_flops --env bring_ball --physics fast --models exported_models \
        --batch-size 4096 --agents options-chain option-critic sac

For each agent, `Learner.update` (every option's replay sample, losses, gradients, Adam and
target update, at `--batch-size` per option) is compiled, and XLA's cost analysis of the compiled
program gives its floating-point operations and bytes accessed. Brax's SAC is counted the same
way: the gradients of its own three losses (`brax.training.agents.sac.losses`: alpha, critic,
actor) with its default networks, as `benchmarks.train_throughput` trains it, on the env's
observation and action sizes at the same batch (Adam and the target update left out: a few
hundred thousand parameters, nothing next to the batch). The counts depend on the program, not
on the machine that compiles it, within the backend's fusion choices: the CPU counts what a GPU
computes. They say how much work a vectorised step's learning is, which a throughput side by side
(`gpu_suite.sh peer`) does not. Prints a table; nothing is recorded (a count is not a rate).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

import envs
from benchmarks.learner_breakdown import learner_arguments
from seqsoac_jax.config import TrainConfig
from seqsoac_jax.presets import preset
from seqsoac_jax.train import Learner


def _cost(compiled) -> dict[str, float]:
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {"gflop": ca.get("flops", 0.0) / 1e9, "gbytes": ca.get("bytes accessed", 0.0) / 1e9}


def update_cost(env, env_name: str, agent_name: str, batch: int, preset_name: str) -> dict:
    """XLA's count of one `Learner.update` of `agent_name` at `batch` per option."""
    agent = preset(
        env_name,
        preset_name,
        agent_name,
        batch_size=batch,
        buffer_size=2 * batch,
        learning_starts=0,
        updates_per_step=1,
    )
    learner = Learner(env, agent, TrainConfig(num_envs=1, chunk_steps=1))
    ts = jax.eval_shape(learner.init, jax.random.PRNGKey(0))
    compiled = jax.jit(learner.update).lower(ts, jax.random.PRNGKey(1)).compile()
    return {**_cost(compiled), "options": learner.num_options}


def brax_sac_cost(obs_size: int, action_size: int, batch: int) -> dict:
    """XLA's count of the gradients of Brax's SAC's three losses at `batch`."""
    from envs.brax_adapter import brax_jax_compat

    brax_jax_compat()
    from brax.training.agents.sac import losses as sac_losses
    from brax.training.agents.sac import networks as sac_networks
    from brax.training.types import Transition

    nets = sac_networks.make_sac_networks(obs_size, action_size)
    alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(nets, 1.0, 0.99, action_size)
    key = jax.random.PRNGKey(0)
    policy = jax.eval_shape(nets.policy_network.init, key)
    q = jax.eval_shape(nets.q_network.init, key)
    zeros = lambda *shape: jax.ShapeDtypeStruct(shape, jnp.float32)  # noqa: E731
    batch_t = Transition(
        observation=zeros(batch, obs_size),
        action=zeros(batch, action_size),
        reward=zeros(batch),
        discount=zeros(batch),
        next_observation=zeros(batch, obs_size),
        extras={"state_extras": {"truncation": zeros(batch)}},
    )

    def grads(policy, q, target_q, log_alpha, transitions, key):
        k_alpha, k_critic, k_actor = jax.random.split(key, 3)
        alpha = jnp.exp(log_alpha)
        return (
            jax.grad(alpha_loss)(log_alpha, policy, None, transitions, k_alpha),
            jax.grad(critic_loss)(q, policy, None, target_q, alpha, transitions, k_critic),
            jax.grad(actor_loss)(policy, None, q, alpha, transitions, k_actor),
        )

    lowered = jax.jit(grads).lower(policy, q, q, zeros(), batch_t, key)
    return {**_cost(lowered.compile()), "options": 1}


def main(argv: list[str] | None = None) -> None:
    p = learner_arguments(__doc__.splitlines()[0], num_envs=False)  # an update sees no env batch
    p.add_argument("--preset", default="fast")
    p.add_argument("--no-brax", action="store_true", help="leave Brax's SAC out")
    args = p.parse_args(argv)
    env = envs.make_simulated(args.env, args.physics, args.models)
    rows = {
        name: update_cost(env, args.env, name, args.batch_size, args.preset) for name in args.agents
    }
    if not args.no_brax:
        rows["brax-sac"] = brax_sac_cost(env.observation_size, env.action_size, args.batch_size)
    base = rows.get("brax-sac")
    print(f"{args.env} ({args.physics}), batch {args.batch_size} per option; XLA's cost analysis")
    print(f"{'agent':<14} {'options':>7} {'GFLOP':>8} {'GB accessed':>12}  vs Brax's SAC")
    for name, r in rows.items():
        ratio = f"{r['gflop'] / base['gflop']:.2f}x" if base else "-"
        print(f"{name:<14} {r['options']:>7} {r['gflop']:>8.2f} {r['gbytes']:>12.3f}  {ratio}")


if __name__ == "__main__":
    main()
