"""`darc compare` as a report and as a check (§7): exit codes, tolerances, units, θ errors, plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_cli_robots import one_line_error
from typer.testing import CliRunner

from darc_cli.cli import app
from darc_cli.compare import parameter_errors, parameter_unit, signal_diff, unit_of
from darc_cli.errors import DarcError
from darc_cli.metrics import relative_parameter_errors
from darc_cli.recorders.mcap_reader import read_mcap

runner = CliRunner()


def _sim(root: Path, *args: str) -> Path:
    before = {p.name for p in root.iterdir()} if root.exists() else set()
    result = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(root), "--duration", "0.4", *args])
    assert result.exit_code == 0, result.output
    (new,) = [p for p in root.iterdir() if p.name not in before]
    return new


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """darc and pd on the payload scenario, and darc again with another seed under disturbance."""
    root = tmp_path_factory.mktemp("logs")
    return {
        "darc": _sim(root, "-c", "darc", "-s", "payload"),
        "pd": _sim(root, "-c", "pd", "-s", "payload"),
        "noisy": _sim(root, "-c", "darc", "-s", "payload+disturbance", "--seed", "3"),
    }


def _compare(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(app, ["compare", *map(str, args)], terminal_width=250)


@pytest.mark.process
def test_plain_compare_is_a_report_and_exits_0(runs: dict[str, Path]) -> None:
    """darc vs pd differ everywhere, yet a plain compare (table or JSON) is a report: exit 0."""
    table = _compare(runs["darc"], runs["pd"])
    assert table.exit_code == 0, table.output
    assert "out q:" in table.output and "check:" not in table.output
    report = _compare(runs["darc"], runs["pd"], "--json")
    assert report.exit_code == 0 and json.loads(report.output)["check"] is False


@pytest.mark.parametrize("flags", [["--check"], ["--exact"], ["--abstol", "1e-12"], ["--reltol", "1e-12"]])
def test_check_flags_make_it_a_check_that_fails_on_differences(runs: dict[str, Path], flags: list[str]) -> None:
    """--check, --exact, --abstol, --reltol each turn compare into a check: darc vs pd exits 1."""
    result = _compare(runs["darc"], runs["pd"], *flags)
    assert result.exit_code == 1, result.output
    assert "check: fail" in result.output


def test_a_check_of_a_run_with_itself_passes(runs: dict[str, Path]) -> None:
    """The same run twice is within any tolerance, zero included: exit 0."""
    for flags in (["--check"], ["--exact"], ["--abstol", "0"]):
        result = _compare(runs["darc"], runs["darc"], *flags)
        assert result.exit_code == 0 and "check: pass" in result.output, result.output


def test_unaligned_signals_fail_a_check(runs: dict[str, Path]) -> None:
    """θ̂ of darc (24 parameters) and pd (none) cannot be aligned: even a huge --abstol does not pass."""
    result = _compare(runs["darc"], runs["pd"], "--abstol", "1e12", "--json")
    out = json.loads(result.output)
    diff = out["signal_diff"][0]
    assert diff["out"] == 0 and diff["unaligned"] >= 1
    assert result.exit_code == 1 and out["ok"] is False


@pytest.mark.parametrize(("flag", "value"), [("--abstol", "nan"), ("--abstol", "-1"), ("--abstol", "inf"),
                                             ("--reltol", "nan"), ("--reltol", "inf"), ("--reltol", "-1"),
                                             ("--timetol", "nan"), ("--timetol", "-1"), ("--timetol", "inf")])
def test_tolerances_must_be_finite_and_non_negative(runs: dict[str, Path], flag: str, value: str) -> None:
    """A NaN, infinite or negative tolerance would pass anything or nothing: one line naming the flag, exit 2."""
    one_line_error(_compare(runs["darc"], runs["noisy"], flag, value), flag, "finite")


def test_signal_diff_refuses_bad_tolerances_and_empty_runs(runs: dict[str, Path]) -> None:
    """The library refuses them too; a run with no rows cannot be compared (no IndexError)."""
    a = read_mcap(runs["darc"] / "run.mcap")
    with pytest.raises(DarcError, match="abstol"):
        signal_diff(a, a, abstol=float("nan"))
    empty = read_mcap(runs["darc"] / "run.mcap")
    empty.arrays = {k: v[:0] for k, v in empty.arrays.items()}
    with pytest.raises(DarcError, match="no recorded steps"):
        signal_diff(a, empty, names=("a", "empty"))


class _StopAtStart:
    """A recorder that Ctrl-C's the run during start-up: the run folder then holds a 0-step MCAP."""

    filename = "stop.txt"

    def start(self, ctx: object) -> None:
        raise KeyboardInterrupt

    def write(self, trace: object, start: int, stop: int) -> None: ...

    def finish(self, trace: object, summary: object) -> None: ...


def test_compare_of_a_run_with_no_steps_is_one_line(runs: dict[str, Path], tmp_path: Path) -> None:
    """A run interrupted before its first step has nothing to compare: one line naming it, exit 2, either side."""
    from darc_cli.config import resolve_config
    from darc_cli.recorders.mcap import McapRecorder
    from darc_cli.runs import record_run
    from darc_cli.simulation import prepare

    cfg, robot = resolve_config(None, {"duration": 0.1})
    with pytest.raises(KeyboardInterrupt):
        record_run(prepare(cfg, robot), [McapRecorder(process=False), _StopAtStart()], root=tmp_path)
    (zero,) = tmp_path.iterdir()
    assert read_mcap(zero / "run.mcap").steps == 0
    one_line_error(_compare(zero, runs["pd"]), zero.name, "no recorded steps")
    one_line_error(_compare(runs["pd"], zero, "--check", "--plot", tmp_path / "z.png"), "no recorded steps")
    assert not (tmp_path / "z.png").exists()


def test_the_signal_diff_gives_units_counts_and_run_order(runs: dict[str, Path]) -> None:
    """Every difference has its unit, says N of M samples out of rows × columns, and reads [1] vs [2]."""
    out = _compare(runs["darc"], runs["pd"], "--check").output
    assert "signals [1] vs [2]" in out
    q = next(line for line in out.splitlines() if "out q:" in line)
    rows = read_mcap(runs["darc"] / "run.mcap").steps
    assert " rad at q." in q and f"of {rows * 6} samples out ({rows} rows × 6 columns)" in q
    tau = next(line for line in out.splitlines() if "out tau:" in line)
    assert " N·m at tau." in tau
    p = next(line for line in out.splitlines() if "out p:" in line)
    assert " m at p." in p


def test_units_follow_the_signal_and_column() -> None:
    """Task-space six-vectors split into translational and rotational units; θ by parameter."""
    assert unit_of("e", "e.x") == "m" and unit_of("e", "e.rz") == "rad"
    assert unit_of("F", "F.y") == "N" and unit_of("F", "F.rx") == "N·m"
    assert unit_of("e_dot", "e_dot.ry") == "rad/s" and unit_of("v", "v.elbow_joint") == "rad/s"
    assert [parameter_unit(n) for n in ("payload.m", "payload.mc_y", "payload.I_xz", "fv.elbow_joint",
                                        "fc.wrist_1_joint")] == ["kg", "kg·m", "kg·m²", "N·m·s/rad", "N·m"]
    assert unit_of("theta_hat", "theta_hat.payload.mc_x") == "kg·m"


def test_relative_parameter_errors_use_the_bound_width_at_zero() -> None:
    """|θ̂ − θ| / |θ|, or over θ_max − θ_min where θ ≈ 0; a zero θ without bounds is 0 or inf."""
    rel = relative_parameter_errors(np.array([3.3, 0.02, 0.0, 1.0]), np.array([3.0, 0.0, 0.0, 0.0]),
                                    np.array([0.0, -0.1, -1.0, -np.inf]), np.array([5.0, 0.1, 1.0, np.inf]))
    assert rel[:3] == pytest.approx([0.1, 0.1, 0.0]) and rel[3] == np.inf


@pytest.mark.process
def test_parameter_errors_are_relative_in_compare_and_simulate(runs: dict[str, Path]) -> None:
    """No norm across kg and N·m: compare shows relative errors and their norm; simulate's summary shows each
    parameter's relative error and no norm across parameters at all."""
    summary = json.loads((runs["darc"] / "summary.json").read_text())["metrics"]
    errors = parameter_errors(read_mcap(runs["darc"] / "run.mcap"))
    assert {pe.name for pe in errors} == set(summary["parameter_error_relative"])
    assert summary["parameter_error_relative_norm"] == pytest.approx(np.linalg.norm([pe.relative for pe in errors]))
    table = _compare(runs["darc"], runs["pd"]).output
    assert "parameter_error_norm" not in table
    row = next(line for line in table.splitlines() if "parameter_error_relative_norm" in line)
    assert "relative" in row and row.rstrip(" │").endswith("—")  # pd estimates nothing
    mass = next(line for line in table.splitlines() if "parameter_error[payload.m]" in line)
    assert "│ kg " in mass
    shown = runner.invoke(app, ["simulate", "--quiet", "--no-rrd", "--out", str(runs["darc"].parent / "sim"),
                                "--duration", "0.2", "-s", "payload"], terminal_width=250).output
    assert "error at the end" in shown and " % (" in shown and "‖" not in shown


def test_plot_draws_bounds_and_skips_flat_estimates(runs: dict[str, Path], tmp_path: Path) -> None:
    """--plot: θ̂ with θ and dashed θ_min/θ_max per parameter; pd (no θ̂ at all) draws nothing there."""
    from darc_cli.compare import load_run, overlay_figure

    result = _compare(runs["darc"], runs["pd"], "--plot", tmp_path / "cli.png")
    assert result.exit_code == 0 and (tmp_path / "cli.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", result.output
    fig = overlay_figure([load_run(str(runs[k])) for k in ("darc", "pd")])
    lines = [line for ax in fig.axes[2:] for line in ax.get_lines()]
    assert [ax.get_ylabel() for ax in fig.axes[2:]] == ["payload.m [kg]", "payload.mc_x [kg·m]",
                                                        "payload.mc_y [kg·m]", "payload.mc_z [kg·m]"]
    assert {"θ̂ [1]", "θ [1]", "θ_min [1]", "θ_max [1]"} <= {line.get_label() for line in lines}
    assert all(line.get_linestyle() == "--" for line in lines if line.get_label().startswith(("θ_min", "θ_max")))
    assert not any(line.get_label().endswith("[2]") for line in lines)


def test_plot_skips_a_flat_estimate(runs: dict[str, Path]) -> None:
    """A run whose θ̂ never moves (a controller that adapts nothing) gets no θ̂ line beside an adapting one."""
    from darc_cli.compare import load_run, overlay_figure

    adapting, flat = load_run(str(runs["darc"])), load_run(str(runs["darc"]))
    flat.data.arrays = dict(flat.data.arrays)
    flat.data.arrays["theta_hat"] = np.repeat(flat.data.arrays["theta_hat"][:1], flat.data.steps, axis=0)
    labels = {line.get_label() for ax in overlay_figure([adapting, flat]).axes[2:] for line in ax.get_lines()}
    assert "θ̂ [1]" in labels and "θ̂ [2]" not in labels
    only_flat = overlay_figure([flat, flat])
    assert len(only_flat.axes) == 2  # nothing to show: no parameter panels at all


def test_plot_to_an_unwritable_place_fails_before_loading(runs: dict[str, Path], tmp_path: Path) -> None:
    """--plot into /proc, a device, a folder or a run's own file: one line, exit 2, no 'figure:' printed."""
    for target, needle in (("/proc/darc.png", "cannot use"), ("/dev/null", "not a regular file"),
                           (str(tmp_path), "is a folder"), (str(runs["pd"] / "summary.json"), "run folder")):
        result = _compare(runs["darc"], runs["pd"], "--plot", target)
        one_line_error(result, needle)
        assert "figure:" not in result.output


# --------------------------------------------------------------------------
# steps in one run only
# --------------------------------------------------------------------------


def _salvaged_copy(src: Path, dst: Path) -> Path:
    """``src``'s folder copied, its run.mcap cut inside the last chunk (a salvage keeps the chunks before it)."""
    import shutil

    from test_mcap_integrity import records

    shutil.copytree(src, dst)
    data = (dst / "run.mcap").read_bytes()
    # the steps' chunks are ≈ 1.3 MB per 1000 steps; the 3-D view's are far smaller
    last_chunk = max(start for opcode, start, end in records(data) if opcode == 0x06 and end - start > 200_000)
    (dst / "run.mcap").write_bytes(data[: last_chunk + 100])
    return dst


@pytest.fixture(scope="module")
def long_runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A 1.5 s pd run (two chunks: 1000 + 500 steps), the same cut to its first 1000 steps, and a 1.2 s pd run."""
    root = tmp_path_factory.mktemp("logs")
    full = _sim(root, "-c", "pd", "--duration", "1.5")
    short = _sim(root, "-c", "pd", "--duration", "1.2")
    cut = _salvaged_copy(full, tmp_path_factory.mktemp("cut") / "cut")
    return {"full": full, "cut": cut, "short": short}


@pytest.mark.parametrize("flags", [["--exact"], ["--check"], ["--abstol", "1e9"], ["--reltol", "1e9"]])
@pytest.mark.process
def test_a_check_of_a_salvaged_half_against_the_whole_run_fails(long_runs: dict[str, Path],
                                                                  flags: list[str]) -> None:
    """A run salvaged to 1000 of 1500 steps against the whole run, either way round: identical where both have
    steps, yet a check fails (exit 1) and says how many steps are in one run only."""
    for pair, only in (((long_runs["full"], long_runs["cut"]), long_runs["full"].name),
                       ((long_runs["cut"], long_runs["full"]), long_runs["full"].name)):
        result = _compare(*pair, "--salvage", *flags)
        assert result.exit_code == 1, result.output
        assert "check: fail" in result.output and f"500 recorded steps in {only} only" in result.output
        assert "partial" in result.output and "out q" not in result.output


@pytest.mark.process
def test_steps_in_one_run_only_are_counted_per_signal_in_json(long_runs: dict[str, Path]) -> None:
    """A 1.2 s run against a 1.5 s one (same instants, paired one to one): every signal is 'partial', the report
    counts 300 steps in the longer run only, and the check is not ok."""
    result = _compare(long_runs["short"], long_runs["full"], "--exact", "--json")
    out = json.loads(result.output)
    diff = out["signal_diff"][0]
    assert result.exit_code == 1 and out["ok"] is False
    assert diff["rows_only"] == {long_runs["short"].name: 0, long_runs["full"].name: 300}
    assert diff["within"] == 0 and diff["partial"] == diff["partial"] > 0
    assert all(s["rows_only"] == 300 for s in diff["signals"] if s["status"] == "partial")


def test_interpolated_runs_count_steps_outside_the_overlap() -> None:
    """Runs sampled at other instants (decimated) are interpolated: the other run's steps past the baseline's
    last time are in one run only, and so are the baseline's past the other's."""
    full = read_mcap(next(iter(Path(__file__).parent.glob("data/run_v0_*.mcap"))))
    arrays = {k: v[::2][:10] for k, v in full.arrays.items()}  # t = 0, 0.002, …, 0.018 s
    from dataclasses import replace

    half = replace(full, arrays=arrays, decimate=2)
    report = signal_diff(half, full, names=("A", "B"))
    assert report.alignment == "interpolated" and report.rows_only["A"] == 0
    assert report.rows_only["B"] == full.steps - 19 and not report.ok
    back = signal_diff(full, half, names=("B", "A"))
    assert back.rows_only["B"] == full.steps - 19 and not back.ok


def test_a_nan_or_infinity_in_one_run_only_is_a_difference_whatever_the_tolerance() -> None:
    """A signal that is NaN or infinite in one run and finite in the other is out of tolerance (even with
    a huge --abstol/--reltol); the same NaN or infinity at the same step in both is no difference."""
    from dataclasses import replace

    base = read_mcap(next(iter(Path(__file__).parent.glob("data/run_v0_*.mcap"))))
    for bad_value in (np.nan, np.inf, -np.inf):
        arrays = {k: np.array(v, dtype=float, copy=True) if k == "tau" else v for k, v in base.arrays.items()}
        arrays["tau"][3, 2] = bad_value
        broken = replace(base, arrays=arrays)
        report = signal_diff(base, broken, abstol=1e9, reltol=1e9)
        tau = next(s for s in report.signals if s.name == "tau")
        assert tau.status == "out" and tau.out_count == 1 and tau.max_abs == float("inf"), bad_value
        assert not report.ok
        both = signal_diff(broken, broken)
        assert next(s for s in both.signals if s.name == "tau").status == "within" and both.ok, bad_value
