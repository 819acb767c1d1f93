"""The run folder module: the import layers, the physics record (new, old, changed), clean
restore failures, resume without redoing generation 0, and the one JSON-lines reader."""

from __future__ import annotations

import ast
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from mjxgp import config as C
from mjxgp import evolve, runfolder, train
from mjxgp.analysis import load_run
from mjxgp.evolve.testing import make_fake_evaluate
from mjxgp.sim import SimConfig
from mjxgp.sim.model import MODEL_PATH

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ["exp=smoke"]  # the shapes of tests/test_train.py: the compiled step is shared

COMMANDS = {"train", "report", "bench", "export", "view", "__main__"}
# what each layer may not import (gp -> sim -> evolve -> config/runfolder -> analysis -> commands)
FORBIDDEN = {
    "gp": {"sim", "evolve", "config", "runfolder", "analysis", *COMMANDS},
    "sim": {"evolve", "config", "runfolder", "analysis", *COMMANDS},
    "evolve": {"config", "runfolder", "analysis", *COMMANDS},
    "config": {"runfolder", "analysis", *COMMANDS},
    "runfolder": {"analysis", *COMMANDS},
    "analysis": COMMANDS,
}
# python -m mjxgp.gp.bench is a command of its own: it times the robot's seed gaits
EXCEPTIONS = {("gp/bench.py", "sim")}


def _imported(path: Path) -> set[str]:
    """The mjxgp modules (first name below mjxgp) a source file imports, anywhere in it."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        else:
            continue
        out |= {n.split(".")[1] for n in names if n.startswith("mjxgp.")}
    return out


def test_layers_import_only_downwards() -> None:
    bad = []
    for path in sorted((ROOT / "mjxgp").rglob("*.py")):
        rel = path.relative_to(ROOT / "mjxgp")
        layer = rel.parts[0].removesuffix(".py")
        got = _imported(path)
        if "train" in got and layer != "__main__":
            bad.append(f"{rel} imports mjxgp.train")
        for m in sorted(got & FORBIDDEN.get(layer, set())):
            if (rel.as_posix(), m) not in EXCEPTIONS:
                bad.append(f"{rel} imports mjxgp.{m}")
    assert not bad, bad


def _main(*args: str) -> int:
    return train.main(list(args), make_evaluate=make_fake_evaluate)


@pytest.fixture(scope="module")
def run2(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rf") / "run"
    assert _main(*SMOKE, f"out={out}", "generations=2") == 0
    return out


def _copy(src: Path, dest: Path, physics: dict | None | str = "keep") -> Path:
    shutil.copytree(src, dest)
    path = dest / runfolder.CONFIG
    tree = json.loads(path.read_text())
    tree["out"] = str(dest)
    if physics is None:
        del tree["physics"]
    elif physics != "keep":
        tree["physics"] = physics
    path.write_text(json.dumps(tree, indent=1) + "\n")
    return dest


def test_a_new_run_records_its_resolved_physics(run2: Path) -> None:
    rec = json.loads((run2 / "config.json").read_text())["physics"]
    assert rec["model_sha256"] == hashlib.sha256(MODEL_PATH.read_bytes()).hexdigest()
    assert rec["timestep"] > 0 and rec["iterations"] >= 1 and rec["ls_iterations"] >= 1
    assert rec["solver"].startswith("mjSOL_")
    # the record is not a setting: the stored config still parses
    assert runfolder.load_config(run2).generations == 2
    other = C.load_config([*SMOKE, "sim.timestep=0.002"]).sim
    diff = runfolder.physics_mismatch(rec, runfolder.physics_record(other))
    assert diff == [f"timestep: {rec['timestep']} -> 0.002"]


def test_changed_physics_refuses_resume_and_warns_the_report(
    run2: Path, tmp_path: Path, capsys
) -> None:
    rec = json.loads((run2 / "config.json").read_text())["physics"]
    out = _copy(run2, tmp_path / "run", {**rec, "model_sha256": "0" * 64, "timestep": 0.005})
    before = sorted(p.name for p in (out / "checkpoints").iterdir())
    assert _main(f"resume={out}", "generations=3") == train.EXIT_BAD_SETTINGS
    err = capsys.readouterr().err
    assert "physics differs" in err and f"timestep: 0.005 -> {rec['timestep']}" in err
    assert "model_sha256: 000" in err
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == before  # nothing started
    run = load_run(out)
    assert run.physics_note is not None and "timestep" in run.physics_note
    assert "physics differs" in capsys.readouterr().err


def test_old_folder_without_a_record_resumes_with_a_warning(
    run2: Path, tmp_path: Path, capsys, monkeypatch
) -> None:
    out = _copy(run2, tmp_path / "run", physics=None)

    def no_init(*a, **k):
        raise AssertionError("a resume from a checkpoint redoes no generation 0")

    # nothing recomputes generation 0 (the feasibility redraws run the physics)
    monkeypatch.setattr(evolve, "jit_init", no_init)
    assert _main(f"resume={out}", "generations=3") == train.EXIT_FINISHED
    captured = capsys.readouterr()
    assert "physics was not recorded" in captured.err and "resuming at generation 2" in captured.out
    # the lack of a record is kept: today's physics is no record of generations 0 and 1
    assert "physics" not in json.loads((out / "config.json").read_text())
    assert json.loads((out / "summary.json").read_text())["generations"] == 3


@pytest.mark.parametrize(
    "folder",
    [
        "experiments/results/flat_cpu64",
        "experiments/results/flat_h200_issue10/run",
    ],
)
def test_committed_runs_load_with_a_warning(folder: str, capsys) -> None:
    run = load_run(ROOT / folder)
    assert run.solutions and run.metrics and run.generation == run.metrics[-1]["generation"] + 1
    assert "physics was not recorded" in capsys.readouterr().err
    # made before issue 16: replayed and resumed on the robot it evolved on, not today's
    sim = run.cfg.sim
    assert not sim.fixed_arms and sim.sensors_each_substep and sim.ls_iterations == 5
    assert SimConfig().fixed_arms and not SimConfig().sensors_each_substep


def test_the_committed_flat_run_loads_on_the_robot_it_evolved_on(capsys) -> None:
    run = load_run(ROOT / "experiments/results/flat_issue10/run")
    assert run.solutions and run.generation == run.metrics[-1]["generation"] + 1
    assert "physics" not in capsys.readouterr().err  # its physics was recorded, and matches
    sim = run.cfg.sim
    assert sim.fixed_arms and not sim.sensors_each_substep
    physics = json.loads((ROOT / "experiments/results/flat_issue10/run/config.json").read_text())
    assert physics["physics"]["ls_iterations"] == 3  # the model's, as issue 16 set it


# in a fresh process, as a report is: one that saved checkpoints before reads differently
RESTORE = (
    "import sys; from mjxgp import runfolder; f = sys.argv[1]; cfg = runfolder.load_config(f)\n"
    "print('newest', runfolder.restore(f, cfg)[1]['generation'])\n"
    "try:\n    runfolder.restore(f, cfg, 2)\nexcept ValueError as e:\n    print('refused', e)"
)


def test_a_corrupt_checkpoint_says_so_in_one_line(run2: Path, tmp_path: Path) -> None:
    out = _copy(run2, tmp_path / "run")
    for f in (out / "checkpoints" / "2" / "state").rglob("manifest.ocdbt"):
        f.write_bytes(b"garbage")  # every leaf's read then fails, concurrently
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-c", RESTORE, str(out)], env=env, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()  # MJX's notice about its optional Warp backend is dropped
    assert len(lines) == 3 and lines[0].startswith("checkpoint 2: unusable"), lines
    assert lines[1] == "newest 1" and "refused" in lines[2] and "checkpoint 2 unusable" in lines[2]
    for noise in ("Traceback", "Event loop is closed", "absl"):  # orbax's and tensorstore's
        assert noise not in r.stderr, r.stderr


def test_only_the_echoes_of_a_failed_leaf_read_are_dropped() -> None:
    """Under load some of tensorstore's concurrent reads fail after the restore gave up, and
    asyncio logs each as never retrieved: those records are dropped, no other."""
    import logging

    def record(msg: str, exc: Exception | None) -> logging.LogRecord:
        info = (type(exc), exc, None) if exc else None
        return logging.LogRecord("asyncio", logging.ERROR, __file__, 1, msg, (), info)

    lost = ValueError("DATA_LOSS: Error opening \"zarr\" driver [tensorstore_spec='{}']")
    drop = runfolder._drop_lost_read
    assert not drop(record("Task exception was never retrieved\nfuture: <Task>", lost))
    assert drop(record("Task exception was never retrieved", ValueError("mine")))
    assert drop(record("Unclosed client session", lost))
    assert drop(record("Task exception was never retrieved", None))


def test_one_jsonl_reader_skips_cut_lines_and_truncation_keeps_lines(tmp_path: Path) -> None:
    path = tmp_path / "metrics.jsonl"
    good = ['{"generation": 0, "x": 0.1}', '{"generation": 2, "x": NaN}', '{"generation": 1}']
    path.write_text("\n".join([good[0], '{"generation": 1, "x', "[1, 2]", *good[1:]]) + "\n")
    assert [r["generation"] for r in runfolder.read_jsonl(path)] == [0, 2, 1]
    runfolder.truncate_jsonl(path, 2)
    assert path.read_text() == good[0] + "\n" + good[2] + "\n"
    assert runfolder.read_jsonl(tmp_path / "missing.jsonl") == []


def test_compressed_logs_read_as_the_plain_ones(tmp_path: Path) -> None:
    lines = [json.dumps({"generation": g, "run": 0, "controller": 1}) for g in range(3)]
    (tmp_path / "best.jsonl").write_text("\n".join(lines) + "\n")
    before = runfolder.read_jsonl(tmp_path / "best.jsonl")
    assert runfolder.compress_logs(tmp_path) == [tmp_path / "best.jsonl.gz"]  # no metrics.jsonl
    assert not (tmp_path / "best.jsonl").exists()
    for name in ("best.jsonl", "best.jsonl.gz"):
        assert runfolder.jsonl_file(tmp_path / name) == tmp_path / "best.jsonl.gz"
        assert runfolder.read_jsonl(tmp_path / name) == before
    assert runfolder.jsonl_file(tmp_path / "metrics.jsonl") is None
    runfolder.truncate_jsonl(tmp_path / "best.jsonl", 2)  # what a resume does: plain again
    assert (tmp_path / "best.jsonl").read_text() == lines[0] + "\n" + lines[1] + "\n"
    assert not (tmp_path / "best.jsonl.gz").exists()
