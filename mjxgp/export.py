"""``python -m mjxgp.export <run folder | champion file> --lang python|c [key=value ...]``:
write one self-contained controller source file (Python, standard library only; or C99, libm
only) of one individual, with one step function: ``step(k, sensors) -> 12 joint targets``
(k the control step count, t = k * control_dt).

``python -m mjxgp.export <run folder> --champion [key=value ...]`` writes the champion file
(mjxgp.analysis.champion) of that individual instead.

A run folder gives its best individual (stored fitness) of ``run`` and ``controller`` (default:
the fittest of all); a champion file its one. Default ``out``: beside the source
(``<run folder>/controller_run<r>_c<c>.py`` / ``.c`` / ``champion_run<r>_c<c>.json``, or the
champion file's name with the new suffix). The file's header states units, joint order, sign
conventions and the servo mapping (mjxgp.analysis.codegen). Exit status 2: bad arguments.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Literal

from mjxgp import cli
from mjxgp.cli import ConfigError

# The settings import neither JAX nor MuJoCo (--help answers at once); main imports the rest.

SUFFIX = {"python": ".py", "c": ".c", "champion": ".json"}


@dataclasses.dataclass(frozen=True)
class Pick:
    """Which individual of a run folder a command takes (mjxgp.analysis.champion.load_any):
    the settings ``run=`` and ``controller=`` of mjxgp.export and mjxgp.view."""

    run: int | None = dataclasses.field(
        default=None, metadata={"help": "run of a run folder; none: the fittest of all runs"}
    )
    controller: int | None = dataclasses.field(
        default=None,
        metadata={"help": "controller of a run folder (1: open loop, 2: feedback); none: fittest"},
    )


@dataclasses.dataclass(frozen=True)
class ExportOptions(Pick):
    lang: Literal["python", "c"] | None = dataclasses.field(
        default=None, metadata={"help": "write controller source in this language"}
    )
    champion: bool = dataclasses.field(
        default=False, metadata={"help": "write the champion file instead (a run folder only)"}
    )
    out: str | None = dataclasses.field(
        default=None, metadata={"help": "file to write; none: beside the source"}
    )


def default_out(source: str, what: str, ch: Any) -> Path:
    """Where the file goes without out=: beside the source."""
    src = Path(source)
    if src.is_dir():
        stem = "champion" if what == "champion" else "controller"
        run = ch.provenance.get("run", "x")
        return src / f"{stem}_run{run}_c{ch.controller}{SUFFIX[what]}"
    return src.with_suffix(SUFFIX[what])


COMMAND = cli.Command(
    prog="mjxgp.export",
    doc=__doc__,
    options=ExportOptions,
    positional="run folder | champion file",
)


@cli.command(COMMAND)
def main(source: str, opts: ExportOptions) -> int:
    """Command-line entry point, ``main(argv)``; returns the exit status (2: bad arguments)."""
    from mjxgp.analysis import champion, codegen

    if (opts.lang is None) == (not opts.champion):
        raise ConfigError("lang, champion: write what? --lang python, --lang c or --champion")
    what = "champion" if opts.champion else opts.lang
    if what == "champion" and not Path(source).is_dir():
        raise ConfigError(f"champion: needs a run folder, got {source!r}")
    with cli.usage_errors(FileNotFoundError, ValueError):
        ch = champion.load_any(source, run=opts.run, controller=opts.controller)
    out = Path(opts.out) if opts.out is not None else default_out(source, what, ch)
    with cli.usage_errors(OSError):  # an unwritable out=
        if what == "champion":
            champion.save(ch, out)
        else:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(codegen.export_source(ch, what))
    print(f"wrote {out} ({ch.label}, controller {ch.controller})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
