"""The device scripts (experiments/device/*.sh) parse: a device call is scarce, and a syntax
error found there costs one (a stray apostrophe once did, caught only on a CPU dry run). The
training queue's budget gate runs without training anything."""

from __future__ import annotations

import importlib.util
import re
import subprocess
from pathlib import Path
from types import ModuleType

import pytest

SCRIPTS = sorted((Path(__file__).resolve().parents[1] / "experiments" / "device").glob("*.sh"))


def device_module(name: str) -> ModuleType:
    """experiments/device/<name>.py, imported (the folder is no package)."""
    spec = importlib.util.spec_from_file_location(name, SCRIPTS[0].parent / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_there_are_device_scripts() -> None:
    assert len(SCRIPTS) >= 3


@pytest.mark.parametrize("script", SCRIPTS, ids=lambda p: p.name)
def test_a_device_script_parses(script: Path) -> None:
    r = subprocess.run(["bash", "-n", str(script)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_a_broken_script_is_caught(tmp_path: Path) -> None:
    bad = tmp_path / "bad.sh"
    bad.write_text("echo 'unterminated\n")
    assert subprocess.run(["bash", "-n", str(bad)], capture_output=True).returncode != 0


def queue_sandbox(tmp_path: Path, runs_txt: str = "") -> Path:
    """A copy of train_exp.sh and setup.sh under tmp_path, with a stand-in python3 on
    bin/ that appends its command line to calls.txt instead of training. Returns tmp_path."""
    device = tmp_path / "experiments" / "device"
    device.mkdir(parents=True)
    for name in ("setup.sh", "train_exp.sh"):
        (device / name).write_text((SCRIPTS[0].parent / name).read_text())
    (device / "runs.txt").write_text(runs_txt)
    stand_in = tmp_path / "bin" / "python3"
    stand_in.parent.mkdir()
    stand_in.write_text('#!/bin/sh\necho "$@" >> "$CALLS"\n')
    stand_in.chmod(0o755)
    (tmp_path / "out").mkdir()
    return tmp_path


def run_queue(sandbox: Path, queue: str, **env: str) -> subprocess.CompletedProcess:
    """train_exp.sh with QUEUE=queue in the sandbox (more variables from env)."""
    full_env = {
        "PATH": f"{sandbox / 'bin'}:/usr/bin:/bin",
        "QUEUE": queue,
        "OUT": str(sandbox / "out"),
        "MJXGP_WHEELS": "/tmp/site",  # as if installed: nothing is installed
        "CALLS": str(sandbox / "calls.txt"),
        **env,
    }
    return subprocess.run(
        ["bash", "experiments/device/train_exp.sh"],
        cwd=sandbox,
        env=full_env,
        capture_output=True,
        text=True,
    )


def test_a_queue_starts_no_run_without_the_time_for_one(tmp_path: Path) -> None:
    """train_exp.sh's QUEUE: with less than MIN_S seconds of BUDGET_S left a run is not started,
    and the call exits 75 (call again) without touching the run folder."""
    sandbox = queue_sandbox(tmp_path)
    r = run_queue(sandbox, "first:exp=smoke second", BUDGET_S="30", MIN_S="60")
    assert r.returncode == 75, r.stdout + r.stderr
    left = re.search(r"=== first: not started \((\d+)s left\)", r.stdout)
    assert left and int(left[1]) <= 30, r.stdout  # 29 on a loaded box: the setup took a second
    assert "second" not in r.stdout
    assert not (sandbox / "runs" / "first").exists()
    assert not (sandbox / "calls.txt").exists()


def test_a_queue_starts_no_new_run_without_the_time_for_its_generation_0(tmp_path: Path) -> None:
    """train_exp.sh: with at least MIN_S but under MIN_NEW_S seconds left a run with a folder
    is resumed, and a new one (no folder yet) is not started: exit 75, nothing trained."""
    sandbox = queue_sandbox(tmp_path)
    r = run_queue(sandbox, "new:exp=smoke", BUDGET_S="200", MIN_S="60", MIN_NEW_S="240")
    assert r.returncode == 75, r.stdout + r.stderr
    assert "=== new: not started" in r.stdout and "MIN_NEW_S=240s" in r.stdout
    assert not (sandbox / "calls.txt").exists()
    (sandbox / "runs" / "old").mkdir(parents=True)
    (sandbox / "runs" / "old" / "config.json").write_text("{}")
    r = run_queue(sandbox, "old", BUDGET_S="200", MIN_S="60", MIN_NEW_S="240")
    assert r.returncode == 0, r.stdout + r.stderr
    assert (sandbox / "calls.txt").read_text().split()[:3] == [
        "-m",
        "mjxgp.train",
        "resume=runs/old",
    ]


def test_a_queue_starts_a_named_run_with_its_listed_settings(tmp_path: Path) -> None:
    """train_exp.sh: a queue entry without settings and without a run folder takes its
    settings from RUNS_FILE; one listed nowhere stops the queue (exit 2) before training."""
    sandbox = queue_sandbox(tmp_path, "listed:exp=smoke,generations=2\nother:exp=flat\n")
    calls = sandbox / "calls.txt"
    r = run_queue(sandbox, "listed", BUDGET_S="300")
    assert r.returncode == 0, r.stdout + r.stderr
    assert calls.read_text().split()[:4] == ["-m", "mjxgp.train", "exp=smoke", "generations=2"]
    assert "out=runs/listed" in calls.read_text()
    calls.unlink()
    r = run_queue(sandbox, "unlisted listed", BUDGET_S="300")
    assert r.returncode == 2 and "=== unlisted: no runs/unlisted to resume" in r.stdout
    assert not calls.exists()  # nothing trained, and the queue stopped there


@pytest.mark.parametrize("seed", ["seed3", "seed4", "seed5", "seed6", "seed7"])
def test_the_robust_comparison_table_reads_the_committed_pilot(seed: str) -> None:
    """robust_compare_issue12.sh's last step, on the CPU pilot in experiments/results: each
    run's line, its transfer figures as stored, and a clear error for a missing run."""
    import json

    root = SCRIPTS[0].parents[2]
    mod = device_module("robust_compare_table")
    folder = root / "experiments/results/robust_pilot_cpu_issue12" / seed
    lines = mod.table(folder, ["paper", "k4"])
    assert (folder / "summary.txt").read_text().splitlines()[1:] == lines[1:]
    k4 = json.loads((folder / "transfer_k4.json").read_text())["transfer"]
    champion = json.loads((folder / "k4/summary.json").read_text())["best"][0]["generation"]
    block = lines[lines.index(next(x for x in lines if x.startswith("--- k4"))) :]
    assert f"walk rate {100 * k4['perturbed']['walk_rate']:.0f} %" in block[1]
    assert "12 generations;" in block[0] and "s/gen on cpu (12 gens)" in block[0]
    assert block[-1].startswith(f"    champion (generation {champion},")
    with pytest.raises(SystemExit, match="no such run folder"):
        mod.table(folder, ["k8"])


def test_the_full_size_flat_comparison_reads_back_and_draws(tmp_path: Path) -> None:
    """The committed flat comparison (H100, 2026-12-23): its table is the one stored, and the
    figure shows both runs; a run without its transfer is named instead of drawn."""
    import shutil

    from mjxgp.analysis.figures import save

    root = SCRIPTS[0].parents[2]
    mod = device_module("robust_compare_table")
    folder = root / "experiments/results/robust_issue12_flat"
    lines = mod.table(folder, ["paper", "k8"])
    assert (folder / "summary.txt").read_text().splitlines() == lines
    fig = mod.figure(folder, ["paper", "k8"])
    walk, fwd, cost = fig.axes
    assert [t.get_text() for t in walk.get_legend().get_texts()] == ["paper", "k8"]
    assert len(walk.lines) == 2 and len(walk.lines[0].get_xdata()) == 20
    assert [round(b.get_height(), 2) for b in cost.patches] == [5.83, 10.39]  # s/gen, medians
    save(fig, tmp_path / "c.png")
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    bare = tmp_path / "bare"
    shutil.copytree(folder / "paper", bare / "paper")
    with pytest.raises(SystemExit, match="no transfer yet"):
        mod.figure(bare, ["paper"])


def test_the_comparison_finishes_on_the_cpu_from_a_device_call(tmp_path: Path) -> None:
    """robust_finish_issue12.sh on the committed flat comparison, as a device call would return
    it: unpacked, tabled, its MP4 links replaced, and copied for a commit with the newest
    checkpoint only, no tb/ and gzipped logs. Its transfers and reports exist, so nothing is
    replayed."""
    import shutil
    import sys
    import tarfile

    root = SCRIPTS[0].parents[2]
    committed = root / "experiments/results/robust_issue12_flat"
    runs = tmp_path / "device/robust_issue12_flat"
    for name in ("paper", "k8"):
        shutil.copytree(committed / name, runs / name)
    (runs / "k8/checkpoints/19").mkdir()  # older: not copied
    (runs / "k8/tb").mkdir()
    (runs / "k8/report/video/x.mp4").write_bytes(b"mp4")
    md = runs / "k8/report/report.md"
    md.write_text(md.read_text() + "\nrun0 c1 (stage 0): [MP4](video/x.mp4)\n")
    call = tmp_path / "call"
    call.mkdir()
    with tarfile.open(call / "robust_issue12_flat.tar.gz", "w:gz") as tar:
        tar.add(runs, arcname="robust_issue12_flat")
    (call / "train_k8.log").write_text("trained\n")
    res = tmp_path / "res"
    res.mkdir()
    for name in ("paper", "k8"):
        shutil.copy(committed / f"transfer_{name}.json", res)
    env = {"PATH": "/usr/bin:/bin", "EXP": "flat", "PY": sys.executable}
    env |= {"DIR": str(tmp_path / "runs/robust_issue12_flat"), "RES": str(res)}
    script = SCRIPTS[0].parent / "robust_finish_issue12.sh"
    r = subprocess.run(
        ["bash", str(script), str(call)], cwd=root, env=env, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert (res / "summary.txt").read_text() == (committed / "summary.txt").read_text()
    assert (res / "comparison.png").read_bytes()[:4] == b"\x89PNG"
    assert (res / "train_k8.log").read_text() == "trained\n"
    k8 = res / "k8"
    assert sorted(p.name for p in k8.iterdir()) == [
        "best.jsonl.gz",
        "checkpoints",
        "config.json",
        "metrics.jsonl.gz",
        "report",
        "summary.json",
    ]
    assert [p.name for p in (k8 / "checkpoints").iterdir()] == ["20"]
    assert not list(k8.rglob("*.mp4"))
    text = (k8 / "report/report.md").read_text()
    assert "[MP4](" not in text and "run0 c1 (stage 0): MP4 not committed" in text
    bad = call / "robust_issue12_updown.tar.gz"
    shutil.copy(call / "robust_issue12_flat.tar.gz", bad)
    r = subprocess.run(
        ["bash", str(script), str(call)],
        cwd=root,
        env=env | {"EXP": "updown"},
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2 and "holds more than robust_issue12_updown/" in r.stderr


def test_the_carry_size_counts_tracked_files_and_carried_paths(tmp_path: Path) -> None:
    """carry_size.sh: tracked files plus the carried paths against 64 MiB; a call that would be
    refused for its size exits 1 (a sparse file stands in for the wheels)."""
    repo = tmp_path / "repo"
    (repo / "experiments" / "device").mkdir(parents=True)
    script = repo / "experiments" / "device" / "carry_size.sh"
    script.write_text((SCRIPTS[0].parent / "carry_size.sh").read_text())
    (repo / ".gitignore").write_text("/big/\n/small/\n")
    (repo / "tracked.bin").write_bytes(b"x" * 2 * 1024 * 1024)
    for name, mib in (("big", 63), ("small", 1)):
        (repo / name).mkdir()
        with open(repo / name / "w.whl", "wb") as f:
            f.truncate(mib * 1024 * 1024)
    git = ["git", "-c", "user.email=t@t", "-c", "user.name=t"]
    subprocess.run(["git", "init", "-q"], cwd=repo, check=True)
    subprocess.run([*git, "add", "."], cwd=repo, check=True)
    subprocess.run([*git, "commit", "-qm", "t"], cwd=repo, check=True)

    def size(*carry: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            ["bash", str(script), *carry], cwd=repo, capture_output=True, text=True
        )

    r = size("small", "missing")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "tracked files" in r.stdout and "absent" in r.stdout
    assert "(61.0 MiB left)" in r.stdout  # 64 - 2 tracked - 1 carried (and .gitignore's bytes)
    r = size("big")
    assert r.returncode == 1 and "would be refused" in r.stdout


def test_slimmed_wheels_lose_only_the_unimported_parts_and_their_record_lines(
    tmp_path: Path,
) -> None:
    """slim_wheels.py: a wheel loses mujoco/experimental/, mujoco/mjx/test_data/, the Filament
    renderer, the headers and the *_test.py files, from its files and its RECORD alike; every
    other file is kept byte for byte, and a second run changes nothing."""
    import zipfile

    mod = device_module("slim_wheels")
    files = {
        "mujoco/__init__.py": b"import mujoco._structs\n",
        "mujoco/mjx/_src/io.py": b"x = 1\n",
        "mujoco/experimental/studio/web/app.js": b"w" * 5000,
        "mujoco/mjx/test_data/humanoid.xml": b"<mujoco/>" * 500,
        "mujoco/_render_filament.cpython-312-x86_64-linux-gnu.so": b"f" * 3000,
        "mujoco/mjrf.py": b"from mujoco._render_filament import *\n",
        "mujoco/include/mujoco/mujoco.h": b"h" * 2000,
        "mujoco/bindings_test.py": b"t" * 2000,
        "mujoco/rendering/classic/gl_context.py": b"y = 2\n",
    }
    record = "".join(f"{name},sha256=abc,{len(data)}\n" for name, data in files.items())
    record += "mujoco-9.dist-info/RECORD,,\n"
    wheel = tmp_path / "mujoco-9-py3-none-any.whl"
    with zipfile.ZipFile(wheel, "w") as z:
        for name, data in files.items():
            z.writestr(name, data)
        z.writestr("mujoco-9.dist-info/RECORD", record)
    before, after = mod.slim(wheel)
    assert after < before
    with zipfile.ZipFile(wheel) as z:
        kept = {name: z.read(name) for name in z.namelist()}
    rows = kept.pop("mujoco-9.dist-info/RECORD").decode().splitlines()
    names = (
        "mujoco/__init__.py",
        "mujoco/mjx/_src/io.py",
        "mujoco/rendering/classic/gl_context.py",
    )
    assert kept == {k: files[k] for k in names}
    assert [row.split(",")[0] for row in rows] == [*kept, "mujoco-9.dist-info/RECORD"]
    assert mod.slim(wheel) == (after, after)
    with pytest.raises(SystemExit, match="no mujoco wheels"):
        mod.main(str(tmp_path / "empty"))
