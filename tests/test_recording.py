"""The session recorder (issue 18): real MCAP files, real candump logs, real python-can.

Everything here goes through :class:`hubotd.recording.recorder.Recorder` and its writer thread
into files on disk, and is read back twice: with :func:`hubotd.recording.reader.read_recording`
and independently with the ``mcap`` library's own reader (candump logs with python-can's
``LogReader``). Nothing of the recorder is mocked; the one stand-in is an :class:`Output` that
fails like a full disk, which is the recorder's own boundary. Waits poll with generous timeouts;
no test asserts a wall-clock duration.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections import Counter, defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any

import can
import pytest
from mcap.reader import make_reader

from hubotd.config import load_config, sim_config_path
from hubotd.drivers.cansimple import frame_to_message, message_to_frame
from hubotd.drivers.errors import ConfigError
from hubotd.planning.frames import UrdfTransforms
from hubotd.planning.kinematics import URDF_PATH
from hubotd.protocol import cansimple as cs
from hubotd.protocol import dynamixel as dx
from hubotd.recording.channels import schema_for
from hubotd.recording.reader import Recording, iter_files, read_recording
from hubotd.recording.recorder import Recorder, RecordSettings
from hubotd.service.daemon import MoveJoints

REPO = Path(__file__).resolve().parents[1]


def wait_for(done: Callable[[], bool], timeout: float = 30.0, what: str = "") -> None:
    """Poll ``done`` until it holds; fail after ``timeout`` s (generous: a loaded machine)."""
    deadline = time.monotonic() + timeout
    while not done():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout:g} s waiting for {what or done}")
        time.sleep(0.01)


@dataclass(frozen=True, slots=True)
class TrialEvent:
    """A frozen dataclass, as the learning loop's events are."""

    t: float
    event: str
    trial: int
    scores: tuple[int, ...]


#: The channels a JSON recording adds of its own, for a viewer: the robot's frames and model.
OWN = ("/tf", "/robot_description")


def recorded(rec: Recording) -> dict[str, int]:
    """Message count per topic of what was recorded, without the file's own channels."""
    return {t: n for t, n in rec.topics().items() if t not in OWN}


def mcap_files(directory: Path) -> list[Path]:
    return list(iter_files(directory))


def read_all(directory: Path) -> list[Recording]:
    return [read_recording(p) for p in mcap_files(directory)]


def read_with_mcap(path: Path) -> dict[str, Any]:
    """The file through the mcap library alone: messages in file order, with their schema and
    channel, and the summary's statistics."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        rows = list(reader.iter_messages(log_time_order=False))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    assert summary is not None and summary.statistics is not None
    return {"rows": rows, "summary": summary, "metadata": metadata}


# --------------------------------------------------------------------------- 1. round trip


def test_round_trip_every_topic_through_both_readers(tmp_path: Path) -> None:
    settings = RecordSettings(directory=tmp_path / "rec", flush_s=0.2)
    recorder = Recorder(settings, metadata={"robot_id": "hubot", "sim": "true"}).start()
    expected: Counter[str] = Counter()

    # JSON bytes, as the API publishes them.
    for i in range(50):
        joints = {"r_elbow": {"position": 0.01 * i, "velocity": 0.0, "effort": 0.0,
                              "temperature": None, "stale": False, "fault": None}}  # fmt: skip
        recorder.record("state/joints", json.dumps({"t": i / 50, "cycle": 2 * i,
                                                    "joints": joints}).encode())  # fmt: skip
        expected["state/joints"] += 1
    for i in range(20):
        recorder.record("state/base", json.dumps({"t": i / 50, "x": 0.0, "y": 0.0, "yaw": 0.0,
                                                  "v": 0.0, "w": 0.1}).encode())  # fmt: skip
        expected["state/base"] += 1
    # Objects: a frozen dataclass, and a command whose waypoints are a tuple of mappings.
    for i in range(7):
        recorder.record_object("trial/events", TrialEvent(i * 0.5, "scored", i, (3, 4)))
        expected["trial/events"] += 1
    command = MoveJoints((MappingProxyType({"r_elbow": 1.2}), {"r_elbow": 0.2, "l_elbow": 0.3}))
    for cycle in range(5):
        recorder.record_object(
            "daemon/commands",
            {"cycle": cycle, "t": cycle / 100, "command": "MoveJoints",
             "waypoints": command.waypoints},
        )  # fmt: skip
        expected["daemon/commands"] += 1
    recorder.record_object(
        "cmd/joints",
        {"t": 1.0, "key": "cmd/joints", "user": None, "zid": None,
         "request": {"goals": {"head_pan": 0.1}}, "ok": True, "error": None},
    )  # fmt: skip
    expected["cmd/joints"] += 1

    # A Dynamixel bus: a Ping out, the status back in two chunks, then three more pings.
    dxl = recorder.dynamixel_tap("dxl")
    status = dx.encode_status(7, 0, bytes([0x06, 0x04, 0x26]))  # XM430-W350, firmware 38
    dxl("tx", dx.Ping(7).encode())
    dxl("rx", status[:5])  # no whole packet yet
    dxl("rx", status[5:])
    for dxl_id in (1, 2, 3):
        dxl("tx", dx.Ping(dxl_id).encode())
    expected["raw/dxl"] += 6

    # A CAN bus: a velocity goal out, an encoder estimate in.
    can_tap = recorder.can_tap("can")
    can_tap("tx", frame_to_message(cs.encode(1, cs.SetInputVel(1.5, 0.0))))
    can_tap("rx", frame_to_message(cs.encode(1, cs.EncoderEstimates(0.25, -1.0))))
    expected["raw/can"] += 2

    recorder.close()
    stats = recorder.stats()
    total = sum(expected.values())
    assert stats["written"] == total and stats["dropped"] == 0 and stats["failed"] is None
    (path,) = mcap_files(tmp_path / "rec")
    assert stats["files"] == 1 and stats["file"] == str(path)

    # Our reader.
    rec = read_recording(path)
    assert not rec.truncated
    assert recorded(rec) == dict(expected)
    topics = rec.topics()  # and the file's own: the URDF once, the frames of state/joints
    assert topics["/robot_description"] == 1 and 1 <= topics["/tf"] <= expected["state/joints"]
    assert rec.metadata["hubotd"] == {"robot_id": "hubot", "sim": "true", "file_seq": "1"}
    kinds = {"raw/dxl": "dxl", "raw/can": "can"}
    assert rec.schemas == {topic: schema_for(topic, kinds.get(topic))[0] for topic in topics}

    # The mcap library's own reader, independently.
    m = read_with_mcap(path)
    counts: Counter[str] = Counter()
    last_time: dict[str, int] = {}
    by_topic: dict[str, list[Any]] = defaultdict(list)
    for schema, channel, message in m["rows"]:
        assert schema is not None and schema.encoding == "jsonschema"
        assert channel.message_encoding == "json"
        body = json.loads(schema.data)
        assert body["$schema"].startswith("https://json-schema.org/")
        obj = json.loads(message.data)  # every message is one JSON object
        assert isinstance(obj, dict)
        for key in body.get("required", ()):
            assert key in obj, f"{channel.topic}: {key!r} missing from {obj}"
        assert message.log_time >= last_time.get(channel.topic, 0)  # non-decreasing
        assert message.publish_time == message.log_time
        last_time[channel.topic] = message.log_time
        counts[channel.topic] += 1
        by_topic[channel.topic].append(obj)
    assert counts == Counter(topics)
    stats_counts = m["summary"].statistics.channel_message_counts
    channels = m["summary"].channels
    assert {channels[c].topic: n for c, n in stats_counts.items()} == topics
    assert m["metadata"]["hubotd"]["robot_id"] == "hubot"
    # Both readers agree message for message.
    assert [(c.topic, x.log_time, x.data) for _s, c, x in m["rows"]] == [
        (x.topic, x.log_time_ns, x.data) for x in rec.messages
    ]

    # The objects came out as plain JSON.
    assert by_topic["trial/events"][3] == {"t": 1.5, "event": "scored", "trial": 3,
                                           "scores": [3, 4]}  # fmt: skip
    assert by_topic["daemon/commands"][2]["waypoints"] == [
        {"r_elbow": 1.2}, {"r_elbow": 0.2, "l_elbow": 0.3},
    ]  # fmt: skip
    # The Dynamixel messages name the packets their bytes completed, by id.
    raw = by_topic["raw/dxl"]
    assert [m["dir"] for m in raw] == ["tx", "rx", "rx", "tx", "tx", "tx"]
    assert bytes.fromhex(raw[0]["data"]) == dx.Ping(7).encode()
    assert raw[0]["packets"] == [{"id": 7, "instruction": int(dx.Instruction.PING)}]
    assert raw[1]["packets"] == []  # half a status packet
    assert raw[2]["packets"] == [{"id": 7, "status": True, "error": 0}]
    assert bytes.fromhex(raw[1]["data"] + raw[2]["data"]) == status
    assert [p["id"] for m in raw[3:] for p in m["packets"]] == [1, 2, 3]
    # The CAN messages name node and command.
    frames = by_topic["raw/can"]
    assert [(f["dir"], f["node"], f["cmd"], f["rtr"]) for f in frames] == [
        ("tx", 1, "SET_INPUT_VEL", False), ("rx", 1, "GET_ENCODER_ESTIMATES", False),
    ]  # fmt: skip


# --------------------------------------------------------------------------- 2. drops


def test_a_full_queue_drops_and_counts_never_blocks(tmp_path: Path) -> None:
    settings = RecordSettings(directory=tmp_path, queue_size=100)
    recorder = Recorder(settings)  # the writer is not started: nothing drains the queue
    dxl = recorder.dynamixel_tap("dxl")
    can_tap = recorder.can_tap("can")
    ping = dx.Ping(1).encode()
    frame = frame_to_message(cs.encode(2, cs.SetInputVel(0.5, 0.0)))
    for i in range(1000):
        match i % 4:
            case 0:
                recorder.record("state/joints", b'{"t": %d, "joints": {}}' % i)
            case 1:
                recorder.record_object("state/mode", {"mode": "manual", "state": "running"})
            case 2:
                dxl("tx", ping)
            case _:
                can_tap("tx", frame)
    stats = recorder.stats()
    assert stats["dropped"] == 900
    assert stats["queued"] == 100
    recorder.start()
    recorder.close()
    stats = recorder.stats()
    assert (stats["written"], stats["dropped"], stats["queued"]) == (100, 900, 0)
    recordings = read_all(tmp_path)
    assert len(recordings) == 1
    # The first 100 were kept, in order: 25 of each kind.
    assert recorded(recordings[0]) == {
        "state/joints": 25, "state/mode": 25, "raw/dxl": 25, "raw/can": 25,
    }  # fmt: skip
    assert [m.json()["t"] for m in recordings[0].of("state/joints")] == list(range(0, 100, 4))


# --------------------------------------------------------------------------- 3. rotation


def test_rotation_by_size_loses_and_duplicates_nothing(tmp_path: Path) -> None:
    max_bytes = 64 * 1024
    settings = RecordSettings(directory=tmp_path, max_file_bytes=max_bytes, flush_s=0.05)
    recorder = Recorder(settings, metadata={"robot_id": "hubot"}).start()
    n = 6000
    for i in range(n):
        # Incompressible padding: each message is ~300 bytes in the file too.
        recorder.record_object("state/joints", {"t": i / 100, "n": i, "pad": os.urandom(128).hex()})
        if i % 200 == 199:  # let the writer's flushes and size checks happen between batches
            wait_for(lambda t=i + 1: recorder.written >= t, what="the writer to catch up")
            time.sleep(0.06)
    recorder.close()
    stats = recorder.stats()
    files = mcap_files(tmp_path)
    assert len(files) >= 3
    assert stats["files"] == len(files)
    assert stats["file"] == str(files[-1])
    assert stats["written"] == n and stats["dropped"] == 0
    assert stats["bytes"] == sum(p.stat().st_size for p in files)
    counters: list[int] = []
    for seq, path in enumerate(files, start=1):
        rec = read_recording(path)
        assert not rec.truncated
        assert rec.metadata["hubotd"] == {"robot_id": "hubot", "file_seq": str(seq)}
        # Each file has its own model, and its first state/joints message its frames.
        assert rec.schemas == {
            "state/joints": "hubot.JointStates",
            "/tf": "foxglove.FrameTransforms",
            "/robot_description": "std_msgs/msg/String",
        }
        assert rec.messages[0].topic == "/robot_description"
        assert [m.topic for m in rec.messages[1:3]] == ["state/joints", "/tf"]
        counters += [m.json()["n"] for m in rec.of("state/joints")]
        if path != files[-1]:  # every file but the last was closed for reaching the size
            assert path.stat().st_size >= max_bytes
        # and each one opens with the mcap library too, with its own channel and schema
        m = read_with_mcap(path)
        assert len(m["rows"]) == len(rec.messages)
    assert counters == list(range(n))  # none lost, none duplicated, in order


def test_rotation_by_age(tmp_path: Path) -> None:
    settings = replace(RecordSettings(directory=tmp_path), max_file_s=0.5, flush_s=0.1)
    recorder = Recorder(settings).start()
    start = time.monotonic()
    i = 0
    while time.monotonic() - start < 2.0:
        recorder.record_object("state/base", {"t": i / 100, "n": i})
        i += 1
        time.sleep(0.01)
    recorder.close()
    files = mcap_files(tmp_path)
    assert len(files) >= 2
    assert recorder.stats()["files"] == len(files)
    counters = [m.json()["n"] for p in files for m in read_recording(p).of("state/base")]
    assert counters == list(range(i))  # none lost or duplicated across the files


# --------------------------------------------------------------------------- 4. candump


def test_can_frames_land_in_a_candump_log_python_can_reads(tmp_path: Path) -> None:
    recorder = Recorder(RecordSettings(directory=tmp_path)).start()
    tap = recorder.can_tap("can")
    sent: list[tuple[str, cs.Frame]] = [
        ("tx", cs.encode(3, cs.SetInputVel(2.0, 0.1))),
        ("rx", cs.encode(3, cs.EncoderEstimates(1.25, -0.5))),  # made with the codec
        ("tx", cs.query(3, cs.Command.GET_ENCODER_ESTIMATES)),  # an RTR frame
        ("rx", cs.encode(4, cs.Heartbeat(0, cs.AxisState.CLOSED_LOOP_CONTROL, 0, False))),
    ]
    for direction, frame in sent:
        tap(direction, frame_to_message(frame))
    recorder.close()
    (path,) = mcap_files(tmp_path)
    log_path = path.with_name(f"{path.stem}-can.log")
    assert log_path.exists()
    with can.LogReader(log_path) as reader:
        got = list(reader)
    assert len(got) == len(sent)
    last = 0.0
    for msg, (direction, frame) in zip(got, sent, strict=True):
        assert msg.is_rx == (direction == "rx")
        assert msg.channel == "can"
        assert msg.arbitration_id == frame.arbitration_id and not msg.is_extended_id
        assert msg.is_remote_frame == frame.is_remote
        assert bytes(msg.data) == frame.data
        assert msg.timestamp >= last
        last = msg.timestamp
        node, decoded = cs.decode(message_to_frame(msg))
        want_node, want = cs.decode(frame)
        assert node == want_node
        if isinstance(want, cs.Query):
            assert isinstance(decoded, cs.Query) and decoded.command == want.command
        else:
            assert decoded == want
    # The MCAP's raw/can channel has the same frames, with the same directions.
    rec = read_recording(path)
    assert [(m.json()["dir"], m.json()["rtr"]) for m in rec.of("raw/can")] == [
        (d, f.is_remote) for d, f in sent
    ]


def test_rtr_frames_carry_their_dlc_in_the_candump_log(tmp_path: Path) -> None:
    # candump writes an RTR frame as <id>#R<len> (can-utils lib.c: the DLC as one digit after
    # the R, none when it is 0); a bare R would mean a request for 0 bytes.
    recorder = Recorder(RecordSettings(directory=tmp_path)).start()
    tap = recorder.can_tap("can")
    frames = [
        ("tx", cs.query(3, cs.Command.GET_ENCODER_ESTIMATES)),  # DLC 8, as the driver asks
        ("rx", cs.Frame(cs.arbitration_id(3, cs.Command.HEARTBEAT), is_remote=True, dlc=4)),
        ("tx", cs.Frame(cs.arbitration_id(3, cs.Command.GET_VERSION), is_remote=True, dlc=0)),
        ("tx", cs.encode(3, cs.SetAxisState(cs.AxisState.CLOSED_LOOP_CONTROL))),  # data frame
    ]
    for direction, frame in frames:
        tap(direction, frame_to_message(frame))
    recorder.close()
    (path,) = mcap_files(tmp_path)
    log_path = path.with_name(f"{path.stem}-can.log")
    lines = log_path.read_text().splitlines()
    assert [line.split()[2:] for line in lines] == [
        ["069#R8", "T"],
        ["061#R4", "R"],
        ["060#R", "T"],
        ["067#0800000000000000", "T"],
    ]
    with can.LogReader(log_path) as reader:
        got = list(reader)
    assert [(m.arbitration_id, m.is_remote_frame, m.dlc, bytes(m.data)) for m in got] == [
        (f.arbitration_id, f.is_remote, f.dlc, f.data) for _, f in frames
    ]
    assert [m.is_rx for m in got] == [d == "rx" for d, _ in frames]


def test_candump_log_rotates_with_its_mcap_file(tmp_path: Path) -> None:
    settings = replace(RecordSettings(directory=tmp_path), max_file_s=0.3, flush_s=0.05)
    recorder = Recorder(settings).start()
    tap = recorder.can_tap("can")
    start = time.monotonic()
    n = 0
    while time.monotonic() - start < 1.5:
        tap("tx", frame_to_message(cs.encode(1, cs.SetInputVel(n * 0.01, 0.0))))
        n += 1
        time.sleep(0.01)
    recorder.close()
    files = mcap_files(tmp_path)
    assert len(files) >= 2
    total = 0
    for path in files:
        log_path = path.with_name(f"{path.stem}-can.log")
        with can.LogReader(log_path) as reader:
            frames = list(reader)
        # The log beside each MCAP file holds the same frames as its raw/can channel.
        assert len(frames) == len(read_recording(path).of("raw/can"))
        total += len(frames)
    assert total == n


# --------------------------------------------------------------------------- 5. kill -9

_KILLED_CHILD = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from hubotd.recording.recorder import Recorder, RecordSettings

    settings = RecordSettings(directory=Path(sys.argv[1]), flush_s=0.2)
    recorder = Recorder(settings).start()
    i = 0
    next_print = time.monotonic()
    while True:
        for _ in range(5):
            recorder.record_object("state/joints", {"t": i / 1000, "n": i, "joints": {}})
            i += 1
        now = time.monotonic()
        if now >= next_print:
            next_print = now + 0.1
            print(i - 1, flush=True)  # the last counter recorded
        time.sleep(0.005)
    """
)


def test_kill_9_loses_at_most_about_the_flush_time(tmp_path: Path) -> None:
    rec_dir = tmp_path / "rec"
    with (tmp_path / "child.err").open("w") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-c", _KILLED_CHILD, str(rec_dir)],
            stdout=subprocess.PIPE, stderr=stderr, text=True, cwd=REPO,
        )  # fmt: skip
    printed: list[tuple[float, int]] = []  # (received at, counter)

    def read_stdout() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            printed.append((time.monotonic(), int(line)))

    reader = threading.Thread(target=read_stdout, daemon=True)
    reader.start()
    try:
        wait_for(lambda: bool(printed) or proc.poll() is not None, 60, "the child to record")
        assert proc.poll() is None, (tmp_path / "child.err").read_text()
        first = printed[0][0]
        wait_for(lambda: printed[-1][0] - first >= 2.0, 60, "two seconds of recording")
    finally:
        killed_at = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.wait(30)
        reader.join(10)
    assert proc.returncode == -signal.SIGKILL
    (path,) = mcap_files(rec_dir)
    rec = read_recording(path)
    assert rec.truncated  # no summary, no footer: read up to the last whole chunk
    counters = [m.json()["n"] for m in rec.of("state/joints")]
    assert counters == list(range(len(counters)))  # a prefix of what was recorded, no holes
    # Everything printed 1.5 s before the kill had been recorded that long before: it must be
    # on disk (flush_s is 0.2 s; the margin is for a loaded machine).
    old_enough = [n for t, n in printed if t <= killed_at - 1.5]
    assert old_enough, printed
    assert counters and counters[-1] >= max(old_enough)


# --------------------------------------------------------------------------- 6. write failure


class FullDisk:
    """An :class:`Output` whose writes fail like a full disk after ``ok`` messages."""

    def __init__(self, ok: int = 0) -> None:
        self.ok = ok
        self.writes = 0
        self.closed = False

    def write(self, topic: str, log_time_ns: int, data: bytes, schema: tuple[str, Any]) -> None:
        if self.writes >= self.ok:
            raise OSError(28, "No space left on device")
        self.writes += 1

    def tick(self, now_ns: int) -> None:
        pass

    def close(self) -> None:
        self.closed = True


def test_a_failing_output_never_raises_in_producers_and_counts_the_rest(tmp_path: Path) -> None:
    out = FullDisk(ok=10)
    recorder = Recorder(RecordSettings(directory=None), outputs=[out]).start()
    dxl = recorder.dynamixel_tap("dxl")
    for i in range(10):
        recorder.record("state/mode", b'{"mode": "manual", "state": "running", "n": %d}' % i)
    wait_for(lambda: recorder.written == 10, what="the first ten written")
    assert recorder.stats()["failed"] is None
    recorder.record("state/mode", b'{"mode": "manual", "state": "running"}')  # this one fails
    wait_for(lambda: recorder.stats()["failed"] is not None, what="the failure to be reported")
    stats = recorder.stats()
    assert "OSError" in stats["failed"] and "No space left on device" in stats["failed"]
    wait_for(lambda: out.closed, what="the outputs to be closed")
    dropped = stats["dropped"]
    for i in range(500):  # every producer API keeps returning, and counts
        recorder.record("state/joints", b"{}")
        recorder.record_object("state/base", {"t": i})
        dxl("rx", b"\xff")
    stats = recorder.stats()
    assert stats["dropped"] == dropped + 1500
    assert stats["written"] == 10 and stats["queued"] == 0
    recorder.close()  # and closing after a failure is quiet too
    recorder.close()


def test_the_message_in_flight_at_a_failure_is_counted() -> None:
    recorder = Recorder(RecordSettings(directory=None), outputs=[FullDisk(ok=0)])
    for _ in range(10):
        recorder.record("state/mode", b"{}")
    recorder.start()
    wait_for(lambda: recorder.stats()["failed"] is not None, what="the failure")
    # Told only once the message that failed is counted: at most the one being moved from the
    # queue to the drop count is in neither.
    stats = recorder.stats()
    assert 9 <= stats["written"] + stats["dropped"] + stats["queued"] <= 10, stats
    wait_for(lambda: recorder.stats()["queued"] == 0, what="the queue counted as dropped")
    wait_for(lambda: recorder.stats()["dropped"] == 10, what="every message counted")
    assert recorder.stats()["written"] == 0


def test_an_extended_id_frame_does_not_stop_the_recording(tmp_path: Path) -> None:
    recorder = Recorder(RecordSettings(directory=tmp_path)).start()
    tap = recorder.can_tap("can")
    tap("rx", can.Message(arbitration_id=0x18FF1234, is_extended_id=True, data=b"\x01"))
    tap("tx", frame_to_message(cs.encode(1, cs.SetInputVel(1.0, 0.0))))
    recorder.close()
    assert recorder.stats()["failed"] is None
    assert recorder.stats()["written"] == 2


# --------------------------------------------------------------------------- 7. the config


@pytest.fixture
def config_with_record(tmp_path: Path) -> Iterator[Callable[[str], Path]]:
    def write(table: str) -> Path:
        path = tmp_path / "sim.toml"
        text = sim_config_path().read_text(encoding="utf-8")
        path.write_text(text + "\n[record]\n" + textwrap.dedent(table), encoding="utf-8")
        return path

    yield write


def test_record_table_gives_the_settings(
    tmp_path: Path, config_with_record: Callable[[str], Path]
) -> None:
    path = config_with_record(
        """
        directory = "recordings"
        max_file_mib = 2
        max_file_s = 60
        queue_size = 500
        flush_s = 0.5
        raw = false
        candump = false
        live = true
        live_host = "127.0.0.1"
        live_port = 9000
        """
    )
    assert load_config(path).record == RecordSettings(
        directory=tmp_path / "recordings",  # relative to the config file's directory
        max_file_bytes=2 * 2**20,
        max_file_s=60.0,
        queue_size=500,
        flush_s=0.5,
        raw=False,
        candump=False,
        live=True,
        live_host="127.0.0.1",
        live_port=9000,
    )


def test_record_table_defaults_and_the_command_line(
    tmp_path: Path, config_with_record: Callable[[str], Path]
) -> None:
    config = load_config(config_with_record('directory = "rec"\n'))
    assert config.record == RecordSettings(directory=tmp_path / "rec")
    # No [record]: nothing recorded, unless --record asks (then the defaults).
    plain = load_config(REPO / "config" / "sim.toml")
    assert plain.record is None
    assert plain.override(record=tmp_path / "cli").record == RecordSettings(tmp_path / "cli")
    # --record overrides the file's directory and keeps its other values.
    config = load_config(config_with_record('directory = "rec"\nqueue_size = 300\n'))
    overridden = config.override(record=tmp_path / "cli").record
    assert overridden == RecordSettings(directory=tmp_path / "cli", queue_size=300)


@pytest.mark.parametrize(
    ("line", "key", "expected"),
    [
        ('queue_size = "x"', "record.queue_size", "100..10000000"),
        ("queue_size = 5", "record.queue_size", "100..10000000"),
        ('live_host = "0.0.0.0"', "record.live_host", "loopback"),
        ("bogus = 1", "record.bogus", "unknown key"),
        ("flush_s = 0", "record.flush_s", "0.05..60"),
        ("max_file_mib = 0", "record.max_file_mib", "MiB"),
        ('raw = "yes"', "record.raw", "true or false"),
        ("live_port = 70000", "record.live_port", "1..65535"),
    ],
)
def test_a_bad_record_value_names_the_key_and_what_was_expected(
    config_with_record: Callable[[str], Path], line: str, key: str, expected: str
) -> None:
    path = config_with_record(f'directory = "rec"\n{line}\n')
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert key in str(info.value)
    assert expected in str(info.value)


def test_the_record_directory_is_required_in_the_table(
    config_with_record: Callable[[str], Path],
) -> None:
    with pytest.raises(ConfigError, match=r"record\.directory"):
        load_config(config_with_record("queue_size = 300\n"))


# --------------------------------------------------------------------------- 8. for a viewer


def test_a_recording_carries_the_robots_frames_and_model(tmp_path: Path) -> None:
    """/robot_description (the URDF, first in each file) and /tf (foxglove.FrameTransforms from
    state/joints, at most 50 Hz of log time, every URDF joint, as UrdfTransforms computes it)."""
    frames = UrdfTransforms()
    recorder = Recorder(RecordSettings(tmp_path, flush_s=0.2)).start()
    sent: list[dict[str, Any]] = []
    start = time.monotonic()
    k = 0
    while time.monotonic() - start < 1.5:  # ~100 Hz: twice what /tf may take
        joints = {n: {"position": 0.001 * k * (i + 1)} for i, n in enumerate(frames.movable)}
        sent.append({"t": k / 100, "cycle": k, "joints": joints})
        recorder.record("state/joints", json.dumps(sent[-1]).encode())
        k += 1
        time.sleep(0.01)
    time.sleep(0.05)  # its frames are due: they cannot be made, which is counted
    recorder.record("state/joints", b"not json")  # and the file goes on
    recorder.close()
    stats = recorder.stats()
    assert stats["failed"] is None and stats["written"] == k + 1
    (path,) = mcap_files(tmp_path)

    m = read_with_mcap(path)
    rows = m["rows"]
    schema, channel, first = rows[0]
    assert channel.topic == "/robot_description" and schema.name == "std_msgs/msg/String"
    assert (schema.encoding, channel.message_encoding) == ("jsonschema", "json")
    assert json.loads(first.data) == {"data": URDF_PATH.read_text(encoding="utf-8")}
    assert "<robot" in json.loads(first.data)["data"]
    assert [c.topic for _, c, _ in rows].count("/robot_description") == 1

    joints_at = {x.log_time: json.loads(x.data) for _, c, x in rows if c.topic == "state/joints"
                 and x.data.startswith(b"{")}  # fmt: skip
    tfs = [(s, x) for s, c, x in rows if c.topic == "/tf"]
    assert tfs and all(s.name == "foxglove.FrameTransforms" for s, _ in tfs)
    assert all(s.encoding == "jsonschema" for s, _ in tfs)
    times = [x.log_time for _, x in tfs]
    # At most 50 in any second of log time, one more for a stream's first two (docs: the rule);
    # a 100 Hz stream keeps about every other message.
    assert all(sum(t <= u < t + 10**9 for u in times) <= 51 for t in times)
    assert len(tfs) >= len(sent) / 4
    everything = {(t.parent, t.child) for t in frames.transforms({})}
    for _, x in tfs:
        # Computed from the state/joints message logged at the same time, stamped with it.
        positions = {n: s["position"] for n, s in joints_at[x.log_time]["joints"].items()}
        want = {t.child: t for t in frames.transforms(positions)}
        message = json.loads(x.data)
        assert {(f["parent_frame_id"], f["child_frame_id"]) for f in message["transforms"]} == (
            everything
        )
        for f in message["transforms"]:
            assert f["timestamp"] == {"sec": x.log_time // 10**9, "nsec": x.log_time % 10**9}
            t = want[f["child_frame_id"]]
            assert [f["translation"][a] for a in "xyz"] == pytest.approx(t.translation)
            assert [f["rotation"][a] for a in "xyzw"] == pytest.approx(t.rotation)
    assert stats["untranslated"] == 1  # the message that was not JSON had no frames


def test_every_schema_says_which_clock_its_time_field_is_on() -> None:
    kinds = {"raw/dxl": "dxl", "raw/can": "can"}
    topics = ["state/joints", "state/base", "trial/events", "daemon/commands", "camera/head",
              "cmd/joints", "raw/dxl", "raw/can", "/tf"]  # fmt: skip

    def time_fields(node: Any) -> Iterator[tuple[str, dict[str, Any]]]:
        if isinstance(node, dict):
            for name, value in (node.get("properties") or {}).items():
                if name in ("t", "timestamp"):
                    yield name, value
                yield from time_fields(value)
            yield from time_fields(node.get("items"))

    for topic in topics:
        _name, body = schema_for(topic, kinds.get(topic))
        found = list(time_fields(body))
        assert found, topic
        for name, field in found:
            text = field.get("description", "")
            assert "clock" in text, f"{topic}: {name} does not name its clock"
            wall = topic.startswith("raw/") or topic == "/tf"
            assert (
                ("wall clock" in text and "Unix epoch" in text)
                if wall
                else ("monotonic" in text and "not the wall clock" in text)
            ), f"{topic}: {name}: {text}"
    # The schemas without a time field say what dates their messages.
    for topic in ("state/health", "state/mode", "/robot_description"):
        _name, body = schema_for(topic)
        assert not list(time_fields(body)) and "no time field" in body["description"], topic
