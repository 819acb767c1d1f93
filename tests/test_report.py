"""python -m mjxgp.report on the session's smoke run writes every figure and the tables."""

from __future__ import annotations

import json
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from mjxgp import report

PNG = b"\x89PNG\r\n\x1a\n"
FIGURES = (
    "displacement.png",
    "fitness.png",
    "trajectory_c1.png",
    "trajectory_c2.png",
    "full_slope.png",
    "trajectory_reference.png",
)


@pytest.fixture(scope="module")
def report_dir(smoke_run, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("report")
    assert report.main([str(smoke_run), "replay_s=1.0", f"out={out}", "video=false"]) == 0
    return out


def test_report_writes_every_figure_and_table(report_dir: Path) -> None:
    md = (report_dir / "report.md").read_text()
    for name in FIGURES:
        data = (report_dir / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 2000, name
        assert f"({name})" in md, name
    for heading in (
        "## Best individuals",
        "## Table 2",
        "## Converse and lower slopes",
        "## Best solution vs best seed",
        "## MJX vs MuJoCo C",
        "## Plausibility",
        "## The paper's claims",
        "## Video",
    ):
        assert heading in md
    # the plausibility figures, a foot separation among them
    plaus = md.split("## Plausibility")[1].split("## Video")[0]
    rows = [r for r in plaus.splitlines() if r.startswith("| run")]
    engines = [r.split("|")[3].strip() for r in rows]
    # the smoke run's 2 runs x 2 controllers: each of the four bests in MJX and in MuJoCo C at
    # the accurate settings (the claims count them all), each controller's best also at the
    # run's settings; grouped by solution
    assert sorted(engines) == ["MJX"] * 4 + ["MuJoCo C"] * 2 + ["MuJoCo C accurate"] * 4
    labels = [r.split("|")[1].strip() for r in rows]
    assert sorted(set(labels)) == ["run0 c1", "run0 c2", "run1 c1", "run1 c2"]
    assert labels == sorted(labels, key=labels.index)  # each solution's rows together
    for lab in set(labels):
        mine = [e for e, x in zip(engines, labels, strict=True) if x == lab]
        assert mine[0] == "MJX" and "MuJoCo C accurate" in mine, (lab, mine)
    versus = md.split("## MJX vs MuJoCo C")[1].split("## Plausibility")[0]
    assert (
        "1 ms step" in versus
        and len([r for r in versus.splitlines() if r.startswith("| run")]) == 2
    )
    assert all(r.split("|")[4].strip() not in ("", "n/a") for r in rows)
    assert "| run0 c2 |" in md and "disabled feedback" in md and "full slope" in md
    assert "Largest |replayed - stored fitness|" in md
    # trained on this device kind, so replayed where training evaluated them (training_layout)
    assert "replayed in the training's batch layout" in md
    assert "Lower slopes: not applicable" in md
    # a flat run with both controllers tests claims 1 and 2, in MJX and in MuJoCo C, and a
    # population-8 run with shortened replays only provisionally
    found = json.loads((report_dir / "claims.json").read_text())
    assert [c["number"] for c in found["claims"]] == [1, 2]
    for c in found["claims"]:
        assert c["mujoco_c_accurate"]["holds"] in (True, False) and c["mjx"]["ours"]
        why = "provisional (population 8, the paper's 500; 3 of the paper's 100 generations)"
        assert c["verdict"].startswith(why)
        assert f"| {c['number']} | {c['claim']} |" in md
    # the rows those claims count: each best and seed in MJX and in MuJoCo C, in the table too
    ev = found["evidence"]
    assert set(ev["mjx"]) == set(ev["mujoco_c_accurate"]) == {"own", "seeds"}
    for engine in ev.values():
        # every best of the report's "Best individuals", in its order
        best = [line[2:].split("**")[0] for line in md.split("\n") if line.startswith("**run")]
        assert len(best) >= 2 and [e["label"] for e in engine["own"]] == best
        assert all(len(e["forward_m"]) == 1 and e["terrains"] == ["flat"] for e in engine["own"])
    seed = ev["mujoco_c_accurate"]["seeds"][0]
    assert f"| seeds | {seed['label']} | flat |" in md
    # videos cost ~30 s of software rendering here: tests/test_video.py renders a few frames
    assert "Skipped (video=false)." in md.split("## Video")[1]


def test_report_rejects_bad_arguments(smoke_run) -> None:
    assert report.main([str(smoke_run), "bogus=1"]) == 2
    assert report.main([str(smoke_run), "checkpoint=999"]) == 2


def test_a_video_ends_where_its_stage_ends(tmp_path) -> None:
    # a fallen robot sinks through the floor (only its soles touch the ground): not shown
    active = np.ones(10, bool)
    assert report.stage_frames(active) == 10
    active[4:] = False  # fell in period 4
    assert report.stage_frames(active) == 5
    assert report.stage_frames(np.zeros(3, bool)) == 1

    T, nq = 10, 3
    qpos = np.zeros((1, 1, T, nq))
    qpos[..., 0] = np.linspace(0.0, 0.9, T)
    fell = SimpleNamespace(
        scenario=SimpleNamespace(terrains=("flat",)),
        qpos=qpos,
        active=active[None, None],
        fell=np.array([[True]]),
    )
    walked = SimpleNamespace(**{**vars(fell), "active": np.ones((1, 1, T), bool)})
    sol = SimpleNamespace(label="run0 c1")
    # the MuJoCo C replay at the accurate settings (replay.Reference: lists over stages)
    ref = SimpleNamespace(qpos=(qpos[0, 0],), active=(np.ones(T, bool),), fell=np.array([False]))
    jobs = report.video_jobs([sol], fell, walked, tmp_path, 10.0, [(sol, ref)])
    (cap_fall, job_fall), (cap_full, job_full), (cap_c, job_c) = jobs
    assert job_fall.qpos.shape == (5, nq) and "falls at 0.5 s" in cap_fall
    assert job_full.qpos.shape == (T, nq) and "falls" not in cap_full
    assert job_c.qpos.shape == (T, nq) and "MuJoCo C at the accurate settings" in cap_c
    assert len({j.mp4 for _, j in jobs}) == 3 and job_c.gif.name == "run0_c1_s0_flat_c_accurate.gif"
    # by default only each controller's best gets videos (a results folder is committed)
    two = SimpleNamespace(**{**vars(walked), "qpos": np.concatenate([qpos, qpos])})
    two.active, two.fell = np.ones((2, 1, T), bool), np.zeros((2, 1), bool)
    sols = [sol, SimpleNamespace(label="run1 c1")]
    chosen = report.video_jobs(sols, two, two, tmp_path, 10.0, chosen=[1])
    assert [j.mp4.name for _, j in chosen] == ["run1_c1_s0_flat.mp4", "run1_c1_full_slope.mp4"]
    assert len(report.video_jobs(sols, two, two, tmp_path, 10.0)) == 4
    # video_mjx=false: the MuJoCo C accurate videos alone, the ones experiments/results keeps
    assert report.mjx_videos_of([1], each_run=False, mjx=True) == [1]
    assert report.mjx_videos_of([1], each_run=True, mjx=True) is None
    only_c = report.mjx_videos_of([1], each_run=True, mjx=False)
    jobs = report.video_jobs(sols, two, two, tmp_path, 10.0, [(sol, ref)], chosen=only_c)
    assert [j.gif.name for _, j in jobs] == ["run0_c1_s0_flat_c_accurate.gif"]


def test_the_fittest_in_mujoco_c_of_each_controller_gets_a_video_too() -> None:
    from mjxgp.sim import SCENARIOS

    def ref(forward: float, fell: bool, touching: float = 0.0) -> SimpleNamespace:
        fig = {"min_foot_separation_m": [0.07], "leg_contact_share": [touching]}
        fig["min_body_clearance_m"] = [0.02]
        return SimpleNamespace(
            forward=np.array([forward]), lateral=np.zeros(1), fell=np.array([fell]),
            invalid=False, plausibility={k: np.array(v) for k, v in fig.items()},
        )  # fmt: skip

    sols = [SimpleNamespace(label=f"run{r} c{c}", controller=c) for c in (1, 2) for r in (0, 1)]
    refs = [ref(1.0, True), ref(2.0, False), ref(1.0, False), ref(0.5, False)]
    chosen = report.fittest_in_reference(SCENARIOS["flat"], list(zip(sols, refs, strict=True)))
    # by eq. 8 in MuJoCo C, not by the training's order (run0 first in each controller)
    assert [s.label for s, _ in chosen] == ["run1 c1", "run0 c2"]
    # a gait no real robot could walk (legs touching) loses to a slower one that it could
    refs[2] = ref(1.0, False, touching=0.1)
    chosen = report.fittest_in_reference(SCENARIOS["flat"], list(zip(sols, refs, strict=True)))
    assert [s.label for s, _ in chosen] == ["run1 c1", "run1 c2"]
    assert report.fittest_in_reference(SCENARIOS["flat"], []) == []


def test_seed_comparison_warns_of_a_round_off_sized_seed_drift() -> None:
    def section(seed_lateral: float) -> str:
        rp = SimpleNamespace(
            forward=np.array([[1.5], [0.6]]),
            lateral=np.array([[0.1], [seed_lateral]]),
            fell=np.zeros((2, 1), bool),
            fitness=np.array([1.4, 0.6]),
        )
        labels = [SimpleNamespace(label=x) for x in ("run0 c1", "seed2")]
        rr = SimpleNamespace(replay=rp, top=0, n_best=1, solutions=labels)
        run = SimpleNamespace(cfg=SimpleNamespace(scenario=SimpleNamespace(terrains=("flat",))))
        return "\n".join(report.seed_comparison_section(run, rr))

    tiny, paper_like = section(-0.004), section(0.035)
    assert "lateral drift -2400%" in tiny and "says little" in tiny
    assert "lateral drift -186%" in paper_like and "says little" not in paper_like


def test_a_robust_run_s_replay_is_not_called_a_repeat_of_its_stored_fitness() -> None:
    """With sim.robust a stored fitness aggregates perturbed worlds and the replay is the
    unperturbed one: the report says so instead of reporting a reproduction error."""
    from mjxgp.sim import Scenario
    from mjxgp.sim.randomise import RobustConfig

    def section(robust: RobustConfig) -> str:
        sc = Scenario(duration_s=1.0)
        rp = SimpleNamespace(
            scenario=sc,
            forward=np.array([[0.7]]),
            lateral=np.array([[0.1]]),
            fell=np.zeros((1, 1), bool),
            invalid=np.zeros(1, bool),
            fitness=np.array([0.6]),
        )
        sols = (SimpleNamespace(label="run0 c1", fitness=0.9),)
        rr = SimpleNamespace(replay=rp, n_best=1, solutions=sols, layout_known=True)
        cfg = SimpleNamespace(scenario=sc, sim=SimpleNamespace(robust=robust))
        run = SimpleNamespace(cfg=cfg, device="cpu", trained_here=lambda: True)
        return "\n".join(report.mjx_replay_section(run, rr))

    plain = section(RobustConfig())
    assert "Largest |replayed - stored fitness| over the best individuals" in plain
    assert "3.00e-01" in plain and "by design" not in plain
    robust = section(RobustConfig(enabled=True, k=4))
    assert "by design" in robust and "k = 4 perturbed worlds" in robust and "(mean)" in robust
    assert "3.00e-01" in robust and "Largest |replayed" not in robust


def test_every_runs_best_gets_its_accurate_replay_once(monkeypatch) -> None:
    """The bests that no controller-best replay covered are replayed in MuJoCo C at the
    accurate settings, once each, and get plausibility rows; the claims then reuse them all.
    In MJX every best gets its rows."""
    from mjxgp.config import TrainConfig

    fig = {name: np.array([0.07]) for name in report.plausibility.FIGURES}
    calls = []

    def fake_reference(programs, scenario, sim, gp_cfg, **kw):
        calls.append((programs, sim.timestep))
        return SimpleNamespace(plausibility=fig)

    monkeypatch.setattr(report.replay, "replay_reference", fake_reference)
    labels = ("run0 c1", "run1 c1", "run0 c2", "seed0")
    sols = [SimpleNamespace(label=x, programs=x) for x in labels]
    mjx_fig = {name: np.full((4, 1), 0.07) for name in report.plausibility.FIGURES}
    rp = SimpleNamespace(scenario=SimpleNamespace(terrains=("flat",)), plausibility=mjx_fig)
    rr = SimpleNamespace(solutions=sols, n_best=3, replay=rp)
    run = SimpleNamespace(cfg=TrainConfig())
    known = [(sols[0], SimpleNamespace(plausibility=fig))]
    rows, every = report.accurate_for_every_best(run, rr, known, lambda m: None)
    assert [p for p, _ in calls] == ["run1 c1", "run0 c2"]  # the seed is no best
    assert calls[0][1] == report.accurate_for(run.cfg.sim).timestep
    assert [s.label for s, _ in every] == ["run0 c1", "run1 c1", "run0 c2"]
    assert [r.split("|")[1:4] for r in rows] == [
        [" run1 c1 ", " flat ", " MuJoCo C accurate "],
        [" run0 c2 ", " flat ", " MuJoCo C accurate "],
    ]
    assert [r.split("|")[1].strip() for r in report.mjx_plausibility_rows(rr)] == list(labels[:3])


def test_the_evidence_table_marks_a_stage_no_robot_could_walk() -> None:
    e = {
        "label": "run0 c2",
        "terrains": ["up", "down"],
        "forward_m": [0.7, 0.7],
        "lateral_m": [0.01, 0.0],
        "fell": [False, False],
        "invalid": False,
        "impossible": None,
        "complete": False,
    }
    crossed = {**e, "impossible": [False, True]}
    rows = report._evidence_table({"own": [e]}, {"own": [crossed]})
    mjx_cell, c_cell = rows[2].split("|")[4], rows[2].split("|")[6]
    assert "*" not in mjx_cell and c_cell.count("*") == 1 and c_cell.strip().endswith("*")


def test_committed_markdown_links_only_committed_files() -> None:
    """Every relative link and image in the committed results' and the top-level markdown
    names a file the repository holds: a report links its MP4s, which experiments/results
    does not commit (its .gitignore), so a committed report must say so instead."""
    import os
    import re
    import subprocess

    root = Path(__file__).resolve().parents[1]
    listed = subprocess.run(
        ["git", "ls-files"], cwd=root, capture_output=True, text=True, check=False
    )
    if listed.returncode != 0:
        pytest.skip("not a git checkout")
    tracked = listed.stdout.splitlines()
    known = set(tracked) | {str(d) for t in tracked for d in Path(t).parents}  # files, folders
    docs = [p for p in tracked if p.endswith(".md") and p.startswith("experiments/results/")]
    docs += ["README.md", "BENCHMARKS.md"]
    broken = []
    for doc in docs:
        text = (root / doc).read_text()
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"[a-z]+:|#", target):  # a URL or an anchor
                continue
            path = os.path.normpath(Path(doc).parent / target.split("#")[0])  # drops ./, a/..
            if path not in known:
                broken.append(f"{doc}: {target}")
    assert not broken, "links to files the repository lacks:\n" + "\n".join(broken)
