"""The compiled reference precompute (darc_cli._native) against the Python reference (darc_cli/reference.py).

Each comparison computes both in one process: :func:`darc_cli.native.python_only` gives the Python
loops, outside it the compiled ones. The two are not bit-identical (Eigen's LU is not LAPACK's dgesv,
and the products around them sum in another order), so they are held to a relative 1e-12 on the
rates and model terms, the plant's tolerance, and to 1e-13 rad on ``q_d``: each sample's Newton step
lands within |e|² of the IK solution from either predictor, so the ulps of one sample do not grow
along the path. Skipped where the extension is not built or ``DARC_NATIVE=0``.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from darc_cli import native, reference, reference_cache, reference_loops
from darc_cli.reference import (
    NEWTON_TRUST,
    DesiredTrajectory,
    Infeasible,
    compiled_kernels,
    compute_desired,
    model_terms,
    reference_for,
    reference_stream,
)
from darc_cli.robot import Robot, load_robot
from darc_cli.taskspace import TaskSpaceModel
from darc_cli.trajectories import Samples
from tests.conftest import random_states

pytestmark = [pytest.mark.skipif(not native.available(), reason=native.status()),
              pytest.mark.usefixtures("private_cache")]

RATE = 1000.0
#: rad: q_d from the compiled and the Python continuation (a few ulps of |q| ≈ 3)
Q_TOL = 1e-13
#: relative to each array's largest entry: the rates, σ_min, Y_d and F_nom,d
REL_TOL = 1e-12
ARRAYS = ("q_d", "qd_dot", "qd_ddot", "sigma_min", "Y_d", "F_nom_d")


def samples_of(robot: Robot, name: str, duration: float) -> Samples:
    """The shipped path at the robot's home pose, sampled at RATE for its first ``duration`` seconds."""
    traj, _ = reference_for(robot, name)
    return traj.sample(np.arange(round(min(duration, traj.duration) * RATE)) / RATE)


def both(robot: Robot, samples: Samples, parameter_set: str = "payload+friction"
         ) -> tuple[tuple[DesiredTrajectory, Infeasible | None], tuple[DesiredTrajectory, Infeasible | None]]:
    """(Python, compiled) :func:`compute_desired` of the same samples."""
    with native.python_only():
        python = compute_desired(robot, samples, parameter_set)
    return python, compute_desired(robot, samples, parameter_set)


def assert_close(py: DesiredTrajectory, nat: DesiredTrajectory) -> None:
    """The compiled reference is the Python one to Q_TOL on q_d and REL_TOL on the rest."""
    assert np.max(np.abs(py.q_d - nat.q_d)) <= Q_TOL
    for name in ARRAYS[1:]:
        a, b = getattr(py, name), getattr(nat, name)
        assert np.max(np.abs(a - b), initial=0.0) <= REL_TOL * max(1.0, float(np.max(np.abs(a), initial=0.0))), name


def shifted(samples: Samples, k: int, offset: np.ndarray) -> Samples:
    """The samples with the position moved by ``offset`` from sample ``k`` on (a kink the predictor misses)."""
    p = samples.p.copy()
    p[k:] += offset
    return replace(samples, p=p)


@pytest.mark.parametrize(("robot_name", "name"), [
    ("ur5", "lissajous"), ("ur5", "circle"), ("ur10", "waypoints-demo"), ("ur10", "lissajous"),
    ("puma560", "pick-and-place"), ("puma560", "circle"),
])
def test_compiled_reference_matches_the_python_reference_on_real_robots(robot_name: str, name: str) -> None:
    """q_d within 1e-13 rad, rates, σ_min, Y_d and F_nom,d within 1e-12 relative, over more than one block."""
    robot = load_robot(robot_name)
    samples = samples_of(robot, name, 2.5)  # 2500 samples: past the first block of 2048
    (py, py_bad), (nat, nat_bad) = both(robot, samples)
    assert py_bad is None and nat_bad is None
    assert_close(py, nat)


@pytest.mark.parametrize("parameter_set", ["payload", "friction", "payload+friction"])
def test_compiled_model_terms_match_python_at_random_states(robot: Robot, parameter_set: str) -> None:
    """Y_d and F_nom,d of random non-singular (q, q̇, q̈) rows agree within 1e-12 relative, every parameter set."""
    rows = random_states(robot, 64, seed=7)
    q, v, a = (np.array([r[i] for r in rows]) for i in range(3))
    p = {"payload": 10, "friction": 12}.get(parameter_set, 22)
    out = {}
    for kin in (None, compiled_kernels(robot)):
        Y, F = np.zeros((64, 6, p)), np.zeros((64, 6))
        model_terms(robot, q, v, a, 1e-3, parameter_set, Y, F, kin=kin)
        out[kin is None] = (Y, F)
    for py, nat in zip(out[True], out[False], strict=True):
        assert np.max(np.abs(py - nat)) <= REL_TOL * max(1.0, float(np.max(np.abs(py))))


@pytest.mark.parametrize("robot_name", ["ur5", "ur10", "puma560"])
def test_a_kink_takes_the_full_ik_in_python_and_the_compiled_loop_resumes_after_it(robot_name: str) -> None:
    """A 4 mm jump at sample 300 hands samples 300–302 (the predictor's history) to the full IK; then Python's q_d."""
    robot = load_robot(robot_name)
    samples = shifted(samples_of(robot, "circle", 0.6), 300, np.array([0.004, -0.003, 0.002]))
    kin, ts, n = compiled_kernels(robot), TaskSpaceModel(robot), samples.t.size
    q_d = np.zeros((n, 6))
    home = np.ascontiguousarray(robot.q_home, dtype=float)
    handed, k = [], 0
    while (k := kin.ik_continue(samples.p, samples.R, home, q_d, k, n, NEWTON_TRUST)) < n:
        handed.append(k)
        result = ts.ik(samples.p[k], samples.R[k], reference_loops.ik_seed(q_d, k, robot.q_home),
                           tol=reference_loops.IK_TOL)
        assert result.success
        q_d[k] = result.q
        k += 1
    assert handed == [300, 301, 302]
    (py, py_bad), (nat, nat_bad) = both(robot, samples)
    assert py_bad is None and nat_bad is None
    assert np.array_equal(nat.q_d[:300], q_d[:300])  # the compiled pass is this loop
    assert_close(py, nat)


def test_a_start_away_from_home_takes_the_full_ik_at_sample_0() -> None:
    """Samples starting 5 mm off the home pose need the full IK at once; compiled and Python agree after it."""
    robot = load_robot("ur5")
    samples = shifted(samples_of(robot, "lissajous", 0.3), 0, np.array([0.005, 0.0, -0.002]))
    q_d = np.zeros((samples.t.size, 6))
    kin = compiled_kernels(robot)
    home = np.ascontiguousarray(robot.q_home, dtype=float)
    assert kin.ik_continue(samples.p, samples.R, home, q_d, 0, samples.t.size, NEWTON_TRUST) == 0
    (py, _), (nat, _) = both(robot, samples)
    assert_close(py, nat)


@pytest.mark.parametrize(("robot_name", "offset", "reason"), [
    ("ur5", np.array([0.0, 0.0, 2.0]), "out of reach (IK residual"),
    ("ur10", np.array([0.0, 0.0, 3.0]), "out of reach (IK residual"),
    ("puma560", np.array([0.0, 0.0, 2.0]), "out of reach (IK residual"),
])
def test_an_unreachable_path_is_refused_at_the_same_time_for_the_same_reason(
    robot_name: str, offset: np.ndarray, reason: str
) -> None:
    """A path moved metres away from sample 200 on is out of reach at the same time, with the same message."""
    robot = load_robot(robot_name)
    samples = shifted(samples_of(robot, "circle", 0.5), 200, offset)
    (py, py_bad), (nat, nat_bad) = both(robot, samples)
    assert py_bad is not None and nat_bad is not None
    assert py_bad.reason.startswith(reason)
    assert (py_bad.time, py_bad.reason) == (nat_bad.time, nat_bad.reason)
    assert py_bad.time == samples.t[200]
    assert np.array_equal(py_bad.position, nat_bad.position) and np.array_equal(py_bad.rpy, nat_bad.rpy)
    assert_close(py, nat)


def test_a_singular_path_is_refused_at_the_same_time_for_the_same_reason() -> None:
    """Turning the UR5 wrist through q5 = 0 is refused as a singularity at the same sample, compiled or not."""
    robot = load_robot("ur5")
    ts = TaskSpaceModel(robot)
    q = np.array([robot.q_home + (np.array([0, 0, 0, 0, 1.8, 0]) * u) for u in np.linspace(0, 1, 1500) ** 2])
    poses = [ts.pose(qk) for qk in q]  # a joint path through the wrist singularity, as task-space samples
    p, R = np.array([x[0] for x in poses]), np.array([x[1] for x in poses])
    zeros = np.zeros_like(p)
    samples = Samples(t=np.arange(q.shape[0]) / RATE, p=p, R=R, v=zeros, w=zeros, a=zeros, dw=zeros)
    (py, py_bad), (nat, nat_bad) = both(robot, samples, "payload")
    assert py_bad is not None and nat_bad is not None
    assert py_bad.reason.startswith("too close to a singularity")
    assert (py_bad.time, py_bad.reason) == (nat_bad.time, nat_bad.reason)
    assert_close(py, nat)  # the same rows kept, the same zeroed


def test_compiled_and_python_references_never_share_a_cache_entry(private_cache: Path) -> None:
    """The cache key names the implementation: a reference cached by the compiled loops is recomputed in Python."""
    robot = load_robot("ur5")
    compiled = reference_stream(robot, "circle", RATE, 0.2, "payload")
    with native.python_only():
        python = reference_stream(robot, "circle", RATE, 0.2, "payload")
        assert reference_cache.implementation() == "python"
    assert reference_cache.implementation().startswith("native:")
    assert compiled.key != python.key
    compiled.whole()  # into memory and the disk cache
    assert compiled.all_cached() and not python.all_cached()
    with native.python_only():
        again = reference_stream(robot, "circle", RATE, 0.2, "payload")
        assert isinstance(again, reference.ReferenceStream) and again.key == python.key
        again.whole()
    assert again.computed == 1 and again.loaded == 0
