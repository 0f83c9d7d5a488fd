"""Reference precompute cost against the closed loop's own cost for the same run.

    python benchmarks/reference.py [--robot ur5] [--trajectory lissajous] [--duration 120] [--repeats 3]

A new reference (disk cache off, memory cache cleared: what the first run of a new
path, duration, robot or parameter set pays) is timed block by block as a run streams it,
then the warm loop of the same run (`darc` controller, ``payload+friction``, no recorders:
`darc_cli.loop.run_loop` on that reference held in memory, so nothing of the reference is
computed inside the loop) right after it; the ratio is the median of the pairs' ratios, so
a change in the machine's load between repeats cancels. Target: ≤ 1×. Cross-check: a whole
``darc simulate`` process on a new disk cache minus the same process again (warm), wall and
CPU (``benchmarks/cost.py``'s process timing).

The breakdown times the parts of the precompute one at a time on the same samples:
sampling and the resolution check, the sequential IK continuation (with how many samples
needed the full damped IK), the batched Pinocchio passes (J and FK at q_d, J̇ q̇, the
model terms Y_d and F_nom,d), the robust gains the `darc` controller builds from Y_d, and
the rest (NumPy batches: round trip, σ_min, rates, checks; Python) as total − parts. Each
part runs the implementation a run uses: compiled (darc_cli._native) where it is available.
Each part (and the total) is the faster of two runs, so a load spike moves the rest less.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from darc_cli import reference, reference_cache
from darc_cli.config import resolve_config
from darc_cli.control import build_controller
from darc_cli.control.robust import robust_gains
from darc_cli.loop import run_loop
from darc_cli.plants import build_plant
from darc_cli.simulation import Prepared, prepare
from darc_cli.taskspace import TaskSpaceModel
from darc_cli.trajectories import unresolved_motion

PARAMETERS = "payload+friction"


def pair(config: dict) -> tuple[float, float, int]:
    """(reference seconds, warm loop seconds, steps) of one new run.

    The loop runs on the reference just computed, held whole in memory (a warm run: nothing is
    computed or read inside it), so the denominator holds no part of the numerator.
    """
    reference.HELD.clear()
    small = prepare({**config, "duration": 0.01})  # resolves the robot and the rate, cheaply
    start = time.perf_counter()
    stream = reference.reference_stream(small.robot, config["trajectory"], small.config.rate, config["duration"],
                                        PARAMETERS)
    desired = stream.whole()
    t_ref = time.perf_counter() - start
    prep = warm(config, desired)
    cfg = prep.config
    start = time.perf_counter()
    trace = run_loop(prep.controller, prep.plant, cfg.steps(), cfg.rate, prep.inputs,
                     max_position_error=cfg.stop.max_position_error, max_rotation_error=cfg.stop.max_rotation_error)
    t_loop = time.perf_counter() - start
    assert trace.completed, trace.stop_reason
    return t_ref, t_loop, desired.steps


def warm(config: dict, desired: reference.DesiredTrajectory) -> Prepared:
    """``prepare(config)`` on a reference already held whole (as the run of a warm cache, or a second run)."""
    cfg, robot = resolve_config(None, config)
    held = reference.HeldReference(desired)
    controller = build_controller(robot, held, cfg.controller)
    plant = build_plant(robot, cfg, q0=desired.q_d[0] + np.array(cfg.plant.initial_offset))
    return Prepared(cfg, robot, held, controller, plant)


def processes(config: dict, repeats: int) -> tuple[float, float]:
    """Median (cold − warm) wall and CPU seconds of whole ``darc simulate`` processes (no recorders), paired."""
    from cost import flags, simulate_process  # the benchmark next door times whole processes

    walls, cpus = [], []
    with tempfile.TemporaryDirectory(prefix="darc-ref-") as tmp:
        for i in range(repeats):
            cache = Path(tmp) / f"cache-{i}"
            cold = simulate_process(flags(config), cache=cache)
            hot = simulate_process(flags(config), cache=cache)
            walls.append(cold.wall - hot.wall)
            cpus.append(cold.cpu - hot.cpu)
    return statistics.median(walls), statistics.median(cpus)


def _best(fn, runs: int = 2) -> float:  # type: ignore[no-untyped-def]
    """The faster of ``runs`` timings of ``fn()`` (s)."""
    best = float("inf")
    for _ in range(runs):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return best


def breakdown(config: dict) -> tuple[dict[str, float], int, int]:
    """Seconds per part of one precompute, the steps, and the samples that took the full IK."""
    prep = prepare({**config, "duration": 0.01})
    robot, rate = prep.robot, prep.config.rate
    traj, _ = reference.reference_for(robot, config["trajectory"])
    steps = round(config["duration"] * rate)
    samples = traj.sample(np.arange(steps) / rate)
    desired, bad = reference.compute_desired(robot, samples, PARAMETERS)
    assert bad is None, bad
    total = _best(lambda: reference.compute_desired(robot, samples, PARAMETERS))
    ts = TaskSpaceModel(robot)
    kin = reference.compiled_kernels(robot)  # None on the Python path
    full = 0
    ik = ts.ik

    def counted(*args, **kwargs):  # type: ignore[no-untyped-def]
        nonlocal full
        full += 1
        return ik(*args, **kwargs)

    ts.ik = counted  # type: ignore[method-assign]
    q = np.zeros_like(desired.q_d)
    Y, F = np.zeros_like(desired.Y_d), np.zeros_like(desired.F_nom_d)
    c = prep.config.controller
    parts = {
        "sampling + resolution check": _best(lambda: unresolved_motion(traj, traj.sample(np.arange(steps) / rate))),
        "IK continuation (sequential)": _best(
            lambda: reference.ik_block(ts, samples, robot.q_home, 0, steps, q, kin=kin), 1),
        "J, FK at q_d (Pinocchio loop)": _best(lambda: reference.kinematics(ts, desired.q_d, kin=kin)),
        "J̇q̇ (Pinocchio loop)": _best(lambda: reference.jdot_qdot(ts, desired.q_d, desired.qd_dot, kin=kin)),
        "Y_d, F_nom,d (Pinocchio loop + 1 solve)": _best(lambda: reference.model_terms(
            robot, desired.q_d, desired.qd_dot, desired.qd_ddot, 1.0 / rate, PARAMETERS, Y, F, kin=kin)),
    }
    parts["rest: NumPy batches, checks, Python"] = total - sum(v for k, v in parts.items() if not k.startswith("sampl"))
    parts["robust gains (controller build)"] = _best(lambda: robust_gains(
        desired.Y_d, np.array(c.theta_min), np.array(c.theta_max), np.array(c.delta_d), np.array(c.epsilon)))
    return parts, steps, full


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--scenario", default="payload")
    parser.add_argument("--trajectory", default="lissajous")
    parser.add_argument("--duration", type=float, default=120.0)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--no-breakdown", action="store_true", help="skip the part-by-part timing")
    parser.add_argument("--no-processes", action="store_true", help="skip the cold − warm process cross-check")
    args = parser.parse_args()
    os.environ[reference_cache.CACHE_ENV] = "off"  # every repeat computes a new reference, as a first run does
    config = {"robot": args.robot, "scenario": args.scenario, "trajectory": args.trajectory,
              "duration": args.duration, "controller": {"kind": "darc", "parameters": PARAMETERS}}
    pair({**config, "duration": min(args.duration, 0.2)})  # warm-up: imports, first Pinocchio calls
    refs, loops, ratios = [], [], []
    steps = 0
    for _ in range(args.repeats):
        t_ref, t_loop, steps = pair(config)
        refs.append(t_ref / steps)
        loops.append(t_loop / steps)
        ratios.append(t_ref / t_loop)
    print(f"reference precompute on {args.robot}, {args.scenario}/{args.trajectory}, {PARAMETERS}, "
          f"{steps} steps, cache off, median of {args.repeats}, {reference_cache.implementation().split(':')[0]}")
    print(f"reference {statistics.median(refs) * 1e6:8.1f} µs/step")
    print(f"loop      {statistics.median(loops) * 1e6:8.1f} µs/step  (darc, no recorders, warm: reference in memory)")
    ratio = statistics.median(ratios)
    print(f"ratio     {ratio:8.2f} × the loop  target ≤ 1×: {'met' if ratio <= 1.0 else 'MISSED'}")
    if not args.no_processes:
        wall, cpu = processes(config, args.repeats)
        loop = statistics.median(loops) * steps
        print(f"cross-check: cold − warm `darc simulate` process {wall:.2f} s wall, {cpu:.2f} s CPU: "
              f"{wall / loop:.2f} × the warm loop's wall")
    if not args.no_breakdown:
        parts, n, full = breakdown(config)
        total = sum(v for k, v in parts.items() if not k.startswith("robust"))
        print(f"breakdown, one precompute ({n} steps; {full} samples took the full damped IK):")
        for name, seconds in parts.items():
            print(f"  {name:42s} {seconds / n * 1e6:7.1f} µs/step  {100 * seconds / total:5.1f} %")


if __name__ == "__main__":
    main()
