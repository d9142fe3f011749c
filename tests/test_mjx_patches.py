"""envs/small_linalg.py's unrolled factor and solves equal LAPACK's, and MJX's physics step comes
out the same with and without envs/mjx_small_cholesky.py and envs/mjx_linesearch.py (bring_ball's
`fast` model, in contact)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from mujoco import mjx

from envs import mjx_small_cholesky as small
from envs import small_linalg
from envs.bring_ball import BringBall


def test_unrolled_cholesky_matches_lapack():
    rng = np.random.default_rng(0)
    for n in (1, 4, 11, 17):
        b = rng.normal(size=(8, n, n))
        a = jnp.asarray(b @ np.swapaxes(b, 1, 2) + n * np.eye(n), jnp.float32)
        rhs = jnp.asarray(rng.normal(size=(8, n)), jnp.float32)
        c = jax.vmap(small_linalg.cholesky_upper)(a)
        ref = jax.vmap(lambda x: jax.scipy.linalg.cho_factor(x, lower=False)[0])(a)
        np.testing.assert_allclose(np.triu(c), np.triu(ref), rtol=1e-4, atol=1e-4)
        np.testing.assert_array_equal(np.tril(c, -1), 0.0)
        x = jax.vmap(small_linalg.cho_solve_upper)(c, rhs)
        np.testing.assert_allclose(
            x, np.linalg.solve(a, rhs[..., None])[..., 0], rtol=1e-3, atol=1e-4
        )


def test_physics_step_is_unchanged():
    env = BringBall(physics="fast")
    m = env.mjx_model
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    start = jax.jit(jax.vmap(env.reset))(keys).data  # the ball rests on the floor
    start = start.replace(ctrl=jnp.ones_like(start.ctrl))  # arm and gripper pushed
    step = lambda: jax.jit(jax.vmap(lambda d: mjx.step(m, d)))  # noqa: E731 (traced anew)
    try:
        assert small.install(True)
        patched = step()(start)
    finally:
        small.uninstall()
    original = step()(start)
    for field in ("qacc", "qvel", "qpos"):
        np.testing.assert_allclose(
            getattr(patched, field), getattr(original, field), rtol=1e-3, atol=1e-3
        )
    assert int(original._impl.efc_J.any(-1).sum()) > 0  # the solver had constraint rows
    assert float(jnp.abs(original.qacc).max()) > 0


def test_early_exit_linesearch_is_the_scan_without_its_no_ops():
    """envs/mjx_linesearch.py: under vmap, the while loop gives MJX's scan's values bit for bit,
    both for a toy loop (stopping early, at once, and at max_iter) and for the physics step."""
    from mujoco.mjx._src import solver

    from envs import mjx_linesearch

    assert mjx_linesearch.install()
    cond = lambda c: c[0] < c[1]  # noqa: E731
    body = lambda c: (c[0] + 1.5, c[1], c[2] + 1)  # noqa: E731 (c[2] counts the bodies run)
    init = (jnp.zeros(4), jnp.array([0.0, 2.0, 7.0, 100.0]), jnp.zeros(4, jnp.int32))

    def looped(mode):
        with mjx_linesearch.mode(mode):
            return jax.jit(jax.vmap(lambda c: solver._while_loop_scan(cond, body, c, 10)))(init)

    def whiles(mode):  # the mode really switches the loop: the while path adds a while
        with mjx_linesearch.mode(mode):
            f = jax.vmap(lambda c: solver._while_loop_scan(cond, body, c, 10))
            return str(jax.make_jaxpr(f)(init)).count("while[")

    assert whiles("while") == whiles("scan") + 1
    scan, loop = looped("scan"), looped("while")
    np.testing.assert_array_equal(loop[2], [0, 2, 5, 10])
    for a, b in zip(scan, loop, strict=True):
        np.testing.assert_array_equal(a, b)

    env = BringBall(physics="fast")
    m = env.mjx_model
    start = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(1), 8)).data
    start = start.replace(ctrl=-jnp.ones_like(start.ctrl))

    def stepped(mode):
        with mjx_linesearch.mode(mode):
            return jax.jit(jax.vmap(lambda d: mjx.step(m, mjx.step(m, d))))(start)

    scan, loop = stepped("scan"), stepped("while")
    for field in ("qacc", "qvel", "qpos"):
        np.testing.assert_array_equal(getattr(loop, field), getattr(scan, field))
    assert int(scan._impl.efc_J.any(-1).sum()) > 0  # the solver had constraint rows
    with pytest.raises(ValueError, match="line-search mode"):
        with mjx_linesearch.mode("bisect"):
            pass


def test_linesearch_mode_is_per_thread():
    """A thread inside `mode("while")` leaves another thread's traces on MJX's scan."""
    import threading

    from envs import mjx_linesearch

    inside, release, seen = threading.Event(), threading.Event(), {}

    def holder():
        with mjx_linesearch.mode("while"):
            seen["holder"] = mjx_linesearch.current()
            inside.set()
            release.wait(10)

    t = threading.Thread(target=holder)
    t.start()
    assert inside.wait(10)
    seen["other"] = mjx_linesearch.current()
    release.set()
    t.join()
    assert seen == {"holder": "while", "other": "scan"}
    assert mjx_linesearch.current() == "scan"
