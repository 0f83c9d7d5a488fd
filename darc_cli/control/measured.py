"""Model terms on the *measured* state with a reference velocity (docs/controllers.md, "Measured regressor").

Slotine–Li and ARC compensate ``M_x(q) ẍ_r + C_x(q, q̇) ẋ_r + G_x(q)`` at the measured ``q, q̇``
with ``ẋ_r = ẋ_d + Λe``, ``ẍ_r = ẍ_d + Λė``. In joint space, with ``q̇_r = J⁻¹ẋ_r`` and
``q̈_r = J⁻¹(ẍ_r − J̇ q̇_r)``, that is ``Jᵀ``-mapped ``M q̈_r + C(q, q̇) q̇_r + g``, ``C`` the
Christoffel factorization (``Ṁ − 2C`` skew). Its Christoffel symbols are symmetric in the two
velocities, so ``C(q, q̇) q̇_r`` is the polarization of RNEA's velocity term::

    C(q̇) q̇_r = ¼ [h(q̇ + q̇_r) − h(q̇ − q̇_r)],      h(w) = rnea(q, w, 0) − g(q)

and the same identity holds column by column for the joint-torque regressor (it is linear in the
inertial parameters). Three RNEA passes give both the nominal terms and the payload's columns.
Where the compiled kinematics run the step (``ctx.kinematics``), one compiled call does all of it
(``Kinematics.measured_terms``, the same Pinocchio calls in C++); these lines stay the reference.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from darc_cli.control.interface import LawContext, Step
from darc_cli.taskspace import LWA

__all__ = ["MeasuredTerms"]

LOCAL = pin.ReferenceFrame.LOCAL


class MeasuredTerms:
    """``F_nom(x, ẋ, ẋ_r, ẍ_r)`` and ``Y(x, ẋ, ẋ_r, ẍ_r)`` of the context's adapted set, per step."""

    def __init__(self, ctx: LawContext) -> None:
        self.ctx = ctx
        self.model, self.data = ctx.model, ctx.data
        self.joint = ctx.model.frames[ctx.frame_id].parentJoint
        self.payload = "payload" in ctx.parameter_set
        self.friction = "friction" in ctx.parameter_set
        self.v_s = ctx.robot.spec.friction.v_s
        n, p = ctx.model.nv, len(ctx.parameter_names)
        self.rhs = np.zeros((n, 1 + p))  # [τ_nom | Y_θ]: one solve with Jᵀ for both
        self.qr_dot, self.qr_ddot = np.zeros(n), np.zeros(n)
        self._zero = np.zeros(n)
        self._rows = np.arange(n)
        self.F, self.Y = np.zeros(n), np.zeros((n, p))  # the compiled call's outputs, reused each step

    def terms(self, step: Step, xr_dot: np.ndarray, xr_ddot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(F_nom, Y)``: the nominal model's task-space force and the adapted set's regressor (6 × p);
        compiled, the same two arrays every step (overwritten by the next)."""
        model, data, q, v = self.model, self.data, step.q, step.v
        kin = self.ctx.kinematics
        if kin is not None:  # its J and LU are this step's (the runner's errors call)
            kin.measured_terms(q, v, xr_dot, xr_ddot, self.payload, self.friction, self.v_s, self.F, self.Y)
            return self.F, self.Y
        step.solve(xr_dot, self.qr_dot)
        pin.computeJointJacobiansTimeVariation(model, data, q, v)
        pin.updateFramePlacements(model, data)
        Jdot = pin.getFrameJacobianTimeVariation(model, data, self.ctx.frame_id, LWA)
        step.solve(xr_ddot - Jdot @ self.qr_dot, self.qr_ddot)
        w, a, zero, rhs = self.qr_dot, self.qr_ddot, self._zero, self.rhs
        if self.payload:
            J_body = pin.getJointJacobian(model, data, self.joint, LOCAL)
        tau = pin.rnea(model, data, q, zero, a).copy()
        if self.payload:
            Y_body = pin.jointBodyRegressor(model, data, self.joint).copy()
        tau += 0.25 * pin.rnea(model, data, q, v + w, zero)
        if self.payload:
            Y_body += 0.25 * pin.jointBodyRegressor(model, data, self.joint)
        tau -= 0.25 * pin.rnea(model, data, q, v - w, zero)
        rhs[:, 0] = tau
        if self.payload:
            Y_body -= 0.25 * pin.jointBodyRegressor(model, data, self.joint)
            rhs[:, 1:11] = J_body.T @ Y_body
        if self.friction:  # [diag(q̇), diag(tanh(q̇/v_s))] at the measured rates
            off = 11 if self.payload else 1
            rows = self._rows
            rhs[rows, off + rows] = v
            rhs[rows, off + 6 + rows] = np.tanh(v / self.v_s)
        out = np.linalg.solve(step.J.T, rhs)
        return out[:, 0], out[:, 1:]
