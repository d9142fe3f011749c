"""The bring_ball MuJoCo model: dm_control's manipulator XML, physics configs, export and indices.

The XML is read from the installed dm_control package (never copied into this repo) and reduced
as `dm_control.suite.manipulator.make_model(use_peg=False, insert=False)` does: the peg, its
target, the slot and the cup are removed. One change of ours: the `target_ball` body becomes a
mocap body, so each env's target lives in `mjx.Data.mocap_pos/quat` (dm_control moves it through
`model.body_pos`, which in MJX would be one target for the whole batch). The target's geom has
contype = conaffinity = 0, so this changes no dynamics.

On a machine without dm_control, `export_model(folder)` (or `python -m envs.bring_ball.model
--export DIR`) writes the XML and its included assets, and `load_model(..., model_dir=DIR)`
reads them from there; a given folder is always preferred over the dm_control package.

Two physics configs (`PHYSICS`), picked by name:
- `fidelity`: dm_control's own options (Newton, elliptic cones, 100 iterations, 50
  line-search iterations, timestep 0.001 s, i.e. 10 substeps per 0.01 s control step) but for
  the line search's tolerance (below), every
  contact pair of the XML. MJX passes the solver only the 10 nearest of the 173 candidate
  contacts (`max_contact_points`, see `fast`): the same physics while no more than 10 touch at
  once (scripted grasps reach 8, random actions 7 in 16 reset states, and 10 slots give the
  same grasps as 12 and 24; the MJX-vs-CPU-MuJoCo test checks it). 24 until 2026-12-21, 12
  until 2026-12-24: 12 ran 1.34x 24's env steps/s at 16384 envs on one NVIDIA H200, and 10
  1.36x 12's on one NVIDIA H100 80GB (120,385 against 88,547, with `--device-loops`), side by
  side.
  MJX's line search stops when the batch has converged instead of running all 50 iterations
  (`linesearch="while"`, envs/mjx_linesearch.py: the same values, about 2x on the CPU), and
  at a slope float32 can resolve (`ls_tolerance` 100 instead of 0.01, FLOAT32_LS_TOLERANCE):
  CPU MuJoCo's trajectories are bit for bit those of dm_control's 0.01, MJX's move by 5e-6 rad
  at most in 100 steps (its float32 drift from CPU MuJoCo: 1.4e-4), and the step ran 1.6x in
  one CPU sample (since 2026-12-21; docs/bring_ball.md).
- `fast`: tuned for MJX throughput: timestep 0.0025 s (4 substeps), 5 solver / 5 line-search
  iterations, and contacts pruned by contype/conaffinity to the ones the task needs: ball vs
  every arm geom and vs floor/walls; the links that can reach the floor or walls (lower arm,
  hand, fingers) vs floor/walls; thumbtip vs fingertip (a gripper closing on nothing stops
  there). Dropped: the background plane (nothing reaches it), the arm's self-collisions
  (only a folded-over arm meets itself), and every arm link but the finger- and thumbtips vs
  the walls: `arm_reach` bounds how far each link can get from the root joint, and only the tips
  reach the walls' 0.566 m (exact; the lower arm to the palms and fingers fall 13-102 mm short).
  41 pairs instead of 133. Not 0.005 s × 2: MuJoCo
  raises a solref time constant below 2·timestep to 2·timestep, so the XML's 0.005 s contacts,
  joint limits and finger coupling would turn twice as soft (the open gripper then overshoots
  its joint limit by 0.26 rad instead of 0.07). 5/5 iterations instead of 10/10: the same
  trajectories to three digits against `fidelity`, the same scripted grasp rate, 1.29x the
  env steps/s on the CPU; 4/8 made CPU MuJoCo's scripted grasps fail more often
  (docs/bring_ball.md). Pyramidal friction cones (MuJoCo's default; dm_control picks
  elliptic), and MJX's `max_contact_points` cap of 8: every pair is still tested, but only the
  8 nearest of the 49 candidate contacts enter the solver (nefc 40 instead of 251). Exact as
  long as no more than 8 contacts are within margin at once; scripted grasps and random
  flailing reach 8 (`python -m benchmarks.physics_sweep --variants fast+uncapped --steps 0
  --grasp N` counts them without a cap), and the scripted grasp rate is that of a cap of 16 (16
  until 2026-12-17: 1.41x the env steps/s at 16384 envs on one H200 for 8). On the CPU the cones
  and the cap of 16 cut the physics step's time 6× (benchmarks/physics_sweep.py measures it per
  variant). The measured deviation from `fidelity` is in docs/bring_ball.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.util
import pathlib
import xml.etree.ElementTree as ET

import mujoco
import numpy as np

from envs.mjx_linesearch import check_mode as check_linesearch
from envs.solver_options import CONES, check_matmul_precision, named_config, set_options

CONTROL_TIMESTEP = 0.01  # seconds, dm_control's _CONTROL_TIMESTEP
XML_NAME = "manipulator_bring_ball.xml"
_UNUSED_PROPS = ("peg", "target_peg", "slot", "cup")  # make_model(use_peg=False, insert=False)
_INCLUDES = ("common/visual.xml", "common/skybox.xml", "common/materials.xml")

ARM_JOINTS = ("arm_root", "arm_shoulder", "arm_elbow", "arm_wrist")
GRIPPER_JOINTS = ("finger", "fingertip", "thumb", "thumbtip")  # dm_control's _ARM_JOINTS order
BALL_JOINTS = ("ball_x", "ball_z", "ball_y")
_ARM_MOTORS = ("root", "shoulder", "elbow", "wrist")
TOUCH_SENSORS = ("palm_touch", "finger_touch", "thumb_touch", "fingertip_touch", "thumbtip_touch")

# Contact pruning of the `fast` config: geoms collide iff (ct1 & ca2) | (ct2 & ca1).
_FLOOR, _BALL, _REACH, _HIGH, _THUMBTIP, _WALL = 1, 2, 4, 8, 16, 32
_FLOOR_GEOMS, _WALL_GEOMS = ("floor",), ("wall1", "wall2")
# Links that can reach the floor (the root is at z = 0.4; upper + middle arm with radius reach
# 0.347 m, so they cannot); which of them can also reach a wall (0.566 m from the root) is
# `arm_reach`'s bound: only the finger- and thumbtips.
_REACHING_GEOMS = (
    "lower_arm", "hand", "palm1", "palm2", "thumb1", "thumb2", "finger1", "finger2",
    "fingertip1", "fingertip2",
)  # fmt: skip
_THUMBTIPS = ("thumbtip1", "thumbtip2")  # also touch the fingertips (closing on nothing)
_FINGERTIPS = ("fingertip1", "fingertip2")
_HIGH_GEOMS = ("upper_arm", "middle_arm")  # can only meet a ball in the air
_ARM_ROOT_BODY = "upper_arm"


@dataclasses.dataclass(frozen=True)
class PhysicsConfig:
    """Simulation options; `None` keeps the XML's value (dm_control's)."""

    name: str
    timestep: float | None = None
    iterations: int | None = None
    ls_iterations: int | None = None
    ls_tolerance: float | None = None  # MuJoCo's: the line search stops at tolerance x this
    prune_contacts: bool = False
    cone: str | None = None  # "pyramidal" or "elliptic"
    max_contact_points: int | None = None  # MJX keeps the nearest this many contacts
    linesearch: str = "scan"  # MJX's line-search loop, "scan" or "while" (envs/mjx_linesearch.py)
    matmul_precision: str | None = None  # None (JAX's: TF32 on GPUs) or "highest" (solver_options)
    # With prune_contacts: arm links vs a wall only if `arm_reach` says they can meet it.
    prune_by_reach: bool = True

    def __post_init__(self):
        if self.cone is not None and self.cone not in CONES:
            raise ValueError(f"physics {self.name!r}: cone must be pyramidal or elliptic")
        check_linesearch(self.linesearch, f"physics {self.name!r}")
        check_matmul_precision(self.matmul_precision, f"physics {self.name!r}")
        if self.max_contact_points is not None and self.max_contact_points < 1:
            raise ValueError(f"physics {self.name!r}: max_contact_points must be >= 1")


# The line search's tolerance for float32: MuJoCo stops a search at |slope| < tolerance x
# ls_tolerance x the search's scale, 1e-8 x 0.01 = 1e-10 with dm_control's options, which float64
# meets; float32 MJX often cannot, and bisects to its resolution instead (24-30 steps, against
# about 5, which under vmap every env of the batch pays). 100 asks for 1e-6, some 8 float32
# epsilons (docs/bring_ball.md, "Physics configs").
FLOAT32_LS_TOLERANCE = 100.0

PHYSICS: dict[str, PhysicsConfig] = {
    "fidelity": PhysicsConfig(
        "fidelity",
        max_contact_points=10,
        linesearch="while",
        matmul_precision="highest",
        ls_tolerance=FLOAT32_LS_TOLERANCE,
    ),
    "fast": PhysicsConfig(
        "fast",
        timestep=0.0025,
        iterations=5,
        ls_iterations=5,
        prune_contacts=True,
        cone="pyramidal",
        max_contact_points=8,
    ),
}


def register_physics(cfg: PhysicsConfig) -> None:
    """Add a named config (benchmarks sweep variants this way); names are never overwritten."""
    if cfg.name in PHYSICS and PHYSICS[cfg.name] != cfg:
        raise ValueError(f"physics {cfg.name!r} exists with other settings")
    PHYSICS[cfg.name] = cfg


# Named departures from a config, "<base>+<change>" (benchmarks/physics_sweep.py times them,
# docs/bring_ball.md evaluates trained policies under them); every command takes one as a
# physics name: `physics_config` registers it on first use.
VARIANTS: dict[str, dict] = {
    "fast": {},
    "fast+elliptic+uncapped": {"cone": "elliptic", "max_contact_points": None},  # `fast` before
    "fast+elliptic": {"cone": "elliptic"},
    "fast+uncapped": {"max_contact_points": None},
    "fast+cap8": {"max_contact_points": 8},  # `fast` since 2026-12-17 (the name stays for old rows)
    "fast+cap12": {"max_contact_points": 12},
    "fast+cap16": {"max_contact_points": 16},  # `fast` before 2026-12-17
    "fast+it10/10": {"iterations": 10, "ls_iterations": 10},  # `fast` before 2026-12-15
    "fast+dt5": {"timestep": 0.005},
    # 5 substeps of 2 ms instead of 4 of 2.5: SAC's policy trained under `fast` held under
    # `fidelity` with 2.5 ms and not with 1 ms (docs/bring_ball.md); what a shorter step costs.
    "fast+dt2": {"timestep": 0.002},
    "fast+while-ls": {"linesearch": "while"},
    "fast+highest": {"matmul_precision": "highest"},  # float32 products on a GPU (not TF32)
    "fast+arm-walls": {"prune_by_reach": False},  # `fast` before 2026-12-15 (afternoon)
    "fidelity": {},
    "fidelity+cap24": {"max_contact_points": 24},  # `fidelity` before 2026-12-21 (evening)
    "fidelity+cap12": {"max_contact_points": 12},  # `fidelity` from then to 2026-12-24
    # `fidelity` since 2026-12-24 (the name stays for its rows): the same physics while no more
    # than 10 touch at once, two above the 8 that scripted grasps reach (random actions: 7).
    "fidelity+cap10": {"max_contact_points": 10},
    # `fast`'s cap: exact while no more than 8 touch, which scripted grasps reach (no headroom).
    "fidelity+cap8": {"max_contact_points": 8},
    "fidelity+scan-ls": {"linesearch": "scan"},  # `fidelity` before 2026-12-15 (afternoon)
    "fidelity+tf32": {"matmul_precision": None},  # `fidelity` before 2026-12-16 (evening)
    "fidelity+dm-lstol": {"ls_tolerance": 0.01},  # `fidelity` before 2026-12-21 (night)
    # One of `fast`'s departures each, to tell which one a policy trained under `fast` needs
    # (`experiments.evaluate RUN --physics VARIANT`; docs/bring_ball.md).
    "fidelity+pyramidal": {"cone": "pyramidal"},
    "fidelity+dt2.5": {"timestep": 0.0025},
    "fidelity+dt2": {"timestep": 0.002},
    "fidelity+it5": {"iterations": 5, "ls_iterations": 5},
    "fidelity+pruned": {"prune_contacts": True},
}


def physics_config(name: str) -> PhysicsConfig:
    """The named physics config, or a VARIANTS one; `ValueError` naming the valid ones."""
    return named_config(
        name,
        PHYSICS,
        VARIANTS,
        lambda base, n, changes: dataclasses.replace(base, name=n, **changes),
    )


def _dm_control_suite_dir() -> pathlib.Path:
    spec = importlib.util.find_spec("dm_control")
    if spec is None or not spec.submodule_search_locations:
        raise FileNotFoundError(
            "dm_control is not installed: pass model_dir, a folder written by "
            "`python -m envs.bring_ball.model --export DIR` on a machine that has it"
        )
    return pathlib.Path(next(iter(spec.submodule_search_locations))) / "suite"


def bring_ball_xml() -> tuple[str, dict[str, bytes]]:
    """(XML string, assets) of the bring_ball model, read from the installed dm_control."""
    suite = _dm_control_suite_dir()
    root = ET.fromstring((suite / "manipulator.xml").read_text())
    for parent in root.iter():
        for child in list(parent):
            if child.tag == "body" and child.get("name") in _UNUSED_PROPS:
                parent.remove(child)
    for body in root.iter("body"):
        if body.get("name") == "target_ball":
            body.set("mocap", "true")
    assets = {f"./{name}": (suite / name).read_bytes() for name in _INCLUDES}
    return ET.tostring(root, encoding="unicode"), assets


def export_model(folder: str | pathlib.Path) -> pathlib.Path:
    """Write the bring_ball XML and its assets into `folder`; returns the XML's path."""
    folder = pathlib.Path(folder)
    xml, assets = bring_ball_xml()
    for name, content in assets.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(content)
    (folder / XML_NAME).write_text(xml)
    return folder / XML_NAME


def arm_reach(m: mujoco.MjModel, geom: int) -> float:
    """An upper bound on the distance from the arm's root joint to any point of an arm geom, in
    every configuration: the triangle inequality over the body offsets of its chain, plus the
    geom's farthest end and its radius and margin. A plane farther from the root than this (and
    its own margin) can never touch the geom (exact pruning). Valid for capsules and spheres on
    a chain of hinges through their body origins, with the root body a child of the world: the
    assumptions are checked, not taken."""
    root, body = m.body(_ARM_ROOT_BODY).id, int(m.geom_bodyid[geom])
    if m.body_parentid[root] != 0:
        raise ValueError(f"{_ARM_ROOT_BODY!r} must be a child of the world body")
    if m.geom_type[geom] not in (mujoco.mjtGeom.mjGEOM_CAPSULE, mujoco.mjtGeom.mjGEOM_SPHERE):
        raise ValueError(f"arm_reach bounds capsules and spheres, not geom {m.geom(geom).name!r}")
    chain = 0.0
    while True:
        if body == 0:
            raise ValueError(f"geom {m.geom(geom).name!r} is not on the arm")
        for j in range(m.body_jntadr[body], m.body_jntadr[body] + m.body_jntnum[body]):
            if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE or np.any(m.jnt_pos[j] != 0):
                raise ValueError(f"joint {m.joint(j).name!r}: arm_reach needs hinges at the origin")
        if body == root:
            break
        chain += float(np.linalg.norm(m.body_pos[body]))
        body = int(m.body_parentid[body])
    half = m.geom_size[geom][1] if m.geom_type[geom] == mujoco.mjtGeom.mjGEOM_CAPSULE else 0.0
    axis = np.zeros(9)
    mujoco.mju_quat2Mat(axis, m.geom_quat[geom])
    ends = [m.geom_pos[geom] + sign * half * axis.reshape(3, 3)[:, 2] for sign in (-1.0, 1.0)]
    extent = max(float(np.linalg.norm(e)) for e in ends)
    return chain + extent + float(m.geom_size[geom][0]) + float(m.geom_margin[geom])


def plane_distance(m: mujoco.MjModel, plane: str) -> float:
    """Signed distance of the arm's root joint from a plane geom (planes are infinite in MuJoCo)."""
    g = m.geom(plane).id
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.geom_quat[g])
    normal = rot.reshape(3, 3)[:, 2]
    root = m.body_pos[m.body(_ARM_ROOT_BODY).id]  # a child of the world body
    return float(normal @ (root - m.geom_pos[g]))


def wall_clearance(m: mujoco.MjModel) -> float:
    """How far an arm geom's `arm_reach` must stay below to never meet a wall: the nearest
    wall's distance from the root joint, less that wall's margin."""
    return min(plane_distance(m, w) - m.geom_margin[m.geom(w).id] for w in _WALL_GEOMS)


def _prune_contacts(m: mujoco.MjModel, by_reach: bool = True) -> None:
    """Keep only the contacts the task needs (see the module docstring)."""
    m.geom_contype[:] = 0
    m.geom_conaffinity[:] = 0
    wall = wall_clearance(m)

    def put(names, contype, conaffinity):
        for n in names:
            g = m.geom(n).id
            walls = conaffinity & _FLOOR and (not by_reach or arm_reach(m, g) >= wall)
            m.geom_contype[g] = contype
            m.geom_conaffinity[g] = conaffinity | _WALL if walls else conaffinity

    for n in _FLOOR_GEOMS + _WALL_GEOMS:
        g = m.geom(n).id
        m.geom_contype[g] = _FLOOR if n in _FLOOR_GEOMS else _WALL
    put(_REACHING_GEOMS, _REACH, _FLOOR)
    put(_THUMBTIPS, _THUMBTIP, _FLOOR)
    put(_FINGERTIPS, _REACH, _FLOOR | _THUMBTIP)
    put(_HIGH_GEOMS, _HIGH, 0)
    ball = m.geom("ball").id
    m.geom_contype[ball] = _BALL
    m.geom_conaffinity[ball] = _FLOOR | _WALL | _REACH | _HIGH | _THUMBTIP


def load_model(
    physics: str = "fidelity", model_dir: str | pathlib.Path | None = None
) -> mujoco.MjModel:
    """The bring_ball MjModel with the named physics config applied.

    Reads `model_dir/manipulator_bring_ball.xml` when `model_dir` is given, else dm_control's XML.
    """
    cfg = physics_config(physics)
    if model_dir is not None:
        folder = pathlib.Path(model_dir)
        xml = (folder / XML_NAME).read_text()
        assets = {f"./{name}": (folder / name).read_bytes() for name in _INCLUDES}
    else:
        xml, assets = bring_ball_xml()
    if cfg.max_contact_points is not None:
        # Read by MJX's collision driver: after all pair tests, only the nearest contacts
        # enter the constraint solver (whose cost grows with the number of rows).
        numeric = f'<numeric name="max_contact_points" data="{cfg.max_contact_points}"/>'
        xml = xml.replace("</mujoco>", f"<custom>{numeric}</custom></mujoco>")
    m = mujoco.MjModel.from_xml_string(xml, assets)
    set_options(m, cfg.timestep, cfg.iterations, cfg.ls_iterations, cfg.cone, cfg.ls_tolerance)
    if cfg.prune_contacts:
        _prune_contacts(m, cfg.prune_by_reach)
    n_substeps(m)  # validates the timestep
    return m


def n_substeps(m: mujoco.MjModel) -> int:
    """Physics steps per control step (0.01 s); the timestep must divide it."""
    n = round(CONTROL_TIMESTEP / m.opt.timestep)
    if n < 1 or abs(n * m.opt.timestep - CONTROL_TIMESTEP) > 1e-9:
        raise ValueError(f"timestep {m.opt.timestep} does not divide {CONTROL_TIMESTEP}")
    return n


@dataclasses.dataclass(frozen=True)
class ModelIndex:
    """Addresses of the named joints, bodies, sites and sensors (static numpy ints)."""

    arm_joints: np.ndarray  # joint ids
    arm_qpos: np.ndarray
    arm_qvel: np.ndarray
    gripper_qpos: np.ndarray
    gripper_qvel: np.ndarray
    ball_qpos: np.ndarray  # x, z, y-rotation
    ball_qvel: np.ndarray
    touch: np.ndarray  # sensordata addresses
    hand: int
    ball: int
    target: int  # body id
    target_mocap: int
    fingertip: int
    thumbtip: int
    grasp_site: int
    ball_radius: float
    fingertip_radius: float
    arm_range: np.ndarray  # [8, 2] sampling range of arm + gripper joints (dm_control's)
    arm_gear: np.ndarray  # [4] gears of the arm motors

    @classmethod
    def from_model(cls, m: mujoco.MjModel) -> ModelIndex:
        def qpos(names):
            return np.array([m.jnt_qposadr[m.joint(n).id] for n in names])

        def qvel(names):
            return np.array([m.jnt_dofadr[m.joint(n).id] for n in names])

        joints = ARM_JOINTS + GRIPPER_JOINTS
        ids = [m.joint(n).id for n in joints]
        limited = m.jnt_limited[ids].astype(bool)
        lo = np.where(limited, m.jnt_range[ids, 0], -np.pi)
        hi = np.where(limited, m.jnt_range[ids, 1], np.pi)
        return cls(
            arm_joints=np.array([m.joint(n).id for n in ARM_JOINTS]),
            arm_qpos=qpos(ARM_JOINTS),
            arm_qvel=qvel(ARM_JOINTS),
            gripper_qpos=qpos(GRIPPER_JOINTS),
            gripper_qvel=qvel(GRIPPER_JOINTS),
            ball_qpos=qpos(BALL_JOINTS),
            ball_qvel=qvel(BALL_JOINTS),
            touch=np.array([m.sensor_adr[m.sensor(n).id] for n in TOUCH_SENSORS]),
            hand=m.body("hand").id,
            ball=m.body("ball").id,
            target=m.body("target_ball").id,
            target_mocap=int(m.body_mocapid[m.body("target_ball").id]),
            fingertip=m.body("fingertip").id,
            thumbtip=m.body("thumbtip").id,
            grasp_site=m.site("grasp").id,
            ball_radius=float(m.geom_size[m.geom("ball").id, 0]),
            fingertip_radius=float(m.geom_size[m.geom("fingertip1").id, 0]),
            arm_range=np.stack([lo, hi], -1),
            arm_gear=np.array([m.actuator_gear[m.actuator(n).id, 0] for n in _ARM_MOTORS]),
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--export", metavar="DIR", required=True, help="folder to write into")
    args = parser.parse_args(argv)
    path = export_model(args.export)
    load_model("fidelity", args.export)  # check that it loads from there
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
