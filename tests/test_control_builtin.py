"""Controllers of docs/design.md §3: structure, projection, robust-term conditions, standalone use."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from sims import run

from darc_cli.config import resolve_config
from darc_cli.control import build_controller
from darc_cli.control.robust import robust_gains
from darc_cli.plants import PinocchioPlant
from darc_cli.reference import desired_trajectory
from darc_cli.simulation import prepare

ROBOTS = ["ur5", "ur10"]  # the paper-claim tests run on both
SCENARIOS = ["nominal", "payload", "disturbance", "payload+disturbance", "payload-change", "convergence"]


@pytest.mark.parametrize("robot", ROBOTS)
def test_nonlinear_is_darc_with_adaptation_off(robot: str) -> None:
    """With Γ = 0, `darc` equals `nonlinear` bit for bit (every trace array)."""
    gamma0 = tuple(0.0 for _ in range(22))
    darc = run(robot=robot, scenario="payload", duration=2.0, controller={"kind": "darc", "gamma": gamma0})
    nonlinear = run(robot=robot, scenario="payload", duration=2.0, controller={"kind": "nonlinear"})
    for name, value in darc.arrays().items():
        assert np.array_equal(value, nonlinear.arrays()[name]), name


@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("kind", ["nonlinear", "darc", "computed-torque"])
def test_model_based_controllers_track_an_exact_model(robot: str, kind: str) -> None:
    """Zero mismatch, no disturbance: every model-based controller tracks to < 1e-3 mm RMS."""
    result = run(robot=robot, scenario="nominal", controller={"kind": kind})
    assert result.trace.completed
    assert result.metrics.position_rms_mm < 1e-3
    assert result.metrics.position_max_mm < 2e-3


def test_pd_without_gravity_compensation_sags() -> None:
    """`gravity_compensation = false` turns PD's nominal G_x off, and the arm sags far more."""
    with_g = run(robot="ur5", scenario="nominal", duration=3.0, controller={"kind": "pd"})
    without = run(robot="ur5", scenario="nominal", duration=3.0,
                  controller={"kind": "pd", "gravity_compensation": False})
    assert without.metrics.position_rms_mm > 5 * with_g.metrics.position_rms_mm


@pytest.mark.slow  # every scenario at full length; the projection is also checked on a short run below
@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("robot", ROBOTS)
def test_estimates_never_leave_the_bounds(scenario: str, robot: str) -> None:
    """θ̂ ∈ [θ_min, θ_max] at every step of every scenario (discontinuous projection, §3)."""
    trace = run(robot=robot, scenario=scenario, controller={"kind": "darc"}).trace
    assert np.all(trace.theta_hat >= trace.theta_min) and np.all(trace.theta_hat <= trace.theta_max)


@pytest.mark.parametrize("robot", ROBOTS)
def test_projection_holds_when_the_truth_is_outside_the_bounds(robot: str) -> None:
    """A true mass (60 % of the rated payload) above θ_max,m = 1 kg: θ̂_m sticks to the bound, never passes it."""
    cfg, _ = resolve_config(None, {"robot": robot, "scenario": "payload"})
    theta_max = list(cfg.controller.theta_max)
    theta_max[0] = 1.0
    trace = run(robot=robot, scenario="payload", duration=4.0,
                controller={"kind": "darc", "theta_max": theta_max}).trace
    assert trace.theta_true[0, 0] == pytest.approx(cfg.plant.payload.mass) and cfg.plant.payload.mass > 1.0
    assert trace.theta_hat[:, 0].max() == 1.0  # reached, exactly, and not exceeded
    assert np.all(trace.theta_hat <= np.array(theta_max))


@pytest.mark.parametrize("robot", ROBOTS)
def test_robust_term_is_dissipative_and_meets_condition_i(robot: str) -> None:
    """sᵀF_s2 ≥ 0 at every step, and sᵀ(−F_s2 − Y_d θ̃ + d) ≤ ε whenever |d_i| ≤ δ_d,i and θ ∈ bounds."""
    cfg, _ = resolve_config(None, {"robot": robot, "scenario": "payload"})
    wrench = tuple(0.9 * x for x in cfg.controller.delta_d)
    result = run(robot=robot, scenario="payload", duration=6.0,
                 disturbance={"kind": "sine", "wrench": wrench, "frequency": 0.7})
    trace, desired, c = result.trace, result.desired, result.config.controller
    n = trace.steps_done
    assert np.all(np.abs(trace.d) <= np.array(c.delta_d))
    assert np.all((trace.theta_true >= np.array(c.theta_min)) & (trace.theta_true <= np.array(c.theta_max)))
    s = trace.s
    assert np.all(np.einsum("ki,ki->k", s, trace.F_s2) >= 0)
    theta_tilde = trace.theta_true - trace.theta_hat
    uncertainty = -np.einsum("kip,kp->ki", desired.Y_d[:n], theta_tilde) + trace.d
    lhs = np.einsum("ki,ki->k", s, -trace.F_s2 + uncertainty)
    assert lhs.max() <= sum(c.epsilon)
    assert np.abs(trace.F_s2).max() > 0  # the term is active, the check is not vacuous


def test_robust_gain_bounds_the_uncertainty_over_the_box() -> None:
    """h_i = |Y_d,i|(θ_max − θ_min) + δ_d,i is the exact worst case of |(Y_d θ̃)_i + d_i| over the box."""
    rng = np.random.default_rng(3)
    Y = rng.normal(size=(1, 6, 5))
    lo, hi = -rng.uniform(0.1, 1, 5), rng.uniform(0.1, 1, 5)
    delta, eps = rng.uniform(0, 1, 6), rng.uniform(0.1, 1, 6)
    k_s2, h = robust_gains(Y, lo, hi, delta, eps)
    corners = np.array(np.meshgrid(*[[a - b, b - a] for a, b in zip(lo, hi, strict=True)])).reshape(5, -1).T
    worst = np.abs(corners @ Y[0].T).max(axis=0) + delta
    assert np.allclose(h[0], worst)
    assert np.allclose(k_s2[0], h[0] ** 2 / (4 * eps))


@pytest.mark.parametrize("robot", ROBOTS)
def test_controller_drives_a_hand_written_loop(robot: str) -> None:
    """`controller(t, q, q̇) → τ` in a plain loop reproduces the simulated torques bit for bit."""
    reference = run(robot=robot, scenario="payload", duration=1.0, controller={"kind": "darc"})
    prep = prepare(reference.config)
    controller, plant = prep.controller, prep.plant
    controller.reset()
    dt = reference.config.dt
    for k in range(reference.trace.steps_done):
        q, v = plant.measure(k)
        tau = controller(k * dt, q, v)
        tau_applied, _ = plant.saturate(tau)
        assert np.array_equal(tau, reference.trace.tau_cmd[k]), k
        plant.step(k, tau_applied)


def test_controller_owns_its_model() -> None:
    """The controller's Pinocchio model is its own copy: the plant's payload never reaches it."""
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 1.0})
    assert prep.controller.model is not prep.robot.model
    assert prep.controller.model.inertias[6].mass == pytest.approx(prep.robot.model.inertias[6].mass)
    assert prep.plant.model_loaded.inertias[6].mass == pytest.approx(prep.robot.model.inertias[6].mass + 3.0)


@pytest.mark.parametrize("robot", ROBOTS)
def test_same_seed_same_bits_other_seed_other_noise(robot: str) -> None:
    """Same config and seed → identical trace; another seed → different noise and disturbance."""
    a = run(robot=robot, scenario="payload+disturbance", duration=2.0, seed=1)
    b = run(robot=robot, scenario="payload+disturbance", duration=2.0, seed=1, controller={"kind": "darc"})
    c = run(robot=robot, scenario="payload+disturbance", duration=2.0, seed=2)
    for name, value in a.arrays().items():
        assert np.array_equal(value, b.arrays()[name]), name
    assert not np.array_equal(a.trace.v_meas - a.trace.v, c.trace.v_meas - c.trace.v)
    assert not np.array_equal(a.trace.d, c.trace.d)


def test_computed_torque_is_inverse_dynamics_of_the_commanded_acceleration() -> None:
    """τ_ct = M(q) q̈* + C q̇ + g with q̈* = J⁻¹(ẍ_d + K_d ė + K_p e − J̇ q̇), computed independently."""
    cfg, robot = resolve_config(None, {"robot": "ur5", "controller": {"kind": "computed-torque"}, "duration": 1.0})
    desired = desired_trajectory(robot, cfg.trajectory, cfg.rate, 1.0, cfg.controller.parameters)
    ctrl = build_controller(robot, desired, cfg.controller)
    model, data = robot.model, robot.model.createData()
    rng = np.random.default_rng(0)
    for k in (10, 400, 900):
        q = desired.q_d[k] + rng.normal(scale=0.01, size=6)
        v = desired.qd_dot[k] + rng.normal(scale=0.05, size=6)
        out = ctrl.update(k, k * cfg.dt, q, v)
        J = pin.computeFrameJacobian(model, data, q, robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
        pin.forwardKinematics(model, data, q, v, np.zeros(6))
        jdqd = pin.getFrameClassicalAcceleration(model, data, robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED).vector
        a = desired.xd_ddot
        mid = 0.5 * (a + np.vstack((a[1:], a[-1:])))  # the hold-interval mean ẍ_d
        xdd = mid[k] + np.array(cfg.controller.ct_Kd) * out.e_dot + np.array(cfg.controller.ct_Kp) * out.e
        a = np.linalg.solve(J, xdd - jdqd)
        M = pin.crba(model, data, q)
        M = np.triu(M) + np.triu(M, 1).T
        C = pin.computeCoriolisMatrix(model, data, q, v)
        expected = M @ a + C @ v + pin.computeGeneralizedGravity(model, data, q)
        assert np.allclose(out.tau, expected, atol=1e-9)


def test_plant_is_separate_from_the_controller() -> None:
    """The plant holds its own models; the controller's update never reads plant state."""
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 1.0})
    assert isinstance(prep.plant, PinocchioPlant)
    assert prep.plant.model_loaded is not prep.controller.model
    assert not any(value is prep.plant for value in vars(prep.controller).values())
