"""Run folders (docs/design.md §6): create, drive the recorders, find again.

``logs/<UTC time>-<robot>-<controller>-<trajectory>-<scenario>/`` holds
``config.toml`` (the resolved config: ``darc simulate --config`` on it
reproduces the run), ``summary.json`` (metrics, versions, seed, wall time,
stop reason, status) and one file per recorder. A folder is never
overwritten; ``summary.json`` is written first with status ``running`` and
rewritten at the end (always to a temporary file renamed over it, with room kept
in reserve for a full disk), so a folder always says what state it is in. It also
names the process writing the folder (pid, host, start time) and its mtime is
touched every few seconds: a ``running`` folder whose process is gone reads as
``died`` (:func:`run_state`). Ctrl-C, SIGTERM and SIGHUP stop a run alike
(:class:`_CtrlC`); a file that could not be written makes the run ``incomplete``.

A recorded run streams: the loop reuses a bounded trace window and the
recorders are the store, so a run of any length holds the same memory; before the
folder is made, the recorders' bytes per simulated second times the duration are held
against the free space of the folder's file system (:func:`check_disk_space`).
"""

from __future__ import annotations

import json
import mmap
import os
import shutil
import signal
import socket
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

from darc_cli.config import RunConfig, dump_toml
from darc_cli.errors import DarcError
from darc_cli.loop import Trace
from darc_cli.plants import implementation_note
from darc_cli.recorders import Recorder, RunContext
from darc_cli.recorders.procfs import proc_stat
from darc_cli.recorders.rows import BLOCK_ROWS
from darc_cli.recorders.worker import as_os_error, set_hurry
from darc_cli.schema import parse_json
from darc_cli.simulation import WINDOW, Prepared, SimulationResult, simulate
from darc_cli.stops import STOP_SIGNALS, ignored, stop_exception, stopped_how
from darc_cli.version import __version__

__all__ = [
    "FolderCheck",
    "RunRecord",
    "check_disk_space",
    "check_folder",
    "checked_summary",
    "estimate_folder_bytes",
    "find_run",
    "keep_reserve",
    "list_runs",
    "logs_dir",
    "missing_files",
    "read_summary",
    "record_run",
    "run_state",
    "summary_problem",
    "versions",
    "write_json",
]

SUMMARY = "summary.json"
CONFIG = "config.toml"
#: ``died``: the summary says ``running`` but the process that wrote it is gone (see :func:`run_state`);
#: ``edited``: summary.json disagrees with run.mcap's CRC-checked copy of it; ``damaged``: a file it lists is
#: missing, or run.mcap is truncated, fails a CRC or is another run's (see :func:`check_folder`)
STATUSES = ("complete", "incomplete", "running", "died", "edited", "damaged", "unreadable")
#: Wall seconds between touches of summary.json's mtime while a run runs (its heartbeat), and the age
#: after which a heartbeat is stale (used only when the writing process cannot be looked up: another host).
HEARTBEAT_S = 5.0
HEARTBEAT_STALE_S = 120.0
#: Spare room beside summary.json, freed should the final summary not fit on a full disk.
_RESERVE = ".summary.reserve"
_RESERVE_BYTES = 1 << 16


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
        (stamp, _slug(prep.robot.name), _slug(prep.controller.name), _slug(cfg.trajectory), _slug(cfg.scenario))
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


def write_json(path: Path, data: dict[str, Any]) -> None:
    """Write to a temporary file beside ``path`` and rename it over: ``path`` is always whole, old or new.

    On a full disk the spare room kept beside it (:data:`_RESERVE`) is freed and the write tried again.
    """
    text = json.dumps(data, indent=2, sort_keys=False, default=_json_default) + "\n"
    tmp = path.with_suffix(".tmp")
    for attempt in (1, 2):
        try:
            with open(tmp, "w", encoding="utf-8") as out:
                out.write(text)
            tmp.replace(path)
            return
        except OSError:
            tmp.unlink(missing_ok=True)
            reserve = path.parent / _RESERVE
            if attempt == 2 or not reserve.exists():
                raise
            reserve.unlink()


def keep_reserve(folder: Path) -> None:
    """Set room aside for the final summary.json (a full disk must not leave the folder saying ``running``)."""
    try:
        (folder / _RESERVE).write_bytes(bytes(_RESERVE_BYTES))
    except OSError:
        (folder / _RESERVE).unlink(missing_ok=True)
        raise


def _json_default(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, np.generic):
        return x.item()
    raise TypeError(type(x).__name__)


class _CtrlC:
    """Ctrl-C, SIGTERM and SIGHUP raise ``KeyboardInterrupt`` between recorder writes, never inside one.

    A block half handed to a recorder would be handed again by the final flush
    (duplicate rows), so a stop signal during a write is held and raised right after it.
    Only the first one stops the run; later ones, and any while the folder is
    finalized, are ignored so they cannot corrupt the files. ``signum`` is the signal
    that stopped the run (the stop reason and the exit code say which). Any stop signal
    also tells waits on writer processes to give up sooner (:func:`set_hurry`). A signal
    the process was started ignoring (``nohup``: SIGHUP) stays ignored. Off the main
    thread signals cannot be caught, and nothing changes.
    """

    def __init__(self) -> None:
        self.held = False
        self.pending = False
        self.fired = False
        self.signum: int | None = None
        self.previous: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        set_hurry(True)
        if self.fired:
            return
        self.signum = signum
        if self.held:
            self.pending = True
        else:
            self.fired = True
            raise stop_exception(signum)

    def __enter__(self) -> _CtrlC:
        for signum in STOP_SIGNALS:
            if ignored(signum):
                continue
            try:
                self.previous[signum] = signal.signal(signum, self._handler)
            except ValueError:  # not the main thread
                break
        return self

    def __exit__(self, *exc: object) -> None:
        set_hurry(False)
        for signum, previous in self.previous.items():
            # a handler not set from Python comes back as None: restore the default
            default = signal.default_int_handler if signum == signal.SIGINT else signal.SIG_DFL
            signal.signal(signum, previous if previous is not None else default)

    @contextmanager
    def hold(self, *, raise_after: bool = True) -> Iterator[None]:
        """Hold stop signals for the block; raise after it (or at :meth:`raise_pending`), if one came."""
        self.held = True
        try:
            yield
        finally:
            self.held = False
        if raise_after:
            self.raise_pending()

    def raise_pending(self) -> None:
        if self.pending and not self.fired:
            self.pending, self.fired = False, True
            raise stop_exception(self.signum or signal.SIGINT)

    def ignore(self) -> None:
        """Ignore stop signals from now until the guard exits."""
        self.fired = True


@dataclass
class RunRecord:
    """A finished run and where it lives; ``signal``: the signal that stopped it (Ctrl-C, SIGTERM, SIGHUP)."""

    run_id: str
    folder: Path
    result: SimulationResult
    summary: dict[str, Any]
    signal: int | None = None


def _create_folder(prep: Prepared, root: Path, recorders: list[Recorder]) -> tuple[str, Path, str, dict[str, Any]]:
    """The run folder with config.toml and a ``running`` summary.json, or no folder at all (a full disk)."""
    run_id, folder = new_run_folder(prep, root)
    cfg = prep.config
    try:
        config_toml = dump_toml(cfg.model_dump(mode="json", exclude_none=True))
        (folder / CONFIG).write_text(config_toml)
        summary: dict[str, Any] = {
            "run_id": run_id,
            "status": "running",
            "robot": prep.robot.name,
            "controller": prep.controller.name,
            **({"controller_plugin": cfg.controller.plugin.model_dump()} if cfg.controller.plugin else {}),
            "trajectory": cfg.trajectory,
            "scenario": cfg.scenario,
            "seed": cfg.seed,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            # who writes the folder: `darc runs` tells a run that died (SIGKILL, power loss) from one running
            "process": process_identity(),
            "versions": versions(),
            # which code stepped the plant: "native" (compiled), "python" or "mujoco", and why
            "plant_implementation": getattr(prep.plant, "implementation", "python"),
            "plant_implementation_note": implementation_note(prep.plant, cfg),
            "files": [CONFIG, SUMMARY, *(r.filename for r in recorders)],
            # how each file was recorded: an output choice, not part of the simulation's config
            "recording": {r.filename: {"decimate": int(getattr(r, "decimate", 1))} for r in recorders},
        }
        keep_reserve(folder)
        write_json(folder / SUMMARY, summary)
    except BaseException as err:  # nothing ran: a folder without its summary would be neither a run nor gone
        shutil.rmtree(folder, ignore_errors=True)
        if isinstance(err, OSError) and err.errno is not None and not err.filename:  # name where (a write's error)
            raise OSError(err.errno, err.strerror, str(folder)) from None
        raise
    return run_id, folder, config_toml, summary


#: Bytes of a folder besides the recorders' files (config.toml, summary.json and its reserve, slack).
_FOLDER_BYTES = 1 << 20


def estimate_folder_bytes(config: RunConfig, recorders: list[Recorder]) -> int:
    """Bytes a run folder will take: each recorder's estimate (its bytes per recorded step and per
    second, measured, times the run's length; ``estimate_bytes``), the folder's small files and the
    online metrics' scratch file (:class:`~darc_cli.metrics_online.MetricsAccumulator`, kept there)."""
    need = float(_FOLDER_BYTES)
    # the online metrics' scratch file (unlinked, in the folder while the run runs): 8·(4 + p) B/step at most
    need += 8.0 * (4 + len(config.controller.theta_min or ())) * config.steps()
    for rec in recorders:
        estimate = getattr(rec, "estimate_bytes", None)
        if estimate is not None:
            need += float(estimate(config))
    return int(need)


def _free_bytes(root: Path) -> tuple[Path, int] | None:
    """Free bytes of the file system ``root`` is (or will be made) on, and the folder asked; None if unknown."""
    where = root.absolute()
    while not where.exists() and where != where.parent:
        where = where.parent
    try:
        return where, shutil.disk_usage(where).free
    except OSError:
        return None


def check_disk_space(config: RunConfig, recorders: list[Recorder], root: Path) -> None:
    """Refuse, before anything is created, a run whose folder would not fit in the free space of ``root``'s
    file system (a run longer than the disk can hold says so before it starts)."""
    need = estimate_folder_bytes(config, recorders)
    free = _free_bytes(root)
    if free is None or need <= free[1]:
        return
    names = ", ".join(rec.filename for rec in recorders)
    raise DarcError(
        f"a {config.duration:g} s run at {config.rate:g} Hz needs ≈ {_size(need)} for its files ({names}), "
        f"but {free[0]} has {_size(free[1])} free",
        "shorten --duration, record less (--no-rrd, --decimate N) or choose another --out")


def _size(n: float) -> str:
    return f"{n / 2**30:.1f} GiB" if n >= 2**30 else f"{n / 2**20:.0f} MB"


def record_run(
    prep: Prepared,
    recorders: list[Recorder],
    *,
    root: Path | None = None,
    progress: Callable[[int, int], None] | None = None,
    block: int = BLOCK_ROWS,
    keep_trace: bool = False,
    watch: Callable[[Trace, int, int], None] | None = None,
) -> RunRecord:
    """Run ``prep`` and stream it to ``recorders`` in a new run folder; always finalizes the folder.

    The run streams (a bounded trace window; the recorders are the store): the result has the
    metrics, stop reason and final state, and its ``arrays()`` reads the run back from run.mcap.
    ``keep_trace=True`` also keeps the whole trace in memory (``result.trace``), as
    :func:`~darc_cli.simulation.simulate` does by default. ``watch(trace, start, stop)`` is handed each
    block of final steps as a recorder is, writing nothing and listed nowhere (the printed summary's
    own statistics). A run whose files would not fit in the
    free space of ``root``'s file system is refused before anything is created (:func:`check_disk_space`).

    Ctrl-C, SIGTERM and SIGHUP stop the run alike: every step done is handed to the recorders,
    the files are finalized and summary.json says ``incomplete`` and why (``RunRecord.signal``
    says which signal). One that comes before the first step raises ``KeyboardInterrupt``
    (:class:`darc_cli.stops.Stopped` for SIGTERM, SIGHUP) after the folder is finalized.
    """
    root = root or logs_dir()
    check_disk_space(prep.config, recorders, root)
    if any(r.filename in ("run.mcap", "run.rrd", "live:foxglove") for r in recorders):  # they draw the robot
        from darc_cli.robot import check_meshes

        check_meshes(prep.robot)
    with _CtrlC() as ctrl_c:
        with ctrl_c.hold(raise_after=False):  # a stop now is raised once the folder exists, to finalize it
            run_id, folder, config_toml, summary = _create_folder(prep, root, recorders)
        return _run_in(folder, run_id, config_toml, summary, prep, recorders, ctrl_c, progress, block, keep_trace,
                       watch)


def _run_in(folder: Path, run_id: str, config_toml: str, summary: dict[str, Any], prep: Prepared,
            recorders: list[Recorder], ctrl_c: _CtrlC, progress: Callable[[int, int], None] | None,
            block: int, keep_trace: bool, watch: Callable[[Trace, int, int], None] | None = None) -> RunRecord:
    cfg = prep.config
    ctx = RunContext(
        folder=folder,
        run_id=run_id,
        config=cfg,
        config_toml=config_toml,
        robot=prep.robot,
        desired_path=prep.desired_path,
        controller=prep.controller.name,
        parameter_names=prep.parameter_names,
        theta_min=prep.controller.theta_min,
        theta_max=prep.controller.theta_max,
        versions=summary["versions"],
    )
    final = 0  # rows the loop has completed (filled in) and handed to the observer
    marks = [0] * (len(recorders) + 1)  # rows each recorder (and, last, ``watch``) has been given
    seen: list[Trace] = []  # the loop's trace, kept should the run fail half-way
    beat = time.monotonic() + HEARTBEAT_S

    def observer(trace: Trace, done: int) -> None:
        nonlocal final, beat, watch
        seen[:] = [trace]
        final = done
        if not trace.completed or done == cfg.steps():
            ctrl_c.ignore()  # the loop is over: a Ctrl-C now would only lose the metrics
        with ctrl_c.hold():
            for i, rec in enumerate(recorders):
                if done > marks[i]:
                    rec.write(trace, marks[i], done)
                    marks[i] = done
            if watch is not None and done > marks[-1]:
                try:
                    watch(trace, marks[-1], done)
                    marks[-1] = done
                except Exception:  # the printed summary's statistics never cost the run: stop watching
                    watch = None
        if time.monotonic() > beat:  # once per block: the heartbeat costs the loop nothing per step
            beat = time.monotonic() + HEARTBEAT_S
            _heartbeat(folder / SUMMARY)
        if progress is not None:
            progress(done, cfg.steps())

    started = time.perf_counter()
    result: SimulationResult | None = None
    early_stop = "failed before the first step"
    failure: Exception | None = None
    refused = False  # a recorder refused the run (a mesh that does not load): nothing ran, keep no folder
    try:
        ctrl_c.raise_pending()  # a stop while the folder was made
        try:
            for rec in recorders:
                rec.start(ctx)
        except DarcError:
            refused = True
            raise
        window = max(block, WINDOW)
        result = simulate(prep, observer=observer, block=block, keep_trace=keep_trace, window=window,
                          guard=ctrl_c.hold, scratch_dir=folder)
        if any(rec.filename == "run.mcap" for rec in recorders):
            result.source = folder / "run.mcap"
    except KeyboardInterrupt:
        early_stop = f"{stopped_how(ctrl_c.signum)} before the first step"
        raise
    except Exception as err:
        failure = err
        raise
    finally:
        ctrl_c.ignore()
        trace = _final_trace(prep, result, seen[0] if seen else None, final, early_stop, failure)
        if ctrl_c.signum is not None and trace.stop_reason.startswith("interrupted at"):
            trace.stop_reason = trace.stop_reason.replace("interrupted", stopped_how(ctrl_c.signum), 1)
        summary |= _final_summary(result, trace, time.perf_counter() - started)
        write_failed: list[str] = []
        if watch is not None and marks[-1] < trace.steps_done:
            try:
                watch(trace, marks[-1], trace.steps_done)
            except Exception:  # the printed summary's statistics must never cost the folder
                pass
        try:
            _finish_all(recorders, marks[:-1], trace, summary, write_failed, folder)
        finally:
            _close_summary(folder, summary, write_failed)
            if refused:
                shutil.rmtree(folder, ignore_errors=True)
    return RunRecord(run_id, folder, result, summary, ctrl_c.signum)


def _close_summary(folder: Path, summary: dict[str, Any], write_failed: list[str]) -> None:
    """The final summary.json: only whole files listed; ``incomplete`` if run.mcap failed or a file could
    not be written (``write_failed``: a recorder's OSError)."""
    errors = summary.get("recording_errors", {})
    summary["files"] = [f for f in summary["files"]
                        if f == SUMMARY or ((folder / f).exists() and f not in errors)]
    lost = [text for name, text in errors.items() if name == "run.mcap" or name in write_failed]
    if lost and summary["status"] == "complete":  # the run completed, its recording did not
        summary["status"] = "incomplete"
        summary["stop_reason"] = f"recording failed: {lost[0]}"
    try:
        write_json(folder / SUMMARY, summary)
    finally:
        (folder / _RESERVE).unlink(missing_ok=True)


def _heartbeat(path: Path) -> None:
    try:
        os.utime(path)  # no bytes written: it works on a full disk too
    except OSError:
        pass


def _error_text(err: BaseException) -> str:
    """An error as a summary says it: ``/path/run.mcap: no space left on device`` for a write error."""
    if isinstance(err, OSError) and err.errno is not None:
        text = (err.strerror or str(err)).lower()
        return f"{err.filename}: {text}" if err.filename else text
    return str(err)


def _final_trace(prep: Prepared, result: SimulationResult | None, loop_trace: Trace | None, final: int,
                 early_stop: str, failure: Exception | None) -> Trace:
    """What the recorders finish with: the run's trace; if the run failed half-way, the steps the
    loop had completed and handed over (the rows after them were never filled in)."""
    if result is not None:
        if result.kept_trace is not None:
            return result.kept_trace
        if loop_trace is not None:  # a streamed run: the loop's last window, which says how it ended
            return loop_trace
    if loop_trace is not None and final:
        loop_trace.steps_done = final
        trace = loop_trace.trimmed()
        t = f"t = {final * prep.config.dt:.3f} s"
        trace.stop_reason = f"interrupted at {t}" if failure is None else f"failed at {t} ({_error_text(failure)})"
        return trace
    return _empty_trace(prep, early_stop if failure is None else f"{early_stop} ({_error_text(failure)})")


def _finish_all(recorders: list[Recorder], marks: list[int], trace: Trace, summary: dict[str, Any],
                write_failed: list[str] | None = None, folder: Path | None = None) -> None:
    """Bring every recorder to the trace's last step (one may be behind the others if a write failed),
    then finish each, also after one of them failed; the first failure is raised at the end and
    noted in the summary (``recording_errors``). A writer process that was given up (it died, or
    did not answer) is noted in ``recording_notes``."""
    errors: list[Exception] = []
    write_failed = [] if write_failed is None else write_failed

    def noted(rec: Recorder, err: Exception) -> None:
        written = as_os_error(err, folder / rec.filename if folder is not None else None)
        summary.setdefault("recording_errors", {})[rec.filename] = _error_text(written or err)
        if written is not None:  # a file that could not be written: the run is incomplete (_close_summary)
            write_failed.append(rec.filename)
        errors.append(written or err)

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
        note = getattr(rec, "note", None)
        if note:
            summary.setdefault("recording_notes", {})[rec.filename] = note
    if errors:
        raise errors[0]


def _empty_trace(prep: Prepared, reason: str) -> Trace:
    """An empty trace for a run that ended before its first step (recorders still finish)."""
    trace = Trace.allocate(0, len(prep.parameter_names))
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


# --------------------------------------------------------------------------
# is the run still running? (the process that writes a folder, and its heartbeat)
# --------------------------------------------------------------------------


def _start_time(pid: int) -> str | None:
    """When ``pid`` started: ``<boot id>:<clock ticks since boot>`` (unique across reboots), or None off Linux."""
    stat = proc_stat(pid)
    try:
        boot = Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        return None
    return f"{boot}:{stat[19]}" if stat is not None and len(stat) > 19 else None


def process_identity() -> dict[str, Any]:
    """This process, as summary.json names the process writing a run folder."""
    pid = os.getpid()
    return {"pid": pid, "host": socket.gethostname(), "started": _start_time(pid)}


def _alive(pid: int, started: str | None) -> bool:
    """True if ``pid`` runs and is the process that started at ``started`` (a pid is reused in time)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: it exists
        pass
    except OSError:
        return False
    stat = proc_stat(pid)
    if stat is not None and stat[0] in ("Z", "X"):  # killed, not yet reaped by its parent
        return False
    now = _start_time(pid)
    return started is None or now is None or now == started


def run_state(summary: dict[str, Any], path: Path) -> str:
    """The status a run's summary.json stands for: as written, except that ``running`` becomes ``died``
    when the process that writes the folder is gone (same host: its pid no longer runs, or is
    another process now; another host, or an older summary without the process: its heartbeat,
    the file's mtime, is older than :data:`HEARTBEAT_STALE_S`)."""
    status = summary.get("status")
    if status != "running":
        return str(status)
    proc = summary.get("process")
    if isinstance(proc, dict) and proc.get("host") == socket.gethostname():
        pid, started = proc.get("pid"), proc.get("started")
        if isinstance(pid, int) and not isinstance(pid, bool) and pid > 0:
            return "running" if _alive(pid, started if isinstance(started, str) else None) else "died"
    try:
        age = time.time() - path.stat().st_mtime
    except OSError:
        return "died"
    return "running" if age < HEARTBEAT_STALE_S else "died"


# --------------------------------------------------------------------------
# reading summary.json back: whatever is in it
# --------------------------------------------------------------------------

#: Keys every summary.json has, as text; a finished run's also has ``steps`` and ``stop_reason``.
_TEXT_KEYS = ("robot", "controller", "trajectory", "scenario", "created")
#: Metrics the CLI prints (``darc replay``, ``darc simulate``): a summary with metrics has them all.
_PRINTED_METRICS = ("position_rms_mm", "position_rms_axis_mm", "position_max_mm", "position_final_mm",
                    "rotation_rms_mrad", "rotation_max_mrad", "torque_rms", "saturation_fraction",
                    "parameter_error", "parameter_error_norm")


def _is_number(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool)


def summary_problem(data: Any) -> str | None:
    """What is wrong with a parsed summary.json, in a few words; None if it is a darc summary."""
    if not isinstance(data, dict):
        return f"it holds {type(data).__name__ if data is not None else 'null'}, not a JSON object"
    status = data.get("status")
    if status not in ("complete", "incomplete", "running"):
        return f"its status is {json.dumps(status)[:40]}, not complete, incomplete or running"
    for key in _TEXT_KEYS + (("stop_reason",) if status != "running" else ()):
        if not isinstance(data.get(key), str):
            return f"'{key}' is {'missing' if key not in data else 'not text'}"
    if status != "running" and not (isinstance(data.get("steps"), int) and not isinstance(data["steps"], bool)
                                    and data["steps"] >= 0):
        return "'steps' is missing or not a whole number ≥ 0"
    metrics = data.get("metrics")
    if metrics is None:
        return None
    if not isinstance(metrics, dict):
        return "'metrics' is not an object"
    missing = [k for k in _PRINTED_METRICS if k not in metrics]
    if missing:
        return f"'metrics' lacks {', '.join(missing[:3])}"
    for name, value in metrics.items():
        if isinstance(value, dict):  # per parameter; null: a settle time never reached (docs/design.md §8)
            values = [v for v in value.values() if v is not None]
        else:
            values = value if isinstance(value, list) else [value]
        if not all(_is_number(v) for v in values):
            return f"metric '{name}' is not a number (or list or table of numbers)"
    if not isinstance(metrics["parameter_error"], dict) or not isinstance(metrics["position_rms_axis_mm"], list):
        return "'metrics' has the wrong shape"
    return None


def read_summary(path: Path) -> dict[str, Any]:
    """A run's summary.json, checked: a :class:`DarcError` naming the file and what is wrong with it."""
    fix = "repair or delete it (darc then reads the run from its run.mcap, which holds a copy)"
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise DarcError(f"{path} cannot be read ({err.strerror or err})", fix) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as err:
        raise DarcError(f"{path} is not UTF-8 text (byte {err.start})", fix) from None
    data = parse_json(text, str(path), fix)
    problem = summary_problem(data)
    if problem is not None:
        raise DarcError(f"{path} is not a darc run summary: {problem}", fix)
    return data


# --------------------------------------------------------------------------
# does summary.json say what the recording says? (run.mcap holds a CRC-checked copy of it)
# --------------------------------------------------------------------------

#: Keys the run's finalization writes after run.mcap took its copy of the summary (which files came out
#: whole, what a later recorder reported): summary.json may differ from the copy in these alone.
_FINALIZED = ("files", "recording_errors", "recording_notes")


@dataclass
class FolderCheck:
    """What a run folder's files support: ``status`` (``edited`` / ``damaged``, or None: as summary.json
    says), the summary to show (run.mcap's copy where summary.json differs; no metrics where the recording
    cannot vouch for them) and one note per problem, each naming the file and what is wrong."""

    status: str | None
    summary: dict[str, Any]
    notes: list[str]


def _flat(d: Any, prefix: str = "") -> dict[str, str]:
    if not isinstance(d, dict):
        return {prefix: json.dumps(d, sort_keys=True, default=str)}
    out: dict[str, str] = {}
    for key, value in d.items():
        out |= _flat(value, f"{prefix}.{key}" if prefix else str(key))
    return out


def _differences(stored: dict[str, Any], copy: dict[str, Any]) -> list[str]:
    """``key: summary.json says A, run.mcap's copy B`` for every value (dotted) that differs, bar :data:`_FINALIZED`
    and a status lowered to ``incomplete`` because a file could not be written (summary.json's own note)."""
    mine = {k: v for k, v in stored.items() if k not in _FINALIZED}
    theirs = {k: v for k, v in copy.items() if k not in _FINALIZED}
    if str(stored.get("stop_reason", "")).startswith("recording failed") and stored.get("status") == "incomplete":
        for key in ("status", "stop_reason"):
            mine.pop(key, None), theirs.pop(key, None)
    a, b = _flat(mine), _flat(theirs)
    return [f"{k} {a.get(k, 'absent')} vs {b.get(k, 'absent')}" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)]


def checked_summary(stored: dict[str, Any], copy: dict[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The summary to show given summary.json (``stored``) and run.mcap's CRC-checked ``copy``: the copy
    with summary.json's finalization keys; and the differences (empty: summary.json is what was recorded)."""
    diffs = _differences(stored, copy)
    if not diffs:
        return stored, []
    return copy | {k: stored[k] for k in _FINALIZED if k in stored}, diffs


def missing_files(folder: Path, summary: dict[str, Any]) -> list[str]:
    files = summary.get("files")
    names = [f for f in files if isinstance(f, str)] if isinstance(files, list) else []
    return [f"{f} is missing (summary.json lists it)" for f in names
            if f != SUMMARY and "/" not in f and not (folder / f).exists()]


def check_folder(folder: Path, summary: dict[str, Any]) -> FolderCheck:
    """Hold a finished run's summary.json against its files: every file it lists is there, and run.mcap is
    whole (footer, summary and data-section CRCs; no message is decoded) and its ``darc.result`` copy of the
    summary agrees. A running or died run is not checked (its run.mcap is not finalized yet)."""
    if summary.get("status") not in ("complete", "incomplete"):
        return FolderCheck(None, summary, [])
    notes = missing_files(folder, summary)
    mcap = folder / "run.mcap"
    files = summary.get("files")
    if not mcap.is_file() or not isinstance(files, list) or mcap.name not in files:  # none, or not whole
        return FolderCheck("damaged" if notes else None, summary, notes)
    from darc_cli.recorders.mcap_container import DamagedError, read_metadata_checked

    shown, checked = summary, True
    try:
        with open(mcap, "rb") as stream:
            if os.fstat(stream.fileno()).st_size == 0:  # an mmap cannot map nothing
                records, checked = read_metadata_checked(b"")
            else:
                with mmap.mmap(stream.fileno(), 0, access=mmap.ACCESS_READ) as buf:
                    records, checked = read_metadata_checked(buf)
        copy = json.loads(records.get("darc.result", {})["summary_json"])
        if not isinstance(copy, dict):
            raise DamagedError("its 'darc.result' summary is not a JSON object")
    except OSError as err:
        notes.append(f"run.mcap cannot be read ({err.strerror or err})")
        copy = None
    except (DamagedError, KeyError, ValueError) as err:
        state = err.state if isinstance(err, DamagedError) else "damaged"
        what = str(err) if isinstance(err, DamagedError) else "it holds no valid 'darc.result' summary"
        said = "has bytes after its end" if state == "appended" else f"is {state}"
        notes.append(f"run.mcap {said}: {what}; the metrics are not shown")
        copy = None
    if copy is None:
        shown = {k: v for k, v in summary.items() if k != "metrics"}  # nothing whole vouches for them
    elif copy.get("run_id") != summary.get("run_id"):
        notes.append(f"run.mcap is the recording of run {copy.get('run_id')}, not of {summary.get('run_id')}; "
                     "the metrics are not shown")
        shown = {k: v for k, v in summary.items() if k != "metrics"}
    else:
        shown, diffs = checked_summary(summary, copy)
        if diffs:
            shown_diffs = "; ".join(diffs[:3]) + (f"; and {len(diffs) - 3} more" if len(diffs) > 3 else "")
            which = "checked copy" if checked else "copy (which no CRC vouches for: an older writer)"
            notes.insert(0, f"summary.json differs from run.mcap's {which} ({shown_diffs}); shown: run.mcap's")
            return FolderCheck("damaged" if len(notes) > 1 else "edited", shown, notes)
    return FolderCheck("damaged" if notes else None, shown, notes)


def list_runs(root: Path | None = None) -> list[dict[str, Any]]:
    """Summaries of every run folder under ``root``, newest first (unreadable ones marked, with the problem).

    The id is the folder's name (what :func:`find_run` resolves), whatever the summary says; the
    status is :func:`run_state`'s (``died`` for a folder whose process is gone), or :func:`check_folder`'s
    (``edited``, ``damaged``: its ``problem`` says which file and what is wrong; the metrics are then
    run.mcap's, or none).
    """
    root = root or logs_dir()
    if not root.is_dir():
        raise DarcError(f"{root} does not exist", "run `darc simulate` first or pass --root FOLDER")
    runs = []
    for folder in sorted((p for p in root.glob("*") if p.is_dir() and not p.name.startswith(".")), reverse=True):
        path = folder / SUMMARY
        try:
            summary = read_summary(path)
            summary["status"] = run_state(summary, path)
            check = check_folder(folder, summary)
            summary = dict(check.summary)
            if check.status is not None:
                summary["status"] = check.status
                summary["problem"] = f"{folder}: " + "; ".join(check.notes)
        except DarcError as err:
            summary = {"status": "unreadable", "problem": str(err)}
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
