"""How darc reads the files a user hands it: configs, scenarios, robots, trajectory specs, campaigns, summaries.

Three pieces every reader shares, so a file of any kind fails the same way, in one line:

* the TOML and JSON parsers (:func:`read_toml`, :func:`parse_toml`, :func:`parse_json`). Python's
  parsers recurse once per nesting level, and so do pydantic and darc's own walks over the parsed
  data: ``a = [[[[…]]]]`` a few thousand deep would end in a ``RecursionError`` with a traceback
  thousands of lines long. Every reader here refuses such a file in one line instead, before
  anything walks it: no darc file nests more than a few levels, :data:`MAX_DEPTH` is far above;
* the strict schema (:class:`StrictModel` and the typed scalars :data:`Num`, :data:`Int`, :data:`Bool`,
  :data:`Str`, :data:`Vec3`, :data:`Vec6`): no unknown key, no inf or NaN, and a value of the type
  written (TOML's ``true`` is never 1.0 and ``"1000"`` never 1000);
* :func:`pydantic_error_line`, which says a validation error as ``FILE: key 'a.b' <what is wrong>``
  (or in the flag's words), with the probable spelling of a misspelt key.
"""

from __future__ import annotations

import difflib
import json
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any

from pydantic import BaseModel, ConfigDict, Strict, ValidationError

from darc_cli.errors import DarcError
from darc_cli.outputs import input_file

__all__ = [
    "MAX_DEPTH",
    "Bool",
    "Int",
    "Num",
    "Str",
    "StrictModel",
    "Vec3",
    "Vec6",
    "check_depth",
    "nesting_depth",
    "parse_json",
    "parse_toml",
    "pydantic_error_line",
    "read_toml",
]

# File input is typed strictly: a number is a number (an int for a float is fine), a bool is a
# bool, a string a string; TOML's `true` is never 1.0 and "1000" is never 1000.
Num = Annotated[float, Strict()]
Int = Annotated[int, Strict()]
Bool = Annotated[bool, Strict()]
Str = Annotated[str, Strict()]
Vec3 = tuple[Num, Num, Num]
Vec6 = tuple[Num, Num, Num, Num, Num, Num]


class StrictModel(BaseModel):
    """Base of every file schema: unknown keys are errors (a typo is never ignored), values are frozen,
    and a number must be finite (a file cannot say inf or nan)."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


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


#: pydantic's phrases, said the way a config file's reader thinks of them
_PHRASES = (
    ("Input should be a valid number, unable to parse string as a number", "must be a number"),
    ("Input should be a valid integer, got a number with a fractional part", "must be a whole number"),
    ("Input should be a valid number", "must be a number"),
    ("Input should be a valid integer", "must be a whole number"),
    ("Input should be a valid boolean", "must be true or false"),
    ("Input should be a valid string", "must be a string (in quotes)"),
    ("Input should be a valid list", "must be a list [...]"),
    ("Input should be a valid tuple", "must be a list [...]"),
    ("String should have at least 1 character", "must not be empty"),
    ("Input should be", "must be"),
    ("greater than or equal to", "≥"),
    ("less than or equal to", "≤"),
    ("greater than", ">"),
    ("less than", "<"),
)


def _plain(value: object) -> str:
    """A value as the user wrote it: TOML's true/false, numbers without a trailing .0."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return repr(value)


def _key(loc: tuple[int | str, ...]) -> str:
    """``('controller', 'K', 2)`` → ``controller.K[2]``."""
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def pydantic_error_line(source: str, err: ValidationError, flags: dict[str, str] | None = None) -> str:
    """One line from a pydantic error: ``source: key 'a.b' <message>``, or ``--flag <message>``.

    ``flags`` maps a dotted key to the command-line flag that set it, so a flag's error is
    said in the user's words (``--duration must be > 0 (got -1)``).
    """
    errors = sorted(err.errors(), key=lambda e: e["type"] != "extra_forbidden")  # a typo explains the rest
    first = errors[0]
    where = _key(first["loc"])
    kind = first["type"]
    if kind == "extra_forbidden":
        missing = [str(e["loc"][-1]) for e in errors if e["type"] == "missing" and e["loc"][:-1] == first["loc"][:-1]]
        close = difflib.get_close_matches(str(first["loc"][-1]), missing, n=1)
        what = f"is not a known field (did you mean '{close[0]}'?)" if close else "is not a known field (remove it)"
    elif kind == "missing" and first["loc"] and isinstance(first["loc"][-1], int):  # a list too short
        short = [e for e in errors if e["type"] == "missing" and e["loc"][:-1] == first["loc"][:-1]]
        where = _key(first["loc"][:-1])
        what = f"needs {int(first['loc'][-1]) + len(short)} values (got {first['loc'][-1]})"
        errors = [e for e in errors if e not in short] or short[:1]
    elif kind == "missing":
        what = "is required but missing"
    elif kind in ("dict_type", "model_type", "model_attributes_type"):
        what = "must be a table, not a value"
    else:
        what = first["msg"].removeprefix("Value error, ")
        for phrase, said in _PHRASES:
            what = what.replace(phrase, said)
        what = re.sub(r"(?:Tuple|List) should have at most (\d+) items? after validation, not (\d+)",
                      r"needs \1 values (got \2)", what)
        what = re.sub(r"(?:Tuple|List) should have at least (\d+) items? after validation, not (\d+)",
                      r"needs at least \1 values (got \2)", what)
        if "input" in first and not isinstance(first["input"], dict | list):
            what += f" (got {_plain(first['input'])})"
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    named = [k for k in (flags or {}) if where == k or where.startswith(f"{k}[")]
    if named:
        return f"{flags[named[0]]}{where[len(named[0]):]} {what}{more}"  # type: ignore[index]
    return f"{source}: key '{where}' {what}{more}" if where else f"{source}: {what}{more}"
