"""systemd readiness and watchdog notifications (sd_notify), dependency-free.

Under a ``Type=notify`` unit systemd passes the path of a datagram socket in ``NOTIFY_SOCKET``;
the service tells it ``READY=1`` once it has activated, ``STATUS=…`` with its lifecycle state,
``WATCHDOG=1`` from the control loop (so that a hung loop, not only a dead process, is caught),
``RELOADING=1`` and ``STOPPING=1``. Outside systemd there is no ``NOTIFY_SOCKET`` and every
call here does nothing.

A notifier never raises and never blocks the caller: datagrams are sent non-blocking, and a
failure (socket gone, queue full) is logged at DEBUG and reported as False. Losing a
``WATCHDOG=1`` is harmless because the next one follows within half the watchdog period.

The environment is read once, when the notifier is created, and — unless told otherwise —
``NOTIFY_SOCKET``, ``WATCHDOG_USEC`` and ``WATCHDOG_PID`` are removed from ``os.environ`` so that
child processes (a twin, a helper) neither talk to systemd in the daemon's name nor believe the
daemon's watchdog is theirs.
"""

from __future__ import annotations

import logging
import os
import socket
import time
from collections.abc import MutableMapping
from types import TracebackType

log = logging.getLogger(__name__)

#: Environment variables systemd sets for a notify service with a watchdog.
NOTIFY_SOCKET = "NOTIFY_SOCKET"
WATCHDOG_USEC = "WATCHDOG_USEC"
WATCHDOG_PID = "WATCHDOG_PID"


def _socket_address(value: str) -> str | None:
    """The AF_UNIX address for a ``NOTIFY_SOCKET`` value, None if it is not one we can use."""
    if value.startswith("@") and len(value) > 1:
        return "\0" + value[1:]  # abstract namespace
    if value.startswith("/"):
        return value
    return None  # e.g. vsock:CID:PORT (systemd 254+ for VMs): not used on a robot


class SystemdNotifier:
    """Talks to the service manager over ``NOTIFY_SOCKET``; does nothing without one.

    ``environ`` is the environment to read (``os.environ`` by default). With
    ``unset_environment`` (the default) the notification and watchdog variables are removed from
    it after reading, so that children do not inherit them.
    """

    __slots__ = ("_address", "_last_ping", "_socket", "_watchdog_pid", "_watchdog_usec")

    def __init__(
        self,
        environ: MutableMapping[str, str] | None = None,
        *,
        unset_environment: bool = True,
    ) -> None:
        env: MutableMapping[str, str] = os.environ if environ is None else environ
        raw_socket = env.get(NOTIFY_SOCKET)
        self._watchdog_usec = env.get(WATCHDOG_USEC)
        self._watchdog_pid = env.get(WATCHDOG_PID)
        if unset_environment:
            for name in (NOTIFY_SOCKET, WATCHDOG_USEC, WATCHDOG_PID):
                env.pop(name, None)
        self._address: str | None = None
        if raw_socket:
            self._address = _socket_address(raw_socket)
            if self._address is None:
                log.debug("sd_notify: unsupported NOTIFY_SOCKET %r, notifications off", raw_socket)
        self._socket: socket.socket | None = None
        self._last_ping: float | None = None

    # -- state -------------------------------------------------------------------------------

    @property
    def enabled(self) -> bool:
        """Whether there is a service manager to notify."""
        return self._address is not None

    def watchdog_timeout(self) -> float | None:
        """systemd's ``WatchdogSec`` for this process in seconds, None without a watchdog.

        ``WATCHDOG_PID``, when set, must be this process: a child that inherited the variables
        is not the one being watched.
        """
        if self._watchdog_usec is None:
            return None
        try:
            usec = int(self._watchdog_usec)
        except ValueError:
            log.debug("sd_notify: ignoring WATCHDOG_USEC=%r", self._watchdog_usec)
            return None
        if usec <= 0:
            return None
        if self._watchdog_pid is not None:
            try:
                pid = int(self._watchdog_pid)
            except ValueError:
                log.debug("sd_notify: ignoring WATCHDOG_PID=%r", self._watchdog_pid)
                return None
            if pid != os.getpid():
                return None
        return usec / 1_000_000

    def watchdog_period(self) -> float | None:
        """How often to send ``WATCHDOG=1`` (half of ``WatchdogSec``), None without a watchdog."""
        timeout = self.watchdog_timeout()
        return None if timeout is None else timeout / 2

    # -- messages ----------------------------------------------------------------------------

    def notify(self, *assignments: str) -> bool:
        """Send one datagram of ``KEY=value`` lines; True if it was handed to the socket."""
        if self._address is None or not assignments:
            return False
        try:
            payload = "\n".join(assignments).encode("utf-8")
            if self._socket is None:
                self._socket = socket.socket(
                    socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC
                )
                self._socket.setblocking(False)
            self._socket.sendto(payload, self._address)
        except (OSError, ValueError) as exc:
            log.debug("sd_notify: %s not sent: %s", assignments[0].split("=", 1)[0], exc)
            return False
        return True

    def ready(self, status: str | None = None) -> bool:
        """Start-up is complete (``READY=1``), optionally with a status line."""
        if status is None:
            return self.notify("READY=1")
        return self.notify("READY=1", _status_line(status))

    def status(self, text: str) -> bool:
        """A one-line human-readable state, shown by ``systemctl status``."""
        return self.notify(_status_line(text))

    def stopping(self, status: str | None = None) -> bool:
        """Shutdown has begun (``STOPPING=1``)."""
        if status is None:
            return self.notify("STOPPING=1")
        return self.notify("STOPPING=1", _status_line(status))

    def reloading(self) -> bool:
        """A configuration reload has begun; send :meth:`ready` when it is done.

        Carries ``MONOTONIC_USEC``, which ``Type=notify-reload`` (systemd 253+) requires.
        """
        usec = time.clock_gettime_ns(time.CLOCK_MONOTONIC) // 1000
        return self.notify("RELOADING=1", f"MONOTONIC_USEC={usec}")

    def extend_timeout(self, seconds: float) -> bool:
        """Ask for ``seconds`` more before the start or stop timeout fires."""
        return self.notify(f"EXTEND_TIMEOUT_USEC={max(0, round(seconds * 1_000_000))}")

    def watchdog(self) -> bool:
        """Ping the watchdog (``WATCHDOG=1``) now."""
        return self.notify("WATCHDOG=1")

    def watchdog_tick(self, now: float) -> bool:
        """Ping the watchdog if a :meth:`watchdog_period` has passed since the last ping.

        Meant to be called every control period with the loop's monotonic time: it sends at
        most one datagram per period instead of one per cycle. True when a ping was sent.
        """
        period = self.watchdog_period()
        if period is None or self._address is None:
            return False
        if self._last_ping is not None and now - self._last_ping < period:
            return False
        self._last_ping = now
        return self.watchdog()

    # -- lifetime ----------------------------------------------------------------------------

    def close(self) -> None:
        """Close the socket; safe to call twice. Later messages reopen it."""
        if self._socket is not None:
            self._socket.close()
            self._socket = None

    def __enter__(self) -> SystemdNotifier:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def __repr__(self) -> str:
        where = "off" if self._address is None else repr(self._address.replace("\0", "@", 1))
        return f"SystemdNotifier({where}, watchdog_period={self.watchdog_period()})"


def _status_line(text: str) -> str:
    # A newline would start a new assignment in the datagram.
    return "STATUS=" + " ".join(text.splitlines())
