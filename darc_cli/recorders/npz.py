"""``trace.npz``: every trace array, NumPy's own format (optional, ``darc simulate --npz``).

Keys are the :class:`darc_cli.loop.Trace` fields (one row per control step,
SI, world frame) plus ``p_d``, ``R_d``, ``xd_dot`` of the reference and
``parameter_names``, ``theta_min``, ``theta_max``. ``np.load(path)`` reads it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from darc_cli.config import RunConfig
from darc_cli.loop import Trace
from darc_cli.recorders import RunContext
from darc_cli.recorders.rows import REFERENCE_FIELDS, TRACE_FIELDS, block_rows, row_shapes

__all__ = ["NpzRecorder"]


class NpzRecorder:
    """Keeps a copy of every step it is given (the archive is written whole at the end: its size,
    unlike the other recorders', grows with the run) and writes ``trace.npz`` at the end."""

    filename = "trace.npz"

    def estimate_bytes(self, config: RunConfig) -> float:
        """Bytes trace.npz may take: every recorded double, uncompressed (the most it can be)."""
        return 8.0 * (150 + 2 * len(config.controller.theta_min or ())) * config.steps()

    def start(self, ctx: RunContext) -> None:
        self.ctx = ctx
        self.parts: list[dict[str, np.ndarray]] = []

    def write(self, trace: Trace, start: int, stop: int) -> None:
        if stop > start:
            self.parts.append({name: np.array(x) for name, x in block_rows(trace, slice(start, stop)).items()})

    def finish(self, trace: Trace, summary: dict[str, Any]) -> None:
        shapes = row_shapes(len(trace.parameter_names))
        dtypes = {"saturated": bool}
        arrays = {name: (np.concatenate([part[name] for part in self.parts]) if self.parts
                         else np.zeros((0, *shapes[name]), dtype=dtypes.get(name, float)))
                  for name in (*TRACE_FIELDS, *REFERENCE_FIELDS)}
        self.parts = []
        arrays |= {
            "parameter_names": np.array(trace.parameter_names, dtype=str),
            "theta_min": trace.theta_min,
            "theta_max": trace.theta_max,
        }
        np.savez_compressed(self.ctx.folder / self.filename, **arrays)
