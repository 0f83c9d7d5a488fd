"""``simulate(config) → SimulationResult``: the stages of DESIGN.md §5 wired in order.

RunConfig → Robot → Reference (q_d, Y_d, F_nom,d) → Controller ⇄ Plant → Loop → metrics.
This is the Python API for notebooks; ``darc simulate`` adds the run folder.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from darc_cli.config import RunConfig, resolve_config
from darc_cli.controllers import Controller, build_controller
from darc_cli.loop import Trace, run_loop
from darc_cli.metrics import Metrics, compute_metrics
from darc_cli.plants import Plant, build_plant, true_parameters
from darc_cli.plants.truth import Sensing
from darc_cli.reference import (
    WHOLE_MAX_BYTES,
    DesiredTrajectory,
    HeldReference,
    ReferenceStream,
    reference_stream,
)
from darc_cli.robot import Robot, check_start
from darc_cli.window import InputWindow

__all__ = ["Prepared", "SimulationResult", "prepare", "simulate"]


@dataclass
class SimulationResult:
    """A finished (or stopped) run: its resolved config, reference, trace and metrics."""

    config: RunConfig
    robot: Robot
    desired: DesiredTrajectory
    trace: Trace
    metrics: Metrics
    wall_time: float  # s, the closed loop only

    @property
    def completed(self) -> bool:
        return self.trace.completed

    def arrays(self) -> dict[str, np.ndarray]:
        """Trace arrays (trimmed to the steps run) for pandas/NumPy use."""
        return self.trace.arrays()


def _as_config(config: RunConfig | dict[str, Any] | str | Path | None) -> tuple[RunConfig, Robot]:
    """Resolve any form of config; resolving a resolved config changes nothing (its values are explicit)."""
    if isinstance(config, RunConfig):
        return resolve_config(None, config.model_dump(exclude_none=True))
    if isinstance(config, str | Path):
        return resolve_config(config)
    return resolve_config(None, config or {})


@dataclass
class Prepared:
    """Every stage built and checked, ready to run, any number of times: :func:`simulate` starts
    each run with :meth:`reset`, so a second run gives the same bits as the first.

    The truth a run starts from is public: :attr:`q0`, :attr:`v0` (the plant's initial state),
    :attr:`wrench` (the EE wrench ``d`` per control step), :attr:`sensing` (the sensor model),
    :attr:`tau_max` and :attr:`saturation` (the actuator limits).

    Per-step inputs are read by window, :meth:`inputs` (issue 15): a reference of up to
    :data:`~darc_cli.reference.WHOLE_MAX_BYTES` is held whole, a larger one streams block by block
    (:class:`~darc_cli.reference.ReferenceStream`), and the plant's truth profiles come by window
    (:class:`~darc_cli.plants.truth.Truth`), so a prepared run of any length holds a bounded amount of
    memory. :attr:`desired`, :attr:`theta_true` and :attr:`wrench` are the whole arrays, materialized
    on first access (with the memory check of a reference held whole).
    """

    config: RunConfig
    robot: Robot
    reference: ReferenceStream | HeldReference
    controller: Controller
    plant: Plant

    @property
    def desired(self) -> DesiredTrajectory:
        """The whole reference, materialized on first access."""
        return self.reference.whole()

    @property
    def theta_true(self) -> np.ndarray:
        """(steps, p) the plant's value of the adapted parameters at every step, materialized on first access."""
        whole = self.__dict__.get("_theta_true")
        if whole is None:
            whole = self._theta_rows(0, self.config.steps())
            self.__dict__["_theta_true"] = whole
        return whole  # type: ignore[no-any-return]

    def _theta_rows(self, k0: int, k1: int) -> np.ndarray:
        truth = getattr(self.plant, "truth", None)
        if truth is None:  # a plant without windows: the whole profile, sliced
            return true_parameters(self.robot, self.config, self.parameter_names, self.config.steps())[k0:k1]
        return truth.theta_rows(self.robot, self.parameter_names, k0, k1)  # type: ignore[no-any-return]

    @property
    def parameter_names(self) -> tuple[str, ...]:
        return self.controller.parameter_names

    @property
    def q0(self) -> np.ndarray:
        """(6,) the plant's joint positions at t = 0 (rad): ``q_d(0) + plant.initial_offset``."""
        return self.plant.q0  # type: ignore[attr-defined, no-any-return]

    @property
    def v0(self) -> np.ndarray:
        """(6,) the plant's joint velocities at t = 0 (rad/s)."""
        return self.plant.v0  # type: ignore[attr-defined, no-any-return]

    @property
    def wrench(self) -> np.ndarray:
        """(steps, 6) the scenario's EE wrench ``d`` of Eq. 1 at each control step (N, N·m, world frame)."""
        return self.plant.d

    @property
    def sensing(self) -> Sensing:
        """The scenario's sensor model: encoder resolution, velocity noise (drawn), velocity estimator."""
        return self.plant.sensing  # type: ignore[attr-defined, no-any-return]

    @property
    def tau_max(self) -> np.ndarray:
        """(6,) the actuator limits (N·m) the plant saturates at when :attr:`saturation` is on."""
        return self.plant.tau_max  # type: ignore[attr-defined, no-any-return]

    @property
    def saturation(self) -> bool:
        return bool(self.plant.saturation)  # type: ignore[attr-defined]

    def inputs(self, k0: int, k1: int) -> InputWindow:
        """The run's per-step inputs for control steps ``[k0, k1)`` (clipped to the run), in order of
        increasing ``k0``: what the loop, the recorders and the metrics read window by window.

        Streamed: nothing whole is touched (any order is correct; in order each block of the reference
        and each truth window is computed once). Raises :class:`~darc_cli.reference.ReferenceInfeasible`
        where a streamed reference turns infeasible (``stop_reason = "reference infeasible: …"``)."""
        k0, k1 = max(0, k0), min(k1, self.config.steps())
        k1 = max(k0, k1)
        truth = getattr(self.plant, "truth", None)
        d = self.wrench[k0:k1] if truth is None else truth.d_window_rows(k0, k1)
        return InputWindow(k0, self.reference.rows(k0, k1), self._theta_rows(k0, k1), d)

    def desired_path(self, every: int = 1) -> np.ndarray:
        """(m, 3) the desired EE positions ``p_d`` at steps ``0, every, 2·every, …`` (what a 3-D view
        draws as the path), from the task-space samples alone (no IK, nothing whole)."""
        return self.reference.path(every)

    def reset(self) -> None:
        """Plant state, actuator and sensor memories, and controller state (θ̂) back to t = 0; every
        random draw is made once, up front, so nothing else carries over between runs."""
        self.plant.reset()
        self.controller.reset()


def prepare(config: RunConfig | dict[str, Any] | str | Path | None = None, robot: Robot | None = None) -> Prepared:
    """Resolve the config and build every stage, ready to run (the feasibility check happens here).

    ``config, robot`` as :func:`~darc_cli.config.resolve_config` returned them are used as they are.
    """
    cfg, robot = (config, robot) if isinstance(config, RunConfig) and robot is not None else _as_config(config)
    reference = reference_stream(robot, cfg.trajectory, cfg.rate, cfg.duration or 0.0, cfg.controller.parameters)
    if isinstance(reference, ReferenceStream) and reference.nbytes <= WHOLE_MAX_BYTES:
        # small: held whole, computed (and refused if infeasible anywhere) up front, shared in memory
        reference = HeldReference(reference.whole())
    # the controller holds the first block: a path infeasible at its start is refused here
    controller = build_controller(robot, reference, cfg.controller)
    q_d0 = reference.block_at(0).rows.q_d[0]
    check_start(robot, q_d0, np.array(cfg.plant.initial_offset))  # before any folder is made
    plant = build_plant(robot, cfg, q0=q_d0 + np.array(cfg.plant.initial_offset))
    return Prepared(cfg, robot, reference, controller, plant)


def simulate(
    config: RunConfig | dict[str, Any] | str | Path | Prepared | None = None,
    *,
    observer: Callable[[Trace, int], None] | None = None,
    block: int = 1000,
) -> SimulationResult:
    """Run one closed-loop experiment.

    ``config`` is a :class:`RunConfig`, a dict of overrides (``{"controller": {"kind": "pd"}}``),
    a path to a config TOML, or an already :func:`prepare`-d run; missing values come from the
    scenario and robot.
    """
    prep = config if isinstance(config, Prepared) else prepare(config)
    cfg, robot, desired, controller, plant = prep.config, prep.robot, prep.desired, prep.controller, prep.plant
    theta_true = prep.theta_true
    prep.reset()  # a Prepared may be run again: each run starts from t = 0
    start = time.perf_counter()
    trace = run_loop(
        controller,
        plant,
        cfg.steps(),
        cfg.rate,
        theta_true,
        max_position_error=cfg.stop.max_position_error,
        max_rotation_error=cfg.stop.max_rotation_error,
        observer=observer,
        block=block,
    )
    wall = time.perf_counter() - start
    trace = trace.trimmed()
    return SimulationResult(cfg, robot, desired, trace, compute_metrics(robot, trace, desired), wall)
