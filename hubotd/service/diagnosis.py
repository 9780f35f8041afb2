"""What is wrong, in words: the daemon's health turned into diagnostics a user can act on.

``state/health`` has carried counters and figures (the loop's rate, each bus's exchanges,
timeouts and damaged packets, each servo's voltage and hardware error bits); a user who sees
``timeouts: 4312`` still has to know what it means. :func:`diagnose` reads two health reports a
second or so apart and says, for each problem it finds, a ``code``, a ``level`` ("warning" or
"error") and a ``message`` that names the part, the figure and what to do:

- ``loop_overrun``: the loop does not hold its rate, and which bus takes the time;
- ``slow_link``: a serial bus's round trip is ms longer than its bytes take on the wire (a
  USB-serial adapter's latency timer: 16 ms by default on FTDI chips);
- ``bus_errors``: too many of a bus's exchanges failed since the last report (timeouts,
  damaged packets);
- ``brownout``: a servo's supply below its model's limit;
- ``overload``: a servo's overload bit (a blocked or overloaded horn).

Pure: the inputs are the health reports as dicts (``hubotd.api.server``'s ``state/health``
payload), so the rules are tested on crafted reports and the daemon's thread only calls them.
The thresholds are :class:`DiagnosisParams`, each with its reason.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

WARNING = "warning"
ERROR = "error"


@dataclass(frozen=True, slots=True)
class DiagnosisParams:
    """When a figure is a problem (the papers say nothing of it; each value has its reason)."""

    # The loop below this share of its target rate: a 100 Hz loop at 95 Hz loses one period in
    # twenty, which a person does not see and the watchdogs tolerate; below, motions slow down.
    min_rate_share: float = 0.95
    # A serial round trip this many ms longer than its bytes take on the wire is a slow link: an
    # adapter at a 1 ms latency timer adds about 1 ms, one at FTDI's default 16 ms. (The excess,
    # not a ratio: the exchanges' sizes differ, and at 57,600 baud the bytes alone take long.)
    slow_link_ms: float = 2.0
    # Failed exchanges (timeouts, damaged replies) above this share of a bus's exchanges since
    # the last report: 0.5 % is a few per second on a 100 Hz bus of one sync read, more than a
    # good cable shows (none in hours on the bench) and what a 1 m unshielded TTL cable beside a
    # motor does.
    max_error_share: float = 0.005
    # The exchanges a share needs before it is judged: fewer say too little.
    min_exchanges: int = 50

    def __post_init__(self) -> None:
        if not 0.0 < self.min_rate_share <= 1.0:
            raise ValueError(f"min_rate_share {self.min_rate_share}: expected 0 < share <= 1")
        if not self.slow_link_ms > 0.0:
            raise ValueError(f"slow_link_ms {self.slow_link_ms}: expected a time > 0 ms")
        if not 0.0 < self.max_error_share < 1.0:
            raise ValueError(f"max_error_share {self.max_error_share}: expected 0 < share < 1")
        if isinstance(self.min_exchanges, bool) or self.min_exchanges < 1:
            raise ValueError(f"min_exchanges {self.min_exchanges!r}: expected an integer >= 1")


#: The counters of a serial bus that are failed exchanges (hubotd.drivers.serial_transport's and
#: the parsers'): a reply that never came, or one that came damaged.
_FAILURES = ("timeouts", "crc_errors", "checksum_errors", "length_errors", "truncated_packets")


def diagnose(
    health: Mapping[str, Any],
    previous: Mapping[str, Any] | None = None,
    params: DiagnosisParams | None = None,
    latency_timer: Callable[[str], int | None] | None = None,
) -> list[dict[str, str]]:
    """The problems ``health`` shows (against ``previous``, the report before it, for the rates
    of the counters), each ``{"code", "level", "message"}``, most severe first.
    ``latency_timer(port)`` gives a USB-serial adapter's latency timer in ms (None: not one)."""
    p = params or DiagnosisParams()
    out: list[dict[str, str]] = []
    out += _loop(health, p)
    buses = health.get("buses") or {}
    before = (previous or {}).get("buses") or {}
    for name, bus in buses.items():
        if not isinstance(bus, Mapping):
            continue
        out += _slow_link(name, bus, p, latency_timer or usb_latency_timer)
        out += _bus_errors(name, bus, before.get(name), p)
    out += _servos(health.get("joints") or {})
    out.sort(key=lambda d: (d["level"] != ERROR, d["code"]))
    return out


def _loop(health: Mapping[str, Any], p: DiagnosisParams) -> list[dict[str, str]]:
    loop = health.get("loop") or {}
    rate, target = loop.get("rate_hz"), loop.get("target_hz")
    if not _number(rate) or not _number(target) or target <= 0 or rate >= p.min_rate_share * target:
        return []
    if health.get("state") not in ("running", "estopped"):
        return []  # starting or stopping: the rate is not the loop's own
    period_ms = 1000.0 / target
    takes = []
    for name, bus in (health.get("buses") or {}).items():
        ms = bus.get("cycle_ms") if isinstance(bus, Mapping) else None
        if _number(ms):
            takes.append((ms, name))
    takes.sort(reverse=True)
    where = ""
    if takes:
        parts = [f"bus {n} {ms:.1f} ms ({100 * ms / period_ms:.0f} %)" for ms, n in takes]
        where = f"; each cycle: {', '.join(parts)} of the {period_ms:.0f} ms period"
        if takes[0][0] > 0.5 * period_ms:
            where += f": bus {takes[0][1]} takes the time"
    return [
        _say(
            "loop_overrun",
            WARNING,
            f"the loop runs at {rate:.0f} Hz of its {target:.0f} Hz{where}. A slower declared "
            f"rate ([control] rate_hz) that the buses can hold moves the arm more evenly",
        )
    ]


def _slow_link(
    name: str,
    bus: Mapping[str, Any],
    p: DiagnosisParams,
    latency_timer: Callable[[str], int | None],
) -> list[dict[str, str]]:
    trip, wire = bus.get("round_trip_ms"), bus.get("wire_ms")
    if not _number(trip) or not _number(wire):
        return []
    if trip - wire < p.slow_link_ms:
        return []
    port = bus.get("port")
    fix = "a USB-serial adapter's latency timer (16 ms by default on FTDI chips) is the usual cause"
    if isinstance(port, str):
        timer = latency_timer(port)
        if timer is not None:
            device = Path(port).resolve().name
            fix = (
                f"{port} is a USB-serial adapter with a {timer} ms latency timer: set it to 1 "
                f"(the udev rule systemd/99-hubot-u2d2.rules, or echo 1 > "
                f"/sys/bus/usb-serial/devices/{device}/latency_timer)"
            )
    return [
        _say(
            "slow_link",
            WARNING,
            f"bus {name}: a round trip takes {trip:.1f} ms for {wire:.2f} ms of bytes on the "
            f"wire: {fix}",
        )
    ]


def _bus_errors(
    name: str, bus: Mapping[str, Any], before: Any, p: DiagnosisParams
) -> list[dict[str, str]]:
    if not isinstance(before, Mapping):
        return []
    done = _delta(bus, before, "transactions")
    if done < p.min_exchanges:
        return []
    failed = {k: _delta(bus, before, k) for k in _FAILURES}
    total = sum(failed.values())
    if total <= p.max_error_share * done:
        return []
    kinds = ", ".join(f"{k} {n}" for k, n in failed.items() if n)
    return [
        _say(
            "bus_errors",
            WARNING,
            f"bus {name}: {100 * total / done:.1f} % of {done} exchanges failed since the last "
            f"report ({kinds}): check the cable and its connectors, the termination, and that "
            "every device is at the bus's baud rate",
        )
    ]


def _servos(joints: Mapping[str, Any]) -> list[dict[str, str]]:
    out = []
    for name, j in joints.items():
        if not isinstance(j, Mapping):
            continue
        words = j.get("hardware_error") or j.get("error") or []
        words = [w for w in words if isinstance(w, str)] if isinstance(words, list) else []
        volts = j.get("voltage")
        shown = f" at {volts:.1f} V" if _number(volts) else ""
        if any("INPUT_VOLTAGE" in w.upper() or "VOLTAGE" in w.upper() for w in words):
            out.append(
                _say(
                    "brownout",
                    ERROR,
                    f"{name}: its supply is outside the servo's limits{shown}: check the power "
                    "supply, its current limit and the cable (a long thin cable drops volts "
                    "under load)",
                )
            )
        if any("OVERLOAD" in w.upper() for w in words):
            load = j.get("load")
            at = f" (load {load:.0f} %)" if _number(load) else ""
            out.append(
                _say(
                    "overload",
                    ERROR,
                    f"{name}: overload{at}{shown}: the horn is blocked or the load too high for "
                    "it; free it, then cmd/reboot the joint",
                )
            )
    return out


def usb_latency_timer(port: str) -> int | None:
    """The latency timer (ms) of the USB-serial adapter behind ``port`` (a /dev/ttyUSB* device
    or a /dev/serial/by-id link to one), or None when it is not one or cannot be read."""
    try:
        device = Path(port).resolve().name
        text = Path(f"/sys/bus/usb-serial/devices/{device}/latency_timer").read_text()
        return int(text.strip())
    except (OSError, ValueError):
        return None


def _delta(now: Mapping[str, Any], before: Mapping[str, Any], key: str) -> int:
    a, b = now.get(key), before.get(key)
    if not isinstance(a, int) or not isinstance(b, int) or a < b:  # a rebuilt counter restarts
        return 0
    return a - b


def _number(value: object) -> TypeGuard[int | float]:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _say(code: str, level: str, message: str) -> dict[str, str]:
    return {"code": code, "level": level, "message": message}
