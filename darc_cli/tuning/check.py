"""The random-search check of a tuned folder (docs/tuning.md §7): are the tuned gains really good?

For every study of a finished tune folder, a plain random search (Optuna's RandomSampler, seeded)
of ``factor`` × as many trials as the study holds, over the same space and under the same budget
(the same training cells, robustness variant and default-PD reference, read from the folder), is
stored beside it in the folder's ``study.db`` as ``<study>/random``. The tuned value passes when
the random search's best feasible objective is not below ``(1 − tolerance)`` × the tuned one:
random finds nothing better by more than ``tolerance``. ``random.parquet`` holds its trials,
``check.json`` the verdicts; the report shows them ("Search check").
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from darc_cli.errors import DarcError
from darc_cli.tuning.outputs import RANDOM_SUFFIX, best_trial, trial_rows, write_trials
from darc_cli.tuning.pool import TrialPool
from darc_cli.tuning.spec import TuneSpec, random_defining, spec_difference, spec_hash, study_defining
from darc_cli.tuning.study import (
    DB,
    Plan,
    Progress,
    Study,
    directions,
    drive,
    fail_running,
    open_storage,
    plans,
    storage_errors,
)

__all__ = ["CHECK", "FACTOR", "TOLERANCE", "check_rows", "read_folder", "run_check"]

CHECK = "check.json"
FACTOR = 4
TOLERANCE = 0.05


def read_folder(folder: Path) -> tuple[TuneSpec, dict[str, float]]:
    """The spec and the default-PD reference a tune folder was made with (refusing a folder that is none)."""
    missing = [n for n in ("spec.json", "defaults.json", DB) if not (folder / n).is_file()]
    if missing:
        raise DarcError(f"{folder} is not a tune folder (no {missing[0]})", "give the folder darc tune run wrote")
    spec = TuneSpec.model_validate(json.loads((folder / "spec.json").read_text(encoding="utf-8")))
    reference = json.loads((folder / "defaults.json").read_text(encoding="utf-8"))["reference_torque_rate_rms"]
    return spec, {k: float(v) for k, v in reference.items()}


def _open_random(spec: TuneSpec, plan: Plan, storage: Any, target: int) -> Study:
    import optuna

    name = plan.name + RANDOM_SUFFIX
    study = optuna.create_study(storage=storage, study_name=name, directions=directions(spec),
                                sampler=optuna.samplers.RandomSampler(), load_if_exists=True)
    stored = study.user_attrs.get("spec")
    if stored is None:
        study.set_user_attr("spec", study_defining(spec))
        study.set_user_attr("spec_hash", spec_hash(spec))
        study.set_user_attr("check_of", plan.name)
    else:
        # how the tuned study samples is not the random search's business: a check made for another sampler
        # setting of the same space, cells and budget holds the same random trials
        diff = spec_difference(random_defining(stored), random_defining(json.loads(json.dumps(study_defining(spec)))))
        if diff:
            raise DarcError(f"{storage.url}: study {name} comes from another spec ({diff})",
                            "move study.db away, or tune into another folder")
    fail_running(study)
    return Study(plan, study, target, random=True, name=name)


def run_check(folder: Path, pool: TrialPool, *, factor: int = FACTOR, tolerance: float = TOLERANCE,
              only: list[str] | None = None,
              on_progress: Callable[[Progress], None] | None = None) -> dict[str, Any]:
    """Random-search every study of ``folder`` (``only``: those named) to ``factor`` × its trials; write
    random.parquet, check.json (the verdicts of every study with random trials so far)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    spec, reference = read_folder(folder)
    with storage_errors(folder):
        storage = open_storage(folder)
        names = set(optuna.get_all_study_names(storage))
        _, studies = plans(spec)
        unknown = sorted(set(only or []) - {p.name for p in studies})
        if unknown:
            raise DarcError(f"--study {unknown[0]} is not a study of {folder}",
                            f"give one of {', '.join(p.name for p in studies)}")
        studies = [p for p in studies if not only or p.name in only]
        opened = []
        for plan in studies:
            if plan.name not in names:
                raise DarcError(f"{folder / DB} has no study {plan.name}", f"run darc tune run on the spec first "
                                f"(it holds: {', '.join(sorted(n for n in names if not n.endswith(RANDOM_SUFFIX)))})")
            tuned = optuna.load_study(study_name=plan.name, storage=storage)
            done = sum(1 for t in tuned.get_trials(deepcopy=False) if t.state.name == "COMPLETE")
            opened.append(_open_random(spec, plan, storage, factor * done))
        told = drive(opened, spec, pool, reference, on_progress)
        random_rows = trial_rows(storage, random=True)
        write_trials(random_rows, folder / "random.parquet")
        out = {"factor": factor, "tolerance": tolerance, "told": told,
               "studies": check_rows(trial_rows(storage), random_rows, tolerance)}
    (folder / CHECK).write_text(json.dumps(out, indent=1) + "\n", encoding="utf-8")
    return out


def _best(rows: list[dict[str, Any]], study: str) -> tuple[float | None, int | None, int, int]:
    best = best_trial(rows, study)
    mine = [r for r in rows if r["study"] == study and r["state"] == "COMPLETE"]
    return (best["objective"] if best else None, best["number"] if best else None, len(mine),
            sum(1 for r in mine if r["feasible"]))


def check_rows(tuned: list[dict[str, Any]], random: list[dict[str, Any]], tolerance: float) -> dict[str, Any]:
    """Per study with random trials: the tuned and random best feasible objectives, random / tuned, the verdict."""
    out = {}
    for study in dict.fromkeys(r["study"] for r in tuned):
        t_best, t_number, t_n, t_ok = _best(tuned, study)
        r_best, r_number, r_n, r_ok = _best(random, study + RANDOM_SUFFIX)
        if r_n == 0:  # not checked (yet, or --study left it out): no verdict
            continue
        if t_best is None:  # nothing tuned: it passes only if random finds nothing feasible either
            ratio, within = None, r_best is None
        elif r_best is None:
            ratio, within = None, True
        else:
            ratio = r_best / t_best
            within = ratio >= 1.0 - tolerance
        out[study] = {"tuned_best": t_best, "tuned_trial": t_number, "tuned_trials": t_n, "tuned_feasible": t_ok,
                      "random_best": r_best, "random_trial": r_number, "random_trials": r_n,
                      "random_feasible": r_ok, "ratio": ratio, "within": within}
    return out
