"""``simulate(config) → SimulationResult``: the stages of docs/design.md §5 wired in order.

RunConfig → Robot → Reference (q_d, Y_d, F_nom,d) → Controller ⇄ Plant → Loop → metrics.
This is the Python API for notebooks; ``darc simulate`` adds the run folder.

``simulate(config)`` keeps the whole trace (``keep_trace=True``: what a notebook plots; the
memory it needs is checked, and named, before the run). ``keep_trace=False`` streams: the
loop reuses a bounded trace window, the metrics are accumulated online, and a run of any
length holds the same memory; the result then has the metrics, the stop reason
and the final state, and the recorders of :func:`darc_cli.runs.record_run` are the store.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from darc_cli.config import RunConfig, resolve_config
from darc_cli.control import Controller, build_controller
from darc_cli.errors import DarcError
from darc_cli.loop import Trace, run_loop
from darc_cli.metrics import Metrics, compute_metrics
from darc_cli.metrics_online import MetricsAccumulator
from darc_cli.plants import Plant, build_plant, true_parameters
from darc_cli.plants.host import HostTruth, host_truth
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

__all__ = ["WINDOW", "Prepared", "SimulationResult", "kept_trace_bytes", "prepare", "simulate"]

#: Rows of the trace window a streamed run reuses (a multiple of the observers' 1000-step block).
WINDOW = 1000


@dataclass
class SimulationResult:
    """A finished (or stopped) run: its resolved config, metrics, how it stopped and its final state;
    and, when it was kept (``simulate(keep_trace=True)``), its whole trace and reference.

    A streamed run's (``keep_trace=False``) :attr:`trace`, :attr:`desired` and :meth:`arrays` raise
    a :class:`DarcError` that names the fix; :func:`darc_cli.runs.record_run`'s result reads the
    arrays back from the run folder's run.mcap.
    """

    config: RunConfig
    robot: Robot
    kept_trace: Trace | None
    metrics: Metrics
    wall_time: float  # s, the closed loop only
    stop_reason: str = "completed"
    steps_done: int = 0
    q_final: np.ndarray = field(default_factory=lambda: np.zeros(0))  # (6,) true state after the last step
    v_final: np.ndarray = field(default_factory=lambda: np.zeros(0))
    theta_hat_final: np.ndarray = field(default_factory=lambda: np.zeros(0))  # θ̂ used at the last step
    kept_desired: DesiredTrajectory | None = None
    #: where the run's arrays can be read back from (a run folder's run.mcap), for a streamed run
    source: Path | None = None

    @property
    def completed(self) -> bool:
        return self.stop_reason == "completed"

    @property
    def trace(self) -> Trace:
        """The whole trace (``keep_trace=True`` only)."""
        if self.kept_trace is None:
            raise DarcError("this run was streamed (keep_trace=False): its trace was not kept in memory",
                            self._fix())
        return self.kept_trace

    @property
    def desired(self) -> DesiredTrajectory:
        """The whole reference of the run (``keep_trace=True`` only)."""
        if self.kept_desired is None:
            raise DarcError("this run was streamed (keep_trace=False): its reference was not kept in memory",
                            self._fix())
        return self.kept_desired

    def _fix(self) -> str:
        return ("run it with simulate(config, keep_trace=True), or record it with record_run and read "
                "its run.mcap (darc_cli.recorders.mcap_reader.read_mcap)")

    def arrays(self) -> dict[str, np.ndarray]:
        """Trace arrays (trimmed to the steps run) for pandas/NumPy use; a streamed run's from its run.mcap."""
        if self.kept_trace is not None:
            return self.kept_trace.arrays()
        if self.source is not None and self.source.is_file():
            from darc_cli.recorders.mcap_reader import read_mcap

            run = read_mcap(self.source, salvage=True)
            if run.decimate != 1:
                raise DarcError(f"{self.source} holds every {run.decimate}th step only, not the whole trace",
                                "record with decimate=1, or run with simulate(config, keep_trace=True)")
            from darc_cli.recorders.rows import TRACE_FIELDS

            return {name: run.arrays[name] for name in TRACE_FIELDS}
        raise DarcError("this run was streamed (keep_trace=False) and has no run.mcap to read its arrays from",
                        self._fix())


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

    The truth a run starts from is public: :attr:`truth` gives every number a host plant needs
    (payload in stated frames and orders, friction, armature, the EE wrench's sign and point,
    sensing, actuators and delays), whatever the controller adapts (docs/plants.md, "The truth a
    host plant needs"); :attr:`q0`, :attr:`v0` (the plant's initial state), :attr:`wrench` (the EE
    wrench ``d`` per control step), :attr:`sensing` (the sensor model), :attr:`tau_max` and
    :attr:`saturation` (the actuator limits) are parts of it kept for their users.

    Per-step inputs are read by window, :meth:`inputs`: a reference of up to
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
    def truth(self) -> HostTruth:
        """Every number of the truth plant, as plain data (:class:`~darc_cli.plants.host.HostTruth`)."""
        got = self.__dict__.get("_host_truth")
        if got is None:
            got = self.__dict__["_host_truth"] = host_truth(self.robot, self.config, self.plant)
        return got  # type: ignore[no-any-return]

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


def kept_trace_bytes(cfg: RunConfig) -> int:
    """Bytes a kept run holds whole (``keep_trace=True``): its trace and, with it, its reference."""
    from darc_cli.reference import BYTES_PER_SAMPLE, BYTES_PER_THETA

    n_theta = len(cfg.controller.theta_min or ())
    probe = Trace.allocate(1, n_theta)
    per_step = sum(getattr(probe, f).nbytes for f in ("t", "p", "R", "saturated", "theta_true", "q", "v", "q_meas",
                                                      "v_meas", "tau", "d"))
    per_step += 0 if probe.control is None else probe.control.nbytes
    return int(cfg.steps() * (per_step + BYTES_PER_SAMPLE + BYTES_PER_THETA * n_theta))


def _check_kept_memory(cfg: RunConfig) -> None:
    """Refuse, before the run, a kept trace that would not fit in half of this machine's memory."""
    need = kept_trace_bytes(cfg)
    try:
        have = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return
    if need > 0.5 * have:
        raise DarcError(
            f"keeping the whole trace of a {cfg.duration:g} s run at {cfg.rate:g} Hz needs ≈ {need / 2**20:,.0f} MB, "
            f"more than half of this machine's {have / 2**30:.0f} GiB",
            "stream it (simulate(config, keep_trace=False), or record_run: the recorders keep the run) "
            "or shorten the run")


def simulate(
    config: RunConfig | dict[str, Any] | str | Path | Prepared | None = None,
    *,
    observer: Callable[[Trace, int], None] | None = None,
    block: int = 1000,
    keep_trace: bool = True,
    window: int = WINDOW,
    guard: Callable[[], AbstractContextManager[object]] | None = None,
    scratch_dir: Path | None = None,
) -> SimulationResult:
    """Run one closed-loop experiment.

    ``config`` is a :class:`RunConfig`, a dict of overrides (``{"controller": {"kind": "pd"}}``),
    a path to a config TOML, or an already :func:`prepare`-d run; missing values come from the
    scenario and robot. ``keep_trace=True`` keeps the whole trace (refused before the run, naming
    the memory it needs, if it would not fit); ``keep_trace=False`` streams through a trace of
    ``window`` rows (``observer`` sees each block of it; row ``i`` is step ``trace.k0 + i``) and
    computes the metrics online (:class:`~darc_cli.metrics_online.MetricsAccumulator`, its scratch
    file in ``scratch_dir``, default the system's temporary folder), bit-identical to the kept run's.
    ``guard`` wraps each hand-over of a window to the metrics (see :func:`~darc_cli.loop.run_loop`).
    """
    prep = config if isinstance(config, Prepared) else prepare(config)
    cfg, robot, controller, plant = prep.config, prep.robot, prep.controller, prep.plant
    if keep_trace:
        _check_kept_memory(cfg)
    prep.reset()  # a Prepared may be run again: each run starts from t = 0
    accumulator = None if keep_trace else MetricsAccumulator(
        robot, controller.parameter_names, controller.theta_min, controller.theta_max, rate=cfg.rate,
        steps=cfg.steps(), ideal_sensing=plant.ideal_sensing, adapting=getattr(controller, "adapting", False),
        scratch_dir=scratch_dir)
    with accumulator if accumulator is not None else nullcontext():  # its scratch file is released either way
        return _run(prep, accumulator, observer, block, None if keep_trace else window, guard)


def _run(prep: Prepared, accumulator: MetricsAccumulator | None, observer: Callable[[Trace, int], None] | None,
         block: int, window: int | None, guard: Callable[[], AbstractContextManager[object]] | None
         ) -> SimulationResult:
    cfg, robot, controller, plant = prep.config, prep.robot, prep.controller, prep.plant
    start = time.perf_counter()
    trace = run_loop(
        controller,
        plant,
        cfg.steps(),
        cfg.rate,
        prep.inputs,
        max_position_error=cfg.stop.max_position_error,
        max_rotation_error=cfg.stop.max_rotation_error,
        observer=observer,
        block=block,
        window=window,
        accumulate=None if accumulator is None else accumulator.add,
        guard=guard,
    )
    wall = time.perf_counter() - start
    rows = trace.rows
    if rows:
        theta_hat = trace.theta_hat[rows - 1].copy()
    elif trace.steps_done:  # stopped on a window's edge: the window before, whole, ends with the last step
        theta_hat = trace.theta_hat[-1].copy()
    else:
        theta_hat = np.zeros(trace.theta_hat.shape[1])
    final = {"stop_reason": trace.stop_reason, "steps_done": trace.steps_done,
             "q_final": plant.q.copy(), "v_final": plant.v.copy(), "theta_hat_final": theta_hat}
    if accumulator is None:
        trace = trace.trimmed()
        desired = trace.window.desired if trace.window is not None else prep.inputs(0, 0).desired
        return SimulationResult(cfg, robot, trace, compute_metrics(robot, trace, desired), wall, **final,
                                kept_desired=desired)
    return SimulationResult(cfg, robot, None, accumulator.result(), wall, **final)
