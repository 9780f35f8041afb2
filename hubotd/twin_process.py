"""The emulated robot as its own process, for a daemon in another process (``hubotd twin``).

:class:`TwinProcess` builds every emulated motor controller of a robot on ptys (or vcan0):
Hubot as ``config/sim.toml`` wires it, or the buses of a configuration (``--config``: the
arms on Feetech servos of ``config/hubot-sts.toml``, say). It starts them, checks that the
devices answer through the very paths a daemon will open (a ping of each serial bus's first
servo in its own protocol over its pty, an ODrive heartbeat of every node through python-can's
slcan interface), puts the simulated person in front of the robot and publishes its head camera
over Zenoh, then writes the endpoints file atomically, one entry per bus by its name::

    {"serial": {"dxl": "<pty path>"},
     "can": {"can": {"interface": "slcan", "channel": "<pty path>", "bitrate": 1000000}},
     "camera": {...},
     "pid": <int>}

It runs until the event of :func:`stop_on_signals` is set (SIGTERM or SIGINT), then stops the
emulators and removes the endpoints file. A daemon config points its buses at these endpoints
and drives the twin exactly as it would drive hardware. The command line
(``hubotd.cli.hubotd.twin``) parses the arguments and prints what went wrong.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, Literal

import can
import serial

from hubotd.config import load_config
from hubotd.config.buses import twin_layout
from hubotd.drivers.errors import ConfigError
from hubotd.protocol import cansimple as cs
from hubotd.sim_backend.layout import HUBOT_LAYOUT, SerialKind, TwinBus
from hubotd.sim_backend.realism import load as load_realism
from hubotd.sim_backend.robot import Fault, build_robot

if TYPE_CHECKING:  # pybullet prints to stdout on import: the heavy parts load in serve() only
    from hubotd.api.camera import CameraPublisher
    from hubotd.sim_backend.people import GestureKind, Posture, SimulatedPerson
    from hubotd.sim_backend.world import HubotWorld

log = logging.getLogger("hubotd.twin")


@dataclass(frozen=True)
class TwinProcessOptions:
    """What the twin process emulates and where it tells a daemon to find it (the options of
    ``hubotd twin``, with its defaults)."""

    endpoints: Path
    physics: str = "pybullet"
    clock: str = "realtime"
    period: float = 0.01
    gui: bool = False
    link: str = "pty"
    faults: tuple[str, ...] = ()  # the fault grammar of hubotd.sim_backend.robot.FAULT_HELP
    seed: int = 0
    #: A realism profile's name (ideal, bench, rough) or TOML file (hubotd.sim_backend.realism).
    realism: str = "ideal"
    person: Posture | Literal["none"] = "standing"
    person_distance: float = 0.8
    person_bearing: float = 0.0
    offer_hand: str | None = None  # "X,Y,Z" in metres
    gesture: GestureKind | None = None
    robot_id: str = "hubot"
    camera_listen: str = "tcp/127.0.0.1:7448"
    camera_fps: float = 10.0
    camera_size: str = "320x240"
    camera_format: str = "jpeg"
    ready_timeout: float = 10.0
    #: A robot configuration whose buses the twin emulates, whatever their links (None: Hubot
    #: as ``config/sim.toml`` wires it).
    config: Path | None = None


def twin_buses(config: Path | None) -> tuple[TwinBus, ...]:
    """The buses a twin of ``config`` emulates (Hubot's without one); ValueError naming the
    file when it is not a configuration the twin can stand in for."""
    if config is None:
        return HUBOT_LAYOUT
    try:
        layout = twin_layout(load_config(config), every_bus=True)
    except ConfigError as exc:
        lines = str(exc).splitlines()
        raise ValueError(f"--config {config}: " + "; ".join(lines)) from None
    if not any(b.serial for b in layout):
        raise ValueError(f"--config {config}: no serial servo bus for the twin to emulate")
    return layout


def stop_on_signals() -> threading.Event:
    """An event that SIGTERM and SIGINT set: the twin process's lifetime.

    Installed before the robot is built, so a signal during the (slow) build still ends the
    process through the clean-up that removes the ptys and the endpoints file."""
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        log.info("signal %d: stopping", signum)
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    return stop


def camera_size(text: str) -> tuple[int, int]:
    """``WIDTHxHEIGHT`` as pixels; ValueError, naming ``--camera-size``, if it is not one."""
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"--camera-size {text!r}: expected WIDTHxHEIGHT, e.g. 320x240") from None
    if not (16 <= w <= 1920 and 16 <= h <= 1080):
        raise ValueError(f"--camera-size {text!r}: expected 16..1920 x 16..1080 pixels")
    return w, h


class TwinProcess:
    """One emulated Hubot serving a daemon in another process through an endpoints file.

    The constructor checks the options and builds the robot (ValueError or RuntimeError, with a
    message for the user); :meth:`start` starts the emulators; :meth:`serve` brings the devices
    up, writes the endpoints file and runs until ``stop`` is set (TimeoutError or OSError when
    the devices do not come up, ValueError for an option only checked then); :meth:`close` stops
    everything and removes the endpoints file, whatever happened before.
    """

    def __init__(self, options: TwinProcessOptions) -> None:
        try:
            self.faults = [Fault.parse(text) for text in options.faults]
        except ValueError as exc:
            raise ValueError(f"--fault: {exc}") from None
        try:
            self.realism = load_realism(options.realism)
        except ValueError as exc:
            raise ValueError(f"--realism: {exc}") from None
        camera_size(options.camera_size)  # checked before anything starts
        if options.gui and options.physics != "pybullet":
            raise ValueError("--gui needs --physics pybullet")
        if options.gui and not os.environ.get("DISPLAY"):
            raise ValueError("--gui needs a display (DISPLAY is not set)")
        self.options = options
        self.robot = build_robot(
            link=options.link,
            physics=options.physics,
            clock=options.clock,
            period=options.period,
            gui=options.gui,
            fault_seed=options.seed,
            layout=twin_buses(options.config),
        )
        try:
            for fault in self.faults:
                self.robot.check(fault)  # a device or bus this twin lacks: refused before start
        except ValueError as exc:
            self.robot.stop()
            raise ValueError(f"--fault: {exc}") from None
        self.publisher: CameraPublisher | None = None
        self.person: SimulatedPerson | None = None

    def start(self) -> None:
        """Start the emulated controllers on their links."""
        # The camera's modules load pybullet, which prints to stdout on import: loaded before
        # the emulators start, so the twin's output keeps that line first whatever the physics.
        importlib.import_module("hubotd.api.camera")
        importlib.import_module("hubotd.sim_backend.camera")
        self.robot.start()

    def serve(self, stop: threading.Event) -> None:
        """Bring the devices up, write the endpoints file and run until ``stop`` is set."""
        from hubotd.api.camera import CameraPublisher
        from hubotd.sim_backend.camera import HeadCamera

        o, robot = self.options, self.robot
        deadline = time.monotonic() + o.ready_timeout
        endpoints: dict[str, Any] = robot.endpoints()
        for bus in robot.layout:
            if bus.serial and bus.devices:
                path = robot.serial_path_of(bus.name)
                _probe_serial(bus.family, path, bus.rate, min(bus.devices.values()), deadline)
            elif not bus.serial:
                _probe_can(robot.can_kwargs_of(bus.name), set(bus.devices.values()), deadline)
        if robot.world is not None:
            self.person = _make_person(robot.world, o)
            if o.camera_fps > 0:
                width, height = camera_size(o.camera_size)
                camera = HeadCamera(
                    robot.world,
                    width=width,
                    height=height,
                    realism=self.realism.camera,
                    seed=self.realism.seed,
                )
                self.publisher = publisher = CameraPublisher(
                    camera,
                    robot_id=o.robot_id,
                    listen=o.camera_listen,
                    fps=o.camera_fps,
                    fmt=o.camera_format,
                ).start()
                endpoints["camera"] = {
                    "zenoh": o.camera_listen,
                    "key": publisher.key,
                    "format": o.camera_format,
                    "width": width,
                    "height": height,
                    "fps": o.camera_fps,
                }
        # After the twin's own probes (its check that it came up, not part of the world it
        # models), before a daemon can find it: the daemon meets the rough wires from its first
        # exchange.
        robot.apply_realism(self.realism)
        _write_atomically(o.endpoints, {**endpoints, "pid": os.getpid()})
        log.info(
            "twin ready (physics %s, link %s): endpoints in %s", o.physics, o.link, o.endpoints
        )
        robot.schedule(self.faults)
        person, gesture_end = self.person, -1.0
        while not stop.is_set():
            # Bounded waits: a signal is noticed promptly, and a repeated gesture restarts in
            # time even when a lockstep daemon runs the simulation faster than real time.
            stop.wait(0.05)
            world = robot.world
            if person is not None and o.gesture and world and world.sim_time >= gesture_end:
                gesture_end = person.gesture(o.gesture).end

    def close(self) -> None:
        """Stop the camera and the emulators; remove the endpoints file if this process wrote it."""
        if self.publisher is not None:
            self.publisher.stop()
        self.robot.stop()
        endpoints_file = self.options.endpoints
        if endpoints_file.exists():
            try:
                if json.loads(endpoints_file.read_text()).get("pid") == os.getpid():
                    endpoints_file.unlink()
            except (OSError, ValueError):
                pass  # not ours, or unreadable: leave it


def _probe_serial(
    family: SerialKind, path: str, baudrate: int, servo_id: int, deadline: float
) -> None:
    """Ping servo ``servo_id`` through the pty in its own protocol, as a master would."""
    with serial.Serial(path, baudrate, timeout=0.05) as port:
        replies = family.reply_parser()
        while time.monotonic() < deadline:
            port.reset_input_buffer()
            port.write(family.ping(servo_id))
            end = time.monotonic() + 0.2
            while time.monotonic() < end:
                if servo_id in replies(port.read(max(1, port.in_waiting))):
                    return
        raise TimeoutError(f"no answer to a ping of {family.model} id {servo_id} on {path}")


def _probe_can(kwargs: dict[str, object], nodes: set[int], deadline: float) -> None:
    """Wait for a heartbeat of every ODrive node through the daemon's own CAN interface."""
    bus = can.Bus(**kwargs)  # type: ignore[arg-type]
    try:
        waiting = set(nodes)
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


def _make_person(world: HubotWorld, options: TwinProcessOptions) -> SimulatedPerson | None:
    if options.person == "none":
        return None
    from hubotd.sim_backend.people import SimulatedPerson

    person = SimulatedPerson(
        world,
        distance=options.person_distance,
        bearing=options.person_bearing,
        posture=options.person,
        seed=options.seed,
    )
    if options.offer_hand:
        try:
            point = [float(v) for v in options.offer_hand.split(",")]
        except ValueError:
            point = []
        if len(point) != 3:
            raise ValueError(f"--offer-hand {options.offer_hand!r}: expected X,Y,Z in metres")
        person.offer_hand(point)
    return person


def _write_atomically(path: Path, content: dict[str, object]) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(content, indent=2) + "\n")
    os.replace(tmp, path)  # a reader sees the old file or the whole new one, never half
