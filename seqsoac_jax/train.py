"""The SeqSOAC learner end to end: rollout (Algorithm 4), update (Algorithm 5), chunks, evaluation.

Everything lives in one pytree, `TrainState`: parameters of every option stacked on a leading
option axis, their optimiser states and target critics, the per-option replay, the count table,
the batch of env states, each env's current option, RNG and counters. A chunk is a `lax.scan` of
`chunk_steps` vectorised steps, each = one rollout step of all envs + `updates_per_step` gradient
steps of every option at once (vmapped over the option axis). `train(key)` is a pure function that
scans chunks; the experiment commands call the jitted chunk in a host loop instead, so they can
log and checkpoint between chunks. Seeds vmap over the leading axis of a batch of `TrainState`s.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from envs.base import Env
from envs.wrappers import BatchedEnv
from seqsoac_jax import losses, replay
from seqsoac_jax.config import AgentConfig, TrainConfig, check_compatible, per_option
from seqsoac_jax.evaluation import check_terminations, option_groups, progress
from seqsoac_jax.networks import Networks
from seqsoac_jax.options import AgentSpec, chain_next, first_option, next_option
from seqsoac_jax.tasks import count_and_bonus, option_reward_by_scheme

ROLES = ("actor", "critic", "termination")
SHARD_AXIS = "shards"
ROLLOUT_STATS = (
    "episodes",
    "max_potential_sum",
    "return_sum",
    "bonus_sum",
    "option_steps",
    "option_ends",
    "option_end_steps",
    "beta_sum",
    "reward_sum",
    "sim_diverged",
    "task_diverged",
    "cap_steps",  # only for envs with a contact cap (their `contacts_at_cap` metric)
)


@struct.dataclass
class TrainState:
    params: dict
    target_critic: Any
    opt_state: dict
    replay: replay.Replay
    counts: jax.Array
    env_state: Any
    option: jax.Array  # [E] current option of each env
    rng: jax.Array
    env_steps: jax.Array  # vectorised steps done (times num_envs = env steps)
    grad_steps: jax.Array
    ep_return: jax.Array  # [E] Def. 7 return of the running episode (bonus excluded)
    ep_bonus: jax.Array  # [E] count bonus of the running episode
    ep_max_potential: jax.Array  # [E] max Φ_task of the running episode
    option_age: jax.Array  # [E] steps the current option has run (its duration so far)


def _take(tree, idx: np.ndarray):
    """The entries `idx` (static) of a tree stacked on a leading axis; the tree itself where
    `idx` is every entry in order, so a full subset costs no gather."""
    full = jax.tree.leaves(tree)[0].shape[0]
    return tree if np.array_equal(idx, np.arange(full)) else jax.tree.map(lambda x: x[idx], tree)


def _where(mask, new, old):
    return jax.tree.map(lambda a, b: jnp.where(mask, a, b), new, old)


class Learner:
    """Closes over the env, its option arrays and the config; its methods are pure."""

    def __init__(self, env: Env, agent: AgentConfig, train: TrainConfig, num_shards: int = 1):
        """`num_shards` > 1 splits the envs, replay and rollout RNG into data-parallel shards that
        run under the collective axis `SHARD_AXIS` (see `seqsoac_jax.distributed`): gradients are
        averaged, count increments gathered (lower shard first), and the parameters stay identical
        on every shard."""
        check_compatible(agent, train)
        if num_shards < 1 or train.num_envs % num_shards:
            raise ValueError(
                f"num_envs {train.num_envs} does not split into {num_shards} equal shards"
            )
        self.env, self.agent, self.train_cfg = env, agent, train
        self.num_shards = num_shards
        self.axis = SHARD_AXIS if num_shards > 1 else None
        self.local_envs = train.num_envs // num_shards
        self.spec = AgentSpec.from_env(env, agent.execution)
        self.benv = BatchedEnv(env, self.local_envs)
        n = self.spec.num_options
        self.num_options = n
        self.nets = Networks(
            env.observation_size,
            env.action_size,
            agent.actor_hidden,
            agent.critic_hidden,
            agent.termination_hidden,
        )
        self.alpha = jnp.array(per_option(agent.alpha, n, "alpha"))
        self.kappa = jnp.array(per_option(agent.kappa, n, "kappa"))  # 0 but for the chain
        self.lr = {
            "actor": jnp.array(per_option(agent.actor_lr, n, "actor_lr")),
            "critic": jnp.array(per_option(agent.critic_lr, n, "critic_lr")),
            "termination": jnp.array(per_option(agent.termination_lr, n, "termination_lr")),
        }
        self.actor_mask = jnp.asarray(self.spec.actor_mask)
        self.critic_mask = jnp.asarray(self.spec.critic_mask)
        self.term_mask = jnp.asarray(self.spec.term_mask)
        self.learned = jnp.asarray(self.spec.learned)
        self.has_actor = jnp.asarray(self.spec.has_actor)
        tx = [optax.scale_by_adam()]
        if agent.max_grad_norm:
            tx.insert(0, optax.clip_by_global_norm(agent.max_grad_norm))
        # Each role's Adam on one flat vector: a few fused kernels, not a few per layer.
        self.tx = optax.flatten(optax.chain(*tx))
        self.count_xi = env.count_xi
        self.num_cells = env.count_bins.num_cells if self.spec.bonus_option is not None else 1
        self.trace_count = 0  # how many times the chunk was traced (tests: one program per run)

    # --- init -----------------------------------------------------------------------------------

    def init(self, key: jax.Array, shard: jax.Array | int = 0) -> TrainState:
        """A fresh state; every shard of one seed shares the parameters, not the envs or RNG."""
        env_state = self.benv.reset(self._env_key(key, shard))
        return self._init_with(key, shard, env_state)

    def init_seeds(self, keys: jax.Array, shard: jax.Array | int = 0) -> TrainState:
        """`jax.vmap(init)(keys)`, [S, ...], with the S x E resets as one batch of envs."""
        env_keys = jax.vmap(lambda k: self._env_key(k, shard))(keys)
        env_state = fold_seeds(self.benv.reset_from_keys, len(keys))(
            jax.vmap(self.benv.env_keys)(env_keys)
        )
        over_seeds = vmap_leading(lambda k, e: self._init_with(k, shard, e), len(keys))
        return over_seeds(keys, env_state)

    @staticmethod
    def _env_key(key: jax.Array, shard: jax.Array | int) -> jax.Array:
        return jax.random.fold_in(jax.random.split(key, 4)[1], shard)

    def _init_with(self, key: jax.Array, shard: jax.Array | int, env_state) -> TrainState:
        k_net, _, k_opt, k_run = jax.random.split(key, 4)
        k_opt, k_run = (jax.random.fold_in(k, shard) for k in (k_opt, k_run))
        params = self.nets.init(k_net, self.num_options)
        opt_state = {r: jax.vmap(self.tx.init)(params[r]) for r in ROLES}
        obs_size, a_size = self.env.observation_size, self.env.action_size
        s_size = self.env.task.num_stages
        example = {
            "obs": jnp.zeros((obs_size,)),
            "stage_values": jnp.zeros((s_size,)),
            "action": jnp.zeros((a_size,)),
            "reward": jnp.zeros(()),
            "next_obs": jnp.zeros((obs_size,)),
            "next_stage_values": jnp.zeros((s_size,)),
            "done": jnp.zeros(()),
        }
        k_val, k_pick = jax.random.split(k_opt)
        values = self.all_option_values(params, params["critic"], env_state, k_val)
        option = first_option(self.spec, values, k_pick, self.agent.option_temperature)
        e = self.local_envs
        return TrainState(
            params=params,
            target_critic=params["critic"],
            opt_state=opt_state,
            replay=replay.init_replay(self.num_options, self.agent.buffer_size, example),
            counts=jnp.zeros((self.num_cells,), jnp.int32),
            env_state=env_state,
            option=option,
            rng=k_run,
            env_steps=jnp.zeros((), jnp.int32),
            grad_steps=jnp.zeros((), jnp.int32),
            ep_return=jnp.zeros((e,)),
            ep_bonus=jnp.zeros((e,)),
            ep_max_potential=jnp.zeros((e,)),
            option_age=jnp.zeros((e,), jnp.int32),
        )

    # --- acting ---------------------------------------------------------------------------------

    def option_value(self, actor_k, critic_k, k, obs, stage_values, key, deterministic=False):
        """(Q(s, k) estimate [B], action [B, A], log π [B]) for option k on a batch of states."""
        a_learned, logp = self.nets.sample_action(
            actor_k, obs * self.actor_mask[k], self.learned[k], key, deterministic
        )
        default = jax.vmap(self.spec.default_actions)(obs, stage_values)[:, k]
        action = jnp.where(self.learned[k], a_learned, default)
        q = self.nets.q_values(critic_k, obs * self.critic_mask[k], action).min(0)
        return q - self.alpha[k] * logp, action, logp

    def default_option_value(self, critic_k, k, obs, stage_values):
        """`option_value` of an option without an actor: Q(s, k) of its default action [B]
        (log π = 0), with no actor forward pass."""
        action = jax.vmap(self.spec.default_actions)(obs, stage_values)[:, k]
        return self.nets.q_values(critic_k, obs * self.critic_mask[k], action).min(0)

    def option_values_at(self, actors, critics, ks, obs, stage_values, keys, reads=None):
        """`option_value` [P, B] of the options `ks`, a static list [P] (repeats allowed): all on
        one batch of states (obs [B, D], stage_values [B, S]), or, with `reads` (static [P]),
        evaluation p on batch `reads[p]` of obs [M, B, D] and stage_values [M, B, S]. `actors`
        and `critics` are stacked over every option, `keys` is [P]. The options without an actor
        (grasp, in both thesis tasks) are evaluated apart, by `default_option_value`: vmapped
        with the others they would each cost an actor forward pass whose action is discarded."""
        ks = np.asarray(ks)
        axis = None if reads is None else 0
        parts, order = [], []
        for with_actor in (True, False):
            sel = np.flatnonzero(self.spec.has_actor[ks] == with_actor)
            if sel.size == 0:
                continue
            k_sel = ks[sel]
            states = (obs, stage_values)
            if reads is not None:
                states = (obs[reads[sel]], stage_values[reads[sel]])
            critic = _take(critics, k_sel)
            if with_actor:
                v = jax.vmap(
                    lambda a, c, k, o, s, kk: self.option_value(a, c, k, o, s, kk)[0],
                    in_axes=(0, 0, 0, axis, axis, 0),
                )(_take(actors, k_sel), critic, jnp.asarray(k_sel), *states, keys[sel])
            else:
                v = jax.vmap(self.default_option_value, in_axes=(0, 0, axis, axis))(
                    critic, jnp.asarray(k_sel), *states
                )
            parts.append(v)
            order.append(sel)
        return jnp.concatenate(parts)[np.argsort(np.concatenate(order))]

    def all_option_values(self, params, critics, env_state, key, obs=None, stage_values=None):
        """Q(s, k) for every option k at the given states: [B, N] (zeros unless option-critic)."""
        obs = env_state.obs if obs is None else obs
        sv = env_state.info["stage_values"] if stage_values is None else stage_values
        if self.spec.execution != "option-critic":
            return jnp.zeros((obs.shape[0], self.num_options))
        return self.every_option_value(params, critics, obs, sv, key)

    def every_option_value(self, params, critics, obs, stage_values, key):
        """Q(s, k, ã) − α_k log π_k(ã|s) for every option k, ã ~ π_k: [B, N], the values that
        Û (Algorithm 5 line 10) and π_Ω read, for any execution model."""
        keys = jax.random.split(key, self.num_options)
        ks = np.arange(self.num_options)
        return self.option_values_at(params["actor"], critics, ks, obs, stage_values, keys).T

    def act(self, params, option, obs, stage_values, key, deterministic=False):
        """Algorithm 4 line 2 for a batch of envs, each under its own option: actions [E, A].
        Only the options with an actor run one; the others' actions are all default."""
        keys = jax.random.split(key, self.num_options)
        e = jnp.arange(obs.shape[0])
        defaults = jax.vmap(self.spec.default_actions)(obs, stage_values)  # [E, N, A]
        idx = np.flatnonzero(self.spec.has_actor)
        if idx.size == 0:
            return defaults[e, option]
        a_sub, _ = jax.vmap(
            lambda p, k, kk: self.nets.sample_action(
                p, obs * self.actor_mask[k], self.learned[k], kk, deterministic
            )
        )(_take(params["actor"], idx), jnp.asarray(idx), keys[idx])  # [N_actor, E, A]
        row = np.zeros(self.num_options, np.int32)  # an option without actor reads row 0, unused
        row[idx] = np.arange(idx.size)
        learned = a_sub[jnp.asarray(row)[option], e]
        return self.spec.combine(option, learned, defaults[e, option])

    def termination_probs(self, params, option, obs):
        """β_ω(s) of each env's current option: [E]."""
        if not self.spec.terminates:
            return jnp.zeros(obs.shape[:1])
        b_all = jax.vmap(lambda p, k: self.nets.termination_prob(p, obs * self.term_mask[k]))(
            params["termination"], jnp.arange(self.num_options)
        )
        return b_all[option, jnp.arange(obs.shape[0])]

    def collect(self, ts: TrainState, key: jax.Array, t: jax.Array | None = None):
        """One vectorised rollout step (Algorithm 4, T = 1) and its storage (Algorithm 5 l. 5).

        `t` is the vectorised-step index (unbatched; see `chunk`)."""
        action = self._rollout_action(ts, key)
        with jax.named_scope("env_step"):
            nxt = self.benv.step(ts.env_state, action, t)
        return self._store(ts, key, action, nxt)

    def _rollout_action(self, ts: TrainState, key: jax.Array) -> jax.Array:
        """The combined action of every env in its current option (Algorithm 4 lines 2-3)."""
        env_state = ts.env_state
        with jax.named_scope("act"):
            return self.act(
                ts.params,
                ts.option,
                env_state.obs,
                env_state.info["stage_values"],
                jax.random.split(key, 5)[0],
            )

    def task_reward(self, nxt, option: jax.Array) -> jax.Array:
        """A step's reward before the bonus, in training and evaluation alike: SAC's is
        Φ_task(s') − Φ_task(s) (Chapter 4); the options agents' is the option in use's under
        `AgentConfig.option_reward` (Def. 7, Eq. 3.7, unless ablated)."""
        if self.spec.execution == "sac":
            return nxt.reward
        return option_reward_by_scheme(
            nxt.info["subtask_rewards"], option, self.agent.option_reward
        )

    def last_option_holds(self, option: jax.Array, stage_values: jax.Array) -> jax.Array:
        """Where evaluation's "last-holds" keeps the option: the chain's last option at a state
        whose leading gates are open up to its group (the door's pull with the handle grasped,
        bring_ball's place with the ball grasped). `option` [...], `stage_values` [..., N]."""
        last = self.spec.num_options - 1
        group = int(option_groups(self.env.task)[last])
        return (option == last) & (progress(self.env.task, stage_values) >= group)

    def _store(self, ts: TrainState, key: jax.Array, action: jax.Array, nxt):
        """The rest of `collect` once the envs have stepped to `nxt`: reward, count bonus,
        termination and next option, replay insert, episode statistics."""
        _, k_term, k_next, k_first, k_val = jax.random.split(key, 5)
        env_state, option = ts.env_state, ts.option
        obs, sv = env_state.obs, env_state.info["stage_values"]
        s2, sv2 = nxt.info["final_obs"], nxt.info["final_stage_values"]

        task_reward = self.task_reward(nxt, option)
        counts, bonus = ts.counts, jnp.zeros_like(task_reward)
        if self.spec.bonus_option is not None:
            visit = option == self.spec.bonus_option
            counts, bonus = count_and_bonus(
                counts, nxt.info["count_cell"], self.count_xi, visit, axis_name=self.axis
            )
        reward = task_reward + bonus

        with jax.named_scope("terminate"):
            beta = self.termination_probs(ts.params, option, s2)
            terminate = jax.random.uniform(k_term, beta.shape) < beta
            # Option values at the state each env goes on from: s' where the episode continues
            # (the successor pick on termination), the fresh initial state where it was reset.
            values = self.all_option_values(ts.params, ts.target_critic, nxt, k_val)
            new_option = next_option(
                self.spec, option, terminate, values, k_next, self.agent.option_temperature
            )
            done = nxt.done > 0.5
            start = first_option(self.spec, values, k_first, self.agent.option_temperature)
            new_option = jnp.where(done, start, new_option)

        transition = {
            "obs": obs,
            "stage_values": sv,
            "action": action,
            "reward": reward,
            "next_obs": s2,
            "next_stage_values": sv2,
            "done": jnp.zeros_like(reward),  # no terminal states: truncation bootstraps
        }
        with jax.named_scope("replay_insert"):
            rb = replay.insert(ts.replay, option, transition)

        potential = nxt.metrics["task_potential"]
        ep_return = ts.ep_return + task_reward
        ep_bonus = ts.ep_bonus + bonus
        ep_max = jnp.maximum(ts.ep_max_potential, potential)
        n = self.num_options
        onehot = jax.nn.one_hot(option, n)
        finite_step = jnp.isfinite(obs).all(-1) & jnp.isfinite(action).all(-1)
        finite_next = jnp.isfinite(s2).all(-1)
        # An execution of `option` ends where it terminates or its episode does: its whole
        # duration is counted then, however many chunks it ran across.
        age, finished = ts.option_age + 1, terminate | done
        ended = onehot * finished[:, None]
        stats = {
            "episodes": done.sum(),
            "max_potential_sum": jnp.where(done, ep_max, 0.0).sum(),
            "return_sum": jnp.where(done, ep_return, 0.0).sum(),
            "bonus_sum": jnp.where(done, ep_bonus, 0.0).sum(),
            "option_steps": onehot.sum(0),
            "option_ends": ended.sum(0),
            "option_end_steps": (ended * age[:, None]).sum(0),
            "beta_sum": (onehot * beta[:, None]).sum(0),
            "reward_sum": reward.sum(),
            # Steps whose s' went non-finite from a finite s and action: the simulation diverged.
            "sim_diverged": (finite_step & ~finite_next).sum(),
            # Steps to a finite s' whose stage values or reward are not: the task's potentials or
            # gates (Def. 5-7) diverged, before any of it reaches the learner.
            "task_diverged": (
                finite_step & finite_next & ~(jnp.isfinite(sv2).all(-1) & jnp.isfinite(reward))
            ).sum(),
        }
        if "contacts_at_cap" in nxt.metrics:  # steps whose solver had as many contacts as it keeps
            stats["cap_steps"] = nxt.metrics["contacts_at_cap"].sum()
        ts = ts.replace(
            env_state=nxt,
            option=new_option,
            replay=rb,
            counts=counts,
            env_steps=ts.env_steps + 1,
            ep_return=jnp.where(done, 0.0, ep_return),
            ep_bonus=jnp.where(done, 0.0, ep_bonus),
            ep_max_potential=jnp.where(done, 0.0, ep_max),
            option_age=jnp.where(finished, 0, age),
        )
        return ts, stats

    # --- learning -------------------------------------------------------------------------------

    def option_loss(self, own, omega, target_own, params_all, targets_all, batch, key):
        """Algorithm 5 lines 10-13 for option `omega`: (loss, aux); grads wrt `own` only.

        The sum of `value_loss` (lines 10, 11 and 13) and `actor_loss` (line 12), which `update`
        differentiates apart: the actor loss only for the options that have an actor."""
        l_value, aux = self.value_loss(own, omega, target_own, params_all, targets_all, batch, key)
        l_actor, aux_actor = self.actor_loss(own["actor"], own["critic"], omega, batch, key)
        l_actor = self.has_actor[omega] * l_actor
        return l_value + l_actor, {**aux, **aux_actor, "actor_loss": l_actor}

    def value_loss(self, own, omega, target_own, params_all, targets_all, batch, key):
        """Critic (lines 10-11) and termination (line 13) losses of option `omega`: (loss, aux).
        No gradient reaches `own["actor"]`: the target's actions come from a frozen copy."""
        frozen_actor = jax.lax.stop_gradient(own["actor"])
        v_own, v_next = self.next_values(
            omega, frozen_actor, target_own, params_all, targets_all, batch, key
        )
        return self.value_loss_given(own, omega, batch, v_own, v_next)

    def target_options(self) -> np.ndarray:
        """The options k [N, K] whose values Q(s', k) option ω's target needs (static): ω and
        its chain successor ω'; every option (V_Ω, option-critic); ω alone (sac)."""
        n = self.num_options
        if self.spec.execution == "options-chain":
            return np.stack([np.arange(n), chain_next(np.arange(n), n)], axis=1)
        if self.spec.execution == "option-critic":
            return np.tile(np.arange(n), (n, 1))
        return np.arange(n)[:, None]

    def _value_keys(self, key):
        """The keys [K] of the target's action samples for one option's loss `key`."""
        k_own, k_next, _ = jax.random.split(key, 3)  # the third is the actor loss's
        if self.spec.execution == "options-chain":
            return jnp.stack([k_own, k_next])
        if self.spec.execution == "option-critic":
            return jax.random.split(k_next, self.num_options)
        return k_own[None]

    def _own_and_next(self, values, omega):
        """(Q(s', ω), Q(s', ω') or V_Ω(s')) [B] from the values [K, B] of `target_options`."""
        if self.spec.execution == "options-chain":
            return values[0], values[1]
        if self.spec.execution == "option-critic":
            probs = jax.nn.softmax(values / self.agent.option_temperature, axis=0)
            # Q(s', ω) is the same sample as inside V_Ω: a lower-variance advantage.
            return values[omega], jnp.sum(probs * values, axis=0)
        return values[0], values[0]

    def next_values(self, omega, actor_own, target_own, params_all, targets_all, batch, key):
        """Q(s', ω) and Q(s', ω') (or V_Ω(s')) [B] for option `omega` (traced) on its batch, from
        the target critics: the reference for `target_values`, which computes every option's."""
        s2, sv2 = batch["next_obs"], batch["next_stage_values"]
        keys = self._value_keys(key)
        value = lambda p, c, k, kk: self.option_value(p, c, k, s2, sv2, kk)[0]  # noqa: E731
        if self.spec.execution == "options-chain":
            # Q(s', ω) and Q(s', ω') as one evaluation vmapped over the pair (ω, ω'), not two.
            nxt = chain_next(omega, self.num_options)
            pair = lambda own_x, all_x: jax.tree.map(  # noqa: E731
                lambda o, x: jnp.stack([o, x[nxt]]), own_x, all_x
            )
            values = jax.vmap(value)(
                pair(actor_own, params_all["actor"]),
                pair(target_own, targets_all),
                jnp.stack([omega, nxt]),
                keys,
            )
        elif self.spec.execution == "option-critic":
            n = self.num_options
            values = jax.vmap(value)(params_all["actor"], targets_all, jnp.arange(n), keys)
        else:
            values = value(actor_own, target_own, omega, keys[0])[None]
        return self._own_and_next(values, omega)

    def target_values(self, params, target_critic, batch, keys):
        """`next_values` of every option on its own batch at once, ([N, B], [N, B]): the
        evaluations Q(s'_ω, k) of `target_options` flattened into one static list, so that
        the options without an actor skip the actor (`option_values_at`)."""
        ks = self.target_options()
        n, k = ks.shape
        reads = np.repeat(np.arange(n), k)  # the batch each evaluation reads
        value_keys = jax.vmap(self._value_keys)(keys).reshape(n * k, *keys.shape[1:])
        s2, sv2 = batch["next_obs"], batch["next_stage_values"]
        values = self.option_values_at(
            params["actor"], target_critic, ks.ravel(), s2, sv2, value_keys, reads
        )
        values = values.reshape(n, k, -1)
        return jax.vmap(self._own_and_next)(values, jnp.arange(n))

    def value_loss_given(self, own, omega, batch, v_own, v_next):
        """`value_loss` given the target's option values Q(s', ω) and Q(s', ω') or V_Ω(s')."""
        cfg = self.agent
        s, a, s2 = batch["obs"], batch["action"], batch["next_obs"]
        if self.spec.terminates:
            beta = self.nets.termination_prob(own["termination"], s2 * self.term_mask[omega])
        else:
            beta = jnp.zeros(s2.shape[:1])
        kappa = self.kappa[omega]
        u_hat = losses.arrival_value(jax.lax.stop_gradient(beta), v_own, v_next, kappa)
        y = losses.critic_target(batch["reward"], batch["done"], cfg.gamma, u_hat)
        q = self.nets.q_values(own["critic"], s * self.critic_mask[omega], a)
        l_critic = losses.critic_loss(q, y)
        l_term = (
            losses.termination_loss(beta, v_own, v_next, kappa) if self.spec.terminates else 0.0
        )
        # What terminating is worth over continuing at s', which β's update follows: per state
        # the termination loss is least at β = σ(gain / κ) (docs/learner.md, "Diagnostics").
        gain = (v_next - v_own).mean() if self.spec.terminates else 0.0
        aux = {
            "critic_loss": l_critic,
            "termination_loss": jnp.asarray(l_term),
            "q_mean": q.mean(),
            "switch_gain": jnp.asarray(gain),
        }
        return l_critic + l_term, aux

    def actor_loss(self, actor, critic, omega, batch, key):
        """The actor loss of option `omega` (line 12) against its own critic, held fixed:
        (loss, aux). Meaningful only for an option with an actor (learned action dims)."""
        k_pi = jax.random.split(key, 3)[2]
        s, sv = batch["obs"], batch["stage_values"]
        a_l, logp = self.nets.sample_action(
            actor, s * self.actor_mask[omega], self.learned[omega], k_pi
        )
        default = jax.vmap(self.spec.default_actions)(s, sv)[:, omega]
        a_pi = jnp.where(self.learned[omega], a_l, default)
        q_pi = self.nets.q_values(
            jax.lax.stop_gradient(critic), s * self.critic_mask[omega], a_pi
        ).min(0)
        l_actor = losses.actor_loss(self.alpha[omega], logp, q_pi)
        return l_actor, {"actor_loss": l_actor, "entropy": -logp.mean()}

    def update(self, ts: TrainState, key: jax.Array):
        """One gradient step of every option at once, each on its own batch (vmapped)."""
        cfg, n = self.agent, self.num_options
        k_sample, k_loss = jax.random.split(key)
        with jax.named_scope("replay_sample"):
            batch = replay.sample(ts.replay, k_sample, cfg.batch_size)  # [N, B, ...]
        ready = ts.replay.size >= max(cfg.batch_size, cfg.learning_starts)
        if self.axis:  # every shard updates, or none: the parameters stay replicated
            ready = jax.lax.pmin(ready.astype(jnp.int32), self.axis) > 0
        with jax.named_scope("losses"):
            grads, aux = self.option_grads(
                ts.params, ts.target_critic, batch, jax.random.split(k_loss, n)
            )

        def one(omega, own, opt_own, target_own, grads, aux, ready_o):
            if self.axis:
                grads, aux = jax.lax.pmean((grads, aux), self.axis)
            with jax.named_scope("optimizer"):
                new_own, new_opt = {}, {}
                for r in ROLES:
                    upd, new_opt[r] = self.tx.update(grads[r], opt_own[r])
                    lr = self.lr[r][omega]
                    new_own[r] = jax.tree.map(lambda p, u, lr=lr: p - lr * u, own[r], upd)
                new_target = jax.tree.map(
                    lambda t, p: (1 - cfg.tau) * t + cfg.tau * p, target_own, new_own["critic"]
                )
                keep = lambda new, old: _where(ready_o, new, old)  # noqa: E731
                out = keep(new_own, own), keep(new_opt, opt_own), keep(new_target, target_own)
            return (*out, aux)

        params, opt_state, target, aux = jax.vmap(one)(
            jnp.arange(n), ts.params, ts.opt_state, ts.target_critic, grads, aux, ready
        )
        aux = {k: jnp.where(ready, v, 0.0) for k, v in aux.items()}
        aux["updated"] = ready.astype(jnp.float32)
        ts = ts.replace(
            params=params,
            opt_state=opt_state,
            target_critic=target,
            grad_steps=ts.grad_steps + jnp.any(ready),
        )
        return ts, aux

    def option_grads(self, params, target_critic, batch, keys):
        """Every option's gradients of `option_loss` wrt its own networks, and its aux, [N, ...]:
        the critic and termination losses vmapped over all options, the actor losses over those
        with an actor (`_actor_grads`). `batch` and `keys` are per option."""

        def value_grads(omega, own, batch_o, v_own, v_next):
            def loss(critic_and_termination):
                own_ct = {**own, **critic_and_termination}
                return self.value_loss_given(own_ct, omega, batch_o, v_own, v_next)

            return jax.grad(loss, has_aux=True)(
                {"critic": own["critic"], "termination": own["termination"]}
            )

        with jax.named_scope("targets"):
            v_own, v_next = self.target_values(params, target_critic, batch, keys)
        n = self.num_options
        grads, aux = jax.vmap(value_grads)(jnp.arange(n), params, batch, v_own, v_next)
        grads["actor"], aux_actor = self._actor_grads(params, batch, keys)
        return grads, {**aux, **aux_actor}

    def _actor_grads(self, params, batch, keys):
        """The actor losses' gradients [N, ...] and their aux, computed for the options with an
        actor only (a static subset, vmapped); zeros for the others (grasp, in both thesis
        tasks), whose actor loss would cost an actor and a twin critic forward and backward
        pass for nothing."""
        idx = np.flatnonzero(self.spec.has_actor)
        n = self.num_options
        zeros = jax.tree.map(jnp.zeros_like, params["actor"])
        if idx.size == 0:
            return zeros, {"actor_loss": jnp.zeros((n,)), "entropy": jnp.zeros((n,))}

        def grads_of(omega, actor, critic, batch_o, key_o):
            return jax.grad(self.actor_loss, has_aux=True)(actor, critic, omega, batch_o, key_o)

        g, aux = jax.vmap(grads_of)(
            jnp.asarray(idx),
            *(_take(x, idx) for x in (params["actor"], params["critic"], batch, keys)),
        )
        if idx.size == n:
            return g, aux
        put = lambda full, sub: full.at[idx].set(sub)  # noqa: E731
        return jax.tree.map(put, zeros, g), jax.tree.map(lambda a: put(jnp.zeros((n,)), a), aux)

    def step(self, ts: TrainState, t: jax.Array | None = None):
        """One vectorised step: a rollout step of every env, then `updates_per_step` updates."""
        return self._step(ts, t, _unbatched, self.benv.step)

    def _step(self, ts, t, over_seeds, env_step):
        """`step`, with everything but the env step mapped by `over_seeds` (identity, or a vmap
        over a seed axis that `env_step` folds into its batch of envs)."""
        keys = over_seeds(lambda k: tuple(jax.random.split(k, 3)))(ts.rng)
        rng, k_collect, k_update = keys
        ts = ts.replace(rng=rng)
        with jax.named_scope("rollout"):
            action = over_seeds(self._rollout_action)(ts, k_collect)
            with jax.named_scope("env_step"):
                nxt = env_step(ts.env_state, action, t=t)
            ts, stats = over_seeds(self._store)(ts, k_collect, action, nxt)
        ts, aux = over_seeds(self._updates)(ts, k_update)
        stats.update(aux)
        return ts, stats

    def _updates(self, ts: TrainState, key: jax.Array):
        """`updates_per_step` gradient steps under one scan; their statistics summed."""

        def grad_step(carry, k):
            with jax.named_scope("update"):
                carry, aux = self.update(carry, k)
            return carry, aux

        ts, aux = jax.lax.scan(grad_step, ts, jax.random.split(key, self.agent.updates_per_step))
        return ts, {k: v.sum(0) for k, v in aux.items()}

    def chunk(self, ts: TrainState, t0: jax.Array | None = None):
        """`chunk_steps` vectorised steps under one scan; returns (state, chunk metrics).

        `t0` is the vectorised-step index at the chunk's start (chunk index × chunk_steps). Pass
        it unbatched when the chunk runs under vmap (seeds) or shard_map: episodes are
        synchronous, so the auto-reset can then be a real branch taken once per episode; with a
        batched condition XLA would run the reset at every step.
        """
        return self._chunk(ts, t0, _unbatched, self.step)

    def chunk_seeds(self, ts: TrainState, t0: jax.Array):
        """`jax.vmap(chunk, in_axes=(0, None))` over a leading seed axis of `ts`, the same values,
        but with the seeds folded into the env batch explicitly: the env step is traced once, at
        S x E envs. Under a plain vmap it was traced twice (at E, then at S x E through
        `folded_vmap`'s batching rule), which doubled the chunk's trace time
        (benchmarks/trace_time.py)."""
        num_seeds = jax.tree.leaves(ts.rng)[0].shape[0]
        over_seeds = functools.partial(vmap_leading, size=num_seeds)

        def step(ts, t):
            return self._step(ts, t, over_seeds, fold_seeds(self.benv.step, num_seeds))

        return self._chunk(ts, t0, over_seeds, step)

    def _chunk(self, ts, t0, over_seeds, step):
        self.trace_count += 1
        n = self.train_cfg.chunk_steps
        steps = None if t0 is None else t0 + jnp.arange(n, dtype=jnp.int32)
        ts, stats = jax.lax.scan(step, ts, steps, length=n)
        sums = jax.tree.map(lambda x: x.sum(0), stats)
        return over_seeds(self._chunk_metrics)(ts, sums)

    def _chunk_metrics(self, ts: TrainState, sums: dict):
        """A chunk's summed rollout and update statistics -> (state, namespaced metrics)."""
        if self.axis:  # rollout statistics add up over shards; losses are already shard means
            sums.update(jax.lax.psum({k: sums[k] for k in ROLLOUT_STATS if k in sums}, self.axis))
        metrics = summarize(sums, self.spec.names)
        # The running episodes' max Φ_task so far, mean over envs: a 500-step episode spans many
        # chunks, so this is the one potential figure a chunk has before any episode ends.
        running = ts.ep_max_potential.mean()
        if self.axis:
            running = jax.lax.pmean(running, self.axis)
        metrics["train/running_max_task_potential"] = running
        for name, leaves in (
            ("params", jax.tree.leaves(ts.params)),
            ("obs", [ts.env_state.obs]),
        ):
            finite = jnp.all(jnp.stack([jnp.isfinite(x).all() for x in leaves]))
            if self.axis:
                finite = jax.lax.pmin(finite.astype(jnp.int32), self.axis) > 0
            metrics[f"health/finite_{name}"] = finite
        # A diverged simulation stops the run in the chunk it happened, even where an auto-reset
        # has since replaced its NaN state and the parameters have not yet learnt from it.
        metrics["health/sim_diverged"] = sums["sim_diverged"]
        metrics["health/task_diverged"] = sums["task_diverged"]
        metrics["health/finite"] = (
            metrics["health/finite_params"]
            & metrics["health/finite_obs"]
            & (sums["sim_diverged"] == 0)
            & (sums["task_diverged"] == 0)
        )
        return ts, metrics

    def train(self, key: jax.Array, progress: Callable | None = None):
        """Pure end-to-end training: init + every chunk under one scan; metrics stacked [C, ...]."""

        def body(ts, c):
            ts, metrics = self.chunk(ts, c * self.train_cfg.chunk_steps)
            if progress is not None:
                jax.debug.callback(progress, ts.env_steps * self.train_cfg.num_envs, metrics)
            return ts, metrics

        ts = self.init(key)
        return jax.lax.scan(body, ts, jnp.arange(self.train_cfg.num_chunks, dtype=jnp.int32))

    # --- evaluation -----------------------------------------------------------------------------

    def evaluate(
        self,
        params,
        target_critic,
        key,
        num_episodes: int,
        deterministic=True,
        record=False,
        terminations="sampled",
    ):
        """Whole episodes; `deterministic` takes the actors' mean actions and the argmax of π_Ω.

        Terminations stay Bernoulli samples of β (Algorithm 4, line 5: the entropy term of
        Eq. 3.8 keeps β away from 0 and 1 wherever the option values agree, so the policy the
        options learned is the sampled one) unless `terminations` (EVAL_TERMINATIONS) names an
        analysis: "greedy" terminates where β > 0.5, the more likely outcome; "last-holds" keeps
        the chain's last option while its gates are open. Returns per-step `task_potential`
        (of s'), `option` and `stage_values` (of the state it acted in), `reward`, and at s'
        the current option's `beta`, every option's value `option_values` [.., N] (from the
        target critics, as Û reads them) and `next_stage_values`, all [T, E, ...]; and the
        per-episode `max_potential`, `return` [E]. With `record`, also `data`: the env data of
        episode 0 after each step, [T, ...].
        """
        return self._evaluate(
            params,
            target_critic,
            key,
            num_episodes,
            deterministic,
            record,
            terminations=terminations,
        )

    def evaluate_seeds(
        self,
        params,
        target_critic,
        key,
        num_episodes: int,
        deterministic=True,
        record=False,
        terminations="sampled",
    ):
        """`jax.vmap(evaluate, in_axes=(0, 0, None))` over the seed axis of the networks, every
        seed on the same episodes (`key`), with the seeds' envs stepped as one batch (see
        `chunk_seeds`). Outputs [S, T, E, ...] and [S, E]; with `record`, `data` is seed 0's
        episode 0 alone, [T, ...] (the one episode a video shows)."""
        num_seeds = jax.tree.leaves(params)[0].shape[0]
        return self._evaluate(
            params,
            target_critic,
            key,
            num_episodes,
            deterministic,
            record,
            terminations=terminations,
            num_seeds=num_seeds,
        )

    def _evaluate(
        self,
        params,
        target_critic,
        key,
        num_episodes,
        deterministic,
        record,
        *,
        terminations: str,
        num_seeds: int | None = None,
    ):
        check_terminations(terminations, self.spec.execution)
        benv = BatchedEnv(self.env, num_episodes)
        if num_seeds is None:
            over, env_step, reset = _unbatched, benv.step, benv.reset
        else:
            over = functools.partial(vmap_leading, size=num_seeds)
            env_step = fold_seeds(benv.step, num_seeds)
            key = jnp.broadcast_to(key, (num_seeds, *key.shape))
            reset_from_keys = fold_seeds(benv.reset_from_keys, num_seeds)
            reset = lambda k: reset_from_keys(jax.vmap(benv.env_keys)(k))  # noqa: E731
        k_reset, k_val, k_first, k_run = over(lambda k: tuple(jax.random.split(k, 4)))(key)
        state = reset(k_reset)

        def start(params, target_critic, state, k_val, k_first):
            values = self.all_option_values(params, target_critic, state, k_val)
            temperature = self.agent.option_temperature
            return first_option(self.spec, values, k_first, temperature, greedy=deterministic)

        def act(params, option, state, k_act):
            obs, sv = state.obs, state.info["stage_values"]
            return self.act(params, option, obs, sv, k_act, deterministic)

        def after(params, target_critic, option, state, nxt, k_term, k_next, k_val):
            r = self.task_reward(nxt, option)
            s2 = nxt.info["final_obs"]
            beta = self.termination_probs(params, option, s2)
            if terminations == "greedy":
                terminate = beta > 0.5
            else:
                terminate = jax.random.uniform(k_term, beta.shape) < beta
            sv2 = nxt.info["final_stage_values"]
            if terminations == "last-holds":
                terminate = terminate & ~self.last_option_holds(option, sv2)
            # Every option's value at s', for option-critic's choice and for the switching
            # diagnostics of every options agent (`seqsoac_jax.evaluation.switching`).
            values2 = self.every_option_value(params, target_critic, s2, sv2, k_val)
            new_option = next_option(
                self.spec,
                option,
                terminate,
                values2,
                k_next,
                self.agent.option_temperature,
                greedy=deterministic,
            )
            out = {
                "task_potential": nxt.metrics["task_potential"],
                "option": option,
                "stage_values": state.info["stage_values"],
                "reward": r,
                "beta": beta,
                "option_values": values2,
                "next_stage_values": sv2,
            }
            if "contacts_at_cap" in nxt.metrics:  # envs with a contact cap (envs.base)
                out["contacts_at_cap"] = nxt.metrics["contacts_at_cap"]
            return new_option, out

        option = over(start)(params, target_critic, state, k_val, k_first)

        def body(carry, xs):
            k, t = xs
            state, option = carry
            k_act, k_term, k_next, k_val = over(lambda k: tuple(jax.random.split(k, 4)))(k)
            action = over(act)(params, option, state, k_act)
            nxt = env_step(state, action, t=t)
            new_option, out = over(after)(
                params, target_critic, option, state, nxt, k_term, k_next, k_val
            )
            if record:  # episode 0 (of seed 0)
                first = (lambda x: x[0]) if num_seeds is None else (lambda x: x[0, 0])
                out["data"] = jax.tree.map(first, nxt.data)
            return (nxt, new_option), out

        length = self.env.episode_length
        step_keys = over(lambda k: jax.random.split(k, length))(k_run)
        if num_seeds is not None:  # scan over time: [S, T, ...] -> [T, S, ...] and back
            step_keys = jnp.moveaxis(step_keys, 0, 1)
        steps = (step_keys, jnp.arange(length, dtype=jnp.int32))
        _, traj = jax.lax.scan(body, (state, option), steps)
        if num_seeds is not None:
            data = traj.pop("data", None)
            traj = jax.tree.map(lambda x: jnp.moveaxis(x, 0, 1), traj)
            if data is not None:
                traj["data"] = data
        traj["max_potential"] = traj["task_potential"].max(-2)
        traj["return"] = traj["reward"].sum(-2)
        return traj


def vmap_leading(f, size: int, in_axes=0, axis_name: str | None = None):
    """`jax.vmap(f, in_axes, axis_name=axis_name)` over a leading axis of `size`; for size 1, `f`
    on the squeezed inputs with the axis put back on its outputs. The same values, but nothing
    is batched: tracing a vmap of the chunk batches every op of its scan (the MJX step's loops
    included) a second time, which took most of the CPU quickstart's one-seed lowering time
    (benchmarks/RESULTS.md)."""
    if size != 1:
        return jax.vmap(f, in_axes=in_axes, axis_name=axis_name)

    def one(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        squeezed = [
            a if ax is None else jax.tree.map(lambda x: x[0], a)
            for a, ax in zip(args, axes, strict=True)
        ]
        return jax.tree.map(lambda x: x[None], f(*squeezed))

    return one


def _unbatched(f):
    return f


def fold_seeds(f, num_seeds: int):
    """`f` on positional inputs with a leading seed axis [S, E, ...] as one batch [S * E, ...];
    keyword arguments (a step index) pass through unbatched. The outputs get their seed axis
    back."""

    def fold(x):
        return x.reshape((x.shape[0] * x.shape[1], *x.shape[2:]))

    def unfold(x):
        return x.reshape((num_seeds, x.shape[0] // num_seeds, *x.shape[1:]))

    def g(*args, **unbatched):
        return jax.tree.map(unfold, f(*jax.tree.map(fold, args), **unbatched))

    return g


# The per-option update statistics (`value_loss_given`, `actor_loss`), averaged over updates.
UPDATE_METRICS = (
    "critic_loss",
    "actor_loss",
    "termination_loss",
    "q_mean",
    "switch_gain",
    "entropy",
)


def summarize(sums: dict, names: tuple[str, ...]) -> dict:
    """Chunk sums -> namespaced metrics (pure jnp; NaN where no episode, or for an option's mean
    duration no execution of it, ended in the chunk)."""
    eps = sums["episodes"]
    per_ep = lambda k: jnp.where(eps > 0, sums[k] / jnp.maximum(eps, 1), jnp.nan)  # noqa: E731
    steps = sums["option_steps"]
    upd = jnp.maximum(sums["updated"], 1.0)
    out = {
        "train/episodes": eps,
        "train/max_task_potential": per_ep("max_potential_sum"),
        "train/episode_return": per_ep("return_sum"),
        "train/episode_bonus": per_ep("bonus_sum"),
    }
    for i, name in enumerate(names):
        out[f"options/{name}/share"] = steps[i] / jnp.maximum(steps.sum(), 1.0)
        ends = sums["option_ends"][i]
        out[f"options/{name}/executions"] = ends  # executions of the option that ended
        out[f"options/{name}/mean_duration"] = jnp.where(
            ends > 0, sums["option_end_steps"][i] / jnp.maximum(ends, 1.0), jnp.nan
        )
        out[f"options/{name}/mean_beta"] = sums["beta_sum"][i] / jnp.maximum(steps[i], 1.0)
        for k in UPDATE_METRICS:
            out[f"loss/{name}/{k}"] = sums[k][i] / upd[i]
    out["train/updates"] = sums["updated"].sum()
    if "cap_steps" in sums:
        # The share of env steps whose last physics step had as many contacts within margin as
        # the config's cap passes to the solver (`max_contact_points`): where it may have
        # dropped one, and the physics differs from the uncapped model's.
        out["physics/contacts_at_cap"] = sums["cap_steps"] / jnp.maximum(steps.sum(), 1.0)
    return out


def replicate_seeds(learner: Learner, key: jax.Array, num_seeds: int) -> TrainState:
    """A batch of independent TrainStates on a leading seed axis."""
    return jax.vmap(learner.init)(jax.random.split(key, num_seeds))
