"""A window of a run's per-step inputs: control steps ``[k0, k1)`` (streaming runs).

The loop, the recorders and the metrics see a run window by window, so a run of any length
holds a bounded amount of memory. What a window carries is what the run reads per step
besides the state: the reference rows (docs/design.md §3: ``q_d, Y_d, F_nom,d`` …), the plant's
value of the adapted parameters and the EE wrench ``d`` of Eq. 1.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np

from darc_cli.reference import DesiredTrajectory

__all__ = ["InputWindow", "desired_rows"]


@dataclass(frozen=True)
class InputWindow:
    """Rows ``[k0, k1)`` of a run's inputs; row ``i`` is control step ``k0 + i``."""

    k0: int
    desired: DesiredTrajectory  # the reference's rows k0 … k1 − 1
    theta_true: np.ndarray  # (n, p) the plant's value of the adapted parameters
    d: np.ndarray  # (n, 6) the EE wrench (N, N·m, world frame)

    @property
    def k1(self) -> int:
        return self.k0 + self.desired.steps


def desired_rows(desired: DesiredTrajectory, k0: int, k1: int) -> DesiredTrajectory:
    """Rows ``[k0, k1)`` of a reference held whole (views: nothing is copied)."""
    arrays = {f.name: getattr(desired, f.name)[k0:k1] for f in fields(desired)
              if isinstance(getattr(desired, f.name), np.ndarray)}
    return replace(desired, **arrays)
