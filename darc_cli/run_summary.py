"""A run's summary in words: its status as a sentence, and its parameter estimates grouped by what the
run's own reference excites (docs/design.md §8), with the one claim the run supports.

Built at print time from summary.json's metrics and the identifiability diagnostic of the reference
(:func:`darc_cli.identification.excitation_groups`, the groups ``darc trajectories check`` prints):
summary.json itself is unchanged. Plain data, rendered by :func:`darc_cli.cli.common.print_metrics`
as a table or as JSON (``--json``).
"""

from __future__ import annotations

import re
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from darc_cli.config import RunConfig
    from darc_cli.identification import Identifiability

__all__ = ["TOLERANCES", "parameter_section", "parameter_unit", "run_excitation", "status_sentence"]

#: the settle tolerances of the metrics (``parameter_settle_{10,5,2}pct_s``), loosest first
TOLERANCES = (10, 5, 2)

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


def _row(name: str, m: dict[str, Any], ex: Identifiability | None) -> dict[str, Any]:
    settle = {tol: (m.get(f"parameter_settle_{tol}pct_s") or {}).get(name) for tol in TOLERANCES}
    excitation = None if ex is None else float(ex.relative[ex.names.index(name)])
    return {"name": name, "excitation": excitation,
            "error_relative": (m.get("parameter_error_relative") or {}).get(name),
            "error": (m.get("parameter_error") or {}).get(name), "unit": parameter_unit(name),
            **{f"settle_{tol}pct_s": settle[tol] for tol in TOLERANCES}}


#: how the claim names a family of parameters: (prefix, its name when whole, its name before a subset)
_FAMILIES = (("payload.m", "payload mass", "payload mass"), ("payload.mc_", "payload first moments", "first moments"),
             ("payload.I_", "payload inertia", "inertia"), ("fv.", "viscous friction", "viscous friction of"),
             ("fc.", "Coulomb friction", "Coulomb friction of"))


def _in(name: str, prefix: str) -> bool:
    return name == prefix if not prefix.endswith(("_", ".")) else name.startswith(prefix)


def _family(name: str) -> int:
    return next((i for i, (prefix, _, _) in enumerate(_FAMILIES) if _in(name, prefix)), len(_FAMILIES))


def _short(name: str) -> str:
    leaf = name.removeprefix("payload.").split(".", 1)[-1]
    return leaf.removesuffix("_joint")


def _words(names: list[str], all_names: tuple[str, ...]) -> str:
    """``payload inertia`` for the whole family, ``first moment mc_x, mc_z`` for part of it."""
    parts = []
    for i in sorted({_family(n) for n in names}):
        mine = [n for n in names if _family(n) == i]
        if i == len(_FAMILIES):
            parts.append(", ".join(mine))
            continue
        prefix, whole, some = _FAMILIES[i]
        family = [n for n in all_names if _in(n, prefix)]
        some = some.removesuffix("s") if len(mine) == 1 and some.endswith("moments") else some
        parts.append(whole if len(mine) == len(family) else f"{some} {', '.join(_short(n) for n in mine)}")
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def _settled(rows: list[dict[str, Any]]) -> str:
    """``within 10 % from t = 1.13 s, 5 % from t = 12.9 s``: each tolerance every one of ``rows`` keeps."""
    spans = [f"{tol} % from {max(r[f'settle_{tol}pct_s'] for r in rows):.3g} s" for tol in TOLERANCES
             if all(r[f"settle_{tol}pct_s"] is not None for r in rows)]
    return "within " + ", ".join(spans).replace("from ", "from t = ", 1)


def _claim(groups: dict[str, list[dict[str, Any]]], names: tuple[str, ...]) -> str:
    """The one line of what the run shows: which estimates converged (family by family), which did not
    although the path excites them, and which the path could not inform."""
    informed = groups.get("excited", []) + groups.get("adapted", [])
    converged = [r for r in informed if r["settle_10pct_s"] is not None]
    clauses = []
    for i in sorted({_family(r["name"]) for r in converged}):
        rows = [r for r in converged if _family(r["name"]) == i]
        clauses.append(f"{_words([r['name'] for r in rows], names)} {_settled(rows)}")
    open_ = [r["name"] for r in informed if r["settle_10pct_s"] is None]
    if open_:
        clauses.append(f"not yet within 10 %: {_words(open_, names)}")
    if groups.get("barely excited"):
        clauses.append(f"barely excited by this path: {_words([r['name'] for r in groups['barely excited']], names)}")
    if groups.get("not excited"):
        clauses.append(f"not excited by this path: {_words([r['name'] for r in groups['not excited']], names)}")
    return "; ".join(clauses) if clauses else "no parameter estimate to judge"


def parameter_section(metrics: dict[str, Any], ex: Identifiability | None) -> dict[str, Any] | None:
    """The estimates of an adapting controller by excitation group, and the claim line; None for a controller
    that does not adapt (no convergence metrics: its θ̂, if any, never moved)."""
    from darc_cli.identification import GROUPS, POOR, UNEXCITED, excitation_groups

    settle = metrics.get("parameter_settle_10pct_s") or {}
    if not settle:
        return None
    names = tuple(settle)
    if ex is not None and ex.names != names:
        ex = None  # the reference's parameters are not the run's (a plugin's own θ): no groups
    by_group = excitation_groups(ex) if ex is not None else {"adapted": names}
    groups = {g: [_row(n, metrics, ex) for n in members] for g, members in by_group.items() if members}
    return {
        "groups": [{"group": g, "meaning": _WHAT_GROUP_MEANS[g], "parameters": rows} for g, rows in groups.items()],
        "claim": _claim(groups, names),
        "thresholds": {"excited": f"joint information ≥ {POOR:g} of the best-excited parameter's",
                       "not excited": f"≤ {UNEXCITED:g} of it", "groups": list(GROUPS)},
        "excitation_computed": ex is not None,
    }
