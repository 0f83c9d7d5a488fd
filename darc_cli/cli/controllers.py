"""``darc controllers`` and ``darc controllers show``: the control laws this environment has and their parameters.

A built-in's parameters are the ``[controller]`` gains it reads (defaults from the robot's TOML);
a plugin's are the fields of its ``Params`` model (``[controller.params]``, defaults from its
``defaults(robot)``).
"""

from __future__ import annotations

import inspect
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from darc_cli.cli.common import command_group, console, user_errors

if TYPE_CHECKING:
    from pydantic.fields import FieldInfo

    from darc_cli.control.registry import LawInfo

# the registry imports every law (Pinocchio, NumPy): it is imported inside the commands, so
# `darc --help` starts without it.

__all__ = ["controllers_app"]

controllers_app = command_group(
    "The control laws: darc's built-ins and installed plugins, and each one's parameters.",
    invoke_without_command=True)

#: pydantic's bound constraints (annotated_types), as a table shows them
_BOUNDS = (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤"))


def _about(law: type) -> str:
    """The first paragraph of the law's own docstring, on one line (a base class's is not its own)."""
    doc = inspect.cleandoc(vars(law).get("__doc__") or "")
    first = " ".join(doc.split("\n\n", 1)[0].split()).replace("``", "")
    return first[:-2] + "." if first.endswith("::") else first  # reST's "a literal block follows"


def _bounds(field: FieldInfo) -> str:
    return ", ".join(f"{sign} {getattr(m, attr):g}" for m in field.metadata for attr, sign in _BOUNDS
                     if getattr(m, attr, None) is not None)


def _value(value: Any) -> str:
    if isinstance(value, tuple | list):
        return "(" + ", ".join(_value(v) for v in value) + ")"
    return f"{value:g}" if isinstance(value, float) else str(value)


@controllers_app.callback()
@user_errors
def controllers(
    ctx: typer.Context,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON instead of a table.")] = False,
) -> None:
    """List the controllers: name, origin (built-in or the plugin's distribution), version, summary."""
    if ctx.invoked_subcommand is not None:
        return
    from darc_cli.control.registry import available

    laws = available()
    if as_json:
        import json

        typer.echo(json.dumps([{"name": i.name, "origin": i.origin, "version": i.version,
                                "summary": i.law.summary, "source_sha256": i.source_sha256} for i in laws], indent=2))
        return
    table = Table(title="darc controllers")
    for col in ("name", "origin", "version", "summary"):
        table.add_column(col)
    for info in laws:
        table.add_row(*(escape(str(x)) for x in (info.name, info.origin, info.version, info.law.summary)))
    console.print(table)
    console.print("--controller also takes 'package.module:Class' or 'path/to/law.py:Class' "
                  "(see `darc controllers show NAME`).")


@controllers_app.command("show")
@user_errors
def controllers_show(
    name: Annotated[str, typer.Argument(help="Controller name (see `darc controllers`), 'module:Class' or "
                                             "'path/law.py:Class'.")],
    robot: Annotated[str, typer.Option("--robot", "-r", help="Robot whose defaults to show (see `darc robots`).")]
    = "ur5",
) -> None:
    """What a controller does and its parameters: name, default for the robot, bounds, description (units)."""
    from darc_cli.control.registry import lookup

    info = lookup(name)
    rows = _gain_rows(info, robot) if info.builtin else _param_rows(info, robot)  # before printing: may refuse
    console.print(f"[bold]{escape(info.name)}[/]  ({escape(info.origin)}, {escape(info.version)})")
    if about := _about(info.law) or info.law.summary:
        console.print(escape(about), soft_wrap=True)
    title = "[controller] gains" if info.builtin else "[controller.params]"
    table = Table(title=escape(f"{title} (defaults for {robot})"))
    for col in ("parameter", "default", "bounds", "description"):
        table.add_column(col)
    for row in rows:
        table.add_row(*(escape(c) for c in row))
    if rows:
        console.print(table)
    else:
        console.print(f"{escape(info.name)} has no parameters of its own")


def _gain_rows(info: LawInfo, robot: str) -> list[tuple[str, str, str, str]]:
    """A built-in's gains: described by the ``[controller]`` schema, valued by the robot's resolved config."""
    from darc_cli.config import ControllerConfig, resolve_config

    ctrl = resolve_config(None, {"robot": robot, "controller": {"kind": info.name}})[0].controller
    fields = ControllerConfig.model_fields
    return [(gain, _value(getattr(ctrl, gain)), _bounds(fields[gain]), fields[gain].description or "")
            for gain in info.law.gains]


def _param_rows(info: LawInfo, robot: str) -> list[tuple[str, str, str, str]]:
    """A plugin's ``Params`` fields, valued by its ``defaults(robot)`` over the fields' own defaults."""
    from darc_cli.control.registry import resolve_params
    from darc_cli.robot import load_robot

    values = resolve_params(info, load_robot(robot), {}, source="defaults").model_dump()
    return [(key, _value(values.get(key)), _bounds(field), field.description or "")
            for key, field in info.law.Params.model_fields.items()]
