"""``hubotd motors scan|set-id|set-baud``: find Dynamixel or Feetech servos on a serial bus and
set them up.

For a bus nobody has configured yet: servos straight from the box (Dynamixel X: id 1 at 57600
bit/s; Feetech STS: id 1 at 1 Mbit/s), or servos whose id and rate are unknown. ``scan`` pings
every id at every standard rate of the family (``--protocol``, Dynamixel by default) and lists
who answers; ``set-id`` and ``set-baud`` change one servo's ID or Baud Rate, EEPROM items, and
confirm the change by reading it back from the servo (a Feetech servo's EEPROM unlocked for the
change and locked again, so that it survives a power cycle).

Nothing here needs a config: the port, the ids and the rates come from the command line, and a
servo's control table from the model number it answers. The work is
``hubotd.drivers.servo_setup``'s, through the family's driver's own transport
(``dynamixel_setup``, ``feetech_setup``); this module parses the arguments and prints the
results. Run these tools with the daemon stopped: two masters on one bus garble each other's
packets.

Exit codes: 0 done (a scan that found nothing included: it says so); 1 the port cannot be
opened, or the servos refused or did not confirm the change (torque on, an id already taken, no
servo at that id, no confirmation); 2 bad arguments.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Mapping
from typing import Any, Final

from hubotd.cli import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from hubotd.config.motors import SETUP_PORTS
from hubotd.drivers import servo_setup as setup
from hubotd.drivers.dynamixel_setup import BAUD_RATES
from hubotd.drivers.errors import SetupError
from hubotd.drivers.servo_setup import BaudChange, IdChange, ServoFamily

__all__ = ["BAUD_RATES", "add_parser", "print_change"]

#: ``--protocol``: the servo families by the name a person types (the bus kinds' names).
FAMILIES: Final[Mapping[str, ServoFamily]] = {k: port.family for k, port in SETUP_PORTS.items()}
DEFAULT_PROTOCOL = "dynamixel"

#: How each option that depends on the family reads its text, by destination: the option as a
#: usage error names it, and the family's parser. argparse takes the text as it is (the family
#: is known only once every option is read); :func:`_resolve` converts it.
_Parse = Callable[[ServoFamily, str], Any]
_IDS: Final = ("--ids", ServoFamily.parse_ids)
_BAUDS: Final = ("--baud", ServoFamily.parse_bauds)
_FROM: Final = ("--from", ServoFamily.parse_id)
_TO_ID: Final = ("--to", ServoFamily.parse_id)
_ID: Final = ("--id", ServoFamily.parse_id)
_TO_BAUD: Final = ("--to", ServoFamily.parse_baud)
_BAUD: Final = ("--baud", ServoFamily.parse_baud)


def _rates_help() -> str:
    return "; ".join(
        f"{f.name}: one of {f.rates_text()} bit/s ({f.rate_examples} accepted)"
        for f in FAMILIES.values()
    )


# ----------------------------------------------------------------------------- commands


def add_parser(
    subparsers: argparse._SubParsersAction[argparse.ArgumentParser],
) -> argparse._SubParsersAction[argparse.ArgumentParser]:
    """The ``motors`` group with scan, set-id and set-baud; its subcommands, for the ones that
    take a configuration (``setup``, ``calibrate``: their modules import this one)."""
    p = subparsers.add_parser(
        "motors",
        help="scan a Dynamixel or Feetech bus, change a servo's id or baud rate (no config "
        "needed); set up a new robot's servos one at a time, calibrate them (with its config)",
        description=__doc__.split("\n\n")[1].replace("``", "") if __doc__ else None,
    )
    commands = p.add_subparsers(dest="motors_command", metavar="SUBCOMMAND", required=True)
    rates = _rates_help()
    max_id = FAMILIES[DEFAULT_PROTOCOL].max_id  # 252 for both families

    scan_p = commands.add_parser(
        "scan", help="ping every id at every rate and list the servos that answer"
    )
    _add_port(scan_p)
    scan_p.add_argument(
        "--baud",
        default="all",
        metavar="all|B",
        help=f"the rates to try: all (default) or one; {rates}",
    )
    scan_p.add_argument(
        "--ids",
        default=f"0-{max_id}",
        metavar="A-B",
        help=f"the ids to look for (default 0-{max_id})",
    )
    scan_p.add_argument(
        "--json",
        action="store_true",
        help="print a JSON list of {id, model, model_name, firmware, baud}",
    )
    scan_p.set_defaults(
        handler=scan, usage_parser=scan_p, family_args={"ids": _IDS, "baud": _BAUDS}
    )

    id_p = commands.add_parser(
        "set-id", help="give one servo another id (torque must be off), then read it back"
    )
    _add_port(id_p)
    id_p.add_argument("--from", dest="from_id", required=True, metavar="A", help="its id now")
    id_p.add_argument(
        "--to",
        dest="to_id",
        required=True,
        metavar="B",
        help=f"its new id, 0-{max_id} (refused when a servo answers to it at any rate)",
    )
    id_p.add_argument(
        "--baud",
        metavar="B",
        help=f"the servo's rate; default: found by pinging id A at every rate. {rates}",
    )
    id_p.set_defaults(
        handler=set_id,
        usage_parser=id_p,
        family_args={"from_id": _FROM, "to_id": _TO_ID, "baud": _BAUD},
    )

    baud_p = commands.add_parser(
        "set-baud", help="move one servo to another rate (torque must be off), then ping it there"
    )
    _add_port(baud_p)
    baud_p.add_argument("--id", dest="servo_id", required=True, metavar="A", help="its id")
    baud_p.add_argument("--to", dest="to_baud", required=True, metavar="BAUD", help=rates)
    baud_p.add_argument(
        "--baud",
        metavar="B",
        help="the servo's rate now; default: found by pinging id A at every rate",
    )
    baud_p.set_defaults(
        handler=set_baud,
        usage_parser=baud_p,
        family_args={"servo_id": _ID, "to_baud": _TO_BAUD, "baud": _BAUD},
    )
    return commands


def _add_port(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--port",
        required=True,
        metavar="P",
        help="the serial port: /dev/ttyUSB0, /dev/serial/by-id/..., or the twin's pty",
    )
    p.add_argument(
        "--protocol",
        choices=tuple(FAMILIES),
        default=DEFAULT_PROTOCOL,
        help="the servos' family: dynamixel (Protocol 2.0, the X series; the default) or "
        "feetech (SCS/STS, the STS3215)",
    )


def _resolve(args: argparse.Namespace) -> ServoFamily:
    """The family of ``--protocol``, with each option that depends on it converted in place;
    a bad value is a usage error (exit 2), worded as argparse words its own."""
    family = FAMILIES[args.protocol]
    parser: argparse.ArgumentParser = args.usage_parser
    arguments: Mapping[str, tuple[str, _Parse]] = args.family_args
    for dest, (flag, parse) in arguments.items():
        text = getattr(args, dest)
        if text is None:
            continue
        try:
            setattr(args, dest, parse(family, text))
        except ValueError as exc:
            parser.error(f"argument {flag}: {exc}")
    return family


def _fail(command: str, message: str, code: int = EXIT_FAILED) -> int:
    print(f"hubotd motors {command}: {message}", file=sys.stderr)
    return code


def scan(args: argparse.Namespace) -> int:
    _resolve(args)
    try:
        result = setup.scan(SETUP_PORTS[args.protocol], args.port, args.ids, args.baud)
    except SetupError as exc:
        return _fail("scan", str(exc))
    for note in result.warnings():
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
    _resolve(args)
    old, new = args.from_id, args.to_id
    if old == new:
        return _fail("set-id", f"--from and --to are both {old}: nothing to change", EXIT_USAGE)
    try:
        change = setup.change_id(SETUP_PORTS[args.protocol], args.port, old, new, args.baud)
    except SetupError as exc:
        return _fail("set-id", str(exc))
    print_change(change)
    return EXIT_OK


def set_baud(args: argparse.Namespace) -> int:
    _resolve(args)
    opener = SETUP_PORTS[args.protocol]
    try:
        change = setup.change_baud(opener, args.port, args.servo_id, args.to_baud, args.baud)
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
