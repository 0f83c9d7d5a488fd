"""The sampled reference (:class:`Samples`), the :class:`Trajectory` interface, and the trajectory
every analytic generator returns: a position jet and an orientation jet in log coordinates.

See the package docstring for frames and conventions (docs/design.md §2, §5).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from darc_cli.trajectories.jets import Jet
from darc_cli.trajectories.so3 import so3_jet, turn_angle

__all__ = [
    "ComposedTrajectory",
    "OrientationFn",
    "PositionFn",
    "Samples",
    "Trajectory",
    "make_trajectory",
]

_CLOSED_TOLERANCE = 1e-9  # m and rad: "ends where it starts"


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


PositionFn = Callable[[np.ndarray], Jet]

OrientationFn = Callable[[np.ndarray], tuple[Jet, np.ndarray]]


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
class ComposedTrajectory(Trajectory):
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
        rot, w, dw = so3_jet(phi, r_ref)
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


def make_trajectory(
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
    rot = so3_jet(phi, r_ref)[0]
    closed = bool(
        np.linalg.norm(pos.x[1] - pos.x[0]) < _CLOSED_TOLERANCE and turn_angle(rot[0], rot[1]) < _CLOSED_TOLERANCE
    )
    knots = np.unique(np.clip(np.concatenate([[0.0, duration], breakpoints]), 0.0, duration))
    return ComposedTrajectory(
        name=spec.name,
        duration=float(duration),
        closed=closed,
        breakpoints=tuple(float(k) for k in knots),
        position=position,
        orientation=orientation,
    )
