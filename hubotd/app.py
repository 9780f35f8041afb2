"""One assembly of a robot from its configuration: the twin or the buses, the daemon, the API.

Everything that runs a robot — ``hubotd run``, ``hubotd replay``, both experiments and the
benchmarks — builds it here, and nothing else constructs the :class:`Daemon`. The split is
uvicorn's: :class:`AppConfig` says *what* to build (a validated configuration and how this run
differs: the in-process twin, the rate, an unpaced or recorded clock), :class:`App` builds and
starts it in order and closes it in reverse, however the run ends.

``App`` is a context manager. Entering it builds what every run has: the in-process twin when
there is one (started), the buses the configuration names (:func:`build_buses`), the daemon,
and the session recorder when the configuration asks for one. The rest are stages a command
takes when it needs them, each undone when the app closes: :meth:`App.start_buses` (the
daemon's start-up), :meth:`App.open_api` (the Zenoh API), :meth:`App.handover_loop` (the
hand-to-hand trial loop), :meth:`App.start_behaviour` (the behaviour modes on the twin's
camera), and :meth:`App.callback` for what a command owns itself (the knowledge store, say).

Closing runs in the reverse order of opening, so the behaviour and the trial loop stop before
the daemon parks, the daemon parks while the API still publishes, the API closes before the
store, the twin stops after every bus is closed, and the recorder — opened first — closes last,
with the park and the shutdown's traffic in its file.

The service of ``hubotd run`` is here too (:func:`run_daemon`): the checks before a robot
starts, then the stages in their order, the signals as flags, the database opened before the
buses or only once one is up, and what systemd hears. Its command line
(``hubotd.cli.hubotd.run``) parses the arguments, loads the configuration and prints.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import re
import signal
import socket
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from datetime import datetime
from pathlib import Path
from types import FrameType, TracebackType
from typing import TYPE_CHECKING, Any, Literal, Protocol, Self

import numpy as np

from hubotd import __version__
from hubotd.api.server import ZenohApi
from hubotd.api.session import loopback_config
from hubotd.behaviours.handover import HandoverLoop, fsvf_target_problem
from hubotd.config import BaseSettings, HubotConfig, StopPolicy
from hubotd.config.buses import build_buses, twin_layout
from hubotd.drivers.base import MotorBus
from hubotd.drivers.errors import ConfigError
from hubotd.knowledge.store import (
    EmptyDatabaseError,
    KnowledgeStore,
    KnowledgeStoreError,
    WriterLock,
    location_problem,
)
from hubotd.service.daemon import BaseGeometry, Daemon, DaemonState
from hubotd.service.sdnotify import SystemdNotifier
from hubotd.sim_backend.realism import Realism

if TYPE_CHECKING:  # pybullet prints to stdout on import: the twin loads only when asked for
    from hubotd.recording.recorder import Recorder
    from hubotd.sim_backend.robot import EmulatedRobot

# The API's session is built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints unless the configuration says otherwise (the network rule).

log = logging.getLogger("hubotd")

#: The head camera's image size for the behaviour modes: the paper's (seed 2004, §3).
CAMERA_SIZE = (160, 120)

Posture = Literal["standing", "seated"]


class RecordingError(RuntimeError):
    """The session recorder could not start (the live view's port taken, say)."""


@dataclass(frozen=True, slots=True)
class TwinOptions:
    """The in-process twin of a run (``hubotd run --sim``, the experiments, the replay).

    ``servos`` limits the emulated servos to those joints (the right arm's twin of the
    experiment), ``wheels`` includes the base. ``person`` places a simulated person with a
    glove in front of the robot; ``offer`` (m, base frame) makes them hold the hand out there.
    """

    physics: str = "pybullet"
    servos: Sequence[str] | None = None
    wheels: bool = True
    gui: bool = False
    person: Posture | None = None
    offer: tuple[float, float, float] | None = None
    #: How rough the twin's wires are (``--realism``); None: the configuration's ``[twin]``.
    realism: Realism | None = None


@dataclass(frozen=True, slots=True)
class AppConfig:
    """What to build: a validated configuration and how this run differs from the service.

    ``source`` is the configuration's file (recorded with the session for ``hubotd replay``),
    ``twin`` the in-process twin (None: the buses the configuration names, hardware or a
    separate twin), ``rate_hz`` the loop's rate when not the configuration's, ``paced`` False
    for a loop stepped as fast as it goes (the lockstep experiments), ``clock`` the daemon's
    clock (the replay's recorded one), ``watchdog_ping`` what the loop calls once per systemd
    watchdog period, ``metadata`` more fields for the recording's metadata.
    """

    config: HubotConfig
    source: Path | None = None
    twin: TwinOptions | None = None
    rate_hz: float | None = None
    paced: bool = True
    clock: Callable[[], float] | None = None
    watchdog_ping: Callable[[], object] | None = None
    metadata: Mapping[str, str] = field(default_factory=dict)

    @property
    def period_s(self) -> float:
        return 1.0 / (self.rate_hz or self.config.control.rate_hz)


class App:
    """A robot built from an :class:`AppConfig`; a context manager (see the module's text)."""

    def __init__(self, spec: AppConfig) -> None:
        self.spec = spec
        self.config = spec.config
        self.robot: EmulatedRobot | None = None
        self.daemon: Daemon | None = None
        self.recorder: Recorder | None = None
        self.api: ZenohApi | None = None
        self.handover: HandoverLoop | None = None
        #: How rough the in-process twin is (``--realism``, ``[twin] realism``).
        self.realism: Realism = (spec.twin.realism if spec.twin else None) or spec.config.realism
        self._stack = contextlib.ExitStack()

    # ---------------------------------------------------------------- open and close

    def __enter__(self) -> Self:
        return self.open()

    def __exit__(
        self,
        kind: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def open(self) -> Self:
        """Build the twin (started), the buses, the daemon and the recorder; on an error close
        what was built and raise it (``ConfigError``/``ValueError`` for the configuration,
        :class:`RecordingError` for the recorder). Opening an open app changes nothing."""
        if self.daemon is not None:
            return self
        try:
            # The recorder's close is the first thing pushed, so it runs last of all.
            self._stack.callback(self._close_recorder)
            if self.spec.twin is not None:
                self.robot = self._start_twin(self.spec.twin)
                self._stack.callback(self.robot.stop)
            buses = build_buses(self.config, self.robot)
            control = self.config.control
            self.daemon = Daemon(
                buses,
                rate_hz=self.spec.rate_hz or control.rate_hz,
                stop_policy=(
                    "hold" if control.stop_policy is StopPolicy.HOLD else "park_then_torque_off"
                ),
                park_timeout=control.park_timeout_s,
                estop_policy=control.estop_policy,
                realtime_priority=control.realtime_priority if self.spec.paced else 0,
                accelerations={n: j.acceleration_max for n, j in self.config.joints.items()},
                parts=self.config.part_map(),
                base=_base_geometry(self.config.base, buses),
                paced=self.spec.paced,
                watchdog_ping=self.spec.watchdog_ping,
                clock=self.spec.clock,
            )
            # Parks and closes the buses once they started (the stop policy); a no-op before
            # a start and after a stop.
            self._stack.callback(self.daemon.shutdown)
            if self.config.record is not None:
                self.recorder = self._start_recorder(self.daemon)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Undo every stage, the last first. Safe to call twice."""
        self._stack.close()

    def callback(self, fn: Callable[[], object]) -> None:
        """Run ``fn`` when the app closes, before everything opened until now."""
        self._stack.callback(fn)

    # ---------------------------------------------------------------- stages

    def start_buses(self) -> None:
        """The daemon's start-up (configure, activate); RuntimeError when no bus came up."""
        self.daemon_.startup()

    def open_api(self) -> ZenohApi:
        """The Zenoh API on the configuration's endpoints (loopback by default), not started:
        attach the trial loop and the recorder, then ``start()`` it. It closes after the daemon
        has parked, so clients see the park."""
        z, ros2 = self.config.zenoh, self.config.ros2
        # With the ROS 2 face on, the daemon's listener is by default the router ROS 2 nodes
        # connect to, or the daemon a client of the robot's rmw_zenohd, which then is the hub
        # (a client listens nowhere); otherwise a peer, as always (docs/ros2.md, "Topologies").
        mode = ros2.zenoh_mode if ros2.enabled else "peer"
        listen = () if mode == "client" else z.listen
        api = ZenohApi(
            self.daemon_,
            self.config.robot_id,
            loopback_config(mode, listen=listen, connect=z.connect, extra_json5=z.config_json5),
            max_payload_bytes=z.max_payload_bytes,
            query_rate=z.query_rate,
            reset_rate=z.reset_rate,
            diagnosis=self.config.diagnosis,
            ros2=ros2,
        )
        api.recorder = self.recorder
        self.api = api
        self._stack.callback(api.close)
        # The daemon parks while the API still publishes (shutdown is safe to call twice).
        self._stack.callback(self.daemon_.shutdown)
        return api

    def handover_loop(self, store: KnowledgeStore, **kwargs: Any) -> HandoverLoop:
        """The hand-to-hand trial loop with the configuration's learning parameters, not
        started; ``kwargs`` go to :class:`HandoverLoop` (a waiter, a seed, the study's
        controls, ``events``). It stops before the daemon parks."""
        loop = HandoverLoop(
            self.daemon_,
            store,
            iga=self.config.iga_params(),
            som=self.config.som_params(),
            fsvf=self.config.fsvf_params(),
            trials=self.config.trial_params(),
            evaluation=self.config.evaluation,
            **kwargs,
        )
        self.handover = loop
        self._stack.callback(loop.stop)
        return loop

    def start_behaviour(self, store: KnowledgeStore) -> bool:
        """The behaviour modes on the twin's head camera, driven by the API's mode (``hubot
        mode search`` starts them); False (logged) when there is no twin world or the gesture
        memory cannot be loaded — the hand-to-hand learning and the API still run."""
        from hubotd.behaviours.coordinator import BehaviourCoordinator, BehaviourThread
        from hubotd.behaviours.handover import WallClockWaiter
        from hubotd.behaviours.imitation import GestureMemory
        from hubotd.perception.sources import TwinCameraSource
        from hubotd.perception.ssga1 import HandDetector
        from hubotd.sim_backend.camera import HeadCamera

        api = self.api
        if self.robot is None or self.robot.world is None or api is None:
            return False
        camera = HeadCamera(
            self.robot.world, *CAMERA_SIZE, realism=self.realism.camera, seed=self.realism.seed
        )
        source = TwinCameraSource(camera)
        stop = threading.Event()
        im = self.config.imitation
        try:
            memory = GestureMemory(
                store, snn=im.snn, som=im.gesture_som, ssga2=im.ssga2, mapping=im.mapping
            )
        except ValueError as exc:
            log.error("behaviour modes disabled: %s", exc)
            return False
        coordinator = BehaviourCoordinator(
            self.daemon_, source, memory, WallClockWaiter(stop), params=im.behaviour,
            glove=im.glove, motion=im.motion,
            detector=HandDetector(im.ssga1, np.random.default_rng()),
            handover=self.handover, hand_target=im.hand_target,
        )  # fmt: skip

        def set_mode(mode: str) -> None:
            api.mode = mode

        thread = BehaviourThread(coordinator, lambda: api.mode, set_mode, api.trial_event, stop)
        self._stack.callback(thread.start().stop)
        log.info(
            "behaviour modes on the twin's head camera; hubot mode search (or handover) starts them"
        )
        return True

    # ---------------------------------------------------------------- parts

    @property
    def daemon_(self) -> Daemon:
        """The daemon (the app is open)."""
        if self.daemon is None:
            raise RuntimeError("the app is not open: enter it (with App(...) as app) first")
        return self.daemon

    def _start_twin(self, twin: TwinOptions) -> EmulatedRobot:
        from hubotd.sim_backend.robot import build_robot

        realism = self.realism = twin.realism or self.config.realism
        # The twin emulates the buses the configuration puts on it, wired as it says. In
        # lockstep the buses answer inline, in the loop's own write, so an adapter's latency
        # timer has no time to hold a reply in: a realism with one runs the twin on real time,
        # each bus served on its own thread, as `hubotd twin` serves a daemon.
        threaded = realism.serial.latency_timer_ms > 0 and self.spec.paced
        clock = "realtime" if threaded else "lockstep"
        robot = build_robot(
            layout=twin_layout(self.config),
            link="memory",
            physics=twin.physics,
            clock=clock,
            period=self.spec.period_s,
            servos=twin.servos,
            wheels=twin.wheels,
            gui=twin.gui,
        ).start()
        try:
            robot.apply_realism(realism)
            place_person(robot, twin.person, twin.offer)
        except BaseException:
            robot.stop()
            raise
        return robot

    def _start_recorder(self, daemon: Daemon) -> Recorder:
        """The session recorder wired to the buses' wire taps and the applied commands."""
        from hubotd.recording.recorder import Output, Recorder

        rec = self.config.record
        assert rec is not None
        try:
            outputs: list[Output] = []
            if rec.live:
                from hubotd.recording.live import LiveView

                outputs.append(LiveView(host=rec.live_host, port=rec.live_port).start())
            recorder = Recorder(
                rec,
                outputs=outputs,
                prefix=f"hubotd-{self.config.robot_id}",
                metadata=self._metadata(),
            )
        except (OSError, RuntimeError, ValueError) as exc:
            raise RecordingError(str(exc)) from exc
        if rec.raw:
            for bus in daemon.buses:
                tap = recorder.tap(bus.wire, bus.name)
                if tap is not None:
                    bus.wire_tap = tap

        def on_command(cycle: int, command: Any) -> None:
            body = {f.name: getattr(command, f.name) for f in fields(command)}
            recorder.record_object(
                "daemon/commands",
                {"cycle": cycle, "t": daemon.now(), "command": type(command).__name__, **body},
            )

        daemon.on_command = on_command
        recorder.start()
        world = self.robot.world if self.robot is not None else None
        if rec.camera_fps and world is not None:
            from hubotd.recording.camera import FRAME_SIZE, CameraFeed
            from hubotd.sim_backend.camera import HeadCamera

            feed = CameraFeed(
                HeadCamera(
                    world, *FRAME_SIZE, realism=self.realism.camera, seed=self.realism.seed
                ),
                recorder.record_object,
                lambda: (daemon.now(), daemon.cycles), rec.camera_fps,
            ).start()  # fmt: skip
            self._stack.callback(feed.stop)  # before the recorder closes: no frame after it
        elif rec.camera_fps:
            log.warning("[record] camera_fps: no twin world to film (hardware, or --physics none)")
        return recorder

    def _metadata(self) -> dict[str, str]:
        """What ``hubotd replay`` needs to rebuild this session's twin, and what a reader wants
        to know."""
        twin = self.spec.twin
        source = self.spec.source
        meta = {
            "hubotd": __version__,
            "robot_id": self.config.robot_id,
            "config_path": str(source.resolve()) if source is not None else "",
            "config": source.read_text(encoding="utf-8") if source is not None else "",
            "sim": "true" if twin is not None else "false",
            "person": (twin.person if twin is not None and twin.person else "none"),
            "offer": (
                ",".join(f"{v:g}" for v in twin.offer)
                if twin is not None and twin.offer is not None
                else ""
            ),
            "rate_hz": repr(self.spec.rate_hz or self.config.control.rate_hz),
            "started": datetime.now().astimezone().isoformat(timespec="seconds"),
        }
        meta.update(self.spec.metadata)
        return meta

    def _close_recorder(self) -> None:
        if self.recorder is not None:
            self.recorder.close()


# ---------------------------------------------------------------- before a robot starts
# What hubotd run refuses before anything heavy starts (the twin, the buses, the database), so
# that another daemon is never disturbed, and how the knowledge store is opened.

#: s: how long the start-up asks the Zenoh network whether the robot id is taken.
ROBOT_ID_CHECK_TIMEOUT_S = 1.0


class StoreRefused(RuntimeError):
    """The knowledge database cannot be used, in one line naming it and what to do."""


def _tcp_address(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a ``tcp/HOST:PORT`` endpoint with a fixed port, else None."""
    protocol, _, address = endpoint.partition("/")
    if protocol != "tcp":
        return None
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit() or int(port) == 0:
        return None
    return host.strip("[]"), int(port)


def check_listen_endpoints(endpoints: list[str] | tuple[str, ...]) -> str | None:
    """Why a tcp listen endpoint cannot be bound (e.g. another daemon listens there), or None.

    Binds a socket to each tcp endpoint's host and port (as Zenoh's listener will, with
    SO_REUSEADDR) and closes it at once, so a busy port is refused before the twin, the buses
    and the database are opened."""
    for endpoint in endpoints:
        address = _tcp_address(endpoint)
        if address is None:
            continue
        host, port = address
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
        except socket.gaierror as exc:
            return f"Zenoh endpoint {endpoint}: cannot resolve {host!r}: {exc.strerror}"
        family, kind, proto, _, where = infos[0]
        with socket.socket(family, kind, proto) as sock:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(where)
            except OSError as exc:
                return (
                    f"Zenoh endpoint {endpoint}: cannot listen there ({exc.strerror}); "
                    "is another hubotd (or another program) using the port? "
                    "give this one another --zenoh-listen"
                )
    return None


def check_robot_id(config: HubotConfig, timeout: float = ROBOT_ID_CHECK_TIMEOUT_S) -> str | None:
    """Why the robot id is taken on the Zenoh network the daemon connects to, or None.

    A short-lived peer session to ``zenoh.connect`` (the daemon's own settings, no listener) asks
    for ``hubot/<id>/alive``; a reply means another daemon already runs this robot. With no
    ``connect`` endpoint there is no network to ask: a daemon on the same listen endpoint is
    found by :func:`check_listen_endpoints`."""
    import zenoh

    if not config.zenoh.connect:
        return None
    key = f"hubot/{config.robot_id}/alive"
    cfg = loopback_config(
        "peer", connect=config.zenoh.connect, extra_json5=config.zenoh.config_json5
    )
    try:
        with zenoh.open(cfg) as session:
            replies = list(session.liveliness().get(key, timeout=timeout))
    except zenoh.ZError as exc:  # the daemon's own session will meet (and report) the same
        log.warning("could not ask %s whether %s is taken: %s", config.zenoh.connect, key, exc)
        return None
    if any(r.ok is not None for r in replies):
        return (
            f"robot id {config.robot_id!r} is taken: {key} answers on the Zenoh network of "
            f"{', '.join(config.zenoh.connect)} (another hubotd runs this robot); "
            "stop it, or give this one another --robot-id"
        )
    return None


def record_problem(config: HubotConfig) -> str | None:
    """Why the recording asked for cannot be made, before anything starts (exit 2), or None."""
    rec = config.record
    if rec is None:
        return None
    if rec.live:
        try:
            import foxglove  # noqa: F401 - only whether the live extra is installed
        except ImportError:
            return "--live needs the live extra: pip install 'hubotd[live]' (foxglove-sdk)"
    if rec.directory is not None:
        from hubotd.recording.profiles import profile_problem

        problem = profile_problem(rec.profile)
        if problem is not None:
            return f"[record] {problem}"
        try:
            rec.directory.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            return f"--record {rec.directory}: cannot create the directory ({exc.strerror})"
        if not os.access(rec.directory, os.W_OK):
            return f"--record {rec.directory}: the directory is not writable"
    return None


def ros2_problem(config: HubotConfig) -> str | None:
    """Why the ROS 2 face asked for cannot run, before anything starts (exit 2), or None."""
    if not config.ros2.enabled:
        return None
    missing = [name for name in ("rosbags", "xxhash") if importlib.util.find_spec(name) is None]
    if missing:
        return f"--ros2 / [ros2] enabled needs {' and '.join(missing)}: pip install 'hubotd[ros2]'"
    return None


def database_error(db: Path, exc: BaseException) -> str:
    """``knowledge database DB: REASON``, the path once (the store's messages start with it
    too)."""
    text = str(exc) if not isinstance(exc, OSError) or not exc.strerror else exc.strerror
    prefix = f"{db}: "
    if text.startswith(prefix):
        text = text[len(prefix) :]
    return f"knowledge database {db}: {text}"


def lock_database(db: Path) -> WriterLock:
    """The writer lock of the database ``db``, taken: one daemon per database. It is taken
    before the file is opened for writing and held until released (the kernel drops it however
    the process ends); :class:`StoreRefused` names what stands in the way (another process
    writes it, a symbolic or hard link, a directory where the file cannot be made)."""
    with contextlib.suppress(OSError):  # what stands in the way is described just below
        db.parent.mkdir(parents=True, exist_ok=True)
    lock = WriterLock(db)
    try:
        problem = location_problem(db)
        if problem is not None:
            raise KnowledgeStoreError(problem)
        lock.acquire()
    except (OSError, KnowledgeStoreError) as exc:
        raise StoreRefused(database_error(db, exc)) from None
    return lock


def is_empty(path: Path) -> bool:
    """True for an existing zero-length file (what ``--new`` turns into a new store)."""
    try:
        return os.stat(path).st_size == 0
    except OSError:
        return False


def open_store(config: HubotConfig, *, new: bool) -> KnowledgeStore:
    """The knowledge store (created, or checked, migrated and opened for writing), or
    :class:`StoreRefused` saying why it cannot be: an empty file without ``--new`` (``new``), a
    damaged or foreign one (left as it was), one whose FSVFs were learned with another eq. 9
    target."""
    db = config.database_path
    try:
        store = KnowledgeStore(db, robot_id=config.robot_id, allow_empty=new)
    except EmptyDatabaseError:
        raise StoreRefused(
            f"knowledge database {db}: the file is empty (0 bytes), not a knowledge database; "
            "left as it was: if it should hold the robot's knowledge, restore it from a backup; "
            "to start a new store in it, pass --new"
        ) from None
    except (OSError, KnowledgeStoreError) as exc:
        raise StoreRefused(database_error(db, exc)) from None
    problem = fsvf_target_problem(store, config.fsvf_params())
    if problem is not None:
        store.close()
        raise StoreRefused(database_error(db, KnowledgeStoreError(problem)))
    return store


def _base_geometry(base: BaseSettings | None, buses: Sequence[MotorBus]) -> BaseGeometry | None:
    """The daemon's base, or None without one: none configured, or a twin without its wheels
    (the experiments' right-arm twin leaves the CAN bus out)."""
    present = {name for bus in buses for name in bus.joints}
    if base is None or not set(base.wheels) <= present:
        return None
    return BaseGeometry(
        wheels=base.wheels,
        wheel_radius=base.wheel_radius,
        track=base.track,
        max_linear=base.max_linear,
        max_angular=base.max_angular,
    )


def posture(text: str | None) -> Posture | None:
    """``standing`` or ``seated`` as a posture, ``none`` (or None) as no person; ValueError
    naming what is wrong otherwise."""
    if text in (None, "none"):
        return None
    if text == "standing":
        return "standing"
    if text == "seated":
        return "seated"
    raise ValueError(f"person {text!r}: expected standing, seated or none")


def offer_point(text: str | None) -> tuple[float, float, float] | None:
    """``X,Y,Z`` (m, the robot's base frame) as three finite floats; ValueError naming what is
    wrong."""
    if text is None:
        return None
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 3 or not all(np.isfinite(values)):
        raise ValueError(f"--offer {text!r}: expected X,Y,Z in metres (the robot's base frame)")
    return values[0], values[1], values[2]


def place_person(
    robot: EmulatedRobot,
    posture: Posture | None,
    offer: tuple[float, float, float] | None,
) -> None:
    """A simulated person in the twin's world (standing when only ``offer`` is given), holding
    the gloved hand out at ``offer`` (m, base frame) when given; nothing when neither is."""
    if posture is None and offer is None:
        return
    world = robot.world
    if world is None:
        raise ValueError("a simulated person needs the twin's PyBullet world (physics pybullet)")
    from hubotd.sim_backend.people import SimulatedPerson, place_for_offer

    stance: Posture = posture or "standing"
    if offer is None:
        SimulatedPerson(world, distance=0.8, posture=stance)
        log.info("simulated %s person 0.8 m in front of the robot", stance)
        return
    where = world.to_world_frame(offer)
    distance, bearing = place_for_offer(world, where, stance)
    person = SimulatedPerson(world, distance=distance, bearing=bearing, posture=stance)
    person.offer_hand(where)
    log.info(
        "simulated %s person holds a hand out at %s (base frame); hubot mode handover reaches "
        "for it", stance, ",".join(f"{v:g}" for v in offer),
    )  # fmt: skip


# ---------------------------------------------------------------- the service (hubotd run)

#: Signals that park and stop like SIGTERM (their default would end the daemon unparked).
STOP_SIGNALS = tuple(
    getattr(signal, name)
    for name in (
        "SIGTERM", "SIGINT", "SIGQUIT", "SIGALRM", "SIGVTALRM", "SIGPROF", "SIGXCPU",
        "SIGXFSZ", "SIGPWR", "SIGSTKFLT",
    )
    if hasattr(signal, name)
)  # fmt: skip
#: Signals that are logged and change nothing.
LOGGED_SIGNALS = (signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2)


class _IsoFormatter(logging.Formatter):
    """Log times as ISO-8601 with milliseconds and the UTC offset: 2025-01-31T14:02:03.141+01:00."""

    def formatTime(self, record: logging.LogRecord, datefmt: str | None = None) -> str:
        when = datetime.fromtimestamp(record.created).astimezone()
        return when.isoformat(timespec="milliseconds")


def setup_logging(level: str) -> None:
    """The service's log: one line per event on stderr, timestamped unless journald
    (``JOURNAL_STREAM``) adds its own."""
    handler = logging.StreamHandler(sys.stderr)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    else:
        handler.setFormatter(_IsoFormatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=level, handlers=[handler])


def _ignore_signals() -> None:
    """Ignore the service's signals from here on: once the daemon has stopped, a late signal
    must not kill the exiting process (Python restores the default handlers while it
    finalizes)."""
    for signum in (*STOP_SIGNALS, *LOGGED_SIGNALS):
        with contextlib.suppress(OSError, ValueError):
            signal.signal(signum, signal.SIG_IGN)


@contextlib.contextmanager
def _held_errors(logger: logging.Logger) -> Iterator[list[logging.LogRecord]]:
    """Hold back the ERROR records of ``logger`` (they are in the list it yields) while the
    block runs; the caller logs them, or reports them in a line of its own."""
    held: list[logging.LogRecord] = []

    def hold(record: logging.LogRecord) -> bool:
        if record.levelno >= logging.ERROR:
            held.append(record)
            return False
        return True

    logger.addFilter(hold)
    try:
        yield held
    finally:
        logger.removeFilter(hold)


def _bus_reason(bus: MotorBus) -> str:
    """The bus's last error without the bus's own name in it (the caller names the bus)."""
    return (bus.last_error or "failed").replace(f"bus {bus.name!r}: ", "")


class Refuse(Protocol):
    """Where :func:`run_daemon` says why the daemon does not start, one line each, as it
    happens (the command line prints it on stderr); ``option`` is the command-line option the
    line is about when it should be named first (``--sim``)."""

    def __call__(self, message: str, option: str = "") -> object: ...


def run_daemon(
    config: HubotConfig,
    source: Path,
    twin: TwinOptions | None,
    *,
    new: bool,
    refuse: Refuse,
) -> int:
    """``hubotd run`` once its configuration is loaded (from ``source``; ``twin``: the
    in-process twin): the checks before a robot starts, in order — the recording asked for
    (exit 2), the database's writer lock (1), the listen endpoints and the robot id (1), a bus
    on the twin for a twin run (2) — then the robot built, started in order and its control
    loop run until a signal stops it. The lock is held until the daemon has stopped, and the
    signals are ignored from then on. Returns the exit status: 0 when the daemon stopped
    cleanly, 1 when it did not or could not start, 2 for the configuration; each refusal is
    said to ``refuse``. ``new``: an empty database file may become a new store.

    Before anything heavy starts (the twin, the buses, the database), it refuses what would
    disturb another daemon: a database another process writes, under this name, a symbolic link
    or a hard link (its :class:`~hubotd.knowledge.store.WriterLock`, exit 1), a listen endpoint that
    cannot be bound (exit 1), and a robot id whose ``alive`` token already answers on the Zenoh
    network the daemon connects to (exit 1). Command-line endpoints go through the configuration
    file's rules (exit 2). A database path where the file could not be created or written is
    refused before the lock, naming the reason (exit 1).

    An existing database is checked read-only and opened before the buses start: a damaged,
    foreign or zero-length file is refused (exit 1), byte for byte as it was, before any bus or
    the API comes up; ``--new`` lets an empty file become a new store. A missing one (or, with
    ``--new``, an empty one) is made a store only once a bus is up; when none comes up the
    daemon exits 1 with one line naming every bus and its reason, and leaves no database behind.
    """
    problem = record_problem(config) or ros2_problem(config)
    if problem is not None:
        refuse(problem)
        return 2
    try:
        lock = lock_database(config.database_path)
    except StoreRefused as exc:
        refuse(str(exc))
        return 1
    try:
        client = config.ros2.enabled and config.ros2.zenoh_mode == "client"
        listen = () if client else config.zenoh.listen  # a client listens nowhere
        problem = check_listen_endpoints(listen) or check_robot_id(config)
        if problem is not None:
            refuse(problem)
            return 1
        if twin is not None and not config.twin_buses:
            refuse(f"{source} has no bus on the twin", option="--sim")
            return 2
        return _run_service(config, source, twin, new=new, refuse=refuse)
    finally:
        lock.release()
        _ignore_signals()


def _run_service(
    config: HubotConfig, source: Path, twin: TwinOptions | None, *, new: bool, refuse: Refuse
) -> int:
    """:func:`run_daemon` once its checks have passed: the robot built, its stages started in
    order, the control loop run until a signal stops it."""
    notifier = SystemdNotifier()
    spec = AppConfig(
        config,
        source=source,
        twin=twin,
        # Once per watchdog period, from the control loop itself: a stalled loop stops the
        # pings and systemd restarts the service.
        watchdog_ping=lambda: notifier.watchdog_tick(time.monotonic()),
    )
    app = App(spec)
    try:
        app.open()
    except (ConfigError, ValueError) as exc:
        refuse(str(exc))
        return 2
    except RecordingError as exc:  # the live view's port taken, say
        refuse(f"recording: {exc}")
        return 1
    with app:
        return _serve(app, notifier, new=new, refuse=refuse)


def _serve(app: App, notifier: SystemdNotifier, *, new: bool, refuse: Refuse) -> int:
    """The stages of :func:`run_daemon` on the open ``app``, then the control loop."""
    config, daemon = app.config, app.daemon_
    api: ZenohApi | None = None

    def on_stop(signum: int, _frame: FrameType | None) -> None:
        # Only a flag: the control loop does the work on its own thread. The first parks and
        # stops, a second one forces torque off (Daemon.request_stop).
        log.info("%s: stopping", signal.Signals(signum).name)
        daemon.request_stop()

    def on_logged(signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        if signum == signal.SIGHUP:
            log.info("SIGHUP: logged, nothing reloaded (restart the service to apply changes)")
        elif signum == signal.SIGUSR1:
            mode = api.mode if api is not None else "-"
            log.info(
                "SIGUSR1: status: %s, mode %s, %d joints, robot %s, database %s",
                daemon.state.value, mode, len(daemon.joints), config.robot_id,
                config.database_path,
            )  # fmt: skip
        else:
            log.info("%s: ignored", name)

    def opened_store() -> KnowledgeStore | None:
        """The knowledge store, closed with the app; None once ``refuse`` was told why not."""
        try:
            store = open_store(config, new=new)
        except StoreRefused as exc:
            refuse(str(exc))
            return None
        app.callback(store.close)
        return store

    for signum in STOP_SIGNALS:
        signal.signal(signum, on_stop)
    for signum in LOGGED_SIGNALS:
        signal.signal(signum, on_logged)
    # An existing database is checked (read-only: empty, foreign, damaged), migrated and
    # opened before anything moves, so a file that cannot be used is refused, unchanged, with
    # the motors untouched and the activation is not followed by a migration. A missing one
    # (or, with --new, an empty one) is only made a store once a bus is up: a daemon that could
    # not reach its robot leaves no empty database behind (its directory was checked with the
    # lock).
    store: KnowledgeStore | None = None
    made_later = not os.path.lexists(config.database_path) or (
        new and is_empty(config.database_path)
    )
    if not made_later:
        store = opened_store()
        if store is None:
            return 1
    notifier.status("starting: opening buses")
    # Daemon.startup logs each bus that did not come up; when none did, the one summary line
    # below says it all, so those lines are held back and only logged otherwise.
    with _held_errors(logging.getLogger(Daemon.__module__)) as held:
        try:
            app.start_buses()
            up = True
        except RuntimeError:
            up = False
    if not up:
        summary = "no bus came up: " + "; ".join(
            f"{b.name}: {_bus_reason(b)}" for b in daemon.buses
        )
        refuse(summary)
        notifier.status(f"failed: {summary}")
        return 1
    for record in held:
        logging.getLogger(record.name).handle(record)
    if store is None:
        store = opened_store()  # created now that a bus is up
        if store is None:
            return 1
    where = "the in-process twin" if app.robot is not None else str(app.spec.source)
    log.info(
        "hubotd %s running on %s at %g Hz; knowledge database %s (%d trials so far)",
        config.robot_id,
        where,
        config.control.rate_hz,
        config.database_path,
        store.trial_count(),
    )
    api = app.open_api()
    # The trial loop is attached before the API starts: its queryables and liveliness token
    # must never answer "no hand-to-hand learning loop" to an early client.
    handover = app.handover_loop(store, events=api.trial_event)
    api.handover = handover
    api.start()
    daemon.feed_watchdogs()  # the API's start can take longer than a drive's watchdog
    handover.start()
    last_state = [daemon.state]

    def on_cycle(d: Daemon) -> None:
        api.publish(d)
        if d.state is not last_state[0]:  # systemd's STATUS= follows the lifecycle
            last_state[0] = d.state
            notifier.status(f"{d.state.value}: {len(d.joints)} joints")

    daemon.on_cycle = on_cycle
    app.start_behaviour(store)
    log.info(
        "Zenoh API: hubot/%s/ on %s; try: hubot --connect %s --robot-id %s status",
        config.robot_id,
        ", ".join(config.zenoh.listen),
        config.zenoh.listen[0] if config.zenoh.listen else "ENDPOINT",
        config.robot_id,
    )
    daemon.feed_watchdogs()  # and the threads' start: the first cycle is still to come
    notifier.ready()
    notifier.status(f"running: {len(daemon.joints)} joints at {config.control.rate_hz:g} Hz")
    daemon.run()
    notifier.stopping()
    return 0 if daemon.state is DaemonState.STOPPED else 1
