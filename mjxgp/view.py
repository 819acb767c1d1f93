"""``python -m mjxgp.view <run folder | champion file> [run=<r>] [controller=<c>]
[stage=<i | terrain>] [speed=<x>]``: replay one individual in MuJoCo C in MuJoCo's
interactive viewer, at real time (``speed`` x), with the terrain drawn.

A run folder gives its best individual (stored fitness) of ``run`` and ``controller`` (default:
the fittest); a champion file (mjxgp.analysis.champion) its one. ``stage`` is an index into
the scenario's stages (default 0) or a terrain name (``sine``: the 80 s full-slope test). The
controller is the project's own (the reference path's), stepped one control period at a time
(mjxgp.analysis.live). Needs a display. Exit status 2: bad arguments.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

KEYS = ("run", "controller", "stage", "speed")


def parse_args(argv: Sequence[str]) -> tuple[str, dict[str, str]]:
    """(source, options) from the command line; ValueError naming a bad argument."""
    if not argv:
        raise ValueError("expected a run folder or champion file")
    source, opts = argv[0], {}
    for a in argv[1:]:
        k, sep, v = a.partition("=")
        if not sep or k not in KEYS:
            raise ValueError(f"expected {'=, '.join(KEYS)}=, got {a!r}")
        opts[k] = v
    for k in ("run", "controller"):
        if k in opts and not opts[k].lstrip("-").isdigit():
            raise ValueError(f"{k}={opts[k]!r}: expected an integer")
    if "speed" in opts:
        try:
            ok = float(opts["speed"]) > 0
        except ValueError:
            ok = False
        if not ok:
            raise ValueError(f"speed={opts['speed']!r}: expected a positive number")
    return source, opts


def main(argv: Sequence[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (2: bad arguments)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in ("-h", "--help", "help"):
        print(__doc__)
        return 0
    from mjxgp.analysis import champion, live

    try:
        source, opts = parse_args(argv)
        ch = champion.load_any(
            source,
            run=int(opts["run"]) if "run" in opts else None,
            controller=int(opts["controller"]) if "controller" in opts else None,
        )
        terrain, duration = live.stage_of(ch, opts.get("stage"))
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"{ch.label} on {terrain} ({duration:g} s); close the window to quit")
    live.view(ch, terrain, duration, float(opts.get("speed", 1.0)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
