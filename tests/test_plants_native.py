"""The compiled plant step and controller kinematics (darc_cli._native) against the Python reference.

Each comparison builds both stacks in one process: :func:`darc_cli.native.python_only` gives the
pure-Python plant and controllers, outside it the compiled ones. Skipped where the extension is
not built or ``DARC_NATIVE=0`` (then every other test runs on the Python plant).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest

from darc_cli import native
from darc_cli.plants import PinocchioPlant
from darc_cli.runs import record_run
from darc_cli.simulation import SimulationResult, prepare, simulate

needs_native = pytest.mark.skipif(not native.available(), reason=native.status())

SCENARIOS = ("nominal", "payload", "disturbance", "payload+disturbance", "payload-change", "convergence")


def _both(config: dict[str, Any]) -> tuple[SimulationResult, SimulationResult]:
    with native.python_only():
        reference = prepare(config)
    compiled = prepare(config)
    assert reference.plant.implementation == "python"  # type: ignore[attr-defined]
    assert compiled.plant.implementation == "native"  # type: ignore[attr-defined]
    return simulate(reference), simulate(compiled)


def _flat(metrics: dict[str, Any], prefix: str = "") -> dict[str, float]:
    out: dict[str, float] = {}
    for key, value in metrics.items():
        if isinstance(value, dict):
            out |= _flat(value, f"{prefix}{key}.")
        elif isinstance(value, list | tuple):
            out |= {f"{prefix}{key}[{i}]": float(x) for i, x in enumerate(value)}
        else:  # None: a settle time never reached
            out[f"{prefix}{key}"] = math.nan if value is None else float(value)
    return out


def _assert_same_run(py: SimulationResult, nat: SimulationResult) -> None:
    assert py.trace.stop_reason == nat.trace.stop_reason == "completed"
    assert py.trace.steps_done == nat.trace.steps_done
    assert np.max(np.abs(py.trace.q - nat.trace.q)) <= 1e-12  # rad, every step
    assert np.array_equal(py.trace.saturated, nat.trace.saturated)
    a, b = _flat(py.metrics.to_dict()), _flat(nat.metrics.to_dict())
    assert a.keys() == b.keys()
    # Threshold crossings (θ̂ on a bound, within x % from t on) may flip a step where the trajectories
    # differ by rounding: those metrics agree to a few control steps, the rest to 1e-9 relative.
    dt, n = py.config.dt, py.trace.steps_done
    def close(k: str) -> bool:
        if math.isnan(a[k]) or math.isnan(b[k]):
            return math.isnan(a[k]) and math.isnan(b[k])
        if ".parameter_on_bound_share." in f".{k}" or k.startswith("parameter_on_bound_share"):
            return abs(a[k] - b[k]) <= 3.0 / n
        if k.startswith("parameter_settle_"):
            return abs(a[k] - b[k]) <= 3.0 * dt
        return math.isclose(a[k], b[k], rel_tol=1e-9, abs_tol=1e-12)
    off = {k: (a[k], b[k]) for k in a if not close(k)}
    assert not off, off


@needs_native
@pytest.mark.slow  # 24 runs of 10 s; the 3 s runs below keep the native step in the inner loop
@pytest.mark.parametrize("robot", ["ur5", "ur10"])
@pytest.mark.parametrize("scenario", SCENARIOS)
def test_native_run_equals_the_python_run_on_every_shipped_rigid_scenario(robot: str, scenario: str) -> None:
    """10 s of darc on each shipped rigid scenario: the same trajectory to 1e-12 rad per step, metrics to 1e-9."""
    py, nat = _both({"robot": robot, "scenario": scenario, "duration": 10.0})
    _assert_same_run(py, nat)


@needs_native
@pytest.mark.parametrize("kind", ["pd", "nonlinear", "computed-torque", "slotine-li", "dcal", "arc"])
def test_native_run_equals_the_python_run_for_every_controller(kind: str) -> None:
    """Every built-in law but darc (above) on the compiled kinematics and plant tracks the Python run to 1e-12 rad;
    Slotine–Li and ARC with their measured-state model terms compiled."""
    py, nat = _both({"robot": "ur5", "scenario": "payload+disturbance", "duration": 3.0, "controller": {"kind": kind}})
    _assert_same_run(py, nat)


@needs_native
def test_native_step_runs_behind_the_python_actuator_chain_and_sensors() -> None:
    """Delay, lag and an estimated velocity stay Python; the compiled step integrates what they apply."""
    config = {"robot": "ur5", "scenario": "payload+disturbance", "duration": 3.0,
              "plant": {"actuation_delay": 0.002, "actuator_lag": [0.002] * 6, "substeps": 2},
              "sensing": {"velocity_cutoff": 100.0}}
    py, nat = _both(config)
    _assert_same_run(py, nat)


@needs_native
def test_native_ee_poses_equal_the_python_plants_pose_of_each_row() -> None:
    """The batch EE pose (one compiled call for a block of rows) is ee_pose at each row's state, bit for bit."""
    prep = prepare({"robot": "ur5", "scenario": "payload+disturbance", "duration": 0.3})
    trace = simulate(prep).trace
    plant = prep.plant
    p, R = np.zeros((trace.steps_done, 3)), np.zeros((trace.steps_done, 3, 3))
    plant.ee_poses(trace.q, p, R)  # type: ignore[attr-defined]
    p_py, R_py = np.zeros_like(p), np.zeros_like(R)
    PinocchioPlant.ee_poses(plant, trace.q, p_py, R_py)  # type: ignore[arg-type]
    assert p.tobytes() == p_py.tobytes() and R.tobytes() == R_py.tobytes()
    for k in range(0, trace.steps_done, 37):  # the trace's rows: the pose the plant had at that step
        plant.q = trace.q[k]
        pk, Rk = plant.ee_pose()
        assert np.array_equal(trace.p[k], pk) and np.array_equal(trace.R[k], Rk)


@needs_native
def test_native_ee_poses_write_into_any_output_arrays() -> None:
    """Outputs that are not C-contiguous float64 (a column slice, float32) still receive the poses."""
    plant = prepare({"robot": "ur5", "scenario": "payload+disturbance", "duration": 0.1}).plant
    q = plant.q0 + np.linspace(0.0, 0.2, 4)[:, None]  # type: ignore[attr-defined]
    p, R = np.zeros((4, 3)), np.zeros((4, 3, 3))
    plant.ee_poses(q, p, R)  # type: ignore[attr-defined]
    wide, R32 = np.zeros((4, 6)), np.zeros((4, 3, 3), dtype=np.float32)
    plant.ee_poses(q, wide[:, :3], R32)  # type: ignore[attr-defined]
    assert np.array_equal(wide[:, :3], p) and np.array_equal(R32, R.astype(np.float32)) and p.any()


@needs_native
def test_native_measured_sensing_run_equals_the_python_run() -> None:
    """Compiled step, sensors, EE poses and metrics' FK against the all-Python run: the same trajectory."""
    py, nat = _both({"robot": "ur5", "scenario": "payload+disturbance", "duration": 1.0})
    _assert_same_run(py, nat)
    assert np.max(np.abs(py.trace.p - nat.trace.p)) <= 1e-12
    assert np.max(np.abs(py.trace.q_meas - nat.trace.q_meas)) <= 1e-12


@needs_native
def test_native_saturation_returns_the_command_itself_or_a_clipped_copy() -> None:
    """Below the limits the command object itself comes back unsaturated; past them a clipped copy, flagged."""
    plant = prepare({"robot": "ur5", "scenario": "payload", "duration": 0.1}).plant
    tau = np.zeros(6)
    out, sat = plant.saturate(tau)
    assert out is tau and sat is False
    big = plant.tau_max * np.array([2.0, -2.0, 0.5, 1.0, -3.0, 0.0])  # type: ignore[attr-defined]
    out, sat = plant.saturate(big)
    assert sat is True
    assert np.array_equal(out, PinocchioPlant.saturate(plant, big)[0])  # type: ignore[arg-type]


@needs_native
def test_native_plant_integrates_the_python_plants_own_truth_models() -> None:
    """The models cross as Pinocchio's serialization: the loaded model read back equals the Python plant's."""
    plant = prepare({"robot": "ur10", "scenario": "payload", "duration": 0.1}).plant
    back = pin.Model()
    back.loadFromString(plant.model_loaded.saveToString())  # type: ignore[attr-defined]
    assert back == plant.model_loaded  # type: ignore[attr-defined]


@needs_native
def test_compiled_kinematics_equal_the_python_kinematics() -> None:
    """e, ė, s, J and J̇q̇ from one compiled call each agree with Pinocchio's Python calls to 1e-12."""
    config = {"robot": "ur5", "scenario": "payload", "duration": 1.0, "controller": {"kind": "computed-torque"}}
    prep = prepare(config)
    with native.python_only():
        ref = prepare(config)
    fast, slow = prep.controller, ref.controller
    rng = np.random.default_rng(3)
    for k in range(0, 1000, 97):
        q = prep.desired.q_d[k] + rng.normal(0, 0.05, 6)
        v = rng.normal(0, 0.5, 6)
        J_fast = fast.errors(k, q, v).copy()
        e_fast, ed_fast, s_fast = fast.out.e.copy(), fast.out.e_dot.copy(), fast.out.s.copy()
        J_slow = slow.errors(k, q, v)
        assert np.max(np.abs(J_fast - J_slow)) <= 1e-12
        for a, b in ((e_fast, slow.out.e), (ed_fast, slow.out.e_dot), (s_fast, slow.out.s)):
            assert np.max(np.abs(a - b)) <= 1e-12
        fast.step.q, fast.step.v, slow.step.q, slow.step.v = q, v, q, v
        assert np.max(np.abs(fast.step.jdot_qdot() - slow.step.jdot_qdot())) <= 1e-12


@needs_native
@pytest.mark.parametrize("robot", ["ur5", "ur10", "puma560"])
@pytest.mark.parametrize("parameters", ["payload", "friction", "payload+friction"])
def test_compiled_measured_terms_equal_the_python_ones(robot: str, parameters: str) -> None:
    """Slotine–Li's and ARC's F_nom(x, ẋ, ẋ_r, ẍ_r) and Y(x, ẋ, ẋ_r, ẍ_r), one compiled call, agree with the
    Python lines (three RNEA passes, J̇, two solves) to 1e-12 relative at states off the reference."""
    config = {"robot": robot, "scenario": "payload", "duration": 1.0,
              "controller": {"kind": "slotine-li", "parameters": parameters}}
    prep = prepare(config)
    with native.python_only():
        ref = prepare(config)
    fast, slow = prep.controller, ref.controller
    assert fast.law.measured.ctx.kinematics is not None and slow.law.measured.ctx.kinematics is None
    rng = np.random.default_rng(11)
    for k in range(0, 1000, 111):
        q = prep.desired.q_d[k] + rng.normal(0, 0.05, 6)
        v = rng.normal(0, 0.5, 6)
        xr_dot, xr_ddot = rng.normal(0, 0.3, 6), rng.normal(0, 2.0, 6)
        fast.update(k, k * prep.config.dt, q, v)  # the step's state, J and (compiled) its LU
        slow.update(k, k * prep.config.dt, q, v)
        F_fast, Y_fast = fast.law.measured.terms(fast.step, xr_dot, xr_ddot)
        assert F_fast is fast.law.measured.F and Y_fast is fast.law.measured.Y  # the compiled call's outputs
        F_fast, Y_fast = F_fast.copy(), Y_fast.copy()
        F_slow, Y_slow = slow.law.measured.terms(slow.step, xr_dot, xr_ddot)
        assert Y_fast.shape == Y_slow.shape == (6, len(prep.parameter_names))
        for a, b in ((F_fast, F_slow), (Y_fast, Y_slow)):
            assert np.max(np.abs(a - b)) <= 1e-12 * max(1.0, np.max(np.abs(b)))


@needs_native
def test_summary_says_which_plant_implementation_ran(tmp_path: Any) -> None:
    """summary.json names the implementation: native for a rigid scenario, python (and why) for elastic joints."""
    rigid = record_run(prepare({"robot": "ur5", "scenario": "payload", "duration": 0.05}), [], root=tmp_path)
    elastic = record_run(prepare({"robot": "ur5", "scenario": "unmodelled", "duration": 0.05}), [], root=tmp_path)
    with native.python_only():
        reference = record_run(prepare({"robot": "ur5", "scenario": "payload", "duration": 0.05}), [], root=tmp_path)
    summaries = [json.loads((r.folder / "summary.json").read_text()) for r in (rigid, elastic, reference)]
    assert [s["plant_implementation"] for s in summaries] == ["native", "python", "python"]
    assert "elastic" in summaries[1]["plant_implementation_note"]


@pytest.mark.process
def test_version_says_whether_the_native_step_runs() -> None:
    """``darc --version`` prints the native step's status; ``DARC_NATIVE=0`` reports it disabled."""
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    on = subprocess.run([sys.executable, "-m", "darc_cli", "--version"], capture_output=True, text=True, env=env,
                        check=True, timeout=120).stdout
    off = subprocess.run([sys.executable, "-m", "darc_cli", "--version"], capture_output=True, text=True,
                         env={**env, native.ENV: "0"}, check=True, timeout=120).stdout
    assert on.startswith("darc ") and "native plant step: " in on
    assert ("available (Pinocchio" in on) == native.available()
    assert "native plant step: disabled (DARC_NATIVE=0)" in off


@pytest.mark.process
def test_without_the_extension_darc_runs_the_python_plant_with_a_one_line_notice(tmp_path: Path) -> None:
    """Where the extension cannot be imported, darc simulates on the Python plant, says so once, records "python"."""
    # an installed checkout's module cannot be hidden by PYTHONPATH (scikit-build-core's in-place editable
    # finder resolves darc_cli there first): make its import fail in this process instead
    script = ("import sys; sys.modules['darc_cli._native'] = None; sys.argv[0] = 'darc'; "
              "from darc_cli.__main__ import main; main()")
    env = dict(os.environ)
    env.pop(native.ENV, None)
    done = subprocess.run([sys.executable, "-c", script, "simulate", "--robot", "ur5", "--scenario", "payload",
                           "--duration", "0.05", "-q", "--no-rrd", "--out", str(tmp_path / "runs")],
                          capture_output=True, text=True, env=env, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    notices = [line for line in done.stderr.splitlines() if line.startswith("notice:")]
    assert len(notices) == 1 and notices[0].startswith("notice: running the Python plant: the native plant step ")
    assert "pip install -e ." in notices[0]
    (summary,) = (tmp_path / "runs").glob("*/summary.json")
    assert json.loads(summary.read_text())["plant_implementation"] == "python"
