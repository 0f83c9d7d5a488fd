"""Waypoint tables: the checks every table of timed poses must pass, and the CSV reader.

A table comes from a spec's inline ``points`` or from a CSV file (columns :data:`CSV_COLUMNS`);
both are checked by :func:`check_waypoints`, so a bad row is named the same way either way.
"""

from __future__ import annotations

import csv
import io
import itertools
import math
import re
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.trajectories.fields import MAX_LENGTH, MAX_TIME, MAX_TURN, TOO_FAR, SpecValueError
from darc_cli.trajectories.files import display_path, read_text
from darc_cli.trajectories.so3 import quat_to_rotvec, turn_angles

__all__ = [
    "CSV_COLUMNS",
    "HOME_TOLERANCE",
    "MAX_CSV_BYTES",
    "MAX_WAYPOINTS",
    "MIN_WAYPOINT_SPACING",
    "QUATERNION_TOLERANCE",
    "check_waypoints",
    "read_waypoint_csv",
]

MIN_WAYPOINT_SPACING = 1e-3
"""Smallest time step between two waypoints (s); closer ones make huge speeds."""

QUATERNION_TOLERANCE = 1e-6
"""A waypoint quaternion must satisfy | ‖q‖ − 1 | ≤ this."""

CSV_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
"""Columns of a waypoint CSV: time (s), position offset from home (m), and the
rotation offset from home as a unit quaternion, scalar last."""

MAX_WAYPOINTS = 1_000_000
"""Most waypoints a spec or CSV may give (a CSV of that many rows reads in a few seconds)."""

MAX_CSV_BYTES = 128 * 2**20
"""Largest waypoints CSV read (≈ 128 bytes per waypoint at MAX_WAYPOINTS; refused before reading)."""

HOME_TOLERANCE = 1e-9  # m and rad: "is exactly home" for a waypoint at t = 0


def check_waypoints(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, label: Callable[[int], str]) -> None:
    """Raise SpecValueError (field = label(i)) for the first bad waypoint."""
    if len(t) == 0:
        raise SpecValueError(label(0), "is missing: give at least one waypoint with t > 0")
    if t[0] < 0.0:
        raise SpecValueError(label(0), f"time must be >= 0 s (got {t[0]:g})")
    far = np.flatnonzero(np.abs(pos).max(axis=1) > MAX_LENGTH)
    if far.size:
        i = int(far[0])
        raise SpecValueError(
            label(i), f"position {np.abs(pos[i]).max():g} m must be at most {MAX_LENGTH:g} m from home ({TOO_FAR})"
        )
    late = np.flatnonzero(t > MAX_TIME)
    if late.size:
        i = int(late[0])
        raise SpecValueError(label(i), f"time {t[i]:g} s must be at most {MAX_TIME:g} s (about 11.6 days)")
    norms = np.linalg.norm(quat, axis=1)
    off_unit = np.flatnonzero(np.abs(norms - 1.0) > QUATERNION_TOLERANCE)
    if off_unit.size:
        i = int(off_unit[0])
        raise SpecValueError(
            label(i),
            f"quaternion has norm {norms[i]:.9g}; must be unit within {QUATERNION_TOLERANCE:g} (normalize it)",
        )
    too_close = np.flatnonzero(np.diff(t) < MIN_WAYPOINT_SPACING)
    if too_close.size:
        i = int(too_close[0])
        raise SpecValueError(
            label(i + 1),
            f"time {t[i + 1]:g} s must be at least {MIN_WAYPOINT_SPACING * 1e3:g} ms "
            f"after the previous waypoint's {t[i]:g} s (times must increase)",
        )
    if t[-1] < MIN_WAYPOINT_SPACING:
        raise SpecValueError(label(0), "needs a waypoint after t = 0")
    if t[0] == 0.0 and (
        np.linalg.norm(pos[0]) > HOME_TOLERANCE or np.linalg.norm(quat_to_rotvec(quat[:1])) > HOME_TOLERANCE
    ):
        raise SpecValueError(
            label(0),
            "at t = 0 must be home (position [0, 0, 0], identity rotation) because "
            "waypoints are offsets from home; start later or remove it",
        )
    if not (t[0] == 0.0 or t[0] >= MIN_WAYPOINT_SPACING):
        raise SpecValueError(
            label(0),
            f"time {t[0]:g} s must be 0 (home) or at least {MIN_WAYPOINT_SPACING * 1e3:g} ms after the start at home",
        )
    turns = turn_angles(np.vstack([[0.0, 0.0, 0.0, 1.0], quat]))
    wide = np.flatnonzero(turns > MAX_TURN)
    if wide.size:
        i = int(wide[0])
        raise SpecValueError(
            label(i),
            f"turns {math.degrees(turns[i]):.1f} deg from the previous waypoint; "
            "must be < 179 deg (add a waypoint in between)",
        )


def read_waypoint_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """(t, position offsets, quaternions, line numbers) from a CSV; DarcError naming file and line.

    A header row names the columns (any order, see CSV_COLUMNS); blank lines and
    lines starting with '#' are skipped; Windows line endings and a UTF-8
    byte-order mark are accepted. A file is read once per version (its size and
    modification time): a spec's checks and its path share the read.
    """
    try:
        stat = path.stat()
        version: tuple[int, int] | None = (stat.st_size, stat.st_mtime_ns)
    except OSError:
        version = None  # read_text names the problem
    if version is not None and version[0] > MAX_CSV_BYTES:
        raise DarcError(f"{display_path(path)}: the waypoints file is {version[0] / 2**20:,.0f} MB, more than "
                        f"{MAX_CSV_BYTES / 2**20:,.0f} MB ({MAX_WAYPOINTS:,} waypoints)",
                        "thin the waypoints (a spline between fewer of them is as smooth)")
    t, pos, quat, lines = _read_waypoint_csv_cached(path.resolve(), version)
    return t.copy(), pos.copy(), quat.copy(), list(lines)


@lru_cache(maxsize=4)
def _read_waypoint_csv_cached(path: Path, version: tuple[int, int] | None
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, ...]]:
    fix = "fix the CSV"
    text = read_text(path, "waypoints file", "fix 'file' (relative paths are relative to the spec's folder)")
    lines = [
        (n, line)
        for n, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise DarcError(f"{display_path(path)}: empty waypoints file", fix)
    header = [h.strip() for h in next(csv.reader([lines[0][1]]))]
    missing = [c for c in CSV_COLUMNS if c not in header]
    unknown = [c for c in header if c not in CSV_COLUMNS]
    if missing or unknown or len(set(header)) != len(header):
        raise DarcError(
            f"{display_path(path)}: header must name the columns {','.join(CSV_COLUMNS)} once each "
            f"(missing: {missing or 'none'}, unknown: {unknown or 'none'})",
            fix,
        )
    if len(lines) == 1:
        raise DarcError(f"{display_path(path)}: has a header but no waypoints", "add one row per waypoint")
    if len(lines) - 1 > MAX_WAYPOINTS:
        raise DarcError(f"{display_path(path)}: has {len(lines) - 1:,} waypoints, more than {MAX_WAYPOINTS:,}",
                        "thin the waypoints (a spline between fewer of them is as smooth)")
    data = lines[1:]
    table = _parse_rows(path, header, data)
    table = table[:, [header.index(c) for c in CSV_COLUMNS]]
    t, pos, quat = table[:, 0], table[:, 1:4], table[:, 4:8]
    data_lines = tuple(n for n, _ in data)
    try:
        check_waypoints(t, pos, quat, label=lambda i: f"line {data_lines[i]}")
    except SpecValueError as err:
        raise DarcError(f"{display_path(path)}: {err.field} {err}", fix) from None
    for array in (t, pos, quat):
        array.flags.writeable = False  # shared by the cache: callers get copies
    return t, pos, quat, data_lines


def _parse_rows(path: Path, header: list[str], data: list[tuple[int, str]]) -> np.ndarray:
    """The numbers of the data rows (in the header's column order), parsed by NumPy in one pass; a row
    NumPy refuses is parsed again on its own, by :func:`_parse_row`, to name its line and problem."""
    try:
        table = np.loadtxt(io.StringIO("\n".join(line for _, line in data)), delimiter=",", comments=None,
                           quotechar='"', dtype=float, ndmin=2)
    except ValueError as err:
        found = re.search(r"at row (\d+)", str(err))
        first = int(found.group(1)) if found and int(found.group(1)) < len(data) else 0
        for n, line in itertools.chain(data[first:first + 1], data):  # the row NumPy names, else every row
            _parse_row(path, header, n, line)
        raise DarcError(f"{display_path(path)}: is not a table of numbers ({err})", "fix the CSV") from None
    if table.shape[1] != len(header):
        raise DarcError(f"{display_path(path)}: line {data[0][0]} has {table.shape[1]} values, expected {len(header)}",
                        "fix the CSV")
    finite = np.isfinite(table)
    if not finite.all():
        i, j = (int(x) for x in np.argwhere(~finite)[0])
        raise DarcError(f"{display_path(path)}: line {data[i][0]} column '{header[j]}' is not a finite number",
                        "fix the CSV")
    return table


def _parse_row(path: Path, header: list[str], n: int, line: str) -> list[float]:
    """One data row's numbers, or a DarcError naming its line and the cell that is wrong."""
    fix = "fix the CSV"
    cells = next(csv.reader([line]))
    if len(cells) != len(header):
        raise DarcError(f"{display_path(path)}: line {n} has {len(cells)} values, expected {len(header)}", fix)
    values = []
    for column, cell in zip(header, cells, strict=True):
        try:
            values.append(float(cell))
        except ValueError:
            raise DarcError(
                f"{display_path(path)}: line {n} has a non-numeric value {cell.strip()!r} in column '{column}'", fix
            ) from None
    bad = [h for h, v in zip(header, values, strict=True) if not math.isfinite(v)]
    if bad:
        raise DarcError(f"{display_path(path)}: line {n} column '{bad[0]}' is not a finite number", fix)
    return values
