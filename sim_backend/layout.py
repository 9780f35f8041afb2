"""What the twin emulates, as data: its buses, the kind of each and the devices on them.

A :class:`TwinBus` is one bus of a configuration as the twin sees it: its name, its kind (a
kind the twin has an emulator for: :data:`EMULATED_KINDS`), its devices (joint name → id or
node) and the rate its servos start at. :data:`HUBOT_LAYOUT` is the robot of docs/design.md §2
(the twelve servos on the Dynamixel bus ``dxl``, the two ODrives on ``can``); a configuration
gives its own (``hubotd.config.buses.twin_layout``), so the same emulated robot can carry its
arms on Feetech servos instead, and the daemon sees the buses its configuration names.

Each serial kind is a :class:`SerialKind`: how to make one emulated servo and the bus emulator
they share, which request is the daemon's once-per-cycle read (the lockstep clock), how to ping
a servo and recognise its reply (the twin process's probe), and how the faults of
``sim_backend/robot.py`` act on a servo of that family. No I/O here.
"""

from __future__ import annotations

import types
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from hubotd.protocol import dynamixel as dx
from hubotd.protocol import feetech as fe
from hubotd.protocol.cansimple import NODE_ID_MAX
from hubotd.protocol.control_table import XM430_W350
from hubotd.protocol.feetech_table import FEEDBACK_ADDRESS, STS3215
from hubotd.sim_backend.dynamixel import DynamixelBusEmulator, EmulatedServo
from hubotd.sim_backend.feetech import EmulatedStsServo, FeetechBusEmulator
from hubotd.sim_backend.physics import Actuator, Clock
from hubotd.sim_backend.serial_links import BytePort

__all__ = [
    "CAN_KINDS",
    "EMULATED_KINDS",
    "HUBOT_LAYOUT",
    "HUBOT_SERVOS",
    "HUBOT_WHEELS",
    "SERIAL_KINDS",
    "BusEmulator",
    "SerialKind",
    "ServoEmulator",
    "TwinBus",
    "lockstep_hook",
]

#: Dynamixel ids of docs/design.md §2 (bus ``dxl``).
HUBOT_SERVOS: Final[Mapping[str, int]] = types.MappingProxyType(
    {
        "r_shoulder_pitch": 1,
        "r_shoulder_roll": 2,
        "r_shoulder_yaw": 3,
        "r_elbow": 4,
        "l_shoulder_pitch": 5,
        "l_shoulder_roll": 6,
        "l_shoulder_yaw": 7,
        "l_elbow": 8,
        "head_pan": 9,
        "head_tilt": 10,
        "r_gripper": 11,
        "l_gripper": 12,
    }
)
#: CANSimple node ids of docs/design.md §2 (bus ``can``).
HUBOT_WHEELS: Final[Mapping[str, int]] = types.MappingProxyType({"wheel_left": 0, "wheel_right": 1})


class ServoEmulator(Protocol):
    """What the twin's robot uses of an emulated servo, whatever its family."""

    silent: bool
    actuator: Actuator

    @property
    def id(self) -> int: ...

    @property
    def torque_enabled(self) -> bool: ...


class BusEmulator(Protocol):
    """What the twin's robot uses of a serial bus emulator, whatever its family."""

    corrupt_rate: float
    drop_rate: float
    garbage_rate: float
    latency_s: float
    on_request: Callable[[Any], None] | None

    def start(self) -> Any: ...

    def start_inline(self) -> Any: ...

    def stop(self, timeout: float = 1.0) -> bool: ...

    def reseed(self, seed: int) -> None: ...


class SerialKind(ABC):
    """One servo family the twin emulates on a serial bus (one subclass per family)."""

    #: The configuration's ``kind`` of the bus.
    kind: str = ""
    #: The servo model the emulated servos are, in words.
    model: str = ""
    #: The volts an ``undervoltage`` fault drops the supply to by default: below the model's
    #: lowest input voltage limit, so the servo reports an input voltage error.
    undervoltage_default: float = 0.0
    max_id: int = 0

    @abstractmethod
    def servo(self, device_id: int, actuator: Actuator, clock: Clock, baudrate: int) -> Any:
        """One emulated servo of the family, at ``baudrate`` from power on."""

    @abstractmethod
    def bus(
        self, port: BytePort, servos: Iterable[Any], *, seed: int, baudrate: int, name: str
    ) -> BusEmulator:
        """The bus emulator the family's servos share on ``port`` (faults seeded with
        ``seed``; ``baudrate`` is the line rate where the port has none of its own)."""

    @abstractmethod
    def is_cycle(self, request: object) -> bool:
        """True for the read a daemon makes once per control cycle (the lockstep clock)."""

    @abstractmethod
    def ping(self, device_id: int) -> bytes:
        """A ping of ``device_id`` on the wire (the twin process's probe)."""

    @abstractmethod
    def reply_parser(self) -> Callable[[bytes], list[int]]:
        """A fresh stream parser: bytes in, the ids of the status replies found in them."""

    @abstractmethod
    def hardware_error(self, servo: Any, what: str) -> None:
        """Inject ``hw-error:ID:WHAT``; ValueError when the family has no such error."""

    @abstractmethod
    def set_supply(self, servo: Any, volts: float) -> None:
        """The servo's supply is now ``volts`` (what it measures, and its voltage error)."""

    @abstractmethod
    def brown_out(self, servo: Any) -> None:
        """The supply dipped and the servo restarted: torque off, RAM reset, no error bit."""


#: Dynamixel Hardware Error Status bits, by the fault grammar's names.
_DXL_ERRORS: Final = types.MappingProxyType(
    {
        "overload": dx.HardwareError.OVERLOAD,
        "overheating": dx.HardwareError.OVERHEATING,
        "electrical-shock": dx.HardwareError.ELECTRICAL_SHOCK,
        "input-voltage": dx.HardwareError.INPUT_VOLTAGE,
        "encoder": dx.HardwareError.MOTOR_ENCODER,
    }
)
#: The hardware errors of the fault grammar (each family supports its own subset).
HARDWARE_ERRORS: Final = tuple(_DXL_ERRORS)

#: Where the Dynamixel driver's cyclic read starts (Present_Current): one Sync Read per cycle.
DYNAMIXEL_CYCLIC_ADDRESS: Final = XM430_W350["Present_Current"].address


class _Dynamixel(SerialKind):
    kind = "dynamixel"
    model = XM430_W350.model
    # The XM430's Min Voltage Limit is 9.5 V.
    undervoltage_default = 9.0
    max_id = dx.MAX_ID

    def servo(
        self, device_id: int, actuator: Actuator, clock: Clock, baudrate: int
    ) -> EmulatedServo:
        return EmulatedServo(device_id, XM430_W350, actuator, clock, baudrate=baudrate)

    def bus(
        self, port: BytePort, servos: Iterable[Any], *, seed: int, baudrate: int, name: str
    ) -> DynamixelBusEmulator:
        # A Dynamixel servo hears the line at its own Baud Rate register; the bus has no rate.
        return DynamixelBusEmulator(port, servos, fault_rng_seed=seed, name=name)

    def is_cycle(self, request: object) -> bool:
        return isinstance(request, dx.SyncRead) and request.address == DYNAMIXEL_CYCLIC_ADDRESS

    def ping(self, device_id: int) -> bytes:
        return dx.Ping(device_id).encode()

    def reply_parser(self) -> Callable[[bytes], list[int]]:
        parser = dx.PacketParser()

        def ids(data: bytes) -> list[int]:
            return [p.id for p in parser.feed(data) if isinstance(p, dx.StatusPacket)]

        return ids

    def hardware_error(self, servo: Any, what: str) -> None:
        servo.inject_hardware_error(_DXL_ERRORS[what])

    def set_supply(self, servo: Any, volts: float) -> None:
        servo.input_voltage = volts

    def brown_out(self, servo: Any) -> None:
        servo.brown_out()


#: °C an ``overheating`` fault makes an STS3215's sensor read: above its Max_Temperature_Limit
#: (70 °C at the factory), so the servo sets its overheat bit.
_STS_OVERHEAT_C: Final = STS3215["Max_Temperature_Limit"].initial + 10


class _Feetech(SerialKind):
    kind = "feetech"
    model = STS3215.model
    # The STS3215's Min_Voltage_Limit is 4.0 V at the factory.
    undervoltage_default = 3.5
    max_id = fe.MAX_ID

    def servo(
        self, device_id: int, actuator: Actuator, clock: Clock, baudrate: int
    ) -> EmulatedStsServo:
        return EmulatedStsServo(device_id, STS3215, actuator, clock, baudrate=baudrate)

    def bus(
        self, port: BytePort, servos: Iterable[Any], *, seed: int, baudrate: int, name: str
    ) -> FeetechBusEmulator:
        return FeetechBusEmulator(port, servos, baudrate=baudrate, fault_rng_seed=seed, name=name)

    def is_cycle(self, request: object) -> bool:
        # The Feetech driver reads every servo's feedback block in one Sync Read per cycle.
        return isinstance(request, fe.SyncRead) and request.address == FEEDBACK_ADDRESS

    def ping(self, device_id: int) -> bytes:
        return fe.Ping(device_id).encode()

    def reply_parser(self) -> Callable[[bytes], list[int]]:
        parser = fe.PacketParser(fe.PacketKind.STATUS)

        def ids(data: bytes) -> list[int]:
            return [p.id for p in parser.feed(data) if isinstance(p, fe.StatusPacket)]

        return ids

    def hardware_error(self, servo: Any, what: str) -> None:
        # The STS3215 reports overload, overheat and voltage errors; it has no electrical-shock
        # or encoder bit to set.
        if what == "overload":
            servo.overload = True
        elif what == "overheating":
            servo.temperature = float(_STS_OVERHEAT_C)
        elif what == "input-voltage":
            servo.voltage = self.undervoltage_default
        else:
            raise ValueError(
                f"hw-error {what!r}: an {self.model} has no such error; expected overload, "
                "overheating or input-voltage"
            )

    def set_supply(self, servo: Any, volts: float) -> None:
        servo.voltage = volts

    def brown_out(self, servo: Any) -> None:
        servo.power_cycle()


#: The serial servo families the twin emulates, by the configuration's bus ``kind``.
SERIAL_KINDS: Final[Mapping[str, SerialKind]] = types.MappingProxyType(
    {"dynamixel": _Dynamixel(), "feetech": _Feetech()}
)
#: The CAN families the twin emulates (ODrive axes speaking CANSimple).
CAN_KINDS: Final = frozenset({"cansimple"})
#: Every bus kind the twin can stand in for.
EMULATED_KINDS: Final = frozenset(SERIAL_KINDS) | CAN_KINDS


@dataclass(frozen=True, slots=True)
class TwinBus:
    """One bus of the twin: ``name``, ``kind`` (one of :data:`EMULATED_KINDS`), ``devices``
    (joint name → servo id or ODrive node) and ``rate`` (bit/s: the serial servos' Baud Rate
    at power on, or the CAN bus's bitrate)."""

    name: str
    kind: str
    devices: Mapping[str, int] = field(default_factory=dict)
    rate: int = 1_000_000

    def __post_init__(self) -> None:
        if self.kind not in EMULATED_KINDS:
            raise ValueError(
                f"bus {self.name!r}: the twin has no emulator of kind {self.kind!r} "
                f"(it emulates {', '.join(sorted(EMULATED_KINDS))})"
            )
        top = SERIAL_KINDS[self.kind].max_id if self.serial else NODE_ID_MAX
        for joint, device in self.devices.items():
            if not 0 <= device <= top:
                raise ValueError(f"bus {self.name!r}: {joint} id {device} outside 0..{top}")
        if len(set(self.devices.values())) != len(self.devices):
            raise ValueError(f"bus {self.name!r}: two devices share an id: {dict(self.devices)}")
        object.__setattr__(self, "devices", types.MappingProxyType(dict(self.devices)))

    @property
    def serial(self) -> bool:
        """True for a servo bus on a serial link, False for a CAN bus."""
        return self.kind in SERIAL_KINDS

    @property
    def family(self) -> SerialKind:
        """The servo family of a serial bus."""
        return SERIAL_KINDS[self.kind]


#: The robot of docs/design.md §2, as ``config/sim.toml`` wires it.
HUBOT_LAYOUT: Final = (
    TwinBus("dxl", "dynamixel", HUBOT_SERVOS),
    TwinBus("can", "cansimple", HUBOT_WHEELS),
)


def lockstep_hook(
    clock: object, period: float, is_cycle: Callable[[object], bool]
) -> Callable[[object], None]:
    """A bus hook that advances a lockstep clock by one control period per bus cycle.

    The daemon's cycle starts with one read of every servo on the bus (``is_cycle`` tells it:
    :meth:`SerialKind.is_cycle`), so each such request is one control period of simulated time
    (a retry of a failed read in the same cycle advances it once more: rare, and only under
    faults). Plug it into the bus emulator's ``on_request``.
    """
    advance = getattr(clock, "advance", None)
    if advance is None:
        raise TypeError("lockstep needs a clock with advance() (a ManualClock)")

    def hook(request: object) -> None:
        if is_cycle(request):
            advance(period)

    return hook
