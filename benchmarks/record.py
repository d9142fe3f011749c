"""One JSON line per measured figure in benchmarks/results.jsonl, with device, date and commit."""

from __future__ import annotations

import datetime
import json
import os
import platform
import subprocess

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results.jsonl")


DEVICE_LOOPS_HELP = "keep XLA's loops on the GPU (seqsoac_jax.device_loops): a process of its own"


def device_loops_suffix(on: bool) -> str:
    """Turn on seqsoac_jax.device_loops where asked (before any device is touched); the suffix
    that names it in a figure's config ("+device-loops"), or ""."""
    if not on:
        return ""
    from seqsoac_jax import device_loops

    device_loops.enable()
    return "+device-loops"


def device_name() -> str:
    """The GPU's name from the driver, or the CPU model and core count."""
    import jax

    dev = jax.devices()[0]
    if dev.platform != "cpu":
        return dev.device_kind
    return cpu_name()


def cpu_name() -> str:
    """The CPU model and core count (for figures of CPU simulators)."""
    model = platform.processor() or "CPU"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores"


def git_commit() -> str:
    """`$SEQSOAC_COMMIT` where set (a copied tree's git metadata may be stale), else git's HEAD."""
    if os.environ.get("SEQSOAC_COMMIT"):
        return os.environ["SEQSOAC_COMMIT"]
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
            cwd=os.path.dirname(RESULTS),
        )
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_row(row: dict, path=None) -> dict:
    """Append one figure's row to `path` (default `$SEQSOAC_RESULTS`, else results.jsonl), with
    the XLA_FLAGS it ran under where set (compiler flags change a figure); returns the row."""
    if os.environ.get("XLA_FLAGS"):
        row = {**row, "xla_flags": os.environ["XLA_FLAGS"]}
    with open(path or os.environ.get("SEQSOAC_RESULTS", RESULTS), "a") as f:
        f.write(json.dumps(row) + "\n")
    return row


def append_result(benchmark, env, config, num_envs, value, unit, device, extra=None, path=None):
    row = {
        "benchmark": benchmark,
        "env": env,
        "config": config,
        "num_envs": int(num_envs),
        "value": float(value),
        "unit": unit,
        "device": device,
        "date": datetime.date.today().isoformat(),
        "commit": git_commit(),
    }
    if extra:
        row.update(extra)
    return write_row(row, path)
