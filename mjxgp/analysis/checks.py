"""The paper's tests as pure functions of replays: Table 2, the disabled-feedback and
full-slope tests, the converse slope, and the comparison with the best seed (section 4).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from mjxgp.analysis.replay import Replay
from mjxgp.analysis.runs import Solution
from mjxgp.sim import Scenario
from mjxgp.sim.terrain import TOES_X, slope_end_x


def crossed_at(terrain: str) -> float | None:
    """Forward displacement (m) at which the toes reach the end of the terrain's last slope,
    None for flat ground: the paper's "from the starting point to the end of the slope, the
    robot needs to walk over 60 cm" (10 cm to the slope, 50 cm of it)."""
    end = slope_end_x(terrain)
    return None if end is None else end - TOES_X


SLOPE_CROSSED_M = crossed_at("up")  # one slope: up, down and the lower ones
FULL_SINE_CROSSED_M = crossed_at("sine")  # down, then up

COMPLETE_RULE = (
    "a stage is *complete* when the robot did not fall and no v_nan was flagged and, on a "
    f"slope, its toes got to the slope's end (forward >= {SLOPE_CROSSED_M:.2f} m, the paper's "
    "60 cm; standing still at the slope's foot is not completing it); on flat ground it is "
    "enough to stay up for the whole stage. Reaching max_forward_m is not needed: it ends a "
    "stage early, and the paper's controller-2 solutions completed their stages short of it"
)
FULL_PATH_RULE = (
    f"*walks the whole path*: no fall, no v_nan and forward >= {FULL_SINE_CROSSED_M:.2f} m "
    "(the toes at the end of the full sine: 10 cm to it, then 2 x 50 cm)"
)

CONVERSE = {"up": "down", "down": "up"}
"""Terrain swaps of the converse-slope test (section 4.2)."""


def completed(rp: Replay) -> np.ndarray:
    """bool[N, S]: each stage of the replay complete by :data:`COMPLETE_RULE`."""
    return stages_complete(rp.scenario, rp.forward, rp.fell, rp.invalid)


def stages_complete(
    scenario: Scenario, forward: np.ndarray, fell: np.ndarray, invalid: np.ndarray
) -> np.ndarray:
    """bool[N, S] by :data:`COMPLETE_RULE`: forward f[N, S] (m), fell bool[N, S], invalid
    bool[N]."""
    ok = ~fell & ~invalid[:, None]
    ends = [crossed_at(t) for t in scenario.terrains]
    need = np.array([-np.inf if e is None else e - 1e-6 for e in ends])  # 0.66 - 0.06 > 0.6
    return ok & (forward >= need)


def walked_full_path(rp: Replay) -> np.ndarray:
    """bool[N]: :data:`FULL_PATH_RULE` on the (single-stage) full-sine replay: its stage
    complete, the sine crossed at FULL_SINE_CROSSED_M."""
    return completed(rp).all(axis=-1)


def cell(forward: float, lateral: float, fell: bool) -> str:
    """Table cell of one stage: ``fwd / lat`` in m, or ``fall``."""
    return "fall" if fell else f"{forward:+.3f} / {lateral:+.3f}"


def yes_no(b: bool | None) -> str:
    return "-" if b is None else ("yes" if b else "no")


def table2(
    solutions: Sequence[Solution],
    scenario: Scenario,
    normal: Replay,
    no_feedback: Replay | None,
    full_slope: Replay | None,
) -> str:
    """Markdown Table 2: per solution the displacement on each stage (forward / lateral, m, or
    fall), stored and replayed fitness, disabled-feedback complete (controller 2 only) and
    full-slope walked. Replays are in ``solutions`` order."""
    stages = [f"stage {i}: {t} (fwd / lat m)" for i, t in enumerate(scenario.terrains)]
    head = ["solution", *stages, "f stored", "f replay", "disabled feedback", "full slope"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    done_nf = completed(no_feedback) if no_feedback is not None else None
    full = walked_full_path(full_slope) if full_slope is not None else None
    for i, s in enumerate(solutions):
        cells = [
            cell(normal.forward[i, k], normal.lateral[i, k], normal.fell[i, k])
            for k in range(scenario.n_stages)
        ]
        nf = None if done_nf is None or s.controller != 2 else bool(done_nf[i].all())
        fs = None if full is None else bool(full[i])
        rows.append(
            "| "
            + " | ".join(
                [
                    s.label,
                    *cells,
                    f"{s.fitness:.4f}",
                    f"{normal.fitness[i]:.4f}",
                    yes_no(nf),
                    yes_no(fs),
                ]
            )
            + " |"
        )
    return "\n".join(rows)


def converse_scenario(scenario: Scenario) -> Scenario | None:
    """The converse-slope scenario of a slope specialist (up <-> down), None if not one."""
    if not any(t in CONVERSE for t in scenario.terrains) or "flat" in scenario.terrains:
        return None
    if len(scenario.terrains) != 1:
        return None  # an up-and-down run already faces both slopes
    return dataclasses.replace(scenario, terrains=(CONVERSE[scenario.terrains[0]],))


LOWER = {"up": "up_low", "down": "down_low"}
"""Terrain swaps of the lower-slope test (section 4.2: specialists also walk smaller slopes)."""


def lower_scenario(scenario: Scenario) -> Scenario | None:
    """The same stages on the lower slopes (:data:`LOWER`), None if no stage is a slope."""
    if not any(t in LOWER for t in scenario.terrains):
        return None
    return dataclasses.replace(scenario, terrains=tuple(LOWER.get(t, t) for t in scenario.terrains))


def displacement_rows(solutions: Sequence[Solution], rp: Replay) -> str:
    """Markdown rows: label, per stage ``fwd / lat`` or fall, fitness, complete."""
    done = completed(rp)
    head = ["solution", *(f"{t} (fwd / lat m)" for t in rp.scenario.terrains), "f", "complete"]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for i, s in enumerate(solutions):
        cells = [
            cell(rp.forward[i, k], rp.lateral[i, k], rp.fell[i, k])
            for k in range(rp.scenario.n_stages)
        ]
        rows.append(
            f"| {s.label} | "
            + " | ".join(cells)
            + f" | {rp.fitness[i]:.4f} | {yes_no(bool(done[i].all()))} |"
        )
    return "\n".join(rows)


SMALL_DRIFT_M = 0.01
"""A best seed's lateral drift under this (m) makes improvement_over_seed's lateral percentage
a ratio to round-off-sized numbers (the paper's seed drifted 3.5 cm)."""


def improvement_over_seed(
    best_forward: float, best_lateral: float, seed_forward: float, seed_lateral: float
) -> tuple[float, float]:
    """Percent improvement (forward, lateral) of a solution over the best seed, as in the
    paper's 360% / 43%: forward (fwd - fwd_seed) / |fwd_seed|, lateral (|lat_seed| - |lat|) /
    |lat_seed| (less drift is better); NaN where the seed's value is 0."""

    def pct(num: float, den: float) -> float:
        return float("nan") if den == 0 else 100.0 * num / den

    fwd = pct(best_forward - seed_forward, abs(seed_forward))
    lat = pct(abs(seed_lateral) - abs(best_lateral), abs(seed_lateral))
    return fwd, lat
