"""The API's payload codec: UTF-8 JSON objects with a schema version, validated on receipt.

Pure functions, no Zenoh: the server decodes with them, the clients encode with them, and both
agree on :data:`SCHEMA` and :data:`MODES`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from typing import Any

#: The payload schema this daemon speaks (``"schema": 1`` in every payload).
SCHEMA = 1

#: The behaviour modes ``cmd/mode`` accepts (seed 2004 Fig. 8, and manual).
MODES = ("manual", "search", "interaction", "imitation")


class PayloadError(ValueError):
    """A payload that is not what the key expects; the message is the reply."""


def encode(obj: Mapping[str, Any]) -> bytes:
    """A payload: ``obj`` as compact UTF-8 JSON with the schema version."""
    return json.dumps({"schema": SCHEMA, **obj}, separators=(",", ":")).encode()


def decode(
    raw: bytes, *, required: tuple[str, ...] = (), allowed: tuple[str, ...] | None = None
) -> dict[str, Any]:
    """The JSON object of a payload; raises :class:`PayloadError` naming what is wrong."""
    try:
        obj = json.loads(raw.decode("utf-8")) if raw else {}
    except UnicodeDecodeError:
        raise PayloadError("payload is not UTF-8 text: expected a JSON object") from None
    except json.JSONDecodeError as exc:
        raise PayloadError(
            f"payload is not JSON ({exc.msg} at {exc.pos}): expected an object"
        ) from None
    if not isinstance(obj, dict):
        raise PayloadError(f"payload is a JSON {type(obj).__name__}: expected an object")
    schema = obj.get("schema", SCHEMA)
    if schema != SCHEMA:
        raise PayloadError(f"schema {schema!r}: this daemon speaks schema {SCHEMA}")
    missing = [k for k in required if k not in obj]
    if missing:
        raise PayloadError(f"missing field(s) {', '.join(missing)}")
    if allowed is not None:
        extra = sorted(set(obj) - {"schema", *allowed})
        if extra:
            expected = ", ".join(allowed) or "no fields"
            raise PayloadError(f"unknown field(s) {', '.join(extra)}: expected {expected}")
    return obj


def number(obj: Mapping[str, Any], key: str) -> float:
    """Field ``key`` of ``obj`` as a finite float; raises :class:`PayloadError` otherwise."""
    value = obj.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise PayloadError(f"field {key!r} = {value!r}: expected a finite number")
    return float(value)
