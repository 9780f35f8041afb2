"""What a handover candidate looked like on the twin: ``HandoverLoop.last_display`` is the arm
as its encoders measured it, cycle by cycle, not the plan (the experiment's person judges it)."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

from hubotd.app import App, AppConfig, TwinOptions
from hubotd.behaviours.handover import ARM_JOINTS, HandoverLoop, LockstepWaiter
from hubotd.config import load_config, sim_config_path
from hubotd.knowledge.store import KnowledgeStore
from hubotd.planning.iga import IGAParams
from hubotd.service.daemon import Daemon
from hubotd.sim_backend.robot import EmulatedRobot

RATE_HZ = 50.0


@contextlib.contextmanager
def lockstep_daemon(
    tmp_path: Path,
) -> Iterator[tuple[EmulatedRobot, Daemon, KnowledgeStore]]:
    """The in-process lockstep twin (physics none) under a started daemon, and a store."""
    config = load_config(sim_config_path())
    spec = AppConfig(config, twin=TwinOptions(physics="none"), rate_hz=RATE_HZ, paced=False)
    with App(spec) as app:
        assert app.robot is not None
        store = KnowledgeStore(tmp_path / "k.db", robot_id=config.robot_id)
        app.callback(store.close)
        app.start_buses()
        yield app.robot, app.daemon_, store


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[EmulatedRobot, HandoverLoop]]:
    with lockstep_daemon(tmp_path) as (robot, daemon, store):
        loop = HandoverLoop(
            daemon,
            store,
            iga=IGAParams(max_human_evaluations=2),
            trials=load_config(sim_config_path()).trial_params(),
            seed=3,
            waiter=LockstepWaiter(daemon),
        )
        yield robot, loop


def test_last_display_is_the_measured_motion_from_the_start_pose_to_the_candidate(
    rig: tuple[EmulatedRobot, HandoverLoop],
) -> None:
    _robot, loop = rig
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def scorer(trial: int, h: int, candidate: np.ndarray, hand_path: np.ndarray) -> int:
        seen.append((candidate, loop.last_display))
        return 5

    loop.run_trial(np.array([0.36, -0.25, 1.0]), scorer=scorer)
    assert len(seen) == 2
    for candidate, shown in seen:
        assert shown.shape[1] == len(ARM_JOINTS)
        # Cycle by cycle: many more samples than the plan has waypoints.
        assert len(shown) > 3 * len(candidate)
        np.testing.assert_allclose(shown[0], loop.rest, atol=0.03)  # from the rest pose
        # To where the arm came to rest: on the candidate's last configuration, not merely
        # within the arrival tolerance (0.03 rad), and still over the last looks.
        np.testing.assert_allclose(shown[-1], candidate[-1], atol=2e-3)
        assert np.abs(np.diff(shown[-3:], axis=0)).max() < 1e-4
        steps = np.abs(np.diff(shown, axis=0)).max(axis=1)
        # A motion, not a jump: the goals move at most at the joints' speed limit (1.5 rad/s in
        # config/sim.toml) and the servo follows them with a lag it makes up a little faster.
        assert 0 < steps.max() <= 1.5 * 1.5 / RATE_HZ


def test_a_stalled_joint_shows_in_the_display_and_not_in_the_plan(
    rig: tuple[EmulatedRobot, HandoverLoop],
) -> None:
    robot, loop = rig
    assert robot.motor_bank is not None
    elbow = list(robot.servos).index("r_elbow")
    robot.motor_bank.joint(elbow).stalled = True  # the elbow cannot move (an overload)
    seen: list[tuple[np.ndarray, np.ndarray]] = []

    def scorer(trial: int, h: int, candidate: np.ndarray, hand_path: np.ndarray) -> int:
        seen.append((candidate, loop.last_display))
        return 5

    loop.run_trial(np.array([0.36, -0.25, 1.0]), scorer=scorer)
    k = ARM_JOINTS.index("r_elbow")
    for candidate, shown in seen:
        planned_travel = np.ptp(np.concatenate([[loop.rest[k]], candidate[:, k]]))
        assert planned_travel > 0.2  # the plan bends the elbow...
        assert np.ptp(shown[:, k]) < 0.01  # ...the display did not


def _arm_temperature(loop: HandoverLoop, name: str) -> float:
    return next(b.states()[name].temperature for b in loop.daemon.buses if name in b.states())


def test_a_hot_arm_pauses_the_trial_at_rest_until_it_has_cooled(
    rig: tuple[EmulatedRobot, HandoverLoop],
) -> None:
    robot, loop = rig
    assert robot.motor_bank is not None
    events: list[dict[str, object]] = []
    loop.events = events.append
    pitch = list(robot.servos).index("r_shoulder_pitch")
    robot.motor_bank.temp[pitch] = 72.0  # above pause_above_c (70), below the 80 °C limit
    # The driver reads temperatures as housekeeping, every few cycles: let it see this one.
    loop.waiter.wait_until(lambda: _arm_temperature(loop, "r_shoulder_pitch") >= 70.0, 2.0)
    shown_at: list[tuple[float, float]] = []

    def scorer(trial: int, h: int, candidate: np.ndarray, hand_path: np.ndarray) -> int:
        shown_at.append((loop.daemon.now(), _arm_temperature(loop, "r_shoulder_pitch")))
        return 5

    started = loop.daemon.now()
    result = loop.run_trial(np.array([0.36, -0.25, 1.0]), scorer=scorer)
    assert not result.aborted and len(result.scores) == 2
    cooling = [e for e in events if e["event"] == "cooling"]
    assert len(cooling) == 1 and cooling[0]["joint"] == "r_shoulder_pitch"
    # The first display came only once the servo was down to resume_below_c (55 °C), which
    # takes the twin's 300 s time constant about 2 min of simulated time at rest.
    first_time, first_temperature = shown_at[0]
    assert first_temperature <= loop.trial_params.resume_below_c + 3.0  # + one display's warmth
    assert first_time - started > 100.0


def test_a_faulted_arm_aborts_the_trial_and_says_why(
    rig: tuple[EmulatedRobot, HandoverLoop],
) -> None:
    robot, loop = rig
    assert robot.motor_bank is not None
    events: list[dict[str, object]] = []
    loop.events = events.append
    pitch = list(robot.servos).index("r_shoulder_pitch")
    robot.motor_bank.temp[pitch] = 85.0  # past the 80 °C limit: the servo latches OVERHEATING
    loop.waiter.wait_until(lambda: loop.daemon.stopped_part_of(ARM_JOINTS) is not None, 2.0)
    called: list[int] = []

    def scorer(trial: int, h: int, candidate: np.ndarray, hand_path: np.ndarray) -> int:
        called.append(h)
        return 5

    result = loop.run_trial(np.array([0.36, -0.25, 1.0]), scorer=scorer)
    assert result.aborted and called == []  # nothing displayed, nothing scored
    aborted = [e for e in events if e["event"] == "aborted"]
    assert aborted and "right arm is stopped" in str(aborted[0]["reason"])
    assert "OVERHEATING" in str(aborted[0]["reason"])
