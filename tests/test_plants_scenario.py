"""The shipped `unmodelled` scenario (docs/design.md §9): what of the paper's ranking holds under dynamics
the controllers do not model. Measured numbers are in the README (plants section)."""

from __future__ import annotations

import functools

import pytest
from sims import run

pytestmark = [pytest.mark.slow]  # the ranking claims of the paper, on 5 s runs of every controller

CONTROLLERS = ("pd", "nonlinear", "darc")


def _rms(robot: str, **over: object) -> dict[str, float]:
    out = {}
    for kind in CONTROLLERS:
        result = run(robot=robot, scenario="unmodelled", duration=5.0, controller={"kind": kind}, **over)
        assert result.completed, (kind, result.trace.stop_reason)
        out[kind] = result.metrics.position_rms_mm
    return out


@functools.cache
def _rigid_rms(robot: str) -> dict[str, float]:
    """The rigid-joint runs, once per robot: both tests read them (neither changes them)."""
    return _rms(robot, plant={"elasticity": {"enabled": False}})


@pytest.mark.parametrize("robot", ["ur5", "ur10"])
def test_rigid_joints_with_delay_and_estimated_velocity_keep_the_ranking(robot: str) -> None:
    """unmodelled without elasticity (2 ms delay, encoder-difference velocity, payload, friction):
    darc ≤ 0.5× pd and ≤ 0.5× nonlinear position RMS (measured 0.21/0.34 on ur5, 0.23/0.45 on ur10)."""
    rms = _rigid_rms(robot)
    assert rms["darc"] <= 0.5 * rms["pd"]
    assert rms["darc"] <= 0.5 * rms["nonlinear"]


@pytest.mark.parametrize("robot", ["ur5", "ur10"])
def test_elastic_joints_with_a_delay_break_the_default_gains(robot: str) -> None:
    """The full scenario (elastic joints too): every run completes but each controller sits in a wrist
    limit cycle, its RMS ≥ 5× its rigid-joint RMS, and darc no longer beats pd (measured darc/pd 1.16 on ur5,
    1.26 on ur10; darc/nonlinear 0.96, 0.95). The paper's claim does not hold here: see the delay sweep."""
    rigid = _rigid_rms(robot)
    full = _rms(robot)
    for kind in CONTROLLERS:
        assert full[kind] >= 5 * rigid[kind], kind
    assert full["darc"] > full["pd"]
    assert full["darc"] < 1.05 * full["nonlinear"]
