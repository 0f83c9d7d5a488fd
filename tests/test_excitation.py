"""Fourier excitation paths (darc_cli/trajectories/fourier.py) and their design (excitation.py, docs/design.md §8).

`darc trajectories design` is invoked through the real sub-app; its output spec is read back by the
real spec loader, `check` and `simulate`.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from typer.testing import CliRunner

from darc_cli.cli.trajectories import trajectories_app
from darc_cli.errors import DarcError
from darc_cli.reference import desired_trajectory, reference_for
from darc_cli.robot import load_robot
from darc_cli.trajectories import load_trajectory_spec, validate_trajectory_spec
from darc_cli.trajectories.fourier import fourier_joint_path

runner = CliRunner()
pytestmark = pytest.mark.usefixtures("private_cache")


def invoke(*args: str):  # type: ignore[no-untyped-def]
    return runner.invoke(trajectories_app, list(args), terminal_width=200)


def one_line_error(result, *needles: str) -> None:  # type: ignore[no-untyped-def]
    out = result.output
    assert result.exit_code == 2, out
    assert "Traceback" not in out, out
    lines = [line for line in out.splitlines() if line.strip() and not line.startswith("designing")]
    assert len(lines) == 1 and lines[0].startswith("error:"), out
    for needle in needles:
        assert needle in lines[0], out


def _spec_table(**changes: object) -> dict:
    data = tomllib.loads((Path(__file__).resolve().parents[1] / "trajectories" / "excite-ur5.toml").read_text())
    data.pop("robots", None)
    return data | changes


# --------------------------------------------------------------------------
# The fourier kind
# --------------------------------------------------------------------------


def test_shipped_design_starts_and_ends_at_rest_at_home() -> None:
    """excite-ur5: q(0) = q(T) = home, q̇ = q̈ = 0 at both ends; the EE reference starts at the home pose."""
    spec = load_trajectory_spec("excite-ur5")
    robot = load_robot("ur5")
    T = spec.period * spec.periods
    q, qd, qdd = fourier_joint_path(spec, np.array([0.0, T]))
    assert np.allclose(q, robot.q_home, atol=1e-12) and np.abs(qd).max() < 1e-12 and np.abs(qdd).max() < 1e-12
    traj, _ = reference_for(robot, "excite-ur5")
    assert traj.duration == pytest.approx(30.0) and traj.closed
    s = traj.sample(np.array([0.0, T, T + 1.0]))
    assert np.abs(s.v).max() < 1e-12 and np.abs(s.w).max() < 1e-12 and np.abs(s.a).max() < 1e-10


def test_task_space_derivatives_are_those_of_the_sampled_pose() -> None:
    """ṗ, ω, p̈, ω̇ of the fourier reference equal central differences of the sampled p, R and twist."""
    robot = load_robot("ur5")
    traj, _ = reference_for(robot, "excite-ur5")
    h = 1e-5
    t = np.array([1.3, 7.7, 18.2])
    s0, sp, sm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
    assert np.allclose((sp.p - sm.p) / (2 * h), s0.v, atol=1e-7)
    w_fd = np.array([pin.log3(sp.R[k] @ sm.R[k].T) / (2 * h) for k in range(t.size)])
    assert np.allclose(w_fd, s0.w, atol=1e-7)
    assert np.allclose((sp.v - sm.v) / (2 * h), s0.a, atol=1e-5)
    assert np.allclose((sp.w - sm.w) / (2 * h), s0.dw, atol=1e-5)


def test_ik_of_the_reference_recovers_the_designed_joint_path() -> None:
    """desired_trajectory's IK (seeded at home) lands on the Fourier joint path itself, not another branch."""
    for name in ("ur5", "ur10"):
        robot = load_robot(name)
        spec = load_trajectory_spec(f"excite-{name}")
        d = desired_trajectory(robot, f"excite-{name}", 50.0, 30.0, "payload")
        q, qd, qdd = fourier_joint_path(spec, d.t)
        assert np.abs(d.q_d - q).max() < 1e-8
        assert np.abs(d.qd_dot - qd).max() < 1e-7 and np.abs(d.qd_ddot - qdd).max() < 1e-6


def test_a_designed_path_runs_in_a_simulation() -> None:
    """`simulate` accepts the fourier kind (1 s of excite-ur5, darc, identification scenario)."""
    from darc_cli.simulation import simulate

    result = simulate({"robot": "ur5", "scenario": "identification", "duration": 1.0})
    assert result.completed and result.config.trajectory == "excite-ur5"
    assert result.metrics.position_max_mm < 1.0


def test_a_spec_that_does_not_start_at_rest_is_refused() -> None:
    """Σa ≠ 0 (q̇(0) ≠ 0) or Σ l·b ≠ 0 (q̈(0) ≠ 0): one-line DarcError naming the joint and the fix."""
    a = [[0.1, 0.0, 0.0]] + [[0.0, 0.0, 0.0]] * 5
    b = [[0.0, 0.0, 0.0]] * 6
    with pytest.raises(DarcError, match=r"start at rest: joint 1 has q̇\(0\) = 0\.1"):
        validate_trajectory_spec(_spec_table(a=a, b=b))
    b2 = [[0.0, 0.0, 0.0]] * 5 + [[0.2, 0.0, 0.0]]
    with pytest.raises(DarcError, match="joint 6"):
        validate_trajectory_spec(_spec_table(a=[[0.0] * 3] * 6, b=b2))
    with pytest.raises(DarcError, match="same number of harmonics"):
        validate_trajectory_spec(_spec_table(a=[[0.0] * 3] * 6, b=[[0.0] * 2] * 6))
    with pytest.raises(DarcError, match="period"):
        validate_trajectory_spec(_spec_table(period=0.0))


def test_a_path_designed_for_another_robot_says_so() -> None:
    """excite-ur5 on ur10: refused with the robot it was designed for and how to design one."""
    with pytest.raises(DarcError, match=r"designed for ur5.*--robot ur10"):
        reference_for(load_robot("ur10"), "excite-ur5")


# --------------------------------------------------------------------------
# darc trajectories design
# --------------------------------------------------------------------------


def test_design_writes_a_spec_that_check_accepts(tmp_path: Path) -> None:
    """A short design (3 harmonics, few iterations) is written with its cond(W) and passes `check`."""
    out = tmp_path / "mine.toml"
    result = invoke("design", "--robot", "ur5", "--parameters", "payload", "--duration", "10", "--harmonics", "3",
                    "--maxiter", "4", "--out", str(out))
    assert result.exit_code == 0, result.output
    text = out.read_text()
    assert 'kind = "fourier"' in text and "Scaled cond" in text and "lissajous" in text
    spec = load_trajectory_spec(out)
    assert spec.robot == "ur5" and spec.period == pytest.approx(10.0) and len(spec.a[0]) == 3
    checked = invoke("check", str(out), "--rate", "100", "--parameters", "payload")
    assert checked.exit_code == 0, checked.output
    assert "condition number" in checked.output


@pytest.mark.parametrize(("args", "needle"), [
    (("--duration", "5", "--period", "10"), "shorter than one period"),
    (("--duration", "25", "--period", "10"), "not a whole number of periods"),
    (("--duration", "0"), "--duration must be a finite number > 0"),
    (("--velocity-fraction", "0"), "--velocity-fraction must be in (0, 1]"),
    (("--max-acceleration", "-1"), "--max-acceleration must be > 0"),
    (("--torque-fraction", "0.05"), "too tight for any excitation"),
    (("--manipulability", "0.5"), "too close to a singularity"),
    (("--parameters", "inertia"), "unknown parameter set"),
    (("--harmonics", "1"), "--harmonics must be between 2 and 20"),
    (("--maxiter", "0"), "--maxiter must be a whole number between 1 and 100000 (got 0)"),
    (("--seed", "-1"), "--seed must be a whole number ≥ 0 (got -1)"),
])
def test_design_bad_requests_fail_in_one_line_and_write_nothing(tmp_path: Path, args: tuple[str, ...],
                                                                needle: str) -> None:
    """Infeasible or malformed design requests: exit 2, one line, no file written."""
    out = tmp_path / "x.toml"
    one_line_error(invoke("design", "--duration", "10", "--harmonics", "3", "--maxiter", "2", *args,
                          "--out", str(out)), needle)
    assert not out.exists() and not list(tmp_path.iterdir())


def test_design_refuses_an_output_that_is_not_a_toml_file(tmp_path: Path) -> None:
    """--out must be a .toml in an existing folder."""
    one_line_error(invoke("design", "--out", str(tmp_path / "x.json")), "must end in .toml")
    one_line_error(invoke("design", "--out", str(tmp_path / "no" / "x.toml")), "does not exist")
