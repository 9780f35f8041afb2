"""The evaluation page's server: score, watch and stop the robot from a browser.

A small ASGI app (Starlette on uvicorn) that is an ordinary Zenoh client of the daemon, like every
``hubot`` command (``hubot web`` serves it with :func:`serve`): it subscribes to
``state/joints``, ``state/health``, ``state/mode``, ``state/base`` and ``trial/events``, pushes
what it sees to the page over a websocket (at most 20 times a second), and turns the page's
scores and commands into ``eval`` and ``cmd/<verb>`` queries with **its own** credentials (the
target's settings file, ``--config``), so the daemon's access control decides what the page may
do: an evaluator's credentials score only, an operator's add the controls. The page shows the
controls only to an operator — the server asks ``knowledge/stats`` (operator-only under the ACL;
answered on the default loopback profile) to know which it is — but it never filters a command
itself: a control forged from an evaluator's page reaches the daemon and is refused there.

Security: it binds 127.0.0.1 by default; another ``--listen`` address needs ``--tls-cert`` and
``--tls-key`` (HTTPS) and a ``--config`` with credentials, or it is refused. GET never changes
anything; a POST must be JSON, and a POST or websocket whose ``Origin`` is another site is
refused (403), so another page in the same browser cannot drive the robot. A request whose
``Host`` is not the server's own address is refused (421), so a site that rebinds its name to
127.0.0.1 cannot read the state or the camera either. Bodies, JSON nesting and websockets are
bounded (:data:`MAX_BODY_BYTES`, :data:`MAX_BODY_DEPTH`, :data:`MAX_WEBSOCKETS_PER_CLIENT`,
:data:`MAX_WEBSOCKETS`), so no client can exhaust the memory or the event loop that also
carries the scores and the e-stop.

The page (``static/``: plain HTML, JS and SVG, no CDN, no library) is driven by keys on the whole
document: 0-9 score the candidate on display (0 excellent, 9 worst, as in the paper), ``s`` skips
it (no score is sent, as ``hubot eval`` does), ``r`` replays it, Space is the e-stop (operators).
A daemon in pairwise mode (``[evaluation] mode = "pairwise"``) asks instead which of the last two
candidates was better: ``a`` (the one before, A), ``=`` (the same) or ``b`` (this one, B), sent as
``POST /api/choice``; the page knows the mode from the candidate events (``awaiting_choice``).
Elements carry stable ``data-testid`` attributes (docs/web.md) for tests and users' scripts.

Every score carries the name of the person who gave it (the page's rater, checked here with the
daemon's own rule, :func:`hubotd.knowledge.raters.check_rater`), so that a panel of raters
(``[evaluation] panel``) can score one candidate from several pages. A replay redraws what the
arm did while a candidate was displayed from the last :data:`REPLAY_S` s of ``state/joints``
kept here, on the daemon's clock: it never asks the daemon for anything, so it cannot move the
arm. The learning figures (``GET /api/learning``) are the daemon's ``knowledge/stats``.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import math
import socket
import threading
import time
from collections import Counter, deque
from collections.abc import Callable, Collection, Sequence
from importlib import resources
from pathlib import Path
from typing import TYPE_CHECKING, Any

import zenoh

from hubotd.api.payloads import (
    MAX_DEPTH,
    MODES,
    SCHEMA,
    depth_exceeds,
    encode,
    json_type,
    show,
)
from hubotd.api.session import is_loopback
from hubotd.client.connection import (
    NoDaemon,
    Target,
    UsageError,
    finite_number,
    get_as_self,
    zenoh_config,
)
from hubotd.knowledge.raters import CHOICES, UNKNOWN, check_rater

if TYPE_CHECKING:
    from starlette.types import ASGIApp, Receive, Scope, Send

# Zenoh sessions here are built by hubotd.api.session.loopback_config (through
# hubotd.client.connection.zenoh_config): multicast and gossip scouting off, 127.0.0.1 endpoints
# unless the user's settings file (--config) says otherwise (the network rule).

PUSH_HZ = 20.0
#: Scores a person gives in one session before the page stops asking (fatigue; preference-
#: labelling tools cap sessions the same way); ``--fatigue-limit`` changes it. It is counted
#: per rater: the raters of a panel each have their own (scores with no rater count as one).
DEFAULT_FATIGUE_LIMIT = 100
#: The score history the page plots (the last scores seen on ``trial/events``).
HISTORY = 200
#: s a query to the daemon may take (a score is answered after its commit).
QUERY_TIMEOUT_S = 5.0
#: s the role probe waits for ``knowledge/stats``: a denied query returns no reply at once.
ROLE_PROBE_S = 3.0
VERBS = ("estop", "reset", "mode", "handover")
#: The largest request body read, in bytes. The longest body the page sends (a command with a
#: target) is under 200 bytes, and 64 KiB is the daemon's own payload limit
#: (``payloads.MAX_PAYLOAD_BYTES``), so nothing the daemon would take is refused here; a client
#: streaming hundreds of megabytes is cut off at this size instead of being held in memory whole.
#: It bounds each websocket message the same way.
MAX_BODY_BYTES = 64 * 1024
#: The deepest nesting of arrays and objects a body may have: the daemon's own limit. The page's
#: bodies nest two deep; Python's parser recurses, so a body of 50,000 ``[`` would otherwise end in
#: a RecursionError instead of an answer.
MAX_BODY_DEPTH = MAX_DEPTH
#: Websockets open at once from one client address. A page needs one, a person with a few tabs
#: a few; every socket costs the arms' kinematics 20 times a second on the one event loop that
#: also answers the scores and the e-stop, so hundreds of them would make the page unusable.
MAX_WEBSOCKETS_PER_CLIENT = 8
#: Websockets open at once in all, whatever the addresses, for the same reason.
MAX_WEBSOCKETS = 32
#: The websocket close code of a socket over a limit: "try again later" (RFC 6455 registry).
WS_TRY_AGAIN_LATER = 1013
#: The websocket close code of a socket refused by policy (another site's origin).
WS_POLICY_VIOLATION = 1008
#: s of ``state/joints`` kept for replays, on the daemon's clock: far longer than a display
#: (``display_timeout_s``, 15 s by default) and than a person takes to ask for a replay.
REPLAY_S = 60.0
#: The most samples kept, whatever rate ``state/joints`` is published at: 60 s at 200 Hz (the
#: default is 50 Hz), so a faster daemon shortens the replays instead of growing the memory.
REPLAY_MAX_SAMPLES = 12_000
#: The candidates whose display windows are remembered: the last ones, enough for any trial.
REPLAY_CANDIDATES = 64
#: s a replay waits for the samples up to its window's end: the candidate event is published
#: when the display ends, and the last samples of it may arrive just after the event.
REPLAY_WAIT_S = 0.5
#: s a knowledge/stats answer is reused for the learning panel (every page asks every 10 s and
#: after every trial; a finished trial is always asked anew).
LEARNING_CACHE_S = 2.0
#: Bounds on what the learning panel passes on from knowledge/stats: a page draws them all.
MAX_LEARNING_RATERS = 200
MAX_CURVE_POINTS = 2000


# --------------------------------------------------------------------------- the bridge


class Bridge:
    """The Zenoh side: the latest state, the trial as the events tell it, and the queries.

    Zenoh's callbacks run on its own threads; they only update this object under its lock; the
    ASGI side reads :meth:`snapshot` (each websocket sends it when it changed).
    """

    def __init__(
        self,
        session: zenoh.Session,
        target: Target,
        fatigue_limit: int,
        camera_connect: Sequence[str] = (),
    ) -> None:
        self.session = session
        self.target = target
        self.camera_connect = tuple(camera_connect)
        self.fatigue_limit = fatigue_limit
        self.lock = threading.Lock()
        self.joints: dict[str, float] = {}
        self.health: dict[str, Any] = {}
        self.mode: dict[str, Any] = {}
        self.base: dict[str, Any] = {}
        self.trial: dict[str, Any] = {"status": "idle"}
        #: "score" or "pairwise", as the last candidate event showed it (None before one): the
        #: daemon's [evaluation] mode, which the page needs even between candidates to say
        #: what a key does, and which no query tells an evaluator.
        self.evaluation: str | None = None
        #: The learner's scores: a panel's mean may be a fraction.
        self.history: deque[float] = deque(maxlen=HISTORY)
        self.units: Counter[int] = Counter()
        self.scores_sent = 0  # by every rater
        self.scores_by: Counter[str] = Counter()  # per rater: the fatigue limit is a person's
        self.finished = 0  # trials seen to finish: the page refreshes its learning panel then
        self.role = "evaluator"
        #: (daemon's t, joint positions) of the last REPLAY_S s of state/joints, oldest first.
        self.motion: deque[tuple[float, dict[str, float]]] = deque(maxlen=REPLAY_MAX_SAMPLES)
        #: (trial, h) -> [t0, t1], when the arm displayed the candidate (the daemon's clock).
        self.displays: dict[tuple[int, int], tuple[float, float]] = {}
        self._learning: tuple[int, float, dict[str, Any]] | None = None
        #: The head camera's last frame (bytes, media type, its metadata), when one is published.
        self.camera: tuple[bytes, str, dict[str, Any]] | None = None
        self.camera_seq = 0
        self._camera_sessions: list[Any] = []
        # numpy and the URDF only when the page is served: plain ``hubot`` commands start fast.
        from hubotd.planning.kinematics import arm

        self._chains = {"r": arm("r"), "l": arm("l")}
        self._subs: list[Any] = []

    def start(self) -> Bridge:
        for name, handler in (
            ("state/joints", self._on_joints), ("state/health", self._keep("health")),
            ("state/mode", self._keep("mode")), ("state/base", self._keep("base")),
            ("trial/events", self._on_event),
        ):  # fmt: skip
            key = self.target.key(name)
            self._subs.append(self.session.declare_subscriber(key, _json_callback(handler)))
        camera = self.target.key("sim/camera")
        self._subs.append(self.session.declare_subscriber(camera, self._on_camera))
        for endpoint in self.camera_connect:
            from hubotd.api.session import loopback_config

            try:
                other = zenoh.open(loopback_config("client", connect=[endpoint]))
            except zenoh.ZError as exc:
                raise UsageError(f"--camera-connect {endpoint}: {exc}") from None
            self._camera_sessions.append(other)
            self._subs.append(other.declare_subscriber(camera, self._on_camera))
        self.role = "operator" if self._probe_operator() else "evaluator"
        return self

    def _on_camera(self, sample: zenoh.Sample) -> None:
        meta: dict[str, Any] = {}
        if sample.attachment is not None:
            with contextlib.suppress(ValueError):
                parsed = json.loads(sample.attachment.to_bytes())
                meta = parsed if isinstance(parsed, dict) else {}
        media = "image/png" if meta.get("format") == "png" else "image/jpeg"
        with self.lock:
            self.camera_seq += 1
            self.camera = (sample.payload.to_bytes(), media, meta)

    def close(self) -> None:
        for sub in self._subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        for other in self._camera_sessions:
            with contextlib.suppress(zenoh.ZError):
                other.close()

    def _probe_operator(self) -> bool:
        """Whether the daemon answers this session's ``knowledge/stats`` (operators only)."""
        try:
            replies = self.session.get(
                self.target.key("knowledge/stats"), payload=encode({}), timeout=ROLE_PROBE_S
            )
            return any(r.ok is not None for r in replies)
        except zenoh.ZError:
            return False

    # ------------------------------------------------------------------ Zenoh callbacks

    def _on_joints(self, obj: dict[str, Any]) -> None:
        joints = obj.get("joints")
        if not isinstance(joints, dict):
            return
        positions = {}
        for name, j in joints.items():
            value = j.get("position") if isinstance(j, dict) else None
            if isinstance(value, int | float) and math.isfinite(value):
                positions[str(name)] = float(value)
        t = obj.get("t")
        with self.lock:
            self.joints = positions
            if finite_number(t):
                self._keep_motion(float(t), positions)

    def _keep_motion(self, t: float, positions: dict[str, float]) -> None:
        """Add one sample to the replay buffer (under the lock), dropping what is too old."""
        motion = self.motion
        if motion and t <= motion[-1][0]:
            if t > motion[-1][0] - 1.0:
                return  # a repeated or late sample: the buffer stays in the daemon's order
            motion.clear()  # the clock went back a long way: another daemon, its own clock
        motion.append((t, positions))
        while motion[0][0] < t - REPLAY_S:
            motion.popleft()

    def _keep(self, attr: str) -> Callable[[dict[str, Any]], None]:
        """A callback that keeps the latest sample of a key as ``attr``."""

        def keep(obj: dict[str, Any]) -> None:
            with self.lock:
                setattr(self, attr, obj)

        return keep

    def _on_event(self, obj: dict[str, Any]) -> None:
        kind = obj.get("event")
        with self.lock:
            t = self.trial
            if kind == "started":
                self.trial = t = {"status": "started", "trial": obj.get("trial"),
                                  "target": obj.get("target"), "unit": obj.get("unit"),
                                  "evaluations": 0}  # fmt: skip
                if isinstance(obj.get("unit"), int):
                    self.units[obj["unit"]] += 1
            elif kind == "candidate":
                panel = obj.get("panel")
                # Only a pairwise daemon's events carry awaiting_choice (false for a trial's
                # first candidate, which is shown with nothing to answer).
                pairwise = "awaiting_choice" in obj
                self.evaluation = "pairwise" if pairwise else "score"
                asks = obj.get("awaiting_choice" if pairwise else "awaiting_score") is True
                answer = None if not asks else "choice" if pairwise else "score"
                versus = obj.get("versus")
                t.update(status="awaiting" if asks else "displayed", answer=answer,
                         trial=obj.get("trial"), h=obj.get("h"), H=obj.get("H"), raters=[],
                         panel=panel if _count(panel) else 1, display=None,
                         versus=versus if pairwise and _count(versus) else None)  # fmt: skip
                window = _window(obj.get("display"))
                if window is not None and _count(obj.get("trial")) and _count(obj.get("h")):
                    t["display"] = list(window)
                    self.displays[(obj["trial"], obj["h"])] = window
                    while len(self.displays) > REPLAY_CANDIDATES:  # dicts keep insertion order
                        del self.displays[next(iter(self.displays))]
            elif kind == "rated":
                if (obj.get("trial"), obj.get("h")) == (t.get("trial"), t.get("h")):
                    t["raters"] = _names(obj.get("raters"))
                    if _count(obj.get("panel")):
                        t["panel"] = obj["panel"]
            elif kind == "scored":
                t.update(status="scored", evaluations=t.get("evaluations", 0) + 1,
                         score=obj.get("score"))  # fmt: skip
                if "raters" in obj:
                    t["raters"] = _names(obj.get("raters"))
                if finite_number(obj.get("score")):
                    self.history.append(float(obj["score"]))
            elif kind == "finished":
                t.update(status="finished", best_score=obj.get("best_score"))
                self.finished += 1
            elif kind == "aborted":
                t.update(status="aborted", reason=obj.get("reason"))
            elif kind == "cooling":
                t.update(status="cooling", joint=obj.get("joint"))

    # ------------------------------------------------------------------ what the page gets

    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            joints = dict(self.joints)
            out: dict[str, Any] = {
                "robot_id": self.target.robot_id,
                "role": self.role,
                "joints": {n: round(v, 4) for n, v in joints.items()},
                "state": self.health.get("state") or self.mode.get("state"),
                "mode": self.mode.get("mode") or self.health.get("mode"),
                "faults": self.health.get("faults", {}),
                "stopped_parts": self.health.get("stopped_parts", []),
                "diagnostics": _diagnostics(self.health.get("diagnostics")),
                "base": {k: self.base.get(k) for k in ("x", "y", "yaw", "v", "w")},
                "trial": dict(self.trial),
                "evaluation": self.evaluation,
                "history": list(self.history),
                "units": {str(u): n for u, n in sorted(self.units.items())},
                "scores_sent": self.scores_sent,
                "scores_by": dict(self.scores_by),
                "fatigue_limit": self.fatigue_limit,
                "finished": self.finished,
                "modes": list(MODES),
                "camera": None if self.camera is None else {
                    "seq": self.camera_seq, "width": self.camera[2].get("width"),
                    "height": self.camera[2].get("height"), "t": self.camera[2].get("t"),
                },
            }  # fmt: skip
        out["arms"] = self._arms(joints)
        out["head"] = self._head(joints)
        return out

    def _arms(self, joints: dict[str, float]) -> dict[str, list[list[float]]]:
        """Each arm's joint origins and hand (m, base frame), from the URDF's FK."""
        import numpy as np

        arms = {}
        for side, chain in self._chains.items():
            q = np.array([[joints.get(n, 0.0) for n in chain.names]])
            frames = chain.frames(q)[0]
            arms[side] = [[round(float(v), 4) for v in f[:3, 3]] for f in frames]
        return arms

    @staticmethod
    def _head(joints: dict[str, float]) -> dict[str, list[float]]:
        """The camera's eye and a point 0.3 m along its view, for the head's direction."""
        from hubotd.planning.kinematics import camera_pose

        pose = camera_pose(joints.get("head_pan", 0.0), joints.get("head_tilt", 0.0))
        eye = pose[:3, 3]
        ahead = eye + 0.3 * pose[:3, 0]
        return {"eye": [round(float(v), 4) for v in eye],
                "ahead": [round(float(v), 4) for v in ahead]}  # fmt: skip

    # ------------------------------------------------------------------ queries

    def query(self, name: str, payload: dict[str, Any]) -> dict[str, Any]:
        """One query with this session's credentials: the daemon's answer as the page gets it."""
        key = self.target.key(name)
        try:
            replies = get_as_self(self.session, key, encode(payload), QUERY_TIMEOUT_S)
        except zenoh.ZError as exc:
            return {"ok": False, "error": f"{name}: {exc}"}
        if not replies:
            return {"ok": False, "error": f"{name}: no reply from the daemon (not running, or "
                    "its access control refused this page's user)"}  # fmt: skip
        reply = replies[0]
        raw = (reply.ok or reply.err).payload.to_bytes()  # type: ignore[union-attr]
        try:
            obj = json.loads(raw)
        except ValueError:
            obj = None
        if not isinstance(obj, dict):
            return {"ok": False, "error": f"{name}: {raw.decode(errors='replace')}"}
        if obj.get("schema") not in (None, SCHEMA):
            return {"ok": False, "error": f"{name}: the daemon speaks schema {obj.get('schema')}"}
        obj.pop("schema", None)
        obj.setdefault("ok", reply.ok is not None)
        if not obj["ok"] and "error" not in obj:
            obj["error"] = f"{name}: refused"
        return obj

    def score(self, trial: int, h: int, score: int, rater: str | None = None) -> dict[str, Any]:
        """``rater``'s score (checked by the caller; None: the daemon stores "unknown")."""
        return self._answer({"trial": trial, "h": h, "score": score}, rater)

    def choose(self, trial: int, h: int, choice: str, rater: str | None = None) -> dict[str, Any]:
        """``rater``'s pairwise choice between candidate ``h - 1`` (A) and ``h`` (B): "a",
        "same" or "b" (checked by the caller, as the rater)."""
        return self._answer({"trial": trial, "h": h, "choice": choice}, rater)

    def _answer(self, payload: dict[str, Any], rater: str | None) -> dict[str, Any]:
        """One ``eval`` query, within the rater's fatigue limit: a choice is as tiring as a
        score, so both count against it."""
        who = UNKNOWN if rater is None else rater
        with self.lock:
            if self.scores_by[who] >= self.fatigue_limit:
                return {"ok": False, "error": f"the session's fatigue limit of "
                        f"{self.fatigue_limit} scores is reached for rater {who!r}: take a "
                        "break"}  # fmt: skip
        if rater is not None:
            payload["rater"] = rater
        answer = self.query("eval", payload)
        if answer.get("ok"):
            with self.lock:
                self.scores_sent += 1
                self.scores_by[who] += 1
        return answer

    # ------------------------------------------------------------------ replay

    def replay_ready(self, trial: int, h: int) -> bool:
        """Whether the buffer holds samples up to the end of the candidate's display (or the
        candidate is unknown: waiting will not help)."""
        with self.lock:
            window = self.displays.get((trial, h))
            newest = self.motion[-1][0] if self.motion else None
        return window is None or (newest is not None and newest >= window[1])

    def replay(self, trial: int, h: int) -> dict[str, Any]:
        """The arms as they were measured while candidate ``h`` of ``trial`` was displayed:
        ``frames`` of ``{"t": s since the display began, "arms": …}`` (as the snapshot's
        ``arms``), from the buffer only: nothing is asked of the daemon."""
        with self.lock:
            window = self.displays.get((trial, h))
            if window is None:
                return {"ok": False, "error": f"trial {trial} candidate {h}: this server saw "
                        f"no such candidate displayed; expected one of the last "
                        f"{REPLAY_CANDIDATES} candidates since it started"}  # fmt: skip
            t0, t1 = window
            samples = [(t, p) for t, p in self.motion if t0 <= t <= t1]
            oldest = self.motion[0][0] if self.motion else None
            newest = self.motion[-1][0] if self.motion else None
        if not samples:
            kept = f"expected a display in the last {REPLAY_S:g} s"
            return {"ok": False, "error": f"trial {trial} candidate {h}: no state/joints "
                    f"sample of its display is kept: {kept}"}  # fmt: skip
        import numpy as np

        arms: dict[str, Any] = {}
        for side, chain in self._chains.items():
            q = np.array([[p.get(n, 0.0) for n in chain.names] for _, p in samples])
            arms[side] = np.round(chain.frames(q)[:, :, :3, 3], 4).tolist()
        frames = [
            {"t": round(t - t0, 3), "arms": {side: arms[side][i] for side in arms}}
            for i, (t, _) in enumerate(samples)
        ]
        # Whether the buffer covered the whole display (a sample period of slack at each end).
        complete = (
            oldest is not None and newest is not None and oldest <= t0 + 0.1 and newest >= t1 - 0.1
        )
        return {"ok": True, "trial": trial, "h": h, "duration": round(t1 - t0, 3),
                "complete": complete, "frames": frames}  # fmt: skip

    # ------------------------------------------------------------------ learning

    def learning(self) -> dict[str, Any]:
        """The learning panel's figures, from the daemon's ``knowledge/stats`` (operators)."""
        if self.role != "operator":
            # Not asked at all: the daemon's ACL drops an evaluator's query without a reply,
            # which would cost every page a timeout every 10 s.
            return {"ok": False, "error": f"not available to this role ({self.role}): the "
                    "daemon answers knowledge/stats to operators only"}  # fmt: skip
        with self.lock:
            cached, finished = self._learning, self.finished
        if cached and cached[0] == finished and time.monotonic() - cached[1] < LEARNING_CACHE_S:
            return cached[2]
        answer = self.query("knowledge/stats", {})
        if not answer.get("ok"):
            return answer
        out = _learning_figures(answer)
        with self.lock:
            self._learning = (finished, time.monotonic(), out)
        return out


def _count(value: object) -> bool:
    """Whether ``value`` is a whole number >= 1 (a trial, a candidate, a panel's size)."""
    return isinstance(value, int) and not isinstance(value, bool) and value >= 1


def _window(value: object) -> tuple[float, float] | None:
    """A candidate event's ``display`` as (t0, t1), or None when it is not one."""
    if not isinstance(value, list) or len(value) != 2 or not all(finite_number(v) for v in value):
        return None
    t0, t1 = float(value[0]), float(value[1])
    if t1 < t0:
        return None
    return t0, min(t1, t0 + REPLAY_S)


#: The most diagnostics the page shows, and the longest message: the daemon's are a handful of
#: lines, and a page must not be made to draw whatever a health sample carries.
MAX_DIAGNOSTICS = 20
MAX_DIAGNOSTIC_CHARS = 400


def _diagnostics(value: object) -> list[dict[str, str]]:
    """The health sample's ``diagnostics`` the page can show: code, level and message strings,
    bounded; anything else in it is left out."""
    if not isinstance(value, list):
        return []
    out = []
    for d in value[:MAX_DIAGNOSTICS]:
        if isinstance(d, dict) and all(
            isinstance(d.get(k), str) for k in ("code", "level", "message")
        ):
            out.append({"code": d["code"][:40], "level": d["level"][:10],
                        "message": d["message"][:MAX_DIAGNOSTIC_CHARS]})  # fmt: skip
    return out


def _names(value: object) -> list[str]:
    """The rater names of an event's ``raters``; anything else in it is left out."""
    if not isinstance(value, list):
        return []
    return [v for v in value if isinstance(v, str)][:64]


def _learning_figures(stats: dict[str, Any]) -> dict[str, Any]:
    """What the learning panel draws, from a knowledge/stats answer. A daemon whose answer has
    no rater figures (an older one) gives None for them, and the page says so."""
    out: dict[str, Any] = {"ok": True, "trials": stats.get("trials"),
                           "evaluations": stats.get("evaluations"), "raters": None,
                           "alpha": None, "alpha_units": None, "curve": None}  # fmt: skip
    raters = stats.get("raters")
    if isinstance(raters, dict):
        out["raters"] = {}
        for name, r in list(raters.items())[:MAX_LEARNING_RATERS]:
            if isinstance(r, dict):
                figures = ("count", "mean", "min", "max", "range_used")
                out["raters"][str(name)] = {k: r[k] for k in figures if finite_number(r.get(k))}
    if finite_number(stats.get("alpha")):
        out["alpha"] = float(stats["alpha"])
    if _count(stats.get("alpha_units")) or stats.get("alpha_units") == 0:
        out["alpha_units"] = stats["alpha_units"]
    curve = stats.get("curve")
    if isinstance(curve, list):
        out["curve"] = []
        for point in curve[:MAX_CURVE_POINTS]:
            if not isinstance(point, dict) or not isinstance(point.get("rater"), str):
                continue
            block, mean = point.get("block"), point.get("mean_best")
            if isinstance(block, int) and not isinstance(block, bool) and finite_number(mean):
                trials = point.get("trials")
                out["curve"].append({"rater": point["rater"], "block": block,
                                     "trials": trials if _count(trials) else None,
                                     "mean_best": float(mean)})  # fmt: skip
    return out


def _json_callback(handler: Any) -> Any:
    def on(sample: zenoh.Sample) -> None:
        try:
            obj = json.loads(sample.payload.to_bytes())
        except ValueError:
            return  # not ours to crash on: the page shows the last good state
        if isinstance(obj, dict):
            handler(obj)

    return on


# --------------------------------------------------------------------------- the app


def _page(role: str) -> str:
    """index.html, the operator's controls cut out for an evaluator (not hidden: absent)."""
    html = resources.files("hubotd.web").joinpath("static/index.html").read_text("utf-8")
    if role != "operator":
        start, end = "<!-- controls:begin -->", "<!-- controls:end -->"
        a, b = html.index(start), html.index(end) + len(end)
        html = html[:a] + html[b:]
    return html


def _what(value: object) -> str:
    """What a field holds, in JSON's words: a number or literal as it was written (``1.5``,
    ``true``, ``null``), else its JSON type (``a JSON string``)."""
    if value is None or isinstance(value, bool | int | float):
        return show(value)
    return f"a JSON {json_type(value)}"


class BodyError(ValueError):
    """A request body the page refuses; the message, in JSON's words, is the reply's error."""


class _NotJSON(ValueError):
    """A constant Python's parser takes and JSON has not (NaN, Infinity)."""


def _reject_constant(name: str) -> Any:
    raise _NotJSON(name)


def parse_body(raw: bytes) -> dict[str, Any]:
    """The JSON object of a request body (UTF-8, at most :data:`MAX_BODY_DEPTH` deep).

    Raises :class:`BodyError` saying what is wrong in JSON's words, with the line and column
    where the text stops being JSON; never RecursionError, whatever ``raw`` holds.
    """
    try:
        text = raw.decode("utf-8-sig")  # RFC 8259 lets a parser ignore a byte order mark
    except UnicodeDecodeError as exc:
        raise BodyError(f"the body is not UTF-8 text (byte {exc.start}): expected JSON") from None
    if not text.strip():
        raise BodyError("the body is empty: expected a JSON object")
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except RecursionError:
        raise BodyError(f"the body is JSON nested deeper than {MAX_BODY_DEPTH} levels") from None
    except json.JSONDecodeError as exc:
        what = exc.msg[:1].lower() + exc.msg[1:]
        where = f"line {exc.lineno}, column {exc.colno}"
        at = f"{what} {where}" if what.endswith(" at") else f"{what} at {where}"
        raise BodyError(f"the body is not JSON: {at}") from None
    except _NotJSON as exc:
        raise BodyError(f"the body is not JSON: {exc} is not a JSON number") from None
    except ValueError:  # the only other: an integer of more digits than Python converts
        raise BodyError("the body is not usable JSON: a number in it has too many digits") from None
    if not isinstance(obj, dict):
        raise BodyError(f"the body is a JSON {json_type(obj)}: expected a JSON object")
    if depth_exceeds(obj, MAX_BODY_DEPTH):
        raise BodyError(f"the body is JSON nested deeper than {MAX_BODY_DEPTH} levels")
    return obj


def own_hosts(host: str, port: int, scheme: str = "http") -> frozenset[str]:
    """The ``Host`` header values that name this server, lowercase.

    Its listen address as bound (``host:port``); when that is loopback or every address (0.0.0.0,
    ``::``), also ``localhost``, ``127.0.0.1`` and ``[::1]`` at the port, the names a browser on
    this machine reaches it by. A browser leaves the scheme's default port out, so at port 80
    (HTTP) or 443 (HTTPS) the names without a port count too.
    """
    name = host.strip("[]").lower()
    try:
        ip = ipaddress.ip_address(name)
    except ValueError:
        local = name == "localhost"
    else:
        local = ip.is_loopback or ip.is_unspecified
        name = f"[{ip.compressed}]" if ip.version == 6 else ip.compressed
    names = {name} | ({"localhost", "127.0.0.1", "[::1]"} if local else set())
    hosts = {f"{n}:{port}" for n in names}
    if port == {"http": 80, "https": 443}.get(scheme):
        hosts |= names
    return frozenset(hosts)


async def _refuse(scope: Scope, send: Send, status: int, error: str, close: bool = False) -> None:
    """A JSON ``{"ok": false, "error": …}`` answer to an HTTP request or, before it is accepted,
    to a websocket's handshake; ``close`` ends the connection (no more of its body is read)."""
    body = json.dumps({"ok": False, "error": error}, separators=(",", ":")).encode()
    headers = [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(body))]
    if close:
        headers.append((b"connection", b"close"))
    prefix = "websocket." if scope["type"] == "websocket" else ""
    await send({"type": f"{prefix}http.response.start", "status": status, "headers": headers})
    await send({"type": f"{prefix}http.response.body", "body": body})


class Guard:
    """ASGI middleware in front of every route: the ``Host`` check and the declared body size.

    A request or websocket whose ``Host`` is not one of ``hosts`` gets 421 Misdirected Request:
    a site that rebinds its own name to this address (DNS rebinding) makes the browser send that
    name, so it cannot read the state or the camera. A request whose ``Content-Length`` is over
    :data:`MAX_BODY_BYTES` gets 413 before a byte of its body is read, and its connection is
    closed; a body without one is counted as it streams (``build_app``'s ``read_body``).
    """

    def __init__(self, app: ASGIApp, hosts: Collection[str]) -> None:
        self.app = app
        self.hosts = frozenset(hosts)
        self.names = ", ".join(sorted(self.hosts))

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        """Refuse what the checks refuse, pass the rest to the app."""
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        headers = scope["headers"]
        given = [v.decode("latin-1").lower() for k, v in headers if k == b"host"]
        if len(given) != 1 or given[0] not in self.hosts:
            what = f"the Host {show(given[0])}" if len(given) == 1 else "no single Host header"
            error = f"{what} is not this server's address: it answers to {self.names} only"
            if scope["type"] == "http" or "websocket.http.response" in scope.get("extensions", {}):
                await _refuse(scope, send, 421, error)
            else:  # a server without websocket denial responses: the handshake fails
                await send({"type": "websocket.close", "code": WS_POLICY_VIOLATION})
            return
        if scope["type"] == "http":
            length = next((v for k, v in headers if k == b"content-length"), None)
            if length is not None and length.isdigit() and int(length) > MAX_BODY_BYTES:
                error = f"a body of {int(length)} bytes: the limit is {MAX_BODY_BYTES} bytes"
                await _refuse(scope, send, 413, error, close=True)
                return
        await self.app(scope, receive, send)


class WebsocketSlots:
    """The open websockets, counted per client address and in all, against the limits."""

    def __init__(
        self, per_client: int = MAX_WEBSOCKETS_PER_CLIENT, total: int = MAX_WEBSOCKETS
    ) -> None:
        self.per_client = per_client
        self.total = total
        self.open: Counter[str] = Counter()

    def admit(self, client: str) -> str | None:
        """Take a slot for ``client``, or say why not (a close reason, under 123 bytes)."""
        if self.open[client] >= self.per_client:
            n = self.open[client]
            return f"{n} websockets open from this address: the limit is {self.per_client}"
        if self.open.total() >= self.total:
            return f"{self.open.total()} websockets open in all: the limit is {self.total}"
        self.open[client] += 1
        return None

    def release(self, client: str) -> None:
        """Give ``client``'s slot back (once per :meth:`admit` that took one)."""
        self.open[client] -= 1
        if self.open[client] <= 0:
            del self.open[client]


def build_app(bridge: Bridge, hosts: Collection[str], scheme: str = "http") -> Any:
    """The ASGI app over ``bridge``, answering only to ``hosts`` (:func:`own_hosts`).

    A POST or websocket may carry no ``Origin`` (curl) or one of ``scheme://HOST`` for these
    hosts; another site's is refused.
    """
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.requests import ClientDisconnect, HTTPConnection, Request
    from starlette.responses import HTMLResponse, JSONResponse, Response
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocket, WebSocketDisconnect

    static = resources.files("hubotd.web").joinpath("static")
    origins = frozenset(f"{scheme}://{h}" for h in hosts)
    slots = WebsocketSlots()

    def origin_ok(conn: HTTPConnection) -> bool:
        origin = conn.headers.get("origin")
        return origin is None or origin.lower() in origins

    def refused(status: int, error: str, **headers: str) -> Response:
        return JSONResponse({"ok": False, "error": error}, status_code=status, headers=headers)

    async def index(_request: Request) -> Response:
        return HTMLResponse(_page(bridge.role), headers={"Cache-Control": "no-store"})

    async def state(_request: Request) -> Response:
        return JSONResponse(bridge.snapshot())

    async def camera(_request: Request) -> Response:
        with bridge.lock:
            frame = bridge.camera
        if frame is None:
            return JSONResponse({"ok": False, "error": "no camera frame published"}, 404)
        return Response(frame[0], media_type=frame[1], headers={"Cache-Control": "no-store"})

    async def read_body(request: Request) -> bytes | Response:
        """The body as it streams in, refused (413) as soon as it passes MAX_BODY_BYTES: never
        more than that is held. Guard has refused a Content-Length over it already."""
        chunks: list[bytes] = []
        size = 0
        try:
            async for chunk in request.stream():
                size += len(chunk)
                if size > MAX_BODY_BYTES:  # refused before this chunk is kept
                    limit = f"the limit is {MAX_BODY_BYTES} bytes"
                    error = f"a body of more than {MAX_BODY_BYTES} bytes: {limit}"
                    return refused(413, error, Connection="close")  # read no more of it
                chunks.append(chunk)
        except ClientDisconnect:
            return refused(400, "the client left before the body ended")
        return b"".join(chunks)

    async def _body(request: Request) -> dict[str, Any] | Response:
        if not origin_ok(request):
            return refused(403, "another site's request")
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return refused(415, "expected Content-Type: application/json")
        raw = await read_body(request)
        if isinstance(raw, Response):
            return raw
        try:
            return parse_body(raw)
        except BodyError as exc:
            return refused(400, str(exc))

    def rater_of(obj: dict[str, Any]) -> str | Response | None:
        """The body's rater, checked with the daemon's rule so that nothing bad is sent; None
        when it has none (curl, scripts), which the daemon stores as "unknown"."""
        if "rater" not in obj:
            return None
        try:
            return check_rater(obj["rater"])
        except ValueError as exc:
            return refused(400, str(exc))

    async def score(request: Request) -> Response:
        obj = await _body(request)
        if isinstance(obj, Response):
            return obj
        if "choice" in obj:  # the daemon takes one or the other: say where a choice goes
            return refused(400, "field choice in a score: expected integers trial, h and score "
                           "here; a pairwise choice goes to POST /api/choice")  # fmt: skip
        for key in ("trial", "h", "score"):
            value = obj.get(key)
            if key not in obj or not isinstance(value, int) or isinstance(value, bool):
                what = "missing" if key not in obj else _what(value)
                return refused(400, f"field {key} is {what}: expected integers trial, h and score")
        rater = rater_of(obj)
        if isinstance(rater, Response):
            return rater
        answer = await run_in_threadpool(bridge.score, obj["trial"], obj["h"], obj["score"], rater)
        return JSONResponse(answer)

    async def choice(request: Request) -> Response:
        obj = await _body(request)
        if isinstance(obj, Response):
            return obj
        if "score" in obj:
            return refused(400, "field score in a choice: expected trial, h and choice here; a "
                           "score 0-9 goes to POST /api/score")  # fmt: skip
        for key in ("trial", "h"):
            value = obj.get(key)
            if key not in obj or not isinstance(value, int) or isinstance(value, bool):
                what = "missing" if key not in obj else _what(value)
                return refused(400, f"field {key} is {what}: expected integers trial and h")
        given = obj.get("choice")
        if not isinstance(given, str) or given not in CHOICES:
            # A wrong word is quoted (cut to a few characters); anything else named by its type.
            what = ("missing" if "choice" not in obj
                    else show(given) if isinstance(given, str) else _what(given))  # fmt: skip
            return refused(400, f'field choice is {what}: expected "a" (the candidate before, '
                           'A, better), "same" or "b" (this one, B, better)')  # fmt: skip
        rater = rater_of(obj)
        if isinstance(rater, Response):
            return rater
        answer = await run_in_threadpool(bridge.choose, obj["trial"], obj["h"], given, rater)
        return JSONResponse(answer)

    async def replay(request: Request) -> Response:
        params = request.query_params
        ints = {}
        for key in ("trial", "h"):
            value = params.get(key)
            if value is None or not value.isdigit() or len(value) > 18:
                what = "missing" if value is None else show(value)
                return refused(400, f"query parameter {key} is {what}: expected integers trial "
                               "and h, e.g. /api/replay?trial=3&h=1")  # fmt: skip
            ints[key] = int(value)
        trial, h = ints["trial"], ints["h"]
        loop = asyncio.get_running_loop()
        deadline = loop.time() + REPLAY_WAIT_S
        while not bridge.replay_ready(trial, h) and loop.time() < deadline:
            await asyncio.sleep(0.02)
        answer = await run_in_threadpool(bridge.replay, trial, h)
        return JSONResponse(answer, status_code=200 if answer["ok"] else 404)

    async def learning(_request: Request) -> Response:
        return JSONResponse(await run_in_threadpool(bridge.learning))

    async def command(request: Request) -> Response:
        obj = await _body(request)
        if isinstance(obj, Response):
            return obj
        verb = obj.get("verb")
        if verb not in VERBS:
            what = ("field verb is missing" if "verb" not in obj
                    else f"verb {show(verb)}" if isinstance(verb, str)
                    else f"field verb is {_what(verb)}")  # fmt: skip
            return refused(400, f"{what}: expected one of {', '.join(VERBS)}")
        payload = {k: v for k, v in obj.items() if k != "verb"}
        # Forwarded as it is: the daemon validates it and its access control decides.
        answer = await run_in_threadpool(bridge.query, f"cmd/{verb}", payload)
        return JSONResponse(answer)

    async def push_state(websocket: WebSocket) -> None:
        """The state whenever it changes, at most PUSH_HZ times a second, until the page goes.

        The page sends nothing; reading anyway is what notices a page that closed or vanished
        while the state stands still (when nothing would be sent), so its slot is given back."""

        async def push() -> None:
            last = None
            while True:
                text = json.dumps(bridge.snapshot(), separators=(",", ":"))
                if text != last:
                    await websocket.send_text(text)
                    last = text
                await asyncio.sleep(1.0 / PUSH_HZ)

        async def listen() -> None:
            while (await websocket.receive())["type"] != "websocket.disconnect":
                pass  # what a client sends is ignored (uvicorn caps its size)

        tasks = [asyncio.ensure_future(push()), asyncio.ensure_future(listen())]
        try:
            done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)
        for task in done:
            exc = task.exception()
            if exc is not None and not isinstance(
                exc, WebSocketDisconnect | RuntimeError | OSError
            ):
                raise exc  # a fault of ours, not a page that went away

    async def ws(websocket: WebSocket) -> None:
        if not origin_ok(websocket):
            await websocket.close(code=WS_POLICY_VIOLATION)  # another site: refused, no accept
            return
        client = websocket.client.host if websocket.client else ""
        refusal = slots.admit(client)
        if refusal is not None:
            # Accepted only to be closed with the code and reason a page's script can read.
            with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
                await websocket.accept()
                await websocket.close(code=WS_TRY_AGAIN_LATER, reason=refusal)
            return
        try:
            await websocket.accept()
            await push_state(websocket)
        except (WebSocketDisconnect, RuntimeError, OSError):
            return
        finally:
            slots.release(client)

    app = Starlette(
        routes=[
            Route("/", index),
            Route("/api/state", state),
            Route("/api/camera", camera),
            Route("/api/replay", replay),
            Route("/api/learning", learning),
            Route("/api/score", score, methods=["POST"]),
            Route("/api/choice", choice, methods=["POST"]),
            Route("/api/command", command, methods=["POST"]),
            WebSocketRoute("/ws", ws),
            Mount("/static", StaticFiles(directory=str(static)), name="static"),
        ]
    )
    return Guard(app, hosts)


# --------------------------------------------------------------------------- serving


def has_credentials(path: str | None) -> bool:
    """Whether a JSON5 settings file (``--config``) gives this page a user and password of the
    secure profile (``transport.auth.usrpwd``): the page's own credentials, which the daemon's
    ACL judges."""
    if not path:
        return False
    try:
        cfg = zenoh.Config.from_json5(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise UsageError(f"--config {path}: {exc.strerror}") from None
    except zenoh.ZError as exc:
        raise UsageError(f"--config {path}: {exc}") from None
    return all(
        json.loads(cfg.get_json(f"transport/auth/usrpwd/{key}")) for key in ("user", "password")
    )


def exposure_allowed(host: str, port: int, tls: bool, config: str | None) -> bool:
    """Whether the page may listen at ``host:port``: on loopback always; anywhere else only
    over HTTPS (``tls``) and with the secure profile's credentials in ``config``
    (:func:`has_credentials`), or it would be open to the network."""
    return is_loopback(f"tcp/{host}:{port}") or (tls and has_credentials(config))


def listen_address(
    listen: str,
    *,
    tls_cert: str | None,
    tls_key: str | None,
    config: str | None,
    fatigue_limit: int,
) -> tuple[str, int]:
    """The (host, port) of ``listen`` (``HOST:PORT``) once the page may be served there with
    these settings: :class:`UsageError`, naming the option, for an address that is not one, a
    certificate without its key (or the other way round), an address beyond loopback without
    HTTPS and credentials (:func:`exposure_allowed`), or a fatigue limit below 1."""
    host, sep, port = listen.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535 or not host:
        raise UsageError(f"--listen {listen!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    host = host.strip("[]")
    if bool(tls_cert) != bool(tls_key):
        raise UsageError("--tls-cert and --tls-key go together")
    if not exposure_allowed(host, int(port), bool(tls_cert and tls_key), config):
        raise UsageError(
            f"--listen {listen}: not loopback, so the page would be open to the network; "
            "that needs HTTPS (--tls-cert, --tls-key) and the secure profile's credentials "
            "(--config), or listen on 127.0.0.1"
        )
    if fatigue_limit < 1:
        raise UsageError(f"--fatigue-limit {fatigue_limit}: expected >= 1")
    return host, int(port)


def serve(
    target: Target,
    host: str,
    port: int,
    *,
    tls_cert: str | None = None,
    tls_key: str | None = None,
    fatigue_limit: int = DEFAULT_FATIGUE_LIMIT,
    camera_connect: Sequence[str] = (),
    on_ready: Callable[[str, str], None] | None = None,
) -> None:
    """Serve the page for ``target`` at ``host:port`` (port 0: a free one) until uvicorn stops
    (SIGINT or SIGTERM). HTTPS when both ``tls_cert`` and ``tls_key`` are given. ``on_ready``
    is given the page's URL and this session's role once the socket is bound, just before
    serving. The caller checks the address first (:func:`listen_address`)."""
    import uvicorn

    config = zenoh_config(target)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise NoDaemon(f"cannot connect: {exc}") from None
    bridge = Bridge(session, target, fatigue_limit, camera_connect).start()
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(64)
        scheme = "https" if tls_cert and tls_key else "http"
        bound = sock.getsockname()[1]
        shown = f"[{host}]" if ":" in host else host
        app = build_app(bridge, own_hosts(host, bound, scheme), scheme)
        server = uvicorn.Server(
            uvicorn.Config(
                app,
                log_level="warning",
                ssl_certfile=tls_cert,
                ssl_keyfile=tls_key,
                lifespan="off",
                ws_max_size=MAX_BODY_BYTES,
            )
        )
        if on_ready is not None:
            on_ready(f"{scheme}://{shown}:{bound}/", bridge.role)
        server.run(sockets=[sock])
    finally:
        sock.close()
        bridge.close()
        closing: Any = session
        closing.close()


__all__ = [
    "BodyError",
    "Bridge",
    "Guard",
    "WebsocketSlots",
    "build_app",
    "exposure_allowed",
    "has_credentials",
    "listen_address",
    "own_hosts",
    "parse_body",
    "serve",
]
