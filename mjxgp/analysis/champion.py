"""Champion files: one evolved individual in a small JSON file, read by ``mjxgp.view``,
``mjxgp.export`` and ``mjxgp.report``.

A champion file holds what is needed to run the individual without its run folder: the four
motor programs (infix text and postfix tokens, PROGRAM_NAMES order), the controller number, the
settings the controller and the simulation depend on (``sim`` with its ``cpg``, ``gp``, the
run's ``scenario``), the physics its run evolved on (``physics``) and where it came from
(``provenance``). Layout (``version`` 1)::

    {"format": "mjxgp-champion", "version": 1, "controller": 2,
     "programs": {"names": [...4], "infix": [...4], "ops": [[int, ...] x4], "consts": [[...] x4]},
     "settings": {"sim": {...}, "gp": {...}, "scenario": {...}},
     "physics": {"timestep": ..., "solver": ..., "model_sha256": ..., ...} or null,
     "provenance": {"run_folder": ..., "exp": ..., "run": 0, "generation": 3, "fitness": ...,
                    "forward_m": [...], "lateral_m": [...], "fell": [...], "created": ...,
                    "model_sha256": ...}}

``ops``/``consts`` hold the program's tokens without the PAD tail; the infix text is checked
against them on load, so a hand-edited file cannot say one thing and run another.

``physics`` is the run folder's physics record (:func:`mjxgp.runfolder.physics_record`): the
resolved solver options, the robot's DoF count and the model file's sha256, so a replay can
tell whether it runs the robot the champion evolved on (:func:`physics_note`; loading a file
warns where it does not). It is null, or absent in files written before it existed, when the
run recorded none; such a file still loads, with a note. ``provenance.model_sha256`` is the
model file's when the champion file was written. A file from before issue 16 (no
``sim.fixed_arms``) is read as the robot it evolved on (:func:`mjxgp.config.before_issue16`).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mjxgp import config as C
from mjxgp import gp, runfolder
from mjxgp.gp import GPConfig
from mjxgp.gp.tokens import N_PROGRAMS
from mjxgp.sim import Scenario, SimConfig
from mjxgp.sim.model import model_digest

FORMAT = "mjxgp-champion"
VERSION = 1


@dataclasses.dataclass(frozen=True)
class Champion:
    """One individual with its settings. programs: Programs[4, L] numpy (L = gp.length)."""

    controller: int
    programs: gp.Programs
    infix: tuple[str, ...]
    sim: SimConfig
    gp: GPConfig
    scenario: Scenario
    provenance: dict[str, Any]
    # the run's physics record (mjxgp.runfolder.physics_record); None: not recorded
    physics: dict[str, Any] | None = None

    @property
    def label(self) -> str:
        p = self.provenance
        return str(p.get("label") or f"run{p.get('run', '?')} c{self.controller}")


def from_solution(
    sol: Any, cfg: C.TrainConfig, folder: str | Path, physics: dict[str, Any] | None = None
) -> Champion:
    """A champion from an :class:`mjxgp.analysis.runs.Solution` of a run with config ``cfg``
    and physics record ``physics`` (None: the run recorded none)."""
    if sol.controller not in (1, 2):
        raise ValueError(f"{sol.label}: only evolved individuals (controller 1 or 2) are champions")
    nums = lambda a: [None if not math.isfinite(v) else float(v) for v in np.asarray(a).tolist()]  # noqa: E731
    prov = {
        "label": sol.label,
        "run_folder": str(Path(folder).resolve()),
        "exp": cfg.exp,
        "run": int(sol.run),
        "generation": int(sol.generation),
        "fitness": float(sol.fitness) if math.isfinite(sol.fitness) else None,
        "forward_m": nums(sol.forward),
        "lateral_m": nums(sol.lateral),
        "fell": [bool(v) for v in np.asarray(sol.fell).tolist()],
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "model_sha256": model_digest(),
    }
    programs = gp.Programs(np.asarray(sol.programs.ops), np.asarray(sol.programs.consts))
    return Champion(
        sol.controller, programs, tuple(sol.infix), cfg.sim, cfg.gp, cfg.scenario, prov, physics
    )


def pick(solutions: Any, run: int | None, controller: int | None) -> Any:
    """The solution of (run, controller) among a run's best, the fittest (stored fitness) where
    one is left open; errors name the bad value and the valid ones."""
    runs = sorted({s.run for s in solutions})
    ctrls = sorted({s.controller for s in solutions})
    if run is not None and run not in runs:
        raise ValueError(f"run={run}: this run folder has runs {runs}")
    if controller is not None and controller not in ctrls:
        raise ValueError(f"controller={controller}: this run folder has controllers {ctrls}")
    cand = [
        s
        for s in solutions
        if (run is None or s.run == run) and (controller is None or s.controller == controller)
    ]
    fit = lambda s: s.fitness if math.isfinite(s.fitness) else -math.inf  # noqa: E731
    return max(cand, key=fit)


def from_run(
    folder: str | Path,
    run: int | None = None,
    controller: int | None = None,
    checkpoint: int | None = None,
) -> Champion:
    """The best individual (stored fitness) of ``run`` and ``controller`` of a run folder;
    None leaves that choice to the fitness. Raises FileNotFoundError for a missing folder."""
    from mjxgp.analysis.runs import load_run

    folder = Path(folder)
    if not (folder / "config.json").is_file():
        raise FileNotFoundError(f"{folder}: not a run folder (no config.json)")
    r = load_run(folder, checkpoint)  # warns if the run's physics is not today's
    physics = runfolder.recorded_physics(folder)
    return from_solution(pick(r.solutions, run, controller), r.cfg, folder, physics)


def _trimmed(p: gp.Programs) -> tuple[list[list[int]], list[list[float]]]:
    ops, consts = [], []
    for o, c in zip(np.asarray(p.ops), np.asarray(p.consts), strict=True):
        n = int(np.cumprod(o != gp.PAD).sum())
        ops.append([int(v) for v in o[:n]])
        consts.append([float(v) for v in c[:n]])
    return ops, consts


def to_json(ch: Champion) -> dict[str, Any]:
    """The champion as the JSON tree of the module docstring."""
    ops, consts = _trimmed(ch.programs)
    return {
        "format": FORMAT,
        "version": VERSION,
        "controller": ch.controller,
        "programs": {
            "names": list(gp.PROGRAM_NAMES),
            "infix": list(ch.infix),
            "ops": ops,
            "consts": consts,
        },
        "settings": {
            "sim": C.to_dict(ch.sim),
            "gp": C.to_dict(ch.gp),
            "scenario": C.to_dict(ch.scenario),
        },
        "physics": ch.physics,
        "provenance": ch.provenance,
    }


def from_json(tree: dict[str, Any], where: str = "champion") -> Champion:
    """Inverse of :func:`to_json`; ValueError naming ``where`` and the fault."""
    if tree.get("format") != FORMAT or tree.get("version") != VERSION:
        raise ValueError(
            f"{where}: not a {FORMAT} file of version {VERSION} "
            f"(format={tree.get('format')!r}, version={tree.get('version')!r})"
        )
    try:
        s = tree["settings"]
        settings = {"sim": s["sim"], "gp": s["gp"], "scenario": s["scenario"]}
        cfg = C.from_dict(C.stored_meaning(settings))
        controller = int(tree["controller"])
        progs = tree["programs"]
        infix = tuple(progs["infix"])
        ops, consts = progs["ops"], progs["consts"]
    except (KeyError, TypeError, C.ConfigError) as e:
        raise ValueError(f"{where}: bad champion file ({type(e).__name__}: {e})") from None
    if controller not in (1, 2):
        raise ValueError(f"{where}: controller must be 1 or 2, got {controller}")
    physics = tree.get("physics")
    if physics is not None and not isinstance(physics, dict):
        raise ValueError(f"{where}: physics must be a table or null, got {physics!r}")
    if len(ops) != N_PROGRAMS or len(consts) != N_PROGRAMS:
        raise ValueError(f"{where}: needs {N_PROGRAMS} programs, got {len(ops)}")
    L = cfg.gp.length
    o = np.zeros((N_PROGRAMS, L), np.int32)
    c = np.zeros((N_PROGRAMS, L), np.float32)
    for j in range(N_PROGRAMS):
        if len(ops[j]) > L or len(ops[j]) != len(consts[j]):
            raise ValueError(f"{where}: program {j} has {len(ops[j])} tokens (L = {L})")
        o[j, : len(ops[j])] = ops[j]
        c[j, : len(consts[j])] = consts[j]
    programs = gp.Programs(o, c)
    gp.validate(programs, cfg.gp)
    parsed = gp.parse_individual(list(infix), cfg.gp, sensors=controller == 2)
    for j, name in enumerate(gp.PROGRAM_NAMES):
        if not (np.array_equal(parsed.ops[j], o[j]) and np.array_equal(parsed.consts[j], c[j])):
            raise ValueError(f"{where}: program {j} ({name}): the infix text and tokens differ")
    prov = dict(tree.get("provenance") or {})
    return Champion(controller, programs, infix, cfg.sim, cfg.gp, cfg.scenario, prov, physics)


def physics_note(ch: Champion, where: str) -> tuple[str | None, bool]:
    """(what to tell about the physics ``ch`` evolved on versus what its ``sim`` gives today,
    whether it differs), as :func:`mjxgp.runfolder.physics_note` for a run folder: (None,
    False) when the record matches; a note and False when none was recorded, saying also
    whether the model file differs from the one the file was written with."""
    note, differs = runfolder.physics_verdict(
        where, ch.physics, ch.sim, "a champion file, or its run, made before they recorded it"
    )
    then = ch.provenance.get("model_sha256")
    if ch.physics is None and then and then != model_digest():
        note = f"{note}; and the model file is not the one it was written with"
    return note, differs


def save(ch: Champion, path: str | Path) -> Path:
    """Write a champion file (pretty JSON); returns its path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(to_json(ch), indent=1) + "\n")
    return path


def load(path: str | Path) -> Champion:
    """Read a champion file; FileNotFoundError / ValueError name the file."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"champion file not found: {path}")
    try:
        tree = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not JSON ({e})") from None
    return from_json(tree, str(path))


def load_any(path: str | Path, run: int | None = None, controller: int | None = None) -> Champion:
    """A champion from a champion file or a run folder (the best of ``run``/``controller``).

    For a file, ``run``/``controller`` must agree with it if given (the settings of
    :class:`mjxgp.export.Pick`). Like
    :func:`mjxgp.analysis.runs.load_run` for a run folder, a warning (stderr) says when the
    physics it evolved on differs from today's or was not recorded."""
    path = Path(path)
    if path.is_dir():
        return from_run(path, run, controller)
    if not path.exists():
        raise FileNotFoundError(f"no such run folder or champion file: {path}")
    ch = load(path)
    note, _ = physics_note(ch, str(path))
    if note:
        runfolder.warn(f"{note}; replays may not repeat the stored fitness")
    if controller is not None and controller != ch.controller:
        raise ValueError(f"controller={controller}: {path} holds controller {ch.controller}")
    if run is not None and run != ch.provenance.get("run"):
        raise ValueError(f"run={run}: {path} holds run {ch.provenance.get('run')}")
    return ch
