"""Main command with the fake evaluator: outputs, resume exactness, corrupt checkpoints."""

from __future__ import annotations

import json
import os
import shutil
import signal
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp
import pytest

from mjxgp import config as C
from mjxgp import evolve, runfolder, train
from mjxgp.evolve.testing import make_fake_evaluate

# exp=smoke shapes, as in tests/test_evolve.py: the compiled step is shared.
SMOKE = ["exp=smoke"]


def _main(*args: str) -> int:
    return train.main([*SMOKE, *args], make_evaluate=make_fake_evaluate)


def _load_state(folder: Path, step: int | None = None) -> tuple[dict, dict]:
    mngr = ocp.CheckpointManager((folder / "checkpoints").absolute())
    step = mngr.latest_step() if step is None else step
    got = mngr.restore(
        step, args=ocp.args.Composite(state=ocp.args.StandardRestore(), meta=ocp.args.JsonRestore())
    )
    mngr.close()
    return got["state"], dict(got["meta"])


def _assert_same_tree(a: dict, b: dict) -> None:
    la, ta = jax.tree.flatten(a)
    lb, tb = jax.tree.flatten(b)
    assert ta == tb
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.fixture(scope="module")
def full_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("full") / "run"
    assert _main(f"out={out}", "generations=3") == 0
    return out


def test_outputs_exist_and_load(full_run: Path) -> None:
    cfg = runfolder.load_config(full_run)
    assert cfg.generations == 3 and cfg.out == str(full_run)
    tree, meta = _load_state(full_run)
    assert meta["generation"] == 3 and meta["digest"] == runfolder.state_digest(tree)
    assert np.asarray(tree["generation"]) == 3
    assert tree["programs"]["ops"].shape == (2, 2, 8, 4, cfg.gp.length)

    best = [json.loads(line) for line in (full_run / "best.jsonl").read_text().splitlines()]
    assert len(best) == 3 * 2 * 2  # generations x runs x controllers
    assert {b["generation"] for b in best} == {0, 1, 2}
    assert len(best[0]["infix"]) == 4 and len(best[0]["ops"]) == 4
    metrics = (full_run / "metrics.jsonl").read_text().splitlines()
    assert len(metrics) == 12 and "nan_rate" in json.loads(metrics[0])
    first, later = json.loads(metrics[0]), json.loads(metrics[-1])
    # generation 0 says how feasible it was made; every generation what the limits rejected
    assert 0 <= first["init_feasible_before"] <= first["init_feasible"] <= 1
    assert first["init_rounds"] >= 0 and "init_feasible" not in later
    assert 0 <= first["init_invalid"] <= first["init_invalid_before"] <= 1
    assert 0 <= later["variation_crossover_length_first"] <= 1

    summary = json.loads((full_run / "summary.json").read_text())
    assert summary["generations"] == 3 and len(summary["best"]) == 4
    top = max(b["fitness"] for b in best if b["run"] == 0 and b["controller"] == 1)
    s01 = next(s for s in summary["best"] if s["run"] == 0 and s["controller"] == 1)
    assert s01["fitness"] == top

    events = sorted((full_run / "tb").glob("run*_c*/events.out.tfevents.*"))
    assert len(events) == 4
    scalars = _read_scalars(events[0])
    for tag in ("best_fitness", "mean_fitness", "median_fitness", "best_forward_m"):
        assert [step for step, _ in scalars[tag]] == [0, 1, 2]
    for tag in ("best_lateral_m", "fall_rate", "nan_rate", "mean_program_length"):
        assert tag in scalars
    assert "evaluations_per_s" in scalars


def _read_scalars(path: Path) -> dict[str, list[tuple[int, float]]]:
    """Scalars of a TFRecord event file (tensorboardX's protos; tensorboard is not installed)."""
    import struct

    from tensorboardX.proto import event_pb2

    data, pos, out = path.read_bytes(), 0, {}
    while pos < len(data):
        (n,) = struct.unpack("<Q", data[pos : pos + 8])
        ev = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + n])
        pos += 12 + n + 4
        for v in ev.summary.value:
            out.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return out


def test_resume_equals_uninterrupted(full_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert _main(f"out={out}", "generations=1") == 0
    # a kept folder's logs may be gzip copies (runfolder.compress_logs): the resume unpacks them
    assert [p.name for p in runfolder.compress_logs(out)] == ["best.jsonl.gz", "metrics.jsonl.gz"]
    assert train.main([f"resume={out}", "generations=3"], make_evaluate=make_fake_evaluate) == 0
    assert not list(out.glob("*.gz"))
    _assert_same_tree(_load_state(out)[0], _load_state(full_run)[0])
    a = (out / "best.jsonl").read_text()
    assert a == (full_run / "best.jsonl").read_text()
    sa = json.loads((out / "summary.json").read_text())["best"]
    sb = json.loads((full_run / "summary.json").read_text())["best"]
    assert sa == sb


def test_interrupt_then_resume(full_run: Path, tmp_path: Path, monkeypatch) -> None:
    out = tmp_path / "run"
    real_step = evolve.jit_step
    calls = []

    def interrupted(*a, **k):
        calls.append(1)
        if len(calls) == 2:  # Ctrl-C while generation 1 is in flight
            raise KeyboardInterrupt
        return real_step(*a, **k)

    monkeypatch.setattr(evolve, "jit_step", interrupted)
    monkeypatch.setattr(evolve.core, "jit_step", interrupted)  # generation 0's steps

    def own(signum, frame):  # an in-process caller's own handler, back after the call
        raise AssertionError("not called")

    before = signal.signal(signal.SIGTERM, own)
    try:
        assert _main(f"out={out}", "generations=3") == 130
        assert signal.getsignal(signal.SIGTERM) is own
    finally:
        signal.signal(signal.SIGTERM, before)
    monkeypatch.setattr(evolve, "jit_step", real_step)
    monkeypatch.setattr(evolve.core, "jit_step", real_step)
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["1"]
    assert train.main([f"resume={out}"], make_evaluate=make_fake_evaluate) == 0
    _assert_same_tree(_load_state(out)[0], _load_state(full_run)[0])
    # generation 1 was logged once, not twice
    assert (out / "best.jsonl").read_text() == (full_run / "best.jsonl").read_text()


def test_an_interrupted_resume_leaves_no_finished_summary(
    full_run: Path, tmp_path: Path, monkeypatch
) -> None:
    out = tmp_path / "run"
    assert _main(f"out={out}", "generations=2") == 0
    assert json.loads((out / "summary.json").read_text())["finished"] is True

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(evolve, "jit_step", interrupted)
    assert train.main([f"resume={out}", "generations=3"], make_evaluate=make_fake_evaluate) == 130
    summary = json.loads((out / "summary.json").read_text())
    assert summary["finished"] is False and summary["generations"] == 2


def test_corrupt_last_checkpoint_falls_back(full_run: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "run"
    shutil.copytree(full_run, out)
    # a finalized but damaged checkpoint 3, and an unfinished one from a kill -9 during a save
    for f in (out / "checkpoints" / "3" / "state").rglob("*"):
        if f.is_file() and f.name != "commit_success.txt":
            f.write_bytes(b"garbage")
    (out / "checkpoints" / "4.orbax-checkpoint-tmp-123").mkdir()
    cfg_path = out / "config.json"
    cfg_path.write_text(cfg_path.read_text().replace(str(full_run), str(out)))
    # a reader (analysis) falls back too, but moves and deletes nothing
    cfg = C.load_config([f"resume={out}"])
    _, meta = runfolder.restore(out, cfg)
    assert meta["generation"] == 2
    assert (out / "checkpoints" / "3").exists() and not (out / "corrupt").exists()
    assert train.main([f"resume={out}"], make_evaluate=make_fake_evaluate) == 0
    text = capsys.readouterr().out
    assert "checkpoint 3: unusable" in text and "resuming at generation 2" in text
    assert (out / "corrupt").is_dir()
    _assert_same_tree(_load_state(out)[0], _load_state(full_run)[0])


def test_no_readable_checkpoint_refuses_to_start_over(
    full_run: Path, tmp_path: Path, capsys
) -> None:
    # every checkpoint damaged (say, written by a version this one cannot read): starting at
    # generation 0 would cut the logs of the generations done, so the resume is refused
    out = tmp_path / "run"
    shutil.copytree(full_run, out)
    cfg_path = out / "config.json"
    cfg_path.write_text(cfg_path.read_text().replace(str(full_run), str(out)))
    for f in (out / "checkpoints").rglob("*"):
        if f.is_file() and f.name != "commit_success.txt":
            f.write_bytes(b"garbage")
    logs = {n: (out / n).read_text() for n in ("best.jsonl", "metrics.jsonl")}
    capsys.readouterr()
    assert train.main([f"resume={out}"], make_evaluate=make_fake_evaluate) == 2
    err = capsys.readouterr().err
    assert "resume:" in err and "can be read" in err and "[1, 2, 3]" in err
    assert {n: (out / n).read_text() for n in logs} == logs
    assert runfolder.checkpoint_steps(out) == [1, 2, 3] and not (out / "corrupt").exists()


@pytest.mark.parametrize(
    "args, named",
    [
        (["populaton=8"], "population"),
        (["population=2"], "population"),
        (["controllers=[1,3]"], "controllers"),
        (["scenario.terrains=[moon]"], "scenario.terrains"),
        (["scenario.duration_s=-2"], "scenario.duration_s"),
        (["runs=x"], "runs"),
        (["offspring_redraws=-1"], "offspring_redraws"),
    ],
)
def test_bad_overrides_fail_fast(tmp_path: Path, capsys, args, named) -> None:
    out = tmp_path / "never"
    assert train.main([*SMOKE, f"out={out}", *args], make_evaluate=_no_work) == 2
    assert named in capsys.readouterr().err
    assert not out.exists()


def test_offspring_redraws_are_logged(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert _main(f"out={out}", "generations=2", "offspring_redraws=3") == 0
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2 * 2 * 2
    for row in rows:
        assert 0 <= row["offspring_feasible_before"] <= row["offspring_feasible"] <= 1
        assert 0 <= row["offspring_rounds"] <= 3 and row["offspring_redrawn"] >= 0
    assert any(row["offspring_redrawn"] > 0 for row in rows)
    assert runfolder.load_config(out).offspring_redraws == 3


def test_unknown_exp_fails_fast(tmp_path: Path, capsys) -> None:
    assert train.main(["exp=nope", f"out={tmp_path / 'x'}"], make_evaluate=_no_work) == 2
    err = capsys.readouterr().err
    assert "exp" in err and "flat" in err and not (tmp_path / "x").exists()


def test_existing_folder_is_not_overwritten(full_run: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "taken"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    assert train.main([*SMOKE, f"out={out}"], make_evaluate=_no_work) == 2
    assert "overwrite=true" in capsys.readouterr().err
    assert (out / "keep.txt").read_text() == "mine"
    # overwrite=true replaces only a run folder of this project (it holds the marker)
    assert train.main([*SMOKE, f"out={out}", "overwrite=true"], make_evaluate=_no_work) == 2
    err = capsys.readouterr().err
    assert "not a run folder" in err and str(out) in err
    assert (out / "keep.txt").read_text() == "mine"
    shutil.copytree(full_run, out, dirs_exist_ok=True)  # now a run folder (with its marker)
    assert (out / runfolder.RUN_MARKER).is_file()
    assert _main(f"out={out}", "generations=1", "overwrite=true") == 0
    assert not (out / "keep.txt").exists() and (out / "summary.json").exists()


def test_out_must_be_a_writable_folder(tmp_path: Path, capsys) -> None:
    file = tmp_path / "file"
    file.write_text("x")
    for out in (file, file / "sub"):
        assert train.main([*SMOKE, f"out={out}"], make_evaluate=_no_work) == 2
        assert "out:" in capsys.readouterr().err
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    if not os.access(locked, os.W_OK):  # root writes anywhere: nothing to test then
        assert train.main([*SMOKE, f"out={locked / 'run'}"], make_evaluate=_no_work) == 2
        assert "not writable" in capsys.readouterr().err


def test_resume_with_fewer_generations_is_refused(full_run: Path, capsys) -> None:
    before = (full_run / "config.json").read_text()
    assert train.main([f"resume={full_run}", "generations=2"], make_evaluate=_no_work) == 2
    err = capsys.readouterr().err
    assert "generations" in err and "3" in err
    assert (full_run / "config.json").read_text() == before


def _no_work(cfg):
    raise AssertionError("no work may start for a bad command")
