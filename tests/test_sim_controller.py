"""The controller's pieces without MJX: exact phase, ramp, per-leg sensor frames, the
open-loop feasibility check."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxgp.gp import GPConfig, parse_population
from mjxgp.gp.tokens import INPUT_NAMES
from mjxgp.sim import CPGConfig, Scenario, SimConfig, gait
from mjxgp.sim.cpg import leg_sensors, normalise_sensors, phase_table, phases, program_inputs, ramp
from mjxgp.sim.model import default_model, robot_index
from mjxgp.sim.openloop import make_feasibility_check
from mjxgp.sim.physics import initial_data, place_ground


def test_phase_is_exact_at_every_wrap():
    cfg = CPGConfig()
    assert cfg.period_steps == 50
    k = jnp.arange(0, 30 * 50 + 1, 50)  # every wrap of a 30 s stage
    phi = jax.vmap(lambda i: phases(i, cfg)[0])(k)
    assert np.all(np.asarray(phi[:, 0]) == 0.0)  # exactly 0, never 2 pi - eps
    assert np.all(np.asarray(phi[:, 1]) == np.float32(np.pi))
    table = phase_table(cfg)
    assert table.dtype == np.float32 and np.all((table >= 0) & (table < 2 * np.pi))
    # right = left + pi, wrapped, to float32 rounding of the float64 value
    np.testing.assert_array_equal(table[:, 1], np.roll(table[:, 0], -25))


def test_ramp_is_exact_and_ends_at_one():
    cfg = CPGConfig()
    r = np.asarray(jax.vmap(lambda k: ramp(k, cfg))(jnp.arange(0, 1000)))
    assert r[0] == 0.0 and r[cfg.ramp_steps] == 1.0 and np.all(r[cfg.ramp_steps :] == 1.0)
    assert np.all(np.diff(r) >= 0)
    assert r[250] == np.float32(250) / np.float32(500)


@pytest.mark.parametrize(
    "kwargs, key",
    [
        ({"frequency_hz": 0.7}, "frequency_hz"),  # 1/0.7 s is no whole number of 20 ms periods
        ({"frequency_hz": -1.0}, "frequency_hz"),
        ({"frequency_hz": 1.0 / 0.06}, "frequency_hz"),  # 3 periods: odd, no half period
        ({"ramp_s": 0.013}, "ramp_s"),
        ({"accel_range": 0.0}, "accel_range"),
        ({"control_dt": float("nan")}, "control_dt"),
    ],
)
def test_bad_cpg_settings_are_named(kwargs, key):
    with pytest.raises(ValueError, match=f"sim.cpg.{key}"):
        CPGConfig(**kwargs)


def test_leg_sensors_mirror_vector_and_axial_components():
    s = jnp.asarray([0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0, 0.0])
    legs = np.asarray(leg_sensors(s))
    np.testing.assert_array_equal(legs[0], s)
    np.testing.assert_array_equal(legs[1], np.float32([0.1, -0.2, 0.3, -0.4, 0.5, -0.6, 0, 1]))
    assert INPUT_NAMES[-2:] == ("t_own", "t_other")


def _mirror_state(roll: float, rates: tuple[float, float, float], vy: float):
    """Program inputs of the robot rolled by `roll` about +x with its lower foot on the ground,
    spinning at body rates `rates` and moving sideways at vy (MuJoCo C, one mj_forward)."""
    m = default_model()
    idx = robot_index(m)
    cpg = CPGConfig()
    d = initial_data(m, "flat", cpg)
    d.qpos[3:7] = [np.cos(roll / 2), np.sin(roll / 2), 0.0, 0.0]
    mujoco.mj_kinematics(m, d)
    lowest = np.min(d.geom_xpos[idx.sphere_geoms, 2] - m.geom_size[idx.sphere_geoms, 0])
    d.qpos[2] -= lowest + 0.001  # the lower foot sinks a millimetre into the ground
    d.qvel[:6] = [0.05, vy, 0.0, *rates]
    mujoco.mj_kinematics(m, d)
    place_ground(d, idx, 0)
    mujoco.mj_forward(m, d)
    sensors = normalise_sensors(
        jnp.asarray(d.sensordata[idx.accel_adr : idx.accel_adr + 3]),
        jnp.asarray(d.sensordata[idx.gyro_adr : idx.gyro_adr + 3]),
        jnp.asarray(d.sensordata[idx.touch_adr]),
        cpg,
    )
    z = jnp.asarray([[0.05, 0.02, 0.4, 0.8]] * 2)
    return np.asarray(program_inputs(z, jnp.int32(0), sensors, cpg)[:, 0])


def test_right_leg_sees_the_mirror_image_of_the_left_legs_situation():
    """The robot rolled right (left foot up) and spinning, against its exact mirror image:
    each leg must read in one situation what the other leg reads in the mirrored one."""
    a = _mirror_state(0.1, (0.3, -0.2, 0.4), 0.1)
    b = _mirror_state(-0.1, (-0.3, -0.2, -0.4), -0.1)
    own, other = INPUT_NAMES.index("t_own"), INPUT_NAMES.index("t_other")
    # a non-trivial situation: only the right foot touches in a, and the lateral readings count
    assert a[1, own] == 1.0 and a[0, own] == 0.0 and a[0, other] == 1.0
    assert abs(a[0, INPUT_NAMES.index("ay")]) > 0.005 and abs(a[0, INPUT_NAMES.index("gx")]) > 0.01
    # z and the sensors (the phases are half a period apart by design)
    np.testing.assert_allclose(a[0, 2:], b[1, 2:], atol=2e-4)
    np.testing.assert_allclose(a[1, 2:], b[0, 2:], atol=2e-4)


def test_feasibility_check_flags_impossible_joint_positions():
    cfg = GPConfig()
    texts = [list(t) for t in gait.seed_texts(2)]
    texts.append(["0", "0", "1", "0"])  # hip pitch drifts 1 rad/s: out of range within seconds
    texts.append(["0", "0", "0", "0"])  # holds the initial posture
    texts.append(["z / 0", "0", "0", "exp(60) * phidot"])  # protected, but far out of range
    programs = parse_population(texts, cfg)
    check = jax.jit(make_feasibility_check(Scenario(duration_s=5.0), SimConfig(), cfg))
    ok = np.asarray(check(programs))
    assert ok.shape == (5, 4)
    assert ok.all(-1).tolist() == [True, True, False, True, False]
    # blamed on the right program: hip pitch (2) alone; hip roll (0) and knee (3)
    assert ok[2].tolist() == [True, True, False, True]
    assert ok[4].tolist() == [False, True, True, False]
