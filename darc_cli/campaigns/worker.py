"""One campaign run: ``run_task(task) → row`` (the function every executor maps; docs/design.md §7).

A row is a pure function of the task's config: the metrics of summary.json flattened,
the status and stop reason; only the timing and worker columns (:data:`TIMING_COLUMNS`)
depend on where and when it ran. Nothing here raises for a run that fails: a diverged,
infeasible or crashing run is a row with its reason, so a campaign never aborts for one run.
A failure of the environment rather than of the run (:func:`environment_reason`: a full or
read-only disk, memory, an import) is an ``environment`` row: not a result, retried by ``--resume``.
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

__all__ = ["ENVIRONMENT_STATUSES", "RESULT_STATUSES", "STATUSES", "TIMING_COLUMNS", "Task", "environment_reason",
           "failed_row", "flatten_metrics", "is_environment", "run_task"]

#: columns that depend on the machine and the schedule, not on the config (left out of any equality):
#: the task's and its loop's wall time, their CPU time (this worker process's, threads included: the
#: loop's covers the online metrics and any in-process recorder), and who ran it
TIMING_COLUMNS = ("wall_time_s", "loop_time_s", "cpu_time_s", "loop_cpu_s", "worker")
#: what the run came to: complete; diverged (stopped by the loop: error over the threshold, NaN, a joint
#: limit); infeasible (refused before the first step); error (an exception of the run's own code, a
#: controller plugin that failed or that this worker cannot import)
RESULT_STATUSES = ("complete", "diverged", "infeasible", "error")
#: the run was not done, so says nothing of its controller: environment (the machine failed it: a full or
#: read-only disk, memory, an import) and died (its worker was lost from outside: killed, out of memory)
ENVIRONMENT_STATUSES = ("environment", "died")
STATUSES = RESULT_STATUSES + ENVIRONMENT_STATUSES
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


class EnvironmentFailureError(Exception):
    """The environment failed a run (its reason is the message): the row is ``environment``, not a result."""


def environment_reason(err: BaseException) -> str | None:
    """Why ``err`` is the environment's failure, not the run's, as one line; None if it is the run's own.

    The machine's resources and files (``OSError``: a full or read-only disk, a folder that vanished, a
    file-size limit; ``MemoryError``) and the installation (``ImportError``: a plugin or module that does
    not load in the worker) fail a run whatever its controller; run elsewhere or later, it runs.
    """
    if isinstance(err, EnvironmentFailureError):
        return str(err)
    if isinstance(err, MemoryError):
        return "out of memory (MemoryError)"
    if isinstance(err, ImportError):
        return f"import failed in the worker ({type(err).__name__}: {err})"
    if isinstance(err, OSError):
        text = (err.strerror or str(err) or type(err).__name__).lower()
        return f"{err.filename}: {text}" if err.filename else text
    return None


def is_environment(row: dict[str, Any]) -> bool:
    """The row is the environment's failure (not run), not one of the run's outcomes."""
    return row.get("status") in ENVIRONMENT_STATUSES


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def failed_row(task: Task, status: str, reason: str, worker: str = "", wall: float = 0.0,
               cpu: float = 0.0) -> dict[str, Any]:
    return {"key": task.key, "status": status, "stop_reason": reason, "steps": 0,
            "wall_time_s": wall, "loop_time_s": 0.0, "cpu_time_s": cpu, "loop_cpu_s": 0.0, "worker": worker}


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
    """Run with recorders into ``runs_dir/<key>/`` (a run folder of docs/design.md §6)."""
    from darc_cli.runs import check_disk_space, record_run

    runs = Path(task.runs_dir)
    staging = runs / f".{task.key}.{os.getpid()}"
    shutil.rmtree(staging, ignore_errors=True)
    recorders = _recorders(task.record)
    try:
        check_disk_space(prep.config, recorders, runs)
    except DarcError as err:  # the disk is too full for this run's files: the disk's failure, not the run's
        raise EnvironmentFailureError(str(err).split("; ")[0]) from None
    try:
        record = record_run(prep, recorders, root=staging)
        lost = record.summary.get("recording_errors") or {}
        if lost:  # the run ran but its files were not written whole (a full disk the writer met, say)
            name, text = next(iter(lost.items()))
            raise EnvironmentFailureError(f"recording {name} failed: {text}")
        final = runs / task.key
        if final.exists():  # a resumed or re-recorded run: the new folder replaces the old
            shutil.rmtree(final)
        os.replace(record.folder, final)
    except OSError as err:
        if err.filename:  # it names its file already
            raise
        raise EnvironmentFailureError(f"recording into {runs}: {environment_reason(err)}") from None
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return record.summary, record.result


def _exception_row(task: Task, err: Exception, who: str, start: tuple[float, float]) -> dict[str, Any]:
    """An exception's row: ``environment`` with its reason if the environment raised it, else ``error``."""
    reason = environment_reason(err)
    status, why = ("environment", reason) if reason is not None else ("error", f"{type(err).__name__}: {err}")
    return failed_row(task, status, why, who, *_since(start))


def _clocks() -> tuple[float, float]:
    """(wall, this process's CPU) now, s."""
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    """(wall, CPU) seconds since ``start`` (:func:`_clocks`)."""
    wall, cpu = _clocks()
    return wall - start[0], cpu - start[1]


def run_task(task: Task) -> dict[str, Any]:
    """Simulate (and record, if asked) one run; always returns its row."""
    from darc_cli.config import RunConfig
    from darc_cli.control.registry import PluginError
    from darc_cli.robot import load_robot
    from darc_cli.simulation import prepare, simulate

    start = _clocks()
    who = worker_name()
    try:
        cfg = RunConfig.model_validate(tomllib.loads(task.config_toml))
        robot = load_robot(cfg.robot, urdf=cfg.urdf, ee_frame=cfg.ee_frame)
        prep = prepare(cfg, robot)
    except PluginError as err:  # this worker cannot import the run's controller: the run fails, not the campaign
        return failed_row(task, "error", str(err), who, *_since(start))
    except DarcError as err:
        return failed_row(task, "infeasible", str(err), who, *_since(start))
    except Exception as err:
        return _exception_row(task, err, who, start)
    loop_start = time.process_time()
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
        return _exception_row(task, err, who, start)
    loop_cpu = time.process_time() - loop_start
    if result.stop_reason.startswith("interrupted"):  # a Ctrl-C in this very process (inline): stop the campaign
        raise KeyboardInterrupt
    status = "complete" if result.completed else "error" if result.stop_reason.startswith("controller failed") \
        else "diverged"
    row: dict[str, Any] = {"key": task.key, "status": status,
                           "stop_reason": result.stop_reason, "steps": int(result.steps_done)}
    row |= flatten_metrics(metrics)
    wall, cpu = _since(start)
    row |= {"wall_time_s": wall, "loop_time_s": loop, "cpu_time_s": cpu, "loop_cpu_s": loop_cpu, "worker": who}
    return row
