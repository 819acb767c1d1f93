"""The batched MJX rollout, checked against MuJoCo C (population 8, CPU).

Two evaluators are compiled for the whole module (compile time dominates on CPU): the
hand-tuned gait on 30 s of flat ground, and GP programs on a 1 s scenario holding every
terrain as a stage. The check of sensors in every physics step compares against the
second, so it compiles only its own variant; the worlds sharded over two devices run the toy
physics (conftest.py).
"""

import dataclasses
import functools
import os
import pickle
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxgp.analysis import plausibility
from mjxgp.gp import GPConfig, init_population, lower, parse, parse_population
from mjxgp.sim import SCENARIOS, TERRAINS, Scenario, SimConfig, gait, make_evaluator
from mjxgp.sim.cpg import touching
from mjxgp.sim.fitness import fitness
from mjxgp.sim.physics import build_model
from mjxgp.sim.reference import simulate_stage
from mjxgp.sim.rollout import capacities, lowered_rhs

N = 8


@pytest.fixture(scope="module")
def gait_flat():
    """MJX and MuJoCo C results of the 8 first seed programs over the paper's 30 s, through the
    training's own path (the lowered GP interpreter), recorded. Feedback is off: the seeds are
    open loop, and with it off the two paths' program inputs can be compared bit for bit."""
    cfg = GPConfig()
    programs = parse_population(gait.seed_texts(N), cfg)
    result = make_evaluator(SCENARIOS["flat"], record=True, feedback=False)(programs)
    seed0 = jax.tree.map(lambda x: x[0], lower(programs))
    rhs = functools.partial(lowered_rhs, cfg=cfg)
    c_base = simulate_stage(rhs, seed0, SCENARIOS["flat"], 0, feedback=False)
    return jax.device_get(result), c_base


def test_mjx_and_mujoco_c_feed_bit_identical_program_inputs(gait_flat):
    """The phase comes from the integer control step and z from the same arithmetic, so over a
    whole stage both paths give the programs the same bits (issue 10)."""
    r, c = gait_flat
    mjx_inputs = r.trajectory.inputs[0, 0]
    assert mjx_inputs.shape == c.inputs.shape == (1500, 2, 11)
    np.testing.assert_array_equal(mjx_inputs, c.inputs)
    assert np.all(mjx_inputs[::50, 0, 0] == 0.0)  # the left phase wraps to exactly 0


def test_seed_gait_walks_in_mjx(gait_flat):
    r, _ = gait_flat
    assert r.forward.shape == (N, 1) and r.fitness.shape == (N,)
    assert r.forward[0, 0] >= 0.3  # issue 2: at least 0.3 m in 30 s
    assert abs(r.lateral[0, 0]) < 0.1
    assert not r.fell[0, 0] and not r.invalid[0]
    assert r.fitness[0] == pytest.approx(r.forward[0, 0] - abs(r.lateral[0, 0]))


def test_seed_gait_walks_in_mujoco_c_and_agrees_with_mjx(gait_flat):
    r, c = gait_flat
    assert c.forward >= 0.3 and abs(c.lateral) < 0.1 and not c.fell and not c.invalid
    # Same model, settings and controller code; float32 (MJX) against float64 (C) over 7500
    # contact-rich steps drifts by a few cm, so 5 cm (under 10 % of the walk) is the bound.
    assert abs(r.forward[0, 0] - c.forward) < 0.05
    assert abs(r.lateral[0, 0] - c.lateral) < 0.05


def test_mjx_and_mujoco_c_record_the_same_feet(gait_flat):
    """The touch sensors' force, the soles and their height above the ground, as the two
    engines record them, and the plausibility figures made from them."""
    r, c = gait_flat
    tr = jax.tree.map(lambda a: a[0, 0], r.trajectory)
    np.testing.assert_allclose(tr.soles[0], c.soles[0], atol=1e-5)  # the same start
    np.testing.assert_allclose(tr.sole_height[0], c.sole_height[0], atol=1e-5)
    assert np.median(c.foot_force.sum(-1)) > 20.0  # the robot's weight, 28 N, on its soles
    m = build_model(SimConfig())
    mjx_fig = plausibility.figures(tr, plausibility.body_clearance(m, tr.qpos, "flat"))
    c_fig = plausibility.figures(c, plausibility.body_clearance(m, c.qpos, "flat"))
    # over the 30 s: stance slip 0.218 against 0.219 m, step height 3.16 against 3.15 mm
    np.testing.assert_allclose(mjx_fig["stance_slip_m"], c_fig["stance_slip_m"], atol=0.01)
    np.testing.assert_allclose(mjx_fig["step_height_m"], c_fig["step_height_m"], atol=5e-4)
    assert c_fig["stance_slip_m"] > 0.05 and c_fig["step_height_m"] > 0.001  # both measure
    np.testing.assert_allclose(
        mjx_fig["min_foot_separation_m"], c_fig["min_foot_separation_m"], atol=1e-3
    )
    # the lowest part but the soles (the ankle links, 22.5 mm up standing) stays clear
    np.testing.assert_allclose(
        mjx_fig["min_body_clearance_m"], c_fig["min_body_clearance_m"], atol=1e-3
    )
    assert 0.005 < c_fig["min_body_clearance_m"] < 0.0225


def test_c_marks_the_period_that_ends_a_stage_inactive_as_mjx_does():
    """The MJX rollout records a period active only if the stage goes on after it
    (rollout.period_record after end_period); so must the reference path, or its plausibility
    figures take in the fall's own period and MJX and C are not compared like for like."""
    seed, rhs = gait.hand_tuned(), gait.gait_rhs
    short = Scenario(terrains=("flat",), duration_s=0.2)
    r = simulate_stage(rhs, seed, short, 0, SimConfig(fall_height=0.4))  # the start is a fall
    assert r.fell and r.active.shape == (10,) and not r.active.any()
    stop = Scenario(terrains=("flat",), duration_s=10.0, max_forward_m=0.01)
    r = simulate_stage(rhs, seed, stop, 0)
    ends = int(np.argmin(r.active))  # the period that reached 0.01 m
    assert not r.fell and r.forward >= 0.01 and ends > 0
    assert r.active[:ends].all() and not r.active[ends:].any()


def test_accurate_settings_keep_the_controller_the_fall_and_the_v_nan_rules():
    from mjxgp.sim.cpg import CPGConfig
    from mjxgp.sim.reference import ACCURATE, accurate_for

    run = SimConfig(
        cpg=CPGConfig(frequency_hz=0.5),
        fall_height=0.15,
        timestep=0.01,
        nan_after_end=True,
        leg_contact_falls=False,
    )
    acc = accurate_for(run)
    assert acc.cpg == run.cpg and (acc.fall_height, acc.fall_tilt_deg) == (0.15, 50.0)
    assert acc.nan_after_end and not ACCURATE.nan_after_end
    assert not acc.leg_contact_falls and ACCURATE.leg_contact_falls
    back = dict(
        cpg=ACCURATE.cpg,
        fall_height=ACCURATE.fall_height,
        nan_after_end=False,
        leg_contact_falls=True,
    )
    assert dataclasses.replace(acc, **back) == ACCURATE


def test_fast_settings_do_not_change_the_gait():
    """MuJoCo C with the model's fast MJX settings against accurate ones (1 ms, 100 solver
    iterations, 50 line-search iterations)."""
    fast = simulate_stage(gait.gait_rhs, gait.hand_tuned(), SCENARIOS["flat"], 0)
    accurate = simulate_stage(
        gait.gait_rhs,
        gait.hand_tuned(),
        SCENARIOS["flat"],
        0,
        SimConfig(timestep=0.001, iterations=100, ls_iterations=50),
    )
    assert not fast.fell and not accurate.fell
    assert abs(fast.forward - accurate.forward) < 0.15 * accurate.forward
    assert abs(fast.lateral - accurate.lateral) < 0.05


ALL_TERRAINS = Scenario(terrains=TERRAINS, duration_s=1.0, max_forward_m=0.8, c_fall=0.2)
EXPLODING = ("exp(exp(exp(z * 60)))", "z / 0", "phi * 60 * 60", "exp(60) * phidot")
# both hip rolls driven inward while the ramp carries the posture there: the legs touch at
# 0.42 s (MuJoCo C, every terrain), before any joint leaves its range
CROSSING = ("-50 * (z + 5)", "0", "0", "0")


@pytest.fixture(scope="module")
def gp_programs():
    """Two seeds, random programs, CROSSING at N - 2 and EXPLODING at N - 1."""
    cfg = GPConfig()
    pop = init_population(
        jax.random.PRNGKey(0), cfg, N, True, parse_population(gait.seed_texts(2), cfg)
    )
    for i, texts in ((N - 2, CROSSING), (N - 1, EXPLODING)):
        prog = [parse(t, cfg) for t in texts]
        ops = pop.ops.at[i].set(jnp.stack([b.ops for b in prog]))
        consts = pop.consts.at[i].set(jnp.stack([b.consts for b in prog]))
        pop = dataclasses.replace(pop, ops=ops, consts=consts)
    return pop


@pytest.fixture(scope="module")
def all_terrains_evaluator():
    return make_evaluator(ALL_TERRAINS, record=True)


@pytest.fixture(scope="module")
def gp_all_terrains(gp_programs, all_terrains_evaluator):
    return jax.device_get(all_terrains_evaluator(gp_programs))


def test_a_scenario_of_the_same_shape_shares_the_compile(
    gp_programs, gp_all_terrains, all_terrains_evaluator
):
    """The terrains, the early stop and eq. 8's coefficients are data of the compiled
    evaluation: the stages in reverse order give the results in reverse order, with the
    new coefficients, and nothing is compiled again. Another duration is refused."""
    flipped = dataclasses.replace(
        ALL_TERRAINS, terrains=TERRAINS[::-1], max_forward_m=None, c_fall=0.7, c_nan=3.0
    )
    before = all_terrains_evaluator.core._cache_size()
    ev = all_terrains_evaluator.on(flipped)
    r = jax.device_get(ev(gp_programs))
    assert all_terrains_evaluator.core._cache_size() == before
    a = gp_all_terrains
    for f in ("forward", "lateral", "fell"):
        np.testing.assert_array_equal(getattr(r, f), getattr(a, f)[:, ::-1], err_msg=f)
    np.testing.assert_array_equal(r.trajectory.qpos, a.trajectory.qpos[:, ::-1])
    expected = fitness(a.forward, a.lateral, a.fell, a.invalid, 0.7, 3.0)
    np.testing.assert_allclose(r.fitness, expected, rtol=1e-6, atol=1e-7)  # summed reversed
    assert np.all(a.forward < ALL_TERRAINS.max_forward_m)  # so the limit's removal is moot
    # the early stop is data too: at 0.1 mm, the worlds that went further stop there
    stop = jax.device_get(ev.on(dataclasses.replace(flipped, max_forward_m=1e-4))(gp_programs))
    assert all_terrains_evaluator.core._cache_size() == before
    went = r.forward > 1e-3
    assert went.any() and np.all(stop.forward[went] >= 1e-4)
    assert np.all(stop.forward[went] < r.forward[went])
    with pytest.raises(ValueError, match="do not fit"):
        all_terrains_evaluator.on(dataclasses.replace(ALL_TERRAINS, duration_s=2.0))


def test_population_rollout_on_every_terrain(gp_all_terrains):
    r = gp_all_terrains
    s = len(TERRAINS)
    assert r.fitness.shape == (N,) and r.forward.shape == (N, s) and r.fell.shape == (N, s)
    assert np.all(np.isfinite(r.fitness))
    assert np.all(np.isfinite(r.forward)) and np.all(np.isfinite(r.lateral))
    steps = SimConfig().cpg.periods(ALL_TERRAINS.duration_s)
    assert r.trajectory.com.shape == (N, s, steps, 3)
    assert r.trajectory.foot_force.shape == (N, s, steps, 2)
    # the seeds stand during the first second of their ramp on every terrain
    assert not r.fell[:2].any() and not r.invalid[:2].any()
    assert np.all(touching(r.trajectory.foot_force[:2, :, -1], SimConfig().cpg))
    # the centre of mass starts above the stage's own ground: 5.5 cm higher on the plateaus
    z0 = r.trajectory.com[0, :, 0, 2]
    assert z0[TERRAINS.index("down")] - z0[TERRAINS.index("flat")] == pytest.approx(
        0.055, abs=0.005
    )


def test_exploding_controller_is_flagged_and_penalised(gp_all_terrains):
    r = gp_all_terrains
    assert r.invalid[N - 1]
    assert np.isfinite(r.fitness[N - 1])
    assert r.fitness[N - 1] <= -ALL_TERRAINS.c_nan + 1.0


def test_legs_touching_end_the_stage_as_a_fall(gp_programs, gp_all_terrains):
    """sim.leg_contact_falls (the default): the first physics step with the legs touching
    ends the stage as a fall, in MJX and in MuJoCo C alike; without the rule the robot stands
    on with its legs pressed together."""
    i, r = N - 2, gp_all_terrains
    assert r.fell[i].all() and not r.invalid[i]
    t = r.trajectory
    ended = np.argmin(t.active[i], axis=-1)  # [S]: the period that ended each stage
    assert np.all(ended > 0)
    rows = np.arange(len(TERRAINS))
    assert np.all(t.leg_contact[i, rows, ended] > 0)  # it touched in that period
    assert not np.any(t.leg_contact[i] * t.active[i])  # and never while the stage ran
    assert not np.any(t.leg_contact[:2] * t.active[:2])  # the seeds' legs never touch
    rhs = functools.partial(lowered_rhs, cfg=GPConfig())
    one = jax.tree.map(lambda x: x[i], lower(gp_programs))
    c = {rule: simulate_stage(rhs, one, ALL_TERRAINS, 0, SimConfig(leg_contact_falls=rule))
         for rule in (True, False)}  # fmt: skip
    for rule, stage in c.items():
        assert stage.fell == rule
        touching = stage.leg_contact[stage.active] > 0
        assert touching.any() != rule  # without the rule it stands on, touching
    assert abs(int(np.argmin(c[True].active)) - int(ended[0])) <= 1  # the same period, or next


def test_sensors_once_per_period_change_only_round_off(gp_programs, gp_all_terrains):
    """With the sensors computed in a control period's last physics step only (the one the
    controller reads; the default), the physics is the same in exact arithmetic; the compiled
    loop differs, so float32 round-off may differ, by far less than a millimetre over a short
    stage. Every terrain, the first 10 periods (a stage's states do not depend on its length)."""
    short = dataclasses.replace(ALL_TERRAINS, duration_s=0.2)
    each = make_evaluator(short, SimConfig(sensors_each_substep=True), record=True)(gp_programs)
    a, b = jax.device_get(each).trajectory, gp_all_terrains.trajectory
    t = a.qpos.shape[2]
    ok = ~gp_all_terrains.invalid  # the exploding individual is restarted, not compared
    np.testing.assert_allclose(b.qpos[ok, :, :t], a.qpos[ok], atol=1e-5)
    np.testing.assert_allclose(b.inputs[ok, :, :t], a.inputs[ok], atol=1e-5)  # sensors read
    cpg = SimConfig().cpg
    touched = touching(a.foot_force, cpg)
    np.testing.assert_array_equal(touching(b.foot_force[:, :, :t], cpg), touched)
    assert np.any(touched) and np.ptp(a.qpos[0, 0, :, 0]) > 1e-4  # read, and it moved


SHARDED = textwrap.dedent(
    """
    import pickle, sys
    sys.path.insert(0, sys.argv[2])
    import jax, numpy as np
    from toy_physics import install
    from mjxgp.sim import make_evaluator
    assert len(jax.devices()) == 2, jax.devices()
    install(setattr)
    with open(sys.argv[1], "rb") as f:
        scenario, programs, expected = pickle.load(f)
    two = make_evaluator(scenario, record=True)(programs)
    for f, a in expected.items():
        b = np.asarray(getattr(two, f))
        assert a.shape == b.shape, (f, a.shape, b.shape)
        if a.dtype == bool:
            np.testing.assert_array_equal(a, b, err_msg=f)
        else:  # XLA vectorises a 4-world shard and an 8-world batch differently: round-off
            np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6, err_msg=f)
    assert len(two.fitness.sharding.device_set) in (1, 2)
    print("SHARDED-OK", np.asarray(two.forward).ravel()[:3])
    """
)


def test_two_devices_equal_one(gp_programs, toy_physics, tmp_path):
    """Sharding the worlds over two devices gives the one-device result: flags identical,
    displacements to float32 rounding. 7 individuals, so padding is used. Which world a slot
    holds is bookkeeping, so both sides run the toy physics (conftest.py; MJX's real step
    would compile for minutes in the subprocess). Runs in a subprocess with two forced CPU
    host devices (XLA reads the flag at start-up)."""
    n = N - 1
    programs = jax.device_get(jax.tree.map(lambda x: x[:n], gp_programs))
    one = jax.device_get(make_evaluator(ALL_TERRAINS, record=True)(programs))
    fields = ("fitness", "forward", "lateral", "fell", "invalid")
    expected = {f: np.asarray(getattr(one, f)) for f in fields}
    assert expected["fell"].any() and not expected["fell"].all()  # the toy worlds differ
    assert np.ptp(expected["forward"]) > 1e-3
    job = tmp_path / "sharded.pkl"
    job.write_bytes(pickle.dumps((ALL_TERRAINS, programs, expected)))
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, "-c", SHARDED, str(job), os.path.dirname(__file__)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert "SHARDED-OK" in out.stdout


def test_capacities_halve_to_the_device_count_then_zero():
    assert capacities(16, 0, 1) == [16, 0]
    assert capacities(16, 2, 1) == [16, 8, 4, 0]
    assert capacities(16, 9, 1) == [16, 8, 4, 2, 1, 0]
    assert capacities(12, 2, 4) == [12, 8, 4, 0]  # whole shards per device
    with pytest.raises(ValueError, match="compact_levels"):
        SimConfig(compact_levels=-1)


def test_compacting_finished_worlds_changes_no_outcome(gp_programs, toy_physics):
    """sim.compact_levels: the physics batch shrinks as worlds finish, and every world's
    outcome is the full batch's. With conftest's toy physics (the bookkeeping does not depend
    on the physics, and a real step compiles once per batch size) the worlds fall or reach
    the early stop at their own times on their own terrains; the batch goes from 48 worlds to
    24, and to none once all have finished, and the share of world-periods simulated is the
    one that the full batch's record of each world's end gives."""
    full_batch = make_evaluator(ALL_TERRAINS, record=True)
    compacting = make_evaluator(ALL_TERRAINS, SimConfig(compact_levels=1))
    went = jax.device_get(full_batch(gp_programs)).forward
    shares = []
    for stop in (0.8, *np.quantile(went, [0.3, 0.05])):
        scenario = dataclasses.replace(ALL_TERRAINS, max_forward_m=float(stop))
        full = jax.device_get(full_batch.on(scenario)(gp_programs))
        r = jax.device_get(compacting.on(scenario)(gp_programs))
        for f in ("fell", "invalid"):
            np.testing.assert_array_equal(getattr(r, f), getattr(full, f), err_msg=f)
        for f in ("forward", "lateral", "fitness"):  # round-off: another batch size (up to
            # 1.3e-6 m in the toy world of the capsule-feet model, 2e-6 m before the toy read
            # only the ground pairs' friction)
            np.testing.assert_allclose(getattr(r, f), getattr(full, f), atol=1e-5, err_msg=f)
        # live worlds before each period, from the full batch's record; capacities 48, 24, 0
        active = full.trajectory.active.reshape(-1, full.trajectory.active.shape[-1])
        live = [active.shape[0], *np.sum(active, axis=0)[:-1]]
        sizes, level, simulated = capacities(active.shape[0], 1, 1), 0, 0
        for n_live in live:
            while level < len(sizes) - 1 and n_live <= sizes[level + 1]:
                level += 1
            simulated += sizes[level]
        assert r.simulated == pytest.approx(simulated / active.size, rel=1e-6)
        shares.append(float(r.simulated))
    assert 0.3 < shares[2] < shares[1] < min(shares[0], 0.9), shares  # every capacity used
    assert not np.any(active[:, -1])  # at the lowest stop every world finished
    assert np.any(full.fell) and not np.all(full.fell)
    assert len(np.unique(np.round(full.forward, 4))) > 10  # worlds of their own


def test_v_nan_counts_while_the_stage_runs(toy_physics):
    """A program that commands an impossible joint position only late in the stage (hip yaw
    integrating a constant) scores v_nan when it gets there, but not once the stage has
    ended: with fall_height above the standing torso (0.33 m) the robot "falls" in its first
    period. sim.nan_after_end (the rule of older runs) counts it all the same. The MJX rollout
    (toy physics: v_nan does not depend on it here), its compacting variant and MuJoCo C."""
    late = ["-5.0*(z - 0.0)", "3.0", "-5.0*(z - 0.35)", "-5.0*(z - 0.7)"]
    never = ["-5.0*(z - 0.0)", "1.0", "-5.0*(z - 0.35)", "-5.0*(z - 0.7)"]
    cfg = GPConfig()
    programs = parse_population([late, never], cfg)
    scenario = Scenario(duration_s=1.0)
    ramp = dataclasses.replace(SimConfig().cpg, ramp_s=0.5)
    rhs = functools.partial(lowered_rhs, cfg=cfg)
    first = jax.tree.map(lambda x: x[0], lower(programs))
    for fall_height, after, want in ((0.2, False, True), (0.5, False, False), (0.5, True, True)):
        # the yawing feet meet: with the leg-contact rule that would be the fall this test
        # sets by fall_height alone
        sim = SimConfig(
            cpg=ramp, fall_height=fall_height, nan_after_end=after, leg_contact_falls=False
        )
        c = simulate_stage(rhs, first, scenario, 0, sim, feedback=False)
        assert c.fell == (fall_height > 0.33) and c.invalid == want, (fall_height, after)
        if fall_height < 0.33:  # the toy physics does not fall the way MuJoCo does
            continue
        for compact in (1, 0) if not after else (0,):  # compacting: the default rule only
            r = make_evaluator(scenario, dataclasses.replace(sim, compact_levels=compact))(programs)
            assert np.asarray(r.fell).all() and np.asarray(r.invalid).tolist() == [want, False]


def test_a_physics_blow_up_in_mujoco_c_scores_v_nan(monkeypatch, tmp_path):
    """mj_step resets a state that blew up, so it never shows as non-finite: the reference path
    reads MuJoCo's warnings instead, and scores v_nan and ends the stage as the MJX rollout
    does (there the world restarts from its start)."""
    from mjxgp.sim import reference

    steps = {"n": 0}
    ground = reference.place_ground

    def kicked(d, idx, tid):  # an impossible velocity before the 30th physics step
        steps["n"] += 1
        if steps["n"] == 30:
            d.qvel[:] = 1e12
        ground(d, idx, tid)

    monkeypatch.setattr(reference, "place_ground", kicked)
    monkeypatch.chdir(tmp_path)  # MuJoCo logs its warning to MUJOCO_LOG.TXT in the cwd
    r = simulate_stage(gait.gait_rhs, gait.hand_tuned(), Scenario(duration_s=0.4), 0)
    assert r.invalid and not r.fell
    ended = int(np.flatnonzero(~r.active)[0])
    assert ended == 5 and np.isfinite(r.forward)  # period 5 holds physics step 30
