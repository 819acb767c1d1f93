"""Typed training configuration, experiment files and ``key=value`` command-line overrides.

One source of truth: the GP and simulation settings live in their own config types
(:class:`mjxgp.gp.GPConfig`, :class:`mjxgp.sim.Scenario`, :class:`mjxgp.sim.SimConfig`), whose
defaults are the paper's values; :class:`TrainConfig` nests them and adds only what the training
command itself needs. Experiment files (``experiments/<exp>.toml``) set only what differs from
those defaults, and command-line overrides (``gp.population=1000``) go on top.

Parsing is generic: it walks :func:`dataclasses.fields` of the nested dataclasses and converts
every value by its field's type, so a new field in any nested config is a new setting for free.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import jax

from mjxgp import archive
from mjxgp.evolve import EvolveConfig
from mjxgp.gp import GPConfig
from mjxgp.sim import Scenario, SimConfig

EXPERIMENTS_DIR = Path(__file__).resolve().parent.parent / "experiments"
CONTROLLERS = (1, 2)  # 1: open loop, 2: with the sensor terminals (paper, section 3.1)

# Tokens of the longest hand-tuned seed program (mjxgp.sim.gait.seed_texts); a test pins it.
SEED_TOKENS = 48

# Settings that may change when a run folder is resumed: they alter neither the populations nor
# the key streams, so the resumed run still equals an uninterrupted one.
RESUMABLE_OVERRIDES = ("generations", "checkpoint_every")

# Settings of one command, not of the run: a resumed command sets its own (the next job may
# have another wall-time limit or cache folder) instead of inheriting them from config.json.
COMMAND_SETTINGS = ("budget_s", "jax_cache_dir")

# The entry of a stored config.json that is a record, not a setting: the physics the run was
# evolved with (written and checked by mjxgp.runfolder).
PHYSICS_RECORD = "physics"


class ConfigError(ValueError):
    """A setting is unknown, of the wrong type or impossible; the message names the key."""


@dataclass(frozen=True)
class DistributedConfig:
    """Multi-host runs through :func:`jax.distributed.initialize` (off: one host).

    The runs are independent evolutions, so the hosts share them out and need no communication
    in the hot loop: process k of n evolves runs ``first_run + k * runs / n ...`` into
    ``<out>/process<k>``, a complete run folder of its own. Unset fields are left to JAX (a
    cluster's own environment: SLURM, Open MPI, Kubernetes; or JAX_COORDINATOR_ADDRESS).
    """

    enabled: bool = field(default=False, metadata={"help": "start jax.distributed"})
    coordinator: str | None = field(
        default=None, metadata={"help": "host:port of process 0; none: detected by JAX"}
    )
    num_processes: int | None = field(
        default=None, metadata={"help": "processes (hosts); none: detected by JAX"}
    )
    process_id: int | None = field(
        default=None, metadata={"help": "this process's index; none: detected by JAX"}
    )


@dataclass(frozen=True)
class TrainConfig:
    """Everything one ``python -m mjxgp.train`` command needs. Hashable, so it can be static."""

    exp: str = field(default="flat", metadata={"help": "experiment file experiments/<exp>.toml"})
    gp: GPConfig = field(default_factory=GPConfig)
    scenario: Scenario = field(default_factory=Scenario)
    sim: SimConfig = field(default_factory=SimConfig)
    runs: int = field(default=1, metadata={"help": "independent evolutions per controller"})
    first_run: int = field(
        default=0, metadata={"help": "index of the first run (a run's key stream depends on it)"}
    )
    controllers: tuple[int, ...] = field(
        default=CONTROLLERS, metadata={"help": "1: open loop, 2: with sensor feedback"}
    )
    population: int = field(
        default=500, metadata={"help": "individuals per (run, controller) population"}
    )
    generations: int = field(default=100, metadata={"help": "generations to evaluate"})
    n_seeds: int = field(default=10, metadata={"help": "hand-tuned seed individuals"})
    init_redraws: int = field(
        default=30,
        metadata={"help": "rounds of redrawing infeasible generation-0 programs; 0: no check"},
    )
    init_pool: int = field(
        default=8, metadata={"help": "candidates drawn per redraw round, times the population"}
    )
    seed: int = field(default=0, metadata={"help": "PRNG seed (uint32)"})
    out: str | None = field(
        default=None, metadata={"help": "output folder; none: runs/<exp>/<timestamp>"}
    )
    checkpoint_every: int = field(default=1, metadata={"help": "generations between checkpoints"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing out folder"})
    resume: str | None = field(
        default=None, metadata={"help": "run folder or .tar.gz archive (mjxgp.archive) to continue"}
    )
    budget_s: float | None = field(
        default=None,
        metadata={
            "help": "wall-clock seconds for this command: stop before a generation that would "
            "end past it, checkpoint and exit 75 (resume me); none: no limit"
        },
    )
    jax_cache_dir: str | None = field(
        default=None,
        metadata={"help": "persistent JAX compilation cache folder, shared by later commands"},
    )
    distributed: DistributedConfig = field(default_factory=DistributedConfig)

    @property
    def n_stages(self) -> int:
        """Evaluation stages N of eq. 8 (one per terrain)."""
        return len(self.scenario.terrains)


# Leaf-less pytree: a config passes through jit and vmap as static structure.
jax.tree_util.register_static(TrainConfig)


def evolve_config(cfg: TrainConfig) -> EvolveConfig:
    """The part of ``cfg`` that one generation computes with (the evolution's own config)."""
    return EvolveConfig(
        gp=cfg.gp,
        population=cfg.population,
        runs=cfg.runs,
        first_run=cfg.first_run,
        controllers=cfg.controllers,
        n_stages=cfg.n_stages,
        init_redraws=cfg.init_redraws,
        init_pool=cfg.init_pool,
        robust=cfg.sim.robust,
    )


# --------------------------------------------------------------------------------------------
# Generic walk over nested dataclasses
# --------------------------------------------------------------------------------------------


def _hints(cls: type) -> dict[str, Any]:
    """Resolved field types of a dataclass (string annotations evaluated in its module)."""
    try:
        return typing.get_type_hints(cls)
    except Exception:  # an annotation we cannot evaluate: fall back to the default's type
        return {}


def _field_type(cls: type, f: dataclasses.Field) -> Any:
    tp = _hints(cls).get(f.name, f.type)
    if isinstance(tp, str):
        default = _default(f)
        tp = type(default) if default is not None else str
    return tp


def _default(f: dataclasses.Field) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def settings(cls: type = TrainConfig, prefix: str = "") -> dict[str, tuple[Any, Any, str]]:
    """All leaf settings as ``{dotted key: (type, default, help)}``, walking nested dataclasses."""
    out: dict[str, tuple[Any, Any, str]] = {}
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = _field_type(cls, f)
        key = prefix + f.name
        if dataclasses.is_dataclass(tp):
            out.update(settings(tp, key + "."))
        else:
            out[key] = (tp, _default(f), f.metadata.get("help", ""))
    return out


def type_name(tp: Any) -> str:
    """Readable name of a field type: ``int``, ``tuple[str, ...]``, ``float | None``."""
    if tp is type(None):
        return "None"
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " | ".join(type_name(a) for a in typing.get_args(tp))
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    if origin in (tuple, list):
        args = typing.get_args(tp)
        inner = ", ".join("..." if a is Ellipsis else type_name(a) for a in args)
        return f"{origin.__name__}[{inner}]"
    return getattr(tp, "__name__", str(tp))


_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}
_NONE = {"none", "null", ""}


def _split_list(text: str) -> list[str]:
    text = text.strip()
    if text[:1] in "[(" and text[-1:] in "])":
        text = text[1:-1]
    return [t.strip() for t in text.split(",") if t.strip()]


def _unquote(text: str) -> str:
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def coerce(value: Any, tp: Any, key: str) -> Any:
    """Convert ``value`` (a command-line string, or a TOML/JSON value) to the field type ``tp``.

    Raises:
        ConfigError: naming ``key``, its type and the offending value.
    """

    def fail(extra: str = "") -> ConfigError:
        return ConfigError(
            f"{key}: expected {type_name(tp)}, got {value!r}" + (f" ({extra})" if extra else "")
        )

    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(tp)
        if type(None) in args and (
            value is None or (isinstance(value, str) and value.strip().lower() in _NONE)
        ):
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return coerce(value, a, key)
            except ConfigError:
                pass
        raise fail()
    if origin is typing.Literal:
        choices = typing.get_args(tp)
        v = _unquote(value) if isinstance(value, str) else value
        for c in choices:
            if v == c or (isinstance(v, str) and not isinstance(c, str) and v == str(c)):
                return c
        raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(repr, choices))}")
    if origin in (tuple, list):
        args = typing.get_args(tp)
        items = _split_list(value) if isinstance(value, str) else value
        if not isinstance(items, Sequence) or isinstance(items, str | bytes):
            raise fail("a list such as [1,2]")
        if len(args) == 2 and args[1] is Ellipsis:
            elem_types = [args[0]] * len(items)
        elif args:
            if len(items) != len(args):
                raise fail(f"{len(args)} items")
            elem_types = list(args)
        else:
            elem_types = [Any] * len(items)
        pairs = enumerate(zip(items, elem_types, strict=True))
        conv = [coerce(v, t, f"{key}[{i}]") for i, (v, t) in pairs]
        return tuple(conv) if origin is tuple else conv
    if tp is Any:
        return _unquote(value) if isinstance(value, str) else value
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
            return value.strip().lower() in _TRUE
        raise fail("true or false")
    if tp is int:
        if isinstance(value, bool):
            raise fail()
        if isinstance(value, int):
            return value
        if isinstance(value, str) and re.fullmatch(r"[+-]?\d+", value.strip()):
            return int(value)
        raise fail("an integer")
    if tp is float:
        if isinstance(value, bool):
            raise fail()
        if isinstance(value, int | float):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise fail("a number") from None
        raise fail("a number")
    if tp is str:
        if isinstance(value, str):
            return _unquote(value)
        raise fail()
    # Any other type (e.g. an enum or a custom class): try its constructor.
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    try:
        return tp(_unquote(value) if isinstance(value, str) else value)
    except Exception:
        raise fail() from None


def _unknown_key(key: str, known: Sequence[str]) -> ConfigError:
    close = difflib.get_close_matches(key, known, n=5, cutoff=0.5)
    leaf = key.rsplit(".", 1)[-1]
    close += [k for k in known if k.rsplit(".", 1)[-1] == leaf and k not in close]
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return ConfigError(f"unknown setting {key!r}{hint} (python -m mjxgp.train --help lists all)")


def apply(cfg: Any, updates: Mapping[str, Any], prefix: str = "") -> Any:
    """Return ``cfg`` with flat dotted-key ``updates`` (strings or typed values) applied.

    Nested dataclasses are rebuilt with :func:`dataclasses.replace`, so their own
    ``__post_init__`` checks run; their errors come back as :class:`ConfigError`.
    """
    known = list(settings(type(cfg), prefix).keys())
    nested: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    fields = {f.name: f for f in dataclasses.fields(cfg) if f.init}
    for key, value in updates.items():
        rel = key[len(prefix) :]
        head, _, rest = rel.partition(".")
        if head not in fields:
            raise _unknown_key(key, known)
        tp = _field_type(type(cfg), fields[head])
        if dataclasses.is_dataclass(tp):
            if not rest:
                raise ConfigError(f"{key} is a section; set its fields, e.g. {known[0]}")
            nested.setdefault(head, {})[key] = value
        elif rest:
            raise _unknown_key(key, known)
        else:
            direct[head] = coerce(value, tp, key)
    for head, sub in nested.items():
        direct[head] = apply(getattr(cfg, head), sub, prefix + head + ".")
    try:
        return dataclasses.replace(cfg, **direct)
    except (ValueError, TypeError) as e:
        where, msg = prefix.rstrip(".") or "config", str(e)
        if msg.split(" ", 1)[0] in fields:  # "p_mutation must be ..." names its field
            msg = prefix + msg
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from e


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables (TOML/JSON) to flat dotted keys: ``{"gp": {"population": 8}}`` ->
    ``{"gp.population": 8}``."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as nested JSON-able dicts (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def from_dict(tree: Mapping[str, Any]) -> TrainConfig:
    """Inverse of :func:`to_dict`: rebuild and validate a :class:`TrainConfig`."""
    return validate(apply(TrainConfig(), flatten(tree)))


def parse_stored(text: str, where: str) -> TrainConfig:
    """The TrainConfig of a stored ``config.json`` text; ConfigError naming ``where`` (the
    file) if it is empty, not JSON, not a table or holds a bad setting."""
    try:
        tree = json.loads(text)
    except json.JSONDecodeError as e:
        why = "empty (cut by a kill?)" if not text.strip() else f"not JSON ({e})"
        raise ConfigError(f"{where}: {why}") from None
    if not isinstance(tree, dict):
        raise ConfigError(f"{where}: not a table of settings (got {type(tree).__name__})")
    tree = {k: v for k, v in tree.items() if k != PHYSICS_RECORD}
    try:
        return from_dict(tree)
    except ConfigError as e:
        raise ConfigError(f"{where}: {e}") from None


def run_settings(cfg: TrainConfig) -> TrainConfig:
    """``cfg`` without what belongs to one command (``resume`` and :data:`COMMAND_SETTINGS`):
    the run's own config, as ``config.json`` stores it."""
    base = TrainConfig()
    return dataclasses.replace(cfg, resume=None, **{k: getattr(base, k) for k in COMMAND_SETTINGS})


# --------------------------------------------------------------------------------------------
# Experiments, validation, command line
# --------------------------------------------------------------------------------------------


def experiments() -> list[str]:
    """Names of the experiment files in ``experiments/``."""
    return sorted(p.stem for p in EXPERIMENTS_DIR.glob("*.toml"))


def experiment_path(exp: str) -> Path:
    """Path of experiment ``exp`` (a name in ``experiments/`` or a path to a .toml file)."""
    p = Path(exp)
    if p.suffix == ".toml" and p.is_file():
        return p
    p = EXPERIMENTS_DIR / f"{exp}.toml"
    if not p.is_file():
        names = experiments()
        close = difflib.get_close_matches(exp, names, n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ConfigError(f"exp: unknown experiment {exp!r}{hint}; choices: {', '.join(names)}")
    return p


def load_experiment(exp: str) -> dict[str, Any]:
    """Flat dotted settings of an experiment file."""
    path = experiment_path(exp)
    try:
        tree = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"exp: {path}: {e}") from e
    flat = flatten(tree)
    flat.pop("exp", None)  # the name is the file's
    return flat


def validate(cfg: TrainConfig) -> TrainConfig:
    """Check values that are well typed but impossible. Returns ``cfg``; raises ConfigError."""

    def need(ok: bool, key: str, msg: str) -> None:
        if not ok:
            raise ConfigError(f"{key}: {msg}")

    need(cfg.exp != "", "exp", f"required; choices: {', '.join(experiments())}")
    need(cfg.runs >= 1, "runs", f"must be >= 1, got {cfg.runs}")
    need(cfg.first_run >= 0, "first_run", f"must be >= 0, got {cfg.first_run}")
    need(cfg.generations >= 1, "generations", f"must be >= 1, got {cfg.generations}")
    need(len(cfg.controllers) >= 1, "controllers", "choose at least one of [1, 2]")
    bad = [c for c in cfg.controllers if c not in CONTROLLERS]
    need(not bad, "controllers", f"{bad} not valid; choices: 1 (open loop), 2 (feedback)")
    need(len(set(cfg.controllers)) == len(cfg.controllers), "controllers", "repeated controller")
    need(0 <= cfg.seed < 2**32, "seed", f"must be in [0, 2**32), got {cfg.seed}")
    need(cfg.checkpoint_every >= 1, "checkpoint_every", "must be >= 1")
    b = cfg.budget_s
    need(
        b is None or (math.isfinite(b) and b > 0),
        "budget_s",
        f"must be a positive number of seconds (or none), got {b}",
    )
    cache = cfg.jax_cache_dir
    need(
        cache is None or not Path(cache).exists() or Path(cache).is_dir(),
        "jax_cache_dir",
        f"{cache} exists and is not a folder",
    )
    gp = cfg.gp
    need(
        cfg.population >= gp.tournament_size,
        "population",
        f"{cfg.population} is below gp.tournament_size={gp.tournament_size}",
    )
    need(
        0 <= cfg.n_seeds <= cfg.population,
        "n_seeds",
        f"must be in [0, population={cfg.population}], got {cfg.n_seeds}",
    )
    need(cfg.init_redraws >= 0, "init_redraws", f"must be >= 0, got {cfg.init_redraws}")
    need(cfg.init_pool >= 1, "init_pool", f"must be >= 1, got {cfg.init_pool}")
    need(
        gp.elitism <= cfg.population,
        "gp.elitism",
        f"must be in [0, population={cfg.population}], got {gp.elitism}",
    )
    if cfg.n_seeds:  # the seeds are parsed into programs of gp.length tokens
        need(
            gp.length >= SEED_TOKENS,
            "gp.length",
            f"{gp.length} tokens cannot hold the seed gaits (they need {SEED_TOKENS}); "
            "raise gp.length or set n_seeds=0",
        )
    dist = cfg.distributed
    if dist.enabled:
        need(cfg.resume is None, "distributed.enabled", "resume each process folder on its own")
        need(cfg.out is not None, "out", "required with distributed.enabled (one folder for all)")
        n = dist.num_processes
        need(n is None or n >= 1, "distributed.num_processes", f"must be >= 1, got {n}")
        need(
            n is None or cfg.runs % n == 0,
            "runs",
            f"{cfg.runs} runs do not split evenly over distributed.num_processes={n}",
        )
    # GPConfig, Scenario and SimConfig check their own fields when built (see apply)
    return cfg


def parse_overrides(argv: Sequence[str]) -> dict[str, str]:
    """``["a.b=1", "c=[1,2]"]`` -> ``{"a.b": "1", "c": "[1,2]"}`` (later ones win)."""
    out: dict[str, str] = {}
    for arg in argv:
        key, sep, value = arg.partition("=")
        key = key.strip().removeprefix("--")
        if not sep or not key:
            raise ConfigError(f"expected key=value, got {arg!r} (--help lists the settings)")
        out[key] = value
    return out


def load_config(argv: Sequence[str]) -> TrainConfig:
    """Resolve a command line into a validated :class:`TrainConfig`; pure (reads files only).

    ``exp=<name>`` loads ``experiments/<name>.toml`` over the defaults, then the other
    overrides apply. ``resume=<folder>`` loads the folder's ``config.json`` instead; then only
    :data:`RESUMABLE_OVERRIDES` and :data:`COMMAND_SETTINGS` may change.
    ``resume=<archive.tar.gz>`` reads ``config.json`` from the archive (checking every member,
    unpacking nothing) and sets ``out`` to the new folder it is to unpack into: ``out=`` if
    given, else the archive's path without the suffix; ``resume`` stays the archive's path.
    """
    overrides = parse_overrides(argv)
    known = settings()
    for key in overrides:
        if key not in known:
            raise _unknown_key(key, list(known))
    if overrides.get("resume", "").strip().lower() not in _NONE:
        source = Path(_unquote(overrides.pop("resume")))
        out = _unquote(overrides.pop("out", "")) or None
        if archive.is_archive(source) or source.is_file():
            try:
                text = archive.read_text(source, "config.json")
            except archive.ArchiveError as e:
                raise ConfigError(f"resume: {e}") from None
            folder = Path(out) if out else archive.default_folder(source)
            if folder.exists():
                raise ConfigError(
                    f"out: {folder} exists; resume={folder} continues it, or unpack {source} "
                    "into a new folder with out="
                )
        else:
            folder = source
            if out is not None and Path(out) != folder:
                raise ConfigError("out: only with resume=<archive>; a run folder resumes in place")
            path = folder / "config.json"
            if not path.is_file():
                raise ConfigError(f"resume: {path} not found (is {folder} a run folder?)")
            text = path.read_text()
        where = f"{source}: config.json" if folder != source else str(folder / "config.json")
        try:
            cfg = run_settings(parse_stored(text, where))
        except ConfigError as e:
            raise ConfigError(f"resume: {e}") from None
        allowed = RESUMABLE_OVERRIDES + COMMAND_SETTINGS
        extra = {k: v for k, v in overrides.items() if k not in allowed}
        if extra:
            raise ConfigError(f"{', '.join(extra)}: cannot change on resume; only {allowed}")
        cfg = apply(cfg, overrides)
        return validate(dataclasses.replace(cfg, resume=str(source), out=str(folder)))
    exp = _unquote(overrides.pop("exp", "")) or None
    if exp is None:
        raise ConfigError(f"exp: required, e.g. exp=flat; choices: {', '.join(experiments())}")
    cfg = apply(TrainConfig(), load_experiment(exp))
    name = Path(exp).stem if exp.endswith(".toml") else exp
    cfg = apply(dataclasses.replace(cfg, exp=name), overrides)
    return validate(cfg)


def format_help() -> str:
    """``--help`` text: usage, experiments and every setting with its type and default."""
    rows = []
    for key, (tp, default, doc) in settings().items():
        d = json.dumps(list(default) if isinstance(default, tuple) else default)
        rows.append((key, type_name(tp), d, doc))
    w = max(len(r[0]) for r in rows)
    wt = max(len(r[1]) for r in rows)
    lines = [
        "usage: python -m mjxgp.train exp=<name> [key=value ...]",
        "       python -m mjxgp.train resume=<run folder> [generations=N] [budget_s=S]",
        "       python -m mjxgp.train resume=<archive.tar.gz> [out=<new folder>] [...]",
        "exit status: 0 finished, 2 bad settings or archive, 75 stopped at budget_s (resume",
        "       to continue), 130 interrupted (resume to continue)",
        "",
        f"experiments ({EXPERIMENTS_DIR}): {', '.join(experiments())}",
        "values: int, float, bool (true/false), str, lists [1,2], none for optional",
        "",
        "settings (type, default; experiment files override defaults):",
    ]
    for key, t, d, doc in rows:
        lines.append(f"  {key:<{w}}  {t:<{wt}}  = {d}" + (f"   # {doc}" if doc else ""))
    return "\n".join(lines)
