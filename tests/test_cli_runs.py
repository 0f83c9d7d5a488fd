"""`darc runs`, `darc compare`, `darc export` on real run folders (MCAP read back with the mcap library)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.recorders.mcap_reader import read_mcap

#: every test here starts processes (writers, workers, subprocesses) or waits on signals
pytestmark = pytest.mark.process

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
    one_line_error(runner.invoke(app, ["runs", "--root", root, "--controller", " "]), "empty controller name")
    none = runner.invoke(app, ["runs", "--root", root, "--controller", "lqr"])  # a plugin's name is a name like any
    assert none.exit_code == 0 and "darc" not in none.stdout.split("controller")[-1]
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
    with open(path, "rb") as f:  # inside the chunk of steps 1000…: the first 1000 steps are whole
        chunk = min((c for c in make_reader(f).get_summary().chunk_indexes if c.message_start_time >= 10**9),
                    key=lambda c: c.chunk_start_offset)
    at = chunk.chunk_start_offset + chunk.chunk_length // 2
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
    from darc_cli.recorders.rerun_setup import entity_part

    paths = {str(chunk.entity_path) for chunk in RrdReader(out).stream().to_chunks()}
    for key in ("darc", "pd"):
        assert any(p.startswith(f"/runs/{entity_part(runs[key].name)}/") for p in paths), paths


# --------------------------------------------------------------------------
# summary.json held against run.mcap's CRC-checked copy and the files it lists
# --------------------------------------------------------------------------


@pytest.fixture
def trust_runs(tmp_path: Path) -> dict[str, Path]:
    """Three 0.2 s darc runs with run.rrd (distinct seeds), in their own logs folder."""
    root = tmp_path / "logs"
    out = {}
    for name, seed in (("a", "1"), ("b", "2"), ("c", "3")):
        before = {p.name for p in root.iterdir()} if root.exists() else set()
        result = runner.invoke(app, ["simulate", "--quiet", "--out", str(root), "--duration", "0.2", "--seed", seed])
        assert result.exit_code == 0, result.output
        (out[name],) = [p for p in root.iterdir() if p.name not in before]
    return out


def _edit(folder: Path, **changes: object) -> dict:
    path = folder / "summary.json"
    summary = json.loads(path.read_text())
    original = json.loads(path.read_text())
    for key, value in changes.items():
        if key == "position_rms_mm":
            summary["metrics"][key] = value
        else:
            summary[key] = value
    path.write_text(json.dumps(summary))
    return original


def _listed(root: Path, *flags: str) -> tuple[dict[str, str], str, str]:
    """``darc runs --root`` run: id → status, the table, stderr."""
    result = runner.invoke(app, ["runs", "--root", str(root), *flags], terminal_width=300)
    assert result.exit_code == 0, result.output
    statuses = {}
    for line in result.stdout.splitlines():
        cells = [c.strip() for c in line.split("│") if c.strip()]
        if cells and cells[0].startswith("20"):
            statuses[cells[0]] = cells[-1]
    return statuses, result.stdout, result.stderr


def test_an_edited_metric_is_shown_as_edited_with_the_recorded_value(trust_runs: dict[str, Path]) -> None:
    """position_rms_mm edited in summary.json: `darc runs` says 'edited', names summary.json and shows run.mcap's
    value; replay and compare warn and show the recorded metrics, never the edited ones."""
    a = trust_runs["a"]
    true = _edit(a, position_rms_mm=123.456)["metrics"]["position_rms_mm"]
    statuses, table, err = _listed(a.parent)
    assert statuses[a.name] == "edited" and "123.456" not in table and f"{true:.4f}" in table
    assert "summary.json differs from run.mcap's checked copy (metrics.position_rms_mm 123.456 vs" in err
    assert a.name not in _listed(a.parent, "--status", "complete")[0]
    assert _listed(a.parent, "--status", "edited")[0] == {a.name: "edited"}
    replay = runner.invoke(app, ["replay", str(a), "--rrd", str(a / "x.rrd")], terminal_width=300)
    assert replay.exit_code == 0 and "123.456" not in replay.stdout and "differs from run.mcap" in replay.stderr
    report = json.loads(runner.invoke(app, ["compare", str(a), str(trust_runs["b"]), "--json"]).stdout)
    assert report["metrics"]["position_rms_mm"][0] == true and "differs from run.mcap" in report["warnings"][0]


def test_a_status_edited_to_complete_shows_the_recorded_status(tmp_path: Path) -> None:
    """A run that stopped early (diverged: status incomplete), its summary.json edited to complete: `darc runs`
    says 'edited', not 'complete'; replay prints the recorded status and stop reason."""
    from darc_cli.recorders.mcap import McapRecorder
    from darc_cli.runs import record_run
    from darc_cli.simulation import prepare

    config = {"robot": "ur5", "controller": {"kind": "pd"}, "duration": 0.3, "stop": {"max_position_error": 1e-7}}
    folder = record_run(prepare(config), [McapRecorder(view_hz=None)], root=tmp_path / "logs").folder
    stopped = _edit(folder, status="complete", stop_reason="completed", steps=300)
    assert stopped["status"] == "incomplete" and stopped["stop_reason"].startswith("diverged")
    statuses, _, err = _listed(folder.parent)
    assert statuses == {folder.name: "edited"} and "status \"complete\" vs \"incomplete\"" in err, err
    assert _listed(folder.parent, "--status", "complete")[0] == {}
    replay = runner.invoke(app, ["replay", str(folder), "--rrd", str(tmp_path / "x.rrd")], terminal_width=300)
    assert replay.exit_code == 0 and "stopped early: diverged" in replay.stdout, replay.output


@pytest.mark.parametrize("damage", ["truncated", "flipped", "other run's", "rrd missing", "config missing"])
def test_damaged_or_missing_files_make_a_run_damaged(trust_runs: dict[str, Path], damage: str) -> None:
    """run.mcap cut short, with a flipped bit, replaced by another run's; run.rrd or config.toml deleted: 'damaged'
    (not 'complete', so --status complete leaves it out), one note naming the file and what is wrong."""
    a, c = trust_runs["a"], trust_runs["c"]
    mcap = a / "run.mcap"
    data = mcap.read_bytes()
    needle = {"truncated": "run.mcap is truncated", "flipped": "fails its CRC", "other run's":
              f"run.mcap is the recording of run {c.name}", "rrd missing": "run.rrd is missing (summary.json lists it)",
              "config missing": "config.toml is missing (summary.json lists it)"}[damage]
    if damage == "truncated":
        mcap.write_bytes(data[: len(data) // 2])
    elif damage == "flipped":
        mcap.write_bytes(data[:1000] + bytes([data[1000] ^ 8]) + data[1001:])
    elif damage == "other run's":
        mcap.write_bytes((c / "run.mcap").read_bytes())
    else:
        (a / ("run.rrd" if damage == "rrd missing" else "config.toml")).unlink()
    statuses, _, err = _listed(a.parent)
    assert statuses == {a.name: "damaged", trust_runs["b"].name: "complete", c.name: "complete"}, err
    line = next(x for x in err.splitlines() if a.name in x)
    assert line.startswith("damaged: ") and needle in line, err
    assert a.name not in _listed(a.parent, "--status", "complete")[0]
    if damage == "other run's":
        result = runner.invoke(app, ["replay", str(a), "--rrd", str(a / "x.rrd")], terminal_width=300)
        one_line_error(result, f"is the recording of run {c.name}")


def test_compare_check_of_an_edited_run_uses_the_recorded_metrics(trust_runs: dict[str, Path]) -> None:
    """An edited run compared with itself: the signals still pass (they come from run.mcap), the metrics shown
    are the recorded ones, and a warning names the edited summary.json."""
    a = trust_runs["a"]
    true = _edit(a, position_rms_mm=0.001)["metrics"]["position_rms_mm"]
    result = runner.invoke(app, ["compare", str(a), str(a), "--exact"], terminal_width=300)
    assert result.exit_code == 0 and "check: pass" in result.stdout
    assert "summary.json differs from run.mcap's checked copy" in result.stderr
    assert f"{true:.4g}" in result.stdout and "0.001 " not in result.stdout
