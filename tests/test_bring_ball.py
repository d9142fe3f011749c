"""bring_ball (Section 4.1) in MJX: contract, reset distribution, physics fidelity, task, adapters.

Compiled programs are few and shared through module fixtures: one batched reset (256 envs), one
`fast` rollout of 4 envs (2 random, 2 scripted) under BatchedEnv, one `fidelity` rollout of 2
envs; everything else runs on CPU MuJoCo, dm_control, or `jax.eval_shape`.
"""

from __future__ import annotations

import copy
import dataclasses
import importlib.util
import types

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import envs
from envs.base import contact_cap, contacts_within_margin, layout_mask
from envs.bring_ball import BringBall, model, options, task
from envs.bring_ball.contact_check import ContactPairs, min_distance
from envs.bring_ball.fidelity import cpu_rollout, deviation
from envs.bring_ball.observation import OBS_LAYOUT, OBS_SIZE
from envs.bring_ball.scripted import scripted_action
from envs.wrappers import BatchedEnv

N_RESET, N_ROLL, T_ROLL, T_FID = 256, 4, 300, 100
SCRIPTED = np.array([False, False, True, True])
# Env 3 closes with the grasp option's fixed action (arm 0, gripper closing), env 2 with the
# controller's own (gravity held, gripper closing).
GRASP_OPTION = jnp.array([False, False, False, True])
INFO_KEYS = {"rng", "stage_values", "subtask_rewards", "count_cell"}
# Both configs cap the contacts passed to the solver, so both flag the steps at the cap.
METRIC_KEYS = {"task_potential", "reach", "grasp", "place", "contacts_at_cap"}
DATA_FIELDS = ("qpos", "qvel", "mocap_pos", "mocap_quat")


@pytest.fixture(scope="module")
def fast():
    return envs.make("bring_ball", physics="fast")


@pytest.fixture(scope="module")
def fidelity():
    return BringBall(physics="fidelity")


@pytest.fixture(scope="module")
def resets(fast):
    return jax.jit(BatchedEnv(fast, N_RESET).reset)(jax.random.PRNGKey(0))


def _scripted_start(fast, state):
    """Envs 2, 3 start from a known pose (arm bent ±, hand over x = ∓0.3; the ball at rest on the
    floor at x = ∓0.25, as reset puts it); the first step's forward pass refreshes positions."""
    ix, qpos, qvel = fast.ix, np.array(state.data.qpos), np.array(state.data.qvel)
    for i, sign in ((2, 1.0), (3, -1.0)):
        qpos[i, ix.arm_qpos] = sign * np.array([0.5, 1.0, 1.0, 0.5])
        qpos[i, ix.gripper_qpos] = 0.0
        qpos[i, ix.ball_qpos] = [-sign * 0.25, ix.ball_radius + 1e-3, 0.0]
        qvel[i] = 0.0
    return state.replace(data=state.data.replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel)))


def _make_rollout(env, batched, steps):
    def run(state, key, scripted):
        def body(s, k):
            rand = jax.random.uniform(k, (batched.num_envs, 5), minval=-1.0, maxval=1.0)
            script = jax.vmap(lambda st, g: scripted_action(env, st, g))(s, GRASP_OPTION)
            a = jnp.where(scripted[:, None], script, rand)
            s = batched.step(s, a)
            out = {f: getattr(s.data, f) for f in DATA_FIELDS}
            out.update(
                action=a, obs=s.obs, reward=s.reward, done=s.done, phi=s.metrics["task_potential"],
                subtask_rewards=s.info["subtask_rewards"], stage_values=s.info["stage_values"],
                count_cell=s.info["count_cell"], at_cap=s.metrics["contacts_at_cap"],
            )  # fmt: skip
            # The contacts the solver saw within margin (fast: of the nearest 8).
            out["contact_within"] = jax.vmap(contacts_within_margin)(s.data)
            return s, out

        return jax.lax.scan(body, state, jax.random.split(key, steps))

    return jax.jit(run)


@pytest.fixture(scope="module")
def rollout_fn(fast):
    return _make_rollout(fast, BatchedEnv(fast, N_ROLL), T_ROLL)


@pytest.fixture(scope="module")
def roll_start(fast, resets):
    return _scripted_start(fast, jax.tree.map(lambda x: x[:N_ROLL], resets))


@pytest.fixture(scope="module")
def rollout(rollout_fn, roll_start):
    final, traj = rollout_fn(roll_start, jax.random.PRNGKey(1), jnp.asarray(SCRIPTED))
    return final, jax.tree.map(np.asarray, traj)


# --- config, model, contract (no compiling) -----------------------------------------------------


def test_unknown_physics_and_settings_are_rejected():
    with pytest.raises(ValueError, match=r"valid choices: \['fast', 'fidelity'\]"):
        BringBall(physics="turbo")
    with pytest.raises(ValueError, match="unknown BringBall settings"):
        envs.make("bring_ball", physcs="fast")
    with pytest.raises(ValueError, match="count_xi must be a finite bonus scale >= 0"):
        BringBall(count_xi=float("nan"))
    with pytest.raises(ValueError, match="registered"):
        envs.make("no_such_env")


def test_a_variant_is_a_physics_name_everywhere():
    """`fidelity+dt2.5` (a VARIANTS name) is fidelity with fast's timestep, resolved by name
    (as the envs' constructors and loaders resolve theirs): its model has 4 substeps, and its
    evaluation files name it safely. The door's variants resolve the same way."""
    from envs.door import model as door_model
    from experiments.common import physics_suffix

    cfg = model.physics_config("fidelity+dt2.5")
    assert cfg == dataclasses.replace(model.PHYSICS["fidelity"], name=cfg.name, timestep=0.0025)
    assert model.n_substeps(model.load_model("fidelity+dt2.5")) == 4
    with pytest.raises(ValueError, match=r"or a variant: \[.*'fidelity\+dt2\.5'"):
        model.physics_config("fidelity+dt3")
    assert physics_suffix("fast+it10/10") == "_fast+it10-10"
    door = door_model.physics_config("fast+it10/10")
    assert (door.iterations, door.ls_iterations) == (10, 10)
    assert door == dataclasses.replace(door_model.PHYSICS["fast"], iterations=10, ls_iterations=10)


def test_model_is_dm_controls_bring_ball_with_a_mocap_target():
    from dm_control.suite import manipulator

    ref = mujoco.MjModel.from_xml_string(*manipulator.make_model(use_peg=False, insert=False))
    m = model.load_model("fidelity")
    names = lambda mm, n, obj: [getattr(mm, obj)(i).name for i in range(n)]  # noqa: E731
    assert names(m, m.ngeom, "geom") == names(ref, ref.ngeom, "geom")
    assert names(m, m.njnt, "joint") == names(ref, ref.njnt, "joint")
    options = ("timestep", "iterations", "ls_iterations", "cone", "solver", "integrator")
    for f in (*options, "tolerance"):
        assert getattr(m.opt, f) == getattr(ref.opt, f), f
    # Changed: the line search stops at a slope float32 resolves (model.py).
    assert ref.opt.ls_tolerance == 0.01 and m.opt.ls_tolerance == model.FLOAT32_LS_TOLERANCE
    np.testing.assert_array_equal(m.body_mass, ref.body_mass)
    np.testing.assert_array_equal(m.actuator_gear, ref.actuator_gear)
    assert m.nmocap == 1 and ref.nmocap == 0
    np.testing.assert_array_equal(m.actuator_ctrlrange, np.tile([-1.0, 1.0], (5, 1)))
    assert model.n_substeps(m) == 10


def test_fast_physics_prunes_contacts_but_keeps_the_task_ones(fast, fidelity):
    from mujoco.mjx._src.collision_driver import geom_pairs

    def pairs(m):
        return {frozenset((m.geom(a).name, m.geom(b).name)) for a, b, _ in geom_pairs(m)}

    p_fast, p_fid = pairs(fast.mj_model), pairs(fidelity.mj_model)
    assert len(p_fast) == 41 and len(p_fid) == 133 and p_fast < p_fid
    kept = [("ball", "floor"), ("ball", "wall1"), ("ball", "fingertip1"), ("ball", "palm1")]
    kept += [("thumbtip2", "fingertip2"), ("fingertip2", "floor"), ("fingertip1", "wall2")]
    kept += [("lower_arm", "floor"), ("thumbtip1", "wall1")]
    for a, b in kept:
        assert frozenset((a, b)) in p_fast, (a, b)
    assert not any("background" in p for p in p_fast)
    # What arm_reach prunes, exactly: the links but the finger- and thumbtips vs the walls.
    unpruned = dataclasses.replace(
        model.PHYSICS["fast"], name="fast+arm-walls-test", prune_by_reach=False
    )
    model.register_physics(unpruned)
    p_unpruned = pairs(model.load_model(unpruned.name))
    links = ("lower_arm", "hand", "palm1", "palm2", "thumb1", "thumb2", "finger1", "finger2")
    assert p_unpruned - p_fast == {frozenset((g, w)) for g in links for w in ("wall1", "wall2")}
    assert p_fast < p_unpruned
    assert fast.n_substeps * fast.mj_model.opt.timestep == pytest.approx(0.01)
    assert fast.mj_model.opt.iterations < fidelity.mj_model.opt.iterations


def test_arm_reach_bounds_every_configuration(fidelity):
    """`model.arm_reach` bounds each arm geom's distance from the root joint over random joint
    configurations and is not loose by more than a few centimetres; the links it prunes from the
    walls stay clear of them (MuJoCo's own geom distance), so the pruning is exact."""
    m = fidelity.mj_model
    d = mujoco.MjData(m)
    root = m.body_pos[m.body("upper_arm").id]
    arm = [m.geom(n).id for n in model._REACHING_GEOMS + model._THUMBTIPS + model._HIGH_GEOMS]
    bound = {g: model.arm_reach(m, g) for g in arm}
    rng = np.random.default_rng(0)
    joints = [m.joint(n) for n in model.ARM_JOINTS + model.GRIPPER_JOINTS]
    reached = dict.fromkeys(arm, 0.0)
    walls = [m.geom(w).id for w in ("wall1", "wall2")]
    clearance = model.wall_clearance(m)
    nearest = {}
    for i in range(400):
        for j in joints:
            lo, hi = j.range if m.jnt_limited[j.id] else (-np.pi, np.pi)
            d.qpos[m.jnt_qposadr[j.id]] = 0.0 if i == 0 else rng.uniform(lo, hi)
        mujoco.mj_kinematics(m, d)
        for g in arm:
            half = m.geom_size[g][1] if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
            axis = d.geom_xmat[g].reshape(3, 3)[:, 2]
            far = max(np.linalg.norm(d.geom_xpos[g] + s * half * axis - root) for s in (-1, 1))
            reached[g] = max(reached[g], far + m.geom_size[g][0])
            for wall in walls if bound[g] < clearance else ():  # a pruned pair
                gap = mujoco.mj_geomDistance(m, d, g, wall, 1.0, None)
                nearest[g] = min(nearest.get(g, 1.0), gap)
    assert len(nearest) == 10  # every link but the tips never comes within margin of a wall
    assert all(gap > m.geom_margin[g] for g, gap in nearest.items()), nearest
    for g in arm:
        assert reached[g] <= bound[g] + 1e-9, (m.geom(g).name, reached[g], bound[g])
        assert bound[g] - reached[g] < 0.03, (m.geom(g).name, reached[g], bound[g])
    assert model.plane_distance(m, "wall1") == pytest.approx(0.8 / np.sqrt(2))
    assert model.plane_distance(m, "floor") == pytest.approx(0.4)


def test_export_loads_without_dm_control(tmp_path, monkeypatch):
    model.main(["--export", str(tmp_path)])
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "dm_control" else real(n, *a)
    )
    with pytest.raises(FileNotFoundError, match="model_dir"):
        model.load_model("fast")
    m = model.load_model("fast", tmp_path)
    assert m.ngeom == 21 and m.nmocap == 1 and m.opt.timestep == 0.0025


def test_export_roundtrip_is_the_same_model(tmp_path):
    model.export_model(tmp_path)
    a, b = model.load_model("fast", tmp_path), model.load_model("fast")
    assert (a.ngeom, a.nbody, a.nq, a.nu, a.nmocap) == (b.ngeom, b.nbody, b.nq, b.nu, b.nmocap)
    np.testing.assert_array_equal(a.geom_contype, b.geom_contype)
    np.testing.assert_allclose(a.body_mass, b.body_mass)
    env = BringBall(physics="fast", model_dir=str(tmp_path))
    assert env.observation_size == 44


def test_contract_layout_options_and_masks(fast):
    fast.validate()
    assert fast.observation_size == OBS_SIZE == 44 and fast.action_size == 5
    assert list(fast.obs_layout) == [
        "arm_pos", "gripper_pos", "arm_vel", "gripper_vel", "touch", "hand_pose",
        "object_pos", "object_ori", "object_vel", "target_pos", "target_ori",
    ]  # fmt: skip
    assert fast.task.names == ("reach", "grasp", "place") and fast.num_options == 3
    assert fast.episode_length == 500 and fast.bonus_option == 1 and fast.count_xi == 10.0
    assert fast.count_bins.num_cells == 20 * 36 * 10
    reach, grasp, place = fast.options
    assert reach.learned_dims == place.learned_dims == (0, 1, 2, 3) and grasp.learned_dims == ()
    assert grasp.actor_inputs == ()
    size = lambda names: layout_mask(OBS_LAYOUT, names, 44).sum()  # noqa: E731
    assert size(reach.actor_inputs) == 8 + 8 + 4 + 4 + 2  # Table 4.2
    assert size(place.actor_inputs) == 8 + 8 + 4 + 2 + 2
    assert size(grasp.critic_inputs) == 8 + 4 + 2 + 2  # Table 4.3
    assert size(reach.termination_inputs) == 8 + 4 + 4 + 4 + 2  # Table 4.4
    obs = jnp.zeros(44)
    open_, held = jnp.array([25.0, 0.0, 50.0]), jnp.array([25.0, 1.0, 50.0])
    np.testing.assert_array_equal(reach.default_action(obs, held), [0, 0, 0, 0, -1])
    np.testing.assert_array_equal(grasp.default_action(obs, open_), [0, 0, 0, 0, 1])
    np.testing.assert_array_equal(place.default_action(obs, held), [0, 0, 0, 0, 0.5])
    np.testing.assert_array_equal(place.default_action(obs, open_), [0, 0, 0, 0, 0])


def test_gripper_sign_and_grasp_width_from_the_model(fidelity):
    """+1 on the grasp motor closes the fingers; the gate width is 2·(ball + fingertip radius)."""
    m, ix = fidelity.mj_model, fidelity.ix
    assert task.GRASP_WIDTH == pytest.approx(2 * (ix.ball_radius + ix.fingertip_radius))
    assert task.GRASP_RADIUS < ix.ball_radius
    d = mujoco.MjData(m)
    widths = {}
    for u in (-1.0, 1.0):
        mujoco.mj_resetData(m, d)
        d.ctrl[options.GRIPPER_DIM] = u
        mujoco.mj_step(m, d, 500)
        widths[u] = np.linalg.norm(d.xpos[ix.fingertip] - d.xpos[ix.thumbtip])
    assert widths[1.0] < 0.02 < task.GRASP_WIDTH < 0.1 < widths[-1.0]


def test_task_potential_bounds_and_gate():
    t = task.make_task()
    at = lambda g, b, tg, w: {  # noqa: E731
        "grasp": jnp.array(g), "ball": jnp.array(b), "target": jnp.array(tg),
        "fingertip_distance": jnp.float32(w), "hand_angle": jnp.float32(0.0),
    }  # fmt: skip
    best = at([0.1, 0.3], [0.1, 0.3], [0.1, 0.3], 0.03)
    assert float(t.potential(best)) == pytest.approx(task.UPPER_BOUND) == 125.0
    np.testing.assert_array_equal(t.stage_values(at([0, 0.3], [0.01, 0.3], [0, 0], 0.03))[1], 1)
    np.testing.assert_array_equal(t.stage_values(at([0, 0.3], [0.02, 0.3], [0, 0], 0.03))[1], 0)
    np.testing.assert_array_equal(t.stage_values(at([0, 0.3], [0.01, 0.3], [0, 0], 0.07))[1], 0)


def test_contact_check_matches_mujoco(fidelity):
    m, ix = fidelity.mj_model, fidelity.ix
    pairs = ContactPairs.from_model(m)
    f = jax.jit(lambda x, r: min_distance(pairs, x, r))
    d, rng = mujoco.MjData(m), np.random.default_rng(0)
    touching = 0
    for _ in range(60):
        q = rng.uniform(ix.arm_range[:, 0], ix.arm_range[:, 1])
        d.qpos[np.r_[ix.arm_qpos, ix.gripper_qpos]] = q
        d.qpos[ix.ball_qpos] = [rng.uniform(-0.45, 0.45), ix.ball_radius + rng.normal(0, 2e-3), 0]
        mujoco.mj_forward(m, d)
        dist = float(f(d.geom_xpos.astype(np.float32), d.geom_xmat.astype(np.float32)))
        assert (d.ncon == 0) == (dist > 0), (d.ncon, dist)
        touching += d.ncon > 0
    assert 10 < touching < 50  # both outcomes were exercised


# --- reset ----------------------------------------------------------------------------------------


def test_reset_shapes_and_dtypes(resets):
    s = resets
    assert s.obs.shape == (N_RESET, 44) and s.obs.dtype == jnp.float32
    assert s.reward.shape == s.done.shape == (N_RESET,) and s.reward.dtype == jnp.float32
    assert INFO_KEYS <= set(s.info) and set(s.metrics) == METRIC_KEYS
    assert s.info["stage_values"].shape == s.info["subtask_rewards"].shape == (N_RESET, 3)
    assert s.info["count_cell"].dtype == jnp.int32
    np.testing.assert_array_equal(s.reward, 0.0)
    np.testing.assert_array_equal(s.info["subtask_rewards"], 0.0)
    assert np.all(np.isfinite(s.obs))


def test_reset_distribution(fast, resets):
    ix, data = fast.ix, resets.data
    ball = np.asarray(data.qpos[:, ix.ball_qpos])
    np.testing.assert_allclose(ball[:, 1], ix.ball_radius + 1e-3, atol=1e-6)  # on the floor
    assert np.abs(ball[:, 0]).max() <= 0.38 and ball[:, 0].std() > 0.15
    assert np.abs(np.asarray(data.qvel[:, ix.ball_qvel[0]])).max() <= 5.0
    values = np.asarray(resets.info["stage_values"])
    np.testing.assert_array_equal(values[:, 1], 0.0)  # never grasped
    gripper_ball = np.linalg.norm(
        np.asarray(data.site_xpos[:, ix.grasp_site] - data.xpos[:, ix.ball]), axis=-1
    )
    assert gripper_ball.min() > 0.1
    target = np.asarray(data.mocap_pos[:, 0])
    assert target[:, 0].min() >= -0.4 and target[:, 0].max() <= 0.4 and target[:, 0].std() > 0.15
    assert target[:, 2].min() >= 0.1 and target[:, 2].max() <= 0.4 and target[:, 2].std() > 0.05
    assert np.linalg.norm(target[:, [0, 2]] - ball[:, :2], axis=-1).min() > 0.05  # not at target
    np.testing.assert_allclose(np.asarray(data.xpos[:, ix.target]), target, atol=1e-6)
    arm = np.asarray(data.qpos[:, ix.arm_qpos])
    assert arm.std(axis=0).min() > 0.5  # arm angles vary
    assert np.sum(np.all(arm == 0, axis=1)) <= 2  # the fallback is rare
    g = np.asarray(data.qpos[:, ix.gripper_qpos])
    np.testing.assert_array_equal(g[:, 0], g[:, 2])  # finger = thumb


def test_reset_has_no_contact_in_cpu_mujoco(fidelity, resets):
    """dm_control's own criterion on the full model: ncon == 0 after mj_forward."""
    m = fidelity.mj_model
    d = mujoco.MjData(m)
    for i in range(N_RESET):
        for f in DATA_FIELDS:
            getattr(d, f)[:] = np.asarray(getattr(resets.data, f)[i])
        mujoco.mj_forward(m, d)
        assert d.ncon == 0, i


def test_reset_same_key_same_state_and_keys_differ(fast, resets):
    again = jax.jit(BatchedEnv(fast, N_RESET).reset)(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(again.obs, resets.obs)
    assert len(np.unique(np.asarray(resets.data.qpos[:, 0]))) == N_RESET
    rng = resets.info["rng"]
    typed = jnp.issubdtype(rng.dtype, jax.dtypes.prng_key)
    rngs = np.asarray(jax.random.key_data(rng) if typed else rng)
    assert len({tuple(r) for r in rngs.reshape(N_RESET, -1)}) == N_RESET


def _dm_control_obs(states_data, i):
    from dm_control import suite

    env = suite.load("manipulator", "bring_ball")
    physics = env.physics
    physics.named.model.body_pos["target_ball"] = np.asarray(states_data.mocap_pos[i, 0])
    physics.named.model.body_quat["target_ball"] = np.asarray(states_data.mocap_quat[i, 0])
    with physics.reset_context():
        physics.data.qpos[:] = np.asarray(states_data.qpos[i])
        physics.data.qvel[:] = np.asarray(states_data.qvel[i])
    obs = env.task.get_observation(physics)
    return np.concatenate([np.ravel(v) for v in obs.values()])


def test_observation_matches_dm_control_at_reset(resets):
    for i in range(3):
        np.testing.assert_allclose(resets.obs[i], _dm_control_obs(resets.data, i), atol=1e-5)


# --- fast rollout: BatchedEnv, jit + vmap -------------------------------------------------------


def test_rollout_is_finite_and_keeps_its_structure(rollout, resets):
    final, traj = rollout
    assert jax.tree.structure(final) == jax.tree.structure(jax.tree.map(lambda x: x[:4], resets))
    for k in ("obs", "reward", "phi", "subtask_rewards", "qpos"):
        assert np.all(np.isfinite(traj[k])), k
    assert traj["obs"].shape == (T_ROLL, N_ROLL, 44)
    np.testing.assert_array_equal(traj["done"], 0.0)  # no terminal states before the limit


def test_a_seed_vmap_of_the_batched_env_is_one_flat_batch(fast, resets):
    """vmap over seeds of BatchedEnv.step (what multi-seed training runs) equals the step of the
    same envs as one flat batch; nested vmaps of the MJX step miscompiled on the CPU before
    `envs.wrappers.folded_vmap` folded the seed axis into the env axis."""
    flat = jax.tree.map(lambda x: x[:4], resets)
    seeds = jax.tree.map(lambda x: x.reshape(2, 2, *x.shape[1:]), flat)
    action = jax.random.uniform(jax.random.PRNGKey(3), (4, 5), minval=-1.0, maxval=1.0)
    t = jnp.int32(0)
    by_seed = jax.jit(jax.vmap(BatchedEnv(fast, 2).step, in_axes=(0, 0, None)))(
        seeds, action.reshape(2, 2, 5), t
    )
    one_batch = jax.jit(BatchedEnv(fast, 4).step)(flat, action, t)
    for f in ("qpos", "qvel"):
        np.testing.assert_allclose(
            np.asarray(getattr(by_seed.data, f)).reshape(4, -1),
            np.asarray(getattr(one_batch.data, f)),
            atol=1e-5,
        )
    np.testing.assert_allclose(by_seed.obs.reshape(4, -1), one_batch.obs, atol=1e-5)


def _replayed_contacts(m, start, traj):
    """CPU MuJoCo, which has no cap, replays every control step of a rollout from its recorded
    start and counts the contacts within margin at each of its physics steps: [T, E] arrays of
    the most in the step and of those at its last physics step (the contacts MJX recorded)."""
    n_sub = model.n_substeps(m)
    start = {f: np.asarray(getattr(start.data, f)) for f in DATA_FIELDS}
    d = mujoco.MjData(m)
    peak = np.zeros(traj["qpos"].shape[:2], int)
    last = np.zeros_like(peak)
    for i, t in np.ndindex(*peak.shape[::-1]):  # env by env: the warm start is the env's own
        for f in DATA_FIELDS:
            getattr(d, f)[:] = traj[f][t - 1, i] if t else start[f][i]
        d.ctrl[:] = np.clip(traj["action"][t, i], -1.0, 1.0)
        for _ in range(n_sub):
            mujoco.mj_step(m, d)  # d.contact: what this physics step's solve saw
            c = d.contact[: d.ncon]
            last[t, i] = np.sum(c.dist < c.includemargin)
            peak[t, i] = max(peak[t, i], last[t, i])
    return peak, last


def test_contact_cap_never_drops_a_touching_contact(fast, roll_start, rollout):
    """`fast` passes only the nearest 8 contacts to the solver: exact while no more than 8 are
    within margin at once. CPU MuJoCo replays the rollout (`_replayed_contacts`); the scripted
    grasps bring 8 within margin at once, so a cap of 7 fails here."""
    m = fast.mj_model
    assert m.nnumeric == 1 and m.numeric(0).name == "max_contact_points"
    cap = contact_cap(m)
    assert cap == int(m.numeric_data[0]) == 8
    _, traj = rollout
    peak, last = _replayed_contacts(m, roll_start, traj)
    assert peak.max() <= cap, peak.max(0)
    assert peak[:, SCRIPTED].max() == cap, peak.max(0)  # the test sees a grasp at the cap
    # MJX kept the same contacts within margin from the same states, but for a contact at the
    # margin's edge now and then (float32 against float64: 9 of 1200 in the grasp, 2026-12-17).
    diff = traj["contact_within"] - np.minimum(last, cap)
    assert np.abs(diff).max() <= 1 and (diff == 0).mean() > 0.98, np.argwhere(diff != 0)[:5]
    # The env's `contacts_at_cap` metric (what the learner logs as physics/contacts_at_cap)
    # flags exactly the steps whose last physics step MJX saw at the cap, the grasps among
    # them, and, but for the same edge cases, those CPU MuJoCo counts at the cap there.
    at_cap = traj["at_cap"] == 1.0
    np.testing.assert_array_equal(at_cap, traj["contact_within"] == cap)
    assert at_cap[:, SCRIPTED].any() and not at_cap.all()
    assert (at_cap == (last == cap)).mean() > 0.98, np.argwhere(at_cap != (last == cap))[:5]


@pytest.fixture(scope="module")
def fidelity_grasps(fidelity):
    """The rollout's 4 envs (2 random, 2 scripted, from the same poses) under `fidelity`."""
    start = jax.jit(BatchedEnv(fidelity, N_ROLL).reset)(jax.random.PRNGKey(0))
    start = _scripted_start(fidelity, start)
    run = _make_rollout(fidelity, BatchedEnv(fidelity, N_ROLL), T_ROLL)
    _, traj = run(start, jax.random.PRNGKey(1), jnp.asarray(SCRIPTED))
    return start, jax.tree.map(np.asarray, traj)


def test_fidelity_contact_cap_never_drops_a_touching_contact(fidelity, fidelity_grasps):
    """`fidelity` passes the nearest 10 contacts to its solver, which is dm_control's physics
    only while no more than 10 are within margin at once: CPU MuJoCo's replay of a grasping
    rollout under dm_control's options never counts as many, and the env flags no step at it."""
    cap = contact_cap(fidelity.mj_model)
    assert cap == 10
    start, traj = fidelity_grasps
    assert traj["stage_values"][:, SCRIPTED, 1].max() == 1.0  # a scripted env grasped the ball
    peak, last = _replayed_contacts(fidelity.mj_model, start, traj)
    assert peak.max() < cap, peak.max(0)  # headroom: no contact was dropped
    assert peak[:, SCRIPTED].max() >= 6, peak.max(0)  # the grasp brings many within margin
    diff = traj["contact_within"] - last
    assert np.abs(diff).max() <= 1 and (diff == 0).mean() > 0.98, np.argwhere(diff != 0)[:5]
    assert not traj["at_cap"].any()


def test_reward_identity(rollout):
    _, traj = rollout
    np.testing.assert_allclose(traj["subtask_rewards"].sum(-1), traj["reward"], atol=1e-4)
    np.testing.assert_allclose(traj["reward"][1:], np.diff(traj["phi"], axis=0), atol=1e-4)
    assert np.abs(traj["reward"]).max() > 0


def test_same_key_same_trajectory(rollout_fn, roll_start, rollout):
    _, again = rollout_fn(roll_start, jax.random.PRNGKey(1), jnp.asarray(SCRIPTED))
    np.testing.assert_array_equal(np.asarray(again["obs"]), rollout[1]["obs"])
    # Envs of one batch get their own keys: their random trajectories differ.
    assert not np.allclose(rollout[1]["action"][:, 0], rollout[1]["action"][:, 1])
    assert not np.allclose(rollout[1]["obs"][:, 0], rollout[1]["obs"][:, 1])


def test_scripted_controller_solves_the_task(rollout):
    """Reach, close, carry on the `fast` MJX env: Φ_task passes 100 (upper bound 125), also
    when the grasp option's default action does the closing (env 3)."""
    _, traj = rollout
    phi = traj["phi"][:, SCRIPTED]
    assert phi.max(axis=0).min() > 100, phi.max(axis=0)
    assert phi.max() <= task.UPPER_BOUND + 1e-3
    grasped = traj["stage_values"][:, SCRIPTED, 1] > 0.5
    assert grasped.any(axis=0).all()
    touch = traj["obs"][:, SCRIPTED][..., OBS_LAYOUT["touch"]]
    assert touch[grasped].max() > 0  # a held ball presses on the touch sensors
    assert len(np.unique(traj["count_cell"][:, SCRIPTED])) > 10  # the count features move


def test_fast_mjx_matches_cpu_mujoco_on_the_same_model(fast, roll_start, rollout):
    """The random envs of the rollout, replayed by mj_step on the `fast` MjModel, 50 steps.

    Only a prefix: with `fast`'s few solver iterations the solve is not converged at some finger
    contacts, and float32 MJX and float64 MuJoCo then settle differently (in this rollout env 1
    jumps at step 59 to 5e-3 rad in the arm, 4e-2 in a fingertip). `fidelity` (converged) is
    checked over the full 100 steps below.
    """
    _, traj = rollout
    steps = 50
    for i in np.flatnonzero(~SCRIPTED):
        data0 = {f: np.asarray(getattr(roll_start.data, f)[i]) for f in DATA_FIELDS}
        q_cpu = cpu_rollout(fast.mj_model, data0, traj["action"][:steps, i])
        q_mjx = np.concatenate([data0["qpos"][None], traj["qpos"][:steps, i]])
        dev = deviation(fast, q_mjx[:, None], q_cpu[:, None])
        assert dev["arm_rad"].max() < 1e-3 and dev["gripper_rad"].max() < 1e-3, dev


def test_observation_matches_dm_control_after_steps(rollout):
    final, _ = rollout
    touch = OBS_LAYOUT["touch"]
    for i in range(N_ROLL):
        ours, ref = np.asarray(final.obs[i]), _dm_control_obs(final.data, i)
        keep = np.ones(44, bool)
        keep[touch] = False  # touch: from the last substep's forces, dm_control's too, not here
        np.testing.assert_allclose(ours[keep], ref[keep], atol=1e-4)


# --- fidelity vs CPU MuJoCo -----------------------------------------------------------------


def test_fidelity_mjx_tracks_cpu_mujoco(fidelity, fast, resets):
    """MJX `fidelity` vs mj_step on a copy of its MjModel with dm_control's line-search
    tolerance restored (so dm_control's options throughout), 100 control steps, 2 envs from
    reset states (ball rolling), random actions. Tolerance 1e-3 rad / 1e-3 m; the measured
    deviation is ~5e-6 (float32 MJX vs float64 MuJoCo)."""
    n = 2
    start = jax.tree.map(lambda x: x[:n], resets)
    data = jax.vmap(lambda *f: fidelity._data0.replace(**dict(zip(DATA_FIELDS, f, strict=True))))(
        *[getattr(start.data, f) for f in DATA_FIELDS]
    )
    start = start.replace(data=data)
    actions = jax.random.uniform(jax.random.PRNGKey(3), (T_FID, n, 5), minval=-1.0, maxval=1.0)

    @jax.jit
    def run(s, actions):
        def body(s, a):
            s = jax.vmap(fidelity.step)(s, a)
            return s, s.data.qpos

        return jax.lax.scan(body, s, actions)[1]

    q_mjx = np.asarray(run(start, actions))
    reference = copy.deepcopy(fidelity.mj_model)
    reference.opt.ls_tolerance = 0.01  # dm_control's (MuJoCo's default)
    for i in range(n):
        data0 = {f: np.asarray(getattr(start.data, f)[i]) for f in DATA_FIELDS}
        q_cpu = cpu_rollout(reference, data0, np.asarray(actions[:, i]))
        q = np.concatenate([data0["qpos"][None], q_mjx[:, i]])
        dev = deviation(fidelity, q[:, None], q_cpu[:, None])
        for k, v in dev.items():
            assert v.max() < 1e-3, (k, v)


def test_float32_line_search_tolerance_leaves_cpu_mujoco_unchanged(fidelity, resets):
    """`fidelity`'s line-search tolerance (model.FLOAT32_LS_TOLERANCE, for float32 MJX) changes
    nothing in float64 MuJoCo: from two reset states, 100 control steps of random actions give
    the same trajectories as dm_control's 0.01."""
    dm = copy.deepcopy(fidelity.mj_model)
    dm.opt.ls_tolerance = 0.01
    assert fidelity.mj_model.opt.ls_tolerance == model.FLOAT32_LS_TOLERANCE
    actions = np.asarray(jax.random.uniform(jax.random.PRNGKey(5), (T_FID, 2, 5), minval=-1.0))
    for i in range(2):
        data0 = {f: np.asarray(getattr(resets.data, f)[i]) for f in DATA_FIELDS}
        ours = cpu_rollout(fidelity.mj_model, data0, actions[:, i])
        theirs = cpu_rollout(dm, data0, actions[:, i])
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)
        assert np.abs(np.diff(ours, axis=0)).max() > 1e-3  # the arm moved


# --- adapters -------------------------------------------------------------------------------------


def test_brax_adapter_shapes_under_brax_training_wrappers(fast):
    from brax.envs.wrappers import training

    from envs.brax_adapter import BraxEnv

    benv = BraxEnv(fast)
    assert benv.observation_size == 44 and benv.action_size == 5 and benv.backend == "mjx"
    wrapped = training.wrap(benv, episode_length=500)
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    w = jax.eval_shape(wrapped.reset, keys)
    w2 = jax.eval_shape(wrapped.step, w, jax.ShapeDtypeStruct((3, 5), jnp.float32))
    assert w2.obs.shape == (3, 44) and w2.reward.shape == w2.done.shape == (3,)
    assert set(w2.metrics) == METRIC_KEYS and w2.reward.dtype == jnp.float32
    assert jax.tree.structure(w2) == jax.tree.structure(w)


def test_render_frames(fast, rollout, require_offscreen_gl):
    require_offscreen_gl(fast.mj_model)
    from envs.bring_ball.render import render
    from experiments.evaluate import render_frames

    _, traj = rollout  # the video's path: env data stacked along time, [T]
    data = types.SimpleNamespace(**{f: traj[f][:3, 2] for f in DATA_FIELDS})
    frames = render_frames("bring_ball", fast, data)
    assert len(frames) == 3 and frames[0].shape == (240, 320, 3) and frames[0].dtype == np.uint8
    assert frames[0].std() > 0
    one = types.SimpleNamespace(**{f: traj[f][:3, 2:3] for f in DATA_FIELDS})  # [T, 1]
    assert np.array_equal(np.stack(render(fast, one)), np.stack(frames))


def test_fidelity_physics_asks_for_float32_products(fast, fidelity, dot_precisions):
    """A GPU runs float32 products at JAX's default precision in TF32; `fidelity` must compute
    there what the CPU fidelity tests measure, so none of its step's products is left at the
    default, and every config resets in float32 (one reset distribution on every backend)."""
    key = jax.random.PRNGKey(0)
    action = jax.ShapeDtypeStruct((fast.action_size,), jnp.float32)
    for env in (fast, fidelity):
        reset = dot_precisions(env.reset, key)
        assert reset["HIGHEST"] > 0 and reset["DEFAULT"] == 0, env.config.physics
    ref = dot_precisions(fidelity.step, jax.eval_shape(fidelity.reset, key), action)
    quick = dot_precisions(fast.step, jax.eval_shape(fast.reset, key), action)
    assert ref["HIGHEST"] > 0 and ref["DEFAULT"] == 0
    assert quick["DEFAULT"] > 0  # `fast` keeps the default (a throughput choice)


def test_handover_counts_the_chains_option_runs(fast):
    """envs.bring_ball.handover's bookkeeping on settings whose answer is known: β = 1 everywhere
    runs every option for one step in turn (grasp every third step, runs of 1), β = 0 keeps
    reach for the whole episode (no grasp run)."""
    from envs.bring_ball.handover import chain_rollout

    steps = 30
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    out = chain_rollout(fast, keys, jnp.asarray([[1.0] * 4, [0.0] * 4]), steps)
    np.testing.assert_array_equal(out["grasp_runs"][0], [steps // 3] * 2)
    np.testing.assert_array_equal(out["grasp_steps"][0], [steps // 3] * 2)
    np.testing.assert_array_equal(out["longest_grasp_run"][0], [1, 1])
    np.testing.assert_array_equal(out["grasp_runs"][1], [0, 0])
    np.testing.assert_array_equal(out["longest_grasp_run"][1], [0, 0])
    assert not out["opened"].any()  # 30 steps from reset are too few to reach and close
