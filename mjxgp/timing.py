"""Wall-clock timing of JAX calls, the one loop every benchmark uses (no mjxgp imports, so
any layer's bench may call it). Each call is waited for with ``jax.block_until_ready``."""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Hashable, Mapping
from typing import Any

import jax


def repeat_times(fn: Callable[[], Any], repeats: int) -> list[float]:
    """Seconds of each of ``repeats`` calls of ``fn``, each waited for."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return times


def timed(fn: Callable[[], Any], repeats: int) -> dict[str, Any]:
    """First call (compile included) apart, then the median and min of ``repeats`` calls."""
    first = repeat_times(fn, 1)[0]
    times = repeat_times(fn, repeats)
    med = statistics.median(times)
    return {
        "first_call_s": first,
        "compile_s": max(first - med, 0.0),
        "median_s": med,
        "min_s": min(times),
        "times_s": times,
    }


def interleaved(
    calls: Mapping[Hashable, Callable[[], Any]],
    repeats: int,
    say: Callable[[str], None] | None = None,
) -> dict[Any, list]:
    """Seconds of ``repeats`` rounds over every call in turn, so that a change of load falls
    on all of them alike; ``{key: [seconds per round]}``. Warm the calls up first. ``say``
    gets a line per timed call as it ends, so a run cut off midway leaves what it measured."""
    times: dict[Any, list[float]] = {k: [] for k in calls}
    for r in range(repeats):
        for key, call in calls.items():
            times[key] += repeat_times(call, 1)
            if say is not None:
                say(f"round {r + 1}/{repeats}, {key}: {times[key][-1]:.4f} s")
    return times
