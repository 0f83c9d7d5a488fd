"""The paper's claims (docs/design.md §3), checked on UR5 and UR10 with default gains at 1 kHz.

* DARC tracks better than PD and the nonlinear controller under large parametric
  uncertainty and disturbances;
* its parameter estimates converge to the real values on an exciting path (promise B);
* V_s stays under the transient bound of promise A.
"""

from __future__ import annotations

import numpy as np
import pytest
from sims import run

from darc_cli.metrics import lyapunov, true_errors
from darc_cli.plants import PinocchioPlant

ROBOTS = ["ur5", "ur10"]


@pytest.mark.slow  # 12 runs of the paper's full paths
@pytest.mark.parametrize("robot", ROBOTS)
@pytest.mark.parametrize("scenario", ["payload", "payload+disturbance"])
def test_darc_halves_the_error_of_pd_and_nonlinear(robot: str, scenario: str) -> None:
    """Position-error RMS of darc ≤ 0.5 × nonlinear and ≤ 0.5 × pd (payload+friction set)."""
    rms = {
        kind: run(robot=robot, scenario=scenario, controller={"kind": kind, "parameters": "payload+friction"})
        .metrics.position_rms_mm
        for kind in ("pd", "nonlinear", "darc")
    }
    assert rms["darc"] <= 0.5 * rms["nonlinear"], rms
    assert rms["darc"] <= 0.5 * rms["pd"], rms
    assert rms["nonlinear"] < rms["pd"], rms  # model compensation helps even when fixed


@pytest.mark.parametrize("robot", ROBOTS)
def test_estimates_converge_to_the_real_payload(robot: str) -> None:
    """In `convergence`: mass within 2 %, first moments within 5 % or 1e-3 kg·m, late RMS < 0.05 mm."""
    result = run(robot=robot, scenario="convergence", controller={"kind": "darc"})
    trace = result.trace
    assert trace.completed
    names = list(trace.parameter_names)
    theta_hat, theta = trace.theta_hat[-1], trace.theta_true[-1]
    m = names.index("payload.m")
    assert abs(theta_hat[m] - theta[m]) <= 0.02 * theta[m]
    for axis in ("x", "y", "z"):
        i = names.index(f"payload.mc_{axis}")
        assert abs(theta_hat[i] - theta[i]) <= max(0.05 * abs(theta[i]), 1e-3), (axis, theta_hat[i], theta[i])
    e, _ = true_errors(result.robot, trace, result.desired)
    late = e[trace.steps_done // 2 :, :3]
    assert np.sqrt(np.mean(np.sum(late**2, axis=1))) * 1e3 < 0.05


@pytest.mark.parametrize("robot", ROBOTS)
def test_lyapunov_function_stays_under_the_transient_bound(robot: str) -> None:
    """Promise A: V_s(t) ≤ e^{−λt} V_s(0) + (ε/λ)(1 − e^{−λt}) from a perturbed start, ‖d‖ ≤ δ_d, θ in bounds.

    V_s uses the plant's true M_x. The bound is loose (ε = Σε_i is large against the
    errors it allows), so the test also checks the part that bites: V_s loses 90 % of its
    initial value within the time e^{−λt} takes to lose 10 %.
    """
    offset = [0.01, -0.01, 0.01, 0.02, -0.02, 0.02]
    result = run(robot=robot, scenario="payload", duration=3.0, plant={"initial_offset": offset})
    c = result.config.controller
    true_model = PinocchioPlant(result.robot, result.config, q0=result.desired.q_d[0]).model_loaded
    V, bound, lam = lyapunov(
        result.robot, result.trace, result.desired, np.array(c.K), np.array(c.Lambda), sum(c.epsilon), true_model
    )
    assert V[0] > 1e-2  # the start is really off the reference
    assert np.all(V <= bound * (1 + 1e-9))
    t10 = -np.log(0.9) / lam
    assert V[int(t10 * result.config.rate)] < 0.1 * V[0]
