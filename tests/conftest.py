"""Shared fixtures: real robots from the library, seeded random states."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from darc_cli import reference, reference_cache
from darc_cli.robot import Robot, load_robot, shipped_robot_names
from darc_cli.taskspace import TaskSpaceModel

ROBOTS = shipped_robot_names()


@pytest.fixture
def private_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """An empty memory cache and a disk cache under tmp_path (never logs/) for reference computations."""
    folder = tmp_path / "cache"
    monkeypatch.setenv(reference_cache.CACHE_ENV, str(folder))
    monkeypatch.setattr(reference, "HELD", {})
    return folder


@pytest.fixture(params=ROBOTS)
def robot(request: pytest.FixtureRequest) -> Robot:
    """Each shipped robot in turn."""
    return load_robot(request.param)


def random_states(
    robot: Robot, count: int, seed: int = 0, spread: float = 0.7, sigma_min: float = 0.05
) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Non-singular (q, q̇, q̈) around home, inside the limits, seeded."""
    rng = np.random.default_rng(seed)
    ts = TaskSpaceModel(robot)
    out = []
    while len(out) < count:
        q = np.clip(robot.q_home + rng.uniform(-spread, spread, 6), robot.q_min + 0.1, robot.q_max - 0.1)
        if ts.singularity(q).sigma_min < sigma_min:
            continue
        out.append((q, rng.uniform(-1.5, 1.5, 6), rng.uniform(-3.0, 3.0, 6)))
    return out


@pytest.fixture(scope="session")
def golden_now(tmp_path_factory: pytest.TempPathFactory) -> dict:
    """Every golden case recomputed once per session by the golden tool, in a process of its own."""
    from tests.golden_helpers import run_script, skip_unless_golden_libraries

    skip_unless_golden_libraries()
    return run_script(tmp_path_factory.mktemp("golden") / "recomputed.json")
