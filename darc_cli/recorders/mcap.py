"""``run.mcap``: the run's source of truth (docs/design.md §6), streamed by :class:`McapRecorder`.

Channels (protobuf, one message per channel per recorded step, sim time as log
time in ns; every field plots in Foxglove / Lichtblick, e.g. ``/joint_state.position[2]``,
``/ee/actual.pose.position.x``):

=================  ======================  ==================================================
topic              schema                  fields (SI, world frame; 6-vectors are (linear, angular))
=================  ======================  ==================================================
/joint_state       darc.JointState         t, name, position q, velocity q̇, effort τ (applied,
                                           saturated), effort_command τ_cmd, position_measured,
                                           velocity_measured, effort_limit
/ee/actual         darc.EndEffector        t, frame_id, pose (foxglove.Pose), linear_velocity,
/ee/desired        darc.EndEffector        angular_velocity, rotation_matrix (R row-major, exact)
/tracking_error    darc.TrackingError      t, e, e_dot, s (Eqs. 2–3), position_error_mm (x, y, z),
                                           position_error_norm_mm, rotation_error_norm_mrad, s_norm
/control           darc.Control            t, F, F_a, F_s1, F_s2, tau (applied), saturated
/adaptation        darc.Adaptation         t, name, theta_hat, theta_true, theta_min, theta_max,
                                           error_norm ‖θ̂ − θ‖  (only for adaptive controllers)
/disturbance       darc.Disturbance        t, force, torque (the EE wrench d of Eq. 1)
/events            foxglove.Log            scenario events (payload pick/place, disturbance),
                                           saturation start/stop, and last the stop reason
/tf, /scene,       Foxglove's own          the robot in 3-D at ``view_hz`` (default 100 Hz):
/ee/actual/pose,   FrameTransforms,        transforms from forward kinematics of q, meshes
/ee/desired/pose   SceneUpdate,            embedded, EE paths, EE poses (see
                   PoseInFrame             :mod:`~darc_cli.recorders.foxglove_view`)
=================  ======================  ==================================================

**Every message describes itself**. Names, frame ids, limits and bounds
(``CONSTANT``: ``name``, ``frame_id``, ``effort_limit``, ``theta_min``, ``theta_max``)
are in every message — a ``/joint_state`` message read alone names its joints; an
``/adaptation`` one its parameters and their bounds. What a field cannot carry
itself is in its channel's metadata, which Foxglove shows with the topic: ``frame_id``
(``world``) and ``names``, JSON mapping every array field to its element names
(``tau`` → the joint names, ``F`` / ``e`` → ``x y z rx ry rz``, ``force`` → ``x y z``);
``/adaptation`` also has ``parameter_names``. Files written before (up to the
``mcap-integrity`` format: the constants in the first message of each chunk only,
no 3-D channels; ``tests/data/run_v0_mcap-integrity.mcap``) read back the same way.

``/ee/actual``'s pose is the true EE pose; its twist ``ẋ_d − ė`` is the one the
controller measured. ``foxglove.Pose`` / ``Vector3`` / ``Quaternion`` / ``Log``
are declared with the field numbers of Foxglove's own schemas, so the ``/events``
channel shows in Foxglove's Log panel.

Metadata records ``darc`` (run id, robot, controller, trajectory, scenario, seed,
rate, versions) and, at the end, ``darc.result`` (status, stop reason, steps,
summary JSON). Attachments: ``config.toml`` and the robot's URDF.

The recorder streams blocks of :data:`~darc_cli.recorders.rows.BLOCK_ROWS` steps to a
writer process (:class:`~darc_cli.recorders.worker.Worker`) that encodes
(:mod:`~darc_cli.recorders.mcap_encoder`) and writes (:mod:`~darc_cli.recorders.mcap_writer`)
one chunk per block; :func:`~darc_cli.recorders.mcap_reader.read_mcap` reads it back.
What it costs, and why the container is written here rather than by the Foxglove SDK:
docs/recording.md.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.recorders.rows import (
    BLOCK_ROWS,
    Rows,
    block_events,
    block_rows,
    context_metadata,
    measured_bytes,
    row_shapes,
    view_setup,
)
from darc_cli.recorders.rundata import Event, stop_event
from darc_cli.recorders.worker import WorkerRecorder
from darc_cli.version import __version__

if TYPE_CHECKING:  # the writer process imports this module without the simulation stack
    from darc_cli.config import RunConfig
    from darc_cli.loop import Trace
    from darc_cli.recorders import RunContext
    from darc_cli.recorders.mcap_writer import McapWriter


__all__ = ["BYTES_PER_SECOND", "McapRecorder"]


class McapRecorder(WorkerRecorder):
    """Streams a run to ``run.mcap`` block by block (see the module docstring for the layout).

    ``decimate`` keeps every n-th control step (events and the stop message are always
    kept); ``level`` is the zstd level (1: 2% larger than level 3 at 50% of its time; −1,
    zstd's fast mode, is 5% larger than 3 at 40%: with the 3-D channels it would put the
    60 s benchmark folder over 100 MB). ``view_hz`` is the rate of the Foxglove 3-D channels
    (:mod:`~darc_cli.recorders.foxglove_view`; ``None``: none). ``process=True`` (default)
    encodes, compresses and writes in a child process fed through shared memory, so the
    loop pays one copy of each block; if that process fails, the file is rewritten here
    from the trace at the end. ``process=False`` does everything in this process.
    """

    filename = "run.mcap"
    worker_target = "darc_cli.recorders.mcap_writer:McapWriter"

    def __init__(self, decimate: int = 1, *, level: int = 1, process: bool = True,
                 view_hz: float | None = 100.0) -> None:
        if decimate < 1:
            raise DarcError(f"MCAP decimation must be ≥ 1 (got {decimate})", "pass decimate=1 to keep every step")
        if view_hz is not None and not (math.isfinite(view_hz) and view_hz > 0):
            raise DarcError(f"the 3-D view rate must be a positive number of Hz (got {view_hz})",
                            "pass view_hz=100, or None for no 3-D channels")
        self.view_hz = view_hz
        self.decimate = int(decimate)
        self.level = level
        self.writer: McapWriter | None = None
        self._saturated = False
        self._active = False
        self._init_worker(process)

    def estimate_bytes(self, config: RunConfig) -> float:
        """Bytes run.mcap will take: :data:`BYTES_PER_SECOND` at the run's recorded-row rate times its
        duration, 8 MB of meshes and attachments, 15 % to spare (:func:`~darc_cli.recorders.rows.measured_bytes`)."""
        return measured_bytes(BYTES_PER_SECOND, config.rate / self.decimate, config.duration or 0.0, 8e6)

    def start(self, ctx: RunContext) -> None:
        self.ctx = ctx
        cfg = ctx.config
        self.config = cfg.model_dump(mode="json")
        self.dt = cfg.dt
        robot = ctx.robot
        joints = tuple(robot.model.names[i] for i in range(1, robot.model.njoints))
        n_theta = len(ctx.parameter_names)
        self.setup = {
            "path": str(ctx.folder / self.filename), "level": self.level, "decimate": self.decimate, "rate": cfg.rate,
            "library": f"darc {__version__} (mcap-python {ctx.versions.get('mcap', 'unknown')} records)",
            "joints": joints, "parameter_names": tuple(ctx.parameter_names),
            "metadata": context_metadata(ctx) | {
                "dt": repr(cfg.dt), "decimate": str(self.decimate), "joint_names": json.dumps(list(joints)),
                "tau_max": json.dumps(robot.tau_max.tolist()), "urdf_name": robot.urdf_path.name,
            },
            "attachments": [("config.toml", "application/toml", ctx.config_toml.encode()),
                            (robot.urdf_path.name, "application/xml", robot.urdf_path.read_bytes())],
            "static": {"tau_max": robot.tau_max.tolist(), "theta_min": np.asarray(ctx.theta_min, float).tolist(),
                       "theta_max": np.asarray(ctx.theta_max, float).tolist()},
        }
        if self.view_hz is not None:
            self.setup["view"] = view_setup(robot, ctx.desired_path, cfg.rate, self.decimate, self.view_hz)
        self.shapes = {"seq": ()} | row_shapes(n_theta)
        self._active = True
        self.spans: list[tuple[int, int, list[Event]]] = []  # every block handed over: steps [a, b), events
        self.staged: Path | None = None  # where a file completed here after its writer process was lost goes
        if not self._start_worker(self.setup, self.shapes, rows=BLOCK_ROWS, slots=16):
            self.writer = _new_writer(self.setup)

    def write(self, trace: Trace, start: int, stop: int) -> None:
        if not self._active or stop <= start:
            return
        if self.worker is None and self.writer is None:
            return  # the writer process failed: finish() rewrites the file from the trace
        events, self._saturated = block_events(self.config, self.dt, trace, start, stop, self._saturated)
        first = start + (-start) % self.decimate
        for a in range(first, stop, BLOCK_ROWS * self.decimate):  # a block never exceeds a slot
            b = min(stop, a + BLOCK_ROWS * self.decimate)
            rows = block_rows(trace, slice(a, b, self.decimate))
            rows["seq"] = np.arange(a, b, self.decimate)
            here = [ev for ev in events if (a == first or ev.t >= a * self.dt) and (b == stop or ev.t < b * self.dt)]
            self._block(rows, here, a, b)
        if first >= stop and events:
            self._block({name: np.zeros((0, *shape)) for name, shape in self.shapes.items()}, events, start, stop)

    def _block(self, rows: Rows, events: list[Event], a: int, b: int) -> None:
        if self.worker is not None:
            self.spans.append((a, b, events))
            handed = self.worker.handed
            self._send_to_worker(rows, events)
            if self.worker is None and self.lost is not None and self.refusal is None:
                # lost: complete its file here from what it wrote and what it had not (this block too)
                self._recover(None if self.lost.handed > handed else (rows, events))
        elif self.writer is not None:
            self.writer.block(rows, events)

    def _recover(self, current: tuple[Rows, list[Event]] | None = None) -> None:
        """The writer process was lost: write a new file here, from the blocks its file holds (read back,
        bit for bit) and those it had not written (still in their shared-memory slots), in the order and
        with the events they were handed over; the run then goes on writing here. A streamed run's trace
        is gone by now, so the file is completed from what was handed over, not rebuilt from the trace."""
        import warnings

        worker, self.lost = self.lost, None
        assert worker is not None
        if worker.proc.poll() is None:  # it finalizes its file on its way out: let it, then read it
            try:
                worker.proc.wait(timeout=5)
            except Exception:
                worker.proc.kill()
                worker.proc.wait()
        unacked = worker.unacked()
        worker.discard()
        warnings.warn(f"MCAP {self.failed}; rewrote {self.filename} in-process", stacklevel=4)
        self.note = f"{self.failed}; the file was rebuilt in this process from what it had written and been given"
        path = Path(self.setup["path"])
        self.staged = path.with_name(f".{path.name}.recovered")
        from darc_cli.recorders.mcap_reader import read_mcap

        writer = _new_writer(dict(self.setup, path=str(self.staged)))
        rows_in_file = 0
        arrays: dict[str, np.ndarray] = {}
        try:
            run = read_mcap(path, salvage=True)
            rows_in_file, arrays = run.steps, run.arrays
        except (DarcError, OSError):
            pass
        d = self.decimate
        done = 0  # spans written from the file
        for a, b, events in self.spans:
            ra, rb = -(-a // d), -(-b // d)
            if rb > rows_in_file or (rb == ra and ra >= rows_in_file):
                break
            rows = {name: arrays[name][ra:rb] for name in self.shapes if name != "seq"}
            rows["seq"] = np.arange(ra, rb) * d
            writer.block(rows, events)
            done += 1
        if current is not None:  # the block being handed over when the process was found lost
            unacked.append(current)
        rest = len(self.spans) - done  # spans still to come: the last of them are the unacknowledged blocks
        if rest > len(unacked):
            self.note += f"; {rest - len(unacked)} blocks from step {self.spans[done][0]} on were lost"
        for rows, events in unacked[max(0, len(unacked) - rest):]:
            writer.block(rows, events)
        self.writer = writer

    def finish(self, trace: Trace, summary: dict[str, Any]) -> None:
        if not self._active:
            self._cancel_worker()
            return
        self._active = False
        n = trace.steps_done
        stop = stop_event((n - 1) * self.dt if n else 0.0, trace.stop_reason)
        result = {"status": "complete" if trace.completed else "incomplete", "stop_reason": trace.stop_reason,
                  "steps": str(n), "summary_json": json.dumps(summary, default=_json_default, sort_keys=False)}
        if self._close_worker((stop, result)):
            return
        if self.lost is not None and self.writer is None and (trace.k0 > 0 or trace.rows < n):
            self._recover()  # lost at the end, and the trace no longer holds the run: complete the file here
        if self.writer is not None:
            writer, self.writer = self.writer, None
            writer.close((stop, result))
            if self.staged is not None:
                staged, self.staged = self.staged, None
                os.replace(staged, self.setup["path"])
            return
        # the writer process failed: write the whole file here, from the trace
        self._rewrite(trace, stop, result)

    def _rewrite(self, trace: Trace, stop: Event, result: dict[str, str]) -> None:
        import warnings

        warnings.warn(f"MCAP {self.failed}; rewrote {self.filename} in-process", stacklevel=3)
        writer = _new_writer(self.setup)
        self.writer, self._active, self._saturated = writer, True, False
        try:
            n = trace.steps_done
            for a in range(0, n, BLOCK_ROWS * self.decimate):
                self.write(trace, a, min(n, a + BLOCK_ROWS * self.decimate))
        finally:
            self.writer, self._active = None, False
            writer.close((stop, result))


#: run.mcap's growth in bytes per simulated second against recorded rows per second, measured with the
#: 3-D channels at 100 Hz (ur5, darc, payload, circle; 10 and 30 s runs at 100, 250, 500 and 1000 Hz;
#: decimate 2 and 10 at 1 kHz gave less than these: 351 KB/s at 500 rows/s, 93 KB/s at 100)
BYTES_PER_SECOND = {100.0: 112.8e3, 250.0: 290.0e3, 500.0: 491.3e3, 1000.0: 666.5e3}


def _new_writer(setup: dict[str, Any]) -> McapWriter:
    """A writer in this process. The simulating process imports the encoder and the container only to write
    here, and the reader only to complete a file whose writer process was lost: ≈ 0.05 s a run does not need."""
    from darc_cli.recorders.mcap_writer import McapWriter

    return McapWriter(setup)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)
