"""A run read back from its files: :class:`RunData`, and the events every recorder writes alike.

``read_mcap`` (:mod:`darc_cli.recorders.mcap_reader`) returns a :class:`RunData`; the Rerun
writer (:mod:`darc_cli.recorders.rerun`) draws from a live trace or from a
:class:`RunData` through the same code. The arrays are keyed like the
:class:`darc_cli.loop.Trace` fields (one row per recorded control step, SI, world
frame), plus the reference ``p_d``, ``R_d``, ``xd_dot`` at the same steps
(:data:`~darc_cli.recorders.rows.TRACE_FIELDS`, :data:`~darc_cli.recorders.rows.REFERENCE_FIELDS`).

Events (:func:`scenario_events`, :func:`saturation_events`, :func:`stop_event`) are
computed here once, so the MCAP ``/events`` channel and the Rerun text log say the
same thing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "Event",
    "RunData",
    "quaternions",
    "saturation_events",
    "scenario_events",
    "stop_event",
    "stop_reason_of",
]


@dataclass(frozen=True)
class Event:
    """A moment worth a line in a log: ``kind`` is ``payload``, ``disturbance``, ``saturation`` or ``stop``."""

    t: float  # sim time, s
    kind: str
    text: str
    level: str = "info"  # info | warning | error


@dataclass
class RunData:
    """Everything a run folder's MCAP holds, as NumPy arrays and plain values."""

    arrays: dict[str, np.ndarray]  # TRACE_FIELDS + REFERENCE_FIELDS, one row per recorded step
    parameter_names: tuple[str, ...]
    theta_min: np.ndarray
    theta_max: np.ndarray
    joint_names: tuple[str, ...]
    tau_max: np.ndarray  # N·m, the actuator limits the plant saturates at
    config_toml: str
    urdf: str  # the URDF text the run used
    urdf_name: str
    metadata: dict[str, str]  # the ``darc`` metadata record: run id, robot, controller, versions, ...
    events: list[Event] = field(default_factory=list)
    stop_reason: str = "unknown"
    complete: bool = True  # False: the file was cut short and this is what could be salvaged
    problem: str | None = None  # why it is incomplete
    summary: dict[str, Any] = field(default_factory=dict)  # summary.json as of the end of the run
    decimate: int = 1  # every how many control steps a row was recorded

    def __getattr__(self, name: str) -> np.ndarray:
        # run.q, run.p_d, ... like a Trace (only called for names that are not attributes)
        arrays = self.__dict__.get("arrays", {})
        if name in arrays:
            return arrays[name]
        raise AttributeError(name)

    @property
    def steps(self) -> int:
        """Recorded rows (control steps / ``decimate``)."""
        return int(self.arrays["t"].shape[0])

    @property
    def run_id(self) -> str:
        return self.metadata.get("run_id", "")

    @property
    def config(self) -> dict[str, Any]:
        """The resolved config as a dict (``config.toml`` of the run)."""
        from darc_cli.schema import parse_toml  # pydantic: not in a writer process, which never reads a config

        return parse_toml(self.config_toml, f"the config of run {self.run_id!r}") if self.config_toml else {}

    @property
    def completed(self) -> bool:
        return self.stop_reason == "completed"


# --------------------------------------------------------------------------
# events, derived once for every recorder
# --------------------------------------------------------------------------


def scenario_events(config: dict[str, Any], t0: float, t1: float) -> list[Event]:
    """Events the config schedules in ``[t0, t1)``: payload pick/place, disturbance start/end.

    ``config`` is the resolved config as a dict (``RunConfig.model_dump()`` or the parsed
    ``config.toml``).
    """
    out: list[Event] = []
    plant = config.get("plant", {})
    payload = plant.get("payload", {})
    mass = float(payload.get("mass") or 0.0)
    if mass > 0:
        pick, place = payload.get("pick_time"), payload.get("place_time")
        if pick is not None and t0 <= pick < t1:
            out.append(Event(float(pick), "payload", f"payload of {mass:g} kg picked (attached to the last link)"))
        if place is not None and t0 <= place < t1:
            out.append(Event(float(place), "payload", f"payload of {mass:g} kg placed (released)"))
    dist = config.get("disturbance", {})
    kind = dist.get("kind", "none")
    if kind != "none":
        start = float(dist.get("start", 0.0))
        if t0 <= start < t1:
            wrench = ", ".join(f"{x:g}" for x in dist.get("wrench", ()))
            out.append(Event(start, "disturbance", f"{kind} disturbance starts (wrench [{wrench}] N, N·m)"))
        duration = dist.get("duration")
        if duration is not None and t0 <= start + duration < t1:
            out.append(Event(start + float(duration), "disturbance", f"{kind} disturbance ends"))
    out.sort(key=lambda ev: ev.t)
    return out


def saturation_events(t: np.ndarray, saturated: np.ndarray, before: bool) -> list[Event]:
    """Saturation start/stop events in one block of rows; ``before`` is the state just before it."""
    sat = np.asarray(saturated, dtype=bool)
    if sat.size == 0:
        return []
    prev = np.concatenate(([before], sat[:-1]))
    out = []
    for k in np.flatnonzero(sat != prev):
        if sat[k]:
            out.append(Event(float(t[k]), "saturation", "actuator saturation starts", "warning"))
        else:
            out.append(Event(float(t[k]), "saturation", "actuator saturation ends"))
    return out


def stop_event(t: float, stop_reason: str) -> Event:
    """The last event of every run: why it stopped (completed / interrupted / diverged: reason)."""
    if stop_reason == "completed":
        return Event(t, "stop", "run completed")
    level = "error" if stop_reason.startswith(("diverged", "failed")) else "warning"
    return Event(t, "stop", f"run stopped: {stop_reason}", level)


def stop_reason_of(event: Event) -> str:
    """Inverse of :func:`stop_event`: the trace's ``stop_reason`` from the stop event's text."""
    if event.text == "run completed":
        return "completed"
    return event.text.removeprefix("run stopped: ")


def quaternions(R: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w), w ≥ 0, of a stack of rotation matrices (Shepperd's method)."""
    R = np.asarray(R, dtype=float).reshape(-1, 3, 3)
    m00, m11, m22 = R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]
    tr = m00 + m11 + m22
    cand = np.stack([tr, m00, m11, m22], axis=1)
    best = np.argmax(cand, axis=1)
    q = np.empty((R.shape[0], 4))
    r = np.sqrt(np.maximum(1.0 + 2.0 * cand[np.arange(R.shape[0]), best] - tr, 1e-300))
    s = 0.5 / r
    d = (R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1])
    o = (R[:, 0, 1] + R[:, 1, 0], R[:, 0, 2] + R[:, 2, 0], R[:, 1, 2] + R[:, 2, 1])
    for i, (x, y, z, w) in enumerate(
        (
            (d[0] * s, d[1] * s, d[2] * s, 0.5 * r),  # w largest
            (0.5 * r, o[0] * s, o[1] * s, d[0] * s),  # x largest
            (o[0] * s, 0.5 * r, o[2] * s, d[1] * s),  # y largest
            (o[1] * s, o[2] * s, 0.5 * r, d[2] * s),  # z largest
        )
    ):
        sel = best == i
        q[sel] = np.stack([x[sel], y[sel], z[sel], w[sel]], axis=1)
    q *= np.where(q[:, 3:] < 0, -1.0, 1.0)
    return q
