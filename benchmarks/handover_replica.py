"""A fast offline replica of the hand-to-hand study, for choosing the learner's parameters.

The real study (``hubotd experiment handover-study``) displays every candidate on the twin
through the Dynamixel driver, which takes most of its wall time. This replica runs the same
``HandoverLoop`` (SOM, FSVFs, IGA, knowledge database on SQLite) and the same synthetic person,
but the daemon is a stand-in that moves the arm at once along the straight joint-space segments
the trajectory executor would follow (rest to rest through every waypoint), sampled every
0.04 rad: the person scores that dense hand path, as the experiment's person scores the one the
twin's encoders measured. A 300-trial run takes about a minute instead of four.

It is how docs/learning.md ("Planner choices") measured each choice; the figures that count are
the study's, through the twin. Override any parameter table field as JSON::

    python benchmarks/handover_replica.py --arms multi,frozen --seeds 1,2 \\
        --iga '{"w_value": 1}' --som '{"neighbourhood_start": 1.5}'

The final line is JSON: per arm, the mean over seeds of each block's ``avg_best_score``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from hubotd.behaviours.handover import ARM_JOINTS, HandoverLoop
from hubotd.config import CONFIG_DIR, load_config, sim_config_path
from hubotd.experiments.handover import PersonOracle, block_summary, scores_by_trial
from hubotd.knowledge.store import KnowledgeStore
from hubotd.planning.kinematics import arm
from hubotd.service.daemon import DaemonState, MoveJoints
from hubotd.sim_backend.persons import load_person_file

#: Joint-space step (rad) between the stand-in's samples of a segment.
STEP_RAD = 0.04


class InstantArm:
    """The daemon as the trial loop sees it, moving the arm at once (see the module)."""

    def __init__(self, joints: dict[str, Any]) -> None:
        self.joints = joints
        self.positions = {n: float(joints[n].safe_position) for n in ARM_JOINTS}
        self.state = DaemonState.RUNNING
        self.buses: list[Any] = []
        self.pending: list[np.ndarray] = []

    def stopped_part_of(self, names: object) -> str:
        return ""

    def submit(self, command: MoveJoints) -> None:
        q = np.array([self.positions[n] for n in ARM_JOINTS])
        self.pending = []
        for waypoint in command.waypoints:
            goal = np.array([waypoint[n] for n in ARM_JOINTS])
            k = max(2, int(np.ceil(np.max(np.abs(goal - q)) / STEP_RAD)))
            self.pending.extend(q + t * (goal - q) for t in np.linspace(0.0, 1.0, k + 1)[1:])
            q = goal


class InstantWaiter:
    """Each look of the trial loop's waiter is one sample of the stand-in's motion."""

    def __init__(self, daemon: InstantArm) -> None:
        self.daemon = daemon

    def wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        while not done():
            if not self.daemon.pending:
                return False
            for name, value in zip(ARM_JOINTS, self.daemon.pending.pop(0), strict=True):
                self.daemon.positions[name] = float(value)
        return True


def run(
    arm_name: str, seed: int, trials: int, person_file: Path, overrides: dict[str, dict[str, Any]]
) -> list[float]:
    """One run's blocks of 100: each block's ``avg_best_score``."""
    config = load_config(sim_config_path())
    iga = dataclasses.replace(config.iga_params(), **overrides.get("iga", {}))
    fsvf = dataclasses.replace(config.fsvf_params(), **overrides.get("fsvf", {}))
    som = dataclasses.replace(config.som_params(), **overrides.get("som", {}))
    trial_params = dataclasses.replace(config.trial_params(), **overrides.get("trials", {}))
    daemon = InstantArm({n: s.config for n, s in config.joints.items()})
    with tempfile.TemporaryDirectory() as tmp:
        store = KnowledgeStore(Path(tmp) / "k.db", robot_id="replica")
        loop = HandoverLoop(
            daemon,  # type: ignore[arg-type]  # the stand-in of the module's docstring
            store,
            iga=iga,
            som=som,
            fsvf=fsvf,
            trials=trial_params,
            seed=seed * 1000 + 2,
            waiter=InstantWaiter(daemon),
            single_fsvf=arm_name == "single",
            freeze_fsvf=arm_name == "frozen",
        )
        person = load_person_file(person_file).build(seed * 1000 + 1)
        chain = arm("r")
        for _ in range(trials):
            posture, hand = person.offer()

            def scorer(
                trial: int,
                h: int,
                traj: np.ndarray,
                path: np.ndarray,
                posture: Any = posture,
                hand: np.ndarray = hand,
            ) -> int | None:
                shown = chain.positions(loop.last_display)
                seen = shown[1:] if len(shown) > 2 else shown
                # The stand-in daemon has no clock: one sample per 20 ms, the 50 Hz loop's.
                t = np.arange(len(seen)) * 0.02
                shown_trial = {"posture": posture, "target": hand, "hand": seen, "t": t,
                               "index": person.asked}  # fmt: skip
                return person.score(shown_trial)

            oracle = PersonOracle(person, posture, hand) if arm_name == "oracle" else None
            loop.run_trial(hand, scorer=scorer, label=posture, value_model=oracle)
        blocks = block_summary(store.trials(), scores_by_trial(store.evaluations()), 100)
        store.close()
    return [float(b["avg_best_score"]) for b in blocks]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--arms", default="multi,single,frozen,oracle")
    ap.add_argument("--seeds", default="1,2")
    ap.add_argument("--trials", type=int, default=300)
    ap.add_argument("--person", type=Path, default=CONFIG_DIR / "people" / "comfort-field.toml")
    for table in ("iga", "fsvf", "som"):
        ap.add_argument(f"--{table}", default="{}", metavar="JSON", help=f"[learning.{table}]")
    ap.add_argument("--trial-params", default="{}", metavar="JSON", help="[learning.trials]")
    args = ap.parse_args(argv)
    overrides = {t: json.loads(getattr(args, t)) for t in ("iga", "fsvf", "som")}
    overrides["trials"] = json.loads(args.trial_params)
    seeds = [int(s) for s in args.seeds.split(",")]
    out: dict[str, list[float]] = {}
    for arm_name in args.arms.split(","):
        started = time.monotonic()
        per_seed = [run(arm_name, s, args.trials, args.person, overrides) for s in seeds]
        out[arm_name] = [round(statistics.fmean(b), 3) for b in zip(*per_seed, strict=True)]
        print(f"{arm_name}: {out[arm_name]} ({time.monotonic() - started:.0f} s)", file=sys.stderr)
    print(json.dumps({"avg_best_score_by_block": out, "seeds": seeds, "trials": args.trials}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
