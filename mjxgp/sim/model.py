"""The DARwIn-OP model (models/darwin_op.xml): loading, and the indices the controller needs.

The XML's header states its sources, units, frames and joint sign convention.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

MODEL_PATH = Path(__file__).resolve().parents[2] / "models" / "darwin_op.xml"

LEGS: tuple[str, ...] = ("l", "r")
LEG_JOINTS: tuple[str, ...] = (
    "hip_yaw",
    "hip_roll",
    "hip_pitch",
    "knee",
    "ankle_pitch",
    "ankle_roll",
)

FOOT_SPHERES: tuple[str, ...] = tuple(
    f"{leg}_{c}" for leg in LEGS for c in ("toe_out", "toe_in", "heel_out", "heel_in")
)
TORSO = "torso"
SPEED_LIMIT = "servo_no_load_speed"  # <numeric> in the model: the MX-28's no-load speed (rad/s)
# The leg geoms that collide with the other leg (models/darwin_op.xml, "Leg self-collision")
LEG_GEOMS: tuple[str, ...] = ("thigh", "shank", "foot")
# sim.capsule_feet (issue 16): in the leg-leg pairs each foot box is stood in for by this many
# capsules along the foot, side by side across its width, radius its half-thickness. Four
# leave gaps of 4.7 mm between neighbours, narrower than any leg geom (13 mm the thinnest), so
# nothing of the other leg passes through a foot; MJX tests every capsule-capsule pair in one
# batched call, where the box costs a box-box and two capsule-box tests (BENCHMARKS.md).
FOOT_CAPSULES = 4
# sim.capsule_feet's default since 2026-12-23, when the GPU timed it (BENCHMARKS.md, "The
# contact set"); the accurate MuJoCo C reference keeps the box, the robot as built.
DEFAULT_CAPSULE_FEET = True
# The joints the paper's programs never drive: the head and the arms, held by their servos at
# 0 rad (the actuators' ctrl stays 0). sim.fixed_arms welds them there (weld_arms); the
# default since issue 16, where welded arms passed the fidelity check against the servo-held
# robot in MuJoCo C at 1 ms (BENCHMARKS.md, "Issue 16").
DEFAULT_FIXED_ARMS = True
ARM_HEAD_JOINTS: tuple[str, ...] = (
    "head_pan",
    "head_tilt",
    *(f"{s}_{j}" for s in LEGS for j in ("shoulder_pitch", "shoulder_roll", "elbow")),
)


@dataclasses.dataclass(frozen=True)
class RobotIndex:
    """Static addresses into the model's arrays (numpy ints; fixed at trace time).

    leg_qpos, leg_ctrl, leg_range: [2 legs, 6 joints] in LEG_JOINTS order.
    leg_geoms: [2 legs, 3 (+ FOOT_CAPSULES)] in LEG_GEOMS order (leg_geom_ids); a contact is
    leg-leg when its geom1 is in one row and its geom2 in the other (d.contact in MuJoCo C,
    d._impl.contact in MJX).
    """

    leg_qpos: np.ndarray  # int[2, 6]
    leg_ctrl: np.ndarray  # int[2, 6]
    leg_range: np.ndarray  # f[2, 6, 2] (rad)
    leg_geoms: np.ndarray  # int[2, 3 or 7] colliding geoms of the left and right leg
    sphere_geoms: np.ndarray  # int[8]
    sphere_mocap: np.ndarray  # int[8] mocap index of each sphere's ground plane
    torso_body: int
    foot_bodies: np.ndarray  # int[2]
    sole_sites: np.ndarray  # int[2] the touch sensors' sites, at the middle of each sole
    accel_adr: int
    gyro_adr: int
    touch_adr: np.ndarray  # int[2] (left, right)
    leg_dof: np.ndarray  # int[2, 6] qvel addresses of the leg joints
    torque_limit: float  # N m, the servos' stall torque (actuator forcerange)
    speed_limit: float  # rad/s, the servos' no-load speed (custom numeric in the model)


def model_digest(path: str | Path = MODEL_PATH) -> str:
    """sha256 of the robot model file: which robot a run or a champion file evolved on."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_model(path: str | Path = MODEL_PATH) -> mujoco.MjModel:
    """Load the MJCF with MuJoCo C; a clear error if the file is missing."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"robot model not found: {path}")
    return mujoco.MjModel.from_xml_path(str(path))


@functools.cache
def default_model() -> mujoco.MjModel:
    """The packaged model, loaded once (treat as read-only; copy before changing options)."""
    return load_model()


def weld_arms(spec: mujoco.MjSpec) -> mujoco.MjSpec:
    """``spec`` (changed in place) with the head and arm joints and their servos removed:
    the links become rigid parts of the torso at joint angle 0, the pose their servos hold
    (ctrl 0). Masses and inertias are unchanged; 8 of the 26 DoF go, and with them 8
    frictionloss and 8 joint-limit constraint rows. Leg joint and actuator names, so
    RobotIndex, are untouched (their addresses move; robot_index looks them up by name)."""
    for name in ARM_HEAD_JOINTS:
        spec.delete(spec.actuator(name))
        spec.delete(spec.joint(name))
    return spec


def foot_capsule_names(leg: str) -> list[str]:
    """The capsules that stand in for ``leg``'s foot box under sim.capsule_feet."""
    return [f"{leg}_foot_capsule{i}" for i in range(FOOT_CAPSULES)]


def feet_as_capsules(spec: mujoco.MjSpec) -> mujoco.MjSpec:
    """``spec`` (changed in place) with each foot box replaced, in every contact pair, by
    FOOT_CAPSULES massless capsules inside the box's outline: along the foot (x), their
    rounded ends at the box's toe and heel faces, spread across its width (y) so that the
    outer ones touch its sides, radius the box's half-thickness. The box keeps its mass and
    stays as drawn; the capsules are in geom group 3, which viewers hide by default. A pair
    with the foot becomes one pair per capsule (foot-foot: FOOT_CAPSULES squared), each with
    the pair's own class and settings (leg_leg: condim 1)."""
    feet = {f"{leg}_foot": foot_capsule_names(leg) for leg in LEGS}
    for box_name, names in feet.items():
        box = spec.geom(box_name)
        (hx, hy, hz), (px, py, pz) = box.size, box.pos
        if not np.allclose(box.quat, [1, 0, 0, 0]):
            raise ValueError(f"{box_name}: capsule_feet expects an axis-aligned foot box")
        for name, y in zip(names, np.linspace(py - hy + hz, py + hy - hz, len(names)), strict=True):
            spec.body(box_name).add_geom(
                name=name,
                type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                fromto=[px - hx + hz, y, pz, px + hx - hz, y, pz],
                size=[hz, 0, 0],
                mass=0,
                contype=0,
                conaffinity=0,
                group=3,
                rgba=box.rgba,
            )
    for pair in list(spec.pairs):
        ones = feet.get(pair.geomname1, [pair.geomname1])
        twos = feet.get(pair.geomname2, [pair.geomname2])
        if len(ones) == len(twos) == 1:
            continue
        for a in ones:
            for b in twos:
                spec.add_pair(
                    default=pair.classname,
                    geomname1=a,
                    geomname2=b,
                    condim=pair.condim,
                    friction=pair.friction,
                    solref=pair.solref,
                    solreffriction=pair.solreffriction,
                    solimp=pair.solimp,
                    margin=pair.margin,
                    gap=pair.gap,
                )
        spec.delete(pair)
    return spec


def robot_spec(
    fixed_arms: bool = False, path: str | Path = MODEL_PATH, *, capsule_feet: bool = False
) -> mujoco.MjSpec:
    """mujoco.MjSpec of the robot model file, the arms and head welded if ``fixed_arms``,
    the feet's leg-leg contacts on capsules if ``capsule_feet`` (feet_as_capsules)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"robot model not found: {path}")
    spec = mujoco.MjSpec.from_file(str(path))
    if fixed_arms:
        weld_arms(spec)
    return feet_as_capsules(spec) if capsule_feet else spec


@functools.cache
def robot_model(fixed_arms: bool = False, capsule_feet: bool = False) -> mujoco.MjModel:
    """The packaged model (default_model), or its variant compiled from the same file (treat
    as read-only; copy before changing options)."""
    if not fixed_arms and not capsule_feet:
        return default_model()
    return robot_spec(fixed_arms, capsule_feet=capsule_feet).compile()


def robot_index(m: mujoco.MjModel) -> RobotIndex:
    """Look every name up once, failing loudly if the model lacks one."""

    def jnt(name: str) -> int:
        return m.joint(name).id

    leg = [[f"{s}_{j}" for j in LEG_JOINTS] for s in LEGS]
    leg_qpos = np.array([[m.jnt_qposadr[jnt(n)] for n in row] for row in leg])
    leg_ctrl = np.array([[m.actuator(n).id for n in row] for row in leg])
    leg_range = np.array([[m.jnt_range[jnt(n)] for n in row] for row in leg])
    spheres = np.array([m.geom(n).id for n in FOOT_SPHERES])
    mocap = np.array([m.body_mocapid[m.body(f"ground_{n}").id] for n in FOOT_SPHERES])
    leg_dof = np.array([[m.jnt_dofadr[jnt(n)] for n in row] for row in leg])
    force = m.actuator_forcerange[leg_ctrl.ravel()]
    if not np.allclose(force, force[0, 1] * np.array([-1.0, 1.0])):
        raise ValueError("the leg servos must share one symmetric forcerange")
    return RobotIndex(
        leg_qpos=leg_qpos,
        leg_ctrl=leg_ctrl,
        leg_range=leg_range,
        leg_geoms=np.array([leg_geom_ids(m, s) for s in LEGS]),
        sphere_geoms=spheres,
        sphere_mocap=mocap,
        torso_body=m.body(TORSO).id,
        foot_bodies=np.array([m.body(f"{s}_foot").id for s in LEGS]),
        sole_sites=np.array([m.sensor_objid[m.sensor(f"{s}_touch").id] for s in LEGS]),
        accel_adr=int(m.sensor_adr[m.sensor("accel").id]),
        gyro_adr=int(m.sensor_adr[m.sensor("gyro").id]),
        touch_adr=np.array([m.sensor_adr[m.sensor(f"{s}_touch").id] for s in LEGS]),
        leg_dof=leg_dof,
        torque_limit=float(force[0, 1]),
        speed_limit=float(m.numeric(SPEED_LIMIT).data[0]),
    )


def leg_geom_ids(m: mujoco.MjModel, leg: str) -> list[int]:
    """The geoms of ``leg`` that collide with the other leg: LEG_GEOMS, then the foot's
    capsules where the model has them (feet_as_capsules)."""
    ids = [m.geom(f"{leg}_{g}").id for g in LEG_GEOMS]
    if mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, foot_capsule_names(leg)[0]) >= 0:
        ids += [m.geom(n).id for n in foot_capsule_names(leg)]
    return ids


def leg_leg(idx: RobotIndex, geom1: Any, geom2: Any) -> Any:
    """bool[...] which contacts are between the two legs, from their int[...] geom ids
    (numpy or JAX arrays: MuJoCo C's d.contact.geom1/geom2 or MJX's d._impl.contact)."""
    left, right = idx.leg_geoms

    def on(g: Any, leg: np.ndarray) -> Any:
        return (g[..., None] == leg).any(-1)

    return (on(geom1, left) & on(geom2, right)) | (on(geom1, right) & on(geom2, left))
