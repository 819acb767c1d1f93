"""Rewrite the device wheels in .whl/ without the parts that no device call imports.

A device call carries at most 64 MiB, the wheels and every committed file included, and the
committed results grow with each experiment. Of the 34 MB of wheels, 22 MB are parts that
neither `import mujoco` nor `mujoco.mjx` loads:

- ``mujoco/experimental/`` (15.8 MB in mujoco 3.17): MuJoCo Studio's web app, assets and viewer
  extensions;
- ``mujoco/mjx/test_data/`` (6.5 MB in mujoco-mjx 3.17): the models of MJX's own tests;
- ``mujoco/_render_filament*`` and ``mujoco/mjrf.py`` (1.9 MB): the Filament renderer, which
  ``import mujoco`` does not load (only ``mujoco.mjrf`` does; reports render on the CPU box);
- the C headers, the test data, ``sysid``, ``usd`` and the ``*_test.py`` files (0.5 MB).

Each wheel keeps its name, and its RECORD loses the dropped files' lines, so pip installs it as
usual. Running it again on a slimmed wheel changes nothing.

Usage: python experiments/device/slim_wheels.py [.whl]
"""

from __future__ import annotations

import os
import sys
import zipfile
from pathlib import Path

DROPPED = (
    "mujoco/experimental/",
    "mujoco/mjx/test_data/",
    "mujoco/_render_filament",
    "mujoco/mjrf.py",
    "mujoco/include/",
    "mujoco/testdata/",
    "mujoco/sysid/",
    "mujoco/usd/",
)


def _kept(name: str) -> bool:
    path = name.split(",", 1)[0]  # a RECORD line starts with the path
    return not (path.startswith(DROPPED) or path.endswith("_test.py"))


def slim(wheel: Path) -> tuple[int, int]:
    """Rewrite one wheel in place without DROPPED; returns (bytes before, bytes after)."""
    before = wheel.stat().st_size
    with zipfile.ZipFile(wheel) as source:
        entries = source.infolist()
        if all(_kept(entry.filename) for entry in entries):
            return before, before
        partial = wheel.with_name(wheel.name + ".partial")
        with zipfile.ZipFile(partial, "w", zipfile.ZIP_DEFLATED) as target:
            for entry in entries:
                if not _kept(entry.filename):
                    continue
                data = source.read(entry)
                if entry.filename.endswith(".dist-info/RECORD"):
                    lines = data.decode().splitlines(keepends=True)
                    data = "".join(line for line in lines if _kept(line)).encode()
                target.writestr(entry, data, compress_type=zipfile.ZIP_DEFLATED)
    os.replace(partial, wheel)  # the wheel is whole at every instant
    return before, wheel.stat().st_size


def main(folder: str = ".whl") -> None:
    wheels = sorted(Path(folder).glob("mujoco*.whl"))
    if not wheels:
        sys.exit(f"no mujoco wheels in {folder}/: run experiments/device/wheels.sh")
    for wheel in wheels:
        before, after = slim(wheel)
        print(f"{wheel.name}: {before / 1e6:.1f} MB -> {after / 1e6:.1f} MB")


if __name__ == "__main__":
    main(*sys.argv[1:])
