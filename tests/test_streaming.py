"""Streamed runs: a bounded trace window, the recorders as the store, metrics online.

A streamed run (``simulate(keep_trace=False)``, ``record_run``) must give the same bits as the
run that keeps its whole trace: metrics, stop reason, final state, MCAP messages; its trace
buffers must not grow with the duration; a run whose files would not fit on the disk is refused
before anything is created; a stopped long run keeps everything recorded so far.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from test_cli_robots import one_line_error
from typer.testing import CliRunner

import darc_cli.reference
from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.loop import Trace, run_loop
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.recorders.rerun import RerunRecorder
from darc_cli.runs import check_disk_space, estimate_folder_bytes, record_run
from darc_cli.simulation import Prepared, kept_trace_bytes, prepare, simulate
from darc_cli.window import InputWindow

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

ROOT = Path(__file__).resolve().parents[1]
#: scenarios whose runs differ in what the loop fills in bulk: ideal sensing or not, delay/lag, payload
#: pick and place, disturbance, unmodelled plant terms, identification's noisy sensing
SCENARIOS = ("nominal", "payload-change", "disturbance", "unmodelled", "identification-noisy", "convergence")


def _messages(path: Path) -> list[tuple[str, int, int, bytes]]:
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.sequence, m.data) for _, c, m in make_reader(f).iter_messages(
            log_time_order=False)]


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_a_streamed_run_equals_the_kept_run_bit_for_bit(scenario: str) -> None:
    """Metrics to the last bit, stop reason, steps and final state: the same with a window of 1000 rows."""
    prep = prepare({"scenario": scenario, "duration": 2.5})
    kept = simulate(prep)
    streamed = simulate(prep, keep_trace=False)
    assert streamed.metrics == kept.metrics
    assert (streamed.stop_reason, streamed.steps_done) == (kept.stop_reason, kept.steps_done) == ("completed", 2500)
    np.testing.assert_array_equal(streamed.q_final, kept.q_final)
    np.testing.assert_array_equal(streamed.v_final, kept.v_final)
    np.testing.assert_array_equal(streamed.theta_hat_final, kept.trace.theta_hat[-1])


@pytest.mark.parametrize("window", [1, 7, 333, 1001])
def test_any_window_size_gives_the_same_metrics(window: int) -> None:
    """Windows of 1, 7, 333 and 1001 rows (not dividing the run) give the kept run's metrics exactly."""
    prep = prepare({"scenario": "payload-change", "duration": 1.2, "plant": {"payload": {"pick_time": 0.3,
                                                                                          "place_time": 0.9}}})
    assert simulate(prep, keep_trace=False, window=window).metrics == simulate(prep).metrics


def test_a_diverged_streamed_run_stops_where_the_kept_one_does() -> None:
    """Divergence in the third window: same stop reason, steps and metrics as the kept run."""
    prep = prepare({"scenario": "payload", "duration": 4.0, "stop": {"max_position_error": 2e-6}})
    kept, streamed = simulate(prep), simulate(prep, keep_trace=False)
    assert kept.stop_reason.startswith("diverged")
    assert (streamed.stop_reason, streamed.steps_done, streamed.metrics) == (kept.stop_reason, kept.steps_done,
                                                                            kept.metrics)


def test_a_reference_infeasible_part_way_stops_the_run_and_keeps_every_step() -> None:
    """The inputs raise a DarcError at step 2000 (a streamed reference found infeasible there): the run stops
    with ``reference infeasible: …`` and keeps the 2000 steps before, handed to the observer."""
    prep = prepare({"scenario": "payload", "duration": 3.0})
    cfg = prep.config

    def inputs(k0: int, k1: int) -> InputWindow:
        if k1 > 2000:
            raise DarcError("the path leaves the workspace at t = 2.000 s", "shrink the path")
        return prep.inputs(k0, k1)

    seen: list[int] = []
    prep.reset()
    trace = run_loop(prep.controller, prep.plant, cfg.steps(), cfg.rate, inputs,
                     max_position_error=cfg.stop.max_position_error, max_rotation_error=cfg.stop.max_rotation_error,
                     observer=lambda tr, done: seen.append(done), window=1000)
    assert trace.stop_reason == "reference infeasible: the path leaves the workspace at t = 2.000 s; shrink the path"
    assert trace.steps_done == 2000 and seen[-1] == 2000 and trace.rows == 0
    kept = simulate(prep)
    np.testing.assert_array_equal(trace.theta_hat[-1], kept.trace.theta_hat[1999])  # the window before is whole


def test_an_observers_own_darc_error_is_raised_not_taken_for_the_reference() -> None:
    """A DarcError from an observer (a recorder) propagates; only the inputs' DarcError is a stated stop."""
    prep = prepare({"scenario": "payload", "duration": 2.0})

    def observer(trace: Trace, done: int) -> None:
        if done == 1000:
            raise DarcError("the viewer went away", "run without --live")

    with pytest.raises(DarcError, match="the viewer went away"):
        simulate(prep, keep_trace=False, observer=observer)


def test_the_trace_window_does_not_grow_with_duration() -> None:
    """The trace a streamed run holds is the same size for 2 s and 20 s (1000 rows, ≈ 1 MB), while the kept
    trace and the stated memory need grow with the run."""
    sizes: dict[float, set[int]] = {}
    for duration in (2.0, 20.0):
        prep = prepare({"scenario": "nominal", "duration": duration})
        held: set[int] = set()

        def observer(trace: Trace, done: int, held: set[int] = held) -> None:
            held.add(sum(getattr(trace, name).nbytes for name in trace.arrays()) + trace.control.nbytes)

        result = simulate(prep, keep_trace=False, observer=observer)
        assert result.completed
        sizes[duration] = held
    assert sizes[2.0] == sizes[20.0] and len(sizes[2.0]) == 1
    assert next(iter(sizes[2.0])) < 2**21  # ≈ 1 KB per row, 1000 rows
    short, long = (kept_trace_bytes(prepare({"duration": d}).config) for d in (2.0, 20.0))
    assert long > 9 * short


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Prepared, object, object]:
    """One 3.5 s payload-change run recorded twice (MCAP + Rerun): streamed, and with its trace kept."""
    prep = prepare({"scenario": "payload-change", "duration": 3.5, "plant": {"payload": {"pick_time": 1.2,
                                                                                          "place_time": 2.6}}})
    streamed = record_run(prep, [McapRecorder(), RerunRecorder()], root=tmp_path_factory.mktemp("streamed"))
    kept = record_run(prep, [McapRecorder(), RerunRecorder()], root=tmp_path_factory.mktemp("kept"), keep_trace=True)
    return prep, streamed, kept


def test_a_recorded_streamed_run_writes_the_kept_runs_mcap_messages(recorded) -> None:  # type: ignore[no-untyped-def]
    """Every MCAP message (topic, time, sequence, bytes) and the summary's metrics are the same streamed or kept."""
    _, streamed, kept = recorded
    assert _messages(streamed.folder / "run.mcap") == _messages(kept.folder / "run.mcap")
    assert streamed.summary["metrics"] == kept.summary["metrics"]
    assert (streamed.summary["status"], streamed.summary["steps"]) == ("complete", 3500)
    size = sum(f.stat().st_size for f in streamed.folder.iterdir())
    need = estimate_folder_bytes(streamed.result.config, [McapRecorder(process=False), RerunRecorder(process=False)])
    assert size < need < 2.5 * size  # the disk check's estimate: an upper bound, not a wild one


def test_arrays_of_a_recorded_run_are_read_back_from_its_mcap(recorded) -> None:  # type: ignore[no-untyped-def]
    """``record_run(...).result.arrays()`` reads run.mcap and equals the kept trace's arrays bit for bit;
    the streamed result's trace and reference say how to get them, in one line."""
    _, streamed, kept = recorded
    back, whole = streamed.result.arrays(), kept.result.trace.arrays()
    assert set(back) == set(whole)
    for name, values in whole.items():
        np.testing.assert_array_equal(back[name], values, err_msg=name)
    for what in ("trace", "desired"):
        with pytest.raises(DarcError, match="keep_trace=True") as err:
            getattr(streamed.result, what)
        assert "\n" not in str(err.value)
    with pytest.raises(DarcError, match="keep_trace=True"):
        simulate({"duration": 0.1}, keep_trace=False).arrays()


def test_a_kept_trace_too_big_for_memory_is_refused_naming_its_size(monkeypatch: pytest.MonkeyPatch) -> None:
    """keep_trace=True checks the memory the whole trace needs before the run and names it in MB."""
    prep = prepare({"duration": 2.0})
    real = os.sysconf
    monkeypatch.setattr(os, "sysconf", lambda name: 1000 if name == "SC_PHYS_PAGES" else real(name))
    with pytest.raises(DarcError, match=r"needs ≈ [\d,]+ MB, more than half") as err:
        simulate(prep)
    assert "keep_trace=False" in str(err.value)
    assert simulate(prep, keep_trace=False).completed  # streamed: nothing is held whole


Usage = namedtuple("Usage", "total used free")


def test_a_run_too_big_for_the_disk_is_refused_before_anything_is_created(tmp_path: Path,
                                                                           monkeypatch: pytest.MonkeyPatch) -> None:
    """The recorders' bytes per second times the duration against the free space (shutil.disk_usage,
    monkeypatched in-process to a 50 MB disk): one line naming both numbers and the fix, no folder."""
    prep = prepare({"duration": 60.0})
    recorders = [McapRecorder(process=False), RerunRecorder(process=False)]
    need = estimate_folder_bytes(prep.config, recorders)
    assert 40e6 < need < 120e6  # ≈ 0.7 MB/s of MCAP and 0.2 MB/s of Rerun at 1 kHz, and the meshes
    monkeypatch.setattr(shutil, "disk_usage", lambda path: Usage(10**9, 10**9 - 50 * 2**20, 50 * 2**20))
    root = tmp_path / "logs"
    with pytest.raises(DarcError) as err:
        record_run(prep, recorders, root=root)
    text = str(err.value)
    assert f"≈ {need / 2**20:.0f} MB" in text and "50 MB free" in text and "--no-rrd" in text, text
    assert not root.exists()
    check_disk_space(prepare({"duration": 10.0}).config, recorders, root)  # 10 s fits in 50 MB
    for rec in recorders:
        rec.finish(Trace.allocate(0, 0), {})


def test_the_cli_refuses_a_run_longer_than_the_disk_holds(tmp_path: Path) -> None:
    """`darc simulate --duration 1e7` (≈ 10¹⁰ steps, terabytes of files): refused by the disk check, exit 2."""
    result = CliRunner().invoke(app, ["simulate", "--duration", "1e7", "--out", str(tmp_path / "logs"), "-q"])
    one_line_error(result, "for its files (run.mcap, run.rrd)", "free", "--no-rrd")
    assert not (tmp_path / "logs").exists()


def _wait_for(predicate, timeout: float) -> bool:  # type: ignore[no-untyped-def]
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


def test_sigint_in_a_streamed_run_of_many_windows_keeps_every_recorded_step(tmp_path: Path) -> None:
    """SIGINT after several windows of a long streamed run: exit 130, the folder says incomplete, and
    run.mcap holds every step done, as summary.json counts them."""
    out = tmp_path / "logs"
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    # 600 s: still running after several windows, however fast the loop (it is stopped long before)
    proc = subprocess.Popen([sys.executable, "-m", "darc_cli", "simulate", "--duration", "600", "--no-rrd",
                             "--trajectory", "circle", "--out", str(out)], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        mcaps = lambda: list(out.glob("*/run.mcap"))  # noqa: E731
        # the meshes (≈ 5 MB), then ≈ 0.7 MB per simulated second: several 1 s windows are done
        assert _wait_for(lambda: bool(mcaps()) and mcaps()[0].stat().st_size > 9e6, 120), proc.stderr
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, proc.stderr.read() if proc.stderr else ""
    folder = next(out.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["stop_reason"].startswith("interrupted at t = ")
    assert summary["steps"] > 5000 and summary["metrics"]["steps"] == summary["steps"]
    run = read_mcap(folder / "run.mcap")
    assert run.complete and run.steps == summary["steps"] and run.stop_reason == summary["stop_reason"]


@pytest.mark.skipif(not hasattr(darc_cli.reference, "ReferenceStream"),
                    reason="a 2 h reference is computed whole until the streamed reference (S1) is merged")
def test_a_two_hour_run_is_accepted_and_stops_cleanly_on_sigint(tmp_path: Path) -> None:
    """`darc simulate --duration 7200` passes every check and runs; SIGINT leaves a valid incomplete folder."""
    out = tmp_path / "logs"
    env = os.environ | {"PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, "-m", "darc_cli", "simulate", "--duration", "7200", "--out", str(out)],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        mcaps = lambda: list(out.glob("*/run.mcap"))  # noqa: E731
        assert _wait_for(lambda: bool(mcaps()) and mcaps()[0].stat().st_size > 8e6, 120), proc.stderr
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130
    folder = next(out.iterdir())
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "incomplete" and 0 < summary["steps"] < 7_200_000
    assert read_mcap(folder / "run.mcap").steps == summary["steps"]


def test_a_killed_mcap_writer_in_a_streamed_run_still_gives_every_message(tmp_path: Path) -> None:
    """SIGKILL of the MCAP writer process after 2 of 5 windows: the file is completed in this process from the
    chunks the writer had written and the blocks it had not, and holds the undisturbed run's messages."""
    config = {"scenario": "payload", "duration": 5.0}
    reference = record_run(prepare(config), [McapRecorder()], root=tmp_path / "whole")
    recorder = McapRecorder()
    killed: list[int] = []

    def kill_it(done: int, total: int) -> None:
        if done >= 2000 and not killed and recorder.worker is not None:
            recorder.worker.proc.kill()
            recorder.worker.proc.wait()
            killed.append(done)

    with pytest.warns(UserWarning, match="rewrote run.mcap"):
        record = record_run(prepare(config), [recorder], root=tmp_path / "killed", progress=kill_it)
    assert killed and record.summary["status"] == "complete"
    assert "rebuilt in this process" in record.summary["recording_notes"]["run.mcap"]
    assert _messages(record.folder / "run.mcap") == _messages(reference.folder / "run.mcap")
    assert not list(record.folder.glob(".*recovered"))
