"""Where a command's output files go (issue 9 §1): refuse what must not be written over, write atomically.

Every file a command writes (``export --csv/--parquet``, ``replay --rrd``,
``compare --plot/--rrd``) is checked before any work (:func:`output_file`,
:func:`output_folder`), then written to a temporary file beside its target and
renamed over it only when complete (:func:`atomic_write`). A failure, Ctrl-C
included, leaves every target as it was and removes only what this command
created (its temporary files and the folders it made for them).

Refused targets: an empty path, a folder where a file is meant, anything that is
not a regular file (``/dev/null``, a FIFO, a socket: renaming over it would
replace it, writing into it would lose the output), and the files a run folder
is made of (:data:`RUN_FILES`), which only ``darc simulate`` writes.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from darc_cli.errors import DarcError

__all__ = ["RUN_FILES", "atomic_write", "distinct", "nonempty", "output_file", "output_folder"]

#: A run folder's own files: its source of truth and what ``simulate`` derived from it.
RUN_FILES = frozenset({"run.mcap", "run.rrd", "summary.json", "config.toml", "trace.npz"})
#: Files that make a folder a run folder.
_RUN_MARKERS = ("summary.json", "run.mcap")


def nonempty(value: str | None, flag: str) -> str | None:
    """``value`` unless it is an empty (or blank) path, which is refused rather than read as "the default"."""
    if value is not None and not value.strip():
        raise DarcError(f"{flag} is empty", f"give {flag} a path, or drop the option")
    return value


def _run_folder_of(path: Path) -> Path | None:
    """The run folder ``path`` is one of the own files of (through symlinks), else None."""
    real = path.resolve()
    if real.name in RUN_FILES and any((real.parent / marker).is_file() for marker in _RUN_MARKERS):
        return real.parent
    return None


def _check_target(path: Path, flag: str) -> None:
    """``path`` may be written: not a folder, not a special file, not a run folder's own file."""
    if path.is_dir():
        raise DarcError(f"{flag} {path} is a folder", "give a file name")
    if path.exists() and not path.is_file():
        raise DarcError(f"{flag} {path} is not a regular file (a device, FIFO or socket)",
                        "give the path of a file to write")
    run = _run_folder_of(path)
    if run is not None:
        raise DarcError(f"{flag} {path} is {path.resolve().name} of run folder {run}",
                        "darc never writes over a run's own files; choose another path")


def _check_writable(folder: Path, value: str) -> None:
    """A file can be created in ``folder`` (or in the folders that would be made for it), probed for real."""
    missing: list[Path] = []
    existing = folder
    while not existing.exists() and existing != existing.parent:
        missing.append(existing)
        existing = existing.parent
    if not existing.is_dir():
        raise DarcError(f"cannot use {value}: {existing} is not a folder", "choose another path")
    try:
        if missing:  # make the first missing folder and take it away again: the only way to know
            missing[-1].mkdir()
            missing[-1].rmdir()
        else:
            fd, probe = tempfile.mkstemp(dir=existing, prefix=".darc-probe-")
            os.close(fd)
            os.unlink(probe)
    except OSError as err:
        raise DarcError(f"cannot use {value}: cannot write in {existing} ({err.strerror or err})",
                        "choose another path") from None


def output_file(value: str, flag: str) -> Path:
    """The path of a file a command will write, checked before any work (see the module docstring)."""
    nonempty(value, flag)
    path = Path(value).expanduser()
    _check_target(path, flag)
    _check_writable(path.parent, value)
    return path


def output_folder(value: str, flag: str, files: tuple[str, ...] = ()) -> Path:
    """A folder a command will write ``files`` into (or make folders in), checked before any work."""
    nonempty(value, flag)
    folder = Path(value).expanduser()
    if folder.exists() and not folder.is_dir():
        raise DarcError(f"{flag} {folder} is not a folder", "give a folder to write into")
    for name in files:
        _check_target(folder / name, flag)
    _check_writable(folder, value)
    return folder


def distinct(paths: list[tuple[str, Path]]) -> None:
    """Two outputs of one command must not be the same file (one would silently replace the other)."""
    seen: dict[Path, str] = {}
    for flag, path in paths:
        real = path.resolve()
        if real in seen:
            raise DarcError(f"{seen[real]} and {flag} name the same file {path}", "give each output its own path")
        seen[real] = flag


def _make_folders(folder: Path) -> list[Path]:
    """Create ``folder`` and its missing parents; the ones created, outermost first."""
    missing: list[Path] = []
    while not folder.exists() and folder != folder.parent:
        missing.append(folder)
        folder = folder.parent
    created: list[Path] = []
    for path in reversed(missing):
        path.mkdir()
        created.append(path)
    return created


def _file_mode(target: Path) -> int:
    """The mode the finished file gets: the target's own if it exists, else what ``open()`` would give."""
    try:
        return target.stat().st_mode & 0o7777
    except OSError:
        umask = os.umask(0)
        os.umask(umask)
        return 0o666 & ~umask


@contextmanager
def atomic_write(*targets: Path) -> Iterator[list[Path]]:
    """Temporary paths beside ``targets`` to write; each is renamed over its target only if the block succeeds.

    The temporary names keep the target's suffix (``.png``, ``.rrd``), for writers
    that choose a format by it. On any failure the temporary files and the folders
    made for them are removed, and the targets stay untouched; a failed write
    (``OSError``: a full disk, a file-size limit) becomes a :class:`DarcError` naming the target.
    """
    for target in targets:  # library callers too: never rename over a device, a folder or a run's own file
        _check_target(target, "output")
    created: list[Path] = []
    temps: list[Path] = []
    try:
        for target in targets:
            created += _make_folders(target.parent)
            fd, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=f".part{target.suffix}")
            os.close(fd)
            temps.append(Path(name))
        yield temps
        for temp, target in zip(temps, targets, strict=True):
            os.chmod(temp, _file_mode(target))
        for temp, target in zip(temps, targets, strict=True):
            os.replace(temp, target)
    except BaseException as err:
        for temp in temps:
            temp.unlink(missing_ok=True)
        for folder in reversed(created):
            try:
                folder.rmdir()
            except OSError:  # something else was put in it meanwhile: not ours to remove
                pass
        if isinstance(err, OSError):  # name the target, not the temporary file the system complained about
            names = ", ".join(str(t) for t in targets)
            raise DarcError(f"cannot write {names}: {err.strerror or err}",
                            "free disk space or choose another path; what was there is unchanged") from None
        raise
