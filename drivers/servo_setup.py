"""Setting up serial bus servos, whatever their family: scan, set an id, set a baud rate, and
the walk of a new robot's servos one at a time.

Dynamixel (:mod:`.dynamixel_setup`) and Feetech STS (:mod:`.feetech_setup`) servos are set up
the same way: ping every id at every rate and list who answers; change one servo's ID or baud
rate, EEPROM items, after checking that the target is free and that nothing drives the servo,
and confirm the change by reading it back from the servo where it went; walk a robot's joints
with a person who connects one servo at a time. What differs is the wire (packets, timing, the
EEPROM lock, how a model number comes back), which each family's :class:`ServoPort` speaks
through its driver's own transport, and its numbers (ids, rates, models: :class:`ServoFamily`).
This module is the part they share: what an operator types (:meth:`ServoFamily.parse_id`, ...:
ValueError in words), the scan's choice between a broadcast and a ping per id, the checks and
the order of a change (:func:`change_id`, :func:`change_baud`), the results and their words
(:class:`ScanResult`, :class:`IdChange`, :class:`BaudChange`) and the walk
(:func:`setup_servos`).

What goes wrong is a :class:`~hubotd.drivers.errors.SetupError` in words: a port that cannot be
opened, a servo that refuses or does not confirm a change (torque on, an id already taken, no
servo at that id, no confirmation). Run these tools with the daemon stopped: two masters on one
bus garble each other's packets.
"""

from __future__ import annotations

import abc
import contextlib
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar, Generic, Protocol, Self, TypeVar

from hubotd.drivers.errors import BusUnavailableError, DriverError, SetupError
from hubotd.drivers.serial_transport import SerialTransport
from hubotd.protocol.control_table import ControlTable, Register

# ----------------------------------------------------------------------------- timing
#
# Neither vendor gives a reply deadline, so each wait is built from what delays a reply:
#
#: A USB serial adapter holds received bytes up to its latency timer before passing them on:
#: 16 ms is the FTDI default (the U2D2's chip; Feetech buses use FTDI or CH34x). systemd/ ships a
#: udev rule that lowers it to 1 ms, but these tools are for buses not set up yet, so they
#: assume the default.
ADAPTER_LATENCY = 0.016
#: Scheduling of this process and of the adapter's driver (measured: replies on a pty arrive
#: within 1 ms; 4 ms covers a loaded laptop).
MARGIN = 0.004
#: A broadcast Ping is answered by every servo in turn. Neither vendor says how the turns are
#: timed; ROBOTIS's SDK (broadcastPing, 4.1.0) and LeRobot's Feetech bus (``_broadcast_ping``)
#: both wait 3 ms per possible id on top of the bytes, and that is the bound used here, their
#: tools having met real servos: 253 ids × 3 ms = 0.76 s, plus the bytes of the replies.
BROADCAST_SLOT = 0.003
#: How long one blocking read of the port may last: the wait loops check their deadline
#: between reads, so this bounds their overshoot.
READ_SLICE = 0.005
#: What a person does about a servo that has torque on, whatever its family.
STOP_THE_MASTER = (
    "Stop whatever drives it (hubotd run leaves torque off when it stops with stop_policy "
    "park_then_torque_off, its default), then try again"
)

#: A family's driver settings (its ``DynamixelBusConfig``, ``FeetechBusConfig``).
Settings = TypeVar("Settings")


def setup_settings(settings: Callable[..., Settings], path: str, baudrate: int) -> Settings:
    """The driver settings a setup port opens ``path`` with: reads of :data:`READ_SLICE`, so
    that each call below can give its own timeout, from the rate (``unicast_wait``), and one
    retry where a call has any."""
    return settings(port=path, baudrate=baudrate, timeout=READ_SLICE, setup_retries=1)


def byte_time(baud: int) -> float:
    """Seconds one byte takes on the wire at ``baud`` (8N1: 10 bits)."""
    return 10.0 / baud


_RATE = re.compile(r"(?i)^\s*(\d+(?:\.\d+)?)\s*([km]?)\s*$")


@dataclass(frozen=True, eq=False)  # compared by identity: one object per family
class ServoFamily:
    """The numbers of one servo family that its setup tools need, and what an operator types
    for them, checked against those numbers."""

    name: str  # "Dynamixel", in messages
    #: The standard rates in bit/s, in the order of their Baud Rate register's values.
    rates: tuple[int, ...]
    rates_named: str  # what the rates are, in a refusal: "a Dynamixel X-series rate"
    rate_examples: str  # the suffixed forms shown: "1M, 4.5M, 57.6k"
    models: Mapping[int, ControlTable]  # model number -> control table
    max_id: int
    broadcast_id: int
    #: Bytes of a Ping instruction and of its answer.
    ping_bytes: int
    ping_reply_bytes: int
    #: Return Delay Time at its maximum (s): a servo set up by someone else may use it.
    max_return_delay: float
    #: What to check when nothing answers: the supply and what shows it is on.
    power: str
    #: Why a servo with torque on is not written to, and what to do about it.
    torque_on: str
    #: Said after a read that got no answer: why a servo may answer pings and not reads.
    silent_reads: str = ""
    #: What the motors tools are told to speak this family, in the commands a message
    #: suggests (" --protocol feetech"; "" for the default family).
    protocol_option: str = ""

    # ------------------------------------------------------------------ what a person types

    def rates_text(self) -> str:
        """The standard rates, for messages: ``9600, 57600, ...``."""
        return ", ".join(str(b) for b in self.rates)

    def parse_id(self, text: str) -> int:
        """A servo id, 0..max_id; ValueError in words."""
        try:
            value = int(text, 10)
        except ValueError:
            raise ValueError(
                f"id {text!r} is not a number: expected an integer 0..{self.max_id}"
            ) from None
        if not 0 <= value <= self.max_id:
            raise ValueError(
                f"id {value} is out of range: expected 0..{self.max_id} "
                f"({self.max_id + 1}-255 are not servo ids: {self.broadcast_id} is broadcast)"
            )
        return value

    def parse_ids(self, text: str) -> range:
        """``A-B`` (inclusive) or a single id ``A``; ValueError naming ``--ids``."""
        first, sep, last = text.partition("-")
        try:
            lo = self.parse_id(first.strip())
            hi = self.parse_id(last.strip()) if sep else lo
        except ValueError as exc:
            raise ValueError(f"--ids {text!r}: {exc}") from None
        if hi < lo:
            raise ValueError(
                f"--ids {text!r}: the range is empty: expected A-B with A <= B, "
                f"e.g. 0-{self.max_id}"
            )
        return range(lo, hi + 1)

    def parse_baud(self, text: str) -> int:
        """A standard rate in bit/s: ``1000000``, or with a suffix ``1M``, ``57.6k``;
        ValueError listing the rates."""
        match = _RATE.match(text)
        value = None
        if match:
            scale = {"": 1, "k": 1_000, "m": 1_000_000}[match.group(2).lower()]
            value = round(float(match.group(1)) * scale)
        if value not in self.rates:
            raise ValueError(
                f"baud rate {text!r} is not {self.rates_named}: expected one of "
                f"{self.rates_text()} (bit/s; {self.rate_examples} are accepted too)"
            )
        return value

    def parse_bauds(self, text: str) -> tuple[int, ...]:
        """The rates to scan: ``all`` of them, or one (:meth:`parse_baud`)."""
        if text.strip().lower() == "all":
            return self.rates
        return (self.parse_baud(text),)

    # ------------------------------------------------------------------ waits

    def unicast_wait(self, baud: int, request_bytes: int | None = None) -> float:
        """The wait for the first byte of a reply to a ``request_bytes`` instruction (default:
        a Ping); the transport adds the reply's own transfer time on top."""
        sent = self.ping_bytes if request_bytes is None else request_bytes
        return ADAPTER_LATENCY + MARGIN + self.max_return_delay + sent * byte_time(baud)

    def broadcast_window(self, baud: int) -> float:
        """The wait after a broadcast Ping when no servo answers; each reply adds its own
        bytes."""
        slots = (self.max_id + 1) * BROADCAST_SLOT
        return slots + self.unicast_wait(baud)

    def known_models(self) -> str:
        return ", ".join(f"{t.model} ({n})" for n, t in sorted(self.models.items()))


# ----------------------------------------------------------------------------- results


@dataclass(frozen=True, slots=True)
class Found:
    """One servo that answered a ping. ``firmware`` is the family's own form: a number on a
    Dynamixel, ``major.minor`` on a Feetech."""

    id: int
    model: int
    firmware: int | str
    baud: int
    family: ServoFamily

    @property
    def table(self) -> ControlTable | None:
        return self.family.models.get(self.model)

    @property
    def model_name(self) -> str | None:
        table = self.table
        return None if table is None else table.model

    def as_json(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "model": self.model,
            "model_name": self.model_name,
            "firmware": self.firmware,
            "baud": self.baud,
        }

    def describe(self) -> str:
        name = self.model_name or "unknown model"
        return f"id {self.id} ({name}, model {self.model}, firmware {self.firmware})"


@dataclass(slots=True)
class ScanResult:
    """What :meth:`ServoPort.scan` found on the port ``path``, in ``seconds``; ``scanned`` says
    what it looked for (``ids 0-252 at 57600 bit/s``)."""

    found: list[Found]
    notes: list[str]  # damaged replies, shared ids: what a person should know about the bus
    seconds: float
    path: str
    scanned: str
    family: ServoFamily

    def warnings(self) -> list[str]:
        """The notes, and a line for each servo of a model hubotd has no control table for
        (the table lists it as "unknown"; nothing is written to it)."""
        family = self.family
        return [
            *self.notes,
            *(
                f"{f.describe()} at {f.baud} bit/s: hubotd has no {family.name} control table "
                f"for model {f.model} (it knows {family.known_models()}): listed, but "
                "set-id and set-baud will not write to it"
                for f in self.found
                if f.table is None
            ),
        ]

    def text(self) -> str:
        """The servos found as a table and a count, or, when none answered, what to check."""
        where = f"{self.path} ({self.scanned}, {self.seconds:.1f} s)"
        if not self.found:
            return (
                f"no servo answered on {where}. Check that the servos have power "
                f"({self.family.power}), the cable, and that nothing else has the port open"
            )
        lines = [f"{'id':>3}  {'model':<20}  {'firmware':>8}  {'baud':>8}"]
        for f in self.found:
            model = f"{f.model} ({f.model_name or 'unknown'})"
            lines.append(f"{f.id:>3}  {model:<20}  {f.firmware:>8}  {f.baud:>8}")
        count = len(self.found)
        lines.append(f"{count} servo{'s' if count != 1 else ''} on {where}")
        return "\n".join(lines)


# ----------------------------------------------------------------------------- the port


@dataclass(frozen=True, slots=True)
class Answer:
    """A status packet that answered a write, as its family reads it."""

    id: int
    refusal: str = ""  # why the servo refused the write, in words ("": it did not)
    conditions: tuple[str, ...] = ()  # what it reports beside (low voltage, overload, ...)


#: A family's transport (its driver's own, on the port being set up).
Transport = TypeVar("Transport", bound=SerialTransport[Any])


class ServoPort(abc.ABC, Generic[Transport]):
    """One serial port, at one baud rate at a time, spoken to through a family's transport.

    A configured bus knows its servos' ids, model and rate; here none is known, so a family's
    port (:class:`~hubotd.drivers.dynamixel_setup.DynamixelServoPort`,
    :class:`~hubotd.drivers.feetech_setup.FeetechServoPort`) speaks to its driver's transport
    directly, switched from rate to rate on the one open port (opened here: SetupError in words
    when it does not open). A context manager: closed on exit.
    """

    family: ClassVar[ServoFamily]
    #: The transport's counters of damaged packets (two servos sharing an id collide).
    damage_counters: ClassVar[tuple[str, ...]]

    def __init__(self, path: str, transport: Transport) -> None:
        self.path = path
        self.transport = transport
        try:
            transport.open()
        except BusUnavailableError as exc:
            raise SetupError(str(exc)) from exc
        self._baud: int | None = None

    def close(self) -> None:
        self.transport.close(quiet=True)  # a port that is gone (unplugged) has nothing to release

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def at(self, baud: int) -> Transport:
        """The transport at ``baud``: the port is switched to it first."""
        if self._baud != baud:
            try:
                self.transport.set_baudrate(baud)
            except BusUnavailableError as exc:
                raise SetupError(str(exc)) from exc
            self._baud = baud
            self.transport.name = f"motors@{baud}"  # what its errors are named by
        return self.transport

    def _damage(self) -> int:
        counts = self.transport.counters()
        return sum(counts[name] for name in self.damage_counters)

    # ------------------------------------------------------------------ the family's wire

    @abc.abstractmethod
    def _ping(self, servo_id: int, baud: int, replies: int) -> list[Found]:
        """One Ping to one id at ``baud``, waiting for up to ``replies`` answers: who answered
        (DriverError from the transport as it comes)."""

    @abc.abstractmethod
    def _broadcast_ping(self, baud: int) -> list[Found]:
        """One broadcast Ping at ``baud``: who answered."""

    @abc.abstractmethod
    def _read(self, servo_id: int, baud: int, address: int, length: int) -> bytes:
        """The bytes of one read, one retry (a lost packet should not fail a change that would
        then have to be checked by hand); DriverError when no answer came."""

    @abc.abstractmethod
    def _write_once(self, servo_id: int, baud: int, reg: Register, value: int) -> list[Answer]:
        """One write of ``value`` to ``reg``, no retry: the status packets that came within the
        wait, as the family reads them (DriverError from the transport as it comes)."""

    def unlock(self, servo_id: int, baud: int, table: ControlTable) -> None:
        """Make the servo keep the EEPROM writes that follow across a power cycle. A family
        whose EEPROM has no lock register of its own (a Dynamixel's is locked by its torque,
        which :meth:`require_torque_off` checks) has nothing to do here."""
        del servo_id, baud, table

    def lock(self, servo_id: int, baud: int, table: ControlTable) -> str:
        """Lock the EEPROM again after a change (the servo at its new id or rate); the line
        that says so, or "" where the family has no lock (see :meth:`unlock`)."""
        del servo_id, baud, table
        return ""

    # ------------------------------------------------------------------ shared

    def ping(self, servo_id: int, baud: int, *, replies: int = 1) -> tuple[list[Found], int]:
        """Ping one id: what answered (waiting for up to ``replies`` of them, so that two servos
        sharing the id show up), and how many damaged packets came."""
        before = self._damage()
        try:
            found = self._ping(servo_id, baud, replies)
        except DriverError as exc:
            raise SetupError(f"{self.path}: {exc}") from exc
        return found, self._damage() - before

    def broadcast_ping(self, baud: int) -> tuple[list[Found], int]:
        """One broadcast Ping: every servo that answered at ``baud``, and the damaged packets."""
        before = self._damage()
        try:
            found = self._broadcast_ping(baud)
        except DriverError as exc:
            raise SetupError(f"{self.path}: {exc}") from exc
        return found, self._damage() - before

    def write(
        self, servo_id: int, baud: int, reg: Register, value: int, *, answer_ids: set[int]
    ) -> str:
        """Write one register once, without retry (an EEPROM item whose change may move the
        servo to another id or rate). Returns what came back from one of ``answer_ids``, in
        words, for the report; a refusal raises SetupError. A missing answer is no failure:
        whether the write took is decided by reading it back."""
        try:
            answers = self._write_once(servo_id, baud, reg, value)
        except DriverError as exc:
            raise SetupError(f"{self.path}: {exc}") from exc
        answer = next((a for a in answers if a.id in answer_ids), None)
        if answer is None:
            return "no status packet (checked by reading back)"
        if answer.refusal:
            raise SetupError(
                f"id {servo_id} refused the write of {reg.name} = {value}: {answer.refusal}"
            )
        words = f"confirmed by a status packet from id {answer.id}"
        if answer.conditions:
            words += f", which reports {', '.join(answer.conditions)}"
        return words

    def read(self, servo_id: int, baud: int, reg: Register) -> int:
        """One register of one servo (one retry); SetupError in words when it gives none."""
        try:
            data = self._read(servo_id, baud, reg.address, reg.size)
        except DriverError as exc:
            raise SetupError(
                f"id {servo_id} at {baud} bit/s did not answer a read of {reg.name}: {exc}"
                f"{self.family.silent_reads}"
            ) from exc
        if len(data) != reg.size:
            raise SetupError(
                f"id {servo_id} answered a read of {reg.name} with {len(data)} bytes, "
                f"expected {reg.size}"
            )
        return reg.decode(data)

    def scan(self, ids: range, bauds: Sequence[int]) -> ScanResult:
        """Every servo with an id in ``ids`` at each rate in ``bauds``.

        Per rate, the faster of: one broadcast Ping (its window does not depend on how many ids
        are wanted) or one Ping per id. A broadcast whose replies came damaged (two servos
        sharing an id collide; a noisy line) is followed by a Ping per id not yet found, so a
        servo whose reply was lost is still found.
        """
        family = self.family
        t0 = time.monotonic()
        found: list[Found] = []
        notes: list[str] = []
        for baud in bauds:
            reply = family.ping_reply_bytes * byte_time(baud)
            per_id = len(ids) * (family.unicast_wait(baud) + 2 * reply)
            here: list[Found] = []
            if per_id < family.broadcast_window(baud):
                todo: Iterable[int] = ids
            else:
                answered, damaged = self.broadcast_ping(baud)
                here = [f for f in answered if f.id in ids]
                todo = [i for i in ids if i not in {f.id for f in here}] if damaged else ()
                if damaged:
                    notes.append(
                        f"{damaged} damaged packets after the broadcast ping at {baud} bit/s "
                        "(two servos sharing an id, or a noisy line): pinged each id in turn"
                    )
            for servo_id in todo:
                answered, bad = self.ping(servo_id, baud, replies=2)
                here += answered
                if bad:
                    notes.append(
                        f"id {servo_id} at {baud} bit/s: {bad} damaged packets (two servos "
                        "sharing this id collide)"
                    )
            for servo_id in sorted({f.id for f in here}):
                count = sum(f.id == servo_id for f in here)
                if count > 1:
                    notes.append(
                        f"id {servo_id} answered {count} times at {baud} bit/s: more than one "
                        "servo has this id (connect them one at a time and give each its own)"
                    )
            seen: set[int] = set()
            for f in sorted(here, key=lambda f: f.id):
                if f.id not in seen:
                    seen.add(f.id)
                    found.append(f)
        scanned = f"ids {ids.start}-{ids.stop - 1} at {', '.join(map(str, bauds))} bit/s"
        return ScanResult(found, notes, time.monotonic() - t0, self.path, scanned, family)

    def locate(self, servo_id: int, baud: int | None) -> Found:
        """The servo with ``servo_id``: at ``baud``, or (None) at whichever standard rate it
        answers. Refuses when nothing answers, when it answers at several rates, or when two
        servos share the id."""
        family = self.family
        bauds = family.rates if baud is None else (baud,)
        result = self.scan(range(servo_id, servo_id + 1), bauds)
        where = f"any standard rate ({family.rates_text()})" if baud is None else f"{baud} bit/s"
        if result.notes:  # damaged replies or a shared id: changing "that servo" is ambiguous
            raise SetupError("; ".join(result.notes))
        if not result.found:
            raise SetupError(f"no servo answered to id {servo_id} at {where} on {self.path}")
        if len(result.found) > 1:
            rates = ", ".join(str(f.baud) for f in result.found)
            raise SetupError(
                f"id {servo_id} answers at several rates ({rates} bit/s): more than one servo "
                "has this id; name the one to change with --baud"
            )
        return result.found[0]

    def table_of(self, servo: Found) -> ControlTable:
        """The control table of the servo's model; refused for a model hubotd does not know."""
        table = servo.table
        if table is None:
            raise SetupError(
                f"{servo.describe()}: hubotd does not know this model's control table (known: "
                f"{self.family.known_models()}), so it will not write its EEPROM"
            )
        return table

    def require_torque_off(self, servo: Found, table: ControlTable) -> None:
        """Refuse a servo whose torque is on (the family says why)."""
        torque = self.read(servo.id, servo.baud, table["Torque_Enable"])
        if torque != 0:
            raise SetupError(
                f"{servo.describe()} has torque on (Torque_Enable = {torque}): "
                f"{self.family.torque_on}"
            )


#: How a family's port is opened on a path (its :class:`ServoPort` class).
PortOpener = Callable[[str], ServoPort[Any]]


def scan(open_port: PortOpener, path: str, ids: range, bauds: Sequence[int]) -> ScanResult:
    """:meth:`ServoPort.scan` on the port at ``path``, opened and closed for it."""
    with open_port(path) as port:
        return port.scan(ids, bauds)


# ----------------------------------------------------------------------------- id and rate


@dataclass(frozen=True, slots=True)
class IdChange:
    """What :func:`change_id` did and saw."""

    servo: Found  # as found before the change
    new_id: int
    reply: str  # the write's status packet, in words
    read_back: int  # the ID register at the new id
    old_still_answers: bool  # another servo had the old id too
    locked: str = ""  # the EEPROM locked again, in words ("" where the family has no lock)

    def words(self) -> tuple[list[str], str | None]:
        """What was done, in lines for the person, and a warning if another servo had the old
        id too (``None`` when not)."""
        servo, old, new = self.servo, self.servo.id, self.new_id
        lines = [
            f"{servo.describe()} at {servo.baud} bit/s: ID set to {new} (write {self.reply})",
            f"confirmed: id {new} answers a ping, its ID register reads {self.read_back}",
        ]
        if self.locked:
            lines.append(self.locked)
        if self.old_still_answers:
            return lines, f"note: id {old} still answers: another servo had that id too"
        return [*lines, f"id {old} no longer answers"], None


@dataclass(frozen=True, slots=True)
class BaudChange:
    """What :func:`change_baud` did and saw; nothing was written when the servo was at
    ``target`` already (``servo.baud == target``)."""

    servo: Found  # as found before the change
    target: int
    code: int = 0  # the Baud_Rate value written
    reply: str = ""  # the write's status packet, in words
    read_back: int = 0  # Baud_Rate, read at the new rate
    old_still_answers: bool = False  # another servo has this id at the old rate
    locked: str = ""  # the EEPROM locked again, in words ("" where the family has no lock)

    def words(self) -> tuple[list[str], str | None]:
        """What was done, in lines for the person, and a warning if another servo has this id
        at the old rate (``None`` when not)."""
        servo, target = self.servo, self.target
        if servo.baud == target:
            return [f"{servo.describe()} is already at {target} bit/s: nothing to change"], None
        lines = [
            f"{servo.describe()}: Baud_Rate set to {self.code} ({target} bit/s, was {servo.baud}; "
            f"write {self.reply})",
            f"confirmed: id {servo.id} answers a ping at {target} bit/s, Baud_Rate reads "
            f"{self.read_back}",
        ]
        if self.locked:
            lines.append(self.locked)
        if self.old_still_answers:
            return lines, (
                f"note: id {servo.id} still answers at {servo.baud} bit/s: another servo has this "
                "id at that rate"
            )
        return [*lines, f"it no longer answers at {servo.baud} bit/s"], None


def change_id(open_port: PortOpener, path: str, old: int, new: int, baud: int | None) -> IdChange:
    """Give the servo at id ``old`` (at ``baud``, None: found at any rate) the id ``new``,
    then confirm: ``new`` answers a ping and its ID register reads ``new``. Nothing is written
    before the target is known to be free at every rate and the servo's torque to be off."""
    with open_port(path) as port:
        option = port.family.protocol_option
        servo = port.locate(old, baud)
        table = port.table_of(servo)
        # Taken at any rate: a servo at another rate is still on this bus, and would collide
        # the day both are set to the same one.
        for rate in port.family.rates:
            taken, _ = port.ping(new, rate)
            if taken:
                raise SetupError(
                    f"id {new} is already taken: {taken[0].describe()} answers at {rate} "
                    f"bit/s. Choose a free id (hubotd motors scan{option} --port {path} lists "
                    "those in use)"
                )
        port.require_torque_off(servo, table)
        port.unlock(old, servo.baud, table)
        try:
            # Both families' servos (and their SDKs) send the write's status packet from the
            # id it was sent to; a servo answering from its new id is accepted too.
            reply = port.write(old, servo.baud, table["ID"], new, answer_ids={old, new})
            moved, _ = port.ping(new, servo.baud)
            if not moved:
                raise SetupError(
                    f"after writing ID = {new} to id {old} ({reply}), nothing answers to id "
                    f"{new} at {servo.baud} bit/s: run hubotd motors scan{option} to see where "
                    "the servo is"
                )
            read_back = port.read(new, servo.baud, table["ID"])
            if read_back != new or moved[0].model != servo.model:
                raise SetupError(
                    f"id {new} answers but is not the servo written to (ID reads {read_back}, "
                    f"model {moved[0].model}, expected {new} and {servo.model})"
                )
        except SetupError:
            _relock(port, old, servo.baud, table)
            raise
        locked = port.lock(new, servo.baud, table)
        left, _ = port.ping(old, servo.baud)
    return IdChange(servo, new, reply, read_back, bool(left), locked)


def change_baud(
    open_port: PortOpener, path: str, servo_id: int, target: int, baud: int | None
) -> BaudChange:
    """Move the servo at ``servo_id`` (at ``baud``, None: found at any rate) to ``target``
    bit/s, then confirm: it answers a ping there and its Baud_Rate reads the new value."""
    with open_port(path) as port:
        option = port.family.protocol_option
        servo = port.locate(servo_id, baud)
        if servo.baud == target:
            return BaudChange(servo, target)
        table = port.table_of(servo)
        there, _ = port.ping(servo_id, target)
        if there:
            raise SetupError(
                f"id {servo_id} already answers at {target} bit/s ({there[0].describe()}): "
                "moving this servo there would put two servos with one id on one rate; "
                f"give one of them another id first (hubotd motors set-id{option})"
            )
        port.require_torque_off(servo, table)
        code = port.family.rates.index(target)
        reg = table["Baud_Rate"]
        port.unlock(servo_id, servo.baud, table)
        try:
            # The status packet leaves at the old rate, before the servo switches.
            reply = port.write(servo_id, servo.baud, reg, code, answer_ids={servo_id})
            moved, _ = port.ping(servo_id, target)
            if not moved:
                raise SetupError(
                    f"after writing Baud_Rate = {code} ({target} bit/s) to id {servo_id} "
                    f"({reply}), it does not answer at {target} bit/s: run hubotd motors "
                    f"scan{option} to see where it is"
                )
            read_back = port.read(servo_id, target, reg)
            if read_back != code:
                raise SetupError(
                    f"id {servo_id} answers at {target} bit/s but its Baud_Rate reads "
                    f"{read_back}, expected {code}"
                )
        except SetupError:
            _relock(port, servo_id, servo.baud, table)
            raise
        locked = port.lock(servo_id, target, table)
        left, _ = port.ping(servo_id, servo.baud)
    return BaudChange(servo, target, code, reply, read_back, bool(left), locked)


def _relock(port: ServoPort[Any], servo_id: int, baud: int, table: ControlTable) -> None:
    """After a change that failed: lock the EEPROM where the servo was, if it is still there
    (else the lock goes back on at its next power-on, Lock being RAM)."""
    with contextlib.suppress(SetupError):
        port.lock(servo_id, baud, table)


# ----------------------------------------------------------------------------- a new robot


class Person(Protocol):
    """Who handles the robot: :meth:`say` tells them what to do, :meth:`show` updates a live
    line, :meth:`wait` returns when they confirm, :meth:`done` asks without blocking whether
    they have (while a joint is swept by hand)."""

    def say(self, text: str) -> None: ...

    def show(self, text: str) -> None: ...

    def wait(self) -> None: ...

    def done(self) -> bool: ...


class StepFailed(SetupError):
    """A step of :func:`setup_servos` (``set-id`` or ``set-baud``) failed; ``cause`` says why."""

    def __init__(self, step: str, cause: SetupError, message: str) -> None:
        super().__init__(message)
        self.step = step
        self.cause = cause


def setup_servos(
    open_port: PortOpener,
    path: str,
    baud: int,
    joints: Sequence[tuple[str, int]],
    person: Person,
    report: Callable[[IdChange | BaudChange], None] = lambda change: None,
) -> list[str]:
    """Give each joint's servo its id and the bus's rate ``baud``, one servo connected at a time.

    New servos of one family all come with one id (1), so they cannot share a bus until each
    has its own. For each (joint, id) of ``joints`` in turn: the person connects only that
    joint's servo; every id at every rate of the family is scanned (the servo may be new, or
    come from another robot) until exactly one servo answers; it gets the joint's id
    (:func:`change_id`) and the rate (:func:`change_baud`), each reported to ``report``. A
    servo that has both already is left as it is. Returns one line per joint.
    """
    done: list[str] = []
    for name, want in joints:
        while True:
            person.say(
                f"Connect only {name}'s servo to {path} (unplug every other servo), then "
                f"press Enter. It will get id {want} at {baud} bit/s."
            )
            person.wait()
            with open_port(path) as port:
                found = port.scan(range(port.family.max_id + 1), port.family.rates).found
            if len(found) == 1:
                break
            person.say(
                "no servo answers at any id or rate: check its cable and power"
                if not found
                else f"{len(found)} servos answer ("
                + ", ".join(f"id {f.id} at {f.baud}" for f in found)
                + "): connect only one"
            )
        servo = found[0]
        if servo.id != want:
            try:
                report(change_id(open_port, path, servo.id, want, servo.baud))
            except SetupError as exc:
                raise StepFailed(
                    "set-id", exc, f"{name}: set-id {servo.id} → {want} failed (above)"
                ) from exc
        if servo.baud != baud:
            try:
                report(change_baud(open_port, path, want, baud, servo.baud))
            except SetupError as exc:
                raise StepFailed(
                    "set-baud", exc, f"{name}: set-baud {servo.baud} → {baud} failed (above)"
                ) from exc
        line = f"{name}: id {want} at {baud} bit/s (was id {servo.id} at {servo.baud})"
        person.say(line)
        done.append(line)
    return done
