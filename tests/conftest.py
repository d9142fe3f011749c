"""Test-wide settings: CPU only, and a persistent compilation cache outside the repo."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "osmesa")

import jax
import pytest

from experiments.common import default_compile_cache

jax.config.update("jax_compilation_cache_dir", default_compile_cache())
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


@pytest.fixture
def require_offscreen_gl():
    """`require(mj_model)` skips the test where `mujoco.Renderer` cannot render offscreen (no
    libosmesa6 for MUJOCO_GL=osmesa, no EGL), so render tests fail only on their own errors."""
    import mujoco

    def require(mj_model):
        try:
            mujoco.Renderer(mj_model, 32, 32).close()
        except Exception as e:
            pytest.skip(f"no offscreen GL for mujoco.Renderer (MUJOCO_GL=osmesa/egl): {e}")

    return require


@pytest.fixture
def dot_precisions():
    """Counts of a function's matrix products at each precision, from its lowered StableHLO
    (traced, not compiled): `count(fn, *args, static_argnums=())`."""

    def count(fn, *args, static_argnums=()):
        text = jax.jit(fn, static_argnums=static_argnums).lower(*args).as_text()
        return {p: text.count(f"precision = [{p}") for p in ("DEFAULT", "HIGHEST")}

    return count
