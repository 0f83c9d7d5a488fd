"""The simulated plant (docs/design.md §4): integrator, payload events, friction, disturbances, sensing, stops."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from sims import run

from darc_cli.config import DisturbanceConfig, resolve_config
from darc_cli.plants.pinocchio import PinocchioPlant, disturbance_profile, true_parameters


def _plant(**overrides):  # type: ignore[no-untyped-def]
    cfg, robot = resolve_config(None, {"robot": "ur5", "duration": 2.0, **overrides})
    return PinocchioPlant(robot, cfg, q0=robot.q_home), cfg, robot


def _energy(model: pin.Model, q: np.ndarray, v: np.ndarray) -> float:
    data = model.createData()
    return float(pin.computeKineticEnergy(model, data, q, v) + pin.computePotentialEnergy(model, data, q))


def test_rk4_conserves_energy_of_the_free_arm() -> None:
    """No friction, no torque: total energy of a swinging arm is conserved over 1 s of RK4 at 1 ms."""
    plant, _, _ = _plant(scenario="nominal")
    plant.v = np.array([0.5, -0.4, 0.6, 1.0, -1.0, 1.5])
    e0 = _energy(plant.model_empty, plant.q, plant.v)
    for k in range(1000):
        plant.step(k, np.zeros(6))
    assert abs(_energy(plant.model_empty, plant.q, plant.v) - e0) < 1e-6 * max(1.0, abs(e0))


def _textbook_rk4(plant: PinocchioPlant, model: pin.Model, q: np.ndarray, v: np.ndarray, tau: np.ndarray,
                  wrench: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of (q̇, q̈) = (v, aba(τ − τ_f − Jᵀd)) written the usual way, through pin.integrate."""
    data = model.createData()

    def f(q: np.ndarray, v: np.ndarray) -> np.ndarray:
        J = pin.computeFrameJacobian(model, data, q, plant.fid, pin.LOCAL_WORLD_ALIGNED)
        friction = plant.viscous * v + plant.coulomb * np.tanh(v / plant.v_s)
        return pin.aba(model, data, q, v, tau - friction - J.T @ wrench).copy()

    a1 = f(q, v)
    a2 = f(pin.integrate(model, q, h / 2 * v), v + h / 2 * a1)
    a3 = f(pin.integrate(model, q, h / 2 * (v + h / 2 * a1)), v + h / 2 * a2)
    a4 = f(pin.integrate(model, q, h * (v + h / 2 * a2)), v + h * a3)
    v1, v2, v3, v4 = v, v + h / 2 * a1, v + h / 2 * a2, v + h * a3
    return pin.integrate(model, q, h / 6 * (v1 + 2 * v2 + 2 * v3 + v4)), v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


@pytest.mark.parametrize("scenario", ["nominal", "payload", "payload+disturbance"])
def test_step_is_textbook_rk4(scenario: str) -> None:
    """The plant's slot-matrix RK4 (rk4_tableau) is classic RK4 on (q, q̇) to rounding, with every term it has."""
    plant, cfg, _ = _plant(scenario=scenario, plant={"substeps": 4})
    rng = np.random.default_rng(3)
    plant.v = rng.normal(size=6)
    tau = rng.normal(size=6) * 5
    k = int(np.argmax(plant.wrench_on))  # a step with the wrench on, if the scenario has one
    model = plant.model_loaded if plant.attached[k] else plant.model_empty
    q, v = plant.q.copy(), plant.v.copy()
    for _ in range(cfg.plant.substeps):
        q, v = _textbook_rk4(plant, model, q, v, tau, plant.d[k], plant.h)
    plant.step(k, tau)
    assert np.allclose(plant.q, q, rtol=0, atol=1e-13)
    assert np.allclose(plant.v, v, rtol=0, atol=1e-11)


def test_integrate_is_addition_on_darc_robots(robot) -> None:  # type: ignore[no-untyped-def]
    """nq = nv, revolute joints: pin.integrate(q, dv) ≡ q + dv, which the plant's hot path relies on."""
    rng = np.random.default_rng(0)
    for _ in range(20):
        q, dv = rng.uniform(-3, 3, 6), rng.normal(size=6)
        assert np.array_equal(pin.integrate(robot.model, q, dv), q + dv)


def test_trace_pose_is_the_true_forward_kinematics() -> None:
    """The trace's EE pose (rebuilt in bulk from e) equals FK of the true joint state."""
    result = run(robot="ur5", scenario="payload", duration=1.0)
    model, data, fid = result.robot.model, result.robot.model.createData(), result.robot.ee_frame_id
    for k in range(0, result.trace.steps_done, 97):
        pin.framesForwardKinematics(model, data, result.trace.q[k])
        assert np.allclose(result.trace.p[k], data.oMf[fid].translation, atol=1e-13)
        assert np.allclose(result.trace.R[k], data.oMf[fid].rotation, atol=1e-13)


def test_substeps_converge() -> None:
    """Halving the RK4 step cuts the 1 s error ≥ 8× (order ≥ 3 with stiff Coulomb friction); 1 ms is µrad-exact."""
    finals = {}
    for substeps in (1, 2, 4, 16):
        plant, _, _ = _plant(scenario="payload", plant={"substeps": substeps})
        plant.v = np.full(6, 0.5)
        for k in range(1000):
            plant.step(k, np.zeros(6))
        finals[substeps] = plant.q.copy()
    err = {n: np.abs(finals[n] - finals[16]).max() for n in (1, 2, 4)}
    assert err[1] < 1e-5
    assert err[2] < err[1] / 8 and err[4] < err[2] / 8


def test_friction_dissipates_energy() -> None:
    """With viscous + Coulomb friction and no torque, energy decreases every step."""
    plant, cfg, _ = _plant(scenario="payload", plant={"payload": {"mass": 0.0}})
    assert np.any(cfg.plant.viscous) and np.any(cfg.plant.coulomb)
    plant.v = np.full(6, 0.8)
    energy = [_energy(plant.model_empty, plant.q, plant.v)]
    for k in range(300):
        plant.step(k, np.zeros(6))
        energy.append(_energy(plant.model_empty, plant.q, plant.v))
    assert np.all(np.diff(energy) < 0)


def test_disturbance_enters_as_an_ee_wrench() -> None:
    """A constant EE wrench d: the plant's acceleration equals ABA with τ − Jᵀ d (Eq. 1 in joint space)."""
    plant, _, robot = _plant(scenario="nominal", disturbance={"kind": "constant", "wrench": [5, -3, 2, 0.2, 0.1, -0.3]},
                             plant={"substeps": 10})
    q0, v0 = plant.q.copy(), plant.v.copy()
    plant.step(0, np.zeros(6))
    model, data = robot.model, robot.model.createData()
    J = pin.computeFrameJacobian(model, data, q0, robot.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
    a = pin.aba(model, data, q0, v0, -J.T @ plant.d[0])
    assert np.allclose((plant.v - v0) / 1e-3, a, rtol=1e-2, atol=1e-3)


def test_gravity_torque_holds_the_loaded_arm_still() -> None:
    """τ = g_true(q) keeps the plant (with its payload and scaled links) at rest: the truth is self-consistent."""
    plant, _, _ = _plant(scenario="payload", plant={"link_scale": [1.1, 0.9, 1.2, 1.0, 0.8, 1.3], "friction_scale": 0})
    q0 = plant.q.copy()
    g = pin.computeGeneralizedGravity(plant.model_loaded, plant.model_loaded.createData(), q0)
    for k in range(500):
        plant.step(k, g)
    assert np.abs(plant.q - q0).max() < 1e-10
    # the nominal model's gravity would not: the truth differs from it
    g_nom = pin.computeGeneralizedGravity(plant.robot.model, plant.robot.model.createData(), q0)
    assert np.abs(g - g_nom).max() > 1.0


def test_payload_is_picked_and_placed_on_time() -> None:
    """`payload-change`: θ_true is the payload between pick and place, zero outside."""
    cfg, robot = resolve_config(None, {"robot": "ur5", "scenario": "payload-change"})
    names = ("payload.m", "payload.mc_x", "payload.mc_y", "payload.mc_z", *(f"p{i}" for i in range(6)))
    theta = true_parameters(robot, cfg, names, cfg.steps())
    t = np.arange(cfg.steps()) * cfg.dt
    p = cfg.plant.payload
    assert np.all(theta[(t >= p.pick_time) & (t < p.place_time), 0] == pytest.approx(p.mass))
    assert np.all(theta[(t < p.pick_time) | (t >= p.place_time), 0] == 0)


def test_payload_change_is_felt_by_the_tracking() -> None:
    """darc re-adapts after pick and after place; the estimate follows the mass both ways."""
    trace = run(robot="ur5", scenario="payload-change", controller={"kind": "darc"}).trace
    cfg = run(robot="ur5", scenario="payload-change", controller={"kind": "darc"}).config
    k_pick, k_place = int(cfg.plant.payload.pick_time * cfg.rate), int(cfg.plant.payload.place_time * cfg.rate)
    assert trace.theta_hat[k_place - 1, 0] > 0.5 * cfg.plant.payload.mass
    assert trace.theta_hat[-1, 0] < trace.theta_hat[k_place - 1, 0]
    assert trace.theta_hat[k_pick - 1, 0] < 0.2 * cfg.plant.payload.mass


@pytest.mark.parametrize("kind", ["none", "constant", "step", "sine", "impulse", "random"])
def test_disturbance_profiles(kind: str) -> None:
    """Each disturbance kind has its shape: start, duration, amplitude; random is seeded and band-limited."""
    wrench = (4.0, -2.0, 1.0, 0.3, 0.0, -0.1)
    cfg = DisturbanceConfig(kind=kind, wrench=wrench, start=1.0, duration=0.5, frequency=2.0, bandwidth=2.0)
    d = disturbance_profile(cfg, 1000.0, 4000, np.random.default_rng(0))
    t = np.arange(4000) / 1000.0
    amp = np.array(wrench)
    if kind == "none":
        assert not d.any()
    elif kind == "constant":
        assert np.all(d == amp)
    elif kind in ("step", "impulse"):
        on = (t >= 1.0) & (t < 1.5)
        assert np.all(d[on] == amp) and not d[~on].any()
    elif kind == "sine":
        on = (t >= 1.0) & (t < 1.5)
        assert np.allclose(d[on], np.sin(2 * np.pi * 2.0 * (t[on] - 1.0))[:, None] * amp)
        assert not d[~on].any()
    else:
        again = disturbance_profile(cfg, 1000.0, 4000, np.random.default_rng(0))
        assert np.array_equal(d, again)
        on = d[(t >= 1.0) & (t < 1.5)]
        assert np.abs(on[:, 0]).max() > 0
        # band-limited: almost no power above 10× the corner frequency
        spec = np.abs(np.fft.rfft(disturbance_profile(
            DisturbanceConfig(kind="random", wrench=wrench, bandwidth=2.0), 1000.0, 20000, np.random.default_rng(1)
        )[:, 0])) ** 2
        f = np.fft.rfftfreq(20000, 1e-3)
        assert spec[f > 20].sum() < 1e-2 * spec.sum()


def test_sensing_quantizes_and_adds_seeded_noise() -> None:
    """Encoder counts of `encoder_resolution` rad and velocity noise of the stated std."""
    plant, cfg, _ = _plant(scenario="disturbance", sensing={"encoder_resolution": 1e-3, "velocity_noise": 0.01})
    q_m, _ = plant.measure(0)
    assert np.allclose(q_m / 1e-3, np.round(q_m / 1e-3)) and np.abs(q_m - plant.q).max() <= 0.5e-3 + 1e-15
    noise = np.array([plant.measure(k)[1] - plant.v for k in range(cfg.steps())])
    assert noise.std() == pytest.approx(0.01, rel=0.05)


def test_saturation_clips_at_the_effort_limits() -> None:
    """Commanded torques beyond the URDF effort limits are clipped and flagged."""
    plant, _, robot = _plant(scenario="nominal")
    tau, saturated = plant.saturate(2 * robot.tau_max)
    assert saturated and np.array_equal(tau, robot.tau_max)
    tau, saturated = plant.saturate(0.5 * robot.tau_max)
    assert not saturated


def test_divergence_stops_with_a_reason_and_keeps_the_data() -> None:
    """A run whose error passes the threshold stops, says why, and keeps every step so far."""
    result = run(robot="ur5", scenario="payload", controller={"kind": "pd"}, stop={"max_position_error": 1e-3})
    trace = result.trace
    assert trace.stop_reason.startswith("diverged: position error")
    assert 0 < trace.steps_done < result.config.steps()
    assert trace.t.size == trace.steps_done and np.all(np.isfinite(trace.q))
