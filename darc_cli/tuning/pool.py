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
        self._procs: list[WorkerProcess] = []
        self._ray_started = False

    def __enter__(self) -> TrialPool:
        if self.backend == "ray":
            self._ray_started = self.executor.start()  # type: ignore[attr-defined]
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 tb: TracebackType | None) -> None:
        for proc in self._procs:
            proc.stop(force=kind is not None)
        self._procs = []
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
        while len(self._procs) < min(self.workers, len(todo)):
            self._procs.append(WorkerProcess(ctx))
        rows: list[dict[str, Any]] = []
        for proc in self._procs:
            if todo:
                proc.give(todo.popleft())
        while any(p.task is not None for p in self._procs):
            busy = [p for p in self._procs if p.task is not None]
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
                    self._procs.remove(proc)
                    proc = WorkerProcess(ctx)
                    self._procs.append(proc)
                else:
                    rows.append(row)
                if todo:
                    proc.give(todo.popleft())
        return rows
