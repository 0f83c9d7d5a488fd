"""The one way darc parses the TOML and JSON files a user can hand it (configs, scenarios, robots,
trajectory specs, campaigns, run summaries).

Python's parsers recurse once per nesting level, and so do pydantic and darc's own walks over
the parsed data: ``a = [[[[…]]]]`` a few thousand deep would end in a ``RecursionError`` with a
traceback thousands of lines long. Every reader here refuses such a file in one line instead,
before anything walks it: no darc file nests more than a few levels, :data:`MAX_DEPTH` is far above.
"""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from darc_cli.errors import DarcError

__all__ = ["MAX_DEPTH", "check_depth", "nesting_depth", "parse_json", "parse_toml", "read_toml"]

#: deepest nesting of tables and arrays a file may have (darc's own files nest at most ≈ 5 deep)
MAX_DEPTH = 64

_TOO_DEEP_FIX = "flatten it: darc's files nest tables and arrays only a few levels deep"


def nesting_depth(data: Any, limit: int = MAX_DEPTH) -> int:
    """Nesting depth of dicts, lists and tuples in ``data`` (a scalar is 0), counted without recursion;
    the count stops just past ``limit`` (a deeper value reports ``limit + 1``)."""
    deepest = 0
    stack: list[tuple[Any, int]] = [(data, 0)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, dict):
            children: Any = value.values()
        elif isinstance(value, list | tuple):
            children = value
        else:
            continue
        depth += 1
        deepest = max(deepest, depth)
        if deepest > limit:
            return deepest
        stack.extend((child, depth) for child in children)
    return deepest


def check_depth(data: Any, source: str) -> None:
    """Refuse ``data`` (what ``source`` holds) if it nests deeper than :data:`MAX_DEPTH`."""
    if nesting_depth(data) > MAX_DEPTH:
        raise DarcError(f"{source} nests tables or arrays more than {MAX_DEPTH} levels deep", _TOO_DEEP_FIX)


def parse_toml(text: str, source: str, invalid: str = "{source} is not valid TOML ({err})") -> dict[str, Any]:
    """``text`` as TOML (a leading byte-order mark allowed), checked for depth; one-line
    :class:`DarcError` naming ``source`` if it is not valid TOML (worded by ``invalid``) or nests too deep."""
    try:  # tomllib refuses the byte-order mark some editors write first; it carries nothing in UTF-8
        data = tomllib.loads(text.removeprefix("\ufeff"))
    except tomllib.TOMLDecodeError as err:
        raise DarcError(invalid.format(source=source, err=err), "fix the syntax") from None
    except RecursionError:
        raise DarcError(f"{source} nests arrays or inline tables too deeply to read (more than {MAX_DEPTH} "
                        "levels)", _TOO_DEEP_FIX) from None
    check_depth(data, source)
    return data


def parse_json(text: str | bytes, source: str, fix: str) -> Any:
    """``text`` as JSON, checked for depth; one-line :class:`DarcError` (problem, then ``fix``) naming
    ``source`` if it is not valid JSON or nests too deep."""
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:  # cut short, not JSON at all, or a whole document with more after it
        if err.msg == "Extra data":
            raw = text.encode("utf-8") if isinstance(text, str) else text
            at = len(err.doc[: err.pos].encode("utf-8")) if isinstance(err.doc, str) else err.pos
            raise DarcError(f"{source} has {len(raw) - at} bytes after the end of its JSON (from byte {at}: "
                            "something was appended to it)", fix) from None
        raise DarcError(f"{source} is not valid JSON ({err})", fix) from None
    except ValueError as err:  # bytes that are not UTF-8
        raise DarcError(f"{source} is not valid JSON ({err})", fix) from None
    except RecursionError:
        raise DarcError(f"{source} nests arrays or objects too deeply to read (more than {MAX_DEPTH} levels)",
                        fix) from None
    if nesting_depth(data) > MAX_DEPTH:
        raise DarcError(f"{source} nests arrays or objects more than {MAX_DEPTH} levels deep", fix)
    return data


def read_toml(path: Path, what: str) -> dict[str, Any]:
    """Parse a TOML file (UTF-8, a leading BOM allowed) or raise a one-line :class:`DarcError`."""
    from darc_cli.outputs import input_file

    if path.is_dir():
        raise DarcError(f"{what} file {path} is a directory", "give the path of a .toml file")
    input_file(path, f"{what} file")  # a symlink loop, a device, no permission: one line naming it
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DarcError(f"{what} file {path} does not exist", "check the path") from None
    except OSError as err:
        raise DarcError(f"{what} file {path} cannot be read ({err.strerror or err})", "check the path") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DarcError(f"{what} file {path} is not UTF-8 text (byte 0x{raw[err.start]:02x} at offset {err.start})",
                        "save it as UTF-8") from None
    return parse_toml(text, str(path))
