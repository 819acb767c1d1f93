"""The run folder: its layout and every read and write of it.

``python -m mjxgp.train`` writes a run folder; report, bench, analysis and the notebook read it,
all through this module (an I/O edge beside :mod:`mjxgp.fsio` and :mod:`mjxgp.archive`).

Layout::

    .mjxgp-run           marker of a run folder (``overwrite=true`` replaces only those)
    config.json          resolved TrainConfig (``resume=`` reads it back), and ``physics``:
                         the physics the run was evolved with (see below)
    checkpoints/<g>/     orbax: state = EvolutionState at generation g (population g, not yet
                         evaluated, the key that varies it, the evaluation of population g - 1
                         and the champion of generations < g), meta = JSON with a digest
    corrupt/<g>-<time>/  checkpoints a resume found unusable, set aside
    best.jsonl           per generation and (run, controller): the best individual, infix + tokens
    metrics.jsonl        per generation and (run, controller): the logged statistics
    tb/run<r>_c<c>/      tensorboardX event files
    summary.json         the best individual of each (run, controller) over the evaluated
                         generations, and whether the run finished (``finished``)

A kept run folder may hold ``best.jsonl.gz`` and ``metrics.jsonl.gz`` instead
(:func:`compress_logs`: a twentieth of the bytes, for the results this repository commits);
every reader takes either, and a resume unpacks them first.

The physics record (:func:`physics_record`) holds the resolved solver options (timestep,
iterations, line-search iterations, solver: what ``sim.* = none`` leaves to the model file)
and the model XML's sha256, so a changed XML cannot silently change a run: a resume refuses
other physics (:func:`physics_mismatch`), a report warns (its replays would not repeat the
stored fitnesses). A folder made before the record existed loads with a warning.

A checkpoint is written after the logs of its generations (event files fsynced), so on resume
the logs are cut back to the checkpoint and the rerun generations are logged again, once; the
event files get a purge step, so TensorBoard hides what is rewritten. Every file but the event
files is written through :mod:`mjxgp.fsio` (temporary file, fsync, rename): a kill at any
instant leaves the old or the new version of each file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as dt
import gzip
import hashlib
import io
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path, PurePosixPath
from typing import Any

import jax
import numpy as np

from mjxgp import archive, evolve, fsio, gp
from mjxgp import config as C
from mjxgp.config import ConfigError, TrainConfig
from mjxgp.sim import SimConfig

CONFIG = "config.json"
BEST = "best.jsonl"
METRICS = "metrics.jsonl"
SUMMARY = "summary.json"
CHECKPOINT_DIR = "checkpoints"
CORRUPT_DIR = "corrupt"
TB_DIR = "tb"
RUN_MARKER = ".mjxgp-run"  # written into every run folder this project creates
MAX_TO_KEEP = 3  # more than one, so a corrupt last checkpoint can fall back to the previous

Tree = dict[str, Any]
"""A checkpoint's state: :func:`mjxgp.evolve.to_tree` of an EvolutionState, numpy leaves."""


# --------------------------------------------------------------------------------------------
# Layout
# --------------------------------------------------------------------------------------------


def default_out(exp: str) -> Path:
    """``runs/<exp>/<UTC timestamp>``; a numeric suffix if two commands start the same second."""
    stamp = dt.datetime.now(dt.UTC).strftime("%Y%m%d-%H%M%S")
    base = C.RUNS_DIR / exp / stamp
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


def is_run_folder(folder: Path) -> bool:
    """Whether ``folder`` is a run folder this project made (it holds :data:`RUN_MARKER`)."""
    return (folder / RUN_MARKER).is_file()


def claim_folder(cfg: TrainConfig) -> None:
    """Make ``cfg.out`` this run's folder: create it (or, with ``overwrite=true``, replace the
    run folder there) and mark it; a resumed folder loses the litter of killed writes.
    Raises ConfigError if it is another non-empty folder."""
    folder = Path(cfg.out)
    if cfg.resume is None and folder.is_dir() and any(folder.iterdir()):
        if not (cfg.overwrite and is_run_folder(folder)):  # checked again: it may have changed
            raise ConfigError(f"out: {folder} is not empty and not a run folder to replace")
        shutil.rmtree(folder)
    folder.mkdir(parents=True, exist_ok=True)
    fsio.remove_temporaries(folder)
    if not is_run_folder(folder):  # new, or made before the marker existed (it has config.json)
        fsio.atomic_write_text(folder / RUN_MARKER, "mjxgp run folder (see mjxgp/runfolder.py)\n")


def checkpoint_steps(folder: str | Path) -> list[int]:
    """Generations that have a (committed) checkpoint folder, ascending; by name only."""
    d = Path(folder) / CHECKPOINT_DIR
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def checkpointed_generations(source: Path) -> int:
    """The newest committed checkpoint step of a run folder or run archive (0: none).

    By folder name only (nothing restored): what a resume may at most start from. Raises
    ArchiveError for a bad archive."""
    if archive.is_archive(source) or source.is_file():
        _, members = archive.inspect(source)
        parts = [PurePosixPath(m.name).parts for m in members if m.isdir()]
        names = [p[2] for p in parts if len(p) == 3 and p[1] == CHECKPOINT_DIR]
        return max((int(n) for n in names if n.isdigit()), default=0)
    return max(checkpoint_steps(source), default=0)


# --------------------------------------------------------------------------------------------
# config.json and the physics record
# --------------------------------------------------------------------------------------------


def physics_record(sim: SimConfig) -> dict[str, Any]:
    """The physics ``sim`` resolves to: the model's solver options with the ``sim.*``
    overrides applied, and the sha256 of the model XML (``models/darwin_op.xml``)."""
    import mujoco

    from mjxgp.sim.model import MODEL_PATH, model_digest
    from mjxgp.sim.physics import build_model

    m = build_model(sim)
    return {
        "timestep": float(m.opt.timestep),
        "iterations": int(m.opt.iterations),
        "ls_iterations": int(m.opt.ls_iterations),
        "solver": mujoco.mjtSolver(m.opt.solver).name,
        "cone": mujoco.mjtCone(m.opt.cone).name,
        "disableflags": int(m.opt.disableflags),
        "dof": int(m.nv),  # 26 servo-held, fewer with sim.fixed_arms
        "sensors_each_substep": bool(sim.sensors_each_substep),
        "model": MODEL_PATH.name,
        "model_sha256": model_digest(),
    }


def physics_mismatch(recorded: dict[str, Any], current: dict[str, Any]) -> list[str]:
    """``"key: recorded -> current"`` for every entry of the physics record that differs
    (``model``, the file's name, is informative only: the hash identifies the file)."""
    keys = [k for k in current if k != "model"]
    return [
        f"{k}: {recorded.get(k)} -> {current[k]}" for k in keys if recorded.get(k) != current[k]
    ]


def config_text(cfg: TrainConfig, physics: dict[str, Any] | None) -> str:
    """config.json's text: the run's settings (:func:`mjxgp.config.run_settings`) and, unless
    None, its physics record."""
    tree = C.to_dict(C.run_settings(cfg))
    if physics is not None:
        tree[C.PHYSICS_RECORD] = physics
    return json.dumps(tree, indent=1) + "\n"


def write_config(folder: Path, cfg: TrainConfig, physics: dict[str, Any] | None) -> None:
    """Write config.json, leaving it alone when unchanged (no write, no window for a kill)."""
    text = config_text(cfg, physics)
    path = folder / CONFIG
    if not path.is_file() or path.read_text() != text:
        fsio.atomic_write_text(path, text)


def _config_source_text(source: Path) -> str:
    """config.json's text in a run folder, or in a run archive (nothing unpacked)."""
    if archive.is_archive(source) or source.is_file():
        return archive.read_text(source, CONFIG)
    return (source / CONFIG).read_text()


def load_config(folder: str | Path) -> TrainConfig:
    """The TrainConfig stored in ``folder/config.json``.

    Raises ConfigError (a ValueError) naming the folder or file: missing, not a folder, no
    config.json, or one that is empty, not JSON or holds a bad setting."""
    folder = Path(folder)
    if not folder.exists():
        raise ConfigError(f"{folder}: no such run folder")
    if not folder.is_dir():
        raise ConfigError(f"{folder}: a file, not a run folder")
    path = folder / CONFIG
    if not path.is_file():
        raise ConfigError(f"{path}: not found (is {folder} a run folder?)")
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path}: unreadable ({e})") from None
    return C.parse_stored(text, str(path))


def recorded_physics(source: str | Path) -> dict[str, Any] | None:
    """The physics record of a run folder or archive's config.json; None if it has none (made
    before the record existed). Call after :func:`load_config` (or config's resume check)
    accepted the file."""
    tree = json.loads(_config_source_text(Path(source)))
    rec = tree.get(C.PHYSICS_RECORD)
    return rec if isinstance(rec, dict) else None


def physics_note(source: str | Path, cfg: TrainConfig) -> tuple[str | None, bool]:
    """(what to tell about ``source``'s physics versus today's, whether it differs): (None,
    False) when the record matches; a warning and False when the run recorded none."""
    made_before = "a run made before config.json recorded it"
    return physics_verdict(str(source), recorded_physics(source), cfg.sim, made_before)


def physics_verdict(
    where: str, recorded: dict[str, Any] | None, sim: SimConfig, made_before: str
) -> tuple[str | None, bool]:
    """(note, differs) of a physics record ``recorded`` (None: none) against what ``sim``
    resolves to today, the note naming ``where``; ``made_before`` says why none was recorded."""
    if recorded is None:
        return (
            f"{where}: the physics was not recorded ({made_before}); assuming today's model "
            "file and solver options",
            False,
        )
    diff = physics_mismatch(recorded, physics_record(sim))
    if not diff:
        return None, False
    return f"{where}: the physics differs from the run's ({'; '.join(diff)})", True


def device_kind() -> str:
    """This process's device kind, as metrics.jsonl's ``device`` records it (e.g. "cpu",
    "NVIDIA H200"): replays repeat stored fitnesses bit for bit only on the same kind."""
    return jax.local_devices()[0].device_kind


def warn(msg: str) -> None:
    """A warning line on stderr (commands print these; nothing is raised)."""
    print(f"warning: {msg}", file=sys.stderr, flush=True)


# --------------------------------------------------------------------------------------------
# Checkpoints
# --------------------------------------------------------------------------------------------


def state_digest(tree: Any) -> str:
    """sha256 over every leaf's shape, dtype and bytes, in tree order."""
    h = hashlib.sha256()
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        a = np.ascontiguousarray(np.asarray(leaf))
        h.update(f"{jax.tree_util.keystr(path)}:{a.dtype}:{a.shape};".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def state_like(cfg: TrainConfig) -> evolve.EvolutionState:
    """The EvolutionState of ``cfg`` as ShapeDtypeStructs: what a checkpoint of it holds.

    Traced only (``jax.eval_shape``): no physics, no feasibility redraws, nothing compiled."""
    ec = C.evolve_config(cfg)
    seeds = evolve.seed_programs(cfg.n_seeds, cfg.gp)
    return jax.eval_shape(
        lambda k: evolve.init_state(ec, k, seeds)[0], evolve.initial_key(cfg.seed)
    )


def check_programs(tree: Tree, gp_cfg: gp.GPConfig) -> None:
    """Raise ValueError unless the checkpoint's programs are well-formed GP programs."""
    for part in ("programs", "champion"):
        p = tree[part]["programs"] if part == "champion" else tree[part]
        ops, consts = (np.asarray(p[k]) for k in ("ops", "consts"))
        length = ops.shape[-1]
        gp.validate(gp.Programs(ops.reshape(-1, length), consts.reshape(-1, length)), gp_cfg)


def _abstract(tree: Any) -> Any:
    """ShapeDtypeStructs of ``tree`` on this process's first device: what a restore targets."""
    sharding = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding), tree)


def _manager(folder: Path, writable: bool) -> Any:
    """Orbax manager of ``folder/checkpoints``. Only the writer may delete unfinished saves
    (a kill -9 leaves them): a reader must not touch a save in flight of a live run."""
    import orbax.checkpoint as ocp

    extra: dict[str, Any] = {}
    if jax.process_count() > 1:
        # each process owns its run folder (see train.process_share): no cross-host barriers;
        # orbax then leaves creating the folder to us
        k = jax.process_index()
        extra["multiprocessing_options"] = ocp.options.MultiprocessingOptions(
            primary_host=k, active_processes={k}, barrier_sync_key_prefix=f"process{k}"
        )
        if writable:
            (folder / CHECKPOINT_DIR).mkdir(parents=True, exist_ok=True)
    if not writable:  # what orbax would otherwise set itself, with a warning each
        extra.update(save_interval_steps=0)
    options = ocp.CheckpointManagerOptions(
        max_to_keep=MAX_TO_KEEP if writable else None,
        create=writable and "multiprocessing_options" not in extra,
        cleanup_tmp_directories=writable,
        read_only=not writable,
        **extra,
    )
    # a reader's manager logs that its folder is read only: that is the point, not news
    with _log_level("absl", logging.ERROR if not writable else None):
        return ocp.CheckpointManager((folder / CHECKPOINT_DIR).absolute(), options=options)


@contextlib.contextmanager
def _log_level(name: str, level: int | None) -> Iterator[None]:
    logger = logging.getLogger(name)
    old = logger.level
    if level is not None:
        logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(old)


def _quiet_closed_loop() -> None:
    """Drop the echoes of a failed orbax restore, from now on: "Event loop is closed" and
    asyncio's never-retrieved read errors (:func:`_drop_lost_read`).

    Orbax reads the leaves concurrently on an event loop that it closes when one read fails;
    tensorstore's other reads then finish into the closed loop and report it, one traceback
    each, through ``sys.unraisablehook`` -- some only after the restore has returned, even at
    exit, so the filter stays for the process. They are the echo of the failure already
    reported, so only they are dropped; anything else reaches the previous hook."""
    old = sys.unraisablehook
    if getattr(old, "_drops_closed_loop", False):
        return

    def hook(u: Any) -> None:
        if not (
            isinstance(u.exc_value, RuntimeError) and str(u.exc_value) == "Event loop is closed"
        ):
            old(u)

    hook._drops_closed_loop = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook
    logging.getLogger("asyncio").addFilter(_drop_lost_read)


def _drop_lost_read(record: logging.LogRecord) -> bool:
    """False for asyncio's "exception was never retrieved" record of one of tensorstore's
    concurrent leaf reads (the same failure, echoed per leaf once the loop has gone; under
    load some reads fail only after the restore gave up); True for anything else."""
    exc = record.exc_info[1] if record.exc_info else None
    return not (
        "exception was never retrieved" in str(record.msg)
        and exc is not None
        and "tensorstore_spec" in str(exc)
    )


def _restore_step(mngr: Any, step: int, like: Tree, check: Callable[[Tree], None]) -> tuple:
    """(numpy tree, meta) of checkpoint ``step``; raises if it is unreadable or does not match
    its digest, its generation or ``check``."""
    import orbax.checkpoint as ocp

    args = ocp.args.Composite(
        state=ocp.args.StandardRestore(_abstract(like)), meta=ocp.args.JsonRestore()
    )
    got = mngr.restore(step, args=args)
    tree, meta = jax.tree.map(np.asarray, got["state"]), dict(got["meta"])
    if meta.get("digest") != state_digest(tree) or int(meta.get("generation", -1)) != step:
        raise ValueError("digest or generation does not match the metadata")
    check(tree)
    return tree, meta


def one_line(e: BaseException) -> str:
    """An error as one line of at most ~200 characters, its type first."""
    # tensorstore's errors run to several hundred characters over many lines
    why = " ".join(str(e).split())
    why = why if len(why) <= 160 else why[:157] + "..."
    return f"{type(e).__name__}: {why}"


def restore(
    folder: str | Path,
    cfg: TrainConfig,
    generation: int | None = None,
    *,
    quarantine: bool = False,
) -> tuple[Tree, dict[str, Any]] | None:
    """(checkpoint tree as numpy, its meta) of run folder ``folder`` made with ``cfg``.

    ``generation=None``: the newest checkpoint that restores, matches its digest and holds
    well-formed programs; bad ones (unreadable, wrong shapes, digest mismatch) are reported in
    one line each and skipped; None if none is usable. A given ``generation``: that one, or
    ValueError naming why. Read-only unless ``quarantine`` (the resuming writer): then bad ones
    move to ``corrupt/`` so their steps can be rewritten, and unfinished saves are cleaned up.
    Where none is usable nothing is moved: the caller must not start the run over its logs.
    """
    folder = Path(folder)
    steps = checkpoint_steps(folder)
    if generation is not None and generation not in steps:
        raise ValueError(f"{folder}: no checkpoint for generation {generation}; have {steps}")
    if not steps:
        return None
    like = evolve.to_tree(state_like(cfg))
    check = lambda tree: check_programs(tree, cfg.gp)  # noqa: E731
    found, bad = None, []
    mngr = _manager(folder, writable=quarantine)
    _quiet_closed_loop()
    try:
        todo = sorted(mngr.all_steps(), reverse=True) if generation is None else [generation]
        for s in todo:
            try:
                found = _restore_step(mngr, s, like, check)
                break
            except Exception as e:  # any failure means this step is unusable
                if generation is not None:
                    raise ValueError(f"{folder}: checkpoint {s} unusable ({one_line(e)})") from None
                then = "set aside in corrupt/" if quarantine else "skipped"
                why = one_line(e)
                print(f"checkpoint {s}: unusable ({why}); {then}, trying the previous one")
                bad.append(s)
    finally:
        mngr.close()
    for s in bad if quarantine and found is not None else ():
        dest = folder / CORRUPT_DIR / f"{s}-{int(time.time())}"
        dest.parent.mkdir(exist_ok=True)
        shutil.move(str(folder / CHECKPOINT_DIR / str(s)), dest)
    return found


class CheckpointWriter:
    """The writer's checkpoints of one command: :meth:`save` returns while orbax writes in the
    background; :meth:`close` waits for the pending save (never a half-written checkpoint)."""

    def __init__(self, folder: Path) -> None:
        self._mngr = _manager(folder, writable=True)

    def save(self, generation: int, state: evolve.EvolutionState, elapsed_s: float) -> None:
        """Checkpoint ``state`` (``generation`` generations done) with its digest."""
        import orbax.checkpoint as ocp

        tree = jax.tree.map(np.asarray, evolve.to_tree(state))
        meta = {
            "generation": generation,
            "digest": state_digest(tree),
            "elapsed_s": elapsed_s,
            "time": dt.datetime.now(dt.UTC).isoformat(),
            "jax": jax.__version__,
        }
        self._mngr.save(
            generation,
            args=ocp.args.Composite(
                state=ocp.args.StandardSave(tree), meta=ocp.args.JsonSave(meta)
            ),
        )
        fsio.fault(f"save:{generation}")  # a kill while orbax writes in the background

    def wait(self) -> None:
        """Block until the pending save is committed."""
        self._mngr.wait_until_finished()

    def close(self) -> None:
        self._mngr.wait_until_finished()
        self._mngr.close()


# --------------------------------------------------------------------------------------------
# JSON lines, event files, summary
# --------------------------------------------------------------------------------------------


def plain_jsonl(path: str | Path) -> Path:
    """``best.jsonl`` for ``best.jsonl`` or its gzip copy's name ``best.jsonl.gz``."""
    path = Path(path)
    return path.with_suffix("") if path.name.endswith(".jsonl.gz") else path


def jsonl_file(path: str | Path) -> Path | None:
    """The JSON-lines file ``path`` names (``best.jsonl`` or ``best.jsonl.gz``, either
    spelling): the plain file where it exists, else its gzip copy; None when neither does."""
    plain = plain_jsonl(path)
    packed = plain.with_name(plain.name + ".gz")
    return next((p for p in (plain, packed) if p.is_file()), None)


def compress_logs(folder: str | Path) -> list[Path]:
    """Replace best.jsonl and metrics.jsonl of a finished run folder by gzip copies (a
    twentieth of the bytes); returns the copies written. Each copy is written atomically and
    read back equal before its plain file goes, so a kill loses nothing."""
    written = []
    for name in (BEST, METRICS):
        plain = Path(folder) / name
        if not plain.is_file():
            continue
        data = plain.read_bytes()
        packed = plain.with_name(name + ".gz")
        fsio.atomic_write_bytes(packed, gzip.compress(data, compresslevel=9, mtime=0))
        if gzip.decompress(packed.read_bytes()) != data:
            raise OSError(f"{packed}: the gzip copy does not read back as {plain}; kept both")
        plain.unlink()
        written.append(packed)
    return written


def _unpack_log(plain: Path) -> None:
    """Before an append: a log kept only as its gzip copy becomes a plain file again."""
    packed = plain.with_name(plain.name + ".gz")
    if not plain.exists() and packed.is_file():
        fsio.atomic_write_bytes(plain, gzip.decompress(packed.read_bytes()))
        packed.unlink()


def _jsonl(path: Path) -> Iterator[tuple[str, dict[str, Any]]]:
    """(line, record) of every line of a JSON-lines file (or its gzip copy, see
    :func:`jsonl_file`) that holds a JSON object: a line cut by a kill (before writes were
    atomic) or foreign is skipped; nothing if missing."""
    found = jsonl_file(path)
    if found is None:
        return
    raw = found.read_bytes()
    text = (gzip.decompress(raw) if found.suffix == ".gz" else raw).decode()
    for line in text.splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(rec, dict):
            yield line, rec


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    """Records of a JSON-lines file (best.jsonl, metrics.jsonl); [] if missing."""
    return [rec for _, rec in _jsonl(Path(path))]


def truncate_jsonl(path: Path, generation: int) -> None:
    """Keep only the records of generations before ``generation``, their lines as they were
    (atomically: a kill here leaves the whole old file)."""
    _unpack_log(path)
    if not path.exists():
        return
    keep = [
        line
        for line, r in _jsonl(path)
        if isinstance(r.get("generation"), int) and r["generation"] < generation
    ]
    fsio.atomic_write_text(path, "".join(k + "\n" for k in keep))


def individual(programs: gp.Programs, r: int, c: int) -> dict[str, Any]:
    """The JSON of individual (run r, controller c) of Programs[R, C, 4, L]: infix and tokens."""
    ops = np.asarray(programs.ops[r, c])
    consts = np.asarray(programs.consts[r, c])
    infix = [gp.to_infix(gp.Programs(ops[k], consts[k])) for k in range(ops.shape[0])]
    return {"infix": infix, "ops": ops.tolist(), "consts": consts.tolist()}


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


class Logs:
    """Event files and JSON lines of one command, from generation ``start`` on.

    Opening cuts best.jsonl and metrics.jsonl back to ``start`` (a resume logs the rerun
    generations again, once). ``init`` is generation 0's :class:`mjxgp.evolve.InitStats`
    (numpy), recorded with generation 0 (None when the command does not log generation 0)."""

    def __init__(self, cfg: TrainConfig, folder: Path, start: int, init: Any) -> None:
        self.cfg, self.folder, self.init = cfg, folder, init
        self.device = device_kind()
        for name in (BEST, METRICS):
            truncate_jsonl(folder / name, start)
        # purge from `start` always, 0 included: a resume of a run with no checkpoint yet rewrites
        # generation 0, whose old events must not show twice
        self.writers = {
            (r, c): EventFile(folder / TB_DIR / f"run{cfg.first_run + r}_c{c}", start)
            for r in range(cfg.runs)
            for c in cfg.controllers
        }

    def generation(self, m: evolve.Metrics, seconds: float, evals_per_s: float) -> None:
        """Log one evaluated generation: every file gets one atomic append (a kill never leaves
        a cut line), and the event files are on disk before the generation's checkpoint."""
        cfg = self.cfg
        m = jax.tree.map(np.asarray, m)
        g = int(m.generation)
        fb, fm = io.StringIO(), io.StringIO()
        for r in range(cfg.runs):
            for ci, c in enumerate(cfg.controllers):
                stats = {
                    "best_fitness": float(m.best[r, ci]),
                    "mean_fitness": float(m.mean[r, ci]),
                    "median_fitness": float(m.median[r, ci]),
                    "best_forward_m": float(np.mean(m.best_forward[r, ci])),
                    "best_lateral_m": float(np.mean(m.best_lateral[r, ci])),
                    "fall_rate": float(m.fall_rate[r, ci]),
                    "nan_rate": float(m.nan_rate[r, ci]),
                    "mean_program_length": float(m.mean_length[r, ci]),
                    "copy_rate": float(m.copy_rate[r, ci]),
                    "evaluations_per_s": evals_per_s,
                }
                # gp.VariationStats: what the limits rejected; evolve.OffspringStats: the
                # offspring redraws
                for name, part in (("variation", m.variation), ("offspring", m.offspring)):
                    if part is not None:
                        stats.update(
                            {
                                f"{name}_{f.name}": float(getattr(part, f.name)[r, ci])
                                for f in dataclasses.fields(part)
                            }
                        )
                w = self.writers[(r, c)]
                for k, v in stats.items():
                    w.add_scalar(k, v, g)
                head = {"generation": g, "run": cfg.first_run + r, "controller": c}
                rec = {**head, **stats, "seconds": seconds, "device": self.device}
                if g == 0 and self.init is not None:  # how generation 0 was made feasible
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
                    **individual(m.best_programs, r, ci),
                }
                fb.write(json.dumps(best) + "\n")
        fsio.atomic_append_text(self.folder / BEST, fb.getvalue())
        fsio.atomic_append_text(self.folder / METRICS, fm.getvalue())
        for w in self.writers.values():  # on disk before the checkpoint of this generation
            w.flush()
        fsio.fault(f"log:{g}")  # logs ahead of the checkpoints, as a kill here leaves them

    def close(self) -> None:
        for w in self.writers.values():
            w.close()


def write_summary(
    cfg: TrainConfig, folder: Path, state: evolve.EvolutionState, extra: dict[str, Any]
) -> None:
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
                    **individual(ch.programs, r, ci),
                }
            )
    doc = {"exp": cfg.exp, "generations": int(state.generation), "best": best, **extra}
    fsio.atomic_write_text(folder / SUMMARY, json.dumps(doc, indent=1))


def read_summary(folder: str | Path) -> dict[str, Any] | None:
    """summary.json of a run folder, None if it has none."""
    path = Path(folder) / SUMMARY
    return json.loads(path.read_text()) if path.exists() else None
