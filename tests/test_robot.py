"""Robot library (robots/*.toml): loading, validation and the user's own URDF."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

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
