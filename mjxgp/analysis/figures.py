"""Figures like the paper's (matplotlib, Agg): each function returns a Figure; saving is the
caller's. Axes follow the simulator (forward +x, lateral +y = left, metres); the paper's
Delta_z is our forward and its Delta_x our lateral.
"""

from __future__ import annotations

import functools
import io
from collections.abc import Sequence
from typing import Any

import matplotlib

matplotlib.use("Agg")  # no display needed; set before pyplot is imported
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from mjxgp import fsio  # noqa: E402
from mjxgp.analysis.runs import Solution  # noqa: E402

# paper's markers: seeds magenta stars, controller 1 blue squares, controller 2 red triangles
STYLE = {
    0: dict(marker="*", color="m", label="seeds (hand-tuned)", s=120),
    1: dict(marker="s", color="tab:blue", label="controller 1 (open loop)", s=60),
    2: dict(marker="^", color="tab:red", label="controller 2 (feedback)", s=70),
}
LINE = {1: dict(color="tab:blue", ls="-"), 2: dict(color="tab:red", ls="--")}


@functools.cache
def foot_box() -> tuple[np.ndarray, np.ndarray]:
    """(half extents f[2] (x, y), offsets f[2, 2] per foot (left, right)) of the sole boxes in
    the foot body frames (m), read from the model's ``l_foot`` / ``r_foot`` geoms."""
    from mjxgp.sim.model import LEGS, default_model

    m = default_model()
    half = np.asarray(m.geom(f"{LEGS[0]}_foot").size[:2], float)
    offs = np.stack([np.asarray(m.geom(f"{leg}_foot").pos[:2], float) for leg in LEGS])
    return half, offs


def footprint(pos: np.ndarray, yaw: float, foot: int) -> np.ndarray:
    """f[4, 2] corners (x, y) in m of foot ``foot``'s sole seen from above; pos f[>=2] the foot
    body origin, yaw its heading (rad)."""
    half, offs = foot_box()
    local = offs[foot] + np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * half
    c, s = np.cos(yaw), np.sin(yaw)
    return pos[:2] + local @ np.array([[c, s], [-s, c]])


def touchdowns(touch: np.ndarray, active: np.ndarray) -> list[tuple[int, int]]:
    """(period, foot) at every touch-down: contact starts (or is held at the start) while the
    stage is active. touch bool[T, 2], active bool[T]."""
    t = touch & active[:, None]
    start = t & ~np.concatenate([np.zeros((1, 2), bool), t[:-1]])
    return [(int(k), int(f)) for k, f in zip(*np.nonzero(start), strict=True)]


def draw_top_view(
    ax: Any,
    com: np.ndarray,
    feet: np.ndarray,
    feet_yaw: np.ndarray | None,
    touch: np.ndarray,
    active: np.ndarray,
) -> None:
    """CoM path (red) over the footprints (blue) of one stage. com f[T, 3], feet f[T, 2, 3],
    feet_yaw f[T, 2] (None: 0), touch bool[T, 2], active bool[T]."""
    yaw = np.zeros(feet.shape[:2]) if feet_yaw is None else feet_yaw
    for k, f in touchdowns(touch, active):
        corners = footprint(feet[k, f], float(yaw[k, f]), f)
        ax.add_patch(Polygon(corners, closed=True, fill=False, ec="tab:blue", lw=0.8))
    live = active if active.any() else np.ones_like(active)
    ax.plot(com[live, 0], com[live, 1], color="red", lw=1.5, label="CoM")
    ax.plot([], [], color="tab:blue", lw=0.8, label="feet at touch-down")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("forward x (m)")
    ax.set_ylabel("lateral y (m, + left)")
    ax.grid(alpha=0.3)


def trajectory_figure(
    title: str,
    stage_names: Sequence[str],
    com: Sequence[np.ndarray],
    feet: Sequence[np.ndarray],
    feet_yaw: Sequence[np.ndarray | None],
    touch: Sequence[np.ndarray],
    active: Sequence[np.ndarray],
) -> Figure:
    """Fig. 5/8/9/10: one top-view panel per stage (sequences over stages, shapes as in
    :func:`draw_top_view`)."""
    n = len(stage_names)
    fig, axes = plt.subplots(n, 1, figsize=(9, 3.2 * n), squeeze=False)
    for s in range(n):
        ax = axes[s, 0]
        draw_top_view(ax, com[s], feet[s], feet_yaw[s], touch[s], active[s])
        ax.set_title(f"{title}: stage {s} ({stage_names[s]})")
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def replay_trajectory_figure(rp: Any, i: int, title: str) -> Figure:
    """:func:`trajectory_figure` of individual ``i`` of an MJX replay (analysis.replay.Replay),
    every stage."""
    s = range(rp.scenario.n_stages)
    return trajectory_figure(
        title,
        rp.scenario.terrains,
        [rp.com[i, k] for k in s],
        [rp.feet[i, k] for k in s],
        [rp.feet_yaw[i, k] for k in s],
        [rp.touch[i, k] for k in s],
        [rp.active[i, k] for k in s],
    )


def displacement_figure(
    title: str,
    stage_names: Sequence[str],
    solutions: Sequence[Solution],
    forward: np.ndarray,
    lateral: np.ndarray,
    highlight: int | None = None,
    fell: np.ndarray | None = None,
) -> Figure:
    """Fig. 3/7: lateral (horizontal) vs forward (vertical) displacement per stage.

    solutions: N individuals (controller 0 = seed); forward, lateral f[N, S] (m); highlight:
    index of the solution to circle and name; fell: bool[N, S], falls crossed out (their
    displacement is the one at the fall).
    """
    n = len(stage_names)
    fig, axes = plt.subplots(1, n, figsize=(5.5 * n, 4.5), squeeze=False)
    ctrl = np.array([s.controller for s in solutions])
    for st in range(n):
        ax = axes[0, st]
        ax.scatter([0], [0], marker="+", color="k", s=80, label="start (0, 0)")
        for c, style in STYLE.items():
            sel = ctrl == c
            if sel.any():
                ax.scatter(lateral[sel, st], forward[sel, st], **style, ec="k", lw=0.4)
        if fell is not None and fell[:, st].any():
            down = fell[:, st]
            ax.scatter(
                lateral[down, st], forward[down, st], marker="x", color="r", s=90, label="fell"
            )
        if highlight is not None:
            ax.scatter(
                lateral[highlight, st],
                forward[highlight, st],
                s=300,
                facecolors="none",
                edgecolors="k",
                lw=1.2,
            )
            ax.annotate(
                f"best: {solutions[highlight].label}",
                (lateral[highlight, st], forward[highlight, st]),
                textcoords="offset points",
                xytext=(8, 8),
                fontsize=8,
            )
        ax.set_xlabel("lateral displacement (m, + left)")
        ax.set_ylabel("forward displacement (m)")
        ax.set_title(f"{title}: stage {st} ({stage_names[st]})")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def fitness_figure(metrics: Sequence[dict[str, Any]], title: str) -> Figure:
    """Fig. 4: best fitness per generation; per controller the best over its runs (thick) and
    each run (thin). metrics: records of metrics.jsonl."""
    fig, ax = plt.subplots(figsize=(7, 4.2))
    series: dict[tuple[int, int], dict[int, float]] = {}
    for m in metrics:
        series.setdefault((m["controller"], m["run"]), {})[m["generation"]] = m["best_fitness"]
    for c in sorted({c for c, _ in series}):
        runs = {r: v for (cc, r), v in series.items() if cc == c}
        gens = sorted({g for v in runs.values() for g in v})
        for v in runs.values():
            g = sorted(v)
            ax.plot(g, [v[k] for k in g], **LINE.get(c, {}), lw=0.7, alpha=0.45)
        best = [max(v[g] for v in runs.values() if g in v) for g in gens]
        ax.plot(
            gens,
            best,
            **LINE.get(c, {}),
            lw=2.2,
            marker="o",
            ms=3,
            label=f"controller {c}: best of {len(runs)} runs (thin: each run)",
        )
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("generation")
    ax.set_ylabel("best fitness f (eq. 8, m)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    return fig


def transfer_comparison_figure(
    runs: Sequence[tuple[str, Sequence[int], dict[str, Any], float]], title: str
) -> Figure:
    """Issue 12's comparison: what robust evaluation buys in transfer and costs in speed.
    runs: (label, the generation of each generation best, the transfer's ``per_individual``
    record (`mjxgp.bench`'s transfer part: walk_rate f[n], median_forward_m f[n], forward_m
    f[n, 1 + M] with the unperturbed world first), GPU seconds per generation). Left: the
    share of the M held-out worlds each generation best walks; middle: its median forward
    distance there (solid) and unperturbed (dotted); right: seconds per generation."""
    fig, (walk, fwd, cost) = plt.subplots(
        1, 3, figsize=(12, 3.8), gridspec_kw={"width_ratios": [2, 2, 1]}
    )
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (label, gens, per, _), col in zip(runs, colours, strict=False):
        walk.plot(gens, 100 * np.asarray(per["walk_rate"]), "o-", color=col, ms=3, label=label)
        fwd.plot(gens, per["median_forward_m"], "o-", color=col, ms=3, label=f"{label}, held-out")
        unperturbed = np.asarray(per["forward_m"])[:, 0]
        fwd.plot(gens, unperturbed, ":", color=col, label=f"{label}, unperturbed")
    walk.set_ylabel("held-out worlds walked (%)")
    walk.set_ylim(-5, 105)
    fwd.set_ylabel("forward distance (m)")
    for ax in (walk, fwd):
        ax.set_xlabel("generation (its best individual)")
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    labels = [r[0] for r in runs]
    seconds = [r[3] for r in runs]
    cost.bar(labels, seconds, color=colours[: len(runs)])
    for x, sec in enumerate(seconds):
        cost.annotate(f"{sec:.2f} s", (x, sec), ha="center", va="bottom", fontsize=8)
    cost.set_ylabel("GPU seconds per generation")
    cost.grid(alpha=0.3, axis="y")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def save(fig: Figure, path: Any) -> None:
    """Write ``fig`` as PNG (atomically, see :mod:`mjxgp.fsio`) and free it."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    fsio.atomic_write_bytes(path, buf.getvalue())
