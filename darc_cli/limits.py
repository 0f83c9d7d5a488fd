"""How big a thing darc agrees to build: what a config or file asks to hold is checked against this
machine's memory before anything is allocated, run or created, and refused in one line naming its size.

Half of the physical memory is the limit, as for a reference held whole
(:func:`~darc_cli.reference.reference_samples`) and a kept trace (``simulate(keep_trace=True)``).
"""

from __future__ import annotations

import math
import os

from darc_cli.errors import DarcError

__all__ = ["check_memory", "machine_memory"]


def machine_memory() -> int | None:
    """Physical memory in bytes, None where the system does not say."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def check_memory(need: float, what: str, fix: str) -> None:
    """Refuse ``what`` (e.g. "plant.actuation_delay = 1e+06 s at 1000 Hz holds 1e+09 commands and") if
    ``need`` bytes would not fit in half of this machine's memory (or is not finite)."""
    have = machine_memory()
    if math.isfinite(need) and (have is None or need <= 0.5 * have):
        return
    have_text = f"this machine's {have / 2**30:.0f} GiB" if have is not None else "any machine's memory"
    need_text = f"≈ {need / 2**30:.3g} GiB" if math.isfinite(need) else "unbounded memory"
    raise DarcError(f"{what} needs {need_text}, more than half of {have_text}", fix)
