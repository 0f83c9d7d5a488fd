"""The ``darc`` command line. Commands are thin: parse, call the library, print."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Annotated, Any, TypeVar

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from darc_cli.cli_trajectories import EeOpt, UrdfOpt, trajectories_app
from darc_cli.errors import DarcError

__all__ = ["app", "main"]

# Piped output (scripts, CI logs) gets wide tables instead of truncated cells.
_WIDTH = None if sys.stdout.isatty() else 160
console = Console(width=_WIDTH)
err_console = Console(stderr=True, width=None if sys.stderr.isatty() else 400)

app = typer.Typer(
    name="darc",
    help="Task-space tracking experiments for 6-DOF robots: PD, nonlinear and direct adaptive robust control.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
    add_completion=False,
)
robots_app = typer.Typer(help="The robot library (robots/*.toml).", invoke_without_command=True)
app.add_typer(robots_app, name="robots")
app.add_typer(trajectories_app, name="trajectories")

F = TypeVar("F", bound=Callable[..., Any])


def _print_version(value: bool) -> None:
    if value:
        from darc_cli import __version__
        from darc_cli.native import status

        console.print(f"darc {__version__}\n{status()}", highlight=False)
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_print_version, is_eager=True,
                                          help="Print darc's version and whether the native plant step is available.")]
    = False,
) -> None:
    """Task-space tracking experiments for 6-DOF robots: PD, nonlinear and direct adaptive robust control."""



def user_errors(fn: F) -> F:
    """Turn a :class:`DarcError` into one line on stderr and exit code 2, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except DarcError as err:
            err_console.print(f"[bold red]error:[/] {err}", highlight=False, soft_wrap=True)
            raise typer.Exit(err.exit_code) from None
        except OSError as err:  # an output path that cannot be written, a file that cannot be read, a full disk
            if err.filename:
                line = f"cannot use {err.filename}: {err.strerror or err}; choose another path"
            else:
                line = f"the system refused: {err.strerror or err}; free disk space or memory and retry"
            err_console.print(f"[bold red]error:[/] {line}", highlight=False, soft_wrap=True)
            raise typer.Exit(DarcError.exit_code) from None

    return wrapper  # type: ignore[return-value]


def _output(path: str) -> Any:
    """An output file's path, its folder created; a one-line error if it cannot be written there."""
    import os
    from pathlib import Path

    out = Path(path)
    if out.is_dir():
        raise DarcError(f"{out} is a folder", "give a file name")
    out.parent.mkdir(parents=True, exist_ok=True)
    if not os.access(out.parent, os.W_OK):
        raise DarcError(f"cannot write in {out.parent}", "choose another path")
    existed = out.exists()
    with out.open("ab"):  # fails now, before any work, where the file could not be written later
        pass
    if not existed:
        out.unlink()
    return out


@robots_app.callback()
@user_errors
def robots(ctx: typer.Context) -> None:
    """List the robots: name, DOF, total mass, EE frame, URDF source."""
    if ctx.invoked_subcommand is not None:
        return
    from darc_cli.robot import load_robot, shipped_robot_names

    table = Table(title="darc robots")
    for col in ("name", "DOF", "mass [kg]", "payload [kg]", "EE frame", "source", "URDF"):
        table.add_column(col)
    for name in shipped_robot_names():
        robot = load_robot(name)
        table.add_row(
            robot.name,
            str(robot.model.nv),
            f"{robot.total_mass:.2f}",
            f"{robot.spec.payload_limit:g}",
            robot.ee_frame,
            robot.spec.source,
            robot.urdf_path.name,
        )
    console.print(table)


@robots_app.command("show")
@user_errors
def robots_show(
    name: Annotated[str, typer.Argument(help="Robot name or robot TOML path.")] = "ur5",
    urdf: UrdfOpt = None,
    ee_frame: EeOpt = None,
) -> None:
    """Joints, limits, link masses, home EE pose and distance to singularity at home."""
    import pinocchio as pin

    from darc_cli.robot import load_robot
    from darc_cli.taskspace import TaskSpaceModel

    robot = load_robot(name, urdf=urdf, ee_frame=ee_frame)
    model = robot.model
    console.print(f"[bold]{robot.name}[/]  {robot.spec.description}")
    console.print(f"URDF: {robot.urdf_path}")
    table = Table(title="joints")
    for col in ("joint", "type", "q_min [rad]", "q_max [rad]", "v_max [rad/s]", "τ_max [N·m]",
                "home [rad]", "link", "mass [kg]"):
        table.add_column(col, justify="right")
    for j in range(1, model.njoints):
        i = model.joints[j].idx_v
        body = next((f.name for f in model.frames if f.parentJoint == j and f.type == pin.FrameType.BODY), "")
        table.add_row(
            model.names[j], model.joints[j].shortname().removeprefix("JointModel"),
            f"{robot.q_min[i]:.3f}", f"{robot.q_max[i]:.3f}", f"{robot.v_max[i]:.2f}",
            f"{robot.tau_max[i]:.1f}", f"{robot.q_home[i]:.4f}", body, f"{model.inertias[j].mass:.3f}",
        )
    console.print(table)
    ts = TaskSpaceModel(robot)
    p, R = ts.pose(robot.q_home)
    rpy = pin.rpy.matrixToRpy(R)
    sing = ts.singularity(robot.q_home)
    console.print(f"EE frame '{robot.ee_frame}' at home: p = {np.array2string(p, precision=4)} m, "
                  f"rpy = {np.array2string(rpy, precision=4)} rad")
    console.print(f"at home: σ_min(J) = {sing.sigma_min:.4f}, cond(J) = {sing.condition:.2f}, "
                  f"manipulability = {sing.manipulability:.3e}")
    generic = " (ur5's default: write a robot TOML for this URDF's real limits)" if robot.spec.source == "path" else ""
    console.print(f"total mass {robot.total_mass:.2f} kg, rated payload {robot.spec.payload_limit:g} kg{generic}")


SalvageOpt = Annotated[
    bool, typer.Option("--salvage", help="Read a damaged run.mcap up to the damage instead of refusing it.")
]
ControllerOpt = Annotated[
    str | None, typer.Option("--controller", "-c", help="pd | nonlinear | computed-torque | darc (default darc).")
]


def _overrides(**flags: Any) -> dict[str, Any]:
    """CLI flags that were given, as a nested config dict (unset flags leave the config alone)."""
    nested = {"controller": "kind", "parameters": "parameters", "gravity": "gravity_compensation"}
    out: dict[str, Any] = {}
    for key, value in flags.items():
        if value is None:
            continue
        if key in nested:
            out.setdefault("controller", {})[nested[key]] = value
        elif key == "plant":  # --plant names the engine
            out.setdefault("plant", {})["engine"] = value
        else:
            out[key] = value
    return out


def _number(v: float, spec: str = ".4g") -> str:
    """A metric for a table: counts as integers (14000, not 1.4e+04), the rest to ``spec``."""
    if float(v).is_integer() and abs(v) < 1e15:
        return f"{int(v):{spec[0] if spec[0] in '+-' else ''}d}"
    return f"{v:{spec}}"


def _print_metrics(summary: dict[str, Any], folder: Any) -> None:
    m = summary.get("metrics")
    status = summary["status"]
    colour = "green" if status == "complete" else "yellow"
    console.print(f"[{colour}]{status}[/]: {summary['stop_reason']}  ({summary['steps']} steps, "
                  f"loop {summary.get('loop_time_s', float('nan')):.2f} s)")
    if m:
        table = Table(title=f"{summary['robot']} · {summary['controller']} · {summary['trajectory']} · "
                            f"{summary['scenario']}")
        table.add_column("metric")
        table.add_column("value", justify="right")
        axis = ", ".join(f"{x:.4f}" for x in m["position_rms_axis_mm"])
        rows = [
            ("position error RMS [mm]", f"{m['position_rms_mm']:.4f}"),
            ("position error RMS x, y, z [mm]", axis),
            ("position error max [mm]", f"{m['position_max_mm']:.4f}"),
            ("position error final [mm]", f"{m['position_final_mm']:.4f}"),
            ("orientation error RMS [mrad]", f"{m['rotation_rms_mrad']:.4f}"),
            ("orientation error max [mrad]", f"{m['rotation_max_mrad']:.4f}"),
            ("torque RMS [N·m]", f"{m['torque_rms']:.3f}"),
            ("time saturated [%]", f"{100 * m['saturation_fraction']:.2f}"),
        ]
        if m["parameter_error"]:
            rows.append(("‖θ̂ − θ‖ at the end", f"{m['parameter_error_norm']:.4g}"))
            worst = sorted(m["parameter_error"].items(), key=lambda kv: -kv[1])[:3]
            rows.append(("largest |θ̂ᵢ − θᵢ|", ", ".join(f"{k} {v:.3g}" for k, v in worst)))
        for name, value in rows:
            table.add_row(escape(name), escape(value))
        console.print(table)
    console.print(f"run folder: {folder}")


@app.command()
@user_errors
def simulate(
    robot: Annotated[str | None, typer.Option("--robot", "-r", help="Robot name or robot TOML path.")] = None,
    controller: ControllerOpt = None,
    trajectory: Annotated[str | None, typer.Option("--trajectory", "-t", help="Trajectory name or spec path.")] = None,
    scenario: Annotated[str | None, typer.Option("--scenario", "-s", help="Scenario preset (scenarios/).")] = None,
    parameters: Annotated[
        str | None, typer.Option("--parameters", "-p", help="Adapted set: payload | friction | payload+friction.")
    ] = None,
    duration: Annotated[float | None, typer.Option(help="Seconds (default: the trajectory's).")] = None,
    rate: Annotated[float | None, typer.Option(help="Control rate, Hz (default 1000).")] = None,
    seed: Annotated[int | None, typer.Option(help="Seed of every random source (default 0).")] = None,
    gravity: Annotated[bool | None, typer.Option(
        "--gravity/--no-gravity", help="pd: nominal gravity compensation G_x (default on).")] = None,
    plant: Annotated[str | None, typer.Option(
        "--plant", help="Plant engine: pinocchio | mujoco (default pinocchio).")] = None,
    config: Annotated[str | None, typer.Option("--config", help="A config TOML (e.g. a run's config.toml).")] = None,
    out: Annotated[str | None, typer.Option("--out", help="Folder for the run folder (default logs/).")] = None,
    urdf: UrdfOpt = None,
    ee_frame: EeOpt = None,
    mcap: Annotated[bool, typer.Option("--mcap/--no-mcap", help="Write run.mcap (the source of truth).")] = True,
    rrd: Annotated[bool, typer.Option("--rrd/--no-rrd", help="Write run.rrd (Rerun recording).")] = True,
    npz: Annotated[bool, typer.Option("--npz/--no-npz", help="Also write trace.npz (every array, NumPy).")] = False,
    decimate: Annotated[int, typer.Option(help="Record every n-th control step (MCAP and Rerun).", min=1)] = 1,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open the Rerun viewer live (needs a display).")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Run one closed-loop experiment and write its run folder.

    Resolution: scenario preset ← --config ← flags. The reference is checked for
    feasibility before anything runs; Ctrl-C stops cleanly and keeps the folder
    (marked incomplete).
    """
    from pathlib import Path

    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from darc_cli.config import resolve_config
    from darc_cli.recorders.mcap import McapRecorder
    from darc_cli.recorders.npz import NpzRecorder
    from darc_cli.recorders.rerun import RerunRecorder
    from darc_cli.runs import record_run
    from darc_cli.simulation import prepare

    overrides = _overrides(robot=robot, controller=controller, trajectory=trajectory, scenario=scenario,
                           parameters=parameters, duration=duration, rate=rate, seed=seed, urdf=urdf,
                           ee_frame=ee_frame, gravity=gravity, plant=plant)
    cfg, loaded_robot = resolve_config(config, overrides)
    recorders: list[Any] = []  # before prepare(): their writer processes start up meanwhile
    if mcap:
        recorders.append(McapRecorder(decimate=decimate))
    if rrd:
        recorders.append(RerunRecorder(decimate=decimate, spawn=spawn))
    if npz:
        recorders.append(NpzRecorder())
    prep = prepare(cfg, loaded_robot)  # an infeasible reference ends the command here: idle writers exit with it
    if getattr(prep.plant, "implementation", "") == "python":
        from darc_cli.native import notice

        if line := notice():
            err_console.print(line, highlight=False, soft_wrap=True)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[sim]}"),
                  TimeRemainingColumn(), console=err_console, disable=quiet, transient=True) as bar:
        task = bar.add_task(f"{prep.robot.name} · {cfg.controller.kind}", total=cfg.steps(), sim="")

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, sim=f"t = {done * cfg.dt:6.2f} / {cfg.duration:g} s")

        record = record_run(prep, recorders, root=Path(out) if out else None, progress=progress)
    _print_metrics(record.summary, record.folder)
    if record.summary["status"] != "complete":
        raise typer.Exit(1)


@app.command("runs")
@user_errors
def runs_cmd(
    robot: Annotated[str | None, typer.Option("--robot", "-r", help="Only runs of this robot.")] = None,
    controller: Annotated[str | None, typer.Option("--controller", "-c", help="Only runs of this controller.")] = None,
    trajectory: Annotated[str | None, typer.Option("--trajectory", "-t", help="Only runs of this trajectory.")] = None,
    scenario: Annotated[str | None, typer.Option("--scenario", "-s", help="Only runs of this scenario.")] = None,
    status: Annotated[str | None, typer.Option(help="complete | incomplete | running | unreadable")] = None,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    limit: Annotated[int, typer.Option(help="Show at most this many (newest first).")] = 50,
) -> None:
    """List run folders: id, date, robot, controller, trajectory, scenario, position RMS, status."""
    from pathlib import Path

    from darc_cli.config import CONTROLLERS
    from darc_cli.runs import STATUSES, list_runs

    if controller is not None and controller not in CONTROLLERS:
        raise DarcError(f"unknown controller '{controller}'", f"choose one of: {', '.join(CONTROLLERS)}")
    if status is not None and status not in STATUSES:
        raise DarcError(f"unknown status '{status}'", f"choose one of: {', '.join(STATUSES)}")
    if limit < 1:
        raise DarcError(f"--limit must be ≥ 1 (got {limit})", "pass how many runs to show")

    wanted = {"robot": robot, "controller": controller, "trajectory": trajectory, "scenario": scenario,
              "status": status}
    rows = [r for r in list_runs(Path(root) if root else None)
            if all(v is None or str(r.get(k, "")) == v for k, v in wanted.items())]
    shown = f"newest {limit} of {len(rows)}" if len(rows) > limit else str(len(rows))
    table = Table(title=f"darc runs ({shown})")
    for col in ("id", "date", "robot", "controller", "trajectory", "scenario", "pos RMS [mm]", "status"):
        table.add_column(col, justify="right" if col.startswith("pos") else "left")
    for r in rows[:limit]:
        rms = (r.get("metrics") or {}).get("position_rms_mm")
        table.add_row(escape(r.get("run_id", "?")), r.get("created", "")[:19].replace("T", " "), r.get("robot", ""),
                      r.get("controller", ""), escape(str(r.get("trajectory", ""))), r.get("scenario", ""),
                      "" if rms is None else f"{rms:.4f}", r.get("status", ""))
    console.print(table)


@app.command()
@user_errors
def compare(
    runs: Annotated[list[str], typer.Argument(help="Two or more runs: id, unique id prefix, or folder.")],
    abstol: Annotated[float, typer.Option(help="Absolute tolerance of the signal diff.")] = 0.0,
    reltol: Annotated[float, typer.Option(help="Relative tolerance (× |baseline|).")] = 0.0,
    timetol: Annotated[float, typer.Option(help="Time stamps closer than this are the same instant, s.")] = 1e-9,
    exact: Annotated[bool, typer.Option("--exact", help="Zero tolerance: bit-for-bit regression check.")] = False,
    plot: Annotated[str | None, typer.Option("--plot", help="Write an overlay figure (PNG).")] = None,
    rrd: Annotated[str | None, typer.Option("--rrd", help="Write one Rerun recording with every run.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: SalvageOpt = False,
) -> None:
    """Metrics side by side (deltas and ratios to the first run), config diff and signal diff.

    Exits 1 when any signal is out of tolerance: a one-line regression check for CI.
    """
    import json
    from pathlib import Path

    from darc_cli.compare import config_diff, flat_metrics, load_run, plot_runs, signal_diff

    if len(runs) < 2:
        raise DarcError("compare needs at least two runs", "name two or more run ids (see `darc runs`)")
    if exact:
        abstol = reltol = 0.0
    plot_path, rrd_path = (_output(plot) if plot else None), (_output(rrd) if rrd else None)
    loaded = [load_run(r, Path(root) if root else None, salvage=salvage) for r in runs]
    base = loaded[0]
    warnings = []
    robots = {r.summary.get("robot") for r in loaded}
    if len(robots) > 1:
        warnings.append(f"runs of different robots ({', '.join(sorted(map(str, robots)))}): joint signals are "
                        "not comparable; task-space errors and metrics are")
    metrics = [flat_metrics(r.summary) for r in loaded]
    names = list(dict.fromkeys(k for m in metrics for k in m))
    cdiff = config_diff([r.data.config_toml for r in loaded], [{"decimate": r.data.decimate} for r in loaded])
    reports = [signal_diff(base.data, r.data, abstol=abstol, reltol=reltol, timetol=timetol,
                           names=(base.run_id, r.run_id)) for r in loaded[1:]]
    if plot_path:
        plot_runs(loaded, plot_path)
    if rrd_path:
        from darc_cli.recorders.rerun_scene import write_comparison_rrd

        write_comparison_rrd([(r.run_id, r.data) for r in loaded], rrd_path)
    ok = all(rep.ok for rep in reports)
    if as_json:
        out = {
            "runs": [r.run_id for r in loaded],
            "warnings": warnings,
            "metrics": {n: [m.get(n) for m in metrics] for n in names},
            "config_diff": cdiff,
            "signal_diff": [
                {"baseline": rep.baseline, "other": rep.other, "alignment": rep.alignment, "overlap": rep.overlap,
                 "rows": rep.compared_rows, "within": rep.count("within"), "out": rep.count("out"),
                 "unaligned": rep.count("unaligned"),
                 "signals": [vars(sig) for sig in rep.signals]}
                for rep in reports
            ],
            "ok": ok,
        }
        typer.echo(json.dumps(out, indent=2, default=float))
        raise typer.Exit(0 if ok else 1)
    for w in warnings:
        err_console.print(f"[yellow]warning:[/] {escape(w)}", soft_wrap=True)
    for i, r in enumerate(loaded, 1):
        console.print(f"[{i}] {escape(r.run_id)}  ({escape(str(r.folder))})", highlight=False)
    table = Table(title="metrics (delta and ratio to run [1])")
    table.add_column("metric")
    for i in range(1, len(loaded) + 1):
        table.add_column(f"[{i}]", justify="right")
    for n in names:
        cells = []
        b = metrics[0].get(n)
        for i, m in enumerate(metrics):
            v = m.get(n)
            if v is None:
                cells.append("—")
            elif i == 0 or b is None:
                cells.append(_number(v))
            else:
                ratio = f" ×{v / b:.3g}" if b not in (0, 0.0) else ""
                cells.append(f"{_number(v)} ({_number(v - b, '+.3g')}{ratio})")
        table.add_row(escape(n), *cells)
    console.print(table)
    if cdiff:
        ctable = Table(title=f"config diff ({len(cdiff)} settings differ)")
        ctable.add_column("setting")
        for i in range(1, len(loaded) + 1):
            ctable.add_column(f"[{i}]")
        for key, values in cdiff.items():
            ctable.add_row(escape(key), *(escape("—" if v is None else str(v)) for v in values))
        console.print(ctable)
    else:
        console.print("config diff: the configs are identical")
    tol = "exact" if exact else f"abstol {abstol:g}, reltol {reltol:g}"
    for rep in reports:
        console.print(f"signals {escape(rep.other)} vs {escape(rep.baseline)} ({tol}; {rep.alignment} over "
                      f"t ∈ [{rep.overlap[0]:.3f}, {rep.overlap[1]:.3f}] s, {rep.compared_rows} rows): "
                      f"{rep.count('within')} within, {rep.count('out')} out, {rep.count('unaligned')} unaligned",
                      soft_wrap=True)
        for sig in rep.signals:
            if sig.status == "out":
                console.print(f"  [red]out[/] {escape(sig.name)}: max |Δ| {sig.max_abs:.3g} at "
                              f"{escape(sig.worst_column)}, t = {sig.worst_time:.3f} s ({sig.out_count} samples)",
                              soft_wrap=True)
            elif sig.status == "unaligned":
                console.print(f"  [yellow]unaligned[/] {escape(sig.name)}: {escape(sig.note)}", soft_wrap=True)
    if plot:
        console.print(f"figure: {plot}")
    if rrd:
        console.print(f"recording: {rrd}")
    raise typer.Exit(0 if ok else 1)


@app.command()
@user_errors
def replay(
    run: Annotated[str, typer.Argument(help="Run id, unique id prefix, or folder.")],
    rrd: Annotated[str | None, typer.Option("--rrd", help="Output .rrd (default: RUN/replay.rrd).")] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open it in the Rerun viewer (needs a display).")] = False,
    serve: Annotated[bool, typer.Option("--serve", help="Serve it in the web viewer on localhost.")] = False,
    port: Annotated[int, typer.Option(help="Web viewer port with --serve.")] = 9090,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: SalvageOpt = False,
) -> None:
    """Rebuild the Rerun recording of a run from its MCAP alone, print its summary, optionally view it."""
    import subprocess
    from pathlib import Path

    from darc_cli.compare import load_run
    from darc_cli.recorders.rerun import write_rrd

    loaded = load_run(run, Path(root) if root else None, salvage=salvage)
    out = _output(rrd) if rrd else loaded.folder / "replay.rrd"
    write_rrd(loaded.data, out)
    summary = dict(loaded.summary)
    summary.setdefault("status", "complete" if loaded.data.completed else "incomplete")
    summary.setdefault("stop_reason", loaded.data.stop_reason)
    summary.setdefault("steps", loaded.data.steps)
    for key in ("robot", "controller", "trajectory", "scenario"):
        summary.setdefault(key, loaded.data.metadata.get(key, "?"))
    _print_metrics(summary, loaded.folder)
    console.print(f"recording: {out}")
    viewer = [sys.executable, "-m", "rerun"]
    if serve:
        console.print(f"serving the web viewer on http://127.0.0.1:{port} (Ctrl-C to stop)")
        subprocess.run([*viewer, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port), str(out)],
                       check=False)
    elif spawn:
        subprocess.Popen([*viewer, str(out)])


@app.command()
@user_errors
def export(
    run: Annotated[str, typer.Argument(help="Run id, unique id prefix, or folder.")],
    csv: Annotated[str | None, typer.Option("--csv", help="Folder for trace.csv and events.csv.")] = None,
    parquet: Annotated[str | None, typer.Option("--parquet", help="Parquet file to write.")] = None,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: SalvageOpt = False,
) -> None:
    """Export a run's signals (from its MCAP) as CSV or Parquet, one column per scalar, for pandas/polars."""
    from pathlib import Path

    from darc_cli.compare import load_run
    from darc_cli.export import export_csv, export_parquet

    if not csv and not parquet:
        raise DarcError("export needs a target", "pass --csv DIR and/or --parquet FILE")
    loaded = load_run(run, Path(root) if root else None, salvage=salvage)
    written = []
    if csv:
        written += export_csv(loaded.data, Path(csv))
    if parquet:
        written.append(export_parquet(loaded.data, _output(parquet)))
    for path in written:
        console.print(f"wrote {path}")


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except KeyboardInterrupt:
        err_console.print("interrupted")
        sys.exit(130)


if __name__ == "__main__":
    main()
