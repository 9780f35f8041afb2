"""``hubot web`` with raters: a panel of two scoring from two browsers, names refused, replays.

A real ``hubotd run --sim`` with ``[evaluation] panel = 2`` (config/sim.toml, two candidates a
trial, each waiting for two raters' scores), a real ``hubot web``, and Debian's headless Chromium
through Selenium, as in test_web.py (whose helpers these tests reuse). Two WebDriver sessions,
one per rater (``?rater=anna``, ``?rater=ben``), score the same candidates: the daemon takes both
scores, each page shows the other rater, the trial moves on only after both, and the knowledge
database holds both ratings with the learner's value their mean. A name the daemon would refuse
is refused by the page and by the server alike, in the daemon's words, and nothing is sent. A
replay (``r``) draws the candidate's measured path at its real speed and asks nothing of the
daemon: its arm goals stand still and no score or command leaves the page.

A daemon in pairwise mode (``[evaluation] mode = "pairwise"``, five candidates a trial) is
answered from the page with choices: its first candidate is only shown, with no answer button
enabled; a digit is refused with the mode named and nothing sent, as are malformed choices
forged to ``POST /api/choice``; ``a``, ``=`` and ``b`` (keys and buttons) are stored as the
rater's choices against the candidate before; both candidates of a comparison replay. On the
score-mode daemon a choice key is refused the same way.

The tests poll with generous deadlines and assert what happened, never how fast; the replay's
latency, from the key to the first frame drawn, is measured in the browser and printed.
"""

from __future__ import annotations

import json
import re
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from conftest import headless_chromium
from support import Daemon, start_daemon, stop
from test_web import (
    TARGET,
    Observer,
    Web,
    _two_candidate_config,
    awaiting,
    by_id,
    fetch_from_page,
    open_page,
    page_text,
    press,
    request,
    start_web,
    text,
    type_target,
    wait_for,
    web_args,
)

from hubotd.config import CONFIG_DIR
from hubotd.knowledge.raters import check_rater
from hubotd.knowledge.store import KnowledgeStore

# Zenoh sessions here are built by hubotd.api.session.loopback_config (support.Daemon.session):
# multicast and gossip scouting off, 127.0.0.1 endpoints only (the network rule). The web
# servers listen on 127.0.0.1 only.

PANEL_ROBOT = "webpanel1"
ARM = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")  # the handover arm

# Every test waits on real-time trials, two browsers beside a busy CPU.
pytestmark = pytest.mark.timeout(400)


def _pairwise_config(d: Path) -> Path:
    """config/sim.toml (five candidates a trial) in pairwise mode: candidates 2-5 each await a
    choice against the one before."""
    path = d / "pairwise.toml"
    path.write_text((CONFIG_DIR / "sim.toml").read_text() + '\n[evaluation]\nmode = "pairwise"\n')
    return path


def _panel_config(d: Path) -> Path:
    """config/sim.toml, two candidates a trial, each awaiting the scores of two raters."""
    path = _two_candidate_config(d, CONFIG_DIR / "sim.toml")
    path.write_text(path.read_text() + "\n[evaluation]\npanel = 2\n")
    return path


class PanelObserver(Observer):
    """test_web's observer of a daemon whose candidates wait for two raters."""

    def __init__(self, daemon: Daemon) -> None:
        super().__init__(daemon)
        self.settlers = 0

    def settle(self) -> None:
        """As Observer.settle, with each score from another rater: one rater scores a
        candidate once, and a panel's candidate waits for all of them."""
        if self.now()[1] == "estopped":
            self.ok("cmd/reset")
        deadline = time.monotonic() + 120
        while (stats := self.stats())["current_trial"] is not None:
            assert time.monotonic() < deadline, f"a trial does not end: {stats}"
            if stats["awaiting"]:
                trial, h = stats["awaiting"]
                self.settlers += 1
                score = {"trial": trial, "h": h, "score": 0, "rater": f"settle-{self.settlers}"}
                self.ask("eval", score)
            time.sleep(0.5)
        t = time.monotonic()
        self.ok("cmd/mode", {"mode": "manual"})
        self.wait_mode("manual", t)
        assert self.now()[1] == "running"

    def scored(self, trial: int, h: int, since: float) -> list[dict[str, Any]]:
        return [
            e
            for e in self.events_since(since)
            if e["event"] == "scored" and (e["trial"], e["h"]) == (trial, h)
        ]


class ArmGoals:
    """The handover arm's goals as ``state/joints`` publishes them: what the daemon was told to
    move to (a command reaching it would change them)."""

    def __init__(self, daemon: Daemon) -> None:
        self.session = daemon.session()
        self.lock = threading.Lock()
        self.samples: list[tuple[float, dict[str, Any]]] = []
        key = f"hubot/{daemon.robot_id}/state/joints"
        self.sub = self.session.declare_subscriber(key, self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        joints = json.loads(sample.payload.to_bytes())["joints"]
        goals = {n: joints[n].get("goal") for n in ARM if n in joints}
        with self.lock:
            self.samples.append((time.monotonic(), goals))

    def since(self, t: float) -> list[dict[str, Any]]:
        with self.lock:
            return [g for when, g in self.samples if when > t]

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


def start_trial(driver: Any, observer: Observer) -> int:
    """A trial at TARGET started from the (operator's) page: its id."""
    t = time.monotonic()
    type_target(driver, TARGET)
    by_id(driver, "start-trial").click()
    return int(observer.wait_event(lambda e: e["event"] == "started", t, 60, "trial")["trial"])


def posted(driver: Any, path: str) -> int:
    """How many requests this page made to ``path`` (its Resource Timing entries)."""
    return int(
        driver.execute_script(
            "return performance.getEntriesByType('resource')"
            ".filter((e) => new URL(e.name).pathname === arguments[0]).length;",
            path,
        )
    )


#: Names the page must take or refuse exactly as hubotd.knowledge.raters.check_rater does.
NAMES = ["anna", "  ben  ", "", "   ", "a" * 64, "a" * 65, " " + "b" * 64 + " ", "ann\x07a",
         "x\x1f", "\x1fx", "it's", 'say "hi"', "tab\tin", "é" * 64, "😀" * 64, "😀" * 65,
         "\u200bzw", "a\u00a0b", "a\u2028b", "\ufeffa", "a\x85", "back\\slash\x01", "日本",
         "*", " * ", "a*"]  # fmt: skip


def refusal(name: str) -> str:
    """The daemon's words for a rater name it refuses."""
    with pytest.raises(ValueError) as info:
        check_rater(name)
    return str(info.value)


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def daemon(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Daemon]:
    d = tmp_path_factory.mktemp("web-panel-daemon")
    daemon = start_daemon(d, robot_id=PANEL_ROBOT, config=_panel_config(d))
    try:
        yield daemon
    finally:
        stop(daemon.proc)


@pytest.fixture(scope="module")
def observer(daemon: Daemon) -> Iterator[PanelObserver]:
    obs = PanelObserver(daemon)
    try:
        yield obs
    finally:
        obs.close()


@pytest.fixture(scope="module")
def web(daemon: Daemon, tmp_path_factory: pytest.TempPathFactory) -> Iterator[Web]:
    server = start_web(tmp_path_factory.mktemp("web-panel"), web_args(daemon))
    try:
        yield server
    finally:
        stop(server.proc)


@pytest.fixture
def idle(observer: PanelObserver) -> PanelObserver:
    """The daemon running, in manual mode, with no trial."""
    observer.settle()
    return observer


# ---------------------------------------------------------------------------- the tests


@pytest.mark.browser
def test_two_raters_score_each_candidate_and_the_trial_waits_for_both(
    chromium: Any, tmp_path: Path
) -> None:
    """anna and ben, each in their own browser, score both candidates of a trial: each page
    shows the other's score, the trial moves on only once both are in, the learner gets their
    mean, and the database keeps both ratings under their names."""
    daemon = start_daemon(tmp_path, robot_id="webpanel2", config=_panel_config(tmp_path))
    obs = PanelObserver(daemon)
    web = start_web(tmp_path, web_args(daemon))
    trial = 0
    try:
        with headless_chromium() as second:  # a second person: its own localStorage
            anna, ben = chromium, second
            open_page(anna, web, rater="anna")
            open_page(ben, web, rater="ben")
            trial = start_trial(anna, obs)
            t = time.monotonic()
            for h, (a, b) in ((1, (3, 6)), (2, (2, 4))):
                for page, who in ((anna, "anna"), (ben, "ben")):
                    wait_for(lambda p=page, h=h: awaiting(p, h), 120, f"{who}: round {h}")
                press(anna, str(a))
                rated = obs.wait_event(
                    lambda e, h=h: e["event"] == "rated" and (e["trial"], e["h"]) == (trial, h),
                    t, 30, f"anna's score of candidate {h}",
                )  # fmt: skip
                assert (rated["rater"], rated["raters"], rated["panel"]) == ("anna", ["anna"], 2)
                wait_for(
                    lambda: text(anna, "trial-status")
                    == "your score is in; waiting for 1 more rater",
                    30, "anna's page: her score is in", page_text(anna),
                )  # fmt: skip
                wait_for(
                    lambda: text(ben, "trial-status")
                    == "awaiting your score: scored by anna; waiting for 1 more rater",
                    30, "ben's page: anna has scored", page_text(ben),
                )  # fmt: skip
                # One rater is not the panel: the candidate still waits, nothing was learned.
                assert obs.scored(trial, h, t) == []
                assert obs.stats()["awaiting"] == [trial, h]
                press(ben, str(b))
                scored = obs.wait_event(
                    lambda e, h=h: e["event"] == "scored" and (e["trial"], e["h"]) == (trial, h),
                    t, 30, f"the panel's score of candidate {h}",
                )  # fmt: skip
                assert scored["score"] == pytest.approx((a + b) / 2)
                assert sorted(scored["raters"]) == ["anna", "ben"]
            finished = obs.wait_event(
                lambda e: e["event"] == "finished" and e["trial"] == trial, t, 60, "the end"
            )
            assert finished["best_score"] == pytest.approx(3.0)  # min(4.5, 3.0)
            for page in (anna, ben):
                wait_for(
                    lambda p=page: "finished" in text(p, "trial-status"),
                    30, "finished", page_text(page),
                )  # fmt: skip
                assert by_id(page, "score-count").text == "2"  # each page sent its own two
            if "raters" in obs.stats():
                for page in (anna, ben):
                    wait_for(
                        lambda p=page: {"anna", "ben"}
                        <= {r.split()[0] for r in text(p, "raters").splitlines()[1:]},
                        30, "both raters in the learning panel", page_text(page),
                    )  # fmt: skip
                    # Both raters scored both candidates (3 and 6, 2 and 4): α rests on two.
                    assert re.fullmatch(r"α = -?\d\.\d\d over 2 candidates", text(page, "alpha"))
            else:  # a daemon without the rater figures yet: the panel says so
                wait_for(
                    lambda: "not given by this daemon" in text(anna, "learning-status"),
                    30, "the learning panel's note", page_text(anna),
                )  # fmt: skip
    finally:
        stop(web.proc)
        obs.close()
        stop(daemon.proc)
    with KnowledgeStore(daemon.db, readonly=True) as store:
        ratings = [(r.h, r.rater, r.score) for r in store.ratings(trial)]
        values = [(e.h, e.value, e.score) for e in store.evaluations(trial)]
    assert sorted(ratings) == [(1, "anna", 3), (1, "ben", 6), (2, "anna", 2), (2, "ben", 4)]
    assert values == [(1, 4.5, 4), (2, 3.0, 3)]  # the mean; its nearest (even) integer


@pytest.mark.browser
def test_a_bad_rater_name_is_refused_and_nothing_is_sent(
    chromium: Any, web: Web, idle: PanelObserver
) -> None:
    """No score before a name; a name of 65 characters, or with a control character typed in
    through a script, is refused by the page in the daemon's words, and a forged request with
    one by the server, before the daemon. Then a good name scores, and a reload keeps it."""
    open_page(chromium, web, rater=None)
    chromium.execute_script("localStorage.clear();")  # nobody remembered from another test
    open_page(chromium, web, rater=None)
    assert text(chromium, "rater") == "nobody yet"
    # The page's rule is the daemon's, word for word: Python's whitespace and code points, its
    # printable characters and repr(), the reserved "*".
    got = chromium.execute_script("return arguments[0].map((n) => checkRater(n));", NAMES)
    for name, page in zip(NAMES, got, strict=True):
        try:
            assert page == {"name": check_rater(name)}, name
        except ValueError as exc:
            assert page == {"error": str(exc)}, name
    before = idle.stats()
    t = time.monotonic()
    trial = start_trial(chromium, idle)
    wait_for(lambda: awaiting(chromium, 1), 120, "awaiting round 1", page_text(chromium))

    press(chromium, "3")
    wait_for(
        lambda: text(chromium, "message") == "enter your name first",
        30, "no score without a name", page_text(chromium),
    )  # fmt: skip
    long = "a" * 65
    by_id(chromium, "rater-name").clear()
    by_id(chromium, "rater-name").send_keys(long)
    by_id(chromium, "rater-set").click()
    assert text(chromium, "message") == f"name refused: {refusal(long)}"
    assert refusal(long) == "rater name of 65 characters: expected at most 64"
    # A control character cannot be typed on a keyboard: a script puts it in the field.
    bell = "ann\x07a"
    chromium.execute_script(
        "document.querySelector('[data-testid=\"rater-name\"]').value = arguments[0];", bell
    )
    by_id(chromium, "rater-set").click()
    assert text(chromium, "message") == f"name refused: {refusal(bell)}"
    assert "U+0007" in refusal(bell)
    assert text(chromium, "rater") == "nobody yet"
    press(chromium, "3")
    assert text(chromium, "message") == "enter your name first"
    assert posted(chromium, "/api/score") == 0  # the page sent nothing

    # Forged from the page's own origin: the server refuses it with the same words.
    for name in (long, bell, "   "):
        body = {"trial": trial, "h": 1, "score": 3, "rater": name}
        status, answer = fetch_from_page(chromium, "/api/score", body)
        assert (status, answer) == (400, {"ok": False, "error": refusal(name)})
    assert not [e for e in idle.events_since(t) if e["event"] in ("rated", "scored")]
    after = idle.stats()
    assert after["awaiting"] == [trial, 1]  # no score reached the daemon
    assert after["evaluations"] == before["evaluations"]
    assert text(chromium, "score-count") == "0"

    by_id(chromium, "rater-name").clear()
    by_id(chromium, "rater-name").send_keys("  anna  ")
    by_id(chromium, "rater-set").click()
    assert text(chromium, "rater") == "anna"  # trimmed, as the daemon trims it
    press(chromium, "3")
    rated = idle.wait_event(lambda e: e["event"] == "rated", t, 30, "anna's score")
    assert (rated["trial"], rated["h"], rated["rater"]) == (trial, 1, "anna")
    chromium.refresh()  # the name is remembered ...
    wait_for(lambda: text(chromium, "rater") == "anna", 30, "anna after a reload")
    open_page(chromium, web, rater="ben")  # ... but ?rater= wins
    assert text(chromium, "rater") == "ben"
    # anna's score is in for this candidate; ben, on the same browser, may still give his.
    wait_for(lambda: awaiting(chromium, 1), 30, "ben's turn", page_text(chromium))


# The browser's record of the replay: when r was pressed, when and where the replayed right
# hand was drawn in the side view, and what the replay's status said.
WATCH_REPLAY = """
const seen = window.replaySeen = {pressed: null, drawn: [], status: []};
document.addEventListener('keydown', (ev) => {
  if (ev.key === 'r' && seen.pressed === null) seen.pressed = performance.now();
}, true);
new MutationObserver((records) => {
  for (const rec of records) for (const n of rec.addedNodes) {
    const hand = n.nodeType === 1 && n.getAttribute('data-testid') === 'hand-r';
    if (hand && n.hasAttribute('data-replay')) {
      seen.drawn.push([performance.now(), n.getAttribute('cx') + ',' + n.getAttribute('cy')]);
    }
  }
}).observe(document.querySelector('[data-testid="view-side"]'), {childList: true});
const status = document.querySelector('[data-testid="replay-status"]');
new MutationObserver(() => seen.status.push(status.textContent))
  .observe(status, {childList: true, characterData: true, subtree: true});
"""


@pytest.mark.browser
def test_a_replay_draws_the_measured_path_and_sends_nothing(
    chromium: Any, web: Web, daemon: Daemon, idle: PanelObserver
) -> None:
    """``r`` after a candidate was displayed redraws the right hand through its measured path
    at its real speed, with a trail; the arm's goals stand still, the candidate still awaits its
    scores, and the page sent no score and no command."""
    goals = ArmGoals(daemon)
    try:
        open_page(chromium, web, rater="anna")
        trial = start_trial(chromium, idle)
        wait_for(lambda: awaiting(chromium, 1), 120, "awaiting round 1", page_text(chromium))
        wait_for(lambda: by_id(chromium, "replay").is_enabled(), 30, "the replay button")
        asked = time.monotonic()
        direct = request(web, "GET", f"/api/replay?trial={trial}&h=1")
        asked = time.monotonic() - asked
        assert direct.status == 200, direct.body
        frames = direct.json()["frames"]
        duration = frames[-1]["t"] - frames[0]["t"]
        hands = {tuple(f["arms"]["r"][-1]) for f in frames}
        assert len(frames) > 5 and len(hands) > 5, (len(frames), len(hands))  # the arm moved
        chromium.execute_script(WATCH_REPLAY)
        scores, commands = posted(chromium, "/api/score"), posted(chromium, "/api/command")
        t = time.monotonic()
        wait_for(lambda: len(goals.since(t)) >= 3, 30, "state/joints samples")
        press(chromium, "r")
        wait_for(
            lambda: text(chromium, "replay-status").startswith("replayed candidate 1"),
            60, "the replay's end", page_text(chromium),
        )  # fmt: skip
        seen = chromium.execute_script("return window.replaySeen;")
        # Once more with the page's prefetched frames forgotten, and the key in the same task
        # (before the next snapshot asks for them again): the key then waits for /api/replay.
        # A figure only; what a person gets is the prefetched one above.
        chromium.execute_script(
            WATCH_REPLAY + "replays.clear(); replayed.clear();"
            "document.dispatchEvent(new KeyboardEvent('keydown', {key: 'r'}));"
        )
        wait_for(
            lambda: chromium.execute_script("return window.replaySeen.drawn.length > 0;"),
            60, "the second replay's first frame", page_text(chromium),
        )  # fmt: skip
        cold = chromium.execute_script("return window.replaySeen;")
        wait_for(
            lambda: text(chromium, "replay-status").startswith("replayed candidate 1"),
            60, "the second replay's end", page_text(chromium),
        )  # fmt: skip
        held = goals.since(t)
    finally:
        goals.close()
    drawn = seen["drawn"]
    assert seen["pressed"] is not None and drawn, seen
    latency_ms = drawn[0][0] - seen["pressed"]
    took = (drawn[-1][0] - drawn[0][0]) / 1000
    print(
        f"\nreplay: key r to the first frame drawn {latency_ms:.1f} ms (goal < 200 ms); "
        f"{len({p for _, p in drawn})} hand positions in {took:.2f} s for a {duration:.2f} s "
        f"display of {len(frames)} samples; not prefetched: "
        f"{cold['drawn'][0][0] - cold['pressed']:.1f} ms; GET /api/replay from the test "
        f"{asked * 1000:.1f} ms"
    )
    assert 0 <= latency_ms < 5000
    assert len({p for _, p in drawn}) >= 5  # the hand moved through the path ...
    assert took >= 0.5 * duration  # ... at its real speed, not at once (a slow CPU: slower)
    assert any(s == "replaying candidate 1" for s in seen["status"]), seen["status"]
    assert len(chromium.find_elements("css selector", '[data-testid="view-side"] .trail-r')) == 1
    # Nothing reached the daemon: the arm was told nothing, the candidate still awaits.
    assert held and all(g == held[0] for g in held), held[:3]
    assert idle.events_since(t) == []
    assert idle.stats()["awaiting"] == [trial, 1]
    assert (posted(chromium, "/api/score"), posted(chromium, "/api/command")) == (scores, commands)

    unknown = request(web, "GET", f"/api/replay?trial={trial}&h=99")
    assert unknown.status == 404 and "no such candidate" in unknown.json()["error"]
    bad = request(web, "GET", "/api/replay?trial=x&h=1")
    assert bad.status == 400 and "expected integers trial and h" in bad.json()["error"]


# ---------------------------------------------------------------------------- pairwise mode

# The browser's record of the trial's status line, each time it changed, with the answer buttons
# a person could press then (shown and enabled): what the page offered for each candidate.
WATCH_ANSWERS = """
const seen = window.answersSeen = [];
const status = document.querySelector('[data-testid="trial-status"]');
const note = () => {
  const enabled = [...document.querySelectorAll('[data-score], [data-choice]')]
    .filter((b) => !b.hidden && !b.disabled).map((b) => b.dataset.testid);
  const last = seen[seen.length - 1];
  const now = {status: status.textContent, enabled: enabled};
  if (!last || JSON.stringify(last) !== JSON.stringify(now)) seen.push(now);
};
note();
new MutationObserver(note).observe(status, {childList: true, characterData: true, subtree: true});
"""

#: The page's refusal of a digit on a pairwise candidate compared with candidate 1.
DIGIT_REFUSED = (
    'score 5 refused: this robot asks for pairwise choices ([evaluation] mode = "pairwise"): '
    "press a (candidate 1 better), = (the same) or b (this one better)"
)
#: What the server answers a forged choice (400), before anything is sent.
BAD_CHOICES = [
    ({"choice": "c"}, 'field choice is "c": expected "a" (the candidate before, A, better), '
     '"same" or "b" (this one, B, better)'),
    ({"choice": None}, 'field choice is null: expected "a" (the candidate before, A, better), '
     '"same" or "b" (this one, B, better)'),
    ({"choice": ["b"]}, 'field choice is a JSON array: expected "a" (the candidate before, A, '
     'better), "same" or "b" (this one, B, better)'),
    ({}, 'field choice is missing: expected "a" (the candidate before, A, better), "same" or '
     '"b" (this one, B, better)'),
    ({"choice": "b", "score": 3}, "field score in a choice: expected trial, h and choice here; "
     "a score 0-9 goes to POST /api/score"),
    ({"choice": "b", "h": "2"}, "field h is a JSON string: expected integers trial and h"),
    ({"choice": "b", "rater": "a" * 65}, "rater name of 65 characters: expected at most 64"),
]  # fmt: skip


def shift_r(driver: Any) -> None:
    """Shift+R on the page, as a person presses it (the replay of candidate A)."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.keys import Keys

    driver.execute_script("if (document.activeElement) document.activeElement.blur();")
    ActionChains(driver).key_down(Keys.SHIFT).send_keys("r").key_up(Keys.SHIFT).perform()


def shown(driver: Any, testid: str) -> bool:
    return bool(by_id(driver, testid).is_displayed())


@pytest.mark.browser
def test_pairwise_candidates_are_answered_with_choices_from_the_page(
    chromium: Any, tmp_path: Path
) -> None:
    """anna answers a pairwise trial: candidate 1 is only shown; on candidate 2 a digit is
    refused naming the mode and bad choices forged to the server get 400, with nothing sent;
    both candidates replay; b, a, = and b answer candidates 2-5 (keys and a button); the
    learner's estimates come as scored events; the database holds her four choices against the
    candidate before."""
    daemon = start_daemon(tmp_path, robot_id="webpair1", config=_pairwise_config(tmp_path))
    obs = Observer(daemon)
    web = start_web(tmp_path, web_args(daemon))
    trial = 0
    try:
        open_page(chromium, web, rater="anna")
        chromium.execute_script(WATCH_ANSWERS)
        t = time.monotonic()
        trial = start_trial(chromium, obs)
        first = obs.wait_event(
            lambda e: e["event"] == "candidate" and e["h"] == 1, t, 120, "candidate 1"
        )
        assert (first["awaiting_score"], first["awaiting_choice"]) == (False, False)
        wait_for(lambda: awaiting(chromium, 2), 120, "awaiting candidate 2", page_text(chromium))
        seen = chromium.execute_script("return window.answersSeen;")
        shown_only = "candidate 1 is shown; the next one will be compared with it"
        at_first = [s for s in seen if s["status"] == shown_only]
        assert at_first, seen
        assert all(s["enabled"] == [] for s in at_first), at_first  # nothing to answer

        # Candidate 2 (B) against candidate 1 (A): the choice buttons, not the digits.
        status = "awaiting your choice: was candidate 2 (B) better than candidate 1 (A)?"
        assert text(chromium, "trial-status") == status
        choices = ("choice-a", "choice-same", "choice-b")
        assert all(shown(chromium, c) and by_id(chromium, c).is_enabled() for c in choices)
        assert text(chromium, "choice-a") == "A: candidate 1 better"
        assert not any(shown(chromium, f"score-{n}") for n in range(10))
        assert shown(chromium, "keys-pairwise") and not shown(chromium, "keys-score")
        press(chromium, "5")
        assert text(chromium, "message") == DIGIT_REFUSED
        assert (posted(chromium, "/api/score"), posted(chromium, "/api/choice")) == (0, 0)
        for extra, error in BAD_CHOICES:
            body = {"trial": trial, "h": 2, "rater": "anna", **extra}
            assert fetch_from_page(chromium, "/api/choice", body) == (
                400, {"ok": False, "error": error}
            ), body  # fmt: skip
        body = {"trial": trial, "h": 2, "choice": "b", "score": 3, "rater": "anna"}
        status_, answer = fetch_from_page(chromium, "/api/score", body)
        assert (status_, "POST /api/choice" in answer["error"]) == (400, True), answer
        assert obs.stats()["awaiting"] == [trial, 2]  # nothing reached the daemon
        assert not [e for e in obs.events_since(t) if e["event"] in ("rated", "scored")]
        assert text(chromium, "score-count") == "0"

        # Both candidates of the comparison replay, B (r) and A (shift+R); nothing is sent.
        for ask, label in (
            (lambda: press(chromium, "r"), "B, candidate 2"),
            (lambda: shift_r(chromium), "A, candidate 1"),
        ):
            ask()
            done = f"replayed {label} ("
            wait_for(
                lambda done=done: text(chromium, "replay-status").startswith(done),
                60, f"the replay of {label}", page_text(chromium),
            )  # fmt: skip
        assert obs.stats()["awaiting"] == [trial, 2]

        # b (key), a (key), = (key), b (the button): candidates 2 to 5.
        answers = [(2, "b", "b"), (3, "a", "a"), (4, "=", "same"), (5, None, "b")]
        for h, key, choice in answers:
            wait_for(lambda h=h: awaiting(chromium, h), 120, f"candidate {h}", page_text(chromium))
            assert text(chromium, "choice-a") == f"A: candidate {h - 1} better"
            if key is None:
                by_id(chromium, f"choice-{choice}").click()
            else:
                press(chromium, key)
            # One rater, no panel: the choice is learned at once (no "rated" event before).
            scored = obs.wait_event(
                lambda e, h=h: e["event"] == "scored" and (e["trial"], e["h"]) == (trial, h),
                t, 30, f"anna's choice for candidate {h}",
            )  # fmt: skip
            assert scored["raters"] == ["anna"]
            words = {"a": f"A: candidate {h - 1} better", "same": "the same",
                     "b": f"B: candidate {h} better"}[choice]  # fmt: skip
            wait_for(
                lambda h=h, words=words: text(chromium, "message")
                == f"trial {trial}, candidate {h}: anna chose {words}",
                30, f"the page's word on candidate {h}", page_text(chromium),
            )  # fmt: skip
        finished = obs.wait_event(
            lambda e: e["event"] == "finished" and e["trial"] == trial, t, 60, "the end"
        )
        scored = [e for e in obs.events_since(t) if e["event"] == "scored"]
        # Candidates 1 and 2 after the first choice, then one per choice: the learner's
        # Bradley-Terry estimates, not scores anyone gave.
        assert [e["h"] for e in scored] == [1, 2, 3, 4, 5], scored
        assert all(isinstance(e["score"], float) for e in scored), scored
        assert isinstance(finished["best_score"], float)
        wait_for(lambda: "finished" in text(chromium, "trial-status"), 30, "finished",
                 page_text(chromium))  # fmt: skip
        assert text(chromium, "score-count") == "4"  # a choice counts against the fatigue limit
        assert posted(chromium, "/api/score") == 1  # the forged one only
    finally:
        stop(web.proc)
        obs.close()
        stop(daemon.proc)
    with KnowledgeStore(daemon.db, readonly=True) as store:
        ratings = [(r.h, r.rater, r.choice, r.versus, r.score) for r in store.ratings(trial)]
    assert ratings == [
        (2, "anna", "b", 1, None),
        (3, "anna", "a", 2, None),
        (4, "anna", "same", 3, None),
        (5, "anna", "b", 4, None),
    ]


@pytest.mark.browser
def test_a_choice_key_on_a_scored_candidate_is_refused_with_the_mode(
    chromium: Any, web: Web, idle: PanelObserver
) -> None:
    """On a daemon that asks for scores the choice buttons are hidden, ``b``, ``a`` and ``=``
    are refused on the page with the mode named, and nothing is sent; a choice forged past the
    page reaches the daemon, which refuses it naming its mode."""
    open_page(chromium, web, rater="anna")
    t = time.monotonic()
    trial = start_trial(chromium, idle)
    wait_for(lambda: awaiting(chromium, 1), 120, "awaiting round 1", page_text(chromium))
    assert text(chromium, "trial-status") == "awaiting your score"
    assert not any(shown(chromium, c) for c in ("choice-a", "choice-same", "choice-b"))
    assert all(shown(chromium, f"score-{n}") for n in range(10))
    assert not shown(chromium, "replay-a")
    given = text(chromium, "score-count")  # the module's server: anna may have scored before
    mode = '([evaluation] mode = "score"): press 0 (excellent) … 9 (worst)'
    for key, choice in (("b", "b"), ("a", "a"), ("=", "same")):
        press(chromium, key)
        assert text(chromium, "message") == (
            f"choice {choice} refused: this robot asks for scores 0-9 {mode}"
        )
    assert posted(chromium, "/api/choice") == 0
    status, answer = fetch_from_page(
        chromium, "/api/choice", {"trial": trial, "h": 1, "choice": "b", "rater": "anna"}
    )
    assert status == 200 and answer["ok"] is False, answer  # the daemon's answer
    assert '([evaluation] mode = "score")' in answer["error"], answer
    assert not [e for e in idle.events_since(t) if e["event"] in ("rated", "scored")]
    assert idle.stats()["awaiting"] == [trial, 1]
    assert text(chromium, "score-count") == given
