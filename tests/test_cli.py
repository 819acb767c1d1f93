"""The one command-line layer (mjxgp.cli): help, errors and exit codes of every command."""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from mjxgp import archive, bench, cli, export, report, runfolder, train, view
from mjxgp import config as C
from mjxgp.sim.mjx_quiet import WARP_NOTICE

COMMANDS = (train, bench, report, export, view, archive)


@pytest.mark.parametrize("mod", COMMANDS, ids=lambda m: m.__name__)
def test_help_describes_every_setting(mod, capsys) -> None:
    assert mod.main(["--help"]) == 0
    text = capsys.readouterr().out
    for key, s in cli.settings(mod.main.command.options).items():
        assert s.help, f"{mod.__name__}: {key} has no description"
        assert f"  {key}: " in text
    assert text.startswith(f"usage: {mod.main.command.script} ")


@pytest.mark.parametrize(
    "mod, args, named",
    [
        (train, ["exp=smoke", "gp.dispatch=fast"], "gp.dispatch: 'fast' is not one of"),
        (bench, ["horizon_s=abc"], "horizon_s: expected float"),
        (report, ["{tmp}", "video=maybe"], "video: expected bool"),
        (export, ["{tmp}", "--lang", "fortran"], "lang: 'fortran' is not one of"),
        (view, ["{tmp}", "speed=0"], "speed: must be a positive number"),
        (archive, ["{tmp}", "colour=red"], "unknown setting 'colour'"),
        (report, [], "expected <run folder> first"),
        (report, ["{tmp}/missing"], "missing: no such run folder"),
    ],
)
def test_bad_value_exits_2_naming_the_key(mod, args, named, tmp_path, capsys) -> None:
    argv = [a.format(tmp=tmp_path) for a in args]
    assert mod.main(argv) == cli.EXIT_USAGE
    out = capsys.readouterr()
    assert out.err.startswith("error: ") and named in out.err, out.err
    assert len(out.err.strip().splitlines()) == 1 and not out.out


def test_help_shows_nested_defaults_choices_and_required(capsys) -> None:
    bench.main(["--help"])
    text = capsys.readouterr().out
    assert "  reference.timestep: float | None = 0.001\n" in text  # not SimConfig's none
    assert "  reference.iterations: int | None = 100\n" in text
    assert "(choices: flat, slope_up, slope_down, updown, full_sine)" in text
    train.main(["--help"])
    text = capsys.readouterr().out
    assert "  exp: str required\n" in text
    assert "(choices: select, switch)" in text
    assert "\nsim.robust.*: " in text  # a section heading, with its description


def test_flags_and_spaced_values() -> None:
    got = cli.parse_overrides(
        ["--champion", "--lang", "c", "--out=x.c", "run=2"], export.ExportOptions
    )
    assert got == {"champion": "true", "lang": "c", "out": "x.c", "run": "2"}
    with pytest.raises(cli.ConfigError, match="--out: expected a value"):
        cli.parse_overrides(["--out"], export.ExportOptions)


def test_usage_errors_name_the_file_not_an_errno(tmp_path: Path) -> None:
    with pytest.raises(cli.ConfigError) as e, cli.usage_errors(FileNotFoundError):
        (tmp_path / "nope.json").read_text()
    assert str(e.value) == f"{tmp_path / 'nope.json'}: not found"


def test_warp_notice_filter_keeps_other_output() -> None:
    text = "Failed to import warp: No module named 'warp'\nkeep me\n"
    text += "Failed to import mujoco_warp: No module named 'warp'\n"
    assert WARP_NOTICE.sub("", text) == "keep me\n"
    # a broken Warp install is news, not noise
    assert WARP_NOTICE.sub("", "Failed to import warp: CUDA error\n") != ""


# Commands whose --help imports neither JAX nor MuJoCo (their settings are light; the body
# imports the rest). train's and bench's settings are the gp and sim config dataclasses, whose
# modules import JAX, and report's module is the report builder, so theirs take seconds.
FAST_HELP = ("export", "view", "archive")


@pytest.mark.parametrize("name", FAST_HELP)
def test_help_imports_no_jax(name: str) -> None:
    code = (
        "import sys\n"
        f"from mjxgp import {name}\n"
        f"assert {name}.main(['--help']) == 0\n"
        "print(sorted({m.split('.')[0] for m in sys.modules} & {'jax', 'mujoco', 'numpy'}))\n"
    )
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root)}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.splitlines()[-1] == "[]", f"{name} --help imported {r.stdout.splitlines()[-1]}"


def test_no_warp_notice_from_the_simulation() -> None:
    """Importing the simulation (as every command, test and the notebook does) shows no notice
    about MJX's optional Warp backend."""
    code = "import mjxgp.sim"
    root = Path(__file__).resolve().parent.parent
    env = {**os.environ, "PYTHONPATH": str(root)}
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert r.returncode == 0 and "warp" not in r.stdout + r.stderr, r.stdout + r.stderr


def test_resume_latest_follows_the_link(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    cfg = C.load_config(["exp=smoke", "seed=3"])
    for name in ("a", "b"):  # the newer run moves the link
        folder = C.RUNS_DIR / "smoke" / name
        folder.mkdir(parents=True)
        (folder / "config.json").write_text(json.dumps(C.to_dict(cfg)))
        runfolder.link_latest(folder)
    got = C.load_config(["exp=smoke", "resume=latest", "generations=7"])
    assert got.resume == str(C.RUNS_DIR / "smoke" / "b") and got.generations == 7
    assert got.seed == 3 and got.out == got.resume  # the real folder, not the link
    with pytest.raises(cli.ConfigError, match="resume: latest needs the experiment"):
        C.load_config(["resume=latest"])
    with pytest.raises(cli.ConfigError, match="no run folder runs/flat/latest"):
        C.load_config(["exp=flat", "resume=latest"])


def test_every_config_field_has_help() -> None:
    """Also the fields no command reaches today (every nested config of TrainConfig)."""
    missing = [k for k, s in C.settings().items() if not s.help]
    assert not missing
    assert all(f.metadata.get("help") for f in dataclasses.fields(C.TrainConfig))


def test_entry_points_are_the_commands() -> None:
    root = Path(__file__).resolve().parent.parent
    scripts = tomllib.loads((root / "pyproject.toml").read_text())["project"]["scripts"]
    assert set(scripts) == {m.main.command.script for m in COMMANDS}
    for name, target in scripts.items():
        module, _, func = target.partition(":")
        main = getattr(importlib.import_module(module), func)
        assert main.command.script == name


def test_progress_durations_read_as_minutes_and_hours() -> None:
    from mjxgp.cli import duration

    assert duration(0.4) == "0m00s" and duration(62) == "1m02s"
    assert duration(7509) == "2h05m09s"
    assert duration(float("inf")) == duration(float("nan")) == "?"
