"""Named agent configurations: the thesis's hyperparameters and small ones for the toy task.

`thesis` presets copy Tables 4.5-4.9 (bring_ball, γ = 0.98) and 4.14-4.18 (door, γ = 0.95); per
option values are in chain order (reach, grasp, place / pull). The grasp options have no actor, so
their actor learning rates are unused (and their α is 0). The thesis gives no batch size, buffer
size or update ratio: these are the project's choices (batch 256 per option, 10^6 transitions per
option, one gradient step per option per vectorised step).
"""

from __future__ import annotations

import dataclasses

from seqsoac_jax.config import AgentConfig

THESIS_COMMON = dict(tau=5e-3, batch_size=256, buffer_size=1_000_000, learning_starts=10_000)


def bring_ball_thesis(execution: str = "options-chain") -> AgentConfig:
    if execution == "sac":  # Tables 4.8, 4.9
        return AgentConfig(
            execution="sac",
            gamma=0.98,
            actor_hidden=(200, 100),
            actor_lr=5e-4,
            alpha=1e-3,
            critic_hidden=(300, 200),
            critic_lr=3e-5,
            **THESIS_COMMON,
        )
    return AgentConfig(  # Tables 4.5, 4.6, 4.7
        execution=execution,
        gamma=0.98,
        actor_hidden=(200, 100),
        actor_lr=(5e-4, 5e-4, 5e-4),
        alpha=(1e-4, 0.0, 1e-3),
        critic_hidden=(300, 200),
        critic_lr=(3e-5, 3e-5, 3e-5),
        termination_hidden=(200, 200),
        termination_lr=(5e-7, 5e-7, 5e-7),
        kappa=(0.5, 0.5, 0.5),
        **THESIS_COMMON,
    )


def door_thesis(execution: str = "options-chain") -> AgentConfig:
    if execution == "sac":  # Tables 4.17, 4.18
        return AgentConfig(
            execution="sac",
            gamma=0.95,
            actor_hidden=(300, 200),
            actor_lr=3e-4,
            alpha=1e-3,
            critic_hidden=(300, 200),
            critic_lr=3e-5,
            **THESIS_COMMON,
        )
    return AgentConfig(  # Tables 4.14, 4.15, 4.16
        execution=execution,
        gamma=0.95,
        actor_hidden=(200, 200),
        actor_lr=(1e-3, 1e-3, 3e-4),
        alpha=(1e-4, 0.0, 1e-3),
        critic_hidden=(300, 200),
        critic_lr=(1e-4, 1e-4, 3e-5),
        termination_hidden=(200, 200),
        termination_lr=(5e-7, 5e-7, 5e-7),
        kappa=(0.5, 0.5, 0.5),
        **THESIS_COMMON,
    )


def switches_fast(execution: str = "options-chain") -> AgentConfig:
    """Small networks and fast learning rates: the toy task learns in well under a minute (CPU).

    Its potentials are of order 1 (the thesis's tasks: 25-100), so the termination entropy
    weight is 0.01, about the thesis's ratio to the task's upper bound (0.01 / 3 against
    0.5 / 125), and the termination rate 1e-3: with κ 0.05 and 1e-4, β stayed near 0.5 and the
    chain lapped through its options every few steps (3 seeds, 192,000 env steps: partition score
    0.02, on-task share 0.59, against 1.00 and 0.98 with these; experiments/RESULTS.md)."""
    return AgentConfig(
        execution=execution,
        gamma=0.95,
        actor_hidden=(64, 64),
        critic_hidden=(64, 64),
        termination_hidden=(32, 32),
        actor_lr=1e-3,
        critic_lr=1e-3,
        termination_lr=1e-3,
        alpha=0.01,
        kappa=0.01,
        batch_size=128,
        buffer_size=20_000,
        learning_starts=256,
    )


def fast_variant(factory):
    """The thesis's networks and rates with a smaller buffer and an earlier start, so that short
    runs (the CPU defaults of the commands) learn at all; not the thesis's own settings."""

    def make(execution: str = "options-chain") -> AgentConfig:
        return dataclasses.replace(
            factory(execution), buffer_size=200_000, learning_starts=1_000, batch_size=256
        )

    return make


def _per_option_map(f, value):
    """f applied to a per-option value (a number or a tuple of numbers)."""
    return tuple(f(v) for v in value) if isinstance(value, tuple) else f(value)


def _times_ten(rate: float) -> float:
    """10 x a rate, rounded to 6 significant digits (so that config.json prints 3e-4, not
    0.00030000000000000003)."""
    return float(f"{10 * rate:.6g}")


def gpu_variant(factory):
    """The thesis's networks and entropy coefficients for thousands of envs on one GPU.

    With N envs and one gradient step per vectorised step, a run makes N times fewer gradient
    steps per env step than the thesis's single-env loop. This preset takes bigger batches
    (1024 per option), 4 gradient steps per vectorised step (meant for about 1024 envs) and 10x
    the thesis's critic and termination learning rates (actor rates capped at 3e-4), so that the
    parameters move as far in a GPU run's few 10^5 gradient steps as in the thesis's ~10^6. These
    are the project's choices, not the thesis's."""

    def make(execution: str = "options-chain") -> AgentConfig:
        base = factory(execution)
        return dataclasses.replace(
            base,
            batch_size=1024,
            buffer_size=1_000_000,
            learning_starts=10_000,
            updates_per_step=4,
            actor_lr=_per_option_map(lambda v: min(v, 3e-4), base.actor_lr),
            critic_lr=_per_option_map(_times_ten, base.critic_lr),
            termination_lr=_per_option_map(_times_ten, base.termination_lr),
        )

    return make


PRESETS = {
    ("bring_ball", "thesis"): bring_ball_thesis,
    ("door", "thesis"): door_thesis,
    ("bring_ball", "fast"): fast_variant(bring_ball_thesis),
    ("door", "fast"): fast_variant(door_thesis),
    ("bring_ball", "gpu"): gpu_variant(bring_ball_thesis),
    ("door", "gpu"): gpu_variant(door_thesis),
    ("switches", "fast"): switches_fast,
    ("switches", "thesis"): switches_fast,  # the thesis has no numbers for its toy example
}


def preset(env_name: str, name: str, execution: str, **overrides) -> AgentConfig:
    """The named preset for an env, with `overrides` applied (validated again)."""
    try:
        factory = PRESETS[(env_name, name)]
    except KeyError:
        known = sorted({n for e, n in PRESETS if e == env_name})
        raise ValueError(
            f"no preset {name!r} for env {env_name!r}; known for it: {known or 'none'}"
        ) from None
    fields = {f.name for f in dataclasses.fields(AgentConfig)} - {"execution"}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown agent settings {unknown}; valid: {sorted(fields)}")
    return dataclasses.replace(factory(execution), **overrides)
