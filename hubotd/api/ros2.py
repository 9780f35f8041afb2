"""The daemon as a ROS 2 node in rmw_zenoh's wire format, on the API's own Zenoh session.

Off unless ``[ros2] enabled`` (or ``hubotd run --ros2``). When on, the daemon announces a node
(``/<namespace>/<node>``, default ``/hubotd``) with the liveliness tokens rmw_zenoh declares, and
on the keys a ROS 2 node on ``rmw_zenoh_cpp`` uses (:mod:`hubotd.protocol.ros2`; CDR and type
hashes from rosbags, :mod:`hubotd.protocol.ros2_msgs`):

- publishes ``joint_states`` (every joint, at the ``state/joints`` rate), ``tf`` (every movable
  URDF joint's transform, and ``odom`` → ``base_link`` from the base's odometry), ``odom``
  (``nav_msgs/msg/Odometry``, with a base), ``diagnostics`` (from ``state/health``, 1 Hz), and
  ``tf_static`` (the fixed joints) and ``robot_description`` (the URDF) transient-local: a
  Zenoh advanced publisher keeps the last message for late joiners, as rmw_zenoh's does;
- subscribes ``cmd_vel`` (``geometry_msgs/msg/Twist``, with a base): a twist for the base in
  manual mode, through the same limits and refusals as ``cmd/base``, lapsing to a stop
  ``cmd_vel_timeout_s`` after the last message (the command watchdog a teleop expects);
- serves ``~/estop`` and ``~/reset`` (``std_srvs/srv/Trigger``): the same handlers as
  ``cmd/estop`` and ``cmd/reset``, in the same order per client, the e-stop never refused.

Every sample and reply carries rmw_zenoh's attachment (sequence number, source time, the
entity's GID). Since the keys live on the API's session, the remote profile's authentication
and access control apply to them as to ``hubot/<id>/**`` (``config/zenoh-remote.json5``).

The control loop only hands the latest sample over (:meth:`Ros2Face.offer_joints`, a slot
overwritten each time): CDR, the transforms and the puts run on the face's own thread, so a
slow or failing ROS side never delays a cycle. A malformed ``cmd_vel`` (truncated, the wrong
type, NaN, 1e308) is dropped with a logged reason (the first, then one in a thousand) and a
counter in ``state/health``'s ``ros2``; the base never moves on it.

Zenoh sessions here are the API's, built by hubotd.api.session.loopback_config: multicast and
gossip scouting off, 127.0.0.1 endpoints only (the network rule).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from hubotd import resources
from hubotd.planning.frames import UrdfTransforms
from hubotd.protocol import ros2_msgs as msgs
from hubotd.protocol.ros2 import (
    LATCHED,
    SERVICE,
    STREAM,
    Attachment,
    Entity,
    EntityKind,
    Qos,
    check_name,
    fully_qualified,
    topic_key,
)
from hubotd.recording.ros2_profile import diagnostic_statuses
from hubotd.service.daemon import Daemon, SetTwist

log = logging.getLogger(__name__)

#: The Zenoh modes the daemon's session may take with the face on (docs/ros2.md, topologies).
ZENOH_MODES = ("router", "client")


@dataclass(frozen=True, slots=True)
class Ros2Params:
    """``[ros2]``: the daemon as a ROS 2 node (docs/ros2.md).

    - ``enabled``: declare the node at all (off by default: nothing under ``@ros2_lv`` or
      ``<domain>/`` is declared then);
    - ``domain_id``: ``ROS_DOMAIN_ID``, the keys' first part (0–232, DDS's range, which
      rmw_zenoh keeps);
    - ``namespace``, ``node``: the node's name, ``/hubotd`` by default;
    - ``zenoh_mode``: ``router`` (default) makes the daemon's listener the router that ROS 2
      nodes on this machine connect to (their default endpoint, tcp/localhost:7447, is the
      daemon's); ``client`` for a robot that already runs ``rmw_zenohd``: the daemon connects
      to ``[zenoh] connect`` (the router's endpoint) and listens nowhere, so its own clients
      (``hubot``, the page) connect to the router too, whose configuration then carries the
      remote profile's authentication and access control;
    - ``cmd_vel_timeout_s``: a ``cmd_vel`` twist lapses to a stop this long after the last one
      (0.5 s: ros2_control's diff_drive_controller's default ``cmd_vel_timeout``);
    - ``cmd_vel_garbage``: a ``cmd_vel`` beyond this many times the base's limit is dropped as
      garbage rather than clamped (10: a mm/s-for-m/s mix-up or a 1e308 is not a wish to drive
      at full speed; a teleop set a little over the limit is clamped as ``cmd/base`` clamps).
    """

    enabled: bool = False
    domain_id: int = 0
    namespace: str = ""
    node: str = "hubotd"
    zenoh_mode: str = "router"
    cmd_vel_timeout_s: float = 0.5
    cmd_vel_garbage: float = 10.0

    def __post_init__(self) -> None:
        if not 0 <= self.domain_id <= 232:
            raise ValueError(f"domain_id {self.domain_id}: expected 0..232")
        check_name(self.namespace, "namespace")
        if not self.node or "/" in self.node:
            raise ValueError(f"node {self.node!r}: expected one name part, no '/'")
        check_name(self.node, "node")
        if self.zenoh_mode not in ZENOH_MODES:
            raise ValueError(
                f"zenoh_mode {self.zenoh_mode!r}: expected one of {', '.join(ZENOH_MODES)}"
            )
        if not 0.05 <= self.cmd_vel_timeout_s <= 10.0:
            raise ValueError(f"cmd_vel_timeout_s {self.cmd_vel_timeout_s}: expected 0.05..10 s")
        if not 1.0 <= self.cmd_vel_garbage <= 1000.0:
            raise ValueError(f"cmd_vel_garbage {self.cmd_vel_garbage}: expected 1..1000")


@dataclass(slots=True)
class _Publisher:
    entity: Entity
    key: str
    gid: bytes
    publisher: Any
    token: Any
    sequence: int = 0

    def put(self, payload: bytes) -> None:
        self.sequence += 1
        attachment = Attachment(self.sequence, time.time_ns(), self.gid).encode()
        self.publisher.put(payload, attachment=attachment)


class Ros2Face:
    """The ROS 2 node of one daemon. :meth:`start` on the API's session, :meth:`close`.

    ``estop(sender)`` and ``reset(sender)`` are the API's handlers (the sender an (id, sequence
    number) pair that orders one client's e-stops and resets); ``mode()`` the behaviour mode.
    """

    def __init__(
        self,
        daemon: Daemon,
        params: Ros2Params,
        *,
        estop: Callable[[tuple[str, int] | None], Mapping[str, Any]],
        reset: Callable[[tuple[str, int] | None], Mapping[str, Any]],
        mode: Callable[[], str],
        reset_allowed: Callable[[str], bool] | None = None,
        frames: UrdfTransforms | None = None,
        urdf_text: str | None = None,
    ) -> None:
        self.daemon = daemon
        self.params = params
        self._estop = estop
        self._reset = reset
        self._mode = mode
        self._reset_allowed = reset_allowed
        self.frames = frames or UrdfTransforms()
        self.urdf_text = urdf_text if urdf_text is not None else resources.urdf().read_text()
        self.namespace = "/" + check_name(params.namespace, "namespace")
        self.node = params.node
        self._session: Any = None
        self._zid = ""
        self._next_id = 0
        self._node_token: Any = None
        self._publishers: dict[str, _Publisher] = {}
        self._entities: list[Any] = []
        self._tokens: list[Any] = []
        # The control loop's latest sample, and the health's, for the face's thread.
        self._cond = threading.Condition()
        self._joints: tuple[int, Mapping[str, Any], tuple[float, ...] | None] | None = None
        self._health: Mapping[str, Any] | None = None
        self._stop = False
        self._thread: threading.Thread | None = None
        self._positions: dict[str, float] = {}
        self._tf = msgs.TfEncoder()
        #: Counters for state/health's ``ros2``: what was published, received, dropped and why.
        self.counters: dict[str, Any] = {
            "published": 0,
            "publish_errors": 0,
            "cmd_vel": {"accepted": 0, "dropped": {}},
            "services": {"estop": 0, "reset": 0, "refused": 0},
        }

    # ------------------------------------------------------------------ lifecycle

    def _entity(
        self, kind: EntityKind, topic: str = "", ros_type: str = "", qos: Qos | None = None
    ) -> Entity:
        if kind is EntityKind.NODE:
            eid = 0
        else:
            self._next_id += 1
            eid = self._next_id
        return Entity(
            domain=self.params.domain_id,
            zid=self._zid,
            node_id=0,
            entity_id=eid,
            kind=kind,
            namespace=self.namespace,
            node=self.node,
            topic=fully_qualified(self.namespace, self.node, topic) if topic else "",
            ros_type=ros_type,
            type_hash=msgs.type_hash(ros_type) if ros_type else "",
            qos=qos,
        )

    def _declare_publisher(self, topic: str, ros_type: str, qos: Qos) -> _Publisher:
        s = self._session
        entity = self._entity(EntityKind.PUBLISHER, topic, ros_type, qos)
        key = topic_key(self.params.domain_id, entity.topic, ros_type, entity.type_hash)
        if qos is LATCHED:
            import zenoh.ext as zext

            publisher = zext.declare_advanced_publisher(
                s,
                key,
                cache=zext.CacheConfig(max_samples=qos.depth),
                publisher_detection=True,
                sample_miss_detection=zext.MissDetectionConfig(
                    heartbeat=None, sporadic_heartbeat=1.0
                ),
            )
        else:
            publisher = s.declare_publisher(key, congestion_control=zenoh.CongestionControl.DROP)
        token = s.liveliness().declare_token(entity.token())
        pub = _Publisher(entity, key, entity.gid(), publisher, token)
        self._publishers[topic] = pub
        return pub

    def start(self, session: Any) -> Ros2Face:
        """Declare the node, its publishers, subscription and services on ``session``; publish
        the latched topics; start the face's thread."""
        self._session = session
        self._zid = str(session.info.zid())
        node = self._entity(EntityKind.NODE)
        self._node_token = session.liveliness().declare_token(node.token())
        self._declare_publisher("joint_states", msgs.JOINT_STATE, STREAM)
        self._declare_publisher("tf", msgs.TF_MESSAGE, Qos(depth=100))
        self._declare_publisher("tf_static", msgs.TF_MESSAGE, LATCHED)
        self._declare_publisher("robot_description", msgs.STRING, LATCHED)
        self._declare_publisher("diagnostics", msgs.DIAGNOSTIC_ARRAY, STREAM)
        if self.daemon.base is not None:
            self._declare_publisher("odom", msgs.ODOMETRY, STREAM)
            sub = self._entity(EntityKind.SUBSCRIPTION, "cmd_vel", msgs.TWIST, STREAM)
            key = topic_key(self.params.domain_id, sub.topic, msgs.TWIST, sub.type_hash)
            self._entities.append(session.declare_subscriber(key, self._on_cmd_vel))
            self._tokens.append(session.liveliness().declare_token(sub.token()))
        for name, handler in (("~/estop", self._on_estop), ("~/reset", self._on_reset)):
            srv = self._entity(EntityKind.SERVICE, name, msgs.TRIGGER, SERVICE)
            key = topic_key(self.params.domain_id, srv.topic, msgs.TRIGGER, srv.type_hash)
            self._entities.append(session.declare_queryable(key, self._service(key, handler)))
            self._tokens.append(session.liveliness().declare_token(srv.token()))
        self._publishers["robot_description"].put(msgs.string(self.urdf_text))
        stamp = time.time_ns()
        fixed = [t for t in self.frames.transforms({}) if t.joint not in self.frames.movable]
        self._publishers["tf_static"].put(msgs.tf_message(stamp, [_transform(t) for t in fixed]))
        self._thread = threading.Thread(target=self._run, name="ros2-face", daemon=True)
        self._thread.start()
        log.info(
            "ROS 2 node %s/%s up on domain %d",
            self.namespace.rstrip("/"),
            self.node,
            self.params.domain_id,
        )
        return self

    def close(self) -> None:
        """Stop the thread; undeclare every entity and token (the session is the API's)."""
        with self._cond:
            self._stop = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for thing in [
            *self._entities,
            *(p.publisher for p in self._publishers.values()),
            *(p.token for p in self._publishers.values()),
            *self._tokens,
            *([self._node_token] if self._node_token is not None else []),
        ]:
            try:
                thing.undeclare()
            except zenoh.ZError as exc:
                log.debug("ros2 undeclare: %s", exc)
        self._entities.clear()
        self._publishers.clear()
        self._tokens.clear()
        self._node_token = None

    def keys(self) -> dict[str, str]:
        """Each publisher's data key, by topic (for tests and docs)."""
        return {topic: p.key for topic, p in self._publishers.items()}

    # ------------------------------------------------------------------ from the loop

    def offer_joints(self, payload: Mapping[str, Any], odometry: tuple[float, ...] | None) -> None:
        """The control loop's ``state/joints`` payload (and the base's x, y, yaw, v, w): kept
        for the face's thread, replacing one it has not published yet."""
        with self._cond:
            self._joints = (time.time_ns(), payload, odometry)
            self._cond.notify()

    def offer_health(self, payload: Mapping[str, Any]) -> None:
        """The ``state/health`` payload, for ``diagnostics``."""
        with self._cond:
            self._health = payload
            self._cond.notify()

    def health(self) -> dict[str, Any]:
        """state/health's ``ros2``: the node and its counters."""
        return {
            "node": f"{self.namespace.rstrip('/')}/{self.node}",
            "domain_id": self.params.domain_id,
            **self.counters,
            "cmd_vel": {
                "accepted": self.counters["cmd_vel"]["accepted"],
                "dropped": dict(self.counters["cmd_vel"]["dropped"]),
            },
            "services": dict(self.counters["services"]),
        }

    # ------------------------------------------------------------------ the face's thread

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._stop and self._joints is None and self._health is None:
                    self._cond.wait()
                if self._stop:
                    return
                joints, self._joints = self._joints, None
                health, self._health = self._health, None
            try:
                if joints is not None:
                    self._publish_joints(*joints)
                if health is not None:
                    self._publish_health(health)
            except Exception as exc:  # the node must outlive a bad sample or a closing session
                self.counters["publish_errors"] += 1
                if self.counters["publish_errors"] in (1, 1000) or (
                    self.counters["publish_errors"] % 10000 == 0
                ):
                    log.warning("ros2: publishing failed: %s: %s", type(exc).__name__, exc)

    def _publish_joints(
        self, stamp: int, payload: Mapping[str, Any], odometry: tuple[float, ...] | None
    ) -> None:
        joints = payload.get("joints") or {}
        names = list(joints)
        positions = [float(joints[n]["position"]) for n in names]
        velocities = [float(joints[n]["velocity"]) for n in names]
        efforts = [float(joints[n]["effort"]) for n in names]
        pubs = self._publishers
        pubs["joint_states"].put(msgs.joint_state(stamp, names, positions, velocities, efforts))
        for n, p in zip(names, positions, strict=True):
            if math.isfinite(p):
                self._positions[n] = p
        movable = set(self.frames.movable)
        transforms = [
            _transform(t) for t in self.frames.transforms(self._positions) if t.joint in movable
        ]
        if odometry is not None and "odom" in pubs:
            x, y, yaw, v, w = odometry
            pubs["odom"].put(msgs.odometry(stamp, x, y, yaw, v, w))
            transforms.append(
                msgs.Transform(
                    "odom",
                    "base_link",
                    (x, y, 0.0),
                    (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)),
                )
            )
        pubs["tf"].put(self._tf.encode(stamp, transforms))
        self.counters["published"] += 3 if "odom" in pubs and odometry is not None else 2

    def _publish_health(self, health: Mapping[str, Any]) -> None:
        # The same statuses a ROS 2 recording's /diagnostics carries (one function for both).
        statuses = diagnostic_statuses(health, self.node)
        self._publishers["diagnostics"].put(msgs.diagnostic_array(time.time_ns(), statuses))
        self.counters["published"] += 1

    # ------------------------------------------------------------------ cmd_vel

    def _drop(self, reason: str, detail: str) -> None:
        dropped = self.counters["cmd_vel"]["dropped"]
        dropped[reason] = dropped.get(reason, 0) + 1
        total = sum(dropped.values())
        if total == 1 or total % 1000 == 0:  # a flood of garbage must not flood the log
            log.warning("ros2: cmd_vel dropped (%s): %s (%d dropped so far)", reason, detail, total)

    def _on_cmd_vel(self, sample: zenoh.Sample) -> None:
        try:
            linear, _, _, _, _, angular = msgs.twist(sample.payload.to_bytes())
        except ValueError as exc:
            self._drop("malformed", str(exc))
            return
        b = self.daemon.base
        if b is None:  # not subscribed without a base; a sample in flight at close
            return
        garbage = self.params.cmd_vel_garbage
        if abs(linear) > garbage * b.max_linear or abs(angular) > garbage * b.max_angular:
            self._drop(
                "out_of_range",
                f"linear.x {linear:g} m/s, angular.z {angular:g} rad/s: beyond {garbage:g}× "
                f"the base's limits ({b.max_linear:g} m/s, {b.max_angular:g} rad/s)",
            )
            return
        state = self.daemon.state.value
        if state in ("estopped", "stopping", "stopped", "failed"):
            self._drop("stopped", f"the robot is {state}")
            return
        if self._mode() != "manual":
            self._drop("not_manual", f"cmd_vel drives the base in manual mode, not {self._mode()}")
            return
        why = self.daemon.stopped_part_of(b.wheels)
        if why:
            self._drop("part_stopped", why)
            return
        try:
            self.daemon.submit(SetTwist(linear, angular, self.params.cmd_vel_timeout_s))
        except Exception as exc:  # the command queue full: the next message tries again
            self._drop("busy", f"{type(exc).__name__}")
            return
        self.counters["cmd_vel"]["accepted"] += 1

    # ------------------------------------------------------------------ services

    def _service(
        self,
        key: str,
        handler: Callable[[tuple[str, int] | None, str | None], tuple[bool, str]],
    ) -> Callable[[zenoh.Query], None]:
        name = key.split("/")[-3]

        def on_query(query: zenoh.Query) -> None:
            with query:
                # Only a query on this exact key acts: a graph browser's wildcard get must
                # never reset a robot (the API's rule for hubot/<id>/cmd/*).
                if str(query.key_expr) != key:
                    self.counters["services"]["refused"] += 1
                    query.reply_err(
                        f"{name}: a query on {query.key_expr} is not addressed to this service; "
                        "nothing changed".encode()
                    )
                    return
                request = Attachment(0, 0, bytes(16))
                raw_attachment = query.attachment
                if raw_attachment is not None:
                    # A client that is not rmw_zenoh's is answered, only not put in order.
                    with contextlib.suppress(ValueError):
                        request = Attachment.decode(raw_attachment.to_bytes())
                sender = None
                if raw_attachment is not None and request.sequence > 0:
                    sender = (request.gid.hex(), request.sequence)
                payload = query.payload.to_bytes() if query.payload is not None else b""
                not_trigger: str | None = None
                try:
                    msgs.trigger_request(payload)
                except ValueError as exc:
                    not_trigger = str(exc)
                try:
                    success, message = handler(sender, not_trigger)
                except Exception as exc:
                    log.exception("ros2 %s: %s", name, exc)
                    query.reply_err(f"{name}: internal error ({type(exc).__name__})".encode())
                    return
                if not_trigger is not None:  # an error reply, never silence
                    query.reply_err(
                        f"{name}: {not_trigger}: expected a std_srvs/srv/Trigger request; "
                        f"{message}".encode()
                    )
                    return
                reply = Attachment(request.sequence, time.time_ns(), request.gid).encode()
                query.reply(key, msgs.trigger_response(success, message), attachment=reply)

        return on_query

    def _on_estop(
        self, sender: tuple[str, int] | None, not_trigger: str | None
    ) -> tuple[bool, str]:
        # Applied whatever the payload: an e-stop is wanted from whatever can send one (a
        # payload that is not a Trigger request still gets its error reply, after the stop).
        self.counters["services"]["estop"] += 1
        reply = self._estop(sender)
        if reply.get("applied"):
            return True, f"e-stop applied within {reply.get('periods')} control periods"
        return True, "e-stop requested; the control loop has not confirmed it yet"

    def _on_reset(
        self, sender: tuple[str, int] | None, not_trigger: str | None
    ) -> tuple[bool, str]:
        if not_trigger is not None:
            self.counters["services"]["refused"] += 1
            return False, "nothing changed"
        allowed = self._reset_allowed
        if allowed is not None and not allowed(sender[0] if sender else "unordered"):
            self.counters["services"]["refused"] += 1
            return False, "rate limit: retry later; nothing changed"
        self.counters["services"]["reset"] += 1
        try:
            self._reset(sender)
        except ValueError as exc:
            return False, str(exc)
        return True, "reset requested: the e-stop is left and faults are cleared"


def _transform(t: Any) -> msgs.Transform:
    return msgs.Transform(t.parent, t.child, t.translation, t.rotation)
