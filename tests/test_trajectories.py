"""Reference trajectories (the darc_cli.trajectories package; docs/design.md §2, §3).

Specification in tests: every shipped path starts at home at rest, is C² with
analytic derivatives that agree with finite differences (world-frame ω on
SO(3)), keeps rotations proper, and bad specs fail with a one-line DarcError.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from darc_cli.errors import DarcError
from darc_cli.trajectories import (
    CircleSpec,
    HelixSpec,
    LissajousSpec,
    PointToPointSpec,
    Samples,
    SquareSpec,
    Trajectory,
    WaypointsSpec,
    build_trajectory,
    load_trajectory_spec,
    robot_override,
    shipped_trajectories,
    trajectories_dir,
    validate_trajectory_spec,
)
from darc_cli.trajectories.jets import Jet
from darc_cli.trajectories.so3 import so3_coefficients, so3_jet

# A UR5-like home position and a deliberately non-trivial home rotation (tool
# pointing roughly down, turned about every axis), so that world-frame versus
# body-frame mix-ups in ω cannot cancel out.
P0 = np.array([0.4, 0.1, 0.4])
R0 = pin.rpy.rpyToMatrix(2.9, 0.4, -0.7)

SHIPPED = shipped_trajectories()
SHIPPED_IDS = [spec.name for spec in SHIPPED]

# Finite-difference step and tolerances. If the second derivative (a, or ω̇) is
# Lipschitz with constant J (bounded jerk), central differences with step h err by
#   |FD(p) − v| ≤ J h²/6     and     |FD(v) − a| ≤ J h / 2
# (the latter only O(h) because minimum-jerk moves have jerk jumps at their ends:
# they are C², not C³). JERK is such a J for every shipped path (≤ 5.4 measured, on
# the pick-and-place rotations; asserted by test_no_step_in_acceleration_anywhere).
# Round-off adds about eps·|p|/h ≈ 2e-16·1/1e-6 ≈ 2e-10, hence the 1e-8 floor.
H = 1e-6
JERK = 10.0  # m/s³ and rad/s³
#: designed Fourier excitation paths (kind fourier, docs/design.md §8): bounded in joint space by their design
#: (tests/test_excitation.py), fast in task space on purpose, jerk ≠ 0 at the ends (C², not C³)
EXCITATION = {"excite-ur5", "excite-ur10"}
TOL_D1 = 1e-8 + JERK * H**2 / 6
TOL_D2 = 1e-8 + JERK * H / 2


@cache
def _built(name: str, scale: float = 1.0) -> Trajectory:
    """The shipped trajectory ``name`` at the test home pose."""
    spec = next(s for s in SHIPPED if s.name == name)
    return build_trajectory(spec, P0, R0, scale)


def _probe_times(traj: Trajectory) -> np.ndarray:
    """A dense grid (not aligned with anything) plus every breakpoint and its neighbours."""
    grid = np.arange(2 * H, traj.duration - 2 * H, 0.00731)
    knots = np.array(traj.breakpoints)
    near = (knots[:, None] + np.array([-1e-3, -2 * H, -H / 2, 0.0, H / 2, 2 * H, 1e-3])).ravel()
    t = np.concatenate([grid, near])
    return np.sort(t[(t >= 2 * H) & (t <= traj.duration - 2 * H)])


def _angle(r: np.ndarray) -> float:
    """Rotation angle of a rotation matrix."""
    return float(np.linalg.norm(pin.log3(r)))


def _spec(data: dict) -> object:
    """Validate a spec table the way the loader does."""
    return validate_trajectory_spec(data, "trajectories/test.toml")


# --------------------------------------------------------------------------
# Shipped specs
# --------------------------------------------------------------------------


def test_shipped_specs_are_sorted_named_after_their_files_and_cover_every_kind():
    """Each shipped TOML loads, is named after its file, and every generator has one."""
    files = sorted(p.stem for p in trajectories_dir().glob("*.toml"))
    assert SHIPPED_IDS == sorted(SHIPPED_IDS) == files
    assert {s.kind for s in SHIPPED} == {"circle", "helix", "lissajous", "square", "point-to-point", "waypoints",
                                         "fourier"}
    assert trajectories_dir() == Path(__file__).resolve().parents[1] / "trajectories"
    assert all(s.description for s in SHIPPED)


def test_a_shipped_spec_loads_by_name_and_by_path():
    """`circle` and `trajectories/circle.toml` give the same spec."""
    assert load_trajectory_spec("circle") == load_trajectory_spec(trajectories_dir() / "circle.toml")
    assert load_trajectory_spec(str(trajectories_dir() / "circle.toml")).kind == "circle"


def test_a_waypoints_spec_reads_its_csv_relative_to_its_own_folder(tmp_path, monkeypatch):
    """waypoints-demo.toml names its CSV by a relative path that works from any cwd."""
    monkeypatch.chdir(tmp_path)
    spec = load_trajectory_spec("waypoints-demo")
    assert isinstance(spec, WaypointsSpec)
    assert Path(spec.file) == trajectories_dir() / "waypoints-demo.csv"
    assert build_trajectory(spec, P0, R0).duration == pytest.approx(14.0)


def test_a_csv_path_is_a_waypoints_spec_named_after_the_file():
    """Loading a .csv directly gives the same path as the spec that refers to it."""
    from_csv = load_trajectory_spec(trajectories_dir() / "waypoints-demo.csv")
    from_toml = load_trajectory_spec("waypoints-demo")
    assert from_csv.kind == "waypoints" and from_csv.name == "waypoints-demo"
    t = np.linspace(0, 14, 301)
    a, b = build_trajectory(from_csv, P0, R0).sample(t), build_trajectory(from_toml, P0, R0).sample(t)
    np.testing.assert_allclose(a.p, b.p, atol=1e-15)
    np.testing.assert_allclose(a.R, b.R, atol=1e-15)


def test_puma560_has_a_scale_override_and_other_robots_get_the_default():
    """robots.puma560.scale shrinks the bigger shipped paths; unknown robots get scale 1."""
    circle = load_trajectory_spec("circle")
    assert 0 < robot_override(circle, "puma560").scale < 1
    assert robot_override(circle, "ur5").scale == 1.0 and robot_override(circle, "ur5").skip is None


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_shipped_paths_are_moderate_for_a_ur5(name):
    """Peak EE speed ≤ 0.5 m/s, accel ≤ 3 m/s², ω ≤ 1 rad/s, ≤ 0.4 rad from home, within 0.25 m of it.

    The exciting lissajous path tilts the tool up to ≈ 1 rad on purpose (payload first
    moments are identified only across gravity): ω ≤ 2 rad/s and ≤ 1.2 rad for it.
    """
    if name in EXCITATION:
        pytest.skip("an excitation path is bounded in joint space by its design (tests/test_excitation.py)")
    traj = _built(name)
    s = traj.sample(np.arange(0.0, traj.duration, 1e-3))
    w_max, angle_max = (2.0, 1.2) if name == "lissajous" else (1.0, 0.4)
    assert np.linalg.norm(s.v, axis=1).max() <= 0.5
    assert np.linalg.norm(s.a, axis=1).max() <= 3.0
    assert np.linalg.norm(s.w, axis=1).max() <= w_max
    assert max(_angle(r @ R0.T) for r in s.R[::50]) <= angle_max
    assert np.linalg.norm(s.p - P0, axis=1).max() <= 0.25
    assert 5.0 <= traj.duration <= 25.0


# --------------------------------------------------------------------------
# Derivatives and smoothness, every shipped path
# --------------------------------------------------------------------------


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_linear_velocity_and_acceleration_match_finite_differences(name):
    """v ≈ (p(t+h) − p(t−h))/2h and a ≈ (v(t+h) − v(t−h))/2h, densely and across breakpoints."""
    traj = _built(name)
    t = _probe_times(traj)
    s, plus, minus = traj.sample(t), traj.sample(t + H), traj.sample(t - H)
    np.testing.assert_allclose((plus.p - minus.p) / (2 * H), s.v, rtol=0, atol=TOL_D1)
    np.testing.assert_allclose((plus.v - minus.v) / (2 * H), s.a, rtol=0, atol=TOL_D2)


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_angular_velocity_and_acceleration_match_finite_differences(name):
    """ω ≈ log3(R(t+h) R(t−h)ᵀ)/2h (world frame) and ω̇ ≈ (ω(t+h) − ω(t−h))/2h."""
    traj = _built(name)
    t = _probe_times(traj)
    s, plus, minus = traj.sample(t), traj.sample(t + H), traj.sample(t - H)
    w_fd = np.array([pin.log3(rp @ rm.T) for rp, rm in zip(plus.R, minus.R, strict=True)]) / (2 * H)
    np.testing.assert_allclose(w_fd, s.w, rtol=0, atol=TOL_D1)
    np.testing.assert_allclose((plus.w - minus.w) / (2 * H), s.dw, rtol=0, atol=TOL_D2)


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_no_step_in_acceleration_anywhere(name):
    """Acceleration and ω̇ are Lipschitz (bounded jerk) from before the start to after the end."""
    traj = _built(name)
    dt = 2e-4
    s = traj.sample(np.arange(-0.5, traj.duration + 0.5, dt))
    jerk = 8 * JERK if name in EXCITATION else JERK
    assert np.abs(np.diff(s.a, axis=0)).max() / dt <= jerk
    assert np.abs(np.diff(s.dw, axis=0)).max() / dt <= jerk


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_derivatives_are_continuous_at_every_breakpoint(name):
    """At ramp ends, corner blends, segment ends and knots, v, a, ω, ω̇ agree from both sides."""
    traj = _built(name)
    knots = np.array(traj.breakpoints)
    left, right = traj.sample(knots - 1e-9), traj.sample(knots + 1e-9)
    for field in ("v", "a", "w", "dw"):
        np.testing.assert_allclose(getattr(left, field), getattr(right, field), rtol=0, atol=1e-7, err_msg=field)


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_starts_at_home_at_rest(name):
    """p(0) = p0, R(0) = R0 and the twist and its derivative are zero at and before t = 0."""
    s = _built(name).sample(np.array([-1.0, 0.0]))
    np.testing.assert_allclose(s.p, [P0, P0], atol=1e-12)
    np.testing.assert_allclose(s.R, [R0, R0], atol=1e-12)
    for field in ("v", "a", "w", "dw"):
        np.testing.assert_allclose(getattr(s, field), 0.0, atol=1e-12, err_msg=field)


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_ends_at_rest_and_holds_the_final_pose(name):
    """At and after `duration` the pose is constant and the twist and its derivative are zero."""
    traj = _built(name)
    s = traj.sample(traj.duration + np.array([-1e-9, 0.0, 1.0, 100.0]))
    np.testing.assert_allclose(s.p, np.broadcast_to(s.p[1], s.p.shape), atol=1e-12)
    np.testing.assert_allclose(s.R, np.broadcast_to(s.R[1], s.R.shape), atol=1e-12)
    atol = 1e-8 if name in EXCITATION else 1e-9  # its jerk at the end (≈ 6 rad/s³) × the 1e-9 s probe
    for field in ("v", "a", "w", "dw"):
        np.testing.assert_allclose(getattr(s, field), 0.0, atol=atol, err_msg=field)


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_closed_paths_end_at_home_and_open_ones_do_not(name):
    """`closed` is true exactly when the final pose is the home pose."""
    traj = _built(name)
    end = traj.sample(np.array([traj.duration]))
    at_home = np.linalg.norm(end.p[0] - P0) < 1e-9 and _angle(end.R[0] @ R0.T) < 1e-9
    assert traj.closed == at_home
    expected_open = {"helix", "lissajous"}
    assert traj.closed == (name not in expected_open)


@pytest.mark.parametrize("name", SHIPPED_IDS)
def test_rotations_are_orthonormal_with_det_one(name):
    """Every sampled R satisfies R Rᵀ = I and det R = 1."""
    traj = _built(name)
    s = traj.sample(np.linspace(0, traj.duration, 2001))
    np.testing.assert_allclose(s.R @ np.swapaxes(s.R, 1, 2), np.broadcast_to(np.eye(3), s.R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(s.R), 1.0, atol=1e-12)


def test_samples_have_the_documented_shapes_and_keep_the_query_times():
    """sample() takes (N,) times (or a scalar) and returns (N,3) / (N,3,3) arrays and t as given."""
    traj = _built("lissajous")
    t = np.array([-1.0, 0.5, 3.0, 1e3])
    s = traj.sample(t)
    assert isinstance(s, Samples)
    assert s.p.shape == s.v.shape == s.a.shape == s.w.shape == s.dw.shape == (4, 3)
    assert s.R.shape == (4, 3, 3)
    np.testing.assert_array_equal(s.t, t)
    assert traj.sample(1.0).p.shape == (1, 3)


def test_scale_shrinks_positions_but_not_rotations_or_times():
    """With scale 0.5 every position offset from home halves; rotations and duration are unchanged."""
    full, half = _built("lissajous"), _built("lissajous", 0.5)
    t = np.linspace(0, full.duration, 501)
    a, b = full.sample(t), half.sample(t)
    assert half.duration == full.duration
    np.testing.assert_allclose(b.p - P0, 0.5 * (a.p - P0), atol=1e-15)
    np.testing.assert_allclose(b.v, 0.5 * a.v, atol=1e-15)
    np.testing.assert_allclose(b.R, a.R, atol=1e-15)


# --------------------------------------------------------------------------
# SO(3) maths against Pinocchio
# --------------------------------------------------------------------------


def test_so3_map_matches_pinocchio_exp3_and_left_jacobian():
    """R = exp3(φ) R_ref and ω = Jexp3(φ)ᵀ φ̇ (left Jacobian), small and large angles."""
    rng = np.random.default_rng(7)
    directions = rng.normal(size=(40, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    angles = np.concatenate([[0.0, 1e-9, 1e-4, 0.05, 0.0999999, 0.1, 0.1000001, 0.5], rng.uniform(0, 3.1, 32)])
    phi = directions * angles[:, None]
    dphi, ddphi = rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    rot, w, _ = so3_jet(Jet(phi, dphi, ddphi), R0)
    for i in range(40):
        np.testing.assert_allclose(rot[i], pin.exp3(phi[i]) @ R0, atol=1e-14)
        np.testing.assert_allclose(w[i], pin.Jexp3(phi[i]).T @ dphi[i], atol=1e-13)


def test_so3_series_and_closed_forms_agree_where_they_switch():
    """The Taylor branch (θ < 0.1) and the closed forms meet continuously at θ = 0.1."""
    below, above = so3_coefficients(np.array([0.1 - 1e-12])), so3_coefficients(np.array([0.1]))
    for name, lo, hi in zip(("a", "b", "c", "db", "dc"), below, above, strict=True):
        assert lo[0] == pytest.approx(hi[0], rel=1e-11), name


def test_so3_angular_acceleration_matches_finite_differences_through_the_series_switch():
    """ω̇ of exp(φ(t)) is right along a curve through θ = 0, across θ = 0.1 and up to ~3 rad."""
    t = np.linspace(-1.0, 1.0, 4001)

    def curve(t: np.ndarray) -> Jet:
        c = np.array([1.2, -0.7, 0.9])
        x = np.stack([t * c[0] + 0.3 * t**2, t * c[1] - t**3, t * c[2] + 0.5 * np.sin(3 * t)], 1) * 1.6
        d1 = np.stack([c[0] + 0.6 * t, c[1] - 3 * t**2, c[2] + 1.5 * np.cos(3 * t)], 1) * 1.6
        d2 = np.stack([0.6 + 0 * t, -6 * t, -4.5 * np.sin(3 * t)], 1) * 1.6
        return Jet(x, d1, d2)

    h = 1e-6
    _, w, dw = so3_jet(curve(t), R0)
    rp, wp, _ = so3_jet(curve(t + h), R0)
    rm, wm, _ = so3_jet(curve(t - h), R0)
    assert np.linalg.norm(curve(t).x, axis=1).max() > 3.0
    w_fd = np.array([pin.log3(a @ b.T) for a, b in zip(rp, rm, strict=True)]) / (2 * h)
    np.testing.assert_allclose(w_fd, w, atol=1e-8)
    np.testing.assert_allclose((wp - wm) / (2 * h), dw, atol=1e-7)


# --------------------------------------------------------------------------
# What each generator draws
# --------------------------------------------------------------------------


def test_circle_keeps_its_radius_and_plane_and_cruises_at_the_nominal_speed():
    """Home lies on the circle; |p − c| = r in the plane; cruise speed = 2πr / period."""
    spec = CircleSpec(name="c", radius=0.1, plane="xz", center_direction=(0.0, 0.0, 1.0), period=5.0, turns=2, ramp=1.5)
    traj = build_trajectory(spec, P0, R0)
    assert traj.duration == pytest.approx(2 * 5.0 + 1.5) and traj.closed
    s = traj.sample(np.linspace(0, traj.duration, 1001))
    center = P0 + np.array([0.0, 0.0, 0.1])
    np.testing.assert_allclose(np.linalg.norm(s.p - center, axis=1), 0.1, atol=1e-12)
    np.testing.assert_allclose(s.p[:, 1], P0[1], atol=1e-15)  # stays in the x-z plane
    cruise = traj.sample(np.linspace(1.5, traj.duration - 1.5, 101))
    np.testing.assert_allclose(np.linalg.norm(cruise.v, axis=1), 2 * np.pi * 0.1 / 5.0, rtol=1e-12)
    np.testing.assert_allclose(s.R, np.broadcast_to(R0, s.R.shape), atol=1e-15)


def test_partial_turns_end_at_rest_away_from_home():
    """A circle of 1.25 turns is not closed but still stops smoothly."""
    traj = build_trajectory(CircleSpec(name="c", radius=0.1, period=4.0, turns=1.25), P0, R0)
    end = traj.sample(np.array([traj.duration]))
    assert not traj.closed
    np.testing.assert_allclose(end.v, 0.0, atol=1e-15)


def test_helix_rises_pitch_per_turn_along_the_plane_normal():
    """After n turns the helix is n·pitch along the normal, on the same cylinder."""
    spec = HelixSpec(name="h", radius=0.05, plane=(0.0, 0.0, 2.0), pitch=-0.03, period=3.0, turns=2, ramp=1.0)
    traj = build_trajectory(spec, P0, R0)
    s = traj.sample(np.linspace(0, traj.duration, 801))
    np.testing.assert_allclose(s.p[-1], P0 + np.array([0.0, 0.0, -0.06]), atol=1e-12)
    center_xy = P0[:2] - [0.05, 0.0]  # default center: minus the plane's first axis (x)
    np.testing.assert_allclose(np.linalg.norm(s.p[:, :2] - center_xy, axis=1), 0.05, atol=1e-12)
    assert not traj.closed


def test_square_has_straight_sides_at_constant_speed_and_cuts_corners_a_little():
    """Mid-side the speed is side/(period/4) along one axis; each corner is passed within 0.156·b·|ΔV|."""
    spec = SquareSpec(name="s", side=0.2, plane="xy", period=8.0, laps=1, blend=0.5)
    traj = build_trajectory(spec, P0, R0)
    assert traj.duration == pytest.approx(8.0 + 0.5) and traj.closed
    mid = traj.sample(0.25 + np.array([1.0, 3.0, 5.0, 7.0]))  # middle of each side
    speed = 0.2 / 2.0
    np.testing.assert_allclose(mid.v, [[speed, 0, 0], [0, speed, 0], [-speed, 0, 0], [0, -speed, 0]], atol=1e-15)
    np.testing.assert_allclose(mid.a, 0.0, atol=1e-15)
    s = traj.sample(np.linspace(0, traj.duration, 20001))
    corners = P0 + np.array([[0.2, 0, 0], [0.2, 0.2, 0], [0, 0.2, 0]])
    cut = 0.15625 * 0.25 * math.sqrt(2) * speed
    for corner in corners:
        assert np.linalg.norm(s.p - corner, axis=1).min() == pytest.approx(cut, rel=1e-3)
    lo, hi = P0 - 1e-12, P0 + [0.2, 0.2, 0] + 1e-12
    assert np.all((s.p >= lo) & (s.p <= hi))  # blends cut inside, never overshoot


def test_point_to_point_reaches_each_pose_at_rest_on_time_and_turns_about_a_fixed_axis():
    """Move k ends at p0 + offset_k, exp(rotvec_k) R0 (or RPY), at rest; ω stays parallel to the move's axis."""
    spec = PointToPointSpec.model_validate(
        {
            "name": "p",
            "moves": [
                {"offset": [0.1, 0.0, 0.0], "rotvec": [0.0, 0.0, 0.4], "duration": 1.0, "dwell": 0.5},
                {"offset": [0.1, 0.1, 0.0], "rpy": [0.2, 0.0, 0.4], "duration": 2.0},
            ],
        }
    )
    traj = build_trajectory(spec, P0, R0)
    assert traj.duration == pytest.approx(3.5) and not traj.closed
    arrive = traj.sample(np.array([1.0, 1.5, 3.5]))
    np.testing.assert_allclose(arrive.p, P0 + np.array([[0.1, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0]]), atol=1e-15)
    np.testing.assert_allclose(arrive.R[0], pin.exp3(np.array([0, 0, 0.4])) @ R0, atol=1e-14)
    np.testing.assert_allclose(arrive.R[2], pin.rpy.rpyToMatrix(0.2, 0.0, 0.4) @ R0, atol=1e-14)
    for field in ("v", "a", "w", "dw"):
        np.testing.assert_allclose(getattr(arrive, field), 0.0, atol=1e-14)
    during = traj.sample(np.linspace(1.6, 3.4, 50))
    axis = pin.log3(pin.rpy.rpyToMatrix(0.2, 0.0, 0.4) @ pin.exp3(np.array([0, 0, 0.4])).T)
    np.testing.assert_allclose(np.cross(during.w, axis), 0.0, atol=1e-14)
    peak = np.linalg.norm(traj.sample(np.array([0.5])).v)  # minimum-jerk peak speed 1.875 D/T
    assert peak == pytest.approx(1.875 * 0.1 / 1.0)


def test_waypoints_pass_through_every_waypoint_on_time():
    """Positions and rotations (quaternion or rotation vector offsets from home) are hit at their times."""
    q = pin.Quaternion(pin.exp3(np.array([0.3, -0.2, 0.1])))
    points = [
        {"t": 1.0, "position": [0.05, 0.0, 0.0], "quat": list(q.coeffs())},
        {"t": 2.5, "position": [0.0, 0.05, 0.02], "rotvec": [0.0, 0.5, 0.0]},
        {"t": 4.0, "position": [0.02, 0.0, 0.0]},
    ]
    traj = build_trajectory(WaypointsSpec(name="w", points=points), P0, R0)
    assert traj.duration == 4.0 and not traj.closed
    s = traj.sample(np.array([1.0, 2.5, 4.0]))
    np.testing.assert_allclose(s.p - P0, [[0.05, 0, 0], [0, 0.05, 0.02], [0.02, 0, 0]], atol=1e-14)
    np.testing.assert_allclose(s.R[0], q.matrix() @ R0, atol=1e-12)
    np.testing.assert_allclose(s.R[1], pin.exp3(np.array([0.0, 0.5, 0.0])) @ R0, atol=1e-12)
    np.testing.assert_allclose(s.R[2], R0, atol=1e-12)
    assert np.linalg.norm(s.v[1]) > 0  # passes through, does not stop


def test_waypoint_orientations_are_unwrapped_so_a_long_turn_takes_the_short_way_each_step():
    """Turning 3 × 120° about z in 3 steps never spins backwards (log coordinates unwrapped)."""
    step = 2 * np.pi / 3
    points = [{"t": float(k + 1), "rotvec": [0.0, 0.0, (k + 1) * step]} for k in range(3)]
    traj = build_trajectory(WaypointsSpec(name="w", points=points), P0, np.eye(3))
    s = traj.sample(np.linspace(0, 3, 3001))
    assert s.w[:, 2].min() >= -1e-9  # yaw rate never negative
    assert np.trapezoid(s.w[:, 2], s.t) == pytest.approx(2 * np.pi, rel=1e-6)
    assert traj.closed


def test_lissajous_excites_all_six_twist_directions():
    """The twist (v, ω) Gram matrix over the run is well conditioned: persistently exciting (docs/design.md §3 B)."""
    traj = _built("lissajous")
    s = traj.sample(np.arange(0, traj.duration, 1e-2))
    twist = np.hstack([s.v / np.abs(s.v).max(), s.w / np.abs(s.w).max()])
    eig = np.linalg.eigvalsh(twist.T @ twist / len(twist))
    assert eig.min() > 1e-2 * eig.max()


# --------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------

CIRCLE = {"kind": "circle", "name": "c", "radius": 0.1, "period": 4.0}
LISSAJOUS = {"kind": "lissajous", "name": "l", "amplitudes": [0.1, 0, 0], "frequencies": [0.2, 0, 0], "duration": 10.0}


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (CIRCLE | {"period": -1}, "field 'period' must be > 0 (got -1)"),
        (CIRCLE | {"period": "fast"}, "field 'period' must be a number (got 'fast')"),
        (CIRCLE | {"colour": "red"}, "field 'colour' is not a known field (allowed: "),
        (CIRCLE | {"ramp": 9.0}, "field 'ramp' must be <= turns * period = 4 s (got 9)"),
        (CIRCLE | {"plane": "xw"}, "field 'plane' must be 'xy', 'xz', 'yz' or a normal vector"),
        (CIRCLE | {"plane": [0, 0, 0]}, "field 'plane' normal vector must be non-zero"),
        (CIRCLE | {"kind": "spiral"}, "field 'kind' must be one of 'circle', 'helix'"),
        ({"name": "c", "radius": 0.1}, "field 'kind' is required"),
        (LISSAJOUS | {"duration": 0}, "field 'duration' must be > 0 (got 0)"),
        (LISSAJOUS | {"amplitudes": [0.1, 0.1]}, "field 'amplitudes' must be a list of 3 numbers"),
        (LISSAJOUS | {"frequencies": [0.1, -0.1, 0]}, "field 'frequencies[1]' must be >= 0"),
        ({"kind": "square", "name": "s", "side": 0.1, "period": 4, "laps": 1.5}, "field 'laps' must be an integer"),
        ({"kind": "square", "name": "s", "side": 0.1, "period": 4, "blend": 2}, "field 'blend' must be <= period / 4"),
        (
            {"kind": "point-to-point", "name": "p", "moves": [{"offset": [0, 0, 0.1]}]},
            "'moves[0].duration' is required",
        ),
        (
            {
                "kind": "point-to-point",
                "name": "p",
                "moves": [{"duration": 1, "rotvec": [0, 0, 3.1], "rpy": [0, 0, 1]}],
            },
            "'moves[0].rotvec' and 'rpy' are exclusive",
        ),
        ({"kind": "point-to-point", "name": "p", "moves": [{"duration": 1, "rotvec": [0, 0, 3.14]}]}, "< 179 deg"),
        (CIRCLE | {"robots": {"puma560": {"scale": 0}}}, "field 'robots.puma560.scale' must be > 0"),
        (CIRCLE | {"robots": {"puma560": {"sacle": 0.5}}}, "field 'robots.puma560.sacle' is not a known field"),
        ({"kind": "waypoints", "name": "w"}, "field 'points' or 'file' is required"),
        (
            {"kind": "waypoints", "name": "w", "points": [{"t": 2.0}, {"t": 1.0}]},
            "field 'points[1]' time 1 s must be at least 1 ms after the previous waypoint's 2 s (times must increase)",
        ),
        ({"kind": "waypoints", "name": "w", "points": [{"t": 1.0}, {"t": 1.0005}]}, "at least 1 ms after"),
        (
            {"kind": "waypoints", "name": "w", "points": [{"t": 1.0, "quat": [0, 0, 0, 1 + 2e-6]}]},
            "field 'points[0]' quaternion has norm 1.000002; must be unit within 1e-06",
        ),
        (
            {"kind": "waypoints", "name": "w", "points": [{"t": 0.0, "position": [0.1, 0, 0]}, {"t": 1.0}]},
            "t = 0 must be home",
        ),
        ({"kind": "waypoints", "name": "w", "points": [{"t": 1.0, "rotvec": [0, 0, 3.135]}]}, "< 179 deg"),
    ],
)
def test_bad_specs_raise_a_one_line_darc_error_naming_file_field_and_fix(data, expected):
    """Each bad spec fails with "<file>: field '<name>' <what is expected> (got ...); fix the spec"."""
    with pytest.raises(DarcError) as err:
        _spec(data)
    message = str(err.value)
    assert message.startswith("trajectories/test.toml: ")
    assert expected in message
    assert message.endswith("; fix the spec") and "\n" not in message


def test_a_quaternion_within_the_unit_tolerance_is_accepted():
    """|‖q‖ − 1| ≤ 1e-6 passes (a quaternion printed with 7 digits is fine)."""
    spec = _spec({"kind": "waypoints", "name": "w", "points": [{"t": 1.0, "quat": [0, 0, 0, 1 + 5e-7]}]})
    assert build_trajectory(spec, P0, R0).duration == 1.0


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


@pytest.mark.parametrize(
    ("toml", "expected"),
    [
        ('kind = "circle"\nradius = 0.1\nperiod = -1.0\n', "field 'period' must be > 0 (got -1.0)"),
        ('kind = "circle"\nradius = 0.1\nperiod = 4.0\nspeed = 2\n', "field 'speed' is not a known field"),
        ('kind = "circle"\nradius = "big"\nperiod = 4.0\n', "field 'radius' must be a number (got 'big')"),
        ('kind = "ellipse"\nradius = 0.1\n', "field 'kind' must be one of"),
        ('kind = "circle"\nradius = 0.1\nperiod = [4.0\n', "invalid TOML"),
    ],
)
def test_a_bad_toml_file_is_named_in_the_error(tmp_path, toml, expected):
    """Problems in a spec file name that file, then the field and what is expected."""
    path = _write(tmp_path / "mine.toml", toml)
    with pytest.raises(DarcError, match="^" + str(path).replace("\\", "\\\\")) as err:
        load_trajectory_spec(path)
    assert expected in str(err.value)


GOOD_CSV = "t,x,y,z,qx,qy,qz,qw\n0,0,0,0,0,0,0,1\n1,0.05,0,0,0,0,0,1\n2,0,0,0,0,0,0,1\n"


@pytest.mark.parametrize(
    ("csv", "expected"),
    [
        ("t,x,y,z,qx,qy,qw\n1,0,0,0,0,0,1\n", "missing: ['qz']"),
        ("t,x,y,z,qx,qy,qz,qw,speed\n1,0,0,0,0,0,0,1,3\n", "unknown: ['speed']"),
        ("t,x,y,z,qx,qy,qz,qw\n1,0,nan,0,0,0,0,1\n", "line 2 column 'y' is not a finite number"),
        ("t,x,y,z,qx,qy,qz,qw\n1,0,abc,0,0,0,0,1\n", "line 2 has a non-numeric value"),
        ("t,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,1\n", "line 2 has 7 values, expected 8"),
        ("t,x,y,z,qx,qy,qz,qw\n2,0,0,0,0,0,0,1\n1,0,0,0,0,0,0,1\n", "line 3 time 1 s must be at least 1 ms after"),
        ("t,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,0,1\n1.0002,0,0,0,0,0,0,1\n", "must be at least 1 ms after"),
        (
            "t,x,y,z,qx,qy,qz,qw\n1,0,0,0,0,0,0.1,1\n",
            "line 2 quaternion has norm 1.00498756; must be unit within 1e-06",
        ),
        ("t,x,y,z,qx,qy,qz,qw\n-1,0,0,0,0,0,0,1\n", "line 2 time must be >= 0 s"),
        ("# only a comment\n", "empty waypoints file"),
    ],
)
def test_a_bad_waypoint_csv_is_named_in_the_error(tmp_path, csv, expected):
    """CSV problems (columns, NaN, order, spacing, quaternion norm) name the file and line."""
    path = _write(tmp_path / "bad.csv", csv)
    with pytest.raises(DarcError) as err:
        load_trajectory_spec(path)
    message = str(err.value)
    assert message.startswith(str(path)) and expected in message and message.endswith("; fix the CSV")


def test_a_spec_pointing_at_a_missing_csv_says_where_it_looked(tmp_path):
    """A waypoints `file` that does not exist is reported with the resolved path."""
    path = _write(tmp_path / "w.toml", 'kind = "waypoints"\nfile = "nowhere.csv"\n')
    with pytest.raises(DarcError, match=r"nowhere\.csv: cannot read waypoints file"):
        load_trajectory_spec(path)


def test_a_good_csv_in_any_folder_loads(tmp_path):
    """A CSV with comment lines and columns in any order is a valid waypoints path."""
    text = "# demo\nqw,t,x,y,z,qx,qy,qz\n" + "".join(
        f"{r[7]},{r[0]},{r[1]},{r[2]},{r[3]},{r[4]},{r[5]},{r[6]}\n"
        for r in (line.split(",") for line in GOOD_CSV.strip().splitlines()[1:])
    )
    traj = build_trajectory(load_trajectory_spec(_write(tmp_path / "mine.csv", text)), P0, R0)
    assert traj.duration == 2.0 and traj.closed
    np.testing.assert_allclose(traj.sample(np.array([1.0])).p[0], P0 + np.array([0.05, 0, 0]), atol=1e-15)


def test_an_unknown_name_lists_the_shipped_trajectories():
    """`--trajectory nope` says which names exist."""
    with pytest.raises(DarcError, match=r"unknown trajectory 'nope'; use one of: .*circle.*lissajous"):
        load_trajectory_spec("nope")


def test_a_missing_file_or_wrong_suffix_is_a_darc_error(tmp_path):
    """Paths must exist and end in .toml or .csv."""
    with pytest.raises(DarcError, match="no such trajectory file"):
        load_trajectory_spec(tmp_path / "absent.toml")
    with pytest.raises(DarcError, match=r"must end in \.toml or \.csv"):
        load_trajectory_spec(tmp_path / "spec.json")


def test_a_non_positive_scale_is_a_darc_error():
    """build_trajectory refuses scale ≤ 0 (a robots.<name>.scale typo)."""
    with pytest.raises(DarcError, match="scale must be a number > 0"):
        build_trajectory(load_trajectory_spec("circle"), P0, R0, scale=0.0)


def test_models_forbid_unknown_fields_and_have_the_documented_defaults():
    """Specs are strict pydantic models; defaults: xy plane, 1 turn, 1 s ramp, no robot overrides."""
    spec = _spec(CIRCLE)
    assert isinstance(spec, CircleSpec)
    assert (spec.plane, spec.turns, spec.ramp, spec.robots, spec.description) == ("xy", 1.0, 1.0, {}, "")
    assert isinstance(_spec(LISSAJOUS), LissajousSpec)
