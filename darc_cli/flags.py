"""Numeric command-line options checked in the user's words.

The library's own checks (a recorder's ``view_hz``, the optimizer's ``maxiter``) speak to a
Python caller; a command checks its options first with these, so the one line it prints
names the flag as typed and a value that works (``--view-hz must be a finite number > 0
(got 0); pass e.g. --view-hz 100``).
"""

from __future__ import annotations

import math

from darc_cli.errors import DarcError

__all__ = ["positive_number", "whole_number"]


def positive_number(value: float, flag: str, example: str) -> float:
    """``value`` if it is finite and > 0; else DarcError naming ``flag`` and ``example``."""
    if not (math.isfinite(value) and value > 0):
        raise DarcError(f"{flag} must be a finite number > 0 (got {value:g})", f"pass e.g. {flag} {example}")
    return value


def whole_number(value: int, flag: str, low: int, example: str, high: int | None = None) -> int:
    """``value`` if ``low ≤ value`` (and ``≤ high``); else DarcError naming ``flag`` and ``example``."""
    if value < low or (high is not None and value > high):
        bound = f"≥ {low}" if high is None else f"between {low} and {high}"
        raise DarcError(f"{flag} must be a whole number {bound} (got {value})", f"pass e.g. {flag} {example}")
    return value
