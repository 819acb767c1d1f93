"""Issue 16's benchmark parts (run through `python -m mjxgp.bench parts=[...]`): where an MJX
physics step's time goes, and what each speed lever buys and costs.

- levers: physics-only ms per batch step of each lever (LEVERS, named as `a+b+...`) at
  `lever_worlds`, every lever compiled first and then timed in turn in each repeat, with
  MuJoCo C (mujoco.rollout on `c_threads` threads) at `lever_c_worlds` in the same run;
- lever_fidelity: the fidelity check of bench_fidelity for every lever against one MuJoCo C
  reference run, compared over the same individuals, with a pass/fail verdict against as_is;
- throughput: physics steps per second and memory per world at `throughput_worlds`;
- profile: one vmapped step at `profile_worlds`: its kernels counted from the compiled HLO
  by stage (the MJX function each kernel's metadata points at), the longest dependent chain
  of kernels, and, where the profiler records device kernels (GPU), their measured time per
  stage against the wall time of a step;
- robust_cost (issue 12): the whole batched evaluation under sim.robust at each k of
  `robust_ks` (population x stages x k worlds) and on the paper's path, compiled first and
  timed in turn in each repeat, with the ratios to k = 1 and where the batch stops being
  latency bound;
- finished_worlds: the same whole evaluation with sim.compact_levels (finished worlds leave
  the physics batch) at each of `compact_levels_timed` against off.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import re
import statistics
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from mjxgp.sim import SCENARIOS, SimConfig, make_evaluator
from mjxgp.sim.physics import build_model, initial_data
from mjxgp.sim.randomise import RobustConfig
from mjxgp.timing import interleaved, timed

# issue 16's starting point, spelled out so that "as_is" keeps meaning it when defaults change
AS_IS: Mapping[str, Any] = {
    "fixed_arms": False,
    "capsule_feet": False,
    "solver": "newton",
    "cone": "pyramidal",
    "iterations": 1,
    "ls_iterations": 5,
    "disable": (),
    "sensors_each_substep": True,
    "compact_levels": 0,
}
# One lever each: SimConfig fields over AS_IS. Combined as "a+b"; "lsN" sets ls_iterations N;
# "default" is the benchmark's `sim` as configured (the adopted defaults).
LEVERS: Mapping[str, Mapping[str, Any]] = {
    "as_is": {},
    "fixed_arms": {"fixed_arms": True},
    # the feet's leg-leg contacts on capsules (mjxgp.sim.model.feet_as_capsules)
    "capsule_feet": {"capsule_feet": True},
    "cg": {"solver": "cg"},
    "elliptic": {"cone": "elliptic"},
    "no_limits": {"disable": ("limit",)},
    # the sensors computed only in a control period's last physics step, the one read
    "sensors_once": {"sensors_each_substep": False},
    # finished worlds leave the physics batch: a lever of the evaluation loop, not of the
    # step, so `levers` (physics only) times it as as_is; its time is finished_worlds'
    "compact2": {"compact_levels": 2},
}
# A lever passes the fidelity check when, against the accurate reference and over the same
# individuals, it is no worse than as_is by more than: 5 points of same-fall share (one
# individual in 20), 0.05 of fitness rank correlation, and a median forward error of 1.5x
# or 2 cm, whichever is larger (MJX's float32 round-off alone moves a gait by ~2 cm).
FIDELITY_TOLERANCE = {"same_fall": 0.05, "rank": 0.05, "median_ratio": 1.5, "median_abs_m": 0.02}


def lever_sim(name: str, base: SimConfig) -> SimConfig:
    """The SimConfig of lever `name` ("default", or LEVERS names and "lsN" joined by "+"):
    AS_IS with each named lever's fields, the rest (CPG, timestep, falls) from `base`."""
    if name == "default":
        return base
    fields = dict(AS_IS)
    for atom in name.split("+"):
        if re.fullmatch(r"ls[1-9][0-9]*", atom):
            fields["ls_iterations"] = int(atom[2:])
        elif atom in LEVERS:
            for k, v in LEVERS[atom].items():  # disable flags add up
                fields[k] = (*fields[k], *v) if k == "disable" else v
        else:
            raise ValueError(
                f"lever {name!r}: unknown {atom!r}; choices: default, lsN, {', '.join(LEVERS)}"
            )
    return dataclasses.replace(base, **fields)


def check_levers(names: Sequence[str], base: SimConfig) -> None:
    """Fail early (at settings time) on a lever name that does not parse."""
    for n in names:
        lever_sim(n, base)


def physics_scan(sim: SimConfig, m: mujoco.MjModel, d0: mujoco.MjData, worlds: int, steps: int):
    """(run, dx, steps done): a jitted lax.scan of vmapped mjx.step over `worlds` copies of d0
    (the robot standing, servos holding the start posture), and its input. Without
    sim.sensors_each_substep the steps go by control periods, as in the rollout: n_sub - 1
    steps with the sensors off, then one with them on; `steps` is then rounded down to whole
    periods."""
    from mujoco import mjx

    mx = mjx.put_model(m)
    dx = jax.tree.map(lambda a: jnp.broadcast_to(a, (worlds, *a.shape)), mjx.put_data(m, d0))
    step = jax.vmap(mjx.step, in_axes=(None, 0))
    n_sub = 1 if sim.sensors_each_substep else sim.n_substeps(m)
    quiet = mx.replace(opt=mx.opt.replace(disableflags=mx.opt.disableflags | mjx.DisableBit.SENSOR))

    def period(d: Any, _: Any) -> tuple[Any, None]:
        if n_sub > 1:
            d = jax.lax.scan(lambda dd, _: (step(quiet, dd), None), d, None, n_sub - 1)[0]
        return step(mx, d), None

    periods = max(1, steps // n_sub)
    run = jax.jit(lambda d: jax.lax.scan(period, d, None, periods)[0])
    return run, dx, periods * n_sub


def _sizes(m: mujoco.MjModel, d0: mujoco.MjData) -> dict[str, int]:
    from mujoco import mjx

    impl = mjx.put_data(m, d0)._impl  # MJX's fixed contact slots and constraint rows
    ncon, nefc = impl.contact.dist.shape[0], impl.efc_J.shape[0]
    return {"nv": int(m.nv), "ncon": int(ncon), "nefc": int(nefc)}


def compile_all(lowered: Mapping[Any, Any], threads: int) -> dict[Any, Any]:
    """Compile lowered computations on `threads` threads (XLA compiles outside the GIL; a
    device call's minutes go mostly to compiling one executable per lever and size)."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(max(1, threads)) as pool:
        futures = {k: pool.submit(low.compile) for k, low in lowered.items()}
        return {k: f.result() for k, f in futures.items()}


def _say(part: str) -> Callable[[str], None]:
    """Progress lines of a bench part, flushed at once (a device call may be cut off)."""
    return lambda msg: print(f"[bench] {part}: {msg}", flush=True)


def bench_levers(cfg: Any) -> dict[str, Any]:
    """Physics-only ms per batch step of each of `cfg.levers` at `cfg.lever_worlds` (MJX),
    and of as_is and the last lever at `cfg.lever_c_worlds` in MuJoCo C (the same model and
    settings), medians of `cfg.repeats`; ratios against as_is."""
    from mjxgp.bench import _physics_c

    say = _say("levers")
    steps, threads = cfg.physics_steps, cfg.c_threads or os.cpu_count() or 1
    rows: dict[str, dict[str, Any]] = {}
    lowered, inputs, c_calls = {}, {}, {}
    names = list(dict.fromkeys(("as_is", *cfg.levers)))
    for name in list(names):
        sim = lever_sim(name, cfg.sim)
        m = build_model(sim)
        d0 = initial_data(m, "flat", sim.cpg)
        try:
            rows[name] = {"lever": name, **_sizes(m, d0)}
        except NotImplementedError as e:  # e.g. MJX has no elliptic cone for condim 1
            say(f"{name} not run: {e}")
            names.remove(name)
            continue
        for n in cfg.lever_worlds:
            say(f"lowering {name}, {n} worlds")
            run, inputs[name, n], done = physics_scan(sim, m, d0, n, steps)
            lowered[name, n] = run.lower(inputs[name, n])
            rows[name]["steps"] = done
        for n in cfg.lever_c_worlds if name in (names[0], names[-1]) else ():
            c_calls[name, "c", n] = _physics_c(m, d0, n, steps, threads)
            c_calls[name, "c", n]()  # warm-up (thread pool, caches)
    t0 = time.perf_counter()
    say(f"compiling {len(lowered)} executables")
    compiled = compile_all(lowered, cfg.compile_threads or os.cpu_count() or 1)
    compile_s = time.perf_counter() - t0
    say(f"compiled in {compile_s:.1f} s")
    calls: dict[tuple[str, str, int], Callable[[], Any]] = {}
    for (name, n), exe in compiled.items():
        calls[name, "mjx", n] = lambda e=exe, x=inputs[name, n]: jax.block_until_ready(e(x).qpos)
        calls[name, "mjx", n]()  # warm-up
    calls.update(c_calls)
    # in turn: a load change falls on every lever alike
    times = interleaved(calls, cfg.repeats, say=say)
    for (name, sim, n), ts in times.items():
        k = rows[name]["steps"] if sim == "mjx" else steps
        rows[name][f"{sim}_{n}"] = {
            "step_ms": 1e3 * statistics.median(ts) / k,
            "min_step_ms": 1e3 * min(ts) / k,
            "times_s": ts,
        }
    for (name, sim, n), _ in times.items():
        r = rows[name][f"{sim}_{n}"]
        r["over_as_is"] = r["step_ms"] / rows["as_is"][f"{sim}_{n}"]["step_ms"]
        if sim == "mjx" and f"c_{n}" in rows[name]:
            r["c_over_mjx"] = rows[name][f"c_{n}"]["step_ms"] / r["step_ms"]  # MJX's speed-up
    return {
        "steps": steps,
        "worlds": list(cfg.lever_worlds),
        "c_worlds": list(cfg.lever_c_worlds),
        "c_threads": threads,
        "compile_s": compile_s,
        "rows": list(rows.values()),
    }


def levers_table(res: dict[str, Any]) -> list[str]:
    """bench_levers as table lines: ms per batch step (x as_is) per lever and size."""
    sizes = [("mjx", n) for n in res["worlds"]] + [("c", n) for n in res["c_worlds"]]
    head = " ".join(f"{f'{s.upper()} {n}':>17}" for s, n in sizes)
    lines = [
        f"levers: physics only, {res['steps']} steps; ms per batch step (x as_is); "
        f"MuJoCo C on {res['c_threads']} threads",
        f"{'lever':<28} {'nv':>3} {'ncon':>4} {'nefc':>4} {head}",
    ]
    for row in res["rows"]:
        cells = []
        for sim, n in sizes:
            r = row.get(f"{sim}_{n}")
            cells.append("-" if r is None else f"{r['step_ms']:9.3f} ({r['over_as_is']:.2f}x)")
        sizes_ = f"{row['nv']:>3} {row['ncon']:>4} {row['nefc']:>4}"
        lines.append(f"{row['lever']:<28} {sizes_} {' '.join(f'{c:>17}' for c in cells)}")
    for row in res["rows"]:
        speedup = [
            f"{n} worlds {row[f'mjx_{n}']['c_over_mjx']:.1f}x"
            for n in res["c_worlds"]
            if "c_over_mjx" in row.get(f"mjx_{n}", {})
        ]
        if speedup:
            lines.append(f"  MJX over MuJoCo C, {row['lever']}: {', '.join(speedup)}")
    return lines


def bench_lever_fidelity(cfg: Any, programs: Any, horizon: float) -> dict[str, Any]:
    """The fidelity check (bench.bench_fidelity) of every lever of `cfg.levers` (and as_is)
    against one MuJoCo C run at `cfg.reference`, over the individuals valid in MJX under every
    lever; with each lever's verdict against as_is (FIDELITY_TOLERANCE). MuJoCo C under each
    lever's settings is compared too, which separates the settings from float32."""
    from mjxgp.bench import c_outcomes, fidelity_stats, torso_falls_only

    sc = dataclasses.replace(SCENARIOS[cfg.scenario], duration_s=horizon)
    if any(t != "flat" for t in sc.terrains):
        return {"skipped": "the fidelity check runs open loop on flat ground only"}
    names = list(dict.fromkeys(("as_is", *cfg.levers)))
    n = int(programs.ops.shape[0])
    valid = np.ones(n, bool)
    mjx_runs = {}
    unsupported = {}
    for name in list(names):
        print(f"[bench] lever_fidelity: MJX, {name}, {n} individuals", flush=True)
        try:
            ev = make_evaluator(sc, torso_falls_only(lever_sim(name, cfg.sim)), gp=cfg.gp)
        except NotImplementedError as e:  # e.g. MJX has no elliptic cone for condim 1
            unsupported[name] = f"MJX: {e}"
            names.remove(name)
            continue
        r = jax.device_get(ev(programs))
        mjx_runs[name] = {
            "forward": np.asarray(r.forward[:, 0], np.float64),
            "lateral": np.asarray(r.lateral[:, 0], np.float64),
            "fell": np.asarray(r.fell[:, 0]),
        }
        valid &= ~np.asarray(r.invalid)
    keep = np.flatnonzero(valid)
    if keep.size < 2:
        return {"skipped": f"{keep.size} individuals valid under every lever: too few"}
    chosen = jax.tree.map(lambda a: a[keep], programs)
    print(f"[bench] lever_fidelity: MuJoCo C reference, {keep.size} individuals", flush=True)
    ref = c_outcomes(chosen, horizon, cfg.reference, cfg.gp, cfg.c_threads)
    rows = {}
    for name in names:
        o = {k: v[keep] for k, v in mjx_runs[name].items()}
        rows[name] = {"lever": name, "mjx": fidelity_stats(o, ref, sc)}
        rows[name]["outcomes"] = {k: v.tolist() for k, v in o.items()}
        if cfg.lever_fidelity_c:
            print(f"[bench] lever_fidelity: MuJoCo C, {name}", flush=True)
            c = c_outcomes(chosen, horizon, lever_sim(name, cfg.sim), cfg.gp, cfg.c_threads)
            rows[name]["c"] = fidelity_stats(c, ref, sc)
            rows[name]["c_outcomes"] = {k: np.asarray(v).tolist() for k, v in c.items()}
    base = rows["as_is"]["mjx"]
    for row in rows.values():
        row["verdict"] = fidelity_verdict(row["mjx"], base)
    for name, why in unsupported.items():
        rows[name] = {"lever": name, "verdict": f"not run: {why}"}
    return {
        "population": n,
        "valid": int(keep.size),
        "valid_index": keep.tolist(),
        "reference_falls": float(np.mean(ref["fell"])),
        # world-steps after a fall in the reference: the most skipping finished worlds saves
        "reference_done_share": float(np.mean(ref["done_share"])),
        "reference": {k: v.tolist() for k, v in ref.items()},
        "tolerance": dict(FIDELITY_TOLERANCE),
        "rows": list(rows.values()),
    }


def fidelity_verdict(f: Mapping[str, float], base: Mapping[str, float]) -> str:
    """ "pass" or "fail: <why>" of a lever's fidelity stats `f` against as_is's `base`."""
    tol = FIDELITY_TOLERANCE
    why = []
    if f["same_fall"] < base["same_fall"] - tol["same_fall"]:
        why.append(f"same fall {f['same_fall']:.2f} < {base['same_fall']:.2f} - {tol['same_fall']}")
    if f["fitness_rank_correlation"] < base["fitness_rank_correlation"] - tol["rank"]:
        why.append(
            f"rank correlation {f['fitness_rank_correlation']:.3f} < "
            f"{base['fitness_rank_correlation']:.3f} - {tol['rank']}"
        )
    bound = max(
        tol["median_ratio"] * base["median_abs_forward_error_m"],
        base["median_abs_forward_error_m"] + tol["median_abs_m"],
    )
    if f["median_abs_forward_error_m"] > bound:
        why.append(f"median |forward error| {f['median_abs_forward_error_m']:.3f} > {bound:.3f} m")
    return "pass" if not why else "fail: " + "; ".join(why)


def lever_fidelity_table(res: dict[str, Any]) -> list[str]:
    if "rows" not in res:
        return [f"lever_fidelity: {res.get('skipped', '?')}"]
    lines = [
        f"lever fidelity: {res['valid']} of {res['population']} individuals valid under every "
        f"lever; reference falls {100 * res['reference_falls']:.0f} %, world-steps after a fall "
        f"{100 * res['reference_done_share']:.0f} %",
        f"{'lever':<28} {'sim':<4} {'|d fwd| med':>11} {'p90':>7} {'same fall':>9} "
        f"{'rank r':>7}  verdict",
    ]
    for row in res["rows"]:
        if "mjx" not in row:
            lines.append(f"{row['lever']:<28} {row['verdict']}")
        for sim in ("mjx", "c"):
            if sim not in row:
                continue
            f = row[sim]
            verdict = row["verdict"] if sim == "mjx" else ""
            lines.append(
                f"{row['lever']:<28} {sim:<4} {f['median_abs_forward_error_m']:>11.3f} "
                f"{f['p90_abs_forward_error_m']:>7.3f} {100 * f['same_fall']:>8.0f}% "
                f"{f['fitness_rank_correlation']:>7.3f}  {verdict}"
            )
    return lines


def bench_throughput(cfg: Any) -> dict[str, Any]:
    """Physics steps per second and memory per world of `cfg.levers`' last lever (and as_is)
    at `cfg.throughput_worlds`: the compiled scan's buffers (arguments + outputs + XLA
    temporaries) per world, and the device's peak memory where it reports one."""
    steps = cfg.physics_steps
    rows = []
    for name in dict.fromkeys(("as_is", cfg.levers[-1] if cfg.levers else "default")):
        sim = lever_sim(name, cfg.sim)
        m = build_model(sim)
        d0 = initial_data(m, "flat", sim.cpg)
        for n in cfg.throughput_worlds:
            print(f"[bench] throughput: {name}, {n} worlds", flush=True)
            run, dx, done = physics_scan(sim, m, d0, n, steps)
            compiled = run.lower(dx).compile()
            mem = compiled.memory_analysis()
            buffers = None
            if mem is not None:
                buffers = (
                    mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes
                )
            t = timed(lambda c=compiled, x=dx: c(x).qpos, cfg.repeats)  # first: a warm-up
            med = t["median_s"]
            stats = jax.devices()[0].memory_stats() or {}
            rows.append(
                {
                    "lever": name,
                    "worlds": n,
                    "step_ms": 1e3 * med / done,
                    "physics_steps_per_s": n * done / med,
                    "buffer_bytes_per_world": None if buffers is None else buffers / n,
                    "peak_device_bytes": stats.get("peak_bytes_in_use"),
                    "times_s": t["times_s"],
                }
            )
            print(f"[bench] throughput: {throughput_line(rows[-1])}", flush=True)
            del compiled, dx
    return {"steps": steps, "rows": rows}


# --- profile: kernels of one step by stage ------------------------------------------------

# Which MJX stage a kernel belongs to: the outermost of these MJX functions on its call stack
# (the HLO module's stack frames); kernels under none of them count as "other".
STAGES: Mapping[str, str] = {
    "kinematics": "kinematics",
    "com_pos": "kinematics",
    "crb": "inertia",
    "factor_m": "inertia",
    "tendon_armature": "inertia",
    "collision": "collision",
    "make_constraint": "constraint",
    "transmission": "actuation",
    "fwd_actuation": "actuation",
    "com_vel": "velocity",
    "passive": "velocity",
    "rne": "velocity",
    "fwd_acceleration": "acceleration",
    "solve": "solver",
    "euler": "integration",
    "sensor_pos": "sensors",
    "sensor_vel": "sensors",
    "sensor_acc": "sensors",
}
# A trace under XLA's command buffers (on by default on the GPU) shows each captured graph of
# kernels as one event named command_buffer_N, which no stage owns: profile with
# XLA_FLAGS=--xla_gpu_enable_command_buffer= to see the kernels themselves.
COMMAND_BUFFER = "command buffers"
NOT_KERNELS = {
    "parameter",
    "constant",
    "get-tuple-element",
    "tuple",
    "bitcast",
    "after-all",
    "partition-id",
    "replica-id",
    "opt-barrier",
}


def stack_functions(text: str) -> dict[int, tuple[str, ...]]:
    """HLO text's stack frame id -> function names, outermost first (the FileNames,
    FunctionNames, FileLocations and StackFrames tables the printer appends; a frame's
    printed parent_frame_id is its parent's id + 1, 1 for none)."""

    def table(name: str) -> str:
        m = re.search(rf"^{name}\n(.*?)(?:\n\n|\n[A-Z]\w+\n|\Z)", text, re.S | re.M)
        return m.group(1) if m else ""

    funcs = dict(re.findall(r'^(\d+) "(.*)"$', table("FunctionNames"), re.M))
    loc = r"^(\d+) \{file_name_id=\d+ function_name_id=(\d+)"
    locs = {i: funcs.get(f, "?") for i, f in re.findall(loc, table("FileLocations"), re.M)}
    frames = {
        int(i): (locs.get(loc, "?"), int(parent) - 1)
        for i, loc, parent in re.findall(
            r"^(\d+) \{file_location_id=(\d+) parent_frame_id=(\d+)\}", table("StackFrames"), re.M
        )
    }

    @functools.cache
    def chain(i: int) -> tuple[str, ...]:
        if i not in frames:
            return ()
        fn, parent = frames[i]
        return (*(chain(parent) if parent != i else ()), fn)

    return {i: chain(i) for i in frames}


def stage_of(functions: Sequence[str]) -> str:
    """The stage (STAGES) of a kernel whose call stack (outermost first) is `functions`."""
    for fn in functions:
        if fn in STAGES:
            return STAGES[fn]
    return "position (other)" if "fwd_position" in functions else "other"


_INSTR = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(.*)$")
_COMP = re.compile(r"^\s*(?:ENTRY\s+)?%?([\w.\-]+)\s*(?:\(.*\))?\s*->.*\{\s*$")


def _split_shape(rest: str) -> str:
    """The text after an instruction's result shape (which may be a nested tuple)."""
    if not rest.startswith("("):
        return rest.split(" ", 1)[1] if " " in rest else ""
    depth = 0
    for i, ch in enumerate(rest):
        depth += ch == "("
        depth -= ch == ")"
        if depth == 0:
            return rest[i + 1 :].lstrip()
    return ""


def parse_hlo(text: str) -> tuple[dict[str, list[dict[str, Any]]], str]:
    """Computations of an HLO module's text: name -> [instruction], and the entry's name.
    An instruction: name, opcode, operands (names), called computations, trip count (while),
    metadata (op_name, source_file, source_line)."""
    comps: dict[str, list[dict[str, Any]]] = {}
    entry, cur = "", None
    for line in text.splitlines():
        if cur is None:
            mc = _COMP.match(line)
            if mc:
                cur = mc.group(1)
                comps[cur] = []
                if line.lstrip().startswith("ENTRY"):
                    entry = cur
            continue
        if line.strip() == "}":
            cur = None
            continue
        mi = _INSTR.match(line)
        if not mi:
            continue
        name, rest = mi.group(1), _split_shape(mi.group(2))
        op = rest.split("(", 1)[0].strip()
        args = rest.split("(", 1)[1] if "(" in rest else ""
        depth, end = 1, 0
        for i, ch in enumerate(args):
            depth += ch == "("
            depth -= ch == ")"
            if depth == 0:
                end = i
                break
        operands = re.findall(r"%?([\w.\-]+)(?=[,)]|$)", args[:end] + ")")
        keys = r"(?:calls|to_apply|branch_computations|true_computation|false_computation)"
        called = re.findall(keys + r"=\{?%?([\w.\-, %]+)\}?", rest)
        calls = [c.strip().lstrip("%") for group in called for c in group.split(",") if c.strip()]
        trip = re.search(r'"known_trip_count":\{"n":"(\d+)"', rest)
        op_name = re.search(r'op_name="([^"]*)"', rest)
        frame = re.search(r"stack_frame_id=(\d+)", rest)
        comps[cur].append(
            {
                "name": name,
                "op": op,
                "operands": operands,
                "calls": calls,
                "body": (re.search(r"body=%?([\w.\-]+)", rest) or [None, None])[1],
                "condition": (re.search(r"condition=%?([\w.\-]+)", rest) or [None, None])[1],
                "trip": int(trip.group(1)) if trip else None,
                "op_name": op_name.group(1) if op_name else "",
                "frame": int(frame.group(1)) if frame else 0,
            }
        )
    return comps, entry


def kernel_census(text: str) -> dict[str, Any]:
    """Kernels one execution of an HLO module launches, from its optimised text: every
    instruction that is not a no-op or a control op counts one (a fusion, a library call, a
    copy); a while loop counts its body and condition times its known trip count (once where
    unknown); a call (a command buffer) counts what it calls; a conditional its largest
    branch. Returns the total, the count by stage (stage_of), the longest dependent chain of
    kernels, and the HLO instruction -> stage map for joining with a profile."""
    comps, entry = parse_hlo(text)
    stacks = stack_functions(text)
    stage_map: dict[str, str] = {}

    @functools.cache
    def count(comp: str) -> tuple[int, int]:
        """(kernels, longest chain) of one execution of `comp`."""
        chain: dict[str, int] = {}
        total = 0
        for ins in comps.get(comp, []):
            own, own_chain = own_kernels(ins)
            total += own
            chain[ins["name"]] = own_chain + max(
                (chain.get(o, 0) for o in ins["operands"]), default=0
            )
        return total, max(chain.values(), default=0)

    def own_kernels(ins: dict[str, Any]) -> tuple[int, int]:
        op = ins["op"]
        if op == "while":
            body = [count(c) for c in (ins["body"], ins["condition"]) if c]
            trip = ins["trip"] or 1
            return trip * sum(b[0] for b in body), trip * sum(b[1] for b in body)
        if op == "conditional":
            got = [count(c) for c in ins["calls"]]
            return max((g[0] for g in got), default=0), max((g[1] for g in got), default=0)
        if op == "call":
            got = [count(c) for c in ins["calls"]]
            return sum(g[0] for g in got), sum(g[1] for g in got)
        if op in NOT_KERNELS or op.endswith(("-done", "-update")):
            return 0, 0
        stage_map[ins["name"]] = stage_of(stacks.get(ins["frame"], ()))
        return 1, 1

    by_stage: dict[str, int] = {}

    def tally(comp: str, weight: int) -> None:
        """Add each kernel of `comp` to its stage, `weight` times (outer loops' trips)."""
        for ins in comps.get(comp, []):
            op = ins["op"]
            if op == "while":
                for c in (ins["body"], ins["condition"]):
                    if c:
                        tally(c, weight * (ins["trip"] or 1))
            elif op == "conditional" and ins["calls"]:
                tally(max(ins["calls"], key=lambda c: count(c)[0]), weight)
            elif op == "call":
                for c in ins["calls"]:
                    tally(c, weight)
            elif ins["name"] in stage_map:
                s = stage_map[ins["name"]]
                by_stage[s] = by_stage.get(s, 0) + weight

    total, chain = count(entry)
    tally(entry, 1)
    return {"kernels": total, "longest_chain": chain, "by_stage": by_stage, "stage_map": stage_map}


def kernel_stage(op: str, stage_map: Mapping[str, str]) -> str:
    """The stage of a traced device kernel whose HLO op is `op` (kernel_census's stage_map;
    kernel names may spell the instruction's ".N" as "_N"); COMMAND_BUFFER for a captured
    graph of kernels, "other" for an op the map lacks."""
    if op.startswith("command_buffer"):
        return COMMAND_BUFFER
    alt = re.sub(r"_(\d+)$", r".\1", op)
    return stage_map.get(op) or stage_map.get(alt) or "other"


def device_kernel_times(trace_dir: str, stage_map: Mapping[str, str]) -> dict[str, Any] | None:
    """Device kernels of a jax.profiler trace (GPU planes): count, summed time and time by
    stage (joined on the event's hlo_op stat, else its name). None where the trace holds no
    device plane (on a CPU the XLA ops run as host code)."""
    from jax.profiler import ProfileData

    files = sorted(Path(trace_dir).rglob("*.xplane.pb"))
    if not files:
        return None
    pd = ProfileData.from_file(str(files[-1]))
    kernels: list[tuple[str, float, float]] = []  # (hlo op, start ns, duration ns)
    for plane in pd.planes:
        if not plane.name.startswith("/device:GPU"):
            continue
        for line in plane.lines:
            if "stream" not in line.name.lower():
                continue
            for ev in line.events:
                stats = dict(ev.stats)
                op = str(stats.get("hlo_op", ev.name))
                kernels.append((op, float(ev.start_ns), float(ev.duration_ns)))
    if not kernels:
        return None
    by_stage: dict[str, float] = {}
    by_name: dict[str, float] = {}

    for op, _, dur in kernels:
        s = kernel_stage(op, stage_map)
        by_stage[s] = by_stage.get(s, 0.0) + dur
        by_name[op] = by_name.get(op, 0.0) + dur
    start = min(k[1] for k in kernels)
    end = max(k[1] + k[2] for k in kernels)
    top = sorted(by_name.items(), key=lambda kv: -kv[1])[:10]
    return {
        "kernels": len(kernels),
        "busy_ns": sum(k[2] for k in kernels),
        "span_ns": end - start,
        "by_stage_ns": by_stage,
        "top": [{"op": n, "stage": kernel_stage(n, stage_map), "ns": t} for n, t in top],
    }


def bench_profile(cfg: Any) -> dict[str, Any]:
    """One vmapped mjx.step of as_is and of `cfg.levers`' last lever at each of
    `cfg.profile_worlds`: the compiled step's kernel census (kernel_census), its wall time
    (median of `cfg.repeats` x 20 steps), and the device kernels of 10 traced steps by stage
    where the profiler records them (GPU)."""
    out: dict[str, Any] = {"rows": []}
    for name in dict.fromkeys(("as_is", cfg.levers[-1] if cfg.levers else "default")):
        sim = lever_sim(name, cfg.sim)
        m = build_model(sim)
        d0 = initial_data(m, "flat", sim.cpg)
        for n in cfg.profile_worlds:
            print(f"[bench] profile: {name}, {n} worlds", flush=True)
            out["rows"].append(
                {"lever": name, **_sizes(m, d0), **profile_step(m, d0, n, cfg.repeats)}
            )
            print("[bench] profile:\n" + "\n".join(profile_lines(out["rows"][-1])), flush=True)
    return out


def profile_step(m: mujoco.MjModel, d0: mujoco.MjData, n: int, repeats: int) -> dict[str, Any]:
    """bench_profile's figures of one model at `n` worlds."""
    from mujoco import mjx

    mx = mjx.put_model(m)
    dx = jax.tree.map(lambda a: jnp.broadcast_to(a, (n, *a.shape)), mjx.put_data(m, d0))
    compiled = jax.jit(lambda d: jax.vmap(mjx.step, in_axes=(None, 0))(mx, d)).lower(dx).compile()
    census = kernel_census(compiled.as_text())
    d = dx
    for _ in range(3):  # warm-up
        d = compiled(d)
    jax.block_until_ready(d)
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(20):
            d = compiled(d)
        jax.block_until_ready(d)
        walls.append((time.perf_counter() - t0) / 20)
    with tempfile.TemporaryDirectory() as tmp:
        with jax.profiler.trace(tmp):
            for _ in range(10):
                d = compiled(d)
            jax.block_until_ready(d)
        try:
            dev = device_kernel_times(tmp, census["stage_map"])
        except Exception as e:  # a profiler format change must not lose the rest
            dev = {"error": repr(e)}
    if dev and "kernels" in dev:  # per step
        for k in ("kernels", "busy_ns", "span_ns"):
            dev[k] = dev[k] / 10
        dev["by_stage_ns"] = {s: t / 10 for s, t in dev["by_stage_ns"].items()}
        dev["top"] = [{**t, "ns": t["ns"] / 10} for t in dev["top"]]
    return {
        "worlds": n,
        "kernels": census["kernels"],
        "longest_chain": census["longest_chain"],
        "kernels_by_stage": census["by_stage"],
        "step_ms": 1e3 * statistics.median(walls),
        "device": dev,
    }


# --- robust_cost: what sim.robust's k worlds per individual cost (issue 12) ----------------

# The batch counts as latency bound while k times the worlds take at most this many times k =
# 1's time: more worlds then ride along nearly free, as the issue argues for the GPU.
LATENCY_BOUND = 1.25


def robust_sims(cfg: Any) -> dict[str, SimConfig]:
    """ "off" (the paper's single evaluation, sim.robust disabled) and "k=<k>" for each of
    `cfg.robust_ks` (sim.robust enabled with that k, its other settings as configured)."""
    sims = {"off": dataclasses.replace(cfg.sim, robust=RobustConfig())}
    for k in cfg.robust_ks:
        robust = dataclasses.replace(cfg.sim.robust, enabled=True, k=k)
        sims[f"k={k}"] = dataclasses.replace(cfg.sim, robust=robust)
    return sims


def timed_evaluations(
    cfg: Any,
    part: str,
    programs: Any,
    horizon: float,
    sims: Mapping[str, SimConfig],
    make: Callable[..., Any] = make_evaluator,
) -> tuple[dict[str, dict[str, Any]], dict[str, Any], float, int]:
    """Each of `sims` as the whole batched evaluation of `programs` on `cfg.scenario` for
    `horizon` s, compiled first (on `cfg.compile_threads` threads), called once, then timed
    in turn in each of `cfg.repeats` rounds (a load change falls on all alike). Under
    sim.robust every individual gets the worlds drawn from PRNGKey(cfg.seed), the draw in the
    timed call as in training. Returns (rows by name: worlds counted from what the evaluation
    returned, first call, buffers, medians and physics steps per second; the first call's
    EvalResults; the compile seconds; the physics steps of the horizon). `make` builds the
    evaluator (make_evaluator's signature; a seam for tests)."""
    say = _say(part)
    sc = dataclasses.replace(SCENARIOS[cfg.scenario], duration_s=horizon)
    key = jax.random.PRNGKey(cfg.seed)
    lowered, args = {}, {}
    for name, sim in sims.items():
        say(f"lowering {name}")
        ev = make(sc, sim, gp=cfg.gp)
        args[name] = (programs, key) if sim.robust.enabled else (programs,)
        lowered[name] = jax.jit(ev).lower(*args[name])
    t0 = time.perf_counter()
    say(f"compiling {len(lowered)} evaluations")
    compiled = compile_all(lowered, cfg.compile_threads or os.cpu_count() or 1)
    compile_s = time.perf_counter() - t0
    say(f"compiled in {compile_s:.1f} s")
    rows: dict[str, dict[str, Any]] = {}
    results, calls = {}, {}
    for name, exe in compiled.items():
        t1 = time.perf_counter()
        results[name] = r = jax.device_get(jax.block_until_ready(exe(*args[name])))
        # [N, S] on the paper's path, [N, S, k] per world under sim.robust
        shape = (r.forward if r.worlds is None else r.worlds.forward).shape
        mem = exe.memory_analysis()
        rows[name] = {
            "setting": name,
            "worlds": math.prod(shape),
            "world_shape": list(shape),
            "first_call_s": time.perf_counter() - t1,
            "buffer_bytes": None
            if mem is None
            else mem.argument_size_in_bytes + mem.output_size_in_bytes + mem.temp_size_in_bytes,
        }
        calls[name] = lambda e=exe, a=args[name]: e(*a).fitness
        # a call cut off later still leaves this rough figure in the log
        say(f"{name}, {rows[name]['worlds']} worlds, first call {rows[name]['first_call_s']:.3f} s")
    times = interleaved(calls, cfg.repeats, say=say)
    steps = round(horizon / build_model(cfg.sim).opt.timestep)
    for name, ts in times.items():
        med = statistics.median(ts)
        rows[name].update(
            median_s=med,
            min_s=min(ts),
            times_s=ts,
            physics_steps_per_s=rows[name]["worlds"] * steps / med,
        )
    return rows, results, compile_s, steps


def bench_robust_cost(
    cfg: Any, programs: Any, horizon: float, make: Callable[..., Any] = make_evaluator
) -> dict[str, Any]:
    """Seconds per batched evaluation of the population (what a generation costs, less the
    variation step's milliseconds) on the paper's path and under sim.robust at each of
    `cfg.robust_ks` (timed_evaluations), with the ratios to k = 1 and to the paper's path and
    where the batch stops being latency bound."""
    rows, _, compile_s, steps = timed_evaluations(
        cfg, "robust_cost", programs, horizon, robust_sims(cfg), make
    )
    for name, row in rows.items():
        row["k"] = robust_k(name)
        row["over_off"] = row["median_s"] / rows["off"]["median_s"]
    base = "k=1" if "k=1" in rows else "off"
    for row in rows.values():
        row["over_k1"] = row["median_s"] / rows[base]["median_s"]
    up_to, end = latency_bound({r["k"]: r["over_k1"] for r in rows.values() if r["k"] is not None})
    sc = SCENARIOS[cfg.scenario]
    return {
        "population": int(programs.ops.shape[0]),
        "stages": sc.n_stages,
        "horizon_s": horizon,
        "physics_steps": steps,
        "baseline": base,
        "compile_s": compile_s,
        "latency_bound": LATENCY_BOUND,
        "latency_bound_up_to_k": up_to,
        "latency_bound_ends_at_k": end,
        "rows": list(rows.values()),
    }


def bench_finished_worlds(
    cfg: Any, programs: Any, horizon: float, make: Callable[..., Any] = make_evaluator
) -> dict[str, Any]:
    """sim.compact_levels (stop simulating finished worlds) at each of
    `cfg.compact_levels_timed`, against 0 (off) in the same run (timed_evaluations): seconds
    per batched evaluation, the share of world-periods the physics ran, and how far the
    outcomes move from off's (the same falls and v_nan; the forward differences: largest,
    median, share over 1 cm). Another batch size is another vectorisation of the same
    arithmetic, so float32 round-off differs, and a gait can grow it (as sharding does)."""
    sims = {
        f"levels={n}": dataclasses.replace(cfg.sim, compact_levels=n)
        for n in dict.fromkeys((0, *cfg.compact_levels_timed))
    }
    rows, results, compile_s, _ = timed_evaluations(
        cfg, "finished_worlds", programs, horizon, sims, make
    )
    off = results["levels=0"]
    for name, row in rows.items():
        r = results[name]
        row["levels"] = int(name.removeprefix("levels="))
        row["over_off"] = row["median_s"] / rows["levels=0"]["median_s"]
        row["simulated_share"] = 1.0 if r.simulated is None else float(r.simulated)
        row["same_fall"] = float(np.mean(r.fell == off.fell))
        row["same_invalid"] = float(np.mean(r.invalid == off.invalid))
        diff = np.abs(r.forward - off.forward)
        row["max_forward_diff_m"] = float(np.max(diff))
        row["median_forward_diff_m"] = float(np.median(diff))
        row["over_1cm"] = float(np.mean(diff > 0.01))
    return {
        "population": int(programs.ops.shape[0]),
        "stages": SCENARIOS[cfg.scenario].n_stages,
        "horizon_s": horizon,
        "fell_share": float(np.mean(off.fell)),
        "compile_s": compile_s,
        "rows": list(rows.values()),
    }


def finished_worlds_table(res: dict[str, Any]) -> list[str]:
    """bench_finished_worlds as table lines."""
    lines = [
        f"finished_worlds: population {res['population']}, {res['stages']} stage(s) of "
        f"{res['horizon_s']} s, {100 * res['fell_share']:.0f} % of worlds fall; seconds per "
        f"batched evaluation, medians; compile {res['compile_s']:.1f} s for all",
        f"{'setting':<10} {'worlds':>7} {'median s':>9} {'x off':>6} {'simulated':>10} "
        f"{'same fall':>10} {'same nan':>9} {'max dfwd m':>11} {'dfwd > 1 cm':>12}",
    ]
    for r in res["rows"]:
        lines.append(
            f"{r['setting']:<10} {r['worlds']:>7} {r['median_s']:>9.3f} {r['over_off']:>6.2f} "
            f"{100 * r['simulated_share']:>9.1f}% {100 * r['same_fall']:>9.1f}% "
            f"{100 * r['same_invalid']:>8.1f}% {r['max_forward_diff_m']:>11.4f} "
            f"{100 * r['over_1cm']:>11.1f}%"
        )
    return lines


def latency_bound(over: Mapping[int, float]) -> tuple[int | None, int | None]:
    """(the largest k still latency bound, the first k that is not) from each k's time over
    the baseline's: walking up k, the first ratio past LATENCY_BOUND ends the range (None:
    none of the k, or none past it)."""
    ks = sorted(over)
    end = next((k for k in ks if over[k] > LATENCY_BOUND), None)
    bound = [k for k in ks if end is None or k < end]
    return (bound[-1] if bound else None), end


def robust_k(name: str) -> int | None:
    """k of a robust_sims name ("k=8" -> 8), None for the paper's path ("off")."""
    return int(name.removeprefix("k=")) if name.startswith("k=") else None


def robust_cost_table(res: dict[str, Any]) -> list[str]:
    """bench_robust_cost as table lines: seconds per evaluation, worlds and ratios per k."""
    lines = [
        f"robust_cost: population {res['population']}, {res['stages']} stage(s) of "
        f"{res['horizon_s']} s ({res['physics_steps']} physics steps); seconds per batched "
        f"evaluation (= a generation less its variation step), medians; compile "
        f"{res['compile_s']:.1f} s for all",
        f"{'setting':<8} {'worlds':>7} {'median s':>9} {'min s':>8} {'first s':>8} "
        f"{'x ' + res['baseline']:>7} {'x off':>6} "
        f"{'steps/s':>11} {'MiB':>7}",
    ]
    for r in res["rows"]:
        mib = "-" if r["buffer_bytes"] is None else f"{r['buffer_bytes'] / 2**20:.0f}"
        lines.append(
            f"{r['setting']:<8} {r['worlds']:>7} {r['median_s']:>9.3f} {r['min_s']:>8.3f} "
            f"{r['first_call_s']:>8.3f} {r['over_k1']:>7.2f} {r['over_off']:>6.2f} "
            f"{r['physics_steps_per_s']:>11.3g} {mib:>7}"
        )
    up, end = res["latency_bound_up_to_k"], res["latency_bound_ends_at_k"]
    per = res["population"] * res["stages"]
    lines.append(
        f"latency bound (within {res['latency_bound']}x of {res['baseline']}): "
        + ("no k" if up is None else f"up to k = {up} ({per * up} worlds)")
        + ("" if end is None else f"; past it from k = {end} ({per * end} worlds)")
    )
    return lines


def check_settings(cfg: Any) -> None:
    """BenchConfig's issue-16 and robust_cost settings, checked when the config is made."""
    check_levers(cfg.levers, cfg.sim)
    for key in (
        "lever_worlds",
        "lever_c_worlds",
        "throughput_worlds",
        "profile_worlds",
        "robust_ks",
    ):
        if any(n < 1 for n in getattr(cfg, key)):
            raise ValueError(f"{key} must be >= 1 each, got {getattr(cfg, key)}")
    if any(n < 0 for n in cfg.compact_levels_timed):
        raise ValueError(f"compact_levels_timed must be >= 0 each, got {cfg.compact_levels_timed}")
    for key in ("compile_threads", "prepend_seeds"):
        if getattr(cfg, key) < 0:
            raise ValueError(f"{key} must be >= 0, got {getattr(cfg, key)}")


def throughput_table(res: dict[str, Any]) -> list[str]:
    lines = [
        f"throughput: physics only, {res['steps']} steps",
        f"{'lever':<28} {'worlds':>7} {'ms/step':>9} {'steps/s':>12} {'KiB/world':>10} "
        f"{'peak GiB':>9}",
    ]
    return lines + [throughput_line(r) for r in res["rows"]]


def throughput_line(r: dict[str, Any]) -> str:
    """One row of bench_throughput as a table line (also printed as soon as it is measured,
    so a part cut by a time limit keeps what it measured)."""
    per = r["buffer_bytes_per_world"]
    peak = r["peak_device_bytes"]
    return (
        f"{r['lever']:<28} {r['worlds']:>7} {r['step_ms']:>9.3f} "
        f"{r['physics_steps_per_s']:>12.0f} {'-' if per is None else f'{per / 1024:.1f}':>10} "
        f"{'-' if peak is None else f'{peak / 2**30:.2f}':>9}"
    )


def profile_table(res: dict[str, Any]) -> list[str]:
    lines = ["profile: one vmapped mjx.step"]
    for r in res["rows"]:
        lines += profile_lines(r)
    return lines


def profile_lines(r: dict[str, Any]) -> list[str]:
    """One row of bench_profile (a lever at one batch size) as table lines (also printed as
    soon as it is measured)."""
    lines = [
        f"  {r['lever']} (nv {r['nv']}, {r['ncon']} contact slots, {r['nefc']} rows), "
        f"{r['worlds']} worlds: {r['step_ms']:.3f} ms/step wall; {r['kernels']} kernels "
        f"(HLO), longest dependent chain {r['longest_chain']}"
    ]
    dev = r.get("device") or {}
    if "by_stage_ns" in dev:
        lines.append(
            f"    device: {dev['kernels']:.0f} kernels/step traced, busy "
            f"{dev['busy_ns'] / 1e6:.3f} ms of a {dev['span_ns'] / 1e6:.3f} ms span"
        )
    elif dev:
        lines.append(f"    device trace: {dev.get('error', 'none')}")
    else:
        lines.append("    device trace: no device kernels recorded (CPU)")
    traced = dev.get("by_stage_ns", {})
    stages = sorted({**r["kernels_by_stage"], **traced}, key=lambda s: -traced.get(s, 0))
    for s in stages:
        t = traced.get(s)
        ms = f"{t / 1e6:8.3f} ms" if t is not None else "       -"
        count = r["kernels_by_stage"].get(s)
        lines.append(f"    {s:<18} {'-' if count is None else count:>5} kernels {ms}")
    for t in dev.get("top", [])[:5]:
        lines.append(f"    top kernel {t['op']:<40} {t['stage']:<14} {t['ns'] / 1e3:8.1f} us")
    return lines


def tables(res: dict[str, Any]) -> list[str]:
    """The issue-16 parts of a bench result as table lines."""
    lines: list[str] = []
    if "levers" in res:
        lines += levers_table(res["levers"])
    if "lever_fidelity" in res:
        lines += lever_fidelity_table(res["lever_fidelity"])
    if "throughput" in res:
        lines += throughput_table(res["throughput"])
    if "profile" in res:
        lines += profile_table(res["profile"])
    if "robust_cost" in res:
        lines += robust_cost_table(res["robust_cost"])
    if "finished_worlds" in res:
        lines += finished_worlds_table(res["finished_worlds"])
    return lines
