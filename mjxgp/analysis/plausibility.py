"""Could a real DARwIn-OP walk this gait? Figures from a recorded stage, MJX or MuJoCo C.

A gait is implausible when the legs cross or pass through each other, when a part of the
body other than the soles goes into the ground (only the soles collide with it), when it
leans on the servos' limits all the time, or when it needs joint speeds a MX-28 cannot give.
The figures are reduced over the stage's active control periods (before a fall or an early
stop); the per-period inputs are those of :class:`mjxgp.sim.rollout.Trajectory` and
:class:`mjxgp.sim.reference.StageResult`, and the recorded poses for the body clearance.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import mujoco
import numpy as np

from mjxgp.sim.model import robot_index
from mjxgp.sim.terrain import height_np

FIGURES: dict[str, str] = {
    "min_foot_separation_m": "min foot separation (m)",
    "leg_contact_share": "leg-leg contact share",
    "peak_leg_force_n": "peak leg-leg force (N)",
    "torque_limited_share": "servo steps at torque limit",
    "speed_limited_share": "joint steps at no-load speed",
    "peak_joint_speed": "peak joint speed (rad/s)",
    "stance_slip_m": "stance slip (m)",
    "step_height_m": "step height (m)",
    "min_body_clearance_m": "lowest body part above ground (m)",
}
"""Name -> column heading. Foot separation: the left foot's origin minus the right's along the
torso's lateral +y axis; a straight stance gives 0.074 m, and below 0 the feet have crossed.
Stance slip, step height and body clearance: see stance_slip, step_height and
body_clearance."""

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


_RIM = 8  # points per end circle of a cylinder: its lowest point to within 1 - cos(22.5 deg)


def _geom_points(m: mujoco.MjModel, g: int) -> tuple[np.ndarray, float]:
    """(points f[K, 3] in geom g's frame, radius): the geom's lowest point in any pose is the
    lowest of its points minus the radius (box: its corners; capsule: its segment's ends;
    sphere: its centre; cylinder: its end circles, sampled)."""
    size, kind = m.geom_size[g], m.geom_type[g]
    types = mujoco.mjtGeom
    if kind == types.mjGEOM_BOX:
        signs = np.array(np.meshgrid(*[[-1.0, 1.0]] * 3, indexing="ij")).reshape(3, -1).T
        return signs * size, 0.0
    if kind == types.mjGEOM_CAPSULE:
        return np.array([[0.0, 0.0, -size[1]], [0.0, 0.0, size[1]]]), float(size[0])
    if kind == types.mjGEOM_SPHERE:
        return np.zeros((1, 3)), float(size[0])
    if kind == types.mjGEOM_CYLINDER:
        a = np.linspace(0.0, 2 * np.pi, _RIM, endpoint=False)
        ring = np.stack([size[0] * np.cos(a), size[0] * np.sin(a), np.zeros(_RIM)], -1)
        return np.concatenate([ring - [0, 0, size[1]], ring + [0, 0, size[1]]]), 0.0
    name = m.geom(g).name or f"geom {g}"
    raise ValueError(f"body_clearance: {name} is a {types(kind).name}, which it cannot bound")


def body_geoms(m: mujoco.MjModel) -> np.ndarray:
    """int[G]: the robot's geoms that the ground must not meet: every geom of a body under the
    torso except the feet's. The feet are the soles: their contact spheres meet the ground,
    and their boxes' undersides lie flush with the spheres' bottoms (a box's edge dips a few
    mm below while its sole rocks on the spheres, which a real sole's edge would too)."""
    idx = robot_index(m)
    root = m.body_rootid
    feet = set(idx.foot_bodies.tolist())
    return np.array(
        [
            g
            for g in range(m.ngeom)
            if root[m.geom_bodyid[g]] == idx.torso_body and m.geom_bodyid[g] not in feet
        ]
    )


_CHUNK = 4096  # poses per block of body_clearance: bounds its arrays to a few tens of MB


def body_clearance(m: mujoco.MjModel, qpos: np.ndarray, terrain: str) -> np.ndarray:
    """f[...]: for each pose qpos f[..., nq] of model m, the height (m) of the lowest point
    of the body_geoms above the ground under it (terrain's height at that point's x). Those
    parts do not collide with the ground in the model (only the soles do), so below 0 a knee,
    a hand or the torso is in the ground: a pose no real robot can take."""
    qpos = np.asarray(qpos, np.float64)
    geoms = body_geoms(m)
    local = [_geom_points(m, int(g)) for g in geoms]
    # every geom's points in one list: which geom each belongs to, and the radius it drops
    which = np.concatenate([np.full(len(p), j) for j, (p, _) in enumerate(local)])
    points = np.concatenate([p for p, _ in local])
    drop = np.concatenate([np.full(len(p), r) for p, r in local])
    rows = qpos.reshape(-1, m.nq)
    lowest = np.empty(len(rows))
    pos, rot = np.empty((_CHUNK, len(geoms), 3)), np.empty((_CHUNK, len(geoms), 3, 3))
    d = mujoco.MjData(m)
    for start in range(0, len(rows), _CHUNK):
        block = rows[start : start + _CHUNK]
        for t, q in enumerate(block):
            d.qpos[:] = q
            mujoco.mj_kinematics(m, d)
            pos[t], rot[t] = d.geom_xpos[geoms], d.geom_xmat[geoms].reshape(-1, 3, 3)
        n = len(block)
        world = pos[:n, which] + np.einsum("tpij,pj->tpi", rot[:n, which], points)  # [n, P, 3]
        ground = height_np(world[..., 0].ravel(), terrain).reshape(n, -1)
        lowest[start : start + n] = np.min(world[..., 2] - drop - ground, axis=1)
    return lowest.reshape(qpos.shape[:-1])


def _masked(x: np.ndarray, active: np.ndarray, reduce: Any, fill: float) -> np.ndarray:
    """reduce(x) over the time axis (after the leading axes of active [..., T]) where active."""
    mask = active.reshape(active.shape + (1,) * (x.ndim - active.ndim))
    out = reduce(np.where(mask, x, fill), axis=active.ndim - 1)
    return np.where(np.any(active, -1), out, np.nan)


def figures(rec: Any, clearance: np.ndarray) -> dict[str, np.ndarray]:
    """The FIGURES of a recording with fields feet_torso f[..., T, 2, 3], soles f[..., T, 2, 3],
    sole_height f[..., T, 2], foot_force f[..., T, 2], leg_contact f[..., T], leg_force
    f[..., T], torque_limited f[..., T], speed_limited f[..., T], joint_speed f[..., T, 2, 6]
    and active bool[..., T], and its body_clearance f[..., T] -> name: f[...] (NaN where
    nothing was active)."""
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
        "min_body_clearance_m": _masked(np.asarray(clearance), active, np.min, np.inf),
    }


def crossed(fig: Mapping[str, Any]) -> np.ndarray:
    """bool[...]: the feet crossed (a negative minimum separation) or the legs touched."""
    sep = np.asarray(fig["min_foot_separation_m"])
    return (sep < 0) | (np.asarray(fig["leg_contact_share"]) > 0)


def in_ground(fig: Mapping[str, Any]) -> np.ndarray:
    """bool[...]: a body part other than the soles went below the ground (body_clearance)."""
    return np.asarray(fig["min_body_clearance_m"]) < 0


def row(fig: Mapping[str, Any], index: tuple = ()) -> list[str]:
    """Formatted cells of FIGURES for one recording (index into the figures' leading axes)."""
    cells = []
    for name in FIGURES:
        v = float(np.asarray(fig[name])[index])
        if np.isnan(v):
            cells.append("n/a")
        elif name.endswith("_share"):
            cells.append(f"{100 * v:.2f} %")
        elif name.endswith("_m"):  # metres to the millimetre; separation, clearance signed
            signed = "separation" in name or "clearance" in name
            cells.append(f"{v:+.3f}" if signed else f"{v:.3f}")
        else:
            cells.append(f"{v:.2f}")
    return cells


def solution_rows(
    label: str, terrains: Sequence[str], engine: str, fig: Mapping[str, Any], i: int | None
) -> list[str]:
    """Markdown rows (solution, stage, engine, FIGURES, impossible) of one solution, one per
    stage; ``i``: its index in an MJX replay (figures f[N, S]), None for a MuJoCo C replay
    (figures f[S])."""
    rows = []
    for k, t in enumerate(terrains):
        at = (k,) if i is None else (i, k)
        cells = [label, t, engine, *row(fig, at), impossible(fig, at)]
        rows.append("| " + " | ".join(cells) + " |")
    return rows


IMPOSSIBLE = ((crossed, "legs crossed or touching"), (in_ground, "body in ground"))
"""What no real robot could do: (flag of the figures, its words), each flag bool[...]."""


def cannot_walk(fig: Mapping[str, Any]) -> np.ndarray:
    """bool[...]: any of :data:`IMPOSSIBLE` in the figures (each f[...])."""
    return np.logical_or.reduce([np.asarray(flag(fig), bool) for flag, _ in IMPOSSIBLE])


def impossible(fig: Mapping[str, Any], index: tuple = ()) -> str:
    """What no real robot could do in one recording (:data:`IMPOSSIBLE`), in words ("-" for
    nothing)."""
    found = [words for flag, words in IMPOSSIBLE if bool(np.asarray(flag(fig))[index])]
    return ", ".join(found) or "-"


def table_head(first: list[str]) -> list[str]:
    """The markdown heading and rule of a table of FIGURES (then `impossible`) after columns
    ``first``."""
    cols = [*first, *FIGURES.values(), "impossible"]
    return ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
