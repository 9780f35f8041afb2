"""``hubot web``: the robot's page in a browser, against a real ``hubotd run --sim``.

A real daemon (config/sim.toml with two candidates a trial, so that a real-time trial takes
seconds), a real ``hubot web --listen 127.0.0.1:0`` process, and Debian's headless Chromium driven
by Selenium (the ``chromium`` fixture of conftest.py; the tests marked ``browser`` skip, with the
reason, without it). The page's elements are found by their ``data-testid`` (docs/web.md). A Zenoh
client session of the test's own watches what the daemon does (``state/mode``, ``state/health``,
``trial/events``, ``knowledge/stats``), and the knowledge database is read back, read-only, for
the scores the page sent. With the secure profile of docs/remote.md (usrpwd and the ACL, the
daemon made as in test_zenoh_security.py), an evaluator's page has no controls, and an e-stop
forged from it is dropped by the daemon's ACL. The tests without a browser speak HTTP and the
websocket handshake directly: a GET changes nothing, a cross-site or non-JSON request is refused,
and a listen address beyond loopback needs TLS and credentials.

The tests poll with generous deadlines and assert what happened, never how fast.
"""

from __future__ import annotations

import base64
import hashlib
import http.client
import json
import os
import queue
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar
from urllib.parse import quote, urlsplit

import pytest
import zenoh
from support import Daemon, free_endpoint, free_port, start_daemon, stop

# The secure daemon of test_zenoh_security.py: its certificate helpers, its copy of the shipped
# remote profile (only paths and endpoints changed), its users' passwords and credentials.
from test_zenoh_security import PASSWORDS, _ca, _leaf, _remote_config, _usrpwd

from hubotd.config import CONFIG_DIR
from hubotd.knowledge.store import KnowledgeStore

# Zenoh sessions here are built by hubotd.api.session.loopback_config (support.Daemon.session):
# multicast and gossip scouting off, 127.0.0.1 endpoints only (the network rule). The web
# servers listen on 127.0.0.1 only; the two refused listen addresses below are refused before
# anything listens.

BIN = Path(sys.executable).parent
HUBOT = str(BIN / "hubot")
REPO = Path(__file__).resolve().parents[1]
#: Where the trial's screenshot goes: a test's own directory, unless HUBOT_WEB_SCREENSHOT names a
#: file (``HUBOT_WEB_SCREENSHOT=docs/web-trial.png pytest tests/test_web.py -k trial`` renews the
#: committed one; a plain test run never writes into the repository).
SCREENSHOT_ENV = "HUBOT_WEB_SCREENSHOT"
ROBOT = "web1"
SECURE_ROBOT = "websec1"
TARGET = (0.36, -0.25, 1.0)  # inside the workspace, where the sim's person would hold a hand
JOINT_TEXT = re.compile(r"-?\d+\.\d{3}")  # a joint's position on the page: rad, 3 decimals
CANDIDATE_TEXT = re.compile(r"candidate (\d+) of (\d+)")

# Every test may wait on a real-time trial (two displays of the arm) beside a busy CPU.
pytestmark = pytest.mark.timeout(300)

T = TypeVar("T")


def wait_for(
    check: Callable[[], T | None], timeout: float, what: str, context: Callable[[], str] = str
) -> T:
    """``check()``'s first truthy value within ``timeout`` s, polled; else fail naming ``what``.

    A page element that is missing or replaced while it is read counts as not yet."""
    from selenium.common.exceptions import NoSuchElementException, StaleElementReferenceException

    deadline = time.monotonic() + timeout
    while True:
        try:
            value = check()
            if value:
                return value
        except (NoSuchElementException, StaleElementReferenceException):
            pass
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {timeout:.0f} s\n{context()}")
        time.sleep(0.1)


# ---------------------------------------------------------------------------- the daemon


def _two_candidate_config(d: Path, base: Path) -> Path:
    """``base`` with two candidates a trial, so that a real-time trial is short."""
    path = d / "robot.toml"
    path.write_text(base.read_text() + "\n[learning.iga]\nmax_human_evaluations = 2\n")
    return path


class Observer:
    """The test's own Zenoh client of one daemon: its lifecycle states and trial events as they
    come, and one-shot queries."""

    def __init__(self, daemon: Daemon) -> None:
        self.prefix = f"hubot/{daemon.robot_id}"
        self.session = daemon.session()
        self.cond = threading.Condition()
        self.states: list[tuple[float, str, str]] = []  # (monotonic, mode, lifecycle state)
        self.events: list[tuple[float, dict[str, Any]]] = []
        self.subs = [
            self.session.declare_subscriber(f"{self.prefix}/state/mode", self._on_state),
            self.session.declare_subscriber(f"{self.prefix}/state/health", self._on_state),
            self.session.declare_subscriber(f"{self.prefix}/trial/events", self._on_event),
        ]

    def _on_state(self, sample: zenoh.Sample) -> None:
        obj = json.loads(sample.payload.to_bytes())
        with self.cond:
            self.states.append((time.monotonic(), str(obj["mode"]), str(obj["state"])))
            self.cond.notify_all()

    def _on_event(self, sample: zenoh.Sample) -> None:
        obj = json.loads(sample.payload.to_bytes())
        with self.cond:
            self.events.append((time.monotonic(), obj))
            self.cond.notify_all()

    def ask(self, key: str, payload: dict[str, Any] | None = None) -> dict[str, Any] | None:
        """The daemon's answer (ok or error) to one query, or None when nothing replies."""
        data = json.dumps(payload or {}).encode()
        for reply in self.session.get(f"{self.prefix}/{key}", payload=data, timeout=10.0):
            answer = reply.ok if reply.ok is not None else reply.err
            return dict(json.loads(answer.payload.to_bytes()))
        return None

    def ok(self, key: str, payload: dict[str, Any] | None = None) -> dict[str, Any]:
        answer = self.ask(key, payload)
        assert answer is not None and answer.get("ok") is True, (key, payload, answer)
        return answer

    def stats(self) -> dict[str, Any]:
        return self.ok("knowledge/stats")

    def state_since(self, since: float, timeout: float = 15.0) -> tuple[str, str]:
        """(mode, state) of the first state sample received after ``since`` (monotonic)."""
        with self.cond:
            ok = self.cond.wait_for(lambda: any(t > since for t, _, _ in self.states), timeout)
            assert ok, f"no state/mode or state/health within {timeout} s"
            return next((m, s) for t, m, s in self.states if t > since)

    def now(self) -> tuple[str, str]:
        return self.state_since(time.monotonic())

    def wait_state(self, state: str, since: float, timeout: float = 20.0) -> None:
        with self.cond:
            ok = self.cond.wait_for(
                lambda: any(t > since and s == state for t, _, s in self.states), timeout
            )
        assert ok, f"the daemon never reported {state!r}: {self.states_since(since)}"

    def wait_mode(self, mode: str, since: float, timeout: float = 20.0) -> None:
        with self.cond:
            ok = self.cond.wait_for(
                lambda: any(t > since and m == mode for t, m, _ in self.states), timeout
            )
        assert ok, f"the daemon never reported mode {mode!r}"

    def states_since(self, since: float) -> list[str]:
        with self.cond:
            return [s for t, _, s in self.states if t > since]

    def events_since(self, since: float) -> list[dict[str, Any]]:
        with self.cond:
            return [e for t, e in self.events if t > since]

    def wait_event(
        self, match: Callable[[dict[str, Any]], bool], since: float, timeout: float, what: str
    ) -> dict[str, Any]:
        with self.cond:
            ok = self.cond.wait_for(
                lambda: any(t > since and match(e) for t, e in self.events), timeout
            )
            assert ok, f"{what}: no such trial event within {timeout} s: {self.events[-8:]}"
            return next(e for t, e in self.events if t > since and match(e))

    def settle(self) -> None:
        """Leave the daemon as every test starts it: running, in manual mode, with no trial (a
        candidate left waiting by a failed test is scored 0, which ends its trial)."""
        if self.now()[1] == "estopped":
            self.ok("cmd/reset")
        deadline = time.monotonic() + 120
        while (stats := self.stats())["current_trial"] is not None:
            assert time.monotonic() < deadline, f"a trial does not end: {stats}"
            if stats["awaiting"]:
                trial, h = stats["awaiting"]
                self.ask("eval", {"trial": trial, "h": h, "score": 0})
            time.sleep(0.5)
        t = time.monotonic()
        self.ok("cmd/mode", {"mode": "manual"})
        self.wait_mode("manual", t)
        assert self.now()[1] == "running"

    def close(self) -> None:
        for sub in self.subs:
            sub.undeclare()
        self.session.close()


# ---------------------------------------------------------------------------- hubot web


@dataclass
class Web:
    proc: subprocess.Popen[str]
    url: str
    line: str  # the line it printed once serving
    stderr: Path
    stdout: list[str] = field(default_factory=list)

    @property
    def port(self) -> int:
        return int(urlsplit(self.url).port or 0)

    @property
    def origin(self) -> str:
        return self.url.rstrip("/")


def start_web(d: Path, args: list[str]) -> Web:
    """``hubot ARGS`` (a ``web`` command line), once it has printed the line with its URL."""
    n = len(list(d.glob("web-*.err")))
    err = d / f"web-{n}.err"
    with err.open("w") as err_file:
        proc = subprocess.Popen(
            [HUBOT, *args], stdout=subprocess.PIPE, stderr=err_file, text=True, bufsize=1
        )
    lines: queue.Queue[str | None] = queue.Queue()
    stdout: list[str] = []

    def drain() -> None:  # keep reading, so the server never blocks on a full pipe
        assert proc.stdout is not None
        for line in proc.stdout:
            stdout.append(line)
            lines.put(line)
        lines.put(None)

    threading.Thread(target=drain, daemon=True).start()
    deadline = time.monotonic() + 60
    while True:
        try:
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
        except queue.Empty:
            proc.kill()
            raise AssertionError(f"hubot web printed no URL within 60 s: {stdout}") from None
        if line is None:
            proc.wait(10)
            raise AssertionError(
                f"hubot web exited {proc.returncode} before serving:\n{''.join(stdout)}"
                f"{err.read_text()}"
            )
        url = next((tok for tok in line.split() if tok.startswith("http")), None)
        if url:
            return Web(proc, url, line.strip(), err, stdout)


def web_args(daemon: Daemon, *more: str, config: Path | None = None) -> list[str]:
    args = ["--connect", daemon.endpoint, "--robot-id", daemon.robot_id]
    if config is not None:
        args += ["--config", str(config)]
    return [*args, "web", "--listen", "127.0.0.1:0", *more]


# ---------------------------------------------------------------------------- HTTP, directly


@dataclass
class Answer:
    status: int
    headers: dict[str, str]
    body: bytes

    def json(self) -> dict[str, Any]:
        return dict(json.loads(self.body))


def request(
    web: Web,
    method: str,
    path: str,
    body: bytes | None = None,
    headers: dict[str, str] | None = None,
) -> Answer:
    conn = http.client.HTTPConnection("127.0.0.1", web.port, timeout=20)
    try:
        conn.request(method, path, body=body, headers=headers or {})
        resp = conn.getresponse()
        return Answer(resp.status, {k.lower(): v for k, v in resp.getheaders()}, resp.read())
    finally:
        conn.close()


def post_json(web: Web, path: str, obj: dict[str, Any], origin: str | None = "own") -> Answer:
    headers = {"Content-Type": "application/json"}
    if origin is not None:
        headers["Origin"] = web.origin if origin == "own" else origin
    return request(web, "POST", path, json.dumps(obj).encode(), headers)


def websocket_handshake(web: Web, origin: str) -> int | None:
    """The status of a websocket opening handshake on /ws (101: accepted, with the right
    Sec-WebSocket-Accept), or None when the server closed it without an answer."""
    key = base64.b64encode(os.urandom(16)).decode()
    conn = http.client.HTTPConnection("127.0.0.1", web.port, timeout=20)
    try:
        conn.request("GET", "/ws", headers={
            "Upgrade": "websocket", "Connection": "Upgrade", "Sec-WebSocket-Key": key,
            "Sec-WebSocket-Version": "13", "Origin": origin,
        })  # fmt: skip
        try:
            resp = conn.getresponse()
        except (http.client.RemoteDisconnected, ConnectionResetError):
            return None
        if resp.status == 101:
            magic = b"258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
            accept = base64.b64encode(hashlib.sha1(key.encode() + magic).digest()).decode()
            assert resp.getheader("Sec-WebSocket-Accept") == accept
        return int(resp.status)
    finally:
        conn.close()


# ---------------------------------------------------------------------------- the page


def by_id(driver: Any, testid: str) -> Any:
    from selenium.webdriver.common.by import By

    return driver.find_element(By.CSS_SELECTOR, f'[data-testid="{testid}"]')


def all_by_id(driver: Any, testid: str) -> list[Any]:
    from selenium.webdriver.common.by import By

    return list(driver.find_elements(By.CSS_SELECTOR, f'[data-testid="{testid}"]'))


def text(driver: Any, testid: str) -> str:
    return str(by_id(driver, testid).text).strip()


def page_text(driver: Any) -> Callable[[], str]:
    """What the page says, for a failure's message."""

    def show() -> str:
        try:
            from selenium.webdriver.common.by import By

            return "page:\n" + str(driver.find_element(By.TAG_NAME, "body").text)
        except Exception as exc:
            return f"(the page could not be read: {exc})"

    return show


def open_page(driver: Any, web: Web, role: str = "operator", rater: str | None = "tester") -> None:
    """The page, as ``rater`` (``?rater=``; None: as whoever the browser remembers, if anyone),
    once it shows its ``role``: a score key needs a rater's name."""
    driver.get(web.url if rater is None else f"{web.url}?rater={quote(rater)}")
    wait_for(lambda: text(driver, "role") == role, 30, f"the page's role {role}", page_text(driver))
    if rater is not None:
        wait_for(lambda: text(driver, "rater") == rater, 30, f"rater {rater}", page_text(driver))


def press(driver: Any, key: str) -> None:
    """A key pressed on the page as a person would, with no input field focused."""
    from selenium.webdriver.common.action_chains import ActionChains

    driver.execute_script("if (document.activeElement) document.activeElement.blur();")
    ActionChains(driver).send_keys(key).perform()


def type_target(driver: Any, xyz: tuple[float, float, float]) -> None:
    for axis, value in zip("xyz", xyz, strict=True):
        box = by_id(driver, f"target-{axis}")
        box.clear()
        box.send_keys(str(value))


def awaiting(driver: Any, h: int) -> bool:
    """The page awaits a score for round ``h``."""
    found = CANDIDATE_TEXT.search(text(driver, "candidate"))
    return "awaiting" in text(driver, "trial-status") and found is not None and found[1] == str(h)


FETCH = """
const [path, body, done] = arguments;
fetch(path, {method: 'POST', headers: {'Content-Type': 'application/json'},
             body: JSON.stringify(body)})
  .then(async r => done({status: r.status, body: await r.text()}))
  .catch(e => done({status: 0, body: String(e)}));
"""


def fetch_from_page(driver: Any, path: str, body: dict[str, Any]) -> tuple[int, dict[str, Any]]:
    """A POST sent by the page's own origin, as a script in it (or a person's console) would."""
    driver.set_script_timeout(30)
    got = driver.execute_async_script(FETCH, path, body)
    return int(got["status"]), dict(json.loads(got["body"]))


def save_page(driver: Any, path: Path) -> None:
    """A PNG of the whole page, from its top (not only the part scrolled into view)."""
    driver.execute_script("window.scrollTo(0, 0);")
    size = driver.execute_cdp_cmd("Page.getLayoutMetrics", {})["cssContentSize"]
    width = max(size["width"], driver.execute_script("return window.innerWidth;"))
    clip = {"x": 0, "y": 0, "width": width, "height": size["height"], "scale": 1}
    shot = driver.execute_cdp_cmd(
        "Page.captureScreenshot", {"format": "png", "captureBeyondViewport": True, "clip": clip}
    )
    path.parent.mkdir(exist_ok=True)
    path.write_bytes(base64.b64decode(shot["data"]))


def scores_of(daemon: Daemon, trial: int) -> list[int]:
    """The trial's scores in the knowledge database, read-only beside the running daemon."""
    store = KnowledgeStore(daemon.db, readonly=True)
    try:
        return [e.score for e in store.evaluations(trial)]
    finally:
        store.close()


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    d = tmp_path_factory.mktemp("web-daemon")
    config = _two_candidate_config(d, CONFIG_DIR / "sim.toml")
    daemon = start_daemon(d, robot_id=ROBOT, config=config)
    try:
        yield daemon
    finally:
        stop(daemon.proc)


@pytest.fixture(scope="module")
def observer(daemon: Daemon) -> Iterator[Observer]:
    obs = Observer(daemon)
    try:
        yield obs
    finally:
        obs.close()


@pytest.fixture(scope="module")
def web(daemon: Daemon, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Web]:
    server = start_web(tmp_path_factory.mktemp("web"), web_args(daemon))
    try:
        yield server
    finally:
        stop(server.proc)


@pytest.fixture
def idle(observer: Observer) -> Observer:
    """The daemon running, in manual mode, with no trial."""
    observer.settle()
    return observer


@dataclass
class Secure:
    daemon: Daemon
    observer: Observer
    dir: Path

    def credentials(self, user: str) -> Path:
        """A ``hubot --config`` JSON5 file with ``user``'s password (docs/remote.md)."""
        path = self.dir / f"{user}.json5"
        auth = {"usrpwd": {"user": user, "password": PASSWORDS[user]}}
        path.write_text(json.dumps({"transport": {"auth": auth}}, indent=2))
        path.chmod(0o600)
        return path


@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Secure]:
    """A daemon with config/hubot-remote.toml (usrpwd, mutual TLS, the ACL), as in
    test_zenoh_security.py; the clients here use tcp on 127.0.0.1 with a password."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not on PATH: the secure daemon's certificates are made with it")
    d = tmp_path_factory.mktemp("web-secure")
    certs = d / "certs"
    certs.mkdir()
    _ca(certs, "ca")
    _leaf(certs, "server", "hubot-websec", "ca", san="IP:127.0.0.1")
    tcp, tls = free_endpoint(), f"tls/127.0.0.1:{free_port()}"
    remote = _remote_config(d, certs, tcp, tls)
    config = _two_candidate_config(d, remote)
    daemon = start_daemon(
        d, robot_id=SECURE_ROBOT, config=config, listen=[tcp, tls], zenoh_json5=_usrpwd("operator")
    )
    try:
        obs = Observer(daemon)
        try:
            yield Secure(daemon, obs, d)
        finally:
            obs.close()
    finally:
        stop(daemon.proc)


# ---------------------------------------------------------------------------- the browser tests


@pytest.mark.browser
def test_the_page_shows_the_arm_moving(chromium: Any, web: Web, idle: Observer) -> None:
    open_page(chromium, web)
    now = wait_for(
        lambda: JOINT_TEXT.fullmatch(text(chromium, "joint-r_elbow")),
        30,
        "joint-r_elbow as rad with 3 decimals",
        page_text(chromium),
    )
    goal = 1.2 if float(now[0]) < 0.6 else 0.3  # r_elbow's limits are [0, 2.4] rad
    idle.ok("cmd/joints", {"goals": {"r_elbow": goal}})
    wait_for(
        lambda: abs(float(text(chromium, "joint-r_elbow")) - goal) < 0.05,
        60,
        f"the page's r_elbow near its goal {goal}",
        page_text(chromium),
    )
    assert JOINT_TEXT.fullmatch(text(chromium, "joint-r_elbow"))


@pytest.mark.browser
def test_a_trial_started_from_the_page_is_scored_with_keys(
    chromium: Any, web: Web, daemon: Daemon, idle: Observer, tmp_path: Path
) -> None:
    open_page(chromium, web)
    count = int(wait_for(lambda: text(chromium, "score-count"), 30, "score-count"))
    before = idle.stats()
    t = time.monotonic()
    type_target(chromium, TARGET)
    by_id(chromium, "start-trial").click()
    started = idle.wait_event(lambda e: e["event"] == "started", t, 60, "the page's trial")
    trial = int(started["trial"])
    assert started["target"] == pytest.approx(list(TARGET), abs=1e-6)

    wait_for(lambda: awaiting(chromium, 1), 120, "awaiting round 1", page_text(chromium))
    found = CANDIDATE_TEXT.search(text(chromium, "candidate"))
    assert found is not None and found[2] == "2", text(chromium, "candidate")  # H = 2
    shot = Path(os.environ.get(SCREENSHOT_ENV) or tmp_path / "web-trial.png")
    save_page(chromium, shot)
    assert shot.stat().st_size > 10_000  # a real picture of the page, not an empty file
    press(chromium, "3")
    idle.wait_event(
        lambda e: e["event"] == "scored" and e["trial"] == trial and e["h"] == 1, t, 30, "score 1"
    )
    wait_for(lambda: awaiting(chromium, 2), 120, "awaiting round 2", page_text(chromium))
    press(chromium, "4")
    finished = idle.wait_event(
        lambda e: e["event"] == "finished" and e["trial"] == trial, t, 60, "the trial's end"
    )
    assert finished["best_score"] == 3
    wait_for(
        lambda: "finished" in text(chromium, "trial-status"), 30, "finished", page_text(chromium)
    )
    assert int(text(chromium, "score-count")) == count + 2
    assert [
        (e["h"], e["score"]) for e in idle.events_since(t) if e["event"] == "scored"
    ] == [(1, 3), (2, 4)]  # fmt: skip
    assert scores_of(daemon, trial) == [3, 4]  # committed to the knowledge database
    assert idle.stats()["evaluations"] == before["evaluations"] + 2


@pytest.mark.browser
def test_a_target_outside_the_workspace_is_refused(chromium: Any, web: Web, idle: Observer) -> None:
    open_page(chromium, web)
    before = idle.stats()
    t = time.monotonic()
    type_target(chromium, (5.0, 5.0, 5.0))
    by_id(chromium, "start-trial").click()
    wait_for(
        lambda: "outside the workspace" in text(chromium, "message"),
        30,
        "the refusal on the page",
        page_text(chromium),
    )
    after = idle.stats()
    assert after["trials"] == before["trials"] and after["current_trial"] is None
    assert not [e for e in idle.events_since(t) if e.get("event") == "started"]
    assert "awaiting" not in text(chromium, "trial-status")


@pytest.mark.browser
def test_the_estop_button_reset_and_the_space_key(chromium: Any, web: Web, idle: Observer) -> None:
    open_page(chromium, web)
    t = time.monotonic()
    by_id(chromium, "estop").click()
    idle.wait_state("estopped", t)
    t = time.monotonic()
    by_id(chromium, "reset").click()
    idle.wait_state("running", t)
    t = time.monotonic()
    press(chromium, " ")
    idle.wait_state("estopped", t)
    t = time.monotonic()
    by_id(chromium, "reset").click()
    idle.wait_state("running", t)
    assert idle.now()[1] == "running"


@pytest.mark.browser
def test_the_mode_is_set_from_the_page(chromium: Any, web: Web, idle: Observer) -> None:
    from selenium.webdriver.support.ui import Select

    open_page(chromium, web)
    select = Select(by_id(chromium, "mode-select"))
    assert {o.get_attribute("value") for o in select.options} >= {
        "manual", "search", "interaction", "imitation", "handover"
    }  # fmt: skip
    t = time.monotonic()
    select.select_by_value("search")
    by_id(chromium, "mode-apply").click()
    idle.wait_mode("search", t)
    t = time.monotonic()
    Select(by_id(chromium, "mode-select")).select_by_value("manual")
    by_id(chromium, "mode-apply").click()
    idle.wait_mode("manual", t)


@pytest.mark.browser
def test_a_skipped_candidate_gets_no_score_and_the_fatigue_limit_stops_scoring(
    chromium: Any, daemon: Daemon, idle: Observer, tmp_path: Path
) -> None:
    """``s`` sends nothing (the candidate still awaits its score at the daemon); after
    ``--fatigue-limit 1`` scores the score buttons are disabled and the page says why."""
    tired = start_web(tmp_path, web_args(daemon, "--fatigue-limit", "1"))
    try:
        open_page(chromium, tired)
        wait_for(lambda: text(chromium, "score-count") == "0", 30, "score-count 0")
        t = time.monotonic()
        type_target(chromium, TARGET)
        by_id(chromium, "start-trial").click()
        trial = int(idle.wait_event(lambda e: e["event"] == "started", t, 60, "trial")["trial"])
        wait_for(lambda: awaiting(chromium, 1), 120, "awaiting round 1", page_text(chromium))
        press(chromium, "s")
        wait_for(
            lambda: "awaiting" not in text(chromium, "trial-status"),
            30,
            "the page done with the skipped candidate",
            page_text(chromium),
        )
        assert text(chromium, "score-count") == "0"
        assert idle.stats()["awaiting"] == [trial, 1]  # the page sent no score for it
        idle.ok("eval", {"trial": trial, "h": 1, "score": 8})  # someone else scores it

        wait_for(lambda: awaiting(chromium, 2), 120, "awaiting round 2", page_text(chromium))
        press(chromium, "5")
        idle.wait_event(
            lambda e: e["event"] == "scored" and e["trial"] == trial and e["h"] == 2,
            t,
            30,
            "the page's score",
        )

        def tired_out() -> bool:
            buttons = [by_id(chromium, f"score-{n}") for n in range(10)]
            return (
                text(chromium, "score-count") == "1"
                and not any(b.is_enabled() for b in buttons)
                and "limit" in text(chromium, "trial-status")
            )

        wait_for(tired_out, 30, "the fatigue limit on the page", page_text(chromium))
        idle.wait_event(
            lambda e: e["event"] == "finished" and e["trial"] == trial, t, 60, "the trial's end"
        )
        assert not any(by_id(chromium, f"score-{n}").is_enabled() for n in range(10))
        assert scores_of(daemon, trial) == [8, 5]
    finally:
        stop(tired.proc)


@pytest.mark.browser
def test_an_evaluator_page_has_no_controls_and_its_forged_estop_is_refused(
    chromium: Any, secure: Secure
) -> None:
    secure.observer.settle()
    config = secure.credentials("evaluator")
    page = start_web(secure.dir, web_args(secure.daemon, config=config))
    try:
        assert served_as(page.line, SECURE_ROBOT, "evaluator"), page.line
        open_page(chromium, page, role="evaluator")
        for testid in ("controls", "estop", "reset", "start-trial", "mode-select", "mode-apply"):
            assert all_by_id(chromium, testid) == [], f"{testid} is on an evaluator's page"
        assert all(all_by_id(chromium, f"score-{n}") for n in range(10))  # evaluators score
        wait_for(  # knowledge/stats is for operators: the learning figures are not asked for
            lambda: "not available to this role" in text(chromium, "learning-status"),
            30,
            "the learning panel's refusal",
            page_text(chromium),
        )

        t = time.monotonic()
        status, answer = fetch_from_page(chromium, "/api/command", {"verb": "estop"})
        assert answer["ok"] is False and "no reply" in answer["error"], (status, answer)
        press(chromium, " ")  # Space is no e-stop on an evaluator's page
        assert secure.observer.state_since(time.monotonic() + 0.5)[1] == "running"
        assert "estopped" not in secure.observer.states_since(t)
    finally:
        stop(page.proc)


@pytest.mark.browser
def test_an_operator_page_on_the_secure_daemon_commands_it(chromium: Any, secure: Secure) -> None:
    """The counterpart: the same forged request from an operator's page is obeyed, so the
    evaluator's refusal above is the daemon's ACL, not a bad request."""
    secure.observer.settle()
    page = start_web(secure.dir, web_args(secure.daemon, config=secure.credentials("operator")))
    try:
        assert served_as(page.line, SECURE_ROBOT, "operator"), page.line
        open_page(chromium, page, role="operator")
        assert all_by_id(chromium, "controls") and all_by_id(chromium, "estop")
        t = time.monotonic()
        status, answer = fetch_from_page(chromium, "/api/command", {"verb": "estop"})
        assert status == 200 and answer["ok"] is True, (status, answer)
        secure.observer.wait_state("estopped", t)
        t = time.monotonic()
        by_id(chromium, "reset").click()
        secure.observer.wait_state("running", t)
    finally:
        stop(page.proc)


# ---------------------------------------------------------------------------- without a browser


def served_as(line: str, robot: str, role: str) -> bool:
    """``line`` is the one ``hubot web`` prints once serving: its URL on loopback, the robot
    and the role the server found (``(robot ID, role ROLE)``; the server adds the daemon's
    endpoint after a ``;``)."""
    pattern = rf"hubot web: http://127\.0\.0\.1:\d+/ \(robot {robot}, role {role}(; [^()]*)?\)"
    return re.fullmatch(pattern, line) is not None


def test_serving_it_prints_its_url_robot_and_role(web: Web) -> None:
    assert served_as(web.line, ROBOT, "operator"), web.line
    assert web.port > 0


def test_gets_change_nothing(web: Web, idle: Observer) -> None:
    before = idle.stats()
    t = time.monotonic()
    page = request(web, "GET", "/")
    assert page.status == 200 and "text/html" in page.headers.get("content-type", "")
    assert b"data-testid" in page.body
    state = request(web, "GET", "/api/state")
    assert state.status == 200, state
    assert isinstance(json.loads(state.body), dict)
    # The verbs' own URLs, as a link or an <img> on another site would fetch them:
    for path in ("/api/command?verb=estop", "/api/command", "/api/score?trial=1&h=1&score=0"):
        got = request(web, "GET", path)
        assert 400 <= got.status < 500, (path, got.status)
    assert idle.state_since(time.monotonic() + 0.5) == ("manual", "running")
    assert "estopped" not in idle.states_since(t)
    after = idle.stats()
    assert (after["trials"], after["evaluations"]) == (before["trials"], before["evaluations"])


def test_a_post_must_be_json(web: Web, idle: Observer) -> None:
    t = time.monotonic()
    body = b'{"verb": "estop"}'
    # What a form on another site can send without asking (a CORS "simple" request):
    for ctype in ("text/plain", "application/x-www-form-urlencoded", "multipart/form-data", None):
        headers = {"Content-Type": ctype} if ctype else {}
        got = request(web, "POST", "/api/command", body, headers)
        assert 400 <= got.status < 500, (ctype, got.status)
    bad = request(web, "POST", "/api/command", b"{not json", {"Content-Type": "application/json"})
    assert 400 <= bad.status < 500 and bad.json()["ok"] is False
    unknown = post_json(web, "/api/command", {"verb": "dance"})
    assert 400 <= unknown.status < 500 and unknown.json()["ok"] is False
    assert idle.state_since(time.monotonic() + 0.5)[1] == "running"
    assert "estopped" not in idle.states_since(t)


def test_a_foreign_origin_is_refused(web: Web, idle: Observer) -> None:
    t = time.monotonic()
    other_port = f"http://127.0.0.1:{web.port + 1 if web.port < 65535 else web.port - 1}"
    for origin in ("http://evil.example", other_port, "null"):
        got = post_json(web, "/api/command", {"verb": "estop"}, origin=origin)
        assert got.status == 403, (origin, got.status)
        assert websocket_handshake(web, origin) != 101, origin
    assert idle.state_since(time.monotonic() + 0.5)[1] == "running"
    assert "estopped" not in idle.states_since(t)
    # The same requests from the server's own origin, or with no Origin (curl), are served:
    assert websocket_handshake(web, web.origin) == 101
    for origin in ("own", None):
        got = post_json(web, "/api/command", {"verb": "mode", "mode": "manual"}, origin=origin)
        assert got.status == 200 and got.json()["ok"] is True, (origin, got)
    stale = post_json(web, "/api/score", {"trial": 999999, "h": 1, "score": 3})
    assert stale.status == 200 and stale.json()["ok"] is False  # the daemon's answer
    assert "stale" in stale.json()["error"]


def test_a_listen_beyond_loopback_needs_tls_and_credentials(daemon: Daemon, tmp_path: Path) -> None:
    args = ["--connect", daemon.endpoint, "--robot-id", daemon.robot_id, "web"]
    cases = [["--listen", "0.0.0.0:0"]]
    if shutil.which("openssl") is not None:  # TLS without credentials is refused too
        _ca(tmp_path, "ca")
        _leaf(tmp_path, "web", "hubot-web", "ca", san="IP:127.0.0.1")
        tls = ["--tls-cert", str(tmp_path / "web.pem"), "--tls-key", str(tmp_path / "web.key")]
        cases.append(["--listen", "0.0.0.0:0", *tls])
        no_user = tmp_path / "no-user.json5"  # a --config, but with no user and password
        no_user.write_text("{}\n")
        cases.append(["--listen", "0.0.0.0:0", *tls, "--config", str(no_user)])
    for extra in cases:
        proc = subprocess.Popen(
            [HUBOT, *args, *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
            raise AssertionError(f"{extra}: hubot web served: {out}") from None
        assert proc.returncode == 2, (extra, proc.returncode, out, err)
        assert "http" not in out, out  # it never served
        words = err.lower()
        if "--tls-cert" in extra:  # refused for want of credentials
            assert "credential" in words or "--config" in words or "password" in words, err
        else:
            assert "tls" in words, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_a_signal_stops_it_with_exit_0(daemon: Daemon, tmp_path: Path, sig: int) -> None:
    # The global options may follow `web` as well.
    args = ["web", "--listen", "127.0.0.1:0", "--connect", daemon.endpoint,
            "--robot-id", daemon.robot_id]  # fmt: skip
    server = start_web(tmp_path, args)
    try:
        assert served_as(server.line, daemon.robot_id, "operator"), server.line
        assert request(server, "GET", "/").status == 200
    finally:
        code = stop(server.proc, sig)
    assert code == 0, server.stderr.read_text()
