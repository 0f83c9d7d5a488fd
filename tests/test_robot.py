"""Robot library (robots/*.toml): loading, validation and the user's own URDF."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.robot import example_robot_data_share, load_robot, shipped_robot_names
from darc_cli.taskspace import TaskSpaceModel


def test_library_ships_ur5_ur10_and_puma560() -> None:
    """The library holds the three robots of the mission."""
    assert {"ur5", "ur10", "puma560"} <= set(shipped_robot_names())


def test_every_robot_is_six_dof_with_a_good_home(robot) -> None:  # type: ignore[no-untyped-def]
    """Each robot: 6 DOF, home inside limits, well-conditioned, EE frame present, positive limits."""
    assert robot.model.nq == robot.model.nv == 6
    assert np.all(robot.q_home > robot.q_min) and np.all(robot.q_home < robot.q_max)
    assert TaskSpaceModel(robot).singularity(robot.q_home).sigma_min > robot.spec.singular_threshold
    assert robot.model.frames[robot.ee_frame_id].name == robot.ee_frame
    assert np.all(robot.tau_max > 0) and np.all(robot.v_max > 0)
    for bounds in (robot.spec.payload, robot.spec.friction_parameters):
        lo, hi, nom = (np.array(x) for x in (bounds.min, bounds.max, bounds.nominal))
        assert lo.shape == hi.shape == nom.shape and np.all(lo <= nom) and np.all(nom <= hi)


def test_example_robot_data_is_found_at_run_time() -> None:
    """The UR URDFs come from the installed example-robot-data share folder, not a fixed path."""
    share = example_robot_data_share()
    assert (share / "example-robot-data" / "robots" / "ur_description" / "urdf" / "ur5_robot.urdf").is_file()
    assert load_robot("ur5").urdf_path.is_relative_to(share)


def test_user_urdf_with_ee_frame(tmp_path: Path) -> None:
    """--urdf PATH --ee-frame NAME loads any 6-DOF URDF with generated defaults and a usable home."""
    urdf = load_robot("ur10").urdf_path
    robot = load_robot("ur5", urdf=urdf, ee_frame="ee_link")
    assert robot.name == "ur10_robot" and robot.ee_frame == "ee_link"
    assert TaskSpaceModel(robot).singularity(robot.q_home).sigma_min > 0.02


def test_a_copied_ur_urdf_finds_its_package_meshes(tmp_path: Path) -> None:
    """A user URDF with `package://example-robot-data/...` meshes resolves them from the installed package."""
    from darc_cli.recorders.rerun_scene import robot_chunks
    from darc_cli.recorders.rerun_setup import RobotFiles

    copy = tmp_path / "my_ur5.urdf"
    copy.write_text(load_robot("ur5").urdf_path.read_text())
    robot = load_robot("my_ur5", urdf=copy, ee_frame="tool0")
    robot_chunks(RobotFiles.of(robot))  # raises if a mesh does not load


def test_user_urdf_defaults_follow_its_inertia() -> None:
    """The Puma loaded as a bare URDF (no rotor inertia: a light wrist) gets rotational gains, Γ and wrist
    friction scaled down from ur5's, and the closed loop is stable with them (darc, nominal and payload)."""
    from darc_cli.simulation import simulate

    ur5 = load_robot("ur5").spec
    bare = load_robot("bare", urdf=Path("robots/puma560.urdf").resolve(), ee_frame="tool0").spec
    assert all(b < u for b, u in zip(bare.controller.K[3:], ur5.controller.K[3:], strict=True))
    assert all(b < u for b, u in zip(bare.friction.viscous[3:], ur5.friction.viscous[3:], strict=True))  # light wrist
    assert max(bare.payload.gamma) < max(ur5.payload.gamma)
    for scenario in ("nominal", "payload"):
        result = simulate({"urdf": str(Path("robots/puma560.urdf").resolve()), "ee_frame": "tool0", "robot": "bare",
                           "scenario": scenario, "duration": 2.0})
        assert result.trace.completed, result.trace.stop_reason


def test_robot_toml_path_is_accepted(tmp_path: Path) -> None:
    """A robot TOML outside the library loads by path."""
    spec = tmp_path / "myur.toml"
    spec.write_text((Path("robots") / "ur5.toml").resolve().read_text().replace('name = "ur5"', 'name = "myur"'))
    assert load_robot(str(spec)).name == "myur"


def test_payload_limit_and_home_are_validated(tmp_path: Path) -> None:
    """A home pose outside the limits is rejected before anything runs."""
    text = (Path(__file__).parents[1] / "robots" / "ur5.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("home = [0.0, -1.5708, 1.5708", "home = [0.0, -1.5708, 9.0"))
    with pytest.raises(DarcError, match="outside the joint limits"):
        load_robot(str(bad))


# --------------------------------------------------------------------------
# Robot TOMLs and URDFs under bad input: strict types, unphysical values, frames, joint counts
# --------------------------------------------------------------------------


ROOT = Path(__file__).parents[1]
runner = CliRunner()
UR5 = (ROOT / "robots" / "ur5.toml").read_text()
PUMA_URDF = (ROOT / "robots" / "puma560.urdf").read_text()


def _robot_toml(tmp_path: Path, old: str, new: str) -> Path:
    assert old in UR5, old
    path = tmp_path / "bad.toml"
    path.write_text(UR5.replace(old, new, 1))
    return path


def _urdf(tmp_path: Path, text: str, name: str = "arm.urdf") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def _show_urdf(urdf: Path, ee_frame: str = "tool0"):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["robots", "show", "--urdf", str(urdf), "--ee-frame", ee_frame])


# --------------------------------------------------------------------------
# Robot TOML: strict types, finite and physical values
# --------------------------------------------------------------------------

BAD_ROBOT = [
    ("home = [0.0, -1.5708", "home = [nan, -1.5708", "key 'home[0]' must be a finite number"),
    ("home = [0.0, -1.5708", 'home = ["0", -1.5708', "key 'home[0]' must be a number (got '0')"),
    ("armature = [0.5,", "armature = [-0.5,", "key 'armature' must be ≥ 0"),
    ("armature = [0.5,", "armature = [inf,", "key 'armature[0]' must be a finite number"),
    ("K = [400.0,", "K = [-400.0,", "key 'controller.K' must be positive"),
    ("K = [400.0,", "K = [nan,", "key 'controller.K[0]' must be a finite number"),
    ("k_e = 1.0e4", "k_e = true", "key 'controller.k_e' must be a number (got true)"),
    ("viscous = [2.0,", "viscous = [-2.0,", "key 'friction.viscous' must be ≥ 0: negative friction adds energy"),
    ("coulomb = [3.0,", "coulomb = [nan,", "key 'friction.coulomb[0]' must be a finite number"),
    ("payload_limit = 5.0", "payload_limit = nan", "key 'payload_limit' must be a finite number"),
    ("payload_limit = 5.0", "payload_limit = -1", "key 'payload_limit' must be > 0 (got -1)"),
    ("payload_limit = 5.0", "payload_limit = inf", "key 'payload_limit' must be a finite number"),
    ("payload_limit = 5.0", "payload_limit = true", "key 'payload_limit' must be a number (got true)"),
    ("gamma = [40.0,", "gamma = [-40.0,", "gamma[0] = -40: Γ must be ≥ 0"),
    ("gamma = [40.0,", "gamma = [nan,", "key 'payload.gamma[0]' must be a finite number"),
    ("max = [7.5,", "max = [-7.5,", "min[0] = 0 > max[0] = -7.5"),
    ("nominal = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n",
     "nominal = [9.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n", "nominal[0] = 9 is outside [0, 7.5]"),
    ("min = [0.0, -1.0,", "min = [0.0, inf,", "key 'payload.min[1]' must be a finite number"),
    ("v_s = 0.01", "v_s = 0", "key 'friction.v_s' must be > 0"),
    ("limit_margin = 0.05", 'limit_margin = "0.05"', "key 'limit_margin' must be a number"),
    ('ee_frame = "tool0"', 'ee_frame = ""', "key 'ee_frame' must not be empty"),
    ('name = "ur5"', "name = 5", "key 'name' must be a string"),
    ("nominal = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\nmin = [0.0, -1.0, -1.0, -1.0, 0.0, -0.2, 0.0, "
     "-0.2, -0.2, 0.0]\nmax = [7.5, 1.0, 1.0, 1.0, 0.3, 0.2, 0.3, 0.2, 0.2, 0.3]\ngamma = [40.0, 100.0, 100.0, 100.0, "
     "1.0, 1.0, 1.0, 1.0, 1.0, 1.0]", "nominal = [0.0]\nmin = [0.0]\nmax = [7.5]\ngamma = [40.0]",
     "payload needs 10 values per row (got 1)"),
]


@pytest.mark.parametrize(("old", "new", "needle"), BAD_ROBOT)
def test_a_robot_toml_is_typed_strictly_finite_and_physical(tmp_path: Path, old: str, new: str, needle: str) -> None:
    """NaN/inf/negative home, armature, gains, friction, payload limit, Γ and bounds; bools and strings for
    numbers: one line naming the file and the key, from `robots show` and from `simulate -r`."""
    spec = _robot_toml(tmp_path, old, new)
    one_line_error(runner.invoke(app, ["robots", "show", str(spec)]), f"{spec}: ", needle)
    out = tmp_path / "runs"
    one_line_error(runner.invoke(app, ["simulate", "-q", "--out", str(out), "-r", str(spec)]), needle)
    assert not out.exists()


@pytest.mark.parametrize("raw", [b"# caf\xe9\n", b"\xfe\xff\x00n", b'name = "ur5\x9d"\n'])
def test_a_robot_toml_that_is_not_utf8_is_named(tmp_path: Path, raw: bytes) -> None:
    """Latin-1, UTF-16 and stray bytes: '<file> is not UTF-8 text', one line."""
    spec = tmp_path / "bad.toml"
    spec.write_bytes(raw + UR5.encode())
    one_line_error(runner.invoke(app, ["robots", "show", str(spec)]), str(spec), "not UTF-8 text")


def test_a_robot_toml_with_a_bom_is_read(tmp_path: Path) -> None:
    """An editor's UTF-8 byte-order mark is accepted."""
    spec = tmp_path / "ur5bom.toml"
    spec.write_bytes(b"\xef\xbb\xbf" + UR5.encode())
    result = runner.invoke(app, ["robots", "show", str(spec)], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "ur5" in result.output


@pytest.mark.parametrize("args", [["robots", "show", "{d}"], ["simulate", "-q", "-r", "{d}"],
                                  ["robots", "show", "--urdf", "{d}", "--ee-frame", "tool0"]])
def test_a_directory_for_a_robot_file_is_a_directory(tmp_path: Path, args: list[str]) -> None:
    """A robot TOML path or --urdf that is a folder: 'is a directory', not 'does not exist'."""
    folder = tmp_path / "arm.toml"
    folder.mkdir()
    one_line_error(runner.invoke(app, [a.format(d=folder) for a in args]), str(folder), "is a directory")


@pytest.mark.parametrize("args", [["robots", "show", ""], ["simulate", "-q", "-r", ""]])
def test_an_empty_robot_name_is_called_empty(tmp_path: Path, args: list[str]) -> None:
    """`-r ''` is 'empty robot name', not a folder '.' nor an unknown robot."""
    one_line_error(runner.invoke(app, args), "empty robot name")


# --------------------------------------------------------------------------
# URDFs: inertial values, EE frame, joint counts, mass matrix
# --------------------------------------------------------------------------

LINK1 = '<mass value="0"/>\n      <inertia ixx="0" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0"/>'
BAD_INERTIALS = [
    ('<mass value="nan"/>\n      <inertia ixx="0" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0"/>',
     "link 'link1' has mass nan kg"),
    ('<mass value="-2"/>\n      <inertia ixx="0" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0"/>',
     "link 'link1' has mass -2 kg"),
    ('<mass value="inf"/>\n      <inertia ixx="0" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0"/>',
     "link 'link1' has mass inf kg"),
    ('<mass value="1"/>\n      <inertia ixx="0" ixy="0" ixz="0" iyy="nan" iyz="0" izz="0"/>',
     "link 'link1' has inertia iyy = nan"),
    ('<mass value="1"/>\n      <inertia ixx="0" ixy="1" ixz="0" iyy="0.35" iyz="0" izz="0"/>',
     "link 'link1' has an inertia that is not positive semi-definite"),
    ('<mass value="1"/>\n      <inertia ixx="-1" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0"/>',
     "link 'link1' has an inertia that is not positive semi-definite"),
    ('<mass value="heavy"/>\n      <inertia ixx="0" ixy="0" ixz="0" iyy="0.35" iyz="0" izz="0"/>',
     "link 'link1' mass is 'heavy', not a number"),
]


@pytest.mark.parametrize(("inertial", "needle"), BAD_INERTIALS)
def test_a_urdf_with_an_unphysical_link_is_refused_naming_the_link(tmp_path: Path, inertial: str,
                                                                    needle: str) -> None:
    """NaN, negative or infinite mass, NaN inertia, an inertia that is not positive semi-definite."""
    assert LINK1 in PUMA_URDF
    urdf = _urdf(tmp_path, PUMA_URDF.replace(LINK1, inertial, 1))
    one_line_error(_show_urdf(urdf), needle)


def test_a_urdf_where_the_ee_name_is_two_frames_names_the_candidates(tmp_path: Path) -> None:
    """A joint and a link both named tool0: one line naming both candidates, not Pinocchio's filter error."""
    urdf = _urdf(tmp_path, PUMA_URDF.replace('<joint name="tool0_joint"', '<joint name="tool0"', 1))
    one_line_error(_show_urdf(urdf), "EE frame name 'tool0' matches 2 frames", "fixed_joint 'tool0'",
                   "body 'tool0'")


def _joints(text: str, kind: str, *names: str) -> str:
    for name in names:
        text = re.sub(f'<joint name="{name}" type="[a-z]+"', f'<joint name="{name}" type="{kind}"', text)
    return text


@pytest.mark.parametrize(("text", "needles"), [
    (_joints(PUMA_URDF, "continuous", "joint1", "joint4", "joint6"),
     ("9 coordinates (nq) and 6 velocities (nv)", "nq = nv = 6")),
    (_joints(PUMA_URDF, "continuous", "joint1"), ("7 coordinates (nq) and 6 velocities (nv)",)),
    (_joints(PUMA_URDF, "floating", "joint1"), ("12 coordinates (nq) and 11 velocities (nv)",)),
    (_joints(PUMA_URDF, "fixed", "joint6"), ("has 5 actuated DOF", "6 revolute/prismatic joints")),
])
def test_a_urdf_without_six_plain_joints_says_what_it_has(tmp_path: Path, text: str, needles: tuple[str, ...]) -> None:
    """Continuous, floating or missing joints: the message gives nq and nv as they are, not 'has 6 … needs 6'."""
    one_line_error(_show_urdf(_urdf(tmp_path, text)), *needles)


def test_a_urdf_whose_last_joint_moves_nothing_is_refused(tmp_path: Path) -> None:
    """A massless, inertia-free link 6 makes M(q) singular: named, before any division by it."""
    start = PUMA_URDF.index('<link name="link6">')
    end = PUMA_URDF.index("</link>", start)
    link6 = re.sub(r'(mass value|i[xyz]{2})="[^"]*"', r'\1="0"', PUMA_URDF[start:end])
    urdf = _urdf(tmp_path, PUMA_URDF[:start] + link6 + PUMA_URDF[end:])
    one_line_error(_show_urdf(urdf), "mass matrix is singular", "joint6")


# --------------------------------------------------------------------------
# urdfdom writes to fd 2 from C++: only darc's one line may reach the terminal
# --------------------------------------------------------------------------

@pytest.mark.parametrize(("text", "needle"), [
    ("<robot name='x'><link name='a'>", "XML_ERROR"),
    (PUMA_URDF.replace('lower="-2.792526803190927"', 'lower="abc"', 1), "lower value (abc) is not a valid float"),
    (PUMA_URDF.replace('<mass value="0"/>', '<mass value="nan"/>', 1), "has mass nan kg"),
])
@pytest.mark.process
def test_urdfdoms_own_stderr_does_not_precede_darcs_line(tmp_path: Path, text: str, needle: str) -> None:
    """In a real process, stderr holds exactly darc's one line; urdfdom's words are folded into it."""
    urdf = _urdf(tmp_path, text)
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-m", "darc_cli", "robots", "show", "--urdf", str(urdf), "--ee-frame",
                           "tool0"], capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), proc.stderr
    assert needle in lines[0] and "Traceback" not in proc.stderr and ".cpp" not in lines[0]
    assert proc.stdout == ""


def test_a_urdf_that_is_not_utf8_is_named_and_a_bom_is_read(tmp_path: Path) -> None:
    """A Latin-1 byte (no XML encoding declared) is 'not UTF-8 text'; a UTF-8 BOM loads."""
    latin = tmp_path / "latin.urdf"
    latin.write_bytes(PUMA_URDF.encode().replace(b'<robot name="puma560">', b'<robot name="puma\xe9">', 1))
    one_line_error(_show_urdf(latin), "latin.urdf is not UTF-8 text (byte 0xe9")
    bom = tmp_path / "bom.urdf"
    bom.write_bytes(b"\xef\xbb\xbf" + PUMA_URDF.encode())
    assert _show_urdf(bom).exit_code == 0


JOINT1_LIMIT = 'lower="-2.792526803190927" upper="2.792526803190927" effort="97.6" velocity="1.917"'


@pytest.mark.parametrize(("limit", "needle"), [
    ('lower="2.8" upper="-2.8" effort="97.6" velocity="1.917"', "joint1 has lower limit 2.8 ≥ upper limit -2.8"),
    ('lower="-2.8" upper="2.8" effort="0" velocity="1.917"', "joint1 has effort limit 0"),
    ('lower="-2.8" upper="2.8" effort="97.6" velocity="0"', "joint1 has velocity limit 0"),
    ('lower="nan" upper="2.8" effort="97.6" velocity="1.917"', "lower value (nan) is not a valid float"),
])
def test_a_urdf_joint_that_cannot_move_is_refused(tmp_path: Path, limit: str, needle: str) -> None:
    """Crossed position limits, a zero effort or velocity limit, a NaN limit: one line naming the joint."""
    assert JOINT1_LIMIT in PUMA_URDF
    one_line_error(_show_urdf(_urdf(tmp_path, PUMA_URDF.replace(JOINT1_LIMIT, limit, 1))), needle)


# --------------------------------------------------------------------------
# EE frames that task-space control cannot use: one check for --urdf and a robot TOML
# --------------------------------------------------------------------------

BAD_FRAMES = [
    ("base_link", "moves with 0 of the robot's 6 joints"),  # a fixed frame attached to the base
    ("universe", "moves with 0 of the robot's 6 joints"),  # the world frame
    ("link2", "moves with 2 of the robot's 6 joints"),  # a link upstream of joints 3–6
    ("joint5", "moves with 5 of the robot's 6 joints"),
    ("tool", "no frame 'tool' (did you mean 'tool0'?)"),  # a misspelling
]


@pytest.mark.parametrize(("frame", "needle"), BAD_FRAMES)
def test_unusable_ee_frames_of_a_user_urdf_are_one_line_naming_the_flag(tmp_path: Path, frame: str,
                                                                         needle: str) -> None:
    """--urdf FILE --ee-frame F, F a base, world, upstream or misspelled frame: one line naming --ee-frame F."""
    urdf = _urdf(tmp_path, PUMA_URDF)
    for command in (["robots", "show"], ["simulate", "--quiet", "--out", str(tmp_path), "--duration", "0.2"]):
        one_line_error(runner.invoke(app, [*command, "--urdf", str(urdf), "--ee-frame", frame]),
                       f"--ee-frame {frame}:", needle)
    assert [p.name for p in tmp_path.iterdir()] == ["arm.urdf"]  # no run folder


@pytest.mark.parametrize(("frame", "needle"), BAD_FRAMES)
def test_the_same_frames_in_a_robot_toml_get_the_same_check_naming_its_key(tmp_path: Path, frame: str,
                                                                           needle: str) -> None:
    """A robot TOML's ee_frame goes through the same check: the line names the file and its ee_frame key."""
    puma = (ROOT / "robots" / "puma560.toml").read_text()
    urdf = _urdf(tmp_path, PUMA_URDF)
    toml = tmp_path / "mine.toml"
    toml.write_text(re.sub(r'(?m)^urdf = .*$', f'urdf = "{urdf}"', puma).replace('ee_frame = "tool0"',
                                                                                f'ee_frame = "{frame}"'))
    one_line_error(runner.invoke(app, ["robots", "show", str(toml)]), f"{toml}: ee_frame '{frame}'", needle,
                   "set ee_frame in mine.toml")
    one_line_error(runner.invoke(app, ["robots", "show", "puma560", "--ee-frame", frame]), f"--ee-frame {frame}:",
                   needle)


def test_a_frame_whose_jacobian_is_rank_deficient_everywhere_is_refused(tmp_path: Path) -> None:
    """Joints 5 and 6 on one axis: J has rank 5 at every configuration; one line, not a singular-matrix error."""
    old = '<origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>\n    <axis xyz="0 0 1"/>\n    <limit lower="-4.64'
    assert old in PUMA_URDF
    urdf = _urdf(tmp_path, PUMA_URDF.replace(old, old.replace("-1.5707963267948966", "0")))
    one_line_error(runner.invoke(app, ["simulate", "--quiet", "--out", str(tmp_path), "--urdf", str(urdf),
                                       "--ee-frame", "tool0"]), "--ee-frame tool0:", "rank-deficient at every")


def test_a_config_files_ee_frame_is_named_as_its_key(tmp_path: Path) -> None:
    """ee_frame set in a --config file: the line names FILE: ee_frame, not a flag the user never typed."""
    urdf = _urdf(tmp_path, PUMA_URDF)
    config = tmp_path / "c.toml"
    config.write_text(f'urdf = "{urdf}"\nee_frame = "link1"\nduration = 0.2\n')
    one_line_error(runner.invoke(app, ["simulate", "--quiet", "--out", str(tmp_path), "--config", str(config)]),
                   f"{config}: ee_frame = 'link1'", "moves with 1 of the robot's 6 joints", "set ee_frame in c.toml")
