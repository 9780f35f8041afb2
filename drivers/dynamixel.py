"""Dynamixel Protocol 2.0 servos on one serial port, as a :class:`~hubotd.drivers.base.MotorBus`.

The port is anything pyserial opens (``/dev/ttyUSB0``, a pty path, ``socket://host:port``,
``loop://``) or an already-open object with pyserial's interface (the twin's in-memory link).

What it does on the wire, per lifecycle step:

- configure: one scan that pings every configured id and reports every missing id and wrong
  model together; torque off; then per servo the EEPROM settings (operating mode, which lives in
  EEPROM and is rewritten every time, return delay, position limits, velocity limit) and the RAM
  ones (profile velocity = the joint's velocity limit, profile acceleration, bus watchdog off,
  and Indirect Address 1-5 pointed at Torque_Enable, Bus_Watchdog, Present_Input_Voltage (2
  bytes) and Present_Temperature);
- activate: goals = the measured positions, torque on, then the Bus Watchdog armed, so that a
  daemon that stops talking stops the servos;
- each cycle: one Fast Sync Read of Present_Current..Present_Position (10 bytes a servo) where
  every servo's firmware supports it, else a Sync Read; every ``slow_every`` cycles one more
  read, the housekeeping: Indirect Data 1-5, so the four registers in one read (a tripped
  watchdog is re-armed with the goal at the present position; torque off that this driver did
  not command is a fault, a silent torque loss; voltage and temperature go to the joint's
  health); goals by one Sync Write;
- a status packet with the Alert bit makes the driver read Hardware Error Status and report the
  fault in words; a reboot (``clear_faults``) clears it and restores the servo's RAM settings.

A missing status packet is routine: the read is retried within ``retries``, a Fast Sync Read
that fails falls back to a plain Sync Read so that the servos that did answer are still read,
and the base class holds the last good values and marks the joint stale, then faulted.

Every packet goes through a :class:`DynamixelTransport` (``DynamixelBus.transport``): the port,
its deadlines and the stream parser. It is public so that the setup tools
(:mod:`hubotd.drivers.dynamixel_setup`) speak to servos of unknown id and rate the same way.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, ClassVar

import serial

from hubotd.drivers.base import (
    NO_DETAILS,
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
from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import (
    XM430_W350,
    ControlTable,
    model_by_name,
    model_by_number,
)
from hubotd.protocol.errors import ProtocolError

log = logging.getLogger(__name__)

#: Present_Current (2, signed) + Present_Velocity (4, signed) + Present_Position (4, signed).
_CYCLIC_BLOCK = struct.Struct("<hii")
#: s a rebooted servo has to answer a ping again (an XM430 is back within about a second).
REBOOT_LIMIT_S = 3.0
#: struct formats of the register sizes (bytes, signed).
_INT_FORMATS = {(1, False): "<B", (1, True): "<b", (2, False): "<H", (2, True): "<h",
                (4, False): "<I", (4, True): "<i"}  # fmt: skip

#: Operating Mode (11) values used by hubotd.
OPERATING_MODE = {ControlMode.POSITION: 3, ControlMode.VELOCITY: 1}


@dataclass(frozen=True, slots=True)
class DynamixelBusConfig:
    """Bus-wide settings. Defaults suit XM430 servos on a U2D2 at 1 Mbit/s.

    ``timeout`` is the wait for the first byte of a reply on top of the bytes' transfer time:
    a servo answers after its Return Delay Time (set to 0 here) plus well under a millisecond;
    10 ms covers a USB adapter whose latency timer is 1 ms, with room for scheduling jitter.
    """

    port: str
    baudrate: int = 1_000_000
    model: str = "XM430-W350"
    timeout: float = 0.010
    retries: int = 1
    #: Timeout and tries for the one-off calls of configure/activate/recovery, where waiting a
    #: little longer is cheap and giving up would fail the whole start-up.
    setup_timeout: float = 0.05
    setup_retries: int = 3
    fault_after: int = 5
    return_delay: float = 0.0  # s; Return Delay Time 0 = answer at once
    bus_watchdog: float = 0.1  # s (20 ms steps, ≤ 2.54 s); 0 disables it
    profile_acceleration: float = 0.0  # rad/s²; 0 = the servo's maximum
    #: Cycles between housekeeping reads (torque, watchdog, voltage, temperature, all in one):
    #: 30 is 0.3 s at 100 Hz and 0.6 s at 50 Hz, so a silent torque loss shows within a second.
    slow_every: int = 30
    probe_every: int = 50  # cycles between reads of a servo that stopped answering
    fast_read: bool | None = None  # None: use Fast Sync Read when every servo supports it

    def __post_init__(self) -> None:
        if self.baudrate <= 0:
            raise ConfigError(f"dynamixel baudrate={self.baudrate}: expected > 0")
        if not 0 < self.timeout <= 1.0:
            raise ConfigError(f"dynamixel timeout={self.timeout}: expected 0 < timeout <= 1 s")
        if self.retries < 0 or self.setup_retries < 0:
            raise ConfigError(
                f"dynamixel retries={self.retries}, setup_retries={self.setup_retries}: "
                "expected >= 0"
            )
        if not 0 < self.setup_timeout <= 2.0:
            raise ConfigError(
                f"dynamixel setup_timeout={self.setup_timeout}: expected 0 < timeout <= 2 s"
            )
        watchdog_max = XM430_W350["Bus_Watchdog"].si_max  # 127 steps of 20 ms
        if not 0 <= self.bus_watchdog <= watchdog_max:
            raise ConfigError(
                f"dynamixel bus_watchdog={self.bus_watchdog}: expected 0 (off) .. "
                f"{watchdog_max:.2f} s"
            )
        if self.slow_every < 2:
            raise ConfigError(f"dynamixel slow_every={self.slow_every}: expected >= 2")
        if self.probe_every < 1:
            raise ConfigError(f"dynamixel probe_every={self.probe_every}: expected >= 1")


@dataclass(frozen=True, slots=True)
class PingReply:
    """One servo's answer to a Ping: its id, model number and firmware version."""

    id: int
    model: int
    firmware: int


#: No slot of a Fast Sync Read reply carried an error byte (the cycle's usual case; never mutated).
_NO_ERRORS: Mapping[int, int] = MappingProxyType({})


class DynamixelTransport(SerialTransport[dx.StatusPacket]):
    """Dynamixel Protocol 2.0 packets on one serial port: every exchange with a servo.

    :class:`DynamixelBus` talks to its servos through one (:attr:`DynamixelBus.transport`), and
    so do the setup tools (:mod:`hubotd.drivers.dynamixel_setup`), which meet servos of unknown
    id, model and rate that a configured bus never meets. The port, its deadlines, the flush of
    stale input, the wire tap and the counters are :class:`SerialTransport`'s
    (``drivers/serial_transport.py``, shared with the other serial protocols); this class builds
    the Protocol 2.0 requests and reads their replies, with the stream parser that skips and
    counts damaged packets.

    ``config`` gives the port, the rate and the timeouts: ``timeout`` for the cyclic exchange
    (:meth:`transact`, :meth:`sync_read`, :meth:`fast_sync_read`), ``setup_timeout`` and
    ``setup_retries`` for the one-off calls (:meth:`call` and the calls built on it). A ``port``
    given here is used as it is and never closed by the transport. Not thread-safe: the bus
    serialises its callers under its own lock.
    """

    def __init__(
        self, name: str, config: DynamixelBusConfig, *, port: SerialPort | None = None
    ) -> None:
        parser = dx.PacketParser()
        super().__init__(
            name,
            config.port,
            config.baudrate,
            config.timeout,
            parser=parser,
            reply=dx.StatusPacket,
            port=port,
        )
        self.config = config
        self._dx_parser = parser  # the same parser, with its Dynamixel counts
        self._fast_requests: dict[tuple[tuple[int, ...], int, int], bytes] = {}
        #: Called with (id, error byte) for every status packet of :meth:`call` and
        #: :meth:`sync_read` from the servo asked: the bus tracks the Alert bit with it.
        self.on_status: Callable[[int, int], None] | None = None

    def parser_counters(self) -> Mapping[str, int]:
        s = self._dx_parser.stats
        return {
            "crc_errors": s.bad_crc,
            "length_errors": s.bad_length,
            "truncated_packets": s.truncated,
            "garbage_bytes": s.garbage_bytes,
        }

    # ------------------------------------------------------------------ packets

    def send(self, request: dx.Request, *, reply: bool = True) -> None:
        """Write one instruction packet (see :meth:`send_bytes`)."""
        self.send_bytes(request.encode(), reply=reply)

    def transact(
        self, request: dx.Request, count: int, expect_bytes: int, timeout: float | None = None
    ) -> list[dx.StatusPacket]:
        """Send ``request`` and collect up to ``count`` status packets (:meth:`receive`); one
        try. ``count`` 0: a packet nobody answers (a Sync Write), nothing is read."""
        return self.transact_bytes(request.encode(), count, expect_bytes, timeout)

    def transact_bytes(
        self, data: bytes, count: int, expect_bytes: int, timeout: float | None = None
    ) -> list[dx.StatusPacket]:
        """:meth:`transact` for a packet already encoded (the cycle builds its own)."""
        self.counts["transactions"] += 1
        self.send_bytes(data, reply=count > 0)
        if count == 0:
            return []
        return self.receive(count, expect_bytes, timeout)

    def call(
        self,
        request: dx.Request,
        reply_params: int = 0,
        *,
        timeout: float | None = None,
        retries: int | None = None,
    ) -> dx.StatusPacket:
        """One request to one servo, tried ``retries`` more times (default: the config's
        ``setup_timeout`` and ``setup_retries``: a setup call may wait a little longer);
        raises BusTimeoutError on no valid reply, DriverError on an error number in it."""
        dxl_id = getattr(request, "id", dx.BROADCAST_ID)
        wait = self.config.setup_timeout if timeout is None else timeout
        tries = (self.config.setup_retries if retries is None else retries) + 1
        last = ""
        for attempt in range(tries):
            if attempt:
                self.counts["retries"] += 1
            # Setup calls come by the dozen (a configure, a rebuild) and a silent servo makes
            # each wait out its timeouts: the other buses are fed between them.
            if self.keepalive is not None:
                self.keepalive()
            end = time.monotonic() + wait
            replies = self.transact(request, 1, 11 + reply_params, wait)
            # A late reply to an earlier exchange that timed out can arrive after the flush and
            # before this one's: it is skipped, and this request's own reply is still read
            # within the same wait instead of costing the attempt.
            while replies and replies[0].id != dxl_id and dxl_id != dx.BROADCAST_ID:
                last = f"status from id {replies[0].id}, expected {dxl_id}"
                left = end - time.monotonic()
                replies = self.receive(1, 11 + reply_params, left) if left > 0 else []
            if not replies:
                last = last if last.startswith("status from") else "no status packet"
                continue
            status = replies[0]
            if status.id != dxl_id:
                last = f"status from id {status.id}, expected {dxl_id}"
                continue
            if self.on_status is not None:
                self.on_status(status.id, status.error)
            if not status.status.ok:
                self.counts["status_errors"] += 1
                raise DriverError(
                    f"bus {self.name!r}: id {dxl_id} answered {type(request).__name__} with "
                    f"{status.status.describe()}"
                )
            return status
        raise BusTimeoutError(
            f"bus {self.name!r}: id {dxl_id} gave no valid answer to {type(request).__name__} "
            f"after {tries} tries ({last})"
        )

    # ------------------------------------------------------------------ instructions

    def ping(
        self, dxl_id: int, *, timeout: float | None = None, replies: int = 1
    ) -> list[PingReply]:
        """One Ping to ``dxl_id``, no retry: the well-formed answers from that id, waiting for
        up to ``replies`` of them (two servos sharing an id both answer). ``timeout``: the wait
        for the first byte (default: the config's ``setup_timeout``)."""
        wait = self.config.setup_timeout if timeout is None else timeout
        end = time.monotonic() + wait
        size = replies * _PING_REPLY_BYTES
        got = self.transact(dx.Ping(dxl_id), replies, size, wait)
        # As in call(): a late answer from another id is skipped, the wait goes on.
        while got and not any(p.id == dxl_id for p in got) and (left := end - time.monotonic()) > 0:
            got = self.receive(replies, size, left)
        return _ping_replies(got, dxl_id)

    def broadcast_ping(self, window: float) -> list[PingReply]:
        """One broadcast Ping: every servo that answers within ``window`` s, each reply adding
        its own bytes' time to the wait (the servos answer one after another, in id order)."""
        self.counts["transactions"] += 1
        self.send(dx.Ping(dx.BROADCAST_ID))
        got: list[dx.StatusPacket] = []
        deadline = time.monotonic() + window
        while (left := deadline - time.monotonic()) > 0:
            chunk = self.receive(dx.MAX_ID + 1, _PING_REPLY_BYTES, timeout=left)
            got += chunk
            deadline += len(chunk) * _PING_REPLY_BYTES * self._byte_time
        return _ping_replies(got, None)

    def read(
        self,
        dxl_id: int,
        address: int,
        length: int,
        *,
        timeout: float | None = None,
        retries: int | None = None,
        what: str | None = None,
    ) -> bytes:
        """The ``length`` bytes at ``address`` of one servo (a :meth:`call`, with its timeout
        and retries). DriverProtocolError for a reply of another length, naming ``what`` (the
        register) where given."""
        status = self.call(
            dx.Read(dxl_id, address, length), length, timeout=timeout, retries=retries
        )
        if len(status.params) != length:
            raise DriverProtocolError(
                f"bus {self.name!r}: id {dxl_id} returned {len(status.params)} bytes for "
                f"{what or f'address {address}'}, expected {length}"
            )
        return status.params

    def write(
        self,
        dxl_id: int,
        address: int,
        data: bytes,
        *,
        timeout: float | None = None,
        retries: int | None = None,
    ) -> None:
        """Write ``data`` at ``address`` of one servo, confirmed by its status packet (a
        :meth:`call`, with its timeout and retries)."""
        self.call(dx.Write(dxl_id, address, data), timeout=timeout, retries=retries)

    def reboot(
        self, dxl_id: int, *, timeout: float | None = None, retries: int | None = None
    ) -> None:
        """The Reboot instruction, confirmed by the status packet the servo sends before it
        restarts (a :meth:`call`); it answers pings again about a second later."""
        self.call(dx.Reboot(dxl_id), timeout=timeout, retries=retries)

    def sync_write(self, address: int, size: int, data: Iterable[tuple[int, bytes]]) -> None:
        """One Sync Write of ``size`` bytes at ``address``, (id, bytes) per servo; no reply."""
        self.transact(dx.SyncWrite(address, size, tuple(data)), 0, 0)

    def sync_read(self, ids: Sequence[int], address: int, length: int) -> dict[int, bytes]:
        """One Sync Read: {id: data} of the servos that answered without an error number."""
        size = len(ids) * (11 + length)
        replies = self.transact(dx.SyncRead(address, length, tuple(ids)), len(ids), size)
        out = {}
        note = self.on_status
        for status in replies:
            if status.id in ids and len(status.params) == length:
                if note is not None:
                    note(status.id, status.error)
                if not status.error & 0x7F:
                    out[status.id] = status.params
        return out

    def fast_sync_read(
        self, ids: Sequence[int], address: int, length: int
    ) -> tuple[dict[int, bytes], Mapping[int, int]] | None:
        """One Fast Sync Read: ({id: data} of the slots without an error number, {id: error
        byte} of the slots with a non-zero one), or None when the reply as a whole failed (no
        reply, not a fast reply, damaged, a slot of another id): the caller then falls back
        to :meth:`sync_read`, so that the servos that did answer are still read."""
        size = 8 + len(ids) * (length + 4)  # header, id, LEN, 0x55, then ERR ID DATA CRC each
        key = (tuple(ids), address, length)
        request = self._fast_requests.get(key)
        if request is None:  # the cyclic request's bytes, built once per set of servos
            if len(self._fast_requests) >= 16:
                self._fast_requests.clear()
            request = dx.SyncRead(address, length, key[0], fast=True).encode()
            self._fast_requests[key] = request
        # One deadline for the whole exchange, as receive() keeps: the lean read's wait counts.
        wait = self.config.timeout + size * self._byte_time
        deadline = time.monotonic() + wait
        lean, early, missing = self._lean_fast_reply(request, size, ids, length)
        if lean is not None:
            return lean, _NO_ERRORS
        if not early and missing == size:  # nothing at all within the port's timeout
            self.counts["timeouts"] += 1
            return None
        left = max(0.0, deadline - time.monotonic())
        replies = early or self.receive(1, missing, timeout=left)
        if not replies or not replies[0].is_fast_reply:
            return None
        try:
            entries = [
                (e.id, e.error, e.data)
                for e in dx.decode_fast_status(replies[0], [length] * len(ids))
            ]
        except ProtocolError as exc:
            log.debug("bus %s: fast sync read reply rejected: %s", self.name, exc)
            return None
        data: dict[int, bytes] = {}
        errors: dict[int, int] = {}
        for (dxl_id, error, slot), want in zip(entries, ids, strict=True):
            if dxl_id != want:
                return None
            if error:
                errors[dxl_id] = error
            if not error & 0x7F:  # no error number (the alert bit is the caller's to track)
                data[dxl_id] = slot
        return data, errors

    def _lean_fast_reply(
        self, request: bytes, size: int, ids: Sequence[int], length: int
    ) -> tuple[dict[int, bytes] | None, list[dx.StatusPacket], int]:
        """Send the cyclic Fast Sync Read; {id: data} when the reply came whole, intact and
        plain: every slot the servo listed there, with an error byte of 0.

        The cycle's hot path: the request's bytes made once, one read of exactly the expected
        reply, every slot's running CRC checked in one pass (the packet CRC is the last of
        them). Anything else (short, late, damaged, not a fast reply, an error number or the
        Alert bit in a slot) goes to the general stream parser with the bytes read, which
        counts and skips what is wrong exactly as for any other reply, and the caller decodes
        the slots one by one. Returns ({id: data}, or None; the status packets the parser found
        in those bytes; how many bytes are still missing).
        """
        self.counts["transactions"] += 1
        self.send_bytes(request)
        port = self._port
        assert port is not None
        lean = self._lean
        try:
            raw = port.read(size) if lean is None else lean.read(size, self.config.timeout)
        except (serial.SerialException, OSError) as exc:
            raise BusUnavailableError(f"bus {self.name!r}: read failed: {exc}") from exc
        if raw and self.wire_tap is not None:
            self.wire_tap("rx", raw)
        if len(raw) == size:
            self.exchanged(size)
        if (
            len(raw) == size
            and raw[:4] == dx.HEADER
            and raw[4] == dx.BROADCAST_ID
            and raw[5] | raw[6] << 8 == size - 7
            and raw[7] == dx.Instruction.STATUS
        ):
            out = {}
            crc = done = 0
            pos = 8  # each slot: ERR, ID, DATA, CRC (running over the packet, CRCs left out)
            crc16 = dx.crc16_fast
            for want in ids:
                end = pos + 2 + length
                crc = crc16(raw[done:end], crc)
                if crc != raw[end] | raw[end + 1] << 8 or raw[pos + 1] != want or raw[pos]:
                    break
                out[want] = raw[pos + 2 : end]
                done, pos = end, end + 2
            else:
                return out, [], 0
        # Not the plain case: the parser decides, and counts what was wrong.
        found = [p for p in self._dx_parser.feed(raw) if isinstance(p, dx.StatusPacket)]
        return None, found, size - len(raw) if len(raw) < size else 1


#: Bytes of a Ping's status packet (model L/H, firmware).
_PING_REPLY_BYTES = 14


def _ping_replies(packets: Iterable[dx.StatusPacket], dxl_id: int | None) -> list[PingReply]:
    """The well-formed Ping answers among ``packets``: from ``dxl_id`` (None: any id), three
    parameter bytes, no error number."""
    return [
        PingReply(p.id, p.params[0] | p.params[1] << 8, p.params[2])
        for p in packets
        if (dxl_id is None or p.id == dxl_id) and len(p.params) == 3 and p.status.ok
    ]


class DynamixelBus(MotorBus):
    """The servos of one Dynamixel Protocol 2.0 bus, addressed by joint name."""

    wire: ClassVar[str] = "dynamixel"
    recovery: ClassVar[Recovery | None] = Recovery("reboot", "joint", "a Dynamixel servo")

    def __init__(
        self,
        name: str,
        joints: Iterable[JointConfig],
        config: DynamixelBusConfig,
        *,
        port: SerialPort | None = None,
        backoff: Backoff | None = None,
    ) -> None:
        super().__init__(name, joints, fault_after=config.fault_after)
        self.config = config
        self.table: ControlTable = model_by_name(config.model)
        for j in self.joints.values():
            if not 0 <= j.device_id <= dx.MAX_ID:
                raise ConfigError(
                    f"joint {j.name}: Dynamixel id {j.device_id} out of range 0..{dx.MAX_ID}"
                )
        #: The packets' way to the servos and back: the port, its parser and deadlines.
        self.transport = DynamixelTransport(name, config, port=port)
        self.transport.keepalive = self._keep_alive
        self.transport.on_status = self._note_alert
        self._goal_codecs = {
            name: (
                r.scale,
                r.zero,
                r.raw_min,
                r.raw_max,
                struct.Struct(_INT_FORMATS[r.size, r.signed]),
                r,
            )
            for name in ("Goal_Position", "Goal_Velocity")
            for r in (self.table[name],)
        }
        self._cfg = self.joints  # name -> JointConfig, fixed for the bus's life
        #: name -> (goal register, its id byte, scale, zero, raw min, raw max, struct): what the
        #: cycle's Sync Write packs each joint's goal with.
        self._goal_plan = {
            j.name: (reg_name, bytes((j.device_id,)), *self._goal_codecs[reg_name][:5])
            for j in self._cfg.values()
            for reg_name in (self._goal_register(j),)
        }
        self._by_id = {j.device_id: j.name for j in self._cfg.values()}
        self._all_ids = tuple(sorted(self._by_id))
        #: The servos the bus talks to: all of them, less any a later configure found absent.
        self._ids = self._all_ids
        self._fast = False
        self._cycle = 0
        self._hw_fault: dict[int, str] = {}
        # The bus's own counts; the exchanges' are the transport's (counters() has both).
        self._counters = {"fast_read_fallbacks": 0, "watchdog_trips": 0, "reboots": 0}
        # (rebuilds of a dead port are counted by the supervisor and reported in counters())
        t = self.table
        self._read_addr, self._read_len = t.span("Present_Current", "Present_Position")
        if self._read_len != _CYCLIC_BLOCK.size:
            raise ConfigError(f"{t.model}: Present_Current..Present_Position is not 10 bytes")
        self._reg_current = t["Present_Current"]
        self._reg_velocity = t["Present_Velocity"]
        self._reg_position = t["Present_Position"]
        self._reg_temperature = t["Present_Temperature"]
        self._reg_watchdog = t["Bus_Watchdog"]
        self._reg_torque = t["Torque_Enable"]
        self._reg_voltage = t["Present_Input_Voltage"]
        # The housekeeping registers through Indirect Address 1-5 (RAM: written with the other
        # RAM settings, again after every reboot), so one read of Indirect Data 1-5 has them
        # all: Torque_Enable, Bus_Watchdog, Present_Input_Voltage (2 bytes), Present_Temperature.
        if "Indirect_Address_5" not in t or "Indirect_Data_5" not in t:
            raise ConfigError(f"{t.model}: no Indirect Address 1-5 for the housekeeping read")
        volts_at = self._reg_voltage.address
        self._hk_map = (
            t["Indirect_Address_1"].address,
            struct.pack(
                "<5H",
                self._reg_torque.address,
                self._reg_watchdog.address,
                volts_at,
                volts_at + 1,
                self._reg_temperature.address,
            ),
        )
        self._hk_addr, self._hk_len = t["Indirect_Data_1"].address, 5
        self._temperature: dict[int, float] = {}
        self._voltage: dict[int, float] = {}
        self._torque: dict[int, bool] = {}
        self._hw_bits: dict[int, int] = {}
        #: Servos this driver turned torque on for and has not turned off since: one that reads
        #: torque off is a silent torque loss (a brown-out reset, an overload shutdown).
        self._torque_expected: set[int] = set()
        #: Each servo's MotorReading.details, rebuilt only when a slow read changes it (the
        #: cyclic read must not allocate a dict per servo per cycle).
        self._details: dict[int, Mapping[str, Any]] = {}
        #: Servos rebooting while the bus runs (request_recovery): id → the time it must be
        #: back by. They are left out of the cyclic read until a ping answers.
        self._rebooting: dict[int, float] = {}
        #: Faults the servo itself does not report in its status packets (a torque loss, a
        #: reboot under way or failed): kept apart from the Alert bit's, which the next status
        #: packet without the bit clears, until a reboot or a reset clears them.
        self._device_fault: dict[int, str] = {}
        # A port that dies (USB adapter unplugged) is reopened from read() with back-off.
        self.supervisor = BusSupervisor(name, self._rebuild, backoff=backoff)

    # ------------------------------------------------------------------ introspection

    @property
    def wire_tap(self) -> Callable[[str, bytes], None] | None:
        """Called with ("tx", bytes) for every write to the port and ("rx", bytes) for every
        read that returned bytes, on the caller's thread (the recorder's raw/<bus> channel,
        hubotd.recording). It must not block: the recorder only appends to its queue."""
        return self.transport.wire_tap

    @wire_tap.setter
    def wire_tap(self, tap: Callable[[str, bytes], None] | None) -> None:
        self.transport.wire_tap = tap

    def link(self) -> dict[str, Any]:
        return {"port": self.config.port, **self.transport.timing()}

    def counters(self) -> dict[str, int]:
        exchanges = self.transport.counters()
        return {
            **{k: exchanges.pop(k) for k in self.transport.counts},
            **self._counters,
            "rebuilds": self.supervisor.rebuilds,
            **exchanges,  # the parser's: damaged packets and skipped bytes
        }

    @property
    def uses_fast_read(self) -> bool:
        return self._fast

    @property
    def cycle(self) -> int:
        """The cyclic reads since the last configure: the housekeeping read comes with every
        ``slow_every``-th of them."""
        return self._cycle

    def _never_opened(self) -> bool:
        return not self.transport.opened

    # ------------------------------------------------------------------ registers

    def _write_reg(self, dxl_id: int, name: str, raw: int) -> None:
        reg = self.table[name]
        self.transport.write(dxl_id, reg.address, reg.encode(raw))

    def _read_reg(self, dxl_id: int, name: str) -> int:
        reg = self.table[name]
        return reg.decode(self.transport.read(dxl_id, reg.address, reg.size, what=name))

    def _sync_write(self, name: str, raw: Mapping[int, int]) -> None:
        reg = self.table[name]
        self.transport.sync_write(
            reg.address, reg.size, ((i, reg.encode(v)) for i, v in raw.items())
        )

    def _note_alert(self, dxl_id: int, error: int) -> None:
        """Track the Alert bit (0x80) of a status error byte: set means a hardware error."""
        if error & dx.ALERT_BIT:
            if dxl_id not in self._hw_fault:
                self._hw_fault[dxl_id] = "hardware error (details pending)"
        elif dxl_id in self._hw_fault:
            del self._hw_fault[dxl_id]

    # ------------------------------------------------------------------ scan and configure

    def scan(self, *, missing_ok: bool = False) -> dict[int, tuple[int, int]]:
        """Ping every configured id: {id: (model number, firmware)}; every problem in one error.

        With ``missing_ok`` an id that does not answer is no error as long as another one does:
        it is left out of :attr:`absent` with the reason, and the bus runs without it. A wrong
        model is always an error (a servo that answers as something else is a wiring or id
        mistake, and driving it with this table could move it anywhere)."""
        found: dict[int, tuple[int, int]] = {}
        problems: list[str] = []
        missing: dict[int, str] = {}
        for dxl_id in self._all_ids:
            self._keep_alive()  # a silent servo's pings take their retries' timeouts
            try:
                status = self.transport.call(dx.Ping(dxl_id), 3)
            except DriverError as exc:
                missing[dxl_id] = f"id {dxl_id} ({self._by_id[dxl_id]}) missing: {exc}"
                continue
            if len(status.params) < 3:
                problems.append(f"id {dxl_id}: ping reply has {len(status.params)} bytes, not 3")
                continue
            model = status.params[0] | status.params[1] << 8
            firmware = status.params[2]
            found[dxl_id] = (model, firmware)
            expected = self._cfg[self._by_id[dxl_id]].model or self.config.model
            if model != model_by_name(expected).model_number:
                try:
                    seen = model_by_number(model).model
                except ProtocolError:
                    seen = f"unknown model {model}"
                problems.append(
                    f"id {dxl_id} ({self._by_id[dxl_id]}) is a {seen}, expected {expected}"
                )
        if problems or (missing and not (missing_ok and found)):
            raise DeviceMismatchError(self.name, [*missing.values(), *problems])
        self._ids = tuple(i for i in self._all_ids if i not in missing)
        self.absent = {
            self._by_id[i]: f"did not answer when the bus was configured ({why}); "
            "check its cable and power, then cmd/reset"
            for i, why in missing.items()
        }
        for why in missing.values():
            log.error("bus %s: %s: running without it, its part stays stopped", self.name, why)
        return found

    def _do_configure(self) -> None:
        self.transport.open()
        self.supervisor.reset()
        # The first configure wants every servo (a robot that starts without one is wired
        # wrong); a later one, a reset, leaves a dead servo out rather than the whole bus.
        found = self.scan(missing_ok=self.came_up)
        min_fw = self.table.fast_read_min_firmware
        supported = min_fw is not None and all(fw >= min_fw for _, fw in found.values())
        self._fast = supported if self.config.fast_read is None else self.config.fast_read
        self._cycle = 0
        self._hw_fault.clear()
        self._hw_bits.clear()
        self._torque_expected.clear()
        self._rebooting.clear()
        self._device_fault.clear()
        self._sync_write("Torque_Enable", {i: 0 for i in self._ids})
        for dxl_id in self._ids:
            self._keep_alive()
            self._configure_servo(dxl_id)
        log.info(
            "bus %s: %d servos configured (%s read)",
            self.name,
            len(self._ids),
            "fast sync" if self._fast else "sync",
        )

    def _configure_servo(self, dxl_id: int) -> None:
        j = self._cfg[self._by_id[dxl_id]]
        t = self.table
        self._write_reg(dxl_id, "Torque_Enable", 0)
        # Operating mode lives in EEPROM: rewritten at every configure (dynamixel_hardware).
        self._write_reg(dxl_id, "Operating_Mode", OPERATING_MODE[j.mode])
        if j.homing_offset is not None:  # the calibration: a replaced servo gets it too
            self._write_homing(dxl_id, j.homing_offset)
        delay = t["Return_Delay_Time"]
        self._write_reg(dxl_id, "Return_Delay_Time", round(self.config.return_delay / delay.scale))
        if j.mode is ControlMode.POSITION:
            lo, hi = sorted((j.to_motor(j.limits.position_min), j.to_motor(j.limits.position_max)))
            self._write_reg(dxl_id, "Min_Position_Limit", t["Min_Position_Limit"].from_si(lo))
            self._write_reg(dxl_id, "Max_Position_Limit", t["Max_Position_Limit"].from_si(hi))
        vel = t["Velocity_Limit"]
        vel_raw = max(1, math.ceil(j.limits.velocity_max / vel.scale))
        self._write_reg(dxl_id, "Velocity_Limit", vel_raw)
        self._configure_ram(dxl_id)

    def _write_homing(self, dxl_id: int, pulses: int) -> None:
        self._write_reg(dxl_id, "Homing_Offset", pulses)
        back = self._read_reg(dxl_id, "Homing_Offset")
        if back != pulses:
            raise DriverError(
                f"bus {self.name!r}: id {dxl_id}: Homing_Offset reads back {back}, wrote {pulses}"
            )

    # ------------------------------------------------------------------ calibration access

    def set_homing_offset(self, name: str, pulses: int) -> None:
        """Write one servo's Homing_Offset (EEPROM) and verify it by reading back. INACTIVE
        only: torque is off there, and the EEPROM is locked while it is on."""
        with self._lock:
            if self.state is not LifecycleState.INACTIVE:
                raise LifecycleError(
                    f"bus {self.name!r}: set_homing_offset() in state {self.state.value}; "
                    "expected inactive (torque off)"
                )
            self._write_homing(self._cfg[name].device_id, pulses)

    def raw_position(self, name: str) -> int:
        """One servo's Present_Position in pulses, as it reads now (Homing_Offset included)."""
        with self._lock:
            return self._read_reg(self._cfg[name].device_id, "Present_Position")

    def _configure_ram(self, dxl_id: int) -> None:
        """RAM settings: lost on reboot, so rewritten after clear_faults too."""
        j = self._cfg[self._by_id[dxl_id]]
        t = self.table
        vel = t["Profile_Velocity"]
        self._write_reg(
            dxl_id, "Profile_Velocity", max(1, math.ceil(j.limits.velocity_max / vel.scale))
        )
        acc = t["Profile_Acceleration"]
        acc_raw = round(self.config.profile_acceleration / acc.scale)
        self._write_reg(dxl_id, "Profile_Acceleration", acc_raw)
        self._write_reg(dxl_id, "Bus_Watchdog", 0)  # also clears a tripped (-1) watchdog
        address, targets = self._hk_map  # the housekeeping read's registers (Indirect Data 1-5)
        self.transport.write(dxl_id, address, targets)

    # ------------------------------------------------------------------ activate / deactivate

    def _goal_register(self, j: JointConfig) -> str:
        return "Goal_Position" if j.mode is ControlMode.POSITION else "Goal_Velocity"

    def _do_activate(self, start: Mapping[str, float]) -> None:
        ids = [self._cfg[n].device_id for n in start]
        self._write_goals(
            {
                n: self._cfg[n].to_motor(v)
                for n, v in start.items()
                if self._cfg[n].mode is ControlMode.POSITION
            }
        )
        self._write_goals({n: 0.0 for n in start if self._cfg[n].mode is ControlMode.VELOCITY})
        failed = []
        for dxl_id in ids:
            try:
                self._write_reg(dxl_id, "Torque_Enable", 1)
                self._torque_expected.add(dxl_id)
            except DriverError as exc:
                failed.append(f"id {dxl_id}: {exc}")
        if failed and len(failed) == len(ids):
            raise DriverError("torque on failed for every servo: " + "; ".join(failed))
        for f in failed:
            log.warning("bus %s: torque on failed: %s", self.name, f)
        self._arm_watchdog(ids)

    def _arm_watchdog(self, ids: Sequence[int]) -> None:
        if self.config.bus_watchdog <= 0:
            return
        raw = max(1, round(self.config.bus_watchdog / self._reg_watchdog.scale))
        # One confirmed write per servo: a safety setting is not left to an unanswered broadcast.
        for dxl_id in ids:
            try:
                self._write_reg(dxl_id, "Bus_Watchdog", raw)
            except DriverError as exc:
                log.warning(
                    "bus %s: arming the bus watchdog of id %d failed: %s", self.name, dxl_id, exc
                )

    def _do_disarm_watchdogs(self) -> None:
        if self.transport.is_open:
            self._sync_write("Bus_Watchdog", {i: 0 for i in self._ids})

    def _do_deactivate(self) -> None:
        self._sync_write("Bus_Watchdog", {i: 0 for i in self._ids})
        # A servo left out as absent cannot confirm anything; waiting on it would only fail
        # the deactivation of the servos that can.
        failed = self._do_torque_off([n for n in self.joints if n not in self.absent])
        if failed:
            raise DriverError(f"torque off not confirmed for {', '.join(failed)}")

    def _do_cleanup(self) -> None:
        self.supervisor.reset()
        self.transport.close()

    # ------------------------------------------------------------------ cyclic read / write

    def _do_read(self) -> dict[str, MotorReading | None]:
        if not self.supervisor.poll():
            return {}  # every joint missing: stale, then faulted, by the base class
        if not self.transport.is_open:
            return {}
        self._cycle += 1
        try:
            blocks = self._read_block(self._polled_ids(), self._read_addr, self._read_len)
            if self._cycle % self.config.slow_every == 0:
                self._read_housekeeping()
            if self._rebooting:
                self._poll_reboots()
        except BusUnavailableError as exc:
            self._drop_port()
            self.supervisor.mark_dead(str(exc))
            return {}
        for dxl_id in list(self._hw_fault):
            if self._hw_fault[dxl_id].endswith("(details pending)"):
                self._describe_hw_fault(dxl_id)
        out: dict[str, MotorReading | None] = {}
        amps = self._reg_current.scale * self.table.torque_constant
        rad_s = self._reg_velocity.scale
        rad, zero = self._reg_position.scale, self._reg_position.zero
        temperature, details, hw_fault, device_fault = (
            self._temperature,
            self._details,
            self._hw_fault,
            self._device_fault,
        )
        faults = bool(hw_fault or device_fault)  # usually none: no look-up per servo then
        unpack = _CYCLIC_BLOCK.unpack
        for dxl_id, name in self._by_id.items():
            data = blocks.get(dxl_id)
            if data is None:
                out[name] = None
                continue
            # Present_Current (int16), Present_Velocity (int32), Present_Position (int32): one
            # unpack instead of three register decodes, on the hot path.
            current, velocity, position = unpack(data)
            out[name] = MotorReading(
                (position - zero) * rad,
                velocity * rad_s,
                current * amps,
                temperature.get(dxl_id, math.nan),
                (hw_fault.get(dxl_id) or device_fault.get(dxl_id, "")) if faults else "",
                details.get(dxl_id, NO_DETAILS),  # none read yet
            )
        return out

    def _polled_ids(self) -> list[int]:
        """The servos to read this cycle. One that has missed ``fault_after`` reads in a row is
        only probed every ``probe_every`` cycles: waiting out its timeout every cycle would
        make the whole loop miss its rate, and the others would pay for the silent one. A
        rebooting servo is pinged apart (:meth:`_poll_reboots`)."""
        ids = []
        for dxl_id in self._ids:
            if dxl_id in self._rebooting:
                continue
            track = self._joints[self._by_id[dxl_id]]
            if track.misses < self.fault_after or self._cycle % self.config.probe_every == 0:
                ids.append(dxl_id)
        return ids

    def _read_block(self, ids: Sequence[int], address: int, length: int) -> dict[int, bytes]:
        """{id: data} for the servos that answered; fast read first, plain sync read fallback."""
        if not ids:
            return {}
        if self._fast:
            got = self._fast_sync_read(ids, address, length)
            if got is None:
                self._counters["fast_read_fallbacks"] += 1
                got = self._sync_read(ids, address, length)
            elif len(got) == len(ids):  # the cycle's usual case: every servo answered at once
                return got
        else:
            got = self._sync_read(ids, address, length)
        result = dict(got)
        for _ in range(self.config.retries):  # the rest again, by plain sync read
            pending = [i for i in ids if i not in result]
            if not pending:
                break
            self.transport.counts["retries"] += 1
            result.update(self._sync_read(pending, address, length))
        return result

    def _fast_sync_read(
        self, ids: Sequence[int], address: int, length: int
    ) -> dict[int, bytes] | None:
        got = self.transport.fast_sync_read(ids, address, length)
        if got is None:
            return None
        data, errors = got
        hw_fault = self._hw_fault
        if hw_fault:  # a status without the Alert bit clears the fault
            for dxl_id in hw_fault.keys() & data.keys() - errors.keys():
                self._note_alert(dxl_id, 0)
        for dxl_id, error in errors.items():
            self._note_alert(dxl_id, error)
        return data

    def _sync_read(self, ids: Sequence[int], address: int, length: int) -> dict[int, bytes]:
        return self.transport.sync_read(ids, address, length)  # alerts noted by on_status

    def _read_housekeeping(self) -> None:
        """One read of every polled servo's Indirect Data 1-5: Torque Enable (a servo that lost
        its torque without being told to is faulted), the Bus Watchdog (a trip is re-armed),
        input voltage and temperature. Every ``slow_every`` cycles: 0.3 s at 100 Hz, 0.6 s at
        50 Hz by default, so a silent torque loss shows within a second.

        A servo that reset (a brown-out) has lost its indirect addresses with the rest of its
        RAM: its Indirect Data then read 0, which the voltage of a powered servo never is.
        Torque reads off, which is what happened; voltage and temperature are not taken.
        """
        blocks = self._read_block(self._polled_ids(), self._hk_addr, self._hk_len)
        active = self.state is LifecycleState.ACTIVE
        for dxl_id, data in blocks.items():
            torque, watchdog, volts_lo, volts_hi, celsius_raw = data
            volts_raw = volts_lo | volts_hi << 8
            if volts_raw:  # else: the mapping is gone (a reset): only the torque byte counts
                volts = self._reg_voltage.to_si(volts_raw)
                celsius = self._reg_temperature.to_si(celsius_raw)
                if (volts, celsius) != (self._voltage.get(dxl_id), self._temperature.get(dxl_id)):
                    self._voltage[dxl_id], self._temperature[dxl_id] = volts, celsius
                    self._refresh_details(dxl_id)
                if watchdog >= 0x80 and active:  # Bus_Watchdog is signed: -1 (0xFF) is a trip
                    self._rearm_after_trip(dxl_id)
            on = bool(torque)
            if self._torque.get(dxl_id) != on:
                self._torque[dxl_id] = on
                self._refresh_details(dxl_id)
            if (
                not on
                and dxl_id in self._torque_expected
                and active
                and dxl_id not in self._hw_fault
            ):
                self._torque_expected.discard(dxl_id)
                fault = "torque off without a command (torque loss: a brown-out or a reset?)"
                log.warning("bus %s: %s: %s", self.name, self._by_id[dxl_id], fault)
                self._device_fault[dxl_id] = fault

    def _refresh_details(self, dxl_id: int) -> None:
        bits = self._hw_bits.get(dxl_id, 0)
        volts = self._voltage.get(dxl_id)
        self._details[dxl_id] = {
            "voltage": None if volts is None else round(volts, 2),
            "torque_enabled": self._torque.get(dxl_id),
            "hardware_error": dx.describe_hardware_error(bits) if bits else [],
        }

    def _rearm_after_trip(self, dxl_id: int) -> None:
        """A tripped Bus Watchdog means goals stopped arriving (a stall of the daemon): the
        servo has stopped. Hold where it is now, then arm the watchdog again."""
        self._counters["watchdog_trips"] += 1
        name = self._by_id[dxl_id]
        log.warning(
            "bus %s: %s: bus watchdog had tripped; re-arming at present position", self.name, name
        )
        try:
            self._write_reg(dxl_id, "Bus_Watchdog", 0)
            j = self._cfg[name]
            if j.mode is ControlMode.POSITION:
                present = self._read_reg(dxl_id, "Present_Position")
                self._write_reg(dxl_id, "Goal_Position", present)
            else:
                self._write_reg(dxl_id, "Goal_Velocity", 0)
            self._arm_watchdog([dxl_id])
        except DriverError as exc:
            log.warning("bus %s: %s: re-arming the watchdog failed: %s", self.name, name, exc)

    def _describe_hw_fault(self, dxl_id: int) -> None:
        try:
            bits = self._read_reg(dxl_id, "Hardware_Error_Status")
        except DriverError:
            return  # the alert stays; details next cycle
        words = ", ".join(dx.describe_hardware_error(bits)) or "alert without error bits"
        self._hw_fault[dxl_id] = f"hardware error: {words}"
        self._hw_bits[dxl_id] = bits
        self._refresh_details(dxl_id)

    def _do_write(self, goals: Mapping[str, float]) -> None:
        if self.supervisor.dead or not self.transport.is_open:
            return  # nothing to write to; the joints are already stale
        try:
            self._write_goals(goals)
        except BusUnavailableError as exc:
            self._drop_port()
            self.supervisor.mark_dead(str(exc))

    def _drop_port(self) -> None:
        self.transport.close(quiet=True)  # it is already gone

    def _rebuild(self) -> None:
        """Reopen the port, find every servo again and restore its settings; if the bus was
        active, hold each servo where it is and turn torque on again."""
        self._drop_port()
        self._rebooting.clear()  # the rebuild restores every servo, a rebooting one included
        self._device_fault.clear()
        self.transport.open(reopen=True)
        self.scan(missing_ok=True)  # the bus has run: a servo that died with the cable stays out
        self._sync_write("Torque_Enable", {i: 0 for i in self._ids})
        for dxl_id in self._ids:
            self._keep_alive()
            self._configure_servo(dxl_id)
        self._mark_absent()
        if self.state is LifecycleState.ACTIVE:
            for dxl_id in self._ids:
                j = self._cfg[self._by_id[dxl_id]]
                if j.mode is ControlMode.POSITION:
                    self._write_reg(
                        dxl_id, "Goal_Position", self._read_reg(dxl_id, "Present_Position")
                    )
                else:
                    self._write_reg(dxl_id, "Goal_Velocity", 0)
                self._write_reg(dxl_id, "Torque_Enable", 1)
                self._torque_expected.add(dxl_id)
            self._arm_watchdog(self._ids)

    def _write_goals(self, goals: Mapping[str, float]) -> None:
        # The cycle's Sync Write, packed directly: the goal registers' scale, range and struct
        # looked up once (Register.from_si and SyncWrite.to_packet did it per value, per cycle).
        by_reg: dict[str, list[bytes]] = {}
        plan, isfinite = self._goal_plan, math.isfinite
        for name, motor_value in goals.items():
            reg_name, id_byte, scale, zero, lo, hi, st = plan[name]
            raw = round(motor_value / scale) + zero if isfinite(motor_value) else None
            if raw is None or not lo <= raw <= hi:
                # raises ParameterError, naming the value and range
                self._goal_codecs[reg_name][5].from_si(motor_value)
            chunks = by_reg.get(reg_name)
            if chunks is None:
                chunks = by_reg[reg_name] = []
            chunks.append(id_byte + st.pack(raw))
        for reg_name, chunks in by_reg.items():
            reg = self._goal_codecs[reg_name][5]
            params = struct.pack("<HH", reg.address, reg.size) + b"".join(chunks)
            packet = dx.InstructionPacket(dx.BROADCAST_ID, dx.Instruction.SYNC_WRITE, params)
            self.transport.transact_bytes(packet.encode(), 0, 0)  # a Sync Write: no status packet

    # ------------------------------------------------------------------ safety and recovery

    def _do_torque_off(self, names: list[str]) -> list[str]:
        if not self.transport.is_open:
            try:
                self.transport.open()
            except DriverError:
                return names
        ids = [self._cfg[n].device_id for n in names]
        self._torque_expected.difference_update(ids)
        # One broadcast packet reaches every servo that can hear; then check who confirms.
        try:
            self._sync_write("Torque_Enable", {i: 0 for i in ids})
            reg = self.table["Torque_Enable"]
            got = self._sync_read(ids, reg.address, reg.size)
        except DriverError as exc:
            log.warning("bus %s: torque off: %s", self.name, exc)
            return names
        return [self._by_id[i] for i in ids if got.get(i) != b"\x00"]

    def _do_clear_faults(self, names: list[str]) -> dict[str, str]:
        if not self.transport.is_open:
            self.transport.open()
        result = {}
        for name in names:
            dxl_id = self._cfg[name].device_id
            if name in self.absent:  # it did not answer the configure just now: no reboot either
                result[name] = self.absent[name]
                continue
            try:
                self._torque_expected.discard(dxl_id)  # a reboot turns torque off
                self.transport.reboot(dxl_id)
                self._counters["reboots"] += 1
                self._wait_for_boot(dxl_id)
                self._hw_fault.pop(dxl_id, None)
                self._hw_bits.pop(dxl_id, None)
                self._device_fault.pop(dxl_id, None)
                self._refresh_details(dxl_id)
                self._configure_ram(dxl_id)
                result[name] = ""
            except DriverError as exc:
                result[name] = str(exc)
        return result

    def _do_request_recovery(self, name: str) -> str:
        """Reboot one servo while the others run: the Reboot instruction now; each later cycle
        pings it (once, no retry: a booting servo does not answer) until it answers, then its
        RAM settings, a goal where it is, torque on and its watchdog, and the fault is gone."""
        dxl_id = self._cfg[name].device_id
        if not self.transport.is_open:
            return "the port is closed (the bus is being rebuilt)"
        if dxl_id in self._rebooting:
            return "already rebooting"
        self._torque_expected.discard(dxl_id)  # a reboot turns torque off
        try:
            self.transport.reboot(dxl_id)
        except DriverError as exc:
            return f"the Reboot instruction failed: {exc}"
        self._counters["reboots"] += 1
        self._device_fault[dxl_id] = "rebooting"
        self._rebooting[dxl_id] = time.monotonic() + REBOOT_LIMIT_S
        log.info("bus %s: %s: rebooting", self.name, name)
        return ""

    def _poll_reboots(self) -> None:
        for dxl_id, deadline in list(self._rebooting.items()):
            name = self._by_id[dxl_id]
            # One ping, the cyclic timeout, no retry: a booting servo is silent, and the loop
            # must not wait for it (the others keep their rate).
            if not self.transport.ping(dxl_id, timeout=self.config.timeout):
                if time.monotonic() > deadline:
                    del self._rebooting[dxl_id]
                    self._device_fault[dxl_id] = (
                        f"did not answer within {REBOOT_LIMIT_S:g} s of its reboot"
                    )
                    log.warning("bus %s: %s: %s", self.name, name, self._device_fault[dxl_id])
                continue
            try:
                self._configure_ram(dxl_id)
                j = self._cfg[name]
                if j.mode is ControlMode.POSITION:  # hold where the reboot left it
                    present = self._read_reg(dxl_id, "Present_Position")
                    self._write_reg(dxl_id, "Goal_Position", present)
                else:
                    self._write_reg(dxl_id, "Goal_Velocity", 0)
                if self.state is LifecycleState.ACTIVE:
                    self._write_reg(dxl_id, "Torque_Enable", 1)
                    self._torque_expected.add(dxl_id)
                    self._arm_watchdog([dxl_id])
            except DriverError as exc:
                del self._rebooting[dxl_id]
                self._device_fault[dxl_id] = f"rebooted, but restoring it failed: {exc}"
                log.warning("bus %s: %s: %s", self.name, name, self._device_fault[dxl_id])
                continue
            del self._rebooting[dxl_id]
            self._hw_fault.pop(dxl_id, None)
            self._device_fault.pop(dxl_id, None)
            self._hw_bits.pop(dxl_id, None)
            self._refresh_details(dxl_id)
            log.info("bus %s: %s: back after its reboot", self.name, name)

    def _wait_for_boot(self, dxl_id: int, limit: float = 2.0) -> None:
        # An XM430 is back on the bus within about a second of a reboot.
        deadline = time.monotonic() + limit
        while True:
            try:
                self.transport.call(dx.Ping(dxl_id), 3)
                return
            except DriverError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.02)
