"""``hubotd experiment handover-study``: runs per arm and seed, study.json with t intervals over
seeds, study.png, and a study that continues where it stopped."""

from __future__ import annotations

import json
import math
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from hubotd.experiments.handover_study import parse_arms, parse_seeds, t_interval

PEOPLE = Path(__file__).resolve().parents[1] / "config" / "people"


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
            "--arms", "multi,oracle", "--person", str(PEOPLE / "comfort-field.toml"),
            "--jobs", "2", "--out", str(out))  # fmt: skip
    done = hubotd(*args)
    assert done.returncode == 0, done.stderr
    study = json.loads((out / "study.json").read_text())
    assert (study["trials"], study["seeds"], study["block_size"]) == (3, [1, 2], 100)
    (person,) = study["persons"]
    result = study["persons"]["comfort-field"]
    assert person == "comfort-field" and list(result["arms"]) == ["multi", "oracle"]
    assert "simulation only" in result["arms"]["oracle"]["bound"]
    assert "gap" not in result  # no frozen control: nothing to measure the gap against
    assert (out / "study.png").stat().st_size > 10_000
    for arm, data in result["arms"].items():
        (block,) = data["blocks"]
        assert (block["first"], block["last"]) == (1, 3)
        runs = [
            json.loads((out / person / arm / f"seed-{s}" / "summary.json").read_text())
            for s in (1, 2)
        ]
        for figure in ("avg_score", "avg_best_score", "avg_evals_to_best"):
            cell = block[figure]
            lo, hi = cell["ci95"]
            assert lo <= cell["mean"] <= hi
            # Each seed's figure is that run's own summary (the same block of 100).
            assert cell["per_seed"] == [r["blocks"][0][figure] for r in runs]
    # Run again: every run is complete, nothing is recomputed, and study.json is the same.
    before = (out / "study.json").read_bytes()
    again = hubotd(*args)
    assert again.returncode == 0, again.stderr
    assert "4 of 4 runs already done" in again.stderr
    assert (out / "study.json").read_bytes() == before
    # A run directory that is not a complete run is refused, not continued.
    (out / person / "multi" / "seed-2" / "summary.json").unlink()
    refused = hubotd(*args)
    assert refused.returncode == 2 and "seed-2: an unfinished or different run" in refused.stderr


def test_a_study_across_persons_measures_each_arm_against_the_gap(tmp_path: Path) -> None:
    """Two persons × the controls and a baseline: per person, the learning curve per 25 scores,
    the share of the frozen → oracle gap closed and the scores until half of it."""
    out = tmp_path / "study"
    done = hubotd(
        "experiment", "handover-study", "--seeds", "1", "--trials", "6",
        "--arms", "frozen,oracle,memory", "--block-size", "3", "--jobs", "2",
        "--persons", str(PEOPLE / "comfort-field.toml"), str(PEOPLE / "example.toml"),
        "--out", str(out),
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    study = json.loads((out / "study.json").read_text())
    assert list(study["persons"]) == ["comfort-field", "example"] and study["curve_size"] == 25
    for name, result in study["persons"].items():
        arms = result["arms"]
        assert list(arms) == ["frozen", "oracle", "memory"]
        gap = result["gap"]
        frozen, oracle = gap["frozen_avg_best"], gap["oracle_avg_best"]
        assert frozen == arms["frozen"]["blocks"][-1]["avg_best_score"]["mean"]
        for arm, data in arms.items():
            assert [(b["first"], b["last"]) for b in data["blocks"]] == [(1, 3), (4, 6)]
            run = out / name / arm / "seed-1"
            with sqlite3.connect(run / "knowledge.db") as db:
                scores = [s for (s,) in db.execute("select score from evaluations order by id")]
            # The curve's points are the mean of each 25 consecutive scores, as given.
            expected = [sum(scores[i : i + 25]) / 25 for i in range(0, len(scores) - 24, 25)]
            assert [p["score"]["mean"] for p in data["curve"]] == pytest.approx(expected, abs=1e-4)
            closed = data["gap_closed"]
            if frozen > oracle:
                last = data["blocks"][-1]["avg_best_score"]["mean"]
                assert closed["mean"] == pytest.approx(
                    (frozen - last) / (frozen - oracle), abs=1e-3
                )
            else:
                assert closed is None
            reach = data["scores_to_half_gap"]
            assert reach["of"] == 1 and reach["reached"] == len(
                [r for r in reach["per_seed"] if r is not None]
            )
    # Each row is a person: curves on the left, blocks on the right.
    from hubotd.experiments.handover_plots import study_plot

    fig = study_plot(tmp_path / "again.png", study)
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == [
        "comfort-field: mean score per 25 human scores",
        "comfort-field: average best score of a trial, per block",
        "example: mean score per 25 human scores",
        "example: average best score of a trial, per block",
    ]
    assert [line.get_label() for line in fig.axes[0].lines] == [
        "frozen", "oracle (bound, simulation only)", "memory",
    ]  # fmt: skip


def test_a_study_refuses_a_bad_person_before_any_run(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text('kind = "python"\nmodule = "missing.py"\n')
    done = hubotd("experiment", "handover-study", "--seeds", "1", "--trials", "3",
                  "--persons", str(PEOPLE / "comfort-field.toml"), str(bad),
                  "--out", str(tmp_path / "s"))  # fmt: skip
    assert done.returncode == 2
    assert "module missing.py: no such file" in done.stderr
    assert not (tmp_path / "s").exists()
