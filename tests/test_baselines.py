"""The study's baseline proposers (hubotd/planning/baselines.py) on the real right arm."""

from __future__ import annotations

import itertools
import sys
from functools import cache

import numpy as np
import pytest

from hubotd.knowledge.params import HANDOVER_TARGETS, FloatArray
from hubotd.planning.baselines import (
    BASELINES,
    THETA_DIM,
    BaselineParams,
    CmaesProposer,
    MemoryProposer,
    Proposer,
    RandomProposer,
    hand_samples,
    make_proposer,
    path_from_params,
    via_points,
)
from hubotd.planning.iga import retarget, solve_ik_batch
from hubotd.planning.kinematics import arm

CHAIN = arm("r")
FK = CHAIN.positions
LIMITS = np.column_stack([CHAIN.lower, CHAIN.upper])
LOWER, UPPER = LIMITS[:, 0], LIMITS[:, 1]
Q0 = np.zeros(4)  # the arm's rest pose
P0 = FK(Q0[None])[0]
WORKSPACE = (HANDOVER_TARGETS.lower_array, HANDOVER_TARGETS.upper_array)
#: Where the shipped persons offer hands (both postures' boxes): the tests' targets.
OFFERED = (np.array([0.30, -0.32, 0.72]), np.array([0.42, -0.18, 1.12]))
M = 6


@cache
def _reachable(n: int, seed: int) -> tuple[tuple[float, ...], ...]:
    """``n`` handover targets that damped least squares reaches from the rest pose."""
    rng = np.random.default_rng(seed)
    out: list[tuple[float, ...]] = []
    while len(out) < n:
        g = rng.uniform(*OFFERED)
        q = solve_ik_batch(FK, Q0[None], g[None], 40, LOWER, UPPER, 0.02)
        if np.linalg.norm(FK(q)[0] - g) < 1e-4:
            out.append(tuple(g))
    return tuple(out)


def reachable(n: int, seed: int = 0) -> list[FloatArray]:
    return [np.array(g) for g in _reachable(n, seed)]


def _polyline_distance(points: FloatArray, corners: FloatArray) -> FloatArray:
    """Distance of each point (k, 3) to the polyline through corners (c, 3)."""
    best = np.full(len(points), np.inf)
    for a, b in itertools.pairwise(corners):
        ab = b - a
        t = np.clip(((points - a) @ ab) / max(float(ab @ ab), 1e-300), 0.0, 1.0)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


# ---------------------------------------------------------------------- the parameterisation


def test_paths_end_on_reachable_targets_within_the_limits() -> None:
    rng = np.random.default_rng(3)
    for g in reachable(12, seed=1):
        paths = path_from_params(rng.uniform(0, 1, (40, THETA_DIM)), Q0, g, FK, LIMITS, M)
        assert paths.shape == (40, M, 4)
        assert np.all(paths >= LOWER) and np.all(paths <= UPPER)
        miss = np.linalg.norm(FK(paths[:, -1]) - g, axis=1)
        assert miss.max() < 0.01


def test_one_path_is_the_batch_of_one() -> None:
    g = reachable(1)[0]
    theta = np.linspace(0.1, 0.9, THETA_DIM)
    one = path_from_params(theta, Q0, g, FK, LIMITS, M)
    assert one.shape == (M, 4)
    np.testing.assert_array_equal(one, path_from_params(theta[None], Q0, g, FK, LIMITS, M)[0])


def test_via_points_lie_in_the_target_relative_frame() -> None:
    g = np.array([0.4, -0.2, 0.9])
    d = g - P0
    mid = np.array([[0.5] * THETA_DIM])  # no offsets: the via points on the segment
    v1, v2 = via_points(mid, P0, g, 0.15)[0]
    np.testing.assert_allclose(v1, P0 + 0.3 * d, atol=1e-12)
    np.testing.assert_allclose(v2, P0 + 0.7 * d, atol=1e-12)
    up = np.array([[0.0, 0.5, 1.0, 1.0, 0.5, 0.0, 0.0]])  # V1 raised, V2 lowered by L
    w1, w2 = via_points(up, P0, g, 0.15)[0]
    u = d / np.linalg.norm(d)
    for point, s, h in ((w1, 0.1, 0.15), (w2, 0.9, -0.15)):
        off = point - (P0 + s * d)
        assert abs(off @ u) < 1e-12 and abs(np.linalg.norm(off) - 0.15) < 1e-12
        assert np.sign(off[2]) == np.sign(h)  # w is "up"


def test_timing_changes_the_spacing_not_the_geometric_path() -> None:
    g = reachable(1, seed=2)[0]
    base = np.array([0.3, 0.6, 0.7, 0.7, 0.4, 0.6, 0.0])
    even, slow = base.copy(), base.copy()
    slow[6] = 1.0
    corners = np.vstack([P0, via_points(even, P0, g, 0.15)[0], g])
    np.testing.assert_array_equal(corners[1:3], via_points(slow, P0, g, 0.15)[0])
    a = hand_samples(even, P0, g, M, 0.15)[0]
    b = hand_samples(slow, P0, g, M, 0.15)[0]
    assert _polyline_distance(a, corners).max() < 1e-12
    assert _polyline_distance(b, corners).max() < 1e-12
    np.testing.assert_array_equal(a[-1], g)
    np.testing.assert_array_equal(b[-1], g)
    moved = np.linalg.norm(a - b, axis=1)
    assert moved[[0, 1, 3, 4]].min() > 0.005  # mj(x) = x only at x = 0, 1/2 and 1
    assert moved[[2, 5]].max() < 1e-12
    # minimum jerk starts slowly: the first step is shorter than the even one
    assert np.linalg.norm(b[0] - P0) < 0.5 * np.linalg.norm(a[0] - P0)
    # and the arm follows: its hand near the samples (this path is well inside the reach)
    for theta, samples in ((even, a), (slow, b)):
        hands = FK(path_from_params(theta, Q0, g, FK, LIMITS, M))
        assert np.linalg.norm(hands - samples, axis=1).max() < 0.01


# ---------------------------------------------------------------------- the proposers


def test_memory_starts_from_the_nearest_stored_best_retargeted() -> None:
    near, far = reachable(2, seed=3)
    rng = np.random.default_rng(0)
    traj_near = path_from_params(rng.uniform(0, 1, THETA_DIM), Q0, near, FK, LIMITS, M)
    traj_far = path_from_params(rng.uniform(0, 1, THETA_DIM), Q0, far, FK, LIMITS, M)
    history = [(far, traj_far, 1), (near, traj_near, 4)]
    memory = MemoryProposer(FK, LIMITS, BaselineParams(), np.random.default_rng(1), M, history)
    target = near + 0.1 * (P0 - near)  # 3-6 cm away, towards the rest hand: within reach
    memory.begin(Q0, target)
    first = memory.propose()
    np.testing.assert_array_equal(first, retarget(FK, traj_near, target, 8, LOWER, UPPER, 0.02))
    assert np.linalg.norm(FK(first[-1:])[0] - target) < 0.01
    memory.tell(first, 5)
    later = [memory.propose() for _ in range(3)]
    for cand in later:
        assert not np.allclose(cand, first)
        assert 0.02 < np.abs(cand - first).mean() < 0.4  # a perturbation, σ = 0.15 rad
        assert np.linalg.norm(FK(cand[-1:])[0] - target) < 0.01
        assert np.all(cand >= LOWER) and np.all(cand <= UPPER)


def test_memory_perturbs_the_trials_best_and_keeps_it_for_the_next_trial() -> None:
    g1, g2 = reachable(2, seed=4)
    params = BaselineParams(memory_noise_rad=0.0)  # a perturbation is then its base, retargeted
    memory = MemoryProposer(FK, LIMITS, params, np.random.default_rng(2), M)
    memory.begin(Q0, g1)
    cold = memory.propose()  # nothing stored: a θ path, on target
    assert np.linalg.norm(FK(cold[-1:])[0] - g1) < 0.01
    memory.tell(cold, 6)
    better = path_from_params(np.full(THETA_DIM, 0.3), Q0, g1, FK, LIMITS, M)
    memory.tell(better, 2)
    memory.tell(cold, None)  # a skip changes nothing
    np.testing.assert_allclose(memory.propose(), better, atol=1e-6)
    memory.end()
    assert len(memory.memory) == 1 and memory.memory[0][2] == 2
    memory.begin(Q0, g2)
    expected = retarget(FK, better, g2, params.retarget_iterations, LOWER, UPPER, 0.02)
    np.testing.assert_array_equal(memory.propose(), expected)


def test_random_differs_per_candidate() -> None:
    rand = RandomProposer(FK, LIMITS, BaselineParams(), np.random.default_rng(0), M)
    g = reachable(1)[0]
    rand.begin(Q0, g)
    cands = [rand.propose() for _ in range(5)]
    for i in range(5):
        for j in range(i):
            assert np.abs(cands[i] - cands[j]).max() > 0.05


def test_a_proposal_before_begin_is_refused() -> None:
    for name in ("memory", "random", "cmaes"):
        p = make_proposer(name, FK, LIMITS, BaselineParams(), np.random.default_rng(0), WORKSPACE)
        with pytest.raises(RuntimeError, match="begin"):
            p.propose()
    with pytest.raises(ValueError, match="baseline"):
        make_proposer("nope", FK, LIMITS, BaselineParams(), np.random.default_rng(0), WORKSPACE)


# ---------------------------------------------------------------------- learning from scores


def preferred_theta(g: FloatArray, contextual: bool) -> FloatArray:
    """The synthetic person's preferred path: fixed, or varying smoothly with the target."""
    if not contextual:
        return np.array([0.3, 0.5, 0.9, 0.7, 0.5, 0.8, 0.5])
    lo, hi = WORKSPACE
    y, z = ((g - lo) / (hi - lo))[1:]
    return np.array([0.3, 0.2 + 0.6 * y, 0.1 + 0.8 * z, 0.7, 0.8 - 0.6 * y, 0.2 + 0.6 * z, 0.5])


def synthetic_score(trajectory: FloatArray, g: FloatArray, contextual: bool) -> int:
    """0-9 from the mean distance of the hand path to the preferred one (9 at 12 cm)."""
    preferred = hand_samples(preferred_theta(g, contextual), P0, g, M, 0.15)[0]
    gap = float(np.linalg.norm(FK(trajectory) - preferred, axis=1).mean())
    return int(np.clip(round(9.0 * gap / 0.12), 0, 9))


def run_trials(proposer: Proposer, targets: list[FloatArray], contextual: bool) -> FloatArray:
    """The study's loop: up to 5 candidates a trial, stopping at 0; the mean score per trial."""
    means = []
    for g in targets:
        proposer.begin(Q0, g)
        scores = []
        for _ in range(5):
            traj = proposer.propose()
            assert traj.shape == (M, 4)
            assert np.all(traj >= LOWER) and np.all(traj <= UPPER)
            scores.append(synthetic_score(traj, g, contextual))
            proposer.tell(traj, scores[-1])
            if scores[-1] == 0:
                break
        proposer.end()
        means.append(float(np.mean(scores)))
    return np.array(means)


def test_cmaes_learns_a_preferred_path_that_random_search_does_not() -> None:
    # Measured over seeds 0-5: CMA-ES's last 10 trials average 2.2-3.2, random's 6.0-6.8.
    targets = reachable(30, seed=5)
    params = BaselineParams()
    cmaes = CmaesProposer(FK, LIMITS, params, np.random.default_rng(0), M)
    learned = run_trials(cmaes, targets, contextual=False)
    rand = RandomProposer(FK, LIMITS, params, np.random.default_rng(0), M)
    floor = run_trials(rand, targets, contextual=False)
    assert cmaes.generations >= 15
    assert learned[-10:].mean() < floor[-10:].mean() - 2.0
    assert learned[-10:].mean() < learned[:10].mean()


def test_bo_learns_a_contextual_preference_that_random_search_does_not() -> None:
    # Measured over seeds 0-3 (2,000 candidates, and 500 as here): BO's last 10 trials
    # average 1.3-2.3, random's 5.2-5.5.
    pytest.importorskip("sklearn")
    targets = reachable(40, seed=6)
    params = BaselineParams(bo_candidates=500)  # a faster test; the margin is the same
    bo = make_proposer("bo", FK, LIMITS, params, np.random.default_rng(0), WORKSPACE)
    learned = run_trials(bo, targets, contextual=True)
    rand = RandomProposer(FK, LIMITS, params, np.random.default_rng(0), M)
    floor = run_trials(rand, targets, contextual=True)
    assert learned[-10:].mean() < floor[-10:].mean() - 2.0


def test_missing_study_extra_is_a_clear_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "cma", None)
    with pytest.raises(RuntimeError, match=r"study extra: pip install 'hubotd\[study\]'"):
        CmaesProposer(FK, LIMITS, BaselineParams(), np.random.default_rng(0), M)
    monkeypatch.setitem(sys.modules, "sklearn.gaussian_process", None)
    with pytest.raises(RuntimeError, match=r"study extra"):
        make_proposer("bo", FK, LIMITS, BaselineParams(), np.random.default_rng(0), WORKSPACE)


def test_cmaes_asks_a_skipped_candidate_again_then_replaces_it() -> None:
    cmaes = CmaesProposer(FK, LIMITS, BaselineParams(cmaes_popsize=4), np.random.default_rng(0))
    g = reachable(1)[0]
    cmaes.begin(Q0, g)
    skipped = cmaes.propose()
    cmaes.tell(skipped, None)
    for _ in range(3):
        cmaes.tell(cmaes.propose(), 5)
    again = cmaes.propose()  # the generation's last member: the skipped one, asked again
    np.testing.assert_array_equal(again, skipped)
    cmaes.end()  # proposed but never told: a second skip, replaced by a fresh sample
    cmaes.begin(Q0, g)
    fresh = cmaes.propose()
    assert not np.allclose(fresh, skipped)
    assert cmaes.generations == 0
    cmaes.tell(fresh, 3)
    assert cmaes.generations == 1  # told whole: 4 scores


@pytest.mark.parametrize("name", BASELINES)
def test_the_same_seed_proposes_the_same(name: str) -> None:
    if name == "bo":
        pytest.importorskip("sklearn")
    params = BaselineParams(bo_initial=3, bo_candidates=200, bo_refit_every=4)
    targets = reachable(4, seed=7)
    runs = []
    for _ in range(2):
        p = make_proposer(name, FK, LIMITS, params, np.random.default_rng(11), WORKSPACE)
        out = []
        for g in targets:
            p.begin(Q0, g)
            for _ in range(3):
                traj = p.propose()
                out.append(traj)
                p.tell(traj, synthetic_score(traj, g, contextual=True))
            p.end()
        runs.append(np.array(out))
    np.testing.assert_array_equal(runs[0], runs[1])
