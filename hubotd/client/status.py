"""The robot on one screen: the latest state of one robot and its text.

A :class:`View` subscribes to ``state/health``, ``state/joints``, ``state/base`` and the
liveliness token ``alive`` of one robot and asks ``knowledge/stats`` for the trials; a
:class:`Snapshot` is the latest of each, decoded, and :func:`render` draws it as plain text.
:func:`snapshot` takes one; :func:`watch` yields them about 5 times a second until the daemon's
token is withdrawn.
"""

from __future__ import annotations

import math
import textwrap
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import Any

import zenoh

from hubotd.api.payloads import SCHEMA
from hubotd.client.connection import (
    POLL_S,
    TOKEN_GRACE_S,
    DaemonError,
    NoDaemon,
    Target,
    ask,
    decode,
    open_session,
)
from hubotd.client.faults import device_problems

# Sessions come from hubotd.client.connection.open_session (loopback_config): multicast and
# gossip scouting off, 127.0.0.1 endpoints unless the user configures otherwise (the network rule).

WATCH_PERIOD_S = 0.2  # the snapshots of :func:`watch`: about 5 Hz
_BASE_GRACE_S = 0.3  # how long a view waits for state/base once health and joints are in
STATS_PERIOD_S = 1.0  # how often :func:`watch` asks knowledge/stats
STATS_TIMEOUT_S = 0.5  # :func:`watch`'s bound on that query, so the snapshots keep their rate


@dataclass
class Snapshot:
    """What the screen shows: the latest health, joints and base samples, decoded, and the
    answer of ``knowledge/stats`` (``None`` when there is none; ``knowledge_note`` says why: the
    daemon's error, or no reply, e.g. an evaluator whom the ACL denies the knowledge)."""

    robot_id: str
    endpoints: list[str]
    health: dict[str, Any]
    joints: dict[str, Any]
    health_age_s: float = 0.0
    joints_age_s: float = 0.0
    alive: bool = True
    base: dict[str, Any] | None = None
    knowledge: dict[str, Any] | None = None
    knowledge_note: str = ""

    def as_json(self) -> dict[str, Any]:
        h = self.health
        return {
            "schema": SCHEMA,
            "robot_id": self.robot_id,
            "endpoints": self.endpoints,
            "alive": self.alive,
            "state": h.get("state"),
            "mode": h.get("mode"),
            "loop": h.get("loop", {}),
            "faults": h.get("faults", {}),
            "stopped_parts": h.get("stopped_parts", []),
            "diagnostics": h.get("diagnostics", []),
            "buses": h.get("buses", {}),
            "joints": self.joints.get("joints", {}),
            "joints_t": self.joints.get("t"),
            "base": None
            if self.base is None
            else {k: v for k, v in self.base.items() if k != "schema"},
            "knowledge": None
            if self.knowledge is None
            else {k: v for k, v in self.knowledge.items() if k not in ("schema", "ok")},
        }


@dataclass
class Latest:
    """The latest sample of one key (a ring channel of one), with its time of receipt."""

    sub: Any
    what: str
    raw: bytes | None = None
    at: float = 0.0

    def poll(self) -> bool:
        got = False
        while (sample := self.sub.try_recv()) is not None:
            self.raw, self.at, got = sample.payload.to_bytes(), time.monotonic(), True
        return got

    def value(self) -> dict[str, Any]:
        assert self.raw is not None
        return decode(self.raw, self.what)


@dataclass
class View:
    """Subscriptions to health, joints, base and the liveliness token of one robot, and its
    ``knowledge/stats`` when asked (:meth:`ask_stats`)."""

    target: Target
    session: zenoh.Session
    health: Latest = field(init=False)
    joints: Latest = field(init=False)
    base: Latest = field(init=False)
    alive_sub: Any = field(init=False)
    alive: bool = False
    gone: bool = False
    knowledge: dict[str, Any] | None = None
    knowledge_note: str = "not asked"

    def __post_init__(self) -> None:
        self.health = self._latest("state/health")
        self.joints = self._latest("state/joints")
        self.base = self._latest("state/base")
        self.alive_sub = self.session.liveliness().declare_subscriber(
            self.target.key("alive"), zenoh.handlers.FifoChannel(16), history=True
        )

    def _latest(self, name: str) -> Latest:
        # A ring channel of one: only the latest sample counts, and no Python callback thread.
        key = self.target.key(name)
        return Latest(self.session.declare_subscriber(key, zenoh.handlers.RingChannel(1)), name)

    def poll(self) -> None:
        self.health.poll()
        self.joints.poll()
        self.base.poll()
        while (sample := self.alive_sub.try_recv()) is not None:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.alive, self.gone = False, True
            else:
                self.alive = True

    def wait_first(self) -> None:
        """Until the token and one sample of each key are in, or :class:`NoDaemon`."""
        start = time.monotonic()
        deadline = start + self.target.timeout
        token = self.session.liveliness().get(self.target.key("alive"), timeout=self.target.timeout)
        self.alive = next(iter(token), None) is not None  # prompt, even when there is none
        # The subscriber's history may still bring the token: a short grace, not the timeout.
        token_deadline = deadline if self.alive else min(deadline, start + TOKEN_GRACE_S)
        while True:
            self.poll()
            if self.alive and self.health.raw is not None and self.joints.raw is not None:
                # state/base comes with every joints sample; a moment for it, not a condition.
                base_deadline = min(deadline, time.monotonic() + _BASE_GRACE_S)
                while self.base.raw is None and time.monotonic() < base_deadline:
                    time.sleep(POLL_S)
                    self.base.poll()
                return
            now = time.monotonic()
            if now >= deadline or (not self.alive and now >= token_deadline):
                break
            time.sleep(POLL_S)
        t = f"{self.target.timeout:g} s"
        if not self.alive:
            raise NoDaemon(f"no liveliness token {self.target.key('alive')}")
        missing = [x.what for x in (self.health, self.joints) if x.raw is None]
        raise NoDaemon(f"the daemon is alive but published no {' or '.join(missing)} within {t}")

    def ask_stats(self, timeout: float | None = None) -> None:
        """``knowledge/stats`` into :attr:`knowledge`; on no answer ``None`` and a note why.

        Never an error for the view: a daemon without a trial loop answers with an error, and
        the remote profile's ACL denies an evaluator the knowledge (no reply at once)."""
        try:
            self.knowledge = ask(self.session, self.target, "knowledge/stats", {}, timeout)
            self.knowledge_note = ""
        except DaemonError as exc:
            self.knowledge, self.knowledge_note = None, str(exc)
        except NoDaemon:
            self.knowledge, self.knowledge_note = None, "knowledge/stats: no reply"

    def snapshot(self) -> Snapshot:
        now = time.monotonic()
        return Snapshot(
            robot_id=self.target.robot_id,
            endpoints=self.target.endpoints,
            health=self.health.value(),
            joints=self.joints.value(),
            health_age_s=now - self.health.at,
            joints_age_s=now - self.joints.at,
            alive=self.alive,
            base=None if self.base.raw is None else self.base.value(),
            knowledge=self.knowledge,
            knowledge_note=self.knowledge_note,
        )

    def close(self) -> None:
        for sub in (self.health.sub, self.joints.sub, self.base.sub, self.alive_sub):
            with suppress(zenoh.ZError):
                sub.undeclare()


@contextmanager
def open_view(target: Target) -> Iterator[View]:
    """A :class:`View` of ``target`` on a session of its own, both closed however the block
    ends."""
    with open_session(target) as session:
        view = View(target, session)
        try:
            yield view
        finally:
            view.close()


def snapshot(target: Target, stats: bool = True) -> Snapshot:
    """One snapshot of the robot once its first state is in (:class:`NoDaemon` if it does not
    come), with ``knowledge/stats`` unless ``stats`` is false."""
    with open_view(target) as view:
        view.wait_first()
        if stats:
            view.ask_stats()
        view.poll()  # the latest samples, after the query's round trip
        return view.snapshot()


def watch(view: View, period_s: float = WATCH_PERIOD_S) -> Iterator[Snapshot]:
    """Snapshots of ``view`` every ``period_s``, ``knowledge/stats`` asked about once a second;
    the iteration ends when the daemon's liveliness token is withdrawn (:attr:`View.gone`).
    The view must have its first state (:meth:`View.wait_first`)."""
    last_stats = -math.inf
    while True:
        if time.monotonic() - last_stats >= STATS_PERIOD_S:
            last_stats = time.monotonic()
            view.ask_stats(min(view.target.timeout, STATS_TIMEOUT_S))
        view.poll()
        if view.gone:
            return
        yield view.snapshot()
        time.sleep(period_s)


# --------------------------------------------------------------------------- the text


def _num(value: Any, fmt: str) -> str:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return "-"
    return format(value, fmt)


def _base_line(base: Mapping[str, Any] | None) -> str:
    if base is None:
        return "base: no odometry (no state/base sample)"
    yaw = base.get("yaw")
    deg = math.degrees(yaw) if isinstance(yaw, int | float) else None

    def n(value: Any, fmt: str) -> str:  # without the sign of a rounded -0
        text = _num(value, fmt)
        return text[1:] if text.startswith("-") and float(text) == 0 else text

    return (
        f"base: x {n(base.get('x'), '.3f')} m  y {n(base.get('y'), '.3f')} m"
        f"  yaw {n(deg, '.1f')} deg  v {n(base.get('v'), '.3f')} m/s"
        f"  w {n(base.get('w'), '.3f')} rad/s"
    )


def _trials_line(stats: Mapping[str, Any] | None, note: str = "") -> str:
    if stats is None:
        return f"trials: - ({note or 'no knowledge/stats'})"
    line = (
        f"trials: {_num(stats.get('trials'), 'd')} started,"
        f" {_num(stats.get('evaluations'), 'd')} evaluations; "
    )
    current, awaiting = stats.get("current_trial"), stats.get("awaiting")
    if isinstance(awaiting, list) and len(awaiting) == 2:
        return line + f"trial {awaiting[0]} running, awaiting a score for round {awaiting[1]}"
    if current is not None:
        return line + f"trial {current} running (the arm is moving; no score awaited)"
    return line + "no trial running"


def render(snap: Snapshot, width: int = 100) -> str:
    """The one-screen view of a snapshot (plain text, no escape codes)."""
    h, loop = snap.health, snap.health.get("loop", {})
    lines = [
        f"hubot {snap.robot_id}: {h.get('state', '?')}, mode {h.get('mode', '?')}"
        f"  [{'alive' if snap.alive else 'GONE'} at {', '.join(snap.endpoints)}]",
        f"loop {_num(loop.get('rate_hz'), '.1f')} Hz (target {_num(loop.get('target_hz'), 'g')})"
        f"  overruns {_num(loop.get('overruns'), 'd')}"
        f"  max cycle {_num(loop.get('max_cycle_ms'), '.1f')} ms"
        f"  cycles {_num(loop.get('cycles'), 'd')}",
    ]
    lines.append(_base_line(snap.base))
    lines.append(_trials_line(snap.knowledge, snap.knowledge_note))
    for what, age in (("health", snap.health_age_s), ("joints", snap.joints_age_s)):
        if age > 3.0:
            lines.append(f"! last {what} sample {age:.1f} s ago")
    lines += [
        "",
        f"{'joint':<18} {'pos rad':>8} {'pos deg':>8} {'vel rad/s':>9} {'effort Nm':>9}"
        f" {'temp C':>6}  status",
    ]
    joints = snap.joints.get("joints", {})
    device_faults = device_problems(h)
    for name, j in joints.items():
        if not isinstance(j, dict):
            continue
        pos = j.get("position")
        deg = math.degrees(pos) if isinstance(pos, int | float) else None
        problem = j.get("fault") or name in device_faults
        status = "FAULT" if problem else "stale" if j.get("stale") else "ok"
        lines.append(
            f"{name:<18} {_num(pos, '8.3f')} {_num(deg, '8.1f')} {_num(j.get('velocity'), '9.3f')}"
            f" {_num(j.get('effort'), '9.3f')} {_num(j.get('temperature'), '6.1f')}  {status}"
        )
    lines.append(f"({len(joints)} joints)")
    faults = device_problems(h)
    lines.append("")
    if faults:
        lines.append("faults:")
        lines += [f"  {name}: {'; '.join(words)}" for name, words in faults.items()]
    else:
        lines.append("faults: none")
    stopped = h.get("stopped_parts") or []
    lines.append(f"stopped parts: {', '.join(stopped) if stopped else 'none'}")
    # What the daemon makes of its figures, in words (hubotd.service.diagnosis).
    found = [d for d in h.get("diagnostics") or [] if isinstance(d, dict)]
    if found:
        lines.append("diagnostics:")
        for d in found:
            text = f"{d.get('level', '?')} {d.get('code', '?')}: {d.get('message', '')}"
            lines += textwrap.wrap(text, width, initial_indent="  ", subsequent_indent="      ")
    else:
        lines.append("diagnostics: none")
    lines.append("buses:")
    for bus, counters in (h.get("buses") or {}).items():
        if not isinstance(counters, dict):
            continue
        state = counters.get("state", "?")
        rest = " ".join(f"{k}={v}" for k, v in counters.items() if k != "state")
        lines += textwrap.wrap(
            f"{bus} {state}: {rest}", width, initial_indent="  ", subsequent_indent="      "
        )
    return "\n".join(lines)
