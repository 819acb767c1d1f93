"""``python -m mjxgp.export <run folder | champion file> --lang python|c [out=<file>]
[run=<r>] [controller=<c>]``: write one self-contained controller source file (Python,
standard library only; or C99, libm only) of one individual, with one step function:
``step(k, sensors) -> 12 joint targets`` (k the control step count, t = k * control_dt).

``python -m mjxgp.export <run folder> --champion [out=<file>] [run=<r>] [controller=<c>]``
writes the champion file (mjxgp.analysis.champion) of that individual instead.

A run folder gives its best individual (stored fitness) of ``run`` and ``controller`` (default:
the fittest of all); a champion file its one. Default ``out``: beside the source
(``<run folder>/controller_run<r>_c<c>.py`` / ``.c`` / ``champion_run<r>_c<c>.json``, or the
champion file's name with the new suffix). The file's header states units, joint order, sign
conventions and the servo mapping (mjxgp.analysis.codegen). Exit status 2: bad arguments.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

KEYS = ("out", "run", "controller")
SUFFIX = {"python": ".py", "c": ".c", "champion": ".json"}


def parse_args(argv: Sequence[str]) -> tuple[str, str, dict[str, str]]:
    """(source, what: python | c | champion, options); ValueError naming a bad argument."""
    args = list(argv)
    if not args or args[0].startswith("-"):
        raise ValueError("expected a run folder or champion file first")
    source, what, opts = args.pop(0), None, {}
    while args:
        a = args.pop(0)
        if a == "--champion":
            what = "champion"
        elif a == "--lang" or a.startswith("--lang="):
            lang = a.partition("=")[2] if "=" in a else (args.pop(0) if args else "")
            if lang not in ("python", "c"):
                raise ValueError(f"--lang {lang!r}: expected python or c")
            what = lang
        else:
            k, sep, v = a.partition("=")
            if not sep or k not in KEYS:
                raise ValueError(
                    f"expected --lang, --champion, out=, run= or controller=, got {a!r}"
                )
            if k != "out" and not v.lstrip("-").isdigit():
                raise ValueError(f"{k}={v!r}: expected an integer")
            opts[k] = v
    if what is None:
        raise ValueError("say what to write: --lang python, --lang c or --champion")
    return source, what, opts


def default_out(source: str, what: str, ch) -> Path:
    """Where the file goes without out=: beside the source."""
    src = Path(source)
    if src.is_dir():
        stem = "champion" if what == "champion" else "controller"
        run = ch.provenance.get("run", "x")
        return src / f"{stem}_run{run}_c{ch.controller}{SUFFIX[what]}"
    return src.with_suffix(SUFFIX[what])


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (2: bad arguments)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    from mjxgp.analysis import champion, codegen

    try:
        source, what, opts = parse_args(argv)
        if what == "champion" and not Path(source).is_dir():
            raise ValueError(f"--champion needs a run folder, got {source!r}")
        ch = champion.load_any(
            source,
            run=int(opts["run"]) if "run" in opts else None,
            controller=int(opts["controller"]) if "controller" in opts else None,
        )
        out = Path(opts["out"]) if "out" in opts else default_out(source, what, ch)
        if what == "champion":
            champion.save(ch, out)
        else:
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(codegen.export_source(ch, what))
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out} ({ch.label}, controller {ch.controller})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
