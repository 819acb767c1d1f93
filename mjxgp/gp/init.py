"""Ramped half-and-half initialisation of whole populations (jit-compiled, vectorised)."""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp

from .parse import validate
from .tokens import N_PROGRAMS, GPConfig, Programs
from .tree import random_tree_from_bits, tree_bits


@partial(jax.jit, static_argnames=("cfg", "n"))
def ramped_half_and_half(key: jax.Array, cfg: GPConfig, n: int, sensors: jax.Array) -> Programs:
    """n random individuals -> Programs [n, 4, L].

    Individual i uses the full method when i is even and grow when odd; program j of individual
    i gets depth init_depth_min + ((i // 2) + j) % n_depths, so every depth and both methods
    occur in every program slot. ``sensors`` (bool, may be traced) picks the terminal set.
    """
    n_depths = cfg.init_depth_max - cfg.init_depth_min + 1
    i = jnp.arange(n)[:, None]
    j = jnp.arange(N_PROGRAMS)[None, :]
    depth = cfg.init_depth_min + ((i // 2) + j) % n_depths
    full = jnp.broadcast_to(i % 2 == 0, depth.shape)
    bits = jax.random.bits(key, (n, N_PROGRAMS, *tree_bits(cfg)), jnp.uint32)  # one draw
    build = partial(random_tree_from_bits, cfg=cfg)
    build = jax.vmap(jax.vmap(build, in_axes=(0, 0, 0, None)), in_axes=(0, 0, 0, None))
    return build(bits, depth, full, jnp.asarray(sensors, bool))


def init_population(
    key: jax.Array,
    cfg: GPConfig,
    n: int,
    sensors: bool | jax.Array,
    seeds: Programs | None = None,
) -> Programs:
    """Initial population Programs [n, 4, L]: the seed individuals ([s, 4, L], s <= n, e.g.
    parsed with parse_individual) first, the remaining n - s ramped half-and-half.

    Same key -> same population. ``sensors`` may be traced (vmap over controllers).
    """
    pop = ramped_half_and_half(key, cfg, n, sensors)
    if seeds is None:
        return pop
    s = seeds.ops.shape[0]
    if s > n:
        raise ValueError(f"{s} seeds do not fit a population of {n}")
    if seeds.ops.shape[1:] != (N_PROGRAMS, cfg.length):
        raise ValueError(f"seeds must be [s, {N_PROGRAMS}, {cfg.length}], got {seeds.ops.shape}")
    if not isinstance(seeds.ops, jax.core.Tracer):
        validate(seeds, cfg)  # loaded/parsed seeds: fail early with a readable message
    ops = pop.ops.at[:s].set(jnp.asarray(seeds.ops, jnp.int32))
    consts = pop.consts.at[:s].set(jnp.asarray(seeds.consts, jnp.float32))
    return Programs(ops, consts)
