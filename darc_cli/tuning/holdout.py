"""The held-out evaluation (docs/tuning.md §5): tuned against default gains of every controller on
cells no study saw, paired across controllers with the campaign report's ratios and bootstrap CIs.

A study's tuned gains are its best feasible trial's (a study with none keeps its defaults, and says
so). Each holdout cell runs every controller twice, tuned and default; a pair is one cell with its
seed, a report cell is robot · scenario · trajectory. ``holdout.parquet`` holds the rows,
``holdout.json`` the statistics.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from darc_cli.campaigns.stats import pair_seed, paired_ratios, ratio_summary
from darc_cli.tuning.cells import cell_task, expand_cells
from darc_cli.tuning.outputs import best_trial, write_trials
from darc_cli.tuning.spec import TuneSpec

__all__ = ["holdout_stats", "run_holdout"]

_KEEP = ("status", "stop_reason", "position_rms_mm", "rotation_rms_mrad", "torque_rms", "torque_rate_rms",
         "saturation_fraction")


def run_holdout(spec: TuneSpec, trials: list[dict[str, Any]], folder: Path, pool: Any) -> dict[str, Any]:
    """Run the holdout cells, write holdout.parquet and holdout.json; returns the statistics."""
    from darc_cli.tuning.study import robot_defaults

    cells = expand_cells(spec.holdout, spec.source, "holdout")
    jobs: list[tuple[str, str, Any, Any]] = []  # (controller, variant, cell, task)
    tuned_from: dict[str, str] = {}
    for study in dict.fromkeys(r["study"] for r in trials):
        controller, _, robot = study.partition("@")
        searched = spec.controllers.get(controller, {})
        d = robot_defaults(robot)
        default = {g: d[g] for g in searched}
        best = best_trial(trials, study)
        tuned = json.loads(best["gains"]) if best else default
        tuned_from[study] = f"trial {best['number']}" if best else "no feasible trial: defaults"
        for cell in (c for c in cells if c.robot == robot):
            jobs.append((controller, "tuned", cell, cell_task(cell, controller, tuned)))
            jobs.append((controller, "default", cell, cell_task(cell, controller, default)))
    results = pool.run([j[3] for j in jobs])
    rows = []
    for (controller, variant, cell, _), row in zip(jobs, results, strict=True):
        rows.append({"controller": f"{controller} {variant}", "law": controller, "variant": variant,
                     "robot": cell.robot, "cell": cell.group, "pair": cell.label} | {k: row.get(k) for k in _KEEP})
    write_trials(rows, folder / "holdout.parquet")
    stats = holdout_stats(rows) | {"tuned_from": tuned_from}
    (folder / "holdout.json").write_text(json.dumps(stats, indent=1) + "\n", encoding="utf-8")
    return stats


def holdout_stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Per cell: tuned/default per controller, and every controller against the reference (darc if tuned,
    else the first), tuned against tuned and default against default."""
    out: dict[str, Any] = {}
    for cell in dict.fromkeys(r["cell"] for r in rows):
        laws = list(dict.fromkeys(r["law"] for r in rows if r["cell"] == cell))
        ref = "darc" if "darc" in laws else laws[0]
        entry: dict[str, Any] = {"reference": ref, "tuned_vs_default": {}, "vs_reference": {}}
        for law in laws:
            r = paired_ratios(rows, cell, f"{law} tuned", f"{law} default")
            entry["tuned_vs_default"][law] = ratio_summary(r, pair_seed(cell, law, "tuned"))
            if law != ref:
                entry["vs_reference"][law] = {
                    v: ratio_summary(paired_ratios(rows, cell, f"{ref} {v}", f"{law} {v}"), pair_seed(cell, law, v))
                    for v in ("tuned", "default")}
        out[cell] = entry
    return {"cells": out}
