"""Reading a run folder (the layout documented in :mod:`mjxgp.train`): config, logs, checkpoints.

This is the I/O edge of the analysis package; everything it returns is plain numpy and
frozen dataclasses, so the rest of the package is pure functions of it.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjxgp import config as C
from mjxgp import gp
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
    """

    folder: Path
    cfg: TrainConfig
    generation: int
    solutions: tuple[Solution, ...]
    metrics: tuple[dict[str, Any], ...]
    state: dict[str, Any] | None


def read_jsonl(path: Path) -> list[dict[str, Any]]:
    """Records of a JSON-lines file; a line cut by a kill is skipped; [] if missing."""
    if not path.exists():
        return []
    out = []
    for line in path.read_text().splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return out


def load_config(folder: str | Path) -> TrainConfig:
    """The TrainConfig stored in ``folder/config.json``.

    Raises ConfigError (a ValueError) naming the folder or file: missing, not a folder, no
    config.json, or one that is empty, not JSON or holds a bad setting."""
    folder = Path(folder)
    if not folder.exists():
        raise C.ConfigError(f"{folder}: no such run folder")
    if not folder.is_dir():
        raise C.ConfigError(f"{folder}: a file, not a run folder")
    path = folder / "config.json"
    if not path.is_file():
        raise C.ConfigError(f"{path}: not found (is {folder} a run folder?)")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise C.ConfigError(f"{path}: unreadable ({e})") from None
    return C.parse_stored(text, str(path))


def checkpoint_steps(folder: str | Path) -> list[int]:
    """Generations that have a checkpoint folder, ascending."""
    d = Path(folder) / "checkpoints"
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def _state_like(cfg: TrainConfig) -> Any:
    """ShapeDtypeStructs of the checkpoint tree, without running (or compiling) anything."""
    from mjxgp import evolve
    from mjxgp.train import seed_programs

    seeds = seed_programs(cfg)
    shape = jax.eval_shape(lambda k: evolve.init_state(cfg, k, seeds)[0], evolve.initial_key(cfg))
    return evolve.to_tree(shape)


def restore_state(
    folder: str | Path, cfg: TrainConfig, generation: int | None = None
) -> tuple[dict[str, Any], int] | None:
    """(checkpoint tree as numpy, its generation), or None if the run has no usable checkpoint.

    ``generation=None``: the newest usable one, through :func:`mjxgp.train.restore_latest`.
    A given generation is read directly (read-only; train.py only restores the latest) and its
    digest checked with :func:`mjxgp.train.state_digest`.
    """
    import orbax.checkpoint as ocp

    from mjxgp import train

    folder = Path(folder)
    like = _state_like(cfg)
    check = lambda tree: train.check_programs(tree, cfg)  # noqa: E731
    if generation is None:
        got = train.restore_latest(folder, like, check)
        if got is None:
            return None
        tree, meta = got
        return jax.tree.map(np.asarray, tree), int(meta["generation"])
    steps = checkpoint_steps(folder)
    if generation not in steps:
        raise ValueError(f"{folder}: no checkpoint for generation {generation}; have {steps}")
    mngr = ocp.CheckpointManager((folder / train.CHECKPOINT_DIR).absolute())
    try:
        got = mngr.restore(
            generation,
            args=ocp.args.Composite(
                state=ocp.args.StandardRestore(train.abstract_like(like)),
                meta=ocp.args.JsonRestore(),
            ),
        )
    finally:
        mngr.close()
    tree = jax.tree.map(np.asarray, got["state"])
    if dict(got["meta"]).get("digest") != train.state_digest(tree):
        raise ValueError(f"{folder}: checkpoint {generation} does not match its digest")
    check(tree)
    return tree, generation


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

    Without a usable checkpoint the best individuals come from summary.json.
    """
    folder = Path(folder)
    cfg = load_config(folder)
    got = restore_state(folder, cfg, checkpoint)
    if got is not None:
        tree, generation = got
        sols = champions(tree, cfg)
    else:
        summary_path = folder / "summary.json"
        if not summary_path.exists():
            raise FileNotFoundError(f"{folder}: neither a usable checkpoint nor summary.json")
        summary = json.loads(summary_path.read_text())
        tree, generation, sols = None, int(summary["generations"]), summary_solutions(summary)
    sols = with_indices(sols, read_jsonl(folder / "best.jsonl"))
    metrics = tuple(read_jsonl(folder / "metrics.jsonl"))
    return Run(folder, cfg, generation, sols, metrics, tree)


def best_table(solutions: tuple[Solution, ...]) -> str:
    """Markdown list of solutions with fitness and the four motor programs as infix text."""
    lines = []
    for s in solutions:
        lines.append(f"**{s.label}** (fitness {s.fitness:.4f}, generation {s.generation})\n")
        for name, text in zip(gp.PROGRAM_NAMES, s.infix, strict=True):
            lines.append(f"- `{name}`: `{text}`")
        lines.append("")
    return "\n".join(lines)
