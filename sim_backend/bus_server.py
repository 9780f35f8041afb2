"""What every emulated serial bus does the same way, whatever the protocol on it: serve a byte
port on a thread or inline, pace the servos' polls, and write the replies.

A protocol's bus emulator (``sim_backend/dynamixel.py``, ``sim_backend/feetech.py``) subclasses
:class:`SerialBusServer` and gives :meth:`~SerialBusServer._process` (bytes in, the replies with
the return delay before each out) and :meth:`~SerialBusServer.poll`. The serving is here:

- :meth:`~SerialBusServer.start`: a thread reads the port with a short timeout (so it can stop
  and poll), hands each chunk to ``_process`` at the line rate the port had then (a pty's
  ``line_baudrate``, the rate its client set; None where the port has none), sleeps each return
  delay (``honour_return_delay``) and writes the replies; every ``poll_interval`` seconds it
  polls the servos;
- :meth:`~SerialBusServer.start_inline`: an in-memory port served in the master's own thread,
  each write handled before it returns (lockstep: no thread, no delay slept, no periodic poll);
- :meth:`~SerialBusServer.process`: the same work on bytes given, with no port at all.

A port that goes away ends the serving (:attr:`~SerialBusServer.error` says why); a reply the
client stopped reading is lost and counted (``write_errors``), as on a bus.
"""

from __future__ import annotations

import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable
from types import TracebackType
from typing import Generic, Protocol, Self, TypeVar

import serial

from hubotd.sim_backend.serial_links import BytePort

__all__ = ["SerialBusServer"]


class _Servo(Protocol):
    @property
    def id(self) -> int: ...


class _Counts(Protocol):
    """The counters the serving keeps in a bus's stats."""

    write_errors: int
    replies_sent: int


ServoT = TypeVar("ServoT", bound=_Servo)


class SerialBusServer(ABC, Generic[ServoT]):
    """The serving of one emulated bus of ``servos`` on ``port`` (see the module docstring)."""

    _stats: _Counts

    def __init__(
        self,
        port: BytePort,
        servos: Iterable[ServoT],
        *,
        poll_interval: float,
        honour_return_delay: bool,
        sleep: Callable[[float], None],
        name: str,
    ) -> None:
        if not 0 < poll_interval <= 0.005:
            raise ValueError(f"poll_interval {poll_interval!r}: expected 0 < interval <= 0.005 s")
        self.port = port
        self.servos: list[ServoT] = list(servos)
        self.poll_interval = poll_interval
        self.honour_return_delay = honour_return_delay
        self.name = name
        self._sleep = sleep
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._inline = False
        #: The exception that ended the serving (the port closed under it), if any.
        self.error: BaseException | None = None
        #: s every request's replies wait before the first is written, as a USB-serial
        #: adapter's latency timer holds them (the twin's ``latency:MS`` fault; the thread
        #: serving only: lockstep serves inline, with no time to wait in).
        self.latency_s = 0.0

    @abstractmethod
    def _process(self, data: bytes, baud: int | None = None) -> list[tuple[float, bytes]]:
        """Handle the packets in ``data``, received at line rate ``baud`` (None: the port has
        no rate): the replies, each with the seconds to wait before it."""

    @abstractmethod
    def poll(self) -> None:
        """Poll every servo now (what runs on its own clock: protections, watchdogs)."""

    def __repr__(self) -> str:
        ids = [s.id for s in self.servos]
        return f"<{type(self).__name__} {self.name} ids={ids} running={self.running}>"

    @property
    def running(self) -> bool:
        return self._inline or (self._thread is not None and self._thread.is_alive())

    def servo(self, servo_id: int) -> ServoT:
        for s in self.servos:
            if s.id == servo_id:
                return s
        raise KeyError(f"no emulated servo with id {servo_id} on {self.name}")

    def start(self) -> Self:
        if self.running:
            raise RuntimeError(f"{self.name} is already running")
        self._stop.clear()
        self.error = None
        self.port.timeout = self.poll_interval  # the read timeout paces stop checks and polls
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        return self

    def start_inline(self) -> Self:
        """Serve an in-memory port without a thread: each write of the master is handled in
        the master's thread before the write returns. ``stop()`` ends it."""
        if self.running:
            raise RuntimeError(f"{self.name} is already running")
        serve = getattr(self.port, "serve_inline", None)
        if serve is None:
            raise TypeError(f"{self.name}: port {self.port!r} cannot be served inline")
        self.error = None
        self.port.timeout = 0  # read what is there: the whole packet is, when the hook runs
        serve(self._serve_pending)
        self._inline = True
        return self

    def stop(self, timeout: float = 1.0) -> bool:
        """Stop serving; True once the thread has ended. Idempotent, bounded by ``timeout``."""
        if self._inline:
            serve = getattr(self.port, "serve_inline", None)
            if serve is not None:
                serve(None)
            self._inline = False
        self._stop.set()
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout)
        if thread.is_alive():
            return False
        self._thread = None
        return True

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.stop()

    def process(self, data: bytes) -> list[bytes]:
        """Feed received bytes; return the replies the bus would send (no delays, no I/O)."""
        return [chunk for _, chunk in self._process(data)]

    # ------------------------------------------------------------------ serving

    def _serve_pending(self) -> None:
        port = self.port
        try:
            waiting = port.in_waiting
            if not waiting:
                return
            data = port.read(waiting)
        except OSError as exc:  # the port closed under us
            self.error = exc
            return
        for _delay, chunk in self._process(data):
            if not self._send(chunk):
                return

    def _run(self) -> None:
        port = self.port
        line_baudrate: Callable[[], int | None] | None = getattr(port, "line_baudrate", None)
        next_poll = 0.0
        while not self._stop.is_set():
            try:
                data = port.read(1)
                if data:
                    waiting = port.in_waiting
                    if waiting:
                        data += port.read(waiting)
            except OSError as exc:  # serial.SerialException included: the port went away
                self.error = exc
                return
            if data:
                # Sampled now: the client sets its rate before it writes and keeps it until the
                # replies are in (or it gave up on them), so this is the rate the bytes came at.
                baud = None if line_baudrate is None else line_baudrate()
                replies = self._process(data, baud)
                if replies and self.latency_s > 0:
                    self._sleep(self.latency_s)
                for delay, chunk in replies:
                    if delay > 0 and self.honour_return_delay:
                        self._sleep(delay)
                    if not self._send(chunk):
                        return
            now = time.monotonic()
            if now >= next_poll:
                self.poll()
                next_poll = now + self.poll_interval

    def _send(self, chunk: bytes) -> bool:
        """Write one reply; False when the port is gone and serving must end."""
        try:
            self.port.write(chunk)
        except serial.SerialTimeoutException:  # the client stopped reading: the reply is lost
            self._stats.write_errors += 1
            return True
        except OSError as exc:
            self.error = exc
            return False
        self._stats.replies_sent += 1
        return True
