"""The thesis's Chapter 4 comparison on one GPU: the three agents trained side by side, then the
figures and the results table.

    python -m experiments.reproduce --env bring_ball --time-limit 1800 --out runs/repro

Each agent (options-chain, option-critic, sac) is one process of `experiments.<env>` with
`--seeds` vmapped seeds, and the three share the GPU (each gets a third of its memory, so their
compiles overlap and their kernels interleave). Every run stops at `--total-steps` or after
`--time-limit` seconds of training, checkpointed (resume any of them with `--resume`). The
runs train under the env's default physics (bring_ball: `fidelity`; the door: `fast`) unless
`--physics` says otherwise (`--physics fast` trains bring_ball 8.3x faster on one H200, as
benchmarks/gpu_suite.sh runs it). Each run ends with its evaluation under the training physics
and, where that is another, once more under the env's reference physics (`--check-physics`:
dm_control's `fidelity` for bring_ball, `thesis` for the door), which tells whether what the
fast physics trained still holds. Then `experiments.plot` draws Figs. 4.2-4.4 (4.7-4.9 for the
door) and `experiments.report` writes the table, the claims' verdicts and the physics check.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

from seqsoac_jax.config import EXECUTION_MODELS as AGENTS
from seqsoac_jax.config import refused_settings

REFERENCE_PHYSICS = {"bring_ball": "fidelity", "door": "thesis"}


def _for_agent(extra: list[str], agent: str) -> list[str]:
    """The arguments for one agent's run: `--override` items of settings the agent refuses
    (seqsoac_jax.config.refused_settings: the chain's own for the others, the options agents'
    own for SAC) are left out of its run, so that an ablation of the chain (`--override
    kappa=0.1`) or of Def. 7 (`option_reward=potential`) still trains the baselines."""
    refused = refused_settings(agent)
    out, in_override = [], False
    for x in extra:
        if x.startswith("--"):
            in_override = x == "--override"
        elif in_override and x.split("=", 1)[0] in refused:
            print(f"note: {x} is not {agent}'s setting: not passed to it")
            continue
        out.append(x)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=" ".join(__doc__.split("\n\n")[0].split()),
        epilog="Other arguments go to experiments.<env> unchanged (e.g. --models, --override).",
    )
    p.add_argument("--env", default="bring_ball", choices=("bring_ball", "door", "switches"))
    p.add_argument("--agents", nargs="+", default=list(AGENTS), choices=AGENTS)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--num-envs", type=int, default=1024)
    p.add_argument("--total-steps", type=int, default=500_000_000)
    p.add_argument("--time-limit", type=float, default=1800.0, help="training seconds per agent")
    p.add_argument("--preset", default=None, help="default: gpu (switches: fast)")
    p.add_argument(
        "--chunk-steps",
        type=int,
        default=100,
        help="vectorised steps per chunk: a divisor of the 500-step episodes, so that every "
        "5th chunk logs finished episodes",
    )
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=50,
        help="chunks between checkpoints (each holds the replay buffers: GBs)",
    )
    p.add_argument("--out", default="runs/reproduce")
    p.add_argument(
        "--results", default=None, help="Markdown table to write (default OUT/RESULTS.md)"
    )
    p.add_argument(
        "--check-physics",
        default=None,
        help="physics config to evaluate every run under as well (default: the env's reference, "
        "bring_ball fidelity, door thesis; 'none' skips it)",
    )
    a, extra = p.parse_known_args(argv)
    extra = [x for x in extra if x != "--"]  # the rest goes to experiments.<env> as it is

    check = a.check_physics or REFERENCE_PHYSICS.get(a.env, "none")
    preset = a.preset or ("fast" if a.env == "switches" else "gpu")
    os.makedirs(a.out, exist_ok=True)
    share = f"{0.9 / len(a.agents):.2f}"
    env = {**os.environ, "XLA_PYTHON_CLIENT_MEM_FRACTION": share}
    procs = []
    for agent in a.agents:
        cmd = [sys.executable, "-m", f"experiments.{a.env}", "--agent", agent]
        cmd += ["--seeds", str(a.seeds), "--num-envs", str(a.num_envs)]
        cmd += ["--total-steps", str(a.total_steps), "--time-limit", str(a.time_limit)]
        cmd += ["--preset", preset, "--out", a.out, "--chunk-steps", str(a.chunk_steps)]
        cmd += ["--checkpoint-every", str(a.checkpoint_every), *_for_agent(extra, agent)]
        if check != "none":
            cmd += ["--check-physics", check]
        log = open(os.path.join(a.out, f"{a.env}__{agent}.log"), "w")
        print(" ".join(cmd[1:]), f"> {log.name}")
        procs.append((agent, subprocess.Popen(cmd, env=env, stdout=log, stderr=subprocess.STDOUT)))
    failed = [agent for agent, proc in procs if proc.wait() != 0]
    if failed:
        print(f"error: the runs of {failed} failed; see their logs in {a.out}")
    # This invocation's run folders (each child prints its own), never older ones in --out.
    runs = [_run_folder(os.path.join(a.out, f"{a.env}__{agent}.log")) for agent in a.agents]
    runs = [r for r in runs if r and os.path.exists(os.path.join(r, "eval.json"))]
    if not runs:
        return 1
    from experiments import plot, report

    plot.main([*runs, "--out", os.path.join(a.out, "figures")])
    report.main([*runs, "--out", a.results or os.path.join(a.out, "RESULTS.md")])
    return 1 if failed else 0


def _run_folder(log: str) -> str | None:
    """The run folder a child's log names ("run folder: DIR"), or None."""
    with open(log) as f:
        for line in f:
            if line.startswith("run folder: "):
                return line[len("run folder: ") :].strip()
    return None


if __name__ == "__main__":
    raise SystemExit(main())
