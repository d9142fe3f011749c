"""Train on the toy switches task (thesis Figure 3.2, Scenario 1): `python -m experiments.switches`.

The defaults learn on a CPU in about a minute; see `--help` for every flag.
"""

from experiments.common import Args, main

DEFAULTS = Args(num_envs=32, total_steps=32 * 100 * 40, chunk_steps=100, preset="fast")

if __name__ == "__main__":
    main("switches", DEFAULTS)
