"""The reference precompute's Pinocchio loops (docs/design.md §3), each in Python and compiled.

:func:`ik_block` (the sequential IK continuation), :func:`kinematics` (J and FK at ``q_d``),
:func:`jdot_qdot` and :func:`model_terms` (``Y_d``, ``F_nom,d`` at the hold midpoint) take the
compiled loops of :func:`compiled_kernels` (``darc_cli._native.Kinematics``, one call per block of
rows) as ``kin``, or ``None`` for the Python loops written here, which are the readable reference
(``DARC_NATIVE=0`` or :func:`darc_cli.native.python_only` gives ``None``). The two agree to a few
ulps, not bit for bit (Eigen's LU is not LAPACK's ``dgesv``), so the reference cache key names
which one computed a reference (:func:`darc_cli.reference_cache.implementation`).
:mod:`darc_cli.reference` runs them block by block with the feasibility checks.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli import native
from darc_cli.robot import Robot
from darc_cli.taskspace import LWA, IKResult, TaskSpaceModel
from darc_cli.trajectories import Samples

__all__ = ["IK_TOL", "NEWTON_TRUST", "compiled_kernels", "ik_block", "ik_seed", "jdot_qdot", "kinematics",
           "model_terms"]

LOCAL = pin.ReferenceFrame.LOCAL


def compiled_kernels(robot: Robot) -> Any | None:
    """The compiled reference loops of the robot's model and EE frame (``darc_cli._native.Kinematics``:
    ``ik_continue``, ``jacobians``, ``jdot_qdot_rows``, ``model_terms``), or None on the Python path."""
    return native.kinematics(robot.model, robot.ee_frame_id)


#: IK tolerance (m, rad) on the Eq. 2 residual, the round trip every ``q_d`` passes
IK_TOL = 1e-11
#: a predicted Newton step larger than this (rad) goes through the full damped IK instead
NEWTON_TRUST = 1e-3
#: rows per pass of the Python model_terms: bounds its temporaries
ROWS = 2048


def ik_seed(q_d: np.ndarray, k: int, q_home: np.ndarray) -> np.ndarray:
    """IK seed for sample ``k``: the quadratic through the last three ``q_d`` (error O(q⃛ dt³))."""
    if k >= 3:  # in place, the same operations in the same order: 3.0 * (q₋₁ − q₋₂) + q₋₃
        q = np.subtract(q_d[k - 1], q_d[k - 2])
        return np.add(np.multiply(q, 3.0, out=q), q_d[k - 3], out=q)
    if k == 2:
        return 2.0 * q_d[1] - q_d[0]
    return q_d[0].copy() if k == 1 else q_home.copy()


def ik_block(ts: TaskSpaceModel, samples: Samples, q_home: np.ndarray, start: int, stop: int,
             q_d: np.ndarray, *, kin: Any | None = None) -> tuple[int, IKResult | None]:
    """The sequential part: ``q_d[start:stop]`` by IK continuation; (samples done, the failed IK if one failed).

    From the predictor a single undamped Newton step ``Δq = J⁻¹ e`` (Eq. 2's error) lands
    within ≈ |e|² of the solution; it is checked afterwards with the batched round trip
    (:func:`kinematics`). A step longer than :data:`NEWTON_TRUST` (the start, a kink in the
    path, a near-singularity) goes through :meth:`TaskSpaceModel.ik` as before. With ``kin``
    (:func:`compiled_kernels`; ``q_d`` C-contiguous) the Newton steps run compiled up to the next
    sample that needs the full IK, which Python does before resuming from the sample after it.
    """
    if kin is not None:
        return _ik_block_compiled(kin, ts, samples, q_home, start, stop, q_d)
    model, data, fid = ts.model, ts.data, ts.fid
    jacobians, place, frame_jacobian, log3 = (
        pin.computeJointJacobians, pin.updateFramePlacement, pin.getFrameJacobian, pin.log3)
    dgesv = _dgesv()
    P, R = samples.p, samples.R
    e = np.empty(6)
    e_p, e_w, subtract, dot, trust = e[:3], e[3:], np.subtract, np.dot, NEWTON_TRUST
    for k in range(start, stop):
        q = ik_seed(q_d, k, q_home)
        jacobians(model, data, q)
        oMee = place(model, data, fid)
        subtract(P[k], oMee.translation, out=e_p)
        e_w[:] = log3(dot(R[k], oMee.rotation.T))
        _, _, dq, info = dgesv(frame_jacobian(model, data, fid, LWA), e, overwrite_a=1)
        if info or not all(-trust < x < trust for x in dq.tolist()):  # singular J, NaN (no x compares), long step
            result = ts.ik(P[k], R[k], q, tol=IK_TOL, max_iter=100)
            if not result.success:
                return k, result
            q_d[k] = result.q
        else:
            np.add(q, dq, out=q_d[k])
    return stop, None


def _ik_block_compiled(kin: Any, ts: TaskSpaceModel, samples: Samples, q_home: np.ndarray, start: int, stop: int,
                       q_d: np.ndarray) -> tuple[int, IKResult | None]:
    """:func:`ik_block` with its Newton continuation in ``kin.ik_continue``, the full damped IK in Python."""
    P, R = np.ascontiguousarray(samples.p, dtype=float), np.ascontiguousarray(samples.R, dtype=float)
    home = np.ascontiguousarray(q_home, dtype=float)
    k = start
    while (k := kin.ik_continue(P, R, home, q_d, k, stop, NEWTON_TRUST)) < stop:
        result = ts.ik(P[k], R[k], ik_seed(q_d, k, q_home), tol=IK_TOL, max_iter=100)
        if not result.success:
            return k, result
        q_d[k] = result.q
        k += 1
    return stop, None


@cache
def _dgesv() -> Callable[..., tuple[np.ndarray, np.ndarray, np.ndarray, int]]:
    """LAPACK's ``dgesv`` without NumPy's per-call overhead (a 6×6 solve per IK step)."""
    from scipy.linalg import lapack

    return lapack.dgesv


def kinematics(ts: TaskSpaceModel, q: np.ndarray, *, kin: Any | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``J(q_k)``, EE positions and rotations for the rows of ``q``: one Pinocchio pass each, preallocated
    (with ``kin``, :func:`compiled_kernels`, all rows in one compiled call)."""
    n = q.shape[0]
    J, p, R = np.empty((n, 6, 6)), np.empty((n, 3)), np.empty((n, 3, 3))
    if kin is not None:
        kin.jacobians(np.ascontiguousarray(q, dtype=float), p, R, J)
        return J, p, R
    model, data, fid = ts.model, ts.data, ts.fid
    for i in range(n):
        pin.computeJointJacobians(model, data, q[i])
        oMee = pin.updateFramePlacement(model, data, fid)
        J[i] = pin.getFrameJacobian(model, data, fid, LWA)
        p[i] = oMee.translation
        R[i] = oMee.rotation
    return J, p, R


def jdot_qdot(ts: TaskSpaceModel, q: np.ndarray, v: np.ndarray, *, kin: Any | None = None) -> np.ndarray:
    """``J̇(q_k, q̇_k) q̇_k`` for the rows of ``q, v`` (:meth:`TaskSpaceModel.jdot_qdot`, preallocated; with
    ``kin``, :func:`compiled_kernels`, all rows in one compiled call)."""
    out = np.empty((q.shape[0], 6))
    if kin is not None:
        kin.jdot_qdot_rows(np.ascontiguousarray(q, dtype=float), np.ascontiguousarray(v, dtype=float), out)
        return out
    model, data, fid, zero = ts.model, ts.data, ts.fid, np.zeros(ts.n)
    for i in range(q.shape[0]):
        pin.forwardKinematics(model, data, q[i], v[i], zero)
        out[i] = pin.getFrameClassicalAcceleration(model, data, fid, LWA).vector
    return out


def model_terms(
    robot: Robot,
    q_d: np.ndarray,
    qd_dot: np.ndarray,
    qd_ddot: np.ndarray,
    dt: float,
    parameter_set: str,
    Y_d: np.ndarray,
    F_nom: np.ndarray,
    *,
    kin: Any | None = None,
) -> None:
    """``Y_d`` and ``F_nom,d`` at the middle of each hold interval, into the given arrays.

    The torque computed at ``t_k`` is held over ``[t_k, t_k + dt)`` (ZOH), so the
    model terms are evaluated at ``t_k + dt/2``: the hold then matches the
    interval's average demand to second order. The midpoint state is the Taylor
    expansion ``q_d + q̇_d dt/2 + q̈_d dt²/8`` with rates and accelerations averaged
    over the interval. Measured on ur5 ``nominal``/``circle``: RMS tracking error of the
    model-based controllers 1.25 µm at ``t_k``, 0.55 µm at the midpoint.

    Per block: one Pinocchio loop (J, RNEA, the payload body's regressor) into
    preallocated arrays, the friction columns for all samples at once, one stacked solve.
    With ``kin`` (:func:`compiled_kernels`) the loop and the solves are one compiled call.
    """
    n_theta = Y_d.shape[2]
    if q_d.shape[0] == 0:
        return
    v_s = robot.spec.friction.v_s
    v_next = np.vstack((qd_dot[1:], qd_dot[-1:]))
    a_next = np.vstack((qd_ddot[1:], qd_ddot[-1:]))
    q_mid = q_d + qd_dot * (0.5 * dt) + qd_ddot * (0.125 * dt * dt)
    v_mid = 0.5 * (qd_dot + v_next)
    a_mid = 0.5 * (qd_ddot + a_next)
    payload, friction = "payload" in parameter_set, "friction" in parameter_set
    if kin is not None:
        _model_terms_compiled(kin, q_mid, v_mid, a_mid, payload, friction, v_s, Y_d, F_nom)
        return
    ts = TaskSpaceModel(robot)
    model, data, fid, j = ts.model, ts.data, ts.fid, ts.last_joint
    rows = np.arange(6)
    for start in range(0, q_d.shape[0], ROWS):
        s = slice(start, min(q_d.shape[0], start + ROWS))
        q, v, a = q_mid[s], v_mid[s], a_mid[s]
        n = q.shape[0]
        JT, J_body, Y_body = np.empty((n, 6, 6)), np.empty((n, 6, 6)), np.empty((n, 6, 10))
        rhs = np.zeros((n, 6, 1 + n_theta))  # [τ_nom | Y_θ]: one batched solve with J⁻ᵀ for both
        for i in range(n):
            pin.computeJointJacobians(model, data, q[i])
            JT[i] = pin.getFrameJacobian(model, data, fid, LWA).T
            if payload:
                J_body[i] = pin.getJointJacobian(model, data, j, LOCAL)
            rhs[i, :, 0] = pin.rnea(model, data, q[i], v[i], a[i])
            if payload:  # the payload body's wrench regressor, from this RNEA pass
                Y_body[i] = pin.jointBodyRegressor(model, data, j)
        if payload:  # its 10 columns of Pinocchio's joint-torque regressor, J_bodyᵀ Y_body, without the other 50
            rhs[:, :, 1:11] = np.swapaxes(J_body, 1, 2) @ Y_body
        if friction:  # friction_regressor's [diag(q̇), diag(tanh(q̇/v_s))], all samples at once
            off = 11 if payload else 1
            rhs[:, rows, off + rows] = v
            rhs[:, rows, off + 6 + rows] = np.tanh(v / v_s)
        out = np.linalg.solve(JT, rhs)  # Y_x of Eq. 1, J⁻ᵀ Y_θ, and J⁻ᵀ τ_nom
        F_nom[s] = out[:, :, 0]
        Y_d[s] = out[:, :, 1:]


def _model_terms_compiled(kin: Any, q: np.ndarray, v: np.ndarray, a: np.ndarray, payload: bool, friction: bool,
                          v_s: float, Y_d: np.ndarray, F_nom: np.ndarray) -> None:
    """:func:`model_terms`' loop and solve in ``kin.model_terms`` (into the outputs, or copies where they are views)."""
    direct = Y_d.flags.c_contiguous and F_nom.flags.c_contiguous and Y_d.dtype == F_nom.dtype == np.float64
    Y, F = (Y_d, F_nom) if direct else (np.empty(Y_d.shape), np.empty(F_nom.shape))
    kin.model_terms(q, v, a, payload, friction, float(v_s), F, Y)
    if not direct:
        Y_d[...], F_nom[...] = Y, F
