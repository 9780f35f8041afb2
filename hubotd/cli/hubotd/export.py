"""``hubotd export lerobot``: a recording's hand-to-hand candidates as a LeRobotDataset.

The work is :mod:`hubotd.export.lerobot`'s (the format, the mapping of the scores, the atomic
write); this module parses the arguments and prints. Exit codes: 0 written; 2 a bad argument,
a source without a scored trial, a file cut short (without --allow-truncated), an output
directory that is taken, or pyarrow missing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from hubotd.cli import EXIT_OK, EXIT_USAGE, number_arg


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser("export", help="export recordings into formats others learn from")
    kinds = p.add_subparsers(dest="export_command", metavar="FORMAT", required=True)
    lr = kinds.add_parser(
        "lerobot",
        help="a recording's scored hand-to-hand candidates as a LeRobotDataset (v3.0)",
        description=__doc__.split("\n\n")[0] if __doc__ else None,
    )
    lr.add_argument(
        "--from", dest="source", type=Path, required=True, metavar="SRC",
        help="a recording (hubotd run --record DIR, one .mcap file) or an experiment's output "
        "(hubotd experiment handover --record --out DIR)",
    )  # fmt: skip
    lr.add_argument("--out", type=Path, required=True, metavar="DIR", help="a new directory")
    lr.add_argument("--repo-id", default="local/hubotd", help="the dataset's name on a hub")
    lr.add_argument(
        "--fps",
        type=number_arg(int, "a whole number of frames per second, 1..1000", 0, 1000),
        default=30,
        help="frames per second of the dataset (default 30)",
    )
    lr.add_argument(
        "--per", choices=("candidate", "trial"), default="candidate",
        help="one episode per scored candidate (default) or per trial (scored by its best)",
    )  # fmt: skip
    lr.add_argument(
        "--joints", metavar="A,B,...", help="the joints of observation.state and action "
        "(default the right arm: r_shoulder_pitch, r_shoulder_roll, r_shoulder_yaw, r_elbow)",
    )  # fmt: skip
    lr.add_argument(
        "--allow-truncated", action="store_true",
        help="export what a file cut short holds up to its last whole chunk",
    )  # fmt: skip
    lr.set_defaults(handler=export_lerobot)


def export_lerobot(args: argparse.Namespace) -> int:
    from hubotd.export import lerobot

    try:  # before any work: the writer needs it, and a robot's install may lack it
        import pyarrow  # noqa: F401
    except ImportError as exc:
        print(f"hubotd export lerobot: {exc}: pip install 'hubotd[export]'", file=sys.stderr)
        return EXIT_USAGE
    joints = [j.strip() for j in args.joints.split(",")] if args.joints else lerobot.ARM_JOINTS
    start = time.monotonic()
    try:
        result = lerobot.export_recording(
            args.source, args.out, joints=joints, per=args.per, fps=args.fps,
            repo_id=args.repo_id, allow_truncated=args.allow_truncated,
        )  # fmt: skip
    except ValueError as exc:  # SourceError, ExportError: one line each
        print(f"hubotd export lerobot: {exc}", file=sys.stderr)
        return EXIT_USAGE
    wall = time.monotonic() - start
    print(
        f"{result.episodes} episodes, {result.frames} frames ({result.seconds:.0f} s of the "
        f"robot's time) written to {result.out} in {wall:.1f} s; load it with "
        f"LeRobotDataset({args.repo_id!r}, root={str(result.out)!r})"
    )
    return EXIT_OK
