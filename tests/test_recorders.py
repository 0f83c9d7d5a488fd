"""Recordings (docs/design.md §6): run.mcap and run.rrd from a real run, checked with independent readers.

The MCAP is decoded here with the ``mcap`` library and Google's protobuf runtime from
the schemas stored in the file (not with darc's reader); the .rrd with
``rerun.chunk.RrdReader``; both files also go through the ``rerun`` CLI's checkers.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
import warnings
from collections import defaultdict
from pathlib import Path

import numpy as np
import pinocchio as pin
import pyarrow as pa
import pytest
from google.protobuf import descriptor_pb2, message_factory
from mcap.reader import make_reader
from rerun.chunk import RrdReader

from darc_cli.errors import DarcError
from darc_cli.recorders import RunContext
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.recorders.procfs import this_cpu
from darc_cli.recorders.rerun import RerunRecorder, visuals_on_disk, write_rrd
from darc_cli.recorders.rerun_scene import PATH_SEGMENTS, robot_chunks, urdf_joints, write_comparison_rrd
from darc_cli.recorders.rerun_setup import RobotFiles
from darc_cli.recorders.rows import TRACE_FIELDS
from darc_cli.recorders.rundata import quaternions
from darc_cli.recorders.worker import Worker, WorkerError
from darc_cli.robot import load_robot
from darc_cli.runs import record_run
from darc_cli.simulation import prepare

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

DURATION = 2.5
CONFIG = {
    "robot": "ur5",
    "controller": {"kind": "darc"},
    "scenario": "payload",
    "duration": DURATION,
    "plant": {"payload": {"pick_time": 0.5, "place_time": 1.5}},
    "disturbance": {"kind": "step", "wrench": [5.0, 0.0, 0.0, 0.0, 0.0, 0.0], "start": 1.0, "duration": 0.5},
}


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory):
    """One 2.5 s darc run on ur5 with a pick at 0.5 s, a place at 1.5 s and a step wrench, both recorders."""
    prep = prepare(CONFIG)
    record = record_run(prep, [McapRecorder(), RerunRecorder()], root=tmp_path_factory.mktemp("logs"),
                        keep_trace=True)
    assert record.summary["status"] == "complete"
    return prep, record


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("rerun")
    cmd = [exe, *args] if exe else [sys.executable, "-m", "rerun", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)


def decode_mcap(path: Path) -> tuple[dict[str, list], dict[str, list[int]], object]:
    """Every message decoded with protobuf classes built from the file's own schemas."""
    out: dict[str, list] = defaultdict(list)
    times: dict[str, list[int]] = defaultdict(list)
    classes: dict[int, type] = {}
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        for schema, channel, message in reader.iter_messages(log_time_order=True):
            if schema.id not in classes:
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                classes[schema.id] = message_factory.GetMessages(list(fds.file))[schema.name]
            out[channel.topic].append(classes[schema.id].FromString(message.data))
            times[channel.topic].append(message.log_time)
    return out, times, summary


def vec(msgs: list, name: str) -> np.ndarray:
    return np.array([list(getattr(m, name)) for m in msgs])


def xyz(msgs: list, name: str, fields: str = "xyz") -> np.ndarray:
    def get(m):
        obj = m
        for part in name.split("."):
            obj = getattr(obj, part)
        return [getattr(obj, c) for c in fields]

    return np.array([get(m) for m in msgs])


# --------------------------------------------------------------------------
# MCAP
# --------------------------------------------------------------------------


def test_mcap_arrays_equal_trace_with_protobuf_and_mcap_library(run):
    """Every trace array, decoded from run.mcap by the mcap library + protobuf, equals the trace bit for bit."""
    prep, record = run
    tr = record.result.trace
    n = tr.steps_done
    d = prep.desired
    msgs, times, summary = decode_mcap(record.folder / "run.mcap")
    js, ee, ed = msgs["/joint_state"], msgs["/ee/actual"], msgs["/ee/desired"]
    te, ctl, ad, dist = msgs["/tracking_error"], msgs["/control"], msgs["/adaptation"], msgs["/disturbance"]
    assert all(len(msgs[t]) == n for t in ("/joint_state", "/ee/actual", "/tracking_error", "/control"))
    got = {
        "t": np.array([m.t for m in js]), "q": vec(js, "position"), "v": vec(js, "velocity"),
        "tau": vec(js, "effort"), "tau_cmd": vec(js, "effort_command"), "q_meas": vec(js, "position_measured"),
        "v_meas": vec(js, "velocity_measured"), "p": xyz(ee, "pose.position"),
        "R": vec(ee, "rotation_matrix").reshape(n, 3, 3), "e": vec(te, "e"), "e_dot": vec(te, "e_dot"),
        "s": vec(te, "s"), "F": vec(ctl, "F"), "F_a": vec(ctl, "F_a"), "F_s1": vec(ctl, "F_s1"),
        "F_s2": vec(ctl, "F_s2"), "saturated": np.array([m.saturated for m in ctl]),
        "theta_hat": vec(ad, "theta_hat"), "theta_true": vec(ad, "theta_true"),
        "d": np.hstack([xyz(dist, "force"), xyz(dist, "torque")]),
    }  # fmt: skip
    assert set(got) == set(TRACE_FIELDS)
    for name in TRACE_FIELDS:
        np.testing.assert_array_equal(got[name], getattr(tr, name)[:n], err_msg=name)
    np.testing.assert_array_equal(vec(ctl, "tau"), tr.tau[:n])
    np.testing.assert_array_equal(xyz(ed, "pose.position"), d.p_d[:n])
    np.testing.assert_array_equal(vec(ed, "rotation_matrix").reshape(n, 3, 3), d.R_d[:n])
    np.testing.assert_array_equal(np.hstack([xyz(ed, "linear_velocity"), xyz(ed, "angular_velocity")]), d.xd_dot[:n])
    np.testing.assert_allclose(np.hstack([xyz(ee, "linear_velocity"), xyz(ee, "angular_velocity")]),
                               d.xd_dot[:n] - tr.e_dot[:n], atol=1e-12)
    np.testing.assert_allclose([m.position_error_norm_mm for m in te], np.linalg.norm(tr.e[:n, :3], axis=1) * 1e3)
    for k in (0, 1, 999, 1000, 2000):  # constant fields: in every message (each message self-describing)
        assert list(ad[k].name) == list(prep.parameter_names) and ee[k].frame_id == "world"
        assert list(js[k].name) == list(prep.robot.model.names[1:])
        np.testing.assert_array_equal(ad[k].theta_min, prep.controller.theta_min)
        np.testing.assert_array_equal(js[k].effort_limit, prep.robot.tau_max)
    assert times["/joint_state"] == [round(t * 1e9) for t in tr.t[:n]]  # sim time as log time
    quat = xyz(ee, "pose.orientation", "xyzw")
    for k in (0, n // 2, n - 1):
        R = pin.Quaternion(quat[k, 3], *quat[k, :3]).toRotationMatrix()
        np.testing.assert_allclose(R, tr.R[k], atol=1e-12)
    assert summary is not None and summary.statistics.message_count == sum(len(v) for v in msgs.values())


def test_mcap_metadata_attachments_and_events(run):
    """Metadata, config/URDF attachments and the scenario, saturation and stop events are in run.mcap."""
    prep, record = run
    path = record.folder / "run.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        attachments = {a.name: a for a in reader.iter_attachments()}
    darc = meta["darc"]
    assert darc["run_id"] == record.run_id and darc["robot"] == "ur5" and darc["controller"] == "darc"
    assert darc["version.pinocchio"] == pin.__version__
    assert meta["darc.result"]["stop_reason"] == "completed"
    assert attachments["config.toml"].data.decode() == (record.folder / "config.toml").read_text()
    assert attachments[prep.robot.urdf_path.name].data == prep.robot.urdf_path.read_bytes()
    msgs, times, _ = decode_mcap(path)
    events = [(t * 1e-9, m.name, m.message) for t, m in zip(times["/events"], msgs["/events"], strict=True)]
    kinds = [name for _, name, _ in events]
    assert kinds.count("darc.payload") == 2 and kinds.count("darc.disturbance") == 2
    picked = next(t for t, name, text in events if "picked" in text)
    assert picked == pytest.approx(0.5)
    assert events[-1][1:] == ("darc.stop", "run completed")
    assert times["/events"] == sorted(times["/events"])
    sat = record.result.trace.saturated
    assert kinds.count("darc.saturation") == int(np.count_nonzero(np.diff(sat.astype(int)))) + int(sat[0])


def test_read_mcap_equals_trace(run):
    """darc's own reader gives back every trace array and the reference exactly, plus names, bounds and events."""
    prep, record = run
    tr = record.result.trace
    data = read_mcap(record.folder / "run.mcap")
    n = tr.steps_done
    assert data.complete and data.steps == n and data.stop_reason == "completed"
    for name in TRACE_FIELDS:
        np.testing.assert_array_equal(data.arrays[name], getattr(tr, name)[:n], err_msg=name)
    for name in ("p_d", "R_d", "xd_dot"):
        np.testing.assert_array_equal(data.arrays[name], getattr(prep.desired, name)[:n], err_msg=name)
    assert data.parameter_names == prep.parameter_names
    np.testing.assert_array_equal(data.theta_max, prep.controller.theta_max)
    assert data.config_toml == (record.folder / "config.toml").read_text()
    assert data.urdf == prep.robot.urdf_path.read_text() and data.run_id == record.run_id
    assert data.events[-1].kind == "stop" and data.summary["run_id"] == record.run_id


def test_rerun_mcap_check_reports_no_problem(run):
    """`rerun mcap check` reads every channel of run.mcap and prints no PROBLEM line."""
    _, record = run
    out = rerun_cli("mcap", "check", str(record.folder / "run.mcap"))
    text = out.stdout + out.stderr
    assert out.returncode == 0, text
    assert "PROBLEM" not in text.upper(), text
    for topic in ("/joint_state", "/ee/actual", "/adaptation", "/events"):
        assert topic in text


def test_rerun_decodes_the_protobuf_channels(run, tmp_path):
    """Rerun's own MCAP importer decodes darc's protobuf messages to the trace's values and /events to a text log."""
    _, record = run
    out = tmp_path / "converted.rrd"
    result = rerun_cli("mcap", "convert", str(record.folder / "run.mcap"), "-o", str(out))
    assert result.returncode == 0 and out.exists(), result.stderr
    q, texts = [], []
    for chunk in RrdReader(out).stream().to_chunks():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/joint_state" and "darc.JointState:message" in batch.schema.names:
            q += [m[0]["position"] for m in batch.column("darc.JointState:message").to_pylist()]
        if chunk.entity_path == "/events" and "TextLog:text" in batch.schema.names:
            texts += [t[0] for t in batch.column("TextLog:text").to_pylist()]
    np.testing.assert_array_equal(np.array(q), record.result.trace.q[: record.result.trace.steps_done])
    assert texts[-1] == "run completed"


def test_truncated_mcap_is_one_line_error_and_salvageable(run, tmp_path):
    """A run.mcap cut in half raises a one-line DarcError; salvage=True keeps the steps before the cut."""
    _, record = run
    data = (record.folder / "run.mcap").read_bytes()
    with open(record.folder / "run.mcap", "rb") as f:  # the first chunk holds the meshes; cut after it
        first = min(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    after_meshes = first.chunk_start_offset + first.chunk_length + first.message_index_length
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: (after_meshes + len(data)) // 2])
    with pytest.raises(DarcError, match="truncated") as err:
        read_mcap(cut)
    assert "\n" not in str(err.value)
    part = read_mcap(cut, salvage=True)
    tr = record.result.trace
    assert not part.complete and 0 < part.steps < tr.steps_done
    np.testing.assert_array_equal(part.arrays["q"], tr.q[: part.steps])


def test_corrupted_mcap_is_one_line_error(run, tmp_path):
    """Bytes overwritten inside a chunk make read_mcap raise a one-line DarcError (CRC or decompression)."""
    _, record = run
    data = bytearray((record.folder / "run.mcap").read_bytes())
    middle = len(data) // 2
    data[middle : middle + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(DarcError) as err:
        read_mcap(bad)
    assert "\n" not in str(err.value) and "bad.mcap" in str(err.value)
    not_mcap = tmp_path / "text.mcap"
    not_mcap.write_text("hello")
    with pytest.raises(DarcError):
        read_mcap(not_mcap)


def test_a_writer_still_starting_gets_every_block(tmp_path, monkeypatch):
    """Every slot handed over while the writer still builds its handler: send waits for a freed slot (the
    READY byte that arrives first is not one) and the writer gets every row, in order."""
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    worker = Worker("worker_helpers:SlowCounter")
    out = tmp_path / "rows.txt"
    worker.start({"path": str(out), "delay": 0.5}, {"t": ()}, rows=10, slots=1)
    for i in range(4):
        worker.send({"t": np.arange(10.0) + 10 * i}, None)
    worker.close(None)
    assert out.read_text().split() == [str(i) for i in range(40)]


def test_a_writer_done_with_leaves_no_file_open(tmp_path, monkeypatch):
    """Closed, cancelled before its run, or failed: the writer's pipes and its error-output file are closed
    (no ResourceWarning when the handle goes), and a failure's text is still there to report."""
    import gc

    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    closed = Worker("worker_helpers:SlowCounter")
    closed.start({"path": str(tmp_path / "rows.txt"), "delay": 0.0}, {"t": ()}, rows=10, slots=1)
    closed.send({"t": np.arange(3.0)}, None)
    closed.close(None)
    cancelled = Worker("worker_helpers:SlowCounter")
    cancelled.cancel()
    for worker in (closed, cancelled):
        assert worker.stderr.closed and worker.proc.stdout.closed and worker.proc.stdin.closed
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        del closed, cancelled, worker
        gc.collect()
    assert not [w for w in seen if issubclass(w.category, ResourceWarning)]
    failed = Worker("worker_helpers:SlowCounter")
    failed.start({"delay": 0.0}, {"t": ()}, rows=10, slots=1)  # no "path": its handler fails to build
    with pytest.raises(WorkerError, match="KeyError"):
        failed.close(None)
    assert failed.stderr.closed and failed.proc.stdout.closed and "KeyError" in failed.error_output()


def test_a_send_that_may_not_wait_is_refused_while_every_slot_is_busy(tmp_path, monkeypatch):
    """``send(wait=False)`` (the live stream's) hands nothing over while the writer holds every slot and says so;
    the writer gets exactly the blocks that were handed over, partial ones (fewer rows than a slot) whole."""
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    worker = Worker("worker_helpers:SlowCounter")
    out = tmp_path / "rows.txt"
    worker.start({"path": str(out), "delay": 0.5}, {"t": ()}, rows=10, slots=1)
    assert worker.send({"t": np.arange(3.0)}, None, wait=False)
    assert not worker.send({"t": np.arange(10.0) + 10}, None, wait=False)  # still building: its one slot is taken
    assert worker.send({"t": np.arange(4.0) + 20}, None)  # waiting, it gets the slot back
    worker.close(None)
    assert out.read_text().split() == ["0", "1", "2", "20", "21", "22", "23"]


@pytest.mark.skipif(not hasattr(os, "sched_getscheduler"), reason="Linux scheduling policies")
def test_writer_processes_yield_to_the_loop(tmp_path, monkeypatch):
    """A writer process runs niced and as SCHED_BATCH: its wake-up on each block never preempts the loop."""
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    worker = Worker("worker_helpers:SlowCounter")
    worker.start({"path": str(tmp_path / "rows.txt"), "delay": 0.5}, {"t": ()}, rows=10, slots=1)
    deadline = time.monotonic() + 30
    while os.sched_getscheduler(worker.proc.pid) != os.SCHED_BATCH and time.monotonic() < deadline:
        time.sleep(0.01)  # the child sets it first thing, before it imports its module
    assert os.sched_getscheduler(worker.proc.pid) == os.SCHED_BATCH
    assert os.getpriority(os.PRIO_PROCESS, worker.proc.pid) >= os.getpriority(os.PRIO_PROCESS, 0) + 10 or \
        os.getpriority(os.PRIO_PROCESS, worker.proc.pid) == 19
    worker.close(None)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs CPU affinity and two CPUs")
def test_writer_processes_keep_off_the_loops_cpu(tmp_path, monkeypatch):
    """Every thread of a writer process may run on every CPU but the one the loop runs on — also after the loop
    moved to another CPU, and for threads the writer started after its first block."""
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    cpus = os.sched_getaffinity(0)
    worker = Worker("worker_helpers:Threads")
    worker.start({}, {"t": ()}, rows=10, slots=2)
    try:
        for cpu in sorted(cpus)[:2]:
            os.sched_setaffinity(0, {cpu})  # the loop on this CPU
            time.sleep(0.05)
            for i in range(3):
                worker.send({"t": np.arange(10.0) + 10 * i}, None)  # each block starts one more thread
                time.sleep(0.2)
            worker.send({"t": np.arange(10.0)}, None)
            tasks = os.listdir(f"/proc/{worker.proc.pid}/task")
            assert len(tasks) >= 4
            for tid in tasks:
                assert os.sched_getaffinity(int(tid)) == cpus - {cpu}, (cpu, tid)
    finally:
        os.sched_setaffinity(0, cpus)
        worker.close(None)


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs CPU affinity and two CPUs")
def test_a_loop_waiting_for_its_writer_lends_it_its_cpu(tmp_path, monkeypatch):
    """While the loop waits for a free slot the writer may run on every CPU again (the loop's is idle)."""
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).parent))
    cpus = os.sched_getaffinity(0)
    worker = Worker("worker_helpers:SlowCounter")
    worker.start({"path": str(tmp_path / "rows.txt"), "delay": 0.5}, {"t": ()}, rows=10, slots=1)
    loop = min(cpus)
    try:
        os.sched_setaffinity(0, {loop})
        time.sleep(0.05)
        assert this_cpu() == loop
        worker.send({"t": np.arange(10.0)}, None)  # the only slot, while the writer still builds its handler
        assert os.sched_getaffinity(worker.proc.pid) == cpus - {loop}
        worker.send({"t": np.arange(10.0) + 10}, None)  # waits for the slot
        assert os.sched_getaffinity(worker.proc.pid) == cpus
    finally:
        os.sched_setaffinity(0, cpus)
        worker.close(None)


def test_a_recorder_can_record_a_second_run(tmp_path):
    """The same recorder objects used twice: each run gets its own writer processes and valid files."""
    prep = prepare({"robot": "ur5", "scenario": "nominal", "duration": 1.2})
    recorders = [McapRecorder(), RerunRecorder()]
    first = record_run(prep, recorders, root=tmp_path)
    assert all(rec.worker is None for rec in recorders)  # finished with
    second = record_run(prepare(prep.config), recorders, root=tmp_path)
    for record in (first, second):
        assert read_mcap(record.folder / "run.mcap").steps == 1200
        assert rerun_cli("rrd", "verify", str(record.folder / "run.rrd")).returncode == 0
    assert recorders[0].failed is None and recorders[1].failed is None


def test_diverged_run_leaves_finalized_files_with_stop_reason(tmp_path):
    """A run stopped by divergence still leaves a finalized MCAP whose last /events message gives the reason."""
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 2.0, "stop": {"max_position_error": 2e-6}})
    record = record_run(prep, [McapRecorder(), RerunRecorder()], root=tmp_path)
    reason = record.result.stop_reason
    assert reason.startswith("diverged") and record.summary["status"] == "incomplete"
    msgs, _, summary = decode_mcap(record.folder / "run.mcap")
    assert summary is not None  # footer, summary and index are there
    last = msgs["/events"][-1]
    assert last.name == "darc.stop" and last.message == f"run stopped: {reason}" and last.level == 4  # ERROR
    assert read_mcap(record.folder / "run.mcap").stop_reason == reason
    assert rerun_cli("rrd", "verify", str(record.folder / "run.rrd")).returncode == 0


def test_mcap_in_process_decimated_and_writer_failure(run, tmp_path):
    """In-process writing equals the writer process; decimate keeps every n-th step; a dead writer is recovered."""
    prep, record = run
    tr = record.result.trace
    n = tr.steps_done
    reference = read_mcap(record.folder / "run.mcap")

    def replay(recorder, folder: Path, kill_after: int | None = None):
        folder.mkdir()
        ctx = RunContext(folder=folder, run_id="again", config=prep.config, config_toml="x = 1\n", robot=prep.robot,
                         desired_path=prep.desired_path, controller="darc", parameter_names=prep.parameter_names,
                         theta_min=prep.controller.theta_min, theta_max=prep.controller.theta_max, versions={})
        recorder.start(ctx)
        for a in range(0, n, 1000):
            if kill_after is not None and a == kill_after:
                recorder.worker.proc.kill()
                recorder.worker.proc.wait()
            recorder.write(tr, a, min(n, a + 1000))
        recorder.finish(tr, {"status": "complete"})
        return read_mcap(folder / "run.mcap")

    same = replay(McapRecorder(process=False), tmp_path / "inproc")
    for name, values in reference.arrays.items():
        np.testing.assert_array_equal(same.arrays[name], values, err_msg=name)
    thin = replay(McapRecorder(decimate=10), tmp_path / "thin")
    np.testing.assert_array_equal(thin.arrays["q"], tr.q[:n:10])
    assert [ev.text for ev in thin.events] == [ev.text for ev in reference.events]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        recovered = replay(McapRecorder(), tmp_path / "killed", kill_after=1000)
    assert any("rewrote run.mcap" in str(w.message) for w in caught)
    np.testing.assert_array_equal(recovered.arrays["tau"], reference.arrays["tau"])


# --------------------------------------------------------------------------
# Rerun
# --------------------------------------------------------------------------


def rrd_entities(path: Path) -> dict[str, list]:
    """Chunks of an .rrd by entity path."""
    out: dict[str, list] = defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        out[chunk.entity_path].append(chunk)
    return out


def temporal_rows(chunks: list) -> int:
    return sum(c.num_rows for c in chunks if not c.is_static and "sim_time" in c.timeline_names)


def test_rrd_verifies_and_holds_entities_rows_and_meshes(run):
    """`rerun rrd verify` accepts run.rrd; it holds the expected entities, sim_time rows and visual meshes."""
    prep, record = run
    path = record.folder / "run.rrd"
    out = rerun_cli("rrd", "verify", str(path))
    assert out.returncode == 0, out.stdout + out.stderr
    entities = rrd_entities(path)
    n = record.result.trace.steps_done
    slow = len(range(0, n, 10))
    assert temporal_rows(entities["/tracking/position_mm"]) == n
    assert temporal_rows(entities["/tracking/rotation_mrad"]) == n
    for i in range(1, 7):
        joint = prep.robot.model.names[i]
        assert temporal_rows(entities[f"/robot/joints/{joint}"]) == slow
        assert temporal_rows(entities[f"/torque/{joint}"]) == slow
    assert temporal_rows(entities["/ee/actual/pose"]) == slow
    assert temporal_rows(entities["/tracking/lyapunov/V_s"]) == slow
    assert temporal_rows(entities["/tracking/lyapunov/bound"]) == slow
    assert temporal_rows(entities["/adaptation/payload_m/estimate"]) == slow
    strips = range(0, -(-n // 1000), PATH_SEGMENTS)  # a strip per PATH_SEGMENTS segments of 1000 rows
    assert {e for e in entities if e.startswith("/ee/actual/path/")} == {f"/ee/actual/path/{k:04d}" for k in strips}
    assert temporal_rows(entities["/events"]) == len(read_mcap(record.folder / "run.mcap").events)
    meshes = [p for p, chunks in entities.items() if p.startswith("/robot/ur5/visual_geometries/")
              and any("Asset3D:blob" in c.to_record_batch().schema.names for c in chunks)]
    links = ("base_link", "shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link",
             "wrist_3_link")
    assert {p.split("/")[4] for p in meshes} == set(links)
    blueprints = RrdReader(path).blueprints()
    assert blueprints, "no default blueprint"


def as_values(column) -> list:
    if pa.types.is_temporal(column.type):
        column = column.cast(pa.int64())
    return column.to_pylist()


def signal_table(path: Path) -> dict[str, list]:
    """Every entity's rows as comparable Python values (row ids dropped), sorted by time."""
    table: dict[str, list] = {}
    for entity, chunks in rrd_entities(path).items():
        if entity == "/__properties":
            continue  # the recording's start time differs, by design
        rows = []
        for chunk in chunks:
            batch = chunk.to_record_batch()
            names = [name for name in batch.schema.names if name != "rerun.controls.RowId"]
            cols = {name: as_values(batch.column(name)) for name in names}
            keys = sorted(cols)
            rows += [tuple((k, cols[k][i]) for k in keys) for i in range(batch.num_rows)]
        table[entity] = sorted(rows, key=repr)
    return table


def test_replayed_rrd_verifies_and_equals_original(run, tmp_path):
    """write_rrd(read_mcap(run.mcap)) verifies and holds the same entities and values as the live run.rrd."""
    _, record = run
    replayed = write_rrd(read_mcap(record.folder / "run.mcap"), tmp_path / "replay.rrd")
    out = rerun_cli("rrd", "verify", str(replayed))
    assert out.returncode == 0, out.stdout + out.stderr
    original, rebuilt = signal_table(record.folder / "run.rrd"), signal_table(replayed)
    assert sorted(original) == sorted(rebuilt)
    for entity, rows in original.items():
        assert rows == rebuilt[entity], entity


def test_a_dead_rerun_writer_is_rebuilt_in_process(run, tmp_path):
    """The Rerun writer process killed mid-run: the recording is rebuilt here from the trace, verified, and
    holds what the live one holds."""
    prep, record = run
    tr = record.result.trace
    n = tr.steps_done
    ctx = RunContext(folder=tmp_path, run_id=record.folder.name, config=prep.config, config_toml="x = 1\n",
                     robot=prep.robot, desired_path=prep.desired_path, controller="darc",
                     parameter_names=prep.parameter_names,
                     theta_min=prep.controller.theta_min, theta_max=prep.controller.theta_max, versions={})
    recorder = RerunRecorder()
    recorder.start(ctx)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for a in range(0, n, 1000):
            if a == 1000:
                recorder.worker.proc.kill()
                recorder.worker.proc.wait()
            recorder.write(tr, a, min(n, a + 1000))
        recorder.finish(tr, {"status": "complete"})
    assert recorder.failed and recorder.worker is None
    assert any("rebuilt run.rrd in-process" in str(w.message) for w in caught)
    out = rerun_cli("rrd", "verify", str(tmp_path / "run.rrd"))
    assert out.returncode == 0, out.stdout + out.stderr
    live, rebuilt = signal_table(record.folder / "run.rrd"), signal_table(tmp_path / "run.rrd")
    assert sorted(live) == sorted(rebuilt)
    assert live["/tracking/position_mm"] == rebuilt["/tracking/position_mm"]


def test_puma560_primitive_visuals_are_logged():
    """The puma560 URDF's primitive visuals (cylinders, boxes) become Rerun geometry for every link."""
    robot = load_robot("puma560")
    tree, chunks = robot_chunks(RobotFiles.of(robot))
    kinds = {name.split(":")[0] for c in chunks for name in c.to_record_batch().schema.names}
    assert {"Cylinders3D", "Boxes3D"} <= kinds
    assert len(urdf_joints(tree, tuple(robot.model.names[1:]))) == 6


def test_unresolved_meshes_are_an_error(tmp_path):
    """A URDF whose package:// meshes cannot be found raises DarcError instead of Rerun's warning."""
    robot = load_robot("ur5")
    urdf = tmp_path / "ur5_broken.urdf"
    urdf.write_text(robot.urdf_path.read_text().replace("package://example-robot-data", "package://no-such-package"))
    with pytest.raises(DarcError, match="meshes of 7 link"):
        robot_chunks(RobotFiles("ur5", urdf, (tmp_path,)))


@pytest.mark.parametrize("name", ["ur5", "ur10", "puma560"])
def test_shipped_robots_need_no_wait_for_the_writer(name: str, tmp_path: Path) -> None:
    """Every mesh of the shipped robots is on disk (puma560: primitives only), so a recorded run starts at once;
    a URDF with a missing mesh, or without visuals, waits for the writer's verdict."""
    robot = load_robot(name)
    files = RobotFiles.of(robot)
    assert visuals_on_disk(files)
    text = robot.urdf_path.read_text()
    if name != "puma560":
        missing = tmp_path / "missing.urdf"
        missing.write_text(text.replace("/visual/wrist2.dae", "/visual/no-such-mesh.dae"))
        assert not visuals_on_disk(RobotFiles(name, missing, files.package_dirs))
    bare = tmp_path / "bare.urdf"
    bare.write_text(re.sub(r"<visual>.*?</visual>", "", text, flags=re.DOTALL))
    assert "<visual>" not in bare.read_text()
    assert not visuals_on_disk(RobotFiles(name, bare, files.package_dirs))


def test_the_mesh_check_searches_package_folders_as_rerun_does(tmp_path: Path) -> None:
    """Rerun resolves package://pkg/… in the first search folder that has a `pkg` subfolder and nowhere else:
    a ROS 2 Python package (src/pkg/pkg/ module folder) hides src/pkg/meshes from it, so the check says "wait"."""
    ur5 = load_robot("ur5")
    text = ur5.urdf_path.read_text().replace("package://example-robot-data/robots/ur_description/", "package://pkg/")
    package = tmp_path / "src" / "pkg"
    (package / "urdf").mkdir(parents=True)
    urdf = package / "urdf" / "robot.urdf"
    urdf.write_text(text)
    for mesh in re.findall(r'filename="package://pkg/([^"]+)"', text):
        (package / mesh).parent.mkdir(parents=True, exist_ok=True)
        (package / mesh).write_bytes(b"")
    robot = load_robot("ur5", urdf=urdf, ee_frame=ur5.ee_frame)
    assert visuals_on_disk(RobotFiles.of(robot))  # src/ is the first folder with a pkg/ subfolder
    (package / "pkg").mkdir()  # the Python module of an ament_python package
    assert not visuals_on_disk(RobotFiles.of(robot))  # now pkg/ itself is searched first: pkg/pkg/meshes


def test_a_writer_that_refuses_the_run_late_keeps_the_run(tmp_path, monkeypatch):
    """Should the Rerun writer refuse the robot after the loop started (the mesh check said yes, the writer
    no): the run completes, its MCAP and summary are kept, the summary says which file is missing and why,
    and the writer's one-line DarcError is raised at the end."""
    import darc_cli.recorders.rerun as rerun_recorder

    ur5 = load_robot("ur5")
    urdf = tmp_path / "ur5_broken.urdf"
    urdf.write_text(ur5.urdf_path.read_text().replace("package://example-robot-data", "package://no-such-package"))
    import darc_cli.robot as robot_module

    # both checks before the run say yes (the up-front mesh check and the Rerun writer's fast path)
    monkeypatch.setattr(robot_module, "check_meshes", lambda robot: None)
    monkeypatch.setattr(rerun_recorder, "visuals_on_disk", lambda robot, ros_package_path: True)
    prep = prepare({"robot": "ur5", "urdf": str(urdf), "ee_frame": ur5.ee_frame, "duration": 3.0})
    rrd = RerunRecorder()
    with pytest.raises(DarcError, match="meshes of 7 link"):
        record_run(prep, [McapRecorder(), rrd], root=tmp_path / "logs")
    (folder,) = (tmp_path / "logs").iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["steps"] == 3000
    assert "run.rrd" not in summary["files"] and not (folder / "run.rrd").exists()
    assert "meshes of 7 link" in summary["recording_errors"]["run.rrd"]
    assert read_mcap(folder / "run.mcap").steps == 3000
    # the refusal was this run's, not the writer's: the same recorder records a good robot in a writer process
    good = record_run(prepare({"robot": "ur5", "duration": 1.0}), [rrd], root=tmp_path / "good")
    assert rrd.failed is None and rerun_cli("rrd", "verify", str(good.folder / "run.rrd")).returncode == 0


class _FailingWriter:
    """A recorder whose writes fail from step 3000 on (a full disk, say); it still finishes."""

    filename = "fail.txt"

    def __init__(self) -> None:
        self.finished_with = -1

    def start(self, ctx: RunContext) -> None:
        self.folder = ctx.folder

    def write(self, trace, start: int, stop: int) -> None:  # type: ignore[no-untyped-def]
        if stop >= 3000:
            raise OSError("no space left on device")

    def finish(self, trace, summary) -> None:  # type: ignore[no-untyped-def]
        self.finished_with = trace.steps_done


def test_a_recorder_failing_half_way_leaves_the_others_consistent(tmp_path):
    """The last recorder fails on the block that the MCAP recorder already wrote: every recorder finishes
    with the same steps, the MCAP agrees with summary.json, and the error is named in both."""
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 5.0})
    failing = _FailingWriter()
    with pytest.raises(OSError, match="no space left"):
        record_run(prep, [McapRecorder(), failing], root=tmp_path)
    (folder,) = tmp_path.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["steps"] == 3000 and summary["status"] == "incomplete"
    assert summary["stop_reason"] == "failed at t = 3.000 s (no space left on device)"
    assert summary["recording_errors"] == {"fail.txt": "no space left on device"}
    data = read_mcap(folder / "run.mcap")
    assert data.complete and data.steps == 3000 and data.stop_reason == summary["stop_reason"]
    assert failing.finished_with == 3000


def test_a_run_that_fails_half_way_keeps_the_steps_done(tmp_path):
    """An exception inside the loop (here a controller failing at t = 2.5 s): the recorders finish with the
    steps they were handed, marked incomplete with the reason, and the error propagates."""
    prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 4.0})
    update = prep.controller.update

    def failing(k, t, q, v):
        if k == 2500:
            raise RuntimeError("boom")
        return update(k, t, q, v)

    prep.controller.update = failing
    with pytest.raises(RuntimeError, match="boom"):
        record_run(prep, [McapRecorder(), RerunRecorder()], root=tmp_path)
    (folder,) = tmp_path.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["steps"] == 2000
    assert summary["stop_reason"] == "failed at t = 2.000 s (boom)"
    data = read_mcap(folder / "run.mcap")
    assert data.complete and data.steps == 2000 and data.stop_reason == summary["stop_reason"]
    assert rerun_cli("rrd", "verify", str(folder / "run.rrd")).returncode == 0


def test_unresolved_meshes_fail_the_run_before_its_first_step(tmp_path):
    """Meshes the URDF names but the disk lacks are refused before the first step, in one line naming the first
    and counting the rest; no run folder is left behind."""
    ur5 = load_robot("ur5")
    urdf = tmp_path / "ur5_broken.urdf"
    urdf.write_text(ur5.urdf_path.read_text().replace("package://example-robot-data", "package://no-such-package"))
    prep = prepare({"robot": "ur5", "urdf": str(urdf), "ee_frame": ur5.ee_frame, "duration": 0.5})
    with pytest.raises(DarcError, match=r"mesh package://no-such-package/.* is not in the package folders .*"
                                        r"\(and 6 more mesh\(es\)\)") as err:
        record_run(prep, [McapRecorder(), RerunRecorder()], root=tmp_path / "logs")
    assert "\n" not in str(err.value)
    assert not (tmp_path / "logs").exists() or not any((tmp_path / "logs").iterdir())  # no run folder left


def test_numpy_joint_transforms_equal_rerun_helper():
    """darc's NumPy joint transforms equal Rerun's own UrdfJoint.compute_transform_columns (float32)."""
    robot = load_robot("ur5")
    tree, _ = robot_chunks(RobotFiles.of(robot))
    values = np.linspace(-2.0, 2.0, 7)
    for joint in urdf_joints(tree, tuple(robot.model.names[1:])):
        xyz_, quat = joint.transforms(values)
        ref = tree.get_joint_by_name(joint.name)._inner.compute_transform_columns(list(values), clamp=False)
        np.testing.assert_allclose(xyz_, np.array(ref["translations"]), atol=1e-6)
        q_ref = np.array(ref["quaternions_xyzw"])
        sign = np.sign(np.sum(quat * q_ref, axis=1))[:, None]
        np.testing.assert_allclose(quat * sign, q_ref, atol=1e-6)


def test_quaternions_match_pinocchio():
    """quaternions() of rotation matrices equals Pinocchio's conversion, 180° turns included."""
    rng = np.random.default_rng(0)
    Rs = [pin.exp3(rng.normal(size=3)) for _ in range(50)]
    Rs += [pin.exp3(np.pi * np.eye(3)[i]) for i in range(3)] + [np.eye(3)]
    q = quaternions(np.array(Rs))
    for R, qk in zip(Rs, q, strict=True):
        np.testing.assert_allclose(pin.Quaternion(qk[3], *qk[:3]).toRotationMatrix(), R, atol=1e-12)
        assert qk[3] >= 0


def test_comparison_rrd_puts_each_run_under_its_prefix(run, tmp_path):
    """write_comparison_rrd writes a verified recording with every run's signals under /runs/<id>/."""
    _, record = run
    data = read_mcap(record.folder / "run.mcap")
    path = write_comparison_rrd([("first", data), ("second", data)], tmp_path / "cmp.rrd")
    assert rerun_cli("rrd", "verify", str(path)).returncode == 0
    entities = rrd_entities(path)
    for prefix in ("/runs/first", "/runs/second"):
        assert temporal_rows(entities[f"{prefix}/tracking/position_norm_mm"]) == data.steps
        assert temporal_rows(entities[f"{prefix}/adaptation/payload_m"]) == data.steps


# --------------------------------------------------------------------------
# a run cut short from outside: Ctrl-C, or the process killed
# --------------------------------------------------------------------------

SCRIPT = """
import sys
from pathlib import Path
from darc_cli.simulation import prepare
from darc_cli.runs import record_run
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.rerun import RerunRecorder
prep = prepare({"robot": "ur5", "scenario": "payload", "duration": 20.0})
report = lambda done, total: print(done, flush=True) if done % 1000 == 0 else None
record_run(prep, [McapRecorder(), RerunRecorder()], root=Path(sys.argv[1]), progress=report)
"""


def run_and_stop(tmp_path: Path, sig: int) -> Path:
    """Start a 20 s recorded run in a subprocess, send ``sig`` once 1.5 s are simulated; its run folder."""
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    for line in proc.stdout:
        if line.strip().isdigit() and int(line) >= 1500:
            proc.send_signal(sig)
            break
    proc.wait(timeout=60)
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    return folder


def test_ctrl_c_leaves_finalized_files_marked_incomplete(tmp_path):
    """SIGINT mid-run: both files are finalized, summary says incomplete, the last event says interrupted."""
    folder = run_and_stop(tmp_path, signal.SIGINT)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["stop_reason"].startswith("interrupted")
    data = read_mcap(folder / "run.mcap")
    assert data.complete and data.stop_reason == summary["stop_reason"]
    assert data.events[-1].text == f"run stopped: {summary['stop_reason']}"
    assert 1500 <= data.steps < 20000
    assert rerun_cli("rrd", "verify", str(folder / "run.rrd")).returncode == 0


class _Rows:
    """A recorder that keeps the control steps it was handed; it can press Ctrl-C inside its own calls."""

    filename = "rows.txt"

    def __init__(self, ctrl_c_in_write: int | None = None, ctrl_c_in_finish: bool = False,
                 ctrl_c_in_start: bool = False) -> None:
        self.steps: list[int] = []
        self.ctrl_c_in_write, self.ctrl_c_in_finish = ctrl_c_in_write, ctrl_c_in_finish
        self.ctrl_c_in_start = ctrl_c_in_start
        self.finished = False

    def start(self, ctx: RunContext) -> None:
        if self.ctrl_c_in_start:
            signal.raise_signal(signal.SIGINT)

    def write(self, trace, start: int, stop: int) -> None:
        if len(self.steps) // 1000 == self.ctrl_c_in_write:
            signal.raise_signal(signal.SIGINT)  # arrives while this block is half handed over
        self.steps.extend(range(start, stop))

    def finish(self, trace, summary) -> None:
        if self.ctrl_c_in_finish:
            signal.raise_signal(signal.SIGINT)
        self.finished = True


def test_ctrl_c_inside_a_recorder_write_neither_loses_nor_repeats_rows(tmp_path):
    """Ctrl-C in the middle of a block's write: every recorder gets each step exactly once, as the summary says.

    A second Ctrl-C while the files are finalized is ignored.
    """
    prep = prepare({"robot": "ur5", "scenario": "nominal", "duration": 5.0})
    first, second = _Rows(ctrl_c_in_write=2, ctrl_c_in_finish=True), _Rows()
    record = record_run(prep, [first, second], root=tmp_path)
    steps = record.summary["steps"]
    assert record.summary["status"] == "incomplete" and record.summary["stop_reason"].startswith("interrupted")
    assert 3000 <= steps < 5000
    assert first.steps == second.steps == list(range(steps))
    assert first.finished and second.finished
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # the guard put Python's handler back


def test_ctrl_c_before_the_first_step_still_finalizes_the_folder(tmp_path):
    """Ctrl-C while the recorders start: the run stops, every file is finalized, the summary says why."""
    prep = prepare({"robot": "ur5", "scenario": "nominal", "duration": 1.0})
    with pytest.raises(KeyboardInterrupt):
        record_run(prep, [McapRecorder(), _Rows(ctrl_c_in_start=True)], root=tmp_path)
    (folder,) = tmp_path.iterdir()
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["steps"] == 0
    assert summary["stop_reason"] == "interrupted before the first step"
    data = read_mcap(folder / "run.mcap")
    assert data.steps == 0 and data.stop_reason == summary["stop_reason"]


def test_killed_simulation_still_leaves_finalized_files(tmp_path):
    """SIGKILL of the simulating process: the writer processes finalize both files on their own."""
    folder = run_and_stop(tmp_path, signal.SIGKILL)
    deadline = time.monotonic() + 30
    while True:
        try:
            data = read_mcap(folder / "run.mcap")
            if rerun_cli("rrd", "verify", str(folder / "run.rrd")).returncode == 0:
                break
        except DarcError:
            pass
        assert time.monotonic() < deadline, "the writer processes did not finish the files"
        time.sleep(0.5)
    assert data.complete and data.stop_reason.startswith("interrupted: the simulation process ended")
    assert data.steps >= 1500
