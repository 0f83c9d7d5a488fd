"""One campaign run: ``run_task(task) → row`` (the function every executor maps; DESIGN.md §7).

A row is a pure function of the task's config: the metrics of summary.json flattened,
the status and stop reason; only the timing and worker columns (:data:`TIMING_COLUMNS`)
depend on where and when it ran. Nothing here raises for a run that fails: a diverged,
infeasible or crashing run is a row with its reason, so a campaign never aborts for one run.
The robot and reference are cached per process (``load_robot``, ``desired_trajectory``),
so a long-lived worker loads each once.
"""

from __future__ import annotations

import os
import shutil
import socket
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from darc_cli.errors import DarcError

__all__ = ["STATUSES", "TIMING_COLUMNS", "Task", "failed_row", "flatten_metrics", "run_task"]

#: columns that depend on the machine and the schedule, not on the config (left out of any equality)
TIMING_COLUMNS = ("wall_time_s", "loop_time_s", "worker")
#: complete; diverged (stopped by the loop: error over the threshold, NaN, a joint limit); infeasible
#: (refused before the first step); error (an exception); died (the worker process was lost)
STATUSES = ("complete", "diverged", "infeasible", "error", "died")
_AXES = ("x", "y", "z")


@dataclass(frozen=True)
class Task:
    """What a worker needs: plain strings and numbers (Pinocchio objects do not pickle)."""

    index: int
    key: str
    config_toml: str
    record: str = "none"  # none: metrics only; mcap: run.mcap; all: run.mcap + run.rrd
    runs_dir: str = ""  # where run folders go (record != none)


def flatten_metrics(metrics: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """summary.json's metrics as flat columns: per-axis ``.x/.y/.z``, per-joint ``.j1…``, per-parameter ``.<name>``.

    Nested tables flatten recursively; a value the run has not got (None) stays None (a null cell).
    """
    out: dict[str, Any] = {}
    for name, value in metrics.items():
        column = f"{prefix}{name}"
        if not prefix and name == "steps":  # the row has it for every status
            continue
        if not prefix and name == "duration":  # the config's duration is a column already: this is what was simulated
            out["simulated_s"] = value
        elif isinstance(value, dict):
            out |= flatten_metrics(value, f"{column}.")
        elif isinstance(value, list | tuple):
            labels = _AXES if "axis" in name and len(value) == 3 else [f"j{i + 1}" for i in range(len(value))]
            out |= flatten_metrics(dict(zip(labels, value, strict=True)), f"{column}.")
        elif isinstance(value, int) and not isinstance(value, bool):
            out[column] = float(value) if prefix else value  # numbers in a table of numbers: one type
        else:
            out[column] = value
    return out


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def failed_row(task: Task, status: str, reason: str, worker: str = "", wall: float = 0.0) -> dict[str, Any]:
    return {"key": task.key, "status": status, "stop_reason": reason, "steps": 0,
            "wall_time_s": wall, "loop_time_s": 0.0, "worker": worker}


def _recorders(record: str) -> list[Any]:
    from darc_cli.recorders.mcap import McapRecorder

    # in-process writers: a worker is one CPU's worth of work, and the recorder's writer
    # process would compete with the other workers for the same cores
    recorders: list[Any] = [McapRecorder(process=False)]
    if record == "all":
        from darc_cli.recorders.rerun import RerunRecorder

        recorders.append(RerunRecorder(process=False))
    return recorders


def _recorded(task: Task, prep: Any) -> tuple[dict[str, Any], Any]:
    """Run with recorders into ``runs_dir/<key>/`` (a run folder of DESIGN.md §6)."""
    from darc_cli.runs import record_run

    runs = Path(task.runs_dir)
    staging = runs / f".{task.key}.{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    try:
        record = record_run(prep, _recorders(task.record), root=staging)
        final = runs / task.key
        if final.exists():  # a resumed or re-recorded run: the new folder replaces the old
            shutil.rmtree(final)
        os.replace(record.folder, final)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return record.summary, record.result


def run_task(task: Task) -> dict[str, Any]:
    """Simulate (and record, if asked) one run; always returns its row."""
    from darc_cli.config import RunConfig
    from darc_cli.robot import load_robot
    from darc_cli.simulation import prepare, simulate

    start = time.perf_counter()
    who = worker_name()
    try:
        cfg = RunConfig.model_validate(tomllib.loads(task.config_toml))
        robot = load_robot(cfg.robot, urdf=cfg.urdf, ee_frame=cfg.ee_frame)
        prep = prepare(cfg, robot)
    except DarcError as err:
        return failed_row(task, "infeasible", str(err), who, time.perf_counter() - start)
    except Exception as err:
        return failed_row(task, "error", f"{type(err).__name__}: {err}", who, time.perf_counter() - start)
    try:
        if task.record in ("mcap", "all"):
            summary, result = _recorded(task, prep)
            metrics = summary.get("metrics") or {}
            loop = float(summary.get("loop_time_s", 0.0))
        else:
            result = simulate(prep, keep_trace=False)  # a row needs the metrics only: stream, any length
            metrics = result.metrics.to_dict()
            loop = result.wall_time
    except Exception as err:
        return failed_row(task, "error", f"{type(err).__name__}: {err}", who, time.perf_counter() - start)
    if result.stop_reason.startswith("interrupted"):  # a Ctrl-C in this very process (inline): stop the campaign
        raise KeyboardInterrupt
    row: dict[str, Any] = {"key": task.key, "status": "complete" if result.completed else "diverged",
                           "stop_reason": result.stop_reason, "steps": int(result.steps_done)}
    row |= flatten_metrics(metrics)
    row |= {"wall_time_s": time.perf_counter() - start, "loop_time_s": loop, "worker": who}
    return row
