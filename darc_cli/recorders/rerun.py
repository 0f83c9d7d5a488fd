"""``run.rrd``: the run as a Rerun recording (docs/design.md §6), live or rebuilt from ``run.mcap``.

One code path draws both: :class:`RerunRecorder` feeds a live trace to
:class:`~darc_cli.recorders.rerun_scene.Scene` segment by segment while the loop runs, :func:`write_rrd` feeds
it a :class:`~darc_cli.recorders.rundata.RunData` read back from the MCAP
(``darc replay``). Same rows, same segments, same calls: the rebuilt signals
equal the original ones by construction (and a test checks it).

Entities, on the ``sim_time`` timeline (seconds)::

    /robot/<name>/visual_geometries/...   URDF meshes or primitives (static)
    /robot/joints/<joint>                 joint transforms (parent → child link frames)
    /ee/actual/pose, /ee/desired/pose     EE frames (axes), frame ``darc_ee_actual`` / ``darc_ee_desired``
    /ee/desired/path                      the whole run's desired EE path, one static line strip (thinned)
    /ee/actual/path/<seg>                 the actual EE path as line strips, one per 10 segments of 1000 rows
                                          (one per segment with a live viewer), named by their first segment
    /tracking/position_mm                 e_p x, y, z and ‖e_p‖ (mm)
    /tracking/rotation_mrad               e_R x, y, z and ‖e_R‖ (mrad)
    /tracking/lyapunov/V_s, .../bound     V_s = ½ sᵀ M_x s and the §3-A bound (darc, nonlinear)
    /tracking/lyapunov/V_s_over_bound     V_s / bound, ≤ 1 while the certificate holds (not at the first
                                          sample, where it is 1 by definition, nor where the bound is 0)
    /tracking/lyapunov/one                the constant 1 the ratio stays under
    /tracking/lyapunov/log10_V_s, .../log10_bound   their base-10 logarithms (V_s ≪ bound: the readable
                                          plot), not at the first sample nor where V_s = 0
    /adaptation/<name>/estimate|true|bounds   θ̂, the plant's θ and the projection's [θ_min, θ_max]
    /torque/<joint>, /torque/<joint>/limits   τ applied and commanded, ±τ_max (N·m)
    /control/saturated                    1 while any actuator saturates
    /events                               text log: scenario events, saturation, stop reason

Blueprint: the robot (an orbit eye framing it and the desired path, :func:`view_eye`) beside the
tabs "Tracking" (errors), "Estimates" (θ̂ against θ and its bounds), "Torques", "Certificate" (log₁₀ V_s
under log₁₀ bound, then V_s / bound under the line at 1).

Rates: errors and paths at every recorded step; the robot, the EE frames, torques,
``θ̂`` and ``V_s`` every ``slow_every``-th row (default 10: 100 Hz at 1 kHz) —
what a viewer can show, at a tenth of the file and the time (the MCAP keeps every
step of everything). Constant or piecewise-constant lines (bounds, limits, ``θ``,
saturation) are logged at their corners only. ``V_s`` uses ``s`` as the controller computed it and ``M_x`` of the
nominal model (the controller's; the plant's truth adds the unknown payload);
the bound uses ``λ = 2 σ_min(K) / max σ_max(M_x)`` over the logged samples and
``ε = Σ ε_i`` (:func:`darc_cli.control.robust.robust_gains`).

Modules: this one is what the simulating process imports (the recorder, ``V_s``,
the replay entry point); the drawing itself, which needs the Rerun SDK and
pyarrow (tens of MB of imports), is :mod:`darc_cli.recorders.rerun_scene`, imported by the
writer process, by ``darc replay`` and ``darc compare --rrd``, or here only when
recording in-process; what both sides share (:class:`~darc_cli.recorders.rerun_setup.SceneInfo`)
is :mod:`darc_cli.recorders.rerun_setup`.

The scene sends one Arrow record batch per segment and rate (in a file, one per
:data:`~darc_cli.recorders.rerun_scene.FLUSH_SEGMENTS` segments); :class:`RerunRecorder` runs it in
a writer process fed through shared memory (:class:`~darc_cli.recorders.worker.Worker`), and the
loop pays the copy and ``V_s``. What it costs: docs/recording.md.

Meshes: ``package://`` URIs are resolved through ``ROS_PACKAGE_PATH``, set
in-process from the robot's package folders; a visual whose geometry did not
load is a :class:`DarcError`, not Rerun's warning; collision geometry is left out.
Joint transforms are computed
with NumPy from the URDF joint origins and axes, a block at a time (Rerun's per-joint helper
works a sample at a time).
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.outputs import atomic_write
from darc_cli.recorders.rerun_setup import Eye, RobotFiles, SceneInfo, entity_part, framing_eye, slow_rows
from darc_cli.recorders.rows import (
    BLOCK_ROWS,
    Rows,
    block_events,
    block_rows,
    context_metadata,
    measured_bytes,
    row_shapes,
)
from darc_cli.recorders.rundata import Event, RunData, stop_event
from darc_cli.recorders.worker import WorkerError, WorkerRecorder

if TYPE_CHECKING:  # the writer process imports this module without the simulation stack (no pinocchio)
    from darc_cli.config import RunConfig
    from darc_cli.loop import Trace
    from darc_cli.recorders import RunContext
    from darc_cli.recorders.rerun_scene import Scene
    from darc_cli.robot import Robot

__all__ = ["BYTES_PER_SECOND", "RerunRecorder", "robot_reach", "view_eye", "visuals_on_disk", "with_lyapunov",
           "write_rrd"]

#: run.rrd's growth in bytes per simulated second against recorded rows per second (ur5, darc, payload,
#: circle, slow_every 10; 10 and 30 s runs at 100, 250, 500 and 1000 Hz; decimate 2 and 10 at 1 kHz
#: gave 94 KB/s at 500 rows/s and 19 KB/s at 100)
BYTES_PER_SECOND = {100.0: 21.4e3, 250.0: 59.8e3, 500.0: 116.2e3, 1000.0: 188.4e3}
#: Margin around what the 3-D view frames, as a fraction of the robot's reach: the links' thickness, the
#: arm's motion away from its home pose and the actual EE path's distance from the desired one
EYE_MARGIN = 0.1
#: Azimuth of the eye from the base → path direction: the links, seen straight on, would hide each other
EYE_AZIMUTH = np.radians(35.0)
#: At most this many desired-path points frame the view (every n-th step of a long run)
EYE_PATH_POINTS = 2000


def robot_reach(robot: Robot) -> float:
    """An upper bound on how far any frame gets from the first joint: the sum of the joint-to-joint
    distances and the EE frame's offset from its joint (m)."""
    model = robot.model
    links = sum(float(np.linalg.norm(model.jointPlacements[i].translation)) for i in range(2, model.njoints))
    return links + float(np.linalg.norm(model.frames[robot.ee_frame_id].placement.translation))


def view_eye(robot: Robot, path: np.ndarray) -> Eye:
    """Where the 3-D view's eye starts for a run of ``robot`` along ``path`` (m, 3 desired EE positions).

    It frames the first joint, every model frame at the home pose and every path point, each
    with a margin of :data:`EYE_MARGIN` × :func:`robot_reach`
    (:func:`~darc_cli.recorders.rerun_setup.framing_eye`), looking from beyond the path towards
    the base, :data:`EYE_AZIMUTH` aside.
    """
    import pinocchio as pin  # the simulating side only

    model = robot.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.q_home)
    frames = np.array([f.translation for f in data.oMf])
    base = np.array(data.oMi[1].translation)
    path = np.asarray(path, dtype=float).reshape(-1, 3)
    path = path[np.all(np.isfinite(path), axis=1)]
    ahead = (path.mean(axis=0) if path.size else frames[robot.ee_frame_id]) - base
    c, s = np.cos(EYE_AZIMUTH), np.sin(EYE_AZIMUTH)
    toward = np.array([c * ahead[0] - s * ahead[1], s * ahead[0] + c * ahead[1], 0.0])
    return framing_eye(np.vstack([frames, base, path]), EYE_MARGIN * robot_reach(robot), toward)


def _path_every(steps: int) -> int:
    """The step stride that leaves at most :data:`EYE_PATH_POINTS` desired-path points."""
    return max(1, -(-steps // EYE_PATH_POINTS))


def visuals_on_disk(robot: RobotFiles, ros_package_path: str = "") -> bool:
    """True if the URDF has visuals and every mesh file they name is where the Rerun writer will
    look: ``package://pkg/rest`` in the *first* folder of the search path (the robot's package
    folders, then ``ROS_PACKAGE_PATH``, as :func:`rerun_scene.use_package_dirs` orders them)
    that has a ``pkg`` entry — Rerun tries no other — and other paths beside the URDF. The
    writer process will then draw the robot, and :meth:`RerunRecorder.start` need not wait for
    it. False is doubt, not an error: the run then waits for the writer's own verdict."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.parse(robot.urdf_path).getroot()
    except (OSError, ET.ParseError):
        return False
    if root.find("./link/visual") is None:
        return False
    search = [*robot.package_dirs, *(Path(p) for p in ros_package_path.split(os.pathsep) if p)]
    if not all(folder.is_absolute() for folder in search):
        return False  # a relative entry: resolved against what, by Rerun? Let the writer say
    for mesh in root.iterfind("./link/visual/geometry/mesh"):
        name = mesh.get("filename", "")
        if name.startswith("package://"):
            package, _, rest = name.removeprefix("package://").partition("/")
            folder = next((f / package for f in search if (f / package).exists()), None)
            if folder is None or not (folder / rest).is_file():
                return False
        elif not (robot.urdf_path.parent / name.removeprefix("file://")).is_file():
            return False
    return True


# --------------------------------------------------------------------------
# V_s = ½ sᵀ M_x s (§3-A)
# --------------------------------------------------------------------------


def with_lyapunov(rows: Rows, robot: Robot, rows_done: int, slow_every: int) -> Rows:
    """``rows`` plus ``V_s`` and ``sigma_max`` (σ_max(M_x)) at the thinned rows, NaN elsewhere."""
    n = rows["t"].shape[0]
    V, smax = np.full(n, np.nan), np.full(n, np.nan)
    slow = slow_rows(rows_done, n, slow_every)
    if slow.size:
        from darc_cli.taskspace import TaskSpaceModel  # the simulating side only: it imports pinocchio

        V[slow], smax[slow] = TaskSpaceModel(robot).V_s(rows["q"][slow], rows["s"][slow])  # nominal M_x
    return rows | {"V_s": V, "sigma_max": smax}


def _properties(meta: dict[str, str]) -> dict[str, str]:
    keys = ("run_id", "robot", "controller", "trajectory", "scenario", "seed", "rate_hz")
    out = {k: meta[k] for k in keys if k in meta}
    out |= {"version_" + entity_part(k.removeprefix("version.")): v for k, v in meta.items()
            if k.startswith("version.")}
    return out


def _scene(path: Path, info: SceneInfo, *, spawn: bool, memory: bool = False) -> Scene:
    from darc_cli.recorders.rerun_scene import Scene

    return Scene(path, info, spawn=spawn, memory=memory)


class RerunRecorder(WorkerRecorder):
    """Streams a run to ``run.rrd`` in segments of 1000 recorded rows (see the module docstring).

    ``decimate`` records every n-th control step; ``slow_every`` thins the robot
    animation, EE frames, ``θ̂`` and ``V_s`` further (rows, not steps). ``process=True``
    (default) runs the Rerun SDK in a child process fed through shared memory, so the
    loop pays one copy per segment plus ``V_s``; if that process fails, the recording
    is rebuilt here from the trace at the end. A mesh that is not on disk fails the run
    in :meth:`start`, before its first step, either way (:func:`visuals_on_disk`).
    """

    filename = "run.rrd"
    worker_target = "darc_cli.recorders.rerun_scene:RrdWorker"

    def __init__(self, decimate: int = 1, *, slow_every: int = 10, spawn: bool = False, process: bool = True) -> None:
        if decimate < 1 or slow_every < 1:
            raise DarcError("Rerun decimation must be ≥ 1", "pass decimate=1, slow_every=1 to keep every step")
        self.decimate = int(decimate)
        self.slow_every = int(slow_every)
        self.spawn = spawn
        self.scene: Scene | None = None
        self._active = False
        self._init_worker(process)  # it imports the Rerun SDK (≈ 0.5 s) while the run is prepared

    def estimate_bytes(self, config: RunConfig) -> float:
        """Bytes run.rrd will take: :data:`BYTES_PER_SECOND` at the run's recorded-row rate times its
        duration, 8 MB of meshes, 15 % to spare (:func:`~darc_cli.recorders.rows.measured_bytes`)."""
        return measured_bytes(BYTES_PER_SECOND, config.rate / self.decimate, config.duration or 0.0, 8e6)

    def start(self, ctx: RunContext) -> None:
        self.ctx = ctx
        cfg = ctx.config
        robot = ctx.robot
        desired = ctx.desired_path(_path_every(cfg.steps()))
        self.info = SceneInfo(
            robot=RobotFiles.of(robot), run_id=ctx.run_id, controller=ctx.controller,
            joint_names=tuple(robot.model.names[i] for i in range(1, robot.model.njoints)),
            tau_max=robot.tau_max.astype(float), parameter_names=tuple(ctx.parameter_names),
            theta_min=np.asarray(ctx.theta_min, float), theta_max=np.asarray(ctx.theta_max, float),
            K=np.asarray(cfg.controller.K, float), epsilon=float(np.sum(cfg.controller.epsilon)),
            properties=_properties(context_metadata(ctx)), config_toml=ctx.config_toml, slow_every=self.slow_every,
            eye=view_eye(robot, desired), desired_path=desired,
        )
        self.config = cfg.model_dump(mode="json")
        self.dt = cfg.dt
        self.path = ctx.folder / self.filename
        self._reset()
        shapes = row_shapes(len(ctx.parameter_names)) | {"V_s": (), "sigma_max": ()}
        setup = {"path": str(self.path), "info": self.info, "spawn": self.spawn}
        # Meshes that are not all on disk: wait until the child has drawn the robot (≈ 0.5 s after it
        # started, the Rerun SDK's import), so that the run fails before its first step with the child's
        # DarcError. Otherwise the child draws while the loop runs.
        env = self.worker.env if self.worker is not None else os.environ  # what the writer process searches
        ready = not visuals_on_disk(self.info.robot, env.get("ROS_PACKAGE_PATH", ""))
        if not self._start_worker(setup, shapes, rows=BLOCK_ROWS, slots=16, ready=ready):
            self.scene = _scene(self.path, self.info, spawn=self.spawn)
        self._active = True

    def _reset(self) -> None:
        self.next_k = 0  # first control step of the next segment
        self.taken = 0  # first control step not yet copied into the segment being gathered
        self.rows_done = 0
        self.saturated = False
        self.gathered: list[Rows] = []  # the segment's rows so far (copies: the trace window is reused)
        self.gathered_events: list[Event] = []

    def write(self, trace: Trace, start: int, stop: int) -> None:
        span = BLOCK_ROWS * self.decimate
        while self._active and self.taken < stop:
            end = self.next_k + span
            self._gather(trace, self.taken, min(stop, end))
            if self.taken == end:
                self._segment()

    def _gather(self, trace: Trace, a: int, b: int) -> None:
        """Copy steps ``[a, b)`` of the window into the segment being gathered (a segment may span windows)."""
        self.taken = b
        if self.worker is None and self.scene is None:
            return  # the writer process failed: finish() rebuilds the recording
        events, self.saturated = block_events(self.config, self.dt, trace, a, b, self.saturated)
        self.gathered_events += events
        first = a + (-a) % self.decimate
        if first < b:
            self.gathered.append({name: np.array(x) for name, x in block_rows(trace, slice(first, b,
                                                                                           self.decimate)).items()})

    def _segment(self) -> None:
        """Draw the gathered segment (steps ``[next_k, taken)``)."""
        self.next_k = self.taken
        parts, events = self.gathered, self.gathered_events
        self.gathered, self.gathered_events = [], []
        if self.worker is None and self.scene is None:
            return  # the writer process failed: finish() rebuilds the recording
        if len(parts) == 1:
            rows = parts[0]
        elif parts:
            rows = {name: np.concatenate([part[name] for part in parts]) for name in parts[0]}
        else:
            rows = {name: np.zeros((0, *shape)) for name, shape in row_shapes(len(self.ctx.parameter_names)).items()}
        rows = with_lyapunov(rows, self.ctx.robot, self.rows_done, self.slow_every)
        self.rows_done += rows["t"].shape[0]
        if self.worker is not None:
            self._send_to_worker(rows, events)  # if it fails, finish() rebuilds the recording
        elif self.scene is not None:
            self.scene.segment(rows, events)

    def finish(self, trace: Trace, summary: dict[str, Any]) -> None:
        if not self._active:  # never started, or refused the run
            self._cancel_worker()
            return
        n = trace.steps_done
        stop = stop_event((n - 1) * self.dt if n else 0.0, trace.stop_reason)
        try:
            if self.taken < n:
                self.write(trace, self.taken, n)
            if self.next_k < n:
                self._segment()
        finally:
            self._active = False
            done = self._close(stop)
        if not done:
            self._rebuild(trace, stop)

    def _close(self, stop: Event) -> bool:
        """Finalize the writer process's file or this process's; False if the process failed."""
        if self._close_worker(stop):
            return True
        if self.scene is not None:
            scene, self.scene = self.scene, None
            scene.close(stop)
            return True
        return False

    def _rebuild(self, trace: Trace, stop: Event) -> None:
        """The writer process failed: draw the whole recording here, from the trace if it holds every
        step (a kept trace), else from the run folder's finished run.mcap (a streamed run)."""
        n = trace.steps_done
        if trace.k0 > 0 or (n and trace.rows < n):
            self._rebuild_from_mcap(stop)
            return
        warnings.warn(f"Rerun {self.failed}; rebuilt {self.filename} in-process", stacklevel=3)
        self._reset()
        self.scene = _scene(self.path, self.info, spawn=False)
        self._active = True
        try:
            self.write(trace, 0, n)
            if self.next_k < n:
                self._segment()
        finally:
            self._active = False
            scene, self.scene = self.scene, None
            scene.close(stop)

    def _rebuild_from_mcap(self, stop: Event) -> None:
        """A streamed run's trace is gone: the recording is drawn from run.mcap (``darc replay``'s way)."""
        source = self.ctx.folder / "run.mcap"
        if not source.is_file():
            raise WorkerError(f"{self.failed}; the run was streamed and has no run.mcap to rebuild {self.filename} "
                              "from")
        from darc_cli.recorders.mcap_reader import read_mcap  # (only here: the simulating side rarely reads)

        run = read_mcap(source, salvage=True)
        if run.decimate != self.decimate:
            raise WorkerError(f"{self.failed}; run.mcap keeps every {run.decimate}th step, not every "
                              f"{self.decimate}th: {self.filename} cannot be rebuilt from it")
        warnings.warn(f"Rerun {self.failed}; rebuilt {self.filename} in-process", stacklevel=4)
        if self.note:
            self.note = self.note.replace("from the trace", "from run.mcap (the run was streamed)")
        staged = self.path.with_name(f".{self.filename}.rebuilt.rrd")  # write_rrd never writes a run's own file
        try:
            write_rrd(run, staged, robot=self.ctx.robot, decimate=1, slow_every=self.slow_every)
            os.replace(staged, self.path)
        finally:
            staged.unlink(missing_ok=True)


def write_rrd(run: RunData, path: str | Path, *, robot: Robot | None = None, decimate: int = 1,
              slow_every: int = 10, spawn: bool = False) -> Path:
    """Rebuild the Rerun recording of a run from its MCAP read-back (``darc replay``).

    ``robot`` defaults to the one the run's config names; with the defaults the
    result equals the live ``run.rrd`` signal for signal (same :class:`~darc_cli.recorders.rerun_scene.Scene`, same
    segments, same ``V_s`` function).
    """
    from darc_cli.robot import load_robot

    path = Path(path)
    cfg = run.config
    if robot is None:
        robot = load_robot(cfg.get("robot", run.metadata.get("robot", "ur5")), urdf=cfg.get("urdf"),
                           ee_frame=cfg.get("ee_frame"))
    if run.urdf and robot.urdf_path.is_file() and robot.urdf_path.read_text() != run.urdf:
        warnings.warn(f"{robot.urdf_path} changed since the run was recorded; drawing the current one",
                      stacklevel=2)
    ctrl = cfg.get("controller", {})
    desired = run.arrays["p_d"][:: _path_every(run.steps)]
    info = SceneInfo(
        robot=RobotFiles.of(robot), run_id=run.run_id, controller=run.metadata.get("controller", ctrl.get("kind", "")),
        joint_names=run.joint_names, tau_max=run.tau_max, parameter_names=run.parameter_names,
        theta_min=run.theta_min, theta_max=run.theta_max, K=np.asarray(ctrl.get("K", [1.0] * 6), float),
        epsilon=float(np.sum(ctrl.get("epsilon", [0.0]))), properties=_properties(run.metadata),
        config_toml=run.config_toml, slow_every=slow_every,
        eye=view_eye(robot, desired), desired_path=desired,
    )
    # Without a viewer the recording is built in memory and written in one go: Rerun's file sink,
    # once its writer thread died on a full disk, sometimes never answers flush or disconnect again.
    memory = not spawn
    with atomic_write(path) as (tmp,):  # a failed rebuild leaves whatever was at path
        scene = _scene(tmp, info, spawn=spawn, memory=memory)
        n = run.steps
        t_all = run.arrays["t"]
        pending = [ev for ev in run.events if ev.kind != "stop"]
        span = BLOCK_ROWS * decimate
        try:
            for a in range(0, n, span):
                b = min(n, a + span)
                rows = with_lyapunov({k: v[a:b:decimate] for k, v in run.arrays.items()}, robot, scene.rows_done,
                                     slow_every)
                t1 = t_all[b] if b < n else np.inf
                events = [ev for ev in pending if ev.t < t1]
                pending = pending[len(events):]
                scene.segment(rows, events)
            if pending:
                scene.segment({k: v[:0] for k, v in run.arrays.items()}, pending)
        finally:
            stops = [ev for ev in run.events if ev.kind == "stop"]
            t_end = float(t_all[-1]) if n else 0.0
            scene.close(stops[-1] if stops else stop_event(t_end, run.stop_reason))
        if memory:
            tmp.write_bytes(scene.data)
    return path
