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

import logging
import math
import queue
import time
from collections.abc import Callable, Mapping
from typing import Any

import zenoh

from hubotd.api.payloads import MODES, PayloadError, decode, encode, number
from hubotd.drivers.base import ControlMode
from hubotd.service.daemon import Brake, Daemon, Estop, MoveJoints, Reset, SetTwist

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

log = logging.getLogger(__name__)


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
    ) -> None:
        self.daemon = daemon
        self.robot_id = robot_id
        self.prefix = f"hubot/{robot_id}"
        self.config = config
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

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> ZenohApi:
        self._session = zenoh.open(self.config)
        s = self._session
        for name in ("state/joints", "state/base", "state/health", "state/mode", "trial/events"):
            self._publishers[name] = s.declare_publisher(
                f"{self.prefix}/{name}",
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.DROP,
            )
        handlers: dict[str, tuple[Callable[[dict[str, Any]], dict[str, Any]], tuple[str, ...]]] = {
            "cmd/estop": (self._on_estop, ()),
            "cmd/reset": (self._on_reset, ()),
            "cmd/mode": (self._on_mode, ("mode",)),
            "cmd/joints": (self._on_joints, ("goals",)),
            "cmd/base": (self._on_base, ("v", "w")),
            "cmd/handover": (self._on_handover, ("target",)),
            "eval": (self._on_eval, ("trial", "h", "score")),
            "knowledge/stats": (self._on_knowledge_stats, ()),
        }
        for name, (handler, fields) in handlers.items():
            self._entities.append(
                s.declare_queryable(f"{self.prefix}/{name}", self._queryable(name, handler, fields))
            )
        self._token = s.liveliness().declare_token(f"{self.prefix}/alive")
        log.info("Zenoh API up under %s/", self.prefix)
        return self

    def close(self) -> None:
        """Undeclare everything, then close: a session left with callbacks hangs the exit."""
        if self._session is None:
            return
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
        handler: Callable[[dict[str, Any]], dict[str, Any]],
        fields: tuple[str, ...],
    ) -> Callable[[zenoh.Query], None]:
        def on_query(query: zenoh.Query) -> None:
            with query:  # finalises the query at once, whatever happens
                raw = query.payload.to_bytes() if query.payload is not None else b""
                try:
                    reply = handler(decode(raw, allowed=fields))
                except ValueError as exc:  # PayloadError, and the loop's own refusals
                    query.reply_err(encode({"ok": False, "error": f"{name}: {exc}"}))
                    return
                except queue.Full:
                    query.reply_err(encode({"ok": False, "error": f"{name}: busy, retry"}))
                    return
                query.reply(query.key_expr, encode({"ok": True, **reply}))

        return on_query

    def _on_estop(self, _obj: dict[str, Any]) -> dict[str, Any]:
        self.daemon.submit(Estop())
        return {}

    def _on_reset(self, _obj: dict[str, Any]) -> dict[str, Any]:
        self.daemon.submit(Reset())
        return {}

    def _on_mode(self, obj: dict[str, Any]) -> dict[str, Any]:
        mode = obj.get("mode")
        if mode not in MODES:
            raise PayloadError(f"field 'mode' = {mode!r}: expected one of {', '.join(MODES)}")
        if mode != self.mode:
            self.daemon.submit(Brake())  # what the old mode was doing stops, gently
        self.mode = str(mode)
        return {"mode": self.mode}

    def _refuse_when_stopped(self) -> None:
        state = self.daemon.state.value
        if state in ("estopped", "stopping", "stopped", "failed"):
            hint = ": reset first" if state == "estopped" else ""
            raise PayloadError(f"the robot is {state}{hint}")

    def _on_joints(self, obj: dict[str, Any]) -> dict[str, Any]:
        self._refuse_when_stopped()
        if self.mode != "manual":
            raise PayloadError(f"joint goals are for manual mode; the mode is {self.mode!r}")
        goals = obj.get("goals")
        if not isinstance(goals, dict) or not goals:
            raise PayloadError(f"field 'goals' = {goals!r}: expected an object {{joint: rad}}")
        known = self.daemon.joints
        parsed: dict[str, float] = {}
        for name in goals:
            if not isinstance(name, str) or name not in known:
                raise PayloadError(f"unknown joint {name!r}; the joints are {', '.join(known)}")
            if known[name].mode is not ControlMode.POSITION:
                raise PayloadError(f"joint {name} is velocity-controlled: use cmd/base")
            parsed[name] = number(goals, name)
            lim = known[name].limits
            if not lim.position_min <= parsed[name] <= lim.position_max:
                raise PayloadError(
                    f"joint {name} goal {parsed[name]} outside its limits "
                    f"[{lim.position_min}, {lim.position_max}] rad"
                )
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
            raise PayloadError(f"field 'target' = {target!r}: expected [x, y, z] in metres")
        point = tuple(number({f"target[{i}]": v}, f"target[{i}]") for i, v in enumerate(target))
        self._loop().submit_target(point)
        return {"target": list(point)}

    def _on_eval(self, obj: dict[str, Any]) -> dict[str, Any]:
        ints = {}
        for key in ("trial", "h", "score"):
            value = obj.get(key)
            if isinstance(value, bool) or not isinstance(value, int):
                raise PayloadError(f"field {key!r} = {value!r}: expected an integer")
            ints[key] = value
        error = self._loop().submit_score(ints["trial"], ints["h"], ints["score"])
        if error:
            raise PayloadError(error)
        return ints

    def _on_knowledge_stats(self, _obj: dict[str, Any]) -> dict[str, Any]:
        loop = self._loop()
        return {
            "trials": loop.store.trial_count(),
            "evaluations": loop.store.evaluation_count(),
            "current_trial": loop.current_trial,
            "awaiting": list(loop.awaiting()) if loop.awaiting() else None,
        }

    def trial_event(self, event: Mapping[str, Any]) -> None:
        """Publish one trial event (from the learning loop's thread)."""
        publisher = self._publishers.get("trial/events")
        if publisher is not None:
            try:
                publisher.put(encode({"t": time.monotonic(), **event}))
            except zenoh.ZError as exc:
                log.debug("trial event not published: %s", exc)

    def _on_base(self, obj: dict[str, Any]) -> dict[str, Any]:
        self._refuse_when_stopped()
        b = self.daemon.base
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
        try:
            if self._cycle % self.joints_every == 0:
                self._publishers["state/joints"].put(encode(self._joints(daemon, now)))
                o = daemon.odometry
                self._publishers["state/base"].put(
                    encode({"t": now, "x": o.x, "y": o.y, "yaw": o.yaw, "v": o.v, "w": o.w})
                )
            heartbeat = now - self._last_health >= self.health_period
            if heartbeat:
                self._last_health = now
                self._publishers["state/health"].put(encode(self._health(daemon)))
            # On change, and with the health once a second for subscribers that join later.
            if heartbeat or self.mode != self._last_mode or daemon.state.value != self._last_state:
                self._last_mode = self.mode
                self._last_state = daemon.state.value
                loop = self.handover
                self._publishers["state/mode"].put(
                    encode(
                        {
                            "mode": self.mode,
                            "state": daemon.state.value,
                            "trial": None if loop is None else loop.current_trial,
                        }
                    )
                )
        except zenoh.ZError as exc:  # closing: the loop goes on without the network
            log.debug("publish: %s", exc)

    def _joints(self, daemon: Daemon, now: float) -> dict[str, Any]:
        joints = {}
        for bus in daemon.buses:
            for name, s in bus.states().items():
                joints[name] = {
                    "position": s.position,
                    "velocity": s.velocity,
                    "effort": s.effort,
                    "temperature": s.temperature if math.isfinite(s.temperature) else None,
                    "stale": s.stale,
                    "fault": s.fault,
                }
        return {"t": now, "joints": joints}

    def _health(self, daemon: Daemon) -> dict[str, Any]:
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
        }
