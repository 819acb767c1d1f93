"""Model facts, terrains, scenarios and the controller's pieces: no MJX compile needed."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxgp.gp import GPConfig, evaluate_batch, parse_population
from mjxgp.sim import SCENARIOS, TERRAINS, CPGConfig, Scenario, SimConfig, gait
from mjxgp.sim import terrain as T
from mjxgp.sim.cpg import leg_targets, program_inputs
from mjxgp.sim.model import LEG_JOINTS, LEGS, default_model, robot_index
from mjxgp.sim.physics import initial_data, place_ground


def test_mass_joints_and_sensors():
    m = default_model()
    assert abs(m.body_subtreemass[m.body("torso").id] - 2.9) < 0.1
    hinges = [
        mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        for j in range(m.njnt)
        if m.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE
    ]
    assert len(hinges) == 20
    for side in LEGS:
        for j in LEG_JOINTS:
            assert f"{side}_{j}" in hinges
    for name in ("head_pan", "head_tilt", "l_shoulder_pitch", "r_elbow"):
        assert name in hinges
    assert m.nu == 20
    assert {m.sensor(i).name for i in range(m.nsensor)} == {"accel", "gyro", "l_touch", "r_touch"}
    # MX-28 servos: position control with a 2.5 N m torque limit
    assert np.allclose(m.actuator_forcerange, [[-2.5, 2.5]] * 20)


def test_geometry_matches_published_leg():
    m = default_model()
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    hip = d.xpos[m.body("l_thigh").id]
    knee = d.xpos[m.body("l_shank").id]
    ankle = d.xpos[m.body("l_foot").id]
    assert hip[1] == pytest.approx(0.037, abs=1e-6)  # leg side offset
    assert np.linalg.norm(hip - knee) == pytest.approx(0.093)  # thigh
    assert np.linalg.norm(knee - ankle) == pytest.approx(0.093)  # calf
    sole = d.geom_xpos[m.geom("l_toe_out").id, 2] - m.geom("l_toe_out").size[0]
    assert ankle[2] - sole == pytest.approx(0.0335)  # ankle length


def test_sensors_sensible_at_rest():
    m = default_model()
    idx = robot_index(m)
    d = initial_data(m, "flat", CPGConfig())
    for _ in range(250):  # 1 s standing with the servos holding the initial posture
        place_ground(d, idx, 0)
        mujoco.mj_step(m, d)
    accel = d.sensordata[idx.accel_adr : idx.accel_adr + 3]
    gyro = d.sensordata[idx.gyro_adr : idx.gyro_adr + 3]
    assert accel[2] == pytest.approx(9.81, abs=0.3)
    assert np.all(np.abs(accel[:2]) < 1.0)  # the crouched torso leans forward a few degrees
    assert np.all(np.abs(gyro) < 0.05)
    assert np.all(d.sensordata[idx.touch_adr] > 5.0)  # both feet carry the weight (N)
    assert d.xpos[idx.torso_body, 2] > 0.3


@pytest.mark.parametrize("name", TERRAINS)
def test_terrain_height_matches_formula(name):
    x = np.linspace(-0.5, 2.0, 201)
    h, x0, L = 0.055, T.SLOPE_START_X, 0.5

    def rise(x):
        return np.where(x < x0, 0, np.where(x > x0 + L, 1, (1 - np.cos(np.pi * (x - x0) / L)) / 2))

    expected = {
        "flat": np.zeros_like(x),
        "up": h * rise(x),
        "down": h * (1 - rise(x)),
        "sine": h * (1 - rise(x) + rise(x - L)),
        "up_low": h / 2 * rise(x),
        "down_low": h / 2 * (1 - rise(x)),
    }[name]
    np.testing.assert_allclose(T.height_np(x, name), expected, atol=1e-6)


def test_slope_is_steepest_midway_at_9_8_degrees():
    mid = jnp.float32(T.SLOPE_START_X + T.SLOPE_LENGTH / 2)
    assert math.degrees(math.atan(float(T.slope(mid, T.terrain_id("up"))))) == pytest.approx(
        9.8, abs=0.01
    )
    pos, quat = T.contact_planes(jnp.array([[float(mid), 0.1, 0.2]]), T.terrain_id("down"))
    normal = np.zeros(3)
    mujoco.mju_rotVecQuat(normal, np.array([0.0, 0.0, 1.0]), np.asarray(quat[0], float))
    s = float(T.slope(mid, T.terrain_id("down")))
    np.testing.assert_allclose(normal, np.array([-s, 0, 1]) / math.hypot(s, 1), atol=1e-6)
    assert float(pos[0, 2]) == pytest.approx(0.0275, abs=1e-6)


def test_scenarios_build_and_bad_input_names_the_field():
    assert SCENARIOS["updown"].terrains == ("up", "down")
    assert SCENARIOS["updown"].max_forward_m == 0.8
    assert SCENARIOS["flat"].duration_s == 30.0 and SCENARIOS["flat"].c_fall == 1.0
    for s in SCENARIOS.values():
        assert s.c_nan == 10.0
        for t in s.terrains:
            initial_data(default_model(), t, CPGConfig())  # every stage's start state builds
    with pytest.raises(ValueError, match="terrains.*bumpy"):
        Scenario(terrains=("bumpy",))
    with pytest.raises(ValueError, match="duration_s"):
        Scenario(duration_s=-1.0)
    with pytest.raises(ValueError, match="control_dt"):
        CPGConfig(control_dt=0.021)  # no whole number of control periods per cycle
    with pytest.raises(ValueError, match="control_dt"):
        SimConfig(cpg=CPGConfig(control_dt=0.01))  # 2.5 physics steps of 4 ms


def test_down_slope_starts_on_the_plateau():
    d = initial_data(default_model(), "down", CPGConfig())
    assert d.qpos[2] == pytest.approx(
        initial_data(default_model(), "flat", CPGConfig()).qpos[2] + 0.055
    )


def test_feet_parallel_rule():
    z = jnp.array([[0.1, 0.05, 0.4, 0.9], [0.0, 0.0, 0.2, 0.3]])
    q = leg_targets(z)  # LEG_JOINTS order
    np.testing.assert_allclose(q[:, 4], z[:, 3] - z[:, 2], rtol=1e-6)  # ankle pitch
    np.testing.assert_allclose(q[:, 5], -z[:, 0])  # ankle roll


def test_seed_texts_are_the_gait_through_the_interpreter():
    cfg = GPConfig()
    n = 10
    programs = parse_population(gait.seed_texts(n), cfg)
    params = gait.variants(n)
    key = jax.random.PRNGKey(0)
    z = jax.random.uniform(key, (n, 2, 4), minval=-0.5, maxval=1.0)
    k = jax.random.randint(jax.random.fold_in(key, 1), (n,), 0, 1000)
    inputs = jax.vmap(lambda zi, ki: program_inputs(zi, ki, jnp.zeros(8), CPGConfig()))(z, k)
    expected = jax.vmap(gait.gait_rhs)(params, inputs)
    ops = jnp.broadcast_to(jnp.asarray(programs.ops)[:, None], (n, 2, 4, cfg.length))
    consts = jnp.broadcast_to(jnp.asarray(programs.consts)[:, None], ops.shape)
    got = evaluate_batch(dataclasses.replace(programs, ops=ops, consts=consts), inputs, cfg)
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)
