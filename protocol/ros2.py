"""The rmw_zenoh wire format: what makes a Zenoh key, token or attachment a ROS 2 one.

ROS 2's RMW on Zenoh (``rmw_zenoh_cpp``, Tier 1 since Jazzy) maps every ROS entity onto plain
Zenoh (its ``docs/design.md``; the facts checked here are in ``shared/reference/ros2-zenoh.md``):

- **data keys** ``<domain>/<topic>/<DDS type>/<RIHS01 hash>``, e.g.
  ``0/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_a13e…``; a service is a queryable
  on the same shape of key with ``pkg::srv::dds_::Name_``;
- **liveliness tokens** for the graph: ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/
  <namespace>/<node>[/<topic>/<type>/<hash>/<qos>]``, kinds ``NN`` (node), ``MP`` (publisher),
  ``MS`` (subscription), ``SS`` (service server), ``SC`` (service client); every ``/`` inside a
  part, and an empty part, becomes ``%``;
- **the QoS** in a token: ``reliability:durability:history,depth:deadline:lifespan:liveliness``
  (deadline, lifespan ``sec,nsec``; liveliness ``kind,sec,nsec``), each figure left empty where
  it equals rmw_zenoh's default (reliable, volatile, keep last 42, infinite durations,
  automatic liveliness);
- **the attachment** of every sample, query and reply: zenoh-ext's serialisation of
  ``(int64 sequence number, int64 source timestamp ns since the epoch, 16-byte GID)``: 8 + 8
  little-endian bytes, the length 16 as one LEB128 byte, the 16 bytes (33 bytes);
- **the GID** of an entity: the XXH3-128 hash of its liveliness key, low 64 bits first, each
  half little-endian (how rmw_zenoh makes it).

Pure functions and frozen values; no I/O. The CDR payloads are :mod:`hubotd.protocol.ros2_msgs`.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, replace
from enum import Enum

#: The admin space every rmw_zenoh liveliness token lives under.
LIVELINESS_PREFIX = "@ros2_lv"

#: The attachment's length: two int64 and a 16-byte GID with its one-byte length.
ATTACHMENT_BYTES = 33

#: A GID's length (RMW_GID_STORAGE_SIZE).
GID_BYTES = 16

#: A ROS name's part: letters, digits and underscores, not starting with a digit (rcl's rule,
#: which ``ros2 topic list`` relies on), so every name the daemon announces is one a ROS tool
#: can type.
_NAME_PART = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\Z")


class EntityKind(Enum):
    """The kinds of ROS 2 entity rmw_zenoh announces, as the token spells them."""

    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"
    SERVICE = "SS"
    CLIENT = "SC"


# rmw's numbers for the QoS policies (rmw/types.h), as the tokens carry them.
RELIABLE, BEST_EFFORT = 1, 2
TRANSIENT_LOCAL, VOLATILE = 1, 2
KEEP_LAST, KEEP_ALL = 1, 2


@dataclass(frozen=True, slots=True)
class Qos:
    """The QoS of one endpoint (what a token says; Zenoh itself is reliable TCP here)."""

    reliability: int = RELIABLE
    durability: int = VOLATILE
    history: int = KEEP_LAST
    depth: int = 42

    def token_part(self) -> str:
        """The token's QoS chunk, every figure that equals rmw_zenoh's default left empty.

        Deadline, lifespan and the liveliness lease are always the default (infinite) and the
        liveliness automatic: hubotd's endpoints have none of their own."""
        default = Qos()

        def part(value: int, default_value: int) -> str:
            return "" if value == default_value else str(value)

        return (
            f"{part(self.reliability, default.reliability)}:"
            f"{part(self.durability, default.durability)}:"
            f"{part(self.history, default.history)},{part(self.depth, default.depth)}:"
            ",:,:,,"
        )

    @staticmethod
    def parse(text: str) -> Qos:
        """The QoS a token's chunk names; ``ValueError`` naming what is wrong."""
        parts = text.split(":")
        if len(parts) != 6:
            raise ValueError(f"QoS {text!r}: expected 6 ':'-separated parts, got {len(parts)}")
        history = parts[2].split(",")
        if len(history) != 2:
            raise ValueError(f"QoS {text!r}: expected history as 'kind,depth'")
        default = Qos()
        try:
            return Qos(
                reliability=int(parts[0]) if parts[0] else default.reliability,
                durability=int(parts[1]) if parts[1] else default.durability,
                history=int(history[0]) if history[0] else default.history,
                depth=int(history[1]) if history[1] else default.depth,
            )
        except ValueError:
            raise ValueError(f"QoS {text!r}: expected integers or empty parts") from None


#: What a latched topic (``robot_description``, ``tf_static``) announces: transient local, so a
#: late joiner asks for the publisher's cache; depth 1, the last message is the whole state.
LATCHED = Qos(durability=TRANSIENT_LOCAL, depth=1)

#: What a stream (``joint_states``, ``tf``) announces: rclcpp's default depth of 10.
STREAM = Qos(depth=10)

#: A service's endpoints (rmw's services default).
SERVICE = Qos(depth=10)


def check_name(name: str, what: str = "name") -> str:
    """A ROS name without its leading slash, checked part by part; ``ValueError`` naming the
    part and the rule."""
    stripped = name.strip("/")
    if not stripped:
        return ""
    for part in stripped.split("/"):
        if not _NAME_PART.match(part):
            raise ValueError(
                f"{what} {name!r}: part {part!r} is not a ROS name part "
                "(letters, digits and '_', not starting with a digit)"
            )
    return stripped


def mangle(name: str) -> str:
    """A name as a token part: each ``/`` becomes ``%``, and an empty name ``%``."""
    return name.replace("/", "%") if name else "%"


def demangle(part: str) -> str:
    """The inverse of :func:`mangle` (``%`` alone is the empty name's ``/``)."""
    return part.replace("%", "/")


def dds_type(ros_type: str) -> str:
    """``pkg/msg/Name`` → ``pkg::msg::dds_::Name_`` (services: ``pkg/srv/Name`` likewise)."""
    pkg, kind, name = ros_type.split("/")
    if kind not in ("msg", "srv"):
        raise ValueError(f"type {ros_type!r}: expected pkg/msg/Name or pkg/srv/Name")
    return f"{pkg}::{kind}::dds_::{name}_"


def topic_key(domain: int, topic: str, ros_type: str, type_hash: str) -> str:
    """The data key of a topic or service: ``<domain>/<topic>/<DDS type>/<hash>``."""
    return f"{domain}/{topic.strip('/')}/{dds_type(ros_type)}/{type_hash}"


def fully_qualified(namespace: str, node: str, name: str) -> str:
    """A topic or service name resolved as rcl does: ``~/x`` under the node, a relative name
    under the namespace, an absolute one as it is; returned with its leading slash."""
    ns = namespace.strip("/")
    if name.startswith("~"):
        rest = name[1:].lstrip("/")
        base = "/".join(p for p in (ns, node) if p)
        return "/" + "/".join(p for p in (base, rest) if p)
    if name.startswith("/"):
        return name
    return "/" + "/".join(p for p in (ns, name) if p)


@dataclass(frozen=True, slots=True)
class Entity:
    """One ROS 2 entity of a node: its liveliness key expression and its GID."""

    domain: int
    zid: str  # the session's Zenoh id, lower-case hex
    node_id: int
    entity_id: int
    kind: EntityKind
    namespace: str  # "/" or "/ns" (rcl's form; "" is "/")
    node: str
    enclave: str = "/"
    topic: str = ""  # fully qualified, with its leading slash
    ros_type: str = ""  # pkg/msg/Name
    type_hash: str = ""
    qos: Qos | None = None

    def token(self) -> str:
        """The liveliness key expression rmw_zenoh declares for this entity."""
        parts = [
            LIVELINESS_PREFIX,
            str(self.domain),
            self.zid,
            str(self.node_id),
            str(self.entity_id),
            self.kind.value,
            mangle(self.enclave or "/"),
            mangle(self.namespace or "/"),
            mangle(self.node),
        ]
        if self.kind is not EntityKind.NODE:
            if self.qos is None or not self.topic or not self.ros_type:
                raise ValueError(f"{self.kind.name} entity needs a topic, a type and a QoS")
            parts += [
                mangle(self.topic),
                dds_type(self.ros_type),
                self.type_hash,
                self.qos.token_part(),
            ]
        return "/".join(parts)

    def gid(self, xxh3_128: bytes | None = None) -> bytes:
        """The 16-byte GID: XXH3-128 of :meth:`token`, low half first, each little-endian.

        ``xxh3_128`` is the hash's canonical (big-endian) digest of the token when the caller
        has it; otherwise it is computed with the ``xxhash`` package."""
        digest = xxh3_128 if xxh3_128 is not None else _xxh3_128(self.token().encode())
        return gid_from_digest(digest)


def _xxh3_128(data: bytes) -> bytes:
    import xxhash  # the ros2 extra: only the ROS 2 face needs it

    return xxhash.xxh3_128_digest(data)


def gid_from_digest(digest: bytes) -> bytes:
    """rmw_zenoh's GID from XXH3-128's canonical digest (high 64 bits first, big-endian):
    the low 64 bits then the high 64 bits, each as the little-endian machine stores them."""
    if len(digest) != GID_BYTES:
        raise ValueError(f"digest of {len(digest)} bytes: expected {GID_BYTES}")
    return digest[8:][::-1] + digest[:8][::-1]


@dataclass(frozen=True, slots=True)
class TokenInfo:
    """What a liveliness token says, parsed (the inverse of :meth:`Entity.token`)."""

    domain: int
    zid: str
    node_id: int
    entity_id: int
    kind: EntityKind
    enclave: str
    namespace: str
    node: str
    topic: str | None = None
    dds_type: str | None = None
    type_hash: str | None = None
    qos: Qos | None = None


def parse_token(key: str) -> TokenInfo:
    """A liveliness key expression read as rmw_zenoh reads it; ``ValueError`` naming what is
    wrong (too few parts, an empty part, another admin space, an unknown kind, a bad QoS)."""
    parts = key.split("/")
    if len(parts) < 9:
        raise ValueError(f"token {key!r}: {len(parts)} parts, expected at least 9")
    if any(not p for p in parts):
        raise ValueError(f"token {key!r}: an empty part")
    if parts[0] != LIVELINESS_PREFIX:
        raise ValueError(f"token {key!r}: expected the admin space {LIVELINESS_PREFIX}")
    try:
        kind = EntityKind(parts[5])
    except ValueError:
        kinds = ", ".join(k.value for k in EntityKind)
        raise ValueError(f"token {key!r}: kind {parts[5]!r}, expected one of {kinds}") from None
    try:
        domain, node_id, entity_id = int(parts[1]), int(parts[3]), int(parts[4])
    except ValueError:
        raise ValueError(f"token {key!r}: domain and ids must be integers") from None
    info = TokenInfo(
        domain=domain,
        zid=parts[2],
        node_id=node_id,
        entity_id=entity_id,
        kind=kind,
        enclave=demangle(parts[6]),
        namespace=demangle(parts[7]),
        node=demangle(parts[8]),
    )
    if kind is EntityKind.NODE:
        if len(parts) != 9:
            raise ValueError(f"token {key!r}: a node token has 9 parts, not {len(parts)}")
        return info
    if len(parts) != 13:
        raise ValueError(f"token {key!r}: a {kind.name.lower()} token has 13 parts")
    return replace(
        info,
        topic=demangle(parts[9]),
        dds_type=parts[10],
        type_hash=parts[11],
        qos=Qos.parse(parts[12]),
    )


# ------------------------------------------------------------------------------ attachment


@dataclass(frozen=True, slots=True)
class Attachment:
    """What rmw_zenoh attaches to every sample, query and reply."""

    sequence: int
    timestamp_ns: int
    gid: bytes

    def encode(self) -> bytes:
        """zenoh-ext's serialisation of ``(Int64, Int64, bytes)`` (33 bytes)."""
        if len(self.gid) != GID_BYTES:
            raise ValueError(f"GID of {len(self.gid)} bytes: expected {GID_BYTES}")
        return struct.pack("<qqB", self.sequence, self.timestamp_ns, GID_BYTES) + self.gid

    @staticmethod
    def decode(data: bytes) -> Attachment:
        """The attachment of 33 bytes; ``ValueError`` naming what is wrong."""
        if len(data) != ATTACHMENT_BYTES:
            raise ValueError(f"attachment of {len(data)} bytes: expected {ATTACHMENT_BYTES}")
        sequence, stamp, length = struct.unpack_from("<qqB", data)
        if length != GID_BYTES:
            raise ValueError(f"attachment's GID length {length}: expected {GID_BYTES}")
        return Attachment(sequence, stamp, bytes(data[17:]))
