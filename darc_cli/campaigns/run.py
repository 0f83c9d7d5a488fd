"""Run a campaign: expand, share the references, fan out, gather ``runs.parquet`` (docs/design.md §7).

The campaign folder ``logs/campaigns/<name>-<hash>/`` (the hash is of the run keys, so the
same spec finds its folder again) holds ``spec.json`` (the validated spec), ``environment.json``
(versions, git commit, machine, the command), ``runs.parquet`` (rewritten atomically every few
seconds and at the end, so an interrupted campaign keeps its finished rows), ``representatives.json``
and ``runs/<key>/`` run folders for what ``record`` asks.

A row the environment failed (:data:`~darc_cli.campaigns.worker.ENVIRONMENT_STATUSES`: a full disk, a
lost worker) is kept in the table with its reason but counted apart from the runs' outcomes, and
``--resume`` runs it again.
"""

from __future__ import annotations

import json
import math
import os
import platform
import resource
import shutil
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from darc_cli.campaigns.executors import Executor, ProcessExecutor, RayExecutor, make_executor
from darc_cli.campaigns.expand import Run, check_size, expand
from darc_cli.campaigns.spec import CampaignSpec
from darc_cli.campaigns.table import RUNS_FILE, read_rows, run_columns, write_table
from darc_cli.campaigns.worker import TIMING_COLUMNS, Task, is_environment
from darc_cli.errors import DarcError

__all__ = [
    "RECORD_MODES",
    "CampaignResult",
    "CostLedger",
    "campaign_folder",
    "environment",
    "estimate_seconds",
    "representatives",
    "run_campaign",
    "share_references",
]

#: none: runs.parquet only; summary (default): + one recorded run per cell and controller (the median
#: sample); mcap: every run's folder with run.mcap; all: + run.rrd
RECORD_MODES = ("none", "summary", "mcap", "all")
#: seconds of CPU per control step and per run, for --dry-run's estimate (measured: benchmarks/campaign.py)
STEP_COST_S, RUN_COST_S = 60e-6, 0.3
_WRITE_EVERY_S = 1.0
REPRESENTATIVES = "representatives.json"


@dataclass
class CampaignResult:
    folder: Path
    runs: int  # in the campaign
    ran: int  # this call
    failed: int  # runs whose outcome is not complete (diverged, infeasible, error), in the whole table
    environment: int = 0  # rows the environment failed (not run: a full disk, a lost worker); --resume retries
    reasons: list[str] = field(default_factory=list)  # why, each distinct reason once

    @property
    def ok(self) -> bool:
        """Every run was run (its outcome, whatever it is, is a result)."""
        return self.environment == 0


def _cpu(who: int) -> float:
    usage = resource.getrusage(who)
    return usage.ru_utime + usage.ru_stime


class CostLedger:
    """Where a campaign's CPU seconds went, for ``environment.json``'s ``cost`` (docs/campaigns.md).

    The parent's CPU before :func:`run_campaign` (interpreter, imports, the command line), the references it
    shared, and the rest of its time (expansion, the table, scheduling) as bookkeeping; the workers' CPU
    (the process backend's reaped children) split into their tasks (each row's ``cpu_time_s``: the
    loop's ``loop_cpu_s``, and preparing a run, its metrics, its row) and their start-up (interpreter,
    imports): what is left.
    """

    def __init__(self) -> None:
        self.wall0 = time.perf_counter()
        self.parent0, self.children0 = _cpu(resource.RUSAGE_SELF), _cpu(resource.RUSAGE_CHILDREN)
        self.references_cpu = 0.0
        self.rows: list[dict[str, Any]] = []  # the campaign's runs done by this call
        self.recordings: list[dict[str, Any]] = []  # the representatives recorded again
        self.workers_started: int | None = None

    def result(self, backend: str) -> dict[str, Any]:
        parent = _cpu(resource.RUSAGE_SELF) - self.parent0
        tasks = sum(float(r.get("cpu_time_s") or 0.0) for r in self.rows)
        loop = sum(float(r.get("loop_cpu_s") or 0.0) for r in self.rows)
        again = sum(float(r.get("cpu_time_s") or 0.0) for r in self.recordings)
        steps = sum(int(r.get("steps") or 0) for r in self.rows)
        out: dict[str, Any] = {
            "wall_s": time.perf_counter() - self.wall0, "steps": steps, "backend": backend,
            "parent_start_cpu_s": self.parent0, "parent_references_cpu_s": self.references_cpu,
            "tasks_cpu_s": tasks, "tasks_loop_cpu_s": loop, "representatives_cpu_s": again,
        }
        if backend == "process":  # the workers are this process's children, reaped: their CPU is known
            workers = _cpu(resource.RUSAGE_CHILDREN) - self.children0
            out |= {"parent_bookkeeping_cpu_s": parent - self.references_cpu, "workers_cpu_s": workers,
                    "workers_startup_cpu_s": workers - tasks - again, "workers_started": self.workers_started}
            total = self.parent0 + parent + workers
        elif backend == "inline":  # the tasks ran in this process
            out["parent_bookkeeping_cpu_s"] = parent - self.references_cpu - tasks - again
            total = self.parent0 + parent
        else:  # Ray's workers are not this process's children: their start-up is not measured
            out["parent_bookkeeping_cpu_s"] = parent - self.references_cpu
            total = self.parent0 + parent + tasks + again
        out["total_cpu_s"] = total
        if steps:
            out |= {"cpu_per_step_us": 1e6 * total / steps, "loop_cpu_per_step_us": 1e6 * loop / steps,
                    "cpu_over_loop": total / loop if loop else None}
        return out


def _digest(runs: list[Run]) -> str:
    import hashlib

    return hashlib.sha256("\n".join(r.key for r in runs).encode()).hexdigest()[:8]


def campaign_folder(spec: CampaignSpec, runs: list[Run], out: str | Path | None = None) -> Path:
    if out is not None:
        from darc_cli.outputs import nonempty

        nonempty(str(out), "--out")  # an empty --out is not "here": the campaign would fill this folder
        return Path(out)
    from darc_cli.runs import logs_dir

    return logs_dir() / "campaigns" / f"{spec.name}-{_digest(runs)}"


def estimate_seconds(runs: list[Run], workers: int) -> float:
    """Wall time at :data:`STEP_COST_S` per step and :data:`RUN_COST_S` per run, spread over the workers."""
    cpu = sum(r.steps for r in runs) * STEP_COST_S + len(runs) * RUN_COST_S
    return cpu / max(1, min(workers, len(runs)))


def _git_commit() -> str | None:
    root = Path(__file__).resolve().parents[2]
    if not (root / ".git").exists():
        return None
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10)
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() + (" (with uncommitted changes)" if dirty.stdout.strip() else "")


def environment(command: str) -> dict[str, Any]:
    """What a report states: versions, git commit, machine, the command that reproduces it."""
    from darc_cli.runs import versions

    libs = versions()
    for dist in ("pyarrow", "matplotlib", "ray", "scipy"):
        try:
            libs[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return {"versions": libs, "git_commit": _git_commit(), "python": platform.python_version(),
            "machine": f"{platform.node()} · {platform.platform()} · {platform.machine()} · {os.cpu_count()} CPUs",
            "command": command}


def share_references(runs: list[Run]) -> None:
    """Compute each distinct reference once, here, before the fan-out: the disk cache hands it to the workers
    (a long one block by block, in bounded memory: :func:`~darc_cli.reference.share_reference`)."""
    import tomllib

    from darc_cli.reference import share_reference
    from darc_cli.robot import load_robot

    seen: set[tuple[Any, ...]] = set()
    for run in runs:
        cfg = tomllib.loads(run.config_toml)
        what = (cfg["robot"], cfg.get("urdf"), cfg.get("ee_frame"), cfg["trajectory"], cfg["rate"], cfg["duration"],
                cfg["controller"]["parameters"])
        if what in seen:
            continue
        seen.add(what)
        try:
            robot = load_robot(what[0], urdf=what[1], ee_frame=what[2])
            share_reference(robot, what[3], what[4], what[5], what[6])
        except DarcError:  # infeasible: each of its runs becomes a failed row with this reason
            pass


def representatives(rows: list[dict[str, Any]]) -> dict[str, dict[str, str]]:
    """Per cell, one sample run under every controller: the median sample by mean log position RMS.

    Only pairs complete under every controller of the cell count; ties go to the smaller pair label.
    """
    cells: dict[str, dict[str, dict[str, dict[str, Any]]]] = {}
    for row in rows:
        cells.setdefault(row["cell"], {}).setdefault(row["pair"], {})[row["controller"]] = row
    out: dict[str, dict[str, str]] = {}
    for cell, pairs in sorted(cells.items()):
        controllers = {c for by in pairs.values() for c in by}
        scored = []
        for pair, by in pairs.items():
            if set(by) == controllers and all(r["status"] == "complete" for r in by.values()):
                score = sum(math.log(max(r["position_rms_mm"], 1e-12)) for r in by.values()) / len(by)
                scored.append((score, pair))
        if scored:
            scored.sort()
            pair = scored[(len(scored) - 1) // 2][1]
            out[cell] = {c: pairs[pair][c]["key"] for c in sorted(controllers)}
    return out


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    keys = (set(a) | set(b)) - set(TIMING_COLUMNS)
    return all(a.get(k) == b.get(k) or (a.get(k) != a.get(k) and b.get(k) != b.get(k)) for k in keys)


def run_campaign(
    spec: CampaignSpec,
    *,
    workers: int = 1,
    backend: str = "process",
    address: str | None = None,
    resume: bool = False,
    out: str | Path | None = None,
    record: str = "summary",
    yes: bool = False,
    command: str = "",
    on_progress: Callable[[int, int, int, int], None] | None = None,
) -> CampaignResult:
    """Run every missing run of ``spec`` and write the campaign folder; see the module docstring.

    ``on_progress(done, total, failed, environment)`` is called after each row. A Ctrl-C stops the
    workers, writes the finished rows and re-raises ``KeyboardInterrupt``. Rows the environment
    failed are in the table and in ``CampaignResult.environment``; this does not raise for them.
    """
    if record not in RECORD_MODES:
        raise DarcError(f"unknown --record '{record}'", f"choose one of: {', '.join(RECORD_MODES)}")
    ledger = CostLedger()
    executor = make_executor(backend, workers, address)
    try:
        return _run_campaign(spec, executor, backend, ledger, resume=resume, out=out, record=record, yes=yes,
                             command=command, on_progress=on_progress)
    finally:
        executor.close()


def _single_sample_cells(runs: list[Run]) -> set[str]:
    """Cells with one sample (pair): their representative is known before any run, so it is recorded as it runs."""
    pairs: dict[str, set[str]] = {}
    for r in runs:
        pairs.setdefault(r.cell, set()).add(r.pair)
    return {cell for cell, p in pairs.items() if len(p) == 1}


def _run_campaign(
    spec: CampaignSpec, executor: Executor, backend: str, ledger: CostLedger, *, resume: bool,
    out: str | Path | None, record: str, yes: bool, command: str,
    on_progress: Callable[[int, int, int, int], None] | None,
) -> CampaignResult:
    check_size(spec, yes)
    runs = expand(spec)
    folder = campaign_folder(spec, runs, out)
    by_key = {r.key: r for r in runs}
    rows: list[dict[str, Any]] = []
    if (folder / RUNS_FILE).exists():
        if not resume:
            raise DarcError(f"{folder} already holds a campaign ({RUNS_FILE})",
                            "pass --resume to finish it, or --out for a new folder")
        old = read_rows(folder)
        foreign = [r["key"] for r in old if r["key"] not in by_key]
        if foreign:
            raise DarcError(f"{folder}/{RUNS_FILE} holds {len(foreign)} runs that are not in this campaign",
                            "resume with the spec that made it, or use another --out")
        rows = [r for r in old if not is_environment(r)]  # a full disk, a lost worker say nothing of the run: again
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "spec.json").write_text(json.dumps(spec.model_dump(mode="json"), indent=2) + "\n")
    env_file = folder / "environment.json"
    env_file.write_text(json.dumps(environment(command), indent=2) + "\n")
    done_keys = {r["key"] for r in rows}
    # pair by pair: every controller of a sample runs before the next sample, so a campaign cut short
    # holds complete pairs (the table is in expansion order whatever the execution order)
    first: dict[str, int] = {}
    for r in runs:
        first.setdefault(r.pair, r.index)
    todo = sorted((r for r in runs if r.key not in done_keys), key=lambda r: (r.sample, first[r.pair], r.index))
    runs_dir = folder / "runs"
    every = record in ("mcap", "all")
    if every or record == "summary":
        runs_dir.mkdir(exist_ok=True)
    single = _single_sample_cells(runs) if record == "summary" else set()
    tasks = [Task(r.index, r.key, r.config_toml, record if every else "mcap" if r.cell in single else "none",
                  str(runs_dir)) for r in todo]
    failed = sum(r["status"] != "complete" for r in rows)  # rows holds no environment row yet
    env = 0
    if isinstance(executor, ProcessExecutor):  # one pool for the runs and the representatives, importing once
        executor.keep_workers = True
        if tasks:
            executor.start()  # the workers import while the references are shared
    elif isinstance(executor, RayExecutor):
        executor.keep_actors = True
    if tasks:
        cpu = time.process_time()
        share_references(todo)
        ledger.references_cpu = time.process_time() - cpu
    last = time.monotonic()
    stream = executor.rows(tasks)
    try:
        for row in stream:
            run = by_key[row["key"]]
            rows.append(run_columns(run) | row | {"config": run.config_toml})
            ledger.rows.append(row)
            env += is_environment(row)
            failed += row["status"] != "complete" and not is_environment(row)
            if on_progress is not None:
                on_progress(len(rows), len(runs), failed, env)
            if time.monotonic() - last > _WRITE_EVERY_S:
                write_table(rows, folder)
                last = time.monotonic()
    finally:
        stream.close()  # stops the workers now, also on Ctrl-C, before the table is written
        write_table(rows, folder)
    lost = [r for r in rows if is_environment(r)]
    if record != "none" and len(rows) == len(runs) and not lost:  # representatives of a campaign that is whole
        lost = _record_representatives(executor, rows, by_key, runs_dir, every, folder, ledger)
        if not every:
            _drop_unrepresentative(runs_dir, folder, {r.key for r in runs if r.cell in single})
    executor.close()  # the workers exit (and are reaped) before their CPU is read
    if isinstance(executor, ProcessExecutor):
        ledger.workers_started = executor.started
    env_file.write_text(json.dumps(environment(command) | {"cost": ledger.result(backend)}, indent=2) + "\n")
    return CampaignResult(folder, len(runs), len(tasks), failed, len(lost), sorted({r["stop_reason"] for r in lost}))


def _drop_unrepresentative(runs_dir: Path, folder: Path, recorded: set[str]) -> None:
    """Remove the folders recorded on the way (single-sample cells) that are no cell's representative: a cell
    with a run that failed has none."""
    reps = folder / REPRESENTATIVES
    keep = {k for by in json.loads(reps.read_text()).values() for k in by.values()} if reps.exists() else set()
    for key in recorded - keep:
        shutil.rmtree(runs_dir / key, ignore_errors=True)


def _record_representatives(executor: Executor, rows: list[dict[str, Any]], by_key: dict[str, Run], runs_dir: Path,
                            recorded: bool, folder: Path, ledger: CostLedger) -> list[dict[str, Any]]:
    """Record the representative runs (run.mcap) unless every run was; their rows must come out the same.

    Returns the rows of recordings the environment failed (a full disk): their folders are missing
    and ``--resume`` records them; representatives.json is written only once all are there.
    """
    reps = representatives(rows)
    keys = sorted({k for by in reps.values() for k in by.values()})
    missing = [k for k in keys if not (runs_dir / k / "run.mcap").exists()] if not recorded else []
    tasks = [Task(by_key[k].index, k, by_key[k].config_toml, "mcap", str(runs_dir)) for k in missing]
    first = {r["key"]: r for r in rows}
    lost = []
    for row in executor.rows(tasks):
        ledger.recordings.append(row)
        if is_environment(row):
            lost.append(row)
        elif not _same(row, {k: first[row["key"]].get(k) for k in row}):
            raise DarcError(f"run {row['key']} recorded gives other numbers than in the campaign",
                            "a run is not a pure function of its config here: report this as a bug")
    if not lost:
        (folder / REPRESENTATIVES).write_text(json.dumps(reps, indent=2) + "\n")
    return lost
