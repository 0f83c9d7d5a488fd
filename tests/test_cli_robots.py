"""`darc robots` and the one-line errors for bad robot input (through the real CLI)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.robot import load_robot

ROOT = Path(__file__).parents[1]
runner = CliRunner()


def one_line_error(result, *needles: str) -> None:  # type: ignore[no-untyped-def]
    """Exit code 2, a single 'error:' line containing every needle, and no traceback."""
    out = result.output
    assert result.exit_code == 2, out
    assert "Traceback" not in out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), out
    for needle in needles:
        assert needle in lines[0], out


def test_robots_lists_the_library() -> None:
    """`darc robots` lists ur5, ur10 and puma560 with DOF and EE frame."""
    result = runner.invoke(app, ["robots"], terminal_width=200)
    assert result.exit_code == 0, result.output
    for name in ("ur5", "ur10", "puma560", "tool0"):
        assert name in result.output


def test_robots_show_prints_joints_limits_and_conditioning() -> None:
    """`darc robots show ur5` prints joints, limits, masses, the home pose and σ_min / cond."""
    result = runner.invoke(app, ["robots", "show", "ur5"], terminal_width=200)
    assert result.exit_code == 0, result.output
    for needle in ("shoulder_pan_joint", "wrist_3_joint", "150.0", "σ_min(J)", "cond(J)", "home"):
        assert needle in result.output


def test_unknown_robot_lists_known_ones() -> None:
    """An unknown robot name gets one line listing the shipped robots."""
    one_line_error(runner.invoke(app, ["robots", "show", "ur3"]), "unknown robot 'ur3'", "ur5", "puma560")


def test_missing_urdf(tmp_path: Path) -> None:
    """A URDF path that does not exist is named."""
    one_line_error(
        runner.invoke(app, ["robots", "show", "--urdf", str(tmp_path / "no.urdf"), "--ee-frame", "x"]),
        "does not exist",
    )


def test_malformed_urdf(tmp_path: Path) -> None:
    """A URDF that is not valid XML is reported, not a parser traceback."""
    bad = tmp_path / "broken.urdf"
    bad.write_text("<robot name='x'><link name='a'>")
    one_line_error(runner.invoke(app, ["robots", "show", "--urdf", str(bad), "--ee-frame", "a"]), "could not be parsed")


def test_missing_ee_frame_lists_frames() -> None:
    """An EE frame the URDF lacks is named, with the frames it does have."""
    urdf = str(load_robot("ur5").urdf_path)
    one_line_error(
        runner.invoke(app, ["robots", "show", "--urdf", urdf, "--ee-frame", "gripper"]),
        "no frame 'gripper'", "tool0", "wrist_3_link",
    )


def test_wrong_dof_is_explained(tmp_path: Path) -> None:
    """A 2-DOF URDF is refused: task-space control needs a square 6×6 Jacobian."""
    urdf = tmp_path / "two.urdf"
    link = (
        "<link name='{0}'><inertial><mass value='1'/>"
        "<inertia ixx='1' iyy='1' izz='1' ixy='0' ixz='0' iyz='0'/></inertial></link>"
    )
    joint = (
        "<joint name='{0}' type='revolute'><parent link='{1}'/><child link='{2}'/><axis xyz='0 0 1'/>"
        "<limit lower='-1' upper='1' effort='1' velocity='1'/></joint>"
    )
    urdf.write_text(
        "<robot name='two'>" + link.format("a") + link.format("b") + link.format("c")
        + joint.format("j1", "a", "b") + joint.format("j2", "b", "c") + "</robot>"
    )
    one_line_error(runner.invoke(app, ["robots", "show", "--urdf", str(urdf), "--ee-frame", "c"]),
                   "2 actuated DOF", "exactly 6")


@pytest.mark.parametrize(
    ("old", "new", "needle"),
    [
        ("home = [0.0, -1.5708, 1.5708", "home = [0.0, -1.5708, 9.0", "outside the joint limits"),
        ("home = [0.0, -1.5708, 1.5708, -1.5708, -1.5708", "home = [0.0, -1.5708, 1.5708, -1.5708, 0.0",
         "singular"),
        ("payload_limit = 5.0", "payload_limt = 5.0",
         "'payload_limt' is not a known field (did you mean 'payload_limit'?)"),
        ("payload_limit = 5.0", 'payload_limit = "five"', "'payload_limit'"),
        ("limit_margin = 0.05", "limit_margin = 0.05\ncolour = 'blue'", "'colour' is not a known field"),
        ('ee_frame = "tool0"', 'ee_frame = "flange"', "no frame 'flange'"),
        ("[controller]", "[controller", "not valid TOML"),
    ],
)
def test_bad_robot_toml(tmp_path: Path, old: str, new: str, needle: str) -> None:
    """Mistyped, unknown, missing fields and bad home poses in a robot TOML get one line, exit 2."""
    text = (ROOT / "robots" / "ur5.toml").read_text()
    assert old in text
    spec = tmp_path / "bad.toml"
    spec.write_text(text.replace(old, new))
    one_line_error(runner.invoke(app, ["robots", "show", str(spec)]), needle)


@pytest.mark.process
def test_installed_entry_point_runs() -> None:
    """The installed `darc` console script lists robots and fails cleanly on a bad name."""
    exe = shutil.which("darc")
    assert exe, "darc is not installed: pip install -e '.[test]'"
    ok = subprocess.run([exe, "robots"], capture_output=True, text=True, timeout=120)
    assert ok.returncode == 0 and "puma560" in ok.stdout, ok.stderr
    bad = subprocess.run([exe, "robots", "show", "kuka"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2
    assert bad.stderr.strip().startswith("error: unknown robot 'kuka'") and "Traceback" not in bad.stderr
