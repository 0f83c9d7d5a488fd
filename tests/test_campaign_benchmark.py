"""benchmarks/campaign.py runs and prints what the README quotes (a smoke test: no timing is asserted)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

#: every test here starts processes (a benchmark in a subprocess)
pytestmark = pytest.mark.process

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "campaign.py"


def test_campaign_benchmark_reports_throughput_efficiency_and_overhead() -> None:
    """Rows for 1 and 2 process workers with runs/s and efficiency, and the per-run overhead ratio."""
    done = subprocess.run([sys.executable, str(SCRIPT), "--runs", "2", "--duration", "0.3", "--no-ray",
                           "--overhead-duration", "0.5"], capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    for n in (1, 2):
        row = re.search(rf"^process\s+{n}\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)\s+([\d.]+)$", done.stdout, re.MULTILINE)
        assert row, done.stdout
        assert all(float(x) > 0 for x in row.groups())
    assert re.search(r"ratio [\d.]+ \(target ≤ 1\.2\)", done.stdout)
