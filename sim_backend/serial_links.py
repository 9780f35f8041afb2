"""Byte links between a serial master and an emulated bus: in-memory pairs and pseudo-terminals.

An emulated Dynamixel bus (``sim_backend/dynamixel.py``) sits on the device end of a link; the
driver under test, the official SDK, or a separate process sits on the other. Two kinds:

- :func:`memory_serial_pair`: two in-process ends that behave like the subset of pyserial's
  ``serial.Serial`` a driver uses (``read`` honouring ``timeout`` exactly like pyserial,
  ``write``, ``in_waiting``, buffer resets, ``close``). Fast and deterministic, no file
  descriptors.
- :class:`PtyLink`: a raw pseudo-terminal. Its :attr:`PtyLink.path` opens like a real serial
  port (pyserial, dynamixel-sdk, another process); :attr:`PtyLink.device` is the emulator's end,
  with the same duck-typed API as a memory end. A pty carries no signal, so bytes pass whatever
  baud rate the client sets; but the client's rate is readable from the device end
  (:meth:`PtyPort.line_baudrate`), which lets an emulated bus answer only at the rate its
  devices are set to, as a real bus does. An in-memory end has no line rate: its devices answer
  at any.

Both ends are thread-safe (one reader and one writer thread at a time each) and never
busy-wait: readers sleep on a condition variable or in ``select``.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import select
import struct
import termios
import threading
import time
import tty
from collections.abc import Callable
from types import TracebackType
from typing import Protocol

import serial


class BytePort(Protocol):
    """What the emulated bus needs of its end of a link (a subset of ``serial.Serial``)."""

    timeout: float | None

    @property
    def in_waiting(self) -> int: ...

    def read(self, size: int = 1) -> bytes: ...

    def write(self, data: bytes) -> int: ...


#: The rate a new :class:`PtyLink` starts at, before a client sets its own: the rate of Hubot's
#: Dynamixel bus (docs/design.md §2). A fresh pty is at 38400 bit/s, which is no Dynamixel X
#: rate, so a client that opens the path without setting one (``os.open``) would reach nobody.
PTY_DEFAULT_BAUDRATE = 1_000_000

#: Linux's TCGETS2 ioctl, ``_IOR('T', 0x2A, struct termios2)``: the numeric speeds of a tty,
#: including those outside the Bxxx constants (4.5 Mbit/s is set through BOTHER, and tcgetattr
#: only reports BOTHER for it). The value of the generic ioctl encoding (x86, ARM, RISC-V), the
#: one pyserial uses; elsewhere the ioctl fails and :meth:`PtyPort.line_baudrate` falls back to
#: tcgetattr. struct termios2: four tcflag_t, c_line, c_cc[19], then c_ispeed and c_ospeed.
_TCGETS2 = 0x802C542A
_TERMIOS2 = struct.Struct("=4IB19sII")
#: Bxxx constant -> bit/s, for the tcgetattr fallback.
_SPEED_CONSTANTS = {
    getattr(termios, name): int(name[1:])
    for name in dir(termios)
    if name[:1] == "B" and name[1:].isdigit() and int(name[1:]) > 0
}
_SPEED_CODES = {rate: code for code, rate in _SPEED_CONSTANTS.items()}


def _deadline(timeout: float | None) -> float | None:
    return None if timeout is None else time.monotonic() + max(0.0, timeout)


def _remaining(deadline: float | None) -> float | None:
    return None if deadline is None else max(0.0, deadline - time.monotonic())


# --------------------------------------------------------------------------- in-memory pair


class _Pipe:
    """One direction of a memory link: a byte buffer and the condition its reader sleeps on."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.cond = threading.Condition()
        #: Called in the writer's thread after each write (an inline device, see
        #: :meth:`MemorySerial.serve_inline`).
        self.on_write: Callable[[], None] | None = None


class MemorySerial:
    """One end of an in-memory serial link; duck-types the parts of ``serial.Serial`` in use.

    ``read(size)`` follows pyserial: ``timeout=None`` blocks until ``size`` bytes arrived,
    ``timeout=0`` returns what is there, ``timeout=t`` waits up to ``t`` seconds for ``size``
    bytes and returns what arrived. Writes land in the peer's input at once (no baud-rate
    pacing). Writing to an end whose peer is closed loses the bytes, like an unplugged cable.
    """

    def __init__(
        self,
        rx: _Pipe,
        tx: _Pipe,
        port: str,
        *,
        timeout: float | None = None,
        baudrate: int = 1_000_000,
    ) -> None:
        self._rx = rx
        self._tx = tx
        self.port = port
        self.name = port
        self.timeout = timeout
        self.write_timeout: float | None = None
        self.baudrate = baudrate
        self._open = True
        self.peer: MemorySerial | None = None

    def __repr__(self) -> str:
        state = "open" if self._open else "closed"
        return f"<MemorySerial {self.port} {state}>"

    @property
    def is_open(self) -> bool:
        return self._open

    def _check_open(self) -> None:
        if not self._open:
            raise serial.SerialException(f"{self.port}: port is closed")

    @property
    def in_waiting(self) -> int:
        self._check_open()
        with self._rx.cond:
            return len(self._rx.buf)

    def read(self, size: int = 1) -> bytes:
        self._check_open()
        if size <= 0:
            return b""
        deadline = _deadline(self.timeout)
        rx = self._rx
        with rx.cond:
            while len(rx.buf) < size and self._open:
                remaining = _remaining(deadline)
                if remaining == 0.0:
                    break
                rx.cond.wait(remaining)
            if not self._open:
                raise serial.SerialException(f"{self.port}: port closed during read")
            out = bytes(rx.buf[:size])
            del rx.buf[:size]
            return out

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._check_open()
        data = bytes(data)
        peer_open = self.peer is None or self.peer.is_open
        with self._tx.cond:
            if peer_open:
                self._tx.buf += data
                self._tx.cond.notify_all()
        hook = self._tx.on_write
        if hook is not None and peer_open:
            hook()  # an inline device answers now, in this thread: the reply is there at once
        return len(data)

    def serve_inline(self, handler: Callable[[], None] | None) -> None:
        """Call ``handler`` in the peer's thread right after each of the peer's writes.

        For a device emulated without a thread (lockstep): the master's write runs the device,
        whose reply is in the master's input before ``write`` returns. ``None`` undoes it.
        """
        self._rx.on_write = handler

    def reset_input_buffer(self) -> None:
        self._check_open()
        with self._rx.cond:
            self._rx.buf.clear()

    def reset_output_buffer(self) -> None:
        # Writes are delivered at once, so nothing is ever waiting to go out.
        self._check_open()

    def flush(self) -> None:
        self._check_open()

    def close(self) -> None:
        """Close this end; a reader blocked in :meth:`read` wakes and gets SerialException."""
        with self._rx.cond:
            self._open = False
            self._rx.cond.notify_all()

    def __enter__(self) -> MemorySerial:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def memory_serial_pair(
    name: str = "memory", *, timeout: float | None = None
) -> tuple[MemorySerial, MemorySerial]:
    """Two connected in-memory ends: what one writes, the other reads. Ports ``name://a|b``."""
    a_to_b, b_to_a = _Pipe(), _Pipe()
    a = MemorySerial(b_to_a, a_to_b, f"{name}://a", timeout=timeout)
    b = MemorySerial(a_to_b, b_to_a, f"{name}://b", timeout=timeout)
    a.peer, b.peer = b, a
    return a, b


# --------------------------------------------------------------------------- pseudo-terminal


class PtyPort:
    """The device (master) end of a :class:`PtyLink`, with the same API as :class:`MemorySerial`.

    Reads wait in ``select`` (with a wake-up pipe so :meth:`close` interrupts a blocked read);
    writes push every byte, waiting for room when the pty buffer is full, up to
    ``write_timeout`` seconds (then ``serial.SerialTimeoutException``).
    """

    def __init__(self, fd: int, port: str, *, timeout: float | None = None) -> None:
        self._fd = fd
        self.port = port
        self.name = port
        self.timeout = timeout
        # Bounded by default so an emulator thread never hangs on a client that stopped reading.
        self.write_timeout: float | None = 1.0
        self.baudrate = 1_000_000
        self._buf = bytearray()
        self._lock = threading.Lock()
        self._open = True
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)

    def __repr__(self) -> str:
        return f"<PtyPort {self.port} {'open' if self._open else 'closed'}>"

    @property
    def is_open(self) -> bool:
        return self._open

    def _check_open(self) -> None:
        if not self._open:
            raise serial.SerialException(f"{self.port}: port is closed")

    def _drain_fd(self) -> None:
        """Move whatever the kernel holds into our buffer, without blocking."""
        while True:
            try:
                chunk = os.read(self._fd, 65536)
            except BlockingIOError:
                return
            except OSError:
                # EIO would mean every slave fd is closed; the link keeps one open, so this is
                # only reachable after close(). Treat as "no data".
                return
            if not chunk:
                return
            self._buf += chunk

    @property
    def in_waiting(self) -> int:
        self._check_open()
        with self._lock:
            self._drain_fd()
            return len(self._buf)

    def read(self, size: int = 1) -> bytes:
        self._check_open()
        if size <= 0:
            return b""
        deadline = _deadline(self.timeout)
        with self._lock:
            while True:
                self._drain_fd()
                if len(self._buf) >= size:
                    break
                remaining = _remaining(deadline)
                if remaining == 0.0:
                    break
                readable, _, _ = select.select([self._fd, self._wake_r], [], [], remaining)
                if not self._open:
                    raise serial.SerialException(f"{self.port}: port closed during read")
                if self._wake_r in readable:  # close() or a spurious wake: just re-check
                    with contextlib.suppress(OSError):
                        os.read(self._wake_r, 64)
            out = bytes(self._buf[:size])
            del self._buf[:size]
            return out

    def write(self, data: bytes | bytearray | memoryview) -> int:
        self._check_open()
        view = memoryview(bytes(data))
        deadline = _deadline(self.write_timeout)
        sent = 0
        while sent < len(view):
            try:
                sent += os.write(self._fd, view[sent:])
                continue
            except BlockingIOError:
                pass
            remaining = _remaining(deadline)
            if remaining == 0.0:
                raise serial.SerialTimeoutException(
                    f"{self.port}: write timed out after {sent} of {len(view)} bytes "
                    "(is the other end reading?)"
                )
            select.select([], [self._fd], [], remaining)
            self._check_open()
        return sent

    def line_baudrate(self) -> int | None:
        """The baud rate, in bit/s, the client has set on its end of the pty; None if unknown.

        Both ends of a pty share one termios, so the master reads what the client set (pyserial's
        ``baudrate``, the SDK's ``setBaudRate``). The client's output speed is returned: it is
        the rate its packets go out at; pyserial and the SDK always set both speeds equal.
        """
        try:
            buf = bytearray(_TERMIOS2.size)
            fcntl.ioctl(self._fd, _TCGETS2, buf, True)
            return int(_TERMIOS2.unpack(buf)[-1])
        except OSError:
            pass  # no TCGETS2 here (another ioctl encoding), or the fd is gone
        try:
            speed = termios.tcgetattr(self._fd)[5]
        except (OSError, termios.error):
            return None
        return _SPEED_CONSTANTS.get(speed)

    def reset_input_buffer(self) -> None:
        self._check_open()
        with self._lock:
            self._drain_fd()
            self._buf.clear()

    def reset_output_buffer(self) -> None:
        # Writes go straight to the kernel; what is there already belongs to the client.
        self._check_open()

    def flush(self) -> None:
        self._check_open()

    def close(self) -> None:
        """Mark closed and wake a blocked reader. The fd itself belongs to the :class:`PtyLink`."""
        if not self._open:
            return
        self._open = False
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def release(self, *fds: int) -> None:
        """After :meth:`close`: close ``fds`` (its link's, the one this port reads among them)
        once no reader is inside :meth:`read`, then the port's own wake-up pipe."""
        # Under the lock: a reader still inside read() finishes before its fd goes.
        with self._lock:
            for fd in fds:
                with contextlib.suppress(OSError):
                    os.close(fd)
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)


class PtyLink:
    """A raw pseudo-terminal: :attr:`path` for the client, :attr:`device` for the emulator.

    Both sides are put in raw mode (no echo, no line editing, all 256 byte values pass), at
    :data:`PTY_DEFAULT_BAUDRATE` until the client sets its own rate. The link keeps its own
    slave fd open for its whole life: otherwise, each time the client closes the port, the
    master would see EIO/HUP until the client reopened it (and the rate the client set stays
    until a client sets another, as on a serial adapter).
    """

    def __init__(self, *, timeout: float | None = None) -> None:
        master, slave = os.openpty()
        try:
            tty.setraw(master)
            tty.setraw(slave)
            attrs = termios.tcgetattr(slave)
            attrs[4] = attrs[5] = _SPEED_CODES[PTY_DEFAULT_BAUDRATE]
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
            os.set_blocking(master, False)
            self.path: str = os.ttyname(slave)
        except BaseException:
            os.close(master)
            os.close(slave)
            raise
        self._master = master
        self._slave = slave
        self.device = PtyPort(master, f"pty-master:{self.path}", timeout=timeout)
        self._closed = False

    def __repr__(self) -> str:
        return f"<PtyLink {self.path} {'closed' if self._closed else 'open'}>"

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Close the device end and both fds. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self.device.close()
        self.device.release(self._master, self._slave)

    def __enter__(self) -> PtyLink:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
