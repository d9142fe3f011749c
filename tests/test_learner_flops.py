"""benchmarks/learner_flops.py: the counts scale with the work they claim to count."""

from __future__ import annotations

import pytest

import envs
from benchmarks import learner_flops


@pytest.fixture(scope="module")
def switches():
    return envs.make("switches")


def test_update_counts_grow_with_the_batch_and_the_options(switches):
    chain = {
        b: learner_flops.update_cost(switches, "switches", "options-chain", b, "fast")
        for b in (64, 128)
    }
    sac = learner_flops.update_cost(switches, "switches", "sac", 128, "fast")
    assert chain[64]["gflop"] > 0
    # Almost all of an update is per sample: twice the batch, about twice the arithmetic.
    assert 1.85 < chain[128]["gflop"] / chain[64]["gflop"] < 2.05
    # Five options, each with the next option's value and a termination network, against one.
    assert chain[128]["options"] == 5 and sac["options"] == 1
    assert chain[128]["gflop"] > 5 * sac["gflop"]


def test_brax_sac_count_is_per_sample_too():
    small, large = (learner_flops.brax_sac_cost(6, 3, b)["gflop"] for b in (256, 512))
    assert 1.85 < large / small < 2.05
