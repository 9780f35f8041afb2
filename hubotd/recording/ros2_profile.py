"""The ``ros2`` recording profile: the session as ROS 2 topics, in CDR, that ROS 2 tools read.

A file of this profile follows MCAP's ROS 2 profile (header profile ``ros2``; every schema
``ros2msg``, every channel ``cdr``): ``ros2 bag info`` and ``ros2 bag play`` (rosbag2's MCAP
storage), Foxglove, and the ``mcap`` library with ``mcap-ros2-support`` open it. Every message
is stamped on one clock: its header stamp is its MCAP log time, the recorder's clock (wall-clock
ns since the epoch, ``time.time_ns()`` at the recorder's start plus the monotonic time since).

- ``/joint_states`` (``sensor_msgs/msg/JointState``): each ``state/joints`` message, every joint
  it names, in its order (a value it does not give, NaN);
- ``/tf`` (``tf2_msgs/msg/TFMessage``): with each ``state/joints`` message, every movable URDF
  joint's parent → child transform (:class:`hubotd.planning.frames.UrdfTransforms`; a joint not
  reported keeps its last position, 0 before the first); with each ``state/base`` message,
  ``odom`` → ``base_link`` from its x, y and yaw;
- ``/tf_static`` (``tf2_msgs/msg/TFMessage``): the fixed joints, once at the start of each file;
- ``/robot_description`` (``std_msgs/msg/String``): the URDF text, once at the start of each file;
- ``/odom`` (``nav_msgs/msg/Odometry``): each ``state/base`` message (pose in ``odom``, twist in
  ``base_link``; covariances zero: unknown);
- ``/diagnostics`` (``diagnostic_msgs/msg/DiagnosticArray``): each ``state/health`` message
  (:func:`diagnostic_statuses`);
- ``/head_camera/image_raw/compressed`` (``sensor_msgs/msg/CompressedImage``): each
  ``camera/head`` frame, its JPEG bytes as they are;
- ``/hubotd/<topic>`` (``std_msgs/msg/String``): every recorded message but the camera's, its
  JSON text as the JSON profile writes it (``/hubotd/state/joints``, ``/hubotd/trial/events``,
  ``/hubotd/daemon/commands``, ``/hubotd/raw/dxl`` ...), so that nothing of a JSON recording
  is missing from the file: the control cycle, the goals, the queries and the raw traffic have
  no ROS message of their own.

The CDR comes from the builders of :mod:`hubotd.protocol.ros2_msgs` (rosbags' typestore of ROS
2 Jazzy), and each schema's text from rosbags' ``generate_msgdef``: the ``.msg`` definition
with its dependencies, as MCAP's ROS 2 profile has them. Nothing is written by hand.

Each channel's metadata has the ``offered_qos_profiles`` entry that rosbag2's MCAP storage
writes (:func:`offered_qos_profiles`) and ``ros2 bag play`` reads to choose the QoS it
publishes a topic with: ``/tf_static`` and ``/robot_description`` transient local, depth 1, so
that a node started after the player still gets them (latched, as the ROS 2 face offers them,
:mod:`hubotd.api.ros2`); every other topic volatile, reliable, keep last 10.
"""

from __future__ import annotations

import base64
import binascii
import json
import math
import re
from collections.abc import Callable, Mapping
from typing import Any

from hubotd import resources
from hubotd.planning.frames import JointTransform, UrdfTransforms
from hubotd.protocol import ros2 as rmw
from hubotd.protocol import ros2_msgs as msgs
from hubotd.recording.profiles import Outgoing, Schema, Translator

JOINT_STATES = "/joint_states"
TF = "/tf"
TF_STATIC = "/tf_static"
ROBOT_DESCRIPTION = "/robot_description"
ODOM = "/odom"
DIAGNOSTICS = "/diagnostics"
CAMERA = "/head_camera/image_raw/compressed"
#: The namespace of the recorded messages' JSON text.
JSON_NAMESPACE = "/hubotd"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"

#: The ROS 2 levels of the daemon's diagnostics (hubotd.service.diagnosis's words).
_LEVELS = {"warning": msgs.WARN, "error": msgs.ERROR}
#: The daemon states that are an error in themselves, whatever the diagnostics say.
_ERROR_STATES = ("failed", "estopped")
#: What a ROS 2 name may not contain (design.ros2.org, topic and service names): anything but
#: letters, digits, '_' and the '/' between tokens.
_NOT_IN_A_NAME = re.compile(r"[^A-Za-z0-9_/]")

#: The topics a player must offer transient local: each file has one message of each, at its
#: start, and a node that subscribes later still needs it (the robot's model, its fixed frames).
LATCHED_TOPICS = frozenset({TF_STATIC, ROBOT_DESCRIPTION})

# rosbag2's words for rmw's policy numbers (rmw/qos_string_conversions.c), which its YAML holds
# since metadata version 9 (Jazzy); Humble's holds the numbers.
_HISTORY = {rmw.KEEP_LAST: "keep_last", rmw.KEEP_ALL: "keep_all"}
_RELIABILITY = {rmw.RELIABLE: "reliable", rmw.BEST_EFFORT: "best_effort"}
_DURABILITY = {rmw.TRANSIENT_LOCAL: "transient_local", rmw.VOLATILE: "volatile"}
#: RMW_DURATION_INFINITE (rmw/time.h) as seconds and nanoseconds: the deadline, lifespan and
#: liveliness lease the face leaves at rmw_zenoh's default, which is infinite.
_INFINITE = (9_223_372_036, 854_775_807)


def topic_qos(topic: str) -> rmw.Qos:
    """The QoS a file's topic is offered with: the face's latched one for the latched topics,
    its stream one (reliable, volatile, keep last 10) for every other."""
    return rmw.LATCHED if topic in LATCHED_TOPICS else rmw.STREAM


def offered_qos_profiles(qos: rmw.Qos) -> str:
    """The ``offered_qos_profiles`` text of a channel offered with ``qos``, as rosbag2's MCAP
    storage writes it in Jazzy: a YAML list of profiles, here one, each with the keys of
    ``rosbag2_storage``'s ``convert<rclcpp::QoS>::encode`` in its order, the policies as words
    (``keep_last``, ``reliable``, ``transient_local``, ``automatic``: metadata version 9), the
    durations as ``sec`` and ``nsec``, in yaml-cpp's block style without a final newline.
    Jazzy's reader also takes the numbers of older files; Humble's takes only those."""
    sec, nsec = _INFINITE
    duration = f"\n    sec: {sec}\n    nsec: {nsec}"
    return (
        f"- history: {_HISTORY[qos.history]}\n"
        f"  depth: {qos.depth}\n"
        f"  reliability: {_RELIABILITY[qos.reliability]}\n"
        f"  durability: {_DURABILITY[qos.durability]}\n"
        f"  deadline:{duration}\n"
        f"  lifespan:{duration}\n"
        "  liveliness: automatic\n"
        f"  liveliness_lease_duration:{duration}\n"
        "  avoid_ros_namespace_conventions: false"
    )


def ros_topic(topic: str) -> str:
    """The ROS 2 topic of a recorded topic's JSON text: ``/hubotd/<topic>``, each character a
    ROS 2 name may not hold made '_', and a token that would start with a digit given a '_'."""
    tokens = [t for t in _NOT_IN_A_NAME.sub("_", topic).split("/") if t]
    tokens = [f"_{t}" if t[0].isdigit() else t for t in tokens] or ["_"]
    return f"{JSON_NAMESPACE}/{'/'.join(tokens)}"


def diagnostic_statuses(health: Mapping[str, Any], name: str = "hubotd") -> list[msgs.Status]:
    """The ``diagnostic_msgs/msg/DiagnosticStatus`` entries of one ``state/health`` payload.

    First ``<name>: daemon``: the daemon's ``state`` as its message, the loop's figures and the
    mode as its values, and as its level the worst of the diagnostics (an error, too, when the
    daemon is e-stopped or failed). Then one status per diagnostic (``<name>: <code>``, its
    level and message: what is wrong, in words), and one per joint (``<name>: joint <joint>``:
    ERROR for a fault, STALE for a stale reading, else OK; the device's details as values).
    """
    diagnostics = [d for d in health.get("diagnostics") or () if isinstance(d, Mapping)]
    worst = max((_level(d) for d in diagnostics), default=msgs.OK)
    state = str(health.get("state", "unknown"))
    if state in _ERROR_STATES:
        worst = max(worst, msgs.ERROR)
    loop = health.get("loop")
    values = [(str(k), str(v)) for k, v in (loop.items() if isinstance(loop, Mapping) else ())]
    if "mode" in health:
        values.append(("mode", str(health["mode"])))
    statuses = [msgs.Status(worst, f"{name}: daemon", state, name, tuple(values))]
    for d in diagnostics:
        statuses.append(
            msgs.Status(
                level=_level(d),
                name=f"{name}: {d.get('code')}",
                message=str(d.get("message", "")),
                hardware_id=name,
            )
        )
    joints = health.get("joints")
    for joint, info in joints.items() if isinstance(joints, Mapping) else ():
        if not isinstance(info, Mapping):
            continue
        fault, stale = info.get("fault"), info.get("stale")
        level = msgs.ERROR if fault else msgs.STALE if stale else msgs.OK
        statuses.append(
            msgs.Status(
                level=level,
                name=f"{name}: joint {joint}",
                message=str(fault) if fault else "stale" if stale else "ok",
                hardware_id=str(joint),
                values=tuple(
                    (str(k), str(v)) for k, v in info.items() if k not in ("fault", "stale")
                ),
            )
        )
    return statuses


def _level(diagnostic: Mapping[str, Any]) -> int:
    # A level the daemon does not name is taken as a warning: shown, not hidden as OK.
    return _LEVELS.get(str(diagnostic.get("level")), msgs.WARN)


def _object(data: bytes) -> dict[str, Any]:
    obj = json.loads(data)
    if not isinstance(obj, dict):
        raise ValueError(f"expected a JSON object, got {type(obj).__name__}")
    return obj


def _value(value: Any, what: str) -> float:
    # A value the daemon does not know (None) is NaN, as ROS's own drivers fill an unknown one.
    if value is None:
        return math.nan
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ValueError(f"{what} = {value!r}: expected a number")
    return float(value)


def _finite(payload: Mapping[str, Any], key: str) -> float:
    value = _value(payload.get(key), key)
    if not math.isfinite(value):
        raise ValueError(f"{key} = {payload.get(key)!r}: expected a finite number")
    return value


def _transform(t: JointTransform) -> msgs.Transform:
    return msgs.Transform(t.parent, t.child, t.translation, t.rotation)


class Ros2Profile(Translator):
    """The ``ros2`` profile's translator (the module docstring lists its topics).

    ``frames`` and ``urdf_text`` default to Hubot's URDF (``hubotd.resources.urdf()``). rosbags'
    typestore is built here, so a missing ``ros2`` extra is an error before any file opens.
    """

    mcap_profile = "ros2"

    def __init__(self, frames: UrdfTransforms | None = None, urdf_text: str | None = None) -> None:
        super().__init__()
        self.frames = frames if frames is not None else UrdfTransforms()
        self.urdf_text = (
            urdf_text if urdf_text is not None else resources.urdf().read_text(encoding="utf-8")
        )
        msgs.typestore()  # raises ImportError, naming the extra, when rosbags is missing
        self._movable = set(self.frames.movable)
        self._positions: dict[str, float] = {}
        self._schemas: dict[str, Schema] = {}
        self._json_topics: dict[str, str] = {}
        self._tf_last_ns = 0
        # The two texts, made once.
        self._qos_text = {qos: offered_qos_profiles(qos) for qos in (rmw.LATCHED, rmw.STREAM)}
        self._builders: dict[str, Callable[[int, bytes], list[Outgoing]]] = {
            "state/joints": self._joints,
            "state/base": self._base,
            "state/health": self._health,
            "camera/head": self._camera,
        }

    def channel_metadata(self, topic: str) -> dict[str, str]:
        """What rosbag2's MCAP storage puts in a channel's metadata: the QoS it was offered with
        (:func:`offered_qos_profiles`), so that ``ros2 bag play`` latches the latched topics."""
        return {"offered_qos_profiles": self._qos_text[topic_qos(topic)]}

    def schema(self, ros_type: str) -> Schema:
        """The ``ros2msg`` schema of a ROS 2 message type (made once per type)."""
        made = self._schemas.get(ros_type)
        if made is None:
            text, _md5 = msgs.typestore().generate_msgdef(ros_type, ros_version=2)
            made = Schema(ros_type, "ros2msg", text.encode(), "cdr")
            self._schemas[ros_type] = made
        return made

    # ------------------------------------------------------------------ Translator

    def begin_file(self, t_ns: int) -> list[Outgoing]:
        """The URDF and the fixed joints' transforms: what a viewer needs before anything moves,
        in every file, so that each file is whole on its own."""
        fixed = [_transform(t) for t in self.frames.transforms({}) if t.joint not in self._movable]
        return [
            (ROBOT_DESCRIPTION, msgs.string(self.urdf_text), self.schema(msgs.STRING)),
            (TF_STATIC, msgs.tf_message(t_ns, fixed), self.schema(msgs.TF_MESSAGE)),
        ]

    def translate(
        self, topic: str, t_ns: int, data: bytes, schema: tuple[str, dict[str, Any]]
    ) -> list[Outgoing]:
        """The ROS 2 messages of one recorded message, then its JSON text as a String. Each part
        that fails is counted and skipped on its own: a bad ``state/joints`` loses its
        ``/joint_states``, not its text."""
        out: list[Outgoing] = []
        build = self._builders.get(topic)
        if build is not None:
            try:
                out += build(t_ns, data)
            except Exception as exc:  # whatever a payload holds, the writer goes on
                self.skipped(topic, exc)
        if topic == "camera/head":  # the frame is on its own topic; its base64 text is not kept
            return out
        try:
            text = msgs.string(data.decode())
            out.append((self._json_topic(topic), text, self.schema(msgs.STRING)))
        except Exception as exc:  # bytes that are not UTF-8
            self.skipped(topic, exc)
        return out

    # ------------------------------------------------------------------ the topics

    def _json_topic(self, topic: str) -> str:
        name = self._json_topics.get(topic)
        if name is None:
            name = self._json_topics[topic] = ros_topic(topic)
        return name

    def _joints(self, t_ns: int, data: bytes) -> list[Outgoing]:
        joints = _object(data).get("joints")
        if not isinstance(joints, dict):
            raise ValueError("state/joints: no joints object")
        names = list(joints)
        columns: list[list[float]] = [[], [], []]
        for joint in names:
            state = joints[joint]
            if not isinstance(state, dict):
                raise ValueError(f"joint {joint}: expected an object")
            for column, key in zip(columns, ("position", "velocity", "effort"), strict=True):
                column.append(_value(state.get(key), f"{joint}.{key}"))
        positions, velocities, efforts = columns
        out = [
            (
                JOINT_STATES,
                msgs.joint_state(t_ns, names, positions, velocities, efforts),
                self.schema(msgs.JOINT_STATE),
            )
        ]
        for joint, position in zip(names, positions, strict=True):
            # A joint whose position is unknown keeps its last one: the model holds still.
            if joint in self._movable and math.isfinite(position):
                self._positions[joint] = position
        frames = self.frames.transforms(self._positions)
        moving = [_transform(t) for t in frames if t.joint in self._movable]
        out.append(
            (TF, msgs.tf_message(self._tf_stamp(t_ns), moving), self.schema(msgs.TF_MESSAGE))
        )
        return out

    def _tf_stamp(self, t_ns: int) -> int:
        # /tf is fed by two recorded topics; the file keeps a channel's log times in order
        # (McapOutput), so a /tf whose source came a little late is stamped as the file logs
        # it: the stamp stays the log time.
        self._tf_last_ns = max(t_ns, self._tf_last_ns)
        return self._tf_last_ns

    def _base(self, t_ns: int, data: bytes) -> list[Outgoing]:
        payload = _object(data)
        x, y, yaw, v, w = (_finite(payload, k) for k in ("x", "y", "yaw", "v", "w"))
        half = yaw / 2
        odom_to_base = msgs.Transform(
            "odom", "base_link", (x, y, 0.0), (0.0, 0.0, math.sin(half), math.cos(half))
        )
        return [
            (ODOM, msgs.odometry(t_ns, x, y, yaw, v, w), self.schema(msgs.ODOMETRY)),
            (
                TF,
                msgs.tf_message(self._tf_stamp(t_ns), [odom_to_base]),
                self.schema(msgs.TF_MESSAGE),
            ),
        ]

    def _health(self, t_ns: int, data: bytes) -> list[Outgoing]:
        statuses = diagnostic_statuses(_object(data))
        return [
            (
                DIAGNOSTICS,
                msgs.diagnostic_array(t_ns, statuses),
                self.schema(msgs.DIAGNOSTIC_ARRAY),
            )
        ]

    def _camera(self, t_ns: int, data: bytes) -> list[Outgoing]:
        import numpy as np

        payload = _object(data)
        encoded = payload.get("data")
        if not isinstance(encoded, str):
            raise ValueError("camera/head: no base64 data")
        try:
            jpeg = base64.b64decode(encoded, validate=True)
        except binascii.Error as exc:
            raise ValueError(f"camera/head: data is not base64 ({exc})") from None
        types = msgs.typestore().types
        stamp = types["builtin_interfaces/msg/Time"](
            sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
        )
        image = types[COMPRESSED_IMAGE](
            header=types["std_msgs/msg/Header"](
                stamp=stamp, frame_id=str(payload.get("frame_id") or "camera_link")
            ),
            format=str(payload.get("format") or "jpeg"),
            data=np.frombuffer(jpeg, dtype=np.uint8),
        )
        return [(CAMERA, msgs.serialize(image, COMPRESSED_IMAGE), self.schema(COMPRESSED_IMAGE))]
