"""Plant engines behind one protocol (docs/design.md §9): ``plant.engine = "pinocchio" | "mujoco"``.

:class:`~darc_cli.plants.protocol.Plant` is what the loop, the metrics and the recorders
need; :func:`build_plant` makes the engine a config names.
"""

from __future__ import annotations

import numpy as np

from darc_cli.config import RunConfig
from darc_cli.errors import DarcError
from darc_cli.native import available, module, status
from darc_cli.plants.pinocchio import PinocchioPlant
from darc_cli.plants.protocol import Plant
from darc_cli.plants.truth import true_parameters
from darc_cli.robot import Robot

__all__ = ["PinocchioPlant", "Plant", "build_plant", "implementation_note", "true_parameters"]


def build_plant(robot: Robot, cfg: RunConfig, q0: np.ndarray, v0: np.ndarray | None = None) -> Plant:
    """The truth plant of ``cfg.plant.engine`` at ``(q0, v0)``: for Pinocchio, the compiled step
    (:mod:`darc_cli.native`) when it is built and enabled and the scenario has no elastic joints."""
    if cfg.plant.engine == "mujoco":
        try:  # MuJoCo is an optional extra, imported only when asked for
            from darc_cli.plants.mujoco import MujocoPlant
        except ImportError as err:
            raise DarcError(f"plant.engine = \"mujoco\" needs the mujoco package ({err})",
                            "pip install 'darc-cli[mujoco]' (or mujoco), or use --plant pinocchio") from None

        return MujocoPlant(robot, cfg, q0, v0)
    native = module()
    if native is not None and not cfg.plant.elasticity.enabled:  # elastic joints: the Python step only
        from darc_cli.plants.native import NativePinocchioPlant

        return NativePinocchioPlant(native, robot, cfg, q0, v0)
    return PinocchioPlant(robot, cfg, q0, v0)


def implementation_note(plant: Plant, cfg: RunConfig) -> str:
    """Why this implementation ran, for summary.json (``plant_implementation`` says which)."""
    kind = getattr(plant, "implementation", "python")
    if kind == "native":
        return "compiled rigid RK4 step (darc_cli._native)"
    if kind == "python":
        if not available():  # not built, stale or DARC_NATIVE=0
            return status()
        if cfg.plant.elasticity.enabled:
            return "elastic joints have no compiled step: the Python plant ran"
        return "the Python reference plant (built inside darc_cli.native.python_only())"
    return f"plant.engine = {cfg.plant.engine!r}"
