"""Multi-host training (`--coordinator`): two CPU processes with one device each run the same
program as one process with two devices, write one run folder, and resume from their sharded
checkpoint."""

import json
import os
import socket
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FLAGS = ["--num-envs", "8", "--chunk-steps", "10", "--eval-episodes", "1", "--no-tensorboard"]
FLAGS += ["--checkpoint-every", "1", "--seeds", "2"]
FLAGS += ["--override", "batch_size=8", "buffer_size=256", "learning_starts=8"]
FLAGS += ["actor_hidden=(16,)", "critic_hidden=(16,)", "termination_hidden=(8,)"]


def _env(devices: int) -> dict:
    cache = os.environ.get(
        "SEQSOAC_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "seqsoac_jax", "xla")
    )
    return {
        **os.environ,
        "PYTHONPATH": ROOT,
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": f"--xla_force_host_platform_device_count={devices}",
        "JAX_COMPILATION_CACHE_DIR": cache,
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0.5",
    }


def _train(argv: list[str], processes: int) -> None:
    cmd = [sys.executable, "-m", "experiments.switches", *FLAGS, *argv]
    if processes == 1:
        out = subprocess.run(cmd, env=_env(2), cwd=ROOT, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr[-3000:]
        return
    procs = _launch(cmd, processes)
    outs = [p.communicate(timeout=600)[0] for p in procs]
    for p, out in zip(procs, outs, strict=True):
        assert p.returncode == 0, out[-3000:]


def _launch(cmd: list[str], processes: int) -> list[subprocess.Popen]:
    """`cmd` as one process per id of a multi-host run on this machine, one device each."""
    with socket.socket() as s:  # a free port for the coordinator
        s.bind(("localhost", 0))
        port = s.getsockname()[1]
    multi = ["--coordinator", f"localhost:{port}", "--num-processes", str(processes)]
    return [
        subprocess.Popen(
            [*cmd, *multi, "--process-id", str(i)],
            env=_env(1),
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for i in range(processes)
    ]


def _rows(run: str) -> list[dict]:
    with open(os.path.join(run, "metrics.jsonl")) as f:
        return [json.loads(line) for line in f]


def _train_metrics(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k.startswith(("env_steps", "train/"))} for r in rows]


def test_two_processes_train_resume_and_match_one_process_with_two_devices(tmp_path):
    multi, single = tmp_path / "multi", tmp_path / "single"
    _train(["--total-steps", "160", "--out", str(multi)], processes=2)
    (run,) = [os.path.join(multi, d) for d in os.listdir(multi)]  # one folder for both processes
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == [
        "ckpt_00000001",
        "ckpt_00000002",
    ]
    assert [r["env_steps"] for r in _rows(run)] == [80, 160]  # logged once, by process 0
    _train(["--total-steps", "320", "--out", str(multi), "--resume", run], processes=2)

    _train(["--total-steps", "320", "--out", str(single)], processes=1)
    (ref,) = [os.path.join(single, d) for d in os.listdir(single)]
    assert _train_metrics(_rows(run)) == _train_metrics(_rows(ref))
    with open(os.path.join(run, "eval.json")) as a, open(os.path.join(ref, "eval.json")) as b:
        assert json.load(a) == json.load(b)


def test_a_ctrl_c_on_one_process_stops_every_process_at_the_same_chunk(tmp_path):
    """Ctrl-C reaches process 1 only: both stop after the same chunk, checkpointed, with exit
    status 130 (without agreeing, process 0 would wait in the next chunk's collectives)."""
    import signal
    import time

    cmd = [sys.executable, "-m", "experiments.switches", *FLAGS, "--total-steps", "800000"]
    cmd += ["--out", str(tmp_path), "--time-limit", "300"]
    procs = _launch(cmd, 2)
    for p in procs:  # wait until both train (the Ctrl-C handler is set after the compile)
        for line in p.stdout:
            if line.startswith("compiled in"):
                break
    time.sleep(3)
    procs[1].send_signal(signal.SIGINT)
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert [p.returncode for p in procs] == [130, 130], outs[1][-2000:]
    (run,) = [os.path.join(tmp_path, d) for d in os.listdir(tmp_path)]
    ckpts = sorted(os.listdir(os.path.join(run, "checkpoints")))
    chunk = int(ckpts[-1].split("_")[1])  # the chunk both stopped after, saved with both shards
    assert [r["env_steps"] for r in _rows(run)][-1] == chunk * 80
    assert chunk < 10_000  # stopped long before its 800,000 steps
