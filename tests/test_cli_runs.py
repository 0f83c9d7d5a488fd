"""`darc runs`, `darc compare`, `darc export` on real run folders (MCAP read back with the mcap library)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.recorders.mcap import read_mcap

runner = CliRunner()


def _sim(root: Path, *args: str) -> Path:
    before = {p.name for p in root.iterdir()} if root.exists() else set()
    result = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(root), "--duration", "1.5", *args])
    assert result.exit_code == 0, result.output
    (new,) = [p for p in root.iterdir() if p.name not in before]
    return new


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Six short runs: darc twice (same seed), pd, two seeds with noise, and a UR10 run."""
    root = tmp_path_factory.mktemp("logs")
    return {
        "darc": _sim(root, "-c", "darc", "-s", "payload"),
        "darc_again": _sim(root, "-c", "darc", "-s", "payload"),
        "pd": _sim(root, "-c", "pd", "-s", "payload"),
        "seed1": _sim(root, "-c", "darc", "-s", "payload+disturbance", "--seed", "1"),
        "seed2": _sim(root, "-c", "darc", "-s", "payload+disturbance", "--seed", "2"),
        "ur10": _sim(root, "-r", "ur10", "-c", "darc", "-s", "payload"),
    }


def _compare(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["compare", *args], terminal_width=250)


def test_runs_refuses_a_missing_root_and_unknown_filters(runs: dict[str, Path], tmp_path: Path) -> None:
    root = str(runs["darc"].parent)
    one_line_error(runner.invoke(app, ["runs", "--root", str(tmp_path / "nope")]), "does not exist")
    one_line_error(runner.invoke(app, ["runs", "--root", root, "--status", "bogus"]), "unknown status 'bogus'")
    one_line_error(runner.invoke(app, ["runs", "--root", root, "--controller", "lqr"]), "unknown controller 'lqr'")
    one_line_error(runner.invoke(app, ["runs", "--root", root, "--limit", "0"]), "--limit must be ≥ 1")


def test_unwritable_outputs_are_one_line(runs: dict[str, Path], tmp_path: Path) -> None:
    """An output path that is a folder, or cannot be written: one line, exit 2; missing folders are created."""
    run = str(runs["darc"])
    one_line_error(runner.invoke(app, ["export", run, "--parquet", str(tmp_path)]), "is a folder")
    one_line_error(runner.invoke(app, ["export", run, "--csv", "/proc/darc-nope"]), "cannot use")
    one_line_error(_compare(run, run, "--plot", "/proc/darc-nope.png"), "cannot use")
    deep = tmp_path / "new" / "sub" / "replay.rrd"
    assert runner.invoke(app, ["replay", run, "--rrd", str(deep)]).exit_code == 0 and deep.stat().st_size > 0


def test_decimation_is_recorded_and_shows_in_the_config_diff(runs: dict[str, Path], tmp_path: Path) -> None:
    """`--decimate 10` is an output choice: summary.json says it, and compare lists it as record.decimate."""
    thin = _sim(tmp_path / "logs", "-c", "darc", "-s", "payload", "--decimate", "10")
    summary = json.loads((thin / "summary.json").read_text())
    assert summary["recording"]["run.mcap"] == {"decimate": 10}
    result = _compare(str(runs["darc"]), str(thin), "--json")
    assert json.loads(result.output)["config_diff"] == {"record.decimate": [1, 10]}


def test_runs_lists_and_filters(runs: dict[str, Path]) -> None:
    """`darc runs` lists every folder with its metrics; filters narrow the list."""
    root = runs["darc"].parent
    result = runner.invoke(app, ["runs", "--root", str(root)], terminal_width=250)
    assert result.exit_code == 0, result.output
    assert all(p.name in result.output for p in runs.values())
    only_pd = runner.invoke(app, ["runs", "--root", str(root), "--controller", "pd"], terminal_width=250)
    assert runs["pd"].name in only_pd.output and runs["darc"].name not in only_pd.output
    newest = runner.invoke(app, ["runs", "--root", str(root), "--limit", "2"], terminal_width=250)
    assert f"newest 2 of {len(runs)}" in newest.output


def test_compare_a_run_with_itself_is_exact(runs: dict[str, Path]) -> None:
    """A run against itself: zero diff, exit 0 with --exact, identical configs."""
    result = _compare(str(runs["darc"]), str(runs["darc"]), "--exact")
    assert result.exit_code == 0, result.output
    assert "0 out" in result.output and "the configs are identical" in result.output


def test_the_same_config_twice_is_bit_identical(runs: dict[str, Path]) -> None:
    """Two runs of one config and seed compare equal bit for bit (determinism, end to end)."""
    assert _compare(str(runs["darc"]), str(runs["darc_again"]), "--exact").exit_code == 0


def test_darc_vs_pd_ratios_match_the_summaries(runs: dict[str, Path]) -> None:
    """--json metrics and their ratios agree with the two summary.json files; the config diff is the controller."""
    result = _compare(str(runs["darc"]), str(runs["pd"]), "--json")
    out = json.loads(result.output)
    a, b = (json.loads((runs[k] / "summary.json").read_text())["metrics"] for k in ("darc", "pd"))
    rms = out["metrics"]["position_rms_mm"]
    assert rms == [a["position_rms_mm"], b["position_rms_mm"]]
    assert rms[1] / rms[0] == pytest.approx(b["position_rms_mm"] / a["position_rms_mm"])
    assert out["metrics"]["position_rms_axis_mm[z]"] == [a["position_rms_axis_mm"][2], b["position_rms_axis_mm"][2]]
    assert set(out["config_diff"]) == {"controller.kind"}
    assert result.exit_code == 0 and out["ok"] is False  # the signals differ, but a plain compare is a report
    # pd estimates nothing: its parameter error is absent ("—"), not a perfect 0; counts print as integers
    assert out["metrics"]["parameter_error_norm"] == [a["parameter_error_norm"], None]
    table = _compare(str(runs["darc"]), str(runs["pd"])).output
    norm_row = next(line for line in table.splitlines() if "parameter_error_relative_norm" in line)
    assert norm_row.rstrip(" │").endswith("—")
    steps_row = next(line for line in table.splitlines() if "│ steps" in line)
    assert f"{a['steps']} " in steps_row and "e+" not in steps_row


def test_two_seeds_differ_exactly_but_not_generously(runs: dict[str, Path]) -> None:
    """Two seeds: --exact fails naming the noisy signals; a generous --abstol passes; only `seed` differs."""
    exact = _compare(str(runs["seed1"]), str(runs["seed2"]), "--exact")
    assert exact.exit_code == 1
    assert "out d:" in exact.output and "out v_meas:" in exact.output
    generous = _compare(str(runs["seed1"]), str(runs["seed2"]), "--abstol", "1e3")
    assert generous.exit_code == 0, generous.output
    diff = json.loads(_compare(str(runs["seed1"]), str(runs["seed2"]), "--json").output)["config_diff"]
    assert diff == {"seed": [1, 2]}


def test_reltol_is_relative_to_the_baseline(runs: dict[str, Path]) -> None:
    """Tolerance is max(abstol, reltol·|baseline|): a huge reltol passes every nonzero baseline sample."""
    out = json.loads(_compare(str(runs["seed1"]), str(runs["seed2"]), "--reltol", "1e9", "--json").output)
    outs = {s["name"] for s in out["signal_diff"][0]["signals"] if s["status"] == "out"}
    # q and p never cross zero here, so every sample is within reltol·|baseline|
    assert "q" not in outs and "p" not in outs
    exact = json.loads(_compare(str(runs["seed1"]), str(runs["seed2"]), "--json").output)
    assert {"q", "p"} <= {s["name"] for s in exact["signal_diff"][0]["signals"] if s["status"] == "out"}


def test_compare_of_different_robots_warns(runs: dict[str, Path]) -> None:
    """UR5 vs UR10: a clear warning, and the metrics are still compared."""
    result = _compare(str(runs["darc"]), str(runs["ur10"]))
    assert "different robots" in result.output and "position_rms_mm" in result.output


def test_compare_plot_writes_a_png(runs: dict[str, Path], tmp_path: Path) -> None:
    """--plot overlays error norms and estimates in a real PNG."""
    png = tmp_path / "cmp.png"
    _compare(str(runs["darc"]), str(runs["pd"]), str(runs["seed1"]), "--plot", str(png))
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000
    same = _compare(str(runs["darc"]), str(runs["darc"]), "--plot", str(tmp_path / "same.png"))
    assert same.exit_code == 0 and (tmp_path / "same.png").stat().st_size > 20_000, same.output


def test_run_ids_resolve_by_prefix(runs: dict[str, Path]) -> None:
    """A unique prefix names a run; a shared prefix is ambiguous; an unknown id is named."""
    root = runs["darc"].parent
    prefix = runs["pd"].name.split("-circle")[0]
    ok = _compare("--root", str(root), prefix, runs["pd"].name)
    assert ok.exit_code == 0, ok.output
    one_line_error(_compare("--root", str(root), "2026", runs["pd"].name), "ambiguous")
    one_line_error(_compare("--root", str(root), "19990101", runs["pd"].name), "no run matches '19990101'")
    one_line_error(_compare(str(runs["pd"])), "at least two runs")


@pytest.mark.parametrize("damage", ["truncate", "corrupt"])
def test_damaged_mcap_is_one_line(runs: dict[str, Path], tmp_path: Path, damage: str) -> None:
    """A truncated or corrupted run.mcap: one line naming the file, exit 2."""
    import shutil

    folder = tmp_path / runs["pd"].name
    shutil.copytree(runs["pd"], folder)
    path = folder / "run.mcap"
    data = bytearray(path.read_bytes())
    at = len(data) * 4 // 5  # inside the second chunk: the first 1000 steps are whole
    if damage == "truncate":
        path.write_bytes(bytes(data[:at]))
    else:
        data[at : at + 4096] = b"\xff" * 4096
        path.write_bytes(bytes(data))
    one_line_error(_compare(str(folder), str(runs["pd"])), "run.mcap", "--salvage")
    salvaged = runner.invoke(app, ["export", str(folder), "--csv", str(tmp_path / "csv"), "--salvage"])
    assert salvaged.exit_code == 0, salvaged.output
    rows = len((tmp_path / "csv" / "trace.csv").read_text().splitlines()) - 1
    assert 0 < rows == read_mcap(path, salvage=True).steps < read_mcap(runs["pd"] / "run.mcap").steps  # before it


def test_export_csv_and_parquet_round_trip(runs: dict[str, Path], tmp_path: Path) -> None:
    """`darc export` writes CSV and Parquet whose columns equal the MCAP signals."""
    import pyarrow.parquet as pq

    run = read_mcap(runs["darc"] / "run.mcap")
    result = runner.invoke(app, ["export", str(runs["darc"]), "--csv", str(tmp_path / "csv"),
                                 "--parquet", str(tmp_path / "run.parquet")])
    assert result.exit_code == 0, result.output
    header = (tmp_path / "csv" / "trace.csv").read_text().splitlines()[0].split(",")
    data = np.loadtxt(tmp_path / "csv" / "trace.csv", delimiter=",", skiprows=1)
    col = header.index("q.elbow_joint")
    assert np.array_equal(data[:, col], run.arrays["q"][:, 2])
    assert np.array_equal(data[:, header.index("theta_hat.payload.m")], run.arrays["theta_hat"][:, 0])
    table = pq.read_table(tmp_path / "run.parquet")
    assert np.array_equal(table.column("e.rz").to_numpy(), run.arrays["e"][:, 5])
    assert table.num_rows == run.steps
    events_meta = json.loads(table.schema.metadata[b"darc.events"])
    assert [ev["text"] for ev in events_meta] == [ev.text for ev in run.events]
    events = (tmp_path / "csv" / "events.csv").read_text()
    assert "run completed" in events
    one_line_error(runner.invoke(app, ["export", str(runs["darc"])]), "needs a target")


def _rrd_verify(path: Path) -> None:
    import subprocess
    import sys

    check = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
                           capture_output=True, text=True, timeout=180)
    assert check.returncode == 0, check.stdout + check.stderr


def test_replay_rebuilds_a_verified_recording_from_the_mcap(runs: dict[str, Path], tmp_path: Path) -> None:
    """`darc replay RUN --rrd OUT` rebuilds the Rerun recording from run.mcap alone and prints the summary."""
    out = tmp_path / "replay.rrd"
    result = runner.invoke(app, ["replay", str(runs["seed1"]), "--rrd", str(out)], terminal_width=200)
    assert result.exit_code == 0, result.output
    assert "position error RMS [mm]" in result.output and "complete" in result.output
    _rrd_verify(out)


def test_compare_rrd_holds_every_run(runs: dict[str, Path], tmp_path: Path) -> None:
    """`compare --rrd FILE` writes one verified recording with each run under its own entity prefix."""
    from rerun.chunk import RrdReader

    out = tmp_path / "cmp.rrd"
    _compare(str(runs["darc"]), str(runs["pd"]), "--rrd", str(out))
    _rrd_verify(out)
    from darc_cli.recorders.rerun import _entity

    paths = {str(chunk.entity_path) for chunk in RrdReader(out).stream().to_chunks()}
    for key in ("darc", "pd"):
        assert any(p.startswith(f"/runs/{_entity(runs[key].name)}/") for p in paths), paths
