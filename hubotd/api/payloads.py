"""The API's payload codec: UTF-8 JSON objects with a schema version, validated on receipt.

Pure functions, no Zenoh: the server decodes with them, the clients encode with them, and both
agree on :data:`SCHEMA` and :data:`MODES`.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Mapping
from typing import TYPE_CHECKING, Any

from hubotd.knowledge.raters import UNKNOWN, check_rater

if TYPE_CHECKING:  # the payloads are pure: only the annotation names the daemon
    from hubotd.service.daemon import Daemon

#: The payload schema this daemon speaks (``"schema": 1`` in every payload).
SCHEMA = 1

#: The behaviour modes ``cmd/mode`` accepts (seed 2004 Fig. 8, and manual).
MODES = ("manual", "search", "interaction", "imitation", "handover")

#: The largest payload decoded, unless the daemon is configured otherwise. The longest valid
#: command (``cmd/joints`` naming every joint) is under 400 bytes; 64 KiB leaves room for any
#: future payload while a 10 MB one is refused before a byte of it is parsed.
MAX_PAYLOAD_BYTES = 64 * 1024

#: Queries per second each key answers in full, by default; more are refused at once, before
#: decoding, with a short error. A person scores a few times a minute and an operator sends a few
#: commands a second; a client streaming joint goals at the 100 Hz control rate stays under it.
#: Each sender has its own budget, so one client's flood never costs another's queries.
#: ``cmd/estop`` is never limited; ``cmd/reset`` has :data:`DEFAULT_RESET_RATE`.
DEFAULT_QUERY_RATE = 200.0

#: Resets per second each sender may ask for. A reset re-configures every faulted bus and drops
#: the running motion, so thousands a second from one client freeze the robot; a person resets
#: after an e-stop, a few times a minute at most, and a script retrying once a second stays far
#: under it. Per sender, so a flooder cannot use up the operator's reset.
DEFAULT_RESET_RATE = 5.0

#: The deepest nesting of arrays and objects a payload may have. Valid payloads nest two deep;
#: Python's JSON parser recurses and raises RecursionError near 1,000.
MAX_DEPTH = 16

#: How much of an offending value an error reply repeats.
SHOW_CHARS = 60


class PayloadError(ValueError):
    """A payload that is not what the key expects; the message is the reply."""


def encode(obj: Mapping[str, Any]) -> bytes:
    """A payload: ``obj`` as compact UTF-8 JSON with the schema version.

    JSON has no NaN or infinity: a non-finite float is sent as ``null``, so every receiver can
    parse what the daemon publishes.
    """
    body = {"schema": SCHEMA, **obj}
    try:
        return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()
    except ValueError:  # rare (a NaN fitness, an unknown temperature): the slow path
        return json.dumps(_finite(body), separators=(",", ":"), allow_nan=False).encode()


def _finite(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def json_type(value: object) -> str:
    """What ``value`` is in JSON's words (object, array, string, number, boolean, null): the
    error replies speak to clients in any language, not in Python's type names."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int | float):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list | tuple):
        return "array"
    if isinstance(value, Mapping):
        return "object"
    return type(value).__name__


def show(value: object, limit: int = SHOW_CHARS) -> str:
    """``value`` as JSON writes it (``null``, ``true``, ``"text"``), cut to ``limit``
    characters: an error reply never echoes a whole payload, and it quotes what the client sent
    in the client's notation."""
    try:
        text = json.dumps(value, ensure_ascii=False, allow_nan=True)
    except (TypeError, ValueError, RecursionError):  # not JSON, or an int too long to print
        try:
            text = repr(value)
        except (RecursionError, ValueError):
            return f"<a JSON {json_type(value)}>"
    if len(text) <= limit:
        return text
    return f"{text[:limit]}… ({len(text)} characters)"


def depth_exceeds(obj: Any, limit: int) -> bool:
    """Whether arrays and objects in ``obj`` nest deeper than ``limit`` (walked, not recursed:
    the check of a parsed payload cannot itself run out of stack)."""
    stack = [(obj, 1)]
    while stack:
        value, depth = stack.pop()
        if isinstance(value, dict):
            children: Any = value.values()
        elif isinstance(value, list):
            children = value
        else:
            continue
        if depth > limit:
            return True
        stack.extend((child, depth + 1) for child in children)
    return False


def decode(
    raw: bytes,
    *,
    required: tuple[str, ...] = (),
    allowed: tuple[str, ...] | None = None,
    max_bytes: int = MAX_PAYLOAD_BYTES,
) -> dict[str, Any]:
    """The JSON object of a payload; raises :class:`PayloadError` naming what is wrong.

    Whatever ``raw`` holds, this returns or raises PayloadError: never RecursionError,
    OverflowError or a parse of more than ``max_bytes``.
    """
    if len(raw) > max_bytes:
        raise PayloadError(f"payload of {len(raw)} bytes: the limit is {max_bytes} bytes")
    try:
        obj = json.loads(raw.decode("utf-8")) if raw else {}
    except UnicodeDecodeError:
        raise PayloadError("payload is not UTF-8 text: expected a JSON object") from None
    except json.JSONDecodeError as exc:
        # Python's messages end in "at" where they name a place ("Unterminated string
        # starting at"): the place is said once, in characters from the start.
        what = exc.msg.removesuffix(" at")
        raise PayloadError(
            f"payload is not JSON ({what} at character {exc.pos}): expected a JSON object"
        ) from None
    except RecursionError:
        raise PayloadError(f"payload nests deeper than {MAX_DEPTH} levels") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise PayloadError(f"payload is not usable JSON ({show(str(exc))})") from None
    if not isinstance(obj, dict):
        raise PayloadError(f"payload is a JSON {json_type(obj)}: expected a JSON object")
    if depth_exceeds(obj, MAX_DEPTH):
        raise PayloadError(f"payload nests deeper than {MAX_DEPTH} levels")
    schema = obj.get("schema", SCHEMA)
    if type(schema) is not int or schema != SCHEMA:  # true == 1 in Python, not in the schema
        raise PayloadError(f"schema {show(schema)}: this daemon speaks schema {SCHEMA}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise PayloadError(f"missing field(s) {', '.join(missing)}")
    if allowed is not None:
        extra = sorted(set(obj) - {"schema", *allowed})
        if extra:
            expected = ", ".join(allowed) or "no fields"
            names = show(", ".join(extra), 120).strip("'")
            raise PayloadError(f"unknown field(s) {names}: expected {expected}")
    return obj


def rater_of(value: object, user: str | None) -> str:
    """Who gives an ``eval`` score: the link's authenticated user when the session knows one
    (a client cannot score as someone else), else the payload's ``rater`` (free text, checked),
    else "unknown"."""
    if user is not None:
        if value is not None and (not isinstance(value, str) or value.strip() != user):
            raise PayloadError(
                f"rater {show(value)}: this link is authenticated as {user!r}, and a client "
                "scores only as its own user (leave rater out, or send that name)"
            )
        value = user
    if value is None:
        return UNKNOWN
    try:
        return check_rater(value)
    except ValueError as exc:
        raise PayloadError(str(exc)) from None


def number(obj: Mapping[str, Any], key: str) -> float:
    """Field ``key`` of ``obj`` as a finite float; raises :class:`PayloadError` otherwise."""
    value = obj.get(key)
    result = math.nan
    if isinstance(value, int | float) and not isinstance(value, bool):
        with contextlib.suppress(OverflowError):  # float() of a 400-digit integer
            result = float(value)
    if not math.isfinite(result):
        raise PayloadError(f"field {show(key)} = {show(value)}: expected a finite number")
    return result


def joints_payload(daemon: Daemon, now: float) -> dict[str, Any]:
    """The ``state/joints`` payload (without ``schema``): every joint of every bus that is up,
    measured, with the goal the last cycle commanded it (None: nothing was sent to it), and the
    cycle the sample belongs to. What the API publishes and a recording keeps (an experiment's
    recording builds it the same way, without a Zenoh session)."""
    goals = daemon.goals
    joints = {}
    for bus in daemon.buses:
        for name, s in bus.states().items():
            goal = goals.get(name)
            joints[name] = {
                "position": s.position,
                "velocity": s.velocity,
                "effort": s.effort,
                "temperature": s.temperature if math.isfinite(s.temperature) else None,
                "stale": s.stale,
                "fault": s.fault,
                "goal": goal if goal is not None and math.isfinite(goal) else None,
            }
    return {"t": now, "cycle": daemon.cycles, "joints": joints}
