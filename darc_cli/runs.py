"""Run folders (DESIGN.md §6): create, drive the recorders, find again.

``logs/<UTC time>-<robot>-<controller>-<trajectory>-<scenario>/`` holds
``config.toml`` (the resolved config: ``darc simulate --config`` on it
reproduces the run), ``summary.json`` (metrics, versions, seed, wall time,
stop reason, status) and one file per recorder. A folder is never
overwritten; ``summary.json`` is written first with status ``running`` and
rewritten at the end, so a folder always says what state it is in.
"""

from __future__ import annotations

import json
import shutil
import signal
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from darc_cli import __version__
from darc_cli.config import dump_toml
from darc_cli.errors import DarcError
from darc_cli.loop import Trace
from darc_cli.plants import implementation_note
from darc_cli.recorders import Recorder, RunContext
from darc_cli.simulation import Prepared, SimulationResult, simulate

__all__ = ["RunRecord", "find_run", "list_runs", "logs_dir", "record_run", "versions"]

SUMMARY = "summary.json"
CONFIG = "config.toml"
STATUSES = ("complete", "incomplete", "running", "unreadable")


def logs_dir() -> Path:
    return Path(__file__).resolve().parents[1] / "logs"


def versions() -> dict[str, str]:
    """Versions of darc and the libraries that shape a run's numbers and files."""
    out = {"darc": __version__, "pinocchio": pin.__version__, "numpy": np.__version__}
    for dist, key in (("rerun-sdk", "rerun"), ("mcap", "mcap"), ("example-robot-data", "example-robot-data")):
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[key] = "not installed"
    return out


def _slug(text: str) -> str:
    stem = Path(text).stem if ("/" in text or text.endswith((".toml", ".csv"))) else text
    return "".join(c if c.isalnum() or c in "+-_" else "_" for c in stem)


def new_run_folder(prep: Prepared, root: Path) -> tuple[str, Path]:
    """A fresh folder named as in §6; a suffix keeps two runs in one second apart."""
    cfg = prep.config
    stamp = datetime.now(UTC).strftime("%Y%m%dT%H%M%SZ")
    base = "-".join(
        (stamp, _slug(prep.robot.name), cfg.controller.kind, _slug(cfg.trajectory), _slug(cfg.scenario))
    )
    if cfg.plant.engine != "pinocchio":  # the reference engine keeps §6's name; another one says so
        base += f"-{cfg.plant.engine}"
    root.mkdir(parents=True, exist_ok=True)
    for i in range(1, 1000):
        run_id = base if i == 1 else f"{base}-{i}"
        folder = root / run_id
        try:
            folder.mkdir()
        except FileExistsError:
            continue
        return run_id, folder
    raise DarcError(f"too many runs named {base} in {root}", "use another --out folder")


def _write_json(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False, default=_json_default) + "\n")
    tmp.replace(path)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x).__name__)


class _CtrlC:
    """Ctrl-C raises ``KeyboardInterrupt`` between recorder writes, never inside one.

    A block half handed to a recorder would be handed again by the final flush
    (duplicate rows), so a Ctrl-C during a write is held and raised right after it.
    Only the first Ctrl-C stops the run; later ones, and any while the folder is
    finalized, are ignored so they cannot corrupt the files. Off the main thread
    signals cannot be caught, and nothing changes.
    """

    def __init__(self) -> None:
        self.held = False
        self.pending = False
        self.fired = False
        self.installed = False
        self.previous: Any = None

    def _handler(self, signum: int, frame: Any) -> None:
        if self.fired:
            return
        if self.held:
            self.pending = True
        else:
            self.fired = True
            raise KeyboardInterrupt

    def __enter__(self) -> _CtrlC:
        try:
            self.previous = signal.signal(signal.SIGINT, self._handler)
            self.installed = True
        except ValueError:  # not the main thread
            pass
        return self

    def __exit__(self, *exc: object) -> None:
        if self.installed:  # a handler not set from Python comes back as None: restore the default
            signal.signal(signal.SIGINT, self.previous if self.previous is not None else signal.default_int_handler)

    @contextmanager
    def hold(self) -> Iterator[None]:
        """Hold Ctrl-C for the block; raise it after, if one came."""
        self.held = True
        try:
            yield
        finally:
            self.held = False
        if self.pending and not self.fired:
            self.pending, self.fired = False, True
            raise KeyboardInterrupt

    def ignore(self) -> None:
        """Ignore Ctrl-C from now until the guard exits."""
        self.fired = True


@dataclass
class RunRecord:
    """A finished run and where it lives."""

    run_id: str
    folder: Path
    result: SimulationResult
    summary: dict[str, Any]


def record_run(
    prep: Prepared,
    recorders: list[Recorder],
    *,
    root: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    block: int = 1000,
) -> RunRecord:
    """Run ``prep`` and stream it to ``recorders`` in a new run folder; always finalizes the folder."""
    run_id, folder = new_run_folder(prep, root or logs_dir())
    cfg = prep.config
    config_toml = dump_toml(cfg.model_dump(mode="json", exclude_none=True))
    (folder / CONFIG).write_text(config_toml)
    summary: dict[str, Any] = {
        "run_id": run_id,
        "status": "running",
        "robot": prep.robot.name,
        "controller": cfg.controller.kind,
        "trajectory": cfg.trajectory,
        "scenario": cfg.scenario,
        "seed": cfg.seed,
        "created": datetime.now(UTC).isoformat(timespec="seconds"),
        "versions": versions(),
        # which code stepped the plant (issue 13): "native" (compiled), "python" or "mujoco", and why
        "plant_implementation": getattr(prep.plant, "implementation", "python"),
        "plant_implementation_note": implementation_note(prep.plant, cfg),
        "files": [CONFIG, SUMMARY, *(r.filename for r in recorders)],
        # how each file was recorded: an output choice, not part of the simulation's config
        "recording": {r.filename: {"decimate": int(getattr(r, "decimate", 1))} for r in recorders},
    }
    _write_json(folder / SUMMARY, summary)
    ctx = RunContext(
        folder=folder,
        run_id=run_id,
        config=cfg,
        config_toml=config_toml,
        robot=prep.robot,
        desired=prep.desired,
        controller=prep.controller.name,
        parameter_names=prep.parameter_names,
        theta_min=prep.controller.theta_min,
        theta_max=prep.controller.theta_max,
        versions=summary["versions"],
    )
    final = 0  # rows the loop has completed (filled in) and handed to the observer
    marks = [0] * len(recorders)  # rows each recorder has been given
    seen: list[Trace] = []  # the loop's trace, kept should the run fail half-way

    def observer(trace: Trace, done: int) -> None:
        nonlocal final
        seen[:] = [trace]
        final = done
        if not trace.completed or done == cfg.steps():
            ctrl_c.ignore()  # the loop is over: a Ctrl-C now would only lose the metrics
        with ctrl_c.hold():
            for i, rec in enumerate(recorders):
                if done > marks[i]:
                    rec.write(trace, marks[i], done)
                    marks[i] = done
        if progress is not None:
            progress(done, cfg.steps())

    started = time.perf_counter()
    result: SimulationResult | None = None
    early_stop = "failed before the first step"
    failure: Exception | None = None
    refused = False  # a recorder refused the run (a mesh that does not load): nothing ran, keep no folder
    with _CtrlC() as ctrl_c:
        try:
            try:
                for rec in recorders:
                    rec.start(ctx)
            except DarcError:
                refused = True
                raise
            result = simulate(prep, observer=observer, block=block)
        except KeyboardInterrupt:
            early_stop = "interrupted before the first step"
            raise
        except Exception as err:
            failure = err
            raise
        finally:
            ctrl_c.ignore()
            trace = _final_trace(prep, result, seen[0] if seen else None, final, early_stop, failure)
            summary |= _final_summary(result, trace, time.perf_counter() - started)
            try:
                _finish_all(recorders, marks, trace, summary)
            finally:
                summary["files"] = [f for f in summary["files"] if f == SUMMARY or (folder / f).exists()]
                _write_json(folder / SUMMARY, summary)
                if refused:
                    shutil.rmtree(folder, ignore_errors=True)
    return RunRecord(run_id, folder, result, summary)


def _final_trace(prep: Prepared, result: SimulationResult | None, loop_trace: Trace | None, final: int,
                 early_stop: str, failure: Exception | None) -> Trace:
    """What the recorders finish with: the run's trace; if the run failed half-way, the steps the
    loop had completed and handed over (the rows after them were never filled in)."""
    if result is not None:
        return result.trace
    if loop_trace is not None and final:
        loop_trace.steps_done = final
        trace = loop_trace.trimmed()
        t = f"t = {final * prep.config.dt:.3f} s"
        trace.stop_reason = f"interrupted at {t}" if failure is None else f"failed at {t} ({failure})"
        return trace
    return _empty_trace(prep, early_stop)


def _finish_all(recorders: list[Recorder], marks: list[int], trace: Trace, summary: dict[str, Any]) -> None:
    """Bring every recorder to the trace's last step (one may be behind the others if a write failed),
    then finish each, also after one of them failed; the first failure is raised at the end and
    noted in the summary (``recording_errors``)."""
    errors: list[Exception] = []

    def noted(rec: Recorder, err: Exception) -> None:
        summary.setdefault("recording_errors", {})[rec.filename] = str(err)
        errors.append(err)

    for rec, mark in zip(recorders, marks, strict=True):
        if mark < trace.steps_done:
            try:
                rec.write(trace, mark, trace.steps_done)
            except Exception as err:
                noted(rec, err)
        try:
            rec.finish(trace, summary)
        except Exception as err:
            noted(rec, err)
    if errors:
        raise errors[0]


def _empty_trace(prep: Prepared, reason: str) -> Trace:
    """An empty trace for a run that ended before its first step (recorders still finish)."""
    trace = Trace.allocate(0, prep.theta_true.shape[1])
    trace.stop_reason = reason
    return trace


def _final_summary(result: SimulationResult | None, trace: Trace, wall: float) -> dict[str, Any]:
    out: dict[str, Any] = {
        "status": "complete" if trace.completed else "incomplete",
        "stop_reason": trace.stop_reason,
        "steps": trace.steps_done,
        "wall_time_s": round(wall, 4),
    }
    if result is not None:
        out["loop_time_s"] = round(result.wall_time, 4)
        out["metrics"] = result.metrics.to_dict()
    return out


def list_runs(root: Path | None = None) -> list[dict[str, Any]]:
    """Summaries of every run folder under ``root``, newest first (unreadable ones marked).

    The id is the folder's name (what :func:`find_run` resolves), whatever the summary says.
    """
    root = root or logs_dir()
    if not root.is_dir():
        raise DarcError(f"{root} does not exist", "run `darc simulate` first or pass --root FOLDER")
    runs = []
    for folder in sorted((p for p in root.glob("*") if p.is_dir() and not p.name.startswith(".")), reverse=True):
        path = folder / SUMMARY
        try:
            summary = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError):
            summary = {"status": "unreadable"}
        summary["run_id"] = folder.name
        summary["folder"] = str(folder)
        runs.append(summary)
    return runs


def find_run(ref: str, root: Path | None = None) -> Path:
    """A run folder by path, full id, or unique id prefix."""
    path = Path(ref)
    if path.is_dir() and ((path / SUMMARY).exists() or any(path.glob("run.*")) or len(path.parts) > 1):
        return path  # a folder given as a path (an id has no separator); load_run says what is missing in it
    root = root or logs_dir()
    if not root.is_dir():
        raise DarcError(f"no run '{ref}': {root} does not exist", "run `darc simulate` first or pass a run folder path")
    exact = root / ref
    if exact.is_dir():
        return exact
    matches = sorted(p for p in root.iterdir() if p.is_dir() and p.name.startswith(ref) and not p.name.startswith("."))
    if not matches:
        raise DarcError(f"no run matches '{ref}' in {root}", "see `darc runs` for the ids")
    if len(matches) > 1:
        names = ", ".join(m.name for m in matches[:4]) + (" …" if len(matches) > 4 else "")
        raise DarcError(f"run id prefix '{ref}' is ambiguous ({len(matches)} runs: {names})", "give more of the id")
    return matches[0]
