"""TrialPool: runs submitted ahead, collected in task order, each config run once, the same rows on any backend."""

from __future__ import annotations

import tomllib

import pytest

from darc_cli.tuning.cells import cell_task, expand_cells
from darc_cli.tuning.pool import TrialPool
from darc_cli.tuning.spec import parse_tune_spec
from tests.tuning_helpers import TINY


def _tasks(gains: list[float]) -> list:
    spec = parse_tune_spec(tomllib.loads(TINY), "tiny.toml")
    cell = expand_cells(spec.train, spec.source, "train")[0]
    return [cell_task(cell, "pd", {"K": [k] * 3 + [k / 20] * 3, "Lambda": [40.0] * 6}) for k in gains]


def _metrics(rows: list[dict]) -> list:
    return [(r["key"], r["status"], r["position_rms_mm"]) for r in rows]


@pytest.mark.process
def test_process_pool_runs_ahead_and_collects_in_task_order() -> None:
    """Two batches submitted at once on 2 process workers (spawned on entry): collecting the second first and the
    first after gives each batch's rows in its own task order, the bits of one inline worker, each config once."""
    first, second = _tasks([300.0, 400.0, 300.0]), _tasks([500.0, 600.0])
    with TrialPool("inline", 1) as inline:
        expected = _metrics(inline.run(first)), _metrics(inline.run(second))
    with TrialPool("process", 2) as pool:
        assert len(pool.procs) == 2 and all(p.task is None for p in pool.procs)
        pool.submit(first)
        pool.submit(second)
        late = _metrics(pool.collect(second))
        early = _metrics(pool.collect(first))
        assert (early, late) == expected and all(m[2] is not None and m[2] > 0 for m in early + late)
        assert len(pool.cache) == 4  # 300 twice in the first batch: run once
        assert _metrics(pool.run(first)) == expected[0]  # cached: nothing runs again
        assert all(p.task is None for p in pool.procs)


def test_inline_pool_collects_only_what_is_asked_for() -> None:
    """Inline, a submitted batch runs when it is collected, not before: collecting one leaves the other queued."""
    first, second = _tasks([300.0]), _tasks([500.0])
    with TrialPool("inline", 1) as pool:
        pool.submit(first + second)
        pool.collect(first)
        assert set(pool.cache) == {first[0].key}
        pool.collect(second)
        assert set(pool.cache) == {first[0].key, second[0].key}
