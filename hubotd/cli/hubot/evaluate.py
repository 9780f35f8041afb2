"""``hubot eval``: the keyboard evaluation client of the hand-to-hand trials.

Following the trials and sending the scores are the library's (:mod:`hubotd.client.evaluate`:
the candidate that awaits a score, ``eval --score N``'s scoring without asking); this module reads
what the person types, one key 0-9 without Enter on a terminal or one line each from a pipe
(:class:`Keys`), and prints the prompts and answers.
"""

from __future__ import annotations

import argparse
import os
import select
import sys
import termios
import time
from collections import deque
from contextlib import suppress
from typing import Any

from hubotd.cli.hubot.connection import EXIT_OK, endpoints, target
from hubotd.client.connection import POLL_S, DaemonError, UsageError
from hubotd.client.evaluate import (
    SCORE_HELP,
    Candidate,
    describe_event,
    follow,
    open_trials,
    score_next,
    score_once,
)


def _ignored(exc: DaemonError) -> None:
    """A trial event that cannot be read: said on stderr, and the scoring goes on."""
    print(f"hubot: ignored: {exc}", file=sys.stderr)


def _eval_scripted(args: argparse.Namespace) -> int:
    """``eval --score N``: score the given candidate, or the next ``--count`` ones."""
    if args.trial is not None:
        ok, words = score_once(target(args), args.trial, args.h, args.score)
        if not ok:
            raise DaemonError(f"eval: {words}")
        print(f"eval: {words}")
        return EXIT_OK
    with open_trials(target(args), _ignored) as trials:
        for words in score_next(trials, args.score, args.count or 1, args.wait):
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
    with open_trials(target(args), _ignored) as trials, Keys(fd, tty) as keys:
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
