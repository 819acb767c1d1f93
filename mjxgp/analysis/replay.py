"""Replaying individuals: batched in MJX (one evaluator call for all of them) and in MuJoCo C.

Evaluators are cached by the scenario's shape (stage count and duration), sim and gp, and the
batch is padded to a power of two, so replays of different numbers of individuals, and of
scenarios that differ only in their terrains, early stop or eq. 8's coefficients (the
converse beside the lower slopes of a slope run), share one compiled function (a compile
is ~30 s on a small CPU).

Bit-for-bit reproduction of a stored fitness needs the training's batch layout: XLA's results
for one world depend slightly on the batch size and the world's position in it (vector lanes),
and a walking robot amplifies a 1e-7 difference to millimetres within a second. So
:func:`training_slots` puts each best individual where training evaluated it
(run, controller, index in the population of R x C x P) and the other individuals in the free
slots; with it the replay equals the stored fitness exactly.

The disabled-feedback test is a per-individual switch inside that function rather than a
second evaluator (``make_evaluator(feedback=False)``): sensors reach the controller only through
the program inputs (:func:`mjxgp.sim.cpg.program_inputs`), so zeroing the sensor inputs there is
the same test, and normal and ablated individuals share one call.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Sequence
from typing import Any

import jax
import numpy as np

from mjxgp import gp
from mjxgp.analysis import plausibility
from mjxgp.analysis.runs import Solution
from mjxgp.gp import GPConfig
from mjxgp.gp.tokens import N_OPEN_LOOP_INPUTS
from mjxgp.sim import Evaluator, Scenario, SimConfig, gp_rhs, make_evaluator
from mjxgp.sim.cpg import touching
from mjxgp.sim.physics import build_model

MIN_BATCH = 32


@dataclasses.dataclass(frozen=True)
class Replay:
    """MJX replay of N individuals on the S stages of a scenario (numpy, metres).

    fitness f[N]; forward, lateral f[N, S]; fell bool[N, S]; invalid bool[N];
    com f[N, S, T, 3]; feet f[N, S, T, 2, 3]; feet_yaw f[N, S, T, 2] (rad);
    touch bool[N, S, T, 2] (``cpg.touching``: the feet as the controller reads them);
    active bool[N, S, T]. T = control periods (``sim.cpg.control_dt``).
    """

    scenario: Scenario
    feedback: np.ndarray  # bool[N]: sensor inputs on (False: the disabled-feedback test)
    fitness: np.ndarray
    forward: np.ndarray
    lateral: np.ndarray
    fell: np.ndarray
    invalid: np.ndarray
    com: np.ndarray
    feet: np.ndarray
    feet_yaw: np.ndarray
    touch: np.ndarray
    active: np.ndarray
    qpos: np.ndarray  # f[N, S, T, nq] (for rendering)
    plausibility: dict[str, np.ndarray]  # mjxgp.analysis.plausibility.FIGURES, each f[N, S]


def with_duration(scenario: Scenario, replay_s: float | None) -> Scenario:
    """``scenario`` with every stage shortened to ``replay_s`` s (None: unchanged)."""
    if replay_s is None:
        return scenario
    return dataclasses.replace(scenario, duration_s=min(float(replay_s), scenario.duration_s))


def stack(programs: Sequence[gp.Programs]) -> gp.Programs:
    """Programs[4, L] each -> Programs[N, 4, L] (numpy)."""
    return gp.Programs(
        np.stack([np.asarray(p.ops) for p in programs]),
        np.stack([np.asarray(p.consts) for p in programs]),
    )


def training_slots(
    solutions: Sequence[Solution], n_extra: int, cfg: Any
) -> tuple[list[int], int] | None:
    """(slot of each of ``solutions`` and then of ``n_extra`` more individuals, batch size) for
    the training's layout of ``cfg`` (a TrainConfig): batch R x C x P, solution of (run r,
    controller c, index i) at ``(r * C + c) * P + i``. None if an index is unknown or the
    batch has too few free slots."""
    c_count, p = len(cfg.controllers), cfg.population
    size = cfg.runs * c_count * p
    slots = []
    for s in solutions:
        if s.index < 0 or s.controller not in cfg.controllers:
            return None
        r = s.run - cfg.first_run
        slots.append((r * c_count + cfg.controllers.index(s.controller)) * p + s.index)
    free = sorted(set(range(size)) - set(slots))
    if len(set(slots)) != len(slots) or len(free) < n_extra:
        return None
    return slots + free[:n_extra], size


def padded_size(n: int) -> int:
    """Batch size actually evaluated: the next power of two, at least MIN_BATCH."""
    return max(MIN_BATCH, 1 << max(0, n - 1).bit_length())


def _per_individual(rp: Replay, fn: Any) -> Replay:
    """``rp`` with ``fn`` applied to every per-individual array (also inside dict fields)."""
    new: dict[str, Any] = {}
    for f in dataclasses.fields(rp):
        v = getattr(rp, f.name)
        if isinstance(v, np.ndarray):
            new[f.name] = fn(v)
        elif isinstance(v, dict):
            new[f.name] = {k: fn(a) for k, a in v.items()}
    return dataclasses.replace(rp, **new)


def take(rp: Replay, idx: Sequence[int]) -> Replay:
    """The individuals ``idx`` of a replay."""
    sel = list(idx)
    return _per_individual(rp, lambda x: x[sel])


def expand(rp: Any, idx: Sequence[int], n: int) -> Any:
    """A replay of the subset ``idx`` laid out over all ``n`` solutions (others: NaN / False).
    Also any other frozen dataclass of per-individual arrays (claims.Outcomes)."""

    def put(x: np.ndarray) -> np.ndarray:
        fill = np.nan if np.issubdtype(x.dtype, np.floating) else False
        full = np.full((n, *x.shape[1:]), fill, x.dtype)
        full[list(idx)] = x
        return full

    return _per_individual(rp, put)


def switched_rhs(params: tuple[gp.Programs, jax.Array], inputs: jax.Array, cfg: GPConfig):
    """:func:`mjxgp.sim.gp_rhs` of ``params = (Programs[4, L], feedback bool[])``; with feedback
    off the sensor inputs (all but phi, phidot, z) are 0. inputs f32[2, 4, 11] -> f32[2, 4]."""
    programs, feedback = params
    keep = (jax.numpy.arange(inputs.shape[-1]) < N_OPEN_LOOP_INPUTS) | feedback
    return gp_rhs(programs, jax.numpy.where(keep, inputs, 0.0), cfg)


def evaluator(scenario: Scenario, sim: SimConfig, gp_cfg: GPConfig) -> Evaluator:
    """The jitted MJX evaluator of ``(Programs[N, 4, L], feedback bool[N])`` on `scenario`,
    with trajectories recorded; compiled once per shape of scenario (see the module's text)."""
    shape = Scenario(terrains=("flat",) * scenario.n_stages, duration_s=scenario.duration_s)
    return _evaluator_of_shape(shape, sim, gp_cfg).on(scenario)


@functools.cache
def _evaluator_of_shape(shape: Scenario, sim: SimConfig, gp_cfg: GPConfig) -> Evaluator:
    rhs = functools.partial(switched_rhs, cfg=gp_cfg)
    return make_evaluator(shape, sim, feedback=True, record=True, rhs=rhs)


def replay_mjx(
    programs: Sequence[gp.Programs],
    scenario: Scenario,
    sim: SimConfig,
    gp_cfg: GPConfig,
    *,
    feedback: bool | Sequence[bool] = True,
    layout: tuple[Sequence[int], int] | None = None,
) -> Replay:
    """Replay individuals (each Programs[4, L]) in ONE batched MJX call with record=True.

    feedback: one flag for all, or one per individual (False: sensor inputs set to 0).
    layout: (slot of each individual, batch size), e.g. :func:`training_slots`; default:
    slots 0..n-1 of a :func:`padded_size` batch. Free slots hold copies of the first one.
    """
    n = len(programs)
    if n == 0:
        raise ValueError("nothing to replay")
    slots, size = layout if layout is not None else (range(n), padded_size(n))
    slots = np.asarray(slots, int)
    fb = np.broadcast_to(np.asarray(feedback, bool), (n,)).copy()
    ind = (stack(programs), fb)
    where = np.zeros(size, int)  # which individual fills each slot
    where[slots] = np.arange(n)
    batch = jax.tree.map(lambda x: x[where], ind)
    res = evaluator(scenario, sim, gp_cfg)(batch)
    res = jax.tree.map(lambda x: np.asarray(x)[slots], res)
    tr = res.trajectory
    return Replay(
        scenario=scenario,
        feedback=fb,
        fitness=res.fitness,
        forward=res.forward,
        lateral=res.lateral,
        fell=res.fell,
        invalid=res.invalid,
        com=tr.com,
        feet=tr.feet,
        feet_yaw=tr.feet_yaw,
        touch=touching(tr.foot_force, sim.cpg),
        active=tr.active,
        qpos=tr.qpos,
        plausibility=plausibility.figures(tr, clearance(tr.qpos, scenario.terrains, sim)),
    )


def clearance(qpos: np.ndarray, terrains: Sequence[str], sim: SimConfig) -> np.ndarray:
    """f[N, S, T]: plausibility.body_clearance of recorded poses qpos f[N, S, T, nq], stage s
    on terrains[s], in the model of ``sim``."""
    m = build_model(sim)
    stages = [plausibility.body_clearance(m, qpos[:, s], t) for s, t in enumerate(terrains)]
    return np.stack(stages, axis=1)


def replay_solutions(
    solutions: Sequence[Solution],
    scenario: Scenario,
    sim: SimConfig,
    gp_cfg: GPConfig,
    *,
    feedback: bool | Sequence[bool] = True,
    layout: tuple[Sequence[int], int] | None = None,
) -> Replay:
    """:func:`replay_mjx` of solutions, in the given order."""
    progs = [s.programs for s in solutions]
    return replay_mjx(progs, scenario, sim, gp_cfg, feedback=feedback, layout=layout)


@dataclasses.dataclass(frozen=True)
class RunReplay:
    """A run's best individuals and the seeds, replayed in one batched MJX call.

    solutions: the best of each (run, controller), then the seeds (``n_best`` of the former).
    replay: all of them with their sensors on, in that order (N = len(solutions)).
    no_feedback: the controller-2 best individuals again with every sensor input 0 (the
        disabled-feedback test), laid out over the ``n_best`` best (others NaN / False);
        None without controller 2.
    layout_known: whether the replay used the training's batch layout (so the best
        individuals' replays repeat their stored fitness).
    top: index of the fittest best individual (:func:`fittest`).
    """

    solutions: tuple[Solution, ...]
    n_best: int
    replay: Replay
    no_feedback: Replay | None
    layout_known: bool
    top: int

    def best(self, controller: int) -> int | None:
        """Index of the fittest best individual of ``controller`` (:func:`fittest`), or None."""
        idx = [i for i in range(self.n_best) if self.solutions[i].controller == controller]
        return fittest(idx, self.solutions, self.replay.fitness) if idx else None


def fittest(idx: Sequence[int], solutions: Sequence[Solution], replayed: np.ndarray) -> int:
    """The fittest of solutions ``idx`` by stored fitness, the run's own ranking (off the
    training's device a replay ranks by that device's round-off, and a report must check the
    individual the run offers), by replayed fitness f[N] where none is stored."""

    def score(i: int) -> float:
        stored = solutions[i].fitness
        return stored if np.isfinite(stored) else replayed[i]

    return max(idx, key=score)


def replay_run(
    best: Sequence[Solution],
    seeds: Sequence[Solution],
    scenario: Scenario,
    cfg: Any,
    training_layout: bool = True,
) -> RunReplay:
    """Replay ``best`` (a run's best individuals), the ``seeds`` and the disabled-feedback
    test of the controller-2 ones on ``scenario`` in one MJX call. cfg: the run's TrainConfig
    (sim, gp, batch layout). training_layout: in the training's batch layout where it is known
    (R x C x P worlds: the stored fitnesses repeat exactly on the training's device kind,
    :meth:`Run.trained_here`); False: in the smallest padded batch (32 worlds, against
    a full-size run's thousands: the replay a CPU can afford), as close as the other on another
    device kind, whose round-off differs anyway."""
    everyone = list(best) + list(seeds)
    c2 = [i for i, s in enumerate(best) if s.controller == 2]
    flags = [True] * len(everyone) + [False] * len(c2)
    layout = training_slots(best, len(flags) - len(best), cfg) if training_layout else None
    both = replay_solutions(
        everyone + [best[i] for i in c2], scenario, cfg.sim, cfg.gp, feedback=flags, layout=layout
    )
    normal = take(both, range(len(everyone)))
    no_fb = expand(take(both, range(len(everyone), len(flags))), c2, len(best)) if c2 else None
    top = fittest(range(len(best)), everyone, normal.fitness)
    return RunReplay(tuple(everyone), len(best), normal, no_fb, layout is not None, top)


@functools.cache
def _rhs(gp_cfg: GPConfig) -> Any:
    # one object per config, so the reference path's jitted controller compiles once
    return functools.partial(gp_rhs, cfg=gp_cfg)


@dataclasses.dataclass(frozen=True)
class Reference:
    """MuJoCo C replay of one individual on each stage (lists over stages)."""

    forward: np.ndarray  # f[S] m
    lateral: np.ndarray  # f[S] m
    fell: np.ndarray  # bool[S]
    invalid: bool
    com: tuple[np.ndarray, ...]  # S x f[T, 3]
    feet: tuple[np.ndarray, ...]  # S x f[T, 2, 3]
    touch: tuple[np.ndarray, ...]  # S x bool[T, 2]
    active: tuple[np.ndarray, ...]  # S x bool[T]
    qpos: tuple[np.ndarray, ...]  # S x f[T, nq]
    plausibility: dict[str, np.ndarray]  # mjxgp.analysis.plausibility.FIGURES, each f[S]


def replay_reference(
    programs: gp.Programs,
    scenario: Scenario,
    sim: SimConfig,
    gp_cfg: GPConfig,
    *,
    feedback: bool = True,
) -> Reference:
    """Replay one individual Programs[4, L] on every stage of ``scenario`` in MuJoCo C."""
    from mjxgp.sim.reference import simulate_stage

    params = jax.tree.map(jax.numpy.asarray, programs)
    stages = [
        simulate_stage(_rhs(gp_cfg), params, scenario, s, sim, feedback=feedback)
        for s in range(scenario.n_stages)
    ]
    m = build_model(sim)
    figs = [
        plausibility.figures(r, plausibility.body_clearance(m, r.qpos, t))
        for r, t in zip(stages, scenario.terrains, strict=True)
    ]
    return Reference(
        forward=np.array([r.forward for r in stages]),
        lateral=np.array([r.lateral for r in stages]),
        fell=np.array([r.fell for r in stages]),
        invalid=any(r.invalid for r in stages),
        com=tuple(r.com for r in stages),
        feet=tuple(r.feet for r in stages),
        touch=tuple(touching(r.foot_force, sim.cpg) for r in stages),
        active=tuple(r.active for r in stages),
        qpos=tuple(r.qpos for r in stages),
        plausibility={k: np.array([f[k] for f in figs]) for k in plausibility.FIGURES},
    )


def agreement(mjx_replay: Replay, i: int, ref: Reference) -> dict[str, np.ndarray]:
    """Per stage: MJX minus MuJoCo C forward and lateral displacement (m), and fall match."""
    return {
        "d_forward": mjx_replay.forward[i] - ref.forward,
        "d_lateral": mjx_replay.lateral[i] - ref.lateral,
        "same_fall": mjx_replay.fell[i] == ref.fell,
    }
