"""``hubotd run`` as a real process: --sim, and against a ``hubotd twin`` over pty + slcan.

The service contract is checked from outside, as systemd and an operator see it: sd_notify
messages on a test NOTIFY_SOCKET, exit codes, SIGTERM parking, a second signal, and ``kill -9``
of the daemon stopping the servos through their own Bus Watchdog.
"""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import serial
from support import HUBOTD, NotifySocket, start
from support import client as _client
from support import config_for_twin as _config_for_twin
from support import get as _get
from support import twin as _twin

from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import XM430_W350

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).


@pytest.fixture
def notify(tmp_path: Path) -> Iterator[NotifySocket]:
    sock = NotifySocket(tmp_path / "notify.sock")
    yield sock
    sock.close()


def test_run_sim_notifies_systemd_and_parks_on_sigterm(
    tmp_path: Path, notify: NotifySocket
) -> None:
    db = tmp_path / "knowledge.db"
    proc = start(["run", "--sim", "--db", str(db)], tmp_path, notify)
    try:
        assert notify.wait_for("READY=1", 30), notify.messages
        assert notify.wait_for("WATCHDOG=1", 5)
        assert any(m.startswith("STATUS=running") for m in notify.messages)
        assert db.exists()  # the knowledge database was opened where the config says
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0
        assert time.monotonic() - t0 < 10  # parked within its bound (3 s) and closed
        assert notify.wait_for("STOPPING=1", 1)
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_second_signal_forces_a_fast_exit(tmp_path: Path, notify: NotifySocket) -> None:
    proc = start(["run", "--sim", "--db", str(tmp_path / "k.db")], tmp_path, notify)
    try:
        assert notify.wait_for("READY=1", 30)
        proc.send_signal(signal.SIGINT)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ('robot_id = "r1"\nbogus = 1\n', "bogus"),
        ('robot_id = "r 1"\n', "robot_id"),
        ('robot_id = "r1"\n[control]\nrate_hz = 0\n', "control.rate_hz"),
    ],
)
def test_bad_config_is_a_usage_error_naming_the_key(
    tmp_path: Path, content: str, message: str
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(content)
    out = subprocess.run(
        [HUBOTD, "run", "--config", str(path)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2
    assert message in out.stderr and "bad.toml" in out.stderr


def _read_servo(path: str, dxl_id: int, register: str) -> int:
    reg = XM430_W350[register]
    with serial.Serial(path, 1_000_000, timeout=0.1) as port:
        parser = dx.PacketParser()
        for _ in range(10):
            port.reset_input_buffer()
            port.write(dx.Read(dxl_id, reg.address, reg.size).encode())
            end = time.monotonic() + 0.3
            while time.monotonic() < end:
                for p in parser.feed(port.read(max(1, port.in_waiting))):
                    if isinstance(p, dx.StatusPacket) and p.id == dxl_id and p.params:
                        return reg.decode(p.params)
    raise AssertionError(f"servo {dxl_id} did not answer a read of {register}")


def test_kill_9_of_the_daemon_stops_the_servos_through_their_watchdog(
    tmp_path: Path, notify: NotifySocket
) -> None:
    twin, endpoints = _twin(tmp_path)
    daemon = None
    try:
        config = _config_for_twin(tmp_path, endpoints)
        daemon = start(
            ["run", "--config", str(config), "--db", str(tmp_path / "k.db")], tmp_path, notify
        )
        assert notify.wait_for("READY=1", 30), notify.messages
        time.sleep(0.5)
        daemon.kill()  # SIGKILL: no chance to park or turn anything off
        daemon.wait(5)
        time.sleep(0.3)  # longer than the 100 ms Bus Watchdog
        dxl = json.loads(endpoints.read_text())["serial"]["dxl"]
        assert _read_servo(dxl, 4, "Bus_Watchdog") == -1  # tripped: the servo has stopped
        assert _read_servo(dxl, 4, "Torque_Enable") == 1  # holding, not limp
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
        twin.send_signal(signal.SIGTERM)
        assert twin.wait(15) == 0


def _latest(session: Any, key: str) -> dict[str, Any]:
    got: list[dict[str, Any]] = []
    ev = threading.Event()

    def on(sample: Any) -> None:
        got.append(json.loads(sample.payload.to_bytes()))
        ev.set()

    sub = session.declare_subscriber(key, on)
    try:
        assert ev.wait(3.0), f"nothing on {key}"
    finally:
        sub.undeclare()
    return got[-1]


def test_daemon_drives_a_twin_process_through_faults(tmp_path: Path, notify: NotifySocket) -> None:
    """Over pty + slcan with garbage on both links and a servo going silent mid-run: the daemon
    moves a joint through a trajectory, reports the fault, keeps the rest under control, and an
    e-stop holds."""
    endpoints = tmp_path / "endpoints.json"
    twin = start(
        ["twin", "--link", "pty", "--endpoints", str(endpoints), "--camera-fps", "0",
         "--fault", "garbage:0.05", "--fault", "corrupt:0.02", "--fault", "slcan-garbage@1",
         "--fault", "silent:3@15"],
        tmp_path,
    )  # fmt: skip
    daemon = None
    try:
        deadline = time.monotonic() + 30
        while not endpoints.exists():
            assert twin.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
        config = _config_for_twin(tmp_path, endpoints)
        port = socket.socket()
        port.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{port.getsockname()[1]}"
        port.close()
        daemon = start(
            ["run", "--config", str(config), "--db", str(tmp_path / "k.db"),
             "--robot-id", "t1", "--zenoh-listen", endpoint],
            tmp_path,
            notify,
        )  # fmt: skip
        assert notify.wait_for("READY=1", 30), notify.messages
        with _client(endpoint) as s:
            assert _get(s, "hubot/t1/cmd/mode", {"mode": "manual"})["ok"]
            assert _get(s, "hubot/t1/cmd/joints", {"goals": {"l_elbow": 1.0, "r_elbow": 0.4}})
            # The servo goes silent 15 s after the twin started: late enough that the daemon has
            # configured the bus with it even on a loaded machine (a servo missing at the first
            # configure keeps the whole bus down, by design); the wait ends once both are seen.
            # 90 s: under the whole suite beside a CPU hog, the twin process with its byte faults
            # and a silent servo's timeouts on every cycle once took over 40 s to bring the left
            # elbow there (it was on its way: 0.63 rad); a pass ends at once.
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:
                health = _latest(s, "hubot/t1/state/health")
                joints = _latest(s, "hubot/t1/state/joints")["joints"]
                if (
                    "r_shoulder_yaw" in health["faults"]
                    and abs(joints["l_elbow"]["position"] - 1.0) < 0.03
                ):
                    break
                time.sleep(0.2)
            assert "no response" in health["faults"]["r_shoulder_yaw"]
            assert "right_arm" in health["stopped_parts"]
            assert abs(joints["l_elbow"]["position"] - 1.0) < 0.03  # the left arm is controlled
            dxl = health["buses"]["dxl"]
            assert dxl["garbage_bytes"] > 0 and dxl["crc_errors"] > 0  # damage seen, survived
            assert _get(s, "hubot/t1/cmd/joints", {"goals": {"l_elbow": 0.0}})
            time.sleep(0.3)
            assert _get(s, "hubot/t1/cmd/estop")["ok"]
            time.sleep(0.2)
            held = _latest(s, "hubot/t1/state/joints")["joints"]["l_elbow"]["position"]
            time.sleep(0.6)
            now = _latest(s, "hubot/t1/state/joints")["joints"]["l_elbow"]["position"]
            assert abs(now - held) < 0.03 and held > 0.05  # held where the e-stop caught it
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(20) == 0
    finally:
        if daemon is not None and daemon.poll() is None:
            daemon.kill()
        twin.send_signal(signal.SIGTERM)
        assert twin.wait(15) == 0
