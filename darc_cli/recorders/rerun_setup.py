"""What the Rerun scene is given besides the rows: plain, picklable data (docs/design.md §6).

Both sides of ``run.rrd`` build on it: :mod:`darc_cli.recorders.rerun` (the recorder and
``darc replay``, in the simulating process) fills a :class:`SceneInfo` from a run's context
or its read-back; :mod:`darc_cli.recorders.rerun_scene` (the Rerun SDK side, often in the
writer process) draws from it. Kept apart so neither imports the other's internals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from darc_cli.robot import Robot

__all__ = ["BOUNDED", "FOV_Y", "MIN_ASPECT", "Eye", "RobotFiles", "SceneInfo", "certificate_log10", "certificate_ratio",
           "entity_part", "framing_eye", "slow_rows"]

#: Controllers whose V_s has the §3-A bound (run.rrd draws the bound and V_s / bound for these only)
BOUNDED = ("darc", "nonlinear")
#: Rerun's default vertical field of view of a 3-D view's eye (``Eye::DEFAULT_FOV_Y``, 55°)
FOV_Y = math.radians(55.0)
#: The narrowest width / height the 3-D view is framed for: it takes 2/5 of the viewer's width beside the
#: plots and the side panels, ≈ 0.7 on a 1920 × 1080 screen
MIN_ASPECT = 0.6


@dataclass(frozen=True)
class RobotFiles:
    """What Rerun needs of a robot: its name, URDF and package folders (plain data, picklable)."""

    name: str
    urdf_path: Path
    package_dirs: tuple[Path, ...]

    @classmethod
    def of(cls, robot: Robot) -> RobotFiles:
        return cls(robot.name, Path(robot.urdf_path), tuple(Path(p) for p in robot.package_dirs))


@dataclass(frozen=True)
class Eye:
    """Where the 3-D view's eye starts: its position, the point it looks at (and orbits), its up axis."""

    position: tuple[float, float, float]
    look_target: tuple[float, float, float]
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


@dataclass
class SceneInfo:
    """What the scene needs besides the rows; built from a RunContext or from a RunData (plain data)."""

    robot: RobotFiles
    run_id: str
    controller: str
    joint_names: tuple[str, ...]
    tau_max: np.ndarray
    parameter_names: tuple[str, ...]
    theta_min: np.ndarray
    theta_max: np.ndarray
    K: np.ndarray
    epsilon: float
    properties: dict[str, str]
    config_toml: str
    slow_every: int = 10
    eye: Eye | None = None  # None: Rerun's own (the scene bounds', which the URDF's meshes dominate)
    #: (m, 3) the desired EE path of the whole run, thinned (drawn once, static); None: not drawn
    desired_path: np.ndarray | None = None


def framing_eye(points: np.ndarray, margin: float, toward: np.ndarray, *, elevation: float = math.radians(25.0),
                fov_y: float = FOV_Y, aspect: float = MIN_ASPECT) -> Eye:
    """The nearest orbit eye whose view holds a ball of radius ``margin`` (m) around every point of ``points``.

    It looks at the centre ``c`` of their bounding box from ``toward``'s horizontal direction raised
    by ``elevation`` (unit ``b``, up +z, the robot's base frame), from ``c + d b``: a point at
    ``(x, y)`` across the view and ``z`` along ``b`` from ``c`` keeps its ball inside the frustum's
    side planes (half-angles ``α_y = fov_y / 2``, ``tan α_x = aspect · tan α_y``) while
    ``d ≥ z + |x| / tan α_x + margin / sin α_x`` and likewise in ``y``; ``d`` is the largest of these.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 3)
    centre = 0.5 * (pts.min(axis=0) + pts.max(axis=0))
    horizontal = np.array([toward[0], toward[1], 0.0], dtype=float)
    norm = float(np.linalg.norm(horizontal))
    horizontal = horizontal / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
    back = math.cos(elevation) * horizontal + np.array([0.0, 0.0, math.sin(elevation)])
    right = np.cross(np.array([0.0, 0.0, 1.0]), back)
    right /= np.linalg.norm(right)
    upward = np.cross(back, right)
    v = pts - centre
    needed = v @ back
    for axis, tan_half in ((right, aspect * math.tan(0.5 * fov_y)), (upward, math.tan(0.5 * fov_y))):
        sin_half = tan_half / math.sqrt(1.0 + tan_half * tan_half)
        needed = np.maximum(needed, v @ back + np.abs(v @ axis) / tan_half + margin / sin_half)
    position = centre + float(np.max(needed)) * back
    return Eye(tuple(float(x) for x in position), tuple(float(x) for x in centre))  # type: ignore[arg-type]


def certificate_ratio(V: np.ndarray, bound: np.ndarray) -> np.ndarray:
    """``V_s / bound``: the §3-A certificate holds while it is ≤ 1.

    NaN where the bound is not positive or either side is not finite. At the first sample the
    bound *is* ``V_s(0)`` (often 0, from a start on the reference): the ratio there is 1 or 0 / 0
    whatever the run does, so run.rrd leaves that sample out.
    """
    V, bound = np.asarray(V, dtype=float), np.asarray(bound, dtype=float)
    ok = np.isfinite(V) & np.isfinite(bound) & (bound > 0.0)
    out = np.full(V.shape, np.nan)
    np.divide(V, bound, out=out, where=ok)
    return out


def certificate_log10(V: np.ndarray, bound: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``log₁₀ V_s`` and ``log₁₀ bound``: V_s ≪ bound on a run that tracks well, so only their logarithms
    share a readable plot (Rerun's axes have no log scale). NaN where a side is not positive or not
    finite (V_s = 0 on a start on the reference): run.rrd leaves those samples out.
    """
    out = []
    for x in (np.asarray(V, dtype=float), np.asarray(bound, dtype=float)):
        y = np.full(x.shape, np.nan)
        np.log10(x, out=y, where=np.isfinite(x) & (x > 0.0))
        out.append(y)
    return out[0], out[1]


@cache
def entity_part(name: str) -> str:
    """A parameter or joint name as one entity-path part."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)


def slow_rows(rows_done: int, n: int, slow_every: int) -> np.ndarray:
    """Which of the next ``n`` rows (after ``rows_done``) carry the thinned signals."""
    return np.flatnonzero((rows_done + np.arange(n)) % slow_every == 0)
