"""A run's life from outside (darc_cli.runs, the writer processes): signals, full disks, dead processes,
broken summaries and stalled writers. Real `darc` subprocesses where signals and exit codes matter;
MCAP files read back with darc's reader and with the `mcap` library."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli import runs
from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.recorders.rerun import RerunRecorder
from darc_cli.runs import read_summary, record_run, run_state
from darc_cli.simulation import prepare
from darc_cli.stops import Stopped
from tests.fs_helpers import tmpfs

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

runner = CliRunner()
ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}


def _default_stop_signals() -> None:
    """In the child: the stop signals at their defaults, whatever the test runner inherited (under ``nohup``
    SIGHUP is ignored, and darc rightly keeps it so)."""
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)


def darc(*args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
    """`darc ARGS` as the console script runs it (python -m darc_cli), output captured, started as from a
    terminal (the stop signals at their defaults)."""
    return subprocess.Popen([sys.executable, "-m", "darc_cli", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env or ENV, preexec_fn=_default_stop_signals)


def only_run(root: Path) -> Path:
    (folder,) = [p for p in root.iterdir() if p.is_dir()]
    return folder


def mcap_library_steps(path: Path) -> tuple[int, bool]:
    """/joint_state messages counted by the mcap library (not darc), and whether the file has its summary."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        count = sum(1 for _ in reader.iter_messages(topics=["/joint_state"]))
    return count, summary is not None and summary.statistics is not None


def rrd_verifies(path: Path) -> bool:
    check = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)], capture_output=True,
                           text=True, timeout=120)
    return check.returncode == 0


def wait_for_chunks(root: Path, size: int = 300_000, timeout: float = 180.0, steps: int = 0) -> None:
    """Until the run's MCAP holds its first chunks (the loop is running); with ``steps``, until a salvage
    of it reads that many (the 3-D scene's mesh chunk comes first and holds none)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        files = [p / "run.mcap" for p in root.iterdir() if (p / "run.mcap").exists()]
        if files and files[0].stat().st_size > size:
            if not steps:
                return
            try:
                if read_mcap(files[0], salvage=True).steps >= steps:
                    return
            except DarcError:  # no chunk of steps yet
                pass
        time.sleep(0.1)
    raise AssertionError("the run did not start")


# --------------------------------------------------------------------------
# signals: Ctrl-C, SIGTERM, SIGHUP finalize the run alike
# --------------------------------------------------------------------------


@pytest.mark.parametrize(("sig", "words"), [(signal.SIGINT, "interrupted"), (signal.SIGTERM, "terminated by SIGTERM"),
                                            (signal.SIGHUP, "terminated by SIGHUP")])
def test_a_stop_signal_mid_run_finalizes_the_folder(tmp_path: Path, sig: int, words: str) -> None:
    """SIGINT, SIGTERM, SIGHUP mid-run: exit 128 + signal, summary incomplete with the reason, and the MCAP
    (darc's reader and the mcap library) holds exactly the steps the summary and the command report."""
    # 600 s (≈ 30 s of loop): still running when the first chunk of steps is readable, however fast the loop
    proc = darc("simulate", "--quiet", "--no-rrd", "--out", str(tmp_path), "--duration", "600", "-s", "payload")
    wait_for_chunks(tmp_path, steps=1000)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 128 + sig, out + err
    assert "Traceback" not in err, err
    folder = only_run(tmp_path)
    summary = json.loads((folder / "summary.json").read_text())
    steps = summary["steps"]
    assert summary["status"] == "incomplete" and 0 < steps < 600000
    assert summary["stop_reason"] == f"{words} at t = {steps * 1e-3:.3f} s"
    how = {signal.SIGINT: "interrupted by Ctrl-C", signal.SIGTERM: "terminated by SIGTERM (kill or timeout)",
           signal.SIGHUP: "terminated by SIGHUP (its terminal closed)"}[sig]
    said = " ".join(out.split())  # the summary is wrapped to COLUMNS (pytest-xdist sets 80): compare the words
    assert f"{how} at t = {steps * 1e-3:.3f} s; the folder holds every step done" in said  # what the command said
    data = read_mcap(folder / "run.mcap")
    assert data.complete and data.steps == steps and data.stop_reason == summary["stop_reason"]
    assert mcap_library_steps(folder / "run.mcap") == (steps, True)
    assert summary["files"] == ["config.toml", "summary.json", "run.mcap"]
    assert not (folder / ".summary.reserve").exists() and not (folder / "summary.tmp").exists()


def test_signals_during_start_up_never_leave_a_running_folder(tmp_path: Path) -> None:
    """SIGTERM at several moments of start-up: exit 143, one line, no traceback; either no folder at all or
    a finalized one (incomplete, with the reason), never one that says `running`."""
    for delay in (0.2, 1.0, 2.5, 4.0):
        root = tmp_path / f"after-{delay}"
        proc = darc("simulate", "--quiet", "--no-rrd", "--out", str(root), "--duration", "2")
        time.sleep(delay)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=120)
        assert "Traceback" not in err, err
        # 0: done before the signal came; -15: Python was still starting, or already shutting down
        assert proc.returncode in (0, 143, -signal.SIGTERM), out + err
        if proc.returncode == 143:  # one line: on stderr, or (the signal came mid-run) the finalized run's status
            lines = err.strip().splitlines()
            assert lines == ["terminated by SIGTERM"] or (not lines and "terminated by SIGTERM (kill" in out), err
        for folder in root.iterdir() if root.exists() else ():
            summary = read_summary(folder / "summary.json")  # (complete: the signal came while it printed)
            assert summary["status"] == "complete" or summary["stop_reason"].startswith("terminated by SIGTERM")
            assert run_state(summary, folder / "summary.json") != "running"
            assert not (folder / ".summary.reserve").exists()


def test_a_signal_while_the_folder_is_made_is_raised_once_it_is_finalized(tmp_path: Path,
                                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """SIGTERM while config.toml and summary.json are written: held until they are, then the run stops before
    its first step (no recorder started) with a finalized folder."""
    versions = runs.versions

    def terminated_meanwhile() -> dict[str, str]:
        signal.raise_signal(signal.SIGTERM)
        return versions()

    monkeypatch.setattr(runs, "versions", terminated_meanwhile)
    before = signal.getsignal(signal.SIGTERM)  # the default, or what a library (Ray) installed earlier
    prep = prepare({"robot": "ur5", "duration": 1.0})
    with pytest.raises(Stopped):
        record_run(prep, [McapRecorder()], root=tmp_path)
    summary = read_summary(only_run(tmp_path) / "summary.json")
    assert summary["status"] == "incomplete" and summary["steps"] == 0
    assert summary["stop_reason"] == "terminated by SIGTERM before the first step"
    assert summary["files"] == ["config.toml", "summary.json"]
    assert signal.getsignal(signal.SIGTERM) is before  # the guard put back what was there


class _TerminatedInFinish:
    """A recorder that receives SIGTERM while the folder is finalized (in its finish)."""

    filename = "rows.txt"

    def start(self, ctx) -> None:  # type: ignore[no-untyped-def]
        self.folder = ctx.folder

    def write(self, trace, start: int, stop: int) -> None:  # type: ignore[no-untyped-def]
        pass

    def finish(self, trace, summary) -> None:  # type: ignore[no-untyped-def]
        signal.raise_signal(signal.SIGTERM)
        (self.folder / self.filename).write_text(str(trace.steps_done))


def test_a_signal_during_the_final_write_is_ignored(tmp_path: Path) -> None:
    """SIGTERM while the files are finalized: ignored, every file is finished and the summary is whole."""
    prep = prepare({"robot": "ur5", "duration": 2.0})
    record = record_run(prep, [_TerminatedInFinish(), McapRecorder()], root=tmp_path)
    assert record.signal is None and record.summary["status"] == "complete"
    summary = read_summary(record.folder / "summary.json")
    assert summary["steps"] == 2000 and summary["files"] == ["config.toml", "summary.json", "rows.txt", "run.mcap"]
    assert (record.folder / "rows.txt").read_text() == "2000" and read_mcap(record.folder / "run.mcap").steps == 2000


STARTUP = """
import builtins, signal, sys
SIG = getattr(signal, sys.argv[1])
real = builtins.__import__
def slow_import(name, *args, **kwargs):
    if name == "typer":  # the signal arrives while the CLI's libraries load
        signal.raise_signal(SIG)
    return real(name, *args, **kwargs)
builtins.__import__ = slow_import
from darc_cli.__main__ import main
sys.argv = ["darc", "--help"]
main()
"""


@pytest.mark.parametrize(("name", "code"), [("SIGINT", 130), ("SIGTERM", 143)])
def test_a_signal_during_start_up_imports_is_one_line(name: str, code: int) -> None:
    """Ctrl-C or SIGTERM while the console script imports the CLI: the usual exit code, one line, no traceback."""
    proc = subprocess.run([sys.executable, "-c", STARTUP, name], capture_output=True, text=True, env=ENV, timeout=60)
    assert proc.returncode == code and "Traceback" not in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and proc.stdout == ""


def test_the_console_script_guards_its_imports() -> None:
    """pyproject's `darc` entry point is the guarded one (its imports inside the try), not darc_cli.cli:main."""
    import tomllib

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts["darc"] == "darc_cli.__main__:main"


# --------------------------------------------------------------------------
# a full disk (a real, small tmpfs: needs root)
# --------------------------------------------------------------------------


@pytest.fixture
def small_disk(tmp_path: Path):  # type: ignore[no-untyped-def]
    """A 2 MB tmpfs mounted under tmp_path."""
    with tmpfs(tmp_path / "disk", "2M") as disk:
        yield disk


@pytest.fixture
def disk(tmp_path: Path):  # type: ignore[no-untyped-def]
    """A 128 MB tmpfs mounted under tmp_path: room for a 60 s run, until something else fills it."""
    with tmpfs(tmp_path / "disk", "128M") as disk:
        yield disk


@pytest.mark.parametrize(("flags", "failing"), [(["--no-rrd"], "run.mcap"), (["--no-mcap"], "run.rrd"),
                                                ([], None)])
def test_a_full_disk_ends_the_run_incomplete_and_says_which_file(disk: Path, flags: list[str],
                                                                 failing: str | None) -> None:
    """A disk that fills up while a streamed run of 60 windows writes (it fitted when the run started):
    exit 2 with one line naming the file and "no space left on device", summary.json written
    (incomplete, the reason, recording_errors), only whole files listed."""
    env = ENV | {"DARC_WRITER_TIMEOUT": "5"}
    proc = darc("simulate", "--quiet", "--out", str(disk), "--duration", "60", "-s", "payload", *flags, env=env)
    started = time.monotonic()

    def written() -> int:  # the meshes (≈ 5 MB) and a few windows' blocks are in its files
        return sum(f.stat().st_size for f in disk.glob("*/run.*"))

    while written() < 7e6 and proc.poll() is None and time.monotonic() - started < 120:
        time.sleep(0.02)
    fill_up(disk / "filler")  # someone else's file takes the rest of the disk
    out, err = proc.communicate(timeout=180)
    assert proc.returncode == 2 and "Traceback" not in err, out + err
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("warning:")]
    assert len(lines) == 1 and "no space left on device" in lines[0].lower(), err
    folder = only_run(disk)
    summary = read_summary(folder / "summary.json")
    errors = summary.get("recording_errors") or {}
    assert summary["status"] == "incomplete" and "no space left on device" in summary["stop_reason"]
    assert str(folder) in summary["stop_reason"]
    # the stop names the first write that failed: a recorder's file, or the metrics' scratch file beside them
    # (then the recorders may still have finished whole files: listed, and readable below)
    scratch = "metrics' unnamed scratch file" in summary["stop_reason"]
    assert errors or scratch
    assert all("no space left on device" in text for text in errors.values())
    if failing is not None:
        assert failing in lines[0] or scratch
        if not scratch:
            assert failing in errors and failing in summary["stop_reason"]
    assert set(errors) <= {"run.mcap", "run.rrd"}
    assert not set(errors) & set(summary["files"])  # a file cut short is not listed as a file of the run
    assert {"config.toml", "summary.json"} <= set(summary["files"])
    assert not (folder / "summary.tmp").exists() and not (folder / ".summary.reserve").exists()
    if "run.mcap" in errors:  # what was written before the disk filled can still be read
        data = read_mcap(folder / "run.mcap", salvage=True)
        assert not data.complete
    if "run.mcap" in summary["files"]:  # listed: whole, every step the summary counts
        assert read_mcap(folder / "run.mcap").steps == summary["steps"]
    if "run.rrd" in summary["files"]:
        check = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(folder / "run.rrd")],
                               capture_output=True, text=True, timeout=120)
        assert check.returncode == 0, check.stdout + check.stderr


def fill_up(filler: Path) -> None:
    """Write zeros to ``filler`` until its disk is full (down to the last byte)."""
    fd = os.open(filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
    try:
        for size in (1 << 16, 512, 1):
            try:
                while True:
                    os.write(fd, bytes(size))
            except OSError:
                pass
    finally:
        os.close(fd)


def test_a_summary_that_does_not_fit_leaves_the_old_one_whole(small_disk: Path) -> None:
    """summary.json is written beside and renamed over: on a full disk the old file stays byte for byte,
    no temporary file is left; with the spare room a run keeps, the new one is written."""
    folder = small_disk / "run"
    folder.mkdir()
    path = folder / "summary.json"
    runs.write_json(path, {"status": "running", "note": "old"})
    before = path.read_bytes()
    filler = small_disk / "filler"
    fill_up(filler)
    with pytest.raises(OSError):
        runs.write_json(path, {"status": "complete", "text": "x" * 100_000})
    assert path.read_bytes() == before and sorted(p.name for p in folder.iterdir()) == ["summary.json"]
    filler.unlink()
    runs.keep_reserve(folder)
    fill_up(filler)  # full again, the reserve kept
    runs.write_json(path, {"status": "complete", "text": "y" * 20_000})
    assert json.loads(path.read_text())["status"] == "complete"
    assert sorted(p.name for p in folder.iterdir()) == ["summary.json"]


# --------------------------------------------------------------------------
# a process that died: not `running` forever
# --------------------------------------------------------------------------

KILLED = """
import sys
from pathlib import Path
from darc_cli.simulation import prepare
from darc_cli.runs import record_run
from darc_cli.recorders.mcap import McapRecorder
prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 300.0})
mcap = McapRecorder()
print("writer", mcap.worker.proc.pid, flush=True)
report = lambda done, total: print(done, flush=True)
record_run(prep, [mcap], root=Path(sys.argv[1]), progress=report)
"""


def killed_run(root: Path, *, writer_too: bool) -> Path:
    """A 300 s recorded run (still running, however fast the loop) SIGKILLed once 2 s are simulated (with its
    MCAP writer: a power loss); its folder."""
    proc = subprocess.Popen([sys.executable, "-c", KILLED, str(root)], stdout=subprocess.PIPE, text=True, env=ENV)
    assert proc.stdout is not None
    writer = int(proc.stdout.readline().split()[1])
    for line in proc.stdout:
        if int(line) >= 2000:
            break
    wait_for_chunks(root, steps=1000)  # the writer has written its first chunk of steps
    if writer_too:
        os.kill(writer, signal.SIGKILL)
    proc.kill()
    proc.wait(timeout=60)
    folder = only_run(root)
    deadline = time.monotonic() + 60
    while not writer_too and time.monotonic() < deadline:  # the writer finalizes the MCAP on its own
        try:
            read_mcap(folder / "run.mcap")
            break
        except Exception:
            time.sleep(0.2)
    return folder


@pytest.mark.parametrize("writer_too", [False, True], ids=["simulation-killed", "power-loss"])
def test_a_killed_run_is_died_not_running(tmp_path: Path, writer_too: bool) -> None:
    """SIGKILL: summary.json still says running, but `runs` shows `died` (and filters on it), replay and
    compare read what the MCAP holds and say how far it got."""
    folder = killed_run(tmp_path, writer_too=writer_too)
    stored = json.loads((folder / "summary.json").read_text())
    assert stored["status"] == "running" and stored["process"]["host"] == socket.gethostname()
    listed = runner.invoke(app, ["runs", "--root", str(tmp_path)], terminal_width=250)
    assert listed.exit_code == 0 and "died" in listed.output and "running" not in listed.output
    died = runner.invoke(app, ["runs", "--root", str(tmp_path), "--status", "died"], terminal_width=250)
    assert folder.name in died.output
    running = runner.invoke(app, ["runs", "--root", str(tmp_path), "--status", "running"], terminal_width=250)
    assert folder.name not in running.output
    data = read_mcap(folder / "run.mcap", salvage=True)
    assert data.complete is (not writer_too) and data.steps >= 1000
    replay = runner.invoke(app, ["replay", str(folder), "--rrd", str(tmp_path / "replay.rrd")], terminal_width=250)
    assert replay.exit_code == 0, replay.output
    assert f"died at t ≈ {data.arrays['t'][-1]:.3f} s" in replay.output
    assert f"read {data.steps} steps" in replay.output
    compare = runner.invoke(app, ["compare", str(folder), str(folder), "--json"], terminal_width=250)
    assert compare.exit_code == 0 and "died at t" in json.loads(compare.output)["warnings"][0]


def test_a_run_still_running_is_refused_until_salvaged(tmp_path: Path) -> None:
    """replay of a run whose process is alive and writing: one line saying it is still running; --salvage
    reads what it wrote so far."""
    # 600 s (≈ 15 s of loop): still running while the salvage polls and both replays run, however far the
    # writer (kept off the loop's core) lags behind the loop
    still = KILLED.replace('"duration": 300.0', '"duration": 600.0')
    proc = subprocess.Popen([sys.executable, "-c", still, str(tmp_path)], stdout=subprocess.DEVNULL, text=True,
                            env=ENV)
    try:
        wait_for_chunks(tmp_path, steps=1000)
        folder = only_run(tmp_path)
        rrd = str(tmp_path / "replay.rrd")
        one_line_error(runner.invoke(app, ["replay", str(folder), "--rrd", rrd]), "is still running",
                       f"process {proc.pid}")
        assert [r["status"] for r in runs.list_runs(tmp_path)] == ["running"]
        salvaged = runner.invoke(app, ["replay", str(folder), "--rrd", rrd, "--salvage"], terminal_width=250)
        assert salvaged.exit_code == 0, salvaged.output
    finally:
        proc.kill()
        proc.wait()


def test_running_means_this_very_process_on_this_host(tmp_path: Path) -> None:
    """`running` only while the pid lives with the start time recorded; another host: a fresh heartbeat."""
    path = tmp_path / "summary.json"
    path.write_text("{}")
    me = runs.process_identity()
    assert run_state({"status": "running", "process": me}, path) == "running"
    reused = me | {"started": "another-boot:1"}  # the same pid, another process
    assert run_state({"status": "running", "process": reused}, path) == "died"
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    assert run_state({"status": "running", "process": me | {"pid": gone.pid}}, path) == "died"
    elsewhere = {"pid": 1, "host": socket.gethostname() + "-other", "started": None}
    assert run_state({"status": "running", "process": elsewhere}, path) == "running"  # heartbeat just now
    stale = time.time() - runs.HEARTBEAT_STALE_S - 10
    os.utime(path, (stale, stale))
    assert run_state({"status": "running", "process": elsewhere}, path) == "died"
    assert run_state({"status": "complete"}, path) == "complete"


# --------------------------------------------------------------------------
# summary.json that is not a summary
# --------------------------------------------------------------------------

BROKEN = {
    "null": b"null",
    "list": b"[1, 2]",
    "number": b"3",
    "not-utf8": b'{"status": "complete", "robot": "\xff\xfe"}',
    "truncated": None,  # the real summary cut in half
    "missing-keys": b'{"status": "complete"}',
    "bad-metrics": None,  # the real summary with metrics of the wrong type
    "bad-status": None,
}


@pytest.fixture(scope="module")
def broken_runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, dict[str, Path]]:
    """One real short run, and copies of its folder whose summary.json is each member of BROKEN."""
    root = tmp_path_factory.mktemp("logs")
    result = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(root), "--duration", "0.5"])
    assert result.exit_code == 0, result.output
    good = only_run(root)
    text = (good / "summary.json").read_bytes()
    real = json.loads(text)
    contents = BROKEN | {"truncated": text[: len(text) // 2],
                         "bad-metrics": json.dumps(real | {"metrics": {"position_rms_mm": "small"}}).encode(),
                         "bad-status": json.dumps(real | {"status": 7}).encode()}
    bad = {}
    for name, data in contents.items():
        folder = root / f"zz-{name}"
        shutil.copytree(good, folder)
        (folder / "summary.json").write_bytes(data)
        bad[name] = folder
    return root, good, bad


def test_runs_lists_broken_summaries_as_unreadable(broken_runs: tuple[Path, Path, dict[str, Path]]) -> None:
    """`darc runs` lists every folder: the good one with its status, each broken one as unreadable."""
    root, good, bad = broken_runs
    rows = {r["run_id"]: r for r in runs.list_runs(root)}
    assert rows[good.name]["status"] == "complete"
    assert all(rows[f.name]["status"] == "unreadable" and "summary.json" in rows[f.name]["problem"]
               for f in bad.values())
    listed = runner.invoke(app, ["runs", "--root", str(root)], terminal_width=250)
    assert listed.exit_code == 0 and "Traceback" not in listed.output
    assert listed.output.count("unreadable") >= len(bad) and good.name in listed.output
    only = runner.invoke(app, ["runs", "--root", str(root), "--status", "unreadable"], terminal_width=250)
    assert good.name not in only.output


@pytest.mark.parametrize("name", sorted(BROKEN))
def test_replay_and_compare_of_a_broken_summary_are_one_line(broken_runs: tuple[Path, Path, dict[str, Path]],
                                                              name: str, tmp_path: Path) -> None:
    """replay and compare of a folder whose summary.json is broken: exit 2, one line naming the file."""
    _, good, bad = broken_runs
    needle = str(bad[name] / "summary.json")
    one_line_error(runner.invoke(app, ["replay", str(bad[name]), "--rrd", str(tmp_path / "r.rrd")]), needle)
    one_line_error(runner.invoke(app, ["compare", str(good), str(bad[name])]), needle)


# --------------------------------------------------------------------------
# a writer that stalls
# --------------------------------------------------------------------------


@pytest.mark.parametrize("stalled", ["run.mcap", "run.rrd"])
def test_a_stopped_writer_is_abandoned_and_its_file_rebuilt(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                            stalled: str) -> None:
    """SIGSTOP of a writer process mid-run: the run completes in bounded time, the writer is killed, its file
    is rebuilt here (both files verify) and summary.json's recording_notes says what happened."""
    monkeypatch.setenv("DARC_WRITER_TIMEOUT", "1.5")
    recorders = [McapRecorder(), RerunRecorder()]
    target = next(r for r in recorders if r.filename == stalled)
    worker = target.worker
    assert worker is not None
    pid = worker.proc.pid
    stopped = []

    def stop_it(done: int, total: int) -> None:
        if done >= 2000 and worker.is_ready and not stopped:  # once it writes (not while it imports Rerun)
            os.kill(pid, signal.SIGSTOP)
            stopped.append(done)

    # longer than a writer's 16 slots of 1000 steps: the loop must wait on the stopped writer mid-run
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 30.0})
    started = time.monotonic()
    with pytest.warns(UserWarning, match="no progress"):
        record = record_run(prep, recorders, root=tmp_path, progress=stop_it)
    assert time.monotonic() - started < 120 and stopped
    assert record.summary["status"] == "complete" and record.summary["steps"] == 30000
    assert re.search(r"no progress for [\d.]+ s\); it was killed; the file was rebuilt",
                     record.summary["recording_notes"][stalled])
    assert set(record.summary["recording_notes"]) == {stalled}
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # killed and reaped
    assert read_mcap(record.folder / "run.mcap").steps == 30000
    assert mcap_library_steps(record.folder / "run.mcap") == (30000, True)
    assert rrd_verifies(record.folder / "run.rrd")


STALLED = """
import os, sys
from pathlib import Path
from darc_cli.simulation import prepare
from darc_cli.runs import record_run
from darc_cli.recorders.mcap import McapRecorder
prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 60.0})
mcap = McapRecorder()
print("writer", mcap.worker.proc.pid, flush=True)
record_run(prep, [mcap], root=Path(sys.argv[1]), progress=lambda done, total: print(done, flush=True))
"""


def test_ctrl_c_while_a_writer_is_stopped_ends_the_run_promptly(tmp_path: Path) -> None:
    """The loop waits for a free slot of a stopped writer (timeout 120 s): Ctrl-C ends the run within
    seconds, with a valid MCAP holding the steps the summary says."""
    proc = subprocess.Popen([sys.executable, "-c", STALLED, str(tmp_path)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=ENV | {"DARC_WRITER_TIMEOUT": "120"})
    assert proc.stdout is not None
    writer = int(proc.stdout.readline().split()[1])
    for line in proc.stdout:
        if int(line) >= 2000:
            os.kill(writer, signal.SIGSTOP)
            break
    last = time.monotonic()
    os.set_blocking(proc.stdout.fileno(), False)
    while time.monotonic() - last < 3:  # the loop blocks once every slot is taken
        if proc.stdout.readline():
            last = time.monotonic()
        time.sleep(0.05)
    started = time.monotonic()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert time.monotonic() - started < 40, "Ctrl-C did not end the wait on the stopped writer"
    assert "Traceback" not in err or "KeyboardInterrupt" not in err
    summary = read_summary(only_run(tmp_path) / "summary.json")
    assert summary["status"] == "incomplete" and summary["stop_reason"].startswith("interrupted at")
    assert "it was killed" in summary["recording_notes"]["run.mcap"]
    data = read_mcap(only_run(tmp_path) / "run.mcap")
    assert data.complete and data.steps == summary["steps"] >= 2000


_STOP_IN_A_CACHE_WRITE = """
import os, signal, sys
from darc_cli.reference import ReferenceStream
from darc_cli.__main__ import main

save = ReferenceStream.save

def stopped_mid_save(self, b, block):  # SIGTERM arrives while a block of the streamed reference is written
    if b == 3:
        os.kill(os.getpid(), signal.SIGTERM)
    save(self, b, block)
    print(f"saved block {b}", flush=True)

ReferenceStream.save = stopped_mid_save
sys.argv = ["darc", *sys.argv[1:]]
main()
"""


@pytest.mark.process
def test_a_stop_while_the_reference_writes_a_block_lets_the_write_finish(tmp_path: Path) -> None:
    """A stop signal that comes while the loop's inputs are fetched (a streamed reference block computed and
    written to the disk cache) is held until the fetch is done: the block is cached whole, no temporary file is
    left, and the run stops as for any SIGTERM (exit 143, its folder finalized, no traceback)."""
    cache = tmp_path / "cache"
    proc = subprocess.Popen([sys.executable, "-c", _STOP_IN_A_CACHE_WRITE, "simulate", "--quiet", "--no-rrd",
                             "--out", str(tmp_path / "logs"), "--duration", "600", "-s", "payload"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=ENV | {"DARC_CACHE_DIR": str(cache)}, preexec_fn=_default_stop_signals)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 143 and "Traceback" not in err, out + err
    assert "saved block 3" in out
    assert not list(cache.rglob("*.tmp.npz"))
    summary = json.loads((only_run(tmp_path / "logs") / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["stop_reason"].startswith("terminated by SIGTERM at t = ")
