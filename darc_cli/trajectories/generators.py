"""The analytic generators (circle, helix, lissajous, square, point-to-point) and :func:`build_trajectory`.

Each builder turns a validated spec and the home pose ``(p0, R0)`` into a :class:`Trajectory`
of pure functions of t; how each is C² is stated in its docstring. :func:`build_trajectory`
dispatches on ``kind``, waypoints and Fourier paths included.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from functools import partial
from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli.errors import DarcError
from darc_cli.trajectories.base import Trajectory, make_trajectory
from darc_cli.trajectories.fields import MAX_SCALE
from darc_cli.trajectories.fourier import build_fourier
from darc_cli.trajectories.jets import Jet, compose, ramp_integral, ramped_phase, smoothstep, zero_jet
from darc_cli.trajectories.so3 import direction, plane_basis
from darc_cli.trajectories.specs import (
    CircleSpec,
    HelixSpec,
    LissajousSpec,
    PointToPointSpec,
    SquareSpec,
    TrajectorySpec,
)
from darc_cli.trajectories.waypoints import build_waypoints

__all__ = [
    "build_trajectory",
    "square_position",
]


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
) -> Jet:
    """Circle (helix if rise ≠ 0) through p0: p = p0 + r((cosθ−1)e1 + sinθ e2) + rise·θ·axis."""
    theta = ramped_phase(t, ramp, duration)
    theta = Jet(*(rate * x for x in theta))
    c, s = np.cos(theta.x)[:, None], np.sin(theta.x)[:, None]
    f = Jet(
        p0 + radius * ((c - 1.0) * e1 + s * e2) + rise_per_rad * theta.x[:, None] * axis,
        radius * (-s * e1 + c * e2) + rise_per_rad * axis,
        -radius * (c * e1 + s * e2),
    )
    return compose(f, theta)


def _sines(s: np.ndarray, amp: np.ndarray, omega: np.ndarray, phase: np.ndarray) -> Jet:
    """amp (sin(ω s + ψ) − sin ψ) per axis, and its s-derivatives: zero at s = 0."""
    arg = omega * s[:, None] + phase
    return Jet(
        amp * (np.sin(arg) - np.sin(phase)),
        amp * omega * np.cos(arg),
        -amp * omega**2 * np.sin(arg),
    )


def _lissajous_position(
    t: np.ndarray,
    *,
    p0: np.ndarray,
    sines: Callable[[np.ndarray], Jet],
    ramp: float,
    duration: float,
) -> Jet:
    """p0 + sines(s(t)) with s the ramped time."""
    s = ramped_phase(t, ramp, duration)
    f = compose(sines(s.x), s)
    return Jet(p0 + f.x, f.d1, f.d2)


def _lissajous_orientation(
    t: np.ndarray,
    *,
    r0: np.ndarray,
    sines: Callable[[np.ndarray], Jet],
    ramp: float,
    duration: float,
) -> tuple[Jet, np.ndarray]:
    """φ = sines(s(t)) about world axes, R = exp(φ) R0."""
    s = ramped_phase(t, ramp, duration)
    return compose(sines(s.x), s), r0


def square_position(
    t: np.ndarray, *, p0: np.ndarray, corners: np.ndarray, velocities: np.ndarray, half: float
) -> Jet:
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
    ramp = ramp_integral(t - corners[active], half)
    inside = ((passed < len(corners)) & (t > corners[active] - half))[:, None]
    step = kinks[active]
    x = t[:, None] * velocities[passed] - moment[passed] + np.where(inside, ramp.x[:, None] * step, 0.0)
    d1 = velocities[passed] + np.where(inside, ramp.d1[:, None] * step, 0.0)
    d2 = np.where(inside, ramp.d2[:, None] * step, 0.0)
    return Jet(p0 + x, d1, d2)


def _segment_progress(t: np.ndarray, starts: np.ndarray, durations: np.ndarray) -> tuple:
    """Index of the current move and its minimum-jerk progress s(t) ∈ [0, 1] with ṡ, s̈."""
    idx = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
    dur = durations[idx]
    s = smoothstep((t - starts[idx]) / dur)
    return idx, Jet(s.x, s.d1 / dur, s.d2 / dur**2)


def _p2p_position(
    t: np.ndarray,
    *,
    p0: np.ndarray,
    points: np.ndarray,
    starts: np.ndarray,
    durations: np.ndarray,
) -> Jet:
    """p = P_k + s(t)(P_{k+1} − P_k) during move k; s the quintic, so rest at both ends."""
    idx, s = _segment_progress(t, starts, durations)
    delta = points[idx + 1] - points[idx]
    return Jet(p0 + points[idx] + s.x[:, None] * delta, s.d1[:, None] * delta, s.d2[:, None] * delta)


def _p2p_orientation(
    t: np.ndarray,
    *,
    rotations: np.ndarray,
    turns: np.ndarray,
    starts: np.ndarray,
    durations: np.ndarray,
) -> tuple[Jet, np.ndarray]:
    """R = exp(s(t) φ_k) R_k during move k, φ_k = log(R_{k+1} R_kᵀ) (world frame)."""
    idx, s = _segment_progress(t, starts, durations)
    phi = turns[idx]
    return Jet(s.x[:, None] * phi, s.d1[:, None] * phi, s.d2[:, None] * phi), rotations[idx]


def _constant_orientation(t: np.ndarray, *, r0: np.ndarray) -> tuple[Jet, np.ndarray]:
    """R ≡ R0."""
    return zero_jet(len(t)), r0


def _build_arc(spec: CircleSpec | HelixSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Circle or helix: the curve composed with a ramped phase.

    C²: θ(t) = (2π/period) s(t) with s the ramped time (C³, ṡ = s̈ = 0 at both
    ends); p(θ) is analytic, so p(θ(t)) is C³ and starts and ends at rest. With
    ramp time T_r, the duration is turns·period + T_r, and the phase ends at
    exactly 2π·turns: whole turns end at home (closed).
    """
    u, _, n = plane_basis(spec.plane)
    if spec.center_direction is None:
        e1 = u  # from center to home: the center lies at −u from home
    else:
        d = direction(spec.center_direction)
        assert d is not None, "validated by the arc spec (center_direction)"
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
    return make_trajectory(spec, position, orientation, duration, np.array([spec.ramp, duration - spec.ramp]))


def _build_lissajous(spec: LissajousSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Lissajous: per-axis sines of the ramped time s(t), in position and rotation vector.

    C²: f(s) is analytic and s(t) is C³ with ṡ = s̈ = 0 at both ends; R = exp(φ) R0
    with φ C³ gives ω, ω̇ analytic and continuous (see so3_jet).
    """

    def sines(amp: Any, freq: Any, phase: Any, gain: float) -> Callable[[np.ndarray], Jet]:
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
    return make_trajectory(spec, position, orientation, spec.duration, np.array([spec.ramp, spec.duration - spec.ramp]))


def _build_square(spec: SquareSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Square: constant speed along the sides, velocity turned through C² blends.

    The piecewise-constant velocity with steps ΔV_j at the corner times t_j is
    written Σ_j ΔV_j·step(t − t_j); each step is replaced by the quintic
    smoothstep over [t_j − b, t_j + b] (b = blend/2), so v ∈ C², p ∈ C³. The
    first and last "corners" are the start from rest and the stop at home. A
    corner is cut by 0.156·b·‖ΔV‖ (the path passes that close to it).
    """
    u, v, _ = plane_basis(spec.plane)
    blend = spec.blend if spec.blend is not None else spec.period / 16.0
    side_time = spec.period / 4.0
    sides = np.tile(np.stack([u, v, -u, -v]), (spec.laps, 1)) * (scale * spec.side / side_time)
    velocities = np.vstack([np.zeros(3), sides, np.zeros(3)])  # rest, sides..., rest
    corners = blend / 2.0 + side_time * np.arange(len(velocities) - 1)  # one per velocity step
    duration = corners[-1] + blend / 2.0
    position = partial(square_position, p0=p0, corners=corners, velocities=velocities, half=blend / 2.0)
    orientation = partial(_constant_orientation, r0=r0)
    breakpoints = np.concatenate([corners - blend / 2.0, corners + blend / 2.0])
    return make_trajectory(spec, position, orientation, duration, breakpoints)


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
    return make_trajectory(
        spec, position, orientation, float(np.sum(durations + dwells)), np.concatenate([starts, starts + durations])
    )


_BUILDERS: dict[str, Callable[..., Trajectory]] = {
    "circle": _build_arc,
    "helix": _build_arc,
    "lissajous": _build_lissajous,
    "square": _build_square,
    "point-to-point": _build_point_to_point,
    "waypoints": build_waypoints,
    "fourier": build_fourier,
}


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
