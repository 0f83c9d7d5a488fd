"""Task-space model (docs/design.md §2) checked against Pinocchio's joint-space dynamics."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from conftest import random_states

from darc_cli.robot import Robot
from darc_cli.taskspace import (
    Payload,
    TaskSpaceModel,
    attach_payload,
    exp3_batch,
    parameter_names,
    payload_parameters,
    pose_error,
)

N_STATES = 25
PAYLOAD = Payload(mass=2.7, com=(0.01, -0.02, 0.06), inertia=(0.011, 0.012, 0.008, 0.001, -0.002, 0.0005))


def test_mass_matrix_is_symmetric_positive_definite(robot: Robot) -> None:
    """Property 1: M_x is symmetric positive definite at non-singular configurations."""
    ts = TaskSpaceModel(robot)
    for q, _, _ in random_states(robot, N_STATES):
        Jinv = np.linalg.inv(ts.jacobian(q))
        M_x = Jinv.T @ ts.mass_matrix(q) @ Jinv  # unsymmetrized, to test symmetry itself
        assert np.allclose(M_x, M_x.T, rtol=0, atol=1e-9 * np.abs(M_x).max())
        assert np.linalg.eigvalsh(ts.M_x(q)).min() > 0


def test_Mx_dot_minus_2Cx_is_skew_symmetric(robot: Robot) -> None:
    """Property 2: Ṁ_x − 2C_x is skew-symmetric, with Ṁ_x by central differences along q(t) = q + t q̇."""
    ts = TaskSpaceModel(robot)
    h = 1e-6
    for q, v, _ in random_states(robot, N_STATES, seed=1):
        Mdot = (ts.M_x(q + h * v) - ts.M_x(q - h * v)) / (2 * h)
        N = Mdot - 2 * ts.C_x(q, v)
        # central differences of M_x are accurate to ~1e-8 relative; skewness must hold to that level
        assert np.abs(N + N.T).max() < 1e-6 * max(1.0, np.abs(N).max())
        assert np.abs(N).max() > 1e-3  # the check is not vacuous


def test_taskspace_dynamics_reproduce_joint_space(robot: Robot) -> None:
    """Jᵀ(M_x ẍ + C_x ẋ + G_x) = M q̈ + C q̇ + g for ẍ = J q̈ + J̇ q̇ (Eq. 1 ↔ joint space)."""
    ts = TaskSpaceModel(robot)
    for q, v, a in random_states(robot, N_STATES, seed=2):
        J = ts.jacobian(q)
        xdd = J @ a + ts.jdot_qdot(q, v)
        F = ts.M_x(q) @ xdd + ts.C_x(q, v) @ (J @ v) + ts.G_x(q)
        tau = ts.mass_matrix(q) @ a + ts.coriolis_matrix(q, v) @ v + ts.gravity(q)
        assert np.allclose(J.T @ F, tau, rtol=1e-8, atol=1e-8 * np.abs(tau).max())
        assert np.allclose(tau, ts.rnea(q, v, a), rtol=1e-9, atol=1e-9)


def test_jdot_qdot_matches_jacobian_time_variation(robot: Robot) -> None:
    """J̇ q̇ from the frame's classical acceleration equals J̇(q, q̇) q̇ and a finite difference of J."""
    ts = TaskSpaceModel(robot)
    h = 1e-6
    for q, v, _ in random_states(robot, 10, seed=3):
        Jdot_fd = (ts.jacobian(q + h * v) - ts.jacobian(q - h * v)) / (2 * h)
        assert np.allclose(ts.jacobian_dot(q, v), Jdot_fd, atol=1e-6)
        assert np.allclose(ts.jdot_qdot(q, v), Jdot_fd @ v, atol=1e-6)


def test_regressor_times_parameters_is_rnea(robot: Robot) -> None:
    """Y_q π + armature ∘ q̈ reproduces RNEA to 1e-9 relative, for the nominal model and with a payload."""
    loaded = attach_payload(robot.model, robot.ee_frame_id, PAYLOAD)
    for model in (robot.model, loaded):
        ts = TaskSpaceModel(model, robot.ee_frame_id)
        pi = ts.nominal_parameters()
        for q, v, a in random_states(robot, N_STATES, seed=4):
            tau = ts.rnea(q, v, a)
            err = np.linalg.norm(ts.joint_torque_regressor(q, v, a) @ pi + model.armature * a - tau)
            assert err < 1e-9 * np.linalg.norm(tau)


def test_payload_columns_are_the_payload_torque(robot: Robot) -> None:
    """Y_payload θ_payload equals the change in RNEA torque caused by attaching the payload."""
    nominal = TaskSpaceModel(robot)
    loaded = TaskSpaceModel(attach_payload(robot.model, robot.ee_frame_id, PAYLOAD), robot.ee_frame_id)
    theta = payload_parameters(robot.model, robot.ee_frame_id, PAYLOAD)
    assert theta[0] == pytest.approx(PAYLOAD.mass)
    for q, v, a in random_states(robot, N_STATES, seed=5):
        d_tau = loaded.rnea(q, v, a) - nominal.rnea(q, v, a)
        Y = nominal.Y_theta(q, v, a, "payload", v_s=0.01)
        assert np.allclose(Y @ theta, d_tau, rtol=1e-9, atol=1e-9 * np.abs(d_tau).max())


def test_task_space_regressor_stacks_payload_and_friction(robot: Robot) -> None:
    """Y_x = J⁻ᵀ Y_θ and Jᵀ Y_x θ is the payload torque plus viscous and Coulomb friction."""
    ts = TaskSpaceModel(robot)
    v_s = 0.02
    fv, fc = np.linspace(0.5, 3.0, 6), np.linspace(1.0, 0.2, 6)
    theta = np.concatenate((payload_parameters(robot.model, robot.ee_frame_id, PAYLOAD), fv, fc))
    loaded = TaskSpaceModel(attach_payload(robot.model, robot.ee_frame_id, PAYLOAD), robot.ee_frame_id)
    names = parameter_names("payload+friction", list(robot.model.names[1:]))
    assert len(names) == theta.size == 22
    for q, v, a in random_states(robot, 10, seed=6):
        Y_x = ts.Y_x(q, v, a, "payload+friction", v_s)
        assert Y_x.shape == (6, 22)
        expected = loaded.rnea(q, v, a) - ts.rnea(q, v, a) + fv * v + fc * np.tanh(v / v_s)
        assert np.allclose(ts.jacobian(q).T @ Y_x @ theta, expected, atol=1e-8)
        assert np.allclose(ts.Y_x(q, v, a, "friction", v_s), Y_x[:, 10:])


def test_pose_error_is_on_SO3() -> None:
    """Eq. 2: the orientation error is log₃(R_d Rᵀ), exact for large rotations, not an Euler difference."""
    R = pin.rpy.rpyToMatrix(0.3, -0.2, 1.0)
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    R_d = pin.exp3(2.5 * axis) @ R
    e = pose_error(np.ones(3), R_d, np.zeros(3), R)
    assert np.allclose(e[:3], 1.0)
    assert np.allclose(e[3:], 2.5 * axis, atol=1e-12)


def test_ik_round_trip(robot: Robot) -> None:
    """IK from a nearby seed recovers random reachable poses to < 1e-9 m / rad."""
    ts = TaskSpaceModel(robot)
    rng = np.random.default_rng(7)
    for q_true, _, _ in random_states(robot, N_STATES, seed=8):
        p, R = ts.pose(q_true)
        result = ts.ik(p, R, q_true + rng.uniform(-0.15, 0.15, 6))
        assert result.success, result
        p_ik, R_ik = ts.pose(result.q)
        assert np.linalg.norm(p_ik - p) < 1e-9
        assert np.linalg.norm(pin.log3(R_ik @ R.T)) < 1e-9


def test_ik_reports_an_unreachable_pose(robot: Robot) -> None:
    """IK says it failed rather than returning a wrong pose when the target is out of reach."""
    ts = TaskSpaceModel(robot)
    p, R = ts.pose(robot.q_home)
    result = ts.ik(p + np.array([3.0, 0.0, 0.0]), R, robot.q_home, max_iter=100)
    assert not result.success
    assert result.position_error > 1.0


def test_singularity_measures_detect_a_stretched_arm(robot: Robot) -> None:
    """σ_min(J) collapses and the condition number explodes at a wrist singularity (q5 = 0 for UR, Puma)."""
    ts = TaskSpaceModel(robot)
    home = ts.singularity(robot.q_home)
    q = robot.q_home.copy()
    q[4] = 0.0
    singular = ts.singularity(q)
    assert home.sigma_min > 0.02 and home.condition < 100
    assert singular.sigma_min < 1e-8 and singular.condition > 1e6
    assert singular.manipulability < 1e-8 < home.manipulability


def test_exp3_batch_matches_pinocchio() -> None:
    """Batched Rodrigues equals pin.exp3 row by row, small angles included."""
    rng = np.random.default_rng(9)
    w = np.vstack((rng.normal(size=(50, 3)), 1e-10 * rng.normal(size=(5, 3)), np.zeros((1, 3))))
    for R, wi in zip(exp3_batch(w), w, strict=True):
        assert np.allclose(R, pin.exp3(wi), atol=1e-14)
