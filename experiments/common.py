"""The shared driver of the experiment commands: CLI, run folder, logs, checkpoints, resume.

`main(env_name, default_args)` parses a typed CLI (tyro), validates everything before
anything compiles, then runs the jitted chunk of `seqsoac_jax.train.Learner` in a host loop over
a batch of seeds (vmapped in one program): a progress bar with live headline metrics, metrics as
JSONL and TensorBoard, a full-state checkpoint every few chunks and on Ctrl-C, and a final
deterministic evaluation. `--resume RUN` continues a run from its last checkpoint and refuses a
folder written by another config.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import math
import os
import signal
import time

import jax
import jax.numpy as jnp
import numpy as np

import envs
from seqsoac_jax import checkpoint, device_loops, distributed
from seqsoac_jax.config import (
    EXECUTION_MODELS,
    TrainConfig,
    check_compatible,
    to_json,
    unused_settings,
)
from seqsoac_jax.evaluation import (
    PARTITION_VERSION,
    option_use,
    reward_ledger,
    switch_gains,
    switching,
    undone,
)
from seqsoac_jax.presets import preset
from seqsoac_jax.train import Learner


@dataclasses.dataclass
class Args:
    """Train an agent on a sequential task and write a run folder."""

    agent: str = "options-chain"
    """options-chain | option-critic | sac"""
    num_envs: int = 64
    seeds: int = 1
    """number of seeds, vmapped in one program"""
    seed: int = 0
    total_steps: int = 200_000
    """env steps per seed"""
    chunk_steps: int = 100
    """vectorised steps per compiled chunk (one host callback per chunk)"""
    preset: str = "fast"
    """hyperparameter preset: thesis | fast | gpu (bring_ball and door; see seqsoac_jax.presets)"""
    physics: str = "fast"
    """physics config of the MuJoCo envs (bring_ball: fast | fidelity; door: fast | thesis |
    robosuite), or one of their variants (envs/<env>/model.py VARIANTS, e.g. fast+dt2); the toy
    task has none"""
    models: str | None = None
    """folder of exported models (<models>/bring_ball, <models>/door) for machines without
    dm_control / robosuite; default $SEQSOAC_MODELS, else the installed packages"""
    out: str = "runs"
    resume: str | None = None
    """a run folder to continue from its last checkpoint"""
    checkpoint_every: int = 10
    """chunks between checkpoints"""
    time_limit: float | None = None
    """stop training after this many seconds of training time (compile excluded, the time
    before a resume included), checkpoint and evaluate; to go on, `--resume` with a larger
    limit or none (the same limit trains one more chunk)"""
    eval_episodes: int = 8
    check_physics: str | None = None
    """also evaluate the final networks under this physics config (e.g. bring_ball's fidelity,
    to check what `fast` trained): eval_<NAME>.json / .npz beside eval.json"""
    plot: bool = True
    """after training, write the thesis's figures of this run into RUN/figures (`experiments.plot`:
    max task potential and return over training, option use over a test episode)"""
    video: bool = False
    """after training, write an option-annotated video of seed 0's first evaluation episode
    (eval_episode.mp4, or .gif without ffmpeg); MuJoCo tasks render with MUJOCO_GL=osmesa (CPU)
    or egl (GPU)"""
    override: tuple[str, ...] = ()
    """agent config overrides, e.g. --override batch_size=512 alpha=0.01 max_grad_norm=inf;
    recorded in the run's config (the plots' labels), and `--resume` takes them, with the ones
    given then on top (of which only the rates, α, κ and max_grad_norm may differ)"""
    env_override: tuple[str, ...] = ()
    """env config overrides, e.g. --env-override latch=True count_xi=0 (the door's fields:
    envs.door.env.DoorConfig; bring_ball's: envs.bring_ball.env.BringBallConfig); recorded in
    the run's config, so evaluation rebuilds the same env and `--resume` takes them (other
    values are refused)"""
    tensorboard: bool = True
    compile_cache: str = "default"
    """folder of JAX's persistent compilation cache, so that a second run or a resume of the same
    program skips most of its compile; "default": $SEQSOAC_JAX_CACHE, else
    ~/.cache/seqsoac_jax/xla; "none": no cache"""
    device_loops: bool = False
    """keep XLA's while loops and conds on the GPU as command buffers (seqsoac_jax.device_loops):
    1.22x bring_ball `fidelity`'s env step on one H200 (two processes), 0.97x `fast`'s on one
    H100; its effect on the training step is unmeasured"""
    devices: int | None = None
    """devices to shard the envs over (data parallel); default: every device"""
    coordinator: str | None = None
    """multi-host: host:port of process 0; with --num-processes and --process-id"""
    num_processes: int = 1
    process_id: int = 0


def default_compile_cache() -> str:
    """$SEQSOAC_JAX_CACHE, else ~/.cache/seqsoac_jax/xla: shared by the commands and the tests."""
    return os.environ.get("SEQSOAC_JAX_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "seqsoac_jax", "xla"
    )


def use_compile_cache(folder: str = "default") -> str | None:
    """Turn on JAX's persistent compilation cache in `folder` (see `Args.compile_cache`); returns
    the folder, or None for "none". Programs that compile in under a second are not stored."""
    if folder == "none":
        return None
    if folder == "default":
        folder = default_compile_cache()
    jax.config.update("jax_compilation_cache_dir", folder)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return folder


def physics_suffix(physics: str) -> str:
    """The file-name suffix of an evaluation under another physics config (eval_<NAME>.json):
    the name, with a variant's "/" (e.g. `fast+it10/10`) as "-"."""
    return "_" + physics.replace("/", "-")


def _finite(x: float, spec: str, otherwise: str = "-") -> str:
    return format(x, spec) if np.isfinite(x) else otherwise


def _float_word(v: str):
    """`inf`, `-inf` and `nan` (no Python literals) as floats; other words stay strings."""
    return float(v) if v.strip().lower().lstrip("+-") in ("inf", "infinity", "nan") else v


def parse_overrides(items) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise SystemExit(f"error: override {item!r} is not of the form key=value")
        k, v = item.split("=", 1)
        if k == "execution":
            raise SystemExit("error: the execution model is --agent, not an override")
        try:
            out[k] = ast.literal_eval(v)
        except (ValueError, SyntaxError):
            out[k] = _float_word(v)
        if isinstance(out[k], list):  # alpha=[1e-4,0,1e-3] means the tuple
            out[k] = tuple(out[k])
    return out


def env_overrides(items) -> dict:
    """`--env-override` items as env config fields; the physics config and the model folder
    have flags of their own."""
    out = parse_overrides(items)
    for k, flag in (("physics", "--physics"), ("model_dir", "--models")):
        if k in out:
            raise SystemExit(f"error: the env's {k} is {flag}, not an --env-override")
    return out


def resume_point(run_dir: str) -> tuple[str, dict]:
    """The latest checkpoint of `run_dir` and the config saved with it, read once for both the
    overrides a resume keeps and the check that the run's config is unchanged."""
    ckpt = checkpoint.latest(run_dir)
    if ckpt is None:
        raise SystemExit(f"error: no checkpoint in {run_dir!r} to resume from")
    try:
        with open(os.path.join(ckpt, checkpoint.META)) as f:
            return ckpt, json.load(f)["config"]
    except (OSError, ValueError, KeyError) as e:
        raise SystemExit(f"error: unreadable checkpoint metadata in {ckpt!r}: {e}") from None


def with_saved_overrides(args: Args, saved: dict | None) -> Args:
    """A `--resume` takes the run's own `--override` and `--env-override` items
    (`Run.agent_overrides`, `Run.env_overrides`), with the ones given now on top: resuming
    needs no more than the run folder beside the original flags, and a rescue from a NaN needs
    only what it changes (e.g. `--override actor_lr=1e-5`). The rates and weights a resume may
    change (checkpoint.MAY_CHANGE_ON_RESUME) are those of the latest checkpoint's config
    (`saved`) unless given now: a rescue's smaller rates stay through later plain resumes."""
    if not args.resume:
        return args
    try:
        with open(os.path.join(args.resume, "config.json")) as f:
            run = json.load(f).get("Run", {})
    except (OSError, ValueError):
        return args  # no readable config: the config check names what differs
    trained = dict(run.get("agent_overrides", {}))
    agent = (saved or {}).get("AgentConfig", {})
    for name in checkpoint.MAY_CHANGE_ON_RESUME:
        section, field = name.split(".")
        if section == "AgentConfig" and field in agent:
            trained[field] = agent[field]
    for name in unused_settings(agent.get("execution")):
        trained.pop(name, None)  # runs before these resolved to 0 recorded values never used

    def merged(given: tuple[str, ...], old: dict) -> tuple[str, ...]:
        now = {item.split("=", 1)[0] for item in given}
        return tuple(f"{k}={v!r}" for k, v in old.items() if k not in now) + tuple(given)

    return dataclasses.replace(
        args,
        override=merged(args.override, trained),
        env_override=merged(args.env_override, run.get("env_overrides", {})),
    )


def resume_changes(saved: dict, now: dict) -> list[str]:
    """'section.field old -> new' for each checkpoint.MAY_CHANGE_ON_RESUME value a resume
    changes (the record of the overrides aside)."""
    out = []
    for name in checkpoint.MAY_CHANGE_ON_RESUME:
        section, field = name.split(".")
        old, new = saved.get(section, {}).get(field), now.get(section, {}).get(field)
        # Runs before the chain's own settings resolved to 0 for the others recorded unused ones.
        unused = section == "AgentConfig" and field in unused_settings(
            now.get(section, {}).get("execution")
        )
        if name != "Run.agent_overrides" and old != new and not unused:
            out.append(f"{name} {old!r} -> {new!r}")
    return out


def _started_overrides(config_json: str, saved: dict) -> str:
    """The resumed run's config with the `Run.agent_overrides` it was started with: the record
    names the experiment (the plots' labels), while what a rescue changed (e.g. a smaller
    `actor_lr`) is in its AgentConfig."""
    now = json.loads(config_json)
    now["Run"].pop("agent_overrides", None)
    if "agent_overrides" in saved.get("Run", {}):
        now["Run"]["agent_overrides"] = saved["Run"]["agent_overrides"]
    return json.dumps(now, indent=2, sort_keys=True)


def build(env_name: str, args: Args):
    """Validate the CLI and build (env, learner, config JSON); every error is one clear line."""
    if args.agent not in EXECUTION_MODELS:
        raise SystemExit(f"error: unknown agent {args.agent!r}; choose one of {EXECUTION_MODELS}")
    if args.time_limit is not None and not args.time_limit > 0:
        raise SystemExit(f"error: --time-limit must be positive seconds, got {args.time_limit}")
    if args.checkpoint_every < 1:
        raise SystemExit(
            f"error: --checkpoint-every must be >= 1 chunk, got {args.checkpoint_every}"
        )
    if env_name not in envs.SIMULATED and args.physics != Args.physics:
        raise SystemExit(f"error: --physics: {env_name!r} has no physics configs")
    env_cfg = env_overrides(args.env_override)
    agent_cfg = parse_overrides(args.override)
    for name in unused_settings(args.agent):
        given = np.ravel(np.asarray(agent_cfg.get(name, 0.0), object))
        if any(isinstance(k, int | float) and k != 0 for k in given):
            raise SystemExit(
                f"error: {name}: {args.agent} has no termination entropy (option-critic omits "
                f"it, Chapter 4; sac has no terminations), got {name}={agent_cfg[name]!r}"
            )
    try:
        env = envs.make_simulated(env_name, args.physics, args.models, **env_cfg)
        agent = preset(env_name, args.preset, args.agent, **agent_cfg)
        train = TrainConfig(
            num_envs=args.num_envs,
            total_steps=args.total_steps,
            chunk_steps=args.chunk_steps,
            num_seeds=args.seeds,
            seed=args.seed,
            eval_episodes=args.eval_episodes,
        )
        check_compatible(agent, train)
        if args.devices is not None and args.devices < 1:
            raise ValueError(f"--devices must be >= 1, got {args.devices}")
        devices = args.devices or jax.device_count()
        if devices > jax.device_count():
            raise ValueError(f"--devices {devices}: only {jax.device_count()} devices visible")
        learner = Learner(env, agent, train, num_shards=devices)
        if args.check_physics is not None:
            if env_name not in envs.SIMULATED:
                raise ValueError(f"--check-physics: {env_name!r} has no physics configs")
            envs.make_simulated(env_name, args.check_physics, args.models, **env_cfg)
    except (ValueError, TypeError) as e:
        raise SystemExit(f"error: {e}") from None
    run_cfg = {
        "env": env_name,
        "physics": args.physics,
        "preset": args.preset,
        "devices": learner.num_shards,
    }
    # Only where given, so that runs written before these were recorded still resume; as the
    # configs hold them (an integer given for a float field is a float there).
    # The plots and the report label a run by them (`experiments.plot.label_groups`).
    if agent_cfg:
        run_cfg["agent_overrides"] = {k: getattr(agent, k) for k in agent_cfg}
    if env_cfg:
        config = getattr(env, "config", None)
        run_cfg["env_overrides"] = {k: getattr(config, k, v) for k, v in env_cfg.items()}
    config_json = json.dumps(
        {**json.loads(to_json(agent, train)), "Run": run_cfg}, indent=2, sort_keys=True
    )
    return env, learner, config_json


class Logger:
    """metrics.jsonl and TensorBoard. A resumed run passes `resumed_at` (the checkpoint's env
    steps): TensorBoard then discards the events logged past it before the stop (they are
    trained again), as _truncate_log does for the JSONL rows."""

    def __init__(self, run_dir: str, tensorboard: bool, resumed_at: int | None = None):
        self.jsonl = open(os.path.join(run_dir, "metrics.jsonl"), "a")
        self.tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            purge = None if resumed_at is None else resumed_at + 1
            self.tb = SummaryWriter(os.path.join(run_dir, "tb"), purge_step=purge)

    def log(self, step: int, metrics: dict):
        self.jsonl.write(json.dumps({"env_steps": step, **metrics}) + "\n")
        self.jsonl.flush()
        if self.tb is not None:
            for k, v in metrics.items():
                if isinstance(v, float) and math.isfinite(v):
                    self.tb.add_scalar(k, v, step)

    def close(self):
        self.jsonl.close()
        if self.tb is not None:
            self.tb.close()


# The metrics that `experiments.plot` draws as mean ± std over seeds.
PER_SEED_CURVES = (
    "train/max_task_potential",
    "train/running_max_task_potential",
    "train/episode_return",
)


def seed_means(metrics) -> dict:
    """Chunk metrics [S, ...] -> per-metric mean over seeds (NaN-aware) and per-seed lists."""
    out = {}
    for k, v in metrics.items():
        v = np.asarray(v, np.float64)
        out[k] = float(np.nanmean(v)) if np.any(np.isfinite(v)) else float("nan")
        if k in PER_SEED_CURVES:
            out[k + "/per_seed"] = [float(x) for x in v]
    return out


def main(env_name: str, defaults: Args | None = None) -> str:
    import tyro
    from tqdm import tqdm

    args = tyro.cli(Args, default=defaults or Args())
    if args.device_loops:  # before anything starts XLA
        device_loops.enable()
    use_compile_cache(args.compile_cache)
    if args.coordinator:  # before anything touches a device
        # CPU processes talk through gloo (GPUs through NCCL): multi-process runs on a CPU
        # machine too, which is how the tests check this path.
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
        jax.distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    primary = jax.process_index() == 0  # writes the run folder's files; every process trains
    ckpt, saved = resume_point(args.resume) if args.resume else (None, None)
    args = with_saved_overrides(args, saved)
    _, learner, config_json = build(env_name, args)
    cfg = learner.train_cfg

    if args.resume:
        run_dir = args.resume
        diff = checkpoint.config_differences(saved, json.loads(config_json))
        if diff:
            raise SystemExit(
                f"error: {run_dir!r} was written by another config (differs in: {', '.join(diff)})"
            )
        for change in resume_changes(saved, json.loads(config_json)) if primary else ():
            print(f"resume changes {change}")
        config_json = _started_overrides(config_json, saved)
    else:
        stamp = time.strftime("%Y%m%d-%H%M%S", time.localtime(_agreed(int(time.time()))))
        run_dir = os.path.join(args.out, f"{env_name}__{args.agent}__{args.seed}__{stamp}")
        # Runs started in the same second (a sweep over --override) get folders of their own:
        # process 0 picks and makes it before the others learn its name.
        suffix = _make_free(run_dir) if primary else 0
        suffix = _agreed(suffix)
        run_dir += f"-{suffix}" if suffix else ""
        os.makedirs(run_dir, exist_ok=True)
    if primary:
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            f.write(config_json)
        print(f"run folder: {run_dir}")

    mesh = distributed.make_mesh(learner.num_shards) if learner.num_shards > 1 else None
    init = distributed.init_fn(learner, mesh)
    chunk_fn = distributed.chunk_fn(learner, mesh)  # state and metrics are [devices, seeds, ...]
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.num_seeds)
    t0 = time.time()
    ts = init(keys)
    start = 0
    if args.resume:
        ts, start = checkpoint.load(ckpt, ts, config_json)
        print(f"resumed from {ckpt} (chunk {start})")
    # Compile the chunk apart from training time (AOT lowering does not run it).
    compiled = chunk_fn.lower(ts, jnp.int32(0)).compile()
    compile_s = time.time() - t0
    print(f"compiled in {compile_s:.1f} s")

    steps_per_chunk = cfg.num_envs * cfg.chunk_steps
    train_s = 0.0
    if args.resume:  # before the logger appends: rows past the checkpoint are trained again
        train_s = _agreed(_truncate_log(run_dir, start * steps_per_chunk) if primary else 0.0)
    resumed_at = start * steps_per_chunk if args.resume else None
    logger = Logger(run_dir, args.tensorboard, resumed_at) if primary else None
    bar = tqdm(
        total=cfg.num_chunks,
        initial=start,
        unit="chunk",
        dynamic_ncols=True,
        mininterval=2.0,
        disable=not primary,
    )
    done_chunk = start
    saved_chunk = start if args.resume else None  # the newest complete checkpoint
    saving = False
    stop = StopRequest()
    headline = {"max_pot": "-", "ret": "-"}
    try:
        with stop:
            for c in range(start, cfg.num_chunks):
                t = time.time()
                new_ts, metrics = compiled(ts, jnp.int32(c * cfg.chunk_steps))
                metrics = jax.device_get(jax.tree.map(lambda x: x[0], metrics))  # every shard's
                if not np.all(metrics["health/finite"]):
                    raise FloatingPointError(_nan_report(metrics, c + 1))
                dt = time.time() - t
                train_s += dt
                m = seed_means(metrics)
                m["perf/env_steps_per_s"] = steps_per_chunk * cfg.num_seeds / dt
                # Gradient steps per option taken (none before an option's learning_starts),
                # over all seeds, per second.
                updates = np.sum(metrics["train/updates"]) / learner.num_options
                m["perf/grad_steps_per_s"] = float(updates) / dt
                m["perf/compile_s"] = compile_s
                m["perf/train_s"] = train_s  # training wall-clock so far, resumed runs included
                if logger is not None:
                    logger.log((c + 1) * steps_per_chunk, m)
                # The state and its chunk number change together, after the row is logged: an
                # interrupt before this line checkpoints the chunk before (its row, if logged, is
                # dropped on resume).
                ts, done_chunk = new_ts, c + 1
                # Episodes end every episode_length / chunk_steps chunks: the bar keeps the last
                # chunk's that had finished episodes ("-" until the first one), and shows the
                # running episodes' max potential so far (`pot_now`) at every chunk.
                for name, key in (
                    ("max_pot", "train/max_task_potential"),
                    ("ret", "train/episode_return"),
                ):
                    headline[name] = _finite(m[key], ".1f", headline[name])
                bar.set_postfix(
                    **headline,
                    pot_now=_finite(m["train/running_max_task_potential"], ".2f"),
                    sps=f"{m['perf/env_steps_per_s']:.0f}",
                )
                bar.update(1)
                # Every process stops at the same chunk: process 0's clock, anyone's Ctrl-C.
                out_of_time = bool(
                    _agreed(args.time_limit is not None and train_s >= args.time_limit)
                )
                interrupted = _any(stop.requested)
                last = done_chunk == cfg.num_chunks or out_of_time or interrupted
                if (done_chunk % args.checkpoint_every == 0 or last) and done_chunk != saved_chunk:
                    saving = True
                    save_state(run_dir, done_chunk, ts, config_json)
                    saving, saved_chunk = False, done_chunk
                if interrupted:
                    print(f"\ninterrupted: checkpointed chunk {done_chunk}")
                    raise SystemExit(130)
                if out_of_time:
                    print(f"\ntime limit of {args.time_limit:.0f} s reached at chunk {done_chunk}")
                    break
    except KeyboardInterrupt:  # a second Ctrl-C: stop now, with the last finished chunk's state
        if not saving and done_chunk != saved_chunk and jax.process_count() == 1:
            print(f"\ninterrupted: checkpointing chunk {done_chunk}")
            save_state(run_dir, done_chunk, ts, config_json)
        raise SystemExit(130) from None
    except FloatingPointError as e:
        # The state before the bad chunk passed the check: keep it, so that a rescue loses no
        # chunk (every process sees the same metrics, so all stop and save here together).
        if done_chunk != saved_chunk:
            save_state(run_dir, done_chunk, ts, config_json)
        raise SystemExit(
            f"error: {e} (the last good checkpoint, chunk {done_chunk}, is in "
            f"{run_dir}/checkpoints; the same config replays the same NaN from it)"
        ) from None
    finally:
        if logger is not None:
            logger.close()
    bar.close()
    print(
        f"trained {done_chunk * steps_per_chunk:,} env steps per seed in {train_s:.1f} s "
        f"(+ {compile_s:.1f} s compile)"
    )

    try:  # a Ctrl-C now (a time limit's SIGINT) costs the evaluation, not the run
        _evaluate_trained(env_name, args, learner, config_json, run_dir, ts, primary)
    except KeyboardInterrupt:
        if primary:
            models = f" --models {args.models}" if args.models else ""
            print(
                f"\ninterrupted after training; chunk {done_chunk} is checkpointed: "
                f"python -m experiments.evaluate {run_dir}{models} evaluates it"
            )
        raise SystemExit(130) from None
    return run_dir


def _evaluate_trained(env_name, args, learner, config_json, run_dir, ts, primary) -> None:
    """After training: the evaluation (and under `--check-physics` another), the figures and
    the video of the trained networks."""
    cfg = learner.train_cfg
    # Every process evaluates the same networks on its own first device (so that all finish
    # together: JAX's shutdown waits for every process); process 0 writes the files.
    params, target_critic = _host_networks(ts)
    key = jax.random.PRNGKey(cfg.seed + 1)
    # With --video it records seed 0's first episode: the video shows that one (no second run).
    summary, traj = evaluate_run(learner, params, target_critic, cfg.eval_episodes, key, args.video)
    if primary:
        save_evaluation(run_dir, summary, traj, learner.spec.names)
        print("evaluation:", json.dumps(brief_summary(summary)))
    if args.check_physics is not None and args.check_physics != args.physics:
        env_cfg = json.loads(config_json)["Run"].get("env_overrides", {})
        other_env = envs.make_simulated(env_name, args.check_physics, args.models, **env_cfg)
        other = Learner(other_env, learner.agent, cfg, num_shards=learner.num_shards)
        # The same networks in the other physics' env.
        checked, checked_traj = evaluate_run(other, params, target_critic, cfg.eval_episodes, key)
        checked["eval/physics"] = args.check_physics
        if primary:
            suffix = physics_suffix(args.check_physics)
            save_evaluation(run_dir, checked, checked_traj, learner.spec.names, suffix)
            print(
                f"evaluation under {args.check_physics!r} physics:",
                json.dumps(brief_summary(checked)),
            )
    if args.plot and primary:
        from experiments.plot import main as plot_main

        try:  # the run itself is saved: a failed plot says why and goes on
            plot_main([run_dir])
        except (Exception, SystemExit) as e:
            print(f"warning: no figures ({type(e).__name__}: {e}); python -m experiments.plot RUN")
    if args.video and primary:
        from experiments.evaluate import write_video

        try:  # the run itself is saved: a failed render says why and goes on
            path = write_video(run_dir, env_name, learner, traj)
            print(f"video: {path}")
        except Exception as e:
            print(f"warning: no video ({type(e).__name__}: {e}); set MUJOCO_GL=egl or osmesa")
    if args.plot or args.video:  # the others wait for process 0's figures, not in JAX's shutdown
        _agreed(0)


class StopRequest:
    """Ctrl-C during training: the first asks the run to stop after the chunk in flight (with a
    checkpoint; on several processes every one stops there); a second interrupts at once."""

    def __init__(self):
        self.requested = False

    def _handle(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\nCtrl-C: stopping after this chunk (again to stop now)", flush=True)

    def __enter__(self):
        try:
            self._previous = signal.signal(signal.SIGINT, self._handle)
        except ValueError:  # not the main thread: Ctrl-C interrupts as usual
            self._previous = None
        return self

    def __exit__(self, *exc):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False


def _nan_report(metrics: dict, chunk: int) -> str:
    """What went NaN in a chunk, in which seeds, and what to do about it.

    The simulation is blamed only where a step went from a finite state and action to a
    non-finite next state (`health/sim_diverged`), the task where a finite next state had
    non-finite stage values or rewards (`health/task_diverged`); NaN observations that NaN
    actions caused are the learner's."""
    diverged = np.asarray(metrics["health/sim_diverged"]).reshape(-1) > 0
    task = np.asarray(metrics["health/task_diverged"]).reshape(-1) > 0
    bad = ~np.asarray(metrics["health/finite"]).reshape(-1)
    if task.any() and not diverged.any():
        return (
            f"the task's stage values or rewards went NaN/inf at finite states in chunk {chunk} "
            f"(seeds {np.flatnonzero(task).tolist()}): a fault of the task's potentials or gates "
            "(Def. 5-7) or of their env config, not of the learner; resuming replays it, so it "
            "needs a new run or a fix of the task"
        )
    if diverged.any():
        return (
            f"the simulation diverged in chunk {chunk} (seeds {np.flatnonzero(diverged).tolist()}"
            "): a finite state and action gave a NaN/inf next state, a fault of the env or its "
            "physics config, not of the learner; resuming replays it, so it needs a new run or "
            "a fix of the env"
        )
    return (
        f"NaN/inf in the parameters in chunk {chunk} (seeds {np.flatnonzero(bad).tolist()}): "
        "--resume the last good checkpoint with smaller learning rates or --override "
        "max_grad_norm=..."
    )


def _any(flag: bool) -> bool:
    """Whether `flag` is set on any process."""
    if jax.process_count() == 1:
        return flag
    from jax.experimental import multihost_utils

    return bool(np.any(multihost_utils.process_allgather(np.asarray(flag))))


def _make_free(run_dir: str) -> int:
    """Make `run_dir`, or where it exists `run_dir-n` for the first n free; return n (0 for
    `run_dir` itself). Making is the test, so two runs started at once never share one."""
    n = 0
    while True:
        try:
            os.makedirs(run_dir + (f"-{n}" if n else ""))
            return n
        except FileExistsError:
            n += 1


def _agreed(value):
    """Process 0's `value` on every process (the run folder's time stamp, the time-limit
    decision, the logged training time); the value itself on one process."""
    if jax.process_count() == 1:
        return value
    from jax.experimental import multihost_utils

    return multihost_utils.broadcast_one_to_all(np.asarray(value)).item()


def save_state(run_dir: str, chunk: int, ts, config_json: str) -> None:
    """A checkpoint of the whole state, and the networks alone beside it (RUN/networks: they
    come back with a run's record where the checkpoints stay behind; checkpoint.save_networks)."""
    checkpoint.save(run_dir, chunk, ts, config_json)
    networks = jax.device_get(_host_networks(ts))  # every process takes part in the gather
    if jax.process_index() == 0:
        checkpoint.save_networks(run_dir, chunk, networks, config_json)


def _host_networks(ts):
    """The run's networks [devices, seeds, ...] as arrays this process holds: on several
    processes they span non-local devices, so they are gathered (they are the same on every
    device, and small)."""
    nets = (ts.params, ts.target_critic)
    if jax.process_count() == 1:
        return nets
    from jax.experimental import multihost_utils

    return jax.tree.map(np.asarray, multihost_utils.process_allgather(nets, tiled=True))


def _truncate_log(run_dir: str, env_steps: int) -> float:
    """Drop the metrics rows past `env_steps` (chunks logged after the checkpoint a run resumes
    from, e.g. before a crash: they are trained again) and return the training wall-clock of the
    last row kept (0 if none)."""
    path = os.path.join(run_dir, "metrics.jsonl")
    if not os.path.exists(path):
        return 0.0
    with open(path) as f:
        lines = [line for line in f.read().splitlines() if line.strip()]
    rows = []
    for line in lines:
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:  # a row cut short by a crash
            pass
    kept = [r for r in rows if r["env_steps"] <= env_steps]
    if len(kept) < len(lines):
        with open(path, "w") as f:
            f.writelines(json.dumps(r) + "\n" for r in kept)
        print(f"dropped {len(lines) - len(kept)} logged rows past the checkpoint (or cut short)")
    return float(kept[-1].get("perf/train_s", 0.0)) if kept else 0.0


def save_evaluation(
    run_dir: str, summary: dict, traj: dict, option_names, suffix: str = ""
) -> None:
    """eval<suffix>.json (the summary) and eval<suffix>.npz (the trajectories [S, T, E, ...] for
    the figures); the suffix names another physics config than the run's (`_fidelity`), and
    an analysis of the terminations (`_greedy-terminations`, experiments.evaluate)."""
    with open(os.path.join(run_dir, f"eval{suffix}.json"), "w") as f:
        json.dump(summary, f, indent=2)
    np.savez_compressed(
        os.path.join(run_dir, f"eval{suffix}.npz"),
        option=traj["option"],
        task_potential=traj["task_potential"],
        stage_values=traj["stage_values"],
        reward=traj["reward"],
        beta=traj["beta"],
        option_values=traj["option_values"],
        switch_gain=traj["switch_gain"],
        option_names=np.array(option_names),
    )


def brief_summary(summary: dict) -> dict:
    """The evaluation summary's headline figures, for the console (eval.json has them all)."""
    tables = ("eval/switching", "eval/undone", "eval/ledger")
    return {k: v for k, v in summary.items() if "per_seed" not in k and k not in tables}


def evaluate_run(
    learner: Learner,
    params,
    target_critic,
    num_episodes: int,
    key,
    record: bool = False,
    terminations: str = "sampled",
):
    """(summary, trajectories) of a deterministic evaluation of every seed: max potential,
    return, option use, why the options hand over where they do (`eval/switching`) and where
    Def. 7 pays the progress (`eval/ledger`). The networks are a run's [devices, seeds, ...]
    (the same on every device). With `record`, the trajectories hold seed 0's first episode's
    env data too (`data`, for `write_video`). `terminations`: "sampled" as in training, or an
    analysis of them (`seqsoac_jax.evaluation.EVAL_TERMINATIONS`, `Learner.evaluate`).

    The episode is recorded either way, and dropped without `record`: the program that records
    it rounds differently from one that does not, and on the door's contacts a difference of
    6e-6 in Φ after one step grew into other option choices in most episodes (experiments/
    RESULTS.md, "Where Def. 7 pays the progress"), so the figures of an evaluation do not
    depend on whether it writes a video."""
    params, target_critic = jax.tree.map(lambda x: x[0], (params, target_critic))
    ev = jax.jit(
        lambda p, t, k: learner.evaluate_seeds(
            p, t, k, num_episodes, record=True, terminations=terminations
        )
    )
    traj = jax.device_get(ev(params, target_critic, key))
    if not record:
        del traj["data"]
    per_seed_use = [
        option_use(
            learner.env.task,
            traj["option"][i],
            traj["stage_values"][i],
            traj["task_potential"][i],
        )
        for i in range(traj["option"].shape[0])
    ]

    def partition(key: str) -> float | None:  # SAC: one option for the whole task, no partition
        if learner.spec.execution == "sac":
            return None
        return float(np.mean([u[key].mean() for u in per_seed_use]))

    gains = switch_gains(
        learner.spec.execution,
        traj["option"],
        traj["option_values"],
        learner.agent.option_temperature,
    )
    traj["switch_gain"] = gains.astype(np.float32)
    switch, lost, ledger = {}, {}, {}  # SAC: one option, nothing hands over
    if learner.spec.execution != "sac":
        ledger = reward_ledger(
            learner.env.task,
            learner.spec.names,
            traj["option"],
            traj["stage_values"],
            traj["next_stage_values"],
        )
        ledger["trained_reward"] = learner.agent.option_reward  # the return is Def. 7's if def7
        lost = undone(
            learner.env.task,
            learner.spec.names,
            traj["option"],
            traj["stage_values"],
            traj["next_stage_values"],
        )
        switch = switching(
            learner.env.task,
            learner.spec.names,
            np.asarray(learner.kappa),
            traj["option"],
            traj["option_values"],
            gains,
            traj["beta"],
            traj["next_stage_values"],
        )
    max_pot = traj["max_potential"].mean(1)
    # The share of evaluation steps at the physics' contact cap (envs.base.at_cap_metric), for
    # envs that have one: where the capped physics may differ from the uncapped model's.
    at_cap = {}
    if "contacts_at_cap" in traj:
        at_cap = {"eval/contacts_at_cap": float(np.mean(traj["contacts_at_cap"]))}
    return {
        "eval/max_task_potential": float(max_pot.mean()),
        "eval/max_task_potential_std": float(max_pot.std()),
        "eval/max_task_potential/per_seed": [float(x) for x in max_pot],
        "eval/episode_return": float(traj["return"].mean()),
        "eval/partition_score": partition("partitioned"),
        "eval/partition_score_whole_episode": partition("partitioned_whole"),
        "eval/partition_version": PARTITION_VERSION,
        "eval/terminations": terminations,
        "eval/on_task_share": float(np.mean([u["on_task"].mean() for u in per_seed_use])),
        "eval/on_task_share/per_seed": [float(u["on_task"].mean()) for u in per_seed_use],
        "eval/switching": switch,
        "eval/undone": lost,
        "eval/ledger": ledger,
        **at_cap,
    }, traj
