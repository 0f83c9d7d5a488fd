"""``kind = "waypoints"``: quintic splines through timed poses, from inline points or a CSV.

The table is checked by :mod:`darc_cli.trajectories.waypoint_csv`; here it gets home at
t = 0 and unwrapped log coordinates, and becomes a rest-to-rest C⁴ spline (docs/design.md §2).
"""

from __future__ import annotations

from functools import partial
from pathlib import Path

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.trajectories.base import Trajectory, make_trajectory
from darc_cli.trajectories.jets import Jet
from darc_cli.trajectories.so3 import quat_to_rotvec, unwrap_rotvecs
from darc_cli.trajectories.specs import WaypointsSpec, points_table
from darc_cli.trajectories.waypoint_csv import read_waypoint_csv

__all__ = [
    "build_waypoints",
]


def _waypoint_table(spec: WaypointsSpec) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, position offsets, unwrapped rotation vectors) with home at t = 0."""
    if spec.points is not None:
        t, pos, quat = points_table(spec.points)
    else:
        t, pos, quat, _ = read_waypoint_csv(Path(spec.file))  # type: ignore[arg-type]
    rotvec = quat_to_rotvec(quat)
    if t[0] > 0.0:  # the path starts at home, at rest (package docstring)
        t = np.concatenate([[0.0], t])
        pos = np.vstack([np.zeros(3), pos])
        rotvec = np.vstack([np.zeros(3), rotvec])
    else:
        pos[0], rotvec[0] = 0.0, 0.0  # home within HOME_TOLERANCE: make it exact
    return t, pos, unwrap_rotvecs(rotvec)


def _spline_jet(t: np.ndarray, *, splines: tuple, offset: np.ndarray) -> Jet:
    """offset + spline(t) with its first two derivatives."""
    return Jet(offset + splines[0](t), splines[1](t), splines[2](t))


def _spline_orientation(t: np.ndarray, *, splines: tuple, r0: np.ndarray) -> tuple[Jet, np.ndarray]:
    """φ = spline(t) (world log coordinates relative to home), R = exp(φ) R0."""
    return _spline_jet(t, splines=splines, offset=np.zeros(3)), r0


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


def build_waypoints(spec: WaypointsSpec, p0: np.ndarray, r0: np.ndarray, scale: float) -> Trajectory:
    """Waypoints: quintic splines through positions and unwrapped log coordinates.

    C²: the splines are C⁴ with zero first and second derivatives at both ends
    (rest at start and end). Orientation is R = exp(φ(t)) R0 with φ the spline of
    the world-frame rotation vectors relative to home, unwrapped so that
    consecutive ones are nearest; ω and ω̇ follow analytically (so3_jet). This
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
    return make_trajectory(spec, position, orientation, float(t[-1]), t)
