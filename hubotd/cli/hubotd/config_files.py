"""``hubotd config``: the configurations shipped inside the package, to start a robot's from.

``hubotd config example`` prints the annotated configuration of the real robot (every bus on
hardware), ``--sim`` the one of ``hubotd run --sim`` (every bus on the in-process twin),
``--remote`` the secure remote-use profile; ``hubotd config dir`` prints where the installed
package keeps them and the synthetic persons' files. They are package data, so this works from
any directory after ``pip install .``.
"""

from __future__ import annotations

import argparse
import sys

from hubotd import resources


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "config",
        help="print a shipped configuration to start from (hubotd config example > robot.toml)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    sub = p.add_subparsers(dest="config_command", metavar="COMMAND", required=True)
    ex = sub.add_parser(
        "example",
        help="print an annotated configuration (the real robot's unless --sim or --remote)",
        description="Print an annotated configuration: redirect it to a file, edit it, then "
        "check it with `hubotd check-config FILE`.",
    )
    which = ex.add_mutually_exclusive_group()
    which.add_argument(
        "--sim",
        action="store_true",
        help="every bus on the in-process twin (what `hubotd run --sim` uses)",
    )
    which.add_argument(
        "--remote",
        action="store_true",
        help="the twin with the secure remote-use Zenoh profile (docs/remote.md)",
    )
    ex.set_defaults(handler=_example)
    d = sub.add_parser("dir", help="print the directory of the shipped configurations")
    d.set_defaults(handler=_dir)


def _example(args: argparse.Namespace) -> int:
    name = "sim.toml" if args.sim else "hubot-remote.toml" if args.remote else "hubot.toml"
    sys.stdout.write(resources.path(f"config/{name}").read_text("utf-8"))
    return 0


def _dir(_args: argparse.Namespace) -> int:
    print(resources.config_dir())
    return 0
