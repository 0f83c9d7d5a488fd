"""``darc robots`` and ``darc robots show``: the robot library (``robots/*.toml``) and one robot's model."""

from __future__ import annotations

from typing import Annotated

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from darc_cli.cli.common import EeOpt, UrdfOpt, console, user_errors

# darc's library modules (Pinocchio, the readers and recorders of run folders: 0.3–2 s each to import)
# are imported inside the commands, so `darc --help` starts without them.

__all__ = ["robots_app"]

robots_app = typer.Typer(help="The robot library (robots/*.toml).", invoke_without_command=True)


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
