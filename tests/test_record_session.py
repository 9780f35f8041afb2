"""Recording end to end: ``hubotd run --sim --record`` as a real process, read back with the MCAP
library, next to ``hubot record`` (a client's recording of the same session); the candump log
through python-can's LogReader and the CANSimple codec; ``kill -9`` during a recording;
``hubotd replay`` of the session; an exact replay of a lockstep session; ``hubotd record can``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest
from mcap.reader import make_reader
from support import HUBOTD, NotifySocket, free_port, start
from support import client as _client

from hubotd.app import App, AppConfig, TwinOptions
from hubotd.cli.hubotd import main as hubotd_main
from hubotd.config import load_config, sim_config_path
from hubotd.drivers.cansimple import message_to_frame
from hubotd.protocol import cansimple as cs
from hubotd.recording.reader import iter_files, read_recording
from hubotd.recording.recorder import Recorder, RecordSettings
from hubotd.replay import run_replay
from hubotd.service.daemon import Daemon, MoveJoints

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

HUBOT = str(Path(HUBOTD).parent / "hubot")


@pytest.fixture
def notify(tmp_path: Path) -> Iterator[NotifySocket]:
    sock = NotifySocket(tmp_path / "notify.sock")
    yield sock
    sock.close()


def _ask(session: Any, key: str, payload: dict[str, Any]) -> dict[str, Any]:
    for reply in session.get(key, payload=json.dumps(payload).encode(), timeout=5.0):
        assert reply.ok is not None, reply.err.payload.to_bytes()
        return dict(json.loads(reply.ok.payload.to_bytes()))
    raise AssertionError(f"no reply on {key}")


def _wait_for(predicate: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, what
        time.sleep(0.1)


def test_run_sim_record_reads_back_matches_a_client_recording_and_replays(
    tmp_path: Path, notify: NotifySocket
) -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    rec_dir = tmp_path / "rec"
    args = ["run", "--sim", "--db", str(tmp_path / "k.db"), "--zenoh-listen", endpoint]
    proc = start([*args, "--record", str(rec_dir)], tmp_path, notify)
    client_file = tmp_path / "client.mcap"
    client: subprocess.Popen[str] | None = None
    try:
        assert notify.wait_for("READY=1", 60), notify.messages
        # The client-side recorder, from "another machine": only what a client sees.
        client = subprocess.Popen(
            [HUBOT, "--connect", endpoint, "record", "--out", str(client_file)],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        session = _client(endpoint)
        try:
            _wait_for(client_file.exists, 30, "hubot record made no file")
            time.sleep(1.0)  # its subscription is up: the window holds whole seconds of state
            _ask(session, "hubot/hubot/cmd/joints", {"goals": {"r_shoulder_pitch": 0.6}})
            _ask(session, "hubot/hubot/cmd/base", {"v": 0.1, "w": 0.0})
            bad = list(session.get("hubot/hubot/cmd/joints", payload=b"{not json", timeout=5.0))
            assert bad and bad[0].err is not None  # refused, and recorded with its text
            # hubot says who asks (its source info): the recording names the sender's id.
            done = subprocess.run(
                [HUBOT, "--connect", endpoint, "mode", "manual"],
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert done.returncode == 0, done.stderr
            _ask(session, "hubot/hubot/cmd/handover", {"target": [0.36, -0.25, 1.0]})
            time.sleep(3.0)
            _ask(session, "hubot/hubot/cmd/base", {"v": 0.0, "w": 0.0})
            time.sleep(1.0)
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

    files = list(iter_files(rec_dir))
    assert len(files) == 1
    # The MCAP library's own reader opens it (the summary is there: a clean stop).
    with files[0].open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        encodings = {c.topic: c.message_encoding for c in summary.channels.values()}
        schemas = {s.encoding for s in summary.schemas.values()}
        by_channel: dict[str, list[int]] = {}
        for _schema, channel, message in reader.iter_messages(log_time_order=False):
            by_channel.setdefault(channel.topic, []).append(message.log_time)
            json.loads(message.data)  # every message is JSON
    assert schemas == {"jsonschema"}
    assert set(encodings.values()) == {"json"}
    for topic in (
        "state/joints", "state/base", "state/health", "state/mode", "trial/events",
        "cmd/joints", "cmd/base", "cmd/handover", "cmd/mode", "daemon/commands", "raw/dxl",
        "raw/can",
    ):  # fmt: skip
        assert by_channel.get(topic), f"no {topic} in {sorted(by_channel)}"
    for topic, times in by_channel.items():
        assert times == sorted(times), f"{topic}: timestamps go backwards"

    rec = read_recording(files[0])
    assert not rec.truncated
    meta = rec.metadata["hubotd"]
    assert meta["sim"] == "true" and "[buses." in meta["config"]
    joints = rec.of("cmd/joints")
    assert [j.json()["ok"] for j in joints] == [True, False]
    assert joints[1].json()["request"] == "{not json"
    assert joints[0].json()["zid"] is None  # this test's client did not say who it is
    (mode,) = [m.json() for m in rec.of("cmd/mode")]
    # A Zenoh id: 128 bits in hex, printed without leading zeros (so 31 digits one time in 16).
    zid = mode["zid"]
    assert mode["ok"] and 0 < len(zid) <= 32 and int(zid, 16) > 0, zid
    assert mode["user"] is None  # tcp: no certificate
    applied = [m.json()["command"] for m in rec.of("daemon/commands")]
    assert applied[:2] == ["MoveJoints", "SetTwist"] and "Park" in applied
    health = rec.of("state/health")[-1].json()
    assert health["recording"]["dropped"] == 0

    # The client saw the same publications: within 1 % per channel over its own window.
    mine = read_recording(client_file)
    for topic in ("state/joints", "state/base"):
        theirs = [m.json()["t"] for m in mine.of(topic)]
        assert len(theirs) > 100
        lo, hi = min(theirs), max(theirs)
        ours = [m for m in rec.of(topic) if lo <= m.json()["t"] <= hi]
        assert abs(len(ours) - len(theirs)) <= 0.01 * len(ours), (topic, len(ours), len(theirs))

    # The candump log: python-can reads it, and every frame is CANSimple.
    logs = list(rec_dir.glob("*-can.log"))
    assert len(logs) == 1
    frames = list(can.LogReader(logs[0]))
    assert len(frames) == len(rec.of("raw/can"))
    kinds = {type(cs.decode(message_to_frame(m))[1]).__name__ for m in frames}
    assert "EncoderEstimates" in kinds and "Heartbeat" in kinds
    assert {m.is_rx for m in frames} == {True, False}

    # The replay: the same commands on a fresh twin, the recorded clock.
    report_file = tmp_path / "replay.json"
    done = subprocess.run(
        [HUBOTD, "replay", str(files[0]), "--json", str(report_file)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr
    report = json.loads(report_file.read_text())
    assert report["commands"] == len(applied)
    assert report["joints"]["r_shoulder_pitch"]["samples"] > 100
    # Measured 4.6e-3 rad idle (docs/recording.md): the live loop read its wall clock several
    # times a cycle where the replay has one time per cycle. A broken replay is off by the
    # motion itself (0.6 rad, the trial's displays).
    assert report["max_abs"] < 0.1, report


def test_kill_9_leaves_a_file_readable_up_to_the_last_second(
    tmp_path: Path, notify: NotifySocket
) -> None:
    rec_dir = tmp_path / "rec"
    port = free_port()
    args = ["run", "--sim", "--db", str(tmp_path / "k.db"), "--record", str(rec_dir)]
    proc = start([*args, "--zenoh-listen", f"tcp/127.0.0.1:{port}"], tmp_path, notify)
    try:
        assert notify.wait_for("READY=1", 60), notify.messages
        time.sleep(3.0)
        killed_at = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    files = list(iter_files(rec_dir))
    assert len(files) == 1
    rec = read_recording(files[0])
    assert rec.truncated  # no summary: read record by record up to the last whole chunk
    joints = rec.of("state/joints")
    assert joints and rec.metadata["hubotd"]["sim"] == "true"
    # Chunks are finished every second (flush_s); allow the loaded machine another second.
    assert joints[-1].log_time_ns / 1e9 > killed_at - 2.0


def test_replay_of_a_lockstep_session_is_exact(tmp_path: Path) -> None:
    """A session recorded in lockstep (the loop's clock is its cycle count) replays bit for bit:
    the replay itself adds nothing (physics none, the twin's own motor model)."""
    config = load_config(sim_config_path())
    recorder = Recorder(RecordSettings(tmp_path / "rec")).start()
    spec = AppConfig(config, twin=TwinOptions(physics="none"), rate_hz=100.0, paced=False)
    app = App(spec).open()
    try:
        daemon = app.daemon_
        daemon.on_command = lambda cycle, command: recorder.record_object(
            "daemon/commands",
            {"cycle": cycle, "t": daemon.now(), "command": type(command).__name__,
             **{k: getattr(command, k) for k in getattr(command, "__slots__", ())}},
        )  # fmt: skip

        def publish(d: Daemon) -> None:  # as the API does: in the cycle, on the loop's clock
            states = {n: s.position for b in d.buses for n, s in b.states().items()}
            recorder.record_object(
                "state/joints",
                {"t": d.now(), "cycle": d.cycles,
                 "joints": {n: {"position": p} for n, p in states.items()}},
            )  # fmt: skip

        daemon.on_cycle = publish
        daemon.startup()
        for cycle in range(300):
            if cycle == 5:
                daemon.submit(MoveJoints(({"r_elbow": 1.0, "r_shoulder_pitch": 0.5},)))
            if cycle == 120:
                daemon.submit(MoveJoints(({"r_elbow": 0.2, "head_pan": -0.4},)))
            daemon.cycle()
        daemon.shutdown()
    finally:
        app.close()
        recorder.close()
    rec = read_recording(next(iter_files(tmp_path / "rec")))
    moved = [m.json()["joints"]["r_elbow"]["position"] for m in rec.of("state/joints")]
    assert max(moved) > 0.9  # the recording holds a real motion
    # Replayed on a twin of the same kind as recorded (the command replays on pybullet for a
    # --sim session; here the test's own twin, physics none, passed in through run_replay's
    # build of the recorded configuration).
    report = run_replay(rec, config, physics="none")
    assert report["commands"] == 2 and report["samples"] == 300
    assert report["max_abs"] == 0.0, report


def test_hubotd_record_can_writes_a_candump_log_of_cansimple_frames(tmp_path: Path) -> None:
    channel = f"record-can-{time.monotonic_ns()}"
    out = tmp_path / "bus.log"
    codes: list[int] = []
    runner = threading.Thread(
        target=lambda: codes.append(
            hubotd_main(
                ["record", "can", "--interface", "virtual", "--channel", channel,
                 "--out", str(out), "--duration", "3"]
            )
        )
    )  # fmt: skip
    runner.start()
    sent = [
        cs.encode(3, cs.Heartbeat(0, cs.AxisState.IDLE, 0, 0)),
        cs.encode(3, cs.EncoderEstimates(1.5, -0.25)),
        cs.encode(4, cs.Query(cs.Command.GET_ENCODER_ESTIMATES)),
    ]
    with can.Bus(interface="virtual", channel=channel) as bus:
        deadline = time.monotonic() + 20
        while not out.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.3)  # the recorder's notifier is reading
        for frame in sent:
            msg = can.Message(
                arbitration_id=frame.arbitration_id,
                data=frame.data,
                is_remote_frame=frame.is_remote,
                is_extended_id=False,
                dlc=frame.dlc,
            )
            bus.send(msg)
        runner.join(30)
    assert codes == [0]
    frames = list(can.LogReader(out))
    assert [cs.decode(message_to_frame(m)) for m in frames] == [cs.decode(f) for f in sent]


def test_record_can_refuses_udp_multicast(tmp_path: Path) -> None:
    code = hubotd_main(
        ["record", "can", "--interface", "udp_multicast", "--channel", "239.0.0.1",
         "--out", str(tmp_path / "x.log"), "--duration", "1"]
    )  # fmt: skip
    assert code == 2
    assert not (tmp_path / "x.log").exists()


def test_replay_refuses_what_is_not_a_recording(tmp_path: Path) -> None:
    bogus = tmp_path / "bogus.mcap"
    bogus.write_bytes(b"not an mcap file at all")
    done = subprocess.run(
        [sys.executable, "-m", "hubotd.cli.hubotd", "replay", str(bogus)],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert done.returncode == 2, done.stderr
    assert "bogus.mcap: not a readable MCAP file" in done.stderr
    assert "cut short" not in done.stderr  # not taken for a recording cut short


def test_a_failing_recording_hook_never_holds_back_an_estop() -> None:
    """The safety path does not depend on the recorder: on_command raising is logged."""
    config = load_config(sim_config_path())
    spec = AppConfig(config, twin=TwinOptions(physics="none"), rate_hz=100.0, paced=False)
    with App(spec) as app:
        daemon = app.daemon_
        calls: list[str] = []

        def broken(cycle: int, command: object) -> None:
            calls.append(type(command).__name__)
            raise RuntimeError("the recorder is broken")

        daemon.on_command = broken
        daemon.startup()
        daemon.submit(MoveJoints(({"r_elbow": 0.5},)))
        daemon.cycle()
        daemon.request_estop()
        daemon.cycle()
        assert daemon.estopped
        assert calls == ["MoveJoints", "Estop"]
