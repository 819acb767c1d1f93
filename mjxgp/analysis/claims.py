"""The paper's six claims (README, "The paper's claims, row by row") as pure functions of a
run's replays, so that the claims table is filled from the report, with each rule stated.

A claim is judged per engine from :class:`Outcomes` (MJX replays, or MuJoCo C replays at the
accurate settings, which is where a claim must hold to count). Each run's best individual of
each controller is one row; the paper's counts ("3 of 3") become shares of those rows.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from mjxgp.analysis import plausibility
from mjxgp.analysis.checks import stages_complete
from mjxgp.sim import Scenario
from mjxgp.sim.fitness import fitness

NEAR_SAME = 0.2
"""Claim 2's "near the same": the controllers' mean final fitnesses differ by at most this
share of the larger (in magnitude)."""

FAR_BEYOND = 2.0
"""Claim 1's "far beyond": at least this many times the best seed's forward distance (the
paper's is 4.6 times)."""

EARLY_SHARE = 0.2
"""Claim 2's "early on": the generation at this share of the run's generations."""

FULL_SINE_SHARE = 2 / 3
"""Claim 6 holds when at least this share of the controller-2 bests walk the whole sine (the
paper: 2 of 3)."""


@dataclasses.dataclass(frozen=True)
class Outcomes:
    """One test's results for N individuals on ``scenario``: forward, lateral f[N, S] (m),
    fell bool[N, S], invalid bool[N] (v_nan), impossible bool[N, S] (what no real robot could
    do: :func:`mjxgp.analysis.plausibility.cannot_walk`), None where not measured."""

    scenario: Scenario
    forward: np.ndarray
    lateral: np.ndarray
    fell: np.ndarray
    invalid: np.ndarray
    impossible: np.ndarray | None = None

    @property
    def complete(self) -> np.ndarray:
        """bool[N]: every stage complete (:data:`mjxgp.analysis.checks.COMPLETE_RULE`), and
        walked as a DARwIn-OP could: a stage with legs through each other or a body part in
        the ground completes nothing."""
        done = stages_complete(self.scenario, self.forward, self.fell, self.invalid)
        if self.impossible is not None:
            done = done & ~self.impossible
        return done.all(axis=-1)

    def take(self, rows: Sequence[int]) -> Outcomes:
        """These outcomes of the individuals ``rows`` only."""
        r = list(rows)
        return dataclasses.replace(
            self,
            forward=self.forward[r],
            lateral=self.lateral[r],
            fell=self.fell[r],
            invalid=self.invalid[r],
            impossible=None if self.impossible is None else self.impossible[r],
        )

    @property
    def fitness(self) -> np.ndarray:
        """f[N]: eq. 8 with the scenario's c_fall and c_nan."""
        sc = self.scenario
        return np.asarray(
            fitness(self.forward, self.lateral, self.fell, self.invalid, sc.c_fall, sc.c_nan)
        )


def outcomes_of(replay: Any, rows: Sequence[int] | None = None) -> Outcomes:
    """The :class:`Outcomes` of an MJX :class:`~mjxgp.analysis.replay.Replay` (``rows`` of it)."""
    sel = slice(None) if rows is None else list(rows)
    return Outcomes(
        replay.scenario,
        np.asarray(replay.forward)[sel],
        np.asarray(replay.lateral)[sel],
        np.asarray(replay.fell, bool)[sel],
        np.asarray(replay.invalid, bool)[sel],
        plausibility.cannot_walk(replay.plausibility)[sel],
    )


def outcomes_of_references(scenario: Scenario, refs: Sequence[Any]) -> Outcomes:
    """The :class:`Outcomes` of MuJoCo C replays (:class:`~mjxgp.analysis.replay.Reference`,
    one per individual, each with f[S] forward, lateral, bool[S] fell, a bool invalid and its
    plausibility figures, each f[S])."""
    shape = (len(refs), scenario.n_stages)
    return Outcomes(
        scenario,
        np.array([r.forward for r in refs], float).reshape(shape),
        np.array([r.lateral for r in refs], float).reshape(shape),
        np.array([r.fell for r in refs], bool).reshape(shape),
        np.array([r.invalid for r in refs], bool),
        np.array([plausibility.cannot_walk(r.plausibility) for r in refs], bool).reshape(shape),
    )


@dataclasses.dataclass(frozen=True)
class Claim:
    """One row of the claims table as measured in one engine.

    number: the README's row (1-6); claim and paper: its text and the paper's figure; ours: the
    figures measured; holds: the rule's verdict, None where this run cannot test it; rule: what
    ``holds`` means."""

    number: int
    claim: str
    paper: str
    ours: str
    holds: bool | None
    rule: str


def of(k: int, n: int) -> str:
    return f"{k} of {n}"


def beyond_seed(
    labels: Sequence[str], best: Outcomes, seed_labels: Sequence[str], seeds: Outcomes
) -> Claim:
    """Claim 1 (flat ground): the fittest best against the fittest seed, forward distance."""
    rule = (
        f"the fittest best stays up (no fall, no v_nan) as a real robot could (legs never "
        f"crossed or touching, no body part in the ground) and goes at least {FAR_BEYOND:g} "
        "times as far forward as the fittest seed"
    )
    b, s = int(np.argmax(best.fitness)), int(np.argmax(seeds.fitness))
    fb, fs = float(best.forward[b, 0]), float(seeds.forward[s, 0])
    cheats = best.impossible is not None and bool(best.impossible[b].any())
    up = not bool(best.fell[b].any() or best.invalid[b] or cheats)
    beyond = int(np.sum(best.forward[:, 0] > fs))
    ratio = f"{fb / fs:.1f} times" if fs > 0 else "the seed does not go forward"
    ours = (
        f"best {labels[b]} {fb:.2f} m ({'stays up' if up else 'falls, v_nan or impossible'}), "
        f"best seed {seed_labels[s]} {fs:.2f} m: {ratio}; {of(beyond, len(labels))} bests "
        "beyond it"
    )
    holds = up and fb > 0 and fb >= FAR_BEYOND * fs
    return Claim(
        1,
        "the evolved flat gait goes far beyond the best seed in 30 s",
        "1.75 m against 0.38 m (4.6 times)",
        ours,
        holds,
        rule,
    )


def _training_curve(metrics: Sequence[Mapping[str, Any]], controller: int) -> dict[int, dict]:
    """{run: {generation: best fitness}} of one controller, from metrics.jsonl records."""
    out: dict[int, dict[int, float]] = {}
    for m in metrics:
        if m.get("controller") == controller and "best_fitness" in m:
            out.setdefault(m["run"], {})[m["generation"]] = float(m["best_fitness"])
    return out


def _mean_at(curves: dict[int, dict[int, float]], generation: int) -> float:
    """Mean over runs of the best fitness at the last logged generation <= ``generation``."""
    vals = []
    for by_gen in curves.values():
        logged = [g for g in by_gen if g <= generation]
        if logged:
            vals.append(by_gen[max(logged)])
    return float(np.mean(vals)) if vals else float("nan")


def _near(a: float, b: float) -> bool:
    return abs(a - b) <= NEAR_SAME * max(abs(a), abs(b))


CLAIM_2 = "controllers 1 and 2 end near the same flat fitness; 2 climbs faster early"


def same_end_faster_start(
    controllers: Sequence[int],
    best: Outcomes,
    metrics: Sequence[Mapping[str, Any]],
    generations: int,
) -> Claim:
    """Claim 2 (flat ground, both controllers): final fitnesses near each other in training
    and in this engine's replay; controller 2 ahead in training at the early generation."""
    early = max(1, round(EARLY_SHARE * generations))
    rule = (
        f"the controllers' mean best fitness over runs differs by at most {NEAR_SAME:.0%} of "
        "the larger at the last generation in training and in this engine's replay of the "
        f"bests, and controller 2's mean is higher in training at generation {early}"
    )
    ctl = np.asarray(controllers)
    f = best.fitness
    curves = {c: _training_curve(metrics, c) for c in (1, 2)}
    last = max((g for c in curves.values() for v in c.values() for g in v), default=0)
    train_end = {c: _mean_at(curves[c], last) for c in (1, 2)}
    train_early = {c: _mean_at(curves[c], early) for c in (1, 2)}
    replay_end = {c: float(np.mean(f[ctl == c])) for c in (1, 2)}
    if not all(curves.values()):  # no metrics.jsonl (or a controller missing from it)
        ends = f"{replay_end[1]:.2f} / {replay_end[2]:.2f}"
        ours = f"no training curves; replayed final mean c1 / c2 {ends}"
        return Claim(2, CLAIM_2, "Fig. 4", ours, None, rule)
    ours = (
        f"final mean fitness c1 / c2: training {train_end[1]:.2f} / {train_end[2]:.2f}, "
        f"replayed {replay_end[1]:.2f} / {replay_end[2]:.2f}; at generation {early} "
        f"{train_early[1]:.2f} / {train_early[2]:.2f}"
    )
    holds = (
        _near(train_end[1], train_end[2])
        and _near(replay_end[1], replay_end[2])
        and train_early[2] > train_early[1]
    )
    return Claim(
        2,
        CLAIM_2,
        "Fig. 4",
        ours,
        bool(holds),
        rule,
    )


def specialists(own: Outcomes, converse: Outcomes, lower: Outcomes) -> Claim:
    """Claim 3 (a single-slope run): every best falls on the converse slope (the paper tried
    all its solutions there), and those that complete their own slope complete the lower one
    (the paper: "a solution that is able to climb (descend) a specific slope is also able to
    climb (descend) smaller slopes")."""
    rule = (
        "every best falls on the converse slope, and every best that completes its own slope "
        "completes the lower slope; not testable when none falls short of the first and none "
        "completes its own"
    )
    spec = own.complete
    n, n_all = int(spec.sum()), len(spec)
    falls = converse.fell.any(axis=-1)
    low = int(lower.complete[spec].sum())
    ours = (
        f"{of(int(falls.sum()), n_all)} bests fall on {list(converse.scenario.terrains)}; "
        f"{of(n, n_all)} complete {list(own.scenario.terrains)}, and of those {of(low, n)} "
        f"complete {list(lower.scenario.terrains)}"
    )
    if not falls.all():
        holds: bool | None = False
    else:
        holds = None if n == 0 else low == n
    return Claim(
        3,
        "slope specialists fall on the converse slope but walk lower slopes",
        "all fell / all walked",
        ours,
        holds,
        rule,
    )


def climbing_needs_feedback(controllers: Sequence[int], own: Outcomes) -> Claim:
    """Claim 4 (up-and-down, both controllers): every controller-1 best falls while climbing,
    every controller-2 best completes both stages."""
    rule = (
        "every controller-1 best falls in the up stage and every controller-2 best completes "
        "every stage"
    )
    ctl = np.asarray(controllers)
    up = list(own.scenario.terrains).index("up")
    c1, c2 = ctl == 1, ctl == 2
    fell_up = int(own.fell[c1, up].sum())
    done = int(own.complete[c2].sum())
    ours = (
        f"controller 1 falls climbing in {of(fell_up, int(c1.sum()))}; controller 2 completes "
        f"both stages in {of(done, int(c2.sum()))}"
    )
    holds = fell_up == c1.sum() and done == c2.sum() and c1.any() and c2.any()
    return Claim(
        4,
        "up-and-down: controller 1 falls climbing, controller 2 completes both stages",
        "3 of 3 / 3 of 3 (Table 2)",
        ours,
        bool(holds),
        rule,
    )


def feedback_needed(controllers: Sequence[int], own: Outcomes, no_feedback: Outcomes) -> Claim:
    """Claim 5 (up-and-down): the controller-2 bests that complete the task fail it with every
    sensor input set to 0. ``no_feedback`` rows match ``own``'s (only controller 2's read)."""
    rule = (
        "no controller-2 best that completes every stage still does with its sensor inputs "
        "set to 0; not testable when none completes them"
    )
    able = (np.asarray(controllers) == 2) & own.complete
    n = int(able.sum())
    still = int(no_feedback.complete[able].sum())
    ours = (
        f"{of(n, int((np.asarray(controllers) == 2).sum()))} controller-2 bests complete the "
        f"task; with the sensors zeroed {of(still, n)} still do"
    )
    holds = None if n == 0 else still == 0
    return Claim(
        5,
        "controller 2 with its feedback zeroed fails",
        "0 of 3 still complete (Table 2)",
        ours,
        holds,
        rule,
    )


def full_sine(controllers: Sequence[int], full: Outcomes) -> Claim:
    """Claim 6 (up-and-down): the controller-2 bests walk the whole sine (down, then up)."""
    rule = (
        f"at least {FULL_SINE_SHARE:.0%} of the controller-2 bests walk the whole path (no "
        "fall, no v_nan, the toes at the sine's end)"
    )
    ctl = np.asarray(controllers)
    walked = full.complete
    k2, n2 = int(walked[ctl == 2].sum()), int((ctl == 2).sum())
    k1, n1 = int(walked[ctl == 1].sum()), int((ctl == 1).sum())
    ours = f"controller 2: {of(k2, n2)} walk it (controller 1: {of(k1, n1)})"
    holds = None if n2 == 0 else k2 >= FULL_SINE_SHARE * n2 - 1e-9
    return Claim(
        6,
        "controller-2 solutions walk the full sine slope",
        "2 of 3 (controller 1: 0 of 3)",
        ours,
        holds,
        rule,
    )


TESTS = ("own", "seeds", "converse", "lower", "no_feedback", "full_sine")
"""The replays :func:`claims_of` reads: the bests on the run's scenario, the seeds on it, the
bests on the converse and lower slopes, the bests with their sensors zeroed, on the full sine."""


def evidence(
    tests: Mapping[str, tuple[Sequence[str], Outcomes]],
) -> dict[str, list[dict[str, Any]]]:
    """What each individual did in each test the claims read, the rows the claims' counts are
    made of, JSON-ready. tests: name -> (labels, their Outcomes, rows in labels order); returns
    name -> one dict per individual: label, terrains, forward_m and lateral_m f[S], fell
    bool[S], invalid (v_nan), impossible bool[S] or None (not measured), complete (every
    stage, each walked as a real robot could)."""
    out = {}
    for name, (labels, o) in tests.items():
        if len(labels) != len(o.invalid):
            raise ValueError(f"test {name!r}: {len(o.invalid)} outcomes for {len(labels)} labels")
        done = o.complete
        out[name] = [
            {
                "label": lab,
                "terrains": list(o.scenario.terrains),
                "forward_m": [round(float(x), 4) for x in o.forward[i]],
                "lateral_m": [round(float(x), 4) for x in o.lateral[i]],
                "fell": [bool(x) for x in o.fell[i]],
                "invalid": bool(o.invalid[i]),
                "impossible": None if o.impossible is None else [bool(x) for x in o.impossible[i]],
                "complete": bool(done[i]),
            }
            for i, lab in enumerate(labels)
        ]
    return out


def experiment_kind(scenario: Scenario) -> str | None:
    """Which of the paper's experiments a scenario is: "flat", "slope" (one slope, up or down),
    "updown", or None (none of them: it tests no claim)."""
    t = tuple(scenario.terrains)
    if t == ("flat",):
        return "flat"
    if len(t) == 1 and t[0] in ("up", "down"):
        return "slope"
    if sorted(t) == ["down", "up"]:
        return "updown"
    return None


def needed_tests(scenario: Scenario, controllers: Sequence[int]) -> tuple[str, ...]:
    """Which of :data:`TESTS` the run's claims need, from its scenario and controllers."""
    kind = experiment_kind(scenario)
    if kind == "updown":
        return ("own", "no_feedback", "full_sine") if 2 in controllers else ("own", "full_sine")
    return {"flat": ("own", "seeds"), "slope": ("own", "converse", "lower")}.get(kind, ())


def claims_of(
    labels: Sequence[str],
    controllers: Sequence[int],
    tests: Mapping[str, Outcomes],
    seed_labels: Sequence[str] = (),
    metrics: Sequence[Mapping[str, Any]] = (),
    generations: int = 0,
) -> list[Claim]:
    """The claims a run tests, judged on ``tests`` (:data:`TESTS` -> Outcomes, rows in
    ``labels`` order; "seeds" in ``seed_labels`` order). A flat run tests 1 (and 2 with both
    controllers), a single-slope run 3, an up-and-down run 4 (both controllers), 5 and 6."""
    own = tests.get("own")
    if own is None:  # needed_tests is empty: the scenario tests no claim, so nothing was run
        return []
    kind = experiment_kind(own.scenario)
    both = {1, 2} <= set(controllers)
    if kind == "flat":
        out = [beyond_seed(labels, own, seed_labels, tests["seeds"])]
        if both:
            out.append(same_end_faster_start(controllers, own, metrics, generations))
        return out
    if kind == "slope":
        return [specialists(own, tests["converse"], tests["lower"])]
    if kind == "updown":
        out = [climbing_needs_feedback(controllers, own)] if both else []
        if 2 in controllers:
            out.append(feedback_needed(controllers, own, tests["no_feedback"]))
        return out + [full_sine(controllers, tests["full_sine"])]
    return []


def verdict(
    holds_mjx: bool | None, holds_c: bool | None, provisional: str | None, c_run: bool = True
) -> str:
    """The claims table's verdict: a claim is reproduced only if it holds in MuJoCo C at the
    accurate settings, and only in a finished full-size run (``provisional``: why not).
    ``c_run``: whether MuJoCo C was run at all (a report with reference=false)."""
    if not c_run:
        return "not run in MuJoCo C"
    if holds_c is None:
        return "not testable" + (f" yet ({provisional})" if provisional else " in this run")
    if provisional:
        return f"provisional ({provisional}): {'holds' if holds_c else 'fails'} in MuJoCo C"
    mjx = {True: "", False: " (fails in MJX)", None: " (not testable in MJX)"}[holds_mjx]
    return ("reproduced" if holds_c else "not reproduced") + mjx
