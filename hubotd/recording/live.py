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

Network rule: the view's port binds 127.0.0.1 unless told otherwise, and a host that is not a
loopback address is refused unless ``allow_remote=True`` is passed (reach it from a laptop over
an SSH tunnel: ``ssh -L 8765:127.0.0.1:8765 robot``); the SDK's own port (below) is on
127.0.0.1 whatever the host.

Both names of the protocol. Foxglove SDK 0.30 speaks the WebSocket subprotocol
``foxglove.sdk.v1`` only (the messages of the older ``foxglove.websocket.v1``, under a new name)
and refuses at the handshake, with HTTP 400, a client that offers only the old name: Foxglove
Studio 1.x, and Lichtblick until it learnt the new name in December 2025. So the SDK's server
listens on a free port of its own on 127.0.0.1, and the view's port is served by a
:class:`Relay` on its own thread (asyncio): it answers each client's handshake with either name
(the new one when a client offers both; HTTP 400 for a client offering neither, as before),
opens its own connection to the SDK's server with the new name, and then passes the bytes both
ways as they are. Both connections carry the same frames (a client's masked, a server's not,
no extension on either), so the relay parses none of them: text and binary messages, pings and
the close handshake are the client's and the server's own. The SDK's handshake only checks that
its name is offered and keeps nothing of it, so the server never needs to know which name a
client chose. What the relay costs: one more loopback hop; 1 to 2 % of a core more per client
at 1000 messages a second (measured in one process with its client: 6.2 to 7.7 % of a core,
against 5.1 to 6.0 % straight to the SDK; re-framing each message through websockets' asyncio
connections instead cost 12 to 13 %); and every client appears to the SDK as a connection
from 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import logging
import threading
from http import HTTPStatus
from pathlib import Path
from typing import TYPE_CHECKING, Any

from websockets.client import ClientProtocol
from websockets.http11 import Request
from websockets.protocol import State
from websockets.server import ServerProtocol
from websockets.typing import Subprotocol
from websockets.uri import parse_uri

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


# --------------------------------------------------------------------------------------- relay

#: The Foxglove WebSocket protocol's subprotocol names, the relay's preference first: the SDK's
#: own, then the older name of the same messages (Foxglove Studio 1.x, older Lichtblick). The
#: SDK's server is always asked for its own name.
SDK_SUBPROTOCOL = "foxglove.sdk.v1"
LEGACY_SUBPROTOCOL = "foxglove.websocket.v1"
SUBPROTOCOLS = (SDK_SUBPROTOCOL, LEGACY_SUBPROTOCOL)

#: How long a client may take to send its handshake, and the SDK's server to answer one.
OPEN_TIMEOUT_S = 5.0
#: How long the relay's connections may take to end once the relay closes (the SDK's close
#: frame travelling through), before they are cut.
CLOSE_TIMEOUT_S = 2.0
#: The most one read moves from one side to the other.
CHUNK_BYTES = 1 << 16
#: The end of an HTTP head, which the handshakes are read up to (the stream's limit, 64 KiB,
#: bounds a head).
_HEAD_END = b"\r\n\r\n"


async def _copy(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Every byte of ``reader`` to ``writer`` until the reader's end, which is passed on as the
    writer's end. ``drain`` waits while the writer's side reads slowly, so the reader is read no
    faster than that (and the SDK's own per-client queue drops, as without the relay)."""
    try:
        while data := await reader.read(CHUNK_BYTES):
            writer.write(data)
            await writer.drain()
    except (ConnectionError, OSError):
        pass  # either side gone: the connection ends below
    finally:
        with contextlib.suppress(ConnectionError, OSError, RuntimeError):
            if writer.can_write_eof():
                writer.write_eof()


class Relay:
    """The live view's public port: it accepts either name of the Foxglove protocol and pipes
    each client to the SDK's server, which speaks the new name only.

    Each client's handshake is checked and answered with websockets' own handshake code (its
    sans-I/O :class:`~websockets.server.ServerProtocol`, offering ``foxglove.sdk.v1`` first and
    ``foxglove.websocket.v1``, no extension; a client offering neither name is refused with
    HTTP 400, as the SDK refuses it). Before the answer the relay opens its own connection to
    the SDK's server with ``foxglove.sdk.v1`` (:class:`~websockets.client.ClientProtocol`);
    if that fails, the client gets HTTP 502. Then the bytes go both ways as they are: the
    frames of the two connections are the same frames (a client's masked, the server's not, no
    extension on either side), so nothing is parsed or re-framed, and the pings, the close
    handshake and its code are the client's and the server's own, end to end. Either side's
    end of stream is passed on to the other.

    The SDK's handshake only checks that its name is offered and keeps nothing of it
    (``rust/foxglove/src/websocket/handshake.rs``), so the server never needs to know which
    name the client chose.

    It runs an asyncio loop on its own thread (``live-relay``): nothing here is called from the
    recorder's writer thread, and a failure here (the SDK's server unreachable, a client gone
    mid-handshake) is logged and counted in :attr:`errors`, ending that client only.
    """

    def __init__(self, host: str, port: int, upstream_port: int) -> None:
        self.host = host
        #: The public port (the real one once started, when 0 was asked for).
        self.port = port
        #: Where the SDK's server listens; always this machine (the network rule).
        self.upstream_host = "127.0.0.1"
        self.upstream_port = upstream_port
        #: Clients connected now; handshakes completed since the start; failures swallowed.
        self.clients = 0
        self.accepted = 0
        self.errors = 0
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._handlers: set[asyncio.Task[None]] = set()
        self._ready = threading.Event()
        self._failure: BaseException | None = None

    def start(self, timeout: float = 10.0) -> int:
        """Bind the public port and serve on the relay's thread; returns the port. Raises what
        binding raised (OSError: the port is taken)."""
        self._thread = threading.Thread(target=self._run, name="live-relay", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            self.close()
            raise RuntimeError(f"live view: the relay did not start within {timeout} s")
        if self._failure is not None:
            self._thread.join(timeout)
            self._thread = None
            raise self._failure
        return self.port

    def close(self) -> None:
        """Stop listening, give the connections :data:`CLOSE_TIMEOUT_S` to end, cut the rest,
        and stop the thread. Safe to call twice."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None:
            # The loop is gone already when its thread ended on its own.
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(stop.set)
        thread.join(CLOSE_TIMEOUT_S + 1.0)
        if thread.is_alive():
            log.warning("live view: the relay's thread did not stop in time; left to the exit")

    def _run(self) -> None:
        """The relay's thread: its own event loop until :meth:`close`."""
        try:
            asyncio.run(self._serve())
        except BaseException as exc:  # never past this thread: the recording goes on
            if self._ready.is_set():
                self.errors += 1
                log.error("live view: the relay stopped: %s: %s", type(exc).__name__, exc)
            else:
                self._failure = exc
        finally:
            self._ready.set()

    async def _serve(self) -> None:
        """Listen until told to stop; then let the connections end, cutting the late ones."""
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        server = await asyncio.start_server(self._accept, self.host, self.port)
        try:
            self.port = server.sockets[0].getsockname()[1]
            self._ready.set()
            await self._stop.wait()
        finally:
            server.close()
            handlers = set(self._handlers)
            if handlers:
                _, late = await asyncio.wait(handlers, timeout=CLOSE_TIMEOUT_S)
                for task in late:
                    task.cancel()
                await asyncio.gather(*late, return_exceptions=True)
            await server.wait_closed()

    async def _accept(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """A client's TCP connection, from accepted to closed, whatever happens on it."""
        task = asyncio.current_task()
        assert task is not None
        self._handlers.add(task)
        try:
            await self._handle(reader, writer)
        except Exception as exc:  # one client's failure ends that client only
            self._failed("a client", exc)
        finally:
            self._handlers.discard(task)
            writer.close()

    async def _handle(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """One client: its handshake, its own connection to the SDK's server, then the bytes
        both ways until either end is done."""
        try:
            async with asyncio.timeout(OPEN_TIMEOUT_S):
                head = await reader.readuntil(_HEAD_END)
        except (asyncio.IncompleteReadError, asyncio.LimitOverrunError, TimeoutError):
            return  # not a WebSocket client: nothing to answer
        handshake = ServerProtocol(subprotocols=[Subprotocol(name) for name in SUBPROTOCOLS])
        handshake.receive_data(head)
        requests = [e for e in handshake.events_received() if isinstance(e, Request)]
        if not requests:  # not an HTTP request: websockets says so in its answer, if any
            await self._send(writer, handshake)
            return
        (request,) = requests
        # websockets answers what is wrong (426 for a plain HTTP request, 400 for a client
        # offering neither name); a websockets that lets a client without a name through is
        # answered the same here.
        response = handshake.accept(request)
        if (
            response.status_code == HTTPStatus.SWITCHING_PROTOCOLS
            and handshake.subprotocol not in SUBPROTOCOLS
        ):
            response = handshake.reject(
                HTTPStatus.BAD_REQUEST,
                f"expected the WebSocket subprotocol {SDK_SUBPROTOCOL} or {LEGACY_SUBPROTOCOL}\n",
            )
        up: tuple[asyncio.StreamReader, asyncio.StreamWriter] | None = None
        if response.status_code == HTTPStatus.SWITCHING_PROTOCOLS:
            try:
                up = await self._connect_upstream()
            except Exception as exc:
                self._failed("connecting to the SDK's server", exc)
                response = handshake.reject(
                    HTTPStatus.BAD_GATEWAY, "the live view's server is not reachable\n"
                )
        if up is None:
            handshake.send_response(response)
            await self._send(writer, handshake)
            return
        up_reader, up_writer = up
        try:
            handshake.send_response(response)
            await self._send(writer, handshake)
            self.accepted += 1
            await self._pipe(reader, writer, up_reader, up_writer)
        finally:
            up_writer.close()

    async def _pipe(
        self,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
        up_reader: asyncio.StreamReader,
        up_writer: asyncio.StreamWriter,
    ) -> None:
        """The bytes both ways, until one side ends and the other has passed its last on."""
        self.clients += 1
        copies = {
            asyncio.create_task(_copy(reader, up_writer)),
            asyncio.create_task(_copy(up_reader, writer)),
        }
        try:
            _, rest = await asyncio.wait(copies, return_when=asyncio.FIRST_COMPLETED)
            # One side's end is the connection's end: the other has the time of a closing
            # handshake to pass its last bytes (the close frame's answer) on, then is cut.
            if rest:
                await asyncio.wait(rest, timeout=CLOSE_TIMEOUT_S)
        finally:
            self.clients -= 1
            for task in copies:
                task.cancel()
            await asyncio.gather(*copies, return_exceptions=True)

    async def _connect_upstream(self) -> tuple[asyncio.StreamReader, asyncio.StreamWriter]:
        """A connection to the SDK's server, its handshake done with ``foxglove.sdk.v1``; what
        the server sent after its answer (its serverInfo) is still in the reader."""
        async with asyncio.timeout(OPEN_TIMEOUT_S):
            # Plain asyncio to 127.0.0.1: no proxy from the environment is ever involved.
            reader, writer = await asyncio.open_connection(self.upstream_host, self.upstream_port)
            try:
                handshake = ClientProtocol(
                    parse_uri(f"ws://{self.upstream_host}:{self.upstream_port}/"),
                    subprotocols=[Subprotocol(SDK_SUBPROTOCOL)],
                )
                handshake.send_request(handshake.connect())
                await self._send(writer, handshake)
                handshake.receive_data(await reader.readuntil(_HEAD_END))
                handshake.events_received()
                if handshake.state is not State.OPEN:
                    raise handshake.handshake_exc or ConnectionError(
                        "the SDK's server did not switch protocols"
                    )
            except BaseException:
                writer.close()
                raise
        return reader, writer

    @staticmethod
    async def _send(
        writer: asyncio.StreamWriter, handshake: ServerProtocol | ClientProtocol
    ) -> None:
        """What a handshake has to send (an empty chunk is its end of stream: the caller
        closes)."""
        for data in handshake.data_to_send():
            if data:
                writer.write(data)
        await writer.drain()

    def _failed(self, what: str, exc: Exception) -> None:
        """Count and log a failure that ends one client."""
        self.errors += 1
        # The first, then one in a hundred: a client retrying against a dead server must not
        # flood the daemon's log.
        if self.errors == 1 or self.errors % 100 == 0:
            log.warning(
                "live view: %s: %s: %s (%d relay failures so far; the recording goes on)",
                what,
                type(exc).__name__,
                exc,
                self.errors,
            )


# ---------------------------------------------------------------------------------------- view


class LiveView:
    """A Foxglove WebSocket server fed by the recorder's writer thread (an ``Output``).

    ``LiveView(host, port, urdf_path)``, then :meth:`start`; hand it to
    ``Recorder(settings, outputs=[view])``, whose ``close()`` closes it (so does
    :meth:`close`). ``port=0`` takes a free port; :attr:`port` is the real one once started:
    the :class:`Relay`'s, where clients connect with either name of the protocol
    (:attr:`upstream_port` is the SDK's server's own, on 127.0.0.1).

    The transforms are computed at most ``1 / tf_period_s`` times a second (50 Hz) on average,
    by :meth:`hubotd.recording.transforms.JointFrames.due`'s rule on the messages' log times
    (every message of a 50 Hz stream with its jitter; a faster one capped at 50 Hz).

    A failure here (a client gone mid-send, a malformed message) is logged and counted in
    :attr:`errors`, never raised: the writer thread stops the whole recording, files included,
    on an exception from any output, and the live view is the optional one. The relay's own
    failures are on its thread, counted in :attr:`relay_errors`; the writer never waits on it.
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
        #: The public port's relay to the SDK's server (None until started).
        self.relay: Relay | None = None
        #: The SDK's server's port on 127.0.0.1 (0 until started).
        self.upstream_port = 0

    # ------------------------------------------------------------------ lifecycle

    @property
    def running(self) -> bool:
        """Whether the server is up (between :meth:`start` and :meth:`close`)."""
        return self._server is not None

    @property
    def clients(self) -> int:
        """Foxglove clients connected through the relay now."""
        relay = self.relay
        return relay.clients if relay is not None else 0

    @property
    def relay_errors(self) -> int:
        """Failures of the relay swallowed (an unreachable SDK server, a pipe's slip)."""
        relay = self.relay
        return relay.errors if relay is not None else 0

    @property
    def url(self) -> str:
        """Where a Foxglove client connects (Open connection → Foxglove WebSocket)."""
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"ws://{host}:{self.port}"

    def start(self) -> LiveView:
        """Start the SDK's server and the relay in front of it; returns ``self``. Raises
        RuntimeError without the foxglove-sdk package (the ``live`` extra), OSError when the
        port is taken."""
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
            # Network rule: the SDK's server binds 127.0.0.1 on a free port, whatever the view's
            # host; clients reach it through the relay only.
            server = foxglove.start_server(
                name=self.name,
                host="127.0.0.1",
                port=0,
                capabilities=[Capability.Parameters],
                server_listener=_Listener(),
                context=context,
            )
            # The public port (self.host was checked to be loopback in __init__ unless
            # allow_remote=True was given explicitly).
            relay = Relay(self.host, self.port, server.port)
            try:
                self.port = relay.start()
            except BaseException:
                server.stop()
                raise
            self._context = context
            self._server = server
            self.relay = relay
            self.upstream_port = server.port
            self._tf = FrameTransformsChannel(TF_TOPIC, context=context)
            self.frames.restart()
            log.info(
                "live view: Foxglove WebSocket server on %s (%s or %s; the SDK's on port %d)",
                self.url,
                SDK_SUBPROTOCOL,
                LEGACY_SUBPROTOCOL,
                server.port,
            )
            return self

    def close(self) -> None:
        """Stop the SDK's server (it closes its clients' connections with a close frame, which
        the relay passes on), then the relay. Safe to call twice, and from another thread than
        the writer."""
        with self._lock:
            server, self._server = self._server, None
            relay = self.relay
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
            # The SDK's server first: its close frames reach the clients through the relay,
            # which then ends each connection as its server side ends.
            server.stop()
        if relay is not None:
            relay.close()
        if server is not None:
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
