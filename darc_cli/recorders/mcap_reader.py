"""Reading run.mcap back: :func:`read_mcap` returns a :class:`~darc_cli.recorders.rundata.RunData`.

Every check the MCAP format offers is made first (:mod:`darc_cli.recorders.mcap_container`),
then darc's own: the channels darc writes, one message per channel per step, one byte layout
per channel (so a channel is a NumPy reshape, learnt from one message: a message that departs
from it is reported, not guessed at), the metadata agreeing with the messages. Floats are
float64 throughout: a read-back equals the trace bit for bit, or the file is refused as
damaged or truncated (docs/design.md §6).
"""

from __future__ import annotations

import json
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from darc_cli.errors import DarcError
from darc_cli.recorders.foxglove_view import VIEW_TOPICS
from darc_cli.recorders.mcap_container import Contents, DamagedError, looks_like_mcap, read_records
from darc_cli.recorders.mcap_schema import CONSTANT, LOG, LOG_LEVELS, MESSAGES, TOPICS, message_class
from darc_cli.recorders.protowire import walk
from darc_cli.recorders.rundata import Event, RunData, stop_reason_of

__all__ = ["FIXED_GAIN_CONTROLLERS", "SALVAGE_FIX", "read_mcap"]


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
        for number, wire, a, b in walk(sample, start, end):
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

    cls = message_class(LOG)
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
    by_topic: dict[str, int] = {}
    views: set[str] = set()
    for cid, channel in contents.channels.items():
        schema = contents.schemas.get(channel.schema_id)
        if channel.topic in VIEW_TOPICS and channel.topic not in views:  # 3-D channels: for viewers, not read back
            if schema is None or schema.name != VIEW_TOPICS[channel.topic] or \
                    channel.message_encoding != MessageEncoding.Protobuf:
                raise DamagedError(f"its channel {channel.topic} does not have Foxglove's protobuf schema "
                                   f"{VIEW_TOPICS[channel.topic]}")
            views.add(channel.topic)
            continue
        if channel.topic not in TOPICS or channel.topic in by_topic:
            raise DamagedError(f"its channel {cid} has topic {channel.topic!r}, not one darc writes (once)")
        if schema is None or schema.name != TOPICS[channel.topic] or schema.encoding != SchemaEncoding.Protobuf or \
                channel.message_encoding != MessageEncoding.Protobuf:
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


def _controller_name(controller: dict[str, Any]) -> str:
    """The name a run's files call its controller: a plugin's recorded name, else ``kind``."""
    plugin = controller.get("plugin")
    return str(plugin.get("name", "")) if isinstance(plugin, dict) else str(controller.get("kind", ""))


#: 'darc' metadata keys and the config.toml value (a CRC-checked attachment) that confirms each
_CONFIRMED_BY_CONFIG: dict[str, Callable[[dict[str, Any]], str]] = {
    "robot": lambda c: str(c.get("robot", "")),
    "controller": lambda c: _controller_name(c.get("controller") or {}),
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
