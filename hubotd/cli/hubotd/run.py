"""``hubotd run``: the daemon as a service — config, buses (or the in-process twin), the loop.

``hubotd run --sim`` starts the twin in this process (PyBullet, emulated servos and ODrives on
in-memory links, lockstep with the control loop) and drives it through the real drivers;
``hubotd run --config FILE`` drives what the file names: hardware, or a separate ``hubotd twin``
through its endpoints file. Signals only set flags (the first parks and stops, a second forces
torque off); systemd hears READY=1 after activation, WATCHDOG=1 from the control loop, STATUS=
with the state, STOPPING=1 on the way out.

Before anything heavy starts (the twin, the buses, the database), :func:`run` refuses what would
disturb another daemon: a database another process writes, under this name, a symbolic link or
a hard link (its :class:`WriterLock`, exit 1), a listen endpoint that cannot be bound (exit 1),
and a robot id whose ``alive`` token already answers on the Zenoh network the daemon connects
to (exit 1). Command-line endpoints go through the configuration file's rules (exit 2). A
database path where the file could not be created or written is refused before the lock, naming
the reason (exit 1).

An existing database is checked read-only and opened before the buses start: a damaged, foreign
or zero-length file is refused (exit 1), byte for byte as it was, before any bus or the API comes
up; ``--new`` lets an empty file become a new store. A missing one (or, with ``--new``, an empty
one) is made a store only once a bus is up; when none comes up the daemon exits 1 with one line
naming every bus and its reason, and leaves no database behind.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import time
from collections.abc import Iterator
from datetime import datetime
from pathlib import Path
from types import FrameType

from hubotd.api.server import ZenohApi
from hubotd.app import (
    App,
    AppConfig,
    RecordingError,
    StoreRefused,
    TwinOptions,
    check_listen_endpoints,
    check_robot_id,
    database_error,
    is_empty,
    offer_point,
    open_store,
    posture,
    record_problem,
)
from hubotd.config import HubotConfig, load_config, sim_config_path
from hubotd.drivers.base import MotorBus
from hubotd.drivers.errors import ConfigError
from hubotd.knowledge.store import (
    KnowledgeStore,
    KnowledgeStoreError,
    WriterLock,
    location_problem,
)
from hubotd.service.daemon import Daemon, DaemonState
from hubotd.service.sdnotify import SystemdNotifier

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints unless the config says otherwise (the network rule).

log = logging.getLogger("hubotd")

#: Signals that park and stop like SIGTERM (their default would end the daemon unparked).
_STOP_SIGNALS = tuple(
    getattr(signal, name)
    for name in (
        "SIGTERM", "SIGINT", "SIGQUIT", "SIGALRM", "SIGVTALRM", "SIGPROF", "SIGXCPU",
        "SIGXFSZ", "SIGPWR", "SIGSTKFLT",
    )
    if hasattr(signal, name)
)  # fmt: skip
#: Signals that are logged and change nothing.
_LOGGED_SIGNALS = (signal.SIGHUP, signal.SIGUSR1, signal.SIGUSR2)


class _IsoFormatter(logging.Formatter):
    """Log times as ISO-8601 with milliseconds and the UTC offset: 2025-01-31T14:02:03.141+01:00."""

    def formatTime(self, record: logging.LogRecord, datefmt: str | None = None) -> str:
        when = datetime.fromtimestamp(record.created).astimezone()
        return when.isoformat(timespec="milliseconds")


def _setup_logging(level: str) -> None:
    """One line per event on stderr; timestamped unless journald (JOURNAL_STREAM) adds its own."""
    handler = logging.StreamHandler(sys.stderr)
    if os.environ.get("JOURNAL_STREAM"):
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    else:
        handler.setFormatter(_IsoFormatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
    logging.basicConfig(level=level, handlers=[handler])


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "run",
        help="run the robot daemon (hardware, a separate twin, or --sim)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("--config", type=Path, metavar="FILE", help="the robot's TOML configuration")
    p.add_argument(
        "--sim",
        action="store_true",
        help="run the twin in this process (config/sim.toml unless --config is given)",
    )
    p.add_argument("--robot-id", metavar="ID", help="override robot_id (Zenoh keys hubot/ID/)")
    p.add_argument("--db", type=Path, metavar="FILE", help="override the knowledge database")
    p.add_argument(
        "--new",
        action="store_true",
        help="start a new knowledge store in an empty (0-byte) database file, which is "
        "otherwise refused as a truncated database; a file that holds a database is opened as "
        "always",
    )
    p.add_argument(
        "--zenoh-listen",
        action="append",
        metavar="ENDPOINT",
        help="override zenoh.listen (repeatable; loopback unless secured in the config)",
    )
    p.add_argument(
        "--gui", action="store_true", help="with --sim: show the PyBullet window (needs a display)"
    )
    p.add_argument(
        "--person",
        choices=("none", "standing", "seated"),
        help="with --sim: a simulated person with a blue glove in front of the robot (default "
        "none; standing with --offer)",
    )
    p.add_argument(
        "--offer",
        metavar="X,Y,Z",
        help="with --sim: the person holds the gloved hand out at this point (m, the robot's "
        "base frame, e.g. 0.36,-0.25,1.0); 'hubot mode handover' then runs hand-to-hand trials "
        "towards the hand the head camera sees, scored with 'hubot eval'",
    )
    p.add_argument(
        "--record",
        type=Path,
        metavar="DIR",
        help="record the session into DIR: one MCAP file per session (rotated), with the state, "
        "every command and score received, the applied commands and each bus's raw traffic, and "
        "each CAN bus as a candump .log (overrides [record] directory; docs/recording.md)",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="serve the same channels live to Foxglove on ws://127.0.0.1:8765 ([record] "
        "live_port), with the URDF and the transforms (needs the live extra: "
        "pip install 'hubotd[live]')",
    )
    p.add_argument(
        "--log-level",
        default="INFO",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="log level on stderr (default INFO)",
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    _setup_logging(args.log_level)
    if not args.sim and (args.person not in (None, "none") or args.offer is not None):
        print("hubotd run: --person and --offer need --sim (a person in the twin)", file=sys.stderr)
        return 2
    try:
        offer_point(args.offer)
    except ValueError as exc:
        print(f"hubotd run: {exc}", file=sys.stderr)
        return 2
    path = args.config or (sim_config_path() if args.sim else None)
    if path is None:
        print("hubotd run: give --config FILE, or --sim for the in-process twin", file=sys.stderr)
        return 2
    try:
        config = load_config(path).override(
            robot_id=args.robot_id,
            database_path=args.db,
            zenoh_listen=args.zenoh_listen,
            record=args.record,
            live=args.live,
        )
    except ConfigError as exc:
        print(f"hubotd run: {exc}", file=sys.stderr)
        return 2
    problem = record_problem(config)
    if problem is not None:
        print(f"hubotd run: {problem}", file=sys.stderr)
        return 2
    # One daemon per database: the lock is taken before the file is opened for writing, and
    # held until the daemon exits (the kernel drops it however the process ends).
    db = config.database_path
    with contextlib.suppress(OSError):  # what stands in the way is described just below
        db.parent.mkdir(parents=True, exist_ok=True)
    lock = WriterLock(db)
    try:
        problem = location_problem(db)
        if problem is not None:
            raise KnowledgeStoreError(problem)
        lock.acquire()
    except (OSError, KnowledgeStoreError) as exc:
        print(f"hubotd run: {database_error(db, exc)}", file=sys.stderr)
        return 1
    try:
        problem = check_listen_endpoints(config.zenoh.listen) or check_robot_id(config)
        if problem is not None:
            print(f"hubotd run: {problem}", file=sys.stderr)
            return 1
        return _serve(args, config, path)
    finally:
        lock.release()
        # The daemon has stopped: a late signal must not kill the exiting process (Python
        # restores the default handlers while it finalizes), so ignore them from here on.
        for signum in (*_STOP_SIGNALS, *_LOGGED_SIGNALS):
            with contextlib.suppress(OSError, ValueError):
                signal.signal(signum, signal.SIG_IGN)


def _open_store(config: HubotConfig, *, new: bool) -> KnowledgeStore | None:
    """The knowledge store, or None after saying on stderr why it cannot be opened."""
    try:
        return open_store(config, new=new)
    except StoreRefused as exc:
        print(f"hubotd run: {exc}", file=sys.stderr)
        return None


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


def _serve(args: argparse.Namespace, config: HubotConfig, path: Path) -> int:
    notifier = SystemdNotifier()
    twin = None
    if args.sim:
        if not config.twin_buses:
            print(f"hubotd run --sim: {path} has no bus on the twin", file=sys.stderr)
            return 2
        twin = TwinOptions(gui=args.gui, person=posture(args.person), offer=offer_point(args.offer))
    spec = AppConfig(
        config,
        source=Path(path),
        twin=twin,
        # Once per watchdog period, from the control loop itself: a stalled loop stops the
        # pings and systemd restarts the service.
        watchdog_ping=lambda: notifier.watchdog_tick(time.monotonic()),
    )
    app = App(spec)
    try:
        app.open()
    except (ConfigError, ValueError) as exc:
        print(f"hubotd run: {exc}", file=sys.stderr)
        return 2
    except RecordingError as exc:  # the live view's port taken, say
        print(f"hubotd run: recording: {exc}", file=sys.stderr)
        return 1
    with app:
        return _serve_app(app, args, config, path, notifier)


def _serve_app(
    app: App, args: argparse.Namespace, config: HubotConfig, path: Path, notifier: SystemdNotifier
) -> int:
    daemon = app.daemon_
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

    for signum in _STOP_SIGNALS:
        signal.signal(signum, on_stop)
    for signum in _LOGGED_SIGNALS:
        signal.signal(signum, on_logged)
    # An existing database is checked (read-only: empty, foreign, damaged), migrated and
    # opened before anything moves, so a file that cannot be used is refused, unchanged, with
    # the motors untouched and the activation is not followed by a migration. A missing one
    # (or, with --new, an empty one) is only made a store once a bus is up: a daemon that could
    # not reach its robot leaves no empty database behind (its directory was checked with the
    # lock).
    store: KnowledgeStore | None = None
    made_later = not os.path.lexists(config.database_path) or (
        args.new and is_empty(config.database_path)
    )
    if not made_later:
        store = _open_store(config, new=args.new)
        if store is None:
            return 1
        app.callback(store.close)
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
        print(f"hubotd run: {summary}", file=sys.stderr)
        notifier.status(f"failed: {summary}")
        return 1
    for record in held:
        logging.getLogger(record.name).handle(record)
    if store is None:
        store = _open_store(config, new=args.new)  # created now that a bus is up
        if store is None:
            return 1
        app.callback(store.close)
    where = "the in-process twin" if app.robot is not None else str(path)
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
