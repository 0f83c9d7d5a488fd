"""Shared pieces of the campaign tests: the small spec, a NaN-aware table comparison, a small real disk."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq

from darc_cli.campaigns.worker import TIMING_COLUMNS

SMALL = Path(__file__).parent / "data" / "campaign-small.toml"


def comparable(folder: Path) -> list[dict[str, Any]]:
    """runs.parquet's rows without the timing and worker columns (the only ones allowed to differ)."""
    table = pq.read_table(folder / "runs.parquet")
    return table.drop([c for c in TIMING_COLUMNS if c in table.column_names]).to_pylist()


def row_difference(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> str | None:
    """The first row and column at which two tables differ, with both values (None when equal row for row,
    column for column; NaN equals NaN: a float's bits, not its IEEE comparison)."""
    if len(a) != len(b):
        return f"{len(a)} rows against {len(b)}"
    for i, (x, y) in enumerate(zip(a, b, strict=True)):
        if x.keys() != y.keys():
            return f"row {i}: columns {sorted(set(x) ^ set(y))} in one table only"
        for k in x:
            u, v = x[k], y[k]
            if isinstance(u, float) and isinstance(v, float) and math.isnan(u) and math.isnan(v):
                continue
            if u != v or type(u) is not type(v):
                return f"row {i} ({x.get('key')}), {k}: {u!r} against {v!r}"
    return None


def same_bits(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> bool:
    """Equal row for row, column for column (:func:`row_difference`)."""
    return row_difference(a, b) is None
