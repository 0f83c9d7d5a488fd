"""Run metrics of docs/design.md §6 and the Lyapunov function of §3-A, from a trace.

Errors here are those of the *true* state (the plant's q, q̇), not of what the
controller measured: the question is how well the arm tracked.
Reported in mm and mrad; everything else SI.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli import native
from darc_cli.loop import Trace  # a trace of any plant (docs/design.md §9): only its arrays are read
from darc_cli.reference import DesiredTrajectory
from darc_cli.robot import Robot
from darc_cli.taskspace import LWA, TaskSpaceModel, pose_error

__all__ = ["CONVERGENCE_TOLERANCES", "ErrorRows", "Metrics", "Totals", "adapts", "compute_metrics", "convergence_from",
           "convergence_metrics", "error_rows", "final_parameter_errors", "fk_errors", "last_quarter_start",
           "lyapunov", "metrics_from_arrays", "metrics_from_totals", "on_bound", "pose_errors",
           "relative_parameter_errors", "run_duration", "sensing_is_ideal", "settle_window", "torque_rate_rms",
           "torque_rows", "torque_step_rows", "true_errors"]

#: |θᵢ| below this fraction of the bound width counts as zero: the error is then relative to the width.
NEAR_ZERO = 0.01
#: the convergence metric's tolerances on the relative error (relative_parameter_errors)
CONVERGENCE_TOLERANCES = (0.02, 0.05, 0.10)
#: a settle time needs this long (s), or this share of the run, within tolerance before the end
MIN_WINDOW_S, MIN_WINDOW_SHARE = 0.5, 0.05


@dataclass(frozen=True)
class Metrics:
    position_rms_mm: float
    position_max_mm: float
    position_final_mm: float
    position_rms_axis_mm: tuple[float, float, float]
    position_max_axis_mm: tuple[float, float, float]
    position_final_axis_mm: tuple[float, float, float]  # |e_p| per axis at the last step
    rotation_rms_mrad: float
    rotation_max_mrad: float
    torque_rms: float  # N·m, over all joints
    torque_rms_joint: tuple[float, ...]
    saturation_fraction: float
    parameter_error: dict[str, float]  # |θ̂ − θ| at the end, per parameter
    parameter_error_norm: float
    steps: int
    duration: float
    # |θ̂ᵢ − θᵢ| / |θᵢ| (or / (θ_max,ᵢ − θ_min,ᵢ) where θᵢ ≈ 0) at the end: unitless, so it has a norm
    parameter_error_relative: dict[str, float] = field(default_factory=dict)
    parameter_error_relative_norm: float = 0.0  # as parameter_error_norm: 0 when nothing is estimated
    # Convergence of θ̂ (docs/design.md §8), judged on windows, never on the last sample; see convergence_metrics.
    parameter_settle_2pct_s: dict[str, float | None] = field(default_factory=dict)
    parameter_settle_5pct_s: dict[str, float | None] = field(default_factory=dict)
    parameter_settle_10pct_s: dict[str, float | None] = field(default_factory=dict)
    parameter_error_last_quarter: dict[str, float] = field(default_factory=dict)  # relative, time-averaged
    parameter_on_bound_share: dict[str, float] = field(default_factory=dict)
    # N·m/s: RMS over steps of |τ_k+1 − τ_k| / dt (the joint norm, as torque_rms): what sensor noise through
    # high gains costs an actuator; NaN for fewer than two steps
    torque_rate_rms: float = float("nan")

    def to_dict(self) -> dict:
        return asdict(self)


def relative_parameter_errors(theta_hat: np.ndarray, theta_true: np.ndarray, theta_min: np.ndarray,
                              theta_max: np.ndarray, scale: np.ndarray | None = None) -> np.ndarray:
    """``|θ̂ᵢ − θᵢ| / |θᵢ|``, or over the bound width ``θ_max,ᵢ − θ_min,ᵢ`` where ``θᵢ`` is about zero;
    over ``scale`` (one per parameter, e.g. the bound widths) when given.

    Parameters come in kg, kg·m, kg·m², N·m·s/rad and N·m: only relative errors can
    be put side by side or into one norm. A parameter whose scale is 0 or not finite
    (a zero one without finite bounds) has relative error 0 if estimated exactly and inf otherwise.
    """
    err = np.abs(np.asarray(theta_hat, float) - np.asarray(theta_true, float))
    if scale is not None:
        scale = np.asarray(scale, float)
        scale = np.where(np.isfinite(scale), scale, 0.0)
    else:
        scale = _metric_scale(np.abs(np.asarray(theta_true, float)), theta_min, theta_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.where(scale > 0, err / np.where(scale > 0, scale, 1.0), np.where(err == 0, 0.0, np.inf))
    return rel


def _metric_scale(ref: np.ndarray, theta_min: np.ndarray, theta_max: np.ndarray) -> np.ndarray:
    """The metrics' scale: ``|θᵢ|``, or the bound width where ``θᵢ`` is about zero."""
    width = np.asarray(theta_max, float) - np.asarray(theta_min, float)
    if width.shape != ref.shape[-1:]:
        width = np.full(ref.shape[-1:], np.inf)
    usable = np.isfinite(width) & (width > 0)
    return np.where(usable & (ref <= NEAR_ZERO * np.where(usable, width, 0.0)), width, ref)


def sensing_is_ideal(q: np.ndarray, q_meas: np.ndarray, v: np.ndarray, v_meas: np.ndarray) -> bool:
    """Whether these rows were measured exactly (NaN rows of a blown-up state count as measured: a copy is a copy)."""
    return bool(np.array_equal(q, q_meas, equal_nan=True) and np.array_equal(v, v_meas, equal_nan=True))


def fk_errors(robot: Robot, q: np.ndarray, v: np.ndarray, desired: DesiredTrajectory, data: pin.Data | None = None,
              rates: bool = True, kinematics: Any | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2 ``e`` and ``ė`` of the true rows ``q, v`` against the reference rows ``desired`` (FK per row);
    ``rates=False`` leaves ``ė`` zero (``e`` is the same bits either way).

    ``kinematics`` (:func:`darc_cli.native.kinematics` of ``robot.model``): the same rows in bulk, the same
    bits (:func:`_fk_errors_compiled`); the Python loop below is the reference."""
    n = len(q)
    if kinematics is not None:
        return _fk_errors_compiled(kinematics, q, v, desired, rates)
    model, fid = robot.model, robot.ee_frame_id
    data = model.createData() if data is None else data
    e = np.zeros((n, 6))
    e_dot = np.zeros((n, 6))
    for k in range(n):
        pin.computeJointJacobians(model, data, q[k])
        oMf = pin.updateFramePlacement(model, data, fid)
        pose_error(desired.p_d[k], desired.R_d[k], oMf.translation, oMf.rotation, out=e[k])
        if rates:
            e_dot[k] = desired.xd_dot[k] - pin.getFrameJacobian(model, data, fid, LWA) @ v[k]
    return e, e_dot


def _fk_errors_compiled(kinematics: Any, q: np.ndarray, v: np.ndarray, desired: DesiredTrajectory,
                        rates: bool) -> tuple[np.ndarray, np.ndarray]:
    """:func:`fk_errors`' rows in bulk: the poses (and ``J``) of all rows in one compiled call (Pinocchio's
    own FK, the same bits as its Python calls), then the same NumPy products — ``R_d Rᵀ`` and ``J q̇`` as
    stacked matmuls, which run the per-row BLAS kernels — and Pinocchio's ``log3`` per row, compiled.
    tests/test_metrics.py checks the bits against the Python rows."""
    n = len(q)
    e, e_dot = np.zeros((n, 6)), np.zeros((n, 6))
    if not n:
        return e, e_dot
    q = np.ascontiguousarray(q, dtype=float)
    p, R = np.empty((n, 3)), np.empty((n, 3, 3))
    J = np.empty((n, 6, 6)) if rates else None
    if J is not None:
        kinematics.jacobians(q, p, R, J)
    else:
        kinematics.poses(q, p, R)
    np.subtract(desired.p_d[:n], p, out=e[:, :3])
    rot = np.empty((n, 3))
    kinematics.log3_rows(np.matmul(desired.R_d[:n], np.swapaxes(R, 1, 2)), rot)
    e[:, 3:] = rot
    if J is not None:
        np.subtract(desired.xd_dot[:n], np.matmul(J, np.asarray(v, dtype=float)[:n, :, None])[:, :, 0], out=e_dot)
    return e, e_dot


def true_errors(robot: Robot, trace: Trace, desired: DesiredTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 2 pose error ``e`` and twist error ``ė`` of the true state, per step."""
    n = trace.steps_done
    if sensing_is_ideal(trace.q[:n], trace.q_meas[:n], trace.v[:n], trace.v_meas[:n]):
        # ideal sensing: the controller already computed these from this very state, same formula
        return trace.e[:n].copy(), trace.e_dot[:n].copy()
    return fk_errors(robot, trace.q[:n], trace.v[:n], desired, kinematics=native.kinematics(robot.model,
                                                                                         robot.ee_frame_id))


def lyapunov(
    robot: Robot, trace: Trace, desired: DesiredTrajectory, K: np.ndarray, Lambda: np.ndarray, epsilon: float,
    model: pin.Model | None = None,
) -> tuple[np.ndarray, np.ndarray, float]:
    """``V_s = ½ sᵀ M_x s`` along the run and the §3-A bound ``e^{−λt} V_s(0) + (ε/λ)(1 − e^{−λt})``.

    ``M_x`` is the plant's true task-space inertia (``model``, default the nominal),
    ``λ = 2 σ_min(K) / max_t σ_max(M_x)`` over the run. Returns ``(V_s, bound, λ)``.
    """
    ts = TaskSpaceModel(robot.model if model is None else model, robot.ee_frame_id)
    e, e_dot = true_errors(robot, trace, desired)
    s = e_dot + Lambda * e
    n = trace.steps_done
    V, sigma_max = ts.V_s(trace.q[:n], s)
    lam = 2.0 * float(np.min(K)) / float(sigma_max.max())
    t = trace.t[:n] - trace.t[0]
    bound = np.exp(-lam * t) * V[0] + (epsilon / lam) * (1.0 - np.exp(-lam * t))
    return V, bound, lam


def pose_errors(robot: Robot, q: np.ndarray, p_d: np.ndarray, R_d: np.ndarray) -> np.ndarray:
    """Eq. 2 pose error ``e`` (n, 6) of joint positions ``q`` (n, 6) against the poses ``p_d, R_d``."""
    model, data, fid = robot.model, robot.model.createData(), robot.ee_frame_id
    e = np.zeros((len(q), 6))
    for k in range(len(q)):
        pin.framesForwardKinematics(model, data, q[k])
        oMf = data.oMf[fid]
        pose_error(p_d[k], R_d[k], oMf.translation, oMf.rotation, out=e[k])
    return e


def metrics_from_arrays(
    robot: Robot, t: np.ndarray, q: np.ndarray, desired: DesiredTrajectory, *, tau: np.ndarray | None = None,
    saturated: np.ndarray | None = None, theta_hat: np.ndarray | None = None, theta_true: np.ndarray | None = None,
    parameter_names: tuple[str, ...] = (), theta_min: np.ndarray | None = None, theta_max: np.ndarray | None = None,
) -> Metrics:
    """:class:`Metrics` from plain arrays, e.g. logged by another simulator driving a darc controller.

    ``t`` (n,) and ``q`` (n, 6) are the times and true joint positions; each row is compared with
    the reference sample nearest its time (a host's float clock need not land on the grid).
    Torque, saturation and parameter metrics need ``tau`` (n, 6), ``saturated`` (n,) and
    ``theta_hat``/``theta_true`` (n, p); without them they are NaN, 0 and empty. With the bounds
    ``theta_min``/``theta_max`` (p,), relative errors of θᵢ ≈ 0 use the bound width and the
    convergence metrics are computed too.
    """
    t, q = np.asarray(t, dtype=float), np.asarray(q, dtype=float)
    dt = float(desired.t[1] - desired.t[0]) if desired.steps > 1 else 1.0
    k = np.clip(np.rint((t - desired.t[0]) / dt).astype(int), 0, desired.steps - 1)
    e = pose_errors(robot, q, desired.p_d[k], desired.R_d[k])
    n = len(t)
    theta_err = theta_rel = np.zeros(0)
    convergence: dict[str, dict[str, float | None]] = {}
    if theta_hat is not None and theta_true is not None and n:
        hat, true = np.asarray(theta_hat, dtype=float), np.asarray(theta_true, dtype=float)
        lo = np.zeros(0) if theta_min is None else np.asarray(theta_min, dtype=float)
        hi = np.zeros(0) if theta_max is None else np.asarray(theta_max, dtype=float)
        theta_err = np.abs(hat[n - 1] - true[n - 1])
        theta_rel = relative_parameter_errors(hat[n - 1], true[n - 1], lo, hi)  # no bounds: relative to |θᵢ|
        if theta_min is not None and theta_max is not None and theta_err.size:
            convergence = convergence_metrics(t, hat, true, lo, hi, parameter_names)
    tau_arr = np.full((n, 6), np.nan) if tau is None else np.asarray(tau, dtype=float)
    sat = np.zeros(n, dtype=bool) if saturated is None else np.asarray(saturated, dtype=bool)
    duration = float(t[-1] - t[0] + dt) if n > 1 else 0.0
    return metrics_from_totals(Totals.of(e, tau_arr, sat, dt), theta_err, parameter_names, duration, theta_rel,
                               convergence)


def settle_window(n: int, t: np.ndarray) -> float:
    """How long (s) θ̂ must stay within tolerance before the end of an ``n``-step run for a settle time
    (``t`` its first two times): ``MIN_WINDOW_S``, or ``MIN_WINDOW_SHARE`` of the run if longer."""
    dt = float(t[1] - t[0]) if n > 1 else 0.0
    return max(MIN_WINDOW_S, MIN_WINDOW_SHARE * n * dt)


def last_quarter_start(n: int) -> int:
    """The first step of the last quarter of an ``n``-step run (at least the last step)."""
    return n - max(1, n // 4)


#: θ̂ᵢ within this share of its bound width of a bound counts as on it: the projection leaves θ̂ᵢ on a bound
#: only to within rounding, and a last-bit difference (another CPU's kernels) must not decide the share
ON_BOUND_BAND = 1e-9


def on_bound(theta_hat: np.ndarray, theta_min: np.ndarray, theta_max: np.ndarray) -> np.ndarray:
    """(n, p) whether θ̂ᵢ sits on a projection bound (to within :data:`ON_BOUND_BAND` of its width) at each step."""
    lo, hi = np.asarray(theta_min, dtype=float), np.asarray(theta_max, dtype=float)
    band = ON_BOUND_BAND * (hi - lo)
    return (theta_hat <= (lo + band)[None, :]) | (theta_hat >= (hi - band)[None, :])


def convergence_from(settle: dict[float, dict[str, float | None]], last_quarter: np.ndarray,
                     on_share: np.ndarray, names: tuple[str, ...]) -> dict[str, dict[str, float | None]]:
    """The convergence metrics' dict from their reduced values: settle times per tolerance, the last
    quarter's mean relative error and the share of steps on a bound, per parameter."""
    out: dict[str, dict[str, float | None]] = {
        f"parameter_settle_{round(100 * tol)}pct_s": settle[tol] for tol in CONVERGENCE_TOLERANCES}
    out["parameter_error_last_quarter"] = {name: float(x) for name, x in zip(names, last_quarter, strict=True)}
    out["parameter_on_bound_share"] = {name: float(x) for name, x in zip(names, on_share, strict=True)}
    return out


def convergence_metrics(
    t: np.ndarray, theta_hat: np.ndarray, theta_true: np.ndarray, theta_min: np.ndarray, theta_max: np.ndarray,
    names: tuple[str, ...],
) -> dict[str, dict[str, float | None]]:
    """How θ̂ converged, per parameter, from plain arrays (one row per control step):

    - ``parameter_settle_{2,5,10}pct_s``: the time after which the relative error
      (:func:`relative_parameter_errors`: of ``|θᵢ|``, or of the bound width where θᵢ ≈ 0)
      stays within 2/5/10 % at every step until the end; None when it never does for a window
      of at least ``MIN_WINDOW_S`` s and ``MIN_WINDOW_SHARE`` of the run before the end (the
      last sample alone proves nothing);
    - ``parameter_error_last_quarter``: the relative error averaged over the last quarter;
    - ``parameter_on_bound_share``: the share of steps with θ̂ᵢ on a projection bound.

    ``θᵢ`` may change during the run (a payload picked or placed): the reference is per step.
    """
    from darc_cli.identification import settle_times

    n = t.size
    if n == 0 or theta_hat.shape[1] == 0:
        return {k: {} for k in ("parameter_settle_2pct_s", "parameter_settle_5pct_s", "parameter_settle_10pct_s",
                                "parameter_error_last_quarter", "parameter_on_bound_share")}
    rel = relative_parameter_errors(theta_hat, theta_true, theta_min, theta_max)
    window = settle_window(n, t)
    settle = {tol: settle_times(t, rel, tol, names, window) for tol in CONVERGENCE_TOLERANCES}
    last = rel[last_quarter_start(n):]
    return convergence_from(settle, last.mean(axis=0), on_bound(theta_hat, theta_min, theta_max).mean(axis=0), names)


def run_duration(n: int, t: np.ndarray) -> float:
    """A trace's duration (s): ``n`` control periods (``t`` its first two times), 0 for fewer than two steps."""
    return float(n * (t[1] - t[0])) if n > 1 else 0.0


def final_parameter_errors(theta_hat: np.ndarray, theta_true: np.ndarray, theta_min: np.ndarray,
                           theta_max: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``|θ̂ − θ|`` and its relative form (:func:`relative_parameter_errors`) at the last step (empty without θ̂)."""
    if not theta_hat.size:
        return np.zeros(0), np.zeros(0)
    return np.abs(theta_hat - theta_true), relative_parameter_errors(theta_hat, theta_true, theta_min, theta_max)


def compute_metrics(robot: Robot, trace: Trace, desired: DesiredTrajectory) -> Metrics:
    """The metrics of a run's trace (true state against the reference, docs/design.md §6)."""
    n = trace.steps_done
    if n == 0:
        return metrics_from_totals(Totals.of(np.zeros((0, 6)), np.zeros((0, 6)), np.zeros(0, dtype=bool)),
                                   np.zeros(0), (), 0.0)
    e, _ = true_errors(robot, trace, desired)
    theta_err, theta_rel = final_parameter_errors(trace.theta_hat[n - 1], trace.theta_true[n - 1], trace.theta_min,
                                                  trace.theta_max)
    dt = float(trace.t[1] - trace.t[0]) if n > 1 else float("nan")
    return metrics_from_totals(Totals.of(e, trace.tau[:n], trace.saturated[:n], dt), theta_err, trace.parameter_names,
                               run_duration(n, trace.t), theta_rel, _adaptive_convergence(trace, n))


@dataclass(frozen=True)
class ErrorRows:
    """Per-step terms of the error metrics (mm, mrad), of any rows of ``e``: everything the §6
    reductions read. ``p2, r2`` are ``|e_p|², |e_r|²`` (the RMS's 1-D means)."""

    p2: np.ndarray  # (m,)
    r2: np.ndarray  # (m,)
    pos2: np.ndarray  # (m, 3) e_p² per axis
    abs_pos: np.ndarray  # (m, 3)
    norm: np.ndarray  # (m,) |e_p|
    rot_norm: np.ndarray  # (m,) |e_r|


def error_rows(e: np.ndarray) -> ErrorRows:
    """The per-step terms of rows ``e`` (m, 6) of Eq. 2's pose error (m, rad)."""
    pos = e[:, :3] * 1e3
    rot = e[:, 3:] * 1e3
    norm = np.linalg.norm(pos, axis=1)
    return ErrorRows(norm**2, np.sum(rot**2, axis=1), pos**2, np.abs(pos), norm, np.linalg.norm(rot, axis=1))


def torque_rows(tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(|τ|², τ²)`` per step of rows ``tau`` (m, 6): the torque RMS's 1-D and per-joint terms."""
    tau2 = tau**2
    return np.sum(tau2, axis=1), tau2


def torque_step_rows(tau: np.ndarray) -> np.ndarray:
    """``|τ_k+1 − τ_k|²`` of consecutive rows of ``tau`` (m, 6): the torque-rate RMS's 1-D terms (m − 1,)."""
    return np.sum(np.diff(tau, axis=0) ** 2, axis=1)


@dataclass(frozen=True)
class Totals:
    """The reduced values the run metrics are made of (sums as NumPy's ``np.mean`` computes them:
    pairwise over the whole length for the 1-D series, row by row along axis 0 for the others)."""

    n: int
    p2_sum: float
    r2_sum: float
    t2_sum: float
    pos2_sum: np.ndarray  # (3,)
    tau2_sum: np.ndarray  # (6,)
    norm_max: float
    rot_max: float
    abs_pos_max: np.ndarray  # (3,)
    norm_final: float
    abs_pos_final: np.ndarray  # (3,)
    saturated: int  # steps
    dtau2_sum: float = float("nan")  # Σ |τ_k+1 − τ_k|² over the n − 1 steps (NaN below two steps)
    dt: float = float("nan")  # the control period the torque rate is per

    @classmethod
    def of(cls, e: np.ndarray, tau: np.ndarray, saturated: np.ndarray, dt: float = float("nan")) -> Totals:
        """The totals of whole arrays ``e`` (n, 6), ``tau`` (n, 6), ``saturated`` (n,); ``dt`` the control period."""
        n = len(e)
        if n == 0:
            return cls(0, np.nan, np.nan, np.nan, np.full(3, np.nan), np.full(6, np.nan), np.nan, np.nan,
                       np.full(3, np.nan), np.nan, np.full(3, np.nan), 0)
        rows = error_rows(e)
        t2, tau2 = torque_rows(tau)
        return cls(n, np.add.reduce(rows.p2), np.add.reduce(rows.r2), np.add.reduce(t2),
                   np.add.reduce(rows.pos2, axis=0), np.add.reduce(tau2, axis=0), rows.norm.max(),
                   rows.rot_norm.max(), rows.abs_pos.max(axis=0), rows.norm[-1], rows.abs_pos[-1],
                   int(np.count_nonzero(saturated)),
                   np.add.reduce(torque_step_rows(tau)) if n > 1 else float("nan"), dt)


def metrics_from_totals(totals: Totals, theta_err: np.ndarray, names: tuple[str, ...], duration: float,
                        theta_rel: np.ndarray | None = None,
                        convergence: dict[str, dict[str, float | None]] | None = None) -> Metrics:
    """:class:`Metrics` from a run's :class:`Totals` and its final parameter errors (docs/design.md §6)."""
    n = totals.n
    if n == 0:
        nan3 = (float("nan"),) * 3
        return Metrics(float("nan"), float("nan"), float("nan"), nan3, nan3, nan3, float("nan"), float("nan"),
                       float("nan"), (float("nan"),) * 6, 0.0, {}, float("nan"), 0, 0.0)
    theta_rel = np.zeros(0) if theta_rel is None else theta_rel
    return Metrics(
        position_rms_mm=float(np.sqrt(totals.p2_sum / n)),
        position_max_mm=float(totals.norm_max),
        position_final_mm=float(totals.norm_final),
        position_rms_axis_mm=tuple(float(x) for x in np.sqrt(totals.pos2_sum / n)),  # type: ignore[arg-type]
        position_max_axis_mm=tuple(float(x) for x in totals.abs_pos_max),  # type: ignore[arg-type]
        position_final_axis_mm=tuple(float(x) for x in totals.abs_pos_final),  # type: ignore[arg-type]
        rotation_rms_mrad=float(np.sqrt(totals.r2_sum / n)),
        rotation_max_mrad=float(totals.rot_max),
        torque_rms=float(np.sqrt(totals.t2_sum / n)),
        torque_rms_joint=tuple(float(x) for x in np.sqrt(totals.tau2_sum / n)),
        saturation_fraction=totals.saturated / n,
        parameter_error={name: float(x) for name, x in zip(names, theta_err, strict=True)},
        parameter_error_norm=float(np.linalg.norm(theta_err)),
        steps=n,
        duration=duration,
        parameter_error_relative={name: float(x) for name, x in zip(names, theta_rel, strict=True)},
        parameter_error_relative_norm=float(np.linalg.norm(theta_rel)),
        **(convergence or {}),  # type: ignore[arg-type]
        torque_rate_rms=torque_rate_rms(totals),
    )


def torque_rate_rms(totals: Totals) -> float:
    """N·m/s: ``sqrt(Σ|Δτ|² / (n − 1)) / dt`` (NaN below two steps)."""
    if totals.n < 2:
        return float("nan")
    return float(np.sqrt(totals.dtau2_sum / (totals.n - 1)) / totals.dt)


def adapts(theta_hat: np.ndarray) -> bool:
    """Whether θ̂ changed during the run (False without θ̂ or with Γ = 0: no convergence metrics)."""
    return bool(theta_hat.shape[1]) and not np.all(theta_hat == theta_hat[0])


def _adaptive_convergence(trace: Trace, n: int) -> dict[str, dict[str, float | None]]:
    """:func:`convergence_metrics` for a controller that adapts (empty for one without θ̂ or with Γ = 0)."""
    if not adapts(trace.theta_hat[:n]):
        return {}
    return convergence_metrics(trace.t[:n], trace.theta_hat[:n], trace.theta_true[:n], trace.theta_min,
                               trace.theta_max, trace.parameter_names)
