"""Initialisation and variation: validity, limits, determinism, terminal sets, vmap."""

from __future__ import annotations

import hashlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxgp import gp
from mjxgp.gp import tokens as T

# one config for all test modules (jit caches are shared); point mutation on to cover it
CFG = gp.GPConfig(p_point_mutation=0.1)
P = 32
# sha256 prefix of one next_generation_jit result (test_next_generation_unchanged_by_stats),
# recorded with the implementation before next_generation_with_stats existed, at L = 128
_FINGERPRINT = "6bc4ecbdbe705fcd"


def _sensor_tokens(pop: gp.Programs) -> int:
    return int(np.isin(np.asarray(pop.ops), T.SENSOR_OPS).sum())


@pytest.fixture(scope="module")
def evolved():
    """20 generations at population 32 for both controllers; fitness rewards length so the
    depth/length limits are actually reached."""
    out = {}
    for sensors in (False, True):
        pop = gp.init_population(jax.random.key(3), CFG, P, sensors)
        history = [pop]
        key = jax.random.key(11)
        for _ in range(20):
            key, k, kf = jax.random.split(key, 3)
            size = jnp.sum(pop.ops != T.PAD, axis=(1, 2)).astype(jnp.float32)
            fit = size + jax.random.normal(kf, (P,))
            pop = gp.next_generation_jit(k, pop, fit, CFG, sensors)
            history.append(pop)
        out[sensors] = history
    return out


def test_every_generation_valid_within_limits(evolved):
    for history in evolved.values():
        for pop in history:
            gp.validate(pop, CFG)
            assert bool(gp.is_valid(pop, CFG).all())
            info = gp.tree_info(pop.ops)
            assert int(info.tree_depth.max()) <= CFG.max_depth
            assert int(info.length.max()) <= CFG.length
    # selection pressure on size must have produced big programs: the limits were exercised
    last = gp.tree_info(evolved[True][-1].ops)
    assert int(last.length.max()) > CFG.length // 2


def test_controller1_never_has_sensor_tokens(evolved):
    assert all(_sensor_tokens(pop) == 0 for pop in evolved[False])
    assert _sensor_tokens(evolved[True][-1]) > 0


def test_same_key_same_population():
    a = gp.init_population(jax.random.key(5), CFG, P, True)
    b = gp.init_population(jax.random.key(5), CFG, P, True)
    c = gp.init_population(jax.random.key(6), CFG, P, True)
    np.testing.assert_array_equal(a.ops, b.ops)
    np.testing.assert_array_equal(a.consts, b.consts)
    assert not np.array_equal(a.ops, c.ops)
    fit = jnp.arange(P, dtype=jnp.float32)
    n1 = gp.next_generation_jit(jax.random.key(9), a, fit, CFG, True)
    n2 = gp.next_generation_jit(jax.random.key(9), b, fit, CFG, True)
    np.testing.assert_array_equal(n1.ops, n2.ops)
    np.testing.assert_array_equal(n1.consts, n2.consts)


def test_ramped_half_and_half_depth_spread():
    pop = gp.init_population(jax.random.key(1), CFG, P, True)
    depth = np.asarray(gp.tree_info(pop.ops).tree_depth)  # [P, 4]
    full = np.arange(P) % 2 == 0
    i, j = np.meshgrid(np.arange(P), np.arange(4), indexing="ij")
    target = CFG.init_depth_min + ((i // 2) + j) % (CFG.init_depth_max - CFG.init_depth_min + 1)
    # full trees reach exactly their depth; grow trees stay within it and have a function root
    np.testing.assert_array_equal(depth[full], target[full])
    assert np.all(depth[~full] <= target[~full])
    assert np.all(depth[~full] >= 2)
    assert set(np.unique(depth[full])) == set(range(CFG.init_depth_min, CFG.init_depth_max + 1))
    # grow gives a spread of depths for the same target
    assert len(np.unique(depth[~full])) >= 3
    # ERC values in range and on the ERC tokens only
    ops, consts = np.asarray(pop.ops), np.asarray(pop.consts)
    erc = consts[ops == T.ERC]
    assert erc.size > 0 and erc.min() >= -60 and erc.max() <= 60
    assert np.all(consts[ops != T.ERC] == 0)


def test_seeds_come_first():
    seeds = gp.parse_population(
        [["sin(phi)", "0.1", "cos(phi) * 0.5", "z"], ["phi", "phidot", "z", "pi/2"]], CFG, False
    )
    pop = gp.init_population(jax.random.key(2), CFG, P, False, seeds=seeds)
    np.testing.assert_array_equal(pop.ops[:2], seeds.ops)
    np.testing.assert_array_equal(pop.consts[:2], seeds.consts)
    gp.validate(pop, CFG)


def test_elitism_and_nonfinite_fitness(evolved):
    pop = evolved[True][5]
    fit = np.full(P, np.nan, np.float32)
    fit[7] = 3.0
    fit[3] = np.inf  # non-finite counts as worst, even +inf
    new = gp.next_generation_jit(jax.random.key(0), pop, jnp.asarray(fit), CFG, True)
    np.testing.assert_array_equal(new.ops[0], pop.ops[7])
    # tournaments never pick a non-finite individual while a finite one is drawn
    winners = gp.tournament_select(jax.random.key(1), jnp.asarray(fit), 1000, 10)
    drawn_7 = np.asarray(winners) == 7
    assert drawn_7.mean() > 0.2


def test_tournament_prefers_fitter():
    fit = jnp.arange(64, dtype=jnp.float32)
    w = np.asarray(gp.tournament_select(jax.random.key(0), fit, 2000, 10))
    assert w.mean() > 50  # expected max of 10 uniform draws ~ 58


def test_crossover_and_mutation_pieces(evolved):
    pop = evolved[True][10]
    p1, p2 = pop[:, 0], pop[::-1, 0]
    keys = jax.random.split(jax.random.key(4), P)
    cx = jax.jit(jax.vmap(lambda k, a, b: gp.crossover(k, a, b, CFG)))(keys, p1, p2)
    mu = jax.jit(jax.vmap(lambda k, a: gp.subtree_mutation(k, a, True, CFG)))(keys, p1)
    pm = gp.point_mutation(jax.random.key(5), pop, gp.GPConfig(point_mutation_width=0.5))
    for q in (cx, mu, pm):
        gp.validate(q, CFG)
    assert np.mean(np.any(np.asarray(cx.ops) != np.asarray(p1.ops), -1)) > 0.5
    assert np.mean(np.any(np.asarray(mu.ops) != np.asarray(p1.ops), -1)) > 0.5
    erc = np.asarray(pop.ops) == T.ERC
    d = np.abs(np.asarray(pm.consts) - np.asarray(pop.consts))
    np.testing.assert_array_equal(pm.ops, pop.ops)
    assert erc.any() and d.max() <= 0.5 + 1e-6 and d[erc].max() > 0 and d[~erc].max() == 0


def test_vmap_over_runs_and_controllers():
    R = 2
    sensors = jnp.asarray([False, True])
    keys = jax.random.split(jax.random.key(0), R)
    # init is vmappable too (traced sensors), but reuse the cached unbatched compile here
    pops = gp.stack_programs(
        [gp.init_population(keys[r], CFG, P, bool(sensors[r])) for r in range(R)]
    )
    fit = jax.random.normal(jax.random.key(1), (R, P))
    step = jax.jit(jax.vmap(gp.next_generation, in_axes=(0, 0, 0, None, 0)), static_argnums=3)
    new = step(keys, pops, fit, CFG, sensors)
    assert new.ops.shape == (R, P, 4, CFG.length)
    gp.validate(new, CFG)
    assert _sensor_tokens(new[0]) == 0
    # each vmapped run equals the unbatched call with the same key
    for r in range(R):
        one = gp.next_generation_jit(keys[r], pops[r], fit[r], CFG, bool(sensors[r]))
        np.testing.assert_array_equal(new.ops[r], one.ops)
        np.testing.assert_array_equal(new.consts[r], one.consts)


def test_init_vmaps_over_controllers():
    sensors = jnp.asarray([False, True])
    keys = jax.random.split(jax.random.key(0), 2)
    pops = jax.vmap(lambda k, s: gp.ramped_half_and_half(k, CFG, 8, s))(keys, sensors)
    assert pops.ops.shape == (2, 8, 4, CFG.length)
    gp.validate(pops, CFG)
    assert _sensor_tokens(pops[0]) == 0
    single = gp.ramped_half_and_half(keys[1], CFG, 8, True)
    np.testing.assert_array_equal(pops.ops[1], single.ops)


# ---- variation statistics (issue 10) ----------------------------------------------------------
def _balanced(n: int, consts: list[float]) -> tuple[list[int], list[float]]:
    """Postfix of a balanced tree of exactly n tokens (depth ~ log2 n): distinct ERC leaves,
    `+` nodes, a `sin` where one token is left over."""
    if n == 1:
        return [T.ERC], [consts.pop()]
    if n == 2:
        ops, cs = _balanced(1, consts)
        return ops + [T.SIN], cs + [0.0]
    left = (n - 1) // 2
    lo, lc = _balanced(left, consts)
    ro, rc = _balanced(n - 1 - left, consts)
    return lo + ro + [T.ADD], lc + rc + [0.0]


def _uniform_population(program: gp.Programs, n: int) -> gp.Programs:
    """n individuals whose 4 slots all hold ``program`` ([L])."""
    return jax.tree.map(lambda x: np.broadcast_to(x, (n, 4, x.shape[-1])).copy(), program)


_WITH_STATS = jax.jit(gp.next_generation_with_stats, static_argnames="cfg")


def _stats(st: gp.VariationStats) -> dict[str, float]:
    return {k: float(v) for k, v in vars(st).items()}


def test_stats_report_length_rejections_near_the_limit():
    """Full-length, shallow programs: whatever falls back does so for length, never depth."""
    cfg = gp.GPConfig(p_crossover=1.0, p_mutation=1.0, operator_attempts=1, elitism=0)
    L = cfg.length
    ops, cs = _balanced(L, [float(i % 100 - 50) + 0.25 for i in range(L)])
    prog = gp.Programs(np.asarray(ops, np.int32), np.asarray(cs, np.float32))
    gp.validate(prog, cfg)
    pop = _uniform_population(prog, P)
    fit = jnp.zeros(P)  # ties: random parents, but all identical
    s = _stats(_WITH_STATS(jax.random.key(0), pop, fit, cfg, False)[1])
    assert s["crossover_depth"] == 0 and s["mutation_depth"] == 0
    assert s["crossover_length"] == s["crossover_fallback"] > 0.15
    assert s["mutation_length"] == s["mutation_fallback"] > 0.15
    for v in s.values():  # shares of 32 offspring
        assert 0 <= v <= 1 and abs(v * P - round(v * P)) < 1e-4


def test_stats_crossover_fallback_matches_unchanged_children():
    """Crossover only, one attempt: a child that fell back is its parent; one that did not
    differs (distinct ERCs) unless the same subtree was swapped for itself."""
    cfg = gp.GPConfig(p_crossover=1.0, p_mutation=0.0, operator_attempts=1, elitism=0)
    L = cfg.length
    ops, cs = _balanced(L, [float(i) * 0.5 - 30 for i in range(L)])
    pop = _uniform_population(gp.Programs(np.asarray(ops, np.int32), np.float32(cs)), 64)
    new, st = _WITH_STATS(jax.random.key(1), pop, jnp.zeros(64), cfg, False)
    # subtrees of equal size have equal ops here: compare the (distinct) constants too
    same = (np.asarray(new.ops) == pop.ops) & (np.asarray(new.consts) == pop.consts)
    unchanged = np.mean(np.all(same, axis=(1, 2)))
    fb = float(st.crossover_fallback)
    assert fb <= unchanged <= fb + 0.2
    longest = np.asarray(gp.tree_info(new.ops).length).max(-1)
    assert float(st.near_length_limit) == np.mean(longest >= np.ceil(0.9 * L))
    assert float(st.mutation_fallback) == 0


def test_stats_report_depth_rejections_for_small_max_depth():
    """Tiny programs at max_depth 3: length never binds, depth does."""
    cfg = gp.GPConfig(
        max_depth=3,
        init_depth_max=3,
        p_crossover=1.0,
        p_mutation=1.0,
        operator_attempts=1,
        elitism=0,
    )
    ind = ["sin(cos(phi))", "phi * (z - 1.5)", "sin(phi + z)", "exp(z) * phi"]
    pop = gp.parse_population([ind] * P, cfg, False)
    new, st = _WITH_STATS(jax.random.key(2), pop, jnp.zeros(P), cfg, False)
    gp.validate(new, cfg)
    s = _stats(st)
    assert s["crossover_length"] == 0 and s["mutation_length"] == 0
    assert s["near_length_limit"] == 0
    assert s["crossover_depth"] == s["crossover_fallback"] > 0.15
    assert s["mutation_depth"] == s["mutation_fallback"] > 0.15


def test_next_generation_unchanged_by_stats(evolved):
    """next_generation is next_generation_with_stats minus the stats, and its offspring are
    the bits the implementation before the stats produced (fingerprint recorded with it)."""
    pop = evolved[True][8]
    fit = jnp.sum(pop.ops != T.PAD, axis=(1, 2)).astype(jnp.float32)
    key = jax.random.key(21)
    a = gp.next_generation_jit(key, pop, fit, CFG, True)
    b, st = _WITH_STATS(key, pop, fit, CFG, True)
    np.testing.assert_array_equal(a.ops, b.ops)
    np.testing.assert_array_equal(a.consts, b.consts)
    digest = hashlib.sha256(np.asarray(a.ops).tobytes() + np.asarray(a.consts).tobytes())
    assert digest.hexdigest()[:16] == _FINGERPRINT


def test_stats_vmap_over_runs_and_controllers():
    R = 2
    sensors = jnp.asarray([False, True])
    keys = jax.random.split(jax.random.key(3), R)
    pops = gp.stack_programs([gp.init_population(keys[r], CFG, P, r == 1) for r in range(R)])
    fit = jax.random.normal(jax.random.key(4), (R, P))
    f = jax.jit(
        jax.vmap(gp.next_generation_with_stats, in_axes=(0, 0, 0, None, 0)), static_argnums=3
    )
    new, st = f(keys, pops, fit, CFG, sensors)
    assert all(v.shape == (R,) and v.dtype == jnp.float32 for v in vars(st).values())
    for r in range(R):
        one, st1 = _WITH_STATS(keys[r], pops[r], fit[r], CFG, bool(sensors[r]))
        np.testing.assert_array_equal(new.ops[r], one.ops)
        for k, v in vars(st1).items():
            assert float(getattr(st, k)[r]) == float(v)
