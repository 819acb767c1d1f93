"""Main command: ``python -m mjxgp.train exp=<name> [key=value ...]`` or ``resume=<run folder>``
(or ``resume=<archive.tar.gz>``, see :mod:`mjxgp.archive`).

All I/O lives here; the evolution itself is the pure :func:`mjxgp.evolve.step`.

Run folder layout::

    .mjxgp-run           marker of a run folder (``overwrite=true`` replaces only those)
    config.json          resolved TrainConfig (``resume=`` reads it back)
    checkpoints/<g>/     orbax: state = EvolutionState at generation g (population g, not yet
                         evaluated, the key that varies it, the evaluation of population g - 1
                         and the champion of generations < g), meta = JSON with a digest
    best.jsonl           per generation and (run, controller): the best individual, infix + tokens
    metrics.jsonl        per generation and (run, controller): the logged statistics
    tb/run<r>_c<c>/      tensorboardX event files
    summary.json         the best individual of each (run, controller) over the evaluated
                         generations, and whether the run finished (``finished``)

A checkpoint is written after the logs of its generations (event files fsynced), so on resume
the logs are cut back to the checkpoint and the rerun generations are logged again, once; the
event files get a purge step, so TensorBoard hides what is rewritten. Every file but the event
files is written through :mod:`mjxgp.fsio` (temporary file, fsync, rename): a kill at any
instant leaves the old or the new version of each file.

Exit status: 0 the run finished; 2 bad settings or a bad archive (nothing was started);
75 (EX_TEMPFAIL) stopped at ``budget_s`` with a checkpoint, not finished: resume it;
130 interrupted (Ctrl-C, SIGTERM), not finished: resume it.
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import functools
import hashlib
import io
import json
import math
import os
import shutil
import signal
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path, PurePosixPath
from typing import Any

import jax
import numpy as np

from mjxgp import cli, fsio
from mjxgp import config as C
from mjxgp.config import ConfigError, TrainConfig

MakeEvaluate = Callable[[TrainConfig], Any]
"""``cfg -> evaluate_fn``, the seam where tests inject a fake simulator."""

CHECKPOINT_DIR = "checkpoints"
RUN_MARKER = ".mjxgp-run"  # written into every run folder this project creates
EXIT_FINISHED = 0
EXIT_BAD_SETTINGS = cli.EXIT_USAGE
EXIT_RESUME = 75  # EX_TEMPFAIL of sysexits.h: "try again", here "resume me"
EXIT_INTERRUPTED = 130  # 128 + SIGINT, what a shell reports for Ctrl-C
MAX_TO_KEEP = 3  # more than one, so a corrupt last checkpoint can fall back to the previous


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


def seed_programs(cfg: TrainConfig) -> Any:
    """Programs[n_seeds, 4, L]: the hand-tuned gait and its variants, or None if n_seeds = 0."""
    if cfg.n_seeds == 0:
        return None
    from mjxgp import gp
    from mjxgp.sim.gait import seed_texts

    texts = seed_texts(cfg.n_seeds)
    inds = [gp.parse_individual(list(t), cfg.gp) for t in texts]
    return jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *inds)


# --------------------------------------------------------------------------------------------
# Output folder and checkpoints
# --------------------------------------------------------------------------------------------


def default_out(cfg: TrainConfig) -> Path:
    """``runs/<exp>/<UTC timestamp>``; a numeric suffix if two commands start the same second."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = C.RUNS_DIR / cfg.exp / stamp
    out, i = base, 1
    while out.exists():
        out, i = base.with_name(f"{stamp}-{i}"), i + 1
    return out


def link_latest(out: Path) -> None:
    """Point ``<out's parent>/latest`` at ``out``, so ``resume=latest`` (and TensorBoard, a
    shell) find the newest run without its timestamp; a file system without links skips it."""
    link, tmp = out.parent / C.LATEST, out.parent / f".{C.LATEST}.{os.getpid()}"
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.unlink(missing_ok=True)
        os.symlink(out.name, tmp, target_is_directory=True)
        os.replace(tmp, link)  # atomic: a reader sees the old or the new link
    except OSError as e:
        print(f"note: {link} not updated ({e})")


def state_digest(tree: Any) -> str:
    """sha256 over every leaf's shape, dtype and bytes, in tree order."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{jax.tree_util.keystr(path)}:{a.dtype}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _manager(folder: Path, writable: bool = True) -> Any:
    """Orbax manager of ``folder/checkpoints``. Only the writer may delete unfinished saves
    (a kill -9 leaves them): a reader must not touch a save in flight of a live run."""
    import orbax.checkpoint as ocp

    extra: dict[str, Any] = {}
    if jax.process_count() > 1:
        # each process owns its run folder (see process_share): no cross-host barriers; orbax
        # then leaves creating the folder to us
        k = jax.process_index()
        extra["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
            primary_host=k, active_processes={k}, barrier_sync_key_prefix=f"process{k}"
        )
        if writable:
            (folder / CHECKPOINT_DIR).mkdir(parents=True, exist_ok=True)
    options = ocp.CheckpointManagerOptions(
        max_to_keep=MAX_TO_KEEP,
        create=writable and not extra,
        cleanup_tmp_directories=writable,
        read_only=not writable,
        **extra,
    )
    return ocp.CheckpointManager((folder / CHECKPOINT_DIR).absolute(), options=options)


def abstract_like(tree: Any) -> Any:
    """ShapeDtypeStructs of ``tree`` on this process's first device: what a restore targets."""
    sharding = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree)


def restore_latest(
    folder: Path,
    like: Any,
    check: Callable[[Any], None] | None = None,
    *,
    quarantine: bool = False,
) -> tuple[Any, dict[str, Any]] | None:
    """Newest checkpoint of ``folder`` that restores and matches its digest, else None.

    ``like`` is the state tree (arrays or ShapeDtypeStructs) it must match, ``check`` an extra
    test of the restored tree that raises if it is unusable. Bad checkpoints (unreadable,
    wrong shapes, digest mismatch) are reported and skipped. Read-only unless ``quarantine``
    (the resuming writer): then bad ones move to ``corrupt/`` so their steps can be rewritten,
    and unfinished saves are cleaned up.
    """
    import orbax.checkpoint as ocp

    if not (folder / CHECKPOINT_DIR).is_dir():
        return None
    mngr = _manager(folder, writable=quarantine)
    found = None
    bad = []
    for s in sorted(mngr.all_steps(), reverse=True):
        try:
            got = mngr.restore(
                s,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(abstract_like(like)), meta=ocp.args.JsonRestore()
                ),
            )
            tree, meta = got["state"], dict(got["meta"])
            digest = state_digest(tree)
            if meta.get("digest") != digest or int(meta.get("generation", -1)) != s:
                raise ValueError("digest or generation does not match the metadata")
            if check is not None:
                check(tree)
            found = (tree, meta)
            break
        except Exception as e:  # any failure means this step is unusable
            # one line: tensorstore's errors run to several hundred characters over many lines
            why = " ".join(str(e).split())
            why = why if len(why) <= 160 else why[:157] + "..."
            then = "set aside in corrupt/" if quarantine else "skipped"
            print(
                f"checkpoint {s}: unusable ({type(e).__name__}: {why}); {then}, "
                "trying the previous one"
            )
            bad.append(s)
    mngr.close()
    for s in bad if quarantine else ():
        dest = folder / "corrupt" / f"{s}-{int(time.time())}"
        dest.parent.mkdir(exist_ok=True)
        shutil.move(str(folder / CHECKPOINT_DIR / str(s)), dest)
    return found


def check_programs(tree: dict[str, Any], cfg: TrainConfig) -> None:
    """Raise ValueError unless the checkpoint's programs are well-formed GP programs."""
    from mjxgp import gp

    for part in ("programs", "champion"):
        p = tree[part]["programs"] if part == "champion" else tree[part]
        ops, consts = (np.asarray(p[k]) for k in ("ops", "consts"))
        length = ops.shape[-1]
        gp.validate(gp.Programs(ops.reshape(-1, length), consts.reshape(-1, length)), cfg.gp)


def _truncate_jsonl(path: Path, generation: int) -> None:
    """Keep only the records of generations before ``generation`` (atomically: a kill here
    leaves the whole old file)."""
    if not path.exists():
        return
    keep = []
    for line in path.read_text().splitlines():
        try:
            if json.loads(line)["generation"] < generation:
                keep.append(line)
        except (json.JSONDecodeError, KeyError, TypeError):
            continue  # a line cut by a kill (before writes were atomic) or foreign
    fsio.atomic_write_text(path, "".join(k + "\n" for k in keep))


# --------------------------------------------------------------------------------------------
# Logging
# --------------------------------------------------------------------------------------------


def _individual(programs: Any, r: int, c: int) -> dict[str, Any]:
    from mjxgp import gp

    ops = np.asarray(programs.ops[r, c])
    consts = np.asarray(programs.consts[r, c])
    infix = [gp.to_infix(gp.Programs(ops[k], consts[k])) for k in range(ops.shape[0])]
    return {"infix": infix, "ops": ops.tolist(), "consts": consts.tolist()}


def _fmt_time(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    s = int(round(s))
    h, rem = divmod(s, 3600)
    return f"{h}h{rem // 60:02d}m{rem % 60:02d}s" if h else f"{rem // 60}m{rem % 60:02d}s"


class EventFile:
    """A TensorBoard event file written synchronously: when :meth:`flush` returns, every scalar
    added is on disk (fsynced). tensorboardX's SummaryWriter queues events to a writer thread
    that its flush does not wait for, so its events could lag a committed checkpoint.

    Opens with a purge step (a SessionLog START at ``purge_step``): TensorBoard then hides the
    events of the folder's earlier files at steps >= ``purge_step``, which a resume rewrites.
    """

    def __init__(self, logdir: Path, purge_step: int) -> None:
        from tensorboardX.event_file_writer import EventsWriter
        from tensorboardX.proto.event_pb2 import Event, SessionLog

        logdir.mkdir(parents=True, exist_ok=True)
        # unique per command and in time order by name (TensorBoard reads files sorted by name):
        # EventsWriter names files by the second, and two commands in one second would
        # otherwise truncate each other's file
        self._w = EventsWriter(str(logdir / "events"), f".{time.time_ns()}.{os.getpid()}")
        start = SessionLog(status=SessionLog.START)
        self._w.write_event(Event(wall_time=time.time(), step=purge_step, session_log=start))

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        from tensorboardX.proto.event_pb2 import Event
        from tensorboardX.summary import scalar

        self._w.write_event(Event(wall_time=time.time(), step=step, summary=scalar(tag, value)))

    def flush(self) -> None:
        self._w.flush()  # file flush and fsync

    def close(self) -> None:
        self._w.flush()
        self._w.close()


class _Logs:
    """Event files, JSON lines and the progress line of one command."""

    def __init__(self, cfg: TrainConfig, folder: Path, start: int, init: Any) -> None:
        self.cfg, self.folder, self.init = cfg, folder, init
        # replays repeat stored fitnesses bit for bit only on the same kind of device
        self.device = jax.local_devices()[0].device_kind
        for name in ("best.jsonl", "metrics.jsonl"):
            _truncate_jsonl(folder / name, start)
        # purge from `start` always, 0 included: a resume with no usable checkpoint rewrites
        # generation 0, whose old events must not show twice
        self.writers = {
            (r, c): EventFile(folder / "tb" / f"run{cfg.first_run + r}_c{c}", start)
            for r in range(cfg.runs)
            for c in cfg.controllers
        }

    def generation(self, m: Any, seconds: float, evals_per_s: float) -> None:
        cfg = self.cfg
        m = jax.tree.map(np.asarray, m)
        g = int(m.generation)
        # each file gets one atomic append per generation: a kill never leaves a cut line
        fb, fm = io.StringIO(), io.StringIO()
        for r in range(cfg.runs):
            for ci, c in enumerate(cfg.controllers):
                run = cfg.first_run + r
                stats = {
                    "best_fitness": float(m.best[r, ci]),
                    "mean_fitness": float(m.mean[r, ci]),
                    "median_fitness": float(m.median[r, ci]),
                    "best_forward_m": float(np.mean(m.best_forward[r, ci])),
                    "best_lateral_m": float(np.mean(m.best_lateral[r, ci])),
                    "fall_rate": float(m.fall_rate[r, ci]),
                    "nan_rate": float(m.nan_rate[r, ci]),
                    "mean_program_length": float(m.mean_length[r, ci]),
                    "evaluations_per_s": evals_per_s,
                }
                if m.variation is not None:  # gp.VariationStats: what the limits rejected
                    stats.update(
                        {
                            f"variation_{f.name}": float(getattr(m.variation, f.name)[r, ci])
                            for f in dataclasses.fields(m.variation)
                        }
                    )
                w = self.writers[(r, c)]
                for k, v in stats.items():
                    w.add_scalar(k, v, g)
                head = {"generation": g, "run": run, "controller": c}
                rec = {**head, **stats, "seconds": seconds, "device": self.device}
                if g == 0:  # how generation 0 was made feasible (evolve.InitStats)
                    rec.update(
                        {
                            f"init_{f.name}": np.asarray(getattr(self.init, f.name))[r, ci].item()
                            for f in dataclasses.fields(self.init)
                        }
                    )
                fm.write(json.dumps(rec) + "\n")
                best = {
                    **head,
                    "fitness": float(m.best[r, ci]),
                    "index": int(m.best_index[r, ci]),
                    "forward_m": m.best_forward[r, ci].tolist(),
                    "lateral_m": m.best_lateral[r, ci].tolist(),
                    "fell": m.best_fell[r, ci].tolist(),
                    **_individual(m.best_programs, r, ci),
                }
                fb.write(json.dumps(best) + "\n")
        fsio.atomic_append_text(self.folder / "best.jsonl", fb.getvalue())
        fsio.atomic_append_text(self.folder / "metrics.jsonl", fm.getvalue())
        for w in self.writers.values():  # on disk before the checkpoint of this generation
            w.flush()
        fsio.fault(f"log:{g}")  # logs ahead of the checkpoints, as a kill here leaves them

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


def init_line(cfg: TrainConfig, stats: Any, seconds: float) -> str:
    """``generation 0 feasible: c1 0.2 % as drawn -> 96.0 % (1412 programs redrawn, 30 rounds)``."""
    if cfg.init_redraws == 0:
        return "generation 0: no feasibility check (init_redraws=0)"
    parts = []
    for ci, c in enumerate(cfg.controllers):
        before = 100 * float(np.mean(stats.feasible_before[:, ci]))
        after = 100 * float(np.mean(stats.feasible[:, ci]))
        redrawn, rounds = int(np.sum(stats.redrawn[:, ci])), int(np.max(stats.rounds[:, ci]))
        parts.append(
            f"c{c} {before:.1f} % as drawn -> {after:.1f} % "
            f"({redrawn} programs redrawn, {rounds} rounds)"
        )
    return f"generation 0 feasible: {'; '.join(parts)} [{seconds:.1f} s]"


def progress_line(cfg: TrainConfig, m: Any, g: int, elapsed: float, eta: float, eps: float) -> str:
    """``gen 3/100 | c1 best 0.41 0.38 | c2 best 0.44 0.40 | 1m02s, ETA 20m | 81 eval/s``."""
    best = np.asarray(m.best)
    parts = [f"gen {g + 1}/{cfg.generations}"]
    for ci, c in enumerate(cfg.controllers):
        parts.append(f"c{c} best " + " ".join(f"{v:.3f}" for v in best[:, ci]))
    parts.append(f"{_fmt_time(elapsed)}, ETA {_fmt_time(eta)}")
    parts.append(f"{eps:.0f} eval/s")
    return " | ".join(parts)


def write_summary(cfg: TrainConfig, folder: Path, state: Any, extra: dict[str, Any]) -> None:
    """summary.json: per (run, controller), the best individual over all evaluated generations."""
    ch = jax.tree.map(np.asarray, state.champion)
    best = []
    for r in range(cfg.runs):
        for ci, c in enumerate(cfg.controllers):
            best.append(
                {
                    "run": cfg.first_run + r,
                    "controller": c,
                    "fitness": float(ch.fitness[r, ci]),
                    "generation": int(ch.generation[r, ci]),
                    "forward_m": ch.forward[r, ci].tolist(),
                    "lateral_m": ch.lateral[r, ci].tolist(),
                    "fell": ch.fell[r, ci].tolist(),
                    **_individual(ch.programs, r, ci),
                }
            )
    doc = {"exp": cfg.exp, "generations": int(state.generation), "best": best, **extra}
    fsio.atomic_write_text(folder / "summary.json", json.dumps(doc, indent=1))


# --------------------------------------------------------------------------------------------
# The command
# --------------------------------------------------------------------------------------------


def is_run_folder(folder: Path) -> bool:
    """Whether ``folder`` is a run folder this project made (it holds :data:`RUN_MARKER`)."""
    return (folder / RUN_MARKER).is_file()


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
    out = Path(cfg.out) if cfg.out else default_out(cfg)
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
        if not is_run_folder(out):
            raise ConfigError(
                f"out: {out} is not a run folder of this project (no {RUN_MARKER}); "
                "overwrite=true replaces only run folders: choose another out="
            )
        here = Path.cwd().resolve()
        if out.resolve() == here or out.resolve() in here.parents:
            raise ConfigError(f"out: {out} holds the current folder; not replaced")
    return dataclasses.replace(cfg, out=str(out))


def checkpointed_generations(source: Path) -> int:
    """The newest committed checkpoint step of a run folder or run archive (0: none).

    By folder name only (nothing restored): what a resume may at most start from."""
    from mjxgp import archive

    if archive.is_archive(source) or source.is_file():
        _, members = archive.inspect(source)
        parts = [PurePosixPath(m.name).parts for m in members if m.isdir()]
        names = [p[2] for p in parts if len(p) == 3 and p[1] == CHECKPOINT_DIR]
    else:
        d = source / CHECKPOINT_DIR
        names = [p.name for p in d.iterdir() if p.is_dir()] if d.is_dir() else []
    return max((int(n) for n in names if n.isdigit()), default=0)


def check_resume(cfg: TrainConfig) -> None:
    """Refuse a resume whose settings contradict its checkpoints (ConfigError naming the key).

    Call before :func:`unpack_resume`, so a refused archive is not unpacked."""
    if cfg.resume is None:
        return
    from mjxgp import archive

    try:
        done = checkpointed_generations(Path(cfg.resume))
    except archive.ArchiveError as e:
        raise ConfigError(f"resume: {e}") from None
    if cfg.generations < done:
        raise ConfigError(
            f"generations: {cfg.generations} is fewer than the {done} already done "
            f"(checkpoint {done} of {cfg.resume}); give generations >= {done}"
        )


def claim_folder(cfg: TrainConfig) -> None:
    """Make ``cfg.out`` this run's folder: create it (or, with ``overwrite=true``, replace the
    run folder there) and mark it; a resumed folder loses the litter of killed writes.
    Raises ConfigError if it is another non-empty folder (see :func:`prepare_folder`)."""
    folder = Path(cfg.out)
    if cfg.resume is None and folder.is_dir() and any(folder.iterdir()):
        if not (cfg.overwrite and is_run_folder(folder)):  # checked again: it may have changed
            raise ConfigError(f"out: {folder} is not empty and not a run folder to replace")
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fsio.remove_temporaries(folder)
    if not is_run_folder(folder):  # new, or made before the marker existed (it has config.json)
        fsio.atomic_write_text(folder / RUN_MARKER, "mjxgp run folder (see mjxgp/train.py)\n")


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
    of its generations so far, newest last; the next is estimated as the slowest of the last 3
    (generation times drift as programs grow). Never stops before a first generation, so every
    command makes progress however small the budget.
    """
    if budget_s is None or not recent_s:
        return False
    return spent_s + max(recent_s[-3:]) > budget_s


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
    import orbax.checkpoint as ocp

    from mjxgp import evolve

    folder = Path(cfg.out)
    claim_folder(cfg)
    # on resume generations / checkpoint_every may have changed: keep the file current (and
    # leave it alone when unchanged: no write, no window for a kill)
    text = json.dumps(C.to_dict(C.run_settings(cfg)), indent=1) + "\n"
    path = folder / "config.json"
    if not path.is_file() or path.read_text() != text:
        fsio.atomic_write_text(path, text)

    evaluate_fn = make_evaluate(cfg)
    t0 = time.perf_counter()
    state, init_stats = evolve.jit_init(
        cfg, evolve.initial_key(cfg), seed_programs(cfg), default_feasibility(cfg)
    )
    init_stats = jax.tree.map(np.asarray, init_stats)
    init_note = init_line(cfg, init_stats, time.perf_counter() - t0)
    start, elapsed0 = 0, 0.0
    if cfg.resume is not None:
        got = restore_latest(
            folder,
            evolve.to_tree(state),
            functools.partial(check_programs, cfg=cfg),
            quarantine=True,
        )
        if got is None:
            print(f"{folder}: no usable checkpoint; starting from generation 0")
        else:
            tree, meta = got
            # via numpy: uncommitted arrays like a fresh state's, so the compiled step is reused
            tree = jax.tree.map(lambda x: jax.numpy.asarray(np.asarray(x)), tree)
            state = evolve.from_tree(tree, state)
            start, elapsed0 = int(meta["generation"]), float(meta.get("elapsed_s", 0.0))
            print(f"{folder}: resuming at generation {start}")

    n_eval = cfg.runs * len(cfg.controllers) * cfg.population
    logs = _Logs(cfg, folder, start, init_stats)
    if start == 0:
        print(init_note, flush=True)
    mngr = _manager(folder)
    t_begin = time.perf_counter()
    times: list[float] = []
    laps: list[float] = []  # whole generations (step, logs, checkpoint): what budget_s meters
    compile_note = ""
    saved = start  # the newest generation with a checkpoint (start: restored, or nothing to lose)

    def save(done: int, elapsed: float) -> None:
        nonlocal saved
        tree = jax.tree.map(np.asarray, evolve.to_tree(state))
        meta = {
            "generation": done,
            "digest": state_digest(tree),
            "elapsed_s": elapsed,
            "time": dt.datetime.now(dt.UTC).isoformat(),
            "jax": jax.__version__,
        }
        mngr.save(
            done,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(tree), meta=ocp.args.JsonSave(meta)
            ),
        )
        fsio.fault(f"save:{done}")  # a kill while orbax writes checkpoint `done` in the background
        saved = done

    try:
        if start < cfg.generations:
            t0 = time.perf_counter()
            evolve.compile_step(state, evaluate_fn, cfg)
            compile_note = f"compile {time.perf_counter() - t0:.1f} s"
        for g in range(start, cfg.generations):
            spent = time.perf_counter() - started
            if budget_stop(cfg.budget_s, spent, laps):
                print(
                    f"budget_s={cfg.budget_s:g}: {spent:.1f} s spent, generation {g} would take "
                    f"~{max(laps[-3:]):.1f} s more; stopping after {g} of {cfg.generations}",
                    flush=True,
                )
                break
            t0 = time.perf_counter()
            state, metrics = evolve.jit_step(state, evaluate_fn, cfg)
            jax.block_until_ready(state)
            dt_s = time.perf_counter() - t0
            times.append(dt_s)
            eps = n_eval / dt_s
            logs.generation(metrics, dt_s, eps)
            elapsed = elapsed0 + time.perf_counter() - t_begin
            eta = float(np.mean(times[-5:])) * (cfg.generations - g - 1)
            line = progress_line(cfg, metrics, g, elapsed, eta, eps)
            if len(times) == 1:
                line += f" ({compile_note} before this generation)"
            print(line, flush=True)
            done = g + 1
            if done % cfg.checkpoint_every == 0 or done == cfg.generations:
                save(done, elapsed)
            laps.append(time.perf_counter() - t0)
        done = int(state.generation)
        elapsed = elapsed0 + time.perf_counter() - t_begin
        if done > saved:  # stopped at the budget between checkpoint_every generations
            save(done, elapsed)
        mngr.wait_until_finished()
        write_summary(
            cfg,
            folder,
            state,
            {
                "finished": done >= cfg.generations,
                "elapsed_s": elapsed,
                "compile": compile_note,
            },
        )
    finally:
        mngr.wait_until_finished()  # never leave a half-written checkpoint behind
        mngr.close()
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
        link_latest(Path(cfg.out))
    try:
        signal.signal(signal.SIGTERM, _sigterm)
    except ValueError:  # not the main thread
        pass
    try:
        state = run(cfg, make_evaluate=make_evaluate or default_evaluator, started=started)
    except KeyboardInterrupt:
        print(f"\ninterrupted; continue with: {_resume_hint(cfg)}")
        return EXIT_INTERRUPTED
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
