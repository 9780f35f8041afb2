"""``hubotd twin``: the emulated robot as its own process, for a daemon in another process.

It starts every emulated motor controller of Hubot on ptys (or vcan0), checks that the devices
answer through the very paths a daemon will open (a Dynamixel ping over the serial pty, an ODrive
heartbeat through python-can's slcan interface), then writes the endpoints file atomically::

    {"serial": {"dxl": "<pty path>"},
     "can": {"can": {"interface": "slcan", "channel": "<pty path>", "bitrate": 1000000}},
     "pid": <int>}

and runs until SIGTERM or SIGINT, then stops the emulators, removes the endpoints file and exits
0. A daemon config points its buses at these endpoints and drives the twin exactly as it would
drive hardware.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

import can
import serial

from hubotd.protocol import cansimple as cs
from hubotd.protocol import dynamixel as dx
from hubotd.sim_backend.robot import (
    CLOCKS,
    FAULT_HELP,
    HUBOT_SERVOS,
    HUBOT_WHEELS,
    PHYSICS,
    Fault,
    build_robot,
)

if TYPE_CHECKING:  # pybullet prints to stdout on import: the heavy parts load in run() only
    from hubotd.api.camera import CameraPublisher
    from hubotd.sim_backend.people import SimulatedPerson
    from hubotd.sim_backend.world import HubotWorld

log = logging.getLogger("hubotd.twin")


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "twin",
        help="run the emulated robot (motor controllers on ptys) for a daemon in another process",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
        epilog=FAULT_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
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


def _probe_serial(path: str, deadline: float) -> None:
    """Ping servo 1 through the pty, as a master on the robot would."""
    dxl_id = min(HUBOT_SERVOS.values())
    with serial.Serial(path, 1_000_000, timeout=0.05) as port:
        parser = dx.PacketParser()
        while time.monotonic() < deadline:
            port.reset_input_buffer()
            port.write(dx.Ping(dxl_id).encode())
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                for packet in parser.feed(port.read(max(1, port.in_waiting))):
                    if isinstance(packet, dx.StatusPacket) and packet.id == dxl_id:
                        return
        raise TimeoutError(f"no answer to a ping of Dynamixel id {dxl_id} on {path}")


def _probe_can(kwargs: dict[str, object], deadline: float) -> None:
    """Wait for a heartbeat of every ODrive node through the daemon's own CAN interface."""
    bus = can.Bus(**kwargs)  # type: ignore[arg-type]
    try:
        waiting = set(HUBOT_WHEELS.values())
        while waiting and time.monotonic() < deadline:
            msg = bus.recv(timeout=0.1)
            if msg is None or msg.is_remote_frame:
                continue
            try:
                node, message = cs.decode(cs.Frame(msg.arbitration_id, bytes(msg.data)))
            except ValueError:
                continue
            if isinstance(message, cs.Heartbeat):
                waiting.discard(node)
        if waiting:
            raise TimeoutError(f"no heartbeat from ODrive node(s) {sorted(waiting)} on {kwargs}")
    finally:
        bus.shutdown()


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--camera-size {text!r}: expected WIDTHxHEIGHT, e.g. 320x240") from None
    if not (16 <= w <= 1920 and 16 <= h <= 1080):
        raise ValueError(f"--camera-size {text!r}: expected 16..1920 x 16..1080 pixels")
    return w, h


def _make_person(world: HubotWorld, args: argparse.Namespace) -> SimulatedPerson | None:
    if args.person == "none":
        return None
    from hubotd.sim_backend.people import SimulatedPerson

    person = SimulatedPerson(
        world,
        distance=args.person_distance,
        bearing=args.person_bearing,
        posture=args.person,
        seed=args.seed,
    )
    if args.offer_hand:
        try:
            point = [float(v) for v in args.offer_hand.split(",")]
        except ValueError:
            point = []
        if len(point) != 3:
            raise ValueError(f"--offer-hand {args.offer_hand!r}: expected X,Y,Z in metres")
        person.offer_hand(point)
    return person


def _write_atomically(path: Path, content: dict[str, object]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(content, indent=2) + "\n")
    os.replace(tmp, path)  # a reader sees the old file or the whole new one, never half


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    try:
        faults = [Fault.parse(text) for text in args.fault]
    except ValueError as exc:
        print(f"hubotd twin: --fault: {exc}", file=sys.stderr)
        return 2
    try:
        _size(args.camera_size)  # checked before anything starts
    except ValueError as exc:
        print(f"hubotd twin: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if args.gui and args.physics != "pybullet":
        print("hubotd twin: --gui needs --physics pybullet", file=sys.stderr)
        return 2
    if args.gui and not os.environ.get("DISPLAY"):
        print("hubotd twin: --gui needs a display (DISPLAY is not set)", file=sys.stderr)
        return 2
    try:
        robot = build_robot(
            link=args.link,
            physics=args.physics,
            clock=args.clock,
            period=args.period,
            gui=args.gui,
            fault_seed=args.seed,
        )
    except (ValueError, RuntimeError) as exc:
        print(f"hubotd twin: {exc}", file=sys.stderr)
        return 2
    from hubotd.api.camera import CameraPublisher
    from hubotd.sim_backend.camera import HeadCamera

    robot.start()
    endpoints_file: Path = args.endpoints
    publisher: CameraPublisher | None = None
    person: SimulatedPerson | None = None
    try:
        deadline = time.monotonic() + args.ready_timeout
        endpoints: dict[str, Any] = robot.endpoints()
        _probe_serial(endpoints["serial"]["dxl"], deadline)
        _probe_can(robot.can_kwargs, deadline)
        if robot.world is not None:
            person = _make_person(robot.world, args)
            if args.camera_fps > 0:
                width, height = _size(args.camera_size)
                camera = HeadCamera(robot.world, width=width, height=height)
                publisher = CameraPublisher(
                    camera,
                    robot_id=args.robot_id,
                    listen=args.camera_listen,
                    fps=args.camera_fps,
                    fmt=args.camera_format,
                ).start()
                endpoints["camera"] = {
                    "zenoh": args.camera_listen,
                    "key": publisher.key,
                    "format": args.camera_format,
                    "width": width,
                    "height": height,
                    "fps": args.camera_fps,
                }
        _write_atomically(endpoints_file, {**endpoints, "pid": os.getpid()})
        log.info(
            "twin ready (physics %s, link %s): endpoints in %s",
            args.physics,
            args.link,
            endpoints_file,
        )
        robot.schedule(faults)
        gesture_end = -1.0
        while not stop.is_set():
            # Bounded waits: a signal is noticed promptly, and a repeated gesture restarts in
            # time even when a lockstep daemon runs the simulation faster than real time.
            stop.wait(0.05)
            world = robot.world
            if person is not None and args.gesture and world and world.sim_time >= gesture_end:
                gesture_end = person.gesture(args.gesture).end
    except (TimeoutError, OSError) as exc:
        print(f"hubotd twin: devices did not come up: {exc}", file=sys.stderr)
        return 1
    except ValueError as exc:
        print(f"hubotd twin: {exc}", file=sys.stderr)
        return 2
    finally:
        if publisher is not None:
            publisher.stop()
        robot.stop()
        if endpoints_file.exists():
            try:
                if json.loads(endpoints_file.read_text()).get("pid") == os.getpid():
                    endpoints_file.unlink()
            except (OSError, ValueError):
                pass  # not ours, or unreadable: leave it
    log.info("twin stopped")
    return 0
