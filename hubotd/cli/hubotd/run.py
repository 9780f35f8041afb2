"""``hubotd run``: the daemon as a service — config, buses (or the in-process twin), the loop.

``hubotd run --sim`` starts the twin in this process (PyBullet, emulated servos and ODrives on
in-memory links, lockstep with the control loop) and drives it through the real drivers;
``hubotd run --config FILE`` drives what the file names: hardware, or a separate ``hubotd twin``
through its endpoints file. Signals only set flags (the first parks and stops, a second forces
torque off); systemd hears READY=1 after activation, WATCHDOG=1 from the control loop, STATUS=
with the state, STOPPING=1 on the way out.

The checks before anything heavy starts and the service are :mod:`hubotd.app`'s
(:func:`~hubotd.app.run_daemon`: the refusals and their exit codes, the stages, the signals,
systemd); this module parses the arguments, loads the configuration and prints.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from hubotd.app import TwinOptions, offer_point, posture, run_daemon, setup_logging
from hubotd.config import load_config, sim_config_path
from hubotd.drivers.errors import ConfigError
from hubotd.recording.profiles import PROFILES
from hubotd.sim_backend.realism import load as load_realism

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints unless the config says otherwise (the network rule).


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
        "--realism",
        metavar="NAME|FILE",
        help="with --sim: how rough the twin's wires are: ideal, bench, rough or a TOML file "
        '(overrides [twin] realism; docs/twin.md, "Realism")',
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
        "--record-profile",
        choices=PROFILES,
        help="what the MCAP files hold ([record] profile): json (default), every message with "
        "its JSON schema; ros2, the ROS 2 topics (joint_states, tf, tf_static, "
        "robot_description, odom, diagnostics) as CDR that ROS 2 tools read, needs the ros2 "
        "extra: pip install 'hubotd[ros2]' (docs/recording.md)",
    )
    p.add_argument(
        "--live",
        action="store_true",
        help="serve the same channels live to Foxglove on ws://127.0.0.1:8765 ([record] "
        "live_port), with the URDF and the transforms (needs the live extra: "
        "pip install 'hubotd[live]')",
    )
    p.add_argument(
        "--ros2",
        action="store_true",
        help="be a ROS 2 node in rmw_zenoh's format as well ([ros2] enabled): joint_states, tf, "
        "tf_static, robot_description, odom, diagnostics, cmd_vel and the ~/estop and ~/reset "
        "services, the daemon's listener the router ROS 2 nodes connect to (needs the ros2 "
        "extra: pip install 'hubotd[ros2]'; docs/ros2.md)",
    )
    p.add_argument(
        "--log-level",
        default="INFO",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="log level on stderr (default INFO)",
    )
    p.set_defaults(handler=run)


def _refuse(message: str, option: str = "") -> None:
    print(f"hubotd run{' ' + option if option else ''}: {message}", file=sys.stderr)


def run(args: argparse.Namespace) -> int:
    """The command line checked and the configuration loaded, then the daemon
    (:func:`hubotd.app.run_daemon`: the checks before it starts, the service); the exit
    status."""
    setup_logging(args.log_level)
    if not args.sim and (args.person not in (None, "none") or args.offer is not None):
        print("hubotd run: --person and --offer need --sim (a person in the twin)", file=sys.stderr)
        return 2
    if not args.sim and args.realism is not None:
        _refuse(
            "--realism needs --sim (the in-process twin; `hubotd twin --realism` for a "
            "separate one)"
        )
        return 2
    try:
        realism = load_realism(args.realism) if args.realism is not None else None
    except ValueError as exc:
        _refuse(str(exc), "--realism")
        return 2
    try:
        offer = offer_point(args.offer)
    except ValueError as exc:
        _refuse(str(exc))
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
            ros2=args.ros2,
            record_profile=args.record_profile,
        )
    except ConfigError as exc:
        _refuse(str(exc))
        return 2
    twin = (
        TwinOptions(gui=args.gui, person=posture(args.person), offer=offer, realism=realism)
        if args.sim
        else None
    )
    return run_daemon(config, Path(path), twin, new=args.new, refuse=_refuse)
