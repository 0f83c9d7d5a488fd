"""DARC's per-axis robust gain (docs/design.md §3, Eq. 7): what ``h²/4ε`` is on each reference sample.

The controller (:class:`darc_cli.control.builtin.DARC`) feeds it back and the convergence prediction
(:func:`darc_cli.identification.robot_prediction`) folds it into the effective gain ``K_eff``: one
function below both, so the two can never disagree about the gain.
"""

from __future__ import annotations

import numpy as np

__all__ = ["robust_gains"]


def robust_gains(
    Y_d: np.ndarray, theta_min: np.ndarray, theta_max: np.ndarray, delta_d: np.ndarray, epsilon: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis robust gain ``h_i² / (4 ε_i)`` and the bound ``h`` for every reference sample.

    ``h_i = |Y_d,i| (θ_max − θ_min) + δ_d,i`` bounds ``|(−Y_d θ̃ + d)_i|`` exactly over the
    box ``θ ∈ [θ_min, θ_max]`` and ``|d_i| ≤ δ_d,i`` (it is the box's support function).
    With ``F_s2,i = h_i²/(4ε_i) s_i``:

    (ii) ``sᵀ F_s2 = Σ h_i²/(4ε_i) s_i² ≥ 0``;
    (i)  ``sᵀ(−F_s2 − Y_d θ̃ + d) ≤ Σ(−h_i²/(4ε_i) s_i² + h_i |s_i|) ≤ Σ ε_i = ε``
         (each term is a downward parabola in ``|s_i|`` with maximum ε_i).

    This per-axis form of docs/design.md §3's ``(h²/4ε) s`` keeps a separate ε for the
    translational (N) and rotational (N·m) rows, whose inertias differ by two orders
    of magnitude; the scalar form would force the rotational loop unstable at 1 kHz
    or the translational one weak.
    """
    h = np.abs(Y_d) @ (theta_max - theta_min) + delta_d
    return h * h / (4.0 * epsilon), h
