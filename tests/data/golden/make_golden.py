"""Golden fingerprints of today's run outputs: ``python tests/data/golden/make_golden.py`` writes golden.json.

``tests/test_golden.py`` recomputes these cases and compares them with the stored fingerprints. The
cases (:func:`cases`): every shipped scenario (:func:`darc_cli.config.shipped_scenarios`) on ur5 with
its own controller for 2.5 s (it crosses two 1000-step recorder blocks and the reference's 2048-sample
block boundary); every controller kind on ``payload`` for 1.5 s; ur10 and puma560 on one scenario
each, at durations that end mid-block. Each runs through ``record_run`` with the MCAP recorder as
``darc simulate --no-rrd`` does, in a temporary folder, with the reference cache off
(``DARC_CACHE_DIR=off``: the reference is computed, never read back).

Per case golden.json holds the overrides, summary.json's ``status``, ``steps``, ``stop_reason``,
``plant_implementation`` and ``metrics`` (every float as ``float.hex``, so NaN and the last bit
count; ints stay ints, None stays null), config.toml's sha256, and from run.mcap, read with the
``mcap`` library: per topic the message count, the schema name, a sha256 of the channel's definition
(schema name, encoding and data, message encoding, channel metadata), a sha256 over its messages in
file order, each as ``<sequence u32><log_time u64><publish_time u64><len u32><data>``
(little-endian), and the decoded content split in two: a sha256 of everything that is not a
floating-point number (times, sequence numbers, strings, bytes, integers, the message structure), and
per floating-point field its count, sum, sum of magnitudes, largest magnitude and
:data:`SAMPLES` evenly spaced values; the attachments' sha256; the metadata records.

**What the bits depend on.** The same code, libraries and machine give the same bits; another CPU
need not: NumPy dispatches its math and reduction kernels (``sin``, ``exp``, sums) on the CPU's SIMD
features and OpenBLAS picks its kernels by CPU core, so a run's last bits differ between machines of
the same kind. :func:`platform_bits` records what they depend on (the CPU architecture, NumPy's
dispatched SIMD targets, every loaded OpenBLAS's core). Where it matches the golden's, everything is
compared bit for bit; elsewhere every float is compared at :data:`CROSS_MACHINE_RTOL` relative (a
field's samples and extremes against its largest magnitude, its sum against its sum of magnitudes)
plus :data:`CROSS_MACHINE_ATOL` for values that are rounding noise around 0, and everything that is
not a float still exactly: runs on two CPUs agree to ≈ 1e-12 relative over a
golden run, and a real change of a model or gain moves them by far more.

Excluded, because they differ run to run (found by running each case twice) or machine to machine:

- the run id (``<UTC time>-...``: the folder name): summary.json's ``run_id``, the ``darc``
  metadata's ``run_id``;
- wall-clock and process facts: summary.json's ``created``, ``process`` (pid, host, start
  time), ``wall_time_s``, ``loop_time_s``;
- the attachments' ``create_time`` (the wall clock when config.toml and the URDF were attached);
- library versions (``versions``, the ``version.*`` metadata): the environment, not the run; they
  are kept under ``generated_with`` and the test skips when the installed ones differ.

The ``darc.result`` metadata's ``summary_json`` is summary.json itself: it is decoded, those same
keys dropped, and the rest stored like the metrics. No channel's messages carry a run id or a wall
time (every message was byte-identical in two runs), so no message field is excluded.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import struct
import sys
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
GOLDEN = HERE / "golden.json"
FORMAT = 2
#: relative tolerance of every float when the golden was made on a machine with other bits (module docstring)
CROSS_MACHINE_RTOL = 1e-9
#: and an absolute floor (in the value's own SI unit) for values that are rounding noise around 0
CROSS_MACHINE_ATOL = 1e-12
#: evenly spaced values kept per floating-point field of a channel
SAMPLES = 16
#: summary.json keys that differ run to run (or machine to machine): see the module docstring
VOLATILE_SUMMARY = ("run_id", "created", "process", "wall_time_s", "loop_time_s", "versions")
#: the summary.json keys fingerprinted beside the metrics
SUMMARY_KEYS = ("status", "steps", "stop_reason", "plant_implementation", "robot", "controller", "trajectory",
                "scenario", "seed", "files", "recording")
#: libraries whose versions shape the numbers (darc's own is the code under test): the golden holds for these only
SHAPING = ("pinocchio", "numpy", "scipy", "example-robot-data")

SCENARIO_S = 2.5
CONTROLLER_S = 1.5
CONTROLLER_SCENARIO = "payload"
OTHER_ROBOTS = {"ur10": ("payload+disturbance", 2.2), "puma560": ("payload-change", 1.7)}


def cases() -> dict[str, dict[str, Any]]:
    """Case name → the config overrides it runs (as ``darc simulate`` flags would give them)."""
    from darc_cli.config import CONTROLLERS, shipped_scenarios

    out: dict[str, dict[str, Any]] = {}
    for scenario in shipped_scenarios():
        out[f"ur5-{scenario}"] = {"robot": "ur5", "scenario": scenario, "duration": SCENARIO_S}
    for kind in CONTROLLERS:
        out[f"ur5-{CONTROLLER_SCENARIO}-{kind}"] = {"robot": "ur5", "scenario": CONTROLLER_SCENARIO,
                                                   "controller": {"kind": kind}, "duration": CONTROLLER_S}
    for robot, (scenario, duration) in OTHER_ROBOTS.items():
        out[f"{robot}-{scenario}"] = {"robot": robot, "scenario": scenario, "duration": duration}
    return out


def exact(x: Any) -> Any:
    """``x`` with every float as ``float.hex`` (exact, NaN and ±inf included), recursively."""
    if isinstance(x, bool) or x is None or isinstance(x, int | str):
        return x
    if isinstance(x, float):
        return x.hex()
    if isinstance(x, dict):
        return {str(k): exact(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [exact(v) for v in x]
    raise TypeError(f"cannot fingerprint {type(x).__name__}")


def _sha(chunks: Iterable[bytes]) -> str:
    digest = hashlib.sha256()
    for chunk in chunks:
        digest.update(chunk)
    return digest.hexdigest()


def _canonical(data: Any) -> bytes:
    return json.dumps(exact(data), sort_keys=True, separators=(",", ":")).encode()


def fingerprint_mcap(path: Path) -> dict[str, Any]:
    """Channels (count, definition, message hash, decoded content), attachments and metadata of ``path``,
    read with ``mcap`` and ``mcap_protobuf``."""
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory

    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, f"{path} has no summary section"
        digests: dict[int, Any] = {cid: hashlib.sha256() for cid in summary.channels}
        contents = {cid: _Content() for cid in summary.channels}
        counts = dict.fromkeys(summary.channels, 0)
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            digests[channel.id].update(struct.pack("<IQQI", message.sequence, message.log_time,
                                                   message.publish_time, len(message.data)))
            digests[channel.id].update(message.data)
            contents[channel.id].add(message, decoded)
            counts[channel.id] += 1
        channels: dict[str, Any] = {}
        for cid, channel in sorted(summary.channels.items()):
            schema = summary.schemas.get(channel.schema_id)
            definition = _sha([(schema.name if schema else "").encode(), b"\0",
                               (schema.encoding if schema else "").encode(), b"\0",
                               schema.data if schema else b"", b"\0", channel.message_encoding.encode(), b"\0",
                               _canonical(dict(channel.metadata))])
            assert channel.topic not in channels, f"{path}: two channels on {channel.topic}"
            channels[channel.topic] = {"schema": schema.name if schema else "", "definition_sha256": definition,
                                       "messages": counts[cid], "sha256": digests[cid].hexdigest(),
                                       **contents[cid].fingerprint()}
        # an attachment's create_time is the wall clock when it was written: left out
        attachments = {a.name: {"media_type": a.media_type, "sha256": _sha([a.data]), "log_time": a.log_time}
                       for a in reader.iter_attachments()}
        metadata: dict[str, Any] = {}
        for record in reader.iter_metadata():
            fields: dict[str, Any] = {k: v for k, v in record.metadata.items()
                                      if k != "run_id" and not k.startswith("version.")}
            if "summary_json" in fields:  # summary.json itself: its volatile keys dropped, floats exact
                fields["summary_json"] = exact({k: v for k, v in json.loads(fields["summary_json"]).items()
                                                if k not in VOLATILE_SUMMARY})
            assert record.name not in metadata, f"{path}: two metadata records named {record.name}"
            metadata[record.name] = dict(sorted(fields.items()))
    return {"channels": channels, "attachments": attachments, "metadata": metadata}


class _Content:
    """A channel's decoded messages: a hash of what is not a float, and per float field its statistics."""

    def __init__(self) -> None:
        self.structure = hashlib.sha256()
        self.floats: dict[str, list[Any]] = {}

    def add(self, message: Any, decoded: Any) -> None:
        self.structure.update(struct.pack("<IQQ", message.sequence, message.log_time, message.publish_time))
        self._walk(decoded, "")

    def _walk(self, msg: Any, prefix: str) -> None:
        from google.protobuf.descriptor import FieldDescriptor

        floating = (FieldDescriptor.TYPE_DOUBLE, FieldDescriptor.TYPE_FLOAT)
        self.structure.update(f"{{{prefix}".encode())
        # every field of the schema, set or not: protobuf leaves out a float that is exactly 0, and whether a
        # float is 0 or 1e-18 is a float's business, not the structure's
        for field in msg.DESCRIPTOR.fields:
            name = f"{prefix}.{field.name}"
            value = getattr(msg, field.name)
            if field.type == FieldDescriptor.TYPE_MESSAGE and not field.is_repeated:
                if msg.HasField(field.name):
                    self._walk(value, name)
                continue
            items = list(value) if field.is_repeated else [value]
            if field.type == FieldDescriptor.TYPE_MESSAGE:
                for item in items:
                    self._walk(item, name)
            elif field.type in floating:
                self.structure.update(f"{name}[{len(items)}]".encode())
                self.floats.setdefault(name, []).extend(float(v) for v in items)
            else:
                self.structure.update(f"{name}={items!r}".encode())
        self.structure.update(b"}")

    def fingerprint(self) -> dict[str, Any]:
        import numpy as np

        numeric = {}
        for name, values in sorted(self.floats.items()):
            x = np.asarray(values, dtype=np.float64)
            finite = x[np.isfinite(x)]
            picks = np.unique(np.linspace(0, x.size - 1, min(SAMPLES, x.size)).round().astype(int))
            numeric[name] = exact({"n": int(x.size), "nonfinite": int(x.size - finite.size),
                                   "sum": math.fsum(finite), "sum_abs": math.fsum(np.abs(finite)),
                                   "max_abs": float(np.max(np.abs(finite))) if finite.size else 0.0,
                                   "samples": [float(v) for v in x[picks]]})
        return {"structure_sha256": self.structure.hexdigest(), "floats": numeric}


def run_case(overrides: dict[str, Any], root: Path) -> dict[str, Any]:
    """Run one case as ``darc simulate --no-rrd`` does, into a new folder under ``root``; its fingerprint."""
    from darc_cli.config import resolve_config
    from darc_cli.recorders.mcap import McapRecorder
    from darc_cli.runs import record_run
    from darc_cli.simulation import prepare

    cfg, robot = resolve_config(None, overrides)
    recorders: list[Any] = [McapRecorder()]  # the CLI's defaults: decimate 1, 3-D view at 100 Hz
    record = record_run(prepare(cfg, robot), recorders, root=root)
    return fingerprint_folder(record.folder, overrides)


def fingerprint_folder(folder: Path, overrides: dict[str, Any]) -> dict[str, Any]:
    """The fingerprint of a run folder (summary.json, config.toml, run.mcap) made with ``overrides``."""
    summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
    return {
        "overrides": overrides,
        **{key: exact(summary.get(key)) for key in SUMMARY_KEYS},
        "metrics": exact(summary.get("metrics")),
        "config_toml_sha256": _sha([(folder / "config.toml").read_bytes()]),
        "mcap": fingerprint_mcap(folder / "run.mcap"),
    }


def environment() -> dict[str, str]:
    """The versions the fingerprints hold for (darc_cli.runs.versions, plus SciPy)."""
    import scipy

    from darc_cli.runs import versions

    return {k: v for k, v in (versions() | {"scipy": scipy.__version__}).items() if k in SHAPING}


def platform_bits() -> dict[str, Any]:
    """What a run's last bits depend on beyond the code and the library versions (darc_cli.bits)."""
    from darc_cli.bits import platform_bits as record

    return record()


def compute(names: Iterable[str] | None = None) -> dict[str, Any]:
    """The golden document for ``names`` (default: every case), computed now."""
    os.environ["DARC_CACHE_DIR"] = "off"  # compute each reference, never read one back from logs/.cache
    every = cases()
    chosen = list(every) if names is None else list(names)
    with tempfile.TemporaryDirectory(prefix="darc-golden-") as tmp:
        done = {name: run_case(every[name], Path(tmp) / name) for name in chosen}
    return {"format": FORMAT, "generated_with": environment(), "platform": platform_bits(), "cases": done}


def rtol_between(golden: dict[str, Any], now: dict[str, Any]) -> float | None:
    """None (bit for bit) when both documents were made where the bits are the same; else the tolerance."""
    return None if golden.get("platform") == now.get("platform") else CROSS_MACHINE_RTOL


def first_difference(expected: Any, actual: Any, where: str = "", rtol: float | None = None) -> str | None:
    """The first path at which two fingerprints differ, with both values (None when equal).

    With ``rtol`` the floats (hex strings) may differ by that much relative, each float field of a
    channel against its own scale, and the message bytes' hash, which holds those floats, is not
    compared; everything else must still be equal."""
    if isinstance(expected, dict) and isinstance(actual, dict):
        if rtol is not None and "max_abs" in expected and "samples" in expected:
            return _field_difference(expected, actual, where, rtol)
        for key in list(expected) + [k for k in actual if k not in expected]:
            if key not in actual:
                return f"{where}/{key}: missing (golden has {expected[key]!r})"
            if key not in expected:
                return f"{where}/{key}: not in the golden (now {actual[key]!r})"
            if rtol is not None and key == "sha256" and "structure_sha256" in expected:
                continue  # the bytes hold the floats; their structure and the floats are compared apart
            found = first_difference(expected[key], actual[key], f"{where}/{key}", rtol)
            if found:
                return found
        return None
    if isinstance(expected, list) and isinstance(actual, list) and len(expected) == len(actual):
        for i, (e, a) in enumerate(zip(expected, actual, strict=True)):
            found = first_difference(e, a, f"{where}[{i}]", rtol)
            if found:
                return found
        return None
    if type(expected) is type(actual) and expected == actual:
        return None
    if rtol is not None and _is_hex(expected) and _is_hex(actual):
        e, a = float.fromhex(expected), float.fromhex(actual)
        if _close(e, a, rtol * max(abs(e), abs(a)) + CROSS_MACHINE_ATOL):
            return None
        return f"{where}: golden {_readable(expected)}, now {_readable(actual)} (beyond {rtol:g} relative)"
    return f"{where}: golden {_readable(expected)}, now {_readable(actual)}"


def _field_difference(expected: dict[str, Any], actual: dict[str, Any], where: str, rtol: float) -> str | None:
    """A float field's statistics: counts exactly, sums against the sum of magnitudes, values against the
    largest magnitude."""
    if set(expected) != set(actual) or expected["n"] != actual["n"] or expected["nonfinite"] != actual["nonfinite"]:
        return first_difference({k: expected.get(k) for k in ("n", "nonfinite")},
                                {k: actual.get(k) for k in ("n", "nonfinite")}, where)
    scale = max(float.fromhex(expected["max_abs"]), float.fromhex(actual["max_abs"]))
    sum_scale = max(float.fromhex(expected["sum_abs"]), float.fromhex(actual["sum_abs"]))
    pairs = [("sum", expected["sum"], actual["sum"], sum_scale), ("sum_abs", expected["sum_abs"], actual["sum_abs"],
             sum_scale), ("max_abs", expected["max_abs"], actual["max_abs"], scale)]
    pairs += [(f"samples[{i}]", e, a, scale) for i, (e, a) in enumerate(zip(expected["samples"], actual["samples"],
                                                                            strict=True))]
    for name, e, a, field_scale in pairs:
        if not _close(float.fromhex(e), float.fromhex(a), rtol * field_scale + CROSS_MACHINE_ATOL):
            return (f"{where}/{name}: golden {_readable(e)}, now {_readable(a)} "
                    f"(beyond {rtol:g} of the field's scale {field_scale:.6g})")
    return None


def _is_hex(x: Any) -> bool:
    return isinstance(x, str) and (x.startswith(("0x", "-0x")) or x in ("nan", "inf", "-inf"))


def _close(e: float, a: float, tolerance: float) -> bool:
    if math.isnan(e) or math.isnan(a):
        return math.isnan(e) and math.isnan(a)
    if math.isinf(e) or math.isinf(a):
        return e == a
    return abs(e - a) <= tolerance


def _readable(x: Any) -> str:
    """A hex float also as its decimal value, for a failure message."""
    if _is_hex(x):
        try:
            return f"{x} ({float.fromhex(x)!r})"
        except ValueError:
            pass
    return repr(x)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=GOLDEN, help="where to write (default: golden.json beside me)")
    parser.add_argument("cases", nargs="*", help="only these cases (default: all)")
    args = parser.parse_args(argv)
    document = compute(args.cases or None)
    args.out.write_text(json.dumps(document, indent=1, sort_keys=False) + "\n", encoding="utf-8")
    print(f"{len(document['cases'])} cases → {args.out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(HERE.parents[2]))  # the checkout's darc_cli when run as a script
    sys.exit(main())
