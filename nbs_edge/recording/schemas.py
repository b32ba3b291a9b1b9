"""Schemas of the recording: Foxglove protobuf messages and our own JSON-schema events."""

from __future__ import annotations

import json
from functools import cache
from typing import Any

from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.JointStates_pb2 import JointStates
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
from mcap_protobuf.schema import build_file_descriptor_set

PROTOBUF_TYPES: dict[str, type] = {
    cls.DESCRIPTOR.full_name: cls
    for cls in (CameraCalibration, CompressedImage, FrameTransform, JointStates, PointCloud, RawImage)
}


@cache
def protobuf_schema_data(full_name: str) -> bytes:
    """Serialized FileDescriptorSet of a Foxglove message (what an MCAP protobuf schema holds)."""
    return build_file_descriptor_set(PROTOBUF_TYPES[full_name]).SerializeToString()


def _obj(title: str, properties: dict[str, Any], required: list[str] | None = None) -> dict[str, Any]:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "type": "object",
            "properties": properties, "required": required or [], "additionalProperties": True}


_NUM = {"type": "number"}
_STR = {"type": "string"}

# Our own JSON channels. Unknown schema names get a permissive object schema titled by the name.
JSON_SCHEMAS: dict[str, dict[str, Any]] = {
    "nbs.Event": _obj("nbs.Event", {"kind": _STR, "message": _STR, "level": _STR, "data": {"type": "object"}},
                      ["kind"]),
    "nbs.Selection": _obj("nbs.Selection", {
        "step": {"type": "integer"}, "strategy": _STR, "chosen": {"type": "integer"},
        "scores": {"type": "array", "items": _NUM}, "elapsed_s": _NUM, "budget_s": _NUM}),
    "nbs.BudgetOverrun": _obj("nbs.BudgetOverrun", {"stage": _STR, "elapsed_s": _NUM, "budget_s": _NUM},
                              ["stage", "elapsed_s", "budget_s"]),
    "nbs.Metrics": _obj("nbs.Metrics", {"step": {"type": "integer"}}),
    "nbs.PriorsMeta": _obj("nbs.PriorsMeta", {"camera_id": _STR, "mono_depth": _STR, "masks": _STR}),
    "nbs.ArmStatus": _obj("nbs.ArmStatus", {"mode": _STR, "faults": {"type": "array", "items": _STR},
                                            "device_id": _STR}, ["mode"]),
    "nbs.TactileMeta": _obj("nbs.TactileMeta", {"calibration_id": _STR, "device_id": _STR,
                                                "camera": {"type": ["object", "null"]}}, ["calibration_id"]),
}


def json_schema_data(name: str, schema: dict[str, Any] | None = None) -> bytes:
    """JSON-schema bytes for ``name``: the given schema, a known one, or a permissive object schema."""
    if schema is None:
        schema = JSON_SCHEMAS.get(name) or _obj(name, {})
    return json.dumps(schema, sort_keys=True).encode()
