"""Typed training configuration and experiment files.

One source of truth: the GP and simulation settings live in their own config types
(:class:`mjxgp.gp.GPConfig`, :class:`mjxgp.sim.Scenario`, :class:`mjxgp.sim.SimConfig`), whose
defaults are the paper's values; :class:`TrainConfig` nests them and adds only what the training
command itself needs. Experiment files (``experiments/<exp>.toml``) set only what differs from
those defaults, and command-line overrides (``gp.length=64``) go on top.

Parsing is the generic one of :mod:`mjxgp.cli`: it walks :func:`dataclasses.fields` of the
nested dataclasses and converts every value by its field's type, so a new field in any nested
config is a new setting for free.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import jax

from mjxgp import archive, cli
from mjxgp.cli import ConfigError, apply, flatten, is_none, parse_overrides, unknown_key, unquote
from mjxgp.evolve import EvolveConfig
from mjxgp.gp import GPConfig
from mjxgp.sim import SCENARIOS, Scenario, SimConfig

EXPERIMENTS_DIR = Path(__file__).resolve().parent.parent / "experiments"
RUNS_DIR = Path("runs")  # new run folders: runs/<exp>/<timestamp>, the newest linked as latest
LATEST = "latest"  # runs/<exp>/latest: the newest run folder of exp; resume=latest continues it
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

    exp: str = field(
        default="flat",
        metadata={
            "help": "experiments/<exp>.toml (or a .toml path); not with resume= (the run's own)",
            "required": True,
        },
    )
    gp: GPConfig = field(
        default_factory=GPConfig, metadata={"help": "genetic programming (mjxgp.gp.GPConfig)"}
    )
    scenario: Scenario = field(
        default_factory=Scenario,
        metadata={"help": "what an evaluation asks: stages, durations, eq. 8's penalties"},
    )
    sim: SimConfig = field(
        default_factory=SimConfig, metadata={"help": "simulation and controller (MuJoCo MJX)"}
    )
    runs: int = field(default=1, metadata={"help": "independent evolutions per controller"})
    first_run: int = field(
        default=0, metadata={"help": "index of the first run (a run's key stream depends on it)"}
    )
    controllers: tuple[Literal[CONTROLLERS], ...] = field(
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
    init_invalid_redraws: int = field(
        default=4,
        metadata={
            "help": "evaluations of generation 0 after its first that replace its random "
            "individuals scoring v_nan: batches of candidates, then the population again, "
            "which is always the last (the paper checked them in its simulator; the check "
            "without physics cannot know controller 2's sensors); 0: off, else at least 2"
        },
    )
    offspring_redraws: int = field(
        default=0,
        metadata={
            "help": "rounds of varying again each generation's offspring that fail the "
            "feasibility check of generation 0; 0: none (the paper checks only generation 0)"
        },
    )
    seed: int = field(default=0, metadata={"help": "PRNG seed (uint32)"})
    out: str | None = field(
        default=None, metadata={"help": "output folder; none: runs/<exp>/<timestamp>"}
    )
    checkpoint_every: int = field(default=1, metadata={"help": "generations between checkpoints"})
    overwrite: bool = field(default=False, metadata={"help": "replace an existing out folder"})
    resume: str | None = field(
        default=None,
        metadata={
            "help": "run folder or .tar.gz archive (mjxgp.archive) to continue; latest: with "
            "exp=, runs/<exp>/latest"
        },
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
    distributed: DistributedConfig = field(
        default_factory=DistributedConfig,
        metadata={"help": "multi-host runs through jax.distributed (off: one host)"},
    )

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
        offspring_redraws=cfg.offspring_redraws,
    )


def settings(obj: Any = TrainConfig, prefix: str = "") -> dict[str, cli.Setting]:
    """:func:`mjxgp.cli.settings`, of training's settings by default."""
    return cli.settings(obj, prefix)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config as nested JSON-able dicts (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def from_dict(tree: Mapping[str, Any]) -> TrainConfig:
    """Inverse of :func:`to_dict`: rebuild and validate a :class:`TrainConfig`."""
    return validate(apply(TrainConfig(), flatten(tree)))


# What a config.json written before issue 16 meant by its sim settings: the arms servo-held,
# sensors computed in every physics step, and (as null) the model's line search of then, 5.
PRE_ISSUE16_SIM = {"fixed_arms": False, "sensors_each_substep": True, "ls_iterations": 5}


def before_issue16(tree: dict[str, Any]) -> dict[str, Any]:
    """A stored config tree with the physics it was run with: one from before issue 16 (no
    ``sim.fixed_arms``) gets :data:`PRE_ISSUE16_SIM` where it relied on a default, so it
    resumes and replays the robot it evolved on, not today's defaults."""
    sim = tree.get("sim")
    if not isinstance(sim, dict) or "fixed_arms" in sim:
        return tree
    old = {k: v for k, v in PRE_ISSUE16_SIM.items() if sim.get(k) is None}
    return {**tree, "sim": {**sim, **old}}


def before_shared_copies(tree: dict[str, Any]) -> dict[str, Any]:
    """A stored config tree from before ``gp.copies_share_evaluation`` existed: every copy was
    simulated and scored on its own, so such a run resumes that way."""
    g = tree.get("gp")
    if not isinstance(g, dict) or "copies_share_evaluation" in g:
        return tree
    return {**tree, "gp": {**g, "copies_share_evaluation": False}}


def before_invalid_redraws(tree: dict[str, Any]) -> dict[str, Any]:
    """A stored config tree from before ``init_invalid_redraws`` existed: generation 0 kept the
    individuals that scored v_nan, so such a run, started again from generation 0, does too."""
    return tree if "init_invalid_redraws" in tree else {**tree, "init_invalid_redraws": 0}


def _sim_setting_then(tree: dict[str, Any], name: str, then: Any) -> dict[str, Any]:
    """``tree`` with ``sim.<name>`` set to ``then`` where a stored config lacks it."""
    sim = tree.get("sim")
    if not isinstance(sim, dict) or name in sim:
        return tree
    return {**tree, "sim": {**sim, name: then}}


def before_nan_while_live(tree: dict[str, Any]) -> dict[str, Any]:
    """A stored config tree from before ``sim.nan_after_end`` existed: v_nan counted to the
    stage's end, after a fall too, so such a run resumes and replays scoring it that way."""
    return _sim_setting_then(tree, "nan_after_end", True)


def before_leg_contact_rule(tree: dict[str, Any]) -> dict[str, Any]:
    """A stored config tree from before ``sim.leg_contact_falls`` existed: the legs could
    touch without ending the stage, so such a run resumes and replays scoring it that way."""
    return _sim_setting_then(tree, "leg_contact_falls", False)


def before_capsule_feet(tree: dict[str, Any]) -> dict[str, Any]:
    """A stored config tree from before ``sim.capsule_feet`` existed: the feet's leg-leg
    contacts were on the foot boxes, so such a run resumes and replays on them."""
    return _sim_setting_then(tree, "capsule_feet", False)


def stored_meaning(tree: dict[str, Any]) -> dict[str, Any]:
    """A stored config tree with the defaults of when it was written, where today's differ."""
    for then in (
        before_issue16,
        before_shared_copies,
        before_invalid_redraws,
        before_nan_while_live,
        before_leg_contact_rule,
        before_capsule_feet,
    ):
        tree = then(tree)
    return tree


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
        return from_dict(stored_meaning(tree))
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
    """Flat dotted settings of an experiment file. Its ``scenario`` is a table of settings or
    the name of one of :data:`mjxgp.sim.SCENARIOS` (the paper's experiments)."""
    path = experiment_path(exp)
    try:
        tree = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"exp: {path}: {e}") from e
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"exp: {path}: unreadable ({e})") from None
    if "resume" in tree:
        raise ConfigError(f"exp: {path}: resume is a command's setting, not an experiment's")
    preset = tree.pop("scenario", None)
    if isinstance(preset, str):  # a scenario of mjxgp.sim.SCENARIOS: the one definition
        if preset not in SCENARIOS:
            raise ConfigError(
                f"exp: {path}: scenario: unknown {preset!r}; choices: {', '.join(SCENARIOS)}"
            )
        preset = {
            f.name: list(v) if isinstance(v := getattr(SCENARIOS[preset], f.name), tuple) else v
            for f in dataclasses.fields(Scenario)
        }
    if preset is not None:
        tree["scenario"] = preset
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
        cfg.init_invalid_redraws == 0 or cfg.init_invalid_redraws >= 2,
        "init_invalid_redraws",
        "must be 0 (off) or >= 2 (a batch of candidates, then the population again), "
        f"got {cfg.init_invalid_redraws}",
    )
    need(
        cfg.offspring_redraws >= 0,
        "offspring_redraws",
        f"must be >= 0, got {cfg.offspring_redraws}",
    )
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


def load_config(argv: Sequence[str]) -> TrainConfig:
    """Resolve a command line into a validated :class:`TrainConfig`; pure (reads files only).

    ``exp=<name>`` loads ``experiments/<name>.toml`` over the defaults, then the other
    overrides apply. ``resume=<folder>`` loads the folder's ``config.json`` instead; then only
    :data:`RESUMABLE_OVERRIDES` and :data:`COMMAND_SETTINGS` may change.
    ``resume=<archive.tar.gz>`` reads ``config.json`` from the archive (checking every member,
    unpacking nothing) and sets ``out`` to the new folder it is to unpack into: ``out=`` if
    given, else the archive's path without the suffix; ``resume`` stays the archive's path.
    """
    overrides = parse_overrides(argv, TrainConfig)
    known = settings()
    for key in overrides:
        if key not in known:
            raise unknown_key(key, list(known))
    if not is_none(overrides.get("resume", "")):
        source = Path(unquote(overrides.pop("resume")))
        if str(source) == LATEST:
            source = latest_run(unquote(overrides.pop("exp", "")))
        out = unquote(overrides.pop("out", "")) or None
        out = None if out is not None and is_none(out) else out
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
    exp = unquote(overrides.pop("exp", "")) or None
    if exp is None:
        raise ConfigError(f"exp: required, e.g. exp=flat; choices: {', '.join(experiments())}")
    try:
        cfg = apply(TrainConfig(), load_experiment(exp))
    except ConfigError as e:  # a bad setting in the file: name the file
        text = str(e)
        raise ConfigError(text if text.startswith("exp:") else f"exp: {exp}: {text}") from None
    cfg = apply(dataclasses.replace(cfg, exp=exp_name(exp)), overrides)
    return validate(cfg)


def exp_name(exp: str) -> str:
    """An experiment's name: the file's stem for a .toml path."""
    return Path(exp).stem if exp.endswith(".toml") else exp


def latest_run(exp: str) -> Path:
    """The run folder ``runs/<exp>/latest`` points to (``resume=latest``)."""
    if not exp:
        raise ConfigError(
            f"resume: {LATEST} needs the experiment: exp=<name> resume={LATEST} "
            f"(continues {RUNS_DIR}/<name>/{LATEST})"
        )
    link = RUNS_DIR / exp_name(exp) / LATEST
    if not link.is_dir():
        raise ConfigError(f"resume: no run folder {link} (no run of exp={exp} started here)")
    return link.parent / os.readlink(link) if link.is_symlink() else link
