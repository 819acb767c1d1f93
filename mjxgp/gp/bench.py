"""Micro-benchmark of the GP interpreter (called from ``python -m mjxgp.bench``)."""

from __future__ import annotations

import statistics
import time

import jax
import jax.numpy as jnp

from .init import ramped_half_and_half
from .interpreter import evaluate_batch, evaluate_lowered, lower
from .tokens import N_INPUTS, N_PROGRAMS, GPConfig, Programs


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
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f(progs, x).block_until_ready()
        times.append(time.perf_counter() - t0)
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


def _main() -> None:
    for r in compare_variants():
        shown = {k: (f"{v:.4g}" if isinstance(v, float) else v) for k, v in r.items()}
        print(shown)


if __name__ == "__main__":
    _main()
