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
from darc_cli.run_summary import parameter_section, status_sentence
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
    claim = " ".join(out[out.index("claim:"):out.index("run folder:")].split())
    assert "payload inertia" in claim.split("not excited by this path: ")[1], claim


def test_replay_at_60_columns_wraps_without_cutting_anything(quick: tuple[Path, str], tmp_path: Path) -> None:
    """`darc replay` of the run at COLUMNS=60: every line ≤ 60, the same groups and claim words as at 100."""
    folder, wide = quick
    result = runner.invoke(app, ["replay", str(folder), "--rrd", str(tmp_path / "r.rrd")], env={"COLUMNS": "60"})
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert max(len(line) for line in lines) <= 60, max(lines, key=len)

    def claim(text: str) -> str:
        return " ".join(text[text.index("claim:"):text.index("run folder:")].split())

    assert claim(result.stdout) == claim(wide)
    for group in ("excited (", "barely excited (", "not excited ("):
        assert (group in result.stdout) == (group in wide)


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
    assert {"error_relative", "error", "unit", "settle_2pct_s", "settle_5pct_s", "excitation"} <= set(row)
    assert "payload inertia" in view["parameters"]["claim"]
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


def test_the_claim_names_what_converged_and_what_the_path_cannot_inform() -> None:
    """Mass settled, a first moment not yet, inertia not excited: the claim says each, family by family."""
    names = ("payload.m", "payload.mc_x", "payload.I_xx")
    Y = np.zeros((100, 6, 3))
    Y[:, 0, 0], Y[:, 1, 1] = 1.0, np.linspace(0.0, 1.0, 100)
    ex = identifiability(Y, 1e-2, names, np.ones(3))
    metrics = {"parameter_error": dict.fromkeys(names, 0.01),
               "parameter_error_relative": {"payload.m": 0.004, "payload.mc_x": 0.3, "payload.I_xx": 1.0},
               "parameter_settle_10pct_s": {"payload.m": 0.5, "payload.mc_x": None, "payload.I_xx": None},
               "parameter_settle_5pct_s": {"payload.m": 0.8, "payload.mc_x": None, "payload.I_xx": None},
               "parameter_settle_2pct_s": {"payload.m": 1.25, "payload.mc_x": None, "payload.I_xx": None}}
    section = parameter_section(metrics, ex)
    assert section is not None
    assert section["claim"] == ("payload mass within 10 % from t = 0.5 s, 5 % from 0.8 s, 2 % from 1.25 s; "
                                "not yet within 10 %: payload first moments; not excited by this path: "
                                "payload inertia")
