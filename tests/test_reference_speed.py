"""The batched reference precompute is the reference, only cheaper (darc_cli/reference.py).

Only the IK continuation is sequential; everything independent across samples given
``q_d`` is batched. Checked by invariants on every shipped path on ur5 and ur10 at
1 kHz (no stored old values): FK(q_d) = x_d, J q̇_d = ẋ_d, J q̈_d + J̇ q̇_d = ẍ_d,
``q_d`` continuous and consistent with ``q̇_d``, and ``F_nom,d + Y_d θ`` equal to an
independent RNEA of the model carrying a random payload plus random friction, at the
hold midpoint. The block size changes no bit, a one-step Newton landing and the full
damped IK give the same ``q_d``, and the predictor makes the full IK the rare case.
"""

from __future__ import annotations

import re
import subprocess
import sys
from dataclasses import fields
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import darc_cli.reference as reference
import darc_cli.reference_loops as reference_loops
from darc_cli import native
from darc_cli.reference import BRANCH_JUMP, DesiredTrajectory, compute_desired, reference_for
from darc_cli.robot import Robot, load_robot, shipped_robot_names
from darc_cli.taskspace import Payload, TaskSpaceModel, attach_payload, friction_torque, payload_parameters
from darc_cli.trajectories import Samples, load_trajectory_spec, robot_override, trajectories_dir

SHIPPED = sorted(p.stem for p in trajectories_dir().glob("*.toml"))
RATE = 1000.0
DURATION = 0.6  # s: a few hundred samples per path, across more than one block when BLOCK is small
ROOT = Path(__file__).resolve().parents[1]


def shipped_samples(robot: Robot, name: str, duration: float = DURATION) -> Samples:
    """The shipped path at the robot's home pose, sampled at RATE over its first ``duration`` seconds."""
    if robot_override(load_trajectory_spec(name), robot.name).skip:
        pytest.skip(f"{name} is not meant for {robot.name}")
    traj, _ = reference_for(robot, name)
    return traj.sample(np.arange(round(min(duration, traj.duration) * RATE)) / RATE)


def random_payload(rng: np.random.Generator) -> Payload:
    """A physical payload (positive mass, SPD inertia about its COM) drawn at random."""
    A = rng.normal(size=(3, 3)) * 0.05
    I_c = A @ A.T + 1e-3 * np.eye(3)
    return Payload(mass=float(rng.uniform(0.5, 5.0)), com=tuple(rng.uniform(-0.05, 0.05, 3)),
                   inertia=(I_c[0, 0], I_c[1, 1], I_c[2, 2], I_c[0, 1], I_c[0, 2], I_c[1, 2]))


@pytest.mark.parametrize("robot_name", shipped_robot_names())
@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_path_satisfies_the_reference_invariants(robot_name: str, name: str) -> None:
    """FK(q_d) = x_d to 1e-9, J q̇_d = ẋ_d, J q̈_d + J̇q̇ = ẍ_d, q_d on one branch, F_nom,d + Y_d θ = J⁻ᵀ τ(θ)."""
    robot = load_robot(robot_name)
    samples = shipped_samples(robot, name)
    d, bad = compute_desired(robot, samples, "payload+friction")
    assert bad is None, bad
    ts = TaskSpaceModel(robot)
    N = d.steps
    for k in range(N):
        p, R = ts.pose(d.q_d[k])
        assert np.linalg.norm(samples.p[k] - p) < 1e-9 and np.linalg.norm(pin.log3(samples.R[k] @ R.T)) < 1e-9, k
        J = ts.jacobian(d.q_d[k])
        assert np.max(np.abs(J @ d.qd_dot[k] - d.xd_dot[k])) < 1e-9 * (1 + np.abs(d.xd_dot[k]).max()), k
        acc = J @ d.qd_ddot[k] + ts.jdot_qdot(d.q_d[k], d.qd_dot[k])
        assert np.max(np.abs(acc - d.xd_ddot[k])) < 1e-9 * (1 + np.abs(d.xd_ddot[k]).max()), k
        assert abs(d.sigma_min[k] - np.linalg.svd(J, compute_uv=False)[-1]) < 1e-12, k
    # one branch, and the joint path is the integral of its rates (trapezoid rule, O(dt³ q⃛) per step)
    dt = 1.0 / RATE
    dq = np.diff(d.q_d, axis=0)
    assert np.max(np.abs(dq)) < BRANCH_JUMP
    assert np.max(np.abs(dq - 0.5 * dt * (d.qd_dot[1:] + d.qd_dot[:-1]))) < 1e-6
    # the model terms against an independent RNEA with a random payload and random friction, at the midpoint
    rng = np.random.default_rng(sum(map(ord, robot_name + name)))
    payload = random_payload(rng)
    truth = TaskSpaceModel(attach_payload(robot.model, robot.ee_frame_id, payload), robot.ee_frame_id)
    fv, fc = rng.uniform(0.1, 3.0, 6), rng.uniform(0.1, 3.0, 6)
    theta = np.concatenate([payload_parameters(robot.model, robot.ee_frame_id, payload), fv, fc])
    for k in range(N):
        nxt = min(k + 1, N - 1)
        q = d.q_d[k] + d.qd_dot[k] * (0.5 * dt) + d.qd_ddot[k] * (0.125 * dt * dt)
        v, a = 0.5 * (d.qd_dot[k] + d.qd_dot[nxt]), 0.5 * (d.qd_ddot[k] + d.qd_ddot[nxt])
        tau = truth.rnea(q, v, a) + friction_torque(v, fv, fc, robot.spec.friction.v_s)
        F = np.linalg.solve(ts.jacobian(q).T, tau)
        assert np.max(np.abs(d.F_nom_d[k] + d.Y_d[k] @ theta - F)) < 1e-9 * (1 + np.abs(F).max()), k


def assert_same_bits(a: DesiredTrajectory, b: DesiredTrajectory) -> None:
    for f in fields(DesiredTrajectory):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.tobytes() == y.tobytes(), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize("name", ["lissajous", "square"])
def test_the_block_size_changes_no_bit(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Blocks of 7 samples give the same bits as the default blocks: nothing carries across them but q_d."""
    robot = load_robot("ur5")
    samples = shipped_samples(robot, name)
    whole, _ = compute_desired(robot, samples, "payload+friction")
    monkeypatch.setattr(reference, "BLOCK", 7)
    small, _ = compute_desired(robot, samples, "payload+friction")
    assert_same_bits(whole, small)


def test_an_infeasible_path_is_refused_at_the_same_sample_whatever_the_block_size(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A path grown out of reach fails at one time with one reason, arrays zero from it on, for any block size."""
    robot = load_robot("ur5")
    traj, _ = reference_for(robot, "lissajous", scale=6.0)
    samples = traj.sample(np.arange(3000) / RATE)
    whole, bad = compute_desired(robot, samples, "payload+friction")
    assert bad is not None and 0.0 < bad.time < 3.0
    k = round(bad.time * RATE)
    assert not whole.q_d[k:].any() and whole.q_d[k - 1].any()
    for block in (7, 64):
        monkeypatch.setattr(reference, "BLOCK", block)
        small, bad_small = compute_desired(robot, samples, "payload+friction")
        assert bad_small is not None and (bad_small.time, bad_small.reason) == (bad.time, bad.reason)
        assert_same_bits(whole, small)


@pytest.mark.parametrize("name", ["lissajous", "pick-and-place"])
def test_one_newton_step_lands_where_the_full_damped_ik_does(name: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """With every sample forced through TaskSpaceModel.ik (today's path), q_d agrees to 1e-10 rad, Y_d to 1e-9."""
    robot = load_robot("ur10")
    samples = shipped_samples(robot, name)
    fast, _ = compute_desired(robot, samples, "payload+friction")
    monkeypatch.setattr(reference_loops, "NEWTON_TRUST", 0.0)
    full, _ = compute_desired(robot, samples, "payload+friction")
    assert np.max(np.abs(fast.q_d - full.q_d)) < 1e-10
    assert np.max(np.abs(fast.Y_d - full.Y_d)) < 1e-9 * np.abs(full.Y_d).max()
    assert np.max(np.abs(fast.F_nom_d - full.F_nom_d)) < 1e-9 * np.abs(full.F_nom_d).max()


def test_a_newton_step_that_misses_the_tolerance_is_finished_by_the_full_ik(monkeypatch: pytest.MonkeyPatch) -> None:
    """A predictor 3e-4 rad off leaves ≈ 1e-8 residuals after its Newton step: the round trip refines every one
    (on the Python path, whose predictor can be offset; the compiled one shares the round trip)."""
    robot = load_robot("ur5")
    samples = shipped_samples(robot, "lissajous", 0.3)
    calls = {"n": 0}
    ik = TaskSpaceModel.ik

    def counted(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        return ik(self, *args, **kwargs)

    with native.python_only():
        good, _ = compute_desired(robot, samples, "payload+friction")
        monkeypatch.setattr(TaskSpaceModel, "ik", counted)
        monkeypatch.setattr(reference_loops, "ik_seed", lambda q_d, k, q_home: (q_d[k - 1] if k else q_home) + 3e-4)
        poor, bad = compute_desired(robot, samples, "payload+friction")
    assert bad is None
    assert calls["n"] >= 0.9 * poor.steps  # the round trip sent (nearly) every sample to the full IK
    assert np.max(np.abs(poor.q_d - good.q_d)) < 1e-10


def test_the_predictor_makes_the_full_ik_the_rare_case(monkeypatch: pytest.MonkeyPatch) -> None:
    """On a 2 s lissajous at 1 kHz, at most 1 % of samples need more than the one Newton step."""
    robot = load_robot("ur5")
    samples = shipped_samples(robot, "lissajous", 2.0)
    calls = {"n": 0}
    ik = TaskSpaceModel.ik

    def counted(self, *args, **kwargs):  # type: ignore[no-untyped-def]
        calls["n"] += 1
        return ik(self, *args, **kwargs)

    monkeypatch.setattr(TaskSpaceModel, "ik", counted)
    _, bad = compute_desired(robot, samples, "payload+friction")
    assert bad is None and calls["n"] <= 0.01 * samples.t.size


@pytest.mark.process
def test_reference_benchmark_prints_both_costs_the_ratio_and_the_breakdown() -> None:
    """benchmarks/reference.py reports the reference and the warm loop µs/step, their ratio, the cold − warm process
    cross-check and every part."""
    done = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "reference.py"), "--duration", "0.3",
                           "--repeats", "1"], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    out = done.stdout
    ref = re.search(r"^reference\s+([\d.]+) µs/step", out, re.MULTILINE)
    loop = re.search(r"^loop\s+([\d.]+) µs/step", out, re.MULTILINE)
    ratio = re.search(r"^ratio\s+([\d.]+) × the loop\s+target ≤ 1×: (met|MISSED)", out, re.MULTILINE)
    assert ref and loop and ratio, out
    assert float(ref[1]) > 0 and float(loop[1]) > 0 and float(ratio[1]) > 0
    assert re.search(r"^cross-check: cold − warm `darc simulate` process -?[\d.]+ s wall, -?[\d.]+ s CPU", out,
                     re.MULTILINE), out
    for part in ("sampling", "IK continuation", "J, FK at q_d", "J̇q̇", "Y_d, F_nom,d", "rest", "robust gains"):
        assert re.search(rf"^  {re.escape(part)}.*µs/step", out, re.MULTILINE), (part, out)


def test_each_parameter_set_is_its_columns_of_the_full_set() -> None:
    """payload and friction alone give the payload+friction Y_d's columns and the same F_nom,d, to 1e-12 relative."""
    robot = load_robot("ur10")
    samples = shipped_samples(robot, "helix", 0.2)
    full, _ = compute_desired(robot, samples, "payload+friction")
    scale = np.abs(full.Y_d).max()
    for name, cols in (("payload", slice(0, 10)), ("friction", slice(10, 22))):
        part, bad = compute_desired(robot, samples, name)
        assert bad is None and part.parameter_names == full.parameter_names[cols]
        assert np.max(np.abs(part.Y_d - full.Y_d[:, :, cols])) < 1e-12 * scale
        assert np.max(np.abs(part.F_nom_d - full.F_nom_d)) < 1e-12 * np.abs(full.F_nom_d).max()


def test_a_joint_limit_is_reported_with_the_joint_value_ik_reaches_there() -> None:
    """puma560 on a circle twice the size: the named joint's value is the IK's at that sample, beyond limit − margin."""
    robot = load_robot("puma560")
    traj, _ = reference_for(robot, "circle", scale=2.0)
    samples = traj.sample(np.arange(round(traj.duration * 500)) / 500.0)
    d, bad = compute_desired(robot, samples, "payload+friction")
    assert bad is not None
    found = re.match(r"joint (\d) at (-?[\d.]+) rad passes its limit", bad.reason)
    assert found, bad.reason
    j, value, k = int(found[1]) - 1, float(found[2]), round(bad.time * 500)
    assert not d.q_d[k:].any() and d.q_d[k - 1].any()
    q = TaskSpaceModel(robot).ik(samples.p[k], samples.R[k], d.q_d[k - 1], tol=1e-11).q
    margin = robot.spec.limit_margin
    assert abs(q[j] - value) < 1e-3 and not (robot.q_min[j] + margin <= q[j] <= robot.q_max[j] - margin)


def test_a_branch_jump_is_reported_at_the_first_step_over_the_threshold(monkeypatch: pytest.MonkeyPatch) -> None:
    """With the jump threshold lowered under the path's steps, the first larger step is named, joint and size."""
    robot = load_robot("ur5")
    samples = shipped_samples(robot, "lissajous")
    d, _ = compute_desired(robot, samples, "payload+friction")
    steps = np.abs(np.diff(d.q_d, axis=0))
    threshold = 0.5 * steps.max()
    k = int(np.argmax(steps.max(axis=1) > threshold)) + 1
    j = int(np.argmax(steps[k - 1]))
    monkeypatch.setattr(reference, "BLOCK", 64)  # the jump in a later block than the first
    monkeypatch.setattr(reference, "BRANCH_JUMP", threshold)
    small, bad = compute_desired(robot, samples, "payload+friction")
    assert bad is not None and round(bad.time * RATE) == k
    jump = d.q_d[k, j] - d.q_d[k - 1, j]
    assert bad.reason == f"IK changed branch (joint {j + 1} jumps {jump:+.3f} rad in one sample)"
    assert not small.q_d[k:].any() and np.array_equal(small.q_d[:k], d.q_d[:k])
