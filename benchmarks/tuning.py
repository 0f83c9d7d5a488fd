"""What a tuning study costs over the runs it makes ("Performance", docs/tuning.md §4).

    python benchmarks/tuning.py [--trials 8] [--controllers pd,darc,computed-torque] [--repeats 2]

Tunes a cut of the shipped fair study (``tuning/fair.toml``: its ranges, budget and training cells, ur5
only, ``--trials`` per study) into a fresh folder on 1 and on 2 process workers, recording every
task the pool runs; then the campaign executor (``ProcessExecutor``, the same worker count) runs
exactly those tasks. Reports, medians over ``--repeats`` alternating repeats:

- **overhead**: the study's wall / the executor's wall on its runs (target ≤ 1.1: Optuna's ask and
  tell, the SQLite writes, the parent's config resolution and the batch boundaries are small);
- **speed-up**: the study's wall on 1 worker / on 2 (target ≥ 1.8);

and the same as medians of each repeat's own ratios (paired: a slow spell of the machine hits both sides).

Timings on a shared machine are noisy: compare the ratios of one invocation.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
import tomllib
from pathlib import Path
from typing import Any

from darc_cli.campaigns.executors import ProcessExecutor
from darc_cli.campaigns.worker import Task
from darc_cli.tuning.pool import TrialPool
from darc_cli.tuning.spec import parse_tune_spec
from darc_cli.tuning.study import run_tuning

FAIR = Path(__file__).resolve().parents[1] / "tuning" / "fair.toml"


class RecordingPool(TrialPool):
    """A TrialPool that keeps every distinct task it ran (for the executor to run the same)."""

    def __init__(self, *args: Any) -> None:
        super().__init__(*args)
        self.tasks: dict[str, Task] = {}

    def submit(self, tasks: list[Task]) -> None:
        for t in tasks:
            self.tasks.setdefault(t.key, t)
        super().submit(tasks)


def _spec(trials: int, controllers: list[str]) -> Any:
    raw = tomllib.loads(FAIR.read_text(encoding="utf-8"))
    raw.pop("holdout", None)
    raw["trials"] = trials
    raw["controllers"] = {c: raw["controllers"][c] for c in controllers}
    for block in raw["train"]:
        block["robot"] = ["ur5"]
    return parse_tune_spec(raw, FAIR.name)


def _study(spec: Any, workers: int) -> tuple[float, list[Task]]:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        with RecordingPool("process", workers) as pool:
            run_tuning(spec, Path(tmp) / "out", pool)
        return time.perf_counter() - start, list(pool.tasks.values())


def _executor(tasks: list[Task], workers: int) -> float:
    start = time.perf_counter()
    rows = list(ProcessExecutor(workers).rows(tasks))
    assert len(rows) == len(tasks)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=8)
    parser.add_argument("--controllers", default="pd,darc,computed-torque")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    spec = _spec(args.trials, args.controllers.split(","))
    walls: dict[str, list[float]] = {k: [] for k in ("study1", "exec1", "study2", "exec2")}
    n_tasks = 0
    for _ in range(args.repeats):
        for workers in (1, 2):
            wall, tasks = _study(spec, workers)
            walls[f"study{workers}"].append(wall)
            walls[f"exec{workers}"].append(_executor(tasks, workers))
            n_tasks = len(tasks)
    med = {k: statistics.median(v) for k, v in walls.items()}
    print(f"{len(spec.controllers)} studies × {spec.trials} trials on ur5, {n_tasks} distinct runs, "
          f"medians of {args.repeats}")
    for workers in (1, 2):
        print(f"{workers} worker(s): study {med[f'study{workers}']:.1f} s, executor on its runs "
              f"{med[f'exec{workers}']:.1f} s, overhead ×{med[f'study{workers}'] / med[f'exec{workers}']:.3f}")
    print(f"speed-up 2 workers / 1: ×{med['study1'] / med['study2']:.2f} "
          f"(the executor alone: ×{med['exec1'] / med['exec2']:.2f})")
    paired = {k: statistics.median(a / b for a, b in zip(walls[x], walls[y], strict=True))
              for k, x, y in (("over1", "study1", "exec1"), ("over2", "study2", "exec2"),
                              ("speed", "study1", "study2"), ("exec", "exec1", "exec2"))}
    print(f"paired (median of the repeats' own ratios): overhead ×{paired['over1']:.3f} on 1 worker, "
          f"×{paired['over2']:.3f} on 2; speed-up ×{paired['speed']:.2f} (the executor alone ×{paired['exec']:.2f})")


if __name__ == "__main__":
    main()
