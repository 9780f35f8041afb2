"""The lockstep CAN link (python-can interface ``hubotd-lockstep``): frames delivered as they are
sent, and the ODrive driver and emulator on it with no thread, on a simulated clock."""

from __future__ import annotations

import threading

import can
import pytest

from hubotd.drivers.base import ControlMode, JointConfig, JointLimits
from hubotd.drivers.cansimple import ODriveBus
from hubotd.sim_backend.can_lockstep import INTERFACE, LockstepCanLink
from hubotd.sim_backend.odrive import EmulatedODriveAxis
from hubotd.sim_backend.physics import FirstOrderActuator, ManualClock


def test_a_frame_reaches_every_other_end_before_send_returns() -> None:
    link = LockstepCanLink.open()
    try:
        a = can.Bus(interface=INTERFACE, channel=link.channel)  # python-can's own entry point
        b, c = link.end(), link.end()
        got: list[can.Message] = []
        c.serve_inline(got.append)
        msg = can.Message(arbitration_id=0x29, data=b"\x01\x02", is_extended_id=False)
        a.send(msg)
        assert got == [msg]  # delivered by a call, during send()
        assert b.recv(timeout=0) == msg  # queued for an end without a receiver
        assert a.recv(timeout=0) is None  # not back to the sender
        b.send(can.Message(arbitration_id=0x30, is_extended_id=False))
        assert a.recv(timeout=0).arbitration_id == 0x30 and got[-1].arbitration_id == 0x30
        a.shutdown()
        with pytest.raises(can.CanOperationError, match="shut down"):
            a.send(msg)
    finally:
        link.close()
    with pytest.raises(can.CanInitializationError, match="no lockstep CAN link"):
        can.Bus(interface=INTERFACE, channel=link.channel)  # closed: the name is gone


def test_a_channel_name_is_not_opened_twice() -> None:
    link = LockstepCanLink.open("hubotd-test-twice")
    try:
        with pytest.raises(ValueError, match="already open"):
            LockstepCanLink.open("hubotd-test-twice")
    finally:
        link.close()


WHEEL = JointConfig("wheel", 0, ControlMode.VELOCITY, limits=JointLimits(velocity_max=10.0))


def test_the_driver_runs_on_simulated_time_without_a_thread() -> None:
    clock = ManualClock()
    link = LockstepCanLink.open()
    emulator_end = link.end()
    axis = EmulatedODriveAxis(0, emulator_end, FirstOrderActuator(clock), clock)
    before = {t.name for t in threading.enumerate()}
    axis.start()
    bus = ODriveBus("base", [WHEEL], can_kwargs=link.can_kwargs, clock=clock.now)
    try:
        # Configure and activate: every query is answered inside the driver's send().
        assert bus.configure(), bus.last_error
        assert bus.activate(), bus.last_error
        assert {t.name for t in threading.enumerate()} == before  # no reader, no emulator thread

        def step(goal: float) -> None:
            clock.advance(0.02)
            axis.tick()  # the cyclic messages due at the new simulated time
            bus.read()
            bus.write({"wheel": goal})

        for _ in range(50):
            step(4.0)
        state = bus.states()["wheel"]
        assert not state.stale and not state.fault
        assert state.velocity == pytest.approx(4.0, abs=0.05)  # the goal reached the shaft
        # Heartbeats stop: lost after heartbeat_timeout (0.3 s) of *simulated* time, however
        # little wall time went by.
        axis.heartbeat_enabled = False
        for _ in range(10):
            step(4.0)
        assert not bus.states()["wheel"].fault  # 0.2 s: still within the timeout
        for _ in range(10):
            step(4.0)
        assert bus.states()["wheel"].fault == "heartbeat lost"
    finally:
        bus.shutdown()
        axis.stop()
        link.close()
