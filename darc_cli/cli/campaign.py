"""``darc campaign run | report``: thin wiring over :mod:`darc_cli.campaigns` (docs/design.md §7)."""

from __future__ import annotations

import os
import shlex
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from darc_cli.cli.common import command_group, console, err_console, user_errors
from darc_cli.errors import DarcError
from darc_cli.outputs import container_of, distinct, nonempty, output_file, output_folder, real_path

# darc's library modules (Pinocchio, the readers and recorders of run folders: 0.3–2 s each to import)
# are imported inside the commands, so `darc --help` starts without them.

__all__ = ["campaign_app"]

campaign_app = command_group(
    "Campaigns: grids and Monte Carlo over runs, in parallel or on Ray, with a paper-style report.",
    no_args_is_help=True)

#: the exit code of a campaign some of whose runs the environment failed (2 is for bad input)
ENVIRONMENT_EXIT = 1


def _minutes(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _dry_run(runs: list[Any], workers: int, folder: Any, show: int = 12) -> None:
    from darc_cli.campaigns.run import estimate_seconds

    fixed = ("controller.kind", "robot", "scenario", "trajectory", "seed")
    axes = [k for k in dict.fromkeys(k for r in runs for k in r.swept) if k not in fixed]
    table = Table(title=f"first {min(show, len(runs))} of {len(runs)} runs")
    for col in ("#", "key", "robot", "controller", "scenario", "trajectory", "seed", "duration [s]", *axes):
        table.add_column(escape(col), justify="right" if col in ("#", "seed", "duration [s]") else "left")
    for run in runs[:show]:
        values = [run.swept.get(k, "") for k in axes]
        table.add_row(str(run.index), run.key, run.robot, run.controller, run.scenario, run.trajectory,
                      str(run.seed), f"{run.duration:g}",
                      *(escape(f"{v:.4g}" if isinstance(v, float) else str(v)) for v in values))
    console.print(table)
    sim = sum(r.duration for r in runs)
    console.print(f"{len(runs)} runs, {sim:.0f} s simulated; estimated ≈ {_minutes(estimate_seconds(runs, workers))} "
                  f"on {workers} worker(s) (a rough per-step cost; measure with benchmarks/campaign.py)")
    console.print(f"campaign folder: {folder}")


@campaign_app.command("run")
@user_errors
def run_cmd(
    file: Annotated[str, typer.Argument(help="Campaign spec (campaigns/*.toml).")],
    workers: Annotated[int | None, typer.Option("--workers", "-w", help="Runs at once (default: CPU count).")] = None,
    backend: Annotated[str, typer.Option(help="process | ray | inline (this process).")] = "process",
    address: Annotated[str | None, typer.Option(help="Ray cluster address (ray start --head prints it).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Run only the runs missing from the folder.")] = False,
    out: Annotated[str | None, typer.Option("--out", help="Campaign folder (default logs/campaigns/<id>).")] = None,
    record: Annotated[str, typer.Option(
        help="none | summary (+ the median run per cell and controller recorded) | mcap (every run) | all (+ rrd)."
    )] = "summary",
    yes: Annotated[bool, typer.Option("--yes", help="Run a campaign above 5,000 runs.")] = False,
    dry_run: Annotated[bool, typer.Option("--dry-run", help="Print the run count, first runs and time.")] = False,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Run every run of a campaign and gather runs.parquet (Ctrl-C stops cleanly; --resume finishes)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from darc_cli.campaigns.executors import make_executor
    from darc_cli.campaigns.expand import check_size, expand
    from darc_cli.campaigns.run import RECORD_MODES, campaign_folder, run_campaign
    from darc_cli.campaigns.spec import load_spec

    n_workers = workers if workers is not None else (os.cpu_count() or 1)
    if record not in RECORD_MODES:
        raise DarcError(f"unknown --record '{record}'", f"choose one of: {', '.join(RECORD_MODES)}")
    if workers is not None and backend == "inline":
        raise DarcError("--workers is for the process and ray backends; --backend inline runs one run at a time "
                        "in this process", "drop --workers, or use --backend process")
    make_executor(backend, n_workers, address)  # a wrong backend, worker count or address fails before the spec loads
    if out is not None:
        _campaign_out(out)
    spec = load_spec(file)
    check_size(spec, yes)
    if dry_run:
        runs = expand(spec)
        _dry_run(runs, n_workers, campaign_folder(spec, runs, out))
        return
    command = "darc " + shlex.join(sys.argv[1:]) if sys.argv and "campaign" in sys.argv else (
        f"darc campaign run {shlex.quote(file)} --workers {n_workers} --backend {backend}")
    columns = (TextColumn(f"[bold]{spec.name}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[failed]}"),
               TimeRemainingColumn())
    with Progress(*columns, console=err_console, disable=quiet, transient=True) as bar:
        task = bar.add_task(spec.name, total=None, failed="")

        def progress(done: int, total: int, failed: int, env: int) -> None:
            parts = ([f"[red]{failed} failed[/]"] if failed else []) + ([f"[red]{env} not run[/]"] if env else [])
            bar.update(task, completed=done, total=total, failed=" ".join(parts))

        try:
            result = run_campaign(spec, workers=n_workers, backend=backend, address=address, resume=resume, out=out,
                                  record=record, yes=yes, command=command, on_progress=progress)
        except KeyboardInterrupt:
            err_console.print(f"interrupted: the finished runs are kept; {_resume(file, out)} runs the rest")
            raise
    colour = "green" if result.failed == 0 and result.ok else "yellow"
    env = f", {result.environment} not run: environment errors" if result.environment else ""
    console.print(f"[{colour}]{result.runs} runs[/] ({result.ran} run now, {result.failed} failed{env}) → "
                  f"{result.folder / 'runs.parquet'}", highlight=False)
    console.print(f"report: darc campaign report {result.folder}", highlight=False)
    if not result.ok:  # not a result: the campaign is not done, and a script must not take it for one
        reasons = "; ".join(result.reasons[:3]) + ("; …" if len(result.reasons) > 3 else "")
        line = (f"{result.environment} runs not run: environment errors ({reasons}); fix that (free disk space, "
                f"memory…) and {_resume(file, out)} runs them again")
        err_console.print(f"[bold red]error:[/] {escape(line)}", soft_wrap=True, highlight=False)
        raise typer.Exit(ENVIRONMENT_EXIT)


def _resume(file: str, out: str | None) -> str:
    """The command that finishes this campaign."""
    return f"`darc campaign run {shlex.quote(file)} --resume{' --out ' + shlex.quote(out) if out else ''}`"


def _campaign_out(out: str) -> None:
    """``--out``: a folder for the campaign, not inside a run folder or another campaign's folder; an
    existing campaign folder is its own (``run_campaign`` then wants ``--resume``)."""

    nonempty(out, "--out")
    real = real_path(Path(out).expanduser(), "--out")
    own = (real,) if container_of(real) == ("campaign folder", real) else ()
    output_folder(out, "--out", own=own)


@campaign_app.command("report")
@user_errors
def report_cmd(
    folder: Annotated[str, typer.Argument(help="Campaign folder (logs/campaigns/<id>).")],
    html: Annotated[str | None, typer.Option(help="HTML file (default <folder>/report.html).")] = None,
    markdown: Annotated[str | None, typer.Option(help="Markdown file (default <folder>/report.md).")] = None,
    latex: Annotated[str | None, typer.Option(help="Folder for booktabs LaTeX tables.")] = None,
) -> None:
    """A self-contained HTML page and Markdown: per robot × scenario, controllers, paired ratios, figures."""
    from darc_cli.campaigns.report import write_report

    own = (Path(folder),)  # the report goes into the campaign folder it reads, and nowhere else darc owns
    html_path = output_file(html, "--html", own=own) if html is not None else None
    md_path = output_file(markdown, "--markdown", own=own) if markdown is not None else None
    if md_path is not None:
        output_folder(str(md_path.parent / "figures"), "--markdown's figures folder", own=own)
    if latex is not None:
        output_folder(latex, "--latex", own=own)
    distinct([(flag, p) for flag, p in (("--html", html_path), ("--markdown", md_path)) if p is not None])
    data = write_report(Path(folder), html=html_path, markdown=md_path, latex=latex)
    for path in data["written"]:
        console.print(f"wrote {path}", highlight=False)
