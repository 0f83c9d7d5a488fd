"""MuJoCo as a second plant engine (docs/design.md §9): the same URDF and truth, cross-checked against Pinocchio."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from sims import run
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.plants.truth import true_parameters
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.simulation import prepare, simulate

runner = CliRunner()

#: payload and friction, a sine EE wrench on every axis: every term both engines model
CROSS = {"scenario": "payload", "duration": 10.0,
         "disturbance": {"kind": "sine", "wrench": [5.0, -3.0, 4.0, 0.3, 0.2, -0.1], "frequency": 0.7}}


@pytest.mark.parametrize("robot", ["ur5", "ur10"])
def test_tanh_friction_run_agrees_with_pinocchio_to_a_micro_radian(robot: str) -> None:
    """Same darc run, both engines, tanh Coulomb friction: every joint within 1e-6 rad over 10 s."""
    pin_run = run(robot=robot, **CROSS)
    mj_run = run(robot=robot, **CROSS, plant={"engine": "mujoco", "mujoco": {"coulomb": "tanh"}})
    assert pin_run.completed and mj_run.completed
    assert mj_run.trace.steps_done == 10_000
    assert np.abs(mj_run.trace.q - pin_run.trace.q).max() < 1e-6
    assert np.abs(mj_run.trace.v - pin_run.trace.v).max() < 1e-5


@pytest.mark.parametrize("robot", ["ur5", "ur10"])
def test_native_frictionloss_rms_within_five_percent(robot: str) -> None:
    """MuJoCo's constraint-based dry friction (the default) tracks within 5 % of the tanh-law position RMS."""
    pin_run = run(robot=robot, **CROSS)
    mj_run = run(robot=robot, **CROSS, plant={"engine": "mujoco"})
    assert mj_run.config.plant.mujoco.coulomb == "frictionloss"
    ratio = mj_run.metrics.position_rms_mm / pin_run.metrics.position_rms_mm
    assert 0.95 < ratio < 1.05, ratio


def test_payload_read_back_from_mujoco_equals_theta_true() -> None:
    """The 10 inertial parameters of MuJoCo's payload body, in the last joint's frame, are θ_true's."""
    prep = prepare({"robot": "ur5", "scenario": "convergence", "duration": 0.5, "plant": {"engine": "mujoco"},
                    "controller": {"parameters": "payload"}})
    theta = true_parameters(prep.robot, prep.config, prep.parameter_names, 1)[0]
    assert np.any(theta[4:])  # an off-centre load with its own inertia: every entry is exercised
    np.testing.assert_allclose(prep.plant.payload_parameters(), theta, rtol=0, atol=1e-14)  # type: ignore[attr-defined]


def test_pick_place_and_link_scale_agree_with_pinocchio() -> None:
    """A mid-run pick and place and scaled link inertias: the engines agree (tanh friction) to 1e-6 rad."""
    cfg = {"robot": "ur5", "scenario": "payload-change", "duration": 9.0, "controller": {"kind": "nonlinear"},
           "plant": {"link_scale": [1.1, 0.9, 1.2, 0.8, 1.05, 0.95]}}
    pin_run = run(**cfg)
    mj_run = run(**{**cfg, "plant": {**cfg["plant"], "engine": "mujoco", "mujoco": {"coulomb": "tanh"}}})
    assert np.abs(mj_run.trace.q - pin_run.trace.q).max() < 1e-6


def test_ee_pose_is_mujocos_kinematics_of_the_state() -> None:
    """With sensor noise the trace's pose is the MuJoCo plant's own FK, equal to Pinocchio's of the same q."""
    result = run(robot="ur5", scenario="disturbance", duration=0.5, plant={"engine": "mujoco"})
    model, data, fid = result.robot.model, result.robot.model.createData(), result.robot.ee_frame_id
    import pinocchio as pin

    for k in (0, 250, 499):
        pin.framesForwardKinematics(model, data, result.trace.q[k])
        np.testing.assert_allclose(result.trace.p[k], data.oMf[fid].translation, atol=1e-12)
        np.testing.assert_allclose(result.trace.R[k], data.oMf[fid].rotation, atol=1e-12)


@pytest.mark.process
def test_simulate_plant_mujoco_records_and_compares(tmp_path: Path) -> None:
    """`darc simulate --plant mujoco`: engine in config and run id, MCAP readable, compare works unchanged."""
    args = ["simulate", "--quiet", "--out", str(tmp_path), "-s", "payload", "--duration", "0.5", "--no-rrd"]
    assert runner.invoke(app, args).exit_code == 0
    result = runner.invoke(app, [*args, "--plant", "mujoco"])
    assert result.exit_code == 0, result.output
    folders = sorted(tmp_path.iterdir(), key=lambda p: p.name.endswith("-mujoco"))
    pin_dir, mj_dir = folders
    assert mj_dir.name.endswith("-payload-mujoco") and not pin_dir.name.endswith("-mujoco")
    assert 'engine = "mujoco"' in (mj_dir / "config.toml").read_text()
    assert read_mcap(mj_dir / "run.mcap").arrays["q"].shape == (500, 6)
    summary = json.loads((mj_dir / "summary.json").read_text())
    assert summary["status"] == "complete"
    cmp = runner.invoke(app, ["compare", str(pin_dir), str(mj_dir), "--check"], terminal_width=250)
    assert cmp.exit_code == 1, cmp.output  # compare's regression check: two engines are not bit-identical
    assert "plant.engine" in cmp.output and "position_rms_mm" in cmp.output
    again = runner.invoke(app, ["simulate", "--quiet", "--out", str(tmp_path / "again"), "--no-rrd",
                                "--config", str(mj_dir / "config.toml")])
    assert again.exit_code == 0, again.output


@pytest.mark.process
def test_a_urdf_mujoco_cannot_load_is_one_line(tmp_path: Path) -> None:
    """A URDF Pinocchio accepts but MuJoCo rejects (an inertia no rigid body has): MuJoCo's reason, exit 2."""
    robot = prepare({"robot": "ur5", "duration": 0.5}).robot
    text = robot.urdf_path.read_text()
    head, tail = text.split('<link name="wrist_3_link">', 1)
    tail = tail.replace('ixx="0.0171364731454"', 'ixx="0.9"', 1)  # violates I_xx ≤ I_yy + I_zz
    urdf = tmp_path / "bad_ur5.urdf"
    urdf.write_text(head + '<link name="wrist_3_link">' + tail)
    out = tmp_path / "runs"
    result = runner.invoke(app, ["simulate", "--quiet", "--out", str(out), "--urdf", str(urdf), "--ee-frame",
                                 "tool0", "--plant", "mujoco", "--duration", "0.5"], terminal_width=300)
    one_line_error(result, "MuJoCo cannot")
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.process
def test_closed_loop_benchmark_reports_the_mujoco_plant_rows() -> None:
    """benchmarks/closed_loop.py prints the MuJoCo plant's loop and step cost as ratios to the Pinocchio plant's."""
    import re
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "closed_loop.py"
    done = subprocess.run([sys.executable, str(script), "--duration", "0.2", "--repeats", "1"], capture_output=True,
                          text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    for name in ("mujoco (frictionloss)", "mujoco (tanh)"):
        row = re.search(rf"^{re.escape(name)}\s+([\d.]+)\s+([\d.]+)$", done.stdout, re.MULTILINE)
        assert row and float(row[1]) > 0 and float(row[2]) > 0, done.stdout


def _host_mujoco(robot: object, truth: object) -> tuple[object, object, int]:
    """A MuJoCo plant of the test's own, built from the robot's URDF and ``prep.truth`` alone."""
    import mujoco

    from darc_cli.plants.mujoco import mujoco_spec

    spec = mujoco_spec(robot)  # the URDF as MuJoCo reads it: geometry only, no truth
    for joint in spec.joints:
        joint.limited = mujoco.mjtLimited.mjLIMITED_FALSE
    pay = truth.payload
    spec.body(pay.ee_frame).add_body(name="host_payload", pos=[0.0, 0.0, 0.0], ipos=list(pay.com),
                                     mass=pay.mass, fullinertia=list(pay.inertia), explicitinertial=True)
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_RK4
    spec.option.timestep = truth.dt / truth.substeps
    spec.option.gravity = truth.gravity
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    m = spec.compile()
    m.dof_armature[:] = truth.armature
    m.dof_damping[:] = truth.friction.viscous
    m.dof_frictionloss[:] = truth.friction.coulomb
    return m, mujoco.MjData(m), m.body(pay.ee_frame).id


@pytest.mark.parametrize("kind", ["pd", "darc"])
def test_a_host_mujoco_plant_built_from_the_public_truth_drives_the_controller_like_darc(kind: str) -> None:
    """A MuJoCo plant built from prep.truth only (payload, armature, friction, −d at the EE, encoder,
    noise, limits), stepping prep.controller(t, q, v), tracks darc's own run to 1e-13 rad, PD included."""
    import mujoco

    prep = prepare({"robot": "ur5", "scenario": "payload+disturbance", "duration": 0.5,
                    "controller": {"kind": kind}, "plant": {"engine": "mujoco"}})
    truth, ctrl = prep.truth, prep.controller
    assert truth.friction.coulomb_law == "frictionloss" and truth.actuators.delay_steps == 0
    assert not truth.elasticity and np.all(truth.link_scale == 1.0) and truth.sensing.velocity_cutoff == 0
    assert truth.payload.mass > 0 and truth.payload.pick_time is None
    m, d, ee = _host_mujoco(prep.robot, truth)
    res, lim = truth.sensing.encoder_resolution, truth.actuators.tau_max
    wrench, noise = truth.wrench.rows(0, truth.steps), truth.sensing.noise_rows(0, truth.steps)
    q, v = truth.q0.copy(), truth.v0.copy()
    qs = []
    for k in range(truth.steps):
        qs.append(q)  # the trace's q[k]: the state step k starts from
        tau = ctrl(k * truth.dt, np.round(q / res) * res, v + noise[k])
        if truth.actuators.saturation:
            tau = np.clip(tau, -lim, lim)
        d.xfrc_applied[ee] = -wrench[k]  # d is the robot's wrench on the world: the arm feels −d
        d.qpos[:], d.qvel[:], d.qfrc_applied[:] = q, v, tau
        for _ in range(truth.substeps):
            mujoco.mj_step(m, d)
        q, v = d.qpos.copy(), d.qvel.copy()
    host_theta = ctrl.theta_hat.copy()
    darc = simulate(prep)
    np.testing.assert_allclose(np.array(qs), darc.trace.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(host_theta, ctrl.theta_hat, rtol=1e-9, atol=1e-12)  # θ̂ after the last step, both
    assert host_theta.shape == ((22,) if kind == "darc" else (0,))
    assert ctrl.theta_hat.shape == ctrl.theta_min.shape == ctrl.theta_max.shape == (len(ctrl.theta_names),)
