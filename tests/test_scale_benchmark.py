"""benchmarks/scale.py runs `darc simulate` per duration and reports memory and time (a smoke test: no timing)."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

#: every test here starts processes (a benchmark in a subprocess)
pytestmark = pytest.mark.process

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "scale.py"


def test_scale_benchmark_quick_prints_a_row_per_duration_the_targets_and_a_figure(tmp_path):
    """--quick: a table row for 2 s and 5 s with every process's peak, the met/MISSED target lines, the figure."""
    figure, numbers = tmp_path / "scale.png", tmp_path / "scale.json"
    done = subprocess.run([sys.executable, str(SCRIPT), "--quick", "--figure", str(figure), "--json", str(numbers)],
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    out = done.stdout
    for duration, steps in (("2", 2000), ("5", 5000)):
        row = re.search(rf"^\s+{duration}\s+{steps}\s+(.+)$", out, re.MULTILINE)
        assert row, f"no row for {duration} s in:\n{out}"
        wall, loop, per_step, folder, sim, mcap, rerun, total = (float(x) for x in row[1].split())
        assert wall > 0 and loop > 0 and per_step > loop and folder > 0
        assert sim > 0 and mcap > 0 and rerun > 0, "a process of the tree was not told apart"
        assert total >= max(sim, mcap, rerun)
    assert re.search(r"^target: peak of 3600 s ≤ 1 GB over all processes: not measured", out, re.MULTILINE)
    assert re.search(r"^target: peak of 3600 s within 10 % of the 60 s peak: not measured", out, re.MULTILINE)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    runs = json.loads(numbers.read_text())
    assert [r["duration"] for r in runs] == [2.0, 5.0] and all(r["status"] == "complete" for r in runs)
    again = tmp_path / "again.png"  # --from-json: the same table and a figure, nothing run
    redo = subprocess.run([sys.executable, str(SCRIPT), "--from-json", str(numbers), "--figure", str(again)],
                          capture_output=True, text=True, timeout=120, check=False)
    assert redo.returncode == 0, redo.stderr[-2000:]
    table = [line for line in out.splitlines() if re.match(r"^\s+[25]\s+[25]000\s", line)]
    assert len(table) == 2 and all(line in redo.stdout for line in table)
    assert again.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_scale_targets_say_met_or_missed_against_1_gb_and_the_60_s_peak(monkeypatch):
    """The target lines compare the 3600 s peak with 1 GB and with the 60 s peak (±10 %)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("scale_benchmark", SCRIPT)
    assert spec is not None and spec.loader is not None
    scale = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "scale_benchmark", scale)  # its dataclass looks itself up there
    spec.loader.exec_module(scale)
    flat = [scale.Sample(60.0, total=600.0), scale.Sample(3600.0, total=640.0)]
    grown = [scale.Sample(60.0, total=600.0), scale.Sample(3600.0, total=1100.0)]
    lines = scale.targets(flat)
    assert "≤ 1 GB over all processes: met (640 MB)" in lines[0]
    assert "within 10 % of the 60 s peak: met (+6.7 %" in lines[1]
    lines = scale.targets(grown)
    assert "MISSED (1100 MB)" in lines[0] and "60 s peak: MISSED (+83.3 %" in lines[1]
