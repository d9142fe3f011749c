"""Evaluation measures of option use: which subtask group an option serves, and partitioning.

Stages split into groups at the gates: group g holds the stages between the g-th and (g+1)-th
gate, the gate included at the group's end (e.g. reach | grasp-gate ... is group 0 for reach and
grasp, group 1 for place). `progress` at a state is the number of leading gates that are open, so
an option of group g is "on task" while progress == g, "behind" when g < progress and "ahead"
when g > progress.

The partition score (`partitioned` of `option_use`, averaged over episodes) measures the
explainability claim of Chapter 4: options used in chain order, one subtask each. An episode is
partitioned when every option acts on its own group's states: none returns to a group that is
done (behind), and none acts before the gates of its group are open (ahead, the thesis's errant
"grasping realized by the pulling option" of Figure 4.9b, or a chain lapping through pull before
the grasp). A chain that loses the grasp and hands on to reach at once stays partitioned: β is
evaluated at s', so the next option acts at the ungrasped state. Reach and grasp share group 0
(no gate between them), so their order within it is not scored.
The score counts the steps until the episode first comes within 0.1 % of its maximum task potential,
where the task is as done as it gets in that episode. Past that point the options chain still
wraps from its last option to the first whenever the last one terminates (Section 3.2 provides
the wrap for recovery; at a finished task no option can add anything, so the entropy term of
Eq. 3.8 holds β near 0.5 there), and a whole 500-step episode would count every such lap. The
thesis's Figures 4.4 and 4.9 show test episodes of 150 and 50 steps. `partitioned_whole` is the
strict score over every step, reported beside it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from seqsoac_jax.options import chain_next, option_policy
from seqsoac_jax.tasks import SequentialTask

MAX_TOLERANCE = 1e-3  # "at the maximum": within 0.1 % of it
# How evaluation episodes end options (`seqsoac_jax.train.Learner.evaluate`): "sampled" draws
# Bernoulli(β), as training does (Algorithm 4, line 5): the learned behaviour. The others are
# analyses: "greedy" ends an option exactly where β > 0.5 (where the terminations point);
# "last-holds" samples, but the options chain's last option never ends while its group's gates
# are open, so the chain does not wrap back to its first option from a finished hand-over (what
# it would do with the last option's β near 0 there, as the thesis's clean option use has it).
EVAL_TERMINATIONS = ("sampled", "greedy", "last-holds")


def check_terminations(terminations: str, execution: str) -> None:
    """A clear ValueError for a mode outside EVAL_TERMINATIONS, or for "last-holds" where the
    agent (`AgentConfig.execution`) has no chain order to keep."""
    if terminations not in EVAL_TERMINATIONS:
        choices = EVAL_TERMINATIONS
        raise ValueError(f"unknown terminations {terminations!r}; choose one of {choices}")
    if terminations == "last-holds" and execution != "options-chain":
        raise ValueError(
            "terminations 'last-holds' is the options chain's (no wrap to its first option); "
            f"this is a run of {execution}"
        )


# The partition score's definition, recorded beside it: 1 counted only the options behind the
# progress (before 2026-12-21); 2 also those ahead of it. Scores of two definitions never compare.
PARTITION_VERSION = 2


def option_groups(task: SequentialTask) -> np.ndarray:
    """Group index of each stage / option: the number of gates strictly before it."""
    gates_before = np.concatenate([[0], np.cumsum(task.is_gate)[:-1]])
    return gates_before.astype(np.int32)


def progress(task: SequentialTask, stage_values: jnp.ndarray) -> jnp.ndarray:
    """Number of leading gates open, from stage values [..., N]."""
    gates = jnp.where(task.is_gate, stage_values > 0.5, True)
    return jnp.sum(jnp.cumprod(gates, axis=-1) * task.is_gate, axis=-1)


def option_use(
    task: SequentialTask, options, stage_values, task_potential=None
) -> dict[str, np.ndarray]:
    """Per-episode measures from an evaluation trajectory: options [T, E], stage values [T, E, N]
    of the states the options acted in, and `task_potential` [T, E] of the states they led to.
    Returns `on_task` (share of steps whose option serves the current group), `partitioned_whole`
    (every step's option served the current group: none behind or ahead of the progress) and
    `partitioned` (the same over the steps up to the first within MAX_TOLERANCE of the episode's
    maximum task potential; every step without `task_potential`; False for an episode with a
    NaN potential), each [E]."""
    groups = jnp.asarray(option_groups(task))[jnp.asarray(options)]
    prog = progress(task, jnp.asarray(stage_values))
    in_order = groups == prog
    counted = jnp.ones_like(in_order)
    finite = jnp.ones(in_order.shape[1], bool)
    if task_potential is not None:
        phi = jnp.asarray(task_potential)
        # The first step within MAX_TOLERANCE of the maximum: potentials level off and creep on
        # (tanh tolerances), and laps during the creep come after the task is done.
        best = jnp.nanmax(phi, axis=0)
        reached = phi >= best - MAX_TOLERANCE * jnp.maximum(jnp.abs(best), 1.0)
        counted = jnp.arange(phi.shape[0])[:, None] <= jnp.argmax(reached, axis=0)
        finite = jnp.all(jnp.isfinite(phi), axis=0)  # a NaN episode is not partitioned
    return {
        "on_task": np.asarray(jnp.mean(in_order, axis=0)),
        "partitioned_whole": np.asarray(jnp.all(in_order, axis=0)),
        "partitioned": np.asarray(jnp.all(in_order | ~counted, axis=0) & finite),
    }


def switch_gains(execution: str, options, option_values, temperature: float = 1.0) -> np.ndarray:
    """What terminating is worth over continuing at s', per step: Q(s', ω') − Q(s', ω) for the
    chain (ω' its successor), V_Ω(s') − Q(s', ω) for option-critic (V_Ω under π_Ω's softmax),
    0 for SAC; from options [...] and every option's value at s' [..., N]. β's update follows
    it: per state the termination loss is least at β = σ(gain / κ_ω) (docs/learner.md)."""
    q = np.asarray(option_values, np.float64)
    options = np.asarray(options)
    own = np.take_along_axis(q, options[..., None], axis=-1)[..., 0]
    if execution == "options-chain":
        nxt = chain_next(options, q.shape[-1])
        return np.take_along_axis(q, nxt[..., None], axis=-1)[..., 0] - own
    if execution == "option-critic":
        probs = np.asarray(option_policy(jnp.asarray(q), temperature), np.float64)
        return (probs * q).sum(-1) - own
    return np.zeros_like(own)


def switching(
    task: SequentialTask,
    option_names,
    kappa,
    options,
    option_values,
    gains,
    beta,
    next_stage_values,
) -> dict:
    """Why the options hand over where they do, per option and per progress at s' (the number
    of leading gates open: for bring_ball 0 before the grasp, 1 while grasped): the share of
    that option's steps, every option's mean value there, the mean switch gain, the mean β of
    the option and the mean β = σ(gain / κ_ω) its termination loss points to. The chain's
    option use is clean only where these gains are several κ wide; the lapping seen at small
    scale is β at σ(gain / κ) ≈ 0.5 where the critics value the options alike
    (experiments/RESULTS.md). Inputs: `Learner.evaluate`'s trajectories, any leading shape,
    and their `switch_gains`."""
    options = np.asarray(options)
    q = np.asarray(option_values, np.float64)
    b = np.asarray(beta, np.float64)
    gain = np.asarray(gains, np.float64)
    prog = np.asarray(progress(task, jnp.asarray(next_stage_values)))
    kap = np.asarray(kappa, np.float64)[options]
    # κ = 0 (option-critic): the loss is least at β = 1 where terminating gains, else at 0.
    scale = np.where(kap > 0, kap, 1.0)
    equilibrium = np.where(kap > 0, 1.0 / (1.0 + np.exp(-gain / scale)), gain > 0)
    out = {}
    for w, name in enumerate(option_names):
        mine = options == w
        rows = {}
        for g in np.unique(prog[mine]):
            sel = mine & (prog == g)
            rows[f"progress_{int(g)}"] = {
                "share": float(sel.sum() / mine.sum()),
                "values": {n: float(q[sel][:, k].mean()) for k, n in enumerate(option_names)},
                "switch_gain": float(gain[sel].mean()),
                "beta": float(b[sel].mean()),
                "beta_at_equilibrium": float(equilibrium[sel].mean()),
            }
        out[str(name)] = rows
    return out


def undone(task: SequentialTask, option_names, options, stage_values, next_stage_values) -> dict:
    """Which option undoes finished subtasks, per option and per progress at s (the number of
    leading gates open where it acted): `left`, the number of the option's steps from such a
    state, and `undone`, the share of them after which fewer gates were open at s' (the errant
    behaviour Def. 7 charges the option in use with, e.g. a grasp lost). Progress 0 has no gate
    to lose and is left out. Inputs: `Learner.evaluate`'s options and the stage values of s and
    s', any leading shape."""
    options = np.asarray(options)
    before = np.asarray(progress(task, jnp.asarray(stage_values)))
    after = np.asarray(progress(task, jnp.asarray(next_stage_values)))
    out = {}
    for w, name in enumerate(option_names):
        mine = options == w
        rows = {}
        for g in np.unique(before[mine]):
            if g == 0:
                continue
            sel = mine & (before == g)
            rows[f"progress_{int(g)}"] = {
                "left": int(sel.sum()),
                "undone": float((after[sel] < g).mean()),
            }
        out[str(name)] = rows
    return out


def reward_ledger(
    task: SequentialTask, option_names, options, stage_values, next_stage_values
) -> dict:
    """Where Def. 7 pays the task's progress, per episode: the subtask rewards R_i (Def. 6) sum
    to Φ(s') − Φ(s), and Eq. (3.7) pays the option in use its own R_ω and every other
    subtask's losses, never their gains; so an episode's Def. 7 return (the bonus aside) is
    `potential_change` − `unpaid`, the gains of subtasks made under another option than their
    own. `subtasks[i]`: `gains` (Σ max(R_i, 0)) and `losses` (Σ min(R_i, 0)) per episode, and
    `paid_share`, the share of its gains made under option i (None where it had none). A chain
    that laps through its options is paid a fraction of its progress but charged every loss, so
    the motion that both undoes and redoes a subtask costs it on average. Inputs:
    `Learner.evaluate`'s options [..., T, E] and the stage values of s and s' [..., T, E, N],
    the time axis third from the end of the stage values; an env's auto-reset inside the
    trajectory would count its jump as a subtask reward (evaluation episodes have none)."""
    options = np.asarray(options)
    sv = jnp.asarray(stage_values, jnp.float32)
    sv2 = jnp.asarray(next_stage_values, jnp.float32)
    flat = lambda v: v.reshape(-1, v.shape[-1])  # noqa: E731
    r = np.asarray(jax.vmap(task.subtask_rewards_from_values)(flat(sv), flat(sv2)), np.float64)
    r = r.reshape(sv.shape)
    n = r.shape[-1]
    own = np.eye(n, dtype=bool)[options]  # [..., N]: subtask i is the option's own
    episodes = int(np.prod(options.shape)) // options.shape[-2]  # every axis but time
    gains, losses = np.maximum(r, 0.0), np.minimum(r, 0.0)
    total_gains = gains.reshape(-1, n).sum(0)
    paid_gains = np.where(own, gains, 0.0).reshape(-1, n).sum(0)
    subtasks = {
        str(name): {
            "gains": float(total_gains[i] / episodes),
            "losses": float(losses[..., i].sum() / episodes),
            "paid_share": float(paid_gains[i] / total_gains[i]) if total_gains[i] > 0 else None,
        }
        for i, name in enumerate(option_names)
    }
    return {
        "subtasks": subtasks,
        "potential_change": float(r.sum() / episodes),
        "unpaid": float((total_gains - paid_gains).sum() / episodes),
    }
