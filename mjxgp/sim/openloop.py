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
from mjxgp.sim.cpg import CPGConfig, RightHandSide, controller_step, initial_z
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


def make_feasibility_check(
    scenario: Scenario, sim: SimConfig, gp: GPConfig
) -> Callable[[Programs], jax.Array]:
    """`check(programs Programs[N, 4, L]) -> bool[N]`: True where the individual, integrated
    without physics for a whole stage with standing sensors, commands every joint finite and
    within its range (no v_nan). Jittable; the programs are lowered once."""
    idx = robot_index(build_model(sim))
    leg_range = jnp.asarray(idx.leg_range, jnp.float32)
    steps = round(scenario.duration_s / sim.cpg.control_dt)
    sensors = standing_sensors(sim.cpg)

    def rhs(lowered: Any, inputs: jax.Array) -> jax.Array:
        return evaluate_lowered(lowered, inputs, gp)

    def check(programs: Programs) -> jax.Array:
        def one(low: Any) -> jax.Array:
            _, bad = command_sequence(rhs, low, steps, leg_range, sim.cpg, sensors)
            return ~jnp.any(bad)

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
