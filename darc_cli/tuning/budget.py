"""A trial's price (docs/tuning.md §3): its objective over the training cells and its budget terms.

Per training cell the trial must meet: **noise** — its torque-rate RMS (``torque_rate_rms``, under
the cell's own encoder and velocity noise) at most ``noise_multiple`` × the default-gain PD's in
that cell; **saturation** — no saturated step (unless allowed); **robust** — its position RMS in
the cell's robustness variant (actuation delay, estimated velocity) at most ``robust_multiple`` ×
its own nominal RMS there. A run that did not complete (diverged, NaN, a controller error) makes the
trial infeasible with that reason. The terms become Optuna constraints: a value > 0 is violated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from darc_cli.errors import DarcError
from darc_cli.tuning.cells import Cell
from darc_cli.tuning.spec import TuneSpec

__all__ = ["TERMS", "Evaluation", "binding", "check_defaults", "delay_margin", "evaluate"]

#: the budget terms, in the order of the constraints Optuna is told
TERMS = ("noise", "saturation", "robust", "failed")
#: what an infeasible trial is told on a sampler without constraints (CMA-ES): far above any feasible value
PENALTY = 1e6


@dataclass
class Evaluation:
    """What a trial's runs came to."""

    objective: float  # NaN when a run failed
    position: float  # geometric mean of the nominal position RMS (mm)
    rotation: float  # geometric mean of the nominal rotation RMS (mrad)
    terms: dict[str, float]  # worst over cells: noise and robust as ratios, saturation as a fraction
    constraints: list[float]  # per TERMS, > 0 violated
    reason: str = ""
    per_cell: dict[str, dict[str, float]] = field(default_factory=dict)
    margin: float = math.nan  # s, the delay margin (objective.delay_margin): the smallest over the cells

    @property
    def feasible(self) -> bool:
        return all(c <= 0 for c in self.constraints)

    def told(self) -> float:
        """The value a sampler without constraints is told (feasible: the objective)."""
        if self.feasible:
            return self.objective
        base = self.objective if math.isfinite(self.objective) else PENALTY
        return base + PENALTY * (1.0 + sum(max(c, 0.0) for c in self.constraints if math.isfinite(c)))


def _geomean(values: list[float]) -> float:
    if not values or any(not (v > 0) or not math.isfinite(v) for v in values):
        return math.nan
    if len(values) == 1:  # one cell: its RMS itself, not exp(log(·))'s rounding of it
        return values[0]
    return math.exp(sum(math.log(v) for v in values) / len(values))


def _failure(row: dict[str, Any], what: str) -> str | None:
    if row.get("status") != "complete":
        return f"{what}: {row.get('status')}: {row.get('stop_reason', '')}".strip()
    for key in ("position_rms_mm", "torque_rate_rms"):
        value = row.get(key)
        if value is None or not math.isfinite(value):
            return f"{what}: {key} is not finite"
    return None


def _cell_terms(spec: TuneSpec, nominal: dict[str, Any], robust: dict[str, Any] | None,
                reference: float) -> dict[str, float]:
    out = {"noise": nominal.get("torque_rate_rms", math.nan) / reference if reference > 0 else math.nan,
           "saturation": float(nominal.get("saturation_fraction") or 0.0),
           "robust": math.nan}
    if robust is not None and robust.get("status") == "complete":
        out["robust"] = robust["position_rms_mm"] / nominal["position_rms_mm"]
    return out


def _violations(spec: TuneSpec, terms: dict[str, float]) -> dict[str, float]:
    """Per term, > 0 violated (NaN: not known, violated)."""
    b = spec.budget

    def over(x: float, limit: float) -> float:
        return x / limit - 1.0 if math.isfinite(x) else 1.0

    return {"noise": over(terms["noise"], b.noise_multiple),
            "saturation": -1.0 if b.saturation else terms["saturation"],
            "robust": over(terms["robust"], b.robust_multiple) if b.robust else -1.0}


def evaluate(spec: TuneSpec, cells: list[Cell], nominal: list[dict[str, Any]], robust: list[dict[str, Any]] | None,
             reference: dict[str, float]) -> Evaluation:
    """The objective, budget terms and constraints of one gain set's rows on ``cells`` (in cell order)."""
    reasons: list[str] = []
    per_cell: dict[str, dict[str, float]] = {}
    for i, cell in enumerate(cells):
        nom, rob = nominal[i], robust[i] if robust is not None else None
        why = _failure(nom, cell.label) or (_failure(rob, f"{cell.label} (robustness variant)") if rob else None)
        if why:
            reasons.append(why)
        terms = _cell_terms(spec, nom, rob, reference.get(cell.label, math.nan)) if why is None or \
            nom.get("status") == "complete" else {"noise": math.nan, "saturation": math.nan, "robust": math.nan}
        per_cell[cell.label] = terms
    worst = {t: max((c[t] for c in per_cell.values()), key=lambda x: math.inf if math.isnan(x) else x)
             for t in ("noise", "saturation", "robust")}
    v = _violations(spec, worst)
    failed = 1.0 if reasons else 0.0
    constraints = [v["noise"], v["saturation"], v["robust"], failed]
    position = _geomean([r.get("position_rms_mm", math.nan) for r in nominal])
    rotation = _geomean([r.get("rotation_rms_mrad", math.nan) for r in nominal])
    objective = position + spec.objective.orientation_weight * rotation if not reasons else math.nan
    if not reasons:
        broken = [t for t, c in zip(TERMS, constraints, strict=False) if c > 0]
        reasons = [f"over budget: {', '.join(broken)}"] if broken else []
    return Evaluation(objective, position, rotation, worst | {"failed": failed}, constraints, "; ".join(reasons),
                      per_cell)


def binding(spec: TuneSpec, ev: Evaluation) -> str:
    """Which term binds (the one nearest its limit), e.g. ``noise (0.97 of budget)``."""
    b = spec.budget
    share = {"noise": ev.terms["noise"] / b.noise_multiple}
    if b.robust:
        share["robust"] = ev.terms["robust"] / b.robust_multiple
    if not b.saturation and ev.terms["saturation"] > 0:
        return f"saturation ({ev.terms['saturation']:.2%} of steps)"
    term = max(share, key=lambda t: share[t] if math.isfinite(share[t]) else math.inf)
    return f"{term} ({share[term]:.2f} of budget)"


_SAID = {"noise": "the noise budget (torque-rate RMS ≤ {b.noise_multiple:g}× the default PD's)",
         "saturation": "the saturation budget (no saturated step)",
         "robust": "the robustness budget (RMS with {b.robust_delay:g} s delay ≤ {b.robust_multiple:g}× nominal)",
         "failed": "a completed run"}


def check_defaults(spec: TuneSpec, cells: list[Cell], defaults: dict[tuple[str, str], Evaluation]) -> None:
    """Refuse, before any trial, a budget no controller's default gains meet in some training cell."""
    for cell in cells:
        broken: dict[str, list[str]] = {}
        evs = {c: ev for (c, robot), ev in defaults.items() if robot == cell.robot}
        for controller, ev in evs.items():
            terms = ev.per_cell[cell.label]
            v = _violations(spec, terms)
            failed = not all(math.isfinite(terms[t]) for t in ("noise", "saturation"))
            bad = [t for t in ("noise", "saturation", "robust") if v[t] > 0] + (["failed"] if failed else [])
            if not bad:
                break
            for t in bad:
                broken.setdefault(t, []).append(controller)
        else:
            if evs:
                term = max(broken, key=lambda t: len(broken[t]))
                said = _SAID[term].format(b=spec.budget)
                raise DarcError(f"{spec.source}: in training cell {cell.label} no controller's default gains meet "
                                f"{said} ({', '.join(broken[term])} break it)",
                                "loosen that budget term or change the cell")


def delay_margin(spec: TuneSpec, nominal: list[dict[str, Any]], delayed: list[dict[str, Any]]) -> float:
    """The largest tried delay up to which every run survives (completes with a position RMS ≤
    ``robust_multiple`` × its nominal), the smallest over the cells; 0 when the first does not.

    ``delayed`` holds, cell after cell, one row per delay of ``objective.delay_margin``."""
    delays = spec.objective.delay_margin or []
    worst = math.inf
    for i, nom in enumerate(nominal):
        margin = 0.0
        for d, row in zip(delays, delayed[i * len(delays):(i + 1) * len(delays)], strict=True):
            rms, base = row.get("position_rms_mm"), nom.get("position_rms_mm")
            if row.get("status") != "complete" or rms is None or base is None or not math.isfinite(rms) \
                    or not rms <= spec.budget.robust_multiple * base:
                break
            margin = d
        worst = min(worst, margin)
    return worst if math.isfinite(worst) else 0.0

