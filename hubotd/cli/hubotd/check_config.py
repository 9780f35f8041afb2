"""``hubotd check-config FILE``: validate a configuration and print the robot it describes.

Exit status 0 when the file is valid (the resolved robot on stdout, as text or ``--json``), 2
when it is not (every problem on stderr, one per line, each naming the key, the value and what
was expected). The text is :func:`hubotd.config.describe.describe`'s.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from hubotd.config import load_config
from hubotd.config.describe import describe
from hubotd.drivers.errors import ConfigError


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "check-config",
        help="validate a configuration file and print the resolved robot",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument("file", type=Path, metavar="FILE", help="the TOML configuration to check")
    p.add_argument(
        "--json", action="store_true", help="print the resolved configuration as one JSON object"
    )
    p.set_defaults(handler=run)


def run(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.file)
    except ConfigError as exc:
        for line in str(exc).splitlines():
            print(line, file=sys.stderr)
        return 2
    if args.json:
        json.dump(config.as_dict(), sys.stdout, indent=2, ensure_ascii=False)
        sys.stdout.write("\n")
    else:
        describe(config, sys.stdout)
    return 0
