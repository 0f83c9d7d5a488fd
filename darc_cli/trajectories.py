"""Reference trajectories: timed end-effector poses with analytic twists.

This is the first half of the *Reference* stage of docs/design.md §5: pure maths,
independent of any robot. A generator turns a validated spec (a TOML file in
``trajectories/``) and the robot's home EE pose ``(p0, R0)`` into a
:class:`Trajectory`, whose :meth:`Trajectory.sample` returns the desired pose
``x_d`` and its first and second time derivatives ``ẋ_d, ẍ_d`` that docs/design.md §3
precomputes ``q_d, Y_d, F_nom,d`` from.

Conventions (docs/design.md §2):

- World frame, SI units. The twist is ``(ṗ, ω)`` with ``ω`` in world axes, i.e.
  ``Ṙ = [ω]× R`` (Pinocchio's ``LOCAL_WORLD_ALIGNED``), and ``ω̇`` is its plain
  time derivative. Orientation is never interpolated per Euler angle.
- Every orientation is written ``R(t) = exp([φ(t)]×) R_ref`` with ``φ`` a
  rotation vector in *world* axes, so that ``ω = J_l(φ) φ̇`` and
  ``ω̇ = J_l(φ) φ̈ + J̇_l(φ) φ̇`` (``J_l`` the left Jacobian of SO(3)).
- Offsets in specs are relative to home, in world axes: a position offset ``d``
  means ``p = p0 + scale·d``; a rotation offset ``Q`` means ``R = Q R0``.
- Every path starts at home at rest (``ṗ = p̈ = ω = ω̇ = 0``), ends at rest, and
  is C² (at least) everywhere, including segment and blend boundaries. Outside
  ``[0, duration]`` the pose is held at rest.
- ``scale`` (a robot's ``robots.<name>.scale``) shrinks every position offset;
  times are kept, so speeds and accelerations scale by the same factor;
  rotations are not scaled.

How each generator is C² is stated in its builder's docstring.

Numbers in a spec are finite and bounded (lengths ≤ MAX_LENGTH, times in
[MIN_TIME, MAX_TIME], ...), so no generator can overflow. A control rate samples
a path only if every timed feature spans :data:`MIN_SAMPLES` periods
(:func:`check_resolution`); :func:`unresolved_motion` checks the samples
themselves against their derivatives (trapezoid rule) as a backstop.
"""

from __future__ import annotations

import csv
import itertools
import math
import os
import re
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from functools import lru_cache, partial
from pathlib import Path
from typing import Annotated, Any, Literal, NamedTuple

import numpy as np
import pinocchio as pin
from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    TypeAdapter,
    ValidationError,
    model_validator,
)

from darc_cli.errors import DarcError
from darc_cli.textfiles import check_depth, parse_toml
from darc_cli.trajectories_fourier import FourierSpec, FourierTrajectory, build_fourier

__all__ = [
    "CSV_COLUMNS",
    "MAX_LENGTH",
    "MAX_TIME",
    "MIN_SAMPLES",
    "MIN_TIME",
    "MIN_WAYPOINT_SPACING",
    "QUATERNION_TOLERANCE",
    "CircleSpec",
    "HelixSpec",
    "LissajousSpec",
    "Move",
    "PointToPointSpec",
    "RobotOverride",
    "Samples",
    "SquareSpec",
    "Trajectory",
    "TrajectorySpec",
    "Waypoint",
    "WaypointsSpec",
    "build_trajectory",
    "check_resolution",
    "designed_for",
    "load_trajectory_spec",
    "meant_for",
    "robot_override",
    "robot_variant",
    "shipped_trajectories",
    "trajectories_dir",
    "unresolved_motion",
    "validate_trajectory_spec",
    "variant_name",
]

MIN_WAYPOINT_SPACING = 1e-3
"""Smallest time step between two waypoints (s); closer ones make huge speeds."""

QUATERNION_TOLERANCE = 1e-6
"""A waypoint quaternion must satisfy | ‖q‖ − 1 | ≤ this."""

CSV_COLUMNS = ("t", "x", "y", "z", "qx", "qy", "qz", "qw")
"""Columns of a waypoint CSV: time (s), position offset from home (m), and the
rotation offset from home as a unit quaternion, scalar last."""

MAX_LENGTH = 1e3
"""Largest length a spec may give (m): no robot reaches further; bigger is a typo."""

MAX_ANGLE = 1e3
"""Largest angle a spec may give (rad, ≈ 160 turns)."""

MIN_TIME = 1e-9
"""Shortest positive time a spec may give (s): the simulation clock ticks in whole nanoseconds."""

MAX_TIME = 1e6
"""Longest time a spec may give (s, ≈ 11.6 days), durations summed over the whole path included."""

MAX_COUNT = 1e6
"""Most turns or laps a spec may ask for."""

MAX_WAYPOINTS = 1_000_000
"""Most waypoints a spec or CSV may give (a CSV of that many rows reads in a few seconds)."""

MAX_CSV_BYTES = 128 * 2**20
"""Largest waypoints CSV read (≈ 128 bytes per waypoint at MAX_WAYPOINTS; refused before reading)."""

MAX_SCALE = 1e3
"""Largest per-robot scale."""

MIN_SAMPLES = 8
"""Control periods every timed feature of a path (a move, a blend, a ramp, a waypoint
interval, a period of a circle or sine) must span for the sampled reference to resolve it."""

RESOLUTION_TOLERANCE = 0.25
"""How far (as a fraction of the path's largest per-sample change) the change between two
samples may differ from the trapezoid integral of the sampled derivatives. Measured on every
generator with its shortest feature at MIN_SAMPLES periods: ≤ 0.08 (0.09 at 7 periods, 0.2–0.33
at 4, up to 1 at 2), so the span rule decides and this one catches what it was not told about."""

_HOME_TOLERANCE = 1e-9  # m and rad: "is exactly home" for a waypoint at t = 0
_MAX_TURN = math.radians(179.0)  # log3 is ambiguous at π: refuse turns near it
_CLOSED_TOLERANCE = 1e-9  # m and rad: "ends where it starts"


# --------------------------------------------------------------------------
# Sampled reference
# --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Samples:
    """Desired pose and its derivatives at N times; world frame, SI (docs/design.md §2).

    ``t`` holds the query times as given; values at times outside
    ``[0, duration]`` are those of the nearest end, at rest.
    """

    t: np.ndarray  # (N,) s
    p: np.ndarray  # (N, 3) position, m
    R: np.ndarray  # (N, 3, 3) rotation
    v: np.ndarray  # (N, 3) linear velocity ṗ, m/s
    w: np.ndarray  # (N, 3) angular velocity ω, world axes (Ṙ = [ω]× R), rad/s
    a: np.ndarray  # (N, 3) p̈, m/s²
    dw: np.ndarray  # (N, 3) ω̇, rad/s²


class _Jet(NamedTuple):
    """A vector signal and its first two derivatives, stacked over samples."""

    x: np.ndarray
    d1: np.ndarray
    d2: np.ndarray


PositionFn = Callable[[np.ndarray], _Jet]
OrientationFn = Callable[[np.ndarray], tuple[_Jet, np.ndarray]]


class Trajectory(ABC):
    """A reference EE trajectory (docs/design.md §3 "desired trajectory").

    ``duration`` (s) is when it reaches its final pose, at rest; ``closed`` says
    the final pose equals the start pose (periodic paths with whole turns);
    ``breakpoints`` lists the times where its piecewise definition changes
    (ramp ends, corner blends, segment ends, spline knots), for tests and plots.
    """

    name: str
    duration: float
    closed: bool
    breakpoints: tuple[float, ...]

    @abstractmethod
    def sample(self, t: np.ndarray) -> Samples:
        """Pose, twist and twist derivative at times ``t`` (clipped to [0, duration])."""


@dataclass(frozen=True, eq=False)
class _ComposedTrajectory(Trajectory):
    """A trajectory given by a position jet and an orientation jet in log coordinates."""

    name: str
    duration: float
    closed: bool
    breakpoints: tuple[float, ...]
    position: PositionFn
    orientation: OrientationFn

    def sample(self, t: np.ndarray) -> Samples:
        """Pose, twist and twist derivative at times ``t`` (clipped to [0, duration])."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"sample() takes a 1-D array of times, got shape {t.shape}")
        tc = np.clip(t, 0.0, self.duration)
        pos = self.position(tc)
        phi, r_ref = self.orientation(tc)
        rot, w, dw = _so3_jet(phi, r_ref)
        # Outside [0, duration] the pose is held: derivatives are exactly zero
        # there (they are zero to round-off at the ends anyway).
        hold = ((t < 0.0) | (t > self.duration))[:, None]
        return Samples(
            t=t,
            p=pos.x,
            R=rot,
            v=np.where(hold, 0.0, pos.d1),
            w=np.where(hold, 0.0, w),
            a=np.where(hold, 0.0, pos.d2),
            dw=np.where(hold, 0.0, dw),
        )


# --------------------------------------------------------------------------
# SO(3), vectorized (docs/design.md §2: orientation on SO(3), world-frame ω)
# --------------------------------------------------------------------------


def _hat(v: np.ndarray) -> np.ndarray:
    """Skew matrices [v]× of a stack of 3-vectors, shape (..., 3, 3)."""
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    o = np.zeros_like(x)
    return np.stack(
        [np.stack([o, -z, y], -1), np.stack([z, o, -x], -1), np.stack([-y, x, o], -1)],
        -2,
    )


def _so3_coefficients(theta: np.ndarray) -> tuple[np.ndarray, ...]:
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


def _so3_jet(phi: _Jet, r_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """R = exp(φ) R_ref, ω = J_l(φ) φ̇ and ω̇ = J_l φ̈ + J̇_l φ̇, all world frame.

    With ``J_l = I + b[φ]× + c[φ]×²`` (left Jacobian, ``exp(φ+δ) ≈ exp(J_l δ) exp(φ)``)
    and ``R_ref`` constant (or piecewise constant where ``φ``, ``φ̇``, ``φ̈`` vanish)
    ``Ṙ Rᵀ = [J_l φ̇]×``. Differentiating ``J_l φ̇`` term by term gives
    ``J̇_l φ̇ = ḃ φ×φ̇ + ċ φ×(φ×φ̇) + c φ̇×(φ×φ̇)`` with ``ḃ = b'(θ) θ̇`` and
    ``θ̇ = φ·φ̇/θ``: analytic, no finite differences, C² if ``φ`` is.
    """
    x, d1, d2 = phi
    a, b, c, db, dc = (k[:, None] for k in _so3_coefficients(np.linalg.norm(x, axis=1)))
    k = _hat(x)
    exp = np.eye(3) + a[..., None] * k + b[..., None] * (k @ k)
    x_d1 = np.cross(x, d1)
    x_x_d1 = np.cross(x, x_d1)
    w = d1 + b * x_d1 + c * x_x_d1
    x_d2 = np.cross(x, d2)
    rate = np.sum(x * d1, axis=1, keepdims=True)  # θ θ̇
    dw = d2 + b * x_d2 + c * np.cross(x, x_d2) + db * rate * x_d1 + dc * rate * x_x_d1 + c * np.cross(d1, x_d1)
    return exp @ r_ref, w, dw


def _quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """Rotation vectors (|φ| ≤ π) of unit quaternions [qx, qy, qz, qw], shape (N, 3)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, 3:] < 0.0, -q, q)  # q and −q are one rotation: take qw ≥ 0
    s = np.linalg.norm(q[:, :3], axis=1)
    angle = 2.0 * np.arctan2(s, q[:, 3])
    # angle/s → 2 as s → 0 (qw → 1): first-order limit avoids 0/0
    gain = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return gain[:, None] * q[:, :3]


def _unwrap_rotvecs(phi: np.ndarray) -> np.ndarray:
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


# --------------------------------------------------------------------------
# Scalar time-laws
# --------------------------------------------------------------------------


def _smoothstep(u: np.ndarray) -> _Jet:
    """Quintic 10u³ − 15u⁴ + 6u⁵ on [0, 1] (held outside) and its u-derivatives.

    Zero first and second derivatives at both ends: the minimum-jerk profile.
    """
    u = np.clip(u, 0.0, 1.0)
    return _Jet(
        u**3 * (10.0 + u * (-15.0 + 6.0 * u)),
        30.0 * u**2 * (1.0 - u) ** 2,
        60.0 * u * (1.0 - u) * (1.0 - 2.0 * u),
    )


def _ramp_integral(tau: np.ndarray, half: float) -> _Jet:
    """``I(τ) = ∫ H``, H the quintic smoothstep from 0 at τ = −half to 1 at +half.

    ``I = 0`` before the blend and ``I = τ`` after it (by symmetry of H the
    blend loses exactly half a blend-width). ``İ = H ∈ C²`` so ``I ∈ C³``:
    differences of such ramps are the building block of the C² time-laws below.
    """
    u = np.clip((tau + half) / (2.0 * half), 0.0, 1.0)
    inside = 2.0 * half * u**4 * (2.5 + u * (-3.0 + u))  # 2h ∫₀ᵘ smoothstep
    step = _smoothstep(u)
    return _Jet(np.where(tau >= half, tau, inside), step.x, step.d1 / (2.0 * half))


def _ramped_phase(t: np.ndarray, ramp: float, duration: float) -> _Jet:
    """Warped time s(t): ṡ rises 0 → 1 over [0, ramp], falls 1 → 0 over the last ramp.

    ``s = I(t − ramp/2) − I(t − duration + ramp/2)`` goes from 0 to
    ``duration − ramp`` with ``ṡ = s̈ = 0`` at both ends: C³, so any smooth
    curve ``f(s(t))`` starts and ends at rest with no step in acceleration.
    """
    half = ramp / 2.0
    rise, fall = _ramp_integral(t - half, half), _ramp_integral(t - duration + half, half)
    return _Jet(*(r - f for r, f in zip(rise, fall, strict=True)))


def _compose(f: _Jet, s: _Jet) -> _Jet:
    """Chain rule: a curve f(s) with s-derivatives, evaluated along s(t)."""
    ds, dds = s.d1[:, None], s.d2[:, None]
    return _Jet(f.x, f.d1 * ds, f.d2 * ds**2 + f.d1 * dds)


def _zero_jet(n: int) -> _Jet:
    """Zero vector signal of n samples."""
    z = np.zeros((n, 3))
    return _Jet(z, z, z)


# --------------------------------------------------------------------------
# Geometry helpers
# --------------------------------------------------------------------------


def _plane_basis(plane: str | tuple[float, float, float]) -> tuple[np.ndarray, ...]:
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
    n = _direction(plane)
    assert n is not None, "validated by _check_plane"
    n = n / np.linalg.norm(n)
    u = eye[int(np.argmin(np.abs(n)))]
    u = u - (u @ n) * n
    u = u / np.linalg.norm(u)
    return u, np.cross(n, u), n


def _rotation_offset(rotvec: Any | None, rpy: Any | None) -> np.ndarray:
    """World-frame rotation offset from a rotation vector or roll-pitch-yaw (rad)."""
    if rpy is not None:
        return pin.rpy.rpyToMatrix(*map(float, rpy))  # Rz(yaw) Ry(pitch) Rx(roll)
    if rotvec is not None:
        return pin.exp3(np.asarray(rotvec, dtype=float))
    return np.eye(3)


def _turn_angle(r_from: np.ndarray, r_to: np.ndarray) -> float:
    """Angle (rad) of the rotation taking r_from to r_to."""
    return float(np.linalg.norm(pin.log3(r_to @ r_from.T)))


# --------------------------------------------------------------------------
# Specs (TOML), validated with pydantic
# --------------------------------------------------------------------------


class _SpecValueError(ValueError):
    """A spec value that is wrong in a way a type cannot say; names its field."""

    def __init__(self, field: str, text: str) -> None:
        super().__init__(text)
        self.field = field


def _vector_of(n: int) -> Callable[[Any], Any]:
    """Before-validator: a list of exactly n entries (element types checked after)."""

    def check(value: Any) -> Any:
        if not isinstance(value, list | tuple) or len(value) != n:
            raise _SpecValueError("", f"must be a list of {n} numbers (got {value!r})")
        return value

    return check


def _direction(value: Any) -> np.ndarray | None:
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


def _check_plane(value: Any) -> Any:
    """Before-validator for a plane: a name or a non-zero normal vector."""
    if isinstance(value, str):
        if value not in ("xy", "xz", "yz"):
            raise _SpecValueError("", f"must be 'xy', 'xz', 'yz' or a normal vector [nx, ny, nz] (got {value!r})")
        return value
    _vector_of(3)(value)
    numbers = all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    if numbers and all(math.isfinite(x) for x in value) and _direction(value) is None:
        raise _SpecValueError("", f"normal vector must be non-zero (got {value!r})")
    return value


def _at_most(limit: float, unit: str, why: str) -> Callable[[float], float]:
    """After-validator: |value| ≤ limit (bigger values are typos that overflow the maths)."""

    u = f" {unit}" if unit else ""

    def check(value: float) -> float:
        if abs(value) > limit:
            size = " in magnitude" if value < 0 else ""
            raise _SpecValueError("", f"is {value:g}{u}; must be at most {limit:g}{u}{size} ({why})")
        return value

    return check


def _positive_time(value: float) -> float:
    """After-validator: a positive time on the nanosecond clock, no longer than MAX_TIME."""
    if value < MIN_TIME:
        raise _SpecValueError("", f"is {value:g} s; must be at least {MIN_TIME:g} s (the clock ticks in nanoseconds)")
    return _at_most(MAX_TIME, "s", "about 11.6 days")(value)


def _rest_time(value: float) -> float:
    """After-validator: 0, or a positive time (see _positive_time)."""
    return value if value == 0.0 else _positive_time(value)


_FAR = "no robot reaches that far"
Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]
PositiveNum = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]
NonNegativeNum = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]
Length = Annotated[Num, AfterValidator(_at_most(MAX_LENGTH, "m", _FAR))]
PositiveLength = Annotated[PositiveNum, AfterValidator(_at_most(MAX_LENGTH, "m", _FAR))]
NonNegativeLength = Annotated[NonNegativeNum, AfterValidator(_at_most(MAX_LENGTH, "m", _FAR))]
Angle = Annotated[Num, AfterValidator(_at_most(MAX_ANGLE, "rad", "about 160 turns"))]
NonNegativeAngle = Annotated[NonNegativeNum, AfterValidator(_at_most(MAX_ANGLE, "rad", "about 160 turns"))]
Time = Annotated[PositiveNum, AfterValidator(_positive_time)]
RestTime = Annotated[NonNegativeNum, AfterValidator(_rest_time)]
Frequency = Annotated[NonNegativeNum, AfterValidator(_at_most(1.0 / MIN_TIME, "Hz", "a period of 1 ns"))]
Count = Annotated[PositiveNum, AfterValidator(_at_most(MAX_COUNT, "", "a million"))]
Vec3 = Annotated[tuple[Num, Num, Num], BeforeValidator(_vector_of(3))]
LengthVec3 = Annotated[tuple[Length, Length, Length], BeforeValidator(_vector_of(3))]
NonNegativeLengthVec3 = Annotated[
    tuple[NonNegativeLength, NonNegativeLength, NonNegativeLength], BeforeValidator(_vector_of(3))
]
AngleVec3 = Annotated[tuple[Angle, Angle, Angle], BeforeValidator(_vector_of(3))]
NonNegativeAngleVec3 = Annotated[
    tuple[NonNegativeAngle, NonNegativeAngle, NonNegativeAngle], BeforeValidator(_vector_of(3))
]
FrequencyVec3 = Annotated[tuple[Frequency, Frequency, Frequency], BeforeValidator(_vector_of(3))]
Quaternion = Annotated[tuple[Num, Num, Num, Num], BeforeValidator(_vector_of(4))]
Plane = Annotated[Literal["xy", "xz", "yz"] | tuple[Num, Num, Num], BeforeValidator(_check_plane)]


def _total_time(value: float) -> None:
    """A derived total duration (turns × period, laps × period, the sum of moves) must fit MAX_TIME."""
    if value > MAX_TIME:
        raise _SpecValueError(
            "", f"the path lasts {value:g} s in total; must be at most {MAX_TIME:g} s (about 11.6 days)"
        )


class _Model(BaseModel):
    """Strict spec model: unknown fields are errors (typos must not pass silently)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class RobotOverride(_Model):
    """Per-robot tuning of a path: ``[robots.<robot name>]`` in the spec."""

    scale: Annotated[PositiveNum, AfterValidator(_at_most(MAX_SCALE, "", "a scale"))] = 1.0
    """Geometric scale of every position offset (times are kept)."""
    skip: str | None = None
    """If set, the reason this path is not meant for that robot."""


class _SpecBase(_Model):
    """Fields every trajectory spec has."""

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    robots: dict[str, RobotOverride] = Field(default_factory=dict)


class _ArcSpec(_SpecBase):
    """Circle-like paths: home lies on the circle, travel is counter-clockwise about n."""

    radius: PositiveLength
    """m."""
    plane: Plane = "xy"
    """"xy", "xz", "yz" (normals z, −y, x) or a normal vector; travel is
    counter-clockwise about the normal."""
    center_direction: Vec3 | None = None
    """Direction from home to the circle's center (projected on the plane);
    the center is at p0 + radius·direction. Default: minus the plane's first axis."""
    period: Time
    """s per turn at cruise speed."""
    turns: Count = 1.0
    ramp: Time = 1.0
    """s to speed up from rest to cruise speed, and to slow down at the end."""

    @model_validator(mode="after")
    def _check_arc(self) -> _ArcSpec:
        """The two ramps must fit in the motion; the center must leave the plane's normal."""
        if self.ramp > self.turns * self.period:
            raise _SpecValueError(
                "ramp",
                f"must be <= turns * period = {self.turns * self.period:g} s (got {self.ramp:g})",
            )
        _total_time(self.turns * self.period + self.ramp)
        if self.center_direction is not None:
            n = _plane_basis(self.plane)[2]
            d = _direction(self.center_direction)
            if d is None or np.linalg.norm(d - (d @ n) * n) < 1e-9:
                raise _SpecValueError(
                    "center_direction",
                    f"must have a component in the plane (got {list(self.center_direction)})",
                )
        return self


class CircleSpec(_ArcSpec):
    """``kind = "circle"``: whole or partial turns of a circle through home."""

    kind: Literal["circle"] = "circle"


class HelixSpec(_ArcSpec):
    """``kind = "helix"``: a circle that advances ``pitch`` along its normal per turn."""

    kind: Literal["helix"] = "helix"
    pitch: Length
    """m per turn along the plane normal (negative: against it)."""


class LissajousSpec(_SpecBase):
    """``kind = "lissajous"``: per-axis sines in position and orientation.

    ``p = p0 + A_i (sin(2π f_i s + φ_i) − sin φ_i)`` and
    ``R = exp(a_i (sin(2π g_i s + ψ_i) − sin ψ_i) e_i) R0`` (world axes e_i),
    with ``s`` the ramped time; the ``− sin`` terms make it start at home.
    """

    kind: Literal["lissajous"] = "lissajous"
    amplitudes: NonNegativeLengthVec3
    """m, along world x, y, z."""
    frequencies: FrequencyVec3
    """Hz."""
    phases: AngleVec3 = (0.0, 0.0, 0.0)
    """rad."""
    rot_amplitudes: NonNegativeAngleVec3 = (0.0, 0.0, 0.0)
    """rad, about world x, y, z."""
    rot_frequencies: FrequencyVec3 = (0.0, 0.0, 0.0)
    """Hz."""
    rot_phases: AngleVec3 = (0.0, 0.0, 0.0)
    """rad."""
    duration: Time
    """s, including both ramps."""
    ramp: Time = 1.0
    """s to blend in from rest, and out to rest at the end."""

    @model_validator(mode="after")
    def _check_ramp(self) -> LissajousSpec:
        """The ramp-in and ramp-out must fit in the duration."""
        if 2.0 * self.ramp > self.duration:
            raise _SpecValueError("ramp", f"must be <= duration / 2 = {self.duration / 2:g} s (got {self.ramp:g})")
        return self


class SquareSpec(_SpecBase):
    """``kind = "square"``: laps of a square with home at a corner, corners blended."""

    kind: Literal["square"] = "square"
    side: PositiveLength
    """m."""
    plane: Plane = "xy"
    """Sides go along the plane's first axis u, then v = n × u, then −u, −v."""
    period: Time
    """s per lap at cruise speed."""
    laps: Annotated[int, Field(strict=True, gt=0, le=int(MAX_COUNT))] = 1
    blend: Time | None = None
    """s spent turning each corner (and starting/stopping); default period / 16."""

    @model_validator(mode="after")
    def _check_blend(self) -> SquareSpec:
        """Two blends must not overlap on one side (they would cut the side short)."""
        if self.blend is not None and self.blend > self.period / 4.0:
            raise _SpecValueError(
                "blend",
                f"must be <= period / 4 = {self.period / 4:g} s (got {self.blend:g})",
            )
        _total_time(self.laps * self.period)
        return self


class Move(_Model):
    """One minimum-jerk move of a point-to-point path, to a pose given as an offset from home."""

    offset: LengthVec3 = (0.0, 0.0, 0.0)
    """Target position offset from home, m, world axes."""
    rotvec: AngleVec3 | None = None
    """Target rotation offset from home as a rotation vector (rad, world axes): R = exp(rotvec) R0."""
    rpy: AngleVec3 | None = None
    """Or as roll, pitch, yaw (rad): R = Rz(yaw) Ry(pitch) Rx(roll) R0."""
    duration: Time
    """s for the move."""
    dwell: RestTime = 0.0
    """s to rest at the target afterwards."""

    @model_validator(mode="after")
    def _one_rotation(self) -> Move:
        """A rotation is given at most one way."""
        if self.rotvec is not None and self.rpy is not None:
            raise _SpecValueError("rotvec", "and 'rpy' are exclusive: give one of them")
        return self

    def rotation(self) -> np.ndarray:
        """The target's rotation offset from home (world frame)."""
        return _rotation_offset(self.rotvec, self.rpy)


class PointToPointSpec(_SpecBase):
    """``kind = "point-to-point"``: rest-to-rest minimum-jerk moves from home through poses."""

    kind: Literal["point-to-point"] = "point-to-point"
    moves: Annotated[list[Move], Field(min_length=1)]

    @model_validator(mode="after")
    def _check_turns(self) -> PointToPointSpec:
        """Each move must turn < 179°, where the rotation's log is unambiguous; the path fits MAX_TIME."""
        _total_time(math.fsum(m.duration + m.dwell for m in self.moves))
        previous = np.eye(3)
        for i, move in enumerate(self.moves):
            angle = _turn_angle(previous, move.rotation())
            if angle > _MAX_TURN:
                raise _SpecValueError(
                    f"moves[{i}]",
                    f"turns {math.degrees(angle):.1f} deg from the previous pose; must be < 179 deg (split the move)",
                )
            previous = move.rotation()
        return self


class Waypoint(_Model):
    """A timed pose, offsets from home (world axes): ``[[points]]`` in a waypoints spec."""

    t: Annotated[NonNegativeNum, AfterValidator(_at_most(MAX_TIME, "s", "about 11.6 days"))]
    """s."""
    position: LengthVec3 = (0.0, 0.0, 0.0)
    """Position offset from home, m."""
    quat: Quaternion | None = None
    """Rotation offset from home, unit quaternion [qx, qy, qz, qw]: R = R(q) R0."""
    rotvec: AngleVec3 | None = None
    """Or as a rotation vector, rad."""

    @model_validator(mode="after")
    def _one_rotation(self) -> Waypoint:
        """A rotation is given at most one way."""
        if self.quat is not None and self.rotvec is not None:
            raise _SpecValueError("quat", "and 'rotvec' are exclusive: give one of them")
        return self


class WaypointsSpec(_SpecBase):
    """``kind = "waypoints"``: timed poses (inline ``points`` or a CSV ``file``).

    Positions are offsets from home and rotations are offsets from home in world
    axes (``R = R(q) R0``), so the same file fits any robot. The path starts at
    home at t = 0: a waypoint at t = 0 must be home; otherwise home is added.
    Between consecutive waypoints the rotation takes the short way (each step
    must turn < 179°); the total turn may exceed a full turn. A relative
    ``file`` is relative to the spec's own folder.
    """

    kind: Literal["waypoints"] = "waypoints"
    file: str | None = None
    """CSV with columns t,x,y,z,qx,qy,qz,qw (see CSV_COLUMNS)."""
    points: Annotated[list[Waypoint], Field(max_length=MAX_WAYPOINTS)] | None = None

    @model_validator(mode="after")
    def _check_table(self) -> WaypointsSpec:
        """Exactly one source; the table itself is checked (and a file read) here."""
        if self.file is None and self.points is None:
            raise _SpecValueError("points", "or 'file' is required: give one of them")
        if self.file is not None and self.points is not None:
            raise _SpecValueError("points", "and 'file' are exclusive: give one of them")
        if self.points is not None:
            _check_waypoints(*_points_table(self.points), label=lambda i: f"points[{i}]")
        else:
            _read_waypoint_csv(Path(self.file))  # type: ignore[arg-type]
        return self


TrajectorySpec = Annotated[
    CircleSpec | HelixSpec | LissajousSpec | SquareSpec | PointToPointSpec | WaypointsSpec | FourierSpec,
    Field(discriminator="kind"),
]
"""Any trajectory spec; the TOML field ``kind`` selects the model."""

_SPEC_ADAPTER: TypeAdapter[Any] = TypeAdapter(TrajectorySpec)
_MODELS: dict[str, type[_SpecBase]] = {
    "circle": CircleSpec,
    "helix": HelixSpec,
    "lissajous": LissajousSpec,
    "square": SquareSpec,
    "point-to-point": PointToPointSpec,
    "waypoints": WaypointsSpec,
    "fourier": FourierSpec,
}
_KINDS = tuple(_MODELS)


# --------------------------------------------------------------------------
# Waypoint tables
# --------------------------------------------------------------------------


def _points_table(points: list[Waypoint]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, position offsets, quaternions) of inline waypoints; rotvecs become quaternions."""
    t = np.array([pt.t for pt in points], dtype=float).reshape(-1)
    pos = np.array([pt.position for pt in points], dtype=float).reshape(-1, 3)
    quats = []
    for pt in points:
        if pt.quat is not None:
            quats.append(pt.quat)
        else:
            rotvec = np.zeros(3) if pt.rotvec is None else np.asarray(pt.rotvec, dtype=float)
            quats.append(pin.Quaternion(pin.exp3(rotvec)).coeffs())  # [x, y, z, w]
    return t, pos, np.array(quats, dtype=float).reshape(-1, 4)


def _check_waypoints(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, label: Callable[[int], str]) -> None:
    """Raise _SpecValueError (field = label(i)) for the first bad waypoint."""
    if len(t) == 0:
        raise _SpecValueError(label(0), "is missing: give at least one waypoint with t > 0")
    if t[0] < 0.0:
        raise _SpecValueError(label(0), f"time must be >= 0 s (got {t[0]:g})")
    far = np.flatnonzero(np.abs(pos).max(axis=1) > MAX_LENGTH)
    if far.size:
        i = int(far[0])
        raise _SpecValueError(
            label(i), f"position {np.abs(pos[i]).max():g} m must be at most {MAX_LENGTH:g} m from home ({_FAR})"
        )
    late = np.flatnonzero(t > MAX_TIME)
    if late.size:
        i = int(late[0])
        raise _SpecValueError(label(i), f"time {t[i]:g} s must be at most {MAX_TIME:g} s (about 11.6 days)")
    norms = np.linalg.norm(quat, axis=1)
    off_unit = np.flatnonzero(np.abs(norms - 1.0) > QUATERNION_TOLERANCE)
    if off_unit.size:
        i = int(off_unit[0])
        raise _SpecValueError(
            label(i),
            f"quaternion has norm {norms[i]:.9g}; must be unit within {QUATERNION_TOLERANCE:g} (normalize it)",
        )
    too_close = np.flatnonzero(np.diff(t) < MIN_WAYPOINT_SPACING)
    if too_close.size:
        i = int(too_close[0])
        raise _SpecValueError(
            label(i + 1),
            f"time {t[i + 1]:g} s must be at least {MIN_WAYPOINT_SPACING * 1e3:g} ms "
            f"after the previous waypoint's {t[i]:g} s (times must increase)",
        )
    if t[-1] < MIN_WAYPOINT_SPACING:
        raise _SpecValueError(label(0), "needs a waypoint after t = 0")
    if t[0] == 0.0 and (
        np.linalg.norm(pos[0]) > _HOME_TOLERANCE or np.linalg.norm(_quat_to_rotvec(quat[:1])) > _HOME_TOLERANCE
    ):
        raise _SpecValueError(
            label(0),
            "at t = 0 must be home (position [0, 0, 0], identity rotation) because "
            "waypoints are offsets from home; start later or remove it",
        )
    if not (t[0] == 0.0 or t[0] >= MIN_WAYPOINT_SPACING):
        raise _SpecValueError(
            label(0),
            f"time {t[0]:g} s must be 0 (home) or at least {MIN_WAYPOINT_SPACING * 1e3:g} ms after the start at home",
        )
    turns = _turn_angles(np.vstack([[0.0, 0.0, 0.0, 1.0], quat]))
    wide = np.flatnonzero(turns > _MAX_TURN)
    if wide.size:
        i = int(wide[0])
        raise _SpecValueError(
            label(i),
            f"turns {math.degrees(turns[i]):.1f} deg from the previous waypoint; "
            "must be < 179 deg (add a waypoint in between)",
        )


def _turn_angles(quat: np.ndarray) -> np.ndarray:
    """Angle (rad) of the rotation between each pair of consecutive unit quaternions, all at once
    (a waypoint table may have a million rows): 2 atan2(‖q_i × q_i+1‖, |q_i · q_i+1|)."""
    q = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    dot = np.abs(np.einsum("ij,ij->i", q[:-1], q[1:]))
    return 2.0 * np.arctan2(np.sqrt(np.maximum(0.0, 1.0 - dot**2)), dot)


def _read_text(path: Path, what: str, fix: str) -> str:
    """A spec or CSV file's text: UTF-8, a leading byte-order mark dropped; one DarcError line otherwise."""
    if path.is_dir():
        raise DarcError(f"{_display(path)}: is a directory, not a {what}", fix)
    if path.exists() and not path.is_file():  # a FIFO or a device would block or never end
        raise DarcError(f"{_display(path)}: is not a regular file (a {what} must be one)", fix)
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise DarcError(f"{_display(path)}: cannot read {what} ({err.strerror or err})", fix) from None
    try:
        return raw.decode("utf-8-sig")  # spreadsheet programs often write a BOM: accept it
    except UnicodeDecodeError as err:
        line = raw[: err.start].count(b"\n") + 1
        raise DarcError(
            f"{_display(path)}: is not UTF-8 text (byte 0x{raw[err.start]:02x} on line {line})",
            "save it as UTF-8",
        ) from None


def _read_waypoint_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[int]]:
    """(t, position offsets, quaternions, line numbers) from a CSV; DarcError naming file and line.

    A header row names the columns (any order, see CSV_COLUMNS); blank lines and
    lines starting with '#' are skipped; Windows line endings and a UTF-8
    byte-order mark are accepted. A file is read once per version (its size and
    modification time): a spec's checks and its path share the read.
    """
    try:
        stat = path.stat()
        version: tuple[int, int] | None = (stat.st_size, stat.st_mtime_ns)
    except OSError:
        version = None  # _read_text names the problem
    if version is not None and version[0] > MAX_CSV_BYTES:
        raise DarcError(f"{_display(path)}: the waypoints file is {version[0] / 2**20:,.0f} MB, more than "
                        f"{MAX_CSV_BYTES / 2**20:,.0f} MB ({MAX_WAYPOINTS:,} waypoints)",
                        "thin the waypoints (a spline between fewer of them is as smooth)")
    t, pos, quat, lines = _read_waypoint_csv_cached(path.resolve(), version)
    return t.copy(), pos.copy(), quat.copy(), list(lines)


@lru_cache(maxsize=4)
def _read_waypoint_csv_cached(path: Path, version: tuple[int, int] | None
                              ) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple[int, ...]]:
    fix = "fix the CSV"
    text = _read_text(path, "waypoints file", "fix 'file' (relative paths are relative to the spec's folder)")
    lines = [
        (n, line)
        for n, line in enumerate(text.splitlines(), start=1)
        if line.strip() and not line.lstrip().startswith("#")
    ]
    if not lines:
        raise DarcError(f"{_display(path)}: empty waypoints file", fix)
    header = [h.strip() for h in next(csv.reader([lines[0][1]]))]
    missing = [c for c in CSV_COLUMNS if c not in header]
    unknown = [c for c in header if c not in CSV_COLUMNS]
    if missing or unknown or len(set(header)) != len(header):
        raise DarcError(
            f"{_display(path)}: header must name the columns {','.join(CSV_COLUMNS)} once each "
            f"(missing: {missing or 'none'}, unknown: {unknown or 'none'})",
            fix,
        )
    if len(lines) == 1:
        raise DarcError(f"{_display(path)}: has a header but no waypoints", "add one row per waypoint")
    if len(lines) - 1 > MAX_WAYPOINTS:
        raise DarcError(f"{_display(path)}: has {len(lines) - 1:,} waypoints, more than {MAX_WAYPOINTS:,}",
                        "thin the waypoints (a spline between fewer of them is as smooth)")
    data = lines[1:]
    table = _parse_rows(path, header, data)
    table = table[:, [header.index(c) for c in CSV_COLUMNS]]
    t, pos, quat = table[:, 0], table[:, 1:4], table[:, 4:8]
    data_lines = tuple(n for n, _ in data)
    try:
        _check_waypoints(t, pos, quat, label=lambda i: f"line {data_lines[i]}")
    except _SpecValueError as err:
        raise DarcError(f"{_display(path)}: {err.field} {err}", fix) from None
    for array in (t, pos, quat):
        array.flags.writeable = False  # shared by the cache: callers get copies
    return t, pos, quat, data_lines


def _parse_rows(path: Path, header: list[str], data: list[tuple[int, str]]) -> np.ndarray:
    """The numbers of the data rows (in the header's column order), parsed by NumPy in one pass; a row
    NumPy refuses is parsed again on its own, by :func:`_parse_row`, to name its line and problem."""
    import io

    try:
        table = np.loadtxt(io.StringIO("\n".join(line for _, line in data)), delimiter=",", comments=None,
                           quotechar='"', dtype=float, ndmin=2)
    except ValueError as err:
        found = re.search(r"at row (\d+)", str(err))
        first = int(found.group(1)) if found and int(found.group(1)) < len(data) else 0
        for n, line in itertools.chain(data[first:first + 1], data):  # the row NumPy names, else every row
            _parse_row(path, header, n, line)
        raise DarcError(f"{_display(path)}: is not a table of numbers ({err})", "fix the CSV") from None
    if table.shape[1] != len(header):
        raise DarcError(f"{_display(path)}: line {data[0][0]} has {table.shape[1]} values, expected {len(header)}",
                        "fix the CSV")
    finite = np.isfinite(table)
    if not finite.all():
        i, j = (int(x) for x in np.argwhere(~finite)[0])
        raise DarcError(f"{_display(path)}: line {data[i][0]} column '{header[j]}' is not a finite number",
                        "fix the CSV")
    return table


def _parse_row(path: Path, header: list[str], n: int, line: str) -> list[float]:
    """One data row's numbers, or a DarcError naming its line and the cell that is wrong."""
    fix = "fix the CSV"
    cells = next(csv.reader([line]))
    if len(cells) != len(header):
        raise DarcError(f"{_display(path)}: line {n} has {len(cells)} values, expected {len(header)}", fix)
    values = []
    for column, cell in zip(header, cells, strict=True):
        try:
            values.append(float(cell))
        except ValueError:
            raise DarcError(
                f"{_display(path)}: line {n} has a non-numeric value {cell.strip()!r} in column '{column}'", fix
            ) from None
    bad = [h for h, v in zip(header, values, strict=True) if not math.isfinite(v)]
    if bad:
        raise DarcError(f"{_display(path)}: line {n} column '{bad[0]}' is not a finite number", fix)
    return values


def _waypoint_table(spec: WaypointsSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, position offsets, unwrapped rotation vectors) with home at t = 0."""
    if spec.points is not None:
        t, pos, quat = _points_table(spec.points)
    else:
        t, pos, quat, _ = _read_waypoint_csv(Path(spec.file))  # type: ignore[arg-type]
    rotvec = _quat_to_rotvec(quat)
    if t[0] > 0.0:  # the path starts at home, at rest (module doc)
        t = np.concatenate([[0.0], t])
        pos = np.vstack([np.zeros(3), pos])
        rotvec = np.vstack([np.zeros(3), rotvec])
    else:
        pos[0], rotvec[0] = 0.0, 0.0  # home within _HOME_TOLERANCE: make it exact
    return t, pos, _unwrap_rotvecs(rotvec)


# --------------------------------------------------------------------------
# Generators: position and orientation jets, pure functions of t
# --------------------------------------------------------------------------


def _arc_position(
    t: np.ndarray,
    *,
    p0: np.ndarray,
    e1: np.ndarray,
    e2: np.ndarray,
    axis: np.ndarray,
    radius: float,
    rise_per_rad: float,
    rate: float,
    ramp: float,
    duration: float,
) -> _Jet:
    """Circle (helix if rise ≠ 0) through p0: p = p0 + r((cosθ−1)e1 + sinθ e2) + rise·θ·axis."""
    theta = _ramped_phase(t, ramp, duration)
    theta = _Jet(*(rate * x for x in theta))
    c, s = np.cos(theta.x)[:, None], np.sin(theta.x)[:, None]
    f = _Jet(
        p0 + radius * ((c - 1.0) * e1 + s * e2) + rise_per_rad * theta.x[:, None] * axis,
        radius * (-s * e1 + c * e2) + rise_per_rad * axis,
        -radius * (c * e1 + s * e2),
    )
    return _compose(f, theta)


def _sines(s: np.ndarray, amp: np.ndarray, omega: np.ndarray, phase: np.ndarray) -> _Jet:
    """amp (sin(ω s + ψ) − sin ψ) per axis, and its s-derivatives: zero at s = 0."""
    arg = omega * s[:, None] + phase
    return _Jet(
        amp * (np.sin(arg) - np.sin(phase)),
        amp * omega * np.cos(arg),
        -amp * omega**2 * np.sin(arg),
    )


def _lissajous_position(
    t: np.ndarray,
    *,
    p0: np.ndarray,
    sines: Callable[[np.ndarray], _Jet],
    ramp: float,
    duration: float,
) -> _Jet:
    """p0 + sines(s(t)) with s the ramped time."""
    s = _ramped_phase(t, ramp, duration)
    f = _compose(sines(s.x), s)
    return _Jet(p0 + f.x, f.d1, f.d2)


def _lissajous_orientation(
    t: np.ndarray,
    *,
    r0: np.ndarray,
    sines: Callable[[np.ndarray], _Jet],
    ramp: float,
    duration: float,
) -> tuple[_Jet, np.ndarray]:
    """φ = sines(s(t)) about world axes, R = exp(φ) R0."""
    s = _ramped_phase(t, ramp, duration)
    return _compose(sines(s.x), s), r0


def _square_position(
    t: np.ndarray, *, p0: np.ndarray, corners: np.ndarray, velocities: np.ndarray, half: float
) -> _Jet:
    """p0 + Σ_j I(t − t_j) ΔV_j: velocity steps ΔV_j at t_j, each smoothed into a C² blend.

    Corners are at least one blend apart, so at most one blend is active at any t:
    the corners already passed (I = t − t_j) sum to ``t·V_k − Σ_{j<k} t_j ΔV_j`` with
    ``V_k`` the velocity after k corners, and only the active one needs I. This is
    O(N log corners) in time and O(N) in memory (a dense N × corners matrix of
    ramps would not fit for long runs of many laps).
    """
    kinks = np.diff(velocities, axis=0)
    moment = np.vstack([np.zeros(3), np.cumsum(corners[:, None] * kinks, axis=0)])  # Σ_{j<k} t_j ΔV_j
    passed = np.searchsorted(corners, t - half, side="right")  # corners with t_j + half <= t
    active = np.minimum(passed, len(corners) - 1)
    ramp = _ramp_integral(t - corners[active], half)
    inside = ((passed < len(corners)) & (t > corners[active] - half))[:, None]
    step = kinks[active]
    x = t[:, None] * velocities[passed] - moment[passed] + np.where(inside, ramp.x[:, None] * step, 0.0)
    d1 = velocities[passed] + np.where(inside, ramp.d1[:, None] * step, 0.0)
    d2 = np.where(inside, ramp.d2[:, None] * step, 0.0)
    return _Jet(p0 + x, d1, d2)


def _segment_progress(t: np.ndarray, starts: np.ndarray, durations: np.ndarray) -> tuple:
    """Index of the current move and its minimum-jerk progress s(t) ∈ [0, 1] with ṡ, s̈."""
    idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    dur = durations[idx]
    s = _smoothstep((t - starts[idx]) / dur)
    return idx, _Jet(s.x, s.d1 / dur, s.d2 / dur**2)


def _p2p_position(
    t: np.ndarray,
    *,
    p0: np.ndarray,
    points: np.ndarray,
    starts: np.ndarray,
    durations: np.ndarray,
) -> _Jet:
    """p = P_k + s(t)(P_{k+1} − P_k) during move k; s the quintic, so rest at both ends."""
    idx, s = _segment_progress(t, starts, durations)
    delta = points[idx + 1] - points[idx]
    return _Jet(p0 + points[idx] + s.x[:, None] * delta, s.d1[:, None] * delta, s.d2[:, None] * delta)


def _p2p_orientation(
    t: np.ndarray,
    *,
    rotations: np.ndarray,
    turns: np.ndarray,
    starts: np.ndarray,
    durations: np.ndarray,
) -> tuple[_Jet, np.ndarray]:
    """R = exp(s(t) φ_k) R_k during move k, φ_k = log(R_{k+1} R_kᵀ) (world frame)."""
    idx, s = _segment_progress(t, starts, durations)
    phi = turns[idx]
    return _Jet(s.x[:, None] * phi, s.d1[:, None] * phi, s.d2[:, None] * phi), rotations[idx]


def _spline_jet(t: np.ndarray, *, splines: tuple, offset: np.ndarray) -> _Jet:
    """offset + spline(t) with its first two derivatives."""
    return _Jet(offset + splines[0](t), splines[1](t), splines[2](t))


def _spline_orientation(t: np.ndarray, *, splines: tuple, r0: np.ndarray) -> tuple[_Jet, np.ndarray]:
    """φ = spline(t) (world log coordinates relative to home), R = exp(φ) R0."""
    return _spline_jet(t, splines=splines, offset=np.zeros(3)), r0


def _constant_orientation(t: np.ndarray, *, r0: np.ndarray) -> tuple[_Jet, np.ndarray]:
    """R ≡ R0."""
    return _zero_jet(len(t)), r0


def _rest_to_rest_spline(t: np.ndarray, y: np.ndarray) -> tuple:
    """Quintic interpolating B-spline (C⁴) with zero 1st and 2nd derivatives at both ends.

    A clamped cubic spline would be C² with zero end velocity, but its end
    *acceleration* is not zero: the reference would start with an acceleration
    step. The quintic spline has room for both end conditions.
    """
    from scipy.interpolate import make_interp_spline  # only waypoint paths need it (≈ 50 MB, 0.4 s)

    zero = np.zeros(y.shape[1])
    ends = [(1, zero), (2, zero)]
    spline = make_interp_spline(t, y, k=5, bc_type=(ends, ends))
    return spline, spline.derivative(1), spline.derivative(2)


# --------------------------------------------------------------------------
# Builders
# --------------------------------------------------------------------------


def _make(
    spec: Any,
    position: PositionFn,
    orientation: OrientationFn,
    duration: float,
    breakpoints: np.ndarray,
) -> Trajectory:
    """Wrap jets into a Trajectory; ``closed`` is checked on the actual end pose."""
    ends = np.array([0.0, duration])
    pos = position(ends)
    phi, r_ref = orientation(ends)
    rot = _so3_jet(phi, r_ref)[0]
    closed = bool(
        np.linalg.norm(pos.x[1] - pos.x[0]) < _CLOSED_TOLERANCE and _turn_angle(rot[0], rot[1]) < _CLOSED_TOLERANCE
    )
    knots = np.unique(np.clip(np.concatenate([[0.0, duration], breakpoints]), 0.0, duration))
    return _ComposedTrajectory(
        name=spec.name,
        duration=float(duration),
        closed=closed,
        breakpoints=tuple(float(k) for k in knots),
        position=position,
        orientation=orientation,
    )


def _build_arc(spec: CircleSpec | HelixSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Circle or helix: the curve composed with a ramped phase.

    C²: θ(t) = (2π/period) s(t) with s the ramped time (C³, ṡ = s̈ = 0 at both
    ends); p(θ) is analytic, so p(θ(t)) is C³ and starts and ends at rest. With
    ramp time T_r, the duration is turns·period + T_r, and the phase ends at
    exactly 2π·turns: whole turns end at home (closed).
    """
    u, _, n = _plane_basis(spec.plane)
    if spec.center_direction is None:
        e1 = u  # from center to home: the center lies at −u from home
    else:
        d = _direction(spec.center_direction)
        assert d is not None, "validated by _ArcSpec._check_arc"
        d = d - (d @ n) * n
        e1 = -d / np.linalg.norm(d)
    pitch = spec.pitch if isinstance(spec, HelixSpec) else 0.0
    duration = spec.turns * spec.period + spec.ramp
    position = partial(
        _arc_position,
        p0=p0,
        e1=e1,
        e2=np.cross(n, e1),
        axis=n,
        radius=scale * spec.radius,
        rise_per_rad=scale * pitch / (2 * np.pi),
        rate=2 * np.pi / spec.period,
        ramp=spec.ramp,
        duration=duration,
    )
    orientation = partial(_constant_orientation, r0=r0)
    return _make(spec, position, orientation, duration, np.array([spec.ramp, duration - spec.ramp]))


def _build_lissajous(spec: LissajousSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Lissajous: per-axis sines of the ramped time s(t), in position and rotation vector.

    C²: f(s) is analytic and s(t) is C³ with ṡ = s̈ = 0 at both ends; R = exp(φ) R0
    with φ C³ gives ω, ω̇ analytic and continuous (see _so3_jet).
    """

    def sines(amp: Any, freq: Any, phase: Any, gain: float) -> Callable[[np.ndarray], _Jet]:
        return partial(_sines, amp=gain * np.asarray(amp), omega=2 * np.pi * np.asarray(freq), phase=np.asarray(phase))

    timing = {"ramp": spec.ramp, "duration": spec.duration}
    position = partial(
        _lissajous_position, p0=p0, sines=sines(spec.amplitudes, spec.frequencies, spec.phases, scale), **timing
    )
    orientation = partial(
        _lissajous_orientation,
        r0=r0,
        sines=sines(spec.rot_amplitudes, spec.rot_frequencies, spec.rot_phases, 1.0),
        **timing,
    )
    return _make(spec, position, orientation, spec.duration, np.array([spec.ramp, spec.duration - spec.ramp]))


def _build_square(spec: SquareSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Square: constant speed along the sides, velocity turned through C² blends.

    The piecewise-constant velocity with steps ΔV_j at the corner times t_j is
    written Σ_j ΔV_j·step(t − t_j); each step is replaced by the quintic
    smoothstep over [t_j − b, t_j + b] (b = blend/2), so v ∈ C², p ∈ C³. The
    first and last "corners" are the start from rest and the stop at home. A
    corner is cut by 0.156·b·‖ΔV‖ (the path passes that close to it).
    """
    u, v, _ = _plane_basis(spec.plane)
    blend = spec.blend if spec.blend is not None else spec.period / 16.0
    side_time = spec.period / 4.0
    sides = np.tile(np.stack([u, v, -u, -v]), (spec.laps, 1)) * (scale * spec.side / side_time)
    velocities = np.vstack([np.zeros(3), sides, np.zeros(3)])  # rest, sides..., rest
    corners = blend / 2.0 + side_time * np.arange(len(velocities) - 1)  # one per velocity step
    duration = corners[-1] + blend / 2.0
    position = partial(_square_position, p0=p0, corners=corners, velocities=velocities, half=blend / 2.0)
    orientation = partial(_constant_orientation, r0=r0)
    return _make(spec, position, orientation, duration, np.concatenate([corners - blend / 2.0, corners + blend / 2.0]))


def _build_point_to_point(spec: PointToPointSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Point-to-point: rest-to-rest minimum-jerk (quintic) moves with dwells.

    C²: each move's s(u) = 10u³ − 15u⁴ + 6u⁵ has ṡ = s̈ = 0 at both ends, so
    position and orientation (R = exp(s φ_k) R_k, ω = ṡ φ_k, ω̇ = s̈ φ_k) join the
    dwells and the next move with zero velocity and acceleration on both sides.
    """
    points = np.vstack([np.zeros(3), scale * np.array([m.offset for m in spec.moves])])
    offsets = [np.eye(3)] + [m.rotation() for m in spec.moves]
    rotations = np.array([q @ r0 for q in offsets])
    turns = np.array([pin.log3(b @ a.T) for a, b in itertools.pairwise(offsets)])
    durations = np.array([m.duration for m in spec.moves])
    dwells = np.array([m.dwell for m in spec.moves])
    starts = np.concatenate([[0.0], np.cumsum(durations + dwells)[:-1]])
    timing = {"starts": starts, "durations": durations}
    position = partial(_p2p_position, p0=p0, points=points, **timing)
    orientation = partial(_p2p_orientation, rotations=rotations, turns=turns, **timing)
    return _make(
        spec, position, orientation, float(np.sum(durations + dwells)), np.concatenate([starts, starts + durations])
    )


def _build_waypoints(spec: WaypointsSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Waypoints: quintic splines through positions and unwrapped log coordinates.

    C²: the splines are C⁴ with zero first and second derivatives at both ends
    (rest at start and end). Orientation is R = exp(φ(t)) R0 with φ the spline of
    the world-frame rotation vectors relative to home, unwrapped so that
    consecutive ones are nearest; ω and ω̇ follow analytically (_so3_jet). This
    is a chart of SO(3), not per-Euler-angle interpolation: exp is smooth
    everywhere, so R(t) is C⁴ whatever φ does.
    """
    t, pos, rotvec = _waypoint_table(spec)
    try:
        splines = _rest_to_rest_spline(t, scale * pos), _rest_to_rest_spline(t, rotvec)
    except (np.linalg.LinAlgError, ValueError) as err:  # a spacing the spline's linear system cannot take
        raise DarcError(
            f"trajectory '{spec.name}': no spline fits its waypoint times ({err})",
            "space the waypoints more evenly in time",
        ) from None
    position = partial(_spline_jet, splines=splines[0], offset=p0)
    orientation = partial(_spline_orientation, splines=splines[1], r0=r0)
    return _make(spec, position, orientation, float(t[-1]), t)


_BUILDERS: dict[str, Callable[..., Trajectory]] = {
    "circle": _build_arc,
    "helix": _build_arc,
    "lissajous": _build_lissajous,
    "square": _build_square,
    "point-to-point": _build_point_to_point,
    "waypoints": _build_waypoints,
    "fourier": build_fourier,
}
Trajectory.register(FourierTrajectory)


def build_trajectory(spec: TrajectorySpec, p0: np.ndarray, R0: np.ndarray, scale: float = 1.0) -> Trajectory:
    """The trajectory of ``spec`` starting at home pose (p0, R0), positions scaled by ``scale``.

    ``scale`` is usually ``robot_override(spec, robot).scale``. See the module
    docstring for frames and conventions (docs/design.md §2).
    """
    p0 = np.asarray(p0, dtype=float).reshape(3)
    r0 = np.asarray(R0, dtype=float).reshape(3, 3)
    if not np.allclose(r0 @ r0.T, np.eye(3), atol=1e-6) or np.linalg.det(r0) < 0:
        raise ValueError("R0 must be a rotation matrix (orthonormal, det +1)")
    if not (isinstance(scale, int | float) and math.isfinite(scale) and 0 < scale <= MAX_SCALE):
        raise DarcError(
            f"trajectory '{spec.name}': scale must be a number > 0 and <= {MAX_SCALE:g} (got {scale!r})",
            "fix the robots.<robot>.scale of the spec",
        )
    return _BUILDERS[spec.kind](spec, p0, r0, float(scale))


def robot_override(spec: TrajectorySpec, robot: str) -> RobotOverride:
    """The spec's ``[robots.<robot>]`` table, or the default (scale 1, not skipped)."""
    return spec.robots.get(robot, RobotOverride())


def designed_for(spec: TrajectorySpec) -> str | None:
    """The one robot a path was designed for (a ``fourier`` spec's joint path is that robot's), else None."""
    robot = getattr(spec, "robot", None)
    return robot if isinstance(robot, str) else None


def meant_for(spec: TrajectorySpec, robot: str) -> bool:
    """Whether the spec may run on ``robot``: not skipped for it, and designed for it if designed for one."""
    return robot_override(spec, robot).skip is None and designed_for(spec) in (None, robot)


def variant_name(name_or_path: str, spec: TrajectorySpec, robot: str) -> str:
    """The name ``robot``'s own variant of a robot-specific path has by convention: the spec's robot
    suffix swapped for ``robot`` (``excite-ur5`` → ``excite-ur10``), else ``-<robot>`` appended; a
    path keeps its folder and suffix."""
    base = spec.name
    own = designed_for(spec)
    if own is not None and base.endswith(f"-{own}"):
        base = base[: -len(own) - 1]
    name = f"{base}-{robot}"
    text = str(name_or_path)
    if text.endswith((".toml", ".csv")) or "/" in text or "\\" in text:
        return str(Path(text).with_name(f"{name}.toml"))
    return name


def robot_variant(name_or_path: str, robot: str) -> str | None:
    """``name_or_path`` when the path is meant for ``robot``; else ``robot``'s own variant
    (:func:`variant_name`) when it exists and is meant for it; else None."""
    spec = load_trajectory_spec(name_or_path)
    if meant_for(spec, robot):
        return name_or_path
    candidate = variant_name(name_or_path, spec, robot)
    try:
        other = load_trajectory_spec(candidate)
    except DarcError:  # no such file (or a broken one): no variant
        return None
    return candidate if meant_for(other, robot) else None


# --------------------------------------------------------------------------
# Resolution: can a control rate sample the path?
# --------------------------------------------------------------------------

#: Highest control rate darc runs at (config's rule: a period of at least 1 µs).
_MAX_RATE = 1e6


class _Segment(NamedTuple):
    """A timed feature of a spec that the control rate must resolve."""

    field: str  # where the user wrote it
    what: str  # in words
    seconds: float
    periods: int  # control periods it must span


def _segments(spec: TrajectorySpec) -> list[_Segment]:
    """Every timed feature of the spec, with the control periods it needs (MIN_SAMPLES; a dwell: one)."""
    n = MIN_SAMPLES
    if isinstance(spec, CircleSpec | HelixSpec):
        return [_Segment("ramp", "the speed ramp", spec.ramp, n), _Segment("period", "a turn", spec.period, n)]
    if isinstance(spec, LissajousSpec):
        out = [_Segment("ramp", "the blend from rest", spec.ramp, n)]
        for group, amplitudes, frequencies in (
            ("", spec.amplitudes, spec.frequencies),
            ("rot_", spec.rot_amplitudes, spec.rot_frequencies),
        ):
            for i, (amp, f) in enumerate(zip(amplitudes, frequencies, strict=True)):
                if amp > 0 and f > 0:
                    out.append(_Segment(f"{group}frequencies[{i}]", f"a period of the {f:g} Hz sine", 1.0 / f, n))
        return out
    if isinstance(spec, SquareSpec):
        if spec.blend is None:
            return [_Segment("period", "a corner blend (period / 16 when no blend is given)", spec.period / 16.0, n)]
        return [_Segment("blend", "a corner blend", spec.blend, n)]
    if isinstance(spec, PointToPointSpec):
        out = []
        for i, move in enumerate(spec.moves):
            out.append(_Segment(f"moves[{i}].duration", "a move", move.duration, n))
            if move.dwell > 0:
                out.append(_Segment(f"moves[{i}].dwell", "a dwell (give 0 or a rest the rate can hold)", move.dwell, 1))
        return out
    if isinstance(spec, FourierSpec):
        harmonics = max((len(row) for row in spec.a), default=1)
        return [_Segment("period", f"one period of its highest harmonic ({harmonics})", spec.period / harmonics, n)]
    assert isinstance(spec, WaypointsSpec)
    if spec.points is not None:
        t = np.array([pt.t for pt in spec.points], dtype=float)
        labels = [f"points[{i}].t" for i in range(len(t))]
    else:
        t, _, _, lines = _read_waypoint_csv(Path(spec.file))  # type: ignore[arg-type]
        labels = [f"{Path(spec.file).name} line {line}" for line in lines]  # type: ignore[arg-type]
    starts = np.concatenate([[0.0], t[:-1]])
    return [
        _Segment(label, "the step from the previous waypoint", float(b - a), n)
        for label, a, b in zip(labels, starts, t, strict=True)
        if b > a  # a waypoint at t = 0 is home, not an interval
    ]


def check_resolution(spec: TrajectorySpec, rate: float) -> None:
    """Refuse a spec with a feature shorter than ``rate`` can resolve (:data:`MIN_SAMPLES` periods).

    Sampled at ``rate``, a move shorter than a few control periods is a step in
    the reference (the samples jump where the sampled velocity says it rests);
    the feature that spans the fewest periods (relative to what it needs) is named.
    """
    if not (math.isfinite(rate) and rate > 0):
        raise DarcError(f"control rate {rate!r} Hz must be a finite number > 0", "e.g. 1000 Hz")
    segments = _segments(spec)
    if not segments:
        return
    worst = min(segments, key=lambda seg: seg.seconds * rate / seg.periods)
    if worst.seconds * rate >= worst.periods * (1.0 - 1e-9):  # 2.008 − 2.0 is 8 ms at 1 kHz, to round-off
        return
    need_rate = worst.periods / worst.seconds
    fix = f"make it at least {worst.periods / rate:g} s"
    if need_rate <= _MAX_RATE:
        fix += f" or use a control rate of at least {need_rate:.4g} Hz"
    else:
        fix += f" (no control rate up to {_MAX_RATE:g} Hz resolves {worst.seconds:g} s)"
    raise DarcError(
        f"trajectory '{spec.name}': {worst.field} makes {worst.what} {worst.seconds:g} s long, "
        f"{worst.seconds * rate:.3g} control periods at {rate:g} Hz: too short for that rate to resolve "
        f"(it needs at least {worst.periods})",
        fix,
    )


def _rotation_steps(R: np.ndarray) -> np.ndarray:
    """log3(R_{k+1} R_kᵀ) for consecutive rotations, world axes, shape (N − 1, 3)."""
    rel = R[1:] @ np.swapaxes(R[:-1], 1, 2)
    vee = np.stack([rel[:, 2, 1] - rel[:, 1, 2], rel[:, 0, 2] - rel[:, 2, 0], rel[:, 1, 0] - rel[:, 0, 1]], 1)
    sin = 0.5 * np.linalg.norm(vee, axis=1)
    cos = 0.5 * (np.trace(rel, axis1=1, axis2=2) - 1.0)
    angle = np.arctan2(sin, cos)
    # angle / (2 sin angle) → 1/2 + angle²/12 as the angle → 0 (no 0/0)
    gain = np.where(sin > 1e-8, angle / (2.0 * np.where(sin > 1e-8, sin, 1.0)), 0.5 + angle**2 / 12.0)
    return gain[:, None] * vee


def unresolved_motion(traj: Trajectory, samples: Samples) -> str | None:
    """Where the sampled reference moves between two samples unlike its sampled derivatives say, if anywhere.

    For each consecutive pair of samples, the change of position, orientation
    (log on SO(3)), linear and angular velocity is compared with the trapezoid
    integral of the sampled derivative (``(v_k + v_{k+1}) dt / 2`` and so on).
    On a resolved path they differ by ``O(dt³)``; a feature shorter than the
    sample spacing makes them differ by the whole change. The tolerance is
    :data:`RESOLUTION_TOLERANCE` of the largest change per sample over the path
    (1 nm / 1 nrad per sample at least), so a slow part is judged against the
    whole motion. Non-finite samples are always unresolved. ``None`` if the
    samples resolve the path.
    """
    t = samples.t
    if t.size < 2:
        return None
    h = np.diff(t)[:, None]

    def trapezoid(d: np.ndarray) -> np.ndarray:
        return 0.5 * (d[1:] + d[:-1]) * h

    checks = (
        ("position", "m", np.diff(samples.p, axis=0), trapezoid(samples.v)),
        ("orientation", "rad", _rotation_steps(samples.R), trapezoid(samples.w)),
        ("linear velocity", "m/s", np.diff(samples.v, axis=0), trapezoid(samples.a)),
        ("angular velocity", "rad/s", np.diff(samples.w, axis=0), trapezoid(samples.dw)),
    )
    first: tuple[int, str] | None = None
    for name, unit, change, integral in checks:
        with np.errstate(invalid="ignore", over="ignore"):
            size = np.linalg.norm(change, axis=1)
            err = np.linalg.norm(change - integral, axis=1)
            scale = max(float(np.max(size)), float(np.max(np.linalg.norm(integral, axis=1))))
            bad = np.flatnonzero(~(err <= RESOLUTION_TOLERANCE * scale + 1e-9))  # NaN counts as bad
        if bad.size and (first is None or bad[0] < first[0]):
            k = int(bad[0])
            first = (
                k,
                f"its {name} changes by {size[k]:.3g} {unit}, {err[k]:.3g} {unit} away from what its sampled "
                f"derivative integrates to ({np.linalg.norm(integral[k]):.3g} {unit})",
            )
    if first is None:
        return None
    k, text = first
    # the shortest piece of the piecewise definition overlapping the two samples is the likely culprit
    knots = np.unique(np.concatenate([[0.0, traj.duration], traj.breakpoints]))
    pieces = [(a, b) for a, b in itertools.pairwise(knots) if a < t[k + 1] and b > t[k]] or [(t[k], t[k + 1])]
    lo, hi = min(pieces, key=lambda piece: piece[1] - piece[0])
    return (
        f"between the samples at t = {t[k]:.6g} s and {t[k + 1]:.6g} s {text}: the piece of the path from "
        f"{lo:.6g} s to {hi:.6g} s changes faster than {1.0 / float(h[k, 0]):.6g} Hz resolves"
    )


# --------------------------------------------------------------------------
# Loading specs
# --------------------------------------------------------------------------


def trajectories_dir() -> Path:
    """``<repo root>/trajectories``, where the shipped specs live."""
    return Path(__file__).resolve().parents[1] / "trajectories"


def _display(path: Path) -> str:
    """A path as the user should read it: relative to the repo root if inside it."""
    try:
        return str(path.resolve().relative_to(trajectories_dir().parent))
    except ValueError:
        return str(path)


def _dotted(loc: list[Any]) -> str:
    """('moves', 0, 'duration') → 'moves[0].duration'."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def _describe(error: Mapping[str, Any], kind: Any) -> str:
    """One pydantic error as "field 'X' must be ... (got ...)"."""
    loc = list(error["loc"])
    if loc and loc[0] == kind:  # discriminated unions prefix the tag: drop it
        loc = loc[1:]
    loc = [part for part in loc if not (isinstance(part, str) and "[" in part)]  # union arms
    ctx, kind_of_error = error.get("ctx") or {}, error["type"]
    got = f" (got {error['input']!r})"
    exc = ctx.get("error")
    if isinstance(exc, _SpecValueError):
        field = _dotted(loc + ([exc.field] if exc.field else []))
        return f"field '{field}' {exc}" if field else str(exc)
    field = _dotted(loc)
    kinds = ", ".join(repr(k) for k in _KINDS)
    texts = {
        "greater_than": f"must be > {ctx.get('gt', 0):g}{got}",
        "greater_than_equal": f"must be >= {ctx.get('ge', 0):g}{got}",
        "float_type": f"must be a number{got}",
        "int_type": f"must be an integer{got}",
        "string_type": f"must be a string{got}",
        "string_too_short": f"must not be empty{got}",
        "too_short": f"must have at least {ctx.get('min_length')} entry/entries{got}",
        "list_type": f"must be a list{got}",
        "dict_type": f"must be a table{got}",
        "model_type": f"must be a table{got}",
        "missing": "is required",
        "extra_forbidden": f"is not a known field{got}",
        "literal_error": f"must be {ctx.get('expected')}{got}",
        "union_tag_invalid": f"must be one of {kinds} (got {ctx.get('tag')!r})",
        "union_tag_not_found": f"is required: one of {kinds}",
    }
    if kind_of_error == "finite_number":  # the wording: "radius is nan; give a finite number"
        return f"{field or 'a value'} is {error['input']!r}"
    if kind_of_error.startswith("union_tag"):
        field = "kind"
    if kind_of_error == "extra_forbidden" and len(loc) == 1 and kind in _MODELS:
        allowed = ", ".join(_MODELS[kind].model_fields)
        texts["extra_forbidden"] = f"is not a known field (allowed: {allowed})"
    text = texts.get(kind_of_error, f"is invalid: {error['msg']}{got}")
    return f"field '{field}' {text}" if field else text


def validate_trajectory_spec(data: Mapping[str, Any], source: str = "trajectory spec") -> TrajectorySpec:
    """Validate a spec table; any problem becomes a one-line DarcError naming ``source``."""
    check_depth(data, source)  # pydantic and the messages below walk it recursively
    try:
        return _SPEC_ADAPTER.validate_python(dict(data))
    except ValidationError as err:
        # a typo explains the rest; a NaN is named before the union arm it made fail
        errors = sorted(err.errors(), key=lambda e: (e["type"] != "extra_forbidden", e["type"] != "finite_number"))
        more = f" (and {len(errors) - 1} more problems)" if len(errors) > 1 else ""
        kind = data.get("kind") if isinstance(data, Mapping) else None
        fix = "give a finite number" if errors[0]["type"] == "finite_number" else "fix the spec"
        raise DarcError(f"{source}: {_describe(errors[0], kind)}{more}", fix) from None


def _spec_path(name_or_path: str | Path) -> Path:
    """Resolve a shipped name or a path to an existing spec file."""
    text = str(name_or_path)
    if not text.strip():
        raise DarcError("the trajectory name is empty", "give a name (see `darc trajectories`) or a path to a spec")
    if "\0" in text:  # no file system takes it; Path would raise ValueError
        raise DarcError(f"trajectory {text!r} contains a NUL character", "give a name or a path without it")
    looks_like_path = (
        isinstance(name_or_path, Path) or text.endswith((".toml", ".csv")) or ("/" in text or "\\" in text)
    )
    if looks_like_path:
        path = Path(name_or_path)
        if path.suffix not in (".toml", ".csv"):
            raise DarcError(
                f"{text}: a trajectory file must end in .toml or .csv", "give a .toml spec or a .csv of waypoints"
            )
        if path.is_dir():
            raise DarcError(f"{text}: is a directory, not a trajectory file", "give the .toml or .csv file in it")
        if not path.exists() and os.path.lexists(path):  # a symlink loop or to nothing: say which
            from darc_cli.outputs import input_file

            input_file(path, "trajectory file")
        if not path.exists():
            raise DarcError(f"{text}: no such trajectory file", "check the path")
        return path
    path = trajectories_dir() / f"{text}.toml"
    if not path.is_file():
        names = ", ".join(p.stem for p in sorted(trajectories_dir().glob("*.toml")))
        raise DarcError(
            f"unknown trajectory '{text}'",
            f"use one of: {names}; or a path to a .toml or .csv file",
        )
    return path


def load_trajectory_spec(name_or_path: str | Path) -> TrajectorySpec:
    """A shipped spec by name (``trajectories/NAME.toml``), or a .toml/.csv file.

    A .csv file becomes a waypoints spec named after the file. In a TOML spec a
    missing ``name`` defaults to the file's stem, and a relative waypoints
    ``file`` is relative to the spec's folder.
    """
    path = _spec_path(name_or_path)
    source = _display(path)
    if path.suffix == ".csv":
        data: dict[str, Any] = {
            "kind": "waypoints",
            "name": path.stem,
            "description": f"waypoints from {path.name}",
            "file": str(path.resolve()),
        }
        return validate_trajectory_spec(data, source)
    data = parse_toml(_read_text(path, "trajectory spec", "check the path"), source,
                      invalid="{source}: invalid TOML ({err})")
    data.setdefault("name", path.stem)
    if isinstance(data.get("file"), str) and "\0" in data["file"]:
        raise DarcError(f"{source}: field 'file' contains a NUL character ({data['file']!r})", "fix the spec")
    if isinstance(data.get("file"), str) and not Path(data["file"]).is_absolute():
        data["file"] = str((path.parent / data["file"]).resolve())
    return validate_trajectory_spec(data, source)


def shipped_trajectories() -> list[TrajectorySpec]:
    """Every spec in ``trajectories/``, sorted by name."""
    specs = [load_trajectory_spec(p) for p in trajectories_dir().glob("*.toml")]
    return sorted(specs, key=lambda spec: spec.name)
