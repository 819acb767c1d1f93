"""Export a champion as one self-contained controller source file: Python (standard library)
or C99 (libm only).

The file is :func:`mjxgp.sim.cpg.controller_step` with the champion's four programs compiled
in: the phase table, the start ramp, the sensor normalisation and per-leg mirroring, the
ankle rule, the protected operators (mjxgp.gp.interpreter) and the v_nan safe command.

Exactness. Every arithmetic operation is done in IEEE float32 as JAX does on the CPU, with
its flush of subnormal results to zero: the Python rounds each float64 result once to float32
(exact for + - * /, whose float64 results round to the correctly rounded float32), the C uses
``float``. Everything but sin, cos, exp and tanh is therefore bit-identical to the project's
controller. Those four come from the language's libm (Python's float64 functions rounded to
float32; C's sinf, cosf, expf, tanhf) and may differ from XLA's by a few units in the last
place: sin, cos, exp by at most 1, tanh (the sigmoid) by up to 5 on the CPU measured in
tests/test_export.py, which checks the bound.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mjxgp.gp.interpreter import DIV_EPS, EXP_MAX
from mjxgp.gp.tokens import (
    ADD,
    ANGLE_FIRST,
    ANGLE_VALUES,
    BINARY_FIRST,
    COS,
    DIV,
    ERC,
    EXP,
    IN_FIRST,
    INPUT_NAMES,
    MUL,
    PAD,
    PROGRAM_NAMES,
    SIGMOID,
    SIN,
    STEP,
    SUB,
    UNARY_FIRST,
    ZERO,
)
from mjxgp.sim.cpg import phase_table
from mjxgp.sim.model import LEG_JOINTS, LEGS, robot_index
from mjxgp.sim.physics import build_model

LANGS = ("python", "c")
# The DARwIn-OP's Dynamixel MX-28 IDs (ROBOTIS numbering: right leg odd, left leg even)
SERVO_ID = {
    ("l", "hip_yaw"): 8,
    ("l", "hip_roll"): 10,
    ("l", "hip_pitch"): 12,
    ("l", "knee"): 14,
    ("l", "ankle_pitch"): 16,
    ("l", "ankle_roll"): 18,
    ("r", "hip_yaw"): 7,
    ("r", "hip_roll"): 9,
    ("r", "hip_pitch"): 11,
    ("r", "knee"): 13,
    ("r", "ankle_pitch"): 15,
    ("r", "ankle_roll"): 17,
}


def f32(x: float) -> float:
    """x rounded to float32, as a Python float (exact)."""
    return float(np.float32(x))


def _py_lit(x: float) -> str:
    x = f32(x)
    return repr(x) if math.isfinite(x) else f"float({str(x)!r})"


def _c_lit(x: float) -> str:
    x = f32(x)
    if not math.isfinite(x):
        return "(1.0f / 0.0f)" if x > 0 else "(-1.0f / 0.0f)" if x < 0 else "(0.0f / 0.0f)"
    return f"{x.hex()}f" if x != 0 else ("-0.0f" if math.copysign(1, x) < 0 else "0.0f")


def program_lines(ops: np.ndarray, consts: np.ndarray, lang: str) -> list[str]:
    """Straight-line code of one postfix program ([L] tokens), one temporary per token; the
    last assigned temporary is the result. The input vector is ``x`` (11, INPUT_NAMES order)."""
    lit = _py_lit if lang == "python" else _c_lit
    decl = "" if lang == "python" else "const float "
    end = "" if lang == "python" else ";"
    lines: list[str] = []
    stack: list[str] = []
    for i, (op, c) in enumerate(zip(ops.tolist(), consts.tolist(), strict=True)):
        if op == PAD:
            break
        t = f"t{i}"
        if IN_FIRST <= op < ANGLE_FIRST:
            expr = f"x[{op - IN_FIRST}]"
        elif ANGLE_FIRST <= op < ZERO:
            expr = lit(ANGLE_VALUES[op - ANGLE_FIRST])
        elif op == ZERO:
            expr = lit(0.0)
        elif op == ERC:
            expr = lit(c)
        elif UNARY_FIRST <= op < BINARY_FIRST:
            fn = {SIN: "_sin", COS: "_cos", EXP: "_exp", SIGMOID: "_sigmoid", STEP: "_step"}[op]
            expr = f"{fn}({stack.pop()})"
        else:
            a = stack.pop()
            b = stack.pop()  # b was pushed first: the left operand
            fn = {ADD: "_add", SUB: "_sub", MUL: "_mul", DIV: "_div"}[op]
            expr = f"{fn}({b}, {a})"
        lines.append(f"{decl}{t} = {expr}{end}")
        stack.append(t)
    if len(stack) != 1:
        raise ValueError(f"program leaves {len(stack)} values on the stack, expected 1")
    lines.append(f"return {stack[0]}{end}")
    return lines


def _constants(ch: Any) -> dict[str, Any]:
    """The numbers the controller needs, each already a float32 value."""
    cpg = ch.sim.cpg
    rng = robot_index(build_model(ch.sim)).leg_range.astype(np.float32)
    return {
        "dt": f32(cpg.control_dt),
        "period": cpg.period_steps,
        "ramp": cpg.ramp_steps,
        "phase": phase_table(cpg).astype(np.float64),
        "phidot": f32(2.0 * np.pi * cpg.frequency_hz),
        "posture": [f32(p) for p in cpg.posture],
        "accel": f32(cpg.accel_range),
        "gyro": f32(cpg.gyro_range),
        "touch": f32(cpg.touch_threshold),
        "lo": rng[..., 0].astype(np.float64),
        "hi": rng[..., 1].astype(np.float64),
        "div_eps": f32(DIV_EPS),
        # XLA computes x / c for a constant c as x * float32(1 / c)
        "accel_recip": f32(np.float32(1) / np.float32(cpg.accel_range)),
        "gyro_recip": f32(np.float32(1) / np.float32(cpg.gyro_range)),
        "exp_max": f32(EXP_MAX),
    }


def physics_lines(physics: dict[str, Any] | None) -> list[str]:
    """The header's statement of the physics the champion evolved on (its run's record,
    mjxgp.runfolder.physics_record; None: not recorded)."""
    if physics is None:
        return ["Evolved in simulation on physics that was not recorded (an older run)."]
    p = physics
    return [
        f"Evolved in simulation on {p.get('model')} (sha256 {p.get('model_sha256')}),",
        f"{p.get('dof')} DoF, timestep {p.get('timestep')} s, {p.get('solver')} with "
        f"{p.get('iterations')} iterations and {p.get('ls_iterations')} line-search steps.",
    ]


def header_text(ch: Any, lang: str) -> list[str]:
    """The exported file's header: provenance, units, joint order, signs, servo mapping."""
    cpg, prov = ch.sim.cpg, ch.provenance
    call = "step(k, sensors)" if lang == "python" else "mjxgp_step(&state, k, sensors, q)"
    pairs = [(leg, j) for leg in LEGS for j in LEG_JOINTS]
    servo = [
        "  " + ", ".join(f"{i}: {leg}_{j} (ID {SERVO_ID[(leg, j)]})" for i, (leg, j) in row)
        for row in (list(enumerate(pairs))[:6], list(enumerate(pairs))[6:])
    ]
    lines = [
        f"mjxgp controller {ch.controller} champion {ch.label}, exported by mjxgp.export.",
        "",
        "Provenance: "
        + ", ".join(
            f"{k}={prov[k]}"
            for k in ("exp", "run", "generation", "fitness", "run_folder", "model_sha256")
            if k in prov
        )
        + ".",
        *physics_lines(ch.physics),
        "Motor programs z_dot = E_j(phi, phidot, z, sensors), shared by both legs:",
        *(f"  {n}: {t}" for n, t in zip(PROGRAM_NAMES, ch.infix, strict=True)),
        "",
        f"Call {call} once per control period of {cpg.control_dt} s, with k = 0, 1, 2, ... the",
        f"control step count since the start (t = k * {cpg.control_dt} s; the phase is a function",
        "of k, not of a clock), and the sensors read at the start of that period. It returns the",
        "12 servo targets to hold until the next call. Before k = 0 the robot stands in the",
        "initial posture (the targets of z = posture, ramp 0). Reset the state to start again.",
        "",
        "Units: radians, seconds, metres, newtons. Frames: x forward, y left, z up; the sensors",
        "are in the torso (IMU) frame.",
        "sensors (8 values, raw SI units): accelerometer ax, ay, az (m/s^2; proper acceleration",
        "as MuJoCo's accelerometer: +9.81 on z standing still), gyroscope gx, gy, gz (rad/s),",
        "touch force of the left foot and of the right foot (N; only whether it exceeds",
        f"{cpg.touch_threshold} N matters, so any 0/1 contact signal scaled past it will do).",
        f"The programs see accel / {cpg.accel_range} and gyro / {cpg.gyro_range} (the CM-730's",
        "full-scale ranges); the right leg sees them mirrored (ay, gx, gz negated) and touch as",
        "(own foot, other foot). Controller 1 reads no sensor: pass zeros.",
        "",
        "Output joint order: LEG_JOINTS per leg, left leg then right (index: joint, servo):",
        *servo,
        "Sign convention (the model's, models/darwin_op.xml; the legs' axes are mirrored so both",
        "legs share it): hip_yaw + turns the toes outward, hip_roll + moves the foot outward,",
        "hip_pitch + swings the thigh forward, knee + bends the knee; the ankles keep the feet",
        "parallel to the ground: ankle_pitch = knee - hip_pitch, ankle_roll = -hip_roll.",
        "Servos: DARwIn-OP Dynamixel MX-28 (IDs above, ROBOTIS numbering), 4096 ticks per turn,",
        "2048 = 0 rad. Each servo's tick direction relative to this convention depends on how it",
        "is mounted and is not in this project's sources: check every joint on the robot before",
        "walking (goal = 2048 + s * angle * 4096 / (2 pi), s = +1 or -1 per servo).",
        "",
        "Limits: a target outside a joint's range, or a non-finite z, is the paper's v_nan: the",
        "flag is raised and the servos get a safe command (non-finite targets replaced by the",
        "previous period's, then everything clipped to the ranges), as in training. The flag",
        "stays raised from then until reset; training counts it only until a fall.",
        "",
        "Arithmetic: IEEE float32 with subnormals flushed to zero, as JAX on a CPU, including",
        "XLA's own rewrites: z + dt * z_dot and the ramp's q0 + r * (q - q0) are fused",
        "multiply-adds, and a division by a constant (the sensor ranges) is",
        "a product with its float32 reciprocal. sin, cos, exp and tanh come from libm and may",
        "differ from XLA's by a few units in the last place (at most 1 for sin, cos, exp, 5 for",
        "tanh), so a long closed-loop run can drift apart from the project's by float round-off;",
        "all else is bit-identical.",
    ]
    if lang == "c":
        lines += [
            "",
            "C99, libm only: cc -std=c99 -O2 -c controller.c (link with -lm). Keep -std=c99 (or",
            "pass -ffp-contract=off) so no multiply-add is fused, and on 32-bit x86 (the",
            "DARwIn-OP's Atom) add -msse2 -mfpmath=sse so float is float.",
        ]
    return lines


def _py_source(ch: Any) -> str:
    """The Python controller file of champion ``ch`` (export_source's ``python``).

    Long: one template of the whole generated file, which reads best whole, in the order the
    file reads; cut into emitters, the generated program would be scattered over functions.
    Only the header, the constants and the four programs are filled in."""
    k = _constants(ch)
    head = "\n".join(header_text(ch, "python"))
    phase = ",\n    ".join(f"({_py_lit(a)}, {_py_lit(b)})" for a, b in k["phase"])

    def rows(a: np.ndarray) -> str:
        return "(" + ", ".join("(" + ", ".join(map(_py_lit, r)) + ")" for r in a) + ")"

    progs = []
    for j, name in enumerate(PROGRAM_NAMES):
        body = program_lines(ch.programs.ops[j], ch.programs.consts[j], "python")
        progs.append(
            f"def program_{name}(x):\n"
            f'    """z_dot of {name} (rad/s) from the 11 inputs {", ".join(INPUT_NAMES)}."""\n'
            + "".join(f"    {ln}\n" for ln in body)
        )
    return f'''"""{head}
"""

import math
import struct

CONTROL_DT = {ch.sim.cpg.control_dt!r}  # s, one call of step per control period
CONTROLLER = {ch.controller}
JOINTS = {tuple(f"{leg}_{j}" for leg in LEGS for j in LEG_JOINTS)!r}
SERVO_IDS = {tuple(SERVO_ID[(leg, j)] for leg in LEGS for j in LEG_JOINTS)!r}

_FLT_MIN = 1.1754943508222875e-38


def _f(v):
    """v rounded to float32 (exact for one + - * / of float32 values), subnormals to 0."""
    try:
        r = struct.unpack("f", struct.pack("f", v))[0]
    except OverflowError:
        return math.copysign(math.inf, v)
    return math.copysign(0.0, r) if 0.0 < abs(r) < _FLT_MIN else r


# float32 constants
DT = {_py_lit(k["dt"])}
PERIOD = {k["period"]}  # control steps per oscillator cycle
RAMP_STEPS = {k["ramp"]}  # control steps of the start ramp
PHIDOT = {_py_lit(k["phidot"])}  # rad/s
POSTURE = ({", ".join(_py_lit(v) for v in k["posture"])})  # z0: hip roll, hip yaw, hip pitch, knee
ACCEL_RANGE = {_py_lit(k["accel"])}  # m/s^2
GYRO_RANGE = {_py_lit(k["gyro"])}  # rad/s
TOUCH_THRESHOLD = {_py_lit(k["touch"])}  # N
LOWER = {rows(k["lo"])}  # rad, [leg][joint]
UPPER = {rows(k["hi"])}  # rad, [leg][joint]
_DIV_EPS = {_py_lit(k["div_eps"])}
_ACCEL_RECIP = {_py_lit(k["accel_recip"])}  # float32(1 / ACCEL_RANGE)
_GYRO_RECIP = {_py_lit(k["gyro_recip"])}  # float32(1 / GYRO_RANGE)
_EXP_MAX = {_py_lit(k["exp_max"])}
# (phi_left, phi_right) at control step k mod PERIOD: 2 pi (k mod P) / P rounded to float32
PHASE = (
    {phase},
)


def _z(v):
    """A subnormal operand reads as 0, as in JAX on a CPU."""
    return math.copysign(0.0, v) if 0.0 < abs(v) < _FLT_MIN else v


def _fma(a, b, c):
    """a * b + c rounded once to float32 (a fused multiply-add) for float32 a, b, c: the
    product is exact in float64, the sum is rounded to odd (TwoSum), then to float32."""
    a, b, c = _z(a), _z(b), _z(c)
    p = a * b
    s = p + c
    if not math.isfinite(s):
        return _f(s)
    bp = s - c
    e = (p - (s - bp)) + (c - bp)
    if e != 0.0 and struct.unpack("<q", struct.pack("<d", s))[0] & 1 == 0:
        s = math.nextafter(s, math.inf if e > 0 else -math.inf)
    return _f(s)


def _add(b, a):
    return _f(_z(b) + _z(a))


def _sub(b, a):
    return _f(_z(b) - _z(a))


def _mul(b, a):
    return _f(_z(b) * _z(a))


def _div(b, a):
    """b / a, or 1 where |a| < 1e-6 (Koza's protected division)."""
    return 1.0 if abs(a) < _DIV_EPS else _f(_z(b) / a)


def _r(v):
    """v rounded to float32, subnormals kept (XLA's sin passes a subnormal argument through)."""
    return struct.unpack("f", struct.pack("f", v))[0]


def _sin(a):
    return _r(math.sin(a)) if math.isfinite(a) else math.nan


def _cos(a):
    return _r(math.cos(a)) if math.isfinite(a) else math.nan


def _exp(a):
    """exp(min(a, 80)); nan stays nan."""
    a = _z(a)
    return _f(math.exp(a if a != a or a < _EXP_MAX else _EXP_MAX))


def _sigmoid(a):
    """2 / (1 + exp(-5 a)) - 1 = tanh(2.5 a) (eq. 4)."""
    return _f(math.tanh(_f(2.5 * _z(a))))


def _step(a):
    """sign(a): -1, 0 or 1; nan stays nan."""
    a = _z(a)
    return a if a != a or a == 0.0 else (1.0 if a > 0 else -1.0)


{chr(10).join(progs)}
PROGRAMS = ({", ".join(f"program_{n}" for n in PROGRAM_NAMES)})


def _ramp(k):
    """Share of the way from the initial posture at control step k: min(k, R) / R in float64,
    rounded once to float32 (the project's ramp table)."""
    return 1.0 if RAMP_STEPS == 0 else _f(min(k, RAMP_STEPS) / RAMP_STEPS)


def _targets(z):
    """The 6 joint targets of one leg (LEG_JOINTS order) from its z (4): the ankle rule."""
    roll, yaw, pitch, knee = z
    return (yaw, roll, pitch, knee, _f(knee - pitch), -roll)


_Q0 = _targets(POSTURE)


def _commanded(z, k):
    """Servo targets [leg][joint] at step k: the ramp from the initial posture to z."""
    r = _ramp(k)
    return [
        [_fma(r, _f(q - q0), q0) for q, q0 in zip(_targets(zl), _Q0)] for zl in z
    ]


def normalise(sensors):
    """The 8 program sensor inputs of the left leg, then of the right (mirrored)."""
    s = [0.0] * 8 if sensors is None else [_f(float(v)) for v in sensors]
    if len(s) != 8:
        raise ValueError("sensors: 8 values (ax, ay, az, gx, gy, gz, touch left, touch right)")
    # v / range as XLA computes a division by a constant: v times the float32 reciprocal
    n = [_f(_z(v) * _ACCEL_RECIP) for v in s[:3]] + [_f(_z(v) * _GYRO_RECIP) for v in s[3:6]]
    n += [1.0 if v > TOUCH_THRESHOLD else 0.0 for v in s[6:]]
    right = [n[0], -n[1], n[2], -n[3], n[4], -n[5], n[7], n[6]]
    return n, right


class Controller:
    """The CPG state (z per leg) and one control period per call of step."""

    def __init__(self):
        self.reset()

    def reset(self):
        self.z = [list(POSTURE), list(POSTURE)]  # rad, [leg][hip roll, hip yaw, hip pitch, knee]
        self.impossible = False  # v_nan of the last step
        self.v_nan = False  # v_nan of any step since reset

    def step(self, k, sensors=None):
        """12 joint targets (rad, JOINTS order) for control period k (t = k * CONTROL_DT),
        from the 8 raw sensor readings at its start (None: zeros)."""
        k = int(k)
        legs = normalise(sensors)
        z = self.z
        z_new = []
        for leg in (0, 1):
            phi = PHASE[k % PERIOD][leg]
            row = []
            for j, program in enumerate(PROGRAMS):
                zdot = program((phi, PHIDOT, z[leg][j], *legs[leg]))
                row.append(_fma(DT, zdot, z[leg][j]))
            z_new.append(row)
        finite = all(math.isfinite(v) for row in z_new for v in row)
        q = _commanded(z_new, k + 1)
        prev = _commanded(z, k)
        outside = False
        out = []
        for leg in (0, 1):
            for i in range(6):
                lo, hi, v = LOWER[leg][i], UPPER[leg][i], q[leg][i]
                outside = outside or v < lo or v > hi
                v = v if math.isfinite(v) else prev[leg][i]
                out.append(min(max(v, lo), hi))
        if finite:
            self.z = z_new
        self.impossible = (not finite) or outside
        self.v_nan = self.v_nan or self.impossible
        return out


_controller = Controller()


def reset():
    """Start again from the initial posture (the module-level controller of step)."""
    _controller.reset()


def step(k, sensors=None):
    """Controller.step of the module-level controller: 12 joint targets (rad)."""
    return _controller.step(k, sensors)
'''


def _c_source(ch: Any) -> str:
    """The C99 controller file of champion ``ch`` (export_source's ``c``).

    Long: one template of the whole generated file, as :func:`_py_source` (same reason)."""
    k = _constants(ch)
    head = "\n".join((" * " + ln).rstrip() for ln in header_text(ch, "c"))
    arr = lambda vals: "{" + ", ".join(_c_lit(v) for v in vals) + "}"  # noqa: E731
    phase = ",\n    ".join(arr(row) for row in k["phase"])
    progs = []
    for j, name in enumerate(PROGRAM_NAMES):
        body = program_lines(ch.programs.ops[j], ch.programs.consts[j], "c")
        progs.append(
            f"/* z_dot of {name} (rad/s); x: {', '.join(INPUT_NAMES)} */\n"
            f"static float program_{name}(const float x[11])\n{{\n    (void)x;\n"
            + "".join(f"    {ln}\n" for ln in body)
            + "}\n"
        )
    return f"""/*
{head}
 */
#include <float.h>
#include <math.h>

#ifdef __clang__
#pragma STDC FP_CONTRACT OFF
#endif

#if defined(FLT_EVAL_METHOD) && FLT_EVAL_METHOD != 0 && !defined(MJXGP_ALLOW_EXCESS_PRECISION)
#error "float is evaluated in a wider type: use -msse2 -mfpmath=sse"
#endif

#define MJXGP_CONTROLLER {ch.controller}
#define MJXGP_PERIOD {k["period"]}
#define MJXGP_RAMP_STEPS {k["ramp"]}
#define MJXGP_CONTROL_DT {ch.sim.cpg.control_dt!r} /* s */

typedef struct {{
    float z[2][4]; /* rad, [leg][hip roll, hip yaw, hip pitch, knee] */
    int impossible; /* v_nan of the last step */
    int v_nan; /* v_nan of any step since reset */
}} mjxgp_state;

static const float DT = {_c_lit(k["dt"])};
static const float PHIDOT = {_c_lit(k["phidot"])}; /* rad/s */
static const float POSTURE[4] = {arr(k["posture"])};
#define MJXGP_ACCEL_RANGE {_c_lit(k["accel"])} /* m/s^2, the sensor normalisation */
#define MJXGP_GYRO_RANGE {_c_lit(k["gyro"])} /* rad/s */
static const float TOUCH_THRESHOLD = {_c_lit(k["touch"])}; /* N */
static const float LOWER[2][6] = {{{arr(k["lo"][0])}, {arr(k["lo"][1])}}}; /* rad */
static const float UPPER[2][6] = {{{arr(k["hi"][0])}, {arr(k["hi"][1])}}}; /* rad */
/* (phi_left, phi_right) at control step k mod PERIOD: 2 pi (k mod P) / P in float32 */
static const float PHASE[MJXGP_PERIOD][2] = {{
    {phase}
}};

/* subnormal results flush to zero, as in JAX on a CPU */
static inline float ftz(float v)
{{
    return (v != 0.0f && fabsf(v) < FLT_MIN) ? copysignf(0.0f, v) : v;
}}

/* subnormal operands read as 0 too */
static inline float _add(float b, float a) {{ return ftz(ftz(b) + ftz(a)); }}
static inline float _sub(float b, float a) {{ return ftz(ftz(b) - ftz(a)); }}
static inline float _mul(float b, float a) {{ return ftz(ftz(b) * ftz(a)); }}
/* b / a, or 1 where |a| < 1e-6 (Koza's protected division) */
static inline float _div(float b, float a)
{{
    return fabsf(a) < {_c_lit(k["div_eps"])} ? 1.0f : ftz(ftz(b) / a);
}}
static inline float _sin(float a) {{ return sinf(a); }} /* a subnormal argument passes, as in XLA */
static inline float _cos(float a) {{ return cosf(a); }}
/* exp(min(a, 80)); nan stays nan */
static inline float _exp(float a)
{{
    const float top = {_c_lit(k["exp_max"])};
    a = ftz(a);
    return ftz(expf((a != a || a < top) ? a : top));
}}
/* 2 / (1 + exp(-5 a)) - 1 = tanh(2.5 a) (eq. 4) */
static inline float _sigmoid(float a) {{ return ftz(tanhf(ftz(2.5f * ftz(a)))); }}
/* sign(a): -1, 0 or 1; nan stays nan */
static inline float _step(float a)
{{
    a = ftz(a);
    return (a != a || a == 0.0f) ? a : (a > 0.0f ? 1.0f : -1.0f);
}}

{chr(10).join(progs)}
static float ramp(long k)
{{
    if (MJXGP_RAMP_STEPS == 0) return 1.0f;
    /* min(k, R) / R in double, rounded once to float: the project's ramp table */
    return (float)((double)(k < MJXGP_RAMP_STEPS ? k : MJXGP_RAMP_STEPS) / MJXGP_RAMP_STEPS);
}}

/* the 6 joint targets of one leg (hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle
   roll) from its z: the ankles keep the foot parallel to the ground */
static void targets(const float z[4], float q[6])
{{
    q[0] = z[1];
    q[1] = z[0];
    q[2] = z[2];
    q[3] = z[3];
    q[4] = ftz(z[3] - z[2]);
    q[5] = -z[0];
}}

static void commanded(const float z[2][4], long k, float q[2][6])
{{
    float q0[6], t[6];
    const float r = ramp(k);
    int leg, i;
    targets(POSTURE, q0);
    for (leg = 0; leg < 2; ++leg) {{
        targets(z[leg], t);
        for (i = 0; i < 6; ++i) q[leg][i] = ftz(fmaf(r, ftz(t[i] - q0[i]), q0[i]));
    }}
}}

/* start again from the initial posture */
void mjxgp_reset(mjxgp_state *s)
{{
    int leg, j;
    for (leg = 0; leg < 2; ++leg)
        for (j = 0; j < 4; ++j) s->z[leg][j] = POSTURE[j];
    s->impossible = 0;
    s->v_nan = 0;
}}

/* One control period k (t = k * MJXGP_CONTROL_DT, k >= 0): sensors[8] raw readings (ax, ay,
   az m/s^2, gx, gy, gz rad/s, touch left, touch right N; NULL: zeros) -> q[12] joint targets
   (rad, left leg then right, hip yaw, hip roll, hip pitch, knee, ankle pitch, ankle roll).
   Returns the v_nan flag of this step (also in s->impossible). */
int mjxgp_step(mjxgp_state *s, long k, const float sensors[8], float q[12])
{{
    float n[2][8], x[11], z_new[2][4], qc[2][6], prev[2][6];
    int leg, i, j, finite = 1, outside = 0;
    for (i = 0; i < 8; ++i) {{
        const float v = sensors ? sensors[i] : 0.0f;
        /* v / range as XLA computes it: v times the float32 reciprocal */
        n[0][i] = i < 3   ? ftz(ftz(v) * {_c_lit(k["accel_recip"])})
                  : i < 6 ? ftz(ftz(v) * {_c_lit(k["gyro_recip"])})
                          : (v > TOUCH_THRESHOLD ? 1.0f : 0.0f);
    }}
    /* the right leg's frame is the left's mirrored in the sagittal plane */
    n[1][0] = n[0][0]; n[1][1] = -n[0][1]; n[1][2] = n[0][2];
    n[1][3] = -n[0][3]; n[1][4] = n[0][4]; n[1][5] = -n[0][5];
    n[1][6] = n[0][7]; n[1][7] = n[0][6];
    for (leg = 0; leg < 2; ++leg) {{
        x[0] = PHASE[k % MJXGP_PERIOD][leg];
        x[1] = PHIDOT;
        for (i = 0; i < 8; ++i) x[3 + i] = n[leg][i];
        for (j = 0; j < 4; ++j) {{
            float zdot;
            x[2] = s->z[leg][j];
            switch (j) {{
            case 0: zdot = program_{PROGRAM_NAMES[0]}(x); break;
            case 1: zdot = program_{PROGRAM_NAMES[1]}(x); break;
            case 2: zdot = program_{PROGRAM_NAMES[2]}(x); break;
            default: zdot = program_{PROGRAM_NAMES[3]}(x); break;
            }}
            z_new[leg][j] = ftz(fmaf(DT, ftz(zdot), s->z[leg][j]));
            finite = finite && isfinite(z_new[leg][j]);
        }}
    }}
    commanded((const float (*)[4])z_new, k + 1, qc);
    commanded((const float (*)[4])s->z, k, prev);
    for (leg = 0; leg < 2; ++leg)
        for (i = 0; i < 6; ++i) {{
            float v = qc[leg][i];
            if (v < LOWER[leg][i] || v > UPPER[leg][i]) outside = 1;
            if (!isfinite(v)) v = prev[leg][i];
            if (v < LOWER[leg][i]) v = LOWER[leg][i];
            if (v > UPPER[leg][i]) v = UPPER[leg][i];
            q[6 * leg + i] = v;
        }}
    if (finite)
        for (leg = 0; leg < 2; ++leg)
            for (j = 0; j < 4; ++j) s->z[leg][j] = z_new[leg][j];
    s->impossible = !finite || outside;
    s->v_nan = s->v_nan || s->impossible;
    return s->impossible;
}}
"""


def export_source(ch: Any, lang: str) -> str:
    """The controller of champion ``ch`` (mjxgp.analysis.champion.Champion) as source text in
    ``lang`` ("python" or "c")."""
    if lang == "python":
        return _py_source(ch)
    if lang == "c":
        return _c_source(ch)
    raise ValueError(f"--lang {lang!r}: expected one of {', '.join(LANGS)}")
