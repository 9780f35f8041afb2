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
import re
import sys
from collections.abc import Sequence

from hubotd.drivers.dynamixel_setup import (
    BAUD_RATES,
    BaudChange,
    IdChange,
    change_baud,
    change_id,
    rates_text,
)
from hubotd.drivers.dynamixel_setup import scan as scan_port
from hubotd.drivers.errors import SetupError
from hubotd.protocol import dynamixel as dx

EXIT_OK = 0
EXIT_FAILED = 1
EXIT_USAGE = 2

# ----------------------------------------------------------------------------- arguments


def parse_id(text: str) -> int:
    """A Dynamixel id, 0..252 (253 and 255 are never ids, 254 is broadcast)."""
    try:
        value = int(text, 10)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"id {text!r} is not a number: expected an integer 0..{dx.MAX_ID}"
        ) from None
    if not 0 <= value <= dx.MAX_ID:
        raise argparse.ArgumentTypeError(
            f"id {value} is out of range: expected 0..{dx.MAX_ID} "
            f"({dx.MAX_ID + 1}-255 are not servo ids: 254 is broadcast)"
        )
    return value


def parse_ids(text: str) -> range:
    """``A-B`` (inclusive) or a single id ``A``."""
    first, sep, last = text.partition("-")
    try:
        lo = parse_id(first.strip())
        hi = parse_id(last.strip()) if sep else lo
    except argparse.ArgumentTypeError as exc:
        raise argparse.ArgumentTypeError(f"--ids {text!r}: {exc}") from None
    if hi < lo:
        raise argparse.ArgumentTypeError(
            f"--ids {text!r}: the range is empty: expected A-B with A <= B, e.g. 0-252"
        )
    return range(lo, hi + 1)


_RATE = re.compile(r"(?i)^\s*(\d+(?:\.\d+)?)\s*([km]?)\s*$")


def parse_baud(text: str) -> int:
    """A standard X-series rate in bit/s: ``1000000``, or with a suffix ``1M``, ``57.6k``."""
    match = _RATE.match(text)
    value = None
    if match:
        scale = {"": 1, "k": 1_000, "m": 1_000_000}[match.group(2).lower()]
        value = round(float(match.group(1)) * scale)
    if value not in BAUD_RATES:
        raise argparse.ArgumentTypeError(
            f"baud rate {text!r} is not a Dynamixel X-series rate: expected one of "
            f"{rates_text()} (bit/s; 1M, 4.5M, 57.6k are accepted too)"
        )
    return value


def parse_scan_baud(text: str) -> tuple[int, ...]:
    if text.strip().lower() == "all":
        return BAUD_RATES
    return (parse_baud(text),)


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
        type=parse_scan_baud,
        default=BAUD_RATES,
        metavar="all|B",
        help=f"the rates to try: all (default) or {rates}",
    )
    scan_p.add_argument(
        "--ids",
        type=parse_ids,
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


def _rates_scanned(bauds: Sequence[int]) -> str:
    return ", ".join(str(b) for b in bauds) + " bit/s"


def scan(args: argparse.Namespace) -> int:
    ids: range = args.ids
    bauds: tuple[int, ...] = args.baud
    try:
        result = scan_port(args.port, ids, bauds)
    except SetupError as exc:
        return _fail("scan", str(exc))
    for note in result.notes:
        print(f"hubotd motors scan: warning: {note}", file=sys.stderr)
    what = f"ids {ids.start}-{ids.stop - 1} at {_rates_scanned(bauds)}"
    if args.json:
        print(json.dumps([f.as_json() for f in result.found], indent=2))
        if not result.found:
            print(f"hubotd motors scan: no servo answered on {args.port} ({what})", file=sys.stderr)
        return EXIT_OK
    if not result.found:
        print(
            f"no servo answered on {args.port} ({what}, {result.seconds:.1f} s). Check that the "
            "servos have power (12 V; their LED blinks once at power-on), the cable, and that "
            "nothing else has the port open"
        )
        return EXIT_OK
    print(f"{'id':>3}  {'model':<20}  {'firmware':>8}  {'baud':>8}")
    for f in result.found:
        model = f"{f.model} ({f.model_name or 'unknown'})"
        print(f"{f.id:>3}  {model:<20}  {f.firmware:>8}  {f.baud:>8}")
    count = len(result.found)
    print(
        f"{count} servo{'s' if count != 1 else ''} on {args.port} ({what}, {result.seconds:.1f} s)"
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
    servo = change.servo
    if isinstance(change, IdChange):
        old, new = servo.id, change.new_id
        print(f"{servo.describe()} at {servo.baud} bit/s: ID set to {new} (write {change.reply})")
        print(f"confirmed: id {new} answers a ping, its ID register reads {change.read_back}")
        if change.old_still_answers:
            print(f"note: id {old} still answers: another servo had that id too", file=sys.stderr)
        else:
            print(f"id {old} no longer answers")
        return
    target, dxl_id = change.target, servo.id
    if servo.baud == target:
        print(f"{servo.describe()} is already at {target} bit/s: nothing to change")
        return
    print(
        f"{servo.describe()}: Baud_Rate set to {change.code} ({target} bit/s, was {servo.baud}; "
        f"write {change.reply})"
    )
    print(
        f"confirmed: id {dxl_id} answers a ping at {target} bit/s, Baud_Rate reads "
        f"{change.read_back}"
    )
    if change.old_still_answers:
        print(
            f"note: id {dxl_id} still answers at {servo.baud} bit/s: another servo has this id "
            "at that rate",
            file=sys.stderr,
        )
    else:
        print(f"it no longer answers at {servo.baud} bit/s")
