"""The robot in 3-D for Foxglove: the ``/tf``, ``/scene`` and EE ``PoseInFrame`` channels of ``run.mcap``.

Schemas are Foxglove's published ones (the ``foxglove-schemas-protobuf`` package's
descriptors, registered as they are), so Foxglove's 3-D panel draws the run from the
MCAP alone:

=================  ========================  ==============================================
topic              schema                    what
=================  ========================  ==============================================
/tf                foxglove.FrameTransforms  one transform per URDF joint, parent link →
                                             child link, from Pinocchio forward kinematics of
                                             the recorded ``q``; plus ``world`` → the root
                                             link when the URDF's root is not ``world``
/scene             foxglove.SceneUpdate      at t = 0: one entity per link carrying its
                                             visuals (meshes embedded as ``ModelPrimitive``
                                             data, so no package path is needed; boxes,
                                             cylinders, spheres as primitives) and the whole
                                             desired EE path (line strip); then per block the
                                             actual EE path's next segment (its own entity)
/ee/actual/pose    foxglove.PoseInFrame      the true EE pose, frame ``world``
/ee/desired/pose   foxglove.PoseInFrame      the reference pose, frame ``world``
=================  ========================  ==============================================

These channels are decimated to ``view_hz`` (default 100 Hz; the 1 kHz numeric
channels stay): a sample is every ``round(rate / (decimate · view_hz))``-th recorded
step, at that step's log time. Every message names its frames itself (frame ids
are fields of these schemas). The encoding runs in the MCAP writer process (and the
``--live`` one), so the loop never pays for forward kinematics or protobuf. There,
Pinocchio's ``framesForwardKinematics`` runs per sample, the relative transforms and
quaternions are NumPy over the block, and ``/tf`` and the poses are written as
protobuf bytes by hand with Foxglove's field numbers (``vec_quats``; the tests decode
them with ``foxglove-schemas-protobuf``), a fraction of what building the message objects costs
(docs/recording.md). The meshes are read and sent once, in a chunk of their own.
"""

from __future__ import annotations

import math
import warnings
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor

from darc_cli.mesh_files import resolve_mesh
from darc_cli.recorders.protowire import length_delimited, varint
from darc_cli.recorders.rundata import quaternions

__all__ = [
    "VIEW_TOPICS",
    "View",
    "Visual",
    "path_entity",
    "path_entity_bytes",
    "schema_data",
    "urdf_tree",
    "urdf_visuals",
    "vec_quats",
]

#: topic → Foxglove schema name, in channel order (after darc's own channels)
VIEW_TOPICS = {
    "/tf": "foxglove.FrameTransforms",
    "/scene": "foxglove.SceneUpdate",
    "/ee/actual/pose": "foxglove.PoseInFrame",
    "/ee/desired/pose": "foxglove.PoseInFrame",
}
_CLASSES = {"foxglove.FrameTransforms": FrameTransforms, "foxglove.SceneUpdate": SceneUpdate,
            "foxglove.PoseInFrame": PoseInFrame}
WORLD = "world"
MEDIA_TYPES = {".stl": "model/stl", ".dae": "model/vnd.collada+xml", ".glb": "model/gltf-binary",
               ".gltf": "model/gltf+json", ".obj": "model/obj"}
DESIRED_RGBA, ACTUAL_RGBA, GREY = (40 / 255, 170 / 255, 60 / 255, 1.0), (1.0, 130 / 255, 20 / 255, 1.0), \
    (0.7, 0.7, 0.7, 1.0)


@cache
def schema_data(schema: str) -> bytes:
    """The serialized ``FileDescriptorSet`` of a Foxglove schema and everything it imports (its MCAP Schema data)."""
    seen: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        seen[fd.name] = proto

    add(_CLASSES[schema].DESCRIPTOR.file)
    return descriptor_pb2.FileDescriptorSet(file=list(seen.values())).SerializeToString()


# --------------------------------------------------------------------------
# the URDF: joint tree and visuals
# --------------------------------------------------------------------------


@dataclass(frozen=True)
class Visual:
    """One ``<visual>`` of a link: its pose in the link frame and its geometry."""

    link: str
    xyz: tuple[float, float, float]
    quat: tuple[float, float, float, float]  # x, y, z, w
    kind: str  # mesh | box | cylinder | sphere
    size: tuple[float, ...]  # mesh: scale; box: size; cylinder: radius, length; sphere: radius
    rgba: tuple[float, float, float, float] | None
    path: Path | None = None  # mesh file, resolved
    filename: str = ""  # as the URDF writes it


def _floats(text: str | None, default: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(float(x) for x in text.split()) if text else default


def _rpy_quat(r: float, p: float, y: float) -> tuple[float, float, float, float]:
    """URDF rpy (R = Rz(y) Ry(p) Rx(r)) as a quaternion (x, y, z, w)."""
    cr, sr, cp, sp, cy, sy = (math.cos(r / 2), math.sin(r / 2), math.cos(p / 2), math.sin(p / 2),
                              math.cos(y / 2), math.sin(y / 2))
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def urdf_tree(urdf: Path) -> tuple[str, list[tuple[str, str]]]:
    """The root link and every joint's ``(parent link, child link)``, in file order."""
    root = ET.parse(urdf).getroot()
    pairs = [(j.find("parent").get("link", ""), j.find("child").get("link", ""))  # type: ignore[union-attr]
             for j in root.findall("joint") if j.find("parent") is not None and j.find("child") is not None]
    children = {c for _, c in pairs}
    links = [link.get("name", "") for link in root.findall("link")]
    roots = [name for name in links if name not in children]
    return (roots[0] if roots else WORLD), pairs


def _resolve(filename: str, urdf: Path, package_dirs: tuple[Path, ...]) -> Path | None:
    return resolve_mesh(filename, urdf, package_dirs)  # the same resolution the up-front mesh check uses


def urdf_visuals(urdf: Path, package_dirs: tuple[Path, ...]) -> tuple[list[Visual], list[str]]:
    """Every ``<visual>`` of the URDF, and the mesh files that could not be found."""
    root = ET.parse(urdf).getroot()
    colors = {m.get("name"): _floats(m.find("color").get("rgba"), GREY)  # type: ignore[union-attr]
              for m in root.findall("material") if m.find("color") is not None}
    out, missing = [], []
    for link in root.findall("link"):
        for vis in link.findall("visual"):
            origin = vis.find("origin")
            xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0))
            rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0))
            mat = vis.find("material")
            rgba = None
            if mat is not None:
                color = mat.find("color")
                rgba = _floats(color.get("rgba"), GREY) if color is not None else colors.get(mat.get("name"))
            geom = vis.find("geometry")
            if geom is None or len(geom) == 0:
                continue
            shape = geom[0]
            common = {"link": link.get("name", ""), "xyz": xyz, "quat": _rpy_quat(*rpy), "rgba": rgba}
            if shape.tag == "mesh":
                filename = shape.get("filename", "")
                path = _resolve(filename, urdf, package_dirs)
                if path is None:
                    missing.append(filename)
                    continue
                out.append(Visual(kind="mesh", size=_floats(shape.get("scale"), (1.0, 1.0, 1.0)), path=path,
                                  filename=filename, **common))  # type: ignore[arg-type]
            elif shape.tag == "box":
                out.append(Visual(kind="box", size=_floats(shape.get("size"), (0.0, 0.0, 0.0)), **common))  # type: ignore[arg-type]
            elif shape.tag == "cylinder":
                out.append(Visual(kind="cylinder", size=(float(shape.get("radius", 0)), float(shape.get("length", 0))),
                                  **common))  # type: ignore[arg-type]
            elif shape.tag == "sphere":
                out.append(Visual(kind="sphere", size=(float(shape.get("radius", 0)),), **common))  # type: ignore[arg-type]
    return out, missing


def _set_pose(pose: Any, xyz: Any, quat: Any) -> None:
    pose.position.x, pose.position.y, pose.position.z = (float(v) for v in xyz)
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = (float(v) for v in quat)


def _set_color(color: Any, rgba: tuple[float, ...]) -> None:
    color.r, color.g, color.b, color.a = (float(v) for v in rgba)


def _link_entities(visuals: list[Visual]) -> list[SceneEntity]:
    """One frame-locked entity per link with visuals: meshes embedded, primitives as Foxglove primitives."""
    by_link: dict[str, SceneEntity] = {}
    for vis in visuals:
        entity = by_link.get(vis.link)
        if entity is None:
            entity = by_link[vis.link] = SceneEntity(frame_id=vis.link, id=f"robot/{vis.link}", frame_locked=True)
            meta = entity.metadata.add()
            meta.key, meta.value = "link", vis.link
        if vis.kind == "mesh":
            assert vis.path is not None
            model = entity.models.add(data=vis.path.read_bytes(),
                                      media_type=MEDIA_TYPES.get(vis.path.suffix.lower(), "model/stl"),
                                      override_color=vis.rgba is not None and vis.path.suffix.lower() == ".stl")
            model.scale.x, model.scale.y, model.scale.z = vis.size
            _set_pose(model.pose, vis.xyz, vis.quat)
            _set_color(model.color, vis.rgba or GREY)
            meta = entity.metadata.add()
            meta.key, meta.value = "mesh", vis.filename
        elif vis.kind == "box":
            cube = entity.cubes.add()
            _set_pose(cube.pose, vis.xyz, vis.quat)
            cube.size.x, cube.size.y, cube.size.z = vis.size
            _set_color(cube.color, vis.rgba or GREY)
        elif vis.kind == "cylinder":
            cyl = entity.cylinders.add(bottom_scale=1.0, top_scale=1.0)
            _set_pose(cyl.pose, vis.xyz, vis.quat)
            r, length = vis.size
            cyl.size.x, cyl.size.y, cyl.size.z = 2 * r, 2 * r, length
            _set_color(cyl.color, vis.rgba or GREY)
        else:
            sphere = entity.spheres.add()
            _set_pose(sphere.pose, vis.xyz, vis.quat)
            sphere.size.x = sphere.size.y = sphere.size.z = 2 * vis.size[0]
            _set_color(sphere.color, vis.rgba or GREY)
    return list(by_link.values())


def path_entity(entity_id: str, points: np.ndarray, rgba: tuple[float, ...], t_ns: int) -> SceneEntity:
    entity = SceneEntity(frame_id=WORLD, id=entity_id)
    entity.timestamp.FromNanoseconds(t_ns)
    line = entity.lines.add(type=LinePrimitive.LINE_STRIP, thickness=2.0, scale_invariant=True)
    line.pose.orientation.w = 1.0
    _set_color(line.color, rgba)
    for x, y, z in points:
        pt = line.points.add()
        pt.x, pt.y, pt.z = float(x), float(y), float(z)
    return entity


#: One ``foxglove.Point3`` as a repeated field 5 of ``LinePrimitive``: tag, length 27, then x, y, z with their tags.
_POINT = np.dtype([("tag", "u1", 2), ("x", [("tag", "u1"), ("v", "<f8")], 3)])


def path_entity_bytes(entity_id: str, points: np.ndarray, rgba: tuple[float, ...], t_ns: int) -> bytes:
    """``path_entity(...).SerializeToString()``, its points written with NumPy: an hour's desired path at
    100 Hz as ``Point3`` messages takes ≈ 60 MB of the writer's memory, as bytes 10 MB. Protobuf writes fields
    in number order (points, 5, between scale_invariant, 4, and color, 6; lines, 11, after id, 3) and leaves
    a +0.0 out: a path with such a coordinate goes through protobuf."""
    pts = np.ascontiguousarray(points, dtype="<f8").reshape(-1, 3)
    if pts.size == 0 or bool(np.any(pts.view(np.uint64) == 0)):
        return path_entity(entity_id, pts, rgba, t_ns).SerializeToString()
    entity = SceneEntity(frame_id=WORLD, id=entity_id)
    entity.timestamp.FromNanoseconds(t_ns)
    head = LinePrimitive(type=LinePrimitive.LINE_STRIP, thickness=2.0, scale_invariant=True)
    head.pose.orientation.w = 1.0
    tail = LinePrimitive()
    _set_color(tail.color, rgba)
    enc = np.empty(pts.shape[0], dtype=_POINT)
    enc["tag"] = (5 << 3 | 2, 27)
    enc["x"]["tag"] = (0x09, 0x11, 0x19)
    enc["x"]["v"] = pts
    line = head.SerializeToString() + enc.tobytes() + tail.SerializeToString()
    return entity.SerializeToString() + length_delimited(11, line)


# --------------------------------------------------------------------------
# protobuf by hand for the per-sample messages: Foxglove's field numbers (checked against
# foxglove-schemas-protobuf in the tests); ≈ 10× faster than building message objects
# --------------------------------------------------------------------------




def _timestamp(ns: int) -> bytes:
    """``google.protobuf.Timestamp``: seconds (1), nanos (2); zeros left out as protobuf does."""
    sec, nanos = divmod(ns, 1_000_000_000)
    return (b"\x08" + varint(sec) if sec else b"") + (b"\x10" + varint(nanos) if nanos else b"")


#: ``Vector3`` then ``Quaternion`` as two length-delimited fields, every double written (zeros too: valid
#: protobuf, one layout), tags included: filled for a whole block at once with NumPy.
_VQ = np.dtype([("vtag", "u1", 2), ("x", [("tag", "u1"), ("v", "<f8")], 3),
                ("qtag", "u1", 2), ("q", [("tag", "u1"), ("v", "<f8")], 4)])


def vec_quats(xyz: np.ndarray, quat: np.ndarray, vec_field: int, quat_field: int) -> np.ndarray:
    """(n, 65) bytes: ``xyz`` (n, 3) as a ``foxglove.Vector3`` field and ``quat`` (n, 4, xyzw) as a
    ``foxglove.Quaternion`` field (FrameTransform: fields 4, 5; Pose: 1, 2)."""
    out = np.empty(xyz.shape[0], dtype=_VQ)
    out["vtag"] = (vec_field << 3 | 2, 27)
    out["qtag"] = (quat_field << 3 | 2, 36)
    out["x"]["tag"] = (0x09, 0x11, 0x19)
    out["q"]["tag"] = (0x09, 0x11, 0x19, 0x21)
    out["x"]["v"], out["q"]["v"] = xyz, quat
    return out.view(np.uint8).reshape(xyz.shape[0], _VQ.itemsize)


# --------------------------------------------------------------------------
# the channels, sample by sample (in the writer process)
# --------------------------------------------------------------------------


@dataclass
class View:
    """Builds the 3-D messages of a run: ``setup`` is plain data (see :func:`view_setup`)."""

    setup: dict[str, Any]
    every: int = 1  # a sample every this many recorded rows
    last_actual: np.ndarray | None = None
    segments: int = 0
    missing: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        import pinocchio as pin  # the writer process's only use of Pinocchio: kinematics of the recorded q

        s = self.setup
        self.pin = pin
        urdf = Path(s["urdf"])
        self.model = pin.buildModelFromUrdf(str(urdf))
        self.data = self.model.createData()
        self.root, pairs = urdf_tree(urdf)
        self.pairs = [(WORLD, self.root)] if self.root != WORLD else []
        self.pairs += pairs
        frames = {f.name: i for i, f in enumerate(self.model.frames)}
        self.frame_ids = {name: frames.get(name, 0) for pair in self.pairs for name in pair}
        self.frames = sorted(set(self.frame_ids.values()))
        self.compiled = _frame_kinematics(self.model, self.frames)
        self.every = max(1, round(s["rate"] / (s["decimate"] * s["view_hz"])))
        # FrameTransform fields 2, 3 (parent, child) and PoseInFrame field 2 (frame_id): the same bytes every sample
        self.heads = [length_delimited(2, p.encode()) + length_delimited(3, c.encode()) for p, c in self.pairs]
        self.world = length_delimited(2, WORLD.encode())
        self.visuals, self.missing = urdf_visuals(urdf, tuple(Path(d) for d in s["package_dirs"]))
        if self.missing:
            warnings.warn(f"/scene lacks {len(self.missing)} mesh(es) that could not be found: "
                          f"{', '.join(self.missing[:3])}", stacklevel=2)

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """What a viewer needs besides the messages: the rate and, for /scene, the URDF's meshes."""
        import json

        meta = {"view_hz": f"{self.setup['rate'] / (self.setup['decimate'] * self.every):g}",
                "sample_every_recorded_steps": str(self.every), "frame_id": WORLD}
        if topic == "/tf":
            meta["frames"] = json.dumps([list(p) for p in self.pairs])
        if topic == "/scene":
            meta["meshes"] = json.dumps([v.filename for v in self.visuals if v.kind == "mesh"])
            meta["missing_meshes"] = json.dumps(self.missing)
        return meta

    def first(self) -> list[tuple[int, str, bytes]]:
        """The t = 0 scene: the robot's visuals and the whole desired EE path."""
        update = SceneUpdate(entities=_link_entities(self.visuals)).SerializeToString()
        desired = np.asarray(self.setup.get("desired_path", ()), dtype=float).reshape(-1, 3)
        if desired.size:  # SceneUpdate.entities is field 2: one more entity is one more field
            update += length_delimited(2, path_entity_bytes("ee/desired/path", desired, DESIRED_RGBA, 0))
        return [(0, "/scene", update)]

    def release_desired_path(self) -> None:
        """For a writer that draws the t = 0 scene once: the desired path is not needed after :meth:`first`."""
        self.setup = {k: v for k, v in self.setup.items() if k != "desired_path"}  # the caller's dict is left as is

    def placements(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (n, F, 3, 3) and positions (n, F, 3) of the view's frames at the rows of ``q``.

        Pinocchio's forward kinematics, compiled (a call per frame and block) where the extension is
        there, else a Python call per row: the same algorithm, the same bits (a test compares them)."""
        n, frames = q.shape[0], self.frames
        oR, op = np.empty((n, len(frames), 3, 3)), np.empty((n, len(frames), 3))
        if self.compiled is not None:
            R_f, p_f = np.empty((n, 3, 3)), np.empty((n, 3))
            for u, kinematics in enumerate(self.compiled):
                kinematics.poses(q, p_f, R_f)
                oR[:, u], op[:, u] = R_f, p_f
            return oR, op
        pin, model, data = self.pin, self.model, self.data
        oMf = data.oMf
        for j in range(n):
            pin.framesForwardKinematics(model, data, q[j])
            for u, f in enumerate(frames):
                oR[j, u], op[j, u] = oMf[f].rotation, oMf[f].translation
        return oR, op

    def block(self, rows: dict[str, np.ndarray], log_ns: np.ndarray) -> list[tuple[int, str, bytes]]:
        """``(log time ns, topic, message)`` of this block's samples, in time order."""
        seq = np.asarray(rows["seq"]).astype(np.int64)
        pick = np.flatnonzero((seq // self.setup["decimate"]) % self.every == 0)
        if pick.size == 0:
            return []
        n, m = pick.size, len(self.pairs)
        slot = {f: u for u, f in enumerate(self.frames)}
        oR, op = self.placements(np.ascontiguousarray(np.asarray(rows["q"], dtype=float)[pick]))
        parents = [slot[self.frame_ids[a]] for a, _ in self.pairs]
        children = [slot[self.frame_ids[c]] for _, c in self.pairs]
        Rp_T = np.swapaxes(oR[:, parents], -1, -2)
        R = Rp_T @ oR[:, children]  # parent → child: oMp⁻¹ · oMc
        p = (Rp_T @ (op[:, children] - op[:, parents])[..., None])[..., 0]
        quat = quaternions(R.reshape(-1, 3, 3)).reshape(n, m, 4)
        poses = {"/ee/actual/pose": (np.asarray(rows["p"])[pick], quaternions(np.asarray(rows["R"])[pick])),
                 "/ee/desired/pose": (np.asarray(rows["p_d"])[pick], quaternions(np.asarray(rows["R_d"])[pick]))}
        vq = vec_quats(p.reshape(-1, 3), quat.reshape(-1, 4), 4, 5).reshape(n, m, -1)
        # bytes objects sliced per message: a NumPy index and tobytes per field cost more than the encoding
        tf_rows = vq.reshape(n, -1).tobytes()
        width = vq.shape[2]
        item = _VQ.itemsize
        pose_tag = b"\x1a" + varint(item)  # PoseInFrame field 3 (pose): every pose the same length
        pose_rows = {topic: (pose_tag, vec_quats(pos, q, 1, 2).tobytes()) for topic, (pos, q) in poses.items()}
        heads = self.heads
        tf_heads: dict[int, list[bytes]] = {}  # FrameTransform field 1's tag and length for a stamp of that length
        out: list[tuple[int, str, bytes]] = []
        for j, i in enumerate(pick):
            t_ns = int(log_ns[i])
            stamp = length_delimited(1, _timestamp(t_ns))
            pre = tf_heads.get(len(stamp))
            if pre is None:
                pre = tf_heads[len(stamp)] = [b"\x0a" + varint(len(stamp) + len(head) + width) for head in heads]
            at = j * m * width
            out.append((t_ns, "/tf", b"".join(
                pre[k] + stamp + head + tf_rows[at + k * width : at + (k + 1) * width]
                for k, head in enumerate(heads))))
            for topic, (tag, body) in pose_rows.items():
                out.append((t_ns, topic, stamp + self.world + tag + body[j * item : (j + 1) * item]))
        points = np.asarray(rows["p"], dtype=float)[pick]
        if self.last_actual is not None:
            points = np.vstack([self.last_actual, points])
        self.last_actual = points[-1:].copy()
        end_ns = int(log_ns[pick[-1]])
        entity = path_entity_bytes(f"ee/actual/path/{self.segments:06d}", points, ACTUAL_RGBA, end_ns)
        self.segments += 1
        out.append((end_ns, "/scene", length_delimited(2, entity)))  # a SceneUpdate of that one entity
        return out


def _frame_kinematics(model: Any, frames: list[int]) -> list[Any] | None:
    """The compiled kinematics of each of ``frames`` (:func:`darc_cli.native.kinematics`), or ``None``
    without the extension (or a model it cannot take, say one of other joints than 6 one-DOF joints)."""
    from darc_cli import native

    if native.module() is None or model.nq != 6 or model.nv != 6:
        return None
    try:
        return [native.kinematics(model, f) for f in frames]
    except (RuntimeError, ValueError):
        return None
