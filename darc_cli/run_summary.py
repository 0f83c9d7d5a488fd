"""A run's summary in words: its status as a sentence, and its parameter estimates grouped by what the
run's own reference excites (docs/design.md §8), with the one claim the run supports.

Built at print time from summary.json's metrics, the θ̂ trace (errors as shares of each parameter's prior
range θ_max − θ_min, :class:`PriorRangeErrors`) and the identifiability diagnostic of the reference
(:func:`darc_cli.identification.excitation_groups`, the groups ``darc trajectories check`` prints):
summary.json itself is unchanged. Plain data, rendered by :func:`darc_cli.cli.common.print_metrics`
as a table or as JSON (``--json``).
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from darc_cli.config import RunConfig
    from darc_cli.identification import Identifiability

__all__ = ["TOLERANCES", "PriorRangeErrors", "parameter_section", "parameter_unit", "prior_range_rows",
           "run_excitation", "status_sentence"]

#: the summary's settle tolerances (% of a parameter's prior range), loosest first
TOLERANCES = (5, 2)

_WHAT_GROUP_MEANS = {
    "excited": "the path informs these estimates",
    "barely excited": "the path tells little about these: they converge slowly, if at all",
    "not excited": "the path tells nothing about these: their estimates cannot move towards the truth",
    "adapted": "excitation unknown",
}


# --------------------------------------------------------------------------
# the status line
# --------------------------------------------------------------------------


def _kept(steps: int) -> str:
    return f"the folder holds the {steps} steps done" if steps else "nothing was simulated"


def _stop_by_signal(reason: str, steps: int) -> str | None:
    """``interrupted at t = …`` / ``terminated by SIGTERM at t = …`` / ``… before the first step``."""
    m = re.fullmatch(r"(interrupted|terminated by (SIG\w+)) (at t = .*|before the first step)", reason)
    if m is None:
        return None
    how = "interrupted by Ctrl-C" if m.group(2) is None else {
        "SIGTERM": "terminated by SIGTERM (kill or timeout)",
        "SIGHUP": "terminated by SIGHUP (its terminal closed)"}.get(m.group(2), m.group(1))
    if m.group(3) == "before the first step":
        return f"{how} before the first step; nothing was simulated"
    return f"{how} {m.group(3)}; the folder holds every step done"


def status_sentence(summary: dict[str, Any]) -> str:
    """How the run ended, in words: every ``status`` / ``stop_reason`` the loop, the run folder and the readers
    write (darc_cli.loop, darc_cli.runs, darc_cli.compare, darc_cli.recorders.mcap_reader) has its sentence."""
    status, reason = str(summary.get("status", "unknown")), str(summary.get("stop_reason", ""))
    steps = int(summary.get("steps") or 0)
    duration = (summary.get("metrics") or {}).get("duration")
    if reason == "completed":
        simulated = f"{duration:g} s simulated " if isinstance(duration, int | float) else ""
        done = f"completed: {simulated}(all {steps} steps)"
        return done if status == "complete" else f"{done}, but its status is '{status}'"
    signalled = _stop_by_signal(reason, steps)
    if signalled is not None:
        return signalled
    head, _, detail = reason.partition(": ")
    if head == "recording failed":
        return f"completed, but its recording failed: {detail}; summary.json holds the metrics"
    if head == "diverged":
        return f"stopped early: diverged: {detail}; the folder holds the {steps} steps before it"
    if head == "controller failed":
        return f"stopped early: the controller failed: {detail}; {_kept(steps)}"
    if head == "reference infeasible":
        return f"stopped early: the reference turned infeasible: {detail}; {_kept(steps)}"
    if head == "unknown":
        return f"ended without saying how: {detail}"
    if reason.startswith("failed"):
        return f"{reason}; {_kept(0 if reason.startswith('failed before the first step') else steps)}"
    if status == "died" or reason.startswith("died"):
        return f"{reason or 'died'}: the process running it ended before it finished the folder; {_kept(steps)}"
    return f"{status}: {reason}" if reason else status


# --------------------------------------------------------------------------
# the identifiability diagnostic of the run's own reference
# --------------------------------------------------------------------------


def _widths(config: RunConfig, n: int) -> np.ndarray:
    """The run's bound widths θ_max − θ_min (the check's scaling); 1 where a bound is missing or open."""
    lo, hi = config.controller.theta_min, config.controller.theta_max
    if lo is None or hi is None or len(lo) != n or len(hi) != n:
        return np.ones(n)
    width = np.asarray(hi, dtype=float) - np.asarray(lo, dtype=float)
    return np.where(np.isfinite(width) & (width > 0), width, 1.0)


def run_excitation(config: RunConfig, reference: Any) -> Identifiability | None:
    """The diagnostic of ``darc trajectories check`` on the run's own reference (its rate, duration, parameter
    set and bounds): ``W = ∫ Y_dᵀ Y_d dt`` of the rows held whole, or summed block by block from the disk cache
    for a streamed one; None where that would mean computing the reference again (a streamed, uncached one)."""
    from darc_cli.identification import identifiability, identifiability_of, information_matrix
    from darc_cli.reference import BLOCK

    names = tuple(reference.parameter_names)
    if not names or reference.steps == 0:
        return None
    widths = _widths(config, len(names))
    dt = float(reference.dt)
    whole = reference.held()
    if whole is not None:
        return identifiability(whole.Y_d, dt, names, widths)
    if not reference.all_cached():
        return None
    W = np.zeros((len(names), len(names)))
    for k0 in range(0, reference.steps, BLOCK):
        W += information_matrix(reference.rows(k0, k0 + BLOCK).Y_d, dt, widths)
    return identifiability_of(W, names, widths, reference.steps * dt)


# --------------------------------------------------------------------------
# the parameter section
# --------------------------------------------------------------------------


def parameter_unit(name: str) -> str:
    """The unit of a θ entry by its name (docs/design.md §2: payload inertials, viscous and Coulomb friction)."""
    leaf = name.rsplit(".", 1)[-1] if name.startswith("payload.") else name.split(".", 1)[0]
    if leaf == "m":
        return "kg"
    if leaf.startswith("mc_"):
        return "kg·m"
    if leaf.startswith("I_"):
        return "kg·m²"
    return {"fv": "N·m·s/rad", "fc": "N·m"}.get(leaf, "")


def _row(name: str, m: dict[str, Any], ex: Identifiability | None,
         ranges: dict[str, dict[str, float | None]] | None) -> dict[str, Any]:
    """One estimate: its excitation, its error at the end (of its prior range, in its unit, of |θᵢ|) and when it
    settled on the summary's scale (the prior range; the metrics' |θᵢ| scale where no θ̂ trace was at hand)."""
    excitation = None if ex is None else float(ex.relative[ex.names.index(name)])
    if ranges is not None:
        mine = ranges.get(name) or {}
        share = mine.get("error")
        settle = {tol: mine.get(f"settle_{tol}pct_s") for tol in TOLERANCES}
    else:
        share = (m.get("parameter_error_relative") or {}).get(name)
        settle = {tol: (m.get(f"parameter_settle_{tol}pct_s") or {}).get(name) for tol in TOLERANCES}
    return {"name": name, "excitation": excitation, "error_of_scale": share,
            "error_relative": (m.get("parameter_error_relative") or {}).get(name),
            "error": (m.get("parameter_error") or {}).get(name), "unit": parameter_unit(name),
            **{f"settle_{tol}pct_s": settle[tol] for tol in TOLERANCES}}


#: the claim's families, each (its name, whether a name belongs to it)
_FAMILIES: tuple[tuple[str, Callable[[str], bool]], ...] = (
    ("payload mass", lambda n: n == "payload.m"),
    ("first moments", lambda n: n.startswith("payload.mc_")),
    ("inertia", lambda n: n.startswith("payload.I_")),
    ("friction", lambda n: n.startswith(("fv.", "fc."))),
)


def _short(name: str) -> str:
    return name.removeprefix("payload.")


def _pct(x: float | None) -> str:
    return "?" if x is None or x != x else f"{100 * x:.2g} %" if 100 * x < 100 else f"{100 * x:.0f} %"


def _level(rows: list[dict[str, Any]]) -> tuple[int | None, float]:
    """The tightest tolerance every one of ``rows`` settled at, and from when (the latest of them)."""
    for tol in reversed(TOLERANCES):
        times = [r[f"settle_{tol}pct_s"] for r in rows]
        if all(t is not None for t in times):
            return tol, max(times)
    return None, float("nan")


def _family_clause(family: str, rows: list[dict[str, Any]],
                   group_of: dict[str, str]) -> tuple[str, tuple[int | None, float] | None, str]:
    """(the family's words, its level: the tolerance all its informed members settled at (None: not all of them
    settled) with from when (the latest) or else the largest error at the end, and its exceptions)."""
    informed = [r for r in rows if group_of[r["name"]] in ("excited", "adapted")]
    barely = [r for r in rows if group_of[r["name"]] == "barely excited"]
    unexcited = [r for r in rows if group_of[r["name"]] == "not excited"]
    if family == "friction":
        tol = TOLERANCES[0]
        within = sum(r[f"settle_{tol}pct_s"] is not None for r in rows)
        tail = f", {len(unexcited)} not excited" if unexcited else ""
        return f"friction: {within} of {len(rows)} within {tol} %{tail}", None, ""
    if not informed:
        how = ("not excited" if not barely else "barely excited" if not unexcited else "barely or not excited")
        worst = f" (error at the end up to {_pct(max(r['error_of_scale'] or 0.0 for r in barely))})" if barely else ""
        return f"{family} {how} by this path{worst}", None, ""
    notes = [f"{_short(r['name'])} barely excited: {_pct(r['error_of_scale'])}" for r in barely]
    notes += [f"{_short(r['name'])} not excited" for r in unexcited]
    tol, since = _level(informed)
    if tol is None:
        since = max((r["error_of_scale"] for r in informed if r["error_of_scale"] is not None), default=float("nan"))
    return family, (tol, since), "; ".join(notes)


def _claim(groups: dict[str, list[dict[str, Any]]], scale: str) -> str:
    """The one line of what the run shows, family by family (payload mass, first moments, inertia, friction):
    the tolerance of ``scale`` the informed estimates settled at and from when (neighbours at one level in one
    clause), what the path could not inform, and the friction parameters counted (the tables hold the detail)."""
    rows = [r for members in groups.values() for r in members]
    group_of = {r["name"]: g for g, members in groups.items() for r in members}
    clauses: list[str] = []
    pending: list[tuple[str, tuple[int | None, float], str]] = []  # families at one level, said together
    of_scale = f" of {scale}"

    def flush() -> None:
        nonlocal of_scale
        if not pending:
            return
        names = [p[0] for p in pending]
        notes = [p[2] for p in pending if p[2]]
        words = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        whose = of_scale.replace(" their ", " its ") if names == ["payload mass"] else of_scale
        tol = pending[0][1][0]
        if tol is None:  # within no tolerance until the end, for the settle window at least
            worst = max(p[1][1] for p in pending)
            notes.insert(0, f"{'≤ ' if len(names) > 1 else ''}{_pct(worst)}{whose} at the end")
            clauses.append(f"{words} not yet settled ({'; '.join(notes)})")
        else:
            since = max(p[1][1] for p in pending)
            clauses.append(f"{words} within {tol} %{whose} from t = {since:.3g} s"
                           + (f" ({'; '.join(notes)})" if notes else ""))
        of_scale = ""
        pending.clear()

    for family, belongs in _FAMILIES:
        mine = [r for r in rows if belongs(r["name"])]
        if not mine:
            continue
        words, level, notes = _family_clause(family, mine, group_of)
        if level is not None:
            if pending and pending[0][1][0] != level[0]:
                flush()
            pending.append((words, level, notes))
            continue
        flush()
        clauses.append(words)
    flush()
    other = [r["name"] for r in rows if not any(belongs(r["name"]) for _, belongs in _FAMILIES)]
    if other:
        settled = sum(r[f"settle_{TOLERANCES[0]}pct_s"] is not None for r in rows if r["name"] in other)
        clauses.append(f"other parameters: {settled} of {len(other)} within {TOLERANCES[0]} %")
    return "; ".join(clauses) if clauses else "no parameter estimate to judge"


def parameter_section(metrics: dict[str, Any], ex: Identifiability | None,
                      ranges: dict[str, dict[str, float | None]] | None = None) -> dict[str, Any] | None:
    """The estimates of an adapting controller by excitation group, and the claim line; None for a controller
    that does not adapt (no convergence metrics: its θ̂, if any, never moved). ``ranges``
    (:meth:`PriorRangeErrors.rows`) puts errors and settle times on the prior-range scale; without it they are
    the metrics' (of |θᵢ|)."""
    from darc_cli.identification import GROUPS, POOR, UNEXCITED, excitation_groups

    settle = metrics.get("parameter_settle_10pct_s") or {}
    if not settle:
        return None
    names = tuple(settle)
    if ex is not None and ex.names != names:
        ex = None  # the reference's parameters are not the run's (a plugin's own θ): no groups
    if ranges is not None and set(ranges) != set(names):
        ranges = None
    by_group = excitation_groups(ex) if ex is not None else {"adapted": names}
    groups = {g: [_row(n, metrics, ex, ranges) for n in members] for g, members in by_group.items() if members}
    scale = "the prior range" if ranges is not None else "|θ|"
    return {
        "groups": [{"group": g, "meaning": _WHAT_GROUP_MEANS[g], "parameters": rows} for g, rows in groups.items()],
        "claim": _claim(groups, "their prior range" if ranges is not None else "|θ|"),
        "scale": scale,
        "tolerances_pct": list(TOLERANCES),
        "thresholds": {"excited": f"joint information ≥ {POOR:g} of the best-excited parameter's",
                       "not excited": f"≤ {UNEXCITED:g} of it", "groups": list(GROUPS)},
        "excitation_computed": ex is not None,
    }


# --------------------------------------------------------------------------
# errors on the prior-range scale, from the θ̂ trace
# --------------------------------------------------------------------------


class PriorRangeErrors:
    """Each estimate's error as a share of its prior range ``θ_max,ᵢ − θ_min,ᵢ`` (the projection bounds: the
    uncertainty adaptation is there to remove, defined for a parameter whose truth is 0), at the end and when it
    settled within each of :data:`TOLERANCES`. Fed the θ̂ trace block by block (``darc simulate``: it is
    ``record_run``'s ``watch``) or whole (a saved run's); the metrics' own settle clock
    (:class:`~darc_cli.metrics_online.SettleTracker`) on another scale."""

    def __init__(self, names: tuple[str, ...], theta_min: Any, theta_max: Any) -> None:
        from darc_cli.metrics_online import SettleTracker

        self.names = tuple(names)
        lo, hi = np.asarray(theta_min, dtype=float), np.asarray(theta_max, dtype=float)
        width = hi - lo if lo.shape == hi.shape == (len(self.names),) else np.full(len(self.names), np.nan)
        self.usable = np.isfinite(width) & (width > 0)
        self.width = np.where(self.usable, width, np.nan)
        self._settle = SettleTracker(self.names, tuple(tol / 100 for tol in TOLERANCES))
        self._final = np.full(len(self.names), np.nan)

    @property
    def steps(self) -> int:
        return self._settle.n

    def __call__(self, trace: Any, start: int, stop: int) -> None:
        """Control steps ``[start, stop)`` of the loop's trace window (``record_run``'s ``watch``)."""
        a, b = start - trace.k0, stop - trace.k0
        self.add(trace.t[a:b], trace.theta_hat[a:b], trace.theta_true[a:b])

    def add(self, t: np.ndarray, theta_hat: np.ndarray, theta_true: np.ndarray) -> None:
        """The next steps: their times, θ̂ and θ (one row each)."""
        from darc_cli.metrics import relative_parameter_errors

        if not len(t) or not self.names:
            return
        share = relative_parameter_errors(theta_hat, theta_true, self.width, self.width, scale=self.width)
        self._settle.add(np.asarray(t, dtype=float), share)
        self._final = share[-1]

    def rows(self) -> dict[str, dict[str, float | None]] | None:
        """Parameter → ``error`` (share of the range at the end), ``settle_{tol}pct_s``; None for a parameter
        without a finite range; None for no steps."""
        if self.steps == 0:
            return None
        times = self._settle.times()
        out: dict[str, dict[str, float | None]] = {}
        for i, name in enumerate(self.names):
            ok = bool(self.usable[i])
            out[name] = {"error": float(self._final[i]) if ok else None,
                         **{f"settle_{tol}pct_s": times[tol / 100][name] if ok else None for tol in TOLERANCES}}
        return out


def prior_range_rows(t: np.ndarray, theta_hat: np.ndarray, theta_true: np.ndarray, names: tuple[str, ...],
                     theta_min: Any, theta_max: Any) -> dict[str, dict[str, float | None]] | None:
    """:meth:`PriorRangeErrors.rows` of a whole θ̂ trace (a saved run's)."""
    errors = PriorRangeErrors(names, theta_min, theta_max)
    errors.add(t, theta_hat, theta_true)
    return errors.rows()
