"""Sequential tasks from potentials and gates: the subtask-focused reward formulation (Section 3.3).

A task is an ordered sequence of stages, one per subtask (and per option). Each stage is either a
`Potential` (Def. 1: bounded, continuous, positive) or a `Gate` (Def. 2: binary). From them come

- the composite task potential (Def. 5),
- its decomposition into one reward per subtask (Def. 6), whose sum telescopes to the change of
  the composite potential, and
- the reward of acting under one option (Def. 7): that option's subtask reward plus every other
  subtask's losses, never their gains.

Every function here is pure `jnp` over a state pytree: stage functions are evaluated once per
state, the algebra is a handful of static masks, and the option index may be a traced, batched
integer, so the whole thing compiles into an environment step and vmaps over thousands of envs.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

StateFn = Callable[[Any], jax.Array]


@dataclasses.dataclass(frozen=True)
class Potential:
    """A bounded, continuous, positive function of state (Def. 1).

    Positivity and boundedness are the caller's contract (e.g. `tolerance_potential`); they are not
    checked at trace time. `fn` maps one (unbatched) state pytree to a scalar.
    """

    fn: StateFn
    name: str


@dataclasses.dataclass(frozen=True)
class Gate:
    """A binary function of state (Def. 2). `fn` may return bool or 0/1; it is read as float 0/1."""

    fn: StateFn
    name: str


Stage = Potential | Gate


class SequentialTask:
    """An ordered sequence of potentials and gates (Defs. 5-7).

    Construction validates the spec and raises `ValueError` that names the offending stages for:
    an empty sequence, an object that is neither `Potential` nor `Gate`, two consecutive gates
    (Assumption 2: without it the decomposition of Def. 6 does not telescope), and duplicate names
    (names key metrics and options).

    Assumption 1 (every pair of gates is congruent: their feasible sets intersect, Def. 4) is a
    property of the state space, not of the spec, and cannot be checked statically. Under an
    incongruent pair the potentials behind the later gate are unreachable (Scenario 2, Eq. 3.3).
    `incongruent_gate_pairs` / `check_congruent_gates` test it empirically on sample states: a
    pair jointly open in some sample is proven congruent; a pair never jointly open is reported
    (which is evidence, not proof, of incongruence: the samples may just have missed the overlap).
    """

    def __init__(self, stages: Sequence[Stage]):
        stages = tuple(stages)
        if not stages:
            raise ValueError("SequentialTask needs at least one stage; got an empty sequence.")
        bad = [
            f"stage {i} ({type(s).__name__})"
            for i, s in enumerate(stages)
            if not isinstance(s, Potential | Gate)
        ]
        if bad:
            raise ValueError(
                "every stage must be a Potential or a Gate; these are neither: " + ", ".join(bad)
            )
        consecutive = [
            f"{a.name!r} (stage {i}) -> {b.name!r} (stage {i + 1})"
            for i, (a, b) in enumerate(itertools.pairwise(stages))
            if isinstance(a, Gate) and isinstance(b, Gate)
        ]
        if consecutive:
            raise ValueError(
                "consecutive gates break Assumption 2 (no two gating functions in a row): "
                + "; ".join(consecutive)
            )
        names = [s.name for s in stages]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"stage names must be unique; repeated: {', '.join(map(repr, dupes))}")

        self.stages = stages
        self.names = tuple(names)
        n = len(stages)
        self.is_gate = np.array([isinstance(s, Gate) for s in stages])
        # block[i, k] = 1 when stage k is one of the potentials right after gate i (the inner
        # while-loop of Def. 6): a change of gate i's combined value is paid at their old values.
        block = np.zeros((n, n), np.float32)
        for i in np.flatnonzero(self.is_gate):
            k = i + 1
            while k < n and not self.is_gate[k]:
                block[i, k] = 1.0
                k += 1
        self._block = block
        # A gate in last place is rewarded with the change of the combined gate itself.
        self._last_gate = np.zeros(n, np.float32)
        if self.is_gate[-1]:
            self._last_gate[-1] = 1.0

    @property
    def num_stages(self) -> int:
        return len(self.stages)

    def __repr__(self) -> str:
        kinds = ", ".join(f"{type(s).__name__}({s.name!r})" for s in self.stages)
        return f"SequentialTask([{kinds}])"

    # --- evaluation -----------------------------------------------------------------------------

    def stage_values(self, s: Any) -> jax.Array:
        """Each stage's value at one state, shape [N]: potentials as they are, gates as 0.0/1.0."""
        vals = []
        for stage in self.stages:
            v = jnp.asarray(stage.fn(s))
            if isinstance(stage, Gate):
                v = (v > 0.5) if v.dtype != jnp.bool_ else v
            vals.append(v.astype(jnp.float32))
        return jnp.stack(vals)

    def _combined_gates(self, v: jax.Array) -> tuple[jax.Array, jax.Array]:
        """Products of the gates up to each stage: exclusive (j < i) and inclusive (j <= i)."""
        inclusive = jnp.cumprod(jnp.where(self.is_gate, v, 1.0))
        exclusive = jnp.concatenate([jnp.ones((1,), v.dtype), inclusive[:-1]])
        return exclusive, inclusive

    def potential_from_values(self, v: jax.Array) -> jax.Array:
        """Def. 5 on precomputed stage values: Φ_N, then Φ_i + Φ or g_i · Φ back to the front."""
        phi = v[-1]
        for i in range(self.num_stages - 2, -1, -1):
            phi = v[i] * phi if self.is_gate[i] else v[i] + phi
        return phi

    def potential(self, s: Any) -> jax.Array:
        """The composite task potential Φ_task(s) (Def. 5)."""
        return self.potential_from_values(self.stage_values(s))

    def subtask_rewards_from_values(self, v: jax.Array, v_next: jax.Array) -> jax.Array:
        """Def. 6 on precomputed stage values of s and s'; shape [N]."""
        _, incl = self._combined_gates(v)
        excl_next, incl_next = self._combined_gates(v_next)
        potential_reward = excl_next * (v_next - v)
        gate_weight = self._block @ v + self._last_gate  # Σ of the block's potentials at s, or 1
        gate_reward = (incl_next - incl) * gate_weight
        return jnp.where(self.is_gate, gate_reward, potential_reward)

    def subtask_rewards(self, s: Any, s_next: Any) -> jax.Array:
        """The N subtask rewards R_i(s, a, s') (Def. 6). They sum to Φ_task(s') - Φ_task(s)."""
        return self.subtask_rewards_from_values(self.stage_values(s), self.stage_values(s_next))

    def option_reward(self, s: Any, s_next: Any, option: jax.Array | int) -> jax.Array:
        """Def. 7 / Eq. (3.7): R_ω + Σ_{ω' ≠ ω} min(R_ω', 0); `option` may be traced and batched."""
        return option_reward_from_subtask_rewards(self.subtask_rewards(s, s_next), option)

    # --- Assumption 1 ---------------------------------------------------------------------------

    def incongruent_gate_pairs(self, states: Any) -> list[tuple[str, str]]:
        """Gate pairs never open together on a batch of sample states (leading axis = batch).

        A pair open together in any sample is congruent (Def. 4). The pairs returned had no common
        sample; with representative samples that is strong evidence they violate Assumption 1.
        """
        values = np.asarray(jax.vmap(self.stage_values)(states))
        gates = np.flatnonzero(self.is_gate)
        return [
            (self.names[i], self.names[j])
            for i, j in itertools.combinations(gates, 2)
            if not np.any((values[:, i] > 0.5) & (values[:, j] > 0.5))
        ]

    def check_congruent_gates(self, states: Any) -> None:
        """Raise `ValueError` naming the gate pairs that no sample state opens together."""
        pairs = self.incongruent_gate_pairs(states)
        if pairs:
            listed = "; ".join(f"{a!r} & {b!r}" for a, b in pairs)
            raise ValueError(
                "gates never open together on the sample states (Assumption 1, congruent gates, "
                f"looks violated; the potentials behind the later gate are unreachable): {listed}"
            )


def _own_reward(rewards: jax.Array, option: jax.Array | int) -> jax.Array:
    """R_ω of the option in use: [..., N] subtask rewards and an option index [...]."""
    option = jnp.asarray(option, jnp.int32)
    return jnp.take_along_axis(rewards, option[..., None], axis=-1)[..., 0]


def option_reward_from_subtask_rewards(rewards: jax.Array, option: jax.Array | int) -> jax.Array:
    """Def. 7 from the subtask rewards [..., N] and an option index [...] (broadcast, traceable)."""
    own = _own_reward(rewards, option)
    losses = jnp.minimum(rewards, 0.0)
    return own + losses.sum(-1) - jnp.minimum(own, 0.0)


# What an option in use is paid (AgentConfig.option_reward): "def7" is Eq. (3.7), the thesis's;
# "own" is its own subtask's reward alone (Def. 6), the scheme Section 3.3 argues against (an
# option may undo other subtasks to earn them again); "potential" is every subtask's reward,
# Φ(s') − Φ(s), paid to whichever option makes it (SAC's reward). The last two are ablations.
OPTION_REWARDS = ("def7", "own", "potential")


def option_reward_by_scheme(rewards: jax.Array, option: jax.Array | int, scheme: str) -> jax.Array:
    """The reward of the option in use under one of OPTION_REWARDS, from the subtask rewards
    [..., N] and an option index [...] (broadcast, traceable); `scheme` is static."""
    if scheme == "def7":
        return option_reward_from_subtask_rewards(rewards, option)
    if scheme == "own":
        return _own_reward(rewards, option)
    if scheme == "potential":
        return rewards.sum(-1) + jnp.zeros(jnp.shape(option), rewards.dtype)
    raise ValueError(f"unknown option reward scheme {scheme!r}; choose one of {OPTION_REWARDS}")


def all_option_rewards(rewards: jax.Array) -> jax.Array:
    """Def. 7 for every option at once: [..., N] subtask rewards -> [..., N] option rewards."""
    losses = jnp.minimum(rewards, 0.0)
    return rewards + losses.sum(-1, keepdims=True) - losses
