"""experiments.report: the Chapter 4 table and claim verdicts from (synthetic) runs."""

import csv

import matplotlib.axes
import numpy as np
import pytest

from experiments import plot, report
from seqsoac_jax.config import EXECUTION_MODELS


def _run(env, agent, potentials, returns, partition, sps=1000.0, step=1000, group=None):
    """A loaded run (as experiments.plot.load_run returns it) with per-seed curves [T, seeds]."""
    potentials, returns = np.asarray(potentials, float), np.asarray(returns, float)
    rows = [
        {
            "env_steps": (i + 1) * step,
            "perf/env_steps_per_s": sps,
            "train/max_task_potential/per_seed": list(potentials[i]),
            "train/episode_return/per_seed": list(returns[i]),
        }
        for i in range(len(potentials))
    ]
    summary = (
        None
        if partition is None
        else {"eval/partition_score": partition, "eval/partition_score_whole_episode": partition}
    )
    run = {"env": env, "agent": agent, "group": group or agent, "rows": rows, "eval": None}
    return {**run, "eval_summary": summary}


def _door_runs(sac_final=120.0):
    ramp = np.linspace(0, 125, 10)
    chain = np.stack([ramp, ramp], 1)  # two seeds, reach 100 (80 %) at chunk 7
    oc = np.stack([np.linspace(0, 115, 10)] * 2, 1)  # reaches 100 at chunk 9 too
    sac = np.stack([np.r_[np.zeros(8), 100.0, sac_final]] * 2, 1)  # as soon as the chain
    return [
        _run("door", "options-chain", chain, chain / 2, 0.9),
        _run("door", "option-critic", oc, oc / 3, 0.4),
        _run("door", "sac", sac, sac, None),
    ]


def test_table_numbers():
    table = report.summarize(_door_runs(), last=1)["door"]
    chain = table["options-chain"]
    assert chain["seeds"] == 2 and chain["env_steps"] == 10_000
    assert chain["final"] == pytest.approx(125.0) and chain["final_std"] == pytest.approx(0.0)
    # first logged chunk whose seed mean is >= 100: ramp[7] = 97.2 < 100 <= ramp[8] = 111.1
    assert chain["steps_to_80"] == 9_000
    # wall-clock: each chunk is 1000 steps x 2 seeds at 1000 env steps/s = 2 s
    assert chain["seconds_to_80"] == pytest.approx(18.0)
    assert table["option-critic"]["steps_to_80"] == 9_000
    assert table["sac"]["steps_to_80"] == 9_000 and table["sac"]["partition"] is None


def test_runs_with_overrides_of_their_own_are_rows_of_their_own():
    """An ablation (`--env-override count_xi=0`) is its own row; an override that every run
    shares (a replay size set to fit the GPU) is a setting of the comparison, named once; the
    claims read the agents' runs without overrides of their own."""
    from experiments.plot import label_groups, run_group

    assert run_group("options-chain", {"count_xi": 0}) == "options-chain (count_xi=0)"
    assert run_group("sac", {}) == "sac"
    flat = np.zeros((10, 2))
    runs = [*_door_runs(), _run("door", "options-chain", flat, flat, 0.1)]
    runs.append(_run("bring_ball", "sac", flat, flat, None))  # another env, without them
    for r in runs[:-1]:
        r["overrides"] = {"buffer_size": 300000, "gamma": 1}
    runs[-1]["overrides"] = {}
    runs[2]["overrides"]["gamma"] = 1.0  # the same value
    runs[3]["overrides"] |= {"count_xi": 0.0, "alpha": [0.1, 0.0, 0.2]}
    shared = {"buffer_size": 300000, "gamma": 1}
    assert label_groups(runs) == {"door": shared, "bring_ball": {}}
    group = "options-chain (alpha=[0.1, 0.0, 0.2], count_xi=0.0)"
    assert [r["group"] for r in runs] == ["options-chain", "option-critic", "sac", group, "sac"]
    table = report.summarize(runs, last=1)["door"]
    assert table["options-chain"]["final"] == pytest.approx(125.0)
    assert table[group]["final"] == 0.0 and table[group]["partition"] == pytest.approx(0.1)
    verdicts = {c: v for c, v, _ in report.claims(report.summarize(runs, last=1))}
    assert verdicts["door: all agents reach similar asymptotic potential"] == "reproduced"
    shared_by_env = {r["env"]: r["shared"] for r in runs}
    text = report.markdown(report.summarize(runs, 1), [], ["a"], [], shared_by_env)
    assert "every door run with buffer_size=300000, gamma=1" in text
    assert "every bring_ball run" not in text and f"| door | {group} |" in text

    runs[0]["overrides"] = {}  # one run without them: the others' settings are theirs alone
    assert label_groups(runs)["door"] == {}
    own = "(buffer_size=300000, gamma=1"
    groups = ["options-chain", f"option-critic {own})", f"sac {own}.0)"]
    assert [r["group"] for r in runs[:3]] == groups


def test_claim_verdicts_follow_the_numbers():
    verdicts = {c: v for c, v, _ in report.claims(report.summarize(_door_runs(), last=1))}
    assert verdicts["door: all agents reach similar asymptotic potential"] == "reproduced"
    assert verdicts["door: the options agents learn faster than SAC"] == "not reproduced"  # ties
    assert verdicts["door: the chain's option use is cleaner than option-critic's"] == "reproduced"
    assert verdicts["door: the chain's returns are higher than option-critic's"] == "reproduced"
    assert verdicts["bring_ball: all agents reach similar asymptotic potential"] == "not run"

    runs = _door_runs()
    plateau = np.stack([np.r_[np.zeros(4), np.full(6, 50.0)]] * 2, 1)  # SAC stays at 50
    runs[2] = _run("door", "sac", plateau, plateau, None)
    low = {c: v for c, v, _ in report.claims(report.summarize(runs, last=1))}
    assert low["door: all agents reach similar asymptotic potential"] == "not reproduced"
    # One still rising at the end (a time limit, not convergence, stopped it): no asymptote.
    climbing = np.stack([np.r_[np.zeros(6), 20.0, 40.0, 60.0, 80.0]] * 2, 1)
    runs[2] = _run("door", "sac", climbing, climbing, None)
    rows = {c: (v, e) for c, v, e in report.claims(report.summarize(runs, last=1))}
    verdict, evidence = rows["door: all agents reach similar asymptotic potential"]
    assert verdict == "undetermined"
    assert "sac (30.0 to 70.0 over the last two fifths of its training)" in evidence
    # One that peaked and fell back is no longer rising; nor is a flat one beside a rising one.
    fallen = np.stack([np.r_[np.zeros(4), 60.0, 100.0, 100.0, 100.0, 70.0, 50.0]] * 2, 1)
    runs[2] = _run("door", "sac", fallen, fallen, None)
    low = {c: v for c, v, _ in report.claims(report.summarize(runs, last=1))}
    assert low["door: all agents reach similar asymptotic potential"] == "not reproduced"
    runs[1] = _run("door", "option-critic", plateau, plateau / 3, 0.4)
    runs[2] = _run("door", "sac", climbing, climbing, None)
    low = {c: v for c, v, _ in report.claims(report.summarize(runs, last=1))}
    assert low["door: all agents reach similar asymptotic potential"] == "not reproduced"

    # Similar finals far below the bound (a short run at the reach stage) are no asymptote.
    flat = [
        _run("door", a, np.full((10, 2), 30.0), np.zeros((10, 2)), 0.9) for a in EXECUTION_MODELS
    ]
    rows = {c: (v, e) for c, v, e in report.claims(report.summarize(flat, last=1))}
    verdict, evidence = rows["door: all agents reach similar asymptotic potential"]
    assert verdict == "undetermined" and "no agent reached 80 % of the bound" in evidence
    verdict, evidence = rows["door: the options agents learn faster than SAC"]
    assert verdict == "undetermined" and "no agent reached 80 % of the bound" in evidence
    # Nor are finals far apart there: every agent may still be learning.
    flat[0] = _run("door", "options-chain", np.full((10, 2), 60.0), np.zeros((10, 2)), 0.9)
    rows = {c: (v, e) for c, v, e in report.claims(report.summarize(flat, last=1))}
    verdict, evidence = rows["door: all agents reach similar asymptotic potential"]
    assert verdict == "undetermined" and "spread 30.0" in evidence

    # An option-critic that stops at half the bound scores a cleaner partition (fewer stages to
    # go back from): no verdict on cleanliness at such different proficiency.
    runs = _door_runs()
    stuck = np.stack([np.linspace(0, 60, 10)] * 2, 1)
    runs[1] = _run("door", "option-critic", stuck, stuck / 3, 1.0)
    rows = {c: (v, e) for c, v, e in report.claims(report.summarize(runs, last=1))}
    verdict, evidence = rows["door: the chain's option use is cleaner than option-critic's"]
    assert verdict == "undetermined" and "final potentials differ" in evidence

    # Nor when the training finals agree but the evaluation, where the score is measured, stalls
    # for one of them (its episodes never reach the later stages).
    def cleaner(runs):
        rows = {c: (v, e) for c, v, e in report.claims(report.summarize(runs, last=1))}
        return rows["door: the chain's option use is cleaner than option-critic's"]

    runs = _door_runs()
    runs[0]["eval_summary"]["eval/max_task_potential"] = 45.0
    runs[1]["eval_summary"]["eval/max_task_potential"] = 24.6
    verdict, evidence = cleaner(runs)
    assert verdict == "undetermined" and "evaluation max potentials differ" in evidence
    runs[1]["eval_summary"]["eval/max_task_potential"] = 40.0
    assert cleaner(runs)[0] == "reproduced"
    # A run evaluated under the current definition against one under the former: no verdict.
    runs[0]["eval_summary"]["eval/partition_version"] = 2
    verdict, evidence = cleaner(runs)
    assert verdict == "undetermined" and "partition definitions [1, 2]" in evidence
    runs[1]["eval_summary"]["eval/partition_version"] = 2
    assert cleaner(runs)[0] == "reproduced"


def test_runs_scored_before_the_windowed_partition_count_as_whole_episode():
    runs = _door_runs()
    runs[0]["eval_summary"] = {"eval/partition_score": 0.3}  # an older run's eval.json
    chain = report.summarize(runs, last=1)["door"]["options-chain"]
    assert chain["partition"] is None and chain["partition_whole"] == pytest.approx(0.3)


def test_markdown_has_every_row_and_claim():
    table = report.summarize(_door_runs(), last=1)
    text = report.markdown(table, report.claims(table), ["runs/a", "runs/b/"])
    assert text.count("| door |") == 3
    assert "| door: the options agents learn faster than SAC | not reproduced |" in text
    assert "`a`, `b`" in text


def test_claims_without_finished_episodes_are_undetermined():
    nan = np.full((3, 2), np.nan)  # no training episode finished in any logged chunk
    runs = [_run("bring_ball", a, nan, nan, 1.0) for a in ("options-chain", "option-critic", "sac")]
    verdicts = {c: v for c, v, _ in report.claims(report.summarize(runs, last=1))}
    assert verdicts["bring_ball: all agents reach similar asymptotic potential"] == "undetermined"
    assert verdicts["bring_ball: the chain's returns are higher than option-critic's"] == (
        "undetermined"
    )
    assert verdicts["bring_ball: the chain's option use is cleaner than option-critic's"] == (
        "not reproduced"  # partition scores of 1.0 each: evaluated, and not cleaner
    )


def test_physics_check_compares_the_evaluations_under_both_configs():
    runs = []
    for seed_eval, fid in ((110.0, 104.0), (120.0, 112.0)):  # means 115 and 108: within 12.5
        r = _run("bring_ball", "options-chain", np.ones((2, 1)), np.ones((2, 1)), 1.0)
        r["physics"] = "fast"
        r["eval_summary"]["eval/max_task_potential"] = seed_eval
        r["eval_other_physics"] = {"fidelity": {"eval/max_task_potential": fid}}
        runs.append(r)
    sac = _run("bring_ball", "sac", np.ones((2, 1)), np.ones((2, 1)), 1.0)
    sac["physics"] = "fast"
    sac["eval_summary"]["eval/max_task_potential"] = 120.0
    sac["eval_other_physics"] = {"fidelity": {"eval/max_task_potential": 60.0}}
    (chain, sac_check) = report.physics_checks([*runs, sac])
    assert (chain["runs"], chain["own"], chain["then"], chain["holds"]) == (2, 115.0, 108.0, True)
    assert sac_check["holds"] is False  # 60 < 120 - 12.5
    assert report.physics_checks(runs[:0]) == []
    table = report.summarize(runs, last=1)
    text = report.markdown(table, report.claims(table), ["a"], [chain, sac_check])
    assert "| bring_ball | options-chain | fast | fidelity | 115.0 | 108.0 | holds |" in text
    assert "| bring_ball | sac | fast | fidelity | 120.0 | 60.0 | does not hold |" in text


def test_final_values_are_the_last_chunks_with_finished_episodes():
    """With 100-step chunks of 500-step episodes only every 5th chunk has a value: the final
    figure averages the last `last` of those, not the last `last` chunks (mostly NaN)."""
    nan = np.nan
    vals = np.array([[nan, 10.0, nan, nan, 30.0, nan], [nan, nan, nan, nan, nan, nan]])
    np.testing.assert_array_equal(report.last_finite_mean(vals, 1), [30.0, nan])
    np.testing.assert_array_equal(report.last_finite_mean(vals, 2), [20.0, nan])
    pot = np.array([[nan], [50.0], [nan], [nan], [nan], [nan]])  # one seed, a value at chunk 2
    runs = [_run("door", a, pot, pot, 0.5) for a in ("options-chain", "option-critic", "sac")]
    runs[2]["eval_summary"]["eval/partition_score"] = None  # SAC: no partition
    table = report.summarize(runs, last=5)["door"]
    assert table["options-chain"]["final"] == 50.0 and table["sac"]["partition"] is None


def test_runs_without_a_logged_chunk_are_skipped(tmp_path, capsys):
    import json

    from experiments.plot import load_runs

    config = {"AgentConfig": {"execution": "sac"}, "Run": {"env": "door", "physics": "fast"}}
    for name, rows in (("started", []), ("logged", [{"env_steps": 10}])):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps(config))
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    runs = load_runs([str(tmp_path / "started"), str(tmp_path / "logged")])
    assert [r["dir"] for r in runs] == [str(tmp_path / "logged")]
    assert "no logged chunk yet" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="none of the runs has logged a chunk"):
        load_runs([str(tmp_path / "started")])
    with pytest.raises(SystemExit, match="not run folders"):
        load_runs([str(tmp_path)])


def test_pooled_runs_must_share_their_chunks_and_a_shorter_one_is_named(tmp_path, capsys):
    """Two runs of one group pool their seeds chunk by chunk: with other chunk sizes that would
    mix two points of training (an error naming both), and with one run longer the pool ends at
    the shorter (a note, as a short run and a long one of one setting were once pooled)."""
    import json

    from experiments.plot import curves, load_runs

    config = {
        "AgentConfig": {"execution": "sac"},
        "Run": {"env": "door", "physics": "fast"},
        "TrainConfig": {"num_envs": 4, "chunk_steps": 5},
    }

    def folder(name, steps):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps(config))
        rows = [{"env_steps": s, "k/per_seed": [float(s)]} for s in steps]
        (tmp_path / name / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        return str(tmp_path / name)

    short, long = folder("short", [10, 20]), folder("long", [10, 20, 30])
    runs = load_runs([long, short])
    note = capsys.readouterr().err
    assert "door / sac pools 2 runs of unequal length" in note and "the shortest, 20" in note
    steps, vals = curves(runs, "k")["sac"]
    assert steps.tolist() == [10, 20] and vals.shape == (2, 2)
    load_runs([long, folder("again", [10, 20, 30])])
    assert capsys.readouterr().err == ""  # equal runs pool without a note
    gap = folder("gap", [10, 30])  # the same layout, a row missing
    with pytest.raises(SystemExit, match=r"logs differ at row 1: env steps 20 in .*long, 30 in"):
        load_runs([long, gap])
    # Runs of other num_envs (a scaling comparison) are lines of their own, not one pool.
    config["TrainConfig"] = {"num_envs": 8, "chunk_steps": 5}
    wide = folder("wide", [15, 30])
    groups = {r["dir"]: r["group"] for r in load_runs([long, wide])}
    assert groups == {long: "sac (num_envs=4)", wide: "sac (num_envs=8)"}


def test_a_greedy_terminations_evaluation_is_no_physics_check(tmp_path):
    """`experiments.evaluate --terminations greedy` writes eval*_greedy-terminations.json: the
    report's physics checks read the other eval_*.json files and leave it out."""
    import json

    from experiments.plot import load_run

    config = {"AgentConfig": {"execution": "options-chain"}, "Run": {"env": "bring_ball"}}
    (tmp_path / "config.json").write_text(json.dumps(config))
    (tmp_path / "metrics.jsonl").write_text(json.dumps({"env_steps": 10}) + "\n")
    evals = {
        "eval_fidelity.json": {"eval/physics": "fidelity", "eval/terminations": "sampled"},
        "eval_greedy-terminations.json": {"eval/physics": "fast", "eval/terminations": "greedy"},
        "eval_fidelity_greedy-terminations.json": {
            "eval/physics": "fidelity",
            "eval/terminations": "greedy",
        },
    }
    for name, summary in evals.items():
        (tmp_path / name).write_text(json.dumps({**summary, "eval/max_task_potential": 1.0}))
    other = load_run(str(tmp_path))["eval_other_physics"]
    assert list(other) == ["fidelity"] and other["fidelity"]["eval/terminations"] == "sampled"


def test_curves_count_rows_logged_before_a_metric_existed_as_nan():
    """A run resumed by a version that logs a new per-seed metric: its older rows lack the key."""
    from experiments.plot import curves

    rows = [{"env_steps": 10}, {"env_steps": 20, "k/per_seed": [1.0, 2.0]}]
    steps, vals = curves([{"agent": "a", "group": "a", "rows": rows}], "k")["a"]
    assert steps.tolist() == [10, 20]
    np.testing.assert_array_equal(vals, [[np.nan, 1.0], [np.nan, 2.0]])


def test_plot_refuses_runs_of_several_envs(monkeypatch, tmp_path):
    """A figure's curves share one env's bound and title: runs of two envs are one clear error."""
    from experiments import plot

    flat = np.zeros((3, 2))
    runs = [_run("door", "sac", flat, flat, None), _run("bring_ball", "sac", flat, flat, None)]
    monkeypatch.setattr(plot, "load_runs", lambda paths: runs)
    with pytest.raises(SystemExit, match=r"one env at a time, got \['bring_ball', 'door'\]"):
        plot.main(["a", "b", "--out", str(tmp_path)])


def test_bring_balls_sample_efficiency_claim():
    """Section 4.1.5: option-critic first to 80 % by more than 1.25x, SAC and the chain alike
    (within 1.25x); an agent short of 80 % counts as getting there after its run, if at all."""
    claim = "bring_ball: option-critic learns fastest, SAC and the chain alike"

    def verdict(chain_at, oc_at, sac_at):
        def ramp(at):  # 100 (80 % of 125) first reached at chunk `at`
            return np.stack([np.r_[np.zeros(at), np.full(12 - at, 110.0)]] * 2, 1)

        runs = [
            _run("bring_ball", a, ramp(at), ramp(at), None if a == "sac" else 0.5)
            for a, at in zip(EXECUTION_MODELS, (chain_at, oc_at, sac_at), strict=True)
        ]
        rows = {c: (v, e) for c, v, e in report.claims(report.summarize(runs, last=1))}
        return rows[claim]

    assert verdict(9, 4, 8)[0] == "reproduced"  # 10,000 and 9,000 env steps: alike
    assert verdict(11, 4, 6)[0] == "not reproduced"  # 12,000 against 7,000: not alike
    assert verdict(9, 8, 7)[0] == "not reproduced"  # SAC first
    assert verdict(9, 7, 8)[0] == "not reproduced"  # 8,000 against 9,000: not by 1.25x
    assert verdict(9, 12, 8)[0] == "not reproduced"  # option-critic never, past both
    assert verdict(12, 4, 6)[0] == "not reproduced"  # the chain ran 12,000 > 1.25 x 7,000
    v, evidence = verdict(12, 4, 10)  # the chain never got there, in a run too short to tell
    assert v == "undetermined" and "chain never" in evidence


def test_plot_smooths_over_logged_episodes_and_joins_them(tmp_path, monkeypatch):
    """On a run whose episodes end every few chunks, a curve's point is the running mean of a
    seed's last k logged episodes, and the line is drawn through those points: the chunks
    without an episode stay NaN rather than becoming plateaus of a k-chunk window, and the last
    logged episode is drawn and counted."""
    nan = float("nan")
    y = np.array(
        [[nan, 10.0, nan, nan, 20.0, nan, nan, 60.0], [nan, 0.0, nan, nan, 0.0, nan, nan, 30.0]]
    )
    s = plot.smooth(y, 2)
    np.testing.assert_allclose(s[0], [nan, 10.0, nan, nan, 15.0, nan, nan, 40.0])
    np.testing.assert_allclose(s[1], [nan, 0.0, nan, nan, 0.0, nan, nan, 15.0])
    assert plot.smooth(y, 1) is y
    drawn = []
    original = matplotlib.axes.Axes.plot

    def record(self, *args, **kwargs):
        drawn.append((list(args[0]), list(args[1])))
        return original(self, *args, **kwargs)

    monkeypatch.setattr(matplotlib.axes.Axes, "plot", record)
    steps = np.arange(1, 9) * 100.0
    path = str(tmp_path / "curve")
    plot.plot_curves({"chain": (steps, y)}, "max potential", "t", path, smoothing=2)
    assert drawn == [([200.0, 500.0, 800.0], [5.0, 7.5, 27.5])]
    with open(path + ".csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["mean"] for r in rows] == ["nan", "5", "nan", "nan", "7.5", "nan", "nan", "27.5"]


def test_the_return_axis_names_the_option_reward_its_runs_were_paid():
    """Returns under Def. 7 and under an ablation's scheme are different quantities: the axis
    names the one scheme, or says each run is its own where they differ."""
    def7, potential = {"option_reward": "def7"}, {"option_reward": "potential"}
    assert plot.return_axis_label([def7, def7]) == "episode return (Def. 7)"
    assert plot.return_axis_label([potential]) == "episode return (potential)"
    assert plot.return_axis_label([def7, potential]) == "episode return (each run's option_reward)"
