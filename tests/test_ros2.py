"""The ROS 2 face: rmw_zenoh's wire format checked without ROS installed.

The pure parts against published facts (a real ``rmw_zenoh_cpp`` talker's token and GID, the
hashes every ROS 2 distribution since Jazzy announces, zenoh-ext's own serialiser); then a
running ``hubotd run --sim --ros2`` used as a ROS 2 node on rmw_zenoh would use it, from plain
Zenoh sessions: the graph's tokens, ``joint_states`` decoded with rosbags against
``state/joints``, the latched topics for a late joiner, ``cmd_vel`` driving the base (and bad
ones not), the Trigger services; and a daemon without the face declaring nothing of ROS.
"""

from __future__ import annotations

import json
import math
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
import zenoh.ext as zext
from rosbags.typesys import Stores, get_typestore
from support import REPO, Daemon, free_endpoint, start_daemon, stop

from hubotd.api.ros2 import Ros2Params
from hubotd.api.session import loopback_config
from hubotd.protocol import ros2_msgs as msgs
from hubotd.protocol.ros2 import (
    LATCHED,
    Attachment,
    Entity,
    EntityKind,
    Qos,
    fully_qualified,
    gid_from_digest,
    parse_token,
    topic_key,
)

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

#: A real rmw_zenoh_cpp talker's publisher token and the GID its samples carried
#: (shared/reference/ros2-zenoh.md: checked on these machines against a talker's bytes).
TALKER_TOKEN = (
    "@ros2_lv/87/78cf7f7f723020cd89f943acf3eb2710/0/11/MP/%/%/talker/%chatter/"
    "std_msgs::msg::dds_::String_/"
    "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,"
)
TALKER_GID = bytes.fromhex("31b1bb10e2fda68e3b7018e216540748")
TALKER_ATTACHMENT = bytes.fromhex("0300000000000000dca5f02d39ace81810") + TALKER_GID

#: The RIHS01 hashes ROS 2 Jazzy announces (the reference's table; Trigger's as every ROS 2
#: distribution since Jazzy announces it for std_srvs/srv/Trigger).
PUBLISHED_HASHES = {
    "sensor_msgs/msg/JointState": (
        "a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"
    ),
    "geometry_msgs/msg/Twist": "9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a",
    "tf2_msgs/msg/TFMessage": "e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "std_msgs/msg/String": "df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18",
    "nav_msgs/msg/Odometry": "3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0",
    "diagnostic_msgs/msg/DiagnosticArray": (
        "5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"
    ),
    "std_srvs/srv/Trigger": "eeff2cd6fa5ad9d27cdf4dec64818317839b62f212a91e6b5304b634b2062c5f",
}


# ------------------------------------------------------------------------------ pure parts


def test_the_gid_of_a_real_talkers_token_is_the_one_its_samples_carry() -> None:
    import xxhash

    assert gid_from_digest(xxhash.xxh3_128_digest(TALKER_TOKEN.encode())) == TALKER_GID
    info = parse_token(TALKER_TOKEN)
    entity = Entity(
        domain=info.domain,
        zid=info.zid,
        node_id=info.node_id,
        entity_id=info.entity_id,
        kind=info.kind,
        namespace=info.namespace,
        node=info.node,
        enclave=info.enclave,
        topic=info.topic or "",
        ros_type="std_msgs/msg/String",
        type_hash=info.type_hash or "",
        qos=info.qos,
    )
    assert entity.token() == TALKER_TOKEN  # the grammar both ways
    assert entity.gid() == TALKER_GID


def test_the_attachment_is_zenoh_exts_serialisation_and_reads_a_talkers() -> None:
    a = Attachment.decode(TALKER_ATTACHMENT)
    assert (a.sequence, a.gid) == (3, TALKER_GID)
    assert a.timestamp_ns == int.from_bytes(bytes.fromhex("dca5f02d39ace818"), "little")
    assert a.encode() == TALKER_ATTACHMENT
    ours = Attachment(123, 1_798_000_000_123_456_789, bytes(range(16))).encode()
    theirs = zext.z_serialize(
        (zext.Int64(123), zext.Int64(1_798_000_000_123_456_789), bytes(range(16)))
    )
    assert ours == theirs.to_bytes() and len(ours) == 33
    for bad in (
        TALKER_ATTACHMENT[:-1],
        TALKER_ATTACHMENT + b"\0",
        TALKER_ATTACHMENT[:16] + b"\x0f" + TALKER_GID,
    ):
        with pytest.raises(ValueError, match="attachment"):
            Attachment.decode(bad)


def test_token_grammar_mangles_names_and_encodes_qos_as_rmw_zenoh() -> None:
    node = Entity(0, "ab12", 0, 0, EntityKind.NODE, "/", "hubotd")
    assert node.token() == "@ros2_lv/0/ab12/0/0/NN/%/%/hubotd"
    topic = fully_qualified("/lab/r1", "hubotd", "~/estop")
    assert topic == "/lab/r1/hubotd/estop"
    srv = Entity(
        5, "ab12", 0, 9, EntityKind.SERVICE, "/lab/r1", "hubotd", topic=topic,
        ros_type="std_srvs/srv/Trigger", type_hash="RIHS01_x", qos=Qos(depth=10),
    )  # fmt: skip
    assert srv.token() == (
        "@ros2_lv/5/ab12/0/9/SS/%/%lab%r1/hubotd/%lab%r1%hubotd%estop/"
        "std_srvs::srv::dds_::Trigger_/RIHS01_x/::,10:,:,:,,"
    )
    back = parse_token(srv.token())
    assert (back.namespace, back.topic, back.qos) == ("/lab/r1", topic, Qos(depth=10))
    # Every figure equal to rmw_zenoh's default is left empty (reliable, volatile, keep last 42).
    assert Qos().token_part() == "::,:,:,:,,"
    assert LATCHED.token_part() == ":1:,1:,:,:,,"
    assert fully_qualified("", "hubotd", "joint_states") == "/joint_states"
    assert topic_key(0, "/joint_states", "sensor_msgs/msg/JointState", "RIHS01_h") == (
        "0/joint_states/sensor_msgs::msg::dds_::JointState_/RIHS01_h"
    )
    for bad in ("@ros2_lv/0/z/0/0/XX/%/%/n", "@ros2_lv/0/z/0/1/MP/%/%/n", "@other/0/z/0/0/NN/%/%/n",
                "@ros2_lv/0/z/0/2/MP/%/%/n/%t/T/H/::"):  # fmt: skip
        with pytest.raises(ValueError, match=r"token|QoS"):
            parse_token(bad)


def test_every_type_hash_is_the_librarys_and_the_published_one() -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    for ros_type, digest in PUBLISHED_HASHES.items():
        assert msgs.type_hash(ros_type) == f"RIHS01_{digest}", ros_type
        if ros_type.split("/")[1] == "msg":  # rosbags has no std_srvs
            assert store.hash_rihs01(ros_type) == f"RIHS01_{digest}"


def test_cdr_round_trips_and_bad_twists_are_refused() -> None:
    assert msgs.twist(msgs.twist_bytes(0.2, -0.5)) == (0.2, 0.0, 0.0, 0.0, 0.0, -0.5)
    good = msgs.twist_bytes(0.2, 0.0)
    for bad in (good[:20], b"", msgs.string("hello"), msgs.twist_bytes(math.nan, 0.0)):
        with pytest.raises(ValueError, match="Twist"):
            msgs.twist(bad)
    # An empty Trigger request still carries rosidl's one uint8 member.
    assert msgs.trigger_request_bytes() == bytes.fromhex("0001000000")


def test_the_tf_encoder_refills_its_template_to_the_same_bytes() -> None:
    enc = msgs.TfEncoder()
    a = [msgs.Transform("base_link", "x", (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))]
    b = [msgs.Transform("base_link", "x", (-1.0, 0.5, 0.0), (0.0, 0.0, 0.6, 0.8))]
    c = [*b, msgs.Transform("odom", "base_link", (0.1, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))]
    for stamp, transforms in ((5, a), (1_700_000_000_123_456_789, b), (7, c), (8, a)):
        assert enc.encode(stamp, transforms) == msgs.tf_message(stamp, transforms)


def test_ros2_params_are_checked() -> None:
    assert not Ros2Params().enabled
    for kwargs, match in (
        ({"domain_id": 300}, "domain_id"),
        ({"namespace": "lab/1x"}, "namespace"),
        ({"node": "a/b"}, "node"),
        ({"zenoh_mode": "peer"}, "zenoh_mode"),
        ({"cmd_vel_timeout_s": 0.0}, "cmd_vel_timeout_s"),
    ):
        with pytest.raises(ValueError, match=match):
            Ros2Params(**kwargs)  # type: ignore[arg-type]


# ------------------------------------------------------------------------------ a running node


def _config(tmp: Path, ros2: str) -> Path:
    path = tmp / "ros2.toml"
    text = (REPO / "config" / "sim.toml").read_text()
    path.write_text(text + f"\n[ros2]\n{ros2}\n")
    return path


@pytest.fixture(scope="module")
def robot(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    tmp = tmp_path_factory.mktemp("ros2")
    # A short lapse, so the test of the command watchdog waits little.
    config = _config(tmp, "enabled = true\ncmd_vel_timeout_s = 0.3")
    r = start_daemon(tmp, robot_id="r2", config=config, timeout=60)
    yield r
    stop(r.proc, timeout=15)


@pytest.fixture(scope="module")
def client(robot: Daemon) -> Iterator[zenoh.Session]:
    with robot.session() as session:
        yield session


def _tokens(session: zenoh.Session) -> list[str]:
    return [
        str(r.ok.key_expr) for r in session.liveliness().get("@ros2_lv/0/**", timeout=3.0) if r.ok
    ]


def _collect(session: zenoh.Session, key: str, n: int, timeout: float = 10.0) -> list[zenoh.Sample]:
    got: list[zenoh.Sample] = []
    done = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        got.append(sample)
        if len(got) >= n:
            done.set()

    sub = session.declare_subscriber(key, on)
    try:
        done.wait(timeout)
    finally:
        sub.undeclare()
    return got


def _health(session: zenoh.Session, robot_id: str = "r2") -> dict[str, Any]:
    samples = _collect(session, f"hubot/{robot_id}/state/health", 1, timeout=5.0)
    assert samples, "no state/health"
    return dict(json.loads(samples[0].payload.to_bytes()))


def test_the_node_announces_its_graph_as_rmw_zenoh(client: zenoh.Session) -> None:
    tokens = [parse_token(t) for t in _tokens(client)]
    kinds = sorted((t.kind.value, t.topic or "") for t in tokens)
    assert kinds == sorted(
        [("NN", ""), ("MP", "/joint_states"), ("MP", "/tf"), ("MP", "/tf_static"),
         ("MP", "/robot_description"), ("MP", "/diagnostics"), ("MP", "/odom"),
         ("MS", "/cmd_vel"), ("SS", "/hubotd/estop"), ("SS", "/hubotd/reset")]
    )  # fmt: skip
    assert {t.node for t in tokens} == {"hubotd"} and len({t.zid for t in tokens}) == 1
    latched = {t.topic for t in tokens if t.qos is not None and t.qos.durability == 1}
    assert latched == {"/tf_static", "/robot_description"}
    assert len({t.entity_id for t in tokens}) == len(tokens)  # one id per entity


def test_joint_states_decode_to_what_state_joints_says(client: zenoh.Session) -> None:
    ros = _collect(client, "0/joint_states/**", 5)
    json_samples = _collect(client, "hubot/r2/state/joints", 5)
    assert len(ros) >= 5 and json_samples
    tokens = {parse_token(t).topic: t for t in _tokens(client)}
    store = get_typestore(Stores.ROS2_JAZZY)
    import xxhash

    for sample in ros:
        assert str(sample.key_expr) == topic_key(
            0, "/joint_states", msgs.JOINT_STATE, msgs.type_hash(msgs.JOINT_STATE)
        )
        attachment = Attachment.decode(sample.attachment.to_bytes())  # type: ignore[union-attr]
        # The GID is the hash of the publisher's own token, as rmw_zenoh makes it.
        gid = gid_from_digest(xxhash.xxh3_128_digest(tokens["/joint_states"].encode()))
        assert attachment.gid == gid
        assert abs(attachment.timestamp_ns - time.time_ns()) < 60e9
    sequences = [Attachment.decode(s.attachment.to_bytes()).sequence for s in ros]  # type: ignore[union-attr]
    assert sequences == sorted(sequences) and len(set(sequences)) == len(sequences)
    message = store.deserialize_cdr(ros[-1].payload.to_bytes(), msgs.JOINT_STATE)
    state = json.loads(json_samples[-1].payload.to_bytes())["joints"]
    assert list(message.name) == list(state)
    # At rest the arm holds still: the positions are the same numbers in both.
    assert [float(p) for p in message.position] == pytest.approx(
        [state[n]["position"] for n in message.name], abs=1e-3
    )


def test_a_late_joiner_gets_robot_description_and_tf_static(client: zenoh.Session) -> None:
    got: dict[str, Any] = {}
    done = threading.Event()

    def on(sample: zenoh.Sample) -> None:
        topic = str(sample.key_expr).split("/")[1]
        got[topic] = msgs.deserialize(
            sample.payload.to_bytes(),
            msgs.STRING if topic == "robot_description" else msgs.TF_MESSAGE,
        )
        if len(got) == 2:
            done.set()

    history = zext.HistoryConfig(detect_late_publishers=True)
    subs = [
        zext.declare_advanced_subscriber(client, key, on, history=history)
        for key in ("0/robot_description/**", "0/tf_static/**")
    ]
    try:
        assert done.wait(5.0), f"late joiner got only {sorted(got)}"
    finally:
        for s in subs:
            s.undeclare()
    assert (
        got["robot_description"].data.lstrip().startswith("<?xml")
        or "<robot" in got["robot_description"].data
    )
    children = {t.child_frame_id for t in got["tf_static"].transforms}
    assert {"torso_link", "camera_link", "r_hand_link"} <= children


def test_tf_carries_the_movable_joints_and_the_odometry(client: zenoh.Session) -> None:
    sample = _collect(client, "0/tf/**", 1)[0]
    message = msgs.deserialize(sample.payload.to_bytes(), msgs.TF_MESSAGE)
    pairs = {(t.header.frame_id, t.child_frame_id) for t in message.transforms}
    assert ("odom", "base_link") in pairs and ("r_upper_arm_link", "r_forearm_link") in pairs
    odom = msgs.deserialize(_collect(client, "0/odom/**", 1)[0].payload.to_bytes(), msgs.ODOMETRY)
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")


def _base(session: zenoh.Session) -> float:
    samples = _collect(session, "hubot/r2/state/base", 3, timeout=3.0)
    return max(abs(json.loads(s.payload.to_bytes())["v"]) for s in samples)


def _cmd_vel(session: zenoh.Session, payload: bytes, seq: int) -> None:
    key = topic_key(0, "/cmd_vel", msgs.TWIST, msgs.type_hash(msgs.TWIST))
    attachment = Attachment(seq, time.time_ns(), bytes(16)).encode()
    session.put(key, payload, attachment=attachment)


def test_cmd_vel_drives_the_base_and_stops_when_the_stream_does(client: zenoh.Session) -> None:
    reset = list(client.get("hubot/r2/cmd/reset", payload=b'{"schema": 1}', timeout=3.0))
    assert reset
    deadline = time.monotonic() + 20
    moved = 0.0
    seq = 0
    while time.monotonic() < deadline and moved < 0.05:
        for _ in range(10):  # a teleop streams at 10 Hz
            seq += 1
            _cmd_vel(client, msgs.twist_bytes(0.3, 0.0), seq)
            time.sleep(0.1)
        moved = _base(client)
    assert moved >= 0.05, "the base never moved on cmd_vel"
    # The stream stops: the twist lapses (0.3 s here) and the base ramps down to a stop.
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and _base(client) > 1e-3:
        time.sleep(0.2)
    assert _base(client) <= 1e-3
    assert _health(client)["ros2"]["cmd_vel"]["accepted"] >= 10


def test_bad_cmd_vel_is_dropped_counted_and_never_moves_the_base(client: zenoh.Session) -> None:
    good = msgs.twist_bytes(0.3, 0.0)
    bad = [
        good[:12],  # truncated
        msgs.string("forward"),  # another type on the right key
        msgs.twist_bytes(math.nan, 0.0),
        msgs.twist_bytes(1e308, 0.0),
        msgs.twist_bytes(0.0, -1e308),
    ]
    before = _health(client)["ros2"]["cmd_vel"]["dropped"]
    for i in range(20):
        for j, payload in enumerate(bad):
            _cmd_vel(client, payload, 10_000 + i * 10 + j)
        time.sleep(0.05)
    assert _base(client) <= 1e-3
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        dropped = _health(client)["ros2"]["cmd_vel"]["dropped"]
        if sum(dropped.values()) - sum(before.values()) >= 100:
            break
    assert dropped.get("malformed", 0) - before.get("malformed", 0) == 60
    assert dropped.get("out_of_range", 0) - before.get("out_of_range", 0) == 40


def _trigger(session: zenoh.Session, key: str, payload: bytes, seq: int) -> zenoh.Reply:
    gid = bytes(range(16))
    replies = list(
        session.get(
            key,
            payload=payload,
            attachment=Attachment(seq, time.time_ns(), gid).encode(),
            timeout=5.0,
        )
    )
    assert len(replies) == 1
    return replies[0]


def _state(session: zenoh.Session) -> str:
    return str(_health(session)["state"])


def test_the_estop_and_reset_services_answer_as_trigger(client: zenoh.Session) -> None:
    srv_hash = msgs.type_hash(msgs.TRIGGER)
    estop = topic_key(0, "/hubotd/estop", msgs.TRIGGER, srv_hash)
    reset = topic_key(0, "/hubotd/reset", msgs.TRIGGER, srv_hash)
    reply = _trigger(client, estop, msgs.trigger_request_bytes(), 1)
    assert reply.ok is not None
    response = msgs.deserialize(reply.ok.payload.to_bytes(), msgs.TRIGGER_RESPONSE)
    assert response.success and "e-stop" in response.message
    echoed = Attachment.decode(reply.ok.attachment.to_bytes())  # type: ignore[union-attr]
    assert (echoed.sequence, echoed.gid) == (1, bytes(range(16)))  # the request's, as rmw_zenoh
    assert _state(client) == "estopped"
    # Not a Trigger request: an error reply, never silence, and a reset does nothing.
    refused = _trigger(client, reset, b"\x00\x01\x00\x00not a request at all", 2)
    assert refused.err is not None and "Trigger" in refused.err.payload.to_string()
    assert _state(client) == "estopped"
    # A wildcard that covers the service is not addressed to it.
    wild = list(client.get("0/hubotd/**", payload=msgs.trigger_request_bytes(), timeout=3.0))
    assert wild and all(r.err is not None for r in wild)
    assert _state(client) == "estopped"
    ok = _trigger(client, reset, msgs.trigger_request_bytes(), 3)
    assert ok.ok is not None
    assert msgs.deserialize(ok.ok.payload.to_bytes(), msgs.TRIGGER_RESPONSE).success
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _state(client) != "running":
        time.sleep(0.1)
    assert _state(client) == "running"
    # An older reset of this client after a newer e-stop is void (the API's order per sender).
    assert _trigger(client, estop, msgs.trigger_request_bytes(), 10).ok is not None
    late = _trigger(client, reset, msgs.trigger_request_bytes(), 9)
    assert late.ok is not None
    assert not msgs.deserialize(late.ok.payload.to_bytes(), msgs.TRIGGER_RESPONSE).success
    assert _state(client) == "estopped"
    assert _trigger(client, reset, msgs.trigger_request_bytes(), 11).ok is not None


def test_diagnostics_come_from_state_health(client: zenoh.Session) -> None:
    sample = _collect(client, "0/diagnostics/**", 1, timeout=5.0)[0]
    message = msgs.deserialize(sample.payload.to_bytes(), msgs.DIAGNOSTIC_ARRAY)
    names = [s.name for s in message.status]
    assert names[0] == "hubotd: daemon" and "hubotd: joint r_elbow" in names


# ------------------------------------------------------------------------------ topologies


def test_as_router_it_serves_ros_nodes_and_routes_between_clients(robot: Daemon) -> None:
    # Topology 1. A ROS 2 node as rmw_zenoh makes it by default (a peer) connected to the
    # daemon's listener reads the daemon's topics and is seen in the daemon's graph.
    node = zenoh.open(loopback_config("peer", connect=[robot.endpoint]))
    try:
        token = node.liveliness().declare_token("@ros2_lv/0/abcd/0/0/NN/%/%/teleop")
        assert len(_collect(node, "0/joint_states/**", 3, timeout=10.0)) >= 3
        token.undeclare()
    finally:
        node.close()
    # Two nodes in client mode (ZENOH_CONFIG_OVERRIDE='mode="client"'): the daemon routes one's
    # talk to the other. (Peers would meet each other through gossip, which the daemon, like
    # every session of this project, keeps off: docs/ros2.md, "Topologies".)
    key = topic_key(0, "/chatter", msgs.STRING, msgs.type_hash(msgs.STRING))
    a = zenoh.open(loopback_config("client", connect=[robot.endpoint]))
    b = zenoh.open(loopback_config("client", connect=[robot.endpoint]))
    try:
        got: list[str] = []
        sub = b.declare_subscriber(
            key, lambda s: got.append(msgs.deserialize(s.payload.to_bytes(), msgs.STRING).data)
        )
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            a.put(key, msgs.string("hello"))
            time.sleep(0.1)
        sub.undeclare()
        assert "hello" in got
    finally:
        a.close()
        b.close()


def test_as_a_peer_of_an_existing_router_ros_nodes_see_it(tmp_path: Path) -> None:
    # Topology 2: the robot already runs rmw_zenohd (here a plain Zenoh router, which is what
    # rmw_zenohd is); hubotd connects to it as a client, and so do its own clients.
    router_endpoint = free_endpoint()
    router = zenoh.open(loopback_config("router", listen=[router_endpoint]))
    try:
        config = tmp_path / "peer.toml"
        text = (REPO / "config" / "sim.toml").read_text()
        text = text.replace("connect = []\n", f'connect = ["{router_endpoint}"]\n', 1)
        config.write_text(text + '\n[ros2]\nenabled = true\nzenoh_mode = "client"\n')
        daemon = start_daemon(
            tmp_path, robot_id="r3", config=config, listen=(), endpoint=router_endpoint, timeout=60
        )
        try:
            node = zenoh.open(loopback_config("peer", connect=[router_endpoint]))
            try:
                samples = _collect(node, "0/joint_states/**", 3, timeout=15.0)
                assert len(samples) >= 3
                assert any(parse_token(t).node == "hubotd" for t in _tokens(node))
                # hubot reaches the daemon through the router too.
                assert _health(node, "r3")["ros2"]["node"] == "/hubotd"
            finally:
                node.close()
        finally:
            stop(daemon.proc, timeout=15)
    finally:
        router.close()


def test_without_the_face_nothing_of_ros_is_declared(tmp_path: Path) -> None:
    daemon = start_daemon(tmp_path, robot_id="r4", timeout=60)
    try:
        with daemon.session() as session:
            assert _tokens(session) == []
            assert _collect(session, "0/**", 1, timeout=1.5) == []
            assert list(session.liveliness().get("@ros2_lv/**", timeout=1.0)) == []
            assert "ros2" not in _health(session, "r4")
    finally:
        stop(daemon.proc, timeout=15)
