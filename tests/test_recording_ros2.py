"""The ``ros2`` recording profile: a file ROS 2 tools read, checked with the readers they use.

A real session (``hubotd run --sim --record DIR --record-profile ros2``, with ``hubot record
--profile ros2`` beside it) is read back through the ``mcap`` library with mcap-ros2-support's
``DecoderFactory`` (what the mcap tools and Foxglove do with a ROS 2 file), and every message
again with rosbags' own ``deserialize_cdr``: the two must agree with each other and with the
JSON the session published (kept in the file as ``/hubotd/<topic>``). The translator is also fed
by hand, bad payloads included, through the real recorder and files; and the configuration's
``[record] profile`` and ``--record-profile`` are checked with what they refuse. Every channel's
``offered_qos_profiles`` metadata (what ``ros2 bag play`` reads to latch a topic) is read as
YAML (with PyYAML when it is installed, else line by line) and again with rosbags' reader of
rosbag2's QoS text.
"""

from __future__ import annotations

import base64
import json
import math
import signal
import subprocess
import time
from collections import defaultdict
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.interfaces import QosDurability, QosHistory, QosLiveliness, QosReliability
from rosbags.rosbag2.metadata import parse_qos
from support import NotifySocket, free_port, start
from support import client as _client
from test_record_session import HUBOT, _ask, _wait_for
from test_recording import (
    config_with_record,  # noqa: F401 - a fixture, used by its name
    mcap_files,
    wait_for,
)

from hubotd import resources
from hubotd.cli.hubotd import main as hubotd_main
from hubotd.config import load_config, sim_config_path
from hubotd.drivers.errors import ConfigError
from hubotd.perception.sources import encode_frame
from hubotd.planning.frames import UrdfTransforms
from hubotd.protocol import ros2_msgs as msgs
from hubotd.recording.channels import schema_for
from hubotd.recording.profiles import Translator
from hubotd.recording.recorder import McapOutput, Recorder, RecordSettings
from hubotd.recording.ros2_profile import ros_topic

try:
    import yaml
except ImportError:  # not a dependency: the text is then checked line by line
    yaml = None

# Zenoh sessions here are built by hubotd.api.session.loopback_config (support.client and the
# daemon's own): multicast and gossip scouting off, 127.0.0.1 endpoints only (the network rule).

FRAMES = UrdfTransforms()
MOVABLE = set(FRAMES.movable)
FIXED = [t for t in FRAMES.transforms({}) if t.joint not in MOVABLE]


@pytest.fixture
def notify(tmp_path: Path) -> Iterator[NotifySocket]:
    sock = NotifySocket(tmp_path / "notify.sock")
    yield sock
    sock.close()


def read_ros2(path: Path) -> dict[str, Any]:
    """The file through the mcap library and mcap-ros2-support: the header's profile, the
    summary's schemas and channels, and per topic its (log time, CDR bytes, decoded, schema
    name) in log-time order."""
    by_topic: dict[str, list[tuple[int, bytes, Any, str]]] = defaultdict(list)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        summary = reader.get_summary()
        assert summary is not None
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema is not None
            by_topic[channel.topic].append((message.log_time, message.data, decoded, schema.name))
            assert message.publish_time == message.log_time
    return {
        "profile": header.profile,
        "schemas": {s.encoding for s in summary.schemas.values()},
        "encodings": {c.message_encoding for c in summary.channels.values()},
        "topics": by_topic,
    }


#: The keys of one profile in rosbag2's YAML, in its order (rosbag2_storage's
#: convert<rclcpp::QoS>::encode, Jazzy).
QOS_KEYS = [
    "history", "depth", "reliability", "durability", "deadline", "lifespan", "liveliness",
    "liveliness_lease_duration", "avoid_ros_namespace_conventions",
]  # fmt: skip
#: RMW_DURATION_INFINITE (rmw/time.h).
INFINITE = {"sec": 9223372036, "nsec": 854775807}
LATCHED = ("/tf_static", "/robot_description")


def offered_qos(path: Path) -> dict[str, dict[str, str]]:
    """Each channel's metadata, by topic, from the file's summary (the mcap library's reader)."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {c.topic: dict(c.metadata) for c in summary.channels.values()}


def check_offered_qos(path: Path) -> set[str]:
    """Every channel offers what ``ros2 bag play`` needs: the latched topics transient local,
    depth 1; every other volatile, keep last 10; all reliable, with infinite durations and
    automatic liveliness (what the ROS 2 face offers). Read as YAML, then by rosbags. The
    topics checked."""
    channels = offered_qos(path)
    for topic, metadata in channels.items():
        assert list(metadata) == ["offered_qos_profiles"], topic
        text = metadata["offered_qos_profiles"]
        latched = topic in LATCHED
        durability, depth = ("transient_local", 1) if latched else ("volatile", 10)
        if yaml is not None:
            (profile,) = yaml.safe_load(text)
            assert list(profile) == QOS_KEYS, topic
            assert profile == {
                "history": "keep_last", "depth": depth, "reliability": "reliable",
                "durability": durability, "deadline": INFINITE, "lifespan": INFINITE,
                "liveliness": "automatic", "liveliness_lease_duration": INFINITE,
                "avoid_ros_namespace_conventions": False,
            }, topic  # fmt: skip
        else:
            lines = text.splitlines()
            assert lines[0] == "- history: keep_last", topic
            assert f"  durability: {durability}" in lines and f"  depth: {depth}" in lines
            assert "  reliability: reliable" in lines and "  liveliness: automatic" in lines
            assert [line.split(":")[0].strip("- ") for line in lines if not line.startswith(
                "    ")] == QOS_KEYS  # fmt: skip
        # rosbags' reader of rosbag2's QoS text reads the same profile.
        (qos,) = parse_qos(text)
        assert (qos.history, qos.depth, qos.reliability, qos.liveliness) == (
            QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE, QosLiveliness.AUTOMATIC,
        )  # fmt: skip
        assert qos.durability == (
            QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE
        ), topic
        assert tuple(qos.deadline) == tuple(qos.lifespan) == tuple(INFINITE.values())
    return set(channels)


def stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def same_floats(got: Any, want: list[float]) -> bool:
    """Equal element by element, NaN equal to NaN (an unknown value stays unknown)."""
    got = [float(g) for g in got]
    return len(got) == len(want) and all(
        (math.isnan(g) and math.isnan(w)) or g == w for g, w in zip(got, want, strict=True)
    )


def rosbags(data: bytes, ros_type: str) -> Any:
    """rosbags' own reading of a message's CDR (the library that wrote it, read back)."""
    return msgs.typestore().deserialize_cdr(data, ros_type)


def check_rosbags_agrees(topics: dict[str, list[tuple[int, bytes, Any, str]]]) -> None:
    """Every message, decoded by rosbags, says what mcap-ros2-support decoded."""
    for topic, rows in topics.items():
        for _t, data, decoded, ros_type in rows:
            theirs = rosbags(data, ros_type)
            if ros_type == msgs.JOINT_STATE:
                assert list(theirs.name) == list(decoded.name), topic
                assert same_floats(theirs.position, list(decoded.position)), topic
                assert stamp_ns(theirs.header) == stamp_ns(decoded.header)
            elif ros_type == msgs.TF_MESSAGE:
                assert [
                    (t.header.frame_id, t.child_frame_id, t.transform.translation.x,
                     t.transform.rotation.w, stamp_ns(t.header))
                    for t in theirs.transforms
                ] == [
                    (t.header.frame_id, t.child_frame_id, t.transform.translation.x,
                     t.transform.rotation.w, stamp_ns(t.header))
                    for t in decoded.transforms
                ], topic  # fmt: skip
            elif ros_type == msgs.STRING:
                assert theirs.data == decoded.data, topic
            elif ros_type == msgs.ODOMETRY:
                assert theirs.pose.pose.position.x == decoded.pose.pose.position.x
                assert theirs.twist.twist.angular.z == decoded.twist.twist.angular.z
                assert theirs.child_frame_id == decoded.child_frame_id
            elif ros_type == msgs.DIAGNOSTIC_ARRAY:
                assert [(s.level, s.name, s.message) for s in theirs.status] == [
                    (s.level, s.name, s.message) for s in decoded.status
                ]
            else:
                assert ros_type == "sensor_msgs/msg/CompressedImage", ros_type
                assert bytes(theirs.data) == bytes(decoded.data)


def check_joint_states_match_the_json(topics: dict[str, Any]) -> list[dict[str, Any]]:
    """Each /joint_states is its state/joints JSON message (the one at the same log time, the
    same cycle): the same names in the same order, the same positions; its stamp is the log
    time. The JSON messages, in order."""
    states = topics["/joint_states"]
    published = [(t, json.loads(d.data)) for t, _, d, _ in topics["/hubotd/state/joints"]]
    assert len(states) == len(published) > 0
    for (t, _, js, _), (t_json, obj) in zip(states, published, strict=True):
        assert t == t_json and stamp_ns(js.header) == t
        assert list(js.name) == list(obj["joints"])
        want = [obj["joints"][n]["position"] for n in js.name]
        assert same_floats(js.position, [math.nan if w is None else w for w in want])
    return [obj for _, obj in published]


def check_tf(topics: dict[str, Any], last_joints: dict[str, Any]) -> None:
    """/tf_static: the fixed joints, once; /tf: the movable joints (as UrdfTransforms computes
    them from the JSON positions) with each state/joints, odom → base_link with each
    state/base; every stamp the message's log time."""
    ((t0, _, static, _),) = topics["/tf_static"]
    assert sorted((x.header.frame_id, x.child_frame_id) for x in static.transforms) == sorted(
        (f.parent, f.child) for f in FIXED
    )
    assert all(stamp_ns(x.header) == t0 for x in static.transforms)
    movable_children = {t.child for t in FRAMES.transforms({}) if t.joint in MOVABLE}
    joint_tfs = [r for r in topics["/tf"] if r[2].transforms[0].child_frame_id != "base_link"]
    base_tfs = [r for r in topics["/tf"] if r[2].transforms[0].child_frame_id == "base_link"]
    assert len(joint_tfs) == len(topics["/joint_states"])
    for t, _, tf, _ in joint_tfs:
        assert {x.child_frame_id for x in tf.transforms} == movable_children
        assert all(stamp_ns(x.header) == t for x in tf.transforms)
    # The last one is the URDF's transforms at the last published positions.
    positions = {n: s["position"] for n, s in last_joints["joints"].items() if n in MOVABLE}
    want = {f.child: f for f in FRAMES.transforms(positions) if f.joint in MOVABLE}
    for x in joint_tfs[-1][2].transforms:
        f = want[x.child_frame_id]
        assert x.header.frame_id == f.parent
        r = x.transform.rotation
        assert (r.x, r.y, r.z, r.w) == pytest.approx(f.rotation, abs=1e-12)
        v = x.transform.translation
        assert (v.x, v.y, v.z) == pytest.approx(f.translation, abs=1e-12)
    bases = [(t, json.loads(d.data)) for t, _, d, _ in topics["/hubotd/state/base"]]
    assert len(base_tfs) == len(topics["/odom"]) == len(bases) > 0
    for (t, _, tf, _), (t_odom, _, odom, _), (t_json, b) in zip(
        base_tfs, topics["/odom"], bases, strict=True
    ):
        assert t == t_odom == t_json == stamp_ns(odom.header)
        (x,) = tf.transforms
        assert (x.header.frame_id, x.child_frame_id) == ("odom", "base_link")
        assert (x.transform.translation.x, x.transform.translation.y) == (b["x"], b["y"])
        assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (b["x"], b["y"])
        assert odom.twist.twist.linear.x == b["v"] and odom.twist.twist.angular.z == b["w"]
        assert x.transform.rotation.z == pytest.approx(math.sin(b["yaw"] / 2), abs=1e-12)


# --------------------------------------------------------------------------- a real session


def test_a_ros2_session_reads_back_with_the_ros2_readers(
    tmp_path: Path, notify: NotifySocket
) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rec_dir = tmp_path / "rec"
    args = ["run", "--sim", "--db", str(tmp_path / "k.db"), "--zenoh-listen", endpoint]
    proc = start([*args, "--record", str(rec_dir), "--record-profile", "ros2"], tmp_path, notify)
    client_file = tmp_path / "client.mcap"
    client: subprocess.Popen[str] | None = None
    try:
        assert notify.wait_for("READY=1", 60), notify.messages
        client = subprocess.Popen(
            [HUBOT, "--connect", endpoint, "record", "--out", str(client_file), "--profile",
             "ros2"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        session = _client(endpoint)
        try:
            _wait_for(client_file.exists, 30, "hubot record made no file")
            time.sleep(1.0)  # its subscription is up
            _ask(session, "hubot/hubot/cmd/joints", {"goals": {"r_shoulder_pitch": 0.6}})
            _ask(session, "hubot/hubot/cmd/base", {"v": 0.1, "w": 0.2})
            time.sleep(2.5)  # the arm moves, the base turns, two health reports go by
            _ask(session, "hubot/hubot/cmd/base", {"v": 0.0, "w": 0.0})
            time.sleep(0.5)
        finally:
            session.close()
        client.send_signal(signal.SIGINT)
        out, _ = client.communicate(timeout=30)
        assert client.returncode == 0, out
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        for p in (client, proc):
            if p is not None and p.poll() is None:
                p.kill()

    (path,) = mcap_files(rec_dir)
    f = read_ros2(path)
    # Nothing a ROS tool cannot read: the ROS 2 profile, ros2msg schemas, CDR messages.
    assert f["profile"] == "ros2"
    assert f["schemas"] == {"ros2msg"} and f["encodings"] == {"cdr"}
    topics = f["topics"]
    for topic in ("/joint_states", "/tf", "/tf_static", "/robot_description", "/odom",
                  "/diagnostics", "/hubotd/state/joints", "/hubotd/cmd/joints",
                  "/hubotd/daemon/commands", "/hubotd/raw/dxl", "/hubotd/raw/can"):  # fmt: skip
        assert topics.get(topic), f"no {topic} in {sorted(topics)}"

    ((_, _, description, _),) = topics["/robot_description"]
    assert "<robot" in description.data
    assert description.data == resources.urdf().read_text(encoding="utf-8")

    published = check_joint_states_match_the_json(topics)
    moved = [obj["joints"]["r_shoulder_pitch"]["position"] for obj in published]
    assert max(moved) > 0.3  # the arm really moved while it was recorded
    assert [obj["cycle"] for obj in published] == sorted(obj["cycle"] for obj in published)
    check_tf(topics, published[-1])
    assert max(r[2].pose.pose.position.x for r in topics["/odom"]) > 0.0  # the base drove

    # /diagnostics: the daemon's state, then the diagnostics, then one status per joint.
    healths = [json.loads(d.data) for _, _, d, _ in topics["/hubotd/state/health"]]
    assert len(topics["/diagnostics"]) == len(healths) >= 2
    for (_, _, array, _), health in zip(topics["/diagnostics"], healths, strict=True):
        names = [s.name for s in array.status]
        assert names[0] == "hubotd: daemon" and array.status[0].message == health["state"]
        assert names[1 : 1 + len(health["diagnostics"])] == [
            f"hubotd: {d['code']}" for d in health["diagnostics"]
        ]
        assert {n for n in names if n.startswith("hubotd: joint ")} == {
            f"hubotd: joint {j}" for j in health["joints"]
        }
    # Nothing was dropped, nothing failed to translate (the daemon says so in its health).
    assert healths[-1]["recording"]["dropped"] == 0
    assert healths[-1]["recording"]["untranslated"] == 0

    check_rosbags_agrees(topics)
    assert set(LATCHED) | {"/joint_states", "/hubotd/raw/dxl"} <= check_offered_qos(path)

    # The client's recording: the same profile, of what a client sees (no queries, no bytes).
    c = read_ros2(client_file)
    assert c["profile"] == "ros2" and c["encodings"] == {"cdr"}
    assert {"/joint_states", "/tf", "/tf_static", "/robot_description", "/odom"} <= set(c["topics"])
    assert not [t for t in c["topics"] if t.startswith(("/hubotd/cmd/", "/hubotd/raw/"))]
    check_joint_states_match_the_json(c["topics"])
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["profile"] == "ros2" and summary["untranslated"] == 0
    check_rosbags_agrees(c["topics"])
    assert set(LATCHED) <= check_offered_qos(client_file)


# --------------------------------------------------------------------------- by hand


def joints_json(cycle: int, positions: dict[str, float | None]) -> bytes:
    joints = {
        n: {"position": p, "velocity": 0.5, "effort": None, "temperature": None,
            "stale": False, "fault": None, "goal": p}
        for n, p in positions.items()
    }  # fmt: skip
    return json.dumps({"t": cycle / 100, "cycle": cycle, "joints": joints}).encode()


def test_the_translation_of_what_the_recorder_was_given(tmp_path: Path) -> None:
    recorder = Recorder(RecordSettings(tmp_path, profile="ros2", flush_s=0.2)).start()
    given: list[bytes] = []
    for cycle in range(0, 40, 2):
        positions: dict[str, float | None] = {
            "r_elbow": 0.02 * cycle,
            "head_pan": -0.01 * cycle,
            "wheel_left": 0.1 * cycle,
            "not_in_the_urdf": 1.5,
            "r_shoulder_pitch": None if cycle == 10 else 0.3,  # unknown once: NaN, kept at 0.3
        }
        given.append(joints_json(cycle, positions))
        recorder.record("state/joints", given[-1])
    recorder.record("state/base", b'{"t": 1.0, "x": 0.5, "y": -0.25, "yaw": 1.0, "v": 0.1, "w": 0}')
    health = {
        "state": "estopped", "mode": "manual", "loop": {"rate_hz": 99.5, "overruns": 3},
        "diagnostics": [{"code": "loop_slow", "level": "warning", "message": "the loop is slow"}],
        "joints": {"r_elbow": {"fault": "overload", "stale": False, "temperature": 41.0},
                   "head_pan": {"fault": None, "stale": True, "temperature": None}},
    }  # fmt: skip
    recorder.record_object("state/health", health)
    rgb = np.zeros((24, 32, 3), dtype=np.uint8)
    rgb[4:12, 8:20] = (20, 40, 220)
    jpeg = encode_frame(rgb, "jpeg")
    recorder.record_object(
        "camera/head",
        {"t": 1.0, "cycle": 100, "frame_id": "camera_link", "format": "jpeg",
         "data": base64.b64encode(jpeg).decode()},
    )  # fmt: skip
    recorder.record_object("trial/events", {"t": 1.0, "event": "started", "trial": 1})
    recorder.record_object("raw/1st bus.x", {"t": 1.0, "dir": "tx", "data": "ff"})
    # What cannot be translated: counted and skipped, the writer goes on.
    recorder.record("state/joints", b"not json")  # no /joint_states; its text is kept
    recorder.record("state/joints", b'{"joints": {"r_elbow": {"position": "high"}}}')
    recorder.record("state/base", b'{"x": 1.0}')  # no odometry without y, yaw, v, w
    recorder.record("state/base", b'{"x": 1e400, "y": 0, "yaw": 0, "v": 0, "w": 0}')
    recorder.record("camera/head", b'{"data": "not base64!"}')
    recorder.record("state/mode", b"\xff\xfe not utf-8")  # no String either
    recorder.record_object("state/joints", json.loads(given[-1]))  # and after them, as before
    recorder.close()
    stats = recorder.stats()
    assert stats["failed"] is None and stats["dropped"] == 0
    assert stats["untranslated"] == 6 and stats["written"] == 25 + 6 + 1

    (path,) = mcap_files(tmp_path)
    f = read_ros2(path)
    assert f["profile"] == "ros2" and f["schemas"] == {"ros2msg"} and f["encodings"] == {"cdr"}
    topics = f["topics"]
    states = topics["/joint_states"]
    assert len(states) == 21
    for (_, _, js, _), data in zip(states, [*given, given[-1]], strict=True):
        obj = json.loads(data)
        assert list(js.name) == list(obj["joints"])
        want = [
            math.nan if s["position"] is None else s["position"] for s in obj["joints"].values()
        ]
        assert same_floats(js.position, want)
        assert same_floats(js.velocity, [0.5] * len(want))
        assert all(math.isnan(e) for e in js.effort)  # null: unknown
    # A joint reported unknown keeps its last position on /tf; one not in the URDF is no frame.
    tf_of_cycle_10 = topics["/tf"][5][2]
    by_child = {x.child_frame_id: x for x in tf_of_cycle_10.transforms}
    (pitch,) = [
        t for t in FRAMES.transforms({"r_shoulder_pitch": 0.3}) if t.joint == "r_shoulder_pitch"
    ]
    assert by_child[pitch.child].transform.rotation.w == pytest.approx(pitch.rotation[3])
    assert len(by_child) == len(MOVABLE)
    # The base: /odom and odom → base_link.
    (odom,) = [r[2] for r in topics["/odom"]]
    assert (odom.pose.pose.position.x, odom.pose.pose.position.y) == (0.5, -0.25)
    assert odom.pose.pose.orientation.z == pytest.approx(math.sin(0.5))
    assert (odom.header.frame_id, odom.child_frame_id) == ("odom", "base_link")
    # /diagnostics: an e-stopped daemon is an error; a fault, an error; a stale joint, stale.
    ((_, _, array, _),) = topics["/diagnostics"]
    status = {s.name: s for s in array.status}
    assert [s.name for s in array.status] == [
        "hubotd: daemon", "hubotd: loop_slow", "hubotd: joint r_elbow", "hubotd: joint head_pan",
    ]  # fmt: skip
    daemon = status["hubotd: daemon"]
    assert (daemon.level, daemon.message) == (msgs.ERROR, "estopped")
    assert {(v.key, v.value) for v in daemon.values} == {
        ("rate_hz", "99.5"), ("overruns", "3"), ("mode", "manual"),
    }  # fmt: skip
    assert (status["hubotd: loop_slow"].level, status["hubotd: loop_slow"].message) == (
        msgs.WARN, "the loop is slow",
    )  # fmt: skip
    elbow = status["hubotd: joint r_elbow"]
    assert (elbow.level, elbow.message, elbow.hardware_id) == (msgs.ERROR, "overload", "r_elbow")
    assert {(v.key, v.value) for v in elbow.values} == {("temperature", "41.0")}
    assert status["hubotd: joint head_pan"].level == msgs.STALE
    # The camera frame: its JPEG bytes as they were, on the image_transport topic.
    ((_, _, image, _),) = topics["/head_camera/image_raw/compressed"]
    assert bytes(image.data) == jpeg and image.format == "jpeg"
    assert image.header.frame_id == "camera_link"
    # The JSON text of every message but the camera's, the bus's odd name made a ROS name.
    assert ros_topic("raw/1st bus.x") == "/hubotd/raw/_1st_bus_x"
    (raw,) = topics["/hubotd/raw/_1st_bus_x"]
    assert json.loads(raw[2].data) == {"t": 1.0, "dir": "tx", "data": "ff"}
    assert [d.data for _, _, d, _ in topics["/hubotd/state/joints"]][20:22] == [
        "not json", '{"joints": {"r_elbow": {"position": "high"}}}',
    ]  # fmt: skip
    assert "/hubotd/camera/head" not in topics and "/hubotd/state/mode" not in topics
    # Each file opens with the URDF and the fixed joints.
    assert len(topics["/robot_description"]) == len(topics["/tf_static"]) == 1
    check_rosbags_agrees(topics)


@pytest.mark.parametrize("with_yaml", [True, False], ids=["pyyaml", "text"])
def test_every_channel_offers_the_qos_ros2_bag_play_replays(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, with_yaml: bool
) -> None:
    if with_yaml and yaml is None:
        pytest.skip("PyYAML is not installed: the text is checked line by line")
    if not with_yaml:
        monkeypatch.setitem(globals(), "yaml", None)  # the check without PyYAML
    for profile in ("ros2", "json"):
        recorder = Recorder(RecordSettings(tmp_path / profile, profile=profile)).start()
        recorder.record("state/joints", joints_json(1, {"r_elbow": 0.1}))
        recorder.record("state/base", b'{"t": 1, "x": 0, "y": 0, "yaw": 0, "v": 0, "w": 0}')
        recorder.record_object("state/health", {"state": "running", "joints": {}})
        recorder.record_object("trial/events", {"t": 1.0, "event": "started", "trial": 1})
        recorder.close()
    (ros2,) = mcap_files(tmp_path / "ros2")
    assert check_offered_qos(ros2) == {
        "/robot_description", "/tf_static", "/joint_states", "/tf", "/odom", "/diagnostics",
        "/hubotd/state/joints", "/hubotd/state/base", "/hubotd/state/health",
        "/hubotd/trial/events",
    }  # fmt: skip
    # The text is the one rosbag2 writes, byte for byte in the latched case (yaml-cpp's block
    # style, no final newline).
    assert offered_qos(ros2)["/tf_static"]["offered_qos_profiles"] == (
        "- history: keep_last\n  depth: 1\n  reliability: reliable\n"
        "  durability: transient_local\n"
        "  deadline:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  lifespan:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  liveliness: automatic\n"
        "  liveliness_lease_duration:\n    sec: 9223372036\n    nsec: 854775807\n"
        "  avoid_ros_namespace_conventions: false"
    )
    # A JSON recording's channels have no metadata: its files are as before.
    (plain,) = mcap_files(tmp_path / "json")
    channels = offered_qos(plain)
    assert "state/joints" in channels and all(m == {} for m in channels.values())


def test_every_file_of_a_rotation_begins_with_the_model(tmp_path: Path) -> None:
    settings = RecordSettings(tmp_path, profile="ros2", max_file_s=0.3, flush_s=0.05)
    recorder = Recorder(settings).start()
    start_at = time.monotonic()
    cycle = 0
    while time.monotonic() - start_at < 1.2:
        recorder.record("state/joints", joints_json(cycle, {"r_elbow": 0.001 * cycle}))
        cycle += 1
        time.sleep(0.01)
    recorder.close()
    files = mcap_files(tmp_path)
    assert len(files) >= 2
    total = 0
    for path in files:
        topics = read_ros2(path)["topics"]
        # Each file is whole on its own: a viewer opening any one has the model.
        assert len(topics["/robot_description"]) == len(topics["/tf_static"]) == 1
        first_state = topics["/joint_states"][0][0]
        assert topics["/tf_static"][0][0] <= first_state
        total += len(topics["/joint_states"])
    assert total == cycle


def test_tf_from_two_racing_topics_keeps_its_log_times_and_stamps_equal(tmp_path: Path) -> None:
    # A client's Zenoh callbacks may hand state/base over before a state/joints stamped a little
    # earlier: /tf, fed by both, stays in log-time order, and each stamp is its log time.
    out = McapOutput(RecordSettings(tmp_path, profile="ros2"))
    base = b'{"t": 1.0, "x": 0.5, "y": 0.0, "yaw": 0.0, "v": 0.0, "w": 0.0}'
    start_ns = 1_700_000_000 * 10**9
    out.write("state/base", start_ns + 2000, base, schema_for("state/base"))
    out.write(
        "state/joints",
        start_ns + 1000,
        joints_json(1, {"r_elbow": 0.1}),
        schema_for("state/joints"),
    )
    out.write(
        "state/joints",
        start_ns + 3000,
        joints_json(2, {"r_elbow": 0.2}),
        schema_for("state/joints"),
    )
    out.close()
    (path,) = mcap_files(tmp_path)
    tf = read_ros2(path)["topics"]["/tf"]
    assert [t for t, _, _, _ in tf] == [start_ns + 2000, start_ns + 2000, start_ns + 3000]
    assert all(stamp_ns(x.header) == t for t, _, m, _ in tf for x in m.transforms)
    states = read_ros2(path)["topics"]["/joint_states"]
    assert [stamp_ns(m.header) for _, _, m, _ in states] == [start_ns + 1000, start_ns + 3000]


class Exploding(Translator):
    """A translator that fails on every message: the recorder's own boundary, as a full disk
    is in tests/test_recording.py."""

    def translate(self, topic: str, t_ns: int, data: bytes, schema: Any) -> list[Any]:
        raise RuntimeError("a translator's bug")


def test_a_translator_that_raises_never_stops_the_writer(tmp_path: Path) -> None:
    recorder = Recorder(RecordSettings(tmp_path, profile="ros2"))
    assert recorder.mcap is not None
    recorder.mcap.profile = Exploding()
    recorder.start()
    for i in range(10):
        recorder.record("state/joints", joints_json(i, {"r_elbow": 0.1}))
    wait_for(lambda: recorder.stats()["untranslated"] == 10, what="ten skipped")
    recorder.close()
    stats = recorder.stats()
    assert stats["failed"] is None and stats["written"] == 10 and stats["dropped"] == 0
    (path,) = mcap_files(tmp_path)
    assert read_ros2(path)["topics"] == {}  # a whole file, with nothing in it


# --------------------------------------------------------------------------- the configuration


def test_the_record_profile_in_the_file_and_on_the_command_line(
    tmp_path: Path,
    config_with_record: Callable[[str], Path],  # noqa: F811 - the fixture imported above
) -> None:
    ros2 = load_config(config_with_record('directory = "rec"\nprofile = "ros2"\n'))
    assert ros2.record == RecordSettings(directory=tmp_path / "rec", profile="ros2")
    assert load_config(config_with_record('directory = "rec"\n')).record == RecordSettings(
        directory=tmp_path / "rec", profile="json"
    )
    plain = load_config(sim_config_path())
    cli = plain.override(record=tmp_path / "cli", record_profile="ros2").record
    assert cli == RecordSettings(directory=tmp_path / "cli", profile="ros2")
    # --record-profile changes the file's profile and keeps its other keys.
    assert ros2.override(record_profile="json").record == RecordSettings(
        directory=tmp_path / "rec", profile="json"
    )
    # Without a recording to files there is nothing for a profile to shape: refused, in words.
    with pytest.raises(ConfigError, match=r"--record-profile ros2: nothing is recorded"):
        plain.override(record_profile="ros2")
    with pytest.raises(ConfigError, match=r"--record-profile 'cdr': expected one of json, ros2"):
        plain.override(record=tmp_path / "cli", record_profile="cdr")
    with pytest.raises(ValueError, match="record profile 'cdr'"):
        RecordSettings(directory=None, profile="cdr")


def test_a_bad_record_profile_is_one_clear_line(
    config_with_record: Callable[[str], Path],  # noqa: F811 - the fixture imported above
) -> None:
    path = config_with_record('directory = "rec"\nprofile = "rosbag"\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).splitlines() == [
        f'{path}: record.profile = "rosbag": expected "json" or "ros2"'
    ]


def test_run_refuses_a_record_profile_without_a_recording(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert hubotd_main(["run", "--sim", "--record-profile", "ros2"]) == 2
    err = capsys.readouterr().err
    assert "--record-profile ros2: nothing is recorded to files" in err
