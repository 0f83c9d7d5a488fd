"""STOPGAP until S2a's ``darc_cli.metrics_online`` merges (delete this module then).

:class:`MetricsAccumulator` with contract 5's interface (docs/STREAMING: ``add(trace, window,
rows)``, ``result()``), done the simplest way that is exact: it keeps a copy of the per-step
arrays :func:`~darc_cli.metrics.compute_metrics` reads (≈ 0.5 KB per step: NOT bounded) and
calls it on them at the end. The streamed loop, recorders and tests use only the interface.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np

from darc_cli.loop import Trace
from darc_cli.metrics import Metrics, compute_metrics
from darc_cli.robot import Robot
from darc_cli.window import InputWindow

__all__ = ["MetricsAccumulator"]

_TRACE = ("t", "q", "v", "e", "e_dot", "tau", "saturated", "theta_hat", "theta_true")
_DESIRED = ("p_d", "R_d", "xd_dot")


class MetricsAccumulator:
    """The run's metrics fed window by window (see the module docstring: a stopgap)."""

    def __init__(self, robot: Robot, parameter_names: tuple[str, ...], theta_min: np.ndarray, theta_max: np.ndarray,
                 *, rate: float, steps: int, ideal_sensing: bool, adapting: bool | None = None,
                 scratch_dir: Path | None = None) -> None:
        self.robot = robot
        self.names, self.theta_min, self.theta_max = tuple(parameter_names), theta_min, theta_max
        self.parts: dict[str, list[np.ndarray]] = {name: [] for name in _TRACE + _DESIRED}
        self.measured_is_true = True  # q_meas == q and v_meas == v on every step so far
        self.n = 0

    def add(self, trace: Trace, window: InputWindow, rows: int) -> None:
        """Rows ``[0, rows)`` of ``trace`` (steps ``trace.k0 …``) and the same steps of ``window``."""
        if rows <= 0:
            return
        a = trace.k0 - window.k0
        new = {name: getattr(trace, name)[:rows].copy() for name in _TRACE}
        new |= {name: getattr(window.desired, name)[a : a + rows].copy() for name in _DESIRED}
        same = bool(np.array_equal(trace.q[:rows], trace.q_meas[:rows])
                    and np.array_equal(trace.v[:rows], trace.v_meas[:rows]))
        for name, value in new.items():  # all at once, after every copy: a window is added whole or not at all
            self.parts[name].append(value)
        self.measured_is_true &= same
        self.n += rows

    def result(self) -> Metrics:
        whole: dict[str, Any] = {
            name: (np.concatenate(parts) if parts else np.zeros((0, *self._shape(name))))
            for name, parts in self.parts.items()
        }
        n = self.n
        trace = Trace.allocate(0, len(self.names))
        for name in _TRACE:
            setattr(trace, name, whole[name])
        # compute_metrics asks whether the measured state is the true state; NaN never equals itself
        trace.q_meas = trace.q if self.measured_is_true else np.full_like(trace.q, np.nan)
        trace.v_meas = trace.v if self.measured_is_true else np.full_like(trace.v, np.nan)
        trace.parameter_names, trace.theta_min, trace.theta_max = self.names, self.theta_min, self.theta_max
        trace.steps_done = n
        desired = SimpleNamespace(**{name: whole[name] for name in _DESIRED})
        return compute_metrics(self.robot, trace, desired)  # type: ignore[arg-type]

    def _shape(self, name: str) -> tuple[int, ...]:
        p = len(self.names)
        return {"t": (), "saturated": (), "theta_hat": (p,), "theta_true": (p,), "p_d": (3,), "R_d": (3, 3)}.get(
            name, (6,))
