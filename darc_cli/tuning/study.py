"""The tuning loop (docs/tuning.md §4): one Optuna study per controller × robot, driven ask-and-tell.

First the default gains of every controller and the default-gain PD reference are run on every
training cell (a budget no controller's defaults meet is refused here, before any trial); each new
study's trial 0 is its defaults (``enqueue_trial``). Then every study is asked ``batch`` trials at a
time, one batch ahead: the runs of batch k + 1 keep the workers busy while batch k is told and batch
k + 2 asked, in that order whatever finished first, so what a study samples depends on the spec and
seed only, never on the workers or the schedule. The
studies live in ``study.db`` (SQLite): a Ctrl-C keeps every trial told, ``--resume`` continues.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import time
import warnings
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from darc_cli.campaigns.worker import is_environment
from darc_cli.errors import DarcError
from darc_cli.tuning.budget import TERMS, Evaluation, check_defaults, delay_margin, evaluate
from darc_cli.tuning.cells import Cell, cell_task, check_variant, expand_cells
from darc_cli.tuning.outputs import trial_attrs
from darc_cli.tuning.pool import TrialPool
from darc_cli.tuning.space import default_params, distributions, gains_of
from darc_cli.tuning.spec import GainSearch, TuneSpec, spec_difference, spec_hash, study_defining

__all__ = ["Plan", "Progress", "Study", "TuneResult", "directions", "drive", "fail_running", "open_storage", "plans",
           "robot_defaults", "run_tuning", "sampler_seed", "storage_errors", "told_values", "tune_folder"]

DB = "study.db"
#: batches in a row in which every trial lost a worker before the study gives up (one line, exit 2)
LOST_BATCHES = 3
#: batches asked ahead of the one being told (docs/tuning.md §4): the workers run one while the parent tells another
AHEAD = 1
#: a polish trial's step: a normal step of this share of each parameter's range (log range on a log scale)
POLISH_SIGMA = 0.05
#: polish trials go round this many best feasible trials (not only the best: a rugged objective has several basins)
POLISH_FROM = 3
#: how long a write waits for another process's lock on the study database (SQLite's busy timeout)
LOCK_WAIT_S = 5.0


@dataclass
class Plan:
    """One study: a controller on one robot's training cells."""

    controller: str
    robot: str
    gains: dict[str, GainSearch]
    cells: list[Cell]
    defaults: dict[str, Any]  # the robot's default value of each searched gain

    @property
    def name(self) -> str:
        return f"{self.controller}@{self.robot}"


@dataclass
class Progress:
    done: int
    total: int
    best: dict[str, float] = field(default_factory=dict)  # study → best feasible objective so far


@dataclass
class Study:
    """An open Optuna study, the plan it samples and the trials it is to reach."""

    plan: Plan
    study: Any
    target: int  # COMPLETE trials to reach
    random: bool = False  # a RandomSampler: reseeded per batch from the trials it holds, so a resume never
    # repeats the points of the first batches (its RNG would otherwise restart at the seed)
    name: str = ""
    complete: int = -1  # COMPLETE trials, and the best feasible ones: read from the study once, then kept
    leaders: list[tuple[float, int, dict[str, float]]] = field(default_factory=list)  # here as trials are told
    # (reading every trial per batch cost ≈ 13 ms a study): the POLISH_FROM best (objective, number, params)

    def __post_init__(self) -> None:
        self.name = self.name or self.plan.name
        if self.complete < 0:
            self.complete = _finished(self.study)
            self.leaders = _leaders(self.study)

    @property
    def best(self) -> float | None:
        return self.leaders[0][0] if self.leaders else None

    def told(self, ev: Evaluation, trial: Any) -> None:
        self.complete += 1
        if ev.feasible and math.isfinite(ev.objective):
            self.leaders = sorted([*self.leaders, (ev.objective, trial.number, dict(trial.params))],
                                  key=lambda x: (x[0], x[1]))[:POLISH_FROM]


@dataclass
class TuneResult:
    folder: Path
    trials: int  # told in this call
    seconds: float
    defaults: dict[str, Evaluation]
    reference: dict[str, float]


def tune_folder(spec: TuneSpec, out: str | Path | None = None) -> Path:
    return Path(out) if out is not None else Path("logs") / "tuning" / f"{spec.name}-{spec_hash(spec)}"


def robot_defaults(robot: str) -> dict[str, Any]:
    from darc_cli.robot import load_robot

    gains = load_robot(robot).spec.controller
    out = {name: getattr(gains, name) if name == "k_e" else [float(x) for x in getattr(gains, name)]
           for name in ("K", "Lambda", "k_e", "epsilon", "delta_d", "ct_Kp", "ct_Kd")}
    return out | {"gamma_scale": 1.0}  # Γ as the robot gives it


def plans(spec: TuneSpec) -> tuple[list[Cell], list[Plan]]:
    """The training cells and the studies, in the spec's controller order then robot order."""
    cells = expand_cells(spec.train, spec.source, "train")
    robots = list(dict.fromkeys(c.robot for c in cells))
    out = []
    for controller, gains in spec.controllers.items():
        for robot in robots:
            defaults = robot_defaults(robot)
            out.append(Plan(controller, robot, dict(gains), [c for c in cells if c.robot == robot],
                            {g: defaults[g] for g in gains}))
    return cells, out


def _tasks(spec: TuneSpec, plan: Plan, gains: dict[str, Any]) -> tuple[list[Any], ...]:
    """A gain set's runs: nominal per cell, the robustness variant per cell, and with objective.delay_margin
    one run per cell and delay."""
    nominal = [cell_task(c, plan.controller, gains) for c in plan.cells]
    robust = [cell_task(c, plan.controller, gains, spec.budget) for c in plan.cells] if spec.budget.robust else []
    delayed = [cell_task(c, plan.controller, gains, spec.budget.model_copy(update={"robust_delay": d}))
               for c in plan.cells for d in spec.objective.delay_margin or []]
    return nominal, robust, delayed


def _evaluate(spec: TuneSpec, plan: Plan, rows: list[dict[str, Any]], reference: dict[str, float]) -> Evaluation:
    n = len(plan.cells)
    r = n if spec.budget.robust else 0
    ev = evaluate(spec, plan.cells, rows[:n], rows[n:n + r] if spec.budget.robust else None, reference)
    if spec.objective.delay_margin is not None:
        ev.margin = delay_margin(spec, rows[:n], rows[n + r:]) if ev.feasible else 0.0
    return ev


def directions(spec: TuneSpec) -> list[str]:
    """Minimize the objective; with objective.delay_margin, maximize the margin too."""
    return ["minimize", "maximize"] if spec.objective.delay_margin is not None else ["minimize"]


def told_values(spec: TuneSpec, ev: Evaluation) -> float | list[float]:
    """The value(s) a study is told: the (penalized) objective, and the delay margin (0 when infeasible)."""
    return [ev.told(), ev.margin if math.isfinite(ev.margin) else 0.0] if spec.objective.delay_margin is not None \
        else ev.told()


def _reference_tasks(spec: TuneSpec, cells: list[Cell]) -> list[Any]:
    """The default-gain PD on every training cell, with the budget's reference sensing."""
    tasks = []
    for cell in cells:
        d = robot_defaults(cell.robot)
        tasks.append(cell_task(cell, "pd", {"K": d["K"], "Lambda": d["Lambda"]}, extra=spec.budget.reference))
    return tasks


def _reference(spec: TuneSpec, cells: list[Cell], rows: list[dict[str, Any]]) -> dict[str, float]:
    """The default-gain PD's torque-rate RMS per training cell (the noise budget's unit)."""
    out = {}
    for cell, row in zip(cells, rows, strict=True):
        rate = row.get("torque_rate_rms")
        if row.get("status") != "complete" or rate is None or not math.isfinite(rate) or rate <= 0:
            raise DarcError(f"{spec.source}: the default-gain PD, the noise budget's reference, does not complete "
                            f"training cell {cell.label} ({row.get('status')}: {row.get('stop_reason')})",
                            "change the cell (a shorter duration, another scenario)")
        out[cell.label] = float(rate)
    return out


def sampler_seed(spec: TuneSpec, name: str, batch: int | None = None) -> int:
    """A study's own seed: the spec's plus a hash of the study's name; with ``batch`` (a random sampler's
    trials so far), a hash of both, so no two studies or seeds share a stretch of random numbers."""
    seed = (spec.seed + int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little")) % 2**32
    if batch is None:
        return seed
    return int.from_bytes(hashlib.sha256(f"{seed}:{batch}".encode()).digest()[:4], "little")


def _sampler(spec: TuneSpec, name: str) -> Any:
    import optuna

    seed = sampler_seed(spec, name)

    def constraints(trial: Any) -> list[float]:
        return list(trial.user_attrs.get("constraints", [1.0] * len(TERMS)))

    if spec.sampler == "cmaes":  # no constraints in CMA-ES: an infeasible trial is told a penalized value
        return optuna.samplers.CmaEsSampler(seed=seed, warn_independent_sampling=False)
    if spec.sampler == "random":  # reseeded per batch (see Study.random)
        return optuna.samplers.RandomSampler(seed=seed)
    startup = spec.startup_trials or min(10, max(2, spec.trials // 4))
    return optuna.samplers.TPESampler(seed=seed, multivariate=spec.sampler == "multivariate-tpe",
                                      constraints_func=constraints, n_startup_trials=startup)


def _open_study(spec: TuneSpec, plan: Plan, storage: Any, resume: bool) -> Any:
    import optuna

    names = optuna.get_all_study_names(storage)
    if plan.name in names and not resume:
        raise DarcError(f"{storage.url}: study {plan.name} exists already", "pass --resume to continue it")
    study = optuna.create_study(storage=storage, study_name=plan.name, directions=directions(spec),
                                sampler=_sampler(spec, plan.name), load_if_exists=True)
    stored = study.user_attrs.get("spec")
    now = study_defining(spec)
    if stored is None:
        study.set_user_attr("spec", now)
        study.set_user_attr("spec_hash", spec_hash(spec))
        params, exact = default_params(plan.defaults, plan.gains)
        study.enqueue_trial(params, user_attrs={"defaults": "exact" if exact else "nearest in the space"})
    else:
        diff = spec_difference(stored, json.loads(json.dumps(now)))
        if diff:
            raise DarcError(f"{storage.url}: study {plan.name} comes from another spec ({diff})",
                            "give the spec it was made with, or --out another folder")
    fail_running(study)
    return study


def fail_running(study: Any) -> None:
    """Trials cut short by a Ctrl-C are no result: failed, so ``--resume`` asks again."""
    from optuna.trial import TrialState

    for trial in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        study.tell(trial.number, state=TrialState.FAIL)


def open_storage(folder: Path) -> Any:
    import logging

    # SQLAlchemy logs what a stop cut short ("Error closing cursor" and its traceback) through logging's last
    # resort handler, on stderr: a Ctrl-C or SIGTERM is one line, and the study database stays consistent
    quiet = logging.getLogger("sqlalchemy")
    if not any(isinstance(h, logging.NullHandler) for h in quiet.handlers):
        quiet.addHandler(logging.NullHandler())
    with storage_errors(folder):
        if not (folder / DB).exists():
            _create_whole(folder / DB)
        return _rdb(folder / DB)


def _rdb(path: Path) -> Any:
    import optuna

    storage = optuna.storages.RDBStorage(f"sqlite:///{path.resolve()}",
                                         engine_kwargs={"connect_args": {"timeout": LOCK_WAIT_S}})
    _write_ahead(storage)
    return storage


def _create_whole(path: Path) -> None:
    """A new study database, its schema made under a private name and linked into place whole.

    Whoever opens ``path`` (another darc, a dashboard, a test watching the study) finds no file or a
    whole one: opened half-made, its own schema creation raced this one's (both insert Optuna's version
    row) and one of them failed. Where another process links its database first, that one is used.
    """
    import os

    partial = path.with_name(f".{path.name}.{os.getpid()}.partial")
    try:
        _rdb(partial).engine.dispose()  # the schema, in write-ahead-log mode; closing checkpoints the log
        try:
            os.link(partial, path)
        except FileExistsError:
            pass
        except OSError:  # a file system without hard links: a rename, unless a database got there first
            if not path.exists():
                os.replace(partial, path)
    finally:
        for leftover in (partial, partial.with_name(partial.name + "-wal"), partial.with_name(partial.name + "-shm")):
            leftover.unlink(missing_ok=True)


def _write_ahead(storage: Any) -> None:
    """SQLite in write-ahead-log mode with ``synchronous = NORMAL``: a commit no longer waits for the disk
    (Optuna commits each user attribute apart: ≈ 61 → 32 ms of parent time per trial, measured), and the
    database stays consistent; a process that dies loses nothing told, a power loss at most the last commits."""
    from sqlalchemy import event

    def pragmas(connection: Any, _: Any) -> None:
        cursor = connection.cursor()
        cursor.execute("PRAGMA journal_mode=WAL")
        cursor.execute("PRAGMA synchronous=NORMAL")
        cursor.close()

    event.listen(storage.engine, "connect", pragmas)
    storage.engine.dispose()  # the connection that made the tables predates the listener


@contextlib.contextmanager
def storage_errors(folder: Path) -> Iterator[None]:
    """A study database that is locked, corrupted or unreadable, when opened or later: one line, not a traceback.

    Every trial told before is committed already; the batches in flight are what is lost.
    """
    try:
        yield
    except Exception as err:  # sqlalchemy's and optuna's own errors (neither is imported until a study runs)
        if not type(err).__module__.startswith(("sqlalchemy", "optuna")):
            raise
        chain, cause = [], err
        while cause is not None and len(chain) < 5:  # optuna wraps sqlalchemy's error, which wraps sqlite3's
            chain.append((str(cause).splitlines() or [type(cause).__name__])[0])
            cause = cause.__cause__ or cause.__context__
        first = next((m for m in chain if "locked" in m), chain[-1])
        if "locked" in first:
            raise DarcError(f"{folder / DB} is locked by another process for more than {LOCK_WAIT_S:g} s ({first})",
                            "wait for the other darc tune on this folder to finish, or stop it; then --resume"
                            ) from None
        raise DarcError(f"{folder / DB} cannot be used as a study database ({first})",
                        "move it away or --out another folder") from None


def _record(trial: Any, gains: dict[str, Any], ev: Evaluation) -> None:
    """A told trial's attributes: ``constraints`` (read by the sampler) and ``result`` (the rest, one dict:
    Optuna commits each attribute apart, so one attribute is one write)."""
    def finite(x: float) -> float | None:
        return x if math.isfinite(x) else None

    trial.set_user_attr("constraints", [c if math.isfinite(c) else 1.0 for c in ev.constraints])
    result = {"gains": gains, "objective": finite(ev.objective), "terms": {k: finite(v) for k, v in ev.terms.items()},
              "position_rms_mm": finite(ev.position), "rotation_rms_mrad": finite(ev.rotation),
              "feasible": ev.feasible, "reason": ev.reason}
    if math.isfinite(ev.margin):
        result["delay_margin_s"] = ev.margin
    trial.set_user_attr("result", result)


def run_tuning(spec: TuneSpec, folder: Path, pool: TrialPool, *, resume: bool = False,
               on_progress: Callable[[Progress], None] | None = None) -> TuneResult:
    """Measure the defaults, then tune every study to ``spec.trials`` trials (see the module docstring)."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    start = time.perf_counter()
    cells, studies = plans(spec)
    check_variant(spec.budget, cells, spec.source, spec.objective.delay_margin)
    with storage_errors(folder):
        # a study to resume is opened first: its spec, a lock or a corrupted file are refused before any run
        opened = _open_all(spec, studies, folder, resume) if (folder / DB).is_file() else None
        reference_tasks = _reference_tasks(spec, cells)
        default_tasks = {p.name: _tasks(spec, p, p.defaults) for p in studies}
        pool.submit(reference_tasks + [t for p in studies for part in default_tasks[p.name] for t in part])
        reference = _reference(spec, cells, pool.collect(reference_tasks))
        defaults: dict[str, Evaluation] = {}
        rows = pool.collect([t for p in studies for part in default_tasks[p.name] for t in part])
        at = 0
        for p in studies:
            n = sum(len(part) for part in default_tasks[p.name])
            defaults[p.name] = _evaluate(spec, p, rows[at:at + n], reference)
            at += n
        if spec.check_defaults:
            check_defaults(spec, cells, {(p.controller, p.robot): defaults[p.name] for p in studies})
        if opened is None:  # a new folder only once the defaults are measured and accepted
            folder.mkdir(parents=True, exist_ok=True)
            opened = _open_all(spec, studies, folder, resume)
        (folder / "spec.json").write_text(json.dumps(spec.model_dump(mode="json"), indent=1) + "\n",
                                          encoding="utf-8")
        (folder / "defaults.json").write_text(json.dumps(
            {"reference_torque_rate_rms": reference,
             "defaults": {n: {"objective": e.objective, "terms": e.terms, "reason": e.reason, "per_cell": e.per_cell}
                          for n, e in defaults.items()}}, indent=1, default=str) + "\n", encoding="utf-8")
        told = drive([Study(p, opened[p.name], spec.trials, random=spec.sampler == "random") for p in studies],
                     spec, pool, reference, on_progress)
    return TuneResult(folder, told, time.perf_counter() - start, defaults, reference)


def _open_all(spec: TuneSpec, studies: list[Plan], folder: Path, resume: bool) -> dict[str, Any]:
    storage = open_storage(folder)
    return {p.name: _open_study(spec, p, storage, resume) for p in studies}


def _finished(study: Any) -> int:
    from optuna.trial import TrialState

    return len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))


def _leaders(study: Any) -> list[tuple[float, int, dict[str, float]]]:
    """The POLISH_FROM feasible trials with the lowest objectives (the lowest number on a tie)."""
    ok = [(a["objective"], t.number, dict(t.params)) for t in study.get_trials(deepcopy=False)
          if (a := trial_attrs(t)).get("feasible") and a.get("objective") is not None]
    return sorted(ok, key=lambda x: (x[0], x[1]))[:POLISH_FROM]


def _report(open_: list[Study], progress: Progress, on_progress: Callable[[Progress], None] | None) -> None:
    progress.done = sum(min(s.complete, s.target) for s in open_)
    progress.best |= {s.name: s.best for s in open_ if s.best is not None}
    if on_progress:
        on_progress(progress)


@dataclass
class _Asked:
    owner: Study
    trial: Any
    gains: dict[str, Any]
    parts: tuple[list[Any], ...]
    done: bool = False  # told (a value, or FAIL for a lost worker)

    @property
    def study(self) -> Any:
        return self.owner.study

    @property
    def tasks(self) -> list[Any]:
        return [t for part in self.parts for t in part]


def drive(open_: list[Study], spec: TuneSpec, pool: TrialPool, reference: dict[str, float],
          on_progress: Callable[[Progress], None] | None = None) -> int:
    """Ask every study ``spec.batch`` trials at a time, one batch ahead, until each has its target; the number
    of trials told.

    Batch k + 1 runs while batch k's trials are told (each as soon as its runs are back, in ask order) and
    batch k + 2 is asked: the workers never wait for the parent. Batch k + 2 is asked after batch k is told
    and before any of batch k + 1 is, whatever finished first, so what a study samples depends on the spec
    and seed only (docs/tuning.md §4). A stop (Ctrl-C, SIGTERM) anywhere tells every untold trial FAIL (not
    a result, asked again on ``--resume``); a trial whose worker died is FAIL too, and a later batch asks
    another.
    """
    told, lost_batches = 0, 0
    progress = Progress(0, sum(s.target for s in open_))
    _report(open_, progress, on_progress)
    flight: deque[list[_Asked]] = deque()
    try:
        while True:
            while len(flight) < 1 + AHEAD:
                batch = _ask(open_, spec, [a for b in flight for a in b])
                if not batch:
                    break
                pool.submit([t for a in batch for t in a.tasks])
                flight.append(batch)
            if not flight:
                break
            batch, lost, reason = flight[0], 0, ""
            for a in batch:
                rows = pool.collect(a.tasks)
                if _tell(spec, a, rows, reference):
                    lost, reason = lost + 1, _lost_reason(rows)
            flight.popleft()
            told += len(batch) - lost
            lost_batches = lost_batches + 1 if lost == len(batch) else 0
            if lost_batches >= LOST_BATCHES:
                raise DarcError(f"the workers died in {LOST_BATCHES} batches in a row (last: {reason})",
                                "check the machine's memory and the workers' logs, then --resume")
            _report(open_, progress, on_progress)
    except BaseException:
        _fail_untold([a for b in flight for a in b], open_)
        raise
    return told


def _ask(open_: list[Study], spec: TuneSpec, flying: list[_Asked]) -> list[_Asked]:
    """Up to ``spec.batch`` new trials of each study whose complete and in-flight trials are short of its target.

    A stop inside an ``ask`` leaves its trial RUNNING: ``drive`` then fails every RUNNING trial.
    """
    import optuna

    batch: list[_Asked] = []
    for s in open_:
        at = s.complete + sum(a.owner is s for a in flying)  # the place of the next trial among the study's
        n = min(spec.batch, s.target - at)
        if n > 0 and s.random:
            s.study.sampler = optuna.samplers.RandomSampler(
                seed=sampler_seed(spec, s.name, len(s.study.get_trials(deepcopy=False))))
        space = distributions(s.plan.gains)
        for i in range(n):
            if spec.polish and not s.random and s.leaders and at + i >= s.target * (1.0 - spec.polish):
                start = s.leaders[(at + i) % len(s.leaders)][2]  # round the leaders: a local search in each basin
                s.study.enqueue_trial(polished(start, space, sampler_seed(spec, s.name + "/polish", at + i)))
            trial = s.study.ask(space)
            gains = gains_of(trial.params, s.plan.gains)
            batch.append(_Asked(s, trial, gains, _tasks(spec, s.plan, gains)))
    return batch


def polished(best: dict[str, float], space: dict[str, Any], seed: int) -> dict[str, float]:
    """A point near ``best``: each parameter moved by a normal step of ``POLISH_SIGMA`` × its range (in log space
    for a log scale), clipped into the range (docs/tuning.md §4, "polish")."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = {}
    for name, d in space.items():
        f = np.log if d.log else (lambda x: x)
        lo, hi, x = f(d.low), f(d.high), f(best[name])
        y = float(np.clip(x + POLISH_SIGMA * (hi - lo) * rng.standard_normal(), lo, hi))
        out[name] = float(min(max(math.exp(y) if d.log else y, d.low), d.high))
    return out


def _tell(spec: TuneSpec, a: _Asked, rows: list[dict[str, Any]], reference: dict[str, float]) -> bool:
    """Tell ``a`` its rows' evaluation; True when a dead worker lost it (told FAIL, asked again later)."""
    lost = any(is_environment(r) for r in rows)
    if lost:
        _lose(a.study, a.trial, rows)
    else:
        ev = _evaluate(spec, a.owner.plan, rows, reference)
        _record(a.trial, a.gains, ev)
        a.study.tell(a.trial, told_values(spec, ev))
        a.owner.told(ev, a.trial)
    a.done = True
    return lost


def _fail_untold(asked: list[_Asked], open_: list[Study]) -> None:
    """FAIL every trial of the batch not told yet, and one a stop cut short inside ``ask`` (created, not returned).

    A stop inside a storage write can leave the session unusable: what cannot be told stays RUNNING, and the
    next open of the study (``--resume``) fails it.
    """
    from optuna.trial import TrialState

    for a in asked:
        if not a.done:
            with contextlib.suppress(Exception):  # told already when the stop came mid-tell
                a.study.tell(a.trial, state=TrialState.FAIL)
    for s in open_:
        with contextlib.suppress(Exception):
            fail_running(s.study)


def _lost_reason(rows: list[dict[str, Any]]) -> str:
    return next((str(r.get("stop_reason")) for r in rows if is_environment(r)), "")


def _lose(study: Any, trial: Any, rows: list[dict[str, Any]]) -> None:
    """A trial whose worker died (killed, lost node) is no result: failed, asked again by the next batch."""
    from optuna.trial import TrialState

    trial.set_user_attr("reason", f"not run: {_lost_reason(rows)}")
    study.tell(trial, state=TrialState.FAIL)
