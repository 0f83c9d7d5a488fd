"""Identifiability diagnostic, predicted convergence, convergence metrics, batch least squares (docs/design.md §8).

Module under test: darc_cli/identification.py (and the convergence metrics of
darc_cli/metrics.py, the plant's friction law of darc_cli/plants/, `darc identify`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from darc_cli.identification import (
    default_bounds,
    describe_combination,
    excitation,
    identifiability,
    identify,
    predict_convergence,
    settle_times,
)
from darc_cli.metrics import convergence_metrics, settle_window
from darc_cli.reference import desired_trajectory, reference_for
from darc_cli.robot import load_robot
from darc_cli.taskspace import friction_regressor

NAMES4 = ("p0", "p1", "p2", "p3")


def _random_regressor(seed: int, n: int = 400, p: int = 4) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, 6, p))


# --------------------------------------------------------------------------
# The diagnostic on constructed regressors
# --------------------------------------------------------------------------


def test_a_hidden_combination_is_flagged_although_every_diagonal_entry_is_large() -> None:
    """p2 = 0.8·p0 + 0.5·p1 in the regressor: every Wᵢᵢ is large, yet the diagnostic names the lost combination."""
    Y = _random_regressor(1)
    Y[:, :, 2] = 0.8 * Y[:, :, 0] + 0.5 * Y[:, :, 1]
    ex = identifiability(Y, 0.01, NAMES4, np.ones(4))
    diag = np.diag(ex.W)
    assert diag.min() > 0.5 * diag.max()  # the old diagonal test would call every parameter excited
    assert not ex.persistently_exciting
    assert set(ex.poorly_excited) == {"p0", "p1", "p2"} and "p3" not in ex.poorly_excited
    assert ex.ratio[3] > 0.9 and max(ex.ratio[:3]) < 1e-9
    assert math.isinf(ex.condition)
    (combo,) = ex.combinations
    # the unobserved direction of the scaled parameters is (0.8, 0.5, −1, 0)/‖·‖
    expected = np.array([0.8, 0.5, -1.0, 0.0]) / np.linalg.norm([0.8, 0.5, -1.0])
    assert abs(abs(combo.vector @ expected) - 1.0) < 1e-9
    assert combo.text == "p2 − 0.80 p0 − 0.50 p1" or combo.text == "−p2 + 0.80 p0 + 0.50 p1"


def test_a_nearly_hidden_combination_is_named_barely_excited() -> None:
    """p2 ≈ 0.8·p0 + 0.5·p1 up to 1e-3: finite condition number, weak combination named, p3 fine."""
    Y = _random_regressor(2)
    Y[:, :, 2] = 0.8 * Y[:, :, 0] + 0.5 * Y[:, :, 1] + 1e-3 * _random_regressor(3)[:, :, 0]
    ex = identifiability(Y, 0.01, NAMES4, np.ones(4))
    assert 1e5 < ex.condition < 1e9
    assert len(ex.combinations) == 1 and "p2" in ex.combinations[0].text and "p0" in ex.combinations[0].text
    assert "p3" not in ex.combinations[0].text and ex.ratio[3] > 0.9


def test_a_well_excited_regressor_is_not_flagged() -> None:
    """Independent random columns: nothing poorly excited, no combination, cond(W) near 1, ratios near 1."""
    ex = identifiability(_random_regressor(4), 0.01, NAMES4, np.ones(4))
    assert ex.persistently_exciting and ex.poorly_excited == () and ex.combinations == () and ex.correlated == ()
    assert ex.condition < 1.5 and ex.ratio.min() > 0.95


def test_scaling_by_bound_widths_changes_units_not_identifiability() -> None:
    """Scaling column i by wᵢ multiplies Wᵢⱼ by wᵢwⱼ; the kept-information ratios do not change."""
    Y = _random_regressor(5)
    Y[:, :, 1] += 0.9 * Y[:, :, 0]
    w = np.array([2.0, 0.1, 5.0, 1.0])
    plain, scaled = identifiability(Y, 0.01, NAMES4, np.ones(4)), identifiability(Y, 0.01, NAMES4, w)
    assert np.allclose(scaled.W, plain.W * np.outer(w, w))
    assert np.allclose(scaled.ratio, plain.ratio)
    # correlation ρ = 0.9/√1.81 between columns 0 and 1: each keeps 1 − ρ² ≈ 0.55 of its information
    assert abs(plain.ratio[0] - (1 - 0.81 / 1.81)) < 0.05 and plain.ratio[3] > 0.9


def test_joint_information_is_the_inverse_of_the_inverse_diagonal() -> None:
    """1/[W⁻¹]ᵢᵢ computed independently with numpy.linalg.inv."""
    Y = _random_regressor(6)
    Y[:, :, 3] += 0.5 * Y[:, :, 1]
    ex = identifiability(Y, 0.02, NAMES4, np.ones(4))
    W = sum(Yk.T @ Yk for Yk in Y) * 0.02
    assert np.allclose(ex.joint, 1.0 / np.diag(np.linalg.inv(W)), rtol=1e-9)
    assert np.allclose(ex.alone, np.diag(W), rtol=1e-12)


def test_combinations_read_with_the_largest_term_first() -> None:
    """A direction in words: largest coefficient 1, signs and two decimals, small terms dropped."""
    assert describe_combination(np.array([0.6, -0.48, 0.01, 0.0]), NAMES4) == "p0 − 0.80 p1"
    assert describe_combination(np.array([0.1, 0.0, -0.7, 0.7]), NAMES4) == "p2 − p3 − 0.14 p0"


# --------------------------------------------------------------------------
# The diagnostic on real paths
# --------------------------------------------------------------------------


@pytest.mark.parametrize(("path", "parameter_set", "hidden"), [
    ("waypoints", "payload", "payload.mc_y"),  # the miss: m·c_y looked excited on its diagonal
    ("circle", "payload+friction", "fv.shoulder_pan_joint"),
])
def test_real_paths_hide_a_parameter_the_diagonal_calls_excited(private_cache, path: str, parameter_set: str,
                                                                 hidden: str) -> None:
    """ur5: Wᵢᵢ passes the old test (≥ 1e-3 of the largest), the information left once the others are estimated
    does not (< 1e-3), and the parameter is named poorly excited; the mass is not."""
    robot = load_robot("ur5")
    traj, _ = reference_for(robot, path)
    d = desired_trajectory(robot, path, 100.0, traj.duration, parameter_set)
    lo, hi, _, _ = default_bounds(robot, parameter_set)
    ex = excitation(d, hi - lo)
    i = ex.names.index(hidden)
    assert ex.alone[i] >= 1e-3 * ex.alone.max()  # the diagonal entry alone looks excited
    assert ex.relative[i] < 1e-3 and ex.ratio[i] < 0.5
    assert hidden in ex.poorly_excited and "payload.m" not in ex.poorly_excited


def test_designed_path_is_ten_times_better_conditioned_than_lissajous(private_cache) -> None:
    """Shipped excite-ur5 / excite-ur10: scaled cond(W) of payload+friction ≥ 10× smaller than lissajous's."""
    for name in ("ur5", "ur10"):
        robot = load_robot(name)
        lo, hi, _, _ = default_bounds(robot, "payload+friction")
        conds = {}
        for path in ("lissajous", f"excite-{name}"):
            traj, _ = reference_for(robot, path)
            d = desired_trajectory(robot, path, 100.0, traj.duration, "payload+friction")
            conds[path] = excitation(d, hi - lo).condition
        assert conds[f"excite-{name}"] * 10 <= conds["lissajous"], (name, conds)


# --------------------------------------------------------------------------
# Predicted convergence
# --------------------------------------------------------------------------


def test_prediction_of_a_decoupled_law_is_the_exponential() -> None:
    """Y diagonal and constant: θ̃ᵢ = θ̃ᵢ(0) e^{−γᵢ yᵢ²/K t}, time constant K/(γᵢ yᵢ²), settle at ln(1/x)·τ."""
    n, dt = 20000, 1e-3
    y = np.array([2.0, 1.0, 0.5, 3.0])
    Y = np.zeros((n, 6, 4))
    for i in range(4):
        Y[:, i, i] = y[i]
    gamma, K = np.array([10.0, 20.0, 40.0, 5.0]), 50.0
    pred = predict_convergence(Y, dt, NAMES4, gamma, np.full((n, 6), K), np.ones(4))
    tau = K / (gamma * y**2)
    assert np.allclose(pred.time_constants, tau, rtol=1e-9)
    assert np.allclose(pred.error[-1], np.exp(-n * dt / tau), rtol=1e-9)
    for i, name in enumerate(NAMES4):
        expected = math.log(1 / 0.05) * tau[i]
        got = pred.settle[0.05][name]
        assert got is not None and abs(got - expected) <= 0.011, (name, got, expected)


def test_unadapted_parameters_never_converge_in_the_prediction() -> None:
    """Γᵢ = 0: infinite time constant, error stays, never settles."""
    Y = _random_regressor(7, n=500)
    pred = predict_convergence(Y, 1e-3, NAMES4, np.array([1.0, 1.0, 0.0, 1.0]), np.full((500, 6), 10.0),
                               np.ones(4))
    assert math.isinf(pred.time_constants[2]) and pred.error[-1, 2] == 1.0 and pred.settle[0.1]["p2"] is None


# --------------------------------------------------------------------------
# Convergence metrics from plain arrays
# --------------------------------------------------------------------------


def _estimates() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = np.arange(10000) * 1e-3  # 10 s
    truth = np.tile([2.0, 0.0, 1.0, 5.0], (t.size, 1))
    hat = truth.copy()
    hat[:, 0] += 2.0 * np.exp(-t)  # decays: within 5 % (0.1) after ln 20 s
    hat[:, 1] = 0.3 * np.exp(-t / 2)  # θ = 0: judged against the width 1.0
    hat[:, 2] += np.where(t < 9.99, 0.5, 0.0)  # in tolerance only on its last 10 ms: never settled
    hat[:, 3] = np.where(t < 5.0, 10.0, 5.0)  # on its upper bound for 5 s, then exact
    return t, hat, truth, np.array([0.0, -0.5, 0.0, 0.0]), np.array([5.0, 0.5, 2.0, 10.0])


def test_settle_time_is_when_the_error_stays_within_tolerance_until_the_end() -> None:
    """Exponential decays settle at ln(e₀/x·ref)·τ; a last-moment arrival is None; near-zero θ uses the width."""
    t, hat, truth, lo, hi = _estimates()
    m = convergence_metrics(t, hat, truth, lo, hi, NAMES4)
    assert abs(m["parameter_settle_5pct_s"]["p0"] - math.log(2.0 / 0.1)) < 2e-3
    assert abs(m["parameter_settle_2pct_s"]["p0"] - math.log(2.0 / 0.04)) < 2e-3
    assert abs(m["parameter_settle_10pct_s"]["p1"] - 2 * math.log(0.3 / 0.1)) < 2e-3  # 10 % of width 1.0
    assert m["parameter_settle_10pct_s"]["p2"] is None  # the final sample alone is no convergence
    assert m["parameter_settle_2pct_s"]["p3"] == pytest.approx(5.0)


def test_a_settle_window_tie_does_not_hang_on_the_clocks_last_bit() -> None:
    """Entering the tolerance exactly one window before the end settles on the run's clock and on a host's
    drifted clock alike (the tie is decided with a tolerance, not by rounding)."""
    dt = 1e-3
    clocks = {f"{name} {n}": t for n in (705, 834, 1000, 20000)
              for name, t in (("exact", np.arange(n) * dt), ("drifted", np.cumsum(np.full(n, dt / 4)) * 4 - dt))}
    for name, t in clocks.items():
        n = t.size
        window = settle_window(n, t)
        start = n - 1 - round(window / dt)  # the error is within tolerance from here, exactly a window before the end
        rel = np.where(np.arange(n) < start, 1.0, 0.0)[:, None]
        assert settle_times(t, rel, 0.05, ("p",), window)["p"] == pytest.approx(t[start]), name
        late = np.where(np.arange(n) < start + 1, 1.0, 0.0)[:, None]  # a step later: short of the window
        assert settle_times(t, late, 0.05, ("p",), window)["p"] is None, name


def test_last_quarter_error_and_share_on_a_bound() -> None:
    """Time-averaged relative error over the last quarter; share of the run on a projection bound."""
    t, hat, truth, lo, hi = _estimates()
    m = convergence_metrics(t, hat, truth, lo, hi, NAMES4)
    late = t >= 7.5
    assert m["parameter_error_last_quarter"]["p0"] == pytest.approx(np.mean(np.exp(-t[late])), rel=1e-9)
    assert m["parameter_error_last_quarter"]["p3"] == 0.0
    assert m["parameter_on_bound_share"]["p3"] == pytest.approx(0.5)
    assert m["parameter_on_bound_share"]["p0"] == 0.0


def test_never_settled_flattens_to_nan_for_compare_and_campaign_tables() -> None:
    """flat_metrics spreads the per-parameter convergence dicts; a None (never settled) reads NaN, not 0."""
    from darc_cli.compare import flat_metrics

    t, hat, truth, lo, hi = _estimates()
    flat = flat_metrics({"metrics": convergence_metrics(t, hat, truth, lo, hi, NAMES4)})
    assert math.isnan(flat["parameter_settle_10pct_s[p2]"])
    assert flat["parameter_settle_2pct_s[p3]"] == pytest.approx(5.0)
    assert flat["parameter_on_bound_share[p3]"] == pytest.approx(0.5)


# --------------------------------------------------------------------------
# The plant's friction law and the regressor's span (docs/design.md §8)
# --------------------------------------------------------------------------


def test_the_plant_coulomb_law_is_the_regressor_column_of_the_actual_velocity() -> None:
    """Plant friction torque = friction_regressor(q̇, v_s) · (f_v, f_c) exactly; another coulomb_v_s leaves the span."""
    from darc_cli.config import resolve_config
    from darc_cli.plants import PinocchioPlant

    cfg, robot = resolve_config(None, {"scenario": "payload", "duration": 0.01})
    q, zero, v_s = robot.q_home, np.zeros(6), robot.spec.friction.v_s
    velocities = np.random.default_rng(0).uniform(-0.1, 0.1, (40, 6))  # many samples near the reversals
    theta_f = np.concatenate([cfg.plant.viscous, cfg.plant.coulomb])

    def plant_friction(plant: PinocchioPlant) -> np.ndarray:
        return np.array([-plant.joint_force(plant.model_empty, plant.data_empty, 0, zero, q, v, v / plant.v_s)
                         for v in velocities])

    columns = np.array([friction_regressor(v, v_s) for v in velocities])  # (40, 6, 12)
    assert np.array_equal(plant_friction(PinocchioPlant(robot, cfg, q)), columns @ theta_f)
    other_cfg = cfg.model_copy(update={"plant": cfg.plant.model_copy(update={"coulomb_v_s": 5 * v_s})})
    off = plant_friction(PinocchioPlant(robot, other_cfg, q))
    fit, *_ = np.linalg.lstsq(columns.reshape(-1, 12), off.ravel(), rcond=None)
    assert np.abs(columns.reshape(-1, 12) @ fit - off.ravel()).max() > 0.3  # best fit misses: not in the span


# --------------------------------------------------------------------------
# Batch least squares
# --------------------------------------------------------------------------


def test_least_squares_recovers_the_truth_from_the_plant_state(private_cache) -> None:
    """`identification` on ur5 for 6 s: LS on (q, q̇, τ) recovers mass, first moments and friction to 0.5 %."""
    from sims import run

    result = run(robot="ur5", scenario="identification", duration=6.0)
    tr = result.trace
    c = result.config.controller
    fit = identify(result.robot, c.parameters, tr.t, tr.q, tr.v, tr.tau, np.array(c.theta_max) - c.theta_min)
    truth = tr.theta_true[-1]
    names = list(fit.names)
    for name in ("payload.m", "payload.mc_x", "payload.mc_y", "payload.mc_z", *(n for n in names if "." in n
                                                                                 and n[:3] in ("fv.", "fc."))):
        i = names.index(name)
        assert abs(fit.theta[i] - truth[i]) <= 5e-3 * max(abs(truth[i]), 0.01), (name, fit.theta[i], truth[i])
    assert fit.residual_rms < 1e-2


@pytest.mark.process
def test_darc_identify_prints_least_squares_beside_darc_and_the_truth(tmp_path) -> None:
    """`darc simulate` (real MCAP) then `darc identify RUN`: a table of truth / LS / darc; the LS mass is right."""
    from typer.testing import CliRunner

    from darc_cli.cli import app
    from darc_cli.cli.identify import identify_run

    runner = CliRunner()
    sim = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(tmp_path), "-s", "identification",
                              "--duration", "2"])
    assert sim.exit_code == 0, sim.output
    (folder,) = list(tmp_path.iterdir())
    result = runner.invoke(app, ["identify", str(folder)], terminal_width=200)
    assert result.exit_code == 0, result.output
    for needle in ("least squares", "darc final", "payload.m", "fc.wrist_3_joint", "forward difference"):
        assert needle in result.output, needle
    out = identify_run(str(folder))
    i = out["names"].index("payload.m")
    assert abs(out["least_squares"][i] - out["truth"][i]) < 0.005 * out["truth"][i]
    summary = (folder / "summary.json").read_text()
    assert "parameter_settle_5pct_s" in summary and "parameter_on_bound_share" in summary
    bad = runner.invoke(app, ["identify", str(tmp_path / "nope")])
    assert bad.exit_code == 2 and "Traceback" not in bad.output


# --------------------------------------------------------------------------
# The paper's convergence claim under real friction (slow: 30 s simulated per run)
# --------------------------------------------------------------------------

ROBOTS = ["ur5", "ur10"]
FRICTION_PREFIXES = ("fv.", "fc.")


def _identification(robot: str, scenario: str = "identification", kind: str = "darc"):  # type: ignore[no-untyped-def]
    from sims import run

    return run(robot=robot, scenario=scenario, trajectory=f"excite-{robot}", controller={"kind": kind})


def _rel_errors(result) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[no-untyped-def]
    """|θ̂ − θ| / ref per step (ref = |θ|, or the bound width for θ ≈ 0: the metric's rule) and the scale."""
    tr = result.trace
    width = tr.theta_max - tr.theta_min
    scale = np.abs(tr.theta_true[0])
    scale = np.where(scale >= 0.01 * width, scale, width)
    return np.abs(tr.theta_hat - tr.theta_true) / scale, scale


def _settle(result, tol: float) -> dict[str, float | None]:  # type: ignore[no-untyped-def]
    from darc_cli.identification import settle_times
    from darc_cli.metrics import MIN_WINDOW_S, MIN_WINDOW_SHARE

    rel, _ = _rel_errors(result)
    window = max(MIN_WINDOW_S, MIN_WINDOW_SHARE * result.metrics.duration)
    return settle_times(result.trace.t, rel, tol, result.trace.parameter_names, window)


def _claims(result, factor: float) -> dict[str, float | None]:  # type: ignore[no-untyped-def]
    """Settle times of the claims: mass within 2 %, first moments 5 %, friction 10 % (× factor)."""
    names = result.trace.parameter_names
    mass, moment, friction = _settle(result, 0.02 * factor), _settle(result, 0.05 * factor), _settle(result,
                                                                                                    0.10 * factor)
    out = {"payload.m": mass["payload.m"]}
    out |= {f"payload.mc_{a}": moment[f"payload.mc_{a}"] for a in "xyz"}
    out |= {n: friction[n] for n in names if n.startswith(FRICTION_PREFIXES)}
    return out


@pytest.mark.slow
@pytest.mark.parametrize("robot", ROBOTS)
def test_identification_estimates_converge_and_stay(robot: str) -> None:
    """`identification`: mass within 2 %, m·c within 5 %, every f_v and f_c within 10 %, each from a time < 30 s on."""
    result = _identification(robot)
    assert result.completed and result.metrics.duration == pytest.approx(30.0)
    settle = _claims(result, 1.0)
    never = [n for n, t in settle.items() if t is None]
    assert not never, (never, settle)
    assert max(settle.values()) < 29.0, settle  # type: ignore[type-var]
    m = result.metrics  # the summary's own metric says the same for the mass (2 %)
    assert m.parameter_settle_2pct_s["payload.m"] == pytest.approx(settle["payload.m"])
    # inertia components: not claimed; their late errors are stated in HELPER_README (measured: 1.5–48 %)
    rel, _ = _rel_errors(result)
    inertia = [i for i, n in enumerate(result.trace.parameter_names) if ".I_" in n]
    assert np.all(np.isfinite(rel[:, inertia]))


@pytest.mark.slow
@pytest.mark.parametrize("robot", ROBOTS)
def test_identification_noisy_converges_within_twice_the_tolerances(robot: str) -> None:
    """`identification-noisy` (quantized encoders, noisy velocity): the same claims within 4 % / 10 % / 20 %."""
    result = _identification(robot, "identification-noisy")
    assert result.completed
    settle = _claims(result, 2.0)
    never = [n for n, t in settle.items() if t is None]
    assert not never, (never, settle)


@pytest.mark.slow
@pytest.mark.parametrize("robot", ROBOTS)
def test_predicted_convergence_times_match_the_measured_ones(robot: str) -> None:
    """Linearized law (θ̃̇ = −Γ Y_dᵀ K_eff⁻¹ Y_d θ̃, projection applied) vs the run: settle times within a factor 2.

    Holds for the mass and every first moment on both robots and every friction coefficient on ur10.
    On ur5 two Coulomb coefficients settle at 10 % 2.6× later than predicted (measured): the plant's
    tanh(q̇/v_s) flips at the actual velocity reversal, the regressor's at the desired one, and each
    reversal kicks f̂_c (docs/design.md §8); their bound here is 3×, stated, not hidden.
    """
    from darc_cli.identification import robot_prediction

    result = _identification(robot)
    c, tr = result.config.controller, result.trace
    theta = tr.theta_true[0]
    _, scale = _rel_errors(result)
    pred = robot_prediction(result.robot, result.desired, np.array(c.theta_nominal) - theta, scale,
                            np.array(c.gamma), np.array(c.theta_min), np.array(c.theta_max), np.array(c.K),
                            np.array(c.epsilon), np.array(c.delta_d), theta=theta)
    measured = _claims(result, 1.0)
    tol = {"payload.m": 0.02} | {f"payload.mc_{a}": 0.05 for a in "xyz"}
    ratios = {}
    for name, t_meas in measured.items():
        t_pred = pred.settle[tol.get(name, 0.10)][name]
        assert t_pred is not None and t_meas is not None, (name, t_pred, t_meas)
        ratios[name] = t_meas / t_pred
    for name, r in ratios.items():
        bound = 3.0 if robot == "ur5" and name.startswith("fc.") else 2.0
        assert 1 / bound <= r <= bound, (name, r, ratios)
    assert sum(not 0.5 <= r <= 2.0 for r in ratios.values()) <= 2, ratios


@pytest.mark.slow
@pytest.mark.parametrize("robot", ROBOTS)
def test_tracking_on_the_designed_path_still_halves_pd_and_nonlinear(robot: str) -> None:
    """On excite-<robot> in `identification`: position RMS of darc ≤ 0.5 × pd and ≤ 0.5 × nonlinear."""
    rms = {kind: _identification(robot, kind=kind).metrics.position_rms_mm for kind in ("pd", "nonlinear", "darc")}
    assert rms["darc"] <= 0.5 * rms["pd"], rms
    assert rms["darc"] <= 0.5 * rms["nonlinear"], rms


@pytest.mark.slow
@pytest.mark.parametrize("robot", ROBOTS)
def test_truth_outside_the_span_gives_bounded_error(robot: str) -> None:
    """Plant Coulomb v_s 5× the regressor's: mass still within 5 % from 25 s on, tracking ≤ 1.25 × the in-span run.

    The rest is bounded by the projection, not convergent: measured last-quarter errors are stated in
    HELPER_README (first moments 2–40 %, friction up to ≈ 100 %).
    """
    result = _identification(robot, "identification-not-in-span")
    in_span = _identification(robot)
    assert result.completed
    assert _settle(result, 0.05)["payload.m"] is not None and _settle(result, 0.05)["payload.m"] < 25.0
    assert result.metrics.position_rms_mm <= 1.25 * in_span.metrics.position_rms_mm
    tr = result.trace
    assert np.all(tr.theta_hat >= tr.theta_min - 1e-12) and np.all(tr.theta_hat <= tr.theta_max + 1e-12)


def test_a_nan_error_never_counts_as_settled() -> None:
    """An estimate that turned NaN (diverged) is outside every tolerance: the whole-series settle time and the
    streamed tracker alike say it has not settled, and a NaN before the last steps resets the settle time."""
    from darc_cli.metrics_online import SettleTracker

    t = np.arange(4000) * 1e-3
    for where in (slice(3990, None), slice(1000, 1001)):
        rel = np.zeros((t.size, 1))
        rel[where] = np.nan
        whole = settle_times(t, rel, 0.05, ("p",), 0.5)["p"]
        tracker = SettleTracker(("p",), (0.05,))
        for k in range(0, t.size, 1000):
            tracker.add(t[k : k + 1000], rel[k : k + 1000])
        streamed = tracker.times()[0.05]["p"]
        expected = None if where.start == 3990 else t[1001]
        assert whole == streamed == expected, where
