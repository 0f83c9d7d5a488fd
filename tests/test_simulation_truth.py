"""The truth a host plant needs is public and controller-independent; θ̂ reads the same on every
controller; prepare() given another kind of file names the call that takes it."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from darc_cli.config import CONTROLLERS, scenarios_dir
from darc_cli.errors import DarcError
from darc_cli.robot import robots_dir
from darc_cli.simulation import prepare
from darc_cli.trajectories import trajectories_dir

BASE = {"robot": "ur5", "scenario": "payload+disturbance", "duration": 0.2}


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_the_truth_is_the_same_whatever_the_controller_adapts(kind: str) -> None:
    """prep.truth under pd / nonlinear / computed-torque / darc: the same payload θ, friction, wrench, noise."""
    ref = prepare(BASE).truth  # darc adapts payload+friction: theta_true holds them
    got = prepare(BASE | {"controller": {"kind": kind}}).truth
    np.testing.assert_array_equal(got.payload.parameters, ref.payload.parameters)
    np.testing.assert_array_equal(got.friction.viscous, ref.friction.viscous)
    np.testing.assert_array_equal(got.wrench.rows(0, got.steps), ref.wrench.rows(0, ref.steps))
    np.testing.assert_array_equal(got.sensing.noise_rows(0, got.steps), ref.sensing.noise_rows(0, ref.steps))
    np.testing.assert_array_equal(got.armature, prepare(BASE).robot.model.armature)


def test_the_truth_agrees_with_theta_true_and_the_plants_own_profiles() -> None:
    """truth.theta(names) is theta_true's row while attached; wrench, noise and attachment are the plant's rows."""
    prep = prepare(BASE | {"plant": {"payload": {"pick_time": 0.1}}})
    truth = prep.truth
    theta = prep.theta_true
    np.testing.assert_array_equal(truth.theta(prep.parameter_names), theta[-1])
    np.testing.assert_array_equal(truth.attached(0, truth.steps), np.any(theta[:, :10] != 0, axis=1))
    np.testing.assert_array_equal(truth.wrench.rows(0, truth.steps), prep.wrench)
    np.testing.assert_array_equal(truth.sensing.noise_rows(0, truth.steps), prep.sensing.velocity_noise)
    assert not truth.sensing.ideal and truth.sensing.encoder_resolution == 1e-5


def test_the_payloads_frames_convert_to_the_parameters() -> None:
    """The EE-frame CoM and CoM inertia, moved by ee_in_joint, give the joint-frame 10 parameters (Pinocchio order)."""
    pay = prepare(BASE).truth.payload
    body = pin.Inertia(pay.mass, pay.com_in_joint, pay.inertia_matrix_in_joint)
    np.testing.assert_allclose(body.toDynamicParameters(), pay.parameters, rtol=0, atol=1e-15)
    assert pay.inertia_matrix[0, 1] == pay.inertia[3] and pay.inertia_matrix[2, 2] == pay.inertia[2]
    assert pay.ee_frame == "tool0" and pay.joint == "wrist_3_joint"


def test_the_truth_names_delays_lags_elasticity_and_the_coulomb_law() -> None:
    """An unmodelled-dynamics run's truth: the delay in s and periods, the lags, the elastic joints, tanh Coulomb."""
    truth = prepare({"robot": "ur5", "scenario": "unmodelled", "duration": 0.2, "controller": {"kind": "pd"}}).truth
    assert truth.actuators.actuation_delay == 0.002 and truth.actuators.delay_steps == 2
    assert truth.elasticity["enabled"] is True and len(truth.elasticity["stiffness"]) == 6  # type: ignore[arg-type]
    assert truth.sensing.motor_encoder and truth.sensing.velocity_cutoff == 100.0
    assert truth.friction.coulomb_law == "tanh" and truth.friction.v_s > 0


@pytest.mark.parametrize("kind", CONTROLLERS)
def test_every_controller_has_the_same_theta_accessors(kind: str) -> None:
    """theta_hat, theta0, theta_min, theta_max, theta_names, adapting on every controller; (0,) if none estimated."""
    c = prepare(BASE | {"controller": {"kind": kind}}).controller
    n = len(c.theta_names)
    assert c.theta_names == c.parameter_names
    for name in ("theta_hat", "theta0", "theta_min", "theta_max"):
        assert getattr(c, name).shape == (n,), name
    assert n == (0 if kind in ("pd", "computed-torque") else 22)
    assert c.adapting is (kind not in ("pd", "computed-torque", "nonlinear"))


@pytest.mark.parametrize(("path", "kind"), [
    (scenarios_dir() / "payload.toml", "scenario"),
    (robots_dir() / "ur10.toml", "robot"),
    (trajectories_dir() / "circle.toml", "trajectory"),
    (trajectories_dir() / "waypoints-demo.csv", "trajectory"),
])
def test_prepare_given_another_kind_of_file_names_the_call(path: Path, kind: str) -> None:
    """prepare(a scenario / robot / trajectory file) says which it is and the call that takes it, in one line."""
    with pytest.raises(DarcError) as err:
        prepare(str(path))
    text = str(err.value)
    assert "\n" not in text and f'prepare({{"{kind}": "{path}"}})' in text, text
    assert "not a known field" not in text


@pytest.mark.parametrize(("name", "kind"), [("payload", "scenario"), ("ur10", "robot"), ("helix", "trajectory")])
def test_prepare_given_a_shipped_name_names_the_call(name: str, kind: str) -> None:
    """prepare("payload") is a scenario name, not a config file: the line names prepare({"scenario": "payload"})."""
    with pytest.raises(DarcError, match=rf'shipped {kind} name.*prepare\(\{{"{kind}": "{name}"\}}\)'):
        prepare(name)


@pytest.mark.parametrize(("data", "kind"), [
    ({"description": "mine", "plant": {"payload": {"mass": 1.0}}}, "scenario"),
    ({"kind": "circle", "radius": 0.1}, "trajectory"),
    ({"name": "arm", "payload_limit": 5.0}, "robot"),
])
def test_prepare_given_a_dict_of_another_files_keys_names_the_call(data: dict[str, object], kind: str) -> None:
    """A dict with a scenario's / trajectory spec's / robot TOML's keys is refused naming prepare({KIND: PATH})."""
    with pytest.raises(DarcError, match=rf'keys of a {kind} file.*prepare\(\{{"{kind}": PATH\}}\)') as err:
        prepare(data)
    assert "\n" not in str(err.value)


def test_a_file_of_another_kind_given_as_the_scenario_names_its_own_flag(tmp_path: Path) -> None:
    """-s robots/ur10.toml: a robot file, not a scenario; the fix names --robot."""
    with pytest.raises(DarcError, match=r"is a robot file .*not a scenario.*--robot"):
        prepare({"scenario": str(robots_dir() / "ur10.toml")})
