"""``darc simulate``: one closed-loop run from flags, a config TOML and a scenario preset (docs/design.md §5).

The flags become config overrides (:func:`darc_cli.config.resolve_config`); flags that only mean
something together with another one are refused before anything runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape

from darc_cli import native
from darc_cli.cli.common import (
    ControllerOpt,
    EeOpt,
    JsonOpt,
    UrdfOpt,
    err_console,
    no_display,
    print_json,
    print_metrics,
    summary_view,
    user_errors,
)
from darc_cli.errors import DarcError
from darc_cli.flags import positive_number
from darc_cli.outputs import output_folder

# darc's library modules (Pinocchio, the readers and recorders of run folders: 0.3–2 s each to import)
# are imported inside the commands, so `darc --help` starts without them.

__all__ = ["FLAG_NAMES", "LIVE_PORT", "VIEW_HZ", "simulate"]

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
    json_out: JsonOpt = False,
) -> None:
    """Run one closed-loop experiment and write its run folder.

    Resolution: scenario preset ← --config ← flags. The reference is checked for
    feasibility before anything runs; Ctrl-C stops cleanly and keeps the folder
    (marked incomplete).
    """
    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from darc_cli.recorders.worker import let_go_on_error

    if out is not None:  # a folder that can hold run folders, checked before anything runs
        output_folder(out, "--out", ())
    _simulate_flags_together(robot=robot, urdf=urdf, live=live, live_port=live_port, mcap=mcap, rrd=rrd,
                             view_hz=view_hz, decimate=decimate, spawn=spawn)
    live_port = LIVE_PORT if live_port is None else live_port
    view_hz = VIEW_HZ if view_hz is None else view_hz
    decimate = 1 if decimate is None else decimate
    if spawn:
        no_display("--spawn")
    overrides = _overrides(robot=robot, controller=controller, trajectory=trajectory, scenario=scenario,
                           parameters=parameters, duration=duration, rate=rate, seed=seed, urdf=urdf,
                           ee_frame=ee_frame, gravity=gravity, plant=plant)
    if live not in (None, "foxglove", "rerun"):
        raise DarcError(f"--live {live} is not a live viewer", "pass --live foxglove or --live rerun")
    if live == "rerun" and not rrd:
        raise DarcError("--live rerun streams the Rerun recording, which --no-rrd turns off", "drop --no-rrd")
    if live == "rerun" and not spawn:
        no_display("--live rerun")
    if realtime is not None and live != "foxglove":
        raise DarcError("--realtime paces the --live foxglove stream", "add --live foxglove, or drop --realtime")
    positive_number(view_hz, "--view-hz", "100")
    # the writer processes start first: their imports (the Rerun SDK's ≈ 0.5 s) overlap this process's
    # (Pinocchio, pydantic) and the run's preparation (docs/recording.md)
    recorders: list[Any] = []
    if mcap:  # (each recorder's module only when it records: the MCAP one's protobuf schemas cost ≈ 0.1 s)
        from darc_cli.recorders.mcap import McapRecorder  # light: the simulation stack is imported below

        recorders.append(McapRecorder(decimate=decimate, view_hz=view_hz))
    if rrd:
        from darc_cli.recorders.rerun import RerunRecorder

        recorders.append(RerunRecorder(decimate=decimate, spawn=spawn or live == "rerun"))

    with let_go_on_error(recorders):  # a run refused before it starts stops its writer processes at once
        from darc_cli.config import resolve_config
        from darc_cli.recorders.npz import NpzRecorder
        from darc_cli.runs import check_disk_space, logs_dir, record_run
        from darc_cli.simulation import prepare

        cfg, loaded_robot = resolve_config(config, overrides, flag_names=FLAG_NAMES)
        if gravity is not None and cfg.controller.kind != "pd":
            flag = "--gravity" if gravity else "--no-gravity"
            raise DarcError(f"{flag} is the pd controller's gravity compensation; this run's controller is "
                            f"{cfg.controller.kind}", f"add --controller pd, or drop {flag}")
        if mcap or rrd or live is not None:  # the 3-D view draws every mesh: a missing one is refused now
            from darc_cli.robot import check_meshes

            check_meshes(loaded_robot)
        if live == "foxglove":
            from darc_cli.recorders.live import FoxgloveLive

            recorders.append(FoxgloveLive(port=live_port, realtime=realtime))
        if npz:
            recorders.append(NpzRecorder())
        check_disk_space(cfg, recorders, Path(out) if out is not None else logs_dir())  # before the reference is built
        prep = prepare(cfg, loaded_robot)  # an infeasible reference ends the command here
    if getattr(prep.plant, "implementation", "") == "python":
        if line := native.notice():
            err_console.print(line, highlight=False, soft_wrap=True)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.fields[sim]}"),
                  TimeRemainingColumn(), console=err_console, disable=quiet, transient=True) as bar:
        task = bar.add_task(escape(f"{prep.robot.name} · {prep.controller.name}"), total=cfg.steps(), sim="")

        def progress(done: int, total: int) -> None:
            bar.update(task, completed=done, sim=f"t = {done * cfg.dt:6.2f} / {cfg.duration:g} s")

        from darc_cli.run_summary import PriorRangeErrors

        ranges = PriorRangeErrors(prep.parameter_names, prep.controller.theta_min, prep.controller.theta_max)
        try:
            record = record_run(prep, recorders, root=Path(out) if out is not None else None, progress=progress,
                                watch=ranges)
        except OSError as err:  # a full disk, say: summary.json says what was kept and which file failed
            if err.errno is None:
                raise
            where = f"{err.filename}: " if err.filename else ""
            kept = err.filename and (Path(err.filename).parent / "summary.json").is_file()
            raise DarcError(f"recording failed: {where}{(err.strerror or str(err)).lower()}",
                            "free disk space or choose another --out" + (
                                " (the run folder's summary.json says what was kept)" if kept else "")) from None
    excitation = _excitation(prep)
    # every step the folder holds, or the summary falls back to the metrics' scale
    on_range = ranges.rows() if ranges.steps == record.summary.get("steps") else None
    try:
        if json_out:
            print_json(summary_view(record.summary, record.folder, excitation, on_range))
        else:
            print_metrics(record.summary, record.folder, excitation, on_range)
    except OSError:  # the terminal that was closed (SIGHUP) cannot show it; the folder says it all
        if record.signal is None:
            raise
    if record.signal is not None:  # stopped by Ctrl-C, SIGTERM, SIGHUP: the shell's 128 + signal number
        raise typer.Exit(128 + record.signal)
    if record.summary["status"] != "complete":
        raise typer.Exit(1)


def _excitation(prep: Any) -> Any:
    """The identifiability diagnostic of the run's own reference (None if it cannot be had without computing
    the reference again, or for a run that adapts nothing)."""
    from darc_cli.run_summary import run_excitation

    try:
        return run_excitation(prep.config, prep.reference)
    except DarcError:  # the reference turned infeasible part-way: its blocks past that point do not exist
        return None
