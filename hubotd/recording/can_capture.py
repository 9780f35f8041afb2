"""A CAN bus captured into a log file with python-can's writers, listening only
(``hubotd record can``, docs/recording.md).

:func:`refusal` says why an interface is never opened (the network rule), :func:`open_bus` and
:func:`open_log` open the bus and the log, and :func:`capture` hands every frame received to the
log and to :class:`FrameCounts`, which decodes it with the CANSimple codec for the summary,
until a duration has passed or SIGTERM / SIGINT arrives. Nothing is ever sent.
:func:`open_capture` is the three checked in order, each problem in one line. The command line
(``hubotd.cli.hubotd.record``) parses the arguments and prints.
"""

from __future__ import annotations

import signal
import threading
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can

from hubotd.drivers.cansimple import message_to_frame
from hubotd.drivers.errors import BusUnavailableError, ConfigError
from hubotd.protocol import cansimple as cs
from hubotd.recording.recorder import CandumpWriter, wait_until

#: Interfaces refused: the network rule (only loopback is ever a target).
REFUSED_INTERFACES = {"udp_multicast": "it sends every frame to the network (multicast UDP)"}


def refusal(interface: str) -> str | None:
    """Why ``interface`` is never opened, or None if it may be."""
    return REFUSED_INTERFACES.get(interface)


class FrameCounts(can.Listener):
    """Counts what the CANSimple codec makes of each frame (the summary)."""

    def __init__(self) -> None:
        self.seen: Counter[str] = Counter()
        self.undecoded = 0
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        try:
            node, message = cs.decode(message_to_frame(msg))
        except Exception:  # another protocol on the bus, an error frame: counted, not fatal
            self.undecoded += 1
            return
        self.seen[f"node {node} {type(message).__name__}"] += 1

    def summary(self, log: Path) -> dict[str, Any]:
        """The counts as one JSON-ready object, naming the log they were captured into."""
        return {
            "file": str(log),
            "frames": self.frames,
            "undecoded": self.undecoded,
            "seen": dict(sorted(self.seen.items())),
        }


def open_bus(interface: str, channel: str, bitrate: int | None = None) -> can.BusABC:
    """The bus through python-can (which raises many kinds of exception when it cannot)."""
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    return can.Bus(**kwargs)


def open_log(path: Path) -> Any:
    """The writer for ``path``'s suffix (OSError or ValueError if it cannot be made).

    A .log file is candump's format: written by our writer, which gives a remote frame its DLC
    as candump does (python-can's leaves it out); every other suffix is python-can's."""
    return CandumpWriter(path) if Path(path).suffix == ".log" else can.Logger(path)


def open_capture(
    interface: str, channel: str, bitrate: int | None, out: Path, duration: float | None
) -> tuple[can.BusABC, Any]:
    """The bus (:func:`open_bus`) and its log ``out`` (:func:`open_log`) of a capture for
    ``duration`` s, checked in that order: ConfigError, naming the option, for a refused
    interface, a duration not > 0 or a log that cannot be made (the bus is shut again);
    BusUnavailableError for a bus that cannot be opened."""
    refused = refusal(interface)
    if refused is not None:
        raise ConfigError(f"--interface {interface} is refused: {refused}")
    if duration is not None and not duration > 0:
        raise ConfigError(f"--duration {duration}: expected s > 0")
    try:
        bus = open_bus(interface, channel, bitrate)
    except Exception as exc:  # python-can raises many kinds: name the bus and the reason
        raise BusUnavailableError(f"cannot open {interface} {channel}: {exc}") from exc
    try:
        return bus, open_log(out)
    except (OSError, ValueError) as exc:
        bus.shutdown()
        raise ConfigError(f"--out {out}: {exc}") from exc


def capture(
    bus: can.BusABC,
    log: Any,
    *,
    duration: float | None = None,
    started: Callable[[], None] | None = None,
) -> FrameCounts:
    """Hand every frame of ``bus`` to ``log`` until ``duration`` seconds have passed (None: no
    limit) or SIGTERM / SIGINT arrives; ``started`` is called once frames flow. The log is
    stopped and the bus shut down on the way out."""
    decoded = FrameCounts()
    stop = threading.Event()

    def on_signal(_signum: int, _frame: Any) -> None:
        stop.set()

    # Ctrl-C and SIGTERM end the recording cleanly (signals reach the main thread only: a
    # caller running this in another thread stops it with a duration).
    main = threading.current_thread() is threading.main_thread()
    stops = (signal.SIGTERM, signal.SIGINT) if main else ()
    previous = {s: signal.signal(s, on_signal) for s in stops}
    notifier = can.Notifier(bus, [log, decoded], timeout=0.1)
    if started is not None:
        started()
    try:
        wait_until(stop, duration)
    finally:
        notifier.stop()
        log.stop()
        bus.shutdown()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return decoded
