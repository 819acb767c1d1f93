"""MuJoCo C reference path: one individual on one stage, with the same controller code.

The controller step, the contact planes and the fall rule are the very JAX functions the MJX
rollout uses (jit-compiled for the CPU); only the physics differs. This is how MJX results are
checked against the reference simulator.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.sim.cpg import (
    RightHandSide,
    controller_step,
    initial_z,
    normalise_sensors,
    program_inputs,
)
from mjxgp.sim.model import RobotIndex, leg_leg, robot_index
from mjxgp.sim.physics import (
    TORQUE_LIMIT_SHARE,
    SimConfig,
    build_model,
    fallen,
    initial_data,
    place_ground,
)
from mjxgp.sim.randomise import Perturbation, nominal, period_draws, perturb_c_model
from mjxgp.sim.scenario import Scenario
from mjxgp.sim.terrain import height_np, terrain_id

# The settings physics is checked against: a 1 ms step, a converged solver (100 iterations,
# 50 line-search steps), Newton, and the robot as built (arms and head servo-held, not welded;
# the foot boxes in the leg-leg contacts), whatever SimConfig's defaults. A fast setting is
# adopted only if it keeps a population's results here.
ACCURATE = SimConfig(
    timestep=0.001,
    iterations=100,
    ls_iterations=50,
    fixed_arms=False,
    capsule_feet=False,
    solver="newton",
)


EVOLVED_UNDER = ("cpg", "fall_height", "fall_tilt_deg", "nan_after_end", "leg_contact_falls")
"""SimConfig fields that are part of what a run's programs evolved under, not physics: the
controller (the CPG), the fall rules (leg contact's too) and the v_nan rule."""


def accurate_for(sim: SimConfig) -> SimConfig:
    """The reference settings for an individual evolved under ``sim``: ACCURATE's physics with
    ``sim``'s :data:`EVOLVED_UNDER` fields."""
    return dataclasses.replace(ACCURATE, **{f: getattr(sim, f) for f in EVOLVED_UNDER})


@dataclasses.dataclass(frozen=True)
class StageResult:
    """One individual on one stage. Displacements in metres; trajectories per control step."""

    forward: float
    lateral: float
    fell: bool
    invalid: bool
    com: np.ndarray  # f[T, 3] centre of mass of the whole robot
    feet: np.ndarray  # f[T, 2, 3] foot body positions (left, right)
    foot_force: np.ndarray  # f[T, 2] touch sensor reading: the sole's normal force (N)
    soles: np.ndarray  # f[T, 2, 3] the soles' middles (RobotIndex.sole_sites)
    sole_height: np.ndarray  # f[T, 2] the soles' middles above the ground under them
    active: np.ndarray  # bool[T] before the stage's fall or early stop
    # as in mjxgp.sim.rollout.Trajectory, per control period
    qpos: np.ndarray  # f[T, nq]
    feet_torso: np.ndarray  # f[T, 2, 3] foot origins in the torso frame
    inputs: np.ndarray  # f32[T, 2, 11] program inputs per leg
    leg_contact: np.ndarray  # f[T] share of the period's steps with leg-leg contact
    leg_force: np.ndarray  # f[T] peak summed leg-leg normal force (N)
    torque_limited: np.ndarray  # f[T] share of (step, leg servo) at the torque limit
    speed_limited: np.ndarray  # f[T] share of (step, leg joint) at the no-load speed
    joint_speed: np.ndarray  # f[T, 2, 6] peak |joint speed| of the legs (rad/s)


@functools.partial(jax.jit, static_argnums=(0, 6))
def _controller(rhs, params, z, k, sensors, leg_range, cpg):
    inputs = program_inputs(z, k, sensors, cpg)[:, 0]
    return (*controller_step(rhs, params, z, k, sensors, leg_range, cpg), inputs)


def leg_pairs(m: mujoco.MjModel, idx: RobotIndex) -> np.ndarray:
    """bool[ngeom, ngeom]: which geom pairs are between the two legs (leg_leg, tabulated once
    per model: a step then looks its contacts up)."""
    g = np.arange(m.ngeom)
    return leg_leg(idx, g[:, None], g[None, :])


def leg_contact_force(m: mujoco.MjModel, d: mujoco.MjData, pairs: np.ndarray) -> float:
    """The summed normal force (N) of the contacts between the two legs (`pairs`: leg_pairs)."""
    total, f = 0.0, np.zeros(6)
    con = d.contact
    for i in np.flatnonzero(pairs[con.geom1, con.geom2] & (con.dist < 0)):
        mujoco.mj_contactForce(m, d, int(i), f)
        total += f[0]
    return total


def _servo_stats(idx: RobotIndex, steps: list[tuple]) -> dict[str, Any]:
    """A control period's servo and leg-contact fields of StageResult, from its physics steps'
    (leg_contact_force, leg actuator forces f[2, 6], leg joint speeds f[2, 6])."""
    force, actuator, qvel = (np.array(x) for x in zip(*steps, strict=True))
    per_step = lambda a: a.reshape(len(a), -1).mean(axis=1)  # noqa: E731
    speed = np.abs(qvel)
    at_torque = np.abs(actuator) >= TORQUE_LIMIT_SHARE * idx.torque_limit
    return {
        "leg_contact": np.mean(force > 0),
        "leg_force": force.max(),
        "torque_limited": np.mean(per_step(at_torque)),
        "speed_limited": np.mean(per_step(speed >= idx.speed_limit)),
        "joint_speed": np.max(speed, axis=0),
    }


_fallen = jax.jit(fallen, static_argnums=3)
_normalise_sensors = jax.jit(normalise_sensors, static_argnums=3)
_period_draws = jax.jit(period_draws, static_argnums=(2, 3))
# recorded per control period; sole_height is computed once per stage from the soles
_RECORDED = tuple(f.name for f in dataclasses.fields(StageResult)[4:] if f.name != "sole_height")


def _read_sensors(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    idx: RobotIndex,
    k: int,
    n_sub: int,
    sim: SimConfig,
    feedback: bool,
    p: Perturbation | None,
) -> tuple[jax.Array, int]:
    """(the normalised sensors f32[8] the controller reads in period k, the physics step of
    the period's `n_sub` at which its command reaches the servos: 0 unless `p` delays it).
    `p` adds its sensor noise; `feedback=False` reads zeros."""
    accel = d.sensordata[idx.accel_adr : idx.accel_adr + 3].copy()
    gyro = d.sensordata[idx.gyro_adr : idx.gyro_adr + 3].copy()
    arrival = 0
    if p is not None:
        arrival, accel_noise, gyro_noise = _period_draws(p, np.int32(k), m.opt.timestep, n_sub)
        arrival = int(arrival)
        if p.noise[0] > 0:
            accel += np.asarray(accel_noise)
        if p.noise[1] > 0:
            gyro += np.asarray(gyro_noise)
    touch = d.sensordata[idx.touch_adr]
    sensors = _normalise_sensors(accel, gyro, touch, sim.cpg)
    return (sensors if feedback else jnp.zeros_like(sensors)), arrival


# mj_step resets a state that blew up (bad qpos, qvel or qacc) to the model's and warns:
# a rise in these counts is the MJX rollout's non-finite state.
BLOWUP_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


def blowups(d: mujoco.MjData) -> int:
    """How many times MuJoCo has reset ``d`` after its state blew up."""
    return sum(int(d.warning[w].number) for w in BLOWUP_WARNINGS)


def _physics_period(
    m: mujoco.MjModel,
    d: mujoco.MjData,
    idx: RobotIndex,
    pairs: np.ndarray,
    tid: int,
    n_sub: int,
    q: Any,
    arrival: int,
) -> list[tuple]:
    """One control period's `n_sub` physics steps on terrain `tid`, advancing `d` in place: the
    command `q` f32[2, 6] reaches the servos before step `arrival`, the ground is placed
    before each step. Returns each step's _servo_stats input."""
    steps = []
    for i in range(n_sub):
        if i == arrival:  # the command reaches the servos (at once without sim.robust)
            d.ctrl[idx.leg_ctrl.ravel()] = np.asarray(q).ravel()
        place_ground(d, idx, tid)
        mujoco.mj_step(m, d)
        steps.append(
            (leg_contact_force(m, d, pairs), d.actuator_force[idx.leg_ctrl], d.qvel[idx.leg_dof])
        )
    d.ctrl[idx.leg_ctrl.ravel()] = np.asarray(q).ravel()  # arrived by the period's end
    return steps


def _period_row(
    d: mujoco.MjData,
    idx: RobotIndex,
    active: bool,
    inputs: Any,
    steps: list[tuple],
) -> dict[str, Any]:
    """One control period's recorded StageResult fields, from the state at its end and its
    physics steps (_physics_period)."""
    torso = idx.torso_body
    return {
        "active": active,
        "com": d.subtree_com[torso].copy(),
        "feet": d.xpos[idx.foot_bodies].copy(),
        "foot_force": d.sensordata[idx.touch_adr].copy(),
        "soles": d.site_xpos[idx.sole_sites].copy(),
        "qpos": d.qpos.copy(),
        "feet_torso": (d.xpos[idx.foot_bodies] - d.xpos[torso]) @ d.xmat[torso].reshape(3, 3),
        "inputs": np.asarray(inputs),
        **_servo_stats(idx, steps),
    }


def simulate_stage(
    rhs: RightHandSide,
    params: Any,
    scenario: Scenario,
    stage: int,
    sim: SimConfig = SimConfig(),
    *,
    feedback: bool = True,
    model: mujoco.MjModel | None = None,
    perturbation: Perturbation | None = None,
) -> StageResult:
    """Run one individual (`params` unbatched) on stage `stage` of `scenario` in MuJoCo C.

    `perturbation` (one world, unbatched; mjxgp.sim.randomise) runs it in that world, with
    the semantics of the MJX rollout's sim.robust worlds."""
    m = model if model is not None else build_model(sim)
    idx = robot_index(m)
    pairs = leg_pairs(m, idx)
    name = scenario.terrains[stage]
    tid = terrain_id(name)
    p = None if perturbation is None else jax.tree.map(np.asarray, perturbation)
    if p is not None:
        m = perturb_c_model(m, p, nominal(m, idx))
    d = initial_data(m, name, sim.cpg, pose=None if p is None else p.pose)
    cpg, n_sub, torso = sim.cpg, sim.n_substeps(m), idx.torso_body
    steps = cpg.periods(scenario.duration_s)
    leg_range = jnp.asarray(idx.leg_range, jnp.float32)
    start = d.xpos[torso, :2].copy()
    z = initial_z(cpg)
    disp = np.zeros(2)
    fell = invalid = done = False
    rec: dict[str, list] = {f: [] for f in _RECORDED}
    for k in range(steps):
        sensors, arrival = _read_sensors(m, d, idx, k, n_sub, sim, feedback, p)
        z, q, bad, inputs = _controller(rhs, params, z, np.int32(k), sensors, leg_range, cpg)
        if p is not None and k == p.push_step:  # the kick comes after the sensors were read
            d.qvel[0:2] += p.push
        reset_before = blowups(d)
        steps = _physics_period(m, d, idx, pairs, tid, n_sub, q, arrival)
        finite = bool(np.all(np.isfinite(d.qpos)) and np.all(np.isfinite(d.qvel)))
        finite = finite and blowups(d) == reset_before
        # as the MJX rollout counts it: while the stage runs, unless sim.nan_after_end
        invalid = invalid or ((sim.nan_after_end or not done) and (bool(bad) or not finite))
        if not done and finite:
            disp = d.xpos[torso, :2] - start
            touched = sim.leg_contact_falls and any(step[0] > 0 for step in steps)
            if touched or bool(_fallen(d.xpos[torso], d.xmat[torso][8], tid, sim)):
                fell = done = True
            elif scenario.max_forward_m is not None and disp[0] >= scenario.max_forward_m:
                done = True
        done = done or not finite
        # as the MJX rollout records it: the period that ends the stage is not active
        for field, value in _period_row(d, idx, not done, inputs, steps).items():
            rec[field].append(value)
    recorded = {f: np.array(values) for f, values in rec.items()}
    soles = recorded["soles"]
    return StageResult(
        forward=float(disp[0]),
        lateral=float(disp[1]),
        fell=fell,
        invalid=invalid,
        sole_height=soles[..., 2] - height_np(soles[..., 0], name),
        **recorded,
    )
