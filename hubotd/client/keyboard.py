"""The keyboard evaluation client of the hand-to-hand trials: the keys a person types, and the
loop that scores the candidates with them (``hubot eval``).

:class:`Keys` reads what the person types: one key 0-9 without Enter on a terminal, or one line
each from a pipe (a script's answers). :func:`score_by_keys` follows the trials
(:class:`~hubotd.client.evaluate.Trials`), prompts for each candidate that awaits a score and
sends the score the person gives (or skips it), until ``q`` or the end of the input; ``r``
replays the candidate's measured hand path in the terminal (:mod:`hubotd.client.replay_view`),
without moving the arm. What it has to say goes to the front end's ``say`` (the command line
writes it to stdout), so the prompts and their order are one for every keyboard front end.
"""

from __future__ import annotations

import os
import select
import termios
import time
from collections import deque
from contextlib import suppress
from typing import Any, Protocol

from hubotd.client.connection import POLL_S
from hubotd.client.evaluate import (
    CHOICE_KEYS,
    SCORE_HELP,
    Candidate,
    Trials,
    describe_event,
    follow,
)
from hubotd.client.replay_view import JointHistory, play, replay_of


class Say(Protocol):
    """Where the loop's lines go: ``text`` then ``end``, shown at once."""

    def __call__(self, text: str, end: str = "\n") -> None: ...


class Keys:
    """What the person types: one key at a time without Enter on a terminal (termios raw
    input: non-canonical, no echo; ISIG is kept, so Ctrl-C still interrupts, and output
    processing too, so lines still end where they should over ssh), else one line at a time.

    A context manager: the terminal's settings are restored on leaving, however the block
    ends (q, Ctrl-C, an error). On a pipe, a line with a score, ``s`` or ``r`` waits until a
    candidate awaits a score (``scoring``), so that ``printf '3\nq\n' | hubot eval`` scores one
    candidate and then quits; a ``q`` line is taken at once.
    """

    def __init__(self, fd: int, tty: bool) -> None:
        self.fd, self.tty = fd, tty
        self._saved: list[Any] | None = None
        self._buffer = b""
        self._lines: deque[str] = deque()
        self.eof = False

    @property
    def how(self) -> str:
        """How to answer, for the first line a client prints."""
        if self.tty:
            return "press 0 (excellent) .. 9 (worst), s to skip, r to replay, q to quit"
        return "one line each: 0 (excellent) .. 9 (worst), s skip, r replay, q quit"

    @property
    def prompt(self) -> str:
        """The prompt after a candidate: on a terminal the key follows on its line."""
        return f"  score {SCORE_HELP}, s skip, r replay, q quit" + (": " if self.tty else "")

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

    def pressed(self, wait: float) -> bool:
        """Whether a key or line has come, waiting up to ``wait`` s for one; it is not taken
        (:meth:`next` returns it), so a key that stops a replay is still the person's answer."""
        if not self._lines:
            self._read(wait)
        return bool(self._lines)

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
    """A score 0-9, a pairwise choice (``a``, ``=``, ``b``), ``s`` (skip) or ``r`` (replay):
    what is only taken while a candidate awaits an answer."""
    return len(key) == 1 and key in "0123456789sSrRaA=bB"


def prompt_for(candidate: Candidate, keys: Keys) -> str:
    """The prompt after ``candidate``: a score's, or a pairwise choice's."""
    if candidate.versus is None:
        return keys.prompt
    return (
        f"  a: candidate {candidate.versus} (A) better, =: the same, b: this one (B) better, "
        "s skip, r replay, q quit" + (": " if keys.tty else "")
    )


def replay(
    candidate: Candidate, history: JointHistory | None, keys: Keys, say: Say, animate: bool
) -> None:
    """Replay ``candidate``'s measured hand path from ``history``: animated at its real speed
    when ``animate`` (a terminal; a key stops it), else its summary in one line. Nothing is
    sent to the daemon: the arm stays where it is."""
    if history is not None:
        history.poll()  # the samples of the display's last moments may have just come
    found = replay_of(candidate, history.samples if history is not None else ())
    if found is None:
        say(f"  nothing to replay: this client did not see candidate {candidate.h}'s display")
        return
    if animate:
        play(found, lambda text: say(text, end=""), keys.pressed)
    say(f"  {found.summary()}")


def score_by_keys(
    trials: Trials,
    keys: Keys,
    pending: Candidate | None,
    say: Say,
    history: JointHistory | None = None,
    animate: bool | None = None,
) -> None:
    """Score the candidates of ``trials`` with the person's ``keys`` (``pending``: the one
    already awaiting a score, from :meth:`Trials.start`) until ``q``, Ctrl-D or the end of a
    script's input; :class:`~hubotd.client.connection.NoDaemon` when the daemon goes away,
    KeyboardInterrupt for a Ctrl-C that arrives as a byte. ``r`` replays the candidate from
    ``history`` (the arm's samples this client saw), animated when ``animate`` (by default on a
    terminal), else as one line."""
    tty = keys.tty
    animate = tty if animate is None else animate
    done: set[tuple[int, int]] = set()
    if pending is None:
        say("waiting for a candidate (a trial starts with: hubot handover X Y Z) ...")
    shown: Candidate | None = None  # the candidate whose prompt is on screen
    while True:
        if history is not None:
            history.poll()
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
            say(prompt_for(pending, keys), end="" if tty else "\n")
            shown = pending
        raw = keys.next(pending is not None, POLL_S)
        if raw is None:
            continue
        key = raw.strip().lower() if raw not in ("\x03", "\x04") else raw
        at_prompt = tty and shown is not None
        if key in ("q", "\x04"):  # q, Ctrl-D on a terminal, or the end of a script
            if at_prompt:
                say("q" if key == "q" else "")
            return
        if key == "\x03":  # Ctrl-C arriving as a byte (ISIG is kept, so hardly ever)
            raise KeyboardInterrupt
        if not key:
            continue  # a blank line, a space
        if not _is_answer(key):
            expected = "a, =, b, s, r or q" if pending and pending.versus else "0-9, s, r or q"
            say(f"{chr(10) if at_prompt else ''}  ignored {raw!r}: expected {expected}")
            if at_prompt and pending is not None:
                say(prompt_for(pending, keys), end="")
            continue
        if pending is None:  # only a terminal's key: a script's waits (Keys.next)
            say(f"  ignored {raw!r}: no candidate is awaiting a score")
            continue
        pairwise = pending.versus is not None
        if key not in "rs" and (key in CHOICE_KEYS) != pairwise:
            # A digit for a pairwise candidate, or a choice for a scored one: the mode decides.
            wanted = (
                f"a (candidate {pending.versus} better), = (the same) or b (this one better)"
                if pairwise
                else f"a score {SCORE_HELP}"
            )
            say(f"{chr(10) if at_prompt else ''}  ignored {raw!r}: this candidate takes {wanted}")
            if at_prompt:
                say(prompt_for(pending, keys), end="")
            continue
        if tty:
            say(key)  # the key, since the terminal does not echo it
        if key == "r":  # the candidate still awaits its score afterwards
            replay(pending, history, keys, say, animate)
            if tty:
                say(prompt_for(pending, keys), end="")
            continue
        done.add(pending.key)
        if key == "s":
            say(
                f"  skipped: no score sent for trial {pending.trial} round {pending.h} "
                "(the daemon aborts the trial when its score timeout runs out)"
            )
        else:
            answer: int | str = CHOICE_KEYS[key] if pairwise else int(key)
            _, words = trials.send(pending.trial, pending.h, answer)
            say(f"  {words}")
        pending = shown = None
        say("waiting for a candidate ...")
