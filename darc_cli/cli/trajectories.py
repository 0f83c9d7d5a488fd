"""``darc trajectories``: list, show and check the reference trajectories (docs/design.md §3).

- ``darc trajectories``: the shipped specs in ``trajectories/``.
- ``darc trajectories show NAME --robot R [--rate HZ] [--png FILE]``: duration, path length,
  peak speeds and accelerations of the task-space reference sampled at the control rate;
  optionally a figure (written to a temporary file beside FILE, renamed over it when whole).
- ``darc trajectories check NAME --robot R --rate HZ``: the feasibility check that runs before
  every simulation (resolution at the rate, IK branch, joint limits, joint speeds,
  singularity, reach), then the identifiability diagnostic of ``∫ Y_dᵀ Y_d dt`` for the
  adapted parameter set (docs/design.md §8).
- ``darc trajectories design --robot R --parameters SET --duration T --out FILE.toml``: an
  optimized Fourier excitation path (:mod:`darc_cli.excitation`), written as a ``fourier`` spec.

``show`` and ``check`` refuse exactly the control rates ``darc simulate`` refuses: the flags
go through the same :func:`darc_cli.config.resolve_config`.

``NAME`` is a shipped name or a path to a ``.toml`` spec or a ``.csv`` of waypoints.

"""

from __future__ import annotations

import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from darc_cli.cli.common import EeOpt, UrdfOpt, command_group, console, user_errors
from darc_cli.errors import DarcError
from darc_cli.outputs import check_target, nonempty, output_file, real_path

if TYPE_CHECKING:
    from rich.console import Console

    from darc_cli.reference import DesiredTrajectory
    from darc_cli.robot import Robot
    from darc_cli.trajectories import Samples, Trajectory, TrajectorySpec

# darc's library modules (Pinocchio, the readers and recorders of run folders: 0.3–2 s each to import)
# are imported inside the commands, so `darc --help` starts without them.

__all__ = ["trajectories_app"]

trajectories_app = command_group(
    "Reference trajectories (trajectories/*.toml): list, show, check feasibility and excitation.",
    invoke_without_command=True)

NameArg = Annotated[
    str, typer.Argument(help="Trajectory name (see `darc trajectories`) or a path to a .toml spec or a .csv file.")
]
RobotOpt = Annotated[str | None, typer.Option(
    "--robot", "-r", help="Robot name (see `darc robots`) or a robot TOML path (default ur5).")]

#: Default control rate at which `show` samples the reference for its statistics and figure (Hz).
SHOW_RATE = 1000.0


def _robot(name: str | None, urdf: str | None, ee_frame: str | None) -> Robot:
    """The robot of ``--robot`` or ``--urdf`` (never both: the URDF would silently replace the name)."""
    from darc_cli.robot import load_robot

    if name is not None and urdf is not None:
        raise DarcError(f"--robot {name} and --urdf {urdf} conflict: --urdf is the robot (named after the file)",
                        "pass one of them")
    return load_robot(name or "ur5", urdf=urdf, ee_frame=ee_frame)


def _yes(flag: bool) -> str:
    return "yes" if flag else "no"


# --------------------------------------------------------------------------
# darc trajectories
# --------------------------------------------------------------------------


@trajectories_app.callback()
@user_errors
def trajectories(ctx: typer.Context) -> None:
    """List the shipped trajectories: name, kind, duration, closed, per-robot scale, description."""
    if ctx.invoked_subcommand is not None:
        return
    from darc_cli.trajectories import build_trajectory, load_trajectory_spec, trajectories_dir

    table = Table(title="darc trajectories")
    for col in ("name", "kind", "duration [s]", "closed", "per robot", "description"):
        table.add_column(col, justify="right" if col == "duration [s]" else "left")
    for path in sorted(trajectories_dir().glob("*.toml")):
        spec = load_trajectory_spec(path)
        traj = build_trajectory(spec, np.zeros(3), np.eye(3))  # duration and closedness do not depend on home
        per_robot = ", ".join(
            f"{robot}: skip" if o.skip else f"{robot}: ×{o.scale:g}" for robot, o in sorted(spec.robots.items())
        )
        table.add_row(escape(path.stem), spec.kind, f"{traj.duration:.2f}", _yes(traj.closed), escape(per_robot),
                      escape(spec.description))
    console.print(table)
    console.print("NAME may also be a path to your own .toml spec or .csv of waypoints (t,x,y,z,qx,qy,qz,qw).")


# --------------------------------------------------------------------------
# darc trajectories show
# --------------------------------------------------------------------------


def _reference(robot: Robot, name: str) -> tuple[TrajectorySpec, Trajectory, float, str | None]:
    """The spec, its trajectory at the robot's home pose with its per-robot scale, and its skip reason if any."""
    from darc_cli.taskspace import TaskSpaceModel
    from darc_cli.trajectories import build_trajectory, load_trajectory_spec, robot_override

    spec = load_trajectory_spec(name)
    override = robot_override(spec, robot.name)
    p0, R0 = TaskSpaceModel(robot).pose(robot.q_home)
    return spec, build_trajectory(spec, p0, R0, scale=override.scale), override.scale, override.skip


#: the flags of `show` and `check` that set each config key: resolve_config's errors name them as typed
TRAJECTORY_FLAGS = {"rate": "--rate", "robot": "--robot", "urdf": "--urdf", "ee_frame": "--ee-frame",
                    "controller.parameters": "--parameters"}


def _check_rate(rate: float, spec: TrajectorySpec, flags: dict[str, Any]) -> None:
    """Refuse ``--rate`` exactly as ``darc simulate`` would with the same robot, trajectory and parameters.

    After the resolution check (which names the feature too short for the rate), the
    flags go through :func:`darc_cli.config.resolve_config`, the very function
    ``simulate`` validates its config with (nanosecond grid, periods, memory, ...).
    """
    from darc_cli.config import resolve_config
    from darc_cli.trajectories import check_resolution

    if not (math.isfinite(rate) and rate > 0):
        raise DarcError(f"--rate must be a number > 0 Hz, finite (got {rate:g})", "e.g. --rate 1000")
    if not math.isfinite(1e9 / rate):  # its period in ns overflows config's integer arithmetic
        raise DarcError(f"--rate {rate:g} Hz has a period of {1.0 / rate:g} s, not a whole number of nanoseconds "
                        "≥ 1 µs", "choose a rate such as 1000, 500, 2000 or 250 Hz")
    check_resolution(spec, rate)
    resolve_config(None, {key: value for key, value in flags.items() if value is not None} | {"rate": rate},
                   flag_names=TRAJECTORY_FLAGS)


def _norms(samples: Samples) -> dict[str, np.ndarray]:
    return {
        "linear speed": np.linalg.norm(samples.v, axis=1),
        "angular speed": np.linalg.norm(samples.w, axis=1),
        "linear acceleration": np.linalg.norm(samples.a, axis=1),
        "angular acceleration": np.linalg.norm(samples.dw, axis=1),
    }


def _integral(t: np.ndarray, y: np.ndarray) -> float:
    """Trapezoidal ∫ y dt."""
    return float(np.sum(0.5 * (y[1:] + y[:-1]) * np.diff(t))) if t.size > 1 else 0.0


@trajectories_app.command("show")
@user_errors
def show(
    name: NameArg,
    robot: RobotOpt = None,
    urdf: UrdfOpt = None,
    ee_frame: EeOpt = None,
    png: Annotated[
        str | None, typer.Option("--png", help="Save a figure: 3-D path and speed/acceleration profiles.")
    ] = None,
    rate: Annotated[
        float, typer.Option("--rate", help="Control rate, Hz: the reference is sampled as a simulation would.")
    ] = SHOW_RATE,
) -> None:
    """Duration, path length, peak linear/angular speed and acceleration of the reference on a robot."""
    from darc_cli.trajectories import unresolved_motion

    target = _png_target(png) if png is not None else None  # before any work: a bad path is the only output
    bot = _robot(robot, urdf, ee_frame)
    spec, traj, scale, skip = _reference(bot, name)
    if target is not None:
        _not_an_input(target, name, getattr(spec, "file", None))
    _check_rate(rate, spec, {"robot": robot, "urdf": urdf, "ee_frame": ee_frame, "trajectory": name})
    from darc_cli.reference import reference_samples

    reference_samples(traj.duration, rate, 0)  # the samples below are held whole: refused by their GiB first
    n = max(2, math.ceil(traj.duration * rate) + 1)
    samples = traj.sample(np.linspace(0.0, traj.duration, n))
    unresolved = unresolved_motion(traj, samples)
    if unresolved is not None:
        raise DarcError(f"trajectory '{traj.name}' is not resolved at {rate:g} Hz: {unresolved}",
                        "raise --rate or slow that part of the path")
    norms = _norms(samples)
    if target is not None:  # first, so that a failure to save is the only output
        _save_figure(target, traj, samples, norms, bot.name)
    console.print(f"[bold]{escape(traj.name)}[/] on {escape(bot.name)} (positions scaled ×{scale:g}), "
                  f"starting at the home EE pose p = {np.array2string(samples.p[0], precision=4)} m")
    if skip:
        console.print(f"[yellow]note:[/] the spec says this path is not meant for {escape(bot.name)}: {escape(skip)}")
    table = Table(title="reference")
    for col in ("quantity", "value", "at t [s]"):
        table.add_column(col, justify="right")
    table.add_row("duration", f"{traj.duration:.3f} s", "")
    table.add_row("closed (ends where it starts)", _yes(traj.closed), "")
    table.add_row("path length", f"{_integral(samples.t, norms['linear speed']):.4f} m", "")
    table.add_row("rotation travelled", f"{_integral(samples.t, norms['angular speed']):.4f} rad", "")
    units = {"linear speed": "m/s", "angular speed": "rad/s", "linear acceleration": "m/s²",
             "angular acceleration": "rad/s²"}
    for key, unit in units.items():
        k = int(np.argmax(norms[key]))
        at = f"{samples.t[k]:.3f}" if norms[key][k] > 0 else ""
        table.add_row(f"peak {key}", f"{norms[key][k]:.4f} {unit}", at)
    table.add_row("breakpoints (segment/blend ends)", str(len(traj.breakpoints)), "")
    console.print(table)
    if target is not None:
        console.print(f"figure saved to {escape(str(target))}")


def _save_figure(path: Path, traj: Trajectory, samples: Samples, norms: dict[str, np.ndarray], robot: str) -> None:
    """3-D path plus speed and acceleration profiles, rendered with Agg (no display needed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(12, 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    grid = fig.add_gridspec(2, 2, width_ratios=(1.1, 1.0))
    ax3 = fig.add_subplot(grid[:, 0], projection="3d")
    p = samples.p
    ax3.plot(p[:, 0], p[:, 1], p[:, 2], lw=1.5, color="C0")
    ax3.scatter(*p[0], color="C2", s=30, label="start (home)")
    ax3.scatter(*p[-1], color="C3", s=30, marker="x", label="end")
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    center, half = 0.5 * (p.min(axis=0) + p.max(axis=0)), 0.55 * max(float(np.ptp(p, axis=0).max()), 1e-3)
    ax3.set_xlim(center[0] - half, center[0] + half)  # equal scale on all axes: the path undistorted
    ax3.set_ylim(center[1] - half, center[1] + half)
    ax3.set_zlim(center[2] - half, center[2] + half)
    ax3.set_box_aspect((1.0, 1.0, 1.0))
    ax3.legend(loc="upper left")
    title = f"{traj.name} on {robot}".replace("$", r"\$")  # user text, not mathtext
    ax3.set_title(f"{title}: EE path (world frame)")
    t = samples.t
    for row, (lin, ang, lin_unit, ang_unit) in enumerate(
        (("linear speed", "angular speed", "m/s", "rad/s"),
         ("linear acceleration", "angular acceleration", "m/s²", "rad/s²"))
    ):
        ax = fig.add_subplot(grid[row, 1])
        ax.plot(t, norms[lin], color="C0", label=f"{lin} [{lin_unit}]")
        ax.set_ylabel(f"{lin} [{lin_unit}]", color="C0")
        twin = ax.twinx()
        twin.plot(t, norms[ang], color="C1", label=f"{ang} [{ang_unit}]")
        twin.set_ylabel(f"{ang} [{ang_unit}]", color="C1")
        for b in traj.breakpoints:
            ax.axvline(b, color="0.85", lw=0.6, zorder=0)
        ax.set_xlim(t[0], t[-1])
        ax.grid(alpha=0.3)
        if row == 1:
            ax.set_xlabel("t [s]")
    _write_atomically(path, lambda out: fig.savefig(out, format="png", dpi=100))


def _png_target(text: str) -> Path:
    """``--png``'s file, checked before any work: a regular file (or none yet) in an existing folder,
    nowhere darc must not write (:func:`darc_cli.outputs.check_target`)."""
    nonempty(text, "--png")
    path = Path(text)
    real_path(path, "--png")
    if path.is_dir():
        raise DarcError(f"--png {text} is a directory", "give a file name (e.g. inside it)")
    folder = path.parent
    if not folder.exists():
        raise DarcError(f"cannot save the figure: folder {folder} does not exist",
                        "create it or pick another")
    if not folder.is_dir():
        raise DarcError(f"cannot save the figure: {folder} is not a folder", "pick another path")
    check_target(path, "--png", own=())
    return path


def _not_an_input(target: Path, name: str, waypoints: str | None) -> None:
    """The figure must not replace the spec or the waypoint CSV it is drawn from."""
    real = target.resolve()
    for source in (Path(name), Path(waypoints) if waypoints else None):
        if source is not None and source.is_file() and source.resolve() == real:
            raise DarcError(f"--png {target} is the trajectory file {source} itself", "give the figure its own file")


def _write_atomically(path: Path, write: Callable[[Any], None]) -> None:
    """Write through a temporary file beside ``path``, renamed over it only when complete.

    Nothing but ``path`` itself is ever replaced, and a failed or interrupted write
    leaves whatever was at ``path`` untouched (the temporary file is removed).
    """
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as err:
        raise DarcError(f"cannot save the figure in {path.parent} ({err.strerror or err})",
                        "pick a writable path") from None
    try:
        with os.fdopen(fd, "wb") as out:
            write(out)
        umask = os.umask(0)
        os.umask(umask)
        mode = path.stat().st_mode & 0o7777 if path.is_file() else 0o666 & ~umask  # as a plain open() would
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except OSError as err:
        raise DarcError(f"cannot save the figure to {path} ({err.strerror or err})",
                        "pick a writable path") from None
    finally:
        if os.path.lexists(tmp):
            os.unlink(tmp)  # darc made it in this command: the only file a failure removes


# --------------------------------------------------------------------------
# darc trajectories design
# --------------------------------------------------------------------------


@trajectories_app.command("design")
@user_errors
def design(
    robot: RobotOpt = None,
    parameters: Annotated[
        str, typer.Option("--parameters", "-p", help="Adapted set θ to excite: payload | friction | payload+friction.")
    ] = "payload+friction",
    duration: Annotated[float, typer.Option("--duration", help="s, a whole number of periods.")] = 30.0,
    period: Annotated[
        float | None, typer.Option("--period", help="s per period (default: ≤ 10 s, dividing the duration).")
    ] = None,
    out: Annotated[str, typer.Option("--out", "-o", help="Where to write the trajectory spec (.toml).")] = (
        "excite.toml"),
    harmonics: Annotated[int, typer.Option("--harmonics", help="Fourier harmonics per joint.")] = 5,
    velocity_fraction: Annotated[float, typer.Option("--velocity-fraction", help="|q̇| ≤ this × v_max.")] = 0.5,
    max_acceleration: Annotated[float, typer.Option("--max-acceleration", help="|q̈| ≤ this, rad/s².")] = 3.0,
    torque_fraction: Annotated[
        float, typer.Option("--torque-fraction", help="|τ| ≤ this × τ_max, carrying the rated payload.")] = 0.8,
    excursion: Annotated[float, typer.Option("--excursion", help="|q − home| ≤ this, rad.")] = 1.2,
    manipulability: Annotated[
        float | None, typer.Option("--manipulability", help="σ_min(J) ≥ this (default 3 × the robot's threshold).")
    ] = None,
    seed: Annotated[int, typer.Option("--seed", help="Seed of the optimizer's random start.")] = 0,
    maxiter: Annotated[int, typer.Option("--maxiter", help="SLSQP iterations (≈ 0.5–1 s each).")] = 100,
    force: Annotated[bool, typer.Option(
        "--force", help="Replace --out even if it is a file darc ships or a spec of another kind.")] = False,
) -> None:
    """Design a Fourier excitation path (docs/design.md §8) that minimizes the scaled cond(∫Y_dᵀY_d dt) of θ.

    Swevers et al. (1997): a finite Fourier series per joint around home, at rest at
    home at the start and after every period, optimized with SciPy's SLSQP under joint
    position, speed, acceleration and torque limits, reach and manipulability. The
    result is written as a trajectory spec of kind `fourier`, checked first by the same
    feasibility pass as a simulation; nothing is written when no feasible path is found.
    """
    from darc_cli.excitation import DesignLimits, check_arguments, design_excitation, spec_toml, versus, write_spec

    limits = DesignLimits(velocity_fraction, max_acceleration, torque_fraction, excursion, manipulability)
    check_arguments(parameters, duration, period, harmonics=harmonics, samples=100, limits=limits, seed=seed,
                    maxiter=maxiter)
    target = _design_target(out, force)
    bot = _robot(robot, None, None)
    console.print(f"designing a {duration:g} s excitation of θ = {parameters} on {bot.name} (SLSQP, ≤ {maxiter} "
                  "iterations) …")
    result = design_excitation(bot, parameters, duration, period, harmonics=harmonics, samples=100, limits=limits,
                               seed=seed, maxiter=maxiter)
    name = target.stem
    text = spec_toml(result, name, result.condition)
    condition, others, gamma = _design_conditions(bot, text, name, parameters)
    write_spec(target, spec_toml(result, name, condition, others, gamma))
    console.print(f"[bold green]wrote[/] {escape(str(target))}: {result.periods} × {result.period:g} s, "
                  f"scaled cond(W) = {condition:.4g}"
                  + "".join(f"; {versus(k, v, condition)}" for k, v in others.items()))


def _design_target(out: str, force: bool) -> Path:
    """``--out`` of ``design``, checked before the optimizer runs: a .toml in an existing folder that is
    not darc's (a shipped spec is replaced only with ``--force``), and never, without ``--force``, a file
    that is not a ``fourier`` spec already (a waypoint or analytic spec, a config someone wrote)."""
    from darc_cli.schema import parse_toml

    nonempty(out, "--out")
    path = Path(out).expanduser()
    if path.suffix != ".toml":
        raise DarcError(f"--out {out}: a trajectory spec must end in .toml", "e.g. --out trajectories/excite.toml")
    real = real_path(path, "--out")
    if real.is_dir() or not real.parent.is_dir():
        raise DarcError(f"--out {out}: its folder does not exist or it is a folder",
                        "give a file in an existing folder")
    path = output_file(out, "--out", replace_flag="--force", replace=force)
    if real.is_file() and not force:
        try:
            kind = parse_toml(real.read_text(encoding="utf-8-sig"), str(real)).get("kind")
        except (OSError, UnicodeDecodeError, DarcError):
            kind = None
        if kind != "fourier":
            what = f"a trajectory spec of kind '{kind}'" if isinstance(kind, str) else "not a fourier trajectory spec"
            raise DarcError(f"--out {out} exists and is {what}",
                            "pass --force to replace it, or choose another file")
    return path


def _design_conditions(robot: Robot, text: str, name: str,
                       parameters: str) -> tuple[float, dict[str, float], np.ndarray]:
    """The designed path's scaled cond(W) through the simulation's own feasibility pass at 100 Hz,
    lissajous's for comparison (DarcError if the design fails the pass: nothing is written then), and
    the Γ that gives every parameter the same mean time constant on it (docs/design.md §8)."""
    from darc_cli.excitation import suggested_gamma
    from darc_cli.identification import default_bounds, excitation
    from darc_cli.reference import desired_trajectory

    lo, hi, _, _ = default_bounds(robot, parameters)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"{name}.toml"
        path.write_text(text, encoding="utf-8")
        _, traj, _, _ = _reference(robot, str(path))
        desired = desired_trajectory(robot, str(path), 100.0, traj.duration, parameters, use_cache=False)
        condition = excitation(desired, hi - lo).condition
        gamma = suggested_gamma(robot, desired)
    others = {}
    try:
        _, liss, _, _ = _reference(robot, "lissajous")
        ref = desired_trajectory(robot, "lissajous", 100.0, liss.duration, parameters)
        others["lissajous"] = excitation(ref, hi - lo).condition
    except DarcError:  # lissajous is not feasible on this robot: nothing to compare with
        pass
    return condition, others, gamma


# --------------------------------------------------------------------------
# darc trajectories check
# --------------------------------------------------------------------------


def _check_options(rate: float, parameters: str) -> None:
    from darc_cli.taskspace import PARAMETER_SETS

    if not (math.isfinite(rate) and rate > 0):
        raise DarcError(f"--rate must be a number > 0 Hz, finite (got {rate:g})", "e.g. --rate 1000")
    if parameters not in PARAMETER_SETS:
        raise DarcError(f"unknown parameter set '{parameters}'", f"use --parameters {' | '.join(PARAMETER_SETS)}")


@trajectories_app.command("check")
@user_errors
def check(
    name: NameArg,
    robot: RobotOpt = None,
    urdf: UrdfOpt = None,
    ee_frame: EeOpt = None,
    rate: Annotated[float, typer.Option("--rate", help="Control rate, Hz (the simulation's rate).")] = 1000.0,
    parameters: Annotated[
        str, typer.Option("--parameters", "-p", help="Adapted set θ: payload | friction | payload+friction.")
    ] = "payload+friction",
) -> None:
    """Feasibility (IK branch, joint limits and speeds, singularity, reach) and excitation of θ on this path.

    The same check runs before every simulation; its result is cached, so a
    simulation at the same rate and parameter set reuses it.
    """
    from darc_cli.reference import desired_trajectory

    _check_options(rate, parameters)
    bot = _robot(robot, urdf, ee_frame)
    spec, traj, scale, _ = _reference(bot, name)  # the spec's skip is enforced by desired_trajectory
    _check_rate(rate, spec, {"robot": robot, "urdf": urdf, "ee_frame": ee_frame, "trajectory": name,
                             "controller": {"parameters": parameters}})
    desired = desired_trajectory(bot, name, rate, traj.duration, parameters)
    console.print(f"[bold green]OK[/]: '{escape(traj.name)}' is feasible on {escape(bot.name)} at {rate:g} Hz "
                  f"({desired.steps} samples over {traj.duration:.3f} s, positions scaled ×{scale:g})")
    _print_feasibility(console, bot, desired)
    _print_excitation(console, bot, desired, parameters)


def _print_feasibility(console: Console, robot: Robot, desired: DesiredTrajectory) -> None:
    joints = list(robot.model.names[1:])
    t = desired.t
    k = int(np.argmin(desired.sigma_min))
    console.print(f"  distance to singularity: min σ_min(J) = {desired.sigma_min[k]:.4f} at t = {t[k]:.3f} s "
                  f"(threshold {robot.spec.singular_threshold:g})")
    fraction = np.abs(desired.qd_dot) / robot.v_max
    k, j = np.unravel_index(int(np.argmax(fraction)), fraction.shape)
    console.print(f"  peak joint speed: {100 * fraction[k, j]:.1f} % of its limit "
                  f"(joint {j + 1} {escape(joints[j])}: {abs(desired.qd_dot[k, j]):.3f} of {robot.v_max[j]:.2f} rad/s "
                  f"at t = {t[k]:.3f} s)")
    room = np.minimum(desired.q_d - robot.q_min, robot.q_max - desired.q_d)
    k, j = np.unravel_index(int(np.argmin(room)), room.shape)
    side = "lower" if desired.q_d[k, j] - robot.q_min[j] <= robot.q_max[j] - desired.q_d[k, j] else "upper"
    console.print(f"  closest approach to a joint limit: {room[k, j]:.3f} rad (joint {j + 1} {escape(joints[j])} at "
                  f"{desired.q_d[k, j]:.3f} rad, {side} limit, at t = {t[k]:.3f} s; margin "
                  f"{robot.spec.limit_margin:g} rad)")


def _print_excitation(console: Console, robot: Robot, desired: DesiredTrajectory, parameters: str) -> None:
    """docs/design.md §8: scaled W, information per parameter once the others are estimated, weak combinations,
    and the linearized adaptation's time constants with the robot's default Γ and gains."""
    from darc_cli.identification import UNEXCITED, default_bounds, excitation, excitation_groups, robot_prediction

    lo, hi, _, _ = default_bounds(robot, parameters)
    ex = excitation(desired, hi - lo)
    pred = robot_prediction(robot, desired)
    console.print(f"excitation of θ = {escape(parameters)} ({len(ex.names)} parameters), "
                  "W = ∫ Y_dᵀ Y_d dt over the path, each parameter scaled by its bound width:")
    console.print(f"  λ_min(W) = {ex.sigma_min:.3e}, λ_max(W) = {ex.eigenvalues[0]:.3e}, "
                  f"condition number = {ex.condition:.3e}")
    table = Table(title="per parameter (information once the others are estimated too: 1/[W⁻¹]ᵢᵢ)")
    for col in ("parameter", "vs best [%]", "kept vs alone [%]", "time constant [s]"):
        table.add_column(col, justify="left" if col == "parameter" else "right")
    for i, name in enumerate(ex.names):
        tau = pred.time_constants[i]
        table.add_row(escape(name), f"{100 * ex.relative[i]:.3g}", f"{100 * ex.ratio[i]:.3g}",
                      "never" if not np.isfinite(tau) else f"{tau:.3g}")
    console.print(table)
    console.print("  vs best: its information against the best-excited parameter's; kept vs alone: the share left "
                  "once the others are estimated (low = a combination of others); time constant: the linearized "
                  "adaptation θ̃̇ = −Γ Y_dᵀ K_eff⁻¹ Y_d θ̃ with the default Γ, projected on the parameter")
    if ex.poorly_excited:
        console.print(f"  poorly excited ({len(ex.poorly_excited)}): {escape(', '.join(ex.poorly_excited))}")
        unexcited = excitation_groups(ex)["not excited"]
        if unexcited:  # the same groups as a run's summary (darc simulate)
            console.print(f"  of which not excited at all ({len(unexcited)}): {escape(', '.join(unexcited))}")
    else:
        console.print("  poorly excited: none")
    if ex.correlated:
        console.print(f"  correlated with others ({len(ex.correlated)}): {escape(', '.join(ex.correlated))}")
    for combo in ex.combinations[:6]:
        what = "not excited at all" if combo.relative <= UNEXCITED else "barely excited"
        console.print(f"  {what}: {escape(combo.text)} (scaled; {combo.relative:.1e} of the strongest direction)")
    if len(ex.combinations) > 6:
        console.print(f"  … and {len(ex.combinations) - 6} more weak combinations")
    if any(c.relative <= UNEXCITED for c in ex.combinations):
        console.print("  [yellow]not persistently exciting[/]: some combinations of θ are not excited at all and "
                      "cannot converge on this path (`darc trajectories design` makes an exciting one)")
    elif not ex.persistently_exciting:
        console.print("  [yellow]weakly exciting[/]: the parameters and combinations above converge slowly, if at "
                      "all, on this path")
    else:
        console.print("  [green]persistently exciting[/]: every parameter and combination is excited, "
                      "the estimates can converge")
