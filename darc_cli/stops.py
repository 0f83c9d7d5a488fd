"""Signals that stop darc: Ctrl-C (SIGINT), SIGTERM (``kill``, ``timeout``) and SIGHUP (a closed terminal).

All three stop a run the same way (:class:`darc_cli.runs._CtrlC` turns them into a
``KeyboardInterrupt`` between recorder writes, the loop keeps every step done and
the folder is finalized); only the stop reason and the exit code tell them apart.
SIGTERM and SIGHUP raise :class:`Stopped`, a ``KeyboardInterrupt`` that knows its
signal, so every ``except KeyboardInterrupt`` that finalizes something serves them too.
Standard library only: the console script installs these before it imports anything heavy.
"""

from __future__ import annotations

import signal
from typing import Any

__all__ = ["STOP_SIGNALS", "Stopped", "defer", "exit_code", "ignored", "install", "note", "received",
           "stop_exception", "stopped_how"]

#: The signals that stop a run cleanly (SIGHUP does not exist on Windows).
STOP_SIGNALS: tuple[int, ...] = tuple(
    s for s in (signal.SIGINT, getattr(signal, "SIGTERM", None), getattr(signal, "SIGHUP", None)) if s is not None
)


#: The first stop signal this process received (None: none yet). Whatever fails after it (an import
#: that a signal cut short raises ImportError, say) is reported as that stop, not as a traceback.
received: int | None = None


def note(signum: int) -> None:
    """Remember the first stop signal (every darc handler calls this)."""
    global received
    if received is None:
        received = signum


class Stopped(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where Ctrl-C would raise ``KeyboardInterrupt``."""

    def __init__(self, signum: int) -> None:
        super().__init__(f"terminated by {signal.Signals(signum).name}")
        self.signum = signum


def stop_exception(signum: int) -> KeyboardInterrupt:
    """What a stop signal raises: Python's own ``KeyboardInterrupt`` for Ctrl-C, :class:`Stopped` otherwise."""
    return KeyboardInterrupt() if signum == signal.SIGINT else Stopped(signum)


def stopped_how(signum: int | None) -> str:
    """The words a stop reason starts with: ``interrupted`` (Ctrl-C) or ``terminated by SIGTERM``."""
    return "interrupted" if signum in (None, signal.SIGINT) else f"terminated by {signal.Signals(signum).name}"


def exit_code(stop: BaseException) -> int:
    """The shell's convention: 128 + the signal number (130 Ctrl-C, 143 SIGTERM, 129 SIGHUP)."""
    return 128 + int(getattr(stop, "signum", signal.SIGINT))


def _raise(signum: int, frame: Any) -> None:
    note(signum)
    raise stop_exception(signum)


def _remember(signum: int, frame: Any) -> None:
    note(signum)


def defer() -> None:
    """Stop signals only noted from now on (:data:`received`), not raised: while modules are imported
    a ``KeyboardInterrupt`` can surface as another error from inside a library (numpy raises
    ImportError), so the console script checks :data:`received` once its imports are done."""
    for signum in STOP_SIGNALS:
        if not ignored(signum):
            try:
                signal.signal(signum, _remember)
            except (ValueError, OSError):  # not the main thread
                pass


def install() -> None:
    """SIGTERM and SIGHUP raise :class:`Stopped` from now on, Ctrl-C ``KeyboardInterrupt`` (noted, both)."""
    for signum in STOP_SIGNALS:
        if not ignored(signum):
            try:
                signal.signal(signum, _raise)
            except (ValueError, OSError):  # not the main thread
                pass


def ignored(signum: int) -> bool:
    """True if this process was started ignoring ``signum`` (``nohup`` ignores SIGHUP): leave it so."""
    return signal.getsignal(signum) is signal.SIG_IGN
