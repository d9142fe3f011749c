"""The SeqSOAC learner: objectives, option logic, replay routing, update isolation, one program."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from counted_switches import CountedSwitches

from envs.base import transition_fields
from envs.switches import Switches
from seqsoac_jax import losses, replay
from seqsoac_jax.config import AgentConfig, TrainConfig
from seqsoac_jax.evaluation import (
    option_groups,
    option_use,
    progress,
    reward_ledger,
    switch_gains,
    switching,
    undone,
)
from seqsoac_jax.networks import bernoulli_entropy
from seqsoac_jax.options import AgentSpec, chain_next, first_option, next_option, option_policy
from seqsoac_jax.tasks import (
    OPTION_REWARDS,
    option_reward_by_scheme,
    option_reward_from_subtask_rewards,
)
from seqsoac_jax.train import Learner

TINY = dict(
    actor_hidden=(16,),
    critic_hidden=(16,),
    termination_hidden=(8,),
    batch_size=8,
    buffer_size=256,
    learning_starts=8,
)


@pytest.fixture(scope="module")
def env():
    return Switches()


@pytest.fixture(scope="module")
def learner(env):
    return Learner(env, AgentConfig(**TINY), TrainConfig(num_envs=4, chunk_steps=5))


# --- objectives on hand-computed numbers -------------------------------------------------------


def test_arrival_value_and_targets_by_hand():
    beta, v_own, v_next, kappa = (
        jnp.array([0.3, 0.0]),
        jnp.array([2.0, 1.0]),
        jnp.array([5.0, 4.0]),
        0.5,
    )
    h = -(0.3 * math.log(0.3) + 0.7 * math.log(0.7))
    u = losses.arrival_value(beta, v_own, v_next, kappa)
    np.testing.assert_allclose(u, [0.7 * 2 + 0.3 * 5 + 0.5 * h, 1.0], rtol=1e-5, atol=1e-5)
    y = losses.critic_target(jnp.array([1.0, -1.0]), jnp.zeros(2), 0.98, u)
    np.testing.assert_allclose(y, [1 + 0.98 * float(u[0]), -1 + 0.98 * 1.0], atol=1e-4)
    q = jnp.array([[1.0, 2.0], [0.0, 0.0]])
    assert float(losses.critic_loss(q, jnp.array([2.0, 2.0]))) == pytest.approx(0.5 + 4.0)
    assert float(losses.actor_loss(0.1, jnp.array([-1.0, 1.0]), jnp.array([3.0, 5.0]))) == (
        pytest.approx(-4.0)
    )
    assert float(bernoulli_entropy(jnp.array(0.5))) == pytest.approx(math.log(2))


def test_termination_gradient_follows_the_advantage_and_the_entropy():
    """Line 13: ascent on Û raises β where the next option is worth more, lowers it otherwise;
    with equal values the κ H(β) term pulls β towards 0.5 (Section 3.5)."""

    def grad_logit(logit, v_own, v_next, kappa):
        f = lambda z: losses.termination_loss(jax.nn.sigmoid(z), v_own, v_next, kappa)  # noqa: E731
        return float(jax.grad(f)(jnp.array(logit)))

    assert grad_logit(0.0, 1.0, 3.0, 0.0) < 0  # loss falls as β rises: β goes up
    assert grad_logit(0.0, 3.0, 1.0, 0.0) > 0
    assert grad_logit(2.0, 1.0, 1.0, 0.5) > 0  # β = 0.88 drifts down to 0.5
    assert grad_logit(-2.0, 1.0, 1.0, 0.5) < 0
    # dÛ/dβ = (v_next - v_own) + κ log((1 - β)/β); times dβ/dz = β(1 - β).
    b = 1 / (1 + math.exp(-0.7))
    expected = -((3.0 - 1.0) + 0.5 * math.log((1 - b) / b)) * b * (1 - b)
    assert grad_logit(0.7, 1.0, 3.0, 0.5) == pytest.approx(expected, rel=1e-4)


def test_option_loss_critic_target_matches_a_hand_composition(learner):
    """The critic's target inside the learner is r + γ Û with Û built from the target critics of
    ω and of the chain's successor ω' (Algorithm 5 line 10)."""
    ts = learner.init(jax.random.PRNGKey(1))
    rng = np.random.default_rng(0)
    b, obs_size = 8, learner.env.observation_size
    batch = {
        "obs": jnp.asarray(rng.normal(size=(b, obs_size)), jnp.float32),
        "stage_values": jnp.ones((b, 5)),
        "action": jnp.asarray(rng.uniform(-1, 1, (b, 3)), jnp.float32),
        "reward": jnp.asarray(rng.normal(size=b), jnp.float32),
        "next_obs": jnp.asarray(rng.normal(size=(b, obs_size)), jnp.float32),
        "next_stage_values": jnp.ones((b, 5)),
        "done": jnp.zeros(b),
    }
    omega, key = 4, jax.random.PRNGKey(7)
    own = jax.tree.map(lambda x: x[omega], ts.params)
    target_own = jax.tree.map(lambda x: x[omega], ts.target_critic)
    _, aux = learner.option_loss(own, omega, target_own, ts.params, ts.target_critic, batch, key)

    k_own, k_next, _ = jax.random.split(key, 3)
    nxt = 0  # the last option wraps to the first
    v_own, _, _ = learner.option_value(
        own["actor"], target_own, omega, batch["next_obs"], batch["next_stage_values"], k_own
    )
    v_next, _, _ = learner.option_value(
        jax.tree.map(lambda x: x[nxt], ts.params["actor"]),
        jax.tree.map(lambda x: x[nxt], ts.target_critic),
        nxt,
        batch["next_obs"],
        batch["next_stage_values"],
        k_next,
    )
    beta = learner.nets.termination_prob(
        own["termination"], batch["next_obs"] * learner.term_mask[omega]
    )
    kappa = learner.agent.kappa
    h = bernoulli_entropy(beta)
    y = batch["reward"] + learner.agent.gamma * ((1 - beta) * v_own + beta * v_next + kappa * h)
    q = learner.nets.q_values(
        own["critic"], batch["obs"] * learner.critic_mask[omega], batch["action"]
    )
    expected = float(jnp.sum(jnp.mean((q - y[None]) ** 2, axis=-1)))
    assert float(aux["critic_loss"]) == pytest.approx(expected, rel=1e-5)


# --- options -----------------------------------------------------------------------------------


def test_chain_next_wraps_around():
    np.testing.assert_array_equal(chain_next(jnp.arange(5), 5), [1, 2, 3, 4, 0])


def test_next_option_per_execution_model(env):
    chain = AgentSpec.from_env(env, "options-chain")
    opt = jnp.array([0, 2, 4, 4])
    term = jnp.array([True, False, True, False])
    key = jax.random.PRNGKey(0)
    np.testing.assert_array_equal(next_option(chain, opt, term, None, key), [1, 2, 0, 4])
    sac = AgentSpec.from_env(env, "sac")
    assert sac.num_options == 1 and sac.learned.all() and not sac.terminates


def test_option_critic_samples_from_the_softmax_over_option_values(env):
    spec = AgentSpec.from_env(env, "option-critic")
    values = jnp.array([1.0, 0.0, 2.0, -1.0, 0.5])
    n = 20000
    picks = next_option(
        spec,
        jnp.zeros(n, jnp.int32),
        jnp.ones(n, bool),
        jnp.broadcast_to(values, (n, 5)),
        jax.random.PRNGKey(3),
        temperature=0.7,
    )
    freq = np.bincount(np.asarray(picks), minlength=5) / n
    np.testing.assert_allclose(freq, option_policy(values, 0.7), atol=0.015)


def test_episodes_start_in_the_chains_first_option_or_one_from_pi_omega(env):
    """Reset: the chain starts every episode in its first option whatever the option values;
    option-critic picks from π_Ω's softmax (its argmax in evaluation). In training, the
    episode after an auto-reset starts there, whichever option the last one ended in."""
    values = jnp.broadcast_to(jnp.array([1.0, 0.0, 2.0, -1.0, 0.5]), (20000, 5))
    key = jax.random.PRNGKey(4)
    chain = AgentSpec.from_env(env, "options-chain")
    np.testing.assert_array_equal(first_option(chain, values, key), 0)
    oc = AgentSpec.from_env(env, "option-critic")
    freq = np.bincount(np.asarray(first_option(oc, values, key, 0.7)), minlength=5) / 20000
    np.testing.assert_allclose(freq, option_policy(values[0], 0.7), atol=0.015)
    np.testing.assert_array_equal(first_option(oc, values, key, greedy=True), 2)

    short = Switches(episode_length=6)
    lr = Learner(short, AgentConfig(**TINY), TrainConfig(num_envs=16, chunk_steps=3))
    ts = lr.init(jax.random.PRNGKey(0))
    # β = σ(10) at every state: every option hands on at every step.
    term = ts.params["termination"]["params"]
    term = {
        **term,
        "Dense_1": {
            "kernel": term["Dense_1"]["kernel"] * 0,
            "bias": term["Dense_1"]["bias"] * 0 + 10,
        },
    }
    ts = ts.replace(params={**ts.params, "termination": {"params": term}})
    chunk = jax.jit(lr.chunk)
    ts, _ = chunk(ts, jnp.int32(0))
    np.testing.assert_array_equal(ts.option, 3)  # three hand-overs: 0 -> 1 -> 2 -> 3
    ts, _ = chunk(ts, jnp.int32(3))  # the sixth step ended the episode (else 6 % 5 = 1)
    np.testing.assert_array_equal(ts.option, 0)


def test_default_action_merge(env, learner):
    obs = jnp.zeros((3, env.observation_size))
    sv = jnp.zeros((3, 5))
    option = jnp.array([0, 1, 4])
    params, key = learner.init(jax.random.PRNGKey(0)).params, jax.random.PRNGKey(1)
    actions = learner.act(params, option, obs, sv, key)
    assert float(actions[0, 2]) == -1.0 and float(actions[2, 2]) == -1.0  # move: press off
    np.testing.assert_array_equal(actions[1], [0.0, 0.0, 1.0])  # turn on: fixed entirely
    assert np.all(np.abs(np.asarray(actions[[0, 2], :2])) < 1.0)  # learned dims from the actor
    assert np.any(np.asarray(actions[[0, 2], :2]) != 0.0)
    # ... each env's from its own option's actor (only the options with an actor run one).
    keys = jax.random.split(key, learner.num_options)
    for e, k in ((0, 0), (2, 4)):
        own, _ = learner.nets.sample_action(
            jax.tree.map(lambda x, k=k: x[k], params["actor"]),
            obs * learner.actor_mask[k],
            learner.learned[k],
            keys[k],
        )
        np.testing.assert_allclose(actions[e, :2], own[e, :2], rtol=1e-6)


def test_option_critic_values_of_every_option_match_each_options_own(env):
    """π_Ω's option values evaluate the options without an actor apart, without one: the values
    equal `option_value` of each option on its own (Eq. 3.13 with the target critics)."""
    lr = Learner(env, AgentConfig(**TINY, execution="option-critic"), TrainConfig(num_envs=4))
    ts = lr.init(jax.random.PRNGKey(0))
    k_obs, k_sv, key = jax.random.split(jax.random.PRNGKey(1), 3)
    obs = jax.random.normal(k_obs, (6, env.observation_size))
    sv = jax.random.uniform(k_sv, (6, 5))
    values = lr.all_option_values(ts.params, ts.target_critic, None, key, obs, sv)
    keys = jax.random.split(key, lr.num_options)
    for k in range(lr.num_options):
        own = lr.option_value(
            jax.tree.map(lambda x, k=k: x[k], ts.params["actor"]),
            jax.tree.map(lambda x, k=k: x[k], ts.target_critic),
            k,
            obs,
            sv,
            keys[k],
        )[0]
        np.testing.assert_allclose(values[:, k], own, rtol=1e-5, atol=1e-6)


def test_masked_inputs_have_zero_gradient(learner):
    """The learner's own passes see each role's observation through that role's mask: the
    learned action dims (`act`), β (`termination_probs`) and the critic loss of Algorithm 5
    line 11 (`value_loss_given`, d/ds only through Q(s, ω, a)) have no gradient in the masked
    inputs, and some in the unmasked ones."""
    params = learner.init(jax.random.PRNGKey(0)).params
    b, key = 3, jax.random.PRNGKey(1)
    obs = jax.random.normal(key, (b, learner.env.observation_size))
    sv = jnp.zeros((b, learner.env.task.num_stages))
    batch = {
        "action": jax.random.uniform(key, (b, learner.env.action_size), minval=-1, maxval=1),
        "reward": jnp.ones((b,)),
        "next_obs": obs[::-1],
        "done": jnp.zeros((b,)),
    }
    v = jnp.ones((b,))
    for k in range(learner.num_options):
        option = jnp.full((b,), k)
        own = jax.tree.map(lambda x, k=k: x[k], params)
        learned = learner.learned[k]

        def actor_out(o, option=option, learned=learned):
            return (learner.act(params, option, o, sv, key, deterministic=True) * learned).sum()

        def term_out(o, option=option):
            return learner.termination_probs(params, option, o).sum()

        def critic_out(o, own=own, k=k):
            return learner.value_loss_given(own, k, {**batch, "obs": o}, v, 2 * v)[0]

        roles = [(critic_out, learner.critic_mask[k]), (term_out, learner.term_mask[k])]
        if learner.spec.has_actor[k]:
            roles.append((actor_out, learner.actor_mask[k]))
        for fn, mask in roles:
            g = np.abs(np.asarray(jax.grad(fn)(obs))).sum(0)
            mask = np.asarray(mask)
            assert np.all(g[mask == 0] == 0.0), (k, fn.__name__)
            assert np.all(g[mask == 1] > 0.0), (k, fn.__name__)


# --- replay routing and update isolation -------------------------------------------------------


def test_transitions_land_in_their_options_buffer_only():
    rb = replay.init_replay(3, 4, {"x": jnp.zeros(())})
    option = jnp.array([2, 0, 2, 2, 1, 2, 2])
    rb = replay.insert(rb, option, {"x": jnp.arange(1.0, 8.0)})
    np.testing.assert_array_equal(rb.size, [1, 1, 4])
    np.testing.assert_array_equal(rb.ptr, [1, 1, 1])  # option 2 wrapped: 5 into 4 slots
    np.testing.assert_array_equal(rb.data["x"][0], [2, 0, 0, 0])
    np.testing.assert_array_equal(rb.data["x"][1], [5, 0, 0, 0])
    np.testing.assert_array_equal(rb.data["x"][2], [7, 3, 4, 6])  # 1 was overwritten by 7
    batch = replay.sample(rb, jax.random.PRNGKey(0), 64)
    assert set(np.asarray(batch["x"][2]).tolist()) <= {3.0, 4.0, 6.0, 7.0}
    assert set(np.asarray(batch["x"][0]).tolist()) == {2.0}


def test_update_of_one_option_leaves_the_others_untouched(learner, env):
    """Only option 2 (move to switch 2: it has an actor) holds enough transitions: its actor,
    critics, target critics, termination and optimiser states move, the other four's do not."""
    ts = learner.init(jax.random.PRNGKey(0))
    ts = ts.replace(  # targets apart from the critics, so that a Polyak step shows
        target_critic=jax.tree.map(lambda x: x + 0.1, ts.target_critic)
    )
    n = 16
    obs = jax.random.normal(jax.random.PRNGKey(1), (n, env.observation_size))
    trans = {
        "obs": obs,
        "stage_values": jnp.ones((n, 5)),
        "action": jnp.zeros((n, 3)),
        "reward": jnp.ones(n),
        "next_obs": obs,
        "next_stage_values": jnp.ones((n, 5)),
        "done": jnp.zeros(n),
    }
    ts = ts.replace(replay=replay.insert(ts.replay, jnp.full(n, 2), trans))
    new, aux = jax.jit(learner.update)(ts, jax.random.PRNGKey(2))
    np.testing.assert_array_equal(aux["updated"], [0, 0, 1, 0, 0])
    trees = {f"params/{r}": (ts.params[r], new.params[r]) for r in ("actor", "critic")}
    trees["params/termination"] = (ts.params["termination"], new.params["termination"])
    trees["target_critic"] = (ts.target_critic, new.target_critic)
    trees["opt_state"] = (ts.opt_state, new.opt_state)
    for name, (before, after) in trees.items():
        leaves = list(zip(jax.tree.leaves(before), jax.tree.leaves(after), strict=True))
        assert leaves, name
        for a, b in leaves:
            changed = np.any(np.asarray(a != b).reshape(5, -1), axis=1)
            assert changed.tolist() == [False, False, True, False, False], name


@pytest.mark.parametrize("execution", ["options-chain", "option-critic", "sac"])
def test_option_grads_equal_the_gradient_of_the_whole_option_loss(env, execution):
    """`update` computes every option's target values at once, the options without an actor
    evaluated without one, then differentiates the critic and termination losses of every option
    and the actor loss only of the options with an actor; that is the gradient of each option's
    whole loss (Algorithm 5 lines 10-13, each option's target computed on its own), with zero
    actor gradients for the switch-pressing options."""
    lr = Learner(env, AgentConfig(**TINY, execution=execution), TrainConfig(num_envs=4))
    assert lr.spec.has_actor.any() and (execution == "sac") == lr.spec.has_actor.all()
    ts = lr.init(jax.random.PRNGKey(0))
    ts = ts.replace(target_critic=jax.tree.map(lambda x: x + 0.05, ts.target_critic))
    b, n = 16, lr.num_options
    k = jax.random.split(jax.random.PRNGKey(1), 3)
    batch = {
        "obs": jax.random.normal(k[0], (n, b, env.observation_size)),
        "stage_values": jax.random.uniform(k[1], (n, b, 5)),
        "action": jax.random.uniform(k[2], (n, b, 3), minval=-1.0, maxval=1.0),
        "reward": jnp.ones((n, b)),
        "next_obs": jax.random.normal(k[1], (n, b, env.observation_size)),
        "next_stage_values": jax.random.uniform(k[0], (n, b, 5)),
        "done": jnp.zeros((n, b)),
    }
    keys = jax.random.split(jax.random.PRNGKey(2), n)
    grads, aux = jax.jit(lr.option_grads)(ts.params, ts.target_critic, batch, keys)

    def whole(omega, own, target_own, batch_o, key_o):
        return jax.grad(lr.option_loss, has_aux=True)(
            own, omega, target_own, ts.params, ts.target_critic, batch_o, key_o
        )

    ref, ref_aux = jax.jit(jax.vmap(whole))(jnp.arange(n), ts.params, ts.target_critic, batch, keys)
    jax.tree.map(lambda a, r: np.testing.assert_allclose(a, r, atol=1e-6), grads, ref)
    for key in ("critic_loss", "termination_loss", "actor_loss", "q_mean", "switch_gain"):
        np.testing.assert_allclose(aux[key], ref_aux[key], rtol=1e-6, atol=1e-6)
    v_own, v_next = jax.jit(lr.target_values)(ts.params, ts.target_critic, batch, keys)
    gain = (v_next - v_own).mean(-1) if lr.spec.terminates else np.zeros(n)
    np.testing.assert_allclose(aux["switch_gain"], gain, rtol=1e-5, atol=1e-5)
    assert execution == "sac" or np.all(np.asarray(aux["switch_gain"]) != 0.0)
    actor_norm = np.array(
        [sum(float(jnp.abs(x[i]).sum()) for x in jax.tree.leaves(grads["actor"])) for i in range(n)]
    )
    np.testing.assert_array_equal(actor_norm > 0, lr.spec.has_actor)
    assert np.all(np.asarray(aux["entropy"])[~lr.spec.has_actor] == 0.0)


# --- one program ---------------------------------------------------------------------------


def test_whole_run_is_one_compiled_program(env):
    lr = Learner(env, AgentConfig(**TINY), TrainConfig(num_envs=4, chunk_steps=3))
    chunk = jax.jit(lr.chunk)
    ts = lr.init(jax.random.PRNGKey(0))
    for _ in range(4):
        ts, metrics = chunk(ts)
    assert lr.trace_count == 1
    assert int(ts.env_steps) == 12
    assert bool(metrics["health/finite"])
    assert all(
        np.all(np.isfinite(np.asarray(v))) or k.startswith("train/") for k, v in metrics.items()
    )
    # A NaN in any parameter is reported by the same program (no retrace).
    poisoned = jax.tree.map(lambda x: x.at[(0,) * x.ndim].set(jnp.nan), ts.params)
    _, metrics = chunk(ts.replace(params=poisoned))
    assert not bool(metrics["health/finite"]) and lr.trace_count == 1
    assert not bool(metrics["health/finite_params"])
    # NaN actors make NaN actions and so NaN states: the learner's fault, not the simulation's.
    poisoned = jax.tree.map(lambda x: x.at[(0,) * x.ndim].set(jnp.nan), ts.params["actor"])
    _, metrics = chunk(ts.replace(params={**ts.params, "actor": poisoned}))
    assert not bool(metrics["health/finite"]) and int(metrics["health/sim_diverged"]) == 0
    # A state that goes NaN from a finite observation and action is the simulation's.
    data = {**ts.env_state.data, "position": ts.env_state.data["position"].at[0].set(jnp.nan)}
    _, metrics = chunk(ts.replace(env_state=ts.env_state.replace(data=data)))
    assert not bool(metrics["health/finite"]) and int(metrics["health/sim_diverged"]) >= 1
    assert int(metrics["health/task_diverged"]) == 0


class _NaNRewards(Switches):
    """Switches whose subtask rewards go NaN at finite states: a broken task, not physics."""

    def step(self, state, action):
        nxt = super().step(state, action)
        nan = nxt.info["subtask_rewards"] * jnp.nan
        return nxt.replace(info={**nxt.info, "subtask_rewards": nan})


class _CappedOnOddActions(Switches):
    """Switches that flags `contacts_at_cap` where the action's first dim is positive, as an env
    with a contact cap flags its steps at the cap (envs.base.at_cap_metric)."""

    def reset(self, key):
        s = super().reset(key)
        return s.replace(metrics={**s.metrics, "contacts_at_cap": jnp.zeros(())})

    def step(self, state, action):
        nxt = super().step(state, action)
        flag = (action[0] > 0).astype(jnp.float32)
        return nxt.replace(metrics={**nxt.metrics, "contacts_at_cap": flag})


def test_the_share_of_steps_at_the_contact_cap_is_logged():
    """physics/contacts_at_cap is the chunk's share of env steps the env flagged at its cap,
    over every env and step (SAC's one option and the chain's several alike); an env without
    the metric logs none."""
    for execution in ("sac", "options-chain"):
        agent = AgentConfig(**{**TINY, "learning_starts": 256}, execution=execution)
        lr = Learner(_CappedOnOddActions(), agent, TrainConfig(num_envs=4, chunk_steps=6))
        step = jax.jit(lr.chunk)
        ts = lr.init(jax.random.PRNGKey(0))
        ts, metrics = step(ts)
        share = float(metrics["physics/contacts_at_cap"])
        assert 0.0 < share < 1.0  # uniform random actions before learning starts: about a half
        # The same share from the replayed transitions' actions (collect only: all 24 are kept).
        size, data = np.asarray(ts.replay.size), jax.tree.map(np.asarray, ts.replay.data)
        flags = [data["action"][w, : size[w], 0] > 0 for w in range(lr.num_options)]
        assert size.sum() == 24
        assert share == pytest.approx(np.concatenate(flags).mean())
    lr = Learner(Switches(), AgentConfig(**TINY), TrainConfig(num_envs=4, chunk_steps=3))
    assert "physics/contacts_at_cap" not in jax.jit(lr.chunk)(lr.init(jax.random.PRNGKey(0)))[1]


@pytest.mark.parametrize("scheme", OPTION_REWARDS)
def test_stored_rewards_are_def7_of_the_acting_option_plus_its_bonus(scheme):
    """What the replay holds: each transition's Def. 7 reward for the option that acted (or
    the ablation's, `option_reward`), from its own stage values; the bonus on the bonus
    option's transitions only, ξ / sqrt(N) in the order of its visits; episode returns without
    the bonus."""
    env = CountedSwitches(episode_length=10)
    agent = AgentConfig(**{**TINY, "learning_starts": 256, "option_reward": scheme})
    lr = Learner(env, agent, TrainConfig(num_envs=1, chunk_steps=40))
    ts, metrics = jax.jit(lr.chunk)(lr.init(jax.random.PRNGKey(3)))
    data, size = jax.tree.map(np.asarray, ts.replay.data), np.asarray(ts.replay.size)
    assert size.sum() == 40 and size[1] >= 2  # option 1 acted, more than once
    episode_return, differs = 0.0, 0.0
    for omega in range(env.num_options):
        n = size[omega]
        fields = jax.vmap(lambda v, v2: transition_fields(env.task, v, v2))
        _, sub, _ = fields(data["stage_values"][omega, :n], data["next_stage_values"][omega, :n])
        paid = np.asarray(option_reward_by_scheme(sub, jnp.full(n, omega), scheme))
        if scheme == "potential":  # every subtask's change: Φ(s') − Φ(s)
            np.testing.assert_allclose(paid, np.asarray(sub).sum(-1), atol=1e-6)
        bonus = 10.0 / np.sqrt(np.arange(1, n + 1)) if omega == 1 else np.zeros(n)
        np.testing.assert_allclose(data["reward"][omega, :n], paid + bonus, rtol=1e-5, atol=1e-5)
        episode_return += paid.sum()
        plain = option_reward_from_subtask_rewards(sub, jnp.full(n, omega))
        differs += np.abs(paid - np.asarray(plain)).sum()
    assert (differs > 1e-3) == (scheme != "def7")  # the ablations pay these steps otherwise
    assert int(ts.counts.sum()) == size[1]
    # Four episodes of 10 steps ended: their mean return is the Def. 7 rewards' sum over 4.
    np.testing.assert_allclose(metrics["train/episode_return"], episode_return / 4, atol=1e-4)
    bonus_per_episode = (10.0 / np.sqrt(np.arange(1, size[1] + 1))).sum() / 4
    np.testing.assert_allclose(metrics["train/episode_bonus"], bonus_per_episode, rtol=1e-5)


def test_option_durations_are_whole_executions_across_chunks():
    """SAC's one option never terminates, so each execution is its whole 5-step episode; chunks
    of 3 steps split every one: the mean duration is 5 where episodes ended in the chunk and
    NaN where none did, never the chunk's steps over the executions it started. The chain's
    ended executions (β ≈ 0.5 at init) and its running ones hold every step taken, once."""
    short = Switches(episode_length=5)
    collect = {**TINY, "learning_starts": 256}  # collect only
    sac = AgentConfig(**collect, execution="sac")
    lr = Learner(short, sac, TrainConfig(num_envs=4, chunk_steps=3))
    ts, chunk, durations = lr.init(jax.random.PRNGKey(0)), jax.jit(lr.chunk), []
    for _ in range(5):
        ts, m = chunk(ts)
        durations.append(float(m[f"options/{lr.spec.names[0]}/mean_duration"]))
    # Steps 1-3, 4-6 (an episode ends at 5), 7-9, 10-12 (at 10), 13-15 (at 15).
    np.testing.assert_array_equal(durations, [np.nan, 5.0, np.nan, 5.0, 5.0])

    lr = Learner(short, AgentConfig(**collect), TrainConfig(num_envs=8, chunk_steps=3))
    ts, chunk, ended = lr.init(jax.random.PRNGKey(1)), jax.jit(lr.chunk), 0.0
    for _ in range(4):
        ts, m = chunk(ts)
        for name in lr.spec.names:
            n = float(m[f"options/{name}/executions"])
            ended += n * float(m[f"options/{name}/mean_duration"]) if n else 0.0
    np.testing.assert_allclose(ended + float(ts.option_age.sum()), 8 * 3 * 4, rtol=1e-6)
    assert float(ts.option_age.max()) <= 5


def test_nan_rewards_at_finite_states_are_the_tasks():
    lr = Learner(_NaNRewards(), AgentConfig(**TINY), TrainConfig(num_envs=4, chunk_steps=3))
    _, metrics = jax.jit(lr.chunk)(lr.init(jax.random.PRNGKey(0)))
    assert not bool(metrics["health/finite"])
    assert int(metrics["health/task_diverged"]) >= 1 and int(metrics["health/sim_diverged"]) == 0


def test_progress_and_groups(env):
    task = env.task
    np.testing.assert_array_equal(option_groups(task), [0, 0, 1, 1, 2])
    sv = jnp.array([[0.5, 0, 0.1, 1, 0.2], [1, 1, 0.3, 0, 0.2], [1, 1, 1, 1, 0.9]])
    np.testing.assert_array_equal(progress(task, sv), [0, 1, 2])
    use = option_use(task, jnp.array([[0], [2], [0]]), sv[:, None])
    np.testing.assert_array_equal(use["partitioned"], [False])  # option 0 after switch 2 is on
    # An option ahead of the progress (option 2 before switch 1 is on: the thesis's "grasping
    # realized by the pulling option") breaks the partition too; on task only at steps 1 and 2.
    use = option_use(task, jnp.array([[2], [2], [4]]), sv[:, None])
    np.testing.assert_array_equal(use["partitioned"], [False])
    np.testing.assert_allclose(use["on_task"], [2 / 3])
    use = option_use(task, jnp.array([[0], [2], [4]]), sv[:, None])
    np.testing.assert_array_equal(use["partitioned"], [True])
    # With the potentials of the states reached: episode 0 returns to option 0 after its maximum
    # (the chain's wrap at a finished task), episode 1 before it (on the way).
    # Episode 2 levels off and creeps on (as tanh potentials do): the lap during the creep comes
    # after the task is done. Episode 3 has a NaN potential: not partitioned.
    options = jnp.array([[0, 0, 0, 0], [2, 0, 2, 2], [0, 4, 0, 4]])
    phi = jnp.array([[1.0, 1.0, 1.0, 1.0], [3.0, 2.0, 2.9999, 3.0], [2.9, 3.0, 3.0, jnp.nan]])
    use = option_use(task, options, jnp.stack([sv] * 4, 1), phi)
    np.testing.assert_array_equal(use["partitioned"], [True, False, True, False])
    np.testing.assert_array_equal(use["partitioned_whole"], [False, False, False, True])


def test_switch_gains_and_switching_by_progress(env):
    """The switch gain is Q(s', ω') − Q(s', ω) for the chain (4 wraps to 0) and V_Ω − Q(s', ω)
    under π_Ω's softmax for option-critic; `switching` groups it, β and every option's value by
    option and progress at s', with β's equilibrium σ(gain / κ), or 1 / 0 by the gain's sign
    at κ = 0; `undone` counts, per option and progress at s, the steps that closed a gate."""
    q = np.array([[[1.0, 3, 0, 0, 0]], [[5.0, 0, 0, 0, 2]], [[4.0, 0, 1, 0, 0]]])  # [T, E, N]
    options = np.array([[0], [4], [0]])
    np.testing.assert_allclose(switch_gains("options-chain", options, q), [[2.0], [3.0], [-4.0]])
    probs = np.exp(q[0, 0]) / np.exp(q[0, 0]).sum()
    np.testing.assert_allclose(
        switch_gains("option-critic", options[:1], q[:1]), [[probs @ q[0, 0] - 1.0]]
    )
    np.testing.assert_array_equal(switch_gains("sac", options, q), 0.0)

    task, names = env.task, env.task.names
    sv = np.array(
        [[[0.5, 0, 0, 0, 0]], [[1, 1, 0.5, 1, 0.9]], [[1, 1, 0, 0, 0]]]
    )  # progress 0, 2, 1
    beta = np.array([[0.2], [0.9], [0.6]])
    kappa = np.full(5, 0.5)
    chain = switch_gains("options-chain", options, q)
    out = switching(task, names, kappa, options, q, chain, beta, sv)
    first = out[names[0]]
    assert set(first) == {"progress_0", "progress_1"} and out[names[1]] == {}
    assert first["progress_0"]["share"] == first["progress_1"]["share"] == 0.5
    assert first["progress_0"]["values"][names[1]] == 3.0
    assert first["progress_0"]["switch_gain"] == 2.0 and first["progress_0"]["beta"] == 0.2
    np.testing.assert_allclose(first["progress_0"]["beta_at_equilibrium"], 1 / (1 + np.exp(-4)))
    np.testing.assert_allclose(first["progress_1"]["beta_at_equilibrium"], 1 / (1 + np.exp(8)))
    last = out[names[4]]["progress_2"]
    assert last["share"] == 1.0 and last["switch_gain"] == 3.0 and last["beta"] == 0.9
    # The third step (option 0) left a state of progress 2 for one of progress 1: a gate closed.
    sv_before = np.array([[[0.5, 0, 0, 0, 0]], [[1, 1, 0.5, 1, 0.9]], [[1, 1, 0.5, 1, 0.9]]])
    lost = undone(task, names, options, sv_before, sv)
    assert lost[names[0]] == {"progress_2": {"left": 1, "undone": 1.0}}
    assert lost[names[4]] == {"progress_2": {"left": 1, "undone": 0.0}} and lost[names[1]] == {}
    critic = switch_gains("option-critic", options, q)
    zero = switching(task, names, np.zeros(5), options, q, critic, beta, sv)
    assert zero[names[4]]["progress_2"]["beta_at_equilibrium"] == 1.0  # V_Ω > Q(s', ω): go
    assert zero[names[0]]["progress_1"]["beta_at_equilibrium"] == 0.0  # V_Ω < Q(s', ω): stay


def test_reward_ledger_pays_gains_to_their_own_option_only():
    """Def. 7's ledger on bring_ball's reach | grasp | place: a step of reach under the grasp
    option is made but not paid; a loss of reach under place is charged; the return, the
    Def. 7 rewards summed, is the potential's change less the unpaid gains."""
    from envs.bring_ball.task import make_task

    task = make_task()
    names = task.names
    # One episode (E = 1) of four steps: [reach, grasp gate, place] values at s and s'.
    sv = np.array([[0.2, 0, 0.1], [0.5, 0, 0.1], [0.6, 0, 0.1], [0.6, 1, 0.1]])
    sv2 = np.array([[0.5, 0, 0.1], [0.6, 0, 0.1], [0.6, 1, 0.1], [0.4, 1, 0.3]])
    options = np.array([0, 1, 1, 2])
    out = reward_ledger(task, names, options[:, None], sv[:, None], sv2[:, None])
    r = np.asarray(jax.vmap(task.subtask_rewards_from_values)(jnp.asarray(sv), jnp.asarray(sv2)))
    def7 = np.asarray(option_reward_from_subtask_rewards(jnp.asarray(r), jnp.asarray(options)))
    np.testing.assert_allclose(out["subtasks"]["reach"]["gains"], 0.3 + 0.1, rtol=1e-6)
    np.testing.assert_allclose(out["subtasks"]["reach"]["paid_share"], 0.3 / 0.4, rtol=1e-6)
    np.testing.assert_allclose(out["subtasks"]["reach"]["losses"], -0.2, rtol=1e-6)
    assert out["subtasks"]["grasp"]["paid_share"] == 1.0 and out["subtasks"]["grasp"]["gains"] > 0
    assert out["subtasks"]["place"]["paid_share"] == 1.0
    np.testing.assert_allclose(out["unpaid"], 0.1, rtol=1e-5)
    np.testing.assert_allclose(out["potential_change"], r.sum(), rtol=1e-6)
    np.testing.assert_allclose(def7.sum(), r.sum() - out["unpaid"], rtol=1e-5)
    # Two episodes of the same steps, and two seeds of them ([S, T, E]): per-episode figures
    # stay the same.
    both = reward_ledger(
        task, names, np.stack([options] * 2, 1), np.stack([sv] * 2, 1), np.stack([sv2] * 2, 1)
    )
    seeds = reward_ledger(
        task, names, np.stack([options[:, None]] * 2), np.stack([sv[:, None]] * 2),
        np.stack([sv2[:, None]] * 2),
    )  # fmt: skip
    assert both == out == seeds


def test_auto_reset_stays_a_branch_under_vmap(env):
    """With the step index passed unbatched, the vmapped (seeds) program keeps the episode reset
    as a conditional taken once per episode instead of a select that resets at every step."""
    from seqsoac_jax import distributed

    lr = Learner(env, AgentConfig(**TINY), TrainConfig(num_envs=4, chunk_steps=3))
    ts = distributed.init_fn(lr)(jax.random.split(jax.random.PRNGKey(0), 2))
    hlo = distributed.chunk_fn(lr).lower(ts, jnp.int32(0)).compile().as_text()
    assert "conditional" in hlo


def test_seeds_folded_into_the_env_batch_equal_a_vmap_over_seeds():
    """`init_seeds` and `chunk_seeds`, which step the S x E envs as one batch, give what a vmap
    of `init` and `chunk` over the seeds gives; chunks of 4 steps in 5-step episodes put the
    auto-reset inside the second chunk."""
    lr = Learner(
        Switches(episode_length=5),
        AgentConfig(**TINY),
        TrainConfig(num_envs=4, chunk_steps=4, num_seeds=3),
    )
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    folded, vmapped = jax.jit(lr.init_seeds)(keys), jax.jit(jax.vmap(lr.init))(keys)
    chunk_folded = jax.jit(lr.chunk_seeds)
    chunk_vmapped = jax.jit(jax.vmap(lr.chunk, in_axes=(0, None)))
    for c in range(3):
        jax.tree.map(np.testing.assert_allclose, folded, vmapped)
        folded, m_folded = chunk_folded(folded, jnp.int32(4 * c))
        vmapped, m_vmapped = chunk_vmapped(vmapped, jnp.int32(4 * c))
        jax.tree.map(np.testing.assert_allclose, m_folded, m_vmapped)
    assert np.all(np.asarray(m_folded["train/episodes"]) > 0)
    assert np.all(np.asarray(folded.grad_steps) > 0)
    # The seeds stay independent: different keys, different parameters.
    leaf = np.asarray(jax.tree.leaves(folded.params)[0])
    assert not np.allclose(leaf[0], leaf[1])
    # The evaluation of every seed on the same episodes, both ways.
    key = jax.random.PRNGKey(9)
    ev_folded = jax.jit(lambda p, t: lr.evaluate_seeds(p, t, key, 3, record=True))(
        folded.params, folded.target_critic
    )
    ev_vmapped = jax.jit(jax.vmap(lambda p, t: lr.evaluate(p, t, key, 3, record=True)))(
        folded.params, folded.target_critic
    )
    assert ev_folded["option"].shape == (3, lr.env.episode_length, 3)
    # The recorded env data (a video's frames) is seed 0's episode 0 alone.
    data, data_vmapped = ev_folded.pop("data"), ev_vmapped.pop("data")
    assert jax.tree.leaves(data)[0].shape[0] == lr.env.episode_length
    jax.tree.map(np.testing.assert_allclose, data, jax.tree.map(lambda x: x[0], data_vmapped))
    jax.tree.map(np.testing.assert_allclose, ev_folded, ev_vmapped)


def test_train_is_init_and_every_chunk_in_one_pure_program(env):
    """`Learner.train(key, progress)`: the whole run as one jittable, vmappable function. Its
    final state and stacked metrics equal init + the chunks run one by one, its progress
    callback sees every chunk's env steps, and a vmap over keys trains independent seeds."""
    lr = Learner(env, AgentConfig(**TINY), TrainConfig(num_envs=4, chunk_steps=5, total_steps=60))
    assert lr.train_cfg.num_chunks == 3
    seen = []
    key = jax.random.PRNGKey(7)
    ts, metrics = jax.jit(lambda k: lr.train(k, lambda s, m: seen.append(int(s))))(key)
    jax.block_until_ready(ts)
    assert seen == [20, 40, 60]
    step = jax.jit(lr.chunk)
    ref, rows = lr.init(key), []
    for c in range(3):
        ref, m = step(ref, jnp.int32(c * 5))
        rows.append(m)
    for a, b in zip(jax.tree.leaves(ts), jax.tree.leaves(ref), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        metrics["train/updates"], [float(m["train/updates"]) for m in rows], rtol=1e-6
    )
    keys = jax.random.split(key, 2)
    seeds, _ = jax.jit(jax.vmap(lr.train))(keys)
    alone, _ = jax.jit(lr.train)(keys[1])  # each seed is the run of its own key
    for a, b in zip(jax.tree.leaves(seeds.params), jax.tree.leaves(alone.params), strict=True):
        np.testing.assert_allclose(np.asarray(a[1]), np.asarray(b), rtol=1e-4, atol=1e-5)
    theirs = jax.tree.leaves(seeds.params)[0]
    assert not np.allclose(theirs[0], theirs[1])


class SwitchesBothOn(Switches):
    """Switches whose episodes start with both switches on: every state has the flag option's
    gates open, so the options chain's last option is where "last-holds" keeps it."""

    def reset(self, key):
        state = super().reset(key)
        s = dict(state.data, on_1=jnp.ones(()), on_2=jnp.ones(()))
        info = dict(state.info, stage_values=self.task.stage_values(s))
        return state.replace(data=s, obs=self._observe(s), info=info)


def test_last_holds_keeps_the_chains_last_option_where_its_gates_are_open(learner):
    """`evaluate(..., terminations="last-holds")`: the chain's last option does not end (no wrap
    to the first) at states with its gates open, and the episodes are the sampled ones
    elsewhere; only the chain has a last option to keep."""
    key = jax.random.PRNGKey(3)
    ts = jax.jit(learner.init)(key)
    last = learner.spec.num_options - 1

    def run(lr, mode):
        ev = jax.jit(lambda p, t: lr.evaluate(p, t, key, 8, terminations=mode))
        return jax.device_get(ev(ts.params, ts.target_critic))

    on = Learner(SwitchesBothOn(), learner.agent, learner.train_cfg)
    sampled, held = run(on, "sampled"), run(on, "last-holds")
    wraps = lambda ev: (ev["option"][:-1] == last) & (ev["option"][1:] != last)  # noqa: E731
    assert (held["option"] == last).any() and wraps(sampled).any()  # so the test says something
    assert not wraps(held).any()
    # The same where the seeds' envs step as one batch (`evaluate_seeds`, experiments.evaluate).
    seeds = Learner(on.env, learner.agent, TrainConfig(num_envs=4, chunk_steps=5, num_seeds=2))
    tss = jax.jit(seeds.init_seeds)(jax.random.split(key, 2))
    ev = jax.jit(lambda p, t: seeds.evaluate_seeds(p, t, key, 8, terminations="last-holds"))
    option = jax.device_get(ev(tss.params, tss.target_critic))["option"]  # [S, T, E]
    assert (option == last).any()
    assert not ((option[:, :-1] == last) & (option[:, 1:] != last)).any()
    # Where the gates are shut the mode changes nothing: the same draws, the same episodes.
    sampled, held = run(learner, "sampled"), run(learner, "last-holds")
    assert wraps(sampled).any()  # the chain wraps there, and does so under "last-holds" too
    assert not learner.last_option_holds(sampled["option"], sampled["next_stage_values"]).any()
    np.testing.assert_array_equal(held["option"], sampled["option"])
    for k in ("reward", "task_potential"):
        np.testing.assert_allclose(held[k], sampled[k], rtol=1e-6, atol=1e-6)
    for execution in ("option-critic", "sac"):
        other = Learner(learner.env, AgentConfig(**TINY, execution=execution), learner.train_cfg)
        with pytest.raises(ValueError, match="'last-holds' is the options chain's"):
            other.evaluate(ts.params, ts.target_critic, key, 2, terminations="last-holds")
    with pytest.raises(ValueError, match="unknown terminations 'never'"):
        learner.evaluate(ts.params, ts.target_critic, key, 2, terminations="never")


def test_greedy_terminations_hand_over_exactly_where_beta_exceeds_a_half(learner):
    """`evaluate(..., terminations="greedy")` hands the chain on at the step after each β > 0.5
    and nowhere else; the default samples β (Algorithm 4), which at the initial β near 0.5
    disagrees with that threshold on some steps."""
    key = jax.random.PRNGKey(3)
    ts = jax.jit(learner.init)(key)

    def handovers(greedy):
        mode = "greedy" if greedy else "sampled"
        run = jax.jit(lambda p, t: learner.evaluate(p, t, key, 8, terminations=mode))
        ev = jax.device_get(run(ts.params, ts.target_critic))
        switched = ev["option"][1:] != ev["option"][:-1]
        return switched, ev["beta"][:-1] > 0.5

    switched, above = handovers(True)
    assert above.any() and (~above).any()  # both cases occur, so the identity says something
    np.testing.assert_array_equal(switched, above)
    switched, above = handovers(False)
    assert (switched != above).any()
    # The same where the seeds' envs step as one batch (`evaluate_seeds`, experiments.evaluate).
    seeds = Learner(learner.env, learner.agent, TrainConfig(num_envs=4, chunk_steps=5, num_seeds=2))
    tss = jax.jit(seeds.init_seeds)(jax.random.split(key, 2))
    run = jax.jit(lambda p, t: seeds.evaluate_seeds(p, t, key, 8, terminations="greedy"))
    ev = jax.device_get(run(tss.params, tss.target_critic))
    above = ev["beta"][:, :-1] > 0.5
    assert above.any() and (~above).any()
    np.testing.assert_array_equal(ev["option"][:, 1:] != ev["option"][:, :-1], above)
