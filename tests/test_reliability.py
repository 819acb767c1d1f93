"""Nothing lost, whatever the moment of a kill (issue 15): real kills of a smoke-sized run
(fake evaluator) at named points, then a bit-identical finish; refusals of bad folders and
arguments. The kills are ``os._exit`` in a subprocess, through mjxgp.fsio's fault hook."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from mjxgp import config as C
from mjxgp import fsio, report, runfolder, train
from mjxgp.evolve.testing import make_fake_evaluate

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ["exp=smoke"]  # the shapes of tests/test_train.py: the compiled step is shared
# the training command with the fake simulator, for a subprocess
FAKE_MAIN = (
    "import sys; from mjxgp import train; from mjxgp.evolve.testing import make_fake_evaluate; "
    "sys.exit(train.main(sys.argv[1:], make_evaluate=make_fake_evaluate))"
)
TIMING = ("seconds", "evaluations_per_s")  # the only fields two equal runs may differ in


def _main(*args: str) -> int:
    return train.main(list(args), make_evaluate=make_fake_evaluate)


def _killed(point: str, *args: str) -> None:
    """Run the command in a subprocess that ends itself abruptly at ``point``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), fsio.FAULT_ENV: point}
    r = subprocess.run(
        [sys.executable, "-c", FAKE_MAIN, *args],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == fsio.FAULT_EXIT, f"{point} never reached:\n{r.stdout}\n{r.stderr}"


@pytest.fixture(scope="module")
def full_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("full") / "run"
    assert _main(*SMOKE, f"out={out}", "generations=3") == 0
    return out


def _records(path: Path) -> list[dict]:
    """Every line must parse: a kill never leaves a cut line."""
    recs = [json.loads(line) for line in path.read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in TIMING} for r in recs]


def _tensorboard_view(logdir: Path) -> dict[str, list[tuple[int, float]]]:
    """The scalars as TensorBoard shows them: files in name order, and a SessionLog START at
    step s (the purge step) hides the earlier events at steps >= s."""
    import struct

    from tensorboardX.proto import event_pb2

    shown: dict[str, list[tuple[int, float]]] = {}
    for f in sorted(logdir.glob("events.out.tfevents.*")):
        data, pos = f.read_bytes(), 0
        while pos < len(data):
            (n,) = struct.unpack("<Q", data[pos : pos + 8])
            ev = event_pb2.Event.FromString(data[pos + 12 : pos + 12 + n])
            pos += 12 + n + 4
            if ev.HasField("session_log") and ev.session_log.status == ev.session_log.START:
                shown = {t: [(s, v) for s, v in sv if s < ev.step] for t, sv in shown.items()}
            for v in ev.summary.value:
                shown.setdefault(v.tag, []).append((ev.step, v.simple_value))
    return shown


def test_kills_at_any_point_then_a_bit_identical_finish(
    full_run: Path, tmp_path: Path, monkeypatch
) -> None:
    out = tmp_path / "run"
    # 1. interrupted right after generation 0's logs, before any checkpoint: a resume then
    # starts again from generation 0 and must not log it twice (TensorBoard included)
    real_fault = fsio.fault

    def interrupt(point: str) -> None:
        if point == "log:0":
            raise KeyboardInterrupt
        real_fault(point)

    monkeypatch.setattr(fsio, "fault", interrupt)
    assert _main(*SMOKE, f"out={out}", "generations=2") == 130
    monkeypatch.setattr(fsio, "fault", real_fault)
    assert not list((out / "checkpoints").iterdir()) and _records(out / "metrics.jsonl")

    # 2. killed while orbax writes checkpoint 2 in the background (the resume restarts at 0)
    _killed("save:2", f"resume={out}")
    assert json.loads((out / "config.json").read_text())["generations"] == 2
    assert "1" in os.listdir(out / "checkpoints")

    # 3. killed half-way through writing config.json (generations 2 -> 3): the old one stays
    _killed("write:config.json", f"resume={out}", "generations=3")
    assert json.loads((out / "config.json").read_text())["generations"] == 2
    assert any(fsio.is_temporary(p.name) for p in out.iterdir())  # the kill was mid-write

    # 4. killed half-way through the cut-back of metrics.jsonl: the whole old file stays
    before = (out / "metrics.jsonl").read_text()
    _killed("write:metrics.jsonl", f"resume={out}", "generations=3")
    assert json.loads((out / "config.json").read_text())["generations"] == 3
    assert (out / "metrics.jsonl").read_text() == before

    # 5. the finish equals the uninterrupted run, bit for bit
    assert _main(f"resume={out}") == 0
    assert not any(fsio.is_temporary(p.name) for p in out.iterdir())
    cfg = C.load_config([f"resume={out}"])
    a, b = runfolder.restore(out, cfg), runfolder.restore(full_run, cfg)
    assert a is not None and b is not None
    assert a[1]["generation"] == 3 and a[1]["digest"] == b[1]["digest"]
    assert (out / "best.jsonl").read_text() == (full_run / "best.jsonl").read_text()
    assert _records(out / "metrics.jsonl") == _records(full_run / "metrics.jsonl")
    sa, sb = (json.loads((f / "summary.json").read_text()) for f in (out, full_run))
    assert sa["best"] == sb["best"] and sa["finished"]
    for d in sorted((full_run / "tb").iterdir()):
        got, want = _tensorboard_view(out / "tb" / d.name), _tensorboard_view(d)
        assert [s for s, _ in got["best_fitness"]] == [0, 1, 2]  # each generation once
        for tag in set(want) - {"evaluations_per_s"}:
            assert got[tag] == want[tag], tag


def test_resume_of_a_damaged_config_names_the_file(full_run: Path, tmp_path: Path, capsys):
    path = tmp_path / "config.json"
    for text in ("", "{garbage", "[1, 2]", '{"gp": {"length": 0}}'):
        path.write_text(text)
        assert train.main([f"resume={tmp_path}"], make_evaluate=_no_work) == 2
        err = capsys.readouterr().err.strip()
        assert str(path) in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize(
    "make, named",
    [
        (lambda d: d / "missing", "missing: no such run folder"),
        (lambda d: _file(d / "a_file"), "a_file: a file"),
        (lambda d: _file(d / "run" / "config.json", "{garbage").parent, "config.json: not JSON"),
        (lambda d: _file(d / "run" / "config.json", "").parent, "config.json: empty"),
    ],
)
def test_report_refuses_a_bad_folder_in_one_line(tmp_path: Path, capsys, make, named) -> None:
    assert report.main([str(make(tmp_path))]) == 2
    err = capsys.readouterr().err.strip()
    assert named in err and len(err.splitlines()) == 1, err


@pytest.mark.parametrize(
    "arg, named",
    [
        ("checkpoint=abc", "checkpoint"),
        ("checkpoint=-1", "checkpoint"),
        ("replay_s=nan", "replay_s"),
        ("replay_s=0", "replay_s"),
        ("reference=maybe", "reference"),
        ("colour=red", "colour"),
    ],
)
def test_report_refuses_bad_arguments(tmp_path: Path, capsys, arg, named) -> None:
    assert report.main([str(tmp_path), arg]) == 2
    err = capsys.readouterr().err
    assert named in err and "Traceback" not in err


def test_report_out_must_be_a_folder(tmp_path: Path, capsys) -> None:
    f = _file(tmp_path / "f")
    assert report.main([str(tmp_path), f"out={f}"]) == 2
    assert "out:" in capsys.readouterr().err


def _file(path: Path, text: str = "x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_atomic_write_keeps_the_old_file_on_error(tmp_path: Path, monkeypatch) -> None:
    path = tmp_path / "f.json"
    fsio.atomic_write_text(path, "old")

    def boom(point: str) -> None:
        raise RuntimeError(point)

    monkeypatch.setattr(fsio, "fault", boom)
    with pytest.raises(RuntimeError, match="write:f.json"):
        fsio.atomic_write_text(path, "new" * 1000)
    assert path.read_text() == "old" and os.listdir(tmp_path) == ["f.json"]
    monkeypatch.undo()
    with pytest.raises(FileExistsError):
        fsio.atomic_write_text(path, "new", replace=False)
    assert path.read_text() == "old"


def _no_work(cfg):
    raise AssertionError("no work may start for a bad command")
