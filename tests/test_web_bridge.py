"""``hubot web``'s server against a stand-in daemon on real Zenoh (no browser, no twin).

A test session listens on a loopback port and plays the daemon's side of the keys the page
uses: it publishes state and camera frames and answers ``eval`` (the daemon's own behaviour is
tested elsewhere; here it is the boundary of the code under test). The server is the real
``hubot web`` process; the checks go through its HTTP API.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from support import free_port

from hubotd.api.payloads import encode
from hubotd.api.session import loopback_config

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

BIN = Path(sys.executable).parent


class FakeDaemon:
    """The daemon's side of ``eval`` and the publications, on a listening peer session."""

    def __init__(self, endpoint: str, robot: str) -> None:
        self.session = zenoh.open(loopback_config("peer", listen=[endpoint]))
        self.robot = robot
        self.scores: list[dict[str, Any]] = []
        self._q = self.session.declare_queryable(f"hubot/{robot}/eval", self._on_eval)

    def _on_eval(self, query: zenoh.Query) -> None:
        obj = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
        self.scores.append(obj)
        query.reply(query.key_expr, encode({"ok": True, **obj}))

    def put(self, name: str, payload: bytes, attachment: bytes | None = None) -> None:
        self.session.put(f"hubot/{self.robot}/{name}", payload, attachment=attachment)

    def close(self) -> None:
        self._q.undeclare()
        self.session.close()


@contextlib.contextmanager
def serve_web(directory: Path, robot: str, *web_args: str) -> Iterator[tuple[FakeDaemon, str]]:
    """A stand-in daemon and a real ``hubot web --listen 127.0.0.1:0 WEB_ARGS`` process on it,
    once the server printed its URL: (the daemon, the URL); stopped with SIGTERM (exit 0)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    daemon = FakeDaemon(endpoint, robot)
    out = directory / "web.out"
    with out.open("w") as f:
        proc = subprocess.Popen(
            [str(BIN / "hubot"), "--connect", endpoint, "--robot-id", robot, "web",
             "--listen", "127.0.0.1:0", *web_args],
            stdout=f, stderr=subprocess.STDOUT, env=dict(os.environ),
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        url = None
        while url is None:
            assert proc.poll() is None, out.read_text()
            assert time.monotonic() < deadline, out.read_text()
            words = out.read_text().split()
            url = next((w for w in words if w.startswith("http")), None)
            time.sleep(0.1)
        assert "role evaluator" in out.read_text()  # nobody answers knowledge/stats
        yield daemon, url
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            assert proc.wait(20) == 0, out.read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
            daemon.close()


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[FakeDaemon, str]]:
    with serve_web(tmp_path, "fake1", "--fatigue-limit", "2") as server:
        yield server


def _get(url: str) -> Any:
    with urllib.request.urlopen(url, timeout=10) as r:
        body = r.read()
        return json.loads(body) if r.headers.get_content_type() == "application/json" else body


def _post(url: str, body: dict[str, Any]) -> dict[str, Any]:
    request = urllib.request.Request(
        url, data=json.dumps(body).encode(), headers={"Content-Type": "application/json"}
    )
    try:
        with urllib.request.urlopen(request, timeout=15) as r:
            return dict(json.loads(r.read()))
    except urllib.error.HTTPError as exc:
        return dict(json.loads(exc.read()))


def _until(check: Any, what: str, timeout: float = 20.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError(f"never: {what}")


def test_the_page_shows_the_head_camera_when_frames_are_published(
    served: tuple[FakeDaemon, str],
) -> None:
    daemon, url = served
    assert _get(url + "api/state")["camera"] is None
    with pytest.raises(urllib.error.HTTPError):
        _get(url + "api/camera")
    frame = b"\xff\xd8 a jpeg frame \xff\xd9"
    meta = json.dumps({"t": 1.5, "seq": 0, "width": 160, "height": 120, "format": "jpeg"})

    def seen() -> Any:
        daemon.put("sim/camera", frame, attachment=meta.encode())
        return _get(url + "api/state")["camera"]

    camera = _until(seen, "a camera frame in the state")
    assert camera["width"] == 160 and camera["height"] == 120
    assert _get(url + "api/camera") == frame


def test_a_malformed_state_sample_changes_nothing_and_the_server_stays_up(
    served: tuple[FakeDaemon, str],
) -> None:
    daemon, url = served
    good = encode({"t": 1.0, "joints": {"r_elbow": {"position": 0.5}}})

    def shown() -> bool:
        daemon.put("state/joints", good)
        return bool(_get(url + "api/state")["joints"].get("r_elbow") == 0.5)

    _until(shown, "the joint in the state")
    for bad in (b"not json", b"[1, 2]", encode({"joints": {"r_elbow": {"position": "x"}}})):
        daemon.put("state/joints", bad)
    time.sleep(0.5)
    state = _get(url + "api/state")
    assert state["joints"].get("r_elbow") in (0.5, None)  # the last good value, or none at all
    assert state["arms"]["r"], "the arm is still drawn"


def test_scores_stop_at_the_fatigue_limit(served: tuple[FakeDaemon, str]) -> None:
    daemon, url = served
    for h in (1, 2):
        assert _post(url + "api/score", {"trial": 1, "h": h, "score": 4})["ok"]
    refused = _post(url + "api/score", {"trial": 1, "h": 3, "score": 4})
    assert not refused["ok"] and "fatigue limit of 2" in refused["error"]
    assert [s["h"] for s in daemon.scores] == [1, 2]  # the third never reached the daemon
    assert _get(url + "api/state")["scores_sent"] == 2


def test_bad_score_requests_are_refused_before_the_daemon(served: tuple[FakeDaemon, str]) -> None:
    daemon, url = served
    for body in ({"trial": 1, "h": 1}, {"trial": "1", "h": 1, "score": 3},
                 {"trial": 1, "h": 1, "score": True}):  # fmt: skip
        answer = _post(url + "api/score", body)
        assert not answer["ok"] and "expected integers" in answer["error"]
    assert daemon.scores == []


def test_the_daemon_s_diagnostics_reach_the_page_bounded_and_as_text(
    served: tuple[FakeDaemon, str],
) -> None:
    daemon, url = served
    found = [
        {"code": "slow_link", "level": "warning", "message": "bus dxl: a round trip takes 16 ms"},
        {"code": "x", "level": "error"},  # no message: not shown
        "not a diagnostic",
    ]

    def shown() -> Any:
        daemon.put("state/health", encode({"state": "running", "diagnostics": found}))
        return _get(url + "api/state")["diagnostics"]

    got = _until(shown, "the diagnostics in the state")
    assert got == [found[0]]
    daemon.put("state/health", encode({"state": "running", "diagnostics": "nonsense"}))
    _until(lambda: _get(url + "api/state")["diagnostics"] == [], "no diagnostics")
