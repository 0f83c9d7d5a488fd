"""The ``darc`` command line. Commands are thin: parse, call the library, print."""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from collections.abc import Callable, Iterator
from typing import Annotated, Any, TypeVar

import numpy as np
import typer
import typer.core
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from darc_cli.cli_campaign import campaign_app
from darc_cli.cli_identify import identify_command
from darc_cli.cli_trajectories import EeOpt, UrdfOpt, trajectories_app
from darc_cli.errors import DarcError
from darc_cli.flags import positive_number
from darc_cli.outputs import nonempty, output_file

__all__ = ["app", "main"]

# Piped output (scripts, CI logs) gets wide tables instead of truncated cells. User text (names, paths,
# values) is data: it is escaped where it meets markup, and no ":x:" becomes an emoji or a path a colour.
_WIDTH = None if sys.stdout.isatty() else 160
console = Console(width=_WIDTH, emoji=False, highlight=False)
err_console = Console(stderr=True, width=None if sys.stderr.isatty() else 400, emoji=False, highlight=False)

@contextlib.contextmanager
def _usage_errors_as_one_line() -> Iterator[None]:
    """Click's usage errors (a bad flag, a bad value) as darc's one line on stderr, their text as data.

    Typer would draw them in a multi-line panel. Recognized by the interface of click's
    ``ClickException`` (typer vendors its own click); "no arguments, show the help" is left to typer.
    """
    try:
        yield
    except Exception as err:
        if type(err).__name__ == "NoArgsIsHelpError" or not all(
                hasattr(err, attr) for attr in ("format_message", "exit_code", "show")):
            raise
        ctx = getattr(err, "ctx", None)
        see = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        err_console.print(f"[bold red]error:[/] {escape(err.format_message())}{escape(see)}", soft_wrap=True)
        raise typer.Exit(err.exit_code) from None


class _DarcGroup(typer.core.TyperGroup):
    """The ``darc`` group: every command and sub-group is parsed inside it, so its usage errors are one line."""

    def make_context(self, *args: Any, **kwargs: Any) -> Any:
        with _usage_errors_as_one_line():
            return super().make_context(*args, **kwargs)

    def invoke(self, ctx: Any) -> Any:
        with _usage_errors_as_one_line():
            return super().invoke(ctx)


app = typer.Typer(
    cls=_DarcGroup,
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
app.command("identify")(identify_command)
app.add_typer(campaign_app, name="campaign")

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
            err_console.print(f"[bold red]error:[/] {escape(str(err))}", soft_wrap=True)
            raise typer.Exit(err.exit_code) from None
        except KeyboardInterrupt as stop:  # Ctrl-C, SIGTERM, SIGHUP (stops.Stopped): exit 128 + signal number
            from darc_cli.stops import exit_code

            err_console.print(str(stop) or "interrupted", highlight=False)
            raise typer.Exit(exit_code(stop)) from None
        except OSError as err:  # an output path that cannot be written, a file that cannot be read, a full disk
            if err.filename:
                line = f"cannot use {err.filename}: {err.strerror or err}; choose another path"
            else:
                line = f"the system refused: {err.strerror or err}; free disk space or memory and retry"
            err_console.print(f"[bold red]error:[/] {escape(line)}", soft_wrap=True)
            raise typer.Exit(DarcError.exit_code) from None
        except Exception as err:  # after a stop signal (an import it cut short fails as ImportError): that stop
            from darc_cli import stops

            if stops.received is None or isinstance(err, typer.Exit):
                raise
            err_console.print(stops.stopped_how(stops.received), highlight=False)
            raise typer.Exit(128 + stops.received) from None

    return wrapper  # type: ignore[return-value]


def _no_display(flag: str) -> None:
    """Refuse ``flag`` (a viewer window) where no viewer can open: Linux without X11 or Wayland."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise DarcError(f"{flag}: no viewer could start: there is no display (DISPLAY and WAYLAND_DISPLAY are unset)",
                        "run where a display is, or use `darc replay RUN --serve` and open it in a browser")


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
        table.add_row(*(escape(str(x)) for x in (
            robot.name,
            robot.model.nv,
            f"{robot.total_mass:.2f}",
            f"{robot.spec.payload_limit:g}",
            robot.ee_frame,
            robot.spec.source,
            robot.urdf_path.name,
        )))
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
    console.print(f"[bold]{escape(robot.name)}[/]  {escape(robot.spec.description)}")
    console.print(f"URDF: {escape(str(robot.urdf_path))}")
    table = Table(title="joints")
    for col in ("joint", "type", "q_min [rad]", "q_max [rad]", "v_max [rad/s]", "τ_max [N·m]",
                "home [rad]", "link", "mass [kg]"):
        table.add_column(col, justify="right")
    for j in range(1, model.njoints):
        i = model.joints[j].idx_v
        body = next((f.name for f in model.frames if f.parentJoint == j and f.type == pin.FrameType.BODY), "")
        table.add_row(*(escape(x) for x in (
            model.names[j], model.joints[j].shortname().removeprefix("JointModel"),
            f"{robot.q_min[i]:.3f}", f"{robot.q_max[i]:.3f}", f"{robot.v_max[i]:.2f}",
            f"{robot.tau_max[i]:.1f}", f"{robot.q_home[i]:.4f}", body, f"{model.inertias[j].mass:.3f}",
        )))
    console.print(table)
    ts = TaskSpaceModel(robot)
    p, R = ts.pose(robot.q_home)
    rpy = pin.rpy.matrixToRpy(R)
    sing = ts.singularity(robot.q_home)
    console.print(f"EE frame '{escape(robot.ee_frame)}' at home: p = {np.array2string(p, precision=4)} m, "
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


#: the flag that sets each config key: a flag's error names the flag, in the user's words
FLAG_NAMES = {"robot": "--robot", "controller.kind": "--controller", "trajectory": "--trajectory",
              "scenario": "--scenario", "controller.parameters": "--parameters", "duration": "--duration",
              "rate": "--rate", "seed": "--seed", "urdf": "--urdf", "ee_frame": "--ee-frame",
              "controller.gravity_compensation": "--gravity/--no-gravity", "plant.engine": "--plant"}


#: ``simulate --live foxglove``'s port and the MCAP's 3-D rate unless a flag says otherwise
LIVE_PORT = 8765
VIEW_HZ = 100.0


def _simulate_flags_together(*, robot: str | None, urdf: str | None, live: str | None, live_port: int | None,
                             mcap: bool, rrd: bool, view_hz: float | None, decimate: int | None,
                             spawn: bool) -> None:
    """Refuse flags that would be silently ignored: each only means something with another one."""
    if robot is not None and urdf is not None:
        raise DarcError(f"--robot {robot} and --urdf {urdf} conflict: --urdf is the robot (named after the file)",
                        "pass one of them (a robot TOML path as --robot names its own URDF)")
    if live_port is not None and live != "foxglove":
        raise DarcError("--live-port is the port of --live foxglove", "add --live foxglove, or drop --live-port")
    if view_hz is not None and not mcap:
        raise DarcError("--view-hz is the rate of run.mcap's 3-D channels, which --no-mcap turns off",
                        "drop --view-hz or --no-mcap")
    if decimate is not None and not (mcap or rrd):
        raise DarcError("--decimate thins run.mcap and run.rrd, which --no-mcap --no-rrd turn off",
                        "drop --decimate, or keep a recording")
    if spawn and not rrd:
        raise DarcError("--spawn shows the Rerun recording, which --no-rrd turns off", "drop --spawn or --no-rrd")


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
    console.print(f"[{colour}]{escape(str(status))}[/]: {escape(str(summary['stop_reason']))}  "
                  f"({summary['steps']} steps, loop {summary.get('loop_time_s', float('nan')):.2f} s)")
    if m:
        table = Table(title=escape(" · ".join(str(summary.get(k, "?"))
                                              for k in ("robot", "controller", "trajectory", "scenario"))))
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
        if m.get("parameter_error"):
            rows += _parameter_rows(m)
        settled = {k: v for k, v in (m.get("parameter_settle_5pct_s") or {}).items() if v is not None}
        if m.get("parameter_settle_5pct_s"):  # docs/design.md §8: judged on a window, not the last sample
            last = f", the last from {max(settled.values()):.2f} s" if settled else ""
            rows.append(("θ̂ᵢ within 5 % until the end", f"{len(settled)} of {len(m['parameter_settle_5pct_s'])}{last}"))
        for name, value in rows:
            table.add_row(escape(name), escape(value))
        console.print(table)
    console.print(f"run folder: {escape(str(folder))}", soft_wrap=True)


def _parameter_rows(m: dict[str, Any]) -> list[tuple[str, str]]:
    """θ̂ errors at the end: relative ones (unitless, so they have a norm), and the worst ones in their units."""
    from darc_cli.compare import parameter_unit

    absolute: dict[str, float] = m["parameter_error"]
    relative: dict[str, float] = m.get("parameter_error_relative") or {}
    if not relative:  # a summary written before relative errors existed: absolute ones only, never a norm of them
        worst = sorted(absolute, key=lambda k: -absolute[k])[:3]
        return [("largest |θ̂ᵢ − θᵢ|", ", ".join(f"{k} {absolute[k]:.3g} {parameter_unit(k)}" for k in worst))]
    worst = sorted(relative, key=lambda k: -relative[k])[:3]
    return [
        ("‖(θ̂ − θ) / θ‖ at the end (relative)", f"{m['parameter_error_relative_norm']:.4g}"),
        ("largest |θ̂ᵢ − θᵢ| / |θᵢ|", ", ".join(
            f"{k} {100 * relative[k]:.3g} % ({absolute.get(k, float('nan')):.3g} {parameter_unit(k)})"
            for k in worst)),
    ]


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
    decimate: Annotated[int | None, typer.Option(
        help="Record every n-th control step (MCAP and Rerun; default 1).", min=1, max=2**31 - 1)] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open the Rerun viewer live (needs a display).")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    live: Annotated[str | None, typer.Option(
        "--live", help="Stream the run while it runs: foxglove (WebSocket server) | rerun (the viewer).")] = None,
    live_port: Annotated[int | None, typer.Option(
        help="--live foxglove: port on 127.0.0.1 (0: any free one; default 8765).")] = None,
    realtime: Annotated[float | None, typer.Option(
        help="--live foxglove: pace the run to wall-clock time times FACTOR (1: real time).")] = None,
    view_hz: Annotated[float | None, typer.Option(
        help="Rate of the MCAP's 3-D channels (/tf, /scene, poses), Hz (default 100).")] = None,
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

    if out is not None:  # a folder that can hold run folders, checked before anything runs
        from darc_cli.outputs import output_folder

        output_folder(out, "--out", ())
    _simulate_flags_together(robot=robot, urdf=urdf, live=live, live_port=live_port, mcap=mcap, rrd=rrd,
                             view_hz=view_hz, decimate=decimate, spawn=spawn)
    live_port = LIVE_PORT if live_port is None else live_port
    view_hz = VIEW_HZ if view_hz is None else view_hz
    decimate = 1 if decimate is None else decimate
    if spawn:
        _no_display("--spawn")
    overrides = _overrides(robot=robot, controller=controller, trajectory=trajectory, scenario=scenario,
                           parameters=parameters, duration=duration, rate=rate, seed=seed, urdf=urdf,
                           ee_frame=ee_frame, gravity=gravity, plant=plant)
    if live not in (None, "foxglove", "rerun"):
        raise DarcError(f"--live {live} is not a live viewer", "pass --live foxglove or --live rerun")
    if live == "rerun" and not rrd:
        raise DarcError("--live rerun streams the Rerun recording, which --no-rrd turns off", "drop --no-rrd")
    if live == "rerun" and not spawn:
        _no_display("--live rerun")
    if realtime is not None and live != "foxglove":
        raise DarcError("--realtime paces the --live foxglove stream", "add --live foxglove, or drop --realtime")
    positive_number(view_hz, "--view-hz", "100")
    cfg, loaded_robot = resolve_config(config, overrides, flag_names=FLAG_NAMES)
    if gravity is not None and cfg.controller.kind != "pd":
        flag = "--gravity" if gravity else "--no-gravity"
        raise DarcError(f"{flag} is the pd controller's gravity compensation; this run's controller is "
                        f"{cfg.controller.kind}", f"add --controller pd, or drop {flag}")
    if mcap or rrd or live is not None:  # the 3-D view draws every mesh: a missing one is refused now
        from darc_cli.robot import check_meshes

        check_meshes(loaded_robot)
    recorders: list[Any] = []  # before prepare(): their writer processes start up meanwhile
    if mcap:
        recorders.append(McapRecorder(decimate=decimate, view_hz=view_hz))
    if rrd:
        recorders.append(RerunRecorder(decimate=decimate, spawn=spawn or live == "rerun"))
    if live == "foxglove":
        from darc_cli.recorders.live import FoxgloveLive

        recorders.append(FoxgloveLive(port=live_port, realtime=realtime))
    if npz:
        recorders.append(NpzRecorder())
    from darc_cli.runs import check_disk_space, logs_dir

    check_disk_space(cfg, recorders, Path(out) if out is not None else logs_dir())  # before the reference is built
    prep = prepare(cfg, loaded_robot)  # an infeasible reference ends the command here: idle writers exit with it
    if getattr(prep.plant, "implementation", "") == "python":
        from darc_cli.native import notice

        if line := notice():
            err_console.print(line, highlight=False, soft_wrap=True)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[sim]}"),
                  TimeRemainingColumn(), console=err_console, disable=quiet, transient=True) as bar:
        task = bar.add_task(escape(f"{prep.robot.name} · {cfg.controller.kind}"), total=cfg.steps(), sim="")

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, sim=f"t = {done * cfg.dt:6.2f} / {cfg.duration:g} s")

        try:
            record = record_run(prep, recorders, root=Path(out) if out is not None else None, progress=progress)
        except OSError as err:  # a full disk, say: summary.json says what was kept and which file failed
            if err.errno is None:
                raise
            where = f"{err.filename}: " if err.filename else ""
            kept = err.filename and (Path(err.filename).parent / "summary.json").is_file()
            raise DarcError(f"recording failed: {where}{(err.strerror or str(err)).lower()}",
                            "free disk space or choose another --out" + (
                                " (the run folder's summary.json says what was kept)" if kept else "")) from None
    try:
        _print_metrics(record.summary, record.folder)
    except OSError:  # the terminal that was closed (SIGHUP) cannot show it; the folder says it all
        if record.signal is None:
            raise
    if record.signal is not None:  # stopped by Ctrl-C, SIGTERM, SIGHUP: the shell's 128 + signal number
        raise typer.Exit(128 + record.signal)
    if record.summary["status"] != "complete":
        raise typer.Exit(1)


@app.command("runs")
@user_errors
def runs_cmd(
    robot: Annotated[str | None, typer.Option("--robot", "-r", help="Only runs of this robot.")] = None,
    controller: Annotated[str | None, typer.Option("--controller", "-c", help="Only runs of this controller.")] = None,
    trajectory: Annotated[str | None, typer.Option("--trajectory", "-t", help="Only runs of this trajectory.")] = None,
    scenario: Annotated[str | None, typer.Option("--scenario", "-s", help="Only runs of this scenario.")] = None,
    status: Annotated[str | None, typer.Option(
        help="complete | incomplete | running | died | edited | damaged | unreadable")] = None,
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
    nonempty(root, "--root")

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
        table.add_row(*(escape(str(x)) for x in (
            r.get("run_id", "?"), str(r.get("created", ""))[:19].replace("T", " "), r.get("robot", ""),
            r.get("controller", ""), r.get("trajectory", ""), r.get("scenario", ""),
            "" if rms is None else f"{rms:.4f}", r.get("status", ""))))
    console.print(table)
    for r in rows[:limit]:
        if r.get("problem"):
            err_console.print(f"[yellow]{escape(str(r.get('status')))}:[/] {escape(r['problem'])}", highlight=False,
                              soft_wrap=True)


@app.command()
@user_errors
def compare(
    runs: Annotated[list[str], typer.Argument(help="Two or more runs: id, unique id prefix, or folder.")],
    abstol: Annotated[float | None, typer.Option(
        help="Absolute tolerance of the signal diff, in each signal's unit; makes compare a check.")] = None,
    reltol: Annotated[float | None, typer.Option(
        help="Relative tolerance (× |baseline|); makes compare a check.")] = None,
    timetol: Annotated[float, typer.Option(help="Time stamps closer than this are the same instant, s.")] = 1e-9,
    exact: Annotated[bool, typer.Option("--exact", help="Check with zero tolerance: bit for bit.")] = False,
    check: Annotated[bool, typer.Option(
        "--check", help="Exit 1 unless every signal is within tolerance (default zero) and aligned.")] = False,
    plot: Annotated[str | None, typer.Option("--plot", help="Write an overlay figure (PNG).")] = None,
    rrd: Annotated[str | None, typer.Option("--rrd", help="Write one Rerun recording with every run.")] = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of tables.")] = False,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: SalvageOpt = False,
) -> None:
    """Metrics side by side (deltas and ratios to the first run), config diff and signal diff.

    A report: exits 0 whatever the differences are, 2 on bad input.

    A check with --check, --exact, --abstol or --reltol: exits 1 when a signal is out of tolerance or unaligned,
    or when steps of one run have no counterpart in the other (a run cut short or longer).
    """
    import json
    from pathlib import Path

    from darc_cli.compare import (
        check_tolerances,
        config_diff,
        flat_metrics,
        load_run,
        metric_unit,
        parameter_errors,
        plot_runs,
        salvage_used,
        signal_diff,
    )
    from darc_cli.outputs import distinct
    from darc_cli.runs import find_run

    if len(runs) < 2:
        raise DarcError("compare needs at least two runs", "name two or more run ids (see `darc runs`)")
    is_check = check or exact or abstol is not None or reltol is not None
    if exact:
        if (abstol or 0.0) != 0.0 or (reltol or 0.0) != 0.0:
            raise DarcError("--exact means zero tolerance", "drop --abstol/--reltol, or drop --exact")
    abstol, reltol = abstol or 0.0, reltol or 0.0
    check_tolerances(abstol, reltol, timetol)
    nonempty(root, "--root")
    own = tuple(find_run(r, Path(root) if root is not None else None) for r in runs)  # the runs compared
    plot_path, rrd_path = (output_file(plot, "--plot", own=own) if plot is not None else None), (
        output_file(rrd, "--rrd", own=own) if rrd is not None else None)
    distinct([(flag, p) for flag, p in (("--plot", plot_path), ("--rrd", rrd_path)) if p is not None])
    loaded = [load_run(r, Path(root) if root is not None else None, salvage=salvage) for r in runs]
    salvage_used(salvage, loaded)
    for r in loaded:
        if r.data.steps == 0:
            raise DarcError(f"run {r.run_id} has no recorded steps: there is nothing to compare",
                            "compare runs that recorded at least one step (see `darc runs`)")
    base = loaded[0]
    warnings = [r.note for r in loaded if r.note]
    robots = {r.summary.get("robot") for r in loaded}
    if len(robots) > 1:
        warnings.append(f"runs of different robots ({', '.join(sorted(map(str, robots)))}): joint signals are "
                        "not comparable; task-space errors and metrics are")
    metrics = [flat_metrics(r.summary) for r in loaded]
    for m, r in zip(metrics, loaded, strict=True):  # summaries from before relative errors: from the MCAP
        if not any(k.startswith("parameter_error_relative") for k in m):
            errors = parameter_errors(r.data)
            m |= {f"parameter_error_relative[{pe.name}]": pe.relative for pe in errors}
            if errors:
                m["parameter_error_relative_norm"] = float(np.linalg.norm([pe.relative for pe in errors]))
    names = list(dict.fromkeys(k for m in metrics for k in m))
    cdiff = config_diff([r.data.config_toml for r in loaded], [{"decimate": r.data.decimate} for r in loaded])
    reports = [signal_diff(base.data, r.data, abstol=abstol, reltol=reltol, timetol=timetol,
                           names=(base.run_id, r.run_id)) for r in loaded[1:]]
    if plot_path:
        plot_runs(loaded, plot_path)
    if rrd_path:
        _quiet_rerun()
        from darc_cli.recorders.rerun_scene import write_comparison_rrd

        _rerun_write(lambda: write_comparison_rrd([(r.run_id, r.data) for r in loaded], rrd_path), rrd_path)
    ok = all(rep.ok for rep in reports)
    code = 1 if is_check and not ok else 0
    if as_json:
        out = {
            "runs": [r.run_id for r in loaded],
            "warnings": warnings,
            "metrics": {n: [m.get(n) for m in metrics] for n in names},
            "units": {n: metric_unit(n) for n in names},
            "config_diff": cdiff,
            "signal_diff": [
                {"baseline": rep.baseline, "other": rep.other, "alignment": rep.alignment, "overlap": rep.overlap,
                 "rows": rep.compared_rows, "within": rep.count("within"), "out": rep.count("out"),
                 "unaligned": rep.count("unaligned"), "partial": rep.count("partial"), "rows_only": rep.rows_only,
                 "signals": [vars(sig) for sig in rep.signals]}
                for rep in reports
            ],
            "check": is_check,
            "abstol": abstol,
            "reltol": reltol,
            "ok": ok,
        }
        typer.echo(json.dumps(out, indent=2, default=float))
        raise typer.Exit(code)
    for w in warnings:
        err_console.print(f"[yellow]warning:[/] {escape(w)}", soft_wrap=True)
    for i, r in enumerate(loaded, 1):
        console.print(f"[{i}] {escape(r.run_id)}  ({escape(str(r.folder))})", soft_wrap=True)
    table = Table(title="metrics (delta and ratio to run [1])")
    table.add_column("metric")
    table.add_column("unit")
    for i in range(1, len(loaded) + 1):
        table.add_column(f"[{i}]", justify="right")
    for n in names:
        if n == "parameter_error_norm":  # a norm across kg, kg·m, kg·m², N·m: the relative norm replaces it
            continue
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
        table.add_row(escape(n), escape(metric_unit(n)), *(escape(c) for c in cells))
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
    for k, rep in enumerate(reports, 2):
        console.print(f"signals [1] vs [{k}] ({tol}; {rep.alignment} over t ∈ [{rep.overlap[0]:.3f}, "
                      f"{rep.overlap[1]:.3f}] s, {rep.compared_rows} rows): {rep.count('within')} within, "
                      f"{rep.count('out')} out, {rep.count('unaligned')} unaligned"
                      + (f", {rep.count('partial')} partial" if rep.count("partial") else ""), soft_wrap=True)
        if rep.only_text():
            console.print(f"  [yellow]steps in one run only[/]: {escape(rep.only_text())} (not compared)",
                          soft_wrap=True)
        for sig in rep.signals:
            if sig.status in ("out", "unaligned", "partial"):
                colour = "red" if sig.status == "out" else "yellow"
                console.print(f"  [{colour}]{sig.status}[/] {escape(sig.name)}: {escape(sig.describe())}",
                              soft_wrap=True)
        if rep.count("within") == 0 and not rep.count("out") and not rep.count("partial"):
            console.print("  nothing could be compared", soft_wrap=True)
    if plot_path:
        console.print(f"figure: {escape(str(plot_path))}", soft_wrap=True)
    if rrd_path:
        console.print(f"recording: {escape(str(rrd_path))}", soft_wrap=True)
    if is_check:
        only = "; ".join(f"[1] vs [{k}]: {rep.only_text()}" for k, rep in enumerate(reports, 2) if rep.only_text())
        verdict = "every signal within tolerance" if ok else \
            f"steps in one run only ({only})" if only and all(rep.count("out") + rep.count("unaligned") == 0
                                                               for rep in reports) else \
            "some signals are out of tolerance, unaligned or compared over part of a run"
        console.print(f"check: {'[green]pass[/]' if ok else '[red]fail[/]'} ({verdict})")
    raise typer.Exit(code)


#: How long a spawned viewer must stay up to count as started (s).
SPAWN_GRACE_S = 3.0
#: ``replay --serve``'s web viewer port unless ``--port`` says otherwise.
WEB_PORT = 9090



def _free_port(port: int) -> None:
    """``--port`` for the web viewer: in range, and free on localhost right now."""
    import socket

    if not 1 <= port <= 65535:
        raise DarcError(f"--port must be 1–65535 (got {port})", "pass a free TCP port, e.g. --port 9090")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError as err:
            raise DarcError(f"--port {port} cannot be used on 127.0.0.1: {err.strerror or err}",
                            "pass another --port") from None


def _rerun_write(write: Callable[[], Any], path: Any) -> None:
    """Run a Rerun file write; the SDK's failure (a full disk, a file-size limit) as one line."""
    import shutil

    try:
        write()
    except RuntimeError as err:  # the Rerun SDK reports its file sink's failures so, and only so
        try:
            free = f"{shutil.disk_usage(path.parent).free / 1e6:.0f} MB free there"
        except OSError:
            free = "free space unknown"
        raise DarcError(f"cannot write the recording {path}: {err} ({free})",
                        "free disk space or choose another path; nothing was written there") from None


def _quiet_rerun() -> None:
    """Rerun's file-sink errors come back as one DarcError line: keep its own log lines off stderr."""
    os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=off,re_sdk::recording_stream=off")


@app.command()
@user_errors
def replay(
    run: Annotated[str, typer.Argument(help="Run id, unique id prefix, or folder.")],
    rrd: Annotated[str | None, typer.Option("--rrd", help="Output .rrd (default: RUN/replay.rrd).")] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open it in the Rerun viewer (needs a display).")] = False,
    serve: Annotated[bool, typer.Option("--serve", help="Serve it in the web viewer on localhost.")] = False,
    port: Annotated[int | None, typer.Option(help="Web viewer port with --serve (default 9090).")] = None,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: SalvageOpt = False,
) -> None:
    """Rebuild the Rerun recording of a run from its MCAP alone, print its summary, optionally view it."""
    import subprocess
    from pathlib import Path

    from darc_cli.compare import load_run, salvage_note, salvage_used
    from darc_cli.runs import find_run

    nonempty(root, "--root")
    if serve and spawn:
        raise DarcError("--serve and --spawn are two viewers for one recording", "pass one of them")
    if port is not None and not serve:
        raise DarcError("--port is the web viewer's port with --serve", "add --serve, or drop --port")
    port = WEB_PORT if port is None else port
    own = (find_run(run, Path(root) if root is not None else None),)  # the run folder replay.rrd may go in
    out = output_file(rrd, "--rrd", own=own) if rrd is not None else None
    if serve:
        _free_port(port)
    elif spawn:
        _no_display("--spawn")
    _quiet_rerun()
    from darc_cli.recorders.rerun import write_rrd

    loaded = load_run(run, Path(root) if root is not None else None, salvage=salvage)
    salvage_used(salvage, [loaded])
    if loaded.note:
        err_console.print(f"[yellow]warning:[/] {escape(loaded.note)}", highlight=False, soft_wrap=True)
    out = out or output_file(str(loaded.folder / "replay.rrd"), "the default --rrd", own=(loaded.folder,))
    _rerun_write(lambda: write_rrd(loaded.data, out), out)
    note = salvage_note(loaded)
    if note is not None:  # the stored summary and metrics describe the whole run, not what was recovered
        console.print(f"[yellow]{escape(note)}[/]", soft_wrap=True)
        console.print(f"run folder: {escape(str(loaded.folder))}", soft_wrap=True)
        console.print(f"recording: {escape(str(out))}", soft_wrap=True)
        return
    summary = dict(loaded.summary)
    summary.setdefault("status", "complete" if loaded.data.completed else "incomplete")
    summary.setdefault("stop_reason", loaded.data.stop_reason)
    summary.setdefault("steps", loaded.data.steps)
    for key in ("robot", "controller", "trajectory", "scenario"):
        summary.setdefault(key, loaded.data.metadata.get(key, "?"))
    _print_metrics(summary, loaded.folder)
    console.print(f"recording: {escape(str(out))}", soft_wrap=True)
    viewer = [sys.executable, "-m", "rerun"]
    if serve:
        console.print(f"serving the web viewer on http://127.0.0.1:{port} (Ctrl-C to stop)")
        subprocess.run([*viewer, "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(port), str(out)],
                       check=False)
    elif spawn:
        viewer_process = subprocess.Popen([*viewer, str(out)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        try:  # a viewer that cannot open a window exits within moments; one that opened keeps running
            code = viewer_process.wait(timeout=SPAWN_GRACE_S)
        except subprocess.TimeoutExpired:
            return
        if code != 0:
            said = (viewer_process.stderr.read().decode(errors="replace").strip().splitlines() or [""])[-1] \
                if viewer_process.stderr else ""
            raise DarcError(f"--spawn: no viewer could start (the Rerun viewer exited with code {code}"
                            f"{': ' + said[:200] if said else ''}); the recording {out} is written",
                            "open it where a display is, or use --serve")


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

    from darc_cli.compare import load_run, salvage_note, salvage_used
    from darc_cli.export import CSV_FILES, export_csv, export_parquet
    from darc_cli.outputs import distinct, output_folder
    from darc_cli.runs import find_run

    if csv is None and parquet is None:
        raise DarcError("export needs a target", "pass --csv DIR and/or --parquet FILE")
    nonempty(root, "--root")
    own = (find_run(run, Path(root) if root is not None else None),)  # the one run folder it may write into
    csv_dir = output_folder(csv, "--csv", CSV_FILES, own=own) if csv is not None else None
    parquet_path = output_file(parquet, "--parquet", own=own) if parquet is not None else None
    targets = [("--csv", csv_dir / name) for name in CSV_FILES] if csv_dir else []
    distinct(targets + ([("--parquet", parquet_path)] if parquet_path else []))
    loaded = load_run(run, Path(root) if root is not None else None, salvage=salvage)
    salvage_used(salvage, [loaded])
    note = salvage_note(loaded)
    if note is not None:
        console.print(f"[yellow]{escape(note)}[/]", soft_wrap=True)
    written = []
    if csv_dir:
        written += export_csv(loaded.data, csv_dir)
    if parquet_path:
        written.append(export_parquet(loaded.data, parquet_path))
    for path in written:
        console.print(f"wrote {escape(str(path))}", soft_wrap=True)


def _one_line_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                      line: str | None = None) -> str:
    return f"warning: {message}\n"


def main() -> None:
    """Entry point: SIGTERM and SIGHUP stop like Ctrl-C (a run is finalized), exit 128 + the signal number."""
    import signal
    import warnings

    from darc_cli import stops
    from darc_cli.terminal import ascii_fallback

    ascii_fallback()  # before anything is printed: a terminal without Unicode gets ASCII, not a crash
    stops.install()
    warnings.formatwarning = _one_line_warning  # a rebuilt recording, say: one line on stderr, not two
    try:
        app()
    except SystemExit as done:  # Typer turns a KeyboardInterrupt outside a command into exit 130, whatever stopped it
        if done.code == 130 and stops.received not in (None, signal.SIGINT):
            err_console.print(stops.stopped_how(stops.received), highlight=False)
            sys.exit(128 + (stops.received or 0))
        raise
    except KeyboardInterrupt as stop:
        err_console.print(str(stop) or "interrupted", highlight=False)
        sys.exit(stops.exit_code(stop))
    except Exception:  # after a stop signal, whatever it cut short: that stop, not a traceback
        if stops.received is None:
            raise
        err_console.print(stops.stopped_how(stops.received), highlight=False)
        sys.exit(128 + stops.received)


if __name__ == "__main__":
    main()
