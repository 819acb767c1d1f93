"""Champion files and exported controllers (python -m mjxgp.export) against the project's
controller_step: on random inputs, in C, and in closed loop in MuJoCo C."""

from __future__ import annotations

import ctypes
import dataclasses
import importlib.util
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxgp import export, gp, runfolder
from mjxgp.analysis import champion, codegen, live
from mjxgp.analysis.replay import _rhs
from mjxgp.sim.cpg import normalise_sensors
from mjxgp.sim.physics import build_model
from mjxgp.sim.reference import _controller, simulate_stage

# arithmetic only: no libm function, so the export must be bit-identical
ARITHMETIC = (
    "-2.0*(z - 0.1*phidot*t_own) + 0.3*(phi - pi)/(z - 0.2)",
    "-(z - 0.05) * 3.0 + ay - gx*step(phi - pi)",
    "-2.5*(z - 0.4) + 0.9*(phi - pi/2)/(1.5 + t_other) + az",
    "-2.0*(z - 0.8) + (phi - pi)*(phi - pi)*0.05 - gz / (gy - 0.001)",
)


def _module(src: str, path: Path):
    path.write_text(src)
    spec = importlib.util.spec_from_file_location(path.stem, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def champ(smoke_run) -> champion.Champion:
    return champion.from_run(smoke_run, controller=2)


def _with_programs(ch: champion.Champion, texts) -> champion.Champion:
    progs = gp.parse_individual(list(texts), ch.gp, sensors=True)
    return dataclasses.replace(ch, programs=progs, infix=tuple(texts), controller=2)


def test_champion_file_round_trip_and_cli(champ, smoke_run, tmp_path) -> None:
    path = champion.save(champ, tmp_path / "c.json")
    back = champion.load(path)
    assert back.infix == champ.infix and back.sim == champ.sim and back.gp == champ.gp
    assert np.array_equal(back.programs.ops, champ.programs.ops)
    assert np.array_equal(back.programs.consts, champ.programs.consts)
    tree = json.loads(path.read_text())
    assert tree["provenance"]["run_folder"] == str(Path(smoke_run).resolve())
    tree["programs"]["infix"][0] = "z"
    with pytest.raises(ValueError, match="program 0"):
        champion.from_json(tree, "edited")
    out = tmp_path / "cli.json"
    args = [str(smoke_run), "--champion", "run=1", "controller=1", f"out={out}"]
    assert export.main(args) == 0
    one = champion.load(out)
    assert one.controller == 1 and one.provenance["run"] == 1
    assert export.main([str(smoke_run), "--champion", "run=7"]) == 2  # no run 7
    assert export.main([str(tmp_path / "missing"), "--lang", "python"]) == 2
    assert export.main([str(smoke_run), "--lang", "fortran"]) == 2
    assert export.main([str(path), "--lang", "c", "controller=1"]) == 2  # file holds c2


def test_champion_file_carries_the_run_physics(champ, smoke_run, tmp_path, capsys) -> None:
    """A champion says which robot it evolved on: its run's physics record, kept by the file
    and stated in the exported header; a replay warns where today's physics differs."""
    rec = runfolder.recorded_physics(smoke_run)
    assert rec is not None and champ.physics == rec
    assert champion.physics_note(champ, "c.json") == (None, False)
    path = champion.save(champ, tmp_path / "c.json")
    assert json.loads(path.read_text())["physics"] == rec
    assert champion.load_any(path).physics == rec and not capsys.readouterr().err
    header = "\n".join(codegen.header_text(champ, "python"))
    assert rec["model_sha256"] in header and f"timestep {rec['timestep']} s" in header
    tree = json.loads(path.read_text())
    tree["physics"] = {**rec, "timestep": 0.005, "model_sha256": "0" * 64}
    other = tmp_path / "other.json"
    other.write_text(json.dumps(tree))
    note, differs = champion.physics_note(champion.load(other), str(other))
    assert differs and f"timestep: 0.005 -> {rec['timestep']}" in note
    champion.load_any(other)  # what view and export read
    err = capsys.readouterr().err
    assert err.startswith("warning: ") and "physics differs" in err and "model_sha256: 000" in err
    tree["physics"] = "fast"
    other.write_text(json.dumps(tree))
    with pytest.raises(ValueError, match="physics must be a table or null"):
        champion.load(other)


def test_old_champion_file_loads_with_a_note(tmp_path, capsys) -> None:
    """A champion file from before the physics record (and before issue 16) still loads, as
    the servo-held robot it evolved on, with a note that says the physics was not recorded."""
    path = Path(__file__).resolve().parent.parent / "experiments/results/flat_cpu64/champion.json"
    assert "physics" not in json.loads(path.read_text())
    ch = champion.load_any(path)
    assert ch.physics is None and not ch.sim.fixed_arms and ch.sim.sensors_each_substep
    err = capsys.readouterr().err
    assert "physics was not recorded" in err and "champion file, or its run" in err
    assert "not recorded" in "\n".join(codegen.header_text(ch, "c"))
    # the model file is not the one it was written with (the file's own sha256 says so)
    tree = json.loads(path.read_text())
    tree["provenance"]["model_sha256"] = "0" * 64
    (tmp_path / "old.json").write_text(json.dumps(tree))
    note, differs = champion.physics_note(champion.load(tmp_path / "old.json"), "old.json")
    assert "model file is not the one it was written with" in note and not differs


def _ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    ia, ib = (np.asarray(v, np.float32).view(np.int32).astype(np.int64) for v in (a, b))
    ia, ib = (np.where(i < 0, -(i & 0x7FFFFFFF), i) for i in (ia, ib))
    return np.abs(ia - ib)


def test_operators_match_the_interpreter(champ, tmp_path) -> None:
    """Arithmetic and protected division bit for bit (specials too); libm functions within
    the ulps the exported header states."""
    mod = _module(codegen.export_source(champ, "python"), tmp_path / "ops.py")
    rng = np.random.default_rng(0)
    x = rng.normal(0, 1, 3000) * 10.0 ** rng.integers(-8, 8, 3000)
    x = np.concatenate([x, [0.0, -0.0, 1e-7, -1e-7, 1e-38, np.inf, -np.inf, np.nan, 100.0]])
    x = x.astype(np.float32)
    y = np.roll(x, 7)
    ev = jax.jit(lambda f, a, b: f(a, b), static_argnums=0)
    binary = {
        "_add": lambda a, b: a + b,
        "_sub": lambda a, b: a - b,
        "_mul": lambda a, b: a * b,
        "_div": gp.protected_div,
    }
    for name, fn in binary.items():
        want = np.asarray(ev(fn, jnp.asarray(x), jnp.asarray(y)))
        op = getattr(mod, name)
        got = np.array([op(float(a), float(b)) for a, b in zip(x, y, strict=True)], np.float32)
        assert np.array_equal(want, got, equal_nan=True), name
    unary = {
        "_sin": (jnp.sin, 1),
        "_cos": (jnp.cos, 1),
        "_exp": (gp.protected_exp, 1),
        "_sigmoid": (gp.sigmoid, 5),
        "_step": (jnp.sign, 0),
    }
    for name, (fn, bound) in unary.items():
        want = np.asarray(ev(lambda a, b, fn=fn: fn(a), jnp.asarray(x), jnp.asarray(y)))
        got = np.array([getattr(mod, name)(float(a)) for a in x], np.float32)
        assert np.array_equal(np.isnan(want), np.isnan(got)), name
        ok = ~np.isnan(want)
        assert _ulps(want[ok], got[ok]).max() <= bound, name


def _random_cases(n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        z = rng.normal([0.0, 0.0, 0.35, 0.7], 0.4, (2, 4)).astype(np.float32)
        k = int(rng.integers(0, 120))
        raw = np.concatenate([rng.normal(0, 10, 3), rng.normal(0, 2, 3), rng.uniform(0, 0.1, 2)])
        yield z, k, raw.astype(np.float32)


def _project_step(ch, z, k, raw):
    s = jnp.asarray(raw)
    norm = normalise_sensors(s[:3], s[3:6], s[6:], ch.sim.cpg)
    rng = jnp.asarray(live.robot_index(build_model(ch.sim)).leg_range, jnp.float32)
    params = jax.tree.map(jnp.asarray, ch.programs)
    z1, q, bad, _ = _controller(
        _rhs(ch.gp), params, jnp.asarray(z), np.int32(k), norm, rng, ch.sim.cpg
    )
    return np.asarray(z1), np.asarray(q).ravel(), bool(bad)


def _individuals(ch, n: int) -> list[champion.Champion]:
    """n random closed-loop individuals (gp init), as champions of ch's settings."""
    pop = gp.init_population(jax.random.key(11), ch.gp, n, True)  # [n, 4, L]
    ops, consts = np.asarray(pop.ops), np.asarray(pop.consts)
    out = []
    for i in range(n):
        p = gp.Programs(ops[i], consts[i])
        infix = tuple(gp.to_infix(p[j]) for j in range(4))
        out.append(dataclasses.replace(ch, programs=p, infix=infix, controller=2))
    return out


def test_python_export_matches_controller_step(champ, tmp_path) -> None:
    """Random programs and random (z, k, sensors): arithmetic-only programs bit for bit, any
    program within float32 round-off of libm; v_nan and the safe command alike."""
    cases = [(_with_programs(champ, ARITHMETIC), True)]
    cases += [(c, False) for c in _individuals(champ, 12)]
    flags = 0
    for i, (ch, exact) in enumerate(cases):
        mod = _module(codegen.export_source(ch, "python"), tmp_path / f"ind{i}.py")
        for z, k, raw in _random_cases(6, i):
            z1, q, bad = _project_step(ch, z, k, raw)
            ctl = mod.Controller()
            ctl.z = [[float(v) for v in row] for row in z]
            got = np.asarray(ctl.step(k, raw.tolist()), np.float32)
            got_z = np.asarray(ctl.z, np.float32)
            if exact:
                assert np.array_equal(got, q) and np.array_equal(got_z, z1), (i, k)
            else:
                np.testing.assert_allclose(got, q, rtol=1e-5, atol=1e-6)
                np.testing.assert_allclose(got_z, z1, rtol=1e-4, atol=1e-5)
            assert ctl.impossible == bad, (i, k)
            flags += bad
    assert flags > 0  # the v_nan path was exercised


def test_c_export_matches_python_export(champ, tmp_path) -> None:
    cc = shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (cc) on PATH")
    cases = [_with_programs(champ, ARITHMETIC), champ, *_individuals(champ, 4)]
    for i, ch in enumerate(cases):
        c = tmp_path / f"ctl{i}.c"
        c.write_text(codegen.export_source(ch, "c"))
        lib = tmp_path / f"ctl{i}.so"
        flags = ["-std=c99", "-O2", "-Wall", "-Wextra", "-pedantic", "-shared", "-fPIC"]
        p = subprocess.run(
            [cc, *flags, str(c), "-o", str(lib), "-lm"], capture_output=True, text=True
        )
        assert p.returncode == 0 and "warning" not in p.stderr, p.stderr
        so = ctypes.CDLL(str(lib))

        class State(ctypes.Structure):
            _fields_ = [
                ("z", (ctypes.c_float * 4) * 2),
                ("impossible", ctypes.c_int),
                ("v_nan", ctypes.c_int),
            ]

        mod = _module(codegen.export_source(ch, "python"), tmp_path / f"ctl{i}.py")
        for z, k, raw in _random_cases(8, 100 + i):
            st = State()
            so.mjxgp_reset(ctypes.byref(st))
            for leg in range(2):
                for j in range(4):
                    st.z[leg][j] = float(z[leg, j])
            q = (ctypes.c_float * 12)()
            bad = so.mjxgp_step(ctypes.byref(st), ctypes.c_long(k), (ctypes.c_float * 8)(*raw), q)
            ctl = mod.Controller()
            ctl.z = [[float(v) for v in row] for row in z]
            want = np.asarray(ctl.step(k, raw.tolist()), np.float32)
            got = np.frombuffer(q, np.float32)
            if i == 0:
                assert np.array_equal(got, want), k
            else:
                np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
            assert bool(bad) == ctl.impossible


def _closed_loop(ch, step, sc, model=None) -> np.ndarray:
    lv = live.start(model or build_model(ch.sim), sc.terrains[0], ch.sim)
    return np.stack([live.advance(lv, step) for _ in range(round(sc.duration_s / 0.02))])


def test_closed_loop_export_equals_reference_path(champ, tmp_path) -> None:
    """MuJoCo C driven by the exported Python controller against simulate_stage: identical
    for an arithmetic-only individual; within libm round-off for the smoke champion."""
    sc = dataclasses.replace(champ.scenario, duration_s=0.6)
    for ch, exact in ((_with_programs(champ, ARITHMETIC), True), (champ, False)):
        params = jax.tree.map(jnp.asarray, ch.programs)
        ref = simulate_stage(_rhs(ch.gp), params, sc, 0, ch.sim)
        mod = _module(codegen.export_source(ch, "python"), tmp_path / f"loop{exact}.py")
        qpos = _closed_loop(ch, mod.step, sc)
        assert qpos.shape == ref.qpos.shape
        if exact:
            assert np.array_equal(qpos, ref.qpos)
            assert mod._controller.v_nan == ref.invalid
        else:
            np.testing.assert_allclose(qpos, ref.qpos, atol=1e-5)


def test_view_arguments_and_stepping(champ, smoke_run, tmp_path) -> None:
    """The viewer's argument handling, and its stepping (the project's controller on the model
    with the terrain drawn) equals the reference path, without a window."""
    from mjxgp import view

    assert view.main([str(tmp_path / "none")]) == 2
    assert view.main([str(smoke_run), "run=9"]) == 2
    assert view.main([str(smoke_run), "stage=3"]) == 2
    assert view.main([str(smoke_run), "stage=hills"]) == 2
    assert view.main([str(smoke_run), "speed=-1"]) == 2
    assert view.main([str(smoke_run), "colour=red"]) == 2
    assert view.main([]) == 2
    with pytest.MonkeyPatch.context() as mp:  # no display: refused before any window
        mp.delenv("DISPLAY", raising=False)
        mp.delenv("WAYLAND_DISPLAY", raising=False)
        mp.setattr(sys, "platform", "linux")
        assert view.main([str(smoke_run)]) == 2
    assert live.stage_of(champ, "sine") == ("sine", 80.0)
    assert live.stage_of(champ, None) == (champ.scenario.terrains[0], champ.scenario.duration_s)
    sc = dataclasses.replace(champ.scenario, duration_s=0.4)
    ref = simulate_stage(
        _rhs(champ.gp), jax.tree.map(jnp.asarray, champ.programs), sc, 0, champ.sim
    )
    m = live.viewer_model(sc.terrains[0], champ.sim)
    assert m.nq == ref.qpos.shape[1] and m.ngeom > build_model(champ.sim).ngeom
    # the viewer's contacts are the run's, capsule feet or foot boxes
    other = dataclasses.replace(champ.sim, capsule_feet=not champ.sim.capsule_feet)
    assert live.viewer_model(sc.terrains[0], other).npair == build_model(other).npair != m.npair
    qpos = _closed_loop(champ, live.champion_controller(champ), sc, model=m)
    assert np.array_equal(qpos, ref.qpos)
    assert not math.isnan(qpos[-1, 0])
