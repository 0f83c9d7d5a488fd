"""Hostile trajectory input: one line and exit code 2, never a traceback or a silent wrong path.

Families tried through the real `darc trajectories show/check` commands: non-finite
and absurd numbers in a spec, non-UTF-8 bytes, byte-order marks and Windows line
endings, malformed waypoint CSVs, directories given as files, and `--png` targets
that cannot be written (nothing but the target is ever replaced, and only on success).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from darc_cli.cli.trajectories import trajectories_app
from darc_cli.errors import DarcError
from darc_cli.trajectories import build_trajectory, load_trajectory_spec, validate_trajectory_spec
from darc_cli.trajectories.generators import square_position
from darc_cli.trajectories.jets import ramp_integral
from tests.fs_helpers import tmpfs

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("private_cache")

P0, R0 = np.array([0.4, 0.1, 0.4]), np.eye(3)
HEADER = "t,x,y,z,qx,qy,qz,qw\n"
GOOD_ROWS = "1,0.02,0,0,0,0,0,1\n2,0,0,0,0,0,0,1\n"


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(trajectories_app, list(args), terminal_width=200)


def one_line_error(result, *needles: str) -> str:  # type: ignore[no-untyped-def]
    """Exit code 2, a single 'error:' line containing every needle, no traceback; returns the line."""
    out = result.output
    assert result.exit_code == 2, out
    assert "Traceback" not in out and "out of reach" not in out, out
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), out
    for needle in needles:
        assert needle in lines[0], out
    return lines[0]


def write(path: Path, text: str | bytes) -> Path:
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text, encoding="utf-8")
    return path


CIRCLE = 'kind = "circle"\nradius = {radius}\nperiod = {period}\nturns = {turns}\nramp = 0.5\n'
HELIX = 'kind = "helix"\nradius = 0.05\nperiod = 2.0\npitch = {pitch}\nramp = 0.5\n'
LISSAJOUS = (
    'kind = "lissajous"\namplitudes = [0.05, {amp}, 0.0]\nfrequencies = [0.2, {freq}, 0.0]\n'
    "phases = [0.0, {phase}, 0.0]\nduration = {duration}\nramp = 1.0\n"
)
SQUARE = 'kind = "square"\nside = {side}\nperiod = 4.0\nlaps = {laps}\n'
MOVE = (
    'kind = "point-to-point"\n[[moves]]\noffset = [0.0, 0.0, {z}]\nrotvec = [0.0, 0.0, {rz}]\n'
    "duration = {d}\ndwell = {dwell}\n"
)
POINT = 'kind = "waypoints"\n[[points]]\nt = {t}\nposition = [{x}, 0.0, 0.0]\n{rot}\n'


def circle(radius: str = "0.05", period: str = "2.0", turns: str = "1") -> str:
    return CIRCLE.format(radius=radius, period=period, turns=turns)


def lissajous(amp: str = "0.05", freq: str = "0.4", phase: str = "0.0", duration: str = "5.0") -> str:
    return LISSAJOUS.format(amp=amp, freq=freq, phase=phase, duration=duration)


def move(z: str = "0.05", rz: str = "0.0", d: str = "1.0", dwell: str = "0.0") -> str:
    return MOVE.format(z=z, rz=rz, d=d, dwell=dwell)


def point(t: str = "1.0", x: str = "0.02", rot: str = "") -> str:
    return POINT.format(t=t, x=x, rot=rot)


# --------------------------------------------------------------------------
# NaN / inf anywhere: the field is named, never "out of reach"
# --------------------------------------------------------------------------

NON_FINITE = {
    "radius-nan": (circle(radius="nan"), "radius is nan"),
    "period-inf": (circle(period="inf"), "period is inf"),
    "turns-nan": (circle(turns="nan"), "turns is nan"),
    "pitch-nan": (HELIX.format(pitch="nan"), "pitch is nan"),
    "plane-inf": (circle() + "plane = [inf, 0.0, 1.0]\n", "plane[0] is inf"),
    "center-nan": (circle() + "center_direction = [-1.0, nan, 0.0]\n", "center_direction[1] is nan"),
    "amplitude-nan": (lissajous(amp="nan"), "amplitudes[1] is nan"),
    "frequency-inf": (lissajous(freq="inf"), "frequencies[1] is inf"),
    "phase-minus-inf": (lissajous(phase="-inf"), "phases[1] is -inf"),
    "duration-nan": (lissajous(duration="nan"), "duration is nan"),
    "side-nan": (SQUARE.format(side="nan", laps=1), "side is nan"),
    "offset-nan": (move(z="nan"), "moves[0].offset[2] is nan"),
    "rotvec-inf": (move(rz="inf"), "moves[0].rotvec[2] is inf"),
    "dwell-inf": (move(dwell="inf"), "moves[0].dwell is inf"),
    "waypoint-time-nan": (point(t="nan"), "points[0].t is nan"),
    "waypoint-position-nan": (point(x="nan"), "points[0].position[0] is nan"),
    "waypoint-quat-nan": (point(rot="quat = [0.0, 0.0, nan, 1.0]"), "points[0].quat[2] is nan"),
    "scale-nan": (circle() + "[robots.ur5]\nscale = nan\n", "robots.ur5.scale is nan"),
}


@pytest.mark.parametrize("command", ["show", "check"])
@pytest.mark.parametrize("case", sorted(NON_FINITE))
def test_a_non_finite_number_anywhere_in_a_spec_names_its_field(case: str, command: str, tmp_path: Path) -> None:
    """NaN or ±inf in any field: "<file>: <field> is nan; give a finite number", for show and check alike."""
    text, needle = NON_FINITE[case]
    path = write(tmp_path / "spec.toml", text)
    line = one_line_error(invoke(command, str(path)), f"spec.toml: {needle}")
    assert line.endswith("give a finite number")


def test_a_non_finite_csv_cell_names_its_line_and_column(tmp_path: Path) -> None:
    """inf or NaN in a waypoint CSV: the file, the line and the column."""
    for cell, column in (("inf", "x"), ("-inf", "qz"), ("nan", "t")):
        row = {"t": "1", "x": "0.02", "qz": "0"} | {column: cell}
        path = write(tmp_path / "w.csv", HEADER + f"{row['t']},{row['x']},0,0,0,0,{row['qz']},1\n")
        one_line_error(invoke("show", str(path)), f"w.csv: line 2 column '{column}' is not a finite number")


# --------------------------------------------------------------------------
# Absurd magnitudes: refused by field before any arithmetic can overflow
# --------------------------------------------------------------------------

ABSURD = {
    "radius-1e300": (circle(radius="1e300"), "field 'radius' is 1e+300 m; must be at most 1000 m"),
    "radius-1e400-is-inf": (circle(radius="1e400"), "radius is inf"),
    "period-1e300": (circle(period="1e300"), "field 'period' is 1e+300 s; must be at most 1e+06 s"),
    "period-1e-300": (circle(period="1e-300"), "field 'period' is 1e-300 s; must be at least 1e-09 s"),
    "turns-1e300": (circle(turns="1e300"), "field 'turns' is 1e+300"),
    "turns-times-period": (circle(turns="900000", period="2.0"), "the path lasts 1.8e+06 s in total"),
    "pitch-minus-1e300": (HELIX.format(pitch="-1e300"), "field 'pitch' is -1e+300 m; must be at most 1000 m"),
    "amplitude-1e300": (lissajous(amp="1e300"), "field 'amplitudes[1]' is 1e+300 m"),
    "frequency-1e300": (lissajous(freq="1e300"), "field 'frequencies[1]' is 1e+300 Hz"),
    "phase-1e300": (lissajous(phase="1e300"), "field 'phases[1]' is 1e+300 rad"),
    "duration-1e300": (lissajous(duration="1e300"), "field 'duration' is 1e+300 s"),
    "duration-1e-300": (move(d="1e-300"), "field 'moves[0].duration' is 1e-300 s; must be at least 1e-09 s"),
    "side-1e300": (SQUARE.format(side="1e300", laps=1), "field 'side' is 1e+300 m"),
    "laps-1e12": (SQUARE.format(side="0.1", laps=10**12), "field 'laps'"),
    "offset-minus-1e300": (move(z="-1e300"), "field 'moves[0].offset[2]' is -1e+300 m"),
    "rotvec-1e300": (move(rz="1e300"), "field 'moves[0].rotvec[2]' is 1e+300 rad"),
    "dwell-1e300": (move(dwell="1e300"), "field 'moves[0].dwell' is 1e+300 s"),
    "waypoint-time-1e300": (point(t="1e300"), "field 'points[0].t' is 1e+300 s; must be at most 1e+06 s"),
    "waypoint-position-1e300": (point(x="1e300"), "field 'points[0].position[0]' is 1e+300 m"),
    "scale-1e300": (circle() + "[robots.ur5]\nscale = 1e300\n", "field 'robots.ur5.scale' is 1e+300"),
}


@pytest.mark.parametrize("command", ["show", "check"])
@pytest.mark.parametrize("case", sorted(ABSURD))
def test_an_absurd_magnitude_is_refused_by_field(case: str, command: str, tmp_path: Path) -> None:
    """1e300 lengths and times, 1e-300 durations, 10¹² laps: one line naming the field, no overflow."""
    text, needle = ABSURD[case]
    path = write(tmp_path / "spec.toml", text)
    one_line_error(invoke(command, str(path)), "spec.toml: ", needle)


ZERO_OR_NEGATIVE = {
    "period-zero": (circle(period="0.0"), "field 'period' must be > 0"),
    "period-negative": (circle(period="-2.0"), "field 'period' must be > 0"),
    "radius-negative": (circle(radius="-0.1"), "field 'radius' must be > 0"),
    "ramp-zero": (circle().replace("ramp = 0.5", "ramp = 0.0"), "field 'ramp' must be > 0"),
    "duration-zero": (move(d="0.0"), "field 'moves[0].duration' must be > 0"),
    "dwell-negative": (move(dwell="-1.0"), "field 'moves[0].dwell' must be >= 0"),
    "blend-negative": (SQUARE.format(side="0.1", laps=1) + "blend = -0.1\n", "field 'blend' must be > 0"),
    "laps-zero": (SQUARE.format(side="0.1", laps=0), "field 'laps' must be > 0"),
    "frequency-negative": (lissajous(freq="-0.4"), "field 'frequencies[1]' must be >= 0"),
    "waypoint-time-negative": (point(t="-1.0"), "field 'points[0].t' must be >= 0"),
}


@pytest.mark.parametrize("case", sorted(ZERO_OR_NEGATIVE))
def test_zero_or_negative_periods_and_durations_name_the_field(case: str, tmp_path: Path) -> None:
    """Zero or negative times, sizes and counts: one line naming the field and the bound."""
    text, needle = ZERO_OR_NEGATIVE[case]
    one_line_error(invoke("check", str(write(tmp_path / "spec.toml", text))), needle)


@pytest.mark.parametrize("rate", ["nan", "inf", "-inf", "0", "-1000", "1e-300", "1e300", "60"])
@pytest.mark.parametrize("command", ["show", "check"])
def test_an_absurd_control_rate_is_one_line(command: str, rate: str) -> None:
    """--rate NaN, ±inf, 0, negative, 1e-300, 1e300 or off the nanosecond grid: one line, exit 2, promptly."""
    line = one_line_error(invoke(command, "circle", f"--rate={rate}"))
    assert "rate" in line


def test_long_paths_are_refused_before_their_samples_are_allocated(tmp_path: Path) -> None:
    """A path of 1e6 s at 1 kHz would need ~10⁹ samples: refused by its memory need, not a MemoryError."""
    path = write(tmp_path / "long.toml", move(dwell="999000.0"))
    for command in ("show", "check"):
        one_line_error(invoke(command, str(path)), "GiB", "more than half of this machine's")


def test_the_square_path_is_linear_in_memory_and_equals_the_sum_of_its_blends() -> None:
    """The corner sum is O(N): a 3-lap square equals Σ_j I(t − t_j) ΔV_j; 10⁵ laps sample without a dense matrix."""
    spec = validate_trajectory_spec({"kind": "square", "name": "s", "side": 0.1, "period": 4.0, "laps": 3})
    traj = build_trajectory(spec, P0, R0)
    keywords = traj.position.keywords  # type: ignore[attr-defined]
    corners, velocities, half = keywords["corners"], keywords["velocities"], keywords["half"]
    t = np.linspace(0.0, traj.duration, 4001)
    dense = ramp_integral(t[:, None] - corners[None, :], half)
    kinks = np.diff(velocities, axis=0)
    fast = square_position(t, p0=P0, corners=corners, velocities=velocities, half=half)
    np.testing.assert_allclose(fast.x, P0 + dense.x @ kinks, atol=1e-14)
    np.testing.assert_allclose(fast.d1, dense.d1 @ kinks, atol=1e-14)
    np.testing.assert_allclose(fast.d2, dense.d2 @ kinks, atol=1e-12)
    many = validate_trajectory_spec({"kind": "square", "name": "s", "side": 0.1, "period": 8.0, "laps": 100_000})
    traj = build_trajectory(many, P0, R0)
    end = traj.sample(np.linspace(traj.duration - 8.0, traj.duration, 200_001))  # one 200k × 400k matrix: 640 GB
    np.testing.assert_allclose(end.p[-1], P0, atol=1e-9)  # whole laps end at home


# --------------------------------------------------------------------------
# Encodings, line endings and malformed CSVs
# --------------------------------------------------------------------------


def test_non_utf8_bytes_in_a_spec_or_csv_name_the_file(tmp_path: Path) -> None:
    """Latin-1 or random bytes in a TOML, a CSV, or the CSV a TOML points at: "<file>: is not UTF-8 text"."""
    toml = write(tmp_path / "latin.toml", circle().encode() + b'description = "caf\xe9"\n')
    one_line_error(invoke("show", str(toml)), "latin.toml: is not UTF-8 text (byte 0xe9 on line 6)", "UTF-8")
    csv = write(tmp_path / "bin.csv", HEADER.encode() + b"1,0.02,0,0,0,0,0,1\n\xff\xfe\x00garbage\n")
    one_line_error(invoke("check", str(csv)), "bin.csv: is not UTF-8 text (byte 0xff on line 3)")
    (tmp_path / "data").mkdir()
    write(tmp_path / "data" / "w.csv", b"# \x80\n" + HEADER.encode() + GOOD_ROWS.encode())
    spec = write(tmp_path / "uses.toml", 'kind = "waypoints"\nfile = "data/w.csv"\n')
    one_line_error(invoke("show", str(spec)), "w.csv: is not UTF-8 text (byte 0x80 on line 1)")


def test_a_byte_order_mark_and_windows_line_endings_are_accepted(tmp_path: Path) -> None:
    """A UTF-8 BOM (CSV and TOML) and CRLF line endings read exactly like the plain file."""
    plain_csv = write(tmp_path / "plain.csv", HEADER + GOOD_ROWS)
    reference = build_trajectory(load_trajectory_spec(plain_csv), P0, R0).sample(np.linspace(0, 2, 41)).p
    variants = {
        "bom.csv": b"\xef\xbb\xbf" + (HEADER + GOOD_ROWS).encode(),
        "crlf.csv": (HEADER + GOOD_ROWS).replace("\n", "\r\n").encode(),
        "both.csv": b"\xef\xbb\xbf" + (HEADER + GOOD_ROWS).replace("\n", "\r\n").encode(),
    }
    for name, raw in variants.items():
        spec = load_trajectory_spec(write(tmp_path / name, raw))
        np.testing.assert_array_equal(build_trajectory(spec, P0, R0).sample(np.linspace(0, 2, 41)).p, reference)
    toml = write(tmp_path / "bom.toml", b"\xef\xbb\xbf" + circle().replace("\n", "\r\n").encode())
    out = invoke("show", str(toml))
    assert out.exit_code == 0 and "Traceback" not in out.output, out.output
    assert load_trajectory_spec(toml).radius == 0.05  # type: ignore[union-attr]


BAD_CSVS = {
    "empty-file": ("", "w.csv: empty waypoints file"),
    "blank-lines-only": ("\n\r\n  \n", "w.csv: empty waypoints file"),
    "header-only": (HEADER, "w.csv: has a header but no waypoints"),
    "header-only-crlf": (HEADER.replace("\n", "\r\n"), "w.csv: has a header but no waypoints"),
    "too-few-columns": (HEADER + "1,0.02,0,0,0,0,1\n", "w.csv: line 2 has 7 values, expected 8"),
    "too-many-columns": (HEADER + "1,0.02,0,0,0,0,0,1,5\n", "w.csv: line 2 has 9 values, expected 8"),
    "trailing-comma": (HEADER + "1,0.02,0,0,0,0,0,1,\n", "w.csv: line 2 has 9 values, expected 8"),
    "non-numeric": (
        HEADER + "1,0.02,0,0,0,0,0,1\n2,abc,0,0,0,0,0,1\n", "line 3 has a non-numeric value 'abc' in column 'x'"
    ),
    "empty-cell": (HEADER + "1,,0,0,0,0,0,1\n", "line 2 has a non-numeric value '' in column 'x'"),
    "decreasing-times": (HEADER + "2,0.02,0,0,0,0,0,1\n1,0,0,0,0,0,0,1\n", "line 3 time 1 s", "times must increase"),
    "duplicate-times": (HEADER + "1,0.02,0,0,0,0,0,1\n1,0,0,0,0,0,0,1\n", "line 3 time 1 s", "times must increase"),
    "time-1e300": (HEADER + "1e300,0.02,0,0,0,0,0,1\n", "line 2 time 1e+300 s must be at most 1e+06 s"),
    "position-1e300": (HEADER + "1,1e300,0,0,0,0,0,1\n", "line 2 position 1e+300 m must be at most 1000 m"),
    "nul-byte": (HEADER + "1,0.02\x00,0,0,0,0,0,1\n", "line 2 has a non-numeric value '0.02\\x00' in column 'x'"),
    "missing-column": ("t,x,y,z,qx,qy,qw\n1,0,0,0,0,0,1\n", "header must name the columns", "missing: ['qz']"),
}


@pytest.mark.parametrize("case", sorted(BAD_CSVS))
def test_a_malformed_waypoint_csv_is_one_line_naming_file_and_line(case: str, tmp_path: Path) -> None:
    """Empty, header-only, wrong column counts, non-numeric cells, unordered or duplicate times: one line."""
    text, *needles = BAD_CSVS[case]
    path = write(tmp_path / "w.csv", text)
    for command in ("show", "check"):
        one_line_error(invoke(command, str(path)), *needles)


def test_a_directory_is_a_directory_not_a_missing_file(tmp_path: Path) -> None:
    """A folder given as the trajectory (.toml or .csv) or as a spec's `file` is "is a directory"."""
    for name in ("folder.toml", "folder.csv"):
        (tmp_path / name).mkdir()
        one_line_error(invoke("show", str(tmp_path / name)), f"{name}: is a directory", "not a trajectory file")
    spec = write(tmp_path / "uses.toml", 'kind = "waypoints"\nfile = "folder.csv"\n')
    one_line_error(invoke("check", str(spec)), "folder.csv: is a directory, not a waypoints file")
    one_line_error(invoke("check", str(tmp_path / "absent.toml")), "absent.toml: no such trajectory file")


def test_an_empty_name_or_a_nul_in_a_path_is_one_line(tmp_path: Path) -> None:
    """'' and '  ' are "empty", not an unknown name; a NUL in a spec's `file` is named, not a ValueError."""
    for name in ("", "   "):
        one_line_error(invoke("show", name), "the trajectory name is empty")
    spec = write(tmp_path / "nul.toml", 'kind = "waypoints"\nfile = "a\\u0000.csv"\n')
    one_line_error(invoke("check", str(spec)), "nul.toml: field 'file' contains a NUL character")


@pytest.mark.skipif(not Path("/dev/null").exists(), reason="needs /dev/null")
def test_a_device_as_the_waypoints_file_is_refused_without_reading_it(tmp_path: Path) -> None:
    """A spec whose `file` is a device is refused as "not a regular file" (it could block or never end)."""
    spec = write(tmp_path / "dev.toml", 'kind = "waypoints"\nfile = "/dev/zero"\n')
    one_line_error(invoke("show", str(spec)), "/dev/zero: is not a regular file")


# --------------------------------------------------------------------------
# show --png: one line when it cannot be written; only the target is ever replaced
# --------------------------------------------------------------------------


def test_png_to_empty_a_directory_a_device_or_a_missing_folder_is_one_line(tmp_path: Path) -> None:
    """--png '', a folder, /dev/null, a missing folder, a file used as a folder: one line, nothing written."""
    one_line_error(invoke("show", "circle", "--png", ""), "--png is empty")
    one_line_error(invoke("show", "circle", "--png", "   "), "--png is empty")
    one_line_error(invoke("show", "circle", "--png", str(tmp_path)), "is a directory")
    one_line_error(invoke("show", "circle", "--png", "/dev/null"), "--png /dev/null is not a regular file")
    assert Path("/dev/null").is_char_device()
    one_line_error(invoke("show", "circle", "--png", str(tmp_path / "no" / "x.png")), "does not exist")
    blocker = write(tmp_path / "blocker", "keep me")
    one_line_error(invoke("show", "circle", "--png", str(blocker / "x.png")), "is not a folder")
    assert blocker.read_text(encoding="utf-8") == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["blocker"]


def test_png_never_writes_over_a_run_folder_s_own_files(tmp_path: Path) -> None:
    """--png RUN/run.mcap (or summary.json, config.toml) is refused; the run's bytes are unchanged."""
    run = tmp_path / "run"
    run.mkdir()
    files = {"run.mcap": b"\x89MCAP0\r\n source of truth", "summary.json": b"{}", "config.toml": b"rate = 1000.0\n"}
    for name, raw in files.items():
        (run / name).write_bytes(raw)
    for name in files:
        one_line_error(invoke("show", "circle", "--png", str(run / name)), f"is {name} of run folder")
    assert {p.name: p.read_bytes() for p in run.iterdir()} == files


def test_png_never_replaces_the_spec_or_csv_it_draws(tmp_path: Path) -> None:
    """--png naming the spec being shown, or the CSV it reads, is refused; both keep their bytes."""
    csv = write(tmp_path / "w.csv", HEADER + GOOD_ROWS)
    spec = write(tmp_path / "w.toml", 'kind = "waypoints"\nfile = "w.csv"\n')
    one_line_error(invoke("show", str(spec), "--png", str(spec)), "is the trajectory file")
    one_line_error(invoke("show", str(spec), "--png", str(csv)), "is the trajectory file")
    one_line_error(invoke("show", str(csv), "--png", str(csv)), "is the trajectory file")
    assert csv.read_text(encoding="utf-8") == HEADER + GOOD_ROWS
    assert spec.read_text(encoding="utf-8") == 'kind = "waypoints"\nfile = "w.csv"\n'


def test_png_to_a_read_only_place_is_one_line() -> None:
    """--png into a read-only file system (/proc) fails with one line, even for root."""
    if not Path("/proc/self").exists():
        pytest.skip("needs /proc")
    one_line_error(invoke("show", "circle", "--png", "/proc/darc-figure.png"), "cannot save the figure in /proc")


@pytest.mark.skipif(os.geteuid() == 0 if hasattr(os, "geteuid") else True, reason="root may write anywhere")
def test_png_into_a_folder_without_write_permission_is_one_line(tmp_path: Path) -> None:
    """A folder the user cannot write: one line, and the folder's files are untouched."""
    folder = tmp_path / "ro"
    folder.mkdir()
    write(folder / "old.png", b"old bytes")
    folder.chmod(0o555)
    try:
        one_line_error(invoke("show", "circle", "--png", str(folder / "old.png")), "cannot save the figure")
        assert (folder / "old.png").read_bytes() == b"old bytes"
    finally:
        folder.chmod(0o755)


def test_png_replaces_only_its_target_and_leaves_no_temporary_file(tmp_path: Path) -> None:
    """On success the target's old bytes are replaced by a PNG; neighbours and their bytes are untouched."""
    target = write(tmp_path / "figure.png", b"an older figure")
    neighbour = write(tmp_path / "notes.txt", "mine")
    result = invoke("show", "circle", "--png", str(target))
    assert result.exit_code == 0, result.output
    assert target.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert neighbour.read_text(encoding="utf-8") == "mine"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["figure.png", "notes.txt"]


def test_png_on_a_full_disk_keeps_the_old_target_and_cleans_up(tmp_path: Path) -> None:
    """A real full file system (a 64 kB tmpfs): one line, the old target's bytes survive, no temporary file left."""
    with tmpfs(tmp_path / "disk", "64k") as disk:
        old = os.urandom(8192)
        write(disk / "figure.png", old)
        filler = disk / "filler"
        with filler.open("wb", buffering=0) as out:  # fill what is left: a figure (~60 kB) cannot fit
            try:
                while True:
                    out.write(b"\0" * 1024)
            except OSError:
                pass
        filler_size = filler.stat().st_size
        one_line_error(invoke("show", "circle", "--png", str(disk / "figure.png")), "cannot save the figure",
                       "No space left on device")
        assert (disk / "figure.png").read_bytes() == old
        assert filler.stat().st_size == filler_size
        assert sorted(p.name for p in disk.iterdir()) == ["figure.png", "filler"]


@pytest.mark.process
def test_show_refusal_in_a_real_process_is_one_stderr_line(tmp_path: Path) -> None:
    """`python -m darc_cli trajectories show` with a NaN radius: exit 2, one stderr line, empty stdout."""
    spec = write(tmp_path / "circle.toml", circle(radius="nan"))
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.run([sys.executable, "-m", "darc_cli", "trajectories", "show", str(spec)],
                          capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stdout == "" and "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].endswith("circle.toml: radius is nan; give a finite number"), proc.stderr


def test_the_library_raises_darc_error_for_absurd_specs_too() -> None:
    """validate_trajectory_spec refuses the same values for callers that skip the CLI."""
    with pytest.raises(DarcError, match="radius is nan; give a finite number"):
        validate_trajectory_spec({"kind": "circle", "name": "c", "radius": float("nan"), "period": 2.0})
    with pytest.raises(DarcError, match="field 'laps'"):
        validate_trajectory_spec({"kind": "square", "name": "s", "side": 0.1, "period": 4.0, "laps": 10**30})
