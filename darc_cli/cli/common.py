"""What every ``darc`` command shares: the consoles, the error handling, the shared options.

A :class:`~darc_cli.errors.DarcError` (bad input) becomes one line on stderr and exit code 2
(:func:`user_errors`); click's usage errors become the same one line (:class:`DarcGroup`).
The command modules import this one; nothing here imports them.
"""

from __future__ import annotations

import contextlib
import functools
import os
import shutil
import sys
from collections.abc import Callable, Iterator
from typing import Annotated, Any, TypeVar

import typer
import typer.core
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from darc_cli import stops
from darc_cli.errors import DarcError

__all__ = [
    "ControllerOpt",
    "DarcGroup",
    "EeOpt",
    "SalvageOpt",
    "UrdfOpt",
    "command_group",
    "console",
    "err_console",
    "no_display",
    "print_metrics",
    "quiet_rerun",
    "rerun_write",
    "usage_errors_as_one_line",
    "user_errors",
]

# Piped output (scripts, CI logs) gets wide tables instead of truncated cells. User text (names, paths,
# values) is data: it is escaped where it meets markup, and no ":x:" becomes an emoji or a path a colour.
_WIDTH = None if sys.stdout.isatty() else 160
console = Console(width=_WIDTH, emoji=False, highlight=False)
err_console = Console(stderr=True, width=None if sys.stderr.isatty() else 400, emoji=False, highlight=False)


@contextlib.contextmanager
def usage_errors_as_one_line() -> Iterator[None]:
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


class DarcGroup(typer.core.TyperGroup):
    """The ``darc`` group: every command and sub-group is parsed inside it, so its usage errors are one line."""

    def make_context(self, *args: Any, **kwargs: Any) -> Any:
        with usage_errors_as_one_line():
            return super().make_context(*args, **kwargs)

    def invoke(self, ctx: Any) -> Any:
        with usage_errors_as_one_line():
            return super().invoke(ctx)


F = TypeVar("F", bound=Callable[..., Any])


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
            err_console.print(str(stop) or "interrupted", highlight=False)
            raise typer.Exit(stops.exit_code(stop)) from None
        except OSError as err:  # an output path that cannot be written, a file that cannot be read, a full disk
            if err.filename:
                line = f"cannot use {err.filename}: {err.strerror or err}; choose another path"
            else:
                line = f"the system refused: {err.strerror or err}; free disk space or memory and retry"
            err_console.print(f"[bold red]error:[/] {escape(line)}", soft_wrap=True)
            raise typer.Exit(DarcError.exit_code) from None
        except Exception as err:  # after a stop signal (an import it cut short fails as ImportError): that stop
            if stops.received is None or isinstance(err, typer.Exit):
                raise
            err_console.print(stops.stopped_how(stops.received), highlight=False)
            raise typer.Exit(128 + stops.received) from None

    return wrapper  # type: ignore[return-value]


def no_display(flag: str) -> None:
    """Refuse ``flag`` (a viewer window) where no viewer can open: Linux without X11 or Wayland."""
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise DarcError(f"{flag}: no viewer could start: there is no display (DISPLAY and WAYLAND_DISPLAY are unset)",
                        "run where a display is, or use `darc replay RUN --serve` and open it in a browser")


UrdfOpt = Annotated[str | None, typer.Option("--urdf", help="Your own URDF instead of a library robot.")]
EeOpt = Annotated[str | None, typer.Option("--ee-frame", help="End-effector frame name (needed with --urdf).")]
SalvageOpt = Annotated[
    bool, typer.Option("--salvage", help="Read a damaged run.mcap up to the damage instead of refusing it.")
]
ControllerOpt = Annotated[
    str | None, typer.Option("--controller", "-c", help="A controller of `darc controllers` (default darc), "
                                                        "'module:Class' or 'path/law.py:Class'.")
]


def print_metrics(summary: dict[str, Any], folder: Any) -> None:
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
    from darc_cli.compare import parameter_unit  # here: darc_cli.compare takes ~1 s to import, `--help` none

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


def rerun_write(write: Callable[[], Any], path: Any) -> None:
    """Run a Rerun file write; the SDK's failure (a full disk, a file-size limit) as one line."""
    try:
        write()
    except RuntimeError as err:  # the Rerun SDK reports its file sink's failures so, and only so
        try:
            free = f"{shutil.disk_usage(path.parent).free / 1e6:.0f} MB free there"
        except OSError:
            free = "free space unknown"
        raise DarcError(f"cannot write the recording {path}: {err} ({free})",
                        "free disk space or choose another path; nothing was written there") from None


def quiet_rerun() -> None:
    """Rerun's file-sink errors come back as one DarcError line: keep its own log lines off stderr."""
    os.environ.setdefault("RUST_LOG", "warn,re_log_encoding=off,re_sdk::recording_stream=off")


def command_group(help: str, **options: Any) -> typer.Typer:
    """A Typer app with darc's settings: rich help text, no pretty tracebacks (errors are one line), no
    shell-completion options."""
    return typer.Typer(help=help, rich_markup_mode="rich", pretty_exceptions_enable=False, add_completion=False,
                       **options)
