"""Through the real CLI: output paths lose nothing, user text is data, any terminal, clear refusals."""

from __future__ import annotations

import hashlib
import os
import resource
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.outputs import atomic_write

ROOT = Path(__file__).parents[1]
runner = CliRunner()
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}
RUN_FILES = ("run.mcap", "summary.json", "config.toml")


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One short darc run with every file simulate writes (MCAP, Rerun, NPZ)."""
    root = tmp_path_factory.mktemp("logs")
    result = runner.invoke(app, ["simulate", "--quiet", "--npz", "--out", str(root), "--duration", "0.3"])
    assert result.exit_code == 0, result.output
    (folder,) = root.iterdir()
    return folder


def _digests(folder: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir()) if p.is_file()}


def _darc(*args: object, env: dict[str, str] | None = None, **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "darc_cli", *map(str, args)], capture_output=True, text=True,
                          errors="replace", env=env or ENV, timeout=300, **kw)  # type: ignore[call-overload]


def _one_stderr_line(proc: subprocess.CompletedProcess[str], *needles: str, code: int = 2) -> None:
    """A subprocess refusal: the exit code, exactly one stderr line starting 'error:', no traceback."""
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == code, proc.stdout + proc.stderr
    assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in proc.stderr, proc.stderr
    for needle in needles:
        assert needle in lines[0], proc.stderr


# ---------------------------------------------------------------- 1. data loss


@pytest.mark.process
def test_no_command_writes_over_a_run_folders_own_files(run: Path) -> None:
    """replay --rrd, export --parquet, compare --plot/--rrd onto run.mcap, summary.json, config.toml, run.rrd,
    trace.npz: refused with one line; every byte of the run folder survives."""
    before = _digests(run)
    attempts = [["replay", run, "--rrd", run / "run.mcap"], ["replay", run, "--rrd", run / "run.rrd"],
                ["export", run, "--parquet", run / "run.mcap"], ["export", run, "--parquet", run / "trace.npz"],
                ["compare", run, run, "--plot", run / "summary.json"],
                ["compare", run, run, "--rrd", run / "config.toml"]]
    for args in attempts:
        one_line_error(runner.invoke(app, [str(a) for a in args]), "run folder", "own files")
    link = run.parent / "alias.parquet"
    link.symlink_to(run / "run.mcap")  # through a symlink too
    one_line_error(runner.invoke(app, ["export", str(run), "--parquet", str(link)]), "run folder")
    assert _digests(run) == before


def test_export_csv_into_the_run_folder_adds_files_and_changes_none(run: Path, tmp_path: Path) -> None:
    """`export --csv RUN/` writes trace.csv and events.csv beside the run's files, which stay as they were."""
    import shutil

    folder = tmp_path / run.name
    shutil.copytree(run, folder)
    before = _digests(folder)
    result = runner.invoke(app, ["export", str(folder), "--csv", str(folder)])
    assert result.exit_code == 0, result.output
    after = _digests(folder)
    assert {k: after[k] for k in before} == before and {"trace.csv", "events.csv"} <= set(after)


@pytest.mark.parametrize("target", ["/dev/null", "fifo", "folder"])
def test_outputs_that_are_not_regular_files_are_refused_and_kept(run: Path, tmp_path: Path, target: str) -> None:
    """A device, a FIFO or a folder as --parquet / --rrd / --plot: one line each, and the target still exists."""
    path = Path(target) if target.startswith("/") else tmp_path / target
    if target == "fifo":
        os.mkfifo(path)
    elif target == "folder":
        path.mkdir()
        (path / "keep.txt").write_text("mine")
    for args in (["export", run, "--parquet", path], ["replay", run, "--rrd", path],
                 ["compare", run, run, "--plot", path]):
        result = runner.invoke(app, [str(a) for a in args])
        one_line_error(result, "folder" if target == "folder" else "not a regular file")
    assert path.exists() and (target != "folder" or (path / "keep.txt").read_text() == "mine")
    assert Path("/dev/null").is_char_device()


@pytest.mark.process
def test_a_failed_export_leaves_the_previous_file_byte_for_byte(run: Path, tmp_path: Path) -> None:
    """A Parquet write that fails half-way (file-size limit) keeps the old file and leaves no temporary file."""
    target = tmp_path / "old.parquet"
    target.write_bytes(b"precious bytes" * 10)

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    proc = _darc("export", run, "--parquet", target, preexec_fn=limit)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    assert target.read_bytes() == b"precious bytes" * 10
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.parquet"]


@pytest.mark.process
def test_a_failed_rerun_write_is_one_line_and_keeps_the_old_file(run: Path, tmp_path: Path) -> None:
    """replay --rrd and compare --rrd hitting a full place (file-size limit): one line, exit 2, old bytes kept."""
    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (100_000, 100_000))

    for args in (["replay", run, "--rrd"], ["compare", run, run, "--rrd"]):
        target = tmp_path / "old.rrd"
        target.write_bytes(b"older recording")
        proc = _darc(*args, target, preexec_fn=limit)
        _one_stderr_line(proc, "cannot write", str(target))
        assert target.read_bytes() == b"older recording"
        assert sorted(p.name for p in tmp_path.iterdir()) == ["old.rrd"]


def test_outputs_in_unwritable_places_are_refused_before_any_work(run: Path) -> None:
    """/proc and /sys refuse new files: replay, export and compare say so in one line."""
    for args in (["replay", run, "--rrd", "/sys/darc.rrd"], ["export", run, "--csv", "/proc/darc"],
                 ["export", run, "--parquet", "/sys/x.parquet"], ["compare", run, run, "--rrd", "/proc/c.rrd"]):
        one_line_error(runner.invoke(app, [str(a) for a in args]), "cannot use")


def test_two_outputs_of_one_command_must_differ(run: Path, tmp_path: Path) -> None:
    """compare --plot X --rrd X, export --csv D --parquet D/trace.csv: one would replace the other; refused."""
    one_line_error(runner.invoke(app, ["compare", str(run), str(run), "--plot", str(tmp_path / "x"), "--rrd",
                                       str(tmp_path / "x")]), "same file")
    one_line_error(runner.invoke(app, ["export", str(run), "--csv", str(tmp_path), "--parquet",
                                       str(tmp_path / "trace.csv")]), "same file")


def test_atomic_write_removes_only_what_it_created(tmp_path: Path) -> None:
    """A failure inside atomic_write removes its temporary file and the folders it made; the target is untouched."""
    target = tmp_path / "new" / "deeper" / "out.bin"
    with pytest.raises(RuntimeError), atomic_write(target) as (tmp,):
        tmp.write_bytes(b"half")
        raise RuntimeError("writer failed")
    assert list(tmp_path.iterdir()) == []
    keep = tmp_path / "keep.bin"
    keep.write_bytes(b"old")
    with atomic_write(keep) as (tmp,):
        tmp.write_bytes(b"new")
    assert keep.read_bytes() == b"new" and sorted(p.name for p in tmp_path.iterdir()) == ["keep.bin"]


def test_simulate_out_must_be_a_writable_folder(tmp_path: Path) -> None:
    """--out a file, a device, or inside /proc or /sys: one line before anything runs, the file untouched."""
    existing = tmp_path / "notes.txt"
    existing.write_text("mine")
    for out, needle in ((existing, "is not a folder"), ("/dev/null", "is not a folder"),
                        ("/proc/darc-logs", "cannot use"), ("/sys/darc-logs", "cannot use")):
        one_line_error(runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(out)]), needle)
    assert existing.read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


@pytest.mark.parametrize(("args", "flag"), [
    (["simulate", "--out", ""], "--out"),
    (["runs", "--root", ""], "--root"),
    (["export", "RUN", "--csv", ""], "--csv"),
    (["export", "RUN", "--parquet", ""], "--parquet"),
    (["replay", "RUN", "--rrd", ""], "--rrd"),
    (["compare", "RUN", "RUN", "--plot", ""], "--plot"),
    (["compare", "RUN", "RUN", "--rrd", " "], "--rrd"),
    (["compare", "RUN", "RUN", "--root", ""], "--root"),
])
def test_empty_paths_are_refused_not_defaulted(run: Path, args: list[str], flag: str) -> None:
    """A path option given as '' is a mistake, not "the default": one line naming the flag."""
    one_line_error(runner.invoke(app, [str(run) if a == "RUN" else a for a in args]), flag, "empty")


# ---------------------------------------------------------------- 4. user text is data


@pytest.mark.parametrize("text", ["circle[/]", "[red]ur5", "[bold]x[/bold]", ":x:", "a[/]b :thumbs_up:"])
def test_user_text_in_errors_is_printed_verbatim(text: str) -> None:
    """Robot names, trajectories, run ids, controllers in errors: printed as typed, no markup, no emoji."""
    for args in (["simulate", "-r", text], ["simulate", "-t", text], ["simulate", "-c", text],
                 ["runs", "--status", text], ["compare", text, text], ["replay", text], ["export", text, "--csv", "x"],
                 ["robots", "show", text], ["trajectories", "show", text]):
        result = runner.invoke(app, args, terminal_width=400)
        one_line_error(result, text)
        assert "❌" not in result.output and "👍" not in result.output


def test_usage_errors_are_one_line_with_the_text_as_typed() -> None:
    """Typer's own errors (bad value, unknown option) are one line too, markup and emoji codes left alone."""
    one_line_error(runner.invoke(app, ["simulate", "--bogus-[/]:x:"]), "--bogus-[/]:x:", "--help")
    one_line_error(runner.invoke(app, ["simulate", "--duration", "[red]x"]), "--duration")
    one_line_error(runner.invoke(app, ["runs", "--limit", ":x:"]), "--limit")


@pytest.mark.process
def test_paths_with_markup_print_after_a_completed_run(run: Path, tmp_path: Path) -> None:
    """An --out path with [/] and :x: prints as it is after the run; export, replay and compare echo it too."""
    out = tmp_path / "a[/]b :x: [red]"
    result = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(out), "--duration", "0.05"],
                           terminal_width=400)
    assert result.exit_code == 0, result.output
    assert f"run folder: {out}" in result.output
    (folder,) = out.iterdir()
    exported = runner.invoke(app, ["export", str(folder), "--csv", str(out / "csv[/]")], terminal_width=400)
    assert exported.exit_code == 0 and str(out / "csv[/]" / "trace.csv") in exported.output, exported.output
    compared = runner.invoke(app, ["compare", str(folder), str(folder)], terminal_width=400)
    assert compared.exit_code == 0 and f"({folder})" in compared.output, compared.output


def test_trajectory_and_robot_names_from_files_are_data(tmp_path: Path) -> None:
    """A spec named 'c[/]ircle :x:' shows under that name in `trajectories show` (no crash, no emoji)."""
    spec = tmp_path / "odd.toml"
    spec.write_text((ROOT / "trajectories" / "circle.toml").read_text().replace('name = "circle"',
                                                                                 'name = "c[/]ircle :x:"'))
    result = runner.invoke(app, ["trajectories", "show", str(spec)], terminal_width=300)
    assert result.exit_code == 0, result.output
    assert "c[/]ircle :x:" in result.output


# ---------------------------------------------------------------- 5. any terminal


@pytest.mark.parametrize("env", [{"PYTHONIOENCODING": "ascii"}, {"PYTHONIOENCODING": "latin-1"},
                                 {"LANG": "C", "LC_ALL": "C"}])
@pytest.mark.process
def test_terminals_without_unicode_get_ascii_not_a_crash(run: Path, tmp_path: Path, env: dict[str, str]) -> None:
    """simulate, compare, robots show and an error under ASCII/Latin-1 stdout: exit as usual, no traceback."""
    full = {**ENV, **env}
    sim = _darc("simulate", "--duration", "0.05", "--no-rrd", "--out", tmp_path, env=full)
    assert sim.returncode == 0 and "Traceback" not in sim.stderr, sim.stderr
    assert "run folder:" in sim.stdout
    if env.get("PYTHONIOENCODING") == "ascii":  # the symbols are spelled out, not dropped
        assert "torque RMS [N*m]" in sim.stdout and sim.stdout.isascii()
    compared = _darc("compare", run, run, "--check", env=full)
    assert compared.returncode == 0 and "Traceback" not in compared.stderr, compared.stderr
    shown = _darc("robots", "show", "ur5", env=full)
    assert shown.returncode == 0 and "Traceback" not in shown.stderr, shown.stderr
    _one_stderr_line(_darc("runs", "--limit", "0", env=full), "--limit")


# ---------------------------------------------------------------- 6. messages


@pytest.mark.process
def test_spawn_without_a_display_says_no_viewer_could_start(run: Path) -> None:
    """replay --spawn and simulate --spawn with no DISPLAY/WAYLAND_DISPLAY: one line, exit 2, before any work."""
    env = {k: v for k, v in ENV.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    _one_stderr_line(_darc("replay", run, "--spawn", env=env), "--spawn", "no viewer could start")
    assert not (run / "replay.rrd").exists()
    _one_stderr_line(_darc("simulate", "--spawn", "--duration", "0.05", "--out", run.parent / "spawn", env=env),
                     "no viewer could start")
    assert not (run.parent / "spawn").exists()


@pytest.mark.parametrize("port", ["0", "-1", "70000", "in use"])
def test_serve_with_a_bad_port_exits_2_before_serving(run: Path, port: str) -> None:
    """replay --serve --port 0 / -1 / 70000 / a port in use: one line naming --port, exit 2, nothing served."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        value = str(busy.getsockname()[1]) if port == "in use" else port
        result = runner.invoke(app, ["replay", str(run), "--serve", "--port", value])
        one_line_error(result, "--port")
        assert "serving" not in result.output


@pytest.mark.process
def test_spawn_whose_viewer_cannot_open_a_window_says_so(run: Path, tmp_path: Path,
                                                          monkeypatch: pytest.MonkeyPatch) -> None:
    """A DISPLAY with no X server behind it: the real viewer exits at once, and replay says no viewer could start."""
    import darc_cli.cli.runs as cli_runs

    monkeypatch.setattr(cli_runs, "SPAWN_GRACE_S", 60.0)  # however slow the machine, the viewer's failure is seen
    monkeypatch.setenv("DISPLAY", ":97")
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    out = tmp_path / "spawn.rrd"
    result = runner.invoke(app, ["replay", str(run), "--spawn", "--rrd", str(out)], terminal_width=400)
    assert result.exit_code == 2, result.output
    error = [line for line in result.output.splitlines() if line.startswith("error:")]
    assert len(error) == 1 and "no viewer could start" in error[0] and out.stat().st_size > 0


@pytest.mark.process
def test_a_robot_named_with_markup_shows_and_runs_under_that_name(tmp_path: Path) -> None:
    """A robot TOML whose name and description hold [/], [red] and :x: prints them verbatim in
    `robots show` and after a completed `simulate` (the table title and the folder)."""
    text = (ROOT / "robots" / "ur5.toml").read_text()
    text = text.replace('name = "ur5"', 'name = "my[/]ur5 :x:"').replace(
        'description = "Universal Robots UR5 (example-robot-data)"', 'description = "[red]not red[/red] :thumbs_up:"')
    robot = tmp_path / "odd.toml"
    robot.write_text(text)
    shown = runner.invoke(app, ["robots", "show", str(robot)], terminal_width=300)
    assert shown.exit_code == 0, shown.output
    assert "my[/]ur5 :x:" in shown.output and "[red]not red[/red] :thumbs_up:" in shown.output
    ran = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "-r", str(robot), "--duration", "0.05",
                              "--out", str(tmp_path / "logs")], terminal_width=300)
    assert ran.exit_code == 0, ran.output
    assert "my[/]ur5 :x: · darc" in ran.output


# ---------------------------------------------------------------- 5. messages in the user's words


@pytest.mark.parametrize(("args", "needle"), [
    (["--view-hz", "0"], "--view-hz must be a finite number > 0 (got 0); pass e.g. --view-hz 100"),
    (["--view-hz", "-5"], "--view-hz must be a finite number > 0 (got -5)"),
    (["--view-hz", "nan"], "--view-hz must be a finite number > 0 (got nan)"),
    (["--view-hz", "inf"], "--view-hz must be a finite number > 0 (got inf)"),
    (["--duration", "1e308"], "--duration 1e+308 s is beyond darc's clock"),
    (["--decimate", "99999999999999999999999"], "'--decimate'"),
    (["--decimate", "0"], "'--decimate'"),
])
def test_simulate_numeric_options_are_refused_naming_the_flag(tmp_path: Path, args: list[str], needle: str) -> None:
    """Zero, negative, NaN, inf or huge values of simulate's numeric options: one line naming the flag as typed."""
    one_line_error(runner.invoke(app, ["simulate", "--quiet", "--out", str(tmp_path), "--duration", "0.2", *args]),
                   needle)
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("command", ["show", "check"])
@pytest.mark.parametrize(("rate", "needle"), [("3000.7", "--rate 3000.7 Hz has a period"),
                                              ("1e300", "--rate 1e+300 Hz is outside")])
def test_trajectory_rates_are_named_as_the_flag_not_the_config_key(command: str, rate: str, needle: str) -> None:
    """trajectories show/check --rate off the nanosecond grid or out of range: the line says --rate, not rate =."""
    one_line_error(runner.invoke(app, ["trajectories", command, "circle", "--rate", rate]), needle)


def test_bytes_appended_to_a_run_mcap_are_not_called_truncation(run: Path, tmp_path: Path) -> None:
    """run.mcap with bytes after its end: 'has N bytes after its end' (never truncated), and --salvage reads it all."""
    folder = tmp_path / "appended"
    folder.mkdir()
    for name in RUN_FILES:
        (folder / name).write_bytes((run / name).read_bytes())
    size = (folder / "run.mcap").stat().st_size
    with (folder / "run.mcap").open("ab") as f:
        f.write(b"garbage123")
    for command in (["replay", str(folder), "--rrd", str(tmp_path / "x.rrd")], ["compare", str(run), str(folder)],
                    ["export", str(folder), "--csv", str(tmp_path / "csv")]):
        result = runner.invoke(app, command)
        one_line_error(result, "has 10 bytes after its end", f"closes at byte {size}", "--salvage")
        assert "truncated" not in result.output
    salvaged = runner.invoke(app, ["replay", str(folder), "--rrd", str(tmp_path / "x.rrd"), "--salvage"])
    assert salvaged.exit_code == 0, salvaged.output
    assert "300 of 300 steps" in salvaged.output and "truncated" not in salvaged.output


def test_bytes_appended_to_a_summary_are_said_as_such(run: Path, tmp_path: Path) -> None:
    """summary.json with bytes after its JSON: 'has N bytes after the end of its JSON', naming the file."""
    folder = tmp_path / "appended"
    folder.mkdir()
    for name in RUN_FILES:
        (folder / name).write_bytes((run / name).read_bytes())
    with (folder / "summary.json").open("ab") as f:
        f.write(b"xyz")
    one_line_error(runner.invoke(app, ["replay", str(folder), "--rrd", str(tmp_path / "x.rrd")]),
                   f"{folder / 'summary.json'} has 3 bytes after the end of its JSON")


def test_design_comparisons_read_the_right_way_round() -> None:
    """A design 15.5× worse than lissajous is said so, never as lissajous 0.0645× larger; and the other way."""
    from darc_cli.excitation import versus

    assert versus("lissajous", 3.769e5, 5.848e6) == "lissajous: 3.769e+05 (this design is 15.5× worse)"
    assert versus("lissajous", 3.769e5, 4.036e4) == "lissajous: 3.769e+05 (this design is 9.34× better)"
    assert "larger" not in versus("lissajous", 1.0, 2.0)


def test_a_campaign_spread_of_one_run_is_a_dash_not_zero() -> None:
    """The RMS spread of a controller with one completed run is '–' in the report table, not ± 0.000."""
    from darc_cli.campaigns.report import controller_rows
    from darc_cli.campaigns.stats import cell_stats

    row = {"cell": "ur5 · nominal", "pair": "0", "status": "complete", "position_rms_mm": 1.25,
           "position_max_mm": 2.0, "rotation_rms_mrad": 1.0, "torque_rms": 3.0, "saturation_fraction": 0.0}
    rows = [row | {"controller": "darc"}, row | {"controller": "pd", "pair": "0"},
            row | {"controller": "pd", "pair": "1", "position_rms_mm": 1.75}]
    table = {r[0]: r[3] for r in controller_rows(cell_stats(rows)["ur5 · nominal"]["controllers"])}
    assert table["darc"] == "1.250 ± –"
    assert table["pd"] == "1.500 ± 0.354"
