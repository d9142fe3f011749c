"""Options as arrays, and the three execution models (options chain, option-critic, plain SAC).

`AgentSpec.from_env` turns an env's `OptionSpec`s into stacked masks over the observation and the
action (state abstractions of Tables 4.2-4.4 / 4.11-4.13, learned vs default action dims of
Section 3.4). Under `sac` the whole task is one option with no termination: its inputs are the
union of the options' masks and it learns every action dim (Section 4.1.3).

Execution models decide the next option:
- `options-chain` (Section 3.2): on termination ω' = ω + 1, the last wrapping to the first; an
  episode starts at the first option.
- `option-critic` (Chapter 4): on termination, and at the start of an episode, ω' ~ softmax of
  the option values Q(s, ω) (Eq. 3.13) over all options.
- `sac`: one option, never terminated.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs.base import Env, layout_mask


@dataclasses.dataclass(frozen=True)
class AgentSpec:
    execution: str
    names: tuple[str, ...]
    actor_mask: np.ndarray  # [N, O]
    critic_mask: np.ndarray  # [N, O]
    term_mask: np.ndarray  # [N, O]
    learned: np.ndarray  # [N, A] bool
    default_fns: tuple[Callable, ...]
    bonus_option: int | None  # the option whose reward carries the count bonus (sac: 0)

    @property
    def num_options(self) -> int:
        return len(self.names)

    @property
    def has_actor(self) -> np.ndarray:
        return self.learned.any(axis=1)

    @property
    def terminates(self) -> bool:
        return self.execution != "sac"

    @classmethod
    def from_env(cls, env: Env, execution: str) -> AgentSpec:
        size = env.observation_size

        def masks(attr):
            return np.stack(
                [layout_mask(env.obs_layout, getattr(o, attr), size) for o in env.options]
            )

        actor, critic, term = (
            masks("actor_inputs"),
            masks("critic_inputs"),
            masks("termination_inputs"),
        )
        learned = np.zeros((env.num_options, env.action_size), bool)
        for i, o in enumerate(env.options):
            learned[i, list(o.learned_dims)] = True
        bonus = env.bonus_option if env.count_bins is not None else None
        if execution != "sac":
            return cls(
                execution,
                tuple(o.name for o in env.options),
                actor,
                critic,
                term,
                learned,
                tuple(o.default_action for o in env.options),
                bonus,
            )
        union = lambda m: m.max(0, keepdims=True)  # noqa: E731
        zeros = lambda obs, sv: jnp.zeros((env.action_size,))  # noqa: E731
        return cls(
            execution,
            ("sac",),
            union(actor),
            union(critic),
            union(term),
            np.ones((1, env.action_size), bool),
            (zeros,),
            0 if env.count_bins is not None else None,
        )

    def default_actions(self, obs: jax.Array, stage_values: jax.Array) -> jax.Array:
        """Every option's default action at one state, [N, A] (a static loop over options)."""
        return jnp.stack([fn(obs, stage_values) for fn in self.default_fns])

    def combine(self, option: jax.Array, learned_action: jax.Array, default: jax.Array):
        """Algorithm 4 line 2: the actor's learned dims, the default action elsewhere."""
        return jnp.where(jnp.asarray(self.learned)[option], learned_action, default)


def chain_next(option: jax.Array, num_options: int) -> jax.Array:
    """The successor in the options chain; the last option wraps to the first (Section 3.2)."""
    return (option + 1) % num_options


def option_policy(option_values: jax.Array, temperature: float) -> jax.Array:
    """π_Ω(·|s): softmax over option values, [..., N] -> probabilities [..., N]."""
    return jax.nn.softmax(option_values / temperature, axis=-1)


def next_option(
    spec: AgentSpec,
    option: jax.Array,
    terminate: jax.Array,
    option_values: jax.Array | None,
    key: jax.Array,
    temperature: float = 1.0,
    greedy: bool = False,
) -> jax.Array:
    """ω_{t+1} from ω_t and a termination sample (Algorithm 4 lines 5-10), per env."""
    if spec.execution == "sac":
        return option
    if spec.execution == "options-chain":
        return jnp.where(terminate, chain_next(option, spec.num_options), option)
    return jnp.where(terminate, pick_option(option_values, key, temperature, greedy), option)


def pick_option(option_values, key, temperature: float, greedy: bool = False) -> jax.Array:
    """Sample (or take the argmax of) π_Ω over option values [..., N]."""
    if greedy:
        return jnp.argmax(option_values, axis=-1).astype(jnp.int32)
    return jax.random.categorical(key, option_values / temperature, axis=-1).astype(jnp.int32)


def first_option(spec: AgentSpec, option_values, key, temperature=1.0, greedy=False):
    """The option an episode starts with: the chain's first, or one picked by π_Ω."""
    if spec.execution == "option-critic":
        return pick_option(option_values, key, temperature, greedy)
    return jnp.zeros(option_values.shape[:-1], jnp.int32)
