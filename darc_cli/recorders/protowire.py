"""The protobuf wire format by hand, for the fixed-layout messages darc writes and reads back.

darc's channels are encoded with NumPy from a byte template per message type
(:mod:`darc_cli.recorders.mcap_encoder`, :mod:`darc_cli.recorders.foxglove_view`) and read
back by byte offsets (:mod:`darc_cli.recorders.mcap_reader`): these are the few wire-format
pieces both sides need, written once.
"""

from __future__ import annotations

from darc_cli.recorders.mcap_container import DamagedError

__all__ = ["length_delimited", "read_varint", "varint", "walk"]


def varint(n: int) -> bytes:
    """``n`` (≥ 0) as a base-128 varint."""
    out = bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        out.append(b | (0x80 if n else 0))
        if not n:
            return bytes(out)


def length_delimited(number: int, data: bytes) -> bytes:
    """A length-delimited field (message or string)."""
    return varint(number << 3 | 2) + varint(len(data)) + data


def walk(data: bytes, pos: int, end: int) -> list[tuple[int, int, int, int]]:
    """Top-level protobuf fields of ``data[pos:end]`` as (number, wire type, value start, value end)."""
    out = []
    while pos < end:
        key, pos = read_varint(data, pos, end)
        number, wire = key >> 3, key & 7
        if wire == 0:
            _, nxt = read_varint(data, pos, end)
        elif wire == 1:
            nxt = pos + 8
        elif wire == 2:
            length, pos = read_varint(data, pos, end)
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


def read_varint(data: bytes, pos: int, end: int) -> tuple[int, int]:
    """The varint at ``data[pos]`` (not past ``end``) and where the next field starts."""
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
