"""run.mcap's schemas (darc_cli/recorders/mcap_schema.py): Foxglove's own messages, darc's from one table."""

from __future__ import annotations

from foxglove_schemas_protobuf import Log_pb2, Pose_pb2, Quaternion_pb2, Vector3_pb2
from google.protobuf import descriptor_pool

from darc_cli.recorders.mcap_schema import LOG, MESSAGES, POSE, QUAT, TOPICS, VEC3, file_descriptor_set, message_class


def test_foxglove_messages_are_foxglove_schemas_own_descriptors() -> None:
    """Pose, Vector3, Quaternion and Log are foxglove-schemas-protobuf's files, byte for byte, with their imports."""
    files = {f.name: f for f in file_descriptor_set().file}
    for module in (Pose_pb2, Vector3_pb2, Quaternion_pb2, Log_pb2):
        assert files[module.DESCRIPTOR.name].SerializeToString() == module.DESCRIPTOR.serialized_pb
    assert "google/protobuf/timestamp.proto" in files


def test_the_encoder_table_repeats_foxglove_field_numbers() -> None:
    """The encoder's table gives Foxglove's messages the field names and numbers of their descriptors."""
    for name, module in ((VEC3, Vector3_pb2), (QUAT, Quaternion_pb2), (POSE, Pose_pb2)):
        descriptor = module.DESCRIPTOR.message_types_by_name[name.split(".")[1]]
        assert [(f.name, f.number) for f in descriptor.fields] == [(n, k) for n, k, _ in MESSAGES[name]]


def test_every_topic_schema_resolves_in_one_pool() -> None:
    """The set is self-contained: every topic's message and its imports load into an empty pool, dependencies first."""
    pool = descriptor_pool.DescriptorPool()
    for f in file_descriptor_set().file:
        pool.Add(f)  # raises if a dependency came later
    for schema in TOPICS.values():
        assert pool.FindMessageTypeByName(schema).full_name == schema
    assert [f.name for f in message_class(LOG).DESCRIPTOR.fields][:3] == ["timestamp", "level", "message"]
