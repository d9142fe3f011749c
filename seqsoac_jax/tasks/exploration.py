"""Count-based exploration bonus r⁺ = ξ / sqrt(N(φ(s'))) (Section 2.3.2, Eq. 2.16).

Hand-engineered features are discretised, each by its own binning (uniform, log-scale, angle), and
the bin indices are combined in mixed radix into one cell of a dense count table that lives on the
device. `count_and_bonus` adds a whole batch of visits with one scatter-add, so repeated cells in
one batch are all counted, and returns the bonus of each visit as if the batch's visits came one
at a time, with its own count included (the first visit of a cell earns ξ).

Values outside a binning's range fall into its first or last bin: the count still grows there, so
the bonus still decays, and no visit is lost.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp


@dataclasses.dataclass(frozen=True)
class UniformBins:
    """`num_bins` equal bins over [low, high]."""

    low: float
    high: float
    num_bins: int

    def __post_init__(self):
        if not self.high > self.low or self.num_bins < 1:
            raise ValueError(f"UniformBins needs high > low and num_bins >= 1, got {self}")

    def __call__(self, x: jax.Array) -> jax.Array:
        frac = (jnp.asarray(x, jnp.float32) - self.low) / (self.high - self.low)
        return jnp.clip(jnp.floor(frac * self.num_bins), 0, self.num_bins - 1).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class LogBins:
    """`num_bins` bins equal on a log scale of `base` over [low, high] (low > 0)."""

    low: float
    high: float
    num_bins: int
    base: float = 10.0

    def __post_init__(self):
        if not (self.high > self.low > 0) or self.num_bins < 1 or self.base <= 1:
            raise ValueError(f"LogBins needs high > low > 0, num_bins >= 1, base > 1, got {self}")

    def __call__(self, x: jax.Array) -> jax.Array:
        lo, hi = math.log(self.low, self.base), math.log(self.high, self.base)
        x = jnp.maximum(jnp.asarray(x, jnp.float32), 1e-30)
        frac = (jnp.log(x) / math.log(self.base) - lo) / (hi - lo)
        return jnp.clip(jnp.floor(frac * self.num_bins), 0, self.num_bins - 1).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class AngleBins:
    """Bins of `width` radians over (−π, π]; angles are wrapped first, bins are open on the left."""

    width: float

    def __post_init__(self):
        if not 0 < self.width <= 2 * math.pi:
            raise ValueError(f"AngleBins needs 0 < width <= 2π, got {self.width}")

    @property
    def num_bins(self) -> int:
        return math.ceil(2 * math.pi / self.width - 1e-9)

    def __call__(self, theta: jax.Array) -> jax.Array:
        theta = jnp.asarray(theta, jnp.float32)
        wrapped = jnp.pi - jnp.mod(jnp.pi - theta, 2 * jnp.pi)  # in (−π, π]
        idx = jnp.ceil((wrapped + jnp.pi) / self.width) - 1
        return jnp.clip(idx, 0, self.num_bins - 1).astype(jnp.int32)


Binning = UniformBins | LogBins | AngleBins


@dataclasses.dataclass(frozen=True)
class FeatureBins:
    """One binning per feature; `cell(features[..., F])` is the mixed-radix index of the bins."""

    binnings: tuple[Binning, ...]

    def __init__(self, binnings: Sequence[Binning]):
        if not binnings:
            raise ValueError("FeatureBins needs at least one binning")
        object.__setattr__(self, "binnings", tuple(binnings))

    @property
    def num_cells(self) -> int:
        return math.prod(b.num_bins for b in self.binnings)

    def cell(self, features: jax.Array) -> jax.Array:
        features = jnp.asarray(features)
        if features.shape[-1] != len(self.binnings):
            raise ValueError(
                f"expected {len(self.binnings)} features on the last axis, got {features.shape}"
            )
        idx = jnp.zeros(features.shape[:-1], jnp.int32)
        for k, b in enumerate(self.binnings):
            idx = idx * b.num_bins + b(features[..., k])
        return idx

    def zeros(self) -> jax.Array:
        """An empty dense count table (int32, one entry per cell)."""
        return jnp.zeros((self.num_cells,), jnp.int32)


def count_and_bonus(
    counts: jax.Array,
    cells: jax.Array,
    xi: float,
    mask: jax.Array | None = None,
    axis_name: str | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Add a batch of visits to `counts` and return (new counts, ξ / sqrt(N) of each visit).

    `cells` has any batch shape (the learner's: [E], one step of the envs); `mask` (same shape,
    optional) selects the visits that count, the others get a zero bonus. The batch's visits are
    counted as if they came one at a time, in row-major order (the thesis's one env): the k-th
    visit of a cell within the batch sees the count before the batch plus k, so m first visits
    of a cell earn ξ (1 + 1/√2 + ... + 1/√m), what one env would earn for them, not m ξ/√m.
    `axis_name` names the data-parallel shards (each holding a contiguous block of the envs)
    whose visits are counted together, a lower shard's first: for a 1-D `cells` the counts and
    bonuses are those of the unsharded batch.
    """
    cells = jnp.asarray(cells, jnp.int32)
    weight = jnp.ones(cells.shape, counts.dtype) if mask is None else mask.astype(counts.dtype)
    flat, w = cells.reshape(-1), weight.reshape(-1)
    increment = jnp.zeros_like(counts).at[flat].add(w)
    before = counts
    if axis_name is not None:  # the visits of lower shards come first
        every = jax.lax.all_gather(increment, axis_name)  # [S, C]
        lower = jnp.arange(every.shape[0]) < jax.lax.axis_index(axis_name)
        before = counts + jnp.where(lower[:, None], every, 0).sum(0)
        increment = every.sum(0)
    # Each visit's rank among the batch's visits of its cell, itself included: a cumulative sum
    # over the visits sorted by cell (stable: row-major order within a cell), less the sum
    # before its cell's first visit.
    order = jnp.argsort(flat, stable=True)
    sorted_cells, sorted_w = flat[order], w[order]
    total = jnp.cumsum(sorted_w)
    first = jnp.concatenate([jnp.ones((1,), bool), sorted_cells[1:] != sorted_cells[:-1]])
    offset = jax.lax.cummax(jnp.where(first, total - sorted_w, 0))
    rank = jnp.zeros_like(total).at[order].set(total - offset).reshape(cells.shape)
    n = before[cells] + rank
    bonus = jnp.where(weight > 0, xi / jnp.sqrt(jnp.maximum(n, 1).astype(jnp.float32)), 0.0)
    return counts + increment, bonus
