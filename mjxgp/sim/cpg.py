"""The CPG controller of paper section 2: phase oscillators driving four motor programs.

Each leg i has a phase phi_i of constant frequency; the legs are in strict alternation
(phi_r = phi_l + pi). Each of the four motor programs j (mjxgp.gp.PROGRAM_NAMES order: hip roll, hip
yaw, hip pitch, knee) is a right-hand side z_dot = E_j(z, phi, phidot[, sensors]), shared by
both legs (the model mirrors the legs' axes, so equal z means mirror-image postures) and
integrated by explicit Euler at the control period. The ankles follow so that the feet stay
parallel to the ground (paper Fig. 1): ankle_pitch = knee - hip_pitch, ankle_roll = -hip_roll.
During the first `ramp_s` seconds the commanded posture moves linearly from the initial posture
to the program output (paper section 4).

Time is the integer control step k (t = k * control_dt). The phase and the ramp are functions
of k alone, read from tables computed in float64 and rounded once to float32, so the phase wrap
is exact (the oscillator period must be a whole, even number of control periods) and every path
(the MJX rollout, the MuJoCo C reference, an exported controller) reads the same values. The
rest is float32 arithmetic as XLA does it: on a CPU it fuses z + dt * z_dot and the ramp's
q0 + r * (q - q0) into multiply-adds and turns a division by a constant into a product with
its reciprocal; mjxgp.analysis.codegen writes the same operations out for the robot.

A right-hand side is any function `rhs(params, inputs) -> zdot` with inputs f32[2, 4, 11]
(legs x programs x INPUT_NAMES) and zdot f32[2, 4] (rad/s): the GP interpreter is one, the
hand-tuned gait of eq. 1 (mjxgp.sim.gait) another.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxgp.gp.tokens import INPUT_NAMES

# Program inputs (eq. 6 and 7), in INPUT_NAMES order: phi in [0, 2 pi); phidot in rad/s; z in
# rad; then the sensors, each leg seeing them in its own mirrored frame (see leg_sensors).
N_SENSORS = len(INPUT_NAMES) - 3

RightHandSide = Callable[[Any, jax.Array], jax.Array]


def _whole(x: float) -> int | None:
    """round(x) if x is a whole number (to 1e-9 relative), else None."""
    n = round(x)
    return n if abs(x - n) <= 1e-9 * max(1.0, abs(x)) else None


@dataclasses.dataclass(frozen=True)
class CPGConfig:
    """Controller settings; the paper's where it gives them, ours (documented) otherwise."""

    frequency_hz: float = dataclasses.field(
        default=1.0, metadata={"help": "oscillator frequency, Hz (one full cycle = two steps)"}
    )
    control_dt: float = dataclasses.field(
        default=0.02, metadata={"help": "s; programs are evaluated and z integrated at this period"}
    )
    ramp_s: float = dataclasses.field(
        default=10.0,
        metadata={"help": "s over which the oscillation amplitude ramps up (paper section 4)"},
    )
    posture: tuple[float, float, float, float] = dataclasses.field(
        default=(0.0, 0.0, 0.35, 0.7),
        metadata={
            "help": "initial posture z0, rad: (hip roll, hip yaw, hip pitch, knee), a slight crouch"
        },
    )
    accel_range: float = dataclasses.field(
        default=4.0 * 9.81,
        metadata={
            "help": "m/s^2, full scale of the CM-730 accelerometer (normalises the sensor input)"
        },
    )
    gyro_range: float = dataclasses.field(
        default=8.727,
        metadata={
            "help": "rad/s, full scale of the CM-730 gyro, 500 deg/s (normalises the sensor input)"
        },
    )
    touch_threshold: float = dataclasses.field(
        default=0.05, metadata={"help": "N; a foot touches when its touch sensor exceeds this"}
    )

    def periods(self, duration_s: float) -> int:
        """Control periods in `duration_s` seconds (a stage's length in controller steps)."""
        return round(duration_s / self.control_dt)

    def __post_init__(self) -> None:
        for name in ("frequency_hz", "control_dt", "accel_range", "gyro_range"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"sim.cpg.{name} must be a positive number, got {v}")
        if not (self.ramp_s >= 0 and math.isfinite(self.ramp_s)):
            raise ValueError(f"sim.cpg.ramp_s must be >= 0 s, got {self.ramp_s}")
        if not (self.touch_threshold >= 0 and math.isfinite(self.touch_threshold)):
            raise ValueError(f"sim.cpg.touch_threshold must be >= 0 N, got {self.touch_threshold}")
        if len(self.posture) != 4 or not all(math.isfinite(p) for p in self.posture):
            raise ValueError(f"sim.cpg.posture must be 4 finite angles, got {self.posture}")
        period = _whole(1.0 / (self.frequency_hz * self.control_dt))
        if period is None or period < 2 or period % 2:
            raise ValueError(
                "sim.cpg.frequency_hz, sim.cpg.control_dt: the oscillator period "
                f"(1 / frequency_hz) must be a whole, even number of control periods of "
                f"{self.control_dt} s (the legs are half a period apart), got "
                f"{1.0 / self.frequency_hz} s"
            )
        if _whole(self.ramp_s / self.control_dt) is None:
            raise ValueError(
                f"sim.cpg.ramp_s ({self.ramp_s}) must be a whole number of control periods "
                f"({self.control_dt} s)"
            )

    @property
    def period_steps(self) -> int:
        """Control periods per oscillator cycle (50 at 1 Hz and 20 ms)."""
        return round(1.0 / (self.frequency_hz * self.control_dt))

    @property
    def ramp_steps(self) -> int:
        """Control periods of the start ramp."""
        return self.periods(self.ramp_s)


def phase_table(cfg: CPGConfig) -> np.ndarray:
    """f32[P, 2]: (phi_left, phi_right) at control step k = 0 .. P - 1, P = cfg.period_steps.

    phi_left(k) = 2 pi (k mod P) / P and phi_right(k) = phi_left(k + P / 2), computed in float64
    and rounded once to float32: exactly 0 at every wrap, the same in every language."""
    p = cfg.period_steps
    k = np.arange(p)
    return (2.0 * np.pi * np.stack([k, (k + p // 2) % p], -1) / p).astype(np.float32)


def phases(k: jax.Array, cfg: CPGConfig) -> tuple[jax.Array, jax.Array]:
    """(phi f32[2] in [0, 2 pi), phidot f32 rad/s) at integer control step k; right = left + pi."""
    phi = jnp.asarray(phase_table(cfg))[jnp.mod(k, cfg.period_steps)]
    return phi, jnp.float32(2.0 * np.pi * cfg.frequency_hz)


def ramp_table(cfg: CPGConfig) -> np.ndarray:
    """f32[R + 1]: the ramp's share min(k, R) / R at k = 0 .. R, R = cfg.ramp_steps (all 1 when
    R = 0), computed in float64 and rounded once to float32."""
    r = cfg.ramp_steps
    return (np.arange(r + 1) / max(r, 1)).astype(np.float32) if r else np.ones(1, np.float32)


def ramp(k: jax.Array, cfg: CPGConfig) -> jax.Array:
    """f32 in [0, 1]: share of the way from the initial posture at control step k. A table
    lookup, not a division: XLA would turn k / R into k * (1 / R), whose rounding differs."""
    return jnp.asarray(ramp_table(cfg))[jnp.minimum(k, cfg.ramp_steps)]


def touching(foot_force: Any, cfg: CPGConfig) -> Any:
    """bool[...]: which feet the controller reads as touching, from their touch sensors'
    normal force f[...] (N; numpy or JAX)."""
    return foot_force > cfg.touch_threshold


def normalise_sensors(
    accel: jax.Array, gyro: jax.Array, touch: jax.Array, cfg: CPGConfig
) -> jax.Array:
    """f32[8] sensor readings in the torso frame, normalised: (ax, ay, az, gx, gy, gz) over
    their full-scale ranges, then touch of the (left, right) foot as 0/1.

    accel f32[3] m/s^2, gyro f32[3] rad/s (IMU site = torso frame), touch f32[2] N.
    """
    touched = touching(touch, cfg).astype(jnp.float32)
    return jnp.concatenate([accel / cfg.accel_range, gyro / cfg.gyro_range, touched])


# The right leg's joint axes are the left's mirrored in the sagittal (x-z) plane, so it sees
# the sensors mirrored too: a polar vector (acceleration) flips its lateral y component, an
# axial one (angular rate) its x and z components, and touch becomes (own foot, other foot).
_MIRROR_SIGN = np.array([1, -1, 1, -1, 1, -1, 1, 1], np.float32)
_MIRROR_ORDER = np.array([0, 1, 2, 3, 4, 5, 7, 6])


def leg_sensors(sensors: jax.Array) -> jax.Array:
    """f32[2, 8]: the sensor inputs of each leg in its own frame from normalise_sensors' f32[8].

    Leg 0 (left) reads (ax, ay, az, gx, gy, gz, touch left, touch right) as they are; leg 1
    (right) reads (ax, -ay, az, -gx, gy, -gz, touch right, touch left). So for both legs a
    positive ay or gx means the same thing relative to that leg's outward side, and the last two
    inputs are touch of its own foot and of the other foot (INPUT_NAMES t_own, t_other)."""
    right = sensors[_MIRROR_ORDER] * _MIRROR_SIGN
    return jnp.stack([sensors, right])


def program_inputs(z: jax.Array, k: jax.Array, sensors: jax.Array, cfg: CPGConfig) -> jax.Array:
    """f32[2, 4, 11]: the input vector of every (leg, program) pair, in INPUT_NAMES order.

    z f32[2, 4] (rad), k int32 control step, sensors f32[8] from normalise_sensors (zeros to
    disable feedback); each leg gets them in its own frame (leg_sensors).
    """
    phi, phidot = phases(k, cfg)
    per_leg = jnp.stack([phi, jnp.full((2,), phidot)], axis=-1)  # [2, 2]
    head = jnp.broadcast_to(per_leg[:, None, :], (2, 4, 2))
    tail = jnp.broadcast_to(leg_sensors(sensors)[:, None, :], (2, 4, N_SENSORS))
    return jnp.concatenate([head, z[..., None], tail], axis=-1)


def leg_targets(z: jax.Array) -> jax.Array:
    """f32[..., 2, 6] joint targets in LEG_JOINTS order from z f32[..., 2, 4].

    The ankles keep the feet parallel to the ground (model sign convention)."""
    roll, yaw, pitch, knee = (z[..., k] for k in range(4))
    return jnp.stack([yaw, roll, pitch, knee, knee - pitch, -roll], axis=-1)


def initial_z(cfg: CPGConfig) -> jax.Array:
    """f32[2, 4]: the initial posture for both legs."""
    return jnp.broadcast_to(jnp.asarray(cfg.posture, jnp.float32), (2, 4))


def commanded(z: jax.Array, k: jax.Array, cfg: CPGConfig) -> jax.Array:
    """f32[2, 6] servo targets at control step k: the ramp from the initial posture to
    leg_targets(z)."""
    q0 = leg_targets(initial_z(cfg))
    return q0 + ramp(k, cfg) * (leg_targets(z) - q0)


def out_of_range(q: jax.Array, leg_range: jax.Array) -> jax.Array:
    """bool[..., 2, 6]: which commanded joints q f32[..., 2, 6] are non-finite or outside their
    range (leg_range f32[2, 6, 2]): the "impossible joint position" of v_nan."""
    return (q < leg_range[..., 0]) | (q > leg_range[..., 1]) | ~jnp.isfinite(q)


def controller_step(
    rhs: RightHandSide,
    params: Any,
    z: jax.Array,
    k: jax.Array,
    sensors: jax.Array,
    leg_range: jax.Array,
    cfg: CPGConfig,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One control period, from step k to k + 1: evaluate the programs, integrate z, command
    the servos.

    Returns (z_next f32[2, 4], q_cmd f32[2, 6], impossible bool). `impossible` is the paper's
    v_nan condition: a non-finite program output, or a commanded joint position outside the
    joint's range (leg_range f32[2, 6, 2]). The servos then get a safe command (clipped, and
    the previous z where the new one is non-finite), so one bad individual never poisons the
    physics of its world.
    """
    k = jnp.asarray(k, jnp.int32)
    zdot = rhs(params, program_inputs(z, k, sensors, cfg))
    z_new = z + cfg.control_dt * zdot
    finite = jnp.all(jnp.isfinite(z_new))
    z_next = jnp.where(finite, z_new, z)
    q = commanded(z_new, k + 1, cfg)
    lo, hi = leg_range[..., 0], leg_range[..., 1]
    outside = jnp.any(out_of_range(q, leg_range))
    q_safe = jnp.clip(jnp.where(jnp.isfinite(q), q, commanded(z, k, cfg)), lo, hi)
    return z_next, q_safe, jnp.logical_or(~finite, outside)
