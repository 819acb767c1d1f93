"""One GP generation for every run and controller at once, as pure functions.

Axes: R runs x C controllers x P individuals x 4 motor programs x L tokens. A generation
flattens R x C x P into one batch, evaluates it once (one batched MJX loop over all runs,
controllers and stages), then varies each (run, controller) population independently with
``next_generation`` vmapped over (R, C).

State semantics (what a checkpoint at generation ``g`` holds, see :class:`EvolutionState`):
``programs`` is population ``g``, not yet evaluated; ``keys`` is the key that will vary it into
population ``g + 1``; ``parents`` is the evaluation of population ``g - 1`` (the fitnesses that
selected population ``g``); ``champion`` is the best individual of generations ``0 .. g - 1``.
Evaluation is deterministic, so resuming from this state continues the run exactly. With
``sim.robust`` the evaluation's worlds are drawn from a key derived from ``keys`` (see
:func:`evaluation_keys`): the checkpoint holds it, so a resumed run meets the same worlds.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from mjxgp import gp
from mjxgp.gp import ERC, PAD, Programs
from mjxgp.sim.randomise import EVAL_STREAM, RobustConfig


@dataclass(frozen=True)
class EvolveConfig:
    """What a generation's computation depends on, and nothing else: the static jit argument,
    so commands that differ only in I/O settings (out folder, seed, generations, ...) share one
    compiled step. Built from the command's settings by :func:`mjxgp.config.evolve_config`.

    Attributes:
        gp: the GP settings (program length, operators, elitism).
        population: P, individuals per (run, controller) population.
        runs: R, independent evolutions per controller.
        first_run: index of the first run (a run's key stream depends on it).
        controllers: the C controllers, 1 (open loop) and/or 2 (the sensor terminals).
        n_stages: S, evaluation stages (terrains) of eq. 8.
        init_redraws: rounds of redrawing infeasible generation-0 programs (0: no check).
        init_pool: candidates drawn per redraw round, times P.
        robust: ``sim.robust``, whose worlds' keys the step derives (:func:`evaluation_keys`).
        offspring_redraws: rounds of varying again the offspring that fail the feasibility
            check (:func:`feasible_offspring`); 0: none, as in the paper, which checks only
            generation 0.
    """

    gp: gp.GPConfig
    population: int
    runs: int
    first_run: int
    controllers: tuple[int, ...]
    n_stages: int
    init_redraws: int
    init_pool: int
    robust: RobustConfig
    offspring_redraws: int = 0


# Leaf-less pytree: the config passes through jit and vmap as static structure.
jax.tree_util.register_static(EvolveConfig)


FeasibleFn = Callable[[Programs], jax.Array]
"""``Programs[N, 4, L] -> bool[N, 4]``: which motor programs pass the feasibility check
(:func:`mjxgp.sim.openloop.make_feasibility_check`); an individual passes when all four do."""

EvaluateFn = Callable[..., Any]
"""``Programs[N, 4, L] -> EvalResult`` with ``fitness f32[N]``, ``forward``/``lateral``
``f32[N, S]`` (m), ``fell bool[N, S]``, ``invalid bool[N]`` (see :mod:`mjxgp.sim`); with
``sim.robust`` enabled it is called ``(programs, keys uint32[N, 2])``."""

# A non-finite fitness would poison selection and the statistics: count it as a failure worse
# than any penalty of eq. 8 (c_nan = 10 in the paper).
FITNESS_FLOOR = -1e3


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Evaluation:
    """Evaluation of a whole batch of populations, shaped ``[R, C, P, ...]``.

    Attributes:
        fitness: f32[R, C, P], eq. 8 (m).
        forward: f32[R, C, P, S] forward displacement per stage (m).
        lateral: f32[R, C, P, S] lateral displacement per stage (m).
        fell: bool[R, C, P, S] the robot fell in that stage.
        invalid: bool[R, C, P] v_nan: impossible joint position or non-finite state.
    """

    fitness: jax.Array
    forward: jax.Array
    lateral: jax.Array
    fell: jax.Array
    invalid: jax.Array


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Champion:
    """Best individual so far of each (run, controller).

    Attributes:
        programs: Programs[R, C, 4, L].
        fitness: f32[R, C] (-inf before any evaluation).
        generation: int32[R, C] generation it was evaluated in (-1 before any).
        forward, lateral: f32[R, C, S] its displacements per stage (m).
        fell: bool[R, C, S].
    """

    programs: Programs
    fitness: jax.Array
    generation: jax.Array
    forward: jax.Array
    lateral: jax.Array
    fell: jax.Array


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class EvolutionState:
    """All runs and controllers of one command at generation ``generation``.

    Attributes:
        programs: Programs[R, C, P, 4, L], population ``generation`` (not yet evaluated).
        keys: uint32[R, C, 2] raw PRNG keys that vary ``programs`` into the next population.
        generation: int32[] index of ``programs`` = generations evaluated so far.
        parents: :class:`Evaluation` of population ``generation - 1`` (NaN at generation 0).
        champion: :class:`Champion` over generations ``0 .. generation - 1``.
    """

    programs: Programs
    keys: jax.Array
    generation: jax.Array
    parents: Evaluation
    champion: Champion

    @property
    def fitness(self) -> jax.Array:
        """f32[R, C, P] fitness of the last evaluated population (``parents``)."""
        return self.parents.fitness


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class Metrics:
    """Per-(run, controller) statistics of one evaluated generation.

    Attributes:
        generation: int32[] generation evaluated.
        best, mean, median: f32[R, C] fitness statistics.
        best_index: int32[R, C] index of the best individual in its population.
        best_programs: Programs[R, C, 4, L] the best individual.
        best_forward, best_lateral: f32[R, C, S] its displacements (m).
        best_fell: bool[R, C, S].
        fall_rate: f32[R, C] fraction of (individual, stage) evaluations that fell.
        nan_rate: f32[R, C] fraction of individuals flagged v_nan.
        mean_length: f32[R, C] mean program length (tokens per motor program).
        copy_rate: f32[R, C] fraction of individuals that are exact copies of an earlier one
            of their population (:func:`first_copies`).
        variation: :class:`mjxgp.gp.VariationStats` of the step that varied this generation
            into the next, each field f32[R, C] (what the length and depth limits rejected;
            of the first draw when offspring are redrawn).
        offspring: :class:`OffspringStats` of that step when ``offspring_redraws`` > 0, else
            None.
    """

    generation: jax.Array
    best: jax.Array
    mean: jax.Array
    median: jax.Array
    best_index: jax.Array
    best_programs: Programs
    best_forward: jax.Array
    best_lateral: jax.Array
    best_fell: jax.Array
    fall_rate: jax.Array
    nan_rate: jax.Array
    mean_length: jax.Array
    copy_rate: jax.Array
    variation: Any = None
    offspring: Any = None


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class InitStats:
    """How generation 0 of each (run, controller) was made feasible (random individuals only;
    the seeds are kept as they are).

    Attributes:
        feasible_before: f32[R, C] share of the random individuals that passed the check as
            first drawn.
        feasible: f32[R, C] share that passes after the redraws.
        redrawn: int32[R, C] motor programs replaced by a redrawn one.
        rounds: int32[R, C] redraw rounds used.
        invalid_before: f32[R, C] share of the random individuals that scored v_nan in their
            first evaluation (:func:`first_generation`; NaN: not evaluated yet).
        invalid: f32[R, C] that share in the evaluation generation 0 keeps.
        invalid_redrawn: int32[R, C] individuals replaced for scoring v_nan.
        invalid_rounds: int32[R, C] evaluations of the batch after the first (of candidates,
            then of the population again).
    """

    feasible_before: jax.Array
    feasible: jax.Array
    redrawn: jax.Array
    rounds: jax.Array
    invalid_before: jax.Array
    invalid: jax.Array
    invalid_redrawn: jax.Array
    invalid_rounds: jax.Array


def _not_evaluated(before, after, redrawn, rounds) -> InitStats:
    """InitStats of a check without physics; the invalid_* figures come with generation 0's
    evaluation (:func:`first_generation`)."""
    unknown, zero = jnp.float32(jnp.nan), jnp.int32(0)
    return InitStats(before, after, redrawn, rounds, unknown, unknown, zero, zero)


# fold_in constant of generation 0's redraws after an evaluation (split(k)[i] is fold_in(k, i),
# so never 0 or 1; EVAL_STREAM is the perturbed worlds')
INIT_EVAL_STREAM = 0x1E7B


def _fill(pop: Programs, ok: jax.Array, cand: Programs, cand_ok: jax.Array, redo: jax.Array):
    """Replace each program (i, j) with ``redo[i, j]`` by the next unused candidate program of
    slot j that passed, in order. pop [P, 4, L], ok/redo bool[P, 4]; cand [M, 4, L],
    cand_ok bool[M, 4]. Returns (pop, ok, replaced bool[P, 4])."""
    order = jnp.argsort(~cand_ok, axis=0, stable=True)  # [M, 4]: passing candidates first
    rank = jnp.cumsum(redo, axis=0) - 1  # [P, 4]: which passing candidate each slot takes
    take = redo & (rank < jnp.sum(cand_ok, axis=0))
    src = jnp.take_along_axis(order, jnp.clip(rank, 0, order.shape[0] - 1), axis=0)  # [P, 4]
    cols = jnp.arange(4)[None, :]
    new = jax.tree.map(lambda c, o: jnp.where(take[..., None], c[src, cols], o), cand, pop)
    return new, ok | take, take


def feasible_population(
    key: jax.Array,
    pop: Programs,
    n_seeds: int,
    sensors: jax.Array,
    feasible_fn: FeasibleFn,
    gp_cfg: gp.GPConfig,
    rounds: int,
    pool: int,
) -> tuple[Programs, InitStats]:
    """Redraw the motor programs of generation 0's random individuals that fail the check.

    Each round draws ``pool`` x P ramped half-and-half candidates, checks them, gives every
    failing program the next passing candidate of its slot, and checks the result again (the
    knee shares the ankle pitch with the hip pitch). It stops when every random individual
    passes or after ``rounds`` rounds. Deterministic per key; pop is Programs[P, 4, L].
    """
    n = pop.ops.shape[0]
    random = (jnp.arange(n) >= n_seeds)[:, None]
    ok = feasible_fn(pop)
    before = jnp.mean(jnp.all(ok, -1)[n_seeds:].astype(jnp.float32))

    def cond(c):
        _, ok, _, r = c
        return (r < rounds) & jnp.any(random & ~ok)

    def body(c):
        pop, ok, redrawn, r = c
        cand = gp.ramped_half_and_half(jax.random.fold_in(key, r), gp_cfg, pool * n, sensors)
        # a whole individual fails together when only the knee/ankle coupling does: redraw
        # just the failing programs
        pop, _, took = _fill(pop, ok, cand, feasible_fn(cand), random & ~ok)
        return pop, feasible_fn(pop), redrawn + jnp.sum(took), r + 1

    init = (pop, ok, jnp.int32(0), jnp.int32(0))
    pop, ok, redrawn, r = jax.lax.while_loop(cond, body, init)
    after = jnp.mean(jnp.all(ok, -1)[n_seeds:].astype(jnp.float32))
    return pop, _not_evaluated(before, after, redrawn, r)


@jax.tree_util.register_dataclass
@dataclass(frozen=True)
class OffspringStats:
    """How one generation's offspring were made feasible (:func:`feasible_offspring`; the
    elites are kept as they are).

    Attributes:
        feasible_before: f32[R, C] share of the varied offspring that passed the check as
            first varied.
        feasible: f32[R, C] share that passes after the redraws.
        redrawn: int32[R, C] offspring replaced by a passing redraw.
        rounds: int32[R, C] redraw rounds used.
    """

    feasible_before: jax.Array
    feasible: jax.Array
    redrawn: jax.Array
    rounds: jax.Array


def feasible_offspring(
    key: jax.Array,
    children: Programs,
    parents: Programs,
    fitness: jax.Array,
    sensors: jax.Array,
    feasible_fn: FeasibleFn,
    gp_cfg: gp.GPConfig,
    rounds: int,
) -> tuple[Programs, OffspringStats]:
    """Vary again each offspring that fails the feasibility check, up to ``rounds`` times.

    Round r draws a whole candidate generation from the same parents and fitnesses with the
    key ``fold_in(key, r + 1)`` (selection, crossover and mutation all drawn anew), and every
    failing offspring that is not an elite takes its own slot's candidate if that one passes.
    For controller 1 the check is exact over the whole stage (a failing individual scores
    v_nan unless its stage ends first), so this spends no evaluation on a likely failure.
    Deterministic per key; children and parents are Programs[P, 4, L], fitness f32[P].
    """
    n = children.ops.shape[0]
    varied = jnp.arange(n) >= min(gp_cfg.elitism, n)

    def passes(p: Programs) -> jax.Array:
        return jnp.all(feasible_fn(p), axis=-1)

    def share(ok: jax.Array) -> jax.Array:
        return (jnp.sum(ok & varied) / jnp.maximum(jnp.sum(varied), 1)).astype(jnp.float32)

    ok = passes(children)
    before = share(ok)

    def cond(c):
        _, ok, _, r = c
        return (r < rounds) & jnp.any(varied & ~ok)

    def body(c):
        children, ok, redrawn, r = c
        k = jax.random.fold_in(key, r + 1)
        cand = gp.next_generation(k, parents, fitness, gp_cfg, sensors)
        take = varied & ~ok & passes(cand)
        children = jax.tree.map(
            lambda c, o: jnp.where(take.reshape((n,) + (1,) * (o.ndim - 1)), c, o), cand, children
        )
        return children, ok | take, redrawn + jnp.sum(take), r + 1

    init = (children, ok, jnp.int32(0), jnp.int32(0))
    children, ok, redrawn, r = jax.lax.while_loop(cond, body, init)
    return children, OffspringStats(before, share(ok), redrawn, r)


def sensors_mask(cfg: EvolveConfig) -> jax.Array:
    """bool[C]: which controllers use the sensor terminals (controller 2)."""
    return jnp.asarray([c == 2 for c in cfg.controllers])


def run_keys(key: jax.Array, cfg: EvolveConfig) -> jax.Array:
    """uint32[R, C, 2]: ``fold_in(fold_in(key, run), controller)`` for each run and controller.

    ``run`` counts from ``cfg.first_run`` and ``controller`` is the controller's number (1 or 2),
    so a (run, controller) stream is the same whatever else is in the batch.
    """
    runs = cfg.first_run + jnp.arange(cfg.runs)
    ctrl = jnp.asarray(cfg.controllers)

    def one(r: jax.Array, c: jax.Array) -> jax.Array:
        return jax.random.fold_in(jax.random.fold_in(key, r), c)

    return jax.vmap(lambda r: jax.vmap(lambda c: one(r, c))(ctrl))(runs)


def _map_rc(fn: Callable, *args: Any, in_axes: tuple) -> Any:
    """vmap ``fn`` over the (R, C) leading axes; ``in_axes`` entries: 'rc', 'c' or None."""
    inner = tuple(0 if a in ("rc", "c") else None for a in in_axes)
    outer = tuple(0 if a == "rc" else None for a in in_axes)
    return jax.vmap(jax.vmap(fn, in_axes=inner), in_axes=outer)(*args)


def init_state(
    cfg: EvolveConfig,
    key: jax.Array,
    seeds: Programs | None,
    feasible_fn: FeasibleFn | None = None,
) -> tuple[EvolutionState, InitStats]:
    """Generation-0 state of every (run, controller), and how it was made feasible.

    Args:
        cfg: R = ``cfg.runs``, C = ``len(cfg.controllers)``, P = ``cfg.population``.
        key: base raw PRNG key, :func:`initial_key` of the command's seed.
        seeds: Programs[n_seeds, 4, L] hand-tuned seed individuals, first in every population.
        feasible_fn: the feasibility check; the random individuals that fail it are redrawn
            (``cfg.init_redraws`` rounds of ``cfg.init_pool`` x P candidates). None: no check.
    """
    keys = run_keys(key, cfg)
    split = jax.vmap(jax.vmap(jax.random.split))(keys)  # [R, C, 2, 2]
    init_keys, var_keys = split[:, :, 0], split[:, :, 1]
    n = cfg.population
    n_seeds = 0 if seeds is None else seeds.ops.shape[0]

    def init_one(k: jax.Array, sensors: jax.Array) -> tuple[Programs, InitStats]:
        draw_key, redraw_key = jax.random.split(k)
        pop = gp.init_population(draw_key, cfg.gp, n, sensors, seeds)
        if feasible_fn is None or cfg.init_redraws == 0:
            unknown, zero = jnp.float32(jnp.nan), jnp.int32(0)
            return pop, _not_evaluated(unknown, unknown, zero, zero)
        return feasible_population(
            redraw_key, pop, n_seeds, sensors, feasible_fn, cfg.gp, cfg.init_redraws, cfg.init_pool
        )

    programs, stats = _map_rc(init_one, init_keys, sensors_mask(cfg), in_axes=("rc", "c"))
    r, c = cfg.runs, len(cfg.controllers)
    s = cfg.n_stages
    nan = jnp.full((r, c, n), jnp.nan, jnp.float32)
    nan_s = jnp.full((r, c, n, s), jnp.nan, jnp.float32)
    parents = Evaluation(
        fitness=nan,
        forward=nan_s,
        lateral=nan_s,
        fell=jnp.zeros((r, c, n, s), bool),
        invalid=jnp.zeros((r, c, n), bool),
    )
    champion = Champion(
        programs=jax.tree.map(lambda x: x[:, :, 0], programs),
        fitness=jnp.full((r, c), -jnp.inf, jnp.float32),
        generation=jnp.full((r, c), -1, jnp.int32),
        forward=nan_s[:, :, 0],
        lateral=nan_s[:, :, 0],
        fell=jnp.zeros((r, c, s), bool),
    )
    state = EvolutionState(
        programs=programs,
        keys=var_keys,
        generation=jnp.zeros((), jnp.int32),
        parents=parents,
        champion=champion,
    )
    return state, stats


def invalid_candidates(
    state: EvolutionState,
    invalid: jax.Array,
    n_seeds: int,
    cfg: EvolveConfig,
    feasible_fn: FeasibleFn | None,
    round_: jax.Array,
) -> tuple[EvolutionState, jax.Array]:
    """A throwaway generation 0 whose every slot holds a fresh candidate for one of the random
    individuals that scored v_nan (``invalid`` bool[R, C, P]): with B of them in a (run,
    controller), slot i tries for the (i mod B)-th, so each gets about P / B tries in one
    evaluation of the batch, where a redraw per evaluation would take up to P / B evaluations.
    The candidates are ramped half-and-half and pass ``feasible_fn`` as
    :func:`feasible_population` makes them. Deterministic per state and ``round_``.
    Returns (the candidates' state, int32[R, C, P] the individual each slot tries for; -1:
    none, in a population without such individuals)."""
    n = cfg.population
    random = jnp.arange(n) >= n_seeds
    check = feasible_fn is not None and cfg.init_redraws > 0

    def one(key: jax.Array, bad: jax.Array, sensors: jax.Array):
        k = jax.random.fold_in(jax.random.fold_in(key, INIT_EVAL_STREAM), round_)
        k_draw, k_fix = jax.random.split(k)
        cand = gp.ramped_half_and_half(k_draw, cfg.gp, n, sensors)
        if check:
            cand, _ = feasible_population(
                k_fix, cand, 0, sensors, feasible_fn, cfg.gp, cfg.init_redraws, cfg.init_pool
            )
        bad = bad & random
        where = jnp.nonzero(bad, size=n, fill_value=-1)[0]  # the individuals, in order
        count = jnp.sum(bad)
        target = where[jnp.arange(n) % jnp.maximum(count, 1)]
        return cand, jnp.where(count > 0, target, -1).astype(jnp.int32)

    programs, target = _map_rc(
        one, state.keys, invalid, sensors_mask(cfg), in_axes=("rc", "rc", "c")
    )
    return dataclasses.replace(state, programs=programs), target


def adopt_candidates(
    state: EvolutionState,
    candidates: Programs,
    target: jax.Array,
    candidate_invalid: jax.Array,
    invalid: jax.Array,
) -> tuple[EvolutionState, jax.Array, jax.Array]:
    """Give each individual of ``invalid`` (bool[R, C, P]) its first candidate that did not
    score v_nan (:func:`invalid_candidates`: Programs[R, C, P, 4, L], ``target`` int32[R, C, P],
    ``candidate_invalid`` bool[R, C, P] from their evaluation). Returns (state, int32[R, C]
    individuals replaced, bool[R, C, P] those still without one)."""
    n = target.shape[-1]

    def one(pop: Programs, cand: Programs, target, cand_bad, bad):
        tries = (target[None, :] == jnp.arange(n)[:, None]) & ~cand_bad[None, :]  # [P, P]
        found = bad & jnp.any(tries, axis=1)
        first = jnp.argmax(tries, axis=1)
        new = jax.tree.map(lambda c, o: jnp.where(found[:, None, None], c[first], o), cand, pop)
        return new, jnp.sum(found).astype(jnp.int32), bad & ~found

    args = (state.programs, candidates, target, candidate_invalid, invalid)
    programs, replaced, left = _map_rc(one, *args, in_axes=("rc",) * 5)
    return dataclasses.replace(state, programs=programs), replaced, left


_candidates_jit = jax.jit(invalid_candidates, static_argnums=(2, 3, 4))
_adopt_jit = jax.jit(adopt_candidates)


def first_generation(
    state: EvolutionState,
    evaluate_fn: EvaluateFn,
    cfg: EvolveConfig,
    n_seeds: int,
    evaluations: int,
    init: InitStats,
    feasible_fn: FeasibleFn | None = None,
    step_feasibility: FeasibleFn | None = None,
    on_evaluation: Callable[[str, int, np.ndarray], None] | None = None,
) -> tuple[EvolutionState, Metrics, InitStats]:
    """:func:`step` of generation 0, whose random individuals must not score v_nan: as the
    paper checked its initial individuals in Webots, those that do are replaced and generation
    0 is evaluated again.

    At most ``evaluations`` evaluations follow the first, of two kinds: a batch of candidates
    for the v_nan individuals (:func:`invalid_candidates`), each individual taking its first
    candidate that passed (:func:`adopt_candidates`); and, once every one has one or only one
    evaluation is left, the population again (a candidate's result in another slot may
    differ: on the GPU each re-evaluation found new ones), whose v_nan individuals start the
    next batch. The population's is always the last, so 1 allows none (config rejects it).
    All through the one compiled step, whose variation the candidates' batches discard.
    The check without physics (:func:`feasible_population`) is exact for controller 1 only
    (over the whole stage; v_nan counts until a fall): controller 2's programs read the
    sensors, which it can only hold at a standing robot's.
    ``on_evaluation(kind, done, still_v_nan int[R, C])`` is called after each one, ``kind``
    "candidates" or "population" (progress: one evaluation of a full-size run takes seconds).
    Returns the step of the population kept, its metrics, and ``init`` with the invalid_*
    figures. A Python loop over compiled steps, once per run (not jitted)."""
    random = jnp.arange(cfg.population) >= n_seeds

    def share(bad: jax.Array) -> jax.Array:
        return jnp.mean(bad[..., n_seeds:].astype(jnp.float32), axis=-1)

    def run(s: EvolutionState) -> tuple[EvolutionState, Metrics, jax.Array]:
        new, metrics = jit_step(s, evaluate_fn, cfg, step_feasibility)
        return new, metrics, new.parents.invalid & random

    new, metrics, bad = run(state)
    before = share(bad)
    redrawn = jnp.zeros(state.programs.ops.shape[:2], jnp.int32)
    done, stale = 0, False  # stale: individuals adopted since the population's last evaluation
    while done < evaluations:
        any_bad, last = bool(jnp.any(bad)), done == evaluations - 1
        if stale and (last or not any_bad):
            new, metrics, bad = run(state)
            kind, stale = "population", False
        elif any_bad and not last:
            cand, target = _candidates_jit(state, bad, n_seeds, cfg, feasible_fn, jnp.int32(done))
            tried, _ = jit_step(cand, evaluate_fn, cfg, step_feasibility)
            state, n, bad = _adopt_jit(state, cand.programs, target, tried.parents.invalid, bad)
            redrawn, kind = redrawn + n, "candidates"
            stale = stale or bool(jnp.any(n > 0))
        else:
            break
        done += 1
        if on_evaluation is not None:
            on_evaluation(kind, done, np.asarray(jnp.sum(bad, axis=-1)))
    stats = dataclasses.replace(
        init,
        invalid_before=np.asarray(before),
        invalid=np.asarray(share(bad)),
        invalid_redrawn=np.asarray(redrawn),
        invalid_rounds=np.full(redrawn.shape, done, np.int32),
    )
    return new, metrics, stats


def program_lengths(programs: Programs) -> jax.Array:
    """int32[...]: tokens in use per program (``Programs[..., L] -> [...]``); PAD fills the end."""
    return jnp.sum(programs.ops != PAD, axis=-1)


def evaluation_keys(state: EvolutionState, cfg: EvolveConfig) -> jax.Array | None:
    """uint32[R, C, P, 2]: the key of each individual's perturbed worlds (``sim.robust``), or
    None when it is off.

    ``fold_in(state.keys[r, c], EVAL_STREAM)``: derived, never split from the variation key,
    so the variation streams are those of a run without ``sim.robust``, and fresh each
    generation as ``state.keys`` is. ``robust.fresh=false`` uses ``PRNGKey(robust.seed)``
    instead (the same worlds every generation, run and controller). ``robust.common`` gives
    every individual of a population the same key (the same worlds, a fair comparison);
    otherwise individual i gets ``fold_in(key, i)``."""
    rb = cfg.robust
    if not rb.enabled:
        return None
    r, c, p = state.programs.ops.shape[:3]
    fold = jax.random.fold_in
    if rb.fresh:
        base = jax.vmap(jax.vmap(lambda k: fold(k, EVAL_STREAM)))(state.keys)
    else:
        base = jnp.broadcast_to(fold(jax.random.PRNGKey(rb.seed), EVAL_STREAM), (r, c, 2))
    if rb.common:
        return jnp.broadcast_to(base[:, :, None], (r, c, p, 2))
    per = jax.vmap(lambda k: jax.vmap(lambda i: fold(k, i))(jnp.arange(p)))
    return jax.vmap(per)(base)


def evaluate(
    programs: Programs, evaluate_fn: EvaluateFn, keys: jax.Array | None = None
) -> Evaluation:
    """Evaluate ``Programs[R, C, P, 4, L]`` in ONE call of ``evaluate_fn`` on R*C*P individuals
    (with ``keys`` uint32[R, C, P, 2], the perturbed worlds' keys, when given)."""
    lead = programs.ops.shape[:3]
    flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[3:]), programs)
    res = evaluate_fn(flat) if keys is None else evaluate_fn(flat, keys.reshape(-1, 2))

    def back(x: jax.Array) -> jax.Array:
        return jnp.reshape(x, lead + x.shape[1:])

    return Evaluation(
        fitness=back(res.fitness).astype(jnp.float32),
        forward=back(res.forward).astype(jnp.float32),
        lateral=back(res.lateral).astype(jnp.float32),
        fell=back(res.fell).astype(bool),
        invalid=back(res.invalid).astype(bool),
    )


def _pick(x: jax.Array, idx: jax.Array) -> jax.Array:
    """x[r, c, idx[r, c], ...] for x shaped [R, C, P, ...]."""
    return jax.vmap(jax.vmap(lambda a, i: a[i]))(x, idx)


def compute_metrics(
    programs: Programs, ev: Evaluation, generation: jax.Array, first: jax.Array
) -> Metrics:
    """Statistics of one evaluated generation; ``ev.fitness`` must already be finite.
    first int32[R, C, P]: :func:`first_copies` of ``programs``."""
    f = ev.fitness
    own = jnp.arange(f.shape[-1], dtype=first.dtype)
    best_index = jnp.argmax(f, axis=-1).astype(jnp.int32)
    return Metrics(
        generation=generation,
        best=jnp.max(f, axis=-1),
        mean=jnp.mean(f, axis=-1),
        median=jnp.median(f, axis=-1),
        best_index=best_index,
        best_programs=jax.tree.map(lambda x: _pick(x, best_index), programs),
        best_forward=_pick(ev.forward, best_index),
        best_lateral=_pick(ev.lateral, best_index),
        best_fell=_pick(ev.fell, best_index),
        fall_rate=jnp.mean(ev.fell.astype(jnp.float32), axis=(-2, -1)),
        nan_rate=jnp.mean(ev.invalid.astype(jnp.float32), axis=-1),
        mean_length=jnp.mean(program_lengths(programs).astype(jnp.float32), axis=(-2, -1)),
        copy_rate=jnp.mean((first != own).astype(jnp.float32), axis=-1),
    )


def _update_champion(ch: Champion, m: Metrics) -> Champion:
    better = m.best > ch.fitness  # [R, C]; ties keep the earlier champion

    def sel(new: jax.Array, old: jax.Array) -> jax.Array:
        mask = better.reshape(better.shape + (1,) * (new.ndim - 2))
        return jnp.where(mask, new, old)

    return Champion(
        programs=jax.tree.map(sel, m.best_programs, ch.programs),
        fitness=sel(m.best, ch.fitness),
        generation=sel(jnp.broadcast_to(m.generation, better.shape), ch.generation),
        forward=sel(m.best_forward, ch.forward),
        lateral=sel(m.best_lateral, ch.lateral),
        fell=sel(m.best_fell, ch.fell),
    )


def keep_elite_evaluation(
    ev: Evaluation, parents: Evaluation, elitism: int, generation: jax.Array
) -> Evaluation:
    """``ev`` with the elites' slots holding the evaluation they were selected with.

    :func:`mjxgp.gp.next_generation` copies the ``elitism`` best of population g - 1,
    unchanged, into slots 0 .. elitism - 1 of population g. Simulated again in another batch
    slot, the same program can score differently by float round-off (XLA's arithmetic depends
    on a world's place in the batch), so the best-of-generation curve could fall; the stored
    evaluation keeps it monotone. Generation 0 has no elites."""
    e = min(elitism, ev.fitness.shape[-1])
    if e == 0:
        return ev
    order = jnp.argsort(-gp.clean_fitness(parents.fitness), axis=-1, stable=True)[..., :e]

    def keep(new: jax.Array, old: jax.Array) -> jax.Array:
        idx = order.reshape(order.shape + (1,) * (old.ndim - 3))
        stored = jnp.take_along_axis(old, idx, axis=2)
        return new.at[:, :, :e].set(jnp.where(generation > 0, stored, new[:, :, :e]))

    return jax.tree.map(keep, ev, parents)


def first_copies(programs: Programs) -> jax.Array:
    """int32[R, C, P]: for each individual of Programs[R, C, P, 4, L], the index of the first
    individual of its population that is an exact copy of it (itself if none is earlier).

    Exact: the same opcodes, and the same constants where an opcode reads one (ERC; elsewhere
    consts hold leftovers that nothing reads). Two 32-bit hashes find the candidate in
    O(P^2) scalar compares; the candidate is then compared token by token, so a hash collision
    only misses a copy, never merges two programs."""
    ops = programs.ops
    consts = jnp.where(ops == ERC, programs.consts, 0.0)
    tokens = jnp.concatenate(
        [
            ops.astype(jnp.uint32).reshape(ops.shape[:3] + (-1,)),
            jax.lax.bitcast_convert_type(consts, jnp.uint32).reshape(ops.shape[:3] + (-1,)),
        ],
        axis=-1,
    )  # [R, C, P, M]
    pos = jnp.arange(tokens.shape[-1], dtype=jnp.uint32)
    mixed = (tokens ^ (tokens >> 15)) * jnp.uint32(0x2C1B3C6D)  # spread the bits of each token
    h1 = jnp.sum(mixed * (pos * jnp.uint32(2654435761) + jnp.uint32(1)), axis=-1)
    h2 = jnp.sum((mixed ^ (mixed >> 13)) * (pos * jnp.uint32(40503) + jnp.uint32(7)), axis=-1)
    same = (h1[..., :, None] == h1[..., None, :]) & (h2[..., :, None] == h2[..., None, :])
    candidate = jnp.argmax(same, axis=-1).astype(jnp.int32)  # first j with equal hashes; j <= i
    exact = jnp.all(jnp.take_along_axis(tokens, candidate[..., None], axis=2) == tokens, axis=-1)
    own = jnp.arange(ops.shape[2], dtype=jnp.int32)
    return jnp.where(exact, candidate, own)


def share_copy_evaluations(ev: Evaluation, first: jax.Array) -> Evaluation:
    """``ev`` with every individual holding the evaluation of its first copy (``first``
    int32[R, C, P], :func:`first_copies`), so identical programs have identical scores. Without
    it the max over copies would select round-off luck: in one flat run an unchanged program
    re-simulated in another slot rose from 1.59 to 1.77."""

    def take(x: jax.Array) -> jax.Array:
        idx = first.reshape(first.shape + (1,) * (x.ndim - 3))
        return jnp.take_along_axis(x, idx, axis=2)

    return jax.tree.map(take, ev)


def evaluate_state(state: EvolutionState, evaluate_fn: EvaluateFn, cfg: EvolveConfig) -> Evaluation:
    """Population ``g``'s evaluation: one batched call of ``evaluate_fn`` (with the perturbed
    worlds' keys under ``sim.robust``). The first half of :func:`step`."""
    return evaluate(state.programs, evaluate_fn, evaluation_keys(state, cfg))


def _check_redraws(cfg: EvolveConfig, feasible_fn: FeasibleFn | None) -> None:
    if cfg.offspring_redraws > 0 and feasible_fn is None:
        raise ValueError("offspring_redraws > 0 needs a feasibility check (feasible_fn)")


def step(
    state: EvolutionState,
    evaluate_fn: EvaluateFn,
    cfg: EvolveConfig,
    feasible_fn: FeasibleFn | None = None,
) -> tuple[EvolutionState, Metrics]:
    """Evaluate population ``g`` once, measure it, and vary it into population ``g + 1``:
    :func:`evaluate_state`, then :func:`advance`.

    With ``cfg.offspring_redraws`` > 0 the offspring that fail ``feasible_fn`` are varied again
    (:func:`feasible_offspring`). Pure: the same state gives the same result. Jit it with
    ``evaluate_fn``, ``cfg`` and ``feasible_fn`` static (see :func:`jit_step`).
    """
    _check_redraws(cfg, feasible_fn)
    return advance(state, evaluate_state(state, evaluate_fn, cfg), cfg, feasible_fn)


def advance(
    state: EvolutionState,
    ev: Evaluation,
    cfg: EvolveConfig,
    feasible_fn: FeasibleFn | None = None,
) -> tuple[EvolutionState, Metrics]:
    """Measure population ``g`` from its evaluation ``ev`` (:func:`evaluate_state`) and vary
    it into population ``g + 1``. The second half of :func:`step`; it does not depend on the
    evaluator, so one compile serves every evaluator of the same ``cfg``."""
    _check_redraws(cfg, feasible_fn)
    redraw = cfg.offspring_redraws > 0
    fitness = jnp.nan_to_num(
        ev.fitness, nan=FITNESS_FLOOR, posinf=FITNESS_FLOOR, neginf=FITNESS_FLOOR
    )
    ev = dataclasses.replace(ev, fitness=fitness)
    ev = keep_elite_evaluation(ev, state.parents, cfg.gp.elitism, state.generation)
    first = first_copies(state.programs)
    if cfg.gp.copies_share_evaluation:  # after the elites: their copies get the kept scores
        ev = share_copy_evaluations(ev, first)
    metrics = compute_metrics(state.programs, ev, state.generation, first)

    split = jax.vmap(jax.vmap(jax.random.split))(state.keys)  # [R, C, 2, 2]
    var_keys, next_keys = split[:, :, 0], split[:, :, 1]

    def vary(k: jax.Array, p: Programs, f: jax.Array, sensors: jax.Array):
        children, variation = gp.next_generation_with_stats(k, p, f, cfg.gp, sensors)
        if not redraw:
            return children, variation, None
        children, offspring = feasible_offspring(
            k, children, p, f, sensors, feasible_fn, cfg.gp, cfg.offspring_redraws
        )
        return children, variation, offspring

    # selection and the next elites see the kept scores (ev.fitness), not the fresh ones: with
    # those, the next elite could be another individual than the one whose score slot 0 keeps
    children, variation, offspring = _map_rc(
        vary,
        var_keys,
        state.programs,
        ev.fitness,
        sensors_mask(cfg),
        in_axes=("rc", "rc", "rc", "c"),
    )
    new = EvolutionState(
        programs=children,
        keys=next_keys,
        generation=state.generation + 1,
        parents=ev,
        champion=_update_champion(state.champion, metrics),
    )
    return new, dataclasses.replace(metrics, variation=variation, offspring=offspring)


_init_jit = jax.jit(init_state, static_argnums=(0, 3))
# a step is two programs: the evaluation, one per evaluator, and the rest, one per cfg and
# check, shared by every evaluator (tests and benchmarks that swap evaluators compile only the
# evaluation again)
_evaluate_jit = jax.jit(evaluate_state, static_argnums=(1, 2))
_advance_jit = jax.jit(advance, static_argnums=(2, 3))


def jit_init(
    cfg: EvolveConfig,
    key: jax.Array,
    seeds: Programs | None,
    feasible_fn: FeasibleFn | None = None,
) -> tuple[EvolutionState, InitStats]:
    """Compiled :func:`init_state`, shared by every command with the same ``cfg``."""
    return _init_jit(cfg, key, seeds, feasible_fn)


def jit_step(
    state: EvolutionState,
    evaluate_fn: EvaluateFn,
    cfg: EvolveConfig,
    feasible_fn: FeasibleFn | None = None,
) -> tuple[EvolutionState, Metrics]:
    """Compiled :func:`step`, shared by every command with the same ``cfg``: two programs,
    :func:`evaluate_state` (one per evaluator) and :func:`advance` (one per ``cfg`` and
    ``feasible_fn``); on the CPU bit for bit the fused program's result (tests/test_evolve.py)."""
    _check_redraws(cfg, feasible_fn)
    return _advance_jit(state, _evaluate_jit(state, evaluate_fn, cfg), cfg, feasible_fn)


def compile_step(
    state: EvolutionState,
    evaluate_fn: EvaluateFn,
    cfg: EvolveConfig,
    feasible_fn: FeasibleFn | None = None,
) -> None:
    """Compile :func:`jit_step` for ``state``'s shapes ahead of the first call (so the caller can
    time compilation apart from the first generation); later calls reuse it."""
    _check_redraws(cfg, feasible_fn)
    lowered = _evaluate_jit.lower(state, evaluate_fn, cfg)
    lowered.compile()
    _advance_jit.lower(state, lowered.out_info, cfg, feasible_fn).compile()


def initial_key(seed: int) -> jax.Array:
    """uint32[2] base key of a command with PRNG seed ``seed``: ``PRNGKey(seed)``."""
    return jax.random.PRNGKey(seed)


def seed_programs(n_seeds: int, gp_cfg: gp.GPConfig) -> Programs | None:
    """Programs[n_seeds, 4, L] (numpy): the hand-tuned gait and its variants, first in every
    population (:func:`init_state`'s ``seeds``); None if ``n_seeds`` is 0."""
    if n_seeds == 0:
        return None
    from mjxgp.sim.gait import seed_texts

    inds = [gp.parse_individual(list(t), gp_cfg) for t in seed_texts(n_seeds)]
    return jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *inds)


# --------------------------------------------------------------------------------------------
# State <-> plain nested dicts of arrays (what the checkpoint stores)
# --------------------------------------------------------------------------------------------


def _path_names(path: tuple) -> list[str]:
    names = []
    for p in path:
        for attr in ("name", "key", "idx"):
            if hasattr(p, attr):
                names.append(str(getattr(p, attr)))
                break
        else:
            names.append(str(p))
    return names


def to_tree(state: Any) -> dict[str, Any]:
    """Nested dicts of arrays keyed by field names (any pytree of dataclasses)."""
    out: dict[str, Any] = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(state)[0]:
        names = _path_names(path)
        d = out
        for n in names[:-1]:
            d = d.setdefault(n, {})
        d[names[-1]] = leaf
    return out


def from_tree(tree: dict[str, Any], like: Any) -> Any:
    """Inverse of :func:`to_tree`: leaves of ``tree`` in the structure of ``like``."""
    paths, treedef = jax.tree_util.tree_flatten_with_path(like)
    leaves = []
    for path, _ in paths:
        d: Any = tree
        for n in _path_names(path):
            d = d[n]
        leaves.append(d)
    return jax.tree_util.tree_unflatten(treedef, leaves)
