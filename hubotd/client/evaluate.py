"""Scoring the hand-to-hand trials' candidates: what an evaluation client does, whatever asks
the person (a keyboard, a script, a page).

:class:`Trials` follows ``trial/events`` and the liveliness token of one robot, :func:`follow`
keeps the candidate that awaits a score, and :meth:`Trials.send` sends the person's score through
``eval``, in the name of the client's rater (:func:`parse_rater`); :func:`score_next` scores the
next candidates with one score, without asking, and :func:`score_once` a given one. The events
and the daemon's refusals come in words (:func:`describe_event`, :func:`refusal`).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import Any

import zenoh

# The rater rule is the daemon's own (pure Python, no numpy): the client refuses, before anything
# is sent, exactly the names the daemon would, with the same words.
from hubotd.client.connection import (
    POLL_S,
    TOKEN_GRACE_S,
    DaemonError,
    NoDaemon,
    Target,
    ask,
    decode,
    open_session,
)
from hubotd.knowledge.raters import UNKNOWN, check_rater

# Sessions come from hubotd.client.connection.open_session (loopback_config): multicast and
# gossip scouting off, 127.0.0.1 endpoints unless the user configures otherwise (the network rule).

#: The least time a score waits for its reply: the daemon answers only once the score is
#: committed (before the arm moves back to its start), and gives up itself after 5 s.
EVAL_REPLY_S = 8.0

#: The scores, in words: for prompts and help texts.
SCORE_HELP = "0 (excellent) .. 9 (worst)"


def parse_score(text: str) -> int:
    """A score as a person types it, a whole number 0..9; ValueError in words."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 9:
        raise ValueError(f"{text!r}: expected a score {SCORE_HELP}")
    return value


def parse_rater(text: str) -> str:
    """A rater's name as a person types it, trimmed; ValueError in the daemon's words for one it
    would refuse (empty, longer than 64 characters, a control character)."""
    return check_rater(text)


@dataclass(frozen=True)
class Candidate:
    """A candidate awaiting a score: the trial, the round ``h`` of ``H``, the trial's SOM unit,
    how many raters it waits for (``panel``) and when the arm displayed it (``display``: [start,
    end] on the daemon's monotonic clock, the ``t`` of ``state/joints``). All but the trial and
    the round are ``None`` when it came from ``knowledge/stats``, which says no more."""

    trial: int
    h: int
    H: int | None = None
    unit: int | None = None
    panel: int | None = None
    display: tuple[float, float] | None = None
    #: Pairwise mode: the candidate this one (B) is compared with (A); None: a score 0-9.
    versus: int | None = None

    @property
    def key(self) -> tuple[int, int]:
        return (self.trial, self.h)

    def describe(self) -> str:
        of = f"/{self.H}" if self.H is not None else ""
        unit = f" (SOM unit {self.unit})" if self.unit is not None else ""
        panel = f" (each of {self.panel} raters scores it)" if (self.panel or 1) > 1 else ""
        if self.versus is not None:
            return (
                f"trial {self.trial}, round {self.h}{of}{unit}: the right arm holds out "
                f"candidate {self.h} (B); was it better than candidate {self.versus} (A)?{panel}"
            )
        return (
            f"trial {self.trial}, round {self.h}{of}{unit}: the right arm holds out "
            f"candidate {self.h}; how good is this hand-over?{panel}"
        )


def _int(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _is_number(value: Any) -> bool:
    """A JSON number, not a bool: what ``status`` prints as a number rather than ``-``."""
    return not isinstance(value, bool) and isinstance(value, int | float)


def _display(value: Any) -> tuple[float, float] | None:
    """A ``display`` window, [start, end] in s with start <= end, or ``None``."""
    if not isinstance(value, list) or len(value) != 2 or not all(_is_number(v) for v in value):
        return None
    start, end = float(value[0]), float(value[1])
    if not (math.isfinite(start) and math.isfinite(end) and start <= end):
        return None
    return (start, end)


def candidate_of(event: Mapping[str, Any]) -> Candidate | None:
    """The candidate of a ``trial/events`` event awaiting a score (or in pairwise mode a
    choice against ``versus``), or ``None``."""
    if event.get("event") != "candidate":
        return None
    choice = event.get("awaiting_choice") is True
    if event.get("awaiting_score") is not True and not choice:
        return None
    trial, h = _int(event.get("trial")), _int(event.get("h"))
    versus = _int(event.get("versus")) if choice else None
    if trial is None or h is None or (choice and versus is None):
        return None
    return Candidate(
        trial, h, _int(event.get("H")), _int(event.get("unit")), _int(event.get("panel")),
        _display(event.get("display")), versus,
    )  # fmt: skip


def score_text(value: Any) -> str:
    """A score as the events give it: an integer as such, a panel's mean to two decimals at
    most (4.5, 3.33), anything else as it came."""
    if not _is_number(value) or not math.isfinite(value):
        return str(value)
    if value == int(value):
        return str(int(value))
    return f"{value:.2f}".rstrip("0")


def _name(value: Any) -> str:
    """A rater's name from an event, shown as it is when the daemon's rule would take it (else
    quoted, so that nothing an event carries can write escape codes on a terminal)."""
    try:
        return check_rater(value)
    except ValueError:
        return repr(value)


def _raters(value: Any) -> list[str] | None:
    return [_name(v) for v in value] if isinstance(value, list) else None


def describe_event(event: Mapping[str, Any]) -> str | None:
    """One line for a trial event (``None`` for a candidate, which gets its own prompt)."""
    kind, trial = event.get("event"), event.get("trial")
    if kind == "started":
        target = event.get("target")
        where = ""
        if isinstance(target, list) and all(_is_number(v) for v in target):
            where = " at (" + ", ".join(format(v, ".2f") for v in target) + ") m"
        return f"trial {trial} started: a hand-over{where}, SOM unit {event.get('unit')}"
    if kind == "rated":
        # A panel member's score is in; the candidate waits for the others.
        raters, panel = _raters(event.get("raters")), _int(event.get("panel"))
        waiting = "waiting for more raters"
        if raters is not None and panel is not None and panel > len(raters):
            waiting = f"waiting for {panel - len(raters)} more of {panel}"
        rater = _name(event.get("rater"))
        return f"trial {trial}, round {event.get('h')}: {rater} scored; {waiting}"
    if kind == "scored":
        raters = _raters(event.get("raters"))
        who = ""
        if raters is not None and len(raters) == 1:
            who = f" (rater {raters[0]})"
        elif raters:
            who = f" (the mean of {len(raters)} raters: {', '.join(raters)})"
        score = score_text(event.get("score"))
        return f"trial {trial}, round {event.get('h')}: score {score} committed{who}"
    if kind == "candidate" and event.get("awaiting_choice") is False:
        # Pairwise mode: a trial's first candidate is only shown; the next is compared with it.
        return (
            f"trial {trial}, round {event.get('h')}: shown; the next candidate is compared with it"
        )
    if kind == "finished":
        best = event.get("best_score")
        return f"trial {trial} finished: best score {'none' if best is None else score_text(best)}"
    if kind == "aborted":
        # The daemon says why when it knows (the arm stopped, the database refused the write);
        # an event without a reason is the score timeout.
        why = event.get("reason") or "no score came in time (the daemon's score timeout)"
        return f"trial {trial} aborted at round {event.get('h')}: {why}"
    return None


#: The daemon's refusal of a repeated score: a rater's name may hold any printable text, so the
#: kind is read from the message's shape, not from a word that a name could hold too.
_REPEATED = re.compile(r"rater .+ already scored trial \d+ candidate \d+: .*", re.S)


def refusal(error: str) -> str:
    """The daemon's refusal of a score in words: what kind, then its own text."""
    error = error.removeprefix("eval: ")
    if _REPEATED.fullmatch(error):
        return f"refused (already scored): {error}"
    if error.startswith("stale"):
        return f"refused (stale trial): {error}"
    if "out of range" in error:
        return f"refused (out of range): {error}"
    if error.startswith("busy"):
        return f"refused (busy, retry): {error}"
    return f"refused: {error}"


#: A pairwise answer as a person types it: the key, and the choice the daemon takes.
CHOICE_KEYS = {"a": "a", "=": "same", "b": "b"}


def send_score(
    session: zenoh.Session,
    target: Target,
    trial: int,
    h: int,
    score: int | str,
    rater: str | None = None,
) -> tuple[bool, str]:
    """Send ``rater``'s score, or in pairwise mode a choice "a", "same" or "b" (``rater``
    ``None``: no name, the daemon stores "unknown" or the link's user): (accepted, the answer in
    words). :class:`NoDaemon` when none comes.

    The daemon answers once the score is committed to its database, so the wait is longer than
    for a command (at least :data:`EVAL_REPLY_S`)."""
    answer_key = "choice" if isinstance(score, str) else "score"
    payload: dict[str, Any] = {"trial": trial, "h": h, answer_key: score}
    if rater is not None:
        payload["rater"] = rater
    try:
        answer = ask(session, target, "eval", payload, max(target.timeout, EVAL_REPLY_S))
    except DaemonError as exc:
        return False, refusal(str(exc))
    # Who the daemon stored it as: the name sent, or on a secured link the link's user.
    who = answer.get("rater")
    by = f" by {_name(who)}" if who is not None and who != UNKNOWN else ""
    return True, (
        f"accepted: trial {answer.get('trial')} round {answer.get('h')} "
        f"{answer_key} {answer.get(answer_key)}{by} (committed)"
    )


def score_once(target: Target, trial: int, h: int, score: int, rater: str | None = None) -> str:
    """:func:`send_score` for the candidate ``(trial, h)`` on a session of its own: the accepted
    answer in words; :class:`DaemonError` with the refusal, as :func:`score_next`."""
    with open_session(target) as session:
        ok, words = send_score(session, target, trial, h, score, rater)
    if not ok:
        raise DaemonError(f"eval: {words}")
    return words


def follow(
    pending: Candidate | None, event: Mapping[str, Any], done: set[tuple[int, int]]
) -> Candidate | None:
    """The candidate awaiting a score after ``event``: a new one, or none once it is settled."""
    new = candidate_of(event)
    if new is not None:
        if new.key in done:
            return pending
        if pending is not None and pending.key == new.key:  # known from the stats: now with H
            return new
        return new
    if pending is not None and event.get("trial") == pending.trial:
        kind = event.get("event")
        if kind in ("finished", "aborted") or (kind == "scored" and event.get("h") == pending.h):
            return None
    return pending


def _ignore(_exc: DaemonError) -> None:
    """The default of :attr:`Trials.on_ignored`: a bad event is dropped without a word."""


@dataclass
class Trials:
    """``trial/events`` and the ``alive`` token of one robot, and scores sent through ``eval``.

    The daemon's presence is its liveliness token, not ``knowledge/stats``: the remote profile
    lets an evaluator see the token, read the events and score, but not read the knowledge.
    ``on_ignored`` is told of each event that cannot be read (it is dropped); ``rater`` is who
    the scores are sent as (``None``: no name, :func:`send_score`)."""

    target: Target
    session: zenoh.Session
    on_ignored: Callable[[DaemonError], None] = _ignore
    rater: str | None = None
    events: Any = field(init=False)
    alive_sub: Any = field(init=False)
    gone: bool = False

    def __post_init__(self) -> None:
        self.events = self.session.declare_subscriber(
            self.target.key("trial/events"), zenoh.handlers.FifoChannel(256)
        )
        self.alive_sub = self.session.liveliness().declare_subscriber(
            self.target.key("alive"), zenoh.handlers.FifoChannel(16), history=True
        )

    def start(self) -> Candidate | None:
        """Check the daemon is there (:class:`NoDaemon`); a candidate already waiting, if the
        knowledge says so. The round trips also carry the subscription to the daemon first."""
        token = self.session.liveliness().get(self.target.key("alive"), timeout=self.target.timeout)
        alive = next(iter(token), None) is not None
        # As in ``status``: the subscriber's history may still bring the token, a short grace.
        deadline = time.monotonic() + TOKEN_GRACE_S
        while not alive and time.monotonic() < deadline:
            while (sample := self.alive_sub.try_recv()) is not None:
                alive = sample.kind != zenoh.SampleKind.DELETE
            if not alive:
                time.sleep(POLL_S)
        if not alive:
            raise NoDaemon(f"no liveliness token {self.target.key('alive')}")
        try:
            stats = ask(self.session, self.target, "knowledge/stats", {})
        except (DaemonError, NoDaemon):  # no trial loop, or the ACL denies it: events only
            return None
        awaiting = stats.get("awaiting")
        if isinstance(awaiting, list) and len(awaiting) == 2:
            trial, h = _int(awaiting[0]), _int(awaiting[1])
            if trial is not None and h is not None:
                return Candidate(trial, h)
        return None

    def poll(self) -> list[dict[str, Any]]:
        """The trial events received since the last poll, oldest first; updates :attr:`gone`."""
        out = []
        while (sample := self.events.try_recv()) is not None:
            try:
                out.append(decode(sample.payload.to_bytes(), "trial/events"))
            except DaemonError as exc:  # one bad event is not worth stopping the scoring for
                self.on_ignored(exc)
        while (sample := self.alive_sub.try_recv()) is not None:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.gone = True
        return out

    def gone_error(self) -> NoDaemon:
        return NoDaemon(f"the liveliness token {self.target.key('alive')} was withdrawn")

    def send(self, trial: int, h: int, score: int | str) -> tuple[bool, str]:
        return send_score(self.session, self.target, trial, h, score, self.rater)

    def wait_candidate(
        self, pending: Candidate | None, done: set[tuple[int, int]], wait: float
    ) -> Candidate:
        """The candidate awaiting a score, ``pending`` or the next one the events bring within
        ``wait`` s and not in ``done``: :class:`DaemonError` when none comes, :class:`NoDaemon`
        when the daemon goes away."""
        deadline = time.monotonic() + wait
        while True:
            for event in self.poll():
                pending = follow(pending, event, done)
            if pending is not None:
                return pending
            if self.gone:
                raise self.gone_error()
            if time.monotonic() >= deadline:
                raise DaemonError(
                    f"eval: no candidate awaited a score within --wait {wait:g} s "
                    "(a trial starts with: hubot handover X Y Z)"
                )
            time.sleep(POLL_S)

    def close(self) -> None:
        for sub in (self.events, self.alive_sub):
            with suppress(zenoh.ZError):
                sub.undeclare()


@contextmanager
def open_trials(
    target: Target,
    on_ignored: Callable[[DaemonError], None] = _ignore,
    rater: str | None = None,
) -> Iterator[Trials]:
    """:class:`Trials` of ``target`` scoring as ``rater``, on a session of its own, both closed
    however the block ends."""
    with open_session(target) as session:
        trials = Trials(target, session, on_ignored, rater)
        try:
            yield trials
        finally:
            trials.close()


def score_next(
    trials: Trials, pending: Candidate | None, score: int, count: int = 1, wait: float = 30.0
) -> Iterator[str]:
    """Score the next ``count`` candidates with ``score``, ``pending`` first (the one already
    awaiting a score, from :meth:`Trials.start`), each waited for up to ``wait`` s
    (:meth:`Trials.wait_candidate`): each accepted answer in words as it comes;
    :class:`DaemonError` with the refusal when one is refused."""
    done: set[tuple[int, int]] = set()
    for _ in range(count):
        pending = trials.wait_candidate(pending, done, wait)
        done.add(pending.key)
        ok, words = trials.send(pending.trial, pending.h, score)
        pending = None
        if not ok:
            raise DaemonError(f"eval: {words}")
        yield words
