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
    "JsonOpt",
    "SalvageOpt",
    "UrdfOpt",
    "command_group",
    "console",
    "err_console",
    "no_display",
    "print_json",
    "print_metrics",
    "quiet_rerun",
    "rerun_write",
    "summary_view",
    "summary_width",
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
JsonOpt = Annotated[bool, typer.Option(
    "--json", help="Print the run's summary as JSON on stdout (progress and notes go to stderr).")]
ControllerOpt = Annotated[
    str | None, typer.Option("--controller", "-c", help="A controller of `darc controllers` (default darc), "
                                                        "'module:Class' or 'path/law.py:Class'.")
]


#: the summary of a run is drawn at most this wide (a wider terminal gets it at this width, a narrower one wrapped)
SUMMARY_WIDTH = 100


def summary_width() -> int:
    """``COLUMNS`` (or the terminal's width), at most :data:`SUMMARY_WIDTH`; piped output gets the maximum."""
    cols = os.environ.get("COLUMNS", "")
    if cols.isdigit() and int(cols) > 0:
        return min(SUMMARY_WIDTH, int(cols))
    return min(SUMMARY_WIDTH, console.width)


def summary_view(summary: dict[str, Any], folder: Any, excitation: Any = None, ranges: Any = None) -> dict[str, Any]:
    """What ``darc simulate`` and ``darc replay`` report of a run, as plain data (``--json`` prints it): the
    status in words, the metrics, and an adapting controller's estimates by what the reference excites
    (``ranges``: their errors on the prior-range scale, :meth:`darc_cli.run_summary.PriorRangeErrors.rows`)."""
    from darc_cli.run_summary import parameter_section, status_sentence

    m = summary.get("metrics") or {}
    view: dict[str, Any] = {key: summary.get(key) for key in ("run_id", "robot", "controller", "trajectory",
                                                              "scenario", "status", "stop_reason", "steps")}
    view["run_id"] = view["run_id"] or getattr(folder, "name", None)
    view |= {"status_line": status_sentence(summary), "loop_time_s": summary.get("loop_time_s"), "metrics": m,
             "parameters": parameter_section(m, excitation, ranges) if m else None, "run_folder": str(folder)}
    return view


def print_json(view: dict[str, Any]) -> None:
    """``view`` as JSON on stdout, nothing else there (a NaN or ∞ metric becomes null: strict JSON)."""
    import json

    sys.stdout.write(json.dumps(_finite(view), ensure_ascii=False, indent=2) + "\n")
    sys.stdout.flush()


def _finite(x: Any) -> Any:
    if isinstance(x, float):
        return x if x == x and abs(x) != float("inf") else None
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_finite(v) for v in x]
    return x


def print_metrics(summary: dict[str, Any], folder: Any, excitation: Any = None, ranges: Any = None) -> dict[str, Any]:
    """The run's summary, at most :data:`SUMMARY_WIDTH` columns wide (docs/design.md §8): the status in words,
    the tracking metrics, the estimates grouped by what the reference excites (``excitation``, the
    identifiability diagnostic of the run's reference; ``ranges``, the errors on the prior-range scale) and the
    claim the run supports. Returns the data."""
    view = summary_view(summary, folder, excitation, ranges)
    width = summary_width()
    ok = view["status"] == "complete" and view["stop_reason"] == "completed"
    console.print(f"[{'green' if ok else 'yellow'}]{escape(view['status_line'])}[/]", width=width)
    m = view["metrics"]
    if m:
        title = " · ".join(str(view.get(k) or "?") for k in ("robot", "controller", "trajectory", "scenario"))
        table = Table(title=escape(title), title_justify="left")
        table.add_column("metric")
        table.add_column("value", justify="right")
        for name, value in _metric_rows(m, view.get("loop_time_s")):
            table.add_row(escape(name), escape(value))
        console.print(table, width=width)
    section = view["parameters"]
    if section:
        for group in section["groups"]:
            console.print(_group_table(group, section["scale"]), width=width)
        console.print(f"[bold]claim:[/] {escape(section['claim'])}", width=width)
    # a path is never broken across lines (scripts and copy-paste take it whole): the terminal wraps it
    console.print(f"run folder: {escape(view['run_folder'])}", soft_wrap=True)
    return view


def _metric_rows(m: dict[str, Any], loop_time: Any) -> list[tuple[str, str]]:
    rows = [
        ("position error RMS [mm]", f"{m['position_rms_mm']:.4f}"),
        ("position error RMS x, y, z [mm]", ", ".join(f"{x:.4f}" for x in m["position_rms_axis_mm"])),
        ("position error max [mm]", f"{m['position_max_mm']:.4f}"),
        ("position error final [mm]", f"{m['position_final_mm']:.4f}"),
        ("orientation error RMS [mrad]", f"{m['rotation_rms_mrad']:.4f}"),
        ("orientation error max [mrad]", f"{m['rotation_max_mrad']:.4f}"),
        ("torque RMS [N·m]", f"{m['torque_rms']:.3f}"),
        ("time saturated [%]", f"{100 * m['saturation_fraction']:.2f}"),
    ]
    if isinstance(loop_time, int | float):
        rows.append(("control loop wall time [s]", f"{loop_time:.2f}"))
    return rows


def _group_table(group: dict[str, Any], scale: str) -> Table:
    """One excitation group's estimates: how excited, the error at the end (a share of ``scale``, in its unit,
    and of |θᵢ| when the scale is the prior range), when each tolerance of ``scale`` was reached."""
    from darc_cli.run_summary import TOLERANCES

    rows = group["parameters"]
    of_range = scale == "the prior range"
    table = Table(title=escape(f"{group['group']} ({len(rows)}): {group['meaning']}"), title_justify="left")
    # two-line headers: the cells, not the headers, set the widths (≤ 100 columns with the longest unit)
    table.add_column("parameter", no_wrap=True)
    table.add_column(escape("vs best\n[%]"), justify="right")
    table.add_column(escape("error at the end\n" + ("(of range)" if of_range else "(of |θ|)")), justify="right")
    table.add_column(escape(f"within {' / '.join(map(str, TOLERANCES))} %\nfrom t [s]"), justify="right")
    if of_range:
        table.add_column(escape("of |θ|\n[%]"), justify="right")
    for r in rows:
        excited = "?" if r["excitation"] is None else f"{100 * r['excitation']:.3g}"
        cells = [escape(r["name"]), excited, escape(_error_text(r["error_of_scale"], r)), " / ".join(
            "–" if r[f"settle_{tol}pct_s"] is None else f"{r[f'settle_{tol}pct_s']:.3g}" for tol in TOLERANCES)]
        if of_range:
            cells.append(_share(r["error_relative"]) or "–")
        table.add_row(*cells)
    return table


def _share(x: Any) -> str:
    return "" if x is None or x != x or x == float("inf") else f"{100 * x:.3g}"


def _error_text(share: Any, r: dict[str, Any]) -> str:
    """``0.62 % (0.0185 kg)``: the error as a share of the summary's scale, and in its unit."""
    absolute = "" if r["error"] is None else f"{r['error']:.3g} {r['unit']}".strip()
    pct = _share(share)
    if not pct:
        return absolute
    return f"{pct} % ({absolute})" if absolute else f"{pct} %"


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
