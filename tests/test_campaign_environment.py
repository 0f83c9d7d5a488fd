"""Campaign runs the environment failed (full or read-only disk, file-size limit, memory, imports, lost workers)
are not results: counted apart, exit 1, listed apart in the report, retried by --resume; a killed parent's
workers exit quietly."""

from __future__ import annotations

import importlib
import os
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from darc_cli.campaigns.executors import death_row
from darc_cli.campaigns.expand import expand
from darc_cli.campaigns.spec import parse_spec
from darc_cli.campaigns.worker import Task, environment_reason, run_task
from darc_cli.cli import app
from tests.campaign_helpers import SMALL, row_difference
from tests.fs_helpers import remount, tmpfs

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

runner = CliRunner()
ENV = os.environ | {"PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                   os.environ.get("PYTHONPATH", "")])}


def _held(row: dict[str, Any]) -> dict[str, Any]:
    """A table row without its empty cells (None, NaN): what the row itself holds."""
    return {k: v for k, v in row.items() if v is not None and not (isinstance(v, float) and v != v)}


def _rows(folder: Path) -> dict[str, dict[str, Any]]:
    return {r["key"]: r for r in pq.read_table(folder / "runs.parquet").to_pylist()}


def _task(tmp_path: Path, runs_dir: Path) -> Task:
    run = expand(parse_spec({"name": "one", "duration": 0.2, "controller": {"kind": "pd"}}, "one.toml"))[0]
    return Task(run.index, run.key, run.config_toml, "mcap", str(runs_dir))


def test_a_full_disk_exits_1_is_reported_apart_and_resume_reruns_exactly_those_rows(tmp_path: Path) -> None:
    """Runs refused for want of disk are 'environment' rows: exit 1, not 'failed', a report section; --resume
    on a bigger disk runs just them, keeps the others' rows, exits 0."""
    with tmpfs(tmp_path / "disk", "12M") as disk:
        out = disk / "campaign"
        args = ["campaign", "run", str(SMALL), "--workers", "2", "--record", "mcap", "--out", str(out), "--quiet"]
        first = runner.invoke(app, args)
        assert first.exit_code == 1, first.output
        rows = _rows(out)
        lost = {k for k, r in rows.items() if r["status"] == "environment"}
        assert lost and len(lost) < 12 and all("free" in rows[k]["stop_reason"] for k in lost)
        assert all(r["status"] == "complete" for k, r in rows.items() if k not in lost)
        assert f"0 failed, {len(lost)} not run: environment errors" in " ".join(first.output.split())
        assert "--resume" in first.output and "Traceback" not in first.output
        report = runner.invoke(app, ["campaign", "report", str(out)])
        assert report.exit_code == 0, report.output
        md = (out / "report.md").read_text()
        assert f"{12 - len(lost)} runs (0 failed; {len(lost)} not run: environment errors" in md
        assert "## Not run: environment errors" in md
        assert "| darc | 6 | 6 |" not in md and "| pd | 6 | 6 |" not in md  # not "6 of 6 failed"
        remount(disk, "size=64M")
        again = runner.invoke(app, [*args, "--resume"])
        assert again.exit_code == 0, again.output
        assert f"12 runs ({len(lost)} run now, 0 failed)" in " ".join(again.output.split())
        final = _rows(out)
        assert all(r["status"] == "complete" for r in final.values())
        kept = [k for k in rows if k not in lost]  # not run again: even their timing is the first run's
        # a column only some rows fill (a darc row's θ errors) is absent from a table without such rows: compare
        # what each kept row holds, not which columns its table has
        assert row_difference([_held(final[k]) for k in kept], [_held(rows[k]) for k in kept]) is None
        assert (out / "representatives.json").exists()


def _file_size_limit() -> None:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG from write(), not a killed process
    resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))


def test_a_write_that_fails_half_way_is_an_environment_row_and_resume_reruns_it(tmp_path: Path) -> None:
    """A file-size limit hit while run.mcap is written (EFBIG mid-run): environment rows, exit 1; --resume without
    the limit runs them and exits 0."""
    spec = tmp_path / "two.toml"
    spec.write_text('name = "two"\nduration = 0.3\n[controller]\nkind = "pd"\n[grid]\nseed = [1, 2]\n')
    out = tmp_path / "campaign"
    cmd = [sys.executable, "-m", "darc_cli", "campaign", "run", str(spec), "--workers", "2", "--record", "mcap",
           "--out", str(out), "--quiet"]
    first = subprocess.run(cmd, capture_output=True, text=True, env=ENV, timeout=240, preexec_fn=_file_size_limit)
    assert first.returncode == 1, first.stderr
    rows = _rows(out)
    assert {r["status"] for r in rows.values()} == {"environment"}
    assert all("file too large" in r["stop_reason"] for r in rows.values())
    assert "2 not run: environment errors" in first.stdout and "Traceback" not in first.stderr
    assert not [p for p in (out / "runs").iterdir()]  # no half-written run folder left behind
    again = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=ENV, timeout=240)
    assert again.returncode == 0, again.stderr
    assert "2 runs (2 run now, 0 failed)" in " ".join(again.stdout.split())
    assert {r["status"] for r in _rows(out).values()} == {"complete"}


def test_a_read_only_runs_folder_is_an_environment_row(tmp_path: Path) -> None:
    """A run recorded into a read-only file system: an 'environment' row naming the read-only file system."""
    with tmpfs(tmp_path / "disk", "16M") as disk:
        (disk / "runs").mkdir()
        remount(disk, "ro")
        row = run_task(_task(tmp_path, disk / "runs"))
    assert row["status"] == "environment" and "read-only file system" in row["stop_reason"]


def test_a_runs_folder_that_cannot_be_there_is_an_environment_row(tmp_path: Path) -> None:
    """A runs folder whose parent is gone and replaced by a file: an 'environment' row, not the run's error."""
    (tmp_path / "campaign").write_text("not a folder")
    row = run_task(_task(tmp_path, tmp_path / "campaign" / "runs"))
    assert row["status"] == "environment" and "not a directory" in row["stop_reason"]


def test_memory_and_import_failures_are_the_environments_and_other_exceptions_the_runs() -> None:
    """MemoryError, an ImportError (a plugin that does not load), OSError are the environment's; a ValueError is not."""
    with pytest.raises(ImportError) as missing:
        importlib.import_module("darc_plugin_that_is_not_installed")
    assert "import failed" in (environment_reason(missing.value) or "")
    assert environment_reason(MemoryError()) == "out of memory (MemoryError)"
    assert environment_reason(OSError(28, "No space left on device", "/x/run.mcap")) == \
        "/x/run.mcap: no space left on device"
    assert environment_reason(ValueError("bad gain")) is None


@pytest.mark.parametrize(("exitcode", "status", "text"), [
    (-signal.SIGKILL, "died", "killed by signal 9, SIGKILL"),
    (-signal.SIGTERM, "died", "SIGTERM"),
    (-signal.SIGXFSZ, "died", "SIGXFSZ"),
    (1, "died", "exit code 1"),
    (-signal.SIGSEGV, "error", "crashed running this run"),
    (-signal.SIGABRT, "error", "SIGABRT"),
])
def test_a_dead_worker_is_the_environment_unless_its_run_crashed_it(exitcode: int, status: str, text: str) -> None:
    """Killed from outside (SIGKILL: a user, the OOM killer; SIGTERM; a file-size limit) or gone without a row:
    'died', retried; a crash signal of its own code (SIGSEGV, SIGABRT): the run's 'error'."""
    row = death_row(Task(0, "k", ""), exitcode, "pid 1")
    assert row["status"] == status and text in row["stop_reason"]


def test_sigkill_of_the_campaign_leaves_no_worker_traceback(tmp_path: Path) -> None:
    """SIGKILL of `darc campaign run` mid-run: its workers exit soon and quietly (no BrokenPipe traceback)."""
    spec = tmp_path / "kill.toml"
    spec.write_text('name = "kill"\nduration = 30.0\nscenario = "disturbance"\n[controller]\nkind = "pd"\n'
                    "[grid]\nseed = [" + ", ".join(map(str, range(8))) + "]\n")  # ≈ 1 s a run
    out = tmp_path / "campaign"
    cmd = [sys.executable, "-m", "darc_cli", "campaign", "run", str(spec), "--workers", "2", "--record", "none",
           "--out", str(out), "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # a row is written: both workers are busy with their next runs
        path = out / "runs.parquet"
        if path.exists() and pq.read_metadata(path).num_rows >= 1:
            break
        time.sleep(0.05)
    proc.kill()
    killed = time.monotonic()
    _, err = proc.communicate(timeout=60)  # returns once every worker (which shares the pipes) has exited
    assert time.monotonic() - killed < 5.0  # before they would have finished their ≈ 1 s runs and more
    assert "Traceback" not in err and "BrokenPipe" not in err, err
