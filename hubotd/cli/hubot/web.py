"""``hubot web``: the evaluation page — score, watch and stop the robot from a browser.

The server, its limits and its security checks are :mod:`hubotd.web.server` (``docs/web.md``);
this module parses ``hubot web``'s options (the address checked by
:func:`~hubotd.web.server.listen_address`: none that would open the page to the network without
HTTPS and credentials) and prints the page's URL once it is served.
"""

from __future__ import annotations

import argparse
import signal

from hubotd.cli.hubot.connection import EXIT_OK, target
from hubotd.web.server import DEFAULT_FATIGUE_LIMIT, listen_address, serve


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "web",
        help="the evaluation page: score, watch and stop the robot from a browser",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument(
        "--listen",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="where the page is served (default 127.0.0.1:8080; port 0 picks a free one); an "
        "address other than loopback needs --tls-cert, --tls-key and --config credentials",
    )
    p.add_argument("--tls-cert", metavar="PEM", help="HTTPS certificate (PEM)")
    p.add_argument("--tls-key", metavar="PEM", help="HTTPS private key (PEM)")
    p.add_argument(
        "--camera-connect",
        action="append",
        metavar="ENDPOINT",
        help="also take the head camera's frames from here: a hubotd twin publishes them on its "
        "own session (default tcp/127.0.0.1:7448); frames on the daemon's network are shown "
        "without it",
    )
    p.add_argument(
        "--fatigue-limit",
        type=int,
        default=DEFAULT_FATIGUE_LIMIT,
        metavar="N",
        help=f"scores per rater and session before the page stops asking that rater (default "
        f"{DEFAULT_FATIGUE_LIMIT})",
    )
    # The global options also after ``web`` (hubot web --connect EP --robot-id ID): SUPPRESS
    # leaves the global value alone unless given here.
    p.add_argument("--connect", action="append", default=argparse.SUPPRESS, metavar="ENDPOINT",
                   help="as hubot --connect")  # fmt: skip
    p.add_argument(
        "--robot-id", default=argparse.SUPPRESS, metavar="ID", help="as hubot --robot-id"
    )
    p.add_argument(
        "--config", default=argparse.SUPPRESS, metavar="JSON5FILE", help="as hubot --config"
    )
    p.set_defaults(handler=cmd_web)


def cmd_web(args: argparse.Namespace) -> int:
    host, port = listen_address(
        args.listen,
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
        config=args.config,
        fatigue_limit=args.fatigue_limit,
    )
    where = target(args)

    def ready(url: str, role: str) -> None:
        print(
            f"hubot web: {url} (robot {where.robot_id}, role {role}; "
            f"daemon at {', '.join(where.endpoints)})",
            flush=True,
        )
        # uvicorn catches SIGINT and SIGTERM to shut down gracefully, then raises them again
        # for the handlers that were there before: these make that a clean exit 0.
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda _n, _f: None)

    serve(
        where,
        host,
        port,
        tls_cert=args.tls_cert,
        tls_key=args.tls_key,
        fatigue_limit=args.fatigue_limit,
        camera_connect=args.camera_connect or (),
        on_ready=ready,
    )
    return EXIT_OK
