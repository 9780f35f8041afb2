"""The ROS 2 messages hubotd speaks, as CDR bytes, with their RIHS01 type hashes.

CDR and the hashes come from ``rosbags`` (its typestore of ROS 2 Jazzy's standard messages
serialises CDR with the 4-byte encapsulation header and computes RIHS01 hashes); nothing here is
a hand-written table. One exception, made the way rosidl makes it: rosbags has no ``std_srvs``,
so ``std_srvs/srv/Trigger``'s request, response, event and service types are registered here
from their ``.srv`` text, and the service's hash is that of its type description (the request,
response and event messages as its three fields). Its ``service_msgs/msg/ServiceEventInfo``
carries ``client_gid`` as ``uint8[16]`` (rosidl reads the ``.msg``'s ``char`` as ``uint8``); a
test checks the result against the hash every ROS 2 distribution since Jazzy announces.

The builders take plain numbers and names and return bytes; the readers return plain values or
raise ``ValueError`` naming what is wrong (a truncated payload, a non-finite number). Pure
functions over rosbags; the ``ros2`` extra (``pip install 'hubotd[ros2]'``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from typing import Any

#: What to install when rosbags or xxhash is missing.
INSTALL_HINT = "pip install 'hubotd[ros2]'"

JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
STRING = "std_msgs/msg/String"
ODOMETRY = "nav_msgs/msg/Odometry"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
TWIST = "geometry_msgs/msg/Twist"
TRIGGER = "std_srvs/srv/Trigger"
TRIGGER_REQUEST = "std_srvs/srv/Trigger_Request"
TRIGGER_RESPONSE = "std_srvs/srv/Trigger_Response"

#: diagnostic_msgs/msg/DiagnosticStatus levels.
OK, WARN, ERROR, STALE = 0, 1, 2, 3

_TRIGGER_SRV = {
    # rosidl gives an empty request one member (structure_needs_at_least_one_member); rosbags'
    # parser of an empty definition does the same.
    "std_srvs/msg/Trigger_Request": "",
    "std_srvs/msg/Trigger_Response": "bool success\nstring message",
    "service_msgs/msg/ServiceEventInfoRosidl": (
        "uint8 event_type\nbuiltin_interfaces/msg/Time stamp\nuint8[16] client_gid\n"
        "int64 sequence_number"
    ),
    "std_srvs/msg/Trigger_Event": (
        "service_msgs/msg/ServiceEventInfoRosidl info\n"
        "std_srvs/msg/Trigger_Request[<=1] request\nstd_srvs/msg/Trigger_Response[<=1] response"
    ),
    "std_srvs/msg/Trigger": (
        "std_srvs/msg/Trigger_Request request_message\n"
        "std_srvs/msg/Trigger_Response response_message\n"
        "std_srvs/msg/Trigger_Event event_message"
    ),
}


def _srv_name(value: Any) -> Any:
    # rosbags' parser files every type under pkg/msg/: put the service's under pkg/srv/, and
    # give rosidl's ServiceEventInfo its own name (the store's has client_gid as char[16]).
    if isinstance(value, str):
        return value.replace("std_srvs/msg/", "std_srvs/srv/").replace(
            "ServiceEventInfoRosidl", "ServiceEventInfo"
        )
    if isinstance(value, list | tuple):
        return type(value)(_srv_name(v) for v in value)
    return value


@cache
def typestore() -> Any:
    """rosbags' ROS 2 Jazzy typestore, with ``std_srvs/srv/Trigger`` added (built once)."""
    try:
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
    except ImportError as exc:
        raise ImportError(f"the ROS 2 face needs rosbags: {INSTALL_HINT}") from exc
    store = get_typestore(Stores.ROS2_JAZZY)
    types: dict[str, Any] = {}
    for name, text in _TRIGGER_SRV.items():
        types.update(get_types_from_msg(text, name))
    renamed = {_srv_name(k): _srv_name(v) for k, v in types.items()}
    # The store's own ServiceEventInfo gives way to rosidl's (the one the hashes are of).
    store.fielddefs.pop("service_msgs/msg/ServiceEventInfo", None)
    store.register(renamed)
    return store


@cache
def type_hash(ros_type: str) -> str:
    """The RIHS01 hash of a message or service type, e.g. ``RIHS01_a13e…``."""
    return str(typestore().hash_rihs01(ros_type))


def _msg(ros_type: str) -> Any:
    return typestore().types[ros_type]


def serialize(message: Any, ros_type: str) -> bytes:
    """A rosbags message object as CDR (little-endian, with its encapsulation header)."""
    return bytes(typestore().serialize_cdr(message, ros_type))


def deserialize(data: bytes, ros_type: str) -> Any:
    """CDR bytes as a rosbags message object; ``ValueError`` when they are not one."""
    if len(data) < 4:
        raise ValueError(f"{ros_type}: {len(data)} bytes, shorter than CDR's 4-byte header")
    if data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"{ros_type}: encapsulation {data[:2].hex()}, expected CDR (0000/0001)")
    try:
        return typestore().deserialize_cdr(data, ros_type)
    except Exception as exc:  # rosbags raises struct.error, IndexError, UnicodeError...
        raise ValueError(f"{ros_type}: not a CDR {ros_type}: {type(exc).__name__}") from None


def _time(stamp_ns: int) -> Any:
    return _msg("builtin_interfaces/msg/Time")(
        sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000
    )


def _header(stamp_ns: int, frame_id: str) -> Any:
    return _msg("std_msgs/msg/Header")(stamp=_time(stamp_ns), frame_id=frame_id)


def joint_state(
    stamp_ns: int,
    names: Sequence[str],
    positions: Sequence[float],
    velocities: Sequence[float],
    efforts: Sequence[float],
) -> bytes:
    """``sensor_msgs/msg/JointState`` (rad, rad/s, the joint's effort unit)."""
    import numpy as np

    msg = _msg(JOINT_STATE)(
        header=_header(stamp_ns, ""),
        name=list(names),
        position=np.asarray(positions, dtype=np.float64),
        velocity=np.asarray(velocities, dtype=np.float64),
        effort=np.asarray(efforts, dtype=np.float64),
    )
    return serialize(msg, JOINT_STATE)


@dataclass(frozen=True, slots=True)
class Transform:
    """One parent → child transform (m, quaternion x, y, z, w)."""

    parent: str
    child: str
    translation: tuple[float, float, float]
    rotation: tuple[float, float, float, float]


def tf_message(stamp_ns: int, transforms: Sequence[Transform]) -> bytes:
    """``tf2_msgs/msg/TFMessage``: one ``TransformStamped`` per transform."""
    vec = _msg("geometry_msgs/msg/Vector3")
    quat = _msg("geometry_msgs/msg/Quaternion")
    tf = _msg("geometry_msgs/msg/Transform")
    stamped = _msg("geometry_msgs/msg/TransformStamped")
    header = _msg("std_msgs/msg/Header")
    stamp = _time(stamp_ns)
    msg = _msg(TF_MESSAGE)(
        transforms=[
            stamped(
                header=header(stamp=stamp, frame_id=t.parent),
                child_frame_id=t.child,
                transform=tf(translation=vec(*t.translation), rotation=quat(*t.rotation)),
            )
            for t in transforms
        ]
    )
    return serialize(msg, TF_MESSAGE)


class TfEncoder:
    """``tf2_msgs/msg/TFMessage`` for a stream whose frames do not change (a robot's joints):
    the message objects are built once and only their numbers refilled, so a sample costs the
    serialisation alone (about a third of building it anew, measured for Hubot's 14 frames).
    Transforms whose (parent, child) pairs differ from the last ones rebuild the template."""

    def __init__(self) -> None:
        self._pairs: list[tuple[str, str]] = []
        self._message: Any = None

    def encode(self, stamp_ns: int, transforms: Sequence[Transform]) -> bytes:
        pairs = [(t.parent, t.child) for t in transforms]
        if pairs != self._pairs:
            self._message = deserialize(tf_message(stamp_ns, transforms), TF_MESSAGE)
            self._pairs = pairs
        sec, nanosec = stamp_ns // 1_000_000_000, stamp_ns % 1_000_000_000
        for item, t in zip(self._message.transforms, transforms, strict=True):
            item.header.stamp.sec, item.header.stamp.nanosec = sec, nanosec
            tr, rot = item.transform.translation, item.transform.rotation
            tr.x, tr.y, tr.z = t.translation
            rot.x, rot.y, rot.z, rot.w = t.rotation
        return serialize(self._message, TF_MESSAGE)


def string(text: str) -> bytes:
    """``std_msgs/msg/String``."""
    return serialize(_msg(STRING)(data=text), STRING)


def odometry(
    stamp_ns: int,
    x: float,
    y: float,
    yaw: float,
    v: float,
    w: float,
    frame: str = "odom",
    child: str = "base_link",
) -> bytes:
    """``nav_msgs/msg/Odometry`` of a planar base: pose in ``frame``, twist in ``child``. The
    covariances are zero (unknown): the daemon's odometry carries no estimate of its error."""
    import numpy as np

    m = _msg
    pose = m("geometry_msgs/msg/Pose")(
        position=m("geometry_msgs/msg/Point")(x=x, y=y, z=0.0),
        orientation=m("geometry_msgs/msg/Quaternion")(
            x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
        ),
    )
    twist = m(TWIST)(
        linear=m("geometry_msgs/msg/Vector3")(x=v, y=0.0, z=0.0),
        angular=m("geometry_msgs/msg/Vector3")(x=0.0, y=0.0, z=w),
    )
    msg = m(ODOMETRY)(
        header=_header(stamp_ns, frame),
        child_frame_id=child,
        pose=m("geometry_msgs/msg/PoseWithCovariance")(pose=pose, covariance=np.zeros(36)),
        twist=m("geometry_msgs/msg/TwistWithCovariance")(twist=twist, covariance=np.zeros(36)),
    )
    return serialize(msg, ODOMETRY)


@dataclass(frozen=True, slots=True)
class Status:
    """One ``diagnostic_msgs/msg/DiagnosticStatus``."""

    level: int
    name: str
    message: str
    hardware_id: str = ""
    values: tuple[tuple[str, str], ...] = ()


def diagnostic_array(stamp_ns: int, statuses: Sequence[Status]) -> bytes:
    """``diagnostic_msgs/msg/DiagnosticArray``."""
    status = _msg("diagnostic_msgs/msg/DiagnosticStatus")
    kv = _msg("diagnostic_msgs/msg/KeyValue")
    msg = _msg(DIAGNOSTIC_ARRAY)(
        header=_header(stamp_ns, ""),
        status=[
            status(
                level=s.level,
                name=s.name,
                message=s.message,
                hardware_id=s.hardware_id,
                values=[kv(key=k, value=v) for k, v in s.values],
            )
            for s in statuses
        ],
    )
    return serialize(msg, DIAGNOSTIC_ARRAY)


def twist(data: bytes) -> tuple[float, float, float, float, float, float]:
    """A ``geometry_msgs/msg/Twist``'s (linear x, y, z, angular x, y, z); ``ValueError`` for
    bytes that are not one, or a component that is not finite."""
    msg = deserialize(data, TWIST)
    values = (
        float(msg.linear.x),
        float(msg.linear.y),
        float(msg.linear.z),
        float(msg.angular.x),
        float(msg.angular.y),
        float(msg.angular.z),
    )
    names = ("linear.x", "linear.y", "linear.z", "angular.x", "angular.y", "angular.z")
    for name, value in zip(names, values, strict=True):
        if not math.isfinite(value):
            raise ValueError(f"{TWIST}: {name} = {value}: expected a finite number")
    return values


def twist_bytes(linear_x: float, angular_z: float) -> bytes:
    """A ``geometry_msgs/msg/Twist`` of a planar base (what teleop_twist_keyboard sends)."""
    vec = _msg("geometry_msgs/msg/Vector3")
    msg = _msg(TWIST)(linear=vec(x=linear_x, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=angular_z))
    return serialize(msg, TWIST)


def trigger_request(data: bytes) -> None:
    """Check that a query's payload is a ``std_srvs/srv/Trigger`` request; ``ValueError``."""
    deserialize(data, TRIGGER_REQUEST)


def trigger_request_bytes() -> bytes:
    """An empty Trigger request, as a ROS client sends it (the one ``uint8`` member)."""
    return serialize(_msg(TRIGGER_REQUEST)(structure_needs_at_least_one_member=0), TRIGGER_REQUEST)


def trigger_response(success: bool, message: str) -> bytes:
    """A ``std_srvs/srv/Trigger`` response."""
    msg = _msg(TRIGGER_RESPONSE)(success=success, message=message)
    return serialize(msg, TRIGGER_RESPONSE)
