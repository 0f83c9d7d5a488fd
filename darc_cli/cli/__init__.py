"""The ``darc`` command line: the Typer ``app`` wiring every command group, and ``main``.

Commands are thin: parse, call the library, print. Each group lives in its own module
(:mod:`~darc_cli.cli.simulate`, :mod:`~darc_cli.cli.runs`, :mod:`~darc_cli.cli.robots`,
:mod:`~darc_cli.cli.controllers`, :mod:`~darc_cli.cli.trajectories`, :mod:`~darc_cli.cli.identify`,
:mod:`~darc_cli.cli.campaign`, :mod:`~darc_cli.cli.tune`)
on top of :mod:`~darc_cli.cli.common`; only this module imports them all.
"""

from __future__ import annotations

import signal
import sys
import warnings
from typing import Annotated

import typer

from darc_cli import stops
from darc_cli.cli import runs, simulate
from darc_cli.cli.campaign import campaign_app
from darc_cli.cli.common import DarcGroup, console, err_console
from darc_cli.cli.controllers import controllers_app
from darc_cli.cli.identify import identify_command
from darc_cli.cli.robots import robots_app
from darc_cli.cli.trajectories import trajectories_app
from darc_cli.cli.tune import tune_app
from darc_cli.version import __version__

__all__ = ["app", "main"]

app = typer.Typer(
    cls=DarcGroup,
    name="darc",
    help="Task-space tracking experiments for 6-DOF robots: PD, nonlinear and direct adaptive robust control.",
    no_args_is_help=True,
    rich_markup_mode="rich",
    pretty_exceptions_enable=False,
    add_completion=False,
)
# registration order is the order of `darc --help`
app.command("identify")(identify_command)
app.command("simulate")(simulate.simulate)
app.command("runs")(runs.runs_cmd)
app.command("compare")(runs.compare)
app.command("replay")(runs.replay)
app.command("export")(runs.export)
app.add_typer(robots_app, name="robots")
app.add_typer(controllers_app, name="controllers")
app.add_typer(trajectories_app, name="trajectories")
app.add_typer(campaign_app, name="campaign")
app.add_typer(tune_app, name="tune")


def _print_version(value: bool) -> None:
    if value:
        from darc_cli.native import status  # only for --version: `darc --help` need not load it

        console.print(f"darc {__version__}\n{status()}", highlight=False)
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_print_version, is_eager=True,
                                          help="Print darc's version and whether the native plant step is available.")]
    = False,
) -> None:
    """Task-space tracking experiments for 6-DOF robots: PD, nonlinear and direct adaptive robust control."""


def _one_line_warning(message: Warning | str, category: type[Warning], filename: str, lineno: int,
                      line: str | None = None) -> str:
    return f"warning: {message}\n"


def main() -> None:
    """Entry point: SIGTERM and SIGHUP stop like Ctrl-C (a run is finalized), exit 128 + the signal number."""
    from darc_cli.terminal import ascii_fallback  # only when run as `darc`: importing the app need not load it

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
