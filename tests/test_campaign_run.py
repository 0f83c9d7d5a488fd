"""Campaign execution: same bits on every executor, failed runs as rows, dead workers, resume rules."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest

from darc_cli.campaigns.executors import ProcessExecutor, RayExecutor, make_executor
from darc_cli.campaigns.expand import expand
from darc_cli.campaigns.run import run_campaign
from darc_cli.campaigns.spec import load_spec, parse_spec
from darc_cli.campaigns.table import RUNS_FILE
from darc_cli.campaigns.worker import TIMING_COLUMNS, Task
from darc_cli.errors import DarcError
from tests.campaign_helpers import SMALL, comparable, row_difference, same_bits

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process


@pytest.fixture(scope="module")
def inline(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The small campaign run in this process: the reference table."""
    folder = tmp_path_factory.mktemp("inline")
    result = run_campaign(load_spec(SMALL), backend="inline", out=folder, record="none")
    assert result.runs == result.ran == 12 and result.failed == 0
    return folder


def test_table_has_a_row_per_run_with_swept_values_and_flat_metrics(inline: Path) -> None:
    """runs.parquet: one row per run, sorted, with key, swept values, per-axis/parameter metrics, status, timing."""
    table = pq.read_table(inline / RUNS_FILE)
    runs = expand(load_spec(SMALL))
    assert table.column("key").to_pylist() == [r.key for r in runs]
    names = set(table.column_names)
    assert {"axis:controller.kind", "axis:plant.payload.mass_fraction", "axis:plant.friction_scale",
            "axis:disturbance.wrench", "status", "stop_reason", "position_rms_mm", "position_rms_axis_mm.x",
            "torque_rms_joint.j6", "parameter_error.payload.m", *TIMING_COLUMNS} <= names
    assert set(table.column("status").to_pylist()) == {"complete"}
    rows = table.to_pylist()
    assert rows[0]["parameter_error.payload.m"] is None  # pd adapts nothing
    assert rows[6]["parameter_error.payload.m"] >= 0.0


@pytest.mark.parametrize("workers", [1, 2])
def test_process_pool_gives_the_same_bits(inline: Path, tmp_path: Path, workers: int) -> None:
    """1 and 2 worker processes write the same runs.parquet as the in-process run (timing columns aside)."""
    run_campaign(load_spec(SMALL), workers=workers, backend="process", out=tmp_path, record="none")
    assert row_difference(comparable(tmp_path), comparable(inline)) is None
    if workers == 2:
        assert len(set(pq.read_table(tmp_path / RUNS_FILE).column("worker").to_pylist())) == 2


def test_ray_backend_gives_the_same_bits_and_a_lost_actor_costs_one_row(inline: Path, tmp_path: Path) -> None:
    """A local Ray with 2 actors writes the same runs.parquet as the in-process run; a killed actor is a 'died' row."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    try:
        run_campaign(load_spec(SMALL), workers=2, backend="ray", out=tmp_path, record="none")
        assert row_difference(comparable(tmp_path), comparable(inline)) is None
        runs = expand(load_spec(SMALL))[:5]
        tasks = [Task(r.index, r.key, r.config_toml) for r in runs]
        # the second task runs 60 s: when the first row comes back its actor is still busy with it (a task of
        # 0.5 s may be done already, and killing an idle actor loses the next task it is given instead)
        assert "duration = 0.5" in tasks[1].config_toml
        tasks[1] = Task(tasks[1].index, tasks[1].key, tasks[1].config_toml.replace("duration = 0.5", "duration = 60.0"))
        executor = RayExecutor(2)
        rows, killed = [], None
        for row in executor.rows(tasks):
            rows.append(row)
            if killed is None:  # an actor whose task is still running
                busy = [(actor, task) for ref, (actor, task) in executor.pending.items()
                        if not ray.wait([ref], timeout=0)[0]]
                if busy:
                    actor, task = busy[0]
                    killed = task.key
                    ray.kill(actor, no_restart=True)
    finally:
        ray.shutdown()
    assert killed is not None
    assert sorted(r["key"] for r in rows) == sorted(t.key for t in tasks)
    died = [r for r in rows if r["status"] == "died"]
    assert [r["key"] for r in died] == [killed] and "Ray actor died" in died[0]["stop_reason"]
    assert all(r["status"] == "complete" for r in rows if r["key"] != killed)


def test_a_diverging_run_is_a_failed_row(tmp_path: Path) -> None:
    """A run stopped by the loop (a tiny error threshold) is a 'diverged' row with its reason; the others complete."""
    spec = parse_spec({"name": "diverge", "duration": 0.3, "controller": {"kind": "pd"},
                       "grid": {"stop.max_position_error": [0.25, 1e-7]}}, "diverge.toml")
    result = run_campaign(spec, workers=2, backend="process", out=tmp_path, record="none")
    rows = pq.read_table(tmp_path / RUNS_FILE).to_pylist()
    assert result.failed == 1
    assert [r["status"] for r in rows] == ["complete", "diverged"]
    assert "position error" in rows[1]["stop_reason"] and rows[1]["steps"] < 300


def test_a_killed_worker_costs_its_run_not_the_campaign() -> None:
    """SIGKILL of a busy worker process: its task is a 'died' row, a new worker runs the rest."""
    runs = expand(parse_spec({"name": "kill", "duration": 1.0, "controller": {"kind": "pd"},
                              "grid": {"seed": list(range(5))}, "scenario": "disturbance"}, "kill.toml"))
    tasks = [Task(r.index, r.key, r.config_toml) for r in runs]
    executor = ProcessExecutor(2)
    rows: list[dict[str, Any]] = []
    killed = None
    for row in executor.rows(tasks):
        rows.append(row)
        if killed is None:
            busy = next(p for p in executor.procs if p.task is not None)
            killed = busy.task.key
            os.kill(busy.process.pid, signal.SIGKILL)
    assert sorted(r["key"] for r in rows) == sorted(t.key for t in tasks)
    died = [r for r in rows if r["status"] == "died"]
    assert [r["key"] for r in died] == [killed]
    assert "killed by signal 9" in died[0]["stop_reason"]
    assert all(r["status"] == "complete" for r in rows if r["key"] != killed)


def test_an_existing_campaign_needs_resume_and_the_same_spec(inline: Path, tmp_path: Path) -> None:
    """A folder with runs.parquet is not overwritten; --resume with another spec is refused; a full one runs nothing."""
    with pytest.raises(DarcError, match="--resume"):
        run_campaign(load_spec(SMALL), backend="inline", out=inline, record="none")
    other = parse_spec({"name": "other", "duration": 0.3, "controller": {"kind": "pd"}}, "other.toml")
    with pytest.raises(DarcError, match="not in this campaign"):
        run_campaign(other, backend="inline", out=inline, record="none", resume=True)
    before = comparable(inline)
    result = run_campaign(load_spec(SMALL), backend="inline", out=inline, record="none", resume=True)
    assert result.ran == 0 and same_bits(comparable(inline), before)


@pytest.mark.parametrize(("args", "expected"), [
    (("thread", 2, None), "unknown backend"),
    (("process", 0, None), "--workers"),
    (("process", 2, "127.0.0.1:6379"), "--address is for the Ray backend"),
])
def test_bad_executor_settings_are_refused(args: tuple[str, int, str | None], expected: str) -> None:
    """Backend, worker count and address are checked before anything runs."""
    with pytest.raises(DarcError, match=expected):
        make_executor(*args)


def test_every_cpu_second_of_a_campaign_is_in_environment_json(tmp_path: Path) -> None:
    """environment.json's cost: parent start-up, references, bookkeeping, worker start-up and tasks add up to the
    total; one pool of workers serves the runs and the representatives; a single-sample cell is recorded once."""
    spec = parse_spec({"name": "ledger", "duration": 0.3, "robot": "ur5", "scenario": "payload",
                       "grid": {"controller.kind": ["pd", "darc"]}}, "test")
    folder = tmp_path / "c"
    result = run_campaign(spec, workers=2, out=folder, record="summary")
    assert result.ok and result.failed == 0
    cost = json.loads((folder / "environment.json").read_text())["cost"]
    parts = ("parent_start_cpu_s", "parent_references_cpu_s", "parent_bookkeeping_cpu_s", "workers_startup_cpu_s",
             "tasks_cpu_s", "representatives_cpu_s")
    assert all(cost[p] >= 0 for p in parts), cost
    assert abs(sum(cost[p] for p in parts) - cost["total_cpu_s"]) < 1e-6
    assert cost["workers_started"] == 2 and cost["steps"] == 600 and cost["representatives_cpu_s"] == 0
    assert 0 < cost["tasks_loop_cpu_s"] <= cost["tasks_cpu_s"] and cost["cpu_over_loop"] > 1
    reps = json.loads((folder / "representatives.json").read_text())
    assert sorted(p.name for p in (folder / "runs").iterdir()) == sorted(reps["ur5 · payload"].values())
