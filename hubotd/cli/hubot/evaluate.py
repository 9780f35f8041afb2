"""``hubot eval``: the keyboard evaluation client of the hand-to-hand trials.

Following the trials and sending the scores are the library's (:mod:`hubotd.client.evaluate`:
the candidate that awaits a score, ``eval --score N``'s scoring without asking, the rater's
name and its rule), and so is the keyboard client (:mod:`hubotd.client.keyboard`: the keys the
person types, one key 0-9 without Enter on a terminal or one line each from a pipe, and the loop
that prompts and scores; :mod:`hubotd.client.replay_view`: key ``r``'s replay); this module
checks the options, reads stdin and prints.
"""

from __future__ import annotations

import argparse
import os
import sys

from hubotd.cli.hubot.connection import EXIT_OK, endpoints, target
from hubotd.client.connection import DaemonError, UsageError
from hubotd.client.evaluate import open_trials, parse_rater, score_next, score_once
from hubotd.client.keyboard import Keys, score_by_keys
from hubotd.client.replay_view import open_history

#: The rater of a person's scores when ``--rater`` is not given: set once in a shell profile or
#: a study's session script, it names every score of that person.
RATER_ENV = "HUBOT_RATER"


def rater_of(args: argparse.Namespace) -> str | None:
    """Who scores: ``--rater`` (checked by argparse), else ``$HUBOT_RATER`` (checked here: a
    :class:`UsageError` with the reason), else ``None`` (no name is sent). An empty
    ``HUBOT_RATER=`` is not set, as a shell's way to unset it for one command."""
    if args.rater is not None:
        return str(args.rater)
    value = os.environ.get(RATER_ENV, "")
    if not value:
        return None
    try:
        return parse_rater(value)
    except ValueError as exc:
        raise UsageError(f"eval: {RATER_ENV}: {exc}") from None


def who(rater: str | None) -> str:
    """Who scores, in words: the first thing ``eval`` prints."""
    if rater is not None:
        return f"{rater} scores"
    # What the daemon then stores (docs/api.md, eval): "unknown", or a secured link's user.
    return f"no rater named (--rater NAME or {RATER_ENV})"


def _ignored(exc: DaemonError) -> None:
    """A trial event that cannot be read: said on stderr, and the scoring goes on."""
    print(f"hubot: ignored: {exc}", file=sys.stderr)


def _eval_scripted(args: argparse.Namespace, rater: str | None) -> int:
    """``eval --score N``: score the given candidate, or the next ``--count`` ones."""
    if args.trial is not None:
        try:
            words = score_once(target(args), args.trial, args.h, args.score, rater)
        except DaemonError:
            print(f"eval: {who(rater)}", flush=True)  # the daemon answered: it refused
            raise
        print(f"eval: {who(rater)}")
        print(f"eval: {words}")
        return EXIT_OK
    with open_trials(target(args), _ignored, rater) as trials:
        pending = trials.start()
        print(f"eval: {who(rater)}", flush=True)
        for words in score_next(trials, pending, args.score, args.count or 1, args.wait):
            print(f"eval: {words}", flush=True)
    return EXIT_OK


def say(text: str, end: str = "\n") -> None:
    sys.stdout.write(text + end)
    sys.stdout.flush()


def _eval_interactive(args: argparse.Namespace, rater: str | None) -> int:
    """``hubot eval``: the keyboard evaluation client (:func:`~hubotd.client.keyboard.score_by_keys`
    over stdin, its lines on stdout)."""
    fd = sys.stdin.fileno()
    t = target(args)
    with (
        open_trials(t, _ignored, rater) as trials,
        # Subscribed before the start's round trips, which carry the subscription to the
        # daemon too: the samples of the next display are this client's to replay.
        open_history(t, trials.session) as history,
        Keys(fd, os.isatty(fd)) as keys,
    ):
        pending = trials.start()
        at = ", ".join(endpoints(args))
        say(f"hubot eval: {who(rater)}; robot {args.robot_id} at {at} ({keys.how})")
        # Animated only where the frames land on a terminal too (not `hubot eval | tee log`).
        animate = keys.tty and sys.stdout.isatty()
        score_by_keys(trials, keys, pending, say, history, animate)
    return EXIT_OK


def cmd_eval(args: argparse.Namespace) -> int:
    if (args.trial is None) != (args.h is None):
        raise UsageError("eval: --trial and --h go together (or leave both out)")
    rater = rater_of(args)
    if args.score is None:
        if args.trial is not None or args.count is not None:
            raise UsageError("eval: --trial, --h and --count go with --score N")
        return _eval_interactive(args, rater)
    if args.trial is not None and args.count is not None:
        raise UsageError("eval: --count waits for candidates; it does not go with --trial/--h")
    return _eval_scripted(args, rater)
