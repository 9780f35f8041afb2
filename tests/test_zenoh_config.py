"""Zenoh configs keep to loopback with scouting off, and two sessions talk over them."""

from __future__ import annotations

import json
import threading

import zenoh
from support import free_port

from hubotd.api.session import loopback_config


def test_scouting_is_off_and_endpoints_are_exactly_the_given_ones() -> None:
    config = loopback_config("peer", listen=["tcp/127.0.0.1:17999"])
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:17999"]
    assert json.loads(config.get_json("connect/endpoints")) == []
    # a user's block cannot switch discovery back on
    sneaky = "{scouting: {multicast: {enabled: true}, gossip: {enabled: true}}}"
    config = loopback_config("client", connect=["tcp/127.0.0.1:1"], extra_json5=sneaky)
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False


def test_a_client_reaches_a_peer_on_loopback() -> None:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    got = threading.Event()
    received: list[bytes] = []

    def on_sample(sample: zenoh.Sample) -> None:
        received.append(sample.payload.to_bytes())
        got.set()

    with zenoh.open(loopback_config("peer", listen=[endpoint])) as server:
        sub = server.declare_subscriber("hubot/test/ping", on_sample)
        try:
            with zenoh.open(loopback_config("client", connect=[endpoint])) as client:
                for _ in range(50):  # the subscription takes a moment to propagate
                    client.put("hubot/test/ping", b"hello")
                    if got.wait(0.1):
                        break
        finally:
            sub.undeclare()
    assert received and received[0] == b"hello"
