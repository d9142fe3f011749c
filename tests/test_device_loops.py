"""seqsoac_jax.device_loops: the flag reaches XLA only when set before XLA starts."""

import os
import subprocess
import sys

import jax
import pytest

from seqsoac_jax import device_loops

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_refuses_once_xla_has_started(monkeypatch):
    jax.numpy.zeros(1).block_until_ready()  # a backend is up
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    with pytest.raises(RuntimeError, match="before the first computation"):
        device_loops.enable()
    assert os.environ["XLA_FLAGS"] == "--xla_cpu_enable_fast_math=false"


def test_sets_xla_flags_before_xla_starts_which_xla_accepts():
    script = (
        "import os\n"
        "from seqsoac_jax import device_loops\n"
        "flags = device_loops.enable()\n"
        "import jax\n"
        "n = jax.jit(lambda x: jax.lax.while_loop(lambda c: c < x, lambda c: c + 1, 0))(7)\n"
        "print(flags, '|', int(n))\n"
    )
    env = {
        **os.environ,
        "PYTHONPATH": ROOT,
        "JAX_PLATFORMS": "cpu",
        "XLA_FLAGS": "--xla_cpu_enable_fast_math=false --xla_gpu_enable_command_buffer=FUSION",
    }
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
    ).stdout.strip()
    flags, loops = out.split(" | ")
    assert flags.split() == ["--xla_cpu_enable_fast_math=false", device_loops.FLAG]
    assert loops == "7"


def test_the_commands_import_without_starting_xla_so_the_flag_can_follow():
    """The benchmarks' and experiments' modules start no backend at import, so their
    `--device-loops` (read after the imports) still reaches XLA."""
    script = (
        "import benchmarks.env_throughput, benchmarks.physics_sweep, experiments.common\n"
        "from jax._src import xla_bridge\n"
        "assert not xla_bridge.backends_are_initialized()\n"
        "from benchmarks.record import device_loops_suffix\n"
        "print(device_loops_suffix(True))\n"
    )
    env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": ""}
    out = subprocess.run(
        [sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    assert out[-1] == "+device-loops"
