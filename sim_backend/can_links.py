"""CAN links between the daemon's driver and the emulated ODrives: factories for tests and the twin.

Each factory gives two things: the ``can_kwargs`` the driver passes to ``can.Bus`` (so the
driver opens its bus exactly as it would on a robot), and a bus of its own for the emulators.

- :func:`virtual_link`: python-can ``virtual`` channel, in-process only (fastest);
- :func:`slcan_pty_link`: the driver uses python-can's real ``slcan`` interface on a pty served by
  :class:`~hubotd.sim_backend.slcan.SlcanEmulator`, which bridges to a ``virtual`` channel;
- :func:`vcan_link`: SocketCAN ``vcan0``, where the kernel has it (:func:`vcan_available`).

python-can's UDP multicast interface is never used: it sends to a multicast group on the
network, not to loopback.
"""

from __future__ import annotations

import socket
import threading
import uuid
from typing import Any

import can

from hubotd.sim_backend.slcan import SlcanEmulator

__all__ = ["SlcanPtyLink", "slcan_pty_link", "vcan_available", "vcan_link", "virtual_link"]


def _unique_channel() -> str:
    return f"hubotd-can-{uuid.uuid4().hex[:12]}"


def virtual_link(channel: str | None = None) -> tuple[dict[str, Any], can.BusABC]:
    """``(driver can_kwargs, emulator bus)`` on the ``virtual`` channel (a fresh one if None).

    The caller shuts the emulator bus down.
    """
    name = channel or _unique_channel()
    return {"interface": "virtual", "channel": name}, can.Bus(interface="virtual", channel=name)


def vcan_link(channel: str = "vcan0") -> tuple[dict[str, Any], can.BusABC]:
    """``(driver can_kwargs, emulator bus)`` on SocketCAN ``channel``; the caller closes the bus."""
    return {"interface": "socketcan", "channel": channel}, can.Bus(
        interface="socketcan", channel=channel
    )


def vcan_available(channel: str = "vcan0") -> bool:
    """Whether a SocketCAN raw socket can be bound to ``channel`` here."""
    if not hasattr(socket, "AF_CAN"):
        return False
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError:
        return False
    try:
        sock.bind((channel,))
    except OSError:
        return False
    finally:
        sock.close()
    return True


class SlcanPtyLink:
    """An slcan adapter emulated on a pty, bridged to a fresh ``virtual`` channel.

    :attr:`driver_kwargs` open the pty with python-can's ``slcan`` interface; :attr:`emulator_bus`
    is where the emulated ODrives attach; :attr:`emulator` is the
    :class:`~hubotd.sim_backend.slcan.SlcanEmulator` (for its fault knobs). :meth:`close` is
    idempotent.
    """

    def __init__(self, bitrate: int = 1_000_000) -> None:
        channel = _unique_channel()
        self._bridge_bus = can.Bus(interface="virtual", channel=channel)
        self.emulator_bus = can.Bus(interface="virtual", channel=channel)
        self.emulator = SlcanEmulator(self._bridge_bus)
        self.emulator.start()
        self.driver_kwargs: dict[str, Any] = {
            "interface": "slcan",
            "channel": self.emulator.path,
            "bitrate": bitrate,
            "sleep_after_open": 0,  # python-can sleeps 2 s after opening by default
        }
        self._closed = False
        self._lock = threading.Lock()

    def close(self, timeout: float = 1.0) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self.emulator.stop(timeout)
        self._bridge_bus.shutdown()
        self.emulator_bus.shutdown()

    def __enter__(self) -> SlcanPtyLink:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def slcan_pty_link(bitrate: int = 1_000_000) -> SlcanPtyLink:
    """A started :class:`SlcanPtyLink`."""
    return SlcanPtyLink(bitrate)
