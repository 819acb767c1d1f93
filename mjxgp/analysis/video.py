"""Videos of recorded replays: frames from qpos with ``mujoco.Renderer``, a camera that tracks
the torso, and the terrain drawn as a heightfield; MP4 (imageio-ffmpeg) and a small GIF
(Pillow).

The scene (:func:`visual_spec`) is the robot model with, added at load time through
``mujoco.MjSpec``: a heightfield matching h(x) (contype 0: contact is unchanged, it is still
the mocap planes of mjxgp.sim.terrain), the contact planes hidden, the visual floor moved just
below the heightfield, and an offscreen buffer large enough for the frames.

OpenGL. MuJoCo picks its GL backend from MUJOCO_GL when it is first imported, so a process
that imported it without one cannot render offscreen. :func:`find_backend` therefore tries the
backends in child processes (MUJOCO_GL, else EGL, then OSMesa) and :func:`render_videos`
renders in a child with the one that works (or in this process when it already uses it).
Where none works, :class:`NoBackend` says what to install (:data:`INSTALL_HINT`).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

import mujoco
import numpy as np

from mjxgp.sim.model import (
    DEFAULT_CAPSULE_FEET,
    DEFAULT_FIXED_ARMS,
    FOOT_SPHERES,
    MODEL_PATH,
    TORSO,
    robot_model,
    robot_spec,
)

BACKENDS = ("egl", "osmesa")
INSTALL_HINT = (
    "install an OpenGL backend for offscreen rendering: on a GPU machine EGL comes with the "
    "driver (Debian/Ubuntu: `apt-get install libegl1`, run with MUJOCO_GL=egl); on a CPU "
    "machine Mesa's software EGL or OSMesa (`apt-get install libegl-mesa0` for MUJOCO_GL=egl, "
    "or `apt-get install libosmesa6` for MUJOCO_GL=osmesa)"
)
WIDTH, HEIGHT = 480, 360  # MP4 frame size (pixels); a multiple of 8 for the H.264 encoder
GIF_WIDTH = 240  # GIF frames are scaled down to this width
# longer recordings are subsampled in the GIF (still real time): a preview beside the MP4,
# 5 frames a second over 30 s (300 frames made 3 MB GIFs, twice their MP4s)
GIF_MAX_FRAMES = 150
GROUND_RESOLUTION = 0.01  # m between heightfield samples along x
GROUND_MARGIN = 1.5  # m of terrain drawn beyond the recorded torso positions
CAMERA = {"distance": 1.2, "azimuth": 100.0, "elevation": -12.0}  # degrees; a side view


class NoBackend(RuntimeError):
    """No OpenGL backend renders offscreen here; the message says what to install."""


@dataclasses.dataclass(frozen=True)
class VideoJob:
    """One video to write. qpos f[T, nq] (one frame per control period, fps = 1 / control_dt);
    ground_x, ground_h f[G]: the terrain h(x) (m) on an even grid along x."""

    qpos: np.ndarray
    ground_x: np.ndarray
    ground_h: np.ndarray
    fps: float
    mp4: Path
    gif: Path | None = None


def ground_grid(qpos: np.ndarray) -> np.ndarray:
    """f[G]: an even x grid (m) covering the torso's recorded x (qpos[..., 0]) with a margin."""
    x = np.asarray(qpos)[..., 0]
    x = x[np.isfinite(x)]
    lo = math.floor(((x.min() if x.size else 0.0) - GROUND_MARGIN) * 10) / 10
    hi = math.ceil(((x.max() if x.size else 0.0) + GROUND_MARGIN) * 10) / 10
    return np.linspace(lo, hi, round((hi - lo) / GROUND_RESOLUTION) + 1)


def visual_spec(
    ground_x: np.ndarray,
    ground_h: np.ndarray,
    path: Path = MODEL_PATH,
    fixed_arms: bool = DEFAULT_FIXED_ARMS,
    capsule_feet: bool = DEFAULT_CAPSULE_FEET,
):
    """mujoco.MjSpec of the robot model (arms welded if ``fixed_arms``: sim.fixed_arms; the
    feet's leg-leg contacts on hidden capsules if ``capsule_feet``) with the drawn terrain
    (see the module docstring).

    ground_x, ground_h f[G]: h(x) on an even grid; flat across y. Adds no joint, so qpos of
    the robot model fits the compiled model unchanged, and no contact (contype 0)."""
    spec = robot_spec(fixed_arms, path, capsule_feet=capsule_feet)
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, WIDTH)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, HEIGHT)
    for n in FOOT_SPHERES:  # the contact planes (mocap bodies ground_<sphere>): hidden
        for g in spec.body(f"ground_{n}").geoms:
            g.rgba = [0, 0, 0, 0]
    h = np.asarray(ground_h, np.float64)
    lo, span = float(h.min()), float(h.max() - h.min())
    floor = spec.geom("floor_visual")
    if floor is not None:
        floor.pos = [floor.pos[0], floor.pos[1], lo - 0.002]  # below the heightfield
    spec.add_texture(
        name="mjxgp_sky",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=[0.65, 0.78, 0.92],
        rgb2=[0.95, 0.96, 1.0],
        width=64,
        height=64,
    )
    tex = spec.add_texture(
        name="mjxgp_ground",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
        rgb1=[0.75, 0.8, 0.75],
        rgb2=[0.6, 0.66, 0.6],
        width=64,
        height=64,
    )
    mat = spec.add_material(name="mjxgp_ground", texrepeat=[10, 10], texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    x0, x1 = float(ground_x[0]), float(ground_x[-1])
    half_y = 1.0
    # MuJoCo normalises heightfield data to [0, 1]; the geom's z and the elevation undo it
    data = (h - lo) / span if span > 0 else np.zeros_like(h)
    spec.add_hfield(
        name="mjxgp_terrain",
        size=[(x1 - x0) / 2, half_y, span if span > 0 else 1e-3, 0.05],
        nrow=2,
        ncol=len(h),
        userdata=np.concatenate([data, data]).tolist(),  # rows along y, columns along x
    )
    spec.worldbody.add_geom(
        name="mjxgp_terrain",
        type=mujoco.mjtGeom.mjGEOM_HFIELD,
        hfieldname="mjxgp_terrain",
        pos=[(x0 + x1) / 2, 0, lo],
        contype=0,
        conaffinity=0,
        material="mjxgp_ground",
        rgba=[1, 1, 1, 1],
    )
    return spec


def camera(m: mujoco.MjModel) -> mujoco.MjvCamera:
    """A camera that tracks the torso from the side (CAMERA)."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = m.body(TORSO).id
    cam.distance, cam.azimuth, cam.elevation = (CAMERA[k] for k in CAMERA)
    return cam


def render_frames(
    m: mujoco.MjModel, qpos: np.ndarray, width: int = WIDTH, height: int = HEIGHT
) -> np.ndarray:
    """uint8[T', H, W, 3]: one frame per row of qpos f[T, nq], up to the first non-finite one.

    Needs an OpenGL backend in this process (MUJOCO_GL set before mujoco was imported)."""
    d = mujoco.MjData(m)
    cam = camera(m)
    frames = []
    with mujoco.Renderer(m, height, width) as r:
        for q in np.asarray(qpos):
            if not np.all(np.isfinite(q)):
                break
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
            r.update_scene(d, camera=cam)
            frames.append(r.render().copy())
    return np.stack(frames) if frames else np.zeros((0, height, width, 3), np.uint8)


def write_mp4(frames: np.ndarray, fps: float, path: Path) -> Path:
    """H.264 MP4 of frames uint8[T, H, W, 3] through imageio-ffmpeg (its bundled ffmpeg)."""
    import imageio_ffmpeg

    t, h, w, _ = frames.shape
    writer = imageio_ffmpeg.write_frames(
        str(path), (w, h), fps=fps, codec="libx264", pix_fmt_out="yuv420p", macro_block_size=8
    )
    writer.send(None)
    for f in frames:
        writer.send(np.ascontiguousarray(f))
    writer.close()
    return path


def write_gif(frames: np.ndarray, fps: float, path: Path) -> Path:
    """A small looping GIF (Pillow): scaled to GIF_WIDTH, at most GIF_MAX_FRAMES frames, real
    time (a GIF counts in 10 ms units, so the frame time is rounded to them)."""
    from PIL import Image

    stride = max(2, math.ceil(len(frames) / GIF_MAX_FRAMES))
    h, w = frames.shape[1:3]
    size = (GIF_WIDTH, round(h * GIF_WIDTH / w))
    # 64 colours without dithering: a fraction of the size of the default palette and dither
    ims = [
        Image.fromarray(f)
        .resize(size, Image.Resampling.BILINEAR)
        .quantize(64, dither=Image.Dither.NONE)
        for f in frames[::stride]
    ]
    ms = max(20, round(stride / fps * 100) * 10)
    ims[0].save(path, save_all=True, append_images=ims[1:], duration=ms, loop=0, optimize=True)
    return path


def _write(job: VideoJob) -> int:
    """Render and encode one job in this process; returns the number of frames."""
    # a replay of the fixed-arms robot (sim.fixed_arms) records its shorter qpos
    fixed_arms = job.qpos.shape[-1] == robot_model(True).nq
    m = visual_spec(job.ground_x, job.ground_h, fixed_arms=fixed_arms).compile()
    frames = render_frames(m, job.qpos)
    if len(frames) == 0:
        raise ValueError(f"{job.mp4}: no finite qpos to render")
    Path(job.mp4).parent.mkdir(parents=True, exist_ok=True)
    write_mp4(frames, job.fps, Path(job.mp4))
    if job.gif is not None:
        write_gif(frames, job.fps, Path(job.gif))
    return len(frames)


def _env(backend: str) -> dict[str, str]:
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    # the child imports mjxgp from the same place as this process
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = os.pathsep.join([root, *filter(None, [env.get("PYTHONPATH")])])
    return env


_PROBE = (
    "import mujoco\n"
    'm = mujoco.MjModel.from_xml_string(\'<mujoco><worldbody><geom size="1"/></worldbody>'
    "</mujoco>')\n"
    "r = mujoco.Renderer(m, 8, 8); d = mujoco.MjData(m); mujoco.mj_forward(m, d)\n"
    "r.update_scene(d); r.render(); r.close(); print('ok')\n"
)


def probe(backend: str) -> str | None:
    """None if MuJoCo renders offscreen with ``backend`` (in a child process), else why not."""
    try:
        p = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=_env(backend),
            capture_output=True,
            text=True,
            timeout=120,
        )
    except subprocess.TimeoutExpired:
        return "timed out"
    if "ok" in p.stdout.split():
        return None
    errs = [ln for ln in p.stderr.strip().splitlines() if ln.strip()]
    return errs[-1].strip() if errs else f"exit status {p.returncode}"


@functools.cache
def find_backend() -> tuple[str | None, str]:
    """(backend, note): the first of MUJOCO_GL (if set) or BACKENDS that renders, and a note
    saying which; (None, what failed and what to install) where none does."""
    wanted = os.environ.get("MUJOCO_GL", "").strip().lower()
    tries = (wanted,) if wanted else BACKENDS
    failed = []
    for b in tries:
        why = probe(b)
        if why is None:
            return b, f"rendered with MUJOCO_GL={b}"
        failed.append(f"MUJOCO_GL={b}: {why}")
    return None, "no OpenGL backend (" + "; ".join(failed) + "): " + INSTALL_HINT


def _current_backend() -> str | None:
    """The offscreen backend this process's MuJoCo was imported with, if any."""
    from mujoco.rendering.classic import gl_context

    b = getattr(gl_context, "_MUJOCO_GL", "")
    return b if b in BACKENDS else None


def render_videos(
    jobs: Sequence[VideoJob],
    backend: str | None = None,
    progress: Callable[[str], None] | None = None,
) -> str:
    """Write every job's MP4 (and GIF); returns the backend used. Raises NoBackend.

    ``backend`` None: :func:`find_backend`. Renders in this process if its MuJoCo already uses
    that backend, else in one child process for all jobs (MuJoCo reads MUJOCO_GL once).
    ``progress`` gets one line per video as it is written (a video of a 40 s stage takes about
    a minute on a CPU)."""
    say = progress or (lambda _: None)
    if backend is None:
        backend, note = find_backend()
        if backend is None:
            raise NoBackend(note)
    if _current_backend() == backend:
        for i, job in enumerate(jobs):
            say(_done_line(i, len(jobs), job, _write(job)))
        return backend
    with tempfile.TemporaryDirectory(prefix="mjxgp-video-") as tmp:
        arrays, meta = {}, []
        for i, job in enumerate(jobs):
            arrays[f"qpos{i}"], arrays[f"x{i}"], arrays[f"h{i}"] = (
                job.qpos,
                job.ground_x,
                job.ground_h,
            )
            meta.append({"fps": job.fps, "mp4": str(job.mp4), "gif": job.gif and str(job.gif)})
        np.savez(Path(tmp) / "jobs.npz", **arrays)
        (Path(tmp) / "jobs.json").write_text(json.dumps(meta))
        # stderr to a file, so that a chatty child cannot block on a full pipe while its
        # progress lines are read
        with open(Path(tmp) / "stderr.txt", "w+") as err:
            with subprocess.Popen(
                [sys.executable, "-m", "mjxgp.analysis.video", tmp],
                env=_env(backend),
                stdout=subprocess.PIPE,
                stderr=err,
                text=True,
            ) as p:
                for line in p.stdout:
                    say(line.rstrip())
            err.seek(0)
            if p.returncode != 0:
                lines = err.read().strip().splitlines() or ["(no error output)"]
                tail = "\n".join(lines[-5:])  # the error itself first: the traceback's last line
                raise RuntimeError(
                    f"rendering with MUJOCO_GL={backend} failed: {lines[-1]}\n{tail}"
                )
    return backend


def _done_line(i: int, n: int, job: VideoJob, frames: int) -> str:
    return f"video {i + 1}/{n}: {Path(job.mp4).name}, {frames} frames"


def _child(folder: str) -> int:
    """Entry point of the rendering child: the jobs saved by render_videos in ``folder``;
    one progress line per video on stdout."""
    meta = json.loads((Path(folder) / "jobs.json").read_text())
    arrays = np.load(Path(folder) / "jobs.npz")
    for i, j in enumerate(meta):
        job = VideoJob(
            arrays[f"qpos{i}"],
            arrays[f"x{i}"],
            arrays[f"h{i}"],
            j["fps"],
            Path(j["mp4"]),
            Path(j["gif"]) if j["gif"] else None,
        )
        print(_done_line(i, len(meta), job, _write(job)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1]))
