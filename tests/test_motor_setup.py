"""``hubotd motors setup`` (issue 19, item 1): a new robot from a bag of servos.

A pty with the emulated bus on it; a scripted person who, at each prompt, "connects" one new
servo fresh from the box (id 1 at 57,600 bit/s, as XM430s ship) and unplugs the one before, by
swapping the emulator's servo list: the bus then holds exactly what a person would have plugged
in. The setup itself — scans, set-id, set-baud, their read-backs — goes over the real wire.
"""

from __future__ import annotations

from pathlib import Path

import dynamixel_sdk as sdk
import pytest
from support import Plugger

from hubotd.config import load_config
from hubotd.config.motors import setup_motors
from hubotd.drivers.dynamixel_setup import DynamixelServoPort
from hubotd.drivers.errors import SetupError
from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import XM430_W350
from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
from hubotd.sim_backend.physics import FirstOrderActuator, ManualClock
from hubotd.sim_backend.serial_links import PtyLink

FACTORY_ID, FACTORY_BAUD = 1, 57_600
JOINTS = {"r_shoulder_pitch": 1, "r_shoulder_roll": 2, "r_elbow": 4}


def _new_servo() -> EmulatedServo:
    clock = ManualClock()
    return EmulatedServo(
        FACTORY_ID, XM430_W350, FirstOrderActuator(clock), clock, baudrate=FACTORY_BAUD
    )


def _config(tmp_path: Path, port: str) -> Path:
    joints = "".join(
        f'\n[joints.{name}]\nbus = "dxl"\nid = {i}\n' for name, i in JOINTS.items()
    )  # fmt: skip
    path = tmp_path / "robot.toml"
    path.write_text(
        f'robot_id = "setup"\n\n[buses.dxl]\nkind = "dynamixel"\nport = "{port}"\n'
        f"baudrate = 1_000_000\n{joints}"
    )
    return path


def test_setup_gives_each_new_servo_its_joints_id_and_the_buss_rate(tmp_path: Path) -> None:
    link = PtyLink()
    with DynamixelBusEmulator(link.device, []) as bus:
        person = Plugger(bus, _new_servo)
        lines = setup_motors(load_config(_config(tmp_path, link.path)), None, person)
        assert len(lines) == 3 and all("was id 1 at 57600" in line for line in lines)
        # Now plug them all in: each answers at its own id, at 1 Mbit/s only.
        bus.servos[:] = person.plugged
        with DynamixelServoPort(link.path) as p:
            found = p.scan(range(dx.MAX_ID + 1), (FACTORY_BAUD, 1_000_000)).found
        assert sorted((f.id, f.baud) for f in found) == [(i, 1_000_000) for i in (1, 2, 4)]
        # The official SDK agrees.
        port = sdk.PortHandler(link.path)
        assert port.openPort() and port.setBaudRate(1_000_000)
        try:
            packets = sdk.PacketHandler(2.0)
            for i in JOINTS.values():
                _model, result, _ = packets.ping(port, i)
                assert result == sdk.COMM_SUCCESS, i
        finally:
            port.closePort()
    link.close()


def test_setup_refuses_to_go_on_while_two_servos_are_connected(tmp_path: Path) -> None:
    link = PtyLink()
    stray = _new_servo()  # a second servo left plugged in
    stray.poke("ID", 9)
    with DynamixelBusEmulator(link.device, []) as bus:
        person = Plugger(bus, _new_servo, extra=[stray])
        asked = 0

        def wait() -> None:
            nonlocal asked
            asked += 1
            if asked > 2:
                raise SetupError("the person gave up")  # the test's way out of the retry loop
            Plugger.wait(person)

        person.wait = wait  # type: ignore[method-assign]
        with pytest.raises(SetupError, match="gave up"):
            setup_motors(load_config(_config(tmp_path, link.path)), None, person)
        assert any("2 servos answer" in s and "connect only one" in s for s in person.said)
        assert stray.peek("ID") == 9 and all(s.peek("ID") == FACTORY_ID for s in person.plugged)
    link.close()
