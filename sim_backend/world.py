"""The PyBullet world of the twin: Hubot on a floor, stepped to the clock, behind the emulators.

The emulated servos and ODrives (``sim_backend/dynamixel.py``, ``feetech.py``, ``odrive.py``)
delegate their shafts to :class:`JointActuator` objects made here, so a goal written over the
real wire protocol moves a simulated joint, and present position, velocity, current and
temperature are read back from the simulation. The world is stepped **on demand**: whenever an
actuator is asked for its state or given a command, the world first steps (fixed
``time_step``) until it has caught up with ``clock.now()``. So the clock decides the mode:

- lockstep: a :class:`~hubotd.sim_backend.physics.ManualClock` advanced one control period per
  bus cycle (see :func:`hubotd.sim_backend.layout.lockstep_hook`) — deterministic and as fast as
  the CPU allows;
- real time: a :class:`~hubotd.sim_backend.physics.MonotonicClock` — the world keeps up with the
  wall.

Joint models, per motor:

- servo position modes: the goal is followed through a trapezoidal profile (the servo's Profile
  Velocity and Acceleration), and the profile's setpoint is tracked by PyBullet's position motor
  with the joint's URDF effort as the maximum torque; torque off leaves a small back-drive
  friction (the gearbox), so an arm sinks under gravity;
- velocity mode (wheels): the goal velocity is ramped within the acceleration limit;
- current = applied motor torque / torque constant; temperature rises with current² and relaxes
  to ambient (the same model as the simple actuator).

PyBullet's client is not thread-safe: every call goes through :attr:`HubotWorld.lock`.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pybullet as p
import pybullet_data

from hubotd import resources
from hubotd.sim_backend.physics import (
    ActuatorCommand,
    ActuatorState,
    Clock,
    DriveMode,
    MotorModelParams,
)

URDF = resources.urdf()

#: Simulation step. 240 Hz is PyBullet's default and stable for this robot's masses.
TIME_STEP = 1.0 / 240.0
#: At most this much simulated time is caught up in one sync (after a long pause in real time
#: the world jumps instead of freezing the emulators for seconds of computation).
MAX_CATCH_UP = 0.5


@dataclass(frozen=True, slots=True)
class JointModel:
    """Motor parameters of one joint. Defaults: an XM430-W350 at 12 V."""

    torque_constant: float = 4.1 / 2.3  # N·m per A (stall torque / stall current)
    max_acceleration: float = 40.0  # rad/s², when the profile leaves it free
    backdrive_friction: float = 0.3  # N·m resisting motion with torque off (gearbox)
    position_gain: float = 0.6  # PyBullet position-motor gains (per step)
    velocity_gain: float = 1.0
    thermal: MotorModelParams = field(default_factory=MotorModelParams)


WHEEL_MODEL = JointModel(
    torque_constant=0.083 * 8,  # 8.27/Kv: an ODrive hub motor through its tyre, ~0.66 N·m/A
    max_acceleration=20.0,
    backdrive_friction=0.05,
)


class JointActuator:
    """One simulated joint as an :class:`~hubotd.sim_backend.physics.Actuator`."""

    def __init__(self, world: HubotWorld, name: str, index: int, model: JointModel) -> None:
        self.world = world
        self.name = name
        self.index = index
        self.model = model
        info = p.getJointInfo(world.robot, index, physicsClientId=world.client)
        self.effort = float(info[10]) if info[10] > 0 else 10.0
        self.velocity_limit = float(info[11]) if info[11] > 0 else 10.0
        self.lower, self.upper = float(info[8]), float(info[9])
        self._cmd = ActuatorCommand()
        self._setpoint = 0.0
        self._setpoint_vel = 0.0
        self._position = 0.0
        self._velocity = 0.0
        self._torque = 0.0
        self._temperature = model.thermal.ambient_temperature
        #: Extra heat in °C/s (fault injection).
        self.extra_heating = 0.0

    # The Actuator protocol ------------------------------------------------------------

    def command(self, cmd: ActuatorCommand) -> None:
        with self.world.lock:
            self.world.sync()
            if cmd.enabled and not self._cmd.enabled:
                # Torque on: the profile starts where the joint is, at rest.
                self._setpoint, self._setpoint_vel = self._position, 0.0
            self._cmd = cmd

    def state(self) -> ActuatorState:
        with self.world.lock:
            self.world.sync()
            current = self._torque / self.model.torque_constant
            return ActuatorState(self._position, self._velocity, current, self._temperature)

    def set_position(self, position: float) -> None:
        with self.world.lock:
            self.world.sync()
            p.resetJointState(
                self.world.robot, self.index, position, 0.0, physicsClientId=self.world.client
            )
            self._position = self._setpoint = position
            self._velocity = self._setpoint_vel = 0.0

    # Called by the world, under its lock ----------------------------------------------

    def before_step(self, dt: float) -> None:
        """Before a physics step of ``dt`` s: the latest command as PyBullet motor control."""
        cmd, m = self._cmd, self.model
        client, robot = self.world.client, self.world.robot
        if not cmd.enabled or cmd.mode is DriveMode.CURRENT:
            p.setJointMotorControl2(
                robot, self.index, p.VELOCITY_CONTROL, targetVelocity=0.0,
                force=m.backdrive_friction, physicsClientId=client,
            )  # fmt: skip
            return
        vmax = self.velocity_limit
        if cmd.max_velocity > 0:
            vmax = min(vmax, cmd.max_velocity)
        amax = cmd.max_acceleration if cmd.max_acceleration > 0 else m.max_acceleration
        if cmd.mode is DriveMode.VELOCITY:
            goal_v = max(-vmax, min(vmax, cmd.velocity))
            dv = max(-amax * dt, min(amax * dt, goal_v - self._setpoint_vel))
            self._setpoint_vel += dv
            p.setJointMotorControl2(
                robot, self.index, p.VELOCITY_CONTROL, targetVelocity=self._setpoint_vel,
                force=self.effort, physicsClientId=client,
            )  # fmt: skip
            return
        # Position: a trapezoidal profile toward the goal, tracked by the position motor.
        goal = (
            min(max(cmd.position, self.lower), self.upper)
            if self.lower < self.upper
            else cmd.position
        )
        error = goal - self._setpoint
        stop = math.sqrt(2.0 * amax * abs(error))
        target_v = math.copysign(min(vmax, stop), error) if abs(error) > 1e-9 else 0.0
        dv = max(-amax * dt, min(amax * dt, target_v - self._setpoint_vel))
        self._setpoint_vel += dv
        step = self._setpoint_vel * dt
        if abs(step) >= abs(error):  # arrive exactly instead of oscillating around the goal
            self._setpoint, self._setpoint_vel = goal, 0.0
        else:
            self._setpoint += step
        p.setJointMotorControl2(
            robot, self.index, p.POSITION_CONTROL, targetPosition=self._setpoint,
            targetVelocity=self._setpoint_vel, force=self.effort,
            positionGain=m.position_gain, velocityGain=m.velocity_gain, physicsClientId=client,
        )  # fmt: skip

    def after_step(self, dt: float) -> None:
        """After a physics step of ``dt`` s (0: none yet): the joint's state as PyBullet has
        it, and the motor's temperature carried forward."""
        pos, vel, _reaction, torque = p.getJointState(
            self.world.robot, self.index, physicsClientId=self.world.client
        )
        self._position, self._velocity, self._torque = float(pos), float(vel), float(torque)
        th = self.model.thermal
        current = abs(self._torque) / self.model.torque_constant
        heat = th.heating * current * current + self.extra_heating
        self._temperature += (
            heat - (self._temperature - th.ambient_temperature) / th.cooling_time
        ) * dt


class HubotWorld:
    """A PyBullet world (DIRECT, or GUI on request) with Hubot standing at the origin."""

    def __init__(
        self,
        clock: Clock,
        *,
        gui: bool = False,
        time_step: float = TIME_STEP,
        urdf: Path = URDF,
    ) -> None:
        self.clock = clock
        self.time_step = time_step
        self.lock = threading.RLock()
        self.client = p.connect(p.GUI if gui else p.DIRECT)
        c = self.client
        p.setGravity(0, 0, -9.81, physicsClientId=c)
        p.setTimeStep(time_step, physicsClientId=c)
        p.setAdditionalSearchPath(pybullet_data.getDataPath(), physicsClientId=c)
        self.floor = p.loadURDF("plane.urdf", physicsClientId=c)
        self.robot = p.loadURDF(str(urdf), [0, 0, 0], physicsClientId=c)
        self.joint_index: dict[str, int] = {}
        self.link_index: dict[str, int] = {}
        for i in range(p.getNumJoints(self.robot, physicsClientId=c)):
            info = p.getJointInfo(self.robot, i, physicsClientId=c)
            self.joint_index[info[1].decode()] = i
            self.link_index[info[12].decode()] = i
            # PyBullet's default velocity motors would hold every joint: release them; each
            # actuator drives its own joint from the first step on.
            p.setJointMotorControl2(self.robot, i, p.VELOCITY_CONTROL, force=0, physicsClientId=c)
        # Casters roll freely: no friction on them.
        for name in ("caster_front_link", "caster_rear_link"):
            p.changeDynamics(
                self.robot, self.link_index[name], lateralFriction=0.0, physicsClientId=c
            )
        for name in ("wheel_left_link", "wheel_right_link"):
            p.changeDynamics(
                self.robot, self.link_index[name], lateralFriction=1.0, physicsClientId=c
            )
        self.actuators: dict[str, JointActuator] = {}
        self._t = clock.now()
        self.steps = 0
        #: Called under the lock after every step (simulated people move here).
        self.step_hooks: list[Callable[[float], None]] = []

    def actuator(self, name: str) -> JointActuator:
        """The actuator of joint ``name`` (made on first use)."""
        with self.lock:
            if name not in self.actuators:
                if name not in self.joint_index:
                    raise KeyError(f"Hubot's URDF has no joint {name!r}")
                model = WHEEL_MODEL if name.startswith("wheel_") else JointModel()
                act = JointActuator(self, name, self.joint_index[name], model)
                act.after_step(0.0)
                self.actuators[name] = act
            return self.actuators[name]

    @property
    def sim_time(self) -> float:
        return self.steps * self.time_step

    def sync(self) -> int:
        """Step until the world has caught up with the clock; the number of steps taken."""
        with self.lock:
            behind = self.clock.now() - self._t
            if behind > MAX_CATCH_UP:
                self._t = self.clock.now() - MAX_CATCH_UP
                behind = MAX_CATCH_UP
            n = int(behind / self.time_step + 1e-9)
            dt = self.time_step
            for _ in range(n):
                for act in self.actuators.values():
                    act.before_step(dt)
                p.stepSimulation(physicsClientId=self.client)
                self.steps += 1
                for act in self.actuators.values():
                    act.after_step(dt)
                for hook in self.step_hooks:
                    hook(self.sim_time)
            self._t += n * dt
            return n

    def base_pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) of the base in the world: ground truth, for tests and experiments."""
        with self.lock:
            self.sync()
            pos, orn = p.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)
            yaw = p.getEulerFromQuaternion(orn)[2]
            return float(pos[0]), float(pos[1]), float(yaw)

    def to_base_frame(self, point_world: Sequence[float]) -> tuple[float, float, float]:
        """A world point in ``base_link``'s frame (the robot frame targets are given in): ground
        truth, for tests and experiments."""
        with self.lock:
            self.sync()
            pos, orn = self._base_link_frame()
            inv_pos, inv_orn = p.invertTransform(pos, orn)
            local, _ = p.multiplyTransforms(
                inv_pos, inv_orn, list(point_world), [0, 0, 0, 1], physicsClientId=self.client
            )
            return float(local[0]), float(local[1]), float(local[2])

    def to_world_frame(self, point_base: Sequence[float]) -> tuple[float, float, float]:
        """A point given in ``base_link``'s frame, in the world."""
        with self.lock:
            self.sync()
            pos, orn = self._base_link_frame()
            world, _ = p.multiplyTransforms(
                pos, orn, list(point_base), [0, 0, 0, 1], physicsClientId=self.client
            )
            return float(world[0]), float(world[1]), float(world[2])

    def _base_link_frame(self) -> tuple[tuple[float, ...], tuple[float, ...]]:
        # PyBullet's base pose is the base's centre of mass, not the URDF's base_link frame:
        # undo the base's local inertial offset (0.2 m up for Hubot) to get the frame the
        # kinematics and the targets are given in.
        c = self.client
        pos, orn = p.getBasePositionAndOrientation(self.robot, physicsClientId=c)
        info = p.getDynamicsInfo(self.robot, -1, physicsClientId=c)
        inv_pos, inv_orn = p.invertTransform(info[3], info[4])
        frame_pos, frame_orn = p.multiplyTransforms(pos, orn, inv_pos, inv_orn)
        return tuple(frame_pos), tuple(frame_orn)

    def link_pose(self, link: str) -> tuple[tuple[float, float, float], tuple[float, ...]]:
        """World position and orientation (quaternion xyzw) of a link's frame."""
        with self.lock:
            state = p.getLinkState(
                self.robot, self.link_index[link], computeForwardKinematics=True,
                physicsClientId=self.client,
            )  # fmt: skip
            x, y, z = state[4]
            return (float(x), float(y), float(z)), tuple(float(v) for v in state[5])

    def close(self) -> None:
        with self.lock:
            if self.client >= 0:
                p.disconnect(self.client)
                self.client = -1
