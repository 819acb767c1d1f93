"""``python -m mjxgp.report <run folder> [checkpoint=<g>] [replay_s=<s>] [out=<dir>]
[reference=true|false] [video=true|false]``: the paper's figures and tables for one run, as
report.md + PNGs, and videos (MP4 + GIF, ``video/``) of the best of each run and controller
on each stage and on the full slope, where an OpenGL backend renders (mjxgp.analysis.video).

Writes ``<run folder>/report/`` (or ``out=``). Every replay stacks all its individuals into one
batched MJX call per scenario. ``replay_s`` shortens every replayed stage (tests, quick looks);
stored fitnesses are only comparable with replays of the run's own duration.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjxgp import fsio
from mjxgp.analysis import checks, figures, plausibility, replay
from mjxgp.analysis import video as vid
from mjxgp.analysis.replay import Replay
from mjxgp.analysis.runs import Run, Solution, best_table, load_run, seed_solutions
from mjxgp.config import ConfigError, coerce
from mjxgp.runfolder import load_config
from mjxgp.sim import SCENARIOS
from mjxgp.sim.terrain import LOW_SLOPE_SCALE, SLOPE_HEIGHT, height_np


def best_of(solutions: Sequence[Solution], fitness: np.ndarray, controller: int) -> int | None:
    """Index of the fittest solution of ``controller`` (by ``fitness`` f[N]), None if none."""
    idx = [i for i, s in enumerate(solutions) if s.controller == controller]
    return max(idx, key=lambda i: fitness[i]) if idx else None


def _traj(rp: Replay, i: int, title: str) -> figures.Figure:
    s = rp.scenario.n_stages
    return figures.trajectory_figure(
        title,
        rp.scenario.terrains,
        [rp.com[i, k] for k in range(s)],
        [rp.feet[i, k] for k in range(s)],
        [rp.feet_yaw[i, k] for k in range(s)],
        [rp.touch[i, k] for k in range(s)],
        [rp.active[i, k] for k in range(s)],
    )


def video_jobs(
    sols: Sequence[Solution], normal: Replay, full: Replay, folder: Path, fps: float
) -> list[tuple[str, vid.VideoJob]]:
    """(caption, job) of every video: each solution on each stage, then on the full slope.
    Files go to ``folder`` as <run>_<controller>_<stage>.mp4 / .gif."""
    out = []
    for i, s in enumerate(sols):
        stages = [(normal, k, t) for k, t in enumerate(normal.scenario.terrains)]
        stages.append((full, 0, "full slope"))
        for rp, k, t in stages:
            terrain = rp.scenario.terrains[k]
            name = f"{s.label.replace(' ', '_')}_" + (
                "full_slope" if rp is full else f"s{k}_{terrain}"
            )
            q = rp.qpos[i, k]
            x = vid.ground_grid(q)
            job = vid.VideoJob(
                q, x, height_np(x, terrain), fps, folder / f"{name}.mp4", folder / f"{name}.gif"
            )
            out.append((f"{s.label} on {t} ({terrain})", job))
    return out


def video_section(jobs: Sequence[tuple[str, vid.VideoJob]], out: Path) -> list[str]:
    """Render the videos; the markdown that embeds their GIFs (or says why there are none)."""
    if not jobs:
        return ["No videos: nothing to replay."]
    try:
        backend = vid.render_videos([j for _, j in jobs])
    except vid.NoBackend as e:
        return [f"Video: skipped ({e})."]
    md = [
        f"Rendered from the MJX replays' joint positions with MUJOCO_GL={backend}; the camera "
        "tracks the torso, the terrain is drawn as a heightfield (contact unchanged).",
        "",
    ]
    for caption, j in jobs:
        gif, mp4 = (p.relative_to(out).as_posix() for p in (j.gif, j.mp4))
        md += [f"{caption}: [MP4]({mp4})", "", f"![{caption}]({gif})", ""]
    return md


def build_report(
    folder: str | Path,
    checkpoint: int | None = None,
    replay_s: float | None = None,
    out: str | Path | None = None,
    reference: bool = True,
    video: bool = True,
) -> Path:
    """Replay the run's best individuals and write report.md and its figures; returns its path."""
    t0 = time.perf_counter()

    def say(msg: str) -> None:  # progress: replays of long stages take minutes on a CPU
        print(f"[report {time.perf_counter() - t0:4.0f} s] {msg}", flush=True)

    run: Run = load_run(folder, checkpoint)
    cfg = run.cfg
    out = Path(out) if out is not None else Path(folder) / "report"
    out.mkdir(parents=True, exist_ok=True)
    scenario = replay.with_duration(cfg.scenario, replay_s)
    sols = list(run.solutions)
    seeds = list(seed_solutions(cfg))
    md: list[str] = [f"# Report: {cfg.exp} ({Path(folder).name})", ""]
    md += [
        f"Run folder `{folder}`, generation {run.generation} of {cfg.generations}; "
        f"{cfg.runs} run(s) x controllers {list(cfg.controllers)}, population {cfg.population}.",
        f"Scenario: terrains {list(cfg.scenario.terrains)}, {cfg.scenario.duration_s:g} s per "
        f"stage, max_forward_m {cfg.scenario.max_forward_m}, c_fall {cfg.scenario.c_fall}.",
        f"Replays: {scenario.duration_s:g} s per stage"
        + (" (shortened by replay_s)" if scenario != cfg.scenario else "")
        + "; forward = +x, lateral = +y (left), metres (the paper's Delta_z and Delta_x).",
        "",
        *([f"**Physics warning**: {run.physics_note}.", ""] if run.physics_note else []),
        "## Best individuals",
        "",
        best_table(tuple(sols)),
    ]

    # --- one batched call: the best of every (run, controller), the seeds, and the
    # controller-2 solutions again with their sensor inputs off (the disabled-feedback test)
    everyone = sols + seeds
    c2 = [i for i, s in enumerate(sols) if s.controller == 2]
    flags = [True] * len(everyone) + [False] * len(c2)
    # the training's batch layout, so the best individuals' replays repeat their stored values
    layout = replay.training_slots(sols, len(flags) - len(sols), cfg)
    say(
        f"generation {run.generation}: replaying {len(flags)} individuals on "
        f"{list(scenario.terrains)} ({scenario.duration_s:g} s) in MJX"
    )
    both = replay.replay_solutions(
        everyone + [sols[i] for i in c2], scenario, cfg.sim, cfg.gp, feedback=flags, layout=layout
    )
    normal = replay.take(both, range(len(everyone)))
    no_fb = None
    if c2:
        no_fb = replay.expand(replay.take(both, range(len(everyone), len(flags))), c2, len(sols))
    n = len(sols)
    top = max(range(n), key=lambda i: normal.fitness[i])
    stored = np.array([s.fitness for s in sols])
    md += ["## Replay in MJX", ""]
    if scenario == cfg.scenario:
        err = float(np.max(np.abs(normal.fitness[:n] - stored)))
        how = "in the training's batch layout" if layout else "(training layout unknown)"
        trained_on = (run.metrics[-1] if run.metrics else {}).get("device", "an unrecorded device")
        here = jax.local_devices()[0].device_kind
        md.append(
            f"Largest |replayed - stored fitness| over the best individuals, replayed {how}: "
            f"{err:.2e}. Trained on {trained_on}, replayed on {here}"
            + (
                "."
                if trained_on == here
                else " (a different device: its float round-off differs, and a walking robot "
                "amplifies that, so expect differences of centimetres, mostly lateral)."
            )
        )
    else:
        md.append("Replay duration differs from the run's: stored fitnesses are not comparable.")
    md += ["", checks.displacement_rows(everyone, normal), ""]

    fig = figures.displacement_figure(
        f"{cfg.exp}", scenario.terrains, everyone, normal.forward, normal.lateral, top, normal.fell
    )
    figures.save(fig, out / "displacement.png")
    md += [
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
        i = best_of(sols, normal.fitness, c)
        if i is None:
            continue
        name = f"trajectory_c{c}.png"
        figures.save(_traj(normal, i, f"{sols[i].label} (MJX)"), out / name)
        md += [
            f"CoM (red) over the footprints at touch-down (blue) of the best controller {c}, "
            f"{sols[i].label} (Fig. 5 / 8 / 9):",
            "",
            f"![trajectory c{c}]({name})",
            "",
        ]

    # --- Table 2: disabled feedback and full slope
    full_sc = replay.with_duration(SCENARIOS["full_sine"], replay_s)
    say(f"replaying {len(sols)} best individuals on the full slope ({full_sc.duration_s:g} s)")
    full = replay.replay_solutions(sols, full_sc, cfg.sim, cfg.gp)
    md += [
        "## Table 2",
        "",
        f"Per stage forward / lateral displacement (m) or fall. Disabled feedback: controller-2 "
        f"solutions replayed with every sensor input set to 0; yes = every stage complete, where "
        f"{checks.COMPLETE_RULE}. Full slope: scenario full_sine ({full_sc.duration_s:g} s); "
        f"yes = {checks.FULL_PATH_RULE}.",
        "",
        checks.table2(sols, scenario, normal, no_fb, full),
        "",
    ]
    f2 = best_of(sols, normal.fitness, 2 if 2 in cfg.controllers else cfg.controllers[0])
    fig = _traj(full, f2, f"{sols[f2].label} on the full slope (MJX)")
    figures.save(fig, out / "full_slope.png")
    md += [
        f"Full-slope trajectory of {sols[f2].label} (Fig. 10):",
        "",
        "![full slope](full_slope.png)",
        "",
    ]

    clips = video_jobs(sols, normal, full, out / "video", 1.0 / cfg.sim.cpg.control_dt)
    # --- slope specialists: converse slope, lower slopes (section 4.2)
    md += ["## Converse and lower slopes", ""]
    tests = (
        (
            "converse slope",
            checks.converse_scenario(cfg.scenario),
            "the paper's solutions all fell",
            "not a single-slope run",
        ),
        (
            "lower slopes",
            checks.lower_scenario(cfg.scenario),
            f"{LOW_SLOPE_SCALE:g} x the height, {LOW_SLOPE_SCALE * SLOPE_HEIGHT * 100:.2f} cm; "
            "the paper's solutions all walked them",
            "no slope in the run's scenario",
        ),
    )
    for name, sc, paper, why_not in tests:
        if sc is None:
            md += [f"{name.capitalize()}: not applicable ({why_not}).", ""]
            continue
        sc = replay.with_duration(sc, replay_s)
        say(f"replaying {len(sols)} best individuals on the {name} {list(sc.terrains)}")
        rp = replay.replay_solutions(sols, sc, cfg.sim, cfg.gp)
        md += [
            f"{name.capitalize()}: evolved on {list(cfg.scenario.terrains)}, replayed on "
            f"{list(sc.terrains)} ({paper}):",
            "",
            checks.displacement_rows(sols, rp),
            "",
        ]

    # --- flat ground: comparison with the best seed (the paper's 360% / 43%)
    if cfg.scenario.terrains == ("flat",):
        seed_idx = range(n, len(everyone))
        bs = max(seed_idx, key=lambda i: normal.fitness[i])
        fwd, lat = checks.improvement_over_seed(
            normal.forward[top, 0],
            normal.lateral[top, 0],
            normal.forward[bs, 0],
            normal.lateral[bs, 0],
        )
        md += [
            "## Best solution vs best seed (flat ground)",
            "",
            f"Best solution {sols[top].label}: forward {normal.forward[top, 0]:+.3f} m, lateral "
            f"{normal.lateral[top, 0]:+.3f} m. Best seed {everyone[bs].label}: forward "
            f"{normal.forward[bs, 0]:+.3f} m, lateral {normal.lateral[bs, 0]:+.3f} m.",
            f"Improvement: forward {fwd:+.0f}%, lateral drift {lat:+.0f}% (paper: 360% and 43%).",
            "",
        ]

    # --- MuJoCo C reference
    md += ["## MJX vs MuJoCo C", ""]
    plaus = plausibility.table_head(["solution", "stage", "engine"])
    for c in cfg.controllers:
        i = best_of(sols, normal.fitness, c)
        for k, t in enumerate(scenario.terrains if i is not None else ()):
            cells = plausibility.row(normal.plausibility, (i, k))
            plaus.append(f"| {sols[i].label} | {t} | MJX | " + " | ".join(cells) + " |")
    if reference:
        head = "solution | stage | MJX fwd / lat (m) | C fwd / lat (m) | d fwd | d lat | same fall"
        rows = [f"| {head} |", "|---|---|---|---|---|---|---|"]
        for c in cfg.controllers:
            i = best_of(sols, normal.fitness, c)
            if i is None:
                continue
            say(f"replaying {sols[i].label} in MuJoCo C")
            ref = replay.replay_reference(sols[i].programs, scenario, cfg.sim, cfg.gp)
            ag = replay.agreement(normal, i, ref)
            for k, t in enumerate(scenario.terrains):
                cells = plausibility.row(ref.plausibility, (k,))
                plaus.append(f"| {sols[i].label} | {t} | MuJoCo C | " + " | ".join(cells) + " |")
                mjx_cell = checks.cell(
                    normal.forward[i, k], normal.lateral[i, k], normal.fell[i, k]
                )
                rows.append(
                    f"| {sols[i].label} | {t} | {mjx_cell} | "
                    f"{checks.cell(ref.forward[k], ref.lateral[k], ref.fell[k])} | "
                    f"{ag['d_forward'][k]:+.4f} | {ag['d_lateral'][k]:+.4f} | "
                    f"{checks.yes_no(bool(ag['same_fall'][k]))} |"
                )
            if i == top:
                name = "trajectory_reference.png"
                fig = figures.trajectory_figure(
                    f"{sols[i].label} (MuJoCo C)",
                    scenario.terrains,
                    ref.com,
                    ref.feet,
                    [None] * scenario.n_stages,
                    ref.touch,
                    ref.active,
                )
                figures.save(fig, out / name)
        md += rows + [
            "",
            "Best solution in MuJoCo C (feet drawn unrotated: StageResult has no foot yaw):",
            "",
            "![reference](trajectory_reference.png)",
            "",
        ]
    else:
        md.append("Skipped (reference=false).")
    md += [
        "",
        "## Plausibility",
        "",
        "Could a DARwIn-OP walk the best solutions? Over each stage until a fall: the minimum "
        "lateral separation of the foot origins in the torso frame (0.074 m standing straight; "
        "negative = crossed feet), the share of physics steps with the legs touching each other "
        "and their peak contact force, the share of leg-servo steps at the 2.5 N m torque limit "
        "and of leg-joint steps at the MX-28's 12.26 rad/s no-load speed, and the peak joint "
        "speed.",
        "",
        *plaus,
        "",
        "## Video",
        "",
    ]
    if video:
        say(f"rendering {len(clips)} videos")
        md += video_section(clips, out)
    else:
        md.append("Skipped (video=false).")
    md += [
        "",
        f"Report built in {time.perf_counter() - t0:.0f} s.",
    ]
    path = out / "report.md"
    fsio.atomic_write_text(path, "\n".join(md) + "\n")
    return path


def parse_args(argv: Sequence[str]) -> tuple[str, dict[str, Any]]:
    """``<run folder> [key=value ...]`` -> (folder, build_report keyword arguments).

    Pure; raises ConfigError naming the key (or the argument) and what it accepts."""
    if not argv or "=" in argv[0]:
        raise ConfigError("expected the run folder first: python -m mjxgp.report <run folder> ...")
    raw: dict[str, str] = {}
    for a in argv[1:]:
        k, sep, v = a.partition("=")
        if not sep or k not in _OPTIONS:
            raise ConfigError(f"expected {', '.join(k + '=' for k in _OPTIONS)} got {a!r}")
        raw[k] = v
    opts: dict[str, Any] = {}
    for k, v in raw.items():
        tp = _OPTIONS[k]
        opts[k] = coerce(v, tp, k)
    if opts.get("checkpoint") is not None and opts["checkpoint"] < 0:
        raise ConfigError(f"checkpoint: must be a generation >= 0, got {opts['checkpoint']}")
    r = opts.get("replay_s")
    if r is not None and not (r > 0 and math.isfinite(r)):
        raise ConfigError(f"replay_s: must be a positive number of seconds, got {r}")
    out = opts.get("out")
    if out is not None:
        if Path(out).exists() and not Path(out).is_dir():
            raise ConfigError(f"out: {out} is a file, not a folder")
        why = fsio.unwritable(out)
        if why:
            raise ConfigError(f"out: cannot write {out}: {why}")
    return argv[0], opts


# build_report's options and their types (converted and checked like mjxgp.train's settings)
_OPTIONS: dict[str, Any] = {
    "checkpoint": int | None,
    "replay_s": float | None,
    "out": str | None,
    "reference": bool,
    "video": bool,
}


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (2: bad arguments or run folder, with
    a one-line message on stderr naming the key or the file)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0 if argv else 2
    try:
        folder, opts = parse_args(argv)
        load_config(folder)  # a missing, foreign or damaged folder fails here, in one line
        path = build_report(folder, **opts)
    except (FileNotFoundError, ValueError) as e:  # ConfigError is a ValueError
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
