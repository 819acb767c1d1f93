"""One-file run archives: ``python -m mjxgp.archive <run folder> [out=<file>]``.

A run that spans many short batch jobs travels between them as one ``.tar.gz``: pack the folder
at the end of a job, resume from the archive in the next (``python -m mjxgp.train
resume=<archive> [out=<folder>]``). The same command unpacks an archive:
``python -m mjxgp.archive <archive.tar.gz> [out=<folder>]``.

An archive holds one top folder (the run folder's name) and only plain files and folders.
Nothing here overwrites an existing file or folder, an archive is written under a temporary
name and renamed only when complete, and unpacking refuses absolute paths, ``..``, links and
devices before writing anything, so a foreign archive cannot write outside its folder.
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import tarfile
import zlib
from pathlib import Path, PurePosixPath

from mjxgp import cli, fsio

SUFFIXES = (".tar.gz", ".tgz")
_ORBAX_TMP = ".orbax-checkpoint-tmp"  # a save in flight (or cut by a kill): never packed


class ArchiveError(ValueError):
    """An archive (or the folder to pack) is missing, unreadable or unsafe; the message names
    the file, and the member where one is at fault."""


def is_archive(path: str | Path) -> bool:
    """Whether ``path`` names an archive (by its suffix), whether or not it exists."""
    return str(path).endswith(SUFFIXES)


def default_folder(archive: str | Path) -> Path:
    """Where an archive unpacks by default: next to it, named without the suffix."""
    p = Path(archive)
    for s in SUFFIXES:
        if p.name.endswith(s):
            return p.with_name(p.name[: -len(s)])
    return p.with_name(p.name + ".d")


# --------------------------------------------------------------------------------------------
# Pack
# --------------------------------------------------------------------------------------------


def _files(folder: Path) -> list[Path]:
    """Every path under ``folder`` to pack, sorted (so archives list in a stable order).

    Raises ArchiveError on a link or special file: unpack would refuse it anyway."""
    out = []
    for dirpath, dirnames, filenames in os.walk(folder):
        dirnames[:] = sorted(d for d in dirnames if _ORBAX_TMP not in d)
        here = Path(dirpath)
        for name in [*dirnames, *sorted(filenames)]:
            if fsio.is_temporary(name):  # the litter of a killed write: not part of the run
                continue
            p = here / name
            if p.is_symlink() or not (p.is_file() or p.is_dir()):
                raise ArchiveError(f"{folder}: {p.relative_to(folder)} is a link or special file")
            out.append(p)
    return sorted(out)


def pack(folder: str | Path, dest: str | Path | None = None) -> Path:
    """Write run folder ``folder`` as one ``.tar.gz`` (default: ``<folder>.tar.gz`` beside it).

    Returns the archive's path. Raises ArchiveError if ``folder`` is not a run folder (no
    config.json), holds a link, or ``dest`` exists. Unfinished orbax saves are left out. Pack a
    run that no command is writing: a live run's files change under the packer.
    """
    # resolved: a link such as runs/<exp>/latest (or ".") packs the folder it names, by its name
    folder = Path(folder).resolve()
    if not (folder / "config.json").is_file():
        raise ArchiveError(f"{folder}: not a run folder (no config.json)")
    dest = Path(dest) if dest is not None else folder.with_name(folder.name + SUFFIXES[0])
    if not is_archive(dest):
        raise ArchiveError(f"{dest}: an archive's name ends with {' or '.join(SUFFIXES)}")
    if dest.exists():
        raise ArchiveError(f"{dest} exists; not overwritten")
    dest.parent.mkdir(parents=True, exist_ok=True)
    files = _files(folder)
    try:
        # fsio: written under a temporary name, fsynced, then linked (never replacing): an
        # error or a kill mid-write leaves no half archive
        with fsio.atomic_path(dest, replace=False) as tmp, tarfile.open(tmp, "w:gz") as tar:
            tar.add(folder, arcname=folder.name, recursive=False)
            for p in files:
                tar.add(
                    p, arcname=f"{folder.name}/{p.relative_to(folder).as_posix()}", recursive=False
                )
    except FileExistsError:
        raise ArchiveError(f"{dest} exists; not overwritten") from None
    return dest


# --------------------------------------------------------------------------------------------
# Read and unpack
# --------------------------------------------------------------------------------------------


def _check_member(archive: Path, m: tarfile.TarInfo) -> str:
    """The top folder of a safe member; ArchiveError naming it if it is not safe."""
    name = PurePosixPath(m.name)
    if name.is_absolute() or m.name.startswith(("/", "\\")):
        raise ArchiveError(f"{archive}: member {m.name!r} has an absolute path")
    if ".." in name.parts:
        raise ArchiveError(f"{archive}: member {m.name!r} leaves its folder ('..')")
    if m.issym() or m.islnk():
        raise ArchiveError(f"{archive}: member {m.name!r} is a link (to {m.linkname!r})")
    if not (m.isfile() or m.isdir()):
        raise ArchiveError(f"{archive}: member {m.name!r} is a device or special file")
    if not name.parts or name.parts[0] in ("", ".") or (m.isfile() and len(name.parts) < 2):
        raise ArchiveError(f"{archive}: member {m.name!r} is not inside a top folder")
    return name.parts[0]


def _open(archive: Path) -> tarfile.TarFile:
    if not archive.exists():
        raise ArchiveError(f"{archive}: archive not found")
    if not archive.is_file():
        raise ArchiveError(f"{archive}: not a file")
    try:
        return tarfile.open(archive, "r:gz")
    except (tarfile.TarError, OSError, EOFError, zlib.error) as e:
        raise ArchiveError(f"{archive}: not a readable .tar.gz archive ({e})") from None


def inspect(archive: str | Path) -> tuple[str, list[tarfile.TarInfo]]:
    """(top folder name, members) of a safe archive, reading it through to the end (so a cut
    or damaged file is found here). Raises ArchiveError naming the file and any bad member."""
    archive = Path(archive)
    with _open(archive) as tar:
        try:
            members = tar.getmembers()
        except (tarfile.TarError, OSError, EOFError, zlib.error) as e:
            raise ArchiveError(f"{archive}: damaged or cut archive ({e})") from None
    if not members:
        raise ArchiveError(f"{archive}: empty archive")
    tops = {_check_member(archive, m) for m in members}
    if len(tops) != 1:
        raise ArchiveError(f"{archive}: expected one top folder, found {sorted(tops)}")
    return tops.pop(), members


def read_text(archive: str | Path, name: str) -> str:
    """Text of file ``name`` inside the archive's top folder (e.g. ``config.json``)."""
    archive = Path(archive)
    top, members = inspect(archive)
    want = f"{top}/{name}"
    if not any(m.name == want and m.isfile() for m in members):
        raise ArchiveError(f"{archive}: no {name} (not a run archive?)")
    with _open(archive) as tar:
        try:
            f = tar.extractfile(want)
            assert f is not None
            return f.read().decode()
        except (tarfile.TarError, OSError, EOFError, zlib.error, UnicodeDecodeError) as e:
            raise ArchiveError(f"{archive}: cannot read {want} ({e})") from None


def unpack(archive: str | Path, dest: str | Path) -> Path:
    """Unpack ``archive`` into the new folder ``dest`` (its top folder becomes ``dest``).

    Every member is checked before anything is written, and the files go to a temporary folder
    beside ``dest`` that is renamed when complete, so a failure leaves nothing behind. Raises
    ArchiveError if ``dest`` exists or the archive is missing, damaged or unsafe.
    """
    archive, dest = Path(archive), Path(dest)
    if dest.exists():
        raise ArchiveError(f"{dest} exists; not overwritten (unpack into a new folder)")
    top, members = inspect(archive)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(f".{dest.name}.unpack-{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        with _open(archive) as tar:
            extra = {"filter": "data"} if hasattr(tarfile, "data_filter") else {}
            try:
                tar.extractall(tmp, members=members, **extra)
            except (tarfile.TarError, OSError, EOFError, zlib.error) as e:
                raise ArchiveError(f"{archive}: cannot unpack ({e})") from None
        if dest.exists():
            raise ArchiveError(f"{dest} exists; not overwritten (unpack into a new folder)")
        (tmp / top).rename(dest)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return dest


# --------------------------------------------------------------------------------------------
# Command line
# --------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class ArchiveOptions:
    out: str | None = dataclasses.field(
        default=None,
        metadata={
            "help": "packing: the archive file, none: <run folder>.tar.gz beside it; unpacking: "
            "the new folder, none: the archive's path without its suffix"
        },
    )


COMMAND = cli.Command(
    prog="mjxgp.archive",
    doc=__doc__.split("\n\n")[0],
    options=ArchiveOptions,
    positional="run folder | archive",
)


@cli.command(COMMAND)
def main(source: str, opts: ArchiveOptions) -> int:
    """``<run folder> [out=<file>]`` packs, ``<archive> [out=<folder>]`` unpacks.

    Prints the path written; returns 0, or 2 with a message on a bad argument or archive."""
    src, out = Path(source), opts.out
    with cli.usage_errors(ArchiveError):
        if src.is_dir():
            got = pack(src, out)
        elif is_archive(src) or src.is_file():
            got = unpack(src, out if out is not None else default_folder(src))
        else:
            raise ArchiveError(f"{src}: no such run folder or archive")
    print(got)
    return 0


if __name__ == "__main__":
    sys.exit(main())
