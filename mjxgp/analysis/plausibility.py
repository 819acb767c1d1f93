"""Could a real DARwIn-OP walk this gait? Figures from a recorded stage, MJX or MuJoCo C.

A gait is implausible when the legs cross or pass through each other, when it leans on the
servos' limits all the time, or when it needs joint speeds a MX-28 cannot give. The figures
are reduced over the stage's active control periods (before a fall or an early stop); the
per-period inputs are those of :class:`mjxgp.sim.rollout.Trajectory` and
:class:`mjxgp.sim.reference.StageResult`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

FIGURES: dict[str, str] = {
    "min_foot_separation_m": "min foot separation (m)",
    "leg_contact_share": "leg-leg contact share",
    "peak_leg_force_n": "peak leg-leg force (N)",
    "torque_limited_share": "servo steps at torque limit",
    "speed_limited_share": "joint steps at no-load speed",
    "peak_joint_speed": "peak joint speed (rad/s)",
}
"""Name -> column heading. Foot separation: the left foot's origin minus the right's along the
torso's lateral +y axis; a straight stance gives 0.074 m, and below 0 the feet have crossed."""


def _masked(x: np.ndarray, active: np.ndarray, reduce: Any, fill: float) -> np.ndarray:
    """reduce(x) over the time axis (after the leading axes of active [..., T]) where active."""
    mask = active.reshape(active.shape + (1,) * (x.ndim - active.ndim))
    out = reduce(np.where(mask, x, fill), axis=active.ndim - 1)
    return np.where(np.any(active, -1), out, np.nan)


def figures(rec: Any) -> dict[str, np.ndarray]:
    """The FIGURES of a recording with fields feet_torso f[..., T, 2, 3], leg_contact f[..., T],
    leg_force f[..., T], torque_limited f[..., T], speed_limited f[..., T], joint_speed
    f[..., T, 2, 6] and active bool[..., T] -> name: f[...] (NaN where nothing was active)."""
    active = np.asarray(rec.active, bool)
    sep = np.asarray(rec.feet_torso)[..., 0, 1] - np.asarray(rec.feet_torso)[..., 1, 1]
    n = np.maximum(np.sum(active, -1), 1)

    def mean(x: Any) -> np.ndarray:
        x = np.asarray(x, np.float64)
        return np.where(np.any(active, -1), np.sum(np.where(active, x, 0.0), -1) / n, np.nan)

    speed = np.max(np.asarray(rec.joint_speed), axis=(-2, -1))  # [..., T]
    return {
        "min_foot_separation_m": _masked(sep, active, np.min, np.inf),
        "leg_contact_share": mean(rec.leg_contact),
        "peak_leg_force_n": _masked(np.asarray(rec.leg_force), active, np.max, -np.inf),
        "torque_limited_share": mean(rec.torque_limited),
        "speed_limited_share": mean(rec.speed_limited),
        "peak_joint_speed": _masked(speed, active, np.max, -np.inf),
    }


def crossed(fig: Mapping[str, Any]) -> np.ndarray:
    """bool[...]: the feet crossed (a negative minimum separation) or the legs touched."""
    sep = np.asarray(fig["min_foot_separation_m"])
    return (sep < 0) | (np.asarray(fig["leg_contact_share"]) > 0)


def row(fig: Mapping[str, Any], index: tuple = ()) -> list[str]:
    """Formatted cells of FIGURES for one recording (index into the figures' leading axes)."""
    cells = []
    for name in FIGURES:
        v = float(np.asarray(fig[name])[index])
        if name.endswith("_share"):
            cells.append("n/a" if np.isnan(v) else f"{100 * v:.2f} %")
        else:
            cells.append(
                "n/a" if np.isnan(v) else f"{v:+.3f}" if "separation" in name else f"{v:.2f}"
            )
    return cells


def table_head(first: list[str]) -> list[str]:
    """The markdown heading and rule of a table of FIGURES after columns ``first``."""
    cols = [*first, *FIGURES.values()]
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
