"""Writing run.mcap: the MCAP container in whole chunks, and the whole file from a run's plain data.

:class:`McapFile` writes the records (chunks with their message indexes, the summary,
its offsets and CRCs) with the ``mcap`` library's record classes, except the per-message
records and message indexes, which are NumPy arrays (:mod:`darc_cli.recorders.mcap_encoder`).
:class:`McapWriter` is the file from a picklable setup: the writer process
(:mod:`darc_cli.recorders.worker`) runs it, and the recorder in-process when there is none
(docs/design.md §6; why a hand-written container: docs/recording.md).
"""

from __future__ import annotations

import struct
import time
import zlib
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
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
from mcap.well_known import MessageEncoding, SchemaEncoding

from darc_cli.recorders.foxglove_view import VIEW_TOPICS, View, schema_data
from darc_cli.recorders.mcap_container import MCAP0_MAGIC
from darc_cli.recorders.mcap_encoder import BlockEncoder, Layout, channel_metadata, log_message, topic_layouts
from darc_cli.recorders.mcap_schema import TOPICS, file_descriptor_set
from darc_cli.recorders.rows import BLOCK_ROWS, Rows
from darc_cli.recorders.rundata import Event, stop_event

__all__ = ["PROFILE", "McapFile", "McapWriter", "record_bytes"]

PROFILE = ""  # no ROS profile: plain protobuf channels


def record_bytes(rec: Any) -> bytes:
    """One record of the ``mcap`` library's classes as its bytes (opcode, length, body)."""
    builder = RecordBuilder()
    rec.write(builder)
    return builder.end()


class McapFile:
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
        self._write(MCAP0_MAGIC)
        self._write(record_bytes(Header(profile=PROFILE, library=library)))

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        self.data_crc = zlib.crc32(data, self.data_crc)
        self.stream.write(data)

    # records outside chunks
    def add_schema(self, name: str, data: bytes) -> int:
        schema = Schema(id=len(self.schemas) + 1, name=name, encoding=SchemaEncoding.Protobuf, data=data)
        self.schemas.append(schema)
        self.stats.schema_count += 1
        self._write(record_bytes(schema))
        return schema.id

    def add_channel(self, topic: str, schema_id: int, metadata: dict[str, str]) -> int:
        channel = Channel(id=len(self.channels) + 1, topic=topic, message_encoding=MessageEncoding.Protobuf,
                          schema_id=schema_id,
                          metadata=metadata)
        self.channels.append(channel)
        self.stats.channel_count += 1
        self._write(record_bytes(channel))
        return channel.id

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        data_bytes = record_bytes(Metadata(name=name, metadata=data))
        self.metadata_indexes.append(MetadataIndex(offset=self.stream.tell(), length=len(data_bytes), name=name))
        self.stats.metadata_count += 1
        self._write(data_bytes)

    def add_attachment(self, name: str, media_type: str, data: bytes) -> None:
        now = time.time_ns()
        att = Attachment(create_time=now, log_time=0, name=name, media_type=media_type, data=data)
        data_bytes = record_bytes(att)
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
        chunk_bytes = record_bytes(chunk)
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
            part = struct.pack("<BQ", Opcode.MESSAGE_INDEX, len(body)) + body
            offsets[cid] = pos
            pos += len(part)
            parts.append(part)
        self._write(b"".join(parts))
        self.chunk_index_records += record_bytes(
            ChunkIndex(message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
                       chunk_length=len(chunk_bytes), message_index_offsets=offsets,
                       message_index_length=pos - index_start, compression="zstd",
                       compressed_size=len(compressed), uncompressed_size=size)
        )

    def close(self) -> None:
        """Data end, summary (schemas, channels, statistics, indexes), summary offsets, footer; always closes."""
        try:
            self.stream.write(record_bytes(DataEnd(data_section_crc=self.data_crc)))
            summary_start = self.stream.tell()
            groups: list[tuple[int, bytes | bytearray]] = [
                (Opcode.SCHEMA, b"".join(record_bytes(x) for x in self.schemas)),
                (Opcode.CHANNEL, b"".join(record_bytes(x) for x in self.channels)),
                (Opcode.STATISTICS, record_bytes(self.stats)), (Opcode.CHUNK_INDEX, self.chunk_index_records),
                (Opcode.ATTACHMENT_INDEX, b"".join(record_bytes(x) for x in self.attachment_indexes)),
                (Opcode.METADATA_INDEX, b"".join(record_bytes(x) for x in self.metadata_indexes)),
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
            summary += b"".join(record_bytes(x) for x in offsets)
            crc = zlib.crc32(summary)
            crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, offset_start), crc)
            self.stream.write(summary)
            self.stream.write(record_bytes(Footer(summary_start=summary_start, summary_offset_start=offset_start,
                                             summary_crc=crc)))
            self.stream.write(MCAP0_MAGIC)
        finally:
            self.stream.close()


class McapWriter:
    """The whole file from plain data: used in-process or in the writer process
    (:class:`~darc_cli.recorders.worker.Worker`).

    ``setup`` holds only picklable values (no robot, no trace), see
    :meth:`~darc_cli.recorders.mcap.McapRecorder.start`.
    """

    def __init__(self, setup: dict[str, Any]) -> None:
        self.file = McapFile(Path(setup["path"]), level=setup["level"], library=setup["library"])
        f = self.file
        joints, names = tuple(setup["joints"]), tuple(setup["parameter_names"])
        descriptor = file_descriptor_set().SerializeToString()
        schema_ids: dict[str, int] = {}
        layouts: dict[int, tuple[str, Layout]] = {}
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
        self.encoder = BlockEncoder(layouts, lean, max_rows=BLOCK_ROWS)
        self.view: Any = None  # the 3-D channels (foxglove_view), when the setup asks for them
        self.view_channels: dict[str, int] = {}
        self.view_seq: dict[int, int] = defaultdict(int)
        if setup.get("view"):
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
        return struct.pack("<BQHIQQ", Opcode.MESSAGE, 2 + 4 + 8 + 8 + len(data), cid, seq, ns, ns) + data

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
                          publish_time=round(ev.t * 1e9), data=log_message(ev))
            self.seq_events += 1
            out.append(record_bytes(msg))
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
        if done < len(data):
            pieces.append(data[done:])
        records = pieces[0] if len(pieces) == 1 else b"".join(pieces)
        # each row moves by the extras slotted in before it: one pass, not a pass over the block per extra
        lengths = np.array([len(rec) for _ns, _c, rec in extras], dtype=np.int64)
        moved = np.zeros(n + 1, dtype=np.int64)
        np.add.at(moved, cut, lengths)
        row_start = row_offsets + np.cumsum(moved[:n])
        index: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        for cid, offsets in channel_offsets.items():
            index[cid] = (log_ns, (row_start + offsets).astype(np.uint64))
        for cid, (times, offs) in extra_index.items():
            index[cid] = (np.array(times, dtype=np.uint64), np.array(offs, dtype=np.uint64))
        self.file.add_chunk(records, index)
