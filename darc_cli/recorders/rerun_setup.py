"""What the Rerun scene is given besides the rows: plain, picklable data (docs/design.md §6).

Both sides of ``run.rrd`` build on it: :mod:`darc_cli.recorders.rerun` (the recorder and
``darc replay``, in the simulating process) fills a :class:`SceneInfo` from a run's context
or its read-back; :mod:`darc_cli.recorders.rerun_scene` (the Rerun SDK side, often in the
writer process) draws from it. Kept apart so neither imports the other's internals.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from darc_cli.robot import Robot

__all__ = ["RobotFiles", "SceneInfo", "entity_part", "slow_rows"]


@dataclass(frozen=True)
class RobotFiles:
    """What Rerun needs of a robot: its name, URDF and package folders (plain data, picklable)."""

    name: str
    urdf_path: Path
    package_dirs: tuple[Path, ...]

    @classmethod
    def of(cls, robot: Robot) -> RobotFiles:
        return cls(robot.name, Path(robot.urdf_path), tuple(Path(p) for p in robot.package_dirs))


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


@cache
def entity_part(name: str) -> str:
    """A parameter or joint name as one entity-path part."""
    return "".join(c if c.isalnum() or c in "_-" else "_" for c in name)


def slow_rows(rows_done: int, n: int, slow_every: int) -> np.ndarray:
    """Which of the next ``n`` rows (after ``rows_done``) carry the thinned signals."""
    return np.flatnonzero((rows_done + np.arange(n)) % slow_every == 0)
