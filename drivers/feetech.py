"""Feetech SCS/STS serial bus servos (the STS3215 of SO-100/SO-101-style arms): the transport.

:class:`FeetechTransport` is every exchange with a Feetech servo on one serial port: the port,
its deadlines, the flush of stale input and the wire tap are
:class:`~hubotd.drivers.serial_transport.SerialTransport`'s (shared with Dynamixel); this module
builds the requests of :mod:`hubotd.protocol.feetech` and reads their status packets with the
protocol's stream parser, which skips and counts damaged packets. The bus driver and the motor
setup tools of the family build on it.

What differs from Dynamixel on the wire (``../shared/reference/feetech.md``): the checksum is one
byte, so one damaged span in 256 passes it (the parser says so); a status packet has no marker
that tells it from an instruction, so the parser is told it reads replies; a Sync Read is
answered by each servo with its own status packet, in the order of the ids asked, and a servo
that does not answer leaves its slot empty (the SDK's group reader gives up there, this one
reads on until the deadline, so the servos after a silent one are still read).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

from hubotd.drivers.base import (
    ControlMode,
    JointConfig,
    LifecycleState,
    MotorBus,
    MotorReading,
    Recovery,
)
from hubotd.drivers.errors import (
    BusTimeoutError,
    BusUnavailableError,
    ConfigError,
    DeviceMismatchError,
    DriverError,
    DriverProtocolError,
    LifecycleError,
)
from hubotd.drivers.serial_transport import SerialPort, SerialTransport
from hubotd.drivers.supervisor import Backoff, BusSupervisor
from hubotd.protocol import feetech as fe
from hubotd.protocol.control_table import ControlTable
from hubotd.protocol.errors import ProtocolError
from hubotd.protocol.feetech_table import (
    BAUD_RATES,
    FEEDBACK_ADDRESS,
    FEEDBACK_LENGTH,
    LOCK_REGISTER,
    LOCKED,
    OFFSET_MAX,
    UNLOCKED,
    OperatingMode,
    decode_feedback,
    feetech_model_by_name,
    feetech_model_by_number,
)

log = logging.getLogger(__name__)

#: Bytes of a status packet around its parameters: FF FF, id, length, error, checksum.
STATUS_OVERHEAD = 6
#: Bytes of a Ping's answer (a status packet without parameters).
PING_REPLY_BYTES = STATUS_OVERHEAD


@dataclass(frozen=True, slots=True)
class FeetechBusConfig:
    """Bus-wide settings. Defaults suit STS3215 servos on a Feetech URT-1 / Waveshare bus adapter
    at 1 Mbit/s.

    ``timeout`` is the wait for the first byte of a reply on top of the bytes' transfer time: an
    STS3215 answers after its Return Delay (set to 0 by the driver) plus well under a
    millisecond; 10 ms covers a CH340/CH343 or FTDI adapter whose latency timer is 1 ms, with
    room for scheduling jitter. At the FTDI default of 16 ms every exchange waits that long:
    ``docs/motors.md`` says how to set it.
    """

    port: str
    baudrate: int = 1_000_000
    model: str = "STS3215"
    timeout: float = 0.010
    retries: int = 1
    #: Timeout and tries for the one-off calls of configure, activate and the setup tools, where
    #: waiting a little longer is cheap and giving up would fail the whole start-up.
    setup_timeout: float = 0.05
    setup_retries: int = 3
    fault_after: int = 5
    #: Cycles between the torque checks (one Sync Read of Torque_Enable): 30 is 0.3 s at
    #: 100 Hz, so a silent torque loss shows within a second, as on the Dynamixel bus.
    slow_every: int = 30
    #: N·m at 100 % load, to report effort: the STS3215's stall torque at 7.4 V (19.5 kg·cm in
    #: Feetech's datasheet of the 7.4 V version; 30 kg·cm for the 12 V one: set it there).
    stall_torque: float = 1.91

    def __post_init__(self) -> None:
        if self.baudrate not in BAUD_RATES.values():
            rates = ", ".join(str(r) for r in sorted(BAUD_RATES.values(), reverse=True))
            raise ConfigError(f"feetech baudrate={self.baudrate}: expected one of {rates}")
        if not 0 < self.timeout <= 1.0:
            raise ConfigError(f"feetech timeout={self.timeout}: expected 0 < timeout <= 1 s")
        if not 0 < self.setup_timeout <= 2.0:
            raise ConfigError(
                f"feetech setup_timeout={self.setup_timeout}: expected 0 < timeout <= 2 s"
            )
        if self.retries < 0 or self.setup_retries < 0:
            raise ConfigError(
                f"feetech retries={self.retries}, setup_retries={self.setup_retries}: expected >= 0"
            )
        if self.fault_after < 1:
            raise ConfigError(f"feetech fault_after={self.fault_after}: expected >= 1")
        if self.slow_every < 2:
            raise ConfigError(f"feetech slow_every={self.slow_every}: expected >= 2")
        if not 0 < self.stall_torque <= 20:
            raise ConfigError(f"feetech stall_torque={self.stall_torque}: expected 0 < N·m <= 20")


class FeetechTransport(SerialTransport[fe.StatusPacket]):
    """Feetech SCS/STS packets on one serial port: every exchange with a servo.

    ``config`` gives the port, the rate and the timeouts: ``timeout`` for the cyclic exchange
    (:meth:`transact`, :meth:`sync_read`), ``setup_timeout`` and ``setup_retries`` for the
    one-off calls (:meth:`call` and the calls built on it). A ``port`` given here is used as it
    is and never closed by the transport. Not thread-safe: the bus serialises its callers.
    """

    def __init__(
        self, name: str, config: FeetechBusConfig, *, port: SerialPort | None = None
    ) -> None:
        parser = fe.PacketParser(fe.PacketKind.STATUS)
        super().__init__(
            name,
            config.port,
            config.baudrate,
            config.timeout,
            parser=parser,
            reply=fe.StatusPacket,
            port=port,
        )
        self.config = config
        self._fe_parser = parser  # the same parser, with its Feetech counts
        #: Replies of a Sync Read from an id not asked, a second from one id, or of another
        #: length: a crossed line or two servos sharing an id.
        self.counts["stray_replies"] = 0

    def parser_counters(self) -> Mapping[str, int]:
        s = self._fe_parser.stats
        return {
            "checksum_errors": s.bad_checksum,
            "length_errors": s.bad_length,
            "truncated_packets": s.truncated,
            "garbage_bytes": s.garbage_bytes,
        }

    # ------------------------------------------------------------------ packets

    def send(self, request: fe.Request) -> None:
        """Write one instruction packet; stale input is dropped first when it is answered."""
        self.send_bytes(request.encode(), reply=request.expects_reply())

    def transact(
        self, request: fe.Request, count: int, expect_bytes: int, timeout: float | None = None
    ) -> list[fe.StatusPacket]:
        """Send ``request`` and collect up to ``count`` status packets (:meth:`receive`); one
        try. ``count`` 0: a packet nobody answers (a Sync Write, a broadcast)."""
        self.counts["transactions"] += 1
        self.send_bytes(request.encode(), reply=count > 0)
        if count == 0:
            return []
        return self.receive(count, expect_bytes, timeout)

    def call(
        self,
        request: fe.Request,
        reply_params: int = 0,
        *,
        timeout: float | None = None,
        retries: int | None = None,
        accept_errors: bool = False,
    ) -> fe.StatusPacket:
        """One request to one servo, tried ``retries`` more times (default: the config's
        ``setup_timeout`` and ``setup_retries``); raises BusTimeoutError on no valid reply,
        DriverError on an error bit in it unless ``accept_errors``: the bits are conditions the
        servo reports (low voltage, overload), not a refusal of the request, and the setup tools
        read and write a servo whatever its condition."""
        servo_id = getattr(request, "id", fe.BROADCAST_ID)
        wait = self.config.setup_timeout if timeout is None else timeout
        tries = (self.config.setup_retries if retries is None else retries) + 1
        size = STATUS_OVERHEAD + reply_params
        last = "no status packet"
        for attempt in range(tries):
            if attempt:
                self.counts["retries"] += 1
            if self.keepalive is not None:
                self.keepalive()
            end = time.monotonic() + wait
            replies = self.transact(request, 1, size, wait)
            # A late reply to an earlier exchange that timed out can arrive after the flush:
            # it is skipped, and this request's own reply is still read within the same wait.
            while replies and replies[0].id != servo_id:
                last = f"status from id {replies[0].id}, expected {servo_id}"
                left = end - time.monotonic()
                replies = self.receive(1, size, left) if left > 0 else []
            if not replies:
                continue
            status = replies[0]
            if not status.ok and not accept_errors:
                self.counts["status_errors"] += 1
                raise DriverError(
                    f"bus {self.name!r}: id {servo_id} answered {type(request).__name__} with "
                    f"{', '.join(status.describe())}"
                )
            return status
        raise BusTimeoutError(
            f"bus {self.name!r}: id {servo_id} gave no valid answer to {type(request).__name__} "
            f"after {tries} tries ({last})"
        )

    # ------------------------------------------------------------------ instructions

    def ping(self, servo_id: int, *, timeout: float | None = None) -> bool:
        """One Ping to ``servo_id``, no retry: True when it answered.
        ``timeout``: the wait for the first byte (default: the config's ``setup_timeout``)."""
        return bool(self.ping_replies(servo_id, timeout=timeout))

    def ping_replies(
        self, servo_id: int, *, timeout: float | None = None, replies: int = 1
    ) -> list[fe.StatusPacket]:
        """One Ping to ``servo_id``, no retry: the answers from that id, waiting for up to
        ``replies`` of them (two servos sharing an id both answer). An error bit in an answer
        is a condition the servo reports (low voltage, overload), not a refusal: it answered.
        ``timeout``: the wait for the first byte (default: the config's ``setup_timeout``)."""
        wait = self.config.setup_timeout if timeout is None else timeout
        end = time.monotonic() + wait
        size = replies * PING_REPLY_BYTES
        got = _ping_answers(self.transact(fe.Ping(servo_id), replies, size, wait), servo_id)
        # As in call(): a late answer to an earlier request (another id, or the same id's
        # reply carrying data) is skipped, and the wait goes on.
        while not got and (left := end - time.monotonic()) > 0:
            got = _ping_answers(self.receive(replies, size, left), servo_id)
        return got

    def broadcast_ping(self, window: float) -> list[fe.StatusPacket]:
        """One broadcast Ping: every servo that answers within ``window`` s, each reply adding
        its own bytes' time to the wait (the servos answer one after another)."""
        self.counts["transactions"] += 1
        self.send(fe.Ping(fe.BROADCAST_ID))
        got: list[fe.StatusPacket] = []
        deadline = time.monotonic() + window
        while (left := deadline - time.monotonic()) > 0:
            chunk = self.receive(fe.MAX_ID + 1, PING_REPLY_BYTES, timeout=left)
            got += chunk
            deadline += len(chunk) * PING_REPLY_BYTES * 10.0 / self.baudrate
        return _ping_answers(got, None)

    def read(
        self,
        servo_id: int,
        address: int,
        length: int,
        *,
        timeout: float | None = None,
        retries: int | None = None,
        what: str | None = None,
    ) -> bytes:
        """The ``length`` bytes at ``address`` of one servo (a :meth:`call`). DriverProtocolError
        for a reply of another length, naming ``what`` (the register) where given."""
        status = self.call(
            fe.Read(servo_id, address, length), length, timeout=timeout, retries=retries
        )
        if len(status.params) != length:
            raise DriverProtocolError(
                f"bus {self.name!r}: id {servo_id} returned {len(status.params)} bytes for "
                f"{what or f'address {address}'}, expected {length}"
            )
        return status.params

    def write(
        self,
        servo_id: int,
        address: int,
        data: bytes,
        *,
        timeout: float | None = None,
        retries: int | None = None,
    ) -> None:
        """Write ``data`` at ``address`` of one servo, confirmed by its status packet."""
        self.call(fe.Write(servo_id, address, data), timeout=timeout, retries=retries)

    def sync_write(self, address: int, length: int, data: Iterable[tuple[int, bytes]]) -> None:
        """One Sync Write of ``length`` bytes at ``address``, (id, bytes) per servo; no reply."""
        self.transact(fe.SyncWrite(address, length, tuple(data)), 0, 0)

    def sync_read(
        self, ids: Sequence[int], address: int, length: int
    ) -> tuple[dict[int, bytes], dict[int, int]]:
        """One Sync Read: ({id: data} of the servos that answered, {id: error byte} of those whose
        answer carried an error bit). Replies from ids not asked, repeated ones and replies of
        another length are dropped and counted (``stray_replies``)."""
        request = fe.SyncRead(address, length, tuple(ids))
        size = len(ids) * (STATUS_OVERHEAD + length)
        asked = set(ids)
        data: dict[int, bytes] = {}
        errors: dict[int, int] = {}
        for status in self.transact(request, len(ids), size):
            if status.id not in asked or status.id in data or len(status.params) != length:
                self.counts["stray_replies"] += 1
                continue
            data[status.id] = status.params
            if status.error:
                errors[status.id] = status.error
        return data, errors


def _ping_answers(packets: list[fe.StatusPacket], servo_id: int | None) -> list[fe.StatusPacket]:
    """The packets that answer a Ping (no parameters) from ``servo_id`` (None: any id)."""
    return [p for p in packets if not p.params and servo_id in (None, p.id)]


# --------------------------------------------------------------------------------------------
# The bus driver
# --------------------------------------------------------------------------------------------

#: Torque_Enable values (the STS memory table; 128 calibrates the middle, never written here).
_TORQUE_OFF, _TORQUE_ON = 0, 1
#: Raw position steps in one turn: the goals' range.
_TURN = 4096


class FeetechBus(MotorBus):
    """The STS servos of one Feetech bus, addressed by joint name.

    What it does on the wire, per lifecycle step:

    - configure: one scan that pings every configured id and reads its model number (every
      missing id and wrong model in one report); then per servo torque off and its EEPROM
      settings read: Return_Delay_Time 0, the operating mode (position), the joint's position
      limits as the servo's own angle limits (below the planner: the servo clamps a goal beyond
      them) and the joint's Homing_Offset when it has one; those the servo holds otherwise are
      written with the EEPROM unlocked, and locked again (none: nothing is written);
    - activate: goals = the measured positions, the speed of a move = the joint's velocity
      limit, torque on;
    - each cycle: one Sync Read of the 15-byte feedback block (position, speed, load, voltage,
      temperature, moving, current) of every servo; every ``slow_every`` cycles one Sync Read of
      Torque_Enable, so that torque off this driver did not command (a brown-out, an overload
      protection) shows as a fault; the goals by one Sync Write;
    - an error bit in a status (voltage, angle sensor, overheat, over-current, overload) is the
      joint's fault in words until a status without it; ``clear_faults`` sends the Reset
      instruction (it clears a latched protection) and turns torque back on.

    Position joints only. An STS3215 has no command watchdog (a Dynamixel's Bus Watchdog stops
    a servo whose master went quiet): a servo whose daemon hangs holds its last goal, which in
    position mode holds the arm still, and in velocity mode would keep it turning. So a
    velocity joint is refused; a hung daemon is stopped by systemd's watchdog, whose stop policy
    then parks and turns torque off (docs/motors.md, "Feetech").
    """

    wire: ClassVar[str] = "feetech"
    recovery: ClassVar[Recovery | None] = Recovery("reboot", "joint", "a Feetech servo")

    def __init__(
        self,
        name: str,
        joints: Iterable[JointConfig],
        config: FeetechBusConfig,
        *,
        port: SerialPort | None = None,
        backoff: Backoff | None = None,
    ) -> None:
        super().__init__(name, joints, fault_after=config.fault_after)
        self.config = config
        self.table: ControlTable = feetech_model_by_name(config.model)
        for j in self.joints.values():
            if not 0 <= j.device_id <= fe.MAX_ID:
                raise ConfigError(
                    f"joint {j.name}: Feetech id {j.device_id} out of range 0..{fe.MAX_ID}"
                )
            if j.mode is not ControlMode.POSITION:
                raise ConfigError(
                    f"joint {j.name}: mode {j.mode.value} on Feetech bus {name!r}: expected "
                    "position (an STS servo has no command watchdog: a hung daemon would leave "
                    "a velocity joint turning)"
                )
            if j.homing_offset is not None and abs(j.homing_offset) > OFFSET_MAX:
                raise ConfigError(
                    f"joint {j.name}: homing_offset {j.homing_offset} on Feetech bus {name!r}: "
                    f"expected -{OFFSET_MAX}..{OFFSET_MAX} steps (an STS3215's Homing_Offset)"
                )
        self.transport = FeetechTransport(name, config, port=port)
        self.transport.keepalive = self._keep_alive
        self._cfg = self.joints
        self._by_id = {j.device_id: j.name for j in self._cfg.values()}
        self._all_ids = tuple(sorted(self._by_id))
        self._ids = self._all_ids
        self._cycle = 0
        t = self.table
        self._goal = t["Goal_Position"]
        self._torque_reg = t["Torque_Enable"]
        #: Servos this driver turned torque on for and has not turned off since.
        self._torque_expected: set[int] = set()
        #: The fault each servo's last status reported, in words ("" = none).
        self._status_fault: dict[int, str] = {}
        #: Faults the servo does not report in its status (a torque loss), until a reset.
        self._device_fault: dict[int, str] = {}
        self._details: dict[int, Mapping[str, Any]] = {}
        self.supervisor = BusSupervisor(name, self._rebuild, backoff=backoff)

    # ------------------------------------------------------------------ introspection

    @property
    def wire_tap(self) -> Callable[[str, bytes], None] | None:
        """Called with ("tx", bytes) and ("rx", bytes) for the port's traffic (the recorder)."""
        return self.transport.wire_tap

    @wire_tap.setter
    def wire_tap(self, tap: Callable[[str, bytes], None] | None) -> None:
        self.transport.wire_tap = tap

    def link(self) -> dict[str, Any]:
        return {"port": self.config.port, **self.transport.timing()}

    def counters(self) -> dict[str, int]:
        return {**self.transport.counters(), "rebuilds": self.supervisor.rebuilds}

    def _never_opened(self) -> bool:
        return not self.transport.opened

    def _write_reg(self, servo_id: int, name: str, raw: int) -> None:
        r = self.table[name]
        self.transport.write(servo_id, r.address, r.encode(raw))

    def _read_reg(self, servo_id: int, name: str) -> int:
        r = self.table[name]
        return r.decode(self.transport.read(servo_id, r.address, r.size, what=name))

    # ------------------------------------------------------------------ configure

    def scan(self, *, missing_ok: bool = False) -> dict[int, int]:
        """Ping every configured id and read its model number: {id: model}; every problem in
        one error. With ``missing_ok`` (a reconfigure after the bus came up once) an id that
        does not answer is left out (:attr:`absent`, with the reason) as long as another one
        answers; a wrong model is always an error."""
        found: dict[int, int] = {}
        problems: list[str] = []
        missing: dict[int, str] = {}
        expected = self.table.model_number
        for servo_id in self._all_ids:
            self._keep_alive()
            name = self._by_id[servo_id]
            try:
                model = self._read_reg(servo_id, "Model_Number")
            except DriverError as exc:
                missing[servo_id] = f"id {servo_id} ({name}) missing: {exc}"
                continue
            found[servo_id] = model
            if model != expected:
                try:
                    seen = f"an {feetech_model_by_number(model).model}"
                except ProtocolError:
                    seen = "a model hubotd has no table for"
                problems.append(
                    f"id {servo_id} ({name}) answers model number {model} ({seen}), expected "
                    f"{self.table.model} ({expected})"
                )
        if problems or (missing and not (missing_ok and found)):
            raise DeviceMismatchError(self.name, [*missing.values(), *problems])
        self._ids = tuple(i for i in self._all_ids if i not in missing)
        self.absent = {
            self._by_id[i]: f"did not answer when the bus was configured ({why}); "
            "check its cable and power, then cmd/reset"
            for i, why in missing.items()
        }
        return found

    def _do_configure(self) -> None:
        self.transport.open()
        self.supervisor.reset()
        self.scan(missing_ok=self.came_up)
        self._cycle = 0
        self._torque_expected.clear()
        self._status_fault.clear()
        self._device_fault.clear()
        for servo_id in self._ids:
            self._keep_alive()
            self._configure_servo(servo_id)
        log.info("bus %s: %d Feetech servos configured", self.name, len(self._ids))

    def _configure_servo(self, servo_id: int) -> None:
        j = self._cfg[self._by_id[servo_id]]
        t = self.table
        self._write_reg(servo_id, "Torque_Enable", _TORQUE_OFF)
        lo, hi = sorted((j.to_motor(j.limits.position_min), j.to_motor(j.limits.position_max)))
        low, high = t["Min_Position_Limit"], t["Max_Position_Limit"]
        wanted = {
            "Return_Delay_Time": 0,
            "Operating_Mode": int(OperatingMode.POSITION),
            # One turn is all an STS position holds: limits wider than it are the turn's ends.
            low.name: max(0, round(lo / low.scale) + low.zero),
            high.name: min(_TURN - 1, round(hi / high.scale) + high.zero),
        }
        # Every setting is EEPROM, which the servo keeps across power cycles: each is read and
        # written only when it holds another value (a new or replaced servo, a changed limit),
        # never at every start, so the memory is not worn for nothing. That includes the
        # calibrated offset (the Dynamixel driver writes its RAM-like one at every start).
        if j.homing_offset is not None:
            wanted["Homing_Offset"] = j.homing_offset
        stale = {n: v for n, v in wanted.items() if self._read_reg(servo_id, n) != v}
        if not stale:
            return
        # Locked, an EEPROM write takes effect and is lost at power-off: unlocked for the
        # settings, locked again after them, so they are what the servo starts with.
        self._write_reg(servo_id, LOCK_REGISTER, UNLOCKED)
        try:
            for name, value in stale.items():
                if name == "Homing_Offset":
                    self._write_homing(servo_id, value)
                else:
                    self._write_reg(servo_id, name, value)
        finally:
            self._write_reg(servo_id, LOCK_REGISTER, LOCKED)

    def _write_homing(self, servo_id: int, steps: int) -> None:
        """Homing_Offset := ``steps``, read back; the caller has unlocked the EEPROM."""
        self._write_reg(servo_id, "Homing_Offset", steps)
        back = self._read_reg(servo_id, "Homing_Offset")
        if back != steps:
            raise DriverError(
                f"bus {self.name!r}: id {servo_id}: Homing_Offset reads back {back}, wrote {steps}"
            )

    # ------------------------------------------------------------------ calibration access

    def set_homing_offset(self, name: str, steps: int) -> None:
        """Write one servo's Homing_Offset (EEPROM) and verify it by reading back, with the
        EEPROM unlocked around the write and locked again after, so that the offset survives a
        power cycle. INACTIVE only (torque off: the joint is moved by hand meanwhile)."""
        with self._lock:
            if self.state is not LifecycleState.INACTIVE:
                raise LifecycleError(
                    f"bus {self.name!r}: set_homing_offset() in state {self.state.value}; "
                    "expected inactive (torque off)"
                )
            servo_id = self._cfg[name].device_id
            self._write_reg(servo_id, LOCK_REGISTER, UNLOCKED)
            try:
                self._write_homing(servo_id, steps)
            finally:
                self._write_reg(servo_id, LOCK_REGISTER, LOCKED)

    def homing_offset(self, name: str) -> int:
        """One servo's Homing_Offset in steps, as it holds it now."""
        with self._lock:
            return self._read_reg(self._cfg[name].device_id, "Homing_Offset")

    def raw_position(self, name: str) -> int:
        """One servo's Present_Position in steps, as it reads now (Homing_Offset applied)."""
        with self._lock:
            return self._read_reg(self._cfg[name].device_id, "Present_Position")

    def _rebuild(self) -> None:
        """The supervisor's rebuild of a dead port: reopen it, find every servo again and
        restore its settings; if the bus was active, hold each servo where it is now, at the
        joint's speed, and turn torque on again (a servo that lost power with the adapter came
        back with torque off and RAM at its power-on values)."""
        self.transport.close(quiet=True)
        self.transport.open(reopen=True)
        self._device_fault.clear()
        self._status_fault.clear()
        self._torque_expected.clear()
        self.scan(missing_ok=True)  # the bus has run: a servo that died with the cable stays out
        for servo_id in self._ids:
            self._keep_alive()
            self._configure_servo(servo_id)
        if self.state is not LifecycleState.ACTIVE:
            return
        for servo_id in self._ids:
            self._keep_alive()
            self._write_speed(servo_id)
            present = self._read_reg(servo_id, "Present_Position")
            self._write_reg(servo_id, "Goal_Position", present)
            self._write_reg(servo_id, "Torque_Enable", _TORQUE_ON)
            self._torque_expected.add(servo_id)

    def _write_speed(self, servo_id: int) -> None:
        """The speed of a move: the joint's velocity limit, so that no goal moves it faster."""
        j = self._cfg[self._by_id[servo_id]]
        self._write_reg(
            servo_id, "Goal_Velocity", self.table["Goal_Velocity"].from_si(j.limits.velocity_max)
        )

    # ------------------------------------------------------------------ activate / deactivate

    def _do_activate(self, start: Mapping[str, float]) -> None:
        for servo_id in self._ids:
            self._write_speed(servo_id)
        self._write_goals({n: self._cfg[n].to_motor(v) for n, v in start.items()})
        failed = []
        for servo_id in self._ids:
            try:
                self._write_reg(servo_id, "Torque_Enable", _TORQUE_ON)
                self._torque_expected.add(servo_id)
            except DriverError as exc:
                failed.append(f"id {servo_id}: {exc}")
        if failed and len(failed) == len(self._ids):
            raise DriverError("torque on failed for every servo: " + "; ".join(failed))
        for f in failed:
            log.warning("bus %s: torque on failed: %s", self.name, f)

    def _do_deactivate(self) -> None:
        failed = self._do_torque_off([n for n in self.joints if n not in self.absent])
        if failed:
            raise DriverError(f"torque off not confirmed for {', '.join(failed)}")

    def _do_cleanup(self) -> None:
        self.supervisor.reset()
        self.transport.close()

    # ------------------------------------------------------------------ cyclic read / write

    def _do_read(self) -> dict[str, MotorReading | None]:
        if not self.supervisor.poll() or not self.transport.is_open:
            return {}  # every joint missing: stale, then faulted, by the base class
        self._cycle += 1
        try:
            blocks, errors = self.transport.sync_read(self._ids, FEEDBACK_ADDRESS, FEEDBACK_LENGTH)
            if self._cycle % self.config.slow_every == 0:
                self._check_torque()
        except BusUnavailableError as exc:
            self.transport.close(quiet=True)
            self.supervisor.mark_dead(str(exc))
            return {}
        out: dict[str, MotorReading | None] = {}
        for servo_id, name in self._by_id.items():
            data = blocks.get(servo_id)
            if data is None:
                out[name] = None
                continue
            error = errors.get(servo_id, 0)
            words = fe.describe_error(error) if error else []
            self._status_fault[servo_id] = ", ".join(words)
            try:
                f = decode_feedback(data, self.table)
            except ProtocolError as exc:  # a value no firmware writes: this reply is not used
                log.debug("bus %s: id %d feedback refused: %s", self.name, servo_id, exc)
                out[name] = None
                continue
            details = {"voltage": f.voltage, "load": f.load, "moving": f.moving,
                       "error": words}  # fmt: skip
            fault = self._status_fault[servo_id] or self._device_fault.get(servo_id, "")
            out[name] = MotorReading(
                f.position,
                f.speed,
                f.load / 100.0 * self.config.stall_torque,
                f.temperature,
                fault,
                details,
            )
        return out

    def _check_torque(self) -> None:
        """Torque off that this driver did not command is a fault: a silent torque loss (a
        brown-out restart, an overload protection that unloaded the servo)."""
        ids = [i for i in self._ids if i in self._torque_expected]
        if not ids:
            return
        data, _ = self.transport.sync_read(ids, self._torque_reg.address, 1)
        for servo_id, raw in data.items():
            if raw[0] == _TORQUE_OFF and servo_id not in self._device_fault:
                self._device_fault[servo_id] = (
                    "torque loss: the servo turned its torque off by itself (a brown-out or an "
                    "overload protection); cmd/reboot or cmd/reset turns it back on"
                )

    def _do_write(self, goals: Mapping[str, float]) -> None:
        if self.supervisor.dead or not self.transport.is_open:
            return
        try:
            self._write_goals(goals)
        except BusUnavailableError as exc:
            self.transport.close(quiet=True)
            self.supervisor.mark_dead(str(exc))

    def _write_goals(self, goals: Mapping[str, float]) -> None:
        reg = self._goal
        data = []
        for name, value in goals.items():
            servo_id = self._cfg[name].device_id
            if servo_id in self._ids:
                # The base class keeps goals within the joint's limits; the servo's angle limits
                # clamp again. Within one turn here, so that no goal can fail to encode.
                raw = min(max(round(value / reg.scale) + reg.zero, 0), _TURN - 1)
                data.append((servo_id, reg.encode(raw)))
        if data:
            self.transport.sync_write(reg.address, reg.size, data)

    # ------------------------------------------------------------------ torque off, faults

    def _do_torque_off(self, names: list[str]) -> list[str]:
        if not self.transport.is_open:
            return list(names)
        failed = []
        for name in names:
            servo_id = self._cfg[name].device_id
            try:
                self._write_reg(servo_id, "Torque_Enable", _TORQUE_OFF)
                self._torque_expected.discard(servo_id)
            except DriverError:
                failed.append(name)
        return failed

    def _do_clear_faults(self, names: list[str]) -> dict[str, str]:
        if not self.transport.is_open:
            return dict.fromkeys(names, f"bus {self.name!r}: port is not open")
        out = {}
        for name in names:
            servo_id = self._cfg[name].device_id
            try:
                self.transport.call(fe.Reset(servo_id))  # clears a latched protection
                self._device_fault.pop(servo_id, None)
                self._status_fault.pop(servo_id, None)
                out[name] = ""
            except DriverError as exc:
                out[name] = str(exc)
        return out

    def _do_request_recovery(self, name: str) -> str:
        """cmd/reboot while the bus runs: the Reset instruction clears the servo's latched
        protection, then it holds where it is, torque on (the part's motion starts again only
        with the daemon's next goals)."""
        servo_id = self._cfg[name].device_id
        if servo_id not in self._ids:
            return f"{name} did not answer when the bus was configured: cmd/reset looks again"
        try:
            self.transport.call(fe.Reset(servo_id))
            if self.state is LifecycleState.ACTIVE:
                present = self._read_reg(servo_id, "Present_Position")
                self._write_reg(servo_id, "Goal_Position", present)
                self._write_reg(servo_id, "Torque_Enable", _TORQUE_ON)
                self._torque_expected.add(servo_id)
        except DriverError as exc:
            return str(exc)
        self._device_fault.pop(servo_id, None)
        self._status_fault.pop(servo_id, None)
        return ""
