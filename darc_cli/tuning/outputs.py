"""What a tune folder holds besides the study (docs/tuning.md §5): ``trials.parquet`` (one row per
trial) and, per controller × robot, the best feasible gains as a config fragment
(``<controller>@<robot>.toml``) that ``darc simulate --config`` and campaigns take as they are.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from darc_cli.config import dump_toml
from darc_cli.tuning.budget import TERMS

__all__ = ["RANDOM_SUFFIX", "best_trial", "config_gains", "fragment_text", "read_trials", "trial_attrs", "trial_rows",
           "write_fragments", "write_trials"]


#: the suffix of a random-search check's study (``pd@ur5/random``), kept in the same study.db
RANDOM_SUFFIX = "/random"


def trial_attrs(trial: Any) -> dict[str, Any]:
    """A trial's attributes with its ``result`` spread out (``reason``, ``objective``, ``feasible``, …)."""
    attrs = dict(trial.user_attrs)
    return attrs | attrs.pop("result", {})


def trial_rows(storage: Any, random: bool = False) -> list[dict[str, Any]]:
    """Every trial of every tuned study in ``storage`` (``random``: of the random-search checks instead), as
    table rows (controller, robot, number, gains, terms…)."""
    import optuna

    rows = []
    for name in optuna.get_all_study_names(storage):
        if name.endswith(RANDOM_SUFFIX) != random:
            continue
        controller, _, robot = name.removesuffix(RANDOM_SUFFIX).partition("@")
        study = optuna.load_study(study_name=name, storage=storage)
        for t in study.get_trials(deepcopy=False):
            a = trial_attrs(t)
            terms = a.get("terms") or {}
            row: dict[str, Any] = {"study": name, "controller": controller, "robot": robot, "number": t.number,
                                   "state": t.state.name, "feasible": bool(a.get("feasible", False)),
                                   "status": ("feasible" if a.get("feasible") else "infeasible")
                                   if t.state.name == "COMPLETE" else t.state.name.lower(),
                                   "objective": a.get("objective"), "position_rms_mm": a.get("position_rms_mm"),
                                   "rotation_rms_mrad": a.get("rotation_rms_mrad"),
                                   "reason": a.get("reason", ""), "defaults": a.get("defaults", ""),
                                   "gains": _json(a.get("gains"))}
            if "delay_margin_s" in a:  # a second objective (objective.delay_margin)
                row["delay_margin_s"] = a["delay_margin_s"]
            row |= {f"param.{k}": float(v) for k, v in t.params.items()}
            row |= {f"budget.{k}": terms.get(k) for k in TERMS}
            row |= {f"constraint.{k}": c for k, c in zip(TERMS, a.get("constraints") or [None] * 4, strict=False)}
            rows.append(row)
    return rows


def _json(value: Any) -> str:
    import json

    return json.dumps(value) if value is not None else ""


def write_trials(rows: list[dict[str, Any]], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    columns = list(dict.fromkeys(k for r in rows for k in r))
    table = pa.Table.from_pylist([{c: r.get(c) for c in columns} for r in rows])
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)


def read_trials(path: Path) -> list[dict[str, Any]]:
    import pyarrow.parquet as pq

    return pq.read_table(path).to_pylist()


def best_trial(rows: list[dict[str, Any]], study: str) -> dict[str, Any] | None:
    """The feasible trial of ``study`` with the lowest objective (the lowest number on a tie)."""
    ok = [r for r in rows if r["study"] == study and r["feasible"] and r["objective"] is not None
          and math.isfinite(r["objective"])]
    return min(ok, key=lambda r: (r["objective"], r["number"])) if ok else None


def config_gains(controller: str, robot: str, gains: dict[str, Any]) -> dict[str, Any]:
    """``[controller]`` keys of searched gains: ``gamma_scale`` becomes ``gamma``, the robot's default Γ scaled."""
    if "gamma_scale" not in gains:
        return gains
    from darc_cli.config import resolve_config

    default = resolve_config(None, {"robot": robot, "controller": {"kind": controller}})[0].controller.gamma or ()
    scale = float(gains["gamma_scale"])
    return {k: v for k, v in gains.items() if k != "gamma_scale"} | {"gamma": [scale * g for g in default]}


def fragment_text(controller: str, robot: str, gains: dict[str, Any], note: str) -> str:
    """A config fragment: the robot and ``[controller]`` kind and gains, with a comment saying where it is from."""
    body = dump_toml({"robot": robot, "controller": {"kind": controller, **gains}})
    return "".join(f"# {line}\n" for line in note.splitlines()) + body


def write_fragments(rows: list[dict[str, Any]], folder: Path, spec_name: str) -> list[Path]:
    """``<controller>@<robot>.toml`` per study with a feasible trial."""
    import json

    written = []
    for study in dict.fromkeys(r["study"] for r in rows):
        best = best_trial(rows, study)
        if best is None:
            continue
        controller, robot = best["controller"], best["robot"]
        note = (f"darc tune {spec_name}: {controller} on {robot}, trial {best['number']}, objective "
                f"{best['objective']:.4g} (feasible under the spec's budget).\n"
                f"darc simulate --config {study}.toml  (other keys come from the robot and scenario)")
        path = folder / f"{study}.toml"
        path.write_text(fragment_text(controller, robot, config_gains(controller, robot, json.loads(best["gains"])),
                                      note), encoding="utf-8")
        written.append(path)
    return written
