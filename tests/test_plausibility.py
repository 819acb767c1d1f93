"""Plausibility figures of a recorded stage, on constructed recordings."""

import types

import numpy as np

from mjxgp.analysis import plausibility


def _rec(t=6):
    feet = np.zeros((t, 2, 3))
    feet[:, 0, 1], feet[:, 1, 1] = 0.037, -0.037
    return types.SimpleNamespace(
        soles=feet.copy(),
        sole_height=np.full((t, 2), 0.002),  # each sole 2 mm above the ground under it
        foot_force=np.full((t, 2), 14.0),  # standing on both feet, half the weight each
        feet_torso=feet,
        leg_contact=np.zeros(t),
        leg_force=np.zeros(t),
        torque_limited=np.zeros(t),
        speed_limited=np.zeros(t),
        joint_speed=np.ones((t, 2, 6)),
        active=np.ones(t, bool),
        clearance=np.full(t, 0.03),  # the lowest part but the soles 3 cm above the ground
    )


def _figures(rec):
    return plausibility.figures(rec, rec.clearance)


def _cells(fig) -> dict[str, str]:
    return dict(zip(plausibility.FIGURES, plausibility.row(fig), strict=True))


def test_straight_stance_is_plausible():
    fig = _figures(_rec())
    assert fig["min_foot_separation_m"] == np.float64(0.074)
    assert fig["leg_contact_share"] == 0 and fig["peak_joint_speed"] == 1
    assert fig["stance_slip_m"] == 0 and fig["step_height_m"] == 0  # no foot ever unloads
    assert not plausibility.crossed(fig) and not plausibility.in_ground(fig)
    assert _cells(fig)["min_body_clearance_m"] == "+0.030"


def test_stance_slip_counts_loaded_feet_that_slide_not_steps():
    """The left foot steps 0.05 m forward while unloaded, then slides 0.02 m while loaded;
    the right foot rocks 1 cm back and forth under load; the last period is after a fall."""
    rec = _rec(t=8)
    rec.soles[:, 0, 0] = [0.0, 0.02, 0.05, 0.05, 0.06, 0.07, 0.07, 0.5]
    rec.foot_force[:, 0] = [14.0, 0.0, 0.5, 14.0, 20.0, 14.0, 0.0, 14.0]
    rec.soles[:, 1, 0] = [0.0, 0.01, 0.0, 0.01, 0.0, 0.01, 0.0, 0.01]
    rec.active[7] = False
    fig = _figures(rec)
    np.testing.assert_allclose(fig["stance_slip_m"], 0.02 + 0.0)  # rocking ends where it began
    rec.foot_force[1:3, 0] = plausibility.STANCE_LOAD_N  # loaded at the threshold: one stance
    np.testing.assert_allclose(_figures(rec)["stance_slip_m"], 0.07)
    assert _cells(_figures(rec))["stance_slip_m"] == "0.070"


def test_step_height_is_the_mean_swing_peak_above_the_lowest_sole():
    """The left foot swings twice (peaks 2 and 4 cm above its lowest, 1 mm), the right once
    (1 cm above its lowest); the right's higher lift after the fall is ignored."""
    rec = _rec(t=9)
    rec.sole_height[:, 0] = [0.001, 0.021, 0.011, 0.001, 0.041, 0.002, 0.001, 0.001, 0.001]
    rec.foot_force[:, 0] = [14.0, 0.0, 3.0, 14.0, 0.0, 14.0, 14.0, 14.0, 14.0]
    rec.sole_height[:, 1] = [0.003, 0.003, 0.003, 0.003, 0.003, 0.003, 0.013, 0.003, 0.5]
    rec.foot_force[:, 1] = [14.0, 14.0, 14.0, 14.0, 14.0, 14.0, 0.0, 14.0, 0.0]
    rec.active[8] = False
    fig = _figures(rec)
    np.testing.assert_allclose(fig["step_height_m"], (0.02 + 0.04 + 0.01) / 3)
    assert _cells(fig)["step_height_m"] == "0.023"


def test_stance_load_is_a_quarter_of_the_models_weight():
    from mjxgp.sim.physics import SimConfig, build_model

    weight = float(build_model(SimConfig()).body_mass.sum()) * 9.81
    np.testing.assert_allclose(plausibility.STANCE_LOAD_N, weight / 4, rtol=0.05)


def test_crossing_and_limits_count_only_while_active():
    rec = _rec()
    rec.feet_torso[2, 0, 1] = -0.05  # the left foot to the right of the right one
    rec.feet_torso[5, 0, 1] = -0.5  # after the fall: ignored
    rec.leg_contact[1] = 0.4
    rec.leg_force[1], rec.leg_force[5] = 3.0, 99.0
    rec.torque_limited[:2] = 0.5
    rec.joint_speed[3, 1, 2] = 13.0
    rec.active[5] = False
    fig = _figures(rec)
    np.testing.assert_allclose(fig["min_foot_separation_m"], -0.05 + 0.037)
    np.testing.assert_allclose(fig["leg_contact_share"], 0.4 / 5)
    assert fig["peak_leg_force_n"] == 3.0 and fig["peak_joint_speed"] == 13.0
    np.testing.assert_allclose(fig["torque_limited_share"], 1.0 / 5)
    assert plausibility.crossed(fig)
    cells = plausibility.row(fig)
    assert cells[0] == "-0.013" and cells[1] == "8.00 %"


def test_batched_and_never_active():
    recs = [_rec(), _rec()]
    batch = types.SimpleNamespace(
        **{k: np.stack([getattr(r, k) for r in recs]) for k in vars(recs[0])}
    )
    batch.active[1] = False
    fig = _figures(batch)
    assert fig["min_foot_separation_m"].shape == (2,)
    assert np.isnan(fig["min_foot_separation_m"][1]) and np.isnan(fig["leg_contact_share"][1])
    for name in ("stance_slip_m", "step_height_m"):
        assert fig[name][0] == 0 and np.isnan(fig[name][1])
    assert plausibility.row(fig, (1,))[0] == "n/a"


def _standing():
    from mjxgp.sim.physics import SimConfig, build_model, initial_data

    m = build_model(SimConfig())
    return m, initial_data(m, "flat", SimConfig().cpg).qpos.copy()


def test_body_clearance_is_the_lowest_part_above_the_ground():
    """Standing, the lowest part but the feet is the ankle links' underside (the ankle 33.5 mm
    above the soles, resting 1 mm above the ground; the link 12 mm below the ankle); lowered
    15 cm, they go 12.75 cm into the ground; a foot rolled over its edge does not
    count (its box is the sole's); two poses at once keep their shape."""
    m, q = _standing()
    np.testing.assert_allclose(plausibility.body_clearance(m, q, "flat"), 0.0225, atol=1e-6)
    knelt = q.copy()
    knelt[2] -= 0.15
    rolled = q.copy()
    rolled[m.jnt_qposadr[m.joint("l_ankle_roll").id]] = 0.6  # the box's edge 19 mm under
    both = plausibility.body_clearance(m, np.stack([[knelt, rolled]]), "flat")
    assert both.shape == (1, 2)
    np.testing.assert_allclose(both, [[0.0225 - 0.15, 0.0225]], atol=1e-6)
    names = {m.geom(g).name for g in plausibility.body_geoms(m)}
    assert {"torso", "head", "l_thigh", "r_shank"} <= names
    assert not names & {"l_foot", "r_foot", "l_toe_out", "floor_visual", "ground_l_toe_out"}


def test_body_clearance_is_measured_against_the_terrain_under_each_point():
    """On the slope up, at the top (5.5 cm higher), the same pose raised 5.5 cm clears the
    ground as on the flat; left at flat-ground height it is 3.25 cm into the slope."""
    from mjxgp.sim.terrain import SLOPE_HEIGHT, SLOPE_LENGTH, SLOPE_START_X

    m, q = _standing()
    top = q.copy()
    top[0] = SLOPE_START_X + SLOPE_LENGTH + 0.2
    low = plausibility.body_clearance(m, top, "up")
    top[2] += SLOPE_HEIGHT
    np.testing.assert_allclose(plausibility.body_clearance(m, top, "up"), 0.0225, atol=1e-6)
    np.testing.assert_allclose(low, 0.0225 - SLOPE_HEIGHT, atol=1e-6)


def test_in_ground_flags_a_part_below_the_ground_while_active():
    rec = _rec()
    rec.clearance[2] = -0.004  # a knee 4 mm into the ground
    rec.clearance[5] = -0.2  # after the fall: ignored
    rec.active[5] = False
    fig = _figures(rec)
    np.testing.assert_allclose(fig["min_body_clearance_m"], -0.004)
    assert plausibility.in_ground(fig) and not plausibility.crossed(fig)
    assert _cells(fig)["min_body_clearance_m"] == "-0.004"
    assert plausibility.impossible(fig) == "body in ground"


def test_table_rows_name_what_is_impossible():
    """One row per stage, as many cells as the heading, the last naming the impossible."""
    recs = [_rec(), _rec()]
    recs[1].feet_torso[3, 0, 1] = -0.05  # stage 1: the feet cross
    recs[1].clearance[4] = -0.01  # and a part goes into the ground
    stages = types.SimpleNamespace(
        **{k: np.stack([getattr(r, k) for r in recs]) for k in vars(recs[0])}
    )
    fig = _figures(stages)  # figures f[S]: a MuJoCo C replay's layout
    head = plausibility.table_head(["solution", "stage", "engine"])
    rows = plausibility.solution_rows("run0 c1", ["up", "down"], "MuJoCo C", fig, None)
    assert [r.count("|") for r in rows] == [head[0].count("|")] * 2
    assert rows[0].endswith("| - |")
    assert rows[1].endswith("| legs crossed or touching, body in ground |")
