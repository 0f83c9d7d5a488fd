"""Cost of the recorders (MCAP, Rerun) as a share of the closed loop (docs/design.md §6).

    python benchmarks/recorders.py                 # 60 s, 1 kHz darc run on ur5, 3 repeats
    python benchmarks/recorders.py --duration 10 --repeats 5

Each variant runs in its own subprocess (so peak memory is that variant's alone):
``loop`` is ``simulate()`` with no files, ``mcap`` / ``rrd`` / ``both`` are
``record_run()`` with those recorders. Reported per variant, median over the
repeats: the loop's wall time (µs per step; the recorders' in-loop work is inside
it), the whole run's wall time (start-up and finalization added), each recorder's
extra time as a share of the loop alone (in-loop: loop time; whole run:
``record_run`` against ``simulate``, both including the metrics), the recorders' CPU
time per step in all processes (the work done, whatever core it ran on: the number
that does not depend on how busy the VM is), the run folder's
size, the peak RSS of the simulating process, of the largest writer process
(sampled from /proc every 20 ms) and the sum over all processes. Variants are
interleaved repeat by repeat, so a slow spell of the machine hits all of them alike
(on a 2-vCPU VM single runs of the bare loop vary by ±15%: use ≥ 3 repeats).

The lissajous path is 20 s long; for a 60 s run a copy of its spec with
``duration = 60`` (same amplitudes and frequencies, three times the periods) is
used, so the robot moves all the time instead of resting for the last 40 s.
Targets: both recorders ≤ 30% of the loop, folder ≤ 100 MB, peak memory ≤ 500 MB.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VARIANTS = ("loop", "mcap", "rrd", "both")
IN_PROCESS = ("mcap-inproc", "rrd-inproc", "both-inproc")  # process=False: everything in the simulating process

CHILD = r"""
import json, os, resource, sys, threading, time
from pathlib import Path
from darc_cli.simulation import prepare, simulate
from darc_cli.runs import record_run
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.rerun import RerunRecorder

variant, config, out = sys.argv[1], json.loads(sys.argv[2]), Path(sys.argv[3])
writers = {}  # pid -> peak VmRSS (MB) of this process's writer children, sampled every 20 ms


def sample():
    me = str(os.getpid())
    while True:
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            try:
                with open(f"/proc/{pid}/stat") as f:
                    if f.read().rsplit(")", 1)[1].split()[1] != me:
                        continue
                with open(f"/proc/{pid}/status") as f:
                    rss = next(int(line.split()[1]) for line in f if line.startswith("VmRSS"))
            except (OSError, StopIteration, IndexError):
                continue
            writers[pid] = max(writers.get(pid, 0.0), rss / 1024)
        time.sleep(0.02)


threading.Thread(target=sample, daemon=True).start()
kind, _, where = variant.partition("-")
proc = where != "inproc"
# built before prepare(), as `darc simulate` does: their writer processes start up meanwhile
recorders = ([McapRecorder(process=proc)] if kind in ("mcap", "both") else []) + (
    [RerunRecorder(process=proc)] if kind in ("rrd", "both") else [])
prep = prepare(config)  # reference precomputed (and cached) outside the timing
steps = prep.config.steps()
c0 = resource.getrusage(resource.RUSAGE_SELF)
t0 = time.perf_counter()
if variant == "loop":
    result = simulate(prep)
    loop, size = result.wall_time, 0
else:
    record = record_run(prep, recorders, root=out)
    loop = record.result.wall_time
    size = sum(f.stat().st_size for f in record.folder.iterdir())
wall = time.perf_counter() - t0
c1, ch = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = (c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime) + (ch.ru_utime + ch.ru_stime)  # + writers (reaped)
peak = c1.ru_maxrss / 1024  # MB (Linux: kB)
print(json.dumps({"loop": loop, "wall": wall, "cpu": cpu, "steps": steps, "size": size, "peak": peak,
                  "writer": max(writers.values(), default=0.0), "total": peak + sum(writers.values())}))
"""


def trajectory_for(duration: float, folder: Path) -> str:
    """``lissajous``, or a copy of its spec stretched to ``duration`` if that is longer."""
    spec = tomllib.loads((ROOT / "trajectories" / "lissajous.toml").read_text())
    if duration <= spec["duration"]:
        return "lissajous"
    text = (ROOT / "trajectories" / "lissajous.toml").read_text()
    lines = [f"duration = {duration:g}" if line.startswith("duration") else line for line in text.splitlines()]
    lines = [f'name = "lissajous-{duration:g}s"' if line.startswith("name") else line for line in lines]
    path = folder / f"lissajous-{duration:g}s.toml"
    path.write_text("\n".join(lines) + "\n")
    return str(path)


def run_variant(variant: str, config: dict, out: Path) -> dict:
    proc = subprocess.run([sys.executable, "-c", CHILD, variant, json.dumps(config), str(out)],
                          capture_output=True, text=True, cwd=ROOT, check=False)
    if proc.returncode != 0:
        raise SystemExit(f"{variant} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    parser.add_argument("--repeats", type=int, default=3, help="runs per variant; the median is reported")
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--in-process", action="store_true",
                        help="also measure the recorders with process=False (no writer processes)")
    args = parser.parse_args()
    variants = VARIANTS + (IN_PROCESS if args.in_process else ())
    with tempfile.TemporaryDirectory(prefix="darc-bench-") as tmp:
        tmpdir = Path(tmp)
        config = {"robot": args.robot, "controller": {"kind": "darc"}, "scenario": "payload",
                  "trajectory": trajectory_for(args.duration, tmpdir), "duration": args.duration}
        print(f"config: {json.dumps(config)}")
        run_variant("loop", config, tmpdir / "logs")  # warm-up: the reference cache, the OS file cache
        results: dict[str, list[dict]] = {v: [] for v in variants}
        for i in range(args.repeats):
            for variant in variants:
                results[variant].append(run_variant(variant, config, tmpdir / f"logs-{i}"))
        med = {v: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for v, rs in results.items()}
    steps = med["loop"]["steps"]
    base, base_wall = med["loop"]["loop"], med["loop"]["wall"]
    print(f"\n{steps:.0f} steps, median of {args.repeats}; costs relative to the loop alone "
          f"({base / steps * 1e6:.1f} µs/step)")
    print(f"{'variant':11s} {'loop µs/step':>13s} {'+loop %':>8s} {'run wall s':>11s} {'+wall %':>8s} "
          f"{'+CPU µs/step':>13s} {'folder MB':>10s} {'peak MB':>8s} {'writer MB':>10s} {'all MB':>7s}")
    for v in variants:
        m = med[v]
        print(f"{v:11s} {m['loop'] / steps * 1e6:13.1f} {100 * (m['loop'] / base - 1):8.1f} {m['wall']:11.2f} "
              f"{100 * (m['wall'] / base_wall - 1):8.1f} {(m['cpu'] - med['loop']['cpu']) / steps * 1e6:13.1f} "
              f"{m['size'] / 1e6:10.1f} {m['peak']:8.0f} "
              f"{m['writer']:10.0f} {m['total']:7.0f}")
    both = med["both"]
    ok = both["wall"] / base_wall - 1 <= 0.30, both["size"] <= 100e6, both["total"] <= 500
    print(f"\ntargets: both ≤ 30% of the loop: {'met' if ok[0] else 'MISSED'} "
          f"({100 * (both['wall'] / base_wall - 1):.1f}% of the run's wall time, "
          f"{100 * (both['loop'] / base - 1):.1f}% in-loop); "
          f"folder ≤ 100 MB: {'met' if ok[1] else 'MISSED'} ({both['size'] / 1e6:.1f} MB); "
          f"peak ≤ 500 MB: {'met' if ok[2] else 'MISSED'} ({both['total']:.0f} MB in all processes, "
          f"{both['peak']:.0f} MB the simulation's, {med['loop']['peak']:.0f} MB without recorders)")


if __name__ == "__main__":
    main()
