"""A batch of tasks on the campaign executors' workers, its rows in task order (docs/tuning.md §4).

A study runs batch after batch; the process backend's workers live across batches here (spawning
and importing Pinocchio again per batch would cost seconds each time), so a batch is only the
runs. Rows come back in the order of the tasks, whatever order they finished in: what a study is
told never depends on the schedule. A row already run (the same config key) is not run again.
"""

from __future__ import annotations

import multiprocessing as mp
from collections import deque
from multiprocessing.connection import wait
from types import TracebackType
from typing import Any

from darc_cli.campaigns.executors import WorkerProcess, death_row, make_executor
from darc_cli.campaigns.worker import Task, is_environment, run_task

__all__ = ["TrialPool"]


class TrialPool:
    """``run(tasks) → rows`` on ``workers`` of ``backend`` (inline, process, ray); a context manager."""

    def __init__(self, backend: str, workers: int, address: str | None = None) -> None:
        self.executor = make_executor(backend, workers, address)  # refuses a bad backend, count or address
        self.backend, self.workers = backend, workers
        self.cache: dict[str, dict[str, Any]] = {}
        self.procs: list[WorkerProcess] = []  # the live process workers (and the task each runs), for observers
        self._ray_started = False

    def __enter__(self) -> TrialPool:
        if self.backend == "ray":
            self._ray_started = self.executor.start()  # type: ignore[attr-defined]
            self.executor.keep_actors = True  # type: ignore[attr-defined]  # importing Pinocchio once, not per batch
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 tb: TracebackType | None) -> None:
        for proc in self.procs:
            proc.stop(force=kind is not None)
        self.procs = []
        if self.backend == "ray":
            self.executor.close()  # type: ignore[attr-defined]
        if self._ray_started:
            self.executor.ray.shutdown()  # type: ignore[attr-defined]

    def run(self, tasks: list[Task]) -> list[dict[str, Any]]:
        """The rows of ``tasks``, in their order (each distinct config run once, ever, in this pool)."""
        todo = list({t.key: t for t in tasks if t.key not in self.cache}.values())
        now: dict[str, dict[str, Any]] = {}
        if todo:
            rows = self._process(todo) if self.backend == "process" else (
                [run_task(t) for t in todo] if self.backend == "inline" else list(self.executor.rows(todo)))
            for row in rows:
                now[row["key"]] = row
                if not is_environment(row):  # a lost worker is not the run's result: run it again if asked
                    self.cache[row["key"]] = row
        return [self.cache.get(t.key) or now[t.key] for t in tasks]

    def _process(self, tasks: list[Task]) -> list[dict[str, Any]]:
        ctx = mp.get_context("spawn")
        todo = deque(tasks)
        for proc in [p for p in self.procs if not p.process.is_alive()]:  # died between batches (killed while idle)
            proc.stop(force=True)
            self.procs.remove(proc)
        while len(self.procs) < min(self.workers, len(todo)):
            self.procs.append(WorkerProcess(ctx))
        rows: list[dict[str, Any]] = []
        for proc in self.procs:
            if todo:
                _give(proc, todo.popleft())
        while any(p.task is not None for p in self.procs):
            busy = [p for p in self.procs if p.task is not None]
            ready = wait([p.conn for p in busy] + [p.process.sentinel for p in busy])
            for proc in busy:
                if proc.conn not in ready and proc.process.sentinel not in ready:
                    continue
                task, proc.task = proc.task, None
                assert task is not None
                try:
                    row = proc.conn.recv() if proc.conn in ready else None
                except (EOFError, OSError):
                    row = None
                if row is None:  # the worker is gone: its run is a failed row, a new worker replaces it
                    proc.process.join()
                    rows.append(death_row(task, proc.process.exitcode, f"pid {proc.process.pid}"))
                    proc.stop(force=True)
                    self.procs.remove(proc)
                    proc = WorkerProcess(ctx)
                    self.procs.append(proc)
                else:
                    rows.append(row)
                if todo:
                    _give(proc, todo.popleft())
        return rows


def _give(proc: WorkerProcess, task: Task) -> None:
    """Hand ``task`` to ``proc``; a worker that died meanwhile is noticed by the wait (its sentinel), not here."""
    try:
        proc.give(task)
    except OSError:  # its pipe is closed: the task stays assigned, and the worker's death becomes its row
        pass
