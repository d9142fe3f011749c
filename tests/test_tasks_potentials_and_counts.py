"""Eq. (4.1) in its DM Control reading and the count-based bonus of Eq. (2.16)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from dm_control.utils import rewards as dm_rewards

from seqsoac_jax.tasks import (
    AngleBins,
    FeatureBins,
    LogBins,
    UniformBins,
    count_and_bonus,
    tolerance_potential,
)


def test_tolerance_potential_matches_dm_control_and_stays_positive():
    d = np.linspace(0.0, 3.0, 301)
    ours = np.asarray(tolerance_potential(d, scale=0.8, multiplier=25.0))
    ref = 25.0 * dm_rewards.tolerance(
        d, bounds=(0, 0), margin=0.8, value_at_margin=0.05, sigmoid="tanh_squared"
    )
    np.testing.assert_allclose(ours, ref, rtol=1e-5, atol=1e-6)
    assert float(tolerance_potential(0.0, 0.8)) == pytest.approx(1.0)
    assert float(tolerance_potential(0.8, 0.8)) == pytest.approx(0.05, rel=1e-5)
    # Past the point where the printed Eq. (4.1) turns NaN, and far beyond: still > 0, decreasing.
    far = np.asarray(tolerance_potential(np.array([0.83, 1.0, 5.0, 15.0]), 0.8))
    assert np.all(far > 0) and np.all(np.diff(far) < 0)
    with pytest.raises(ValueError, match="scale"):
        tolerance_potential(1.0, 0.0)


def test_log_bins_cover_the_thesis_range():
    bins = LogBins(0.01, 0.1, 20, base=10)
    x = jnp.array([0.001, 0.01, 0.0101, 10**-1.975, 10**-1.949, 0.0999, 0.1, 3.0])
    np.testing.assert_array_equal(bins(x), [0, 0, 0, 0, 1, 19, 19, 19])


def test_uniform_bins():
    bins = UniformBins(0.0, 0.08, 10)
    np.testing.assert_array_equal(
        bins(jnp.array([-1.0, 0.0, 0.0079, 0.0081, 0.079, 0.5])), [0, 0, 0, 1, 9, 9]
    )


def test_angle_bins_wrap_and_are_open_on_the_left():
    bins = AngleBins(math.radians(10))
    assert bins.num_bins == 36
    x = jnp.array([math.pi, -math.pi, -math.pi + 0.01, 0.05, -0.05, 3 * math.pi - 0.01])
    np.testing.assert_array_equal(bins(x), [35, 35, 0, 18, 17, 35])


def test_feature_bins_are_mixed_radix():
    fb = FeatureBins([UniformBins(0, 1, 4), UniformBins(0, 1, 3)])
    assert fb.num_cells == 12
    np.testing.assert_array_equal(
        fb.cell(jnp.array([[0.0, 0.0], [0.99, 0.99], [0.3, 0.5]])), [0, 11, 4]
    )
    with pytest.raises(ValueError, match="2 features"):
        fb.cell(jnp.zeros((5, 3)))


def test_count_table_counts_every_visit_including_repeats_in_one_batch():
    """Repeats in one batch count as if they came one at a time, in row-major order."""
    counts = jnp.zeros(6, jnp.int32)
    cells = jnp.array([2, 5, 2, 0, 2])
    counts, bonus = jax.jit(count_and_bonus, static_argnums=2)(counts, cells, 10.0)
    np.testing.assert_array_equal(counts, [1, 0, 3, 0, 0, 1])
    r2, r3 = 10 / math.sqrt(2), 10 / math.sqrt(3)
    np.testing.assert_allclose(bonus, [10.0, 10.0, r2, 10.0, r3], rtol=1e-6)
    counts, bonus = count_and_bonus(counts, jnp.array([[2, 1], [1, 1]]), 10.0)
    np.testing.assert_array_equal(counts, [1, 3, 4, 0, 0, 1])
    np.testing.assert_allclose(bonus, [[5.0, 10.0], [r2, r3]], rtol=1e-6)


def test_a_batch_of_visits_earns_what_one_env_visiting_in_turn_earns():
    cells = jax.random.randint(jax.random.PRNGKey(0), (64,), 0, 5)
    mask = jax.random.bernoulli(jax.random.PRNGKey(1), 0.7, (64,))
    start = jnp.array([0, 3, 1, 0, 7], jnp.int32)
    counts, bonus = count_and_bonus(start, cells, 2.0, mask)
    one, turns = start, []
    for c, m in zip(cells, mask, strict=True):
        one, b = count_and_bonus(one, c[None], 2.0, m[None])
        turns.append(b[0])
    np.testing.assert_array_equal(counts, one)
    np.testing.assert_allclose(bonus, turns, rtol=1e-6)


def test_sharded_visits_count_as_the_unsharded_batch():
    """Over shards holding contiguous blocks of the envs, the lower shard's visits first."""
    cells = jnp.array([1, 1, 0, 1, 1, 2, 1, 0])
    start = jnp.array([0, 2, 0], jnp.int32)
    counts, bonus = count_and_bonus(start, cells, 10.0)
    sharded = jax.vmap(
        lambda c: count_and_bonus(start, c, 10.0, axis_name="shards"), axis_name="shards"
    )
    s_counts, s_bonus = sharded(cells.reshape(4, 2))
    np.testing.assert_array_equal(s_counts, jnp.broadcast_to(counts, (4, 3)))
    np.testing.assert_allclose(s_bonus.reshape(-1), bonus, rtol=1e-6)


def test_count_mask_skips_visits():
    counts, bonus = count_and_bonus(
        jnp.zeros(3, jnp.int32), jnp.array([1, 1, 2]), 2.0, mask=jnp.array([True, False, True])
    )
    np.testing.assert_array_equal(counts, [0, 1, 1])
    np.testing.assert_allclose(bonus, [2.0, 0.0, 2.0])


def test_bad_binnings_are_rejected():
    with pytest.raises(ValueError):
        LogBins(0.0, 0.1, 20)
    with pytest.raises(ValueError):
        UniformBins(1.0, 0.0, 5)
    with pytest.raises(ValueError):
        AngleBins(0.0)
