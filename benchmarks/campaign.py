"""Campaign throughput and overhead ("Performance").

    python benchmarks/campaign.py [--runs 40] [--duration 5] [--workers 1,2] [--no-ray]

Expands one campaign (DARC, payload+disturbance, ``--runs`` disturbance seeds of
``--duration`` s on the UR5), shares its reference through the disk cache as
``darc campaign run`` does, then times the executors alone on the same tasks:
runs/s, simulated s per wall s, and the parallel efficiency of N workers
(throughput_N / (N × throughput_1); target ≥ 0.9). Ray (a local Ray, 2 actors) is
timed the same way; its start-up is reported apart, and its overhead per task is its
extra wall time over the process pool's, per run. Per-run overhead: one 10 s run as a
campaign task (``run_task``: config, prepare, loop, metrics) against the loop time
``darc simulate --no-mcap --no-rrd`` reports for the same config (target ≤ 1.2×).

Timings on a shared machine are noisy: compare ratios measured in one invocation.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from darc_cli.campaigns.executors import ProcessExecutor, RayExecutor
from darc_cli.campaigns.expand import expand
from darc_cli.campaigns.run import share_references
from darc_cli.campaigns.spec import parse_spec
from darc_cli.campaigns.worker import Task, run_task


def _spec(runs: int, duration: float) -> object:
    return parse_spec({"name": "bench", "duration": duration, "robot": "ur5", "scenario": "payload+disturbance",
                       "controller": {"kind": "darc"}, "grid": {"seed": list(range(runs))}}, "benchmark")


def _timed(executor: object, tasks: list[Task]) -> tuple[float, int]:
    start = time.perf_counter()
    rows = list(executor.rows(tasks))  # type: ignore[attr-defined]
    wall = time.perf_counter() - start
    return wall, sum(r["status"] == "complete" for r in rows)


def _cli_loop_time(config_toml: str) -> float:
    from cost import simulate_process  # whole `darc simulate` processes, timed (benchmarks/cost.py)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "config.toml"
        path.write_text(config_toml)
        return simulate_process(["--config", str(path)], cache=None).loop


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=40)
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--workers", default="1,2", help="worker counts, comma-separated")
    parser.add_argument("--no-ray", action="store_true", help="skip the Ray backend")
    parser.add_argument("--overhead-duration", type=float, default=10.0, help="the per-run overhead run, s")
    args = parser.parse_args()
    runs = expand(_spec(args.runs, args.duration))  # type: ignore[arg-type]
    tasks = [Task(r.index, r.key, r.config_toml) for r in runs]
    share_references(runs)
    simulated = sum(r.duration for r in runs)
    print(f"{len(runs)} runs of {args.duration:g} s (UR5, darc, payload+disturbance); the machine may be shared: "
          "compare ratios, not absolute times")
    print(f"{'backend':8} {'workers':>7} {'wall [s]':>9} {'runs/s':>8} {'sim s/wall s':>13} {'efficiency':>10}")
    base = None
    walls: dict[tuple[str, int], float] = {}
    for n in (int(x) for x in args.workers.split(",")):
        wall, ok = _timed(ProcessExecutor(n), tasks)
        walls[("process", n)] = wall
        throughput = len(runs) / wall
        if n == 1:
            base = throughput
        eff = throughput / (n * base) if base else float("nan")
        print(f"{'process':8} {n:7d} {wall:9.2f} {throughput:8.3f} {simulated / wall:13.2f} {eff:10.2f}"
              f"{'' if ok == len(runs) else f'  ({len(runs) - ok} failed)'}")
    if not args.no_ray:
        import ray

        start = time.perf_counter()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        init = time.perf_counter() - start
        try:
            wall, ok = _timed(RayExecutor(2), tasks)
        finally:
            ray.shutdown()
        throughput = len(runs) / wall
        eff = throughput / (2 * base) if base else float("nan")
        print(f"{'ray':8} {2:7d} {wall:9.2f} {throughput:8.3f} {simulated / wall:13.2f} {eff:10.2f}")
        if ("process", 2) in walls:
            extra = (wall - walls[("process", 2)]) / len(runs) * 2  # per task on one of the 2 workers
            print(f"ray: start-up {init:.1f} s (not in its wall time); overhead per task vs the process pool "
                  f"{1e3 * extra:+.1f} ms")
    one = expand(parse_spec({"name": "one", "duration": args.overhead_duration, "robot": "ur5",
                             "scenario": "payload+disturbance", "controller": {"kind": "darc"}}, "benchmark"))[0]
    share_references([one])
    run_task(Task(0, one.key, one.config_toml))  # this process's robot and reference caches, as a worker's
    row = run_task(Task(0, one.key, one.config_toml))
    cli = _cli_loop_time(one.config_toml)
    print(f"per run ({args.overhead_duration:g} s): campaign task {row['wall_time_s']:.3f} s (its loop "
          f"{row['loop_time_s']:.3f} s); darc simulate --no-mcap --no-rrd loop {cli:.3f} s; "
          f"ratio {row['wall_time_s'] / cli:.2f} (target ≤ 1.2)")


if __name__ == "__main__":
    main()
