"""Decode Foxglove messages with the schemas their channels carry (tests only).

protobuf channels: the schema data is a ``FileDescriptorSet``; the message class is built from
it with ``google.protobuf`` and the message decoded to a dict. JSON channels with a
``jsonschema`` schema: the message is parsed and checked against the schema's properties and
their types (the subset of JSON Schema the project's channels use).
"""

from __future__ import annotations

import json

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.json_format import MessageToDict

_JSON_TYPES = {"number": (int, float), "integer": (int,), "string": (str,), "boolean": (bool,),
               "array": (list,), "object": (dict,)}


def _check_json(value, schema: dict, where: str) -> None:
    kind = schema.get("type")
    if kind is not None:
        ok = isinstance(value, _JSON_TYPES[kind]) and not (kind in ("number", "integer") and isinstance(value, bool))
        assert ok, f"{where}: {value!r} is not of type {kind}"
    if kind == "object":
        props = schema.get("properties", {})
        for key, item in value.items():
            assert key in props, f"{where}: field {key!r} is not in the schema"
            _check_json(item, props[key], f"{where}.{key}")
    if kind == "array" and "items" in schema:
        for i, item in enumerate(value):
            _check_json(item, schema["items"], f"{where}[{i}]")


def decoder(name: str, encoding: str, data: bytes):
    """A function ``bytes -> dict`` for messages of schema ``name`` in ``encoding``."""
    if encoding == "protobuf":
        fds = descriptor_pb2.FileDescriptorSet.FromString(data)
        pool = descriptor_pool.DescriptorPool()
        for f in fds.file:
            pool.Add(f)
        cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
        return lambda payload: MessageToDict(cls.FromString(payload), preserving_proto_field_name=True)
    if encoding == "jsonschema":
        schema = json.loads(data)

        def decode(payload: bytes) -> dict:
            msg = json.loads(payload)
            _check_json(msg, schema, name)
            return msg
        return decode
    raise AssertionError(f"schema {name!r}: unknown schema encoding {encoding!r}")
