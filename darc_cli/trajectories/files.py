"""Where the shipped specs live and how a spec or waypoints file is read and named to the user.

Below every module that reads a file, so the CSV reader and the spec loader share one reader
and one way of naming paths in messages.
"""

from __future__ import annotations

from pathlib import Path

from darc_cli.errors import DarcError

__all__ = [
    "display_path",
    "read_text",
    "trajectories_dir",
]


def trajectories_dir() -> Path:
    """``<repo root>/trajectories``, where the shipped specs live."""
    return Path(__file__).resolve().parents[2] / "trajectories"


def display_path(path: Path) -> str:
    """A path as the user should read it: relative to the repo root if inside it."""
    try:
        return str(path.resolve().relative_to(trajectories_dir().parent))
    except ValueError:
        return str(path)


def read_text(path: Path, what: str, fix: str) -> str:
    """A spec or CSV file's text: UTF-8, a leading byte-order mark dropped; one DarcError line otherwise."""
    if path.is_dir():
        raise DarcError(f"{display_path(path)}: is a directory, not a {what}", fix)
    if path.exists() and not path.is_file():  # a FIFO or a device would block or never end
        raise DarcError(f"{display_path(path)}: is not a regular file (a {what} must be one)", fix)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise DarcError(f"{display_path(path)}: cannot read {what} ({err.strerror or err})", fix) from None
    try:
        return raw.decode("utf-8-sig")  # spreadsheet programs often write a BOM: accept it
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise DarcError(
            f"{display_path(path)}: is not UTF-8 text (byte 0x{raw[err.start]:02x} on line {line})",
            "save it as UTF-8",
        ) from None
