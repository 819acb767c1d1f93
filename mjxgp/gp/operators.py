"""Selection and variation on postfix arrays, and one generation's variation step.

All operators are pure, jittable and vmappable; randomness comes only from integer arithmetic
on threefry words (drawn with one jax.random.bits call per function, which keeps compile time
down), so the same key gives bit-identical results on CPU and GPU. Every operator enforces
max_depth and L: it tries ``cfg.operator_attempts`` random points at once and takes the first
feasible one; if none is feasible the offspring is the (first) parent unchanged.
"""

from __future__ import annotations

import dataclasses
import math
from functools import partial

import jax
import jax.numpy as jnp

from .tokens import ERC, N_PROGRAMS, PAD, GPConfig, Programs
from .tree import (
    TreeInfo,
    bits_bernoulli,
    bits_grid_uniform,
    bits_int,
    random_tree_from_bits,
    tree_bits,
    tree_info,
)


def clean_fitness(fitness: jax.Array) -> jax.Array:
    """Non-finite fitness (nan, +-inf) -> -inf, i.e. worst."""
    return jnp.where(jnp.isfinite(fitness), fitness, -jnp.inf)


@partial(jax.jit, static_argnames=("n", "size"))
def tournament_select(key: jax.Array, fitness: jax.Array, n: int, size: int) -> jax.Array:
    """n tournament winners (indices int32[n]) among fitness [P]; higher is better,
    non-finite is worst; ties go to the first drawn contestant. Contestants are drawn with
    replacement."""
    return _tournament(jax.random.bits(key, (n, size), jnp.uint32), fitness)


def _tournament(bits: jax.Array, fitness: jax.Array) -> jax.Array:
    """Winners from uint32 words [n, size] (one word per contestant)."""
    fit = clean_fitness(fitness)
    contestants = bits_int(bits, fitness.shape[0])
    best = jnp.argmax(fit[contestants], axis=-1)
    return jnp.take_along_axis(contestants, best[:, None], axis=-1)[:, 0]


def _pick_nodes(bits: jax.Array, info: TreeInfo, p_internal: float | None) -> jax.Array:
    """k random node indices of one program from uint32 words [2, k]. p_internal=None:
    uniform over nodes; else a function node with probability p_internal (when the tree has
    one), else a leaf."""
    if p_internal is None:
        return bits_int(bits[1], info.length)
    internal = info.in_prog & (info.arity > 0)
    leaf = info.in_prog & (info.arity == 0)
    n_int, n_leaf = jnp.sum(internal), jnp.sum(leaf)
    want_int = (bits_bernoulli(bits[0], p_internal) & (n_int > 0)) | (n_leaf == 0)
    cls = jnp.where(want_int[:, None], internal[None, :], leaf[None, :])  # [k, L]
    rank = bits_int(bits[1], jnp.where(want_int, n_int, n_leaf))
    # index of the rank-th True in cls
    return jnp.argmax(jnp.cumsum(cls, axis=-1) > rank[:, None], axis=-1)


def _splice(p1: Programs, s1, e1, n1, p2: Programs, s2, e2) -> tuple[Programs, jax.Array]:
    """Replace tokens [s1, e1] of p1 by tokens [s2, e2] of p2 (one program each, [L]).
    Returns the result (truncated to L) and its true length."""
    L = p1.ops.shape[-1]
    len1 = e1 - s1 + 1
    len2 = e2 - s2 + 1
    new_n = n1 - len1 + len2
    t = jnp.arange(L)
    idx = jnp.where(t < s1, t, jnp.where(t < s1 + len2, L + s2 + (t - s1), t - len2 + len1))
    idx = jnp.clip(idx, 0, 2 * L - 1)
    ops = jnp.concatenate([p1.ops, p2.ops])[idx]
    consts = jnp.concatenate([p1.consts, p2.consts])[idx]
    keep = t < new_n
    return Programs(jnp.where(keep, ops, PAD), jnp.where(keep, consts, 0.0)), new_n


def _first_feasible(feasible: jax.Array) -> tuple[jax.Array, jax.Array]:
    return jnp.argmax(feasible), jnp.any(feasible)


def _rejections(len_ok: jax.Array, depth_ok: jax.Array) -> tuple[jax.Array, ...]:
    """Why an operator fell back, from its attempts' bool[k] limit checks: (by_length,
    by_depth, fell_back, first_too_long, first_too_deep). by_length: no attempt fitted both
    limits, but one fitted depth, so a larger L alone would have let it through; by_depth
    likewise for max_depth. Both can hold (one attempt too long, another too deep); neither
    when every attempt broke both limits. first_*: the first attempt, the one an unlimited
    operator would take, broke that limit (the limit changed the outcome)."""
    fell_back = ~jnp.any(len_ok & depth_ok)
    return (
        fell_back & jnp.any(depth_ok),
        fell_back & jnp.any(len_ok),
        fell_back,
        ~len_ok[0],
        ~depth_ok[0],
    )


def crossover(key: jax.Array, p1: Programs, p2: Programs, cfg: GPConfig) -> Programs:
    """Subtree crossover of two single programs ([L] each): a subtree of p1 (90/10
    function/leaf bias) is replaced by a subtree of p2. One child. Infeasible (depth or length
    over the limits) after cfg.operator_attempts point pairs -> p1 unchanged."""
    bits = jax.random.bits(key, _crossover_bits(cfg), jnp.uint32)
    return _crossover(bits, p1, p2, cfg)


def _crossover_bits(cfg: GPConfig) -> tuple[int, ...]:
    return (4, cfg.operator_attempts)


def _crossover(bits: jax.Array, p1: Programs, p2: Programs, cfg: GPConfig) -> Programs:
    return _crossover_why(bits, p1, p2, cfg)[0]


def _crossover_why(
    bits: jax.Array, p1: Programs, p2: Programs, cfg: GPConfig
) -> tuple[Programs, jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """_crossover plus the bool scalars of _rejections."""
    i1, i2 = tree_info(p1.ops), tree_info(p2.ops)
    a = _pick_nodes(bits[0:2], i1, cfg.p_internal)
    b = _pick_nodes(bits[2:4], i2, cfg.p_internal)
    s1, s2 = i1.start[a], i2.start[b]
    new_n = i1.length - (a - s1 + 1) + (b - s2 + 1)
    # the rest of p1 is already within max_depth; only the inserted branch can exceed it
    len_ok = new_n <= cfg.length
    depth_ok = i1.depth[a] - 1 + i2.height[b] <= cfg.max_depth
    j, ok = _first_feasible(len_ok & depth_ok)
    child, _ = _splice(p1, s1[j], a[j], i1.length, p2, s2[j], b[j])
    child = jax.tree.map(lambda c, p: jnp.where(ok, c, p), child, p1)
    return child, *_rejections(len_ok, depth_ok)


def subtree_mutation(key: jax.Array, p: Programs, sensors: jax.Array, cfg: GPConfig) -> Programs:
    """Replace a uniformly chosen subtree of one program ([L]) by a grow tree over the
    controller's terminal set, its depth limit drawn uniformly from 1..cfg.mutation_max_depth
    (1 = a single terminal, so mutation can also shrink). Infeasible -> p unchanged."""
    bits = jax.random.bits(key, _mutation_bits(cfg), jnp.uint32)
    return _subtree_mutation(bits, p, sensors, cfg)


def _mutation_bits(cfg: GPConfig) -> tuple[int, ...]:
    # rows 0-1: points (first k words), row 2 word 0: depth, rows 3-6: the new tree
    return (3 + tree_bits(cfg)[0], max(cfg.length, cfg.operator_attempts))


def _subtree_mutation(bits: jax.Array, p: Programs, sensors: jax.Array, cfg: GPConfig):
    return _subtree_mutation_why(bits, p, sensors, cfg)[0]


def _subtree_mutation_why(
    bits: jax.Array, p: Programs, sensors: jax.Array, cfg: GPConfig
) -> tuple[Programs, jax.Array, jax.Array, jax.Array, jax.Array, jax.Array]:
    """_subtree_mutation plus the bool scalars of _rejections."""
    k = cfg.operator_attempts
    info = tree_info(p.ops)
    depth = 1 + bits_int(bits[2, 0], cfg.mutation_max_depth)
    tree = bits[3:, : cfg.length]
    new = random_tree_from_bits(tree, depth, jnp.bool_(False), sensors, cfg)
    ni = tree_info(new.ops)
    a = _pick_nodes(bits[0:2, :k], info, None)
    s = info.start[a]
    new_n = info.length - (a - s + 1) + ni.length
    len_ok = new_n <= cfg.length
    depth_ok = info.depth[a] - 1 + ni.tree_depth <= cfg.max_depth
    j, ok = _first_feasible(len_ok & depth_ok)
    child, _ = _splice(p, s[j], a[j], info.length, new, jnp.int32(0), ni.length - 1)
    child = jax.tree.map(lambda c, q: jnp.where(ok, c, q), child, p)
    return child, *_rejections(len_ok, depth_ok)


def point_mutation(key: jax.Array, p: Programs, cfg: GPConfig) -> Programs:
    """Perturb every ERC of a program ([..., L]) by uniform(-w, w), clipped to the ERC range."""
    return _point_mutation(jax.random.bits(key, p.consts.shape, jnp.uint32), p, cfg)


def _point_mutation(bits: jax.Array, p: Programs, cfg: GPConfig) -> Programs:
    w = cfg.point_mutation_width
    delta = bits_grid_uniform(bits, -w, w)
    consts = jnp.clip(p.consts + delta, cfg.erc_min, cfg.erc_max)
    return Programs(p.ops, jnp.where(p.ops == ERC, consts, p.consts))


def _set_slot(pop: Programs, slot: jax.Array, new: Programs, do: jax.Array) -> Programs:
    """pop [P, 4, L]; replace program ``slot[i]`` of individual i by new[i] where do[i]."""
    mask = (jnp.arange(N_PROGRAMS)[None, :] == slot[:, None]) & do[:, None]
    return jax.tree.map(lambda o, n: jnp.where(mask[..., None], n[:, None, :], o), pop, new)


def _get_slot(pop: Programs, slot: jax.Array) -> Programs:
    return jax.tree.map(lambda x: jnp.take_along_axis(x, slot[:, None, None], 1)[:, 0], pop)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class VariationStats:
    """What limited one generation's variation step; every field a f32 share in [0, 1]
    (scalars; vmapped calls add the leading axes, e.g. [R] or [R, C]).

    Shares of the varied (non-elite) offspring, P - elitism of them:
      crossover_length:  crossover was drawn and fell back to parent 1, and some attempted
                         point pair fitted max_depth: the length limit L is what stopped it
      crossover_depth:   crossover fell back and some pair fitted L: max_depth stopped it
      crossover_fallback: crossover was drawn and fell back, for any reason (>= each above;
                         a fallback can count in both, or in neither when every pair broke
                         both limits)
      crossover_length_first: crossover was drawn and its first point pair (the one an
                         unlimited operator takes) was too long, so L changed the outcome:
                         a later pair was used or it fell back
      crossover_depth_first: the same for max_depth
      mutation_length, mutation_depth, mutation_fallback, mutation_length_first,
      mutation_depth_first: the same for subtree mutation
    Share of all P offspring (elites included: it describes the new population):
      near_length_limit: individuals whose longest program has >= 90 % of L tokens
    """

    crossover_length: jax.Array
    crossover_depth: jax.Array
    crossover_fallback: jax.Array
    crossover_length_first: jax.Array
    crossover_depth_first: jax.Array
    mutation_length: jax.Array
    mutation_depth: jax.Array
    mutation_fallback: jax.Array
    mutation_length_first: jax.Array
    mutation_depth_first: jax.Array
    near_length_limit: jax.Array


NEAR_LIMIT = 0.9  # "near the length limit": at least this share of L tokens


def next_generation(
    key: jax.Array,
    programs: Programs,
    fitness: jax.Array,
    cfg: GPConfig,
    sensors: bool | jax.Array,
) -> Programs:
    """One generation's variation step: Programs [P, 4, L], fitness f32[P] -> Programs [P, 4, L].

    Offspring 0..elitism-1 are the best individuals unchanged (stable order). Every other
    offspring is a tournament winner (size cfg.tournament_size) that, with p_crossover, gets one
    random program slot crossed with the same slot of a second tournament winner, then, with
    p_mutation, one random slot subtree-mutated, then, with p_point_mutation, one random slot's
    ERCs perturbed. Pure and jittable (cfg static); vmap over independent runs with keys [R],
    programs [R, P, 4, L], fitness [R, P], sensors [R].

    ``next_generation_with_stats`` without the stats (under jit they are dead code, and the
    offspring are the same bits).
    """
    return next_generation_with_stats(key, programs, fitness, cfg, sensors)[0]


def next_generation_with_stats(
    key: jax.Array,
    programs: Programs,
    fitness: jax.Array,
    cfg: GPConfig,
    sensors: bool | jax.Array,
) -> tuple[Programs, VariationStats]:
    """``next_generation`` that also reports what limited it (``VariationStats``).

    key, programs [P, 4, L], fitness f32[P], sensors bool -> (Programs [P, 4, L] identical to
    ``next_generation``'s, VariationStats of f32 scalars). Pure and jittable (cfg static);
    vmap like next_generation: ``jax.vmap(next_generation_with_stats, in_axes=(0, 0, 0, None,
    0))`` gives Programs [R, P, 4, L] and stats fields f32[R].
    """
    P, L = programs.ops.shape[0], cfg.length
    sensors = jnp.asarray(sensors, bool)
    bits = _step_bits(key, P, cfg)
    flags = bits["flags"]

    a = _tournament(bits["tour_a"], fitness)
    b = _tournament(bits["tour_b"], fitness)
    child = jax.tree.map(lambda x: x[a], programs)

    do_cx = bits_bernoulli(flags[:, 0], cfg.p_crossover)
    slot = bits_int(flags[:, 1], N_PROGRAMS)
    p1 = _get_slot(child, slot)
    p2 = _get_slot(jax.tree.map(lambda x: x[b], programs), slot)
    crossed, *cx_why = jax.vmap(partial(_crossover_why, cfg=cfg))(bits["cx"], p1, p2)
    child = _set_slot(child, slot, crossed, do_cx)

    do_mut = bits_bernoulli(flags[:, 2], cfg.p_mutation)
    slot = bits_int(flags[:, 3], N_PROGRAMS)
    mut, *mut_why = jax.vmap(partial(_subtree_mutation_why, sensors=sensors, cfg=cfg))(
        bits["mut"], _get_slot(child, slot)
    )
    child = _set_slot(child, slot, mut, do_mut)

    if cfg.p_point_mutation > 0:
        do_pm = bits_bernoulli(flags[:, 4], cfg.p_point_mutation)
        slot = bits_int(flags[:, 5], N_PROGRAMS)
        pm = _point_mutation(bits["pm"], _get_slot(child, slot), cfg)
        child = _set_slot(child, slot, pm, do_pm)

    e = min(cfg.elitism, P)
    if e > 0:
        order = jnp.argsort(-clean_fitness(fitness), stable=True)[:e]
        child = jax.tree.map(lambda c, x: c.at[:e].set(x[order]), child, programs)

    return child, _variation_stats(child, e, do_cx, cx_why, do_mut, mut_why, L)


def _step_bits(key: jax.Array, P: int, cfg: GPConfig) -> dict[str, jax.Array]:
    """Every random word of one generation's variation, uint32[P, ...] per use: two
    tournaments, six flags (crossover, mutation and point mutation: whether and which slot),
    and the words of crossover, subtree mutation and point mutation. Drawn in one threefry call
    (see tree.py: compile time)."""
    T, L = cfg.tournament_size, cfg.length
    layout = {
        "tour_a": (T,),
        "tour_b": (T,),
        "flags": (6,),
        "cx": _crossover_bits(cfg),
        "mut": _mutation_bits(cfg),
        "pm": (L,),
    }
    sizes = {name: math.prod(shape) for name, shape in layout.items()}
    words = jax.random.bits(key, (P, sum(sizes.values())), jnp.uint32)
    bits, at = {}, 0
    for name, shape in layout.items():
        bits[name] = words[:, at : at + sizes[name]].reshape(P, *shape)
        at += sizes[name]
    return bits


def _variation_stats(
    child: Programs,
    e: int,
    do_cx: jax.Array,
    cx_why: list[jax.Array],
    do_mut: jax.Array,
    mut_why: list[jax.Array],
    L: int,
) -> VariationStats:
    """The shares of the varied (non-elite) children whose crossover or mutation a limit
    rejected, each reason apart (``*_why`` bool[P] each), and of the children near ``L``."""
    P = child.ops.shape[0]
    # elites are overwritten, so their (discarded) variation is not counted
    varied = jnp.arange(P) >= e

    def share(flag: jax.Array) -> jax.Array:
        return jnp.sum(flag & varied, dtype=jnp.float32) / max(P - e, 1)

    longest = jnp.max(jnp.sum(child.ops != PAD, axis=-1), axis=-1)  # [P]
    return VariationStats(
        *(share(do_cx & w) for w in cx_why),
        *(share(do_mut & w) for w in mut_why),
        near_length_limit=jnp.mean(longest >= math.ceil(NEAR_LIMIT * L), dtype=jnp.float32),
    )


next_generation_jit = jax.jit(next_generation, static_argnames=("cfg",))
