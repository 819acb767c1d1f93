"""Batch-cluster workflow with the fake evaluator: wall-clock budget and exit codes, run
archives (pack, resume from one, refuse bad ones) and the persistent compilation cache."""

from __future__ import annotations

import io
import json
import os
import shutil
import subprocess
import sys
import tarfile
from pathlib import Path

import pytest

from mjxgp import archive, runfolder, train
from mjxgp import config as C
from mjxgp.config import ConfigError
from mjxgp.evolve.testing import make_fake_evaluate

ROOT = Path(__file__).resolve().parent.parent
SMOKE = ["exp=smoke"]  # the shapes of tests/test_train.py: the compiled step is shared
TINY = "budget_s=1e-6"  # smaller than any generation


def _main(*args: str) -> int:
    return train.main(list(args), make_evaluate=make_fake_evaluate)


def _steps(folder: Path) -> list[str]:
    return sorted(p.name for p in (folder / "checkpoints").iterdir())


def _latest(folder: Path) -> tuple[dict, dict]:
    """(tree, meta) of the newest checkpoint, restored and digest-checked like a resume."""
    cfg = C.load_config([f"resume={folder}"])
    got = runfolder.restore(folder, cfg)
    assert got is not None
    return got


def _summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


@pytest.fixture(scope="module")
def full_run(tmp_path_factory) -> Path:
    """An uninterrupted 3-generation run: what every interrupted one must end equal to."""
    out = tmp_path_factory.mktemp("full") / "run"
    assert _main(*SMOKE, f"out={out}", "generations=3") == 0
    return out


def _assert_same_run(a: Path, b: Path) -> None:
    ta, ma = _latest(a)
    tb, mb = _latest(b)
    assert ma["generation"] == mb["generation"] and ma["digest"] == mb["digest"]
    assert runfolder.state_digest(ta) == runfolder.state_digest(tb)
    assert (a / "best.jsonl").read_text() == (b / "best.jsonl").read_text()
    assert _summary(a)["best"] == _summary(b)["best"]


# --------------------------------------------------------------------------------------------
# Budget
# --------------------------------------------------------------------------------------------


def test_budget_rule() -> None:
    assert not train.budget_stop(None, 1e9, [1.0])
    assert not train.budget_stop(1.0, 5.0, [])  # a first generation always runs
    assert train.budget_stop(10.0, 8.0, [1.0, 3.0])  # 8 + 3 > 10
    assert not train.budget_stop(10.0, 7.0, [1.0, 3.0])  # 7 + 3 = 10 still fits
    # the slowest of the last 3 generations, not of all
    assert not train.budget_stop(10.0, 7.0, [9.0, 1.0, 2.0, 3.0])
    assert train.budget_stop(10.0, 7.0, [1.0, 4.0, 2.0, 3.0])


def test_budget_stops_with_checkpoint_and_resumes_exactly(full_run: Path, tmp_path: Path, capsys):
    out = tmp_path / "run"
    # checkpoint_every beyond the run: the stop itself must write the checkpoint
    assert _main(*SMOKE, f"out={out}", "generations=3", "checkpoint_every=5", TINY) == 75
    text = capsys.readouterr().out
    assert "budget_s=1e-06" in text and f"resume={out}" in text and "75" in text
    assert _steps(out) == ["1"]
    assert _summary(out)["finished"] is False and _summary(out)["generations"] == 1
    stored = json.loads((out / "config.json").read_text())
    assert stored["budget_s"] is None  # a setting of that command, not of the run

    codes = []
    while not codes or codes[-1] == 75:
        codes.append(_main(f"resume={out}", TINY))
        assert len(codes) <= 3
    assert codes == [75, 0]  # one generation per command
    assert _summary(out)["finished"] is True
    _assert_same_run(out, full_run)


def test_generous_budget_finishes(full_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert _main(*SMOKE, f"out={out}", "generations=3", "budget_s=3600") == 0
    assert _steps(out) == ["1", "2", "3"] and _summary(out)["finished"] is True
    _assert_same_run(out, full_run)


@pytest.mark.parametrize("value", ["0", "-5", "nan", "inf", "soon"])
def test_bad_budget_names_the_key(value: str) -> None:
    with pytest.raises(ConfigError, match="budget_s"):
        C.load_config([*SMOKE, f"budget_s={value}"])


def test_command_settings_on_resume(full_run: Path, tmp_path: Path) -> None:
    cfg = C.load_config([f"resume={full_run}", "budget_s=60", f"jax_cache_dir={tmp_path}"])
    assert cfg.budget_s == 60.0 and cfg.jax_cache_dir == str(tmp_path)
    assert C.load_config([f"resume={full_run}"]).budget_s is None
    with pytest.raises(ConfigError, match="out"):  # a folder resumes in place
        C.load_config([f"resume={full_run}", f"out={tmp_path / 'elsewhere'}"])
    not_dir = tmp_path / "file"
    not_dir.write_text("x")
    with pytest.raises(ConfigError, match="jax_cache_dir"):
        C.load_config([*SMOKE, f"jax_cache_dir={not_dir}"])


# --------------------------------------------------------------------------------------------
# Archives
# --------------------------------------------------------------------------------------------


def test_pack_then_resume_from_archive(full_run: Path, tmp_path: Path, capsys) -> None:
    part = tmp_path / "part"
    assert _main(*SMOKE, f"out={part}", "generations=3", TINY) == 75
    arc = archive.pack(part)
    assert arc == tmp_path / "part.tar.gz" and arc.is_file()
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]
    with pytest.raises(archive.ArchiveError, match="exists"):
        archive.pack(part)  # never overwrites
    capsys.readouterr()

    # the default folder (beside the archive) is the original one: refused, untouched
    assert _main(f"resume={arc}") == 2
    assert "exists" in capsys.readouterr().err and _steps(part) == ["1"]

    moved = tmp_path / "elsewhere" / "run"
    assert _main(f"resume={arc}", f"out={moved}", "budget_s=3600") == 0
    _assert_same_run(moved, full_run)
    assert json.loads((moved / "config.json").read_text())["out"] == str(moved)
    assert _steps(part) == ["1"]  # the source folder is not touched

    # without out=: beside the archive
    lone = tmp_path / "lone"
    lone.mkdir()
    arc2 = lone / "job7.tar.gz"
    arc2.write_bytes(arc.read_bytes())
    assert _main(f"resume={arc2}") == 0
    _assert_same_run(lone / "job7", full_run)


def test_pack_through_a_link_packs_the_folder(full_run: Path, tmp_path: Path) -> None:
    # runs/<exp>/latest is a link: its archive holds the folder it names, which unpacks
    runs = tmp_path / "runs"
    shutil.copytree(full_run, runs / "20260101-000000")
    (runs / "latest").symlink_to("20260101-000000")
    arc = archive.pack(runs / "latest")
    assert arc == runs / "20260101-000000.tar.gz"
    with tarfile.open(arc) as tar:
        assert not any(m.issym() or m.islnk() for m in tar.getmembers())
    back = archive.unpack(arc, tmp_path / "back")
    assert (back / "config.json").read_text() == (full_run / "config.json").read_text()


def test_out_none_on_an_archive_means_beside_it(full_run: Path, tmp_path: Path) -> None:
    arc = archive.pack(full_run, tmp_path / "job7.tar.gz")
    for out in ("out=none", "out="):
        assert C.load_config([f"resume={arc}", out]).out == str(tmp_path / "job7")


def test_archive_cli(full_run: Path, tmp_path: Path, capsys) -> None:
    dest = tmp_path / "x.tar.gz"
    assert archive.main([str(full_run), f"out={dest}"]) == 0
    assert capsys.readouterr().out.strip() == str(dest)
    assert archive.main([str(full_run), f"out={dest}"]) == 2
    assert str(dest) in capsys.readouterr().err
    assert archive.main([str(dest), f"out={tmp_path / 'back'}"]) == 0
    assert (tmp_path / "back" / "config.json").read_text() == (full_run / "config.json").read_text()
    assert archive.main([str(tmp_path / "nothing")]) == 2
    assert "nothing" in capsys.readouterr().err
    assert archive.main([str(tmp_path)]) == 2  # a folder without config.json
    assert "not a run folder" in capsys.readouterr().err
    r = subprocess.run(
        [sys.executable, "-m", "mjxgp.archive", "--help"],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    assert r.returncode == 0 and "mjxgp.archive" in r.stdout


def test_pack_cut_short_leaves_no_archive(full_run: Path, tmp_path: Path, monkeypatch) -> None:
    real_add, calls = tarfile.TarFile.add, []

    def killed(self, *a, **k):
        calls.append(1)
        if len(calls) == 5:  # a kill in the middle of writing
            raise KeyboardInterrupt
        return real_add(self, *a, **k)

    monkeypatch.setattr(tarfile.TarFile, "add", killed)
    dest = tmp_path / "run.tar.gz"
    with pytest.raises(KeyboardInterrupt):
        archive.pack(full_run, dest)
    assert list(tmp_path.iterdir()) == []


def _info(name: str, kind: bytes = tarfile.REGTYPE, link: str = "", size: int = 0):
    info = tarfile.TarInfo(name)
    info.type, info.linkname, info.size = kind, link, size
    return info


def _bad_archive(path: Path, config: bytes, bad: tarfile.TarInfo) -> Path:
    with tarfile.open(path, "w:gz") as tar:
        tar.addfile(_info("run", tarfile.DIRTYPE))
        tar.addfile(_info("run/config.json", size=len(config)), io.BytesIO(config))
        payload = b"evil" if bad.isfile() else None
        if payload:
            bad.size = len(payload)
        tar.addfile(bad, io.BytesIO(payload) if payload else None)
    return path


@pytest.mark.parametrize(
    "bad, problem",
    [
        (_info("run/../../escaped.txt"), "'..'"),
        (_info("/tmp/mjxgp-absolute.txt"), "absolute"),
        (_info("run/link", tarfile.SYMTYPE, "/etc/passwd"), "link"),
        (_info("run/hard", tarfile.LNKTYPE, "run/config.json"), "link"),
        (_info("run/tty", tarfile.CHRTYPE), "device"),
        (_info("run/pipe", tarfile.FIFOTYPE), "device"),
        (_info("other/x.txt"), "one top folder"),
    ],
)
def test_unsafe_archive_is_refused(full_run: Path, tmp_path: Path, capsys, bad, problem) -> None:
    config = (full_run / "config.json").read_bytes()
    (tmp_path / "a").mkdir()
    arc = _bad_archive(tmp_path / "a" / "bad.tar.gz", config, bad)
    assert _main(f"resume={arc}") == 2
    err = capsys.readouterr().err
    assert str(arc) in err and problem in err
    if problem != "one top folder":
        assert repr(bad.name) in err  # names the member
    with pytest.raises(archive.ArchiveError, match=problem.replace("(", r"\(")):
        archive.unpack(arc, tmp_path / "a" / "out")
    assert sorted(p.name for p in (tmp_path / "a").iterdir()) == ["bad.tar.gz"]
    assert not (tmp_path / "escaped.txt").exists()


def test_missing_or_corrupt_archive_is_refused(full_run: Path, tmp_path: Path, capsys) -> None:
    missing = tmp_path / "missing.tar.gz"
    assert _main(f"resume={missing}") == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "not found" in err and "Traceback" not in err

    garbage = tmp_path / "garbage.tar.gz"
    garbage.write_bytes(b"this is not gzip at all" * 10)
    assert _main(f"resume={garbage}") == 2
    err = capsys.readouterr().err
    assert str(garbage) in err and "not a readable" in err

    good = archive.pack(full_run, tmp_path / "good.tar.gz")
    cut = tmp_path / "cut.tar.gz"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size // 2])  # a transfer cut short
    assert _main(f"resume={cut}") == 2
    err = capsys.readouterr().err
    assert str(cut) in err and ("damaged" in err or "not a readable" in err)
    with pytest.raises(archive.ArchiveError, match="cut"):
        archive.unpack(cut, tmp_path / "never")
    assert not (tmp_path / "never").exists() and not (tmp_path / "cut").exists()


# --------------------------------------------------------------------------------------------
# Compilation cache
# --------------------------------------------------------------------------------------------


def test_compilation_cache_is_wired(tmp_path: Path, monkeypatch) -> None:
    """main hands jax_cache_dir to use_compilation_cache before the run compiles anything ..."""
    events: list[object] = []
    real_run = train.run

    def run(*a, **k):
        events.append("run")
        return real_run(*a, **k)

    monkeypatch.setattr(train, "use_compilation_cache", lambda folder: events.append(folder))
    monkeypatch.setattr(train, "run", run)
    cache = tmp_path / "cache"
    assert _main(*SMOKE, f"out={tmp_path / 'run'}", "generations=1", f"jax_cache_dir={cache}") == 0
    assert events == [str(cache), "run"]


def test_compilation_cache_is_written(tmp_path: Path) -> None:
    """... which makes JAX write compiled programs there (in a fresh process: the cache is
    process-wide and set once)."""
    cache = tmp_path / "cache"
    code = (
        "import jax; from mjxgp import train;"
        f"train.use_compilation_cache({str(cache)!r});"
        "jax.jit(lambda x: x * 2 + 1)(jax.numpy.ones(3)).block_until_ready()"
    )
    env = {
        **os.environ,
        "PYTHONPATH": str(ROOT),
        "JAX_PLATFORMS": "cpu",
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",  # cache even a quick compile
    }
    r = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, env=env
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert cache.is_dir() and any(cache.iterdir())
