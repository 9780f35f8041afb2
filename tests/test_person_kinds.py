"""The shipped person files (config/people/*.toml): each loads, offers in both postures, scores
0 … 9 reproducibly and refuses bad parameters; each plug-in kind likes what its file says; and
the plug-in loader (hubotd.sim_backend.persons) checks what any person says."""

from __future__ import annotations

import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hubotd.planning.kinematics import arm
from hubotd.service.trajectory import JointLimits, JointTrajectory
from hubotd.sim_backend.persons import PersonFileError, load_person_file
from hubotd.sim_backend.synthetic_person import REST_HAND, reachable

PEOPLE_DIR = Path(__file__).resolve().parents[1] / "config" / "people"
PEOPLE = sorted(PEOPLE_DIR.glob("*.toml"))
HZ = 50.0  # the display's rate: once per control cycle
STANDING = np.array([0.36, -0.25, 1.03])
SEATED = np.array([0.36, -0.25, 0.80])


def min_jerk(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    out: np.ndarray = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    return out


def trial(
    posture: str,
    target: np.ndarray,
    t: np.ndarray,
    hand: np.ndarray,
    index: int = 0,
    joints: bool = True,
) -> dict[str, Any]:
    """A trial as the study gives it (a plan's, as the oracle asks, has no joints)."""
    out = {
        "posture": posture,
        "target": np.asarray(target, dtype=float),
        "t": t,
        "hand": hand,
        "index": index,
    }
    if joints:
        out["joints"] = np.zeros((len(t), 4))
    return out


def through(corners: list[np.ndarray], progress: np.ndarray) -> np.ndarray:
    """Points at ``progress`` (0 … 1, by arc length) along the polyline through ``corners``."""
    c = np.asarray(corners, dtype=float)
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])
    s = np.asarray(progress) * cum[-1]
    return np.column_stack([np.interp(s, cum, c[:, k]) for k in range(3)])


def timed(
    corners: list[np.ndarray],
    timing: Callable[[np.ndarray], np.ndarray] = min_jerk,
    seconds: float = 2.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(t, hand): the polyline through ``corners`` sampled at HZ over ``seconds``, the hand's
    progress along it ``timing(t / seconds)``."""
    t = np.arange(0.0, seconds + 1e-9, 1.0 / HZ)
    return t, through(corners, timing(t / seconds))


def good_and_worse(posture: str, target: np.ndarray) -> tuple[dict[str, Any], dict[str, Any]]:
    """A straight hand line from the rest to the target (minimum-jerk timing, 2 s at 50 Hz),
    and a worse one: the same at constant speed, ending 12 cm above the hand."""
    t, good = timed([REST_HAND, target])
    t, bad = timed([REST_HAND, target + np.array([0.0, 0.0, 0.12])], timing=lambda u: u)
    return trial(posture, target, t, good), trial(posture, target, t, bad)


def plan_of(t: dict[str, Any], m: int = 6) -> dict[str, Any]:
    """The oracle's view of a path: m of its positions (not the start), at nominal times."""
    hand = t["hand"][np.linspace(0, len(t["hand"]) - 1, m + 1).round().astype(int)[1:]]
    return trial(t["posture"], t["target"], np.linspace(0.0, 2.0, m), hand, joints=False)


def plugin(tmp_path: Path, module: str, params: str = "", name: str = "p") -> Path:
    """A person file in ``tmp_path`` using the shipped ``module`` (by its absolute path)."""
    toml = tmp_path / f"{name}.toml"
    toml.write_text(f'kind = "python"\nmodule = "{PEOPLE_DIR / module}"\n[params]\n{params}\n')
    return toml


def raw(path: Path, seed: int = 1) -> Any:
    """The plug-in's own object (what make_person returns), for its documented attributes."""
    spec = load_person_file(path)
    assert spec.make is not None
    return spec.make(seed, spec.parameters(seed, False))


# ---------------------------------------------------------------- every shipped person file


def test_the_shipped_kinds_are_there() -> None:
    names = {p.stem for p in PEOPLE}
    assert {
        "velocity-profile",
        "clearance",
        "inconsistent",
        "panel",
        "drifting",
        "comfort-field-overlap",
        "comfort-field",
        "path-follower",
    } <= names


@pytest.mark.parametrize("draw", [False, True])
@pytest.mark.parametrize("seed", [1, 2])
@pytest.mark.parametrize("path", PEOPLE, ids=[p.stem for p in PEOPLE])
def test_each_person_offers_and_scores(path: Path, seed: int, draw: bool) -> None:
    person = load_person_file(path).build(seed, draw)
    for posture in ("standing", "seated"):
        said, target = person.offer(posture)
        assert said == posture
        assert target.shape == (3,) and np.all(np.isfinite(target))
        good, bad = good_and_worse(posture, target)
        for t in (good, bad, good):
            score = person.score(t)
            assert isinstance(score, int) and 0 <= score <= 9, score
        if person.has_cost:
            assert person.cost(good) < person.cost(bad)
            for t in (plan_of(good), plan_of(bad)):  # what an oracle asks: 6 points, no clock
                assert 0.0 <= person.cost(t) <= 9.0
    assert person.failures == 0


@pytest.mark.parametrize("draw", [False, True])
@pytest.mark.parametrize("path", PEOPLE, ids=[p.stem for p in PEOPLE])
def test_the_same_seed_gives_the_same_person(path: Path, draw: bool) -> None:
    spec = load_person_file(path)

    def session(seed: int) -> list[Any]:
        person = spec.build(seed, draw)
        out: list[Any] = []
        for i in range(6):
            posture, target = person.offer("standing" if i % 2 else "seated")
            good, bad = good_and_worse(posture, target)
            out += [target.round(9).tolist(), person.score(good), person.score(bad)]
        return out

    assert session(7) == session(7)
    assert session(7)[0] != session(8)[0]  # another seed, another stream
    for key, (lo, hi) in spec.draw.items():
        assert lo <= spec.parameters(3, True)[key] <= hi


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("module", "line", "named"),
    [
        ("velocity_profile.py", "colour = 3", "colour"),
        ("velocity_profile.py", "noise = -1.0", "noise"),
        ("velocity_profile.py", "worst_cost = 0", "worst_cost"),
        ("clearance.py", "margin = 5.0", "margin"),
        ("clearance.py", "face_rise = 0.02", "face_rise"),
        ("clearance.py", "smell = 1", "smell"),
        ("inconsistent.py", "lapse = 0.9", "lapse"),
        ("inconsistent.py", 'base = "nobody.toml"', "base"),
        ("inconsistent.py", "lo = 8.0", "lo"),
        ("panel.py", 'members = ["comfort-field.toml"]', "members"),
        ("panel.py", 'turns = "shuffle"', "turns"),
        ("drifting.py", "shift_at = -3", "shift_at"),
        ("drifting.py", 'mode = "slowly"', "mode"),
        ("drifting.py", "speed = 2", "speed"),
    ],
)
def test_bad_params_are_refused_by_name(tmp_path: Path, module: str, line: str, named: str) -> None:
    with pytest.raises(PersonFileError, match=named) as err:
        load_person_file(plugin(tmp_path, module, line))
    assert "expected" in str(err.value) or "unknown param" in str(err.value)


def test_a_wrapper_that_builds_on_itself_is_refused(tmp_path: Path) -> None:
    (tmp_path / "me.toml").write_text(
        f'kind = "python"\nmodule = "{PEOPLE_DIR / "inconsistent.py"}"\n'
        f'[params]\nbase = "{tmp_path / "me.toml"}"\n'
    )
    with pytest.raises(PersonFileError, match="builds on itself"):
        load_person_file(tmp_path / "me.toml")


# ---------------------------------------------------------------- velocity-profile


def _stopping(u: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress that halts for a fifth of the time at half-way."""
    return min_jerk(np.where(u < 0.4, u / 0.8, np.where(u < 0.6, 0.5, (u - 0.2) / 0.8)))


def test_velocity_profile_prefers_a_bell_to_a_stop_and_is_not_positional() -> None:
    spec = load_person_file(PEOPLE_DIR / "velocity-profile.toml")
    person = spec.build(1)
    corners = [REST_HAND, STANDING]
    bell = trial("standing", STANDING, *timed(corners))
    stop = trial("standing", STANDING, *timed(corners, _stopping, seconds=2.5))
    steady = trial("standing", STANDING, *timed(corners, lambda u: u))
    assert person.cost(bell) < 1.0 < 3.0 < person.cost(stop)
    # The same geometric path, timed otherwise: another cost. Not a function of position.
    assert abs(person.cost(steady) - person.cost(bell)) > 1.5
    assert np.mean([person.score(bell) for _ in range(20)]) + 2 < np.mean(
        [person.score(stop) for _ in range(20)]
    )
    # ... and a bell along another path is as good as along this one.
    bend = trial(
        "standing",
        STANDING,
        *timed([REST_HAND, reachable(np.array([0.12, -0.25, 1.03])), STANDING]),
    )
    assert person.cost(bend) < 1.0


def test_velocity_profile_judges_hubotd_displays_by_their_waypoint_spacing() -> None:
    """The executor moves rest-to-rest through each configuration (service/trajectory.py): one
    stroke beats strokes spaced along the bell, which beat six equal strokes; and the oracle's
    view of the plans (6 positions, nominal times) ranks them alike."""
    person = load_person_file(PEOPLE_DIR / "velocity-profile.toml").build(1)
    chain = arm("r")
    q_end = np.array([0.9, 0.15, -0.08, 1.5])
    target = chain.positions(q_end[None])[0]
    joints = ("p", "r", "y", "e")
    limits = {j: JointLimits(2.0 if j == "e" else 1.5, 5.0 if j == "e" else 4.0) for j in joints}
    r = np.arange(1, 7) / 6.0
    plans = {"one stroke": np.ones(6), "bell-spaced": min_jerk(r), "even": r}
    displayed, planned = {}, {}
    for name, fraction in plans.items():
        waypoints = fraction[:, None] * q_end[None]
        run = JointTrajectory(
            dict.fromkeys(joints, 0.0),
            [dict(zip(joints, w, strict=True)) for w in waypoints],
            limits,
        )
        t = np.arange(0.0, run.duration + 0.2, 1.0 / HZ)
        q = np.array([[run.sample(x)[j] for j in joints] for x in t])
        displayed[name] = person.cost(trial("standing", target, t, chain.positions(q)))
        planned[name] = person.cost(
            trial(
                "standing", target, np.linspace(0, 2, 6), chain.positions(waypoints), joints=False
            )
        )
    for costs in (displayed, planned):
        assert costs["one stroke"] + 3 < costs["bell-spaced"] < costs["even"] - 1, costs


# ---------------------------------------------------------------- clearance


@pytest.mark.parametrize(("posture", "target"), [("standing", STANDING), ("seated", SEATED)])
def test_clearance_prefers_a_hand_from_below_to_one_by_the_face(
    posture: str, target: np.ndarray
) -> None:
    person = load_person_file(PEOPLE_DIR / "clearance.toml").build(1)
    below = trial(posture, target, *timed([REST_HAND, target - [0.0, 0.0, 0.15], target]))
    face = trial(posture, target, *timed([REST_HAND, target + np.array([0.10, 0.0, 0.25]), target]))
    level = trial(posture, target, *timed([REST_HAND, reachable(target * [0.3, 1, 1]), target]))
    assert person.cost(below) < 1.5 < person.cost(level) < person.cost(face)
    assert person.cost(face) > 7.0
    assert max(person.score(below) for _ in range(10)) < min(person.score(face) for _ in range(10))


def test_clearance_keeps_the_face_higher_for_a_standing_person(tmp_path: Path) -> None:
    person = raw(PEOPLE_DIR / "clearance.toml")
    standing, seated = person.body("standing", STANDING), person.body("seated", STANDING)
    assert standing[1, 2] > seated[1, 2] > STANDING[2]
    assert standing[0, 0] > STANDING[0]  # beyond the hand, away from the robot


# ---------------------------------------------------------------- inconsistent


def _repeats(path: Path, n: int = 300, index: int = 0) -> np.ndarray:
    person = load_person_file(path).build(5)
    posture, target = person.offer("standing")
    good, _ = good_and_worse(posture, target)
    return np.array([person.score({**good, "index": index}) for _ in range(n)])


def test_inconsistent_repeats_vary_within_the_compressed_scale(tmp_path: Path) -> None:
    calm = plugin(tmp_path, "inconsistent.py", "lo = 2.0\nhi = 7.0\nlapse = 0.0\ndrift = 0.0")
    scores = _repeats(calm)
    assert len(set(scores)) >= 3 and scores.std() > 0.5  # the same path, other scores
    assert scores.min() >= 2 and scores.max() <= 7  # only 2 … 7 is used
    lapsing = plugin(tmp_path, "inconsistent.py", "lo = 2.0\nhi = 7.0\nlapse = 0.3", name="l")
    outside = _repeats(lapsing)
    assert np.sum((outside < 2) | (outside > 7)) > 10  # lapses: anywhere on 0 … 9


def test_inconsistent_drifts_with_fatigue_and_keeps_the_base_cost(tmp_path: Path) -> None:
    tired = plugin(tmp_path, "inconsistent.py", "drift = 1.0\nlapse = 0.0\nlo = 0.0\nhi = 9.0")
    assert _repeats(tired, index=400).mean() > _repeats(tired, index=0).mean() + 2.5
    person = load_person_file(tired).build(5)
    base = load_person_file(PEOPLE_DIR / "comfort-field.toml").build(99)
    good, bad = good_and_worse("standing", STANDING)
    for t in (good, bad):
        assert person.cost(t) == pytest.approx(base.cost(t))


# ---------------------------------------------------------------- panel


def test_panel_members_take_turns_per_offer_and_disagree() -> None:
    panel = raw(PEOPLE_DIR / "panel.toml")
    assert panel.member_names == ["comfort-field", "clearance", "velocity-profile"]
    turns = []
    for _ in range(6):
        panel.offer("standing")
        turns.append(panel.current)
    assert turns == [0, 1, 2, 0, 1, 2]
    corridor = trial(
        "standing",
        STANDING,
        *timed([REST_HAND, reachable(np.array([0.12, -0.25, 1.03])), STANDING]),
    )
    below = trial("standing", STANDING, *timed([REST_HAND, STANDING - [0, 0, 0.15], STANDING]))
    costs = []
    for _ in range(3):
        panel.offer("standing")
        costs.append((panel.cost(corridor), panel.cost(below)))
    (cf_corridor, cf_below), (cl_corridor, cl_below), _ = costs
    assert cf_corridor < cf_below and cl_corridor > cl_below + 2  # the same two paths, ranked apart


def test_panel_random_turns_reach_everyone(tmp_path: Path) -> None:
    panel = raw(plugin(tmp_path, "panel.py", 'turns = "random"'))
    turns = []
    for _ in range(30):
        panel.offer(None)
        turns.append(panel.current)
    assert set(turns) == {0, 1, 2} and turns != [k % 3 for k in range(30)]


# ---------------------------------------------------------------- drifting


def _corridor_and_low(target: np.ndarray) -> tuple[dict[str, Any], dict[str, Any]]:
    """The comfort-field's standing corridor (up by the body, then out) and its seated one
    (out low, then up), for a standing target."""
    up = timed([REST_HAND, reachable(np.array([0.12, target[1], target[2]])), target])
    low = timed([REST_HAND, reachable(target - [0.0, 0.0, 0.18]), target])
    return trial("standing", target, *up), trial("standing", target, *low)


def test_drifting_changes_the_ranking_after_the_shift(tmp_path: Path) -> None:
    person = raw(plugin(tmp_path, "drifting.py", "shift_at = 3"))
    assert person.shift_trial == 3
    corridor, low = _corridor_and_low(STANDING)
    ranks = []
    for _ in range(6):
        person.offer("standing")
        ranks.append(person.cost(corridor) < person.cost(low))
    assert ranks == [True, True, True, False, False, False]
    assert person.trials == 6


def test_drifting_gradually_blends_over_its_window(tmp_path: Path) -> None:
    person = raw(plugin(tmp_path, "drifting.py", 'shift_at = 2\nmode = "gradual"\nwindow = 4'))
    weights = []
    for _ in range(8):
        person.offer("standing")
        weights.append(person.weight)
    assert weights == [0.0, 0.0, 0.0, 0.25, 0.5, 0.75, 1.0, 1.0]
    assert isinstance(person.score(_corridor_and_low(STANDING)[0]), int)


def test_drifting_can_swap_to_another_person_file(tmp_path: Path) -> None:
    person = raw(plugin(tmp_path, "drifting.py", 'shift_at = 1\nafter = "clearance.toml"'))
    corridor, _ = _corridor_and_low(STANDING)
    person.offer("standing")
    before = person.cost(corridor)
    person.offer("standing")
    clearance = load_person_file(PEOPLE_DIR / "clearance.toml").build(0)
    assert person.cost(corridor) == pytest.approx(clearance.cost(corridor))
    assert person.cost(corridor) != pytest.approx(before)


# ---------------------------------------------------------------- comfort-field-overlap


def test_overlap_boxes_share_heights() -> None:
    spec = load_person_file(PEOPLE_DIR / "comfort-field-overlap.toml")
    assert spec.kind == "comfort-field"
    (_, (_, _, seated_top)), ((_, _, standing_bottom), _) = spec.seated_box, spec.standing_box
    assert standing_bottom + 0.1 <= seated_top  # at least 10 cm of heights both offer
    person = spec.build(1)
    z = {p: np.array([person.offer(p)[1][2] for _ in range(200)]) for p in ("standing", "seated")}
    assert np.any(z["standing"] < seated_top) and np.any(z["seated"] > standing_bottom)
    shipped = load_person_file(PEOPLE_DIR / "comfort-field.toml")
    assert shipped.seated_box[1][2] <= shipped.standing_box[0][2]  # the built-in ones barely meet


# ---------------------------------------------------------------- the loader itself


def _module(tmp_path: Path, name: str, body: str) -> Path:
    (tmp_path / f"{name}.py").write_text(body)
    toml = tmp_path / f"{name}.toml"
    toml.write_text(f'kind = "python"\nmodule = "{name}.py"\n')
    return toml


def _saying(value: str) -> str:
    return (
        "class P:\n    def score(self, trial):\n        return " + value + "\n\n"
        "def make_person(seed, params):\n    return P()\n"
    )


def test_a_person_that_raises_is_skipped_counted_and_named(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    body = _saying("1").replace("return 1", "raise RuntimeError('boom')")
    person = load_person_file(_module(tmp_path, "raiser", body)).build(0)
    good, _ = good_and_worse("standing", STANDING)
    with caplog.at_level(logging.ERROR, logger="hubotd.person"):
        assert person.score(good) is None
        assert person.score(good) is None
    assert person.failures == 2 and person.asked == 2
    assert "raiser" in caplog.text and "boom" in caplog.text


@pytest.mark.parametrize("value", ["3.5", "float('nan')", "10", "'3'", "-1", "True"])
def test_a_score_that_is_not_an_integer_0_to_9_is_refused(tmp_path: Path, value: str) -> None:
    person = load_person_file(_module(tmp_path, "odd", _saying(value))).build(0)
    assert person.score(good_and_worse("standing", STANDING)[0]) is None
    assert person.failures == 1


def test_a_whole_float_is_a_score(tmp_path: Path) -> None:
    person = load_person_file(_module(tmp_path, "whole", _saying("3.0"))).build(0)
    score = person.score(good_and_worse("standing", STANDING)[0])
    assert score == 3 and isinstance(score, int) and person.failures == 0
    assert not person.has_cost


def test_unknown_kind_missing_module_and_no_make_person_are_refused(tmp_path: Path) -> None:
    odd = tmp_path / "odd.toml"
    odd.write_text('kind = "martian"\n')
    with pytest.raises(PersonFileError, match="kind 'martian'"):
        load_person_file(odd)
    missing = tmp_path / "missing.toml"
    missing.write_text('kind = "python"\nmodule = "absent.py"\n')
    with pytest.raises(PersonFileError, match=r"absent\.py: no such file"):
        load_person_file(missing)
    empty = _module(tmp_path, "empty", "X = 1\n")
    with pytest.raises(PersonFileError, match="defines no make_person"):
        load_person_file(empty)


def test_a_cost_that_is_not_a_number_is_an_error(tmp_path: Path) -> None:
    body = _saying("1") + "\nP.cost = lambda self, trial: float('nan')\n"
    person = load_person_file(_module(tmp_path, "nancost", body)).build(0)
    assert person.has_cost
    with pytest.raises(PersonFileError, match="cost"):
        person.cost(good_and_worse("standing", STANDING)[0])
