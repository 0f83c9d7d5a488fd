"""What measured sensing costs per control step, compiled against its Python reference, in one process.

    python benchmarks/sensing.py [--robot ur5] [--duration 14] [--repeats 7]

Per scenario (nominal, payload, payload+disturbance; ``darc``): ``simulate(prep, keep_trace=False)``'s
``loop_time_s / steps`` (wall) and the thread's CPU time over the same call, scenarios interleaved in
each repeat; medians over repeats, and each scenario's ratio to ``payload`` paired per repeat (a change
of the machine's load between repeats cancels). The ``python sensing`` row is payload+disturbance with
the sensor model, the EE pose and the metrics' FK on their Python reference paths (the plant step and
controller still compiled): what measured sensing cost before it was compiled. The reference is cached
and outside the timing.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from contextlib import AbstractContextManager, nullcontext

from darc_cli import native
from darc_cli.simulation import Prepared, prepare, simulate

SCENARIOS = ("nominal", "payload", "payload+disturbance")
PYTHON_SENSING = "python sensing"


def python_sensing(prep: Prepared) -> Prepared:
    """``prep`` with its sensor model and EE pose on the Python reference paths (per step)."""
    plant = prep.plant
    sense = plant.sensing  # type: ignore[attr-defined]
    plant.measure = lambda k: sense.measure_python(k, plant.q, plant.v)  # type: ignore[method-assign]
    plant.ee_poses = None  # type: ignore[attr-defined]  # the loop then asks ee_pose each step
    return prep


def timed(prep: Prepared, context: Callable[[], AbstractContextManager[object]]) -> tuple[float, float]:
    """(wall µs, CPU µs) per control step of one streamed run."""
    c0 = time.thread_time()
    with context():  # python_only(): the metrics accumulator built inside uses the Python FK rows
        result = simulate(prep, keep_trace=False)
    cpu = time.thread_time() - c0
    return result.wall_time / result.steps_done * 1e6, cpu / result.steps_done * 1e6


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--duration", type=float, default=14.0)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    base = {"robot": args.robot, "controller": {"kind": "darc"}, "duration": args.duration}
    preps = {s: prepare(dict(base, scenario=s)) for s in SCENARIOS}
    preps[PYTHON_SENSING] = python_sensing(prepare(dict(base, scenario="payload+disturbance")))
    contexts = {s: nullcontext for s in SCENARIOS} | {PYTHON_SENSING: native.python_only}
    wall: dict[str, list[float]] = {s: [] for s in preps}
    cpu: dict[str, list[float]] = {s: [] for s in preps}
    for _ in range(args.repeats):
        for s, prep in preps.items():
            w, c = timed(prep, contexts[s])
            wall[s].append(w)
            cpu[s].append(c)
    print(native.status())
    print(f"{args.robot}, darc, {args.duration:g} s, median of {args.repeats}; µs per control step")
    print(f"{'scenario':22s} {'wall':>7s} {'× payload':>9s} {'cpu':>7s} {'× payload':>9s}")
    for s in preps:
        rw = statistics.median(a / b for a, b in zip(wall[s], wall["payload"], strict=True))
        rc = statistics.median(a / b for a, b in zip(cpu[s], cpu["payload"], strict=True))
        print(f"{s:22s} {statistics.median(wall[s]):7.1f} {rw:9.3f} {statistics.median(cpu[s]):7.1f} {rc:9.3f}")


if __name__ == "__main__":
    main()
