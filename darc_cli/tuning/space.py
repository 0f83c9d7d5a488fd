"""A controller's searched gains as Optuna parameters and back (docs/tuning.md §1, "structure").

A six-vector gain searched as ``axes`` is six parameters (``K.x`` … ``K.rz``), as
``position-orientation`` two (``K.pos`` for the three translation rows, ``K.rot`` for the three
rotation rows), as ``scalar`` one (``K``, all six rows); ``k_e`` is one number, and so is
``gamma_scale``, a multiplier on the robot's default Γ (one per adapted parameter: its shape kept).
"""

from __future__ import annotations

import math
from typing import Any

from darc_cli.tuning.spec import SCALARS, GainSearch

__all__ = ["default_params", "distributions", "gains_of", "param_names"]

_AXES = ("x", "y", "z", "rx", "ry", "rz")


def param_names(gain: str, search: GainSearch) -> list[str]:
    if search.structure == "axes":
        return [f"{gain}.{a}" for a in _AXES]
    if search.structure == "position-orientation":
        return [f"{gain}.pos", f"{gain}.rot"]
    return [gain]


def distributions(gains: dict[str, GainSearch]) -> dict[str, Any]:
    """Optuna distributions by parameter name, in the spec's order."""
    from optuna.distributions import FloatDistribution

    out: dict[str, Any] = {}
    for gain, search in gains.items():
        for name, (low, high) in zip(param_names(gain, search), search.bounds(), strict=True):
            out[name] = FloatDistribution(float(low), float(high), log=search.scale == "log")
    return out


def gains_of(params: dict[str, float], gains: dict[str, GainSearch]) -> dict[str, Any]:
    """The ``[controller]`` values of sampled parameters: six-vectors as lists, ``k_e`` a number."""
    out: dict[str, Any] = {}
    for gain, search in gains.items():
        values = [float(params[n]) for n in param_names(gain, search)]
        if gain in SCALARS:
            out[gain] = values[0]
        elif search.structure == "axes":
            out[gain] = values
        elif search.structure == "position-orientation":
            out[gain] = [values[0]] * 3 + [values[1]] * 3
        else:
            out[gain] = values * 6
    return out


def _mean(values: list[float], log: bool) -> float:
    if all(v == values[0] for v in values):  # exactly the default, not its rounded mean
        return values[0]
    if log and min(values) > 0:
        return math.exp(sum(math.log(v) for v in values) / len(values))
    return sum(values) / len(values)


def default_params(defaults: dict[str, Any], gains: dict[str, GainSearch]) -> tuple[dict[str, float], bool]:
    """The parameters nearest a robot's default gains, and whether they are exactly the defaults.

    A group of rows the structure ties together takes its mean (geometric on a log scale); a value
    outside the range is clipped into it. Either makes the enqueued trial 0 "near the defaults".
    """
    params: dict[str, float] = {}
    exact = True
    for gain, search in gains.items():
        value = defaults[gain]
        rows = [float(value)] if gain in SCALARS else [float(v) for v in value]
        groups = {"axes": [[r] for r in rows], "position-orientation": [rows[:3], rows[3:]],
                  "scalar": [rows]}[search.structure] if gain not in SCALARS else [rows]
        for name, group, (low, high) in zip(param_names(gain, search), groups, search.bounds(), strict=True):
            x = _mean(group, search.scale == "log")
            clipped = min(max(x, low), high)
            exact &= clipped == x and all(g == group[0] for g in group)
            params[name] = clipped
    return params, exact
