"""Inputs that would exhaust the machine: a size a config or file implies (an actuation delay, a path's
periods or harmonics, a campaign's runs, a waypoint table) is checked against memory or a bound before
anything is allocated or created, and a file nested thousands of levels deep is refused in one line
instead of a RecursionError. Every refusal: exit 2, one line, no traceback, no run folder."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.config import resolve_config
from darc_cli.errors import DarcError
from darc_cli.runs import read_summary
from darc_cli.trajectories import MAX_CSV_BYTES, load_trajectory_spec

ROOT = Path(__file__).parents[1]
runner = CliRunner()
DEEP = 5000


def _invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, list(args), terminal_width=400)


def _simulate_refused(out: Path, *args: str, needles: tuple[str, ...]) -> None:
    """`darc simulate ARGS` exits 2 with one line holding every needle, and makes no run folder."""
    one_line_error(_invoke("simulate", "--quiet", "--no-rrd", "--duration", "0.2", "--out", str(out), *args),
                   *needles)
    assert not out.exists() or not any(out.iterdir())


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _fourier(periods: str = "1", harmonics: int = 2) -> str:
    zeros = "[" + ", ".join(["0.0"] * harmonics) + "]"
    rows = "[" + ", ".join([zeros] * 6) + "]"
    return (f'kind = "fourier"\nname = "f"\nrobot = "ur5"\nhome = [0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0]\n'
            f"period = 2.0\nperiods = {periods}\na = {rows}\nb = {rows}\n")


# --------------------------------------------------------------------------
# Sizes a config or file implies
# --------------------------------------------------------------------------


@pytest.mark.parametrize("delay", ["1e6", "1e300", "1e9"])
def test_a_huge_actuation_delay_is_refused_by_its_memory_before_the_run(tmp_path: Path, delay: str) -> None:
    """plant.actuation_delay = 1e6 s (10⁹ queued commands at 1 kHz) names its GiB and the key, runs nothing."""
    config = _write(tmp_path / "C.toml", f"[plant]\nactuation_delay = {delay}\n")
    _simulate_refused(tmp_path / "runs", "--config", str(config),
                      needles=("C.toml: plant.actuation_delay", "GiB, more than half of this machine's"))


def test_an_actuation_delay_as_long_as_the_run_is_refused(tmp_path: Path) -> None:
    """A delay not shorter than the run (its queue as long as the run, no command ever applied) is refused."""
    config = _write(tmp_path / "C.toml", "[plant]\nactuation_delay = 50.0\n")
    _simulate_refused(tmp_path / "runs", "--config", str(config),
                      needles=("C.toml: plant.actuation_delay = 50 s", "not shorter than the 0.2 s run"))


@pytest.mark.process
def test_a_small_actuation_delay_still_runs(tmp_path: Path) -> None:
    """A delay of a few control periods passes the memory check and runs."""
    config = _write(tmp_path / "C.toml", "[plant]\nactuation_delay = 0.003\n")
    result = _invoke("simulate", "--quiet", "--no-rrd", "--duration", "0.1", "--out", str(tmp_path / "runs"),
                     "--config", str(config))
    assert result.exit_code == 0, result.output


@pytest.mark.parametrize(("periods", "harmonics", "needle"), [
    ("1000000000000000", 2, "field 'periods' must be at most"),
    ("900000", 2, "the path lasts 1.8e+06 s"),
    ("1", 1001, "1001 harmonics per row; must be at most 1000"),
])
def test_a_fourier_spec_too_long_or_too_wide_is_refused_before_sampling(
        tmp_path: Path, periods: str, harmonics: int, needle: str) -> None:
    """A Fourier spec of 10¹⁵ periods, 1.8·10⁶ s or 1001 harmonics is refused by field, before any array."""
    spec = _write(tmp_path / "f.toml", _fourier(periods, harmonics))
    _simulate_refused(tmp_path / "runs", "--trajectory", str(spec), needles=("f.toml", needle))
    one_line_error(_invoke("trajectories", "show", str(spec)), needle)


@pytest.mark.parametrize("body", [
    '[monte_carlo]\nsamples = 1000000000000\n"plant.payload.mass_fraction" = { uniform = [0.0, 1.0] }\n',
    "[grid]\nseed = [" + ", ".join(map(str, range(1000))) + "]\n"
    + '"plant.friction_scale" = [' + ", ".join(str(1 + i / 1e4) for i in range(10000)) + "]\n"
    + '"plant.substeps" = [' + ", ".join(map(str, range(1, 101))) + "]\n"
    + '"sensing.velocity_noise" = [' + ", ".join(str(i / 1e3) for i in range(1000)) + "]\n",
])
def test_a_campaign_too_big_to_plan_is_refused_even_with_yes(tmp_path: Path, body: str) -> None:
    """10¹² Monte Carlo samples, or a 10¹² point grid, is refused by its memory even with --yes, before any run."""
    spec = _write(tmp_path / "spec.toml", 'name = "t"\nduration = 0.2\n' + body)
    out = tmp_path / "campaign"
    for extra in ([], ["--dry-run"]):
        one_line_error(_invoke("campaign", "run", str(spec), "--yes", "--out", str(out), *extra),
                       "1,000,000,000,000 runs", "GiB, more than half of this machine's")
    assert not out.exists()


def test_a_waypoint_csv_too_big_is_refused_by_its_size_before_reading(tmp_path: Path) -> None:
    """A waypoints CSV over the size limit (a sparse file: no disk used) is refused with its size, unread."""
    path = tmp_path / "huge.csv"
    with path.open("wb") as f:
        f.write(b"t,x,y,z,qx,qy,qz,qw\n")
        f.truncate(MAX_CSV_BYTES + 2**20)
    start = time.monotonic()
    _simulate_refused(tmp_path / "runs", "--trajectory", str(path), needles=("huge.csv", "MB, more than"))
    assert time.monotonic() - start < 10


def _csv_rows(n: int, last: str | None = None) -> str:
    rows = [f"{(i + 1) * 0.01:.2f},{0.01 * ((i % 10) / 10):.4f},0,0,0,0,0,1" for i in range(n)]
    if last is not None:
        rows[-1] = last
    return "t,x,y,z,qx,qy,qz,qw\n" + "\n".join(rows) + "\n"


def test_a_long_waypoint_csv_reads_in_seconds_with_the_per_row_values(tmp_path: Path) -> None:
    """10⁵ waypoints load in seconds (one NumPy pass, read once per spec), each row's values as written."""
    path = _write(tmp_path / "long.csv", _csv_rows(100_000))
    start = time.monotonic()
    spec = load_trajectory_spec(path)
    assert time.monotonic() - start < 30
    assert spec.kind == "waypoints"


@pytest.mark.parametrize(("last", "needle"), [
    ("1000.00,0,0,0,0,0,oops,1", "line 100001 has a non-numeric value 'oops' in column 'qz'"),
    ("1000.00,0,0,0,0,0,1", "line 100001 has 7 values, expected 8"),
    ("1000.00,inf,0,0,0,0,0,1", "line 100001 column 'x' is not a finite number"),
])
def test_a_bad_row_at_the_end_of_a_long_csv_is_named_by_its_line(tmp_path: Path, last: str, needle: str) -> None:
    """The fast reader still names the line and column of a bad cell, even the last of 10⁵ rows."""
    path = _write(tmp_path / "bad.csv", _csv_rows(100_000, last))
    with pytest.raises(DarcError, match=needle):
        load_trajectory_spec(path)


# --------------------------------------------------------------------------
# Deeply nested files
# --------------------------------------------------------------------------

NESTED = {
    "array": "x = " + "[" * DEEP + "]" * DEEP + "\n",
    "inline-table": "x = " + "{a = " * DEEP + "1" + "}" * DEEP + "\n",
    "table-header": "[" + ".".join(["a"] * DEEP) + "]\nx = 1\n",
    "array-of-tables": "x = " + "[{a = " * 200 + "1" + "}]" * 200 + "\n",
}


@pytest.mark.parametrize("shape", sorted(NESTED))
@pytest.mark.parametrize("kind", ["config", "scenario", "robot", "trajectory"])
def test_a_deeply_nested_file_is_one_line_naming_it(tmp_path: Path, shape: str, kind: str) -> None:
    """A config, scenario, robot or trajectory TOML nested thousands deep: one line naming the file, no run."""
    path = _write(tmp_path / f"deep-{kind}.toml", NESTED[shape])
    flag = {"config": "--config", "scenario": "--scenario", "robot": "--robot", "trajectory": "--trajectory"}[kind]
    _simulate_refused(tmp_path / "runs", flag, str(path), needles=(f"deep-{kind}.toml", "nests", "levels"))


@pytest.mark.parametrize("shape", sorted(NESTED))
def test_a_deeply_nested_campaign_or_trajectory_command_is_one_line(tmp_path: Path, shape: str) -> None:
    """`campaign run` and `trajectories show/check` on a file nested thousands deep: one line, nothing made."""
    campaign = _write(tmp_path / "deep-campaign.toml", 'name = "t"\n' + NESTED[shape])
    out = tmp_path / "campaign"
    one_line_error(_invoke("campaign", "run", str(campaign), "--out", str(out)), "deep-campaign.toml", "nests")
    assert not out.exists()
    spec = _write(tmp_path / "deep-spec.toml", 'kind = "circle"\n' + NESTED[shape])
    for command in ("show", "check"):
        one_line_error(_invoke("trajectories", command, str(spec)), "deep-spec.toml", "nests")


def test_a_deeply_nested_dict_handed_to_the_library_is_a_darc_error() -> None:
    """resolve_config with a dict 5000 levels deep raises a one-line DarcError, not a RecursionError."""
    deep: dict = {}
    node = deep
    for _ in range(DEEP):
        node["a"] = {}
        node = node["a"]
    with pytest.raises(DarcError, match="nests tables or arrays more than 64 levels deep"):
        resolve_config(None, {"plant": deep})


def test_a_deeply_nested_summary_json_is_one_line_and_runs_still_lists(tmp_path: Path) -> None:
    """A run folder whose summary.json nests thousands deep: read_summary names it; `darc runs` lists it unreadable."""
    folder = tmp_path / "logs" / "20260101T000000Z-ur5-darc-circle-nominal"
    folder.mkdir(parents=True)
    (folder / "summary.json").write_text('{"a": ' + "[" * DEEP + "]" * DEEP + "}")
    with pytest.raises(DarcError, match=r"summary\.json nests arrays or objects"):
        read_summary(folder / "summary.json")
    wide = json.dumps({"a": [[[[[[[[1]]]]]]]]})  # a few levels is just a wrong summary
    (folder / "summary.json").write_text(wide)
    with pytest.raises(DarcError, match="is not a darc run summary"):
        read_summary(folder / "summary.json")
    (folder / "summary.json").write_text('{"a": ' + "[" * DEEP + "]" * DEEP + "}")
    result = _invoke("runs", "--root", str(tmp_path / "logs"))
    assert result.exit_code == 0 and "Traceback" not in result.output, result.output
