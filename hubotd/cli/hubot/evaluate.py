"""``hubot eval``: the evaluation client of the hand-to-hand trials.

It follows ``trial/events`` and the liveliness token of one robot (:class:`_Trials`), keeps the
candidate that awaits a score (:func:`follow`), and sends the person's score through ``eval``.
Interactively it reads one key 0-9 without Enter on a terminal, or one line each from a pipe
(:class:`Keys`); ``eval --score N`` scores the given candidate, or the next ones, without asking.
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import termios
import time
from collections import deque
from collections.abc import Iterator, Mapping
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from typing import Any

import zenoh

from hubotd.cli.hubot.connection import (
    EXIT_OK,
    POLL_S,
    TOKEN_GRACE_S,
    DaemonError,
    NoDaemon,
    UsageError,
    ask,
    decode,
    endpoints,
    open_session,
    robot_key,
)

#: The least time ``eval`` waits for its reply: the daemon answers only once the score is
#: committed (before the arm moves back to its start), and gives up itself after 5 s.
_EVAL_REPLY_S = 8.0

#: The scores, in words: the prompt and the help of ``--score``.
SCORE_HELP = "0 (excellent) .. 9 (worst)"


@dataclass(frozen=True)
class Candidate:
    """A candidate awaiting a score: the trial, the round ``h`` of ``H`` (``None``: not known
    when it came from ``knowledge/stats``) and the trial's SOM unit."""

    trial: int
    h: int
    H: int | None = None
    unit: int | None = None

    @property
    def key(self) -> tuple[int, int]:
        return (self.trial, self.h)

    def describe(self) -> str:
        of = f"/{self.H}" if self.H is not None else ""
        unit = f" (SOM unit {self.unit})" if self.unit is not None else ""
        return (
            f"trial {self.trial}, round {self.h}{of}{unit}: the right arm holds out "
            f"candidate {self.h}; how good is this hand-over?"
        )


def _int(value: Any) -> int | None:
    return value if isinstance(value, int) and not isinstance(value, bool) else None


def _is_number(value: Any) -> bool:
    """A JSON number, not a bool: what ``status`` prints as a number rather than ``-``."""
    return not isinstance(value, bool) and isinstance(value, int | float)


def candidate_of(event: Mapping[str, Any]) -> Candidate | None:
    """The candidate of a ``trial/events`` event awaiting a score, or ``None``."""
    if event.get("event") != "candidate" or event.get("awaiting_score") is not True:
        return None
    trial, h = _int(event.get("trial")), _int(event.get("h"))
    if trial is None or h is None:
        return None
    return Candidate(trial, h, _int(event.get("H")), _int(event.get("unit")))


def describe_event(event: Mapping[str, Any]) -> str | None:
    """One line for a trial event (``None`` for a candidate, which gets its own prompt)."""
    kind, trial = event.get("event"), event.get("trial")
    if kind == "started":
        target = event.get("target")
        where = ""
        if isinstance(target, list) and all(_is_number(v) for v in target):
            where = " at (" + ", ".join(format(v, ".2f") for v in target) + ") m"
        return f"trial {trial} started: a hand-over{where}, SOM unit {event.get('unit')}"
    if kind == "scored":
        return f"trial {trial}, round {event.get('h')}: score {event.get('score')} committed"
    if kind == "finished":
        best = event.get("best_score")
        return f"trial {trial} finished: best score {'none' if best is None else best}"
    if kind == "aborted":
        # The daemon says why when it knows (the arm stopped, the database refused the write);
        # an event without a reason is the score timeout.
        why = event.get("reason") or "no score came in time (the daemon's score timeout)"
        return f"trial {trial} aborted at round {event.get('h')}: {why}"
    return None


def refusal(error: str) -> str:
    """The daemon's refusal of a score in words: what kind, then its own text."""
    error = error.removeprefix("eval: ")
    for word, kind in (("stale", "stale trial"), ("out of range", "out of range")):
        if word in error:
            return f"refused ({kind}): {error}"
    if "busy" in error:
        return f"refused (busy, retry): {error}"
    return f"refused: {error}"


def _send(
    session: zenoh.Session, args: argparse.Namespace, trial: int, h: int, score: int
) -> tuple[bool, str]:
    """Send a score: (accepted, the answer in words). :class:`NoDaemon` when none comes.

    The daemon answers once the score is committed to its database, so the wait is longer than
    for a command (at least ``_EVAL_REPLY_S``)."""
    try:
        answer = ask(
            session,
            args,
            "eval",
            {"trial": trial, "h": h, "score": score},
            max(args.timeout, _EVAL_REPLY_S),
        )
    except DaemonError as exc:
        return False, refusal(str(exc))
    return True, (
        f"accepted: trial {answer.get('trial')} round {answer.get('h')} "
        f"score {answer.get('score')} (committed)"
    )


@dataclass
class _Trials:
    """``trial/events`` and the ``alive`` token of one robot, and scores sent through ``eval``.

    The daemon's presence is its liveliness token, not ``knowledge/stats``: the remote profile
    lets an evaluator see the token, read the events and score, but not read the knowledge."""

    args: argparse.Namespace
    session: zenoh.Session
    events: Any = field(init=False)
    alive_sub: Any = field(init=False)
    gone: bool = False

    def __post_init__(self) -> None:
        self.events = self.session.declare_subscriber(
            robot_key(self.args, "trial/events"), zenoh.handlers.FifoChannel(256)
        )
        self.alive_sub = self.session.liveliness().declare_subscriber(
            robot_key(self.args, "alive"), zenoh.handlers.FifoChannel(16), history=True
        )

    def start(self) -> Candidate | None:
        """Check the daemon is there (:class:`NoDaemon`); a candidate already waiting, if the
        knowledge says so. The round trips also carry the subscription to the daemon first."""
        token = self.session.liveliness().get(
            robot_key(self.args, "alive"), timeout=self.args.timeout
        )
        alive = next(iter(token), None) is not None
        # As in ``status``: the subscriber's history may still bring the token, a short grace.
        deadline = time.monotonic() + TOKEN_GRACE_S
        while not alive and time.monotonic() < deadline:
            while (sample := self.alive_sub.try_recv()) is not None:
                alive = sample.kind != zenoh.SampleKind.DELETE
            if not alive:
                time.sleep(POLL_S)
        if not alive:
            raise NoDaemon(f"no liveliness token {robot_key(self.args, 'alive')}")
        try:
            stats = ask(self.session, self.args, "knowledge/stats", {})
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
                print(f"hubot: ignored: {exc}", file=sys.stderr)
        while (sample := self.alive_sub.try_recv()) is not None:
            if sample.kind == zenoh.SampleKind.DELETE:
                self.gone = True
        return out

    def gone_error(self) -> NoDaemon:
        return NoDaemon(f"the liveliness token {robot_key(self.args, 'alive')} was withdrawn")

    def send(self, trial: int, h: int, score: int) -> tuple[bool, str]:
        return _send(self.session, self.args, trial, h, score)

    def close(self) -> None:
        for sub in (self.events, self.alive_sub):
            with suppress(zenoh.ZError):
                sub.undeclare()


@contextmanager
def _trials(args: argparse.Namespace) -> Iterator[_Trials]:
    with open_session(args) as session:
        trials = _Trials(args, session)
        try:
            yield trials
        finally:
            trials.close()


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


def _eval_scripted(args: argparse.Namespace) -> int:
    """``eval --score N``: score the given candidate, or the next ``--count`` ones."""
    if args.trial is not None:
        with open_session(args) as session:
            ok, words = _send(session, args, args.trial, args.h, args.score)
        if not ok:
            raise DaemonError(f"eval: {words}")
        print(f"eval: {words}")
        return EXIT_OK
    done: set[tuple[int, int]] = set()
    with _trials(args) as trials:
        pending = trials.start()
        for _ in range(args.count or 1):
            deadline = time.monotonic() + args.wait
            while True:
                for event in trials.poll():
                    pending = follow(pending, event, done)
                if pending is not None:
                    break
                if trials.gone:
                    raise trials.gone_error()
                if time.monotonic() >= deadline:
                    raise DaemonError(
                        f"eval: no candidate awaited a score within --wait {args.wait:g} s "
                        "(a trial starts with: hubot handover X Y Z)"
                    )
                time.sleep(POLL_S)
            done.add(pending.key)
            ok, words = trials.send(pending.trial, pending.h, args.score)
            pending = None
            if not ok:
                raise DaemonError(f"eval: {words}")
            print(f"eval: {words}", flush=True)
    return EXIT_OK


class Keys:
    """What the person types: one key at a time without Enter on a terminal (termios raw
    input: non-canonical, no echo; ISIG is kept, so Ctrl-C still interrupts, and output
    processing too, so lines still end where they should over ssh), else one line at a time.

    A context manager: the terminal's settings are restored on leaving, however the block
    ends (q, Ctrl-C, an error). On a pipe, a line with a score or ``s`` waits until a candidate
    awaits a score (``scoring``), so that ``printf '3\nq\n' | hubot eval`` scores one candidate
    and then quits; a ``q`` line is taken at once.
    """

    def __init__(self, fd: int, tty: bool) -> None:
        self.fd, self.tty = fd, tty
        self._saved: list[Any] | None = None
        self._buffer = b""
        self._lines: deque[str] = deque()
        self.eof = False

    def __enter__(self) -> Keys:
        if self.tty:
            self._saved = termios.tcgetattr(self.fd)
            raw = termios.tcgetattr(self.fd)
            raw[3] &= ~(termios.ICANON | termios.ECHO)  # lflag: key by key, not echoed
            raw[6][termios.VMIN], raw[6][termios.VTIME] = 1, 0
            termios.tcsetattr(self.fd, termios.TCSADRAIN, raw)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None:  # always, also on Ctrl-C and on errors
            termios.tcsetattr(self.fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def discard_typeahead(self) -> None:
        """Forget keys pressed before the prompt: a score is for what the person has seen."""
        if self.tty:
            with suppress(termios.error):
                termios.tcflush(self.fd, termios.TCIFLUSH)

    def _read(self, wait: float) -> None:
        if self.eof:
            time.sleep(wait)
            return
        ready, _, _ = select.select([self.fd], [], [], wait)
        if not ready:
            return
        chunk = os.read(self.fd, 256)
        if not chunk:
            self.eof = True
        if self.tty:
            self._lines.extend(chunk.decode("utf-8", errors="replace"))
            return
        self._buffer += chunk
        *lines, self._buffer = self._buffer.split(b"\n")
        if self.eof and self._buffer:
            lines.append(self._buffer)
            self._buffer = b""
        self._lines.extend(line.decode("utf-8", errors="replace").strip() for line in lines)

    def next(self, scoring: bool, wait: float) -> str | None:
        """The next key or line (stripped), ``"\\x04"`` at the end of the input, else ``None``."""
        if not self._lines:
            self._read(wait)
        if self._lines:
            head = self._lines[0]
            if not self.tty and not scoring and _is_answer(head):
                return None  # a script's next answer: it waits for its candidate
            self._lines.popleft()
            return head
        return "\x04" if self.eof else None


def _is_answer(key: str) -> bool:
    """A score 0-9 or ``s`` (skip): what is only taken while a candidate awaits a score."""
    return len(key) == 1 and key in "0123456789sS"


def say(text: str, end: str = "\n") -> None:
    sys.stdout.write(text + end)
    sys.stdout.flush()


def _eval_interactive(args: argparse.Namespace) -> int:
    """``hubot eval``: the keyboard evaluation client."""
    fd = sys.stdin.fileno()
    tty = os.isatty(fd)
    how = (
        "press 0 (excellent) .. 9 (worst), s to skip, q to quit"
        if tty
        else "one line each: 0 (excellent) .. 9 (worst), s skip, q quit"
    )
    prompt = f"  score {SCORE_HELP}, s skip, q quit" + (": " if tty else "")
    done: set[tuple[int, int]] = set()
    with _trials(args) as trials, Keys(fd, tty) as keys:
        pending = trials.start()
        say(f"hubot eval: robot {args.robot_id} at {', '.join(endpoints(args))} ({how})")
        if pending is None:
            say("waiting for a candidate (a trial starts with: hubot handover X Y Z) ...")
        shown: Candidate | None = None  # the candidate whose prompt is on screen
        while True:
            for event in trials.poll():
                pending = follow(pending, event, done)
                words = describe_event(event)
                if words is not None:
                    if shown is not None and tty:
                        say("")  # off the prompt's line
                    say(words)
                    shown = None  # a candidate still pending is prompted for again below
            if trials.gone:
                say("")
                raise trials.gone_error()
            if pending is not None and (shown is None or shown.key != pending.key):
                # Keys pressed before the prompt are forgotten (a score is for what the person
                # has seen), so the flush comes before the prompt is printed: after it, a key
                # pressed at once could be flushed too (a prompt answered quickly, or on a loaded
                # machine, was lost that way).
                keys.discard_typeahead()
                say(pending.describe())
                say(prompt, end="" if tty else "\n")
                shown = pending
            raw = keys.next(pending is not None, POLL_S)
            if raw is None:
                continue
            key = raw.strip().lower() if raw not in ("\x03", "\x04") else raw
            at_prompt = tty and shown is not None
            if key in ("q", "\x04"):  # q, Ctrl-D on a terminal, or the end of a script
                if at_prompt:
                    say("q" if key == "q" else "")
                return EXIT_OK
            if key == "\x03":  # Ctrl-C arriving as a byte (ISIG is kept, so hardly ever)
                raise KeyboardInterrupt
            if not key:
                continue  # a blank line, a space
            if not _is_answer(key):
                say(f"{chr(10) if at_prompt else ''}  ignored {raw!r}: expected 0-9, s or q")
                if at_prompt:
                    say(prompt, end="")
                continue
            if pending is None:  # only a terminal's key: a script's waits (Keys.next)
                say(f"  ignored {raw!r}: no candidate is awaiting a score")
                continue
            if tty:
                say(key)  # the key, since the terminal does not echo it
            done.add(pending.key)
            if key == "s":
                say(
                    f"  skipped: no score sent for trial {pending.trial} round {pending.h} "
                    "(the daemon aborts the trial when its score timeout runs out)"
                )
            else:
                _, words = trials.send(pending.trial, pending.h, int(key))
                say(f"  {words}")
            pending = shown = None
            say("waiting for a candidate ...")


def cmd_eval(args: argparse.Namespace) -> int:
    if (args.trial is None) != (args.h is None):
        raise UsageError("eval: --trial and --h go together (or leave both out)")
    if args.score is None:
        if args.trial is not None or args.count is not None:
            raise UsageError("eval: --trial, --h and --count go with --score N")
        return _eval_interactive(args)
    if args.trial is not None and args.count is not None:
        raise UsageError("eval: --count waits for candidates; it does not go with --trial/--h")
    return _eval_scripted(args)
