"""Fixed-rate closed loop: controller ⇄ plant, a preallocated trace window (docs/design.md §5).

The loop does no I/O. It reads the run's per-step inputs window by window
(:class:`~darc_cli.window.InputWindow`) and writes a :class:`Trace` of the same rows:
either one window for the whole run (``window=None``: the trace a notebook keeps) or a
bounded window that is reused, so a run of any length holds the same memory.
Observers (progress bars, recorders: the store of a streamed run) get a callback every
``block`` steps and only read the trace; they never steer the loop. Each full window is
then handed to ``accumulate`` (the online metrics) and reused. A run that diverges, is
interrupted (Ctrl-C), or whose reference turns out infeasible part-way stops with a
stated reason and keeps every step up to that point.
"""

from __future__ import annotations

from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field, fields

import numpy as np

from darc_cli.control import Controller, ControllerError, control_views, control_width
from darc_cli.errors import DarcError
from darc_cli.plants.protocol import Plant
from darc_cli.plants.truth import TRUTH_WINDOW
from darc_cli.taskspace import exp3_batch
from darc_cli.window import InputWindow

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

    Row ``i`` is control step ``k0 + i``: a streamed run's trace is a window of the run that the
    loop reuses (``k0`` moves on); a kept trace has ``k0 = 0`` and every step. ``steps_done``
    counts steps of the whole run, so the window holds ``steps_done − k0`` filled rows.
    ``window`` is the :class:`~darc_cli.window.InputWindow` of the same steps (the reference rows
    the recorders draw beside the trace).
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
    #: the run's inputs for the steps of these rows (rows ``[k0, k0 + len)``), set by the loop
    window: InputWindow | None = field(default=None, repr=False)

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

    @property
    def rows(self) -> int:
        """Rows of this window that hold steps run (``steps_done − k0``)."""
        return max(0, self.steps_done - self.k0)

    def arrays(self) -> dict[str, np.ndarray]:
        """The per-step arrays, trimmed to the steps actually run (of this window)."""
        n = self.rows
        return {
            f.name: getattr(self, f.name)[:n]
            for f in fields(self)
            if isinstance(getattr(self, f.name), np.ndarray) and f.name not in ("theta_min", "theta_max", "control")
        }

    def trimmed(self) -> Trace:
        """The same trace holding only the steps run (views: nothing is copied)."""
        control = None if self.control is None else self.control[: self.rows]
        return Trace(**self.arrays(), control=control, parameter_names=self.parameter_names,
                     theta_min=self.theta_min, theta_max=self.theta_max, steps_done=self.steps_done,
                     stop_reason=self.stop_reason, k0=self.k0, window=self.window)


#: A plant's batch EE pose (``ee_poses(q_rows, p_out, R_out)``: :meth:`PinocchioPlant.ee_poses`)
Poses = Callable[[np.ndarray, np.ndarray, np.ndarray], None]
#: A plant's batch readings (``measured_rows(k0, q_rows, v_rows, q_out, v_out)``: :meth:`PinocchioPlant.measured_rows`)
Readings = Callable[[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def _fill_known(trace: Trace, dt: float, ideal: bool, start: int, stop: int, passthrough: bool = True,
                poses: Poses | None = None, readings: Readings | None = None) -> None:
    """Rows of steps ``[start, stop)`` known without running the step, filled in bulk from the
    trace's input window: time, the wrench, the plant's θ and, with ideal sensing, the measured
    state and the EE pose (from the pose error, exactly: ``p = p_d − e_p``, ``R = exp(e_r)ᵀ R_d``
    since ``e_r = log(R_d Rᵀ)``); with measured sensing and ``poses`` (the plant's batch FK), the
    EE pose of the true rows stored, and with ``readings``, the measured rows."""
    window = trace.window
    assert window is not None
    rows = slice(start - trace.k0, stop - trace.k0)
    inputs = slice(start - window.k0, stop - window.k0)
    trace.t[rows] = np.arange(start, stop) * dt
    trace.d[rows] = window.d[inputs]
    trace.theta_true[rows] = window.theta_true[inputs]
    if passthrough:  # else every row's applied τ was stored by the loop (delay, lag)
        unsaturated = ~trace.saturated[rows]
        trace.tau[rows][unsaturated] = trace.tau_cmd[rows][unsaturated]
    if ideal:
        trace.q_meas[rows] = trace.q[rows]
        trace.v_meas[rows] = trace.v[rows]
        e = trace.e[rows]
        trace.p[rows] = window.desired.p_d[inputs] - e[:, :3]
        trace.R[rows] = np.swapaxes(exp3_batch(e[:, 3:]), 1, 2) @ window.desired.R_d[inputs]
    else:
        if poses is not None:
            poses(trace.q[rows], trace.p[rows], trace.R[rows])
        if readings is not None:
            readings(start, trace.q[rows], trace.v[rows], trace.q_meas[rows], trace.v_meas[rows])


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


#: What the loop hands each window to once its observers have seen it: ``(trace, window, rows)``
#: (the metrics accumulator's ``add``).
Accumulate = Callable[[Trace, InputWindow, int], None]


def run_loop(
    controller: Controller,
    plant: Plant,
    steps: int,
    rate: float,
    inputs: Callable[[int, int], InputWindow],
    *,
    max_position_error: float,
    max_rotation_error: float,
    observer: Callable[[Trace, int], None] | None = None,
    block: int = 1000,
    window: int | None = None,
    accumulate: Accumulate | None = None,
    guard: Callable[[], AbstractContextManager[object]] | None = None,
) -> Trace:
    """Run ``steps`` control periods; the result's ``stop_reason`` says how it ended.

    ``plant`` is any :class:`~darc_cli.plants.protocol.Plant`; the loop uses only its protocol.
    ``inputs(k0, k1)`` gives the run's inputs of steps ``[k0, k1)`` (``Prepared.inputs``), asked
    for window by window in order. ``window``: rows of the trace, reused (rounded up to whole
    ``block``s when there is an observer); None: one window for the whole run, the trace kept.
    Every full window is handed to ``observer`` (as every block), then to ``accumulate``, then
    reused; the last one, however far it got, too. ``guard()`` wraps each ``accumulate`` call
    (the run driver holds stop signals there, so a window is never added twice) and each fetch of
    a window's inputs (a streamed reference writes its blocks to the disk cache meanwhile: a stop
    raised inside a file write breaks the writer's own clean-up, and the run with it).
    A :class:`~darc_cli.errors.DarcError` from the inputs (a reference found infeasible part-way)
    stops the run: ``stop_reason = "reference infeasible: …"``, every step before it kept; so does a
    :class:`~darc_cli.control.ControllerError` (``"controller failed: …"``)."""
    n_theta = len(controller.parameter_names)
    size = steps if window is None else max(1, min(steps, int(window)))
    if observer is not None and size < steps:  # observers see whole blocks of one window
        size = -(-size // block) * block
    trace = Trace.allocate(size, n_theta)
    trace.parameter_names = controller.parameter_names
    trace.theta_min, trace.theta_max = controller.theta_min, controller.theta_max
    lo, hi = plant.robot.q_min, plant.robot.q_max
    dt = 1.0 / rate
    max_p2, max_r2 = max_position_error**2, max_rotation_error**2
    control = trace.control
    assert control is not None
    ideal = plant.ideal_sensing  # then the measured state is the state and the controller's FK the true pose
    passthrough = plant.passthrough  # then an unsaturated step applies τ_cmd itself, stored in bulk
    # measured sensing: the EE pose of the true rows, in bulk when the plant has a batch FK, else per step
    poses: Poses | None = None if ideal else getattr(plant, "ee_poses", None)
    pose_per_step = not ideal and poses is None
    # the readings, in bulk where the plant can give them and a window's rows lie within the truth windows
    # the plant holds (a longer trace window's fill would draw older noise windows again: per step then)
    readings: Readings | None = None
    if not ideal and size <= TRUTH_WINDOW and getattr(plant, "readings_in_bulk", False):
        readings = getattr(plant, "measured_rows", None)
    readings_per_step = not ideal and readings is None
    hold = guard if guard is not None else nullcontext
    observing = False  # inside an observer call (its DarcError is not an input's)
    filled = 0  # steps whose known rows are filled
    added = -1  # the k0 of the last window handed to accumulate
    q_rows, v_rows, saturated, tau_rows = trace.q, trace.v, trace.saturated, trace.tau
    qm_rows, vm_rows = trace.q_meas, trace.v_meas
    try:
        k0 = 0
        while True:
            k1 = min(steps, k0 + size)
            trace.window = None  # until the inputs come: the rows before k0 are all handed over
            with hold():
                win = inputs(k0, k1)
            if win.k0 != k0 or win.k1 != k1:
                raise ValueError(f"inputs({k0}, {k1}) gave the rows [{win.k0}, {win.k1})")
            if n_theta != win.theta_true.shape[1]:
                raise ValueError(f"theta_true has {win.theta_true.shape[1]} columns for the controller's {n_theta} "
                                 "parameters")
            trace.k0, trace.window = k0, win
            stopped = False
            for i in range(k1 - k0):
                k = k0 + i
                t = k * dt
                q, v = plant.q, plant.v
                check = k % CHECK_EVERY == 0
                # NaN fails both comparisons, so one test covers "not finite" and "past a limit"
                if check and not ((q >= lo).all() and (q <= hi).all() and np.isfinite(v).all()):
                    trace.stop_reason = _diverged(q, v, lo, hi, t)
                    stopped = True
                    break
                q_m, v_m = plant.measure(k)
                out = controller.update(k, t, q_m, v_m)
                tau, sat = plant.saturate(out.tau)
                control[i] = out.buffer
                q_rows[i] = q
                v_rows[i] = v
                if sat:  # unsaturated rows get tau = tau_cmd in bulk
                    saturated[i] = True
                    tau_rows[i] = tau
                elif not passthrough:
                    tau_rows[i] = tau
                if pose_per_step:
                    trace.p[i], trace.R[i] = plant.ee_pose()
                if readings_per_step:
                    qm_rows[i] = q_m
                    vm_rows[i] = v_m
                if check:
                    reason = _error_too_large(out.e, max_p2, max_r2, t)
                    if reason:
                        trace.steps_done = k + 1
                        trace.stop_reason = reason
                        stopped = True
                        break
                plant.step(k, tau)
                trace.steps_done = k + 1
                if observer is not None and (k + 1) % block == 0:
                    _fill_known(trace, dt, ideal, filled, k + 1, passthrough, poses, readings)
                    filled = k + 1
                    observing = True
                    observer(trace, k + 1)
                    observing = False
            if stopped or k1 >= steps:
                break
            # a full window, not the last: every observer has seen it (it ends on a block); hand it on, reuse it
            _fill_known(trace, dt, ideal, filled, k1, passthrough, poses, readings)
            filled = k1
            if accumulate is not None:
                with hold():
                    accumulate(trace, win, k1 - k0)
                    added = k0
            saturated[:] = False  # the only rows the loop sets on some steps only
            k0 = k1
    except KeyboardInterrupt:
        trace.stop_reason = f"interrupted at t = {trace.steps_done * dt:.3f} s"
    except ControllerError as err:  # a plugin raised or returned a bad τ: its steps so far are kept
        trace.stop_reason = f"controller failed: {err}"
    except DarcError as err:  # the streamed reference (or another input) is infeasible from here on
        if observing:  # an observer's own error is not the run's: it fails the run as before
            raise
        trace.stop_reason = f"reference infeasible: {getattr(err, 'message', None) or err}"
    if trace.window is None:  # stopped fetching the next window's inputs: every step run is handed over
        trace.k0 = trace.steps_done
    while True:  # the last rows and the observer's last call, even through a Ctrl-C (both are idempotent)
        try:
            if trace.window is not None:
                _fill_known(trace, dt, ideal, filled, trace.steps_done, passthrough, poses, readings)
            if observer is not None:
                observer(trace, trace.steps_done)
            if accumulate is not None and added != trace.k0 and trace.window is not None:
                with hold():
                    accumulate(trace, trace.window, trace.rows)
                    added = trace.k0
            return trace
        except KeyboardInterrupt:
            continue
