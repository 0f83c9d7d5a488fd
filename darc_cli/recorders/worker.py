"""A recorder's encoding and writing in a child process fed through shared memory (docs/design.md §6).

:class:`Worker` is the parent's handle on one writer process: it copies each block of rows
into a shared-memory slot and hands the slot over; the child (:func:`worker_main`) builds the
recorder's handler and writes the file off the loop's core. :class:`WorkerRecorder` is the
lifecycle the recorders share around it: start, send, close, and what to do when the writer
process is lost (write here instead, or rebuild the file from the trace). No wait on a writer
is unbounded (:func:`writer_timeout`). The design and its measurements: docs/recording.md.
"""

from __future__ import annotations

import os
import re
import struct
import time
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from darc_cli.bits import one_blas_thread
from darc_cli.errors import DarcError
from darc_cli.recorders.procfs import this_cpu, thread_ids

__all__ = [
    "WRITER_TIMEOUT_ENV",
    "Worker",
    "WorkerError",
    "WorkerRecorder",
    "as_os_error",
    "let_go_on_error",
    "set_hurry",
    "worker_main",
    "writer_timeout",
]

#: Started as ``python -c _BOOT``: imports the recorder modules without the package
#: ``__init__`` (which pulls in the whole simulation stack: pinocchio, pydantic), so a
#: writer process holds a fraction of the simulation's memory (docs/recording.md). It lowers
#: its priority before any import, so that its imports (the Rerun SDK's, ≈ 0.5 s of CPU) do not
#: slow the simulating process while it prepares the run.
_BOOT = """
import os, sys, types
try:
    os.nice(10)  # the loop keeps its core; the writer uses what is left (it has slots to catch up)
except OSError:
    pass
try:  # nor does the writer's wake-up on each block preempt the loop (Linux; its threads inherit this)
    os.sched_setscheduler(0, os.SCHED_BATCH, os.sched_param(0))
except (AttributeError, OSError):
    pass
import darc_cli
pkg = types.ModuleType("darc_cli.recorders")
pkg.__path__ = [{path!r}]
sys.modules["darc_cli.recorders"] = pkg
from darc_cli.recorders.worker import worker_main
worker_main()
"""


class WorkerError(RuntimeError):
    """The writer process failed; the message holds the end of its error output.

    ``os_error`` is set when it failed writing its file (a full disk, a read-only folder): the
    same write would fail in this process too, so the file is not rebuilt here.
    """

    def __init__(self, message: str, os_error: OSError | None = None) -> None:
        super().__init__(message)
        self.os_error = os_error


_READY = 0xFF  # on the child's stdout after its handler is built; other bytes are freed slots (< 255)
_USER_ERROR = "darc-user-error: "  # a DarcError in the child's setup: this prefix and its one line, on stderr
_OS_ERROR = "darc-os-error: "  # an OSError writing the child's file: errno, path, text (tab-separated)
#: Rerun's file sink logs its write errors and carries on (the file is cut short, its flush then never
#: returns): this line on the writer's stderr is how a full disk reaches the run.
_RERUN_WRITE_ERROR = re.compile(r"Failed to write log stream to (.+?): .*?\(os error (\d+)\)")

#: Seconds a writer process may show no progress (no freed slot, no exit) before it is abandoned:
#: killed, and its file rebuilt here from the trace. ``DARC_WRITER_TIMEOUT`` overrides it.
WRITER_TIMEOUT_ENV = "DARC_WRITER_TIMEOUT"
_WRITER_TIMEOUT = 10.0
_START_TIMEOUT = 60.0  # until the writer is ready: it imports the Rerun SDK first (≈ 0.5 s idle, more when busy)
_HURRY_TIMEOUT = 2.0  # once a stop was asked for (Ctrl-C, SIGTERM): a writer still busy acknowledges blocks
_POLL = 0.1  # s between looks at a writer's error output while waiting on it
_hurry = False


def set_hurry(on: bool) -> None:
    """A stop was asked for (the run driver's signal guard): waits on writers give up after 2 s of silence."""
    global _hurry
    _hurry = on


def writer_timeout() -> float:
    """The no-progress timeout in force (``DARC_WRITER_TIMEOUT`` seconds, else 10 s)."""
    try:
        value = float(os.environ.get(WRITER_TIMEOUT_ENV, _WRITER_TIMEOUT))
    except ValueError:
        return _WRITER_TIMEOUT
    return value if value > 0 and value == value and value != float("inf") else _WRITER_TIMEOUT


def _shm_dir() -> str | None:
    """Where the shared memory goes: RAM-backed /dev/shm where it is writable, else the temporary folder."""
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) else None


class Worker:
    """A child process that consumes blocks of rows: :meth:`send` copies them into a shared-memory slot.

    ``Worker(target)`` starts the child at once, and it imports ``target``'s module
    (the Rerun SDK, zstandard) while this process goes on preparing the run;
    :meth:`start` then gives it the run (``setup``, the row fields) and a shared-memory
    buffer. The loop's cost is the copy of each block and a look at which CPU it runs
    on; the child encodes, compresses and writes on the other core — niced,
    ``SCHED_BATCH`` and kept off the loop's CPU (:meth:`_keep_off_loop_cpu`), so that
    neither its share nor its wake-ups take the loop's core (docs/recording.md). ``target`` is
    ``"module:Class"``; the class is built as ``Class(setup)`` in the child and gets
    ``block(arrays, message)`` per block and ``close(message)`` at the end
    (``close(None)`` if this process dies first: the child then finalizes the file on
    its own). The child runs in its own session, so a Ctrl-C at the terminal
    reaches only the simulation, which then finishes the files in order.

    No wait on the child is unbounded: a child that frees no slot and does not exit for
    :func:`writer_timeout` seconds (stopped, hung in a library, swapped out) is killed and
    :class:`WorkerError` raised, as for a child that died; so is one whose error output
    says its file cannot be written.
    """

    def __init__(self, target: str) -> None:
        import subprocess
        import sys
        import tempfile

        self.path = ""
        self.free: list[int] = []
        #: blocks handed over and not yet acknowledged, in order: (slot, rows, message); their rows stay in
        #: the slot until it is freed, so a file the child did not finish can be completed here (unacked())
        self.pending: list[tuple[int, int, Any]] = []
        self.handed = 0  # blocks put in the pending list (the recorder tells whether a send got that far)
        self.is_ready = False
        self.heard = time.monotonic()  # when the child last showed progress
        self.timeout = writer_timeout()
        self.stderr = tempfile.TemporaryFile()
        self._stderr_seen = 0
        self._stderr_kept = ""  # its error output as text, once the file is closed (_finished)
        boot = _BOOT.format(path=str(Path(__file__).resolve().parent))
        root = str(Path(__file__).resolve().parents[2])
        env = os.environ | {"PYTHONPATH": os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH", "")) if p)}
        one_blas_thread(env)  # its thread pool would cost a writer ≈ 0.13 s of CPU at import, for no large product
        self.env = env  # the child's environment (where it looks up ROS_PACKAGE_PATH, say)
        self.proc = subprocess.Popen([sys.executable, "-c", boot], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self.stderr, env=env, start_new_session=True)
        try:  # the CPUs the child may use (it inherited this process's set), less the loop's: _keep_off_loop_cpu
            self._cpus: set[int] = set(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            self._cpus = set()
        self._kept_off: tuple[int, int] | None = None  # (the loop's CPU, the child's threads) when last applied
        assert self.proc.stdin is not None
        try:  # room for the setup message (URDF, config) before the child reads it
            import fcntl

            fcntl.fcntl(self.proc.stdin.fileno(), 1031, 1 << 20)  # F_SETPIPE_SZ
        except (ImportError, OSError):
            pass
        os.set_blocking(self.proc.stdin.fileno(), False)  # writes wait in _send, with a timeout
        self._send(("import", target))

    def start(self, setup: Any, shapes: dict[str, tuple[int, ...]], rows: int, slots: int = 16) -> None:
        """The run: the child builds its handler from ``setup``; blocks of ≤ ``rows`` rows of ``shapes``."""
        import tempfile

        self.fields: dict[str, tuple[int, tuple[int, ...]]] = {}
        offset = 0
        for name, shape in shapes.items():
            self.fields[name] = (offset, shape)
            offset += rows * int(np.prod(shape, dtype=int))
        self.slot_size = max(offset, 1)
        fd, self.path = tempfile.mkstemp(prefix="darc-rows-", suffix=".f64", dir=_shm_dir())
        os.close(fd)
        self.buf = np.memmap(self.path, dtype=np.float64, mode="w+", shape=(slots, self.slot_size))
        # each field of each slot as a plain ndarray: slicing a memmap builds a memmap per slice (≈ 10 µs for
        # the ~20 fields of a block, more than the copy of a 100-row block itself)
        plain = self.buf.view(np.ndarray)
        self.views = [{name: plain[slot, offset : offset + rows * int(np.prod(shape, dtype=int))].reshape(rows, *shape)
                       for name, (offset, shape) in self.fields.items()} for slot in range(slots)]
        self.free = list(range(slots))
        self._send(("setup", setup, self.path, self.fields, slots, self.slot_size))

    def _keep_off_loop_cpu(self) -> None:
        """Let no thread of the child run on the CPU this thread (the loop) runs on, when there is another.

        Each block ends in a pipe write, a *sync* wake-up: Linux then wakes the reader on the writer's CPU
        if nothing else runs there — the loop's, while the other cores idle. Measured with a live client: the
        loop off its core 7–10 % of its time. Checked each block (≈ 10 µs): the loop may move, and the child
        starts threads (the Foxglove and Rerun SDKs' runtimes) after its first block. Only while the loop
        runs: while it waits for a slot, and while the child starts and finalizes, every CPU is the
        child's (:meth:`_release_cpus`)."""
        cpu = this_cpu()
        if cpu is None or len(self._cpus - {cpu}) == 0:
            return
        try:
            threads = len(thread_ids(self.proc.pid))
        except OSError:  # the child exited
            return
        if self._kept_off != (cpu, threads) and self._child_cpus(self._cpus - {cpu}):
            self._kept_off = (cpu, threads)

    def _release_cpus(self) -> None:
        """Every CPU the child may use is its own again (the loop waits on it, or is done)."""
        if self._kept_off is not None:
            self._kept_off = None
            self._child_cpus(self._cpus)

    def _child_cpus(self, cpus: set[int]) -> bool:
        """Restrict every thread of the child to ``cpus``; False if that could not be done."""
        try:
            for tid in thread_ids(self.proc.pid):
                os.sched_setaffinity(int(tid), cpus)
        except (AttributeError, OSError, ValueError):  # the child exited, or this system does not allow it
            return False
        return True

    def _patience(self) -> float:
        """Seconds of silence tolerated now: longer while the child starts, shorter once a stop was asked for."""
        limit = self.timeout if self.is_ready else max(self.timeout, _START_TIMEOUT)
        return min(limit, _HURRY_TIMEOUT) if _hurry else limit

    def _send(self, message: Any) -> None:
        import pickle
        import select

        data = memoryview(pickle.dumps(message, protocol=pickle.HIGHEST_PROTOCOL))
        data = memoryview(struct.pack("<I", len(data)) + data)
        assert self.proc.stdin is not None
        fd = self.proc.stdin.fileno()
        since = time.monotonic()  # a pipe that stays full: the child reads nothing
        while data:
            try:
                n = os.write(fd, data)
            except BlockingIOError:
                left = since + self._patience() - time.monotonic()
                if left <= 0:
                    self._abandon("did not read its input")
                select.select([], [fd], [], min(left, _POLL))
                self._check_stderr()
                continue
            except OSError:  # BrokenPipeError: the child refused the run (its DarcError), or:
                self._user_error()
                raise self._error("stopped accepting data") from None
            data = data[n:]
            since = time.monotonic()

    def _acks(self, wait: bool) -> None:
        import select

        assert self.proc.stdout is not None
        fd = self.proc.stdout.fileno()
        while True:
            if wait:
                left = self.heard + self._patience() - time.monotonic()
                if left <= 0:
                    self._abandon("freed no slot" if self.is_ready else "did not get ready")
                ready, _, _ = select.select([fd], [], [], min(left, _POLL))
                if not ready:
                    if self.proc.poll() is not None:  # exited, its stdout held open elsewhere (a spawned viewer)
                        self._user_error()
                        raise self._error("exited early")
                    self._check_stderr()
                    continue
            else:
                ready, _, _ = select.select([fd], [], [], 0)
                if not ready:
                    return
            data = os.read(fd, 256)
            if not data:
                self._user_error()
                raise self._error("exited early")
            self.heard = time.monotonic()
            freed = [b for b in data if b != _READY]
            self.free.extend(freed)
            for b in freed:  # slots are written (and acknowledged) in the order they were sent
                at = next((i for i, entry in enumerate(self.pending) if entry[0] == b), None)
                if at is not None:
                    del self.pending[at]
            self.is_ready = self.is_ready or _READY in data
            wait = False

    def ready(self) -> None:
        """Wait until the child has built its handler; a :class:`DarcError` it raised doing so is raised here."""
        try:
            while not self.is_ready:
                self._acks(wait=True)
        except BaseException:  # interrupted while the child starts, or it failed: let it go
            self.cancel()
            raise

    def _user_error(self) -> None:
        """Raise the child's setup DarcError, if that is why it ended."""
        self._reap()
        for line in self.error_output().splitlines():
            if line.startswith(_USER_ERROR):
                raise DarcError(line.removeprefix(_USER_ERROR))

    def _reap(self) -> None:
        """Wait for the child to exit (it closed its end of a pipe); kill it if it does not."""
        import subprocess

        try:
            self.proc.wait(timeout=self._patience())
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()

    def error_output(self) -> str:
        """What the child wrote to its error output (all of it; still there once it has exited)."""
        if self.stderr.closed:
            return self._stderr_kept
        self.stderr.seek(0)
        return self.stderr.read().decode(errors="replace")

    def _finished(self) -> None:
        """The child has exited (or been killed): close its pipes and its error output, keeping the text."""
        if not self.stderr.closed:
            self._stderr_kept = self.error_output()
            self.stderr.close()
        for pipe in (self.proc.stdin, self.proc.stdout):
            if pipe is not None:
                try:
                    pipe.close()
                except OSError:  # BrokenPipeError flushing a pipe the child no longer reads
                    pass

    def _os_error(self) -> OSError | None:
        """The write error the child reported (its own, or Rerun's file sink), if any."""
        for line in self.error_output().splitlines():
            if line.startswith(_OS_ERROR):
                number, path, text = [*line.removeprefix(_OS_ERROR).split("\t"), "", ""][:3]
                code = int(number) if number.isdigit() else 0
                return OSError(code, text or os.strerror(code), path or None)
            match = _RERUN_WRITE_ERROR.search(line)
            if match:
                code = int(match.group(2))
                return OSError(code, os.strerror(code), match.group(1))
        return None

    def _check_stderr(self) -> None:
        """While waiting: a child that reported a write error will not recover (Rerun's then hangs): give up now."""
        if self.stderr.closed:
            return
        size = os.fstat(self.stderr.fileno()).st_size
        if size == self._stderr_seen:
            return
        self._stderr_seen = size
        if self._os_error() is not None:
            self._abandon("could not write its file")

    def _abandon(self, what: str) -> None:
        """Kill a child that does not answer (SIGKILL also ends a stopped one) and raise :class:`WorkerError`."""
        silent = time.monotonic() - self.heard
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()
        self.discard()
        err = self._os_error()
        self._finished()
        if err is not None:
            raise WorkerError(f"the writer process {what}: {_os_text(err)}", err)
        raise WorkerError(f"the writer process {what} (no progress for {silent:.1f} s); it was killed")

    def _error(self, what: str) -> WorkerError:
        code = self.proc.poll()
        err = self._os_error()
        if err is not None:
            return WorkerError(f"the writer process {what}: {_os_text(err)}", err)
        tail = self.error_output().strip().splitlines()[-3:]
        detail = " | ".join(tail) if tail else f"exit code {code}"
        return WorkerError(f"the writer process {what} ({detail})")

    def send(self, arrays: dict[str, np.ndarray], message: Any, *, wait: bool = True) -> bool:
        """Copy one block (≤ ``rows`` rows of every field) into a free slot and hand it over. With ``wait``
        False a block that finds every slot still being written is not sent (False): the child is behind."""
        self._keep_off_loop_cpu()
        self._acks(wait=False)
        while not self.free:  # every slot is still being written: the child is behind
            if not wait:
                return False
            self._release_cpus()  # the loop waits: its CPU may serve the child meanwhile
            self._acks(wait=True)  # (what arrives may be the READY byte alone)
        slot = self.free.pop()  # the most recently freed slot: its pages are still mapped
        n = int(arrays["t"].shape[0])
        for name, view in self.views[slot].items():
            view[:n] = arrays[name]
        self.pending.append((slot, n, message))  # before the send: a child that dies now may not have it
        self.handed += 1
        self._send(("block", slot, n, message))
        return True

    def unacked(self) -> list[tuple[dict[str, np.ndarray], Any]]:
        """Copies of the blocks the child has not acknowledged (written), in order: ``(rows, message)``."""
        out = []
        for slot, n, message in self.pending:
            out.append(({name: view[:n].copy() for name, view in self.views[slot].items()}, message))
        return out

    def close(self, message: Any) -> None:
        """Last message; wait until the child has written everything and exited (each freed slot is progress)."""
        import select

        self._release_cpus()  # finalizing, the child may use every CPU: the loop is done
        try:
            self._send(("close", message))
            assert self.proc.stdin is not None and self.proc.stdout is not None
            self.proc.stdin.close()
            fd = self.proc.stdout.fileno()
            self.heard = time.monotonic()
            while self.proc.poll() is None:  # each freed slot is progress; its exit, the end
                left = self.heard + self._patience() - time.monotonic()
                if left <= 0:
                    self._abandon("did not finish its file")
                ready, _, _ = select.select([fd], [], [], min(left, _POLL))
                if not ready:
                    self._check_stderr()
                    continue
                if not os.read(fd, 256):  # its stdout closed: it is exiting
                    break
                self.heard = time.monotonic()
            self._reap()
            code = self.proc.returncode
            if code != 0:
                self._user_error()  # the child refused the run (its DarcError), or:
                raise self._error(f"failed (exit code {code})")
            err = self._os_error()  # Rerun's file sink: the child exited 0, the file is cut short
            if err is not None:
                raise WorkerError(f"the writer process could not write its file: {_os_text(err)}", err)
        finally:
            self.discard()
            if self.proc.poll() is not None:  # (a close interrupted by a stop leaves the child to finish)
                self._finished()

    def discard(self) -> None:
        """Forget the shared memory (the child keeps its own mapping until it exits)."""
        if not self.path:
            return
        try:
            os.unlink(self.path)
        except OSError:
            pass

    def cancel(self) -> None:
        """A worker that will not be started: the child sees the end of its input and exits, writing nothing.
        One that was never given a run has no file to finish: it is stopped, not waited for (it may be
        importing its libraries for another half second)."""
        if not self.path:
            try:
                self.proc.kill()
            except OSError:
                pass
        try:
            if self.proc.stdin is not None:
                self.proc.stdin.close()
        except OSError:
            pass
        self._reap()
        self.discard()
        self._finished()


_OS_ERROR_NUMBER = re.compile(r"\(os error (\d+)\)")


def as_os_error(err: BaseException, path: str | Path | None) -> OSError | None:
    """``err`` as the write error it is: an ``OSError``, or a library's error that carries one (the
    Rerun SDK raises ``RuntimeError: … No space left on device (os error 28)``); None if it is not one."""
    if isinstance(err, OSError):
        return err
    match = _OS_ERROR_NUMBER.search(str(err))
    if match is None:
        return None
    code = int(match.group(1))
    return OSError(code, os.strerror(code), str(path) if path else None)


def _os_text(err: OSError) -> str:
    """``/path/run.mcap: no space left on device``: the file and the system's words, lower case."""
    text = (err.strerror or str(err)).lower()
    return f"{err.filename}: {text}" if err.filename else text


class WorkerRecorder:
    """The writer-process lifecycle shared by the recorders that write in a :class:`Worker`.

    The process starts when the recorder is built (it imports its libraries while the
    run is prepared), a new one for each later run, and is given up at its first
    failure: ``failed`` then says why and the recorder writes in this process instead,
    or rebuilds its file from the trace at the end (``note`` says so, for the run's
    summary). A writer that cannot write its file (a full disk) is not rebuilt around:
    its ``OSError`` is raised, as an in-process write would raise it.
    """

    #: ``"module:Class"`` that the writer process runs
    worker_target: str
    process: bool
    worker: Worker | None
    failed: str | None
    #: the writer refused the run after it had started (its DarcError), or could not write its file
    #: (OSError): raised at the end, not rebuilt around
    refusal: Exception | None
    #: what happened to this run's writer process, if anything did (the run's ``recording_notes``)
    note: str | None

    def _init_worker(self, process: bool) -> None:
        self.process = process
        self.worker = None
        self.failed = None
        self.refusal = None
        self.note = None
        self._spawn_worker()

    def _spawn_worker(self) -> None:
        if self.worker is None and self.process and self.failed is None:
            try:
                self.worker = Worker(self.worker_target)
            except (OSError, WorkerError) as err:
                self.failed = str(err)

    def _start_worker(self, setup: Any, shapes: dict[str, tuple[int, ...]], *, rows: int, slots: int,
                      ready: bool = False) -> bool:
        """Hand the run to the writer process (and wait until it is ``ready``); False: write here."""
        self.refusal = None
        self.note = None
        self.lost = None
        self._spawn_worker()
        if self.worker is None:
            return False
        try:
            self.worker.start(setup, shapes, rows=rows, slots=slots)
            if ready:
                self.worker.ready()
            return True
        except WorkerError as err:
            if err.os_error is not None:  # its file cannot be written here either
                self._drop_worker()
                raise err.os_error from None
            self._lose_worker(err)
            return False
        except OSError as err:
            self._lose_worker(err)
            return False

    def _send_to_worker(self, rows: dict[str, np.ndarray], message: Any, *, wait: bool = True) -> bool:
        """Hand a block to the writer process; False: not handed (``wait`` False and no free slot, or the
        writer was lost)."""
        assert self.worker is not None
        try:
            return self.worker.send(rows, message, wait=wait)
        except WorkerError as err:
            if err.os_error is None:
                self._lose_worker(err)  # finish() rebuilds the file from the trace
                return False
            self.refusal = err.os_error  # the disk is full: rebuilding would fail the same way; the run stops
            self._drop_worker()
            raise err.os_error from None
        except DarcError as err:  # its setup failed after the run started: the run goes on, the file is lost
            self.refusal = err  # raised by _close_worker; not `failed`: a later run gets a writer process
            self._drop_worker()
            return False

    #: the writer process given up in this run, if any (what it had not written is still in its slots)
    lost: Worker | None = None

    def _close_worker(self, message: Any) -> bool:
        """Let the writer process finalize its file; False if there is none or it failed. The
        writer's refusal of this run (its DarcError or a write error, now or in an earlier send) is
        raised instead: rebuilding the file here would fail the same way."""
        if self.refusal is not None:
            err, self.refusal = self.refusal, None
            raise err
        if self.worker is None:
            return False
        worker, self.worker = self.worker, None
        try:
            worker.close(message)
            return True
        except WorkerError as err:
            self.lost = worker
            if err.os_error is not None:
                raise err.os_error from None
            self.failed = str(err)
            self.note = f"{err}; the file was rebuilt in this process from the trace"
            return False

    def cancel(self) -> None:
        """No run for this recorder after all (it was refused before it started): its writer process goes now."""
        self._cancel_worker()

    def _cancel_worker(self) -> None:
        """No run for the writer process after all (never started, or refused): let it go."""
        if self.worker is not None:
            self.worker.cancel()
            self.worker = None

    def _lose_worker(self, err: BaseException) -> None:
        self.lost = self.worker
        self.failed = str(err)
        self.note = f"{err}; the file was rebuilt in this process from the trace"
        self._drop_worker()

    def _drop_worker(self) -> None:
        if self.worker is not None:
            self.worker.discard()
            self.worker = None


@contextmanager
def let_go_on_error(recorders: Iterable[object]) -> Iterator[None]:
    """Writer processes started ahead of a run (so that their imports overlap its preparation) go at
    once if the run is refused before it starts: a bad config, an infeasible path, Ctrl-C."""
    try:
        yield
    except BaseException:
        for rec in recorders:
            if isinstance(rec, WorkerRecorder):
                rec.cancel()
        raise


def worker_main() -> None:
    """Child side of :class:`Worker`: read messages from stdin, acknowledge slots on stdout."""
    import importlib
    import pickle
    import signal
    import sys

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # (its priority was lowered by _BOOT, before any import)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer

    def read() -> Any:
        head = stdin.read(4)
        if len(head) < 4:
            return None
        (size,) = struct.unpack("<I", head)
        return pickle.loads(stdin.read(size))

    message = read()
    if message is None:
        return
    _, target = message
    module, _, cls = target.partition(":")
    handler_class = getattr(importlib.import_module(module), cls)  # while the simulation prepares the run
    message = read()
    if message is None:  # the run never started
        return
    _, setup, path, fields, slots, slot_size = message

    own_file = setup.get("path", "") if isinstance(setup, dict) else ""

    def os_error(err: BaseException) -> None:  # the parent reads this line (Worker._os_error) and does not rebuild
        if not isinstance(err, OSError):
            err = as_os_error(err, own_file)
        sys.stderr.write(f"{_OS_ERROR}{err.errno or 0}\t{err.filename or own_file}\t{err.strerror or err}\n")
        sys.stderr.flush()

    try:
        handler = handler_class(setup)
    except DarcError as err:
        sys.stderr.write(f"{_USER_ERROR}{err}\n")
        sys.exit(2)
    except Exception as err:
        if as_os_error(err, own_file) is None:
            raise
        os_error(err)
        sys.exit(1)
    message = setup = None  # what the handler keeps of the setup is its own: the rest (a run's path) is freed
    orphaned = False  # the simulation died: keep reading to EOF, then finalize
    try:
        stdout.write(bytes([_READY]))
        stdout.flush()
    except OSError:  # BrokenPipeError: the simulation died while this handler was being built
        orphaned = True
    # plain ndarray views of the mapping: a memmap's slices, and every array computed from them, are memmaps,
    # each built through Python (__array_finalize__): thousands a run, ≈ 0.1 s of the writer's CPU
    buf = np.memmap(path, dtype=np.float64, mode="r", shape=(slots, slot_size)).view(np.ndarray)
    try:
        os.unlink(path)  # both mappings stay valid; nothing is left in /dev/shm whoever dies first
    except OSError:
        pass
    message = None
    try:
        while True:
            message = read()
            if message is None or message[0] == "close":
                break
            _, slot, n, extra = message
            arrays = {}
            for name, (offset, shape) in fields.items():
                size = int(np.prod(shape, dtype=int))
                arrays[name] = buf[slot, offset : offset + n * size].reshape(n, *shape)
            try:
                handler.block(arrays, extra)
                flush = getattr(handler, "flush", None)
                if flush is not None:  # acknowledged means in the file: the parent may complete it from there
                    flush()
            except Exception as err:
                if as_os_error(err, own_file) is not None:
                    os_error(err)
                raise
            if not orphaned:
                try:
                    stdout.write(bytes([slot]))
                    stdout.flush()
                except OSError:  # BrokenPipeError: nobody reads the acknowledgements any more
                    orphaned = True
    finally:  # always finalize the file: after "close", at EOF, or after an error (re-raised: exit code 1)
        try:
            handler.close(message[1] if message is not None and message[0] == "close" else None)
        except Exception as err:
            if as_os_error(err, own_file) is not None:
                os_error(err)
            raise
    # The file is whole and closed: the interpreter's teardown (≈ 0.03–0.15 s, most of it the Rerun SDK's
    # modules) would only delay the parent, which waits for this exit.
    sys.stderr.flush()
    os._exit(0)
