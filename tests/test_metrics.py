"""The metrics' per-row kinematics (darc_cli.metrics.fk_errors): the compiled batch against the Python rows.

The Python lines are the reference. The batch runs Pinocchio's own FK, J and log3 compiled and NumPy's
products stacked (the same per-matrix BLAS kernels), so it gives the Python rows' bits: a run's
metrics do not change with it. Skipped where the extension is not built or ``DARC_NATIVE=0``.
"""

from __future__ import annotations

import numpy as np
import pytest

from darc_cli import native
from darc_cli.metrics import fk_errors
from darc_cli.reference import DesiredTrajectory
from darc_cli.simulation import prepare, simulate

needs_native = pytest.mark.skipif(not native.available(), reason=native.status())


def _rows(scenario: str = "payload+disturbance", robot: str = "ur5") -> tuple[object, np.ndarray, np.ndarray,
                                                                                   DesiredTrajectory]:
    with native.python_only():
        result = simulate(prepare({"robot": robot, "scenario": scenario, "duration": 0.3}))
    return result.robot, result.trace.q, result.trace.v, result.desired


@needs_native
@pytest.mark.parametrize("robot", ["ur5", "ur10", "puma560"])
def test_compiled_fk_errors_equal_the_python_rows(robot: str) -> None:
    """e and ė of every row of a measured-sensing run, compiled in one call: the Python rows' bits."""
    rob, q, v, desired = _rows(robot=robot)
    kin = native.kinematics(rob.model, rob.ee_frame_id)  # type: ignore[attr-defined]
    e_py, ed_py = fk_errors(rob, q, v, desired)  # type: ignore[arg-type]
    e_c, ed_c = fk_errors(rob, q, v, desired, kinematics=kin)  # type: ignore[arg-type]
    assert e_c.tobytes() == e_py.tobytes()
    assert ed_c.tobytes() == ed_py.tobytes()


@needs_native
def test_compiled_fk_errors_without_rates_leave_the_rates_zero_and_e_unchanged() -> None:
    """rates=False: ė is zero and e the same bits as with rates (the compiled batch, as the Python rows)."""
    rob, q, v, desired = _rows()
    kin = native.kinematics(rob.model, rob.ee_frame_id)  # type: ignore[attr-defined]
    e, ed = fk_errors(rob, q, v, desired, rates=False, kinematics=kin)  # type: ignore[arg-type]
    e_rates, _ = fk_errors(rob, q, v, desired, kinematics=kin)  # type: ignore[arg-type]
    assert not ed.any() and e.tobytes() == e_rates.tobytes()


@needs_native
def test_compiled_fk_errors_of_no_rows_are_empty() -> None:
    """Zero rows: empty (0, 6) arrays from both paths."""
    rob, q, v, desired = _rows()
    kin = native.kinematics(rob.model, rob.ee_frame_id)  # type: ignore[attr-defined]
    for k in (None, kin):
        e, ed = fk_errors(rob, q[:0], v[:0], desired, kinematics=k)  # type: ignore[arg-type]
        assert e.shape == ed.shape == (0, 6)


@needs_native
def test_streamed_measured_run_metrics_equal_the_kept_runs() -> None:
    """A measured-sensing run streamed (online metrics, compiled FK per window) equals it kept, bit for bit."""
    prep = prepare({"robot": "ur5", "scenario": "payload+disturbance", "duration": 0.4})
    kept, streamed = simulate(prep), simulate(prep, keep_trace=False, window=150)
    assert kept.metrics == streamed.metrics
