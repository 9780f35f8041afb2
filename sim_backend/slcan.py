"""An slcan (Lawicel) USB-CAN adapter emulated on a pty, bridged to an in-process python-can bus.

The daemon's ``slcan`` code path (python-can's ``slcanBus`` over pyserial) is the one real robots
use with cheap USB-CAN adapters. :class:`SlcanEmulator` lets it run unchanged against the twin:
the host opens :attr:`SlcanEmulator.path` (the pty's slave side) with
``can.Bus(interface="slcan", channel=path, bitrate=..., sleep_after_open=0)``; the emulator serves
the Lawicel ASCII protocol on the master side and forwards frames both ways to a python-can bus
(typically a ``virtual`` channel on which the emulated ODrives live).

Protocol served (each reply ends with ``\\r``; BELL ``\\a`` means "refused"):

- setup: ``S0``-``S8`` and ``sXXYY`` (bit rate, only while closed), ``O`` (open), ``L`` (open
  listen-only), ``C`` (close), ``Z``/``Z0``/``Z1`` (timestamps, accepted and ignored), ``V`` ->
  ``V1013``, ``N`` -> ``NEMU1``, ``F`` -> ``F00`` (status: no errors);
- transmit: ``tIIIL<data>``, ``TIIIIIIIIL<data>``, ``rIIIL``, ``RIIIIIIIIL`` acked ``z`` (11-bit) or
  ``Z`` (29-bit) and sent on the bus; BELL when the channel is not open or the line is malformed;
- receive: frames from the bus are written to the host as ``t``/``T``/``r``/``R`` lines while the
  channel is open.

The host is given :attr:`SlcanEmulator.path`, a symlink to the pty slave in a private temporary
directory, not ``/dev/pts/N`` itself: pty numbers are reused at once by any process on the
machine, and a driver that reopens a vanished ``/dev/pts/N`` would open someone else's terminal.
The symlink disappears on :meth:`unplug`, as a ``/dev/serial/by-id/...`` link does when a USB
adapter is pulled, so a reopen fails with ENOENT.

The emulator keeps its own fd of the slave side open, so the host opening and closing the port
never makes the master read EIO. Writes to the host never block for long: if the host stops
reading and the pty buffer stays full for ``host_write_timeout``, the line is dropped and counted,
as a real adapter drops frames it cannot deliver.

Fault knobs: :meth:`inject_garbage` writes a malformed line to the host (python-can's slcan then
raises ``ValueError`` from ``recv()``, issue #1821) and :meth:`unplug` closes the pty as if the
USB adapter had been pulled (the host's reads and writes then fail).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import select
import string
import tempfile
import threading
import time
import tty
from collections import Counter
from collections.abc import Callable

import can

log = logging.getLogger(__name__)

__all__ = ["SlcanEmulator"]

_TRACE = 5  # below DEBUG: per-line detail
_OK = b"\r"
_BELL = b"\a"
_HEX = frozenset(string.hexdigits)
_MAX_LINE = 64  # longest valid line is "T" + 8 + 1 + 16 = 26 bytes; beyond this is noise
_SELECT_TIMEOUT = 0.05  # s; how quickly the reader thread notices stop()
_BUS_SEND_TIMEOUT = 0.05


def _is_bitrate_command(text: str) -> bool:
    """``S0``-``S8`` (standard bit rates) or ``sXXYY`` (BTR0/BTR1 register values)."""
    if text[0] == "S":
        return len(text) == 2 and text[1] in "012345678"
    return text[0] == "s" and len(text) == 5 and all(c in _HEX for c in text[1:])


class _Bridge(can.Listener):
    """Frames from the bus to the host: each one to ``to_host`` (the emulator's own writer),
    each receive error counted in ``counters``."""

    def __init__(self, to_host: Callable[[can.Message], None], counters: Counter[str]) -> None:
        self._to_host = to_host
        self._counters = counters

    def on_message_received(self, msg: can.Message) -> None:
        self._to_host(msg)

    def on_error(self, exc: Exception) -> None:
        # Implemented so that the Notifier's thread survives a bus error (python-can #907).
        self._counters["bus_errors"] += 1
        log.debug("slcan emulator: bus receive error: %s", exc)
        time.sleep(0.02)


class SlcanEmulator:
    """A Lawicel slcan adapter on a pty, bridged to ``bus`` (which the caller owns and closes).

    ``start()`` begins serving, ``stop(timeout)`` ends it (bounded, idempotent) and closes the pty.
    """

    def __init__(
        self,
        bus: can.BusABC,
        *,
        serial_number: str = "EMU1",
        version: str = "1013",
        host_write_timeout: float = 0.1,
    ) -> None:
        self.bus = bus
        self.serial_number = serial_number
        self.version = version
        self.host_write_timeout = host_write_timeout
        master, slave = os.openpty()
        # Raw mode: no echo, no CR/LF translation; pyserial sets the same when the host opens.
        tty.setraw(slave)
        tty.setraw(master)
        os.set_blocking(master, False)
        self._master = master
        self._slave = slave  # held open so the master never sees EIO between host sessions
        #: The pty slave itself (its number is reused by the system once the pty is closed).
        self.pty_path = os.ttyname(slave)
        self._dir = tempfile.mkdtemp(prefix="hubotd-slcan-")
        #: The ``channel`` for python-can's ``slcan`` interface: a link to the pty slave that
        #: vanishes on unplug, like a USB adapter's /dev/serial/by-id link.
        self.path = os.path.join(self._dir, "ttySLCAN0")
        os.symlink(self.pty_path, self.path)
        self._fd_lock = threading.Lock()  # reads, writes and closing of the master fd
        self._line_lock = threading.Lock()  # one whole line at a time towards the host
        self._mode = "closed"  # "closed", "open" or "listen"
        self._bitrate_command = "S8"
        self._buffer = bytearray()
        self.counters: Counter[str] = Counter()
        self.unplugged = False
        self._stop = threading.Event()
        self._reader: threading.Thread | None = None
        self._notifier: can.Notifier | None = None
        self._lifecycle_lock = threading.Lock()

    @property
    def channel_open(self) -> bool:
        return self._mode != "closed"

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Serve the pty and bridge to the bus. Idempotent."""
        with self._lifecycle_lock:
            if self._reader is not None:
                return
            self._stop.clear()
            self._notifier = can.Notifier(
                self.bus, [_Bridge(self._from_bus, self.counters)], timeout=0.05
            )
            self._reader = threading.Thread(
                target=self._read_host, name=f"slcan-emulator {self.path}", daemon=True
            )
            self._reader.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Stop serving and close the pty, within ``timeout`` seconds. Idempotent."""
        deadline = time.monotonic() + timeout
        with self._lifecycle_lock:
            reader, self._reader = self._reader, None
            notifier, self._notifier = self._notifier, None
        self._stop.set()
        if reader is not None:
            reader.join(max(deadline - time.monotonic(), 0.0))
        if notifier is not None:
            notifier.stop(timeout=max(deadline - time.monotonic(), 0.0))
        self._remove_link()
        self._close_fds()
        with contextlib.suppress(OSError):
            os.rmdir(self._dir)

    def unplug(self) -> None:
        """Pull the adapter: close the pty; the host's reads and writes fail from now on."""
        log.info("slcan emulator %s: unplugged", self.path)
        self.unplugged = True
        self._mode = "closed"
        self._remove_link()  # first: nobody may open the pty number once it is free
        self._close_fds()

    def _remove_link(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)

    def _close_fds(self) -> None:
        with self._fd_lock:
            for fd in (self._master, self._slave):
                if fd >= 0:
                    with contextlib.suppress(OSError):
                        os.close(fd)
            self._master = self._slave = -1

    # ------------------------------------------------------------------ fault knobs

    def inject_garbage(self, line: bytes) -> None:
        """Write ``line`` (a ``\\r`` is added if missing) to the host as if it came from the bus."""
        if not line.endswith(_OK):
            line += _OK
        self.counters["garbage_injected"] += 1
        self._write_host(line)

    # ------------------------------------------------------------------ host -> emulator

    def _read_host(self) -> None:
        while not self._stop.is_set():
            fd = self._master
            if fd < 0:
                return  # unplugged
            try:
                readable, _, _ = select.select([fd], [], [], _SELECT_TIMEOUT)
            except (OSError, ValueError):
                return  # closed under us by unplug()
            if not readable:
                continue
            with self._fd_lock:
                if self._master != fd:
                    return
                try:
                    data = os.read(fd, 4096)
                except BlockingIOError:
                    continue
                except OSError as exc:
                    if exc.errno == errno.EIO:  # no slave fd open; cannot happen while we hold one
                        time.sleep(_SELECT_TIMEOUT)
                        continue
                    raise
            self._buffer += data
            self._take_lines()

    def _take_lines(self) -> None:
        while True:
            end = self._buffer.find(_OK)
            if end < 0:
                if len(self._buffer) > _MAX_LINE:
                    self._buffer.clear()  # noise without a terminator: resync at the next CR
                    self.counters["bad_lines"] += 1
                return
            line = bytes(self._buffer[:end]).strip(b"\n")
            del self._buffer[: end + 1]
            self._handle_line(line)

    def _handle_line(self, line: bytes) -> None:
        log.log(_TRACE, "slcan emulator %s: host sent %r", self.path, line)
        if not line:
            return  # a bare CR (python-can sends one for "no data bit rate"): nothing to do
        try:
            text = line.decode("ascii")
        except UnicodeDecodeError:
            self._refuse("bad_lines")
            return
        command = text[0]
        closed = self._mode == "closed"
        if command in "tTrR":
            self._transmit(text)
        elif closed and _is_bitrate_command(text):
            self._bitrate_command = text
            self._reply(_OK)
        elif text in ("O", "L") and closed:
            self._mode = "open" if text == "O" else "listen"
            self._reply(_OK)
        elif text == "C":
            self._mode = "closed"
            self._reply(_OK)
        elif text in ("Z", "Z0", "Z1"):
            self._reply(_OK)
        elif text == "V":
            self._reply(f"V{self.version}\r".encode())
        elif text == "N":
            self._reply(f"N{self.serial_number}\r".encode())
        elif text == "F":
            self._reply(b"F00\r")
        else:
            self._refuse("refused_commands")

    def _transmit(self, text: str) -> None:
        kind = text[0]
        extended = kind in "TR"
        remote = kind in "rR"
        id_len = 8 if extended else 3
        head = 1 + id_len + 1
        fields = text[1:head]
        if len(text) < head or not all(c in _HEX for c in fields[:-1]) or not fields[-1].isdigit():
            self._refuse("bad_lines")
            return
        arbitration_id = int(fields[:-1], 16)
        dlc = int(fields[-1])
        payload = text[head:]
        limit = 0x1FFFFFFF if extended else 0x7FF
        bad_payload = (
            bool(payload)
            if remote
            else len(payload) != 2 * dlc or not all(c in _HEX for c in payload)
        )
        if dlc > 8 or arbitration_id > limit or bad_payload:
            self._refuse("bad_lines")
            return
        if self._mode != "open":
            self._refuse("refused_transmits")
            return
        msg = can.Message(
            arbitration_id=arbitration_id,
            is_extended_id=extended,
            is_remote_frame=remote,
            dlc=dlc,
            data=b"" if remote else bytes.fromhex(payload),
        )
        try:
            self.bus.send(msg, timeout=_BUS_SEND_TIMEOUT)
        except can.CanError as exc:
            log.debug("slcan emulator %s: bus send failed: %s", self.path, exc)
            self._refuse("bus_send_errors")
            return
        self.counters["frames_to_bus"] += 1
        self._reply(b"Z\r" if extended else b"z\r")

    def _refuse(self, counter: str) -> None:
        self.counters[counter] += 1
        self._reply(_BELL)

    def _reply(self, data: bytes) -> None:
        self._write_host(data)

    # ------------------------------------------------------------------ bus -> host

    def _from_bus(self, msg: can.Message) -> None:
        if self._mode == "closed" or msg.is_error_frame or msg.is_fd:
            self.counters["frames_not_delivered"] += 1
            return
        if msg.is_extended_id:
            head = f"{'R' if msg.is_remote_frame else 'T'}{msg.arbitration_id:08X}{msg.dlc:d}"
        else:
            head = f"{'r' if msg.is_remote_frame else 't'}{msg.arbitration_id:03X}{msg.dlc:d}"
        body = "" if msg.is_remote_frame else bytes(msg.data).hex().upper()
        if self._write_host(f"{head}{body}\r".encode()):
            self.counters["frames_to_host"] += 1

    def _write_host(self, data: bytes) -> bool:
        """Write to the host; False if the pty is gone or stayed full for host_write_timeout."""
        with self._line_lock:
            return self._write_line(data)

    def _write_line(self, data: bytes) -> bool:
        deadline = time.monotonic() + self.host_write_timeout
        view = memoryview(data)
        while view:
            with self._fd_lock:
                fd = self._master
                if fd < 0:
                    return False
                try:
                    written = os.write(fd, view)
                except BlockingIOError:
                    written = 0
                except OSError as exc:
                    log.debug("slcan emulator %s: write to host failed: %s", self.path, exc)
                    return False
            view = view[written:]
            if view:
                if time.monotonic() >= deadline:
                    self.counters["host_overruns"] += 1
                    return False
                time.sleep(0.001)  # the host is not reading: give it a moment, lock released
        return True
