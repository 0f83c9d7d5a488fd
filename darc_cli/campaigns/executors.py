"""Executors: map :func:`~darc_cli.campaigns.worker.run_task` over tasks (DESIGN.md §7, a thin seam).

- :class:`InlineExecutor` runs in this process (the API's default for one worker, and the reference).
- :class:`ProcessExecutor` keeps ``N`` long-lived spawned worker processes, one task each at a time;
  a worker that dies (killed, out of memory) costs its task a ``died`` row and is replaced.
- :class:`RayExecutor` keeps ``N`` Ray actors (a local Ray, or a cluster at ``address``); an actor
  lost with its node is the same as a dead process.

Each yields rows as they finish, in any order; the table sorts them. Ctrl-C reaches the
parent only (workers ignore SIGINT) and stops every worker; rows already yielded are kept.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from collections import deque
from collections.abc import Iterator
from multiprocessing.connection import Connection, wait
from typing import Any

from darc_cli.campaigns.worker import Task, failed_row, run_task
from darc_cli.errors import DarcError

__all__ = ["BACKENDS", "Executor", "InlineExecutor", "ProcessExecutor", "RayExecutor", "make_executor"]

BACKENDS = ("inline", "process", "ray")


class Executor:
    """``rows(tasks)`` yields one row per task, in completion order."""

    workers = 1

    def rows(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:  # pragma: no cover - interface
        raise NotImplementedError


class InlineExecutor(Executor):
    def rows(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        for task in tasks:
            yield run_task(task)


def _worker_main(conn: Connection) -> None:
    """A worker process: run tasks from the pipe until told to stop (None)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the parent decides what a Ctrl-C stops
    while True:
        try:
            task = conn.recv()
        except EOFError:
            return
        if task is None:
            return
        conn.send(run_task(task))


class _Proc:
    def __init__(self, ctx: Any) -> None:
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(target=_worker_main, args=(child,), daemon=True)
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
    """``workers`` spawned processes (spawn: a fresh interpreter, no forked Pinocchio or thread state)."""

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self.ctx = mp.get_context("spawn")
        self.procs: list[_Proc] = []  # the live workers (and the task each runs), for observers

    def rows(self, tasks: list[Task]) -> Iterator[dict[str, Any]]:
        todo = deque(tasks)
        procs = self.procs = []
        clean = False
        try:
            for _ in range(min(self.workers, len(todo))):
                proc = _Proc(self.ctx)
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
                        code = proc.process.exitcode
                        how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
                        yield failed_row(task, "died", f"worker process died ({how})", f"pid {proc.process.pid}")
                        proc.stop(force=True)
                        procs.remove(proc)
                        if todo:
                            proc = _Proc(self.ctx)
                            procs.append(proc)
                            proc.give(todo.popleft())
                        continue
                    yield row
                    if todo:
                        proc.give(todo.popleft())
            clean = True
        finally:
            for proc in procs:
                proc.stop(force=not clean)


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

    def _start(self) -> bool:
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
        started = self._start()
        env = {k: v for k, v in os.environ.items() if k in ("DARC_CACHE_DIR", "ROS_PACKAGE_PATH")}
        actor_cls = ray.remote(num_cpus=1, max_restarts=0)(_RayWorker)
        todo = deque(tasks)
        actors = [actor_cls.remote(env) for _ in range(min(self.workers, len(todo)))]
        pending: dict[Any, tuple[Any, Task]] = {}
        self.pending = pending  # object ref → (actor, task) in flight, for observers
        try:
            for actor in actors:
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
                    actor = actor_cls.remote(env)
                    actors.append(actor)
                except ray.exceptions.RayError as err:
                    row = failed_row(task, "error", f"{type(err).__name__}: {str(err).splitlines()[0]}", "ray")
                yield row
                if todo:
                    task = todo.popleft()
                    pending[actor.run.remote(task)] = (actor, task)
        finally:
            for actor in actors:
                try:
                    ray.kill(actor)
                except Exception:  # already gone
                    pass
            if started:
                ray.shutdown()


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
