"""Faults of a tuning study (docs/tuning.md §4): a stop, a lost worker or a bad database loses at most the trials
in flight, and says so in one line."""

from __future__ import annotations

import contextlib
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.tuning.outputs import trial_attrs
from darc_cli.tuning.pool import TrialPool
from darc_cli.tuning.spec import load_tune_spec
from darc_cli.tuning.study import AHEAD, run_tuning
from tests.tuning_helpers import TINY, write_spec

runner = CliRunner()
optuna = pytest.importorskip("optuna")


def _states(out: Path) -> dict[str, list[tuple[int, str, str | None]]]:
    """Per study: (number, state, reason) of every trial, straight from study.db."""
    storage = optuna.storages.RDBStorage(f"sqlite:///{out / 'study.db'}")
    out_ = {}
    for name in optuna.get_all_study_names(storage):
        study = optuna.load_study(study_name=name, storage=storage)
        out_[name] = [(t.number, t.state.name, trial_attrs(t).get("reason")) for t in study.get_trials()]
    return out_


@pytest.fixture(scope="module")
def tuned(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    tmp = tmp_path_factory.mktemp("faults")
    spec = write_spec(tmp, TINY.replace("trials = 4", "trials = 2"))
    result = runner.invoke(app, ["tune", str(spec), "--out", str(tmp / "out"), "--backend", "inline", "-q"])
    assert result.exit_code == 0, result.output
    return spec, tmp / "out"


def test_tune_spec_is_tune_run_spec(tuned: tuple[Path, Path]) -> None:
    """`darc tune SPEC.toml` runs the spec like `darc tune run SPEC.toml`; a missing spec is one line either way;
    a mistyped command is still "no such command"."""
    _, out = tuned
    assert [s for _, s, _ in _states(out)["pd@ur5"]] == ["COMPLETE", "COMPLETE"]
    for args in (["tune", "missing.toml"], ["tune", "run", "missing.toml"], ["tune", "--workers", "2", "missing.toml"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 2 and "missing.toml does not exist" in result.output, (args, result.output)
        assert len(result.output.strip().splitlines()) == 1
    typo = runner.invoke(app, ["tune", "chek", "out"])  # a word that is no .toml, option or file: a command
    assert typo.exit_code == 2 and "No such command 'chek'" in typo.output and "check" in typo.output


def test_a_corrupted_database_is_refused_and_left_as_it_was(tuned: tuple[Path, Path], tmp_path: Path) -> None:
    """A study.db that is no SQLite database (or a truncated one) is one line, exit 2, before any run; not rewritten."""
    spec, _ = tuned
    for name, junk in (("random", os.urandom(4096)), ("header", b"SQLite format 3\x00" + b"\x07" * 100)):
        folder = tmp_path / name
        folder.mkdir()
        (folder / "study.db").write_bytes(junk)
        result = runner.invoke(app, ["tune", "run", str(spec), "--out", str(folder), "--resume", "--backend",
                                     "inline", "-q"])
        assert result.exit_code == 2 and "cannot be used as a study database" in result.output, result.output
        assert "move it away" in result.output and len(result.output.strip().splitlines()) == 1
        assert (folder / "study.db").read_bytes() == junk and sorted(p.name for p in folder.iterdir()) == ["study.db"]
        with TrialPool("inline", 1) as pool, pytest.raises(DarcError, match="cannot be used as a study database"):
            run_tuning(load_tune_spec(spec), folder, pool, resume=True)
        assert pool.cache == {}  # refused before the defaults are measured: not one run


def test_a_locked_database_is_refused_naming_the_lock(tuned: tuple[Path, Path], tmp_path: Path) -> None:
    """Another process holding study.db's write lock: one line naming the lock and what to do, exit 2; nothing lost."""
    spec, out = tuned
    before = _states(out)
    hold = sqlite3.connect(out / "study.db", isolation_level=None)
    hold.execute("BEGIN EXCLUSIVE")
    try:
        result = runner.invoke(app, ["tune", "run", str(spec), "--out", str(out), "--resume", "--backend",
                                     "inline", "-q"])
    finally:
        hold.execute("ROLLBACK")
        hold.close()
    assert result.exit_code == 2 and "is locked by another process" in result.output, result.output
    assert "wait for the other darc tune" in result.output and len(result.output.strip().splitlines()) == 1
    assert _states(out) == before


@pytest.mark.process
def test_a_killed_worker_loses_its_trial_not_the_study(tmp_path: Path) -> None:
    """SIGKILL of a process worker mid-study: its trial (if one was in flight) is FAIL with the reason and asked again;
    the study still reaches its trials."""
    spec = load_tune_spec(write_spec(tmp_path, TINY.replace("trials = 4", "trials = 6")
                                     .replace("duration = 0.3", "duration = 1.0")))
    folder = tmp_path / "out"
    killed: list[int] = []
    started = threading.Event()

    def kill_one(pool: TrialPool) -> None:
        started.wait(120)
        while not killed and started.is_set():
            busy = [p for p in pool.procs if p.task is not None and p.process.is_alive()]
            if busy:
                killed.append(busy[0].process.pid)
                os.kill(busy[0].process.pid, signal.SIGKILL)
            time.sleep(0.005)

    with TrialPool("process", 2) as pool:
        killer = threading.Thread(target=kill_one, args=(pool,), daemon=True)
        killer.start()
        result = run_tuning(spec, folder, pool, on_progress=lambda p: started.set() if p.done >= 1 else None)
        started.clear()
        killer.join(5)
    assert killed, "no worker was killed"
    trials = _states(folder)["pd@ur5"]
    assert sum(s == "COMPLETE" for _, s, _ in trials) == 6 and result.trials == 6
    lost = [r for _, s, r in trials if s == "FAIL"]
    assert all(r.startswith("not run: worker process died (killed by signal 9") for r in lost), lost


def _children(pid: int) -> list[int]:
    path = Path(f"/proc/{pid}/task/{pid}/children")
    return [int(c) for c in path.read_text().split()] if path.exists() else []


@pytest.mark.process
@pytest.mark.skipif(not Path("/proc/self/task").exists(), reason="needs Linux /proc to find the workers")
def test_sigterm_keeps_every_told_trial_stops_the_workers_and_resume_finishes(tmp_path: Path) -> None:
    """SIGTERM mid-study: exit 143 with one line saying what is kept, no worker left behind, only the batch in
    flight (the one told and the one ahead) not told; --resume reaches the trials with the told ones unchanged."""
    spec = write_spec(tmp_path, TINY.replace("trials = 4", "trials = 40"))
    out = tmp_path / "out"
    args = [sys.executable, "-m", "darc_cli", "tune", str(spec), "--out", str(out), "--workers", "2", "-q"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    told = 0
    while time.monotonic() < deadline and proc.poll() is None and told < 3:
        time.sleep(0.5)
        if (out / "study.db").exists():
            try:
                told = sum(s == "COMPLETE" for _, s, _ in _states(out).get("pd@ur5", []))
            except Exception:  # the study is being created
                told = 0
    if proc.poll() is not None:
        _, stderr = proc.communicate()
        raise AssertionError(f"the study ended (exit {proc.returncode}) before 3 trials were told: {stderr}")
    assert told >= 3, "the study did not get going"
    workers = _children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143, stderr
    assert stderr.strip().splitlines() == [stderr.strip().splitlines()[0]]
    assert stderr.startswith("terminated by SIGTERM: the finished trials are kept in") and "--resume" in stderr
    time.sleep(1)
    assert not [w for w in workers if Path(f"/proc/{w}").exists()
                and "zombie" not in Path(f"/proc/{w}/status").read_text().lower()], "a worker outlived the study"
    stopped = _states(out)["pd@ur5"]
    first = [t for t in stopped if t[1] == "COMPLETE"]
    # the batches in flight, the one being told and the one ahead (FAIL, or RUNNING if the stop cut a write short)
    assert len(stopped) - len(first) <= 2 * (1 + AHEAD)
    result = runner.invoke(app, ["tune", str(spec), "--out", str(out), "--resume", "--workers", "2", "-q"])
    assert result.exit_code == 0, result.output
    trials = _states(out)["pd@ur5"]
    assert sum(s == "COMPLETE" for _, s, _ in trials) == 40 and "RUNNING" not in {s for _, s, _ in trials}
    assert [t for t in trials if t[0] <= first[-1][0] and t[1] == "COMPLETE"] == first
    assert len(pq.read_table(out / "trials.parquet")) == len(trials)


@pytest.mark.process
def test_ray_actors_kept_across_batches_serve_a_smaller_last_batch(tmp_path: Path) -> None:
    """Ray actors kept across batches outnumbering a later batch's runs (3 workers; 4 trials in batches of 3, two
    runs a trial: the last batch has 2) leave the extra ones idle; the study reaches its trials, Ray is shut down."""
    ray = pytest.importorskip("ray")
    assert not ray.is_initialized()
    spec = write_spec(tmp_path, TINY.replace("batch = 2", "batch = 3"))
    out = tmp_path / "out"
    result = runner.invoke(app, ["tune", str(spec), "--out", str(out), "--workers", "3", "--backend", "ray", "-q"])
    assert result.exit_code == 0, result.output
    assert [s for _, s, _ in _states(out)["pd@ur5"]] == ["COMPLETE"] * 4
    assert not ray.is_initialized()


@pytest.mark.process
def test_a_new_study_database_appears_whole_to_a_reader_polling_for_it(tmp_path: Path) -> None:
    """study.db is made under a private name and linked into place with its schema: a reader that opens it
    the moment it exists (a dashboard, a second look) never races the study's own schema creation, and
    no partial file is left behind."""
    spec = write_spec(tmp_path, TINY)
    out = tmp_path / "out"
    args = [sys.executable, "-m", "darc_cli", "tune", str(spec), "--out", str(out), "--backend", "inline", "-q"]
    proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = None
    while proc.poll() is None and seen is None:
        if (out / "study.db").exists():
            with contextlib.closing(sqlite3.connect(f"file:{out / 'study.db'}?mode=ro", uri=True)) as db:
                seen = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        time.sleep(0.001)
    _, stderr = proc.communicate(timeout=240)
    assert proc.returncode == 0, stderr
    assert seen is not None and {"studies", "trials", "version_info"} <= seen, seen
    assert not list(out.glob(".study.db.*"))
