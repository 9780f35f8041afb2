"""The serial port under a packet protocol: what every servo bus on a serial line shares.

Dynamixel Protocol 2.0 (``drivers/dynamixel.py``) and Feetech SCS/STS speak different packets
over the same kind of port (a USB adapter, a pty of the twin, an in-memory link). What each
exchange needs of the port is here, once: opening it with the reason in words when it does not
open, switching its rate, stale input flushed before a request whose reply is read, one monotonic
deadline per receive (the wait for the first byte plus the reply's own transfer time), the
protocol's stream parser fed with whatever arrives, the counters, the wire tap, and the lean path
of the cyclic exchange straight on a POSIX port's file descriptor (:class:`LeanFd`).

A protocol's transport subclasses :class:`SerialTransport` with its parser and the packet class
its replies are; it builds its requests and reads its replies through :meth:`send_bytes` and
:meth:`receive`. Not thread-safe: the bus serialises its callers under its own lock.
"""

from __future__ import annotations

import errno
import fcntl
import logging
import math
import os
import select
import struct
import termios
import time
from collections.abc import Callable, Mapping
from typing import Any, Generic, Protocol, TypeVar

import serial

try:  # the lean cyclic path reads and writes a POSIX serial port's fd itself (see LeanFd)
    from serial.serialposix import Serial as _PosixSerial
except ImportError:  # pragma: no cover - not a POSIX system: pyserial does every read and write
    _PosixSerial = None

from hubotd.drivers.errors import BusUnavailableError

log = logging.getLogger(__name__)

#: The ioctl that counts a tty's unread input bytes (what pyserial's ``in_waiting`` asks).
_TIOCINQ = getattr(termios, "TIOCINQ", getattr(termios, "FIONREAD", 0x541B))
_INQ = struct.Struct("I")
_INQ_ZERO = _INQ.pack(0)
#: pyserial's text for a port that is readable but reads nothing (a USB adapter pulled out).
_DISCONNECTED = (
    "device reports readiness to read but returned no data "
    "(device disconnected or multiple access on port?)"
)


def _open_reason(exc: BaseException) -> str:
    """Why a serial port did not open, without pyserial's repetition of the path (its message is
    ``could not open port P: [Errno 2] No such file or directory: 'P'``)."""
    number = getattr(exc, "errno", None)
    if not isinstance(number, int):
        return str(exc)
    words = os.strerror(number)
    words = words[:1].lower() + words[1:]
    if number == errno.ENOENT:
        return f"{words} (is the adapter plugged in? `ls /dev/serial/by-id/` lists the adapters)"
    if number == errno.EACCES:
        return f"{words} (the user running hubotd needs the port: the dialout group)"
    if number == errno.EBUSY:
        return f"{words} (another program has the port open)"
    return words


class SerialPort(Protocol):
    """The subset of ``serial.Serial`` the driver uses."""

    timeout: float | None

    def write(self, data: bytes, /) -> int | None: ...

    def read(self, size: int = 1, /) -> bytes: ...

    @property
    def in_waiting(self) -> int: ...

    def reset_input_buffer(self) -> None: ...

    def close(self) -> None: ...


class LeanFd:
    """The cyclic exchange's I/O straight on a POSIX serial port's file descriptor.

    pyserial stays the port's owner (open, settings, close, every other read and write); the
    cycle's Fast Sync Read and Sync Write go through here because pyserial's ``write`` follows
    every ``os.write`` with a ``select`` for room even when all was written, and its ``read``
    selects on an abort pipe too and keeps a timeout object (docs/twin.md, "The master's own
    cost"). The same system calls otherwise, and pyserial's failure semantics: an OSError, or a
    readable port that reads nothing (unplugged), raises ``serial.SerialException``; a write the
    kernel takes only in part is finished by pyserial's own write.
    """

    __slots__ = ("fd", "port")

    def __init__(self, port: Any) -> None:
        self.port = port
        self.fd: int = port.fd

    def in_waiting(self) -> int:
        try:
            count: int = _INQ.unpack(fcntl.ioctl(self.fd, _TIOCINQ, _INQ_ZERO))[0]
        except OSError as exc:
            raise serial.SerialException(f"in_waiting failed: {exc}") from exc
        return count

    def write(self, data: bytes) -> None:
        try:
            sent = os.write(self.fd, data)
        except BlockingIOError:
            sent = 0
        except OSError as exc:
            raise serial.SerialException(f"write failed: {exc}") from exc
        if sent < len(data):  # the kernel's buffer is full: pyserial waits for room
            self.port.write(data[sent:])

    def read(self, size: int, timeout: float) -> bytes:
        """Up to ``size`` bytes: what arrived before ``timeout`` seconds ran out."""
        fd = self.fd
        deadline = time.monotonic() + timeout
        got = b""
        wait = timeout
        while True:
            try:
                ready, _, _ = select.select((fd,), (), (), wait)
                chunk = os.read(fd, size - len(got)) if ready else b""
            except (BlockingIOError, InterruptedError):
                ready, chunk = [], b""  # a spurious wake-up: wait again
            except OSError as exc:
                raise serial.SerialException(f"read failed: {exc}") from exc
            if ready:
                if not chunk:
                    raise serial.SerialException(_DISCONNECTED)
                got += chunk
                if len(got) >= size:
                    return got
            wait = deadline - time.monotonic()
            if wait <= 0:
                return got


class StreamParser(Protocol):
    """What a protocol's incremental parser offers the transport."""

    def feed(self, data: bytes | bytearray | memoryview, /) -> list[Any]: ...

    def clear(self) -> None: ...


#: The packet class of a protocol's replies (its status packets).
Reply = TypeVar("Reply")


class SerialTransport(Generic[Reply]):
    """One serial port and the stream of one protocol's packets on it.

    ``path`` and ``baudrate`` open the port (anything pyserial opens); ``timeout`` is the wait
    for the first byte of a cyclic reply (each read of the port waits at most that long). A
    ``port`` given is used as it is and never closed by the transport. ``parser`` cuts what
    arrives into packets; ``reply`` is the class of the packets :meth:`receive` returns.
    """

    def __init__(
        self,
        name: str,
        path: str,
        baudrate: int,
        timeout: float,
        *,
        parser: StreamParser,
        reply: type[Reply],
        port: SerialPort | None = None,
    ) -> None:
        #: Named in every error ("bus NAME: ..."); the setup tools name it by the rate in use.
        self.name = name
        self.path = path
        self.timeout = timeout
        self._given_port = port
        self._port: SerialPort | None = None
        #: The open port's fd for the cyclic exchange, when pyserial opened a POSIX port.
        self._lean: LeanFd | None = None
        self._opened = False  # the port has opened at least once (torque-off has a bus to try)
        self._parser = parser
        self._reply = reply
        self._baudrate = baudrate
        self._byte_time = 10.0 / baudrate
        #: Exchanges, receives that ran out of time, retries and error replies, by kind (the bus
        #: counts its own retries here too: one count per bus).
        self.counts = {"transactions": 0, "timeouts": 0, "retries": 0, "status_errors": 0}
        #: Called with ("tx", bytes) for every write to the port and ("rx", bytes) for every
        #: read that returned bytes, on the caller's thread (the recorder's raw/<bus> channel,
        #: hubotd.recording). It must not block: the recorder only appends to its queue.
        self.wire_tap: Callable[[str, bytes], None] | None = None
        #: Called before each try of a one-off call: a silent device makes each try wait out its
        #: timeout, and the bus feeds the other buses' watchdogs meanwhile (MotorBus.keepalive).
        self.keepalive: Callable[[], None] | None = None
        #: The exchanges' round trip (the request's write to the reply's last byte) and their
        #: bytes' time on the wire, smoothed over the last ~10 (NaN before one): a round trip far
        #: above the wire time is a slow adapter (state/health, hubotd.service.diagnosis).
        self.round_trip_s = math.nan
        self.wire_s = math.nan
        self._sent_at = 0.0
        self._sent_bytes = 0

    # ------------------------------------------------------------------ the port

    @property
    def is_open(self) -> bool:
        return self._port is not None

    @property
    def opened(self) -> bool:
        """Whether the port has opened at least once (before that, no servo was reachable)."""
        return self._opened

    @property
    def port(self) -> SerialPort | None:
        """The open port (None when closed)."""
        return self._port

    @property
    def lean_fd(self) -> int | None:
        """The fd the cyclic exchange reads and writes directly, or None where pyserial does all
        the I/O (a given port, a URL handler such as ``socket://``, a closed port)."""
        return None if self._lean is None else self._lean.fd

    @property
    def baudrate(self) -> int:
        return self._baudrate

    def open(self, *, reopen: bool = False) -> SerialPort:
        """Open the port (a given port: take it); the open port when it is open already.

        ``reopen``: a rebuild after the port died; a given port that its owner has closed since
        is then an error, not something to write to."""
        if self._port is not None:
            return self._port
        given = self._given_port
        if given is not None:
            if reopen and not getattr(given, "is_open", True):
                raise BusUnavailableError(f"bus {self.name!r}: the given port is closed")
            given.timeout = self.timeout
            self._port = given
        else:
            try:
                self._port = serial.serial_for_url(
                    self.path, baudrate=self._baudrate, timeout=self.timeout
                )
            except (serial.SerialException, OSError, ValueError) as exc:
                # The bus's name comes with whoever reports this (the daemon, the supervisor).
                raise BusUnavailableError(
                    f"cannot open serial port {self.path!r}: {_open_reason(exc)}"
                ) from exc
            # A URL handler (socket://, rfc2217://, loop://) is not a POSIX port: no lean path.
            if _PosixSerial is not None and type(self._port) is _PosixSerial:
                self._lean = LeanFd(self._port)
        self._opened = True
        return self._port

    def close(self, *, quiet: bool = False) -> None:
        """Close the port (a given port is left open: it is not ours). ``quiet``: the port is
        known to be gone already (it died), so a failure to close it is not worth a warning."""
        port, self._port = self._port, None
        self._lean = None
        if port is None or self._given_port is not None:
            return
        try:
            port.close()
        except (serial.SerialException, OSError) as exc:
            if not quiet:
                log.warning("bus %s: closing port failed: %s", self.name, exc)

    def set_baudrate(self, baud: int) -> None:
        """Switch the open port to ``baud`` bit/s (the setup tools look at every rate)."""
        port = self._port
        if port is None:
            raise BusUnavailableError(f"bus {self.name!r}: port is not open")
        try:
            port.baudrate = baud  # type: ignore[attr-defined]  # pyserial's, not SerialPort's
        except (serial.SerialException, OSError, ValueError) as exc:
            raise BusUnavailableError(f"{self.path}: cannot set {baud} bit/s: {exc}") from exc
        self._baudrate = baud
        self._byte_time = 10.0 / baud

    def counters(self) -> dict[str, int]:
        """:attr:`counts` and the stream parser's (:meth:`parser_counters`)."""
        return {**self.counts, **self.parser_counters()}

    def parser_counters(self) -> Mapping[str, int]:
        """The parser's counts of damaged packets and skipped bytes, by name."""
        return {}

    # ------------------------------------------------------------------ bytes

    # ------------------------------------------------------------------ packets

    def send_bytes(self, data: bytes, *, reply: bool = True) -> None:
        """Write one packet. ``reply``: a status packet will be read for it, so stale input is
        dropped first; a write nobody answers (Sync Write) leaves that to the next request."""
        port = self._port
        if port is None:
            raise BusUnavailableError(f"bus {self.name!r}: port is not open")
        lean = self._lean
        try:
            # Stale bytes from a timed-out exchange must not be taken for this one's reply.
            if reply:
                if lean.in_waiting() if lean is not None else port.in_waiting:
                    port.reset_input_buffer()
                self._parser.clear()
            if lean is not None:
                lean.write(data)
            else:
                port.write(data)
        except (serial.SerialException, OSError) as exc:
            raise BusUnavailableError(f"bus {self.name!r}: write failed: {exc}") from exc
        if reply:
            self._sent_at, self._sent_bytes = time.perf_counter(), len(data)
        if self.wire_tap is not None:  # after the write: nothing it does is the port's failure
            self.wire_tap("tx", data)

    def exchanged(self, rx_bytes: int) -> None:
        """Note a complete exchange: its reply's ``rx_bytes`` have just come in full."""
        trip = time.perf_counter() - self._sent_at
        wire = (self._sent_bytes + rx_bytes) * self._byte_time
        if math.isnan(self.round_trip_s):
            self.round_trip_s, self.wire_s = trip, wire
        else:  # ~10 exchanges: a passing hiccup does not read as a slow link
            self.round_trip_s += 0.1 * (trip - self.round_trip_s)
            self.wire_s += 0.1 * (wire - self.wire_s)

    def timing(self) -> dict[str, float]:
        """``round_trip_ms`` and ``wire_ms`` (see :attr:`round_trip_s`); {} before an exchange."""
        if math.isnan(self.round_trip_s):
            return {}
        return {
            "round_trip_ms": round(self.round_trip_s * 1e3, 3),
            "wire_ms": round(self.wire_s * 1e3, 3),
        }

    def receive(self, count: int, expect_bytes: int, timeout: float | None = None) -> list[Reply]:
        """Collect ``count`` replies within the timeout (fewer if it runs out).

        ``timeout`` (default: the cyclic :attr:`timeout`) is the wait for the first byte;
        the transfer time of ``expect_bytes`` at the port's rate is added to it."""
        port = self._port
        if port is None:
            raise BusUnavailableError(f"bus {self.name!r}: port is not open")
        wait = self.timeout if timeout is None else timeout
        deadline = time.monotonic() + wait + expect_bytes * self._byte_time
        got: list[Reply] = []
        want = expect_bytes
        received = 0
        try:
            while len(got) < count:
                if time.monotonic() >= deadline:
                    break
                # The port's own timeout stays fixed: setting pyserial's ``timeout`` costs a
                # tcsetattr() each time. Each read waits at most that long; the deadline caps
                # the total.
                # Ask for the whole expected reply at once: one blocking read instead of many.
                chunk = port.read(want)
                if not chunk:
                    continue
                if self.wire_tap is not None:
                    self.wire_tap("rx", chunk)
                received += len(chunk)
                want = max(1, want - len(chunk))
                for packet in self._parser.feed(chunk):
                    if isinstance(packet, self._reply):
                        got.append(packet)
        except (serial.SerialException, OSError) as exc:
            raise BusUnavailableError(f"bus {self.name!r}: read failed: {exc}") from exc
        if len(got) < count:
            self.counts["timeouts"] += 1
        else:
            self.exchanged(received)
        return got
