"""The batched MJX evaluation: a whole population on every stage of a scenario, in one loop.

All individuals and all stages advance together: one lax.scan over control periods, each
period vmapped over worlds (individuals x stages) and holding an inner scan over the physics
substeps. There is no Python loop over individuals, stages or steps. The robot and the
settings are compiled in; the scenario's stages are data (Stages), so scenarios of one shape
share a compile (Evaluator.on).

With sim.robust enabled (mjxgp.sim.randomise) the worlds are individuals x stages x k, each
with its own drawn conditions: the randomised model fields are batched per world (vmapped
with in_axes 0, the rest of the model shared, as MuJoCo Playground's domain randomisation
does) and eq. 8 is aggregated over the k worlds. Disabled, the code path is the paper's.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.gp import GPConfig, Lowered, Programs, evaluate_batch, evaluate_lowered, lower
from mjxgp.sim.cpg import (
    RightHandSide,
    controller_step,
    initial_z,
    normalise_sensors,
    program_inputs,
)
from mjxgp.sim.fitness import fitness
from mjxgp.sim.mjx_quiet import mjx
from mjxgp.sim.model import RobotIndex, leg_leg, robot_index
from mjxgp.sim.physics import TORQUE_LIMIT_SHARE, SimConfig, build_model, fallen, initial_data
from mjxgp.sim.randomise import (
    MODEL_FIELDS,
    Perturbation,
    RobustConfig,
    add_noise,
    aggregate,
    draw_worlds,
    kick,
    model_fields,
    nominal,
    period_draws,
)
from mjxgp.sim.scenario import Scenario
from mjxgp.sim.terrain import contact_planes, height, terrain_id


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Per control period, recorded only when asked. Shapes [N, S, T, ...]; metres, radians,
    seconds, N and N m. Quantities marked "over the period" are reduced over its physics steps.
    """

    com: jax.Array  # f32[N, S, T, 3] whole-robot centre of mass
    feet: jax.Array  # f32[N, S, T, 2, 3] foot body origins (left, right)
    feet_yaw: jax.Array  # f32[N, S, T, 2] foot heading about +z (rad)
    foot_force: jax.Array  # f32[N, S, T, 2] touch sensor reading: the sole's normal force (N)
    soles: jax.Array  # f32[N, S, T, 2, 3] the soles' middles (RobotIndex.sole_sites)
    sole_height: jax.Array  # f32[N, S, T, 2] the soles' middles above the ground under them
    active: jax.Array  # bool[N, S, T] before the stage's fall or early stop
    qpos: jax.Array  # f32[N, S, T, nq] the whole state's positions (for rendering)
    feet_torso: jax.Array  # f32[N, S, T, 2, 3] foot origins in the torso frame
    inputs: jax.Array  # f32[N, S, T, 2, 11] program inputs per leg (the same for every program)
    leg_contact: jax.Array  # f32[N, S, T] share of the period's steps with leg-leg contact
    leg_force: jax.Array  # f32[N, S, T] peak summed leg-leg normal force over the period
    torque_limited: jax.Array  # f32[N, S, T] share of (step, leg servo) at the torque limit
    speed_limited: jax.Array  # f32[N, S, T] share of (step, leg joint) at the no-load speed
    joint_speed: jax.Array  # f32[N, S, T, 2, 6] peak |joint speed| of the legs over the period


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Worlds:
    """Every perturbed world's outcome (sim.robust), k worlds per individual and stage."""

    fitness: jax.Array  # f32[N, k] eq. 8 of world column j over the stages
    forward: jax.Array  # f32[N, S, k]
    lateral: jax.Array  # f32[N, S, k]
    fell: jax.Array  # bool[N, S, k]
    invalid: jax.Array  # bool[N, k] v_nan in any stage of column j
    representative: jax.Array  # int32[N] the column standing for the individual (aggregate)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EvalResult:
    """Per individual and stage. Displacements are the torso's, from the stage's start (m).

    With sim.robust the fitness is eq. 8 aggregated over the k world columns (column j holds
    world j of every stage; eq. 8 per column, fall and v_nan per world), and forward, lateral,
    fell and invalid are those of the representative column (mjxgp.sim.randomise.aggregate):
    the worst for min, the order statistic for quantile, the one nearest the mean for mean.
    `worlds` keeps them all."""

    fitness: jax.Array  # f32[N], eq. 8
    forward: jax.Array  # f32[N, S]
    lateral: jax.Array  # f32[N, S]
    fell: jax.Array  # bool[N, S] v_fall
    invalid: jax.Array  # bool[N] v_nan: impossible joint position or non-finite state
    trajectory: Trajectory | None = None
    worlds: Worlds | None = None
    simulated: jax.Array | None = None  # f32[] share of world-periods simulated (compact_levels)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _World:
    data: mjx.Data
    z: jax.Array  # f32[2, 4]
    disp: jax.Array  # f32[2] frozen at a fall or an early stop
    done: jax.Array  # bool
    fell: jax.Array  # bool
    invalid: jax.Array  # bool
    start: mjx.Data | None = None  # the world's own start state (sim.robust only)


def normal_rows(mx: mjx.Model, d: mjx.Data) -> tuple[np.ndarray, np.ndarray]:
    """(rows int[ncon, R], weight f[ncon, R]): the constraint rows whose forces sum to each
    contact slot's normal force. The layout is static (fixed by the model), so this is numpy.

    A pyramidal cone of dimension dim > 1 has 2 (dim - 1) edge rows, each carrying its share of
    the normal force; dim 1 and the elliptic cone carry it in their first row."""
    con = d._impl.contact
    adr, dim = np.asarray(con.efc_address), np.asarray(con.dim)
    pyramid = mx.opt.cone == mujoco.mjtCone.mjCONE_PYRAMIDAL
    n_rows = np.where(pyramid & (dim > 1), 2 * (dim - 1), 1)
    width = int(n_rows.max(initial=1))
    offs = np.arange(width)
    rows = np.clip(adr[:, None] + offs, 0, None)
    weight = ((offs < n_rows[:, None]) & (adr[:, None] >= 0)).astype(np.float32)
    return rows, weight


def leg_contact_force(
    d: mjx.Data, idx: RobotIndex, contact_rows: tuple[np.ndarray, np.ndarray]
) -> jax.Array:
    """f32: the summed normal force (N) of the contacts between the two legs."""
    con = d._impl.contact
    rows, weight = contact_rows
    normal = jnp.sum(d._impl.efc_force[rows] * weight, -1)
    touching = leg_leg(idx, con.geom1, con.geom2) & (con.dist < 0)
    return jnp.sum(jnp.where(touching, normal, 0.0))


def gp_rhs(programs: Programs, inputs: jax.Array, cfg: GPConfig = GPConfig()) -> jax.Array:
    """The GP interpreter as a right-hand side: programs Programs[4, L], inputs f32[2, 4, 11]
    -> z_dot f32[2, 4]; program j (PROGRAM_NAMES order) drives joint j of both legs."""
    return evaluate_batch(programs, inputs, cfg)


def lowered_rhs(lowered: Lowered, inputs: jax.Array, cfg: GPConfig = GPConfig()) -> jax.Array:
    """gp_rhs for programs lowered once per evaluation (mjxgp.gp.lower): the same values,
    bit for bit, without the interpreter's stack."""
    return evaluate_lowered(lowered, inputs, cfg)


@dataclasses.dataclass(frozen=True)
class Plant:
    """What a control period needs of the robot and the settings, fixed when the evaluator
    is built (constants under jit). Index arrays are JAX arrays; shapes in RobotIndex."""

    m: mujoco.MjModel
    mx: mjx.Model
    # the same model with the sensors off (MuJoCo's disable flag; every array shared): for
    # the physics steps whose sensor readings nobody reads (sim.sensors_each_substep off)
    mx_quiet: mjx.Model
    idx: RobotIndex
    sim: SimConfig
    n_sub: int  # physics steps per control period
    feedback: bool
    record: bool
    rhs: RightHandSide
    leg_range: jax.Array  # f32[2, 6, 2]
    leg_ctrl: jax.Array  # int[12]
    leg_qpos: jax.Array  # int[12]
    leg_dof: jax.Array  # int[12]
    spheres: jax.Array  # int[8]
    mocap: jax.Array  # int[8]
    radius: jax.Array  # f32[8] foot sphere radii
    feet: jax.Array  # int[2] foot bodies
    contact_rows: tuple[np.ndarray, np.ndarray]  # normal_rows


def make_plant(sim: SimConfig, feedback: bool, record: bool, rhs: RightHandSide) -> Plant:
    """The Plant of the robot model under `sim` (build_model)."""
    m = build_model(sim)
    mx = mjx.put_model(m)
    quiet = mx.opt.replace(disableflags=mx.opt.disableflags | mjx.DisableBit.SENSOR)
    idx = robot_index(m)
    return Plant(
        m=m,
        mx=mx,
        mx_quiet=mx if sim.sensors_each_substep else mx.replace(opt=quiet),
        idx=idx,
        sim=sim,
        n_sub=sim.n_substeps(m),
        feedback=feedback,
        record=record,
        rhs=rhs,
        leg_range=jnp.asarray(idx.leg_range, jnp.float32),
        leg_ctrl=jnp.asarray(idx.leg_ctrl.ravel()),
        leg_qpos=jnp.asarray(idx.leg_qpos.ravel()),
        leg_dof=jnp.asarray(idx.leg_dof.ravel()),
        spheres=jnp.asarray(idx.sphere_geoms),
        mocap=jnp.asarray(idx.sphere_mocap),
        radius=jnp.asarray(m.geom_size[idx.sphere_geoms, 0]),
        feet=jnp.asarray(idx.foot_bodies),
        contact_rows=normal_rows(mx, mjx.make_data(m)),
    )


def place(pl: Plant, d: mjx.Data, terrain: jax.Array) -> mjx.Data:
    """Put the ground planes tangent to the terrain under the foot spheres."""
    pos, quat = contact_planes(d.geom_xpos[pl.spheres], terrain)
    return d.replace(
        mocap_pos=d.mocap_pos.at[pl.mocap].set(pos),
        mocap_quat=d.mocap_quat.at[pl.mocap].set(quat),
    )


def servo_stats(pl: Plant, d: mjx.Data) -> tuple[jax.Array, ...]:
    """What a physics step says of the robot's plausibility (see Trajectory)."""
    force = leg_contact_force(d, pl.idx, pl.contact_rows)
    speed = jnp.abs(d.qvel[pl.leg_dof])
    limit = TORQUE_LIMIT_SHARE * pl.idx.torque_limit
    at_torque = jnp.abs(d.actuator_force[pl.leg_ctrl]) >= limit
    at_speed = speed >= pl.idx.speed_limit
    return force, jnp.mean(at_torque), jnp.mean(at_speed), speed.reshape(2, 6)


def substeps(
    pl: Plant,
    d: mjx.Data,
    terrain: jax.Array,
    command: Callable[[mjx.Data, jax.Array], mjx.Data] | None = None,
    model: tuple[mjx.Model, mjx.Model] | None = None,
) -> tuple[mjx.Data, Any, jax.Array]:
    """A control period's n_sub physics steps, the ground placed before each. `command(d, i)`
    (sim.robust's delayed command) is applied before step i; `model` = (full, quiet) models
    of a perturbed world. The sensors are computed for the last step only (the one the
    controller reads) unless sim.sensors_each_substep; they never feed the physics, so the
    states are the same up to float32 round-off (the loop compiles differently). Returns the
    state, servo_stats per step when recording, and bool[]: the legs touched in a step
    (sim.leg_contact_falls; False when it is off)."""
    full, quiet = model if model is not None else (pl.mx, pl.mx_quiet)
    watch = pl.sim.leg_contact_falls

    def one(dd: mjx.Data, i: jax.Array, mx: mjx.Model, touched: jax.Array):
        if command is not None:
            dd = command(dd, i)
        dd = place(pl, dd, terrain)
        before = integrated_state(dd)
        dd = mjx.step(mx, dd)
        if watch:
            touched = touched | (leg_contact_force(dd, pl.idx, pl.contact_rows) > 0)
        return dd, before, (servo_stats(pl, dd) if pl.record else None), touched

    unroll = pl.sim.substep_unroll
    untouched = jnp.bool_(False)
    if quiet is full:

        def sensing_step(carry, i):
            dd, _, stats, touched = one(carry[0], i, full, carry[1])
            return (dd, touched), stats

        (d, touched), stats = jax.lax.scan(
            sensing_step, (d, untouched), jnp.arange(pl.n_sub), unroll=unroll
        )
        return d, stats, touched

    def quiet_step(carry, i):
        dd, before, stats, touched = one(carry[0], i, quiet, carry[2])
        return (dd, before, touched), stats

    # One copy of the step in the loop (a second, sensing copy for the last step would double
    # the compiled program): the last step's sensors are computed after it, from the state it
    # integrated, which is all MuJoCo's sensor stage reads that the integrator changes.
    start = integrated_state(d)
    (d, last, touched), stats = jax.lax.scan(
        quiet_step, (d, start, untouched), jnp.arange(pl.n_sub), unroll=unroll
    )
    return sense_before_integration(full, d, last), stats, touched


def integrated_state(d: mjx.Data) -> tuple[jax.Array, ...]:
    """(qpos, qvel, act, time): all of mjx.Data that the Euler integrator changes and the
    sensors read."""
    return d.qpos, d.qvel, d.act, d.time


def with_integrated_state(d: mjx.Data, state: tuple[jax.Array, ...]) -> mjx.Data:
    """`d` with its integrated_state replaced by `state`."""
    qpos, qvel, act, time = state
    return d.replace(qpos=qpos, qvel=qvel, act=act, time=time)


def sense_before_integration(mx: mjx.Model, d: mjx.Data, before: tuple[jax.Array, ...]) -> mjx.Data:
    """`d` after an mjx.step without sensors, with the sensor readings that step would have
    made: computed at its state before integration, `before` (integrated_state); the
    integrator changes nothing else the sensors read (MuJoCo's sensors run at the end of
    mj_forward, and mj_step integrates after it)."""
    at_step = with_integrated_state(d, before)
    sensed = mjx.sensor_acc(mx, mjx.sensor_vel(mx, mjx.sensor_pos(mx, at_step)))
    return with_integrated_state(sensed, integrated_state(d))


def raw_sensors(pl: Plant, d: mjx.Data) -> jax.Array:
    """f32[8] what the controller's sensors read, unscaled: accel (m/s^2), gyro (rad/s),
    touch (N) of the (left, right) foot."""
    idx = pl.idx
    accel = d.sensordata[idx.accel_adr : idx.accel_adr + 3]
    gyro = d.sensordata[idx.gyro_adr : idx.gyro_adr + 3]
    return jnp.concatenate([accel, gyro, d.sensordata[idx.touch_adr]])


def sensors_from(pl: Plant, raw: jax.Array, noise: tuple | None = None) -> jax.Array:
    """The controller's normalised sensor vector from raw_sensors; `noise` = (accel noise,
    gyro noise, Perturbation) adds sim.robust's sensor noise."""
    accel, gyro, touch = raw[:3], raw[3:6], raw[6:]
    if noise is not None:
        accel_noise, gyro_noise, p = noise
        accel = add_noise(accel, accel_noise, p.noise[0])
        gyro = add_noise(gyro, gyro_noise, p.noise[1])
    sensors = normalise_sensors(accel, gyro, touch, pl.sim.cpg)
    return sensors if pl.feedback else jnp.zeros_like(sensors)


def read_sensors(pl: Plant, d: mjx.Data, noise: tuple | None = None) -> jax.Array:
    """The controller's normalised sensor vector (sensors_from of raw_sensors)."""
    return sensors_from(pl, raw_sensors(pl, d), noise)


def end_period(
    pl: Plant,
    d: mjx.Data,
    d0: mjx.Data,
    w: _World,
    z,
    bad,
    terrain: jax.Array,
    max_forward,
    touched: jax.Array,
) -> _World:
    """After a period's physics: restart a blown-up world, track displacement and falls (a
    period whose physics steps had the legs touching is one, with sim.leg_contact_falls:
    `touched` from substeps)."""
    torso = pl.idx.torso_body
    finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
    # a world whose physics blew up restarts from its start state, so no NaN spreads
    d = jax.tree.map(lambda a, b: jnp.where(finite, a, b), d, d0)
    pos = d.xpos[torso]
    disp_now = pos[:2] - d0.xpos[torso, :2]
    fell_now = (fallen(pos, d.xmat[torso, 2, 2], terrain, pl.sim) | touched) & finite
    live = ~w.done
    disp = jnp.where(live & finite, disp_now, w.disp)
    done = w.done | ~finite | fell_now | (disp[0] >= max_forward)
    flagged = bad | ~finite  # v_nan, counted while the stage runs (unless sim.nan_after_end)
    return _World(
        data=d,
        z=z,
        disp=disp,
        done=done,
        fell=w.fell | (live & fell_now),
        invalid=w.invalid | (flagged if pl.sim.nan_after_end else live & flagged),
        start=w.start,
    )


def period_record(
    pl: Plant, w: _World, inputs: jax.Array, stats: tuple, terrain: jax.Array
) -> tuple:
    """One control period's Trajectory row (in field order), from the state at its end and
    the per-step servo_stats."""
    idx = pl.idx
    d, torso, feet = w.data, idx.torso_body, pl.feet
    soles = d.site_xpos[idx.sole_sites]
    pos, xmat = d.xpos[torso], d.xmat[feet]
    force, torque_share, speed_share, speed = stats
    return (
        d.subtree_com[torso],
        d.xpos[feet],
        jnp.arctan2(xmat[:, 1, 0], xmat[:, 0, 0]),
        d.sensordata[idx.touch_adr],
        soles,
        soles[:, 2] - height(soles[:, 0], terrain),
        ~w.done,
        d.qpos,
        (d.xpos[feet] - pos) @ d.xmat[torso],  # R^T (p - p_torso), row vectors
        inputs,
        jnp.mean(force > 0),
        jnp.max(force),
        jnp.mean(torque_share),
        jnp.mean(speed_share),
        jnp.max(speed, axis=0),
    )


def control_period(
    pl: Plant, params: Any, terrain: jax.Array, max_forward, d0: mjx.Data, w: _World, k
):
    """One control period of one world: read the sensors, step the controller, command the
    servos, run the physics substeps, then end_period (and the Trajectory row if recording)."""
    cpg = pl.sim.cpg
    sensors = read_sensors(pl, w.data)
    z, q, bad = controller_step(pl.rhs, params, w.z, k, sensors, pl.leg_range, cpg)
    # what the programs read this period (recomputed only when recording; XLA shares it)
    inputs = program_inputs(w.z, k, sensors, cpg)[:, 0] if pl.record else None
    d = w.data.replace(ctrl=w.data.ctrl.at[pl.leg_ctrl].set(q.ravel()))
    d, stats, touched = substeps(pl, d, terrain)
    w = end_period(pl, d, d0, w, z, bad, terrain, max_forward, touched)
    return w, (period_record(pl, w, inputs, stats, terrain) if pl.record else None)


def robust_programs(
    pl: Plant, params, z: jax.Array, k, raw: jax.Array, p: Perturbation
) -> tuple[jax.Array, ...]:
    """The controller's half of robust_period: (z, q, bad, arrival) from the raw_sensors
    `raw` read at the period's start, with the period's noise and command delay drawn."""
    arrival, accel_noise, gyro_noise = period_draws(p, k, pl.m.opt.timestep, pl.n_sub)
    sensors = sensors_from(pl, raw, (accel_noise, gyro_noise, p))
    z, q, bad = controller_step(pl.rhs, params, z, k, sensors, pl.leg_range, pl.sim.cpg)
    return z, q, bad, arrival


def robust_physics(
    pl: Plant, terrain, model: mjx.Model, d: mjx.Data, q, arrival, k, p: Perturbation
) -> tuple[mjx.Data, jax.Array]:
    """The physics' half of robust_period: the push, the command arriving `arrival` physics
    steps into the period, the substeps in the world's own model. Returns the state and
    substeps' leg-contact flag."""
    d = d.replace(qvel=kick(d.qvel, p, k))

    def command(dd: mjx.Data, i: jax.Array) -> mjx.Data:
        # the new command reaches the servos `arrival` physics steps into the period
        cmd = jnp.where(i >= arrival, q.ravel(), dd.ctrl[pl.leg_ctrl])
        return dd.replace(ctrl=dd.ctrl.at[pl.leg_ctrl].set(cmd))

    quiet = model  # the world's own options, with the sensors off unless sensors_each_substep
    if pl.mx_quiet is not pl.mx:
        quiet = model.replace(opt=model.opt.replace(disableflags=pl.mx_quiet.opt.disableflags))
    d, _, touched = substeps(pl, d, terrain, command, (model, quiet))
    return d.replace(ctrl=d.ctrl.at[pl.leg_ctrl].set(q.ravel())), touched  # arrived by now


def robust_period(
    pl: Plant, params, terrain, max_forward, model: mjx.Model, w: _World, k, p: Perturbation
) -> tuple[_World, None]:
    """control_period in a perturbed world (mjxgp.sim.randomise gives the semantics)."""
    z, q, bad, arrival = robust_programs(pl, params, w.z, k, raw_sensors(pl, w.data), p)
    d, touched = robust_physics(pl, terrain, model, w.data, q, arrival, k, p)
    return end_period(pl, d, w.start, w, z, bad, terrain, max_forward, touched), None


def world_start(pl: Plant, model: mjx.Model, d: mjx.Data, pose: jax.Array, terrain) -> mjx.Data:
    """physics.initial_data in a perturbed world: posture offset by `pose`, resting 1 mm
    above the ground, every derived quantity computed in the world's own model."""
    qpos = d.qpos.at[pl.leg_qpos].add(pose.ravel())
    d = mjx.kinematics(model, d.replace(qpos=qpos))
    lowest = jnp.min(d.geom_xpos[pl.spheres, 2] - pl.radius)
    lift = height(jnp.float32(0.0), terrain) + 0.001 - lowest
    # the planes go under the lifted spheres; one forward then computes everything
    d = place(pl, d.replace(geom_xpos=d.geom_xpos.at[:, 2].add(lift)), terrain)
    return mjx.forward(model, d.replace(qpos=qpos.at[2].add(lift)))


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Stages:
    """A scenario as the evaluation loop reads it: data, an argument of the compiled
    evaluation, so that scenarios of one shape (stage count and duration) share one compile."""

    start: mjx.Data  # [S, ...] each stage's start state, on its terrain
    terrains: jax.Array  # int32[S] terrain ids
    max_forward: np.float32  # m: a stage stops early there (inf: never)
    c_fall: np.float32  # eq. 8's penalty coefficients
    c_nan: np.float32


def make_stages(pl: Plant, scenario: Scenario) -> Stages:
    """The Stages of `scenario` for the robot of `pl`."""
    m, cpg = pl.m, pl.sim.cpg
    starts = [mjx.put_data(m, initial_data(m, t, cpg)) for t in scenario.terrains]
    limit = np.inf if scenario.max_forward_m is None else scenario.max_forward_m
    # host (numpy) arrays: committed to no device, so a sharded evaluation places them itself
    return Stages(
        start=jax.tree.map(lambda *xs: np.stack(xs), *starts),  # [S, ...]
        terrains=np.asarray([terrain_id(t) for t in scenario.terrains], np.int32),
        max_forward=np.float32(limit),
        c_fall=np.float32(scenario.c_fall),
        c_nan=np.float32(scenario.c_nan),
    )


@dataclasses.dataclass(frozen=True, eq=False)  # hashed by identity, as a function is
class Evaluator:
    """make_evaluator's result: ``evaluator(params, key=None) -> EvalResult`` on its
    scenario. ``on(other)`` is the same compiled evaluation on another scenario of the same
    shape (stage count and duration): terrains, early stop and eq. 8's coefficients are
    data, so it compiles nothing new."""

    scenario: Scenario
    stages: Stages
    plant: Plant
    # core(params, stages, key) -> EvalResult, jitted
    core: Callable[[Any, Stages, Any], EvalResult]

    def __call__(self, params: Any, key: Any = None) -> EvalResult:
        return self.core(params, self.stages, key)

    def on(self, scenario: Scenario) -> Evaluator:
        """The evaluator of `scenario`, sharing this one's compiled evaluation."""
        periods = self.plant.sim.cpg.periods  # the loop's length, fixed when compiled
        if (scenario.n_stages, periods(scenario.duration_s)) != (
            self.scenario.n_stages,
            periods(self.scenario.duration_s),
        ):
            raise ValueError(
                f"Evaluator.on: {scenario.n_stages} stage(s) of {scenario.duration_s:g} s "
                f"do not fit an evaluator compiled for {self.scenario.n_stages} of "
                f"{self.scenario.duration_s:g} s"
            )
        return dataclasses.replace(
            self, scenario=scenario, stages=make_stages(self.plant, scenario)
        )


def world_sharding(devices: Sequence[jax.Device]) -> Callable[[Any], Any]:
    """`shard(tree)`: constrain a tree's leading (individual) axis to be split over `devices`;
    the identity on one device."""
    mesh = jax.sharding.Mesh(np.array(devices), ("worlds",))
    by_world = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("worlds"))

    def shard(tree: Any) -> Any:
        if len(devices) == 1:
            return tree
        return jax.lax.with_sharding_constraint(tree, by_world)

    return shard


def pad_individuals(tree: Any, n_devices: int) -> Any:
    """`tree` (leading axis N) with its last individual repeated up to a multiple of
    `n_devices`, so every device gets as many worlds; the copies are dropped from results."""
    n_real = jax.tree.leaves(tree)[0].shape[0]
    pad = -n_real % n_devices
    if not pad:
        return tree
    return jax.tree.map(lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]), tree)


def padded(
    params: Any, prepare: Callable[[Any], Any] | None, shard: Callable[[Any], Any], n_devices: int
) -> tuple[Any, int, int]:
    """(params padded to whole shards (pad_individuals), prepared and sharded; the count of
    real individuals; the padded count)."""
    n_real = jax.tree.leaves(params)[0].shape[0]
    params = pad_individuals(params, n_devices)
    n = jax.tree.leaves(params)[0].shape[0]
    return shard(params if prepare is None else prepare(params)), n_real, n


def fresh_worlds(data: mjx.Data, batch: tuple[int, ...], cpg: Any, per_stage: bool) -> _World:
    """Worlds [*batch] at their start: the initial posture, nothing moved, fallen or invalid.

    `per_stage`: `data` holds one start state per stage ([S, ...]), shared by the individuals
    (batch = (N, S)); otherwise every world's own ([*batch, ...], sim.robust), kept as its
    `start`."""
    z0 = initial_z(cpg)
    if per_stage:
        data = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch[0], *a.shape)), data)
    return _World(
        data=data,
        z=jnp.broadcast_to(z0, (*batch, *z0.shape)),
        disp=jnp.zeros((*batch, 2)),
        done=jnp.zeros(batch, bool),
        fell=jnp.zeros(batch, bool),
        invalid=jnp.zeros(batch, bool),
        start=None if per_stage else data,
    )


def nominal_result(
    w: _World, rec: tuple | None, n_real: int, stages: Stages, record: bool
) -> EvalResult:
    """The EvalResult of worlds [N + pad, S] after the last period (rec: the scanned
    Trajectory rows [T, N + pad, S, ...] when recording); padding dropped."""
    w = jax.tree.map(lambda a: a[:n_real], w)
    forward, lateral = w.disp[..., 0], w.disp[..., 1]
    invalid = jnp.any(w.invalid, axis=-1)
    traj = None
    if record:
        # scan stacks time first: [T, N, S, ...] -> [N, S, T, ...]
        traj = Trajectory(*(jnp.moveaxis(r[:, :n_real], 0, 2) for r in rec))
    return EvalResult(
        fitness=fitness(forward, lateral, w.fell, invalid, stages.c_fall, stages.c_nan),
        forward=forward,
        lateral=lateral,
        fell=w.fell,
        invalid=invalid,
        trajectory=traj,
    )


def robust_result(w: _World, n_real: int, stages: Stages, robust: RobustConfig) -> EvalResult:
    """The EvalResult of perturbed worlds [N + pad, S, k] after the last period: eq. 8 per
    world column, aggregated over the k columns (randomise.aggregate); padding dropped."""
    s, k = stages.terrains.shape[0], robust.k
    w = jax.tree.map(lambda a: a[:n_real], dataclasses.replace(w, data=None, start=None))
    forward, lateral, fell = w.disp[..., 0], w.disp[..., 1], w.fell  # [N, S, k]
    invalid = jnp.any(w.invalid, axis=1)  # [N, k]: v_nan of a column is any stage's
    columns = lambda x: jnp.swapaxes(x, 1, 2).reshape(n_real * k, s)  # noqa: E731
    f = fitness(
        columns(forward),
        columns(lateral),
        columns(fell),
        invalid.reshape(-1),
        stages.c_fall,
        stages.c_nan,
    ).reshape(n_real, k)
    fit, rep = aggregate(f, robust.aggregate, robust.quantile)
    pick = lambda x: jnp.take_along_axis(x, rep[:, None, None], 2)[:, :, 0]  # noqa: E731
    return EvalResult(
        fitness=fit,
        forward=pick(forward),
        lateral=pick(lateral),
        fell=pick(fell),
        invalid=jnp.take_along_axis(invalid, rep[:, None], 1)[:, 0],
        worlds=Worlds(f, forward, lateral, fell, invalid, rep),
    )


def make_evaluator(
    scenario: Scenario,
    sim: SimConfig | None = None,
    *,
    feedback: bool = True,
    record: bool = False,
    rhs: RightHandSide | None = None,
    prepare: Callable[[Any], Any] | None = None,
    gp: GPConfig | None = None,
    devices: Sequence[jax.Device] | None = None,
) -> Evaluator:
    """Build the jitted population evaluation for a scenario.

    The returned Evaluator `evaluate(params, key=None)` takes the individuals' parameters with
    a leading axis N and returns an EvalResult. With sim.robust enabled (and `record` off:
    recording replays the unperturbed world) `key` is required: uint32[N, 2] (one per
    individual), uint32[2] (one for all), or a Perturbation[N, S, k] given outright; world
    (s, j) of individual i is drawn from fold_in(fold_in(key_i, s), j). Disabled, `key` is
    ignored. By default the controller is the GP interpreter (`gp` settings): the
    parameters are Programs[N, 4, L], lowered once per call. Any other right-hand side
    `rhs(params_i, inputs)` may be given (mjxgp.sim.cpg), with an optional `prepare(params)`
    applied once to the whole batch before the loop. `feedback=False` replaces
    every sensor input by zero (the paper's disabled-feedback test). `record=True` adds the
    trajectories; with it off, nothing is stacked over time. `evaluate.on(other)` evaluates
    another scenario of the same stage count and duration with the same compiled program.

    The worlds are sharded over `devices` (default: every local device) along the individual
    axis, padded to a multiple of the device count; each world's arithmetic is unchanged, so
    results equal a single device's. The function also works inside an outer jit.
    """
    sim = sim or SimConfig()
    robust = sim.robust if not record else RobustConfig()
    if rhs is None:
        rhs, prepare = functools.partial(lowered_rhs, cfg=gp or GPConfig()), lower
    pl = make_plant(sim, feedback, record, rhs)
    devices = list(devices) if devices is not None else jax.local_devices()
    build = robust_evaluator if robust.enabled else nominal_evaluator
    if sim.compact_levels and not robust.enabled and not record:
        build = functools.partial(compacting_evaluator, levels=sim.compact_levels)
    # (robust_evaluator reads sim.compact_levels itself; recording replays every world whole)
    core = build(
        pl,
        sim.cpg.periods(scenario.duration_s),
        scenario.n_stages,
        prepare,
        world_sharding(devices),
        len(devices),
    )
    return Evaluator(scenario=scenario, stages=make_stages(pl, scenario), plant=pl, core=core)


def nominal_evaluator(
    pl: Plant,
    steps: int,
    n_stages: int,
    prepare: Callable[[Any], Any] | None,
    shard: Callable[[Any], Any],
    n_devices: int,
) -> Callable[..., EvalResult]:
    """make_evaluator's evaluation without sim.robust: worlds [N, S], one model; `steps`
    control periods per stage."""
    # worlds: [N individuals, S stages]; params are shared by the stages of an individual
    over_stages = jax.vmap(
        functools.partial(control_period, pl), in_axes=(None, 0, None, 0, 0, None)
    )
    over_worlds = jax.vmap(over_stages, in_axes=(0, None, None, None, 0, None))

    @jax.jit
    def evaluate(params: Any, stages: Stages, key: Any = None) -> EvalResult:
        del key  # one deterministic world per individual and stage
        params, n_real, n = padded(params, prepare, shard, n_devices)
        world = fresh_worlds(stages.start, (n, n_stages), pl.sim.cpg, per_stage=True)

        def body(w, k):
            w, rec = over_worlds(params, stages.terrains, stages.max_forward, stages.start, w, k)
            return shard(w), rec

        w, rec = jax.lax.scan(body, shard(world), jnp.arange(steps))
        return nominal_result(w, rec, n_real, stages, pl.record)

    return evaluate


def capacities(n_worlds: int, levels: int, n_devices: int) -> list[int]:
    """The physics batch sizes of compacted_loop: all worlds, then halved `levels`
    times (rounded up to a multiple of the device count, no smaller than it), then 0."""
    sizes = [n_worlds]
    for _ in range(levels):
        half = -(-sizes[-1] // 2 // n_devices) * n_devices
        if half < n_devices or half >= sizes[-1]:
            break
        sizes.append(half)
    return [*sizes, 0]


def until_fits(steps: int, smaller: int | None) -> Callable[[tuple], jax.Array]:
    """compacted_loop's condition at a capacity: periods left, and the live worlds not yet
    within the `smaller` one (None: the last)."""
    if smaller is None:
        return lambda carry: carry[0] < steps
    return lambda carry: (carry[0] < steps) & (jnp.sum(~carry[1].done) > smaller)


def compact_slots(carry: tuple, size: int, shard: Callable[[Any], Any]) -> tuple:
    """compacted_loop's slots cut to `size`, their live worlds first (all of them fit)."""
    k, full, raw, slots, data, starts, inputs = carry
    keep = jnp.argsort(full.done[slots], stable=True)[:size]
    pick = lambda a: shard(a[keep])  # noqa: E731
    per_slot = jax.tree.map(pick, (data, starts, inputs))
    return k, full, raw, slots[keep], *per_slot


def compacted_loop(
    pl: Plant,
    steps: int,
    levels: int,
    n_devices: int,
    shard: Callable[[Any], Any],
    full: _World,
    d0: mjx.Data,
    terrains: jax.Array,
    fixed: Any,
    max_forward: Any,
    programs: Callable[..., tuple],
    physics: Callable[..., tuple[mjx.Data, jax.Array]],
) -> tuple[_World, jax.Array]:
    """The period loop of a compacting evaluation (sim.compact_levels) over B flat worlds.

    `full` holds every world's state outside the physics ([B, ...], no data), `d0` each
    world's start state, `terrains` its terrain id and `fixed` what else its physics reads
    ([B, ...]). The physics runs on `slots`, world indices holding every live one, with the
    worlds' state, start, terrain and `fixed` gathered for them. Each period
    `programs(k, z, raw)` gives (z, q, bad, extra) for all worlds from their raw_sensors as
    last read, and `physics(fixed, d, terrain, q, extra, k)` a slot's state after its
    substeps and their leg-contact flag; end_period (v_nan from the physics only) follows,
    and what a finished world's slot gives is dropped. The slots go through the capacities,
    moving on as soon as the live worlds fit the next (the last, 0: no physics). Returns
    (`full` at the end, the share of world-periods the physics ran)."""

    def slot_period(inputs, d, start, w, q, extra, k):
        terrain, own = inputs
        d, touched = physics(own, d, terrain, q, extra, k)
        w = end_period(pl, d, start, w, w.z, jnp.bool_(False), terrain, max_forward, touched)
        return w, raw_sensors(pl, w.data)

    on_slots = jax.vmap(slot_period, in_axes=(0, 0, 0, 0, 0, 0, None))
    b = full.done.shape[0]
    raw = jax.vmap(functools.partial(raw_sensors, pl))(d0)
    sizes = capacities(b, levels, n_devices)

    def period(carry):
        k, full, raw, slots, data, starts, inputs = carry
        z, q, bad, extra = programs(k, full.z, raw)
        counted = bad if pl.sim.nan_after_end else bad & ~full.done  # as end_period counts
        full = dataclasses.replace(full, z=z, invalid=full.invalid | counted)
        if slots.shape[0]:
            at = lambda a: a[slots]  # noqa: E731
            live = ~full.done[slots]
            w, seen = on_slots(
                inputs,
                data,
                starts,
                dataclasses.replace(jax.tree.map(at, full), data=data),
                q[slots],
                jax.tree.map(at, extra),
                k,
            )
            keep = lambda new, old: jnp.where(  # noqa: E731
                live.reshape(-1, *[1] * (new.ndim - 1)), new, old[slots]
            )
            full = dataclasses.replace(
                full,
                **{
                    f: getattr(full, f).at[slots].set(keep(getattr(w, f), getattr(full, f)))
                    for f in ("disp", "done", "fell", "invalid")
                },
            )
            raw = raw.at[slots].set(keep(seen, raw))
            data = shard(w.data)
        return k + 1, full, raw, slots, data, starts, inputs

    carry = (jnp.int32(0), full, raw, jnp.arange(b), d0, d0, (terrains, fixed))
    simulated = jnp.float32(0.0)  # world-periods the physics ran
    for size, smaller in zip(sizes, [*sizes[1:], None], strict=True):
        if size < carry[3].shape[0]:
            carry = compact_slots(carry, size, shard)
        began = carry[0]
        carry = jax.lax.while_loop(until_fits(steps, smaller), period, carry)
        simulated += size * (carry[0] - began).astype(jnp.float32)
    return carry[1], simulated / (b * steps)


def flat_worlds(w: _World, batch: int) -> tuple[_World, mjx.Data]:
    """(`w` [*shape, ...] flattened to [batch, ...] without its data, its data flattened)."""
    flat = lambda a: a.reshape(batch, *a.shape[w.done.ndim :])  # noqa: E731
    return dataclasses.replace(jax.tree.map(flat, w), data=None, start=None), jax.tree.map(
        flat, w.data
    )


def compacting_evaluator(
    pl: Plant,
    steps: int,
    n_stages: int,
    prepare: Callable[[Any], Any] | None,
    shard: Callable[[Any], Any],
    n_devices: int,
    levels: int,
) -> Callable[..., EvalResult]:
    """nominal_evaluator that stops simulating finished worlds (sim.compact_levels,
    compacted_loop): the programs run every period on all worlds [N, S], the physics on
    slots holding the live ones. A finished world's displacement and fall are frozen as in
    nominal_evaluator, and its v_nan too (by default, sim.nan_after_end off), so the outcomes
    are nominal_evaluator's. With sim.nan_after_end its programs' v_nan counts to the stage's
    end as there, but they read the sensors of the period the world finished, and a physics
    blow-up after the end counts for nothing (nominal_evaluator's counts it)."""
    cpg = pl.sim.cpg
    over_worlds = jax.vmap(  # over individuals, then stages
        jax.vmap(
            lambda p, z, k, raw: controller_step(
                pl.rhs, p, z, k, sensors_from(pl, raw), pl.leg_range, cpg
            ),
            in_axes=(None, 0, None, 0),
        ),
        in_axes=(0, 0, None, 0),
    )

    @jax.jit
    def evaluate(params: Any, stages: Stages, key: Any = None) -> EvalResult:
        del key  # one deterministic world per individual and stage
        params, n_real, n = padded(params, prepare, shard, n_devices)
        b = n * n_stages

        def physics(_, d, terrain, q, __, k):
            d = d.replace(ctrl=d.ctrl.at[pl.leg_ctrl].set(q.ravel()))
            d, _, touched = substeps(pl, d, terrain)
            return d, touched

        def programs(k, z, raw):
            shaped = lambda a: a.reshape(n, n_stages, *a.shape[1:])  # noqa: E731
            z, q, bad = over_worlds(params, shaped(z), k, shaped(raw))
            return z.reshape(b, 2, 4), q.reshape(b, 2, 6), bad.reshape(b), None

        full, start = flat_worlds(fresh_worlds(stages.start, (n, n_stages), cpg, True), b)
        terrains = jnp.tile(stages.terrains, n)  # world n * S + s is on stage s's terrain
        full, simulated = compacted_loop(
            pl,
            steps,
            levels,
            n_devices,
            shard,
            full,
            start,
            terrains,
            None,
            stages.max_forward,
            programs,
            physics,
        )
        shaped = jax.tree.map(lambda a: a.reshape(n, n_stages, *a.shape[1:]), full)
        result = nominal_result(shaped, None, n_real, stages, False)
        return dataclasses.replace(result, simulated=simulated)

    return evaluate


def robust_compacted(
    pl: Plant,
    steps: int,
    levels: int,
    shard: Callable[[Any], Any],
    n_devices: int,
    params: Any,
    pert: Perturbation,
    stages: Stages,
    model: mjx.Model,
    world: _World,
) -> tuple[_World, jax.Array]:
    """robust_evaluator's worlds [N, S, k] (`model` with their own fields) through
    compacted_loop (sim.compact_levels), flattened: (the worlds [N * S * k], the share of
    world-periods simulated)."""
    n, s, k = world.done.shape
    b = n * s * k
    flat = lambda a: a.reshape(b, *a.shape[3:])  # noqa: E731
    full, start = flat_worlds(world, b)
    fields = jax.tree.map(flat, {f: getattr(model, f) for f in MODEL_FIELDS})
    terrains = jnp.broadcast_to(stages.terrains[None, :, None], (n, s, k)).reshape(b)
    over_programs = jax.vmap(  # individuals, stages, worlds
        jax.vmap(
            jax.vmap(functools.partial(robust_programs, pl), in_axes=(None, 0, None, 0, 0)),
            in_axes=(None, 0, None, 0, 0),
        ),
        in_axes=(0, 0, None, 0, 0),
    )

    def programs(t, z, raw):
        shaped = lambda a: a.reshape(n, s, k, *a.shape[1:])  # noqa: E731
        z, q, bad, arrival = over_programs(params, shaped(z), t, shaped(raw), pert)
        return z.reshape(b, 2, 4), q.reshape(b, 2, 6), bad.reshape(b), arrival.reshape(b)

    def physics(own, d, terrain, q, arrival, t):
        fields, p = own
        return robust_physics(pl, terrain, pl.mx.tree_replace(fields), d, q, arrival, t, p)

    return compacted_loop(
        pl,
        steps,
        levels,
        n_devices,
        shard,
        full,
        start,
        terrains,
        (fields, jax.tree.map(flat, pert)),
        stages.max_forward,
        programs,
        physics,
    )


def robust_evaluator(
    pl: Plant,
    steps: int,
    n_stages: int,
    prepare: Callable[[Any], Any] | None,
    shard: Callable[[Any], Any],
    n_devices: int,
) -> Callable[..., EvalResult]:
    """make_evaluator's evaluation with sim.robust: worlds [N, S, k], each its own model."""
    mx, nom, robust, cpg = pl.mx, nominal(pl.m, pl.idx), pl.sim.robust, pl.sim.cpg
    s, k = n_stages, robust.k
    # the randomised fields are batched per world (in_axes 0), the rest of the model shared
    axes = jax.tree.map(lambda _: None, mx).tree_replace({f: 0 for f in MODEL_FIELDS})
    base = {f: getattr(mx, f) for f in MODEL_FIELDS}
    period, start_of = functools.partial(robust_period, pl), functools.partial(world_start, pl)
    over_k = jax.vmap(period, in_axes=(None, None, None, axes, 0, None, 0))
    over_s = jax.vmap(over_k, in_axes=(None, 0, None, axes, 0, None, 0))
    over_n = jax.vmap(over_s, in_axes=(0, None, None, axes, 0, None, 0))
    starts = jax.vmap(  # [N, S, k]: stages read their own start and terrain
        jax.vmap(jax.vmap(start_of, in_axes=(axes, None, 0, None)), in_axes=(axes, 0, 0, 0)),
        in_axes=(axes, None, 0, None),
    )
    per_world = jax.vmap(jax.vmap(jax.vmap(lambda p: model_fields(jnp, base, p, nom))))

    levels = pl.sim.compact_levels

    @jax.jit
    def draw(keys: jax.Array) -> Perturbation:
        return draw_worlds(keys, s, robust, nom, cpg.control_dt, steps)

    def evaluate(params: Any, stages: Stages, key: Any = None) -> EvalResult:
        """Drawn worlds and given ones share one compiled evaluation (`run`)."""
        if key is None:
            raise ValueError("sim.robust.enabled: the evaluation needs a key (or perturbations)")
        if isinstance(key, Perturbation):
            return run(params, key, stages)
        n_real = jax.tree.leaves(params)[0].shape[0]
        key = jnp.asarray(key)
        keys = jnp.broadcast_to(key, (n_real, 2)) if key.ndim == 1 else key
        return run(params, draw(keys), stages)

    @jax.jit
    def run(params: Any, pert: Perturbation, stages: Stages) -> EvalResult:
        params, n_real, n = padded(params, prepare, shard, n_devices)
        pert = shard(pad_individuals(pert, n_devices))
        model = mx.tree_replace(shard(per_world(pert)))
        d0 = shard(starts(model, stages.start, pert.pose, stages.terrains))
        world = fresh_worlds(d0, (n, s, k), cpg, per_stage=False)
        if levels:
            full, simulated = robust_compacted(
                pl, steps, levels, shard, n_devices, params, pert, stages, model, world
            )
            shaped = jax.tree.map(lambda a: a.reshape(n, s, k, *a.shape[1:]), full)
            result = robust_result(shaped, n_real, stages, robust)
            return dataclasses.replace(result, simulated=simulated)

        def body(w, t):
            w, _ = over_n(params, stages.terrains, stages.max_forward, model, w, t, pert)
            return shard(w), None

        w, _ = jax.lax.scan(body, shard(world), jnp.arange(steps))
        return robust_result(w, n_real, stages, robust)

    return evaluate
