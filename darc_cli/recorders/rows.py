"""The row layout every recorder shares: which fields a recorded row holds, and blocks of them.

A recorded row is one control step: the :class:`darc_cli.loop.Trace` fields plus the
reference ``p_d``, ``R_d``, ``xd_dot`` at that step (SI, world frame). Recorders take
blocks of at most :data:`BLOCK_ROWS` rows from the trace window (:func:`block_rows`)
with the events of their time span (:func:`block_events`), so every file says the
same thing about the same steps (docs/design.md §5–§6).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from darc_cli.recorders.rundata import Event, saturation_events, scenario_events

if TYPE_CHECKING:  # the writer processes import this module without the simulation stack
    from darc_cli.loop import Trace
    from darc_cli.recorders import RunContext

__all__ = [
    "BLOCK_ROWS",
    "REFERENCE_FIELDS",
    "TRACE_FIELDS",
    "Rows",
    "block_events",
    "block_rows",
    "context_metadata",
    "measured_bytes",
    "row_shapes",
    "view_setup",
]

#: Rows per block: the run driver streams blocks of this many control steps, the MCAP writer
#: makes a chunk of each, the Rerun writer a segment, and a writer process's shared-memory slot holds one.
BLOCK_ROWS = 1000

#: One block of recorded rows: field name → array with one row per recorded step.
Rows = dict[str, np.ndarray]

#: Per-step arrays of :class:`darc_cli.loop.Trace`, in its order.
TRACE_FIELDS = (
    "t", "q", "v", "p", "R", "q_meas", "v_meas", "tau_cmd", "tau", "saturated",
    "F", "F_a", "F_s1", "F_s2", "e", "e_dot", "s", "theta_hat", "theta_true", "d",
)
#: Reference arrays recorded beside the trace (from :class:`darc_cli.reference.DesiredTrajectory`).
REFERENCE_FIELDS = ("p_d", "R_d", "xd_dot")
_SIX = ("q", "v", "q_meas", "v_meas", "tau_cmd", "tau", "F", "F_a", "F_s1", "F_s2", "e", "e_dot", "s", "d", "xd_dot")


def context_metadata(ctx: RunContext) -> dict[str, str]:
    """Run facts shared by the MCAP ``darc`` metadata record and the Rerun run properties."""
    cfg = ctx.config
    return {"run_id": ctx.run_id, "robot": ctx.robot.name, "controller": ctx.controller, "trajectory": cfg.trajectory,
            "scenario": cfg.scenario, "seed": str(cfg.seed), "rate_hz": f"{cfg.rate:g}",
            **{f"version.{k}": v for k, v in ctx.versions.items()}}


def row_shapes(n_theta: int) -> dict[str, tuple[int, ...]]:
    """Shape of one row of each recorded field (TRACE_FIELDS + REFERENCE_FIELDS)."""
    shapes: dict[str, tuple[int, ...]] = {"t": (), "saturated": (), "p": (3,), "R": (3, 3), "p_d": (3,),
                                           "R_d": (3, 3), "theta_hat": (n_theta,), "theta_true": (n_theta,)}
    return shapes | dict.fromkeys(_SIX, (6,))


def block_rows(trace: Trace, rows: slice) -> dict[str, np.ndarray]:
    """The recorded fields of control steps ``rows`` (``range(start, stop, step)``, steps of the run) of a
    live run: views into the trace window (row = step − ``trace.k0``) and its input window's reference."""
    window = trace.window
    if window is None:
        raise ValueError("the trace has no input window (its reference rows)")
    here = slice(rows.start - trace.k0, rows.stop - trace.k0, rows.step)
    there = slice(rows.start - window.k0, rows.stop - window.k0, rows.step)
    if here.start < 0 or there.start < 0:
        raise ValueError(f"step {rows.start} is before the trace window (step {trace.k0} on)")
    out = {name: getattr(trace, name)[here] for name in TRACE_FIELDS}
    return out | {name: getattr(window.desired, name)[there] for name in REFERENCE_FIELDS}


def block_events(config: dict[str, Any], dt: float, trace: Trace, k0: int, k1: int,
                 saturated: bool) -> tuple[list[Event], bool]:
    """Scenario and saturation events of control steps ``[k0, k1)`` (in the trace window) in time order,
    and the saturation state after them (``saturated``: the state before)."""
    a, b = k0 - trace.k0, k1 - trace.k0
    events = scenario_events(config, k0 * dt, k1 * dt)
    events += saturation_events(trace.t[a:b], trace.saturated[a:b], saturated)
    events.sort(key=lambda ev: ev.t)
    return events, bool(trace.saturated[b - 1]) if k1 > k0 else saturated


def measured_bytes(table: dict[float, float], rows_per_s: float, seconds: float, fixed: float,
                   margin: float = 1.15) -> float:
    """A file's size from its measured bytes per second at a few recorded-row rates (``table``: rows per
    second → bytes per second), interpolated linearly between them and at the nearest end's bytes per
    row outside, times ``seconds``, plus ``fixed`` bytes (meshes, attachments), with ``margin`` to spare."""
    rates = sorted(table)
    if rows_per_s <= rates[0]:
        per_s = table[rates[0]] * rows_per_s / rates[0]
    elif rows_per_s >= rates[-1]:
        per_s = table[rates[-1]] * rows_per_s / rates[-1]
    else:
        per_s = float(np.interp(rows_per_s, rates, [table[r] for r in rates]))
    return margin * per_s * seconds + fixed


def view_setup(robot: Any, desired_path: Callable[[int], np.ndarray] | np.ndarray, rate: float, decimate: int,
               view_hz: float) -> dict[str, Any]:
    """Plain data for the 3-D view (:class:`~darc_cli.recorders.foxglove_view.View`, in the writer process):
    here, so the simulating process builds it without the view's protobuf schemas. ``desired_path(every)``
    gives the desired EE positions at every ``every``-th step (``Prepared.desired_path``); an array
    is the whole ``p_d``."""
    every = max(1, round(rate / (decimate * view_hz)))
    path = (desired_path(decimate * every) if callable(desired_path)
            else np.asarray(desired_path, dtype=float)[:: decimate * every])
    return {"urdf": str(robot.urdf_path), "package_dirs": [str(d) for d in robot.package_dirs], "rate": rate,
            "decimate": decimate, "view_hz": view_hz,
            # an array, not nested lists: 24 bytes a point instead of ≈ 150 (an hour at 100 Hz: 9 MB, not 55)
            "desired_path": np.array(np.asarray(path, dtype=float), dtype=float)}
