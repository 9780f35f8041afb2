"""What a learning study's arms and persons cost: the wall time per trial of each arm, and what
the oracle pays per planned path for each shipped person.

The full default study (4 persons × 7 arms × 5 seeds × 300 trials) is a few hours on two cores;
this says where the time goes, so that a speed-up is measured against the same run.

1. Per arm, the real ``hubotd experiment handover --arm ARM --trials N --person FILE`` in its own
   process (a fresh output directory each time), minus the same command with ``--trials 0``
   (the start-up), over N: ``trial_wall_s[ARM]``. The baseline is the paper's arm in the same
   run: ``ratio_to_multi[ARM]`` = ``trial_wall_s[ARM] / trial_wall_s["multi"]``.
2. Per shipped person file, the oracle's value of 1,500 planned paths (about what the GA asks
   per candidate) as :class:`hubotd.experiments.handover.PersonOracle` computes it (the batch
   when the person has one), in µs per path: ``oracle_us_per_path[PERSON]``, and whether a
   batch was used (``oracle_batched``).

Nothing passes or fails. The machine's load average at the start is recorded. The last line is a
JSON object with ``trial_wall_s``, ``ratio_to_multi``, ``oracle_us_per_path``,
``oracle_batched``, ``person``, ``trials`` and ``loadavg_at_start``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import json
import os
import subprocess
import tempfile
import time

import numpy as np

from hubotd import resources
from hubotd.experiments.handover import ARMS, PersonOracle
from hubotd.sim_backend.persons import load_person_file

REPO = _HERE.parent


def _run(arm: str, trials: int, person: Path, seed: int) -> float:
    """Wall seconds of one experiment process."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "hubotd.cli.hubotd", "experiment", "handover", "--arm", arm,
               "--trials", str(trials), "--seed", str(seed), "--person", str(person),
               "--out", str(Path(tmp) / "out"), "--no-plots", "--quiet"]  # fmt: skip
        start = time.monotonic()
        subprocess.run(cmd, check=True, cwd=REPO, capture_output=True)
        return time.monotonic() - start


def _oracle_cost(path: Path, paths: int) -> tuple[float, bool]:
    person = load_person_file(path).build(1)
    if not person.has_cost:
        return float("nan"), False
    posture, target = person.offer("standing")
    hands = target + np.random.default_rng(0).normal(0.0, 0.05, (paths, 6, 3))
    batched = person.noiseless_batch(posture, hands[:2], target) is not None
    start = time.perf_counter()
    PersonOracle(person, posture, target).value(hands)
    return 1e6 * (time.perf_counter() - start) / paths, batched


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    ap.add_argument("--arms", default=",".join(ARMS), help="comma-separated arms (default all)")
    ap.add_argument("--trials", type=int, default=10, help="trials per timed run (default 10)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--person", type=Path, default=resources.person_file("comfort-field"))
    ap.add_argument("--paths", type=int, default=1500, help="planned paths per oracle figure")
    args = ap.parse_args(argv)
    load = os.getloadavg()[0]
    arms = [a for a in args.arms.split(",") if a]
    if "multi" not in arms:
        arms.insert(0, "multi")  # the baseline of the ratios
    startup = _run("multi", 0, args.person, args.seed)
    per_trial = {}
    for arm in arms:
        base = startup if arm == "multi" else _run(arm, 0, args.person, args.seed)
        wall = _run(arm, args.trials, args.person, args.seed)
        per_trial[arm] = round((wall - base) / args.trials, 3)
        print(f"{arm}: {per_trial[arm]:.3f} s per trial", file=sys.stderr)
    oracle, batched = {}, {}
    for path in sorted(resources.config_dir().joinpath("people").glob("*.toml")):
        us, used = _oracle_cost(path, args.paths)
        if us == us:  # has a cost
            oracle[path.stem], batched[path.stem] = round(us, 1), used
            print(f"oracle on {path.stem}: {us:.1f} us per path (batch: {used})", file=sys.stderr)
    result = {
        "trial_wall_s": per_trial,
        "ratio_to_multi": {a: round(v / per_trial["multi"], 2) for a, v in per_trial.items()},
        "oracle_us_per_path": oracle,
        "oracle_batched": batched,
        "person": Path(args.person).stem,
        "trials": args.trials,
        "loadavg_at_start": round(load, 2),
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
