"""Peak memory and time of ``darc simulate`` against the run's duration.

    python benchmarks/scale.py                                   # 10 s … 1 h, figure docs/figures/scale.png
    python benchmarks/scale.py --durations 10 30 60 120
    python benchmarks/scale.py --quick                           # 2 s and 5 s: a smoke test

Each duration is one ``darc simulate --robot ur5 --duration D`` (default scenario,
controller and trajectory, both recorders: run.mcap and run.rrd), in its own
subprocess, driven only through the CLI. While it runs, the RSS of the whole
process tree (the simulation and its writer children) is read from /proc every
``--interval`` seconds (default 25 ms). Reported per duration: the peak over all
processes (the RSS summed over the tree at each sample, then the largest sum), the
peak of the simulation alone and of each writer process (``VmHWM``: the kernel's own
high-water mark, exact), the command's wall time, the loop's µs per step (from the
run's summary.json), the whole command's µs per step and the run folder's size.

Writers are told apart by the libraries they map: the Rerun writer the Rerun SDK,
the MCAP writer python-zstandard. The sum counts shared pages (the shared-memory
slots the simulation hands its blocks through) once per process that maps them, as
``benchmarks/recorders.py`` does.

The reference cache is off (``DARC_CACHE_DIR=off``) so every run pays the same
precompute as the first run of a new duration does; the wall time includes it (the
loop's µs per step does not). Run folders go to a temporary folder, deleted after
each run (``--keep DIR`` keeps them there): a 1 h run writes ≈ 6 GB.

Targets: the peak of the 3600 s run ≤ 1 GB over all processes, and
within 10 % of the 60 s run's peak (flat memory); time linear in the duration.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DURATIONS = (10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0)
QUICK = (2.0, 5.0)
ROLES = ("simulation", "mcap", "rerun")
GB = 1024.0  # MB (MiB, as VmRSS in kB / 1024)


@dataclass
class Sample:
    """What one run cost."""

    duration: float
    steps: int = 0
    wall: float = 0.0  # s, the whole command
    loop: float = 0.0  # s, the loop alone (summary.json)
    folder: float = 0.0  # bytes
    total: float = 0.0  # MB, the largest sum of RSS over the process tree
    peaks: dict[str, float] = field(default_factory=dict)  # role → MB (VmHWM)
    status: str = ""


def _children(pid: int) -> list[int]:
    """Direct children of ``pid`` (every thread's ``children`` list)."""
    out: list[int] = []
    try:
        tasks = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tasks:
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out.extend(int(c) for c in f.read().split())
        except OSError:
            continue
    return out


def _status(pid: int) -> tuple[float, float] | None:
    """(VmRSS, VmHWM) in MB, or None once the process is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            fields = dict(line.split(":", 1) for line in f if line.startswith(("VmRSS", "VmHWM")))
        return int(fields["VmRSS"].split()[0]) / 1024, int(fields["VmHWM"].split()[0]) / 1024
    except (OSError, KeyError, ValueError):
        return None


def _cmdline(pid: int) -> bytes:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return f.read()
    except OSError:
        return b""


def _role(pid: int) -> str | None:
    """``rerun`` or ``mcap`` for a writer process once it has loaded its libraries; None until then."""
    try:
        with open(f"/proc/{pid}/maps") as f:
            maps = f.read()
    except OSError:
        return None
    if "rerun_bindings" in maps:
        return "rerun"
    if "zstandard" in maps:
        return "mcap"
    return None


class Sampler:
    """Samples the RSS of a process and its descendants from /proc on a thread."""

    def __init__(self, pid: int, interval: float) -> None:
        self.pid, self.interval = pid, interval
        self.total = 0.0
        self.hwm: dict[int, float] = {}
        self.roles: dict[int, str] = {pid: "simulation"}
        self.started: set[int] = {pid}  # children seen after their exec (before it, a fork is the parent's image)
        self._stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            self.sample()
            self._stop.wait(self.interval)

    def sample(self) -> None:
        tree, todo = [], [(self.pid, 0)]
        while todo:
            pid, parent = todo.pop()
            tree.append((pid, parent))
            todo.extend((child, pid) for child in _children(pid))
        total = 0.0
        for pid, parent in tree:
            # a child between fork and exec runs its parent's image (its pages are counted there): skipped until
            # its command line is its own (read now: right after Popen the root may not have exec'd yet either)
            if pid not in self.started:
                cmdline = _cmdline(pid)
                if not cmdline or cmdline == _cmdline(parent):
                    continue
                self.started.add(pid)
            got = _status(pid)
            if got is None:
                continue
            rss, hwm = got
            total += rss
            self.hwm[pid] = max(self.hwm.get(pid, 0.0), hwm)
            if pid not in self.roles and (role := _role(pid)) is not None:
                self.roles[pid] = role
        self.total = max(self.total, total)

    def stop(self) -> None:
        self._stop.set()
        self.thread.join()

    def peaks(self) -> dict[str, float]:
        """role → the largest VmHWM of a process in that role (``other``: children not told apart)."""
        out: dict[str, float] = {}
        for pid, hwm in self.hwm.items():
            role = self.roles.get(pid, "other")
            out[role] = max(out.get(role, 0.0), hwm)
        return out


def run_one(duration: float, out: Path, *, robot: str, interval: float, extra: list[str]) -> Sample:
    """One ``darc simulate`` of ``duration`` seconds, its memory sampled throughout."""
    out.mkdir(parents=True, exist_ok=True)
    env = os.environ | {"DARC_CACHE_DIR": "off"}
    cmd = [sys.executable, "-m", "darc_cli", "simulate", "--robot", robot, "--duration", f"{duration:g}",
           "--out", str(out), "--quiet", *extra]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    sampler = Sampler(proc.pid, interval)
    stdout, stderr = proc.communicate()
    wall = time.perf_counter() - t0
    sampler.stop()
    if proc.returncode != 0:
        raise SystemExit(f"darc simulate --duration {duration:g} failed (exit {proc.returncode}):\n"
                         f"{(stderr or stdout)[-2000:]}")
    folders = sorted(p for p in out.iterdir() if (p / "summary.json").is_file())
    if not folders:
        raise SystemExit(f"darc simulate --duration {duration:g} wrote no run folder in {out}")
    folder = folders[-1]
    summary = json.loads((folder / "summary.json").read_text())
    return Sample(duration=duration, steps=int(summary.get("steps", 0)), wall=wall,
                  loop=float(summary.get("loop_time_s", 0.0)),
                  folder=float(sum(f.stat().st_size for f in folder.iterdir() if f.is_file())),
                  total=sampler.total, peaks=sampler.peaks(), status=str(summary.get("status", "")))


def table(samples: list[Sample]) -> str:
    head = (f"{'duration s':>10s} {'steps':>8s} {'wall s':>8s} {'loop µs/step':>12s} {'wall µs/step':>12s} "
            f"{'folder MB':>10s} {'sim MB':>7s} {'mcap MB':>8s} {'rerun MB':>9s} {'all MB':>7s}")
    lines = [head]
    for s in samples:
        per = 1e6 / max(s.steps, 1)
        lines.append(f"{s.duration:10g} {s.steps:8d} {s.wall:8.2f} {s.loop * per:12.1f} {s.wall * per:12.1f} "
                     f"{s.folder / 1e6:10.1f} {s.peaks.get('simulation', 0.0):7.0f} {s.peaks.get('mcap', 0.0):8.0f} "
                     f"{s.peaks.get('rerun', 0.0):9.0f} {s.total:7.0f}")
    return "\n".join(lines)


def targets(samples: list[Sample]) -> list[str]:
    """The two memory targets, met or MISSED, or why they were not measured."""
    by = {s.duration: s for s in samples}
    out = []
    if 3600.0 in by:
        peak = by[3600.0].total
        out.append(f"target: peak of 3600 s ≤ 1 GB over all processes: {'met' if peak <= GB else 'MISSED'} "
                   f"({peak:.0f} MB)")
    else:
        out.append("target: peak of 3600 s ≤ 1 GB over all processes: not measured (no 3600 s run)")
    if 3600.0 in by and 60.0 in by:
        ratio = by[3600.0].total / by[60.0].total - 1
        out.append(f"target: peak of 3600 s within 10 % of the 60 s peak: {'met' if abs(ratio) <= 0.10 else 'MISSED'}"
                   f" ({100 * ratio:+.1f} %: {by[3600.0].total:.0f} MB against {by[60.0].total:.0f} MB)")
    else:
        out.append("target: peak of 3600 s within 10 % of the 60 s peak: not measured (needs 60 and 3600 s runs)")
    if len(samples) >= 2:  # growth between the shortest and the longest run, whatever was measured
        a, b = samples[0], samples[-1]
        slope = (b.total - a.total) / (b.duration - a.duration)
        out.append(f"memory growth {a.duration:g} s → {b.duration:g} s: {slope:.2f} MB per simulated second "
                   f"({a.total:.0f} → {b.total:.0f} MB); wall time {a.wall:.1f} → {b.wall:.1f} s "
                   f"(×{b.wall / max(a.wall, 1e-9):.1f} for ×{b.duration / a.duration:g} the duration)")
    return out


def figure(samples: list[Sample], path: Path) -> None:
    """Peak memory (left) and wall time (right) against the duration, log-x."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = [s.duration for s in samples]
    fig, (mem, wall) = plt.subplots(1, 2, figsize=(11, 4.2))
    mem.plot(d, [s.total for s in samples], "o-", color="k", label="all processes")
    for role, style in (("simulation", "s--"), ("mcap", "^--"), ("rerun", "v--")):
        mem.plot(d, [s.peaks.get(role, 0.0) for s in samples], style, label=f"{role} writer"
                 if role != "simulation" else "simulation", alpha=0.8)
    mem.axhline(GB, color="tab:red", lw=1, ls=":", label="1 GB")
    mem.set(xscale="log", xlabel="simulated duration (s)", ylabel="peak RSS (MB)", ylim=(0, None),
            title="peak memory")
    mem.legend(fontsize=8)
    wall.plot(d, [s.wall for s in samples], "o-", color="k", label="darc simulate (wall)")
    wall.plot(d, [s.loop for s in samples], "s--", label="the loop (summary.json)", alpha=0.8)
    longest = samples[-1]
    wall.plot(d, [longest.wall * x / longest.duration for x in d], ":", color="grey", label="∝ duration")
    wall.set(xscale="log", yscale="log", xlabel="simulated duration (s)", ylabel="time (s)",
             title="wall time (log-log: slope 1 is linear)")
    wall.legend(fontsize=8)
    fig.suptitle("darc simulate --robot ur5 (default scenario, run.mcap + run.rrd)", fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--durations", type=float, nargs="+", default=list(DURATIONS), metavar="S",
                        help="simulated seconds, one run each (default 10 30 60 120 300 600 1800 3600)")
    parser.add_argument("--quick", action="store_true", help="2 s and 5 s only: a smoke test")
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--interval", type=float, default=0.025, help="seconds between /proc samples")
    parser.add_argument("--figure", type=Path, default=ROOT / "docs" / "figures" / "scale.png",
                        help="where the figure goes (default docs/figures/scale.png)")
    parser.add_argument("--json", type=Path, help="also write the numbers as JSON")
    parser.add_argument("--keep", type=Path, help="keep the run folders in this folder")
    parser.add_argument("--from-json", type=Path, metavar="PATH",
                        help="run nothing: the table, targets and figure of numbers an earlier --json wrote")
    parser.add_argument("extra", nargs="*", help="after --: more `darc simulate` options")
    args = parser.parse_args()
    durations = sorted(set(QUICK if args.quick else args.durations))
    if any(not (d > 0) for d in durations):
        parser.error("--durations must be positive seconds")
    if args.from_json:
        report([Sample(**s) for s in json.loads(args.from_json.read_text())], args)
        return
    samples = []
    print(f"darc simulate --robot {args.robot} {' '.join(args.extra)} (both recorders), "
          f"durations {' '.join(f'{d:g}' for d in durations)} s", flush=True)
    for d in durations:
        with tempfile.TemporaryDirectory(prefix="darc-scale-") as tmp:
            out = args.keep / f"{d:g}s" if args.keep else Path(tmp)
            samples.append(run_one(d, out, robot=args.robot, interval=args.interval, extra=args.extra))
            if not args.keep:
                shutil.rmtree(out, ignore_errors=True)
        s = samples[-1]
        print(f"  {d:g} s: {s.wall:.1f} s wall, {s.total:.0f} MB peak over all processes ({s.status})", flush=True)
    if args.json:
        args.json.write_text(json.dumps([asdict(s) for s in samples], indent=1) + "\n")
    report(samples, args)


def report(samples: list[Sample], args: argparse.Namespace) -> None:
    print()
    print(table(samples))
    print()
    for line in targets(samples):
        print(line)
    figure(samples, args.figure)
    print(f"figure: {args.figure}")


if __name__ == "__main__":
    main()
