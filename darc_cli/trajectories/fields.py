"""The bounded field types every trajectory spec is built from, and the fields every spec has.

Numbers in a spec are finite and bounded (lengths ≤ MAX_LENGTH, times in [MIN_TIME, MAX_TIME],
...), so no generator can overflow. A problem a type cannot say is a :class:`SpecValueError`,
which names its field; the spec loader turns it into one line for the user.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, BeforeValidator, ConfigDict, Field

from darc_cli.trajectories.so3 import direction

__all__ = [
    "MAX_ANGLE",
    "MAX_COUNT",
    "MAX_LENGTH",
    "MAX_SCALE",
    "MAX_TIME",
    "MAX_TURN",
    "MIN_TIME",
    "TOO_FAR",
    "Angle",
    "AngleVec3",
    "Count",
    "Frequency",
    "FrequencyVec3",
    "Length",
    "LengthVec3",
    "NonNegativeAngle",
    "NonNegativeAngleVec3",
    "NonNegativeLength",
    "NonNegativeLengthVec3",
    "NonNegativeNum",
    "Num",
    "Plane",
    "PositiveLength",
    "PositiveNum",
    "Quaternion",
    "RestTime",
    "RobotOverride",
    "SpecBase",
    "SpecValueError",
    "StrictModel",
    "Time",
    "Vec3",
    "at_most",
    "total_time",
]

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

MAX_SCALE = 1e3
"""Largest per-robot scale."""

MAX_TURN = math.radians(179.0)  # log3 is ambiguous at π: refuse turns near it


class SpecValueError(ValueError):
    """A spec value that is wrong in a way a type cannot say; names its field."""

    def __init__(self, field: str, text: str) -> None:
        super().__init__(text)
        self.field = field


def _vector_of(n: int) -> Callable[[Any], Any]:
    """Before-validator: a list of exactly n entries (element types checked after)."""

    def check(value: Any) -> Any:
        if not isinstance(value, list | tuple) or len(value) != n:
            raise SpecValueError("", f"must be a list of {n} numbers (got {value!r})")
        return value

    return check


def _check_plane(value: Any) -> Any:
    """Before-validator for a plane: a name or a non-zero normal vector."""
    if isinstance(value, str):
        if value not in ("xy", "xz", "yz"):
            raise SpecValueError("", f"must be 'xy', 'xz', 'yz' or a normal vector [nx, ny, nz] (got {value!r})")
        return value
    _vector_of(3)(value)
    numbers = all(isinstance(x, int | float) and not isinstance(x, bool) for x in value)
    if numbers and all(math.isfinite(x) for x in value) and direction(value) is None:
        raise SpecValueError("", f"normal vector must be non-zero (got {value!r})")
    return value


def at_most(limit: float, unit: str, why: str) -> Callable[[float], float]:
    """After-validator: |value| ≤ limit (bigger values are typos that overflow the maths)."""

    u = f" {unit}" if unit else ""

    def check(value: float) -> float:
        if abs(value) > limit:
            size = " in magnitude" if value < 0 else ""
            raise SpecValueError("", f"is {value:g}{u}; must be at most {limit:g}{u}{size} ({why})")
        return value

    return check


def _positive_time(value: float) -> float:
    """After-validator: a positive time on the nanosecond clock, no longer than MAX_TIME."""
    if value < MIN_TIME:
        raise SpecValueError("", f"is {value:g} s; must be at least {MIN_TIME:g} s (the clock ticks in nanoseconds)")
    return at_most(MAX_TIME, "s", "about 11.6 days")(value)


def _rest_time(value: float) -> float:
    """After-validator: 0, or a positive time (see _positive_time)."""
    return value if value == 0.0 else _positive_time(value)


TOO_FAR = "no robot reaches that far"

Num = Annotated[float, Field(strict=True, allow_inf_nan=False)]

PositiveNum = Annotated[float, Field(strict=True, gt=0, allow_inf_nan=False)]

NonNegativeNum = Annotated[float, Field(strict=True, ge=0, allow_inf_nan=False)]

Length = Annotated[Num, AfterValidator(at_most(MAX_LENGTH, "m", TOO_FAR))]

PositiveLength = Annotated[PositiveNum, AfterValidator(at_most(MAX_LENGTH, "m", TOO_FAR))]

NonNegativeLength = Annotated[NonNegativeNum, AfterValidator(at_most(MAX_LENGTH, "m", TOO_FAR))]

Angle = Annotated[Num, AfterValidator(at_most(MAX_ANGLE, "rad", "about 160 turns"))]

NonNegativeAngle = Annotated[NonNegativeNum, AfterValidator(at_most(MAX_ANGLE, "rad", "about 160 turns"))]

Time = Annotated[PositiveNum, AfterValidator(_positive_time)]

RestTime = Annotated[NonNegativeNum, AfterValidator(_rest_time)]

Frequency = Annotated[NonNegativeNum, AfterValidator(at_most(1.0 / MIN_TIME, "Hz", "a period of 1 ns"))]

Count = Annotated[PositiveNum, AfterValidator(at_most(MAX_COUNT, "", "a million"))]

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


def total_time(value: float) -> None:
    """A derived total duration (turns × period, laps × period, the sum of moves) must fit MAX_TIME."""
    if value > MAX_TIME:
        raise SpecValueError(
            "", f"the path lasts {value:g} s in total; must be at most {MAX_TIME:g} s (about 11.6 days)"
        )


class StrictModel(BaseModel):
    """Strict spec model: unknown fields are errors (typos must not pass silently)."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class RobotOverride(StrictModel):
    """Per-robot tuning of a path: ``[robots.<robot name>]`` in the spec."""

    scale: Annotated[PositiveNum, AfterValidator(at_most(MAX_SCALE, "", "a scale"))] = 1.0
    """Geometric scale of every position offset (times are kept)."""
    skip: str | None = None
    """If set, the reason this path is not meant for that robot."""


class SpecBase(StrictModel):
    """Fields every trajectory spec has."""

    name: Annotated[str, Field(min_length=1)]
    description: str = ""
    robots: dict[str, RobotOverride] = Field(default_factory=dict)
