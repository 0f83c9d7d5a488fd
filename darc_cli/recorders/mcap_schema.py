"""The protobuf schemas of run.mcap's darc channels, from one table (docs/design.md §6).

:data:`MESSAGES` drives the descriptors written as each channel's MCAP Schema
(:func:`file_descriptor_set`, built at run time: no protoc), the block encoder's byte
templates and the reader's decoding. ``foxglove.Pose`` / ``Vector3`` / ``Quaternion`` /
``Log`` are Foxglove's own schemas (their descriptors from foxglove-schemas-protobuf; the
table repeats their field numbers for the encoder), so the ``/events`` channel shows in
Foxglove's Log panel.
"""

from __future__ import annotations

from functools import cache

from foxglove_schemas_protobuf import Log_pb2, Pose_pb2, Vector3_pb2
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.descriptor import FileDescriptor

__all__ = [
    "CONSTANT",
    "LOG",
    "LOG_LEVELS",
    "MESSAGES",
    "POSE",
    "QUAT",
    "TOPICS",
    "VEC3",
    "file_descriptor_set",
    "message_class",
]

VEC3, QUAT, POSE = "foxglove.Vector3", "foxglove.Quaternion", "foxglove.Pose"
#: message → fields ``(name, number, kind)``; kind is double, doubles (packed repeated),
#: bool, string, strings (repeated) or a message name.
MESSAGES: dict[str, tuple[tuple[str, int, str], ...]] = {
    VEC3: (("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double")),
    QUAT: (("x", 1, "double"), ("y", 2, "double"), ("z", 3, "double"), ("w", 4, "double")),
    POSE: (("position", 1, VEC3), ("orientation", 2, QUAT)),
    "darc.JointState": (
        ("t", 1, "double"),
        ("name", 2, "strings"),
        ("position", 3, "doubles"),
        ("velocity", 4, "doubles"),
        ("effort", 5, "doubles"),
        ("effort_command", 6, "doubles"),
        ("position_measured", 7, "doubles"),
        ("velocity_measured", 8, "doubles"),
        ("effort_limit", 9, "doubles"),
    ),
    "darc.EndEffector": (
        ("t", 1, "double"),
        ("frame_id", 2, "string"),
        ("pose", 3, POSE),
        ("linear_velocity", 4, VEC3),
        ("angular_velocity", 5, VEC3),
        ("rotation_matrix", 6, "doubles"),
    ),
    "darc.TrackingError": (
        ("t", 1, "double"),
        ("e", 2, "doubles"),
        ("e_dot", 3, "doubles"),
        ("s", 4, "doubles"),
        ("position_error_mm", 5, VEC3),
        ("position_error_norm_mm", 6, "double"),
        ("rotation_error_norm_mrad", 7, "double"),
        ("s_norm", 8, "double"),
    ),
    "darc.Control": (
        ("t", 1, "double"),
        ("F", 2, "doubles"),
        ("F_a", 3, "doubles"),
        ("F_s1", 4, "doubles"),
        ("F_s2", 5, "doubles"),
        ("tau", 6, "doubles"),
        ("saturated", 7, "bool"),
    ),
    "darc.Adaptation": (
        ("t", 1, "double"),
        ("name", 2, "strings"),
        ("theta_hat", 3, "doubles"),
        ("theta_true", 4, "doubles"),
        ("theta_min", 5, "doubles"),
        ("theta_max", 6, "doubles"),
        ("error_norm", 7, "double"),
    ),
    "darc.Disturbance": (("t", 1, "double"), ("force", 2, VEC3), ("torque", 3, VEC3)),
}
LOG = "foxglove.Log"
LOG_LEVELS = {"debug": 1, "info": 2, "warning": 3, "error": 4}

#: topic → schema, in channel-id order
TOPICS = {
    "/joint_state": "darc.JointState",
    "/ee/actual": "darc.EndEffector",
    "/ee/desired": "darc.EndEffector",
    "/tracking_error": "darc.TrackingError",
    "/control": "darc.Control",
    "/adaptation": "darc.Adaptation",
    "/disturbance": "darc.Disturbance",
    "/events": LOG,
}

_FD = descriptor_pb2.FieldDescriptorProto
_SCALAR = {"double": _FD.TYPE_DOUBLE, "doubles": _FD.TYPE_DOUBLE, "bool": _FD.TYPE_BOOL,
           "string": _FD.TYPE_STRING, "strings": _FD.TYPE_STRING}


def _message_proto(full_name: str) -> descriptor_pb2.DescriptorProto:
    msg = descriptor_pb2.DescriptorProto(name=full_name.rsplit(".", 1)[1])
    for name, number, kind in MESSAGES[full_name]:
        f = msg.field.add(name=name, number=number, json_name=name)
        f.label = _FD.LABEL_REPEATED if kind in ("doubles", "strings") else _FD.LABEL_OPTIONAL
        if kind in _SCALAR:
            f.type = _SCALAR[kind]
        else:
            f.type, f.type_name = _FD.TYPE_MESSAGE, "." + kind
    return msg


def _with_dependencies(files: list[FileDescriptor]) -> list[descriptor_pb2.FileDescriptorProto]:
    """``files`` and everything they import, dependencies first, each once."""
    out: dict[str, descriptor_pb2.FileDescriptorProto] = {}

    def add(f: FileDescriptor) -> None:
        for dep in f.dependencies:
            add(dep)
        if f.name not in out:
            out[f.name] = descriptor_pb2.FileDescriptorProto()
            f.CopyToProto(out[f.name])

    for f in files:
        add(f)
    return list(out.values())


@cache
def file_descriptor_set() -> descriptor_pb2.FileDescriptorSet:
    """Every schema of the recording: Foxglove's own ``Pose`` and ``Log`` (from foxglove-schemas-protobuf,
    with their imports) and darc's messages, built at run time (no protoc)."""
    fox = _with_dependencies([Pose_pb2.DESCRIPTOR, Log_pb2.DESCRIPTOR])
    darc = descriptor_pb2.FileDescriptorProto(
        name="darc/recording.proto", package="darc", syntax="proto3",
        dependency=[Pose_pb2.DESCRIPTOR.name, Vector3_pb2.DESCRIPTOR.name],
    )
    darc.message_type.extend(_message_proto(m) for m in MESSAGES if m.startswith("darc."))
    return descriptor_pb2.FileDescriptorSet(file=[*fox, darc])


@cache
def message_class(full_name: str) -> type:
    pool = descriptor_pool.DescriptorPool()
    for f in file_descriptor_set().file:
        pool.Add(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(full_name))


#: Fields that never change within a run: only in the first message of each chunk.
CONSTANT = frozenset({"name", "frame_id", "effort_limit", "theta_min", "theta_max"})
