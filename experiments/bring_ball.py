"""Train on DM Control's manipulator bring_ball as the thesis set it (Section 4.1).

    python -m experiments.bring_ball --num-envs 256            # small default, runs on a CPU
    python -m experiments.bring_ball --num-envs 4096 --total-steps 20_000_000 --seeds 3  # GPU

`--agent options-chain|option-critic|sac`, `--preset thesis|fast|gpu`, `--physics fast|fidelity`;
`--help` lists every flag.
"""

from experiments.common import Args, main

DEFAULTS = Args(
    num_envs=256,
    total_steps=256 * 500 * 2,  # two 500-step episodes per env: the curves have data
    chunk_steps=100,
    preset="fast",
    physics="fast",
    checkpoint_every=5,
    eval_episodes=2,
)

if __name__ == "__main__":
    main("bring_ball", DEFAULTS)
