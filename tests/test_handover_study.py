"""``hubotd experiment handover-study``: runs per arm and seed, study.json with t intervals over
seeds, study.png, and a study that continues where it stopped."""

from __future__ import annotations

import json
import math
import os
import signal
import sqlite3
import subprocess
import sys
import time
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
    # An unfinished run of the study starts over: its database is not continued.
    (out / person / "multi" / "seed-2" / "summary.json").unlink()
    rerun = hubotd(*args)
    assert rerun.returncode == 0, rerun.stderr
    assert "3 of 4 runs already done" in rerun.stderr
    with sqlite3.connect(out / person / "multi" / "seed-2" / "knowledge.db") as db:
        assert db.execute("select count(*) from trials").fetchone() == (3,)
    assert (out / "study.json").read_bytes() == before
    # A directory the study did not make is refused, and left as it was.
    mine = out / person / "oracle" / "seed-1"
    (mine / ".handover-study-run").unlink()
    (mine / "summary.json").unlink()
    refused = hubotd(*args)
    assert refused.returncode == 2, refused.stderr
    assert "seed-1: not a run of a study" in refused.stderr
    assert (mine / "knowledge.db").exists()


def test_a_study_runs_on_a_dask_cluster_and_interrupted_keeps_what_finished(
    tmp_path: Path,
) -> None:
    """--cluster: the runs go to a local Dask cluster of two workers on loopback (as a lab's
    cluster would take them); Ctrl-C keeps the finished runs and says how to resume."""
    distributed = pytest.importorskip("distributed")
    args = ("experiment", "handover-study", "--seeds", "1-2", "--trials", "2",
            "--arms", "frozen,memory", "--person", str(PEOPLE / "comfort-field.toml"),
            "--no-plots")  # fmt: skip
    with distributed.LocalCluster(
        n_workers=2, threads_per_worker=1, host="127.0.0.1", dashboard_address=None,
        processes=True,
    ) as cluster:  # fmt: skip
        done = hubotd(*args, "--cluster", cluster.scheduler_address, "--out", str(tmp_path / "c"))
    assert done.returncode == 0, done.stderr
    study = json.loads((tmp_path / "c" / "study.json").read_text())
    assert list(study["persons"]["comfort-field"]["arms"]) == ["frozen", "memory"]
    local = hubotd(*args, "--jobs", "2", "--out", str(tmp_path / "l"))
    assert local.returncode == 0, local.stderr
    # The same runs wherever they ran: the study is the same.
    assert json.loads((tmp_path / "l" / "study.json").read_text()) == study

    # Interrupted (SIGINT to the whole process group, as a terminal's Ctrl-C) once a run is
    # complete: the finished runs stay, and the message says how to resume.
    out = tmp_path / "i"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hubotd.cli", *args[:5], "6", *args[6:], "--jobs", "1",
         "--out", str(out)],
        stderr=subprocess.PIPE, text=True, start_new_session=True,
    )  # fmt: skip
    try:
        first = out / "comfort-field" / "frozen" / "seed-1" / "summary.json"
        while not first.exists() and proc.poll() is None:
            time.sleep(0.1)
        os.killpg(proc.pid, signal.SIGINT)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 130, err
    assert "runs complete; they are kept. Run the same command again to resume" in err
    assert json.loads(first.read_text())["run"]["trials"] == 6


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
