"""``hubotd experiment``: the command lines of the papers' experiments (see
:mod:`hubotd.experiments`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from hubotd.experiments import handover, handover_study, imitation


def _first_paragraph(doc: str | None) -> str | None:
    return doc.split("\n\n")[0].replace("``", "") if doc else None


def _outputs(
    p: argparse.ArgumentParser, plots: str, progress: str, config: str, db: bool = True
) -> None:
    """The options every experiment shares: where it writes, its database, its robot, and how
    much it writes and says (``plots``, ``progress``, ``config``: their help)."""
    p.add_argument("--out", type=Path, required=True, metavar="DIR", help="output directory")
    if db:
        p.add_argument("--db", type=Path, metavar="FILE", help="knowledge database (default "
                       "DIR/knowledge.db); an existing one is continued")  # fmt: skip
    p.add_argument("--config", type=Path, metavar="FILE", help=config)
    p.add_argument("--no-plots", action="store_true", help=plots)
    p.add_argument("--quiet", action="store_true", help=progress)


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "experiment",
        help="reproduce the papers' experiments on the twin (synthetic people, lockstep)",
        description="Reproduce the seed papers' experiments on the in-process twin.",
    )
    commands = p.add_subparsers(dest="experiment_command", metavar="EXPERIMENT", required=True)
    h = commands.add_parser(
        "handover",
        help="hand-to-hand learning with a synthetic person (seed 2005 §3, Figs 7-15)",
        description=_first_paragraph(handover.__doc__),
    )
    h.add_argument("--trials", type=int, default=300, metavar="N", help="trials (default 300)")
    h.add_argument("--seed", type=int, default=1, metavar="S", help="random seed (default 1)")
    h.add_argument(
        "--arm",
        choices=handover.ARMS,
        help="what learns (default multi): multi is the paper (one FSVF per SOM unit); single "
        "its comparison (one FSVF for every target, no SOM); frozen is multi with the FSVFs "
        "never updated (what they add); oracle plans with the synthetic person's noiseless "
        "score, the bound (simulation only, marked so in the outputs); gp is frozen with a "
        "Gaussian process over whole paths as the GA's value (a departure); memory, random, cmaes "
        "and bo are baselines without FSVF or SOM at the same number of scores (docs/learning.md, "
        "'Baselines')",
    )
    h.add_argument("--single-fsvf", action="store_true", help="the same as --arm single")
    h.add_argument(
        "--evaluation",
        choices=("score", "pairwise"),
        help="what the person is asked (default: the config's [evaluation] mode, score): a "
        "score 0-9 per candidate, or pairwise, which of the last two candidates was better "
        "(the person answers from its own scores; the run is measured by those scores, which "
        "the learner never hears); pairwise goes with the arms multi, single, frozen, oracle",
    )
    h.add_argument(
        "--person",
        type=Path,
        metavar="FILE",
        help="the synthetic person, a TOML file (default config/people/comfort-field.toml; the "
        "hard case is config/people/path-follower.toml; docs/learning.md, 'Synthetic persons', "
        "gives the format); the learner never reads it",
    )
    h.add_argument(
        "--person-draw",
        action="store_true",
        help="draw the person's parameters for this seed from the ranges of its file's [draw] "
        "table, so that no result rests on one hand-picked parameter set",
    )
    _outputs(
        h, "write trials.csv and summary.json only", "no progress bar",
        "robot configuration with its buses on the twin (default config/sim.toml); its "
        "[learning] tables set the SOM, FSVF and GA parameters",
    )  # fmt: skip
    h.add_argument(
        "--target-from",
        choices=handover.TARGET_SOURCES,
        default="truth",
        help="where each trial's target comes from (default truth: the offered point itself); "
        "vision: a simulated person holds the gloved hand out there and the robot finds and "
        "locates it with its head camera (SSGA-1, the depth image, the head's kinematics); "
        "needs --physics pybullet, its default then; summary.json reports target_error_mm",
    )
    h.add_argument(
        "--physics",
        choices=("pybullet", "none"),
        # A handover display needs no contact physics: the emulated servos' own motion model
        # moves the arm as the drivers command it, and a run takes ~25 % less time.
        help="the twin's physics (default none: the emulated servos' own motion model; "
        "pybullet: the full twin, and the default with --target-from vision)",
    )
    h.add_argument(
        "--twin",
        choices=("arm", "robot"),
        help="what the twin emulates: arm (the default with --physics none) is the right arm's "
        "four servos alone, on the same bus, driver and daemon, which displays every candidate "
        "exactly as the whole robot does at a third of the cost per cycle; robot (the default "
        "and the only choice with --physics pybullet) is all 12 servos and both ODrives",
    )
    h.add_argument(
        "--rate-hz",
        type=float,
        metavar="HZ",
        help="control rate of the daemon during the run (default 50: a display at the "
        "joints' speed limits needs no more, and a run takes half the cycles of 100 Hz)",
    )
    h.add_argument(
        "--compare",
        type=Path,
        metavar="DIR",
        help="another run's output directory: its blocks join the Figs 14-15 plot",
    )
    h.add_argument(
        "--record",
        action="store_true",
        help="keep the run as a recording in DIR/recording (MCAP: the trial events with each "
        "trial's posture and rater, every cycle's state/joints with the commanded goals, the "
        "applied commands): what hubotd export lerobot --from DIR turns into a dataset",
    )
    h.add_argument(
        "--camera-fps",
        type=float,
        default=0.0,
        metavar="HZ",
        help="with --record and --physics pybullet: the head camera's frames too, this many a "
        "second of the robot's time (JPEG; the dataset's observation.images.head; default off)",
    )
    h.set_defaults(handler=handover.run_handover)
    _add_study(commands)
    _add_imitation(commands)


def _add_study(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    s = commands.add_parser(
        "handover-study",
        help="the hand-to-hand experiment over seeds and arms, with 95 %% intervals",
        description=_first_paragraph(handover_study.__doc__),
    )
    s.add_argument("--seeds", default="1-5", help="seeds, e.g. 1-5 or 1,2,7 (default 1-5)")
    s.add_argument("--trials", type=int, default=300, metavar="N", help="trials per run (300)")
    s.add_argument(
        "--arms",
        default=",".join(handover_study.DEFAULT_ARMS),
        help="comma-separated arms of --arm (default %(default)s; single is the paper's "
        "comparison)",
    )
    s.add_argument(
        "--block-size", type=int, default=100, metavar="N", help="trials per block (default 100)"
    )
    s.add_argument(
        "--person",
        type=Path,
        metavar="FILE",
        help="one synthetic person file for every run (the same as --persons FILE)",
    )
    s.add_argument(
        "--persons",
        type=Path,
        nargs="+",
        metavar="FILE",
        help="the synthetic persons, each run for every arm and seed under DIR/NAME/ (default: "
        "the shipped " + ", ".join(handover_study.DEFAULT_PERSONS) + ")",
    )
    s.add_argument(
        "--person-draw",
        action="store_true",
        help="each seed draws its person's parameters from the file's [draw] ranges",
    )
    s.add_argument("--jobs", type=int, metavar="N", help="runs at a time (default: cores)")
    s.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="run on the Dask cluster whose scheduler is at ADDRESS (e.g. tcp://127.0.0.1:8786) "
        "instead of --jobs processes here; the workers share this filesystem",
    )
    _outputs(s, "write study.json only", "no progress or table on stderr",
             "robot configuration (sim.toml)", db=False)  # fmt: skip
    s.set_defaults(handler=handover_study.run_study)


def _add_imitation(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = commands.add_parser(
        "imitation",
        help="imitation of a simulated person's gestures (seed 2004 §3, Figs 10-12)",
        description=_first_paragraph(imitation.__doc__),
    )
    p.add_argument("--gestures", type=int, default=40, metavar="N", help="gestures (default 40)")
    p.add_argument("--seed", type=int, default=1, metavar="S", help="random seed (default 1)")
    p.add_argument(
        "--rate-hz", type=float, metavar="HZ", help="control rate during the run (default 50)"
    )
    _outputs(p, "write the CSVs and summary.json only", "no progress bar",
             "robot configuration (sim.toml)")  # fmt: skip
    p.set_defaults(handler=imitation.run_imitation)
