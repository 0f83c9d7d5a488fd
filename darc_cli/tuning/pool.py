"""Runs on the campaign executors' workers for a study, submitted ahead, collected in task order (docs/tuning.md §4).

A study submits its next batch while the one before still runs (``submit``), then takes one batch's
rows (``collect``): the workers never wait for the parent's asks and tells. The process backend's
workers live across batches (spawning and importing Pinocchio again per batch would cost seconds
each time). Rows come back in the order of the tasks asked for, whatever order they finished in:
what a study is told never depends on the schedule. A row already run (the same config key) is not
run again.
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
    """``submit(tasks)``, ``collect(tasks) → rows`` (``run`` = both) on ``workers`` of ``backend`` (inline,
    process, ray); a context manager. Only the process backend runs ahead of ``collect``."""

    def __init__(self, backend: str, workers: int, address: str | None = None) -> None:
        self.executor = make_executor(backend, workers, address)  # refuses a bad backend, count or address
        self.backend, self.workers = backend, workers
        self.cache: dict[str, dict[str, Any]] = {}
        self.procs: list[WorkerProcess] = []  # the live process workers (and the task each runs), for observers
        self._queue: deque[Task] = deque()  # submitted, not started
        self._pending: set[str] = set()  # keys submitted and not back (queued or running)
        self._lost: dict[str, dict[str, Any]] = {}  # rows of runs whose worker died: not cached, run again if submitted
        self._ctx = mp.get_context("spawn")
        self._ray_started = False

    def __enter__(self) -> TrialPool:
        if self.backend == "process":  # spawned now: they import Pinocchio while the parent resolves the spec
            self.procs = [WorkerProcess(self._ctx) for _ in range(self.workers)]
        if self.backend == "ray":
            self._ray_started = self.executor.start()  # type: ignore[attr-defined]
            self.executor.keep_actors = True  # type: ignore[attr-defined]  # importing Pinocchio once, not per batch
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 tb: TracebackType | None) -> None:
        self._queue.clear()
        self._pending.clear()
        for proc in self.procs:
            proc.stop(force=kind is not None or proc.task is not None)
        self.procs = []
        if self.backend == "ray":
            self.executor.close()  # type: ignore[attr-defined]
        if self._ray_started:
            self.executor.ray.shutdown()  # type: ignore[attr-defined]

    def run(self, tasks: list[Task]) -> list[dict[str, Any]]:
        """The rows of ``tasks``, in their order (each distinct config run once, ever, in this pool)."""
        self.submit(tasks)
        return self.collect(tasks)

    def submit(self, tasks: list[Task]) -> None:
        """Queue the runs of ``tasks`` not cached or pending; process workers start on them at once."""
        for task in tasks:
            if task.key in self.cache or task.key in self._pending:
                continue
            self._lost.pop(task.key, None)
            self._pending.add(task.key)
            self._queue.append(task)
        if self.backend == "process":
            self._feed()

    def collect(self, tasks: list[Task]) -> list[dict[str, Any]]:
        """The rows of ``tasks`` (submitted first if they were not), in their order, once all are back."""
        self.submit(tasks)
        need = {t.key for t in tasks} & self._pending
        if self.backend == "process":
            while need & self._pending:
                self._pump()
        elif need:  # inline and Ray run the queued runs asked for, in submission order
            todo = [t for t in self._queue if t.key in need]
            self._queue = deque(t for t in self._queue if t.key not in need)
            rows = [run_task(t) for t in todo] if self.backend == "inline" else list(self.executor.rows(todo))
            for row in rows:
                self._done(row)
        return [self.cache.get(t.key) or self._lost[t.key] for t in tasks]

    def _done(self, row: dict[str, Any]) -> None:
        self._pending.discard(row["key"])
        if is_environment(row):  # a lost worker is not the run's result: run it again if submitted again
            self._lost[row["key"]] = row
        else:
            self.cache[row["key"]] = row

    def _feed(self) -> None:
        """Replace workers that died idle (killed between runs), start workers up to the count, give out runs."""
        for proc in [p for p in self.procs if p.task is None and not p.process.is_alive()]:
            proc.stop(force=True)
            self.procs.remove(proc)
        busy = sum(p.task is not None for p in self.procs)
        while len(self.procs) < min(self.workers, busy + len(self._queue)):
            self.procs.append(WorkerProcess(self._ctx))
        for proc in self.procs:
            if proc.task is None and self._queue:
                _give(proc, self._queue.popleft())

    def _pump(self) -> None:
        """Wait for at least one running task to end; take its row (or its worker's death) and feed the workers."""
        busy = [p for p in self.procs if p.task is not None]
        assert busy, "collect() waits for runs no worker has"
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
                row = death_row(task, proc.process.exitcode, f"pid {proc.process.pid}")
                proc.stop(force=True)
                self.procs.remove(proc)
            self._done(row)
        self._feed()


def _give(proc: WorkerProcess, task: Task) -> None:
    """Hand ``task`` to ``proc``; a worker that died meanwhile is noticed by the wait (its sentinel), not here."""
    try:
        proc.give(task)
    except OSError:  # its pipe is closed: the task stays assigned, and the worker's death becomes its row
        pass
