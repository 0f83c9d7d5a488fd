"""Desired joint trajectory, feasibility check, desired regressor and cache (darc_cli/reference.py); the
excitation of its regressor (darc_cli/identification.py).

Specification in tests (docs/design.md §3), on the real Pinocchio models:
every shipped path is feasible on every shipped robot (unless its spec skips
it); references that leave the workspace, cross a singularity or outrun a joint
are refused with the right reason at the first bad sample; ``q_d, q̇_d, q̈_d``
reproduce ``x_d, ẋ_d, ẍ_d`` through forward kinematics; ``Y_d`` and ``F_nom,d``
are the nominal model at the hold-interval midpoint; lissajous excites the
payload better than the circle; the cache never recomputes what it has and
never trusts a damaged entry.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import subprocess
import sys
import zipfile
from dataclasses import fields
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from scipy.optimize import brentq
from typer.testing import CliRunner

import darc_cli.reference as reference
import darc_cli.reference_cache as reference_cache
from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.identification import excitation
from darc_cli.reference import (
    BRANCH_JUMP,
    DesiredTrajectory,
    Infeasible,
    compute_desired,
    desired_trajectory,
    reference_for,
)
from darc_cli.robot import Robot, load_robot
from darc_cli.taskspace import Payload, TaskSpaceModel, attach_payload, friction_torque, payload_parameters
from darc_cli.trajectories import (
    MIN_SAMPLES,
    build_trajectory,
    check_resolution,
    load_trajectory_spec,
    robot_override,
    trajectories_dir,
    unresolved_motion,
    validate_trajectory_spec,
)

SHIPPED = sorted(p.stem for p in trajectories_dir().glob("*.toml"))
RATE = 200.0  # Hz: feasibility checks (the FK reproduction test runs at 1 kHz)


pytestmark = pytest.mark.usefixtures("private_cache")


def write_spec(folder: Path, name: str, text: str) -> str:
    """A user spec file in ``folder``; returns its path as the CLI would get it."""
    path = folder / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return str(path)


def p2p_spec(name: str, offset: np.ndarray, rotvec: np.ndarray, duration: float) -> str:
    """One minimum-jerk move from home to an offset pose (full float precision)."""
    return (
        f'kind = "point-to-point"\nname = "{name}"\n[[moves]]\n'
        f"offset = [{', '.join(repr(float(x)) for x in offset)}]\n"
        f"rotvec = [{', '.join(repr(float(x)) for x in rotvec)}]\n"
        f"duration = {duration!r}\n"
    )


def first_failure(robot: Robot, trajectory: str, rate: float) -> Infeasible:
    """The checker's verdict as data, and the same verdict through ``desired_trajectory``'s DarcError."""
    traj, _ = reference_for(robot, trajectory)
    steps = round(traj.duration * rate)
    _, bad = compute_desired(robot, traj.sample(np.arange(steps) / rate), "payload")
    assert bad is not None, "reference was accepted"
    with pytest.raises(DarcError) as err:
        desired_trajectory(robot, trajectory, rate, traj.duration, "payload", use_cache=False)
    message = str(err.value)
    assert "\n" not in message
    assert f"infeasible on {robot.name} at t = {bad.time:.3f} s" in message
    assert bad.reason in message
    assert re.search(r"EE at \[[-\d., ]+\] m, rpy \[[-\d., ]+\] rad", message), message
    return bad


def minimum_jerk_time(fraction: float, duration: float) -> float:
    """Time at which the quintic 10u³ − 15u⁴ + 6u⁵ reaches ``fraction`` of the move."""
    return duration * brentq(lambda u: u**3 * (10 - 15 * u + 6 * u**2) - fraction, 0.0, 1.0, xtol=1e-14)


# --------------------------------------------------------------------------
# Every shipped trajectory is feasible
# --------------------------------------------------------------------------


@pytest.mark.parametrize("robot_name", ["ur5", "ur10", "puma560"])
@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_trajectory_is_feasible(name: str, robot_name: str) -> None:
    """Each shipped path passes the check on each robot (with the spec's scale, unless the spec skips it)."""
    robot = load_robot(robot_name)
    override = robot_override(load_trajectory_spec(name), robot_name)
    if override.skip:
        pytest.skip(f"{name} skips {robot_name}: {override.skip}")
    traj, scale = reference_for(robot, name)
    assert scale == override.scale
    desired = desired_trajectory(robot, name, RATE, traj.duration, "payload", use_cache=False)
    # What the check guarantees, verified on its output.
    margin = robot.spec.limit_margin
    assert desired.steps == round(traj.duration * RATE)
    assert np.allclose(desired.q_d[0], robot.q_home, atol=1e-8), "must start at home on the home branch"
    assert np.all(desired.sigma_min >= robot.spec.singular_threshold)
    assert np.all(desired.q_d >= robot.q_min + margin) and np.all(desired.q_d <= robot.q_max - margin)
    assert np.all(np.abs(desired.qd_dot) <= robot.v_max)
    assert np.max(np.abs(np.diff(desired.q_d, axis=0))) < BRANCH_JUMP
    assert np.all(np.isfinite(desired.Y_d)) and np.all(np.isfinite(desired.F_nom_d))


# --------------------------------------------------------------------------
# Infeasible references: reason and first bad time
# --------------------------------------------------------------------------


def _reach_offset(robot: Robot) -> float:
    """How far the UR5 EE can move along +x from home at constant orientation (planar 2-link geometry).

    At home q1 = 0 and joints 2–4 turn about world y, so a constant-orientation
    move along x keeps the wrist (joint-4 origin) at a fixed offset from the EE and
    moves it in the x–z plane; the reach ends when upper arm and forearm are
    aligned: ``|p4 − p2|_xz = |p3 − p2|_xz + |p4 − p3|_xz``.
    """
    data = robot.model.createData()
    pin.forwardKinematics(robot.model, data, robot.q_home)
    for j in (2, 3, 4):  # premise of the geometry: revolute about the local y axis, which is world ±y
        assert robot.model.joints[j].shortname() == "JointModelRY"
        assert np.allclose(np.abs(data.oMi[j].rotation[:, 1]), [0.0, 1.0, 0.0], atol=1e-6)
    p2, p3, p4 = (data.oMi[j].translation[[0, 2]] for j in (2, 3, 4))
    reach = np.linalg.norm(p3 - p2) + np.linalg.norm(p4 - p3)
    dz = p4[1] - p2[1]
    return math.sqrt(reach**2 - dz**2) - (p4[0] - p2[0])


def test_leaving_the_workspace_is_out_of_reach_at_the_first_sample_beyond(tmp_path: Path) -> None:
    """A straight move past the UR5's reach fails 'out of reach' at the first sample past the true boundary time."""
    robot = load_robot("ur5")
    D, T = 0.4, 8.0
    spec = write_spec(tmp_path, "reach", p2p_spec("reach", np.array([D, 0.0, 0.0]), np.zeros(3), T))
    t_true = minimum_jerk_time(_reach_offset(robot) / D, T)  # the EE passes the reach boundary
    # At 20 Hz one sample is inside, the next already beyond: the IK itself fails there.
    bad = first_failure(robot, spec, 20.0)
    assert bad.reason.startswith("out of reach (IK residual")
    assert t_true <= bad.time < t_true + 1 / 20.0, (bad.time, t_true)
    assert bad.position[0] == pytest.approx(robot_pose(robot)[0][0] + D * _quintic(bad.time / T), abs=1e-12)
    # Sampled finely, the near-stretched (singular) arm just before the boundary is caught first.
    bad = first_failure(robot, spec, RATE)
    assert bad.reason.startswith("too close to a singularity")
    assert t_true - 0.1 < bad.time < t_true


def robot_pose(robot: Robot) -> tuple[np.ndarray, np.ndarray]:
    """Home EE pose."""
    return TaskSpaceModel(robot).pose(robot.q_home)


def _quintic(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def test_crossing_the_wrist_singularity_is_refused_when_sigma_min_first_drops_below_threshold(tmp_path: Path) -> None:
    """A move that turns the UR5 wrist through q5 = 0 fails 'too close to a singularity' at the right sample."""
    robot = load_robot("ur5")
    ts = TaskSpaceModel(robot)
    p0, R0 = ts.pose(robot.q_home)
    q_goal = robot.q_home.copy()
    q_goal[4] = 0.2  # home has q5 = −π/2; the goal pose is on the other side of q5 = 0
    p1, R1 = ts.pose(q_goal)
    T = 10.0
    spec = write_spec(tmp_path, "wrist", p2p_spec("wrist", p1 - p0, pin.log3(R1 @ R0.T), T))
    bad = first_failure(robot, spec, RATE)
    threshold = robot.spec.singular_threshold
    assert bad.reason.startswith("too close to a singularity (σ_min(J) =")

    # The truth: σ_min(J) along the continuous IK branch, followed at 500 Hz and refined by root finding.
    traj, _ = reference_for(robot, spec)

    def solve(t: float, seed: np.ndarray) -> np.ndarray:
        s = traj.sample(np.array([t]))
        result = ts.ik(s.p[0], s.R[0], seed, tol=1e-12, max_iter=200)
        assert result.success
        return result.q

    def sigma(q: np.ndarray) -> float:
        return float(np.linalg.svd(ts.jacobian(q), compute_uv=False)[-1])

    q, t_prev, q_prev = robot.q_home.copy(), 0.0, robot.q_home.copy()
    for t in np.arange(1, int(T * 500)) / 500.0:
        q = solve(t, q)
        if sigma(q) < threshold:
            break
        t_prev, q_prev = t, q
    else:
        pytest.fail("σ_min never drops below the threshold")
    t_true = brentq(lambda t: sigma(solve(t, q_prev)) - threshold, t_prev, t, xtol=1e-10)
    assert t_true <= bad.time < t_true + 1 / RATE, (bad.time, t_true)
    assert abs(solve(t_true, q_prev)[4]) < 0.2, "it is the wrist singularity (q5 near 0)"


def test_a_joint_speed_above_its_limit_is_refused_at_the_first_sample_above(tmp_path: Path) -> None:
    """A fast turn of the UR5 tool about its own axis outruns joint 6 first where the min-jerk ω crosses v_max."""
    robot = load_robot("ur5")
    ts = TaskSpaceModel(robot)
    # Premise: at home the tool axis is joint 6's axis, so ω_z maps to joint 6 alone with unit gain
    # (to the 1e-5 of home's rounded π/2).
    gain = np.linalg.solve(ts.jacobian(robot.q_home), np.array([0.0, 0.0, 0.0, 0.0, 0.0, 1.0]))
    assert np.allclose(np.abs(gain), [0, 0, 0, 0, 0, 1], atol=1e-5)
    angle, T, rate = 1.5, 0.5, 1000.0
    v6 = robot.v_max[5]
    omega_max = v6 / abs(gain[5])  # the ω_z at which joint 6 reaches its limit
    spec = write_spec(tmp_path, "spin", p2p_spec("spin", np.zeros(3), np.array([0.0, 0.0, angle]), T))
    # ω(t) = angle · 30 u²(1 − u)² / T with u = t/T: first crossing of v_max, in closed form.
    u = (1 - math.sqrt(1 - 4 * math.sqrt(omega_max * T / (30 * angle)))) / 2
    t_true = u * T
    bad = first_failure(robot, spec, rate)
    assert bad.reason.startswith("joint 6 needs") and f"above its limit {v6:.4g} rad/s" in bad.reason
    assert t_true <= bad.time < t_true + 1 / rate, (bad.time, t_true)
    # Twice as slow (peak 2.81 rad/s < 3.2) it passes.
    slow = write_spec(tmp_path, "slow", p2p_spec("slow", np.zeros(3), np.array([0.0, 0.0, angle]), 2 * T))
    desired = desired_trajectory(robot, slow, rate, 2 * T, "payload", use_cache=False)
    assert np.max(np.abs(desired.qd_dot[:, 5])) == pytest.approx(1.875 * angle / (2 * T), rel=1e-3)


# --------------------------------------------------------------------------
# q_d, q̇_d, q̈_d reproduce the reference through forward kinematics
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("robot_name", "name", "rate"),
    [("ur5", "lissajous", 1000.0), ("ur10", "waypoints-demo", 1000.0), ("puma560", "pick-and-place", RATE)],
)
def test_joint_trajectory_reproduces_the_reference_through_forward_kinematics(
    robot_name: str, name: str, rate: float
) -> None:
    """FK of q_d is x_d (< 1e-9 m, rad), J q̇_d is ẋ_d and J q̈_d + J̇ q̇_d is ẍ_d (< 1e-7)."""
    robot = load_robot(robot_name)
    traj, _ = reference_for(robot, name)
    d = desired_trajectory(robot, name, rate, traj.duration, "payload", use_cache=False)
    model, data, fid = robot.model, robot.model.createData(), robot.ee_frame_id
    LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
    worst = np.zeros(4)
    for k in range(d.steps):
        pin.forwardKinematics(model, data, d.q_d[k], d.qd_dot[k], d.qd_ddot[k])
        pin.updateFramePlacements(model, data)
        oMf = data.oMf[fid]
        twist = pin.getFrameVelocity(model, data, fid, LWA).vector  # J q̇
        accel = pin.getFrameClassicalAcceleration(model, data, fid, LWA).vector  # J q̈ + J̇ q̇
        worst = np.maximum(
            worst,
            [
                np.linalg.norm(oMf.translation - d.p_d[k]),
                np.linalg.norm(pin.log3(d.R_d[k] @ oMf.rotation.T)),
                np.max(np.abs(twist - d.xd_dot[k])),
                np.max(np.abs(accel - d.xd_ddot[k])),
            ],
        )
    assert worst[0] < 1e-9 and worst[1] < 1e-9, worst
    assert worst[2] < 1e-7 and worst[3] < 1e-7, worst
    # The arrays are the sampled reference itself.
    s = traj.sample(np.arange(d.steps) / rate)
    assert np.array_equal(d.p_d, s.p) and np.array_equal(d.R_d, s.R)
    assert np.array_equal(d.xd_dot, np.hstack((s.v, s.w))) and np.array_equal(d.xd_ddot, np.hstack((s.a, s.dw)))


# --------------------------------------------------------------------------
# Y_d and F_nom,d: the nominal model at the hold-interval midpoint
# --------------------------------------------------------------------------


def test_desired_regressor_and_nominal_force_are_the_nominal_model_at_the_hold_midpoint() -> None:
    """Jᵀ F_nom,d = M a + C v + g, Jᵀ Y_d θ = Δτ of a payload / friction, all at the midpoint of each hold interval."""
    robot = load_robot("ur5")
    rate = RATE
    dt = 1.0 / rate
    traj, _ = reference_for(robot, "waypoints-demo")
    d = desired_trajectory(robot, "waypoints-demo", rate, traj.duration, "payload+friction", use_cache=False)
    assert d.Y_d.shape == (d.steps, 6, 22) and d.F_nom_d.shape == (d.steps, 6)
    assert d.parameter_names[:2] == ("payload.m", "payload.mc_x") and d.parameter_names[10].startswith("fv.")

    ts = TaskSpaceModel(robot)
    payload = Payload(mass=2.0, com=(0.01, -0.02, 0.05), inertia=(0.004, 0.005, 0.003, 0.0002, -0.0001, 0.0003))
    truth = TaskSpaceModel(attach_payload(robot.model, robot.ee_frame_id, payload), robot.ee_frame_id)
    theta_payload = payload_parameters(robot.model, robot.ee_frame_id, payload)
    fv, fc = np.array([2.0, 2.0, 1.5, 0.5, 0.5, 0.5]), np.array([3.0, 3.0, 2.0, 0.8, 0.8, 0.8])
    v_s = robot.spec.friction.v_s
    for k in [*range(0, d.steps - 1, 37), d.steps - 1]:
        nxt = min(k + 1, d.steps - 1)  # the last interval holds the last sample's rates
        q = d.q_d[k] + d.qd_dot[k] * dt / 2 + d.qd_ddot[k] * dt**2 / 8
        v = 0.5 * (d.qd_dot[k] + d.qd_dot[nxt])
        a = 0.5 * (d.qd_ddot[k] + d.qd_ddot[nxt])
        JT = ts.jacobian(q).T
        tau = ts.mass_matrix(q) @ a + ts.coriolis_matrix(q, v) @ v + ts.gravity(q)  # not rnea
        scale = 1.0 + np.max(np.abs(tau))
        assert np.max(np.abs(JT @ d.F_nom_d[k] - tau)) < 1e-9 * scale, k
        # Payload columns: the torque a real payload adds (truth model with the body attached).
        dtau = truth.rnea(q, v, a) - ts.rnea(q, v, a)
        assert np.max(np.abs(JT @ d.Y_d[k][:, :10] @ theta_payload - dtau)) < 1e-9 * (1 + np.max(np.abs(dtau))), k
        # Friction columns: viscous + smoothed Coulomb.
        ftau = friction_torque(v, fv, fc, v_s)
        assert np.max(np.abs(JT @ d.Y_d[k][:, 10:] @ np.concatenate([fv, fc]) - ftau)) < 1e-9 * (1 + np.abs(ftau).max())
    # The midpoint state is the reference's own state half a sample later, to second order.
    k = d.steps // 3
    mid = traj.sample(np.array([(k + 0.5) * dt]))
    q_ref = ts.ik(mid.p[0], mid.R[0], d.q_d[k], tol=1e-12).q
    q_mid = d.q_d[k] + d.qd_dot[k] * dt / 2 + d.qd_ddot[k] * dt**2 / 8
    assert np.max(np.abs(q_mid - q_ref)) < 1e-6 < np.max(np.abs(d.q_d[k] - q_ref))


# --------------------------------------------------------------------------
# Excitation diagnostic
# --------------------------------------------------------------------------


def test_lissajous_excites_the_payload_better_than_the_circle() -> None:
    """cond(∫Y_dᵀY_d dt) of the payload set: far smaller on lissajous than on the circle (which misses some)."""
    robot = load_robot("ur5")
    result = {}
    for name in ("lissajous", "circle"):
        traj, _ = reference_for(robot, name)
        d = desired_trajectory(robot, name, RATE, traj.duration, "payload", use_cache=False)
        ex = excitation(d)
        W = sum(Y.T @ Y for Y in d.Y_d) / RATE  # the information matrix, summed independently
        sv = np.linalg.svd(W, compute_uv=False)
        assert np.allclose(ex.singular_values, sv, rtol=1e-8, atol=1e-9 * sv[0])
        assert ex.names == d.parameter_names and len(ex.names) == 10
        result[name] = ex
    liss, circle = result["lissajous"], result["circle"]
    assert liss.condition < 1e4 and circle.condition > 1e10
    assert liss.condition * 1e6 < circle.condition
    assert liss.sigma_min > 1e6 * circle.sigma_min
    assert liss.poorly_excited == ()
    assert circle.poorly_excited and set(circle.poorly_excited) <= set(circle.names)
    assert "payload.m" not in circle.poorly_excited  # gravity alone identifies the mass


# --------------------------------------------------------------------------
# Cache
# --------------------------------------------------------------------------


def assert_same_arrays(a: DesiredTrajectory, b: DesiredTrajectory) -> None:
    for f in fields(DesiredTrajectory):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, np.ndarray):
            assert x.dtype == y.dtype and np.array_equal(x, y), f.name
        else:
            assert x == y, f.name


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Counts the computations of a whole reference (its first block, the expensive pass) made by desired_trajectory."""
    calls: list[int] = []
    original = reference.ReferenceStream.compute_block

    def wrapper(self, b):  # type: ignore[no-untyped-def]
        if b == 0:
            calls.append(1)
        return original(self, b)

    monkeypatch.setattr(reference.ReferenceStream, "compute_block", wrapper)
    return calls


def test_second_call_comes_from_memory_then_from_disk(
    private_cache: Path, counted: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """Same arguments: the very same object from memory; after clearing memory, identical arrays from the
    reference's folder of block files."""
    robot = load_robot("ur5")
    first = desired_trajectory(robot, "circle", 100.0, 14.0, "payload")
    assert counted == [1]
    assert desired_trajectory(robot, "circle", 100.0, 14.0, "payload") is first
    files = list(private_cache.glob("*/*.npz"))
    assert len(files) == 1 and not list(private_cache.glob("*/*.tmp*"))
    monkeypatch.setattr(reference, "HELD", {})  # a fresh process
    again = desired_trajectory(robot, "circle", 100.0, 14.0, "payload")
    assert counted == [1], "loaded from disk, not recomputed"
    assert again is not first
    assert_same_arrays(again, first)
    assert desired_trajectory(robot, "circle", 100.0, 14.0, "payload") is again


def test_cache_env_moves_or_disables_the_disk_cache(
    tmp_path: Path, counted: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """DARC_CACHE_DIR=PATH puts entries there; DARC_CACHE_DIR=off writes none and recomputes in a fresh process."""
    robot = load_robot("ur5")
    monkeypatch.setenv(reference_cache.CACHE_ENV, str(tmp_path / "elsewhere"))
    desired_trajectory(robot, "circle", 50.0, 14.0, "payload")
    assert len(list((tmp_path / "elsewhere").glob("*/*.npz"))) == 1
    monkeypatch.setenv(reference_cache.CACHE_ENV, "off")
    monkeypatch.setattr(reference, "HELD", {})
    assert reference_cache.cache_dir() is None
    desired_trajectory(robot, "circle", 50.0, 14.0, "payload")
    assert counted == [1, 1]


def test_cache_keeps_the_most_recent_entries_within_its_size(
    private_cache: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Beyond CACHE_MAX_BYTES the least recently used entries go; the one just written stays."""
    private_cache.mkdir(parents=True)
    for i in range(5):
        (private_cache / f"old{i}.npz").write_bytes(bytes(1000))
        os.utime(private_cache / f"old{i}.npz", (i, i))
    monkeypatch.setattr(reference_cache, "CACHE_MAX_BYTES", 2500)
    reference_cache.prune(private_cache, keep=private_cache / "old0.npz")
    assert sorted(p.name for p in private_cache.glob("*.npz")) == ["old0.npz", "old4.npz"]
    # a reference's folder of blocks is one entry to keep: its files stay, older ones elsewhere go
    for i in range(3):
        (private_cache / "key" / f"b{i:06d}.npz").parent.mkdir(exist_ok=True)
        (private_cache / "key" / f"b{i:06d}.npz").write_bytes(bytes(1000))
        os.utime(private_cache / "key" / f"b{i:06d}.npz", (0, 0))
    reference_cache.prune(private_cache, keep=private_cache / "key")
    assert len(list((private_cache / "key").glob("*.npz"))) == 3 and not list(private_cache.glob("*.npz"))


def test_cache_key_follows_the_code_that_computes_references() -> None:
    """The key hashes reference.py, every trajectories/*.py, taskspace.py and robot.py: a code change is a new entry."""
    import unittest.mock

    assert len(reference_cache.code_hash()) == 64
    spec = load_trajectory_spec("circle")
    key = reference_cache.cache_key(load_robot("ur5"), "circle", spec, 1.0, 100.0, 10, "payload")
    with unittest.mock.patch.object(reference_cache, "code_hash", lambda: "0" * 64):
        assert reference_cache.cache_key(load_robot("ur5"), "circle", spec, 1.0, 100.0, 10, "payload") != key


@pytest.mark.parametrize("damage", ["garbage", "empty", "truncated", "bit-flip", "wrong-shape"])
def test_a_damaged_cache_entry_is_recomputed_not_trusted(
    damage: str, private_cache: Path, counted: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A garbage, empty, truncated, bit-flipped or inconsistent npz is recomputed and rewritten."""
    robot = load_robot("ur5")
    good = desired_trajectory(robot, "circle", 50.0, 14.0, "payload")
    (path,) = private_cache.glob("*/*.npz")
    raw = path.read_bytes()
    if damage == "garbage":
        path.write_bytes(b"not an npz at all")
    elif damage == "empty":
        path.write_bytes(b"")
    elif damage == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif damage == "bit-flip":
        flipped = bytearray(raw)
        flipped[len(raw) // 3] ^= 0xFF
        path.write_bytes(bytes(flipped))
    else:  # a readable archive whose arrays do not fit together
        with np.load(path) as z:
            arrays = {key: z[key] for key in z.files}
        arrays["q_d"] = arrays["q_d"][:-5]
        np.savez(path.with_suffix(""), **arrays)
    monkeypatch.setattr(reference, "HELD", {})
    again = desired_trajectory(robot, "circle", 50.0, 14.0, "payload")
    assert counted == [1, 1], "recomputed"
    assert_same_arrays(again, good)
    with zipfile.ZipFile(path) as archive:  # rewritten whole
        assert archive.testzip() is None


def test_cache_key_follows_rate_parameters_and_the_spec_files(tmp_path: Path, private_cache: Path) -> None:
    """Changing the rate, the parameter set, the spec file or the CSV it reads gives a new cache entry."""
    robot = load_robot("ur5")
    entries = lambda: len(list(private_cache.glob("*/*.npz")))  # noqa: E731
    desired_trajectory(robot, "circle", 50.0, 14.0, "payload")
    desired_trajectory(robot, "circle", 60.0, 14.0, "payload")
    assert entries() == 2
    desired_trajectory(robot, "circle", 50.0, 14.0, "friction")
    assert entries() == 3
    # A user spec edited in place.
    text = (trajectories_dir() / "circle.toml").read_text(encoding="utf-8")
    spec = write_spec(tmp_path, "mine", text)
    before = desired_trajectory(robot, spec, 50.0, 14.0, "payload")
    Path(spec).write_text(text.replace("radius = 0.12", "radius = 0.10"), encoding="utf-8")
    after = desired_trajectory(robot, spec, 50.0, 14.0, "payload")
    assert entries() == 5
    assert np.ptp(before.p_d[:, 0]) == pytest.approx(0.24, abs=1e-3)  # the circle's diameter
    assert np.ptp(after.p_d[:, 0]) == pytest.approx(0.20, abs=1e-3)
    # A waypoints spec reading a CSV from another folder: editing only the CSV changes the key.
    (tmp_path / "data").mkdir()
    csv = tmp_path / "data" / "w.csv"
    csv.write_text("t,x,y,z,qx,qy,qz,qw\n2,0,0.05,0,0,0,0,1\n4,0,0,0,0,0,0,1\n", encoding="utf-8")
    (tmp_path / "specs").mkdir()
    spec = write_spec(tmp_path / "specs", "w", 'kind = "waypoints"\nfile = "../data/w.csv"\n')
    first = desired_trajectory(robot, spec, 50.0, 4.0, "payload")
    csv.write_text("t,x,y,z,qx,qy,qz,qw\n2,0,0.08,0,0,0,0,1\n4,0,0,0,0,0,0,1\n", encoding="utf-8")
    second = desired_trajectory(robot, spec, 50.0, 4.0, "payload")
    assert entries() == 7
    assert np.max(second.p_d[:, 1]) > np.max(first.p_d[:, 1]) + 0.02


def test_unknown_parameter_set_is_a_user_error() -> None:
    """An unknown parameter set is one DarcError line, not a numpy error from an empty regressor."""
    robot = load_robot("ur5")
    with pytest.raises(DarcError, match="unknown parameter set 'mass'"):
        desired_trajectory(robot, "circle", 50.0, 14.0, "mass", use_cache=False)


# --------------------------------------------------------------------------
# The reference is sampled at the control rate: what that rate cannot resolve is refused
# --------------------------------------------------------------------------


runner = CliRunner()
P0, R0 = np.array([0.45, 0.1, 0.45]), np.eye(3)
ROOT = Path(__file__).resolve().parents[1]


def write(path: Path, text: str) -> str:
    path.write_text(text, encoding="utf-8")
    return str(path)


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), terminal_width=200)


def error_line(result) -> str:  # type: ignore[no-untyped-def]
    """The single 'error:' line of a refused command (exit 2, no traceback)."""
    out = result.output
    assert result.exit_code == 2, out
    assert "Traceback" not in out and (result.exception is None or isinstance(result.exception, SystemExit)), out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), out
    return lines[0]


def simulate(tmp_path: Path, *args: str):  # type: ignore[no-untyped-def]
    """`darc simulate` into a private folder, no recorders; returns (result, the folder's entries)."""
    out = tmp_path / "runs"
    result = invoke("simulate", "--out", str(out), "--no-mcap", "--no-rrd", "-q", *args)
    return result, sorted(out.iterdir()) if out.exists() else []


STEP = 'kind = "point-to-point"\nname = "step"\n[[moves]]\noffset = [0.03, 0.0, 0.0]\nduration = {d}\ndwell = {dwell}\n'


# --------------------------------------------------------------------------
# The example
# --------------------------------------------------------------------------


def test_a_3cm_step_in_10us_is_refused_with_the_duration_and_rate_that_would_resolve_it(tmp_path: Path) -> None:
    """At 1 kHz a 10 µs move is 0.01 periods: refused naming moves[0].duration, ≥ 8 ms, or ≥ 800 kHz."""
    spec = write(tmp_path / "step.toml", STEP.format(d="1e-5", dwell="0.0"))
    line = error_line(invoke("trajectories", "check", spec, "--rate", "1000"))
    for needle in ("trajectory 'step': moves[0].duration makes a move 1e-05 s long", "0.01 control periods at 1000 Hz",
                   "too short for that rate to resolve", "make it at least 0.008 s",
                   "a control rate of at least 8e+05 Hz"):
        assert needle in line, line
    # At the rate it names, resolution is no longer the problem: 5.6 km/s is (a real infeasibility).
    line = error_line(invoke("trajectories", "check", spec, "--rate", "800000"))
    assert "infeasible on ur5" in line and "above its limit" in line, line
    # Lengthened as it says, it passes.
    slow = write(tmp_path / "slow.toml", STEP.format(d="0.4", dwell="0.0"))
    assert invoke("trajectories", "check", slow, "--rate", "1000").exit_code == 0


@pytest.mark.process
def test_simulate_refuses_the_step_in_a_real_process_without_making_a_run_folder(tmp_path: Path) -> None:
    """`python -m darc_cli simulate -t step.toml`: exit 2, one stderr line naming the move, no run folder."""
    spec = write(tmp_path / "step.toml", STEP.format(d="1e-5", dwell="1.0"))
    out = tmp_path / "runs"
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "darc_cli", "simulate", "-t", spec, "--out", str(out), "--no-rrd", "-q"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "moves[0].duration makes a move 1e-05 s long" in lines[0], proc.stderr
    assert not out.exists() or not any(out.iterdir())


# --------------------------------------------------------------------------
# The family: every timed feature of every kind, through check and simulate alike
# --------------------------------------------------------------------------

CSV = "t,x,y,z,qx,qy,qz,qw\n1.0,0.02,0,0,0,0,0,1\n1.004,0.02,0.001,0,0,0,0,1\n3.0,0,0,0,0,0,0,1\n"
SHORT_FEATURES = {
    "waypoint-step-inline": (
        'kind = "waypoints"\n[[points]]\nt = 1.0\nposition = [0.02, 0.0, 0.0]\n'
        "[[points]]\nt = 1.005\nposition = [0.02, 0.001, 0.0]\n[[points]]\nt = 3.0\n",
        "points[1].t makes the step from the previous waypoint 0.005 s long",
    ),
    "waypoint-step-csv": (None, "w.csv line 3 makes the step from the previous waypoint 0.004 s long"),
    "move": (STEP.format(d="0.005", dwell="1.0"), "moves[0].duration makes a move 0.005 s long"),
    "dwell": (
        STEP.format(d="0.5", dwell="0.0002") + "[[moves]]\noffset = [0.0, 0.0, 0.0]\nduration = 0.5\n",
        "moves[0].dwell makes a dwell (give 0 or a rest the rate can hold) 0.0002 s long",
    ),
    "circle-period": (
        'kind = "circle"\nradius = 0.0001\nperiod = 0.004\nturns = 500\nramp = 0.5\n',
        "period makes a turn 0.004 s long",
    ),
    "helix-ramp": (
        'kind = "helix"\nradius = 0.05\nperiod = 4.0\npitch = 0.01\nramp = 0.002\n',
        "ramp makes the speed ramp 0.002 s long",
    ),
    "lissajous-frequency": (
        'kind = "lissajous"\namplitudes = [0.05, 0.00001, 0.0]\nfrequencies = [0.2, 250.0, 0.0]\nduration = 6.0\n',
        "frequencies[1] makes a period of the 250 Hz sine 0.004 s long",
    ),
    "lissajous-rotation-frequency": (
        'kind = "lissajous"\namplitudes = [0.05, 0.0, 0.0]\nfrequencies = [0.2, 0.0, 0.0]\n'
        "rot_amplitudes = [0.0, 0.0, 0.0001]\nrot_frequencies = [0.0, 0.0, 400.0]\nduration = 6.0\n",
        "rot_frequencies[2] makes a period of the 400 Hz sine 0.0025 s long",
    ),
    "square-blend": (
        'kind = "square"\nside = 0.05\nperiod = 4.0\nblend = 0.003\n', "blend makes a corner blend 0.003 s long"
    ),
    "square-default-blend": (
        'kind = "square"\nside = 0.0005\nperiod = 0.08\nlaps = 20\n',
        "period makes a corner blend (period / 16 when no blend is given) 0.005 s long",
    ),
}


@pytest.mark.parametrize("case", sorted(SHORT_FEATURES))
def test_a_feature_shorter_than_the_rate_resolves_is_refused_by_check_and_simulate(case: str, tmp_path: Path) -> None:
    """Each kind's timed features: the same one line from `trajectories check` and `simulate`, no run folder."""
    text, needle = SHORT_FEATURES[case]
    if text is None:
        write(tmp_path / "w.csv", CSV)
        text = 'kind = "waypoints"\nfile = "w.csv"\n'
    spec = write(tmp_path / "spec.toml", text)
    checked = error_line(invoke("trajectories", "check", spec, "--rate", "1000"))
    assert needle in checked and "control periods at 1000 Hz" in checked, checked
    result, folders = simulate(tmp_path, "-t", spec, "--rate", "1000")
    assert error_line(result) == checked
    assert folders == []


def _kind_specs(feature: float) -> dict[str, dict]:
    """One spec per kind whose shortest timed feature lasts ``feature`` seconds."""
    f = feature
    return {
        "circle": {"kind": "circle", "name": "c", "radius": 0.05, "period": f, "ramp": f, "turns": 3},
        "helix": {"kind": "helix", "name": "h", "radius": 0.05, "period": f, "ramp": f, "pitch": 0.01},
        "lissajous": {"kind": "lissajous", "name": "l", "amplitudes": [0.05, 0.05, 0.02],
                      "frequencies": [1 / f, 0.5 / f, 0.25 / f], "rot_amplitudes": [0.2, 0.0, 0.1],
                      "rot_frequencies": [1 / f, 0.0, 0.5 / f], "duration": 20 * f, "ramp": f},
        "square": {"kind": "square", "name": "s", "side": 0.05, "period": 4 * f, "blend": f, "laps": 2},
        "square-default": {"kind": "square", "name": "s", "side": 0.05, "period": 16 * f},
        "point-to-point": {"kind": "point-to-point", "name": "p", "moves": [
            {"offset": [0.03, 0, 0], "rotvec": [0, 0, 0.3], "duration": f},
            {"offset": [0, 0.02, 0.01], "duration": f, "dwell": f / MIN_SAMPLES},
        ]},
        "waypoints": {"kind": "waypoints", "name": "w", "points": [
            {"t": f, "position": [0.03, 0, 0]}, {"t": 2 * f, "position": [0, 0.03, 0], "rotvec": [0.3, 0, 0]},
            {"t": 3 * f},
        ]},
    }


@pytest.mark.parametrize("kind", sorted(_kind_specs(1.0)))
def test_min_samples_periods_resolve_and_fewer_do_not(kind: str) -> None:
    """At exactly MIN_SAMPLES periods per feature both checks pass; one period fewer the span check refuses."""
    rate = 1000.0
    spec = validate_trajectory_spec(_kind_specs(MIN_SAMPLES / rate)[kind])
    check_resolution(spec, rate)
    traj = build_trajectory(spec, P0, R0)
    samples = traj.sample(np.arange(round(traj.duration * rate) + 20) / rate)
    assert unresolved_motion(traj, samples) is None
    with pytest.raises(DarcError, match="too short for that rate to resolve"):
        check_resolution(spec, rate * (MIN_SAMPLES - 1) / MIN_SAMPLES)


def test_a_waypoint_step_of_exactly_min_samples_periods_passes_despite_round_off(tmp_path: Path) -> None:
    """A CSV step of 8.008 − 8.0 s (7.99999… ms in binary) at 1 kHz is 8 periods: resolved."""
    assert (8.008 - 8.0) * 1000.0 < MIN_SAMPLES
    csv = write(tmp_path / "w.csv", "t,x,y,z,qx,qy,qz,qw\n8.0,0.01,0,0,0,0,0,1\n8.008,0.0101,0,0,0,0,0,1\n"
                                    "10.0,0,0,0,0,0,0,1\n")
    check_resolution(load_trajectory_spec(csv), 1000.0)
    with pytest.raises(DarcError, match=r"w\.csv line 3 makes the step from the previous waypoint 0\.008 s long"):
        check_resolution(load_trajectory_spec(csv), 999.0)


@pytest.mark.parametrize("name", ["circle", "helix", "lissajous", "square", "pick-and-place", "waypoints",
                                  "waypoints-demo"])
def test_shipped_paths_are_resolved_from_25_hz_up(name: str) -> None:
    """Every shipped spec passes both checks at 25, 200 and 1000 Hz (the shortest feature: square's 0.4 s blend)."""
    spec = load_trajectory_spec(name)
    traj = build_trajectory(spec, P0, R0)
    for rate in (25.0, 200.0, 1000.0):
        check_resolution(spec, rate)
        assert unresolved_motion(traj, traj.sample(np.arange(round(traj.duration * rate)) / rate)) is None


def test_the_sampled_check_sees_a_step_between_two_samples() -> None:
    """Sampled at 1 kHz, a 10 µs move jumps 3 cm where its sampled velocity is 0: named with its time span."""
    spec = validate_trajectory_spec({"kind": "point-to-point", "name": "step", "moves": [
        {"offset": [0.03, 0, 0], "duration": 1e-5, "dwell": 0.1}]})
    traj = build_trajectory(spec, P0, R0)
    samples = traj.sample(np.arange(100) / 1000.0)
    text = unresolved_motion(traj, samples)
    assert text is not None
    assert "between the samples at t = 0 s and 0.001 s its position changes by 0.03 m, 0.03 m away" in text, text
    assert "its sampled derivative integrates to (0 m)" in text, text
    assert "the piece of the path from 0 s to 1e-05 s changes faster than 1000 Hz resolves" in text, text
    # The same path sampled finely enough is resolved.
    fine = traj.sample(np.arange(2000) * 1e-5 / MIN_SAMPLES)
    assert unresolved_motion(traj, fine) is None
    # A non-finite sample is never "resolved".
    broken = dataclasses.replace(samples, v=np.where(np.arange(100)[:, None] == 50, np.nan, samples.v))
    assert unresolved_motion(traj, broken) is not None


def test_a_spin_faster_than_the_rate_is_caught_by_the_sampled_check_through_check_show_and_simulate(
    tmp_path: Path,
) -> None:
    """900 rad at 1 Hz spins ~π per 1 ms sample: every span is long enough, the samples' derivatives disagree."""
    spec = write(tmp_path / "spin.toml", 'kind = "lissajous"\namplitudes = [0.0, 0.0, 0.0]\n'
                 "frequencies = [0.0, 0.0, 0.0]\nrot_amplitudes = [0.0, 0.0, 900.0]\n"
                 "rot_frequencies = [0.0, 0.0, 1.0]\nduration = 4.0\n")
    lines = [error_line(invoke("trajectories", command, spec, "--rate", "1000")) for command in ("check", "show")]
    result, folders = simulate(tmp_path, "-t", spec, "--rate", "1000")
    lines.append(error_line(result))
    for line in lines:
        assert "trajectory 'spin' is not resolved at 1000 Hz: between the samples at t = " in line, line
        assert "its orientation changes by" in line and "changes faster than 1000 Hz resolves" in line, line
    assert folders == []


# --------------------------------------------------------------------------
# The rates: check and show refuse what simulate refuses (one function)
# --------------------------------------------------------------------------

RATES = ["nan", "inf", "-inf", "0", "-1000", "1e300", "2000000", "60", "3000", "7", "8", "16", "250", "1000"]


def test_check_refuses_exactly_the_rates_simulate_refuses(tmp_path: Path) -> None:
    """Over NaN, ±inf, ≤ 0, off-grid, sub-µs, too-coarse and good rates: check exits 2 iff simulate does."""
    spec = write(tmp_path / "reach.toml", 'kind = "point-to-point"\n[[moves]]\noffset = [0.0, 0.03, 0.0]\n'
                                          "duration = 0.5\n")
    refused = {}
    for rate in RATES:
        checked = invoke("trajectories", "check", spec, f"--rate={rate}")
        shown = invoke("trajectories", "show", spec, f"--rate={rate}")
        result, folders = simulate(tmp_path / rate, "-t", spec, f"--rate={rate}")
        assert "Traceback" not in checked.output + shown.output + result.output
        refused[rate] = (checked.exit_code == 2, shown.exit_code == 2, result.exit_code == 2)
        if result.exit_code == 2:
            assert folders == [], rate
    assert all(len(set(v)) == 1 for v in refused.values()), refused
    assert {rate for rate, v in refused.items() if not v[0]} == {"16", "250", "1000"}, refused


def test_a_reference_too_big_for_memory_is_refused_before_allocating(tmp_path: Path) -> None:
    """A 10⁶ s path at 1 kHz (10⁹ samples): check, show, simulate and the library refuse it by its GiB."""
    spec = write(tmp_path / "long.toml", 'kind = "point-to-point"\n[[moves]]\noffset = [0.0, 0.03, 0.0]\n'
                                         "duration = 1.0\ndwell = 999000.0\n")
    for command in ("check", "show"):
        line = error_line(invoke("trajectories", command, spec))
        assert "GiB" in line and "more than half of this machine's" in line, line
    result, folders = simulate(tmp_path, "-t", spec)
    assert "GiB" in error_line(result) and folders == []
    robot = load_robot("ur5")
    with pytest.raises(DarcError, match="GiB, more than half of"):
        desired_trajectory(robot, spec, 1000.0, 999001.0, "payload", use_cache=False)
    for rate, duration in ((float("nan"), 1.0), (1000.0, float("inf")), (1e-300, 1.0)):
        with pytest.raises(DarcError):
            desired_trajectory(robot, "circle", rate, duration, "payload", use_cache=False)


def test_a_folder_or_fifo_named_csv_beside_a_spec_does_not_break_or_block_the_check(tmp_path: Path) -> None:
    """The cache key hashes the CSVs beside a spec: a folder or a FIFO named *.csv there is skipped, not read."""
    spec = write(tmp_path / "reach.toml", 'kind = "point-to-point"\n[[moves]]\noffset = [0.0, 0.03, 0.0]\n'
                                          "duration = 0.5\n")
    (tmp_path / "folder.csv").mkdir()
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "pipe.csv")
    result = invoke("trajectories", "check", spec, "--rate", "100")
    assert result.exit_code == 0 and result.output.startswith("OK: 'reach' is feasible"), result.output
