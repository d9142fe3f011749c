"""The experiment commands end to end on the toy task: train, resume, evaluate with video, plot."""

import json
import os
import sys

import pytest

from experiments import evaluate, plot, report
from experiments.common import Args, main


def run_main(argv, monkeypatch, defaults=None):
    monkeypatch.setattr(sys, "argv", ["experiments.switches", *argv])
    return main("switches", defaults or Args())


def test_train_resume_evaluate_plot(tmp_path, monkeypatch):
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
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert len(rows) == 2 and rows[-1]["env_steps"] == 160
    assert len(rows[-1]["train/max_task_potential/per_seed"]) == 2

    # Resume with another agent config: refused, naming the field ...
    with pytest.raises(SystemExit, match=r"AgentConfig\.gamma"):
        run_main(
            [*common, "--total-steps", "160", "--resume", run, "--override", "gamma=0.9"],
            monkeypatch,
        )
    # ... with a longer horizon: goes on from the last checkpoint.
    assert run_main([*common, "--total-steps", "320", "--resume", run], monkeypatch) == run
    rows = [json.loads(x) for x in open(os.path.join(run, "metrics.jsonl"))]
    assert [r["env_steps"] for r in rows] == [80, 160, 240, 320]

    summary = evaluate.main([run, "--video", "--episodes", "2"])
    assert 0.0 <= summary["eval/partition_score"] <= 1.0
    assert any(f.startswith("eval_episode.") for f in os.listdir(run))

    out = plot.main([run, "--out", str(tmp_path / "figs")])
    figs = set(os.listdir(out))
    assert {
        "max_task_potential.png",
        "max_task_potential.csv",
        "episode_return.png",
        "option_use_options-chain.png",
    } <= figs

    text = report.main([run, "--out", str(tmp_path / "RESULTS.md")])
    assert "| switches | options-chain | 2 | 320 |" in text
    assert all("perf/train_s" in r for r in rows)
    assert rows[2]["perf/train_s"] > rows[1]["perf/train_s"]  # resumed runs keep counting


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


def test_reproduce_trains_the_agents_side_by_side_and_reports(tmp_path):
    """experiments.reproduce: one process per agent, then the figures and the results table."""
    from experiments import reproduce

    out = tmp_path / "repro"
    argv = ["--env", "switches", "--agents", "options-chain", "sac", "--seeds", "1"]
    argv += ["--num-envs", "4", "--total-steps", "80", "--preset", "fast", "--out", str(out)]
    argv += ["--chunk-steps", "20", "--eval-episodes", "1", "--override", "batch_size=8"]
    argv += ["buffer_size=256", "learning_starts=8"]
    assert reproduce.main(argv) == 0
    assert {"max_task_potential.png", "episode_return.png"} <= set(os.listdir(out / "figures"))
    text = (out / "RESULTS.md").read_text()
    assert "| switches | options-chain | 1 | 80 |" in text and "| switches | sac | 1 | 80 |" in text


def test_evaluate_under_another_physics(tmp_path):
    """A bring_ball checkpoint written under `fast` evaluates under `fidelity`, whose env states
    (contact arrays) differ in shape, into eval_fidelity.*; the run's own eval.json stays apart.
    The trajectories differ from those under `fast`: the physics config did change."""
    import jax
    import numpy as np

    from experiments.common import build
    from seqsoac_jax import checkpoint, distributed

    overrides = ("buffer_size=64", "batch_size=8", "learning_starts=8", "actor_hidden=(16,)")
    overrides += ("critic_hidden=(16,)", "termination_hidden=(8,)")
    args = Args(num_envs=2, total_steps=4, chunk_steps=2, eval_episodes=1, override=overrides)
    _, learner, config_json = build("bring_ball", args)
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(config_json)
    keys = jax.random.split(jax.random.PRNGKey(0), 1)
    like = jax.eval_shape(lambda k: distributed.init(learner, k), keys)
    rng = np.random.default_rng(0)
    fill = lambda x: (  # noqa: E731  random networks, so that the actions are not all zero
        (0.3 * rng.standard_normal(x.shape)).astype(x.dtype)
        if np.issubdtype(x.dtype, np.floating)
        else np.zeros(x.shape, x.dtype)
    )
    checkpoint.save(str(run), 2, jax.tree.map(fill, like), config_json)

    with pytest.raises(SystemExit, match="unknown physics 'nonsense'"):
        evaluate.main([str(run), "--physics", "nonsense"])
    fidelity = evaluate.main([str(run), "--physics", "fidelity"])
    assert fidelity["eval/physics"] == "fidelity" and fidelity["checkpoint_chunk"] == 2
    assert {"eval_fidelity.json", "eval_fidelity.npz"} <= set(os.listdir(run))
    assert not (run / "eval.json").exists()
    evaluate.main([str(run)])
    own = np.load(run / "eval.npz")["task_potential"]
    other = np.load(run / "eval_fidelity.npz")["task_potential"]
    assert own.shape == other.shape and np.all(np.isfinite(other))
    assert not np.allclose(own, other)
