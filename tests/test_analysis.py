"""mjxgp.analysis on the session's smoke run: loading, MJX replay vs stored fitness, the
feedback switch (against MuJoCo C's feedback=False), and the pure pieces of the checks.

All MJX replays here use the smoke run's own scenario and a batch of 32 (the smoke run's
R x C x P and replay.MIN_BATCH), so they share one compiled evaluator with tests/test_report.py
(a compile is ~30 s on CPU).
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from mjxgp import gp, runfolder
from mjxgp.analysis import checks, figures, replay, runs
from mjxgp.config import TrainConfig
from mjxgp.sim.gait import seed_texts


def test_load_run_latest_matches_summary(smoke_run) -> None:
    run = runs.load_run(smoke_run)
    summary = json.loads((smoke_run / "summary.json").read_text())
    assert run.generation == summary["generations"]
    assert [s.label for s in run.solutions] == ["run0 c1", "run0 c2", "run1 c1", "run1 c2"]
    for s, b in zip(run.solutions, summary["best"], strict=True):
        assert s.fitness == pytest.approx(b["fitness"], abs=0)
        assert list(s.infix) == b["infix"]
        np.testing.assert_array_equal(s.programs.ops, np.asarray(b["ops"]))
    text = runs.best_table(run.solutions)
    for name in gp.PROGRAM_NAMES:
        assert f"`{name}`" in text
    assert len(run.metrics) == run.cfg.generations * 4


def test_load_earlier_checkpoint(smoke_run) -> None:
    steps = runfolder.checkpoint_steps(smoke_run)
    assert len(steps) >= 2
    early = runs.load_run(smoke_run, checkpoint=steps[0])
    late = runs.load_run(smoke_run)
    assert early.generation == steps[0] < late.generation
    for a, b in zip(early.solutions, late.solutions, strict=True):
        assert a.fitness <= b.fitness  # champions only improve
    with pytest.raises(ValueError, match="no checkpoint"):
        runs.load_run(smoke_run, checkpoint=999)


def test_mjx_replay_reproduces_stored_fitness(smoke_run) -> None:
    run = runs.load_run(smoke_run)
    cfg = run.cfg
    # in the training's batch layout (see mjxgp.analysis.replay): exact in practice
    layout = replay.training_slots(run.solutions, 0, cfg)
    assert layout is not None and layout[1] == cfg.runs * 2 * cfg.population
    rp = replay.replay_solutions(run.solutions, cfg.scenario, cfg.sim, cfg.gp, layout=layout)
    stored = np.array([s.fitness for s in run.solutions])
    np.testing.assert_allclose(rp.fitness, stored, atol=1e-5, rtol=0)
    np.testing.assert_allclose(rp.forward, np.stack([s.forward for s in run.solutions]), atol=1e-5)
    np.testing.assert_allclose(rp.lateral, np.stack([s.lateral for s in run.solutions]), atol=1e-5)
    t = cfg.sim.cpg.periods(cfg.scenario.duration_s)
    assert rp.com.shape == (4, 1, t, 3) and rp.feet.shape == (4, 1, t, 2, 3)
    assert rp.touch.dtype == bool and rp.touch.any()


def test_off_the_training_device_a_run_replays_in_a_small_batch(smoke_run) -> None:
    """A run replays in the training's layout only on the device kind it was trained on
    (report's training_layout=none); elsewhere in the smallest padded batch, the best
    individuals first, and each still its stored self up to round-off."""
    run = runs.load_run(smoke_run)
    assert run.device == "cpu" and run.trained_here()
    elsewhere = dataclasses.replace(run, metrics=({"device": "NVIDIA H200"},))
    assert elsewhere.device == "NVIDIA H200" and not elsewhere.trained_here()
    assert dataclasses.replace(run, metrics=()).device is None
    cfg = run.cfg
    rr = replay.replay_run(
        run.solutions, runs.seed_solutions(cfg), cfg.scenario, cfg, training_layout=False
    )
    assert not rr.layout_known and rr.n_best == len(run.solutions)
    stored = np.array([s.fitness for s in run.solutions])
    np.testing.assert_allclose(rr.replay.fitness[: rr.n_best], stored, atol=0.02, rtol=0)
    laid_out = replay.replay_run(run.solutions, runs.seed_solutions(cfg), cfg.scenario, cfg)
    assert laid_out.layout_known


def _individuals(cfg: gp.GPConfig) -> tuple[gp.Programs, gp.Programs]:
    """The hand-tuned gait, and the same gait with accelerometer terms in the hip pitch."""
    texts = list(seed_texts(1)[0])
    blind = gp.parse_individual(texts, cfg)
    texts[2] = f"{texts[2]} + 3.0*ax - 2.0*az"
    sensing = gp.parse_individual(texts, cfg)
    return blind, sensing


def test_disabled_feedback_changes_only_sensing_controllers(smoke_run) -> None:
    cfg = runfolder.load_config(smoke_run)
    blind, sensing = _individuals(cfg.gp)
    rp = replay.replay_mjx(
        [blind, blind, sensing, sensing],
        cfg.scenario,
        cfg.sim,
        cfg.gp,
        feedback=[True, False, True, False],
    )
    # no sensor terms: bit-identical with and without feedback
    np.testing.assert_array_equal(rp.forward[0], rp.forward[1])
    np.testing.assert_array_equal(rp.com[0], rp.com[1])
    # with sensor terms: the trajectory changes
    assert np.max(np.abs(rp.com[2] - rp.com[3])) > 1e-4
    # the switch is the simulator's own feedback=False (checked against MuJoCo C)
    ref = replay.replay_reference(sensing, cfg.scenario, cfg.sim, cfg.gp, feedback=False)
    np.testing.assert_allclose(rp.forward[3], ref.forward, atol=2e-3)
    np.testing.assert_allclose(rp.lateral[3], ref.lateral, atol=2e-3)
    assert abs(rp.forward[3, 0] - rp.forward[2, 0]) > abs(rp.forward[3, 0] - ref.forward[0])


def test_the_fittest_is_ranked_by_stored_fitness_then_replayed() -> None:
    """A report checks the individual the run offers as its best, not the one another device's
    round-off favours; a solution with no stored fitness is ranked by its replay."""
    sol = runs.seed_solutions(TrainConfig(), 3)
    stored = [dataclasses.replace(s, fitness=f) for s, f in zip(sol, (0.2, 1.0, 0.5), strict=True)]
    replayed = np.array([0.9, 0.1, 0.3])
    assert replay.fittest(range(3), stored, replayed) == 1
    assert replay.fittest([0, 2], stored, replayed) == 2
    unstored = [dataclasses.replace(s, fitness=float("nan")) for s in stored]
    assert replay.fittest(range(3), unstored, replayed) == 0


def test_improvement_over_seed_matches_paper_numbers() -> None:
    fwd, lat = checks.improvement_over_seed(1.75, 0.02, 0.38, 0.035)
    assert fwd == pytest.approx(360.5, abs=0.1)  # the paper's 360%
    assert lat == pytest.approx(42.9, abs=0.1)  # and 43%


def test_footprint_is_the_model_sole() -> None:
    corners = figures.footprint(np.zeros(3), 0.0, 0)
    size = corners.max(0) - corners.min(0)
    np.testing.assert_allclose(size, [0.105, 0.066], atol=1e-9)
    np.testing.assert_allclose(corners.mean(0), [0.01, 0.008], atol=1e-9)
    turned = figures.footprint(np.zeros(3), np.pi / 2, 1)
    np.testing.assert_allclose(turned.max(0) - turned.min(0), [0.066, 0.105], atol=1e-9)


def test_touchdowns_are_contact_starts_while_active() -> None:
    touch = np.array([[1, 0], [1, 0], [0, 1], [1, 1], [1, 0]], bool)
    active = np.array([1, 1, 1, 1, 0], bool)
    assert figures.touchdowns(touch, active) == [(0, 0), (2, 1), (3, 0)]


def test_a_slope_stage_is_complete_only_once_crossed() -> None:
    """Standing still at the slope's foot for the whole stage is not climbing it: the toes
    must get to the slope's end, 60 cm on (the paper's figure)."""
    from mjxgp.sim import SCENARIOS

    fwd = np.array([[-0.005], [0.5], [0.61], [2.0]])
    fell = np.array([[False], [False], [False], [True]])
    ok = np.zeros(4, bool)
    for name in ("slope_up", "slope_down"):
        got = checks.stages_complete(SCENARIOS[name], fwd, fell, ok)
        np.testing.assert_array_equal(got[:, 0], [False, False, True, False])
    flat = checks.stages_complete(SCENARIOS["flat"], fwd, fell, ok)  # up all stage: complete
    np.testing.assert_array_equal(flat[:, 0], [True, True, True, False])
    assert not checks.stages_complete(SCENARIOS["flat"], fwd, fell, ~ok).any()  # v_nan
    # up and down: each stage crossed, max_forward_m (0.8 m) need not be reached
    two = checks.stages_complete(
        SCENARIOS["updown"], np.array([[0.8, 0.55], [0.61, 0.64]]), np.zeros((2, 2), bool), ok[:2]
    )
    np.testing.assert_array_equal(two, [[True, False], [True, True]])
    assert checks.SLOPE_CROSSED_M == pytest.approx(0.60)
    assert checks.FULL_SINE_CROSSED_M == pytest.approx(1.10)


def test_converse_scenario() -> None:
    from mjxgp.sim import SCENARIOS

    assert checks.converse_scenario(SCENARIOS["slope_up"]).terrains == ("down",)
    assert checks.converse_scenario(SCENARIOS["slope_down"]).terrains == ("up",)
    assert checks.converse_scenario(SCENARIOS["flat"]) is None
    assert checks.converse_scenario(SCENARIOS["updown"]) is None
    assert checks.lower_scenario(SCENARIOS["updown"]).terrains == ("up_low", "down_low")
    assert checks.lower_scenario(SCENARIOS["slope_down"]).duration_s == 40.0
    assert checks.lower_scenario(SCENARIOS["flat"]) is None
