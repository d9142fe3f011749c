"""Keep XLA's loops on the GPU: command buffers (CUDA graphs) for `while` and `cond` as well.

By default XLA records runs of fusions and library calls as command buffers, but runs each
`lax.while_loop` from the host: every iteration's predicate is copied back to decide whether to
go on. MuJoCo's Newton solver and its early-exit line search (envs/mjx_linesearch.py) are such
loops, and under `vmap` they run to the batch's slowest env, so bring_ball's `fidelity` step
pays tens of those round trips. With WHILE and CONDITIONAL among the command buffer's kinds the
loop and its predicate stay on the device. FLAG names every kind it records, so it replaces
XLA's default list; it is the list that was measured (benchmarks/RESULTS.md): 1.22x `fidelity`'s
env steps/s at 16384 envs on one H200 (two processes, one after the other: the env step alone;
training under it is unmeasured), and 0.970x for `fast`, whose line search is a fixed scan, on
one H100.

XLA reads its flags once, when the first backend starts, so `enable()` must run before anything
touches a device; it refuses afterwards rather than do nothing. The CPU ignores the flag.
"""

from __future__ import annotations

import os

FLAG = "--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,WHILE,CONDITIONAL"


def enable() -> str:
    """Add FLAG to XLA_FLAGS (replacing any other command-buffer setting there: XLA takes the
    last) before JAX starts a backend; returns the resulting XLA_FLAGS."""
    from jax._src import xla_bridge

    flags = os.environ.get("XLA_FLAGS", "").split()
    buffers = [f for f in flags if f.startswith("--xla_gpu_enable_command_buffer")]
    if buffers and buffers[-1] == FLAG:
        return os.environ["XLA_FLAGS"]
    if xla_bridge.backends_are_initialized():
        raise RuntimeError(
            "device loops: XLA has started already and reads XLA_FLAGS only once; enable them "
            "before the first computation (or set XLA_FLAGS=" + FLAG + ")"
        )
    kept = [f for f in flags if not f.startswith("--xla_gpu_enable_command_buffer")]
    os.environ["XLA_FLAGS"] = " ".join([*kept, FLAG])
    return os.environ["XLA_FLAGS"]
