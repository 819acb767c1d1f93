"""Videos: a few small frames rendered on the CPU where an OpenGL backend exists (skipped with
the reason where none does), and the message that says what to install."""

from __future__ import annotations

import numpy as np
import pytest

from mjxgp import report
from mjxgp.analysis import video
from mjxgp.sim.physics import SimConfig, build_model, initial_data
from mjxgp.sim.terrain import height_np


def test_scene_adds_terrain_without_contact_or_joints() -> None:
    x = np.linspace(-1.0, 2.0, 301)
    m = video.visual_spec(x, height_np(x, "up")).compile()
    robot = build_model(SimConfig())
    assert m.nq == robot.nq and m.nu == robot.nu and m.npair == robot.npair
    g = m.geom("mjxgp_terrain")
    assert m.geom_contype[g.id] == 0 and m.geom_conaffinity[g.id] == 0
    # the drawn surface is h(x): its top at the slope's end is the slope's height
    top = m.geom_pos[g.id, 2] + m.hfield_size[0, 2] * m.hfield_data.reshape(2, -1)[0, -1]
    assert top == pytest.approx(float(height_np(np.array([2.0]), "up")[0]), abs=1e-6)


def test_no_backend_says_what_to_install(monkeypatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(video, "probe", lambda b: "no libOSMesa")
    backend, note = video.find_backend.__wrapped__()
    assert backend is None and "MUJOCO_GL=osmesa: no libOSMesa" in note
    assert "apt-get install libosmesa6" in note and "libegl" in note


def test_renders_a_few_frames(tmp_path) -> None:
    backend, note = video.find_backend()
    if backend is None:
        pytest.skip(note)
    sim = SimConfig()
    d = initial_data(build_model(sim), "up", sim.cpg)
    qpos = np.repeat(d.qpos[None], 6, 0)
    qpos[:, 0] += np.linspace(0.0, 0.6, 6)  # slide the standing robot up the slope
    qpos[-1, 0] = np.nan  # a non-finite state ends the video
    x = video.ground_grid(qpos)
    job = video.VideoJob(qpos, x, height_np(x, "up"), 50.0, tmp_path / "a.mp4", tmp_path / "a.gif")
    lines: list[str] = []
    assert video.render_videos([job], progress=lines.append) == backend
    assert lines == ["video 1/1: a.mp4, 5 frames"]  # one line per video, as it is written
    assert job.mp4.read_bytes()[4:8] == b"ftyp"
    from PIL import Image

    with Image.open(job.gif) as im:
        assert im.n_frames == 3  # 5 finite frames, every 2nd
        frame = np.asarray(im.convert("RGB"))
    assert frame.shape == (180, 240, 3) and frame.std() > 10  # not a blank image
    md = "\n".join(report.video_section([("seed on up", job)], tmp_path))
    assert "(a.mp4)" in md and "![seed on up](a.gif)" in md and f"MUJOCO_GL={backend}" in md
    assert "(MJX, and the best" in md
    md = "\n".join(report.video_section([("seed on up", job)], tmp_path, mjx=False))
    assert "accurate settings only: video_mjx=false" in md


def test_a_video_that_fails_leaves_the_report(tmp_path) -> None:
    backend, note = video.find_backend()
    if backend is None:
        pytest.skip(note)
    sim = SimConfig()
    qpos = np.full((4, build_model(sim).nq), np.nan)  # nothing to render
    x = video.ground_grid(np.zeros_like(qpos))
    job = video.VideoJob(
        qpos, x, height_np(x, "flat"), 50.0, tmp_path / "a.mp4", tmp_path / "a.gif"
    )
    md = report.video_section([("nothing", job)], tmp_path)
    assert md[0].startswith("Video: failed (") and "no finite qpos" in md[0]
