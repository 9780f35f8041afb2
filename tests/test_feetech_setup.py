"""``hubotd motors scan|set-id|set-baud|setup --protocol feetech`` against emulated STS3215 servos
on a real pty: the library functions in this process, the command line as its own process.

Each test plugs the servos it needs onto a :class:`PtyLink` served by a
:class:`FeetechBusEmulator` in this process, so that it can look inside them afterwards: the id
or rate they answer at, what their EEPROM would hold after a power cycle
(:meth:`EmulatedStsServo.power_cycle`), whether their EEPROM was ever unlocked.
"""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import scservo_sdk as scs
from support import HUBOTD, Plugger
from test_feetech_sdk_peer import tried

from hubotd.config import load_config
from hubotd.config.motors import setup_motors
from hubotd.drivers.errors import SetupError
from hubotd.drivers.feetech_setup import FEETECH, RATES, FeetechServoPort
from hubotd.drivers.servo_setup import change_baud, change_id, scan
from hubotd.protocol import feetech as fe
from hubotd.protocol.feetech_table import STS3215, sts_series
from hubotd.sim_backend.feetech import EmulatedStsServo, FeetechBusEmulator
from hubotd.sim_backend.serial_links import PtyLink

MBPS = 1_000_000
ID_ADDRESS = STS3215["ID"].address
#: An STS servo hubotd has no control table for (LeRobot's model number of the STS3250).
STS3250 = sts_series("STS3250", 2825)

Plug = Callable[..., tuple[str, FeetechBusEmulator]]


@pytest.fixture
def plug() -> Iterator[Plug]:
    """``plug(servo, ...)``: those servos on a new pty, served until the test ends; returns the
    pty's path and the emulator."""
    opened: list[tuple[PtyLink, FeetechBusEmulator]] = []

    def plug_in(*servos: EmulatedStsServo) -> tuple[str, FeetechBusEmulator]:
        link = PtyLink()
        emulator = FeetechBusEmulator(link.device, servos).start()
        opened.append((link, emulator))
        return link.path, emulator

    yield plug_in
    for link, emulator in opened:
        emulator.stop()
        link.close()


def run_motors(*args: str, stdin: str | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [HUBOTD, "motors", *args], capture_output=True, text=True, timeout=120, input=stdin
    )


def scan_json(path: str, *extra: str) -> list[dict[str, Any]]:
    out = run_motors("scan", "--protocol", "feetech", "--port", path, "--json", *extra)
    assert out.returncode == 0, out.stderr
    found: list[dict[str, Any]] = json.loads(out.stdout)
    return found


def untouched(servo: EmulatedStsServo) -> bool:
    """Nothing was written to the servo's EEPROM to keep, and it is locked as at power-on."""
    fresh = EmulatedStsServo(servo.id, servo.table, baudrate=servo.baudrate)
    return servo.saved_eeprom[:40] == fresh.saved_eeprom[:40] and servo.locked


# ----------------------------------------------------------------------------- scan


def test_scan_lists_id_model_firmware_and_rate_of_every_servo(plug: Plug) -> None:
    path, _ = plug(
        EmulatedStsServo(1), EmulatedStsServo(7, baudrate=500_000), EmulatedStsServo(3, STS3250)
    )
    # Eleven ids: a ping per id at every rate (cheaper than eight broadcast windows).
    found = scan_json(path, "--ids", "0-10")
    assert [(f["id"], f["model"], f["model_name"], f["baud"]) for f in found] == [
        (1, 777, "STS3215", MBPS),
        (3, 2825, None, MBPS),
        (7, 777, "STS3215", 500_000),
    ]
    assert {f["firmware"] for f in found} == {"0.0"}  # the emulated servos' firmware registers
    # Every id at one rate: one broadcast ping, then a read of each answering servo's model.
    out = run_motors("scan", "--protocol", "feetech", "--port", path, "--baud", "1M")
    assert out.returncode == 0, out.stderr
    assert "  1  777 (STS3215)" in out.stdout and "  3  2825 (unknown)" in out.stdout
    assert "2 servos on" in out.stdout and "7  777" not in out.stdout
    # The model hubotd has no table for is named, and why it will not be written to.
    assert "id 3 (unknown model, model 2825, firmware 0.0)" in out.stderr
    assert "no Feetech control table for model 2825 (it knows STS3215 (777))" in out.stderr


def test_two_servos_sharing_an_id_are_reported_and_not_changed(plug: Plug) -> None:
    twins = (EmulatedStsServo(4), EmulatedStsServo(4))
    path, _ = plug(*twins)
    out = run_motors("scan", "--protocol", "feetech", "--port", path, "--baud", "1M")
    assert "id 4 answered 2 times at 1000000 bit/s: more than one servo" in out.stderr
    refused = run_motors("set-id", "--protocol", "feetech", "--port", path, "--from", "4",
                         "--to", "5")  # fmt: skip
    assert refused.returncode == 1 and "more than one servo has this id" in refused.stderr
    assert all(untouched(s) and s.id == 4 for s in twins)


def test_scan_of_an_empty_bus_says_what_to_check(plug: Plug) -> None:
    path, _ = plug()
    out = run_motors("scan", "--protocol", "feetech", "--port", path, "--ids", "1-3")
    assert out.returncode == 0
    assert "no servo answered" in out.stdout and "7.4 V for the STS3215" in out.stdout


# ----------------------------------------------------------------------------- set-id


def test_set_id_unlocks_writes_reads_back_and_locks_so_it_survives_a_power_cycle(
    plug: Plug,
) -> None:
    servo = EmulatedStsServo(1)
    path, _ = plug(servo)
    change = change_id(FeetechServoPort, path, 1, 12, None)
    assert (change.servo.id, change.servo.baud, change.read_back) == (1, MBPS, 12)
    assert not change.old_still_answers
    lines, warning = change.words()
    assert warning is None
    assert lines[-2].startswith("EEPROM locked again (Lock reads 1)")
    assert servo.id == 12 and servo.locked
    servo.power_cycle()
    assert servo.id == 12  # saved: the write was made with the EEPROM unlocked
    with FeetechServoPort(path) as port:
        assert [f.id for f in port.ping(12, MBPS)[0]] == [12]
        assert port.ping(1, MBPS)[0] == []


def test_a_locked_write_takes_effect_but_is_lost_at_power_off(plug: Plug) -> None:
    # Why set-id unlocks: the same write with the lock on (as every servo powers up) moves the
    # servo at once, and the move is gone at the next power-on.
    servo = EmulatedStsServo(1)
    path, _ = plug(servo)
    with FeetechServoPort(path) as port:
        reply = port.write(1, MBPS, STS3215["ID"], 12, answer_ids={1, 12})
    assert reply.startswith("confirmed") and servo.id == 12
    servo.power_cycle()
    assert servo.id == 1


def test_set_id_to_an_id_taken_at_another_rate_is_refused_before_anything_is_written(
    plug: Plug,
) -> None:
    mover, other = EmulatedStsServo(1), EmulatedStsServo(9, baudrate=115_200)
    path, emulator = plug(mover, other)
    writes: list[fe.AnyRequest] = []
    emulator.on_request = lambda r: writes.append(r) if isinstance(r, fe.Write) else None
    out = run_motors("set-id", "--protocol", "feetech", "--port", path, "--from", "1", "--to", "9")
    assert out.returncode == 1
    assert "id 9 is already taken: id 9 (STS3215, model 777, firmware 0.0) answers at 115200" in (
        out.stderr
    )
    assert writes == []  # not even the unlock
    assert untouched(mover) and mover.id == 1


def test_set_id_on_the_command_line_and_its_words(plug: Plug) -> None:
    servo = EmulatedStsServo(3, baudrate=250_000)
    path, _ = plug(servo)
    out = run_motors("set-id", "--protocol", "feetech", "--port", path, "--from", "3", "--to", "20")
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [
        "id 3 (STS3215, model 777, firmware 0.0) at 250000 bit/s: ID set to 20 (write confirmed "
        "by a status packet from id 3)",
        "confirmed: id 20 answers a ping, its ID register reads 20",
        "EEPROM locked again (Lock reads 1): the change was saved and survives a power cycle",
        "id 3 no longer answers",
    ]
    servo.power_cycle()
    assert [(f["id"], f["baud"]) for f in scan_json(path, "--ids", "18-22")] == [(20, 250_000)]


def test_set_id_is_refused_while_torque_is_on(plug: Plug) -> None:
    servo = EmulatedStsServo(2)
    servo.poke("Torque_Enable", 1)
    path, _ = plug(servo)
    with pytest.raises(SetupError, match=r"has torque on \(Torque_Enable = 1\): something drives"):
        change_id(FeetechServoPort, path, 2, 3, MBPS)
    assert servo.id == 2 and untouched(servo)


def test_a_servo_reporting_a_condition_is_still_set_up(plug: Plug) -> None:
    # The status byte has no refusal: its bits are conditions, said beside the change.
    servo = EmulatedStsServo(1, voltage=9.0)  # above Max_Voltage_Limit: the voltage bit
    path, _ = plug(servo)
    change = change_id(FeetechServoPort, path, 1, 2, MBPS)
    assert "which reports input voltage out of range" in change.reply
    servo.power_cycle()
    assert servo.id == 2


def test_an_unknown_model_is_not_written_to(plug: Plug) -> None:
    servo = EmulatedStsServo(5, STS3250)
    path, _ = plug(servo)
    out = run_motors("set-id", "--protocol", "feetech", "--port", path, "--from", "5", "--to", "6")
    assert out.returncode == 1
    assert "id 5 (unknown model, model 2825, firmware 0.0): hubotd does not know" in out.stderr
    assert servo.id == 5 and untouched(servo)


# ----------------------------------------------------------------------------- set-baud


def test_set_baud_moves_a_servo_and_it_stays_there_after_a_power_cycle(plug: Plug) -> None:
    servo = EmulatedStsServo(6)
    path, _ = plug(servo)
    change = change_baud(FeetechServoPort, path, 6, 115_200, None)
    assert (change.code, change.read_back, servo.baudrate) == (4, 4, 115_200)
    assert servo.locked
    servo.power_cycle()
    assert servo.baudrate == 115_200
    # Back on the command line, found without --baud.
    out = run_motors("set-baud", "--protocol", "feetech", "--port", path, "--id", "6", "--to", "1M")
    assert out.returncode == 0, out.stderr
    assert "Baud_Rate set to 0 (1000000 bit/s, was 115200" in out.stdout
    assert "it no longer answers at 115200 bit/s" in out.stdout
    servo.power_cycle()
    assert servo.baudrate == MBPS


def test_set_baud_to_a_rate_where_the_id_answers_already_is_refused(plug: Plug) -> None:
    here, there = EmulatedStsServo(6), EmulatedStsServo(6, baudrate=500_000)
    path, _ = plug(here, there)
    with pytest.raises(SetupError, match="already answers at 500000 bit/s"):
        change_baud(FeetechServoPort, path, 6, 500_000, MBPS)
    assert untouched(here) and here.baudrate == MBPS


# ----------------------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["scan", "--baud", "4.5M"], "baud rate '4.5M' is not a Feetech STS rate"),
        (["scan", "--ids", "0-253"], "id 253 is out of range: expected 0..252"),
        (["set-id", "--from", "1", "--to", "254"], "254 is broadcast"),
        (["set-baud", "--id", "1", "--to", "9600"], "expected one of 1000000, 500000, 250000"),
        (["set-id", "--from", "4", "--to", "4"], "--from and --to are both 4"),
    ],
)
def test_bad_arguments_exit_2_naming_the_problem(args: list[str], words: str) -> None:
    # Refused before the port is touched: this port does not even exist.
    out = run_motors(
        *args[:1], "--protocol", "feetech", "--port", "/dev/hubotd-no-such-port", *args[1:]
    )
    assert out.returncode == 2, out
    assert words in out.stderr


def test_the_families_read_ids_alike_and_rates_apart() -> None:
    assert FEETECH.parse_baud("76.8k") == 76_800 and FEETECH.parse_baud("1M") == MBPS
    assert FEETECH.parse_bauds("all") == RATES and RATES[0] == MBPS
    with pytest.raises(ValueError, match="not a Feetech STS rate"):
        FEETECH.parse_baud("57.6")
    assert FEETECH.parse_ids("3-5") == range(3, 6)


# ----------------------------------------------------------------------------- setup


def sts_config(tmp_path: Path, port: str, joints: dict[str, int], baud: int = MBPS) -> Path:
    body = "".join(f'\n[joints.{name}]\nbus = "sts"\nid = {i}\n' for name, i in joints.items())
    path = tmp_path / "robot.toml"
    path.write_text(
        f'robot_id = "sts"\n\n[buses.sts]\nkind = "feetech"\nport = "{port}"\n'
        f"baudrate = {baud}\n{body}"
    )
    return path


def test_setup_gives_each_new_servo_its_joints_id_for_good(plug: Plug, tmp_path: Path) -> None:
    path, bus = plug()
    joints = {"r_shoulder_pitch": 1, "r_elbow": 4}
    person = Plugger(bus, EmulatedStsServo)  # new STS3215s: id 1 at 1 Mbit/s
    lines = setup_motors(load_config(sts_config(tmp_path, path, joints, 500_000)), None, person)
    assert lines == [
        "r_shoulder_pitch: id 1 at 500000 bit/s (was id 1 at 1000000)",
        "r_elbow: id 4 at 500000 bit/s (was id 1 at 1000000)",
    ]
    # All connected and switched off and on: each answers at its own id, at the bus's rate.
    bus.servos[:] = person.plugged
    for servo in person.plugged:
        servo.power_cycle()
        assert servo.locked
    assert sorted((s.id, s.baudrate) for s in person.plugged) == [(1, 500_000), (4, 500_000)]
    found = scan(FeetechServoPort, path, range(10), (500_000, MBPS)).found
    assert sorted((f.id, f.baud) for f in found) == [(1, 500_000), (4, 500_000)]
    # Feetech's own SDK, an independent master, finds them there too.
    old_interval = sys.getswitchinterval()
    sys.setswitchinterval(0.0005)  # the SDK spins holding the GIL: see test_feetech_sdk_peer
    port = scs.PortHandler(path)
    assert port.openPort() and port.setBaudRate(500_000)
    try:
        packets = scs.PacketHandler(0)
        pings = [tried(port, lambda i=i: packets.ping(port, i))[:2] for i in (1, 4)]
        assert pings == [(STS3215.model_number, scs.COMM_SUCCESS)] * 2
    finally:
        port.closePort()
        sys.setswitchinterval(old_interval)


def test_setup_on_the_command_line_picks_the_feetech_procedure(plug: Plug, tmp_path: Path) -> None:
    servo = EmulatedStsServo(1)
    path, _ = plug(servo)
    config = sts_config(tmp_path, path, {"r_elbow": 4})
    out = run_motors("setup", "--config", str(config), stdin="\n")
    assert out.returncode == 0, out.stderr
    assert "Connect only r_elbow's servo" in out.stdout
    assert "EEPROM locked again" in out.stdout and "r_elbow: id 4 at 1000000 bit/s" in out.stdout
    servo.power_cycle()
    assert servo.id == 4


def test_setup_and_calibrate_need_bus_when_there_are_several(plug: Plug, tmp_path: Path) -> None:
    first, _ = plug()
    second, _ = plug()
    config = sts_config(tmp_path, first, {"r_elbow": 4})
    text = config.read_text()
    arm2 = f'\n[buses.arm2]\nkind = "feetech"\nport = "{second}"\n'
    config.write_text(text.replace("\n[joints", arm2 + "\n[joints", 1))
    for command in ("setup", "calibrate"):
        out = run_motors(command, "--config", str(config))
        assert out.returncode == 2, out
        assert "2 serial motor buses (sts, arm2): name the one to work on with --bus" in out.stderr
        assert len(out.stderr.strip().splitlines()) == 1
        wrong = run_motors(command, "--config", str(config), "--bus", "wheels")
        assert wrong.returncode == 2
        assert "--bus wheels: no such bus; its serial motor buses are sts, arm2" in wrong.stderr
