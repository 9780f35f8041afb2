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
  log time. Computed at most at 50 Hz so the writer is never slowed, by the same code as a
  recording's ``/tf`` (:class:`hubotd.recording.transforms.JointFrames`); sent here in the
  SDK's protobuf encoding, where the file has it in JSON.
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
import logging
import threading
from pathlib import Path
from typing import TYPE_CHECKING, Any

from hubotd.planning.frames import UrdfTransforms
from hubotd.planning.kinematics import URDF_PATH
from hubotd.recording.channels import JOINTS_TOPIC, ROBOT_DESCRIPTION, TF_TOPIC, schema_bytes
from hubotd.recording.transforms import JointFrames

if TYPE_CHECKING:
    import foxglove
    from foxglove.channels import FrameTransformsChannel
    from foxglove.websocket import WebSocketServer

log = logging.getLogger(__name__)

#: What to install when the foxglove-sdk package is missing.
INSTALL_HINT = "pip install 'hubotd[live]'"


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only: ``localhost``, 127.0.0.0/8 or ::1."""
    if host.strip().lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:  # a host name other than localhost could resolve to anything
        return False


# ---------------------------------------------------------------------------------------- view


class LiveView:
    """A Foxglove WebSocket server fed by the recorder's writer thread (an ``Output``).

    ``LiveView(host, port, urdf_path)``, then :meth:`start`; hand it to
    ``Recorder(settings, outputs=[view])``, whose ``close()`` closes it (so does
    :meth:`close`). ``port=0`` takes a free port; :attr:`port` is the real one once started.

    The transforms are computed at most ``1 / tf_period_s`` times a second (50 Hz) on average,
    by :meth:`hubotd.recording.transforms.JointFrames.due`'s rule on the messages' log times
    (every message of a 50 Hz stream with its jitter; a faster one capped at 50 Hz).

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
        self.tf_period_ns = round(tf_period_s * 1e9)
        #: The joints' positions, their transforms and the 50 Hz rule (shared with the files).
        self.frames = JointFrames(UrdfTransforms(self.urdf_path), period_ns=self.tf_period_ns)
        self.kinematics = self.frames.kinematics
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
            self.frames.restart()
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
                if topic == JOINTS_TOPIC and self.frames.due(log_time_ns):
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

    def _send_transforms(self, t_ns: int, data: bytes) -> None:
        from foxglove.messages import FrameTransform, FrameTransforms, Quaternion, Timestamp
        from foxglove.messages import Vector3 as FVector3

        transforms = self.frames.from_message(data)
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
                for tf in transforms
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
