"""``darc simulate --live foxglove``: the run streamed to Foxglove while it runs.

:class:`FoxgloveLive` is a recorder that writes no file: a writer process
(:class:`~darc_cli.recorders.worker.Worker`, fed through shared memory like the MCAP
writer) runs the Foxglove SDK's WebSocket server (``foxglove-sdk``; 127.0.0.1 only
unless told otherwise) and publishes the same channels, schemas and channel
metadata as ``run.mcap`` — darc's numeric channels, ``/events``, ``/tf``,
``/scene``, the EE ``PoseInFrame`` s — at ``live_hz`` (default 100 Hz, every
channel), so Foxglove opened on ``ws://127.0.0.1:PORT`` with the shipped layout
shows what it shows for the file.

It only observes: results and recordings are the same bits as without ``--live``,
and the loop never waits for the live server to free a slot. ``realtime`` paces the
run to wall-clock time (``realtime = 2``: twice as fast): the loop waits at the end of
each block, the server spreads the block's messages over its span. An unpaced run goes
many times faster than real time (≈ 40× for darc on ur5) and no viewer shows more
than ``live_hz`` samples a wall-clock second, so the simulating process picks the
samples of each block that hold the stream to ``live_hz`` per wall-clock second
(:class:`WallClockBudget`: a token bucket, the samples spread evenly; events are
always sent) and copies only those to the server — ≈ 3 of a block's 100. A block
that finds every slot of the server still taken is not sent (its samples are
counted, its events go with the next block). The robot's meshes go out on
``/scene`` from a thread of the server as soon as a client subscribes, so a client
connected before the run has the robot before the first block, and one that joins
later gets it at once. The server process, like every writer process, is niced,
``SCHED_BATCH`` and, while the loop runs, kept off the loop's CPU
(:meth:`~darc_cli.recorders.worker.Worker._keep_off_loop_cpu`).

Slow and vanished clients. ``channel.log`` never blocks: the SDK queues each
client's messages in a bounded outbox and drops what does not fit; it says so only
in one INFO log line per client ("outbox for client … full"), which the server
counts. A client that closes its socket is unsubscribed. A client that stopped
reading also holds the SDK's ``stop`` (its closing handshake waits on a full socket for
tens of seconds), so the server's stop is given ``_STOP_WAIT`` (2 s) and the process
then exits without it. When the run ends, stderr gets one line::

    darc live: N messages to subscribed channels, M dropped (logged with no client
    subscribed)[; K samples left out to hold 100 a wall-clock second][; S samples
    skipped while the live server was behind][; C clients fell behind and lost
    messages]

``N`` counts messages handed to the server while some client was subscribed to
their channel (what a client that fell behind actually lost inside the SDK is not
told by the SDK), ``M`` those logged with nobody subscribed (nothing is encoded
for them). The SDK (0.30) answers HTTP 400 to a client offering only the older
subprotocol name ``foxglove.websocket.v1``: a client must offer ``foxglove.sdk.v1``
(today's Foxglove app does; older Foxglove Studio and Lichtblick releases do not).

What watching costs (``benchmarks/live.py``) and how it was brought down: docs/foxglove.md.
"""

from __future__ import annotations

import logging
import os
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from darc_cli.errors import DarcError
from darc_cli.recorders.foxglove_view import VIEW_TOPICS, View, schema_data
from darc_cli.recorders.mcap_encoder import BlockEncoder, channel_metadata, log_message, topic_layouts
from darc_cli.recorders.mcap_schema import LOG, TOPICS, file_descriptor_set
from darc_cli.recorders.rows import BLOCK_ROWS, block_events, block_rows, row_shapes, view_setup
from darc_cli.recorders.rundata import Event, stop_event
from darc_cli.recorders.worker import WorkerRecorder

if TYPE_CHECKING:
    from darc_cli.loop import Trace
    from darc_cli.recorders import RunContext

__all__ = ["FoxgloveLive", "WallClockBudget"]

_STOP_WAIT = 2.0  # s: how long the server's stop may wait on a client that stopped reading (it would wait ≈ a minute)


class _Behind(logging.Handler):
    """Counts the clients the SDK reports falling behind ("outbox for client … full", logged once per client)."""

    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.clients: set[str] = set()

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        if text.startswith("outbox for client ") and text.endswith(" full"):
            self.clients.add(text[len("outbox for client ") : -len(" full")])


class _LiveServer:
    """The writer-process side: a Foxglove WebSocket server fed block by block."""

    def __init__(self, setup: dict[str, Any]) -> None:
        import foxglove

        self.log_message = log_message
        # the SDK's only word on a client that cannot keep up is an INFO log line: counted, never printed
        self.behind = _Behind()
        sdk_log = logging.getLogger("foxglove")
        sdk_log.propagate = False
        sdk_log.setLevel(logging.INFO)
        sdk_log.addHandler(self.behind)
        logging.getLogger().addHandler(logging.NullHandler())  # so set_log_level configures no stderr handler
        foxglove.set_log_level("INFO")
        joints, names = tuple(setup["joints"]), tuple(setup["parameter_names"])
        self.context = foxglove.Context()
        self.subscribed: dict[int, int] = {}  # channel id → subscribers
        live = self

        self.lock = threading.Lock()  # guards the counts: the blocks and the scene thread both log
        self.subscriptions = threading.Event()  # some client subscribed or unsubscribed: the scene thread looks
        self.subscribes: dict[int, int] = {}  # channel id → subscriptions ever made

        class Listener(foxglove.ServerListener):  # type: ignore[misc]
            def on_subscribe(self, client: Any, channel: Any) -> None:
                live.subscribed[channel.id] = live.subscribed.get(channel.id, 0) + 1
                live.subscribes[channel.id] = live.subscribes.get(channel.id, 0) + 1
                live.subscriptions.set()

            def on_unsubscribe(self, client: Any, channel: Any) -> None:
                live.subscribed[channel.id] = max(0, live.subscribed.get(channel.id, 0) - 1)
                live.subscriptions.set()

        try:
            self.server = foxglove.start_server(name="darc", host=setup["host"], port=setup["port"],
                                                context=self.context, server_listener=Listener())
        except Exception as err:  # the SDK raises plain exceptions (address in use, bad host)
            raise DarcError(f"cannot start the Foxglove live server on {setup['host']}:{setup['port']} ({err})",
                            "pass another --live-port, or stop what listens there") from None
        descriptor = file_descriptor_set().SerializeToString()
        layouts = topic_layouts(joints, names)
        self.channels: dict[str, Any] = {}
        meta_setup = {"decimate": setup["decimate"], "rate": setup["rate"]}
        for topic, schema in TOPICS.items():
            if topic != "/events" and topic not in layouts:
                continue
            self.channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=schema if topic != "/events" else LOG, encoding="protobuf",
                                              data=descriptor),
                message_encoding="protobuf", context=self.context,
                metadata=channel_metadata(topic, joints, names, meta_setup))
        ids = {i + 1: (topic, lay) for i, (topic, lay) in enumerate(layouts.items())}
        self.topic_of = {cid: topic for cid, (topic, _) in ids.items()}
        self.encoder = BlockEncoder(ids, ids, max_rows=BLOCK_ROWS)
        self.view = View(setup["view"])
        for topic, schema in VIEW_TOPICS.items():
            self.channels[topic] = foxglove.Channel(
                topic, schema=foxglove.Schema(name=schema, encoding="protobuf", data=schema_data(schema)),
                message_encoding="protobuf", context=self.context, metadata=self.view.channel_metadata(topic))
        # Channel.id is a method (the listener's channel views have an id attribute): looked up once
        self.ids = {topic: int(channel.id()) for topic, channel in self.channels.items()}
        self.realtime = setup["realtime"]
        self.static = {k: np.asarray(v, dtype=float) for k, v in setup["static"].items()}
        self.sent = self.dropped = 0
        self.scene_sent = 0  # /scene subscriptions made when the robot's meshes were last sent
        self.scene_bytes: list[tuple[int, str, bytes]] | None = None  # built at the first subscription
        self.latest_ns = 0  # log time of the newest sample: a scene sent between blocks is stamped with it
        self.closing = False
        self.scene_thread = threading.Thread(target=self._scene_sender, name="darc-live-scene", daemon=True)
        self.scene_thread.start()

    def _log(self, topic: str, data: bytes | memoryview, ns: int) -> None:
        channel = self.channels[topic]
        with self.lock:
            if self.subscribed.get(self.ids[topic], 0):
                self.sent += 1
            else:
                self.dropped += 1
        channel.log(bytes(data), log_time=ns)

    def _scene_sender(self) -> None:
        """The robot's meshes and the desired path, sent as soon as a client subscribes to ``/scene`` — in a
        thread of its own, so a client connected before the run has the robot (megabytes of meshes) before the
        first block, and one subscribing mid-run gets it at once, paced or not."""
        try:
            while True:
                self.subscriptions.wait()
                self.subscriptions.clear()
                if self.closing:
                    return
                made = self.subscribes.get(self.ids["/scene"], 0)
                if made > self.scene_sent:  # a new subscription since the last scene (not a count: one may have left)
                    self.scene_sent = made
                    if self.scene_bytes is None:
                        self.scene_bytes = self.view.first()
                    for _ns, topic, data in self.scene_bytes:
                        self._log(topic, data, self.latest_ns)
        except Exception as err:  # the stream goes on without the robot; the parent shows this line at the end
            sys.stderr.write(f"darc live: the robot's scene was not sent ({type(err).__name__}: {err})\n")
            sys.stderr.flush()

    def _pace(self, ns: int, wall0: float) -> None:
        if self.realtime:
            wait = wall0 + ns * 1e-9 / self.realtime - time.time()
            if wait > 0:
                time.sleep(wait)

    def block(self, rows: dict[str, np.ndarray], extra: tuple[list[Event], float]) -> None:
        events, wall0 = extra
        for ev in events:
            self._log("/events", self.log_message(ev), round(ev.t * 1e9))
        t = rows["t"]
        if not t.size:
            return
        if not any(self.subscribed.values()):  # nobody watches: count the block's messages, spend nothing
            with self.lock:  # + /tf and 2 poses per sample, a path segment
                self.dropped += t.size * (len(self.topic_of) + 3) + 1
            self.view.last_actual = None  # the next segment starts afresh
            return
        rows = dict(rows) | self.static
        rows["saturated"] = np.asarray(rows["saturated"]) > 0.5
        log_ns = np.round(t * 1e9).astype(np.uint64)
        blob, row_offsets, channel_offsets = self.encoder.encode(rows, np.asarray(rows["seq"]).astype(np.uint32),
                                                                 log_ns)
        data = memoryview(blob).cast("B")
        views: dict[int, list[tuple[int, str, bytes]]] = {}
        for ns, topic, msg in self.view.block(rows, log_ns):
            views.setdefault(ns, []).append((ns, topic, msg))
        for i in range(t.size):
            ns = int(log_ns[i])
            self._pace(ns, wall0)
            self.latest_ns = ns
            for cid, offsets in channel_offsets.items():
                start = int(row_offsets[i] + offsets[i])
                length = int.from_bytes(data[start + 1 : start + 9], "little")
                self._log(self.topic_of[cid], data[start + 31 : start + 9 + length], ns)
            for ns_v, topic, msg in views.get(ns, []):
                self._log(topic, msg, ns_v)

    def close(self, end: Any) -> None:
        self.closing = True
        self.subscriptions.set()
        self.scene_thread.join(_STOP_WAIT)
        try:
            left_out: dict[str, Any] = {}
            if end is not None:
                stop, left_out = end
                for ev in left_out.get("events", ()):  # those of skipped blocks that no later block took along
                    self._log("/events", self.log_message(ev), round(ev.t * 1e9))
                self._log("/events", self.log_message(stop), round(stop.t * 1e9))
            behind = len(self.behind.clients)
            thinned, skipped = left_out.get("thinned", 0), left_out.get("skipped", 0)
            sys.stderr.write(f"darc live: {self.sent} messages to subscribed channels, {self.dropped} dropped "
                             "(logged with no client subscribed)"
                             + (f"; {thinned} samples left out to hold {left_out['hz']:g} a wall-clock second"
                                if thinned else "")
                             + (f"; {skipped} samples skipped while the live server was behind" if skipped else "")
                             + (f"; {behind} client{'s' * (behind > 1)} fell behind and lost messages"
                                if behind else "") + "\n")
            sys.stderr.flush()
        finally:
            self._stop_server()

    def _stop_server(self) -> None:
        """Stop the server, waiting at most ``_STOP_WAIT``: a client that stopped reading holds the SDK's stop (its
        closing handshake waits on a full socket); this process's exit closes its socket instead."""
        stopper = threading.Thread(target=self.server.stop, daemon=True)
        stopper.start()
        stopper.join(_STOP_WAIT)
        if stopper.is_alive():
            sys.stdout.flush()
            sys.stderr.flush()
            os._exit(0)  # everything is sent or counted; atexit's SDK shutdown would wait on the same client


class WallClockBudget:
    """Which samples of each block an unpaced stream sends: at most ``hz`` per wall-clock second (a token bucket
    refilled at ``hz``, holding at most one block's worth), spread evenly over the block.

    An unpaced run goes many times faster than real time and no viewer shows more than ``hz`` samples a
    wall-clock second, so the simulating process copies only these to the live server."""

    def __init__(self, hz: float) -> None:
        self.hz = hz
        self.credit = 0.0
        self.last: float | None = None  # when the last block came (the first is sent whole)

    def take(self, n: int, now: float) -> np.ndarray | None:
        """The indices of the ``n`` samples of a block arriving at wall-clock ``now`` to send (None: all)."""
        if n == 0:  # nothing to send: the bucket keeps filling
            return None
        last, self.last = self.last, now
        self.credit = float(n) if last is None else min(float(n), self.credit + (now - last) * self.hz)
        k = min(n, int(self.credit))
        self.credit -= k
        if k == n:
            return None
        return ((np.arange(k) + 0.5) * (n / k)).astype(np.intp) if k else np.empty(0, np.intp)


class FoxgloveLive(WorkerRecorder):
    """Streams a run to a Foxglove WebSocket server while it runs; writes no file (see the module docstring)."""

    filename = "live:foxglove"  # never a file: record_run drops it from the folder's file list
    worker_target = f"{__name__}:_LiveServer"

    def __init__(self, *, host: str = "127.0.0.1", port: int = 8765, live_hz: float = 100.0,
                 realtime: float | None = None) -> None:
        if not (np.isfinite(live_hz) and live_hz > 0):
            raise DarcError(f"the live rate must be a positive number of Hz (got {live_hz})", "pass live_hz=100")
        if realtime is not None and not (np.isfinite(realtime) and realtime > 0):
            raise DarcError(f"--realtime needs a positive factor (got {realtime})",
                            "pass --realtime 1 for wall-clock pace, 2 for twice as fast")
        if not 0 <= port <= 65535:
            raise DarcError(f"--live-port {port} is not a TCP port", "pass a port in 1…65535 (0: any free one)")
        self.host, self.port, self.live_hz, self.realtime = host, port, live_hz, realtime
        self.wall0 = 0.0
        self._saturated = False
        self._active = False
        self._init_worker(True)

    def start(self, ctx: RunContext) -> None:
        cfg = ctx.config
        self.ctx, self.config, self.dt = ctx, cfg.model_dump(mode="json"), cfg.dt
        self.every = max(1, round(cfg.rate / self.live_hz))
        robot = ctx.robot
        joints = tuple(robot.model.names[i] for i in range(1, robot.model.njoints))
        view = view_setup(robot, ctx.desired_path, cfg.rate, self.every, cfg.rate / self.every)
        if self.port == 0:  # any free port, chosen here so this process can say which
            import socket

            with socket.socket() as sock:
                sock.bind((self.host, 0))
                self.port = sock.getsockname()[1]
        setup = {"host": self.host, "port": self.port, "joints": joints, "parameter_names": tuple(ctx.parameter_names),
                 "decimate": self.every, "rate": cfg.rate, "view": view, "realtime": self.realtime}
        setup["static"] = {"tau_max": robot.tau_max.tolist(), "theta_min": np.asarray(ctx.theta_min, float).tolist(),
                           "theta_max": np.asarray(ctx.theta_max, float).tolist()}
        self.shapes = {"seq": ()} | row_shapes(len(ctx.parameter_names))
        # ready=True: a port already in use ends the command here, before the run
        self._active = self._start_worker(setup, self.shapes, rows=BLOCK_ROWS, slots=4, ready=True)
        if self.refusal is not None:
            raise self.refusal
        if not self._active:
            raise DarcError(f"the Foxglove live server could not start ({self.failed})", "run without --live")
        self.wall0 = time.time()
        self._budget = WallClockBudget(self.live_hz)
        self._events: list[Event] = []
        self.thinned = self.skipped = 0
        sys.stderr.write(f"darc live: Foxglove WebSocket server on ws://{self.host}:{self.port}\n")
        sys.stderr.flush()

    def write(self, trace: Trace, start: int, stop: int) -> None:
        if not self._active or self.worker is None or stop <= start:
            return
        events, self._saturated = block_events(self.config, self.dt, trace, start, stop, self._saturated)
        self._events += events
        first = start + (-start) % self.every
        seq = np.arange(first, stop, self.every)
        rows = block_rows(trace, slice(first, stop, self.every))  # views of the trace window
        keep = None if self.realtime else self._budget.take(seq.size, time.monotonic())
        if keep is not None:  # an unpaced run: only the samples the stream sends are copied
            self.thinned += seq.size - keep.size
            seq = seq[keep]
            rows = {name: value[keep] for name, value in rows.items()}
        rows["seq"] = seq
        for at in range(0, max(seq.size, 1), BLOCK_ROWS):  # a slot holds BLOCK_ROWS samples
            part = {name: value[at : at + BLOCK_ROWS] for name, value in rows.items()}
            if not (part["seq"].size or self._events) or self.worker is None:
                continue
            # never a wait for a free slot: a block that finds the server behind is skipped, its events go next
            if self._send_to_worker(part, (self._events, self.wall0), wait=False):
                self._events = []
            elif self.worker is not None:
                self.skipped += part["seq"].size
        if self.realtime:
            wait = self.wall0 + stop * self.dt / self.realtime - time.time()
            if wait > 0:
                time.sleep(wait)

    def finish(self, trace: Trace, summary: dict[str, Any]) -> None:
        if not self._active:
            self._cancel_worker()
            return
        self._active = False
        n = trace.steps_done
        stop = stop_event((n - 1) * self.dt if n else 0.0, trace.stop_reason)
        worker = self.worker
        left_out = {"thinned": self.thinned, "skipped": self.skipped, "hz": self.live_hz, "events": self._events}
        if self._close_worker((stop, left_out)) and worker is not None:  # its count of messages sent and dropped
            for line in worker.error_output().splitlines():
                if line.startswith("darc live:"):
                    sys.stderr.write(line + "\n")
        if self.failed:  # the run and its files are whole; only the live stream stopped
            sys.stderr.write(f"darc live: the live stream stopped: {self.failed}\n")
