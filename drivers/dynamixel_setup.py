"""Setting up Dynamixel servos nobody has configured yet: scan, set an id, set a baud rate.

For a bus of servos straight from the box (id 1 at 57,600 bit/s), or servos whose id and rate
are unknown: :meth:`ServoPort.scan` pings every id at every standard rate of the X series and
lists who answers; :func:`change_id` and :func:`change_baud` change one servo's ID (7) or Baud
Rate (8), EEPROM items, and confirm the change by reading it back from the servo;
:func:`setup_servos` walks a robot's joints one servo at a time (``hubotd motors setup``).
The calibration (homing offsets, the calibration file) is :mod:`.dynamixel_calibration`.

Nothing here needs a configuration: the port, the ids and the rates are given, and a servo's
control table comes from the model number it answers a ping with. The bytes go through the
driver's own :class:`~hubotd.drivers.dynamixel.DynamixelTransport` (a monotonic deadline on
every receive, stale input flushed before every request, the stream parser and its error
counters) and the packets of :mod:`hubotd.protocol.dynamixel`. Run it with the daemon stopped:
two masters on one bus garble each other's packets.

What goes wrong is a :class:`~hubotd.drivers.errors.SetupError` in words: a port that cannot be
opened, a servo that refuses or does not confirm a change (torque on, an id already taken, no
servo at that id, no confirmation). The results come as data and as the lines a front end
shows (:meth:`ScanResult.text`, :meth:`IdChange.words`, :meth:`BaudChange.words`), and what an
operator types is read here too (:func:`parse_id`, :func:`parse_ids`, :func:`parse_baud`,
:func:`parse_bauds`: ValueError in words), since the ranges are the bus's. The command line
(``hubotd.cli.hubotd.motors``) parses the arguments and prints.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from hubotd.drivers.dynamixel import DynamixelBusConfig, DynamixelTransport
from hubotd.drivers.errors import BusUnavailableError, DriverError, SetupError
from hubotd.protocol import dynamixel as dx
from hubotd.protocol.control_table import MODELS, XM430_W350, ControlTable, Register

#: Baud Rate (8) value -> bit/s on the X series (e-manual, "Baud Rate"): index = register value.
#: The table of ``hubotd.config.schema.DYNAMIXEL_BAUDRATES``, which this layer may not import
#: (docs/design.md §3); tests/test_motors.py checks that the two agree.
BAUD_RATES: tuple[int, ...] = (
    9600, 57_600, 115_200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000,
)  # fmt: skip

# ----------------------------------------------------------------------------- timing
#
# The e-manual gives no reply deadline, so each wait is built from what delays a reply:
#
#: A USB serial adapter holds received bytes up to its latency timer before passing them on:
#: 16 ms is the FTDI default (the U2D2's chip). systemd/ ships a udev rule that lowers it to
#: 1 ms, but these tools are for buses not set up yet, so they assume the default.
ADAPTER_LATENCY = 0.016
#: Scheduling of this process and of the adapter's driver (measured: replies on a pty arrive
#: within 1 ms; 4 ms covers a loaded laptop).
MARGIN = 0.004
#: Return Delay Time (9) at its maximum, 254 × 2 µs: a servo set up by someone else may use it.
MAX_RETURN_DELAY = XM430_W350["Return_Delay_Time"].si_max
#: A broadcast Ping is answered by every servo in turn, in id order. The e-manual does not say
#: how the turns are timed; the official SDK (broadcastPing, 4.1.0) waits 3 ms per possible id
#: on top of the bytes, and that is the bound used here, ROBOTIS's own tools having met real
#: servos: 253 ids × 3 ms = 0.76 s, plus the bytes of the replies that come.
BROADCAST_SLOT = 0.003
#: Bytes of a Ping instruction and of its status packet (model L/H, firmware).
PING_BYTES = 10
PING_REPLY_BYTES = 14
#: How long one blocking read of the port may last: the wait loops check their deadline
#: between reads, so this bounds their overshoot.
READ_SLICE = 0.005


def byte_time(baud: int) -> float:
    """Seconds one byte takes on the wire at ``baud`` (8N1: 10 bits)."""
    return 10.0 / baud


def unicast_wait(baud: int, request_bytes: int = PING_BYTES) -> float:
    """The wait for the first byte of a reply to a ``request_bytes`` instruction; the transport
    adds the reply's own transfer time on top."""
    return ADAPTER_LATENCY + MARGIN + MAX_RETURN_DELAY + request_bytes * byte_time(baud)


def broadcast_window(baud: int) -> float:
    """The wait after a broadcast Ping when no servo answers; each reply adds its own bytes."""
    slots = (dx.MAX_ID + 1) * BROADCAST_SLOT
    return slots + ADAPTER_LATENCY + MARGIN + MAX_RETURN_DELAY + PING_BYTES * byte_time(baud)


def rates_text() -> str:
    """The standard rates, for messages: ``9600, 57600, ...``."""
    return ", ".join(str(b) for b in BAUD_RATES)


# ----------------------------------------------------------------------------- what a person types


def parse_id(text: str) -> int:
    """A Dynamixel id, 0..252 (253 and 255 are never ids, 254 is broadcast); ValueError in
    words."""
    try:
        value = int(text, 10)
    except ValueError:
        raise ValueError(
            f"id {text!r} is not a number: expected an integer 0..{dx.MAX_ID}"
        ) from None
    if not 0 <= value <= dx.MAX_ID:
        raise ValueError(
            f"id {value} is out of range: expected 0..{dx.MAX_ID} "
            f"({dx.MAX_ID + 1}-255 are not servo ids: 254 is broadcast)"
        )
    return value


def parse_ids(text: str) -> range:
    """``A-B`` (inclusive) or a single id ``A``; ValueError naming ``--ids``."""
    first, sep, last = text.partition("-")
    try:
        lo = parse_id(first.strip())
        hi = parse_id(last.strip()) if sep else lo
    except ValueError as exc:
        raise ValueError(f"--ids {text!r}: {exc}") from None
    if hi < lo:
        raise ValueError(
            f"--ids {text!r}: the range is empty: expected A-B with A <= B, e.g. 0-252"
        )
    return range(lo, hi + 1)


_RATE = re.compile(r"(?i)^\s*(\d+(?:\.\d+)?)\s*([km]?)\s*$")


def parse_baud(text: str) -> int:
    """A standard X-series rate in bit/s: ``1000000``, or with a suffix ``1M``, ``57.6k``;
    ValueError listing the rates."""
    match = _RATE.match(text)
    value = None
    if match:
        scale = {"": 1, "k": 1_000, "m": 1_000_000}[match.group(2).lower()]
        value = round(float(match.group(1)) * scale)
    if value not in BAUD_RATES:
        raise ValueError(
            f"baud rate {text!r} is not a Dynamixel X-series rate: expected one of "
            f"{rates_text()} (bit/s; 1M, 4.5M, 57.6k are accepted too)"
        )
    return value


def parse_bauds(text: str) -> tuple[int, ...]:
    """The rates to scan: ``all`` of them, or one (:func:`parse_baud`)."""
    if text.strip().lower() == "all":
        return BAUD_RATES
    return (parse_baud(text),)


# ----------------------------------------------------------------------------- the port


@dataclass(frozen=True, slots=True)
class Found:
    """One servo that answered a ping."""

    id: int
    model: int
    firmware: int
    baud: int

    @property
    def table(self) -> ControlTable | None:
        return MODELS.get(self.model)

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
    path: str = ""
    scanned: str = ""

    def text(self) -> str:
        """The servos found as a table and a count, or, when none answered, what to check."""
        where = f"{self.path} ({self.scanned}, {self.seconds:.1f} s)"
        if not self.found:
            return (
                f"no servo answered on {where}. Check that the servos have power (12 V; their "
                "LED blinks once at power-on), the cable, and that nothing else has the port open"
            )
        lines = [f"{'id':>3}  {'model':<20}  {'firmware':>8}  {'baud':>8}"]
        for f in self.found:
            model = f"{f.model} ({f.model_name or 'unknown'})"
            lines.append(f"{f.id:>3}  {model:<20}  {f.firmware:>8}  {f.baud:>8}")
        count = len(self.found)
        lines.append(f"{count} servo{'s' if count != 1 else ''} on {where}")
        return "\n".join(lines)


class ServoPort:
    """One serial port, at one baud rate at a time, spoken to through the driver's transport.

    A configured bus (:class:`~hubotd.drivers.dynamixel.DynamixelBus`) knows its servos' ids,
    model and rate; here none is known, so the transport is used directly, and switched from
    rate to rate on the one open port.
    """

    def __init__(self, path: str) -> None:
        self.path = path
        config = DynamixelBusConfig(
            port=path,
            baudrate=BAUD_RATES[3],
            timeout=READ_SLICE,
            # Every call below gives its own timeout, from the rate (unicast_wait).
            setup_retries=1,
        )
        self.transport = DynamixelTransport(f"motors@{config.baudrate}", config)
        try:
            self.transport.open()
        except BusUnavailableError as exc:
            raise SetupError(str(exc)) from exc
        self._baud: int | None = None

    def close(self) -> None:
        self.transport.close(quiet=True)  # a port that is gone (unplugged) has nothing to release

    def __enter__(self) -> ServoPort:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def at(self, baud: int) -> DynamixelTransport:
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
        c = self.transport.counters()
        return c["crc_errors"] + c["length_errors"] + c["truncated_packets"]

    def ping(self, dxl_id: int, baud: int, *, replies: int = 1) -> tuple[list[Found], int]:
        """Ping one id: what answered (waiting for up to ``replies`` of them, so that two servos
        sharing the id show up), and how many damaged packets came."""
        transport = self.at(baud)
        before = self._damage()
        try:
            got = transport.ping(dxl_id, timeout=unicast_wait(baud), replies=replies)
        except DriverError as exc:
            raise SetupError(f"{self.path}: {exc}") from exc
        return [Found(r.id, r.model, r.firmware, baud) for r in got], self._damage() - before

    def broadcast_ping(self, baud: int) -> tuple[list[Found], int]:
        """One broadcast Ping: every servo that answered at ``baud``, and the damaged packets."""
        transport = self.at(baud)
        before = self._damage()
        try:
            got = transport.broadcast_ping(broadcast_window(baud))
        except DriverError as exc:
            raise SetupError(f"{self.path}: {exc}") from exc
        return [Found(r.id, r.model, r.firmware, baud) for r in got], self._damage() - before

    def read(self, dxl_id: int, baud: int, reg: Register) -> int:
        """One register of one servo (one retry); SetupError in words when it gives none."""
        transport = self.at(baud)
        request = dx.Read(dxl_id, reg.address, reg.size)
        try:
            # A read or write of one register: one retry, so one lost packet does not fail an
            # EEPROM change that would then have to be checked by hand.
            status = transport.call(
                request, reg.size, timeout=unicast_wait(baud, request_bytes=14), retries=1
            )
        except DriverError as exc:
            raise SetupError(
                f"id {dxl_id} at {baud} bit/s did not answer a read of {reg.name}: {exc} "
                "(a Status Return Level of 0 answers pings only)"
            ) from exc
        if len(status.params) != reg.size:
            raise SetupError(
                f"id {dxl_id} answered a read of {reg.name} with {len(status.params)} bytes, "
                f"expected {reg.size}"
            )
        return reg.decode(status.params)

    def write(
        self, dxl_id: int, baud: int, reg: Register, value: int, *, answer_ids: set[int]
    ) -> str:
        """Write one register once, without retry (an EEPROM item whose change may move the
        servo to another id or rate). Returns what came back, in words, for the report; an
        error number raises SetupError. Whether it took is decided by reading it back."""
        transport = self.at(baud)
        request = dx.Write(dxl_id, reg.address, reg.encode(value))
        try:
            got = transport.transact(request, 1, 11, unicast_wait(baud, request_bytes=13))
        except DriverError as exc:
            raise SetupError(f"{self.path}: {exc}") from exc
        status = next((p for p in got if p.id in answer_ids), None)
        if status is None:
            return "no status packet (checked by reading back)"
        if not status.status.ok:
            raise SetupError(
                f"id {dxl_id} refused the write of {reg.name} = {value}: {status.status.describe()}"
            )
        return f"confirmed by a status packet from id {status.id}"

    def scan(self, ids: range, bauds: Sequence[int]) -> ScanResult:
        """Every servo with an id in ``ids`` at each rate in ``bauds``.

        Per rate, the faster of: one broadcast Ping (its window does not depend on how many ids
        are wanted) or one Ping per id. A broadcast whose replies came damaged (two servos
        sharing an id collide; a noisy line) is followed by a Ping per id not yet found, so a
        servo whose reply was lost is still found.
        """
        t0 = time.monotonic()
        found: list[Found] = []
        notes: list[str] = []
        for baud in bauds:
            per_id = len(ids) * (unicast_wait(baud) + 2 * PING_REPLY_BYTES * byte_time(baud))
            here: list[Found] = []
            if per_id < broadcast_window(baud):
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
            for dxl_id in todo:
                answered, bad = self.ping(dxl_id, baud, replies=2)
                here += answered
                if bad:
                    notes.append(
                        f"id {dxl_id} at {baud} bit/s: {bad} damaged packets (two servos "
                        "sharing this id collide)"
                    )
            for dxl_id in sorted({f.id for f in here}):
                count = sum(f.id == dxl_id for f in here)
                if count > 1:
                    notes.append(
                        f"id {dxl_id} answered {count} times at {baud} bit/s: more than one "
                        "servo has this id (connect them one at a time and give each its own)"
                    )
            seen: set[int] = set()
            for f in sorted(here, key=lambda f: f.id):
                if f.id not in seen:
                    seen.add(f.id)
                    found.append(f)
        scanned = f"ids {ids.start}-{ids.stop - 1} at {', '.join(map(str, bauds))} bit/s"
        return ScanResult(found, notes, time.monotonic() - t0, self.path, scanned)

    def locate(self, dxl_id: int, baud: int | None) -> Found:
        """The servo with ``dxl_id``: at ``baud``, or (None) at whichever standard rate it
        answers. Refuses when nothing answers, when it answers at several rates, or when two
        servos share the id."""
        bauds = BAUD_RATES if baud is None else (baud,)
        result = self.scan(range(dxl_id, dxl_id + 1), bauds)
        where = f"{baud} bit/s" if baud is not None else f"any standard rate ({rates_text()})"
        if result.notes:  # damaged replies or a shared id: changing "that servo" is ambiguous
            raise SetupError("; ".join(result.notes))
        if not result.found:
            raise SetupError(f"no servo answered to id {dxl_id} at {where} on {self.path}")
        if len(result.found) > 1:
            rates = ", ".join(str(f.baud) for f in result.found)
            raise SetupError(
                f"id {dxl_id} answers at several rates ({rates} bit/s): more than one servo has "
                "this id; name the one to change with --baud"
            )
        return result.found[0]


def scan(path: str, ids: range, bauds: Sequence[int]) -> ScanResult:
    """:meth:`ServoPort.scan` on the port at ``path``, opened and closed for it."""
    with ServoPort(path) as port:
        return port.scan(ids, bauds)


def table_of(servo: Found) -> ControlTable:
    """The control table of the servo's model; refused for a model hubotd does not know."""
    table = servo.table
    if table is None:
        known = ", ".join(f"{t.model} ({n})" for n, t in sorted(MODELS.items()))
        raise SetupError(
            f"{servo.describe()}: hubotd does not know this model's control table (known: "
            f"{known}), so it will not write its EEPROM"
        )
    return table


def require_torque_off(port: ServoPort, servo: Found, table: ControlTable) -> None:
    """Refuse a servo whose torque is on: it does not take EEPROM writes then."""
    if port.read(servo.id, servo.baud, table["Torque_Enable"]) != 0:
        raise SetupError(
            f"{servo.describe()} has torque on (Torque_Enable = 1): ID and Baud_Rate are EEPROM "
            "items, which the servo accepts only with torque off. Stop whatever drives it "
            "(hubotd run leaves torque off when it stops with stop_policy "
            "park_then_torque_off, its default), then try again"
        )


# ----------------------------------------------------------------------------- id and rate


@dataclass(frozen=True, slots=True)
class IdChange:
    """What :func:`change_id` did and saw."""

    servo: Found  # as found before the change
    new_id: int
    reply: str  # the write's status packet, in words
    read_back: int  # the ID register at the new id
    old_still_answers: bool  # another servo had the old id too

    def words(self) -> tuple[list[str], str | None]:
        """What was done, in lines for the person, and a warning if another servo had the old
        id too (``None`` when not)."""
        servo, old, new = self.servo, self.servo.id, self.new_id
        lines = [
            f"{servo.describe()} at {servo.baud} bit/s: ID set to {new} (write {self.reply})",
            f"confirmed: id {new} answers a ping, its ID register reads {self.read_back}",
        ]
        if self.old_still_answers:
            return lines, f"note: id {old} still answers: another servo had that id too"
        return [*lines, f"id {old} no longer answers"], None


def change_id(path: str, old: int, new: int, baud: int | None) -> IdChange:
    """Give the servo at id ``old`` (at ``baud``, None: found at any rate) the id ``new``,
    then confirm: ``new`` answers a ping and its ID register reads ``new``."""
    with ServoPort(path) as port:
        servo = port.locate(old, baud)
        table = table_of(servo)
        # Taken at any rate: a servo at another rate is still on this bus, and would collide
        # the day both are set to the same one.
        for rate in BAUD_RATES:
            taken, _ = port.ping(new, rate)
            if taken:
                raise SetupError(
                    f"id {new} is already taken: {taken[0].describe()} answers at {rate} "
                    f"bit/s. Choose a free id (hubotd motors scan --port {path} lists "
                    "those in use)"
                )
        require_torque_off(port, servo, table)
        # Emulator and SDK alike take the write's status packet from the id it was sent to;
        # a servo answering from its new id is accepted too.
        reply = port.write(old, servo.baud, table["ID"], new, answer_ids={old, new})
        moved, _ = port.ping(new, servo.baud)
        if not moved:
            raise SetupError(
                f"after writing ID = {new} to id {old} ({reply}), nothing answers to id {new} "
                f"at {servo.baud} bit/s: run hubotd motors scan to see where the servo is"
            )
        read_back = port.read(new, servo.baud, table["ID"])
        if read_back != new or moved[0].model != servo.model:
            raise SetupError(
                f"id {new} answers but is not the servo written to (ID reads {read_back}, "
                f"model {moved[0].model}, expected {new} and {servo.model})"
            )
        left, _ = port.ping(old, servo.baud)
    return IdChange(servo, new, reply, read_back, bool(left))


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
        if self.old_still_answers:
            return lines, (
                f"note: id {servo.id} still answers at {servo.baud} bit/s: another servo has this "
                "id at that rate"
            )
        return [*lines, f"it no longer answers at {servo.baud} bit/s"], None


def change_baud(path: str, dxl_id: int, target: int, baud: int | None) -> BaudChange:
    """Move the servo at ``dxl_id`` (at ``baud``, None: found at any rate) to ``target``
    bit/s, then confirm: it answers a ping there and its Baud_Rate reads the new value."""
    with ServoPort(path) as port:
        servo = port.locate(dxl_id, baud)
        if servo.baud == target:
            return BaudChange(servo, target)
        table = table_of(servo)
        there, _ = port.ping(dxl_id, target)
        if there:
            raise SetupError(
                f"id {dxl_id} already answers at {target} bit/s ({there[0].describe()}): "
                "moving this servo there would put two servos with one id on one rate; "
                "give one of them another id first (hubotd motors set-id)"
            )
        require_torque_off(port, servo, table)
        code = BAUD_RATES.index(target)
        # The status packet leaves at the old rate, before the servo switches.
        reply = port.write(dxl_id, servo.baud, table["Baud_Rate"], code, answer_ids={dxl_id})
        moved, _ = port.ping(dxl_id, target)
        if not moved:
            raise SetupError(
                f"after writing Baud_Rate = {code} ({target} bit/s) to id {dxl_id} "
                f"({reply}), it does not answer at {target} bit/s: run hubotd motors scan "
                "to see where it is"
            )
        read_back = port.read(dxl_id, target, table["Baud_Rate"])
        if read_back != code:
            raise SetupError(
                f"id {dxl_id} answers at {target} bit/s but its Baud_Rate reads {read_back}, "
                f"expected {code}"
            )
        left, _ = port.ping(dxl_id, servo.baud)
    return BaudChange(servo, target, code, reply, read_back, bool(left))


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
    path: str,
    baud: int,
    joints: Sequence[tuple[str, int]],
    person: Person,
    report: Callable[[IdChange | BaudChange], None] = lambda change: None,
) -> list[str]:
    """Give each joint's servo its id and the bus's rate ``baud``, one servo connected at a time.

    New XM430s all come as id 1 at 57,600 bit/s, so they cannot share a bus until each has its
    own id. For each (joint, id) of ``joints`` in turn: the person connects only that joint's
    servo; every id at every rate is scanned (the servo may be new, or come from another
    robot) until exactly one servo answers; it gets the joint's id (:func:`change_id`) and the
    rate (:func:`change_baud`), each reported to ``report``. A servo that has both already is
    left as it is. Returns one line per joint.
    """
    done: list[str] = []
    for name, want in joints:
        while True:
            person.say(
                f"Connect only {name}'s servo to {path} (unplug every other servo), then "
                f"press Enter. It will get id {want} at {baud} bit/s."
            )
            person.wait()
            found = scan(path, range(dx.MAX_ID + 1), BAUD_RATES).found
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
                report(change_id(path, servo.id, want, servo.baud))
            except SetupError as exc:
                raise StepFailed(
                    "set-id", exc, f"{name}: set-id {servo.id} → {want} failed (above)"
                ) from exc
        if servo.baud != baud:
            try:
                report(change_baud(path, want, baud, servo.baud))
            except SetupError as exc:
                raise StepFailed(
                    "set-baud", exc, f"{name}: set-baud {servo.baud} → {baud} failed (above)"
                ) from exc
        line = f"{name}: id {want} at {baud} bit/s (was id {servo.id} at {servo.baud})"
        person.say(line)
        done.append(line)
    return done
