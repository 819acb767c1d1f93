"""Scenarios: what an evaluation asks of an individual (paper sections 3.2 and 4).

A scenario is data: its stages (one terrain each, all of the same duration, started from the
same posture at the terrain's start), an optional early stop at a maximum forward displacement
(the up-and-down experiment's 0.8 m), and the penalty coefficients of eq. 8.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from mjxgp.sim.terrain import TERRAINS


@dataclasses.dataclass(frozen=True)
class Scenario:
    """Defaults are the paper's flat-ground experiment (N = 1, 30 s, c_fall = 1, c_nan = 10)."""

    # a Literal of the names, so the command line lists them (mjxgp.cli)
    terrains: tuple[Literal[TERRAINS], ...] = dataclasses.field(
        default=("flat",), metadata={"help": "one terrain per stage"}
    )
    duration_s: float = dataclasses.field(
        default=30.0, metadata={"help": "simulated seconds of every stage"}
    )
    max_forward_m: float | None = dataclasses.field(
        default=None,
        metadata={"help": "a stage ends once the torso is this far forward (m); none: no limit"},
    )
    c_fall: float = dataclasses.field(
        default=1.0, metadata={"help": "eq. 8: penalty coefficient of a fall"}
    )
    c_nan: float = dataclasses.field(
        default=10.0,
        metadata={"help": "eq. 8: penalty coefficient of an impossible joint command (v_nan)"},
    )

    def __post_init__(self) -> None:
        if not self.terrains:
            raise ValueError("scenario.terrains: at least one stage is needed")
        for t in self.terrains:
            if t not in TERRAINS:
                raise ValueError(
                    f"scenario.terrains: unknown terrain {t!r}; valid: {', '.join(TERRAINS)}"
                )
        if not (self.duration_s > 0 and math.isfinite(self.duration_s)):
            raise ValueError(f"scenario.duration_s must be > 0 s, got {self.duration_s}")
        if self.max_forward_m is not None and not (
            self.max_forward_m > 0 and math.isfinite(self.max_forward_m)
        ):
            raise ValueError(f"scenario.max_forward_m must be positive, got {self.max_forward_m}")
        for name in ("c_fall", "c_nan"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"scenario.{name} must be >= 0, got {getattr(self, name)}")

    @property
    def n_stages(self) -> int:
        return len(self.terrains)


SCENARIOS: dict[str, Scenario] = {
    "flat": Scenario(),
    "slope_up": Scenario(terrains=("up",), duration_s=40.0, c_fall=0.2),
    "slope_down": Scenario(terrains=("down",), duration_s=40.0, c_fall=0.2),
    "updown": Scenario(terrains=("up", "down"), duration_s=40.0, max_forward_m=0.8, c_fall=0.2),
    # generalisation test of section 4.3: 80 s over a whole sine, down then up
    "full_sine": Scenario(terrains=("sine",), duration_s=80.0, c_fall=0.2),
}
