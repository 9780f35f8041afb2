"""``hubotd motors scan|set-id|set-baud``: find Dynamixel servos on a serial bus and set them up.

For a bus nobody has configured yet: servos straight from the box (id 1 at 57600 bit/s), or
servos whose id and rate are unknown. ``scan`` pings every id at every standard rate of the X
series and lists who answers; ``set-id`` and ``set-baud`` change one servo's ID (7) or Baud Rate
(8), EEPROM items, and confirm the change by reading it back from the servo.

Nothing here needs a config: the port, the ids and the rates come from the command line, and a
servo's control table from the model number it answers a ping with. The work is
``hubotd.drivers.dynamixel_setup``'s, through the Dynamixel driver's own transport; this module
parses the arguments and prints the results. Run these tools with the daemon stopped: two
masters on one bus garble each other's packets.

Exit codes: 0 done (a scan that found nothing included: it says so); 1 the port cannot be
opened, or the servos refused or did not confirm the change (torque on, an id already taken, no
servo at that id, no confirmation); 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys

from hubotd.cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE, arg_type
from hubotd.drivers import dynamixel_setup as setup
from hubotd.drivers.dynamixel_setup import (
    BAUD_RATES,
    BaudChange,
    IdChange,
    change_baud,
    change_id,
    rates_text,
)
from hubotd.drivers.errors import SetupError
from hubotd.protocol import dynamixel as dx

# The ids and rates as a person types them: dynamixel_setup's parsers, as argparse types.
parse_id = arg_type(setup.parse_id)
parse_baud = arg_type(setup.parse_baud)


# ----------------------------------------------------------------------------- commands


def add_parser(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse._SubParsersAction[argparse.ArgumentParser]:
    """The ``motors`` group with scan, set-id and set-baud; its subcommands, for the ones that
    take a configuration (``setup``, ``calibrate``: their modules import this one)."""
    p = subparsers.add_parser(
        "motors",
        help="scan a Dynamixel bus, change a servo's id or baud rate (no config needed); set up "
        "a new robot's servos one at a time, calibrate them (with its config)",
        description=__doc__.split("\n\n")[1].replace("``", "") if __doc__ else None,
    )
    commands = p.add_subparsers(dest="motors_command", metavar="SUBCOMMAND", required=True)
    rates = f"one of {rates_text()} bit/s (1M, 4.5M, 57.6k accepted)"

    scan_p = commands.add_parser(
        "scan", help="ping every id at every rate and list the servos that answer"
    )
    _add_port(scan_p)
    scan_p.add_argument(
        "--baud",
        type=arg_type(setup.parse_bauds),
        default=BAUD_RATES,
        metavar="all|B",
        help=f"the rates to try: all (default) or {rates}",
    )
    scan_p.add_argument(
        "--ids",
        type=arg_type(setup.parse_ids),
        default=range(dx.MAX_ID + 1),
        metavar="A-B",
        help=f"the ids to look for (default 0-{dx.MAX_ID})",
    )
    scan_p.add_argument(
        "--json",
        action="store_true",
        help="print a JSON list of {id, model, model_name, firmware, baud}",
    )
    scan_p.set_defaults(handler=scan)

    id_p = commands.add_parser(
        "set-id", help="give one servo another id (torque must be off), then read it back"
    )
    _add_port(id_p)
    id_p.add_argument(
        "--from", dest="from_id", type=parse_id, required=True, metavar="A", help="its id now"
    )
    id_p.add_argument(
        "--to",
        dest="to_id",
        type=parse_id,
        required=True,
        metavar="B",
        help="its new id, 0-252 (refused when a servo answers to it at any rate)",
    )
    id_p.add_argument(
        "--baud",
        type=parse_baud,
        metavar="B",
        help=f"the servo's rate, {rates}; default: found by pinging id A at every rate",
    )
    id_p.set_defaults(handler=set_id)

    baud_p = commands.add_parser(
        "set-baud", help="move one servo to another rate (torque must be off), then ping it there"
    )
    _add_port(baud_p)
    baud_p.add_argument(
        "--id", dest="dxl_id", type=parse_id, required=True, metavar="A", help="its id"
    )
    baud_p.add_argument(
        "--to", dest="to_baud", type=parse_baud, required=True, metavar="BAUD", help=rates
    )
    baud_p.add_argument(
        "--baud",
        type=parse_baud,
        metavar="B",
        help="the servo's rate now; default: found by pinging id A at every rate",
    )
    baud_p.set_defaults(handler=set_baud)
    return commands


def _add_port(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--port",
        required=True,
        metavar="P",
        help="the serial port: /dev/ttyUSB0, /dev/serial/by-id/..., or the twin's pty",
    )


def _fail(command: str, message: str, code: int = EXIT_FAILED) -> int:
    print(f"hubotd motors {command}: {message}", file=sys.stderr)
    return code


def scan(args: argparse.Namespace) -> int:
    try:
        result = setup.scan(args.port, args.ids, args.baud)
    except SetupError as exc:
        return _fail("scan", str(exc))
    for note in result.notes:
        print(f"hubotd motors scan: warning: {note}", file=sys.stderr)
    if not args.json:
        print(result.text())
        return EXIT_OK
    print(json.dumps([f.as_json() for f in result.found], indent=2))
    if not result.found:
        print(
            f"hubotd motors scan: no servo answered on {args.port} ({result.scanned})",
            file=sys.stderr,
        )
    return EXIT_OK


def set_id(args: argparse.Namespace) -> int:
    old, new = args.from_id, args.to_id
    if old == new:
        return _fail("set-id", f"--from and --to are both {old}: nothing to change", EXIT_USAGE)
    try:
        change = change_id(args.port, old, new, args.baud)
    except SetupError as exc:
        return _fail("set-id", str(exc))
    print_change(change)
    return EXIT_OK


def set_baud(args: argparse.Namespace) -> int:
    try:
        change = change_baud(args.port, args.dxl_id, args.to_baud, args.baud)
    except SetupError as exc:
        return _fail("set-baud", str(exc))
    print_change(change)
    return EXIT_OK


def print_change(change: IdChange | BaudChange) -> None:
    """What ``set-id`` or ``set-baud`` did, in words (``motors setup`` prints it too)."""
    lines, warning = change.words()
    for line in lines:
        print(line)
    if warning is not None:
        print(warning, file=sys.stderr)
