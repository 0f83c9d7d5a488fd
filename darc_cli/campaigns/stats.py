"""Campaign statistics (docs/design.md §7): per-controller summaries and paired ratios with bootstrap intervals.

The unit of evidence is the per-sample ratio ``RMS_darc / RMS_ref`` of two runs that share
their plant and seed (a *pair*). Ratios are summarized by their geometric mean (ratios
multiply: the mean of ``log r``, exponentiated), a percentile bootstrap 95 % interval of it
(seeded by the cell and reference, so a report is deterministic) and the share of pairs
where DARC's RMS is lower. A pair counts only if both runs completed.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np

from darc_cli.config import CONTROLLERS

__all__ = ["BOOTSTRAP", "cell_stats", "controller_order", "pair_seed", "paired_ratios", "ratio_summary"]

BOOTSTRAP = 4000
METRIC = "position_rms_mm"


def controller_order(names: set[str]) -> list[str]:
    """darc's controllers in their documented order, any other name after."""
    return [c for c in CONTROLLERS if c in names] + sorted(names - set(CONTROLLERS))


def pair_seed(*parts: str) -> int:
    return int.from_bytes(hashlib.sha256("|".join(parts).encode()).digest()[:8], "little")


def paired_ratios(rows: list[dict[str, Any]], cell: str, num: str, den: str, metric: str = METRIC) -> np.ndarray:
    """``metric(num) / metric(den)`` per pair of ``cell`` where both completed, ordered by pair label."""
    by: dict[str, dict[str, dict[str, Any]]] = {}
    for row in rows:
        if row["cell"] == cell and row["controller"] in (num, den):
            by.setdefault(row["pair"], {})[row["controller"]] = row
    out = []
    for pair in sorted(by):
        a, b = by[pair].get(num), by[pair].get(den)
        if a and b and a["status"] == "complete" and b["status"] == "complete":
            out.append(a[metric] / b[metric])
    return np.array(out, dtype=float)


def ratio_summary(ratios: np.ndarray, seed: int) -> dict[str, Any]:
    """Geometric mean, bootstrap 95 % interval, win share (ratio < 1), median, n."""
    n = int(ratios.size)
    if n == 0:
        return {"n": 0, "geomean": math.nan, "low": math.nan, "high": math.nan, "wins": math.nan, "median": math.nan}
    logs = np.log(ratios)
    if n == 1:  # one pair: a ratio, but no spread to draw an interval from
        return {"n": 1, "geomean": float(ratios[0]), "low": math.nan, "high": math.nan,
                "wins": float(ratios[0] < 1.0), "median": float(ratios[0])}
    rng = np.random.default_rng(seed)
    boot = logs[rng.integers(0, n, (BOOTSTRAP, n))].mean(axis=1)
    low, high = np.percentile(boot, [2.5, 97.5])
    return {"n": n, "geomean": float(np.exp(logs.mean())), "low": float(np.exp(low)), "high": float(np.exp(high)),
            "wins": float(np.mean(ratios < 1.0)), "median": float(np.median(ratios))}


def _controller_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    ok = [r for r in runs if r["status"] == "complete"]
    rms = np.array([r[METRIC] for r in ok], dtype=float)

    def mean(name: str) -> float:
        values = [r[name] for r in ok if r.get(name) is not None]
        return float(np.mean(values)) if values else math.nan

    return {
        "runs": len(runs), "failures": len(runs) - len(ok),
        "failure_reasons": sorted({f"{r['status']}: {r.get('stop_reason', '')}" for r in runs
                                   if r["status"] != "complete"}),
        "rms_mean": float(rms.mean()) if rms.size else math.nan,
        "rms_std": float(rms.std(ddof=1)) if rms.size > 1 else math.nan,  # one run has no spread: "–", not 0
        "rms_median": float(np.median(rms)) if rms.size else math.nan,
        "rms_p95": float(np.percentile(rms, 95)) if rms.size else math.nan,
        "max_error": max((r["position_max_mm"] for r in ok), default=math.nan),
        "rotation_rms": mean("rotation_rms_mrad"), "torque_rms": mean("torque_rms"),
        "saturation": mean("saturation_fraction"),
    }


def cell_stats(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per cell: a summary per controller and, for DARC against every other controller, the paired ratios."""
    out: dict[str, dict[str, Any]] = {}
    for cell in sorted({r["cell"] for r in rows}):
        runs = [r for r in rows if r["cell"] == cell]
        controllers = controller_order({r["controller"] for r in runs})
        stats = {c: _controller_summary([r for r in runs if r["controller"] == c]) for c in controllers}
        ratios = {}
        if "darc" in controllers:
            for ref in (c for c in controllers if c != "darc"):
                values = paired_ratios(rows, cell, "darc", ref)
                ratios[ref] = ratio_summary(values, pair_seed(cell, ref)) | {"values": values.tolist()}
        out[cell] = {"controllers": stats, "ratios": ratios}
    return out
