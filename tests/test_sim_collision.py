"""Issue 10: the legs collide with each other, and the servos are the published MX-28.

A crossed-leg pose (both hip rolls inward) must touch in MuJoCo C and in MJX, with a positive
normal force once stepped; a standing pose must not. One small MJX compile (mjx.step, CPU).
"""

import jax
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from mjxgp.sim import CPGConfig
from mjxgp.sim.model import (
    FOOT_CAPSULES,
    LEGS,
    MODEL_PATH,
    default_model,
    foot_capsule_names,
    leg_leg,
    robot_index,
    robot_model,
)
from mjxgp.sim.physics import initial_data
from mjxgp.sim.reference import leg_contact_force, leg_pairs

CROSSED_ROLL = -0.48  # rad, both hips: the evolved champion of issue 10, feet moved inward


def crossed(m: mujoco.MjModel) -> mujoco.MjData:
    """The start posture with both hip rolls at CROSSED_ROLL, the servos holding it."""
    idx = robot_index(m)
    d = initial_data(m, "flat", CPGConfig())
    roll = idx.leg_qpos[:, 1]
    d.qpos[roll] = CROSSED_ROLL
    d.ctrl[idx.leg_ctrl[:, 1]] = CROSSED_ROLL
    mujoco.mj_forward(m, d)
    return d


def c_leg_contacts(m: mujoco.MjModel, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
    """(dist f[k], normal force f[k]) of the leg-leg contacts MuJoCo C found."""
    c = d.contact[: d.ncon]
    mask = leg_leg(robot_index(m), np.asarray(c.geom1), np.asarray(c.geom2))
    return np.asarray(c.dist)[mask], d.efc_force[np.asarray(c.efc_address)[mask]]


def test_leg_geoms_are_indexed_and_pairs_are_frictionless():
    m = default_model()
    idx = robot_index(m)
    assert idx.leg_geoms.shape == (2, 3)
    for side, row in zip(LEGS, idx.leg_geoms, strict=True):
        assert [m.geom(g).name for g in row] == [f"{side}_thigh", f"{side}_shank", f"{side}_foot"]
    legs = leg_leg(idx, m.pair_geom1, m.pair_geom2)
    assert legs.sum() == 7
    assert np.all(m.pair_dim[legs] == 1)  # one constraint row per contact (model header)
    # arms, torso and head collide with nothing
    for g in range(m.ngeom):
        assert m.geom_contype[g] == 0 and m.geom_conaffinity[g] == 0


def test_crossed_legs_collide_in_mujoco_c():
    m = default_model()
    d = crossed(m)
    dist, _ = c_leg_contacts(m, d)
    assert dist.size >= 1 and np.all(dist < 0)
    mujoco.mj_step(m, d)
    dist, force = c_leg_contacts(m, d)
    assert dist.size >= 1 and np.any(force[dist < 0] > 0.1)  # N: the legs push apart


def test_standing_has_no_leg_contact_in_mujoco_c():
    m = default_model()
    idx = robot_index(m)
    d = initial_data(m, "flat", CPGConfig())
    for _ in range(250):  # 1 s standing crouched, the servos holding the start posture
        mujoco.mj_step(m, d)
        assert c_leg_contacts(m, d)[0].size == 0
    for side in range(2):  # and with straight legs
        d.qpos[idx.leg_qpos[side]] = 0.0
    mujoco.mj_forward(m, d)
    assert c_leg_contacts(m, d)[0].size == 0


def test_reference_leg_force_is_the_leg_contacts_normal_force():
    """The MuJoCo C replay's leg-leg force (a table lookup per contact) sums the normal forces
    of the contacts that leg_leg names: positive with the legs crossed, none standing."""
    m = default_model()
    idx = robot_index(m)
    pairs = leg_pairs(m, idx)
    np.testing.assert_array_equal(
        pairs[m.pair_geom1, m.pair_geom2], leg_leg(idx, m.pair_geom1, m.pair_geom2)
    )
    np.testing.assert_array_equal(pairs, pairs.T)
    d = crossed(m)
    mujoco.mj_step(m, d)
    dist, force = c_leg_contacts(m, d)
    assert force[dist < 0].sum() > 0.1
    assert leg_contact_force(m, d, pairs) == pytest.approx(force[dist < 0].sum(), rel=1e-9)
    d = initial_data(m, "flat", CPGConfig())
    mujoco.mj_step(m, d)
    assert leg_contact_force(m, d, pairs) == 0.0


def test_leg_contacts_in_mjx():
    m = default_model()
    idx = robot_index(m)
    mx = mjx.put_model(m)
    step = jax.jit(mjx.step)

    def contacts(d: mujoco.MjData):
        dx = step(mx, mjx.put_data(m, d))  # constraint forces of the state put in
        c = dx._impl.contact
        mask = np.asarray(leg_leg(idx, c.geom1, c.geom2))
        dist = np.asarray(c.dist)[mask]
        force = np.asarray(dx._impl.efc_force)[np.asarray(c.efc_address)[mask]]
        return dist, force, dx

    dist, force, dx = contacts(crossed(m))
    assert dist.size == 12  # the fixed contact slots of the 7 pairs (model header)
    assert np.any(dist < 0)
    assert np.all(force[dist < 0] > 0) and np.any(force > 0.1)
    assert np.all(force[dist > 0] == 0)
    # MJX has the servo's static friction too: one frictionloss row per joint
    kinds = np.asarray(dx._impl.efc_type)
    assert (kinds == mujoco.mjtConstraint.mjCNSTR_FRICTION_DOF).sum() == 20

    dist, force, _ = contacts(initial_data(m, "flat", CPGConfig()))
    assert np.all(dist > 0.005) and np.all(force == 0)


def test_capsule_feet_stand_in_for_the_foot_box_in_leg_pairs_only():
    box, caps = robot_model(True), robot_model(True, capsule_feet=True)
    np.testing.assert_array_equal(caps.body_mass, box.body_mass)  # massless stand-ins
    np.testing.assert_array_equal(caps.body_inertia, box.body_inertia)
    idx = robot_index(caps)
    assert idx.leg_geoms.shape == (2, 3 + FOOT_CAPSULES)
    legs = leg_leg(idx, caps.pair_geom1, caps.pair_geom2)
    # thigh/shank 4 pairs; each shank against the other foot's capsules; capsules x capsules
    assert legs.sum() == 4 + 2 * FOOT_CAPSULES + FOOT_CAPSULES**2
    assert np.all(caps.pair_dim[legs] == 1)
    assert (~legs).sum() == 8  # the sole spheres' ground pairs, unchanged
    foot_ids = {caps.geom(f"{s}_foot").id for s in LEGS}
    assert not foot_ids & {*caps.pair_geom1, *caps.pair_geom2}
    for side in LEGS:  # inside the box's outline, reaching its faces
        b = caps.geom(f"{side}_foot")
        half = b.size
        ends = []
        for name in foot_capsule_names(side):
            g = caps.geom(name)
            assert g.bodyid == b.bodyid and g.group == 3 and g.contype == 0
            r, half_len = g.size[0], g.size[1]
            ends.append(g.pos - b.pos + [half_len + r, r, r])
            ends.append(g.pos - b.pos - [half_len + r, r, r])
        np.testing.assert_allclose(np.max(ends, 0), half, atol=1e-9)
        np.testing.assert_allclose(np.min(ends, 0), -half, atol=1e-9)


def test_capsule_feet_touch_where_the_foot_box_does():
    """Over random leg poses, the stand-in capsules find a leg contact whenever the box model
    finds one deeper than the capsules' rounded corners cut off, and never where it has none."""
    box, caps = robot_model(True), robot_model(True, capsule_feet=True)
    ranges = robot_index(box).leg_range
    poses = np.random.default_rng(0).uniform(
        ranges[..., 0], ranges[..., 1], (1000, *ranges.shape[:2])
    )
    depth = {}
    for name, m in (("box", box), ("caps", caps)):
        idx, d, rows = robot_index(m), mujoco.MjData(m), []
        for q in poses:  # the same poses for both
            d.qpos[:] = m.qpos0
            d.qpos[idx.leg_qpos] = q
            mujoco.mj_forward(m, d)
            dist, _ = c_leg_contacts(m, d)
            rows.append(dist.min(initial=np.inf))
        depth[name] = np.array(rows)
    touching = depth["box"] < 0
    assert touching.sum() > 100  # random poses often cross the legs
    # the rounded ends cut up to 6.6 mm off the box's corners (0.3 % of touching poses)
    assert np.all(depth["caps"][depth["box"] < -0.007] < 0)
    assert not np.any((depth["caps"] < 0) & ~touching)  # the capsules lie inside the box
    assert np.mean(depth["caps"][touching] < 0) > 0.95


def test_servo_is_the_published_mx28():
    m = default_model()
    hinge = m.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
    dof = m.jnt_dofadr[hinge]
    assert hinge.sum() == 20
    np.testing.assert_allclose(m.actuator_forcerange, [[-2.5, 2.5]] * 20)  # stall torque
    np.testing.assert_allclose(m.actuator_gainprm[:, 0], 20.0)  # kp (ours)
    np.testing.assert_allclose(m.dof_frictionloss[dof], 0.025)  # static friction
    np.testing.assert_allclose(m.dof_armature[dof], 0.01)
    # torque-speed line through the stall torque and the no-load speed, friction included
    np.testing.assert_allclose((2.5 - 0.025) / m.dof_damping[dof], 12.26, rtol=1e-3)


def test_servo_no_load_speed():
    """A servo at full error with nothing to move but its link (torso fixed in the air, no
    gravity) settles at the published no-load speed of 12.26 rad/s."""
    spec = mujoco.MjSpec.from_file(str(MODEL_PATH))
    spec.option.gravity = [0, 0, 0]
    spec.delete(spec.joint("root"))
    spec.body("torso").pos = [0, 0, 1.5]
    spec.joint("head_pan").range = [-100, 100]
    m = spec.compile()
    d = mujoco.MjData(m)
    q, v = m.jnt_qposadr[m.joint("head_pan").id], m.jnt_dofadr[m.joint("head_pan").id]
    for _ in range(250):
        d.ctrl[m.actuator("head_pan").id] = d.qpos[q] + 1.0  # 8x the error that saturates
        mujoco.mj_step(m, d)
    assert d.qvel[v] == pytest.approx(12.26, abs=0.05)
