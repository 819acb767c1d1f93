"""The one command-line layer of every ``mjxgp`` command: ``key=value`` over frozen dataclasses.

A command's settings are the leaf fields of one (nested) frozen dataclass: ``gp.length=64``
sets ``cfg.gp.length``. Every value is converted by its field's type (:func:`coerce`), so a new
field is a new setting, with its type, default and choices (a ``Literal`` type) in ``--help``
for free. A field's description is its ``metadata["help"]``, written once, beside the field;
``metadata["required"]`` marks a setting the command needs although the dataclass has a
default (``exp`` of training). ``--key value``, ``--key=value`` and, for a bool, ``--key``
alone are accepted too.

:func:`command` turns a function of the parsed settings into a ``main(argv) -> int``: ``--help``
prints the settings and exits 0; a :class:`ConfigError` (a bad setting, a missing input) prints
one line, ``error: <key>: ...``, on stderr and exits 2 (:data:`EXIT_USAGE`).

This module and a command's settings import neither JAX nor MuJoCo, so ``--help`` answers at
once where a command's module keeps its heavy imports inside its body (export, view, archive,
report do).
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import functools
import math
import re
import sys
import textwrap
import types
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

EXIT_USAGE = 2  # bad settings or inputs, nothing started (argparse's status, as train's docs)


class ConfigError(ValueError):
    """A setting is unknown, of the wrong type or impossible, or an input (a run folder, a
    file) is missing or unusable; the message names the key or the file."""


class Setting(NamedTuple):
    type: Any
    default: Any
    help: str


# --------------------------------------------------------------------------------------------
# Walking nested dataclasses
# --------------------------------------------------------------------------------------------


@functools.cache  # resolving annotations was 99 % of a load_config's time (0.28 s a call)
def _hints(cls: type) -> Mapping[str, Any]:
    """Resolved field types of a dataclass (string annotations evaluated in its module)."""
    try:
        return types.MappingProxyType(typing.get_type_hints(cls))
    except Exception:  # an annotation we cannot evaluate: fall back to the default's type
        return types.MappingProxyType({})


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


def _walk_level(obj: Any, prefix: str = "") -> Iterator[tuple[str, dataclasses.Field, Any, Any]]:
    """(dotted key, field, type, default) of each field of one dataclass. ``obj`` is a dataclass
    or an instance: an instance's values are the defaults, so ``reference: SimConfig =
    SimConfig(timestep=0.001)`` gives ``reference.timestep`` 0.001, not SimConfig's none."""
    cls = obj if isinstance(obj, type) else type(obj)
    for f in dataclasses.fields(cls):
        if f.init:
            default = _default(f) if isinstance(obj, type) else getattr(obj, f.name)
            yield prefix + f.name, f, _field_type(cls, f), default


def _walk(obj: Any, prefix: str = "") -> Iterator[tuple[str, dataclasses.Field, Any, Any]]:
    """:func:`_walk_level` through the nested dataclasses, each section before its fields."""
    for key, f, tp, default in _walk_level(obj, prefix):
        yield key, f, tp, default
        if dataclasses.is_dataclass(tp):
            yield from _walk(default if default is not None else tp, key + ".")


def settings(obj: Any, prefix: str = "") -> dict[str, Setting]:
    """All leaf settings of a dataclass (or instance) as ``{dotted key: (type, default, help)}``."""
    return {
        key: Setting(tp, default, f.metadata.get("help", ""))
        for key, f, tp, default in _walk(obj, prefix)
        if not dataclasses.is_dataclass(tp)
    }


# --------------------------------------------------------------------------------------------
# Values
# --------------------------------------------------------------------------------------------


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
        inner = ", ".join("..." if a is Ellipsis else _item_name(a) for a in args)
        return f"{origin.__name__}[{inner}]"
    return getattr(tp, "__name__", str(tp))


def _item_name(tp: Any) -> str:  # a Literal as its values' type: help lists the choices apart
    if typing.get_origin(tp) is typing.Literal:
        return type(typing.get_args(tp)[0]).__name__
    return type_name(tp)


def choices(tp: Any) -> tuple[Any, ...]:
    """The allowed values of an enumerated setting (a ``Literal``, or a list of them); ()."""
    for a in (tp, *typing.get_args(tp)):
        if typing.get_origin(a) is typing.Literal:
            return typing.get_args(a)
    return ()


def show(value: Any) -> str:
    """A value as it is written on the command line: ``none``, ``true``, ``[1, 2]``, ``flat``."""
    if value is None:
        return "none"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, tuple | list):
        return "[" + ", ".join(show(v) for v in value) + "]"
    if isinstance(value, str):
        return value if value else '""'
    return repr(value)


_TRUE = {"true", "1", "yes", "on"}
_FALSE = {"false", "0", "no", "off"}
_NONE = {"none", "null", ""}


def _split_list(text: str) -> list[str]:
    text = text.strip()
    if text[:1] in "[(" and text[-1:] in "])":
        text = text[1:-1]
    return [t.strip() for t in text.split(",") if t.strip()]


def unquote(text: str) -> str:
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def is_none(text: str) -> bool:
    """Whether a command-line value means "none"."""
    return text.strip().lower() in _NONE


def coerce(value: Any, tp: Any, key: str) -> Any:
    """Convert ``value`` (a command-line string, or a TOML/JSON value) to the field type ``tp``:
    a union, a ``Literal``, a tuple or list of items, one of :data:`_SCALARS`, or any other
    type by its constructor.

    Raises:
        ConfigError: naming ``key``, its type and the offending value.
    """
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return _to_union(value, tp, key)
    if origin is typing.Literal:
        return _to_literal(value, tp, key)
    if origin in (tuple, list):
        return _to_sequence(value, tp, key)
    scalar = _SCALARS.get(tp)
    if scalar is not None:
        return scalar(value, tp, key)
    # Any other type (e.g. an enum or a custom class): try its constructor.
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    try:
        return tp(unquote(value) if isinstance(value, str) else value)
    except Exception:
        raise _mistyped(value, tp, key) from None


def _mistyped(value: Any, tp: Any, key: str, extra: str = "") -> ConfigError:
    """``key: expected <type>, got <value> (<extra>)``."""
    more = f" ({extra})" if extra else ""
    return ConfigError(f"{key}: expected {type_name(tp)}, got {value!r}{more}")


def _to_union(value: Any, tp: Any, key: str) -> Any:
    """The first member type that takes ``value``; none for an optional type's none."""
    args = typing.get_args(tp)
    if type(None) in args and (value is None or (isinstance(value, str) and is_none(value))):
        return None
    kinds = [a for a in args if a is not type(None)]
    for a in kinds:
        try:
            return coerce(value, a, key)
        except ConfigError as e:
            why = e
    if len(kinds) == 1:  # its own message says more ("is not one of ..."); none is allowed
        raise ConfigError(f"{why}; or none" if len(args) > 1 else str(why)) from None
    raise _mistyped(value, tp, key)


def _to_literal(value: Any, tp: Any, key: str) -> Any:
    """The choice ``value`` names (``2`` on the command line is the choice 2)."""
    options = typing.get_args(tp)
    v = unquote(value) if isinstance(value, str) else value
    for c in options:
        if isinstance(v, bool | float) and type(v) is not type(c):  # True == 1 == 1.0
            continue
        if v == c or (isinstance(v, str) and not isinstance(c, str) and v == str(c)):
            return c
    raise ConfigError(f"{key}: {value!r} is not one of {', '.join(map(repr, options))}")


def _to_sequence(value: Any, tp: Any, key: str) -> tuple | list:
    """``[1, 2]`` (or a TOML/JSON list) as ``tp``'s tuple or list, each item by its type."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    items = _split_list(value) if isinstance(value, str) else value
    if not isinstance(items, Sequence) or isinstance(items, str | bytes):
        raise _mistyped(value, tp, key, "a list such as [1,2]")
    if len(args) == 2 and args[1] is Ellipsis:
        elem_types = [args[0]] * len(items)
    elif args:
        if len(items) != len(args):
            raise _mistyped(value, tp, key, f"{len(args)} items")
        elem_types = list(args)
    else:
        elem_types = [Any] * len(items)
    pairs = enumerate(zip(items, elem_types, strict=True))
    conv = [coerce(v, t, f"{key}[{i}]") for i, (v, t) in pairs]
    return tuple(conv) if origin is tuple else conv


def _to_any(value: Any, tp: Any, key: str) -> Any:
    return unquote(value) if isinstance(value, str) else value


def _to_bool(value: Any, tp: Any, key: str) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in _TRUE | _FALSE:
        return value.strip().lower() in _TRUE
    raise _mistyped(value, tp, key, "true or false")


def _to_int(value: Any, tp: Any, key: str) -> int:
    if isinstance(value, bool):  # a bool is an int to Python, not to a setting
        raise _mistyped(value, tp, key)
    if isinstance(value, int):
        return value
    if isinstance(value, str) and re.fullmatch(r"[+-]?\d+", value.strip()):
        return int(value)
    raise _mistyped(value, tp, key, "an integer")


def _to_float(value: Any, tp: Any, key: str) -> float:
    if isinstance(value, bool):
        raise _mistyped(value, tp, key)
    if isinstance(value, int | float):
        return float(value)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            raise _mistyped(value, tp, key, "a number") from None
    raise _mistyped(value, tp, key, "a number")


def _to_str(value: Any, tp: Any, key: str) -> str:
    if isinstance(value, str):
        return unquote(value)
    raise _mistyped(value, tp, key)


# The converters of the plain types: (value, type, key) -> value, or ConfigError naming key.
_SCALARS: dict[Any, Callable[[Any, Any, str], Any]] = {
    Any: _to_any,
    bool: _to_bool,
    int: _to_int,
    float: _to_float,
    str: _to_str,
}


def unknown_key(key: str, known: Sequence[str]) -> ConfigError:
    """``unknown setting 'x'`` with the closest known keys."""
    close = difflib.get_close_matches(key, known, n=5, cutoff=0.5)
    leaf = key.rsplit(".", 1)[-1]
    close += [k for k in known if k.rsplit(".", 1)[-1] == leaf and k not in close]
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    return ConfigError(f"unknown setting {key!r}{hint} (--help lists them)")


def apply(cfg: Any, updates: Mapping[str, Any], prefix: str = "") -> Any:
    """Return ``cfg`` with flat dotted-key ``updates`` (strings or typed values) applied.

    Nested dataclasses are rebuilt with :func:`dataclasses.replace`, so their own
    ``__post_init__`` checks run; their errors come back as :class:`ConfigError`.
    """
    known = list(settings(cfg, prefix))
    nested: dict[str, dict[str, Any]] = {}
    direct: dict[str, Any] = {}
    fields = {f.name: f for f in dataclasses.fields(cfg) if f.init}
    for key, value in updates.items():
        rel = key[len(prefix) :]
        head, _, rest = rel.partition(".")
        if head not in fields:
            raise unknown_key(key, known)
        tp = _field_type(type(cfg), fields[head])
        if dataclasses.is_dataclass(tp):
            if not rest:
                sub = [k for k in known if k.startswith(prefix + head + ".")]
                raise ConfigError(f"{key} is a section; set its fields, e.g. {sub[0]}")
            nested.setdefault(head, {})[key] = value
        elif rest:
            raise unknown_key(key, known)
        else:
            direct[head] = coerce(value, tp, key)
    for head, sub in nested.items():
        direct[head] = apply(getattr(cfg, head), sub, prefix + head + ".")
    try:
        return dataclasses.replace(cfg, **direct)
    except (ValueError, TypeError, ArithmeticError) as e:  # ArithmeticError: 1e308 and the like
        where, msg = prefix.rstrip(".") or "config", str(e)
        if msg.split(" ", 1)[0] in fields:  # "p_mutation must be ..." names its field
            msg = prefix + msg
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from e


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested tables (TOML/JSON) to flat dotted keys: ``{"gp": {"length": 64}}`` ->
    ``{"gp.length": 64}``."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[prefix + k] = v
    return out


# --------------------------------------------------------------------------------------------
# Command lines
# --------------------------------------------------------------------------------------------


def parse_overrides(argv: Sequence[str], options: Any = None) -> dict[str, str]:
    """``["a.b=1", "--c", "[1,2]", "--flag"]`` -> ``{"a.b": "1", "c": "[1,2]", "flag": "true"}``
    (later ones win). ``--key value`` and a bare ``--flag`` need ``options`` (the settings'
    dataclass) to tell a bool from a key that takes the next argument."""
    kinds = settings(options) if options is not None else {}
    out: dict[str, str] = {}
    args = list(argv)
    while args:
        arg = args.pop(0)
        key, sep, value = arg.partition("=")
        flag = key.startswith("--")
        key = key.strip().removeprefix("--")
        if not sep and flag and key in kinds:
            if set(typing.get_args(kinds[key].type) or [kinds[key].type]) - {type(None)} == {bool}:
                value = "true"
            elif args:
                value = args.pop(0)
            else:
                raise ConfigError(f"--{key}: expected a value after it")
        elif not sep or not key:
            raise ConfigError(f"expected key=value, got {arg!r} (--help lists the settings)")
        out[key] = value
    return out


def duration(seconds: float) -> str:
    """A progress line's time: ``1m02s``, ``2h05m09s``, ``?`` when not finite."""
    if not math.isfinite(seconds):
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    return f"{h}h{rem // 60:02d}m{rem % 60:02d}s" if h else f"{rem // 60}m{rem % 60:02d}s"


@dataclass(frozen=True)
class Command:
    """What a command line looks like: the settings' dataclass, and an optional leading
    positional argument (``<run folder>``), for :func:`command` and :func:`format_help`."""

    prog: str  # the module, "mjxgp.report"; its entry point is "mjxgp-report"
    doc: str  # the help's description: the module docstring, or its first paragraphs
    options: Any  # a frozen dataclass (or an instance: its values are the defaults)
    positional: str = ""  # e.g. "run folder"; "" for none
    usage: tuple[str, ...] = ()  # more usage lines, after "<prog> "
    # settings from the key=value arguments; default: apply() over the dataclass's defaults
    load: Callable[[list[str]], Any] | None = None

    @property
    def script(self) -> str:
        return self.prog.replace(".", "-")

    def parse(self, argv: Sequence[str]) -> tuple[str | None, Any]:
        """(positional argument or None, settings); ConfigError naming what is wrong."""
        args = list(argv)
        pos = None
        if self.positional:
            if not args or "=" in args[0] or args[0].startswith("-"):
                raise ConfigError(f"expected <{self.positional}> first (see {self.script} --help)")
            pos = args.pop(0)
        if self.load is not None:
            return pos, self.load(args)
        base = self.options() if isinstance(self.options, type) else self.options
        return pos, apply(base, parse_overrides(args, base))


def format_help(cmd: Command) -> str:
    """``--help`` text: usage, description and every setting (type, default or ``required``,
    choices, description), grouped under the sections' own descriptions."""
    pos = f"<{cmd.positional}> " if cmd.positional else ""
    usage = [f"usage: {cmd.script} {pos}[key=value ...]"]
    usage += [f"       {cmd.script} {u}" for u in cmd.usage]
    usage.append(f"       (or python -m {cmd.prog} ...)")
    lines = [*usage, "", *_description(cmd.doc), ""]
    lines += [
        "values: int, float, bool (true/false), str, lists [1,2], none for optional;",
        "also --key value, --key=value and --flag (a bool set to true)",
        "",
        "settings:",
    ]
    lines += _help_rows(cmd.options)
    return "\n".join(lines)


def _help_rows(obj: Any, prefix: str = "") -> list[str]:
    """Two lines a setting (key, type, default; description and choices), a section's leaves
    before its subsections so that every leaf sits under its own heading."""
    rows = list(_walk_level(obj, prefix))
    lines = []
    for key, f, tp, default in rows:
        if dataclasses.is_dataclass(tp):
            continue
        value = "required" if f.metadata.get("required") else f"= {show(default)}"
        opts = choices(tp)
        doc = f.metadata.get("help", "") + (
            f" (choices: {', '.join(map(show, opts))})" if opts else ""
        )
        lines.append(f"  {key}: {_item_name(tp)} {value}")
        lines += textwrap.wrap(doc, 100, initial_indent=" " * 6, subsequent_indent=" " * 6)
    for key, f, tp, default in rows:
        if dataclasses.is_dataclass(tp):
            doc = f.metadata.get("help", "")
            head = f"{key}.*" + (f": {doc}" if doc else "")
            lines += ["", *textwrap.wrap(head, 100, subsequent_indent="  ")]
            lines += _help_rows(default if default is not None else tp, key + ".")
    return lines


def _description(doc: str) -> list[str]:
    """A module docstring's lines without reST markup (``x``, :mod:`x` -> x)."""
    text = re.sub(r":\w+:`([^`]*)`", r"\1", doc.strip("\n")).replace("``", "")
    return text.splitlines()


@contextlib.contextmanager
def usage_errors(*kinds: type[BaseException]) -> Iterator[None]:
    """Turn ``kinds`` of errors raised inside into ConfigError (exit 2, one line): for loaders
    whose ValueError or FileNotFoundError means a bad input, not a bug. A FileNotFoundError
    says ``<file>: not found`` rather than its errno."""
    try:
        yield
    except kinds as e:
        if isinstance(e, FileNotFoundError) and e.filename is not None:
            raise ConfigError(f"{e.filename}: not found") from e
        raise ConfigError(str(e)) from e


def command(cmd: Command) -> Callable[[Callable[..., int]], Callable[..., int]]:
    """Decorator: ``body(settings)`` (or ``body(positional, settings)``) -> ``main(argv)``.

    ``main(argv=None, **kw)`` reads ``sys.argv[1:]`` by default, passes ``kw`` on to the body,
    prints help for ``-h``/``--help``/``help`` (exit 0) and maps ConfigError, raised while
    parsing or by the body, to one line on stderr and exit 2."""

    def wrap(body: Callable[..., int]) -> Callable[..., int]:
        @functools.wraps(body)
        def main(argv: Sequence[str] | None = None, **kw: Any) -> int:
            argv = list(sys.argv[1:] if argv is None else argv)
            if "-h" in argv or "--help" in argv or argv[:1] == ["help"]:
                print(format_help(cmd))
                return 0
            try:
                pos, cfg = cmd.parse(argv)
                return body(pos, cfg, **kw) if cmd.positional else body(cfg, **kw)
            except ConfigError as e:
                print(f"error: {e}", file=sys.stderr)
                return EXIT_USAGE

        main.command = cmd  # type: ignore[attr-defined]
        return main

    return wrap
