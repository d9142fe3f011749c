"""Test-wide settings: CPU only, and a persistent compilation cache outside the repo."""

import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")
os.environ.setdefault("MUJOCO_GL", "osmesa")

import jax

_CACHE = os.environ.get(
    "SEQSOAC_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "seqsoac_jax", "xla")
)
jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
