"""Crash-safe file writes shared by train, report, bench and archive.

Every file the project writes goes to a temporary file in the destination's folder, is fsynced
and then renamed over the destination (or linked to it, where an existing file must never be
replaced), so a kill at any instant leaves the old file or the new one, never a partial one.
A leftover temporary file (``.<name>.tmp-<pid>``) is only litter: :func:`remove_temporaries`
clears it.

Fault injection, for tests only: ``MJXGP_FAULT=<point>`` makes :func:`fault` end the process
at once (``os._exit(FAULT_EXIT)``, as abrupt as a kill -9) the first time that point is
reached. Points: ``write:<file name>`` (a temporary file half written), and those named by
:mod:`mjxgp.runfolder` (``log:<g>``, ``save:<g>``).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

FAULT_ENV = "MJXGP_FAULT"
FAULT_EXIT = 99  # distinct from every exit status the commands return
_TMP = ".tmp-"


def fault(point: str) -> None:
    """End the process abruptly if ``MJXGP_FAULT`` names ``point`` (test-only hook)."""
    if os.environ.get(FAULT_ENV) == point:
        os._exit(FAULT_EXIT)


def _fsync_dir(folder: Path) -> None:
    # the rename itself is only durable once the folder's entry is on disk
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # e.g. a platform without directory handles
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temporary_name(path: Path) -> Path:
    """The temporary sibling a write of ``path`` goes through (hidden, per process)."""
    return path.with_name(f".{path.name}{_TMP}{os.getpid()}")


@contextlib.contextmanager
def atomic_path(path: str | Path, *, replace: bool = True) -> Iterator[Path]:
    """Yield a temporary path to write ``path``'s new content to; on success it is fsynced and
    renamed to ``path``. ``replace=False``: never replace an existing file (FileExistsError).
    On an error the temporary file is removed and ``path`` is untouched."""
    path = Path(path)
    tmp = temporary_name(path)
    tmp.unlink(missing_ok=True)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        if replace:
            os.replace(tmp, path)
        else:
            _claim(tmp, path)
        _fsync_dir(path.parent)
    finally:
        tmp.unlink(missing_ok=True)


def _claim(tmp: Path, dest: Path) -> None:
    """Give the complete ``tmp`` the name ``dest``, failing if ``dest`` exists."""
    try:
        os.link(tmp, dest)  # atomic and never replaces
    except FileExistsError:
        raise FileExistsError(f"{dest} exists; not overwritten") from None
    except OSError:  # a file system without hard links
        if dest.exists():
            raise FileExistsError(f"{dest} exists; not overwritten") from None
        os.replace(tmp, dest)


def atomic_write_bytes(path: str | Path, data: bytes, *, replace: bool = True) -> None:
    """Write ``data`` to ``path`` through a fsynced temporary file and a rename."""
    path = Path(path)
    with atomic_path(path, replace=replace) as tmp:
        with open(tmp, "wb") as f:
            half = len(data) // 2
            f.write(data[:half])
            f.flush()
            fault(f"write:{path.name}")  # a kill mid-write: the old file must survive
            f.write(data[half:])


def atomic_write_text(path: str | Path, text: str, *, replace: bool = True) -> None:
    """:func:`atomic_write_bytes` of UTF-8 text."""
    atomic_write_bytes(path, text.encode(), replace=replace)


def atomic_append_text(path: str | Path, text: str) -> None:
    """Append ``text`` to ``path`` atomically: the old content is copied to the temporary file,
    ``text`` added, and the whole renamed over ``path`` (a kill never leaves a cut line)."""
    path = Path(path)
    old = path.read_bytes() if path.exists() else b""
    atomic_write_bytes(path, old + text.encode())


def is_temporary(name: str) -> bool:
    """Whether file name ``name`` is one of :func:`temporary_name`'s."""
    return name.startswith(".") and _TMP in name


def remove_temporaries(folder: str | Path) -> None:
    """Delete the temporary files a killed write left in ``folder`` (not recursive)."""
    for p in Path(folder).iterdir():
        if is_temporary(p.name) and p.is_file():
            p.unlink(missing_ok=True)


def unwritable(path: str | Path) -> str | None:
    """Why ``path`` (a folder to be created or written) cannot be written, or None.

    Looks only, creates nothing: the nearest existing ancestor must be a writable folder."""
    p = Path(path).absolute()
    while not p.exists():
        if p.parent == p:
            return f"{path}: no existing parent folder"
        p = p.parent
    if not p.is_dir():
        return f"{p} is a file, not a folder"
    if not os.access(p, os.W_OK | os.X_OK):
        return f"{p} is not writable"
    return None
