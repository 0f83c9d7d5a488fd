"""`darc trajectories` list / show / check, and one-line errors for bad trajectory input.

The sub-app is invoked directly (``darc_cli.cli`` wires it in as ``darc trajectories``).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from darc_cli.cli.trajectories import trajectories_app
from darc_cli.robot import load_robot
from darc_cli.trajectories import trajectories_dir

runner = CliRunner()
SHIPPED = sorted(p.stem for p in trajectories_dir().glob("*.toml"))


pytestmark = pytest.mark.usefixtures("private_cache")


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(trajectories_app, list(args), terminal_width=200)


def ok(result) -> str:  # type: ignore[no-untyped-def]
    assert result.exit_code == 0, result.output
    assert "Traceback" not in result.output and "error:" not in result.output
    return result.output


def one_line_error(result, *needles: str) -> None:  # type: ignore[no-untyped-def]
    """Exit code 2, a single 'error:' line containing every needle, and no traceback."""
    out = result.output
    assert result.exit_code == 2, out
    assert "Traceback" not in out, out
    assert result.exception is None or isinstance(result.exception, SystemExit), repr(result.exception)
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), out
    for needle in needles:
        assert needle in lines[0], out


# --------------------------------------------------------------------------
# Commands
# --------------------------------------------------------------------------


def test_list_shows_every_shipped_spec() -> None:
    """`darc trajectories` lists every shipped spec with its kind, duration and closedness."""
    out = ok(invoke())
    for name in SHIPPED:
        assert name in out
    for kind in ("circle", "helix", "lissajous", "square", "point-to-point", "waypoints"):
        assert f" {kind} " in out
    assert "14.00" in out and "20.00" in out  # circle, lissajous durations
    assert "puma560: ×0.75" in out


def test_show_prints_duration_length_peaks_and_writes_a_png(tmp_path: Path) -> None:
    """`show circle --png` prints the exact length and cruise speed of 3 turns of r = 0.12 m and saves a real PNG."""
    png = tmp_path / "circle.png"
    out = ok(invoke("show", "circle", "--robot", "ur5", "--png", str(png)))
    assert "14.000 s" in out
    assert f"{3 * 2 * np.pi * 0.12:.4f} m" in out  # path length: whole turns
    assert f"{2 * np.pi * 0.12 / 4.0:.4f} m/s" in out  # cruise speed
    for needle in ("path length", "peak linear speed", "peak angular speed", "peak linear acceleration",
                   "peak angular acceleration", "closed"):
        assert needle in out
    raw = png.read_bytes()
    assert raw[:8] == b"\x89PNG\r\n\x1a\n" and raw[12:16] == b"IHDR" and raw[-8:-4] == b"IEND"
    width, height = struct.unpack(">II", raw[16:24])
    assert width >= 800 and height >= 400 and len(raw) > 30_000
    import matplotlib.image

    image = matplotlib.image.imread(png)
    assert image.shape[:2] == (height, width) and float(np.std(image[..., :3])) > 0.05  # not blank


def test_show_applies_the_robot_scale_and_accepts_a_user_urdf_and_csv(tmp_path: Path) -> None:
    """puma560 gets the spec's 0.75 scale; --urdf/--ee-frame and a CSV path are accepted."""
    out = ok(invoke("show", "circle", "-r", "puma560"))
    assert "×0.75" in out and f"{0.75 * 3 * 2 * np.pi * 0.12:.4f} m" in out
    urdf = load_robot("ur5").urdf_path
    out = ok(invoke("show", "lissajous", "--urdf", str(urdf), "--ee-frame", "tool0"))
    assert "ur5_robot" in out and "20.000 s" in out
    csv = tmp_path / "mine.csv"
    csv.write_text("t,x,y,z,qx,qy,qz,qw\n1.5,0.02,0,0,0,0,0,1\n3,0,0,0,0,0,0,1\n", encoding="utf-8")
    out = ok(invoke("show", str(csv)))
    assert "mine" in out and "3.000 s" in out


def test_check_ok_prints_margins_and_excitation() -> None:
    """`check circle` is OK: min σ_min(J), peak speed fraction, joint-limit room, and a non-exciting verdict."""
    out = ok(invoke("check", "circle", "--robot", "ur5", "--rate", "200", "--parameters", "payload"))
    assert out.startswith("OK: 'circle' is feasible on ur5 at 200 Hz (2800 samples")
    for needle in ("min σ_min(J) =", "peak joint speed:", "% of its limit", "closest approach to a joint limit:",
                   "condition number =", "poorly excited (", "payload.I_xx", "not persistently exciting"):
        assert needle in out, needle


def test_check_lissajous_reports_its_unexcited_inertia(private_cache: Path) -> None:
    """On lissajous payload+friction is only weakly exciting: the inertia combinations are named (docs/design.md §8,
    the old diagonal test called it persistently exciting); the result is cached for the simulation."""
    out = ok(invoke("check", "lissajous", "--rate", "200"))
    assert "22 parameters" in out and "poorly excited (" in out and "payload.I_xx" in out
    assert "barely excited: payload.I_zz" in out and "weakly exciting" in out and "persistently exciting" not in out
    assert len({p.parent for p in private_cache.glob("*/b*.npz")}) == 1  # one reference's folder of blocks


# --------------------------------------------------------------------------
# Bad input: one line, exit code 2
# --------------------------------------------------------------------------

CIRCLE = 'kind = "circle"\nradius = 0.1\nperiod = {period}\nturns = 1\nramp = 0.5\n'
LISSAJOUS = 'kind = "lissajous"\namplitudes = [0.05, 0.05, 0.0]\nfrequencies = [0.2, 0.4, 0.0]\nduration = {duration}\n'
POINTS = 'kind = "waypoints"\n' + "".join(
    f"[[points]]\nt = {{t{i}}}\nposition = [0.0, 0.0, 0.0]\n{{rot{i}}}\n" for i in range(2)
)


def points(t0: float, t1: float, rot0: str = "", rot1: str = "") -> str:
    return POINTS.format(t0=t0, t1=t1, rot0=rot0, rot1=rot1)


CSV_HEADER = "t,x,y,z,qx,qy,qz,qw\n"
BAD_SPECS = {
    "malformed-toml": ("bad.toml", 'kind = "circle\nradius = 0.1\n', ["bad.toml: invalid TOML"]),
    "unknown-kind": ("bad.toml", 'kind = "spiral"\n', ["field 'kind' must be one of"]),
    "typo-field": ("bad.toml", CIRCLE.format(period=4.0) + "raduis = 0.2\n", ["field 'raduis' is not a known field"]),
    "zero-period": ("bad.toml", CIRCLE.format(period=0.0), ["field 'period' must be > 0", "(got 0.0)"]),
    "negative-period": ("bad.toml", CIRCLE.format(period=-4.0), ["field 'period' must be > 0", "(got -4.0)"]),
    "zero-duration": ("bad.toml", LISSAJOUS.format(duration=0.0), ["field 'duration' must be > 0"]),
    "negative-duration": ("bad.toml", LISSAJOUS.format(duration=-3.0), ["field 'duration' must be > 0"]),
    "negative-move-duration": (
        "bad.toml", 'kind = "point-to-point"\n[[moves]]\noffset = [0.1, 0, 0]\nduration = -1.0\n',
        ["field 'moves[0].duration' must be > 0"],
    ),
    "non-monotonic-times": ("bad.toml", points(2.0, 1.0), ["points[1]", "times must increase"]),
    "too-close-times": ("bad.toml", points(1.0, 1.0005), ["points[1]", "at least 1 ms after"]),
    "non-unit-quaternion": (
        "bad.toml", points(1.0, 2.0, rot1="quat = [0.0, 0.0, 0.1, 0.9]"), ["points[1]", "quaternion has norm"],
    ),
    "csv-missing-column": (
        "bad.csv", "t,x,y,z,qx,qy,qz\n1,0,0,0,0,0,0\n", ["bad.csv: header must name the columns", "missing: ['qw']"],
    ),
    "csv-nan": (
        "bad.csv", CSV_HEADER + "1,0,nan,0,0,0,0,1\n2,0,0,0,0,0,0,1\n", ["bad.csv: line 2 column 'y' is not a finite"],
    ),
    "csv-non-unit-quaternion": (
        "bad.csv", CSV_HEADER + "1,0,0,0,0,0,0.5,0.5\n", ["bad.csv: line 2 quaternion has norm 0.707"],
    ),
    "csv-non-monotonic": (
        "bad.csv", CSV_HEADER + "2,0,0,0,0,0,0,1\n1,0,0,0,0,0,0,1\n", ["line 3", "times must increase"],
    ),
}


@pytest.mark.parametrize("command", ["show", "check"])
@pytest.mark.parametrize("case", sorted(BAD_SPECS))
def test_bad_spec_is_one_line(case: str, command: str, tmp_path: Path) -> None:
    """Malformed or invalid specs and CSVs: one 'error:' line naming the file and field, exit code 2."""
    filename, text, needles = BAD_SPECS[case]
    path = tmp_path / filename
    path.write_text(text, encoding="utf-8")
    rate = ["--rate", "100"] if command == "check" else []
    one_line_error(invoke(command, str(path), "--robot", "ur5", *rate), *needles)


@pytest.mark.parametrize("command", ["show", "check"])
def test_unknown_name_lists_the_shipped_ones(command: str) -> None:
    """An unknown trajectory name gets one line listing the shipped names."""
    one_line_error(invoke(command, "figure-nine"), "unknown trajectory 'figure-nine'", "circle", "lissajous")


def test_missing_file_and_wrong_suffix(tmp_path: Path) -> None:
    """A path that does not exist, or is not .toml/.csv, is named."""
    one_line_error(invoke("check", str(tmp_path / "nope.toml")), "no such trajectory file")
    (tmp_path / "spec.txt").write_text("kind = 'circle'\n", encoding="utf-8")
    one_line_error(invoke("show", str(tmp_path / "spec.txt")), "must end in .toml or .csv")


def test_infeasible_reference_on_check_names_time_pose_and_reason(tmp_path: Path) -> None:
    """`check` of a too-fast tool spin: one line with the first bad time, the EE pose and the joint-6 speed."""
    spec = tmp_path / "spin.toml"
    spec.write_text('kind = "point-to-point"\n[[moves]]\nrotvec = [0.0, 0.0, 1.5]\nduration = 0.5\n', encoding="utf-8")
    one_line_error(
        invoke("check", str(spec), "--robot", "ur5", "--rate", "1000"),
        "trajectory 'spin' is infeasible on ur5 at t = 0.127 s",
        "EE at [0.487, 0.109, 0.432] m, rpy [",
        "joint 6 needs",
        "above its limit 3.2 rad/s",
    )


def test_waypoints_too_close_in_time_for_the_joint_limits(tmp_path: Path) -> None:
    """Waypoints valid on their own but too close in time for the robot: `check` refuses them (speed or reach)."""
    spec = tmp_path / "dash.toml"
    spec.write_text(points(0.2, 0.4).replace("position = [0.0, 0.0, 0.0]", "position = [0.0, 0.25, 0.0]", 1),
                    encoding="utf-8")
    ok(invoke("show", str(spec)))  # a valid spec ...
    one_line_error(invoke("check", str(spec), "--rate", "200"), "infeasible on ur5 at t = ", "above its limit")


def test_skipped_robot_and_bad_options(tmp_path: Path) -> None:
    """A spec that skips the robot, --rate ≤ 0, an unknown parameter set, --urdf without --ee-frame, bad --png."""
    spec = tmp_path / "big.toml"
    spec.write_text(CIRCLE.format(period=4.0) + '[robots.ur5]\nskip = "wider than its workspace"\n', encoding="utf-8")
    one_line_error(invoke("check", str(spec)), "not meant for ur5: wider than its workspace")
    one_line_error(invoke("check", "circle", "--rate", "0"), "--rate must be a number > 0 Hz")
    one_line_error(invoke("check", "circle", "--rate=-200"), "--rate must be a number > 0 Hz")
    one_line_error(invoke("check", "circle", "-p", "mass"), "unknown parameter set 'mass'", "payload+friction")
    one_line_error(invoke("show", "circle", "--urdf", str(load_robot("ur5").urdf_path)), "--urdf needs --ee-frame")
    one_line_error(invoke("show", "circle", "--robot", "ur3"), "unknown robot 'ur3'")
    one_line_error(invoke("show", "circle", "--png", str(tmp_path / "no" / "such" / "dir.png")), "does not exist")
