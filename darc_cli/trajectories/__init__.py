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

Modules, each below the next: ``jets`` (jets and time-laws), ``so3`` (rotations), ``base``
(:class:`Samples`, :class:`Trajectory`), ``files``, ``fields`` (bounded field types),
``waypoint_csv`` (waypoint tables), ``fourier`` (the ``fourier`` kind), ``specs`` (the spec
models), ``waypoints`` and ``generators`` (the builders), ``resolution`` and ``library``
(loading specs). This package re-exports what the rest of darc uses.

Numbers in a spec are finite and bounded (lengths ≤ MAX_LENGTH, times in
[MIN_TIME, MAX_TIME], ...), so no generator can overflow. A control rate samples
a path only if every timed feature spans :data:`MIN_SAMPLES` periods
(:func:`check_resolution`); :func:`unresolved_motion` checks the samples
themselves against their derivatives (trapezoid rule) as a backstop.
"""

from darc_cli.trajectories.base import Samples, Trajectory
from darc_cli.trajectories.fields import MAX_LENGTH, MAX_TIME, MIN_TIME, RobotOverride, SpecValueError
from darc_cli.trajectories.files import trajectories_dir
from darc_cli.trajectories.fourier import FourierSpec, FourierTrajectory
from darc_cli.trajectories.generators import build_trajectory
from darc_cli.trajectories.library import (
    designed_for,
    load_trajectory_spec,
    meant_for,
    robot_override,
    robot_variant,
    shipped_trajectories,
    variant_name,
)
from darc_cli.trajectories.resolution import MIN_SAMPLES, check_resolution, unresolved_motion
from darc_cli.trajectories.specs import (
    CircleSpec,
    HelixSpec,
    LissajousSpec,
    Move,
    PointToPointSpec,
    SquareSpec,
    TrajectorySpec,
    Waypoint,
    WaypointsSpec,
    validate_trajectory_spec,
)
from darc_cli.trajectories.waypoint_csv import CSV_COLUMNS, MAX_CSV_BYTES, MIN_WAYPOINT_SPACING, QUATERNION_TOLERANCE

__all__ = [
    "CSV_COLUMNS",
    "MAX_CSV_BYTES",
    "MAX_LENGTH",
    "MAX_TIME",
    "MIN_SAMPLES",
    "MIN_TIME",
    "MIN_WAYPOINT_SPACING",
    "QUATERNION_TOLERANCE",
    "CircleSpec",
    "FourierSpec",
    "FourierTrajectory",
    "HelixSpec",
    "LissajousSpec",
    "Move",
    "PointToPointSpec",
    "RobotOverride",
    "Samples",
    "SpecValueError",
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
