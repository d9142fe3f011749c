"""benchmarks/gpu_suite.sh: every group's commands fit the GPU host's 10-minute slot together, and
the `long` group carries one run over several calls."""

import os
import re

SUITE = os.path.join(os.path.dirname(__file__), "..", "benchmarks", "gpu_suite.sh")
SLOT_S = 600


def group_limits() -> dict[str, list[int]]:
    """Each `case` group's `run NAME SECONDS ...` time limits (a `${VAR:-N}` limit counts N)."""
    groups: dict[str, list[int]] = {}
    current = None
    for line in open(SUITE).read().splitlines():
        label = re.match(r"^([a-z]+)\)$", line)
        if label:
            current = groups.setdefault(label.group(1), [])
            continue
        limit = re.search(r"\brun \S+ (?:\"\$\{\w+:-)?(\d+)", line)
        if current is not None and limit:
            current.append(int(limit.group(1)))
    return groups


def test_every_group_fits_one_slot():
    groups = group_limits()
    assert {"goals", "peer", "precision", "reproduce"} <= set(groups)
    # Each group parsed some commands (`long` computes its limits: the test below runs it).
    assert all(groups[g] for g in groups if g != "long"), groups
    over = {g: sum(v) for g, v in groups.items() if sum(v) > SLOT_S}
    assert not over, f"groups over {SLOT_S} s of time limits: {over}"


def test_long_group_resumes_one_run_over_calls(tmp_path):
    """`long`: each call resumes the run folder the last left (the host's disk keeps it) and
    trains on to call x LONG_SLOT_S seconds of training in all; every call brings the folder
    back without its checkpoints, and its networks apart. A folder with no checkpoint (a start
    that died) is started again."""
    import json
    import subprocess
    import sys
    import tarfile

    env = dict(os.environ, PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ["PATH"])
    env.update(
        LONG_ENV="switches",
        LONG_DIR=str(tmp_path / "kept"),
        LONG_SLOT_S="2",
        LONG_ARGS="--preset fast --seeds 1 --num-envs 4 --chunk-steps 40 --eval-episodes 1",
        SEQSOAC_MODELS=str(tmp_path / "no_models"),  # the toy task needs none
    )
    os.makedirs(tmp_path / "kept" / "switches__options-chain" / "died_at_compile")
    rows = []
    for call in (1, 2):
        logs = tmp_path / f"logs{call}"
        subprocess.run(
            ["bash", SUITE, "long", str(logs)],
            env=dict(env, LONG_CALL=str(call), LONG_LAST=str(int(call == 2)), LONG_EVAL_S="120"),
            check=True,
            cwd=os.path.dirname(os.path.dirname(SUITE)),
            capture_output=True,
        )
        kept = tmp_path / "kept" / "switches__options-chain"
        runs = [p.name for p in kept.iterdir() if p.is_dir()]
        assert len(runs) == 1 and runs[0].startswith("switches__")  # the same run, resumed
        with tarfile.open(logs / "long_switches.tgz") as tar:
            names = tar.getnames()
            assert not any("checkpoints" in n or "networks" in n for n in names)
            metrics = next(n for n in names if n.endswith("metrics.jsonl"))
            # The last call evaluates the checkpoint again, with the video.
            assert any("eval_episode." in n for n in names) == (call == 2), names
            rows.append([json.loads(x) for x in tar.extractfile(metrics).read().splitlines()])
        # The networks come back apart (experiments.evaluate runs on them elsewhere).
        (networks,) = logs.glob("networks_switches__options-chain__*.tgz")
        with tarfile.open(networks) as tar:  # paths as the record's: one run folder unpacked
            assert any(n == f"./{runs[0]}/networks/networks.npz" for n in tar.getnames())
    first, second = rows
    assert first[-1]["perf/train_s"] >= 2.0 and second[-1]["perf/train_s"] >= 4.0
    assert second[: len(first)] == first  # call 2 went on from call 1's last chunk
    assert len(second) > len(first)
    # A call of other settings would resume this run under its own: refused, nothing trained.
    other = dict(env, LONG_CALL="3", LONG_ARGS=env["LONG_ARGS"] + " --override option_reward=own")
    refused = subprocess.run(
        ["bash", SUITE, "long", str(tmp_path / "logs3")],
        env=other,
        cwd=os.path.dirname(os.path.dirname(SUITE)),
        capture_output=True,
        text=True,
    )
    assert refused.returncode == 2 and "holds a run of other settings" in refused.stderr
    assert [p.name for p in kept.iterdir() if p.is_dir()] == runs


def test_long_group_fits_one_slot(tmp_path):
    """`long`'s commands, in a plain call and in the last (training, then the video and the
    reference physics' evaluations), end within the slot: their time limits, and the grace
    before a Ctrl-C'd command is killed, add up to no more than it."""
    import subprocess

    stub = tmp_path / "bin"
    stub.mkdir()
    # The training command ends as at its limit: its Ctrl-C checkpointed, status 130.
    (stub / "timeout").write_text(
        '#!/bin/sh\necho "$@" >> "$LIMITS"\ncase "$*" in *"-s INT"*) exit 130;; esac\n'
    )
    (stub / "timeout").chmod(0o755)
    for last in ("0", "1"):
        limits = tmp_path / f"limits{last}"
        env = {k: v for k, v in os.environ.items() if not k.startswith(("LONG_", "ONLY"))}
        env.update(
            PATH=f"{stub}{os.pathsep}{os.environ['PATH']}",
            LIMITS=str(limits),
            LONG_LAST=last,
            LONG_DIR=str(tmp_path / "kept"),
        )
        ckpt = tmp_path / "kept" / "bring_ball__options-chain" / "run" / "checkpoints" / "c"
        os.makedirs(ckpt, exist_ok=True)  # a run to resume: no training starts
        # A training stopped by its limit's Ctrl-C is a call that worked (check=True).
        subprocess.run(["bash", SUITE, "long", str(tmp_path / "logs")], env=env, check=True)
        total = 0
        commands = limits.read_text().splitlines()
        for line in commands:
            words = line.split()
            grace = int(words[words.index("-k") + 1]) if "-k" in words else 0
            total += int(words[words.index("python") - 1]) + grace
        assert len(commands) == (3 if last == "1" else 1), commands
        assert "--total-steps 1000000000" in commands[0]  # the time limit ends the run
        assert total <= SLOT_S, (last, total, commands)


def test_reproduce_brings_each_runs_networks_back_apart(tmp_path):
    """`reproduce` drops the checkpoints, packs each run's networks into an archive of its own
    (each under the host's limit on one file) with the same paths as the record's archive, so
    that both unpack into one run folder."""
    import subprocess
    import tarfile

    stub = tmp_path / "bin"
    stub.mkdir()
    (stub / "timeout").write_text("#!/bin/sh\nexit 0\n")  # the training: already done
    (stub / "timeout").chmod(0o755)
    logs = tmp_path / "logs"
    runs = ["bring_ball__sac__0__20261221-120000", "bring_ball__option-critic__0__20261221-120000"]
    for run in runs:
        for sub in ("networks", "checkpoints/ckpt_00000001"):
            os.makedirs(logs / "repro_bring_ball" / run / sub)
        (logs / "repro_bring_ball" / run / "networks" / "networks.npz").write_bytes(b"x")
        (logs / "repro_bring_ball" / run / "config.json").write_text("{}")
    env = dict(os.environ, PATH=f"{stub}{os.pathsep}{os.environ['PATH']}")
    subprocess.run(["bash", SUITE, "reproduce", str(logs), "bring_ball"], env=env, check=True)
    with tarfile.open(logs / "repro_bring_ball.tgz") as tar:
        record = tar.getnames()
    assert not any("checkpoints" in n or "networks" in n for n in record), record
    for run in runs:
        assert f"repro_bring_ball/{run}/config.json" in record
        with tarfile.open(logs / f"networks_{run}.tgz") as tar:
            assert f"repro_bring_ball/{run}/networks/networks.npz" in tar.getnames()
