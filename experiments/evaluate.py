"""Evaluate a run's latest checkpoint: `python -m experiments.evaluate RUN [--video]`.

Rebuilds the env and learner from the run's `config.json`, restores the last checkpoint's
networks (or, in a run folder that came back without its checkpoints, the networks saved beside
them: RUN/networks, seqsoac_jax/checkpoint.py), runs
deterministic evaluation episodes (mean actions, greedy π_Ω, Bernoulli terminations unless
`--terminations` names an analysis) for every
seed, and writes `eval.json` / `eval.npz` (max task potential, return, partition score, option
use) and, with `--video`, an option-annotated video of seed 0's first episode.

`--physics NAME` evaluates the same parameters under another physics config of the env, e.g. a
bring_ball policy trained under `fast` checked under dm_control's `fidelity`: the fast config is
fit for training only if what it trains still works under the reference physics. Its files are
`eval_<NAME>.json` / `.npz` (and `eval_episode_<NAME>`), next to the run's own `eval.json`.

`--terminations greedy` terminates an option exactly where β > 0.5, with the sampling noise taken
out: where the terminations point. `--terminations last-holds` (the options chain) samples them,
but keeps the chain's last option while its gates are open (the door's pull with the handle
grasped), so the chain cannot wrap back to its first option and undo the hand-over: what its
actors do once the terminations hold. Both are analyses, not the learned behaviour; their files
carry `_<MODE>-terminations` after the physics suffix, and `experiments.plot` / `.report` leave
them out of the physics checks.
The env is rebuilt with the run's `--env-override` fields (`Run.env_overrides` of its config).
"""

from __future__ import annotations

import argparse
import json
import os

import jax
import numpy as np

import envs
from seqsoac_jax import checkpoint, distributed
from seqsoac_jax.config import AgentConfig, TrainConfig
from seqsoac_jax.evaluation import EVAL_TERMINATIONS, check_terminations


def _tuples(d: dict) -> dict:
    return {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}


def render_frames(env_name: str, env, data) -> list:
    if env_name == "switches":
        from envs.switches import render

        return render(data)
    from importlib import import_module

    render = import_module(f"envs.{env_name}.render").render
    return render(env, data)


def write_video(run_dir: str, env_name: str, learner, traj: dict, suffix: str = "") -> str:
    """An option-annotated video of the episode `traj["data"]` recorded (`evaluate_run(...,
    record=True)`: seed 0's first episode, the one the option-use figure shows):
    `eval_episode<suffix>.mp4` (or .gif) in `run_dir`; the path."""
    from experiments import video

    t = learner.env.episode_length - 1  # the last step's data already belongs to the next episode
    data = jax.tree.map(lambda x: np.asarray(x[:t]), traj["data"])
    frames = render_frames(env_name, learner.env, data)
    frames = video.annotate(
        frames, traj["option"][0, :t, 0], traj["task_potential"][0, :t, 0], learner.spec.names
    )
    return video.write(frames, os.path.join(run_dir, f"eval_episode{suffix}"), fps=25)


def switching_table(switching: dict) -> str:
    """`eval/switching` as text: one row per option in use and progress at s' (how many leading
    gates are open), with every option's value there, the switch gain, β and σ(gain / κ)."""
    names = list(switching)
    head = ["option", "progress", "share"] + [f"Q {n}" for n in names]
    head += ["gain", "beta", "sigma(gain/k)"]
    rows = [head]
    for option, by_progress in switching.items():
        for progress, r in by_progress.items():
            row = [option, progress.removeprefix("progress_"), f"{r['share']:.3f}"]
            row += [f"{r['values'][n]:.2f}" for n in names]
            row += [f"{r[k]:+.2f}" if k == "switch_gain" else f"{r[k]:.2f}" for k in
                    ("switch_gain", "beta", "beta_at_equilibrium")]  # fmt: skip
            rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "why the options hand over (values at s', from the target critics):\n" + "\n".join(lines)


def undone_table(undone: dict) -> str:
    """`eval/undone` as text: per option and progress at s, the steps that left such a state
    and the share of them that closed a gate."""
    rows = [
        f"  {option}: progress {p.removeprefix('progress_')}: {r['undone']:.3f} of {r['left']}"
        for option, by_progress in undone.items()
        for p, r in by_progress.items()
    ]
    return (
        "gates closed by the option in use (share of its steps from a state of that progress):\n"
        + "\n".join(rows)
    )


def ledger_table(ledger: dict) -> str:
    """`eval/ledger` as text: per subtask its gains and losses per episode and the share of the
    gains paid to its own option (Def. 7), then the episode's ΔΦ and the gains left unpaid."""
    rows = []
    for name, r in ledger["subtasks"].items():
        paid = "-" if r["paid_share"] is None else f"{r['paid_share']:.3f}"
        rows.append(f"  {name}: gains {r['gains']:.2f}, losses {r['losses']:.2f}, paid {paid}")
    rows.append(
        f"  potential change {ledger['potential_change']:.2f}, unpaid {ledger['unpaid']:.2f}"
    )
    scheme = ledger.get("trained_reward", "def7")
    if scheme == "def7":
        head = (
            "where Def. 7 pays the progress (per episode; its return = potential change - unpaid):"
        )
    else:  # an ablation's return is its own scheme's
        head = f"where Def. 7 would pay the progress (per episode; trained under {scheme!r}):"
    return "\n".join([head, *rows])


def main(argv=None):
    from experiments.common import (
        brief_summary,
        evaluate_run,
        physics_suffix,
        save_evaluation,
        use_compile_cache,
    )
    from seqsoac_jax.train import Learner

    p = argparse.ArgumentParser(description="Evaluate a run's latest checkpoint.")
    p.add_argument("run")
    p.add_argument("--episodes", type=int, default=None, help="default: the run's eval_episodes")
    p.add_argument("--video", action="store_true", help="write an option-annotated video")
    p.add_argument("--seed", type=int, default=1234)
    p.add_argument(
        "--models", default=None, help="exported models folder (see envs.make_simulated)"
    )
    p.add_argument(
        "--physics",
        default=None,
        help="evaluate under this physics config (default: the run's own); writes eval_<NAME>.*",
    )
    p.add_argument(
        "--terminations",
        choices=EVAL_TERMINATIONS,
        default="sampled",
        help="sampled: Bernoulli(β), as in training (Algorithm 4); greedy: terminate where "
        "β > 0.5; last-holds: the chain's last option does not end while its gates are open; "
        "the last two write eval*_<MODE>-terminations.*",
    )
    p.add_argument(
        "--compile-cache",
        default="default",
        help="JAX's persistent compilation cache folder, or none (as the training commands')",
    )
    a = p.parse_args(argv)
    if a.episodes is not None and a.episodes < 1:
        raise SystemExit(f"error: --episodes must be >= 1, got {a.episodes}")
    use_compile_cache(a.compile_cache)

    config_path = os.path.join(a.run, "config.json")
    if not os.path.exists(config_path):
        raise SystemExit(f"error: {a.run!r} is not a run folder (no config.json)")
    with open(config_path) as f:
        config_json = f.read()
    config = json.loads(config_json)
    run = config["Run"]
    try:  # before the checkpoint is read: the mode needs only the run's agent
        execution = config.get("AgentConfig", {}).get("execution", AgentConfig.execution)
        check_terminations(a.terminations, execution)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    if checkpoint.latest(a.run) is None and checkpoint.saved_networks(a.run) is None:
        raise SystemExit(f"error: no checkpoint and no saved networks in {a.run!r}")
    agent = AgentConfig(**_tuples(config["AgentConfig"]))
    train = TrainConfig(**config["TrainConfig"])
    physics = a.physics or run["physics"]
    env_cfg = run.get("env_overrides", {})
    if physics != run["physics"] and run["env"] not in envs.SIMULATED:
        raise SystemExit(f"error: {run['env']!r} has no physics configs (--physics {physics!r})")
    try:
        env = envs.make_simulated(run["env"], physics, a.models, **env_cfg)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    own_physics = physics == run["physics"]
    analysis = a.terminations != "sampled"
    suffix = ("" if own_physics else physics_suffix(physics)) + (
        f"_{a.terminations}-terminations" if analysis else ""
    )
    learner = Learner(env, agent, train, num_shards=run.get("devices", 1))
    # The checkpoint holds the env states of the run's own physics (their contact arrays differ
    # between configs): its structure locates the networks, the only leaves read.
    trained = learner
    if not own_physics:
        trained_env = envs.make_simulated(run["env"], run["physics"], a.models, **env_cfg)
        trained = Learner(trained_env, agent, train, num_shards=learner.num_shards)
    keys = jax.random.split(jax.random.PRNGKey(0), train.num_seeds)
    like = jax.eval_shape(lambda k: distributed.init(trained, k), keys)
    try:
        params, target_critic, chunk = checkpoint.load_run_networks(a.run, like, config_json)
    except ValueError as e:
        raise SystemExit(f"error: {e}") from None
    episodes = a.episodes or train.eval_episodes
    key = jax.random.PRNGKey(a.seed)
    summary, traj = evaluate_run(
        learner, params, target_critic, episodes, key, a.video, terminations=a.terminations
    )
    summary["checkpoint_chunk"] = chunk
    summary["eval/physics"] = physics
    save_evaluation(a.run, summary, traj, learner.spec.names, suffix)
    print(json.dumps(brief_summary(summary), indent=2))
    if summary["eval/switching"]:
        print(switching_table(summary["eval/switching"]))
    if any(summary.get("eval/undone", {}).values()):
        print(undone_table(summary["eval/undone"]))
    if summary.get("eval/ledger"):
        print(ledger_table(summary["eval/ledger"]))

    if a.video:
        path = write_video(a.run, run["env"], learner, traj, suffix)
        print(f"video: {path}")
    return summary


if __name__ == "__main__":
    main()
