"""The controller without physics: the CPG and programs integrated over a stage.

Used to check an individual's feasibility before any simulation (the paper checks its initial
individuals for impossible joint positions) and to precompute the servo commands of open-loop
programs for MuJoCo C's batched rollout.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxgp.gp import GPConfig, Programs, evaluate_lowered, lower
from mjxgp.sim.cpg import (
    CPGConfig,
    RightHandSide,
    commanded,
    controller_step,
    initial_z,
    out_of_range,
    program_inputs,
)
from mjxgp.sim.model import robot_index
from mjxgp.sim.physics import SimConfig, build_model
from mjxgp.sim.scenario import Scenario


def standing_sensors(cpg: CPGConfig) -> jax.Array:
    """f32[8]: normalised sensor readings of the robot standing still on both feet (gravity
    on the accelerometer's +z, no rotation, both feet touching)."""
    return jnp.asarray([0.0, 0.0, 9.81 / cpg.accel_range, 0.0, 0.0, 0.0, 1.0, 1.0], jnp.float32)


def command_sequence(
    rhs: RightHandSide,
    params: Any,
    steps: int,
    leg_range: jax.Array,
    cpg: CPGConfig,
    sensors: jax.Array,
) -> tuple[jax.Array, jax.Array]:
    """(q f32[steps, 2, 6] servo commands, impossible bool[steps]) of one individual whose
    sensors read `sensors` f32[8] throughout; control steps 0 .. steps - 1."""

    def body(z: jax.Array, k: jax.Array) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
        z, q, bad = controller_step(rhs, params, z, k, sensors, leg_range, cpg)
        return z, (q, bad)

    return jax.lax.scan(body, initial_z(cpg), jnp.arange(steps, dtype=jnp.int32))[1]


def program_feasibility(
    rhs: RightHandSide,
    params: Any,
    steps: int,
    leg_range: jax.Array,
    cpg: CPGConfig,
    sensors: jax.Array,
) -> jax.Array:
    """bool[4]: which of an individual's four motor programs (PROGRAM_NAMES order: hip roll,
    hip yaw, hip pitch, knee) keep their joints finite and in range for `steps` control periods
    without physics (sensors fixed at `sensors` f32[8]). All four True is exactly
    controller_step's "no v_nan" over the stage.

    Each program integrates its own z alone, so its feasibility is its own: hip roll owns the
    hip and ankle roll, hip yaw and hip pitch their joints, the knee its joint and the ankle
    pitch (knee - hip pitch), unless the hip pitch is out of its own range already."""

    def body(z: jax.Array, k: jax.Array) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
        zdot = rhs(params, program_inputs(z, k, sensors, cpg))
        z_new = z + cpg.control_dt * zdot
        q = commanded(z_new, k + 1, cpg)
        outside = out_of_range(q, leg_range)  # [2, 6]
        z_next = jnp.where(jnp.isfinite(z_new), z_new, z)
        return z_next, (jnp.any(outside, axis=0), ~jnp.all(jnp.isfinite(z_new), axis=0))

    _, (out, nonfinite) = jax.lax.scan(body, initial_z(cpg), jnp.arange(steps, dtype=jnp.int32))
    yaw, roll, pitch, knee, ankle_pitch, ankle_roll = jnp.any(out, axis=0)  # LEG_JOINTS order
    bad = jnp.stack([roll | ankle_roll, yaw, pitch, knee | (ankle_pitch & ~pitch)])
    return ~(bad | jnp.any(nonfinite, axis=0))


def make_feasibility_check(
    scenario: Scenario, sim: SimConfig, gp: GPConfig
) -> Callable[[Programs], jax.Array]:
    """`check(programs Programs[N, 4, L]) -> bool[N, 4]`: for each individual and motor program,
    whether it keeps its joints finite and in range over a whole stage without physics, with
    the sensors reading a robot standing still (standing_sensors). An individual passes when
    all four do. Jittable; the programs are lowered once."""
    idx = robot_index(build_model(sim))
    leg_range = jnp.asarray(idx.leg_range, jnp.float32)
    steps = sim.cpg.periods(scenario.duration_s)
    sensors = standing_sensors(sim.cpg)

    def rhs(lowered: Any, inputs: jax.Array) -> jax.Array:
        return evaluate_lowered(lowered, inputs, gp)

    def check(programs: Programs) -> jax.Array:
        def one(low: Any) -> jax.Array:
            return program_feasibility(rhs, low, steps, leg_range, sim.cpg, sensors)

        return jax.vmap(one)(lower(programs))

    return check


def open_loop_controls(programs: Programs, steps: int, sim: SimConfig, gp: GPConfig) -> np.ndarray:
    """f64[N, steps, nu] servo commands of open-loop programs Programs[N, 4, L], one row per
    control period (repeat each row `sim.n_substeps` times for MuJoCo C's per-physics-step
    controls); the arms and head hold 0."""
    m = build_model(sim)
    idx = robot_index(m)
    leg_range = jnp.asarray(idx.leg_range, jnp.float32)
    zero = jnp.zeros(8, jnp.float32)

    def rhs(lowered: Any, inputs: jax.Array) -> jax.Array:
        return evaluate_lowered(lowered, inputs, gp)

    @jax.jit
    def run(progs: Programs) -> jax.Array:
        one = lambda low: command_sequence(rhs, low, steps, leg_range, sim.cpg, zero)[0]  # noqa: E731
        return jax.vmap(one)(lower(progs))

    q = np.asarray(run(programs), np.float64)  # [N, steps, 2, 6]
    ctrl = np.zeros((q.shape[0], steps, m.nu))
    ctrl[:, :, idx.leg_ctrl.ravel()] = q.reshape(q.shape[0], steps, -1)
    return ctrl
