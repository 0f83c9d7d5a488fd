"""A run as one wide table (a column per scalar signal) for pandas/polars: CSV or Parquet.

Column names say what and which: ``q.shoulder_pan_joint``, ``e.x`` … ``e.rz``,
``theta_hat.payload.m``, ``R.01``. Units SI (rad, m, N, N·m); time ``t`` in s.
Files are written atomically (:func:`darc_cli.outputs.atomic_write`): a failed
export leaves what was there before.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.outputs import atomic_write
from darc_cli.recorders.rundata import RunData

__all__ = ["CSV_FILES", "column_names", "export_csv", "export_parquet", "wide_table"]

#: The files ``export_csv`` writes in its folder.
CSV_FILES = ("trace.csv", "events.csv")

TASK_AXES = ("x", "y", "z", "rx", "ry", "rz")
JOINT_SIGNALS = ("q", "v", "q_meas", "v_meas", "tau_cmd", "tau")
TASK_SIGNALS = ("F", "F_a", "F_s1", "F_s2", "e", "e_dot", "s", "d", "xd_dot")


def column_names(name: str, width: int, run: RunData) -> list[str]:
    """Names of the scalar columns of signal ``name`` with ``width`` columns per row."""
    if name in JOINT_SIGNALS and width == len(run.joint_names):
        labels = list(run.joint_names)
    elif name in TASK_SIGNALS and width == 6:
        labels = list(TASK_AXES)
    elif name in ("p", "p_d") and width == 3:
        labels = ["x", "y", "z"]
    elif name in ("R", "R_d") and width == 9:
        labels = [f"{i}{j}" for i in range(3) for j in range(3)]
    elif name in ("theta_hat", "theta_true") and width == len(run.parameter_names):
        labels = list(run.parameter_names)
    else:
        labels = [str(i) for i in range(width)]
    return [name if width == 1 else f"{name}.{label}" for label in labels]


def wide_table(run: RunData) -> dict[str, np.ndarray]:
    """Every recorded signal as 1-D columns, ``t`` first."""
    table: dict[str, np.ndarray] = {"t": np.asarray(run.arrays["t"], dtype=float)}
    n = table["t"].size
    for name, values in run.arrays.items():
        if name == "t":
            continue
        values = np.asarray(values)
        flat = values.reshape(n, int(np.prod(values.shape[1:], dtype=int)))
        for i, col in enumerate(column_names(name, flat.shape[1], run)):
            table[col] = flat[:, i]
    return table


def export_csv(run: RunData, folder: Path) -> list[Path]:
    """``trace.csv`` (the wide table) and ``events.csv`` in ``folder``; returns the files written."""
    table = wide_table(run)
    trace, events = (folder / name for name in CSV_FILES)
    columns = list(table)
    data = np.column_stack([table[c].astype(float) for c in columns])
    with atomic_write(trace, events) as (tmp_trace, tmp_events):
        with tmp_trace.open("w", newline="", encoding="utf-8") as f:
            f.write(",".join(columns) + "\n")
            np.savetxt(f, data, delimiter=",", fmt="%.17g")
        with tmp_events.open("w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(["t", "kind", "level", "text"])
            for ev in run.events:
                writer.writerow([repr(ev.t), ev.kind, ev.level, ev.text])
    return [trace, events]


def export_parquet(run: RunData, path: Path) -> Path:
    """The wide table as one Parquet file; run id, stop reason, config and events in its schema metadata.

    ``darc.events`` is JSON: a list of ``{t, kind, level, text}`` (``events.csv`` of the CSV export).
    """
    import json

    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - pyarrow ships with rerun-sdk
        raise DarcError("Parquet export needs pyarrow", "pip install pyarrow") from None
    table = wide_table(run)
    events = [{"t": ev.t, "kind": ev.kind, "level": ev.level, "text": ev.text} for ev in run.events]
    schema_meta = {"darc.run_id": run.run_id, "darc.stop_reason": run.stop_reason, "darc.config": run.config_toml,
                   "darc.events": json.dumps(events)}
    arrow = pa.table({k: pa.array(v) for k, v in table.items()}).replace_schema_metadata(schema_meta)
    with atomic_write(path) as (tmp,):
        pq.write_table(arrow, tmp, compression="zstd")
    return path
