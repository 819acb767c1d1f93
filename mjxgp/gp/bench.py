"""Micro-benchmarks of the GP engine (``interpreter_throughput`` is called from
``python -m mjxgp.bench``), and the program-length study of issue 10: ``length_costs`` (what a
longer L costs the interpreter and the variation step) and ``length_binding`` (how often L
rather than max_depth stops crossover and mutation). ``python -m mjxgp.gp.bench --help``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from collections.abc import Callable, Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxgp.timing import repeat_times

from .init import init_population, ramped_half_and_half
from .interpreter import evaluate_batch, evaluate_lowered, lower
from .operators import next_generation, next_generation_with_stats
from .parse import parse_population
from .tokens import N_INPUTS, N_PROGRAMS, PAD, GPConfig, Programs
from .tree import tree_info


def interpreter_throughput(
    n_programs: int = 4000,
    L: int = 64,
    repeats: int = 5,
    unroll: int = 1,
    dispatch: str = "select",
    seed: int = 0,
    method: str = "lowered",
) -> dict:
    """Time ``evaluate_batch`` on n_programs random programs of length L with one input
    vector each (the cost does not depend on the program: every token slot is executed).

    method "lowered": ``lower`` once (timed apart as ``lower_s``), then ``evaluate_lowered``
    (the physics-loop path); "stack": the stack machine ``evaluate_batch``.

    Returns a dict with the settings, ``compile_s`` (first call, includes tracing),
    ``median_s`` / ``min_s`` of ``repeats`` timed calls, and ``tokens_per_s`` =
    n_programs * L / median_s (programs x tokens evaluated per second), plus the backend.
    """
    cfg = GPConfig(length=L, unroll=unroll, dispatch=dispatch)
    n_ind = -(-n_programs // N_PROGRAMS)
    pop = ramped_half_and_half(jax.random.key(seed), cfg, n_ind, True)
    progs = Programs(pop.ops.reshape(-1, L)[:n_programs], pop.consts.reshape(-1, L)[:n_programs])
    x = jax.random.normal(jax.random.key(seed + 1), (n_programs, N_INPUTS), jnp.float32)
    lower_s = 0.0
    if method == "lowered":
        lower(progs).ops.block_until_ready()  # compile
        t0 = time.perf_counter()
        progs = lower(progs)
        progs.left.block_until_ready()
        lower_s = time.perf_counter() - t0
        f = jax.jit(lambda p, x: evaluate_lowered(p, x, cfg))
    elif method == "stack":
        f = jax.jit(lambda p, x: evaluate_batch(p, x, cfg))
    else:
        raise ValueError(f"method must be 'lowered' or 'stack', got {method!r}")
    t0 = time.perf_counter()
    f(progs, x).block_until_ready()
    compile_s = time.perf_counter() - t0
    times = repeat_times(lambda: f(progs, x), repeats)
    med = statistics.median(times)
    return {
        "n_programs": n_programs,
        "L": L,
        "unroll": unroll,
        "dispatch": dispatch,
        "method": method,
        "lower_s": lower_s,
        "backend": jax.default_backend(),
        "device": str(jax.devices()[0]),
        "compile_s": compile_s,
        "median_s": med,
        "min_s": min(times),
        "tokens_per_s": n_programs * L / med,
        "programs_per_s": n_programs / med,
    }


def compare_variants(
    n_programs: int = 4000, L: int = 64, repeats: int = 5, unrolls: tuple[int, ...] = (1, 4)
) -> list[dict]:
    """interpreter_throughput for method x dispatch (select, switch) x unroll factors."""
    return [
        interpreter_throughput(n_programs, L, repeats, unroll=u, dispatch=d, method=m)
        for m in ("lowered", "stack")
        for d in ("select", "switch")
        for u in unrolls
    ]


# ---- program length (issue 10) ---------------------------------------------------------------
def _population(
    cfg: GPConfig, n: int, seeds: Sequence[Sequence[str]] | None, sensors: bool, seed: int
) -> Programs:
    """n individuals: the parsed seed texts first, the rest ramped half-and-half."""
    parsed = None if not seeds else parse_population([list(t) for t in seeds], cfg, sensors)
    return init_population(jax.random.key(seed), cfg, n, sensors, seeds=parsed)


def _compiled(f: Callable, *args: Any) -> tuple[Any, float]:
    """AOT-compile jitted f for args; returns (executable, seconds to trace + compile)."""
    t0 = time.perf_counter()
    exe = f.lower(*args).compile()
    return exe, time.perf_counter() - t0


def _memory(exe: Any) -> dict[str, int | None]:
    """Argument / output / temporary bytes of a compiled executable (None where the backend
    reports nothing)."""
    try:
        m = exe.memory_analysis()
    except Exception:  # noqa: BLE001 - optional on some backends
        m = None
    keys = ("argument_size_in_bytes", "output_size_in_bytes", "temp_size_in_bytes")
    return {k: (None if m is None else int(getattr(m, k))) for k in keys}


def _timed(f: Callable[[], Any], repeats: int) -> dict[str, float]:
    times = repeat_times(f, repeats)  # compiled ahead (_compiled): no warm-up call
    return {"median_s": statistics.median(times), "min_s": min(times), "times_s": times}


def length_costs(
    lengths: Sequence[int] = (64, 128, 256),
    n_programs: int = 4000,
    population: int = 500,
    repeats: int = 5,
    seeds: Sequence[Sequence[str]] | None = None,
    seed: int = 0,
) -> list[dict[str, Any]]:
    """Cost of the program length L, one dict per L (every figure measured in this call).

    interpreter (n_programs random programs, one input vector each): ``lower`` and
    ``evaluate_lowered`` (the rollout's path: lower once per evaluation, evaluate every control
    step) and the stack machine ``evaluate_batch``; compile seconds (trace + XLA) of each, the
    median of ``repeats`` calls, the bytes of the lowered arrays and the compiled temporaries.
    variation: ``next_generation`` (controller 1) jitted at ``population`` individuals (the
    seeds first, then ramped half-and-half): compile seconds, median step, temporaries.
    ``ratio_*`` keys are each median against the first L of ``lengths``.
    """
    rows = [_costs_at(L, n_programs, population, repeats, seeds, seed) for L in lengths]
    for row in rows:
        for part in ("lower", "lowered", "stack_machine", "variation"):
            row[f"ratio_{part}"] = row[part]["median_s"] / rows[0][part]["median_s"]
    return rows


def _costs_at(
    L: int,
    n_programs: int,
    population: int,
    repeats: int,
    seeds: Sequence[Sequence[str]] | None,
    seed: int,
) -> dict[str, Any]:
    cfg = GPConfig(length=L)
    n_ind = -(-n_programs // N_PROGRAMS)
    pop = ramped_half_and_half(jax.random.key(seed), cfg, n_ind, True)
    progs = Programs(pop.ops.reshape(-1, L)[:n_programs], pop.consts.reshape(-1, L)[:n_programs])
    x = jax.random.normal(jax.random.key(seed + 1), (n_programs, N_INPUTS), jnp.float32)
    row: dict[str, Any] = {"L": L, "stack": cfg.stack, "n_programs": n_programs}

    lower_exe, row["lower_compile_s"] = _compiled(lower, progs)
    row["lower"] = _timed(lambda: lower_exe(progs), repeats)
    low = lower_exe(progs)
    row["lowered_bytes"] = sum(int(v.nbytes) for v in (low.ops, low.consts, low.left))
    ev_low = jax.jit(lambda p, x: evaluate_lowered(p, x, cfg))
    low_exe, row["lowered_compile_s"] = _compiled(ev_low, low, x)
    row["lowered"] = _timed(lambda: low_exe(low, x), repeats)
    row["lowered_memory"] = _memory(low_exe)
    ev_stack = jax.jit(lambda p, x: evaluate_batch(p, x, cfg))
    stack_exe, row["stack_compile_s"] = _compiled(ev_stack, progs, x)
    row["stack_machine"] = _timed(lambda: stack_exe(progs, x), repeats)
    row["stack_memory"] = _memory(stack_exe)

    vpop = _population(cfg, population, seeds, False, seed)
    fit = jax.random.normal(jax.random.key(seed + 2), (population,))
    step = jax.jit(lambda k, p, f: next_generation(k, p, f, cfg, False))
    key = jax.random.key(seed + 3)
    var_exe, row["variation_compile_s"] = _compiled(step, key, vpop, fit)
    row["variation"] = _timed(lambda: var_exe(key, vpop, fit), repeats)
    row["variation_memory"] = _memory(var_exe)
    row["population_bytes"] = int(vpop.ops.nbytes + vpop.consts.nbytes)
    print(
        f"[gp.bench] L={L}: lowered {row['lowered']['median_s'] * 1e3:.2f} ms, "
        f"stack {row['stack_machine']['median_s'] * 1e3:.2f} ms, "
        f"variation {row['variation']['median_s'] * 1e3:.1f} ms "
        f"(compile {row['variation_compile_s']:.1f} s)",
        flush=True,
    )
    return row


def _size_fitness(key: jax.Array, pop: Programs) -> jax.Array:
    """Bloat worst case: tokens of the whole individual, plus noise below one token to
    break ties at random."""
    size = jnp.sum(pop.ops != PAD, axis=(1, 2)).astype(jnp.float32)
    return size + jax.random.uniform(key, size.shape)


def _random_fitness(key: jax.Array, pop: Programs) -> jax.Array:
    return jax.random.normal(key, (pop.ops.shape[0],))


FITNESSES: dict[str, Callable[[jax.Array, Programs], jax.Array]] = {
    "size": _size_fitness,
    "random": _random_fitness,
}


def length_binding(
    lengths: Sequence[int] = (64, 128, 256),
    generations: int = 100,
    population: int = 500,
    fitness: str = "size",
    seeds: Sequence[Sequence[str]] | None = None,
    sensors: bool = False,
    seed: int = 0,
    max_depth: int = 25,
) -> list[dict[str, Any]]:
    """Run the variation step alone for ``generations`` (population: seeds first, then
    ramped half-and-half) under a fitness from ``FITNESSES`` ("size": bigger is fitter,
    the bloat worst case; "random") and report, per L, ``VariationStats`` averaged over the
    generations (``mean``) and of the last 10 (``last10``), and the final population's
    program length and depth distribution (quantiles over all P x 4 programs) with the share
    of programs within 90 % of L and at max_depth."""
    return [
        _binding_at(L, generations, population, fitness, seeds, sensors, seed, max_depth)
        for L in lengths
    ]


def _binding_at(
    L: int,
    generations: int,
    population: int,
    fitness: str,
    seeds: Sequence[Sequence[str]] | None,
    sensors: bool,
    seed: int,
    max_depth: int,
) -> dict[str, Any]:
    fit_fn = FITNESSES[fitness]
    cfg = GPConfig(length=L, max_depth=max_depth)
    pop0 = _population(cfg, population, seeds, sensors, seed)

    def gen(pop: Programs, k: jax.Array) -> tuple[Programs, Any]:
        kf, kv = jax.random.split(k)
        return next_generation_with_stats(kv, pop, fit_fn(kf, pop), cfg, sensors)

    # the whole run is one scan: no per-generation dispatch, one compile per L
    run = jax.jit(lambda key, pop: jax.lax.scan(gen, pop, jax.random.split(key, generations)))
    t0 = time.perf_counter()
    final, stats = jax.block_until_ready(run(jax.random.key(seed + 1), pop0))
    wall = time.perf_counter() - t0
    per_gen = {f.name: np.asarray(getattr(stats, f.name)) for f in dataclasses.fields(stats)}
    info = tree_info(final.ops)
    n, d = np.asarray(info.length).ravel(), np.asarray(info.tree_depth).ravel()
    q = (0.5, 0.9, 0.99, 1.0)
    row = {
        "L": L,
        "max_depth": max_depth,
        "fitness": fitness,
        "generations": generations,
        "population": population,
        "wall_s_with_compile": wall,
        "mean": {k: float(v.mean()) for k, v in per_gen.items()},
        "last10": {k: float(v[-10:].mean()) for k, v in per_gen.items()},
        "length_quantiles": dict(zip(map(str, q), np.quantile(n, q).tolist(), strict=True)),
        "depth_quantiles": dict(zip(map(str, q), np.quantile(d, q).tolist(), strict=True)),
        "programs_near_length_limit": float(np.mean(n >= np.ceil(0.9 * L))),
        "programs_at_max_depth": float(np.mean(d >= max_depth)),
        "per_generation": {k: v.tolist() for k, v in per_gen.items()},
    }
    m, lq = row["mean"], row["length_quantiles"]
    print(
        f"[gp.bench] L={L} {fitness}: fell back for length/depth: cx "
        f"{100 * m['crossover_length']:.2f}/{100 * m['crossover_depth']:.2f} %, mut "
        f"{100 * m['mutation_length']:.2f}/{100 * m['mutation_depth']:.2f} %; first try too "
        f"long/deep: cx {100 * m['crossover_length_first']:.1f}/"
        f"{100 * m['crossover_depth_first']:.1f} %, mut {100 * m['mutation_length_first']:.1f}/"
        f"{100 * m['mutation_depth_first']:.1f} %; "
        f"final length p50/p90/max {lq['0.5']:.0f}/{lq['0.9']:.0f}/{lq['1.0']:.0f}, "
        f"depth max {row['depth_quantiles']['1.0']:.0f} ({wall:.0f} s)",
        flush=True,
    )
    return row


def _seed_texts(n: int) -> list[tuple[str, ...]]:
    # the robot's seed gaits; imported here only so that the GP engine stays robot-free
    from mjxgp.sim.gait import seed_texts

    return [tuple(t) for t in seed_texts(n)]


def _main(argv: Sequence[str] | None = None) -> None:
    ap = argparse.ArgumentParser(
        prog="python -m mjxgp.gp.bench",
        description="GP engine benchmarks. part=variants: interpreter dispatch/unroll "
        "variants (the default); lengths: cost of L (length_costs); binding: how often L "
        "vs max_depth rejects variation (length_binding, for each --fitness).",
    )
    ap.add_argument(
        "part", nargs="?", default="variants", choices=("variants", "lengths", "binding")
    )
    ap.add_argument("--lengths", type=int, nargs="+", default=[64, 128, 256])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--n-programs", type=int, default=4000)
    ap.add_argument("--population", type=int, default=500)
    ap.add_argument("--generations", type=int, default=100)
    ap.add_argument("--fitness", nargs="+", default=["size", "random"], choices=list(FITNESSES))
    ap.add_argument("--seeds", type=int, default=10, help="seed gaits first (0: none)")
    ap.add_argument("--json", default=None, help="write every result to this file")
    args = ap.parse_args(argv)
    meta = {"backend": jax.default_backend(), "device": str(jax.devices()[0]), "args": vars(args)}
    seeds = _seed_texts(args.seeds) if args.seeds else None
    if args.part == "variants":
        out: Any = compare_variants(args.n_programs, args.lengths[0], args.repeats)
        for r in out:
            print({k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()})
    elif args.part == "lengths":
        out = length_costs(args.lengths, args.n_programs, args.population, args.repeats, seeds)
    else:
        out = {
            f: length_binding(args.lengths, args.generations, args.population, f, seeds)
            for f in args.fitness
        }
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"meta": meta, "results": out}, fh, indent=1)


if __name__ == "__main__":
    _main()
