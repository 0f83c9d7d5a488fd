"""``run.mcap``: the run's source of truth (docs/design.md §6), and :func:`read_mcap` to read it back.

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

**Cost** (measured, 60 s of 1 kHz darc on ur5: ``benchmarks/recorders.py``). A
Python MCAP writer pays ≈ 3.4 µs per message (NOTES.md): 7 messages per step would
add ≈ 45% to a 50 µs loop. Here every message of a channel has one byte layout
(doubles are fixed 8-byte fields, the constants are the same bytes in every message), so a
block of 1000 steps is encoded at once with NumPy into a kept buffer whose constant
bytes never change: only the doubles are written, column by column (≈ 1.5 µs per
step for all 7 channels). Chunks (one per block, zstd level 1: ≈ 3 µs per step,
≈ 1.25 kB per step; 60 s with the 3-D channels ≈ 78 MB, of which the 3-D channels
≈ 3.4 MB and the UR5 meshes, a chunk of their own ahead of the first block, 2 MB),
message indexes, chunk indexes, statistics and
summary are written here with the ``mcap`` library's record classes, except the
per-message records and message indexes, which are NumPy arrays too. In all ≈ 5 µs
per step of CPU. That work runs in a writer process (:class:`~darc_cli.recorders.worker.Worker`)
fed through shared memory — python-zstandard holds the GIL while it compresses, so a
thread would not overlap — and the loop pays one copy per block (≈ 0.3 µs per step).
The same fixed layout makes :func:`read_mcap` a NumPy reshape per channel after
:mod:`~darc_cli.recorders.mcap_container` has read and verified the records (every CRC
and index the format offers; ≈ 2 s for 60 s of data); a message that departs from it
is reported, not guessed at. Floats are float64 throughout: a read-back equals the
trace bit for bit, or the file is refused as damaged / truncated.

**Why not the Foxglove SDK's MCAP writer** (``foxglove.open_mcap``, Rust core; measured
with ``benchmarks/foxglove_writer.py`` on this 2-core machine while ~7 other jobs ran:
read as ratios). Logging darc's pre-encoded messages through raw SDK channels costs
17.8 µs of CPU per step (7 messages: ≈ 2.5 µs each, ≈ 1 µs on an idle machine), against
6.9 µs per step for everything this module's container code does (records, chunks,
indexes, summary; 10.5 µs with the block encoding, which the SDK would need as well:
21.3). The SDK takes one Python call per message; this writer one NumPy pass per
block of 7000. With the SDK the writer process would need twice the CPU (it keeps up
with a 50 µs loop on a free core, not on a busy machine) and chunk boundaries would
follow its 1 MB chunk size instead of darc's blocks, which :func:`read_mcap`'s salvage
reports by. So the container stays hand-written; the SDK serves ``--live foxglove``
(:mod:`~darc_cli.recorders.live`), where one call per message at 100 Hz is cheap.
"""

from __future__ import annotations

import json
import math
import os
import struct
import time
import zlib
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import zstandard
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2
from mcap.data_stream import RecordBuilder
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from darc_cli.errors import DarcError
from darc_cli.recorders.mcap_container import Contents, DamagedError, looks_like_mcap, read_records
from darc_cli.recorders.rows import (
    BLOCK_ROWS,
    Rows,
    block_events,
    block_rows,
    context_metadata,
    measured_bytes,
    row_shapes,
)
from darc_cli.recorders.rundata import Event, RunData, quaternions, stop_event, stop_reason_of
from darc_cli.recorders.worker import WorkerRecorder

if TYPE_CHECKING:  # the writer process imports this module without the simulation stack
    from darc_cli.config import RunConfig
    from darc_cli.loop import Trace
    from darc_cli.recorders import RunContext

__all__ = ["McapRecorder", "read_mcap"]

MAGIC = bytes((137, 77, 67, 65, 80, 48, 13, 10))
PROFILE = ""  # no ROS profile: plain protobuf channels
OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX = 0x05, 0x06, 0x07
SUMMARY_GROUPS = (0x03, 0x04, 0x0B, 0x08, 0x0A, 0x0D)  # schema, channel, statistics, chunk/attachment/metadata index

# --------------------------------------------------------------------------
# schemas: one table drives the protobuf descriptors, the encoder and the decoder
# --------------------------------------------------------------------------

VEC3, QUAT, POSE = "foxglove.Vector3", "foxglove.Quaternion", "foxglove.Pose"
#: message → fields ``(name, number, kind)``; kind is double, doubles (packed repeated),
#: bool, string, strings (repeated) or a message name.
MESSAGES: dict[str, tuple[tuple[str, int, str], ...]] = {
    VEC3: (("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double")),
    QUAT: (("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double"), ("w", 4, "double")),
    POSE: (("position", 1, VEC3), ("orientation", 2, QUAT)),
    "darc.JointState": (
        ("t", 1, "double"),
        ("name", 2, "strings"),
        ("position", 3, "doubles"),
        ("velocity", 4, "doubles"),
        ("effort", 5, "doubles"),
        ("effort_command", 6, "doubles"),
        ("position_measured", 7, "doubles"),
        ("velocity_measured", 8, "doubles"),
        ("effort_limit", 9, "doubles"),
    ),
    "darc.EndEffector": (
        ("t", 1, "double"),
        ("frame_id", 2, "string"),
        ("pose", 3, POSE),
        ("linear_velocity", 4, VEC3),
        ("angular_velocity", 5, VEC3),
        ("rotation_matrix", 6, "doubles"),
    ),
    "darc.TrackingError": (
        ("t", 1, "double"),
        ("e", 2, "doubles"),
        ("e_dot", 3, "doubles"),
        ("s", 4, "doubles"),
        ("position_error_mm", 5, VEC3),
        ("position_error_norm_mm", 6, "double"),
        ("rotation_error_norm_mrad", 7, "double"),
        ("s_norm", 8, "double"),
    ),
    "darc.Control": (
        ("t", 1, "double"),
        ("F", 2, "doubles"),
        ("F_a", 3, "doubles"),
        ("F_s1", 4, "doubles"),
        ("F_s2", 5, "doubles"),
        ("tau", 6, "doubles"),
        ("saturated", 7, "bool"),
    ),
    "darc.Adaptation": (
        ("t", 1, "double"),
        ("name", 2, "strings"),
        ("theta_hat", 3, "doubles"),
        ("theta_true", 4, "doubles"),
        ("theta_min", 5, "doubles"),
        ("theta_max", 6, "doubles"),
        ("error_norm", 7, "double"),
    ),
    "darc.Disturbance": (("t", 1, "double"), ("force", 2, VEC3), ("torque", 3, VEC3)),
}
LOG = "foxglove.Log"
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4}

#: topic → schema, in channel-id order
TOPICS = {
    "/joint_state": "darc.JointState",
    "/ee/actual": "darc.EndEffector",
    "/ee/desired": "darc.EndEffector",
    "/tracking_error": "darc.TrackingError",
    "/control": "darc.Control",
    "/adaptation": "darc.Adaptation",
    "/disturbance": "darc.Disturbance",
    "/events": LOG,
}

_FD = descriptor_pb2.FieldDescriptorProto
_SCALAR = {"double": _FD.TYPE_DOUBLE, "doubles": _FD.TYPE_DOUBLE, "bool": _FD.TYPE_BOOL,
           "string": _FD.TYPE_STRING, "strings": _FD.TYPE_STRING}


def _message_proto(full_name: str) -> descriptor_pb2.DescriptorProto:
    msg = descriptor_pb2.DescriptorProto(name=full_name.rsplit(".", 1)[1])
    for name, number, kind in MESSAGES[full_name]:
        f = msg.field.add(name=name, number=number, json_name=name)
        f.label = _FD.LABEL_REPEATED if kind in ("doubles", "strings") else _FD.LABEL_OPTIONAL
        if kind in _SCALAR:
            f.type = _SCALAR[kind]
        else:
            f.type, f.type_name = _FD.TYPE_MESSAGE, "." + kind
    return msg


def _log_proto() -> descriptor_pb2.DescriptorProto:
    """``foxglove.Log`` with Foxglove's field numbers (so its Log panel shows ``/events``)."""
    msg = descriptor_pb2.DescriptorProto(name="Log")
    level = msg.enum_type.add(name="Level")
    for name, number in (("UNKNOWN", 0), ("DEBUG", 1), ("INFO", 2), ("WARNING", 3), ("ERROR", 4), ("FATAL", 5)):
        level.value.add(name=name, number=number)
    opt = _FD.LABEL_OPTIONAL
    msg.field.add(name="timestamp", number=1, label=opt, type=_FD.TYPE_MESSAGE, type_name=".google.protobuf.Timestamp")
    msg.field.add(name="level", number=2, label=opt, type=_FD.TYPE_ENUM, type_name=".foxglove.Log.Level")
    msg.field.add(name="message", number=3, label=opt, type=_FD.TYPE_STRING)
    msg.field.add(name="name", number=4, label=opt, type=_FD.TYPE_STRING)
    msg.field.add(name="file", number=5, label=opt, type=_FD.TYPE_STRING)
    msg.field.add(name="line", number=6, label=opt, type=_FD.TYPE_FIXED32)
    return msg


@cache
def _file_descriptor_set() -> descriptor_pb2.FileDescriptorSet:
    """Every schema of the recording, built at run time (no protoc)."""
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    fox = descriptor_pb2.FileDescriptorProto(
        name="foxglove/darc_subset.proto", package="foxglove", syntax="proto3", dependency=[ts.name]
    )
    fox.message_type.extend([_message_proto(VEC3), _message_proto(QUAT), _message_proto(POSE), _log_proto()])
    darc = descriptor_pb2.FileDescriptorProto(
        name="darc/recording.proto", package="darc", syntax="proto3", dependency=[fox.name]
    )
    darc.message_type.extend(_message_proto(m) for m in MESSAGES if m.startswith("darc."))
    return descriptor_pb2.FileDescriptorSet(file=[ts, fox, darc])


@cache
def _message_class(full_name: str) -> type:
    pool = descriptor_pool.DescriptorPool()
    for f in _file_descriptor_set().file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))


# --------------------------------------------------------------------------
# fixed-layout encoding of one message type
# --------------------------------------------------------------------------


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


@dataclass
class _Layout:
    """One message type for one run: constant bytes plus the byte offsets of every double."""

    template: bytes
    doubles: dict[str, np.ndarray] = field(default_factory=dict)  # field path → byte offsets
    bools: dict[str, int] = field(default_factory=dict)


#: Fields that never change within a run: only in the first message of each chunk.
CONSTANT = frozenset({"name", "frame_id", "effort_limit", "theta_min", "theta_max"})


def _layout(full_name: str, counts: dict[str, int], strings: dict[str, Any], prefix: str = "",
            lean: bool = False) -> _Layout:
    """Encode ``full_name`` with every field present (``lean``: but the CONSTANT ones); doubles left zero,
    their offsets recorded."""
    out = bytearray()
    lay = _Layout(b"")
    for name, number, kind in MESSAGES[full_name]:
        path = prefix + name
        if lean and not prefix and name in CONSTANT:
            continue
        if kind == "double":
            out += _varint(number << 3 | 1)
            lay.doubles[path] = np.array([len(out)])
            out += bytes(8)
        elif kind == "doubles":
            n = counts[path]
            if n:
                out += _varint(number << 3 | 2) + _varint(8 * n)
                lay.doubles[path] = len(out) + 8 * np.arange(n)
                out += bytes(8 * n)
        elif kind == "bool":
            out += _varint(number << 3)
            lay.bools[path] = len(out)
            out += b"\x00"
        elif kind in ("string", "strings"):
            values = strings[path]
            for text in [values] if kind == "string" else values:
                data = text.encode()
                out += _varint(number << 3 | 2) + _varint(len(data)) + data
        else:
            sub = _layout(kind, counts, strings, prefix=path + ".")
            out += _varint(number << 3 | 2) + _varint(len(sub.template))
            base = len(out)
            out += sub.template
            lay.doubles |= {k: v + base for k, v in sub.doubles.items()}
            lay.bools |= {k: v + base for k, v in sub.bools.items()}
    lay.template = bytes(out)
    return lay


def _group_vectors(lay: _Layout) -> dict[str, np.ndarray]:
    """Foxglove Vector3/Quaternion/Pose sub-fields joined into arrays: ``pose.position`` → 3 offsets."""
    out: dict[str, list[int]] = {}
    for path, offsets in lay.doubles.items():
        head, _, leaf = path.rpartition(".")
        if head and leaf in "xyzw" and len(leaf) == 1:
            out.setdefault(head, []).extend(int(o) for o in offsets)
        else:
            out[path] = [int(o) for o in offsets]
    return {k: np.array(v) for k, v in out.items()}


# --------------------------------------------------------------------------
# what each channel carries, from a block of trace rows
# --------------------------------------------------------------------------


_Fill = Callable[[Rows], dict[str, np.ndarray]]


def _fill_joint_state(r: Rows) -> dict[str, np.ndarray]:
    n = r["t"].shape[0]
    return {"t": r["t"], "position": r["q"], "velocity": r["v"], "effort": r["tau"], "effort_command": r["tau_cmd"],
            "position_measured": r["q_meas"], "velocity_measured": r["v_meas"],
            "effort_limit": np.broadcast_to(r["tau_max"], (n, r["tau_max"].size))}


def _ee(t: np.ndarray, p: np.ndarray, R: np.ndarray, twist: np.ndarray) -> dict[str, np.ndarray]:
    return {"t": t, "pose.position": p, "pose.orientation": quaternions(R), "linear_velocity": twist[:, :3],
            "angular_velocity": twist[:, 3:], "rotation_matrix": R.reshape(-1, 9)}


def _fill_tracking(r: Rows) -> dict[str, np.ndarray]:
    e = r["e"]
    return {"t": r["t"], "e": e, "e_dot": r["e_dot"], "s": r["s"], "position_error_mm": e[:, :3] * 1e3,
            "position_error_norm_mm": np.linalg.norm(e[:, :3], axis=1) * 1e3,
            "rotation_error_norm_mrad": np.linalg.norm(e[:, 3:], axis=1) * 1e3,
            "s_norm": np.linalg.norm(r["s"], axis=1)}


def _fill_adaptation(r: Rows) -> dict[str, np.ndarray]:
    n, p = r["theta_hat"].shape
    return {"t": r["t"], "theta_hat": r["theta_hat"], "theta_true": r["theta_true"],
            "theta_min": np.broadcast_to(r["theta_min"], (n, p)), "theta_max": np.broadcast_to(r["theta_max"], (n, p)),
            "error_norm": np.linalg.norm(r["theta_hat"] - r["theta_true"], axis=1)}


FILLS: dict[str, _Fill] = {
    "/joint_state": _fill_joint_state,
    "/ee/actual": lambda r: _ee(r["t"], r["p"], r["R"], r["xd_dot"] - r["e_dot"]),
    "/ee/desired": lambda r: _ee(r["t"], r["p_d"], r["R_d"], r["xd_dot"]),
    "/tracking_error": _fill_tracking,
    "/control": lambda r: {"t": r["t"], "F": r["F"], "F_a": r["F_a"], "F_s1": r["F_s1"], "F_s2": r["F_s2"],
                           "tau": r["tau"], "saturated": r["saturated"]},
    "/adaptation": _fill_adaptation,
    "/disturbance": lambda r: {"t": r["t"], "force": r["d"][:, :3], "torque": r["d"][:, 3:]},
}


AXES = ("x", "y", "z", "rx", "ry", "rz")  # a 6-vector: linear then angular, world frame


def channel_names(topic: str, joints: tuple[str, ...], parameters: tuple[str, ...]) -> dict[str, str]:
    """Channel metadata naming what every element of every array field of ``topic`` is: ``frame_id`` and
    ``names`` (JSON, field → element names), so a message read alone is never a row of bare numbers."""
    J, P, six, xyz = list(joints), list(parameters), list(AXES), ["x", "y", "z"]
    names: dict[str, list[str]] = {
        "/joint_state": dict.fromkeys(("position", "velocity", "effort", "effort_command", "position_measured",
                                       "velocity_measured", "effort_limit"), J),
        "/ee/actual": {"rotation_matrix": [f"R{i}{j}" for i in range(3) for j in range(3)]},
        "/ee/desired": {"rotation_matrix": [f"R{i}{j}" for i in range(3) for j in range(3)]},
        "/tracking_error": {"e": six, "e_dot": six, "s": six, "position_error_mm": xyz},
        "/control": {"F": six, "F_a": six, "F_s1": six, "F_s2": six, "tau": J},
        "/adaptation": dict.fromkeys(("theta_hat", "theta_true", "theta_min", "theta_max"), P),
        "/disturbance": {"force": xyz, "torque": xyz},
    }.get(topic, {})
    return {"frame_id": "world", "names": json.dumps(names)}


# --------------------------------------------------------------------------
# block encoder: all channels of N steps as one (N, W) byte array
# --------------------------------------------------------------------------


class _RowLayout:
    """One step's MCAP Message records side by side, one per channel: constant bytes and value offsets."""

    HEADER = 1 + 8 + 2 + 4 + 8 + 8  # opcode, record length, channel id, sequence, log time, publish time

    def __init__(self, layouts: dict[int, tuple[str, _Layout]]) -> None:
        row = bytearray()
        self.channels: list[tuple[int, str, int, dict[str, np.ndarray], dict[str, int]]] = []
        for channel_id, (topic, lay) in layouts.items():
            start = len(row)
            row += struct.pack("<BQHIQQ", OP_MESSAGE, self.HEADER - 9 + len(lay.template), channel_id, 0, 0, 0)
            row += lay.template
            base = start + self.HEADER
            doubles = {k: v + base for k, v in _group_vectors(lay).items()}
            bools = {k: v + base for k, v in lay.bools.items()}
            self.channels.append((channel_id, topic, start, doubles, bools))
        self.row = np.frombuffer(bytes(row), dtype=np.uint8)
        self.width = self.row.size
        self.starts = {cid: start for cid, _t, start, _d, _b in self.channels}

    def fill(self, buf: np.ndarray, values: dict[str, dict[str, np.ndarray]], seq: np.ndarray, log_ns: np.ndarray,
             rows: slice) -> None:
        """Write the varying bytes of ``rows`` of the block into ``buf`` (m, width); the constant ones are there."""
        m = buf.shape[0]
        seq_b = seq[rows].astype("<u4").view(np.uint8).reshape(m, 4)
        time_b = log_ns[rows].astype("<u8").view(np.uint8).reshape(m, 8)
        for _cid, topic, start, doubles, bools in self.channels:
            buf[:, start + 11 : start + 15] = seq_b
            buf[:, start + 15 : start + 23] = time_b
            buf[:, start + 23 : start + 31] = time_b
            channel = values[topic]
            for path, offsets in doubles.items():
                v = np.ascontiguousarray(channel[path][rows], dtype="<f8").reshape(m, -1).view(np.uint8)
                if offsets.size == 1 or offsets[-1] - offsets[0] == 8 * (offsets.size - 1):
                    buf[:, offsets[0] : offsets[0] + 8 * offsets.size] = v
                else:
                    for i, o in enumerate(offsets):
                        buf[:, o : o + 8] = v[:, 8 * i : 8 * i + 8]
            for path, o in bools.items():
                buf[:, o] = np.asarray(channel[path][rows], dtype=bool)


class _BlockEncoder:
    """A block of steps as one byte string of Message records, in step order.

    The first step of a block carries every field; the others leave out the fields
    that never change within a run (names, frame ids, bounds, limits: ``CONSTANT``),
    a third of the bytes. A buffer holding the constant bytes is kept between blocks,
    so a block costs only the writes of its varying values.
    """

    def __init__(self, full: dict[int, tuple[str, _Layout]], lean: dict[int, tuple[str, _Layout]],
                 max_rows: int) -> None:
        self.full, self.lean = _RowLayout(full), _RowLayout(lean)
        self.max_rows = max_rows
        self.blob = np.concatenate([self.full.row, np.tile(self.lean.row, max(max_rows - 1, 0))])

    def encode(self, rows: Rows, seq: np.ndarray, log_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict]:
        """``(records, row_offsets, channel_offsets)``: the bytes, where each step starts, where each channel's
        record starts within a step (one array per channel)."""
        n = seq.size
        if n > self.max_rows:
            raise ValueError(f"a block of {n} rows is over the encoder's {self.max_rows}")
        wf, wl = self.full.width, self.lean.width
        blob = self.blob[: wf + (n - 1) * wl]
        values = {topic: FILLS[topic](rows) for _c, topic, *_ in self.full.channels}
        self.full.fill(blob[:wf].reshape(1, wf), values, seq, log_ns, slice(0, 1))
        if n > 1:
            self.lean.fill(blob[wf:].reshape(n - 1, wl), values, seq, log_ns, slice(1, n))
        row_offsets = np.concatenate([[0], wf + wl * np.arange(n - 1, dtype=np.int64)])
        first = np.arange(n) == 0
        channel_offsets = {cid: np.where(first, self.full.starts[cid], self.lean.starts[cid])
                           for cid in self.full.starts}
        return blob, row_offsets, channel_offsets


def _log_message(event: Event) -> bytes:
    cls = _message_class(LOG)
    sec, nsec = divmod(round(event.t * 1e9), 1_000_000_000)
    msg = cls(level=LOG_LEVELS.get(event.level, 2), message=event.text, name=f"darc.{event.kind}")
    msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec
    return msg.SerializeToString()


def _record(rec: Any) -> bytes:
    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


# --------------------------------------------------------------------------
# the file: data section streamed chunk by chunk, summary at the end
# --------------------------------------------------------------------------


class _McapFile:
    """An MCAP file written in whole chunks (one per block of steps)."""

    def __init__(self, path: Path, *, level: int, library: str) -> None:
        self.stream = open(path, "wb")  # closed in close()
        self.level = level
        self.schemas: list[Schema] = []
        self.channels: list[Channel] = []
        # the summary's chunk indexes, as the records they will be: a few hundred bytes per chunk, where
        # ChunkIndex objects cost ≈ 1 kB each (an hour-long run writes 3600 chunks)
        self.chunk_index_records = bytearray()
        self.attachment_indexes: list[AttachmentIndex] = []
        self.metadata_indexes: list[MetadataIndex] = []
        self.stats = Statistics(message_count=0, schema_count=0, channel_count=0, attachment_count=0,
                                metadata_count=0, chunk_count=0, message_start_time=0, message_end_time=0,
                                channel_message_counts=defaultdict(int))
        self.compressor = zstandard.ZstdCompressor(level=level)
        self.data_crc = 0  # CRC of the data section (MCAP's DataEnd): a reader can check every byte before it
        self._write(MAGIC)
        self._write(_record(Header(profile=PROFILE, library=library)))

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        self.data_crc = zlib.crc32(data, self.data_crc)
        self.stream.write(data)

    # records outside chunks
    def add_schema(self, name: str, data: bytes) -> int:
        schema = Schema(id=len(self.schemas) + 1, name=name, encoding="protobuf", data=data)
        self.schemas.append(schema)
        self.stats.schema_count += 1
        self._write(_record(schema))
        return schema.id

    def add_channel(self, topic: str, schema_id: int, metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self.channels) + 1, topic=topic, message_encoding="protobuf", schema_id=schema_id,
                          metadata=metadata)
        self.channels.append(channel)
        self.stats.channel_count += 1
        self._write(_record(channel))
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        data_bytes = _record(Metadata(name=name, metadata=data))
        self.metadata_indexes.append(MetadataIndex(offset=self.stream.tell(), length=len(data_bytes), name=name))
        self.stats.metadata_count += 1
        self._write(data_bytes)

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        now = time.time_ns()
        att = Attachment(create_time=now, log_time=0, name=name, media_type=media_type, data=data)
        data_bytes = _record(att)
        self.attachment_indexes.append(
            AttachmentIndex(offset=self.stream.tell(), length=len(data_bytes), create_time=now, log_time=0,
                            data_size=len(data), name=name, media_type=media_type)
        )
        self.stats.attachment_count += 1
        self._write(data_bytes)

    # chunks
    def add_chunk(self, records: bytes | memoryview, index: dict[int, tuple[np.ndarray, np.ndarray]],
                  level: int | None = None) -> None:
        """``records``: concatenated Message records; ``index``: channel → (log times, offsets in records);
        ``level``: a zstd level other than the file's for this chunk."""
        start = min(int(times[0]) for times, _ in index.values())
        end = max(int(times[-1]) for times, _ in index.values())
        st = self.stats
        if st.message_count == 0:
            st.message_start_time = start
        st.message_start_time, st.message_end_time = min(st.message_start_time, start), max(st.message_end_time, end)
        for cid, (times, _) in index.items():
            st.channel_message_counts[cid] += times.size
            st.message_count += times.size
        st.chunk_count += 1
        compressor = self.compressor if level is None else zstandard.ZstdCompressor(level=level)
        compressed = compressor.compress(records)
        size = memoryview(records).nbytes
        chunk = Chunk(message_start_time=start, message_end_time=end, uncompressed_size=size,
                      uncompressed_crc=zlib.crc32(records), compression="zstd", data=compressed)
        chunk_bytes = _record(chunk)
        chunk_offset = self.stream.tell()
        self._write(chunk_bytes)
        index_start = self.stream.tell()
        offsets: dict[int, int] = {}
        parts = []
        pos = index_start
        for cid in sorted(index):
            times, offs = index[cid]
            entries = np.empty((times.size, 2), dtype="<u8")
            entries[:, 0], entries[:, 1] = times, offs
            body = struct.pack("<HI", cid, entries.nbytes) + entries.tobytes()
            part = struct.pack("<BQ", OP_MESSAGE_INDEX, len(body)) + body
            offsets[cid] = pos
            pos += len(part)
            parts.append(part)
        self._write(b"".join(parts))
        self.chunk_index_records += _record(
            ChunkIndex(message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
                       chunk_length=len(chunk_bytes), message_index_offsets=offsets,
                       message_index_length=pos - index_start, compression="zstd",
                       compressed_size=len(compressed), uncompressed_size=size)
        )

    def close(self) -> None:
        """Data end, summary (schemas, channels, statistics, indexes), summary offsets, footer; always closes."""
        try:
            self.stream.write(_record(DataEnd(data_section_crc=self.data_crc)))
            summary_start = self.stream.tell()
            groups: list[tuple[int, bytes | bytearray]] = [
                (0x03, b"".join(_record(x) for x in self.schemas)), (0x04, b"".join(_record(x) for x in self.channels)),
                (0x0B, _record(self.stats)), (0x08, self.chunk_index_records),
                (0x0A, b"".join(_record(x) for x in self.attachment_indexes)),
                (0x0D, b"".join(_record(x) for x in self.metadata_indexes)),
            ]
            summary = bytearray()
            offsets = []
            for opcode, group in groups:
                if not group:
                    continue
                offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + len(summary),
                                             group_length=len(group)))
                summary += group
            offset_start = summary_start + len(summary)
            summary += b"".join(_record(x) for x in offsets)
            crc = zlib.crc32(summary)
            crc = zlib.crc32(struct.pack("<BQQQ", 0x02, 20, summary_start, offset_start), crc)
            self.stream.write(summary)
            self.stream.write(_record(Footer(summary_start=summary_start, summary_offset_start=offset_start,
                                             summary_crc=crc)))
            self.stream.write(MAGIC)
        finally:
            self.stream.close()


# --------------------------------------------------------------------------
# the recorder
# --------------------------------------------------------------------------


def topic_layouts(joints: tuple[str, ...], names: tuple[str, ...]) -> dict[str, _Layout]:
    """The byte layout of every darc data channel of a run (no /adaptation without parameters)."""
    n_theta = len(names)
    counts = {"position": 6, "velocity": 6, "effort": 6, "effort_command": 6, "position_measured": 6,
              "velocity_measured": 6, "effort_limit": 6, "rotation_matrix": 9, "e": 6, "e_dot": 6, "s": 6,
              "F": 6, "F_a": 6, "F_s1": 6, "F_s2": 6, "tau": 6, "theta_hat": n_theta, "theta_true": n_theta,
              "theta_min": n_theta, "theta_max": n_theta}
    strings = {"name": joints, "frame_id": "world"}
    out = {}
    for topic, schema in TOPICS.items():
        if topic == "/events" or (topic == "/adaptation" and n_theta == 0):
            continue
        out[topic] = _layout(schema, counts, strings | ({"name": names} if topic == "/adaptation" else {}))
    return out


def channel_metadata(topic: str, joints: tuple[str, ...], names: tuple[str, ...],
                     setup: dict[str, Any]) -> dict[str, str]:
    """A darc channel's metadata: rate, decimation, and what each array element is (:func:`channel_names`)."""
    meta = {"decimate": str(setup["decimate"]), "rate_hz": f"{setup['rate']:g}"}
    if topic == "/adaptation":
        meta["parameter_names"] = json.dumps(list(names))
    return meta | channel_names(topic, joints, names)


class _McapWriter:
    """The whole file from plain data: used in-process or in the writer process (:class:`Worker`).

    ``setup`` holds only picklable values (no robot, no trace), see :meth:`McapRecorder.start`.
    """

    def __init__(self, setup: dict[str, Any]) -> None:
        self.file = _McapFile(Path(setup["path"]), level=setup["level"], library=setup["library"])
        f = self.file
        joints, names = tuple(setup["joints"]), tuple(setup["parameter_names"])
        descriptor = _file_descriptor_set().SerializeToString()
        schema_ids: dict[str, int] = {}
        layouts: dict[int, tuple[str, _Layout]] = {}
        self.event_channel = 0
        by_topic = topic_layouts(joints, names)
        for topic, schema in TOPICS.items():
            if topic != "/events" and topic not in by_topic:
                continue  # controllers without an estimate have no adaptation channel
            if schema not in schema_ids:
                schema_ids[schema] = f.add_schema(schema, descriptor)
            cid = f.add_channel(topic, schema_ids[schema], channel_metadata(topic, joints, names, setup))
            if topic == "/events":
                self.event_channel = cid
            else:
                layouts[cid] = (topic, by_topic[topic])
        lean = layouts  # every message carries its names, frame ids, bounds and limits
        self.encoder = _BlockEncoder(layouts, lean, max_rows=BLOCK_ROWS)
        self.view: Any = None  # the 3-D channels (foxglove_view), when the setup asks for them
        self.view_channels: dict[str, int] = {}
        self.view_seq: dict[int, int] = defaultdict(int)
        if setup.get("view"):
            from darc_cli.recorders.foxglove_view import VIEW_TOPICS, View, schema_data

            self.view = View(setup["view"])
            for topic, schema in VIEW_TOPICS.items():
                if schema not in schema_ids:
                    schema_ids[schema] = f.add_schema(schema, schema_data(schema))
                self.view_channels[topic] = f.add_channel(topic, schema_ids[schema], self.view.channel_metadata(topic))
        f.add_metadata("darc", setup["metadata"])
        for name, media_type, data in setup["attachments"]:
            f.add_attachment(name, media_type, data)
        self.static = {k: np.asarray(v, dtype=float) for k, v in setup["static"].items()}
        self.seq_events = 0
        self.last_t = 0.0

    def block(self, rows: Rows, events: list[Event]) -> None:
        """One chunk: ``rows`` (with ``seq``, the control step of each row) and the events of its time span."""
        t = rows["t"]
        if t.size:
            self.last_t = float(t[-1])
        if events:
            self.last_t = max(self.last_t, events[-1].t)
        if t.size == 0:
            if events:
                self._events_only(events)
            return
        rows = dict(rows) | self.static
        sat = np.asarray(rows["saturated"])
        rows["saturated"] = sat if sat.dtype == bool else sat > 0.5  # the writer process gets 0/1 floats
        log_ns = np.round(t * 1e9).astype(np.uint64)
        blob, row_offsets, channel_offsets = self.encoder.encode(rows, np.asarray(rows["seq"]).astype(np.uint32),
                                                                 log_ns)
        extras = [(round(ev.t * 1e9), self.event_channel, rec)
                  for ev, rec in zip(events, self._event_records(events), strict=True)]
        if self.view is not None:
            if not self.view_seq:  # the robot's meshes: megabytes, so a chunk of their own ahead of the steps
                self._extras_only([(ns, self.view_channels[topic], self._view_record(self.view_channels[topic], ns,
                                                                                      data))
                                   for ns, topic, data in self.view.first()], level=max(self.file.level, 1))
                self.view.release_desired_path()  # drawn once: an hour's path at 100 Hz is 9 MB
            extras += [(ns, self.view_channels[topic], self._view_record(self.view_channels[topic], ns, data))
                       for ns, topic, data in self.view.block(rows, log_ns)]
            extras.sort(key=lambda x: x[0])  # stable: events before the 3-D messages of the same time
        self._chunk(blob, row_offsets, channel_offsets, log_ns, extras)

    def _view_record(self, cid: int, ns: int, data: bytes) -> bytes:
        seq = self.view_seq[cid]
        self.view_seq[cid] = seq + 1
        return struct.pack("<BQHIQQ", OP_MESSAGE, 2 + 4 + 8 + 8 + len(data), cid, seq, ns, ns) + data

    def flush(self) -> None:
        """Hand what is written so far to the OS (the writer process does before it acknowledges a block)."""
        self.file.stream.flush()

    def close(self, end: tuple[Event, dict[str, str]] | None) -> None:
        """The stop event (last), the result metadata, the summary; ``None``: the run vanished mid-way."""
        try:
            if end is None:
                end = (stop_event(self.last_t, "interrupted: the simulation process ended before finishing the "
                                              "recording"), {"status": "incomplete"})
            stop, result = end
            self._events_only([stop])
            self.file.add_metadata("darc.result", result)
        finally:
            self.file.close()

    def _event_records(self, events: list[Event]) -> list[bytes]:
        out = []
        for ev in events:
            msg = Message(channel_id=self.event_channel, sequence=self.seq_events, log_time=round(ev.t * 1e9),
                          publish_time=round(ev.t * 1e9), data=_log_message(ev))
            self.seq_events += 1
            out.append(_record(msg))
        return out

    def _extras_only(self, extras: list[tuple[int, int, bytes]], level: int | None = None) -> None:
        """A chunk of records outside the steps: (log time ns, channel, Message record), in time order."""
        index: dict[int, tuple[list[int], list[int]]] = defaultdict(lambda: ([], []))
        pos = 0
        for ns, cid, rec in extras:
            index[cid][0].append(ns)
            index[cid][1].append(pos)
            pos += len(rec)
        self.file.add_chunk(b"".join(rec for _n, _c, rec in extras),
                            {cid: (np.array(t, dtype=np.uint64), np.array(o, dtype=np.uint64))
                             for cid, (t, o) in index.items()}, level)

    def _events_only(self, events: list[Event]) -> None:
        records = self._event_records(events)
        offsets = np.cumsum([0, *(len(r) for r in records[:-1])]).astype(np.uint64)
        times = np.array([round(ev.t * 1e9) for ev in events], dtype=np.uint64)
        self.file.add_chunk(b"".join(records), {self.event_channel: (times, offsets)})

    def _chunk(self, blob: np.ndarray, row_offsets: np.ndarray, channel_offsets: dict[int, np.ndarray],
               log_ns: np.ndarray, extras: list[tuple[int, int, bytes]]) -> None:
        """One chunk: the block's steps with ``extras`` (log time ns, channel, Message record: events, 3-D
        messages; in time order) slotted in after the steps of their time (log-time order)."""
        n = row_offsets.size
        data = memoryview(blob).cast("B")
        cut = np.searchsorted(log_ns, np.array([ns for ns, _c, _r in extras], dtype=np.uint64), side="right")
        pieces: list[bytes | memoryview] = []
        shift = np.zeros(n, dtype=np.int64)
        extra_index: dict[int, tuple[list[int], list[int]]] = defaultdict(lambda: ([], []))
        pos = done = 0  # bytes out, bytes of blob consumed
        for c, (ns, cid, rec) in zip(cut, extras, strict=True):
            at = int(row_offsets[c]) if c < n else len(data)
            if at > done:
                pieces.append(data[done:at])
                pos += at - done
                done = at
            extra_index[cid][0].append(ns)
            extra_index[cid][1].append(pos)
            pieces.append(rec)
            pos += len(rec)
            shift[c:] += len(rec)
        if done < len(data):
            pieces.append(data[done:])
        records = pieces[0] if len(pieces) == 1 else b"".join(pieces)
        row_start = row_offsets + shift
        index: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for cid, offsets in channel_offsets.items():
            index[cid] = (log_ns, (row_start + offsets).astype(np.uint64))
        for cid, (times, offs) in extra_index.items():
            index[cid] = (np.array(times, dtype=np.uint64), np.array(offs, dtype=np.uint64))
        self.file.add_chunk(records, index)


#: What the writer process gets per row (float64, booleans as 0/1).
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
    worker_target = f"{__name__}:_McapWriter"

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
        self.writer: _McapWriter | None = None
        self._saturated = False
        self._active = False
        self._init_worker(process)

    def estimate_bytes(self, config: RunConfig) -> float:
        """Bytes run.mcap will take: :data:`BYTES_PER_SECOND` at the run's recorded-row rate times its
        duration, 8 MB of meshes and attachments, 15 % to spare (:func:`~darc_cli.recorders.rows.measured_bytes`)."""
        return measured_bytes(BYTES_PER_SECOND, config.rate / self.decimate, config.duration or 0.0, 8e6)

    def start(self, ctx: RunContext) -> None:
        from darc_cli import __version__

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
            from darc_cli.recorders.foxglove_view import view_setup

            self.setup["view"] = view_setup(robot, ctx.desired_path, cfg.rate, self.decimate, self.view_hz)
        self.shapes = {"seq": ()} | row_shapes(n_theta)
        self._active = True
        self.spans: list[tuple[int, int, list[Event]]] = []  # every block handed over: steps [a, b), events
        self.staged: Path | None = None  # where a file completed here after its writer process was lost goes
        if not self._start_worker(self.setup, self.shapes, rows=BLOCK_ROWS, slots=16):
            self.writer = _McapWriter(self.setup)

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
        writer = _McapWriter(dict(self.setup, path=str(self.staged)))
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
        writer = _McapWriter(self.setup)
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


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    return str(x)


# --------------------------------------------------------------------------
# reading back
# --------------------------------------------------------------------------


def _walk(data: bytes, pos: int, end: int) -> list[tuple[int, int, int, int]]:
    """Top-level protobuf fields of ``data[pos:end]`` as (number, wire type, value start, value end)."""
    out = []
    while pos < end:
        key, pos = _read_varint(data, pos, end)
        number, wire = key >> 3, key & 7
        if wire == 0:
            _, nxt = _read_varint(data, pos, end)
        elif wire == 1:
            nxt = pos + 8
        elif wire == 2:
            length, pos = _read_varint(data, pos, end)
            nxt = pos + length
        elif wire == 5:
            nxt = pos + 4
        else:
            raise DamagedError(f"a message holds protobuf wire type {wire}, which darc does not write")
        if nxt > end:
            raise DamagedError("a message has a protobuf field running past the message's end")
        out.append((number, wire, pos, nxt))
        pos = nxt
    return out


def _read_varint(data: bytes, pos: int, end: int) -> tuple[int, int]:
    shift = result = 0
    while True:
        if pos >= end:
            raise DamagedError("a message ends inside a protobuf varint")
        b = data[pos]
        pos += 1
        result |= (b & 0x7F) << shift
        if not b & 0x80:
            return result, pos
        shift += 7
        if shift > 63:
            raise DamagedError("a message holds a protobuf varint longer than 10 bytes")


def _learn_layout(full_name: str, sample: bytes) -> tuple[dict[str, np.ndarray], dict[str, int], dict[str, Any]]:
    """Byte offsets of every double / bool and the string values, from one message of the channel."""
    doubles: dict[str, list[int]] = defaultdict(list)
    bools: dict[str, int] = {}
    strings: dict[str, Any] = {}

    def text(a: int, b: int, path: str) -> str:
        try:
            return sample[a:b].decode()
        except UnicodeDecodeError:
            raise DamagedError(f"a {full_name} message's {path} is not UTF-8") from None

    def visit(message: str, start: int, end: int, prefix: str) -> None:
        fields = {number: (name, kind) for name, number, kind in MESSAGES[message]}
        for number, wire, a, b in _walk(sample, start, end):
            if number not in fields:
                continue
            name, kind = fields[number]
            path = prefix + name
            if kind == "double" and wire == 1 and path not in doubles:
                doubles[path].append(a)
            elif kind == "doubles" and wire == 2 and (b - a) % 8 == 0:
                doubles[path].extend(range(a, b, 8))
            elif kind == "doubles" and wire == 1:
                doubles[path].append(a)
            elif kind == "bool" and wire == 0 and b == a + 1 and path not in bools:
                bools[path] = a
            elif kind == "string" and wire == 2 and path not in strings:
                strings[path] = text(a, b, path)
            elif kind == "strings" and wire == 2:
                strings.setdefault(path, []).append(text(a, b, path))
            elif kind in MESSAGES and wire == 2:
                visit(kind, a, b, path + ".")
            else:
                raise DamagedError(f"a {full_name} message's field {path} has an encoding darc does not write")

    visit(full_name, 0, len(sample), "")
    grouped: dict[str, list[int]] = {}
    for path, offs in doubles.items():
        head, _, leaf = path.rpartition(".")
        key = head if head and len(leaf) == 1 and leaf in "xyzw" else path
        grouped.setdefault(key, []).extend(offs)
    return {k: np.array(v, dtype=np.int64) for k, v in grouped.items()}, bools, strings


def _decode_channel(topic: str, schema: str, data: list[bytes]) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """All messages of one channel → ``(arrays, constants)``: per-step arrays keyed by field path, and the
    fields only the first message of each chunk carries (names, bounds, limits; see ``CONSTANT``)."""
    sizes = np.fromiter((len(d) for d in data), dtype=np.int64, count=len(data))
    groups = {int(size): np.flatnonzero(sizes == size) for size in np.unique(sizes)}
    if len(groups) > 2:
        raise DamagedError(f"its {topic} messages come in {len(groups)} layouts; darc writes two")
    n = len(data)
    parts: list[dict[str, tuple[np.ndarray, np.ndarray]]] = []
    strings: dict[str, Any] = {}
    for width, idx in groups.items():
        doubles, bools, texts = _learn_layout(schema, data[idx[0]])
        raw = np.frombuffer(b"".join(data[i] for i in idx), dtype=np.uint8).reshape(idx.size, width)
        fixed = np.ones(width, dtype=bool)
        part: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for path, offs in doubles.items():
            cols = (offs[:, None] + np.arange(8)[None, :]).ravel()
            fixed[cols] = False
            part[path] = (idx, np.ascontiguousarray(raw[:, cols]).view("<f8").reshape(idx.size, offs.size))
        for path, o in bools.items():
            fixed[o] = False
            if raw[:, o].max() > 1:  # a longer varint there would shift every later field
                raise DamagedError(f"its {topic} messages hold a {path} that is neither 0 nor 1")
            part[path] = (idx, raw[:, o] != 0)
        if not np.array_equal(raw[:, fixed], np.broadcast_to(raw[0, fixed], (idx.size, int(fixed.sum())))):
            raise DamagedError(f"its {topic} messages differ in layout; darc writes one byte layout per channel")
        parts.append(part)
        if texts and strings and texts != strings:
            raise DamagedError(f"its {topic} messages disagree on {', '.join(sorted(texts))}")
        strings |= texts
    out: dict[str, np.ndarray] = {}
    constants: dict[str, Any] = dict(strings)
    for path in set().union(*parts):
        have = [part[path] for part in parts if path in part]
        if path.split(".")[0] in CONSTANT:  # the first message of each chunk carries it; all copies agree
            values = have[0][1]
            if len(have) > 1 or not np.array_equal(values, np.broadcast_to(values[0], values.shape)):
                raise DamagedError(f"its {topic} messages disagree on {path}, a value constant within a run")
            constants[path] = values[0]
            continue
        if len(have) < len(parts):
            raise DamagedError(f"some {topic} messages lack {path}")
        first = have[0][1]
        if any(values.shape[1:] != first.shape[1:] for _, values in have):
            raise DamagedError(f"its {topic} messages hold {path} with different sizes")
        merged = np.empty((n, *first.shape[1:]), dtype=first.dtype)
        for idx, values in have:
            merged[idx] = values
        out[path] = merged
    return out, constants


def _parse_events(times: list[int], data: list[bytes]) -> list[Event]:
    from google.protobuf.message import DecodeError

    cls = _message_class(LOG)
    names = {v: k for k, v in LOG_LEVELS.items()}
    out = []
    for log_time, raw in zip(times, data, strict=True):
        try:
            msg = cls.FromString(raw)
        except DecodeError:
            raise DamagedError("an /events message is not a foxglove.Log protobuf") from None
        kind = msg.name.removeprefix("darc.")
        out.append(Event(log_time * 1e-9, kind, msg.message, names.get(msg.level, "info")))
    return out


SALVAGE_FIX = "pass --salvage to read what its data section holds"


def read_mcap(path: str | Path, *, salvage: bool = False) -> RunData:
    """Read a darc ``run.mcap`` back into a :class:`RunData` (arrays equal to the recorded trace, float64).

    Every check the MCAP format offers is made first (CRCs, summary against data:
    :mod:`~darc_cli.recorders.mcap_container`), then darc's own (the channels darc
    writes, one message per channel per step, one byte layout per channel, the
    metadata agreeing with the messages). A truncated or damaged file raises
    :class:`DarcError` with one line saying so. ``salvage=True`` returns instead
    what the data section holds before the first damage, whole CRC-valid chunks
    only (``complete=False``, ``problem`` says what was damaged and where); what
    it returns is a prefix of the recorded steps, never a guess. A damaged chunk
    of the 3-D view channels alone (``/tf``, ``/scene``, the EE poses: the robot's
    meshes are such a chunk, first in the file) is skipped and named in
    ``problem`` ("… (skipped: it holds only /scene)"); the steps after it are read.
    """
    path = Path(path)
    if path.is_dir():
        raise DarcError(f"{path} is a directory, not an MCAP file", "pass a run folder or its run.mcap")
    if not path.is_file():
        raise DarcError(f"{path} does not exist", "check the run folder")
    try:
        buf = path.read_bytes()
    except OSError as err:
        raise DarcError(f"cannot read {path}: {err.strerror or err}", "check its permissions") from None
    if len(buf) >= 8 and not looks_like_mcap(buf):
        raise DarcError(f"{path} is not an MCAP file (it does not start with the MCAP magic bytes)",
                        "pass a darc run folder or its run.mcap")
    try:
        from darc_cli.recorders.foxglove_view import VIEW_TOPICS

        # the 3-D channels are not read back: a damaged chunk of theirs alone does not end a salvage
        contents = read_records(buf, salvage=salvage, skippable=frozenset(VIEW_TOPICS))
    except DamagedError as err:
        fix = "nothing before the damage can be salvaged; re-run the simulation" if salvage else SALVAGE_FIX
        if err.end is not None:
            fix = (f"pass --salvage to read it up to its end, or cut the appended bytes off "
                   f"(truncate -s {err.end} {path})")
        raise DarcError(_damage(path, err.state, str(err)), fix) from None
    if "darc" not in contents.metadata:
        if contents.problem is not None:
            raise DarcError(_damage(path, contents.state, contents.problem),
                            "nothing before the damage can be salvaged (its 'darc' metadata record is lost); "
                            "re-run the simulation")
        raise DarcError(f"{path} is not a darc recording (no 'darc' metadata record)", "pass a darc run folder")
    try:
        return _assemble(contents, salvage)
    except DamagedError as err:
        fix = "nothing before the damage can be salvaged; re-run the simulation" if salvage else SALVAGE_FIX
        raise DarcError(f"{path} is {'truncated' if contents.truncated else 'damaged'}: {err}", fix) from None


def _damage(path: Path, state: str, what: str) -> str:
    """``PATH is truncated: …`` / ``PATH is damaged: …``; bytes after a whole file are not damage to it:
    ``PATH has N bytes after its end …``."""
    if state == "appended":
        return f"{path} {what.removeprefix('it ')}"
    return f"{path} is {state}: {what}"


def _json(meta: dict[str, str], key: str, default: str, what: str) -> Any:
    try:
        return json.loads(meta.get(key, default))
    except (ValueError, RecursionError):
        raise DamagedError(f"its {what} {key!r} is not valid JSON") from None


def _names(value: Any, what: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(x, str) for x in value):
        raise DamagedError(f"its {what} is not a list of names")
    return tuple(value)


def _check_channels(contents: Contents, complete: bool) -> dict[str, int]:
    """topic → channel id, for darc's channels with darc's schemas."""
    from darc_cli.recorders.foxglove_view import VIEW_TOPICS

    by_topic: dict[str, int] = {}
    views: set[str] = set()
    for cid, channel in contents.channels.items():
        schema = contents.schemas.get(channel.schema_id)
        if channel.topic in VIEW_TOPICS and channel.topic not in views:  # 3-D channels: for viewers, not read back
            if schema is None or schema.name != VIEW_TOPICS[channel.topic] or channel.message_encoding != "protobuf":
                raise DamagedError(f"its channel {channel.topic} does not have Foxglove's protobuf schema "
                                   f"{VIEW_TOPICS[channel.topic]}")
            views.add(channel.topic)
            continue
        if channel.topic not in TOPICS or channel.topic in by_topic:
            raise DamagedError(f"its channel {cid} has topic {channel.topic!r}, not one darc writes (once)")
        if schema is None or schema.name != TOPICS[channel.topic] or schema.encoding != "protobuf" or \
                channel.message_encoding != "protobuf":
            raise DamagedError(f"its channel {channel.topic} does not have darc's protobuf schema "
                               f"{TOPICS[channel.topic]}")
        by_topic[channel.topic] = cid
    missing = set(TOPICS) - set(by_topic) - {"/adaptation"}
    if missing and (complete or any(contents.data.values())):
        raise DamagedError(f"it has no {', '.join(sorted(missing))} channel")
    counts = {topic: len(contents.data.get(cid, ())) for topic, cid in by_topic.items() if topic != "/events"}
    if len(set(counts.values())) > 1:
        raise DamagedError("its channels hold different numbers of steps ("
                     + ", ".join(f"{t} {c}" for t, c in counts.items()) + ")")
    return by_topic


def _assemble(contents: Contents, salvage: bool) -> RunData:
    complete = contents.problem is None
    notes: list[str] = []  # salvage: metadata found damaged, replaced by its copy in the messages or dropped

    def doubt(what: str) -> None:
        if not salvage:
            raise DamagedError(what)
        notes.append(what)
    ids = _check_channels(contents, complete)
    meta = contents.metadata["darc"]
    by_topic: dict[str, tuple[dict[str, np.ndarray], dict[str, Any]]] = {}
    for topic, cid in ids.items():
        if topic != "/events" and contents.data.get(cid):
            by_topic[topic] = _decode_channel(topic, TOPICS[topic], contents.data[cid])
    n = next((len(contents.data.get(cid, ())) for t, cid in ids.items() if t != "/events"), 0)
    adapt_meta = dict(contents.channels[ids["/adaptation"]].metadata) if "/adaptation" in ids else {}
    names = _names(_json(adapt_meta, "parameter_names", "[]", "/adaptation channel's"), "parameter names")
    p = len(names)

    def get(topic: str, key: str, shape: tuple[int, ...]) -> np.ndarray:
        if topic not in by_topic:  # a channel with no messages (0 steps), or no /adaptation for this controller
            return np.zeros((n, *shape))
        values = by_topic[topic][0]
        if key not in values:
            raise DamagedError(f"its {topic} messages lack {key}")
        v = values[key]
        width, want = int(np.prod(v.shape[1:])), int(np.prod(shape))  # 1-D: one value per message
        if width != want:
            raise DamagedError(f"its {topic} messages hold {width} values of {key}, not {want}")
        return v.reshape(n, *shape)

    js, ee, ed = "/joint_state", "/ee/actual", "/ee/desired"
    sat = get("/control", "saturated", ())
    arrays = {
        "t": get(js, "t", ()),
        "q": get(js, "position", (6,)),
        "v": get(js, "velocity", (6,)),
        "p": get(ee, "pose.position", (3,)),
        "R": get(ee, "rotation_matrix", (3, 3)),
        "q_meas": get(js, "position_measured", (6,)),
        "v_meas": get(js, "velocity_measured", (6,)),
        "tau_cmd": get(js, "effort_command", (6,)),
        "tau": get(js, "effort", (6,)),
        "saturated": sat.astype(bool),
        "F": get("/control", "F", (6,)),
        "F_a": get("/control", "F_a", (6,)),
        "F_s1": get("/control", "F_s1", (6,)),
        "F_s2": get("/control", "F_s2", (6,)),
        "e": get("/tracking_error", "e", (6,)),
        "e_dot": get("/tracking_error", "e_dot", (6,)),
        "s": get("/tracking_error", "s", (6,)),
        "theta_hat": get("/adaptation", "theta_hat", (p,)),
        "theta_true": get("/adaptation", "theta_true", (p,)),
        "d": np.hstack([get("/disturbance", "force", (3,)), get("/disturbance", "torque", (3,))]),
        "p_d": get(ed, "pose.position", (3,)),
        "R_d": get(ed, "rotation_matrix", (3, 3)),
        "xd_dot": np.hstack([get(ed, "linear_velocity", (3,)), get(ed, "angular_velocity", (3,))]),
    }
    adapt = by_topic.get("/adaptation", ({}, {}))[1]
    theta_min = np.asarray(adapt.get("theta_min", np.zeros(p)), dtype=float)
    theta_max = np.asarray(adapt.get("theta_max", np.zeros(p)), dtype=float)
    if theta_min.shape != (p,) or theta_max.shape != (p,):
        raise DamagedError(f"its /adaptation bounds do not have the {p} parameters its channel names")
    ev_id = ids.get("/events", -1)
    events = _parse_events(contents.times.get(ev_id, []), contents.data.get(ev_id, []))
    result = contents.metadata.get("darc.result", {})
    stops = [ev for ev in events if ev.kind == "stop"]
    if "stop_reason" in result:
        stop_reason = result["stop_reason"]
        if stops and stop_reason_of(stops[-1]) != stop_reason:
            doubt("its 'darc.result' stop reason differs from its last /events stop message")
            stop_reason = stop_reason_of(stops[-1])
    elif stops:
        stop_reason = stop_reason_of(stops[-1])
    else:
        last = float(arrays["t"][-1]) if n else 0.0
        stop_reason = f"unknown: the recording ends at t = {last:.3f} s without a stop message"
    adapt_names = by_topic.get("/adaptation", ({}, {}))[1].get("name")
    if adapt_names is not None and tuple(adapt_names) != names:
        raise DamagedError("its /adaptation channel's parameter names differ from its messages'")
    if not complete and not contents.channels_checked and n == 0 and not _estimates_nothing(contents, ids):
        # with no summary CRC to vouch for them, only the messages of a checked chunk confirm the Channel records
        # (which topics, which parameters): a salvage with no step has nothing to confirm them with
        raise DamagedError("no step comes before the damage, and no CRC that passed covers its Channel records "
                           "(which channels and parameter names the run has: the summary is lost or fails its CRC)")
    # joint names and limits: metadata checked against their copies in the chunks (older files lack a data CRC)
    js = by_topic.get("/joint_state", ({}, {}))[1]
    try:
        joint_names = _names(_json(meta, "joint_names", "[]", "'darc' metadata"), "'darc' metadata joint names")
        tau_max = _floats(_json(meta, "tau_max", "[]", "'darc' metadata"), "'darc' metadata tau_max")
        if "name" in js and tuple(js["name"]) != joint_names:
            raise DamagedError("its 'darc' metadata joint names differ from the /joint_state messages'")
        if "effort_limit" in js and not np.array_equal(js["effort_limit"], tau_max):
            raise DamagedError("its 'darc' metadata tau_max differs from the /joint_state effort limits")
    except DamagedError as err:
        if "name" not in js or "effort_limit" not in js:
            raise
        doubt(str(err))
        joint_names, tau_max = tuple(js["name"]), np.asarray(js["effort_limit"], dtype=float)
    try:
        decimate = int(meta.get("decimate", "1"))
    except ValueError:
        raise DamagedError("its 'darc' metadata decimate is not an integer") from None
    for topic, cid in ids.items():
        channel = contents.channels[cid].metadata
        if channel.get("decimate", str(decimate)) != str(decimate) or \
                channel.get("rate_hz", meta.get("rate_hz")) != meta.get("rate_hz"):
            raise DamagedError(f"its 'darc' metadata and its {topic} channel disagree on the rate or decimation")
    if decimate < 1:
        raise DamagedError(f"its 'darc' metadata says decimate {decimate}")
    urdf_name = meta.get("urdf_name", "")
    for name in ("config.toml", urdf_name):  # salvage: one that failed its CRC was refused, and problem says so
        if name not in contents.attachments and complete:
            raise DamagedError(f"it has no attachment {name!r}, which its 'darc' metadata names")
    try:
        summary = _json(result, "summary_json", "{}", "'darc.result' metadata")
        if not isinstance(summary, dict):
            raise DamagedError("its 'darc.result' summary is not a JSON object")
    except DamagedError as err:
        doubt(str(err))
        summary = {}
    if not complete and not contents.metadata_checked:
        # a salvage whose data-section CRC did not pass: no CRC covers the Metadata records' values, so each
        # is kept only where a checked copy (the messages, the config.toml attachment) confirms it, or replaced
        checked = _checked_metadata(meta, contents, arrays["t"], js)
        meta, decimate = checked.meta, checked.decimate
        joint_names, tau_max, urdf_name = checked.joint_names, checked.tau_max, checked.urdf_name
        stop_reason = stop_reason_of(stops[-1]) if stops else \
            f"unknown: the recording ends at t = {float(arrays['t'][-1]) if n else 0.0:.3f} s without a stop message"
        summary = {}
    return RunData(
        arrays=arrays,
        parameter_names=names,
        theta_min=theta_min,
        theta_max=theta_max,
        joint_names=joint_names,
        tau_max=tau_max,
        config_toml=_text(contents, "config.toml"),
        urdf=_text(contents, urdf_name),
        urdf_name=urdf_name,
        metadata=meta,
        events=events,
        stop_reason=stop_reason,
        complete=complete and not notes,
        problem=_problem(contents, notes),
        summary=summary,
        decimate=decimate,
    )


#: Controllers that estimate nothing (no θ̂, so no /adaptation channel).
FIXED_GAIN_CONTROLLERS = ("pd", "computed-torque")


def _estimates_nothing(contents: Contents, ids: dict[str, int]) -> bool:
    """No /adaptation channel, and the CRC-checked config.toml names a controller that has none."""
    import tomllib

    if "/adaptation" in ids or "config.toml" not in contents.attachments:
        return False
    try:
        config = tomllib.loads(_text(contents, "config.toml"))
    except (tomllib.TOMLDecodeError, DamagedError):
        return False
    return (config.get("controller") or {}).get("kind") in FIXED_GAIN_CONTROLLERS


@dataclass
class _Checked:
    """The 'darc' metadata values of a salvage that CRC-checked copies confirm (or supply)."""

    meta: dict[str, str]
    decimate: int
    joint_names: tuple[str, ...]
    tau_max: np.ndarray
    urdf_name: str


#: 'darc' metadata keys and the config.toml value (a CRC-checked attachment) that confirms each
_CONFIRMED_BY_CONFIG: dict[str, Callable[[dict[str, Any]], str]] = {
    "robot": lambda c: str(c.get("robot", "")),
    "controller": lambda c: str((c.get("controller") or {}).get("kind", "")),
    "trajectory": lambda c: str(c.get("trajectory", "")),
    "scenario": lambda c: str(c.get("scenario", "")),
    "seed": lambda c: str(c.get("seed", "")),
    "rate_hz": lambda c: f"{float(c['rate']):g}" if isinstance(c.get("rate"), int | float) else "",
}


def _checked_metadata(meta: dict[str, str], contents: Contents, t: np.ndarray,
                      js: dict[str, Any]) -> _Checked:
    """What of an unchecked 'darc' metadata record a salvage may return: the keys that config.toml confirms,
    the joint names and limits of the /joint_state messages, the decimation the time stamps show, the URDF
    attachment's name; nothing else (run id, versions: no checked copy of them exists)."""
    import tomllib

    try:
        config = tomllib.loads(_text(contents, "config.toml")) if "config.toml" in contents.attachments else {}
    except (tomllib.TOMLDecodeError, DamagedError):
        config = {}
    kept = {k: v for k, v in meta.items() if k in _CONFIRMED_BY_CONFIG and config and
            _CONFIRMED_BY_CONFIG[k](config) == v}
    joint_names = tuple(js["name"]) if "name" in js else ()
    tau_max = np.asarray(js["effort_limit"], dtype=float) if "effort_limit" in js else np.zeros(0)
    if joint_names:
        kept["joint_names"] = json.dumps(list(joint_names))
    if tau_max.size:
        kept["tau_max"] = json.dumps(tau_max.tolist())
    decimate = 1
    rate = _CONFIRMED_BY_CONFIG["rate_hz"](config) if config else ""
    if t.size >= 2 and rate:  # rows are every decimate-th control step: their spacing says how many
        decimate = max(1, round(float(t[1] - t[0]) * float(rate)))
        kept["decimate"] = str(decimate)
    others = [name for name in contents.attachments if name != "config.toml"]
    urdf_name = meta.get("urdf_name", "") if meta.get("urdf_name") in others else \
        (others[0] if len(others) == 1 else "")
    if urdf_name:
        kept["urdf_name"] = urdf_name
    return _Checked(kept, decimate, joint_names, tau_max, urdf_name)


def _problem(contents: Contents, notes: list[str]) -> str | None:
    """What a salvage found, led by "truncated", "damaged" or "appended" (``None``: the file is whole)."""
    if contents.problem is None and not notes:
        return None
    state = contents.state if contents.problem is not None else "damaged"
    return f"{state}: " + "; and ".join([p for p in (contents.problem,) if p] + notes)


def _floats(value: Any, what: str) -> np.ndarray:
    if not isinstance(value, list) or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in value):
        raise DamagedError(f"its {what} is not a list of numbers")
    return np.asarray(value, dtype=float)


def _text(contents: Contents, name: str) -> str:
    att = contents.attachments.get(name)
    if att is None:
        return ""
    try:
        return att.data.decode()
    except UnicodeDecodeError:
        raise DamagedError(f"its attachment {name!r} is not UTF-8 text") from None
