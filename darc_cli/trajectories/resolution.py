"""Resolution: can a control rate sample a path?

A control rate samples a path only if every timed feature spans :data:`MIN_SAMPLES` periods
(:func:`check_resolution`, on the spec); :func:`unresolved_motion` checks the samples
themselves against their derivatives (trapezoid rule) as a backstop (docs/design.md §5).
"""

from __future__ import annotations

import itertools
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.trajectories.base import Samples, Trajectory
from darc_cli.trajectories.fourier import FourierSpec
from darc_cli.trajectories.specs import (
    CircleSpec,
    HelixSpec,
    LissajousSpec,
    PointToPointSpec,
    SquareSpec,
    TrajectorySpec,
    WaypointsSpec,
)
from darc_cli.trajectories.waypoint_csv import read_waypoint_csv

__all__ = [
    "MIN_SAMPLES",
    "RESOLUTION_TOLERANCE",
    "check_resolution",
    "unresolved_motion",
]

MIN_SAMPLES = 8
"""Control periods every timed feature of a path (a move, a blend, a ramp, a waypoint
interval, a period of a circle or sine) must span for the sampled reference to resolve it."""

RESOLUTION_TOLERANCE = 0.25
"""How far (as a fraction of the path's largest per-sample change) the change between two
samples may differ from the trapezoid integral of the sampled derivatives. Measured on every
generator with its shortest feature at MIN_SAMPLES periods: ≤ 0.08 (0.09 at 7 periods, 0.2–0.33
at 4, up to 1 at 2), so the span rule decides and this one catches what it was not told about."""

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
        t, _, _, lines = read_waypoint_csv(Path(spec.file))  # type: ignore[arg-type]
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
