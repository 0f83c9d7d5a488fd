"""`darc simulate`: run folders, reproducibility from config.toml, Ctrl-C, and bad input before anything runs."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.recorders.mcap_reader import read_mcap

runner = CliRunner()


def _simulate(out: Path, *args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["simulate", "--quiet", "--out", str(out), *args], terminal_width=200)


def _only_run(out: Path) -> Path:
    runs = [p for p in out.iterdir() if p.is_dir()]
    assert len(runs) == 1, runs
    return runs[0]


@pytest.mark.process
def test_simulate_darc_alone_writes_a_run_folder(tmp_path: Path) -> None:
    """`darc simulate --controller darc` with defaults: metrics table and a complete run folder (§6)."""
    result = _simulate(tmp_path, "--controller", "darc")
    assert result.exit_code == 0, result.output
    for needle in ("position error RMS [mm]", "orientation error RMS [mrad]", "torque RMS", "time saturated"):
        assert needle in result.output
    folder = _only_run(tmp_path)
    assert folder.name.endswith("-ur5-darc-circle-nominal")
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["stop_reason"] == "completed"
    assert summary["seed"] == 0 and summary["versions"]["pinocchio"]
    assert summary["metrics"]["position_rms_mm"] > 0
    assert {"config.toml", "summary.json", "run.mcap", "run.rrd"} <= {p.name for p in folder.iterdir()}
    assert read_mcap(folder / "run.mcap").arrays["q"].shape == (summary["steps"], 6)


@pytest.mark.process
def test_config_toml_reproduces_the_run_bit_for_bit(tmp_path: Path) -> None:
    """`darc simulate --config RUN/config.toml` gives the same trace, bit for bit, in a new folder."""
    first = _simulate(tmp_path / "a", "-r", "ur10", "-c", "darc", "-s", "payload+disturbance", "--duration", "1",
                      "--seed", "7", "--npz", "--no-rrd")
    assert first.exit_code == 0, first.output
    run_a = _only_run(tmp_path / "a")
    second = _simulate(tmp_path / "b", "--config", str(run_a / "config.toml"), "--npz", "--no-rrd")
    assert second.exit_code == 0, second.output
    run_b = _only_run(tmp_path / "b")
    assert (run_a / "config.toml").read_text() == (run_b / "config.toml").read_text()
    with np.load(run_a / "trace.npz") as za, np.load(run_b / "trace.npz") as zb:
        assert sorted(za.files) == sorted(zb.files)
        for key in za.files:
            assert np.array_equal(za[key], zb[key]), key


@pytest.mark.process
def test_flags_override_the_config_file(tmp_path: Path) -> None:
    """CLI flags win over --config, which wins over the scenario preset."""
    cfg = tmp_path / "my.toml"
    cfg.write_text('scenario = "payload"\nduration = 1.0\n[controller]\nkind = "pd"\n')
    result = _simulate(tmp_path / "runs", "--config", str(cfg), "--controller", "nonlinear")
    assert result.exit_code == 0, result.output
    folder = _only_run(tmp_path / "runs")
    text = (folder / "config.toml").read_text()
    assert 'kind = "nonlinear"' in text and "mass = 3.0" in text and "duration = 1.0" in text


@pytest.mark.process
def test_no_gravity_turns_pd_gravity_compensation_off(tmp_path: Path) -> None:
    """`--no-gravity` (docs/design.md §3) is written to the config as controller.gravity_compensation = false."""
    result = _simulate(tmp_path, "-c", "pd", "--no-gravity", "--duration", "0.5", "--no-rrd")
    assert result.exit_code in (0, 1), result.output  # the arm may sag past the stop threshold
    assert "gravity_compensation = false" in (_only_run(tmp_path) / "config.toml").read_text()


@pytest.mark.process
def test_run_folders_are_never_overwritten(tmp_path: Path) -> None:
    """Two identical runs in the same second get two folders."""
    for _ in range(2):
        assert _simulate(tmp_path, "--duration", "0.5").exit_code == 0
    assert len([p for p in tmp_path.iterdir() if p.is_dir()]) == 2


BAD = [
    (["--controller", "lqr"], "--controller: unknown controller 'lqr'"),
    (["--scenario", "storm"], "unknown scenario 'storm'"),
    (["--parameters", "mass"], "--parameters must be 'payload'"),
    (["--robot", "kuka"], "unknown robot 'kuka'"),
    (["--duration", "0"], "--duration must be > 0 (got 0)"),
    (["--duration", "-3"], "--duration must be > 0 (got -3)"),
    (["--rate", "3000"], "not a whole number of nanoseconds"),
    (["--trajectory", "nope"], "nope"),
    (["--seed", "-1"], "--seed must be ≥ 0 (got -1)"),
    (["--duration", "inf"], "--duration must be a finite number (got inf)"),
    pytest.param(["--duration", "1e7"], "for its files (run.mcap, run.rrd)", marks=pytest.mark.process),
]


@pytest.mark.parametrize(("args", "needle"), BAD)
def test_bad_flags_fail_before_anything_runs(tmp_path: Path, args: list[str], needle: str) -> None:
    """Unknown controller/scenario/parameter set/robot, bad duration or rate: one line, exit 2, no folder."""
    one_line_error(_simulate(tmp_path, *args), needle)
    assert not tmp_path.exists() or not any(tmp_path.iterdir())


@pytest.mark.process
def test_writer_processes_start_before_the_config_and_go_with_a_refused_run(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The writers start before the config is resolved (their imports overlap this process's and the run's
    preparation); a run refused after that (a bad flag, an infeasible path) stops them before the command
    returns, each unstarted, with nothing written."""
    import darc_cli.config
    import darc_cli.recorders.worker as worker

    started: list[worker.Worker] = []
    spawn = worker.Worker.__init__

    def counted(self: worker.Worker, target: str) -> None:
        spawn(self, target)
        started.append(self)

    monkeypatch.setattr(worker.Worker, "__init__", counted)
    resolve = darc_cli.config.resolve_config
    seen: list[int] = []
    monkeypatch.setattr(darc_cli.config, "resolve_config",
                        lambda *a, **k: (seen.append(len(started)), resolve(*a, **k))[1])
    one_line_error(_simulate(tmp_path, "--controller", "lqr"), "unknown controller 'lqr'")
    assert seen == [2] and len(started) == 2  # run.mcap's and run.rrd's, before the config
    assert all(w.proc.poll() is not None for w in started)  # gone when the command returns
    far = tmp_path / "far.toml"
    far.write_text('kind = "circle"\nname = "far"\ndescription = "too big"\nradius = 0.9\nperiod = 8.0\nturns = 1\n'
                   'ramp = 2.0\nplane = "xy"\ncenter_direction = [1.0, 0.0, 0.0]\n')
    one_line_error(_simulate(tmp_path / "runs", "--trajectory", str(far), "--no-mcap"), "infeasible on ur5 at t =")
    assert len(started) == 3 and started[2].proc.poll() is not None
    assert not (tmp_path / "runs").exists() or not any((tmp_path / "runs").iterdir())


@pytest.mark.process
def test_an_unrecorded_run_loads_no_recorder_library(tmp_path: Path) -> None:
    """`darc simulate --no-mcap --no-rrd` imports neither recorder nor its libraries (the MCAP one's protobuf
    schemas ≈ 0.1 s of CPU, the Rerun SDK): a run pays only for the files it writes."""
    code = ("import sys\nfrom darc_cli.__main__ import main\nsys.argv = ['darc', *sys.argv[1:]]\n"
            "try:\n    main()\nfinally:\n    print('LOADED', *sorted(m for m in ('darc_cli.recorders.mcap', "
            "'darc_cli.recorders.rerun', 'foxglove_schemas_protobuf', 'rerun', 'mcap') if m in sys.modules))")
    done = subprocess.run([sys.executable, "-c", code, "simulate", "--quiet", "--duration", "0.2", "--no-mcap",
                           "--no-rrd", "--out", str(tmp_path)], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "DARC_CACHE_DIR": str(tmp_path / "cache")})
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines()[-1].split() == ["LOADED"], done.stdout


BAD_CONFIG = [
    ("[controller]\nK = [400.0, 400.0, 0.0, 20.0, 20.0, 20.0]\n", "positive definite"),
    ("[controller]\nLambda = [40.0, 40.0, 40.0, -1.0, 40.0, 40.0]\n", "positive definite"),
    ("[controller]\nparameters = 'payload'\ngamma = [1.0, 1.0, 1.0, 1.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n",
     "Γ must be ≥ 0"),
    ("[controller]\nparameters = 'payload'\ntheta_min = [9.0, -1, -1, -1, 0, -0.2, 0, -0.2, -0.2, 0]\n",
     "theta_min[0] = 9 > theta_max[0]"),
    ("[controller]\nparameters = 'payload'\ntheta_nominal = [8.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\n",
     "theta_nominal[0] = 8 is outside"),
    ("[controller]\nparameters = 'payload'\ngamma = [1.0, 1.0]\n", "sizes"),
    ("[controller]\nparameters = 'friction'\ngamma = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]\n"
     "theta_min = [0.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]\ntheta_max = [1.0, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n"
     "theta_nominal = [0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5, 0.5]\n", "'friction' has 12 parameters"),
    ("[plant]\nsubsteps = 3\n", "does not divide"),
    ("[plant]\nviscous = [1.0, 1.0, -1.0, 1.0, 1.0, 1.0]\n", "negative friction adds energy"),
    ("[plant.payload]\nmass = 2.0\ninertia = [-1.0, 0.01, 0.01, 0.0, 0.0, 0.0]\n", "not positive semi-definite"),
    ("[plant.payload]\nmass = 2.0\ninertia = [0.1, 0.01, 0.01, 0.0, 0.0, 0.0]\n", "triangle inequality"),
    ("[plant.payload]\nmass = 50.0\n", "above ur5's rated payload 5 kg"),
    ("[plant]\nfrobnicate = 1\n", "'plant.frobnicate' is not a known field"),
    ("duration = 'long'\n", "'duration'"),
    ("[controller\n", "not valid TOML"),
]


@pytest.mark.parametrize(("text", "needle"), BAD_CONFIG)
def test_bad_config_fails_before_anything_runs(tmp_path: Path, text: str, needle: str) -> None:
    """Gains not PD, Γ < 0, θ_min > θ_max, θ̂(0) outside, substeps, payload over limit, typos: one line, exit 2."""
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "runs"
    one_line_error(_simulate(out, "--config", str(cfg)), needle)
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.process
def test_infeasible_reference_is_refused_with_time_and_reason(tmp_path: Path) -> None:
    """A path out of reach is refused before the run: first bad time, EE pose and reason."""
    spec = tmp_path / "far.toml"
    spec.write_text('kind = "circle"\nname = "far"\ndescription = "too big"\nradius = 0.9\nperiod = 8.0\nturns = 1\n'
                    'ramp = 2.0\nplane = "xy"\ncenter_direction = [1.0, 0.0, 0.0]\n')
    out = tmp_path / "runs"
    result = _simulate(out, "--trajectory", str(spec))
    one_line_error(result, "infeasible on ur5 at t =", "EE at [")
    assert not out.exists() or not any(out.iterdir())


@pytest.mark.process
def test_ctrl_c_keeps_a_valid_folder_marked_incomplete(tmp_path: Path) -> None:
    """A real `darc simulate` sent SIGINT mid-run exits non-zero and leaves a readable, incomplete folder."""
    exe = shutil.which("darc")
    assert exe
    # 600 s: still running when the first chunk is on disk, however fast the loop (it is stopped long before)
    proc = subprocess.Popen([exe, "simulate", "--quiet", "--out", str(tmp_path), "--duration", "600",
                             "--trajectory", "circle", "-s", "payload"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"})
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:  # wait until the loop runs: the MCAP holds its first 1000-step chunk
        files = [p / "run.mcap" for p in tmp_path.iterdir() if (p / "run.mcap").exists()]
        if files and files[0].stat().st_size > 1_000_000:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode != 0, out
    assert "Traceback" not in err, err
    folder = _only_run(tmp_path)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["status"] == "incomplete" and summary["stop_reason"].startswith("interrupted")
    assert 0 < summary["steps"] < 600000
    run = read_mcap(folder / "run.mcap")
    assert run.arrays["t"].shape == (summary["steps"],) and run.stop_reason.startswith("interrupted")
    for tool in (["rrd", "verify", str(folder / "run.rrd")], ["mcap", "check", str(folder / "run.mcap")]):
        check = subprocess.run([sys.executable, "-m", "rerun", *tool], capture_output=True, text=True, timeout=120)
        assert check.returncode == 0 and "PROBLEM" not in check.stdout + check.stderr, check.stdout + check.stderr
    assert "interrupted by Ctrl-C at t = " in out and "the folder holds every step done" in out


def test_python_api_returns_arrays_and_metrics() -> None:
    """`darc_cli.simulate(config)` → result with NumPy trace arrays and metrics, for notebooks."""
    import darc_cli

    result = darc_cli.simulate({"robot": "ur5", "duration": 0.5, "controller": {"kind": "pd"}})
    arrays = result.arrays()
    assert arrays["q"].shape == (500, 6) and arrays["tau"].dtype == np.float64
    assert result.metrics.steps == 500 and np.isfinite(result.metrics.position_rms_mm)
    assert sys.modules["darc_cli.simulation"].SimulationResult is type(result)
