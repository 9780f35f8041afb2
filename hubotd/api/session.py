"""Zenoh session configs that keep to the network rule: loopback unless configured otherwise.

Every Zenoh session the project opens is built here (or from a user's JSON5 block passed
through), so none of them has multicast or gossip scouting on, and the default endpoints are on
127.0.0.1 only. The remote profile (usrpwd, mutual TLS, access control): ``docs/remote.md``.
"""

from __future__ import annotations

import ipaddress
import json
import re
from collections.abc import Sequence

import zenoh

#: Where the daemon listens by default (docs/design.md §5).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

#: Zenoh link protocols whose address is a host on a network (others are local to the machine).
NETWORK_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws")

#: What a listen endpoint beyond loopback needs; the configuration file's and the command
#: line's error both say it.
EXPOSED_LISTEN_EXPECTED = (
    "a loopback endpoint, or authentication in zenoh.config_json5: "
    "transport.auth.usrpwd.dictionary_file for any link, or enable_mtls for a "
    "tls/quic link; remote use is opt-in and authenticated"
)


def is_loopback(endpoint: str) -> bool:
    """True for an endpoint only this machine can reach (127.0.0.0/8, ::1, localhost, unix...)."""
    protocol, _, address = endpoint.partition("/")
    if protocol not in NETWORK_PROTOCOLS:
        return True  # unix sockets, pipes, serial: local to the machine
    address = re.split(r"[?#]", address, maxsplit=1)[0]
    host = address.rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: assume it is on the network


def authentication(extra_json5: str | None) -> tuple[bool, bool]:
    """(usrpwd, mutual TLS) as a user's JSON5 block turns them on; raises ``zenoh.ZError``."""
    if not extra_json5:
        return False, False
    cfg = zenoh.Config.from_json5(extra_json5)
    usrpwd = bool(json.loads(cfg.get_json("transport/auth/usrpwd/dictionary_file")))
    mtls = json.loads(cfg.get_json("transport/link/tls/enable_mtls")) is True
    return usrpwd, mtls


def unauthenticated_listen(
    listen: Sequence[str], *, usrpwd: bool = False, mtls: bool = False
) -> list[int]:
    """Indices of the listen endpoints beyond loopback that nothing authenticates.

    The one rule for ``zenoh.listen`` in a file and ``--zenoh-listen`` on the command line:
    usrpwd guards every link, mutual TLS only tls/quic links."""
    refused = []
    for i, endpoint in enumerate(listen):
        if is_loopback(endpoint):
            continue
        tls_link = endpoint.split("/", 1)[0] in ("tls", "quic")
        if usrpwd or (tls_link and mtls):
            continue
        refused.append(i)
    return refused


def loopback_config(
    mode: str = "peer",
    *,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    extra_json5: str | None = None,
) -> zenoh.Config:
    """A config with multicast and gossip scouting off and only the given endpoints.

    ``extra_json5`` (a user's block, e.g. auth/TLS/ACL) is applied first; the scouting switches
    are set afterwards so that no block can turn discovery back on by accident.
    """
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode {mode!r}: expected peer, client or router")
    config = zenoh.Config.from_json5(extra_json5) if extra_json5 else zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    # Always set both lists: the defaults would listen on tcp/[::]:0 (every interface).
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    return config
