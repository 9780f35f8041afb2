"""``hubot eval``: the keyboard evaluation client of the hand-to-hand trials.

Following the trials and sending the scores are the library's (:mod:`hubotd.client.evaluate`:
the candidate that awaits a score, ``eval --score N``'s scoring without asking), and so is the
keyboard client (:mod:`hubotd.client.keyboard`: the keys the person types, one key 0-9 without
Enter on a terminal or one line each from a pipe, and the loop that prompts and scores); this
module checks the options, reads stdin and prints.
"""

from __future__ import annotations

import argparse
import os
import sys

from hubotd.cli.hubot.connection import EXIT_OK, endpoints, target
from hubotd.client.connection import DaemonError, UsageError
from hubotd.client.evaluate import open_trials, score_next, score_once
from hubotd.client.keyboard import Keys, score_by_keys


def _ignored(exc: DaemonError) -> None:
    """A trial event that cannot be read: said on stderr, and the scoring goes on."""
    print(f"hubot: ignored: {exc}", file=sys.stderr)


def _eval_scripted(args: argparse.Namespace) -> int:
    """``eval --score N``: score the given candidate, or the next ``--count`` ones."""
    if args.trial is not None:
        print(f"eval: {score_once(target(args), args.trial, args.h, args.score)}")
        return EXIT_OK
    with open_trials(target(args), _ignored) as trials:
        for words in score_next(trials, args.score, args.count or 1, args.wait):
            print(f"eval: {words}", flush=True)
    return EXIT_OK


def say(text: str, end: str = "\n") -> None:
    sys.stdout.write(text + end)
    sys.stdout.flush()


def _eval_interactive(args: argparse.Namespace) -> int:
    """``hubot eval``: the keyboard evaluation client (:func:`~hubotd.client.keyboard.score_by_keys`
    over stdin, its lines on stdout)."""
    fd = sys.stdin.fileno()
    with open_trials(target(args), _ignored) as trials, Keys(fd, os.isatty(fd)) as keys:
        pending = trials.start()
        say(f"hubot eval: robot {args.robot_id} at {', '.join(endpoints(args))} ({keys.how})")
        score_by_keys(trials, keys, pending, say)
    return EXIT_OK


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
