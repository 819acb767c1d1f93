"""``mujoco.mjx``, imported without its notice about the optional Warp backend.

MJX prints ``Failed to import warp: No module named 'warp'`` (and the same for mujoco_warp) when
it is imported without Warp installed. This project never uses Warp, so the two lines are only
noise on every command's and notebook's screen; any other output of the import (a broken Warp
install, say) is kept. The simulation modules import MJX from here: ``from
mjxgp.sim.mjx_quiet import mjx``.
"""

from __future__ import annotations

import contextlib
import io
import re
import sys
from types import ModuleType

WARP_NOTICE = re.compile(r"Failed to import (warp|mujoco_warp): No module named 'warp'\n?")


def import_mjx() -> ModuleType:
    """``mujoco.mjx`` with its no-Warp notice dropped (imported once; later calls return it)."""
    buf = io.StringIO()
    try:
        with contextlib.redirect_stdout(buf):
            from mujoco import mjx
    finally:
        sys.stdout.write(WARP_NOTICE.sub("", buf.getvalue()))
    return mjx


mjx = import_mjx()
