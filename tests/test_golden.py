"""Today's run outputs against the golden fingerprints (tests/data/golden/), and same-machine determinism.

The cases run in a fresh process (``make_golden.py`` itself, with the default compiled step and the
reference cache off), so no earlier test's in-process state can reach them. Where the golden was made
on a platform with the same bits (:func:`make_golden.platform_bits`: CPU architecture, NumPy's SIMD
targets, OpenBLAS's kernels) they are compared bit for bit; elsewhere every float at
``CROSS_MACHINE_RTOL`` and everything else exactly. Determinism on this machine is tested by
recomputing: in another process, in this one after whatever ran before, and with other kernels.
A deliberate change of a run's numbers or files regenerates the golden:
``python tests/data/golden/make_golden.py``.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from darc_cli.bits import simd_targets
from tests.golden_helpers import (
    GOLDEN,
    difference,
    golden,
    run_script,
    skip_unless_golden_libraries,
    skip_unless_golden_plant,
)

CASES = sorted(GOLDEN["cases"])
#: short cases recomputed again in the test process itself
IN_PROCESS = ("ur5-payload-pd", "ur5-payload-darc", "puma560-payload-change")


def test_cases_cover_every_shipped_scenario_and_controller() -> None:
    """The golden holds exactly today's case list: every shipped scenario and every controller kind."""
    assert sorted(golden.cases()) == CASES
    scenarios = {c["overrides"]["scenario"] for c in GOLDEN["cases"].values() if c["overrides"]["robot"] == "ur5"}
    from darc_cli.config import CONTROLLERS, shipped_scenarios

    assert scenarios == set(shipped_scenarios())
    assert {c["controller"] for c in GOLDEN["cases"].values()} == set(CONTROLLERS)
    assert max(c["steps"] for c in GOLDEN["cases"].values()) > 2048  # past the reference's first block


def test_golden_records_what_its_bits_depend_on() -> None:
    """The golden names its libraries and its platform: the CPU architecture, NumPy's SIMD targets, the BLAS."""
    assert GOLDEN["format"] == golden.FORMAT
    assert set(GOLDEN["generated_with"]) == set(golden.SHAPING)
    platform = GOLDEN["platform"]
    assert platform["machine"] and platform["blas"] and set(platform["numpy_simd"]) == {"baseline", "found"}
    assert set(golden.platform_bits()) == set(platform)


@pytest.mark.process
@pytest.mark.parametrize("case", CASES)
def test_run_matches_golden(case: str, golden_now: dict[str, Any]) -> None:
    """A case's summary (status, steps, stop reason, every metric) and run.mcap match the golden: bit for bit
    on the golden's platform, every float within the stated tolerance on another."""
    expected, actual = GOLDEN["cases"][case], golden_now["cases"][case]
    skip_unless_golden_plant(case, actual)
    rtol = golden.rtol_between(GOLDEN, golden_now)
    first = difference({k: v for k, v in expected.items() if k != "mcap"},
                       {k: v for k, v in actual.items() if k != "mcap"}, rtol)
    assert first is None, f"{case}: summary differs at {first}"
    first = difference(expected["mcap"], actual["mcap"], rtol, "run.mcap ")
    assert first is None, f"{case}: {first}"


@pytest.mark.process
def test_a_second_process_gives_the_same_bits(tmp_path: Path, golden_now: dict[str, Any]) -> None:
    """Two fresh processes on this machine write bit-identical fingerprints (same config, same bits)."""
    again = run_script(tmp_path / "again.json", cases=IN_PROCESS)
    for case in IN_PROCESS:
        assert difference(golden_now["cases"][case], again["cases"][case], None) is None, case


@pytest.mark.process
def test_this_process_after_other_tests_gives_the_same_bits(
    tmp_path: Path, golden_now: dict[str, Any], monkeypatch: pytest.MonkeyPatch
) -> None:
    """The cases recomputed in the test process, after whatever tests ran before it, are the fresh process's
    bits: no state an earlier run leaves behind (caches, modules, NumPy settings) reaches a run's numbers."""
    monkeypatch.setenv("DARC_CACHE_DIR", "off")
    monkeypatch.delenv("DARC_NATIVE", raising=False)
    every = golden.cases()
    for case in IN_PROCESS:
        now = golden.run_case(every[case], tmp_path / case)
        assert difference(golden_now["cases"][case], now, None) is None, case


@pytest.mark.process
def test_other_kernels_stay_within_the_tolerance(tmp_path: Path, golden_now: dict[str, Any]) -> None:
    """With NumPy's dispatched SIMD kernels switched off (another CPU, as far as NumPy can tell) the platform
    differs, and every case still matches this machine's fingerprints at the cross-machine tolerance."""
    found = simd_targets()["found"]
    if not found:
        pytest.skip("NumPy dispatches no SIMD target on this CPU: there are no kernels to switch off")
    other = run_script(tmp_path / "other.json", env={"NPY_DISABLE_CPU_FEATURES": " ".join(found)})
    assert other["platform"] != golden_now["platform"]
    rtol = golden.rtol_between(golden_now, other)
    assert rtol == golden.CROSS_MACHINE_RTOL
    for case in CASES:
        assert difference(golden_now["cases"][case], other["cases"][case], rtol) is None, case


@pytest.mark.process
def test_the_tolerance_still_catches_a_real_change(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A payload 1 ppm heavier is a different run at the cross-machine tolerance, in its metrics and run.mcap."""
    monkeypatch.setenv("DARC_CACHE_DIR", "off")
    case = "ur5-payload-pd"
    changed = dict(golden.cases()[case])
    changed["plant"] = {"payload": {"mass_fraction": 0.6 * (1 + 1e-6)}}  # the payload scenario's 0.6, +1 ppm
    expected = golden.cases()[case]
    base = golden.run_case(expected, tmp_path / "base")
    now = golden.run_case(changed, tmp_path / "changed")
    now["overrides"] = base["overrides"]
    rtol = golden.CROSS_MACHINE_RTOL
    assert golden.first_difference(base["metrics"], now["metrics"], rtol=rtol) is not None
    channel = base["mcap"]["channels"]["/joint_state"]
    assert golden.first_difference(channel, now["mcap"]["channels"]["/joint_state"], rtol=rtol) is not None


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


def test_the_tolerant_comparison_forgives_last_bits_only() -> None:
    """At the cross-machine tolerance: last bits and rounding noise around 0 pass; 1e-6 relative, a changed
    count, string or message structure fail; and the message hash is left to the decoded content."""
    rtol = golden.CROSS_MACHINE_RTOL

    def field(values: list[float]) -> dict[str, Any]:
        return golden.exact({"n": len(values), "nonfinite": 0, "sum": sum(values),
                             "sum_abs": sum(abs(v) for v in values), "max_abs": max(abs(v) for v in values),
                             "samples": values})

    channel = {"messages": 2, "sha256": "a", "structure_sha256": "s", "floats": {".q": field([1.0, 2.0])}}
    last_bit = {**channel, "sha256": "b", "floats": {".q": field([1.0000000000000002, 2.0])}}
    assert golden.first_difference(channel, last_bit) is not None
    assert golden.first_difference(channel, last_bit, rtol=rtol) is None
    zero, noise = ({**channel, "floats": {".q": field([x, 2.0])}} for x in (-1e-17, 1e-18))
    assert golden.first_difference(zero, noise, rtol=rtol) is None
    for changed in ({**channel, "floats": {".q": field([1.000001, 2.0])}}, {**channel, "messages": 3},
                    {**channel, "structure_sha256": "t"}, {**channel, "floats": {".q": field([1.0, 2.0, 3.0])}}):
        assert golden.first_difference(channel, changed, rtol=rtol) is not None
    metrics = golden.exact({"rms": 0.59, "status": "complete", "tiny": 1.7e-16})
    assert golden.first_difference(metrics, golden.exact({"rms": 0.59 * (1 + 1e-12), "status": "complete",
                                                          "tiny": 1.8e-16}), rtol=rtol) is None
    assert golden.first_difference(metrics, golden.exact({"rms": 0.59 * (1 + 1e-7), "status": "complete",
                                                          "tiny": 1.7e-16}), rtol=rtol) is not None
    assert golden.first_difference(metrics, golden.exact({"rms": 0.59, "status": "stopped", "tiny": 1.7e-16}),
                                   rtol=rtol) is not None


@pytest.mark.process
def test_darc_simulate_writes_the_golden_run(tmp_path: Path, golden_now: dict[str, Any]) -> None:
    """``darc simulate`` itself (the console command, --no-rrd) writes one golden case's run: the golden tool's
    bits on this machine, and the golden's within the comparison its platform allows."""
    case = "ur5-payload-pd"
    skip_unless_golden_libraries()
    expected = GOLDEN["cases"][case]
    o = expected["overrides"]
    env = {k: v for k, v in os.environ.items() if k != "DARC_NATIVE"} | {"DARC_CACHE_DIR": "off"}
    done = subprocess.run([sys.executable, "-m", "darc_cli", "simulate", "-r", o["robot"], "-s", o["scenario"],
                           "-c", o["controller"]["kind"], "--duration", str(o["duration"]), "--no-rrd", "-q",
                           "--out", str(tmp_path)], env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    (folder,) = tmp_path.iterdir()
    actual = golden.fingerprint_folder(folder, o)
    skip_unless_golden_plant(case, actual)
    assert difference(golden_now["cases"][case], actual, None) is None
    first = difference(expected, actual, golden.rtol_between(GOLDEN, golden_now))
    assert first is None, f"darc simulate, {case}: {first}"
