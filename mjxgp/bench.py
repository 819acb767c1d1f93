"""Benchmarks: `python -m mjxgp.bench [key=value ...]` (`--help` lists the settings).

Measured in one run, on one machine, with one population:
- mjx: the full batched MJX evaluation (compile time reported apart);
- c: the same individuals in MuJoCo C on all CPU cores (mujoco.rollout's thread pool), the
  alternative a user would otherwise pick. Open-loop (controller 1) programs do not read the
  sensors, so their servo commands are a function of time alone and are computed beforehand
  by the same controller code; on flat ground the contact planes never need to move, so C
  runs with no Python in its loop;
- interpreter: the GP interpreter alone; variation: one generation's variation step alone;
  offspring: that step with its infeasible offspring varied again (training's
  offspring_redraws), and the share of offspring it makes feasible;
- transfer (issue 12): the population in MuJoCo C at the reference settings, unperturbed and
  in `transfer.k` held-out perturbed worlds (walk rate, forward distance, lateral drift);
- robust_cost (issue 12, mjxgp.speedbench): seconds per batched evaluation at each k of
  `robust_ks` perturbed worlds per individual, against k = 1 and the paper's path;
- finished_worlds (issue 16, mjxgp.speedbench): the same evaluation with finished worlds
  dropped from the physics (sim.compact_levels at each of `compact_levels_timed`) against
  off, with the share of world-periods simulated and the outcomes' agreement.
Prints a table with the ratios and writes everything to a JSON file.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import operator
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import jax
import jax.numpy as jnp
import mujoco
import mujoco.rollout
import numpy as np

from mjxgp import cli, fsio, speedbench
from mjxgp.analysis import replay
from mjxgp.cli import ConfigError
from mjxgp.gp import GPConfig, Programs, init_population, lower, next_generation, parse_population
from mjxgp.gp.bench import interpreter_throughput
from mjxgp.sim import SCENARIOS, SimConfig, gait, make_evaluator
from mjxgp.sim.fitness import fitness
from mjxgp.sim.model import robot_index, robot_spec
from mjxgp.sim.openloop import make_feasibility_check, open_loop_controls
from mjxgp.sim.physics import build_model, fallen, initial_data
from mjxgp.sim.randomise import TRANSFER_STREAM, RobustConfig, draw_worlds, nominal
from mjxgp.sim.reference import ACCURATE, EVOLVED_UNDER, simulate_stage
from mjxgp.sim.rollout import lowered_rhs
from mjxgp.sim.terrain import terrain_id
from mjxgp.timing import interleaved, timed

PARTS = (
    "mjx",
    "c",
    "interpreter",
    "variation",
    "offspring",
    "breakdown",
    "scaling",
    "fidelity",
    "physics",
    "transfer",
    # issue 16 (mjxgp.speedbench)
    "levers",
    "lever_fidelity",
    "throughput",
    "profile",
    # issue 12 (mjxgp.speedbench)
    "robust_cost",
    # issue 16 again: the whole evaluation, stopping finished worlds
    "finished_worlds",
)
DEFAULT_PARTS = ("mjx", "c", "interpreter", "variation")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """Settings of ``python -m mjxgp.bench``; each field's help is what ``--help`` shows."""

    population: int = dataclasses.field(
        default=500, metadata={"help": "individuals (the seeds, then random ones)"}
    )
    scenario: Literal[tuple(SCENARIOS)] = dataclasses.field(
        default="flat", metadata={"help": "scenario of the evaluation"}
    )
    horizon_s: float = dataclasses.field(
        default=2.0, metadata={"help": "simulated seconds per stage; 0: the scenario's duration"}
    )
    repeats: int = dataclasses.field(
        default=3, metadata={"help": "timed calls after the first (compile) one; the median counts"}
    )
    parts: tuple[Literal[PARTS], ...] = dataclasses.field(
        default=DEFAULT_PARTS, metadata={"help": "benchmarks to run"}
    )
    scaling_populations: tuple[int, ...] = dataclasses.field(
        default=(8, 64, 512, 2048, 8192),
        metadata={"help": "scaling: world counts at which the MJX per-step latency is measured"},
    )
    c_threads: int = dataclasses.field(
        default=0,
        metadata={"help": "MuJoCo C threads (transfer: processes); 0: every CPU core"},
    )
    physics_worlds: tuple[int, ...] = dataclasses.field(
        default=(64,),
        metadata={
            "help": "physics: world counts of one physics step of the model's variants (issue 10)"
        },
    )
    physics_steps: int = dataclasses.field(
        default=300, metadata={"help": "physics: steps per timed call"}
    )
    reference: SimConfig = dataclasses.field(
        default=ACCURATE,
        metadata={
            "help": "fidelity, transfer: the MuJoCo C settings sim is checked against (a fine "
            "step, a converged solver, the servo-held robot and Newton whatever sim's defaults)"
        },
    )
    population_from: str = dataclasses.field(
        default="",
        metadata={
            "help": "instead of the seeds and random individuals: a run folder (its newest "
            "checkpoint's population) or a best.jsonl[.gz] (every generation's best), of run "
            "population_run; or a summary.json (every run's best: the champions); of controller "
            "population_controller"
        },
    )
    population_run: int = dataclasses.field(
        default=0,
        metadata={
            "help": "population_from, a run folder or best.jsonl: which of the experiment's runs "
            "(0-based)"
        },
    )
    population_controller: int = dataclasses.field(
        default=1,
        metadata={
            "help": "population_from: whose individuals, controller 1 (open loop) or 2 (with "
            "sensor feedback)"
        },
    )
    transfer: RobustConfig = dataclasses.field(
        default=RobustConfig(enabled=True, k=8),
        metadata={
            "help": "transfer: the held-out worlds (sim.robust's default ranges, pushes included)"
        },
    )
    transfer_seed: int = dataclasses.field(
        default=1,
        metadata={
            "help": "transfer: worlds from fold_in(PRNGKey(transfer_seed), TRANSFER_STREAM), "
            "a key no training run uses"
        },
    )
    levers: tuple[str, ...] = dataclasses.field(
        default=("fixed_arms", "cg", "ls3", "sensors_once", "default"),
        metadata={
            "help": "levers, lever_fidelity, throughput: 'as_is', 'default' (sim) or "
            "mjxgp.speedbench.LEVERS names and lsN joined by '+'; as_is is always added"
        },
    )
    lever_worlds: tuple[int, ...] = dataclasses.field(
        default=(500, 4000, 16000), metadata={"help": "levers: world counts of the MJX timing"}
    )
    lever_c_worlds: tuple[int, ...] = dataclasses.field(
        default=(500, 4000), metadata={"help": "levers: world counts of the MuJoCo C timing"}
    )
    lever_fidelity_c: bool = dataclasses.field(
        default=True, metadata={"help": "lever_fidelity: MuJoCo C under each lever too"}
    )
    throughput_worlds: tuple[int, ...] = dataclasses.field(
        default=(4096, 16384, 65536),
        metadata={"help": "throughput: world counts (steps/s and memory per world)"},
    )
    profile_worlds: tuple[int, ...] = dataclasses.field(
        default=(500, 8000), metadata={"help": "profile: world counts of the kernel census"}
    )
    compile_threads: int = dataclasses.field(
        default=0,
        metadata={
            "help": "levers, robust_cost, finished_worlds: executables compiled at once; 0: "
            "every CPU core"
        },
    )
    robust_ks: tuple[int, ...] = dataclasses.field(
        default=(1, 4, 8, 16),
        metadata={
            "help": "robust_cost: sim.robust.k values timed (population x stages x k worlds), "
            "with the paper's path (sim.robust off) in the same run"
        },
    )
    compact_levels_timed: tuple[int, ...] = dataclasses.field(
        default=(1, 2, 3),
        metadata={
            "help": "finished_worlds: sim.compact_levels values timed, with 0 (off) in the same run"
        },
    )
    offspring_rounds: tuple[int, ...] = dataclasses.field(
        default=(0, 1, 4, 16),
        metadata={
            "help": "offspring: offspring_redraws values timed (0: the variation step and one "
            "feasibility check of its offspring)"
        },
    )
    prepend_seeds: int = dataclasses.field(
        default=0,
        metadata={"help": "population_from: the first prepend_seeds seed programs too, first"},
    )
    seed: int = dataclasses.field(
        default=0, metadata={"help": "PRNG seed of the random individuals"}
    )
    out: str = dataclasses.field(
        default="bench.json", metadata={"help": "JSON file of every measurement"}
    )
    sim: SimConfig = dataclasses.field(
        default=SimConfig(), metadata={"help": "the simulation measured (as sim.* of training)"}
    )
    gp: GPConfig = dataclasses.field(
        default=GPConfig(), metadata={"help": "the GP settings (as gp.* of training)"}
    )

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario: unknown {self.scenario!r}; choices: {list(SCENARIOS)}")
        for name in ("population", "repeats"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not (self.horizon_s >= 0 and math.isfinite(self.horizon_s)):
            raise ValueError(f"horizon_s must be >= 0 s (0: the scenario's), got {self.horizon_s}")
        if self.c_threads < 0:
            raise ValueError(f"c_threads must be >= 0 (0: every core), got {self.c_threads}")
        if not self.offspring_rounds or min(self.offspring_rounds) < 0:
            raise ValueError(f"offspring_rounds must be >= 0 each, got {self.offspring_rounds}")
        if not self.scaling_populations or min(self.scaling_populations) < 1:
            raise ValueError(
                f"scaling_populations must be >= 1 each, got {self.scaling_populations}"
            )
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"seed must be in [0, 2**32), got {self.seed}")
        if not 0 <= self.transfer_seed < 2**32:
            raise ValueError(f"transfer_seed must be in [0, 2**32), got {self.transfer_seed}")
        if not self.transfer.enabled:
            raise ValueError("transfer.enabled: the transfer worlds are perturbed ones")
        if self.population_run < 0:
            raise ValueError(f"population_run must be >= 0, got {self.population_run}")
        if self.population_controller not in (1, 2):
            raise ValueError(
                f"population_controller: {self.population_controller} not valid; choices: 1 "
                "(open loop), 2 (feedback)"
            )
        bad = set(self.parts) - set(PARTS)
        if bad:
            raise ValueError(f"parts: unknown {sorted(bad)}; choices: {list(PARTS)}")
        speedbench.check_settings(self)


def population(cfg: BenchConfig) -> Any:
    """Controller-1 population as the main job makes it: the seeds, then ramped half-and-half;
    or the first `cfg.population` individuals of a run (`population_from` and
    `population_controller`, see run_population).
    """
    if cfg.population_from:
        progs = run_population(cfg)
        if not cfg.prepend_seeds:
            return progs
        seeds = parse_population(gait.seed_texts(cfg.prepend_seeds), cfg.gp, sensors=False)
        return jax.tree.map(lambda a, b: jnp.concatenate([a, b]), seeds, progs)
    seeds = parse_population(gait.seed_texts(min(10, cfg.population)), cfg.gp, sensors=False)
    return init_population(jax.random.PRNGKey(cfg.seed), cfg.gp, cfg.population, False, seeds)


def evolved_mismatch(run_cfg: Any, cfg: BenchConfig) -> str | None:
    """What of the run's CPG, fall rule and v_nan rule (what its programs evolved under)
    ``cfg.sim`` and ``cfg.reference`` do not share, with the settings that would; None if they
    share it."""
    run_sim = run_cfg.sim
    lines = []
    for where, sim in (("sim", cfg.sim), ("reference", cfg.reference)):
        for f in dataclasses.fields(run_sim.cpg):
            if getattr(sim.cpg, f.name) != (v := getattr(run_sim.cpg, f.name)):
                lines.append(f"{where}.cpg.{f.name}={v}")
        for name in (f for f in EVOLVED_UNDER if f != "cpg"):  # the CPG field by field, above
            if getattr(sim, name) != (v := getattr(run_sim, name)):
                lines.append(f"{where}.{name}={str(v).lower() if isinstance(v, bool) else v}")
    if not lines:
        return None
    return (
        "its programs evolved under another CPG, fall rule or v_nan rule than this "
        f"benchmark's; to replay them as they evolved, set {' '.join(lines)}"
    )


def run_population(cfg: BenchConfig) -> Any:
    """Programs[population, 4, L] from `cfg.population_from`, of controller
    `cfg.population_controller`: a run folder gives the population of its newest checkpoint
    and a run's best.jsonl the best individual of every generation, both of run
    `cfg.population_run`; a summary.json gives every run's best (the champions). Texts are
    parsed from their infix."""
    from mjxgp.runfolder import load_config, plain_jsonl, read_jsonl, restore, warn

    src = plain_jsonl(cfg.population_from)  # a kept run's gzip copy: read_jsonl takes either
    c, r = cfg.population_controller, cfg.population_run
    folder = src.parent if src.suffix in (".json", ".jsonl") else src
    # a run folder must have its config.json (load_config names what is wrong); a best.jsonl or
    # summary.json may lie alone
    run_cfg = (
        load_config(folder)
        if src.suffix not in (".json", ".jsonl") or (folder / "config.json").is_file()
        else None
    )
    if run_cfg is not None and (note := evolved_mismatch(run_cfg, cfg)):
        warn(f"population_from: {note}")
    if src.suffix in (".json", ".jsonl"):
        if src.suffix == ".jsonl":
            rows = read_jsonl(src)
        else:
            rows = json.loads(src.read_text()).get("best", [])
        best = [b for b in rows if b["controller"] == c]
        if not best:
            raise ValueError(f"population_from: {src} holds no controller-{c} individual")
        if src.suffix == ".jsonl":  # every generation's best, of one run
            runs = sorted({b["run"] for b in best})
            best = [b for b in best if b["run"] == r]
            if not best:
                raise ValueError(f"population_run: {src} holds no run {r}; runs: {runs}")
        progs = parse_population([b["infix"] for b in best], cfg.gp, sensors=c == 2)
    else:
        if c not in run_cfg.controllers:
            raise ValueError(f"population_from: {src} evolved no controller {c}")
        if r >= run_cfg.runs:
            raise ValueError(f"population_run: {src} has runs 0 to {run_cfg.runs - 1}, not {r}")
        got = restore(src, run_cfg)
        if got is None:
            raise ValueError(f"population_from: {src} has no usable checkpoint")
        ci = run_cfg.controllers.index(c)
        progs = Programs(*(jnp.asarray(got[0]["programs"][k][r, ci]) for k in ("ops", "consts")))
    if progs.ops.shape[-1] != cfg.gp.length:
        raise ValueError(
            f"population_from: programs of {progs.ops.shape[-1]} tokens, "
            f"gp.length is {cfg.gp.length}"
        )
    n = progs.ops.shape[0]
    if cfg.population > n:
        raise ValueError(f"population: {cfg.population} > the {n} individuals of {src}")
    return jax.tree.map(lambda a: a[: cfg.population], progs)


class _CPool:
    """MuJoCo C worlds on flat ground for `mujoco.rollout`: one MjData per thread, the start
    state as a FULLPHYSICS state vector."""

    def __init__(self, sim: SimConfig, threads: int) -> None:
        self.m = build_model(sim)
        d0 = initial_data(self.m, "flat", sim.cpg)
        self.spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state0 = np.zeros(mujoco.mj_stateSize(self.m, self.spec))
        mujoco.mj_getState(self.m, d0, self.state0, self.spec)
        self.threads = threads or os.cpu_count() or 1
        self.datas = [mujoco.MjData(self.m) for _ in range(self.threads)]
        for d in self.datas:  # the flat ground's contact planes stay where the start put them
            d.mocap_pos[:] = d0.mocap_pos
            d.mocap_quat[:] = d0.mocap_quat

    def rollout(self, ctrl: np.ndarray, state: np.ndarray, sens: np.ndarray) -> None:
        """ctrl f64[n, T, nu] per physics step; fills state f64[n, T, nstate] and sens."""
        mujoco.rollout.rollout(
            self.m,
            self.datas,
            np.tile(self.state0, (ctrl.shape[0], 1)),
            ctrl,
            state=state,
            sensordata=sens,
            persistent_pool=True,
        )


# A FULLPHYSICS state is [time, qpos, qvel, ...]; the torso is the free root body, so its
# position is qpos[0:3] and its orientation quaternion (w, x, y, z) qpos[3:7].
_TORSO_POS = slice(1, 4)
_TORSO_QUAT = slice(4, 8)


def bench_c(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    sc = SCENARIOS[cfg.scenario]
    if any(t != "flat" for t in sc.terrains):
        return {"skipped": "the C baseline runs open loop on flat ground only"}
    pool = _CPool(cfg.sim, cfg.c_threads)
    steps = cfg.sim.cpg.periods(horizon)
    ctrl = open_loop_controls(programs, steps, cfg.sim, cfg.gp)
    ctrl = np.repeat(ctrl, cfg.sim.n_substeps(pool.m), axis=1)
    n, nstep = ctrl.shape[0], ctrl.shape[1]
    state = np.zeros((n, nstep, pool.state0.size))
    sens = np.zeros((n, nstep, pool.m.nsensordata))
    t = timed(lambda: pool.rollout(ctrl, state, sens), cfg.repeats)
    qx = _TORSO_POS.start
    t.update(
        threads=pool.threads,
        physics_steps_per_s=n * nstep / t["median_s"],
        sim_seconds_per_s=n * horizon / t["median_s"],
        seed_forward_m=float(state[0, -1, qx] - pool.state0[qx]),
    )
    return t


def torso_falls_only(sim: SimConfig) -> SimConfig:
    """``sim`` without sim.leg_contact_falls, for the MJX side of a fidelity check:
    c_outcomes (mujoco.rollout) sees no contacts, so both sides score the torso's falls alone;
    a check of the physics needs no scoring rule."""
    return dataclasses.replace(sim, leg_contact_falls=False)


def c_outcomes(
    programs: Any, horizon: float, sim: SimConfig, gp: GPConfig, threads: int = 0, chunk: int = 16
) -> dict[str, np.ndarray]:
    """Open-loop programs on flat ground in MuJoCo C under `sim`, scored as MJX scores them:
    f64[N] forward and lateral torso displacement (m), frozen at a fall, and bool[N] fell
    (SimConfig's torso fall rule, checked at every physics step; not the leg-contact one:
    mujoco.rollout returns no contacts), and f64[N] done_share, the share
    of physics steps after the fall. `chunk` individuals at a time
    bound the memory of the recorded states."""
    pool = _CPool(sim, threads)
    steps = sim.cpg.periods(horizon)
    commands = open_loop_controls(programs, steps, sim, gp)
    n_sub = sim.n_substeps(pool.m)
    x0 = pool.state0[_TORSO_POS]
    out: dict[str, list[np.ndarray]] = {"forward": [], "lateral": [], "fell": [], "done_share": []}
    for lo in range(0, commands.shape[0], chunk):
        ctrl = np.repeat(commands[lo : lo + chunk], n_sub, axis=1)
        state = np.zeros((ctrl.shape[0], ctrl.shape[1], pool.state0.size))
        sens = np.zeros((ctrl.shape[0], ctrl.shape[1], pool.m.nsensordata))
        pool.rollout(ctrl, state, sens)
        pos, quat = state[..., _TORSO_POS], state[..., _TORSO_QUAT]
        up_z = 1 - 2 * (quat[..., 1] ** 2 + quat[..., 2] ** 2)  # the torso's xmat[2, 2]
        down = np.asarray(fallen(np.moveaxis(pos, -1, 0), up_z, terrain_id("flat"), sim))
        down = down | ~np.isfinite(pos[..., 2])
        fell = down.any(axis=1)
        end = np.where(fell, down.argmax(axis=1), state.shape[1] - 1)
        last = pos[np.arange(pos.shape[0]), end]
        out["forward"].append(last[:, 0] - x0[0])
        out["lateral"].append(last[:, 1] - x0[1])
        out["fell"].append(fell)
        out["done_share"].append(np.where(fell, 1 - (end + 1) / state.shape[1], 0.0))
    return {k: np.concatenate(v) for k, v in out.items()}


def _ranks(x: np.ndarray) -> np.ndarray:
    return np.argsort(np.argsort(x, kind="stable"), kind="stable").astype(np.float64)


def bench_fidelity(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    """Does `cfg.sim` (a speed setting) simulate the same robot as `cfg.reference` (a fine
    timestep, converged solver) in MuJoCo C? The population in MJX under `cfg.sim` and in
    MuJoCo C under both; compared over the individuals that are valid (no v_nan) in MJX:
    forward displacement error (m), fall agreement, and the Spearman rank correlation of
    eq.-8 fitness (what selection sees)."""
    sc = SCENARIOS[cfg.scenario]
    if any(t != "flat" for t in sc.terrains):
        return {"skipped": "the fidelity check runs open loop on flat ground only"}
    sc = dataclasses.replace(sc, duration_s=horizon)
    # through the replay path (recorded, padded; the same values as training's evaluator),
    # without the leg-contact rule, which the C side cannot score (torso_falls_only)
    n = int(programs.ops.shape[0])
    individuals = [jax.tree.map(operator.itemgetter(i), programs) for i in range(n)]
    r = replay.replay_mjx(individuals, sc, torso_falls_only(cfg.sim), cfg.gp)
    valid = ~np.asarray(r.invalid)
    n_valid = int(valid.sum())
    if n_valid < 2:
        return {"skipped": f"{n_valid} valid individuals: too few to compare"}
    sims = {
        "mjx": {
            "forward": np.asarray(r.forward[valid, 0], np.float64),
            "lateral": np.asarray(r.lateral[valid, 0], np.float64),
            "fell": np.asarray(r.fell[valid, 0]),
        }
    }
    chosen = jax.tree.map(lambda a: a[np.flatnonzero(valid)], programs)
    for name, sim in (("c", cfg.sim), ("c_reference", cfg.reference)):
        print(f"[bench] fidelity: MuJoCo C, {name}, {n_valid} individuals", flush=True)
        sims[name] = c_outcomes(chosen, horizon, sim, cfg.gp, cfg.c_threads)

    ref = sims["c_reference"]
    out: dict[str, Any] = {"valid": n_valid, "population": int(valid.size)}
    for name in ("mjx", "c"):
        out[name] = fidelity_stats(sims[name], ref, sc)
    out["reference_falls"] = float(np.mean(ref["fell"]))
    out["valid_index"] = np.flatnonzero(valid).tolist()
    out["outcomes"] = {  # per valid individual, for plots and closer looks
        name: {k: v.tolist() for k, v in o.items()} for name, o in sims.items()
    }
    return out


def fidelity_stats(o: dict[str, np.ndarray], ref: dict[str, np.ndarray], sc: Any) -> dict:
    """Outcomes `o` (forward, lateral f[N], fell bool[N]) against the reference's: forward
    error (m) median and p90, the share with the same fall outcome, and the Spearman rank
    correlation of eq.-8 fitness of scenario `sc`'s one stage (every individual valid)."""
    n = ref["forward"].shape[0]

    def score(x: dict[str, np.ndarray]) -> np.ndarray:
        args = (x[k][:, None] for k in ("forward", "lateral", "fell"))
        return np.asarray(fitness(*args, np.zeros(n, bool), sc.c_fall, sc.c_nan))

    err = np.abs(o["forward"] - ref["forward"])
    return {
        "median_abs_forward_error_m": float(np.median(err)),
        "p90_abs_forward_error_m": float(np.quantile(err, 0.9)),
        "same_fall": float(np.mean(o["fell"] == ref["fell"])),
        "fitness_rank_correlation": float(np.corrcoef(_ranks(score(o)), _ranks(score(ref)))[0, 1]),
    }


def transfer_worlds(cfg: BenchConfig, horizon: float) -> Any:
    """Perturbation[S, M]: the held-out worlds of the transfer part, at the reference model."""
    sc = SCENARIOS[cfg.scenario]
    m = build_model(cfg.reference)
    key = jax.random.fold_in(jax.random.PRNGKey(cfg.transfer_seed), TRANSFER_STREAM)
    steps = cfg.reference.cpg.periods(horizon)
    nom = nominal(m, robot_index(m))
    dt = cfg.reference.cpg.control_dt
    worlds = draw_worlds(key[None], sc.n_stages, cfg.transfer, nom, dt, steps)
    return jax.tree.map(lambda a: np.asarray(a[0]), worlds)


@functools.cache
def _reference_sim(ref: SimConfig, gp: GPConfig) -> tuple[mujoco.MjModel, Callable]:
    """The reference model and the controller, built once per process: the jitted controller
    step then stays compiled for every world the process runs."""
    return build_model(ref), functools.partial(lowered_rhs, cfg=gp)


def transfer_world(task: tuple) -> tuple[float, float, bool]:
    """One world of bench_transfer in MuJoCo C: task (lowered params, Perturbation or None,
    scenario, stage, reference SimConfig, GPConfig), all unbatched numpy -> (forward m,
    lateral m, fell or v_nan). Module level, so that pool workers find it by name."""
    params, p, sc, stage, ref, gp = task
    m, rhs = _reference_sim(ref, gp)
    r = simulate_stage(rhs, params, sc, stage, ref, model=m, perturbation=p)
    return r.forward, r.lateral, r.fell or r.invalid


def _cpu_only() -> None:
    """A transfer worker's JAX runs on its CPU: the accelerator is the parent's (a worker that
    opened it would also take most of its memory)."""
    os.environ["JAX_PLATFORMS"] = "cpu"
    jax.config.update("jax_platforms", "cpu")


def map_worlds(
    tasks: list[tuple], processes: int, say: Callable[[str], None] | None = None
) -> list[tuple[float, float, bool]]:
    """transfer_world of every task, on `processes` worker processes (0: every core) or in
    this one for 1. Each world is simulated alone, so the result is the same either way.
    MuJoCo C runs one world at a time with Python in the loop, so processes, not threads.
    `say` gets a progress line about every tenth of the worlds (a transfer of a run's
    generation bests takes minutes)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    workers = min(processes or os.cpu_count() or 1, len(tasks))
    if workers <= 1:
        return list(_with_progress(map(transfer_world, tasks), len(tasks), say))
    ctx = get_context("spawn")  # a fork would copy this process's JAX runtime and threads
    with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_cpu_only) as pool:
        return list(_with_progress(pool.map(transfer_world, tasks), len(tasks), say))


def _with_progress(results: Any, n: int, say: Callable[[str], None] | None) -> Any:
    """The results as they come, with `say("k/n worlds, elapsed, ETA")` every tenth of n."""
    t0, every = time.perf_counter(), max(1, n // 10)
    for k, r in enumerate(results, 1):
        yield r
        if say and (k % every == 0 or k == n):
            spent = time.perf_counter() - t0
            say(f"{k}/{n} worlds, {cli.duration(spent)}, ETA {cli.duration(spent * (n - k) / k)}")


def bench_transfer(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    """Do the individuals walk in MuJoCo C at `cfg.reference` (a fine timestep, converged
    solver), unperturbed and in M = `cfg.transfer.k` held-out perturbed worlds?

    A world walks when no stage fell and nothing was v_nan. Per world the forward and lateral
    displacements are means over the stages (m), the drift's as eq. 8 takes it (|lateral| per
    stage; the signed mean is kept too). Reported: the walk rate over individuals x worlds, the
    median forward distance, the spread of the lateral drift (median and p90 of |lateral|, and
    p10..p90 of the signed drift), the same for the unperturbed worlds, and per individual.
    Individuals that are the same program (a run's generation bests repeat while the elite
    stays best) are simulated once; the worlds run on `cfg.c_threads` processes."""
    sc = dataclasses.replace(SCENARIOS[cfg.scenario], duration_s=horizon)
    worlds = transfer_worlds(cfg, horizon)
    n, mm = programs.ops.shape[0], cfg.transfer.k
    ops, consts = np.asarray(programs.ops), np.asarray(programs.consts)
    first: dict[bytes, int] = {}
    same = np.array([first.setdefault(ops[i].tobytes() + consts[i].tobytes(), i) for i in range(n)])
    low = jax.tree.map(np.asarray, lower(programs))
    shape = (n, mm + 1, sc.n_stages)  # world 0: unperturbed
    todo = [(i, j, s) for i, j, s in np.ndindex(shape) if same[i] == i]
    tasks = [
        (
            jax.tree.map(operator.itemgetter(i), low),
            None if j == 0 else jax.tree.map(operator.itemgetter((s, j - 1)), worlds),
            sc,
            s,
            cfg.reference,
            cfg.gp,
        )
        for i, j, s in todo
    ]

    def say(line: str) -> None:
        print(f"[bench] transfer: {line}", flush=True)

    say(
        f"MuJoCo C, {len(first)} distinct of {n} individuals x {mm + 1} worlds x "
        f"{sc.n_stages} stage(s)"
    )
    fwd, lat = np.zeros(shape), np.zeros(shape)
    bad = np.zeros(shape, bool)
    for at, got in zip(todo, map_worlds(tasks, cfg.c_threads, say), strict=True):
        fwd[at], lat[at], bad[at] = got
    fwd, lat, bad = fwd[same], lat[same], bad[same]  # a repeated program: its first's worlds
    walked = ~bad.any(-1)  # [n, M + 1]
    # over stages: |lateral| per stage, as eq. 8 has it (up and down drifts must not cancel)
    forward, lateral, abs_lateral = fwd.mean(-1), lat.mean(-1), np.abs(lat).mean(-1)

    def summary(sel: slice) -> dict[str, float]:
        f, a = forward[:, sel], abs_lateral[:, sel]
        return {
            "walk_rate": float(walked[:, sel].mean()),
            "median_forward_m": float(np.median(f)),
            "median_abs_lateral_m": float(np.median(a)),
            "p90_abs_lateral_m": float(np.quantile(a, 0.9)),
            "lateral_p10_p90_m": [float(x) for x in np.quantile(lateral[:, sel], [0.1, 0.9])],
        }

    return {
        "individuals": n,
        "distinct": len(first),
        "worlds": mm,
        "perturbed": summary(slice(1, None)),
        "unperturbed": summary(slice(0, 1)),
        "per_individual": {
            "walk_rate": walked[:, 1:].mean(-1).tolist(),
            "median_forward_m": np.median(forward[:, 1:], -1).tolist(),
            "unperturbed_walked": walked[:, 0].tolist(),
            "forward_m": forward.tolist(),  # [n, M + 1], world 0 unperturbed
            "lateral_m": lateral.tolist(),  # signed, the mean over stages
            "abs_lateral_m": abs_lateral.tolist(),  # the mean over stages of |lateral|
        },
    }


def bench_mjx(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    sc = dataclasses.replace(SCENARIOS[cfg.scenario], duration_s=horizon)
    ev = make_evaluator(sc, cfg.sim, gp=cfg.gp)
    result: dict[str, Any] = {}
    # sim.robust: k drawn worlds per individual and stage (the same key every call)
    key = (jax.random.PRNGKey(cfg.seed),) if cfg.sim.robust.enabled else ()

    def run():
        result["r"] = ev(programs, *key)
        return result["r"]

    t = timed(run, cfg.repeats)
    m = build_model(cfg.sim)
    worlds = cfg.population * sc.n_stages * cfg.sim.robust.k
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


def bench_offspring(cfg: BenchConfig, programs: Any, horizon: float) -> dict[str, Any]:
    """One generation's variation with its offspring varied again until they pass the
    feasibility check of a `horizon`-second stage (evolve.feasible_offspring, training's
    offspring_redraws), at each of `cfg.offspring_rounds`: seconds, and the share of the
    offspring feasible before and after. Open loop. The fitnesses are random, except that an
    individual failing the check scores -10 (v_nan, as controller 1 would in training unless
    its robot fell first)."""
    from mjxgp.evolve import feasible_offspring

    sc = dataclasses.replace(SCENARIOS[cfg.scenario], duration_s=horizon)
    check = make_feasibility_check(sc, cfg.sim, cfg.gp)
    passes = jnp.all(jax.jit(check)(programs), axis=-1)
    fit = jax.random.normal(jax.random.PRNGKey(1), (cfg.population,))
    fit = jnp.where(passes, fit, -10.0)
    key, sensors = jax.random.PRNGKey(2), jnp.asarray(False)
    parents_feasible = float(jnp.mean(passes))
    rows = []
    for n in cfg.offspring_rounds:

        @jax.jit
        def step(k: jax.Array, p: Programs, f: jax.Array, n: int = n) -> Any:
            children = next_generation(k, p, f, cfg.gp, sensors)
            return feasible_offspring(k, children, p, f, sensors, check, cfg.gp, n)

        t = timed(lambda step=step: step(key, programs, fit), cfg.repeats)
        stats = jax.tree.map(lambda x: np.asarray(x).item(), step(key, programs, fit)[1])
        rows.append(
            {
                "offspring_redraws": n,
                **t,
                **dataclasses.asdict(stats),
                "parents_feasible": parents_feasible,
            }
        )
        print(
            f"[bench] offspring_redraws={n}: {t['median_s']:.3f} s, feasible "
            f"{100 * stats.feasible_before:.1f} % -> {100 * stats.feasible:.1f} %",
            flush=True,
        )
    return {"rows": rows}


def physics_variants(sim: SimConfig) -> dict[str, mujoco.MjModel]:
    """The robot model as is and without the parts issue 10 added, each at `sim`'s settings:
    no_pairs (no leg-leg contact pairs), no_servo (the earlier servo: joint damping 0.1, no
    frictionloss) and before (both removed: the model before issue 10)."""
    base = build_model(sim)

    def variant(pairs: bool, servo: bool) -> mujoco.MjModel:
        spec = robot_spec(sim.fixed_arms, capsule_feet=sim.capsule_feet)
        if not pairs:
            for p in [p for p in spec.pairs if p.classname.name == "leg_leg"]:
                spec.delete(p)
        if not servo:
            for j in spec.joints:
                if j.type == mujoco.mjtJoint.mjJNT_HINGE:
                    j.damping = np.array([0.1, *j.damping[1:]])  # linear term first
                    j.frictionloss = 0.0
        m = spec.compile()
        m.opt.timestep, m.opt.iterations = base.opt.timestep, base.opt.iterations
        m.opt.ls_iterations = base.opt.ls_iterations
        return m

    return {
        "as_is": base,
        "no_pairs": variant(False, True),
        "no_servo": variant(True, False),
        "before": variant(False, False),
    }


def _physics_mjx(m: mujoco.MjModel, d0: mujoco.MjData, worlds: int, steps: int) -> Callable:
    """A call that runs a jitted lax.scan of `steps` vmapped mjx.step over `worlds` copies of
    d0 (compiled here)."""
    from mujoco import mjx

    mx = mjx.put_model(m)
    dx = jax.tree.map(lambda a: jnp.broadcast_to(a, (worlds, *a.shape)), mjx.put_data(m, d0))
    step = jax.vmap(mjx.step, in_axes=(None, 0))
    run = jax.jit(lambda d: jax.lax.scan(lambda dd, _: (step(mx, dd), None), d, None, steps)[0])
    jax.block_until_ready(run(dx))
    return lambda: jax.block_until_ready(run(dx).qpos)


def _physics_c(m: mujoco.MjModel, d0: mujoco.MjData, worlds: int, steps: int, threads: int):
    """A call that runs mujoco.rollout of `steps` steps of `worlds` copies of d0, ctrl held."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state0 = np.zeros(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d0, state0, spec)
    datas = [mujoco.MjData(m) for _ in range(threads)]
    for d in datas:  # flat ground: the contact planes stay where the start put them
        d.mocap_pos[:], d.mocap_quat[:] = d0.mocap_pos, d0.mocap_quat
    ctrl = np.broadcast_to(d0.ctrl, (worlds, steps, m.nu)).copy()
    init = np.tile(state0, (worlds, 1))
    return lambda: mujoco.rollout.rollout(m, datas, init, ctrl, persistent_pool=True)


def bench_physics(cfg: BenchConfig) -> dict[str, Any]:
    """Cost of one physics step of each model variant (physics_variants), standing on flat
    ground with the servos holding the start posture: MJX as a jitted lax.scan of
    `physics_steps` vmapped mjx.step over each of `physics_worlds` worlds (no controller, no
    ground placing), and MuJoCo C as mujoco.rollout of as many worlds on `c_threads` threads.
    Everything is compiled and warmed up first; then each repeat times every variant once, in
    turn, so that a load change on the machine falls on all of them alike. Ratios of medians
    are against no_pairs (the servo as is) and before (the model before issue 10)."""
    from mujoco import mjx

    steps, threads = cfg.physics_steps, cfg.c_threads or os.cpu_count() or 1
    calls: dict[tuple[str, str, int], Callable[[], Any]] = {}
    rows = {}
    for name, m in physics_variants(cfg.sim).items():
        d0 = initial_data(m, "flat", cfg.sim.cpg)
        impl = mjx.put_data(m, d0)._impl  # MJX's fixed contact slots and constraint rows
        rows[name] = {
            "variant": name,
            "ncon_mjx": int(impl.contact.dist.shape[0]),
            "nefc_mjx": int(impl.efc_J.shape[0]),
        }
        for n in cfg.physics_worlds:
            print(f"[bench] physics: compiling {name}, {n} worlds", flush=True)
            calls[name, "mjx", n] = _physics_mjx(m, d0, n, steps)
            calls[name, "c", n] = _physics_c(m, d0, n, steps, threads)
            calls[name, "c", n]()  # warm-up (thread pool, caches)
    times = interleaved(calls, cfg.repeats)
    for (name, sim, n), ts in times.items():
        rows[name][f"{sim}_{n}"] = {
            "median_s": statistics.median(ts),
            "times_s": ts,
            "step_ms": 1e3 * statistics.median(ts) / steps,
        }
    for (name, sim, n), _ in times.items():
        r = rows[name][f"{sim}_{n}"]
        for base in ("no_pairs", "before"):
            r[f"over_{base}"] = r["median_s"] / rows[base][f"{sim}_{n}"]["median_s"]
    return {
        "steps": steps,
        "worlds": list(cfg.physics_worlds),
        "c_threads": threads,
        "rows": list(rows.values()),
    }


def physics_table(res: dict[str, Any]) -> list[str]:
    """bench_physics as table lines: ms per batch step and the ratios, per variant and size."""
    lines = [
        f"physics: {res['steps']} steps; ms per batch step (x no_pairs, x before); "
        f"C on {res['c_threads']} threads",
        f"{'variant':<10} {'ncon':>5} {'nefc':>5} {'worlds':>7} {'MJX':>24} {'MuJoCo C':>24}",
    ]
    for row in res["rows"]:
        for n in res["worlds"]:
            cells = [
                f"{r['step_ms']:8.3f} ({r['over_no_pairs']:.2f}x, {r['over_before']:.2f}x)"
                for r in (row[f"mjx_{n}"], row[f"c_{n}"])
            ]
            lines.append(
                f"{row['variant']:<10} {row['ncon_mjx']:>5} {row['nefc_mjx']:>5} {n:>7} "
                f"{cells[0]:>24} {cells[1]:>24}"
            )
    return lines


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
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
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
        elif part == "offspring":
            out["offspring"] = bench_offspring(cfg, programs, horizon)
        elif part == "breakdown":
            out["breakdown"] = bench_breakdown(cfg, programs, horizon)
        elif part == "scaling":
            out["scaling"] = bench_scaling(cfg, horizon)
        elif part == "fidelity":
            out["fidelity"] = bench_fidelity(cfg, programs, horizon)
        elif part == "physics":
            out["physics"] = bench_physics(cfg)
        elif part == "transfer":
            out["transfer"] = bench_transfer(cfg, programs, horizon)
        elif part == "levers":
            out["levers"] = speedbench.bench_levers(cfg)
        elif part == "lever_fidelity":
            out["lever_fidelity"] = speedbench.bench_lever_fidelity(cfg, programs, horizon)
        elif part == "throughput":
            out["throughput"] = speedbench.bench_throughput(cfg)
        elif part == "profile":
            out["profile"] = speedbench.bench_profile(cfg)
        elif part == "robust_cost":
            out["robust_cost"] = speedbench.bench_robust_cost(cfg, programs, horizon)
        elif part == "finished_worlds":
            out["finished_worlds"] = speedbench.bench_finished_worlds(cfg, programs, horizon)
    if "mjx" in out and "median_s" in out.get("c", {}):
        out["mjx_over_c"] = out["mjx"]["sim_seconds_per_s"] / out["c"]["sim_seconds_per_s"]
    return out


def _mjx_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    return [
        f"{'mjx':<12} {r['median_s']:>10.3f} {r['compile_s']:>10.1f} "
        f"{r['physics_steps_per_s']:>14.0f} steps/s {r['sim_seconds_per_s']:>8.1f} sim-s/s"
    ]


def _c_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    if "median_s" not in r:  # skipped: bench_c says why
        return []
    return [
        f"{'c':<12} {r['median_s']:>10.3f} {'-':>10} "
        f"{r['physics_steps_per_s']:>14.0f} steps/s {r['sim_seconds_per_s']:>8.1f} sim-s/s"
        f"  ({r['threads']} threads)"
    ]


def _interpreter_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    return [
        f"{'interpreter':<12} {r['median_s']:>10.4f} {r['compile_s']:>10.1f} "
        f"{r['tokens_per_s']:>22.3g} tokens/s"
    ]


def _variation_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    return [
        f"{'variation':<12} {r['median_s']:>10.4f} {r['compile_s']:>10.1f} "
        f"{r['individuals_per_s']:>22.0f} indiv/s"
    ]


def _offspring_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    return [
        f"{'offspring':<12} {row['median_s']:>10.4f} {row['compile_s']:>10.1f} "
        f"{'redraws ' + str(row['offspring_redraws']):>11}: feasible "
        f"{100 * row['feasible_before']:5.1f} % -> {100 * row['feasible']:5.1f} %"
        for row in r["rows"]
    ]


def _breakdown_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    return [
        f"breakdown: full {r['full']['median_s']:.3f} s, zero-cost controller "
        f"{r['zero_controller']['median_s']:.3f} s -> controller share "
        f"{100 * r['controller_share']:.0f} %, interpreter share "
        f"{100 * r['interpreter_share']:.0f} %"
    ]


def _scaling_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    return [
        f"scaling {row['worlds']:>6} worlds: {row['step_latency_ms']:8.3f} ms/step "
        f"{row['physics_steps_per_s']:>12.0f} steps/s"
        for row in r["rows"]
    ]


def _fidelity_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    if "valid" not in r:  # skipped
        return []
    ref = res["config"]["reference"]
    lines = [
        f"fidelity against MuJoCo C at timestep {ref['timestep']} s, iterations "
        f"{ref['iterations']}/{ref['ls_iterations']}; {r['valid']} valid of "
        f"{r['population']}, reference falls {100 * r['reference_falls']:.0f} %:"
    ]
    for name in ("mjx", "c"):
        f = r[name]
        lines.append(
            f"  {name:<4} |d forward| median {f['median_abs_forward_error_m']:.3f} m, "
            f"p90 {f['p90_abs_forward_error_m']:.3f} m; same fall "
            f"{100 * f['same_fall']:.0f} %; fitness rank correlation "
            f"{f['fitness_rank_correlation']:.3f}"
        )
    return lines


def transfer_figures(t: dict[str, float]) -> str:
    """One line of a transfer result's `perturbed` or `unperturbed` figures."""
    return (
        f"walk rate {100 * t['walk_rate']:.0f} %, median forward {t['median_forward_m']:.3f} m,"
        f" |lateral| median {t['median_abs_lateral_m']:.3f} m, p90 {t['p90_abs_lateral_m']:.3f} m"
    )


def _transfer_rows(r: dict[str, Any], res: dict[str, Any]) -> list[str]:
    ref = res["config"]["reference"]
    lines = [
        f"transfer to MuJoCo C at timestep {ref['timestep']} s, iterations "
        f"{ref['iterations']}/{ref['ls_iterations']}: {r['individuals']} individuals"
    ]
    for name in ("unperturbed", "perturbed"):
        worlds = f"{r['worlds']} held-out worlds" if name == "perturbed" else "1 world"
        lines.append(f"  {name:<11} ({worlds}): {transfer_figures(r[name])}")
    return lines


# table()'s rows of each part before issue 16's (speedbench.tables), in the order printed:
# (part, rows(the part's result, the whole result) -> lines)
_PART_ROWS: tuple[tuple[str, Callable[[Any, dict[str, Any]], list[str]]], ...] = (
    ("mjx", _mjx_rows),
    ("c", _c_rows),
    ("interpreter", _interpreter_rows),
    ("variation", _variation_rows),
    ("offspring", _offspring_rows),
    ("breakdown", _breakdown_rows),
    ("scaling", _scaling_rows),
    ("fidelity", _fidelity_rows),
    ("physics", lambda r, res: physics_table(r)),
    ("transfer", _transfer_rows),
)


def table(res: dict[str, Any]) -> str:
    """A bench result (:func:`run`) as the text table the command prints: the machine and
    settings, then the rows of each part that ran, then MJX's throughput over MuJoCo C's."""
    m = res["machine"]
    lines = [
        f"machine: {m['cpu']} ({m['cores']} cores); JAX {m['jax_backend']} "
        f"({m['jax_device']}); population {res['config']['population']}, "
        f"scenario {res['config']['scenario']}, horizon {res['horizon_s']} s",
        f"{'part':<12} {'median s':>10} {'compile s':>10} {'throughput':>32}",
    ]
    for part, rows in _PART_ROWS:
        if part in res:
            lines += rows(res[part], res)
    lines += speedbench.tables(res)
    if "mjx_over_c" in res:
        lines.append(f"MJX / MuJoCo C throughput: {res['mjx_over_c']:.2f}x")
    return "\n".join(lines)


@cli.command(cli.Command(prog="mjxgp.bench", doc=__doc__, options=BenchConfig))
def main(cfg: BenchConfig) -> int:
    """Command-line entry point, ``main(argv)``: run, print the table, write ``out``; 2: bad
    settings (checked before any benchmark)."""
    out = Path(cfg.out)
    if out.is_dir():  # found now, not after minutes of benchmarks
        raise ConfigError(f"out: {out} is a folder; name a file")
    why = fsio.unwritable(out.parent)
    if why:
        raise ConfigError(f"out: cannot write {out}: {why}")
    src = cfg.population_from
    from mjxgp.runfolder import jsonl_file

    if src and not Path(src).exists() and jsonl_file(src) is None:
        raise ConfigError(
            f"population_from: {src} not found (a run folder, best.jsonl or summary.json)"
        )
    res = run(cfg)
    out.parent.mkdir(parents=True, exist_ok=True)
    fsio.atomic_write_text(out, json.dumps(res, indent=2, default=str))
    print(table(res))
    print(f"written: {cfg.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
