"""Executors: map :func:`~darc_cli.campaigns.worker.run_task` over tasks (docs/design.md §7, a thin seam).

- :class:`InlineExecutor` runs in this process (the API's default for one worker, and the reference).
- :class:`ProcessExecutor` keeps ``N`` long-lived spawned worker processes, one task each at a time;
  a worker that dies costs its task a row and is replaced (:func:`death_row`).
- :class:`RayExecutor` keeps ``N`` Ray actors (a local Ray, or a cluster at ``address``); an actor
  lost with its node is the same as a dead process.

Each yields rows as they finish, in any order; the table sorts them. Ctrl-C reaches the
parent only (workers ignore SIGINT) and stops every worker; rows already yielded are kept.
A worker whose parent is gone (the campaign was killed) exits at once and quietly.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Iterator
from multiprocessing.connection import Connection, wait
from typing import Any

from darc_cli.campaigns.worker import Task, environment_reason, failed_row, run_task
from darc_cli.errors import DarcError

__all__ = ["BACKENDS", "Executor", "InlineExecutor", "ProcessExecutor", "RayExecutor", "WorkerProcess", "death_row",
           "make_executor"]

BACKENDS = ("inline", "process", "ray")
#: signals a process raises on itself when its own code crashes (a fault in a native step, an abort):
#: the run did it, so it is an ``error``; any other death (SIGKILL from a user or the OOM killer, SIGTERM,
#: a file-size limit, an exit without a row) came from outside and is ``died``, retried by ``--resume``
CRASH_SIGNALS = frozenset({signal.SIGSEGV, signal.SIGBUS, signal.SIGFPE, signal.SIGILL, signal.SIGABRT,
                           signal.SIGSYS, signal.SIGTRAP})
_PARENT_POLL_S = 0.2


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def death_row(task: Task, exitcode: int | None, worker: str) -> dict[str, Any]:
    """The row of a task whose worker process ended without answering (see :data:`CRASH_SIGNALS`)."""
    if exitcode is not None and exitcode < 0:
        how = f"killed by signal {-exitcode}, {_signal_name(-exitcode)}"
        if -exitcode in CRASH_SIGNALS:
            return failed_row(task, "error", f"worker process crashed running this run ({how})", worker)
    else:
        how = f"exit code {exitcode}"
    return failed_row(task, "died", f"worker process died ({how})", worker)


class Executor:
    """``rows(tasks)`` yields one row per task, in completion order."""

    workers = 1

    def rows(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:  # pragma: no cover - interface
        raise NotImplementedError

    def close(self) -> None:
        """Release what outlives a :meth:`rows` call (kept workers); nothing by default."""


class InlineExecutor(Executor):
    def rows(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        for task in tasks:
            yield run_task(task)


def _exit_with_parent(parent: int) -> None:
    """Exit this process, quietly, once ``parent`` is gone (killed: nobody would read its rows).

    A thread, so it also ends a worker in the middle of a long run; ``os._exit`` leaves no traceback and
    flushes nothing into a terminal the user has moved on from.
    """
    while os.getppid() == parent:
        time.sleep(_PARENT_POLL_S)
    os._exit(0)


def _worker_main(conn: Connection, parent: int) -> None:
    """A worker process: run tasks from the pipe until told to stop (None) or the parent is gone."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what a Ctrl-C stops
    threading.Thread(target=_exit_with_parent, args=(parent,), daemon=True, name="darc-parent-watch").start()
    _preload()
    while True:
        try:
            task = conn.recv()
        except (EOFError, OSError):  # the parent closed the pipe or is gone
            return
        if task is None:
            return
        row = run_task(task)
        try:
            conn.send(row)
        except OSError:  # BrokenPipeError: the parent is gone, the row has no reader
            return


def _preload() -> None:
    """Import what every task needs (Pinocchio, NumPy, the simulation) before the first task arrives: a pool
    started early (:meth:`ProcessExecutor.start`) does it while its parent shares the references."""
    try:
        import darc_cli.config
        import darc_cli.control.registry
        import darc_cli.simulation  # noqa: F401
    except Exception:  # the first task meets the same failure and reports it as its row
        pass


class WorkerProcess:
    def __init__(self, ctx: Any) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child, os.getpid()), daemon=True)
        self.process.start()
        child.close()
        self.task: Task | None = None

    def give(self, task: Task) -> None:
        self.task = task
        self.conn.send(task)

    def stop(self, force: bool) -> None:
        if force:
            self.process.kill()
        else:
            try:
                self.conn.send(None)
            except OSError:
                pass
        self.process.join(timeout=None if force else 10)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


class ProcessExecutor(Executor):
    """``workers`` spawned processes (spawn: a fresh interpreter, no forked Pinocchio or thread state).

    With ``keep_workers`` the pool outlives a :meth:`rows` call (a campaign's representatives, a study's
    batches reuse its imports and its memory of robots and references) until :meth:`close`;
    :meth:`start` spawns it ahead of the first call, so the workers import while the caller prepares.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.ctx = mp.get_context("spawn")
        self.procs: list[WorkerProcess] = []  # the live workers (and the task each runs), for observers
        self.keep_workers = False
        self._idle: list[WorkerProcess] = []  # started or kept, waiting for a task
        self.started = 0  # worker processes spawned so far (each imports darc once)

    def start(self) -> None:
        """Spawn the whole pool now, idle (its imports run meanwhile)."""
        while len(self._idle) < self.workers:
            self._idle.append(self._spawn())

    def close(self) -> None:
        """Stop the workers kept across calls (``keep_workers``, :meth:`start`)."""
        idle, self._idle = self._idle, []
        for proc in idle:
            proc.stop(force=False)

    def _spawn(self) -> WorkerProcess:
        self.started += 1
        return WorkerProcess(self.ctx)

    def _worker(self) -> WorkerProcess:
        return self._idle.pop() if self._idle else self._spawn()

    def rows(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        todo = deque(tasks)
        procs = self.procs = []
        clean = False
        try:
            for _ in range(min(self.workers, len(todo))):
                proc = self._worker()
                procs.append(proc)
                proc.give(todo.popleft())  # queued while it imports: no idle start-up
            while any(p.task is not None for p in procs):
                busy = [p for p in procs if p.task is not None]
                ready = wait([p.conn for p in busy] + [p.process.sentinel for p in busy])
                for proc in busy:
                    row = None
                    if proc.conn in ready:
                        try:
                            row = proc.conn.recv()
                        except (EOFError, OSError):
                            row = None
                    elif proc.process.sentinel not in ready:
                        continue
                    task = proc.task
                    assert task is not None
                    proc.task = None
                    if row is None:  # the process is gone: its task is a failed row, a new worker replaces it
                        proc.process.join()
                        yield death_row(task, proc.process.exitcode, f"pid {proc.process.pid}")
                        proc.stop(force=True)
                        procs.remove(proc)
                        if todo:
                            proc = self._spawn()
                            procs.append(proc)
                            proc.give(todo.popleft())
                        continue
                    yield row
                    if todo:
                        proc.give(todo.popleft())
            clean = True
        finally:
            if clean and self.keep_workers:
                self._idle.extend(procs)
            else:
                for proc in procs:
                    proc.stop(force=not clean)
                if not clean:
                    self.close()


class _RayWorker:
    """A Ray actor's state: this process's robot and reference caches live as long as the actor."""

    def __init__(self, env: dict[str, str]) -> None:
        os.environ.update(env)

    def run(self, task: Task) -> dict[str, Any]:
        return run_task(task)


class RayExecutor(Executor):
    """``workers`` Ray actors; ``address`` joins a cluster (``ray start --head`` …), None starts a local Ray."""

    def __init__(self, workers: int, address: str | None = None) -> None:
        try:
            import ray
        except ImportError:
            raise DarcError("the Ray backend needs Ray", 'pip install -e ".[ray]" (or pip install ray)') from None
        self.ray = ray
        self.workers = workers
        self.address = address
        self.pending: dict[Any, tuple[Any, Task]] = {}
        self.keep_actors = False  # True: actors live across rows() calls (a study's batches) until close()
        self._actors: list[Any] = []

    def close(self) -> None:
        """End the actors kept across calls (``keep_actors``)."""
        for actor in self._actors:
            with contextlib.suppress(Exception):  # already gone
                self.ray.kill(actor)
        self._actors = []

    def start(self) -> bool:
        """Start or join Ray unless it runs already; whether this call started it (so its caller shuts it down)."""
        ray = self.ray
        if ray.is_initialized():
            return False
        try:
            if self.address:
                ray.init(address=self.address, log_to_driver=False)
            else:
                ray.init(num_cpus=self.workers, include_dashboard=False, log_to_driver=False)
        except (ConnectionError, RuntimeError, ValueError) as err:
            where = f"at {self.address}" if self.address else "locally"
            raise DarcError(f"cannot start or join Ray {where}: {err}".splitlines()[0],
                            "check --address (ray start --head prints it) or drop it for a local Ray") from None
        return True

    def rows(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        ray = self.ray
        started = self.start()
        env = {k: v for k, v in os.environ.items() if k in ("DARC_CACHE_DIR", "ROS_PACKAGE_PATH")}
        actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_RayWorker)
        todo = deque(tasks)
        actors = self._actors if self.keep_actors else []
        actors += [actor_cls.remote(env) for _ in range(min(self.workers, len(todo)) - len(actors))]
        pending: dict[Any, tuple[Any, Task]] = {}
        self.pending = pending  # object ref → (actor, task) in flight, for observers
        try:
            for actor in actors[:len(todo)]:  # kept actors may outnumber a smaller batch: the rest stay idle
                task = todo.popleft()
                pending[actor.run.remote(task)] = (actor, task)
            while pending:
                done, _ = ray.wait(list(pending), num_returns=1)
                ref = done[0]
                actor, task = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayActorError as err:  # the actor's process or node is gone
                    row = failed_row(task, "died", f"Ray actor died ({type(err).__name__})", "ray")
                    ray.kill(actor)
                    actors.remove(actor)
                    actor = actor_cls.remote(env)
                    actors.append(actor)
                except ray.exceptions.RayError as err:  # Ray lost the task (memory, an object, a worker)
                    row = _ray_error_row(task, err)
                yield row
                if todo:
                    task = todo.popleft()
                    pending[actor.run.remote(task)] = (actor, task)
        finally:
            self._actors = actors
            if not self.keep_actors or pending:  # a call cut short leaves no actor busy for the next one
                self.close()
            if started:
                self._actors = []
                ray.shutdown()


def _ray_error_row(task: Task, err: Exception) -> dict[str, Any]:
    """A task Ray could not run: ``environment`` (Ray's memory monitor, a lost object or worker, an import
    that fails on the node), or ``error`` if the run's own code raised it (run_task returns rows instead)."""
    cause = getattr(err, "cause", None)
    first = (str(err).splitlines() or [""])[0]
    if isinstance(cause, BaseException) and environment_reason(cause) is None:
        return failed_row(task, "error", f"{type(cause).__name__}: {cause}", "ray")
    return failed_row(task, "environment", f"Ray could not run it ({type(err).__name__}: {first})", "ray")


def make_executor(backend: str, workers: int, address: str | None = None) -> Executor:
    if backend not in BACKENDS:
        raise DarcError(f"unknown backend '{backend}'", f"choose one of: {', '.join(BACKENDS)}")
    if workers < 1:
        raise DarcError(f"--workers must be ≥ 1 (got {workers})", "pass how many runs go at once")
    if address and backend != "ray":
        raise DarcError("--address is for the Ray backend", "add --backend ray or drop --address")
    if backend == "ray":
        return RayExecutor(workers, address)
    if backend == "inline":
        return InlineExecutor()
    return ProcessExecutor(workers)
