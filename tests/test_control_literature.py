"""The literature's baselines (darc_cli/control/literature.py, measured.py): their theory, checked on runs."""

from __future__ import annotations

import numpy as np
import pytest

from darc_cli.config import resolve_config
from darc_cli.control import build_controller
from darc_cli.reference import desired_trajectory
from darc_cli.simulation import prepare, simulate
from darc_cli.taskspace import Payload, TaskSpaceModel, attach_payload, friction_torque, payload_parameters

RNG_SEED = 7


def _law_at(kind: str, parameters: str, k: int = 120):  # type: ignore[no-untyped-def]
    """A built controller after one update at step ``k`` from a perturbed state: its law and step hold that state."""
    cfg, robot = resolve_config(None, {"robot": "ur5", "controller": {"kind": kind, "parameters": parameters},
                                       "duration": 0.3})
    desired = desired_trajectory(robot, cfg.trajectory, cfg.rate, 0.3, parameters)
    ctrl = build_controller(robot, desired, cfg.controller)
    rng = np.random.default_rng(RNG_SEED)
    q = desired.q_d[k] + rng.normal(scale=0.02, size=6)
    v = rng.normal(scale=0.5, size=6)
    ctrl.update(k, k * cfg.dt, q, v)
    return ctrl, robot, q, v, rng


@pytest.mark.parametrize("parameters", ["payload", "payload+friction"])
def test_measured_terms_are_the_task_space_dynamics_at_any_reference_rates(parameters: str) -> None:
    """F_nom(x, ẋ, ẋ_r, ẍ_r) = M_x ẍ_r + C_x ẋ_r + G_x on the nominal model, for ẋ_r ≠ ẋ (Pinocchio's C)."""
    ctrl, robot, q, v, rng = _law_at("slotine-li", parameters)
    ts = TaskSpaceModel(robot)
    xr_dot, xr_ddot = rng.normal(size=6), rng.normal(size=6)
    F, Y = ctrl.law.measured.terms(ctrl.step, xr_dot, xr_ddot)
    expected = ts.M_x(q) @ xr_ddot + ts.C_x(q, v) @ xr_dot + ts.G_x(q)
    np.testing.assert_allclose(F, expected, rtol=0, atol=1e-10 * np.abs(expected).max())
    assert Y.shape == (6, len(ctrl.parameter_names))


def test_measured_terms_at_the_actual_rates_are_inverse_dynamics() -> None:
    """With ẋ_r = ẋ and ẍ_r = J q̈ + J̇ q̇ the measured terms are J⁻ᵀ rnea(q, q̇, q̈)."""
    ctrl, robot, q, v, rng = _law_at("arc", "payload")
    ts = TaskSpaceModel(robot)
    a = rng.normal(size=6)
    J = ts.jacobian(q)
    F, _ = ctrl.law.measured.terms(ctrl.step, J @ v, J @ a + ts.jdot_qdot(q, v))
    np.testing.assert_allclose(F, np.linalg.solve(J.T, ts.rnea(q, v, a)), rtol=0, atol=1e-10)


def test_measured_regressor_times_the_payload_is_the_payload_dynamics() -> None:
    """Y(x, ẋ, ẋ_r, ẍ_r) θ is what a payload adds to M_x ẍ_r + C_x ẋ_r + G_x: the regressor on the measured state."""
    ctrl, robot, q, v, rng = _law_at("slotine-li", "payload")
    payload = Payload(mass=2.3, com=np.array([0.01, -0.02, 0.06]), inertia=np.array([0.02, 0.03, 0.01, 0.001, 0.0,
                                                                                      -0.002]))
    theta = payload_parameters(robot.model, robot.ee_frame_id, payload)
    loaded = TaskSpaceModel(attach_payload(robot.model, robot.ee_frame_id, payload), robot.ee_frame_id)
    xr_dot, xr_ddot = rng.normal(size=6), rng.normal(size=6)
    F, Y = ctrl.law.measured.terms(ctrl.step, xr_dot, xr_ddot)
    expected = loaded.M_x(q) @ xr_ddot + loaded.C_x(q, v) @ xr_dot + loaded.G_x(q)
    np.testing.assert_allclose(F + Y @ theta, expected, rtol=0, atol=1e-10 * np.abs(expected).max())


def test_measured_friction_columns_are_the_friction_at_the_measured_rates() -> None:
    """The friction columns of Y times (f_v, f_c) are J⁻ᵀ(f_v q̇ + f_c tanh(q̇/v_s)) at the measured q̇."""
    ctrl, robot, q, v, rng = _law_at("slotine-li", "friction")
    _, Y = ctrl.law.measured.terms(ctrl.step, rng.normal(size=6), rng.normal(size=6))
    fv, fc = rng.uniform(1, 5, 6), rng.uniform(0.5, 2, 6)
    tau_f = friction_torque(v, fv, fc, robot.spec.friction.v_s)
    J = TaskSpaceModel(robot).jacobian(q)
    np.testing.assert_allclose(Y @ np.concatenate((fv, fc)), np.linalg.solve(J.T, tau_f), rtol=1e-12, atol=1e-12)


def _lyapunov(kind: str, duration: float = 1.5) -> tuple[np.ndarray, object]:
    """``V = ½ sᵀ M_x s + ½ θ̃ᵀ Γ⁻¹ θ̃`` along a run on the nominal plant, θ̂(0) off the truth (Γ > 0 entries)."""
    base = {"robot": "ur5", "scenario": "nominal", "duration": duration,
            "controller": {"kind": kind, "parameters": "payload"}}
    c = resolve_config(None, base)[0].controller
    lo, hi = np.array(c.theta_min), np.array(c.theta_max)
    start = np.clip(np.array(c.theta_nominal) + 0.3 * (hi - lo) * np.array([1, 0.5, -0.5, 0.5, 0, 0, 0, 0, 0, 0]),
                    lo, hi)
    prep = prepare(base | {"controller": base["controller"] | {"theta_nominal": start.tolist()}})
    result = simulate(prep)
    trace = result.trace
    rows = np.arange(0, trace.rows, 5)
    s = trace.s[rows]
    V_s = 0.5 * np.einsum("ki,kij,kj->k", s, TaskSpaceModel(prep.robot).M_x(trace.q[rows]), s)
    gamma = np.array(prep.config.controller.gamma)
    adapted = gamma > 0
    err = (trace.theta_hat[rows] - trace.theta_true[rows])[:, adapted]
    return V_s + 0.5 * np.sum(err**2 / gamma[adapted], axis=1), result


@pytest.mark.parametrize("kind", ["slotine-li", "arc", "darc"])
def test_lyapunov_function_does_not_increase_on_the_nominal_plant(kind: str) -> None:
    """Slotine–Li, ARC and DARC: V never rises by more than the integration error (1e-8 of V(0)) and falls."""
    V, result = _lyapunov(kind)
    assert result.completed  # type: ignore[attr-defined]
    assert np.diff(V).max() <= 1e-8 * V[0]
    assert V[-1] < 0.05 * V[0]


def test_dcal_lyapunov_function_falls_but_is_not_monotone_without_a_robust_term() -> None:
    """DCAL's V falls overall, but rises by far more than the integration error: the gap Δ between the model on the
    desired and on the actual trajectory is not dominated at these gains — what DARC's robust term removes."""
    V, result = _lyapunov("dcal")
    assert result.completed  # type: ignore[attr-defined]
    assert V[-1] < 0.1 * V[0]
    assert 1e-6 * V[0] < np.diff(V).max() < 0.02 * V[0]


def test_dcal_is_darc_without_robust_term_and_projection() -> None:
    """DCAL with k_e = 0 and DARC with k_e = 0, ε → ∞ (1e30) and bounds far away (±1e6) give the same run."""
    base = {"robot": "ur5", "scenario": "payload", "duration": 0.6}
    c = resolve_config(None, base)[0].controller
    dcal = simulate(base | {"controller": {"kind": "dcal", "k_e": 0.0}}).trace
    wide = {"kind": "darc", "k_e": 0.0, "epsilon": [1e30] * 6, "theta_min": [-1e6] * len(c.theta_min),
            "theta_max": [1e6] * len(c.theta_max)}
    darc = simulate(base | {"controller": wide}).trace
    assert np.abs(darc.F_s2).max() < 1e-12
    np.testing.assert_allclose(darc.tau_cmd, dcal.tau_cmd, rtol=0, atol=1e-9 * np.abs(dcal.tau_cmd).max())
    np.testing.assert_allclose(darc.theta_hat, dcal.theta_hat, rtol=0, atol=1e-9 * np.abs(dcal.theta_hat).max())


def test_arc_keeps_the_estimate_inside_its_bounds_and_slotine_li_need_not() -> None:
    """ARC projects θ̂ onto [θ_min, θ_max] (Eq. 9) whatever the truth; Slotine–Li and DCAL have no projection."""
    over = {"robot": "ur5", "scenario": "payload", "duration": 0.8, "plant": {"payload": {"mass": 5.0}}}
    c = resolve_config(None, over)[0].controller
    lo, hi = np.array(c.theta_min), np.array(c.theta_max)
    narrow = {"theta_min": lo.tolist(), "theta_max": np.minimum(hi, lo + 0.1 * (hi - lo)).tolist(),
              "theta_nominal": lo.tolist()}
    arc = simulate(over | {"controller": {"kind": "arc", **narrow}}).trace
    assert np.all(arc.theta_hat >= np.array(narrow["theta_min"]))
    assert np.all(arc.theta_hat <= np.array(narrow["theta_max"]))
    sl = simulate(over | {"controller": {"kind": "slotine-li", **narrow}}).trace
    assert np.any(sl.theta_hat > np.array(narrow["theta_max"]) + 1e-9)


def test_arc_robust_term_satisfies_the_robust_conditions_along_a_run() -> None:
    """ARC's F_s2 on the measured regressor: sᵀF_s2 ≥ 0 (ii) and sᵀ(−F_s2 − Y θ̃ + d) ≤ ε (i) at every step."""
    over = {"robot": "ur5", "scenario": "payload", "duration": 0.5, "controller": {"kind": "arc"}}
    prep = prepare(over)
    trace = simulate(prep).trace
    eps = float(np.sum(prep.config.controller.epsilon))
    s, F_s2 = trace.s, trace.F_s2
    assert np.all(np.einsum("ki,ki->k", s, F_s2) >= 0)
    # Y θ̃ is F_a − (what the true parameters would give): F_a(θ̂) − F_a(θ) = Y θ̃, recomputed per step
    law = prep.controller.law
    worst = -np.inf
    for k in range(0, trace.rows, 25):
        step = prep.controller.step
        prep.controller.update(k, trace.t[k], trace.q_meas[k], trace.v_meas[k])
        _, Y = law.measured.terms(step, *law.reference_rates(step))
        theta_err = trace.theta_hat[k] - trace.theta_true[k]
        worst = max(worst, float(s[k] @ (-F_s2[k] - Y @ theta_err + trace.d[k])))
    assert worst <= eps
