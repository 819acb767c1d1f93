"""The batched MJX evaluation: a whole population on every stage of a scenario, in one loop.

All individuals and all stages advance together: one lax.scan over control periods, each
period vmapped over worlds (individuals x stages) and holding an inner scan over the physics
substeps. There is no Python loop over individuals, stages or steps.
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
from mujoco import mjx

from mjxgp.gp import GPConfig, Lowered, Programs, evaluate_batch, evaluate_lowered, lower
from mjxgp.sim.cpg import (
    RightHandSide,
    controller_step,
    initial_z,
    normalise_sensors,
    program_inputs,
)
from mjxgp.sim.fitness import fitness
from mjxgp.sim.model import RobotIndex, leg_leg, robot_index
from mjxgp.sim.physics import TORQUE_LIMIT_SHARE, SimConfig, build_model, fallen, initial_data
from mjxgp.sim.scenario import Scenario
from mjxgp.sim.terrain import contact_planes, terrain_id


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Trajectory:
    """Per control period, recorded only when asked. Shapes [N, S, T, ...]; metres, radians,
    seconds, N and N m. Quantities marked "over the period" are reduced over its physics steps.
    """

    com: jax.Array  # f32[N, S, T, 3] whole-robot centre of mass
    feet: jax.Array  # f32[N, S, T, 2, 3] foot body origins (left, right)
    feet_yaw: jax.Array  # f32[N, S, T, 2] foot heading about +z (rad)
    touch: jax.Array  # bool[N, S, T, 2]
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
class EvalResult:
    """Per individual and stage. Displacements are the torso's, from the stage's start (m)."""

    fitness: jax.Array  # f32[N], eq. 8
    forward: jax.Array  # f32[N, S]
    lateral: jax.Array  # f32[N, S]
    fell: jax.Array  # bool[N, S] v_fall
    invalid: jax.Array  # bool[N] v_nan: impossible joint position or non-finite state
    trajectory: Trajectory | None = None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class _World:
    data: mjx.Data
    z: jax.Array  # f32[2, 4]
    disp: jax.Array  # f32[2] frozen at a fall or an early stop
    done: jax.Array  # bool
    fell: jax.Array  # bool
    invalid: jax.Array  # bool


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
) -> Callable[[Any], EvalResult]:
    """Build the jitted population evaluation for a scenario.

    The returned function takes the individuals' parameters with a leading axis N and returns
    an EvalResult. By default the controller is the GP interpreter (`gp` settings): the
    parameters are Programs[N, 4, L], lowered once per call. Any other right-hand side
    `rhs(params_i, inputs)` may be given (mjxgp.sim.cpg), with an optional `prepare(params)`
    applied once to the whole batch before the loop. `feedback=False` replaces
    every sensor input by zero (the paper's disabled-feedback test). `record=True` adds the
    trajectories; with it off, nothing is stacked over time.

    The worlds are sharded over `devices` (default: every local device) along the individual
    axis, padded to a multiple of the device count; each world's arithmetic is unchanged, so
    results equal a single device's. The function also works inside an outer jit.
    """
    sim = sim or SimConfig()
    if rhs is None:
        rhs, prepare = functools.partial(lowered_rhs, cfg=gp or GPConfig()), lower
    m = build_model(sim)
    mx = mjx.put_model(m)
    idx = robot_index(m)
    cpg = sim.cpg
    n_sub = sim.n_substeps(m)
    steps = round(scenario.duration_s / cpg.control_dt)
    terrains = jnp.asarray([terrain_id(t) for t in scenario.terrains], jnp.int32)
    starts = [mjx.put_data(m, initial_data(m, t, cpg)) for t in scenario.terrains]
    start = jax.tree.map(lambda *xs: jnp.stack(xs), *starts)  # [S, ...]
    leg_range = jnp.asarray(idx.leg_range, jnp.float32)
    leg_ctrl = jnp.asarray(idx.leg_ctrl.ravel())
    spheres, mocap = jnp.asarray(idx.sphere_geoms), jnp.asarray(idx.sphere_mocap)
    max_forward = np.inf if scenario.max_forward_m is None else scenario.max_forward_m
    torso, feet = idx.torso_body, jnp.asarray(idx.foot_bodies)
    leg_dof = jnp.asarray(idx.leg_dof.ravel())
    contact_rows = normal_rows(mx, mjx.make_data(m))

    def physics_step(d: mjx.Data, terrain: jax.Array) -> mjx.Data:
        pos, quat = contact_planes(d.geom_xpos[spheres], terrain)
        d = d.replace(
            mocap_pos=d.mocap_pos.at[mocap].set(pos), mocap_quat=d.mocap_quat.at[mocap].set(quat)
        )
        return mjx.step(mx, d)

    def servo_stats(d: mjx.Data) -> tuple[jax.Array, ...]:
        """What a physics step says of the robot's plausibility (see Trajectory)."""
        force = leg_contact_force(d, idx, contact_rows)
        speed = jnp.abs(d.qvel[leg_dof])
        at_torque = jnp.abs(d.actuator_force[leg_ctrl]) >= TORQUE_LIMIT_SHARE * idx.torque_limit
        at_speed = speed >= idx.speed_limit
        return force, jnp.mean(at_torque), jnp.mean(at_speed), speed.reshape(2, 6)

    def substep(dd: mjx.Data, terrain: jax.Array):
        dd = physics_step(dd, terrain)
        return dd, (servo_stats(dd) if record else None)

    def control_period(params, terrain, d0, w: _World, k):
        d = w.data
        sensors = normalise_sensors(
            d.sensordata[idx.accel_adr : idx.accel_adr + 3],
            d.sensordata[idx.gyro_adr : idx.gyro_adr + 3],
            d.sensordata[idx.touch_adr],
            cpg,
        )
        sensors = sensors if feedback else jnp.zeros_like(sensors)
        z, q, bad = controller_step(rhs, params, w.z, k, sensors, leg_range, cpg)
        # what the programs read this period (recomputed only when recording; XLA shares it)
        inputs = program_inputs(w.z, k, sensors, cpg)[:, 0] if record else None
        d = d.replace(ctrl=d.ctrl.at[leg_ctrl].set(q.ravel()))
        d, stats = jax.lax.scan(
            lambda dd, _: substep(dd, terrain), d, None, n_sub, unroll=sim.substep_unroll
        )
        finite = jnp.all(jnp.isfinite(d.qpos)) & jnp.all(jnp.isfinite(d.qvel))
        # a world whose physics blew up restarts from its start state, so no NaN spreads
        d = jax.tree.map(lambda a, b: jnp.where(finite, a, b), d, d0)
        pos = d.xpos[torso]
        disp_now = pos[:2] - d0.xpos[torso, :2]
        fell_now = fallen(pos, d.xmat[torso, 2, 2], terrain, sim) & finite
        live = ~w.done
        disp = jnp.where(live & finite, disp_now, w.disp)
        done = w.done | ~finite | fell_now | (disp[0] >= max_forward)
        w = _World(
            data=d,
            z=z,
            disp=disp,
            done=done,
            fell=w.fell | (live & fell_now),
            invalid=w.invalid | bad | ~finite,
        )
        if not record:
            return w, None
        xmat = d.xmat[feet]
        force, torque_share, speed_share, speed = stats
        rec = (
            d.subtree_com[torso],
            d.xpos[feet],
            jnp.arctan2(xmat[:, 1, 0], xmat[:, 0, 0]),
            d.sensordata[idx.touch_adr] > cpg.touch_threshold,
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
        return w, rec

    # worlds: [N individuals, S stages]; params are shared by the stages of an individual
    over_stages = jax.vmap(control_period, in_axes=(None, 0, 0, 0, None))
    over_worlds = jax.vmap(over_stages, in_axes=(0, None, None, 0, None))

    devices = list(devices) if devices is not None else jax.local_devices()
    mesh = jax.sharding.Mesh(np.array(devices), ("worlds",))
    by_world = jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("worlds"))

    def shard(tree: Any) -> Any:
        if len(devices) == 1:
            return tree
        return jax.lax.with_sharding_constraint(tree, by_world)

    @jax.jit
    def evaluate(params: Any) -> EvalResult:
        n_real = jax.tree.leaves(params)[0].shape[0]
        pad = -n_real % len(devices)
        if pad:  # repeat the last individual; its copies are dropped below
            params = jax.tree.map(
                lambda a: jnp.concatenate([a, jnp.repeat(a[-1:], pad, 0)]), params
            )
        params = shard(params if prepare is None else prepare(params))
        n = n_real + pad
        s = scenario.n_stages
        z0 = initial_z(cpg)
        world = _World(
            data=jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), start),
            z=jnp.broadcast_to(z0, (n, s, *z0.shape)),
            disp=jnp.zeros((n, s, 2)),
            done=jnp.zeros((n, s), bool),
            fell=jnp.zeros((n, s), bool),
            invalid=jnp.zeros((n, s), bool),
        )

        def body(w, k):
            w, rec = over_worlds(params, terrains, start, w, k)
            return shard(w), rec

        w, rec = jax.lax.scan(body, shard(world), jnp.arange(steps))
        w = jax.tree.map(lambda a: a[:n_real], w)
        forward, lateral = w.disp[..., 0], w.disp[..., 1]
        invalid = jnp.any(w.invalid, axis=-1)
        traj = None
        if record:
            # scan stacks time first: [T, N, S, ...] -> [N, S, T, ...]
            traj = Trajectory(*(jnp.moveaxis(r[:, :n_real], 0, 2) for r in rec))
        return EvalResult(
            fitness=fitness(forward, lateral, w.fell, invalid, scenario.c_fall, scenario.c_nan),
            forward=forward,
            lateral=lateral,
            fell=w.fell,
            invalid=invalid,
            trajectory=traj,
        )

    return evaluate
