"""Evolution step: shapes, purity, key discipline and batch independence (fake evaluator)."""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxgp import config as C
from mjxgp import evolve
from mjxgp.evolve.testing import fake_evaluator

# Same evolution config as tests/test_train*.py, so compiled steps are shared in the session.
SMOKE = C.load_config(["exp=smoke"])
BASE = C.evolve_config(SMOKE)
SEEDS = evolve.seed_programs(SMOKE.n_seeds, SMOKE.gp)
KEY = evolve.initial_key(SMOKE.seed)


def _run(cfg: evolve.EvolveConfig, generations: int) -> tuple[evolve.EvolutionState, list]:
    state = evolve.jit_init(cfg, KEY, SEEDS)[0]
    ms = []
    for _ in range(generations):
        state, m = evolve.jit_step(state, fake_evaluator(cfg.n_stages), cfg)
        ms.append(m)
    return state, ms


@pytest.fixture(scope="module")
def two_gens() -> tuple[evolve.EvolutionState, list]:
    return _run(BASE, 2)


def test_shapes_and_generation(two_gens) -> None:
    state, ms = two_gens
    r, c, p, length = BASE.runs, len(BASE.controllers), BASE.population, BASE.gp.length
    assert state.programs.ops.shape == (r, c, p, 4, length)
    assert state.fitness.shape == (r, c, p) and state.keys.shape == (r, c, 2)
    assert int(state.generation) == 2
    assert ms[1].best.shape == (r, c) and ms[1].best_forward.shape == (r, c, BASE.n_stages)
    assert int(ms[0].generation) == 0 and int(ms[1].generation) == 1
    # parents = the evaluation that produced the current population (generation 1)
    np.testing.assert_array_equal(state.fitness.max(-1), ms[1].best)
    for m in ms:
        assert np.all(np.asarray(m.mean_length) > 0)
        assert np.all((0 <= np.asarray(m.fall_rate)) & (np.asarray(m.fall_rate) <= 1))


def test_seeds_come_first() -> None:
    cfg = BASE
    state = evolve.jit_init(cfg, KEY, SEEDS)[0]
    for r in range(cfg.runs):
        for ci in range(len(cfg.controllers)):
            np.testing.assert_array_equal(state.programs.ops[r, ci, : SMOKE.n_seeds], SEEDS.ops)


def test_champion_is_best_so_far(two_gens) -> None:
    state, ms = two_gens
    best = np.maximum(np.asarray(ms[0].best), np.asarray(ms[1].best))
    np.testing.assert_array_equal(state.champion.fitness, best)


def test_step_is_pure(two_gens) -> None:
    state, _ = two_gens
    a, ma = evolve.jit_step(state, fake_evaluator(1), BASE)
    b, mb = evolve.jit_step(state, fake_evaluator(1), BASE)
    for x, y in zip(jax.tree.leaves((a, ma)), jax.tree.leaves((b, mb)), strict=True):
        np.testing.assert_array_equal(x, y)


def test_run_keys_follow_fold_in() -> None:
    cfg = dataclasses.replace(BASE, first_run=3)
    keys = evolve.run_keys(jax.random.PRNGKey(11), cfg)
    want = jax.random.fold_in(jax.random.fold_in(jax.random.PRNGKey(11), 4), 2)
    np.testing.assert_array_equal(keys[1, 1], want)


def test_a_run_alone_equals_it_inside_the_batch(two_gens) -> None:
    big, big_m = two_gens
    # run 1, controller 2 alone, same seed
    alone = dataclasses.replace(BASE, runs=1, first_run=1, controllers=(2,))
    small, small_m = _run(alone, 2)
    np.testing.assert_array_equal(small.programs.ops[0, 0], big.programs.ops[1, 1])
    np.testing.assert_array_equal(small.programs.consts[0, 0], big.programs.consts[1, 1])
    np.testing.assert_array_equal(small.fitness[0, 0], big.fitness[1, 1])
    np.testing.assert_array_equal(small.keys[0, 0], big.keys[1, 1])
    for a, b in zip(small_m, big_m, strict=True):
        np.testing.assert_array_equal(a.best[0, 0], b.best[1, 1])


def test_one_evaluation_per_generation_and_non_finite_fitness() -> None:
    calls = []

    def counting_nan(programs):
        calls.append(programs.ops.shape)  # at trace time: once per evaluate_fn call in step
        r = fake_evaluator(1)(programs)
        return dataclasses.replace(r, fitness=r.fitness.at[0].set(jnp.nan))

    state = evolve.jit_init(BASE, KEY, SEEDS)[0]
    new, m = jax.jit(evolve.step, static_argnums=(1, 2))(state, counting_nan, BASE)
    n = BASE.runs * len(BASE.controllers) * BASE.population
    assert calls == [(n, 4, BASE.gp.length)]
    # a NaN fitness counts as the floor, for selection and for the statistics
    assert np.all(np.isfinite(np.asarray(new.fitness)))
    assert float(new.fitness[0, 0, 0]) == evolve.core.FITNESS_FLOOR
    assert np.all(np.isfinite(np.asarray(m.mean)))
    # jit_step's two programs give the one program's result, bit for bit, and the second
    # (selection, metrics, variation) is shared by every evaluator
    split = evolve.jit_step(state, counting_nan, BASE)
    for a, b in zip(jax.tree.leaves((new, m)), jax.tree.leaves(split), strict=True):
        np.testing.assert_array_equal(a, b)
    shared = evolve.core._advance_jit._cache_size()
    evolve.jit_step(state, fake_evaluator(1), BASE)
    assert evolve.core._advance_jit._cache_size() == shared


@functools.cache
def _slot_noisy_evaluator():
    """The fake evaluator plus noise that depends on a program's place in the batch, as XLA's
    round-off does for the real simulator: the same program scores differently in another slot.
    """
    base = fake_evaluator(1)

    @jax.jit
    def evaluate(programs):
        r = base(programs)
        n = r.fitness.shape[0]
        noise = 0.05 * jnp.sin(jnp.arange(n, dtype=jnp.float32) * 1.7)
        return dataclasses.replace(r, fitness=r.fitness + noise)

    return evaluate


def test_elite_keeps_its_fitness_and_the_best_never_falls() -> None:
    cfg = BASE
    state = evolve.jit_init(cfg, KEY, SEEDS)[0]
    best = []
    for _ in range(6):
        prev = state
        state, m = evolve.jit_step(state, _slot_noisy_evaluator(), cfg)
        best.append(np.asarray(m.best))
        if int(prev.generation) > 0:  # slot 0 holds the elite: its stored score, not a new one
            np.testing.assert_array_equal(state.fitness[..., 0], prev.fitness.max(-1))
        # and the elite is the individual that score belongs to: slot 0 of the next population
        # is this population's best by the fitness the curve reports (selection sees the same)
        top = np.argmax(np.asarray(state.fitness), -1)[..., None, None, None]
        best_ops = np.take_along_axis(np.asarray(prev.programs.ops), top, axis=2)[:, :, 0]
        np.testing.assert_array_equal(np.asarray(state.programs.ops)[:, :, 0], best_ops)
    assert np.all(np.diff(np.stack(best), axis=0) >= 0)
    # without keeping the stored evaluation the same loop does fall: the test can fail
    raw = evolve.jit_init(cfg, KEY, SEEDS)[0]
    falls = []
    for _ in range(6):
        ev = evolve.evaluate(raw.programs, _slot_noisy_evaluator())
        raw, _ = evolve.jit_step(raw, _slot_noisy_evaluator(), cfg)
        falls.append(np.asarray(ev.fitness.max(-1)))
    assert np.any(np.diff(np.stack(falls), axis=0) < 0)


def test_first_copies_finds_exact_copies_only() -> None:
    from mjxgp.gp import ERC, Programs

    base = SEEDS  # Programs[n_seeds, 4, L]
    ops = np.asarray(base.ops)[[0, 1, 0, 0, 1, 0]]
    consts = np.asarray(base.consts)[[0, 1, 0, 0, 1, 0]].copy()
    erc = np.argwhere(ops[0] == ERC)[0]  # one constant that program 0 reads
    unread = np.argwhere(ops[0] != ERC)[0]
    consts[3][tuple(unread)] += 1.0  # a leftover nothing reads: still a copy of 0
    consts[5][tuple(erc)] += 1e-6  # a constant that is read: another program
    first = evolve.core.first_copies(Programs(jnp.asarray(ops)[None, None], consts[None, None]))
    np.testing.assert_array_equal(np.asarray(first)[0, 0], [0, 1, 0, 0, 1, 5])


def _copies_scored_alike(programs, fitness) -> tuple[int, int]:
    """(copy pairs, of them with different scores) within each population."""
    ops, consts, f = (np.asarray(x) for x in (programs.ops, programs.consts, fitness))
    consts = np.where(ops == evolve.core.ERC, consts, 0.0)
    pairs = differ = 0
    for rc in np.ndindex(f.shape[:2]):
        for i in range(f.shape[2]):
            for j in range(i):
                if np.array_equal(ops[rc][i], ops[rc][j]) and np.array_equal(
                    consts[rc][i], consts[rc][j]
                ):
                    pairs += 1
                    differ += f[rc][i] != f[rc][j]
    return pairs, differ


@pytest.mark.parametrize("share", [True, False])
def test_copies_share_one_evaluation(share: bool) -> None:
    cfg = dataclasses.replace(BASE, gp=dataclasses.replace(BASE.gp, copies_share_evaluation=share))
    state = evolve.jit_init(cfg, KEY, SEEDS)[0]
    pairs = differ = 0
    for _ in range(6):
        prev = state
        state, m = evolve.jit_step(state, _slot_noisy_evaluator(), cfg)
        p, d = _copies_scored_alike(prev.programs, state.fitness)  # parents: prev's scores
        pairs, differ = pairs + p, differ + d
        first = np.asarray(evolve.core.first_copies(prev.programs))
        own = np.arange(first.shape[-1])
        np.testing.assert_allclose(m.copy_rate, np.mean(first != own, -1))
    assert pairs > 0  # reproduction and fallen-back operators make copies
    # shared: every copy has its first copy's score; not shared, slot noise splits them
    assert (differ == 0) if share else (differ > 0)


def test_a_config_from_before_shared_copies_resumes_without_them() -> None:
    tree = C.to_dict(SMOKE)
    del tree["gp"]["copies_share_evaluation"]
    assert not C.stored_meaning(tree)["gp"]["copies_share_evaluation"]
    assert C.from_dict(C.stored_meaning(C.to_dict(SMOKE))).gp.copies_share_evaluation
    tree = C.to_dict(SMOKE)
    del tree["init_invalid_redraws"]  # a run from before the redraws after evaluation
    assert C.from_dict(C.stored_meaning(tree)).init_invalid_redraws == 0
    kept = C.from_dict(C.stored_meaning(C.to_dict(SMOKE))).init_invalid_redraws
    assert kept == SMOKE.init_invalid_redraws > 0
    tree = C.to_dict(SMOKE)
    del tree["sim"]["nan_after_end"]  # a run from before v_nan stopped counting at a fall
    assert C.from_dict(C.stored_meaning(tree)).sim.nan_after_end
    assert not C.from_dict(C.stored_meaning(C.to_dict(SMOKE))).sim.nan_after_end
    tree = C.to_dict(SMOKE)
    del tree["sim"]["leg_contact_falls"]  # a run from before touching legs ended a stage
    assert not C.from_dict(C.stored_meaning(tree)).sim.leg_contact_falls
    assert C.from_dict(C.stored_meaning(C.to_dict(SMOKE))).sim.leg_contact_falls
    tree = C.to_dict(SMOKE)
    del tree["sim"]["capsule_feet"]  # a run from before the feet's contacts were on capsules
    assert not C.from_dict(C.stored_meaning(tree)).sim.capsule_feet
    assert C.from_dict(C.stored_meaning(C.to_dict(SMOKE))).sim.capsule_feet


def test_generation_zero_is_redrawn_until_feasible() -> None:
    from mjxgp import train

    # the smoke run's own generation 0 (the session's smoke run compiles the same program, so
    # it can come from the compile cache): most random programs fail even its 1-s stage
    check = train.default_feasibility(SMOKE)
    n_seeds = SMOKE.n_seeds
    state, stats = evolve.jit_init(BASE, KEY, SEEDS, check)
    ok = np.asarray(jax.vmap(jax.vmap(check))(state.programs)).all(-1)  # [R, C, P]
    random_ok = ok[..., n_seeds:]
    np.testing.assert_allclose(np.asarray(stats.feasible), random_ok.mean(-1), rtol=1e-6)
    assert np.all(random_ok.mean(-1) >= 0.9)
    assert np.all(np.asarray(stats.feasible_before) < 0.9)  # the redraws did the work
    assert np.all(np.asarray(stats.redrawn) > 0) and np.all(np.asarray(stats.rounds) >= 1)
    # deterministic per key, and the seeds are untouched
    again, _ = evolve.jit_init(BASE, KEY, SEEDS, check)
    np.testing.assert_array_equal(again.programs.ops, state.programs.ops)
    np.testing.assert_array_equal(state.programs.ops[0, 0, :n_seeds], SEEDS.ops)


@functools.cache
def _fake_with_v_nan():
    """The fake evaluator with about a third of the programs scoring v_nan, by their tokens:
    what the check without physics cannot see (controller 2 reading the sensors)."""
    plain = fake_evaluator(1)

    @jax.jit
    def evaluate(programs):
        r = plain(programs)
        bad = jnp.sum(programs.ops * 7 + 3, axis=(-2, -1)) % 3 == 0
        return dataclasses.replace(r, invalid=r.invalid | bad, fitness=r.fitness - 10.0 * bad)

    return evaluate


@functools.cache
def _fake_all_v_nan():
    """The fake evaluator with every program scoring v_nan."""
    plain = fake_evaluator(1)

    @jax.jit
    def evaluate(programs):
        r = plain(programs)
        return dataclasses.replace(r, invalid=jnp.ones_like(r.invalid))

    return evaluate


def test_generation_zero_individuals_that_score_v_nan_are_redrawn() -> None:
    ev_fn, n_seeds = _fake_with_v_nan(), SMOKE.n_seeds
    state, init = evolve.jit_init(BASE, KEY, SEEDS)
    random = np.arange(BASE.population) >= n_seeds
    bad = np.asarray(evolve.jit_step(state, ev_fn, BASE)[0].parents.invalid) & random
    assert bad.sum() >= 3
    # every slot of the candidates' batch tries for one of them, in turn; the seeds get none
    cand, target = evolve.invalid_candidates(state, jnp.asarray(bad), n_seeds, BASE, None, 0)
    target = np.asarray(target)
    for r in range(BASE.runs):
        for c in range(len(BASE.controllers)):
            own = np.flatnonzero(bad[r, c])
            expect = np.resize(own, BASE.population) if own.size else -1
            np.testing.assert_array_equal(target[r, c], expect)
    tried = np.asarray(evolve.jit_step(cand, ev_fn, BASE)[0].parents.invalid)
    # each takes its first candidate that passed, and only those individuals change
    adopted, n, left = evolve.adopt_candidates(
        state, cand.programs, jnp.asarray(target), jnp.asarray(tried), jnp.asarray(bad)
    )
    ops, cand_ops, old_ops = (np.asarray(x) for x in (adopted.programs.ops, cand.programs.ops,
                                                       state.programs.ops))  # fmt: skip
    for r, c, i in zip(*np.nonzero(bad), strict=True):
        ok = np.flatnonzero((target[r, c] == i) & ~tried[r, c])
        want = cand_ops[r, c, ok[0]] if ok.size else old_ops[r, c, i]
        np.testing.assert_array_equal(ops[r, c, i], want)
        assert bool(np.asarray(left)[r, c, i]) == (ok.size == 0)
    np.testing.assert_array_equal(ops[~bad], old_ops[~bad])
    np.testing.assert_array_equal(n, (bad & ~np.asarray(left)).sum(-1))
    # evaluated again until none scores v_nan; what is kept is that last evaluation's step
    init = jax.tree.map(np.asarray, init)
    new, m, stats = evolve.first_generation(state, ev_fn, BASE, n_seeds, 8, init)
    np.testing.assert_allclose(stats.invalid_before, bad[..., n_seeds:].mean(-1))
    assert np.all(stats.invalid == 0) and not np.any(np.asarray(new.parents.invalid) & random)
    assert np.all(stats.invalid_redrawn >= bad.sum(-1)) and np.max(stats.invalid_rounds) >= 2
    assert int(new.generation) == 1 and int(m.generation) == 0
    again = evolve.first_generation(state, ev_fn, BASE, n_seeds, 8, init)
    for x, y in zip(jax.tree.leaves((new, m)), jax.tree.leaves(again[:2]), strict=True):
        np.testing.assert_array_equal(x, y)
    # no candidate ever passes: candidates alone, for the population did not change since its
    # evaluation, and not in the last evaluation, kept for the population's
    stuck = evolve.first_generation(state, _fake_all_v_nan(), BASE, n_seeds, 3, init)[2]
    assert np.all(stuck.invalid_rounds == 2) and np.all(stuck.invalid_redrawn == 0)
    np.testing.assert_array_equal(stuck.invalid, 1.0)
    # rounds=0: the step as it was
    plain = evolve.first_generation(state, ev_fn, BASE, n_seeds, 0, init)
    np.testing.assert_array_equal(
        plain[0].parents.invalid, evolve.jit_step(state, ev_fn, BASE)[0].parents.invalid
    )
    assert np.all(plain[2].invalid_rounds == 0)


@functools.cache
def _fake_slot_v_nan():
    """The fake evaluator with a program's v_nan depending on its slot too: a candidate that
    passed in one slot may fail in its individual's, as re-evaluations on the GPU found."""
    plain = fake_evaluator(1)

    @jax.jit
    def evaluate(programs):
        r = plain(programs)
        slot = jnp.arange(programs.ops.shape[0])
        bad = (jnp.sum(programs.ops * 7 + 3, axis=(-2, -1)) + slot) % 3 == 0
        return dataclasses.replace(r, invalid=r.invalid | bad, fitness=r.fitness - 10.0 * bad)

    return evaluate


def test_generation_zero_spends_at_most_its_evaluations_and_ends_on_the_population() -> None:
    state, init = evolve.jit_init(BASE, KEY, SEEDS)
    init = jax.tree.map(np.asarray, init)
    seen = []
    new, _, stats = evolve.first_generation(
        state, _fake_slot_v_nan(), BASE, SMOKE.n_seeds, 4, init,
        on_evaluation=lambda kind, done, left: seen.append((kind, done, left.shape)),
    )  # fmt: skip
    shape = (BASE.runs, len(BASE.controllers))
    want = ["candidates", "population", "candidates", "population"]
    assert seen == [(k, i + 1, shape) for i, k in enumerate(want)]  # the chase is cut off
    assert np.all(stats.invalid_rounds == 4) and np.all(stats.invalid_redrawn > 0)
    # what is reported is the kept population's own last evaluation
    random = np.arange(BASE.population) >= SMOKE.n_seeds
    kept = np.asarray(new.parents.invalid)[..., random].mean(-1)
    np.testing.assert_allclose(stats.invalid, kept, rtol=1e-6)
    assert stats.invalid.sum() < stats.invalid_before.sum()


def test_offspring_that_fail_the_check_are_varied_again() -> None:
    from mjxgp import train

    # test_train's offspring_redraws=3 smoke run compiles the same selection and variation
    cfg = dataclasses.replace(SMOKE, offspring_redraws=3)
    check = train.default_feasibility(cfg)  # the one train.generations passes (cached)
    paper, redraw = BASE, C.evolve_config(cfg)
    state = evolve.jit_init(paper, KEY, SEEDS)[0]
    fake = fake_evaluator(BASE.n_stages)
    plain, m_plain = evolve.jit_step(state, fake, paper)
    new, m = evolve.jit_step(state, fake, redraw, check)
    assert m_plain.offspring is None  # the paper's step: offspring are not checked

    def passes(programs):  # bool[R, C, P]
        return np.asarray(jax.vmap(jax.vmap(check))(programs)).all(-1)

    varied = np.arange(BASE.population) >= BASE.gp.elitism
    ok_first, ok = passes(plain.programs)[..., varied], passes(new.programs)[..., varied]
    stats = jax.tree.map(np.asarray, m.offspring)
    # the first draw is the paper's step's; the redraws only replace failing offspring
    np.testing.assert_allclose(stats.feasible_before, ok_first.mean(-1), rtol=1e-6)
    np.testing.assert_allclose(stats.feasible, ok.mean(-1), rtol=1e-6)
    assert np.any(~ok_first), "no offspring failed the check: the test shows nothing"
    assert np.all(ok.sum(-1) > ok_first.sum(-1)) and np.all(stats.redrawn > 0)
    changed = np.any(new.programs.ops != plain.programs.ops, axis=(-2, -1))  # [R, C, P]
    assert not np.any(changed[..., ~varied])  # the elites are kept
    assert not np.any(changed[..., varied] & ok_first)  # so is every passing offspring
    np.testing.assert_array_equal(changed.sum(-1), stats.redrawn)
    assert np.all((1 <= stats.rounds) & (stats.rounds <= cfg.offspring_redraws))
    # only the offspring differ: same evaluation, metrics, keys
    np.testing.assert_array_equal(np.asarray(new.keys), np.asarray(plain.keys))
    np.testing.assert_array_equal(np.asarray(m.best), np.asarray(m_plain.best))
    again, _ = evolve.jit_step(state, fake, redraw, check)  # deterministic per key
    np.testing.assert_array_equal(again.programs.ops, new.programs.ops)
    with pytest.raises(ValueError, match="feasibility check"):
        evolve.step(state, fake, redraw)

    def infeasible_first(programs):  # the failing individuals score best, so the elite fails
        r = fake(programs)
        fails = ~jnp.all(check(programs), axis=-1)
        return dataclasses.replace(r, fitness=r.fitness + 100.0 * fails)

    kept, _ = evolve.jit_step(state, infeasible_first, redraw, check)
    elites = np.asarray(kept.programs.ops[..., : BASE.gp.elitism, :, :])
    assert not passes(kept.programs)[..., : BASE.gp.elitism].any()  # kept as they are
    plain_elites, _ = evolve.jit_step(state, infeasible_first, paper)
    np.testing.assert_array_equal(elites, plain_elites.programs.ops[..., : BASE.gp.elitism, :, :])
