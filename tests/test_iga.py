"""The interactive GA of seed 2005 §2.5 on a simple analytic 4-DOF arm (FK injected)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from hubotd.knowledge.fsvf import StateValueFunction
from hubotd.knowledge.params import FloatArray, FSVFParams
from hubotd.planning.iga import IGAParams, InteractiveGA

# A right arm like Hubot's: shoulder 1.0 m up and 0.19 m right of the centre, upper arm and
# forearm 0.25 m each, hanging straight down at q = 0. Shoulder pitch (positive raises the arm
# forward), roll (about x), yaw (about the upper arm), elbow (positive bends forward).
SHOULDER = np.array([0.0, -0.19, 1.0])
UPPER_ARM = FOREARM = 0.25
LIMITS = np.array([[-0.8, 3.0], [-1.6, 0.3], [-1.6, 1.6], [0.0, 2.4]])
DOWN = np.array([0.0, 0.0, -1.0])

REST = np.zeros(4)
TARGET = np.array([0.35, -0.25, 0.95])  # a standing person's hand, 0.36 m from the shoulder


def _rotation(axis: int, angle: FloatArray) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros((angle.shape[0], 3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    r[:, axis, axis] = 1.0
    r[:, i, i] = c
    r[:, j, j] = c
    r[:, i, j] = -s
    r[:, j, i] = s
    return r


def arm_fk(q: FloatArray) -> FloatArray:
    """(N, 4) joint angles → (N, 3) hand positions in the base frame."""
    shoulder = _rotation(1, -q[:, 0]) @ _rotation(0, q[:, 1]) @ _rotation(2, q[:, 2])
    elbow = SHOULDER + UPPER_ARM * (shoulder @ DOWN)
    hand: FloatArray = elbow + FOREARM * ((shoulder @ _rotation(1, -q[:, 3])) @ DOWN)
    return hand


def planner(
    fsvf: StateValueFunction | None = None, seed: int = 0, params: IGAParams | None = None
) -> InteractiveGA:
    return InteractiveGA(
        params or IGAParams(),
        arm_fk,
        fsvf if fsvf is not None else StateValueFunction(FSVFParams()),
        LIMITS,
        np.random.default_rng(seed),
    )


def rugged_fsvf(seed: int = 1) -> StateValueFunction:
    """A fixed FSVF with random opinions everywhere: fV really matters to the fitness."""
    weights = np.random.default_rng(seed).uniform(0.0, 0.9, (7, 7, 7))
    return StateValueFunction(FSVFParams(), weights=weights)


def test_the_test_arm_is_the_arm_it_claims_to_be() -> None:
    q = np.array([[0.0, 0.0, 0.0, 0.0], [np.pi / 2, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, np.pi / 2]])
    np.testing.assert_allclose(
        arm_fk(q), [[0.0, -0.19, 0.5], [0.5, -0.19, 1.0], [0.25, -0.19, 0.75]], atol=1e-12
    )


def test_best_fitness_never_gets_worse_over_evolve_steps() -> None:
    ga = planner(rugged_fsvf(), seed=2)
    ga.start(REST, TARGET)
    history = [ga.best()[1]]
    for _ in range(100):
        history.append(ga.evolve(n_evaluations=4)[1])
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(history))
    assert history[-1] < history[0]
    assert ga.evaluations == 400


def test_on_a_fixed_fsvf_the_ga_improves_on_its_initial_population() -> None:
    ga = planner(rugged_fsvf(), seed=3)
    ga.start(REST, TARGET)
    initial_best = ga.best()[1]
    initial_median = float(np.median(ga.fitness))
    for _ in range(5):  # H = 5 rounds of T: the most per trial
        ga.evolve()
    assert ga.evaluations == 5 * IGAParams().internal_evaluations
    assert ga.best()[1] < initial_best - 0.5
    assert float(np.median(ga.fitness)) < initial_median
    # The FSVF was the only thing between reaching and a better fitness: fV went down too.
    first = planner(rugged_fsvf(), seed=3)
    first.start(REST, TARGET)
    assert ga.evaluate(ga.best()[0][None]).value[0] < first.evaluate(first.best()[0][None]).value[0]


@pytest.mark.parametrize(
    ("seed", "radius_fraction", "within"),
    # The default zone (0.3) and a loose one (1.0): both reach within 2.5 cm from scratch.
    [(4, 0.3, 0.025), (5, 0.3, 0.025), (4, 1.0, 0.025), (5, 1.0, 0.025)],
)
def test_the_final_configuration_reaches_a_reachable_target(
    seed: int, radius_fraction: float, within: float
) -> None:
    # Neutral FSVF: the reach and the zone decide; the zone weighted as the reach (a hard zone,
    # as before issue 15), so that staying in it is what the fitness asks.
    params = IGAParams(radius_fraction=radius_fraction, w_zone=IGAParams().w_penalty)
    ga = planner(seed=seed, params=params)
    ga.start(REST, TARGET)  # a unit never used: no stored trajectory
    reach0 = float(ga.evaluate(ga.best()[0][None]).reach_error[0])
    for _ in range(5):
        ga.evolve()
    stored, _ = ga.best()
    terms = ga.evaluate(stored[None])
    assert terms.reach_error[0] < within
    # The cold start already reaches near (its via paths on target, by IK); never worse.
    assert terms.reach_error[0] <= max(reach0, 1e-6)
    # The hand stays in (or within a centimetre of) the penalty zone of Fig. 6 all the way.
    assert terms.outside[0] == pytest.approx(0.0, abs=1e-2)

    # The next trial of the same unit: a target 8 cm away, started from the stored trajectory.
    nearby = TARGET + np.array([0.03, 0.05, -0.06])
    ga.start(REST, nearby, seed_trajectory=stored)
    for _ in range(5):
        ga.evolve()
    trajectory, _ = ga.best()
    assert ga.evaluate(trajectory[None]).reach_error[0] < 0.01
    np.testing.assert_allclose(ga.hand_path(trajectory)[-1], nearby, atol=0.01)


def test_every_gene_stays_within_the_joint_limits() -> None:
    wild = IGAParams(mutation_scale=(2.0,) * 4, mutation_offset=(0.5,) * 4)
    ga = planner(rugged_fsvf(), seed=6, params=wild)
    outside = np.tile(LIMITS[:, 1] + 0.5, (6, 1))  # a stored trajectory beyond the upper limits
    ga.start(REST, TARGET, seed_trajectory=outside)
    populations = [ga.population.copy()]
    for _ in range(4):
        ga.evolve(n_evaluations=50)
        populations.append(ga.population.copy())
    for pop in populations:
        assert np.all(pop >= LIMITS[:, 0]) and np.all(pop <= LIMITS[:, 1])
    # The limits were really hit (and clipped to), not merely never approached.
    assert np.any(populations[-1] == LIMITS[:, 0]) and np.any(populations[-1] == LIMITS[:, 1])


def test_initialisation_from_a_seed_trajectory_is_centred_on_it() -> None:
    seed_trajectory = np.linspace([0.2, -0.3, 0.1, 0.3], [1.2, -0.2, 0.0, 1.0], 6)
    # Eq. 10 around the seed as given: no IK first, no via-point paths among them.
    params = IGAParams(retarget_iterations=0, via_fraction=0.0)
    ga = planner(seed=7, params=params)
    ga.start(REST, TARGET, seed_trajectory=seed_trajectory)
    pop = ga.population
    assert pop.shape == (200, 6, 4)
    np.testing.assert_array_equal(pop[0], seed_trajectory)  # keep_seed: the stored best itself
    gamma = np.array(params.init_noise)
    mean_tolerance = 4.0 * gamma / np.sqrt(200)
    assert np.all(np.abs(pop.mean(axis=0) - seed_trajectory) < mean_tolerance)
    # Eq. 10: Gaussian noise of γ_j per joint around the seed.
    np.testing.assert_allclose((pop[1:] - seed_trajectory).std(axis=(0, 1)), gamma, rtol=0.1)


def test_without_a_seed_the_population_is_smooth_lines_to_configurations_near_the_target() -> None:
    ga = planner(seed=8, params=IGAParams(init_noise=(0.0,) * 4, via_fraction=0.0))
    q0 = np.array([0.1, -0.1, 0.0, 0.2])
    ga.start(q0, TARGET)
    steps = np.diff(ga.population, axis=1, prepend=np.broadcast_to(q0, (200, 1, 4)))
    np.testing.assert_allclose(steps, np.repeat(steps[:, :1], 6, axis=1), atol=1e-12)
    finals = ga.population[:, -1]
    # The nearest 200 of 4,000 uniform draws: hands near the target, reached in many ways.
    reach = np.linalg.norm(arm_fk(finals) - TARGET, axis=1)
    pool = np.random.default_rng(0).uniform(LIMITS[:, 0], LIMITS[:, 1], size=(4000, 4))
    assert np.median(reach) < 0.4 * np.median(np.linalg.norm(arm_fk(pool) - TARGET, axis=1))
    assert np.all(np.ptp(finals, axis=0) > 0.1 * np.ptp(LIMITS, axis=1))


def test_fitness_terms_of_staying_put_follow_the_penalty_zone_of_fig_6() -> None:
    params = IGAParams()
    ga = planner()
    ga.start(REST, TARGET)
    task = ga.task
    still = np.zeros((1, 6, 4))  # every configuration is the rest pose: the hand never moves
    terms = ga.evaluate(still)
    p0 = arm_fk(REST[None])[0]
    length = float(np.linalg.norm(TARGET - p0))
    r = np.arange(1, 7) / 6
    np.testing.assert_allclose(task.zone_centres, p0 + r[:, None] * (TARGET - p0))
    radii = params.radius_floor + params.radius_fraction * length * (1 - r)
    np.testing.assert_allclose(task.zone_radii, radii)
    outside = np.maximum(r * length - radii, 0.0).sum()
    assert terms.reach_error[0] == pytest.approx(length)
    assert terms.penalty[0] == pytest.approx(outside + length)
    assert terms.outside[0] == pytest.approx(outside)
    assert terms.motion[0] == 0.0
    assert terms.value[0] == pytest.approx(6 * FSVFParams().initial_value)
    # The zone has its own weight, apart from the reach's (issue 15's softer zone).
    assert params.w_zone < params.w_penalty
    expected = (
        params.w_penalty * length
        + params.w_zone * outside
        + params.w_value * 6 * FSVFParams().initial_value
    )
    assert terms.fitness[0] == pytest.approx(expected)
    # fd: squared joint differences between successive configurations, from q0.
    moving = still.copy()
    moving[0, 2:, 3] = 0.5  # the elbow bends by 0.5 rad at the third configuration
    assert ga.evaluate(moving).motion[0] == pytest.approx(0.25)


def test_a_human_score_reshapes_the_fitness_of_the_next_round() -> None:
    fsvf = StateValueFunction(FSVFParams())
    ga = planner(fsvf, seed=9)
    ga.start(REST, TARGET)
    shown, _ = ga.evolve()
    before = ga.evaluate(shown[None]).value[0]
    for _ in range(20):  # the person keeps saying "excellent" to this path
        fsvf.update(ga.hand_path(shown), 0)
    ga.evolve(n_evaluations=0)  # re-scores the population under the updated FSVF
    np.testing.assert_allclose(ga.fitness, ga.evaluate(ga.population).fitness)
    assert ga.evaluate(shown[None]).value[0] < before - 0.5


def test_misuse_is_refused() -> None:
    ga = planner()
    with pytest.raises(RuntimeError, match="start"):
        ga.evolve()
    with pytest.raises(ValueError, match="seed trajectory"):
        ga.start(REST, TARGET, seed_trajectory=np.zeros((5, 4)))
    with pytest.raises(ValueError, match="joint limits"):
        InteractiveGA(
            IGAParams(),
            arm_fk,
            StateValueFunction(FSVFParams()),
            LIMITS[:3],
            np.random.default_rng(),
        )
    with pytest.raises(ValueError, match="children_per_step"):
        IGAParams(children_per_step=200)


# ---------------------------------------------------------------------- reaching the target


def test_solve_ik_puts_the_hand_on_a_reachable_target() -> None:
    ga = planner()
    q = ga.solve_ik(REST, TARGET, 20)
    assert np.linalg.norm(arm_fk(q[None])[0] - TARGET) < 1e-4
    assert np.all((q >= LIMITS[:, 0]) & (q <= LIMITS[:, 1]))
    # Out of reach (2 m ahead): the arm points at it from within its limits, never beyond.
    far = ga.solve_ik(REST, np.array([2.0, -0.19, 1.0]), 20)
    assert np.all((far >= LIMITS[:, 0]) & (far <= LIMITS[:, 1]))
    assert np.linalg.norm(arm_fk(far[None])[0] - SHOULDER) == pytest.approx(0.5, abs=0.01)


def test_retarget_moves_the_last_configuration_onto_the_target_and_spreads_the_correction() -> None:
    ga = planner()
    old_target = np.array([0.30, -0.20, 0.90])
    final = ga.solve_ik(REST, old_target, 20)
    stored = REST[None] + (np.arange(1, 7) / 6)[:, None] * (final - REST)[None]
    moved = ga.retarget(stored, TARGET, 20)
    assert np.linalg.norm(arm_fk(moved[-1:])[0] - TARGET) < 1e-4
    correction = moved[-1] - stored[-1]
    assert np.linalg.norm(correction) > 0.05  # the targets are 12 cm apart: it did move
    for r in range(6):  # the r-th configuration (1-based r + 1) moved by (r + 1)/6 of it
        np.testing.assert_allclose(moved[r] - stored[r], (r + 1) / 6 * correction, atol=1e-12)


def test_a_stored_trajectory_is_retargeted_before_seeding_unless_turned_off() -> None:
    final = planner().solve_ik(REST, np.array([0.30, -0.20, 0.90]), 20)
    stored = REST[None] + (np.arange(1, 7) / 6)[:, None] * (final - REST)[None]
    on = planner(params=IGAParams(refine_iterations=0))
    on.start(REST, TARGET, seed_trajectory=stored)
    off = planner(params=IGAParams(retarget_iterations=0, refine_iterations=0))
    off.start(REST, TARGET, seed_trajectory=stored)
    # keep_seed puts the (retargeted) seed itself at index 0 of the initial population.
    assert on.evaluate(on.population[:1]).reach_error[0] < 1e-4
    assert off.evaluate(off.population[:1]).reach_error[0] > 0.05


def test_the_refinement_brings_each_rounds_best_onto_the_target() -> None:
    for refine, bound in ((4, 1e-4), (0, None)):
        # No via paths (they end on the target by IK themselves): mutation alone, or refined.
        params = IGAParams(refine_iterations=refine, via_fraction=0.0, via_immigrants=0.0)
        ga = planner(params=params, seed=3)
        ga.start(REST, TARGET)
        best, _ = ga.evolve(50)
        reach = float(np.linalg.norm(arm_fk(best[-1:])[0] - TARGET))
        if bound is not None:
            assert reach < bound
        else:
            assert reach > 1e-3  # 50 evaluations of mutation alone do not get within 1 mm


def test_best_distinct_keeps_the_spacing_from_every_shown_path() -> None:
    ga = planner(params=IGAParams(display_spacing=0.04, refine_iterations=0), seed=2)
    ga.start(REST, TARGET)
    first, f_first = ga.evolve(200)
    shown = [ga.hand_path(first)]
    second, f_second = ga.best_distinct(shown)
    gap = np.linalg.norm(ga.hand_path(second) - shown[0], axis=1).mean()
    assert gap >= 0.04 and f_second >= f_first
    # The fittest of those far enough: nothing in the population that keeps the spacing is fitter.
    hands = np.stack([ga.hand_path(t) for t in ga.population])
    far = np.linalg.norm(hands - shown[0][None], axis=2).mean(axis=1) >= 0.04
    assert f_second == pytest.approx(float(ga.fitness[far].min()))
    # No spacing, or nothing far enough: the best itself.
    np.testing.assert_array_equal(ga.best_distinct([])[0], ga.best()[0])
    wide = planner(params=IGAParams(display_spacing=5.0, refine_iterations=0), seed=2)
    wide.start(REST, TARGET)
    wide.evolve(20)
    np.testing.assert_array_equal(wide.best_distinct(shown)[0], wide.best()[0])


def test_the_soft_zone_still_bounds_the_path_and_the_zone_weight_matters() -> None:
    outside = {}
    for w_zone in (0.0, IGAParams().w_zone):
        ga = planner(seed=4, params=IGAParams(w_zone=w_zone))
        ga.start(REST, TARGET)
        for _ in range(5):
            ga.evolve()
        outside[w_zone] = float(ga.evaluate(ga.best()[0][None]).outside[0])
    # Softer than the reach, but it still keeps a neutral path near the segment to the target.
    assert outside[IGAParams().w_zone] < 0.15
    assert outside[IGAParams().w_zone] < outside[0.0]


def test_via_paths_go_through_a_via_point_in_the_box_and_end_on_the_target() -> None:
    ga = planner(seed=5)
    ga.start(REST, TARGET)
    paths = ga.via_paths(40)
    assert paths.shape == (40, 6, 4)
    assert np.all((paths >= LIMITS[:, 0]) & (paths <= LIMITS[:, 1]))
    hands = np.stack([ga.hand_path(t) for t in paths])
    # Every one ends on the target (IK from its via configuration; the target is reachable).
    assert np.all(np.linalg.norm(hands[:, -1] - TARGET, axis=1) < 1e-3)
    # Their shapes differ: the middle of the paths spreads over centimetres, not millimetres.
    assert np.all(hands[:, 2].std(axis=0) > 0.03)
    # Each holds still nowhere but where its two lines meet: a joint line to the via
    # configuration, then one to the end (each waypoint step on one line is the same).
    for t in paths:
        steps = np.diff(np.concatenate([REST[None], t]), axis=0)
        distinct = {tuple(np.round(d, 9)) for d in steps}
        assert len(distinct) <= 3  # the first line's step, the second's, and one across the via


def test_solve_ik_batch_solves_each_row_as_solve_ik_does() -> None:
    ga = planner()
    targets = np.array([TARGET, [0.30, -0.30, 0.80], [0.20, -0.10, 1.10]])
    starts = np.zeros((3, 4))
    batch = ga.solve_ik_batch(starts, targets, 12)
    for q, t, q0 in zip(batch, targets, starts, strict=True):
        np.testing.assert_allclose(q, ga.solve_ik(q0, t, 12), atol=1e-9)


def test_a_round_replaces_the_least_fit_with_fresh_via_paths_never_the_best() -> None:
    ga = planner(params=IGAParams(via_immigrants=0.1), seed=6)
    ga.start(REST, TARGET)
    ga.evolve(100)
    best, f_best = ga.best()
    ga.evolve(0)  # no evaluation asked: nothing is replaced
    np.testing.assert_array_equal(ga.best()[0], best)
    ga.evolve(10)
    assert ga.best()[1] <= f_best  # the best survives every round
    none = planner(params=IGAParams(via_fraction=0.0, via_immigrants=0.0), seed=6)
    none.start(REST, TARGET)
    with_via = planner(seed=6)
    with_via.start(REST, TARGET)
    # With via paths the initial population holds shapes far from the cold start's lines.
    spread = [np.stack([g.hand_path(t) for t in g.population])[:, 2].std(axis=0).mean()
              for g in (none, with_via)]  # fmt: skip
    assert spread[1] > spread[0]
