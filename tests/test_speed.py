"""Issue 16's speed levers as options: the fixed-arms model, the solver settings, the
sensors computed once per control period (checked in tests/test_sim_rollout.py, against
its compiled evaluator), and the benchmark's kernel census (CPU, small)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from mjxgp import speedbench
from mjxgp.sim import SimConfig, gait
from mjxgp.sim.model import ARM_HEAD_JOINTS, LEG_JOINTS, LEGS, robot_index, robot_model
from mjxgp.sim.physics import build_model, initial_data


def test_fixed_arms_welds_the_arms_where_their_servos_hold_them():
    full, fixed = robot_model(False), robot_model(True)
    assert (full.nv, full.nu, fixed.nv, fixed.nu) == (26, 20, 18, 12)
    assert np.isclose(fixed.body_subtreemass[0], full.body_subtreemass[0])
    for n in ARM_HEAD_JOINTS:
        with pytest.raises(KeyError):
            fixed.joint(n)
    # the legs keep their names, ranges and servos; only their addresses move
    a, b = robot_index(full), robot_index(fixed)
    np.testing.assert_array_equal(a.leg_range, b.leg_range)
    for s, side in enumerate(LEGS):
        for j, name in enumerate(LEG_JOINTS):
            assert fixed.actuator(b.leg_ctrl[s, j]).name == f"{side}_{name}"
            assert fixed.jnt_qposadr[fixed.joint(f"{side}_{name}").id] == b.leg_qpos[s, j]
    # at the start posture every body sits where the servo-held arms and head are
    cpg = SimConfig().cpg
    da, db = initial_data(full, "flat", cpg), initial_data(fixed, "flat", cpg)
    np.testing.assert_allclose(db.xpos, da.xpos, atol=1e-9)
    np.testing.assert_allclose(db.xquat, da.xquat, atol=1e-9)


def test_solver_options_reach_the_model_and_bad_ones_are_named():
    m = build_model(SimConfig(solver="cg", cone="elliptic", ls_iterations=3, disable=("limit",)))
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_CG
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    assert m.opt.ls_iterations == 3
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_LIMIT
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_EULERDAMP  # the model's own stays
    for bad in ({"solver": "pgs2"}, {"cone": "round"}, {"disable": ("limits",)}):
        with pytest.raises(ValueError, match=f"sim.{next(iter(bad))}"):
            SimConfig(**bad)


def test_lever_names_build_their_settings():
    base = SimConfig(fall_height=0.25)
    sim = speedbench.lever_sim("fixed_arms+cg+ls3+no_limits+sensors_once", base)
    assert (sim.fixed_arms, sim.solver, sim.ls_iterations) == (True, "cg", 3)
    assert sim.disable == ("limit",) and not sim.sensors_each_substep and sim.fall_height == 0.25
    assert speedbench.lever_sim("as_is", base).solver == "newton"
    assert speedbench.lever_sim("default", base) is base
    with pytest.raises(ValueError, match="unknown 'fast'"):
        speedbench.lever_sim("cg+fast", base)


def test_kernel_census_counts_loop_trips_and_chains():
    def f(x, n):
        return jax.lax.fori_loop(0, n, lambda i, y: jnp.sin(y) * 2.0 + y[::-1], x)

    def census(n):
        text = jax.jit(lambda x: f(x, n)).lower(jnp.ones(64)).compile().as_text()
        return speedbench.kernel_census(text)

    three, six = census(3), census(6)
    per_trip = (six["kernels"] - three["kernels"]) / 3
    assert per_trip >= 1 and three["kernels"] >= 3 * per_trip
    assert six["longest_chain"] > three["longest_chain"]
    assert sum(six["by_stage"].values()) == six["kernels"]


def test_traced_kernels_take_their_stage_from_the_census_and_graphs_take_none():
    stage_map = {"fusion.12": "solver", "loop_add_fusion": "collision"}
    assert speedbench.kernel_stage("fusion.12", stage_map) == "solver"
    assert speedbench.kernel_stage("fusion_12", stage_map) == "solver"  # ".N" spelled "_N"
    assert speedbench.kernel_stage("loop_add_fusion", stage_map) == "collision"
    assert speedbench.kernel_stage("fusion.13", stage_map) == "other"
    assert speedbench.kernel_stage("command_buffer_138", stage_map) == speedbench.COMMAND_BUFFER
    row = {
        "lever": "default",
        "nv": 18,
        "ncon": 20,
        "nefc": 68,
        "worlds": 500,
        "step_ms": 0.6,
        "kernels": 3,
        "longest_chain": 2,
        "kernels_by_stage": {"solver": 3},
        "device": {
            "kernels": 2,
            "busy_ns": 3e5,
            "span_ns": 4e5,
            "top": [],
            "by_stage_ns": {speedbench.COMMAND_BUFFER: 2e5, "solver": 1e5},
        },
    }
    lines = speedbench.profile_lines(row)
    assert any(speedbench.COMMAND_BUFFER in ln and "0.200 ms" in ln for ln in lines)


def test_adopted_defaults_walk_the_seed_gait_like_the_servo_held_robot():
    """The defaults (welded arms, 3 line-search steps, capsule feet) in MuJoCo C against the
    robot as built (servo-held arms, foot boxes) at accurate settings;
    tests/test_sim_rollout.py walks the defaults in MJX and checks MJX against MuJoCo C."""
    from mjxgp.bench import BenchConfig
    from mjxgp.sim import SCENARIOS
    from mjxgp.sim.reference import simulate_stage

    fast = simulate_stage(gait.gait_rhs, gait.hand_tuned(), SCENARIOS["flat"], 0)
    ref_sim = BenchConfig().reference
    assert not ref_sim.fixed_arms and ref_sim.solver == "newton"
    accurate = simulate_stage(gait.gait_rhs, gait.hand_tuned(), SCENARIOS["flat"], 0, ref_sim)
    assert SimConfig().fixed_arms and build_model(SimConfig()).opt.ls_iterations == 3
    assert SimConfig().capsule_feet and not ref_sim.capsule_feet  # the box is the robot as built
    assert not fast.fell and not accurate.fell and fast.forward >= 0.3
    assert abs(fast.forward - accurate.forward) < 0.15 * accurate.forward
    assert abs(fast.lateral - accurate.lateral) < 0.05
