"""The XM430-W350 control table: addresses and sizes as the e-manual lists them, SI conversion."""

from __future__ import annotations

import itertools
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from hubotd.protocol import control_table as ct
from hubotd.protocol.errors import ParameterError

T = ct.XM430_W350

# (name, address, size, access, area) straight from the e-manual's table
EXPECTED = [
    ("Model_Number", 0, 2, "R", "EEPROM"),
    ("ID", 7, 1, "RW", "EEPROM"),
    ("Return_Delay_Time", 9, 1, "RW", "EEPROM"),
    ("Operating_Mode", 11, 1, "RW", "EEPROM"),
    ("Homing_Offset", 20, 4, "RW", "EEPROM"),
    ("Current_Limit", 38, 2, "RW", "EEPROM"),
    ("Velocity_Limit", 44, 4, "RW", "EEPROM"),
    ("Max_Position_Limit", 48, 4, "RW", "EEPROM"),
    ("Min_Position_Limit", 52, 4, "RW", "EEPROM"),
    ("Shutdown", 63, 1, "RW", "EEPROM"),
    ("Torque_Enable", 64, 1, "RW", "RAM"),
    ("Status_Return_Level", 68, 1, "RW", "RAM"),
    ("Hardware_Error_Status", 70, 1, "R", "RAM"),
    ("Bus_Watchdog", 98, 1, "RW", "RAM"),
    ("Goal_Current", 102, 2, "RW", "RAM"),
    ("Goal_Velocity", 104, 4, "RW", "RAM"),
    ("Profile_Acceleration", 108, 4, "RW", "RAM"),
    ("Profile_Velocity", 112, 4, "RW", "RAM"),
    ("Goal_Position", 116, 4, "RW", "RAM"),
    ("Present_Current", 126, 2, "R", "RAM"),
    ("Present_Velocity", 128, 4, "R", "RAM"),
    ("Present_Position", 132, 4, "R", "RAM"),
    ("Present_Input_Voltage", 144, 2, "R", "RAM"),
    ("Present_Temperature", 146, 1, "R", "RAM"),
    ("Indirect_Address_1", 168, 2, "RW", "RAM"),
    ("Indirect_Address_28", 222, 2, "RW", "RAM"),
    ("Indirect_Data_1", 224, 1, "RW", "RAM"),
    ("Indirect_Data_28", 251, 1, "RW", "RAM"),
    ("Indirect_Address_29", 578, 2, "RW", "RAM"),
    ("Indirect_Data_29", 634, 1, "RW", "RAM"),
    ("Indirect_Data_56", 661, 1, "RW", "RAM"),
]


@pytest.mark.parametrize(("name", "address", "size", "access", "area"), EXPECTED)
def test_register_facts(name: str, address: int, size: int, access: str, area: str) -> None:
    r = T[name]
    assert (r.address, r.size, r.access.value, r.area.value) == (address, size, access, area)
    assert T.at(address) is r


def test_eeprom_is_below_64_and_registers_do_not_overlap() -> None:
    regs = sorted(T.registers, key=lambda r: r.address)
    for r in regs:
        assert (r.area is ct.Area.EEPROM) == (r.address < 64), r.name
    for a, b in itertools.pairwise(regs):
        assert a.address + a.size <= b.address, (a.name, b.name)
    assert T.size == 662


def test_initial_memory_holds_factory_defaults() -> None:
    mem = T.initial_memory()
    assert T["Model_Number"].decode(mem[0:2]) == 1020
    assert mem[T["Operating_Mode"].address] == 3
    assert T["Velocity_Limit"].decode(mem[44:48]) == 350
    assert mem[T["Status_Return_Level"].address] == 2


def test_si_conversions() -> None:
    pos = T["Present_Position"]
    assert pos.to_si(2048) == 0.0
    assert pos.to_si(3072) == pytest.approx(math.pi / 2)
    assert pos.from_si(-math.pi / 2) == 1024
    vel = T["Present_Velocity"]
    assert vel.to_si(1) == pytest.approx(0.229 * 2 * math.pi / 60)
    assert T["Present_Current"].to_si(-100) == pytest.approx(-0.269)
    assert T["Present_Input_Voltage"].to_si(120) == pytest.approx(12.0)
    assert T["Bus_Watchdog"].to_si(5) == pytest.approx(0.1)
    assert T["Return_Delay_Time"].to_si(250) == pytest.approx(500e-6)


def test_signed_registers_use_twos_complement() -> None:
    vel = T["Goal_Velocity"]
    assert vel.encode(-500) == (4294966796).to_bytes(4, "little")
    assert vel.decode((4294966796).to_bytes(4, "little")) == -500
    assert T["Bus_Watchdog"].decode(b"\xff") == -1


def test_out_of_range_values_are_named() -> None:
    with pytest.raises(ParameterError, match="Torque_Enable"):
        T["Torque_Enable"].encode(256)
    with pytest.raises(ParameterError, match="finite"):
        T["Goal_Position"].from_si(float("nan"))
    with pytest.raises(ParameterError, match="2 bytes, expected 4"):
        T["Goal_Position"].decode(b"\x00\x00")
    with pytest.raises(KeyError, match="Goal_Torque"):
        T["Goal_Torque"]


@given(st.integers(-(2**31), 2**31 - 1))
def test_position_round_trips(raw: int) -> None:
    reg = T["Goal_Position"]
    assert reg.decode(reg.encode(raw)) == raw
    assert reg.from_si(reg.to_si(raw)) == raw


def test_spans_and_covering() -> None:
    # the cyclic read block: current, velocity, position in one contiguous span
    assert T.span("Present_Current", "Present_Position") == (126, 10)
    assert [r.name for r in T.covering(126, 10)] == [
        "Present_Current",
        "Present_Velocity",
        "Present_Position",
    ]


def test_models_of_the_family_are_registered() -> None:
    assert ct.model_by_number(1020) is T
    assert ct.model_by_name("xm430-w210").model_number == 1030
    assert ct.XM430_W210["Model_Number"].initial == 1030
    with pytest.raises(ParameterError, match="known models"):
        ct.model_by_number(9999)


def test_adding_a_model_with_overrides() -> None:
    custom = ct.x_series(
        "XM540-TEST",
        4242,
        torque_constant=2.0,
        overrides=[ct.Register("Velocity_Limit", 44, 4, ct.Access.READ_WRITE, ct.Area.EEPROM, 230)],
    )
    assert custom["Velocity_Limit"].initial == 230
    assert custom["Model_Number"].initial == 4242
    assert custom["Goal_Position"] == T["Goal_Position"]


def test_the_firmware_ranges_come_from_the_control_table_alone() -> None:
    """The configuration's checks, the driver, the setup tools and the emulated servos take the
    ranges the firmware accepts from the one table (the XM430 e-manual's "Range" column)."""
    from hubotd.config.loader import HOMING_OFFSET_MAX
    from hubotd.drivers.dynamixel_setup import MAX_RETURN_DELAY
    from hubotd.protocol.control_table import XM430_W350

    homing, delay = XM430_W350["Homing_Offset"], XM430_W350["Return_Delay_Time"]
    assert (homing.valid_min, homing.valid_max) == (-1_044_479, 1_044_479)
    assert homing.valid_max == HOMING_OFFSET_MAX
    assert abs(254 * 2e-6 - MAX_RETURN_DELAY) < 1e-12
    assert delay.si_max == pytest.approx(MAX_RETURN_DELAY)
    assert XM430_W350["Bus_Watchdog"].si_max == pytest.approx(127 * 0.02)
