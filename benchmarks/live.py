"""Cost of watching a run live (≤ 10 % extra loop time with a client that keeps up).

    python benchmarks/live.py                   # 60 s darc run on ur5, 9 repeats
    python benchmarks/live.py --duration 30 --repeats 15
    python benchmarks/live.py --quick           # 1 s, 1 repeat: that every variant runs (no timing claims)

One process prepares the run once and records it again and again: each repeat runs
every variant once, in an order rotated repeat by repeat, with a ``plain`` run
before the first and after each; every variant records ``run.mcap`` (as ``darc
simulate`` does), so the extra cost is the live stream alone:

- ``plain``: the MCAP recorder, no ``--live`` (the reference);
- ``live``: ``--live foxglove`` (:class:`~darc_cli.recorders.live.FoxgloveLive`)
  and no client;
- ``client``: a real WebSocket client in another process (``websockets``, the
  Foxglove WebSocket protocol, offered as ``foxglove.sdk.v1`` and
  ``foxglove.websocket.v1``) subscribed to every advertised channel
  before the loop starts, reading every message;
- ``slow``: a client that subscribes and then never reads (its socket fills up);
- ``vanish``: a client that reads for half of the plain run's loop time, then
  closes its socket mid-run;
- ``rrd`` / ``rerun`` (``--rerun``): the Rerun recorder as well, without and with
  ``--live rerun``'s viewer connection (its ``GrpcSink`` to a headless
  ``rerun --serve-grpc`` on the SDK's default port 9876, standing in for the
  viewer: ``spawn`` finds it listening and opens no window); ``rerun`` is compared
  with ``rrd``.

This machine's speed drifts by tens of per cent over seconds (other jobs on the
host), so each run's loop time is divided by the mean of the two ``plain`` runs just
before and after it (``rerun``: by the ``rrd`` run of its repeat), and the ratios'
median is the result; the recordings are compared after all timed runs. Reported per
variant: loop time (µs per step, median) and that paired ratio (with its spread);
the time the loop spent in the live recorder's ``write`` (the copy of the samples it
streams into shared memory) and in the MCAP recorder's (its copy, and any wait for a
free slot while the MCAP writer is behind); the CPU each process used while the loop
ran, as a share of one core (read from /proc at the first and last block: the
simulation — below 100 % it was preempted or waited —, the MCAP writer, the live
server, the client); the live writer's count of messages sent to subscribed
channels and dropped; what the client received; and whether the recorded messages
(topic, log time, bytes of every message of ``run.mcap``) equal ``plain``'s.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import hashlib
import io
import json
import os
import signal
import socket
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("plain", "live", "client", "slow", "vanish")
RERUN = ("rrd", "rerun")
RERUN_PORT = 9876  # rerun.GrpcSink()'s default, where --live rerun's recorder sends
_TICK = os.sysconf("SC_CLK_TCK")


def _cpu_seconds(pid: int) -> float:
    """User + system CPU of a process (all its threads) from /proc; NaN once it is gone."""
    from darc_cli.recorders.procfs import proc_stat

    fields = proc_stat(pid)
    return (int(fields[11]) + int(fields[12])) / _TICK if fields is not None else float("nan")


def message_digest(path: Path) -> str:
    """SHA-256 over every message of an MCAP file: topic, log time, bytes (read after the timed runs)."""
    from mcap.reader import make_reader

    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            digest.update(ch.topic.encode() + m.log_time.to_bytes(8, "little") + m.data)
    return digest.hexdigest()


def run_variant(variant: str, prep: Any, out: Path, seconds: float) -> dict[str, Any]:
    """One recorded run of ``variant`` (see the module docstring); its loop time, CPU shares, counts, its MCAP."""
    from darc_cli.recorders.live import FoxgloveLive
    from darc_cli.recorders.mcap import McapRecorder
    from darc_cli.recorders.rerun import RerunRecorder
    from darc_cli.runs import record_run

    marks: dict[str, Any] = {"in_write": 0.0, "in_mcap": 0.0}
    pids: dict[str, int] = {}

    def mark() -> None:
        now = time.perf_counter()
        if not pids:
            pids.update({"sim": os.getpid(), "mcap": mcap.worker.proc.pid if mcap.worker else -1})
            if live is not None and live.worker is not None:
                pids["live"] = live.worker.proc.pid
            if live is not None and live.client is not None:
                pids["client"] = live.client.pid
            marks["t0"], marks["c0"] = now, {k: _cpu_seconds(p) for k, p in pids.items()}
        marks["t1"], marks["c1"] = now, {k: _cpu_seconds(p) for k, p in pids.items()}

    class Watched(FoxgloveLive):
        """The client connects and subscribes before the loop starts; the loop's time in write() is summed."""

        client: subprocess.Popen | None = None

        def start(self, ctx: Any) -> None:
            super().start(ctx)
            if variant in ("client", "slow", "vanish"):
                self.client = subprocess.Popen([sys.executable, __file__, "--client", f"ws://{self.host}:{self.port}",
                                                variant, f"{seconds:.3f}"], stdout=subprocess.PIPE, text=True)
                assert self.client.stdout is not None
                assert self.client.stdout.readline().strip() == "subscribed"
                time.sleep(0.5)  # the server has its subscriptions (and has sent the scene) before the first block

        def write(self, trace: Any, start: int, stop: int) -> None:
            mark()
            t0 = time.perf_counter()
            super().write(trace, start, stop)
            marks["in_write"] += time.perf_counter() - t0

    class Marked(McapRecorder):
        """The MCAP recorder: the loop's time in its write() (a wait there: the MCAP writer is behind)."""

        def write(self, trace: Any, start: int, stop: int) -> None:
            mark()
            t0 = time.perf_counter()
            super().write(trace, start, stop)
            marks["in_mcap"] += time.perf_counter() - t0

    live: Watched | None = None
    if variant != "plain" and variant not in RERUN:
        live = Watched(port=0)
    mcap = Marked()
    recorders: list[Any] = [mcap]
    if variant in RERUN:
        recorders.append(RerunRecorder(spawn=variant == "rerun"))
    elif live is not None:
        recorders.append(live)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        record = record_run(prep, recorders, root=out)
    got = None
    if live is not None and live.client is not None:
        try:
            got = json.loads(live.client.communicate(timeout=60)[0].strip().splitlines()[-1])
        except Exception as exc:
            live.client.kill()
            got = {"error": str(exc)}
    span = max(marks.get("t1", 0.0) - marks.get("t0", 0.0), 1e-9)
    res: dict[str, Any] = {
        "loop": record.result.wall_time, "steps": prep.config.steps(), "in_write": marks["in_write"],
        "in_mcap": marks["in_mcap"],
        "cpu": {k: (marks["c1"][k] - marks["c0"][k]) / span for k in pids} if pids else {},
        "client": got, "mcap": record.folder / "run.mcap", "status": record.summary["status"]}
    lines = err.getvalue().splitlines()
    counts = [line for line in lines if " dropped" in line and line.startswith("darc live:")]
    if counts:  # "darc live: N messages to subscribed channels, M dropped (…)"
        words = counts[-1].split()
        res["sent"], res["dropped"] = int(words[2]), int(words[7])
    res["notes"] = [line for line in lines if line.startswith("darc live:")
                    and "server on ws://" not in line and (line not in counts or "fell behind" in line
                                                           or "skipped" in line)]
    return res


async def _client(url: str, mode: str, seconds: float) -> dict[str, int]:
    """Subscribe to every channel; then read everything (client), nothing (slow), or for ``seconds`` (vanish)."""
    import websockets

    got: dict[str, float] = {"messages": 0, "bytes": 0, "channels": 0}
    # foxglove-sdk 0.30's server answers 400 to a client offering only the older name, foxglove.websocket.v1
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"], max_size=None,
                                  max_queue=1 if mode == "slow" else 1024) as ws:
        while True:
            msg = json.loads(await ws.recv())
            if msg["op"] == "advertise":
                break
        got["channels"] = len(msg["channels"])
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [
            {"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]}))
        print("subscribed", flush=True)
        if mode == "slow":
            while True:  # read nothing; the run's end closes the socket (or the server drops this client)
                await asyncio.sleep(3600)
        deadline = time.monotonic() + seconds if mode == "vanish" else float("inf")
        try:
            while time.monotonic() < deadline:
                frame = await asyncio.wait_for(ws.recv(), max(0.01, min(60.0, deadline - time.monotonic())))
                if isinstance(frame, bytes) and frame[:1] == b"\x01":
                    struct.unpack_from("<IQ", frame, 1)
                    got["messages"] += 1
                    got["bytes"] += len(frame) - 13
        except (websockets.ConnectionClosed, TimeoutError):  # the run ended: the server stopped
            pass
    return got


def client_main(url: str, mode: str, seconds: float) -> None:
    try:
        got = asyncio.run(_client(url, mode, seconds))
    except Exception as err:  # the server closed a slow client, or the run ended under it
        got = {"closed": type(err).__name__}
    got["cpu"] = time.process_time()
    print(json.dumps(got), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    parser.add_argument("--repeats", type=int, default=9)
    parser.add_argument("--rerun", action="store_true", help="also --live rerun (needs the `rerun` binary)")
    parser.add_argument("--quick", action="store_true", help="1 s, 1 repeat: a smoke run, no timing claims")
    parser.add_argument("--variants", nargs="+", choices=VARIANTS + RERUN, help="only these (and plain)")
    parser.add_argument("--client", nargs=3, metavar=("URL", "MODE", "SECONDS"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.client:
        client_main(args.client[0], args.client[1], float(args.client[2]))
        return
    if args.quick:
        args.duration, args.repeats = 1.0, 1
    variants = VARIANTS + (RERUN if args.rerun else ())
    if args.variants:
        variants = tuple(v for v in variants if v == "plain" or v in args.variants) + tuple(
            v for v in RERUN if v in args.variants and not args.rerun)
    args.rerun = args.rerun or "rerun" in variants
    viewer = None
    if args.rerun:
        try:  # the binary itself: the `rerun` script would leave it running when terminated
            import rerun_cli

            exe = str(Path(rerun_cli.__file__).parent / "rerun")
        except ImportError:
            raise SystemExit("--rerun needs the `rerun` binary (pip install rerun-sdk)") from None
        with socket.socket() as sock:  # the recorder's GrpcSink connects to the SDK's default port
            if sock.connect_ex(("127.0.0.1", RERUN_PORT)) == 0:
                raise SystemExit(f"--rerun: port {RERUN_PORT} is in use (a viewer of someone else's?)")
        viewer = subprocess.Popen([exe, "--serve-grpc", "--port", str(RERUN_PORT)], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL, start_new_session=True)
        time.sleep(2.0)
    from recorders import trajectory_for  # benchmarks/recorders.py: the lissajous stretched to the duration

    from darc_cli.simulation import prepare

    try:
        with tempfile.TemporaryDirectory(prefix="darc-live-") as tmp:
            tmpdir = Path(tmp)
            config = {"robot": "ur5", "controller": {"kind": "darc"}, "scenario": "payload",
                      "trajectory": trajectory_for(args.duration, tmpdir), "duration": args.duration}
            print(f"config: {json.dumps(config)}")
            prep = prepare(config)
            seconds = 0.0  # --quick: vanish leaves as soon as it has subscribed
            if not args.quick:  # warm-up (the file cache, the writers' imports); vanish reads for half the loop
                seconds = run_variant("plain", prep, tmpdir / "warm", 0.0)["loop"] / 2
            results: dict[str, list[dict]] = {v: [] for v in variants}
            others = [v for v in variants if v != "plain"]
            plains: list[dict] = []  # a plain run before the first variant and after each: its neighbours in time
            for i in range(args.repeats):
                order = others[i % len(others):] + others[: i % len(others)] if others else []
                plains.append(run_variant("plain", prep, tmpdir / f"logs-{i}-plain-0", seconds))
                for j, variant in enumerate(order):
                    res = run_variant(variant, prep, tmpdir / f"logs-{i}-{variant}", seconds)
                    plains.append(run_variant("plain", prep, tmpdir / f"logs-{i}-plain-{j + 1}", seconds))
                    res["base"] = (plains[-2]["loop"] + plains[-1]["loop"]) / 2
                    results[variant].append(res)
                plains[-1]["base"] = plains[-1]["loop"]
            results["plain"] = plains
            for res, rrd in zip(results.get("rerun", []), results.get("rrd", []), strict=False):
                res["base"] = rrd["loop"]  # the viewer connection against the Rerun recorder alone
            for res in plains:
                res.setdefault("base", res["loop"])
            for rs in results.values():  # the recordings, after the timed runs
                for res in rs:
                    res["messages"] = message_digest(res.pop("mcap"))
    finally:
        if viewer is not None:
            os.killpg(viewer.pid, signal.SIGTERM)
            viewer.wait(10)
    report(results, args.repeats)


def report(results: dict[str, list[dict]], repeats: int) -> None:
    steps = results["plain"][0]["steps"]
    ref = results["plain"][0]["messages"]
    print(f"\n{steps} steps, {repeats} repeats; ratio: loop time over that of the same repeat's run without --live "
          "(rerun: without the viewer), median [min, max]; CPU while the loop ran, % of a core (median)")
    print(f"{'variant':8s} {'loop µs/step':>13s} {'ratio':>22s} {'in write':>9s} {'in mcap':>8s} {'sim':>5s} "
          f"{'mcap':>5s} {'live':>5s} {'client':>6s} {'sent':>8s} {'dropped':>8s} {'client got':>11s}  same messages")
    ratios: dict[str, list[float]] = {}
    for v, rs in results.items():
        ratios[v] = [r["loop"] / r["base"] for r in rs]
        last = rs[-1]
        got = last.get("client") or {}

        def cpu(key: str, rs: list[dict] = rs) -> str:
            values = [r["cpu"][key] for r in rs if key in r["cpu"]]
            return f"{100 * statistics.median(values):5.0f}" if values else f"{'-':>5s}"

        spread = f"{statistics.median(ratios[v]):.3f} [{min(ratios[v]):.2f}, {max(ratios[v]):.2f}]"
        print(f"{v:8s} {statistics.median(r['loop'] for r in rs) / steps * 1e6:13.1f} {spread:>22s} "
              f"{statistics.median(r['in_write'] for r in rs) / steps * 1e6:9.2f} "
              f"{statistics.median(r['in_mcap'] for r in rs) / steps * 1e6:8.2f} {cpu('sim')} {cpu('mcap')} "
              f"{cpu('live')} {cpu('client'):>6s} {last.get('sent', '-'):>8} {last.get('dropped', '-'):>8} "
              f"{got.get('messages', got.get('closed', '-')):>11}  "
              f"{all(r['messages'] == ref for r in rs) and all(r['status'] == 'complete' for r in rs)}")
        for note in sorted({n for r in rs for n in r.get("notes", [])}):
            print(f"         {note}")
    print("\nloop µs/step of each repeat's run:")
    for v, rs in results.items():
        print(f"  runs of {v + ':':8s} " + " ".join(f"{r['loop'] / steps * 1e6:5.1f}" for r in rs))
    if "client" in ratios:
        extra = statistics.median(ratios["client"]) - 1
        print(f"\ntarget: ≤ 10 % extra loop time with a client that keeps up: "
              f"{'met' if extra <= 0.10 else 'MISSED'} ({100 * extra:+.1f} %)")


if __name__ == "__main__":
    main()
