"""The command lines: ``hubotd`` (the robot side, :mod:`hubotd.cli.hubotd`) and ``hubot`` (the
client side, over Zenoh only, :mod:`hubotd.cli.hubot`). One module per command group."""

import os
import sys

#: The exit status when stdout's reader went away: what a shell reports for death by SIGPIPE.
EXIT_BROKEN_PIPE = 141


def broken_pipe() -> int:
    """stdout's reader is gone (``| head``): exit quietly, with nothing left to flush."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())  # the interpreter's final flush must not fail
    os.close(devnull)
    return EXIT_BROKEN_PIPE
