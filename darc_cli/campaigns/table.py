"""Rows → ``runs.parquet`` (one row per run, docs/design.md §7), written atomically.

Columns, in order: what identifies the run (``index``, ``key``, ``cell``, ``pair``,
``sample``, ``robot``, ``controller``, ``scenario``, ``trajectory``, ``seed``,
``duration``), every swept value under its dotted key (``axis:<key>``), the outcome
(``status``, ``stop_reason``, ``steps``), every metric of summary.json flattened
(per axis, per joint, per parameter), the resolved ``config`` TOML, then the
timing columns (:data:`~darc_cli.campaigns.worker.TIMING_COLUMNS`), which are the only
ones that depend on the worker count, backend or order. Rows are sorted by ``index``.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from darc_cli.campaigns.expand import Run
from darc_cli.campaigns.worker import TIMING_COLUMNS
from darc_cli.errors import DarcError

__all__ = ["RUNS_FILE", "build_table", "read_rows", "read_table", "run_columns", "write_table"]

RUNS_FILE = "runs.parquet"
_ID = ("index", "key", "cell", "pair", "sample", "robot", "controller", "scenario", "trajectory", "seed", "duration")
_OUTCOME = ("status", "stop_reason", "steps")


def _cell_value(v: Any) -> Any:
    return v if isinstance(v, bool | int | float | str) else json.dumps(v)


def run_columns(run: Run) -> dict[str, Any]:
    """The columns a run has before it runs (its identity and swept values)."""
    out: dict[str, Any] = {name: getattr(run, name) for name in _ID}
    out |= {f"axis:{k}": _cell_value(v) for k, v in run.swept.items()}
    return out


def _column(values: list[Any]) -> pa.Array:
    kinds = {type(v) for v in values if v is not None}
    if kinds <= {int, float} and float in kinds:  # 1 and 1.5 on one axis: one float column
        values = [None if v is None else float(v) for v in values]
    elif len(kinds - {type(None)}) > 1:
        values = [None if v is None else json.dumps(v) for v in values]
    return pa.array(values)


def build_table(rows: list[dict[str, Any]]) -> pa.Table:
    """A table from row dicts: columns in the module's order, missing values null, rows by index."""
    rows = sorted(rows, key=lambda r: r["index"])
    names: list[str] = []
    seen: set[str] = set()
    for row in rows:
        for name in row:
            if name not in seen:
                seen.add(name)
                names.append(name)
    fixed = [n for n in (*_ID, *(n for n in names if n.startswith("axis:")), *_OUTCOME) if n in seen]
    metrics = sorted(n for n in names if n not in fixed and n not in TIMING_COLUMNS and n != "config")
    order = [*fixed, *metrics, *(["config"] if "config" in seen else []), *(n for n in TIMING_COLUMNS if n in seen)]
    return pa.table({name: _column([row.get(name) for row in rows]) for name in order})


def write_table(rows: list[dict[str, Any]], folder: Path) -> Path:
    """``folder/runs.parquet`` replaced atomically: a reader sees the old table or the new, never half of one."""
    path = folder / RUNS_FILE
    tmp = folder / f".{RUNS_FILE}.{os.getpid()}.tmp"
    pq.write_table(build_table(rows), tmp)
    os.replace(tmp, path)
    return path


def read_table(folder: Path) -> pa.Table:
    path = Path(folder) / RUNS_FILE
    if not path.exists():
        raise DarcError(f"{folder} has no {RUNS_FILE}", "give a campaign folder (logs/campaigns/<id>)")
    try:
        return pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as err:
        raise DarcError(f"{path} is not a readable Parquet file ({err})", "re-run the campaign with --resume") from None


def read_rows(folder: Path) -> list[dict[str, Any]]:
    """The rows of ``folder/runs.parquet`` as dicts (nulls kept: a resumed table has the same columns)."""
    return read_table(folder).to_pylist()
