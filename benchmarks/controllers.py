"""Per-step cost of every controller on the interface, and of a plugin against the built-in it copies.

    python benchmarks/controllers.py [--robot ur5] [--repeats 7] [--duration 3]

For each built-in: the median wall time per control step of the real loop (``run_loop``) and its
ratio to DARC's, each repeat paired with a DARC run right after it (a change in the machine's load
cancels). Then ``benchmarks/trivial_law.py:TrivialPD`` — the built-in PD's law as a Python plugin,
checked every step like any plugin — paired with the built-in PD: the plugin's speed as a fraction
of the built-in's (target ≥ 0.9, docs/controllers.md).
"""

from __future__ import annotations

import argparse
import statistics
from pathlib import Path

from closed_loop import loop_time

from darc_cli.control import BUILTINS

PLUGIN = f"{Path(__file__).with_name('trivial_law.py')}:TrivialPD"


def per_step(config: dict) -> float:
    """Seconds per step of one run's loop (closed_loop.py's measure; the reference is cached)."""
    elapsed, steps = loop_time(config)
    return elapsed / steps


def paired(a: dict, b: dict, repeats: int) -> tuple[float, float, float]:
    """(median s/step of a, of b, median of the per-repeat ratios a/b)."""
    per_step(a), per_step(b)  # warm-up: the reference cache, imports
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(per_step(a))
        tb.append(per_step(b))
    return statistics.median(ta), statistics.median(tb), statistics.median(x / y for x, y in zip(ta, tb, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--scenario", default="payload")
    parser.add_argument("--duration", type=float, default=3.0)
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()
    base = {"robot": args.robot, "scenario": args.scenario, "duration": args.duration}
    darc = {**base, "controller": {"kind": "darc"}}
    print(f"controllers on {args.robot}, {args.scenario}, {args.duration:g} s at 1 kHz, median of {args.repeats} "
          "paired repeats")
    print(f"{'controller':16s} {'µs/step':>8s} {'× darc':>7s}")
    for kind in BUILTINS:
        t, _, ratio = paired({**base, "controller": {"kind": kind}}, darc, args.repeats)
        print(f"{kind:16s} {t * 1e6:8.1f} {ratio:7.2f}")
    t_plugin, t_pd, ratio = paired({**base, "controller": {"kind": PLUGIN}}, {**base, "controller": {"kind": "pd"}},
                                   args.repeats)
    speed = 1.0 / ratio
    print(f"plugin TrivialPD {t_plugin * 1e6:.1f} µs/step, built-in pd {t_pd * 1e6:.1f} µs/step: plugin speed "
          f"{speed:.2f}× the built-in's (target ≥ 0.9: {'met' if speed >= 0.9 else 'MISSED'})")


if __name__ == "__main__":
    main()
