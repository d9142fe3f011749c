"""Train on DM Control's manipulator bring_ball as the thesis set it (Section 4.1).

    python -m experiments.bring_ball --num-envs 256            # small default, runs on a CPU
    python -m experiments.bring_ball --num-envs 4096 --total-steps 20_000_000 --seeds 3  # GPU

`--agent options-chain|option-critic|sac`, `--preset thesis|fast|gpu`, `--physics fidelity|fast`;
`--help` lists every flag. The physics default is `fidelity`, dm_control's own options: `fast`
(about 9x the env steps/s on one H100) trains policies that do not all hold under `fidelity`
(SAC's does not, option-critic's and the options chain's do; docs/bring_ball.md, "A trained
policy under both"), so a run under `fast` is a throughput choice to check with
`--check-physics fidelity`.
"""

from experiments.common import Args, main

DEFAULTS = Args(
    num_envs=256,
    total_steps=256 * 500,  # one 500-step episode per env: a few minutes on a CPU under fidelity
    chunk_steps=100,
    preset="fast",
    physics="fidelity",
    checkpoint_every=5,
    eval_episodes=2,
)

if __name__ == "__main__":
    main("bring_ball", DEFAULTS)
