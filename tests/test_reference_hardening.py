"""The reference is sampled at the control rate: what that rate cannot resolve is refused.

A 3 cm step in 10 µs used to pass the feasibility check and become a step in the
reference. Every timed feature of a spec (move, dwell, blend, ramp, waypoint step,
period of a circle or a sine) must span MIN_SAMPLES control periods; the sampled
reference is also checked against its own derivatives (trapezoid rule). `darc
trajectories check --rate` refuses exactly the rates `darc simulate` refuses (its flags go
through simulate's own resolve_config), and nothing is allocated for a reference that
cannot fit in memory.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.errors import DarcError
from darc_cli.reference import desired_trajectory
from darc_cli.robot import load_robot
from darc_cli.trajectories import (
    MIN_SAMPLES,
    build_trajectory,
    check_resolution,
    load_trajectory_spec,
    unresolved_motion,
    validate_trajectory_spec,
)

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("private_cache")
P0, R0 = np.array([0.45, 0.1, 0.45]), np.eye(3)
ROOT = Path(__file__).resolve().parents[1]


def write(path: Path, text: str) -> str:
    path.write_text(text, encoding="utf-8")
    return str(path)


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), terminal_width=200)


def error_line(result) -> str:  # type: ignore[no-untyped-def]
    """The single 'error:' line of a refused command (exit 2, no traceback)."""
    out = result.output
    assert result.exit_code == 2, out
    assert "Traceback" not in out and (result.exception is None or isinstance(result.exception, SystemExit)), out
    lines = [line for line in out.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), out
    return lines[0]


def simulate(tmp_path: Path, *args: str):  # type: ignore[no-untyped-def]
    """`darc simulate` into a private folder, no recorders; returns (result, the folder's entries)."""
    out = tmp_path / "runs"
    result = invoke("simulate", "--out", str(out), "--no-mcap", "--no-rrd", "-q", *args)
    return result, sorted(out.iterdir()) if out.exists() else []


STEP = 'kind = "point-to-point"\nname = "step"\n[[moves]]\noffset = [0.03, 0.0, 0.0]\nduration = {d}\ndwell = {dwell}\n'


# --------------------------------------------------------------------------
# The example
# --------------------------------------------------------------------------


def test_a_3cm_step_in_10us_is_refused_with_the_duration_and_rate_that_would_resolve_it(tmp_path: Path) -> None:
    """At 1 kHz a 10 µs move is 0.01 periods: refused naming moves[0].duration, ≥ 8 ms, or ≥ 800 kHz."""
    spec = write(tmp_path / "step.toml", STEP.format(d="1e-5", dwell="0.0"))
    line = error_line(invoke("trajectories", "check", spec, "--rate", "1000"))
    for needle in ("trajectory 'step': moves[0].duration makes a move 1e-05 s long", "0.01 control periods at 1000 Hz",
                   "too short for that rate to resolve", "make it at least 0.008 s",
                   "a control rate of at least 8e+05 Hz"):
        assert needle in line, line
    # At the rate it names, resolution is no longer the problem: 5.6 km/s is (a real infeasibility).
    line = error_line(invoke("trajectories", "check", spec, "--rate", "800000"))
    assert "infeasible on ur5" in line and "above its limit" in line, line
    # Lengthened as it says, it passes.
    slow = write(tmp_path / "slow.toml", STEP.format(d="0.4", dwell="0.0"))
    assert invoke("trajectories", "check", slow, "--rate", "1000").exit_code == 0


def test_simulate_refuses_the_step_in_a_real_process_without_making_a_run_folder(tmp_path: Path) -> None:
    """`python -m darc_cli simulate -t step.toml`: exit 2, one stderr line naming the move, no run folder."""
    spec = write(tmp_path / "step.toml", STEP.format(d="1e-5", dwell="1.0"))
    out = tmp_path / "runs"
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.run(
        [sys.executable, "-m", "darc_cli", "simulate", "-t", spec, "--out", str(out), "--no-rrd", "-q"],
        capture_output=True, text=True, env=env, timeout=300,
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert "moves[0].duration makes a move 1e-05 s long" in lines[0], proc.stderr
    assert not out.exists() or not any(out.iterdir())


# --------------------------------------------------------------------------
# The family: every timed feature of every kind, through check and simulate alike
# --------------------------------------------------------------------------

CSV = "t,x,y,z,qx,qy,qz,qw\n1.0,0.02,0,0,0,0,0,1\n1.004,0.02,0.001,0,0,0,0,1\n3.0,0,0,0,0,0,0,1\n"
SHORT_FEATURES = {
    "waypoint-step-inline": (
        'kind = "waypoints"\n[[points]]\nt = 1.0\nposition = [0.02, 0.0, 0.0]\n'
        "[[points]]\nt = 1.005\nposition = [0.02, 0.001, 0.0]\n[[points]]\nt = 3.0\n",
        "points[1].t makes the step from the previous waypoint 0.005 s long",
    ),
    "waypoint-step-csv": (None, "w.csv line 3 makes the step from the previous waypoint 0.004 s long"),
    "move": (STEP.format(d="0.005", dwell="1.0"), "moves[0].duration makes a move 0.005 s long"),
    "dwell": (
        STEP.format(d="0.5", dwell="0.0002") + "[[moves]]\noffset = [0.0, 0.0, 0.0]\nduration = 0.5\n",
        "moves[0].dwell makes a dwell (give 0 or a rest the rate can hold) 0.0002 s long",
    ),
    "circle-period": (
        'kind = "circle"\nradius = 0.0001\nperiod = 0.004\nturns = 500\nramp = 0.5\n',
        "period makes a turn 0.004 s long",
    ),
    "helix-ramp": (
        'kind = "helix"\nradius = 0.05\nperiod = 4.0\npitch = 0.01\nramp = 0.002\n',
        "ramp makes the speed ramp 0.002 s long",
    ),
    "lissajous-frequency": (
        'kind = "lissajous"\namplitudes = [0.05, 0.00001, 0.0]\nfrequencies = [0.2, 250.0, 0.0]\nduration = 6.0\n',
        "frequencies[1] makes a period of the 250 Hz sine 0.004 s long",
    ),
    "lissajous-rotation-frequency": (
        'kind = "lissajous"\namplitudes = [0.05, 0.0, 0.0]\nfrequencies = [0.2, 0.0, 0.0]\n'
        "rot_amplitudes = [0.0, 0.0, 0.0001]\nrot_frequencies = [0.0, 0.0, 400.0]\nduration = 6.0\n",
        "rot_frequencies[2] makes a period of the 400 Hz sine 0.0025 s long",
    ),
    "square-blend": (
        'kind = "square"\nside = 0.05\nperiod = 4.0\nblend = 0.003\n', "blend makes a corner blend 0.003 s long"
    ),
    "square-default-blend": (
        'kind = "square"\nside = 0.0005\nperiod = 0.08\nlaps = 20\n',
        "period makes a corner blend (period / 16 when no blend is given) 0.005 s long",
    ),
}


@pytest.mark.parametrize("case", sorted(SHORT_FEATURES))
def test_a_feature_shorter_than_the_rate_resolves_is_refused_by_check_and_simulate(case: str, tmp_path: Path) -> None:
    """Each kind's timed features: the same one line from `trajectories check` and `simulate`, no run folder."""
    text, needle = SHORT_FEATURES[case]
    if text is None:
        write(tmp_path / "w.csv", CSV)
        text = 'kind = "waypoints"\nfile = "w.csv"\n'
    spec = write(tmp_path / "spec.toml", text)
    checked = error_line(invoke("trajectories", "check", spec, "--rate", "1000"))
    assert needle in checked and "control periods at 1000 Hz" in checked, checked
    result, folders = simulate(tmp_path, "-t", spec, "--rate", "1000")
    assert error_line(result) == checked
    assert folders == []


def _kind_specs(feature: float) -> dict[str, dict]:
    """One spec per kind whose shortest timed feature lasts ``feature`` seconds."""
    f = feature
    return {
        "circle": {"kind": "circle", "name": "c", "radius": 0.05, "period": f, "ramp": f, "turns": 3},
        "helix": {"kind": "helix", "name": "h", "radius": 0.05, "period": f, "ramp": f, "pitch": 0.01},
        "lissajous": {"kind": "lissajous", "name": "l", "amplitudes": [0.05, 0.05, 0.02],
                      "frequencies": [1 / f, 0.5 / f, 0.25 / f], "rot_amplitudes": [0.2, 0.0, 0.1],
                      "rot_frequencies": [1 / f, 0.0, 0.5 / f], "duration": 20 * f, "ramp": f},
        "square": {"kind": "square", "name": "s", "side": 0.05, "period": 4 * f, "blend": f, "laps": 2},
        "square-default": {"kind": "square", "name": "s", "side": 0.05, "period": 16 * f},
        "point-to-point": {"kind": "point-to-point", "name": "p", "moves": [
            {"offset": [0.03, 0, 0], "rotvec": [0, 0, 0.3], "duration": f},
            {"offset": [0, 0.02, 0.01], "duration": f, "dwell": f / MIN_SAMPLES},
        ]},
        "waypoints": {"kind": "waypoints", "name": "w", "points": [
            {"t": f, "position": [0.03, 0, 0]}, {"t": 2 * f, "position": [0, 0.03, 0], "rotvec": [0.3, 0, 0]},
            {"t": 3 * f},
        ]},
    }


@pytest.mark.parametrize("kind", sorted(_kind_specs(1.0)))
def test_min_samples_periods_resolve_and_fewer_do_not(kind: str) -> None:
    """At exactly MIN_SAMPLES periods per feature both checks pass; one period fewer the span check refuses."""
    rate = 1000.0
    spec = validate_trajectory_spec(_kind_specs(MIN_SAMPLES / rate)[kind])
    check_resolution(spec, rate)
    traj = build_trajectory(spec, P0, R0)
    samples = traj.sample(np.arange(round(traj.duration * rate) + 20) / rate)
    assert unresolved_motion(traj, samples) is None
    with pytest.raises(DarcError, match="too short for that rate to resolve"):
        check_resolution(spec, rate * (MIN_SAMPLES - 1) / MIN_SAMPLES)


def test_a_waypoint_step_of_exactly_min_samples_periods_passes_despite_round_off(tmp_path: Path) -> None:
    """A CSV step of 8.008 − 8.0 s (7.99999… ms in binary) at 1 kHz is 8 periods: resolved."""
    assert (8.008 - 8.0) * 1000.0 < MIN_SAMPLES
    csv = write(tmp_path / "w.csv", "t,x,y,z,qx,qy,qz,qw\n8.0,0.01,0,0,0,0,0,1\n8.008,0.0101,0,0,0,0,0,1\n"
                                    "10.0,0,0,0,0,0,0,1\n")
    check_resolution(load_trajectory_spec(csv), 1000.0)
    with pytest.raises(DarcError, match=r"w\.csv line 3 makes the step from the previous waypoint 0\.008 s long"):
        check_resolution(load_trajectory_spec(csv), 999.0)


@pytest.mark.parametrize("name", ["circle", "helix", "lissajous", "square", "pick-and-place", "waypoints",
                                  "waypoints-demo"])
def test_shipped_paths_are_resolved_from_25_hz_up(name: str) -> None:
    """Every shipped spec passes both checks at 25, 200 and 1000 Hz (the shortest feature: square's 0.4 s blend)."""
    spec = load_trajectory_spec(name)
    traj = build_trajectory(spec, P0, R0)
    for rate in (25.0, 200.0, 1000.0):
        check_resolution(spec, rate)
        assert unresolved_motion(traj, traj.sample(np.arange(round(traj.duration * rate)) / rate)) is None


def test_the_sampled_check_sees_a_step_between_two_samples() -> None:
    """Sampled at 1 kHz, a 10 µs move jumps 3 cm where its sampled velocity is 0: named with its time span."""
    spec = validate_trajectory_spec({"kind": "point-to-point", "name": "step", "moves": [
        {"offset": [0.03, 0, 0], "duration": 1e-5, "dwell": 0.1}]})
    traj = build_trajectory(spec, P0, R0)
    samples = traj.sample(np.arange(100) / 1000.0)
    text = unresolved_motion(traj, samples)
    assert text is not None
    assert "between the samples at t = 0 s and 0.001 s its position changes by 0.03 m, 0.03 m away" in text, text
    assert "its sampled derivative integrates to (0 m)" in text, text
    assert "the piece of the path from 0 s to 1e-05 s changes faster than 1000 Hz resolves" in text, text
    # The same path sampled finely enough is resolved.
    fine = traj.sample(np.arange(2000) * 1e-5 / MIN_SAMPLES)
    assert unresolved_motion(traj, fine) is None
    # A non-finite sample is never "resolved".
    broken = dataclasses.replace(samples, v=np.where(np.arange(100)[:, None] == 50, np.nan, samples.v))
    assert unresolved_motion(traj, broken) is not None


def test_a_spin_faster_than_the_rate_is_caught_by_the_sampled_check_through_check_show_and_simulate(
    tmp_path: Path,
) -> None:
    """900 rad at 1 Hz spins ~π per 1 ms sample: every span is long enough, the samples' derivatives disagree."""
    spec = write(tmp_path / "spin.toml", 'kind = "lissajous"\namplitudes = [0.0, 0.0, 0.0]\n'
                 "frequencies = [0.0, 0.0, 0.0]\nrot_amplitudes = [0.0, 0.0, 900.0]\n"
                 "rot_frequencies = [0.0, 0.0, 1.0]\nduration = 4.0\n")
    lines = [error_line(invoke("trajectories", command, spec, "--rate", "1000")) for command in ("check", "show")]
    result, folders = simulate(tmp_path, "-t", spec, "--rate", "1000")
    lines.append(error_line(result))
    for line in lines:
        assert "trajectory 'spin' is not resolved at 1000 Hz: between the samples at t = " in line, line
        assert "its orientation changes by" in line and "changes faster than 1000 Hz resolves" in line, line
    assert folders == []


# --------------------------------------------------------------------------
# The rates: check and show refuse what simulate refuses (one function)
# --------------------------------------------------------------------------

RATES = ["nan", "inf", "-inf", "0", "-1000", "1e300", "2000000", "60", "3000", "7", "8", "16", "250", "1000"]


def test_check_refuses_exactly_the_rates_simulate_refuses(tmp_path: Path) -> None:
    """Over NaN, ±inf, ≤ 0, off-grid, sub-µs, too-coarse and good rates: check exits 2 iff simulate does."""
    spec = write(tmp_path / "reach.toml", 'kind = "point-to-point"\n[[moves]]\noffset = [0.0, 0.03, 0.0]\n'
                                          "duration = 0.5\n")
    refused = {}
    for rate in RATES:
        checked = invoke("trajectories", "check", spec, f"--rate={rate}")
        shown = invoke("trajectories", "show", spec, f"--rate={rate}")
        result, folders = simulate(tmp_path / rate, "-t", spec, f"--rate={rate}")
        assert "Traceback" not in checked.output + shown.output + result.output
        refused[rate] = (checked.exit_code == 2, shown.exit_code == 2, result.exit_code == 2)
        if result.exit_code == 2:
            assert folders == [], rate
    assert all(len(set(v)) == 1 for v in refused.values()), refused
    assert {rate for rate, v in refused.items() if not v[0]} == {"16", "250", "1000"}, refused


def test_a_reference_too_big_for_memory_is_refused_before_allocating(tmp_path: Path) -> None:
    """A 10⁶ s path at 1 kHz (10⁹ samples): check, show, simulate and the library refuse it by its GiB."""
    spec = write(tmp_path / "long.toml", 'kind = "point-to-point"\n[[moves]]\noffset = [0.0, 0.03, 0.0]\n'
                                         "duration = 1.0\ndwell = 999000.0\n")
    for command in ("check", "show"):
        line = error_line(invoke("trajectories", command, spec))
        assert "GiB" in line and "more than half of this machine's" in line, line
    result, folders = simulate(tmp_path, "-t", spec)
    assert "GiB" in error_line(result) and folders == []
    robot = load_robot("ur5")
    with pytest.raises(DarcError, match="GiB, more than half of"):
        desired_trajectory(robot, spec, 1000.0, 999001.0, "payload", use_cache=False)
    for rate, duration in ((float("nan"), 1.0), (1000.0, float("inf")), (1e-300, 1.0)):
        with pytest.raises(DarcError):
            desired_trajectory(robot, "circle", rate, duration, "payload", use_cache=False)


def test_a_folder_or_fifo_named_csv_beside_a_spec_does_not_break_or_block_the_check(tmp_path: Path) -> None:
    """The cache key hashes the CSVs beside a spec: a folder or a FIFO named *.csv there is skipped, not read."""
    spec = write(tmp_path / "reach.toml", 'kind = "point-to-point"\n[[moves]]\noffset = [0.0, 0.03, 0.0]\n'
                                          "duration = 0.5\n")
    (tmp_path / "folder.csv").mkdir()
    if hasattr(os, "mkfifo"):
        os.mkfifo(tmp_path / "pipe.csv")
    result = invoke("trajectories", "check", spec, "--rate", "100")
    assert result.exit_code == 0 and result.output.startswith("OK: 'reach' is feasible"), result.output
