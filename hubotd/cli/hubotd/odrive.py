"""``hubotd odrive scan|clear-errors|set-node-id|watchdog``: bring up the ODrives on a CAN bus.

The bring-up tools for the base's ODrive axes (firmware 0.6.x, CANSimple), run with the daemon
stopped. The work is ``hubotd.drivers.cansimple_setup``'s, through the ODrive driver's own
CANSimple transport (see there what each command does on the bus); this module parses the
arguments and prints the results.

Exit codes: 0 done; 1 the bus could not be used, or an ODrive did not do or say what was asked (no
node heard, a node silent, an error still set, a node id taken or not confirmed, watchdog
endpoints that do not answer or are not the driver's); 2 a bad command line.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import sys
from collections.abc import Callable, Iterator, Mapping
from pathlib import Path
from typing import Any

import can

from hubotd.drivers import cansimple_setup as setup
from hubotd.drivers.cansimple import (
    DEFAULT_WATCHDOG_ENDPOINTS,
    WATCHDOG_ENABLE_PATH,
    WATCHDOG_TIMEOUT_PATH,
)
from hubotd.drivers.cansimple_setup import (
    DEFAULT_LISTEN,
    DEFAULT_TIMEOUT,
    NODE_ID_ASSIGNABLE_MAX,
    SetupBus,
)
from hubotd.drivers.errors import SetupError
from hubotd.protocol import cansimple as cs

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2


# --------------------------------------------------------------------------------------------
# The command line
# --------------------------------------------------------------------------------------------


def _node_id(text: str) -> int:
    try:
        value = int(text, 0)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a node id: expected an integer 0..{NODE_ID_ASSIGNABLE_MAX}"
        ) from None
    if not 0 <= value <= NODE_ID_ASSIGNABLE_MAX:
        raise argparse.ArgumentTypeError(
            f"{value} is not a CANSimple node id: expected 0..{NODE_ID_ASSIGNABLE_MAX}"
            f" ({cs.UNADDRESSED_NODE_ID} = 0x3F is the broadcast / unaddressed id)"
        )
    return value


def _seconds(limit: float) -> Callable[[str], float]:
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{text!r} is not a number of seconds: expected e.g. 0.5"
            ) from None
        if not (math.isfinite(value) and 0 < value <= limit):
            raise argparse.ArgumentTypeError(
                f"{text} s: expected a number of seconds > 0 and <= {limit:g}"
            )
        return value

    return parse


def _bitrate(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a bit rate: expected bits/s as an integer, e.g. 1000000"
        ) from None
    if not 10_000 <= value <= 1_000_000:
        raise argparse.ArgumentTypeError(
            f"{value} bit/s: expected a classic CAN bit rate, 10000..1000000"
        )
    return value


def _interface(text: str) -> str:
    if text not in can.VALID_INTERFACES:
        raise argparse.ArgumentTypeError(
            f"unknown python-can interface {text!r}: expected one of"
            f" {', '.join(sorted(can.VALID_INTERFACES))}"
        )
    return text


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "odrive",
        help="scan the ODrives on a CAN bus, clear their errors, set node ids, check watchdogs",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    commands = p.add_subparsers(dest="odrive_command", metavar="SUBCOMMAND", required=True)

    scan_p = commands.add_parser("scan", help="list the nodes heard on the bus by their heartbeats")
    _add_bus(scan_p)
    scan_p.add_argument(
        "--listen",
        type=_seconds(60.0),
        default=DEFAULT_LISTEN,
        metavar="S",
        help=f"listen S seconds for heartbeats (default {DEFAULT_LISTEN:g}: five heartbeat"
        " periods, so a node missed once is still heard)",
    )
    scan_p.add_argument(
        "--json",
        action="store_true",
        help="print a JSON list, one object per node: node, axis_state, axis_error (names),"
        " axis_error_bits, procedure_result, heartbeats, version, serial_number",
    )
    scan_p.set_defaults(handler=scan)

    clear_p = commands.add_parser(
        "clear-errors", help="Clear_Errors on one node, confirmed by its next heartbeat"
    )
    _add_bus(clear_p)
    clear_p.add_argument("--node", type=_node_id, required=True, metavar="N", help="node id")
    clear_p.set_defaults(handler=clear_errors)

    move_p = commands.add_parser(
        "set-node-id", help="give one ODrive a free node id (Address message, by serial)"
    )
    _add_bus(move_p)
    move_p.add_argument("--node", type=_node_id, required=True, metavar="N", help="its node id")
    move_p.add_argument("--to", type=_node_id, required=True, metavar="M", help="the new id")
    move_p.add_argument(
        "--listen",
        type=_seconds(60.0),
        default=DEFAULT_LISTEN,
        metavar="S",
        help=f"how long to listen for the nodes on the bus before and after (default"
        f" {DEFAULT_LISTEN:g})",
    )
    move_p.add_argument(
        "--save",
        action="store_true",
        help="then save_configuration (Reboot action 1; the axis must be IDLE) so that the"
        " ODrive keeps the new id after a reboot",
    )
    move_p.set_defaults(handler=set_node_id)

    wd_p = commands.add_parser(
        "watchdog", help="read one axis's watchdog settings and check their endpoint ids"
    )
    _add_bus(wd_p)
    wd_p.add_argument("--node", type=_node_id, required=True, metavar="N", help="node id")
    wd_p.add_argument(
        "--endpoints-json",
        type=Path,
        metavar="FILE",
        help="the flat_endpoints.json of this ODrive's board and firmware: its ids for"
        f" {WATCHDOG_TIMEOUT_PATH} and {WATCHDOG_ENABLE_PATH} are used and compared with the"
        f" driver's ({DEFAULT_WATCHDOG_ENDPOINTS.timeout}/{DEFAULT_WATCHDOG_ENDPOINTS.enable},"
        " unverified without this file)",
    )
    wd_p.add_argument("--json", action="store_true", help="print one JSON object")
    wd_p.set_defaults(handler=watchdog)


def _add_bus(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--interface",
        type=_interface,
        required=True,
        metavar="I",
        help="python-can interface: socketcan, slcan, virtual, gs_usb, …",
    )
    p.add_argument(
        "--channel",
        required=True,
        metavar="C",
        help="can0, an slcan adapter's serial port (/dev/serial/by-id/…), a virtual channel",
    )
    p.add_argument(
        "--bitrate",
        type=_bitrate,
        metavar="B",
        help="bit/s (slcan sets it on the adapter; for socketcan it is the link's, set by ip link)",
    )
    p.add_argument(
        "--timeout",
        type=_seconds(10.0),
        default=DEFAULT_TIMEOUT,
        metavar="S",
        help=f"the longest wait for one answer (default {DEFAULT_TIMEOUT:g})",
    )


def _can_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    kwargs: dict[str, Any] = {"interface": args.interface, "channel": args.channel}
    if args.bitrate is not None:
        kwargs["bitrate"] = args.bitrate
    if args.interface == "slcan":
        kwargs["sleep_after_open"] = 0  # python-can's slcan sleeps 2 s after opening otherwise
    return kwargs


def _where(args: argparse.Namespace) -> str:
    return f"{args.interface} {args.channel}"


def _fail(args: argparse.Namespace, message: str) -> int:
    print(f"hubotd odrive {args.odrive_command}: {message}", file=sys.stderr)
    return EXIT_FAILED


# --------------------------------------------------------------------------------------------
# The commands
# --------------------------------------------------------------------------------------------


@contextlib.contextmanager
def _bus(args: argparse.Namespace) -> Iterator[SetupBus]:
    """The bus of the command line, open for one command and closed after it."""
    bus = SetupBus(_can_kwargs(args), _where(args))
    try:
        yield bus
    finally:
        error = bus.close()
        if error is not None:  # a vanished adapter cannot take the closing command
            print(f"hubotd odrive: closing {bus.where}: {error}", file=sys.stderr)


def scan(args: argparse.Namespace) -> int:
    try:
        with _bus(args) as bus:
            found = setup.scan(bus, args.listen, args.timeout)
    except SetupError as exc:
        return _fail(args, str(exc))
    if args.json:
        print(json.dumps(found.rows, indent=2))
    else:
        _print_scan(found.rows)
    for node, serial in found.unheard:
        where = "unaddressed" if node == cs.UNADDRESSED_NODE_ID else f"node {node}, no heartbeat"
        print(f"note: ODrive {serial:012X} answered the discovery ({where})", file=sys.stderr)
    if not found.rows:
        return _fail(
            args,
            f"no ODrive heard on {_where(args)} in {args.listen:g} s: check the bit rate"
            " (--bitrate), the termination and the wiring, and that the ODrives are powered",
        )
    return EXIT_OK


def _print_scan(rows: list[dict[str, Any]]) -> None:
    print(f"{'node':>4}  {'state':<27} {'axis error':<28} {'firmware':<9} {'hardware':<9} serial")
    for row in rows:
        v = row["version"] or {}
        errors = ", ".join(row["axis_error"]) or "no errors"
        fw, hw, serial = v.get("firmware", "?"), v.get("hardware", "?"), row["serial_number"] or "?"
        print(f"{row['node']:>4}  {row['axis_state']:<27} {errors:<28} {fw:<9} {hw:<9} {serial}")


def clear_errors(args: argparse.Namespace) -> int:
    try:
        with _bus(args) as bus:
            done = setup.clear_errors(bus, args.node, args.timeout)
    except SetupError as exc:
        return _fail(args, str(exc))
    print(done)
    return EXIT_OK


def set_node_id(args: argparse.Namespace) -> int:
    old, new = args.node, args.to
    if old == new:
        print(
            f"hubotd odrive set-node-id: --to {new} is the node's id already (--node {old}):"
            " expected another id",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        with _bus(args) as bus:
            done = setup.set_node_id(
                bus, old, new, listen=args.listen, timeout=args.timeout, save=args.save
            )
    except SetupError as exc:
        return _fail(args, str(exc))
    print(done)
    return EXIT_OK


def watchdog(args: argparse.Namespace) -> int:
    chosen = setup.DRIVER_ENDPOINTS
    if args.endpoints_json is not None:
        try:
            chosen = setup.load_watchdog_endpoints(args.endpoints_json)
        except ValueError as exc:
            print(f"hubotd odrive watchdog: --endpoints-json {exc}", file=sys.stderr)
            return EXIT_USAGE
    try:
        with _bus(args) as bus:
            read = setup.read_watchdog(bus, args.node, args.timeout, chosen)
    except SetupError as exc:
        return _fail(args, str(exc))
    if args.json:
        print(json.dumps(read.report, indent=2))
    else:
        _print_watchdog(read.report, read.enabled, read.timeout_s)
    return _fail(args, read.problem) if read.problem else EXIT_OK


def _print_watchdog(report: Mapping[str, Any], enabled: bool, timeout_s: float) -> None:
    node, v = report["node"], report["version"]
    versions = f"firmware {v['firmware']}, hardware {v['hardware']}" if v else "no Get_Version"
    print(f"node {node}: {versions}")
    t, e = report["watchdog_timeout"], report["enable_watchdog"]
    print(f"  {t['path']} (endpoint {t['endpoint']}): {timeout_s:g} s")
    print(f"  {e['path']} (endpoint {e['endpoint']}): {enabled}")
    if enabled and timeout_s > 0:
        print(f"  armed: the axis disarms if no goal comes for {timeout_s:g} s")
    else:
        print("  not armed: a hung or dead host leaves the axis on its last goal")
    if report["verified"]:
        match = report["driver_endpoints"]["match"]
        print(
            f"  endpoint ids checked against {report['endpoints_from']}: the driver's"
            f" {'match' if match else 'DO NOT match'}"
        )
    else:
        print(
            f"  endpoint ids: {report['endpoints_from']}, NOT verified for this firmware (give"
            " --endpoints-json with its flat_endpoints.json)"
        )
