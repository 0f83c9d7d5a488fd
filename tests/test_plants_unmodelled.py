"""Unmodelled dynamics in the truth plant (docs/design.md §9), each against its own analytic case."""

from __future__ import annotations

import tomllib

import numpy as np
import pinocchio as pin
import pytest
from sims import run

from darc_cli.config import RunConfig, dump_toml, resolve_config
from darc_cli.plants.pinocchio import PinocchioPlant
from darc_cli.plants.truth import Actuators, Sensing, disturbance_profile, random_streams, sensing
from darc_cli.simulation import prepare


def test_actuation_delay_applies_each_command_n_periods_late() -> None:
    """plant.actuation_delay = 3 ms at 1 kHz: τ applied at step k is the command of step k − 3 (the first before)."""
    result = run(robot="ur5", scenario="payload", duration=0.5, plant={"actuation_delay": 0.003})
    tr = result.trace
    assert not tr.saturated.any()
    np.testing.assert_array_equal(tr.tau[3:], tr.tau_cmd[:-3])
    np.testing.assert_array_equal(tr.tau[:3], np.repeat(tr.tau_cmd[:1], 3, axis=0))


def test_delay_changes_only_when_torque_arrives() -> None:
    """A delayed run is the undelayed plant driven by the delayed torques (the delay is all the difference)."""
    delayed = run(robot="ur5", scenario="payload", duration=0.5, plant={"actuation_delay": 0.002})
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 0.5})
    plant = prep.plant
    for k in range(delayed.trace.steps_done):
        assert np.array_equal(plant.q, delayed.trace.q[k]), k
        plant.step(k, delayed.trace.tau[k])


def test_actuator_lag_is_the_exact_first_order_step_response() -> None:
    """A unit step through lag T: τ_k = 1 − exp(−k dt / T), per joint, T = 0 passes straight through."""
    dt, T = 1e-3, np.array([0.005, 0.01, 0.02, 0.05, 0.001, 0.0])
    act = Actuators(np.full(6, 1e9), True, 0, T, dt)
    assert np.array_equal(act(np.zeros(6))[0], np.zeros(6))
    for k in range(1, 60):
        tau, sat = act(np.ones(6))
        expected = np.where(T > 0, 1.0 - np.exp(-k * dt / np.where(T > 0, T, 1.0)), 1.0)
        np.testing.assert_allclose(tau, expected, rtol=0, atol=1e-14)
        assert not sat


def test_actuators_saturate_before_delay_and_lag() -> None:
    """The limit clips the command (and reports it) when issued; the clipped value arrives later."""
    act = Actuators(np.full(6, 2.0), True, 1, np.zeros(6), 1e-3)
    first, sat0 = act(np.full(6, 1.0))
    second, sat1 = act(np.full(6, 5.0))
    third, _ = act(np.zeros(6))
    assert not sat0 and sat1
    np.testing.assert_array_equal(first, np.ones(6))
    np.testing.assert_array_equal(second, np.ones(6))
    np.testing.assert_array_equal(third, np.full(6, 2.0))


def test_lag_run_records_the_torque_the_plant_received() -> None:
    """With a lag, the trace's τ is the lagged torque (what the dynamics integrated), not the command."""
    result = run(robot="ur5", scenario="payload", duration=0.3, plant={"actuator_lag": [0.004] * 6})
    tr, beta = result.trace, 1.0 - np.exp(-1e-3 / 0.004)
    np.testing.assert_allclose(tr.tau[1:], tr.tau[:-1] + beta * (tr.tau_cmd[1:] - tr.tau[:-1]), rtol=0, atol=1e-12)


def test_velocity_estimate_step_response_and_ramp() -> None:
    """Filtered finite difference: a constant-velocity ramp is read as ω (1 − (1 − α)^k), α = 1 − exp(−2π f_c dt)."""
    dt, fc = 1e-3, 50.0
    sense = sensing(RunConfig().sensing.model_copy(update={"velocity_cutoff": fc}), 200, np.random.default_rng(0), dt)
    alpha = 1.0 - np.exp(-2 * np.pi * fc * dt)
    omega = np.array([0.3, -0.2, 0.5, 1.0, -1.0, 0.1])
    for k in range(200):
        _, v = sense.measure(k, k * dt * omega, np.zeros(6) if k == 0 else omega)
        np.testing.assert_allclose(v, omega * (1.0 - (1.0 - alpha) ** k), rtol=1e-9, atol=1e-12)


def test_velocity_estimate_of_a_quantized_sine_has_the_filters_gain() -> None:
    """A 1 rad/s-amplitude sine at the cut-off, encoder 1e-5 rad: gain ≈ 1/√2 of the first-order filter, seen
    through the quantization (the finite difference's half-sample delay costs < 1 %)."""
    dt, fc, f = 1e-3, 20.0, 20.0
    sense = Sensing(1e-5, np.zeros((4000, 6)), 1.0 - float(np.exp(-2 * np.pi * fc * dt)), dt)
    w = 2 * np.pi * f
    est = np.array([sense.measure(k, np.full(6, np.sin(w * k * dt) / w), np.full(6, 1.0))[1][0] for k in range(4000)])
    amp = np.sqrt(2) * est[2000:].std()
    assert amp == pytest.approx(1 / np.sqrt(2), rel=0.03)
    sense.reset()
    assert sense.measure(0, np.zeros(6), np.zeros(6))[1][0] == 0.0


def _elastic_plant(stiffness: float | None = None, substeps: int = 1, **over: object) -> PinocchioPlant:
    el: dict[str, object] = {"enabled": True}
    if stiffness is not None:
        el |= {"stiffness": [stiffness] * 6, "damping": [2 * 0.3 * np.sqrt(stiffness * 0.3)] * 6}
    cfg, robot = resolve_config(None, {"robot": "ur5", "scenario": "payload", "duration": 1.0,
                                       "plant": {"elasticity": el, "substeps": substeps}, **over})
    return PinocchioPlant(robot, cfg, q0=robot.q_home)


def test_elastic_joints_hold_still_in_their_gravity_equilibrium() -> None:
    """Motor at q + g(q)/K, τ = g(q) of the true (loaded) link model: nothing moves, for a second."""
    plant = _elastic_plant()
    g = pin.computeGeneralizedGravity(plant.model_loaded, plant.model_loaded.createData(), plant.q0)
    np.testing.assert_allclose(plant.theta - plant.q, g / plant.K_el, rtol=1e-12)
    for k in range(1000):
        plant.step(k, g)
    np.testing.assert_allclose(plant.q, plant.q0, atol=1e-9)
    np.testing.assert_allclose(plant.v, 0.0, atol=1e-8)


def test_stiff_elastic_joints_become_the_rigid_plant() -> None:
    """As K grows the elastic arm (motor inertia = armature) converges to the rigid plant, error ∝ 1/K."""
    cfg, robot = resolve_config(None, {"robot": "ur5", "scenario": "payload", "duration": 1.0,
                                       "plant": {"substeps": 20}})
    rigid = PinocchioPlant(robot, cfg, q0=robot.q_home)
    g = pin.computeGeneralizedGravity(rigid.model_loaded, rigid.model_loaded.createData(), robot.q_home)
    errors = []
    for K in (1e5, 1e6):
        plant = _elastic_plant(K, substeps=20)
        rigid.reset()
        for k in range(200):
            tau = g + 3.0 * np.sin(2 * np.pi * 2.0 * k * 1e-3 + np.arange(6))
            plant.step(k, tau)
            rigid.step(k, tau)
        errors.append(np.abs(plant.q - rigid.q).max())
    assert errors[1] < 1e-4 and errors[1] < 0.2 * errors[0]


def test_encoder_side_decides_what_the_controller_sees() -> None:
    """Link encoders report the link; motor encoders the motor position, which the springs' deflection sets apart."""
    link = _elastic_plant()
    cfg, robot = resolve_config(None, {"robot": "ur5", "scenario": "payload", "duration": 1.0,
                                       "plant": {"elasticity": {"enabled": True, "encoder": "motor"}}})
    motor = PinocchioPlant(robot, cfg, q0=robot.q_home)
    assert link.ideal_sensing and not motor.ideal_sensing
    np.testing.assert_array_equal(link.measure(0)[0], link.q)
    np.testing.assert_array_equal(motor.measure(0)[0], motor.theta)
    assert np.abs(motor.theta - motor.q).max() > 1e-4


def test_disturbance_sources_add_up_and_keep_the_single_kind_form() -> None:
    """kind plus a list of sources is their sum; each random source draws its own stream; configs round-trip."""
    step = {"kind": "step", "wrench": [1.0, 0, 0, 0, 0, 0], "start": 0.2}
    sine = {"kind": "sine", "wrench": [0, 2.0, 0, 0, 0, 0.1], "frequency": 3.0}
    rnd = {"kind": "random", "wrench": [0.5] * 6, "bandwidth": 5.0}
    both, _ = resolve_config(None, {"duration": 1.0, "disturbance": {**rnd, "sources": [step, sine, rnd]}})
    alone = {}
    for name, src in (("rnd", rnd), ("step", step), ("sine", sine)):
        cfg, _ = resolve_config(None, {"duration": 1.0, "disturbance": src})
        alone[name] = disturbance_profile(cfg.disturbance, cfg.rate, cfg.steps(), random_streams(0)[0])
    total = disturbance_profile(both.disturbance, both.rate, both.steps(), random_streams(0)[0])
    rest = total - alone["rnd"] - alone["step"] - alone["sine"]  # the second random source
    assert np.any(rest) and not np.allclose(rest, alone["rnd"])
    assert rest.std(axis=0) == pytest.approx(np.full(6, 0.5), rel=0.5)
    text = dump_toml(both.model_dump(mode="json", exclude_none=True))
    assert RunConfig.model_validate(tomllib.loads(text)) == both


def test_a_scenario_can_list_wrench_sources_in_toml(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """[[disturbance.sources]] tables in a config file are read, summed and run."""
    path = tmp_path / "c.toml"
    path.write_text('duration = 0.3\n[disturbance]\nkind = "none"\n[[disturbance.sources]]\nkind = "constant"\n'
                    'wrench = [0.0, 0.0, -5.0, 0.0, 0.0, 0.0]\n[[disturbance.sources]]\nkind = "impulse"\n'
                    'wrench = [10.0, 0.0, 0.0, 0.0, 0.0, 0.0]\nstart = 0.1\nduration = 0.01\n')
    prep = prepare(str(path))
    assert prep.wrench[0, 2] == -5.0 and prep.wrench[105, 0] == 10.0 and prep.wrench[200, 0] == 0.0
