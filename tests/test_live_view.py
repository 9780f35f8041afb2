"""The live view (hubotd/recording/live.py): a real Foxglove WebSocket server fed by a real
Recorder (files=False), read by a real WebSocket client speaking the Foxglove protocol.

The asyncio client offers both subprotocol names and gets ``foxglove.sdk.v1``; the synchronous
one offers one name at a time: foxglove-sdk 0.30 accepts only ``foxglove.sdk.v1`` (the same
protocol as ``foxglove.websocket.v1``, renamed), and the view's relay accepts either, so a
client offering only the old name gets the same messages. Live messages are not latched, so the
client keeps the recorder sending until what it waits for arrives, with generous timeouts;
nothing here measures a duration.

/tf is protobuf (``foxglove.FrameTransforms``); there is no protobuf library in the venv, so the
test reads the field numbers from the FileDescriptorSet the server advertises and decodes the
wire format itself (varints, doubles, length-delimited: all these messages use).
"""

from __future__ import annotations

import asyncio
import base64
import importlib
import importlib.util
import json
import math
import socket
import struct
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosedOK, InvalidStatus
from websockets.sync.client import ClientConnection
from websockets.sync.client import connect as sync_connect
from websockets.typing import Subprotocol

from hubotd.planning.frames import UrdfTransforms
from hubotd.planning.kinematics import URDF_PATH, KinematicChain
from hubotd.recording.live import INSTALL_HINT, LiveView, is_loopback
from hubotd.recording.recorder import Recorder, RecordSettings

needs_foxglove = pytest.mark.skipif(
    importlib.util.find_spec("foxglove") is None,
    reason=f"foxglove-sdk is not installed ({INSTALL_HINT}; it is in the dev extra)",
)

SUBPROTOCOLS = [Subprotocol("foxglove.sdk.v1"), Subprotocol("foxglove.websocket.v1")]
TIMEOUT_S = 10.0

#: The right arm's configuration the tests send (rad).
RIGHT_ARM = {
    "r_shoulder_pitch": 0.3,
    "r_shoulder_roll": -0.2,
    "r_shoulder_yaw": 0.1,
    "r_elbow": 0.8,
}


def joints_message(cycle: int, positions: dict[str, float]) -> bytes:
    joints = {
        name: {
            "position": p,
            "velocity": 0.0,
            "effort": 0.0,
            "temperature": 30.0,
            "stale": False,
            "fault": None,
        }
        for name, p in positions.items()
    }
    return json.dumps({"t": cycle / 100, "cycle": cycle, "joints": joints}).encode()


# ------------------------------------------------------------------------ protobuf, by hand


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def _fields(buf: bytes) -> Iterator[tuple[int, Any]]:
    """(field number, value) of each field: int, float (fixed64 as double) or bytes."""
    i = 0
    while i < len(buf):
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        value: Any
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            (value,) = struct.unpack_from("<d", buf, i)
            i += 8
        elif wire == 2:
            n, i = _varint(buf, i)
            value = buf[i : i + n]
            i += n
        elif wire == 5:
            (value,) = struct.unpack_from("<f", buf, i)
            i += 4
        else:
            raise ValueError(f"wire type {wire}")
        yield number, value


def field_numbers(descriptor_set: bytes) -> dict[str, dict[str, int]]:
    """{"package.Message": {field name: number}} from a FileDescriptorSet (descriptor.proto:
    FileDescriptorSet.file=1; FileDescriptorProto.package=2, message_type=4;
    DescriptorProto.name=1, field=2; FieldDescriptorProto.name=1, number=3)."""
    out: dict[str, dict[str, int]] = {}
    for n, file in _fields(descriptor_set):
        if n != 1:
            continue
        package = next((v.decode() for k, v in _fields(file) if k == 2), "")
        for k, message in _fields(file):
            if k != 4:
                continue
            name = next(v.decode() for kk, v in _fields(message) if kk == 1)
            fields = {}
            for kk, field in _fields(message):
                if kk == 2:
                    parts = dict(_fields(field))
                    fields[parts[1].decode()] = parts[3]
            out[f"{package}.{name}" if package else name] = fields
    return out


def decode(numbers: dict[str, dict[str, int]], type_name: str, buf: bytes) -> dict[str, Any]:
    """The FrameTransforms family of messages as dicts (repeated fields as lists)."""
    children = {
        "foxglove.FrameTransforms": {"transforms": "foxglove.FrameTransform"},
        "foxglove.FrameTransform": {
            "timestamp": "google.protobuf.Timestamp",
            "translation": "foxglove.Vector3",
            "rotation": "foxglove.Quaternion",
        },
    }.get(type_name, {})
    by_number = {v: k for k, v in numbers[type_name].items()}
    out: dict[str, Any] = {}
    for number, value in _fields(buf):
        name = by_number[number]
        if name in children:
            value = decode(numbers, children[name], value)
        elif isinstance(value, bytes):
            value = value.decode()
        if type_name == "foxglove.FrameTransforms":
            out.setdefault(name, []).append(value)
        else:
            out[name] = value
    return out


# ------------------------------------------------------------------------ client


class Client:
    """A Foxglove WebSocket client on the asyncio ``websockets`` API."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.channels: dict[str, dict[str, Any]] = {}  # by topic
        self.subscriptions: dict[int, str] = {}  # subscription id -> topic
        self.data: dict[str, list[tuple[int, bytes]]] = {}  # topic -> [(log time, payload)]
        self.text: list[dict[str, Any]] = []  # every other JSON message

    async def pump(self, timeout: float) -> None:
        """Read what arrives within ``timeout`` s (at least one message if any comes)."""
        try:
            while True:
                message = await asyncio.wait_for(self.ws.recv(), timeout)
                self._take(message)
                timeout = 0.01  # then drain what is already there
        except TimeoutError:
            pass

    def _take(self, message: str | bytes) -> None:
        if isinstance(message, bytes):
            assert message[0] == 0x01, f"opcode {message[0]}: expected messageData"
            sub, log_time = struct.unpack_from("<IQ", message, 1)
            self.data.setdefault(self.subscriptions[sub], []).append((log_time, message[13:]))
            return
        obj = json.loads(message)
        if obj["op"] == "advertise":
            for channel in obj["channels"]:
                self.channels[channel["topic"]] = channel
        else:
            self.text.append(obj)

    async def wait_for(self, what: Any, poke: Any = None) -> None:
        """Read until ``what()`` is true, calling ``poke()`` between reads (the recorder)."""
        deadline = time.monotonic() + TIMEOUT_S
        while not what():
            assert time.monotonic() < deadline, f"nothing after {TIMEOUT_S} s: {what.__doc__}"
            if poke is not None:
                poke()
            await self.pump(0.05)

    async def subscribe(self, *topics: str) -> None:
        subs = []
        for topic in topics:
            sub = len(self.subscriptions) + 1
            self.subscriptions[sub] = topic
            subs.append({"id": sub, "channelId": self.channels[topic]["id"]})
        await self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def op(self, name: str) -> list[dict[str, Any]]:
        return [m for m in self.text if m["op"] == name]


async def connect(view: LiveView) -> Any:
    import websockets

    ws = await websockets.connect(view.url, subprotocols=SUBPROTOCOLS, max_size=None)
    assert ws.subprotocol in SUBPROTOCOLS
    return ws


# ------------------------------------------------------------------------ fixtures


@pytest.fixture
def view() -> Iterator[LiveView]:
    # Port 0: the system picks a free one; 127.0.0.1 by default (the network rule).
    live = LiveView(port=0).start()
    try:
        yield live
    finally:
        live.close()


@pytest.fixture
def recorder(view: LiveView, tmp_path: Path) -> Iterator[Recorder]:
    rec = Recorder(RecordSettings(tmp_path / "rec"), outputs=[view], files=False).start()
    try:
        yield rec
    finally:
        rec.close()


# ------------------------------------------------------------------------ tests


@needs_foxglove
def test_state_joints_and_tf_reach_a_client(view: LiveView, recorder: Recorder) -> None:
    assert view.port != 0 and view.url == f"ws://127.0.0.1:{view.port}"
    cycle = 0
    positions = {**RIGHT_ARM, "head_pan": 0.4, "wheel_left": 2.0}

    def send() -> None:
        nonlocal cycle
        cycle += 1
        recorder.record("state/joints", joints_message(cycle, positions))

    async def run() -> Client:
        async with await connect(view) as ws:
            client = Client(ws)
            await client.wait_for(lambda: client.op("serverInfo"))
            info = client.op("serverInfo")[0]
            assert info["name"] == "hubotd"
            assert "parameters" in info["capabilities"]

            def advertised() -> bool:
                """state/joints and /tf advertised"""
                return {"state/joints", "/tf"} <= client.channels.keys()

            await client.wait_for(advertised, send)
            await client.subscribe("state/joints", "/tf")

            def arrived() -> bool:
                """a /tf computed from a state/joints message the client received"""
                joints = {t for t, _ in client.data.get("state/joints", [])}
                return any(t in joints for t, _ in client.data.get("/tf", []))

            await client.wait_for(arrived, send)
            return client

    client = asyncio.run(run())

    joints = client.channels["state/joints"]
    assert joints["encoding"] == "json"
    assert joints["schemaName"] == "hubot.JointStates"
    assert joints["schemaEncoding"] == "jsonschema"
    assert json.loads(joints["schema"])["properties"]["joints"]["type"] == "object"

    # state/joints: the recorder's bytes, unchanged: the positions sent.
    log_times = {}
    for log_time, payload in client.data["state/joints"]:
        message = json.loads(payload)
        assert {n: j["position"] for n, j in message["joints"].items()} == positions
        log_times[log_time] = message["cycle"]

    tf = client.channels["/tf"]
    assert (tf["encoding"], tf["schemaName"]) == ("protobuf", "foxglove.FrameTransforms")
    numbers = field_numbers(base64.b64decode(tf["schema"]))
    # Computed from one of the state/joints messages received, logged with its log time...
    log_time, payload = next((t, p) for t, p in client.data["/tf"] if t in log_times)
    transforms = decode(numbers, "foxglove.FrameTransforms", payload)["transforms"]
    # ... and stamped with it.
    for t in transforms:
        stamp = t["timestamp"]
        assert stamp.get("seconds", 0) * 1_000_000_000 + stamp.get("nanos", 0) == log_time

    by_child = {t["child_frame_id"]: t for t in transforms}
    assert len(by_child) == len(transforms) == 20  # every joint of the URDF

    def vec(t: dict[str, Any], key: str, names: str) -> list[float]:
        return [t.get(key, {}).get(c, 0.0) for c in names]

    # r_elbow: origin (0, 0, -0.25) from r_upper_arm_link, turning about -y by 0.8 rad.
    elbow = by_child["r_forearm_link"]
    assert elbow["parent_frame_id"] == "r_upper_arm_link"
    assert vec(elbow, "translation", "xyz") == pytest.approx([0.0, 0.0, -0.25], abs=1e-12)
    half = RIGHT_ARM["r_elbow"] / 2
    expected = [0.0, -math.sin(half), 0.0, math.cos(half)]
    assert vec(elbow, "rotation", "xyzw") == pytest.approx(expected, abs=1e-12)
    # A fixed joint: its origin alone.
    wrist = by_child["r_hand_link"]
    assert wrist["parent_frame_id"] == "r_forearm_link"
    assert vec(wrist, "translation", "xyz") == pytest.approx([0.0, 0.0, -0.25], abs=1e-12)
    assert vec(wrist, "rotation", "xyzw") == pytest.approx([0, 0, 0, 1], abs=1e-12)

    # Chained from base_link, the transforms put the hand where the planner's FK does (the FK
    # that a test checks against PyBullet).
    def matrix(t: dict[str, Any]) -> np.ndarray:
        x, y, z, w = vec(t, "rotation", "xyzw")
        m = np.eye(4)
        m[:3, :3] = [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
        m[:3, 3] = vec(t, "translation", "xyz")
        return m

    pose, link = np.eye(4), "r_hand_link"
    while link != "base_link":
        pose = matrix(by_child[link]) @ pose
        link = by_child[link]["parent_frame_id"]
    chain = KinematicChain("r_hand_link")
    q = np.array([[RIGHT_ARM[n] for n in chain.names]])
    np.testing.assert_allclose(pose, chain.frames(q)[0, -1], atol=1e-9)

    assert view.errors == 0 and recorder.failed is None


@needs_foxglove
def test_other_topics_forwarded_with_their_schemas(view: LiveView, recorder: Recorder) -> None:
    event = {"t": 1.5, "event": "trial_started", "trial": 3}
    mode = {"mode": "handover", "state": "running", "trial": 3}

    def send() -> None:
        recorder.record_object("trial/events", event)
        recorder.record("state/mode", json.dumps(mode).encode())

    async def run() -> Client:
        async with await connect(view) as ws:
            client = Client(ws)

            def advertised() -> bool:
                """trial/events and state/mode advertised"""
                return {"trial/events", "state/mode"} <= client.channels.keys()

            await client.wait_for(advertised, send)
            await client.subscribe("trial/events", "state/mode")

            def arrived() -> bool:
                """messageData on trial/events and state/mode"""
                return {"trial/events", "state/mode"} <= client.data.keys()

            await client.wait_for(arrived, send)
            return client

    client = asyncio.run(run())
    assert client.channels["trial/events"]["schemaName"] == "hubot.TrialEvent"
    assert client.channels["state/mode"]["schemaName"] == "hubot.Mode"
    assert json.loads(client.data["trial/events"][0][1]) == event
    assert json.loads(client.data["state/mode"][0][1]) == mode
    # No state/joints message came: no /tf computed (the channel is advertised all the same).
    assert view.transforms_sent == 0 and "/tf" in client.channels


@needs_foxglove
def test_urdf_is_the_robot_description_parameter(view: LiveView) -> None:
    urdf = URDF_PATH.read_text(encoding="utf-8")

    async def run() -> Client:
        async with await connect(view) as ws:
            client = Client(ws)
            for request_id, names in (("all", []), ("one", ["/robot_description"])):
                await ws.send(
                    json.dumps({"op": "getParameters", "parameterNames": names, "id": request_id})
                )
            # Read-only: a client that sets it gets the URDF back.
            await ws.send(
                json.dumps(
                    {
                        "op": "setParameters",
                        "parameters": [{"name": "/robot_description", "value": "<robot/>"}],
                        "id": "set",
                    }
                )
            )
            await ws.send(json.dumps({"op": "getParameters", "parameterNames": [], "id": "after"}))

            def answered() -> bool:
                """four parameterValues answers"""
                return len(client.op("parameterValues")) >= 4

            await client.wait_for(answered)
            return client

    answers = {m.get("id"): m["parameters"] for m in asyncio.run(run()).op("parameterValues")}
    for request_id in ("all", "one", "set", "after"):
        assert answers[request_id] == [{"name": "/robot_description", "value": urdf}], request_id


@needs_foxglove
def test_transforms_at_most_50_hz_on_log_time(view: LiveView) -> None:
    # Straight to the Output, with log times chosen here: the rule is on them, not the clock.
    schema = ("hubot.JointStates", {"type": "object"})
    data = joints_message(1, RIGHT_ARM)
    start = 1_700_000_000 * 10**9
    ms = 1_000_000

    # 100 Hz for one second: every other one (and the second: a stream's first two may come
    # half a period apart).
    for k in range(100):
        view.write("state/joints", start + k * 10 * ms, data, schema)
    assert view.transforms_sent == 51

    # 50 Hz with ±3 ms of jitter on the stamps: every one (a plain 20 ms gap rule keeps half).
    view.transforms_sent = 0
    t0 = start + 10 * 10**9
    for k in range(50):
        view.write("state/joints", t0 + k * 20 * ms + (3 * ms if k % 2 else -3 * ms), data, schema)
    assert view.transforms_sent == 50

    # 1 kHz after a pause: 50 in a second, and the one at the start again.
    view.transforms_sent = 0
    t0 = start + 20 * 10**9
    for k in range(1000):
        view.write("state/joints", t0 + k * ms, data, schema)
    assert view.transforms_sent == 51
    assert view.forwarded == 1150 and view.errors == 0


@needs_foxglove
def test_lifecycle_and_a_bad_message(tmp_path: Path) -> None:
    live = LiveView(port=0)
    schema = ("hubot.JointStates", {"type": "object"})
    live.write("state/joints", 1, b"{}", schema)  # before start: dropped, counted
    assert (live.dropped, live.running) == (1, False)
    live.start()
    assert live.start() is live and live.running  # twice: the same server
    # A malformed state/joints: forwarded as it is, no /tf, counted, never raised.
    live.write("state/joints", 2, b"not json", schema)
    assert (live.forwarded, live.transforms_sent, live.errors) == (1, 0, 1)
    # Closed through the recorder, as the daemon does; files=False writes no file.
    rec = Recorder(RecordSettings(tmp_path / "rec"), outputs=[live], files=False).start()
    rec.record("state/joints", joints_message(1, RIGHT_ARM))
    rec.close()
    assert not live.running and rec.failed is None
    assert rec.stats()["files"] == 0 and not (tmp_path / "rec").exists()
    live.close()  # again: nothing to do
    live.write("state/joints", 3, b"{}", schema)
    assert live.dropped == 2


# ------------------------------------------------------------------------ either name (the relay)

SDK_NAME = "foxglove.sdk.v1"
OLD_NAME = "foxglove.websocket.v1"


def open_sync(
    port: int, offer: list[str] | None, close_timeout: float = TIMEOUT_S
) -> ClientConnection:
    """A synchronous client on 127.0.0.1:``port`` offering the subprotocols ``offer`` (None:
    no header at all). The socket is made here, so the connection is loopback whatever proxy
    the environment names."""
    sock = socket.create_connection(("127.0.0.1", port), TIMEOUT_S)
    try:
        return sync_connect(
            f"ws://127.0.0.1:{port}",
            sock=sock,
            subprotocols=[Subprotocol(name) for name in offer] if offer is not None else None,
            max_size=None,
            open_timeout=TIMEOUT_S,
            close_timeout=close_timeout,
        )
    except BaseException:
        sock.close()
        raise


def refused_status(port: int, offer: list[str] | None) -> int:
    """The HTTP status a handshake offering ``offer`` is refused with."""
    with pytest.raises(InvalidStatus) as refused:
        open_sync(port, offer).close()
    return refused.value.response.status_code


class SyncClient:
    """The messages of one synchronous connection, read as the asyncio :class:`Client` does."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.first: str | bytes | None = None
        self.channels: dict[str, dict[str, Any]] = {}
        self.subscriptions: dict[int, str] = {}
        self.data: dict[str, list[bytes]] = {}

    def read_until(self, what: Callable[[], bool], poke: Callable[[], None] | None = None) -> None:
        """Read until ``what()`` holds, calling ``poke()`` between reads."""
        deadline = time.monotonic() + TIMEOUT_S
        while not what():
            assert time.monotonic() < deadline, f"nothing after {TIMEOUT_S} s: {what.__doc__}"
            if poke is not None:
                poke()
            try:
                message = self.ws.recv(timeout=0.05)
            except TimeoutError:
                continue
            if self.first is None:
                self.first = message
            if isinstance(message, bytes):
                assert message[0] == 0x01, f"opcode {message[0]}: expected messageData"
                (sub,) = struct.unpack_from("<I", message, 1)
                self.data.setdefault(self.subscriptions[sub], []).append(message[13:])
                continue
            obj = json.loads(message)
            if obj["op"] == "advertise":
                self.channels.update({c["topic"]: c for c in obj["channels"]})

    def subscribe(self, topic: str) -> None:
        sub = len(self.subscriptions) + 1
        self.subscriptions[sub] = topic
        channel = self.channels[topic]["id"]
        self.ws.send(
            json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": channel}]})
        )


@needs_foxglove
@pytest.mark.parametrize(
    ("offer", "chosen"),
    [
        ([OLD_NAME], OLD_NAME),  # Foxglove Studio 1.x, older Lichtblick
        ([SDK_NAME], SDK_NAME),  # the current Foxglove app
        ([OLD_NAME, SDK_NAME], SDK_NAME),  # both: the SDK's own name, whatever the order
    ],
)
def test_either_name_of_the_protocol_gets_the_messages(
    view: LiveView, recorder: Recorder, offer: list[str], chosen: str
) -> None:
    positions = {**RIGHT_ARM, "head_pan": 0.4}
    cycle = 0
    sent: list[bytes] = []

    def send() -> None:
        nonlocal cycle
        cycle += 1
        sent.append(joints_message(cycle, positions))
        recorder.record("state/joints", sent[-1])

    with open_sync(view.port, offer) as ws:
        assert ws.subprotocol == chosen
        client = SyncClient(ws)

        def advertised() -> bool:
            """the serverInfo, then state/joints advertised"""
            return client.first is not None and "state/joints" in client.channels

        client.read_until(advertised, send)
        # The server's first message, as the SDK sends it, through the relay unchanged.
        assert isinstance(client.first, str)
        info = json.loads(client.first)
        assert (info["op"], info["name"]) == ("serverInfo", "hubotd")
        assert "parameters" in info["capabilities"]
        assert view.clients == 1

        client.subscribe("state/joints")  # a text message the other way

        def arrived() -> bool:
            """a state/joints messageData (binary) frame"""
            return bool(client.data.get("state/joints"))

        client.read_until(arrived, send)
    # Each payload is one of the recorder's messages, byte for byte.
    assert client.data["state/joints"] and set(client.data["state/joints"]) <= set(sent)
    assert view.relay_errors == 0 and view.errors == 0 and recorder.failed is None


@needs_foxglove
def test_a_client_offering_neither_name_is_refused(view: LiveView) -> None:
    for offer in (None, ["bogus"], ["foxglove.websocket.v2"]):
        assert refused_status(view.port, offer) == 400, offer
    assert view.relay is not None and view.relay.accepted == 0 and view.clients == 0
    # Not a WebSocket handshake at all: websockets' own answer (426, upgrade required).
    with socket.create_connection(("127.0.0.1", view.port), TIMEOUT_S) as plain:
        plain.sendall(b"GET / HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        assert plain.recv(64).startswith(b"HTTP/1.1 426 ")
    # Why the relay is there: the SDK's own server refuses the old name. (If this ever fails,
    # the SDK has learnt the old name and the relay could go.)
    assert refused_status(view.upstream_port, [OLD_NAME]) == 400
    # And the view still serves a good client after the refusals.
    with open_sync(view.port, [OLD_NAME]) as ws:
        assert json.loads(ws.recv(timeout=TIMEOUT_S))["op"] == "serverInfo"
    assert view.relay_errors == 0


def wait_until(done: Callable[[], bool], what: str) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while not done():
        assert time.monotonic() < deadline, f"nothing after {TIMEOUT_S} s: {what}"
        time.sleep(0.01)


@needs_foxglove
def test_each_sides_close_closes_the_other() -> None:
    live = LiveView(port=0).start()
    try:
        # The client closes: the relay's connection to the SDK ends with it.
        ws = open_sync(live.port, [OLD_NAME])
        ws.recv(timeout=TIMEOUT_S)
        wait_until(lambda: live.clients == 1, "the client counted")
        ws.close()
        wait_until(lambda: live.clients == 0, "the relay's connection ended")
        # The server closes (the view stops): its close frame reaches the client.
        ws = open_sync(live.port, [OLD_NAME])
        ws.recv(timeout=TIMEOUT_S)
        live.close()
        with pytest.raises(ConnectionClosedOK):  # a close handshake, not a cut connection
            while True:
                ws.recv(timeout=TIMEOUT_S)
        assert live.clients == 0 and live.relay_errors == 0
    finally:
        live.close()


@needs_foxglove
def test_a_relay_failure_never_stops_the_recording(view: LiveView, recorder: Recorder) -> None:
    assert view.relay is not None
    sdk_port = view.relay.upstream_port
    # A port that refuses connections (bound, never listening) stands for a dead SDK server.
    with socket.socket() as dead:
        dead.bind(("127.0.0.1", 0))
        view.relay.upstream_port = dead.getsockname()[1]
        assert refused_status(view.port, [OLD_NAME]) == 502
        assert view.relay_errors == 1 and view.clients == 0
    # Meanwhile the recorder went on: every message written, forwarded, nothing failed.
    before = recorder.stats()["written"]
    for cycle in range(20):
        recorder.record("state/joints", joints_message(cycle, RIGHT_ARM))
    wait_until(lambda: recorder.stats()["written"] == before + 20, "twenty messages written")
    assert recorder.failed is None and view.errors == 0 and view.forwarded >= 20
    # The server back: the next client is served.
    view.relay.upstream_port = sdk_port
    with open_sync(view.port, [OLD_NAME]) as ws:
        assert json.loads(ws.recv(timeout=TIMEOUT_S))["op"] == "serverInfo"


@needs_foxglove
def test_a_client_that_stops_reading_never_holds_the_writer_up(
    view: LiveView, recorder: Recorder
) -> None:
    payload = json.dumps({"t": 1.0, "event": "padding", "pad": "x" * 20_000}).encode()
    # A short close: the answer to the client's close frame waits behind megabytes it will
    # not read.
    with open_sync(view.port, [OLD_NAME], close_timeout=0.5) as ws:
        client = SyncClient(ws)

        def advertised() -> bool:
            """trial/events advertised"""
            return "trial/events" in client.channels

        client.read_until(advertised, lambda: recorder.record("trial/events", payload))
        client.subscribe("trial/events")
        # 60 MB for a client that reads nothing: far more than the socket buffers, the relay's
        # and the SDK's queue of 1024 messages hold. The writer still writes them all (the
        # SDK drops what the client cannot take, as it does without the relay).
        before = recorder.stats()["written"]
        for _ in range(3000):
            recorder.record("trial/events", payload)
        wait_until(lambda: recorder.stats()["written"] == before + 3000, "3000 messages written")
        assert recorder.stats()["dropped"] == 0 and recorder.failed is None
        assert view.errors == 0 and view.relay_errors == 0

        def kept() -> bool:
            """a hundred of the messages kept for the stalled client"""
            return len(client.data.get("trial/events", [])) >= 100

        # The stalled client was not cut off: it reads what was kept for it.
        client.read_until(kept)


@needs_foxglove
def test_a_taken_port_is_an_oserror(view: LiveView) -> None:
    # What the daemon reports as a recording error (hubotd.app); nothing is left running.
    second = LiveView(port=view.port)
    with pytest.raises(OSError):
        second.start()
    assert not second.running and second.relay is None
    with open_sync(view.port, [OLD_NAME]) as ws:  # the first view is untouched
        assert json.loads(ws.recv(timeout=TIMEOUT_S))["op"] == "serverInfo"


def test_non_loopback_host_is_refused() -> None:
    for host in ("0.0.0.0", "::", "192.168.1.10", "robot.local", ""):
        with pytest.raises(ValueError, match="network rule"):
            LiveView(host=host)
    for host in ("127.0.0.1", "127.0.0.2", "::1", "localhost"):
        assert is_loopback(host)
        LiveView(host=host)  # accepted; not started
    # Only when asked for in so many words.
    assert LiveView(host="0.0.0.0", allow_remote=True).host == "0.0.0.0"


def test_missing_foxglove_package_names_the_fix(monkeypatch: pytest.MonkeyPatch) -> None:
    # Our boundary: the base install has no foxglove package. The module still imports...
    for name in [m for m in sys.modules if m == "foxglove" or m.startswith("foxglove.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "foxglove", None)
    monkeypatch.delitem(sys.modules, "hubotd.recording.live")
    live = importlib.import_module("hubotd.recording.live")
    view = live.LiveView(port=0)
    # ... and start() says what to install.
    with pytest.raises(RuntimeError, match=r"pip install 'hubotd\[live\]'"):
        view.start()
    assert not view.running


def test_transforms_without_a_server() -> None:
    # The math alone (no foxglove needed): a prismatic-free URDF, a joint left out stays at 0.
    kin = UrdfTransforms()
    by_joint = {t.joint: t for t in kin.transforms({"head_pan": math.pi / 2})}
    pan = by_joint["head_pan"]
    assert (pan.parent, pan.child) == ("torso_link", "neck_link")
    s = math.sqrt(0.5)
    assert pan.rotation == pytest.approx((0.0, 0.0, s, s))
    assert by_joint["r_elbow"].rotation == pytest.approx((0.0, 0.0, 0.0, 1.0))
    assert set(kin.movable) >= set(RIGHT_ARM)


def test_foxglove_layout_matches_what_the_view_serves() -> None:
    # docs/foxglove-layout.json (the app's "Import from file" format): every panel of the tree
    # is configured, and it reads what the live view sends: /robot_description, real topics,
    # real joints of the URDF.
    from hubotd.recording.channels import schema_for

    layout = json.loads((Path(__file__).parents[1] / "docs" / "foxglove-layout.json").read_text())
    configs = layout["configById"]

    def leaves(node: Any) -> Iterator[str]:
        if isinstance(node, str):
            yield node
        else:
            yield from leaves(node["first"])
            yield from leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(configs)
    kinds = {panel_id.split("!")[0] for panel_id in configs}
    assert kinds == {"3D", "Plot", "StateTransitions", "RawMessages"}

    urdf = next(
        v for v in configs["3D!hubot"]["layers"].values() if v["layerId"] == "foxglove.Urdf"
    )
    assert (urdf["sourceType"], urdf["parameter"]) == ("param", "/robot_description")
    # A recorded file has the URDF as a /robot_description topic instead: drawn as well.
    assert configs["3D!hubot"]["topics"]["/robot_description"] == {"visible": True}

    joints = set(UrdfTransforms().movable)
    plotted = [p["value"] for p in configs["Plot!rightarm"]["paths"]]
    assert plotted == [f"state/joints.joints.{name}.position" for name in RIGHT_ARM]
    assert set(RIGHT_ARM) <= joints
    assert configs["RawMessages!trialevents"]["topicPath"] == "trial/events"
    for path in configs["StateTransitions!mode"]["paths"]:
        topic, field = path["value"].split(".", 1)
        assert topic == "state/mode" and field in schema_for(topic)[1]["properties"]
