"""``darc tune [run] SPEC | check | report``: thin wiring over :mod:`darc_cli.tuning` (docs/tuning.md)."""

from __future__ import annotations

import os
import shlex
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import typer

from darc_cli import stops
from darc_cli.cli.common import DarcGroup, command_group, console, err_console, user_errors
from darc_cli.errors import DarcError

__all__ = ["tune_app"]



class _RunByDefault(DarcGroup):
    """``darc tune SPEC.toml …`` is ``darc tune run SPEC.toml …``: a first word that names no command but a
    ``.toml`` file or an option of ``run`` is a spec run; any other word stays a command (a typo: "no such
    command")."""

    def parse_args(self, ctx: Any, args: list[str]) -> list[str]:
        first = args[0] if args else ""
        if first and first not in self.commands and first not in ctx.help_option_names and (
                first.startswith("-") or first.endswith(".toml") or Path(first).is_file()):
            args = ["run", *args]
        return super().parse_args(ctx, args)


tune_app = command_group(
    "Tuning: every controller's gains tuned under one budget (Optuna), then evaluated on held-out cells. "
    "`darc tune SPEC.toml` is `darc tune run SPEC.toml`.",
    no_args_is_help=True, cls=_RunByDefault)


def _best(best: dict[str, float]) -> str:
    return ", ".join(f"{name} {value:.3g}" for name, value in best.items()) or "–"


def _need_optuna() -> None:
    try:
        import optuna  # noqa: F401
    except ImportError:
        raise DarcError("darc tune needs Optuna", 'pip install -e ".[tune]" (or pip install "optuna>=4,<5")') from None


def _pool(backend: str, workers: int | None, address: str | None) -> Any:
    from darc_cli.tuning.pool import TrialPool

    if workers is not None and backend == "inline":
        raise DarcError("--workers is for the process and ray backends; --backend inline runs one run at a time "
                        "in this process", "drop --workers, or use --backend process")
    n_workers = workers if workers is not None else (1 if backend == "inline" else os.cpu_count() or 1)
    return TrialPool(backend, n_workers, address)


@contextmanager
def _bar(title: str, quiet: bool) -> Iterator[Callable[[Any], None]]:
    """A progress bar (trials done, best so far, time left); yields the callback that updates it."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn(f"[bold]{title}"), BarColumn(), MofNCompleteColumn(),
               TextColumn("best {task.fields[best]}"), TimeRemainingColumn())
    with Progress(*columns, console=err_console, disable=quiet, transient=True) as bar:
        task = bar.add_task(title, total=None, best="–")

        def progress(p: Any) -> None:
            bar.update(task, completed=p.done, total=p.total, best=_best(p.best))

        yield progress


@tune_app.command("run")
@user_errors
def run_cmd(
    file: Annotated[str, typer.Argument(help="Tuning spec (tuning/*.toml).")],
    workers: Annotated[int | None, typer.Option("--workers", "-w", help="Runs at once (default: CPU count).")] = None,
    backend: Annotated[str, typer.Option(help="process | ray | inline (this process).")] = "process",
    address: Annotated[str | None, typer.Option(help="Ray cluster address (ray start --head prints it).")] = None,
    resume: Annotated[bool, typer.Option("--resume", help="Continue the studies in the tune folder.")] = False,
    out: Annotated[str | None, typer.Option("--out", help="Tune folder (default logs/tuning/<name>-<hash>).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Tune every controller × robot of the spec, then write trials.parquet, the gain fragments and the report."""
    from darc_cli.tuning.spec import load_tune_spec
    from darc_cli.tuning.study import run_tuning, tune_folder

    _need_optuna()
    pool = _pool(backend, workers, address)  # a wrong backend, worker count or address fails first
    spec = load_tune_spec(file)
    folder = tune_folder(spec, out)
    if (folder / "study.db").exists() and not resume:
        raise DarcError(f"{folder} holds a study already", "pass --resume to continue it, or --out another folder")
    with _bar(spec.name, quiet) as progress:
        try:
            with pool:
                result = run_tuning(spec, folder, pool, resume=resume, on_progress=progress)
                written = finish(folder, spec, pool)
        except KeyboardInterrupt as stop:  # Ctrl-C, SIGTERM, SIGHUP
            if not folder.exists():
                raise
            err_console.print(f"{stops.stopped_how(getattr(stop, 'signum', None))}: the finished trials are kept "
                              f"in {folder / 'study.db'}; `darc tune run {shlex.quote(file)} --resume"
                              f"{' --out ' + shlex.quote(out) if out else ''}` continues", highlight=False)
            raise typer.Exit(stops.exit_code(stop)) from None
    console.print(f"{result.trials} trials told in {result.seconds:.0f} s → {folder / 'trials.parquet'}",
                  highlight=False)
    for path in written:
        console.print(f"wrote {path}", highlight=False)


def finish(folder: Path, spec: Any, pool: Any) -> list[Path]:
    """trials.parquet, the fragments, the holdout evaluation and the report of a tuned folder."""
    from darc_cli.tuning.holdout import run_holdout
    from darc_cli.tuning.outputs import trial_rows, write_fragments, write_trials
    from darc_cli.tuning.report import write_report
    from darc_cli.tuning.study import open_storage, storage_errors

    with storage_errors(folder):
        rows = trial_rows(open_storage(folder))
    write_trials(rows, folder / "trials.parquet")
    written = write_fragments(rows, folder, spec.name)
    if spec.holdout:
        run_holdout(spec, rows, folder, pool)
    return [*written, *write_report(folder)]


@tune_app.command("check")
@user_errors
def check_cmd(
    folder: Annotated[str, typer.Argument(help="Tune folder darc tune run wrote (logs/tuning/<name>-<hash>).")],
    factor: Annotated[int, typer.Option("--factor", min=1, max=100,
                                        help="Random trials per study: this × the study's trials.")] = 4,
    workers: Annotated[int | None, typer.Option("--workers", "-w", help="Runs at once (default: CPU count).")] = None,
    backend: Annotated[str, typer.Option(help="process | ray | inline (this process).")] = "process",
    address: Annotated[str | None, typer.Option(help="Ray cluster address (ray start --head prints it).")] = None,
    study: Annotated[list[str] | None, typer.Option("--study", help="Only this study (pd@ur5; repeatable).")] = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
) -> None:
    """Random-search every study (FACTOR × its trials, same space and budget) and say whether the tuned value holds.

    Exit 1 when a random search beats a tuned value by more than 5 %; the report gets a "Search check" section.
    """
    from darc_cli.tuning.check import TOLERANCE, read_folder, run_check
    from darc_cli.tuning.report import write_report

    _need_optuna()
    path = Path(folder)
    read_folder(path)  # a folder that is none fails before any worker starts
    pool = _pool(backend, workers, address)
    with _bar(f"{path.name} random", quiet) as progress:
        try:
            with pool:
                result = run_check(path, pool, factor=factor, only=study, on_progress=progress)
        except KeyboardInterrupt as stop:
            err_console.print(f"{stops.stopped_how(getattr(stop, 'signum', None))}: the finished random trials are "
                              f"kept in {path / 'study.db'}; `darc tune check {shlex.quote(folder)}` continues",
                              highlight=False)
            raise typer.Exit(stops.exit_code(stop)) from None
    beaten = []
    for study, r in result["studies"].items():
        ratio = f"{r['ratio']:.3f}" if r["ratio"] is not None else "–"
        console.print(f"{study}: tuned {_num(r['tuned_best'])} ({r['tuned_trials']} trials), random "
                      f"{_num(r['random_best'])} ({r['random_trials']} trials), random / tuned {ratio}: "
                      f"{'ok' if r['within'] else 'BEATEN'}", highlight=False)
        if not r["within"]:
            beaten.append(study)
    if (path / "trials.parquet").is_file():
        for written in write_report(path):
            console.print(f"wrote {written}", highlight=False)
    if beaten:
        err_console.print(f"darc: random search beats the tuned value by more than {TOLERANCE:.0%} in "
                          f"{', '.join(beaten)}", highlight=False)
        raise typer.Exit(1)


def _num(value: float | None) -> str:
    return f"{value:.4g} mm" if value is not None else "no feasible trial"


@tune_app.command("report")
@user_errors
def report_cmd(
    folder: Annotated[str, typer.Argument(help="Tune folder (logs/tuning/<name>-<hash>).")],
) -> None:
    """Write report.md and report.html of a tune folder again (history, best gains, binding term, holdout)."""
    from darc_cli.tuning.report import write_report

    path = Path(folder)
    if not (path / "trials.parquet").is_file():
        raise DarcError(f"{folder} is not a tune folder (no trials.parquet)", "give the folder darc tune run wrote")
    for written in write_report(path):
        console.print(f"wrote {written}", highlight=False)
