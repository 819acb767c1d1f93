"""A run folder as the analysis sees it: its best individuals, metrics and checkpoint.

The reading itself is :mod:`mjxgp.runfolder`'s; everything this module returns is plain numpy
and frozen dataclasses, so the rest of the package is pure functions of it.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np

from mjxgp import gp, runfolder
from mjxgp.config import TrainConfig


@dataclasses.dataclass(frozen=True)
class Solution:
    """One individual with what the run recorded about it.

    Attributes:
        label: short name for tables and legends, e.g. ``"run0 c2"`` or ``"seed3"``.
        run: run index (``cfg.first_run`` based); -1 for a seed.
        controller: 1 (open loop), 2 (with feedback), or 0 for a hand-tuned seed.
        programs: Programs[4, L] numpy, PROGRAM_NAMES order.
        infix: the four motor programs as infix text.
        fitness: stored fitness (eq. 8) or NaN if not stored.
        generation: generation it was evaluated in (-1: unknown / a seed).
        forward, lateral: f[S] stored displacements per stage (m), NaN if not stored.
        fell: bool[S] stored falls.
        index: its position in its (run, controller) population when it was evaluated (from
            best.jsonl; -1 unknown). With it a replay can repeat the training's batch layout.
    """

    label: str
    run: int
    controller: int
    programs: gp.Programs
    infix: tuple[str, ...]
    fitness: float
    generation: int
    forward: np.ndarray
    lateral: np.ndarray
    fell: np.ndarray
    index: int = -1


@dataclasses.dataclass(frozen=True)
class Run:
    """A loaded run folder.

    Attributes:
        folder: the run folder.
        cfg: its resolved TrainConfig (config.json).
        generation: generations evaluated in the state the solutions come from.
        solutions: best individual of each (run, controller), run-major then controller order.
        metrics: records of metrics.jsonl (one per generation, run and controller).
        state: the restored checkpoint tree (nested dicts of numpy arrays), None if none.
        physics_note: what differs between the run's recorded physics and today's (or that
            it recorded none), None if they match: replays then may not repeat the stored
            fitnesses.
    """

    folder: Path
    cfg: TrainConfig
    generation: int
    solutions: tuple[Solution, ...]
    metrics: tuple[dict[str, Any], ...]
    state: dict[str, Any] | None
    physics_note: str | None = None

    @property
    def device(self) -> str | None:
        """The device kind the run's last generation ran on (metrics.jsonl), None if unrecorded."""
        return (self.metrics[-1] if self.metrics else {}).get("device")

    def trained_here(self) -> bool:
        """Whether this process's device is the kind the run was trained on: only then can a
        replay in the training's batch layout repeat the stored fitnesses bit for bit."""
        return self.device == runfolder.device_kind()


def _infix(programs: gp.Programs) -> tuple[str, ...]:
    return tuple(
        gp.to_infix(gp.Programs(programs.ops[k], programs.consts[k]))
        for k in range(programs.ops.shape[0])
    )


def champions(tree: dict[str, Any], cfg: TrainConfig) -> tuple[Solution, ...]:
    """The champion of every (run, controller) in a checkpoint tree (see EvolutionState)."""
    ch = tree["champion"]
    out = []
    for r in range(cfg.runs):
        for ci, c in enumerate(cfg.controllers):
            p = gp.Programs(
                np.asarray(ch["programs"]["ops"][r, ci]),
                np.asarray(ch["programs"]["consts"][r, ci]),
            )
            out.append(
                Solution(
                    label=f"run{cfg.first_run + r} c{c}",
                    run=cfg.first_run + r,
                    controller=c,
                    programs=p,
                    infix=_infix(p),
                    fitness=float(ch["fitness"][r, ci]),
                    generation=int(ch["generation"][r, ci]),
                    forward=np.asarray(ch["forward"][r, ci], np.float64),
                    lateral=np.asarray(ch["lateral"][r, ci], np.float64),
                    fell=np.asarray(ch["fell"][r, ci], bool),
                )
            )
    return tuple(out)


def summary_solutions(summary: dict[str, Any]) -> tuple[Solution, ...]:
    """The best individuals of ``summary.json`` (used when no checkpoint restores)."""
    out = []
    for b in summary["best"]:
        p = gp.Programs(np.asarray(b["ops"], np.int32), np.asarray(b["consts"], np.float32))
        out.append(
            Solution(
                label=f"run{b['run']} c{b['controller']}",
                run=int(b["run"]),
                controller=int(b["controller"]),
                programs=p,
                infix=tuple(b["infix"]),
                fitness=float(b["fitness"]),
                generation=int(b["generation"]),
                forward=np.asarray(b["forward_m"], np.float64),
                lateral=np.asarray(b["lateral_m"], np.float64),
                fell=np.asarray(b["fell"], bool),
            )
        )
    return tuple(out)


def seed_solutions(cfg: TrainConfig, n: int | None = None) -> tuple[Solution, ...]:
    """The hand-tuned seed individuals of the run (``n`` of them; default ``cfg.n_seeds`` or
    the paper's 10 when the run used none), parsed with the run's GPConfig."""
    from mjxgp.sim.gait import seed_texts

    n = n if n is not None else (cfg.n_seeds or 10)
    s = cfg.n_stages
    nan = np.full(s, np.nan)
    out = []
    for i, texts in enumerate(seed_texts(n)):
        p = gp.parse_individual(list(texts), cfg.gp, sensors=False)
        out.append(
            Solution(f"seed{i}", -1, 0, p, tuple(texts), np.nan, -1, nan, nan, np.zeros(s, bool))
        )
    return tuple(out)


def with_indices(
    solutions: tuple[Solution, ...], best: list[dict[str, Any]]
) -> tuple[Solution, ...]:
    """Solutions with ``index`` taken from the best.jsonl record of their generation."""
    where = {(b["generation"], b["run"], b["controller"]): int(b["index"]) for b in best}
    return tuple(
        dataclasses.replace(s, index=where.get((s.generation, s.run, s.controller), -1))
        for s in solutions
    )


def load_run(folder: str | Path, checkpoint: int | None = None) -> Run:
    """Load a run folder at a checkpoint (default: the newest usable one).

    Without a usable checkpoint the best individuals come from summary.json. Prints a warning
    (stderr) when the run's physics differs from today's or was not recorded.
    """
    folder = Path(folder)
    cfg = runfolder.load_config(folder)
    note, _ = runfolder.physics_note(folder, cfg)
    if note:
        runfolder.warn(f"{note}; replays may not repeat the stored fitnesses")
    got = runfolder.restore(folder, cfg, checkpoint)
    if got is not None:
        tree, meta = got
        generation, sols = int(meta["generation"]), champions(tree, cfg)
    else:
        summary = runfolder.read_summary(folder)
        if summary is None:
            raise FileNotFoundError(f"{folder}: neither a usable checkpoint nor summary.json")
        tree, generation, sols = None, int(summary["generations"]), summary_solutions(summary)
    sols = with_indices(sols, runfolder.read_jsonl(folder / runfolder.BEST))
    metrics = tuple(runfolder.read_jsonl(folder / runfolder.METRICS))
    return Run(folder, cfg, generation, sols, metrics, tree, note)


def best_table(solutions: tuple[Solution, ...]) -> str:
    """Markdown list of solutions with fitness and the four motor programs as infix text."""
    lines = []
    for s in solutions:
        lines.append(f"**{s.label}** (fitness {s.fitness:.4f}, generation {s.generation})\n")
        for name, text in zip(gp.PROGRAM_NAMES, s.infix, strict=True):
            lines.append(f"- `{name}`: `{text}`")
        lines.append("")
    return "\n".join(lines)
