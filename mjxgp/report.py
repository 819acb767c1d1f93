"""``python -m mjxgp.report <run folder> [key=value ...]``: the paper's figures and tables for
one run, as report.md + PNGs, and videos (MP4 + GIF, ``video/``) of the best of each
controller (``video_each_run=true``: of each run and controller) on each stage and on the full
slope, where an OpenGL backend renders (mjxgp.analysis.video).

Writes ``<run folder>/report/`` (or ``out=``), with ``claims.json``: the paper's claims the run
tests, judged in MJX and in MuJoCo C at the accurate settings (mjxgp.analysis.claims). Every
replay stacks all its individuals into one batched MJX call per scenario. ``replay_s`` shortens
every replayed stage (tests, quick looks); stored fitnesses are only comparable with replays of
the run's own duration. On the device kind the run was trained on, the best individuals are
replayed where training evaluated them (its batch of runs x controllers x population worlds), so
their fitnesses repeat exactly; elsewhere (a GPU run on a CPU) in a small batch, which is what a
CPU can afford (``training_layout`` sets it either way).
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mjxgp import cli, fsio
from mjxgp.analysis import checks, claims, figures, plausibility, replay
from mjxgp.analysis import video as vid
from mjxgp.analysis.replay import Replay, RunReplay
from mjxgp.analysis.runs import Run, Solution, best_table, load_run, seed_solutions
from mjxgp.cli import ConfigError
from mjxgp.config import TrainConfig, experiments, load_experiment
from mjxgp.runfolder import device_kind, load_config, one_line
from mjxgp.sim import SCENARIOS, Scenario
from mjxgp.sim.reference import accurate_for
from mjxgp.sim.terrain import LOW_SLOPE_SCALE, SLOPE_HEIGHT, height_np

Say = Callable[[str], None]


def stage_frames(active: np.ndarray) -> int:
    """How many of a stage's control periods a video shows: those of the stage itself, up to
    and including the period of its fall or early stop. active bool[T] (Replay.active).

    The simulation goes on after a fall, but only the soles touch the ground, so the fallen
    body sinks through the floor, and the tracking camera with it: nothing worth showing.
    """
    ended = np.flatnonzero(~np.asarray(active, bool))
    return int(ended[0]) + 1 if ended.size else len(active)


def _clip(
    title: str,
    note: str,
    path: Path,
    terrain: str,
    qpos: np.ndarray,
    active: np.ndarray,
    fell: bool,
    fps: float,
) -> tuple[str, vid.VideoJob]:
    """One stage's (caption, job): qpos f[T, nq] up to the stage's end (:func:`stage_frames`),
    written to ``path`` .mp4 / .gif; the caption is "title (note)", the note saying where the
    video ends if the stage ended early."""
    n = stage_frames(active)
    q = qpos[:n]
    x = vid.ground_grid(q)
    job = vid.VideoJob(
        q, x, height_np(x, terrain), fps, path.with_suffix(".mp4"), path.with_suffix(".gif")
    )
    if n < len(active):
        how = "falls" if fell else "stops early"
        note += f"; {how} at {n / fps:.1f} s, where the video ends"
    return f"{title} ({note})", job


def video_jobs(
    sols: Sequence[Solution],
    normal: Replay,
    full: Replay,
    folder: Path,
    fps: float,
    accurate: Sequence[tuple[Solution, replay.Reference]] = (),
    chosen: Sequence[int] | None = None,
) -> list[tuple[str, vid.VideoJob]]:
    """(caption, job) of every video: each solution (those at the indices ``chosen``; None:
    all) on each stage in MJX, then on the full slope, then each (solution, its MuJoCo C
    replay at the accurate settings) of ``accurate`` on each stage; each up to the stage's
    end (:func:`stage_frames`).
    Files go to ``folder`` as <run>_<controller>_<stage>[_c_accurate].mp4 / .gif."""
    out = []
    terrains = normal.scenario.terrains
    for i, s in enumerate(sols):
        if chosen is not None and i not in chosen:
            continue
        stem = s.label.replace(" ", "_")
        stages = [(normal, k, f"s{k}_{t}", t) for k, t in enumerate(terrains)]
        stages.append((full, 0, "full_slope", "full slope"))
        for rp, k, name, where in stages:
            terrain = rp.scenario.terrains[k]
            out.append(
                _clip(
                    f"{s.label} on {where}",
                    terrain,
                    folder / f"{stem}_{name}",
                    terrain,
                    rp.qpos[i, k],
                    rp.active[i, k],
                    bool(rp.fell[i, k]),
                    fps,
                )
            )
    for s, ref in accurate:
        stem = s.label.replace(" ", "_")
        for k, terrain in enumerate(terrains):
            out.append(
                _clip(
                    f"{s.label} on {terrain}, MuJoCo C at the accurate settings",
                    f"stage {k}",
                    folder / f"{stem}_s{k}_{terrain}_c_accurate",
                    terrain,
                    ref.qpos[k],
                    ref.active[k],
                    bool(ref.fell[k]),
                    fps,
                )
            )
    return out


def fittest_in_reference(
    scenario: Scenario, every_best: Sequence[tuple[Solution, replay.Reference]]
) -> list[tuple[Solution, replay.Reference]]:
    """Per controller, the best whose MuJoCo C replay at the accurate settings completes its
    stages as a real robot could and scores highest (eq. 8 there; failing that, the highest
    score): the gait a claim judged in MuJoCo C leans on, which the training's fittest, the one
    the videos show first, need not be (at flat_legs_issue11's generation 92 both of those
    fell in MuJoCo C within 8 s)."""
    if not every_best:
        return []
    got = claims.outcomes_of_references(scenario, [ref for _, ref in every_best])
    fit, complete = got.fitness, got.complete
    chosen = []
    for c in sorted({s.controller for s, _ in every_best}):
        mine = [i for i, (s, _) in enumerate(every_best) if s.controller == c]
        chosen.append(every_best[max(mine, key=lambda i: (bool(complete[i]), fit[i]))])
    return chosen


def mjx_videos_of(best: Sequence[int], each_run: bool, mjx: bool) -> Sequence[int] | None:
    """:func:`video_jobs`'s ``chosen``: the solutions whose MJX replays get videos (None: all,
    ``video_each_run``; none without ``video_mjx``), ``best`` each controller's best."""
    if not mjx:
        return []
    return None if each_run else best


def video_section(
    jobs: Sequence[tuple[str, vid.VideoJob]], out: Path, say: Say | None = None, mjx: bool = True
) -> list[str]:
    """Render the videos (a progress line each to ``say``); the markdown that embeds their
    GIFs (or says why there are none). ``mjx``: whether the MJX replays' videos are among them."""
    if not jobs:
        return ["No videos: nothing to replay."]
    try:
        backend = vid.render_videos([j for _, j in jobs], progress=say)
    except vid.NoBackend as e:
        return [f"Video: skipped ({e})."]
    except (RuntimeError, OSError, ValueError) as e:  # the replays' report is not lost to it
        return [f"Video: failed ({one_line(e)}); the rest of the report stands."]
    which = (
        "MJX, and the best in MuJoCo C at the accurate settings"
        if mjx
        else "the best in MuJoCo C at the accurate settings only: video_mjx=false"
    )
    md = [
        f"Rendered from the replays' joint positions ({which}) with MUJOCO_GL={backend}; the "
        "camera tracks the torso, the terrain is drawn as a heightfield (contact unchanged).",
        "",
    ]
    for caption, j in jobs:
        gif, mp4 = (p.relative_to(out).as_posix() for p in (j.gif, j.mp4))
        md += [f"{caption}: [MP4]({mp4})", "", f"![{caption}]({gif})", ""]
    return md


def header_section(run: Run, folder: Path, scenario: Scenario) -> list[str]:
    """Title, what was run and how it is replayed, and the best individuals' programs."""
    cfg = run.cfg
    sc = cfg.scenario
    return [
        f"# Report: {cfg.exp} ({folder.name})",
        "",
        f"Run folder `{folder}`, generation {run.generation} of {cfg.generations}; "
        f"{cfg.runs} run(s) x controllers {list(cfg.controllers)}, population {cfg.population}.",
        f"Scenario: terrains {list(sc.terrains)}, {sc.duration_s:g} s per stage, max_forward_m "
        f"{sc.max_forward_m}, c_fall {sc.c_fall}.",
        f"Replays: {scenario.duration_s:g} s per stage"
        + (" (shortened by replay_s)" if scenario != sc else "")
        + "; forward = +x, lateral = +y (left), metres (the paper's Delta_z and Delta_x).",
        "",
        *([f"**Physics warning**: {run.physics_note}.", ""] if run.physics_note else []),
        "## Best individuals",
        "",
        best_table(run.solutions),
    ]


def mjx_replay_section(run: Run, rr: RunReplay) -> list[str]:
    """How closely the replay repeats the stored fitnesses, and every displacement."""
    rp, n = rr.replay, rr.n_best
    md = ["## Replay in MJX", ""]
    if rp.scenario == run.cfg.scenario:
        stored = np.array([s.fitness for s in rr.solutions[:n]])
        err = float(np.max(np.abs(rp.fitness[:n] - stored)))
        how = (
            "in the training's batch layout"
            if rr.layout_known
            else "in a small batch, not the training's layout (training_layout off, or the "
            "layout unknown)"
        )
        robust = run.cfg.sim.robust
        if robust.enabled:  # a replay is the unperturbed world, not the worlds it was scored in
            md.append(
                f"This run selected on `sim.robust`: a stored fitness is eq. 8 aggregated "
                f"({robust.aggregate}) over the k = {robust.k} perturbed worlds of its "
                "generation, and these replays are the unperturbed world, so the two differ "
                f"by design (largest |replayed - stored| {err:.2e}, replayed {how}). How the "
                "best walk in perturbed worlds: `python -m mjxgp.bench parts=[transfer]`."
            )
        else:
            trained_on = run.device or "an unrecorded device"
            md.append(
                f"Largest |replayed - stored fitness| over the best individuals, replayed {how}: "
                f"{err:.2e}. Trained on {trained_on}, replayed on {device_kind()}"
                + (
                    "."
                    if run.trained_here()
                    else " (a different device: its float round-off differs, and a walking robot "
                    "amplifies that, so expect differences of centimetres, mostly lateral)."
                )
            )
    else:
        md.append("Replay duration differs from the run's: stored fitnesses are not comparable.")
    return md + ["", checks.displacement_rows(rr.solutions, rp), ""]


def figures_section(run: Run, rr: RunReplay, out: Path) -> list[str]:
    """Figs. 3 / 7 (displacements), 4 (fitness per generation), 5 / 8 / 9 (CoM over feet)."""
    cfg, rp = run.cfg, rr.replay
    fig = figures.displacement_figure(
        cfg.exp, rp.scenario.terrains, rr.solutions, rp.forward, rp.lateral, rr.top, rp.fell
    )
    figures.save(fig, out / "displacement.png")
    md = [
        "## Figures",
        "",
        "Displacements of the seeds and of the best of each run (Fig. 3 / 7):",
        "",
        "![displacement](displacement.png)",
        "",
    ]
    if run.metrics:
        figures.save(
            figures.fitness_figure(run.metrics, f"{cfg.exp}: best fitness per generation"),
            out / "fitness.png",
        )
        md += ["Best fitness per generation (Fig. 4):", "", "![fitness](fitness.png)", ""]
    else:
        md += ["No metrics.jsonl: no fitness-per-generation figure.", ""]
    for c in cfg.controllers:
        i = rr.best(c)
        if i is None:
            continue
        name = f"trajectory_c{c}.png"
        label = rr.solutions[i].label
        figures.save(figures.replay_trajectory_figure(rp, i, f"{label} (MJX)"), out / name)
        md += [
            f"CoM (red) over the footprints at touch-down (blue) of the best controller {c}, "
            f"{label} (Fig. 5 / 8 / 9):",
            "",
            f"![trajectory c{c}]({name})",
            "",
        ]
    return md


def table2_section(
    run: Run, rr: RunReplay, out: Path, replay_s: float | None, say: Say
) -> tuple[list[str], Replay]:
    """Table 2 (disabled feedback, full slope) and Fig. 10; also returns the full-slope replay."""
    cfg, sols = run.cfg, run.solutions
    full_sc = replay.with_duration(SCENARIOS["full_sine"], replay_s)
    say(f"replaying {len(sols)} best individuals on the full slope ({full_sc.duration_s:g} s)")
    full = replay.replay_solutions(sols, full_sc, cfg.sim, cfg.gp)
    normal = replay.take(rr.replay, range(rr.n_best))
    md = [
        "## Table 2",
        "",
        f"Per stage forward / lateral displacement (m) or fall. Disabled feedback: controller-2 "
        f"solutions replayed with every sensor input set to 0; yes = every stage complete, where "
        f"{checks.COMPLETE_RULE}. Full slope: scenario full_sine ({full_sc.duration_s:g} s); "
        f"yes = {checks.FULL_PATH_RULE}.",
        "",
        checks.table2(sols, normal.scenario, normal, rr.no_feedback, full),
        "",
    ]
    f2 = rr.best(2 if 2 in cfg.controllers else cfg.controllers[0])
    fig = figures.replay_trajectory_figure(full, f2, f"{sols[f2].label} on the full slope (MJX)")
    figures.save(fig, out / "full_slope.png")
    md += [
        f"Full-slope trajectory of {sols[f2].label} (Fig. 10):",
        "",
        "![full slope](full_slope.png)",
        "",
    ]
    return md, full


def slope_tests_section(
    run: Run, replay_s: float | None, say: Say
) -> tuple[list[str], dict[str, Replay]]:
    """Section 4.2's generalisation tests of slope specialists: converse and lower slopes; also
    returns their replays ("converse", "lower": those the run's scenario has)."""
    cfg, sols = run.cfg, run.solutions
    md = ["## Converse and lower slopes", ""]
    replays: dict[str, Replay] = {}
    tests = (
        (
            "converse",
            "converse slope",
            checks.converse_scenario(cfg.scenario),
            "the paper's solutions all fell",
            "not a single-slope run",
        ),
        (
            "lower",
            "lower slopes",
            checks.lower_scenario(cfg.scenario),
            f"{LOW_SLOPE_SCALE:g} x the height, {LOW_SLOPE_SCALE * SLOPE_HEIGHT * 100:.2f} cm; "
            "the paper's solutions all walked them",
            "no slope in the run's scenario",
        ),
    )
    for key, name, sc, paper, why_not in tests:
        if sc is None:
            md += [f"{name.capitalize()}: not applicable ({why_not}).", ""]
            continue
        sc = replay.with_duration(sc, replay_s)
        say(f"replaying {len(sols)} best individuals on the {name} {list(sc.terrains)}")
        rp = replays[key] = replay.replay_solutions(sols, sc, cfg.sim, cfg.gp)
        md += [
            f"{name.capitalize()}: evolved on {list(cfg.scenario.terrains)}, replayed on "
            f"{list(sc.terrains)} ({paper}):",
            "",
            checks.displacement_rows(sols, rp),
            "",
        ]
    return md, replays


def seed_comparison_section(run: Run, rr: RunReplay) -> list[str]:
    """Flat ground only: the best solution against the best seed (the paper's 360% / 43%)."""
    if run.cfg.scenario.terrains != ("flat",):
        return []
    rp, top = rr.replay, rr.top
    bs = max(range(rr.n_best, len(rr.solutions)), key=lambda i: rp.fitness[i])
    fwd, lat = checks.improvement_over_seed(
        rp.forward[top, 0], rp.lateral[top, 0], rp.forward[bs, 0], rp.lateral[bs, 0]
    )
    fell = {i: ", then fell" if rp.fell[i, 0] else "" for i in (top, bs)}
    return [
        "## Best solution vs best seed (flat ground)",
        "",
        "In the MJX replay above.",
        f"Best solution {rr.solutions[top].label}: forward {rp.forward[top, 0]:+.3f} m, lateral "
        f"{rp.lateral[top, 0]:+.3f} m{fell[top]}. Best seed {rr.solutions[bs].label}: forward "
        f"{rp.forward[bs, 0]:+.3f} m, lateral {rp.lateral[bs, 0]:+.3f} m{fell[bs]}.",
        f"Improvement: forward {fwd:+.0f}%, lateral drift {lat:+.0f}% (paper: 360% and 43%)."
        + (
            f" The best seed drifts under {checks.SMALL_DRIFT_M * 100:.0f} cm, so the lateral "
            "percentage says little: compare the drifts in metres."
            if abs(rp.lateral[bs, 0]) < checks.SMALL_DRIFT_M
            else ""
        ),
        "",
    ]


def mjx_plausibility_rows(rr: RunReplay) -> list[str]:
    """Plausibility rows of every run's best of each controller in the MJX replay (the bests
    the claims count, not only each controller's best)."""
    rows = []
    for i in range(rr.n_best):
        rows += plausibility.solution_rows(
            rr.solutions[i].label, rr.replay.scenario.terrains, "MJX", rr.replay.plausibility, i
        )
    return rows


def accurate_for_every_best(
    run: Run, rr: RunReplay, accurate: Sequence[tuple[Solution, replay.Reference]], say: Say
) -> tuple[list[str], list[tuple[Solution, replay.Reference]]]:
    """Every run's best not yet in ``accurate`` replayed in MuJoCo C at the accurate settings,
    on the report's stages: the replays the claims' "own" test reads (it reuses them), so
    each counted best also gets its plausibility rows there. Returns (those rows, ``accurate``
    extended by the new replays)."""
    done = {s.label for s, _ in accurate}
    acc = accurate_for(run.cfg.sim)
    terrains = rr.replay.scenario.terrains
    rows: list[str] = []
    every = list(accurate)
    for s in rr.solutions[: rr.n_best]:
        if s.label in done:
            continue
        say(f"replaying {s.label} in MuJoCo C (accurate)")
        ref = replay.replay_reference(s.programs, rr.replay.scenario, acc, run.cfg.gp)
        rows += plausibility.solution_rows(
            s.label, terrains, "MuJoCo C accurate", ref.plausibility, None
        )
        every.append((s, ref))
    return rows, every


def reference_section(
    run: Run, rr: RunReplay, out: Path, say: Say
) -> tuple[list[str], list[str], list[tuple[Solution, replay.Reference]]]:
    """The best of each controller in MuJoCo C, at the run's settings and at the accurate ones
    (:func:`mjxgp.sim.reference.accurate_for`), against MJX; returns (markdown, the plausibility
    table's rows of both MuJoCo C replays, each best with its accurate replay)."""
    cfg, rp = run.cfg, rr.replay
    terrains = rp.scenario.terrains
    acc = accurate_for(cfg.sim)
    plaus: list[str] = []
    accurate: list[tuple[Solution, replay.Reference]] = []
    rows = [
        "| solution | stage | MJX fwd / lat (m) | C fwd / lat (m) | C accurate fwd / lat (m) "
        "| MJX - C fwd / lat | MJX - C accurate fwd / lat | same fall (C, C accurate) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for c in cfg.controllers:
        i = rr.best(c)
        if i is None:
            continue
        label, programs = rr.solutions[i].label, rr.solutions[i].programs
        say(f"replaying {label} in MuJoCo C (run's settings, then accurate)")
        ref = replay.replay_reference(programs, rp.scenario, cfg.sim, cfg.gp)
        exact = replay.replay_reference(programs, rp.scenario, acc, cfg.gp)
        accurate.append((rr.solutions[i], exact))
        plaus += plausibility.solution_rows(label, terrains, "MuJoCo C", ref.plausibility, None)
        plaus += plausibility.solution_rows(
            label, terrains, "MuJoCo C accurate", exact.plausibility, None
        )
        ag, ag_exact = replay.agreement(rp, i, ref), replay.agreement(rp, i, exact)
        for k, t in enumerate(terrains):
            cells = [
                checks.cell(rp.forward[i, k], rp.lateral[i, k], rp.fell[i, k]),
                checks.cell(ref.forward[k], ref.lateral[k], ref.fell[k]),
                checks.cell(exact.forward[k], exact.lateral[k], exact.fell[k]),
                f"{ag['d_forward'][k]:+.3f} / {ag['d_lateral'][k]:+.3f}",
                f"{ag_exact['d_forward'][k]:+.3f} / {ag_exact['d_lateral'][k]:+.3f}",
                f"{checks.yes_no(bool(ag['same_fall'][k]))}, "
                f"{checks.yes_no(bool(ag_exact['same_fall'][k]))}",
            ]
            rows.append(f"| {label} | {t} | " + " | ".join(cells) + " |")
        if i == rr.top:
            no_yaw = [None] * len(terrains)
            fig = figures.trajectory_figure(
                f"{label} (MuJoCo C)", terrains, ref.com, ref.feet, no_yaw, ref.touch, ref.active
            )
            figures.save(fig, out / "trajectory_reference.png")
    md = [
        "## MJX vs MuJoCo C",
        "",
        f"MuJoCo C at the run's physics settings, and accurate: a {acc.timestep * 1e3:g} ms step "
        f"with {acc.iterations} solver and {acc.ls_iterations} line-search iterations, the "
        "settings every fast setting is checked against. A result holds only if it holds there.",
        "",
        *rows,
        "",
        "Best solution in MuJoCo C (feet drawn unrotated: StageResult has no foot yaw):",
        "",
        "![reference](trajectory_reference.png)",
        "",
    ]
    return md, plaus, accurate


def plausibility_section(rows: Sequence[str]) -> list[str]:
    """Could a DARwIn-OP walk the best solutions? One row per (solution, stage, engine),
    grouped by solution."""
    return [
        "## Plausibility",
        "",
        "Could a DARwIn-OP walk the best solutions? Over each stage until a fall: the minimum "
        "lateral separation of the foot origins in the torso frame (0.074 m standing straight; "
        "negative = crossed feet), the share of physics steps with the legs touching each other "
        "and their peak contact force, the share of leg-servo steps at the 2.5 N m torque limit "
        "and of leg-joint steps at the MX-28's 12.26 rad/s no-load speed, the peak joint "
        "speed, and the stance slip: how far the soles' middles move over their stances (while a "
        f"sole bears at least {plausibility.STANCE_LOAD_N:g} N, a quarter of the weight), near 0 "
        "for a gait that steps and large for one that shuffles its loaded feet along the ground, "
        "the step height: the mean peak of the soles above their lowest over the swings, and "
        "the lowest point above the ground of any body part but the feet (only the soles "
        "collide with the ground in the model, so negative = a knee, a hand or the torso in "
        "the ground). The last column names what no real robot could do: legs crossed or "
        "touching, a body part in the ground. Every run's best of each controller (those the "
        "claims count) in MJX and in MuJoCo C at the accurate settings; each controller's best "
        "also in MuJoCo C at the run's settings.",
        "",
        *plausibility.table_head(["solution", "stage", "engine"]),
        *sorted(rows, key=lambda r: r.split("|")[1]),  # stable: by solution, engines in order
        "",
    ]


def _accurate_outcomes(
    run: Run,
    sols: Sequence[Solution],
    scenario: Scenario,
    say: Say,
    known: Mapping[str, replay.Reference],
    feedback: bool = True,
) -> claims.Outcomes:
    """``sols`` replayed in MuJoCo C at the accurate settings on ``scenario``; ``known``: replays
    already made there (by label, sensors on), reused."""
    acc = accurate_for(run.cfg.sim)
    refs = []
    for s in sols:
        if feedback and s.label in known:
            refs.append(known[s.label])
            continue
        say(
            f"claims: {s.label} on {list(scenario.terrains)} in MuJoCo C, accurate"
            + ("" if feedback else ", sensors zeroed")
        )
        refs.append(
            replay.replay_reference(s.programs, scenario, acc, run.cfg.gp, feedback=feedback)
        )
    return claims.outcomes_of_references(scenario, refs)


def claims_tests(
    run: Run,
    rr: RunReplay,
    mjx: Mapping[str, Replay | None],
    replay_s: float | None,
    accurate: Sequence[tuple[Solution, replay.Reference]] | None,
    say: Say,
) -> tuple[dict[str, claims.Outcomes], dict[str, claims.Outcomes] | None]:
    """The replays the run's claims read (:func:`mjxgp.analysis.claims.needed_tests`), in MJX
    (from the report's replays) and, unless ``accurate`` is None (reference=false), in MuJoCo
    C at the accurate settings (``accurate``: the replays the report made there)."""
    cfg, n = run.cfg, rr.n_best
    best, seeds = rr.solutions[:n], rr.solutions[n:]
    scenario = rr.replay.scenario
    need = claims.needed_tests(cfg.scenario, cfg.controllers)
    in_mjx = {
        "own": claims.outcomes_of(rr.replay, range(n)),
        "seeds": claims.outcomes_of(rr.replay, range(n, len(rr.solutions))),
    }
    in_mjx.update({k: claims.outcomes_of(v) for k, v in mjx.items() if v is not None})
    if accurate is None:
        return in_mjx, None
    known = {s.label: ref for s, ref in accurate}
    scenarios = {
        "converse": checks.converse_scenario(cfg.scenario),
        "lower": checks.lower_scenario(cfg.scenario),
        "full_sine": SCENARIOS["full_sine"],
    }
    in_c: dict[str, claims.Outcomes] = {}
    for test in need:
        if test == "own":
            in_c[test] = _accurate_outcomes(run, best, scenario, say, known)
        elif test == "seeds":
            in_c[test] = _accurate_outcomes(run, seeds, scenario, say, known)
        elif test == "no_feedback":
            c2 = [i for i, s in enumerate(best) if s.controller == 2]
            sub = _accurate_outcomes(run, [best[i] for i in c2], scenario, say, {}, False)
            in_c[test] = replay.expand(sub, c2, n)  # laid out over the bests, as in MJX
        else:
            sc = replay.with_duration(scenarios[test], replay_s)
            in_c[test] = _accurate_outcomes(run, best, sc, say, {})
    return in_mjx, in_c


def _provisional(run: Run, replay_s: float | None) -> str | None:
    """Why the run's claims cannot count yet, or None: a finished full-size run."""
    cfg = run.cfg
    why = []
    if run.generation < cfg.generations:
        why.append(f"generation {run.generation} of {cfg.generations}")
    paper = TrainConfig.__dataclass_fields__["population"].default
    if cfg.population != paper:
        why.append(f"population {cfg.population}, the paper's {paper}")
    if cfg.exp in experiments():  # the experiment file's runs and controllers are the paper's
        exp = load_experiment(cfg.exp)
        if cfg.runs < exp.get("runs", cfg.runs):
            why.append(f"{cfg.runs} of the experiment's {exp['runs']} runs")
        missing = sorted(set(exp.get("controllers", ())) - set(cfg.controllers))
        if missing:
            why.append(f"controller {', '.join(map(str, missing))} not run")
    paper_generations = TrainConfig.__dataclass_fields__["generations"].default
    if cfg.generations < paper_generations:
        why.append(f"{cfg.generations} of the paper's {paper_generations} generations")
    full_sine = "full_sine" in claims.needed_tests(cfg.scenario, cfg.controllers)
    shortened = replay.with_duration(cfg.scenario, replay_s) != cfg.scenario or (
        full_sine
        and replay.with_duration(SCENARIOS["full_sine"], replay_s) != SCENARIOS["full_sine"]
    )
    if shortened:
        why.append(f"replays shortened to {replay_s:g} s")
    return "; ".join(why) or None


def _judged(c: claims.Claim) -> str:
    word = {True: "holds", False: "fails", None: "not testable"}[c.holds]
    return f"{word}: {c.ours}"


def _labelled(
    tests: Mapping[str, claims.Outcomes],
    labels: Sequence[str],
    seed_labels: Sequence[str],
    controllers: Sequence[int],
    need: Sequence[str],
) -> dict[str, tuple[list[str], claims.Outcomes]]:
    """The outcomes of the tests ``need`` with their labels (claims.evidence): the seeds under
    their own, the disabled-feedback test for the controller-2 bests only (its other rows are
    placeholders)."""
    out = {}
    for name, o in tests.items():
        if name not in need:
            continue
        if name == "seeds":
            out[name] = (list(seed_labels), o)
        elif name == "no_feedback":
            rows = [i for i, c in enumerate(controllers) if c == 2]
            out[name] = ([labels[i] for i in rows], o.take(rows))
        else:
            out[name] = (list(labels), o)
    return out


def _evidence_table(ev_mjx: Mapping[str, list], ev_c: Mapping[str, list] | None) -> list[str]:
    """Markdown: each individual in each test the claims read, in MJX and in MuJoCo C."""

    def stages(e: Mapping[str, Any]) -> str:
        cells = map(checks.cell, e["forward_m"], e["lateral_m"], e["fell"])
        marks = e["impossible"] or [False] * len(e["fell"])  # None: not measured
        cells = [c + ("*" if bad else "") for c, bad in zip(cells, marks, strict=True)]
        return "; ".join(cells) + (" (v_nan)" if e["invalid"] else "")

    rows = [
        "| test | solution | terrains | MJX (fwd / lat m) | complete | MuJoCo C accurate "
        "| complete |",
        "|---|---|---|---|---|---|---|",
    ]
    for test, entries in ev_mjx.items():
        in_c = (ev_c or {}).get(test)
        for j, e in enumerate(entries):
            c = in_c[j] if in_c else None
            c_cells = ("not run", "-") if c is None else (stages(c), checks.yes_no(c["complete"]))
            rows.append(
                f"| {test} | {e['label']} | {', '.join(e['terrains'])} | {stages(e)} | "
                f"{checks.yes_no(e['complete'])} | {c_cells[0]} | {c_cells[1]} |"
            )
    return rows


def _write_claims(
    path: Path,
    run: Run,
    replay_s: float | None,
    provisional: str | None,
    record: list[dict[str, Any]],
    evidence: dict[str, Any],
) -> None:
    """claims.json: the run, why its claims are provisional (or None), the claims, their rows."""
    cfg = run.cfg
    body = {
        "exp": cfg.exp,
        "generation": run.generation,
        "generations": cfg.generations,
        "population": cfg.population,
        "replay_s": replay_s,
        "provisional": provisional,
        "claims": record,
        "evidence": evidence,
    }
    fsio.atomic_write_text(path, json.dumps(body, indent=1) + "\n")


def claims_section(
    run: Run,
    rr: RunReplay,
    mjx: Mapping[str, Replay | None],
    replay_s: float | None,
    accurate: Sequence[tuple[Solution, replay.Reference]] | None,
    out: Path,
    say: Say,
) -> list[str]:
    """The paper's claims this run tests, judged in MJX and in MuJoCo C at the accurate
    settings (:mod:`mjxgp.analysis.claims`); also writes them to ``claims.json``."""
    cfg, n = run.cfg, rr.n_best
    labels = [s.label for s in rr.solutions[:n]]
    seed_labels = [s.label for s in rr.solutions[n:]]
    ctl = [s.controller for s in rr.solutions[:n]]
    in_mjx, in_c = claims_tests(run, rr, mjx, replay_s, accurate, say)
    need = claims.needed_tests(cfg.scenario, cfg.controllers)
    ev_mjx, ev_c = (
        None if t is None else claims.evidence(_labelled(t, labels, seed_labels, ctl, need))
        for t in (in_mjx, in_c)
    )
    args = dict(seed_labels=seed_labels, metrics=run.metrics, generations=cfg.generations)
    by_mjx = claims.claims_of(labels, ctl, in_mjx, **args)
    by_c = claims.claims_of(labels, ctl, in_c, **args) if in_c is not None else [None] * len(by_mjx)
    why = _provisional(run, replay_s)
    rows = [
        "| # | the paper's claim | paper | MJX | MuJoCo C accurate | verdict |",
        "|---|---|---|---|---|---|",
    ]
    record = []
    for m, c in zip(by_mjx, by_c, strict=True):
        v = claims.verdict(m.holds, None if c is None else c.holds, why, c_run=c is not None)
        c_text = "not run (reference=false)" if c is None else _judged(c)
        rows.append(f"| {m.number} | {m.claim} | {m.paper} | {_judged(m)} | {c_text} | {v} |")
        record.append(
            {
                "number": m.number,
                "claim": m.claim,
                "paper": m.paper,
                "rule": m.rule,
                "verdict": v,
                "mjx": {"ours": m.ours, "holds": m.holds},
                "mujoco_c_accurate": None if c is None else {"ours": c.ours, "holds": c.holds},
            }
        )
    evidence = {"mjx": ev_mjx, "mujoco_c_accurate": ev_c}
    _write_claims(out / "claims.json", run, replay_s, why, record, evidence)
    if not record:
        return ["## The paper's claims", "", "This run's scenario tests none of them.", ""]
    rules = [f"- {m.number}: holds when {m.rule}." for m in by_mjx]
    return [
        "## The paper's claims",
        "",
        "The claims of the README's table that this run tests, each run's best of each "
        "controller one row of the paper's counts. A claim is reproduced only if it holds in "
        "MuJoCo C at the accurate settings, in a finished full-size run. A stage walked with "
        "the legs crossed or touching, or a body part in the ground (the plausibility section's "
        "last column), completes nothing. Also in `claims.json`.",
        "",
        *rows,
        "",
        *rules,
        "",
        "What each individual did in each test the claims read (forward / lateral per stage, or "
        "fall, and * where no real robot could walk it; complete: the rules above):",
        "",
        *_evidence_table(ev_mjx, ev_c),
        "",
    ]


def build_report(
    folder: str | Path,
    checkpoint: int | None = None,
    replay_s: float | None = None,
    out: str | Path | None = None,
    reference: bool = True,
    video: bool = True,
    video_each_run: bool = False,
    video_mjx: bool = True,
    training_layout: bool | None = None,
    run: Run | None = None,
) -> Path:
    """Replay the run's best individuals and write report.md and its figures; returns its path.

    Each section is one function above; MJX replays stack every individual into one call.
    ``run``: the folder at ``checkpoint`` if already loaded (by the command, to fail early)."""
    t0 = time.perf_counter()

    def say(msg: str) -> None:  # progress: replays of long stages take minutes on a CPU
        print(f"[report {time.perf_counter() - t0:4.0f} s] {msg}", flush=True)

    folder = Path(folder)
    run = run if run is not None else load_run(folder, checkpoint)
    cfg = run.cfg
    out = Path(out) if out is not None else folder / "report"
    out.mkdir(parents=True, exist_ok=True)
    scenario = replay.with_duration(cfg.scenario, replay_s)
    seeds = seed_solutions(cfg)
    n = len(run.solutions) + len(seeds) + sum(s.controller == 2 for s in run.solutions)
    say(
        f"generation {run.generation}: replaying {n} individuals on "
        f"{list(scenario.terrains)} ({scenario.duration_s:g} s) in MJX"
    )
    layout = run.trained_here() if training_layout is None else training_layout
    rr = replay.replay_run(run.solutions, seeds, scenario, cfg, training_layout=layout)
    md = header_section(run, folder, scenario)
    md += mjx_replay_section(run, rr)
    md += figures_section(run, rr, out)
    table2, full = table2_section(run, rr, out, replay_s, say)
    md += table2
    slope_md, slope_replays = slope_tests_section(run, replay_s, say)
    md += slope_md
    md += seed_comparison_section(run, rr)
    plaus = mjx_plausibility_rows(rr)
    accurate: list[tuple[Solution, replay.Reference]] = []  # each controller's best
    every_best = accurate  # and every run's, for the claims
    if reference:
        ref_md, ref_rows, accurate = reference_section(run, rr, out, say)
        md += ref_md
        more_rows, every_best = accurate_for_every_best(run, rr, accurate, say)
        plaus += ref_rows + more_rows
    else:
        md += ["## MJX vs MuJoCo C", "", "Skipped (reference=false).", ""]
    md += plausibility_section(plaus)
    mjx_tests = {"no_feedback": rr.no_feedback, "full_sine": full, **slope_replays}
    md += claims_section(run, rr, mjx_tests, replay_s, every_best if reference else None, out, say)
    md += ["## Video", ""]
    if video:
        best = [i for i in map(rr.best, cfg.controllers) if i is not None]
        shown = {s.label for s, _ in accurate}
        also = [x for x in fittest_in_reference(scenario, every_best) if x[0].label not in shown]
        clips = video_jobs(
            run.solutions,
            rr.replay,
            full,
            out / "video",
            1.0 / cfg.sim.cpg.control_dt,
            [*accurate, *also],
            chosen=mjx_videos_of(best, video_each_run, video_mjx),
        )
        say(f"rendering {len(clips)} videos")
        md += video_section(clips, out, say, mjx=video_mjx)
    else:
        md.append("Skipped (video=false).")
    md += ["", f"Report built in {time.perf_counter() - t0:.0f} s."]
    path = out / "report.md"
    fsio.atomic_write_text(path, "\n".join(md) + "\n")
    return path


@dataclasses.dataclass(frozen=True)
class ReportOptions:
    """``key=value`` settings of the report command: :func:`build_report`'s keyword arguments."""

    checkpoint: int | None = dataclasses.field(
        default=None, metadata={"help": "generation of the checkpoint to report; none: the newest"}
    )
    replay_s: float | None = dataclasses.field(
        default=None,
        metadata={"help": "shorten every replayed stage to this (s); none: the run's duration"},
    )
    out: str | None = dataclasses.field(
        default=None, metadata={"help": "output folder; none: <run folder>/report"}
    )
    reference: bool = dataclasses.field(
        default=True,
        metadata={"help": "also replay the best in MuJoCo C, at the run's and accurate settings"},
    )
    video: bool = dataclasses.field(
        default=True, metadata={"help": "render the videos (MP4 + GIF; needs an OpenGL backend)"}
    )
    # A 30 s video is ~1.3 MB of MP4 and ~1.5 MB of GIF, and a results folder is committed:
    # an up-and-down report with every run's best would hold ~20 of them.
    video_each_run: bool = dataclasses.field(
        default=False,
        metadata={
            "help": "videos of every run's best; false: of each controller's best only (the "
            "ones MuJoCo C replays at the accurate settings)"
        },
    )

    # The MJX replays' videos (each stage and the 80-s full slope) took most of an up-and-down
    # report's 36 min of rendering on the 2-core CPU, and experiments/results commits only the
    # MuJoCo C accurate GIFs.
    video_mjx: bool = dataclasses.field(
        default=True,
        metadata={
            "help": "also the videos of the MJX replays; false: only those of MuJoCo C at the "
            "accurate settings (the ones experiments/results commits)"
        },
    )
    training_layout: bool | None = dataclasses.field(
        default=None,
        metadata={
            "help": "replay in the training's batch of runs x controllers x population worlds "
            "(repeats the stored fitnesses exactly on the run's device kind); false: in a "
            "32-world batch (what a CPU can afford for a full-size run); none: true only on "
            "the device kind the run was trained on"
        },
    )

    def __post_init__(self) -> None:  # messages start with the field: mjxgp.cli names the key
        if self.checkpoint is not None and self.checkpoint < 0:
            raise ValueError(f"checkpoint: must be a generation >= 0, got {self.checkpoint}")
        r = self.replay_s
        if r is not None and not (r > 0 and math.isfinite(r)):
            raise ValueError(f"replay_s: must be a positive number of seconds, got {r}")


COMMAND = cli.Command(
    prog="mjxgp.report", doc=__doc__, options=ReportOptions, positional="run folder"
)


@cli.command(COMMAND)
def main(folder: str, opts: ReportOptions) -> int:
    """Command-line entry point, ``main(argv)``; returns the exit status (2: bad arguments or
    run folder, with a one-line message on stderr naming the key or the file)."""
    if opts.out is not None:
        out = Path(opts.out)
        if out.exists() and not out.is_dir():
            raise ConfigError(f"out: {out} is a file, not a folder")
        why = fsio.unwritable(out)
        if why:
            raise ConfigError(f"out: cannot write {out}: {why}")
    with cli.usage_errors(FileNotFoundError, ValueError):  # a bad checkpoint= (ConfigError too)
        load_config(folder)  # a missing, foreign or damaged folder fails here, in one line
        run = load_run(folder, opts.checkpoint)
    path = build_report(folder, run=run, **dataclasses.asdict(opts))
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
