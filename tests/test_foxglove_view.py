"""run.mcap in Foxglove: the 3-D channels decode with third-party tools and match Pinocchio.

A real darc run is recorded once; its file is read with the ``mcap`` library and
``mcap-protobuf-support`` (the schemas come from the file itself), and compared
with ``foxglove-schemas-protobuf`` and with forward kinematics recomputed here.
"""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from darc_cli.errors import DarcError
from darc_cli.recorders.foxglove_view import VIEW_TOPICS, urdf_visuals
from darc_cli.recorders.mcap import McapRecorder
from darc_cli.recorders.mcap_reader import read_mcap
from darc_cli.runs import record_run
from darc_cli.simulation import prepare

CONFIG = {"robot": "ur5", "controller": {"kind": "darc"}, "duration": 1.5}
OLD = Path(__file__).parent / "data" / "run_v0_mcap-integrity.mcap"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple:
    """A 1.5 s darc run on ur5 (two blocks) recorded with the 3-D channels at 100 Hz: (prep, run.mcap)."""
    prep = prepare(CONFIG)
    record = record_run(prep, [McapRecorder(process=False)], root=tmp_path_factory.mktemp("logs"))
    assert record.summary["status"] == "complete"
    return prep, record.folder / "run.mcap"


def _decoded(path: Path) -> tuple[dict, dict[str, list]]:
    """Channels by topic, and every message decoded by mcap-protobuf-support (with its log time)."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        channels = {c.topic: c for c in reader.get_summary().channels.values()}
        out: dict[str, list] = defaultdict(list)
        for _schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=False):
            out[channel.topic].append((message.log_time, decoded))
    return channels, out


def test_view_schemas_are_foxglove_published_ones_field_for_field(recorded):
    """Each 3-D channel's schema record holds exactly foxglove-schemas-protobuf's descriptor of its type."""
    _, path = recorded
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    package = {"foxglove.FrameTransforms": FrameTransforms, "foxglove.SceneUpdate": SceneUpdate,
               "foxglove.PoseInFrame": PoseInFrame}
    schemas = {s.id: s for s in summary.schemas.values()}
    for channel in summary.channels.values():
        if channel.topic not in VIEW_TOPICS:
            continue
        schema = schemas[channel.schema_id]
        assert schema.name == VIEW_TOPICS[channel.topic] and schema.encoding == "protobuf"
        files = {f.name: f for f in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file}
        top = package[schema.name].DESCRIPTOR.file
        stack, seen = [top], set()
        while stack:  # the type's file and every file it imports, each equal to the package's
            fd = stack.pop()
            if fd.name in seen:
                continue
            seen.add(fd.name)
            want = descriptor_pb2.FileDescriptorProto()
            fd.CopyToProto(want)
            assert files[fd.name] == want, fd.name
            stack += list(fd.dependencies)
        assert set(files) == seen


def test_tf_equals_pinocchio_forward_kinematics_of_recorded_q(recorded):
    """Chaining /tf from world to each link gives Pinocchio's placement of that link at the sample's q (< 1e-9 m)."""
    prep, path = recorded
    data = read_mcap(path)
    _, msgs = _decoded(path)
    model = pin.buildModelFromUrdf(str(prep.robot.urdf_path))
    pdata = model.createData()
    t_index = {round(t * 1e9): k for k, t in enumerate(data.t)}
    tf = msgs["/tf"]
    assert len(tf) == 150 and [t for t, _ in tf] == [round(k * 0.01 * 1e9) for k in range(150)]  # 100 Hz, 1.5 s
    links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    for log_time, message in tf:
        k = t_index[log_time]
        pin.framesForwardKinematics(model, pdata, data.q[k])
        parent = {}
        for x in message.transforms:
            assert x.timestamp.ToNanoseconds() == log_time and x.parent_frame_id and x.child_frame_id
            q = x.rotation
            parent[x.child_frame_id] = (x.parent_frame_id, pin.SE3(pin.Quaternion(q.w, q.x, q.y, q.z).matrix(),
                                                                   np.array([x.translation.x, x.translation.y,
                                                                             x.translation.z])))
        assert set(links) - {"world"} <= set(parent)  # every URDF link has its transform
        for link in links:
            M, name = pin.SE3.Identity(), link
            while name != "world":
                name, step = parent[name]
                M = step * M
            want = pdata.oMf[model.getFrameId(link)]
            np.testing.assert_allclose(M.translation, want.translation, rtol=0, atol=1e-9)
            np.testing.assert_allclose(M.rotation, want.rotation, rtol=0, atol=1e-9)


def test_scene_carries_every_urdf_mesh_and_both_ee_paths(recorded):
    """/scene holds the bytes of every visual mesh file of the URDF on its link's frame, the desired path and
    the actual path (segments that join up to the recorded EE positions at the samples)."""
    prep, path = recorded
    data = read_mcap(path)
    _, msgs = _decoded(path)
    scene = msgs["/scene"]
    assert scene[0][0] == 0
    entities = {e.id: e for _, update in scene for e in update.entities}
    visuals, missing = urdf_visuals(prep.robot.urdf_path, prep.robot.package_dirs)
    assert not missing and len([v for v in visuals if v.kind == "mesh"]) == 7
    for vis in visuals:
        entity = entities[f"robot/{vis.link}"]
        assert entity.frame_id == vis.link and entity.frame_locked
        assert any(m.data == vis.path.read_bytes() and m.media_type == "model/vnd.collada+xml"
                   for m in entity.models), vis.filename
    desired = np.array([[p.x, p.y, p.z] for p in entities["ee/desired/path"].lines[0].points])
    np.testing.assert_array_equal(desired, prep.desired.p_d[::10])
    segments = sorted(k for k in entities if k.startswith("ee/actual/path/"))
    assert len(segments) == 2
    actual = [np.array([[p.x, p.y, p.z] for p in entities[k].lines[0].points]) for k in segments]
    np.testing.assert_array_equal(np.vstack([actual[0], actual[1][1:]]), data.p[::10])


def test_pose_in_frame_channels_equal_the_recorded_ee_poses(recorded):
    """/ee/actual/pose and /ee/desired/pose are PoseInFrame in 'world' equal to p, R and p_d, R_d at the samples."""
    _, path = recorded
    data = read_mcap(path)
    _, msgs = _decoded(path)
    for topic, p, R in (("/ee/actual/pose", data.p, data.R), ("/ee/desired/pose", data.p_d, data.R_d)):
        assert len(msgs[topic]) == 150
        for log_time, m in msgs[topic]:
            k = round(log_time * 1e-9 / 0.001)
            assert m.frame_id == "world" and m.timestamp.ToNanoseconds() == log_time
            o = m.pose.orientation
            np.testing.assert_array_equal([m.pose.position.x, m.pose.position.y, m.pose.position.z], p[k])
            np.testing.assert_allclose(pin.Quaternion(o.w, o.x, o.y, o.z).matrix(), R[k], atol=1e-12)


def test_every_message_carries_or_its_channel_names_its_elements(recorded):
    """No message reads as bare numbers: names and frame ids in every message, or named in its channel metadata."""
    prep, path = recorded
    channels, msgs = _decoded(path)
    joints = list(prep.robot.model.names[1:])
    for topic, channel in channels.items():
        assert msgs[topic], topic
        names = json.loads(channel.metadata.get("names", "{}"))
        for _, m in msgs[topic]:
            for fd, value in m.ListFields():
                if fd.is_repeated and fd.type == fd.TYPE_DOUBLE:  # a vector: its elements named
                    assert len(names[fd.name]) == len(value), (topic, fd.name)
            if topic == "/joint_state":
                assert list(m.name) == joints and len(m.effort_limit) == 6
            elif topic == "/adaptation":
                assert list(m.name) == list(prep.parameter_names) and len(m.theta_min) == len(m.name)
            elif topic in ("/ee/actual", "/ee/desired", "/ee/actual/pose", "/ee/desired/pose"):
                assert m.frame_id == "world"
            elif topic == "/tf":
                assert all(x.parent_frame_id and x.child_frame_id for x in m.transforms)
            elif topic == "/scene":
                assert all(e.frame_id and e.id for e in m.entities)
            elif topic != "/events":
                assert channel.metadata["frame_id"] == "world"
    assert json.loads(channels["/control"].metadata["names"])["tau"] == joints


def test_view_rate_is_configurable_and_optional(tmp_path):
    """view_hz=50 halves the 3-D samples; view_hz=None writes none; a rate ≤ 0 is refused."""
    config = {"robot": "ur5", "controller": {"kind": "pd"}, "duration": 0.2}
    slow = record_run(prepare(config), [McapRecorder(view_hz=50, process=False)], root=tmp_path / "a").folder
    none = record_run(prepare(config), [McapRecorder(view_hz=None, process=False)], root=tmp_path / "b").folder
    slow, none = slow / "run.mcap", none / "run.mcap"
    assert len(_decoded(slow)[1]["/tf"]) == 10
    assert not set(VIEW_TOPICS) & set(_decoded(none)[0])
    np.testing.assert_array_equal(read_mcap(slow).q, read_mcap(none).q)
    for bad in (0.0, -5.0, float("nan")):
        with pytest.raises(DarcError, match="3-D view rate"):
            McapRecorder(view_hz=bad)


def test_reader_decodes_a_file_written_before_the_3d_channels():
    """tests/data holds a 0.05 s run.mcap of the mcap-integrity format (names once per chunk, no 3-D channels):
    it still reads, and its EE positions are the forward kinematics of its q."""
    data = read_mcap(OLD)
    assert data.complete and data.steps == 50 and data.stop_reason == "completed"
    assert data.joint_names[0] == "shoulder_pan_joint" and len(data.parameter_names) == 22
    assert data.theta_min.shape == (22,) and data.tau_max.shape == (6,)
    model = pin.buildModelFromXML(data.urdf)
    pdata = model.createData()
    ee = model.getFrameId("tool0")
    for k in (0, 25, 49):
        pin.framesForwardKinematics(model, pdata, data.q[k])
        np.testing.assert_allclose(pdata.oMf[ee].translation, data.p[k], atol=1e-12)
    np.testing.assert_array_equal(data.t, np.arange(50) * 1e-3)


def test_shipped_layout_names_only_channels_and_fields_the_recording_has(recorded):
    """layouts/darc.json: every panel is placed, every plotted path resolves to a number in a recorded message,
    the 3-D panel's topics and the log panel's topic are channels of run.mcap."""
    import re

    _, path = recorded
    channels, msgs = _decoded(path)
    layout = json.loads((Path(__file__).parents[1] / "layouts" / "darc.json").read_text())
    configs = layout["configById"]

    def placed(node: object) -> list[str]:
        return [node] if isinstance(node, str) else placed(node["first"]) + placed(node["second"])  # type: ignore[index]

    assert sorted(placed(layout["layout"])) == sorted(configs)
    kinds = {key.split("!")[0] for key in configs}
    assert {"3D", "Plot", "RosOut"} <= kinds
    for key, config in configs.items():
        if key.startswith("Plot!"):
            for p in config["paths"]:
                topic, *fields = p["value"].split(".")
                value = msgs[topic][-1][1]
                for f in fields:
                    name, index = re.fullmatch(r"(\w+)(?:\[(\d+)\])?", f).groups()  # type: ignore[union-attr]
                    value = getattr(value, name)
                    value = value[int(index)] if index is not None else value
                assert isinstance(value, float), p["value"]
        elif key.startswith("3D!"):
            assert set(config["topics"]) <= set(channels)
        elif key.startswith("RosOut!"):
            assert config["topicToRender"] in channels


def test_hand_written_pose_bytes_decode_to_the_same_doubles():
    """The NumPy-written Vector3/Quaternion fields parse with Foxglove's classes to the very doubles given,
    zeros and negative zeros included (every double is written)."""
    from foxglove_schemas_protobuf.Pose_pb2 import Pose

    from darc_cli.recorders.foxglove_view import vec_quats

    rng = np.random.default_rng(3)
    xyz = np.vstack([rng.normal(size=(4, 3)), [[0.0, -0.0, 1e-300]]])
    quat = np.vstack([rng.normal(size=(4, 4)), [[0.0, 0.0, -0.0, 1.0]]])
    for row, (p, q) in zip(vec_quats(xyz, quat, 1, 2), zip(xyz, quat, strict=True), strict=True):
        pose = Pose.FromString(row.tobytes())
        got = [pose.position.x, pose.position.y, pose.position.z]
        rot = [pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w]
        assert np.array(got).tobytes() == p.tobytes() and np.array(rot).tobytes() == q.tobytes()


@pytest.mark.parametrize("name", ["ur5", "ur10", "puma560"])
def test_compiled_frame_kinematics_write_the_python_paths_bytes(name):
    """The 3-D view's frame placements through the compiled kinematics give every /tf, pose and /scene byte
    the Python path (Pinocchio's framesForwardKinematics per row) gives, on every shipped robot."""
    from darc_cli import native
    from darc_cli.recorders.foxglove_view import View
    from darc_cli.recorders.rows import view_setup
    from darc_cli.robot import load_robot

    if not native.available():
        pytest.skip("the compiled extension is not built")
    robot = load_robot(name)
    rng = np.random.default_rng(7)
    n = 1000
    q = robot.q_home + rng.uniform(-1.0, 1.0, size=(n, 6))
    rows = {"seq": np.arange(n, dtype=float), "q": q, "p": rng.normal(size=(n, 3)),
            "R": np.array([pin.rpy.rpyToMatrix(*a) for a in rng.normal(size=(n, 3))]),
            "p_d": rng.normal(size=(n, 3)), "R_d": np.array([pin.rpy.rpyToMatrix(*a) for a in rng.normal(size=(n, 3))])}
    log_ns = np.arange(n, dtype=np.int64) * 1_000_000 + 123
    setup = view_setup(robot, rows["p_d"], 1000.0, 1, 100.0)
    compiled = View(setup)
    with native.python_only():
        python = View(setup)
    assert compiled.compiled is not None and python.compiled is None
    got, want = compiled.block(rows, log_ns), python.block(rows, log_ns)
    assert len(got) == len(want) > 100 and got == want
