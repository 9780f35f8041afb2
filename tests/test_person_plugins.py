"""Plug-in persons in ``hubotd experiment handover``: the learner sees only their scores, a
broken person stops the run, a bad person file is refused before anything is written, and the
baselines run the same trials."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import numpy as np
import pytest

from hubotd.cli.hubotd import main
from hubotd.knowledge.params import FSVFParams, SOMParams
from hubotd.knowledge.store import KnowledgeStore

#: A person whose score depends on the path alone; its ``secret`` changes nothing it says.
SAME_SCORES = """
import numpy as np

class P:
    def __init__(self, seed, secret):
        self.secret = secret  # hidden: never reaches a score

    def score(self, trial):
        rise = float(trial["hand"][:, 2].max() - trial["target"][2])
        return int(np.clip(round(9 * min(1.0, abs(rise) / 0.2)), 0, 9))

def make_person(seed, params):
    return P(seed, params["secret"])
"""


def _person(tmp_path: Path, name: str, module: str, params: str = "") -> Path:
    (tmp_path / f"{name}.py").write_text(module)
    toml = tmp_path / f"{name}.toml"
    toml.write_text(f'kind = "python"\nmodule = "{name}.py"\n{params}')
    return toml


def _run(person: Path, out: Path, *extra: str) -> int:
    return main(["experiment", "handover", "--trials", "3", "--seed", "4", "--person",
                 str(person), "--out", str(out), "--no-plots", "--quiet", *extra])  # fmt: skip


def _knowledge(db: Path) -> dict[str, object]:
    """Everything the learner keeps: every score with its trajectory, the map, each unit's
    FSVF and stored trajectory."""
    store = KnowledgeStore(db, readonly=True)
    try:
        som = store.load_som(SOMParams())
        units = sorted({t.unit for t in store.trials()})
        fsvfs = [store.load_fsvf(u, FSVFParams()) for u in units]
        return {
            "evaluations": [
                (e.trial_id, e.h, e.score, np.asarray(e.trajectory).tobytes())
                for e in store.evaluations()
            ],
            "som": None if som is None else som.reference.tobytes(),
            "fsvf": [None if f is None else f.weights.tobytes() for f in fsvfs],
            "stored": [
                None
                if (b := store.best_trajectory(u)) is None
                else np.asarray(b.trajectory).tobytes()
                for u in units
            ],
        }
    finally:
        store.close()


def test_two_persons_with_the_same_scores_leave_the_same_knowledge(tmp_path: Path) -> None:
    """The learner never sees the person object: different hidden parameters, identical
    scores, identical databases."""
    a = _person(tmp_path, "a", SAME_SCORES, "[params]\nsecret = 1.0\n")
    b = _person(tmp_path, "b", SAME_SCORES, '[params]\nsecret = "something else"\n')
    assert _run(a, tmp_path / "ra") == 0
    assert _run(b, tmp_path / "rb") == 0
    ka, kb = _knowledge(tmp_path / "ra/knowledge.db"), _knowledge(tmp_path / "rb/knowledge.db")
    assert len(ka["evaluations"]) >= 3  # type: ignore[arg-type]
    assert ka == kb
    summary = json.loads((tmp_path / "ra/summary.json").read_text())
    assert summary["parameters"]["person"] == {"secret": 1.0}
    assert summary["parameters"]["person_kind"] == "python"
    assert summary["run"]["person_failures"] == 0


def test_a_person_that_keeps_failing_stops_the_run_and_says_why(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    broken = _person(
        tmp_path,
        "broken",
        "class P:\n    def score(self, trial):\n        return float('nan')\n\n"
        "def make_person(seed, params):\n    return P()\n",
    )
    rc = main(["experiment", "handover", "--trials", "10", "--person", str(broken), "--out",
               str(tmp_path / "run"), "--no-plots", "--quiet"])  # fmt: skip
    err = capsys.readouterr().err
    assert rc == 1
    assert "person broken: 20 of 20 scores refused (more than 10%" in err, err
    # Nothing the person said was stored.
    with sqlite3.connect(tmp_path / "run/knowledge.db") as db:
        assert db.execute("select count(*) from evaluations").fetchone() == (0,)


@pytest.mark.parametrize(
    ("toml", "module", "expected"),
    [
        ('kind = "pyhton"\n', None, "kind 'pyhton': expected one of"),
        ('kind = "python"\nmodule = "gone.py"\n', None, "module gone.py: no such file"),
        ('kind = "python"\nmodule = "m.py"\n', "X = 1\n", "defines no make_person(seed, params)"),
        (
            'kind = "python"\nmodule = "m.py"\n[params]\nspeed = -1\n',
            "def make_person(seed, params):\n"
            "    raise ValueError(f\"speed = {params['speed']}: expected >= 0\")\n",
            "speed = -1: expected >= 0",
        ),
    ],
)
def test_a_bad_person_file_is_one_line_and_exit_2_with_nothing_written(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], toml: str, module: str | None, expected: str
) -> None:
    if module is not None:
        (tmp_path / "m.py").write_text(module)
    person = tmp_path / "p.toml"
    person.write_text(toml)
    out = tmp_path / "run"
    assert _run(person, out) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and expected in err and str(person) in err, err
    assert not out.exists()


def test_the_oracle_arm_is_refused_for_a_person_without_a_cost(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    person = _person(tmp_path, "a", SAME_SCORES, "[params]\nsecret = 1\n")
    out = tmp_path / "run"
    assert _run(person, out, "--arm", "oracle") == 2
    err = capsys.readouterr().err
    assert "--arm oracle plans with the person's own cost" in err and "no cost(trial)" in err
    assert not out.exists()


def test_the_shipped_example_runs_with_drawn_parameters_and_its_oracle(tmp_path: Path) -> None:
    example = Path(__file__).resolve().parents[1] / "config/people/example.toml"
    for arm in ("multi", "oracle"):
        out = tmp_path / arm
        assert _run(example, out, "--arm", arm, "--person-draw") == 0
        summary = json.loads((out / "summary.json").read_text())
        params = summary["parameters"]["person"]
        assert summary["parameters"]["person_draw"] is True
        assert 0.3 <= params["noise"] <= 1.0 and 0.1 <= params["speed_weight"] <= 0.4
        assert params["worst_cost"] == 0.3  # not in [draw]: the file's value
        assert summary["run"]["evaluations"] >= 3


@pytest.mark.parametrize("arm", ["memory", "random", "cmaes", "bo"])
def test_each_baseline_runs_the_same_trials_and_stores_its_scores(tmp_path: Path, arm: str) -> None:
    out = tmp_path / arm
    person = Path(__file__).resolve().parents[1] / "config/people/comfort-field.toml"
    assert _run(person, out, "--arm", arm) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["mode"] == "baseline" and summary["parameters"]["arm"] == arm
    assert summary["run"]["trials"] == 3 and summary["run"]["evaluations"] >= 3
    with sqlite3.connect(out / "knowledge.db") as db:
        (n,) = db.execute("select count(*) from evaluations").fetchone()
    assert n == summary["run"]["evaluations"]
    # The same seed offers the same targets to every arm.
    multi = tmp_path / "multi"
    if not multi.exists():
        assert _run(person, multi) == 0
    rows = [line.split(",")[4:7] for line in (out / "trials.csv").read_text().splitlines()[1:]]
    ref = [line.split(",")[4:7] for line in (multi / "trials.csv").read_text().splitlines()[1:]]
    assert sorted({tuple(r) for r in rows}) == sorted({tuple(r) for r in ref})


def test_the_oracle_takes_a_plug_ins_batch_of_costs_and_checks_it(tmp_path: Path) -> None:
    """cost_batch, when a plug-in has it, gives the oracle the same values as cost path by
    path; a batch of the wrong shape or with NaN is an error naming the person."""
    from hubotd.experiments.handover import PersonOracle
    from hubotd.sim_backend.persons import PersonFileError, load_person_file

    module = """
import numpy as np

class P:
    def __init__(self, bad):
        self.bad = bad

    def score(self, trial):
        return 1

    def cost(self, trial):
        return float(np.abs(trial["hand"][:, 2] - trial["target"][2]).mean())

    def cost_batch(self, posture, hands, target):
        values = np.abs(hands[:, :, 2] - target[2]).mean(axis=1)
        return {"shape": values[:1], "nan": values * np.nan}.get(self.bad, values)

def make_person(seed, params):
    return P(params.get("bad", ""))
"""
    target = np.array([0.35, -0.25, 1.0])
    paths = target + np.random.default_rng(2).normal(0.0, 0.05, (5, 6, 3))
    good = load_person_file(_person(tmp_path, "good", module)).build(1)
    values = PersonOracle(good, "standing", target).value(paths)
    t = np.linspace(0.0, 2.0, 6)
    by_path = [
        good.cost({"posture": "standing", "target": target, "t": t, "hand": p}) for p in paths
    ]
    np.testing.assert_allclose(values[:, 0], np.array(by_path) / 10.0)
    for bad in ("shape", "nan"):
        person = load_person_file(
            _person(tmp_path, f"bad_{bad}", module, f'[params]\nbad = "{bad}"\n')
        ).build(1)
        with pytest.raises(PersonFileError, match=rf"person bad_{bad} .*cost_batch gave shape"):
            PersonOracle(person, "standing", target).value(paths)


def test_the_clearance_persons_batch_is_its_cost_path_by_path() -> None:
    """clearance's cost_batch (the oracle's fast path) says what cost says of each plan."""
    from hubotd.sim_backend.persons import load_person_file

    people = Path(__file__).resolve().parents[1] / "config/people"
    person = load_person_file(people / "clearance.toml").build(1)
    rest = np.array([0.0, -0.19, 0.5])
    r = np.arange(1, 7)[:, None] / 6
    rng = np.random.default_rng(0)
    for posture in ("standing", "seated"):
        _, target = person.offer(posture)
        bows = rng.normal(0.0, 0.05, (40, 6, 3)) * np.sin(np.pi * r)[None]
        plans = rest + r[None] * (target - rest)[None, None] + bows
        batch = person.noiseless_batch(posture, plans, target)
        t = np.linspace(0.0, 2.0, 6)
        one = [
            person.cost({"posture": posture, "target": target, "t": t, "hand": p}) for p in plans
        ]
        assert batch is not None and np.ptp(one) > 1.0  # the plans score apart
        np.testing.assert_allclose(batch, one, atol=0.02)
