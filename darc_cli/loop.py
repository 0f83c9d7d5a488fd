"""Fixed-rate closed loop: controller ⇄ plant, preallocated trace (DESIGN.md §5).

The loop does no I/O. Observers (progress bars, recorders) get a callback every
``block`` steps and only read the trace; they never steer the loop. A run that
diverges, or is interrupted (Ctrl-C), stops with a stated reason and keeps
every step up to that point.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np

from darc_cli.controllers import Controller, control_views, control_width
from darc_cli.plants.protocol import Plant
from darc_cli.reference import DesiredTrajectory
from darc_cli.taskspace import exp3_batch

__all__ = ["CHECK_EVERY", "Trace", "run_loop"]

#: Divergence (NaN, joint limit, error threshold) is checked every this many control steps.
CHECK_EVERY = 10


@dataclass
class Trace:
    """Every signal of a run, one row per control step ``t_k = k / rate`` (SI, world frame).

    ``q, v`` are the true state at ``t_k`` and ``p, R`` its EE pose; ``q_meas, v_meas``
    what the controller saw; ``tau_cmd`` its command, ``tau`` what the actuators applied over
    ``[t_k, t_k+1)`` (saturated, and delayed and lagged when the plant has those); ``d`` the EE
    wrench; ``theta_hat`` the estimate used at step k; ``theta_true`` the plant's value of the
    same parameters.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    p: np.ndarray
    R: np.ndarray
    q_meas: np.ndarray
    v_meas: np.ndarray
    tau_cmd: np.ndarray
    tau: np.ndarray
    saturated: np.ndarray
    F: np.ndarray
    F_a: np.ndarray
    F_s1: np.ndarray
    F_s2: np.ndarray
    e: np.ndarray
    e_dot: np.ndarray
    s: np.ndarray
    theta_hat: np.ndarray
    theta_true: np.ndarray
    d: np.ndarray
    parameter_names: tuple[str, ...] = ()
    theta_min: np.ndarray = field(default_factory=lambda: np.zeros(0))
    theta_max: np.ndarray = field(default_factory=lambda: np.zeros(0))
    steps_done: int = 0
    stop_reason: str = "completed"
    k0: int = 0  # the control step of row 0 (a window of a streamed run; 0 for a whole trace)
    #: (steps, width) block behind the controller's fields, laid out as ``ControlOutput.buffer``
    control: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def allocate(cls, steps: int, n_theta: int) -> Trace:
        """Preallocated arrays; the controller's outputs are column views of one block."""
        control = np.zeros((steps, control_width(n_theta)))
        views = control_views(control, n_theta)
        views["tau_cmd"] = views.pop("tau")
        six = ("q", "v", "q_meas", "v_meas", "tau", "d")
        return cls(
            t=np.zeros(steps),
            p=np.zeros((steps, 3)),
            R=np.zeros((steps, 3, 3)),
            saturated=np.zeros(steps, dtype=bool),
            theta_true=np.zeros((steps, n_theta)),
            control=control,
            **{name: np.zeros((steps, 6)) for name in six},
            **views,
        )

    @property
    def completed(self) -> bool:
        return self.stop_reason == "completed"

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays, trimmed to the steps actually run."""
        n = self.steps_done
        return {
            f.name: getattr(self, f.name)[:n]
            for f in fields(self)
            if isinstance(getattr(self, f.name), np.ndarray) and f.name not in ("theta_min", "theta_max", "control")
        }

    def trimmed(self) -> Trace:
        """The same trace holding only the steps run (views: nothing is copied)."""
        control = None if self.control is None else self.control[: self.steps_done]
        return Trace(**self.arrays(), control=control, parameter_names=self.parameter_names,
                     theta_min=self.theta_min, theta_max=self.theta_max, steps_done=self.steps_done,
                     stop_reason=self.stop_reason)


def _fill_known(
    trace: Trace, plant: Plant, desired: DesiredTrajectory, dt: float, ideal: bool, start: int, stop: int,
    passthrough: bool = True,
) -> None:
    """Rows known without running the step, filled in bulk: time, the precomputed wrench and,
    with ideal sensing, the measured state and the EE pose (from the pose error, exactly:
    ``p = p_d − e_p``, ``R = exp(e_r)ᵀ R_d`` since ``e_r = log(R_d Rᵀ)``)."""
    rows = slice(start, stop)
    trace.t[rows] = np.arange(start, stop) * dt
    trace.d[rows] = plant.d[rows]
    if passthrough:  # else every row's applied τ was stored by the loop (delay, lag)
        unsaturated = ~trace.saturated[rows]
        trace.tau[rows][unsaturated] = trace.tau_cmd[rows][unsaturated]
    if ideal:
        trace.q_meas[rows] = trace.q[rows]
        trace.v_meas[rows] = trace.v[rows]
        e = trace.e[rows]
        trace.p[rows] = desired.p_d[rows] - e[:, :3]
        trace.R[rows] = np.swapaxes(exp3_batch(e[:, 3:]), 1, 2) @ desired.R_d[rows]


def _error_too_large(e: np.ndarray, max_p2: float, max_r2: float, t: float) -> str:
    p2, r2 = float(e[:3] @ e[:3]), float(e[3:] @ e[3:])
    if p2 > max_p2:
        over = f"{np.sqrt(p2) * 1e3:.1f} mm over {np.sqrt(max_p2) * 1e3:.0f} mm"
        return f"diverged: position error {over} at t = {t:.3f} s"
    if r2 > max_r2:
        return f"diverged: orientation error {np.sqrt(r2):.3f} rad over {np.sqrt(max_r2):.3f} rad at t = {t:.3f} s"
    return ""


def _diverged(q: np.ndarray, v: np.ndarray, lo: np.ndarray, hi: np.ndarray, t: float) -> str:
    if not (np.isfinite(q).all() and np.isfinite(v).all()):
        return f"diverged: state is not finite at t = {t:.3f} s"
    j = int(np.flatnonzero((q < lo) | (q > hi))[0])
    return f"diverged: joint {j + 1} passed its limit at t = {t:.3f} s (q = {q[j]:.3f} rad)"


def run_loop(
    controller: Controller,
    plant: Plant,
    steps: int,
    rate: float,
    theta_true: np.ndarray,
    *,
    max_position_error: float,
    max_rotation_error: float,
    observer: Callable[[Trace, int], None] | None = None,
    block: int = 1000,
) -> Trace:
    """Run ``steps`` control periods; the result's ``stop_reason`` says how it ended.

    ``plant`` is any :class:`~darc_cli.plants.protocol.Plant`; the loop uses only its protocol."""
    n_theta = theta_true.shape[1]
    trace = Trace.allocate(steps, n_theta)
    trace.theta_true[:] = theta_true
    if n_theta != len(controller.parameter_names):
        raise ValueError(f"theta_true has {n_theta} columns for the controller's {len(controller.parameter_names)} "
                         "parameters")
    trace.parameter_names = controller.parameter_names
    trace.theta_min, trace.theta_max = controller.theta_min, controller.theta_max
    lo, hi = plant.robot.q_min, plant.robot.q_max
    dt = 1.0 / rate
    max_p2, max_r2 = max_position_error**2, max_rotation_error**2
    control = trace.control
    assert control is not None
    ideal = plant.ideal_sensing  # then the measured state is the state and the controller's FK the true pose
    passthrough = plant.passthrough  # then an unsaturated step applies τ_cmd itself, stored in bulk
    filled = 0
    q_rows, v_rows, saturated, tau_rows = trace.q, trace.v, trace.saturated, trace.tau
    try:
        for k in range(steps):
            t = k * dt
            q, v = plant.q, plant.v
            check = k % CHECK_EVERY == 0
            # NaN fails both comparisons, so one test covers "not finite" and "past a limit"
            if check and not ((q >= lo).all() and (q <= hi).all() and np.isfinite(v).all()):
                trace.stop_reason = _diverged(q, v, lo, hi, t)
                break
            q_m, v_m = plant.measure(k)
            out = controller.update(k, t, q_m, v_m)
            tau, sat = plant.saturate(out.tau)
            control[k] = out.buffer
            q_rows[k] = q
            v_rows[k] = v
            if sat:  # unsaturated rows get tau = tau_cmd in bulk
                saturated[k] = True
                tau_rows[k] = tau
            elif not passthrough:
                tau_rows[k] = tau
            if not ideal:
                trace.p[k], trace.R[k] = plant.ee_pose()
                trace.q_meas[k] = q_m
                trace.v_meas[k] = v_m
            if check:
                reason = _error_too_large(out.e, max_p2, max_r2, t)
                if reason:
                    trace.steps_done = k + 1
                    trace.stop_reason = reason
                    break
            plant.step(k, tau)
            trace.steps_done = k + 1
            if observer is not None and (k + 1) % block == 0:
                _fill_known(trace, plant, controller.desired, dt, ideal, filled, k + 1, passthrough)
                filled = k + 1
                observer(trace, k + 1)
    except KeyboardInterrupt:
        trace.stop_reason = f"interrupted at t = {trace.steps_done * dt:.3f} s"
    while True:  # the last rows and the observer's last call, even through a Ctrl-C (both are idempotent)
        try:
            _fill_known(trace, plant, controller.desired, dt, ideal, filled, trace.steps_done, passthrough)
            if observer is not None:
                observer(trace, trace.steps_done)
            return trace
        except KeyboardInterrupt:
            continue
