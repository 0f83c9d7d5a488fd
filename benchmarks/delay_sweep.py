"""Largest actuation delay each controller survives (docs/design.md §9).

    python benchmarks/delay_sweep.py [--robot ur5] [--scenario payload] [--delays 0 2 4 8 ...]

For each controller and delay (ms, whole control periods), one run of the scenario with
``plant.actuation_delay`` set; a run "survives" when it completes and its position RMS is
within ``--factor`` (default 2) of the same controller's run without delay. Prints the table
and the largest surviving delay per controller (the sweep is coarse: the true limit lies
between that delay and the next one tried).
"""

from __future__ import annotations

import argparse

from darc_cli.simulation import simulate

CONTROLLERS = ("pd", "nonlinear", "darc")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", default="ur5")
    parser.add_argument("--scenario", default="payload")
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--delays", type=float, nargs="+", default=[0, 2, 4, 6, 8, 12, 16, 24, 32])
    parser.add_argument("--factor", type=float, default=2.0)
    parser.add_argument("--encoder", choices=("link", "motor"), default=None, help="elasticity: encoder side")
    args = parser.parse_args()
    print(f"{args.robot}, {args.scenario}, {args.duration:g} s: position RMS [mm] per actuation delay [ms]")
    print(f"{'delay':>6s} " + " ".join(f"{c:>10s}" for c in CONTROLLERS))
    base: dict[str, float] = {}
    largest: dict[str, float | None] = dict.fromkeys(CONTROLLERS)
    alive = set(CONTROLLERS)
    for delay in args.delays:
        cells = []
        for kind in CONTROLLERS:
            if kind not in alive:
                cells.append(f"{'-':>10s}")
                continue
            plant: dict = {"actuation_delay": delay * 1e-3}
            if args.encoder:
                plant["elasticity"] = {"encoder": args.encoder}
            r = simulate({"robot": args.robot, "scenario": args.scenario, "duration": args.duration,
                          "controller": {"kind": kind}, "plant": plant})
            rms = r.metrics.position_rms_mm
            base.setdefault(kind, rms)
            ok = r.completed and rms <= args.factor * base[kind]
            cells.append(f"{rms:9.3f}{' ' if ok else '!'}")
            if ok:
                largest[kind] = delay
            else:
                alive.discard(kind)
        print(f"{delay:6g} " + " ".join(cells), flush=True)
    print("largest delay survived (ms): " + ", ".join(f"{k} {v:g}" for k, v in largest.items() if v is not None))


if __name__ == "__main__":
    main()
