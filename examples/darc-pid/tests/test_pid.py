"""The pid controller in darc's closed loop, found by its entry point (run after `pip install -e .`)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from darc_pid import TaskSpacePID

from darc_cli.control import lookup
from darc_cli.errors import DarcError
from darc_cli.simulation import prepare, simulate

PAYLOAD = {"robot": "ur5", "scenario": "payload", "duration": 0.5}  # 60 % of the rated payload, unknown


def pid(**params: Any) -> dict[str, Any]:
    return {**PAYLOAD, "controller": {"kind": "pid", "params": params}}


def test_pid_is_the_installed_entry_point() -> None:
    """`pid` names this package's TaskSpacePID, an entry point of its distribution."""
    info = lookup("pid")
    assert info.law is TaskSpacePID
    assert info.origin == "entry point (darc-pid)"


def test_integral_tracks_a_payload_better_than_pd() -> None:
    """Under an unknown payload the integral removes most of the PD's droop: lower position RMS and final error."""
    with_i = simulate(pid()).metrics
    without = simulate(pid(Ki=[0.0] * 6)).metrics
    assert with_i.position_rms_mm < 0.8 * without.position_rms_mm
    assert with_i.position_final_mm < 0.5 * without.position_final_mm


def test_ki_zero_is_darcs_pd() -> None:
    """With K_i = 0 and darc's defaults the law is darc's pd, bit for bit."""
    assert simulate(pid(Ki=[0.0] * 6)).metrics == simulate({**PAYLOAD, "controller": {"kind": "pd"}}).metrics


def test_integral_stays_within_its_limit_and_reset_clears_it() -> None:
    """A small limit saturates the integral at ±limit on an axis, never beyond; reset() zeroes it."""
    limit = [1.0, 1.0, 1.0, 0.05, 0.05, 0.05]
    prep = prepare(pid(integral_limit=limit))
    result = simulate(prep)
    assert result.completed
    law = prep.controller.law
    assert isinstance(law, TaskSpacePID)
    assert np.all(np.abs(law.integral) <= np.array(limit))
    assert np.isclose(np.abs(law.integral), limit).any()  # held at the limit: 1 N cannot hold 3 kg
    law.reset()
    assert not law.integral.any()


def test_feedback_and_gravity_are_reported_apart() -> None:
    """F_s1 is the PID force, F_a the nominal gravity J⁻ᵀ g, F their sum, and no robust term."""
    trace = simulate(pid()).trace
    assert np.allclose(trace.F, trace.F_a + trace.F_s1)
    assert not trace.F_s2.any()
    assert np.abs(trace.F_a[:, 2]).min() > 1.0  # the arm's weight on z


@pytest.mark.parametrize("bad", [{"Kp": [1.0] * 5}, {"Ki": [-1.0] * 6}, {"gain": [1.0] * 6}])
def test_bad_params_are_refused_before_the_run(bad: dict[str, Any]) -> None:
    """A wrong length, a negative gain or an unknown key in [controller.params] is a DarcError naming it."""
    with pytest.raises(DarcError, match=r"controller\.params"):
        prepare(pid(**bad))
