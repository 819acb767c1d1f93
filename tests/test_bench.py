"""The benchmark command's own logic: settings, the run-population loader and the fidelity
check's MuJoCo C path (timings themselves are never asserted)."""

import dataclasses
import json

import jax
import numpy as np
import pytest

from mjxgp import bench, runfolder
from mjxgp.gp import parse_population
from mjxgp.sim import SimConfig
from mjxgp.sim.cpg import CPGConfig


def test_bad_settings_are_named(capsys) -> None:
    assert bench.main(["parts=[mjx,nope]"]) == 2
    assert "parts[1]: 'nope' is not one of 'mjx'" in capsys.readouterr().err
    assert bench.main(["population=0"]) == 2
    cfg = bench.BenchConfig(population_from="/nonexistent/run")
    with pytest.raises(ValueError, match="/nonexistent/run"):  # a one-line error naming it
        bench.population(cfg)
    assert bench.main(["population_from=/nonexistent/run"]) == 2  # before any benchmark
    assert "population_from" in capsys.readouterr().err
    assert bench.main(["population_controller=3"]) == 2
    assert "population_controller: 3 not valid" in capsys.readouterr().err


def test_fidelity_on_a_run_population(smoke_run, tmp_path) -> None:
    """With the reference equal to the simulated setting, MuJoCo C must match itself exactly
    and MJX must agree with it: this checks the state indexing and fall rule of the C path.
    At the smoke run's own settings (its short ramp, so it moves), the MJX side without the
    leg-contact rule, which the C side (mujoco.rollout) cannot see (bench.torso_falls_only)."""
    run = runfolder.load_config(smoke_run)
    sim = run.sim
    assert sim == SimConfig(cpg=CPGConfig(ramp_s=0.5))
    cfg = bench.BenchConfig(
        population=8,
        horizon_s=run.scenario.duration_s,
        parts=("fidelity",),
        population_from=str(smoke_run),
        sim=sim,
        reference=sim,
        gp=run.gp,
        out=str(tmp_path / "b.json"),
    )
    progs = bench.population(cfg)
    assert progs.ops.shape == (8, 4, cfg.gp.length)
    with pytest.raises(ValueError, match="population: 9 > the 8 individuals"):
        bench.population(bench.BenchConfig(population=9, population_from=str(smoke_run)))
    best = bench.population(
        bench.BenchConfig(population=3, population_from=str(smoke_run / "best.jsonl"))
    )
    assert best.ops.shape == (3, 4, cfg.gp.length)
    # controller 2's: every run's best from summary.json (the champions), parsed with the
    # sensor terminals, and the first run's generation bests
    summary = json.loads((smoke_run / "summary.json").read_text())
    texts = [b["infix"] for b in summary["best"] if b["controller"] == 2]
    champs = bench.population(
        bench.BenchConfig(
            population=2,
            population_from=str(smoke_run / "summary.json"),
            population_controller=2,
            gp=run.gp,
        )
    )
    np.testing.assert_array_equal(champs.ops, parse_population(texts, run.gp).ops)
    with pytest.raises(ValueError, match="population: 3 > the 2 individuals"):
        bench.population(
            bench.BenchConfig(
                population=3,
                population_from=str(smoke_run / "summary.json"),
                population_controller=2,
            )
        )
    c2_best = bench.population(
        bench.BenchConfig(
            population=3, population_from=str(smoke_run / "best.jsonl"), population_controller=2
        )
    )
    assert c2_best.ops.shape == (3, 4, cfg.gp.length)

    res = bench.run(cfg)["fidelity"]
    assert res["valid"] >= 1
    assert res["c"]["median_abs_forward_error_m"] == 0.0
    assert res["c"]["same_fall"] == 1.0
    assert res["mjx"]["p90_abs_forward_error_m"] < 0.01
    assert res["mjx"]["same_fall"] == 1.0

    c = bench.c_outcomes(progs, 1.0, sim, cfg.gp)
    assert np.max(np.abs(c["forward"])) > 0.005  # it moved, so the agreement means something


def test_population_of_another_run(smoke_run, tmp_path) -> None:
    """population_run picks the experiment's run (the smoke run has 2), or names what it has;
    a kept run's gzip copy of best.jsonl reads as the file."""
    run = runfolder.load_config(smoke_run)
    rows = [b for b in runfolder.read_jsonl(smoke_run / "best.jsonl") if b["controller"] == 1]
    bests = {r: [b["infix"] for b in rows if b["run"] == r] for r in (0, 1)}
    assert bests[0] != bests[1]  # the two runs evolved apart, so the choice shows
    for r in (0, 1):
        got = bench.population(
            bench.BenchConfig(
                population=2, population_from=str(smoke_run / "best.jsonl"), population_run=r
            )
        )
        np.testing.assert_array_equal(got.ops, parse_population(bests[r][:2], run.gp).ops)
    (tmp_path / "best.jsonl").write_bytes((smoke_run / "best.jsonl").read_bytes())
    runfolder.compress_logs(tmp_path)
    for name in ("best.jsonl", "best.jsonl.gz"):
        got = bench.population(
            bench.BenchConfig(population=2, population_from=str(tmp_path / name), population_run=1)
        )
        np.testing.assert_array_equal(got.ops, parse_population(bests[1][:2], run.gp).ops)
    stored = runfolder.restore(smoke_run, run)[0]["programs"]["ops"]
    got = bench.population(
        bench.BenchConfig(population=8, population_from=str(smoke_run), population_run=1)
    )
    np.testing.assert_array_equal(got.ops, stored[1, 0])
    assert not np.array_equal(got.ops, stored[0, 0])
    with pytest.raises(ValueError, match="population_run: .* holds no run 2; runs: \\[0, 1\\]"):
        bench.population(
            bench.BenchConfig(population_from=str(smoke_run / "best.jsonl"), population_run=2)
        )
    with pytest.raises(ValueError, match="population_run: .* has runs 0 to 1, not 2"):
        bench.population(bench.BenchConfig(population_from=str(smoke_run), population_run=2))
    with pytest.raises(ValueError, match="population_run must be >= 0"):
        bench.BenchConfig(population_run=-1)


def test_offspring_redraws_on_a_run_population(smoke_run, tmp_path) -> None:
    run = runfolder.load_config(smoke_run)
    cfg = bench.BenchConfig(
        population=8,
        horizon_s=run.scenario.duration_s,
        parts=("offspring",),
        offspring_rounds=(0, 3),
        population_from=str(smoke_run),
        sim=run.sim,
        gp=run.gp,
        repeats=1,
        out=str(tmp_path / "b.json"),
    )
    res = bench.run(cfg)
    none, three = res["offspring"]["rows"]
    assert none["offspring_redraws"] == 0 and none["rounds"] == 0 and none["redrawn"] == 0
    assert none["feasible"] == none["feasible_before"]
    # the same first draw; the redraws only add feasible offspring
    assert three["feasible_before"] == none["feasible_before"] <= three["feasible"] <= 1
    assert 0 <= three["rounds"] <= 3 and three["redrawn"] >= 0
    assert three["feasible"] == 1 or three["rounds"] == 3  # it stops only when done or out
    lines = [line for line in bench.table(res).splitlines() if line.startswith("offspring")]
    assert len(lines) == 2 and "redraws 3" in lines[1]


def test_physics_variants_remove_what_issue_10_added() -> None:
    v = bench.physics_variants(SimConfig())
    assert list(v) == ["as_is", "no_pairs", "no_servo", "before"]
    pairs = {k: m.npair for k, m in v.items()}
    # the 8 sole spheres on the floor, and the leg pairs: 28 capsule-capsule with capsule feet
    legs = 28 if SimConfig().capsule_feet else 7
    assert pairs == {"as_is": 8 + legs, "no_pairs": 8, "no_servo": 8 + legs, "before": 8}
    hinge = v["as_is"].jnt_dofadr[v["as_is"].jnt_type == 3]
    for k, m in v.items():
        servo = k in ("as_is", "no_pairs")
        assert np.all(m.dof_frictionloss[hinge] == (0.025 if servo else 0.0))
        assert np.allclose(m.dof_damping[hinge], 0.2019 if servo else 0.1)
        assert m.opt.timestep == 0.004 and m.opt.iterations == 1


def test_transfer_on_a_run_population(smoke_run, tmp_path, capsys) -> None:
    """The transfer part replays a run's generation bests in MuJoCo C, unperturbed and in
    held-out perturbed worlds (here at the run's own settings, so it stays short)."""
    from mjxgp.sim.randomise import RobustConfig

    sim = SimConfig(cpg=CPGConfig(ramp_s=0.5))
    cfg = bench.BenchConfig(
        population=2,
        horizon_s=0.5,
        parts=("transfer",),
        population_from=str(smoke_run / "best.jsonl"),
        sim=sim,
        reference=sim,
        transfer=RobustConfig(enabled=True, k=2, push_at=(0.2, 0.6), push_speed=(0.2, 0.3)),
        out=str(tmp_path / "t.json"),
    )
    res = bench.run(cfg)
    t = res["transfer"]
    assert t["individuals"] == 2 and t["worlds"] == 2
    forward = np.asarray(t["per_individual"]["forward_m"])
    assert forward.shape == (2, 3)  # world 0 unperturbed, then the held-out ones
    assert np.all(forward[:, 1:] != forward[:, :1])  # every held-out world changed the walk
    for name in ("perturbed", "unperturbed"):
        assert 0.0 <= t[name]["walk_rate"] <= 1.0
        assert t[name]["p90_abs_lateral_m"] >= t[name]["median_abs_lateral_m"] >= 0.0
    assert "transfer to MuJoCo C" in bench.table(res)
    # in this process (c_threads=1), a repeated program simulated once, with the pool's
    # figures: the first generation best, another program of the run, the first again
    best = bench.population(cfg)
    run_pop = bench.population(dataclasses.replace(cfg, population_from=str(smoke_run)))
    mixed = jax.tree.map(lambda a, b: np.stack([a[0], b[1], a[0]]), best, run_pop)
    assert not np.array_equal(mixed.ops[0], mixed.ops[1])
    capsys.readouterr()
    again = bench.bench_transfer(dataclasses.replace(cfg, c_threads=1), mixed, 0.5)
    assert again["individuals"] == 3 and again["distinct"] == 2
    shown = [ln for ln in capsys.readouterr().out.splitlines() if " worlds, " in ln]
    assert len(shown) == 6 and shown[-1].startswith("[bench] transfer: 6/6 worlds, ")  # 2 x 3
    assert "ETA 0m00s" in shown[-1]
    again_forward = again["per_individual"]["forward_m"]
    assert again_forward[0] == again_forward[2] == forward[0].tolist()
    other = bench.transfer_worlds(bench.BenchConfig(transfer_seed=2, sim=sim, reference=sim), 0.5)
    assert not np.array_equal(bench.transfer_worlds(cfg, 0.5).friction, other.friction)


def test_population_from_a_run_of_another_cpg_or_v_nan_rule_warns(
    smoke_run, capsys, tmp_path
) -> None:
    # the smoke run ramps over 0.5 s; the defaults over 10 s
    bench.population(bench.BenchConfig(population=2, population_from=str(smoke_run)))
    err = capsys.readouterr().err
    assert "sim.cpg.ramp_s=0.5" in err and "reference.cpg.ramp_s=0.5" in err
    sim = SimConfig(cpg=CPGConfig(ramp_s=0.5))
    cfg = bench.BenchConfig(population=2, population_from=str(smoke_run), sim=sim, reference=sim)
    bench.population(cfg)
    assert "population_from" not in capsys.readouterr().err
    # a run from before v_nan stopped counting after a fall evolved under the old rule
    old = tmp_path / "old"
    old.mkdir()
    tree = json.loads((smoke_run / "config.json").read_text())
    del tree["sim"]["nan_after_end"]
    (old / "config.json").write_text(json.dumps(tree))
    (old / "best.jsonl").write_text((smoke_run / "best.jsonl").read_text())
    bench.population(dataclasses.replace(cfg, population_from=str(old / "best.jsonl")))
    err = capsys.readouterr().err
    assert "sim.nan_after_end=true reference.nan_after_end=true" in err


def test_transfer_drift_is_taken_per_stage(smoke_run, monkeypatch) -> None:
    """On two stages, drifts of opposite sign must not cancel in |lateral| (eq. 8 takes it
    per stage); the worlds' outcomes are made up, so only the bookkeeping runs."""
    sim = SimConfig(cpg=CPGConfig(ramp_s=0.5))
    cfg = bench.BenchConfig(
        population=2, horizon_s=0.5, scenario="updown", parts=("transfer",),
        population_from=str(smoke_run / "best.jsonl"), sim=sim, reference=sim,
    )  # fmt: skip
    drift = {0: 0.1, 1: -0.1}  # stage -> lateral (m)
    monkeypatch.setattr(
        bench, "map_worlds", lambda tasks, *_: [(0.5, drift[t[3]], False) for t in tasks]
    )
    t = bench.bench_transfer(cfg, bench.population(cfg), 0.5)
    per = t["per_individual"]
    np.testing.assert_allclose(per["lateral_m"], 0.0, atol=1e-12)
    np.testing.assert_allclose(per["abs_lateral_m"], 0.1)
    assert t["perturbed"]["median_abs_lateral_m"] == pytest.approx(0.1)
    assert t["perturbed"]["walk_rate"] == 1.0


def test_robust_cost_times_k_worlds_per_individual() -> None:
    """robust_cost builds one evaluation per setting (the paper's path, then each k), counts
    the worlds each returned and tabulates them (a fake evaluator: the part's logic, not MJX,
    which the device script times)."""
    import jax.numpy as jnp

    from mjxgp import speedbench
    from mjxgp.gp import Programs
    from mjxgp.sim.rollout import EvalResult, Worlds

    made = []

    def make(sc, sim, gp):
        made.append(sim.robust)
        k = sim.robust.k

        @jax.jit
        def evaluate(programs, key=None):
            n, s = programs.ops.shape[0], sc.n_stages
            x = jnp.sum(programs.consts, axis=(1, 2))
            per_world = jnp.broadcast_to(x[:, None, None], (n, s, k))
            if key is not None:  # each world its own outcome, as drawn worlds give
                per_world = per_world + jax.random.uniform(key, (n, s, k))
            worlds = Worlds(
                per_world.mean(1),
                per_world,
                per_world,
                per_world > 0,
                jnp.zeros((n, k), bool),
                jnp.zeros(n, jnp.int32),
            )
            fell = per_world[..., 0] > 0
            return EvalResult(
                x,
                per_world[..., 0],
                per_world[..., 0],
                fell,
                jnp.zeros(n, bool),
                None,
                worlds if sim.robust.enabled else None,
            )

        return evaluate

    cfg = bench.BenchConfig(population=3, horizon_s=0.1, robust_ks=(1, 2, 4), repeats=2)
    programs = Programs(jnp.zeros((3, 4, 8), jnp.int32), jnp.ones((3, 4, 8)))
    res = speedbench.bench_robust_cost(cfg, programs, 0.1, make=make)
    assert [(r.enabled, r.k) for r in made] == [(False, 1), (True, 1), (True, 2), (True, 4)]
    rows = {r["setting"]: r for r in res["rows"]}
    assert list(rows) == ["off", "k=1", "k=2", "k=4"]
    assert [r["worlds"] for r in rows.values()] == [3, 3, 6, 12]  # population x stages x k
    assert rows["k=4"]["world_shape"] == [3, 1, 4]
    assert rows["k=1"]["over_k1"] == 1.0 and rows["off"]["over_off"] == 1.0
    assert all(len(r["times_s"]) == 2 and r["median_s"] > 0 for r in rows.values())
    lines = speedbench.tables({"robust_cost": res})
    assert [ln.split()[:2] for ln in lines[2:6]] == [
        ["off", "3"],
        ["k=1", "3"],
        ["k=2", "6"],
        ["k=4", "12"],
    ]
    assert lines[-1].startswith("latency bound (within 1.25x of k=1)")
    # the verdict: the first k past LATENCY_BOUND ends the latency-bound range
    assert speedbench.latency_bound({1: 1.0, 4: 1.1, 8: 1.3, 16: 2.0}) == (4, 8)
    assert speedbench.latency_bound({1: 1.0, 4: 1.5, 8: 1.1}) == (1, 4)
    assert speedbench.latency_bound({1: 1.0, 16: 1.2}) == (16, None)
    assert bench.main(["robust_ks=[0]"]) == 2


def test_finished_worlds_times_each_level_against_off() -> None:
    """finished_worlds builds one evaluation per sim.compact_levels value, 0 first, and tabulates
    the share simulated and the outcomes' agreement with off (a fake evaluator, as above)."""
    import jax.numpy as jnp

    from mjxgp import speedbench
    from mjxgp.gp import Programs
    from mjxgp.sim.rollout import EvalResult

    made = []

    def make(sc, sim, gp):
        levels = sim.compact_levels
        made.append(levels)

        @jax.jit
        def evaluate(programs, key=None):
            x = jnp.sum(programs.consts, axis=(1, 2))[:, None]
            fell = (x > 40) if levels == 2 else (x > 0)  # level 2 agrees on the last only
            share = None if levels == 0 else jnp.float32(1 / (1 + levels))
            return EvalResult(
                x[:, 0], x + 0.01 * levels, x, fell, jnp.zeros(3, bool), simulated=share
            )

        return evaluate

    cfg = bench.BenchConfig(horizon_s=0.1, compact_levels_timed=(2, 0, 1), repeats=2)
    programs = Programs(jnp.zeros((3, 4, 8), jnp.int32), jnp.ones((3, 4, 8)).at[2].set(2.0))
    res = speedbench.bench_finished_worlds(cfg, programs, 0.1, make=make)
    assert made == [0, 2, 1]
    rows = {r["setting"]: r for r in res["rows"]}
    assert rows["levels=0"]["over_off"] == 1.0 and rows["levels=0"]["simulated_share"] == 1.0
    assert rows["levels=2"]["simulated_share"] == pytest.approx(1 / 3)
    assert rows["levels=2"]["same_fall"] == pytest.approx(1 / 3)
    assert rows["levels=1"]["same_fall"] == 1.0
    assert rows["levels=1"]["max_forward_diff_m"] == pytest.approx(0.01, abs=1e-5)  # float32
    lines = speedbench.tables({"finished_worlds": res})
    assert [ln.split()[0] for ln in lines[2:]] == ["levels=0", "levels=2", "levels=1"]
    assert lines[3].count("33.3%") == 2  # simulated, same fall
    assert rows["levels=2"]["over_1cm"] == 1.0 and rows["levels=0"]["over_1cm"] == 0.0
    assert bench.main(["compact_levels_timed=[-1]"]) == 2
