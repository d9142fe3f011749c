"""The Door scene of robosuite (Jaco + JacoThreeFingerGripper + door + table) as one MjModel.

Composed with `mujoco.MjSpec` from robosuite's installed asset files, read by path (robosuite's
Python is never imported): `robots/jaco/robot.xml`, `grippers/jaco_three_finger_gripper.xml`,
`objects/door.xml` (or `door_lock.xml` with `latch=True`) and `arenas/table_arena.xml`. The
placement constants are those of robosuite's composed `Door` env (TableArena of size
(0.8, 0.3, 0.05) at (-0.2, -0.35, 0.8); Jaco base at (-0.56, 0, 0.912) on its RethinkMount).

Changes for MJX (each one is listed in docs/door.md):
- collision geometry is primitive only: each colliding mesh becomes the capsule of its bounding
  box in the body frame (`_fit_capsules`; MuJoCo's own mesh fitting misplaced the hand's); the
  finger links become chains of capsules fitted to their profile in the flexion plane instead
  (`_fit_finger_profiles`); meshes stay for rendering only (contype = conaffinity = 0, group 1);
  cylinders become capsules (the latch tip's disc one along its reach, `_disc_capsule`); the
  finger tip/pad boxes are dropped (the distal capsules cover their extent in the flexion plane,
  not their width along the joint axis, and take the tip's friction);
- contacts are restricted by contype/conaffinity bits to the pairs that matter: hand and fingers
  with handle and door panel, arm links 2-6 with the panel, and (latch only) the latch with the
  door frame. Nothing else collides (table, floor, base, shoulder, finger-finger);
- the door's sampled pose (robosuite's placement: x, y, yaw) is per-env state: it is kept in
  mjx.Data as the `mocap_pos/quat` of an empty mocap body `door_pose` (`set_door_pose`), and
  `posed_model` writes it into `body_pos/quat` of the door's root, a static body as in
  robosuite, inside the batched step; so the shared mjx.Model gets a batch axis on those two
  fields alone, and the door frame is exactly where it was placed (no joints, no weld). MJX
  does not carry mocap poses to child bodies, so the door cannot be the mocap body itself;
  robosuite's DoorObject(friction=0, damping=0.1) hinge;
- fluid density/viscosity 0, no sensors, file textures replaced by flat colours.

`export_model(folder)` writes the compiled scene as a self-contained folder (XML + the meshes
the visuals use); `load_model(physics, model_dir)` reads such a folder or composes from robosuite.
`python -m envs.door.model --export DIR` exports both latch variants.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import os
import shutil

import mujoco
import numpy as np

from envs.mjx_linesearch import check_mode as check_linesearch
from envs.solver_options import check_matmul_precision, named_config, set_options

ROBOT, GRIPPER, DOOR = "robot0_", "robot0_gripper0_", "door_"

# Jaco's init_qpos (robosuite/models/robots/manipulators/jaco_robot.py) and the gripper's.
ARM_INIT_QPOS = np.array([3.192, 3.680, -0.000, 1.170, 0.050, 3.760, 3.142])
GRIPPER_INIT_QPOS = np.array([0.5, 0.0, 0.5, 0.0, 0.5, 0.0])
ARM_JOINTS = tuple(f"{ROBOT}j2s7s300_joint_{i}" for i in range(1, 8))
FINGERS = ("thumb", "index", "pinky")
GRIPPER_JOINTS = tuple(f"{GRIPPER}joint_{f}{s}" for f in FINGERS for s in ("", "_distal"))
BASE_POS = (-0.56, 0.0, 0.912)
TABLE_OFFSET = (-0.2, -0.35, 0.8)
TABLE_FULL_SIZE = (0.8, 0.3, 0.05)
DOOR_Z = TABLE_OFFSET[2] + 0.3  # robosuite's placement: the door's bottom site at -0.3 on the table

# contype/conaffinity bits: geoms with contype HAND / ARM / LATCH touch geoms whose conaffinity
# has that bit; nothing has both, so robot-robot and door-door pairs never form.
HAND, ARM, LATCH = 2, 4, 8
VISUAL_GROUP, COLLISION_GROUP = 1, 3


@dataclasses.dataclass(frozen=True)
class DoorPhysics:
    """Timestep, physics steps per action and solver options; `None` keeps robosuite's."""

    timestep: float
    substeps: int
    iterations: int | None = None
    ls_iterations: int | None = None
    cone: str | None = None  # "pyramidal" or "elliptic" (robosuite's)
    max_contact_points: int | None = None  # MJX keeps the nearest this many contacts
    linesearch: str = "scan"  # MJX's line-search loop, "scan" or "while" (envs/mjx_linesearch.py)
    matmul_precision: str | None = None  # None (JAX's: TF32 on GPUs) or "highest" (solver_options)

    def __post_init__(self):
        check_linesearch(self.linesearch, "door physics")
        check_matmul_precision(self.matmul_precision, "door physics")


PHYSICS = {
    # "thesis": the thesis's 10 controller outputs per action at robosuite's 20 Hz control, with
    # robosuite's solver options (Newton, elliptic cones, 100 / 50 iterations, impratio 20);
    # MJX's line search stops when the batch has converged (envs/mjx_linesearch.py); float32
    # products on every backend (envs/solver_options.py), as for `robosuite`.
    "thesis": DoorPhysics(0.005, 10, linesearch="while", matmul_precision="highest"),
    # "fast": the same rate, tuned for MJX: pyramidal cones, 5 / 5 iterations (10 / 10 until
    # 2026-12-15: 1.21x on one H100), and the solver sees only the 8 deepest contacts of the 35
    # pairs (12 until 2026-12-15 evening: 1.087x on one H200; docs/door.md measures the task).
    "fast": DoorPhysics(0.005, 10, 5, 5, "pyramidal", 8),
    # "robosuite": robosuite's own 0.002 s x 25.
    "robosuite": DoorPhysics(0.002, 25, linesearch="while", matmul_precision="highest"),
}

MODEL_FILE = "door.xml"


def register_physics(name: str, cfg: DoorPhysics) -> None:
    """Add a named config (benchmarks sweep variants this way); names are never overwritten."""
    if name in PHYSICS and PHYSICS[name] != cfg:
        raise ValueError(f"physics {name!r} exists with other settings")
    PHYSICS[name] = cfg


# Named departures from a config, "<base>+<change>" (benchmarks/physics_sweep.py times them);
# every command takes one as a physics name: `physics_config` registers it on first use.
VARIANTS: dict[str, dict] = {
    "fast": {},
    "fast+elliptic": {"cone": "elliptic"},
    "fast+cap12": {"max_contact_points": 12},  # door `fast` before 2026-12-15 (evening)
    "fast+it10/10": {"iterations": 10, "ls_iterations": 10},  # door `fast` before 2026-12-15
    "fast+while-ls": {"linesearch": "while"},
    "fast+highest": {"matmul_precision": "highest"},  # float32 products on a GPU (not TF32)
    "thesis": {},
    "thesis+scan-ls": {"linesearch": "scan"},
    # One of `fast`'s departures each, to tell which one a policy trained under `fast` needs
    # (`experiments.evaluate RUN --physics VARIANT`; docs/door.md, "A trained policy under both").
    "thesis+pyramidal": {"cone": "pyramidal"},
    "thesis+it5": {"iterations": 5, "ls_iterations": 5, "linesearch": "scan"},
    "thesis+cap8": {"max_contact_points": 8},
}


def physics_config(physics: str) -> DoorPhysics:
    """The named physics config, or a VARIANTS one; `ValueError` naming the valid ones."""
    return named_config(
        physics, PHYSICS, VARIANTS, lambda base, _, changes: dataclasses.replace(base, **changes)
    )


def robosuite_assets() -> str:
    """robosuite's `models/assets` folder, found without importing robosuite."""
    spec = importlib.util.find_spec("robosuite")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "robosuite is not installed: pass model_dir= (a folder written by "
            "`python -m envs.door.model --export DIR`)"
        )
    return os.path.join(spec.submodule_search_locations[0], "models", "assets")


def _absolute_meshes(spec: mujoco.MjSpec, xml_path: str) -> None:
    base = os.path.join(os.path.dirname(xml_path), spec.meshdir or "")
    for mesh in spec.meshes:
        mesh.file = os.path.normpath(os.path.join(base, mesh.file))
    spec.meshdir = ""


def _drop_file_textures(spec: mujoco.MjSpec) -> None:
    for mat in spec.materials:
        mat.textures = [""] * len(mat.textures)
    for tex in list(spec.textures):
        if tex.file:
            spec.delete(tex)


def _visual(geom) -> None:
    geom.contype, geom.conaffinity, geom.group = 0, 0, VISUAL_GROUP


def _collider(geom, contype: int, conaffinity: int) -> None:
    geom.contype, geom.conaffinity, geom.group = contype, conaffinity, COLLISION_GROUP
    geom.rgba = [0.5, 0.5, 0.5, 0.3]


def _load(path: str) -> mujoco.MjSpec:
    with open(path) as f:
        text = f.read()
    if "<compiler" not in text:  # robosuite merges every part under angle="radian"
        head, tail = text.split("<mujoco", 1)
        name, rest = tail.split(">", 1)
        text = f'{head}<mujoco{name}>\n<compiler angle="radian"/>{rest}'
    spec = mujoco.MjSpec.from_string(text)
    _absolute_meshes(spec, path)
    _drop_file_textures(spec)
    return spec


def _arm(assets: str) -> mujoco.MjSpec:
    spec = _load(os.path.join(assets, "robots", "jaco", "robot.xml"))
    for i, name in enumerate(ARM_JOINTS):
        spec.joint(name.removeprefix(ROBOT)).armature = 5.0 / (i + 1)  # robosuite's RobotModel
    for geom in list(spec.geoms):
        if geom.type != mujoco.mjtGeom.mjGEOM_MESH or (geom.conaffinity == 0 and geom.contype == 0):
            continue
        if geom.name in ("base_collision", "s_collision"):  # cannot reach the door
            spec.delete(geom)
        else:  # links 2-6: the capsule fitted to the link mesh (see _fit_capsules)
            _collider(geom, ARM, 0)
    return spec


def _gripper(assets: str) -> mujoco.MjSpec:
    spec = _load(os.path.join(assets, "grippers", "jaco_three_finger_gripper.xml"))
    for sensor in list(spec.sensors):
        spec.delete(sensor)
    tip = {f: spec.geom(f"{f}_tip_collision") for f in FINGERS}
    tip_friction = {f: list(g.friction) for f, g in tip.items()}
    for geom in list(spec.geoms):
        if geom.contype == 0 and geom.conaffinity == 0:
            continue
        if geom.type == mujoco.mjtGeom.mjGEOM_BOX:  # tip and pad boxes
            spec.delete(geom)
            continue
        _collider(geom, HAND, 0)
        for f in FINGERS:
            if geom.name == f"{f}_distal_collision":
                geom.friction = tip_friction[f]
    return spec


def _door(assets: str, latch: bool) -> mujoco.MjSpec:
    spec = _load(os.path.join(assets, "objects", "door_lock.xml" if latch else "door.xml"))
    hinge = spec.joint("hinge")
    hinge.damping = [0.1, 0.0, 0.0]  # robosuite's DoorObject(friction=0, damping=0.1)
    hinge.frictionloss = 0.0
    for site in list(spec.sites):
        if site.name != "handle":
            spec.delete(site)
    affinity = {"panel": HAND | ARM, "handle": HAND, "handle_base": HAND}
    if latch:
        affinity.update({"l_frame": LATCH, "r_frame": LATCH})
    for geom in list(spec.geoms):
        body = geom.parent
        is_latch = geom.name in ("latch", "latch_tip")
        _visual(geom)
        if geom.name not in affinity and not is_latch:
            continue
        col = body.add_geom(
            name=f"{geom.name}_collision",
            type=geom.type,
            size=geom.size,
            pos=geom.pos,
            quat=geom.quat,
            fromto=geom.fromto,
            friction=geom.friction,
        )
        if geom.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
            col.type = mujoco.mjtGeom.mjGEOM_CAPSULE
            if geom.name == "handle_base":  # its end cap reaches to the cylinder's end
                col.fromto = [0, 0.0625 if latch else 0.0, 0, 0, -0.125 + geom.size[0], 0]
            elif geom.name == "latch_tip":
                col.size, col.fromto = [geom.size[1], 0, 0], _disc_capsule(geom)
                col.pos, col.quat = [0, 0, 0], [1, 0, 0, 0]
            else:
                col.size = [geom.size[0], max(geom.size[1] - geom.size[0], 1e-3), 0]
        if is_latch:
            _collider(col, LATCH, 0)
        else:
            _collider(col, 0, affinity[geom.name])
    return spec


def _disc_capsule(geom) -> list[float]:
    """The latch tip is a flat disc (radius r, half-thickness h) whose axis is parallel to the
    handle's joint axis, 62.5 mm off it: as a capsule of radius h whose segment spans the disc's
    diameter less 2h in the direction the tip reaches out from the joint, it keeps the disc's
    thickness and reach (at rest 7.7 mm from the frame post, the disc 7.5 mm). Across the
    reach, in the plane the latch turns in, it is 2h wide instead of 2r, so with the door ajar
    it clears the post about 10 degrees of turn before the disc would; the latch box, which
    clears about 3 degrees before the disc, then decides. (A capsule of radius r, as the other
    cylinders get, reaches r - h further along the axis, towards the post, and overlaps it at
    rest.)"""
    r, h = geom.size[0], geom.size[1]
    axis = np.zeros(3)
    mujoco.mju_rotVecQuat(axis, np.array([0.0, 0.0, 1.0]), np.asarray(geom.quat, float))
    pos = np.asarray(geom.pos, float)
    reach = pos - (pos @ axis) * axis
    reach *= (r - h) / np.linalg.norm(reach)
    return [*(pos - reach), *(pos + reach)]


def _arena(assets: str) -> mujoco.MjSpec:
    spec = _load(os.path.join(assets, "arenas", "table_arena.xml"))
    half = np.array(TABLE_FULL_SIZE) / 2
    table = spec.body("table")
    table.pos = np.array(TABLE_OFFSET) - [0, 0, half[2]]
    legs = 0
    for geom in list(table.geoms):
        if geom.name.startswith("table_leg"):  # robosuite's TableArena leg placement
            sx, sy = (1, -1, -1, 1)[legs], (1, 1, -1, -1)[legs]
            x = sx * (half[0] - 0.1) if half[0] > 0.1 else 0.0
            y = sy * (half[1] - 0.1) if half[1] > 0.1 + 0.05 else 0.0
            leg_half = (TABLE_OFFSET[2] - half[2]) / 2 - half[2] / 2
            geom.size = [0.025, TABLE_OFFSET[2] / 2 - half[2] / 2 - 0.0125 + 0.0125, 0]
            geom.size = [0.025, leg_half + half[2] / 2, 0]
            geom.pos = [x, y, -geom.size[1]]
            legs += 1
        else:
            geom.size = half
        _visual(geom)
    spec.geom("floor").contype = spec.geom("floor").conaffinity = 0
    spec.add_texture(
        name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
        rgb1=[0.35, 0.37, 0.4], rgb2=[0.45, 0.47, 0.5],
    )  # fmt: skip
    spec.material("floorplane").textures = ["", "grid"] + [""] * 8
    return spec


def compose(
    latch: bool = False, assets: str | None = None, mesh_fingers: bool = False
) -> mujoco.MjSpec:
    """The Door scene from robosuite's asset files (see the module docstring). `mesh_fingers`
    keeps the six finger links' collision meshes instead of their fitted capsules: robosuite's
    own finger shapes, for CPU MuJoCo comparisons only (docs/door.md, "Task")."""
    assets = assets or robosuite_assets()
    spec = _arena(assets)
    spec.modelname = "door_jaco"
    opt = spec.option
    opt.impratio, opt.cone = 20.0, mujoco.mjtCone.mjCONE_ELLIPTIC  # robosuite's options
    opt.density = opt.viscosity = 0.0

    arm, gripper = _arm(assets), _gripper(assets)
    hand = arm.body("right_hand").add_frame()
    arm.attach(gripper, prefix="gripper0_", frame=hand)
    base = spec.worldbody.add_frame(pos=BASE_POS)
    spec.attach(arm, prefix=ROBOT, frame=base)

    spec.worldbody.add_body(name=f"{DOOR}pose", mocap=True, pos=[0, 0, DOOR_Z])
    root = spec.worldbody.add_body(name=f"{DOOR}root", pos=[0, 0, DOOR_Z])  # static: posed_model
    spec.attach(_door(assets, latch), prefix=DOOR, frame=root.add_frame())
    meshes = spec.compile()  # the meshes' vertices, which both fits read
    _fit_capsules(spec, meshes)
    if not mesh_fingers:
        _fit_finger_profiles(spec, meshes)
    spec.add_text(name=GEOMETRY_TEXT, data=GEOMETRY)
    return spec


def is_finger_link_mesh(name: str) -> bool:
    """The finger links' collision meshes (proximal and distal, of thumb, index and pinky)."""
    return "gripper0_" in name and ("_proximal_" in name or "_distal_" in name)


_AXIS_QUAT = {  # rotates the capsule's z axis onto body axis x, y or z
    0: [np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0],
    1: [np.sqrt(0.5), -np.sqrt(0.5), 0.0, 0.0],
    2: [1.0, 0.0, 0.0, 0.0],
}


def _mesh_in_body_frame(model: mujoco.MjModel, geom_name: str) -> np.ndarray:
    """The vertices [V, 3] of a mesh geom, in the frame of the body that holds it."""
    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom_name)
    mid = model.geom_dataid[gid]
    start = model.mesh_vertadr[mid]
    verts = model.mesh_vert[start : start + model.mesh_vertnum[mid]]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[gid])
    return verts @ rot.reshape(3, 3).T + model.geom_pos[gid]


def _fit_capsules(spec: mujoco.MjSpec, model: mujoco.MjModel) -> None:
    """Every colliding mesh but the finger links' becomes the capsule of its axis-aligned
    bounding box in the body frame (axis = the box's longest side, radius = the larger other
    half-side), written as explicit size/pos/quat so that no collision needs a mesh. `model` is
    `spec` compiled, for the meshes' vertices."""
    for geom in list(spec.geoms):
        if geom.type != mujoco.mjtGeom.mjGEOM_MESH or geom.contype == geom.conaffinity == 0:
            continue
        if is_finger_link_mesh(geom.name):  # _fit_finger_profiles, or kept as meshes
            continue
        body = _mesh_in_body_frame(model, geom.name)
        lo, hi = body.min(0), body.max(0)
        half, centre = (hi - lo) / 2, (hi + lo) / 2
        axis = int(np.argmax(half))
        radius = float(np.max(np.delete(half, axis)))
        body_spec = geom.parent
        fitted = dict(
            name=geom.name, type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[radius, max(half[axis] - radius, 1e-3), 0.0], pos=centre,
            quat=_AXIS_QUAT[axis], friction=geom.friction, solref=geom.solref,
            contype=geom.contype, conaffinity=geom.conaffinity, group=geom.group, rgba=geom.rgba,
        )  # fmt: skip
        spec.delete(geom)
        body_spec.add_geom(**fitted)


# The collision geometry this code composes, written into every export and checked on load, so
# that a model folder exported before a geometry change fails loudly instead of running the old
# shapes. Change it with the geometry.
GEOMETRY_TEXT, GEOMETRY = "seqsoac_collision_geometry", "finger-capsule-chains-1+latch-disc"
FINGER_SEGMENTS = {"proximal": 1, "distal": 2}  # capsules per finger link (_fit_finger_profiles)


def _fit_finger_profiles(
    spec: mujoco.MjSpec, model: mujoco.MjModel, segments: dict[str, int] = FINGER_SEGMENTS
) -> None:
    """Each finger link's collision mesh becomes a chain of capsules fitted to its profile in
    the flexion plane, the plane its joint turns it in (body y-z; the joint axis is body x).

    The link is cut into `segments[kind]` equal slices along its length (body z); each slice's
    capsule runs along z through the middle of the slice's y extent, with half that extent as
    radius, and the chain's end caps end at the mesh's ends. What stops a closing finger on the
    handle bar is the link's thickness in this plane: a capsule of the link's bounding box is
    as fat as the link is wide (x) and as its thickest slice (y), and the distal link tapers
    from 20 mm to 9 mm towards the tip. The links' width along the joint axis is dropped: it
    lies along the bar in a grasp. The chain's tip capsule keeps the link geom's name, so its
    far end cap gives the fingertip of the grasp gate (observation.GraspGeometry). docs/door.md,
    "Task", gives what each fit closes to on the bar. `model` is `spec` compiled before either
    fit, for the meshes' vertices and the finger joints."""
    for geom in list(spec.geoms):
        if geom.type != mujoco.mjtGeom.mjGEOM_MESH or not is_finger_link_mesh(geom.name):
            continue
        if geom.contype == geom.conaffinity == 0:  # a visual
            continue
        gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, geom.name)
        body = model.geom_bodyid[gid]
        axis = model.jnt_axis[model.body_jntadr[body]]
        if model.body_jntnum[body] != 1 or abs(abs(axis[0]) - 1.0) > 1e-6:
            raise ValueError(f"{geom.name}: expected one finger joint about body x, got {axis}")
        points = _mesh_in_body_frame(model, geom.name)
        n = segments["distal" if "_distal_" in geom.name else "proximal"]
        cuts = np.linspace(points[:, 2].min(), points[:, 2].max(), n + 1)
        parent, name = geom.parent, geom.name
        common = dict(
            type=mujoco.mjtGeom.mjGEOM_CAPSULE, quat=[1.0, 0.0, 0.0, 0.0], friction=geom.friction,
            solref=geom.solref, contype=geom.contype, conaffinity=geom.conaffinity,
            group=geom.group, rgba=geom.rgba,
        )  # fmt: skip
        spec.delete(geom)
        for i in range(n):
            inside = (points[:, 2] >= cuts[i]) & (points[:, 2] <= cuts[i + 1])
            lo, hi = points[inside, 1].min(), points[inside, 1].max()
            radius = (hi - lo) / 2
            start_z = max(cuts[i], cuts[0] + radius)  # the chain's caps end at the mesh's ends
            end_z = min(cuts[i + 1], cuts[-1] - radius)
            parent.add_geom(
                name=name if i == n - 1 else f"{name}_{i}",
                size=[radius, max((end_z - start_z) / 2, 1e-3), 0.0],
                pos=[0.0, (hi + lo) / 2, (start_z + end_z) / 2],
                **common,
            )


def compile_with(spec: mujoco.MjSpec, cfg: DoorPhysics) -> mujoco.MjModel:
    """Compile `spec` under a physics config: MJX's `max_contact_points` numeric (read by its
    collision driver) if the config caps contacts, then the solver options."""
    if cfg.max_contact_points is not None:
        spec.add_numeric(name="max_contact_points", data=[float(cfg.max_contact_points)])
    model = spec.compile()
    return set_options(model, cfg.timestep, cfg.iterations, cfg.ls_iterations, cfg.cone)


def load_model(
    physics: str = "fast",
    model_dir: str | None = None,
    latch: bool = False,
    mesh_fingers: bool = False,
):
    """The compiled scene: from an exported folder if `model_dir`, else composed from robosuite
    (`mesh_fingers`: see `compose`)."""
    cfg = physics_config(physics)
    if model_dir is not None:
        if mesh_fingers:
            raise ValueError("mesh_fingers composes from robosuite's assets: pass model_dir=None")
        path = os.path.join(model_dir, _file_name(latch))
        if not os.path.exists(path):
            raise FileNotFoundError(f"{path} not found; export it with python -m envs.door.model")
        spec = mujoco.MjSpec.from_file(path)
        found = next((t.data for t in spec.texts if t.name == GEOMETRY_TEXT), "none")
        if found != GEOMETRY:
            raise ValueError(
                f"{path} holds collision geometry {found!r}, this code composes {GEOMETRY!r}: "
                f"re-export it with python -m envs.door.model --export {model_dir}"
            )
    else:
        spec = compose(latch, mesh_fingers=mesh_fingers)
    return compile_with(spec, cfg)


def _file_name(latch: bool) -> str:
    return "door_latch.xml" if latch else MODEL_FILE


def export_model(folder: str, latch: bool | None = None) -> list[str]:
    """Write self-contained scene XML(s) and the meshes they render into `folder`."""
    os.makedirs(os.path.join(folder, "meshes"), exist_ok=True)
    written = []
    for lt in (False, True) if latch is None else (latch,):
        spec = compose(lt)
        for mesh in spec.meshes:
            name = f"{mesh.name}.stl"
            target = os.path.abspath(os.path.join(folder, "meshes", name))
            shutil.copyfile(mesh.file, target)
            mesh.file = target
        xml = spec.to_xml().replace(os.path.abspath(os.path.join(folder, "meshes")) + os.sep, "")
        xml = xml.replace("<compiler", '<compiler meshdir="meshes"', 1)
        path = os.path.join(folder, _file_name(lt))
        with open(path, "w") as f:
            f.write(xml)
        mujoco.MjModel.from_xml_path(path)  # loads on its own
        written.append(path)
    return written


@dataclasses.dataclass(frozen=True)
class ModelIndex:
    """Ids and addresses the env, the controller and the task read from the compiled model."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    gripper_qpos: np.ndarray
    gripper_dof: np.ndarray
    arm_actuators: np.ndarray
    gripper_actuators: np.ndarray
    hinge_qpos: int
    door_root: int  # a static body: its pose is model.body_pos/quat (`posed_model`)
    eef_site: int
    handle_site: int
    door_body: int
    latch_body: int
    palm_body: int
    hand_body: int
    proximal_bodies: np.ndarray
    distal_bodies: np.ndarray

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> ModelIndex:
        def jid(n):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)

        def bid(n):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n)

        def aid(n):
            return mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n)

        arm = [jid(n) for n in ARM_JOINTS]
        grip = [jid(n) for n in GRIPPER_JOINTS]
        return cls(
            arm_qpos=m.jnt_qposadr[arm].copy(),
            arm_dof=m.jnt_dofadr[arm].copy(),
            gripper_qpos=m.jnt_qposadr[grip].copy(),
            gripper_dof=m.jnt_dofadr[grip].copy(),
            arm_actuators=np.array([aid(f"{ROBOT}torq_j{i}") for i in range(1, 8)]),
            gripper_actuators=np.array([aid(f"{GRIPPER}{f}") for f in FINGERS]),
            hinge_qpos=int(m.jnt_qposadr[jid(f"{DOOR}hinge")]),
            door_root=bid(f"{DOOR}root"),
            eef_site=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{GRIPPER}grip_site"),
            handle_site=mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, f"{DOOR}handle"),
            door_body=bid(f"{DOOR}door"),
            latch_body=bid(f"{DOOR}latch"),
            palm_body=bid(f"{GRIPPER}palm"),
            hand_body=bid(f"{ROBOT}right_hand"),
            proximal_bodies=np.array([bid(f"{GRIPPER}{f}_proximal") for f in FINGERS]),
            distal_bodies=np.array([bid(f"{GRIPPER}{f}_distal") for f in FINGERS]),
        )


def set_door_pose(d, pos, quat):
    """`d` (mjx.Data, or a batch of them) with the door's pose marker at pos [3], quat [4] (wxyz,
    a yaw about z; pos[2] must be DOOR_Z). Kinematics are not recomputed: run them on
    `posed_model(m, ix, d)`."""
    import jax.numpy as jnp

    pos, quat = jnp.asarray(pos), jnp.asarray(quat)
    return d.replace(
        mocap_pos=d.mocap_pos.at[..., 0, :].set(pos.astype(d.mocap_pos.dtype)),
        mocap_quat=d.mocap_quat.at[..., 0, :].set(quat.astype(d.mocap_quat.dtype)),
    )


def posed_model(m, ix: ModelIndex, d):
    """The mjx.Model with the door's root at the pose `d` carries (`set_door_pose`), as
    robosuite writes its sampled placement into the model. Called on one env's `d` inside the
    batched step, it batches `body_pos` and `body_quat` only; every other field stays shared."""
    root = ix.door_root
    return m.replace(
        body_pos=m.body_pos.at[root].set(d.mocap_pos[0].astype(m.body_pos.dtype)),
        body_quat=m.body_quat.at[root].set(d.mocap_quat[0].astype(m.body_quat.dtype)),
    )


def set_door_pose_mujoco(m: mujoco.MjModel, d: mujoco.MjData, ix: ModelIndex, pos, quat):
    """CPU MuJoCo: the door's root at pos, quat in `m` (robosuite's reset; `m` belongs to this
    one env) and the pose marker in `d` at the same pose."""
    pos, quat = np.asarray(pos, np.float64), np.asarray(quat, np.float64)
    if abs(pos[2] - DOOR_Z) > 1e-6 or np.abs(quat[1:3]).max() > 1e-6:
        raise ValueError(f"the door pose must be at z = {DOOR_Z} with a yaw only: {pos}, {quat}")
    d.mocap_pos[0], d.mocap_quat[0] = pos, quat
    m.body_pos[ix.door_root], m.body_quat[ix.door_root] = pos, quat


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description="Export the Door scene (both latch variants).")
    p.add_argument("--export", required=True, metavar="DIR")
    args = p.parse_args(argv)
    for path in export_model(args.export):
        print(path)


if __name__ == "__main__":
    main()
