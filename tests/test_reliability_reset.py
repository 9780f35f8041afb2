"""The reset and the start-up on the safety path. A reset that meets a dead servo: the daemon
lives, the servo's part stays stopped with the reason, and every other joint still moves; the
servo rejoins at the next reset once it answers. Before the first cycle, the held goals can be
written once more so that a slow start-up does not trip the drives' watchdogs.

The daemon drives the lockstep twin of the whole robot (twelve servos on one Dynamixel bus, the
wheels' ODrives) through the real drivers; the servo is silenced as ``hubotd twin --fault
silent:ID`` does. Time is the twin's, so the waits hold whatever the machine's load.
"""

from __future__ import annotations

import pytest
from test_faults import rig  # noqa: F401  (the fixture: the whole robot's lockstep twin)

from hubotd.behaviours.handover import LockstepWaiter
from hubotd.drivers.base import LifecycleState
from hubotd.service.daemon import Daemon, DaemonState, MoveJoints, SetTwist
from hubotd.sim_backend.robot import EmulatedRobot, Fault


def test_a_reset_with_a_silent_servo_keeps_the_daemon_and_the_other_joints(
    rig: tuple[EmulatedRobot, Daemon, LockstepWaiter],  # noqa: F811
) -> None:
    robot, daemon, waiter = rig
    robot.apply(Fault.parse("silent:9"))  # head_pan stops answering, even pings
    assert waiter.wait_until(lambda: "head_pan" in daemon.health.faults, 2.0)
    daemon.request_reset()  # what `hubot faults` tells the operator to do
    dxl = next(b for b in daemon.buses if b.name == "dxl")
    assert waiter.wait_until(lambda: "head_pan" in dxl.absent, 2.0)
    waiter.wait_until(lambda: False, 0.2)
    assert daemon.state is DaemonState.RUNNING
    assert dxl.state is LifecycleState.ACTIVE, dxl.last_error
    assert "head_pan" in dxl.absent
    fault = daemon.health.faults.get("head_pan", "")
    assert "did not answer" in fault and "id 9" in fault, daemon.health.faults
    assert daemon.health.stopped_parts == ["head"]
    assert set(daemon.health.faults) == {"head_pan"}
    # Every other position joint moves: goals a little away from where each joint is.
    start = dict(daemon.positions)
    movable = [n for p, names in daemon.parts.items() if p not in ("head", "base") for n in names]
    goals = {n: start[n] + 0.1 for n in movable}
    daemon.submit(MoveJoints((goals,)))
    daemon.submit(SetTwist(0.2, 0.0))
    assert waiter.wait_until(
        lambda: all(abs(daemon.positions[n] - goals[n]) < 0.02 for n in movable), 5.0
    ), {n: (daemon.positions[n], goals[n]) for n in movable}
    assert waiter.wait_until(
        lambda: min(abs(s.velocity) for b in daemon.buses if b.name == "can"
                    for s in b.states().values()) > 1.0,
        3.0,
    )  # fmt: skip
    # head_tilt shares the stopped part: it holds where it was.
    assert daemon.positions["head_tilt"] == pytest.approx(start["head_tilt"], abs=0.01)


def test_the_servo_that_comes_back_rejoins_at_the_next_reset(
    rig: tuple[EmulatedRobot, Daemon, LockstepWaiter],  # noqa: F811
) -> None:
    robot, daemon, waiter = rig
    robot.apply(Fault.parse("silent:9"))
    assert waiter.wait_until(lambda: "head_pan" in daemon.health.faults, 2.0)
    daemon.request_reset()
    dxl = next(b for b in daemon.buses if b.name == "dxl")
    assert waiter.wait_until(lambda: "head_pan" in dxl.absent, 2.0)
    assert daemon.state is DaemonState.RUNNING and dxl.state is LifecycleState.ACTIVE
    next(s for s in robot.servos.values() if s.id == 9).silent = False  # the cable plugged back
    daemon.request_reset()
    assert waiter.wait_until(
        lambda: not daemon.health.faults and not daemon.health.stopped_parts, 3.0
    ), daemon.health.faults
    assert dxl.absent == {}


def test_feed_watchdogs_writes_the_held_goals_to_every_bus_without_reading(
    rig: tuple[EmulatedRobot, Daemon, LockstepWaiter],  # noqa: F811
) -> None:
    """Between start-up and the first cycle the API and the threads start; on a loaded machine
    that took longer than the drives' watchdogs (the wheels faulted before the first cycle).
    ``feed_watchdogs`` sends the goals the loop would send, to the servos and to the drives."""
    robot, daemon, _waiter = rig
    axes = list(robot.axes.values())
    frames = [a.counters["rx_frames"] for a in axes]
    assert robot.dxl_bus is not None
    packets = robot.dxl_bus.stats.instructions
    cycles = daemon.cycles
    daemon.feed_watchdogs()
    assert all(a.counters["rx_frames"] > n for a, n in zip(axes, frames, strict=True))
    assert robot.dxl_bus.stats.instructions > packets
    assert daemon.cycles == cycles  # no cycle ran: nothing was read
    positions = dict(daemon.positions)
    daemon.request_estop()
    daemon.cycle()
    frames = [a.counters["rx_frames"] for a in axes]
    daemon.feed_watchdogs()  # e-stopped: nothing is written
    assert [a.counters["rx_frames"] for a in axes] == frames
    assert daemon.positions.keys() == positions.keys()
