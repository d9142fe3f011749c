"""benchmarks/kernel_profile.py: the GPU-only attribution, checked on what a CPU can give it."""

from __future__ import annotations

import pytest

import envs
from benchmarks import kernel_profile as kp
from benchmarks.train_throughput import compiled_chunk

_OP_LOSSES = "jit(chunk)/vmap(vmap())/while/body/closed_call/update/losses/transpose(jvp(update))"
HLO = "\n".join(
    [
        "ENTRY %main.7 (p0: f32[4,8]) -> f32[4,8] {",
        "  %fusion.3 = f32[4,8]{1,0} fusion(f32[4,8]{1,0} %p0), kind=kLoop, "
        f'calls=%fused_computation.3, metadata={{op_name="{_OP_LOSSES}/dot_general" '
        'source_file="x.py"}',
        '  ROOT %custom-call.1 = f32[4,8]{1,0} custom-call(%fusion.3), custom_call_target="g", '
        'metadata={op_name="jit(chunk)/while/body/rollout/act/dot_general"}',
        "}",
    ]
)


def test_scope_paths_and_attribution():
    names = kp.op_names(HLO)
    assert set(names) == {"fusion.3", "custom-call.1"}
    assert kp.scope_path(names["fusion.3"]) == "update/losses (backward)"
    assert kp.scope_path(names["custom-call.1"]) == "rollout/act"
    assert kp.scope_path("jit(chunk)/vmap(vmap())/div") == "(outside the scopes)"
    events = [
        {"name": "gemm", "hlo_op": "custom-call.1", "hlo_module": "m", "ns": 3e6, "line": "s"},
        {"name": "gemm", "hlo_op": "custom-call.1", "hlo_module": "m", "ns": 1e6, "line": "s"},
        {"name": "loop", "hlo_op": "fusion.3", "hlo_module": "m", "ns": 2e6, "line": "s"},
        {"name": "memcpy", "hlo_op": "", "hlo_module": "", "ns": 4e6, "line": "s"},
    ]
    s = kp.summarize(events, names, steps=2, top=2)
    assert s["scopes_ms_per_step"] == pytest.approx(
        {"rollout/act": 2.0, "update/losses (backward)": 1.0, "(outside the scopes)": 2.0}
    )
    assert s["device_ms_per_step"] == pytest.approx(5.0)
    assert s["kernels_per_step"] == 2.0
    assert [r["kernel"] for r in s["top"]] == ["gemm", "memcpy"]


def test_the_learner_program_carries_its_scopes():
    """Every piece the profile reports is named in the compiled training chunk."""
    env = envs.make("switches")
    _, compiled, _ = compiled_chunk(env, "switches", "options-chain", 4, 8, 2, "fast")
    hlo = compiled.as_text()
    scopes = {kp.scope_path(op) for op in kp.op_names(hlo).values()}
    expected = {
        "rollout/act",
        "rollout/env_step",
        "rollout/terminate",
        "rollout/replay_insert",
        "update/replay_sample",
        "update/losses",
        "update/losses (backward)",
        "update/optimizer",
    }
    assert expected <= scopes, expected - scopes
