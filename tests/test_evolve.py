"""Evolution step: shapes, purity, key discipline and batch independence (fake evaluator)."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjxgp import config as C
from mjxgp import evolve
from mjxgp.evolve.testing import fake_evaluator
from mjxgp.train import seed_programs

# Same core config as tests/test_train*.py, so compiled steps are shared within the session.
BASE = C.load_config(["exp=smoke"])


def _run(cfg: C.TrainConfig, generations: int) -> tuple[evolve.EvolutionState, list]:
    state = evolve.jit_init(cfg, evolve.initial_key(cfg), seed_programs(cfg))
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
    state = evolve.jit_init(cfg, evolve.initial_key(cfg), seed_programs(cfg))
    seeds = seed_programs(cfg)
    for r in range(cfg.runs):
        for ci in range(len(cfg.controllers)):
            np.testing.assert_array_equal(state.programs.ops[r, ci, : cfg.n_seeds], seeds.ops)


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

    state = evolve.jit_init(BASE, evolve.initial_key(BASE), seed_programs(BASE))
    new, m = jax.jit(evolve.step, static_argnums=(1, 2))(
        state, counting_nan, evolve.core_config(BASE)
    )
    n = BASE.runs * len(BASE.controllers) * BASE.population
    assert calls == [(n, 4, BASE.gp.length)]
    # a NaN fitness counts as the floor, for selection and for the statistics
    assert np.all(np.isfinite(np.asarray(new.fitness)))
    assert float(new.fitness[0, 0, 0]) == evolve.core.FITNESS_FLOOR
    assert np.all(np.isfinite(np.asarray(m.mean)))
