"""Could a real DARwIn-OP walk this gait? Figures from a recorded stage, MJX or MuJoCo C.

A gait is implausible when the legs cross or pass through each other, when it leans on the
servos' limits all the time, or when it needs joint speeds a MX-28 cannot give. The figures
are reduced over the stage's active control periods (before a fall or an early stop); the
per-period inputs are those of :class:`mjxgp.sim.rollout.Trajectory` and
:class:`mjxgp.sim.reference.StageResult`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

FIGURES: dict[str, str] = {
    "min_foot_separation_m": "min foot separation (m)",
    "leg_contact_share": "leg-leg contact share",
    "peak_leg_force_n": "peak leg-leg force (N)",
    "torque_limited_share": "servo steps at torque limit",
    "speed_limited_share": "joint steps at no-load speed",
    "peak_joint_speed": "peak joint speed (rad/s)",
    "stance_slip_m": "stance slip (m)",
    "step_height_m": "step height (m)",
}
"""Name -> column heading. Foot separation: the left foot's origin minus the right's along the
torso's lateral +y axis; a straight stance gives 0.074 m, and below 0 the feet have crossed.
Stance slip and step height: see stance_slip and step_height."""

STANCE_LOAD_N = 7.0
"""N: a foot is in stance while its sole bears at least this, a quarter of the robot's weight
(2.9 kg, ../shared/reference/darwin-op-facts.md; the model's mass is checked against it)."""


def _foot_rows(x: np.ndarray, k: int, pad: Any = None) -> np.ndarray:
    """x [..., T, 2, *rest] (k = len(rest)) as one row of T + 1 periods per (leading index,
    foot), flattened: [rows * (T + 1), *rest]. The extra period is `pad`, or a copy of the
    last where pad is None."""
    x = np.moveaxis(np.asarray(x), -1 - k, -2 - k)  # [..., 2, T, *rest]
    t, rest = x.shape[-1 - k], x.shape[x.ndim - k :]
    x = x.reshape(-1, t, *rest)
    extra = x[:, -1:] if pad is None else np.full((x.shape[0], 1, *rest), pad, x.dtype)
    return np.concatenate([x, extra], axis=1).reshape(-1, *rest)


def _runs(mask: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The runs of True along the time axis of mask bool[..., T, 2], per (leading index,
    foot): (the _foot_rows index of each run's first period, of its last, the run's row, the
    number of rows). The padding period (False) ends every run inside its row."""
    flat = _foot_rows(mask, 0, pad=False)
    edge = np.diff(flat.astype(np.int8), prepend=np.int8(0))
    starts, ends = np.flatnonzero(edge == 1), np.flatnonzero(edge == -1) - 1
    width = mask.shape[-2] + 1
    return starts, ends, starts // width, flat.size // width


def stance_slip(soles: np.ndarray, foot_force: np.ndarray, active: np.ndarray) -> np.ndarray:
    """f[...]: the horizontal distance (m) the soles' middles move from the start to the end of
    each stance (a run of active periods whose foot_force is at least STANCE_LOAD_N), summed
    over stances and both feet. A foot that steps lifts and sets down again, so its stances
    barely move; a shuffle slides its loaded feet along the ground. The sole's middle, not the
    foot's origin 33.5 mm above it, so that rocking on the sole moves it little. soles
    f[..., T, 2, 3], foot_force f[..., T, 2], active bool[..., T]; NaN where nothing was
    active."""
    active = np.asarray(active, bool)
    stance = (np.asarray(foot_force) >= STANCE_LOAD_N) & active[..., None]
    starts, ends, row, n_rows = _runs(stance)
    xy = _foot_rows(np.asarray(soles, np.float64)[..., :2], 1)
    moved = np.linalg.norm(xy[ends] - xy[starts], axis=-1)
    total = np.bincount(row, weights=moved, minlength=n_rows).reshape(*active.shape[:-1], 2)
    return np.where(np.any(active, -1), total.sum(-1), np.nan)


def step_height(sole_height: np.ndarray, foot_force: np.ndarray, active: np.ndarray) -> np.ndarray:
    """f[...]: the mean over swings (runs of active periods whose foot_force is under
    STANCE_LOAD_N), both feet, of the swing's peak sole height above that sole's lowest in the
    stage (m), so that the sole's own offset and the ground's contact depth cancel. 0 for a
    robot that never unloads a foot; NaN where nothing was active. sole_height f[..., T, 2]
    (above the ground under the sole), foot_force f[..., T, 2], active bool[..., T]."""
    active = np.asarray(active, bool)
    h = np.asarray(sole_height, np.float64)
    lowest = np.min(np.where(active[..., None], h, np.inf), axis=-2, keepdims=True)
    swing = (np.asarray(foot_force) < STANCE_LOAD_N) & active[..., None]
    starts, _, row, n_rows = _runs(swing)
    lead = active.shape[:-1]
    if starts.size == 0:
        return np.where(np.any(active, -1), 0.0, np.nan)
    # outside the swings -inf, so each reduceat span (to the next swing) peaks inside its own
    clearance = _foot_rows(np.where(swing, h - lowest, -np.inf), 0)
    peak = np.maximum.reduceat(clearance, starts)
    total = np.bincount(row, weights=peak, minlength=n_rows).reshape(*lead, 2).sum(-1)
    count = np.bincount(row, minlength=n_rows).reshape(*lead, 2).sum(-1)
    mean = total / np.maximum(count, 1)
    return np.where(np.any(active, -1), mean, np.nan)


def _masked(x: np.ndarray, active: np.ndarray, reduce: Any, fill: float) -> np.ndarray:
    """reduce(x) over the time axis (after the leading axes of active [..., T]) where active."""
    mask = active.reshape(active.shape + (1,) * (x.ndim - active.ndim))
    out = reduce(np.where(mask, x, fill), axis=active.ndim - 1)
    return np.where(np.any(active, -1), out, np.nan)


def figures(rec: Any) -> dict[str, np.ndarray]:
    """The FIGURES of a recording with fields feet_torso f[..., T, 2, 3], soles f[..., T, 2, 3],
    sole_height f[..., T, 2], foot_force f[..., T, 2], leg_contact f[..., T], leg_force
    f[..., T], torque_limited f[..., T], speed_limited f[..., T], joint_speed f[..., T, 2, 6]
    and active bool[..., T] -> name: f[...] (NaN where nothing was active)."""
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
        "stance_slip_m": stance_slip(rec.soles, rec.foot_force, active),
        "step_height_m": step_height(rec.sole_height, rec.foot_force, active),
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
        if np.isnan(v):
            cells.append("n/a")
        elif name.endswith("_share"):
            cells.append(f"{100 * v:.2f} %")
        elif name.endswith("_m"):  # metres to the millimetre; a separation has a sign
            cells.append(f"{v:+.3f}" if "separation" in name else f"{v:.3f}")
        else:
            cells.append(f"{v:.2f}")
    return cells


def solution_rows(
    label: str, terrains: Sequence[str], engine: str, fig: Mapping[str, Any], i: int | None
) -> list[str]:
    """Markdown rows (solution, stage, engine, FIGURES) of one solution, one per stage; ``i``:
    its index in an MJX replay (figures f[N, S]), None for a MuJoCo C replay (figures f[S])."""
    return [
        f"| {label} | {t} | {engine} | "
        + " | ".join(row(fig, (k,) if i is None else (i, k)))
        + " |"
        for k, t in enumerate(terrains)
    ]


def table_head(first: list[str]) -> list[str]:
    """The markdown heading and rule of a table of FIGURES after columns ``first``."""
    cols = [*first, *FIGURES.values()]
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
