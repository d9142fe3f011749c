"""The thesis's figures from one or more run folders, as PNG with their data as CSV.

    python -m experiments.plot runs/bring_ball__options-chain__0__* runs/bring_ball__sac__0__* \
        --out figures/bring_ball

- max composite task potential over training, mean ± std over seeds, one line per agent
  (and per ablation: `label_groups`) (Figs. 4.2, 4.7): `max_task_potential.png/.csv`;
- the running episodes' max task potential so far, at each logged chunk (no thesis figure: it
  shows progress before the first 500-step episode ends): `running_max_task_potential.png/.csv`;
- return over training of the options agents (Figs. 4.3, 4.8): `episode_return.png/.csv`;
- option in use and composite task potential over a test episode (Figs. 4.4, 4.9):
  `option_use_<group>.png/.csv` (the agent, with the overrides of its own: `run_group`), from the
  run's `eval.npz`; under it (no thesis figure) the β
  of the option in use and the switch gain at each step, Q(s', ω') − Q(s', ω) for the chain and
  V_Ω(s') − Q(s', ω) for option-critic: terminating pays where the gain is positive.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import sys
import textwrap
import warnings
from collections import defaultdict

import numpy as np


def run_group(agent: str, overrides: dict) -> str:
    """The label a run's curves and table rows go under: its agent, with the config fields it
    overrode (`Run.agent_overrides` and `Run.env_overrides`), so that an ablation such as
    `--env-override count_xi=0` or `--override batch_size=512` is a line of its own."""
    if not overrides:
        return agent
    return f"{agent} ({', '.join(f'{k}={v}' for k, v in sorted(overrides.items()))})"


def load_run(run_dir: str) -> dict:
    with open(os.path.join(run_dir, "config.json")) as f:
        config = json.load(f)
    run_cfg = config.get("Run", {})
    rows = []
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        rows = [json.loads(line) for line in f if line.strip()]
    evaluation, summary = None, None
    if os.path.exists(os.path.join(run_dir, "eval.npz")):
        evaluation = dict(np.load(os.path.join(run_dir, "eval.npz")))
    if os.path.exists(os.path.join(run_dir, "eval.json")):
        with open(os.path.join(run_dir, "eval.json")) as f:
            summary = json.load(f)
    other = {}  # physics -> summary of `experiments.evaluate --physics NAME`
    for name in sorted(os.listdir(run_dir)):
        if name.startswith("eval_") and name.endswith(".json"):
            with open(os.path.join(run_dir, name)) as f:
                summary_other = json.load(f)
            if summary_other.get("eval/terminations", "sampled") != "sampled":
                continue  # an analysis of the terminations (experiments.evaluate), no physics check
            physics = summary_other.get("eval/physics") or name[len("eval_") : -len(".json")]
            other[physics] = summary_other
    return {
        "dir": run_dir,
        "agent": config["AgentConfig"]["execution"],
        # Where the run's settings left its preset and its env's defaults; `load_runs` sets
        # "group" and "shared" from them.
        "overrides": {**run_cfg.get("agent_overrides", {}), **run_cfg.get("env_overrides", {})},
        "layout": {k: config.get("TrainConfig", {}).get(k) for k in LAYOUT_FIELDS},
        "env": run_cfg.get("env", "?"),
        "physics": run_cfg.get("physics"),
        "option_reward": config["AgentConfig"].get("option_reward", "def7"),
        "rows": rows,
        "eval": evaluation,
        "eval_summary": summary,
        "eval_other_physics": other,
    }


_NONE = object()  # an override a run does not have
# TrainConfig fields that set the env steps a run logs at: no override, but runs that differ in
# them (a scaling comparison) are lines of their own, not one pool (`check_pooled`).
LAYOUT_FIELDS = ("num_envs", "chunk_steps")


def label_groups(runs: list[dict]) -> dict[str, dict]:
    """Give each run its "group" (`run_group`): its agent with the overrides that not all runs
    of its env share, and its num_envs and chunk_steps where those differ among them. The
    shared overrides (e.g. a replay size that every run of a reproduction set to fit the GPU)
    are a setting of the comparison, not an ablation: stored as each run's "shared" (for the
    figures' titles and the report) and returned per env (`shared_by_env`)."""
    for env in dict.fromkeys(r["env"] for r in runs):
        env_runs = [r for r in runs if r["env"] == env]
        first = env_runs[0]["overrides"]
        # Compared as values (1 == 1.0, [16] == [16]), as JSON gave them back.
        shared = {
            k: v
            for k, v in first.items()
            if all(r["overrides"].get(k, _NONE) == v for r in env_runs)
        }
        layout = [
            k for k in LAYOUT_FIELDS if len({r.get("layout", {}).get(k) for r in env_runs}) > 1
        ]
        for run in env_runs:
            own = {k: v for k, v in run["overrides"].items() if k not in shared}
            own.update({k: run.get("layout", {}).get(k) for k in layout})
            run["group"], run["shared"] = run_group(run["agent"], own), shared
    return shared_by_env(runs)


def return_axis_label(runs: list[dict]) -> str:
    """The return axis names what the options were paid: Def. 7 (Eq. 3.7), an ablation's scheme
    (`option_reward`), or each run's own where the runs differ, whose returns are then not
    comparable with one another."""
    schemes = sorted({r["option_reward"] for r in runs})  # load_run defaults older configs
    if len(schemes) > 1:
        return "episode return (each run's option_reward)"
    return "episode return (Def. 7)" if schemes == ["def7"] else f"episode return ({schemes[0]})"


def shared_by_env(runs: list[dict]) -> dict[str, dict]:
    """The overrides every run of an env shares, per env, as `label_groups` stored them."""
    return {r["env"]: r["shared"] for r in runs}


def load_runs(run_dirs: list[str]) -> list[dict]:
    """The runs that have logged a chunk (one stopped in its first chunk has not: skipped with a
    note); a clear error for a folder that is no run, or when none is left."""
    missing = [r for r in run_dirs if not os.path.exists(os.path.join(r, "metrics.jsonl"))]
    if missing:
        raise SystemExit(f"error: not run folders (no metrics.jsonl): {missing}")
    runs = [load_run(r) for r in run_dirs]
    empty = [r["dir"] for r in runs if not r["rows"]]
    if empty:
        print(f"skipped, no logged chunk yet: {empty}")
    runs = [r for r in runs if r["rows"]]
    if not runs:
        raise SystemExit("error: none of the runs has logged a chunk")
    label_groups(runs)
    check_pooled(runs)
    return runs


def check_pooled(runs: list[dict]) -> None:
    """Runs of one group (`label_groups`: same env, agent and overrides) pool their seeds into
    one curve, chunk by chunk (`curves`): a clear error where their chunks end at other env
    steps (runs of one num_envs and chunk_steps whose logs differ, e.g. one with a gap), since
    chunk k would mix two points of training; a note where one run is longer, since the pool
    ends where its shortest run does."""
    by_group = defaultdict(list)
    for run in runs:
        by_group[run["env"], run["group"]].append(run)
    for (env, group), members in by_group.items():
        if len(members) < 2:
            continue
        steps = [[r["env_steps"] for r in run["rows"]] for run in members]
        t = min(len(s) for s in steps)
        for run, s in zip(members[1:], steps[1:], strict=True):
            if s[:t] != steps[0][:t]:
                k = next(i for i in range(t) if s[i] != steps[0][i])
                raise SystemExit(
                    f"error: {env} / {group} pools runs whose logs differ at row {k}: env steps "
                    f"{steps[0][k]:,} in {members[0]['dir']}, {s[k]:,} in {run['dir']}; "
                    "plot or report them apart"
                )
        if any(len(s) != t for s in steps):
            ends = zip(members, steps, strict=True)
            lengths = ", ".join(f"{run['dir']}: {s[-1]:,}" for run, s in ends)
            print(
                f"note: {env} / {group} pools {len(members)} runs of unequal length ({lengths} "
                f"env steps); its curves and table end at the shortest, {steps[0][t - 1]:,}",
                file=sys.stderr,
            )


def curves(runs: list[dict], key: str) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """group (`run_group`) -> (env steps [T], values [seeds, T]) from the per-seed lists of
    `key`."""
    by_group = defaultdict(list)
    for run in runs:
        steps = np.array([r["env_steps"] for r in run["rows"]], np.float64)
        seeds = max(len(r.get(key + "/per_seed", [])) for r in run["rows"]) or 1
        # Rows without the key (logged before it existed, then resumed) count as NaN.
        vals = np.array(
            [r.get(key + "/per_seed", [np.nan] * seeds) for r in run["rows"]], np.float64
        )
        by_group[run["group"]].append((steps, vals.T))
    out = {}
    for group, parts in by_group.items():
        t = min(len(p[0]) for p in parts)
        out[group] = (parts[0][0][:t], np.concatenate([p[1][:, :t] for p in parts], axis=0))
    return out


def smooth(y: np.ndarray, k: int) -> np.ndarray:
    """Running mean over the last k finite points along the last axis; non-finite points (NaN:
    chunks in which no episode ended) stay NaN, so a run whose episodes end every few chunks is
    averaged over its last k logged episodes rather than over k chunks, most of them empty. The
    mean over seeds then takes the seeds logged in a chunk: all of them, as episodes end in step
    (every episode runs its time limit)."""
    if k <= 1:
        return y
    out = np.full(y.shape, np.nan)
    rows, outs = y.reshape(-1, y.shape[-1]), out.reshape(-1, y.shape[-1])
    for row, o in zip(rows, outs, strict=True):
        idx = np.flatnonzero(np.isfinite(row))
        sums = np.concatenate([[0.0], np.cumsum(row[idx], dtype=np.float64)])
        lo = np.maximum(np.arange(len(idx)) - k + 1, 0)
        o[idx] = (sums[1:] - sums[lo]) / (np.arange(1, len(idx) + 1) - lo)
    return out


def fitted_title(title: str, width: int = 60) -> str:
    """A title broken into lines of at most `width` characters, so that a run's settings (its
    overrides name the group) stay inside a 6-inch figure instead of running off its edges."""
    return "\n".join(textwrap.wrap(title, width))


def plot_curves(data, ylabel: str, title: str, path: str, smoothing: int, hline=None):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    with open(path + ".csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["agent", "env_steps", "mean", "std", "seeds"])
        for agent, (steps, vals) in sorted(data.items()):
            vals = smooth(vals, smoothing)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, std = np.nanmean(vals, 0), np.nanstd(vals, 0)
            # The line joins the chunks in which episodes ended (the others are NaN); a curve
            # of one logged episode is a point, which a line alone does not draw.
            logged = np.isfinite(mean)
            alone = logged.sum() < 2
            x, m, d = steps[logged], mean[logged], std[logged]
            ax.plot(x, m, label=agent, marker="o" if alone else None)
            ax.fill_between(x, m - d, m + d, alpha=0.25)
            for s, m, d in zip(steps, mean, std, strict=True):
                w.writerow([agent, int(s), f"{m:.6g}", f"{d:.6g}", vals.shape[0]])
    if not any(np.isfinite(vals).any() for _, vals in data.values()):
        # Per-episode figures exist only once an episode has ended (every episode runs its full
        # time limit): an empty figure says so rather than looking broken.
        ax.text(0.5, 0.5, "no training episode has ended yet", transform=ax.transAxes,
                ha="center", va="center", color="gray")  # fmt: skip
        print(f"{os.path.basename(path)}: no training episode has ended yet, so no curve")
    if hline is not None:
        ax.axhline(hline, color="gray", ls="--", lw=0.8, label="upper bound")
    ax.set_xlabel("env steps")
    ax.set_ylabel(ylabel)
    ax.set_title(fitted_title(title))
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path + ".png")
    plt.close(fig)


def plot_option_use(run: dict, path: str, seed: int = 0, episode: int = 0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ev = run["eval"]
    option = ev["option"][seed, :, episode]
    potential = ev["task_potential"][seed, :, episode]
    names = [str(n) for n in ev["option_names"]]
    t = np.arange(len(option))
    # β of the option in use and what terminating gains over continuing at the same state
    # (evaluations written before these were recorded have neither: one panel, as before).
    switch = run["agent"] != "sac" and "beta" in ev and "switch_gain" in ev
    beta = ev["beta"][seed, :, episode] if switch else None
    gain = ev["switch_gain"][seed, :, episode] if switch else None
    with open(path + ".csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["step", "option", "option_name", "task_potential"] + ["beta", "switch_gain"] * switch
        )
        for i in t:
            row = [int(i), int(option[i]), names[int(option[i])], f"{potential[i]:.6g}"]
            w.writerow(row + ([f"{beta[i]:.6g}", f"{gain[i]:.6g}"] if switch else []))
    if switch:
        fig, (ax, ax3) = plt.subplots(
            2, 1, figsize=(7, 5.5), dpi=100, sharex=True, height_ratios=(3, 2)
        )
    else:
        fig, ax = plt.subplots(figsize=(7, 3.5), dpi=100)
    ax.step(t, option, where="post", color="tab:blue")
    ax.set_yticks(range(len(names)), names)
    ax.set_xlabel("step")
    ax.set_ylabel("option in use", color="tab:blue")
    ax2 = ax.twinx()
    ax2.plot(t, potential, color="tab:red")
    ax2.set_ylabel("composite task potential", color="tab:red")
    ax.set_title(fitted_title(f"{run['env']} / {run['group']}: option use over a test episode"))
    if switch:
        ax.set_xlabel("")
        ax3.plot(t, beta, color="tab:blue", lw=0.8)
        ax3.set_ylim(0, 1)
        ax3.set_ylabel("β of the option", color="tab:blue")
        ax3.set_xlabel("step")
        ax4 = ax3.twinx()
        ax4.plot(t, gain, color="tab:green", lw=0.8)
        ax4.axhline(0, color="gray", lw=0.5)
        ax4.set_ylabel("switch gain", color="tab:green")
    fig.tight_layout()
    fig.savefig(path + ".png")
    plt.close(fig)


UPPER_BOUND = {"bring_ball": 125.0, "door": 125.0, "switches": 3.0}


def main(argv=None):
    p = argparse.ArgumentParser(description="The thesis's figures from run folders.")
    p.add_argument("runs", nargs="+")
    p.add_argument("--out", default=None, help="output folder (default: <first run>/figures)")
    p.add_argument(
        "--smoothing",
        type=int,
        default=5,
        help="running-mean window in logged points (chunks in which episodes ended)",
    )
    a = p.parse_args(argv)
    runs = load_runs(a.runs)
    envs_given = sorted({r["env"] for r in runs})
    if len(envs_given) > 1:  # one figure's curves share an env's bound and title
        raise SystemExit(f"error: plot the runs of one env at a time, got {envs_given}")
    out = a.out or os.path.join(a.runs[0], "figures")
    os.makedirs(out, exist_ok=True)
    env = runs[0]["env"]
    # The settings every run shares, named once in the titles: `label_groups`.
    setting = run_group(env, runs[0]["shared"])
    plot_curves(
        curves(runs, "train/max_task_potential"),
        "max composite task potential per episode",
        f"{setting}: max task potential (mean ± std over seeds)",
        os.path.join(out, "max_task_potential"),
        a.smoothing,
        hline=UPPER_BOUND.get(env),
    )
    if any("train/running_max_task_potential/per_seed" in r["rows"][-1] for r in runs):
        plot_curves(
            curves(runs, "train/running_max_task_potential"),
            "max composite task potential so far",
            f"{setting}: running episodes' max task potential",
            os.path.join(out, "running_max_task_potential"),
            1,
            hline=UPPER_BOUND.get(env),
        )
    options_runs = [r for r in runs if r["agent"] != "sac"]
    if options_runs:
        plot_curves(
            curves(options_runs, "train/episode_return"),
            return_axis_label(options_runs),
            f"{setting}: return of the options agents",
            os.path.join(out, "episode_return"),
            a.smoothing,
        )
    seen = set()
    for run in runs:
        if run["eval"] is not None and run["group"] not in seen:
            seen.add(run["group"])
            name = re.sub(r"[^\w.=-]+", "_", run["group"]).strip("_")
            plot_option_use(run, os.path.join(out, f"option_use_{name}"))
    print(f"figures in {out}: {sorted(os.listdir(out))}")
    return out


if __name__ == "__main__":
    main()
