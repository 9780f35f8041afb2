"""``hubot eval --rater`` and the replay key ``r``: who scores, checked before anything is sent and
stored with every score; the candidate's measured hand path redrawn in the terminal without
moving the arm. The rendering and the replay's arithmetic on their own, then ``hubot eval`` as a
user runs it against ``hubotd run --sim`` (a panel of two raters; a recorded daemon, whose MCAP
file shows what the clients sent and what the arm was told)."""

from __future__ import annotations

import os
import pty
import re
import select
import subprocess
import sys
import termios
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from support import REPO, Daemon, free_endpoint, start_daemon, stop

from hubotd.client import evaluate
from hubotd.client.evaluate import Candidate
from hubotd.client.keyboard import Keys
from hubotd.client.replay_view import (
    HIDE_CURSOR,
    SHOW_CURSOR,
    ArmSamples,
    View,
    arm_sample,
    arm_views,
    draw,
    panels,
    play,
    redraw,
    replay_of,
)
from hubotd.knowledge.store import KnowledgeStore
from hubotd.planning.kinematics import arm
from hubotd.recording.reader import iter_files, read_recording

# Zenoh sessions here are built by hubotd.api.session.loopback_config (through support.Daemon
# and the hubot command): multicast and gossip scouting off, 127.0.0.1 endpoints only (the
# network rule).

HUBOT = str(Path(sys.executable).parent / "hubot")
ARM = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow")

#: A view of 0.1 m per cell: x across from 0 to 3 m, z up from 0 to 1.2 m, 30 x 12 cells.
TENTHS = View("tenths", across=0, up=2, left=0.0, right=3.0, bottom=0.0, top=1.2)


def centre(col: int, row: int) -> tuple[float, float, float]:
    """The point at the centre of TENTHS's cell (row, col), row 0 at the top."""
    return ((col + 0.5) * 0.1, 0.0, (11 - row + 0.5) * 0.1)


# --------------------------------------------------------------------------- rendering


def test_draw_lights_the_cells_of_a_known_path() -> None:
    path = [centre(0, 11), centre(1, 11), centre(2, 10), centre(3, 9), centre(29, 0)]
    rows = draw(TENTHS, path, {"+": centre(15, 5)})
    expected = [[" "] * 30 for _ in range(12)]
    expected[11][0] = "o"  # where the path starts
    expected[11][1] = expected[10][2] = expected[9][3] = "."  # the path
    expected[0][29] = "@"  # the hand now
    expected[5][15] = "+"  # a mark (the shoulder)
    assert rows == ["".join(r) for r in expected]
    # A point off the view is drawn on its edge (the hand never vanishes); the path is drawn
    # over a mark; the same points give the same rows.
    rows = draw(TENTHS, [centre(15, 5), (9.0, 0.0, -4.0)], {"+": centre(15, 5)})
    assert rows[5][15] == "o" and rows[11][29] == "@"
    assert sum(r.count("+") for r in rows) == 0
    assert draw(TENTHS, path) == draw(TENTHS, list(path))
    assert draw(TENTHS, []) == [" " * 30] * 12


def test_panels_put_the_views_side_by_side_and_the_arm_views_centre_the_shoulder() -> None:
    side_by_side = panels((TENTHS, TENTHS), [centre(0, 11)])
    assert len(side_by_side) == 15  # title, rule, 12 rows, rule
    assert {len(line) for line in side_by_side} == {65}  # two boxes of 32 and a space
    assert side_by_side[1] == "+" + "-" * 30 + "+ +" + "-" * 30 + "+"
    assert side_by_side[13] == "|@" + " " * 29 + "| |@" + " " * 29 + "|"  # one point: the hand
    (side, front), shoulder = arm_views()
    assert shoulder == pytest.approx((0.0, -0.19, 1.0))  # the URDF's right shoulder
    assert side.cell(shoulder) == front.cell(shoulder) == (5, 15)  # the middle of 30 x 12
    # Ahead and up in the side view (x to the right); to the robot's left is to the right in
    # the front view, as the person facing the robot sees it.
    assert side.cell((0.3, -0.19, 1.2)) < (5, 15) and side.cell((0.3, -0.19, 1.0))[1] > 15
    assert front.cell((0.0, 0.0, 1.0))[1] > 15 > front.cell((0.0, -0.4, 1.0))[1]


def test_redraw_draws_over_the_previous_frame() -> None:
    assert redraw(["ab", "cd"], 0) == "\r\x1b[2Kab\n\r\x1b[2Kcd\n"
    assert redraw(["ab", "cd"], 2).startswith("\x1b[2A\r\x1b[2Kab\n")


# --------------------------------------------------------------------------- the replay


def samples(qs: Sequence[Sequence[float]], t0: float = 100.0, dt: float = 0.5) -> list[Any]:
    return [(t0 + i * dt, tuple(q)) for i, q in enumerate(qs)]


def test_a_replay_is_the_display_windows_samples_through_the_kinematics() -> None:
    qs = [(0.0, 0.0, 0.0, 0.0), (0.4, 0.0, 0.2, 0.6), (0.9, -0.1, 0.3, 1.2), (0.2, 0.0, 0.0, 0.1)]
    got = samples(qs)  # t = 100, 100.5, 101, 101.5
    replay = replay_of(Candidate(3, 2, display=(100.0, 101.0)), got)
    assert replay is not None
    assert replay.times == (0.0, 0.5, 1.0)  # the last sample is after the display: not in it
    expected = arm("r").positions(np.array(qs[:3]))
    assert np.allclose(replay.hands, expected)
    assert replay.hands[0] == pytest.approx((0.0, -0.19, 0.5))  # the arm hanging down
    assert not replay.partial
    line = replay.summary()
    assert line.startswith("replay of trial 3, candidate 2: 1.00 s, 3 samples, the hand from ")
    assert "(0.000, -0.190, 0.500) to (" in line and "the arm did not move" in line

    # Joined during the display: said so.
    late = replay_of(Candidate(3, 2, display=(99.0, 101.0)), got)
    assert late is not None and late.partial
    assert "(this client saw 1.00 s of the 2.00 s display)" in late.summary()
    # Nothing to replay: no window known (a candidate from knowledge/stats), or no sample in it.
    assert replay_of(Candidate(3, 2), got) is None
    assert replay_of(Candidate(3, 2, display=(10.0, 20.0)), got) is None


def test_play_shows_every_sample_at_its_time_and_a_key_stops_it() -> None:
    replay = replay_of(Candidate(1, 1, display=(100.0, 101.0)), samples([(0, 0, 0, 0)] * 3))
    assert replay is not None
    now = [0.0]

    def stop(seconds: float) -> bool:  # a clock of the test's own: no waiting
        now[0] += seconds
        return False

    out: list[str] = []
    assert play(replay, out.append, stop, fps=10, clock=lambda: now[0])
    assert out[0] == HIDE_CURSOR and out[-1] == SHOW_CURSOR
    frames = out[1:-1]
    assert [re.search(r"(\d+\.\d) of 1\.0 s", f).group(1) for f in frames] == ["0.0", "0.5", "1.0"]  # type: ignore[union-attr]
    assert "\x1b[" not in frames[0].replace("\x1b[2K", "")  # the first frame: no cursor moves
    assert all(f.startswith("\x1b[16A") for f in frames[1:])  # the others over the last one
    assert 1.0 <= now[0] < 1.0 + 2 * 0.1  # its real length: 1 s, in steps of a frame

    out.clear()
    assert not play(replay, out.append, lambda _s: True, clock=lambda: 0.0)  # a key: stopped
    assert out[0] == HIDE_CURSOR and out[-1] == SHOW_CURSOR and len(out) == 3


def test_a_state_joints_sample_gives_the_right_arm_or_nothing() -> None:
    joints = {name: {"position": 0.1 * i, "velocity": 0.0} for i, name in enumerate(ARM)}
    obj = {"schema": 1, "t": 5.0, "cycle": 9, "joints": {**joints, "head_pan": {"position": 1}}}
    assert arm_sample(obj) == (5.0, (0.0, 0.1, 0.2, 0.30000000000000004))
    no_elbow = {k: v for k, v in joints.items() if k != "r_elbow"}
    for bad in ({**obj, "t": None}, {**obj, "t": True}, {**obj, "joints": []},
                {**obj, "joints": {**joints, "r_elbow": {"position": None}}},
                {**obj, "joints": no_elbow}):  # fmt: skip
        assert arm_sample(bad) is None, bad


def test_the_samples_kept_are_the_last_minute_in_order() -> None:
    kept = ArmSamples(keep_s=60.0)
    for t in (0.0, 30.0, 30.0, 20.0, 61.0, 90.5):  # a repeat and a late one are dropped
        kept.add(t, (t, 0.0, 0.0, 0.0))
    assert [t for t, _ in kept.samples] == [61.0, 90.5]  # 0 and 30 are over a minute old


# --------------------------------------------------------------------------- events, words


def test_the_events_of_a_panel_in_words() -> None:
    rated = {"event": "rated", "trial": 3, "h": 2, "rater": "anna", "raters": ["anna"], "panel": 2}
    assert (
        evaluate.describe_event(rated) == "trial 3, round 2: anna scored; waiting for 1 more of 2"
    )
    three = {**rated, "rater": "ben", "raters": ["anna", "ben"], "panel": 3}
    assert evaluate.describe_event(three) == "trial 3, round 2: ben scored; waiting for 1 more of 3"
    assert evaluate.describe_event({"event": "rated", "trial": 3, "h": 2, "rater": "x\x1b[2J"}) == (
        "trial 3, round 2: 'x\\x1b[2J' scored; waiting for more raters"  # no escape code printed
    )
    scored = {"event": "scored", "trial": 3, "h": 2, "score": 4.5, "raters": ["anna", "ben"]}
    assert evaluate.describe_event(scored) == (
        "trial 3, round 2: score 4.5 committed (the mean of 2 raters: anna, ben)"
    )
    scored = {"event": "scored", "trial": 3, "h": 2, "score": 3.0, "raters": ["anna"]}
    assert evaluate.describe_event(scored) == "trial 3, round 2: score 3 committed (rater anna)"
    assert evaluate.describe_event({"event": "scored", "trial": 3, "h": 2, "score": 10 / 3}) == (
        "trial 3, round 2: score 3.33 committed"
    )
    assert evaluate.describe_event({"event": "finished", "trial": 3, "best_score": 0.0}) == (
        "trial 3 finished: best score 0"
    )
    event = {"event": "candidate", "trial": 3, "h": 1, "H": 5, "unit": 2, "awaiting_score": True,
             "panel": 2, "display": [10.5, 13.75]}  # fmt: skip
    candidate = evaluate.candidate_of(event)
    assert candidate == Candidate(3, 1, 5, 2, 2, (10.5, 13.75))
    assert candidate.describe().endswith("(each of 2 raters scores it)")
    for bad in ([13.75, 10.5], [1.0], [1.0, float("nan")], [True, 2.0], "10..13"):
        assert evaluate.candidate_of({**event, "display": bad}) == Candidate(3, 1, 5, 2, 2), bad


def test_a_refusal_is_told_apart_by_its_shape_not_by_a_word_a_name_may_hold() -> None:
    repeated = "eval: rater 'stale busy' already scored trial 4 candidate 2: one score per rater "
    assert evaluate.refusal(repeated + "and candidate").startswith(
        "refused (already scored): rater 'stale busy' already scored trial 4 candidate 2"
    )
    assert evaluate.refusal("eval: busy: scores are queued, retry").startswith("refused (busy")
    assert evaluate.refusal(
        "eval: rater 'ben': this link is authenticated as 'anna', and a"
    ).startswith("refused: rater 'ben'")


def test_an_r_line_waits_for_its_candidate_on_a_pipe() -> None:
    read, write = os.pipe()
    try:
        os.write(write, b"r\nq\n")
        os.close(write)
        with Keys(read, tty=False) as keys:
            assert keys.next(False, 0.1) is None  # no candidate yet: the r waits
            assert keys.next(True, 0.1) == "r"
            assert keys.next(False, 0.1) == "q"
    finally:
        os.close(read)


# --------------------------------------------------------------------------- usage errors


def hubot(
    *argv: str, env: dict[str, str] | None = None, input: str | None = None, timeout: float = 60
) -> subprocess.CompletedProcess[str]:
    environment = {k: v for k, v in os.environ.items() if k != "HUBOT_RATER"}
    environment.update(env or {})
    return subprocess.run(
        [HUBOT, *argv], capture_output=True, text=True, timeout=timeout, check=False,
        input=input, env=environment,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("name", "why", "form"),
    [
        ("x" * 65, "rater name of 65 characters: expected at most 64", []),
        ("a\tb", "rater name 'a\\tb' holds the control character U+0009: expected printable",
         ["--score", "3"]),
        ("   ", "rater name is empty: expected 1 to 64 printable characters",
         ["--trial", "1", "--h", "1", "--score", "3"]),
    ],
)  # fmt: skip
def test_a_bad_rater_is_a_usage_error_before_anything_is_sent(
    name: str, why: str, form: list[str]
) -> None:
    # Nobody listens at the endpoint: exit 2, not 3, shows that no session was even opened
    # (the recorded daemon below shows it too). Every form of eval: interactive, --score N and
    # --trial/--h.
    done = hubot("--connect", free_endpoint(), "eval", "--rater", name, *form)
    assert (done.returncode, done.stdout) == (2, ""), done.stderr
    assert f"hubot eval: error: argument --rater: {why}" in done.stderr


def test_a_bad_hubot_rater_is_a_usage_error_too() -> None:
    done = hubot("--connect", free_endpoint(), "eval", "--score", "3", env={"HUBOT_RATER": "a\tb"})
    assert (done.returncode, done.stdout) == (2, ""), done.stderr
    assert done.stderr == (
        "hubot: eval: HUBOT_RATER: rater name 'a\\tb' holds the control character U+0009: "
        "expected printable characters only\n"
    )


# --------------------------------------------------------------------------- against a daemon


def panel_config(tmp: Path, panel: int) -> Path:
    path = tmp / "robot.toml"
    path.write_text(
        (REPO / "config" / "sim.toml").read_text() + f"\n[evaluation]\npanel = {panel}\n"
    )
    return path


def at(robot: Daemon, *argv: str) -> list[str]:
    return ["--connect", robot.endpoint, "--robot-id", robot.robot_id, *argv]


def handover(robot: Daemon) -> None:
    done = hubot(*at(robot, "handover", "0.35", "-0.25", "1.0"))
    assert done.returncode == 0, done.stderr


def test_each_rater_scores_once_and_the_database_names_them(tmp_path: Path) -> None:
    db = tmp_path / "raters.db"
    robot = start_daemon(tmp_path, robot_id="rate1", db=db, config=panel_config(tmp_path, 2))
    try:
        handover(robot)
        done = hubot(*at(robot, "eval", "--rater", "anna", "--score", "3", "--count", "1",
                         "--wait", "90"), timeout=120)  # fmt: skip
        assert done.returncode == 0, done.stderr + robot.tail()
        first, accepted = done.stdout.splitlines()
        assert first == "eval: anna scores"  # the first line says who scores
        found = re.fullmatch(
            r"eval: accepted: trial (\d+) round 1 score 3 by anna \(committed\)", accepted
        )
        assert found, accepted
        trial = found.group(1)
        # The panel waits for a second rater; anna again (named by HUBOT_RATER) is refused with
        # the daemon's reason, and nothing of hers changes.
        candidate = ["--trial", trial, "--h", "1"]
        again = hubot(*at(robot, "eval", *candidate, "--score", "5"), env={"HUBOT_RATER": "anna"})
        assert again.returncode == 1 and again.stdout == "eval: anna scores\n", again.stderr
        assert again.stderr == (
            f"hubot: eval: refused (already scored): rater 'anna' already scored trial {trial} "
            "candidate 1: one score per rater and candidate\n"
        )
        # ben comes after the display: the candidate is known from knowledge/stats, and there
        # is nothing of it for him to replay.
        late = hubot(*at(robot, "eval", "--rater", "ben"), input="r\nq\n")
        assert late.returncode == 0, late.stderr
        assert late.stdout.startswith("hubot eval: ben scores; robot rate1 at ")
        assert "  nothing to replay: this client did not see candidate 1's display\n" in late.stdout
        # --rater wins over HUBOT_RATER: ben fills the panel.
        ben = hubot(*at(robot, "eval", "--rater", "ben", *candidate, "--score", "6"),
                    env={"HUBOT_RATER": "anna"})  # fmt: skip
        assert ben.returncode == 0, ben.stderr
        assert ben.stdout == (
            f"eval: ben scores\neval: accepted: trial {trial} round 1 score 6 by ben (committed)\n"
        )
        assert stop(robot.proc, timeout=30) == 0, robot.tail()
    finally:
        stop(robot.proc, timeout=15)
    with KnowledgeStore(db, readonly=True) as store:
        ratings = [(r.trial_id, r.h, r.rater, r.score) for r in store.ratings()]
        evaluations = [(e.h, e.value) for e in store.evaluations(int(trial))]
    assert ratings == [(int(trial), 1, "anna", 3), (int(trial), 1, "ben", 6)]
    assert evaluations == [(1, 4.5)]  # the learner got their mean


class Terminal:
    """``hubot ARGV`` on a pseudo-terminal of 100 columns: what it wrote, read as it comes."""

    def __init__(self, argv: list[str]) -> None:
        self.master, self.slave = pty.openpty()
        self.saved = termios.tcgetattr(self.slave)
        environment = {k: v for k, v in os.environ.items() if k != "HUBOT_RATER"}
        self.proc = subprocess.Popen(
            [HUBOT, *argv], stdin=self.slave, stdout=self.slave, stderr=self.slave, env=environment
        )
        self.out = b""

    def until(self, text: bytes, timeout: float = 90.0) -> None:
        deadline = time.monotonic() + timeout
        while text not in self.out:
            assert time.monotonic() < deadline and self.proc.poll() is None, self.out.decode()
            if select.select([self.master], [], [], 0.1)[0]:
                self.out += os.read(self.master, 65536)

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        os.close(self.master)
        os.close(self.slave)


REPLAY_LINE = re.compile(
    r"^  replay of trial (\d+), candidate 1: ([\d.]+) s, (\d+) samples, the hand from "
    r"\(([-\d., ]+)\) to \(([-\d., ]+)\) m \(drawn only: the arm did not move\)$",
    re.M,
)


def test_r_replays_the_measured_path_and_never_moves_the_arm(tmp_path: Path) -> None:
    rec = tmp_path / "rec"
    robot = start_daemon(tmp_path, robot_id="replay1", extra=["--record", str(rec)])
    terminal = Terminal(at(robot, "eval", "--rater", "dora"))
    script: subprocess.Popen[str] | None = None
    try:
        # Two evaluators, both following the trials before the candidate is displayed: dora at
        # a terminal, carol a script whose lines come once dora has replayed the candidate.
        env = {k: v for k, v in os.environ.items() if k != "HUBOT_RATER"}
        script = subprocess.Popen(
            [HUBOT, *at(robot, "eval", "--rater", "carol")], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
        )  # fmt: skip
        assert script.stdout is not None and script.stdin is not None
        first = script.stdout.readline()
        assert first.startswith("hubot eval: carol scores; robot replay1 at "), first
        terminal.until(b"dora scores")
        handover(robot)

        terminal.until(b"q quit: ")  # the candidate's prompt, once its display is over
        terminal.out = b""
        os.write(terminal.master, b"r")
        terminal.until(b"(drawn only: the arm did not move)")  # the animation, then its line
        terminal.until(b"q quit: ")  # the same candidate is prompted for again
        drawn = terminal.out.decode()
        assert HIDE_CURSOR in drawn and SHOW_CURSOR in drawn
        assert drawn.count("\x1b[16A") >= 1  # frames redrawn in place, over the first
        assert "side: x forward ->, z up" in drawn and "@" in drawn

        rest, errors = script.communicate("r\n3\nq\n", timeout=90)
        assert script.returncode == 0, errors + robot.tail()
        terminal.until(b"committed (rater carol)")  # dora sees carol's score
        os.write(terminal.master, b"q")
        assert terminal.proc.wait(10) == 0, terminal.out.decode()
        assert termios.tcgetattr(terminal.slave) == terminal.saved  # the terminal as it was

        # A bad rater against the same daemon: refused before anything is sent (see below).
        assert hubot(*at(robot, "eval", "--rater", "x" * 65, "--score", "3")).returncode == 2
        assert stop(robot.proc, timeout=30) == 0, robot.tail()
    finally:
        if script is not None and script.poll() is None:
            script.kill()
            script.wait()
        terminal.close()
        stop(robot.proc, timeout=15)

    # The script's replay came before its score, as one line: the whole display, many samples.
    lines = rest.splitlines()
    assert "\x1b[" not in rest  # a pipe: plain lines
    (replay_at,) = [i for i, line in enumerate(lines) if REPLAY_LINE.match(line)]
    (accepted_at,) = [i for i, line in enumerate(lines) if " accepted: " in line]
    assert replay_at < accepted_at and "score 3 by carol (committed)" in lines[accepted_at]
    trial, seconds, count, start, end = REPLAY_LINE.match(lines[replay_at]).groups()  # type: ignore[union-attr]
    assert int(count) > 1 and float(seconds) > 0

    recording = read_recording(next(iter_files(rec)))
    events = [(m.log_time_ns, m.json()) for m in recording.of("trial/events")]
    ((shown_ns, shown),) = [(t, e) for t, e in events if e["event"] == "candidate" and e["h"] == 1]
    ((scored_ns, scored),) = [(t, e) for t, e in events if e["event"] == "scored" and e["h"] == 1]
    assert str(shown["trial"]) == trial and scored["raters"] == ["carol"]

    # Nothing the two clients did between the candidate's display and its score moved the arm:
    # no command reached the control loop, and every joint goal stayed as the display left it.
    commands = recording.of("daemon/commands")
    assert not [c.json() for c in commands if shown_ns < c.log_time_ns < scored_ns]
    goals = {
        tuple(m.json()["joints"][j]["goal"] for j in ARM)
        for m in recording.of("state/joints")
        if shown_ns < m.log_time_ns < scored_ns
    }
    assert len(goals) == 1, goals
    # What the clients sent: dora the knowledge/stats look of her start, carol that and her score
    # (and the bad rater nothing at all).
    evals = [m.json() for m in recording.of("eval")]
    assert [e["request"]["rater"] for e in evals] == ["carol"], evals
    zids = {e["zid"] for e in evals}
    sent = [m.topic for m in recording.messages if m.topic in ("eval", "knowledge/stats")
            or m.topic.startswith("cmd/")]  # fmt: skip
    assert [sent.count(k) for k in ("eval", "knowledge/stats", "cmd/handover")] == [1, 2, 1]
    by_carol = [m.topic for m in recording.messages if m.topic in ("eval", "knowledge/stats")
                and m.json()["zid"] in zids]  # fmt: skip
    assert by_carol == ["knowledge/stats", "eval"]
    assert set(sent) == {"knowledge/stats", "eval", "cmd/handover"}

    # The path is this candidate's: from the arm's rest to the display's last configuration.
    displayed = [c.json() for c in commands if c.json()["command"] == "MoveJoints"]
    rest_q = [displayed[0]["waypoints"][0][j] for j in ARM]
    last_q = [displayed[1]["waypoints"][-1][j] for j in ARM]
    assert goals == {tuple(last_q)}  # held where the display ended, until the score
    hands = arm("r").positions(np.array([rest_q, last_q]))
    assert np.allclose([float(v) for v in start.split(",")], hands[0], atol=0.01)
    assert np.allclose([float(v) for v in end.split(",")], hands[1], atol=0.01)


def test_pairwise_keys_send_choices_and_a_digit_is_refused_with_the_mode(tmp_path: Path) -> None:
    db = tmp_path / "pairwise.db"
    config = tmp_path / "pairwise.toml"
    config.write_text(
        (REPO / "config" / "sim.toml").read_text() + '\n[evaluation]\nmode = "pairwise"\n'
    )
    robot = start_daemon(tmp_path, robot_id="pair1", db=db, config=config)
    env = {k: v for k, v in os.environ.items() if k != "HUBOT_RATER"}
    client = subprocess.Popen(
        [HUBOT, *at(robot, "eval", "--rater", "anna")], stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    try:
        assert client.stdout is not None and client.stdin is not None
        assert client.stdout.readline().startswith("hubot eval: anna scores; robot pair1 at ")
        handover(robot)
        # A digit for a pairwise candidate is refused with what it takes; then four choices
        # (candidates 2-5), each line waiting for its candidate.
        out, err = client.communicate("3\nb\na\n=\nb\nq\n", timeout=180)
        assert client.returncode == 0, err + robot.tail()
        assert "shown; the next candidate is compared with it" in out
        assert "was it better than candidate 1 (A)?" in out
        assert "ignored '3': this candidate takes a (candidate 1 better), = (the same)" in out
        accepted = re.findall(r"accepted: trial \d+ round (\d) choice (\w+) by anna", out)
        assert accepted == [("2", "b"), ("3", "a"), ("4", "same"), ("5", "b")], out
        assert stop(robot.proc, timeout=30) == 0, robot.tail()
    finally:
        client.kill()
        stop(robot.proc, timeout=15)
    with KnowledgeStore(db, readonly=True) as store:
        assert [(r.h, r.rater, r.choice, r.versus) for r in store.ratings()] == [
            (2, "anna", "b", 1), (3, "anna", "a", 2), (4, "anna", "same", 3), (5, "anna", "b", 4),
        ]  # fmt: skip
