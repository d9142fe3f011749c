"""Evaluation measures of option use: which subtask group an option serves, and partitioning.

Stages split into groups at the gates: group g holds the stages between the g-th and (g+1)-th
gate, the gate included at the group's end (e.g. reach | grasp-gate ... is group 0 for reach and
grasp, group 1 for place). `progress` at a state is the number of leading gates that are open, so
an option of group g is "on task" while progress == g, "behind" when g < progress.

`partition_score` (the share of episodes that never return to an option whose group is done)
measures the explainability claim of Chapter 4: options used in chain order, one subtask each.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from seqsoac_jax.tasks import SequentialTask


def option_groups(task: SequentialTask) -> np.ndarray:
    """Group index of each stage / option: the number of gates strictly before it."""
    gates_before = np.concatenate([[0], np.cumsum(task.is_gate)[:-1]])
    return gates_before.astype(np.int32)


def progress(task: SequentialTask, stage_values: jnp.ndarray) -> jnp.ndarray:
    """Number of leading gates open, from stage values [..., N]."""
    gates = jnp.where(task.is_gate, stage_values > 0.5, True)
    return jnp.sum(jnp.cumprod(gates, axis=-1) * task.is_gate, axis=-1)


def option_use(task: SequentialTask, options, stage_values) -> dict[str, np.ndarray]:
    """Per-episode measures from an evaluation trajectory: options [T, E], stage values [T, E, N]
    of the states the options acted in. Returns `on_task` (share of steps whose option serves the
    current group) and `partitioned` (no step used an option behind the progress), both [E]."""
    groups = jnp.asarray(option_groups(task))[jnp.asarray(options)]
    prog = progress(task, jnp.asarray(stage_values))
    return {
        "on_task": np.asarray(jnp.mean(groups == prog, axis=0)),
        "partitioned": np.asarray(jnp.all(groups >= prog, axis=0)),
    }


def partition_score(task: SequentialTask, options, stage_values) -> float:
    return float(np.mean(option_use(task, options, stage_values)["partitioned"]))
