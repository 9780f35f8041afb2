"""``hubot web`` against hostile clients: the body cap, deep JSON, the websocket limits and the
``Host`` check, on a real server over real loopback HTTP and websockets.

The server is the real ``hubot web --listen 127.0.0.1:0`` process on a stand-in daemon (the
``serve_web`` of test_web_bridge.py), so every check crosses uvicorn's own parser and flow
control as a browser's or an attacker's request would. Each test asserts what the server
answered, and that a legitimate score and state still work after the abuse; none times anything.
Websockets come from several loopback source addresses (127.0.0.2, …; all of 127.0.0.0/8 is
this machine) so that the per-address and overall limits can be told apart.
"""

from __future__ import annotations

import contextlib
import http.client
import json
import re
import socket
import time
from collections.abc import Iterable, Iterator
from typing import Any
from urllib.parse import urlsplit

import pytest
from test_web_bridge import FakeDaemon, serve_web
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from hubotd.web.server import (
    MAX_BODY_BYTES,
    MAX_BODY_DEPTH,
    MAX_WEBSOCKETS,
    MAX_WEBSOCKETS_PER_CLIENT,
    own_hosts,
)

# The server listens on 127.0.0.1 only; its stand-in daemon is a loopback Zenoh peer.

ROBOT = "harden1"
#: Python's names for JSON's types: an error text that says one of these speaks Python, not JSON.
PYTHON_WORDS = re.compile(r"\b(dict|list|tuple|str|float|int|bool|NoneType|None|True|False)\b")


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    directory = tmp_path_factory.mktemp("web-hardening")
    with serve_web(directory, ROBOT, "--fatigue-limit", "10000") as (daemon, url):
        yield Server(daemon, int(urlsplit(url).port or 0))


class Server:
    """The running server: its daemon stand-in and port, and requests to it."""

    def __init__(self, daemon: FakeDaemon, port: int) -> None:
        self.daemon = daemon
        self.port = port
        self.host = f"127.0.0.1:{port}"

    def request(
        self,
        method: str,
        path: str,
        body: bytes | None = None,
        headers: dict[str, str] | None = None,
    ) -> tuple[int, dict[str, str], Any]:
        """(status, headers, the JSON body or the bytes) of one request on its own connection."""
        conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=20)
        try:
            conn.request(method, path, body=body, headers=headers or {})
            resp = conn.getresponse()
            return _answer(resp)
        finally:
            conn.close()

    def post(self, path: str, body: bytes, **headers: str) -> tuple[int, dict[str, str], Any]:
        """A POST of ``body`` as JSON."""
        return self.request("POST", path, body, {"Content-Type": "application/json", **headers})

    def raw(self, head: bytes, parts: Iterable[bytes] = ()) -> tuple[int, dict[str, str], Any]:
        """The answer to bytes written on the wire as they are: ``head``, then ``parts``."""
        with socket.create_connection(("127.0.0.1", self.port), timeout=20) as sock:
            sock.sendall(head)
            for part in parts:
                sock.sendall(part)
            resp = http.client.HTTPResponse(sock)
            resp.begin()
            answer = _answer(resp)
            if answer[1].get("connection") == "close":  # then the server reads no more of it
                # A reset is a close with bytes of ours unread.
                with contextlib.suppress(ConnectionResetError):
                    assert sock.recv(1) == b"", "the connection was left open"
            return answer

    def scores_legitimately(self) -> None:
        """A score the page would send still reaches the daemon and is answered."""
        trial = len(self.daemon.scores) + 1000
        status, _, body = self.post("/api/score", json.dumps(
            {"trial": trial, "h": 1, "score": 4}).encode())  # fmt: skip
        assert status == 200 and body["ok"] is True, body
        assert self.daemon.scores[-1]["trial"] == trial
        status, _, state = self.request("GET", "/api/state")
        assert status == 200 and state["robot_id"] == ROBOT


def _answer(resp: http.client.HTTPResponse) -> tuple[int, dict[str, str], Any]:
    headers = {k.lower(): v for k, v in resp.getheaders()}
    data = resp.read()
    if headers.get("content-type", "").startswith("application/json"):
        return resp.status, headers, json.loads(data)
    return resp.status, headers, data


def _padded(size: int) -> bytes:
    """A valid score body of exactly ``size`` bytes (a long extra field the server ignores)."""
    head, tail = b'{"trial": 7, "h": 1, "score": 2, "pad": "', b'"}'
    return head + b"x" * (size - len(head) - len(tail)) + tail


def _chunked(data: bytes, size: int = 4096, end: bool = True) -> list[bytes]:
    """``data`` in HTTP/1.1 chunks; without ``end`` the body never ends."""
    parts = [b"%x\r\n%s\r\n" % (len(data[i : i + size]), data[i : i + size])
             for i in range(0, len(data), size)]  # fmt: skip
    return [*parts, b"0\r\n\r\n"] if end else parts


def _head(server: Server, length: str) -> bytes:
    return (f"POST /api/score HTTP/1.1\r\nHost: {server.host}\r\n"
            f"Content-Type: application/json\r\n{length}\r\n\r\n").encode()  # fmt: skip


# ---------------------------------------------------------------------------- the body cap


def test_a_body_declared_over_the_limit_is_refused_before_it_is_sent(server: Server) -> None:
    # 600 MB announced, not a byte of it sent: the answer comes anyway, and the connection is
    # closed so that no more of it would be read.
    status, headers, body = server.raw(_head(server, f"Content-Length: {600 * 1024 * 1024}"))
    assert status == 413, body
    assert f"the limit is {MAX_BODY_BYTES} bytes" in body["error"] and body["ok"] is False
    assert headers.get("connection") == "close"
    status, _, body = server.raw(_head(server, f"Content-Length: {MAX_BODY_BYTES + 1}"))
    assert status == 413 and str(MAX_BODY_BYTES + 1) in body["error"]
    server.scores_legitimately()


def test_a_streamed_body_is_refused_as_soon_as_it_passes_the_limit(server: Server) -> None:
    # No length announced: the body is counted as it comes, and refused while the client is
    # still sending (it never sends the end), so the server cannot have held it all.
    never_ending = _chunked(b" " * (MAX_BODY_BYTES + 4096), end=False)
    status, headers, body = server.raw(_head(server, "Transfer-Encoding: chunked"), never_ending)
    assert status == 413, body
    assert f"more than {MAX_BODY_BYTES} bytes: the limit is {MAX_BODY_BYTES} bytes" in body["error"]
    assert headers.get("connection") == "close"
    server.scores_legitimately()


def test_a_body_of_exactly_the_limit_is_served(server: Server) -> None:
    before = len(server.daemon.scores)
    exact = _padded(MAX_BODY_BYTES)
    streamed = server.raw(_head(server, "Transfer-Encoding: chunked"), _chunked(exact))
    declared = server.raw(_head(server, f"Content-Length: {len(exact)}"), [exact])
    for status, _, body in (streamed, declared):
        assert status == 200 and body["ok"] is True, body
    assert [s["trial"] for s in server.daemon.scores[before:]] == [7, 7]


# ---------------------------------------------------------------------------- JSON


def _nested(depth: int) -> bytes:
    """A valid score body whose arrays and objects nest ``depth`` levels (the object is one)."""
    inner = "[" * (depth - 1) + "]" * (depth - 1)
    return f'{{"trial": 8, "h": 1, "score": 3, "deep": {inner}}}'.encode()


@pytest.mark.parametrize(
    "body",
    [
        b"[" * 30000 + b"]" * 30000,
        b'{"a": ' * 9000 + b"1" + b"}" * 9000,
        _nested(MAX_BODY_DEPTH + 1),
    ],
    ids=["arrays-30000-deep", "objects-9000-deep", "one-level-too-deep"],
)
def test_json_nested_too_deep_is_a_400_not_a_crash(server: Server, body: bytes) -> None:
    assert len(body) <= MAX_BODY_BYTES  # refused for its depth, not its size
    status, _, answer = server.post("/api/score", body)
    assert status == 400, answer
    assert answer["error"] == f"the body is JSON nested deeper than {MAX_BODY_DEPTH} levels"
    server.scores_legitimately()


def test_json_nested_as_deep_as_allowed_is_served(server: Server) -> None:
    status, _, answer = server.post("/api/score", _nested(MAX_BODY_DEPTH))
    assert status == 200 and answer["ok"] is True, answer


@pytest.mark.parametrize(
    ("path", "body", "error"),
    [
        ("/api/score", b"", "the body is empty: expected a JSON object"),
        ("/api/score", b"[1, 2]", "the body is a JSON array: expected a JSON object"),
        ("/api/score", b"null", "the body is a JSON null: expected a JSON object"),
        ("/api/score", b'"score"', "the body is a JSON string: expected a JSON object"),
        ("/api/score", b"4.5", "the body is a JSON number: expected a JSON object"),
        ("/api/score", b'{"trial": 1,', "the body is not JSON: expecting property name enclosed "
         "in double quotes at line 1, column 13"),
        ("/api/score", b'{\n  "trial": 1,\n  "h" 2\n}',
         "the body is not JSON: expecting ':' delimiter at line 3, column 7"),
        ("/api/score", b'{"trial": "1', "the body is not JSON: unterminated string starting at "
         "line 1, column 11"),
        ("/api/score", b'{"trial": NaN}', "the body is not JSON: NaN is not a JSON number"),
        ("/api/score", b'{"trial": "\xff"}', "the body is not UTF-8 text (byte 11): expected JSON"),
        ("/api/score", b'{"trial": 1, "h": 1}',
         "field score is missing: expected integers trial, h and score"),
        ("/api/score", b'{"trial": "1", "h": 1, "score": 3}',
         "field trial is a JSON string: expected integers trial, h and score"),
        ("/api/score", b'{"trial": 1, "h": null, "score": 3}',
         "field h is null: expected integers trial, h and score"),
        ("/api/score", b'{"trial": 1, "h": 1, "score": 1.5}',
         "field score is 1.5: expected integers trial, h and score"),
        ("/api/score", b'{"trial": 1, "h": 1, "score": true}',
         "field score is true: expected integers trial, h and score"),
        ("/api/score", b'{"trial": {}, "h": 1, "score": 3}',
         "field trial is a JSON object: expected integers trial, h and score"),
        ("/api/command", b"{}",
         "field verb is missing: expected one of estop, reset, mode, handover"),
        ("/api/command", b'{"verb": null}',
         "field verb is null: expected one of estop, reset, mode, handover"),
        ("/api/command", b'{"verb": ["estop"]}',
         "field verb is a JSON array: expected one of estop, reset, mode, handover"),
        ("/api/command", b'{"verb": "dance"}',
         'verb "dance": expected one of estop, reset, mode, handover'),
    ],
)  # fmt: skip
def test_errors_say_what_is_wrong_in_jsons_words(
    server: Server, path: str, body: bytes, error: str
) -> None:
    before = len(server.daemon.scores)
    status, _, answer = server.post(path, body)
    assert status == 400 and answer == {"ok": False, "error": error}
    assert not PYTHON_WORDS.search(answer["error"]), answer["error"]
    assert len(server.daemon.scores) == before  # refused before the daemon


def test_a_long_unknown_verb_is_not_echoed_whole(server: Server) -> None:
    status, _, answer = server.post("/api/command", json.dumps({"verb": "x" * 10000}).encode())
    assert status == 400 and len(answer["error"]) < 200, answer


# ---------------------------------------------------------------------------- the Host check


def test_a_request_for_another_host_is_misdirected(server: Server) -> None:
    before = len(server.daemon.scores)
    other_port = server.port + 1 if server.port < 65535 else server.port - 1
    for host in ("evil.example", f"evil.example:{server.port}", f"127.0.0.1:{other_port}",
                 "127.0.0.1", f"rebound.127.0.0.1.nip.io:{server.port}"):  # fmt: skip
        for path in ("/", "/api/state", "/api/camera", "/static/app.js", "/nowhere"):
            status, _, body = server.request("GET", path, headers={"Host": host})
            assert status == 421, (host, path, status)
            assert body["ok"] is False and "is not this server's address" in body["error"]
        status, _, body = server.post("/api/score", b'{"trial": 1, "h": 1, "score": 0}', Host=host)
        assert status == 421, (host, body)
    assert len(server.daemon.scores) == before  # nothing reached the daemon
    # HTTP/1.0 needs no Host: none is not this server's either.
    status, _, body = server.raw(b"GET /api/state HTTP/1.0\r\n\r\n")
    assert status == 421 and "no single Host header" in body["error"]


def test_the_servers_own_names_are_served(server: Server) -> None:
    for host in (server.host, f"localhost:{server.port}", f"LocalHost:{server.port}",
                 f"[::1]:{server.port}"):  # fmt: skip
        status, _, state = server.request("GET", "/api/state", headers={"Host": host})
        assert status == 200 and state["robot_id"] == ROBOT, host
    # The Origin check still holds for a request to the right host.
    status, _, body = server.post(
        "/api/command", b'{"verb": "estop"}', Origin="http://evil.example"
    )
    assert status == 403, body


def test_a_websocket_for_another_host_is_refused(server: Server) -> None:
    with pytest.raises(InvalidStatus) as refused:
        _ws(server, host=f"evil.example:{server.port}")
    assert refused.value.response.status_code == 421
    assert b"is not this server's address" in refused.value.response.body
    with _ws(server, host=f"localhost:{server.port}") as page:
        assert json.loads(page.recv(timeout=10))["robot_id"] == ROBOT


def test_own_hosts() -> None:
    loopback = own_hosts("127.0.0.1", 8080)
    assert loopback == {"127.0.0.1:8080", "localhost:8080", "[::1]:8080"}
    assert own_hosts("::1", 8080) == loopback
    # Every address: this machine's names too, since a browser here reaches it by them.
    everywhere = {"0.0.0.0:8443", "127.0.0.1:8443", "localhost:8443", "[::1]:8443"}
    assert own_hosts("0.0.0.0", 8443, "https") == everywhere
    assert own_hosts("192.168.1.20", 8443, "https") == {"192.168.1.20:8443"}
    assert own_hosts("Robot.Local", 443, "https") == {"robot.local:443", "robot.local"}
    assert "localhost" in own_hosts("127.0.0.1", 80)  # a browser leaves the default port out


# ---------------------------------------------------------------------------- websockets


def _ws(server: Server, source: str = "127.0.0.1", host: str | None = None) -> ClientConnection:
    """A websocket to /ws from loopback address ``source``, naming ``host`` (the server's own by
    default) in its Host header."""
    sock = socket.create_connection(("127.0.0.1", server.port), 10, (source, 0))
    try:
        return connect(f"ws://{host or server.host}/ws", sock=sock, open_timeout=10)
    except BaseException:
        sock.close()
        raise


def _admitted(page: ClientConnection) -> str | None:
    """None when the server sends the page its state; the close reason when it refuses it
    (try again later)."""
    try:
        state = json.loads(page.recv(timeout=10))
    except ConnectionClosed as exc:
        page.close()
        assert exc.rcvd is not None and exc.rcvd.code == 1013, exc
        return exc.rcvd.reason
    assert state["robot_id"] == ROBOT
    return None


def _refusal(server: Server, source: str) -> str:
    page = _ws(server, source)
    reason = _admitted(page)
    assert reason is not None, f"a websocket from {source} was admitted"
    return reason


def _admit(server: Server, source: str, timeout: float = 20.0) -> ClientConnection:
    """A websocket from ``source`` that the server admitted, retried while it says "try again
    later" (a slot that was just given up is free once the server has noticed)."""
    deadline = time.monotonic() + timeout
    while True:
        page = _ws(server, source)
        reason = _admitted(page)
        if reason is None:
            return page
        assert time.monotonic() < deadline, f"never admitted from {source}: {reason}"
        time.sleep(0.05)


def test_websockets_are_limited_per_address_and_in_all_and_freed_when_pages_go(
    server: Server,
) -> None:
    per, total = MAX_WEBSOCKETS_PER_CLIENT, MAX_WEBSOCKETS
    sources = [f"127.0.0.{2 + i}" for i in range(total // per)]
    extra = f"127.0.0.{2 + len(sources)}"
    held: list[ClientConnection] = []
    try:
        held += [_admit(server, sources[0]) for _ in range(per)]
        reason = _refusal(server, sources[0])
        assert reason == f"{per} websockets open from this address: the limit is {per}"
        for source in sources[1:]:
            held += [_admit(server, source) for _ in range(per)]
        assert len(held) == total
        assert _refusal(server, extra) == f"{total} websockets open in all: the limit is {total}"
        server.scores_legitimately()  # the page still works with every slot taken

        # A page closed cleanly gives its slot back...
        held.pop(0).close()
        held.append(_admit(server, extra))
        assert "in all" in _refusal(server, extra)
        # ...and so does one that vanished without a close frame while the state stood still
        # (the stand-in daemon publishes nothing: after it went, the server had nothing to send)...
        vanished = held.pop(0)
        vanished.socket.shutdown(socket.SHUT_RDWR)
        vanished.close()
        held.append(_admit(server, extra))
        # ...and one the server closed for a message over the size limit.
        too_big = held.pop(0)
        too_big.send("x" * (MAX_BODY_BYTES + 1))
        with pytest.raises(ConnectionClosed) as closed:
            while True:  # a state pushed before the close (the score above) may come first
                too_big.recv(timeout=10)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009  # too big
        held.append(_admit(server, extra))
        assert "in all" in _refusal(server, extra)
    finally:
        for page in held:
            page.close()
    # All closed: a whole address's worth is admitted again, and the page works.
    held = [_admit(server, sources[-1]) for _ in range(per)]
    for page in held:
        page.close()
    server.scores_legitimately()
