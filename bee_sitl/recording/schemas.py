"""Our own message types, in forms Foxglove decodes: the flow frame in protobuf, state and
command as JSON with complete JSON schemas.

The flow frame is a protobuf type of ours built with protobuf's descriptor API (no protoc, no
generated file to keep in step) and registered, like every protobuf channel, with its
FileDescriptorSet (``mcap_protobuf.schema.build_file_descriptor_set``), so Foxglove, Lichtblick
and ``mcap_protobuf.decoder.DecoderFactory`` decode it from the file alone. It keeps the
observation bit for bit (float32 bytes), which is what the analyser reads back.

The JSON schemas obey what Foxglove's JSON-schema reader accepts (its
``packages/mcap-support/src/parseJsonSchema.ts``): every property has exactly one type, arrays
have ``items`` of one type, no ``null``. Optional fields that the sim sends as ``null`` (a
state's ``crashed`` before any crash) or as a non-finite number (``min_clearance`` before the
first check) are left out of the recorded message instead (``clean_json``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from functools import cache
from typing import Any

FLOW_TYPE = "bee_sitl.FlowFrame"
STATE_TYPE = "bee_sitl.State"
COMMAND_TYPE = "bee_sitl.Command"
KINEMATICS_TYPE = "bee_sitl.Kinematics"


@dataclass(frozen=True)
class Schema:
    """A channel's schema as MCAP and the Foxglove WebSocket protocol carry it."""

    name: str
    encoding: str  # "protobuf" (data: a FileDescriptorSet) or "jsonschema" (data: JSON text)
    data: bytes

    @property
    def message_encoding(self) -> str:
        return "protobuf" if self.encoding == "protobuf" else "json"


@cache
def flow_frame_class() -> type:
    """The ``bee_sitl.FlowFrame`` protobuf message class (proto3, no dependencies)."""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    F = descriptor_pb2.FieldDescriptorProto
    fd = descriptor_pb2.FileDescriptorProto(name="bee_sitl/FlowFrame.proto",
                                            package="bee_sitl", syntax="proto3")
    msg = fd.message_type.add(name="FlowFrame")
    fields = [("seq", F.TYPE_UINT64, F.LABEL_OPTIONAL),  # frame number, from 0 at sim start
              ("t", F.TYPE_DOUBLE, F.LABEL_OPTIONAL),  # simulation time, s
              ("position", F.TYPE_DOUBLE, F.LABEL_REPEATED),  # NED m, floor at z = 0
              ("velocity", F.TYPE_DOUBLE, F.LABEL_REPEATED),  # NED m/s
              ("euler", F.TYPE_DOUBLE, F.LABEL_REPEATED),  # roll, pitch, yaw rad (ZYX)
              ("channels", F.TYPE_UINT32, F.LABEL_OPTIONAL),
              ("height", F.TYPE_UINT32, F.LABEL_OPTIONAL),
              ("width", F.TYPE_UINT32, F.LABEL_OPTIONAL),
              ("obs", F.TYPE_BYTES, F.LABEL_OPTIONAL),  # float32 LE, C-order (C, H, W)
              # what made the flow (bee_sitl.frames.SOURCE_CODES; 0, geometric, in
              # recordings made before the field existed)
              ("source", F.TYPE_UINT32, F.LABEL_OPTIONAL)]
    for number, (name, kind, label) in enumerate(fields, 1):
        msg.field.add(name=name, number=number, type=kind, label=label)
    pool = descriptor_pool.DescriptorPool()  # our own pool: no clash with anyone's default
    pool.Add(fd)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(FLOW_TYPE))


@cache
def proto_schema(cls: type) -> Schema:
    """A protobuf class's schema: its full name and FileDescriptorSet, as mcap-protobuf does."""
    from mcap_protobuf.schema import build_file_descriptor_set

    return Schema(cls.DESCRIPTOR.full_name, "protobuf",
                  build_file_descriptor_set(cls).SerializeToString())


def _vec3(what: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": 3, "maxItems": 3,
            "description": what}


def _number(what: str) -> dict[str, Any]:
    return {"type": "number", "description": what}


_DRAFT = "https://json-schema.org/draft/2020-12/schema"
_SEQ = {"type": "integer", "minimum": 0, "description": "the flow frame's sequence number"}
_T = _number("simulation time, s")
STATE_SOURCES = ("ardupilot", "pose-from", "flow-node")  # a state's "source"; ours has none

STATE_SCHEMA: dict[str, Any] = {
    "$schema": _DRAFT, "title": STATE_TYPE, "type": "object",
    "description": "the sim's vehicle state, one per flow frame (docs/frames.md)",
    "properties": {
        "seq": _SEQ, "t": _T,
        "tunnel": {"type": "string", "description":
                   "the tunnel's name (tunnels.load); absent from a camera node's state"},
        "position": _vec3("NED m, floor at z = 0"), "velocity": _vec3("NED m/s"),
        "euler": _vec3("roll, pitch, yaw rad (ZYX, body FRD in NED)"),
        "armed": {"type": "boolean"},
        "mode": {"type": "string", "description": "autopilot mode, e.g. GUIDED"},
        "phase": {"type": "string", "description": "landed, takeoff, flying, landing"},
        "crashed": {"type": "string", "description": "what the vehicle hit; absent until then"},
        "stalled_s": {"type": "number", "minimum": 0, "description":
                      "wall s the sim fell behind and did not make up (ours)"},
        "source": {"type": "string", "enum": list(STATE_SOURCES),
                   "description": "ardupilot, pose-from or flow-node; absent for ours"},
        "motor_commands": {"type": "array", "items": {"type": "number"},
                           "description": "ESC commands in [0, 1] (ardupilot)"},
        "frames_lost": {"type": "integer", "minimum": 0, "description": "(ardupilot)"},
        "anchored": {"type": "boolean", "description": "(pose-from)"},
        "anchor_ned": _vec3("the real vehicle's start, its NED m (pose-from)"),
        "anchor_yaw": _number("the real vehicle's heading at arming, rad (pose-from)"),
        "vehicle_ned": _vec3("the real vehicle's NED position, m (pose-from)"),
        "min_clearance": _number("closest approach so far, m (pose-from)"),
        "input": {"type": "string", "description": "the camera or video read (flow-node)"},
        "frame": {"type": "integer", "minimum": 0,
                  "description": "the source frame this flow ends at (flow-node)"},
        "dt": _number("s between the frame pair the flow is of (flow-node)"),
        "derotated": {"type": "boolean", "description": "body rates subtracted (flow-node)"},
        "rates": _vec3("FRD body rates subtracted, rad/s (flow-node)"),
        "rates_from": {"type": "string", "description": "ATTITUDE or an IMU's (flow-node)"},
        "dropped": {"type": "integer", "minimum": 0,
                    "description": "source frames dropped so far (flow-node)"},
        "skipped": {"type": "integer", "minimum": 0,
                    "description": "source frames left out by --fps so far (flow-node)"},
    },
    "required": ["seq", "t", "position", "velocity", "euler"],
    # every world process names its tunnel; a camera node has none
    "if": {"properties": {"source": {"const": "flow-node"}}, "required": ["source"]},
    "else": {"required": ["tunnel"]},
}

COMMAND_SCHEMA: dict[str, Any] = {
    "$schema": _DRAFT, "title": COMMAND_TYPE, "type": "object",
    "description": "what the onboard policy answered to one flow frame",
    "properties": {
        "seq": {**_SEQ, "description": "the frame answered"}, "t": _T,
        "action": {"type": "array", "items": {"type": "number", "minimum": -1, "maximum": 1},
                   "minItems": 2, "maxItems": 2,
                   "description": "forward, lateral acceleration command in [-1, 1]"},
        "target": {"type": "array", "items": {"type": "number"}, "minItems": 2, "maxItems": 2,
                   "description": "velocity target, m/s, heading frame (forward, lateral)"},
    },
    "required": ["seq", "t", "action"],
}

KINEMATICS_SCHEMA: dict[str, Any] = {
    "$schema": _DRAFT, "title": KINEMATICS_TYPE, "type": "object",
    "description": "scalars to plot, derived from each flow frame's header",
    "properties": {
        "seq": _SEQ, "t": _T,
        "speed": _number("|velocity|, m/s"),
        "height": _number("above the floor, m (-z NED)"),
        "yaw_deg": _number("heading, degrees (NED: +90 faces starboard)"),
    },
    "required": ["seq", "t", "speed", "height", "yaw_deg"],
}


@cache
def json_schema(title: str) -> Schema:
    schema = {s["title"]: s for s in (STATE_SCHEMA, COMMAND_SCHEMA, KINEMATICS_SCHEMA)}[title]
    return Schema(title, "jsonschema", json.dumps(schema, separators=(",", ":")).encode())


def _finite(value: Any) -> bool:
    if isinstance(value, float):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    return value is not None


def clean_json(payload: bytes) -> dict[str, Any]:
    """The JSON object of a state or command without its null or non-finite fields.

    Raises ValueError if the payload is not a JSON object.
    """
    msg = json.loads(payload)  # Python's json reads NaN and Infinity, as the sim writes them
    if not isinstance(msg, dict):
        raise ValueError(f"expected a JSON object, got {type(msg).__name__}")
    return {k: v for k, v in msg.items() if _finite(v)}


def encode_json(msg: dict[str, Any]) -> bytes:
    """Strict JSON (no NaN), compact: what every JSON channel carries."""
    return json.dumps(msg, separators=(",", ":"), allow_nan=False).encode()
