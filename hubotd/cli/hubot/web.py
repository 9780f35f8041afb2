"""``hubot web``: the evaluation page — score, watch and stop the robot from a browser.

A small ASGI app (Starlette on uvicorn) that is an ordinary Zenoh client of the daemon, like every
``hubot`` command: it subscribes to ``state/joints``, ``state/health``, ``state/mode``,
``state/base`` and ``trial/events``, pushes what it sees to the page over a websocket (at most
20 times a second), and turns the page's scores and commands into ``eval`` and ``cmd/<verb>``
queries with **its own** credentials (``--config``), so the daemon's access control decides what
the page may do: an evaluator's credentials score only, an operator's add the controls. The page
shows the controls only to an operator — the server asks ``knowledge/stats`` (operator-only under
the ACL; answered on the default loopback profile) to know which it is — but it never filters a
command itself: a control forged from an evaluator's page reaches the daemon and is refused there.

Security: it binds 127.0.0.1 by default; another ``--listen`` address needs ``--tls-cert`` and
``--tls-key`` (HTTPS) and a ``--config`` with credentials, or it is refused. GET never changes
anything; a POST must be JSON, and a POST or websocket whose ``Origin`` is another site is
refused (403), so another page in the same browser cannot drive the robot.

The page (``static/``: plain HTML, JS and SVG, no CDN, no library) is driven by keys on the whole
document: 0-9 score the candidate on display (0 excellent, 9 worst, as in the paper), ``s`` skips
it (no score is sent, as ``hubot eval`` does), Space is the e-stop (operators). Elements carry
stable ``data-testid`` attributes (docs/web.md) for tests and users' scripts.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import signal
import socket
import threading
from collections import Counter, deque
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import zenoh

from hubotd.api.payloads import MODES, SCHEMA, encode
from hubotd.api.session import is_loopback
from hubotd.cli.hubot.connection import (
    EXIT_OK,
    NoDaemon,
    UsageError,
    _zenoh_config,
    endpoints,
    get_as_self,
    robot_key,
)

# Zenoh sessions here are built by hubotd.api.session.loopback_config (through
# connection._zenoh_config): multicast and gossip scouting off, 127.0.0.1 endpoints unless the
# user's --config says otherwise (the network rule).

#: The page's state is pushed at most this often (Hz): 20 Hz draws a moving arm smoothly, and
#: ``state/joints`` comes at 50 Hz.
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


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "web",
        help="the evaluation page: score, watch and stop the robot from a browser",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    p.add_argument(
        "--listen",
        default="127.0.0.1:8080",
        metavar="HOST:PORT",
        help="where the page is served (default 127.0.0.1:8080; port 0 picks a free one); an "
        "address other than loopback needs --tls-cert, --tls-key and --config credentials",
    )
    p.add_argument("--tls-cert", metavar="PEM", help="HTTPS certificate (PEM)")
    p.add_argument("--tls-key", metavar="PEM", help="HTTPS private key (PEM)")
    p.add_argument(
        "--camera-connect",
        action="append",
        metavar="ENDPOINT",
        help="also take the head camera's frames from here: a hubotd twin publishes them on its "
        "own session (default tcp/127.0.0.1:7448); frames on the daemon's network are shown "
        "without it",
    )
    p.add_argument(
        "--fatigue-limit",
        type=int,
        default=DEFAULT_FATIGUE_LIMIT,
        metavar="N",
        help=f"scores per session before the page stops asking (default {DEFAULT_FATIGUE_LIMIT})",
    )
    # The global options also after ``web`` (hubot web --connect EP --robot-id ID): SUPPRESS
    # leaves the global value alone unless given here.
    p.add_argument("--connect", action="append", default=argparse.SUPPRESS, metavar="ENDPOINT",
                   help="as hubot --connect")  # fmt: skip
    p.add_argument(
        "--robot-id", default=argparse.SUPPRESS, metavar="ID", help="as hubot --robot-id"
    )
    p.add_argument(
        "--config", default=argparse.SUPPRESS, metavar="JSON5FILE", help="as hubot --config"
    )
    p.set_defaults(handler=cmd_web)


# --------------------------------------------------------------------------- the bridge


class Bridge:
    """The Zenoh side: the latest state, the trial as the events tell it, and the queries.

    Zenoh's callbacks run on its own threads; they only update this object under its lock; the
    ASGI side reads :meth:`snapshot` (each websocket sends it when it changed).
    """

    def __init__(
        self, session: zenoh.Session, args: argparse.Namespace, fatigue_limit: int
    ) -> None:
        self.session = session
        self.args = args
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
            key = robot_key(self.args, name)
            self._subs.append(self.session.declare_subscriber(key, _json_callback(handler)))
        camera = robot_key(self.args, "sim/camera")
        self._subs.append(self.session.declare_subscriber(camera, self._on_camera))
        for endpoint in getattr(self.args, "camera_connect", None) or []:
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
                robot_key(self.args, "knowledge/stats"), payload=encode({}), timeout=ROLE_PROBE_S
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
                "robot_id": self.args.robot_id,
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
        key = robot_key(self.args, name)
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
    html = resources.files("hubotd.cli.hubot").joinpath("static/index.html").read_text("utf-8")
    if role != "operator":
        start, end = "<!-- controls:begin -->", "<!-- controls:end -->"
        a, b = html.index(start), html.index(end) + len(end)
        html = html[:a] + html[b:]
    return html


def build_app(bridge: Bridge, origin_ok: Any) -> Any:
    """The Starlette app over ``bridge``; ``origin_ok(request_or_ws)`` checks the Origin."""
    from starlette.applications import Starlette
    from starlette.concurrency import run_in_threadpool
    from starlette.requests import Request
    from starlette.responses import HTMLResponse, JSONResponse, Response
    from starlette.routing import Mount, Route, WebSocketRoute
    from starlette.staticfiles import StaticFiles
    from starlette.websockets import WebSocket, WebSocketDisconnect

    static = resources.files("hubotd.cli.hubot").joinpath("static")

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

    async def _body(request: Request) -> dict[str, Any] | Response:
        if not origin_ok(request):
            return JSONResponse({"ok": False, "error": "another site's request"}, status_code=403)
        if request.headers.get("content-type", "").split(";")[0].strip() != "application/json":
            return JSONResponse(
                {"ok": False, "error": "expected Content-Type: application/json"}, status_code=415
            )
        try:
            obj = json.loads(await request.body())
        except ValueError:
            return JSONResponse({"ok": False, "error": "the body is not JSON"}, status_code=400)
        if not isinstance(obj, dict):
            return JSONResponse({"ok": False, "error": "expected a JSON object"}, status_code=400)
        return obj

    async def score(request: Request) -> Response:
        obj = await _body(request)
        if isinstance(obj, Response):
            return obj
        ints = [obj.get(k) for k in ("trial", "h", "score")]
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in ints):
            return JSONResponse(
                {"ok": False, "error": "expected integers trial, h and score"}, status_code=400
            )
        trial, h, value = (int(v) for v in ints)  # type: ignore[arg-type]
        answer = await run_in_threadpool(bridge.score, trial, h, value)
        return JSONResponse(answer)

    async def command(request: Request) -> Response:
        obj = await _body(request)
        if isinstance(obj, Response):
            return obj
        verb = obj.get("verb")
        if verb not in VERBS:
            return JSONResponse(
                {"ok": False, "error": f"verb {verb!r}: expected one of {', '.join(VERBS)}"},
                status_code=400,
            )
        payload = {k: v for k, v in obj.items() if k != "verb"}
        # Forwarded as it is: the daemon validates it and its access control decides.
        answer = await run_in_threadpool(bridge.query, f"cmd/{verb}", payload)
        return JSONResponse(answer)

    async def ws(websocket: WebSocket) -> None:
        if not origin_ok(websocket):
            await websocket.close(code=1008)  # policy violation: another site
            return
        await websocket.accept()
        last = None
        try:
            while True:
                text = json.dumps(bridge.snapshot(), separators=(",", ":"))
                if text != last:
                    await websocket.send_text(text)
                    last = text
                await asyncio.sleep(1.0 / PUSH_HZ)
        except (WebSocketDisconnect, RuntimeError, OSError):
            return

    return Starlette(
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


# --------------------------------------------------------------------------- the command


def _listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535 or not host:
        raise UsageError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8080")
    return host.strip("[]"), int(port)


def _has_credentials(path: str | None) -> bool:
    """Whether a ``--config`` JSON5 file gives this page a user and password of the secure
    profile (``transport.auth.usrpwd``): the page's own credentials, which the daemon's ACL
    judges."""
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


def cmd_web(args: argparse.Namespace) -> int:
    host, port = _listen(args.listen)
    tls = bool(args.tls_cert and args.tls_key)
    if bool(args.tls_cert) != bool(args.tls_key):
        raise UsageError("--tls-cert and --tls-key go together")
    if not is_loopback(f"tcp/{host}:{port}") and not (tls and _has_credentials(args.config)):
        raise UsageError(
            f"--listen {args.listen}: not loopback, so the page would be open to the network; "
            "that needs HTTPS (--tls-cert, --tls-key) and the secure profile's credentials "
            "(--config), or listen on 127.0.0.1"
        )
    if args.fatigue_limit < 1:
        raise UsageError(f"--fatigue-limit {args.fatigue_limit}: expected >= 1")
    import uvicorn

    config = _zenoh_config(args)
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise NoDaemon(f"cannot connect: {exc}") from None
    bridge = Bridge(session, args, args.fatigue_limit).start()
    sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind((host, port))
        sock.listen(64)
        scheme = "https" if tls else "http"
        bound = sock.getsockname()[1]
        shown = f"[{host}]" if ":" in host else host
        own = {f"{scheme}://{shown}:{bound}", f"{scheme}://localhost:{bound}"}

        def origin_ok(conn: Any) -> bool:
            origin = conn.headers.get("origin")
            return origin is None or origin in own

        app = build_app(bridge, origin_ok)
        server = uvicorn.Server(
            uvicorn.Config(
                app,
                log_level="warning",
                ssl_certfile=args.tls_cert,
                ssl_keyfile=args.tls_key,
                lifespan="off",
            )
        )
        print(
            f"hubot web: {scheme}://{shown}:{bound}/ (robot {args.robot_id}, role {bridge.role}; "
            f"daemon at {', '.join(endpoints(args))})",
            flush=True,
        )
        # uvicorn catches SIGINT and SIGTERM to shut down gracefully, then raises them again
        # for the handlers that were there before: these make that a clean exit 0.
        for signum in (signal.SIGINT, signal.SIGTERM):
            signal.signal(signum, lambda _n, _f: None)
        server.run(sockets=[sock])
    finally:
        sock.close()
        bridge.close()
        closing: Any = session
        closing.close()
    return EXIT_OK


__all__ = ["Bridge", "build_app", "cmd_web"]
