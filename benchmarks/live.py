"""Cost of watching a run live (issue 14: ≤ 10 % extra loop time with a client that keeps up).

    python benchmarks/live.py                   # 30 s darc run on ur5, 3 repeats
    python benchmarks/live.py --duration 60 --repeats 5
    python benchmarks/live.py --quick           # 1 s, 1 repeat: that every variant runs (no timing claims)

Each variant is one ``record_run`` in its own subprocess, interleaved repeat by
repeat; every variant records ``run.mcap`` (as ``darc simulate`` does), so the
extra cost is the live stream alone:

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

Reported per variant, medians over the repeats (µs per step): the loop's wall
time and its ratio to ``plain`` (``rerun``: to ``rrd``); the time the loop spent
in the live recorder's ``write`` (its copy into shared memory, and any wait for a
free slot while the live writer process is behind); the extra CPU time of the
simulating process, of its writer processes (the live server: encoding, the SDK's
sending) and of the client, over ``plain``'s; the live writer's count of
messages sent to subscribed channels and dropped; what the client received; and
whether the recorded messages (topic, log time, bytes of every message of
``run.mcap``) equal ``plain``'s. The machine may be busy (2 cores, other jobs):
read ratios, never absolute times; the client process competes for the same cores.
"""

from __future__ import annotations

import argparse
import asyncio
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

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("plain", "live", "client", "slow", "vanish")
RERUN = ("rrd", "rerun")
RERUN_PORT = 9876  # rerun.GrpcSink()'s default, where --live rerun's recorder sends

CHILD = r"""
import hashlib, json, os, resource, subprocess, sys, time
from pathlib import Path
from mcap.reader import make_reader
from darc_cli.simulation import prepare
from darc_cli.runs import record_run
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.live import FoxgloveLive
from darc_cli.recorders.rerun import RerunRecorder

variant, config, out, script, seconds = sys.argv[1], json.loads(sys.argv[2]), Path(sys.argv[3]), *sys.argv[4:6]
client = None
in_write = [0.0]


class Watched(FoxgloveLive):
    # the client connects and subscribes before the loop starts; the loop's time in write() is summed
    def start(self, ctx):
        global client
        super().start(ctx)
        if variant in ("client", "slow", "vanish"):
            client = subprocess.Popen([sys.executable, script, "--client", f"ws://{self.host}:{self.port}", variant,
                                       seconds], stdout=subprocess.PIPE, text=True)
            assert client.stdout.readline().strip() == "subscribed"
            time.sleep(0.5)  # the server has its subscriptions before the first block

    def write(self, trace, start, stop):
        t0 = time.perf_counter()
        super().write(trace, start, stop)
        in_write[0] += time.perf_counter() - t0


recorders = [McapRecorder()]
if variant in ("rrd", "rerun"):
    recorders.append(RerunRecorder(spawn=variant == "rerun"))
elif variant != "plain":
    recorders.append(Watched(port=0))
prep = prepare(config)
c0 = resource.getrusage(resource.RUSAGE_SELF)
record = record_run(prep, recorders, root=out)
c1 = resource.getrusage(resource.RUSAGE_SELF)
got = None
if client is not None:
    try:
        got = json.loads(client.communicate(timeout=60)[0].strip().splitlines()[-1])
    except Exception as err:
        client.kill()
        got = {"error": str(err)}
kids = resource.getrusage(resource.RUSAGE_CHILDREN)  # the writer processes and the client, reaped
digest = hashlib.sha256()
with open(record.folder / "run.mcap", "rb") as f:
    for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
        digest.update(ch.topic.encode() + m.log_time.to_bytes(8, "little") + m.data)
print(json.dumps({"loop": record.result.wall_time, "steps": prep.config.steps(), "in_write": in_write[0],
                  "cpu": c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime,
                  "children": kids.ru_utime + kids.ru_stime,
                  "client": got, "messages": digest.hexdigest(), "status": record.summary["status"]}))
"""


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


def run_variant(variant: str, config: dict, out: Path, seconds: float, env: dict[str, str]) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, variant, json.dumps(config), str(out), __file__,
                           f"{seconds:.3f}"], capture_output=True, text=True, cwd=ROOT, check=False, env=env)
    if proc.returncode != 0:
        raise SystemExit(f"{variant} failed:\n{proc.stderr[-3000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    counts = [line for line in proc.stderr.splitlines() if " dropped" in line and line.startswith("darc live:")]
    if counts:  # "darc live: N messages to subscribed channels, M dropped (…)"
        words = counts[-1].split()
        res["sent"], res["dropped"] = int(words[2]), int(words[7])
    res["notes"] = [line for line in proc.stderr.splitlines() if line.startswith("darc live:")
                    and "server on ws://" not in line and (line not in counts or "fell behind" in line)]
    return res


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=30.0, help="simulated seconds (default 30)")
    parser.add_argument("--repeats", type=int, default=3)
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
    env = dict(os.environ)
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
    config = {"robot": "ur5", "controller": {"kind": "darc"}, "scenario": "payload", "trajectory": "lissajous",
              "duration": args.duration}
    print(f"config: {json.dumps(config)}")
    try:
        with tempfile.TemporaryDirectory(prefix="darc-live-") as tmp:
            tmpdir = Path(tmp)
            seconds = 0.0  # --quick: vanish leaves as soon as it has subscribed
            if not args.quick:  # warm-up: the reference cache, the file cache; vanish reads for half the loop
                seconds = run_variant("plain", config, tmpdir / "warm", 0.0, env)["loop"] / 2
            results: dict[str, list[dict]] = {v: [] for v in variants}
            for i in range(args.repeats):
                for variant in variants:
                    results[variant].append(run_variant(variant, config, tmpdir / f"logs-{i}-{variant}", seconds,
                                                        env))
    finally:
        if viewer is not None:
            os.killpg(viewer.pid, signal.SIGTERM)
            viewer.wait(10)
    report(results, args.repeats)


def report(results: dict[str, list[dict]], repeats: int) -> None:
    steps = results["plain"][0]["steps"]
    med = {v: {k: statistics.median(r[k] for r in rs) for k in ("loop", "in_write", "cpu", "children")}
           for v, rs in results.items()}
    ref = results["plain"][0]["messages"]
    print(f"\n{steps} steps, median of {repeats}; loop time relative to the run without --live")
    print(f"{'variant':8s} {'loop µs/step':>13s} {'ratio':>7s} {'in write':>9s} {'+CPU sim':>9s} {'+CPU rest':>10s} "
          f"{'client CPU':>11s} {'sent':>9s} {'dropped':>9s} {'client got':>11s}  same messages")
    for v, rs in results.items():
        base = med["rrd" if v == "rerun" else "plain"]["loop"]
        last = rs[-1]
        got = last.get("client") or {}
        ref_v = med["rrd" if v == "rerun" else "plain"]
        client_cpu = statistics.median((r.get("client") or {}).get("cpu", 0.0) for r in rs)
        print(f"{v:8s} {med[v]['loop'] / steps * 1e6:13.1f} {med[v]['loop'] / base:7.3f} "
              f"{med[v]['in_write'] / steps * 1e6:9.2f} {(med[v]['cpu'] - ref_v['cpu']) / steps * 1e6:9.1f} "
              f"{(med[v]['children'] - ref_v['children']) / steps * 1e6 - client_cpu / steps * 1e6:10.1f} "
              f"{client_cpu / steps * 1e6:11.1f} {last.get('sent', '-'):>9} {last.get('dropped', '-'):>9} "
              f"{got.get('messages', got.get('closed', '-')):>11}  "
              f"{all(r['messages'] == ref for r in rs) and all(r['status'] == 'complete' for r in rs)}")
        for note in sorted({n for r in rs for n in r.get("notes", [])}):
            print(f"         {note}")
    if "client" in med:
        extra = med["client"]["loop"] / med["plain"]["loop"] - 1
        print(f"\ntarget: ≤ 10 % extra loop time with a client that keeps up: "
              f"{'met' if extra <= 0.10 else 'MISSED'} ({100 * extra:+.1f} %)")


if __name__ == "__main__":
    main()
