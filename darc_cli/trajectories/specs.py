"""The trajectory spec models (one per ``kind``), validated with pydantic, and their one-line errors.

A spec is a TOML table (``trajectories/*.toml``); :data:`TrajectorySpec` is the union the field
``kind`` selects from, and :func:`validate_trajectory_spec` turns any problem into one
``DarcError`` line naming the field and what it must be.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pinocchio as pin
from pydantic import AfterValidator, Field, TypeAdapter, ValidationError, model_validator

from darc_cli.errors import DarcError
from darc_cli.schema import check_depth
from darc_cli.trajectories.fields import (
    MAX_COUNT,
    MAX_TIME,
    MAX_TURN,
    AngleVec3,
    Count,
    FrequencyVec3,
    Length,
    LengthVec3,
    NonNegativeAngleVec3,
    NonNegativeLengthVec3,
    NonNegativeNum,
    Plane,
    PositiveLength,
    Quaternion,
    RestTime,
    SpecBase,
    SpecValueError,
    StrictModel,
    Time,
    Vec3,
    at_most,
    total_time,
)
from darc_cli.trajectories.fourier import FourierSpec
from darc_cli.trajectories.so3 import direction, plane_basis, rotation_offset, turn_angle
from darc_cli.trajectories.waypoint_csv import MAX_WAYPOINTS, check_waypoints, read_waypoint_csv

__all__ = [
    "CircleSpec",
    "HelixSpec",
    "LissajousSpec",
    "Move",
    "PointToPointSpec",
    "SquareSpec",
    "TrajectorySpec",
    "Waypoint",
    "WaypointsSpec",
    "points_table",
    "validate_trajectory_spec",
]


class _ArcSpec(SpecBase):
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
            raise SpecValueError(
                "ramp",
                f"must be <= turns * period = {self.turns * self.period:g} s (got {self.ramp:g})",
            )
        total_time(self.turns * self.period + self.ramp)
        if self.center_direction is not None:
            n = plane_basis(self.plane)[2]
            d = direction(self.center_direction)
            if d is None or np.linalg.norm(d - (d @ n) * n) < 1e-9:
                raise SpecValueError(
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


class LissajousSpec(SpecBase):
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
            raise SpecValueError("ramp", f"must be <= duration / 2 = {self.duration / 2:g} s (got {self.ramp:g})")
        return self


class SquareSpec(SpecBase):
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
            raise SpecValueError(
                "blend",
                f"must be <= period / 4 = {self.period / 4:g} s (got {self.blend:g})",
            )
        total_time(self.laps * self.period)
        return self


class Move(StrictModel):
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
            raise SpecValueError("rotvec", "and 'rpy' are exclusive: give one of them")
        return self

    def rotation(self) -> np.ndarray:
        """The target's rotation offset from home (world frame)."""
        return rotation_offset(self.rotvec, self.rpy)


class PointToPointSpec(SpecBase):
    """``kind = "point-to-point"``: rest-to-rest minimum-jerk moves from home through poses."""

    kind: Literal["point-to-point"] = "point-to-point"
    moves: Annotated[list[Move], Field(min_length=1)]

    @model_validator(mode="after")
    def _check_turns(self) -> PointToPointSpec:
        """Each move must turn < 179°, where the rotation's log is unambiguous; the path fits MAX_TIME."""
        total_time(math.fsum(m.duration + m.dwell for m in self.moves))
        previous = np.eye(3)
        for i, move in enumerate(self.moves):
            angle = turn_angle(previous, move.rotation())
            if angle > MAX_TURN:
                raise SpecValueError(
                    f"moves[{i}]",
                    f"turns {math.degrees(angle):.1f} deg from the previous pose; must be < 179 deg (split the move)",
                )
            previous = move.rotation()
        return self


class Waypoint(StrictModel):
    """A timed pose, offsets from home (world axes): ``[[points]]`` in a waypoints spec."""

    t: Annotated[NonNegativeNum, AfterValidator(at_most(MAX_TIME, "s", "about 11.6 days"))]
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
            raise SpecValueError("quat", "and 'rotvec' are exclusive: give one of them")
        return self


class WaypointsSpec(SpecBase):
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
            raise SpecValueError("points", "or 'file' is required: give one of them")
        if self.file is not None and self.points is not None:
            raise SpecValueError("points", "and 'file' are exclusive: give one of them")
        if self.points is not None:
            check_waypoints(*points_table(self.points), label=lambda i: f"points[{i}]")
        else:
            read_waypoint_csv(Path(self.file))  # type: ignore[arg-type]
        return self


TrajectorySpec = Annotated[
    CircleSpec | HelixSpec | LissajousSpec | SquareSpec | PointToPointSpec | WaypointsSpec | FourierSpec,
    Field(discriminator="kind"),
]
"""Any trajectory spec; the TOML field ``kind`` selects the model."""

_SPEC_ADAPTER: TypeAdapter[Any] = TypeAdapter(TrajectorySpec)

_MODELS: dict[str, type[SpecBase]] = {
    "circle": CircleSpec,
    "helix": HelixSpec,
    "lissajous": LissajousSpec,
    "square": SquareSpec,
    "point-to-point": PointToPointSpec,
    "waypoints": WaypointsSpec,
    "fourier": FourierSpec,
}

_KINDS = tuple(_MODELS)


def points_table(points: list[Waypoint]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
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
    if isinstance(exc, SpecValueError):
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
