"""What a user pays: whole `darc simulate` processes per scenario, with and without recorders, and a campaign.

    python benchmarks/cost.py [--robot ur5] [--duration 10] [--repeats 3] [--scenarios a,b] [--campaign PATH]

Per shipped scenario (every ``scenarios/*.toml``, or ``--scenarios``), a ``darc`` run of ``--duration`` s
on its own trajectory is run as the user runs it, ``darc simulate`` in a fresh process, on a warm
reference cache (a first run per scenario fills it): everything it pays per control step (start-up,
the reference fetched from the cache, the loop with its sensing, the metrics, the summary) with
``--no-mcap --no-rrd`` and with both recorders (their writer processes included). Wall time and CPU
time of the whole process tree (``getrusage(RUSAGE_CHILDREN)`` around each process: the recorders'
writers are its children, reaped), per simulated step; the two variants run back to back, their order
alternating per repeat, medians over the repeats. ``loop`` is the in-process loop's own wall time
(summary.json's ``loop_time_s``) per step, for scale.

Then the campaign (``campaigns/paper.toml`` unless ``--campaign``; ``--no-campaign`` skips it) as
``darc campaign run --workers 2`` on a new reference cache: its wall and CPU (process tree) per
simulated step, against the mean CPU cost of its loops (the rows' ``loop_cpu_s``), and where its CPU
went (environment.json's ``cost``). Targets: ≤ 30 s wall, CPU per step ≤ 1.3× the loops'.

The machine may be shared: compare the ratios measured in one invocation, not absolute times.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@dataclass(frozen=True)
class Timed:
    """A whole process (tree): wall and CPU seconds, the steps it simulated, its loop's own seconds."""

    wall: float
    cpu: float
    steps: int
    loop: float


def children_cpu() -> float:
    """CPU seconds of this process's reaped children (and theirs) so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def timed_process(argv: list[str], *, cache: Path | None = None) -> tuple[float, float]:
    """(wall, CPU) of one process tree; ``cache`` is its DARC_CACHE_DIR."""
    env = dict(os.environ)
    if cache is not None:
        env["DARC_CACHE_DIR"] = str(cache)
    cpu0, wall0 = children_cpu(), time.perf_counter()
    done = subprocess.run(argv, capture_output=True, text=True, env=env, cwd=ROOT, check=False)
    wall, cpu = time.perf_counter() - wall0, children_cpu() - cpu0
    if done.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed:\n{done.stderr[-2000:]}")
    return wall, cpu


def flags(config: dict) -> list[str]:
    """``darc simulate`` flags for a config dict of robot, scenario, trajectory, duration, controller."""
    out = ["--robot", config["robot"], "--scenario", config["scenario"], "--duration", str(config["duration"])]
    if config.get("trajectory"):
        out += ["--trajectory", config["trajectory"]]
    controller = config.get("controller", {})
    out += ["--controller", controller.get("kind", "darc")]
    if controller.get("parameters"):
        out += ["--parameters", controller["parameters"]]
    return out


def simulate_process(args: list[str], *, cache: Path | None, recorders: bool = False) -> Timed:
    """One ``darc simulate`` process with ``args`` (flags, or ``--config PATH``), timed whole."""
    with tempfile.TemporaryDirectory(prefix="darc-cost-") as out:
        extra = [] if recorders else ["--no-mcap", "--no-rrd"]
        wall, cpu = timed_process([sys.executable, "-m", "darc_cli", "simulate", *args, *extra, "--quiet",
                                   "--out", out], cache=cache)
        (summary,) = Path(out).glob("*/summary.json")
        data = json.loads(summary.read_text(encoding="utf-8"))
    return Timed(wall, cpu, int(data["steps"]), float(data["loop_time_s"]))


def shipped_scenarios() -> list[str]:
    from darc_cli.config import scenarios_dir

    return sorted(p.stem for p in scenarios_dir().glob("*.toml"))


def scenario_table(robot: str, scenarios: list[str], duration: float, repeats: int, cache: Path) -> None:
    per: dict[str, dict[bool, list[Timed]]] = {s: {False: [], True: []} for s in scenarios}
    for s in scenarios:  # warm-up: the reference cache, the OS file cache
        simulate_process(flags({"robot": robot, "scenario": s, "duration": duration}), cache=cache)
    for i in range(repeats):
        for s in scenarios:
            args = flags({"robot": robot, "scenario": s, "duration": duration})
            for rec in ((False, True) if i % 2 == 0 else (True, False)):
                per[s][rec].append(simulate_process(args, cache=cache, recorders=rec))
    print(f"darc simulate on {robot}, darc, {duration:g} s per run, warm reference cache, median of {repeats} "
          "(µs per control step, whole process tree)")
    print(f"{'scenario':28s} {'loop':>7s} {'wall':>7s} {'CPU':>7s} {'wall rec':>9s} {'CPU rec':>8s} "
          f"{'× wall':>7s} {'× CPU':>6s}")
    for s in scenarios:
        bare, rec = per[s][False], per[s][True]
        steps = bare[0].steps
        med = {k: statistics.median(getattr(t, k) for t in bare) / steps * 1e6 for k in ("loop", "wall", "cpu")}
        rmed = {k: statistics.median(getattr(t, k) for t in rec) / steps * 1e6 for k in ("wall", "cpu")}
        xw = statistics.median(r.wall / b.wall for b, r in zip(bare, rec, strict=True))
        xc = statistics.median(r.cpu / b.cpu for b, r in zip(bare, rec, strict=True))
        print(f"{s:28s} {med['loop']:7.1f} {med['wall']:7.1f} {med['cpu']:7.1f} {rmed['wall']:9.1f} "
              f"{rmed['cpu']:8.1f} {xw:7.2f} {xc:6.2f}")


def campaign(spec: Path, workers: int) -> None:
    with tempfile.TemporaryDirectory(prefix="darc-cost-campaign-") as tmp:
        out = Path(tmp) / "campaign"
        wall, cpu = timed_process([sys.executable, "-m", "darc_cli", "campaign", "run", str(spec), "--workers",
                                   str(workers), "--out", str(out), "--quiet"], cache=Path(tmp) / "cache")
        cost = json.loads((out / "environment.json").read_text())["cost"]
    steps = cost["steps"]
    loop = cost["tasks_loop_cpu_s"] / steps * 1e6
    per = cpu / steps * 1e6
    print(f"\ncampaign {spec.name} on {workers} workers, new reference cache: {steps} steps; wall {wall:.1f} s, "
          f"CPU {cpu:.1f} s (process tree); {wall / steps * 1e6:.1f} µs wall and {per:.1f} µs CPU per step, "
          f"loops {loop:.1f} µs CPU per step: CPU {per / loop:.2f} × the loops'")
    parts = {"parent start-up (interpreter, imports)": "parent_start_cpu_s",
             "parent: references shared": "parent_references_cpu_s",
             "parent: bookkeeping": "parent_bookkeeping_cpu_s", "workers: start-up (imports)": "workers_startup_cpu_s",
             "tasks: loops": "tasks_loop_cpu_s", "representatives recorded again": "representatives_cpu_s"}
    print(f"where the CPU went (environment.json cost; {cost.get('workers_started')} worker processes):")
    for name, key in parts.items():
        print(f"  {name:40s} {cost.get(key, 0.0):8.2f} s")
    other = cost["tasks_cpu_s"] - cost["tasks_loop_cpu_s"]
    print(f"  {'tasks: prepare, metrics, row':40s} {other:8.2f} s")
    print(f"  {'total (ledger)':40s} {cost['total_cpu_s']:8.2f} s   (process tree {cpu:.2f} s)")
    print(f"targets: ≤ 30 s wall: {'met' if wall <= 30 else 'MISSED'}; CPU per step ≤ 1.3× the loops': "
          f"{'met' if per / loop <= 1.3 else 'MISSED'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--scenarios", default="", help="comma-separated (default: every shipped scenario)")
    parser.add_argument("--campaign", type=Path, default=ROOT / "campaigns" / "paper.toml")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--no-campaign", action="store_true")
    parser.add_argument("--no-scenarios", action="store_true")
    args = parser.parse_args()
    scenarios = [s for s in args.scenarios.split(",") if s] or shipped_scenarios()
    print("the machine may be shared: compare ratios, not absolute times")
    if not args.no_scenarios:
        with tempfile.TemporaryDirectory(prefix="darc-cost-cache-") as cache:
            scenario_table(args.robot, scenarios, args.duration, args.repeats, Path(cache))
    if not args.no_campaign:
        campaign(args.campaign, args.workers)


if __name__ == "__main__":
    main()
