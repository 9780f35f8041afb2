"""Bringing up the ODrives on a CAN bus: scan, clear errors, give a node id, check the watchdog.

The logic of ``hubotd odrive scan|clear-errors|set-node-id|watchdog`` (firmware 0.6.x,
CANSimple), run with the daemon stopped: the daemon is the bus's only other master, and two
masters sending goals to one axis would fight. The bus is opened as the driver opens it, through
the driver's own :class:`~hubotd.drivers.cansimple.CanSimpleTransport`: one reader that runs all
the time the bus is open (an slcan adapter acks every frame sent, and unread acks fill the
port's buffer), the same decoding and node cache, every send and every wait bounded. What is on
the bus is judged by what the ODrives say: their heartbeats, and their answers to RTR queries.

- :func:`scan` lists the nodes whose heartbeats it hears, each with its axis state, its axis
  error in words and, when it answers Get_Version and the Address discovery, its versions and
  serial number.
- :func:`clear_errors` sends Clear_Errors and confirms it by a later heartbeat without error.
- :func:`set_node_id` moves one ODrive to a free node id with the firmware 0.6 Address message
  (0x06, by serial number; firmware 0.5's Set_Axis_Node_ID had that command id with another
  payload) and confirms that heartbeats then come from the new id and not the old one. The
  ODrive keeps the new id until it reboots; ``save`` also sends Reboot with action
  save_configuration (axis IDLE only) so that it keeps it for good.
- :func:`read_watchdog` reads the axis watchdog settings through the endpoints the driver uses,
  and checks those endpoint ids against the ``flat_endpoints.json`` of the ODrive's board and
  firmware when one is given: endpoint ids are build-specific (docs/odrive.md).

What goes wrong is a :class:`~hubotd.drivers.errors.SetupError` in words, and the results come
as JSON-ready data and as the lines a front end shows (:meth:`ScanReport.table`,
:meth:`WatchdogReport.lines`). What an operator types is read here too (:func:`parse_node_id`,
:func:`parse_bitrate`, :func:`parse_interface`: ValueError in words), since the ranges are the
bus's. The command line (``hubotd.cli.hubotd.odrive``) parses the arguments and prints.
"""

from __future__ import annotations

import struct
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can

from hubotd.drivers.cansimple import (
    DEFAULT_WATCHDOG_ENDPOINTS,
    WATCHDOG_ENABLE_PATH,
    WATCHDOG_TIMEOUT_PATH,
    AddressAnswer,
    CanSimpleTransport,
    NodeCache,
    WatchdogEndpoints,
    error_words,
    fresh,
    procedure_name,
    state_name,
    version_strings,
)
from hubotd.drivers.errors import BusUnavailableError, SetupError
from hubotd.protocol import cansimple as cs

#: The highest node id a tool may address or assign: 0x3F is the broadcast id, and in firmware
#: 0.6 the id of an unaddressed ODrive (docs: "Discovery & Addressing").
NODE_ID_ASSIGNABLE_MAX = cs.UNADDRESSED_NODE_ID - 1

HEARTBEAT_PERIOD = 0.1
"""s: the firmware's default ``heartbeat_msg_rate_ms`` (100 ms, the DBC's GenMsgCycleTime)."""

DEFAULT_LISTEN = 5 * HEARTBEAT_PERIOD
"""s: how long a scan listens. One period would hear every node only if no frame were late or
lost; five hear each node about five times, so a node missed once (a busy bus, a slow USB
adapter, the host's scheduler) is still listed, and a scan still takes half a second. A node
configured with a longer heartbeat period needs a longer listen than that period."""

DEFAULT_TIMEOUT = 0.5
"""s: the longest wait for one answer (an RTR query is answered within a few ms; this is the
driver's ``request_timeout``)."""

SEND_TIMEOUT = 0.05
"""s: bounds every send (a full adapter queue or a bus-off controller must not hang a tool)."""

SAVE_TIMEOUT = 5.0
"""s: how long ``set_node_id(save=True)`` waits for the ODrive's heartbeat after
save_configuration, which may reboot it (a generous bound for a boot)."""

_SDO_FLOAT = struct.Struct("<f")


# --------------------------------------------------------------------------------------------
# What an operator types
# --------------------------------------------------------------------------------------------


def parse_node_id(text: str) -> int:
    """A node id a tool may address or assign (decimal, or ``0x`` hex): ValueError in words
    for anything else, the broadcast id included."""
    try:
        value = int(text, 0)
    except ValueError:
        raise ValueError(
            f"{text!r} is not a node id: expected an integer 0..{NODE_ID_ASSIGNABLE_MAX}"
        ) from None
    if not 0 <= value <= NODE_ID_ASSIGNABLE_MAX:
        raise ValueError(
            f"{value} is not a CANSimple node id: expected 0..{NODE_ID_ASSIGNABLE_MAX}"
            f" ({cs.UNADDRESSED_NODE_ID} = 0x3F is the broadcast / unaddressed id)"
        )
    return value


def parse_bitrate(text: str) -> int:
    """A classic CAN bit rate in bit/s (10 kbit/s to 1 Mbit/s): ValueError in words."""
    try:
        value = int(text)
    except ValueError:
        raise ValueError(
            f"{text!r} is not a bit rate: expected bits/s as an integer, e.g. 1000000"
        ) from None
    if not 10_000 <= value <= 1_000_000:
        raise ValueError(f"{value} bit/s: expected a classic CAN bit rate, 10000..1000000")
    return value


def parse_interface(text: str) -> str:
    """A python-can interface name this python-can knows: ValueError listing them."""
    if text not in can.VALID_INTERFACES:
        raise ValueError(
            f"unknown python-can interface {text!r}: expected one of"
            f" {', '.join(sorted(can.VALID_INTERFACES))}"
        )
    return text


# --------------------------------------------------------------------------------------------
# The bus
# --------------------------------------------------------------------------------------------


class SetupBus:
    """A CAN bus open for the bring-up tools: the driver's transport, keeping every node heard.

    ``where`` names the bus in messages (``slcan /dev/ttyACM0``). Close it with :meth:`close`.
    """

    @classmethod
    def of(cls, interface: str, channel: str, bitrate: int | None = None) -> SetupBus:
        """The bus ``interface`` ``channel`` (at ``bitrate`` bit/s when given: slcan sets it on
        the adapter, socketcan's is the link's), named ``INTERFACE CHANNEL`` in messages."""
        kwargs: dict[str, Any] = {"interface": interface, "channel": channel}
        if bitrate is not None:
            kwargs["bitrate"] = bitrate
        if interface == "slcan":
            kwargs["sleep_after_open"] = 0  # python-can's slcan sleeps 2 s after opening otherwise
        return cls(kwargs, f"{interface} {channel}")

    def __init__(self, can_kwargs: Mapping[str, Any], where: str) -> None:
        self.where = where
        self.transport = CanSimpleTransport(can_kwargs, name=where, send_timeout=SEND_TIMEOUT)
        try:
            self.transport.open()
        except BusUnavailableError as exc:
            cause = exc.__cause__ or exc
            if self.transport.opened:  # can.Bus opened, its reader did not start
                raise SetupError(f"cannot start reading {where}: {cause}") from exc
            raise SetupError(
                f"cannot open the CAN bus {where}: {type(cause).__name__}: {cause}"
            ) from exc

    def close(self) -> Exception | None:
        """Stop the reader and close the bus; what the bus's own shutdown raised, if anything
        (a vanished adapter cannot take the closing command)."""
        return self.transport.close()

    def now(self) -> float:
        """The time on the clock the arrivals are stamped with."""
        return self.transport.clock()

    def send(self, node: int, message: cs.Message | cs.Query) -> None:
        """Send ``message`` to ``node``; SetupError naming what could not be sent."""
        if not self.transport.send_to(node, message):
            what = (
                f"a {message.command.name} query"
                if isinstance(message, cs.Query)
                else message.command.name
            )
            raise SetupError(
                f"cannot send {what} to node {node} on {self.where}: {self.transport.send_error}"
            )

    def ask(
        self,
        node: int,
        command: cs.Command,
        done: Callable[[NodeCache], bool],
        timeout: float,
        *,
        again: bool = True,
    ) -> NodeCache | None:
        """The transport's request and reply for one node: ask ``node`` for ``command`` by
        RTR (``again``: every 50 ms while waiting) until ``done(cache)`` or ``timeout`` s; what
        the node said, or None if it did not come. SetupError if a query cannot be sent."""
        self.transport.send_error = None
        missing = self.transport.request(
            [node], (command,), done, time.monotonic() + timeout, again=None if again else ()
        )
        if self.transport.send_error is not None:
            raise SetupError(
                f"cannot send a {command.name} query to node {node} on {self.where}: "
                f"{self.transport.send_error}"
            )
        return None if missing else self.transport.snapshot(node)

    def heartbeat_since(self, node: int, since: float) -> NodeCache | None:
        """What ``node`` said if a heartbeat of it arrived at or after ``since``, else None."""
        seen = self.transport.snapshot(node)
        return seen if fresh(seen.heartbeat_at, since) else None

    def await_heartbeat(self, node: int, timeout: float) -> NodeCache:
        """A heartbeat of ``node`` (asked for by RTR, so within ms), or SetupError naming it."""
        asked = self.now()
        seen = self.ask(node, cs.Command.HEARTBEAT, lambda c: fresh(c.heartbeat_at, asked), timeout)
        if seen is None:
            raise SetupError(
                f"node {node}: no heartbeat within {timeout:g} s on {self.where} (`hubotd odrive"
                " scan` lists the nodes on the bus)"
            )
        return seen

    def discover(
        self, listen: float, timeout: float
    ) -> tuple[dict[int, NodeCache], list[AddressAnswer]]:
        """Listen ``listen`` s for heartbeats, ask every ODrive for its address (one broadcast
        RTR: the firmware 0.6 discovery) and every heard node for its version; what was heard."""
        started = self.now()
        self.send(cs.UNADDRESSED_NODE_ID, cs.Query(cs.Command.ADDRESS))
        time.sleep(listen)
        heard = self.transport.heard()
        missing = [n for n, seen in heard.items() if seen.version is None]
        for node in missing:
            self.send(node, cs.Query(cs.Command.GET_VERSION))
        if missing:
            self.transport.wait_for(
                missing, lambda c: c.version is not None, time.monotonic() + timeout
            )
        return self.transport.heard(), self.transport.addresses(since=started)


# --------------------------------------------------------------------------------------------
# What the ODrives say, in words
# --------------------------------------------------------------------------------------------


def versions(v: cs.Version | None) -> dict[str, Any] | None:
    """A Get_Version answer as the tools report it: firmware, hardware, protocol."""
    if v is None:
        return None
    fw, hw = version_strings(v)
    return {"firmware": fw, "hardware": hw, "protocol": v.protocol_version}


def serials_hex(serials: set[int]) -> str:
    """Serial numbers as the ODrive tools print them (12 hex digits)."""
    return ", ".join(f"{s:012X}" for s in sorted(serials))


def serials_by_node(addresses: list[AddressAnswer]) -> dict[int, set[int]]:
    by_node: dict[int, set[int]] = {}
    for a in addresses:
        by_node.setdefault(a.node, set()).add(a.serial_number)
    return by_node


# --------------------------------------------------------------------------------------------
# scan
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ScanReport:
    """What a scan heard: one JSON-ready row per node with a heartbeat, and the ODrives that
    answered the discovery without one (node id, serial number)."""

    rows: list[dict[str, Any]]
    unheard: list[tuple[int, int]]
    #: Why the scan fails although the bus worked ("" when it does not): no node was heard.
    problem: str = ""

    def table(self) -> str:
        """The rows as a table with a header line: node, state, axis error, versions, serial."""
        lines = [
            f"{'node':>4}  {'state':<27} {'axis error':<28} {'firmware':<9} {'hardware':<9} serial"
        ]
        for row in self.rows:
            v = row["version"] or {}
            errors = ", ".join(row["axis_error"]) or "no errors"
            fw, hw = v.get("firmware", "?"), v.get("hardware", "?")
            serial = row["serial_number"] or "?"
            lines.append(
                f"{row['node']:>4}  {row['axis_state']:<27} {errors:<28} {fw:<9} {hw:<9} {serial}"
            )
        return "\n".join(lines)

    @property
    def notes(self) -> list[str]:
        """A line for each ODrive of :attr:`unheard`: one set-node-id must not give away."""
        return [
            f"note: ODrive {serial:012X} answered the discovery ("
            + ("unaddressed" if node == cs.UNADDRESSED_NODE_ID else f"node {node}, no heartbeat")
            + ")"
            for node, serial in self.unheard
        ]


def scan(bus: SetupBus, listen: float, timeout: float) -> ScanReport:
    """Every node heard on the bus in ``listen`` s, with its versions and serial number."""
    heard, addresses = bus.discover(listen, timeout)
    serials = serials_by_node(addresses)
    rows = [
        {
            "node": node,
            "axis_state": state_name(seen.axis_state),
            "axis_error": cs.describe_errors(seen.axis_error),
            "axis_error_bits": seen.axis_error,
            "procedure_result": procedure_name(seen.procedure_result),
            "heartbeats": seen.heartbeats,
            "version": versions(seen.version),
            "serial_number": serials_hex(serials.get(node, set())) or None,
        }
        for node, seen in heard.items()
    ]
    # ODrives that answered the discovery but sent no heartbeat: unaddressed ones, or ones whose
    # cyclic heartbeat is off (heartbeat_msg_rate_ms = 0). A scan that misses them would let
    # set-node-id give their id away.
    unheard = [
        (node, serial)
        for node, found in sorted(serials.items())
        if node not in heard
        for serial in sorted(found)
    ]
    problem = (
        ""
        if rows
        else f"no ODrive heard on {bus.where} in {listen:g} s: check the bit rate (--bitrate), the"
        " termination and the wiring, and that the ODrives are powered"
    )
    return ScanReport(rows, unheard, problem)


# --------------------------------------------------------------------------------------------
# clear-errors
# --------------------------------------------------------------------------------------------


def clear_errors(bus: SetupBus, node: int, timeout: float) -> str:
    """Clear_Errors on ``node``, confirmed by a later heartbeat without error; what was done,
    in words. SetupError if the node is silent, or still reports an error."""
    had = bus.await_heartbeat(node, timeout).axis_error
    sent = bus.now()
    bus.send(node, cs.ClearErrors(identify=False))
    # A heartbeat already on its way when Clear_Errors went out may still show the error, so
    # wait for a clean one; the RTR queries make it come within ms.
    bus.ask(
        node,
        cs.Command.HEARTBEAT,
        lambda c: fresh(c.heartbeat_at, sent) and not c.axis_error,
        timeout,
    )
    after = bus.heartbeat_since(node, sent)
    if after is None:
        raise SetupError(f"node {node}: no heartbeat within {timeout:g} s of Clear_Errors")
    state = state_name(after.axis_state)
    if after.axis_error:
        raise SetupError(
            f"node {node}: still reports {error_words(after.axis_error)} after Clear_Errors (state"
            f" {state}): the condition behind it is still there"
        )
    what = f"cleared {error_words(had)}" if had else "had no errors"
    return f"node {node}: {what}; its heartbeat shows no errors (state {state})"


# --------------------------------------------------------------------------------------------
# set-node-id
# --------------------------------------------------------------------------------------------


def set_node_id(
    bus: SetupBus, old: int, new: int, *, listen: float, timeout: float, save: bool
) -> str:
    """Move the ODrive at node ``old`` to the free node ``new`` (by its serial number) and
    confirm it; ``save``: then save_configuration. What was done, in words."""
    heard, addresses = bus.discover(listen, timeout)
    serials = serials_by_node(addresses)
    taken = sorted(set(heard) | (set(serials) - {cs.UNADDRESSED_NODE_ID}))
    if new in taken:
        who = f"ODrive {serials_hex(serials[new])}" if new in serials else "a node"
        raise SetupError(
            f"node id {new} is taken: {who} answers as node {new}; nothing was changed. Ids in"
            f" use: {', '.join(map(str, taken))}; choose a free one"
        )
    if old not in heard:
        raise SetupError(
            f"node {old}: no heartbeat in {listen:g} s on {bus.where}; nothing was changed"
            f" (heard: {', '.join(map(str, heard)) or 'none'})"
        )
    candidates = serials.get(old, set())
    if not candidates:
        raise SetupError(
            f"node {old} did not answer the Address discovery (firmware 0.6): its serial number"
            " is needed to give it a new id. Firmware 0.5 has Set_Axis_Node_ID instead, which"
            " this tool does not send"
        )
    if len(candidates) > 1:
        raise SetupError(
            f"{len(candidates)} ODrives answer as node {old} ({serials_hex(candidates)}): the bus"
            " is not usable this way; power all but one off and try again"
        )
    (serial,) = candidates
    sent = bus.now()
    bus.send(cs.UNADDRESSED_NODE_ID, cs.Address(new, serial))
    arrived = bus.ask(new, cs.Command.HEARTBEAT, lambda c: fresh(c.heartbeat_at, sent), timeout)
    if arrived is None or arrived.heartbeat_at is None:
        raise SetupError(
            f"ODrive {serial:012X} was asked to move from node {old} to {new}, but no heartbeat"
            f" came from node {new} within {timeout:g} s"
        )
    # Frames of one sender arrive in order, so a heartbeat from the old id after the first one
    # from the new id means something still answers there.
    moved_at = arrived.heartbeat_at
    time.sleep(listen)
    if bus.heartbeat_since(old, moved_at) is not None:
        raise SetupError(
            f"heartbeats come from node {new} now, but still also from node {old}: another"
            f" ODrive may share node {old}"
        )
    done = (
        f"node {old} (ODrive {serial:012X}) is now node {new}: its heartbeats come from {new},"
        f" none from {old} since"
    )
    if not save:
        return (
            done + ". Not saved: it keeps node id " + str(new) + " until it reboots; --save makes"
            " it permanent (save_configuration). Update the joint's id in the config."
        )
    state = bus.transport.snapshot(new).axis_state
    if state != cs.AxisState.IDLE:
        raise SetupError(
            done + f"; not saved: save_configuration needs the axis IDLE, it is"
            f" {state_name(state)} (it keeps node id {new} until it reboots)"
        )
    saved = bus.now()
    bus.send(new, cs.Reboot(cs.RebootAction.SAVE_CONFIGURATION))
    if bus.ask(new, cs.Command.HEARTBEAT, lambda c: fresh(c.heartbeat_at, saved), SAVE_TIMEOUT):
        return done + "; saved (save_configuration). Update the joint's id in the config."
    raise SetupError(
        done + f"; save_configuration was sent, but no heartbeat came from node {new} within"
        f" {SAVE_TIMEOUT:g} s after it"
    )


# --------------------------------------------------------------------------------------------
# watchdog
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EndpointMap:
    """The watchdog endpoints to use, and where their ids come from."""

    endpoints: WatchdogEndpoints
    source: str
    fw_version: str | None = None  # as the file names them, for the version check
    hw_version: str | None = None


#: The driver's own endpoint ids, unverified for any firmware without its flat_endpoints.json.
DRIVER_ENDPOINTS = EndpointMap(DEFAULT_WATCHDOG_ENDPOINTS, source="the driver's defaults")


def load_watchdog_endpoints(path: Path) -> EndpointMap:
    """The watchdog endpoint ids of a ``flat_endpoints.json``, read as the driver reads them
    (:meth:`WatchdogEndpoints.from_flat_endpoints`); ValueError names what is wrong."""
    eps = WatchdogEndpoints.from_flat_endpoints(path)
    return EndpointMap(
        WatchdogEndpoints(timeout=eps.timeout, enable=eps.enable),
        source=str(path),
        fw_version=eps.fw_version,
        hw_version=eps.hw_version,
    )


def check_versions(chosen: EndpointMap, version: dict[str, Any] | None, node: int) -> None:
    """The endpoint file must be the one of this ODrive's firmware and board (ids differ)."""
    if version is None:
        raise SetupError(
            f"node {node} did not answer Get_Version: {chosen.source} cannot be checked against"
            " its firmware, and endpoint ids differ between builds"
        )
    fw_file = (chosen.fw_version or "").partition("-")[0]
    fw_node = str(version["firmware"]).partition("-")[0]
    if fw_file != fw_node or chosen.hw_version != version["hardware"]:
        raise SetupError(
            f"{chosen.source} is for firmware {chosen.fw_version} on hardware {chosen.hw_version},"
            f" node {node} runs firmware {version['firmware']} on hardware {version['hardware']}:"
            " use the flat_endpoints.json of this board and firmware"
        )


@dataclass(frozen=True, slots=True)
class WatchdogReport:
    """One axis's watchdog settings as read, and whether the driver's endpoint ids are right."""

    report: dict[str, Any]  # JSON-ready: node, version, both settings, where the ids came from
    timeout_s: float
    enabled: bool
    #: Why the command fails although it read the settings ("" when it does not): the endpoint
    #: file gives other ids than the driver's.
    problem: str

    def lines(self) -> list[str]:
        """The settings in words: the versions, both endpoints and their values, whether the
        watchdog is armed, and whether the endpoint ids were checked against the firmware's."""
        report = self.report
        node, v = report["node"], report["version"]
        versions = f"firmware {v['firmware']}, hardware {v['hardware']}" if v else "no Get_Version"
        t, e = report["watchdog_timeout"], report["enable_watchdog"]
        lines = [
            f"node {node}: {versions}",
            f"  {t['path']} (endpoint {t['endpoint']}): {self.timeout_s:g} s",
            f"  {e['path']} (endpoint {e['endpoint']}): {self.enabled}",
        ]
        if self.enabled and self.timeout_s > 0:
            lines.append(f"  armed: the axis disarms if no goal comes for {self.timeout_s:g} s")
        else:
            lines.append("  not armed: a hung or dead host leaves the axis on its last goal")
        if report["verified"]:
            match = report["driver_endpoints"]["match"]
            lines.append(
                f"  endpoint ids checked against {report['endpoints_from']}: the driver's"
                f" {'match' if match else 'DO NOT match'}"
            )
        else:
            lines.append(
                f"  endpoint ids: {report['endpoints_from']}, NOT verified for this firmware (give"
                " --endpoints-json with its flat_endpoints.json)"
            )
        return lines


def read_watchdog(bus: SetupBus, node: int, timeout: float, chosen: EndpointMap) -> WatchdogReport:
    """Read ``node``'s watchdog timeout and enable through ``chosen``'s endpoints (checked
    against its firmware and board first, when they come from a file)."""
    eps = chosen.endpoints
    bus.await_heartbeat(node, timeout)
    seen = bus.ask(
        node, cs.Command.GET_VERSION, lambda c: c.version is not None, timeout, again=False
    )
    version = versions(seen.version if seen else None)
    if chosen.fw_version is not None:
        check_versions(chosen, version, node)
    asked = bus.now()
    for ep in (eps.timeout, eps.enable):
        bus.send(node, cs.RxSdo(cs.SdoOpcode.READ, ep))

    def answered(c: NodeCache) -> bool:
        return all(ep in c.sdo and c.sdo[ep][1] >= asked for ep in (eps.timeout, eps.enable))

    bus.transport.wait_for([node], answered, time.monotonic() + timeout)
    sdo = bus.transport.snapshot(node).sdo
    missing = [ep for ep in (eps.timeout, eps.enable) if ep not in sdo or sdo[ep][1] < asked]
    if missing:
        raise SetupError(
            f"node {node}: no answer to the read of endpoint(s) {', '.join(map(str, missing))}"
            f" ({WATCHDOG_TIMEOUT_PATH} / {WATCHDOG_ENABLE_PATH}, ids from {chosen.source})"
            f" within {timeout:g} s: these ids are not this firmware's (pass its"
            " flat_endpoints.json with --endpoints-json)"
        )
    (timeout_s,) = _SDO_FLOAT.unpack(sdo[eps.timeout][0])
    enabled = sdo[eps.enable][0][0] != 0
    verified = chosen.fw_version is not None
    driver = DEFAULT_WATCHDOG_ENDPOINTS
    driver_matches = eps == driver
    report = {
        "node": node,
        "version": version,
        "watchdog_timeout": {
            "path": WATCHDOG_TIMEOUT_PATH,
            "endpoint": eps.timeout,
            "value": timeout_s,
        },
        "enable_watchdog": {"path": WATCHDOG_ENABLE_PATH, "endpoint": eps.enable, "value": enabled},
        "endpoints_from": chosen.source,
        "verified": verified,
        "driver_endpoints": {
            "timeout": driver.timeout,
            "enable": driver.enable,
            "match": driver_matches if verified else None,
        },
    }
    problem = ""
    if verified and not driver_matches:
        problem = (
            f"the driver's watchdog endpoints {driver.timeout}/{driver.enable} are not this"
            f" firmware's: {chosen.source} gives {eps.timeout}/{eps.enable}; give the driver"
            f" watchdog_endpoints=WatchdogEndpoints(timeout={eps.timeout}, enable={eps.enable})"
        )
    return WatchdogReport(report, timeout_s, enabled, problem)
