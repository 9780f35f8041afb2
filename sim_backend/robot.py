"""The emulated robot: each motor controller of a configuration on its bus, behind a chosen link.

This is the hardware a daemon sees when it runs against the twin. What it emulates is a layout
(:class:`~hubotd.sim_backend.layout.TwinBus`, one per bus): by default the robot of
docs/design.md §2, twelve XM430-W350 servos on the Dynamixel bus ``dxl`` and two ODrive axes on
the CAN bus ``can``; a configuration gives its own (``hubotd.config.buses.twin_layout``: the
same robot with its arms on Feetech STS3215 servos, ``config/hubot-sts.toml``). Each device
answers its real wire protocol. What moves their shafts is pluggable (``actuator_factory``): the
simple motor model by default (``--physics none``), the PyBullet world later.

Links (``link=``):

- ``memory``: an in-memory serial pair per serial bus and a python-can ``virtual`` channel per
  CAN bus, for a daemon in the same process (:meth:`EmulatedRobot.serial_port_of` is the
  daemon's end);
- ``pty``: a pty per serial bus and an slcan adapter emulated on a pty per CAN bus, for a daemon
  in another process that opens them exactly like a USB-serial and a USB-CAN adapter;
- ``vcan``: the pty serial buses, and SocketCAN ``vcan0`` for the CAN bus where the kernel has
  it.

Faults can be injected on purpose (:class:`Fault`, :meth:`EmulatedRobot.apply`), from tests and
from ``hubotd twin --fault``.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable, Collection, Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import can

from hubotd.protocol.cansimple import NODE_ID_MAX, AxisError
from hubotd.protocol.dynamixel import MAX_ID as SERVO_ID_MAX
from hubotd.sim_backend.can_links import SlcanPtyLink, vcan_available, vcan_link, virtual_link
from hubotd.sim_backend.can_lockstep import LockstepCanLink
from hubotd.sim_backend.layout import (
    HARDWARE_ERRORS,
    HUBOT_LAYOUT,
    HUBOT_SERVOS,
    HUBOT_WHEELS,
    BusEmulator,
    ServoEmulator,
    TwinBus,
    lockstep_hook,
)
from hubotd.sim_backend.motor_bank import MotorBank
from hubotd.sim_backend.odrive import EmulatedODriveAxis
from hubotd.sim_backend.physics import (
    Actuator,
    Clock,
    FirstOrderActuator,
    ManualClock,
    MonotonicClock,
    MotorModelParams,
)
from hubotd.sim_backend.realism import Realism
from hubotd.sim_backend.serial_links import MemorySerial, PtyLink, memory_serial_pair

if TYPE_CHECKING:  # pybullet prints to stdout when imported: only load it when it is used
    from hubotd.sim_backend.world import HubotWorld

log = logging.getLogger(__name__)

__all__ = [
    "CLOCKS",
    "FAULT_HELP",
    "HUBOT_SERVOS",
    "HUBOT_WHEELS",
    "LINKS",
    "PHYSICS",
    "EmulatedRobot",
    "Fault",
    "build_robot",
    "simple_actuators",
]

#: The wheel motors of the simple model: hub motors on ODrives reach ~30 rad/s (2.4 m/s on a
#: 0.08 m wheel) and 20 rad/s² is a gentle start for a 30 kg base.
SIMPLE_WHEEL_MODEL = MotorModelParams(max_velocity=30.0, max_acceleration=20.0, idle_current=0.2)

LINKS = ("memory", "pty", "vcan")

ActuatorFactory = Callable[[str, Clock], Actuator]


def simple_actuators(name: str, clock: Clock) -> Actuator:
    """The motor model of ``--physics none``: first-order, velocity and acceleration limited
    (the wheel model for Hubot's wheels; :class:`EmulatedRobot` gives it to every ODrive)."""
    if name in HUBOT_WHEELS:
        return FirstOrderActuator(clock, SIMPLE_WHEEL_MODEL)
    return FirstOrderActuator(clock)


PHYSICS = ("pybullet", "none")
CLOCKS = ("realtime", "lockstep")


def build_robot(
    *,
    link: str = "memory",
    physics: str = "pybullet",
    clock: str = "realtime",
    period: float = 0.01,
    gui: bool = False,
    fault_seed: int = 0,
    servos: Collection[str] | None = None,
    wheels: bool = True,
    layout: Sequence[TwinBus] = HUBOT_LAYOUT,
) -> EmulatedRobot:
    """The emulated robot with the chosen physics and clock (not started).

    ``layout`` is what it emulates (default: Hubot as ``config/sim.toml`` wires it).
    ``servos`` (joint names of the layout's serial buses) and ``wheels`` build part of the
    robot: only those servos, with or without the CAN buses' ODrives (see
    :class:`EmulatedRobot`).

    ``physics='pybullet'``: the joints are simulated in a :class:`HubotWorld`; ``'none'``: the
    simple motor model. ``clock='lockstep'``: simulated time advances ``period`` seconds per
    control cycle of the daemon (each cyclic read on the first serial bus); ``'realtime'``: it
    follows the wall clock.
    """
    if physics not in PHYSICS:
        raise ValueError(f"physics {physics!r}: expected one of {', '.join(PHYSICS)}")
    if clock not in CLOCKS:
        raise ValueError(f"clock {clock!r}: expected one of {', '.join(CLOCKS)}")
    if not 0.0 < period <= 0.1:
        raise ValueError(f"control period {period!r} s: expected 0 < period <= 0.1")
    sim_clock: Clock = ManualClock() if clock == "lockstep" else MonotonicClock()
    world = None
    factory: ActuatorFactory = simple_actuators
    if physics == "pybullet":
        from hubotd.sim_backend.world import HubotWorld

        world = HubotWorld(sim_clock, gui=gui)
        pybullet_world = world

        def factory(name: str, _clock: Clock) -> Actuator:
            return pybullet_world.actuator(name)

    try:
        return EmulatedRobot(
            link=link,
            clock=sim_clock,
            actuator_factory=factory,
            fault_seed=fault_seed,
            lockstep_period=period if clock == "lockstep" else None,
            world=world,
            servos=servos,
            wheels=wheels,
            layout=layout,
        )
    except BaseException:
        if world is not None:
            world.close()
        raise


# --------------------------------------------------------------------------- faults

#: The faults that name a servo by id.
_SERVO_FAULTS = ("silent", "hw-error", "overheat", "undervoltage", "torque-loss", "hand")

FAULT_HELP = """\
fault grammar: KIND[:ARG...][@SECONDS]  (applied SECONDS after start, default at once)
  silent:ID                   servo ID stops answering (even ping)
  hw-error:ID:WHAT            hardware error on servo ID; WHAT: overload, overheating,
                              input-voltage, and on a Dynamixel servo also electrical-shock,
                              encoder (an STS3215's overload is a blocked horn)
  overheat:ID                 servo ID's thermal shutdown (as hw-error:ID:overheating)
  undervoltage:ID[:VOLTS]     servo ID's supply drops to VOLTS (default below the model's
                              limit: 9.0 V for an XM430, 3.5 V for an STS3215): an input
                              voltage error, torque kept
  torque-loss:ID              servo ID restarts as in a brown-out: torque off, RAM reset,
                              no error bit (only a read of Torque Enable shows it)
  hand:ID:LO:HI[:SECONDS]     a person turns servo ID's shaft by hand (torque off) from where
                              it is to LO, to HI and back, in SECONDS (default 4): what
                              hubotd motors calibrate records as the range of motion
  corrupt:RATE | drop:RATE | garbage:RATE
                              on every serial bus: this fraction of replies gets a flipped
                              byte / is lost / is preceded by garbage bytes
  latency:MS                  on every serial bus: each request's replies wait MS ms (0-100),
                              as a USB-serial adapter's latency timer holds them (16 ms by
                              default on FTDI chips; not in lockstep, which has no time)
  heartbeat-stop:NODE         ODrive NODE stops sending heartbeats
  axis-error:NODE:NAME        ODrive NODE reports an axis error (e.g. motor_over_temp)
  slcan-garbage               one malformed line on each slcan link (pty link only)
  unplug:BUS                  the adapter of bus BUS (e.g. dxl, can) disappears (pty / slcan
                              link only)
A servo ID or ODrive NODE names a device of this twin (Hubot: servos 1-12 on dxl, nodes 0-1)."""


@dataclass(frozen=True, slots=True)
class Fault:
    """One fault to inject, parsed from the grammar in :data:`FAULT_HELP`.

    :meth:`check` checks the grammar alone; whether the device or bus it names is in a given
    twin is :meth:`EmulatedRobot.check`'s."""

    kind: str
    args: tuple[str, ...] = ()
    at: float = 0.0  # seconds after start

    @classmethod
    def parse(cls, text: str) -> Fault:
        spec, _, when = text.partition("@")
        kind, *args = spec.split(":")
        at = 0.0
        if when:
            try:
                at = float(when)
            except ValueError:
                raise ValueError(
                    f"fault {text!r}: time {when!r} after '@' is not a number"
                ) from None
            if at < 0:
                raise ValueError(f"fault {text!r}: time must be >= 0")
        fault = cls(kind, tuple(args), at)
        fault.check()
        return fault

    def check(self) -> None:
        arity = {
            "silent": 1,
            "hw-error": 2,
            "overheat": 1,
            "undervoltage": (1, 2),
            "torque-loss": 1,
            "hand": (3, 4),
            "corrupt": 1,
            "drop": 1,
            "garbage": 1,
            "latency": 1,
            "heartbeat-stop": 1,
            "axis-error": 2,
            "slcan-garbage": 0,
            "unplug": 1,
        }
        if self.kind not in arity:
            raise ValueError(f"unknown fault kind {self.kind!r}; expected one of {sorted(arity)}")
        wanted = arity[self.kind]
        allowed = wanted if isinstance(wanted, tuple) else (wanted,)
        if len(self.args) not in allowed:
            how = " or ".join(map(str, allowed))
            raise ValueError(f"fault {self.kind!r} takes {how} argument(s), got {list(self.args)}")
        if self.kind in _SERVO_FAULTS:
            _servo_id(self.args[0])
        if self.kind == "hand":
            values = [_number(a, "hand") for a in self.args[1:]]
            if not all(-2 * math.pi <= v <= 2 * math.pi for v in values[:2]):
                raise ValueError(f"fault hand: LO, HI {values[:2]}: expected shaft angles in rad")
            if len(values) == 3 and not 0.5 <= values[2] <= 600:
                raise ValueError(f"fault hand: {values[2]} s: expected 0.5 .. 600 s")
        if self.kind == "undervoltage" and len(self.args) == 2:
            volts = _number(self.args[1], "undervoltage")
            if not 0.0 <= volts <= 30.0:
                raise ValueError(f"fault undervoltage: {volts} V outside 0..30")
        if self.kind == "hw-error" and self.args[1] not in HARDWARE_ERRORS:
            raise ValueError(
                f"hw-error {self.args[1]!r}: expected one of {', '.join(HARDWARE_ERRORS)}"
            )
        if self.kind in ("corrupt", "drop", "garbage"):
            rate = _number(self.args[0], self.kind)
            if not 0.0 <= rate <= 1.0:
                raise ValueError(f"fault {self.kind}: rate {rate} outside 0..1")
        if self.kind == "latency":
            ms = _number(self.args[0], "latency")
            if not 0.0 <= ms <= 100.0:
                raise ValueError(f"fault latency: {ms} ms outside 0..100")
        if self.kind in ("heartbeat-stop", "axis-error"):
            _node_id(self.args[0])
        if self.kind == "axis-error":
            _axis_error(self.args[1])
        if self.kind == "unplug" and not self.args[0]:
            raise ValueError("fault unplug: expected the name of a bus, e.g. unplug:dxl")


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"fault {what}: {text!r} is not a number") from None


def _servo_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"servo id {text!r} is not an integer") from None
    if not 0 <= value <= SERVO_ID_MAX:
        raise ValueError(f"servo id {value}: expected 0..{SERVO_ID_MAX}")
    return value


def _node_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise ValueError(f"ODrive node {text!r} is not an integer") from None
    if not 0 <= value <= NODE_ID_MAX:
        raise ValueError(f"ODrive node {value}: expected 0..{NODE_ID_MAX}")
    return value


def _axis_error(text: str) -> AxisError:
    try:
        return AxisError[text.upper().replace("-", "_")]
    except KeyError:
        names = ", ".join(e.name.lower() for e in AxisError if e.name)
        raise ValueError(f"axis error {text!r}: expected one of {names}") from None


# --------------------------------------------------------------------------- the robot


@dataclass(slots=True)
class _CanEnd:
    """One emulated CAN bus's link: what the daemon passes to ``can.Bus``, the emulators' end,
    and the adapter or lockstep link behind them (closed by :meth:`EmulatedRobot.stop`)."""

    kwargs: dict[str, Any]
    bus: can.BusABC
    slcan: SlcanPtyLink | None = None
    lockstep: LockstepCanLink | None = None


def _choose(
    layout: Sequence[TwinBus], servos: Collection[str] | None, wheels: bool
) -> list[TwinBus]:
    """The buses of ``layout`` that a part of the robot keeps: the serial buses with only the
    ``servos`` named (all when None), and the CAN buses when ``wheels``."""
    names = [b.name for b in layout]
    if len(set(names)) != len(names):
        raise ValueError(f"twin buses {names}: each name once")
    every = [j for b in layout if b.serial for j in b.devices]
    if len(set(every)) != len(every):
        raise ValueError(f"twin servos {every}: a joint on two buses")
    if servos is not None:
        unknown = sorted(set(servos) - set(every))
        if unknown:
            raise ValueError(
                f"servos {', '.join(unknown)}: this twin's servos are {', '.join(every) or 'none'}"
            )
    chosen: list[TwinBus] = []
    for b in layout:
        if not b.serial:
            if wheels:
                chosen.append(b)
            continue
        devices = {j: i for j, i in b.devices.items() if servos is None or j in servos}
        chosen.append(TwinBus(b.name, b.kind, devices, b.rate))
    return chosen


class EmulatedRobot:
    """Every emulated motor controller of a layout, on the chosen link. ``start()`` / ``stop()``.

    ``layout`` (default: Hubot, :data:`~hubotd.sim_backend.layout.HUBOT_LAYOUT`) names the buses
    and the devices on them. ``servos`` names the servos to emulate (default: every one of the
    serial buses, with their ids); the others are absent from their bus, as if unplugged.
    ``wheels=False`` leaves the CAN buses out. A part of the robot answers exactly as the same
    part of the whole robot does (the shafts are independent), at less cost per cycle: the
    handover experiment displays on the right arm alone (docs/twin.md, "Speed (lockstep)").

    Lockstep (``lockstep_period``): the first serial bus's cyclic read is the clock, one control
    period per read; a layout without a serial bus has no lockstep clock and is refused.
    """

    def __init__(
        self,
        *,
        link: str = "memory",
        clock: Clock | None = None,
        actuator_factory: ActuatorFactory = simple_actuators,
        fault_seed: int = 0,
        lockstep_period: float | None = None,
        world: HubotWorld | None = None,
        servos: Collection[str] | None = None,
        wheels: bool = True,
        layout: Sequence[TwinBus] = HUBOT_LAYOUT,
    ) -> None:
        if link not in LINKS:
            raise ValueError(f"link {link!r}: expected one of {', '.join(LINKS)}")
        self.layout: tuple[TwinBus, ...] = tuple(_choose(layout, servos, wheels))
        serial = [b for b in self.layout if b.serial]
        can_buses = [b for b in self.layout if not b.serial]
        if link == "vcan" and can_buses and not vcan_available():
            raise RuntimeError("link 'vcan' needs a SocketCAN vcan0 interface, which is absent")
        if link == "vcan" and len(can_buses) > 1:
            raise ValueError("link 'vcan' carries one CAN bus (vcan0); this layout has more")
        if lockstep_period is not None and not serial:
            raise ValueError(
                "lockstep needs a serial bus: the daemon's cyclic read on it is the clock"
            )
        self.link = link
        self.clock: Clock = clock or MonotonicClock()
        #: The simple model's shafts of every servo, as one bank (``--physics none``).
        self.motor_bank: MotorBank | None = None
        joints = [(b, j, i) for b in serial for j, i in b.devices.items()]
        actuators: dict[str, Actuator]
        if actuator_factory is simple_actuators:
            self.motor_bank = MotorBank(self.clock, n=max(1, len(joints)))
            actuators = {j: self.motor_bank.joint(k) for k, (_, j, _) in enumerate(joints)}
        else:
            actuators = {j: actuator_factory(j, self.clock) for _, j, _ in joints}
        #: Every emulated servo by joint name, whatever its bus and family.
        self.servos: dict[str, Any] = {
            j: b.family.servo(i, actuators[j], self.clock, b.rate) for b, j, i in joints
        }
        self._bus_of: dict[str, TwinBus] = {j: b for b, j, _ in joints}
        self.wheels = bool(can_buses)
        self._fault_seed = fault_seed
        self._ptys: dict[str, PtyLink] = {}
        self._memory_ends: dict[str, tuple[MemorySerial, MemorySerial]] = {}
        self._can: dict[str, _CanEnd] = {}
        #: The bus emulator of each serial bus, by bus name (while started).
        self.serial_buses: dict[str, BusEmulator] = {}
        self.axes: dict[str, EmulatedODriveAxis] = {}
        self._wheel_actuators: dict[str, Actuator] = {
            j: (
                FirstOrderActuator(self.clock, SIMPLE_WHEEL_MODEL)
                if actuator_factory is simple_actuators
                else actuator_factory(j, self.clock)
            )
            for b in can_buses
            for j in b.devices
        }
        self._timers: list[threading.Timer] = []
        self._started = False
        if lockstep_period is not None and not hasattr(self.clock, "advance"):
            raise ValueError("lockstep_period needs a ManualClock")
        self.lockstep_period = lockstep_period
        #: The PyBullet world behind the actuators, if any; closed by stop().
        self.world = world

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> EmulatedRobot:
        if self._started:
            return self
        # Lockstep in one process: no thread anywhere in the twin (the serial buses served in
        # the daemon's thread, the CAN links delivering frames as they are sent), so a run is
        # the same whatever the machine's load (docs/twin.md, "Speed (lockstep)").
        inline = self.link == "memory" and self.lockstep_period is not None
        for k, bus in enumerate(b for b in self.layout if b.serial):
            if self.link == "memory":
                ends = memory_serial_pair(bus.name)
                self._memory_ends[bus.name] = ends
                device: Any = ends[1]
            else:
                pty = PtyLink()
                self._ptys[bus.name] = pty
                device = pty.device
            servos = [self.servos[j] for j in bus.devices]
            self.serial_buses[bus.name] = bus.family.bus(
                device, servos, seed=self._fault_seed + k, baudrate=bus.rate,
                name=f"{bus.name}-emulator",
            )  # fmt: skip
        for bus in (b for b in self.layout if not b.serial):
            self._can[bus.name] = self._open_can(bus, inline)
        if self.lockstep_period is not None:
            self._hook_lockstep(self.lockstep_period, inline)
        for emulator in self.serial_buses.values():
            if inline:
                emulator.start_inline()  # the bus answers in the daemon's thread, at once
            else:
                emulator.start()
        for bus in (b for b in self.layout if not b.serial):
            for name, node in bus.devices.items():
                axis = EmulatedODriveAxis(
                    node, self._can[bus.name].bus, self._wheel_actuators[name], self.clock
                )
                axis.start()
                self.axes[name] = axis
        self._started = True
        log.info(
            "emulated robot started on link %s: %s",
            self.link,
            ", ".join(f"{b.name} ({b.kind}, {len(b.devices)})" for b in self.layout),
        )
        return self

    def _open_can(self, bus: TwinBus, inline: bool) -> _CanEnd:
        if self.link == "memory":
            if inline:
                link = LockstepCanLink.open()
                return _CanEnd(link.can_kwargs, link.end(), lockstep=link)
            kwargs, end = virtual_link()
            return _CanEnd(kwargs, end)
        if self.link == "pty":
            slcan = SlcanPtyLink(bus.rate)
            return _CanEnd(dict(slcan.driver_kwargs), slcan.emulator_bus, slcan=slcan)
        kwargs, end = vcan_link()
        return _CanEnd({**kwargs, "bitrate": bus.rate}, end)

    def _hook_lockstep(self, period: float, inline: bool) -> None:
        """Every cyclic read of the daemon on the first serial bus is one control period of sim
        time; in one process the ODrives then send their cyclic messages at the new time."""
        first = next(b for b in self.layout if b.serial)
        advance = lockstep_hook(self.clock, period, first.family.is_cycle)
        emulator = self.serial_buses[first.name]
        if not inline:
            emulator.on_request = advance
            return
        clock, axes = self.clock, self.axes

        def hook(request: object) -> None:
            before = clock.now()
            advance(request)
            if clock.now() != before:
                for axis in axes.values():
                    axis.tick()

        emulator.on_request = hook

    def stop(self) -> None:
        """Stop every emulator and close the links. Idempotent."""
        for timer in self._timers:
            timer.cancel()
        self._timers.clear()
        for axis in self.axes.values():
            axis.stop()
        self.axes.clear()
        for emulator in self.serial_buses.values():
            emulator.stop()
        self.serial_buses.clear()
        for end in self._can.values():
            if end.slcan is not None:
                end.slcan.close()  # also shuts the emulator-side bus down
            else:
                end.bus.shutdown()
            if end.lockstep is not None:
                end.lockstep.close()
        self._can.clear()
        for pty in self._ptys.values():
            pty.close()
        self._ptys.clear()
        for ends in self._memory_ends.values():
            for port in ends:
                port.close()
        self._memory_ends.clear()
        if self.world is not None:
            self.world.close()
        self._started = False

    def __enter__(self) -> EmulatedRobot:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # ------------------------------------------------------------------ what a daemon opens

    def _bus_name(self, name: str | None, serial: bool) -> str:
        """``name`` when it is one of this twin's serial (or CAN) buses; None: the first."""
        what = "serial" if serial else "CAN"
        names = [b.name for b in self.layout if b.serial == serial]
        if name is None:
            if not names:
                raise RuntimeError(f"this twin has no {what} bus")
            return names[0]
        if name not in names:
            raise KeyError(f"{what} bus {name!r}: this twin's are {', '.join(names) or 'none'}")
        return name

    def serial_port_of(self, name: str | None = None) -> MemorySerial:
        """The daemon's end of serial bus ``name`` (default the first), link ``memory`` only."""
        bus = self._bus_name(name, serial=True)
        if bus not in self._memory_ends:
            raise RuntimeError(f"link {self.link!r} has no in-memory serial port; use endpoints()")
        return self._memory_ends[bus][0]

    @property
    def serial_port(self) -> MemorySerial:
        """The daemon's end of the first serial bus (Hubot's ``dxl``), link ``memory`` only."""
        return self.serial_port_of()

    def serial_path_of(self, name: str | None = None) -> str:
        """The pty path of serial bus ``name`` (default the first; links ``pty`` and ``vcan``)."""
        bus = self._bus_name(name, serial=True)
        if bus not in self._ptys:
            raise RuntimeError(f"link {self.link!r} has no serial device path")
        return self._ptys[bus].path

    @property
    def serial_path(self) -> str:
        """The pty path of the first serial bus (Hubot's ``dxl``)."""
        return self.serial_path_of()

    def bus_emulator(self, name: str | None = None) -> BusEmulator:
        """The emulator of serial bus ``name`` (default the first), while started."""
        bus = self._bus_name(name, serial=True)
        if bus not in self.serial_buses:
            raise RuntimeError("the robot is not started")
        return self.serial_buses[bus]

    @property
    def dxl_bus(self) -> Any:
        """The emulator of the first serial bus (Hubot's Dynamixel bus ``dxl``), or None
        before start."""
        return next(iter(self.serial_buses.values()), None)

    def can_kwargs_of(self, name: str | None = None) -> dict[str, Any]:
        """What the daemon passes to ``can.Bus`` for CAN bus ``name`` (default the first)."""
        bus = self._bus_name(name, serial=False)
        if bus not in self._can:
            raise RuntimeError("the robot is not started")
        return dict(self._can[bus].kwargs)

    @property
    def can_kwargs(self) -> dict[str, Any]:
        """What the daemon passes to ``can.Bus`` for the first CAN bus (Hubot's ``can``)."""
        return self.can_kwargs_of()

    @property
    def can_clock(self) -> Callable[[], float] | None:
        """The clock a CAN driver should stamp frames with, or None for the wall clock.

        On the lockstep link the ODrives send at simulated times, and the driver must judge
        their freshness in simulated time too (``ODriveBus(clock=...)``).
        """
        lockstep = any(end.lockstep is not None for end in self._can.values())
        return self.clock.now if lockstep else None

    def endpoints(self) -> dict[str, Any]:
        """The endpoints-file content for a daemon in another process."""
        can_entries = {
            name: {k: v for k, v in end.kwargs.items() if k in ("interface", "channel", "bitrate")}
            for name, end in self._can.items()
        }
        serial = {b.name: self.serial_path_of(b.name) for b in self.layout if b.serial}
        return {"serial": serial, "can": can_entries}

    # ------------------------------------------------------------------ realism

    def apply_realism(self, realism: Realism) -> None:
        """Set a realism profile's knobs on the started twin's buses (docs/twin.md, "Realism"):
        every serial bus's latency timer, corrupted, lost and garbage-prefixed replies; every
        ODrive axis's heartbeat jitter and error frames; each random stream from the profile's
        seed. An ideal profile sets them all to zero. A latency needs a bus served on its own
        thread (the real-time twin): in lockstep, which answers inline, it would only stall."""
        if not self.serial_buses and not self.axes:
            raise RuntimeError("the robot is not started")
        s, c = realism.serial, realism.can
        for k, emulator in enumerate(self.serial_buses.values()):
            emulator.latency_s = s.latency_timer_ms / 1000.0
            emulator.corrupt_rate = s.crc_error_rate
            emulator.drop_rate = s.lost_reply_rate
            emulator.garbage_rate = s.garbage_rate
            emulator.reseed(realism.seed * 100 + k)
        for axis in self.axes.values():
            axis.heartbeat_jitter_s = c.heartbeat_jitter_ms / 1000.0
            axis.error_frame_rate = c.error_frame_rate
            axis.seed_realism(realism.seed)
        if not realism.ideal:
            log.info("realism %s: %s", realism.name, realism.as_dict())

    # ------------------------------------------------------------------ faults

    def schedule(self, faults: Iterable[Fault]) -> None:
        """Apply each fault now or ``fault.at`` seconds from now (each checked first)."""
        faults = list(faults)
        for fault in faults:
            self.check(fault)
        for fault in faults:
            if fault.at <= 0:
                self.apply(fault)
                continue
            timer = threading.Timer(fault.at, self.apply, args=(fault,))
            timer.name = f"fault-{fault.kind}"
            timer.daemon = True
            timer.start()
            self._timers.append(timer)

    def _servo_by_id(self, text: str) -> tuple[ServoEmulator, TwinBus]:
        servo_id = int(text)
        found = [(s, self._bus_of[j]) for j, s in self.servos.items() if s.id == servo_id]
        if not found:
            ids = sorted({s.id for s in self.servos.values()})
            raise ValueError(
                f"servo {servo_id} is not in this twin (its servos: "
                f"{', '.join(map(str, ids)) or 'none'})"
            )
        if len(found) > 1:
            buses = " and ".join(b.name for _, b in found)
            raise ValueError(f"servo id {servo_id} is on buses {buses}: the fault is ambiguous")
        return found[0]

    def check(self, fault: Fault) -> None:
        """ValueError when ``fault`` names a device or bus this twin does not have, or needs a
        link it is not on (before anything is applied)."""
        fault.check()
        kind, args = fault.kind, fault.args
        if kind in _SERVO_FAULTS:
            try:
                self._servo_by_id(args[0])
            except ValueError as exc:
                raise ValueError(f"fault {kind}:{args[0]}: {exc}") from None
        if kind in ("heartbeat-stop", "axis-error"):
            nodes = sorted(n for b in self.layout if not b.serial for n in b.devices.values())
            if int(args[0]) not in nodes:
                raise ValueError(
                    f"fault {kind}:{args[0]}: this twin has no ODrive node {args[0]} (its "
                    f"nodes: {', '.join(map(str, nodes)) or 'none'})"
                )
        if kind == "slcan-garbage" and self.link != "pty":
            raise ValueError("slcan-garbage needs the pty link (an slcan adapter)")
        if kind == "unplug":
            names = [b.name for b in self.layout]
            if args[0] not in names:
                raise ValueError(
                    f"unplug {args[0]!r}: expected a bus of this twin: {' or '.join(names)}"
                )
            serial = next(b for b in self.layout if b.name == args[0]).serial
            if self.link == "memory" or (not serial and self.link != "pty"):
                what = "a pty link" if serial else "the pty link (an slcan adapter)"
                raise ValueError(f"unplug:{args[0]} needs {what}")

    def _turn_by_hand(self, servo: ServoEmulator, lo: float, hi: float, seconds: float) -> None:
        """A person's hand on the horn: the shaft goes smoothly from where it is to ``lo``, to
        ``hi`` and back, over ``seconds`` of wall time, on a thread (a person does not wait for
        the bus). A servo with torque on resists a hand: then nothing moves, as on the robot."""
        actuator = servo.actuator
        start = actuator.state().position
        legs = [(start, lo), (lo, hi), (hi, start)]
        total = sum(abs(b - a) for a, b in legs) or 1.0

        def position_at(distance: float) -> float:  # along the three legs, at even speed
            for a, b in legs:
                span = abs(b - a)
                if distance <= span:
                    return a + (b - a) * (distance / span if span else 1.0)
                distance -= span
            return start

        def run() -> None:
            t0 = time.monotonic()
            while True:
                where = position_at(min(1.0, (time.monotonic() - t0) / seconds) * total)
                if servo.torque_enabled:
                    log.warning("hand on servo %d: torque is on, the shaft resists", servo.id)
                    return
                set_position = getattr(actuator, "set_position", None)
                if set_position is not None:
                    set_position(where)
                if time.monotonic() - t0 >= seconds:
                    return
                time.sleep(0.02)

        threading.Thread(target=run, name=f"hand-{servo.id}", daemon=True).start()

    def apply(self, fault: Fault) -> None:
        self.check(fault)
        log.warning("injecting fault %s %s", fault.kind, ":".join(fault.args))
        kind, args = fault.kind, fault.args
        if kind in _SERVO_FAULTS:
            servo, bus = self._servo_by_id(args[0])
            family = bus.family
            if kind == "silent":
                servo.silent = True
            elif kind == "hw-error":
                family.hardware_error(servo, args[1])
            elif kind == "overheat":
                family.hardware_error(servo, "overheating")
            elif kind == "undervoltage":
                volts = float(args[1]) if len(args) > 1 else family.undervoltage_default
                family.set_supply(servo, volts)
            elif kind == "torque-loss":
                family.brown_out(servo)
            else:  # hand
                seconds = float(args[3]) if len(args) > 3 else 4.0
                self._turn_by_hand(servo, float(args[1]), float(args[2]), seconds)
            return
        axis_by_node = {a.node_id: a for a in self.axes.values()}
        if kind in ("corrupt", "drop", "garbage"):
            if not self.serial_buses:
                raise RuntimeError("the robot is not started")
            for emulator in self.serial_buses.values():
                setattr(emulator, f"{kind}_rate", float(args[0]))
        elif kind == "latency":
            if not self.serial_buses:
                raise RuntimeError("the robot is not started")
            for emulator in self.serial_buses.values():
                emulator.latency_s = float(args[0]) / 1000.0
        elif kind == "heartbeat-stop":
            axis_by_node[int(args[0])].heartbeat_enabled = False
        elif kind == "axis-error":
            axis_by_node[int(args[0])].inject_error(_axis_error(args[1]))
        elif kind == "slcan-garbage":
            for end in self._can.values():
                if end.slcan is not None:
                    end.slcan.emulator.inject_garbage(b"tZZZ8nonsense")
        elif kind == "unplug":
            name = args[0]
            if name in self._ptys:
                unplugged = self.serial_buses.get(name)
                if unplugged is not None:
                    unplugged.stop()
                self._ptys[name].close()
            else:
                slcan = self._can[name].slcan
                assert slcan is not None  # check() refused a CAN unplug off the pty link
                slcan.emulator.unplug()
