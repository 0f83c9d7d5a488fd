"""What run.rrd shows when opened: the 3-D eye, V_s / bound, θ̂ beside θ and its bounds, the tabs."""

from __future__ import annotations

import math
import shutil
import subprocess
from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pytest
from rerun.chunk import RrdReader

from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.recorders.rerun import EYE_MARGIN, RerunRecorder, robot_reach, view_eye, write_rrd
from darc_cli.recorders.rerun_scene import LOG_VIEW, write_comparison_rrd
from darc_cli.recorders.rerun_setup import (
    FOV_Y,
    MIN_ASPECT,
    Eye,
    certificate_log10,
    certificate_ratio,
    entity_part,
    framing_eye,
)
from darc_cli.robot import Robot, load_robot
from darc_cli.runs import record_run
from darc_cli.simulation import prepare

#: the .rrd tests start the Rerun writer process
TABS = ["Tracking", "Estimates", "Torques", "Certificate"]


def config(controller: str = "darc", robot: str = "ur5") -> dict[str, Any]:
    return {"robot": robot, "controller": {"kind": controller}, "scenario": "payload", "duration": 0.3}


# --------------------------------------------------------------------------
# the eye
# --------------------------------------------------------------------------


def in_view(eye: Eye, points: np.ndarray, fov_y: float = FOV_Y, aspect: float = MIN_ASPECT) -> np.ndarray:
    """Which points lie inside the eye's frustum (vertical ``fov_y``, width/height ``aspect``)."""
    position, target, up = (np.array(v) for v in (eye.position, eye.look_target, eye.up))
    forward = (target - position) / np.linalg.norm(target - position)
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    upward = np.cross(right, forward)
    v = np.asarray(points) - position
    z = v @ forward
    tan_y = math.tan(0.5 * fov_y)
    return (z > 0) & (np.abs(v @ right) <= z * aspect * tan_y) & (np.abs(v @ upward) <= z * tan_y)


def home_frames(robot: Robot) -> np.ndarray:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q_home)
    return np.array([f.translation for f in data.oMf])


@pytest.mark.parametrize("name", ["ur5", "ur10", "puma560"])
def test_the_eye_frames_the_robot_at_home_and_the_whole_desired_path(name: str) -> None:
    """view_eye holds every model frame at home and every desired-path point, with margin, in Rerun's
    default 55° view at the narrowest aspect framed for, and is no farther back than that needs."""
    prep = prepare(config(robot=name))
    path = prep.desired_path(1)
    eye = view_eye(prep.robot, path)
    points = np.vstack([home_frames(prep.robot), path])
    assert in_view(eye, points).all()
    margin = EYE_MARGIN * robot_reach(prep.robot)
    grown = np.vstack([points + margin * d for d in np.vstack([np.eye(3), -np.eye(3)])])
    assert in_view(eye, grown).all()  # the links' thickness and the actual path's offset fit too
    assert not in_view(eye, grown, fov_y=0.9 * FOV_Y).all()  # no farther back than it takes


def test_a_path_far_from_the_robot_is_framed_with_it() -> None:
    """A desired path 2 m beside the base: the eye backs off until the base, the arm and the path all fit."""
    robot = load_robot("ur5")
    t = np.linspace(0.0, 2 * np.pi, 200)
    path = np.column_stack([2.0 + 0.3 * np.cos(t), 0.3 * np.sin(t), np.full_like(t, 0.5)])
    eye = view_eye(robot, path)
    assert in_view(eye, np.vstack([home_frames(robot), path])).all()
    assert np.linalg.norm(np.subtract(eye.position, eye.look_target)) > 2.0


def test_framing_eye_backs_off_until_the_widest_point_touches_the_frustum() -> None:
    """framing_eye looks at the bounding box's centre along the given direction, from d = z + |x| / tan α + m / sin α
    of the point that needs most, up = +z."""
    points = np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.5, 0.0]])
    eye = framing_eye(points, 0.1, np.array([0.0, 1.0, 0.0]), elevation=0.0, fov_y=math.radians(60), aspect=1.0)
    centre = np.array([0.0, 0.25, 0.0])
    np.testing.assert_allclose(eye.look_target, centre)
    d = -0.25 + 1.0 / math.tan(math.radians(30)) + 0.1 / math.sin(math.radians(30))  # (±1, 0, 0) across the view
    np.testing.assert_allclose(eye.position, centre + np.array([0.0, d, 0.0]))
    assert eye.up == (0.0, 0.0, 1.0)


def test_the_certificate_ratio_is_nan_where_the_bound_is_not_positive() -> None:
    """V_s / bound divides where the bound is positive and finite, NaN elsewhere (0 / 0 at a start on the path)."""
    ratio = certificate_ratio(np.array([0.0, 1.0, 2.0, 1.0, np.nan]), np.array([0.0, 4.0, -1.0, np.inf, 1.0]))
    np.testing.assert_array_equal(ratio, [np.nan, 0.25, np.nan, np.nan, np.nan])


def test_the_certificate_logarithms_are_nan_where_a_side_is_not_positive() -> None:
    """log₁₀ V_s and log₁₀ bound are the base-10 logarithms where positive and finite, NaN elsewhere (V_s = 0)."""
    log_V, log_b = certificate_log10(np.array([0.0, 1e-3, 10.0, np.nan]), np.array([1.0, 0.0, 100.0, np.inf]))
    np.testing.assert_array_equal(log_V, [np.nan, -3.0, 1.0, np.nan])
    np.testing.assert_array_equal(log_b, [0.0, np.nan, 2.0, np.nan])


# --------------------------------------------------------------------------
# a real run.rrd
# --------------------------------------------------------------------------


def rerun_cli(*args: str) -> subprocess.CompletedProcess:
    exe = shutil.which("rerun")
    assert exe, "the rerun CLI is not installed"
    return subprocess.run([exe, *args], capture_output=True, text=True, timeout=120)


def scalars(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every Scalars entity of an .rrd as (sim_time s, values (n, k)), sorted by time."""
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = defaultdict(list)
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        names = [n for n in batch.schema.names if n.endswith("Scalars:scalars")]
        if chunk.is_static or not names or "sim_time" not in batch.schema.names:
            continue
        t = batch.column("sim_time").cast("int64").to_numpy() * 1e-9
        parts[chunk.entity_path].append((t, np.array(batch.column(names[0]).to_pylist(), dtype=float)))
    out = {}
    for entity, chunks in parts.items():
        t = np.concatenate([c[0] for c in chunks])
        v = np.concatenate([c[1] for c in chunks])
        order = np.argsort(t, kind="stable")
        out[entity] = (t[order], v[order])
    return out


def one(value: Any) -> Any:
    """A component's value, unwrapped from a one-element list (as Rerun stores most)."""
    return value[0] if isinstance(value, list) and len(value) == 1 else value


def blueprint(path: Path) -> dict[str, dict[str, Any]]:
    """The default blueprint's entities (views, containers, their parts), component → last value."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    out: dict[str, dict[str, Any]] = {}
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        out.setdefault(chunk.entity_path, {}).update(
            {n.split(":")[-1]: one(batch.column(n).to_pylist()[-1]) for n in batch.schema.names if ":" in n})
    return out


def tab_names(parts: dict[str, dict[str, Any]]) -> list[str]:
    """Display names of the Tabs container's children, in order."""
    (tabs,) = [p for p in parts.values() if p.get("container_kind") == 1]  # ContainerKind.Tabs
    return [parts["/" + child]["display_name"] for child in tabs["contents"]]


@pytest.fixture(scope="module")
def darc_run(tmp_path_factory: pytest.TempPathFactory):
    """A 0.3 s darc run on ur5 with a payload, both recorders."""
    prep = prepare(config())
    record = record_run(prep, [McapRecorder(), RerunRecorder()], root=tmp_path_factory.mktemp("logs"))
    assert record.summary["status"] == "complete"
    return prep, record


@pytest.mark.process
def test_run_rrd_shows_v_s_over_its_bound_under_one(darc_run) -> None:
    """run.rrd verifies and holds V_s / bound (= V_s / bound where logged, every thinned sample but the first,
    in (0, 1]) beside a line at 1, and the raw V_s and bound."""
    _, record = darc_run
    path = record.folder / "run.rrd"
    out = rerun_cli("rrd", "verify", str(path))
    assert out.returncode == 0, out.stdout + out.stderr
    s = scalars(path)
    t_V, V = s["/tracking/lyapunov/V_s"]
    t_b, bound = s["/tracking/lyapunov/bound"]
    t_r, ratio = s["/tracking/lyapunov/V_s_over_bound"]
    np.testing.assert_array_equal(t_V, t_b)
    np.testing.assert_array_equal(t_r, t_V[1:])  # the first sample is 1 by definition: left out
    np.testing.assert_allclose(ratio[:, 0], V[1:, 0] / bound[1:, 0], rtol=1e-12)
    assert np.all(np.isfinite(ratio)) and np.all(ratio > 0) and np.all(ratio <= 1.0)
    t_one, one = s["/tracking/lyapunov/one"]
    np.testing.assert_array_equal(one, 1.0)
    assert t_one[0] == t_V[0] and t_one[-1] == pytest.approx(0.3, abs=2e-3)


@pytest.mark.process
def test_each_estimate_is_drawn_beside_the_truth_and_the_projection_bounds(darc_run) -> None:
    """Per parameter: θ̂ at every thinned sample, the plant's θ (constant here) and [θ_min, θ_max] around θ̂."""
    prep, record = darc_run
    s = scalars(record.folder / "run.rrd")
    theta = prep.theta_true
    for k, name in enumerate(prep.parameter_names):
        e = f"/adaptation/{entity_part(name)}"
        _, estimate = s[f"{e}/estimate"]
        _, true = s[f"{e}/true"]
        _, bounds = s[f"{e}/bounds"]
        np.testing.assert_array_equal(true[:, 0], theta[0, k])
        np.testing.assert_array_equal(bounds, [[prep.controller.theta_min[k], prep.controller.theta_max[k]]] * 2)
        assert np.all(bounds[0, 0] <= estimate[:, 0]) and np.all(estimate[:, 0] <= bounds[0, 1]), name


@pytest.mark.process
def test_the_blueprint_opens_on_tracking_with_an_eye_framing_the_run(darc_run, tmp_path) -> None:
    """The default blueprint's tabs read Tracking, Estimates, Torques, Certificate; the 3-D view has an orbit eye
    at view_eye(robot, desired path); the replay (darc replay) draws the same blueprint."""
    prep, record = darc_run
    eye = view_eye(prep.robot, prep.desired_path(1))
    replayed = write_rrd(read_mcap(record.folder / "run.mcap"), tmp_path / "replay.rrd")
    for path in (record.folder / "run.rrd", replayed):
        parts = blueprint(path)
        assert tab_names(parts) == TABS
        (controls,) = [p for e, p in parts.items() if e.endswith("/EyeControls3D")]
        np.testing.assert_allclose(controls["position"], eye.position, rtol=1e-6)
        np.testing.assert_allclose(controls["look_target"], eye.look_target, rtol=1e-6)
        assert controls["kind"] == 2  # Eye3DKind.Orbital
        names = {p.get("display_name") for p in parts.values()}
        assert "V_s / bound (the certificate holds while ≤ 1)" in names


@pytest.mark.process
def test_a_controller_without_a_bound_draws_v_s_alone(tmp_path) -> None:
    """A PD run: no bound, no V_s / bound, no θ̂; its tabs are Tracking, Torques and Certificate (V_s alone)."""
    prep = prepare(config("pd"))
    record = record_run(prep, [RerunRecorder()], root=tmp_path)
    path = record.folder / "run.rrd"
    s = scalars(path)
    assert "/tracking/lyapunov/V_s" in s
    assert not {"/tracking/lyapunov/bound", "/tracking/lyapunov/V_s_over_bound"} & set(s)
    parts = blueprint(path)
    assert tab_names(parts) == ["Tracking", "Torques", "Certificate"]
    assert "V_s and its bound" not in {p.get("display_name") for p in parts.values()}


@pytest.mark.process
def test_the_comparison_rrd_names_its_tabs_alike(darc_run, tmp_path) -> None:
    """darc compare --rrd's blueprint uses the same tab names: Tracking, Estimates, Torques."""
    _, record = darc_run
    run = read_mcap(record.folder / "run.mcap")
    path = write_comparison_rrd([("a", run), ("b", run)], tmp_path / "compare.rrd")
    assert tab_names(blueprint(path)) == TABS[:3]


def strip_chunks(path: Path, entity: str) -> list[dict[str, Any]]:
    """Each chunk of ``entity`` as component → first row's value, with ``static``."""
    out = []
    for chunk in RrdReader(path).stream().to_chunks():
        if chunk.entity_path == entity:
            batch = chunk.to_record_batch()
            row = {n.split(":")[-1]: batch.column(n).to_pylist()[0] for n in batch.schema.names if ":" in n}
            out.append(row | {"static": chunk.is_static})
    return out


def view_contents(parts: dict[str, dict[str, Any]], class_identifier: str) -> list[list[str]]:
    """The content queries of every view of one class."""
    views = [e for e, p in parts.items() if p.get("class_identifier") == class_identifier]
    queries = [parts[f"{v}/ViewContents"]["query"] for v in views]
    return [q if isinstance(q, list) else [q] for q in queries]


def included(entity: str, queries: list[str]) -> bool:
    """Whether a view's content queries (``/a/**`` or exact paths, no exclusions here) take ``entity``."""
    assert not any(q.startswith("-") for q in queries)
    return any(entity == q or (q.endswith("/**") and entity.startswith(q[:-2])) for q in queries)


@pytest.mark.process
def test_the_3d_view_draws_the_desired_and_the_actual_ee_path(darc_run, tmp_path) -> None:
    """run.rrd and its replay hold the whole desired EE path as one static strip and the actual path as timed
    strips, in distinct colours, both in UI points (the desired one wider), framed by the root link and
    taken by the 3-D view's contents."""
    prep, record = darc_run
    replayed = write_rrd(read_mcap(record.folder / "run.mcap"), tmp_path / "replay.rrd")
    desired_path = prep.desired_path(1)  # 300 steps: fewer than the points kept
    for path in (record.folder / "run.rrd", replayed):
        (desired,) = strip_chunks(path, "/ee/desired/path")
        assert desired["static"] and desired["frame"] == ["world"]
        np.testing.assert_allclose(np.array(desired["strips"][0]), desired_path, atol=1e-6)
        actual = strip_chunks(path, "/ee/actual/path/0000")
        assert [c["static"] for c in actual] == [False]
        points = np.array(actual[0]["strips"][0])
        assert points.shape == (300, 3)
        assert np.max(np.linalg.norm(points - desired_path[: len(points)], axis=1)) < 5e-3  # it tracks
        (r_desired,), (r_actual,) = desired["radii"], actual[0]["radii"]
        assert r_desired < r_actual < 0  # negative: UI points, visible at any zoom
        assert desired["colors"] != actual[0]["colors"]
        (queries,) = view_contents(blueprint(path), "3D")
        assert included("/ee/desired/path", queries) and included("/ee/actual/path/0000", queries)


@pytest.mark.process
def test_the_certificate_tab_opens_on_log10_v_s_under_log10_of_its_bound(darc_run) -> None:
    """log₁₀ V_s and log₁₀ bound at every thinned sample but the first, finite, equal to the logarithms of the
    logged V_s and bound, V_s's under the bound's (the certificate holds), both varying; they are the
    Certificate tab's first plot."""
    _, record = darc_run
    path = record.folder / "run.rrd"
    s = scalars(path)
    t_V, V = s["/tracking/lyapunov/V_s"]
    _, bound = s["/tracking/lyapunov/bound"]
    t_lv, log_V = s["/tracking/lyapunov/log10_V_s"]
    t_lb, log_b = s["/tracking/lyapunov/log10_bound"]
    positive = V[1:, 0] > 0
    np.testing.assert_array_equal(t_lv, t_V[1:][positive])
    np.testing.assert_array_equal(t_lb, t_V[1:])
    np.testing.assert_allclose(log_V[:, 0], np.log10(V[1:, 0][positive]), rtol=1e-12)
    np.testing.assert_allclose(log_b[:, 0], np.log10(bound[1:, 0]), rtol=1e-12)
    assert np.all(np.isfinite(log_V)) and np.all(np.isfinite(log_b))
    assert np.all(log_V[:, 0] <= log_b[positive, 0])
    assert np.ptp(log_V) > 0.5 and np.ptp(log_b) > 0.5
    parts = blueprint(path)
    (certificate,) = [p for p in parts.values() if p.get("display_name") == "Certificate"]
    first = parts["/" + certificate["contents"][0]]
    assert first["display_name"] == LOG_VIEW
    queries = parts["/" + certificate["contents"][0] + "/ViewContents"]["query"]
    assert queries == ["/tracking/lyapunov/log10_V_s", "/tracking/lyapunov/log10_bound"]
