"""Door env (Section 4.2): model, OSC fidelity vs robosuite, hull gate, scripted opener, MJX env.

CPU-MuJoCo tests (model, controller, hull, opener) are fast; the MJX tests share one module-scoped
BatchedEnv(2) whose reset and step compile once (about 2.5 min on a 2-core CPU; the persistent
cache in conftest.py makes re-runs fast).
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.door import Door, osc
from envs.door.cpu import CpuDoor, MjxStepDoor
from envs.door.hull import in_hull_jit
from envs.door.model import (
    ARM_INIT_QPOS,
    GEOMETRY,
    ModelIndex,
    export_model,
    load_model,
    set_door_pose,
    set_door_pose_mujoco,
)
from envs.door.observation import OBS_LAYOUT
from envs.door.scripted import held_grip_angles, pull_rewards
from envs.door.scripted import main as scripted_main
from envs.door.scripted import run as run_opener
from envs.door.task import GRASP_CLOSED_BELOW, THESIS_GRASP_CLOSED_BELOW
from envs.small_linalg import spd_inverse
from envs.wrappers import BatchedEnv

FIXTURE = os.path.join(os.path.dirname(__file__), "fixtures", "door_osc.npz")
YAW = -np.pi / 2 - 0.1
DOOR_POS, DOOR_QUAT = (
    np.array([-0.12, -0.35, 1.1]),
    np.array([np.cos(YAW / 2), 0, 0, np.sin(YAW / 2)]),
)


@pytest.fixture(scope="module")
def cpu():
    return CpuDoor()


# --- model ---------------------------------------------------------------------------------------


def test_collision_geometry_is_primitive_and_filtered():
    m = load_model()
    colliding = (m.geom_contype > 0) | (m.geom_conaffinity > 0)
    assert colliding.sum() == 18  # palm, 3 + 3 × 2 finger capsules, arm 5, door 3
    assert not np.any(m.geom_type[colliding] == mujoco.mjtGeom.mjGEOM_MESH)
    assert not np.any(m.geom_type[colliding] == mujoco.mjtGeom.mjGEOM_CYLINDER)
    assert m.opt.density == 0 and m.opt.viscosity == 0 and m.opt.timestep == 0.005
    # no robot-robot and no door-door pair can form
    ct, ca = m.geom_contype[colliding], m.geom_conaffinity[colliding]
    pairs = (ct[:, None] & ca[None]) | (ca[:, None] & ct[None])
    robot = ct > 0
    assert not pairs[np.ix_(robot, robot)].any() and not pairs[np.ix_(~robot, ~robot)].any()
    latch = load_model(latch=True)
    assert mujoco.mj_name2id(latch, mujoco.mjtObj.mjOBJ_JOINT, "door_latch_joint") >= 0
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "door_latch_joint") < 0


def test_door_pose_is_state_and_the_frame_is_fixed(cpu):
    """The sampled pose is the door root's body_pos/quat, as in robosuite: the frame is a static
    body (no root joints, no weld: nv = 7 arm + 6 finger + 1 hinge) and stays exactly in place
    under a 50 N pull on the handle while the hinge swings. In MJX the pose travels in mjx.Data
    (the mocap marker) and `posed_model` batches body_pos/quat alone."""
    m, d, ix = cpu.m, cpu.d, cpu.ix
    assert m.nv == 14 and m.body_weldid[ix.door_root] == 0
    assert mujoco.mjtEq.mjEQ_WELD not in set(m.eq_type)
    cpu.reset(DOOR_POS, DOOR_QUAT)
    np.testing.assert_allclose(d.xpos[ix.door_root], DOOR_POS, atol=1e-12)
    np.testing.assert_allclose(np.abs(d.xquat[ix.door_root] @ DOOR_QUAT), 1.0, atol=1e-12)
    normal = d.xmat[ix.latch_body].reshape(3, 3) @ np.array([0.0, -1.0, 0.0])
    d.xfrc_applied[ix.latch_body, :3] = 50.0 * normal
    for _ in range(200):
        mujoco.mj_step(m, d)
        np.testing.assert_array_equal(d.xpos[ix.door_root], m.body_pos[ix.door_root])
    d.xfrc_applied[:] = 0.0
    assert d.qpos[ix.hinge_qpos] > 0.3  # the door swung open

    env = Door()
    poses = np.stack([DOOR_POS, DOOR_POS + np.array([0.02, -0.01, 0.0])])
    both = jax.tree.map(lambda x: jnp.stack([x, x]), env._data0)
    data = set_door_pose(both, poses, np.stack([DOOR_QUAT, DOOR_QUAT]))
    body_pos = jax.vmap(lambda d: env.model_for(d).body_pos)(data)
    np.testing.assert_allclose(body_pos[:, ix.door_root], poses, atol=1e-6)
    xpos = jax.jit(jax.vmap(lambda d: mjx.kinematics(env.model_for(d), d).xpos))(data)
    np.testing.assert_allclose(xpos[:, ix.door_root], poses, atol=1e-6)
    assert not np.allclose(xpos[0, ix.door_body], xpos[1, ix.door_body])  # the panel follows


def test_latch_holds_the_door_until_the_handle_is_turned():
    """With `latch=True` (robosuite's door_lock.xml) the latch tip clears the frame at rest, a
    50 N pull on the handle leaves the door on its catch, and the same pull swings it to its
    0.4 rad limit once the handle is turned (either way) past the frame; MJX's step of the
    latch model does the same as MuJoCo's, to 1 mrad."""
    cpu = CpuDoor(latch=True)
    m, d, ix = cpu.m, cpu.d, cpu.ix
    joint = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "door_latch_joint")
    latch, latch_dof = m.jnt_qposadr[joint], m.jnt_dofadr[joint]
    turns, steps, pull_from = np.array([0.0, 5.0, -5.0]), 600, 200
    cpu.reset(DOOR_POS, DOOR_QUAT)
    assert d.ncon == 0  # nothing touches at rest, the latch tip included
    normal = d.xmat[ix.latch_body].reshape(3, 3) @ np.array([0.0, -1.0, 0.0])
    mx, d0 = mjx.put_model(m, impl="jax"), mjx.put_data(m, d, impl="jax")
    final = []
    for turn in turns:
        cpu.reset(DOOR_POS, DOOR_QUAT)
        d.qfrc_applied[latch_dof] = turn
        for step in range(steps):
            d.xfrc_applied[ix.latch_body, :3] = 50.0 * normal if step >= pull_from else 0.0
            mujoco.mj_step(m, d)
        final.append((d.qpos[ix.hinge_qpos], d.qpos[latch]))
    hinge, turned = np.array(final).T
    assert np.all(np.abs(turned[1:]) > 1.5) and np.all(hinge[1:] > 0.39), final
    assert abs(turned[0]) < 0.01 and hinge[0] < 0.03, final

    def pulled(turn):
        def body(dx, step):
            pull = jnp.where(step >= pull_from, 50.0, 0.0) * normal
            dx = dx.replace(xfrc_applied=dx.xfrc_applied.at[ix.latch_body, :3].set(pull))
            return mjx.step(mx, dx), None

        dx = d0.replace(qfrc_applied=d0.qfrc_applied.at[latch_dof].set(turn))
        dx, _ = jax.lax.scan(body, dx, jnp.arange(steps))
        return jnp.stack([dx.qpos[ix.hinge_qpos], dx.qpos[latch]])

    np.testing.assert_allclose(jax.jit(jax.vmap(pulled))(turns), final, atol=1e-3)


def test_tree_barrier_changes_no_value(monkeypatch):
    """envs/mjx_tree_barrier.py only limits XLA's fusion: kinematics (12 tree levels here) and the
    mass matrix come out the same with and without it."""
    from mujoco.mjx._src import scan

    from envs import mjx_tree_barrier

    assert mjx_tree_barrier.install()
    m = mjx.put_model(load_model("fast"), impl="jax")
    rng = np.random.default_rng(0)
    data = mjx.make_data(m).replace(qpos=jnp.asarray(rng.uniform(-1, 1, m.nq), jnp.float32))

    def forward(d):
        d = mjx.kinematics(m, d)
        return mjx.crb(m, mjx.com_pos(m, d))

    with_barrier = jax.jit(forward)(data)
    monkeypatch.setattr(scan, "_nvmap", scan._nvmap_unbarriered)
    without = jax.jit(forward)(data)
    for field in ("xpos", "xquat", "geom_xpos"):
        np.testing.assert_allclose(getattr(with_barrier, field), getattr(without, field), atol=1e-6)
    np.testing.assert_allclose(with_barrier._impl.cinert, without._impl.cinert, atol=1e-6)
    qm = with_barrier._impl.qM
    np.testing.assert_allclose(qm, without._impl.qM, atol=1e-6)
    assert float(np.abs(qm).max()) > 0


def test_export_loads_without_robosuite_assets(tmp_path):
    paths = export_model(str(tmp_path))
    assert len(paths) == 2
    exported = load_model(model_dir=str(tmp_path))
    composed = load_model()
    assert exported.nq == composed.nq and exported.ngeom == composed.ngeom
    np.testing.assert_allclose(exported.geom_size, composed.geom_size, atol=1e-6)
    size = sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(tmp_path) for f in fs)
    assert size < 20e6
    # a folder exported before a collision-geometry change is refused, not run with old shapes
    door_xml = tmp_path / "door.xml"
    door_xml.write_text(door_xml.read_text().replace(GEOMETRY, "finger-capsules-0"))
    with pytest.raises(ValueError, match="re-export"):
        load_model(model_dir=str(tmp_path))


# --- controller ----------------------------------------------------------------------------------


def _set_fixture_state(cpu, f, i: int, hinge: float) -> None:
    """CPU MuJoCo at fixture state `i` (door pose, arm and gripper joints), the door at `hinge`."""
    m, d, ix = cpu.m, cpu.d, cpu.ix
    mujoco.mj_resetData(m, d)
    set_door_pose_mujoco(m, d, ix, f["door_pos"][i], f["door_quat"][i])
    d.qpos[ix.arm_qpos], d.qvel[ix.arm_dof] = f["arm_qpos"][i], f["arm_qvel"][i]
    d.qpos[ix.gripper_qpos], d.qvel[ix.gripper_dof] = f["gripper_qpos"][i], f["gripper_qvel"][i]
    d.qpos[ix.hinge_qpos] = hinge
    mujoco.mj_forward(m, d)


def test_osc_torques_match_robosuite_fixture(cpu):
    """JAX OSC_POSE vs robosuite 1.5's own torques (benchmarks/door_reference.py fixtures)."""
    f = np.load(FIXTURE)
    m, d, ix = cpu.m, cpu.d, cpu.ix
    errors, unsaturated = [], 0
    for i in range(len(f["action"])):
        _set_fixture_state(cpu, f, i, f["hinge"][i, 0])
        rot = d.site_xmat[ix.eef_site].reshape(3, 3)
        goal = cpu._goal(f["action"][i], d.site_xpos[ix.eef_site], rot)
        tau = np.asarray(cpu._torques(osc.arm_state_mujoco(m, d, ix), *goal, f["posture"][i]))
        errors.append(np.abs(tau - f["torques"][i]).max())
        unsaturated += np.sum(np.abs(f["torques"][i]) < 0.99 * cpu.high)
    assert unsaturated > 20  # the fixture exercises the unclipped law, not only the limits
    assert max(errors) < 2e-3, max(errors)


def test_observation_matches_robosuites_on_fixture_states(cpu):
    """Table 4.10's 53 observations of each fixture state, read from our scene, equal robosuite's
    own observables of it (benchmarks/door_reference.py records both), the door swung open or
    shut: the same joints, sites and bodies, in the same order, frames and signs."""
    f = np.load(FIXTURE)
    for i in range(len(f["action"])):
        _set_fixture_state(cpu, f, i, f["observed_hinge"][i])  # the door swung open to 1.3 rad
        ours = np.asarray(cpu.obs())
        for name, block in OBS_LAYOUT.items():
            np.testing.assert_allclose(
                ours[block], f["observation"][i, block], atol=2e-5, err_msg=f"{name}, state {i}"
            )
    assert np.ptp(f["observation"][:, OBS_LAYOUT["arm_qvel"]]) > 0.1  # moving states


def test_spd_inverse_matches_numpy():
    rng = np.random.default_rng(0)
    for n in (3, 6, 7):
        b = rng.normal(size=(16, n, n))
        a = b @ np.swapaxes(b, 1, 2) + 0.1 * np.eye(n)
        got = jax.vmap(spd_inverse)(jnp.asarray(a, jnp.float32))
        np.testing.assert_allclose(got, np.linalg.inv(a), rtol=2e-3, atol=2e-3)
    singular = jnp.asarray(np.diag([1.0, 1.0, 0.0]), jnp.float32)  # a rank-deficient inertia
    assert np.isfinite(np.asarray(spd_inverse(singular))).all()


def _arm_states(cpu, door_pos, door_quat, arm_qpos, arm_qvel, actions):
    """(ArmState, goal position, goal rotation), batched and float32, of CPU MuJoCo states built
    from per-state door poses, arm joints and actions."""
    m, d, ix = cpu.m, cpu.d, cpu.ix
    states, goals = [], []
    for i in range(len(actions)):
        mujoco.mj_resetData(m, d)
        set_door_pose_mujoco(m, d, ix, door_pos[i], door_quat[i])
        d.qpos[ix.arm_qpos], d.qvel[ix.arm_dof] = arm_qpos[i], arm_qvel[i]
        mujoco.mj_forward(m, d)
        states.append(osc.arm_state_mujoco(m, d, ix))
        rot = d.site_xmat[ix.eef_site].reshape(3, 3)
        goals.append(cpu._goal(actions[i], d.site_xpos[ix.eef_site], rot))
    s = jax.tree.map(lambda *x: jnp.asarray(np.stack(x), jnp.float32), *states)
    return (s, *(jnp.stack([g[k] for g in goals]) for k in (0, 1)))


def _batched_laws():
    """The OSC law vmapped over states, with our unrolled inverses and with robosuite's."""
    axes = (None, 0, 0, 0, 0, None, None)
    robosuite = functools.partial(osc.torques, inverses=osc.ROBOSUITE_INVERSES)
    law = jax.jit(jax.vmap(osc.torques, in_axes=axes), static_argnums=0)
    return law, jax.jit(jax.vmap(robosuite, in_axes=axes), static_argnums=0)


def test_osc_torques_equal_robosuites_inverses_on_fixture_states(cpu):
    """The unrolled SPD inverses give robosuite's inv / pinv torques (unclipped, to float32)."""
    f = np.load(FIXTURE)
    big = jnp.full((7,), 1e6)
    law, ref = _batched_laws()
    s, g_pos, g_rot = _arm_states(
        cpu, f["door_pos"], f["door_quat"], f["arm_qpos"], f["arm_qvel"], f["action"]
    )
    posture = jnp.asarray(f["posture"], jnp.float32)
    args = (cpu.osc_cfg, s, g_pos, g_rot, posture, -big, big)
    np.testing.assert_allclose(law(*args), ref(*args), rtol=1e-3, atol=1e-3)


# An arm configuration a training run reached (the arm stretched out: joints 4 and 6 at π, its
# task-space inertia J M⁻¹ Jᵀ singular to float32), where the controller's floored inverse once
# gave erratic torques and NaN, and the action it was then given.
SINGULAR_ARM_QPOS = np.array(
    [4.4334497, 5.463263, 6.2633142, 3.1400363, 6.2856345, 3.1393948, 6.28355]
)
SINGULAR_ACTION = np.array([0.99883324, -0.9883826, 0.984832, 0.82211936, 0.98721004, 0.9995241])


def test_osc_torques_stay_finite_and_steady_at_a_singularity(cpu):
    """Within 1e-3 rad of the singular configuration the torques are finite and move little,
    as float32's pinv's do (with the former pivot floor, 1e-7: NaN in ~1 % of the states and
    torques that jumped by the actuators' whole range)."""
    n, rng = 128, np.random.default_rng(0)
    s, g_pos, g_rot = _arm_states(
        cpu,
        [DOOR_POS] * n,
        [DOOR_QUAT] * n,
        SINGULAR_ARM_QPOS + 1e-3 * rng.normal(size=(n, 7)),
        np.zeros((n, 7)),
        [SINGULAR_ACTION] * n,
    )
    posture = jnp.broadcast_to(jnp.asarray(cpu.posture, jnp.float32), (n, 7))
    jac = np.concatenate([s.jac_pos[0], s.jac_rot[0]])
    eig = np.linalg.eigvalsh(jac @ np.linalg.inv(np.asarray(s.mass[0], np.float64)) @ jac.T)
    assert eig[0] < 1e-6 * eig[-1]  # the state is singular indeed
    low, high = jnp.asarray(cpu.low), jnp.asarray(cpu.high)
    law, ref = _batched_laws()
    tau = np.asarray(law(cpu.osc_cfg, s, g_pos, g_rot, posture, low, high))
    tau_ref = np.asarray(ref(cpu.osc_cfg, s, g_pos, g_rot, posture, low, high))
    assert np.isfinite(tau).all()
    assert tau.std(axis=0).max() < 3.0, tau.std(axis=0)  # ranges ±30.5 and ±6.8 N·m; 1e-7: 30
    assert np.abs(tau - tau_ref).mean() < 1.0


def test_osc_holds_and_moves(cpu):
    cpu.reset(DOOR_POS, DOOR_QUAT)
    e0 = cpu.d.site_xpos[cpu.ix.eef_site].copy()
    for _ in range(10):
        cpu.step(np.zeros(7))
    assert np.linalg.norm(cpu.d.site_xpos[cpu.ix.eef_site] - e0) < 1e-3
    for _ in range(10):
        cpu.step(np.array([0, 0, 1.0, 0, 0, 0, 0]))
    dz = cpu.d.site_xpos[cpu.ix.eef_site] - e0
    assert dz[2] > 0.05 and abs(dz[0]) < 0.02


def test_axis_angle_matches_scipy():
    from scipy.spatial.transform import Rotation

    v = np.array([0.3, -0.2, 0.4])
    np.testing.assert_allclose(osc.axis_angle_to_matrix(jnp.asarray(v)),
                               Rotation.from_rotvec(v).as_matrix(), atol=1e-6)  # fmt: skip


# --- grasp gate ----------------------------------------------------------------------------------


def test_in_hull_matches_delaunay():
    from scipy.spatial import Delaunay

    rng = np.random.default_rng(0)
    for _ in range(3):
        pts = rng.normal(size=(9, 3))
        queries = rng.normal(size=(200, 3)) * 0.6
        want = Delaunay(pts).find_simplex(queries) >= 0
        got = np.asarray(in_hull_jit(jnp.asarray(pts, jnp.float32), jnp.asarray(queries)))
        assert 20 < want.sum() < 180
        assert (got == want).mean() > 0.99  # boundary points may differ by rounding


# --- scripted opener -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def opened(cpu):
    return run_opener(cpu, DOOR_POS, DOOR_QUAT, steps=150)


def test_scripted_opener_opens_the_door(cpu, opened):
    _, values, phases = opened
    phi = values[:, 0] + values[:, 1] * values[:, 2]
    assert phi.max() > 100.0
    assert values[:, 1].max() == 1.0  # g_grasp fires
    assert values[1:, 1][np.array(phases) == "approach"].max() == 0.0
    assert values[:, 2].max() > 90.0  # the door swung open


def test_pull_rewards_split_def7_and_holding_the_open_door_keeps_the_bar(cpu, opened):
    """`pull_rewards` splits the pull option's Def. 7 reward into R_pull and the charges; the
    script's pull phase holds the grasp from its first held step until one drop (at the door's
    limit, where the drop costs all of Φ_pull), so what a pull option as good as the script can
    expect is positive, and more for one that holds the open door."""
    _, values, phases = opened
    r = pull_rewards(cpu.task, values, phases, gamma=0.95)
    assert r["total"] == pytest.approx(r["own"] + r["grasp_charge"] + r["reach_charge"], abs=1e-3)
    assert r["held"] >= 10 and r["own"] > 50.0
    assert r["drops"] <= 1 and r["rises"] == 0
    assert r["return"] > 0.0
    # The drop comes from pulling on against the hinge's limit: a script that stops turning
    # there keeps the bar, and the pull option the charge of all of Φ_pull.
    _, values, phases = run_opener(cpu, DOOR_POS, DOOR_QUAT, steps=150, hold_at_limit=True)
    held = pull_rewards(cpu.task, values, phases, gamma=0.95)
    assert held["drops"] == 0 and held["held"] == held["pull_steps"]
    assert held["return"] > r["return"] + 20.0


def test_hold_at_limit_alone_is_an_error(capsys):
    with pytest.raises(SystemExit):
        scripted_main(["--hold-at-limit"])
    assert "--hold-at-limit is an opener of --pull-rewards" in capsys.readouterr().err


@pytest.fixture(scope="module")
def held_angles(cpu):
    """The mean proximal finger joint at the opener's pull steps with the bar held."""
    return held_grip_angles(cpu, [(DOOR_POS, DOOR_QUAT)])


def test_grasp_gate_holds_while_the_fingers_hold_the_bar(held_angles):
    """While the opener pulls with the handle bar between the fingers, g_grasp's "closed below"
    threshold holds on >= 95 % of those steps: a gate that dropped there would charge the option
    in use Φ_pull for a grasp it still has (envs/door/task.py)."""
    assert len(held_angles) >= 10
    assert np.mean(held_angles < GRASP_CLOSED_BELOW) >= 0.95


def test_finger_capsules_close_on_the_bar_as_robosuites_meshes_do(held_angles):
    """The finger links' capsule chains (model._fit_finger_profiles) stop the fingers on the bar
    within 0.08 rad of where robosuite's own finger meshes stop them (median over the held
    steps; here the bounding-box capsules of each link stopped them 0.19 higher). With the
    meshes, the thesis's 0.55 holds on most held steps."""
    meshes = held_grip_angles(CpuDoor(mesh_fingers=True), [(DOOR_POS, DOOR_QUAT)])
    assert len(meshes) >= 10
    assert abs(np.median(held_angles) - np.median(meshes)) < 0.08
    assert np.mean(meshes < THESIS_GRASP_CLOSED_BELOW) >= 0.7


# --- the MJX env ---------------------------------------------------------------------------------
# One mjx.Model serves the whole batch (the door pose is in mjx.Data), so BatchedEnv(2)'s jit
# reset + step compile in about 2.5 min on the 2-core CPU (docs/door.md); DOOR_MJX_TESTS=0 skips.
mjx_tests = pytest.mark.skipif(
    os.environ.get("DOOR_MJX_TESTS") == "0", reason="DOOR_MJX_TESTS=0 (slow MJX compile)"
)


@pytest.fixture(scope="module")
def batched():
    env = Door()
    benv = BatchedEnv(env, 2)
    return env, benv, jax.jit(benv.reset), jax.jit(benv.step)


def test_spec(batched):
    env = batched[0]
    assert env.observation_size == 53 and env.action_size == 7
    assert [o.name for o in env.options] == ["reach", "grasp", "pull"]
    assert env.options[1].learned_dims == ()
    assert env.count_bins.num_cells == 100 and env.count_xi == 10.0 and env.bonus_option == 1
    with pytest.raises(ValueError, match="unknown Door settings"):
        Door(nope=1)
    with pytest.raises(ValueError, match="count_xi must be a finite bonus scale >= 0"):
        Door(count_xi=-1.0)  # refused before the model is composed
    with pytest.raises(ValueError, match="Door setting latch must be a boolean, got 'false'"):
        Door(latch="false")  # a CLI's `--env-override latch=false` is not a truthy string


@mjx_tests
def test_mjx_step_door_follows_cpu_mujoco(opened):
    """The opener's tool with MJX control steps (its state to MJX and back at every step) stays
    on CPU MuJoCo's track through the approach, from the same initial state and actions."""
    actions, values, _ = opened
    door = MjxStepDoor()
    door.reset(DOOR_POS, DOOR_QUAT)
    for t in range(12):
        door.step(actions[t])
        np.testing.assert_allclose(door.stage_values(), values[t + 1], rtol=0.02, atol=0.2)
    assert values[12, 0] > values[0, 0] + 1.0  # the approach has moved the reach potential
    assert door.d.time == pytest.approx(12 * 10 * 0.005)


@mjx_tests
def test_mjx_rollout(batched, opened):
    env, _, reset, step = batched
    s0 = reset(jax.random.PRNGKey(0))
    again = reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(s0.obs, again.obs)  # determinism (the step's: below)
    assert s0.obs.shape == (2, 53)
    assert not np.allclose(s0.obs[0], s0.obs[1])  # each env samples its own door and arm
    struct0 = jax.tree.structure(s0)

    # env 0 replays the CPU opener's first actions from the same (noise-free) initial state
    ix, data = env.ix, s0.data
    data = set_door_pose(data, DOOR_POS, DOOR_QUAT)
    data = data.replace(
        qpos=data.qpos.at[:, ix.arm_qpos].set(jnp.asarray(ARM_INIT_QPOS, data.qpos.dtype)),
    )
    data = jax.vmap(lambda d: mjx.kinematics(env.model_for(d), d))(data)
    posture = jnp.tile(jnp.asarray(ARM_INIT_QPOS, jnp.float32), (2, 1))
    state = s0.replace(data=data, info=dict(s0.info, posture=posture))
    actions, values, _ = opened
    rng = np.random.default_rng(0)
    mjx_values = []
    for t in range(len(actions)):  # env 0: the whole opener, replayed open loop in MJX
        a = np.stack([actions[t], rng.uniform(-1, 1, 7)]).astype(np.float32)
        before, state = state, step(state, jnp.asarray(a))
        if t == 0:  # the same state and actions step to the same state
            for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(step(before, a)), strict=True):
                np.testing.assert_array_equal(x, y)
        mjx_values.append(np.asarray(state.info["stage_values"][0]))
        assert jax.tree.structure(state) == struct0
        assert not np.isnan(np.asarray(state.obs)).any()
        # Each door frame stays exactly at its own sampled pose (a static body, model.posed_model).
        door = np.asarray(state.data.xpos[:, ix.door_root])
        np.testing.assert_allclose(door, np.asarray(state.data.mocap_pos[:, 0]), atol=1e-6)
        if t < 40:  # the approach: MJX tracks CPU MuJoCo on the same model
            np.testing.assert_allclose(mjx_values[-1], values[t + 1], rtol=0.02, atol=0.2)
    # The task is solvable in MJX: the replayed opener grasps and swings the door open.
    v = np.array(mjx_values)
    assert (v[:, 0] + v[:, 1] * v[:, 2]).max() > 100.0
    assert v[:, 1].max() == 1.0 and v[:, 2].max() > 90.0
    assert set(state.metrics) >= {"task_potential", "reach", "grasp", "pull", "door_angle"}
    assert state.info["count_cell"].dtype == jnp.int32


@mjx_tests
def test_render_frames_of_a_sequence(batched, require_offscreen_gl):
    """The video's path (experiments.evaluate.render_frames) hands the door's renderer env data
    stacked along time, as an evaluation records it; two envs' resets stand in for two steps."""
    from experiments.evaluate import render_frames

    env, _, reset, _ = batched
    require_offscreen_gl(env.mj_model)
    s = reset(jax.random.PRNGKey(1))
    data = jax.tree.map(lambda x: np.asarray(x[:2]), s.data)
    frames = render_frames("door", env, data)
    assert np.asarray(frames).shape[:1] == (2,) and np.asarray(frames).std() > 0
    assert not np.array_equal(frames[0], frames[1])  # two poses, two frames


def test_model_index_names():
    ix = ModelIndex.from_model(load_model())
    assert len(ix.arm_qpos) == 7 and len(ix.gripper_qpos) == 6 and ix.eef_site >= 0


def test_thesis_with_each_of_fasts_departures_adds_up_to_fast():
    """The `thesis+X` variants each change one of `fast`'s departures from `thesis` (the solver's
    iterations together with its fixed line-search scan), so that an evaluation under each tells
    which one a `fast`-trained policy needs; together they are `fast`, but for its GPU-only TF32
    products (a CPU computes in float32 either way)."""
    import dataclasses

    from envs.door.model import PHYSICS, VARIANTS, physics_config

    thesis, fast = PHYSICS["thesis"], PHYSICS["fast"]
    singles = [n for n in VARIANTS if n.startswith("thesis+") and n != "thesis+scan-ls"]
    changes = {}
    for name in singles:
        cfg = physics_config(name)
        changed = {
            f.name: getattr(cfg, f.name)
            for f in dataclasses.fields(cfg)
            if getattr(cfg, f.name) != getattr(thesis, f.name)
        }
        assert changed and all(getattr(fast, k) == v for k, v in changed.items()), name
        changes.update(changed)
    combined = dataclasses.replace(thesis, **changes, matmul_precision=fast.matmul_precision)
    assert combined == fast


def test_a_capped_config_flags_its_steps_at_the_cap(batched):
    """`fast` passes its solver the nearest 8 contacts and flags the steps at that cap
    (`contacts_at_cap`, logged as physics/contacts_at_cap); `thesis` has no cap and no such
    metric; a reset and a step carry the same metrics, so auto-resets keep one structure."""
    key, action = jax.random.PRNGKey(0), jax.ShapeDtypeStruct((7,), jnp.float32)
    thesis, fast = Door(physics="thesis"), batched[0]
    assert (fast.contact_cap, thesis.contact_cap) == (8, None)
    for env, flagged in ((fast, True), (thesis, False)):
        reset = jax.eval_shape(env.reset, key)
        step = jax.eval_shape(env.step, reset, action)
        assert set(reset.metrics) == set(step.metrics), env.config.physics
        assert ("contacts_at_cap" in step.metrics) == flagged, env.config.physics


def test_reference_physics_and_the_controller_ask_for_float32_products(batched, dot_precisions):
    """A GPU runs float32 products at JAX's default precision in TF32: `thesis` computes there
    what the CPU fidelity tests measure, through `Door.step` and through the physics step that
    `MjxStepDoor` calls alone; every config resets in float32; and the controller (its goal, and
    its inverses near a singularity) stays float32 under `fast` too (envs/door/osc.py)."""
    key = jax.random.PRNGKey(0)
    action = jax.ShapeDtypeStruct((7,), jnp.float32)
    thesis, fast = Door(physics="thesis"), batched[0]
    for env in (thesis, fast):
        reset = dot_precisions(env.reset, key)
        assert reset["HIGHEST"] > 0 and reset["DEFAULT"] == 0, env.config.physics
    ref = dot_precisions(thesis.step, jax.eval_shape(thesis.reset, key), action)
    assert ref["HIGHEST"] > 0 and ref["DEFAULT"] == 0
    quick = dot_precisions(fast.step, jax.eval_shape(fast.reset, key), action)
    assert quick["DEFAULT"] > 0  # `fast` keeps the default (a throughput choice)

    cpu = MjxStepDoor(physics="thesis")
    state = {k: jnp.asarray(getattr(cpu.d, k), jnp.float32) for k in cpu.STATE}
    alone = dot_precisions(cpu._mjx_step, state, action, jnp.asarray(cpu.posture, jnp.float32))
    assert alone["HIGHEST"] > 0 and alone["DEFAULT"] == 0

    m = fast.mjx_model
    s = jax.eval_shape(lambda: osc.arm_state(m, mjx.make_data(m), fast.ix))
    vec3, vec6, vec7 = (jax.ShapeDtypeStruct((n,), jnp.float32) for n in (3, 6, 7))
    rot = jax.ShapeDtypeStruct((3, 3), jnp.float32)
    law = dot_precisions(osc.torques, fast.osc, s, vec3, rot, vec7, vec7, vec7, static_argnums=0)
    goal = dot_precisions(osc.set_goal, fast.osc, vec6, vec3, rot, rot, static_argnums=0)
    for counts in (law, goal):
        assert counts["HIGHEST"] > 0 and counts["DEFAULT"] == 0
