"""A robot whose arm is on Feetech STS3215 servos: `hubotd check-config` and `hubotd run` drive it
through the same daemon and API as a Dynamixel arm, the servos emulated on a pty in this process
(the bus kind is one driver module and one entry in each registry; nothing else knows it)."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from support import HUBOTD, NotifySocket, client, free_endpoint, get, start

from hubotd.sim_backend.feetech import EmulatedStsServo, FeetechBusEmulator
from hubotd.sim_backend.physics import MonotonicClock
from hubotd.sim_backend.serial_links import PtyLink

ARM = {1: "r_shoulder_pitch", 2: "r_shoulder_roll", 3: "r_shoulder_yaw", 4: "r_elbow"}
#: 0.6 rad in the servo's steps: 4096 a turn, 0 rad at the middle (2048).
GOAL_STEPS = 2048 + round(0.6 * 4096 / (2 * math.pi))


def robot_toml(port: str, endpoint: str) -> str:
    joints = "".join(
        f'\n[joints.{name}]\nbus = "sts"\nid = {i}\nvelocity_max = 1.5\n' for i, name in ARM.items()
    )
    return f"""robot_id = "sts1"

[control]
rate_hz = 100
stop_policy = "park_then_torque_off"

[zenoh]
listen = ["{endpoint}"]

[buses.sts]
kind = "feetech"
port = "{port}"
baudrate = 1_000_000
{joints}
[parts]
right_arm = {json.dumps(list(ARM.values()))}
"""


@pytest.fixture
def arm() -> Iterator[tuple[PtyLink, FeetechBusEmulator]]:
    clock = MonotonicClock()
    pty = PtyLink()
    emulator = FeetechBusEmulator(pty.device, [EmulatedStsServo(i, clock=clock) for i in ARM])
    emulator.start()
    try:
        yield pty, emulator
    finally:
        emulator.stop()
        pty.close()


def test_check_config_describes_a_feetech_bus(tmp_path: Path) -> None:
    path = tmp_path / "robot.toml"
    path.write_text(robot_toml("/dev/ttyACM0", "tcp/127.0.0.1:7447"))
    done = subprocess.run([HUBOTD, "check-config", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert "bus sts    feetech on port /dev/ttyACM0; 4 joints" in done.stdout
    as_json = json.loads(
        subprocess.run(
            [HUBOTD, "check-config", "--json", str(path)], capture_output=True, text=True
        ).stdout
    )
    assert as_json["buses"]["sts"]["kind"] == "feetech"
    assert as_json["buses"]["sts"]["model"] == "STS3215"
    # The in-process twin emulates a Feetech bus as the file wires it.
    path.write_text(robot_toml("twin", "tcp/127.0.0.1:7447"))
    done = subprocess.run([HUBOTD, "check-config", str(path)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert 'bus sts    feetech on the in-process twin (port = "twin"); 4 joints' in done.stdout


def test_hubotd_run_drives_the_feetech_arm_over_zenoh_and_parks_it(
    tmp_path: Path, arm: tuple[PtyLink, FeetechBusEmulator]
) -> None:
    pty, emulator = arm
    endpoint = free_endpoint()
    config = tmp_path / "robot.toml"
    config.write_text(robot_toml(pty.path, endpoint))
    notify = NotifySocket(tmp_path / "notify.sock")
    daemon = start(
        ["run", "--config", str(config), "--db", str(tmp_path / "k.db")], tmp_path, notify
    )
    try:
        assert notify.wait_for("READY=1", 60), notify.messages
        assert all(emulator.servo(i).torque_enabled for i in ARM)
        with client(endpoint) as s:
            assert get(s, "hubot/sts1/cmd/mode", {"mode": "manual"})["ok"]
            assert get(s, "hubot/sts1/cmd/joints", {"goals": {"r_elbow": 0.6}})["ok"]
            deadline = time.monotonic() + 30  # a deadline for a loaded machine
            elbow = emulator.servo(4)
            while time.monotonic() < deadline:
                if abs(elbow.peek("Present_Position") - GOAL_STEPS) < 8:
                    break
                time.sleep(0.05)
            else:
                pytest.fail(f"the elbow did not reach 0.6 rad: {elbow.peek('Present_Position')}")
        daemon.send_signal(signal.SIGTERM)
        assert daemon.wait(30) == 0
        # park_then_torque_off: parked at the safe pose (0 rad = the middle), torque off
        assert not any(emulator.servo(i).torque_enabled for i in ARM)
        assert abs(elbow.peek("Present_Position") - 2048) < 40
    finally:
        if daemon.poll() is None:
            daemon.kill()
        notify.close()
