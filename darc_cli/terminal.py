"""Terminals that cannot show Unicode: darc's θ, ·, —, ≤ become ASCII instead of a crash.

darc prints units and symbols (N·m, θ̂, σ_min, ‖e_p‖, ≤). A stdout or stderr whose
encoding cannot hold them (``PYTHONIOENCODING=ascii``, a Latin-1 pipe) gets the
``darc-ascii`` error handler: each such character is written as a readable ASCII
spelling (``theta``, ``*``, ``-``, ``<=``), a letter with accents as the letter,
anything else as ``?``. The handler acts at the stream, so Rich, Typer's help and
``typer.echo`` all go through it; nothing is printed differently on a UTF-8 stream.
"""

from __future__ import annotations

import codecs
import contextlib
import sys
import unicodedata

__all__ = ["ascii_fallback", "to_ascii"]

HANDLER = "darc-ascii"
# What darc prints beyond ASCII, spelled readably; box-drawing characters as their ASCII shapes.
_SPELLING = {
    "θ": "theta", "Θ": "Theta", "σ": "sigma", "τ": "tau", "λ": "lambda", "Λ": "Lambda", "ε": "eps", "Δ": "delta",
    "ω": "omega", "µ": "u", "μ": "u", "π": "pi", "·": "*", "×": "x", "—": "-", "–": "-", "−": "-", "≤": "<=",
    "≥": ">=", "≈": "~", "±": "+/-", "‖": "||", "∈": "in", "∫": "int", "→": "->", "←": "<-", "…": "...",
    "°": "deg", "²": "^2", "³": "^3", "ᵀ": "^T", "ᵢ": "_i", "\u0302": "^", "✓": "v", "✗": "x",
    "━": "-", "─": "-", "═": "=", "│": "|", "┃": "|", "║": "|", "•": "*", "█": "#", "▏": "|", "╸": "-", "╺": "-",
}


def to_ascii(text: str) -> str:
    """``text`` with every non-ASCII character spelled in ASCII (see the module docstring)."""
    out = []
    for ch in text:
        if ch.isascii():
            out.append(ch)
        elif ch in _SPELLING:
            out.append(_SPELLING[ch])
        elif unicodedata.category(ch).startswith("Mn"):  # a combining accent: drop it, its letter stays
            continue
        elif "\u2500" <= ch <= "\u257f":  # other box-drawing characters (table borders)
            out.append("+")
        else:
            plain = unicodedata.normalize("NFKD", ch).encode("ascii", "ignore").decode("ascii")
            out.append(plain or "?")
    return "".join(out)


def _handler(err: UnicodeError) -> tuple[str, int]:
    if not isinstance(err, UnicodeEncodeError):
        raise err
    return to_ascii(err.object[err.start:err.end]), err.end


codecs.register_error(HANDLER, _handler)


def ascii_fallback() -> None:
    """Give stdout and stderr the ``darc-ascii`` handler where their encoding cannot write darc's symbols."""
    for stream in (sys.stdout, sys.stderr):
        encoding = getattr(stream, "encoding", None) or "ascii"
        try:
            "θ·—≤‖━".encode(encoding)
        except (UnicodeEncodeError, LookupError):
            with contextlib.suppress(AttributeError, ValueError, OSError):  # not a TextIOWrapper: leave it
                stream.reconfigure(errors=HANDLER)  # type: ignore[union-attr]
