"""``darc runs``, ``compare``, ``replay`` and ``export``: the readers of run folders (docs/design.md §5, §6).

Each command checks its flags and output paths before it reads a run, then calls
:mod:`darc_cli.runs`, :mod:`darc_cli.compare`, :mod:`darc_cli.recorders.rerun` or
:mod:`darc_cli.export` and prints what they return.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from darc_cli.cli.common import (
    JsonOpt,
    SalvageOpt,
    console,
    err_console,
    no_display,
    print_json,
    print_metrics,
    quiet_rerun,
    rerun_write,
    summary_view,
    summary_width,
    user_errors,
)
from darc_cli.errors import DarcError
from darc_cli.outputs import distinct, nonempty, output_file, output_folder

if TYPE_CHECKING:
    from darc_cli.compare import Comparison

# darc's library modules (Pinocchio, the readers and recorders of run folders: 0.3–2 s each to import)
# are imported inside the commands, so `darc --help` starts without them.

__all__ = ["SPAWN_GRACE_S", "WEB_PORT", "compare", "export", "replay", "runs_cmd"]

#: How long a spawned viewer must stay up to count as started (s).
SPAWN_GRACE_S = 3.0
#: ``replay --serve``'s web viewer port unless ``--port`` says otherwise.
WEB_PORT = 9090


def _free_port(port: int) -> None:
    """``--port`` for the web viewer: in range, and free on localhost right now."""
    import socket  # here, not at the top: ~10 ms that `darc --help` need not pay

    if not 1 <= port <= 65535:
        raise DarcError(f"--port must be 1–65535 (got {port})", "pass a free TCP port, e.g. --port 9090")
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        try:
            sock.bind(("127.0.0.1", port))
        except OSError as err:
            raise DarcError(f"--port {port} cannot be used on 127.0.0.1: {err.strerror or err}",
                            "pass another --port") from None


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
    from darc_cli.runs import STATUSES, list_runs

    if controller is not None and not controller.strip():  # any name: a plugin's runs are listed by its name
        raise DarcError("empty controller name (--controller '')", "give a controller's name, e.g. darc or pid")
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
    import json  # here, not at the top: ~7 ms that `darc --help` need not pay

    from darc_cli.compare import (
        check_verdict,
        compare_runs,
        comparison_json,
        load_run,
        plot_runs,
        salvage_used,
        settings,
    )
    from darc_cli.runs import find_run

    if len(runs) < 2:
        raise DarcError("compare needs at least two runs", "name two or more run ids (see `darc runs`)")
    is_check, abstol, reltol = settings(check, exact, abstol, reltol, timetol)
    nonempty(root, "--root")
    own = tuple(find_run(r, Path(root) if root is not None else None) for r in runs)  # the runs compared
    plot_path, rrd_path = (output_file(plot, "--plot", own=own) if plot is not None else None), (
        output_file(rrd, "--rrd", own=own) if rrd is not None else None)
    distinct([(flag, p) for flag, p in (("--plot", plot_path), ("--rrd", rrd_path)) if p is not None])
    loaded = [load_run(r, Path(root) if root is not None else None, salvage=salvage) for r in runs]
    salvage_used(salvage, loaded)
    comp = compare_runs(loaded, abstol=abstol, reltol=reltol, timetol=timetol)
    if plot_path:
        plot_runs(loaded, plot_path)
    if rrd_path:
        quiet_rerun()
        from darc_cli.recorders.rerun_scene import write_comparison_rrd

        rerun_write(lambda: write_comparison_rrd([(r.run_id, r.data) for r in loaded], rrd_path), rrd_path)
    code = 1 if is_check and not comp.ok else 0
    if as_json:
        typer.echo(json.dumps(comparison_json(comp, check=is_check, abstol=abstol, reltol=reltol), indent=2,
                              default=float))
        raise typer.Exit(code)
    _print_comparison(comp, exact=exact, abstol=abstol, reltol=reltol)
    if plot_path:
        console.print(f"figure: {escape(str(plot_path))}", soft_wrap=True)
    if rrd_path:
        console.print(f"recording: {escape(str(rrd_path))}", soft_wrap=True)
    if is_check:
        console.print(f"check: {'[green]pass[/]' if comp.ok else '[red]fail[/]'} ({check_verdict(comp)})")
    raise typer.Exit(code)


def _print_comparison(comp: Comparison, *, exact: bool, abstol: float, reltol: float) -> None:
    """The warnings, the runs, the metrics and config-diff tables and each signal report's lines."""
    from darc_cli.compare import metric_rows

    for w in comp.warnings:
        err_console.print(f"[yellow]warning:[/] {escape(w)}", soft_wrap=True)
    for i, r in enumerate(comp.runs, 1):
        console.print(f"[{i}] {escape(r.run_id)}  ({escape(str(r.folder))})", soft_wrap=True)
    for diff in comp.plugin_code:  # the config diff has the hashes; this says what they mean
        console.print(f"[yellow]note:[/] {escape(diff['message'])}", soft_wrap=True)
    table = Table(title="metrics (delta and ratio to run [1])")
    table.add_column("metric")
    table.add_column("unit")
    for i in range(1, len(comp.runs) + 1):
        table.add_column(f"[{i}]", justify="right")
    for name, unit, cells in metric_rows(comp):
        table.add_row(escape(name), escape(unit), *(escape(c) for c in cells))
    console.print(table)
    if comp.config_diff:
        ctable = Table(title=f"config diff ({len(comp.config_diff)} settings differ)")
        ctable.add_column("setting")
        for i in range(1, len(comp.runs) + 1):
            ctable.add_column(f"[{i}]")
        for key, values in comp.config_diff.items():
            ctable.add_row(escape(key), *(escape("—" if v is None else str(v)) for v in values))
        console.print(ctable)
    else:
        console.print("config diff: the configs are identical")
    tol = "exact" if exact else f"abstol {abstol:g}, reltol {reltol:g}"
    for k, rep in enumerate(comp.reports, 2):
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


@user_errors
def replay(
    run: Annotated[str, typer.Argument(help="Run id, unique id prefix, or folder.")],
    rrd: Annotated[str | None, typer.Option("--rrd", help="Output .rrd (default: RUN/replay.rrd).")] = None,
    spawn: Annotated[bool, typer.Option("--spawn", help="Open it in the Rerun viewer (needs a display).")] = False,
    serve: Annotated[bool, typer.Option("--serve", help="Serve it in the web viewer on localhost.")] = False,
    port: Annotated[int | None, typer.Option(help="Web viewer port with --serve (default 9090).")] = None,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: SalvageOpt = False,
    json_out: JsonOpt = False,
) -> None:
    """Rebuild the Rerun recording of a run from its MCAP alone, print its summary, optionally view it."""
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
        no_display("--spawn")
    quiet_rerun()
    from darc_cli.recorders.rerun import write_rrd

    loaded = load_run(run, Path(root) if root is not None else None, salvage=salvage)
    salvage_used(salvage, [loaded])
    if loaded.note:
        err_console.print(f"[yellow]warning:[/] {escape(loaded.note)}", highlight=False, soft_wrap=True)
    out = out or output_file(str(loaded.folder / "replay.rrd"), "the default --rrd", own=(loaded.folder,))
    rerun_write(lambda: write_rrd(loaded.data, out), out)
    note = salvage_note(loaded)
    if note is not None:  # the stored summary and metrics describe the whole run, not what was recovered
        if json_out:
            print_json({"salvaged": note, "run_folder": str(loaded.folder), "recording": str(out)})
        else:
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
    excitation = _saved_run_excitation(loaded.folder, summary)
    ranges = _saved_run_ranges(loaded.data, summary)
    if json_out:
        print_json(summary_view(summary, loaded.folder, excitation, ranges) | {"recording": str(out)})
    else:
        print_metrics(summary, loaded.folder, excitation, ranges)
        console.print(f"recording: {escape(str(out))}", width=summary_width(), overflow="fold")
    viewer = [sys.executable, "-m", "rerun"]
    says = err_console if json_out else console  # with --json, stdout holds the JSON alone
    if serve:
        says.print(f"serving the web viewer on http://127.0.0.1:{port} (Ctrl-C to stop)")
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


def _saved_run_ranges(data: Any, summary: dict) -> dict | None:
    """A saved run's errors on the prior-range scale, from the θ̂ trace its MCAP holds (every recorded step; a
    decimated recording's settle times are those of the steps kept) and its bounds."""
    if not (summary.get("metrics") or {}).get("parameter_settle_10pct_s") or not data.parameter_names:
        return None
    from darc_cli.run_summary import prior_range_rows

    a = data.arrays
    return prior_range_rows(a["t"], a["theta_hat"], a["theta_true"], data.parameter_names, data.theta_min,
                            data.theta_max)


def _saved_run_excitation(folder: Path, summary: dict) -> object:
    """The identifiability diagnostic of a saved run's reference, from its config.toml and the reference
    cache (None for a run that adapts nothing, or whose reference is not cached or no longer builds)."""
    if not (summary.get("metrics") or {}).get("parameter_settle_10pct_s"):
        return None
    from darc_cli.config import resolve_config
    from darc_cli.reference import reference_stream
    from darc_cli.run_summary import run_excitation

    try:
        cfg, robot = resolve_config(str(folder / "config.toml"))
        stream = reference_stream(robot, cfg.trajectory, cfg.rate, cfg.duration or 0.0, cfg.controller.parameters)
        return run_excitation(cfg, stream)
    except (DarcError, OSError, ValueError):  # the summary is shown without the groups then
        return None


@user_errors
def export(
    run: Annotated[str, typer.Argument(help="Run id, unique id prefix, or folder.")],
    csv: Annotated[str | None, typer.Option("--csv", help="Folder for trace.csv and events.csv.")] = None,
    parquet: Annotated[str | None, typer.Option("--parquet", help="Parquet file to write.")] = None,
    root: Annotated[str | None, typer.Option("--root", help="Folder of run folders (default logs/).")] = None,
    salvage: SalvageOpt = False,
) -> None:
    """Export a run's signals (from its MCAP) as CSV or Parquet, one column per scalar, for pandas/polars."""
    from darc_cli.compare import load_run, salvage_note, salvage_used
    from darc_cli.export import CSV_FILES, export_csv, export_parquet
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
