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
    )


def _cells(fig) -> dict[str, str]:
    return dict(zip(plausibility.FIGURES, plausibility.row(fig), strict=True))


def test_straight_stance_is_plausible():
    fig = plausibility.figures(_rec())
    assert fig["min_foot_separation_m"] == np.float64(0.074)
    assert fig["leg_contact_share"] == 0 and fig["peak_joint_speed"] == 1
    assert fig["stance_slip_m"] == 0 and fig["step_height_m"] == 0  # no foot ever unloads
    assert not plausibility.crossed(fig)


def test_stance_slip_counts_loaded_feet_that_slide_not_steps():
    """The left foot steps 0.05 m forward while unloaded, then slides 0.02 m while loaded;
    the right foot rocks 1 cm back and forth under load; the last period is after a fall."""
    rec = _rec(t=8)
    rec.soles[:, 0, 0] = [0.0, 0.02, 0.05, 0.05, 0.06, 0.07, 0.07, 0.5]
    rec.foot_force[:, 0] = [14.0, 0.0, 0.5, 14.0, 20.0, 14.0, 0.0, 14.0]
    rec.soles[:, 1, 0] = [0.0, 0.01, 0.0, 0.01, 0.0, 0.01, 0.0, 0.01]
    rec.active[7] = False
    fig = plausibility.figures(rec)
    np.testing.assert_allclose(fig["stance_slip_m"], 0.02 + 0.0)  # rocking ends where it began
    rec.foot_force[1:3, 0] = plausibility.STANCE_LOAD_N  # loaded at the threshold: one stance
    np.testing.assert_allclose(plausibility.figures(rec)["stance_slip_m"], 0.07)
    assert _cells(plausibility.figures(rec))["stance_slip_m"] == "0.070"


def test_step_height_is_the_mean_swing_peak_above_the_lowest_sole():
    """The left foot swings twice (peaks 2 and 4 cm above its lowest, 1 mm), the right once
    (1 cm above its lowest); the right's higher lift after the fall is ignored."""
    rec = _rec(t=9)
    rec.sole_height[:, 0] = [0.001, 0.021, 0.011, 0.001, 0.041, 0.002, 0.001, 0.001, 0.001]
    rec.foot_force[:, 0] = [14.0, 0.0, 3.0, 14.0, 0.0, 14.0, 14.0, 14.0, 14.0]
    rec.sole_height[:, 1] = [0.003, 0.003, 0.003, 0.003, 0.003, 0.003, 0.013, 0.003, 0.5]
    rec.foot_force[:, 1] = [14.0, 14.0, 14.0, 14.0, 14.0, 14.0, 0.0, 14.0, 0.0]
    rec.active[8] = False
    fig = plausibility.figures(rec)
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
    fig = plausibility.figures(rec)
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
    fig = plausibility.figures(batch)
    assert fig["min_foot_separation_m"].shape == (2,)
    assert np.isnan(fig["min_foot_separation_m"][1]) and np.isnan(fig["leg_contact_share"][1])
    for name in ("stance_slip_m", "step_height_m"):
        assert fig[name][0] == 0 and np.isnan(fig[name][1])
    assert plausibility.row(fig, (1,))[0] == "n/a"
