"""The paper's claims judged from hand-made outcomes: each rule holds, fails and is not
testable where it should be."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mjxgp.analysis import claims
from mjxgp.analysis.claims import Outcomes
from mjxgp.sim import SCENARIOS

FLAT, UP, UPDOWN = SCENARIOS["flat"], SCENARIOS["slope_up"], SCENARIOS["updown"]
DOWN, FULL = SCENARIOS["slope_down"], SCENARIOS["full_sine"]


def outcomes(scenario, forward, fell=None, invalid=None, lateral=None) -> Outcomes:
    fwd = np.asarray(forward, float).reshape(-1, scenario.n_stages)
    n = len(fwd)
    return Outcomes(
        scenario,
        fwd,
        np.zeros_like(fwd) if lateral is None else np.asarray(lateral, float).reshape(fwd.shape),
        np.zeros(fwd.shape, bool) if fell is None else np.asarray(fell, bool).reshape(fwd.shape),
        np.zeros(n, bool) if invalid is None else np.asarray(invalid, bool),
    )


def test_outcomes_score_eq_8_and_completeness_by_the_scenario() -> None:
    o = outcomes(UP, [0.7, 0.7, 0.3], fell=[False, True, False], lateral=[0.1, 0.0, 0.0])
    np.testing.assert_allclose(o.fitness, [0.6, 0.5, 0.3], atol=1e-6)
    # past the slope's end (0.66 m) without a fall; 0.3 m stands at its foot
    assert o.complete.tolist() == [True, False, False]
    bad = outcomes(UP, [0.7], invalid=[True])
    assert bad.fitness[0] == pytest.approx(0.7 - 10.0, abs=1e-6) and not bad.complete[0]


def test_the_evidence_lists_each_individual_s_outcome_in_each_test() -> None:
    """claims.evidence: the rows the claims count, one per individual and test, JSON-ready;
    Outcomes.take keeps the rows asked for; labels that do not match the rows are an error."""
    import json

    own = outcomes(UPDOWN, [0.7, 0.65, 0.3, 0.6], fell=[False, False, True, False])
    conv = outcomes(UP, [0.61, 0.2], invalid=[False, True]).take([1])
    ev = claims.evidence({"own": (["run0 c1", "run0 c2"], own), "no_feedback": (["run0 c2"], conv)})
    assert json.loads(json.dumps(ev)) == ev
    first, second = ev["own"]
    assert first == {
        "label": "run0 c1",
        "terrains": ["up", "down"],
        "forward_m": [0.7, 0.65],
        "lateral_m": [0.0, 0.0],
        "fell": [False, False],
        "invalid": False,
        "impossible": None,
        "complete": True,
    }
    assert second["fell"] == [True, False] and not second["complete"]
    assert ev["no_feedback"] == [
        {
            "label": "run0 c2",
            "terrains": ["up"],
            "forward_m": [0.2],
            "lateral_m": [0.0],
            "fell": [False],
            "invalid": True,
            "impossible": None,
            "complete": False,
        }
    ]
    with pytest.raises(ValueError, match="test 'own': 2 outcomes for 1 labels"):
        claims.evidence({"own": (["run0 c1"], own)})


def test_a_stage_no_real_robot_could_walk_completes_nothing() -> None:
    """Legs crossed or touching, or a body part in the ground, in any stage: the individual
    completes nothing, whatever its distance; the figures come from the replays' plausibility
    (MJX: f[N, S]; MuJoCo C: f[S] per individual), and the evidence names such stages."""
    from dataclasses import replace
    from types import SimpleNamespace

    from mjxgp.analysis import plausibility

    def figs(sep, contact, clearance):
        base = {name: np.zeros(np.shape(sep)) for name in plausibility.FIGURES}
        base.update(
            min_foot_separation_m=np.asarray(sep, float),
            leg_contact_share=np.asarray(contact, float),
            min_body_clearance_m=np.asarray(clearance, float),
        )
        return base

    # four bests past both stages' ends: plausible; feet crossed in the down stage; legs
    # touching in the up stage; a knee in the ground in the down stage
    mjx = SimpleNamespace(
        scenario=UPDOWN,
        forward=np.full((4, 2), 0.7),
        lateral=np.zeros((4, 2)),
        fell=np.zeros((4, 2), bool),
        invalid=np.zeros(4, bool),
        plausibility=figs(
            [[0.07, 0.07], [0.07, -0.01], [0.07, 0.07], [0.07, 0.07]],
            [[0, 0], [0, 0], [0.1, 0], [0, 0]],
            [[0.02, 0.02], [0.02, 0.02], [0.02, 0.02], [0.02, -0.003]],
        ),
    )
    o = claims.outcomes_of(mjx)
    assert o.impossible.tolist() == [[False, False], [False, True], [True, False], [False, True]]
    assert o.complete.tolist() == [True, False, False, False]
    assert o.take([1, 0]).complete.tolist() == [False, True]
    assert claims.outcomes_of(mjx, [0, 1]).impossible.shape == (2, 2)
    # claim 4: controller 1 falls climbing, both controller-2 bests pass both stages' ends,
    # but one with its feet crossed on the way down
    four = outcomes(UPDOWN, [0.1, 0.0, 0.7, 0.7, 0.7, 0.7], fell=[True, False] + [False] * 4)
    crossed = np.array([[False, False], [False, False], [False, True]])
    assert claims.climbing_needs_feedback([1, 2, 2], four).holds is True
    c4 = claims.climbing_needs_feedback([1, 2, 2], replace(four, impossible=crossed))
    assert c4.holds is False and "completes both stages in 1 of 2" in c4.ours
    refs = [
        SimpleNamespace(
            forward=row,
            lateral=np.zeros(2),
            fell=np.zeros(2, bool),
            invalid=False,
            plausibility=figs(sep, [0, 0], [0.02, 0.02]),
        )
        for row, sep in (([0.7, 0.7], [0.07, 0.07]), ([0.7, 0.7], [-0.02, 0.07]))
    ]
    in_c = claims.outcomes_of_references(UPDOWN, refs)
    assert in_c.impossible.tolist() == [[False, False], [True, False]]
    assert in_c.complete.tolist() == [True, False]
    ev = claims.evidence({"own": (["run0 c2", "run1 c2"], in_c)})["own"]
    assert [e["impossible"] for e in ev] == [[False, False], [True, False]]
    assert [e["complete"] for e in ev] == [True, False]
    # without figures (hand-made outcomes) nothing is ruled out
    assert outcomes(UPDOWN, [0.7, 0.7]).complete.tolist() == [True]


def test_claim_1_needs_the_best_up_and_far_beyond_the_best_seed() -> None:
    seeds = outcomes(FLAT, [0.4, 0.6])
    labels, seed_labels = ["run0 c1", "run1 c1"], ["seed0", "seed1"]
    ok = claims.beyond_seed(labels, outcomes(FLAT, [1.5, 0.9]), seed_labels, seeds)
    assert ok.holds and "run0 c1 1.50 m" in ok.ours and "seed1 0.60 m: 2.5 times" in ok.ours
    assert "2 of 2 bests beyond it" in ok.ours
    near = claims.beyond_seed(labels, outcomes(FLAT, [1.1, 0.2]), seed_labels, seeds)
    assert near.holds is False  # 1.8 times
    # a fall costs 1 m (c_fall = 1): the fittest best is the one that stays up, not far enough
    fell = claims.beyond_seed(
        labels, outcomes(FLAT, [1.8, 1.0], fell=[True, False]), seed_labels, seeds
    )
    assert fell.holds is False and "run1 c1" in fell.ours
    # far and up, but with its legs through each other: no real robot walks it
    far = outcomes(FLAT, [1.5, 0.9])
    legs = dataclasses.replace(far, impossible=np.array([[True], [False]]))
    crossed = claims.beyond_seed(labels, legs, seed_labels, seeds)
    assert crossed.holds is False and "run0 c1 1.50 m (falls, v_nan or impossible)" in crossed.ours


def metrics(c1: list[float], c2: list[float], runs: int = 2) -> list[dict]:
    """Both controllers' best fitness per generation, the same in every run."""
    return [
        {"generation": g, "run": r, "controller": c, "best_fitness": f}
        for c, curve in ((1, c1), (2, c2))
        for r in range(runs)
        for g, f in enumerate(curve)
    ]


def test_claim_2_final_fitnesses_near_and_controller_2_ahead_early() -> None:
    ctl = [1, 2, 1, 2]
    end = outcomes(FLAT, [2.0, 2.1, 2.0, 2.1])
    # 10 generations: "early" is generation 2
    good = metrics(
        [0.5, 0.6, 0.8, 1, 1, 1, 1.5, 1.8, 1.9, 2.0],
        [0.5, 0.9, 1.2, 1.3, 1.4, 1.5, 1.6, 1.8, 2.0, 2.1],
    )
    c = claims.same_end_faster_start(ctl, end, good, 10)
    assert c.holds and "generation 2 0.80 / 1.20" in c.ours
    slow = metrics([0.5, 0.9, 1.2] + [2.0] * 7, [0.5, 0.6, 0.8] + [2.1] * 7)
    assert claims.same_end_faster_start(ctl, end, slow, 10).holds is False
    apart = metrics([0.5, 0.6, 0.8] + [1.0] * 7, [0.5, 0.9, 1.2] + [2.1] * 7)
    assert claims.same_end_faster_start(ctl, end, apart, 10).holds is False
    # near in training, apart in the replay
    replay_apart = outcomes(FLAT, [2.0, 0.5, 2.0, 0.5])
    assert claims.same_end_faster_start(ctl, replay_apart, good, 10).holds is False


def test_claim_3_every_best_falls_on_the_converse_and_the_climbers_walk_lower() -> None:
    own = outcomes(UP, [0.7, 0.7, 0.2])  # the third stays at the slope's foot
    converse = outcomes(DOWN, [0.3, 0.4, 0.2], fell=[True, True, True])
    lower = outcomes(SCENARIOS["slope_up"], [0.8, 0.9, 0.1])
    c = claims.specialists(own, converse, lower)
    assert c.holds and "3 of 3 bests fall on ['down']" in c.ours
    assert "2 of 3 complete ['up'], and of those 2 of 2 complete" in c.ours
    # the one that never climbed its own slope walks the converse: the claim fails all the same
    walks_converse = outcomes(DOWN, [0.3, 0.4, 0.9], fell=[True, True, False])
    assert claims.specialists(own, walks_converse, lower).holds is False
    fails_lower = outcomes(UP, [0.8, 0.5, 0.1])
    assert claims.specialists(own, converse, fails_lower).holds is False
    none = outcomes(UP, [0.2, 0.3, 0.1])
    assert claims.specialists(none, converse, lower).holds is None
    assert claims.specialists(none, walks_converse, lower).holds is False


def test_claim_2_without_training_curves_is_not_testable() -> None:
    c = claims.same_end_faster_start([1, 2], outcomes(FLAT, [1.0, 1.0]), [], 10)
    assert c.holds is None and "no training curves" in c.ours


def test_claims_4_to_6_on_an_up_and_down_run() -> None:
    ctl = [1, 2, 1, 2]
    # stage 0 is the climb; max_forward_m = 0.8 ends a complete stage
    own = outcomes(
        UPDOWN,
        [[0.3, 0.8], [0.8, 0.8], [0.2, 0.8], [0.8, 0.8]],
        fell=[[True, False], [False, False], [True, False], [False, False]],
    )
    c4 = claims.climbing_needs_feedback(ctl, own)
    assert c4.holds and "falls climbing in 2 of 2" in c4.ours and "in 2 of 2" in c4.ours
    c1_climbs = outcomes(UPDOWN, [[0.8, 0.8]] * 4)
    assert claims.climbing_needs_feedback(ctl, c1_climbs).holds is False

    zeroed = outcomes(
        UPDOWN,
        [[np.nan] * 2, [0.4, 0.8], [np.nan] * 2, [0.8, 0.3]],
        fell=[[False] * 2, [True, False], [False] * 2, [False, True]],
    )
    c5 = claims.feedback_needed(ctl, own, zeroed)
    assert c5.holds and "2 of 2 controller-2 bests" in c5.ours and "0 of 2 still do" in c5.ours
    still = outcomes(
        UPDOWN,
        [[np.nan] * 2, [0.8, 0.8], [np.nan] * 2, [0.8, 0.3]],
        fell=[[False] * 2, [False, False], [False] * 2, [False, True]],
    )
    assert claims.feedback_needed(ctl, own, still).holds is False
    nobody = outcomes(UPDOWN, [[0.1, 0.1]] * 4)  # no controller-2 best completes the task
    assert claims.feedback_needed(ctl, nobody, zeroed).holds is None

    end = 1.17  # past the sine's end, 1.16 m
    three = [1, 2, 2, 2]
    full = outcomes(FULL, [0.2, end, end, 0.5])
    c6 = claims.full_sine(three, full)
    assert c6.holds and "controller 2: 2 of 3 walk it (controller 1: 0 of 1)" in c6.ours
    assert claims.full_sine(three, outcomes(FULL, [end, end, 0.3, 0.5])).holds is False


def test_the_paper_s_table_2_passes_claims_4_to_6() -> None:
    """The paper's own Table 2 (3 runs per controller; forward displacements in m; its full
    slope by Fig. 10, 1.7 m for the best) judged by our rules: claims 4, 5 and 6 hold."""
    ctl = [1, 1, 1, 2, 2, 2]
    fall = [[True, False]] * 3 + [[False, False]] * 3
    table2 = [[0.2, 0.8], [0.2, 0.8], [0.2, 0.61], [0.75, 0.77], [0.6, 0.65], [0.61, 0.64]]
    own = outcomes(UPDOWN, table2, fell=fall)
    nan = [np.nan, np.nan]
    zeroed = outcomes(UPDOWN, [nan] * 3 + [[0.3, 0.8]] * 3, fell=[[False] * 2] * 3 + fall[:3])
    full = outcomes(FULL, [0.4, 0.3, 0.2, 1.7, 1.5, 0.9], fell=[True] * 3 + [False, False, True])
    tests = {"own": own, "no_feedback": zeroed, "full_sine": full}
    found = claims.claims_of([f"r{i}" for i in range(6)], ctl, tests)
    assert [(c.number, c.holds) for c in found] == [(4, True), (5, True), (6, True)]
    assert "controller 2 completes both stages in 3 of 3" in found[0].ours


def test_a_run_tests_the_claims_of_its_scenario() -> None:
    flat = {"own": outcomes(FLAT, [1.5, 1.4]), "seeds": outcomes(FLAT, [0.3])}
    one = claims.claims_of(["run0 c1", "run1 c1"], [1, 1], flat, ["seed0"])
    assert [c.number for c in one] == [1]
    both = claims.claims_of(["run0 c1", "run0 c2"], [1, 2], flat, ["seed0"], metrics([1], [1]), 1)
    assert [c.number for c in both] == [1, 2]
    assert claims.needed_tests(UP, [1, 2]) == ("own", "converse", "lower")
    assert claims.needed_tests(UPDOWN, [1]) == ("own", "full_sine")
    ud = {
        "own": outcomes(UPDOWN, [[0.8, 0.8]]),
        "no_feedback": outcomes(UPDOWN, [[0.1, 0.1]]),
        "full_sine": outcomes(FULL, [1.2]),
    }
    assert [c.number for c in claims.claims_of(["run0 c2"], [2], ud)] == [5, 6]
    # a scenario of none of the paper's experiments needs no test, and MuJoCo C runs none
    assert claims.needed_tests(FULL, [1, 2]) == ()
    assert claims.claims_of(["run0 c1"], [1], {}) == []
    assert claims.claims_of(["run0 c1"], [1], {"own": outcomes(FULL, [1.2])}) == []


def test_a_claim_counts_only_in_mujoco_c_and_in_a_finished_full_size_run() -> None:
    assert claims.verdict(True, True, None) == "reproduced"
    assert claims.verdict(False, True, None) == "reproduced (fails in MJX)"
    assert claims.verdict(None, True, None) == "reproduced (not testable in MJX)"
    assert claims.verdict(True, False, None) == "not reproduced"
    assert claims.verdict(True, None, None, c_run=False) == "not run in MuJoCo C"
    # MuJoCo C ran, and the claim cannot be tested there (e.g. no best completes its slope)
    assert claims.verdict(True, None, None) == "not testable in this run"
    assert claims.verdict(None, None, "generation 37 of 100") == (
        "not testable yet (generation 37 of 100)"
    )
    assert claims.verdict(True, True, "generation 37 of 100").startswith("provisional")
