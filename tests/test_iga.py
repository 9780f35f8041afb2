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
    for _ in range(5):  # H = 5 rounds of T = 200: the paper's most per trial
        ga.evolve()
    assert ga.evaluations == 1000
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
    # Neutral FSVF: the reach and the zone decide.
    ga = planner(seed=seed, params=IGAParams(radius_fraction=radius_fraction))
    ga.start(REST, TARGET)  # a unit never used: no stored trajectory
    reach0 = float(ga.evaluate(ga.best()[0][None]).reach_error[0])
    for _ in range(5):
        ga.evolve()
    stored, _ = ga.best()
    terms = ga.evaluate(stored[None])
    assert terms.reach_error[0] < within
    assert terms.reach_error[0] < reach0  # the cold start already reaches near; it got better
    # The hand stays in (or within a centimetre of) the penalty zone of Fig. 6 all the way.
    assert terms.penalty[0] - terms.reach_error[0] == pytest.approx(0.0, abs=1e-2)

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
    params = IGAParams()
    ga = planner(seed=7)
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
    ga = planner(seed=8, params=IGAParams(init_noise=(0.0,) * 4))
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
    assert terms.motion[0] == 0.0
    assert terms.value[0] == pytest.approx(6 * FSVFParams().initial_value)
    expected = (
        params.w_penalty * (outside + length) + params.w_value * 6 * FSVFParams().initial_value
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
