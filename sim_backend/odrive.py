"""Emulated ODrive axes (firmware 0.6.x CANSimple) on any python-can bus, for the twin and tests.

An :class:`EmulatedODriveAxis` is one ODrive axis with one node id. It is attached to a
python-can bus (a ``virtual`` channel in-process, SocketCAN ``vcan``; the slcan emulator bridges a
pty to such a bus) and behaves, on the wire, like the firmware: it sends Heartbeat and
Get_Encoder_Estimates cyclically, answers RTR queries for every Get_* message, and obeys the
commands of the CANSimple table. What its shaft does is delegated to an
:class:`~hubotd.sim_backend.physics.Actuator` (positions in rev on the wire, rad at the actuator).

Behaviour that the driver depends on and that tests check:

- Set_Axis_State CLOSED_LOOP_CONTROL is refused (the axis stays IDLE, procedure result DISARMED)
  while any error is set; calibration requests complete at once, back to IDLE with SUCCESS;
- Estop sets ESTOP_REQUESTED and disarms to IDLE until Clear_Errors; Reboot clears errors too;
- the axis watchdog, configured through RxSdo on the two endpoints of
  :data:`WATCHDOG_ENDPOINTS`, trips (WATCHDOG_TIMER_EXPIRED, IDLE) when it is enabled, the axis is
  in closed loop, and no Set_Input_Pos/Vel/Torque came for ``watchdog_timeout``;
- commands received in IDLE are stored but the shaft does not move;
- node ids as firmware 0.6 assigns them (the Address message, 0x06): an Address query (RTR)
  sent to the broadcast id 0x3F is answered by every axis with its node id and serial number,
  and an Address message carrying an axis's serial number moves that axis to the node id it
  names: its heartbeats and answers then come from the new id at once. An axis already on that
  id vacates it and becomes unaddressed (0x3F), as the firmware does. An unaddressed axis sends
  no cyclic messages and answers only discovery: an emulator choice, so that nothing but the
  Address exchange ever comes from the broadcast id. There is no NVM here: the new id lasts for
  the emulator's life (a twin process's life), and Reboot, whatever its action, keeps it, where
  a real ODrive needs ``save_configuration`` (Reboot action 1) to keep it past a reboot.

Frame lengths as firmware 0.6 reads them (the codec's :data:`~hubotd.protocol.cansimple.MIN_DLC`):
a command frame shorter than 8 bytes is obeyed when it carries the fields its command needs
(ODrive's CAN guide sends Set_Axis_State as 4 bytes), the rest reading as zero, as the firmware's
zeroed receive buffer gives; an empty data frame of a Get_* message is answered like its RTR.
Every frame the axis cannot take (too short for its command, an unknown command id, an
impossible DLC) is refused, counted by kind in :attr:`~EmulatedODriveAxis.decode_errors`
(:meth:`~EmulatedODriveAxis.decode_error_counts`) and logged at WARNING, the first of a kind at
once and then at most one line a second per kind, which says how many it did not show. Where the
real firmware ignores such a frame without a word, the twin still counts it.

Fault knobs: :attr:`~EmulatedODriveAxis.silent` (sends nothing, ignores everything),
:meth:`~EmulatedODriveAxis.inject_error`, :attr:`~EmulatedODriveAxis.heartbeat_enabled`.

Timing: the cyclic messages are paced in real time (``time.monotonic``), as the driver's
timeouts are; the actuator integrates on its own clock. Each axis has one named daemon thread for
the cyclic messages and the watchdog; received frames are handled on the bus's reader thread,
which one shared ``can.Notifier`` per bus fans out to the axes by node id.

On a bus that delivers frames by calling a receiver (``serve_inline``: the lockstep link of
:mod:`hubotd.sim_backend.can_lockstep`) there is no thread at all: frames are handled in the
sender's thread as they are sent, the axis's time is its ``clock`` (the twin's lockstep clock,
for the cyclic messages and the watchdog alike), and its owner calls :meth:`EmulatedODriveAxis.tick`
whenever that clock has advanced.
"""

from __future__ import annotations

import logging
import math
import random
import struct
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from typing import ClassVar

import can

from hubotd.protocol import cansimple as cs
from hubotd.protocol.errors import ProtocolError
from hubotd.sim_backend.physics import (
    Actuator,
    ActuatorCommand,
    Clock,
    DriveMode,
    FirstOrderActuator,
    MonotonicClock,
)

log = logging.getLogger(__name__)

__all__ = ["DECODE_ERROR_KINDS", "WATCHDOG_ENDPOINTS", "EmulatedODrive", "EmulatedODriveAxis"]

TWO_PI = 2.0 * math.pi
_TRACE = 5  # below DEBUG: per-frame detail
_SEND_TIMEOUT = 0.05
_NOTIFIER_TIMEOUT = 0.05
_FLOAT = struct.Struct("<f")
#: Seconds between two log lines about refused frames of one kind (a flood must not flood the log).
_REFUSAL_LOG_INTERVAL = 1.0
#: Every kind :func:`~hubotd.protocol.cansimple.decode_error_kind` names, counted from 0.
DECODE_ERROR_KINDS = ("short_frame", "unknown_command", "bad_length", "bad_node_id", "bad_frame")

WATCHDOG_ENDPOINTS: dict[str, int] = {
    "axis0.config.watchdog_timeout": 200,  # float [s]
    "axis0.config.enable_watchdog": 201,  # bool
}
"""Endpoint ids the emulator serves, the driver's defaults (``drivers/cansimple.py`` says where
they come from and why they must be checked against the real firmware's ``flat_endpoints.json``)."""

_CALIBRATION_STATES = frozenset(
    {
        cs.AxisState.STARTUP_SEQUENCE,
        cs.AxisState.FULL_CALIBRATION_SEQUENCE,
        cs.AxisState.MOTOR_CALIBRATION,
        cs.AxisState.ENCODER_INDEX_SEARCH,
        cs.AxisState.ENCODER_OFFSET_CALIBRATION,
        cs.AxisState.LOCKIN_SPIN,
        cs.AxisState.ENCODER_DIR_FIND,
        cs.AxisState.HOMING,
        cs.AxisState.ENCODER_HALL_POLARITY_CALIBRATION,
        cs.AxisState.ENCODER_HALL_PHASE_CALIBRATION,
        cs.AxisState.ANTICOGGING_CALIBRATION,
    }
)
# Messages that feed the watchdog: the goals a master sends every control cycle.
_FEEDING = (cs.SetInputPos, cs.SetInputVel, cs.SetInputTorque)


def _to_message(frame: cs.Frame) -> can.Message:
    # The same conversion as the driver's; sim_backend may not import drivers, so it lives twice.
    return can.Message(
        arbitration_id=frame.arbitration_id,
        data=b"" if frame.is_remote else frame.data,
        is_remote_frame=frame.is_remote,
        is_extended_id=False,
        dlc=frame.dlc,
    )


def _to_frame(msg: can.Message) -> cs.Frame:
    data = b"" if msg.is_remote_frame else bytes(msg.data)
    return cs.Frame(msg.arbitration_id, data, msg.is_remote_frame, msg.dlc)


def _candump_text(msg: can.Message) -> str:
    """A frame as candump writes it (``027#08000000``, ``029#R8``), for log lines."""
    if msg.is_remote_frame:
        return f"{msg.arbitration_id:03X}#R{msg.dlc}"
    return f"{msg.arbitration_id:03X}#{bytes(msg.data).hex().upper()}"


class _BusFanout(can.Listener):
    """One Notifier per bus (python-can allows no more), dispatching frames to axes by node id."""

    _registry: ClassVar[dict[int, _BusFanout]] = {}
    _registry_lock: ClassVar[threading.Lock] = threading.Lock()

    def __init__(self, bus: can.BusABC) -> None:
        self.bus = bus
        self.axes: dict[int, EmulatedODriveAxis] = {}
        #: Axes without a node id (0x3F): they hear only broadcast frames.
        self.unaddressed: list[EmulatedODriveAxis] = []
        self.errors = 0
        self.notifier: can.Notifier | None = None
        serve = getattr(bus, "serve_inline", None)
        if callable(serve):
            serve(self.on_message_received)  # frames arrive as they are sent: no thread
        else:
            self.notifier = can.Notifier(bus, [self], timeout=_NOTIFIER_TIMEOUT)

    @classmethod
    def attach(cls, bus: can.BusABC, axis: EmulatedODriveAxis) -> None:
        with cls._registry_lock:
            fanout = cls._registry.get(id(bus))
            if fanout is None:
                fanout = cls._registry[id(bus)] = cls(bus)
            if axis.node_id in fanout.axes and fanout.axes[axis.node_id] is not axis:
                raise ValueError(f"node id {axis.node_id} is already emulated on this bus")
            fanout.axes[axis.node_id] = axis

    @classmethod
    def detach(cls, bus: can.BusABC, axis: EmulatedODriveAxis, timeout: float) -> None:
        with cls._registry_lock:
            fanout = cls._registry.get(id(bus))
            if fanout is None:
                return
            if axis in fanout.unaddressed:
                fanout.unaddressed.remove(axis)
            elif fanout.axes.get(axis.node_id) is axis:
                del fanout.axes[axis.node_id]
            else:
                return
            if fanout.axes or fanout.unaddressed:
                return
            del cls._registry[id(bus)]
        if fanout.notifier is not None:
            fanout.notifier.stop(timeout=timeout)
        else:
            bus.serve_inline(None)  # type: ignore[attr-defined]  # the inline case above

    @classmethod
    def move(cls, axis: EmulatedODriveAxis, node_id: int) -> None:
        """Give ``axis`` node id ``node_id`` on its bus; an axis already there becomes
        unaddressed (firmware 0.6 behaviour when two ODrives are given the same id)."""
        with cls._registry_lock:
            fanout = cls._registry.get(id(axis.bus))
            if fanout is None:  # not started: only the attribute changes
                axis.node_id = node_id
                return
            if axis in fanout.unaddressed:
                fanout.unaddressed.remove(axis)
            elif fanout.axes.get(axis.node_id) is axis:
                del fanout.axes[axis.node_id]
            if node_id == cs.UNADDRESSED_NODE_ID:
                fanout.unaddressed.append(axis)
            else:
                previous = fanout.axes.get(node_id)
                if previous is not None:
                    log.info(
                        "emulated ODrive node %d: vacated for serial %012X, now unaddressed",
                        node_id,
                        axis.serial_number,
                    )
                    previous.node_id = cs.UNADDRESSED_NODE_ID
                    fanout.unaddressed.append(previous)
                fanout.axes[node_id] = axis
            axis.node_id = node_id

    def on_message_received(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_extended_id or msg.arbitration_id > cs.ARBITRATION_ID_MAX:
            return
        node = msg.arbitration_id >> 5
        if node == cs.UNADDRESSED_NODE_ID:
            # The broadcast id: every axis hears it (the axis keeps only the Address exchange).
            for listener in [*self.axes.values(), *self.unaddressed]:
                listener.on_frame(msg)
            return
        axis = self.axes.get(node)
        if axis is not None:
            axis.on_frame(msg)

    def on_error(self, exc: Exception) -> None:
        # Implemented so that the reader thread survives; a closed bus raises on every recv().
        self.errors += 1
        log.debug("emulated ODrive bus: receive error: %s", exc)
        time.sleep(0.02)


class EmulatedODriveAxis:
    """One emulated ODrive axis with CANSimple node id ``node_id`` on ``bus``.

    ``actuator`` moves the shaft, ``clock`` is the actuator's clock (kept for callers that step
    it). ``heartbeat_period`` and ``encoder_period`` are the cyclic message periods in seconds
    (firmware defaults 100 ms and 10 ms).
    """

    def __init__(
        self,
        node_id: int,
        bus: can.BusABC,
        actuator: Actuator,
        clock: Clock,
        *,
        heartbeat_period: float = 0.1,
        encoder_period: float = 0.01,
        serial_number: int | None = None,
        torque_constant: float = 0.083,
        bus_voltage: float = 24.0,
        fw_version: tuple[int, int, int] = (0, 6, 10),
        hw_version: tuple[int, int, int] = (4, 4, 58),
    ) -> None:
        if not 0 <= node_id <= cs.NODE_ID_MAX:
            raise ValueError(f"node id {node_id}: expected 0..{cs.NODE_ID_MAX}")
        for name, value in (
            ("heartbeat_period", heartbeat_period),
            ("encoder_period", encoder_period),
        ):
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name}={value!r}: expected a finite number > 0")
        self.node_id = node_id
        self.bus = bus
        self.actuator = actuator
        self.clock = clock
        self.heartbeat_period = heartbeat_period
        self.encoder_period = encoder_period
        self.serial_number = (
            serial_number if serial_number is not None else 0x3A0000000000 + node_id
        )
        self.torque_constant = torque_constant
        self.bus_voltage = bus_voltage
        self.fw_version = fw_version
        self.hw_version = hw_version

        #: Fault knob: send nothing (not even heartbeats) and ignore every frame.
        self.silent = False
        #: Fault knob: False stops the cyclic heartbeat only.
        self.heartbeat_enabled = True
        #: Realism knobs (hubotd.sim_backend.realism): each heartbeat late by up to this many
        #: s (uniform), and the share of cyclic messages followed by an error frame on the bus.
        self.heartbeat_jitter_s = 0.0
        self.error_frame_rate = 0.0
        self._realism_rng = random.Random(node_id)
        self._heartbeat_delay = 0.0

        self._lock = threading.RLock()
        self.axis_state: int = cs.AxisState.IDLE
        self.axis_error = 0
        self.disarm_reason = 0
        self.procedure_result: int = cs.ProcedureResult.SUCCESS
        self.control_mode: int = cs.ControlMode.POSITION
        self.input_mode: int = cs.InputMode.PASSTHROUGH
        self.input_pos = 0.0  # rev
        self.input_vel = 0.0  # rev/s
        self.input_torque = 0.0  # Nm
        self.vel_ff = 0.0
        self.torque_ff = 0.0
        self.vel_limit = 2.0  # rev/s, firmware default
        self.current_limit = 10.0  # A
        self.traj_vel_limit = 2.0  # rev/s
        self.traj_accel_limit = 0.5  # rev/s²
        self.traj_decel_limit = 0.5  # rev/s²
        self.traj_inertia = 0.0
        self.pos_gain = 20.0
        self.vel_gain = 0.16
        self.vel_integrator_gain = 0.32
        self.watchdog_enabled = False
        self.watchdog_timeout = 0.0  # s
        #: The axis's time: the wall clock, or its ``clock`` on an inline bus (see start()).
        self._now: Callable[[], float] = time.monotonic
        self._inline = callable(getattr(bus, "serve_inline", None))
        self._next_heartbeat = self._next_estimate = 0.0
        self._last_feed = time.monotonic()
        self.counters: Counter[str] = Counter()
        #: Frames refused by kind (see the module docstring); every kind is there from the
        #: start, so a copy taken on another thread never sees the dict change size.
        self.decode_errors: Counter[str] = Counter(dict.fromkeys(DECODE_ERROR_KINDS, 0))
        self._refusals_logged_at: dict[str, float] = {}
        self._refusals_unlogged: Counter[str] = Counter()

        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._started = False

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> None:
        """Attach to the bus and start sending. Idempotent."""
        with self._lock:
            if self._started:
                return
            self._started = True
            self._stop.clear()
            if self._inline:
                # Lockstep in one process: the owner ticks the axis when its clock advances.
                self._now = self.clock.now
                self._last_feed = self._next_heartbeat = self._next_estimate = self._now()
                _BusFanout.attach(self.bus, self)
                return
            _BusFanout.attach(self.bus, self)
            self._thread = threading.Thread(
                target=self._run, name=f"emulated-odrive-node{self.node_id}", daemon=True
            )
            self._thread.start()

    def stop(self, timeout: float = 1.0) -> None:
        """Stop sending and detach from the bus, within ``timeout`` seconds. Idempotent."""
        with self._lock:
            if not self._started:
                return
            self._started = False
            thread, self._thread = self._thread, None
        deadline = time.monotonic() + timeout
        self._stop.set()
        if thread is not None:
            thread.join(max(deadline - time.monotonic(), 0.0))
        _BusFanout.detach(self.bus, self, max(deadline - time.monotonic(), 0.0))

    # ------------------------------------------------------------------ fault knobs

    def inject_error(self, bits: int) -> None:
        """Set axis error ``bits`` (:class:`~hubotd.protocol.cansimple.AxisError`), go IDLE."""
        with self._lock:
            self._disarm(bits)

    # ------------------------------------------------------------------ state

    def decode_error_counts(self) -> dict[str, int]:
        """How many received frames this axis refused, by kind (every kind, 0 included).

        The kinds are :func:`~hubotd.protocol.cansimple.decode_error_kind`'s:
        ``short_frame``, ``unknown_command``, ``bad_length``, ``bad_node_id``, ``bad_frame``.
        """
        with self._lock:
            return dict(self.decode_errors)

    def position(self) -> float:
        """The shaft position in rev."""
        return self.actuator.state().position / TWO_PI

    def heartbeat(self) -> cs.Heartbeat:
        with self._lock:
            state = self.actuator.state()
            settled = abs(state.position / TWO_PI - self.input_pos) < 1e-3
            done = self.control_mode != cs.ControlMode.POSITION or (
                settled and abs(state.velocity) < 1e-2
            )
            return cs.Heartbeat(self.axis_error, self.axis_state, self.procedure_result, done)

    # ------------------------------------------------------------------ cyclic messages

    def tick(self) -> None:
        """On an inline bus: the watchdog and the cyclic messages due at the clock's time now.

        What the thread does once per wake-up on other buses; call it after every advance of
        the axis's clock. Does nothing before start() or after stop(), or on a threaded bus.
        """
        if not (self._inline and self._started):
            return
        now = self._now()
        self._check_watchdog(now)
        cyclic = not self.silent and self.node_id != cs.UNADDRESSED_NODE_ID
        if now >= self._next_estimate:
            self._next_estimate = _next_deadline(self._next_estimate, self.encoder_period, now)
            if cyclic:
                self._send_cyclic(self._answer(cs.Command.GET_ENCODER_ESTIMATES))
        if now >= self._next_heartbeat + self._heartbeat_delay:
            self._next_heartbeat = _next_deadline(self._next_heartbeat, self.heartbeat_period, now)
            self._heartbeat_delay = self._jitter()
            if cyclic and self.heartbeat_enabled:
                self._send_cyclic(self.heartbeat())

    def _run(self) -> None:
        next_heartbeat = next_estimate = time.monotonic()
        while not self._stop.is_set():
            now = time.monotonic()
            self._check_watchdog(now)
            cyclic = not self.silent and self.node_id != cs.UNADDRESSED_NODE_ID
            if now >= next_estimate:
                next_estimate = _next_deadline(next_estimate, self.encoder_period, now)
                if cyclic:
                    self._send_cyclic(self._answer(cs.Command.GET_ENCODER_ESTIMATES))
            if now >= next_heartbeat + self._heartbeat_delay:
                next_heartbeat = _next_deadline(next_heartbeat, self.heartbeat_period, now)
                self._heartbeat_delay = self._jitter()
                if cyclic and self.heartbeat_enabled:
                    self._send_cyclic(self.heartbeat())
            wake = min(next_estimate, next_heartbeat + self._heartbeat_delay, now + 0.01)
            self._stop.wait(max(wake - time.monotonic(), 0.0005))

    def _check_watchdog(self, now: float) -> None:
        with self._lock:
            if (
                self.watchdog_enabled
                and self.watchdog_timeout > 0
                and self.axis_state == cs.AxisState.CLOSED_LOOP_CONTROL
                and now - self._last_feed > self.watchdog_timeout
            ):
                self.counters["watchdog_trips"] += 1
                log.info("emulated ODrive node %d: watchdog expired", self.node_id)
                self._disarm(cs.AxisError.WATCHDOG_TIMER_EXPIRED)

    def _jitter(self) -> float:
        """The next heartbeat's lateness (the realism's jitter; 0 on an ideal twin)."""
        j = self.heartbeat_jitter_s
        return self._realism_rng.uniform(0.0, j) if j > 0 else 0.0

    def seed_realism(self, seed: int) -> None:
        """Restart the realism's random stream: a run with the same seed is the same run."""
        self._realism_rng = random.Random(seed * 1000 + self.node_id)

    def _send_cyclic(self, message: cs.Message) -> None:
        """A cyclic message, and now and then (the realism's rate) an error frame after it."""
        self._send(message)
        rate = self.error_frame_rate
        if rate > 0 and self._realism_rng.random() < rate:
            self.counters["error_frames"] += 1
            try:
                self.bus.send(can.Message(is_error_frame=True, dlc=0), timeout=_SEND_TIMEOUT)
            except (can.CanError, OSError) as exc:
                self.counters["tx_errors"] += 1
                log.log(_TRACE, "emulated ODrive node %d: error frame: %s", self.node_id, exc)

    def _send(self, message: cs.Message) -> None:
        frame = cs.encode(self.node_id, message)
        try:
            self.bus.send(_to_message(frame), timeout=_SEND_TIMEOUT)
        except (can.CanError, OSError) as exc:
            self.counters["tx_errors"] += 1
            log.log(_TRACE, "emulated ODrive node %d: send failed: %s", self.node_id, exc)
            return
        self.counters["tx_frames"] += 1

    # ------------------------------------------------------------------ received frames

    def on_frame(self, msg: can.Message) -> None:
        """One frame from the bus, as the bus's fan-out hands it over: the frames of this
        axis's node id and the broadcast ones. Answered here, in the caller's thread."""
        if self.silent:
            return
        try:
            node, message = cs.decode(_to_frame(msg))
        except ProtocolError as exc:
            self._refuse(msg, exc)
            return
        if node == cs.UNADDRESSED_NODE_ID:
            # Broadcast: only discovery and addressing are served (see the module docstring).
            discovery = isinstance(message, cs.Query) and message.command is cs.Command.ADDRESS
            if not (discovery or isinstance(message, cs.Address)):
                return
        elif node != self.node_id:
            return
        self.counters["rx_frames"] += 1
        with self._lock:
            replies = self._handle(message)
        for reply in replies:
            self._send(reply)

    def _refuse(self, msg: can.Message, exc: ProtocolError) -> None:
        """Count a frame that did not decode, by kind, and log it (at most once a second per
        kind, with the number not shown since), so a refusal is never silent and a flood of
        bad frames cannot flood the log."""
        kind = cs.decode_error_kind(exc)
        now = time.monotonic()
        with self._lock:  # frames may come from more than one sending thread on an inline bus
            self.decode_errors[kind] += 1
            self.counters["decode_errors"] += 1
            count = self.decode_errors[kind]
            logged_at = self._refusals_logged_at.get(kind)
            if logged_at is not None and now - logged_at < _REFUSAL_LOG_INTERVAL:
                self._refusals_unlogged[kind] += 1
                return
            self._refusals_logged_at[kind] = now
            unlogged = self._refusals_unlogged.pop(kind, 0)
        log.warning(
            "emulated ODrive node %d: refused frame %s (%s): %s; %d %s so far%s",
            self.node_id,
            _candump_text(msg),
            kind,
            exc,
            count,
            kind,
            f", {unlogged} not logged since the last line" if unlogged else "",
        )

    def _handle(self, message: cs.Message | cs.Query) -> list[cs.Message]:
        """Apply one message; returns the replies to send."""
        if isinstance(message, cs.Query):
            return [self._answer(message.command)]
        if isinstance(message, _FEEDING):
            self._last_feed = self._now()
        match message:
            case cs.Estop():
                self._disarm(cs.AxisError.ESTOP_REQUESTED)
            case cs.SetAxisState(requested_state=requested):
                self._request_state(int(requested))
            case cs.SetControllerMode(control_mode=control, input_mode=input_mode):
                self.control_mode, self.input_mode = int(control), int(input_mode)
            case cs.SetInputPos(pos=pos, vel_ff=vel_ff, torque_ff=torque_ff):
                self.input_pos, self.vel_ff, self.torque_ff = pos, vel_ff, torque_ff
            case cs.SetInputVel(vel=vel, torque_ff=torque_ff):
                self.input_vel, self.torque_ff = vel, torque_ff
            case cs.SetInputTorque(torque=torque):
                self.input_torque = torque
            case cs.SetLimits(velocity_limit=vel_limit, current_limit=current_limit):
                self.vel_limit, self.current_limit = vel_limit, current_limit
            case cs.SetTrajVelLimit(vel_limit=vel_limit):
                self.traj_vel_limit = vel_limit
            case cs.SetTrajAccelLimits(accel=accel, decel=decel):
                self.traj_accel_limit, self.traj_decel_limit = accel, decel
            case cs.SetTrajInertia(inertia=inertia):
                self.traj_inertia = inertia
            case cs.SetPosGain(pos_gain=gain):
                self.pos_gain = gain
            case cs.SetVelGains(vel_gain=gain, vel_integrator_gain=integrator):
                self.vel_gain, self.vel_integrator_gain = gain, integrator
            case cs.ClearErrors():
                self.axis_error = self.disarm_reason = 0
            case cs.Reboot(action=action):
                if action == cs.RebootAction.ENTER_DFU:
                    self.counters["ignored"] += 1
                else:
                    self._reboot()
            case cs.SetAbsolutePosition(pos=pos):
                self.actuator.set_position(pos * TWO_PI)
                self.input_pos = pos  # the goal moves with the estimate: no jump
            case cs.RxSdo():
                return self._sdo(message)
            case cs.Address(node_id=node_id, serial_number=serial):
                if serial == self.serial_number and node_id != self.node_id:
                    self.counters["node_id_changes"] += 1
                    log.info("emulated ODrive node %d: node id set to %d", self.node_id, node_id)
                    _BusFanout.move(self, node_id)
                return []
            case cs.EnterDfu():
                self.counters["ignored"] += 1
            case _:
                # A message that ODrives send (Heartbeat, a Get_* answer, TxSdo) on this axis's
                # id: the firmware does nothing with it. Counted, since on a sound bus only this
                # axis sends on its id, so it hints at two nodes with one id.
                self.counters["ignored_odrive_messages"] += 1
                return []
        self._push()
        return []

    def _answer(self, command: cs.Command) -> cs.Message:
        """The Get_* message for ``command`` (an RTR query or a cyclic message)."""
        if command is cs.Command.HEARTBEAT:
            return self.heartbeat()
        if command is cs.Command.GET_VERSION:
            hw, fw = self.hw_version, self.fw_version
            return cs.Version(2, hw[0], hw[1], hw[2], fw[0], fw[1], fw[2], 0)
        if command is cs.Command.ADDRESS:
            return cs.Address(self.node_id, self.serial_number)
        if command is cs.Command.GET_ERROR:
            return cs.GetError(self.axis_error, self.disarm_reason)
        state = self.actuator.state()
        if command is cs.Command.GET_ENCODER_ESTIMATES:
            return cs.EncoderEstimates(state.position / TWO_PI, state.velocity / TWO_PI)
        if command is cs.Command.GET_IQ:
            return cs.Iq(state.current, state.current)
        if command is cs.Command.GET_TEMPERATURE:
            return cs.Temperature(state.temperature, state.temperature)
        torque = self.torque_constant * state.current
        if command is cs.Command.GET_TORQUES:
            return cs.Torques(torque, torque)
        if command is cs.Command.GET_BUS_VOLTAGE_CURRENT:
            power = abs(torque * state.velocity)
            return cs.BusVoltageCurrent(self.bus_voltage, power / self.bus_voltage)
        if command is cs.Command.GET_POWERS:
            mechanical = torque * state.velocity
            return cs.Powers(abs(mechanical), mechanical)
        raise AssertionError(f"no answer for {command!r}")  # pragma: no cover - QUERYABLE table

    def _request_state(self, requested: int) -> None:
        if requested == cs.AxisState.IDLE:
            self.axis_state = cs.AxisState.IDLE
        elif requested == cs.AxisState.CLOSED_LOOP_CONTROL:
            if self.axis_error:
                self.procedure_result = cs.ProcedureResult.DISARMED
                return
            self.axis_state = cs.AxisState.CLOSED_LOOP_CONTROL
            self.procedure_result = cs.ProcedureResult.SUCCESS
        elif requested in _CALIBRATION_STATES:
            if self.axis_error:
                self.procedure_result = cs.ProcedureResult.DISARMED
                return
            # Calibration is instantaneous here: it succeeds and the axis is IDLE again.
            self.counters["calibrations"] += 1
            self.axis_state = cs.AxisState.IDLE
            self.procedure_result = cs.ProcedureResult.SUCCESS
        else:
            self.counters["unsupported_states"] += 1

    def _sdo(self, message: cs.RxSdo) -> list[cs.Message]:
        ep = message.endpoint_id
        if ep == WATCHDOG_ENDPOINTS["axis0.config.watchdog_timeout"]:
            if message.opcode == cs.SdoOpcode.WRITE:
                (self.watchdog_timeout,) = _FLOAT.unpack(message.value)
                return []
            return [cs.TxSdo(ep, _FLOAT.pack(self.watchdog_timeout))]
        if ep == WATCHDOG_ENDPOINTS["axis0.config.enable_watchdog"]:
            if message.opcode == cs.SdoOpcode.WRITE:
                self.watchdog_enabled = message.value[0] != 0
                self._last_feed = self._now()  # enabling starts a fresh period
                return []
            return [cs.TxSdo(ep, bytes([int(self.watchdog_enabled), 0, 0, 0]))]
        self.counters["unknown_endpoints"] += 1
        return []

    def _disarm(self, bits: int) -> None:
        self.axis_error |= int(bits)
        self.disarm_reason |= int(bits)
        self.axis_state = cs.AxisState.IDLE
        self._push()

    def _reboot(self) -> None:
        self.counters["reboots"] += 1
        self.axis_error = self.disarm_reason = 0
        self.axis_state = cs.AxisState.IDLE
        self.procedure_result = cs.ProcedureResult.SUCCESS
        self.input_pos = self.position()
        self.input_vel = self.input_torque = 0.0
        self._push()

    def _push(self) -> None:
        """Tell the actuator what the controller does now."""
        enabled = self.axis_state == cs.AxisState.CLOSED_LOOP_CONTROL
        vel_limit = max(self.vel_limit, 0.0)
        if self.control_mode == cs.ControlMode.VELOCITY:
            velocity = max(-vel_limit, min(vel_limit, self.input_vel))
            command = ActuatorCommand(
                enabled=enabled,
                mode=DriveMode.VELOCITY,
                velocity=velocity * TWO_PI,
                max_velocity=vel_limit * TWO_PI,
            )
        elif self.control_mode == cs.ControlMode.POSITION:
            trap = self.input_mode == cs.InputMode.TRAP_TRAJ
            max_vel = min(self.traj_vel_limit, vel_limit) if trap else vel_limit
            command = ActuatorCommand(
                enabled=enabled,
                mode=DriveMode.POSITION,
                position=self.input_pos * TWO_PI,
                max_velocity=max_vel * TWO_PI,
                max_acceleration=self.traj_accel_limit * TWO_PI if trap else 0.0,
            )
        else:
            command = ActuatorCommand(enabled=enabled, mode=DriveMode.CURRENT)
        self.actuator.command(command)


def _next_deadline(previous: float, period: float, now: float) -> float:
    """The next tick of a cyclic message; after a stall it restarts from now (no burst)."""
    following = previous + period
    return following if following > now else now + period


class EmulatedODrive:
    """Several emulated axes on one bus, one per node id, started and stopped together.

    ``actuator_factory(node_id)`` makes each axis's actuator; by default a
    :class:`~hubotd.sim_backend.physics.FirstOrderActuator` on ``clock`` (real time by default).
    Extra keyword arguments go to every :class:`EmulatedODriveAxis`.
    """

    def __init__(
        self,
        bus: can.BusABC,
        node_ids: Iterable[int],
        *,
        clock: Clock | None = None,
        actuator_factory: Callable[[int], Actuator] | None = None,
        heartbeat_period: float = 0.1,
        encoder_period: float = 0.01,
    ) -> None:
        self.bus = bus
        self.clock: Clock = clock or MonotonicClock()
        clk = self.clock

        def default_actuator(_node: int) -> Actuator:
            return FirstOrderActuator(clk)

        make = actuator_factory or default_actuator
        self.axes: dict[int, EmulatedODriveAxis] = {
            node: EmulatedODriveAxis(
                node,
                bus,
                make(node),
                clk,
                heartbeat_period=heartbeat_period,
                encoder_period=encoder_period,
            )
            for node in node_ids
        }

    def __getitem__(self, node_id: int) -> EmulatedODriveAxis:
        return self.axes[node_id]

    def __iter__(self) -> Iterator[EmulatedODriveAxis]:
        return iter(self.axes.values())

    def decode_error_counts(self) -> dict[int, dict[str, int]]:
        """Each axis's :meth:`EmulatedODriveAxis.decode_error_counts`, by its node id now."""
        return {axis.node_id: axis.decode_error_counts() for axis in self.axes.values()}

    def start(self) -> None:
        for axis in self.axes.values():
            axis.start()

    def stop(self, timeout: float = 1.0) -> None:
        deadline = time.monotonic() + timeout
        for axis in self.axes.values():
            axis.stop(max(deadline - time.monotonic(), 0.0))

    def __enter__(self) -> EmulatedODrive:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
