"""The one-shot commands: one query to ``cmd/<verb>`` (``estop``, ``reset``, ``reboot``,
``clear_errors``, ``mode``, ``handover``, ``joints``, ``base``) and its answer, and the joint
goals of ``joints`` from names and values (:func:`parse_goal` reads one as a person types it).
Payloads: ``docs/api.md``.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from typing import Any

from hubotd.client.connection import Target, UsageError, ask, open_session


def command(target: Target, verb: str, payload: Mapping[str, Any]) -> dict[str, Any]:
    """Send ``payload`` to ``cmd/<verb>`` on a session of its own: the daemon's ok answer (the
    errors of :func:`~hubotd.client.connection.ask`)."""
    with open_session(target) as session:
        return ask(session, target, f"cmd/{verb}", payload)


def answer_fields(answer: Mapping[str, Any]) -> str:
    """``k=v`` for each field of an answer but ``schema`` and ``ok``: strings bare, else JSON."""
    return " ".join(
        f"{k}={v if isinstance(v, str) else json.dumps(v, separators=(',', ':'))}"
        for k, v in answer.items()
        if k not in ("schema", "ok")
    )


def parse_goal(text: str) -> tuple[str, float]:
    """A joint goal ``NAME=VALUE`` as a person types it (the value a finite number, rad or
    degrees as the command says); ValueError in words."""
    name, sep, value = text.partition("=")
    if not sep or not name.strip():
        raise ValueError(f"{text!r}: expected NAME=VALUE, e.g. r_elbow=0.5")
    try:
        number = float(value.strip())
    except ValueError:
        number = math.nan
    if not math.isfinite(number):
        raise ValueError(f"{text!r}: {value!r} is not a finite number")
    return name.strip(), number


def joint_goals(goals: Iterable[tuple[str, float]], degrees: bool = False) -> dict[str, float]:
    """The ``goals`` of a ``cmd/joints`` payload, in rad: :class:`UsageError` for a joint given
    twice (which of the two was meant is not for the client to guess)."""
    out: dict[str, float] = {}
    for name, value in goals:
        if name in out:
            raise UsageError(f"joints: {name} is given twice")
        out[name] = math.radians(value) if degrees else value
    return out
