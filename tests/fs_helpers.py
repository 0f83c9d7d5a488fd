"""Real small file systems for the tests that fill a disk or make it read-only (they need root)."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest


@contextmanager
def tmpfs(where: Path, size: str) -> Iterator[Path]:
    """A real small file system: a tmpfs of ``size`` at ``where`` (skipped without root); unmounted afterwards."""
    where.mkdir()
    if os.geteuid() != 0 or subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)],
                                           capture_output=True).returncode != 0:
        pytest.skip("needs root to mount a small tmpfs")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)


def remount(where: Path, options: str) -> None:
    """Change a mounted tmpfs (``size=64M``, ``ro``) in place, its files kept."""
    subprocess.run(["mount", "-o", f"remount,{options}", str(where)], check=True, capture_output=True)
