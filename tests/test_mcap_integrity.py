"""run.mcap integrity: a damaged or truncated file is never a silently wrong read.

Real runs are recorded once per module and then damaged on purpose: flipped bits
anywhere (header, schemas, channels, attachments, chunks, message indexes,
summary, footer), cuts at every kind of place, and files rebuilt with darc's own
writer around message bytes that are not what darc writes (so every CRC is
valid and only the decoder can tell). Each read either equals the original's
bit for bit or fails with one ``DarcError`` line saying "damaged" / "truncated";
``salvage=True`` returns a prefix of the original's rows or fails the same way.
"""

from __future__ import annotations

import os
import random
import struct
import subprocess
import sys
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.records import Attachment, Channel, Chunk, DataEnd, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.recorders.mcap_writer import McapFile, record_bytes
from darc_cli.recorders.rundata import RunData
from darc_cli.runs import record_run
from darc_cli.simulation import prepare

FLIPS, CUTS = 300, 100
runner = CliRunner()
SHORT = {"robot": "ur5", "controller": {"kind": "darc"}, "duration": 0.2,
         "disturbance": {"kind": "step", "wrench": [5.0, 0.0, 0.0, 0.0, 0.0, 0.0], "start": 0.05, "duration": 0.05}}
LONG = {"robot": "ur5", "controller": {"kind": "pd"}, "duration": 1.5}  # two chunks (1000 + 500 steps), no θ̂


def _record_run(config: dict, root: Path) -> Path:
    # in this process: a writer process makes the same file (test_recorders)
    record = record_run(prepare(config), [McapRecorder(view_hz=None, process=False)], root=root)
    assert record.summary["status"] == "complete"
    return record.folder


@pytest.fixture(scope="module")
def short(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 0.2 s darc run (one data chunk, disturbance events) and its run.mcap."""
    return _record_run(SHORT, tmp_path_factory.mktemp("logs")) / "run.mcap"


@pytest.fixture(scope="module")
def long_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1.5 s pd run folder: two data chunks, no /adaptation channel."""
    return _record_run(LONG, tmp_path_factory.mktemp("logs"))


# --------------------------------------------------------------------------
# helpers: comparing reads, finding records, re-sealing edited files
# --------------------------------------------------------------------------


def assert_same(ref: RunData, got: RunData, *, metadata: bool = True) -> None:
    """Every array bit for bit, every other field equal (``metadata=False``: not the two metadata records)."""
    assert got.arrays.keys() == ref.arrays.keys()
    for key, value in ref.arrays.items():
        assert got.arrays[key].dtype == value.dtype and got.arrays[key].shape == value.shape, key
        assert got.arrays[key].tobytes() == value.tobytes(), key
    for key in ("theta_min", "theta_max", "tau_max"):
        assert getattr(got, key).tobytes() == getattr(ref, key).tobytes(), key
    for key in ("parameter_names", "joint_names", "config_toml", "urdf", "urdf_name", "events", "stop_reason",
                "decimate", "complete", "problem"):
        assert getattr(got, key) == getattr(ref, key), key
    if metadata:
        assert got.metadata == ref.metadata and got.summary == ref.summary


def assert_prefix(ref: RunData, got: RunData) -> None:
    """``got`` holds the first rows of ``ref``, bit for bit, and no others."""
    n = got.steps
    assert n <= ref.steps
    for key, value in ref.arrays.items():
        assert got.arrays[key].tobytes() == value[:n].tobytes(), key
    assert got.parameter_names == ref.parameter_names


def records(buf: bytes) -> list[tuple[int, int, int]]:
    """Top-level records of an intact file: (opcode, start, end)."""
    out, pos = [], 8
    while pos < len(buf) - 8:
        opcode, length = struct.unpack_from("<BQ", buf, pos)
        out.append((opcode, pos, pos + 9 + length))
        pos += 9 + length
    return out


def summary_start(buf: bytes) -> int:
    return struct.unpack_from("<Q", buf, len(buf) - 8 - 20)[0]


def reseal(buf: bytearray) -> bytes:
    """Recompute the footer's summary CRC, as a writer would have after writing this summary."""
    footer = len(buf) - 8 - 29
    struct.pack_into("<I", buf, footer + 25, zlib.crc32(bytes(buf[summary_start(buf) : footer + 25])))
    return bytes(buf)


def with_data_crc(buf: bytes) -> bytes:
    """The file with DataEnd's data-section CRC filled in (as darc writes it; the format allows 0)."""
    out = bytearray(buf)
    data_end = summary_start(buf) - 13
    struct.pack_into("<I", out, data_end + 9, zlib.crc32(buf[:data_end]))
    return bytes(out)


def without_data_crc(buf: bytes) -> bytes:
    """The file with DataEnd's CRC set to 0, as files written before darc filled it in (and other writers)."""
    out = bytearray(buf)
    struct.pack_into("<I", out, summary_start(buf) - 4, 0)
    return bytes(out)


def rebuild(src: Path, dst: Path, edit: Callable[[str, int, Message], Message | None]) -> Path:
    """``src`` written again by darc's own file writer with ``edit(topic, k, message)`` applied to each message
    (k: its index in its channel; None drops it): all CRCs, indexes and statistics valid."""
    out = McapFile(dst, level=3, library="test rebuild")
    topics: dict[int, str] = {}
    seen: dict[int, int] = {}
    with open(src, "rb") as f:
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Schema):
                out.add_schema(rec.name, rec.data)
            elif isinstance(rec, Channel):
                topics[rec.id] = rec.topic
                out.add_channel(rec.topic, rec.schema_id, dict(rec.metadata))
            elif isinstance(rec, Metadata):
                out.add_metadata(rec.name, dict(rec.metadata))
            elif isinstance(rec, Attachment):
                out.add_attachment(rec.name, rec.media_type, rec.data)
            elif isinstance(rec, Chunk):
                parts, index = [], {}
                pos = 0
                for msg in breakup_chunk(rec):
                    k = seen.get(msg.channel_id, 0)
                    seen[msg.channel_id] = k + 1
                    new = edit(topics[msg.channel_id], k, msg)
                    if new is None:
                        continue
                    times, offsets = index.setdefault(new.channel_id, ([], []))
                    times.append(new.log_time)
                    offsets.append(pos)
                    data = record_bytes(new)
                    parts.append(data)
                    pos += len(data)
                out.add_chunk(b"".join(parts), {cid: (np.array(t, dtype=np.uint64), np.array(o, dtype=np.uint64))
                                                for cid, (t, o) in index.items()})
            elif isinstance(rec, DataEnd):
                break
    out.close()
    return dst


def refused(path: Path, *needles: str, salvage: bool = False) -> str:
    """read_mcap raises one DarcError line holding every needle; the line."""
    with pytest.raises(DarcError) as err:
        read_mcap(path, salvage=salvage)
    text = str(err.value)
    assert "\n" not in text
    for needle in needles:
        assert needle in text, text
    return text


def damaged(path: Path, *needles: str) -> str:
    return refused(path, "is damaged", *needles, "pass --salvage to read what its data section holds")


def write(tmp_path: Path, data: bytes, name: str = "run.mcap") -> Path:
    path = tmp_path / name
    path.write_bytes(data)
    return path


# --------------------------------------------------------------------------
# fuzz
# --------------------------------------------------------------------------


def _fuzz(src: bytes, ref: RunData, tmp_path: Path, seed: int, *, gaps: list[tuple[int, int]]) -> dict[str, int]:
    rng = random.Random(seed)
    path = tmp_path / "fuzzed.mcap"
    tally = {"refused": 0, "equal": 0, "salvaged prefix": 0, "metadata gap": 0}
    for _ in range(FLIPS):
        buf = bytearray(src)
        spots = [rng.randrange(len(buf)) for _ in range(rng.randint(1, 3))]
        for pos in spots:
            buf[pos] ^= 1 << rng.randrange(8)
        path.write_bytes(bytes(buf))
        try:
            got = read_mcap(path)
        except DarcError as err:
            assert "\n" not in str(err) and "damaged" in str(err), str(err)
            tally["refused"] += 1
        else:
            in_gap = all(any(a <= p < b for a, b in gaps) for p in spots)
            assert_same(ref, got, metadata=not in_gap)
            tally["metadata gap" if in_gap and (got.metadata, got.summary) != (ref.metadata, ref.summary)
                  else "equal"] += 1
        try:
            part = read_mcap(path, salvage=True)
        except DarcError as err:
            assert "\n" not in str(err)
            continue
        assert_prefix(ref, part)
        tally["salvaged prefix"] += not part.complete
    for _ in range(CUTS):
        cut = rng.randrange(len(src))
        path.write_bytes(src[:cut])
        refused(path, "is truncated", "pass --salvage")
        try:
            part = read_mcap(path, salvage=True)
        except DarcError as err:
            assert "\n" not in str(err) and "truncated" in str(err)
            continue
        assert not part.complete and part.problem
        assert_prefix(ref, part)
    return tally


def test_darc_writes_the_data_section_crc(short: Path) -> None:
    """DataEnd holds the CRC of every byte before it, so a reader can check the whole data section."""
    src = short.read_bytes()
    assert src == with_data_crc(src)
    assert struct.unpack_from("<I", src, summary_start(src) - 4)[0] != 0


def test_fuzzed_bit_flips_and_cuts_are_read_exactly_or_refused(short: Path, tmp_path: Path) -> None:
    """300 seeded flips of 1–3 bits and 100 cuts of a real run.mcap: equal bit for bit, or one DarcError line;
    salvage gives a prefix of the rows. With the data-section CRC nothing is unchecked, metadata included."""
    src = short.read_bytes()
    ref = read_mcap(short)
    tally = _fuzz(src, ref, tmp_path, seed=9, gaps=[])
    assert tally["metadata gap"] == 0 and tally["refused"] > 0.9 * FLIPS, tally
    assert tally["salvaged prefix"] > 0.5 * FLIPS, tally


# --------------------------------------------------------------------------
# families: where the damage is
# --------------------------------------------------------------------------


def _flip(src: bytes, pos: int, bit: int = 0) -> bytes:
    buf = bytearray(src)
    buf[pos] ^= 1 << bit
    return bytes(buf)


def _at(src: bytes, opcode: int, k: int = 0, *, summary: bool = False) -> tuple[int, int]:
    """(start, end) of the k-th record with ``opcode`` in the data section (or in the summary)."""
    s = summary_start(src)
    found = [(a, b) for op, a, b in records(src) if op == opcode and (a >= s) == summary]
    return found[k]


def test_a_flipped_summary_channel_is_damaged_not_an_empty_run(short: Path, tmp_path: Path) -> None:
    """The example: one bit of a Channel record in the summary (its id, its topic) is 'damaged', and
    salvage still reads every step from the data section."""
    src, ref = short.read_bytes(), read_mcap(short)
    a, _ = _at(src, 0x04, 0, summary=True)
    for pos in (a + 9, a + 9 + 2 + 2 + 4 + 3):  # the channel id, a letter of its topic
        path = write(tmp_path, _flip(src, pos))
        damaged(path, "summary section", "fails its CRC")
        part = read_mcap(path, salvage=True)
        assert part.steps == ref.steps and not part.complete and "summary" in (part.problem or "")
        assert_prefix(ref, part)


def test_a_summary_that_contradicts_the_data_is_damaged(short: Path, tmp_path: Path) -> None:
    """Summaries edited and re-sealed with a valid CRC: a channel's topic, a schema's name, a message count in
    the Statistics, a chunk index offset — each disagreement with the data section is named."""
    src = short.read_bytes()
    cases = {
        "Channel record at byte": lambda buf: buf.__setitem__(slice(*_topic(src)), b"/joint_stat3"),
        "Schema record at byte": lambda buf: buf.__setitem__(_at(src, 0x03, 0, summary=True)[0] + 9 + 2 + 4 + 1,
                                                             ord("D")),
        "the summary says 199 /joint_state messages, the data holds 200": _count_199,
        "does not match the summary's chunk index": lambda buf: _bump(buf, _at(src, 0x08, 0, summary=True)[0] + 9
                                                                      + 16),
    }
    for needle, edit in cases.items():
        buf = bytearray(src)
        edit(buf)
        damaged(write(tmp_path, reseal(buf)), needle)


def _topic(src: bytes) -> tuple[int, int]:
    a, b = _at(src, 0x04, 0, summary=True)
    at = src.index(b"/joint_state", a, b)
    return at, at + len("/joint_state")


def _bump(buf: bytearray, pos: int) -> None:
    struct.pack_into("<Q", buf, pos, struct.unpack_from("<Q", buf, pos)[0] + 1)


def _count_199(buf: bytearray) -> None:
    a, b = _at(bytes(buf), 0x0B, 0, summary=True)
    entries = a + 9 + 8 + 2 + 4 * 4 + 16 + 4  # message, schema, channel, attachment, metadata, chunk counts, times
    found = False
    while entries < b:
        cid, count = struct.unpack_from("<HQ", buf, entries)
        if cid == 1:  # /joint_state
            assert count == 200
            struct.pack_into("<Q", buf, entries + 2, 199)
            found = True
        entries += 10
    assert found


def test_damage_in_each_part_of_the_data_section_is_named(short: Path, tmp_path: Path) -> None:
    """A flipped bit in a data-section Schema, Channel, Metadata framing, attachment, chunk (compressed bytes
    and header), message index and DataEnd: 'damaged' with what and where."""
    src = short.read_bytes()
    chunk, _ = _at(src, 0x06)
    urdf = _at(src, 0x09, 1)
    cases = {
        "the Schema record at byte": _at(src, 0x03)[0] + 40,
        "the Channel record at byte": _at(src, 0x04)[0] + 12,
        "the Metadata record at byte": _at(src, 0x0C)[0] + 9,  # its name's length
        "the attachment 'ur5_robot.urdf' at byte": urdf[0] + (urdf[1] - urdf[0]) // 2,
        f"the chunk at byte {chunk}": (chunk + _at(src, 0x06)[1]) // 2,
        "does not match the summary's chunk index": chunk + 9,  # message_start_time
        "the message index at byte": _at(src, 0x07)[0] + 9 + 6 + 20,
        "DataEnd": summary_start(src) - 13,  # its opcode: the summary no longer follows a DataEnd
    }
    for needle, pos in cases.items():
        damaged(write(tmp_path, _flip(src, pos)), needle)
    bad_crc = bytearray(with_data_crc(src))
    bad_crc[summary_start(src) - 4] ^= 1
    damaged(write(tmp_path, bytes(bad_crc)), "its data section (bytes 0–", "fails its CRC")
    assert_same(read_mcap(short), read_mcap(write(tmp_path, with_data_crc(src))))


def test_metadata_is_checked_against_its_copies_in_the_chunks(short: Path, tmp_path: Path) -> None:
    """In a file without a data-section CRC (older darc files, other writers), metadata values that have a copy
    elsewhere are checked: a torque limit, a joint name, the stop reason, the URDF's name; salvage then takes
    the CRC-checked copy and says so."""
    src, ref = without_data_crc(short.read_bytes()), read_mcap(short)
    darc_meta, result_meta = _at(src, 0x0C, 0), _at(src, 0x0C, 1)
    cases = [(darc_meta, b"[150.0, 150.0", b"[150.5, 150.0", "tau_max differs from the /joint_state effort limits"),
             (darc_meta, b'"elbow_joint"', b'"elbow_joins"', "joint names differ from the /joint_state"),
             (result_meta, b"\x09\x00\x00\x00completed", b"\x09\x00\x00\x00completes",
              "stop reason differs from its last /events stop message"),
             (darc_meta, b"ur5_robot.urdf", b"ur5_robot.urdg", "no attachment 'ur5_robot.urdg'")]
    for (a, b), old, new, needle in cases:
        at = src.index(old, a, b)
        path = write(tmp_path, src[:at] + new + src[at + len(new) :])
        damaged(path, needle)
        if "tau_max" in needle:
            part = read_mcap(path, salvage=True)
            assert part.tau_max.tobytes() == ref.tau_max.tobytes() and needle in (part.problem or "")
            assert_prefix(ref, part)
            assert part.steps == ref.steps and not part.complete


def test_a_refused_attachment_is_left_out_of_a_salvage(short: Path, tmp_path: Path) -> None:
    """An attachment that fails its CRC is never returned: salvage keeps every step, no URDF, and says why."""
    src, ref = short.read_bytes(), read_mcap(short)
    a, b = _at(src, 0x09, 1)
    part = read_mcap(write(tmp_path, _flip(src, (a + b) // 2)), salvage=True)
    assert part.urdf == "" and part.config_toml == ref.config_toml and not part.complete
    assert "ur5_robot.urdf" in (part.problem or "") and "fails its CRC" in (part.problem or "")
    assert_prefix(ref, part)
    assert part.steps == ref.steps


def test_damage_at_the_footer_is_damaged_not_truncated(short: Path, tmp_path: Path) -> None:
    """A flip in the footer's fields, its opcode or the closing magic bytes is 'damaged'; so is the opening
    magic; a file that is not MCAP at all says so."""
    src = short.read_bytes()
    footer = len(src) - 8 - 29
    for pos, needle in ((footer + 9, "summary"), (footer + 20, "summary"), (footer + 26, "summary section"),
                        (footer, "footer record"), (len(src) - 3, "closing magic"), (2, "opening magic")):
        text = damaged(write(tmp_path, _flip(src, pos, 3)), needle)
        assert "truncated" not in text
    refused(write(tmp_path, b"robot = 'ur5'\n" * 10), "is not an MCAP file")


def test_cuts_at_every_kind_of_place_are_truncated(short: Path, tmp_path: Path) -> None:
    """Cut inside the magic, header, schemas, attachments, chunk, after the data, in the summary, one byte short
    of the end: 'truncated' with the byte where it ends; salvage keeps only whole chunks, and needs the 'darc'
    metadata record; a darc run cut before its first whole chunk is refused too (no CRC-checked record says
    which channels and parameters it has: the summary is gone and no message confirms its Channel records)."""
    src, ref = short.read_bytes(), read_mcap(short)
    chunk = _at(src, 0x06)
    for cut in (0, 5, 20, _at(src, 0x03)[0] + 100, _at(src, 0x09)[0] + 50, chunk[0] + 1000, chunk[1],
                summary_start(src), summary_start(src) + 300, len(src) - 1):
        path = write(tmp_path, src[:cut])
        refused(path, "is truncated", f"byte {cut}", "pass --salvage")
        if cut < _at(src, 0x0C)[1]:
            refused(path, "truncated", "nothing before the damage can be salvaged", salvage=True)
        elif cut <= chunk[0] + 1000:  # no whole chunk before the cut: nothing checked names the parameters
            refused(path, "is truncated", "no step comes before the damage", "parameter names", salvage=True)
        else:
            part = read_mcap(path, salvage=True)
            assert part.steps == ref.steps and not part.complete
            assert_prefix(ref, part)


def test_salvage_of_a_cut_run_keeps_the_whole_chunks_before_the_cut(long_run: Path, tmp_path: Path) -> None:
    """Cut inside the second chunk of a 1500-step run: refused without salvage; salvage returns exactly the
    first 1000 rows and says where the file ends."""
    src = (long_run / "run.mcap").read_bytes()
    ref = read_mcap(long_run / "run.mcap")
    second = _at(src, 0x06, 1)
    path = write(tmp_path, src[: (second[0] + second[1]) // 2])
    refused(path, "is truncated", "before its footer")
    part = read_mcap(path, salvage=True)
    assert part.steps == 1000 and not part.complete
    assert (part.problem or "").startswith(f"truncated: it ends at byte {len(path.read_bytes())} inside the Chunk "
                                           f"record at byte {second[0]}")
    assert_prefix(ref, part)
    flipped = write(tmp_path, _flip(src, (second[0] + second[1]) // 2), "flipped.mcap")
    assert read_mcap(flipped, salvage=True).steps == 1000  # a chunk that fails its CRC ends the salvage


# --------------------------------------------------------------------------
# families: message bytes that are not what darc writes (every CRC valid)
# --------------------------------------------------------------------------


def _first_joint_state(tail: bytes) -> Callable[[str, int, Message], Message]:
    def edit(topic: str, k: int, msg: Message) -> Message:
        if topic == "/joint_state" and k == 0:
            msg.data = msg.data + tail
        return msg
    return edit


@pytest.mark.parametrize(("tail", "needle"), [
    (b"\x08\x80", "ends inside a protobuf varint"),
    (b"\x08" + b"\xff" * 11, "varint longer than 10 bytes"),
    (b"\x0b", "wire type 3"),
    (b"\x12\x7fab", "running past the message's end"),
    (b"\x09\x00", "running past the message's end"),  # a fixed64 with one byte
])
def test_malformed_message_bytes_are_damaged(short: Path, tmp_path: Path, tail: bytes, needle: str) -> None:
    """A message whose protobuf bytes end inside a varint, use an unknown wire type or claim more bytes than
    they hold (file otherwise valid, every CRC right): one 'damaged' line, never IndexError or DecodeError."""
    path = rebuild(short, tmp_path / "bad.mcap", _first_joint_state(tail))
    damaged(path, needle)
    refused(path, "is damaged", needle, salvage=True)


def test_arrays_of_the_wrong_size_and_broken_layouts_are_damaged(short: Path, tmp_path: Path) -> None:
    """Five joint positions instead of six, a layout that changes mid-channel, an /events message that is not
    a Log, a message of an undeclared channel, a step missing from one channel: each is 'damaged'."""
    def five_positions(topic: str, k: int, msg: Message) -> Message:
        if topic == "/joint_state":  # field 3, 48 bytes (after t and, in a chunk's first message, the names)
            at = msg.data.index(b"\x1a\x30", 9)
            msg.data = msg.data[:at] + b"\x1a\x28" + msg.data[at + 2 : at + 42] + msg.data[at + 50 :]
        return msg

    def moved(topic: str, k: int, msg: Message) -> Message:
        if topic == "/tracking_error" and k == 50:
            msg.data = msg.data[9:] + msg.data[:9]  # t last: valid protobuf, not darc's byte layout
        return msg

    def third_layout(topic: str, k: int, msg: Message) -> Message:
        if topic == "/joint_state" and k in (50, 51):  # unknown fixed32 fields: two more message sizes
            msg.data = msg.data + b"\x55\x00\x00\x00\x00" * (k - 49)
        return msg

    def not_a_log(topic: str, k: int, msg: Message) -> Message:
        if topic == "/events":
            msg.data = b"\x0a\x05ab"
        return msg

    def stray(topic: str, k: int, msg: Message) -> Message:
        if topic == "/control" and k == 3:
            msg.channel_id = 99
        return msg

    cases = {
        "hold 5 values of position, not 6": five_positions,
        "/tracking_error messages differ in layout": moved,
        "/joint_state messages come in 3 layouts": third_layout,
        "an /events message is not a foxglove.Log protobuf": not_a_log,
        "a message of channel 99": stray,
    }
    for needle, edit in cases.items():
        damaged(rebuild(short, tmp_path / "bad.mcap", edit), needle)
    dropped = rebuild(short, tmp_path / "bad.mcap", lambda t, k, m: None if t == "/control" and k == 7 else m)
    damaged(dropped, "channels hold different numbers of steps")


# --------------------------------------------------------------------------
# the CLI: one line, exit 2; salvage says what it recovered
# --------------------------------------------------------------------------


def _darc(*args: str) -> subprocess.CompletedProcess:
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-m", "darc_cli", *args], capture_output=True, text=True, env=env,
                          timeout=300, check=False)


def _one_line(result: subprocess.CompletedProcess, *needles: str) -> None:
    assert result.returncode == 2, result.stdout + result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "Traceback" not in result.stderr, result.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]


@pytest.mark.process
def test_cli_refuses_damaged_runs_and_reports_what_salvage_recovered(long_run: Path, tmp_path: Path) -> None:
    """replay, export --csv and compare of a damaged run: exit 2, one stderr line; replay/export --salvage of a
    run cut in its second chunk print 'salvaged: 1000 of 1500 steps, up to t = 0.999 s', not the stored
    'complete: 1500 steps'; a salvage that recovers no step is an error."""
    import shutil

    src = (long_run / "run.mcap").read_bytes()
    flipped = tmp_path / "flipped"
    shutil.copytree(long_run, flipped)
    a, _ = _at(src, 0x04, 0, summary=True)
    (flipped / "run.mcap").write_bytes(_flip(src, a + 12))
    _one_line(_darc("replay", str(flipped), "--rrd", str(tmp_path / "r.rrd")), "damaged", "--salvage")
    _one_line(_darc("export", str(flipped), "--csv", str(tmp_path / "csv")), "damaged", "--salvage")
    _one_line(_darc("compare", str(flipped), str(long_run)), "damaged", "--salvage")
    assert not (tmp_path / "csv").exists() and not (tmp_path / "r.rrd").exists()

    cut = tmp_path / "cut"
    shutil.copytree(long_run, cut)
    second = _at(src, 0x06, 1)
    (cut / "run.mcap").write_bytes(src[: second[0] + 100])
    replay = runner.invoke(app, ["replay", str(cut), "--salvage", "--rrd", str(tmp_path / "s.rrd")], terminal_width=250)
    assert replay.exit_code == 0, replay.output
    assert "salvaged: 1000 of 1500 steps, up to t = 0.999 s (truncated: it ends at byte" in replay.output
    assert "complete:" not in replay.output and "(1500 steps" not in replay.output
    export = runner.invoke(app, ["export", str(cut), "--salvage", "--csv", str(tmp_path / "csv")],
                           terminal_width=250)
    assert export.exit_code == 0 and "salvaged: 1000 of 1500 steps" in export.output, export.output
    assert len((tmp_path / "csv" / "trace.csv").read_text().splitlines()) == 1 + 1000

    (cut / "run.mcap").write_bytes(src[: _at(src, 0x06, 0)[0] + 100])
    for command in (["replay", str(cut), "--salvage", "--rrd", str(tmp_path / "z.rrd")],
                    ["export", str(cut), "--salvage", "--csv", str(tmp_path / "zero")]):
        one_line_error(runner.invoke(app, command, terminal_width=250), "--salvage recovered 0 steps", "truncated")
    assert not (tmp_path / "zero").exists() and not (tmp_path / "z.rrd").exists()


def test_zstd_errors_never_escape(short: Path, tmp_path: Path) -> None:
    """A chunk whose zstd frame header claims another size, or whose frame is garbage, is 'damaged' before any
    buffer of the claimed size is allocated."""
    src = short.read_bytes()
    chunk, end = _at(src, 0x06)
    header = chunk + 9 + 8 + 8 + 8 + 4 + 4 + len("zstd") + 8
    assert zstandard.frame_content_size(src[header:end]) > 0
    for pos, bit in ((header + 5, 6), (header, 0), (header + 4, 7)):  # content size, magic, frame descriptor
        damaged(write(tmp_path, _flip(src, pos, bit)), f"the chunk at byte {chunk}")


# --------------------------------------------------------------------------
# salvage past a damaged chunk of the 3-D view channels
# --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def viewed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 1.5 s pd run folder with the 3-D channels: the mesh chunk (/scene alone), two data chunks, /events."""
    record = record_run(prepare(LONG), [McapRecorder(process=False)], root=tmp_path_factory.mktemp("logs"))
    return record.folder


def _chunk_topics(src: bytes) -> list[tuple[int, int, set[str]]]:
    """(start, end, topics) of every chunk, from an intact file's summary (read with the mcap library)."""
    import io

    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(src)).get_summary()
    assert summary is not None
    topic = {c.id: c.topic for c in summary.channels.values()}
    return [(ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length,
             {topic[c] for c in ci.message_index_offsets}) for ci in summary.chunk_indexes]


def test_salvage_steps_over_a_damaged_mesh_chunk(viewed: Path, tmp_path: Path) -> None:
    """Bytes flipped in the mesh chunk (compressed data, or its CRC), with or without a readable summary:
    refused without --salvage; salvage reads every step bit for bit and names the chunk it skipped; cut in the
    second data chunk as well, it reads the first 1000."""
    src = (viewed / "run.mcap").read_bytes()
    ref = read_mcap(viewed / "run.mcap")
    chunks = _chunk_topics(src)
    mesh, end, topics = chunks[0]
    assert topics == {"/scene"} and end - mesh > 1_000_000  # the robot's meshes, first in the file
    a, _ = _at(src, 0x04, 0, summary=True)
    for pos in (mesh + (end - mesh) // 3, end - 200, mesh + 9 + 8 + 8 + 8):  # its zstd data; its uncompressed_crc
        for summary_ok in (True, False):
            buf = _flip(src, pos) if summary_ok else _flip(_flip(src, pos), a + 12)  # + a summary failing its CRC
            path = write(tmp_path, buf)
            refused(path, "is damaged", f"the chunk at byte {mesh}" if summary_ok else "summary")
            part = read_mcap(path, salvage=True)
            assert part.steps == ref.steps == 1500 and not part.complete
            assert f"the chunk at byte {mesh}" in (part.problem or "") and "(skipped: it holds only /scene)" in \
                (part.problem or ""), part.problem
            assert_prefix(ref, part)
            assert part.events == ref.events and part.stop_reason == ref.stop_reason
    second, second_end, _ = chunks[2]
    cut = write(tmp_path, _flip(src, mesh + 1000)[: (second + second_end) // 2])  # and cut in the second data chunk
    part = read_mcap(cut, salvage=True)
    assert part.steps == 1000 and "(skipped: it holds only /scene); and it ends at byte" in (part.problem or "")
    assert_prefix(ref, part)


def test_a_damaged_chunk_with_steps_still_ends_the_salvage(viewed: Path, tmp_path: Path) -> None:
    """A flip in a data chunk (numeric channels with /tf and the poses) ends the salvage at the last whole step
    before it, as without the 3-D channels: 0 steps for the first, 1000 for the second; so does a mesh chunk
    whose message index now names a numeric channel (its sources disagree)."""
    src = (viewed / "run.mcap").read_bytes()
    ref = read_mcap(viewed / "run.mcap")
    chunks = _chunk_topics(src)
    for k, steps in ((1, 0), (2, 1000)):
        start, end, topics = chunks[k]
        assert {"/joint_state", "/tf"} <= topics
        part = read_mcap(write(tmp_path, _flip(src, (start + end) // 2)), salvage=True)
        assert part.steps == steps and f"the chunk at byte {start} fails its CRC" in (part.problem or "")
        assert "skipped" not in (part.problem or "")
        assert_prefix(ref, part)
    mesh, end, _ = chunks[0]
    index = end  # its message index record follows it: opcode, length, then the channel id
    assert src[index] == 0x07
    js = next(cid for cid, t in _channel_ids(src).items() if t == "/joint_state")
    buf = bytearray(_flip(src, mesh + 1000))
    struct.pack_into("<H", buf, index + 9, js)
    for data in (bytes(buf), _flip(bytes(buf), _at(src, 0x04, 0, summary=True)[0] + 12)):  # summary whole, damaged
        part = read_mcap(write(tmp_path, data), salvage=True)
        assert part.steps == 0 and "skipped" not in (part.problem or ""), part.problem


def _channel_ids(src: bytes) -> dict[int, str]:
    import io

    from mcap.reader import make_reader

    summary = make_reader(io.BytesIO(src)).get_summary()
    assert summary is not None
    return {c.id: c.topic for c in summary.channels.values()}


def test_cli_on_a_run_with_a_damaged_mesh_chunk(viewed: Path, tmp_path: Path) -> None:
    """`darc runs` lists the folder; `replay` refuses it in one line; `replay --salvage` recovers every step
    and says which chunk it skipped."""
    import shutil

    folder = tmp_path / "logs" / viewed.name
    shutil.copytree(viewed, folder)
    src = (viewed / "run.mcap").read_bytes()
    mesh, end, _ = _chunk_topics(src)[0]
    (folder / "run.mcap").write_bytes(_flip(src, (mesh + end) // 2))
    listed = runner.invoke(app, ["runs", "--root", str(tmp_path / "logs")], terminal_width=250)
    assert listed.exit_code == 0 and viewed.name in listed.output, listed.output
    one_line_error(runner.invoke(app, ["replay", str(folder), "--rrd", str(tmp_path / "r.rrd")],
                                 terminal_width=250), "damaged", "--salvage")
    replay = runner.invoke(app, ["replay", str(folder), "--salvage", "--rrd", str(tmp_path / "s.rrd")],
                           terminal_width=250)
    assert replay.exit_code == 0, replay.output
    assert "salvaged: 1500 of 1500 steps" in replay.output and "skipped: it holds only /scene" in replay.output
    assert "Traceback" not in replay.output and (tmp_path / "s.rrd").stat().st_size > 0


# --------------------------------------------------------------------------
# salvage: every value from a record some CRC checked
# --------------------------------------------------------------------------


def test_salvage_takes_no_name_from_an_unchecked_channel_record(short: Path, tmp_path: Path) -> None:
    """Summary damaged, a letter of a parameter name flipped in the data section's /adaptation Channel record and
    the chunk damaged: no CRC vouches for that record, so the salvage is refused rather than the name returned."""
    src = short.read_bytes()
    summary_channel, _ = _at(src, 0x04, 0, summary=True)
    channels = [(a, b) for op, a, b in records(src) if op == 0x04 and a < summary_start(src)]
    a, b = next((a, b) for a, b in channels if b"/adaptation" in src[a:b])
    at = src.index(b"fv.wrist_2_joint", a, b) + 6
    chunk = _at(src, 0x06)
    buf = _flip(_flip(_flip(src, summary_channel + 12), at, 1), (chunk[0] + chunk[1]) // 2)
    assert b"fv.wriqt_2_joint" in buf[a:b]
    refused(write(tmp_path, buf), "is damaged", "no step comes before the damage", "Channel records", salvage=True)


def test_salvage_keeps_only_metadata_a_checked_copy_confirms(short: Path, tmp_path: Path) -> None:
    """A flip in the 'darc' metadata record (a version) and one in the only data chunk: the summary is whole, the
    data-section CRC is never reached, so the salvage returns the parameter names (summary's CRC), the config and
    URDF (attachment CRCs), and of the metadata only what config.toml confirms; no summary, no versions."""
    src, ref = short.read_bytes(), read_mcap(short)
    meta, meta_end = _at(src, 0x0C)
    at = src.index(b"0.1.0", meta, meta_end)  # version.darc
    chunk = _at(src, 0x06)
    part = read_mcap(write(tmp_path, _flip(_flip(src, at, 1), (chunk[0] + chunk[1]) // 2)), salvage=True)
    assert part.steps == 0 and not part.complete and part.parameter_names == ref.parameter_names
    assert part.config_toml == ref.config_toml and part.urdf == ref.urdf and part.summary == {}
    assert part.metadata.items() <= ref.metadata.items() and "version.darc" not in part.metadata
    assert {k: part.metadata[k] for k in ("robot", "controller", "rate_hz")} == \
        {k: ref.metadata[k] for k in ("robot", "controller", "rate_hz")}


def test_fixed_gain_controllers_are_the_ones_without_parameters() -> None:
    """The controllers a salvage takes to have no /adaptation channel are exactly those that estimate nothing."""
    from darc_cli.config import CONTROLLERS
    from darc_cli.recorders.mcap_reader import FIXED_GAIN_CONTROLLERS

    fixed = {k for k in CONTROLLERS if not prepare({"robot": "ur5", "controller": {"kind": k},
                                                     "duration": 0.01}).parameter_names}
    assert fixed == set(FIXED_GAIN_CONTROLLERS)
