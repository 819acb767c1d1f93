"""TrainConfig: experiment files, key=value overrides, validation and --help."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from mjxgp import config as C
from mjxgp.config import ConfigError, TrainConfig

ROOT = Path(__file__).resolve().parent.parent


def test_defaults_are_the_papers_values() -> None:
    cfg = TrainConfig()
    assert cfg.population == 500 and cfg.generations == 100 and cfg.n_seeds == 10
    assert cfg.gp.tournament_size == 10 and cfg.gp.max_depth == 25
    assert cfg.gp.p_crossover == 0.8 and cfg.gp.p_mutation == 0.3
    assert cfg.scenario.c_nan == 10.0
    hash(cfg)  # static jit argument


@pytest.mark.parametrize(
    "exp, runs, terrains, duration, c_fall, max_fwd",
    [
        ("flat", 4, ("flat",), 30.0, 1.0, None),
        ("slope_up", 2, ("up",), 40.0, 0.2, None),
        ("slope_down", 2, ("down",), 40.0, 0.2, None),
        ("updown", 3, ("up", "down"), 40.0, 0.2, 0.8),
    ],
)
def test_paper_experiments(exp, runs, terrains, duration, c_fall, max_fwd) -> None:
    cfg = C.load_config([f"exp={exp}"])
    assert cfg.exp == exp and cfg.runs == runs and cfg.controllers == (1, 2)
    sc = cfg.scenario
    assert (sc.terrains, sc.duration_s, sc.c_fall, sc.max_forward_m) == (
        terrains,
        duration,
        c_fall,
        max_fwd,
    )
    assert sc.c_nan == 10.0 and cfg.population == 500 and cfg.generations == 100
    assert cfg.gp.tournament_size == 10 and cfg.n_seeds == 10


@pytest.mark.parametrize("exp", ["flat", "slope_up", "slope_down", "updown"])
def test_paper_experiments_use_the_one_scenario_definition(exp: str) -> None:
    from mjxgp.sim import SCENARIOS

    assert C.load_config([f"exp={exp}"]).scenario == SCENARIOS[exp]
    # a command-line setting still overrides one field of the named scenario
    cfg = C.load_config([f"exp={exp}", "scenario.c_fall=0.5"])
    assert cfg.scenario.c_fall == 0.5 and cfg.scenario.terrains == SCENARIOS[exp].terrains


def test_unknown_scenario_name_in_an_experiment_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('scenario = "flatt"\nruns = 1\n')
    with pytest.raises(ConfigError, match=r"scenario: unknown 'flatt'; choices: flat"):
        C.load_config([f"exp={bad}"])


@pytest.mark.parametrize(
    "text, named",
    [
        (b"[gp]\nlenght = 64\n", "gp.lenght"),
        (b"population = 8.0\n", "population"),
        (b'resume = "/elsewhere"\n', "resume"),  # a command's setting, not a file's
        (b"\xff\xfe runs = 1\n", "unreadable"),
    ],
)
def test_a_bad_experiment_file_is_named(tmp_path: Path, text: bytes, named: str) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_bytes(text)
    with pytest.raises(ConfigError, match=named) as e:
        C.load_config([f"exp={bad}"])
    assert str(bad) in str(e.value)


def test_a_bool_or_float_is_no_controller(tmp_path: Path) -> None:
    for bad in ("[true]", "[1.0]"):  # True == 1 == 1.0 in Python, not in a settings file
        path = tmp_path / "c.toml"
        path.write_text(f"controllers = {bad}\n")
        with pytest.raises(ConfigError, match="controllers"):
            C.load_config([f"exp={path}"])


def test_a_bare_flag_sets_an_optional_bool() -> None:
    from mjxgp import cli, report

    got = cli.parse_overrides(["--training_layout", "video=false"], report.ReportOptions)
    assert got == {"training_layout": "true", "video": "false"}


def test_smoke_experiment_is_tiny() -> None:
    cfg = C.load_config(["exp=smoke"])
    assert 8 <= cfg.population <= 16 and cfg.runs == 2 and cfg.controllers == (1, 2)
    assert cfg.scenario.duration_s <= 2.0 and cfg.generations <= 5


def test_overrides_parse_by_field_type() -> None:
    cfg = C.load_config(
        [
            "exp=flat",
            "population=1000",
            "runs=1",
            "controllers=[2]",
            "seed=7",
            "scenario.duration_s=5",
            "scenario.terrains=[up, 'down']",
            "scenario.max_forward_m=0.8",
            "gp.p_mutation=0.25",
            "overwrite=true",
            "out=somewhere",
        ]
    )
    assert cfg.population == 1000 and cfg.runs == 1 and cfg.controllers == (2,)
    assert cfg.seed == 7 and cfg.scenario.duration_s == 5.0
    assert cfg.scenario.terrains == ("up", "down") and cfg.scenario.max_forward_m == 0.8
    assert cfg.gp.p_mutation == 0.25 and cfg.overwrite is True and cfg.out == "somewhere"
    again = C.load_config(["exp=updown", "scenario.max_forward_m=none"])
    assert again.scenario.max_forward_m is None


def test_nested_sim_settings_are_reachable() -> None:
    keys = C.settings()
    assert "gp.tournament_size" in keys and "scenario.duration_s" in keys
    assert any(k.startswith("sim.") for k in keys)


@pytest.mark.parametrize(
    "args, named",
    [
        (["exp=flat", "populaton=10"], "population"),  # close match suggested
        (["exp=flat", "tournament_size=3"], "gp.tournament_size"),
        (["exp=flat", "runs=two"], "runs"),
        (["exp=flat", "runs=1.5"], "runs"),
        (["exp=flat", "population=5"], "population"),  # below the tournament size
        (["exp=flat", "scenario.duration_s=-1"], "scenario.duration_s"),
        (["exp=flat", "controllers=[3]"], "controllers"),
        (["exp=flat", "controllers=[1,1]"], "controllers"),
        (["exp=flat", "scenario.terrains=[mars]"], "scenario.terrains"),
        (["exp=flat", "scenario.c_fall=-0.5"], "scenario.c_fall"),
        (["exp=flat", "init_invalid_redraws=1"], "init_invalid_redraws"),  # no room for both
        (["exp=flat", "gp.p_crossover=1.5"], "gp.p_crossover"),
        (["exp=flat", "sim.timestep=0.003"], "sim.cpg.control_dt"),
        (["exp=nope"], "exp"),
        (["exp=flat", "overwrite=maybe"], "overwrite"),
        (["exp=flat", "gp"], "key=value"),
        ([], "exp"),
    ],
)
def test_bad_settings_name_the_key(args, named) -> None:
    with pytest.raises(ConfigError, match=named.replace("[", r"\[")):
        C.load_config(args)


def test_unknown_experiment_lists_choices() -> None:
    with pytest.raises(ConfigError) as e:
        C.load_config(["exp=flatt"])
    assert "flat" in str(e.value) and "updown" in str(e.value)


def test_json_round_trip() -> None:
    cfg = C.load_config(["exp=updown", "runs=1", "seed=3"])
    again = C.from_dict(json.loads(json.dumps(C.to_dict(cfg))))
    assert again == cfg


def test_resume_reads_the_folder_config(tmp_path: Path) -> None:
    cfg = C.load_config(["exp=smoke", "seed=5"])
    (tmp_path / "config.json").write_text(json.dumps(C.to_dict(cfg)))
    got = C.load_config([f"resume={tmp_path}", "generations=9"])
    assert got.seed == 5 and got.generations == 9 and got.resume == str(tmp_path)
    with pytest.raises(ConfigError, match="seed"):
        C.load_config([f"resume={tmp_path}", "seed=1"])
    with pytest.raises(ConfigError, match="resume"):
        C.load_config([f"resume={tmp_path / 'missing'}"])


def test_help_lists_every_setting(capsys) -> None:
    from mjxgp import train

    assert train.main(["--help"]) == 0
    text = capsys.readouterr().out
    for key in C.settings():
        assert f"  {key}: " in text
    # the one subprocess check: a fresh interpreter, so MJX's import-time Warp notice would show
    out = subprocess.run(
        [sys.executable, "-m", "mjxgp.train", "--help"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0
    assert "population" in out.stdout and "scenario.duration_s" in out.stdout
    assert "= 500" in out.stdout
    assert "Failed to import" not in out.stdout + out.stderr


# --------------------------------------------------------------------------------------------
# Every numeric setting at its extremes: accepted, or refused naming the key (validation only:
# nothing here builds a folder or compiles)
# --------------------------------------------------------------------------------------------

EXTREMES = ("0", "-3", "nan", "inf", "-inf", "1e30", "99999999999")


def _numeric(tp) -> bool:
    import types
    import typing

    args = typing.get_args(tp) if isinstance(tp, types.UnionType) else (tp,)
    return any(a in (int, float) for a in args)


NUMERIC = [k for k, (tp, _, _) in C.settings().items() if _numeric(tp)]


def test_numeric_settings_are_listed() -> None:
    assert {"gp.operator_attempts", "sim.iterations", "budget_s", "generations"} <= set(NUMERIC)


@pytest.mark.parametrize("key", NUMERIC)
def test_extreme_values_are_accepted_or_name_the_key(key: str) -> None:
    for value in EXTREMES:
        try:
            C.load_config(["exp=smoke", f"{key}={value}"])
        except C.ConfigError as e:
            assert key in str(e), f"{key}={value}: {e}"


@pytest.mark.parametrize(
    "setting", ["sim.cpg.ramp_s=1e308", "sim.timestep=1e-320", "sim.cpg.control_dt=1e-320"]
)
def test_overflowing_values_name_the_section(setting: str) -> None:
    with pytest.raises(C.ConfigError, match="sim"):
        C.load_config(["exp=smoke", setting])


def test_a_section_key_with_a_trailing_dot_is_named() -> None:
    from mjxgp import cli

    with pytest.raises(C.ConfigError, match=r"sim\. is a section; set its fields, e\.g\. sim\."):
        cli.apply(TrainConfig(), {"sim.": "1"})


@pytest.mark.parametrize(
    "setting",
    [
        "gp.operator_attempts=0",
        "gp.length=3",  # the seed gaits do not fit
        "gp.erc_max=inf",
        "gp.erc_min=nan",
        "gp.unroll=0",
        "gp.stack_size=0",
        "gp.stack_size=-3",
        "gp.point_mutation_width=inf",
        "gp.point_mutation_width=0",  # uniform(-0, 0) has no width
        "gp.elitism=9",  # above population=8
        "sim.iterations=-1",
        "sim.ls_iterations=0",
        "sim.timestep=inf",
        "sim.fall_tilt_deg=nan",
        "scenario.c_fall=inf",
    ],
)
def test_issue15_values_are_refused(setting: str) -> None:
    key = setting.split("=")[0]
    with pytest.raises(C.ConfigError, match=key.replace(".", r"\.")):
        C.load_config(["exp=smoke", setting])


def test_seed_tokens_pin() -> None:
    """config.SEED_TOKENS is the longest seed program (so gp.length is checked without them)."""
    import numpy as np

    from mjxgp import gp
    from mjxgp.sim.gait import seed_texts

    cfg = gp.GPConfig()
    progs = [gp.parse_individual(list(t), cfg) for t in seed_texts(10)]
    assert max(int((np.asarray(p.ops) != gp.PAD).sum(-1).max()) for p in progs) == C.SEED_TOKENS
    C.load_config(["exp=smoke", f"gp.length={C.SEED_TOKENS}"])  # exactly enough is accepted
