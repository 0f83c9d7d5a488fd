"""Every path a command writes or reads, and flags that only mean something together, through the real CLI.

Output paths: empty, a symlink loop, inside another run's or a campaign's folder, a run's own files,
shipped library files: refused with one line before any work, nothing written. Input paths: symlink
loops and dangling links are one line naming the path. A user URDF whose mesh does not exist is refused
before the run. A flag that would be ignored without its partner is refused, naming both.
"""

from __future__ import annotations

import hashlib
import subprocess
import sys
from pathlib import Path

import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.robot import load_robot

ROOT = Path(__file__).parents[1]
runner = CliRunner()


def _run_folder(root: Path) -> Path:
    result = runner.invoke(app, ["simulate", "--quiet", "--out", str(root), "--duration", "0.2"])
    assert result.exit_code == 0, result.output
    (folder,) = root.iterdir()
    return folder


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two short runs (A, B) in one logs folder."""
    root = tmp_path_factory.mktemp("logs")
    a = _run_folder(root / "a")
    b = _run_folder(root / "b")
    return a, b


@pytest.fixture(scope="module")
def campaign(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A one-run campaign folder, made by `darc campaign run` (inline, nothing recorded)."""
    base = tmp_path_factory.mktemp("campaign")
    spec = base / "tiny.toml"
    spec.write_text('name = "tiny"\nduration = 0.2\nrobot = "ur5"\n\n[grid]\n"controller.kind" = ["pd"]\n')
    folder = base / "out"
    result = runner.invoke(app, ["campaign", "run", str(spec), "--backend", "inline", "--record", "none",
                                 "--quiet", "--out", str(folder)])
    assert result.exit_code == 0, result.output
    return folder


@pytest.fixture()
def loop(tmp_path: Path) -> Path:
    """A symlink that points at itself."""
    path = tmp_path / "loop"
    path.symlink_to(path)
    return path


def _digests(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


# ---------------------------------------------------------------- outputs


@pytest.mark.process
def test_export_never_writes_into_another_runs_folder(runs: tuple[Path, Path]) -> None:
    """`export A --csv B` and `export A --parquet B/x.parquet` are refused; run B keeps every byte."""
    a, b = runs
    before = _digests(b)
    one_line_error(runner.invoke(app, ["export", str(a), "--csv", str(b)]), "--csv", "inside the run folder")
    one_line_error(runner.invoke(app, ["export", str(a), "--parquet", str(b / "x.parquet")]), "--parquet",
                   str(b.resolve()))
    one_line_error(runner.invoke(app, ["export", str(a), "--csv", str(b / "sub")]), "inside the run folder")
    assert _digests(b) == before


def test_no_output_replaces_a_runs_summary_reserve(runs: tuple[Path, Path]) -> None:
    """--parquet, --rrd, --plot and --png onto RUN/.summary.reserve (the room a running run keeps for its last
    summary) are refused even for that run's own command; nothing of that name is made."""
    a, b = runs
    reserve = a / ".summary.reserve"
    before = _digests(a)
    for args in (["export", str(a), "--parquet", str(reserve)], ["replay", str(a), "--rrd", str(reserve)],
                 ["compare", str(a), str(b), "--plot", str(reserve)],
                 ["trajectories", "show", "circle", "--png", str(reserve)]):
        one_line_error(runner.invoke(app, args), ".summary.reserve of run folder")
    assert _digests(a) == before and not reserve.exists()


def test_outputs_into_a_run_folder_are_refused_unless_it_is_the_commands_own(runs: tuple[Path, Path],
                                                                             tmp_path: Path) -> None:
    """simulate --out RUN, replay A --rrd B/x.rrd, show --png RUN/x.png refused; export A --csv A/csv is A's own."""
    a, b = runs
    before = _digests(b)
    one_line_error(runner.invoke(app, ["simulate", "--quiet", "--out", str(b), "--duration", "0.2"]),
                   "--out", "inside the run folder")
    one_line_error(runner.invoke(app, ["replay", str(a), "--rrd", str(b / "x.rrd")]), "--rrd", "inside the run folder")
    one_line_error(runner.invoke(app, ["trajectories", "show", "circle", "--png", str(b / "x.png")]),
                   "--png", "inside the run folder")
    assert _digests(b) == before
    own = runner.invoke(app, ["export", str(a), "--csv", str(a / "csv")])
    assert own.exit_code == 0, own.output
    assert (a / "csv" / "trace.csv").is_file()


def test_campaign_folders_are_only_the_campaigns_own(campaign: Path, runs: tuple[Path, Path]) -> None:
    """simulate --out CAMPAIGN, export --csv CAMPAIGN/x, campaign --out RUN/c and report --html CAMPAIGN/runs.parquet:
    refused; the campaign keeps every byte."""
    a, _ = runs
    before = _digests(campaign)
    one_line_error(runner.invoke(app, ["simulate", "--quiet", "--out", str(campaign), "--duration", "0.2"]),
                   "inside the campaign folder")
    one_line_error(runner.invoke(app, ["export", str(a), "--csv", str(campaign / "x")]), "inside the campaign folder")
    one_line_error(runner.invoke(app, ["campaign", "run", str(ROOT / "campaigns" / "paper.toml"), "--dry-run",
                                       "--out", str(a / "c")]), "--out", "inside the run folder")
    one_line_error(runner.invoke(app, ["campaign", "report", str(campaign), "--html", str(campaign / "runs.parquet")]),
                   "runs.parquet of campaign folder")
    assert _digests(campaign) == before


def test_an_empty_out_is_refused_everywhere(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """--out '' of campaign run (dry run too), simulate and design, --html '': refused; nothing is written here."""
    monkeypatch.chdir(tmp_path)
    paper = str(ROOT / "campaigns" / "paper.toml")
    one_line_error(runner.invoke(app, ["campaign", "run", paper, "--out", ""]), "--out is empty")
    one_line_error(runner.invoke(app, ["campaign", "run", paper, "--out", " ", "--dry-run"]), "--out is empty")
    one_line_error(runner.invoke(app, ["simulate", "--out", ""]), "--out is empty")
    one_line_error(runner.invoke(app, ["trajectories", "design", "-o", ""]), "--out is empty")
    one_line_error(runner.invoke(app, ["campaign", "report", str(tmp_path), "--html", ""]), "--html is empty")
    assert list(tmp_path.iterdir()) == []


def test_design_never_replaces_a_shipped_spec_or_one_of_another_kind(tmp_path: Path) -> None:
    """design -o trajectories/circle.toml, -o a user's waypoint spec or any non-fourier TOML: refused, bytes kept."""
    shipped = ROOT / "trajectories" / "circle.toml"
    before = shipped.read_bytes()
    one_line_error(runner.invoke(app, ["trajectories", "design", "-o", str(shipped), "--maxiter", "1"]),
                   "trajectories/circle.toml, a file darc ships", "--force")
    assert shipped.read_bytes() == before
    mine = tmp_path / "path.toml"
    mine.write_text((ROOT / "trajectories" / "waypoints.toml").read_text())
    user = mine.read_bytes()
    one_line_error(runner.invoke(app, ["trajectories", "design", "-o", str(mine), "--maxiter", "1"]),
                   "kind 'waypoints'", "--force")
    config = tmp_path / "config.toml"
    config.write_text('robot = "ur5"\n')
    one_line_error(runner.invoke(app, ["trajectories", "design", "-o", str(config), "--maxiter", "1"]),
                   "not a fourier trajectory spec")
    assert mine.read_bytes() == user and config.read_text() == 'robot = "ur5"\n'


def test_symlink_loops_as_outputs_are_one_line(loop: Path, runs: tuple[Path, Path]) -> None:
    """A symlink loop (or a path through one) as --out, --csv, --parquet, --png, --rrd, design -o: one line."""
    a, _ = runs
    cases = [
        ["simulate", "--out", str(loop)],
        ["simulate", "--out", str(loop / "x")],
        ["campaign", "run", str(ROOT / "campaigns" / "paper.toml"), "--dry-run", "--out", str(loop)],
        ["export", str(a), "--csv", str(loop)],
        ["export", str(a), "--parquet", str(loop)],
        ["replay", str(a), "--rrd", str(loop)],
        ["trajectories", "show", "circle", "--png", str(loop)],
        ["trajectories", "design", "-o", str(loop.with_name("loop.toml")), "--maxiter", "1"],
    ]
    loop.with_name("loop.toml").symlink_to(loop.with_name("loop.toml"))
    for args in cases:
        one_line_error(runner.invoke(app, args), "is a symlink loop", "loop")


# ---------------------------------------------------------------- inputs


def test_symlink_loops_and_dangling_links_as_inputs_are_one_line(loop: Path, tmp_path: Path) -> None:
    """--urdf, --config, -t FILE.toml, -r FILE.toml and a campaign spec that are symlink loops or dangle: one line."""
    spec = tmp_path / "loop.toml"
    spec.symlink_to(spec)
    dangling = tmp_path / "gone.urdf"
    dangling.symlink_to(tmp_path / "nothing.urdf")
    one_line_error(runner.invoke(app, ["simulate", "--urdf", str(loop), "--ee-frame", "tool0"]), "symlink loop")
    one_line_error(runner.invoke(app, ["robots", "show", "--urdf", str(loop), "--ee-frame", "tool0"]), "symlink loop")
    one_line_error(runner.invoke(app, ["simulate", "--urdf", str(dangling), "--ee-frame", "tool0"]),
                   "symlink to nothing")
    one_line_error(runner.invoke(app, ["simulate", "--config", str(spec)]), "symlink loop")
    one_line_error(runner.invoke(app, ["simulate", "-t", str(spec)]), "symlink loop")
    one_line_error(runner.invoke(app, ["simulate", "-r", str(spec)]), "symlink loop")
    one_line_error(runner.invoke(app, ["campaign", "run", str(spec), "--dry-run"]), "symlink loop")


def _urdf_with(tmp_path: Path, name: str, *, file_urls: bool, missing: str) -> Path:
    """ur5's URDF copied to tmp_path, its meshes as file:// or package:// URIs, one of them renamed away."""
    robot = load_robot("ur5")
    text = robot.urdf_path.read_text()
    if file_urls:
        text = text.replace("package://", f"file://{robot.package_dirs[0]}/")
    text = text.replace(f"visual/{missing}.dae", f"visual/no-{missing}.dae")
    path = tmp_path / name
    path.write_text(text)
    return path


@pytest.mark.parametrize("file_urls", [True, False], ids=["file", "package"])
def test_a_missing_mesh_is_refused_before_the_run(tmp_path: Path, file_urls: bool) -> None:
    """A user URDF whose file:// or package:// mesh does not exist: one line naming the mesh URI and the URDF,
    with --no-rrd too (the MCAP's /scene would lack it), and no run folder."""
    urdf = _urdf_with(tmp_path, "arm.urdf", file_urls=file_urls, missing="forearm")
    out = tmp_path / "logs"
    for extra in ([], ["--no-rrd"]):
        result = runner.invoke(app, ["simulate", "--quiet", "--urdf", str(urdf), "--ee-frame", "tool0", "--duration",
                                     "0.2", "--out", str(out), *extra])
        one_line_error(result, "no-forearm.dae", "forearm_link", str(urdf))
    assert not out.exists() or list(out.iterdir()) == []


def test_a_missing_mesh_matters_only_to_a_recording(tmp_path: Path) -> None:
    """With --no-mcap --no-rrd nothing draws the robot: the run goes ahead."""
    urdf = _urdf_with(tmp_path, "arm.urdf", file_urls=True, missing="wrist2")
    result = runner.invoke(app, ["simulate", "--quiet", "--urdf", str(urdf), "--ee-frame", "tool0", "--duration",
                                 "0.2", "--out", str(tmp_path / "logs"), "--no-mcap", "--no-rrd"])
    assert result.exit_code == 0, result.output


# ---------------------------------------------------------------- flags that need each other


@pytest.mark.parametrize(("args", "needles"), [
    (["simulate", "-r", "ur10", "--urdf", "my.urdf", "--ee-frame", "tool0"], ("--robot ur10", "--urdf", "conflict")),
    (["trajectories", "show", "circle", "-r", "ur10", "--urdf", "my.urdf", "--ee-frame", "tool0"],
     ("--robot ur10", "--urdf", "conflict")),
    (["simulate", "--live-port", "9000"], ("--live-port", "--live foxglove")),
    (["simulate", "--live", "rerun", "--live-port", "9000"], ("--live-port", "--live foxglove")),
    (["simulate", "--no-mcap", "--view-hz", "10"], ("--view-hz", "--no-mcap")),
    (["simulate", "--no-mcap", "--no-rrd", "--decimate", "2"], ("--decimate",)),
    (["simulate", "--no-rrd", "--spawn"], ("--spawn", "--no-rrd")),
    (["simulate", "--controller", "darc", "--no-gravity", "--duration", "0.2"], ("--no-gravity", "pd")),
    (["campaign", "run", str(ROOT / "campaigns" / "paper.toml"), "--backend", "inline", "--workers", "2",
      "--dry-run"], ("--workers", "inline")),
    (["campaign", "run", str(ROOT / "campaigns" / "paper.toml"), "--address", "x:1", "--dry-run"], ("--address",)),
])
def test_a_flag_that_would_be_ignored_is_refused(args: list[str], needles: tuple[str, ...]) -> None:
    """A flag that only means something with another one, given without it: one line naming both, nothing run."""
    one_line_error(runner.invoke(app, args), *needles)


def test_replay_flags_that_would_be_ignored_are_refused_and_salvage_on_whole_runs_says_so(
        runs: tuple[Path, Path]) -> None:
    """replay --port without --serve and --serve with --spawn: one line each, no replay.rrd written; --salvage on
    whole runs (export, replay, compare, identify) goes on and warns that there was nothing to salvage."""
    a, b = runs
    one_line_error(runner.invoke(app, ["replay", str(a), "--port", "9999"]), "--port", "--serve")
    one_line_error(runner.invoke(app, ["replay", str(a), "--serve", "--spawn"]), "--serve", "--spawn")
    assert not (a / "replay.rrd").exists()
    for args in (["export", str(a), "--csv", str(a / "salvaged"), "--salvage"], ["replay", str(a), "--salvage"],
                 ["compare", str(a), str(b), "--salvage"], ["identify", str(a), "--salvage"]):
        with pytest.warns(UserWarning, match="--salvage: the run.mcap of .* is whole, there was nothing to salvage"):
            result = runner.invoke(app, args)
        assert result.exit_code == 0, (args, result.output)


@pytest.mark.process
def test_refusals_are_one_line_in_a_real_process(tmp_path: Path) -> None:
    """`python -m darc_cli export A --csv B` in a subprocess: exit 2, one stderr line, no traceback."""
    a = _run_folder(tmp_path / "a")
    b = _run_folder(tmp_path / "b")
    proc = subprocess.run([sys.executable, "-m", "darc_cli", "export", str(a), "--csv", str(b)], capture_output=True,
                          text=True, timeout=300)
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert proc.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:"), proc.stderr
    assert "inside the run folder" in lines[0] and "Traceback" not in proc.stderr
