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
it (no score is sent, as ``hubot eval`` does), Space is the e-stop (operators). Elements carry
stable ``data-testid`` attributes (docs/web.md) for tests and users' scripts.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import math
import socket
import threading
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
from hubotd.client.connection import NoDaemon, Target, UsageError, get_as_self, zenoh_config

if TYPE_CHECKING:
    from starlette.types import ASGIApp, Receive, Scope, Send

# Zenoh sessions here are built by hubotd.api.session.loopback_config (through
# hubotd.client.connection.zenoh_config): multicast and gossip scouting off, 127.0.0.1 endpoints
# unless the user's settings file (--config) says otherwise (the network rule).

PUSH_HZ = 20.0
#: Scores a person gives in one session before the page stops asking (fatigue; preference-
#: labelling tools cap sessions the same way); ``--fatigue-limit`` changes it.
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
        self.history: deque[int] = deque(maxlen=HISTORY)
        self.units: Counter[int] = Counter()
        self.scores_sent = 0
        self.role = "evaluator"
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
        with self.lock:
            self.joints = positions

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
                t.update(status="awaiting" if obj.get("awaiting_score") else "displayed",
                         trial=obj.get("trial"), h=obj.get("h"), H=obj.get("H"))  # fmt: skip
            elif kind == "scored":
                t.update(status="scored", evaluations=t.get("evaluations", 0) + 1)
                if isinstance(obj.get("score"), int):
                    self.history.append(obj["score"])
            elif kind == "finished":
                t.update(status="finished", best_score=obj.get("best_score"))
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
                "base": {k: self.base.get(k) for k in ("x", "y", "yaw", "v", "w")},
                "trial": dict(self.trial),
                "history": list(self.history),
                "units": {str(u): n for u, n in sorted(self.units.items())},
                "scores_sent": self.scores_sent,
                "fatigue_limit": self.fatigue_limit,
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

    def score(self, trial: int, h: int, score: int) -> dict[str, Any]:
        with self.lock:
            if self.scores_sent >= self.fatigue_limit:
                return {"ok": False, "error": f"the session's fatigue limit of "
                        f"{self.fatigue_limit} scores is reached: take a break"}  # fmt: skip
        answer = self.query("eval", {"trial": trial, "h": h, "score": score})
        if answer.get("ok"):
            with self.lock:
                self.scores_sent += 1
        return answer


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

    async def score(request: Request) -> Response:
        obj = await _body(request)
        if isinstance(obj, Response):
            return obj
        for key in ("trial", "h", "score"):
            value = obj.get(key)
            if key not in obj or not isinstance(value, int) or isinstance(value, bool):
                what = "missing" if key not in obj else _what(value)
                return refused(400, f"field {key} is {what}: expected integers trial, h and score")
        answer = await run_in_threadpool(bridge.score, obj["trial"], obj["h"], obj["score"])
        return JSONResponse(answer)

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
            Route("/api/score", score, methods=["POST"]),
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
