"""Data-parallel training: 4 simulated host devices give the single-device program's numbers."""

import json
import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_sharded_program_matches_single_device_program():
    out = subprocess.run(
        [sys.executable, os.path.join(ROOT, "tests", "sharded_run.py")],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": ROOT},
        timeout=900,
        check=False,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["devices"] == 4
    assert r["updates"] > 0 and r["moved"] > 1e-4  # the run really trained
    assert r["param_diff"] <= 1e-5 * max(1.0, r["param_scale"])
    assert r["replica_spread"] == 0.0  # parameters identical on every device
    assert r["episodes"] > 0  # the last chunk (steps 16-23) ends an episode in every env
    assert r["episodes_equal"] and r["env_obs_diff"] <= 1e-5
    assert r["shard_obs_differ"]  # shards run different envs
