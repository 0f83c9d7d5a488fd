"""Today's run outputs, bit for bit: every golden case (tests/data/golden/) recomputed and compared exactly.

The cases run once, in a fresh process (``make_golden.py`` itself, with the default compiled step and
the reference cache off), so no earlier test's in-process state can reach them. A deliberate change of
a run's numbers or files regenerates the golden: ``python tests/data/golden/make_golden.py``.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

SCRIPT = Path(__file__).resolve().parent / "data" / "golden" / "make_golden.py"


def _load_script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("make_golden", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


golden = _load_script()
GOLDEN: dict[str, Any] = json.loads(golden.GOLDEN.read_text(encoding="utf-8"))
CASES = sorted(GOLDEN["cases"])


def _skip_unless_golden_libraries() -> None:
    shifted = [f"{k} {GOLDEN['generated_with'].get(k)} → {v}" for k, v in golden.environment().items()
               if GOLDEN["generated_with"].get(k) != v]
    if shifted:  # the bits belong to the libraries that made them: regenerate after an upgrade
        pytest.skip("golden made with other library versions: " + ", ".join(shifted))


def _skip_unless_golden_plant(case: str, now: dict[str, Any]) -> None:
    if GOLDEN["cases"][case]["plant_implementation"] == "native" and now["plant_implementation"] != "native":
        # the Python plant agrees to ≈ 1e-12, not to the bit
        pytest.skip(f"golden made with the compiled plant step, which did not run here ({case}): "
                    "build darc_cli._native (pip install -e .)")


@pytest.fixture(scope="module")
def recomputed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """Every case recomputed now, by the script, in a process of its own."""
    _skip_unless_golden_libraries()
    out = tmp_path_factory.mktemp("golden") / "recomputed.json"
    env = {k: v for k, v in os.environ.items() if k != "DARC_NATIVE"}  # the default: the compiled step
    done = subprocess.run([sys.executable, str(SCRIPT), "--out", str(out)], env=env, capture_output=True,
                          text=True, timeout=600)
    assert done.returncode == 0, f"make_golden.py failed:\n{done.stderr[-3000:]}"
    now = json.loads(out.read_text(encoding="utf-8"))
    return now


def test_cases_cover_every_shipped_scenario_and_controller() -> None:
    """The golden holds exactly today's case list: every shipped scenario and every controller kind."""
    assert sorted(golden.cases()) == CASES
    scenarios = {c["overrides"]["scenario"] for c in GOLDEN["cases"].values() if c["overrides"]["robot"] == "ur5"}
    from darc_cli.config import CONTROLLERS, shipped_scenarios

    assert scenarios == set(shipped_scenarios())
    assert {c["controller"] for c in GOLDEN["cases"].values()} == set(CONTROLLERS)
    assert max(c["steps"] for c in GOLDEN["cases"].values()) > 2048  # past the reference's first block


@pytest.mark.parametrize("case", CASES)
def test_run_matches_golden(case: str, recomputed: dict[str, Any]) -> None:
    """A case's summary (status, steps, stop reason, every metric's bits) and run.mcap match the golden."""
    expected, actual = GOLDEN["cases"][case], recomputed["cases"][case]
    _skip_unless_golden_plant(case, actual)
    first = golden.first_difference({k: v for k, v in expected.items() if k != "mcap"},
                                    {k: v for k, v in actual.items() if k != "mcap"})
    assert first is None, f"{case}: summary differs at {first}"
    first = golden.first_difference(expected["mcap"]["channels"], actual["mcap"]["channels"], "run.mcap channel ")
    assert first is None, f"{case}: {first}"
    first = golden.first_difference({k: v for k, v in expected["mcap"].items() if k != "channels"},
                                    {k: v for k, v in actual["mcap"].items() if k != "channels"}, "run.mcap ")
    assert first is None, f"{case}: {first}"


def test_darc_simulate_writes_the_golden_run(tmp_path: Path) -> None:
    """``darc simulate`` itself (the console command, --no-rrd) writes one golden case's run bit for bit."""
    case = "ur5-payload-pd"
    _skip_unless_golden_libraries()
    expected = GOLDEN["cases"][case]
    o = expected["overrides"]
    env = {k: v for k, v in os.environ.items() if k != "DARC_NATIVE"} | {"DARC_CACHE_DIR": "off"}
    done = subprocess.run([sys.executable, "-m", "darc_cli", "simulate", "-r", o["robot"], "-s", o["scenario"],
                           "-c", o["controller"]["kind"], "--duration", str(o["duration"]), "--no-rrd", "-q",
                           "--out", str(tmp_path)], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (folder,) = tmp_path.iterdir()
    actual = golden.fingerprint_folder(folder, o)
    _skip_unless_golden_plant(case, actual)
    first = golden.first_difference(expected, actual)
    assert first is None, f"darc simulate, {case}: {first}"


def test_first_difference_names_the_path_and_both_values() -> None:
    """The comparison finds a last-bit change and a missing channel, and names where."""
    a = {"metrics": {"rms": golden.exact(1.0)}, "channels": {"/control": {"messages": 3}}}
    b = {"metrics": {"rms": golden.exact(1.0000000000000002)}, "channels": {"/control": {"messages": 3}}}
    assert golden.first_difference(a, a) is None
    assert golden.first_difference(a, b) == ("/metrics/rms: golden 0x1.0000000000000p+0 (1.0), "
                                             "now 0x1.0000000000001p+0 (1.0000000000000002)")
    missing = golden.first_difference(a, {**a, "channels": {}})
    assert missing == "/channels//control: missing (golden has {'messages': 3})"
    assert golden.first_difference({"x": 1}, {"x": 1.0}) is not None  # an int turned float is a change
