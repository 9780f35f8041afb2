"""The daemon's Zenoh API: state out, commands in, all under ``hubot/<robot_id>/``.

Keys (``docs/design.md`` §8; payloads in ``docs/api.md``):

- publications: ``state/joints`` (decimated from the control loop, default 50 Hz),
  ``state/base``, ``state/health`` (1 Hz), ``state/mode`` (on change);
- queryables: ``cmd/estop``, ``cmd/reset``, ``cmd/mode``, ``cmd/joints`` (manual mode only),
  ``cmd/base``, ``cmd/handover`` (a target for a hand-to-hand trial), ``eval`` (a person's score
  for the candidate on display; answered once the score is committed), ``knowledge/stats``;
- ``trial/events``: trial started / candidate displayed (awaiting a score) / scored / finished;
- liveliness token ``alive``.

Payloads are UTF-8 JSON objects with ``"schema": 1``, validated on receipt; a bad payload gets a
``reply_err`` naming the field and what was expected, and changes nothing. Callbacks validate
and queue (the daemon's bounded command queue; ``eval`` then waits, up to 5 s, until the score is
committed): nothing touches a bus off the control loop's thread, and nothing on the network
blocks the loop — publishing uses congestion control DROP. Declared keys are exact, never
wildcards, so an access-control policy applies as written.
"""

from __future__ import annotations

import json
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from hubotd.api.payloads import (
    DEFAULT_QUERY_RATE,
    DEFAULT_RESET_RATE,
    MAX_PAYLOAD_BYTES,
    MODES,
    PayloadError,
    decode,
    encode,
    joints_payload,
    number,
    rater_of,
    show,
)
from hubotd.api.ros2 import Ros2Face, Ros2Params
from hubotd.drivers.base import ControlMode, MotorBus
from hubotd.knowledge import agreement
from hubotd.service.daemon import Brake, Daemon, MoveJoints, Recover, SetTwist
from hubotd.service.diagnosis import DiagnosisParams, diagnose

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

log = logging.getLogger(__name__)

#: The longest error text a reply carries (the value it names is cut shorter still).
_ERROR_CHARS = 300

#: How long ``cmd/estop`` waits for the control loop to apply the stop before replying.
_ESTOP_CONFIRM_S = 0.5

#: Keys that are never rate-limited: a stop always gets through.
_UNLIMITED = frozenset({"cmd/estop"})

#: Senders whose budgets a key keeps at once; the least recently heard is forgotten first
#: (it starts again with a full bucket, which only ever lets a query more through).
_MAX_SENDERS = 1024

#: Keys whose handler is also given the query's (sender, sequence number): the e-stop and the
#: reset, whose order a sender decides (a reset sent before an e-stop never undoes it).
_SEQUENCED = frozenset({"cmd/estop", "cmd/reset"})

#: The handlers that are told the authenticated user of the query's link (or None): a score is
#: given as that user.
_AS_USER = frozenset({"eval"})

#: Keys that only look: a query on any key expression that reaches them is answered (a key
#: space browser's ``get hubot/**`` may read them). Every other key acts on the robot and acts
#: only on a query addressed to it exactly: a tool that looks must never change anything.
_BROWSABLE = frozenset({"knowledge/stats"})

#: Keys that act only on a query with a payload (at least ``{"schema": 1}``): a bare query, as
#: a generic Zenoh tool sends, is no command. ``cmd/estop`` is not here: an e-stop is wanted
#: from whatever can send one.
_NEEDS_PAYLOAD = frozenset(
    {
        "cmd/reset",
        "cmd/reboot",
        "cmd/clear_errors",
        "cmd/joints",
        "cmd/base",
        "cmd/handover",
        "cmd/mode",
        "eval",
    }
)


class RateLimit:
    """A token bucket: ``rate`` queries a second, bursts of up to ``burst``. Not thread-safe by
    design: a refusal of one query too many under a race is harmless, and a lock would make the
    cheap refusal dearer."""

    __slots__ = ("_stamp", "_tokens", "burst", "rate")

    def __init__(self, rate: float, burst: float | None = None) -> None:
        self.rate = rate
        self.burst = burst if burst is not None else max(1.0, rate / 4.0)
        self._tokens = self.burst
        self._stamp = time.monotonic()

    def allow(self) -> bool:
        now = time.monotonic()
        self._tokens = min(self.burst, self._tokens + (now - self._stamp) * self.rate)
        self._stamp = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


class SenderLimits:
    """A :class:`RateLimit` per sender (the Zenoh id a query carries; one shared budget for the
    queries that carry none), so one client's flood is refused without costing another
    client a query. At most :data:`_MAX_SENDERS` buckets, the least recently used dropped."""

    __slots__ = ("_buckets", "_lock", "burst", "rate")

    def __init__(self, rate: float, burst: float | None = None) -> None:
        self.rate = rate
        self.burst = burst
        self._buckets: dict[str, RateLimit] = {}
        # Zenoh's threads call in at once: dropping the oldest bucket iterates the dict, which
        # another thread's insert would break mid-way (an uncontended lock costs ~0.1 µs).
        self._lock = threading.Lock()

    def allow(self, sender: str) -> bool:
        with self._lock:
            buckets = self._buckets
            bucket = buckets.pop(sender, None)  # re-inserted: most recently used last
            if bucket is None:
                bucket = RateLimit(self.rate, self.burst)
                if len(buckets) >= _MAX_SENDERS:
                    buckets.pop(next(iter(buckets)), None)
            buckets[sender] = bucket
            return bucket.allow()

    def senders(self) -> list[str]:
        """The senders that have a bucket now, least recently used first."""
        with self._lock:
            return list(self._buckets)


def _sender_id(query: zenoh.Query) -> str:
    """The Zenoh id a query says it comes from, or "" when it says none."""
    info = query.source_info
    return "" if info is None else str(info.source_id.zid)


class ZenohApi:
    """The API of one daemon on one Zenoh session. :meth:`start`, :meth:`publish`, :meth:`close`."""

    def __init__(
        self,
        daemon: Daemon,
        robot_id: str,
        config: zenoh.Config,
        *,
        joints_rate_hz: float = 50.0,
        health_rate_hz: float = 1.0,
        max_payload_bytes: int = MAX_PAYLOAD_BYTES,
        query_rate: float = DEFAULT_QUERY_RATE,
        reset_rate: float = DEFAULT_RESET_RATE,
        diagnosis: DiagnosisParams | None = None,
        ros2: Ros2Params | None = None,
    ) -> None:
        self.daemon = daemon
        #: ``[ros2]``: the daemon as a ROS 2 node on this session (hubotd.api.ros2), and the
        #: node once started (None while off).
        self.ros2_params = ros2 or Ros2Params()
        self.ros2: Ros2Face | None = None
        #: When a figure of state/health is a problem worth its words ([diagnosis]).
        self.diagnosis = diagnosis or DiagnosisParams()
        self.robot_id = robot_id
        self.prefix = f"hubot/{robot_id}"
        self.config = config
        # With mutual TLS a score is given as its link's certificate name, which the daemon
        # finds through the Zenoh id the query's source info names: a score without it is
        # refused then (a client could leave it out to escape its name).
        try:
            self.certified_raters = json.loads(config.get_json("transport/link/tls/enable_mtls"))
        except (zenoh.ZError, ValueError):
            self.certified_raters = False
        self.certified_raters = self.certified_raters is True
        # Decimated by cycles, not by time: a sample every ``n``-th period stays evenly spaced
        # whatever the jitter of the loop.
        self.joints_every = max(1, round(daemon.rate_hz / joints_rate_hz))
        self._cycle = 0
        self.health_period = 1.0 / health_rate_hz
        self.mode = "manual"
        self._session: Any = None
        self._entities: list[Any] = []
        self._publishers: dict[str, Any] = {}
        self._token: Any = None
        self._last_health = -math.inf
        self._last_mode: str | None = None
        self._last_state: str | None = None
        #: The hand-to-hand learning loop, when the daemon runs one (``cmd/handover``, ``eval``).
        self.handover: Any = None
        self.max_payload_bytes = max_payload_bytes
        self.query_rate = query_rate
        self.reset_rate = reset_rate
        #: Queries refused by the rate limit or the size cap, per key (``state/health``).
        self.refused: dict[str, int] = {}
        #: The session recorder (hubotd.recording.recorder.Recorder), when the daemon records:
        #: every publication, and every query answered (not the ones refused unread by the
        #: rate limit or the size cap, which a flood would crowd the state out of the queue
        #: with; state/health counts those).
        self.recorder: Any = None
        self._users: dict[str, str | None] = {}  # zid -> the link's certificate name
        # The e-stop/reset path's order: the highest sequence number seen from each sender
        # (insertion order = least recently heard first), and the lock that makes "check the
        # order, then request" one step against another callback thread.
        self._safety_lock = threading.Lock()
        self._safety_sn: dict[str, int] = {}
        #: The last state/health payload: its counters are what the next one's rates are of.
        self._last_report: dict[str, Any] | None = None
        #: knowledge/stats' raters report, and the (trials, evaluations, ratings, finished
        #: trials) it was made at.
        self._rater_report: tuple[tuple[int, int, int, int], dict[str, Any]] | None = None

    # ------------------------------------------------------------------ lifecycle

    def _handlers(self) -> dict[str, tuple[Callable[..., dict[str, Any]], tuple[str, ...]]]:
        """Each queryable's key, its handler and the payload fields it reads."""
        return {
            "cmd/estop": (self._on_estop, ()),
            "cmd/reset": (self._on_reset, ()),
            "cmd/mode": (self._on_mode, ("mode",)),
            "cmd/joints": (self._on_joints, ("goals",)),
            "cmd/base": (self._on_base, ("v", "w")),
            "cmd/handover": (self._on_handover, ("target", "rater")),
            "cmd/reboot": (self._on_reboot, ("joint",)),
            "cmd/clear_errors": (self._on_clear_errors, ("axis",)),
            "eval": (self._on_eval, ("trial", "h", "score", "choice", "rater")),
            "knowledge/stats": (self._on_knowledge_stats, ()),
        }

    def handle(self, key: str, obj: dict[str, Any]) -> dict[str, Any]:
        """Run the handler of ``key`` (e.g. ``"cmd/reboot"``) on a decoded payload, as its
        queryable does once the query has passed the addressing, rate and size checks; its
        reply, or :class:`PayloadError` naming what is wrong. For in-process callers."""
        entry = self._handlers().get(key)
        if entry is None:
            known = ", ".join(self._handlers())
            raise PayloadError(f"no command {key!r}: expected one of {known}")
        return entry[0](obj)

    def start(self) -> ZenohApi:
        self._session = zenoh.open(self.config)
        s = self._session
        for name in ("state/joints", "state/base", "state/health", "state/mode", "trial/events"):
            self._publishers[name] = s.declare_publisher(
                f"{self.prefix}/{name}",
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
            )
        for name, (handler, fields) in self._handlers().items():
            self._entities.append(
                s.declare_queryable(f"{self.prefix}/{name}", self._queryable(name, handler, fields))
            )
        # The ROS 2 node before the alive token: a client that sees the daemon alive sees its
        # whole ROS graph too.
        if self.ros2_params.enabled:
            reset_limits = SenderLimits(self.reset_rate, max(1.0, self.reset_rate))
            self.ros2 = Ros2Face(
                self.daemon,
                self.ros2_params,
                estop=self.estop,
                reset=self.reset,
                mode=lambda: self.mode,
                reset_allowed=reset_limits.allow,
            ).start(s)
        self._token = s.liveliness().declare_token(f"{self.prefix}/alive")
        log.info("Zenoh API up under %s/", self.prefix)
        return self

    def estop(self, sender: tuple[str, int] | None) -> dict[str, Any]:
        """``cmd/estop``'s handler for another front end (the ROS 2 ``~/estop`` service):
        applied at once, never refused; ``sender`` orders it against that sender's resets."""
        return self._on_estop({}, sender)

    def reset(self, sender: tuple[str, int] | None) -> dict[str, Any]:
        """``cmd/reset``'s handler for another front end; ``ValueError`` when it is void."""
        return self._on_reset({}, sender)

    def close(self) -> None:
        """Undeclare everything, then close: a session left with callbacks hangs the exit."""
        if self._session is None:
            return
        if self.ros2 is not None:
            self.ros2.close()
            self.ros2 = None
        for entity in [*self._entities, *self._publishers.values()]:
            try:
                entity.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare: %s", exc)
        if self._token is not None:
            self._token.undeclare()
        self._entities.clear()
        self._publishers.clear()
        self._session.close()
        self._session = None

    # ------------------------------------------------------------------ queryables

    def _queryable(
        self,
        name: str,
        handler: Callable[..., dict[str, Any]],
        fields: tuple[str, ...],
    ) -> Callable[[zenoh.Query], None]:
        # Replies carry this robot's own key, whatever the query's key expression: a fleet
        # e-stop on hubot/*/cmd/estop gets one reply per robot, each saying which robot it is.
        key = f"{self.prefix}/{name}"
        # The key expressions this key acts on: its own, and for the e-stop the fleet's
        # (``hubot/*/cmd/estop`` stops every robot on the network); never ``hubot/**``.
        addressed: frozenset[str] | None = None
        if name not in _BROWSABLE:
            addressed = frozenset({key, f"hubot/*/{name}"} if name == "cmd/estop" else {key})
        needs_payload = name in _NEEDS_PAYLOAD
        sequenced = name in _SEQUENCED
        as_user = name in _AS_USER
        not_addressed = (
            f"a query on {{ke}} is not addressed to this robot's {name}: it acts only on "
            f"{' or '.join(sorted(addressed or ()))} exactly; nothing changed"
        )
        no_payload = encode(
            {
                "ok": False,
                "error": f"{name}: a query without a payload is no command: send a JSON object "
                '(at least {"schema": 1}); nothing changed',
            }
        )
        rate = self.reset_rate if name == "cmd/reset" else self.query_rate
        # A reset's bucket holds a second's worth: an operator's e-stop/reset drill passes, a
        # loop of resets does not.
        burst = max(1.0, rate) if name == "cmd/reset" else None
        limits = None if name in _UNLIMITED else SenderLimits(rate, burst)
        max_bytes = self.max_payload_bytes

        # The flood's answer, encoded once: a refusal costs no JSON encoding.
        limited = encode(
            {"ok": False, "error": f"{name}: rate limit {rate:g} queries/s per client: retry later"}
        )

        def refuse(query: zenoh.Query, error: str) -> None:
            if len(error) > _ERROR_CHARS:
                error = error[: _ERROR_CHARS - 1] + "…"
            query.reply_err(encode({"ok": False, "error": f"{name}: {error}"}))

        def on_query(query: zenoh.Query) -> None:
            with query:  # finalises the query at once, whatever happens
                if limits is not None and not limits.allow(_sender_id(query)):  # nothing decoded
                    self.refused[name] = self.refused.get(name, 0) + 1
                    query.reply_err(limited)
                    return
                if addressed is not None:
                    ke = str(query.key_expr)
                    if ke not in addressed:  # a wildcard that happens to cover this key
                        self.refused[name] = self.refused.get(name, 0) + 1
                        self._record_query(name, query, None, b"", "not addressed")
                        refuse(query, not_addressed.replace("{ke}", show(ke)))
                        return
                payload = query.payload
                size = len(payload) if payload is not None else 0
                if size == 0 and needs_payload:
                    self.refused[name] = self.refused.get(name, 0) + 1
                    self._record_query(name, query, None, b"", "no payload")
                    query.reply_err(no_payload)
                    return
                if size > max_bytes:  # before the bytes are even copied out
                    self.refused[name] = self.refused.get(name, 0) + 1
                    refuse(query, f"payload of {size} bytes: the limit is {max_bytes} bytes")
                    return
                raw = payload.to_bytes() if payload is not None else b""
                request: Any = None
                try:
                    request = decode(raw, allowed=fields, max_bytes=max_bytes)
                    if sequenced:
                        reply = handler(request, self._sequence(query))
                    elif as_user:
                        reply = handler(request, self._sender(query))
                    else:
                        reply = handler(request)
                except ValueError as exc:  # PayloadError, and the loop's own refusals
                    self._record_query(name, query, request, raw, str(exc))
                    refuse(query, str(exc))
                    return
                except queue.Full:
                    self._record_query(name, query, request, raw, "busy, retry")
                    refuse(query, "busy, retry")
                    return
                except Exception as exc:  # a bug must still answer, and never kill the thread
                    log.exception("%s: %s", name, exc)
                    self._record_query(name, query, request, raw, f"internal error: {exc}")
                    refuse(query, f"internal error ({type(exc).__name__}); see the daemon's log")
                    return
                query.reply(key, encode({"ok": True, **reply}))
                self._record_query(name, query, request, raw, None)

        return on_query

    def _record_query(
        self, name: str, query: zenoh.Query, request: Any, raw: bytes, error: str | None
    ) -> None:
        """One query received, what it asked and what it got, on the recording's ``name``."""
        recorder = self.recorder
        if recorder is None:
            return
        zid, user = self._sender(query)
        recorder.record_object(
            name,
            {
                "t": time.monotonic(),
                "key": name,
                "user": user,
                "zid": zid,
                # A payload that did not decode is kept as its text: what was sent, exactly.
                "request": request if request is not None else raw.decode("utf-8", "replace"),
                "ok": error is None,
                "error": error,
            },
        )

    def _sender(self, query: zenoh.Query) -> tuple[str | None, str | None]:
        """(Zenoh id, user) of a query's sender, as far as the session can tell.

        The id is the one the query carries (``hubot`` sends it; a query without it has none).
        The user is the certificate name (mutual TLS) of the link to that id: Zenoh's Python
        API does not tell a usrpwd user (docs/remote.md), so with passwords alone it is null.
        """
        info = query.source_info
        if info is None:
            return None, None
        zid = str(info.source_id.zid)
        if zid not in self._users and self._session is not None:
            users: dict[str, str | None] = {}
            try:
                for link in self._session.info.links():
                    users[str(link.zid)] = link.auth_identifier or users.get(str(link.zid))
            except zenoh.ZError as exc:
                log.debug("links: %s", exc)
            if len(self._users) > 1000:  # clients come and go for months: stay bounded
                self._users.clear()
            self._users.update(users)
        return zid, self._users.get(zid)

    def _sequence(self, query: zenoh.Query) -> tuple[str, int] | None:
        """(sender's Zenoh id, its sequence number) of a query that carries both, else None.

        ``hubot`` numbers its queries (``SourceInfo``'s sequence number, rising through its
        life); Zenoh's threads may hand two queries of one sender to their callbacks in either
        order, and this number is what puts an e-stop and a reset back in the order sent."""
        info = query.source_info
        if info is None or not info.source_sn:
            return None
        return str(info.source_id.zid), int(info.source_sn)

    def _order(self, sender: tuple[str, int] | None, is_estop: bool) -> str | None:
        """Under the safety lock: why a reset is void (an e-stop its sender sent after it was
        already taken), else None after noting the sender's latest number. Never for an e-stop:
        an e-stop always applies."""
        if sender is None:
            return None
        zid, sn = sender
        last = self._safety_sn.pop(zid, 0)
        self._safety_sn[zid] = max(last, sn)  # most recent last: the oldest sender goes first
        if len(self._safety_sn) > 1000:  # clients come and go for months: stay bounded
            self._safety_sn.pop(next(iter(self._safety_sn)))
        if not is_estop and sn < last:
            return (
                "this reset is void: an e-stop or reset you sent after it was taken first "
                "(the later one wins); send the reset again to leave the e-stop"
            )
        return None

    def _on_estop(self, _obj: dict[str, Any], sender: tuple[str, int] | None) -> dict[str, Any]:
        # Never queued behind motion and never refused: a flag the loop reads every cycle.
        with self._safety_lock:
            self._order(sender, is_estop=True)
            asked = self.daemon.cycles
            ticket = self.daemon.request_estop()
        applied = self.daemon.wait_applied(ticket, _ESTOP_CONFIRM_S)
        # How many control periods began before the loop acted: its promise is the next one.
        return {
            "applied": applied,
            "periods": self.daemon.applied_cycle - asked if applied else None,
        }

    def _on_reset(self, _obj: dict[str, Any], sender: tuple[str, int] | None) -> dict[str, Any]:
        with self._safety_lock:  # the check and the request as one: no e-stop between them
            void = self._order(sender, is_estop=False)
            if void is None:
                self.daemon.request_reset()
        if void is not None:
            raise PayloadError(void)
        return {}

    def _on_mode(self, obj: dict[str, Any]) -> dict[str, Any]:
        mode = obj.get("mode")
        if mode not in MODES:
            raise PayloadError(f"field 'mode' = {show(mode)}: expected one of {', '.join(MODES)}")
        if mode != self.mode:
            self.daemon.submit(Brake())  # what the old mode was doing stops, gently
        self.mode = str(mode)
        return {"mode": self.mode}

    def _refuse_when_stopped(self) -> None:
        state = self.daemon.state.value
        if state in ("estopped", "stopping", "stopped", "failed"):
            hint = ": reset first" if state == "estopped" else ""
            raise PayloadError(f"the robot is {state}{hint}")

    def _refuse_when_part_stopped(self, joints: Any) -> None:
        why = self.daemon.stopped_part_of(joints)
        if why:
            raise PayloadError(f"{why}: cmd/reset clears its faults")

    def _on_joints(self, obj: dict[str, Any]) -> dict[str, Any]:
        self._refuse_when_stopped()
        if self.mode != "manual":
            raise PayloadError(f"joint goals are for manual mode; the mode is {self.mode!r}")
        goals = obj.get("goals")
        if not isinstance(goals, dict) or not goals:
            raise PayloadError(f"field 'goals' = {show(goals)}: expected an object {{joint: rad}}")
        known = self.daemon.joints
        parsed: dict[str, float] = {}
        for name in goals:
            if not isinstance(name, str) or name not in known:
                raise PayloadError(f"unknown joint {show(name)}; the joints are {', '.join(known)}")
            if known[name].mode is not ControlMode.POSITION:
                raise PayloadError(f"joint {name} is velocity-controlled: use cmd/base")
            parsed[name] = number(goals, name)
            lim = known[name].limits
            if not lim.position_min <= parsed[name] <= lim.position_max:
                raise PayloadError(
                    f"joint {name} goal {parsed[name]} outside its limits "
                    f"[{lim.position_min}, {lim.position_max}] rad"
                )
        self._refuse_when_part_stopped(parsed)
        self.daemon.submit(MoveJoints((parsed,)))
        return {"goals": parsed}

    def _loop(self) -> Any:
        if self.handover is None:
            raise PayloadError("this daemon runs no hand-to-hand learning loop")
        return self.handover

    def _on_handover(self, obj: dict[str, Any]) -> dict[str, Any]:
        self._refuse_when_stopped()
        target = obj.get("target")
        if not isinstance(target, list) or len(target) != 3:
            raise PayloadError(f"field 'target' = {show(target)}: expected [x, y, z] in metres")
        point = tuple(number({f"target[{i}]": v}, f"target[{i}]") for i, v in enumerate(target))
        loop = self._loop()
        self._refuse_when_part_stopped(loop.joints)
        # Whose set of knowledge the trial trains ([evaluation] per_rater): named by whoever
        # starts it (an operator), so any free-text name, checked as a score's rater is.
        rater = obj.get("rater")
        if rater is not None:
            rater = rater_of(rater, None)
        loop.submit_target(point, rater)
        return {"target": list(point), **({} if rater is None else {"rater": rater})}

    def _recover(self, obj: dict[str, Any], command: str, field: str) -> dict[str, Any]:
        """Queue a Recover for the joint named in ``field``: a faulted one of a bus whose
        devices ``cmd/<command>`` clears (its driver's ``recovery``)."""
        name = obj.get(field)
        buses = {n: b for b in self.daemon.buses for n in b.joints}

        def fits(bus: MotorBus) -> bool:
            return bus.recovery is not None and bus.recovery.command == command

        fitting = sorted(n for n, b in buses.items() if fits(b))
        if not isinstance(name, str) or name not in buses:
            raise PayloadError(
                f"field {field!r} = {show(name)}: expected one of {', '.join(fitting) or 'none'}"
            )
        if not fits(buses[name]):
            what = next(
                (b.recovery.device for b in buses.values() if fits(b) and b.recovery),
                f"a device cmd/{command} clears",
            )
            raise PayloadError(f"{name} is not {what}; expected one of {', '.join(fitting)}")
        state = buses[name].states()[name]
        if state.ok:  # a healthy device would only lose its torque
            raise PayloadError(
                f"{name} is not faulted: nothing to clear (clearing a healthy device would stop it)"
            )
        self.daemon.submit(Recover(name))
        return {field: name, "fault": state.fault or "stale"}

    def _on_reboot(self, obj: dict[str, Any]) -> dict[str, Any]:
        return self._recover(obj, "reboot", "joint")

    def _on_clear_errors(self, obj: dict[str, Any]) -> dict[str, Any]:
        return self._recover(obj, "clear_errors", "axis")

    def _on_eval(
        self, obj: dict[str, Any], sender: tuple[str | None, str | None] = (None, None)
    ) -> dict[str, Any]:
        # A score 0-9, or in pairwise mode a choice against the candidate before: one of them.
        if ("score" in obj) == ("choice" in obj):
            raise PayloadError(
                "expected a field 'score' (0 excellent .. 9) or, in pairwise mode, 'choice' "
                "('a', 'same' or 'b'): exactly one of them"
            )
        keys = ("trial", "h", "score") if "score" in obj else ("trial", "h")
        ints = {}
        for key in keys:
            value = obj.get(key)
            if isinstance(value, bool) or not isinstance(value, int):
                raise PayloadError(f"field {key!r} = {show(value)}: expected an integer")
            ints[key] = value
        zid, user = sender
        if self.certified_raters and zid is None:
            raise PayloadError(
                "this robot knows its raters by their certificates (mutual TLS): send the "
                "query with its source info (hubot and hubot web do), so that the daemon can "
                "tell who scores"
            )
        rater = rater_of(obj.get("rater"), user)
        loop = self._loop()
        if "score" in obj:
            error = loop.submit_score(ints["trial"], ints["h"], ints["score"], rater)
            reply: dict[str, Any] = ints
        else:
            choice = obj["choice"]
            if not isinstance(choice, str):
                raise PayloadError(f"field 'choice' = {show(choice)}: expected 'a', 'same' or 'b'")
            error = loop.submit_choice(ints["trial"], ints["h"], choice, rater)
            reply = {**ints, "choice": choice}
        if error:
            raise PayloadError(error)
        return {**reply, "rater": rater}

    def _on_knowledge_stats(self, _obj: dict[str, Any]) -> dict[str, Any]:
        loop = self._loop()
        store = loop.store
        counts = (store.trial_count(), store.evaluation_count(), store.rating_count())
        # The raters' report reads every trial and rating: computed again only when a trial was
        # added or finished, or a rating added, since; so a page polling it costs four counts.
        # (One reference assigned whole: two callback threads at once compute it twice at worst.)
        key = (*counts, store.trial_count("finished"))
        cached = self._rater_report
        if cached is None or cached[0] != key:
            cached = (key, agreement.report(store.trials(), store.ratings()))
            self._rater_report = cached
        return {
            "trials": counts[0],
            "evaluations": counts[1],
            "ratings": counts[2],
            "current_trial": loop.current_trial,
            "awaiting": list(loop.awaiting()) if loop.awaiting() else None,
            **cached[1],
        }

    def trial_event(self, event: Mapping[str, Any]) -> None:
        """Publish one trial event (from the learning loop's thread)."""
        data = encode({"t": time.monotonic(), **event})
        if self.recorder is not None:
            self.recorder.record("trial/events", data)
        publisher = self._publishers.get("trial/events")
        if publisher is not None:
            try:
                publisher.put(data)
            except zenoh.ZError as exc:
                log.debug("trial event not published: %s", exc)

    def _on_base(self, obj: dict[str, Any]) -> dict[str, Any]:
        self._refuse_when_stopped()
        b = self.daemon.base
        if b is None:
            raise PayloadError("this robot has no base: expected a [base] table in its config")
        self._refuse_when_part_stopped(b.wheels)
        # Clamped here as the loop will: the reply says what will actually be driven.
        v = max(-b.max_linear, min(b.max_linear, number(obj, "v")))
        w = max(-b.max_angular, min(b.max_angular, number(obj, "w")))
        self.daemon.submit(SetTwist(v, w))
        return {"v": v, "w": w}

    # ------------------------------------------------------------------ publications

    def publish(self, daemon: Daemon) -> None:
        """Called by the control loop every cycle; publishes at the configured rates."""
        if self._session is None:
            return
        now = time.monotonic()
        self._cycle += 1
        put = self._put
        try:
            if self._cycle % self.joints_every == 0:
                joints = self._joints(daemon, now)
                put("state/joints", encode(joints))
                o = daemon.odometry
                if self.ros2 is not None:
                    base = (o.x, o.y, o.yaw, o.v, o.w) if daemon.base is not None else None
                    self.ros2.offer_joints(joints, base)
                put(
                    "state/base",
                    encode({"t": now, "x": o.x, "y": o.y, "yaw": o.yaw, "v": o.v, "w": o.w}),
                )
            heartbeat = now - self._last_health >= self.health_period
            if heartbeat:
                self._last_health = now
                health = self._health(daemon)
                put("state/health", encode(health))
                if self.ros2 is not None:
                    self.ros2.offer_health(health)
            # On change, and with the health once a second for subscribers that join later.
            if heartbeat or self.mode != self._last_mode or daemon.state.value != self._last_state:
                self._last_mode = self.mode
                self._last_state = daemon.state.value
                loop = self.handover
                put(
                    "state/mode",
                    encode(
                        {
                            "mode": self.mode,
                            "state": daemon.state.value,
                            "trial": None if loop is None else loop.current_trial,
                        }
                    ),
                )
        except zenoh.ZError as exc:  # closing: the loop goes on without the network
            log.debug("publish: %s", exc)

    def _put(self, name: str, data: bytes) -> None:
        """Publish one state message, and record it first (a closing session still records)."""
        if self.recorder is not None:
            self.recorder.record(name, data)
        self._publishers[name].put(data)

    def _joints(self, daemon: Daemon, now: float) -> dict[str, Any]:
        return joints_payload(daemon, now)

    def _health(self, daemon: Daemon) -> dict[str, Any]:
        """The ``state/health`` payload, with the ``diagnostics`` its figures show against the
        report before it (hubotd.service.diagnosis: the rates of the counters)."""
        payload = self._health_figures(daemon)
        payload["diagnostics"] = diagnose(payload, self._last_report, self.diagnosis)
        self._last_report = payload
        return payload

    def _health_figures(self, daemon: Daemon) -> dict[str, Any]:
        h = daemon.health
        return {
            "state": h.state,
            "mode": self.mode,
            "loop": {
                "rate_hz": round(h.rate_hz, 2),
                "target_hz": daemon.rate_hz,
                "cycles": h.cycles,
                "overruns": h.overruns,
                "max_cycle_ms": round(h.max_cycle_ms, 3),
            },
            "buses": h.buses,
            "faults": h.faults,
            "stopped_parts": h.stopped_parts,
            "refused": dict(self.refused),
            "joints": self.joint_health(daemon),
            **({"recording": self.recorder.stats()} if self.recorder is not None else {}),
            **({"ros2": self.ros2.health()} if self.ros2 is not None else {}),
        }

    @staticmethod
    def joint_health(daemon: Daemon) -> dict[str, Any]:
        """Per joint what its device reports (once a second, with the health): the fault, the
        temperature, and the driver's details (a servo's voltage, torque and hardware error
        bits in words; an ODrive axis's error, state, disarm reason, procedure result)."""
        out: dict[str, Any] = {}
        for bus in daemon.buses:
            for name, s in bus.states().items():
                celsius = round(s.temperature, 1) if math.isfinite(s.temperature) else None
                out[name] = {
                    "fault": s.fault,
                    "stale": s.stale,
                    "temperature": celsius,
                    **s.details,
                }
        return out
