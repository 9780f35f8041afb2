"""The recording's channels and their JSON schemas (the encoding Foxglove and the MCAP tools read).

A channel's topic is the Zenoh key under ``hubot/<robot_id>/`` where there is one
(``state/joints``, ``state/base``, ``state/health``, ``state/mode``, ``trial/events``, and each
query key received: ``cmd/estop`` … ``eval``), ``daemon/commands`` for the motion commands as the
control loop applied them (what ``hubotd replay`` re-drives), and ``raw/<bus>`` for the wire
traffic of one bus (``raw/dxl``, ``raw/can``). Every message is one UTF-8 JSON object. Two
more channels are the file's own, for a viewer to draw the robot (written by the JSON profile,
:mod:`hubotd.recording.profiles`): ``/tf``, every URDF joint's transform as Foxglove's
``foxglove.FrameTransforms``, and ``/robot_description``, the URDF, once per file.

Two clocks are in these payloads, and each schema's time field says which one it holds: the
daemon's ``t`` is its monotonic clock (``time.monotonic()``, s: it never steps, and is no date;
an experiment in lockstep writes its loop's clock, one period per cycle), while ``raw/<bus>``'s
``t`` and the ``/tf`` stamps are the recording's clock, the wall clock since the Unix epoch
that every message's MCAP log time is on too.

The schemas describe the fields a reader can rely on; they allow more (``additionalProperties``
is left open) so that an additive change of a payload (``docs/api.md``) does not invalidate old
files. :func:`schema_for` names each topic's schema.
"""

from __future__ import annotations

import json
from typing import Any

#: The JSON Schema dialect every schema declares.
_DIALECT = "https://json-schema.org/draft/2020-12/schema"

#: The topic whose messages drive the robot's frames.
JOINTS_TOPIC = "state/joints"
#: The robot's frames (what Foxglove's 3-D panel reads transforms from).
TF_TOPIC = "/tf"
#: The URDF text (the ROS name Foxglove's 3-D panel loads a model from, topic or parameter).
ROBOT_DESCRIPTION = "/robot_description"

#: The daemon's own clock, in words, for a schema's time field.
_MONOTONIC = (
    "the daemon's monotonic clock (time.monotonic()), s: not the wall clock; the message's "
    "log time is the wall clock"
)
#: The control loop's clock, in words.
_LOOP_CLOCK = (
    "the control loop's clock, s: the daemon's monotonic clock (time.monotonic()) when paced, "
    "one period per cycle in lockstep; not the wall clock"
)
#: The recording's own clock, in words.
_WALL_CLOCK = (
    "the recording's clock, wall clock, s since the Unix epoch (the message's log time / 1e9)"
)

_STAMP: dict[str, Any] = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
    },
}

#: Foxglove's published JSON schema of foxglove.FrameTransforms (its ``schemas/jsonschema``),
#: its types and required fields; the descriptions are hubotd's, naming the clock.
_FRAME_TRANSFORMS: dict[str, Any] = {
    "title": "foxglove.FrameTransforms",
    "description": "/tf: every URDF joint's parent → child transform, from state/joints",
    "type": "object",
    "properties": {
        "transforms": {
            "type": "array",
            "items": {
                "title": "foxglove.FrameTransform",
                "type": "object",
                "properties": {
                    "timestamp": {
                        **_STAMP,
                        "description": "the recording's clock, wall clock since the Unix "
                        "epoch: the log time of the state/joints message it was computed from",
                    },
                    "parent_frame_id": {"type": "string", "description": "the parent link"},
                    "child_frame_id": {"type": "string", "description": "the child link"},
                    "translation": {
                        "title": "foxglove.Vector3",
                        "type": "object",
                        "description": "the child frame's origin in the parent frame, m",
                        "properties": {k: {"type": "number"} for k in "xyz"},
                        "required": list("xyz"),
                    },
                    "rotation": {
                        "title": "foxglove.Quaternion",
                        "type": "object",
                        "description": "the child frame's orientation in the parent frame",
                        "properties": {k: {"type": "number"} for k in "xyzw"},
                        "required": list("xyzw"),
                    },
                },
                "required": [
                    "timestamp",
                    "parent_frame_id",
                    "child_frame_id",
                    "translation",
                    "rotation",
                ],
            },
        }
    },
    "required": ["transforms"],
}

_NUMBER_OR_NULL: dict[str, Any] = {"type": ["number", "null"]}

_JOINT_STATE = {
    "type": "object",
    "properties": {
        "position": {"type": "number", "description": "rad (m for a wheel's travel)"},
        "velocity": {"type": "number", "description": "rad/s"},
        "effort": {"type": "number"},
        "temperature": _NUMBER_OR_NULL,
        "stale": {"type": "boolean"},
        "fault": {"type": ["string", "null"]},
        "goal": {
            "type": ["number", "null"],
            "description": "what the last cycle commanded: rad (rad/s for a velocity joint)",
        },
    },
}

#: topic (or topic family, ending in "/") -> (schema name, JSON schema)
_SCHEMAS: dict[str, tuple[str, dict[str, Any]]] = {
    "state/joints": (
        "hubot.JointStates",
        {
            "title": "state/joints: every joint's state, decimated from the control loop",
            "type": "object",
            "properties": {
                "t": {"type": "number", "description": _MONOTONIC},
                "cycle": {"type": "integer", "description": "the control cycle it was read in"},
                "joints": {"type": "object", "additionalProperties": _JOINT_STATE},
            },
            "required": ["t", "joints"],
        },
    ),
    "state/base": (
        "hubot.BaseState",
        {
            "title": "state/base: odometry of the differential-drive base",
            "type": "object",
            "properties": {
                "t": {"type": "number", "description": _MONOTONIC},
                "x": {"type": "number", "description": "m, in the odometry frame"},
                "y": {"type": "number", "description": "m, in the odometry frame"},
                "yaw": {"type": "number", "description": "rad"},
                "v": {"type": "number", "description": "m/s"},
                "w": {"type": "number", "description": "rad/s"},
            },
            "required": ["t"],
        },
    ),
    "state/health": (
        "hubot.Health",
        {
            "title": "state/health: the loop, the buses, faults, refusals, the recording",
            "description": "no time field: its message's log time (the wall clock) dates it",
            "type": "object",
            "properties": {
                "state": {"type": "string"},
                "mode": {"type": "string"},
                "loop": {"type": "object"},
                "buses": {"type": "object"},
                "faults": {"type": "object"},
                "recording": {"type": "object"},
            },
            "required": ["state"],
        },
    ),
    "state/mode": (
        "hubot.Mode",
        {
            "title": "state/mode: the behaviour mode and the daemon's state",
            "description": "no time field: its message's log time (the wall clock) dates it",
            "type": "object",
            "properties": {
                "mode": {"type": "string"},
                "state": {"type": "string"},
                "trial": {"type": ["integer", "null"]},
            },
            "required": ["mode", "state"],
        },
    ),
    "trial/events": (
        "hubot.TrialEvent",
        {
            "title": "trial/events: a hand-to-hand trial started, displayed, scored, finished",
            "type": "object",
            "properties": {
                "t": {
                    "type": "number",
                    "description": f"{_MONOTONIC} (an experiment's events have none)",
                },
                "event": {"type": "string"},
            },
            "required": ["event"],
        },
    ),
    "daemon/commands": (
        "hubot.AppliedCommand",
        {
            "title": "daemon/commands: a command as the control loop applied it",
            "type": "object",
            "properties": {
                "cycle": {"type": "integer", "description": "the control cycle that applied it"},
                "t": {"type": "number", "description": f"when it was applied: {_LOOP_CLOCK}"},
                "command": {
                    "enum": ["Estop", "Reset", "MoveJoints", "Brake", "SetTwist", "Recover", "Park"]
                },
                "waypoints": {"type": "array", "items": {"type": "object"}},
                "v": {"type": "number"},
                "w": {"type": "number"},
                "joint": {"type": "string"},
            },
            "required": ["cycle", "t", "command"],
        },
    ),
    # Foxglove's own schema (its Image panel shows it), with the loop's time and cycle beside.
    "camera/head": (
        "foxglove.CompressedImage",
        {
            "title": "camera/head: the head camera's frame (an experiment's --camera-fps)",
            "type": "object",
            "properties": {
                "timestamp": {
                    "type": "object",
                    "description": f"t as sec and nsec: {_LOOP_CLOCK}",
                    "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}},
                },
                "frame_id": {"type": "string"},
                "data": {"type": "string", "contentEncoding": "base64"},
                "format": {"type": "string"},
                "t": {"type": "number", "description": f"when it was taken: {_LOOP_CLOCK}"},
                "cycle": {"type": "integer", "description": "the control cycle it was taken in"},
            },
            "required": ["data", "format"],
        },
    ),
    # The file's own: the robot's frames and its model, for a viewer.
    TF_TOPIC: ("foxglove.FrameTransforms", _FRAME_TRANSFORMS),
    # Named as ROS's type, which Foxglove's 3-D panel lists as a URDF source; in JSON here.
    ROBOT_DESCRIPTION: (
        "std_msgs/msg/String",
        {
            "title": "/robot_description: the robot's URDF, once at the start of each file",
            "description": "no time field: the model does not change within a session",
            "type": "object",
            "properties": {"data": {"type": "string", "description": "the URDF (XML) text"}},
            "required": ["data"],
        },
    ),
    # Families: one channel per query key, one per bus.
    "cmd/": (
        "hubot.Request",
        {
            "title": "a query the API received, with what it answered",
            "type": "object",
            "properties": {
                "t": {"type": "number", "description": f"when it was received: {_MONOTONIC}"},
                "key": {"type": "string"},
                "user": {
                    "type": ["string", "null"],
                    "description": "the sender's certificate name (mutual TLS), else null",
                },
                "zid": {"type": ["string", "null"], "description": "the sender's Zenoh id"},
                "request": {"description": "the decoded payload, or the raw text if it was bad"},
                "ok": {"type": "boolean"},
                "error": {"type": ["string", "null"]},
            },
            "required": ["key", "ok"],
        },
    ),
    "raw/dxl": (
        "hubot.DynamixelTraffic",
        {
            "title": "bytes on a Dynamixel Protocol 2.0 bus, as written and as read",
            "type": "object",
            "properties": {
                "t": {"type": "number", "description": _WALL_CLOCK},
                "dir": {"enum": ["tx", "rx"]},
                "data": {"type": "string", "description": "the bytes, hex"},
                "packets": {
                    "type": "array",
                    "description": "the packets these bytes completed (id, instruction/error)",
                    "items": {"type": "object"},
                },
            },
            "required": ["t", "dir", "data"],
        },
    ),
    "raw/can": (
        "hubot.CanFrame",
        {
            "title": "a CAN frame sent or received by a CANSimple bus",
            "type": "object",
            "properties": {
                "t": {"type": "number", "description": _WALL_CLOCK},
                "dir": {"enum": ["tx", "rx"]},
                "id": {"type": "integer"},
                "node": {"type": "integer"},
                "cmd": {"type": ["string", "integer"]},
                "rtr": {"type": "boolean"},
                "data": {"type": "string", "description": "the payload, hex"},
            },
            "required": ["t", "dir", "id", "data"],
        },
    ),
    "": (
        "hubot.Any",
        {"title": "a JSON message", "type": "object"},
    ),
}

#: Which family each raw bus kind belongs to (the bus's name is free: raw/<name>).
RAW_KINDS = ("dxl", "can")


def schema_for(topic: str, kind: str | None = None) -> tuple[str, dict[str, Any]]:
    """(schema name, JSON schema) of a topic; ``kind`` is the bus kind of a ``raw/`` topic."""
    if topic in _SCHEMAS:
        return _SCHEMAS[topic]
    if topic.startswith("raw/") and kind in RAW_KINDS:
        return _SCHEMAS[f"raw/{kind}"]
    if topic.startswith("cmd/") or topic in ("eval", "knowledge/stats"):
        return _SCHEMAS["cmd/"]
    return _SCHEMAS[""]


def schema_bytes(schema: dict[str, Any]) -> bytes:
    """A schema as the MCAP Schema record's data: JSON with the dialect named."""
    return json.dumps({"$schema": _DIALECT, **schema}, sort_keys=True).encode()
