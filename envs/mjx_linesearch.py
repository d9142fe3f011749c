"""Let MJX's line search stop once every env of the batch has converged, not after all iterations.

MJX runs the Newton solver's line search (`solver._linesearch`) as `_while_loop_scan`: a `scan`
of `ls_iterations` steps whose body is a `lax.cond` on "not yet converged". The scan keeps it
reverse-mode differentiable. Under `vmap`, though, the predicate is batched, so the `cond` turns
into a `select` that evaluates the body every time: each Newton iteration pays all
`ls_iterations` line-search steps, whatever the envs needed. With dm_control's and robosuite's
50 line-search iterations that is most of the step: MJX needs about 5 on average in float32
(bring_ball `fidelity`, random actions, 16 envs: mean 5.5, but about 1 in 5 searches bisect to
float32's resolution, 24-25 steps, and a few reach 30).

`mode("while")`, active while a physics step is traced, makes that loop a `lax.while_loop` on
the same predicate: under `vmap` it runs until the slowest env of the batch has converged (its
converged envs repeat a step whose result is discarded, as the scan's no-op branch would keep
it). The same values, bit for bit; no reverse-mode gradient through the solver (nothing here
differentiates the physics). On the 2-core CPU, bring_ball `fidelity` at 64 envs ran about 2x
the env steps/s (benchmarks/RESULTS.md, 2026-12-15 afternoon). A GPU pays a host round trip
per loop iteration for the predicate, so each physics config names its mode (`linesearch`),
and `benchmarks/physics_sweep.py` times both (`+while-ls`, `+scan-ls`).

`mode()` installs the wrapper of `_while_loop_scan` on first use. The mode is read when MJX's
solver is traced, and is no part of any jit cache key: set it inside the function that is
traced (as the envs' steps do), never around a call of an already jitted one. It is held per
thread (JAX traces in the calling thread), so two threads tracing different configs at once do
not see each other's. A `while_loop`
has no reverse-mode derivative: a trainer that differentiates through the physics (Brax's APG,
say) needs a `scan` config.
"""

from __future__ import annotations

import contextlib
import threading
import warnings

import jax

MODES = ("scan", "while")
_state = threading.local()


def current() -> str:
    """The line-search mode this thread traces MJX's solver with ("scan" outside any `mode`)."""
    return getattr(_state, "mode", "scan")


def install() -> bool:
    """Route MJX's line-search loop through `mode`'s choice; returns whether that is possible."""
    from mujoco.mjx._src import solver

    if getattr(solver, "_seqsoac_linesearch", False):
        return True
    original = getattr(solver, "_while_loop_scan", None)
    if original is None:
        warnings.warn("mjx's solver._while_loop_scan not found: line search as MJX's", stacklevel=2)
        return False

    def loop(cond_fun, body_fun, init_val, max_iter):
        if current() == "scan":
            return original(cond_fun, body_fun, init_val, max_iter)
        # At most max_iter bodies while cond_fun holds: what the scan computes, without its no-ops.
        out, _ = jax.lax.while_loop(
            lambda c: (c[1] < max_iter) & cond_fun(c[0]),
            lambda c: (body_fun(c[0]), c[1] + 1),
            (init_val, 0),
        )
        return out

    solver._while_loop_scan = loop
    solver._seqsoac_linesearch = True
    return True


def check_mode(name: str, owner: str = "line search") -> str:
    """`name` if it is one of `MODES`; a ValueError naming `owner` and the valid ones otherwise."""
    if name not in MODES:
        raise ValueError(f"{owner}: unknown line-search mode {name!r}; valid: {MODES}")
    return name


@contextlib.contextmanager
def mode(name: str):
    """Trace the MJX solver calls made inside the block with the line search as `name`."""
    check_mode(name)
    if not install():
        yield
        return
    before, _state.mode = current(), name
    try:
        yield
    finally:
        _state.mode = before
