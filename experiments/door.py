"""Train on robosuite's Door with a Kinova Jaco under operational-space control (Section 4.2).

    python -m experiments.door                                   # small default, runs on a CPU
    python -m experiments.door --num-envs 8192 --total-steps 20_000_000 --seeds 3   # GPU

`--agent options-chain|option-critic|sac`, `--preset thesis|fast|gpu`,
`--physics fast|thesis|robosuite`;
`--help` lists every flag.
"""

from experiments.common import Args, main

DEFAULTS = Args(
    num_envs=64,
    total_steps=64 * 500 * 1,  # one 500-step episode per env: the curves have data
    chunk_steps=50,
    preset="fast",
    physics="fast",
    checkpoint_every=5,
    eval_episodes=2,
)

if __name__ == "__main__":
    main("door", DEFAULTS)
