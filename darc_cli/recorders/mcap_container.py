"""An MCAP file's records, read with every check the format offers (docs/design.md §6).

:func:`read_records` parses the whole file and verifies, before anything is
decoded: the magic bytes; the footer; the summary CRC (it covers the Schema,
Channel, Statistics and index records and the footer's own offsets); every
chunk's ``uncompressed_crc`` (and its zstd frame); the data-section CRC in
DataEnd when it is not zero; every attachment's CRC; and that the data section
agrees with the summary: each Schema and Channel record equals its summary
copy, each chunk, attachment, metadata and message-index record is where its
index says and has the fields the index repeats, the message counts per channel,
the chunk, schema, channel, attachment and metadata counts and the time range
equal the Statistics record, and every message's channel exists. Anything else
is :class:`DamagedError` naming the byte where it was found.

Why not the ``mcap`` library's readers: its ``StreamReader`` checks chunk and
data-section CRCs only, skips attachment CRCs and the summary CRC, and accepts
short reads at a record's end (a length that grew reads as a shorter string);
its seeking reader trusts the summary. Records are parsed here with bounded
reads into the library's record classes.

``salvage=True``: reading stops at the first damage in the data section and
returns what came before it (whole, CRC-valid chunks only), with the damage as
``problem``; a damaged or missing summary is then only reported. One exception:
a damaged chunk whose channels all have a topic in ``skippable`` (darc's 3-D view
channels, which its reader does not read back — the robot's meshes are a chunk of
their own ahead of the steps) is stepped over, named in ``problem`` with its
topics, and the walk goes on with the next record. Its channels are taken from
the summary's chunk index when the summary passed its CRC (and gives this chunk
the length its record frames), else from the message index records that follow
it, and — when it still decompresses — from its own message records too: every
source there is must name only skippable topics, so a chunk holding any step is
never skipped (the steps stay a prefix, never a gap).

Schema, Channel and Metadata records carry no CRC of their own: the summary's CRC
covers its copies of the first two, the data section's CRC (in DataEnd) all three.
:class:`Contents` says which of them a CRC that passed covered (``channels_checked``,
``metadata_checked``), so a salvage's reader returns no value from an unchecked one
that no checked copy (a message in a checked chunk, an attachment) confirms.
"""

from __future__ import annotations

import mmap
import struct
import zlib
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np
import zstandard
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

__all__ = ["Contents", "DamagedError", "looks_like_mcap", "read_metadata_checked", "read_records"]

#: The MCAP magic (``mcap.writer.MCAP0_MAGIC``; that module imports importlib.metadata, ≈ 60 ms in a writer process)
MCAP0_MAGIC = b"\x89MCAP0\r\n"
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4
DATA_END_SIZE = 1 + 8 + 4
MAX_CHUNK = 1 << 30  # a darc chunk is ≈ 1.3 MB; a larger claim is a damaged size field, not a buffer to allocate
_NAMES = {op: op.name.title().replace("_", "") for op in Opcode}  # MESSAGE_INDEX → MessageIndex


class DamagedError(Exception):
    """The file's bytes are not what its writer wrote: ``str`` says what and where; ``truncated``: it ends early;
    ``end``: it is whole up to this byte, and more bytes follow (something was appended to it)."""

    def __init__(self, what: str, *, truncated: bool = False, end: int | None = None) -> None:
        super().__init__(what)
        self.truncated = truncated
        self.end = end

    @property
    def state(self) -> str:
        """``truncated``, ``appended`` or ``damaged``: how to say what happened to the file."""
        return "truncated" if self.truncated else "appended" if self.end is not None else "damaged"


@dataclass
class Contents:
    """The records of the data section that passed every check, in file order per channel."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    data: dict[int, list[bytes]] = field(default_factory=lambda: defaultdict(list))  # channel → message bytes
    times: dict[int, list[int]] = field(default_factory=lambda: defaultdict(list))  # channel → log times, ns
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: dict[str, Attachment] = field(default_factory=dict)
    problem: str | None = None  # salvage only: the damage that ended the read (None: the file is whole)
    truncated: bool = False
    state: str = "damaged"  # of the first problem: DamagedError.state
    #: the Schema and Channel records are covered by a CRC that passed (the summary's, or the data section's)
    channels_checked: bool = False
    #: the Metadata records are covered by a CRC that passed (only the data section's covers their values)
    metadata_checked: bool = False


class _Cursor:
    """Bounded little-endian reads of one record's body: reading past its end is :class:`DamagedError`."""

    def __init__(self, buf: bytes, start: int, end: int, what: str) -> None:
        self.buf, self.pos, self.end, self.what = buf, start, end, what

    def skip(self, n: int) -> int:
        """Step over ``n`` bytes; where they start."""
        at = self.pos
        if n < 0 or at + n > self.end:
            raise DamagedError(f"{self.what} has a field running past the record's end")
        self.pos = at + n
        return at

    def u8(self) -> int:
        return self.buf[self.skip(1)]

    def u16(self) -> int:
        return int.from_bytes(self.buf[(at := self.skip(2)) : at + 2], "little")

    def u32(self) -> int:
        return int.from_bytes(self.buf[(at := self.skip(4)) : at + 4], "little")

    def u64(self) -> int:
        return int.from_bytes(self.buf[(at := self.skip(8)) : at + 8], "little")

    def raw(self, n: int) -> bytes:
        at = self.skip(n)
        return self.buf[at : at + n]

    def string(self) -> str:
        try:
            return self.raw(self.u32()).decode("utf-8")
        except UnicodeDecodeError:
            raise DamagedError(f"{self.what} has a string that is not UTF-8") from None

    def string_map(self) -> dict[str, str]:
        stop = self.u32()
        stop += self.pos
        if stop > self.end:
            raise DamagedError(f"{self.what} has a map running past the record's end")
        out: dict[str, str] = {}
        while self.pos < stop:
            key = self.string()
            out[key] = self.string()
        if self.pos != stop:
            raise DamagedError(f"{self.what} has a map whose entries overrun its length")
        return out

    def id_map(self) -> dict[int, int]:
        """A ``Map<uint16, uint64>`` (channel id → count or offset)."""
        size = self.u32()
        if size % 10:
            raise DamagedError(f"{self.what} has a map of {size} bytes, not whole (uint16, uint64) entries")
        out = {}
        for _ in range(size // 10):
            key = self.u16()
            if key in out:
                raise DamagedError(f"{self.what} lists channel {key} twice")
            out[key] = self.u64()
        return out

    def done(self) -> None:
        if self.pos != self.end:
            raise DamagedError(f"{self.what} has {self.end - self.pos} bytes its fields do not account for")


def _hamming(a: bytes, b: bytes) -> int:
    return sum(bin(x ^ y).count("1") for x, y in zip(a, b, strict=True))


@dataclass
class _Summary:
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    statistics: Statistics
    chunks: dict[int, ChunkIndex]  # chunk record offset → index
    attachments: dict[int, AttachmentIndex]
    metadata: dict[int, MetadataIndex]
    data_end: int  # where DataEnd starts
    crc_checked: bool = True  # False: the footer's summary CRC is 0 (nothing vouches for the summary)


def looks_like_mcap(buf: bytes) -> bool:
    """Starts with the MCAP magic bytes, or with something a few flipped bits away from them."""
    return _hamming(buf[:8], MCAP0_MAGIC[: len(buf[:8])]) <= 4


def read_records(buf: bytes, *, salvage: bool = False, skippable: frozenset[str] = frozenset()) -> Contents:
    """Every record of an MCAP file held in ``buf``, verified (see the module docstring); ``skippable``: the
    topics of chunks a salvage may step over when damaged."""
    if len(buf) < len(MCAP0_MAGIC) and MCAP0_MAGIC.startswith(buf):
        raise DamagedError(f"it ends at byte {len(buf)}, before its first record", truncated=True)
    if len(buf) < len(MCAP0_MAGIC) or buf[:8] != MCAP0_MAGIC:
        if looks_like_mcap(buf):
            raise DamagedError("its opening magic bytes are damaged")
        raise DamagedError("it does not start with the MCAP magic bytes, so it is not an MCAP file")
    out = Contents()
    summary: _Summary | None = None
    footer_at = -1
    problems: list[DamagedError] = []
    end = _appended(buf)
    if end is not None:
        appended = DamagedError(f"it has {len(buf) - end} bytes after its end (the MCAP file closes at byte {end}; "
                                "something was appended to it)", end=end)
        if not salvage:
            raise appended
        problems.append(appended)
        buf = buf[:end]  # what follows the closing magic bytes is not the writer's: read the file they close
    try:
        footer_at = _find_footer(buf)
        summary = _read_summary(buf, footer_at)
    except DamagedError as err:
        if not salvage:
            raise
        problems.append(err)
    limit = summary.data_end + DATA_END_SIZE if summary is not None else footer_at if footer_at > 0 else len(buf)
    walk = _DataWalk(buf, out, summary, limit, truncatable=footer_at < 0, salvage=salvage, skippable=skippable)
    try:
        walk.run()
    except DamagedError as err:
        if not salvage:
            raise
        if problems and problems[0].truncated and err.truncated:
            problems.clear()  # where in the data section the file ends says more than "no footer"
        problems += [*walk.skipped, err]
    else:
        problems += walk.skipped
    if problems:
        out.truncated = problems[0].truncated
        out.state = problems[0].state
        out.problem = "; and ".join(str(p) for p in problems)
    # what no CRC vouches for must not reach a salvage's values (its reader takes checked copies or refuses)
    out.channels_checked = walk.data_checked or (summary is not None and summary.crc_checked)
    out.metadata_checked = walk.data_checked
    return out


def _appended(buf: bytes) -> int | None:
    """Where a whole MCAP file inside ``buf`` ends (its Footer and closing magic bytes), when more bytes follow
    it; ``None`` when ``buf`` ends with its closing magic bytes or holds no earlier end."""
    if buf[-8:] == MCAP0_MAGIC:
        return None
    footer = bytes((Opcode.FOOTER,)) + (FOOTER_SIZE - 9).to_bytes(8, "little")
    at = buf.rfind(footer)
    while at >= 8:
        end = at + FOOTER_SIZE + 8
        if buf[at + FOOTER_SIZE : end] == MCAP0_MAGIC:
            return end
        at = buf.rfind(footer, 0, at)
    return None


def _find_footer(buf: bytes) -> int:
    """Offset of the Footer record; a file that ends before one is :class:`DamagedError` ``truncated``."""
    at = len(buf) - 8 - FOOTER_SIZE
    tail_ok = buf[-8:] == MCAP0_MAGIC
    head_ok = at >= 8 and buf[at : at + 9] == bytes((Opcode.FOOTER,)) + (FOOTER_SIZE - 9).to_bytes(8, "little")
    if tail_ok and head_ok:
        return at
    if tail_ok:
        raise DamagedError(f"its footer record at byte {max(at, 0)} is damaged (the closing magic bytes are there)")
    if head_ok or (len(buf) >= 16 and _hamming(buf[-8:], MCAP0_MAGIC) <= 4):
        raise DamagedError("its closing magic bytes are damaged")
    raise DamagedError(f"it ends at byte {len(buf)} before its footer", truncated=True)


def _frame(buf: bytes, pos: int, limit: int, where: str, truncatable: bool) -> tuple[int, int]:
    """``(opcode, end)`` of the record at ``pos``; a record running past ``limit`` is damage (or truncation)."""
    if pos + 9 > limit:
        if truncatable and pos + 9 > len(buf):
            raise DamagedError(f"it ends at byte {len(buf)} inside the record at byte {pos}", truncated=True)
        raise DamagedError(f"the record at byte {pos} runs past the end of {where}")
    opcode = buf[pos]
    end = pos + 9 + int.from_bytes(buf[pos + 1 : pos + 9], "little")
    if end > limit:
        if truncatable and limit == len(buf):
            raise DamagedError(f"it ends at byte {len(buf)} inside the {_NAMES.get(opcode, 'record')} record "
                               f"at byte {pos}", truncated=True)
        raise DamagedError(f"the {_NAMES.get(opcode, f'opcode {opcode:#x}')} record at byte {pos} claims "
                           f"{end - pos - 9} bytes, past the end of {where}")
    return opcode, end


def _read_summary(buf: bytes, footer_at: int) -> _Summary:
    f = _Cursor(buf, footer_at + 9, footer_at + FOOTER_SIZE, f"the footer at byte {footer_at}")
    start, offsets_start, crc = f.u64(), f.u64(), f.u32()
    if not (8 < start <= footer_at and (offsets_start == 0 or start <= offsets_start <= footer_at)):
        raise DamagedError(f"its footer at byte {footer_at} points the summary outside the file "
                           f"(summary at byte {start}, offsets at byte {offsets_start})")
    if crc != 0 and zlib.crc32(memoryview(buf)[start : footer_at + 9 + 16]) != crc:
        raise DamagedError(f"its summary section (bytes {start}–{footer_at + FOOTER_SIZE}) fails its CRC")
    data_end = start - DATA_END_SIZE
    if data_end < 8 or buf[data_end : data_end + 9] != bytes((Opcode.DATA_END,)) + (4).to_bytes(8, "little"):
        raise DamagedError(f"the summary at byte {start} does not follow a DataEnd record")
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    stats: list[Statistics] = []
    chunks: dict[int, ChunkIndex] = {}
    attachments: dict[int, AttachmentIndex] = {}
    metadata: dict[int, MetadataIndex] = {}
    groups: list[SummaryOffset] = []
    records: list[tuple[int, int, int]] = []  # (start, end, opcode)
    pos = start
    while pos < footer_at:
        opcode, end = _frame(buf, pos, footer_at, "the summary", truncatable=False)
        c = _Cursor(buf, pos + 9, end, f"the summary's {_NAMES.get(opcode, 'record')} at byte {pos}")
        if (opcode == Opcode.SUMMARY_OFFSET) != (offsets_start != 0 and pos >= offsets_start):
            raise DamagedError(f"the summary's {_NAMES.get(opcode, 'record')} at byte {pos} is not where the footer "
                               f"says summary offsets begin (byte {offsets_start})")
        if opcode == Opcode.SCHEMA:
            _unique(schemas, _schema(c), pos)
        elif opcode == Opcode.CHANNEL:
            _unique(channels, _channel(c), pos)
        elif opcode == Opcode.STATISTICS:
            stats.append(_statistics(c))
        elif opcode == Opcode.CHUNK_INDEX:
            index = _chunk_index(c)
            chunks[index.chunk_start_offset] = index
        elif opcode == Opcode.ATTACHMENT_INDEX:
            att = AttachmentIndex(offset=c.u64(), length=c.u64(), log_time=c.u64(), create_time=c.u64(),
                                  data_size=c.u64(), name=c.string(), media_type=c.string())
            attachments[att.offset] = att
        elif opcode == Opcode.METADATA_INDEX:
            meta = MetadataIndex(offset=c.u64(), length=c.u64(), name=c.string())
            metadata[meta.offset] = meta
        elif opcode == Opcode.SUMMARY_OFFSET:
            groups.append(SummaryOffset(group_opcode=c.u8(), group_start=c.u64(), group_length=c.u64()))
        else:
            raise DamagedError(f"the summary holds an unexpected {_NAMES.get(opcode, f'opcode {opcode:#x}')} record "
                               f"at byte {pos}")
        c.done()
        records.append((pos, end, opcode))
        pos = end
    if len(stats) != 1:
        raise DamagedError(f"the summary holds {len(stats)} Statistics records, not one")
    _check_groups(groups, records)
    return _Summary(schemas, channels, stats[0], chunks, attachments, metadata, data_end, crc_checked=crc != 0)


def _unique(table: dict[int, Schema] | dict[int, Channel], rec: Schema | Channel, pos: int) -> None:
    if rec.id in table or rec.id == 0:
        raise DamagedError(f"the {type(rec).__name__} record at byte {pos} reuses id {rec.id}")
    table[rec.id] = rec  # type: ignore[assignment]


def _check_groups(groups: list[SummaryOffset], records: list[tuple[int, int, int]]) -> None:
    """Each SummaryOffset spans exactly the summary records of its opcode."""
    for g in groups:
        inside = [(a, b, op) for a, b, op in records if g.group_start <= a < g.group_start + g.group_length]
        all_of = [(a, b, op) for a, b, op in records if op == g.group_opcode]
        if not inside or inside != all_of or inside[0][0] != g.group_start or \
                inside[-1][1] != g.group_start + g.group_length:
            raise DamagedError(f"the summary offset for {_NAMES.get(g.group_opcode, f'opcode {g.group_opcode:#x}')} "
                               f"records (byte {g.group_start}, {g.group_length} bytes) does not match them")
    covered = {g.group_opcode for g in groups}
    if len(covered) != len(groups) or covered != {op for *_, op in records if op != Opcode.SUMMARY_OFFSET}:
        raise DamagedError("the summary offsets do not list each group of summary records once")


def _schema(c: _Cursor) -> Schema:
    return Schema(id=c.u16(), name=c.string(), encoding=c.string(), data=c.raw(c.u32()))


def _channel(c: _Cursor) -> Channel:
    return Channel(id=c.u16(), schema_id=c.u16(), topic=c.string(), message_encoding=c.string(),
                   metadata=c.string_map())


def _statistics(c: _Cursor) -> Statistics:
    return Statistics(message_count=c.u64(), schema_count=c.u16(), channel_count=c.u32(), attachment_count=c.u32(),
                      metadata_count=c.u32(), chunk_count=c.u32(), message_start_time=c.u64(),
                      message_end_time=c.u64(), channel_message_counts=c.id_map())


def _chunk_index(c: _Cursor) -> ChunkIndex:
    return ChunkIndex(message_start_time=c.u64(), message_end_time=c.u64(), chunk_start_offset=c.u64(),
                      chunk_length=c.u64(), message_index_offsets=c.id_map(), message_index_length=c.u64(),
                      compression=c.string(), compressed_size=c.u64(), uncompressed_size=c.u64())


class _DataWalk:
    """The data section, record by record, each checked against itself and against the summary."""

    def __init__(self, buf: bytes, out: Contents, summary: _Summary | None, limit: int, *, truncatable: bool,
                 salvage: bool, skippable: frozenset[str] = frozenset()) -> None:
        self.buf, self.out, self.summary, self.limit, self.truncatable = buf, out, summary, limit, truncatable
        self.salvage, self.skippable = salvage, skippable
        self.skipped_chunks = 0  # salvage: damaged chunks of skippable topics stepped over
        self.after_skipped = False  # the records now read are the message indexes of a skipped chunk
        self.skipped: list[DamagedError] = []  # salvage: damaged records stepped over (their framing was whole)
        self.data_checked = False  # the data section's CRC (in DataEnd) is not zero and passed
        if salvage and summary is not None:
            # the summary passed its CRC: its schemas and channels stand in for damaged copies in the data section
            out.schemas, out.channels = dict(summary.schemas), dict(summary.channels)
        self.counts: dict[int, int] = defaultdict(int)
        self.chunks = self.attachments = self.metadata = 0
        self.t_range: list[int] = []
        self.last_chunk: tuple[int, dict[int, tuple[list[int], list[int]]]] | None = None
        self.indexes_seen: dict[int, int] = {}  # message index records after the last chunk: channel → offset
        self.index_end = 0

    def run(self) -> None:
        buf, pos = self.buf, 8
        opcode, end = _frame(buf, pos, self.limit, "the data section", self.truncatable)
        if opcode != Opcode.HEADER:
            raise DamagedError(f"its first record (byte {pos}) is not a Header")
        header = _Cursor(buf, pos + 9, end, "the Header record")
        header.string(), header.string()  # profile and library: read (so their framing is checked), not used
        header.done()
        pos = end
        while True:
            if pos == len(buf) and self.truncatable:
                raise DamagedError(f"it ends at byte {pos}, after a whole record but before its DataEnd record",
                             truncated=True)
            opcode, end = _frame(buf, pos, self.limit, "the data section", self.truncatable)
            if self.after_skipped and opcode == Opcode.MESSAGE_INDEX:
                pos = end  # the index of a chunk already reported skipped: nothing to check it against
                continue
            self.after_skipped = False
            if opcode != Opcode.MESSAGE_INDEX:
                try:
                    self._close_chunk(pos)
                except DamagedError as err:  # the index records, not the chunk: salvage keeps its steps
                    if not self.salvage:
                        raise
                    self.skipped.append(err)
            what = f"the {_NAMES.get(opcode, 'record')} record at byte {pos}"
            c = _Cursor(buf, pos + 9, end, what)
            if opcode == Opcode.DATA_END:
                self._data_end(c, pos)
                return
            try:
                self._record(opcode, c, pos, end)
            except DamagedError as err:
                # salvage steps over a damaged record that holds no steps (the next one's framing is checked
                # in turn); a chunk that fails ends it, so what it returns is a prefix of the steps, unless it
                # holds only skippable topics (the 3-D view's)
                topics = self._skippable_chunk(pos, end) if self.salvage and opcode == Opcode.CHUNK else None
                if topics is not None:
                    self.skipped.append(DamagedError(f"{err} (skipped: it holds only {', '.join(topics)})",
                                                     truncated=err.truncated))
                    self.skipped_chunks += 1
                    self.last_chunk, self.after_skipped = None, True
                    pos = end
                    continue
                if not self.salvage or opcode not in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.ATTACHMENT, Opcode.METADATA,
                                                      Opcode.MESSAGE_INDEX):
                    raise
                self.skipped.append(err)
            pos = end

    def _skippable_chunk(self, pos: int, end: int) -> list[str] | None:
        """The topics of the damaged chunk at ``pos`` if every source names only skippable ones, else None."""
        if not self.skippable:
            return None
        sources: list[set[int]] = []
        s = self.summary
        if s is not None:
            index = s.chunks.get(pos)
            if index is None or index.chunk_length != end - pos:  # the framing itself is in doubt
                return None
            sources.append(set(index.message_index_offsets))
        following: set[int] = set()
        at = end
        while at + 15 <= self.limit and self.buf[at] == Opcode.MESSAGE_INDEX:  # opcode, length, channel id
            following.add(int.from_bytes(self.buf[at + 9 : at + 11], "little"))
            at += 9 + int.from_bytes(self.buf[at + 1 : at + 9], "little")
        if following or s is None:
            sources.append(following)
        own = self._own_channels(pos, end)
        if own is not None:
            sources.append(own)
        topic = {cid: ch.topic for cid, ch in self.out.channels.items()}
        names: set[str] = set()
        for ids in sources:
            if not ids or any(topic.get(cid) not in self.skippable for cid in ids):
                return None
            names |= {topic[cid] for cid in ids}
        return sorted(names) if sources else None

    def _own_channels(self, pos: int, end: int) -> set[int] | None:
        """Channel ids of the message records of the chunk at ``pos`` if it still decompresses, else None."""
        try:
            c = _Cursor(self.buf, pos + 9, end, "")
            c.u64(), c.u64()
            size, _crc = c.u64(), c.u32()
            compression, length = c.string(), c.u64()
            data_at = c.skip(length)
            if size > MAX_CHUNK:
                return None
            records = self._decompress(memoryview(self.buf)[data_at : data_at + length], compression, size, "")
        except DamagedError:
            return None
        ids: set[int] = set()
        at = 0
        while at + 11 <= len(records):
            ids.add(int.from_bytes(records[at + 9 : at + 11], "little"))
            at += 9 + int.from_bytes(records[at + 1 : at + 9], "little")
        return ids

    def _record(self, opcode: int, c: _Cursor, pos: int, end: int) -> None:
        if opcode == Opcode.SCHEMA:
            self._schema(_schema(c), c, pos)
        elif opcode == Opcode.CHANNEL:
            self._channel(_channel(c), c, pos)
        elif opcode == Opcode.CHUNK:
            self._chunk(c, pos, end)
        elif opcode == Opcode.MESSAGE_INDEX:
            self._message_index(c, pos, end)
        elif opcode == Opcode.METADATA:
            self._metadata(c, pos, end)
        elif opcode == Opcode.ATTACHMENT:
            self._attachment(c, pos, end)
        else:  # a Message outside a chunk too: the format allows it, but darc writes none and it has no CRC
            raise DamagedError(f"the data section holds an unexpected {_NAMES.get(opcode, f'opcode {opcode:#x}')} "
                               f"record at byte {pos}")

    # records -------------------------------------------------------------
    def _schema(self, schema: Schema, c: _Cursor, pos: int) -> None:
        c.done()
        s = self.summary
        if s is not None and s.schemas.get(schema.id) != schema:
            raise DamagedError(f"the Schema record at byte {pos} differs from the summary's copy of schema {schema.id}")
        if not (self.salvage and s is not None):  # else the summary's copies are in place already
            _unique(self.out.schemas, schema, pos)

    def _channel(self, channel: Channel, c: _Cursor, pos: int) -> None:
        c.done()
        s = self.summary
        if s is not None and s.channels.get(channel.id) != channel:
            raise DamagedError(f"the Channel record at byte {pos} differs from the summary's copy of channel "
                               f"{channel.id}")
        if self.salvage and s is not None:
            return
        if channel.schema_id != 0 and channel.schema_id not in self.out.schemas:
            raise DamagedError(f"the Channel record at byte {pos} ({channel.topic}) names schema {channel.schema_id}, "
                               "which no Schema record before it declares")
        _unique(self.out.channels, channel, pos)

    def _metadata(self, c: _Cursor, pos: int, end: int) -> None:
        name, values = c.string(), c.string_map()
        c.done()
        s = self.summary
        if s is not None:
            index = s.metadata.get(pos)
            if index is None or index.length != end - pos or index.name != name:
                raise DamagedError(f"the Metadata record at byte {pos} does not match the summary's metadata index")
        if name in self.out.metadata:
            raise DamagedError(f"the Metadata record at byte {pos} repeats the name {name!r}")
        self.out.metadata[name] = values
        self.metadata += 1

    def _attachment(self, c: _Cursor, pos: int, end: int) -> None:
        log_time, create_time, name, media_type = c.u64(), c.u64(), c.string(), c.string()
        data = c.raw(c.u64())
        crc_at = c.pos
        crc = c.u32()
        c.done()
        s = self.summary
        index = s.attachments.get(pos) if s is not None else None
        if s is not None and (index is None or (index.length, index.name, index.media_type, index.data_size,
                                                index.log_time, index.create_time) !=
                              (end - pos, name, media_type, len(data), log_time, create_time)):
            raise DamagedError(f"the attachment {name!r} at byte {pos} does not match the summary's "
                               "attachment index")
        if crc != 0 and zlib.crc32(memoryview(self.buf)[pos + 9 : crc_at]) != crc:
            self.attachments += 1  # it is there, refused
            raise DamagedError(f"the attachment {name!r} at byte {pos} fails its CRC")
        if name in self.out.attachments:
            raise DamagedError(f"the Attachment record at byte {pos} repeats the name {name!r}")
        self.out.attachments[name] = Attachment(create_time=create_time, log_time=log_time, name=name,
                                                media_type=media_type, data=data)
        self.attachments += 1

    def _chunk(self, c: _Cursor, pos: int, end: int) -> None:
        start, stop, size, crc = c.u64(), c.u64(), c.u64(), c.u32()
        compression = c.string()
        length = c.u64()
        data_at = c.skip(length)
        c.done()
        where = f"the chunk at byte {pos}"
        s = self.summary
        index = s.chunks.get(pos) if s is not None else None
        if s is not None and (index is None or (index.chunk_length, index.compression, index.compressed_size,
                                                index.uncompressed_size, index.message_start_time,
                                                index.message_end_time) !=
                              (end - pos, compression, length, size, start, stop)):
            raise DamagedError(f"{where} does not match the summary's chunk index")
        if size > MAX_CHUNK:
            raise DamagedError(f"{where} claims {size} bytes uncompressed")
        records = self._decompress(memoryview(self.buf)[data_at : data_at + length], compression, size, where)
        if crc != 0 and zlib.crc32(records) != crc:
            raise DamagedError(f"{where} fails its CRC")
        entries = self._messages(records, 0, len(records), pos, (start, stop))
        self.chunks += 1
        self.last_chunk = (pos, entries)
        self.indexes_seen, self.index_end = {}, end

    @staticmethod
    def _decompress(data: memoryview, compression: str, size: int, where: str) -> bytes:
        if compression == "":
            out = bytes(data)
        elif compression == "zstd":
            try:
                if zstandard.frame_content_size(data) != size:  # checked first: a damaged size is no allocation
                    raise DamagedError(f"{where} has a zstd frame whose size disagrees with the chunk's")
                out = zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
            except zstandard.ZstdError as err:
                raise DamagedError(f"{where} does not decompress ({' '.join(str(err).split())[:80]})") from None
        else:
            raise DamagedError(f"{where} uses compression {compression!r}, which darc does not write")
        if len(out) != size:
            raise DamagedError(f"{where} decompresses to {len(out)} bytes, not the {size} it claims")
        return out

    def _messages(self, records: bytes, pos: int, stop: int, at: int,
                  span: tuple[int, int]) -> dict[int, tuple[list[int], list[int]]]:
        """Message records of ``records[pos:stop]``; ``at`` names the chunk. Returns channel → (times, offsets)."""
        channels = self.out.channels
        lo, hi = span
        entries: dict[int, tuple[list[int], list[int]]] = {}
        data: dict[int, list[bytes]] = defaultdict(list)  # committed only when the whole chunk has passed
        unpack = struct.unpack_from
        message = Opcode.MESSAGE  # looked up once: this loop runs per message
        while pos < stop:
            if stop - pos < 31:
                raise DamagedError(f"the chunk at byte {at} holds a record cut short at its end")
            opcode, length, cid, _seq, log_time = unpack("<BQHIQ", records, pos)
            end = pos + 9 + length
            if opcode != message or length < 22 or end > stop:
                raise DamagedError(f"the chunk at byte {at} holds a malformed record at offset {pos}")
            if cid not in channels:
                raise DamagedError(f"the chunk at byte {at} holds a message of channel {cid}, which no Channel record "
                                   "before it declares")
            if not lo <= log_time <= hi:
                raise DamagedError(f"the chunk at byte {at} holds a message outside its time range")
            data[cid].append(records[pos + 31 : end])
            if cid not in entries:
                entries[cid] = ([], [])
            e = entries[cid]
            e[0].append(log_time)
            e[1].append(pos)
            pos = end
        for cid, (t, _) in entries.items():
            self.counts[cid] += len(t)
            self.t_range += [min(t), max(t)]
            self.out.data[cid] += data[cid]
            self.out.times[cid] += t
        return entries

    def _message_index(self, c: _Cursor, pos: int, end: int) -> None:
        where = f"the message index at byte {pos}"
        cid, size = c.u16(), c.u32()
        raw = c.raw(size)
        c.done()
        if self.last_chunk is None or cid in self.indexes_seen or size % 16:
            raise DamagedError(f"{where} does not follow a chunk")
        _, entries = self.last_chunk
        got = np.frombuffer(raw, dtype="<u8").reshape(-1, 2)
        want = entries.get(cid, ([], []))
        if got.shape[0] != len(want[0]) or not (np.array_equal(got[:, 0], want[0]) and
                                                np.array_equal(got[:, 1], want[1])):
            raise DamagedError(f"{where} does not match the messages of channel {cid} in the chunk before it")
        self.indexes_seen[cid] = pos
        self.index_end = end

    def _close_chunk(self, pos: int) -> None:
        """After a chunk's message indexes: they are the ones its chunk index lists."""
        if self.last_chunk is None:
            return
        at, _ = self.last_chunk
        self.last_chunk = None
        s = self.summary
        if s is None:
            return
        index = s.chunks[at]
        first = min(self.indexes_seen.values(), default=pos)
        if index.message_index_offsets != self.indexes_seen or \
                (self.indexes_seen and index.message_index_length != self.index_end - first):
            raise DamagedError(f"the message indexes after the chunk at byte {at} do not match its chunk index")

    def _data_end(self, c: _Cursor, pos: int) -> None:
        crc = c.u32()
        c.done()
        # after a skipped chunk the damage is named already: the CRC and the counts cannot agree with it
        if crc != 0 and not self.skipped_chunks and zlib.crc32(memoryview(self.buf)[:pos]) != crc:
            raise DamagedError(f"its data section (bytes 0–{pos}) fails its CRC")
        self.data_checked = crc != 0 and not self.skipped_chunks and not self.skipped
        if self.summary is not None:
            if pos != self.summary.data_end:
                raise DamagedError(f"its DataEnd record at byte {pos} is not where the summary begins")
            if not self.skipped_chunks:
                self._check_statistics()

    def _check_statistics(self) -> None:
        s = self.summary
        assert s is not None
        st, out = s.statistics, self.out
        topic = {cid: ch.topic for cid, ch in s.channels.items()}
        for name, have, want in (("schemas", len(out.schemas), len(s.schemas)),
                                 ("channels", len(out.channels), len(s.channels))):
            if have != want:
                raise DamagedError(f"the summary lists {want} {name}, the data section holds {have}")
        counts = {cid: n for cid, n in self.counts.items() if n}
        stated = {cid: n for cid, n in st.channel_message_counts.items() if n}
        for cid in sorted(set(counts) | set(stated)):
            if counts.get(cid, 0) != stated.get(cid, 0):
                name = topic.get(cid, f"channel {cid}")
                raise DamagedError(f"the summary says {stated.get(cid, 0)} {name} messages, "
                                   f"the data holds {counts.get(cid, 0)}")
        total = sum(counts.values())
        lo, hi = (min(self.t_range), max(self.t_range)) if self.t_range else (0, 0)
        checks = (("messages", st.message_count, total), ("schemas", st.schema_count, len(out.schemas)),
                  ("channels", st.channel_count, len(out.channels)),
                  ("attachments", st.attachment_count, self.attachments), ("metadata records", st.metadata_count,
                                                                          self.metadata),
                  ("chunks", st.chunk_count, self.chunks), ("chunk indexes", len(s.chunks), self.chunks),
                  ("attachment indexes", len(s.attachments), self.attachments),
                  ("metadata indexes", len(s.metadata), self.metadata),
                  ("as the first message time (ns)", st.message_start_time, lo),
                  ("as the last message time (ns)", st.message_end_time, hi))
        for name, want, have in checks:
            if want != have:
                raise DamagedError(f"the summary says {want} {name}, the data holds {have}")


def read_metadata_checked(buf: bytes | mmap.mmap) -> tuple[dict[str, dict[str, str]], bool]:
    """The Metadata records of a whole MCAP file, by name, read without decoding a message, and whether a CRC
    vouches for them: the footer and the summary must be sound, each record where the summary's metadata
    index says, and the summary's and the data section's CRCs (in DataEnd, which covers the records' values)
    must pass. Anything else is :class:`DamagedError` (``truncated`` for a file that ends early). A CRC of 0
    means "not computed" (older writers): the records come back unchecked (False). ``buf`` may be an mmap,
    so a large file is never read into memory whole."""
    if len(buf) < len(MCAP0_MAGIC) or buf[:8] != MCAP0_MAGIC:
        raise DamagedError("it does not start with the MCAP magic bytes",
                           truncated=MCAP0_MAGIC.startswith(buf[:8]))
    summary = _read_summary(buf, _find_footer(buf))
    c = _Cursor(buf, summary.data_end + 9, summary.data_end + DATA_END_SIZE, "its DataEnd record")
    crc = c.u32()
    checked = summary.crc_checked and crc != 0
    if crc != 0:
        view = memoryview(buf)
        try:
            if zlib.crc32(view[: summary.data_end]) != crc:
                raise DamagedError(f"its data section (bytes 0–{summary.data_end}) fails its CRC")
        finally:
            view.release()
    out: dict[str, dict[str, str]] = {}
    for pos, index in sorted(summary.metadata.items()):
        opcode, end = _frame(buf, pos, summary.data_end, "the data section", truncatable=False)
        c = _Cursor(buf, pos + 9, end, f"the Metadata record at byte {pos}")
        if opcode != Opcode.METADATA or end - pos != index.length:
            raise DamagedError(f"the summary's metadata index points at byte {pos}, where no such record is")
        name, values = c.string(), c.string_map()
        c.done()
        if name != index.name or name in out:
            raise DamagedError(f"the Metadata record at byte {pos} does not match the summary's metadata index")
        out[name] = values
    return out, checked
