"""Benchmarks: `python -m mjxgp.bench [key=value ...]` (`--help` lists the settings).

Measured in one run, on one machine, with one population:
- mjx: the full batched MJX evaluation (compile time reported apart);
- c: the same individuals in MuJoCo C on all CPU cores (mujoco.rollout's thread pool), the
  alternative a user would otherwise pick. Open-loop (controller 1) programs do not read the
  sensors, so their servo commands are a function of time alone and are computed beforehand
  by the same controller code; on flat ground the contact planes never need to move, so C
  runs with no Python in its loop;
- interpreter: the GP interpreter alone; variation: one generation's variation step alone.
Prints a table with the ratios and writes everything to a JSON file.
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

from mjxgp.config import ConfigError, apply, parse_overrides, settings, type_name
from mjxgp.gp import GPConfig, init_population, lower, next_generation, parse_population
from mjxgp.gp.bench import interpreter_throughput
from mjxgp.sim import SCENARIOS, SimConfig, gait, gp_rhs, make_evaluator
from mjxgp.sim.cpg import controller_step, initial_z
from mjxgp.sim.model import robot_index
from mjxgp.sim.physics import build_model, initial_data
from mjxgp.sim.rollout import lowered_rhs

PARTS = ("mjx", "c", "interpreter", "variation", "breakdown", "scaling")
DEFAULT_PARTS = ("mjx", "c", "interpreter", "variation")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    population: int = 500
    scenario: str = "flat"  # a name from mjxgp.sim.SCENARIOS
    horizon_s: float = 2.0  # simulated seconds per stage (0: the scenario's own duration)
    repeats: int = 3
    parts: tuple[str, ...] = DEFAULT_PARTS
    # scaling: per-step latency of the MJX evaluation against the number of worlds
    scaling_populations: tuple[int, ...] = (8, 64, 512, 2048, 8192)
    c_threads: int = 0  # 0: every CPU core
    seed: int = 0
    out: str = "bench.json"
    sim: SimConfig = SimConfig()
    gp: GPConfig = GPConfig()

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario: unknown {self.scenario!r}; choices: {list(SCENARIOS)}")
        if self.population < 1 or self.repeats < 1 or self.horizon_s < 0:
            raise ValueError("population and repeats must be >= 1 and horizon_s >= 0")
        bad = set(self.parts) - set(PARTS)
        if bad:
            raise ValueError(f"parts: unknown {sorted(bad)}; choices: {list(PARTS)}")


def timed(fn: Callable[[], Any], repeats: int) -> dict[str, float]:
    """First call (compile included) apart, then the median and min of `repeats` calls."""
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return {
        "first_call_s": first,
        "compile_s": max(first - med, 0.0),
        "median_s": med,
        "min_s": min(times),
        "times_s": times,
    }


def population(cfg: BenchConfig) -> Any:
    """Controller-1 population as the main job makes it: the seeds, then ramped half-and-half."""
    seeds = parse_population(gait.seed_texts(min(10, cfg.population)), cfg.gp, sensors=False)
    return init_population(jax.random.PRNGKey(cfg.seed), cfg.gp, cfg.population, False, seeds)


def open_loop_controls(programs: Any, steps: int, sim: SimConfig, gp: GPConfig) -> np.ndarray:
    """f64[N, steps * n_sub, nu] servo commands of open-loop programs, per physics step."""
    m = build_model(sim)
    idx = robot_index(m)
    cpg = sim.cpg
    leg_range = jnp.asarray(idx.leg_range, jnp.float32)
    rhs = lambda p, x: gp_rhs(p, x, gp)  # noqa: E731

    @jax.jit
    def run(progs):
        def one(p):
            def body(z, k):
                t = k.astype(jnp.float32) * cpg.control_dt
                z, q, _ = controller_step(rhs, p, z, t, jnp.zeros(8), leg_range, cpg)
                return z, q

            return jax.lax.scan(body, initial_z(cpg), jnp.arange(steps))[1]

        return jax.vmap(one)(progs)

    q = np.asarray(run(programs), np.float64)  # [N, steps, 2, 6]
    ctrl = np.zeros((q.shape[0], steps, m.nu))
    ctrl[:, :, idx.leg_ctrl.ravel()] = q.reshape(q.shape[0], steps, -1)
    return np.repeat(ctrl, sim.n_substeps(m), axis=1)


def bench_c(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    sc = SCENARIOS[cfg.scenario]
    if any(t != "flat" for t in sc.terrains):
        return {"skipped": "the C baseline runs open loop on flat ground only"}
    m = build_model(cfg.sim)
    steps = round(horizon / cfg.sim.cpg.control_dt)
    ctrl = open_loop_controls(programs, steps, cfg.sim, cfg.gp)
    d0 = initial_data(m, "flat", cfg.sim.cpg)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d0, state0, spec)
    threads = cfg.c_threads or os.cpu_count() or 1
    datas = [mujoco.MjData(m) for _ in range(threads)]
    for d in datas:  # the flat ground's contact planes stay where the start state put them
        d.mocap_pos[:] = d0.mocap_pos
        d.mocap_quat[:] = d0.mocap_quat
    n, nstep = ctrl.shape[0], ctrl.shape[1]
    state = np.zeros((n, nstep, state0.size))
    sens = np.zeros((n, nstep, m.nsensordata))

    def run():
        mujoco.rollout.rollout(
            m,
            datas,
            np.tile(state0, (n, 1)),
            ctrl,
            state=state,
            sensordata=sens,
            persistent_pool=True,
        )

    t = timed(run, cfg.repeats)
    qx = 1  # a FULLPHYSICS state is [time, qpos, qvel, ...]; the torso's x is qpos[0]
    t.update(
        threads=threads,
        physics_steps_per_s=n * nstep / t["median_s"],
        sim_seconds_per_s=n * horizon / t["median_s"],
        seed_forward_m=float(state[0, -1, qx] - state0[qx]),
    )
    return t


def bench_mjx(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    sc = dataclasses.replace(SCENARIOS[cfg.scenario], duration_s=horizon)
    ev = make_evaluator(sc, cfg.sim, gp=cfg.gp)
    result: dict[str, Any] = {}

    def run():
        result["r"] = ev(programs)
        return result["r"]

    t = timed(run, cfg.repeats)
    m = build_model(cfg.sim)
    worlds = cfg.population * sc.n_stages
    t.update(
        worlds=worlds,
        physics_steps_per_s=worlds * round(horizon / m.opt.timestep) / t["median_s"],
        sim_seconds_per_s=worlds * horizon / t["median_s"],
        seed_forward_m=float(result["r"].forward[0, 0]),
    )
    return t


def _zero_rhs(params: Any, inputs: jax.Array) -> jax.Array:
    """A controller that costs nothing: z stays at the initial posture."""
    del params
    return jnp.zeros(inputs.shape[:-1])


def bench_breakdown(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    """Share of a step spent in physics against the controller (interpreter, sensors, CPG):
    the same evaluation with a zero-cost right-hand side, and with physics stepped but the
    interpreter run twice per period (its cost counted twice)."""
    sc = dataclasses.replace(SCENARIOS[cfg.scenario], duration_s=horizon)
    full = make_evaluator(sc, cfg.sim, gp=cfg.gp)
    zero = make_evaluator(sc, cfg.sim, rhs=_zero_rhs)

    def twice(p, x):
        return lowered_rhs(p, x, cfg.gp) + 1e-30 * lowered_rhs(p, jnp.flip(x, -1), cfg.gp)

    double = make_evaluator(sc, cfg.sim, rhs=twice, prepare=lower)
    out = {
        name: timed(lambda f=f: f(programs), cfg.repeats)
        for name, f in (("full", full), ("zero_controller", zero), ("double_interpreter", double))
    }
    t_full = out["full"]["median_s"]
    out["controller_share"] = 1 - out["zero_controller"]["median_s"] / t_full
    out["interpreter_share"] = out["double_interpreter"]["median_s"] / t_full - 1
    return out


def bench_scaling(cfg: BenchConfig, horizon: float) -> dict[str, Any]:
    """Wall time per physics step against the number of worlds (one stage, GP programs)."""
    sc = dataclasses.replace(
        SCENARIOS[cfg.scenario], terrains=SCENARIOS[cfg.scenario].terrains[:1], duration_s=horizon
    )
    m = build_model(cfg.sim)
    steps = round(horizon / m.opt.timestep)
    rows = []
    for n in cfg.scaling_populations:
        progs = population(dataclasses.replace(cfg, population=n))
        ev = make_evaluator(sc, cfg.sim, gp=cfg.gp)
        t = timed(lambda ev=ev, progs=progs: ev(progs), cfg.repeats)
        rows.append(
            {
                "worlds": n,
                "median_s": t["median_s"],
                "compile_s": t["compile_s"],
                "step_latency_ms": 1e3 * t["median_s"] / steps,
                "physics_steps_per_s": n * steps / t["median_s"],
            }
        )
        print(
            f"[bench] scaling {n:>6} worlds: {rows[-1]['step_latency_ms']:.3f} ms/step, "
            f"{rows[-1]['physics_steps_per_s']:.0f} steps/s",
            flush=True,
        )
    return {"rows": rows}


def bench_variation(cfg: BenchConfig, programs: Any) -> dict[str, Any]:
    fit = jax.random.normal(jax.random.PRNGKey(1), (cfg.population,))
    step = jax.jit(lambda k, p, f: next_generation(k, p, f, cfg.gp, False))
    t = timed(lambda: step(jax.random.PRNGKey(2), programs, fit), cfg.repeats)
    t["individuals_per_s"] = cfg.population / t["median_s"]
    return t


def machine() -> dict[str, str]:
    cpu = platform.processor() or ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": str(os.cpu_count()),
        "jax_backend": jax.default_backend(),
        "jax_device": str(jax.devices()[0].device_kind),
        "jax": jax.__version__,
        "mujoco": mujoco.__version__,
    }


def run(cfg: BenchConfig) -> dict[str, Any]:
    horizon = cfg.horizon_s or SCENARIOS[cfg.scenario].duration_s
    programs = population(cfg)
    out: dict[str, Any] = {
        "config": dataclasses.asdict(cfg),
        "machine": machine(),
        "horizon_s": horizon,
    }
    for part in cfg.parts:
        print(f"[bench] {part} ...", flush=True)
        if part == "mjx":
            out["mjx"] = bench_mjx(cfg, programs, horizon)
        elif part == "c":
            out["c"] = bench_c(cfg, programs, horizon)
        elif part == "interpreter":
            n = cfg.population * 4 * 2  # every program of every individual, both legs
            out["interpreter"] = interpreter_throughput(
                n, cfg.gp.length, cfg.repeats, cfg.gp.unroll, cfg.gp.dispatch
            )
        elif part == "variation":
            out["variation"] = bench_variation(cfg, programs)
        elif part == "breakdown":
            out["breakdown"] = bench_breakdown(cfg, programs, horizon)
        elif part == "scaling":
            out["scaling"] = bench_scaling(cfg, horizon)
    if "mjx" in out and "median_s" in out.get("c", {}):
        out["mjx_over_c"] = out["mjx"]["sim_seconds_per_s"] / out["c"]["sim_seconds_per_s"]
    return out


def table(res: dict[str, Any]) -> str:
    m = res["machine"]
    lines = [
        f"machine: {m['cpu']} ({m['cores']} cores); JAX {m['jax_backend']} "
        f"({m['jax_device']}); population {res['config']['population']}, "
        f"scenario {res['config']['scenario']}, horizon {res['horizon_s']} s",
        f"{'part':<12} {'median s':>10} {'compile s':>10} {'throughput':>32}",
    ]
    if "mjx" in res:
        r = res["mjx"]
        lines.append(
            f"{'mjx':<12} {r['median_s']:>10.3f} {r['compile_s']:>10.1f} "
            f"{r['physics_steps_per_s']:>14.0f} steps/s {r['sim_seconds_per_s']:>8.1f} sim-s/s"
        )
    if "c" in res and "median_s" in res["c"]:
        r = res["c"]
        lines.append(
            f"{'c':<12} {r['median_s']:>10.3f} {'-':>10} "
            f"{r['physics_steps_per_s']:>14.0f} steps/s {r['sim_seconds_per_s']:>8.1f} sim-s/s"
            f"  ({r['threads']} threads)"
        )
    if "interpreter" in res:
        r = res["interpreter"]
        lines.append(
            f"{'interpreter':<12} {r['median_s']:>10.4f} {r['compile_s']:>10.1f} "
            f"{r['tokens_per_s']:>22.3g} tokens/s"
        )
    if "variation" in res:
        r = res["variation"]
        lines.append(
            f"{'variation':<12} {r['median_s']:>10.4f} {r['compile_s']:>10.1f} "
            f"{r['individuals_per_s']:>22.0f} indiv/s"
        )
    if "breakdown" in res:
        r = res["breakdown"]
        lines.append(
            f"breakdown: full {r['full']['median_s']:.3f} s, zero-cost controller "
            f"{r['zero_controller']['median_s']:.3f} s -> controller share "
            f"{100 * r['controller_share']:.0f} %, interpreter share "
            f"{100 * r['interpreter_share']:.0f} %"
        )
    if "scaling" in res:
        for r in res["scaling"]["rows"]:
            lines.append(
                f"scaling {r['worlds']:>6} worlds: {r['step_latency_ms']:8.3f} ms/step "
                f"{r['physics_steps_per_s']:>12.0f} steps/s"
            )
    if "mjx_over_c" in res:
        lines.append(f"MJX / MuJoCo C throughput: {res['mjx_over_c']:.2f}x")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in argv):
        print("usage: python -m mjxgp.bench [key=value ...]\n")
        for key, (tp, default, _) in settings(BenchConfig).items():
            print(f"  {key:<28} {type_name(tp):<16} {json.dumps(default, default=str)}")
        return 0
    try:
        cfg = apply(BenchConfig(), parse_overrides(argv))
    except (ConfigError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    res = run(cfg)
    Path(cfg.out).write_text(json.dumps(res, indent=2, default=str))
    print(table(res))
    print(f"written: {cfg.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
