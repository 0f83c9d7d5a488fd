"""The plant protocol (docs/design.md §9): a controller any loop can drive, repeatable prepared runs,
metrics from plain arrays."""

from __future__ import annotations

import contextlib
import hashlib
from functools import cache

import numpy as np
import pytest
from sims import run

from darc_cli import native
from darc_cli.control import Controller
from darc_cli.loop import run_loop
from darc_cli.metrics import compute_metrics, metrics_from_arrays
from darc_cli.plants import PinocchioPlant, Plant, build_plant
from darc_cli.simulation import Prepared, prepare, simulate


@cache
def _long_controller() -> Controller:
    return prepare({"robot": "ur5", "scenario": "payload", "duration": 20.0}).controller


@pytest.mark.parametrize("parts", [4, 10])
def test_controller_clock_lands_on_the_right_sample_with_a_float_host_clock(parts: int) -> None:
    """A host time summed in float steps of dt/4 or dt/10 over 20 s maps to the sample its exact time holds."""
    controller = _long_controller()
    dt = controller.dt
    h = dt / parts
    t = 0.0
    for i in range(round(20.0 / h)):
        assert controller.sample(t) == min(i // parts, controller.desired.steps - 1), (i, t)
        t += h


def test_controller_call_uses_the_sample_of_its_time() -> None:
    """`controller(t, q, v)` is `update(k, …)` at the sample of a drifted host time, even just below a grid point."""
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 1.0, "controller": {"kind": "pd"}})
    c, q, v = prep.controller, prep.q0, prep.v0
    for k in (1, 7, 500, 999):
        t = np.nextafter(k * c.dt, 0.0) - 3e-16  # a few ulps short of the grid point: floor() would give k − 1
        assert np.array_equal(c(t, q, v), c.update(k, k * c.dt, q, v).tau)
    assert c.sample(0.5 * c.dt) == 0 and c.sample(0.998 * c.dt) == 0 and c.sample(-1.0) == 0


def test_controller_call_holds_tau_over_its_period() -> None:
    """A host calling at dt/4 gets one update per sample: DARC adapts θ̂ once a period, as in darc's own loop."""
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 0.1, "controller": {"kind": "darc"}})
    c, q, v = prep.controller, prep.q0, prep.v0
    once = prepare({"robot": "ur5", "scenario": "payload", "duration": 0.1, "controller": {"kind": "darc"}}).controller
    for k in range(20):
        held = [c(k * c.dt + j * c.dt / 4, q, v) for j in range(4)]
        tau = once(k * once.dt, q, v)
        assert all(np.array_equal(h, tau) for h in held)
    assert np.array_equal(c.theta_hat, once.theta_hat) and not np.array_equal(c.theta_hat, c.theta0)
    c.reset()
    assert np.array_equal(c.theta_hat, c.theta0) and np.array_equal(c(0.0, q, v), prepare(
        {"robot": "ur5", "scenario": "payload", "duration": 0.1, "controller": {"kind": "darc"}}).controller(0.0, q, v))


def test_both_engines_implement_the_protocol() -> None:
    """The Pinocchio and MuJoCo plants are `Plant`s."""
    for engine in ("pinocchio", "mujoco"):
        prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 0.5, "plant": {"engine": engine}})
        assert isinstance(prep.plant, Plant)


class _LoggingPlant:
    """A plant of the user's own: wraps another, counts the protocol calls the loop makes."""

    def __init__(self, inner: Plant) -> None:
        self.inner = inner
        self.robot, self.d, self.ideal_sensing, self.passthrough = inner.robot, inner.d, False, True
        self.calls: dict[str, int] = {"measure": 0, "saturate": 0, "step": 0, "ee_pose": 0}

    @property
    def q(self) -> np.ndarray:
        return self.inner.q

    @property
    def v(self) -> np.ndarray:
        return self.inner.v

    def measure(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        self.calls["measure"] += 1
        return self.inner.measure(k)

    def saturate(self, tau: np.ndarray) -> tuple[np.ndarray, bool]:
        self.calls["saturate"] += 1
        return self.inner.saturate(tau)

    def step(self, k: int, tau: np.ndarray) -> None:
        self.calls["step"] += 1
        self.inner.step(k, tau)

    def ee_pose(self) -> tuple[np.ndarray, np.ndarray]:
        self.calls["ee_pose"] += 1
        return self.inner.ee_pose()

    def reset(self) -> None:
        self.inner.reset()


def test_run_loop_and_metrics_accept_any_plant() -> None:
    """A user's own Plant drives run_loop through the protocol only, and gives the same run and metrics."""
    ref = run(robot="ur5", scenario="payload", duration=1.0)
    prep = prepare(ref.config)
    plant = _LoggingPlant(prep.plant)
    assert isinstance(plant, Plant)
    cfg = prep.config
    trace = run_loop(prep.controller, plant, cfg.steps(), cfg.rate, prep.inputs,
                     max_position_error=cfg.stop.max_position_error, max_rotation_error=cfg.stop.max_rotation_error)
    n = cfg.steps()
    assert plant.calls == {"measure": n, "saturate": n, "step": n, "ee_pose": n}
    assert np.array_equal(trace.q, ref.trace.q) and np.array_equal(trace.tau, ref.trace.tau)
    assert compute_metrics(prep.robot, trace, prep.desired) == ref.metrics


@pytest.mark.parametrize("python_only", [False, True])
def test_batch_ee_poses_fill_the_trace_as_the_per_step_pose_does(python_only: bool) -> None:
    """Measured sensing: a plant with ee_poses (poses filled per block) and one without (ee_pose each step)
    give the same trace, p and R included, bit for bit (compiled or Python plant)."""
    config = {"robot": "ur5", "scenario": "payload+disturbance", "duration": 0.6}
    with native.python_only() if python_only else contextlib.nullcontext():
        prep = prepare(config)
        own = simulate(prep, keep_trace=True, block=250, observer=lambda trace, k: None).trace
        prep.reset()
        plant = _LoggingPlant(prep.plant)
        cfg = prep.config
        trace = run_loop(prep.controller, plant, cfg.steps(), cfg.rate, prep.inputs,
                         max_position_error=cfg.stop.max_position_error,
                         max_rotation_error=cfg.stop.max_rotation_error)
    assert plant.calls["ee_pose"] == cfg.steps() and hasattr(prep.plant, "ee_poses")
    for name in ("p", "R", "q", "q_meas", "v_meas", "tau"):
        assert getattr(own, name).tobytes() == getattr(trace, name).tobytes(), name


def test_readings_are_stored_in_bulk_only_where_a_reading_depends_on_its_own_step() -> None:
    """Link-side encoders with an unfiltered velocity: in bulk; the filtered estimate, motor-side encoders
    and ideal sensing: not (their trace rows are stored per step or are the state itself)."""
    base = {"robot": "ur5", "scenario": "payload+disturbance", "duration": 0.2}
    cases = {
        True: [{}],
        False: [{"sensing": {"velocity_cutoff": 50.0}}, {"scenario": "payload"},
                {"plant": {"elasticity": {"enabled": True, "encoder": "motor"}}}],
    }
    for bulk, overrides in cases.items():
        for over in overrides:
            assert prepare({**base, **over}).plant.readings_in_bulk is bulk, over  # type: ignore[attr-defined]


def _digest(prep_or_result: object) -> str:
    h = hashlib.sha256()
    for _, a in sorted(prep_or_result.arrays().items()):  # type: ignore[attr-defined]
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize(("engine", "elastic"), [("pinocchio", False), ("pinocchio", True), ("mujoco", False)])
def test_a_prepared_run_runs_again_bit_for_bit(engine: str, elastic: bool) -> None:
    """simulate(prep) twice: same bits (plant and motor state, θ̂, actuator queue, velocity filter, noise start over)."""
    prep = prepare({"robot": "ur5", "scenario": "payload+disturbance", "duration": 1.0,
                    "controller": {"kind": "darc"}, "sensing": {"velocity_cutoff": 100.0},
                    "plant": {"engine": engine, "actuation_delay": 0.001, "actuator_lag": [0.002] * 6,
                              "elasticity": {"enabled": elastic}}})
    first, second = simulate(prep), simulate(prep)
    assert first.completed and _digest(first) == _digest(second)
    assert first.metrics == second.metrics


def test_prepared_run_names_its_truth() -> None:
    """q0, v0, the wrench, the sensor model and the saturation limits are public parts of a prepared run."""
    prep = prepare({"robot": "ur5", "scenario": "disturbance", "duration": 1.0,
                    "plant": {"initial_offset": [0.01, 0, 0, 0, 0, 0]}})
    assert isinstance(prep, Prepared)
    np.testing.assert_array_equal(prep.q0, prep.desired.q_d[0] + [0.01, 0, 0, 0, 0, 0])
    np.testing.assert_array_equal(prep.v0, np.zeros(6))
    assert prep.wrench.shape == (1000, 6) and np.any(prep.wrench)
    assert prep.sensing.resolution == 1e-5 and prep.sensing.velocity_noise.shape == (1000, 6)
    np.testing.assert_array_equal(prep.tau_max, prep.robot.tau_max)
    assert prep.saturation is True


def test_metrics_from_plain_arrays_equal_the_runs() -> None:
    """metrics_from_arrays(t, q, reference, τ, …) reproduces compute_metrics of a noisy run."""
    result = run(robot="ur5", scenario="payload+disturbance", duration=1.0)
    tr = result.trace
    host_t = np.cumsum(np.full(tr.steps_done, result.config.dt / 4)) * 4 - result.config.dt  # a drifted clock
    m = metrics_from_arrays(result.robot, host_t, tr.q, result.desired, tau=tr.tau, saturated=tr.saturated,
                            theta_hat=tr.theta_hat, theta_true=tr.theta_true, parameter_names=tr.parameter_names,
                            theta_min=tr.theta_min, theta_max=tr.theta_max)
    ref = result.metrics.to_dict()
    for key, value in m.to_dict().items():
        if key == "duration":
            assert value == pytest.approx(ref[key], rel=1e-9)
        elif isinstance(value, float):
            assert value == pytest.approx(ref[key], rel=1e-12, abs=1e-12), key
        else:
            assert value == pytest.approx(ref[key], rel=1e-12, abs=1e-12), key


def test_build_plant_follows_the_engine() -> None:
    """plant.engine picks the engine; the Pinocchio plant is the default."""
    prep = prepare({"robot": "ur5", "duration": 0.5})
    assert isinstance(prep.plant, PinocchioPlant)  # the Python plant or its compiled step
    cfg = prep.config.model_copy(update={"plant": prep.config.plant.model_copy(update={"engine": "mujoco"})})
    assert type(build_plant(prep.robot, cfg, prep.q0)).__name__ == "MujocoPlant"
