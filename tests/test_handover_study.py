"""``hubotd experiment handover-study``: runs per arm and seed, study.json with t intervals over
seeds, study.png, and a study that continues where it stopped."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from hubotd.experiments.handover_study import parse_arms, parse_seeds, t_interval


def hubotd(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hubotd.cli", *args],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip


def test_the_interval_is_students_t_over_seeds() -> None:
    got = t_interval([1.0, 2.0, 3.0])
    half = 4.303 * 1.0 / math.sqrt(3)  # t(0.975, 2) × sd / √n
    assert got["mean"] == 2.0
    assert got["ci95"] == [round(2.0 - half, 4), round(2.0 + half, 4)]
    assert t_interval([4.0])["ci95"] == [4.0, 4.0]  # one seed: no spread to speak of
    five = t_interval([5.0, 5.5, 6.0, 4.5, 5.0])
    assert five["ci95"][0] < five["mean"] < five["ci95"][1]


def test_seeds_and_arms_are_parsed_or_refused_with_what_was_expected() -> None:
    assert parse_seeds("1-5") == [1, 2, 3, 4, 5]
    assert parse_seeds("3,1-2,3") == [1, 2, 3]
    for bad in ("5-1", "x", "1-", "-2"):
        with pytest.raises(ValueError, match="expected seeds >= 0 like 1-5"):
            parse_seeds(bad)
    assert parse_arms("multi, oracle") == ["multi", "oracle"]
    with pytest.raises(ValueError, match=r"unknown best; expected .* multi, single, frozen"):
        parse_arms("multi,best")


def test_a_small_study_writes_study_json_from_its_runs_and_continues(tmp_path: Path) -> None:
    out = tmp_path / "study"
    args = ("experiment", "handover-study", "--seeds", "1-2", "--trials", "3",
            "--arms", "multi,oracle", "--jobs", "2", "--out", str(out))  # fmt: skip
    done = hubotd(*args)
    assert done.returncode == 0, done.stderr
    study = json.loads((out / "study.json").read_text())
    assert (study["trials"], study["seeds"], study["block_size"]) == (3, [1, 2], 100)
    assert study["person"] == "comfort-field" and list(study["arms"]) == ["multi", "oracle"]
    assert "simulation only" in study["arms"]["oracle"]["bound"]
    assert (out / "study.png").stat().st_size > 10_000
    for arm, data in study["arms"].items():
        (block,) = data["blocks"]
        assert (block["first"], block["last"]) == (1, 3)
        for figure in ("avg_score", "avg_best_score", "avg_evals_to_best"):
            cell = block[figure]
            lo, hi = cell["ci95"]
            assert lo <= cell["mean"] <= hi
            # Each seed's figure is that run's own summary (the same block of 100).
            runs = [
                json.loads((out / arm / f"seed-{s}" / "summary.json").read_text()) for s in (1, 2)
            ]
            assert cell["per_seed"] == [r["blocks"][0][figure] for r in runs]
    # Run again: every run is complete, nothing is recomputed, and study.json is the same.
    before = (out / "study.json").read_bytes()
    again = hubotd(*args)
    assert again.returncode == 0, again.stderr
    assert "4 of 4 runs already done" in again.stderr
    assert (out / "study.json").read_bytes() == before
    # A run directory that is not a complete run is refused, not continued.
    (out / "multi" / "seed-2" / "summary.json").unlink()
    refused = hubotd(*args)
    assert refused.returncode == 2 and "seed-2: an unfinished or different run" in refused.stderr
