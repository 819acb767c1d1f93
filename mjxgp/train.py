"""Main command: ``python -m mjxgp.train exp=<name> [key=value ...]`` or ``resume=<run folder>``
(or ``resume=<archive.tar.gz>``, see :mod:`mjxgp.archive`).

The command's own I/O (console lines, signals, exit status) lives here; the run folder it
writes (layout, config.json with the physics record, checkpoints, logs, summary) is
:mod:`mjxgp.runfolder`'s; the evolution itself is the pure :func:`mjxgp.evolve.step` on
:func:`mjxgp.config.evolve_config`'s part of the settings.

Exit status: 0 the run finished; 2 bad settings or a bad archive (nothing was started);
75 (EX_TEMPFAIL) stopped at ``budget_s`` with a checkpoint, not finished: resume it;
130 interrupted (Ctrl-C, SIGTERM), not finished: resume it.
"""

from __future__ import annotations

import dataclasses
import functools
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from mjxgp import cli, fsio, runfolder
from mjxgp import config as C
from mjxgp.config import ConfigError, TrainConfig

MakeEvaluate = Callable[[TrainConfig], Any]
"""``cfg -> evaluate_fn``, the seam where tests inject a fake simulator."""

EXIT_FINISHED = 0
EXIT_BAD_SETTINGS = cli.EXIT_USAGE
EXIT_RESUME = 75  # EX_TEMPFAIL of sysexits.h: "try again", here "resume me"
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what a shell reports for Ctrl-C


def default_evaluator(cfg: TrainConfig) -> Any:
    """The batched MJX evaluator of ``cfg.scenario`` (feedback wired only if controller 2 runs).

    Cached, so commands in one process with the same scenario share one compiled step.
    """
    return _evaluator(cfg.scenario, cfg.sim, cfg.gp, 2 in cfg.controllers)


@functools.cache
def _evaluator(scenario: Any, sim: Any, gp_cfg: Any, feedback: bool) -> Any:
    from mjxgp.sim import make_evaluator

    # the interpreter follows the GP settings (program length, stack, dispatch)
    return make_evaluator(scenario, sim, feedback=feedback, gp=gp_cfg)


def default_feasibility(cfg: TrainConfig) -> Any:
    """The generation-0 feasibility check of ``cfg`` (cached like the evaluator)."""
    return _feasibility(cfg.scenario, cfg.sim, cfg.gp)


@functools.cache
def _feasibility(scenario: Any, sim: Any, gp_cfg: Any) -> Any:
    from mjxgp.sim.openloop import make_feasibility_check

    return make_feasibility_check(scenario, sim, gp_cfg)


# --------------------------------------------------------------------------------------------
# Progress lines
# --------------------------------------------------------------------------------------------


def _redraw_parts(
    cfg: TrainConfig, shares: tuple, kind: str, what: str, rounds_are: str = "rounds"
) -> str:
    """``c1 0.2 % <kind> -> 96.0 % (1412 <what> redrawn, 30 <rounds_are>)`` per controller,
    from (before, after, redrawn, rounds) arrays [R, C] of InitStats."""
    before, after, redrawn, rounds = (np.asarray(x) for x in shares)
    return "; ".join(
        f"c{c} {100 * float(np.mean(before[:, ci])):.1f} % {kind} -> "
        f"{100 * float(np.mean(after[:, ci])):.1f} % ({int(np.sum(redrawn[:, ci]))} {what} "
        f"redrawn, {int(np.max(rounds[:, ci]))} {rounds_are})"
        for ci, c in enumerate(cfg.controllers)
    )


def init_line(cfg: TrainConfig, stats: Any, seconds: float) -> str:
    """``generation 0 feasible: c1 0.2 % as drawn -> 96.0 % (1412 programs redrawn, 30 rounds)``."""
    if cfg.init_redraws == 0:
        return "generation 0: no feasibility check (init_redraws=0)"
    shares = (stats.feasible_before, stats.feasible, stats.redrawn, stats.rounds)
    parts = _redraw_parts(cfg, shares, "as drawn", "programs")
    return f"generation 0 feasible: {parts} [{seconds:.1f} s]"


def invalid_line(cfg: TrainConfig, stats: Any) -> str:
    """``generation 0 evaluated: c2 48.6 % v_nan -> 0.0 % (243 individuals redrawn, 2
    evaluations more)``: of candidates, then of the population (:func:`evolve.first_generation`)."""
    shares = (stats.invalid_before, stats.invalid, stats.invalid_redrawn, stats.invalid_rounds)
    parts = _redraw_parts(cfg, shares, "v_nan", "individuals", "evaluations more")
    return f"generation 0 evaluated: {parts}"


def progress_line(cfg: TrainConfig, m: Any, g: int, elapsed: float, eta: float, eps: float) -> str:
    """``gen 3/100 | c1 best 0.41 0.38 | c2 best 0.44 0.40 | 1m02s, ETA 20m | 81 eval/s``."""
    best = np.asarray(m.best)
    parts = [f"gen {g + 1}/{cfg.generations}"]
    for ci, c in enumerate(cfg.controllers):
        parts.append(f"c{c} best " + " ".join(f"{v:.3f}" for v in best[:, ci]))
    parts.append(f"{cli.duration(elapsed)}, ETA {cli.duration(eta)}")
    parts.append(f"{eps:.0f} eval/s")
    return " | ".join(parts)


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def prepare_folder(cfg: TrainConfig) -> TrainConfig:
    """Decide the output folder (nothing is written yet). Raises ConfigError, naming ``out``
    (or ``resume``), if it is a file, cannot be written, or is taken: a new run goes only into
    a missing or empty folder, or with ``overwrite=true`` replaces a run folder (never any
    other folder)."""
    if cfg.resume is not None:
        key, folder = ("resume", Path(cfg.resume)) if cfg.out == cfg.resume else ("out", cfg.out)
        why = fsio.unwritable(folder)
        if why:
            raise ConfigError(f"{key}: cannot write into {folder}: {why}")
        return cfg
    out = Path(cfg.out) if cfg.out else runfolder.default_out(cfg.exp)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"out: {out} is a file, not a folder")
    why = fsio.unwritable(out)
    if why:
        raise ConfigError(f"out: cannot create or write {out}: {why}")
    if out.exists() and any(out.iterdir()):
        if not cfg.overwrite:
            raise ConfigError(
                f"out: {out} exists; choose another out=, resume={out} or overwrite=true"
            )
        if not runfolder.is_run_folder(out):
            raise ConfigError(
                f"out: {out} is not a run folder of this project (no {runfolder.RUN_MARKER}); "
                "overwrite=true replaces only run folders: choose another out="
            )
        here = Path.cwd().resolve()
        if out.resolve() == here or out.resolve() in here.parents:
            raise ConfigError(f"out: {out} holds the current folder; not replaced")
    return dataclasses.replace(cfg, out=str(out))


def check_resume(cfg: TrainConfig) -> None:
    """Refuse a resume whose settings contradict its checkpoints, or whose physics (model file,
    solver options) differs from the run's (ConfigError naming the key); warn if the run did
    not record its physics.

    Call before :func:`unpack_resume`, so a refused archive is not unpacked."""
    if cfg.resume is None:
        return
    from mjxgp import archive

    source = Path(cfg.resume)
    try:
        done = runfolder.checkpointed_generations(source)
        note, differs = runfolder.physics_note(source, cfg)
    except archive.ArchiveError as e:
        raise ConfigError(f"resume: {e}") from None
    if differs:
        raise ConfigError(
            f"resume: {note}; the rest of the run would evolve under other physics: resume "
            "with the model file and sim settings it was made with, or start a new run"
        )
    if note:
        runfolder.warn(note)
    if cfg.generations < done:
        raise ConfigError(
            f"generations: {cfg.generations} is fewer than the {done} already done "
            f"(checkpoint {done} of {cfg.resume}); give generations >= {done}"
        )


def process_share(cfg: TrainConfig, index: int, count: int) -> TrainConfig:
    """The part of a multi-host command that process ``index`` of ``count`` runs: its share of
    the runs (same run indices, hence the same key streams, as on one host), in
    ``<out>/process<index>``, as an ordinary one-host config (so it resumes on its own)."""
    if cfg.runs % count:
        raise ConfigError(f"runs: {cfg.runs} runs do not split evenly over {count} processes")
    share = cfg.runs // count
    return dataclasses.replace(
        cfg,
        runs=share,
        first_run=cfg.first_run + index * share,
        out=str(Path(cfg.out) / f"process{index}"),
        distributed=C.DistributedConfig(),
    )


def start_distributed(cfg: TrainConfig) -> TrainConfig:
    """Initialise jax.distributed and return this process's :func:`process_share`."""
    d = cfg.distributed
    jax.distributed.initialize(
        coordinator_address=d.coordinator, num_processes=d.num_processes, process_id=d.process_id
    )
    return process_share(cfg, jax.process_index(), jax.process_count())


def budget_stop(budget_s: float | None, spent_s: float, recent_s: Sequence[float]) -> bool:
    """Whether to stop before the next generation: it would end past ``budget_s``.

    ``spent_s`` is the command's time so far (compile included), ``recent_s`` the wall times
    of its generations so far, newest last (generation 0's divided by its evaluations, as
    its v_nan rule may evaluate it several times); the next is estimated as the slowest of the
    last 3 (generation times drift as programs grow). Never stops before a first generation,
    so every command makes progress however small the budget.
    """
    if budget_s is None or not recent_s:
        return False
    return spent_s + max(recent_s[-3:]) > budget_s


@dataclasses.dataclass(frozen=True)
class Begun:
    """Where a command's evolution starts: a restored checkpoint or a fresh generation 0."""

    state: Any  # EvolutionState
    generation: int  # generations already done (0: none)
    elapsed_s: float  # the run's evolution time before this command
    init_stats: Any  # generation 0's InitStats (numpy); None when restored


def open_folder(cfg: TrainConfig) -> Path:
    """Claim ``cfg.out`` (:func:`mjxgp.runfolder.claim_folder`) and write its config.json.

    A new run records the physics it evolves with; a resume keeps the record it has (the
    resume was refused if it differs, see :func:`check_resume`), or the lack of one. On resume
    generations / checkpoint_every may have changed: config.json is kept current."""
    folder = Path(cfg.out)
    runfolder.claim_folder(cfg)
    physics = (
        runfolder.physics_record(cfg.sim)
        if cfg.resume is None
        else runfolder.recorded_physics(folder)
    )
    runfolder.write_config(folder, cfg, physics)
    return folder


def restored(cfg: TrainConfig, folder: Path) -> Begun | None:
    """The newest usable checkpoint of a resumed ``folder`` (bad ones set aside), or None."""
    from mjxgp import evolve

    got = runfolder.restore(folder, cfg, quarantine=True)
    if got is None:
        if steps := runfolder.checkpoint_steps(folder):
            # starting over would cut the logs of the generations those checkpoints hold
            raise ConfigError(
                f"resume: none of {folder}'s checkpoints {steps} can be read (each named "
                "above); its checkpoints and logs are left as they were. Resume with the software "
                "that wrote them, or start a new run"
            )
        print(f"{folder}: no checkpoint yet; starting from generation 0")
        return None
    tree, meta = got
    # via numpy: uncommitted arrays like a fresh state's, so the compiled step is reused
    tree = jax.tree.map(lambda x: jax.numpy.asarray(np.asarray(x)), tree)
    state = evolve.from_tree(tree, runfolder.state_like(cfg))
    start, elapsed0 = int(meta["generation"]), float(meta.get("elapsed_s", 0.0))
    print(f"{folder}: resuming at generation {start}")
    return Begun(state, start, elapsed0, None)


def generation_zero(cfg: TrainConfig, ec: Any) -> Begun:
    """Generation 0, made feasible (the redraws run the physics)."""
    from mjxgp import evolve

    t0 = time.perf_counter()
    seeds = evolve.seed_programs(cfg.n_seeds, cfg.gp)
    key = evolve.initial_key(cfg.seed)
    state, init_stats = evolve.jit_init(ec, key, seeds, default_feasibility(cfg))
    init_stats = jax.tree.map(np.asarray, init_stats)
    print(init_line(cfg, init_stats, time.perf_counter() - t0), flush=True)
    return Begun(state, 0, 0.0, init_stats)


class Checkpoints:
    """The command's checkpoints: every ``checkpoint_every`` generations and the last one
    (:meth:`after`), and where the command stops early between them (:meth:`finish`)."""

    def __init__(self, cfg: TrainConfig, folder: Path, saved: int) -> None:
        self.cfg = cfg
        # the newest generation with a checkpoint (at start: restored, or nothing to lose)
        self.saved = saved
        self.writer = runfolder.CheckpointWriter(folder)

    def save(self, done: int, state: Any, elapsed_s: float) -> None:
        self.writer.save(done, state, elapsed_s)
        self.saved = done

    def after(self, done: int, state: Any, elapsed_s: float) -> None:
        """Checkpoint generation ``done`` if it is due."""
        if done % self.cfg.checkpoint_every == 0 or done == self.cfg.generations:
            self.save(done, state, elapsed_s)

    def finish(self, state: Any, elapsed_s: float) -> None:
        """Checkpoint the last generation if not yet done (stopped at the budget between
        ``checkpoint_every`` generations), and wait until it is committed."""
        done = int(state.generation)
        if done > self.saved:
            self.save(done, state, elapsed_s)
        self.writer.wait()

    def close(self) -> None:
        self.writer.close()  # never leave a half-written checkpoint behind


def generations(
    cfg: TrainConfig,
    ec: Any,
    evaluate_fn: Any,
    begun: Begun,
    logs: runfolder.Logs,
    checkpoints: Checkpoints,
    clock: tuple[float, float],
) -> tuple[Any, str]:
    """The generation loop from ``begun``: step, log, print progress, checkpoint; stops
    early at ``cfg.budget_s`` (:func:`budget_stop`). ``clock``: the ``time.perf_counter()``
    the budget counts from and the one this command's evolution time counts from.

    Returns the last state and the compile note ("compile 12.3 s", or "" if nothing ran)."""
    from mjxgp import evolve

    started, t_begin = clock
    state, n_eval = begun.state, cfg.runs * len(cfg.controllers) * cfg.population
    times: list[float] = []
    laps: list[float] = []  # whole generations (step, logs, checkpoint): what budget_s meters
    compile_note = ""
    step_feasibility = default_feasibility(cfg) if cfg.offspring_redraws else None
    if begun.generation < cfg.generations:
        t0 = time.perf_counter()
        evolve.compile_step(state, evaluate_fn, ec, step_feasibility)
        compile_note = f"compile {time.perf_counter() - t0:.1f} s"
    for g in range(begun.generation, cfg.generations):
        spent = time.perf_counter() - started
        if budget_stop(cfg.budget_s, spent, laps):
            print(
                f"budget_s={cfg.budget_s:g}: {spent:.1f} s spent, generation {g} would take "
                f"~{max(laps[-3:]):.1f} s more; stopping after {g} of {cfg.generations}",
                flush=True,
            )
            break
        t0 = time.perf_counter()
        evaluations = 1  # of the population's size: what one generation's time is made of
        if g == 0 and begun.init_stats is not None and cfg.init_invalid_redraws > 0:
            state, metrics, logs.init = evolve.first_generation(
                state, evaluate_fn, ec, cfg.n_seeds, cfg.init_invalid_redraws,
                begun.init_stats, default_feasibility(cfg), step_feasibility,
                lambda kind, done, left: print(
                    f"generation 0: evaluation {done}/{cfg.init_invalid_redraws} more ({kind}), "
                    f"{int(left.sum())} random individuals v_nan", flush=True
                ),
            )  # fmt: skip
            print(invalid_line(cfg, logs.init), flush=True)
            evaluations += int(np.max(logs.init.invalid_rounds))
        else:
            state, metrics = evolve.jit_step(state, evaluate_fn, ec, step_feasibility)
        jax.block_until_ready(state)
        dt_s = time.perf_counter() - t0
        times.append(dt_s / evaluations)  # per generation of one evaluation, for the ETA
        eps = n_eval * evaluations / dt_s  # individuals simulated per second
        logs.generation(metrics, dt_s, eps)
        elapsed = begun.elapsed_s + time.perf_counter() - t_begin
        eta = float(np.mean(times[-5:])) * (cfg.generations - g - 1)
        line = progress_line(cfg, metrics, g, elapsed, eta, eps)
        if len(times) == 1:
            line += f" ({compile_note} before this generation)"
        print(line, flush=True)
        checkpoints.after(g + 1, state, elapsed)
        laps.append((time.perf_counter() - t0) / evaluations)  # the budget's estimate, likewise
    return state, compile_note


def run(
    cfg: TrainConfig,
    *,
    make_evaluate: MakeEvaluate = default_evaluator,
    started: float | None = None,
) -> Any:
    """Evolve ``cfg`` (validated, ``out`` decided by :func:`prepare_folder`); returns the state.

    With ``cfg.budget_s`` it stops early (see :func:`budget_stop`) with a checkpoint of the last
    generation; the returned state's ``generation`` then is below ``cfg.generations``.
    ``started`` is the ``time.perf_counter()`` the budget counts from (default: now).
    A KeyboardInterrupt (Ctrl-C, SIGTERM) lets a pending checkpoint finish, then re-raises.
    """
    started = time.perf_counter() if started is None else started
    folder = open_folder(cfg)
    ec = C.evolve_config(cfg)
    evaluate_fn = make_evaluate(cfg)
    begun = restored(cfg, folder) if cfg.resume is not None else None
    if begun is not None:  # summary.json must not tell of a later or finished state meanwhile
        done = int(begun.state.generation) >= cfg.generations
        extra = {"finished": done, "elapsed_s": begun.elapsed_s, "compile": ""}
        runfolder.write_summary(cfg, folder, begun.state, extra)
    begun = begun or generation_zero(cfg, ec)
    logs = runfolder.Logs(cfg, folder, begun.generation, begun.init_stats)
    checkpoints = Checkpoints(cfg, folder, begun.generation)
    t_begin = time.perf_counter()
    try:
        clock = (started, t_begin)
        state, compile_note = generations(cfg, ec, evaluate_fn, begun, logs, checkpoints, clock)
        elapsed = begun.elapsed_s + time.perf_counter() - t_begin
        checkpoints.finish(state, elapsed)
        summary = {
            "finished": int(state.generation) >= cfg.generations,
            "elapsed_s": elapsed,
            "compile": compile_note,
        }
        runfolder.write_summary(cfg, folder, state, summary)
    finally:
        checkpoints.close()
        logs.close()
    return state


def _sigterm(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def use_compilation_cache(folder: str | None) -> None:
    """Point JAX's persistent compilation cache at ``folder`` (None: leave JAX's setting).

    Process-wide, so set only by the command's entry point, before anything compiles."""
    if folder is None:
        return
    Path(folder).mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(Path(folder).absolute()))


def unpack_resume(cfg: TrainConfig) -> TrainConfig:
    """For ``resume=<archive>``: unpack it into ``cfg.out`` (a new folder, see
    :func:`mjxgp.config.load_config`) and resume that folder. Other configs pass through.

    Raises ConfigError naming the archive (and the member) if it cannot be unpacked."""
    from mjxgp import archive

    if cfg.resume is None or Path(cfg.resume) == Path(cfg.out or ""):
        return cfg
    try:
        folder = archive.unpack(cfg.resume, cfg.out)
    except archive.ArchiveError as e:
        raise ConfigError(f"resume: {e}") from None
    print(f"{cfg.resume}: unpacked into {folder}")
    return dataclasses.replace(cfg, resume=str(folder))


def _resume_hint(cfg: TrainConfig) -> str:
    budget = f" budget_s={cfg.budget_s:g}" if cfg.budget_s is not None else ""
    cache = f" jax_cache_dir={cfg.jax_cache_dir}" if cfg.jax_cache_dir else ""
    return f"python -m mjxgp.train resume={cfg.out}{budget}{cache}"


COMMAND = cli.Command(
    prog="mjxgp.train",
    doc=__doc__.split("\n\n")[0]
    + f"\n\nExperiments ({C.EXPERIMENTS_DIR}): {', '.join(C.experiments())}.\n\n"
    + __doc__.split("\n\n")[-1],
    options=TrainConfig,
    usage=(
        "resume=<run folder> [generations=N] [budget_s=S]",
        "resume=<archive.tar.gz> [out=<new folder>] [...]",
        f"exp=<name> resume={C.LATEST} [...]    (continues {C.RUNS_DIR}/<name>/{C.LATEST})",
    ),
    load=C.load_config,
)


@cli.command(COMMAND)
def main(cfg: TrainConfig, *, make_evaluate: MakeEvaluate | None = None) -> int:
    """Command-line entry point, ``main(argv)``; returns the exit status: 0 finished, 2 bad
    settings or archive, 75 stopped at ``budget_s`` (resume to continue), 130 interrupted
    (resume to continue)."""
    started = time.perf_counter()  # budget_s counts from here: compile time is in the budget
    new_default_folder = cfg.out is None and cfg.resume is None
    if cfg.distributed.enabled:
        cfg = start_distributed(cfg)
    cfg = prepare_folder(cfg)
    check_resume(cfg)
    cfg = unpack_resume(cfg)
    use_compilation_cache(cfg.jax_cache_dir)
    print(
        f"{cfg.out}: exp={cfg.exp} runs={cfg.runs} controllers={list(cfg.controllers)} "
        f"population={cfg.population} generations={cfg.generations} seed={cfg.seed}"
    )
    if new_default_folder:
        runfolder.link_latest(Path(cfg.out))
    # SIGTERM (a scheduler's stop) checkpoints like Ctrl-C, for this call only: a caller that
    # runs main in-process (tests, notebooks) gets its own handler back
    try:
        previous = signal.signal(signal.SIGTERM, _sigterm)
        installed = True
    except ValueError:  # not the main thread
        installed = False
    try:
        state = run(cfg, make_evaluate=make_evaluate or default_evaluator, started=started)
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with: {_resume_hint(cfg)}")
        return EXIT_INTERRUPTED
    finally:
        if installed:  # None: a handler set outside Python, which Python cannot put back
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
    done = int(state.generation)
    if done < cfg.generations:
        print(
            f"not finished ({done} of {cfg.generations} generations, checkpointed); "
            f"exit {EXIT_RESUME}; continue with: {_resume_hint(cfg)}"
        )
        return EXIT_RESUME
    print(f"done: {Path(cfg.out) / 'summary.json'}")
    return EXIT_FINISHED


if __name__ == "__main__":
    sys.exit(main())
