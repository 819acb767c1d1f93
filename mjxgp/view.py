"""``python -m mjxgp.view <run folder | champion file> [key=value ...]``: replay one individual
in MuJoCo C in MuJoCo's interactive viewer, at real time (``speed`` x), with the terrain drawn.

A run folder gives its best individual (stored fitness) of ``run`` and ``controller`` (default:
the fittest); a champion file (mjxgp.analysis.champion) its one. The controller is the
project's own (the reference path's), stepped one control period at a time
(mjxgp.analysis.live). Needs a display. Exit status 2: bad arguments.
"""

from __future__ import annotations

import dataclasses
import math
import os
import sys

from mjxgp import cli
from mjxgp.export import Pick

# The settings import neither JAX nor MuJoCo (--help answers at once); main imports the rest.


@dataclasses.dataclass(frozen=True)
class ViewOptions(Pick):
    stage: str | None = dataclasses.field(
        default=None,
        metadata={
            "help": "an index into the scenario's stages, or a terrain name (sine: the 80 s "
            "full-slope test); none: stage 0"
        },
    )
    speed: float = dataclasses.field(default=1.0, metadata={"help": "times real time"})

    def __post_init__(self) -> None:  # the message starts with the field: mjxgp.cli names it
        if not (self.speed > 0 and math.isfinite(self.speed)):
            raise ValueError(f"speed: must be a positive number, got {self.speed}")


COMMAND = cli.Command(
    prog="mjxgp.view", doc=__doc__, options=ViewOptions, positional="run folder | champion file"
)


@cli.command(COMMAND)
def main(source: str, opts: ViewOptions) -> int:
    """Command-line entry point, ``main(argv)``; returns the exit status (2: bad arguments)."""
    from mjxgp.analysis import champion, live

    with cli.usage_errors(FileNotFoundError, ValueError):
        ch = champion.load_any(source, run=opts.run, controller=opts.controller)
        terrain, duration = live.stage_of(ch, opts.stage)
    if sys.platform.startswith("linux") and not (
        os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")
    ):
        raise cli.ConfigError(
            "view: needs a display (neither DISPLAY nor WAYLAND_DISPLAY is set); without one, "
            "mjxgp.report renders videos"
        )
    print(f"{ch.label} on {terrain} ({duration:g} s); close the window to quit")
    live.view(ch, terrain, duration, opts.speed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
