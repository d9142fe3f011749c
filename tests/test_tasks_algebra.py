"""The reward algebra of Section 3.3: Defs. 5-7 against verbatim programs and worked cases."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from seqsoac_jax.tasks import (
    OPTION_REWARDS,
    Gate,
    Potential,
    SequentialTask,
    all_option_rewards,
    option_reward_by_scheme,
    option_reward_from_subtask_rewards,
)


def vector_task(kinds: str) -> SequentialTask:
    """A task whose state is the vector of its stage values: 'p' = potential, 'g' = gate."""
    stages = []
    for i, k in enumerate(kinds):
        fn = lambda s, i=i: s[i]  # noqa: E731
        stages.append(Potential(fn, f"p{i}") if k == "p" else Gate(fn, f"g{i}"))
    return SequentialTask(stages)


def def5_program(kinds, f):
    """Def. 5 exactly as printed, in plain Python."""
    phi = f[-1]
    for i in range(len(kinds) - 2, -1, -1):
        phi = f[i] + phi if kinds[i] == "p" else f[i] * phi
    return phi


def def6_program(kinds, i, f, f_next):
    """Def. 6 exactly as printed (SUBTASKREWARDFUNCTION), in plain Python, 0-based."""
    g, g_next = 1.0, 1.0
    for j in range(i):
        if kinds[j] == "g":
            g, g_next = f[j] * g, f_next[j] * g_next
    if kinds[i] == "p":
        return g_next * (f_next[i] - f[i])
    g, g_next = f[i] * g, f_next[i] * g_next
    k = i + 1
    if k < len(kinds) and kinds[k] == "p":
        r = 0.0
        while k < len(kinds) and kinds[k] == "p":
            r += (g_next - g) * f[k]
            k += 1
        return r
    return g_next - g


def draw_kinds(draw) -> str:
    """A spec of 1 to 8 stages, no two gates in a row."""
    kinds = []
    for _ in range(draw(st.integers(1, 8))):
        can_gate = not kinds or kinds[-1] != "g"
        kinds.append(draw(st.sampled_from("pg" if can_gate else "p")))
    return "".join(kinds)


def draw_values(draw, kinds: str) -> list[float]:
    """A state of the spec's stage values: gates 0 or 1, potentials positive."""
    return [
        float(draw(st.integers(0, 1)))
        if k == "g"
        else draw(st.floats(0.0625, 100.0, allow_nan=False, width=32))
        for k in kinds
    ]


@st.composite
def spec_and_states(draw):
    kinds = draw_kinds(draw)
    return kinds, draw_values(draw, kinds), draw_values(draw, kinds)


@settings(max_examples=300, deadline=None)
@given(spec_and_states())
def test_subtask_rewards_telescope_and_match_the_printed_programs(case):
    kinds, f, f_next = case
    task = vector_task(kinds)
    s, s_next = jnp.array(f, jnp.float32), jnp.array(f_next, jnp.float32)
    rewards = np.asarray(task.subtask_rewards(s, s_next), np.float64)
    delta = float(task.potential(s_next) - task.potential(s))
    expected = [def6_program(kinds, i, f, f_next) for i in range(len(kinds))]
    # float32 rounding grows with the terms that cancel in the sum (a gate opening pays the
    # whole block of following potentials, which their own rewards then take back), not only
    # with the potentials themselves.
    scale = max(
        1.0, abs(def5_program(kinds, f)), abs(def5_program(kinds, f_next)), np.abs(expected).sum()
    )
    assert rewards.sum() == pytest.approx(delta, abs=1e-5 * scale)
    assert float(task.potential(s)) == pytest.approx(def5_program(kinds, f), rel=1e-5)
    np.testing.assert_allclose(rewards, expected, rtol=1e-5, atol=1e-4)


# --- Scenario 1 (Table 3.1, Eqs. 3.2, 3.4-3.6) and Scenario 2 (Table 3.2, Eq. 3.3) -------------

SWITCH1, SWITCH2, FLAG = np.array([1.0, 0.0]), np.array([0.0, 1.0]), np.array([1.0, 1.0])


def reach(target, done_key=None):
    """Φ = 1 - tanh(d), with d set to 0 once the switch is in its required state (Section 3.3)."""

    def fn(s):
        d = jnp.linalg.norm(s["pos"] - target)
        if done_key is not None:
            d = jnp.where(s[done_key], 0.0, d)
        return 1.0 - jnp.tanh(d)

    return fn


SCENARIO_1 = SequentialTask(
    [
        Potential(reach(SWITCH1, "on1"), "move_to_switch_1"),
        Gate(lambda s: s["on1"], "switch_1_on"),
        Potential(reach(SWITCH2, "on2"), "move_to_switch_2"),
        Gate(lambda s: s["on2"], "switch_2_on"),
        Potential(reach(FLAG), "move_to_flag"),
    ]
)


def switch_state(pos, on1, on2):
    return {"pos": jnp.array(pos, jnp.float32), "on1": jnp.array(on1), "on2": jnp.array(on2)}


def phi(d):
    return 1.0 - math.tanh(d)


def test_scenario_1_potential_is_eq_3_2():
    s = switch_state([0.0, 0.0], False, False)
    assert float(SCENARIO_1.potential(s)) == pytest.approx(phi(1.0))
    s = switch_state([0.0, 0.0], True, False)  # Φ1 = 1 (done), Φ3 at distance 1
    assert float(SCENARIO_1.potential(s)) == pytest.approx(1.0 + phi(1.0))
    s = switch_state([0.0, 0.0], False, True)  # switch 2 without switch 1: g2 closes it all
    assert float(SCENARIO_1.potential(s)) == pytest.approx(phi(1.0))
    s = switch_state([1.0, 1.0], True, True)  # at the flag with both on: the maximum, 3
    assert float(SCENARIO_1.potential(s)) == pytest.approx(3.0)


def test_scenario_1_switching_on_pays_the_next_potential_at_the_old_state():
    """Eq. 3.5: R2 = [g2(s') - g2(s)] Φ3(s); R3 = g2(s') [Φ3(s') - Φ3(s)]."""
    s = switch_state([1.0, 0.0], False, False)  # on switch 1, not yet pressed
    s_next = switch_state([1.0, 0.1], True, False)  # pressed and nudged towards switch 2
    r = np.asarray(SCENARIO_1.subtask_rewards(s, s_next))
    d3, d3_next = math.sqrt(2.0), math.hypot(1.0, 0.9)
    np.testing.assert_allclose(
        r,
        [1.0 - phi(0.0), phi(d3), phi(d3_next) - phi(d3), 0.0, 0.0],
        atol=1e-6,
    )
    # Switching it back off is charged the same amount.
    r_back = np.asarray(SCENARIO_1.subtask_rewards(s_next, s))
    assert r_back[1] == pytest.approx(-phi(d3_next), abs=1e-6)


def test_scenario_1_second_switch_pays_the_flag_potential():
    """Eq. 3.6: R4 = [g2g4(s') - g2g4(s)] Φ5(s); R5 = g2g4(s') [Φ5(s') - Φ5(s)]."""
    s = switch_state([0.0, 1.0], True, False)
    s_next = switch_state([0.5, 1.0], True, True)
    r = np.asarray(SCENARIO_1.subtask_rewards(s, s_next))
    np.testing.assert_allclose(
        r, [0.0, 0.0, phi(0.0) - phi(0.0), phi(1.0), phi(0.5) - phi(1.0)], atol=1e-6
    )
    assert r.sum() == pytest.approx(
        float(SCENARIO_1.potential(s_next) - SCENARIO_1.potential(s)), abs=1e-6
    )


SCENARIO_2 = SequentialTask(
    [
        Potential(reach(SWITCH1, "on1"), "move_to_switch_1"),
        Gate(lambda s: s["on1"], "switch_1_on"),
        Potential(reach(SWITCH2, "on2"), "move_to_switch_2"),
        Gate(lambda s: s["on2"], "switch_2_on"),
        Potential(reach(SWITCH1), "move_back_to_switch_1"),
        Gate(lambda s: ~s["on1"], "switch_1_off"),
        Potential(reach(FLAG), "move_to_flag"),
    ]
)


def sample_switch_states(n, seed=0):
    rng = np.random.default_rng(seed)
    return {
        "pos": jnp.asarray(rng.uniform(-0.5, 1.5, (n, 2)), jnp.float32),
        "on1": jnp.asarray(rng.random(n) < 0.5),
        "on2": jnp.asarray(rng.random(n) < 0.5),
    }


def test_scenario_2_incongruent_gates_leave_the_last_potentials_unreachable():
    """Eq. 3.3: g2 g6 = 0 everywhere, so Φ_task never holds a trace of Φ5... past g6, i.e. Φ7."""
    states = sample_switch_states(512)
    assert SCENARIO_2.incongruent_gate_pairs(states) == [("switch_1_on", "switch_1_off")]
    with pytest.raises(ValueError, match=r"switch_1_on.*switch_1_off"):
        SCENARIO_2.check_congruent_gates(states)
    values = np.asarray(jax.vmap(SCENARIO_2.stage_values)(states))
    without_flag = values[:, 0] + values[:, 1] * (values[:, 2] + values[:, 3] * values[:, 4])
    np.testing.assert_allclose(
        np.asarray(jax.vmap(SCENARIO_2.potential)(states)), without_flag, rtol=1e-6
    )
    # Whatever the robot does, the flag stage's reward is zero.
    nxt = sample_switch_states(512, seed=1)
    rewards = np.asarray(jax.vmap(SCENARIO_2.subtask_rewards)(states, nxt))
    np.testing.assert_array_equal(rewards[:, 5:], 0.0)


def test_scenario_1_gates_are_congruent_on_samples():
    SCENARIO_1.check_congruent_gates(sample_switch_states(256))


# --- Def. 7 ------------------------------------------------------------------------------------


def test_option_reward_penalises_undoing_others_and_ignores_their_progress():
    rewards = jnp.array([-0.2, 0.0, 0.3, 0.0, 0.5])
    # Under option 2: its own 0.3, minus option 0's loss; option 4's gain is not paid.
    assert float(option_reward_from_subtask_rewards(rewards, 2)) == pytest.approx(0.1)
    # Under option 0: its own loss, and nobody else's gains.
    assert float(option_reward_from_subtask_rewards(rewards, 0)) == pytest.approx(-0.2)
    # Under option 1 (no own change): only the loss.
    assert float(option_reward_from_subtask_rewards(rewards, 1)) == pytest.approx(-0.2)
    np.testing.assert_allclose(all_option_rewards(rewards), [-0.2, -0.2, 0.1, -0.2, 0.3], atol=1e-7)


def test_option_reward_schemes_def7_own_and_potential():
    """The ablations of Def. 7 (AgentConfig.option_reward): "own" pays R_ω alone, losses of
    others included in nothing; "potential" pays every subtask's change, Φ(s') − Φ(s), to any
    option; "def7" is Eq. (3.7). Batched over options, traced."""
    rewards = jnp.array([-0.2, 0.0, 0.3, 0.0, 0.5])
    options, batch = jnp.arange(5), jnp.broadcast_to(rewards, (5, 5))  # env e under option e
    by = jax.jit(option_reward_by_scheme, static_argnums=2)
    np.testing.assert_allclose(by(batch, options, "def7"), all_option_rewards(rewards), atol=1e-7)
    np.testing.assert_allclose(by(batch, options, "own"), rewards, atol=1e-7)
    np.testing.assert_allclose(by(batch, options, "potential"), np.full(5, 0.6), atol=1e-6)
    with pytest.raises(ValueError, match="unknown option reward scheme 'total'"):
        option_reward_by_scheme(rewards, 0, "total")


@st.composite
def spec_and_trajectory(draw):
    """A spec, a trajectory of 2 to 7 states of its stage values (half of them closed into a
    cycle by their first state again) and the option in use at each of its steps."""
    kinds = draw_kinds(draw)
    states = [draw_values(draw, kinds) for _ in range(draw(st.integers(2, 7)))]
    if draw(st.booleans()):
        states.append(states[0])
    options = [draw(st.integers(0, len(kinds) - 1)) for _ in states[1:]]
    return kinds, states, options


@settings(max_examples=150, deadline=None)
@given(spec_and_trajectory())
def test_def7_pays_at_most_the_progress_so_no_reward_cycle(case):
    """Section 3.3's reason for Def. 7: it charges every subtask's loss and pays only the option
    in use its own gains, so over any trajectory, however the options share its steps, the
    undiscounted Def. 7 return is at most Φ(s_T) − Φ(s_0), what `potential` pays; a trajectory
    back at its start earns at most 0. `own` charges none of the others' losses, so it has no
    such bound (the cycle below)."""
    kinds, states, options = case
    task = vector_task(kinds)
    s = jnp.array(states, jnp.float32)
    rewards = jax.vmap(task.subtask_rewards)(s[:-1], s[1:])  # [T, N]
    omega = jnp.array(options)
    ret = {k: float(option_reward_by_scheme(rewards, omega, k).sum()) for k in ("def7", "own")}
    progress = float(task.potential(s[-1]) - task.potential(s[0]))
    scale = max(1.0, float(jnp.abs(rewards).sum()), *(abs(def5_program(kinds, f)) for f in states))
    assert ret["def7"] <= progress + 1e-5 * scale
    np.testing.assert_allclose(
        float(option_reward_by_scheme(rewards, omega, "potential").sum()),
        progress,
        atol=1e-5 * scale,
    )
    # Def. 7 is `own` less the others' losses.
    assert ret["def7"] <= ret["own"] + 1e-5 * scale


def test_own_pays_the_cycle_of_one_option_undoing_what_another_redoes():
    """The door's grasp cycle (experiments/RESULTS.md, the `own` arm): reach lets go of the
    handle (the grasp gate closes), grasp takes it again. Back where it started, `own` has paid
    the regrasp, Φ_pull, and charged nothing; Def. 7 charges the release to reach and pays the
    regrasp to grasp, 0 in all; `potential` pays the cycle's progress, 0."""
    task = vector_task("pgp")  # reach, grasp gate, pull
    held, let_go = [0.9, 1.0, 60.0], [0.9, 0.0, 60.0]
    s = jnp.array([held, let_go, held], jnp.float32)
    rewards = jax.vmap(task.subtask_rewards)(s[:-1], s[1:])
    omega = jnp.array([0, 1])  # reach releases, grasp regrasps
    paid = {k: float(option_reward_by_scheme(rewards, omega, k).sum()) for k in OPTION_REWARDS}
    assert paid == pytest.approx({"def7": 0.0, "own": 60.0, "potential": 0.0}, abs=1e-4)


def test_option_reward_of_a_real_transition():
    """Pressing switch 1 under the move-to-switch-2 option earns nothing; leaving it off again
    under that option is charged the full loss."""
    s = switch_state([1.0, 0.0], False, False)
    s_next = switch_state([1.0, 0.0], True, False)
    assert float(SCENARIO_1.option_reward(s, s_next, 2)) == pytest.approx(0.0, abs=1e-7)
    assert float(SCENARIO_1.option_reward(s, s_next, 1)) == pytest.approx(phi(math.sqrt(2)))
    assert float(SCENARIO_1.option_reward(s_next, s, 2)) == pytest.approx(-phi(math.sqrt(2)))


def test_jit_vmap_over_states_and_traced_options_equals_unbatched():
    task = vector_task("pgpgp")
    rng = np.random.default_rng(0)
    n = 64
    f = rng.uniform(0.01, 10.0, (n, 5)).astype(np.float32)
    f_next = rng.uniform(0.01, 10.0, (n, 5)).astype(np.float32)
    f[:, [1, 3]] = rng.integers(0, 2, (n, 2))
    f_next[:, [1, 3]] = rng.integers(0, 2, (n, 2))
    options = rng.integers(0, 5, n)

    batched = jax.jit(jax.vmap(task.option_reward))(f, f_next, options)
    phis = jax.jit(jax.vmap(task.potential))(f)
    for b in range(n):
        assert float(batched[b]) == pytest.approx(
            float(task.option_reward(f[b], f_next[b], int(options[b]))), abs=1e-5
        )
        assert float(phis[b]) == pytest.approx(float(task.potential(f[b])), rel=1e-6)


# --- bad specs ---------------------------------------------------------------------------------


def test_empty_spec_is_rejected():
    with pytest.raises(ValueError, match="empty"):
        SequentialTask([])


def test_consecutive_gates_are_named():
    named = r"Assumption 2.*'grasp' \(stage 1\) -> 'lift' \(stage 2\)"
    with pytest.raises(ValueError, match=named):
        SequentialTask(
            [
                Potential(lambda s: s, "reach"),
                Gate(lambda s: s, "grasp"),
                Gate(lambda s: s, "lift"),
                Potential(lambda s: s, "place"),
            ]
        )


def test_objects_that_are_neither_are_named():
    with pytest.raises(ValueError, match=r"stage 1 \(function\)"):
        SequentialTask([Potential(lambda s: s, "reach"), lambda s: s])


def test_duplicate_names_are_rejected():
    with pytest.raises(ValueError, match="'reach'"):
        SequentialTask([Potential(lambda s: s, "reach"), Potential(lambda s: s, "reach")])
