"""The live view: a Foxglove WebSocket server fed by the recorder, so Foxglove shows a running
session as it happens (the ``live`` extra, ``pip install 'hubotd[live]'``).

:class:`LiveView` is an :class:`~hubotd.recording.recorder.Output`: the recorder's writer thread
hands it every message it writes to the MCAP file, and it forwards each one, unchanged, to the
connected Foxglove clients. Each topic becomes a channel on its first message, with the JSON
schema the MCAP file carries (``message_encoding="json"``, the same schema names, from
:mod:`hubotd.recording.channels`), and each message keeps its ``log_time``. It also works with
``Recorder(settings, outputs=[view], files=False)``: a live view without files.

The robot in the 3-D panel:

- ``/tf``: on each ``state/joints`` message, every URDF joint's parent→child transform (the
  joint's origin composed with its rotation about its axis by the joint's position; a fixed
  joint's origin alone) as one ``foxglove.FrameTransforms`` message, stamped with the message's
  log time. Computed at most at 50 Hz so the writer is never slowed: see :class:`LiveView`.
- ``/robot_description``: the URDF, served as a read-only *parameter* through the server's
  Parameters capability. This is what ROS tools and Foxglove's 3-D panel already look for: the
  panel lists a ``/robot_description`` parameter on its own (hidden until switched on), and a
  URDF custom layer with source "Parameter" (what ``docs/foxglove-layout.json`` sets up) loads
  it. A parameter is pulled by the client whenever it asks (the WebSocket player of Foxglove
  Studio and Lichtblick asks for all parameters on connecting, then every 15 s), so a client
  that connects late still gets the model; a topic would need a latched message, which the
  Foxglove WebSocket protocol does not have. Hubot's URDF has primitive shapes only (no
  meshes), so no asset server is needed.

Network rule: the server binds 127.0.0.1 unless told otherwise, and a host that is not a
loopback address is refused unless ``allow_remote=True`` is passed (reach it from a laptop over
an SSH tunnel: ``ssh -L 8765:127.0.0.1:8765 robot``).

Foxglove SDK 0.30 speaks the WebSocket subprotocol ``foxglove.sdk.v1`` only (the messages of
the older ``foxglove.websocket.v1``, under a new name): the current Foxglove app, which the SDK
is made for, connects; a client that offers only the old name (Foxglove Studio 1.x, Lichtblick
before its PR 819 of December 2025) is refused at the handshake with HTTP 400.
"""

from __future__ import annotations

import ipaddress
import json
import logging
import math
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hubotd.planning.kinematics import URDF_PATH, UrdfJoint, parse_joints
from hubotd.recording.channels import schema_bytes

if TYPE_CHECKING:
    import foxglove
    from foxglove.channels import FrameTransformsChannel
    from foxglove.websocket import WebSocketServer

log = logging.getLogger(__name__)

#: What to install when the foxglove-sdk package is missing.
INSTALL_HINT = "pip install 'hubotd[live]'"
#: The topic of the joints' transforms (what Foxglove's 3-D panel reads frames from).
TF_TOPIC = "/tf"
#: The parameter holding the URDF text (the ROS name the 3-D panel looks for).
ROBOT_DESCRIPTION = "/robot_description"
#: The topic whose messages drive the transforms.
JOINTS_TOPIC = "state/joints"

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w (Foxglove's order)


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only: ``localhost``, 127.0.0.0/8 or ::1."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:  # a host name other than localhost could resolve to anything
        return False


# ---------------------------------------------------------------------------------------- URDF


def _quat_from_matrix(m: Any) -> Quat:
    """The unit quaternion of a 3×3 rotation matrix (Shepperd's method: stable for any angle)."""
    m00, m01, m02 = float(m[0][0]), float(m[0][1]), float(m[0][2])
    m10, m11, m12 = float(m[1][0]), float(m[1][1]), float(m[1][2])
    m20, m21, m22 = float(m[2][0]), float(m[2][1]), float(m[2][2])
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def _quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a·b (apply b, then a), both (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@dataclass(frozen=True, slots=True)
class JointTransform:
    """One joint's parent link → child link transform, as Foxglove wants it."""

    joint: str
    parent: str
    child: str
    translation: Vec3
    rotation: Quat  # x, y, z, w


@dataclass(frozen=True, slots=True)
class _Joint:
    # Everything a message needs, computed once from the URDF: the hot path is a few products.
    name: str
    kind: str
    parent: str
    child: str
    translation: Vec3  # of the joint's origin, in the parent link frame
    rotation: Quat  # of the joint's origin
    axis: Vec3  # unit, in the joint frame
    axis_in_parent: Vec3  # the axis rotated into the parent frame (a prismatic joint's travel)


def _prepare(j: UrdfJoint) -> _Joint:
    r = j.origin[:3, :3]
    axis = (float(j.axis[0]), float(j.axis[1]), float(j.axis[2]))
    moved = r @ j.axis
    return _Joint(
        name=j.name,
        kind=j.kind,
        parent=j.parent,
        child=j.child,
        translation=(float(j.origin[0, 3]), float(j.origin[1, 3]), float(j.origin[2, 3])),
        rotation=_quat_from_matrix(r),
        axis=axis,
        axis_in_parent=(float(moved[0]), float(moved[1]), float(moved[2])),
    )


class UrdfTransforms:
    """Every joint of a URDF and its transform for given joint positions (parsed once, with
    :func:`hubotd.planning.kinematics.parse_joints`, the project's one URDF parser)."""

    def __init__(self, path: Path = URDF_PATH) -> None:
        self.path = Path(path)
        self._joints = [_prepare(j) for j in parse_joints(self.path).values()]
        #: The joints whose transform depends on a position.
        self.movable = [j.name for j in self._joints if j.kind != "fixed"]

    def transforms(self, positions: Mapping[str, float]) -> list[JointTransform]:
        """Each joint's transform; a movable joint absent from ``positions`` is at 0 (where the
        URDF draws it). Revolute and continuous joints turn about their axis (rad), prismatic
        ones slide along it (m); fixed, floating and planar joints keep their origin."""
        out = []
        for j in self._joints:
            t, r = j.translation, j.rotation
            if j.kind in ("revolute", "continuous"):
                half = 0.5 * positions.get(j.name, 0.0)
                s = math.sin(half)
                ax, ay, az = j.axis
                r = _quat_mul(r, (ax * s, ay * s, az * s, math.cos(half)))
            elif j.kind == "prismatic":
                d = positions.get(j.name, 0.0)
                px, py, pz = j.axis_in_parent
                t = (t[0] + px * d, t[1] + py * d, t[2] + pz * d)
            out.append(JointTransform(j.name, j.parent, j.child, t, r))
        return out


# ---------------------------------------------------------------------------------------- view


class LiveView:
    """A Foxglove WebSocket server fed by the recorder's writer thread (an ``Output``).

    ``LiveView(host, port, urdf_path)``, then :meth:`start`; hand it to
    ``Recorder(settings, outputs=[view])``, whose ``close()`` closes it (so does
    :meth:`close`). ``port=0`` takes a free port; :attr:`port` is the real one once started.

    The transforms are computed at most ``1 / tf_period_s`` times a second (50 Hz) on average:
    each computation is due ``tf_period_s`` after the previous one was due, and never comes
    sooner than half a period after the last one (so a stream's first two, or the first two
    after a pause, may be 10 ms apart: at most one more than 50 in any second). A plain "skip
    anything closer than 20 ms" would halve a 50 Hz ``state/joints`` stream, whose stamps come
    about 20 ms apart with a little jitter either way; this keeps every message of such a stream
    and still caps a faster one at 50 Hz. The rule runs on the messages' log times, not on the
    clock the writer reads them at.

    A failure here (a client gone mid-send, a malformed message) is logged and counted in
    :attr:`errors`, never raised: the writer thread stops the whole recording, files included,
    on an exception from any output, and the live view is the optional one.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8765,
        urdf_path: str | Path | None = None,
        *,
        allow_remote: bool = False,
        name: str = "hubotd",
        tf_period_s: float = 0.02,
    ) -> None:
        if not allow_remote and not is_loopback(host):
            raise ValueError(
                f"live view: host {host!r} is not a loopback address; servers bind 127.0.0.1 "
                "only (the network rule). Use an SSH tunnel, or pass allow_remote=True."
            )
        if not 0 <= port <= 65535:
            raise ValueError(f"live view: port {port} is not in 0..65535")
        if not tf_period_s > 0:
            raise ValueError(f"live view: tf_period_s {tf_period_s!r} must be > 0")
        self.host = host
        self.port = port
        self.name = name
        self.urdf_path = Path(urdf_path) if urdf_path is not None else URDF_PATH
        # Parsed now, so a bad URDF is an error at construction, not on the writer thread.
        self.urdf = self.urdf_path.read_text(encoding="utf-8")
        self.kinematics = UrdfTransforms(self.urdf_path)
        self.tf_period_ns = round(tf_period_s * 1e9)
        #: Messages forwarded, /tf messages sent, messages dropped (not started / closed),
        #: failures swallowed (see the class docstring).
        self.forwarded = 0
        self.transforms_sent = 0
        self.dropped = 0
        self.errors = 0
        self._lock = threading.Lock()
        self._server: WebSocketServer | None = None
        self._context: foxglove.Context | None = None
        self._channels: dict[str, foxglove.Channel] = {}
        self._tf: FrameTransformsChannel | None = None
        self._positions: dict[str, float] = {}
        self._tf_due_ns: int | None = None
        self._tf_last_ns: int | None = None

    # ------------------------------------------------------------------ lifecycle

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def url(self) -> str:
        """Where a Foxglove client connects (Open connection → Foxglove WebSocket)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def start(self) -> LiveView:
        """Start the server; returns ``self``. Raises RuntimeError without the foxglove-sdk
        package (the ``live`` extra)."""
        try:
            import foxglove
            from foxglove.channels import FrameTransformsChannel
            from foxglove.websocket import Capability, ServerListener
        except ImportError as exc:
            raise RuntimeError(
                "the live view needs the foxglove-sdk package, which is not installed: "
                f"{INSTALL_HINT}"
            ) from exc

        with self._lock:
            if self._server is not None:
                return self
            description = self.urdf

            class _Listener(ServerListener):
                # The URDF as a read-only parameter: every get answers it, a set changes nothing.
                def _values(self, names: list[str]) -> list[foxglove.Parameter]:
                    if names and ROBOT_DESCRIPTION not in names:
                        return []
                    return [foxglove.Parameter(ROBOT_DESCRIPTION, value=description)]

                def on_get_parameters(
                    self, client: Any, param_names: list[str], request_id: str | None = None
                ) -> list[foxglove.Parameter]:
                    return self._values(param_names)

                def on_set_parameters(
                    self,
                    client: Any,
                    parameters: list[foxglove.Parameter],
                    request_id: str | None = None,
                ) -> list[foxglove.Parameter]:
                    return self._values([p.name for p in parameters])

            # A context of our own: these channels reach this server only, not whatever else in
            # the process logs to the SDK's global context (and two views do not mix).
            context = foxglove.Context()
            # Network rule: bind 127.0.0.1 only (self.host was checked to be loopback in
            # __init__ unless allow_remote=True was given explicitly).
            server = foxglove.start_server(
                name=self.name,
                host=self.host,
                port=self.port,
                capabilities=[Capability.Parameters],
                server_listener=_Listener(),
                context=context,
            )
            self._context = context
            self._server = server
            self.port = server.port
            self._tf = FrameTransformsChannel(TF_TOPIC, context=context)
            self._tf_due_ns = self._tf_last_ns = None
            log.info("live view: Foxglove WebSocket server on %s", self.url)
            return self

    def close(self) -> None:
        """Stop the server. Safe to call twice, and from another thread than the writer."""
        with self._lock:
            server, self._server = self._server, None
            channels: list[foxglove.Channel | FrameTransformsChannel] = [*self._channels.values()]
            if self._tf is not None:
                channels.append(self._tf)
            self._channels.clear()
            self._tf = None
            self._context = None
        for channel in channels:
            try:
                channel.close()
            except Exception as exc:  # stopping anyway
                log.debug("live view: closing a channel: %s", exc)
        if server is not None:
            server.stop()
            log.info("live view: stopped")

    # ------------------------------------------------------------------ Output

    def write(self, topic: str, log_time_ns: int, data: bytes, schema: tuple[str, Any]) -> None:
        """One message from the writer thread: forward it; on ``state/joints``, the /tf."""
        with self._lock:
            if self._server is None:
                self.dropped += 1
                return
            try:
                channel = self._channels.get(topic)
                if channel is None:
                    channel = self._advertise(topic, schema)
                channel.log(data, log_time=log_time_ns)
                self.forwarded += 1
                if topic == JOINTS_TOPIC and self._tf_is_due(log_time_ns):
                    self._send_transforms(log_time_ns, data)
            except Exception as exc:
                self._failed(topic, exc)

    def tick(self, now_ns: int) -> None:
        """Nothing here is time-based: every message is forwarded as it comes."""

    # ------------------------------------------------------------------ internals

    def _advertise(self, topic: str, schema: tuple[str, Any]) -> foxglove.Channel:
        import foxglove

        name, body = schema
        # The same schema record as the MCAP file's (name, JSON Schema with the dialect).
        channel = foxglove.Channel(
            topic,
            schema=foxglove.Schema(name=name, encoding="jsonschema", data=schema_bytes(body)),
            message_encoding="json",
            context=self._context,
        )
        self._channels[topic] = channel
        return channel

    def _tf_is_due(self, t_ns: int) -> bool:
        due, last, period = self._tf_due_ns, self._tf_last_ns, self.tf_period_ns
        if due is not None and last is not None:
            if t_ns < due or t_ns - last < period // 2:
                return False
            # Next due one period after this one was due; after a gap, from now (no burst).
            self._tf_due_ns = due + period if t_ns - due < period else t_ns + period // 2
        else:
            self._tf_due_ns = t_ns + period // 2
        self._tf_last_ns = t_ns
        return True

    def _send_transforms(self, t_ns: int, data: bytes) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp
        from foxglove.messages import Vector3 as FVector3

        joints = json.loads(data).get("joints") or {}
        for name in self.kinematics.movable:
            state = joints.get(name)
            position = state.get("position") if isinstance(state, dict) else None
            # A joint not reported (its bus not configured) or not a number keeps its last
            # position: the model holds still rather than snapping to zero.
            if isinstance(position, int | float) and math.isfinite(position):
                self._positions[name] = float(position)
        stamp = Timestamp(t_ns // 1_000_000_000, t_ns % 1_000_000_000)
        message = FrameTransforms(
            transforms=[
                FrameTransform(
                    timestamp=stamp,
                    parent_frame_id=tf.parent,
                    child_frame_id=tf.child,
                    translation=FVector3(
                        x=tf.translation[0], y=tf.translation[1], z=tf.translation[2]
                    ),
                    rotation=Quaternion(
                        x=tf.rotation[0], y=tf.rotation[1], z=tf.rotation[2], w=tf.rotation[3]
                    ),
                )
                for tf in self.kinematics.transforms(self._positions)
            ]
        )
        assert self._tf is not None
        self._tf.log(message, log_time=t_ns)
        self.transforms_sent += 1

    def _failed(self, topic: str, exc: Exception) -> None:
        self.errors += 1
        # The first, then one in a thousand: a bad stream must not flood the daemon's log.
        if self.errors == 1 or self.errors % 1000 == 0:
            log.warning(
                "live view: %s: %s: %s (%d failures so far; the recording goes on)",
                topic,
                type(exc).__name__,
                exc,
                self.errors,
            )
