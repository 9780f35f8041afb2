"""Episodes read off a recording's messages (``hubotd.export.episodes``): pure, no files.

The messages are written here by hand as a recording holds them (``trial/events``,
``state/joints`` every cycle with each joint's position and goal, ``daemon/commands``), in
log-time order: a trial of three candidates (the second skipped), an aborted trial, a trial
scored by two raters. Then ``resample`` against ``numpy.interp`` computed here.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np
import pytest

from hubotd.export.episodes import ARM_JOINTS, Episode, episodes_from_messages, resample
from hubotd.recording.reader import Message

PERIOD = 0.01  # s, the loop's period in this session
T0 = 100.0  # s, the loop's clock at cycle 0 (an episode's time starts at its first sample)


def position(cycle: int, j: int) -> float:
    return 0.3 * math.sin(0.05 * cycle + j) + 0.01 * j


def goal(cycle: int, j: int) -> float:
    return position(cycle, j) + 0.02 * (j + 1)


class Session:
    """A recording's messages, written as the daemon writes them: within a cycle, the command
    it applied first, then that cycle's state/joints sample; each message 1 µs after the last."""

    def __init__(self) -> None:
        self.messages: list[Message] = []
        self.at = 1_700_000_000_000_000_000
        self.cycle = 0
        #: Cycles whose r_elbow sample has ``goal: null`` / no ``goal`` key at all.
        self.null_goal: set[int] = set()
        self.no_goal: set[int] = set()

    def _put(self, topic: str, obj: dict[str, Any]) -> None:
        self.at += 1000
        self.messages.append(Message(topic, self.at, json.dumps(obj).encode()))

    def run(self, cycles: int) -> None:
        for _ in range(cycles):
            c = self.cycle
            joints: dict[str, dict[str, Any]] = {
                name: {"position": position(c, j), "velocity": 0.0, "goal": goal(c, j)}
                for j, name in enumerate(ARM_JOINTS)
            }
            joints["head_pan"] = {"position": 0.5, "goal": None}  # not an exported joint
            if c in self.null_goal:
                joints["r_elbow"]["goal"] = None
            if c in self.no_goal:
                del joints["r_elbow"]["goal"]
            sample = {"schema": 1, "t": T0 + c * PERIOD, "cycle": c, "joints": joints}
            self._put("state/joints", sample)
            self.cycle += 1

    def command(self, name: str = "MoveJoints") -> int:
        """A command applied in the current cycle: its cycle."""
        c = self.cycle
        command = {"cycle": c, "t": T0 + c * PERIOD, "command": name, "waypoints": [{}]}
        self._put("daemon/commands", command)
        return self.cycle

    def event(self, **event: Any) -> None:
        self._put("trial/events", event)


TARGET_1 = [0.31, -0.19, 0.72]
TARGET_3 = [0.41, -0.2, 1.05]


Displays = dict[tuple[int, int], tuple[int, int]]


def session() -> tuple[list[Message], Displays]:
    """The messages of three trials, and where each scored candidate's display was: by
    (trial, h), the cycle of its MoveJoints and the last cycle before its candidate event."""
    shown: Displays = {}
    s = Session()
    s.run(5)  # idle before any trial
    # Trial 1: candidates 1 and 3 scored, 2 skipped.
    s.event(event="started", trial=1, unit=3, target=TARGET_1, posture="seated",
            rater="person:ann")  # fmt: skip
    s.command()  # to the rest pose
    s.run(5)
    first = s.command()  # candidate 1's display
    s.null_goal.update(range(first, first + 3))
    s.no_goal.update(range(first + 3, first + 5))
    s.run(31)
    shown[1, 1] = (first, s.cycle - 1)
    s.event(event="candidate", trial=1, h=1, H=5, unit=3)
    s.run(3)  # a live loop goes on while the person scores: not part of the episode
    s.event(event="scored", trial=1, h=1, score=4)
    s.command()
    s.run(9)
    s.command()  # candidate 2's display
    s.run(31)
    s.event(event="candidate", trial=1, h=2, H=5, unit=3)
    s.event(event="skipped", trial=1, h=2)
    s.command()
    s.run(9)
    third = s.command()  # candidate 3's display
    s.run(5)
    s.command("SetTwist")  # another command during the display: not a display of its own
    s.run(26)
    shown[1, 3] = (third, s.cycle - 1)
    s.event(event="candidate", trial=1, h=3, H=5, unit=3)
    s.event(event="scored", trial=1, h=3, score=2)
    s.command()
    s.run(5)
    s.event(event="finished", trial=1, unit=3, best_score=2)
    # Trial 2: its candidate displayed, never scored, the trial aborted; a late score after
    # the abort counts for nothing.
    s.event(event="started", trial=2, unit=1, target=[0.35, -0.31, 0.82], posture="standing",
            rater="person:ann")  # fmt: skip
    s.command()
    s.run(20)
    s.event(event="candidate", trial=2, h=1, H=5, unit=1)
    s.event(event="aborted", trial=2, h=1)
    s.event(event="scored", trial=2, h=1, score=0)
    s.run(5)
    # Trial 3: no posture said; the first score by another rater than the trial's.
    s.event(event="started", trial=3, unit=2, target=TARGET_3, rater="person:ann")
    start = s.command()
    s.run(12)
    shown[3, 1] = (start, s.cycle - 1)
    s.event(event="candidate", trial=3, h=1, H=5, unit=2)
    s.event(event="scored", trial=3, h=1, score=7, rater="person:bob")
    again = s.command()
    s.run(12)
    shown[3, 2] = (again, s.cycle - 1)
    s.event(event="candidate", trial=3, h=2, H=5, unit=2)
    s.event(event="scored", trial=3, h=2, score=6)
    s.event(event="finished", trial=3, unit=2, best_score=6)
    s.run(3)
    return s.messages, shown


def test_one_episode_per_scored_candidate_with_its_evaluation() -> None:
    episodes = episodes_from_messages(session()[0])
    assert [(e.trial, e.candidate) for e in episodes] == [(1, 1), (1, 3), (3, 1), (3, 2)]
    assert [e.score for e in episodes] == [4, 2, 7, 6]
    assert [e.rater for e in episodes] == ["person:ann", "person:ann", "person:bob", "person:ann"]
    assert [e.posture for e in episodes] == ["seated", "seated", "unknown", "unknown"]
    assert [e.target for e in episodes] == [tuple(TARGET_1)] * 2 + [tuple(TARGET_3)] * 2


def test_frames_are_the_samples_from_the_display_command_to_the_candidate_event() -> None:
    messages, shown = session()
    for e in episodes_from_messages(messages):
        first, last = shown[e.trial, e.candidate]
        cycles = np.arange(first, last + 1)
        assert e.state.shape == e.action.shape == (len(cycles), len(ARM_JOINTS))
        np.testing.assert_allclose(e.t, (cycles - first) * PERIOD, atol=1e-9)
        expected = np.array([[position(c, j) for j in range(4)] for c in cycles])
        np.testing.assert_array_equal(e.state, expected)
        assert e.duration == pytest.approx((last - first) * PERIOD)


def test_a_missing_goal_takes_the_measured_position() -> None:
    messages, shown = session()
    e = episodes_from_messages(messages)[0]
    first, last = shown[1, 1]
    cycles = np.arange(first, last + 1)
    goals = np.array([[goal(c, j) for j in range(4)] for c in cycles])
    # r_elbow: goal null for the first 3 samples, absent for the next 2.
    np.testing.assert_array_equal(e.action[:5, 3], e.state[:5, 3])
    np.testing.assert_array_equal(e.action[5:, 3], goals[5:, 3])
    np.testing.assert_array_equal(e.action[:, :3], goals[:, :3])
    assert not np.array_equal(e.action[:5, 3], goals[:5, 3])  # the goals there would differ


def test_an_aborted_trial_gives_no_episode() -> None:
    for per in ("candidate", "trial"):
        assert all(e.trial != 2 for e in episodes_from_messages(session()[0], per=per)), per
    # A trial that was started, showed a candidate and was aborted, alone: nothing at all.
    aborted = Session()
    aborted.event(event="started", trial=9, unit=0, target=[0.3, -0.2, 0.9])
    aborted.command()
    aborted.run(10)
    aborted.event(event="candidate", trial=9, h=1, H=5, unit=0)
    aborted.event(event="aborted", trial=9, h=1, reason="e-stop")
    for per in ("candidate", "trial"):
        assert episodes_from_messages(aborted.messages, per=per) == []


def test_per_trial_gives_one_episode_scored_by_the_trials_best() -> None:
    messages, _ = session()
    episodes = episodes_from_messages(messages, per="trial")
    assert [(e.trial, e.candidate, e.score) for e in episodes] == [(1, 0, 2), (3, 0, 6)]
    assert [e.rater for e in episodes] == ["person:ann", "several"]
    assert [e.posture for e in episodes] == ["seated", "unknown"]
    # From the trial's started event to its finished one: every sample recorded in between.
    for e in episodes:
        events = [(m.log_time_ns, json.loads(m.data)) for m in messages
                  if m.topic == "trial/events"]  # fmt: skip
        began = next(at for at, d in events if d["trial"] == e.trial and d["event"] == "started")
        ended = next(at for at, d in events if d["trial"] == e.trial and d["event"] == "finished")
        inside = [json.loads(m.data) for m in messages
                  if m.topic == "state/joints" and began <= m.log_time_ns <= ended]  # fmt: skip
        assert len(e.t) == len(inside)
        np.testing.assert_allclose(e.t, [d["t"] - inside[0]["t"] for d in inside], atol=1e-9)


def test_the_joints_chosen_are_the_columns() -> None:
    (e, *_) = episodes_from_messages(session()[0], joints=("r_elbow", "head_pan"))
    assert e.state.shape[1] == 2
    np.testing.assert_array_equal(e.state[:, 1], 0.5)
    np.testing.assert_array_equal(e.action[:, 1], 0.5)  # head_pan was sent nothing
    # A joint no sample has: no sample counts, so no episode.
    assert episodes_from_messages(session()[0], joints=("r_elbow", "l_wrist")) == []


def episode(t: list[float], seed: int = 0) -> Episode:
    rng = np.random.default_rng(seed)
    n = len(t)
    return Episode(1, 1, (0.3, -0.2, 0.9), "seated", 3, "person:ann", np.array(t),
                   rng.normal(size=(n, 4)), rng.normal(size=(n, 4)))  # fmt: skip


@pytest.mark.parametrize("fps", [30.0, 50.0, 7.0])
def test_resample_puts_frames_at_k_over_fps_interpolated_linearly(fps: float) -> None:
    # Irregular samples, as a loaded loop publishes them.
    t = [0.0, 0.013, 0.031, 0.05, 0.071, 0.1, 0.18, 0.2, 0.33, 0.4, 0.5, 0.61]
    e = episode(t)
    r = resample(e, fps)
    k = np.arange(len(r.t))
    np.testing.assert_allclose(r.t, k / fps, rtol=0, atol=1e-12)
    # From the first sample to the last: the last frame within one period before its time.
    assert r.t[-1] <= t[-1] + 1e-12 and r.t[-1] + 1 / fps > t[-1]
    for j in range(4):
        np.testing.assert_allclose(r.state[:, j], np.interp(k / fps, t, e.state[:, j]), atol=1e-12)
        np.testing.assert_allclose(
            r.action[:, j], np.interp(k / fps, t, e.action[:, j]), atol=1e-12
        )
    assert (r.trial, r.candidate, r.score, r.rater, r.posture, r.target) == (
        e.trial, e.candidate, e.score, e.rater, e.posture, e.target,
    )  # fmt: skip


def test_resample_keeps_a_last_sample_that_falls_on_a_frame() -> None:
    # 4.1 s is frame 123 at 30 fps, though 4.1 * 30 is 122.99999999999999 in floats.
    t = [0.0, 1.3, 2.9, 4.1]
    e = episode(t)
    r = resample(e, 30.0)
    assert len(r.t) == 124 and r.t[-1] == pytest.approx(4.1, abs=1e-12)
    np.testing.assert_allclose(r.state[-1], e.state[-1], atol=1e-12)
    np.testing.assert_allclose(r.action[-1], e.action[-1], atol=1e-12)


def test_bad_per_and_bad_fps_raise_value_error_saying_what_is_expected() -> None:
    with pytest.raises(ValueError, match=r"per 'episode': expected one of candidate, trial"):
        episodes_from_messages(session()[0], per="episode")
    e = episode([0.0, 0.1, 0.2])
    for fps in (0.0, -30.0, 1001.0, math.nan, math.inf):
        with pytest.raises(ValueError, match=r"fps .*: expected 0 < fps <= 1000"):
            resample(e, fps)


def test_an_authenticated_scorer_is_the_rater_even_when_its_query_is_recorded_late() -> None:
    """With the remote profile's mutual TLS, the API records each eval query with the sender's
    certificate name: that user rates the candidate, whether the query's record comes before
    or (answered only after the commit) after the ``scored`` event. A refused query, or one
    without a user, names nobody."""
    s = Session()
    s.event(event="started", trial=1, unit=0, target=TARGET_1)  # a live daemon's: no rater
    for h in (1, 2, 3):
        s.command()
        s.run(10)
        s.event(event="candidate", trial=1, h=h, H=3, unit=0)
        query = {"key": "eval", "request": {"trial": 1, "h": h, "score": h}, "ok": True}
        if h == 1:  # recorded before its scored event
            s._put("eval", {**query, "user": "alice"})  # noqa: SLF001
            s.event(event="scored", trial=1, h=h, score=h)
        elif h == 2:  # after: the query's record waited for the commit
            s.event(event="scored", trial=1, h=h, score=h)
            s._put("eval", {**query, "user": "bob"})  # noqa: SLF001
            s._put("eval", {**query, "user": "mallory", "ok": False})  # noqa: SLF001
        else:  # no mutual TLS: no user
            s._put("eval", {**query, "user": None})  # noqa: SLF001
            s.event(event="scored", trial=1, h=h, score=h)
    s.event(event="finished", trial=1, unit=0, best_score=1)
    raters = [e.rater for e in episodes_from_messages(s.messages)]
    assert raters == ["alice", "bob", "unknown"]
