"""Where a command's files go, and what it reads: one check for every path the user types.

Every file a command writes (``simulate --out``, ``campaign run --out``, ``export --csv/--parquet``,
``replay --rrd``, ``compare --plot/--rrd``, ``trajectories show --png``, ``trajectories design
--out``, ``campaign report --html/--markdown/--latex``) is checked before any work
(:func:`output_file`, :func:`output_folder`), then written to a temporary file beside its target and
renamed over it only when complete (:func:`atomic_write`). A failure, Ctrl-C included, leaves every
target as it was and removes only what this command created (its temporary files and the folders it
made for them).

Refused targets: an empty path; a path that is a symlink loop or goes through one, or through a file
or a folder that cannot be searched; a folder where a file is meant; anything that is not a regular
file (``/dev/null``, a FIFO, a socket: renaming over it would replace it, writing into it would lose
the output); any place inside a run folder or a campaign folder that is not the command's own
(``export A --csv B`` must not write into run B); the files a run or campaign folder is made of
(:data:`RUN_FILES`, :data:`CAMPAIGN_FILES`), which only ``simulate`` and ``campaign run`` write; and
the library files darc ships (``trajectories/*.toml``, ``robots/``, ...) unless the command has a
flag that says to replace them and the user gave it.

Files a command reads by path (``--config``, ``--urdf``, a robot or trajectory file, a campaign
spec) go through :func:`input_file`: missing, a symlink loop, a folder, a device or unreadable is one
line naming the path.
"""

from __future__ import annotations

import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from darc_cli.errors import DarcError

__all__ = ["CAMPAIGN_FILES", "RUN_FILES", "atomic_write", "check_target", "container_of", "distinct", "input_file",
           "nonempty", "output_file", "output_folder", "real_path"]

#: A run folder's own files: its source of truth, what ``simulate`` derived from it, its spare room.
RUN_FILES = frozenset({"run.mcap", "run.rrd", "summary.json", "config.toml", "trace.npz", ".summary.reserve",
                       "summary.tmp"})
#: A campaign folder's own files (``darc campaign run`` writes them; the report reads them).
CAMPAIGN_FILES = frozenset({"runs.parquet", "spec.json", "environment.json", "representatives.json"})
#: Files that make a folder a run folder.
_RUN_MARKERS = ("summary.json", "run.mcap")
#: The library folders darc ships beside its package (and the package itself): their files are darc's.
_LIBRARY = ("robots", "trajectories", "scenarios", "campaigns", "layouts", "darc_cli")


def nonempty(value: str | None, flag: str) -> str | None:
    """``value`` unless it is an empty (or blank) path, which is refused rather than read as "the default"."""
    if value is not None and not str(value).strip():
        raise DarcError(f"{flag} is empty", f"give {flag} a path, or drop the option")
    return value


def _os_problem(err: BaseException) -> str:
    """An OSError (or pathlib's RuntimeError for a symlink loop) in a few words."""
    if isinstance(err, RuntimeError) or getattr(err, "errno", None) == errno.ELOOP:
        return "is a symlink loop"
    if isinstance(err, OSError) and err.errno == errno.ENOTDIR:
        return "goes through a file as if it were a folder"
    if isinstance(err, OSError) and err.errno == errno.EACCES:
        return "cannot be reached (permission denied)"
    return f"cannot be used ({getattr(err, 'strerror', None) or err})"


def real_path(path: Path, flag: str) -> Path:
    """``path`` through its symlinks; a loop, or a folder on the way that cannot be read, is one DarcError line."""
    try:
        real = path.resolve()
        os.stat(real) if os.path.lexists(real) else None
    except (OSError, RuntimeError) as err:  # RuntimeError: pathlib's word for a symlink loop before 3.13
        raise DarcError(f"{flag} {path} {_os_problem(err)}", "give another path") from None
    return real


def _is_file(path: Path) -> bool:
    try:
        return path.is_file()
    except OSError:  # a folder that cannot be searched holds nothing darc can know of
        return False


def container_of(real: Path) -> tuple[str, Path] | None:
    """The innermost run folder or campaign folder that ``real`` (a resolved path) is or lies in."""
    for folder in (real, *real.parents):
        if any(_is_file(folder / marker) for marker in _RUN_MARKERS):
            return "run folder", folder
        if _is_file(folder / "runs.parquet") or (_is_file(folder / "spec.json")
                                                 and _is_file(folder / "environment.json")):
            return "campaign folder", folder
    return None


def _guard(real: Path, flag: str, value: str, own: tuple[Path, ...]) -> None:
    """Nothing is written inside a run or campaign folder that is not the command's own."""
    inside = container_of(real)
    if inside is None:
        return
    kind, folder = inside
    if folder in {real_path(Path(o), "the run") for o in own}:
        return
    raise DarcError(f"{flag} {value} is inside the {kind} {folder}",
                    f"darc writes into a {kind} only through the command that owns it; choose a path outside it")


def _library_file(real: Path) -> Path | None:
    """The shipped library folder that holds the existing file ``real``, if any."""
    home = Path(__file__).resolve().parents[1]
    for name in _LIBRARY:
        folder = home / name
        if real.is_relative_to(folder) and real.exists():
            return folder
    return None


def _check_target(path: Path, flag: str, *, own: tuple[Path, ...] | None = None,
                  replace_flag: str | None = None, replace: bool = False) -> None:
    """``path`` may be written: not a folder, not a special file, not a file darc owns.

    ``own`` (a tuple, possibly empty): the run or campaign folders the command may write into; any other
    container is refused. ``None`` skips that guard (a library writer that was handed its target).
    A shipped library file is replaced only when ``replace`` (the user's ``replace_flag``) says so.
    """
    real = real_path(path, flag)
    if real.is_dir():
        raise DarcError(f"{flag} {path} is a folder", "give a file name")
    if real.exists() and not real.is_file():
        raise DarcError(f"{flag} {path} is not a regular file (a device, FIFO or socket)",
                        "give the path of a file to write")
    parent = container_of(real.parent)
    owned = RUN_FILES if parent is not None and parent[0] == "run folder" else CAMPAIGN_FILES
    if parent is not None and parent[1] == real.parent and real.name in owned:
        raise DarcError(f"{flag} {path} is {real.name} of {parent[0]} {parent[1]}",
                        "darc never writes over a run's or a campaign's own files; choose another path")
    if own is not None:
        _guard(real.parent, flag, str(path), own)
    library = _library_file(real)
    if library is not None and not replace:
        how = f"pass {replace_flag} to replace it, or choose another path" if replace_flag else "choose another path"
        raise DarcError(f"{flag} {path} is {real.relative_to(library.parent)}, a file darc ships", how)


check_target = _check_target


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


def output_file(value: str, flag: str, *, own: tuple[Path, ...] = (), replace_flag: str | None = None,
                replace: bool = False) -> Path:
    """The path of a file a command will write, checked before any work (see the module docstring).

    ``own``: the run or campaign folders this command works on, which it may write into.
    """
    nonempty(value, flag)
    path = Path(value).expanduser()
    _check_target(path, flag, own=own, replace_flag=replace_flag, replace=replace)
    _check_writable(real_path(path, flag).parent, value)
    return path


def output_folder(value: str, flag: str, files: tuple[str, ...] = (), *, own: tuple[Path, ...] = ()) -> Path:
    """A folder a command will write ``files`` into (or make folders in), checked before any work."""
    nonempty(value, flag)
    folder = Path(value).expanduser()
    real = real_path(folder, flag)
    if real.exists() and not real.is_dir():
        raise DarcError(f"{flag} {folder} is not a folder", "give a folder to write into")
    _guard(real, flag, value, own)
    for name in files:
        _check_target(folder / name, flag, own=own)
    _check_writable(real, value)
    return folder


def input_file(value: str | Path, what: str, fix: str = "check the path") -> Path:
    """A file a command will read: it exists, is a regular file and can be read; else one DarcError line.

    ``what`` names it the user's way (``--urdf``, ``config file``, ``URDF``).
    """
    nonempty(str(value), what)
    path = Path(value).expanduser()
    try:
        info = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise DarcError(f"{what} {path} is a symlink to nothing ({os.readlink(path)})", fix) from None
        raise DarcError(f"{what} {path} does not exist", fix) from None
    except OSError as err:
        raise DarcError(f"{what} {path} {_os_problem(err)}", fix) from None
    if stat.S_ISDIR(info.st_mode):
        raise DarcError(f"{what} {path} is a directory", "give the path of a file, not a folder")
    if not stat.S_ISREG(info.st_mode):
        raise DarcError(f"{what} {path} is not a regular file (a device, FIFO or socket)", "give the path of a file")
    if not os.access(path, os.R_OK):
        raise DarcError(f"{what} {path} cannot be read (permission denied)", "make it readable, or copy it")
    return path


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
        _check_target(target, "output", replace=True)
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
