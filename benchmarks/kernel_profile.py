"""Where a training chunk's device time goes, kernel by kernel, by the learner's named scopes.

    python -m benchmarks.kernel_profile --env bring_ball --physics fast --models exported_models \
        --num-envs 4096 --batch-size 4096 --agents options-chain sac --out DIR

For each agent, the training chunk the experiment commands run is compiled, warmed up, and
`--chunks` chunks are traced with `jax.profiler`. The trace's device planes (`ProfileData`) give
every kernel's duration and the HLO instruction that launched it; the compiled program's HLO text
gives that instruction's JAX op name, whose path holds the learner's named scopes (`rollout`,
`act`, `env_step`, `terminate`, `replay_insert`, `update`, `replay_sample`, `losses`,
`optimizer`; see `seqsoac_jax/train.py`). Prints milliseconds of device time per vectorised step
by scope path and the costliest kernels, and writes DIR/<agent>.json.gz (every kernel: name, HLO
instruction, op name, count, total ns) and DIR/<agent>.tgz (the raw trace and the program's HLO
text) for later reading. Nothing goes to results.jsonl: these are diagnoses, not figures.

Only a GPU trace has device planes; on a CPU the script says so and stops after the timing.
"""

from __future__ import annotations

import glob
import gzip
import json
import os
import re
import tarfile
import tempfile
import time
from collections import defaultdict

import jax
import jax.numpy as jnp

import envs
from benchmarks.learner_breakdown import learner_arguments
from benchmarks.record import device_name
from benchmarks.train_throughput import compiled_chunk

SCOPES = (
    "rollout",
    "act",
    "env_step",
    "terminate",
    "replay_insert",
    "update",
    "replay_sample",
    "losses",
    "targets",
    "optimizer",
)
_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=.*?metadata=\{[^}]*op_name=\"([^\"]*)\"")
_WRAPPED = re.compile(r"^[\w\-]+\((.*)\)$")


def op_names(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> JAX op name, from a compiled program's HLO text."""
    out = {}
    for line in hlo_text.splitlines():
        m = _INSTR.match(line)
        if m:
            out[m.group(1)] = m.group(2)
    return out


def scope_path(op_name: str) -> str:
    """The learner's scopes along a JAX op name ('update/losses', 'rollout/env_step', ...);
    '(backward)' is appended where the op comes from a transpose (a gradient)."""
    kept, backward = [], "transpose(" in op_name
    for part in op_name.split("/"):
        while (m := _WRAPPED.match(part)) is not None:
            part = m.group(1)
        if part in SCOPES and part not in kept:
            kept.append(part)
    path = "/".join(kept) or "(outside the scopes)"
    return path + (" (backward)" if backward and "losses" in kept else "")


def device_kernels(trace_dir: str) -> list[dict]:
    """Every device kernel event of the newest trace under `trace_dir`: name, hlo_op, ns."""
    from jax.profiler import ProfileData

    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.xplane.pb"), recursive=True))
    if not files:
        return []
    data = ProfileData.from_file(files[-1])
    events = []
    for plane in data.planes:
        if not plane.name.startswith("/device:"):
            continue
        for line in plane.lines:
            for ev in line.events:
                stats = dict(ev.stats)
                events.append(
                    {
                        "name": ev.name,
                        "hlo_op": str(stats.get("hlo_op", "")),
                        "hlo_module": str(stats.get("hlo_module", "")),
                        "ns": float(ev.duration_ns),
                        "line": line.name,
                    }
                )
    return events


def summarize(events: list[dict], names: dict[str, str], steps: int, top: int) -> dict:
    """Per-kernel totals, and ms per vectorised step by scope path."""
    kernels = defaultdict(lambda: {"count": 0, "ns": 0.0})
    for ev in events:
        k = (ev["name"], ev["hlo_op"], ev["hlo_module"], ev["line"])
        kernels[k]["count"] += 1
        kernels[k]["ns"] += ev["ns"]
    rows = []
    for (name, hlo_op, module, line), v in kernels.items():
        op = names.get(hlo_op, "")
        row = {"kernel": name, "hlo_op": hlo_op, "module": module, "line": line}
        rows.append({**row, "op_name": op, "scope": scope_path(op), **v})
    rows.sort(key=lambda r: -r["ns"])
    by_scope = defaultdict(float)
    for r in rows:
        by_scope[r["scope"]] += r["ns"]
    total = sum(by_scope.values())
    return {
        "steps": steps,
        "device_ms_per_step": total / 1e6 / steps,
        "scopes_ms_per_step": {k: v / 1e6 / steps for k, v in sorted(by_scope.items())},
        "kernels_per_step": sum(r["count"] for r in rows) / steps,
        "top": rows[:top],
        "kernels": rows,
    }


def profile_agent(env, env_name, agent_name, a) -> None:
    preset_name = a.preset if env_name != "switches" else "fast"
    ts, compiled, compile_s = compiled_chunk(
        env, env_name, agent_name, a.num_envs, a.batch_size, a.chunk_steps, preset_name
    )
    print(f"{agent_name}: compiled in {compile_s:.0f} s", flush=True)
    ts, _ = compiled(ts, jnp.int32(0))  # warm-up: fills the buffers so every option updates
    jax.block_until_ready(ts)
    with tempfile.TemporaryDirectory(prefix="trace_") as trace_dir:
        _trace_and_report(compiled, ts, trace_dir, agent_name, a)


def _trace_and_report(compiled, ts, trace_dir, agent_name, a) -> None:
    start = time.perf_counter()
    with jax.profiler.trace(trace_dir):
        for c in range(1, a.chunks + 1):
            ts, _ = compiled(ts, jnp.int32(c * a.chunk_steps))
        jax.block_until_ready(ts)
    wall = time.perf_counter() - start
    steps = a.chunks * a.chunk_steps
    print(
        f"{agent_name}: {1e3 * wall / steps:.2f} ms per vectorised step under the tracer "
        f"({steps * a.num_envs / wall:,.0f} env steps/s)",
        flush=True,
    )
    hlo = compiled.as_text()
    if a.out:  # the raw trace and the HLO text too, for reading elsewhere
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(trace_dir, "program.hlo.txt"), "w") as f:
            f.write(hlo)
        with tarfile.open(os.path.join(a.out, f"{agent_name}.tgz"), "w:gz") as tar:
            tar.add(trace_dir, arcname=agent_name)
    try:
        events = device_kernels(trace_dir)
    except Exception as e:  # the archive above still holds the trace
        print(f"{agent_name}: could not read the trace ({type(e).__name__}: {e})")
        return
    if not events:
        print(f"{agent_name}: the trace has no device planes (a CPU run): nothing to attribute")
        return
    s = summarize(events, op_names(hlo), steps, a.top)
    print(
        f"{agent_name}: {s['device_ms_per_step']:.2f} ms of kernels per vectorised step, "
        f"{s['kernels_per_step']:.0f} kernels"
    )
    for scope, ms in sorted(s["scopes_ms_per_step"].items(), key=lambda kv: -kv[1]):
        print(f"  {ms:8.3f} ms  {scope}")
    print("  costliest kernels (ms per vectorised step, launches per step):")
    for r in s["top"]:
        print(
            f"  {r['ns'] / 1e6 / steps:8.3f} ms {r['count'] / steps:6.1f}x  {r['scope']:<32} "
            f"{r['kernel'][:60]}  [{r['op_name'][-70:]}]"
        )
    if a.out:
        with gzip.open(os.path.join(a.out, f"{agent_name}.json.gz"), "wt") as f:
            json.dump({k: v for k, v in s.items() if k != "top"}, f)


def main(argv: list[str] | None = None) -> None:
    p = learner_arguments(__doc__.splitlines()[0])
    p.add_argument("--chunk-steps", type=int, default=50)
    p.add_argument("--chunks", type=int, default=2)
    p.add_argument("--preset", default="thesis")
    p.add_argument("--top", type=int, default=25)
    p.add_argument("--out", default=None, help="folder for the per-kernel JSON and HLO text")
    a = p.parse_args(argv)
    env = envs.make_simulated(a.env, a.physics, a.models)
    print(f"device: {device_name()}; {a.env} {a.physics}, {a.num_envs} envs", flush=True)
    for name in a.agents:
        profile_agent(env, a.env, name, a)


if __name__ == "__main__":
    main()
