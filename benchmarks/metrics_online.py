"""Cost of the online metrics: MetricsAccumulator fed a run window by window, per step,
against the closed loop's own cost per step, for ideal and measured (FK per row) sensing.

    python benchmarks/metrics_online.py [--duration 60] [--block 1000]
"""

from __future__ import annotations

import argparse
import time
from dataclasses import fields

import numpy as np

from darc_cli.loop import Trace
from darc_cli.metrics import compute_metrics
from darc_cli.metrics_online import MetricsAccumulator
from darc_cli.simulation import simulate
from darc_cli.window import InputWindow, desired_rows

CASES = {
    "ideal (payload, darc)": {"scenario": "payload"},
    "measured (payload+disturbance, darc)": {"scenario": "payload+disturbance"},
}


def _window(trace: Trace, k0: int, k1: int) -> Trace:
    arrays = {f.name: getattr(trace, f.name)[k0:k1] for f in fields(trace)
              if isinstance(getattr(trace, f.name), np.ndarray) and f.name not in ("theta_min", "theta_max", "control")}
    return Trace(**arrays, parameter_names=trace.parameter_names, theta_min=trace.theta_min,
                 theta_max=trace.theta_max, steps_done=k1 - k0, k0=k0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per case")
    parser.add_argument("--block", type=int, default=1000, help="window length, steps")
    args = parser.parse_args()
    print(f"{'case':40s} {'loop µs/step':>12s} {'add µs/step':>12s} {'ratio':>6s} {'result ms':>10s} "
          f"{'whole ms':>9s} {'scratch B/step':>14s} same")
    for name, cfg in CASES.items():
        result = simulate({**cfg, "duration": args.duration})
        trace, desired, n = result.trace, result.desired, result.trace.steps_done
        windows = [(_window(trace, k, min(n, k + args.block)),
                    InputWindow(k, desired_rows(desired, k, min(n, k + args.block)), trace.theta_true[k:k + args.block],
                                trace.d[k:k + args.block])) for k in range(0, n, args.block)]
        ideal = bool(np.array_equal(trace.q, trace.q_meas) and np.array_equal(trace.v, trace.v_meas))
        with MetricsAccumulator(result.robot, trace.parameter_names, trace.theta_min, trace.theta_max,
                                rate=result.config.rate, steps=n, ideal_sensing=ideal) as acc:
            start = time.perf_counter()
            for tw, iw in windows:
                acc.add(tw, iw, tw.steps_done)
            added = time.perf_counter() - start
            start = time.perf_counter()
            online = acc.result()
            read_back = time.perf_counter() - start
            per_step_bytes = acc.scratch_bytes / n
        start = time.perf_counter()
        whole = compute_metrics(result.robot, trace, desired)
        whole_s = time.perf_counter() - start
        loop_us, add_us = 1e6 * result.wall_time / n, 1e6 * added / n
        same = repr(online.to_dict()) == repr(whole.to_dict())
        print(f"{name:40s} {loop_us:12.2f} {add_us:12.2f} {add_us / loop_us:6.2f} {1e3 * read_back:10.1f} "
              f"{1e3 * whole_s:9.1f} {per_step_bytes:14.0f} {same}")


if __name__ == "__main__":
    main()
