"""run.mcap's darc channels as bytes: a block of steps encoded at once with NumPy (docs/design.md §6).

Every message of a channel has one byte layout (:class:`Layout`: doubles are fixed 8-byte
fields, the constants the same bytes in every message), so :class:`BlockEncoder` writes a
block of steps as one byte array of MCAP Message records: only the doubles change, column
by column, in a kept buffer. :data:`FILLS` says what each channel carries from a block of
trace rows. Used by the file writer (:mod:`darc_cli.recorders.mcap_writer`) and the live
Foxglove server (:mod:`darc_cli.recorders.live`) alike. Why and what it costs: docs/recording.md.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from mcap.opcode import Opcode

from darc_cli.recorders.mcap_schema import CONSTANT, LOG, LOG_LEVELS, MESSAGES, TOPICS, message_class
from darc_cli.recorders.protowire import varint
from darc_cli.recorders.rows import Rows
from darc_cli.recorders.rundata import Event, quaternions

__all__ = [
    "AXES",
    "FILLS",
    "BlockEncoder",
    "Layout",
    "channel_metadata",
    "channel_names",
    "log_message",
    "message_layout",
    "topic_layouts",
]


@dataclass
class Layout:
    """One message type for one run: constant bytes plus the byte offsets of every double."""

    template: bytes
    doubles: dict[str, np.ndarray] = field(default_factory=dict)  # field path → byte offsets
    bools: dict[str, int] = field(default_factory=dict)


def message_layout(full_name: str, counts: dict[str, int], strings: dict[str, Any], prefix: str = "",
                   lean: bool = False) -> Layout:
    """Encode ``full_name`` with every field present (``lean``: but the CONSTANT ones); doubles left zero,
    their offsets recorded."""
    out = bytearray()
    lay = Layout(b"")
    for name, number, kind in MESSAGES[full_name]:
        path = prefix + name
        if lean and not prefix and name in CONSTANT:
            continue
        if kind == "double":
            out += varint(number << 3 | 1)
            lay.doubles[path] = np.array([len(out)])
            out += bytes(8)
        elif kind == "doubles":
            n = counts[path]
            if n:
                out += varint(number << 3 | 2) + varint(8 * n)
                lay.doubles[path] = len(out) + 8 * np.arange(n)
                out += bytes(8 * n)
        elif kind == "bool":
            out += varint(number << 3)
            lay.bools[path] = len(out)
            out += b"\x00"
        elif kind in ("string", "strings"):
            values = strings[path]
            for text in [values] if kind == "string" else values:
                data = text.encode()
                out += varint(number << 3 | 2) + varint(len(data)) + data
        else:
            sub = message_layout(kind, counts, strings, prefix=path + ".")
            out += varint(number << 3 | 2) + varint(len(sub.template))
            base = len(out)
            out += sub.template
            lay.doubles |= {k: v + base for k, v in sub.doubles.items()}
            lay.bools |= {k: v + base for k, v in sub.bools.items()}
    lay.template = bytes(out)
    return lay


def _group_vectors(lay: Layout) -> dict[str, np.ndarray]:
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

    def __init__(self, layouts: dict[int, tuple[str, Layout]]) -> None:
        row = bytearray()
        self.channels: list[tuple[int, str, int, dict[str, np.ndarray], dict[str, int]]] = []
        for channel_id, (topic, lay) in layouts.items():
            start = len(row)
            row += struct.pack("<BQHIQQ", Opcode.MESSAGE, self.HEADER - 9 + len(lay.template), channel_id, 0, 0, 0)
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


class BlockEncoder:
    """A block of steps as one byte string of Message records, in step order.

    The first step of a block carries every field; the others leave out the fields
    that never change within a run (names, frame ids, bounds, limits: ``CONSTANT``),
    a third of the bytes. A buffer holding the constant bytes is kept between blocks,
    so a block costs only the writes of its varying values.
    """

    def __init__(self, full: dict[int, tuple[str, Layout]], lean: dict[int, tuple[str, Layout]],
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


def log_message(event: Event) -> bytes:
    cls = message_class(LOG)
    sec, nsec = divmod(round(event.t * 1e9), 1_000_000_000)
    msg = cls(level=LOG_LEVELS.get(event.level, 2), message=event.text, name=f"darc.{event.kind}")
    msg.timestamp.seconds, msg.timestamp.nanos = sec, nsec
    return msg.SerializeToString()


def topic_layouts(joints: tuple[str, ...], names: tuple[str, ...]) -> dict[str, Layout]:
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
        out[topic] = message_layout(schema, counts, strings | ({"name": names} if topic == "/adaptation" else {}))
    return out


def channel_metadata(topic: str, joints: tuple[str, ...], names: tuple[str, ...],
                     setup: dict[str, Any]) -> dict[str, str]:
    """A darc channel's metadata: rate, decimation, and what each array element is (:func:`channel_names`)."""
    meta = {"decimate": str(setup["decimate"]), "rate_hz": f"{setup['rate']:g}"}
    if topic == "/adaptation":
        meta["parameter_names"] = json.dumps(list(names))
    return meta | channel_names(topic, joints, names)
