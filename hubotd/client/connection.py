"""How a client reaches the daemon: which daemon (:class:`Target`), the Zenoh session to it, its
keys, the queries and payloads that go over it, and the errors a client tells apart.

A session is a Zenoh *client* to the target's endpoints (with its extra settings file), a key is
``hubot/<robot id>/<name>``, and a payload is a JSON object of the schema of
:mod:`hubotd.api.payloads`. The other modules of the package reach the daemon through here only,
so there is one way to reach it and one set of errors.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeGuard

import zenoh

# The payload module is pure (json and math only, no numpy or drivers), so taking its constants
# keeps ``hubot`` starting fast, and the client cannot disagree with the daemon on them.
from hubotd.api.payloads import SCHEMA, encode, json_type
from hubotd.api.session import DEFAULT_ENDPOINT, loopback_config

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

POLL_S = 0.02  # how often the channels are polled while waiting
TOKEN_GRACE_S = 0.5  # how long a missing liveliness token may take to show up


class NoDaemon(Exception):
    """Nobody answered; the message says what was missing."""


class UsageError(Exception):
    """A problem with the settings: an endpoint, the extra settings file or another option the
    front end passed on. The messages name the command line's options (``--connect``,
    ``--config``), which is how people give them."""


class DaemonError(Exception):
    """The daemon answered with an error, or with something this client cannot read."""


#: A robot id: one segment of the keys ``hubot/<robot id>/...`` (the rule of the daemon's
#: configuration, ``hubotd.config.schema.ROBOT_ID_PATTERN``, which this layer may not import).
ROBOT_ID = re.compile(r"[A-Za-z0-9_-]+")


def parse_robot_id(text: str) -> str:
    """A robot id as a person types it; ValueError in words for one that cannot be a key's
    segment."""
    if not ROBOT_ID.fullmatch(text):
        raise ValueError(f"{text!r}: expected letters, digits, '_' or '-'")
    return text


@dataclass(frozen=True)
class Target:
    """The daemon to reach and how: its robot id, its endpoints (none: the default one), a
    JSON5 file of extra Zenoh settings for remote use (authentication, TLS) and how long to
    wait for a reply or the first state, in seconds."""

    robot_id: str = "hubot"
    connect: tuple[str, ...] = ()
    config: str | None = None
    timeout: float = 3.0

    @property
    def endpoints(self) -> list[str]:
        """The daemon's endpoints: those given, else the default one."""
        return list(self.connect or (DEFAULT_ENDPOINT,))

    def key(self, name: str) -> str:
        """The key ``name`` of this robot: ``hubot/<id>/<name>``."""
        return f"hubot/{self.robot_id}/{name}"


# --------------------------------------------------------------------------- sessions


#: A Zenoh endpoint: ``PROTOCOL/ADDRESS`` (the rule of the configuration file's endpoints).
_ENDPOINT = re.compile(r"[a-z][a-z0-9-]*/\S+")


def check_endpoints(target: Target) -> None:
    """:class:`UsageError` for an endpoint that is not ``PROTOCOL/ADDRESS``."""
    for endpoint in target.endpoints:
        if not _ENDPOINT.fullmatch(endpoint):
            raise UsageError(
                f"--connect {endpoint!r}: Endpoints must be of the form PROTOCOL/HOST:PORT, "
                f"e.g. {DEFAULT_ENDPOINT}"
            )


def zenoh_config(target: Target) -> zenoh.Config:
    """The client configuration of a session to ``target``, or :class:`UsageError`."""
    extra = None
    if target.config is not None:
        try:
            extra = Path(target.config).read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"--config {target.config}: {exc}") from None
    check_endpoints(target)
    try:
        return loopback_config("client", connect=target.endpoints, extra_json5=extra)
    except zenoh.ZError as exc:
        where = f"--config {target.config} or --connect" if extra else "--connect"
        raise UsageError(f"{where}: {zenoh_message(exc)}") from None


def zenoh_message(exc: zenoh.ZError) -> str:
    """Zenoh's message without the source location it appends (`` at /…/file.rs:86.``)."""
    return re.sub(r"\s+at /\S+\.rs:\d+\.?", "", str(exc)).strip()


@contextmanager
def open_session(target: Target) -> Iterator[zenoh.Session]:
    """A client session to the daemon, closed however the block ends."""
    config = zenoh_config(target)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:  # a client fails at once when nobody listens
        raise NoDaemon(f"cannot connect: {zenoh_message(exc)}") from None
    try:
        yield session
    finally:
        closing: Any = session  # untyped in zenoh's stubs
        closing.close()


def finite_number(value: object) -> TypeGuard[int | float]:
    """Whether ``value`` is a finite JSON number (not a bool): what a client takes from a
    daemon's payload as a figure."""
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def decode(raw: bytes, what: str) -> dict[str, Any]:
    """A daemon payload as a JSON object of our schema, or :class:`DaemonError`.

    Stricter than :func:`hubotd.api.payloads.decode`, which lets a client leave the schema out:
    whatever the daemon sends carries its schema, and another (or none) is worth saying so."""
    try:
        obj = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise DaemonError(f"{what}: the payload is not a JSON object: {raw[:80]!r}") from None
    if not isinstance(obj, dict):
        raise DaemonError(f"{what}: the payload is a JSON {json_type(obj)}, not an object")
    if obj.get("schema") != SCHEMA:
        raise DaemonError(
            f"{what}: the daemon speaks schema {obj.get('schema')!r}; "
            f"this hubot speaks schema {SCHEMA} (upgrade one of them)"
        )
    return obj


# --------------------------------------------------------------------------- queries

#: The sequence numbers of this process's queries, from 1 (0 means "not numbered"); next() on
#: a count is atomic, so threads asking at once still get distinct, rising numbers.
_SEQUENCE = itertools.count(1)


def get_as_self(session: zenoh.Session, key: str, data: bytes, timeout: float) -> list[zenoh.Reply]:
    """``session.get`` that says who asks: the query carries this session's id (its source
    info), so a recording daemon can name the sender, and with mutual TLS its certificate's
    name (docs/recording.md). Zenoh only sends it when told to."""
    querier: Any = session.declare_querier(key, timeout=timeout)  # untyped in zenoh's stubs
    # Numbered in the order asked: the daemon may be handed two queries in either order, and
    # an e-stop sent after a reset must stay the last word (docs/api.md, "Order").
    sn = next(_SEQUENCE)
    try:
        return list(querier.get(payload=data, source_info=zenoh.SourceInfo(querier.id, sn)))
    finally:
        querier.undeclare()


def ask(
    session: zenoh.Session,
    target: Target,
    name: str,
    payload: Mapping[str, Any],
    timeout: float | None = None,
) -> dict[str, Any]:
    """One query to ``name``: the daemon's ok answer; :class:`DaemonError` with its error text,
    or :class:`NoDaemon` when nobody serves the key or no reply comes within the timeout (the
    target's, unless ``timeout`` is given)."""
    wait = target.timeout if timeout is None else timeout
    data = encode(payload)  # the daemon's own encoding: compact JSON with the schema
    reply = next(iter(get_as_self(session, target.key(name), data, wait)), None)
    if reply is None:  # no queryable on that key (or the ACL denies it): nobody is this robot
        raise NoDaemon(f"nobody serves {target.key(name)}")
    if reply.ok is not None:
        return decode(reply.ok.payload.to_bytes(), name)
    assert reply.err is not None
    raw = reply.err.payload.to_bytes()
    try:
        parsed = json.loads(raw)
    except ValueError:  # also UnicodeDecodeError
        parsed = None
    if not isinstance(parsed, dict):
        # Not a daemon's reply_err: Zenoh's own (``Timeout``) when nobody answered in time.
        raise NoDaemon(f"no reply on {name} within {wait:g} s ({raw.decode(errors='replace')})")
    error = decode(raw, name)  # another schema is the daemon's answer too, not NoDaemon
    raise DaemonError(str(error.get("error", error)))
