"""The environment contract shared by every task and the learner (close to MuJoCo Playground's).

An env is pure: `reset(key) -> State`, `step(state, action) -> State`, both jit- and vmap-able
(batch with `jax.vmap`). Beside them it publishes what the learner needs to build options:

- `task`: the `SequentialTask` whose pure functions make the rewards (compiled into `step`);
- `obs_layout`: ordered name -> slice of the observation vector (masks are written by names);
- `options`: one `OptionSpec` per stage, in chain order;
- `count_bins` / `count_xi` / `bonus_option`: the count-based bonus of Eq. (2.16) (optional).

Per step the env writes into `State.info`:
- `stage_values` [N]: each stage's value at the current state (the default actions read gates);
- `subtask_rewards` [N]: Def. 6 for the transition that led here (zeros after a reset);
- `count_cell` (int32): the count-table cell of the current state (0 when there is no bonus);
- `step`, `truncation`, `rng`; after the auto-reset wrapper also `final_obs` and
  `final_stage_values`, the true last state of an episode that just ended.
`State.reward` is Φ_task(s') - Φ_task(s) (the flat reward of the SAC baseline and of Brax's
trainers); `State.metrics` holds at least `task_potential` and one entry per stage name.
"""

from __future__ import annotations

import abc
import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from seqsoac_jax.tasks import FeatureBins, SequentialTask
from seqsoac_jax.typed_fields import checked


@struct.dataclass
class State:
    """One environment state (or a batch of them, after `jax.vmap`)."""

    data: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array] = struct.field(default_factory=dict)
    info: dict[str, Any] = struct.field(default_factory=dict)


DefaultActionFn = Callable[[jax.Array, jax.Array], jax.Array]
"""(obs [O], stage_values [N]) -> full action [A]; the learned dims are overwritten by the actor."""


@dataclasses.dataclass(frozen=True)
class OptionSpec:
    """One option (one stage of the task): its action split and its input abstractions.

    `learned_dims` are the action dims the option's actor outputs (may be empty: no actor, as for
    the grasp options of both thesis tasks); the others come from `default_action` (Section 3.4).
    The three input tuples name `obs_layout` entries seen by the actor, critic and termination
    (Tables 4.2-4.4, 4.11-4.13).
    """

    name: str
    learned_dims: tuple[int, ...]
    default_action: DefaultActionFn
    actor_inputs: tuple[str, ...]
    critic_inputs: tuple[str, ...]
    termination_inputs: tuple[str, ...]


def option_specs(
    defaults: Mapping[str, tuple[tuple[int, ...], DefaultActionFn]],
    actor_inputs: Mapping[str, tuple[str, ...]],
    critic_inputs: Mapping[str, tuple[str, ...]],
    termination_inputs: Mapping[str, tuple[str, ...]],
) -> tuple[OptionSpec, ...]:
    """OptionSpecs in chain order from {name: (learned dims, default action)} and the three
    per-option input tables (the actor / critic / termination masks, by layout name)."""
    return tuple(
        OptionSpec(
            name=name,
            learned_dims=dims,
            default_action=fn,
            actor_inputs=actor_inputs[name],
            critic_inputs=critic_inputs[name],
            termination_inputs=termination_inputs[name],
        )
        for name, (dims, fn) in defaults.items()
    )


def check_count_xi(env_name: str, xi: float) -> None:
    """ξ of the count bonus (Eq. 2.16) scales a reward: it must be finite and >= 0."""
    if not xi >= 0 or xi == float("inf"):
        raise ValueError(f"{env_name} count_xi must be a finite bonus scale >= 0, got {xi}")


def replace_config(base: Any, overrides: Mapping[str, Any], env_name: str) -> Any:
    """`dataclasses.replace(base, **overrides)`, refusing unknown fields by name and values of
    the wrong type (`typed_fields.checked`: a CLI's `latch=false` or `count_xi=high` is refused by
    name instead of passing as a truthy string)."""
    fields = {f.name: f for f in dataclasses.fields(base)}
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise ValueError(f"unknown {env_name} settings {unknown}; valid: {sorted(fields)}")
    typed = {k: checked(f"{env_name} setting {k}", fields[k], v) for k, v in overrides.items()}
    return dataclasses.replace(base, **typed)


def layout_mask(layout: Mapping[str, slice], names: Sequence[str], size: int) -> np.ndarray:
    """A 0/1 float mask over the observation with the named layout entries set."""
    unknown = [n for n in names if n not in layout]
    if unknown:
        raise ValueError(f"unknown observation names {unknown}; the layout has {list(layout)}")
    mask = np.zeros(size, np.float32)
    for n in names:
        mask[layout[n]] = 1.0
    return mask


def layout_from_sizes(sizes: Sequence[tuple[str, int]]) -> dict[str, slice]:
    """An ordered name -> slice map from (name, size) pairs laid end to end."""
    layout, start = {}, 0
    for name, n in sizes:
        layout[name] = slice(start, start + n)
        start += n
    return layout


class Env(abc.ABC):
    """A pure-functional sequential-task environment; see the module docstring for the contract."""

    task: SequentialTask
    obs_layout: dict[str, slice]
    options: tuple[OptionSpec, ...]
    action_size: int
    episode_length: int
    count_bins: FeatureBins | None = None
    count_xi: float = 0.0
    bonus_option: int | None = None

    @property
    def observation_size(self) -> int:
        return max(s.stop for s in self.obs_layout.values())

    @property
    def num_options(self) -> int:
        return len(self.options)

    @abc.abstractmethod
    def reset(self, key: jax.Array) -> State:
        """A freshly sampled initial state (info and metrics filled, rewards zero)."""

    @abc.abstractmethod
    def step(self, state: State, action: jax.Array) -> State:
        """One control step with `action` in [-1, 1]^A."""

    def task_state(self, data: Any) -> dict[str, jax.Array]:
        """The task's named quantities (distances, gates' inputs) at the physics state `data`;
        envs that use `arrive` define it."""
        raise NotImplementedError(f"{type(self).__name__} does not read a task state from data")

    def count_features(self, task_state: dict[str, jax.Array]) -> jax.Array:
        """The count-bonus features (Eq. 2.16) of a task state; envs with `count_bins` define it."""
        raise NotImplementedError(f"{type(self).__name__} has no count-bonus features")

    def stage_values(self, data: Any) -> jax.Array:
        """Each stage's value (potential or gate) at the physics state `data`."""
        return self.task.stage_values(self.task_state(data))

    def arrive(self, data: Any, info: dict, values_prev: jax.Array | None = None):
        """(reward, metrics, info) of arriving at the physics state `data`, for envs with a
        `task_state(data)`: Def. 5 reward and Def. 6 subtask rewards from `values_prev` (the
        stage values of the state left; None at a reset: zero rewards), and `info` with this
        state's stage values, subtask rewards and count cell, all read from one task state."""
        ts = self.task_state(data)
        values = self.task.stage_values(ts)
        prev = values if values_prev is None else values_prev
        reward, subtask_rewards, metrics = transition_fields(self.task, prev, values)
        cell = (
            jnp.zeros((), jnp.int32)
            if self.count_bins is None
            else self.count_bins.cell(self.count_features(ts))
        )
        info = {**info, "stage_values": values, "subtask_rewards": subtask_rewards}
        return reward, metrics, {**info, "count_cell": cell}

    def validate(self) -> None:
        """Check the published option specs against the layout, the task and the action size."""
        if len(self.options) != self.task.num_stages:
            raise ValueError(
                f"{type(self).__name__}: {len(self.options)} options for "
                f"{self.task.num_stages} task stages; there must be one option per stage"
            )
        for opt in self.options:
            bad = [d for d in opt.learned_dims if not 0 <= d < self.action_size]
            if bad:
                raise ValueError(f"option {opt.name!r}: learned dims {bad} outside the action")
            for names in (opt.actor_inputs, opt.critic_inputs, opt.termination_inputs):
                layout_mask(self.obs_layout, names, self.observation_size)
        if self.count_bins is not None and self.bonus_option is not None:
            if not 0 <= self.bonus_option < self.num_options:
                raise ValueError(f"bonus_option {self.bonus_option} is not an option index")


def contact_cap(mj_model) -> int | None:
    """MJX's contact cap of a compiled model (its `max_contact_points` numeric: the solver gets
    only the nearest this many contacts), or None where it has none. MJX applies the cap per
    group of contacts of one dimensionality (condim), so one number is the model's cap only
    where every geom and pair has the same condim (bring_ball's and the door's: 3)."""
    for i in range(mj_model.nnumeric):
        if mj_model.numeric(i).name == "max_contact_points":
            dims = set(np.asarray(mj_model.geom_condim).tolist())
            dims |= set(np.asarray(mj_model.pair_dim).tolist())
            if len(dims) > 1:
                raise ValueError(f"contact cap per condim group: the model mixes condims {dims}")
            return int(mj_model.numeric_data[mj_model.numeric_adr[i]])
    return None


def contacts_within_margin(d: Any) -> jax.Array:
    """How many of the contacts MJX passed to the solver of `d`'s last physics step are within
    their margin (`mjx.kinematics` after the step keeps them). Under a cap of K this is at most
    K, and K means that more may have been within margin and dropped: the cap is exact only
    below it."""
    c = d._impl.contact
    return jnp.sum(c.dist < c.includemargin)


def at_cap_metric(within: jax.Array, cap: int | None) -> dict[str, jax.Array]:
    """`contacts_at_cap` (1.0 or 0.0) for a control step whose last physics step had `within`
    contacts within margin (`contacts_within_margin`: one sample of its physics steps, so the
    loop over them carries nothing), for a config with a contact cap; nothing for one without.
    The learner logs its share of env steps (`physics/contacts_at_cap`): how often the cap may
    have changed the physics."""
    if cap is None:
        return {}
    return {"contacts_at_cap": (within >= cap).astype(jnp.float32)}


def transition_fields(task: SequentialTask, values: jax.Array, values_next: jax.Array):
    """(reward, subtask_rewards, metrics) of one transition from its stage values (Defs. 5, 6)."""
    phi, phi_next = task.potential_from_values(values), task.potential_from_values(values_next)
    metrics = {"task_potential": phi_next}
    metrics.update({name: values_next[i] for i, name in enumerate(task.names)})
    return phi_next - phi, task.subtask_rewards_from_values(values, values_next), metrics


def zeros_like_tree(tree: Any) -> Any:
    return jax.tree.map(jnp.zeros_like, tree)
