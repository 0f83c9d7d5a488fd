"""SO(3) and plane geometry, vectorized over samples (docs/design.md §2: orientation on SO(3), world-frame ω).

Orientations are ``R = exp([φ]×) R_ref`` with ``φ`` in world axes; :func:`so3_jet` turns a jet
of ``φ`` into ``R, ω, ω̇`` analytically. The rest are the rotation and plane helpers the specs
and generators share.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli.trajectories.jets import Jet

__all__ = [
    "direction",
    "hat",
    "plane_basis",
    "quat_to_rotvec",
    "rotation_offset",
    "so3_coefficients",
    "so3_jet",
    "turn_angle",
    "turn_angles",
    "unwrap_rotvecs",
]


def hat(v: np.ndarray) -> np.ndarray:
    """Skew matrices [v]× of a stack of 3-vectors, shape (..., 3, 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)],
        -2,
    )


def so3_coefficients(theta: np.ndarray) -> tuple[np.ndarray, ...]:
    """Coefficients of exp, J_l and dJ_l as functions of the angle θ = ‖φ‖.

    Returns ``a = sinθ/θ``, ``b = (1−cosθ)/θ²``, ``c = (θ−sinθ)/θ³`` and
    ``db = b'(θ)/θ``, ``dc = c'(θ)/θ`` (so that ``ḃ = db·(φ·φ̇)``). Below
    θ = 0.1 the closed forms lose digits to cancellation, so Taylor series are
    used there (truncation error < 1e-15).
    """
    small = theta < 0.1
    th = np.where(small, 1.0, theta)  # keeps the unused closed-form branch finite
    t2 = theta * theta
    sin, one_minus_cos = np.sin(th), 2.0 * np.sin(th / 2.0) ** 2
    a = np.where(small, 1 + t2 * (-1 / 6 + t2 * (1 / 120 - t2 / 5040)), sin / th)
    b = np.where(small, 1 / 2 + t2 * (-1 / 24 + t2 * (1 / 720 - t2 / 40320)), one_minus_cos / th**2)
    c = np.where(small, 1 / 6 + t2 * (-1 / 120 + t2 * (1 / 5040 - t2 / 362880)), (th - sin) / th**3)
    db = np.where(
        small,
        -1 / 12 + t2 * (1 / 180 + t2 * (-1 / 6720 + t2 / 453600)),
        (th * sin - 2.0 * one_minus_cos) / th**4,
    )
    dc = np.where(
        small,
        -1 / 60 + t2 * (1 / 1260 + t2 * (-1 / 60480 + t2 / 4989600)),
        (th * one_minus_cos - 3.0 * (th - sin)) / th**5,
    )
    return a, b, c, db, dc


def so3_jet(phi: Jet, r_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R = exp(φ) R_ref, ω = J_l(φ) φ̇ and ω̇ = J_l φ̈ + J̇_l φ̇, all world frame.

    With ``J_l = I + b[φ]× + c[φ]×²`` (left Jacobian, ``exp(φ+δ) ≈ exp(J_l δ) exp(φ)``)
    and ``R_ref`` constant (or piecewise constant where ``φ``, ``φ̇``, ``φ̈`` vanish)
    ``Ṙ Rᵀ = [J_l φ̇]×``. Differentiating ``J_l φ̇`` term by term gives
    ``J̇_l φ̇ = ḃ φ×φ̇ + ċ φ×(φ×φ̇) + c φ̇×(φ×φ̇)`` with ``ḃ = b'(θ) θ̇`` and
    ``θ̇ = φ·φ̇/θ``: analytic, no finite differences, C² if ``φ`` is.
    """
    x, d1, d2 = phi
    a, b, c, db, dc = (k[:, None] for k in so3_coefficients(np.linalg.norm(x, axis=1)))
    k = hat(x)
    exp = np.eye(3) + a[..., None] * k + b[..., None] * (k @ k)
    x_d1 = np.cross(x, d1)
    x_x_d1 = np.cross(x, x_d1)
    w = d1 + b * x_d1 + c * x_x_d1
    x_d2 = np.cross(x, d2)
    rate = np.sum(x * d1, axis=1, keepdims=True)  # θ θ̇
    dw = d2 + b * x_d2 + c * np.cross(x, x_d2) + db * rate * x_d1 + dc * rate * x_x_d1 + c * np.cross(d1, x_d1)
    return exp @ r_ref, w, dw


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (|φ| ≤ π) of unit quaternions [qx, qy, qz, qw], shape (N, 3)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, 3:] < 0.0, -q, q)  # q and −q are one rotation: take qw ≥ 0
    s = np.linalg.norm(q[:, :3], axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 3])
    # angle/s → 2 as s → 0 (qw → 1): first-order limit avoids 0/0
    gain = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return gain[:, None] * q[:, :3]


def unwrap_rotvecs(phi: np.ndarray) -> np.ndarray:
    """Pick, for each rotation vector, the equivalent one nearest its predecessor.

    ``φ̂(θ + 2πk)`` all give the same rotation; choosing the nearest keeps the
    log coordinates continuous so that a spline through them does not spin a
    full extra turn between two waypoints.
    """
    out = phi.copy()
    for i in range(1, len(out)):  # a few waypoints: a loop is clearer than tricks
        prev, theta = out[i - 1], float(np.linalg.norm(phi[i]))
        if theta > 1e-12:
            axis = phi[i] / theta
        elif np.linalg.norm(prev) > 1e-12:
            axis = prev / np.linalg.norm(prev)
        else:
            continue
        turns = np.arange(-1, 2) + round(float(prev @ axis) / (2 * np.pi))
        candidates = (theta + 2 * np.pi * turns)[:, None] * axis
        out[i] = candidates[np.argmin(np.linalg.norm(candidates - prev, axis=1))]
    return out


def turn_angles(quat: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between each pair of consecutive unit quaternions, all at once
    (a waypoint table may have a million rows): 2 atan2(‖q_i × q_i+1‖, |q_i · q_i+1|)."""
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    dot = np.abs(np.einsum("ij,ij->i", q[:-1], q[1:]))
    return 2.0 * np.arctan2(np.sqrt(np.maximum(0.0, 1.0 - dot**2)), dot)


def direction(value: Any) -> np.ndarray | None:
    """A direction vector scaled to max |component| = 1 (None if zero or not three finite numbers).

    Scaling first keeps ``[1e-12, 0, 0]`` and ``[1e200, 0, 0]`` valid directions: their
    Euclidean norms would underflow or overflow.
    """
    if not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        return None
    d = np.asarray(value, dtype=float)
    big = float(np.max(np.abs(d)))
    if not math.isfinite(big) or big == 0.0:
        return None
    return d / big


def plane_basis(plane: str | tuple[float, float, float]) -> tuple[np.ndarray, ...]:
    """Orthonormal (u, v, n) with u × v = n for a named plane or a normal vector.

    ``"xy"`` → (x, y, z), ``"xz"`` → (x, z, −y), ``"yz"`` → (y, z, x); for a normal
    vector ``u`` is the world axis least aligned with it, projected on the plane,
    which reproduces the named cases for axis-aligned normals.
    """
    eye = np.eye(3)
    named = {"xy": (0, 1), "xz": (0, 2), "yz": (1, 2)}
    if isinstance(plane, str):
        u, v = eye[named[plane][0]], eye[named[plane][1]]
        return u, v, np.cross(u, v)
    n = direction(plane)
    assert n is not None, "validated by the Plane field type"
    n = n / np.linalg.norm(n)
    u = eye[int(np.argmin(np.abs(n)))]
    u = u - (u @ n) * n
    u = u / np.linalg.norm(u)
    return u, np.cross(n, u), n


def rotation_offset(rotvec: Any | None, rpy: Any | None) -> np.ndarray:
    """World-frame rotation offset from a rotation vector or roll-pitch-yaw (rad)."""
    if rpy is not None:
        return pin.rpy.rpyToMatrix(*map(float, rpy))  # Rz(yaw) Ry(pitch) Rx(roll)
    if rotvec is not None:
        return pin.exp3(np.asarray(rotvec, dtype=float))
    return np.eye(3)


def turn_angle(r_from: np.ndarray, r_to: np.ndarray) -> float:
    """Angle (rad) of the rotation taking r_from to r_to."""
    return float(np.linalg.norm(pin.log3(r_to @ r_from.T)))
