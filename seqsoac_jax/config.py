"""Typed, validated configuration of the agent and of a training run.

Per-option values (learning rates, entropy coefficients α_ω and κ_ω) may be given as one number
for every option or as a tuple with one entry per option; `per_option` resolves them once the
number of options is known. Hidden sizes are per role (actor / critic / termination) and shared
by the options, so that the options' networks stack along a leading axis (the thesis's tables use
one size per role, Tables 4.5-4.7 and 4.14-4.16).
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence

from seqsoac_jax.tasks.stages import OPTION_REWARDS
from seqsoac_jax.typed_fields import checked

EXECUTION_MODELS = ("options-chain", "option-critic", "sac")
# Settings only the options chain uses: option-critic omits the termination entropy (Chapter 4)
# and SAC has no terminations. For them these resolve to 0, and a run of theirs refuses them.
CHAIN_ONLY = ("kappa",)


def unused_settings(execution: str | None) -> tuple[str, ...]:
    """The AgentConfig fields an execution model does not use (CHAIN_ONLY but for the chain)."""
    return () if execution in (None, "options-chain") else CHAIN_ONLY


# Settings of the options agents alone: SAC is paid Φ(s') − Φ(s) and refuses another scheme.
OPTIONS_ONLY = ("option_reward",)


def refused_settings(execution: str | None) -> tuple[str, ...]:
    """The AgentConfig fields an execution model's run refuses when given: the unused ones, and
    for SAC the options agents' own (what `experiments.reproduce` leaves out of its run)."""
    return unused_settings(execution) + (OPTIONS_ONLY if execution == "sac" else ())


PerOption = float | tuple[float, ...]


def per_option(value: PerOption, num_options: int, name: str) -> tuple[float, ...]:
    """Broadcast a scalar to one value per option, or check a tuple's length."""
    if isinstance(value, int | float):
        return (float(value),) * num_options
    value = tuple(float(v) for v in value)
    if len(value) != num_options:
        raise ValueError(f"{name} has {len(value)} entries for {num_options} options: {value}")
    return value


def _check_types(obj) -> None:
    """Each field's value against its annotation (`typed_fields.checked`), stored as the Python
    value it checks as (an integer for a float field as that float; the config is frozen: set
    once, in __post_init__)."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        typed = checked(f"{type(obj).__name__}.{f.name}", f, v)
        if typed is not v:
            object.__setattr__(obj, f.name, typed)


def _check_positive(obj, names: Sequence[str], allow_zero: bool = False):
    for n in names:
        v = getattr(obj, n)
        vals = v if isinstance(v, tuple) else (v,)
        for x in vals:
            if not math.isfinite(x) or (x < 0 if allow_zero else x <= 0):
                bound = ">= 0" if allow_zero else "> 0"
                raise ValueError(f"{type(obj).__name__}.{n} must be {bound}, got {v}")


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """SeqSOAC and its baselines (Algorithm 5; Chapter 4 for option-critic and SAC)."""

    execution: str = "options-chain"
    gamma: float = 0.98
    tau: float = 5e-3
    actor_hidden: tuple[int, ...] = (200, 100)
    critic_hidden: tuple[int, ...] = (300, 200)
    termination_hidden: tuple[int, ...] = (200, 200)
    actor_lr: PerOption = 5e-4
    critic_lr: PerOption = 3e-5
    termination_lr: PerOption = 5e-7
    alpha: PerOption = 1e-3  # actor entropy coefficient α_ω
    # Termination entropy coefficient κ_ω (Eq. 3.9). Option-critic omits it (Chapter 4: its π_Ω
    # can re-pick the option a β near 0.5 ends) and SAC has no terminations: for them it
    # resolves to 0, so that the recorded config is the one that trains.
    kappa: PerOption = 0.5
    option_temperature: float = 1.0  # softmax over option values (option-critic)
    batch_size: int = 256  # per option, per gradient step
    buffer_size: int = 100_000  # per option
    updates_per_step: int = 1  # gradient steps per option per vectorised env step
    learning_starts: int = 1_000  # transitions an option must hold before it updates
    max_grad_norm: float | None = None
    # What the option in use is paid (seqsoac_jax.tasks.OPTION_REWARDS): Def. 7's Eq. (3.7), or
    # an ablation of it; the options agents' alone (SAC's reward is Φ(s') − Φ(s)).
    option_reward: str = "def7"

    def __post_init__(self):
        _check_types(self)
        if self.execution not in EXECUTION_MODELS:
            raise ValueError(
                f"unknown execution model {self.execution!r}; choose one of {EXECUTION_MODELS}"
            )
        if self.option_reward not in OPTION_REWARDS:
            raise ValueError(
                f"unknown option_reward {self.option_reward!r}; choose one of {OPTION_REWARDS}"
            )
        if self.execution == "sac" and self.option_reward != "def7":
            raise ValueError(
                f"option_reward={self.option_reward!r} is the options agents' setting: SAC's "
                "reward is the potential's change, Φ(s') − Φ(s)"
            )
        if not 0 < self.gamma <= 1:
            raise ValueError(f"gamma must be in (0, 1], got {self.gamma}")
        if not 0 < self.tau <= 1:
            raise ValueError(f"tau must be in (0, 1], got {self.tau}")
        for n in ("actor_hidden", "critic_hidden", "termination_hidden"):
            h = getattr(self, n)
            if not h or any(int(x) <= 0 for x in h):
                raise ValueError(f"{n} must be a non-empty tuple of positive sizes, got {h}")
        _check_positive(self, ("actor_lr", "critic_lr", "termination_lr", "option_temperature"))
        _check_positive(self, ("alpha", "kappa"), allow_zero=True)
        for name in unused_settings(self.execution):
            k = getattr(self, name)
            object.__setattr__(self, name, tuple(0.0 for _ in k) if isinstance(k, tuple) else 0.0)
        for n in ("batch_size", "buffer_size", "updates_per_step"):
            if getattr(self, n) <= 0:
                raise ValueError(f"{n} must be positive, got {getattr(self, n)}")
        if self.batch_size > self.buffer_size:
            raise ValueError(
                f"batch_size {self.batch_size} is larger than the buffer ({self.buffer_size})"
            )
        if not 0 <= self.learning_starts <= self.buffer_size:
            raise ValueError(
                f"learning_starts must be in [0, buffer_size = {self.buffer_size}] (an option "
                f"updates once its buffer holds that many), got {self.learning_starts}"
            )
        if self.max_grad_norm is not None and not self.max_grad_norm > 0:
            raise ValueError(f"max_grad_norm must be > 0 or None, got {self.max_grad_norm}")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """A training run: how many envs, how long, how often to report."""

    num_envs: int = 64
    total_steps: int = 200_000  # env steps, summed over envs (per seed)
    chunk_steps: int = 100  # vectorised steps per compiled chunk (between host callbacks)
    num_seeds: int = 1
    seed: int = 0
    eval_episodes: int = 8

    def __post_init__(self):
        _check_types(self)
        for n in ("num_envs", "total_steps", "chunk_steps", "num_seeds", "eval_episodes"):
            if getattr(self, n) <= 0:
                raise ValueError(f"{n} must be positive, got {getattr(self, n)}")

    @property
    def num_chunks(self) -> int:
        return max(1, math.ceil(self.total_steps / (self.num_envs * self.chunk_steps)))


def check_compatible(agent: AgentConfig, train: TrainConfig) -> None:
    """Cross-field checks that need both configs."""
    if agent.buffer_size < train.num_envs:
        raise ValueError(
            f"buffer_size {agent.buffer_size} per option is smaller than num_envs "
            f"{train.num_envs}: one step's transitions would overwrite each other"
        )


def to_json(*configs) -> str:
    return json.dumps(
        {type(c).__name__: dataclasses.asdict(c) for c in configs}, indent=2, sort_keys=True
    )
