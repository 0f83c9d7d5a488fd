"""The run summary of `darc simulate` / `darc replay`: status in words, estimates grouped by what the run's own
reference excites, one claim line, at most 100 columns, and the same as JSON with --json."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.identification import excitation_groups, identifiability
from darc_cli.run_summary import PriorRangeErrors, parameter_section, prior_range_rows, status_sentence
from darc_cli.stops import stopped_how

runner = CliRunner()
QUICK = ["--controller", "darc", "--scenario", "payload", "--duration", "0.4", "--quiet", "--no-rrd"]


def _run(root: Path, *args: str, columns: int = 100):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["simulate", "--out", str(root), *args], env={"COLUMNS": str(columns)})


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, str]:
    """The README's quick-start run, 0.4 s of it: its folder and what simulate printed at 100 columns."""
    root = tmp_path_factory.mktemp("quick")
    result = _run(root, *QUICK)
    assert result.exit_code == 0, result.output
    (folder,) = [p for p in root.iterdir() if p.is_dir()]
    return folder, result.stdout


def test_quick_start_summary_fits_100_columns_and_groups_the_payload(quick: tuple[Path, str]) -> None:
    """At 100 columns: no line longer, the status in words, no cross-parameter norm, inertia in 'not excited'."""
    _, out = quick
    lines = out.splitlines()
    assert max(len(line) for line in lines) <= 100, max(lines, key=len)
    assert lines[0] == "completed: 0.4 s simulated (all 400 steps)"
    assert "‖" not in out and "complete: completed" not in out
    not_excited = out[out.index("not excited ("):out.index("claim:")]
    for name in ("payload.I_xx", "payload.I_yy", "payload.I_zz"):
        assert name in not_excited
    claim_lines = out[out.index("claim:"):out.index("run folder:")].splitlines()
    assert len(claim_lines) <= 2, claim_lines
    claim = " ".join(" ".join(claim_lines).split())
    assert "inertia not excited by this path" in claim and "friction: " in claim and "of 12 within 5 %" in claim
    assert "(of range)" in out and "of |θ|" in out


def test_replay_at_60_columns_wraps_without_cutting_anything(quick: tuple[Path, str], tmp_path: Path) -> None:
    """`darc replay` of the run at COLUMNS=60: every line ≤ 60 but the run folder's, whose path is never broken
    (the terminal wraps it), the same groups and claim words as at 100."""
    folder, wide = quick
    result = runner.invoke(app, ["replay", str(folder), "--rrd", str(tmp_path / "r.rrd")], env={"COLUMNS": "60"})
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert f"run folder: {folder}" in lines
    lines = [line for line in lines if not line.startswith("run folder: ")]
    assert max(len(line) for line in lines) <= 60, max(lines, key=len)

    def claim(text: str) -> str:
        return " ".join(text[text.index("claim:"):text.index("run folder:")].split())

    assert claim(result.stdout) == claim(wide)
    for group in ("excited (", "barely excited (", "not excited ("):
        assert (group in result.stdout) == (group in wide)


@pytest.mark.process
def test_simulate_json_is_the_summary_alone_on_stdout(tmp_path: Path) -> None:
    """`darc simulate --json` (a real process): stdout parses as JSON carrying the groups and the claim; the
    progress and notes go to stderr."""
    env = dict(os.environ, COLUMNS="100")
    proc = subprocess.run([sys.executable, "-m", "darc_cli", "simulate", "--out", str(tmp_path), "--json",
                           *[a for a in QUICK if a != "--quiet"]], capture_output=True, text=True, env=env,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr
    view = json.loads(proc.stdout)
    assert view["status"] == "complete" and view["status_line"].startswith("completed: 0.4 s simulated")
    groups = {g["group"]: [p["name"] for p in g["parameters"]] for g in view["parameters"]["groups"]}
    assert "payload.m" in groups["excited"] and "payload.I_zz" in groups["not excited"]
    row = view["parameters"]["groups"][0]["parameters"][0]
    assert {"error_of_scale", "error_relative", "error", "unit", "settle_2pct_s", "settle_5pct_s",
            "excitation"} <= set(row)
    assert view["parameters"]["scale"] == "the prior range"
    assert "inertia not excited by this path" in view["parameters"]["claim"]
    assert view["metrics"]["steps"] == 400 and Path(view["run_folder"]).is_dir()


def test_replay_json_carries_the_recording_and_the_groups(quick: tuple[Path, str], tmp_path: Path) -> None:
    """`darc replay --json`: one JSON document on stdout, with the groups (from the cached reference) and the
    recording it wrote."""
    folder, _ = quick
    result = runner.invoke(app, ["replay", str(folder), "--json", "--rrd", str(tmp_path / "r.rrd")])
    assert result.exit_code == 0, result.output
    view = json.loads(result.stdout)
    assert view["recording"] == str(tmp_path / "r.rrd") and view["parameters"]["excitation_computed"]
    assert [g["group"] for g in view["parameters"]["groups"]][-1] == "not excited"


@pytest.mark.parametrize("kind", ["pd", "nonlinear"])
def test_a_controller_that_does_not_adapt_has_no_parameter_section(tmp_path: Path, kind: str) -> None:
    """pd (no θ̂) and nonlinear (θ̂ fixed at the nominal): the tracking table, no groups, no claim line."""
    result = _run(tmp_path, "-c", kind, "-s", "payload", "--duration", "0.3", "--quiet", "--no-rrd", "--json")
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)["parameters"] is None
    text = _run(tmp_path / "text", "-c", kind, "--duration", "0.3", "--quiet", "--no-rrd", "--no-mcap")
    assert "claim:" not in text.stdout and "excited (" not in text.stdout
    assert "position error RMS [mm]" in text.stdout


def test_a_diverged_run_says_so_in_words(tmp_path: Path) -> None:
    """A run stopped by its error limit: 'stopped early: diverged: …' naming the limit, the steps kept."""
    from darc_cli.recorders.mcap import McapRecorder
    from darc_cli.runs import record_run
    from darc_cli.simulation import prepare

    config = {"robot": "ur5", "controller": {"kind": "pd"}, "duration": 0.3, "stop": {"max_position_error": 1e-7}}
    summary = record_run(prepare(config), [McapRecorder(view_hz=None)], root=tmp_path).summary
    line = status_sentence(summary)
    assert line.startswith("stopped early: diverged: position error ") and " mm over 0 mm at t = " in line
    assert line.endswith(f"the folder holds the {summary['steps']} steps before it"), line


@pytest.mark.parametrize(("status", "reason", "expected"), [
    ("incomplete", f"{stopped_how(signal.SIGINT)} at t = 2.310 s",
     "interrupted by Ctrl-C at t = 2.310 s; the folder holds every step done"),
    ("incomplete", f"{stopped_how(signal.SIGTERM)} at t = 0.500 s",
     "terminated by SIGTERM (kill or timeout) at t = 0.500 s; the folder holds every step done"),
    ("incomplete", f"{stopped_how(signal.SIGHUP)} at t = 0.500 s",
     "terminated by SIGHUP (its terminal closed) at t = 0.500 s; the folder holds every step done"),
    ("incomplete", f"{stopped_how(signal.SIGINT)} before the first step",
     "interrupted by Ctrl-C before the first step; nothing was simulated"),
    ("incomplete", "failed before the first step (disk full)",
     "failed before the first step (disk full); nothing was simulated"),
    ("incomplete", "failed at t = 1.000 s (/x/run.mcap: no space left on device)",
     "failed at t = 1.000 s (/x/run.mcap: no space left on device); the folder holds the 1000 steps done"),
    ("incomplete", "controller failed: controller 'flaky' raised ValueError",
     "stopped early: the controller failed: controller 'flaky' raised ValueError; the folder holds the 1000 "
     "steps done"),
    ("incomplete", "reference infeasible: trajectory 'x' is infeasible on ur5 at t = 1.000 s",
     "stopped early: the reference turned infeasible: trajectory 'x' is infeasible on ur5 at t = 1.000 s; "
     "the folder holds the 1000 steps done"),
    ("incomplete", "recording failed: /x/run.mcap: no space left on device",
     "completed, but its recording failed: /x/run.mcap: no space left on device; summary.json holds the metrics"),
    ("died", "died at t ≈ 1.000 s",
     "died at t ≈ 1.000 s: the process running it ended before it finished the folder; the folder holds the "
     "1000 steps done"),
    ("incomplete", "unknown: the recording ends at t = 1.000 s without a stop message",
     "ended without saying how: the recording ends at t = 1.000 s without a stop message"),
])
def test_every_stop_reason_has_its_sentence(status: str, reason: str, expected: str) -> None:
    """Each stop reason the loop, the run folder and the readers write reads as a sentence of what happened."""
    assert status_sentence({"status": status, "stop_reason": reason, "steps": 1000}) == expected


def test_excitation_groups_split_by_the_checks_thresholds() -> None:
    """A well excited column is 'excited', one 1e-6 as informative 'barely excited', a zero column 'not
    excited'; barely and not together are the check's poorly excited parameters."""
    rng = np.random.default_rng(0)
    Y = rng.standard_normal((400, 6, 3))
    Y[:, :, 1] *= 1e-3  # information ∝ the square: 1e-6 of the first's
    Y[:, :, 2] = 0.0
    ex = identifiability(Y, 1e-3, ("a", "b", "c"), np.ones(3))
    groups = excitation_groups(ex)
    assert groups == {"excited": ("a",), "barely excited": ("b",), "not excited": ("c",)}
    assert set(ex.poorly_excited) == {"b", "c"}


def _section(names: tuple[str, ...], Y: np.ndarray, rows: dict[str, dict[str, float | None]],
             relative: dict[str, float]) -> dict:  # type: ignore[type-arg]
    ex = identifiability(Y, 1e-2, names, np.ones(len(names)))
    metrics = {"parameter_error": dict.fromkeys(names, 0.01), "parameter_error_relative": relative,
               "parameter_settle_10pct_s": dict.fromkeys(names)}
    section = parameter_section(metrics, ex, rows)
    assert section is not None
    return section


def test_the_claim_is_one_line_by_family() -> None:
    """Mass and first moments settled (one barely excited, its error said), inertia not excited, friction
    counted: one clause per family, no parameter listed one by one but the exception."""
    names = ("payload.m", "payload.mc_x", "payload.mc_y", "payload.I_xx", "fv.a", "fc.a", "fc.b")
    Y = np.zeros((100, 6, len(names)))
    Y[:, 0, 0], Y[:, 1, 1], Y[:, 2, 2] = 1.0, np.linspace(0.0, 1.0, 100), 1e-3
    Y[:, 3, 4], Y[:, 4, 5], Y[:, 5, 6] = 1.0, 1.0, 1.0
    settled = {"error": 0.001, "settle_5pct_s": 0.5, "settle_2pct_s": 3.4}
    rows = {"payload.m": settled, "payload.mc_x": settled | {"settle_2pct_s": 1.0},
            "payload.mc_y": {"error": 0.41, "settle_5pct_s": None, "settle_2pct_s": None},
            "payload.I_xx": {"error": 0.2, "settle_5pct_s": None, "settle_2pct_s": None},
            "fv.a": settled, "fc.a": settled, "fc.b": {"error": 0.3, "settle_5pct_s": None, "settle_2pct_s": None}}
    section = _section(names, Y, rows, dict.fromkeys(names, 1.0))
    assert section["claim"] == ("payload mass and first moments within 2 % of their prior range from t = 3.4 s "
                                "(mc_y barely excited: 41 %); inertia not excited by this path; "
                                "friction: 2 of 3 within 5 %")


def test_the_claim_says_a_family_that_did_not_settle_and_the_looser_level() -> None:
    """Mass within 5 % only, first moments not within 5 %: each says its own level, from when, or its error."""
    names = ("payload.m", "payload.mc_x")
    Y = np.zeros((100, 6, 2))
    Y[:, 0, 0], Y[:, 1, 1] = 1.0, 1.0
    rows = {"payload.m": {"error": 0.03, "settle_5pct_s": 1.25, "settle_2pct_s": None},
            "payload.mc_x": {"error": 0.3, "settle_5pct_s": None, "settle_2pct_s": None}}
    section = _section(names, Y, rows, dict.fromkeys(names, 0.5))
    assert section["claim"] == ("payload mass within 5 % of its prior range from t = 1.25 s; "
                                "first moments not yet settled (30 % at the end)")


def test_prior_range_scale_gives_a_zero_parameter_a_finite_error_and_a_settle_time() -> None:
    """θ = 0 (its |θ|-relative error undefined): over the range [−1, 1] its error 0.01 is 0.5 % at the end, and
    it settles within 2 % at the first step after which it stays within 0.04."""
    t = np.arange(3000) * 1e-3
    true = np.zeros((3000, 2))
    true[:, 1] = 2.0
    hat = np.column_stack([0.5 * np.exp(-3 * t) + 0.01, 2.0 + 0.8 * np.exp(-3 * t)])
    rows = prior_range_rows(t, hat, true, ("z", "m"), np.array([-1.0, 0.0]), np.array([1.0, 4.0]))
    assert rows is not None
    assert rows["z"]["error"] == pytest.approx(abs(hat[-1, 0]) / 2.0) and np.isfinite(rows["z"]["error"])
    first_in = t[np.flatnonzero(np.abs(hat[:, 0]) / 2.0 > 0.02)[-1] + 1]
    assert rows["z"]["settle_2pct_s"] == pytest.approx(first_in)
    assert rows["m"]["settle_5pct_s"] == pytest.approx(t[np.flatnonzero(0.8 * np.exp(-3 * t) / 4.0 > 0.05)[-1] + 1])


def test_prior_range_settle_times_streamed_equal_whole() -> None:
    """Fed block by block (simulate's watch) or whole (replay): the same settle times and final errors; the
    default scale of relative_parameter_errors is unchanged (|θ|)."""
    from darc_cli.metrics import relative_parameter_errors

    rng = np.random.default_rng(1)
    t = np.arange(2000) * 1e-3
    true = np.tile([0.0, 1.5, -0.3], (2000, 1))
    hat = true + rng.standard_normal((2000, 3)) * np.exp(-3 * t)[:, None] * 0.2
    lo, hi = np.array([-1.0, 0.0, -1.0]), np.array([1.0, 3.0, 1.0])
    streamed = PriorRangeErrors(("a", "b", "c"), lo, hi)
    for k in range(0, 2000, 333):
        streamed.add(t[k:k + 333], hat[k:k + 333], true[k:k + 333])
    assert streamed.rows() == prior_range_rows(t, hat, true, ("a", "b", "c"), lo, hi)
    assert np.array_equal(relative_parameter_errors(hat, true, lo, hi)[:, 1], np.abs(hat - true)[:, 1] / 1.5)
