"""Task-space model of a 6-DOF arm on Pinocchio (docs/design.md §2, Eq. 1).

Pose ``x = (p, R)``, twist ``ẋ = (ṗ, ω) = J(q) q̇`` with the geometric Jacobian
in ``LOCAL_WORLD_ALIGNED`` (world axes, EE origin). Eq. 1::

    M_x ẍ + C_x ẋ + G_x + d = F,   M_x = J⁻ᵀ M J⁻¹,
    C_x = J⁻ᵀ C J⁻¹ − M_x J̇ J⁻¹,  G_x = J⁻ᵀ g,   τ = Jᵀ F.

Every dynamic quantity comes from Pinocchio (CRBA, Coriolis matrix, RNEA,
joint-torque regressor, frame Jacobians and their time variation); nothing is
hand-derived. Each :class:`TaskSpaceModel` keeps its own ``data`` workspace.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
import pinocchio as pin

from darc_cli.errors import DarcError

__all__ = [
    "PARAMETER_SETS",
    "IKResult",
    "Payload",
    "SingularityMeasures",
    "TaskSpaceModel",
    "attach_payload",
    "exp3_batch",
    "friction_regressor",
    "friction_torque",
    "parameter_names",
    "payload_parameters",
    "pose_error",
    "singularity_measures",
]

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED

ParameterSet = Literal["payload", "friction", "payload+friction"]
PARAMETER_SETS: tuple[str, ...] = ("payload", "friction", "payload+friction")
#: Pinocchio's ordering of a body's 10 inertial parameters (inertia about the body frame origin).
INERTIAL_NAMES = ("m", "mc_x", "mc_y", "mc_z", "I_xx", "I_xy", "I_yy", "I_xz", "I_yz", "I_zz")


def exp3_batch(w: np.ndarray) -> np.ndarray:
    """Rodrigues' formula for many rotation vectors at once: ``(n, 3) → (n, 3, 3)`` (``pin.exp3`` row by row)."""
    theta = np.linalg.norm(w, axis=1)
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    # sin θ/θ and (1 − cos θ)/θ², with their Taylor series where θ → 0
    a = np.where(small, 1.0 - theta**2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta**2 / 24.0, (1.0 - np.cos(safe)) / safe**2)
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * K + b[:, None, None] * (K @ K)


def pose_error(
    p_d: np.ndarray, R_d: np.ndarray, p: np.ndarray, R: np.ndarray, out: np.ndarray | None = None
) -> np.ndarray:
    """Eq. 2 on SE(3): ``e = (p_d − p, log₃(R_d Rᵀ))``, world frame, never Euler differences.

    Written into ``out`` (6,) when given: the controllers call this every step."""
    e = np.empty(6) if out is None else out
    np.subtract(p_d, p, out=e[:3])
    # np.dot, not @: on 3×3 operands the operator's dispatch costs more than the product
    e[3:] = pin.log3(np.dot(R_d, R.T))
    return e


@dataclass(frozen=True)
class SingularityMeasures:
    """Distance to singularity of a 6×6 Jacobian."""

    sigma_min: float
    condition: float
    manipulability: float  # Yoshikawa: sqrt(det(J Jᵀ)) = |det J| for square J


def singularity_measures(J: np.ndarray) -> SingularityMeasures:
    sv = np.linalg.svd(J, compute_uv=False)
    smin = float(sv[-1])
    return SingularityMeasures(
        sigma_min=smin,
        condition=float(sv[0] / smin) if smin > 0 else float("inf"),
        manipulability=float(np.prod(sv)),
    )


@dataclass(frozen=True)
class Payload:
    """A rigid load on the end effector: mass (kg), COM (m) and inertia about the COM (kg·m²), EE frame."""

    mass: float
    com: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inertia: tuple[float, float, float, float, float, float] = (0.0,) * 6  # Ixx Iyy Izz Ixy Ixz Iyz

    def spatial_inertia(self) -> pin.Inertia:
        ixx, iyy, izz, ixy, ixz, iyz = self.inertia
        I_c = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        return pin.Inertia(self.mass, np.asarray(self.com, dtype=float), I_c)


def payload_parameters(model: pin.Model, ee_frame_id: int, payload: Payload) -> np.ndarray:
    """The payload's 10 inertial parameters in the last joint's frame (the ``payload`` θ of §2)."""
    frame = model.frames[ee_frame_id]
    return (frame.placement * payload.spatial_inertia()).toDynamicParameters()


def attach_payload(model: pin.Model, ee_frame_id: int, payload: Payload) -> pin.Model:
    """A copy of ``model`` with ``payload`` rigidly added to the body carrying the EE frame."""
    frame = model.frames[ee_frame_id]
    out = pin.Model(model)
    joint = frame.parentJoint
    out.inertias[joint] = out.inertias[joint] + frame.placement * payload.spatial_inertia()
    return out


def friction_regressor(v: np.ndarray, v_s: float) -> np.ndarray:
    """Columns of the ``friction`` set: ``[diag(q̇), diag(tanh(q̇/v_s))]`` (n × 2n)."""
    return np.hstack((np.diag(v), np.diag(np.tanh(v / v_s))))


def friction_torque(v: np.ndarray, viscous: np.ndarray, coulomb: np.ndarray, v_s: float) -> np.ndarray:
    """Viscous + smoothed Coulomb joint friction ``f_v q̇ + f_c tanh(q̇/v_s)``."""
    return viscous * v + coulomb * np.tanh(v / v_s)


def parameter_names(parameter_set: str, joint_names: list[str]) -> list[str]:
    """Human-readable names of θ for a parameter set (payload ones are in the last joint's frame)."""
    names: list[str] = []
    if "payload" in parameter_set:
        names += [f"payload.{n}" for n in INERTIAL_NAMES]
    if "friction" in parameter_set:
        names += [f"fv.{j}" for j in joint_names] + [f"fc.{j}" for j in joint_names]
    return names


@dataclass(frozen=True)
class IKResult:
    q: np.ndarray
    success: bool
    iterations: int
    position_error: float  # m
    rotation_error: float  # rad


class TaskSpaceModel:
    """Eq. 1 quantities for one model and EE frame, with a private Pinocchio ``data``."""

    def __init__(self, robot_or_model, ee_frame_id: int | None = None) -> None:  # type: ignore[no-untyped-def]
        if isinstance(robot_or_model, pin.Model):
            if ee_frame_id is None:
                raise ValueError("ee_frame_id is required with a bare pin.Model")
            self.model = robot_or_model
            self.fid = ee_frame_id
        else:
            self.model = robot_or_model.model
            self.fid = robot_or_model.ee_frame_id if ee_frame_id is None else ee_frame_id
        self.data = self.model.createData()
        self.n = self.model.nv
        self.last_joint = self.model.frames[self.fid].parentJoint

    # -- kinematics -------------------------------------------------------------------------
    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """EE position and rotation (world frame)."""
        pin.framesForwardKinematics(self.model, self.data, q)
        oMee = self.data.oMf[self.fid]
        return oMee.translation.copy(), oMee.rotation.copy()

    def jacobian(self, q: np.ndarray) -> np.ndarray:
        """Geometric Jacobian ``J(q)`` in LOCAL_WORLD_ALIGNED: ``(ṗ, ω) = J q̇``."""
        return pin.computeFrameJacobian(self.model, self.data, q, self.fid, LWA)

    def twist(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        return self.jacobian(q) @ v

    def jdot_qdot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``J̇ q̇``: the EE classical acceleration ``(p̈, ω̇)`` at zero joint acceleration."""
        pin.forwardKinematics(self.model, self.data, q, v, np.zeros(self.n))
        acc = pin.getFrameClassicalAcceleration(self.model, self.data, self.fid, LWA)
        return acc.vector.copy()

    def jacobian_dot(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``J̇(q, q̇)`` of the LOCAL_WORLD_ALIGNED Jacobian."""
        pin.computeJointJacobiansTimeVariation(self.model, self.data, q, v)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobianTimeVariation(self.model, self.data, self.fid, LWA)

    def singularity(self, q: np.ndarray) -> SingularityMeasures:
        return singularity_measures(self.jacobian(q))

    # -- joint-space dynamics -------------------------------------------------------------
    def mass_matrix(self, q: np.ndarray) -> np.ndarray:
        M = pin.crba(self.model, self.data, q)
        return np.triu(M) + np.triu(M, 1).T

    def coriolis_matrix(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """Pinocchio's ``C(q, q̇)``, the factorization with ``Ṁ − 2C`` skew-symmetric."""
        return pin.computeCoriolisMatrix(self.model, self.data, q, v).copy()

    def gravity(self, q: np.ndarray) -> np.ndarray:
        return pin.computeGeneralizedGravity(self.model, self.data, q).copy()

    def rnea(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        return pin.rnea(self.model, self.data, q, v, a).copy()

    # -- task-space dynamics (Eq. 1) ------------------------------------------------------
    def M_x(self, q: np.ndarray) -> np.ndarray:
        """``J⁻ᵀ M J⁻¹`` (Property 1: symmetric positive definite away from singularities).

        ``q`` of shape (6,) gives (6, 6); (n, 6) gives (n, 6, 6), inverted and multiplied as one stack."""
        qs = np.atleast_2d(q)
        J = np.array([self.jacobian(qk) for qk in qs])
        M = np.array([pin.crba(self.model, self.data, qk) for qk in qs])  # upper triangles (np.array copies)
        M = np.triu(M) + np.swapaxes(np.triu(M, 1), -1, -2)  # mass_matrix's symmetrization, for the stack at once
        Jinv = np.linalg.inv(J)
        M_x = np.swapaxes(Jinv, -1, -2) @ M @ Jinv
        M_x = 0.5 * (M_x + np.swapaxes(M_x, -1, -2))
        return M_x if np.ndim(q) == 2 else M_x[0]

    def V_s(self, q: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """§3-A's ``V_s = ½ sᵀ M_x(q) s`` and ``σ_max(M_x(q))`` for rows ``q, s`` of shape (n, 6)."""
        M_x = self.M_x(np.reshape(q, (-1, self.n)))
        V = 0.5 * np.einsum("ki,kij,kj->k", s, M_x, s)
        return V, np.linalg.eigvalsh(M_x)[:, -1]

    def C_x(self, q: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``J⁻ᵀ C J⁻¹ − M_x J̇ J⁻¹`` (Property 2: ``Ṁ_x − 2C_x`` skew-symmetric)."""
        Jinv = np.linalg.inv(self.jacobian(q))
        Jdot = self.jacobian_dot(q, v)
        return Jinv.T @ self.coriolis_matrix(q, v) @ Jinv - self.M_x(q) @ Jdot @ Jinv

    def G_x(self, q: np.ndarray) -> np.ndarray:
        """``J⁻ᵀ g``."""
        return np.linalg.solve(self.jacobian(q).T, self.gravity(q))

    # -- linear parametrization (§2) ------------------------------------------------------
    def joint_torque_regressor(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> np.ndarray:
        """``Y_q`` with ``rnea(q, q̇, q̈) = Y_q π + armature ∘ q̈`` over all bodies' 10 inertial parameters."""
        return pin.computeJointTorqueRegressor(self.model, self.data, q, v, a).copy()

    def nominal_parameters(self) -> np.ndarray:
        """``π``: the stacked inertial parameters of every body, Pinocchio's ordering."""
        return np.concatenate(
            [self.model.inertias[j].toDynamicParameters() for j in range(1, self.model.njoints)]
        )

    def Y_theta(
        self, q: np.ndarray, v: np.ndarray, a: np.ndarray, parameter_set: str, v_s: float
    ) -> np.ndarray:
        """Joint-space regressor of the adapted set θ: ``τ_θ = Y_θ θ`` (n × p)."""
        blocks = []
        if "payload" in parameter_set:
            Y_q = pin.computeJointTorqueRegressor(self.model, self.data, q, v, a)
            j = self.last_joint
            blocks.append(Y_q[:, 10 * (j - 1) : 10 * j].copy())
        if "friction" in parameter_set:
            blocks.append(friction_regressor(v, v_s))
        if not blocks:
            raise DarcError(
                f"unknown parameter set '{parameter_set}'", f"choose one of: {', '.join(PARAMETER_SETS)}"
            )
        return np.hstack(blocks)

    def Y_x(
        self, q: np.ndarray, v: np.ndarray, a: np.ndarray, parameter_set: str, v_s: float
    ) -> np.ndarray:
        """Task-space regressor ``Y_x = J⁻ᵀ Y_θ`` (6 × p)."""
        return np.linalg.solve(self.jacobian(q).T, self.Y_theta(q, v, a, parameter_set, v_s))

    # -- inverse kinematics ---------------------------------------------------------------
    def ik(
        self,
        p_d: np.ndarray,
        R_d: np.ndarray,
        q_seed: np.ndarray,
        tol: float = 1e-10,
        max_iter: int = 200,
        damping: float = 1e-6,
    ) -> IKResult:
        """Damped-least-squares IK from ``q_seed``; ``success`` is False rather than a wrong pose.

        Newton steps on the Eq. 2 error ``J Δq = e`` with Levenberg–Marquardt
        damping (raised when a step does not reduce the error), limited to 0.5 rad
        per step so the solution stays on the seed's branch.
        """
        q = np.array(q_seed, dtype=float)
        lam = damping
        err = self._pose_residual(q, p_d, R_d)
        norm = float(np.linalg.norm(err))
        it = 0
        for it in range(1, max_iter + 1):
            if np.linalg.norm(err[:3]) < tol and np.linalg.norm(err[3:]) < tol:
                it -= 1
                break
            J = pin.getFrameJacobian(self.model, self.data, self.fid, LWA)
            dq = J.T @ np.linalg.solve(J @ J.T + lam * np.eye(6), err)
            step = float(np.max(np.abs(dq)))
            if step > 0.5:
                dq *= 0.5 / step
            q_try = q + dq
            err_try = self._pose_residual(q_try, p_d, R_d)
            norm_try = float(np.linalg.norm(err_try))
            if norm_try < norm:
                q, err, norm = q_try, err_try, norm_try
                lam = max(lam * 0.1, 1e-12)
            else:
                lam *= 10.0
                self._pose_residual(q, p_d, R_d)  # restore data for the Jacobian at q
                if lam > 1e6:
                    break
        pos, rot = float(np.linalg.norm(err[:3])), float(np.linalg.norm(err[3:]))
        ok = pos < max(tol, 1e-9) and rot < max(tol, 1e-9) and bool(np.all(np.isfinite(q)))
        return IKResult(q=q, success=ok, iterations=it, position_error=pos, rotation_error=rot)

    def _pose_residual(self, q: np.ndarray, p_d: np.ndarray, R_d: np.ndarray) -> np.ndarray:
        pin.computeJointJacobians(self.model, self.data, q)
        pin.updateFramePlacements(self.model, self.data)
        oMee = self.data.oMf[self.fid]
        return pose_error(p_d, R_d, oMee.translation, oMee.rotation)
