"""``darc simulate --live foxglove``: a real WebSocket client watches a run that stays the same bits."""

from __future__ import annotations

import asyncio
import base64
import json
import re
import socket
import struct
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import websockets
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.recorders.live import FoxgloveLive, WallClockBudget
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.runs import record_run
from darc_cli.simulation import prepare

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

ARGS = ["simulate", "--duration", "2.0", "-c", "darc", "--no-rrd", "-q"]  # paced: 2 s to connect and watch
ROOT = Path(__file__).resolve().parents[1]
COUNTS = re.compile(r"^darc live: (\d+) messages to subscribed channels, (\d+) dropped \(logged with no client "
                    r"subscribed\)(?:; (\d+) samples left out to hold 100 a wall-clock second)?"
                    r"(?:; \d+ samples skipped while the live server was behind)?"
                    r"(; 1 client fell behind and lost messages)?$", re.MULTILINE)


LONG = [*ARGS, "--duration", "20.0"]  # paced ten times faster: ≈ 20000 messages, more than the SDK queues


def _plain(out: Path, args: list[str]) -> Path:
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 0, result.output
    return next(out.iterdir()) / "run.mcap"


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The run of ARGS without --live: its run.mcap."""
    return _plain(tmp_path_factory.mktemp("plain"), ARGS)


def _messages(path: Path) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [(ch.topic, m.log_time, m.data) for _s, ch, m in make_reader(f).iter_messages(log_time_order=False)]


def assert_same_recording(path: Path, plain: Path) -> None:
    """The two run.mcap hold the same messages (topic, log time, bytes: the 3-D channels too), hence the same
    arrays bit for bit, events and stop reason."""
    assert _messages(path) == _messages(plain)
    live, ref = read_mcap(path), read_mcap(plain)
    assert live.arrays.keys() == ref.arrays.keys()
    for key, value in ref.arrays.items():
        assert live.arrays[key].tobytes() == value.tobytes(), key
    assert live.events == ref.events and live.stop_reason == ref.stop_reason


async def _watch(url: str, leave_after: int) -> tuple[list[dict], dict[str, list[bytes]]]:
    """Connect as Foxglove does, subscribe to every channel, keep ``leave_after`` messages, then vanish."""
    channels: list[dict] = []
    got: dict[str, list[bytes]] = {}
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                  max_size=None) as ws:  # /scene carries megabytes of meshes
        info = json.loads(await ws.recv())
        assert info["op"] == "serverInfo"
        while sum(len(v) for v in got.values()) < leave_after:
            frame = await asyncio.wait_for(ws.recv(), 20)
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise":
                    channels += msg["channels"]
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                        {"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]}))
                continue
            assert frame[0] == 1  # message data: subscription id, log time, payload
            sub, _log_time = struct.unpack("<IQ", frame[1:13])
            topic = next(c["topic"] for c in channels if c["id"] == sub)
            got.setdefault(topic, []).append(frame[13:])
    return channels, got  # leaving the block closes the socket mid-run: the run must not care


def test_live_foxglove_streams_the_run_and_changes_nothing(tmp_path, plain):
    """A client on --live foxglove (127.0.0.1, a free port) gets every channel advertised with its schema and
    metadata and decodable messages, vanishes mid-run; the run ends normally and its recording equals the same
    run without --live, array for array, bit for bit."""
    proc = subprocess.Popen([sys.executable, "-m", "darc_cli", *ARGS, "--out", str(tmp_path / "live"),
                             "--live", "foxglove", "--live-port", "0", "--realtime", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        assert line.startswith("darc live: Foxglove WebSocket server on ws://127.0.0.1:"), line
        channels, got = asyncio.run(_watch(line.split()[-1], leave_after=300))
        rest = proc.stderr.read()
        assert proc.wait(timeout=120) == 0, rest
    finally:
        proc.kill()
    counts = COUNTS.search(rest)
    assert counts, rest
    assert int(counts[1]) >= 300 and int(counts[2]) > 0  # sent while it watched; dropped once it had left
    topics = {c["topic"]: c for c in channels}
    assert {"/joint_state", "/control", "/adaptation", "/events", "/tf", "/scene", "/ee/actual/pose"} <= set(topics)
    assert json.loads(topics["/control"]["metadata"]["names"])["tau"][0] == "shoulder_pan_joint"
    js = topics["/joint_state"]
    pool = descriptor_pool.DescriptorPool()
    for f in descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(js["schema"])).file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(js["schemaName"]))
    first = cls.FromString(got["/joint_state"][0])
    assert first.name[0] == "shoulder_pan_joint" and len(first.position) == 6
    scene = SceneUpdate.FromString(got["/scene"][0])  # sent again to a client that subscribes mid-run
    assert sum(len(e.models) for e in scene.entities) == 7
    tf = FrameTransforms.FromString(got["/tf"][0])
    assert {t.child_frame_id for t in tf.transforms} >= {"base_link", "wrist_3_link", "tool0"}
    assert_same_recording(next((tmp_path / "live").iterdir()) / "run.mcap", plain)


async def _subscribe_and_stall(url: str, proc: subprocess.Popen) -> int:
    """Subscribe to every channel, then read nothing more until the run is over: a client that cannot keep up."""
    host, port = url.removeprefix("ws://").rsplit(":", 1)
    sock = socket.socket()
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)  # a small window: its socket fills at once
    sock.connect((host, int(port)))
    async with websockets.connect(url, sock=sock, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"],
                                  max_size=None, max_queue=1) as ws:
        while True:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 20))
            if msg["op"] == "advertise":
                break
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]}))
        while proc.poll() is None:
            await asyncio.sleep(0.1)
        return len(msg["channels"])


def test_a_client_that_stops_reading_never_holds_the_run_back(tmp_path):
    """A subscribed client that stops reading (its socket fills up) neither blocks nor fails the run: it ends
    on time, exit 0, with its run folder whole and the same recording as without --live; the stream's counts
    say that a client fell behind, and the live server was not given up on (it stopped on its own)."""
    import time

    proc = subprocess.Popen([sys.executable, "-m", "darc_cli", *LONG, "--out", str(tmp_path / "live"), "--live",
                             "foxglove", "--live-port", "0", "--realtime", "10"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        started = time.monotonic()
        assert asyncio.run(_subscribe_and_stall(line.split()[-1], proc)) >= 10
        rest = proc.stderr.read()
        assert proc.wait(timeout=120) == 0, rest
        assert time.monotonic() - started < 30  # 2 s of paced run, plus finishing
    finally:
        proc.kill()
    counts = COUNTS.search(rest)
    assert counts and counts[4] and not counts[3], rest  # the SDK lost messages to it (paced: none thinned)
    assert "stream stopped" not in rest, rest
    assert_same_recording(next((tmp_path / "live").iterdir()) / "run.mcap", _plain(tmp_path / "plain", LONG))


def test_live_options_are_checked():
    """Bad live options are one-line errors before anything runs: rate, pace, port, viewer name, combinations."""
    for kwargs in ({"live_hz": 0.0}, {"realtime": -1.0}, {"realtime": float("inf")}, {"port": 70000}):
        with pytest.raises(DarcError):
            FoxgloveLive(**kwargs)  # type: ignore[arg-type]
    for extra in (["--live", "vlc"], ["--realtime", "1"], ["--live", "rerun", "--no-rrd"]):
        result = CliRunner().invoke(app, ["simulate", "--duration", "0.01", "-q", *extra])
        assert result.exit_code == 2 and "Traceback" not in result.output, result.output


def test_live_port_in_use_is_refused_before_the_run(tmp_path):
    """--live-port of a port already listening ends the command with one line; no run folder is left."""
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        sock.listen()
        port = sock.getsockname()[1]
        result = CliRunner().invoke(app, [*ARGS, "--duration", "0.01", "--out", str(tmp_path),
                                          "--live", "foxglove", "--live-port", str(port)])
    assert result.exit_code == 2 and "Foxglove live server" in result.output, result.output
    assert not any(tmp_path.iterdir())
    np.testing.assert_equal(port > 0, True)


def test_a_client_that_subscribes_mid_run_gets_the_robot(tmp_path):
    """A client that connects after the stream began still gets the robot's meshes first on /scene (sent again to
    each new subscriber) and is counted as subscribed."""
    import time

    proc = subprocess.Popen([sys.executable, "-m", "darc_cli", *ARGS, "--duration", "4.0", "--out", str(tmp_path),
                             "--live", "foxglove", "--live-port", "0", "--realtime", "1"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    try:
        assert proc.stderr is not None
        line = proc.stderr.readline()
        time.sleep(1.5)  # the first block (1 s of the paced run) went to nobody
        _, got = asyncio.run(_watch(line.split()[-1], leave_after=200))
        rest = proc.stderr.read()
        assert proc.wait(timeout=120) == 0, rest
    finally:
        proc.kill()
    scene = SceneUpdate.FromString(got["/scene"][0])
    assert sum(len(e.models) for e in scene.entities) == 7
    counts = COUNTS.search(rest)
    assert counts and int(counts[1]) >= 200 and int(counts[2]) > 0, rest


def test_the_wall_clock_budget_holds_the_rate_and_spreads_the_samples_evenly():
    """An unpaced stream sends its first block whole, then at most ``hz`` samples a wall-clock second (the bucket
    holds at most one block's worth), each block's samples in order and evenly spread; a stream slower than
    ``hz`` is sent whole."""
    budget = WallClockBudget(100.0)
    assert budget.take(100, 0.0) is None
    sent, now = 0, 0.0
    for _ in range(2000):  # 100 samples every 25 ms: 4000 a second offered
        now += 0.025
        keep = budget.take(100, now)
        assert keep is not None and keep.dtype == np.intp
        assert np.all(np.diff(keep) > 0) and (keep.size == 0 or (keep[0] >= 0 and keep[-1] < 100))
        if keep.size > 1:
            assert np.ptp(np.diff(keep)) <= 1, keep  # even gaps
        sent += keep.size
    assert 100 * now - 2 <= sent <= 100 * now
    after_pause = budget.take(100, now + 60.0)  # a minute with no block: one block's worth, not 6000 samples
    assert after_pause is None
    slow = WallClockBudget(100.0)
    assert all(slow.take(10, 0.2 * k) is None for k in range(20))  # 50 samples a second offered: all sent
    odd = WallClockBudget(7.0)
    odd.take(13, 0.0)
    picks = [odd.take(13, 0.3 * k) for k in range(1, 40)]
    assert all(p is not None and p.size in (2, 3) for p in picks)  # 2.1 a block on average


def test_an_unpaced_stream_is_thinned_in_the_simulation(tmp_path, capfd):
    """Unpaced, the simulating process hands the live server at most the first block and ``live_hz`` samples a
    wall-clock second of loop time, and says how many it left out; the recording is the run without --live."""
    prep = prepare({"robot": "ur5", "controller": {"kind": "darc"}, "scenario": "payload", "duration": 20.0})
    live = FoxgloveLive(port=0)
    record = record_run(prep, [McapRecorder(), live], root=tmp_path / "live")
    err = capfd.readouterr().err
    counts = COUNTS.search(err)
    assert counts and counts[3], err
    offered = 20.0 * prep.config.rate / live.every
    streamed = offered - int(counts[3])
    assert streamed == offered - live.thinned
    assert 0 < streamed <= 100 + 100 * record.result.wall_time + 100, (streamed, record.result.wall_time)
    plain = record_run(prep, [McapRecorder()], root=tmp_path / "plain")
    assert_same_recording(record.folder / "run.mcap", plain.folder / "run.mcap")
