"""``hubotd twin``: the emulated robot as its own process, for a daemon in another process.

It starts every emulated motor controller of Hubot (or of the buses of ``--config FILE``) on
ptys (or vcan0), checks that the devices answer through the very paths a daemon will open (a
ping of each serial bus's first servo over its pty, an ODrive heartbeat through python-can's
slcan interface), then writes the endpoints file atomically, one entry per bus by its name::

    {"serial": {"dxl": "<pty path>"},
     "can": {"can": {"interface": "slcan", "channel": "<pty path>", "bitrate": 1000000}},
     "pid": <int>}

and runs until SIGTERM or SIGINT, then stops the emulators, removes the endpoints file and exits
0. A daemon config points its buses at these endpoints and drives the twin exactly as it would
drive hardware. The twin process itself is :mod:`hubotd.twin_process`'s; this module parses the
arguments and prints.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from pathlib import Path

from hubotd.sim_backend.robot import CLOCKS, FAULT_HELP, PHYSICS
from hubotd.twin_process import TwinProcess, TwinProcessOptions, log, stop_on_signals


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "twin",
        help="run the emulated robot (motor controllers on ptys) for a daemon in another process",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
        epilog=FAULT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="FILE",
        help="emulate the buses of this robot configuration, whatever their links (default: "
        "Hubot as config/sim.toml wires it; config/hubot-sts.toml: the arms on Feetech servos)",
    )
    p.add_argument(
        "--physics",
        choices=PHYSICS,
        default="pybullet",
        help="what moves the motors: 'pybullet' = the simulated robot (default); "
        "'none' = a first-order motor model per joint, no world",
    )
    p.add_argument(
        "--clock",
        choices=CLOCKS,
        default="realtime",
        help="realtime (default): simulated time follows the wall clock; lockstep: it advances "
        "one control period per control cycle of the daemon (deterministic, as fast as the "
        "daemon cycles)",
    )
    p.add_argument(
        "--period",
        type=float,
        default=0.01,
        metavar="S",
        help="control period in seconds for --clock lockstep (default 0.01 = 100 Hz)",
    )
    p.add_argument("--gui", action="store_true", help="show the PyBullet window (needs a display)")
    p.add_argument(
        "--link",
        choices=("pty", "vcan"),
        default="pty",
        help="pty: serial bus on a pty, CAN through an slcan adapter on a pty (default); "
        "vcan: CAN on SocketCAN vcan0 where the kernel has it",
    )
    p.add_argument(
        "--endpoints",
        type=Path,
        required=True,
        metavar="FILE",
        help="where to write the JSON endpoints once the devices answer",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="SPEC",
        help="inject a fault (repeatable); see the grammar below",
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the fault injector and the person's noise"
    )
    p.add_argument(
        "--realism",
        default="ideal",
        metavar="NAME|FILE",
        help="how rough the wires are: ideal (default), bench (a well set-up robot: 1 ms latency "
        "timer), rough (out of the box: FTDI's 16 ms latency timer, 0.5 %% CRC errors, 0.2 %% "
        "lost replies, CAN heartbeat jitter and error frames), or a TOML file of the same tables "
        '(docs/twin.md, "Realism")',
    )
    people = p.add_argument_group("the simulated person (--physics pybullet)")
    people.add_argument(
        "--person",
        choices=("standing", "seated", "none"),
        default="standing",
        help="a person in front of the robot (default standing)",
    )
    people.add_argument("--person-distance", type=float, default=0.8, metavar="M")
    people.add_argument(
        "--person-bearing", type=float, default=0.0, metavar="RAD", help="0 = straight ahead"
    )
    people.add_argument(
        "--offer-hand",
        metavar="X,Y,Z",
        help="the person holds the gloved hand out at this world point (a handover target)",
    )
    people.add_argument(
        "--gesture",
        choices=("right-to-left", "top-to-bottom", "circle", "wave"),
        help="the person repeats this gesture with the gloved hand",
    )
    camera = p.add_argument_group("the head camera, published over Zenoh (--physics pybullet)")
    camera.add_argument(
        "--robot-id", default="hubot", help="key prefix hubot/<id>/ (default hubot)"
    )
    camera.add_argument(
        "--camera-listen",
        default="tcp/127.0.0.1:7448",
        metavar="ENDPOINT",
        help="where the twin's Zenoh session listens for the daemon (default tcp/127.0.0.1:7448)",
    )
    camera.add_argument(
        "--camera-fps", type=float, default=10.0, help="frames per second (0 = off)"
    )
    camera.add_argument("--camera-size", default="320x240", metavar="WxH")
    camera.add_argument("--camera-format", choices=("jpeg", "png"), default="jpeg")
    p.add_argument(
        "--ready-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="give up if the devices do not answer within S seconds (default 10)",
    )
    p.set_defaults(handler=run)


def options(args: argparse.Namespace) -> TwinProcessOptions:
    """The parsed command line as the twin process's options: each field is the option of its
    name, but ``faults`` (from the repeatable ``--fault``). A field without its option fails
    here, at once, rather than taking its default unseen."""
    given = vars(args)
    names = {f.name for f in dataclasses.fields(TwinProcessOptions)} - {"faults"}
    return TwinProcessOptions(**{name: given[name] for name in names}, faults=tuple(args.fault))


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    stop = stop_on_signals()
    try:
        twin = TwinProcess(options(args))
    except (ValueError, RuntimeError) as exc:
        print(f"hubotd twin: {exc}", file=sys.stderr)
        return 2
    twin.start()
    try:
        twin.serve(stop)
    except (TimeoutError, OSError) as exc:
        print(f"hubotd twin: devices did not come up: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"hubotd twin: {exc}", file=sys.stderr)
        return 2
    finally:
        twin.close()
    log.info("twin stopped")
    return 0
