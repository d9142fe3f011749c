"""The experiment commands end to end on the toy task: train, resume, evaluate with video, plot."""

import glob
import json
import os
import shutil
import sys

import pytest

from experiments import evaluate, plot, report
from experiments.common import Args, build, main
from seqsoac_jax import checkpoint
from seqsoac_jax.train import Learner


def run_main(argv, monkeypatch, defaults=None):
    monkeypatch.setattr(sys, "argv", ["experiments.switches", *argv])
    return main("switches", defaults or Args())


def test_train_resume_evaluate_plot(tmp_path, monkeypatch, capsys):
    common = [
        "--num-envs",
        "4",
        "--chunk-steps",
        "20",
        "--out",
        str(tmp_path),
        "--seeds",
        "2",
        "--checkpoint-every",
        "1",
        "--eval-episodes",
        "2",
        "--override",
        "batch_size=8",
        "buffer_size=256",
        "learning_starts=8",
        "actor_hidden=(16,)",
        "critic_hidden=(16,)",
        "termination_hidden=(8,)",
    ]
    run = run_main([*common, "--total-steps", "160"], monkeypatch)
    files = set(os.listdir(run))
    assert {"config.json", "metrics.jsonl", "eval.json", "eval.npz", "checkpoints", "tb"} <= files
    figures = set(os.listdir(os.path.join(run, "figures")))  # the training command plots its run
    assert {
        "max_task_potential.png",
        "episode_return.csv",
        "option_use_options-chain.png",
    } <= figures
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert len(rows) == 2 and rows[-1]["env_steps"] == 160
    assert len(rows[-1]["train/max_task_potential/per_seed"]) == 2
    running = rows[-1]["train/running_max_task_potential/per_seed"]
    assert len(running) == 2 and all(0.0 <= x <= 3.0 for x in running)

    # Resume with another agent config: refused, naming the field ...
    with pytest.raises(SystemExit, match=r"AgentConfig\.gamma"):
        run_main(
            [*common, "--total-steps", "160", "--resume", run, "--override", "gamma=0.9"],
            monkeypatch,
        )
    # ... with a longer horizon and smaller rates (e.g. after a NaN), giving only what changes
    # (the run's own overrides come from its folder): goes on from the last checkpoint.
    resumed = [*common[: common.index("--override")], "--override", "critic_lr=3e-4"]
    resumed += ["max_grad_norm=10.0", "--total-steps", "320"]
    capsys.readouterr()
    assert run_main([*resumed, "--resume", run], monkeypatch) == run
    assert "resume changes AgentConfig.critic_lr 0.001 -> 0.0003" in capsys.readouterr().out
    config = json.load(open(os.path.join(run, "config.json")))
    assert config["AgentConfig"]["critic_lr"] == 3e-4
    # The record of the overrides names the experiment as started (the plots' labels).
    assert "critic_lr" not in config["Run"]["agent_overrides"]
    assert config["Run"]["agent_overrides"]["batch_size"] == 8
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["env_steps"] for r in rows] == [80, 160, 240, 320]
    kept = sorted(os.listdir(os.path.join(run, "checkpoints")))
    assert kept == ["ckpt_00000003", "ckpt_00000004"]  # the newest checkpoint.KEEP

    # The evaluation's program is the video's with or without --video (on the door's contacts
    # a program that rounds otherwise gives other figures): the same figures either way.
    recorded = []
    evaluate_seeds = Learner.evaluate_seeds

    def spy(self, *args, record=False, **kwargs):
        recorded.append(record)
        return evaluate_seeds(self, *args, record=record, **kwargs)

    monkeypatch.setattr(Learner, "evaluate_seeds", spy)
    plain = evaluate.main([run, "--episodes", "2"])
    summary = evaluate.main([run, "--video", "--episodes", "2"])
    assert recorded == [True, True] and plain == summary
    assert 0.0 <= summary["eval/partition_score"] <= 1.0
    assert summary["eval/partition_version"] == 2  # the definition it was scored by
    assert any(f.startswith("eval_episode.") for f in os.listdir(run))
    switching = summary["eval/switching"]  # per option in use: its steps by progress at s'
    used = {name for name, rows in switching.items() if rows}
    assert used and set(switching) == set(
        json.load(open(os.path.join(run, "eval.json")))["eval/switching"]
    )
    lost = summary["eval/undone"]  # per option: its steps from states with a gate open
    assert set(lost) == set(switching)
    assert all(set(r) == {"left", "undone"} for rows in lost.values() for r in rows.values())
    for name in used:
        assert abs(sum(r["share"] for r in switching[name].values()) - 1.0) < 1e-6
        assert all(0.0 <= r["beta"] <= 1.0 for r in switching[name].values())
    # Def. 7's ledger accounts for the measured return: the potential's change less the gains
    # made under another option than their own.
    ledger = summary["eval/ledger"]
    assert set(ledger["subtasks"]) == set(switching) and ledger["trained_reward"] == "def7"
    return_def7 = ledger["potential_change"] - ledger["unpaid"]
    assert abs(summary["eval/episode_return"] - return_def7) < 1e-3

    # The run's record without its checkpoints (as it comes back from a GPU host) evaluates the
    # same networks from RUN/networks; with neither, a clear error.
    bare = tmp_path / "bare"
    shutil.copytree(run, bare, ignore=shutil.ignore_patterns("checkpoints"))
    again = evaluate.main([str(bare), "--video", "--episodes", "2"])
    assert again["checkpoint_chunk"] == summary["checkpoint_chunk"] == 4
    for k in ("eval/max_task_potential", "eval/episode_return", "eval/partition_score"):
        assert again[k] == summary[k], k
    shutil.rmtree(bare / checkpoint.NETWORKS)
    with pytest.raises(SystemExit, match="no checkpoint and no saved networks"):
        evaluate.main([str(bare)])
    # Terminations at β > 0.5 (an analysis) go to files of their own; eval.json stays sampled.
    greedy = evaluate.main([run, "--episodes", "2", "--terminations", "greedy"])
    assert (greedy["eval/terminations"], summary["eval/terminations"]) == ("greedy", "sampled")
    assert json.load(open(os.path.join(run, "eval.json")))["eval/terminations"] == "sampled"
    assert os.path.exists(os.path.join(run, "eval_greedy-terminations.json"))

    out = plot.main([run, "--out", str(tmp_path / "figs")])
    figs = set(os.listdir(out))
    assert {
        "max_task_potential.png",
        "max_task_potential.csv",
        "running_max_task_potential.png",
        "episode_return.png",
        "option_use_options-chain.png",
    } <= figs
    with open(os.path.join(out, "option_use_options-chain.csv")) as f:
        assert next(f).strip().endswith("task_potential,beta,switch_gain")

    text = report.main([run, "--out", str(tmp_path / "RESULTS.md")])
    assert "| switches | options-chain | 2 | 320 |" in text
    with pytest.raises(SystemExit, match="'switches' has no physics configs"):
        evaluate.main([run, "--physics", "fidelity"])
    with pytest.raises(SystemExit, match="--episodes must be >= 1, got 0"):
        evaluate.main([run, "--episodes", "0"])
    assert all("perf/train_s" in r for r in rows)
    assert rows[2]["perf/train_s"] > rows[1]["perf/train_s"]  # resumed runs keep counting

    # A later plain resume keeps the rescue's rates (the latest checkpoint's), not the preset's.
    plain = [*common[: common.index("--override")], "--total-steps", "400", "--resume", run]
    assert run_main(plain, monkeypatch) == run
    out = capsys.readouterr().out
    assert "resume changes AgentConfig" not in out and "total_steps 320 -> 400" in out
    meta = json.load(open(os.path.join(checkpoint.latest(run), checkpoint.META)))
    assert meta["config"]["AgentConfig"]["critic_lr"] == 3e-4
    assert meta["config"]["AgentConfig"]["max_grad_norm"] == 10.0
    assert meta["config"]["TrainConfig"]["total_steps"] == 400


def test_override_values_parse_as_python_literals_and_float_words():
    """What `--override` items become; `inf` (which `repr` writes and a resume reads back from a
    run's recorded overrides) is a float, not the string 'inf'."""
    from experiments.common import parse_overrides

    items = ["max_grad_norm=inf", "lr=-Infinity", "alpha=[0.1, 0]", "name=relu", "n=3"]
    got = parse_overrides(items)
    assert got["max_grad_norm"] == float("inf") and got["lr"] == -float("inf")
    assert got["alpha"] == (0.1, 0) and got["name"] == "relu" and got["n"] == 3


def test_last_holds_terminations_are_refused_for_a_run_without_a_chain(tmp_path):
    """`--terminations last-holds` keeps the chain's last option: a run of option-critic or SAC
    is one clear error, before any checkpoint is read."""
    import dataclasses

    from seqsoac_jax.config import AgentConfig, TrainConfig

    for execution in ("option-critic", "sac"):
        folder = tmp_path / execution
        folder.mkdir()
        config = {
            "AgentConfig": dataclasses.asdict(AgentConfig(execution=execution)),
            "TrainConfig": dataclasses.asdict(TrainConfig()),
            "Run": {"env": "switches", "physics": None},
        }
        (folder / "config.json").write_text(json.dumps(config))
        with pytest.raises(SystemExit, match=f"options chain's .* is a run of {execution}"):
            evaluate.main([str(folder), "--terminations", "last-holds", "--compile-cache", "none"])


def test_time_limit_stops_with_a_checkpoint(tmp_path, monkeypatch):
    """--time-limit ends training after the chunk that crosses it, checkpointed and evaluated."""
    argv = ["--num-envs", "4", "--chunk-steps", "10", "--total-steps", "400"]
    argv += ["--out", str(tmp_path), "--eval-episodes", "1", "--time-limit", "1e-9"]
    argv += ["--override", "batch_size=8", "buffer_size=256", "learning_starts=8"]
    run = run_main(argv, monkeypatch)
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["env_steps"] for r in rows] == [40]
    assert os.listdir(os.path.join(run, "checkpoints")) and os.path.exists(f"{run}/eval.json")
    with pytest.raises(SystemExit, match="--time-limit must be positive"):
        run_main([*argv, "--time-limit", "0"], monkeypatch)
    with pytest.raises(SystemExit, match="--devices must be >= 1, got 0"):
        run_main([*argv, "--devices", "0"], monkeypatch)


def test_runs_started_in_the_same_second_get_folders_of_their_own(tmp_path):
    from experiments.common import _make_free

    run = str(tmp_path / "switches__sac__0__20261218-120000")
    assert [_make_free(run) for _ in range(3)] == [0, 1, 2]
    assert sorted(os.listdir(tmp_path)) == [os.path.basename(run) + s for s in ("", "-1", "-2")]


def test_env_overrides_reach_training_evaluation_and_resume(tmp_path, monkeypatch):
    """--env-override replaces env config fields: the run's config records them, its evaluation
    rebuilds the same env (episodes of the overridden length), a resume takes them from the run
    folder, and a resume with other values is refused."""
    import numpy as np

    argv = ["--num-envs", "4", "--chunk-steps", "10", "--total-steps", "40", "--no-tensorboard"]
    argv += ["--out", str(tmp_path), "--eval-episodes", "1", "--no-plot"]
    argv += ["--override", "batch_size=8", "buffer_size=256", "learning_starts=8"]
    overrides = ["--env-override", "episode_length=30", "speed=1"]
    run = run_main([*argv, *overrides], monkeypatch)
    run_cfg = json.load(open(os.path.join(run, "config.json")))["Run"]
    assert run_cfg["env_overrides"] == {"episode_length": 30, "speed": 1.0}  # as the env has them
    assert isinstance(run_cfg["env_overrides"]["speed"], float)
    assert run_cfg["agent_overrides"] == {"batch_size": 8, "buffer_size": 256, "learning_starts": 8}
    assert np.load(os.path.join(run, "eval.npz"))["option"].shape[1] == 30  # [S, T, E]
    evaluate.main([run, "--episodes", "1"])
    assert np.load(os.path.join(run, "eval.npz"))["option"].shape[1] == 30
    with pytest.raises(SystemExit, match=r"Run\.env_overrides"):
        run_main([*argv, "--resume", run, "--env-override", "episode_length=40"], monkeypatch)
    # --total-steps 80 (one more chunk), without the overrides: taken from the run folder
    longer = [a if a != "40" else "80" for a in argv[: argv.index("--override")]]
    assert run_main([*longer, "--resume", run], monkeypatch) == run
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["env_steps"] for r in rows] == [40, 80]
    # A run folder from before the agent overrides were recorded resumes with them given.
    for path in [os.path.join(run, "config.json"), *glob.glob(f"{run}/checkpoints/*/meta.json")]:
        with open(path) as f:
            saved = json.load(f)
        (saved["config"] if "config" in saved else saved)["Run"].pop("agent_overrides")
        with open(path, "w") as f:
            json.dump(saved, f)
    again = [a if a != "40" else "120" for a in argv]  # --total-steps 120, overrides given
    assert run_main([*again, "--resume", run], monkeypatch) == run
    assert "agent_overrides" not in json.load(open(os.path.join(run, "config.json")))["Run"]
    # Alone, a run's overrides are the figures' setting, not a label of its own (label_groups).
    out = plot.main([run, "--out", str(tmp_path / "figs")])
    assert "option_use_options-chain.png" in os.listdir(out)
    with open(os.path.join(out, "max_task_potential.csv")) as f:
        assert next(f) and next(f).startswith("options-chain,")


def _interrupt_argv(tmp_path) -> list[str]:
    argv = [
        "--num-envs",
        "4",
        "--chunk-steps",
        "10",
        "--total-steps",
        "160",
        "--out",
        str(tmp_path),
    ]
    argv += ["--eval-episodes", "1", "--checkpoint-every", "10", "--no-tensorboard"]
    return [*argv, "--override", "batch_size=8", "buffer_size=256", "learning_starts=8"]


def _run_interrupted_in_chunk_3(argv, interrupt, monkeypatch) -> int:
    """Train with `interrupt()` called while chunk 3 runs (at its metrics fetch); the exit code."""
    import jax

    real, calls = jax.device_get, []

    def device_get(x):
        calls.append(1)
        if len(calls) == 3:
            interrupt()
        return real(x)

    monkeypatch.setattr(jax, "device_get", device_get)
    with pytest.raises(SystemExit) as stop:
        run_main(argv, monkeypatch)
    monkeypatch.setattr(jax, "device_get", real)
    return stop.value.code


def test_ctrl_c_and_a_crash_leave_a_run_that_resumes_cleanly(tmp_path, monkeypatch):
    """Ctrl-C while chunk 3 runs checkpoints the state after chunk 2 under chunk 2 (not the
    state being computed); rows logged past the checkpoint (a crash) are dropped on resume."""
    import glob

    import jax
    import numpy as np

    from seqsoac_jax import checkpoint

    argv = _interrupt_argv(tmp_path)

    def second_ctrl_c():
        raise KeyboardInterrupt

    assert _run_interrupted_in_chunk_3(argv, second_ctrl_c, monkeypatch) == 130
    (run,) = glob.glob(str(tmp_path / "switches__*"))
    path = checkpoint.latest(run)
    assert path.endswith("ckpt_00000002")
    saved = json.load(open(os.path.join(path, checkpoint.META)))
    assert saved["chunk"] == 2
    import tyro

    from experiments.common import build
    from seqsoac_jax import distributed

    _, learner, config_json = build("switches", tyro.cli(Args, args=argv))
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    like = jax.eval_shape(lambda k: distributed.init(learner, k), keys)
    ts, _ = checkpoint.load(path, like, config_json)
    assert np.all(np.asarray(ts.env_steps) == 2 * 10)  # the state after chunk 2, not 3
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["env_steps"] for r in rows] == [40, 80]

    with open(os.path.join(run, "metrics.jsonl"), "a") as f:  # chunk 3 logged, then a crash
        f.write(json.dumps({**rows[-1], "env_steps": 120, "perf/train_s": 1e6}) + "\n")
    from tensorboardX import SummaryWriter

    with SummaryWriter(os.path.join(run, "tb")) as tb:  # ... to TensorBoard as well
        tb.add_scalar("perf/train_s", 1e6, 120)
    resumed = [a for a in argv if a != "--no-tensorboard"]
    assert run_main([*resumed, "--resume", run], monkeypatch) == run
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["env_steps"] for r in rows] == [40, 80, 120, 160]
    assert rows[2]["perf/train_s"] < 1e5  # counted on from chunk 2's, not the dropped row's
    shown = _tensorboard_scalars(os.path.join(run, "tb"), "perf/train_s")
    assert [step for step, _ in shown] == [120, 160] and shown[0][1] < 1e5


def _tensorboard_scalars(logdir: str, tag: str) -> list[tuple[int, float]]:
    """(step, value) of `tag` as TensorBoard shows it: its event files read in write order, and
    a session start at step P hides the events before it at steps >= P (a purge)."""
    import glob
    import struct

    from tensorboardX.proto.event_pb2 import Event, SessionLog

    events = []
    for path in glob.glob(os.path.join(logdir, "events.out.tfevents.*")):
        data = open(path, "rb").read()
        at = 0
        while at < len(data):  # TFRecord: length, its CRC, the record, the record's CRC
            (n,) = struct.unpack("<Q", data[at : at + 8])
            events.append(Event.FromString(data[at + 12 : at + 12 + n]))
            at += 12 + n + 4
    shown = []
    for e in sorted(events, key=lambda e: e.wall_time):
        if e.HasField("session_log") and e.session_log.status == SessionLog.START:
            shown = [(s, v) for s, v in shown if s < e.step]
        for v in e.summary.value:
            if v.tag == tag:
                shown.append((e.step, v.simple_value))
    return shown


def test_first_ctrl_c_stops_after_the_chunk_in_flight_with_its_checkpoint(tmp_path, monkeypatch):
    import glob
    import signal

    from seqsoac_jax import checkpoint

    argv = _interrupt_argv(tmp_path)

    def first_ctrl_c():
        os.kill(os.getpid(), signal.SIGINT)  # the handler only asks to stop

    before = signal.getsignal(signal.SIGINT)  # SIG_IGN under nohup, else Python's default
    assert _run_interrupted_in_chunk_3(argv, first_ctrl_c, monkeypatch) == 130
    assert signal.getsignal(signal.SIGINT) is before  # the run's handler is gone again
    (run,) = glob.glob(str(tmp_path / "switches__*"))
    assert checkpoint.latest(run).endswith("ckpt_00000003")  # chunk 3 finished and saved
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["env_steps"] for r in rows] == [40, 80, 120]


def test_ctrl_c_in_the_final_evaluation_exits_130_with_the_run_checkpointed(
    tmp_path, monkeypatch, capsys
):
    """A Ctrl-C (a time limit's SIGINT) that lands in the evaluation after training ends the
    command as a checkpointed stop, with the command that evaluates the run, not a traceback."""
    import glob

    from experiments import common
    from seqsoac_jax import checkpoint

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(common, "evaluate_run", interrupted)
    try:  # (a KeyboardInterrupt that got through would stop the whole pytest session)
        with pytest.raises(SystemExit) as stop:
            run_main(_interrupt_argv(tmp_path), monkeypatch)
    except KeyboardInterrupt:
        pytest.fail("the Ctrl-C in the evaluation got through")
    assert stop.value.code == 130
    (run,) = glob.glob(str(tmp_path / "switches__*"))
    assert checkpoint.latest(run).endswith("ckpt_00000004")  # the last chunk: 160 env steps
    out = capsys.readouterr().out
    assert f"chunk 4 is checkpointed: python -m experiments.evaluate {run} evaluates it" in out


def test_reproduce_passes_the_chains_own_settings_to_the_chain_alone():
    """An ablation of κ (`--override kappa=0.1`) trains the baselines beside it: they refuse a
    κ (option-critic omits it, sac has no terminations), so their runs go without it."""
    from experiments.reproduce import _for_agent

    extra = ["--models", "m", "--override", "kappa=0.1", "batch_size=8", "--video"]
    assert _for_agent(extra, "options-chain") == extra
    for agent in ("option-critic", "sac"):
        assert _for_agent(extra, agent) == [
            "--models",
            "m",
            "--override",
            "batch_size=8",
            "--video",
        ]
    with pytest.raises(SystemExit, match="option-critic has no termination entropy"):
        build("switches", Args(agent="option-critic", override=("kappa=0.1",)))
    # An ablation of Def. 7 trains both options agents, and SAC (which refuses it) beside them.
    extra = ["--override", "option_reward='potential'"]
    assert _for_agent(extra, "option-critic") == extra and _for_agent(extra, "sac") == extra[:1]
    with pytest.raises(SystemExit, match="SAC's reward is the potential's change"):
        build("switches", Args(agent="sac", override=("option_reward='own'",)))
    with pytest.raises(SystemExit, match="unknown option_reward 'total'"):
        build("switches", Args(override=("option_reward='total'",)))


def test_reproduce_trains_the_agents_side_by_side_and_reports(tmp_path):
    """experiments.reproduce: one process per agent, then the figures and the results table."""
    from experiments import reproduce

    out = tmp_path / "repro"
    argv = ["--env", "switches", "--agents", "options-chain", "sac", "--seeds", "1"]
    argv += ["--num-envs", "4", "--total-steps", "80", "--out", str(out)]  # preset: fast
    argv += ["--chunk-steps", "20", "--eval-episodes", "1", "--override", "batch_size=8"]
    argv += ["buffer_size=256", "learning_starts=8", "--video"]  # the rest: to the runs
    stale = out / "switches__option-critic__0__20200101-000000"  # an older invocation's run
    stale.mkdir(parents=True)
    (stale / "eval.json").write_text("{}")
    assert reproduce.main(argv) == 0
    assert {"max_task_potential.png", "episode_return.png"} <= set(os.listdir(out / "figures"))
    text = (out / "RESULTS.md").read_text()
    assert "| switches | options-chain | 1 | 80 |" in text and "| switches | sac | 1 | 80 |" in text
    assert "option-critic" not in text.split("| claim")[0]  # the stale run is not reported
    (sac_run,) = out.glob("switches__sac__0__2*")
    sac_eval = json.loads((sac_run / "eval.json").read_text())
    assert sac_eval["eval/switching"] == sac_eval["eval/ledger"] == {}  # no hand-over
    videos = [f for r in out.glob("switches__*__0__2*") for f in os.listdir(r) if "episode" in f]
    assert len(videos) == 2 and all(f.startswith("eval_episode.") for f in videos)


def test_bring_ball_trains_and_checks_the_fidelity_physics(tmp_path, monkeypatch):
    """The learner on the MuJoCo task end to end: a tiny bring_ball run under `fast` with
    --check-physics fidelity evaluates the final networks under both configs (their env states'
    contact arrays differ in shape); `experiments.evaluate --physics fidelity` restores the
    checkpoint into the trained config's state and gives the same numbers with the same key."""
    import numpy as np

    argv = ["--num-envs", "2", "--chunk-steps", "2", "--total-steps", "4", "--out", str(tmp_path)]
    argv += ["--eval-episodes", "1", "--check-physics", "fidelity", "--no-tensorboard"]
    argv += ["--override", "buffer_size=64", "batch_size=2", "learning_starts=2"]
    argv += ["actor_hidden=(16,)", "critic_hidden=(16,)", "termination_hidden=(8,)"]
    monkeypatch.setattr(sys, "argv", ["experiments.bring_ball", *argv])
    with pytest.raises(SystemExit, match="unknown physics 'nonsense'"):
        monkeypatch.setattr(sys, "argv", ["x", *argv, "--check-physics", "nonsense"])
        main("bring_ball", Args())
    monkeypatch.setattr(sys, "argv", ["experiments.bring_ball", *argv])
    run = main("bring_ball", Args())
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl")) if x.strip()]
    # The env's contact cap reaches the log: the share of env steps at `fast`'s 8 contacts.
    assert rows and all(0.0 <= r["physics/contacts_at_cap"] <= 1.0 for r in rows), rows[-1]
    own = json.load(open(os.path.join(run, "eval.json")))
    fidelity = json.load(open(os.path.join(run, "eval_fidelity.json")))
    assert fidelity["eval/physics"] == "fidelity" and np.isfinite(fidelity["eval/episode_return"])
    assert all(0.0 <= e["eval/contacts_at_cap"] <= 1.0 for e in (own, fidelity))  # both capped
    traj = {
        n: np.load(os.path.join(run, f"{n}.npz"))["task_potential"]
        for n in ("eval", "eval_fidelity")
    }
    assert traj["eval"].shape == traj["eval_fidelity"].shape
    assert not np.allclose(traj["eval"], traj["eval_fidelity"])  # the physics did change

    with pytest.raises(SystemExit, match="unknown physics 'nonsense'"):
        evaluate.main([run, "--physics", "nonsense"])
    again = evaluate.main([run, "--physics", "fidelity", "--seed", "1"])  # main's key: seed + 1
    assert again["eval/max_task_potential"] == pytest.approx(fidelity["eval/max_task_potential"])
    assert again["eval/episode_return"] == pytest.approx(fidelity["eval/episode_return"])
    assert own["eval/episode_return"] != fidelity["eval/episode_return"]


def test_a_nan_stop_checkpoints_the_last_good_chunk(tmp_path, monkeypatch):
    """A chunk that fails the health check stops the run with the state before it saved, even
    between periodic checkpoints: a rescue goes on from there."""
    from seqsoac_jax.train import Learner

    checked = Learner._chunk_metrics

    def failing_third_chunk(self, ts, sums):
        ts, metrics = checked(self, ts, sums)
        return ts, {**metrics, "health/finite": metrics["health/finite"] & (ts.env_steps < 50)}

    monkeypatch.setattr(Learner, "_chunk_metrics", failing_third_chunk)
    argv = ["--num-envs", "2", "--chunk-steps", "20", "--total-steps", "200", "--out",
            str(tmp_path), "--checkpoint-every", "5", "--no-plot", "--no-tensorboard",
            "--override", "batch_size=8", "buffer_size=64", "learning_starts=8"]  # fmt: skip
    with pytest.raises(SystemExit, match=r"parameters in chunk 3 .*checkpoint, chunk 2, is in"):
        run_main(argv, monkeypatch)
    (run,) = glob.glob(str(tmp_path / "switches__*"))
    assert checkpoint.latest(run).endswith("ckpt_00000002")


def test_a_nan_report_tells_a_diverged_simulation_from_a_diverged_learner():
    from experiments.common import _nan_report

    sim = {"health/sim_diverged": [[0, 2]], "health/finite": [[True, False]]}
    sim["health/task_diverged"] = [[0, 0]]
    msg = _nan_report(sim, 7)
    assert "simulation diverged in chunk 7 (seeds [1])" in msg and "new run" in msg
    learner = {"health/sim_diverged": [[0, 0]], "health/finite": [[False, True]]}
    learner["health/task_diverged"] = [[0, 0]]
    msg = _nan_report(learner, 3)
    assert "parameters in chunk 3 (seeds [0])" in msg and "learning rates" in msg
    task = {**learner, "health/task_diverged": [[0, 5]]}
    msg = _nan_report(task, 4)
    assert "task's stage values or rewards went NaN/inf" in msg and "(seeds [1])" in msg


def test_compile_cache_folder_default_env_and_none(tmp_path, monkeypatch):
    """--compile-cache: "default" follows $SEQSOAC_JAX_CACHE, a folder is used as given, "none"
    leaves JAX's setting alone."""
    import jax

    from experiments.common import use_compile_cache

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv("SEQSOAC_JAX_CACHE", str(tmp_path / "env"))
        assert use_compile_cache("default") == str(tmp_path / "env")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "env")
        assert use_compile_cache(str(tmp_path / "given")) == str(tmp_path / "given")
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "given")
        assert use_compile_cache("none") is None
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "given")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)


def test_resuming_a_run_that_recorded_an_unused_kappa(tmp_path):
    """Runs of option-critic and sac written before κ resolved to 0 for them recorded the
    preset's κ: a resume neither carries it over (the CLI would refuse it) nor reports it as a
    change; the chain's κ stays the checkpoint's, and a change of it is reported."""
    from experiments.common import resume_changes, with_saved_overrides

    (tmp_path / "config.json").write_text(json.dumps({"Run": {"agent_overrides": {}}}))
    for agent, kept in (("option-critic", False), ("options-chain", True)):
        saved = {"AgentConfig": {"execution": agent, "kappa": [0.5, 0.5, 0.5], "actor_lr": 1e-4}}
        args = with_saved_overrides(Args(agent=agent, resume=str(tmp_path)), saved)
        assert ("kappa=[0.5, 0.5, 0.5]" in args.override) == kept
        assert "actor_lr=0.0001" in args.override
        now = {"AgentConfig": {"execution": agent, "kappa": [0.0, 0.0, 0.0], "actor_lr": 1e-4}}
        assert bool(resume_changes(saved, now)) == kept


def test_a_run_recorded_before_option_reward_existed_resumes_as_def7():
    """A config recorded before `AgentConfig.option_reward` lacks it: it trained under Def. 7,
    so it matches a config of "def7" and no other (checkpoint.ADDED_SINCE)."""
    old = {"AgentConfig": {"execution": "options-chain", "gamma": 0.98}}
    now = {"AgentConfig": {**old["AgentConfig"], "option_reward": "def7"}}
    assert checkpoint.config_differences(old, now) == []
    ablation = {"AgentConfig": {**old["AgentConfig"], "option_reward": "potential"}}
    assert checkpoint.config_differences(old, ablation) == ["AgentConfig.option_reward"]
