"""Controllers: the public interface a law implements, darc's laws, and the plugins a user adds.

* :mod:`~darc_cli.control.interface` — :class:`ControlLaw`, :class:`Step`, :class:`ControlOutput`;
* :mod:`~darc_cli.control.runner` — :class:`Controller`, a law driven on a reference;
* :mod:`~darc_cli.control.builtin` (PD, nonlinear, computed torque, DARC) and
  :mod:`~darc_cli.control.literature` (Slotine–Li, DCAL, ARC), on :mod:`~darc_cli.control.robust`
  (Eq. 7) and :mod:`~darc_cli.control.measured` (the measured-state regressor);
* :mod:`~darc_cli.control.registry` — names to laws: built-ins, entry points, ``module:Class``.

docs/controllers.md documents the interface; docs/design.md §3 the laws.
"""

from __future__ import annotations

from typing import Any

from darc_cli.control.interface import (
    CONTROL_LAYOUT,
    ControlLaw,
    ControllerError,
    ControlOutput,
    LawContext,
    NoParams,
    Step,
    control_views,
    control_width,
)
from darc_cli.control.registry import BUILTINS, ENTRY_POINT_GROUP, LawInfo, available, lookup, resolve_params
from darc_cli.control.runner import Controller, Reference
from darc_cli.robot import Robot

__all__ = [
    "BUILTINS",
    "CONTROL_LAYOUT",
    "ENTRY_POINT_GROUP",
    "ControlLaw",
    "ControlOutput",
    "Controller",
    "ControllerError",
    "LawContext",
    "LawInfo",
    "NoParams",
    "Step",
    "available",
    "build_controller",
    "control_views",
    "control_width",
    "lookup",
]


def build_controller(robot: Robot, desired: Reference, config: Any) -> Controller:
    """The controller ``config.kind`` names (a run config's ``[controller]``), on ``desired``."""
    info = lookup(config.kind)
    params = resolve_params(info, robot, dict(config.params or {}))
    return Controller(robot, desired, config, info.law, params, name=info.name)
