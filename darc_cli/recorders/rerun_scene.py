"""The drawing behind ``run.rrd`` (see :mod:`darc_cli.recorders.rerun` for entities and rates).

:class:`Scene` logs a run segment by segment: the robot from its URDF with checked
meshes, joint transforms computed with NumPy, EE frames and paths, error,
parameter, torque and ``V_s`` series, events. It is fed by the writer process
(:class:`RrdWorker`), by an in-process :class:`~darc_cli.recorders.rerun.RerunRecorder`
and by :func:`~darc_cli.recorders.rerun.write_rrd` (replay) alike. This is the only
module that imports the Rerun SDK and pyarrow.
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb

from darc_cli.errors import DarcError
from darc_cli.outputs import atomic_write
from darc_cli.recorders.rerun_setup import (
    BOUNDED,
    RobotFiles,
    SceneInfo,
    certificate_log10,
    certificate_ratio,
    entity_part,
    slow_rows,
)
from darc_cli.recorders.rows import BLOCK_ROWS, Rows
from darc_cli.recorders.rundata import Event, RunData, quaternions, stop_event

__all__ = ["RrdWorker", "Scene", "UrdfJoint", "robot_chunks", "urdf_joints", "use_package_dirs", "write_comparison_rrd"]

TIMELINE = "sim_time"
#: Segments whose signals go out together (FLUSH) and that one EE path strip holds (PATH) when only a file is
#: written; a live viewer gets every segment. Rerun's file sink keeps metadata of every chunk in memory for the
#: .rrd footer (≈ 2–4 kB each with darc's ≈ 33 component columns) and builds the footer from it at the end; a
#: batch is a chunk per entity (≈ 40 a segment for darc on a UR5), a strip an entity of its own. Measured for
#: an hour of a real ur5 run fed to the writer: peak 640 MB sending every segment, 300 MB batching the signals
#: by 10, 214 MB the strips too, 200 MB (and flatter: 170 MB after 60 s) batching the signals by 30. A strip
#: appears with its first segment: in a recording the path is drawn up to 10 s ahead of the robot.
FLUSH_SEGMENTS = 30
PATH_SEGMENTS = 10
#: Longest wait for Rerun's file sink to take what was logged. A sink whose writer thread died (a full
#: disk, a file-size limit) sometimes never answers a flush; without a bound the command would hang.
FLUSH_TIMEOUT_S = 120.0
GEOMETRY = ("Asset3D:blob", "Mesh3D:vertex_positions", "Boxes3D:half_sizes", "Cylinders3D:lengths",
            "Ellipsoids3D:half_sizes", "Capsules3D:lengths")
DESIRED, ACTUAL = (40, 170, 60), (255, 130, 20)
#: EE path widths in UI points (Rerun's negative radii), so the paths show at any zoom: a circle of a few
#: cm beside a 1 m arm is a hair's width in scene units; the desired one wider, as a rim around the actual
DESIRED_RADIUS, ACTUAL_RADIUS = float(rr.components.Radius.ui_points(3.5)), float(rr.components.Radius.ui_points(1.8))
#: What the 3-D view holds: the robot and the EE frames and paths
SPATIAL_CONTENTS = ["/robot/**", "/ee/**"]
#: The Certificate tab's first plot
LOG_VIEW = "log₁₀ V_s under log₁₀ bound (the certificate holds while below)"
LEVELS = {"info": rr.TextLogLevel.INFO, "warning": rr.TextLogLevel.WARN, "error": rr.TextLogLevel.ERROR}


# --------------------------------------------------------------------------
# robot: URDF with checked visuals, joint transforms with NumPy
# --------------------------------------------------------------------------


def use_package_dirs(dirs: tuple[Path, ...]) -> None:
    """Prepend the robot's package folders to ``ROS_PACKAGE_PATH`` (where Rerun resolves ``package://``)."""
    current = [p for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    wanted = [str(p) for p in dirs]
    os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join([*wanted, *(p for p in current if p not in wanted)])


def _quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (x, y, z, w) quaternions, broadcast."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=-1)


def _rpy_quat(rpy: tuple[float, float, float]) -> np.ndarray:
    """URDF rpy (R = Rz(yaw) Ry(pitch) Rx(roll)) as a quaternion (x, y, z, w)."""
    r, p, y = (0.5 * a for a in rpy)
    qx = np.array([np.sin(r), 0.0, 0.0, np.cos(r)])
    qy = np.array([0.0, np.sin(p), 0.0, np.cos(p)])
    qz = np.array([0.0, 0.0, np.sin(y), np.cos(y)])
    return _quat_mul(_quat_mul(qz, qy), qx)


@dataclass(frozen=True)
class UrdfJoint:
    """One actuated URDF joint: ``parent → child = origin · motion(value)``."""

    name: str
    kind: str
    parent: str
    child: str
    xyz: np.ndarray
    quat: np.ndarray
    axis: np.ndarray

    def transforms(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Translations (n, 3) and rotations (n, 4, xyzw) of the child link frame in the parent's."""
        n = values.shape[0]
        if self.kind == "prismatic":
            x, y, z, w = self.quat
            rot = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
            return self.xyz + values[:, None] * (rot @ self.axis), np.broadcast_to(self.quat, (n, 4))
        half = 0.5 * values[:, None]
        motion = np.hstack([np.sin(half) * self.axis, np.cos(half)])
        return np.broadcast_to(self.xyz, (n, 3)), _quat_mul(self.quat, motion)


def urdf_joints(tree: rr.urdf.UrdfTree, names: tuple[str, ...]) -> list[UrdfJoint]:
    out = []
    for name in names:
        joint = tree.get_joint_by_name(name)
        if joint is None:
            raise DarcError(f"the URDF has no joint '{name}' that the model has", "the URDF and the model disagree")
        axis = np.array(joint.axis, dtype=float)
        out.append(UrdfJoint(name, joint.joint_type, joint.parent_link, joint.child_link, np.array(joint.origin_xyz),
                          _rpy_quat(joint.origin_rpy), axis / np.linalg.norm(axis)))
    return out


def robot_chunks(robot: RobotFiles) -> tuple[rr.urdf.UrdfTree, list[Any]]:
    """The URDF's visual geometry and static transforms as Rerun chunks; raises if a visual did not load."""
    use_package_dirs(robot.package_dirs)
    try:
        tree = rr.urdf.UrdfTree.from_file_path(robot.urdf_path, entity_path_prefix="robot")
    except Exception as err:  # Rerun raises plain exceptions on URDF errors
        raise DarcError(f"Rerun cannot read the URDF {robot.urdf_path} ({err})", "fix the URDF") from None
    chunks = [c for c in tree.stream().to_chunks() if "/collision_geometries/" not in c.entity_path]
    loaded = set()
    for chunk in chunks:
        if any(name.startswith(GEOMETRY) for name in chunk.to_record_batch().schema.names):
            loaded.add(chunk.entity_path)
    links = [tree.root_link(), *(tree.get_joint_child(j) for j in tree.joints())]
    expected = {path: link.name for link in links for path in tree.get_visual_geometry_paths(link)}
    if not expected:
        raise DarcError(f"robot '{robot.name}': the URDF {robot.urdf_path.name} has no visual geometry to draw",
                        "add <visual> elements to its links")
    missing = sorted({link for path, link in expected.items() if path not in loaded})
    if missing:
        dirs = os.pathsep.join(str(p) for p in robot.package_dirs)
        raise DarcError(
            f"robot '{robot.name}': the meshes of {len(missing)} link(s) ({', '.join(missing[:4])}"
            f"{' …' if len(missing) > 4 else ''}) failed to load from {robot.urdf_path.name} (package folders: {dirs})",
            "check that the mesh files exist (pip install example-robot-data for the UR robots)",
        )
    return tree, chunks


# --------------------------------------------------------------------------
# the scene: everything both the live recorder and the replay log
# --------------------------------------------------------------------------


def _with_norm(x: np.ndarray) -> np.ndarray:
    return np.column_stack([x, np.linalg.norm(x, axis=1)])


@cache
def _field(entity: str, archetype: str, component: str, ctype: str, arrow_type: pa.DataType) -> pa.Field:
    """The Arrow field Rerun's ``send_columns`` would make for this component of this entity."""
    meta = {b"rerun:kind": b"data", b"rerun:entity_path": ("/" + entity).encode(),
            b"rerun:archetype": f"rerun.archetypes.{archetype}".encode(),
            b"rerun:component": f"{archetype}:{component}".encode(), b"rerun:component_type": ctype.encode()}
    return pa.field(f"/{entity}:{archetype}:{component}", arrow_type, metadata=meta)


@cache
def _offsets(n: int, per_row: int) -> pa.Array:
    return pa.array(np.arange(0, n * per_row + 1, per_row, dtype=np.int32))


@cache
def _frames(name: str, n: int) -> pa.Array:
    return pa.ListArray.from_arrays(_offsets(n, 1), pa.array([name] * n, type=pa.string()))


_TIME_FIELD = pa.field(TIMELINE, pa.duration("ns"), metadata={b"rerun:kind": b"index",
                                                              b"rerun:index_name": TIMELINE.encode()})
_VEC = {w: pa.list_(pa.field("item", pa.float32(), nullable=False), w) for w in (3, 4)}


class _Batch:
    """Columns of many entities on one time column, sent as one Arrow record batch.

    The same chunks ``send_columns`` makes (same archetype/component metadata), but one
    call for dozens of entities: ≈ 4× less Python time per segment.
    """

    def __init__(self, t: np.ndarray) -> None:
        self.n = int(np.asarray(t).size)
        self.fields = [_TIME_FIELD]
        self.arrays: list[pa.Array] = [pa.array(_ns(t), type=pa.duration("ns"))]

    def _add(self, entity: str, archetype: str, component: str, ctype: str, array: pa.Array) -> None:
        self.fields.append(_field(entity, archetype, component, ctype, array.type))
        self.arrays.append(array)

    def scalars(self, entity: str, values: np.ndarray) -> None:
        """``Scalars`` rows: ``values`` is (n,) or (n, k) for k series."""
        v = np.ascontiguousarray(values, dtype=np.float64).reshape(self.n, -1)
        column = pa.ListArray.from_arrays(_offsets(self.n, v.shape[1]), pa.array(v.ravel()))
        self._add(entity, "Scalars", "scalars", "rerun.components.Scalar", column)

    def transforms(self, entity: str, xyz: np.ndarray, quat: np.ndarray, parent: str, child: str) -> None:
        """``Transform3D`` rows ``parent → child`` (translation, quaternion xyzw)."""
        n = self.n
        for component, ctype, data, width in (("translation", "Translation3D", xyz, 3),
                                               ("quaternion", "RotationQuat", quat, 4)):
            flat = pa.array(np.ascontiguousarray(data, dtype=np.float32).ravel())
            inner = pa.FixedSizeListArray.from_arrays(flat, type=_VEC[width])
            column = pa.ListArray.from_arrays(_offsets(n, 1), inner)
            self._add(entity, "Transform3D", component, f"rerun.components.{ctype}", column)
        for component, name in (("parent_frame", parent), ("child_frame", child)):
            self._add(entity, "Transform3D", component, "rerun.components.TransformFrameId", _frames(name, n))

    def send(self, rec: rr.RecordingStream) -> None:
        if len(self.arrays) > 1:
            rr.send_record_batch(pa.RecordBatch.from_arrays(self.arrays, schema=pa.schema(self.fields)),
                                 recording=rec)

    @staticmethod
    def joined(batches: list[_Batch]) -> list[_Batch]:
        """Batches of the same columns joined into one each (rows in the order given), in order of first use."""
        groups: dict[tuple[str, ...], list[_Batch]] = {}
        for batch in batches:
            key = tuple(f"{f.name}:{f.type}" for f in batch.fields)
            groups.setdefault(key, []).append(batch)
        out = []
        for group in groups.values():
            first = group[0]
            if len(group) > 1:
                first.n = sum(b.n for b in group)
                first.arrays = [pa.concat_arrays(list(column)) for column in zip(*(b.arrays for b in group),
                                                                                  strict=True)]
            out.append(first)
        return out


def _ns(t: np.ndarray | float) -> np.ndarray:
    """Sim time in integer ns, rounded (Rerun's own float conversion truncates: 2.05 s → 2049999999 ns)."""
    return np.round(np.asarray(t, dtype=float) * 1e9).astype(np.int64)


def _time(t: np.ndarray) -> list[rr.TimeColumn]:
    return [rr.TimeColumn(TIMELINE, duration=_ns(t).astype("timedelta64[ns]"))]


@dataclass
class Scene:
    """A Rerun recording being written; :meth:`segment` for every ≤ BLOCK_ROWS rows, then :meth:`close`."""

    path: Path
    info: SceneInfo
    spawn: bool = False
    # in memory instead of a file sink (``data`` after close): see write_comparison_rrd for why
    memory: bool = False
    rec: rr.RecordingStream = field(init=False)
    data: bytes = b""
    rows_done: int = 0
    segments: int = 0
    last: dict[str, Any] = field(default_factory=dict)
    corners: dict[str, tuple[list[str], np.ndarray]] = field(default_factory=dict)
    # for the V_s bound at the end: V_s at the first thinned row, the largest σ_max(M_x), the thinned times
    V0: float = float("nan")
    sigma_max: float = float("-inf")
    t_V: list[np.ndarray] = field(default_factory=list)
    V: list[np.ndarray] = field(default_factory=list)  # V_s at t_V, for V_s / bound
    #: segments per send of the signal batches (0: FLUSH_SEGMENTS, or 1 with a live viewer); a path strip holds
    #: min(this, PATH_SEGMENTS) segments
    flush_every: int = 0
    pending: list[_Batch] = field(default_factory=list)
    path_rows: dict[str, list[np.ndarray]] = field(default_factory=dict)  # the EE positions of the next strips
    path_start: tuple[int, float] | None = None  # (segment, t) the next strips start at

    def __post_init__(self) -> None:
        info = self.info
        if self.flush_every < 1:
            self.flush_every = 1 if self.spawn else FLUSH_SEGMENTS
        self.path_every = min(self.flush_every, PATH_SEGMENTS)
        tree, chunks = robot_chunks(info.robot)  # before any file exists: a mesh error leaves nothing behind
        self.tree_name = tree.name
        self.root = tree.root_link().name
        self.joints = urdf_joints(tree, info.joint_names)
        self.rec = rr.RecordingStream("darc", recording_id=info.run_id or None)
        self.rec.set_log_time_enabled(False)  # sim_time only: no wall-clock timelines, so a replay is identical
        self.rec.set_log_tick_enabled(False)
        blueprint = self.blueprint()
        if self.spawn:  # the file and a live viewer (spawned now, or already listening on the default port)
            try:
                self.rec.spawn(connect=False)
            except Exception as err:  # no viewer binary / no display: still write the file
                warnings.warn(f"could not spawn the Rerun viewer ({err}); writing {self.path.name} only", stacklevel=2)
            rr.set_sinks(rr.FileSink(str(self.path)), rr.GrpcSink(), default_blueprint=blueprint, recording=self.rec)
        elif self.memory:
            self._buffer = self.rec.memory_recording()
            self.rec.send_blueprint(blueprint, make_active=False, make_default=True)
        else:
            self.rec.save(self.path, default_blueprint=blueprint)
        rec = self.rec
        rec.send_chunks(chunks)
        if info.properties:
            rec.send_property("darc", rr.AnyValues(**info.properties))
        if info.config_toml:
            rec.send_property("config", rr.AnyValues(toml=info.config_toml))
        static = [
            ("tracking/position_mm", rr.SeriesLines(names=["x", "y", "z", "‖e_p‖"])),
            ("tracking/rotation_mrad", rr.SeriesLines(names=["x", "y", "z", "‖e_R‖"])),
            ("tracking/lyapunov/V_s", rr.SeriesLines(names=["V_s = ½ sᵀM_x s"])),
            ("tracking/lyapunov/bound", rr.SeriesLines(names=["§3-A bound"], colors=[(200, 40, 40)])),
            ("tracking/lyapunov/V_s_over_bound", rr.SeriesLines(names=["V_s / bound"])),
            ("tracking/lyapunov/log10_V_s", rr.SeriesLines(names=["log₁₀ V_s"])),
            ("tracking/lyapunov/log10_bound", rr.SeriesLines(names=["log₁₀ bound"], colors=[(200, 40, 40)])),
            ("tracking/lyapunov/one", rr.SeriesLines(names=["1: the bound"], colors=[(200, 40, 40)])),
            ("control/saturated", rr.SeriesLines(names=["saturated"])),
            ("ee/actual/pose", rr.CoordinateFrame("darc_ee_actual")),
            ("ee/actual/pose", rr.TransformAxes3D(0.08)),
            ("ee/desired/pose", rr.CoordinateFrame("darc_ee_desired")),
            ("ee/desired/pose", rr.TransformAxes3D(0.05)),
        ]
        for name in info.parameter_names:
            e = f"adaptation/{entity_part(name)}"
            static += [(f"{e}/estimate", rr.SeriesLines(names=[f"θ̂ {name}"])),
                       (f"{e}/true", rr.SeriesLines(names=[f"θ {name} (the plant's)"], colors=[(40, 170, 60)])),
                       (f"{e}/bounds", rr.SeriesLines(names=["θ_min", "θ_max"], colors=[(150, 150, 150)] * 2))]
        for j in info.joint_names:
            static += [(f"torque/{entity_part(j)}", rr.SeriesLines(names=["applied", "commanded"])),
                       (f"torque/{entity_part(j)}/limits", rr.SeriesLines(names=["+max", "−max"],
                                                                      colors=[(200, 40, 40)] * 2))]
        for entity, archetype in static:
            rec.log(entity, archetype, static=True)
        self._desired_path()

    def _desired_path(self) -> None:
        """The whole run's desired EE path, one static strip: there from the first frame, wider than the
        actual path (which lies within millimetres of it) so that both show."""
        path = self.info.desired_path
        if path is None:
            return
        path = np.asarray(path, dtype=np.float32).reshape(-1, 3)
        path = path[np.all(np.isfinite(path), axis=1)]
        if len(path) >= 2:
            self.rec.log("ee/desired/path", rr.LineStrips3D([path], radii=[DESIRED_RADIUS], colors=[DESIRED]),
                         rr.CoordinateFrame(self.root), static=True)

    def blueprint(self) -> rrb.Blueprint:
        """The viewer's layout: the robot beside tabs "Tracking", "Estimates" (if any θ̂), "Torques",
        "Certificate"; the 3-D eye from :attr:`SceneInfo.eye` (framing the robot and the path)."""
        info = self.info
        eye = None if info.eye is None else rrb.EyeControls3D(
            kind=rrb.Eye3DKind.Orbital, position=info.eye.position, look_target=info.eye.look_target,
            eye_up=info.eye.up)
        spatial = rrb.Spatial3DView(name="robot", origin=f"/robot/{self.tree_name}", contents=SPATIAL_CONTENTS,
                                    eye_controls=eye)
        tabs: list[Any] = [rrb.Vertical(
            rrb.TimeSeriesView(name="position error (mm)", origin="/tracking/position_mm"),
            rrb.TimeSeriesView(name="orientation error (mrad)", origin="/tracking/rotation_mrad"),
            name="Tracking",
        )]
        if info.parameter_names:
            # 22 small plots: a legend would cover each one, so the title names the parameter and the colours
            # (θ̂ its own, θ green, the bounds grey) are the series'
            views = [rrb.TimeSeriesView(name=n, origin=f"/adaptation/{entity_part(n)}",
                                        plot_legend=rrb.PlotLegend(visible=False)) for n in info.parameter_names]
            tabs.append(rrb.Grid(*views, name="Estimates"))
        torques = [rrb.TimeSeriesView(name=j, origin=f"/torque/{entity_part(j)}") for j in info.joint_names]
        tabs.append(rrb.Grid(*torques, rrb.TimeSeriesView(name="saturated", origin="/control/saturated"),
                             name="Torques"))
        lyapunov = "/tracking/lyapunov"
        if info.controller in BOUNDED:
            certificate = rrb.Vertical(
                rrb.TimeSeriesView(name=LOG_VIEW, origin=lyapunov,
                                   contents=[f"{lyapunov}/log10_V_s", f"{lyapunov}/log10_bound"]),
                rrb.TimeSeriesView(name="V_s / bound (the certificate holds while ≤ 1)", origin=lyapunov,
                                   contents=[f"{lyapunov}/V_s_over_bound", f"{lyapunov}/one"]),
                name="Certificate", row_shares=[3, 2])
        else:  # no bound to hold V_s to
            certificate = rrb.Vertical(rrb.TimeSeriesView(name="V_s", origin=lyapunov, contents=[f"{lyapunov}/V_s"]),
                                       name="Certificate")
        tabs.append(certificate)
        return rrb.Blueprint(rrb.Horizontal(spatial, rrb.Tabs(*tabs), column_shares=[2, 3]), collapse_panels=False)

    # one segment ----------------------------------------------------------
    def segment(self, rows: Rows, events: list[Event]) -> None:
        """Log ``rows`` (recorded rows ``rows_done … rows_done + n``) and the events in their time span."""
        info = self.info
        t = rows["t"]
        n = t.size
        if n == 0:
            self._events(events)
            return
        first = self.rows_done == 0
        fast = _Batch(t)  # every recorded row
        fast.scalars("tracking/position_mm", _with_norm(rows["e"][:, :3] * 1e3))
        fast.scalars("tracking/rotation_mrad", _with_norm(rows["e"][:, 3:] * 1e3))
        self.pending.append(fast)
        slow = slow_rows(self.rows_done, n, info.slow_every)
        if slow.size:
            batch = _Batch(t[slow])
            q = rows["q"][slow]
            for i, joint in enumerate(self.joints):
                xyz, quat = joint.transforms(q[:, i])
                batch.transforms(f"robot/joints/{entity_part(joint.name)}", xyz, quat, joint.parent, joint.child)
            for which, p, R in (("actual", rows["p"], rows["R"]), ("desired", rows["p_d"], rows["R_d"])):
                batch.transforms(f"ee/{which}/pose", p[slow], quaternions(R[slow]), self.root, f"darc_ee_{which}")
            for i, j in enumerate(info.joint_names):
                batch.scalars(f"torque/{entity_part(j)}",
                              np.column_stack([rows["tau"][slow, i], rows["tau_cmd"][slow, i]]))
            V, smax = rows["V_s"][slow], rows["sigma_max"][slow]
            batch.scalars("tracking/lyapunov/V_s", V)
            for k, name in enumerate(info.parameter_names):
                batch.scalars(f"adaptation/{entity_part(name)}/estimate", rows["theta_hat"][slow, k])
            self.pending.append(batch)
            if not self.t_V:
                self.V0 = float(V[0])
            self.sigma_max = float(np.max([self.sigma_max, np.max(smax)]))  # NaN propagates, as np.max over all
            self.t_V.append(t[slow])
            self.V.append(np.array(V))
        if self.path_start is None:  # a strip per flush: it appears with the first segment it holds
            self.path_start = (self.segments, float(t[0]))
        self.path_rows.setdefault("actual", []).append(np.array(rows["p"]))  # rows may live in a reused shm slot
        # piecewise-constant lines at their corners only: θ (pick/place), saturation
        truth = rows["theta_true"]
        self._corners("true", [f"adaptation/{entity_part(n)}/true" for n in info.parameter_names], t, truth, first)
        self._corners("saturated", ["control/saturated"], t, rows["saturated"].astype(float)[:, None], first)
        if first:
            self._limits(t[0])
        self._events(events)
        self.last["t"] = t[-1]
        self.rows_done += n
        self.segments += 1
        if self.segments % self.flush_every == 0:
            self._flush()
        if self.segments % self.path_every == 0:
            self._strips()

    def _flush(self) -> None:
        """Send the pending signal batches, those of the same columns (entities) as one."""
        pending, self.pending = self.pending, []
        for batch in _Batch.joined([b for b in pending if len(b.fields) > 1 and b.n]):
            batch.send(self.rec)

    def _strips(self) -> None:
        """Log the EE path strips of the segments since the last ones."""
        if self.path_start is None:
            return
        segment, t0 = self.path_start
        self.path_start = None
        self.rec.set_time(TIMELINE, duration=np.timedelta64(int(_ns(t0)), "ns"))
        for which, parts in self.path_rows.items():
            key = f"p_{which}"
            strip = np.vstack(([self.last[key]] if key in self.last else []) + parts)  # joined to the last strip
            self.rec.log(f"ee/{which}/path/{segment:04d}", rr.LineStrips3D([strip.astype(np.float32)],
                         radii=[ACTUAL_RADIUS], colors=[ACTUAL]),
                         rr.CoordinateFrame(self.root))
            self.last[key] = strip[-1].copy()
        self.path_rows = {}
        self.rec.reset_time()

    def _corners(self, group: str, entities: list[str], t: np.ndarray, values: np.ndarray, first: bool) -> None:
        """Columns of a piecewise-constant signal at the first row and both sides of each change."""
        if not entities:
            return
        prev = values[:1] if first else self.corners[group][1][None]
        changed = np.flatnonzero(np.any(values != np.vstack([prev, values[:-1]]), axis=1))
        at = sorted({*(changed - 1).tolist(), *changed.tolist(), *([0] if first else [])} - {-1})
        if at:
            batch = _Batch(t[at])
            for k, entity in enumerate(entities):
                batch.scalars(entity, values[at, k])
            self.pending.append(batch)
        self.corners[group] = (entities, values[-1].copy())

    def _limits(self, t: float) -> None:
        """Bounds and actuator limits: a row now and one at the end (a straight line between)."""
        info = self.info
        batch = _Batch(np.array([t]))
        for k, name in enumerate(info.parameter_names):
            batch.scalars(f"adaptation/{entity_part(name)}/bounds", np.array([[info.theta_min[k], info.theta_max[k]]]))
        for i, j in enumerate(info.joint_names):
            batch.scalars(f"torque/{entity_part(j)}/limits", np.array([[info.tau_max[i], -info.tau_max[i]]]))
        batch.send(self.rec)

    def _events(self, events: list[Event]) -> None:
        if events:
            self.rec.send_columns("events", _time(np.array([ev.t for ev in events])), rr.TextLog.columns(
                text=[f"[{ev.kind}] {ev.text}" for ev in events], level=[LEVELS.get(ev.level, "INFO")
                                                                         for ev in events]))

    # the end --------------------------------------------------------------
    def close(self, stop: Event) -> None:
        """Final rows of the constant lines, the V_s bound, the stop event; flush and write the footer."""
        try:
            info, rec = self.info, self.rec
            self._flush()
            self._strips()
            if self.rows_done:
                t_end = float(self.last["t"])
                self._limits(t_end)
                end = _Batch(np.array([t_end]))  # the last row of each piecewise-constant line
                for entities, values in self.corners.values():
                    for k, entity in enumerate(entities):
                        end.scalars(entity, values[k : k + 1])
                end.send(rec)
                if self.t_V and info.controller in BOUNDED:
                    lam = 2.0 * float(np.min(info.K)) / self.sigma_max
                    t0 = self.t_V[0][0]
                    for i in range(0, len(self.t_V), 100):  # ≤ 100 segments a send: no whole-run temporaries
                        t_V = np.concatenate(self.t_V[i : i + 100])
                        decay = np.exp(-lam * (t_V - t0))
                        bound = decay * self.V0 + (info.epsilon / lam) * (1.0 - decay)
                        rec.send_columns("tracking/lyapunov/bound", _time(t_V), rr.Scalars.columns(scalars=bound))
                        ratio = certificate_ratio(np.concatenate(self.V[i : i + 100]), bound)
                        shown = np.isfinite(ratio) & (t_V > t0)  # see certificate_ratio
                        if np.any(shown):
                            rec.send_columns("tracking/lyapunov/V_s_over_bound", _time(t_V[shown]),
                                             rr.Scalars.columns(scalars=ratio[shown]))
                        for name, y in zip(("log10_V_s", "log10_bound"),
                                           certificate_log10(np.concatenate(self.V[i : i + 100]), bound), strict=True):
                            # V_s = 0 has no logarithm: a gap, not a sample; the first sample is the bound's
                            # start, V_s(0) itself (≈ 1e-40 from a start on the reference), left out as for the ratio
                            kept = np.isfinite(y) & (t_V > t0)
                            if np.any(kept):
                                rec.send_columns(f"tracking/lyapunov/{name}", _time(t_V[kept]),
                                                 rr.Scalars.columns(scalars=y[kept]))
                    one = _Batch(np.array([t0, t_end]))  # the line the ratio stays under
                    one.scalars("tracking/lyapunov/one", np.ones(2))
                    one.send(rec)
            self._events([stop])
        finally:
            try:
                self.rec.flush(timeout_sec=5.0 if self.spawn else FLUSH_TIMEOUT_S)
            except RuntimeError as err:  # the live viewer went away; the file sink is flushed regardless
                warnings.warn(f"Rerun viewer: {err}", stacklevel=2)
            if self.memory:
                self.data = self._buffer.drain_as_bytes()  # before disconnect, which would drop it
            self.rec.disconnect()  # writes the .rrd footer


class RrdWorker:
    """The writer process's side: a :class:`Scene` fed segment by segment (see :class:`Worker`)."""

    def __init__(self, setup: dict[str, Any]) -> None:
        self.scene = Scene(Path(setup["path"]), setup["info"], spawn=setup["spawn"])
        self.last_t = 0.0

    def block(self, rows: Rows, events: list[Event]) -> None:
        rows = dict(rows)
        rows["saturated"] = np.asarray(rows["saturated"]) > 0.5
        if rows["t"].size:
            self.last_t = float(rows["t"][-1])
        self.scene.segment(rows, events)

    def close(self, stop: Event | None) -> None:
        if stop is None:
            stop = stop_event(self.last_t, "interrupted: the simulation process ended before finishing the recording")
        self.scene.close(stop)


def write_comparison_rrd(runs: list[tuple[str, RunData]], path: str | Path, *, every: int = 1) -> Path:
    """One Rerun recording with each run under its own prefix ``/runs/<id>/…`` (``darc compare --rrd``).

    Signals only (errors, estimates, torques, saturation), every ``every``-th row; the
    default blueprint overlays the runs: one view per error, per parameter, per joint.
    """
    path = Path(path)
    rec = rr.RecordingStream("darc-compare")
    rec.set_log_time_enabled(False)
    rec.set_log_tick_enabled(False)
    prefixes = [f"runs/{entity_part(run_id)}" for run_id, _ in runs]
    params = list(dict.fromkeys(n for _, run in runs for n in run.parameter_names))
    joints = list(dict.fromkeys(j for _, run in runs for j in run.joint_names))

    def overlay(name: str, suffix: str) -> rrb.TimeSeriesView:
        return rrb.TimeSeriesView(name=name, origin="/", contents=[f"/{p}/{suffix}" for p in prefixes])

    tabs: list[Any] = [rrb.Vertical(overlay("position error (mm)", "tracking/position_norm_mm"),
                                    overlay("orientation error (mrad)", "tracking/rotation_norm_mrad"),
                                    overlay("saturated", "control/saturated"), name="Tracking")]
    if params:
        tabs.append(rrb.Grid(*(overlay(n, f"adaptation/{entity_part(n)}") for n in params), name="Estimates"))
    tabs.append(rrb.Grid(*(overlay(j, f"torque/{entity_part(j)}") for j in joints), name="Torques"))
    # Into memory, then one plain write: Rerun's file sink, whose writer thread dies on a full disk,
    # sometimes never answers flush or disconnect again (measured: ~1 in 4 under a file-size limit).
    memory = rec.memory_recording()
    rec.send_blueprint(rrb.Blueprint(rrb.Tabs(*tabs)), make_active=False, make_default=True)
    try:
        for (run_id, run), prefix in zip(runs, prefixes, strict=True):
            for name, suffix in (("position_norm_mm", "‖e_p‖"), ("rotation_norm_mrad", "‖e_R‖")):
                rec.log(f"{prefix}/tracking/{name}", rr.SeriesLines(names=[f"{run_id} {suffix}"]), static=True)
            for n in run.parameter_names:
                rec.log(f"{prefix}/adaptation/{entity_part(n)}", rr.SeriesLines(names=[f"{run_id}"]), static=True)
            for j in run.joint_names:
                rec.log(f"{prefix}/torque/{entity_part(j)}", rr.SeriesLines(names=[f"{run_id}"]), static=True)
            n_rows = run.steps
            for a in range(0, n_rows, BLOCK_ROWS * every):
                sl = slice(a, min(n_rows, a + BLOCK_ROWS * every), every)
                e = run.arrays["e"][sl]
                batch = _Batch(run.arrays["t"][sl])
                batch.scalars(f"{prefix}/tracking/position_norm_mm", np.linalg.norm(e[:, :3], axis=1) * 1e3)
                batch.scalars(f"{prefix}/tracking/rotation_norm_mrad", np.linalg.norm(e[:, 3:], axis=1) * 1e3)
                batch.scalars(f"{prefix}/control/saturated", run.arrays["saturated"][sl].astype(float))
                for k, n in enumerate(run.parameter_names):
                    batch.scalars(f"{prefix}/adaptation/{entity_part(n)}", run.arrays["theta_hat"][sl, k])
                for i, j in enumerate(run.joint_names):
                    batch.scalars(f"{prefix}/torque/{entity_part(j)}", run.arrays["tau"][sl, i])
                batch.send(rec)
    finally:
        rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
    data = memory.drain_as_bytes()
    rec.disconnect()
    with atomic_write(path) as (tmp,):  # a failed write leaves whatever was at path
        tmp.write_bytes(data)
    return path
