"""Plant engines behind one protocol (DESIGN.md §9): ``plant.engine = "pinocchio" | "mujoco"``.

:class:`~darc_cli.plants.protocol.Plant` is what the loop, the metrics and the recorders
need; :func:`build_plant` makes the engine a config names.
"""

from __future__ import annotations

import numpy as np

from darc_cli.config import RunConfig
from darc_cli.errors import DarcError
from darc_cli.plants.pinocchio import PinocchioPlant
from darc_cli.plants.protocol import Plant
from darc_cli.plants.truth import true_parameters
from darc_cli.robot import Robot

__all__ = ["PinocchioPlant", "Plant", "build_plant", "true_parameters"]


def build_plant(robot: Robot, cfg: RunConfig, q0: np.ndarray, v0: np.ndarray | None = None) -> Plant:
    """The truth plant of ``cfg.plant.engine`` at ``(q0, v0)``."""
    if cfg.plant.engine == "mujoco":
        try:  # MuJoCo is an optional extra, imported only when asked for
            from darc_cli.plants.mujoco import MujocoPlant
        except ImportError as err:
            raise DarcError(f"plant.engine = \"mujoco\" needs the mujoco package ({err})",
                            "pip install 'darc-cli[mujoco]' (or mujoco), or use --plant pinocchio") from None

        return MujocoPlant(robot, cfg, q0, v0)
    return PinocchioPlant(robot, cfg, q0, v0)
