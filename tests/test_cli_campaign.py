"""`darc campaign`: spec errors are one line and exit 2 before any run; Ctrl-C keeps rows; --resume finishes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from tests.campaign_helpers import SMALL

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

runner = CliRunner()


def _write(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text('name = "t"\nduration = 0.3\n' + body)
    return path


@pytest.mark.parametrize(("body", "args", "expected"), [
    ('duraton = 1.0\n', [], "did you mean 'duration'"),
    ('[grid]\n"plant.payload.mas" = [1.0]\n', [], "did you mean 'plant.payload.mass'"),
    ('[grid]\nseed = []\n', [], "axis 'seed' is empty"),
    ('[monte_carlo]\nsamples = 3\n"plant.payload.mass" = { uniform = [0.0, 50.0] }\n', [], "rated payload"),
    ('[monte_carlo]\nsamples = 3\n"plant.friction_scale" = { normal = [0.2, 0.5] }\n', [], "friction_scale"),
    ('[grid]\nseed = [' + ", ".join(map(str, range(1000))) + ']\n"plant.friction_scale" = ['
     + ", ".join(str(1 + i / 1000) for i in range(1000)) + ']\n', [], "1,000,000 runs"),
    ('', ["--record", "everything"], "unknown --record"),
    ('', ["--backend", "threads"], "unknown backend"),
    ('', ["--workers", "0"], "--workers must be"),
    ('this is not toml', [], "not valid TOML"),
])
def test_spec_errors_exit_2_with_one_line_before_any_run(tmp_path: Path, body: str, args: list[str],
                                                         expected: str) -> None:
    """Unknown keys (with the probable one), empty axes, unphysical ranges, huge grids, bad flags: one line, exit 2."""
    out = tmp_path / "campaign"
    result = runner.invoke(app, ["campaign", "run", str(_write(tmp_path, body)), "--out", str(out), *args])
    assert result.exit_code == 2, result.output
    assert expected in result.output
    assert "Traceback" not in result.output and len(result.output.strip().splitlines()) == 1
    assert not out.exists()


def test_dry_run_prints_count_runs_and_time_and_runs_nothing(tmp_path: Path) -> None:
    """--dry-run: the run count, a table of the first runs and an estimated time; no folder."""
    out = tmp_path / "campaign"
    result = runner.invoke(app, ["campaign", "run", str(SMALL), "--dry-run", "--workers", "2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "12 runs" in result.output and "estimated" in result.output and "first 12 of 12 runs" in result.output
    assert not out.exists()


def test_ctrl_c_keeps_finished_rows_and_resume_runs_only_the_missing(tmp_path: Path) -> None:
    """SIGINT mid-campaign: exit 130, finished rows kept; --resume runs the rest and leaves the kept rows alone."""
    spec = tmp_path / "ctrlc.toml"
    spec.write_text('name = "ctrlc"\nduration = 30.0\nscenario = "disturbance"\n[controller]\nkind = "pd"\n'
                    "[grid]\nseed = [" + ", ".join(map(str, range(12))) + "]\n")  # ≈ 1 s a run: 12 outlast 1 s
    out = tmp_path / "campaign"
    cmd = [sys.executable, "-m", "darc_cli", "campaign", "run", str(spec), "--workers", "1", "--record", "none",
           "--out", str(out), "--quiet"]
    env = os.environ | {"PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        path = out / "runs.parquet"
        if path.exists() and pq.read_metadata(path).num_rows >= 2:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "--resume" in err
    kept = pq.read_table(out / "runs.parquet").to_pylist()
    assert 2 <= len(kept) < 12 and all(r["status"] == "complete" for r in kept)
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, env=env, timeout=240)
    assert done.returncode == 0, done.stderr
    assert f"12 runs ({12 - len(kept)} run now, 0 failed)" in " ".join(done.stdout.split())
    final = {r["key"]: r for r in pq.read_table(out / "runs.parquet").to_pylist()}
    assert len(final) == 12
    for row in kept:  # the kept rows were not run again: even their timing is the first run's
        assert final[row["key"]] == row


def test_report_of_a_folder_without_a_campaign_is_one_line(tmp_path: Path) -> None:
    """`darc campaign report` on a folder without runs.parquet: one line naming it, exit 2."""
    result = runner.invoke(app, ["campaign", "report", str(tmp_path)])
    assert result.exit_code == 2 and "has no runs.parquet" in result.output
    (tmp_path / "runs.parquet").write_text("not parquet")
    result = runner.invoke(app, ["campaign", "report", str(tmp_path)])
    assert result.exit_code == 2 and "not a readable Parquet file" in result.output
