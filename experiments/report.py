"""The thesis's Chapter 4 comparison from run folders: a results table and its claims, as Markdown.

    python -m experiments.report runs/bring_ball__* runs/door__* --out experiments/RESULTS.md

Per (env, agent; a run with overrides that not all runs share under its own `plot.run_group`
label, `plot.label_groups`), over all seeds
of all given runs: the final max composite task potential
(mean ± std over seeds of the last `--last` logged chunks in which episodes ended), env steps
and training wall-clock until the seed mean first reaches 80 % of the upper bound, the
evaluation's partition score (until each episode's maximum potential; over the whole episode
in parentheses, seqsoac_jax.evaluation) and the final episode return, and the evaluation's max
potential.
Then each claim of the thesis is marked reproduced or not, with the numbers it rests on; a claim
whose runs are missing is marked "not run", and one whose numbers are missing (no training
episode finished) "undetermined". So are "similar asymptotic potential" and "learn faster than
SAC" where every agent's potential stays below 80 % of the bound: finals short of the task
solved, close or far apart, are no asymptote, and no agent has a time to 80 % to compare.

Runs evaluated under another physics config as well (`experiments.evaluate RUN --physics
fidelity`) get a physics check: the evaluation's max potential under the training physics and
under the other one, and whether the trained behaviour holds (within 10 % of the upper bound).

Finals far apart are no verdict on the asymptotes either while every agent behind is still
rising: its seed mean over the last fifth of its training, and its final, above its mean over
the fifth before by more than 10 % of the bound (runs cut by a time limit, not by convergence).
One behind that has levelled off is a refutation.
"""

from __future__ import annotations

import argparse
import os
import warnings

import numpy as np

from experiments.plot import UPPER_BOUND, curves, load_runs, shared_by_env
from seqsoac_jax.config import EXECUTION_MODELS

THRESHOLD = 0.8  # of the upper bound (the "80 %")
SIMILAR = 0.1  # final potentials within 10 % of the upper bound count as "similar"
ALIKE = 1.25  # env steps to 80 % within this factor of each other count as "a similar level"


def _train_seconds(run: dict) -> np.ndarray:
    """Training wall-clock at each logged chunk (compile excluded)."""
    rows = run["rows"]
    if all("perf/train_s" in r for r in rows):
        return np.array([r["perf/train_s"] for r in rows], np.float64)
    steps = np.array([r["env_steps"] for r in rows], np.float64)
    sps = np.array([r["perf/env_steps_per_s"] for r in rows], np.float64)
    seeds = len(rows[0].get("train/max_task_potential/per_seed", [0]))
    return np.cumsum(np.diff(steps, prepend=0.0) * seeds / sps)


def last_finite_mean(vals: np.ndarray, last: int) -> np.ndarray:
    """Per row (seed), the mean of its last `last` finite values (chunks in which episodes
    ended; with 100-step chunks of 500-step episodes only every 5th has any); NaN if none."""
    out = np.full(vals.shape[0], np.nan)
    for i, row in enumerate(vals):
        row = row[np.isfinite(row)]
        if row.size:
            out[i] = row[-last:].mean()
    return out


def late_fifths(mean: np.ndarray) -> tuple[float, float]:
    """The seed-mean curve's mean over the fourth and the last fifth of its finite chunks: how
    much it still rose at the end of training (NaN, NaN with fewer than 10 finite chunks: a
    fifth of one chunk is noise)."""
    vals = mean[np.isfinite(mean)]
    if vals.size < 10:
        return float("nan"), float("nan")
    n = vals.size // 5
    return float(vals[-2 * n : -n].mean()), float(vals[-n:].mean())


def summarize(runs: list[dict], last: int) -> dict[str, dict[str, dict]]:
    """env -> agent -> the table's numbers."""
    with warnings.catch_warnings():  # all-NaN slices (no finished episode) give NaN, quietly
        warnings.simplefilter("ignore", RuntimeWarning)
        return _summarize(runs, last)


def _summarize(runs: list[dict], last: int) -> dict[str, dict[str, dict]]:
    out: dict[str, dict[str, dict]] = {}
    for env in sorted({r["env"] for r in runs}):
        env_runs = [r for r in runs if r["env"] == env]
        bound = UPPER_BOUND.get(env, float("nan"))
        potential = curves(env_runs, "train/max_task_potential")
        returns = curves(env_runs, "train/episode_return")
        for agent, (steps, vals) in potential.items():
            final = last_finite_mean(vals, last)
            with np.errstate(all="ignore"):
                mean = np.nanmean(vals, axis=0)
            hit = np.flatnonzero(mean >= THRESHOLD * bound)
            first = next(r for r in env_runs if r["group"] == agent)
            seconds = _train_seconds(first)[: len(steps)]
            evals = [r["eval_summary"] for r in env_runs if r["group"] == agent]
            partition, whole = [], []  # (SAC's are None: one option, no partition)
            for e in filter(None, evals):
                if "eval/partition_score_whole_episode" in e:
                    partition.append(e["eval/partition_score"])
                    whole.append(e["eval/partition_score_whole_episode"])
                else:  # evaluated before the windowed score: its score is the whole episode's
                    whole.append(e.get("eval/partition_score"))
            partition, whole = ([x for x in v if x is not None] for v in (partition, whole))
            scored = [e for e in evals if e] if partition or whole else []
            versions = sorted({e.get("eval/partition_version", 1) for e in scored})
            eval_max = [
                e["eval/max_task_potential"] for e in evals if e and "eval/max_task_potential" in e
            ]
            final_return = float(np.nanmean(last_finite_mean(returns[agent][1], last)))
            out.setdefault(env, {})[agent] = {
                "seeds": vals.shape[0],
                "env_steps": int(steps[-1]),
                "final": float(np.nanmean(final)),
                "final_std": float(np.nanstd(final)),
                "steps_to_80": int(steps[hit[0]]) if hit.size else None,
                "seconds_to_80": float(seconds[hit[0]]) if hit.size else None,
                "partition": float(np.mean(partition)) if partition else None,
                "partition_whole": float(np.mean(whole)) if whole else None,
                "eval_max": float(np.mean(eval_max)) if eval_max else None,
                # The partition score's definitions among the runs (seqsoac_jax.evaluation).
                "partition_versions": versions,
                "final_return": final_return,
                "late_fifths": late_fifths(mean),
                "bound": bound,
            }
    return out


def physics_checks(runs: list[dict]) -> list[dict]:
    """Per (env, agent, other physics): eval max potential under the training physics and the
    other one, means over the runs' seeds; `holds` if the other is within SIMILAR of the bound."""
    groups: dict[tuple, list[tuple[float, float]]] = {}
    for r in runs:
        own = (r["eval_summary"] or {}).get("eval/max_task_potential")
        for physics, summary in r.get("eval_other_physics", {}).items():
            if own is not None and "eval/max_task_potential" in summary:
                key = (r["env"], r["group"], r["physics"], physics)
                groups.setdefault(key, []).append((own, summary["eval/max_task_potential"]))
    out = []
    for (env, agent, trained, other), pairs in sorted(groups.items()):
        own, then = np.mean(np.array(pairs), axis=0).tolist()
        bound = UPPER_BOUND.get(env, float("nan"))
        out.append({
            "env": env, "agent": agent, "trained": trained, "other": other, "runs": len(pairs),
            "own": own, "then": then, "holds": then >= own - SIMILAR * bound,
        })  # fmt: skip
    return out


def claims(table: dict[str, dict[str, dict]]) -> list[tuple[str, str, str]]:
    """(claim, verdict, evidence) for each of the thesis's Chapter 4 claims."""
    out = []

    def need(env, *agents):
        return env in table and all(a in table[env] for a in agents)

    agents = EXECUTION_MODELS
    pair = ("options-chain", "option-critic")  # the options agents, the chain first
    for env in ("bring_ball", "door"):
        claim = f"{env}: all agents reach similar asymptotic potential"
        if need(env, *agents):
            finals = {a: table[env][a]["final"] for a in agents}
            spread = max(finals.values()) - min(finals.values())
            ok = spread <= SIMILAR * table[env]["sac"]["bound"]
            ev = ", ".join(f"{a} {v:.1f}" for a, v in finals.items())
            verdict = _verdict(ok, *finals.values())
            evidence = f"final max potential {ev}; spread {spread:.1f}"
            best, bound = max(finals.values()), table[env]["sac"]["bound"]
            behind = [a for a in agents if finals[a] < best - SIMILAR * bound]
            # Behind the best and still rising at the end, its final too: no asymptote yet.
            rising = [
                (a, was, now)
                for a in behind
                for was, now in [table[env][a]["late_fifths"]]
                if now - was > SIMILAR * bound and finals[a] - was > SIMILAR * bound
            ]
            if verdict == "not reproduced" and behind and len(rising) == len(behind):
                verdict = "undetermined"
                evidence += "; still rising at the end: " + ", ".join(
                    f"{a} ({was:.1f} to {now:.1f} over the last two fifths of its training)"
                    for a, was, now in rising
                )
            if verdict != "undetermined" and all(
                table[env][a]["steps_to_80"] is None for a in agents
            ):
                # The thesis's asymptotes are the task solved (Section 4.2.5: "once again
                # indicating that our options-based reward formulation incentivizes the agent to
                # solve the composite task"); runs that all stop short of it compare no asymptote,
                # whether their finals are close or far apart.
                verdict = "undetermined"
                evidence += f"; no agent reached {THRESHOLD * 100:.0f} % of the bound"
            out.append((claim, verdict, evidence))
        else:
            out.append((claim, "not run", "needs all three agents"))
    claim = "door: the options agents learn faster than SAC"
    if need("door", *agents):
        t = {a: table["door"][a]["steps_to_80"] for a in agents}
        sac = t["sac"] if t["sac"] is not None else float("inf")
        ok = all(t[a] is not None and t[a] < sac for a in pair)
        evidence = f"env steps to 80 %: {_fmt_steps(t)}"
        verdict = _verdict(ok)
        if all(v is None for v in t.values()):
            # No agent got there: who learns faster is not yet told (as for the asymptotes).
            verdict = "undetermined"
            evidence += f"; no agent reached {THRESHOLD * 100:.0f} % of the bound"
        out.append((claim, verdict, evidence))
    else:
        out.append((claim, "not run", "needs all three agents on door"))
    # Section 4.1.5 on bring_ball's sample efficiency: "the Option-Critic architecture exhibits
    # the best performance, followed by the SAC and Options Chain agents showing a similar level".
    claim = "bring_ball: option-critic learns fastest, SAC and the chain alike"
    if need("bring_ball", *agents):
        t = {a: table["bring_ball"][a]["steps_to_80"] for a in agents}
        ran = {a: table["bring_ball"][a]["env_steps"] for a in agents}
        evidence = f"env steps to 80 %: {_fmt_steps(t)}"
        # An agent short of 80 % got there after its run's env steps, if at all: [ran, inf).
        low = {a: ran[a] if t[a] is None else t[a] for a in agents}
        high = {a: float("inf") if t[a] is None else t[a] for a in agents}
        chain, oc, sac = agents
        # Option-critic first by more than the factor that counts as alike, surely or possibly;
        # the chain and SAC alike within it surely, or surely not.
        first_surely = ALIKE * high[oc] < min(low[chain], low[sac])
        first_possibly = ALIKE * low[oc] < min(high[chain], high[sac])
        together = max(high[chain], high[sac]) <= ALIKE * min(low[chain], low[sac])
        apart = max(low[chain], low[sac]) > ALIKE * min(high[chain], high[sac])
        if first_surely and together:
            verdict = "reproduced"
        elif not first_possibly or apart:
            verdict = "not reproduced"
        else:  # a run too short to tell
            verdict = "undetermined"
            evidence += f"; not every agent reached {THRESHOLD * 100:.0f} % of the bound"
        out.append((claim, verdict, evidence))
    else:
        out.append((claim, "not run", "needs all three agents on bring_ball"))
    for env in ("bring_ball", "door"):
        for claim, key, name in (
            (f"{env}: the chain's option use is cleaner than option-critic's", "partition",
             "partition score"),
            (f"{env}: the chain's returns are higher than option-critic's", "final_return",
             "final episode return"),
        ):  # fmt: skip
            if need(env, *pair) and None not in (table[env][a][key] for a in pair):
                chain, oc = (table[env][a][key] for a in pair)
                verdict = _verdict(chain > oc, chain, oc)
                evidence = f"{name}: chain {chain:.3g}, OC {oc:.3g}"
                finals = [table[env][a]["final"] for a in pair]
                evals = [table[env][a]["eval_max"] for a in pair]
                limit = SIMILAR * table[env][pair[0]]["bound"]
                apart = abs(finals[0] - finals[1]) > limit
                # The score is the evaluation's: its episodes must be as far along too.
                evals_apart = None not in evals and abs(evals[0] - evals[1]) > limit
                versions = {v for a in pair for v in table[env][a].get("partition_versions", [])}
                if key == "partition" and len(versions) > 1 and verdict != "undetermined":
                    # Scores of two definitions (an evaluation before the score also counted
                    # the options ahead of the progress): evaluate the runs again.
                    verdict = "undetermined"
                    evidence += f"; scores of partition definitions {sorted(versions)}"
                elif key == "partition" and (apart or evals_apart) and verdict != "undetermined":
                    # An agent that stops early has fewer stages to go back from: the thesis
                    # compares option use "with comparable levels of proficiency" (Section 4.1).
                    verdict = "undetermined"
                    if apart:
                        evidence += (
                            f"; final potentials differ (chain {finals[0]:.1f}, OC {finals[1]:.1f})"
                        )
                    else:
                        evidence += (
                            f"; evaluation max potentials differ (chain {evals[0]:.1f}, "
                            f"OC {evals[1]:.1f})"
                        )
                out.append((claim, verdict, evidence))
            else:
                out.append((claim, "not run", "needs options-chain and option-critic runs"))
    return out


def _verdict(ok: bool, *evidence: float) -> str:
    if any(np.isnan(v) for v in evidence):
        return "undetermined"  # a NaN: no training episode finished in the chunks compared
    return "reproduced" if ok else "not reproduced"


def _fmt_steps(t: dict) -> str:
    return ", ".join(f"{a} {'never' if v is None else f'{v:,}'}" for a, v in t.items())


def markdown(
    table,
    claim_rows,
    sources: list[str],
    checks: list[dict] = (),
    shared: dict[str, dict] | None = None,
) -> str:
    lines = [
        "| env | agent | seeds | env steps | final max potential | steps to 80 % | wall-clock to "
        "80 % | partition score (whole episode) | final return | eval max potential |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for env, agents in table.items():
        for agent, r in agents.items():
            to80 = "never" if r["steps_to_80"] is None else f"{r['steps_to_80']:,}"
            sec = "—" if r["seconds_to_80"] is None else f"{r['seconds_to_80'] / 60:.1f} min"
            part = "—" if r["partition"] is None else f"{r['partition']:.2f}"
            if r.get("partition_whole") is not None:
                part += f" ({r['partition_whole']:.2f})"
            ev = "—" if r.get("eval_max") is None else f"{r['eval_max']:.1f}"
            final = f"{r['final']:.1f} ± {r['final_std']:.1f}" if np.isfinite(r["final"]) else "—"
            ret = f"{r['final_return']:.1f}" if np.isfinite(r["final_return"]) else "—"
            lines.append(
                f"| {env} | {agent} | {r['seeds']} | {r['env_steps']:,} | "
                f"{final} (of {r['bound']:g}) | {to80} | {sec} | {part} | {ret} | {ev} |"
            )
    lines += ["", "| claim of the thesis | verdict | evidence |", "| --- | --- | --- |"]
    lines += [f"| {c} | {v} | {e} |" for c, v, e in claim_rows]
    if checks:
        lines += [
            "",
            "| env | agent | trained under | evaluated under | eval max potential (trained "
            "physics) | eval max potential (other) | trained behaviour |",
            "| --- | --- | --- | --- | --- | --- | --- |",
        ]
        lines += [
            f"| {c['env']} | {c['agent']} | {c['trained']} | {c['other']} | {c['own']:.1f} | "
            f"{c['then']:.1f} | {'holds' if c['holds'] else 'does not hold'} |"
            for c in checks
        ]
    lines += ["", "Runs: " + ", ".join(f"`{os.path.basename(s.rstrip('/'))}`" for s in sources)]
    for env, common in sorted((shared or {}).items()):
        if common:  # overrides every run of the env has (`plot.label_groups`): not in labels
            settings = ", ".join(f"{k}={v}" for k, v in sorted(common.items()))
            lines[-1] += f"; every {env} run with {settings}"
    return "\n".join(lines) + "\n"


def main(argv=None) -> str:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+")
    p.add_argument(
        "--last", type=int, default=5, help="chunks with finished episodes averaged at the end"
    )
    p.add_argument("--out", default=None, help="write the Markdown here (default: print it)")
    a = p.parse_args(argv)
    runs = load_runs(a.runs)
    table = summarize(runs, a.last)
    text = markdown(table, claims(table), a.runs, physics_checks(runs), shared_by_env(runs))
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    print(text)
    return text


if __name__ == "__main__":
    main()
