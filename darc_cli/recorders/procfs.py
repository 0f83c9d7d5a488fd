"""What Linux's /proc says about a process or thread: its stat fields, the CPU it runs on, its threads.

Off Linux (or once the process is gone) each helper says so (None, or ``OSError``) rather than
guessing; callers then leave scheduling alone.
"""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["proc_stat", "this_cpu", "thread_ids"]


def proc_stat(which: int | str) -> list[str] | None:
    """Fields 3… of /proc/<which>/stat (a pid, or ``"thread-self"``; state is index 0, the start time 19, the
    CPU last run on 36), or None off Linux or once it is gone."""
    try:
        text = Path(f"/proc/{which}/stat").read_text()
    except OSError:
        return None
    return text.rpartition(")")[2].split()  # the command name, in parentheses, may hold spaces


def this_cpu() -> int | None:
    """The CPU the calling thread runs on; None where that is not known."""
    stat = proc_stat("thread-self")
    return int(stat[36]) if stat is not None and len(stat) > 36 else None


def thread_ids(pid: int) -> list[str]:
    """The thread ids of process ``pid`` (``OSError`` once it has exited, or off Linux)."""
    return os.listdir(f"/proc/{pid}/task")
