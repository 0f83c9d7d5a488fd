"""Recorders: observers of the loop that turn a run into files (docs/design.md §5–§6).

Every recorder implements the same three calls; the run driver
(:mod:`darc_cli.runs`) streams blocks of the loop's trace window to each one and
always calls :meth:`Recorder.finish`, also after Ctrl-C or divergence, so every
file is finalized. Recorders only read: they never change the trace or the loop.
In a streamed run the recorders are the store: the trace is a window that the loop
reuses (row = step − ``trace.k0``), and the reference rows beside it come from its
input window (``trace.window.desired``); the whole desired path, for the 3-D views,
from :attr:`RunContext.desired_path`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:  # not at run time: a recorder module loads without the simulation stack (Pinocchio, pydantic)
    import numpy as np

    from darc_cli.config import RunConfig
    from darc_cli.loop import Trace
    from darc_cli.robot import Robot

__all__ = ["Recorder", "RunContext"]


@dataclass(frozen=True)
class RunContext:
    """What a recorder may know about a run before its first step."""

    folder: Path
    run_id: str
    config: RunConfig
    config_toml: str  # the resolved config, as written to config.toml
    robot: Robot
    #: ``desired_path(every)``: the desired EE positions ``p_d`` at steps 0, every, 2·every, … (m, 3)
    desired_path: Callable[[int], np.ndarray]
    controller: str
    parameter_names: tuple[str, ...]
    theta_min: np.ndarray
    theta_max: np.ndarray
    versions: dict[str, str]


class Recorder(Protocol):
    """One output format. Called as ``start``, ``write``…, ``finish`` (always)."""

    #: file name inside the run folder
    filename: str

    def start(self, ctx: RunContext) -> None: ...

    def write(self, trace: Trace, start: int, stop: int) -> None:
        """Control steps ``[start, stop)`` are final (rows ``start − trace.k0 …`` of the window); record them."""

    def finish(self, trace: Trace, summary: dict[str, Any]) -> None:
        """Last call: ``trace.stop_reason`` says how the run ended; flush and close."""
