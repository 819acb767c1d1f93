"""The CPG controller of paper section 2: phase oscillators driving four motor programs.

Each leg i has a phase phi_i of constant frequency; the legs are in strict alternation
(phi_r = phi_l + pi). Each of the four motor programs j (mjxgp.gp.PROGRAM_NAMES order: hip roll, hip
yaw, hip pitch, knee) is a right-hand side z_dot = E_j(z, phi, phidot[, sensors]), shared by
both legs (the model mirrors the legs' axes, so equal z means mirror-image postures) and
integrated by explicit Euler at the control period. The ankles follow so that the feet stay
parallel to the ground (paper Fig. 1): ankle_pitch = knee - hip_pitch, ankle_roll = -hip_roll.
During the first `ramp_s` seconds the commanded posture moves linearly from the initial posture
to the program output (paper section 4).

A right-hand side is any function `rhs(params, inputs) -> zdot` with inputs f32[2, 4, 11]
(legs x programs x INPUT_NAMES) and zdot f32[2, 4] (rad/s): the GP interpreter is one, the
hand-tuned gait of eq. 1 (mjxgp.sim.gait) another.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp

from mjxgp.gp.tokens import INPUT_NAMES

# Program inputs (eq. 6 and 7), in INPUT_NAMES order: phi in [0, 2 pi); phidot in rad/s; z in
# rad; the accelerometer and gyroscope (IMU site = torso frame) normalised by their full-scale
# ranges; the touch sensors 0/1.
N_SENSORS = len(INPUT_NAMES) - 3

RightHandSide = Callable[[Any, jax.Array], jax.Array]


@dataclasses.dataclass(frozen=True)
class CPGConfig:
    """Controller settings; the paper's where it gives them, ours (documented) otherwise."""

    frequency_hz: float = 1.0  # oscillator frequency (one full cycle = two steps)
    control_dt: float = 0.02  # s; programs are evaluated and z integrated at this period
    ramp_s: float = 10.0  # s; paper section 4
    # initial posture z0 (rad) for (hip roll, hip yaw, hip pitch, knee): a slight crouch
    posture: tuple[float, float, float, float] = (0.0, 0.0, 0.35, 0.7)
    # full-scale ranges of the DARwIn-OP's CM-730 IMU, used to normalise the sensor inputs
    accel_range: float = 4.0 * 9.81  # m/s^2
    gyro_range: float = 8.727  # rad/s (500 deg/s)
    touch_threshold: float = 0.05  # N; a foot touches when its touch sensor exceeds this


def phases(t: jax.Array, cfg: CPGConfig) -> tuple[jax.Array, jax.Array]:
    """(phi f32[2] wrapped to [0, 2 pi), phidot rad/s) at time t (s); right = left + pi."""
    phidot = 2.0 * jnp.pi * cfg.frequency_hz
    left = phidot * t
    phi = jnp.mod(jnp.stack([left, left + jnp.pi]), 2.0 * jnp.pi)
    return phi, jnp.asarray(phidot, jnp.float32)


def normalise_sensors(
    accel: jax.Array, gyro: jax.Array, touch: jax.Array, cfg: CPGConfig
) -> jax.Array:
    """f32[8] sensor inputs (ax, ay, az, gx, gy, gz, tl, tr) from raw readings.

    accel f32[3] m/s^2, gyro f32[3] rad/s, touch f32[2] N (left, right).
    """
    touched = (touch > cfg.touch_threshold).astype(jnp.float32)
    return jnp.concatenate([accel / cfg.accel_range, gyro / cfg.gyro_range, touched])


def program_inputs(z: jax.Array, t: jax.Array, sensors: jax.Array, cfg: CPGConfig) -> jax.Array:
    """f32[2, 4, 11]: the input vector of every (leg, program) pair, in INPUT_NAMES order.

    z f32[2, 4] (rad), sensors f32[8] (normalised; zeros to disable feedback).
    """
    phi, phidot = phases(t, cfg)
    per_leg = jnp.stack([phi, jnp.full((2,), phidot)], axis=-1)  # [2, 2]
    head = jnp.broadcast_to(per_leg[:, None, :], (2, 4, 2))
    tail = jnp.broadcast_to(sensors, (2, 4, N_SENSORS))
    return jnp.concatenate([head, z[..., None], tail], axis=-1)


def leg_targets(z: jax.Array) -> jax.Array:
    """f32[..., 2, 6] joint targets in LEG_JOINTS order from z f32[..., 2, 4].

    The ankles keep the feet parallel to the ground (model sign convention)."""
    roll, yaw, pitch, knee = (z[..., k] for k in range(4))
    return jnp.stack([yaw, roll, pitch, knee, knee - pitch, -roll], axis=-1)


def initial_z(cfg: CPGConfig) -> jax.Array:
    """f32[2, 4]: the initial posture for both legs."""
    return jnp.broadcast_to(jnp.asarray(cfg.posture, jnp.float32), (2, 4))


def commanded(z: jax.Array, t: jax.Array, cfg: CPGConfig) -> jax.Array:
    """f32[2, 6] servo targets: the ramp from the initial posture to leg_targets(z)."""
    q0 = leg_targets(initial_z(cfg))
    r = jnp.clip(t / cfg.ramp_s, 0.0, 1.0) if cfg.ramp_s > 0 else 1.0
    return q0 + r * (leg_targets(z) - q0)


def controller_step(
    rhs: RightHandSide,
    params: Any,
    z: jax.Array,
    t: jax.Array,
    sensors: jax.Array,
    leg_range: jax.Array,
    cfg: CPGConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One control period: evaluate the programs, integrate z, command the servos.

    Returns (z_next f32[2, 4], q_cmd f32[2, 6], impossible bool). `impossible` is the paper's
    v_nan condition: a non-finite program output, or a commanded joint position outside the
    joint's range (leg_range f32[2, 6, 2]). The servos then get a safe command (clipped, and
    the previous z where the new one is non-finite), so one bad individual never poisons the
    physics of its world.
    """
    zdot = rhs(params, program_inputs(z, t, sensors, cfg))
    z_new = z + cfg.control_dt * zdot
    finite = jnp.all(jnp.isfinite(z_new))
    z_next = jnp.where(finite, z_new, z)
    q = commanded(z_new, t + cfg.control_dt, cfg)
    lo, hi = leg_range[..., 0], leg_range[..., 1]
    outside = jnp.any((q < lo) | (q > hi))
    q_safe = jnp.clip(jnp.where(jnp.isfinite(q), q, commanded(z, t, cfg)), lo, hi)
    return z_next, q_safe, jnp.logical_or(~finite, outside)
