"""The benchmark scripts run and print what the README quotes (a smoke test: no timing is asserted)."""

from __future__ import annotations

import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _run(script: str, *args: str) -> str:
    done = subprocess.run([sys.executable, str(BENCHMARKS / script), *args], capture_output=True, text=True,
                          timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    return done.stdout


def test_closed_loop_benchmark_reports_every_controller_against_the_floor() -> None:
    out = _run("closed_loop.py", "--duration", "0.2", "--repeats", "1", "--breakdown")
    assert re.search(r"floor \(RK4, 4× pin\.aba per step\):\s+[\d.]+ µs/step", out)
    for kind in ("pd", "nonlinear", "computed-torque", "darc"):
        row = re.search(rf"^{re.escape(kind)}\s+([\d.]+)\s+(\d+)\s+([\d.]+)$", out, re.MULTILINE)
        assert row, f"no row for {kind} in:\n{out}"
        per_step, ratio = float(row[1]), float(row[3])
        assert per_step > 0 and math.isfinite(ratio) and ratio > 0
    assert re.search(r"^native plant step: ", out, re.MULTILINE)
    for kind in ("pd", "computed-torque"):
        row = re.search(rf"^mujoco-{re.escape(kind)}\s+([\d.]+)\s+([\d.]+)$", out, re.MULTILINE)
        assert row and float(row[1]) > 0 and float(row[2]) > 0, f"no MuJoCo loop row for {kind} in:\n{out}"
    if "before (pure-Python" in out:  # the compiled step is built: before → after for every controller
        for kind in ("pd", "nonlinear", "computed-torque", "darc"):
            assert re.search(rf"^  {re.escape(kind)}(\s+[\d.]+){{5}}$", out, re.MULTILINE), out
        assert re.search(r"^targets: darc ≤ 20 µs/step", out, re.MULTILINE)
    parts = dict(re.findall(r"(total|controller|plant|saturation|loop) (-?[\d.]+)", out))
    assert set(parts) == {"total", "controller", "plant", "saturation", "loop"}
    total = float(parts["total"])
    assert abs(sum(float(parts[p]) for p in ("controller", "plant", "saturation", "loop")) - total) < 0.2


def test_recorder_benchmark_reports_every_variant_and_the_targets() -> None:
    out = _run("recorders.py", "--duration", "0.3", "--repeats", "1")
    sizes = {}
    for variant in ("loop", "mcap", "rrd", "both"):
        row = re.search(rf"^{variant}\s+(.+)$", out, re.MULTILINE)
        assert row, f"no row for {variant} in:\n{out}"
        sizes[variant] = float(row[1].split()[5])  # the folder MB column
    assert sizes["loop"] == 0 and sizes["mcap"] > 0 and sizes["rrd"] > 0
    assert sizes["both"] >= max(sizes["mcap"], sizes["rrd"])
    assert re.search(r"^targets: both ≤ 30% of the loop: (met|MISSED)", out, re.MULTILINE)


def test_metrics_online_benchmark_reports_both_sensings_and_the_same_bits() -> None:
    out = _run("metrics_online.py", "--duration", "0.5", "--block", "97")
    for case in ("ideal", "measured"):
        row = re.search(rf"^{case} .*?\s([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+[\d.]+\s+[\d.]+\s+(\d+) (True|False)$", out,
                        re.MULTILINE)
        assert row and float(row[1]) > 0 and float(row[2]) > 0 and row[5] == "True", out


@pytest.mark.slow  # five recorded runs, three of them watched by a WebSocket client in its own process
def test_live_benchmark_runs_every_variant() -> None:
    """benchmarks/live.py --quick: a row per variant (no live, no client, a client keeping up, a stalled one, one
    that leaves), each run's recorded messages equal to the run without --live, and the client that keeps up
    receives what was sent to it."""
    out = _run("live.py", "--quick")
    rows = {m[1]: m[2].split() for m in re.finditer(r"^(plain|live|client|slow|vanish)\s+(.*)$", out, re.MULTILINE)}
    assert set(rows) == {"plain", "live", "client", "slow", "vanish"}, out
    for name, cells in rows.items():
        assert cells[-1] == "True", f"{name}: the recording differs from the run without --live\n{out}"
        assert float(cells[0]) > 0 and math.isfinite(float(cells[1])), out
    sent, dropped, got = (int(x) for x in rows["client"][10:13])  # after the ratio's "[min, max]", waits, CPUs
    assert sent > 0 and dropped == 0 and got >= sent - 1, out  # (the stop event may leave with the server)
    assert int(rows["live"][10]) == 0 and int(rows["live"][11]) > 0, out  # no client: everything counted dropped
    assert re.search(r"^target: ≤ 10 % extra loop time with a client that keeps up: (met|MISSED)", out, re.MULTILINE)


def test_cost_benchmark_reports_every_scenario_whole_and_the_campaign_ledger() -> None:
    """benchmarks/cost.py: a row per scenario (loop, wall, CPU, recorded, ratios) and the campaign's CPU per step."""
    small = Path(__file__).resolve().parent / "data" / "campaign-small.toml"
    out = _run("cost.py", "--duration", "0.2", "--repeats", "1", "--scenarios", "nominal,payload+disturbance",
               "--campaign", str(small))
    for scenario in ("nominal", "payload+disturbance"):
        row = re.search(rf"^{re.escape(scenario)}\s+((?:[\d.]+\s+){{6}}[\d.]+)$", out, re.MULTILINE)
        assert row and all(float(x) > 0 for x in row[1].split()), out
    assert re.search(r"µs CPU per step, loops [\d.]+ µs CPU per step: CPU [\d.]+ × the loops'", out), out
    for part in ("parent start-up", "parent: references shared", "parent: bookkeeping", "workers: start-up",
                 "tasks: loops"):
        assert re.search(rf"^  {re.escape(part)}.*\d s$", out, re.MULTILINE), (part, out)
    assert re.search(r"^  total \(ledger\)\s+[\d.]+ s\s+\(process tree [\d.]+ s\)$", out, re.MULTILINE), out
    assert re.search(r"^targets: ≤ 30 s wall: (met|MISSED); CPU per step ≤ 1\.3× the loops': (met|MISSED)$", out,
                     re.MULTILINE), out


def test_sensing_benchmark_reports_each_scenario_against_payload() -> None:
    """benchmarks/sensing.py prints µs per step and × payload (wall, CPU) per scenario and the Python-sensing row."""
    out = _run("sensing.py", "--duration", "0.2", "--repeats", "1")
    for name in ("nominal", "payload", "payload+disturbance", "python sensing"):
        row = re.search(rf"^{re.escape(name)}\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)$", out, re.MULTILINE)
        assert row and all(float(x) > 0 for x in row.groups()), f"no row for {name} in:\n{out}"
    assert re.search(r"^payload\s+[\d.]+\s+1\.000\s+[\d.]+\s+1\.000$", out, re.MULTILINE), out
