"""Zenoh session configs that keep to the network rule: loopback unless configured otherwise.

Every Zenoh session the project opens is built here (or from a user's JSON5 block passed
through), so none of them has multicast or gossip scouting on, and the default endpoints are on
127.0.0.1 only. Facts and pitfalls: ``shared/reference/zenoh.md``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence

import zenoh

#: Where the daemon listens by default (docs/design.md §5).
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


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
