"""How fast the twin runs: lockstep simulated seconds per wall second, and head-camera frames/s.

Lockstep: the whole robot on in-process links (in-memory serial pair, python-can ``virtual``),
a 100 Hz control cycle exactly as the daemon runs it — read and write the 12 servos through the
real Dynamixel driver, read and write the two wheels through the real ODrive driver — and
simulated time advancing one period per cycle. It runs twice, with each of the twin's physics:
``physics="none"`` (the emulated motors' own first-order model, what ``hubotd experiment``
uses by default) and ``physics="pybullet"`` (the full twin). The baseline, in the same run, is
PyBullet stepping the same world with no protocol at all: its ratio to the PyBullet lockstep is
what the wire protocols, emulators and drivers cost.

Camera: TinyRenderer frames of the head camera at 160×120 and 320×240, with a simulated person
in view.

The last line is a JSON object with at least ``lockstep_speed`` (simulated seconds per wall
second with ``physics="none"``, the same as ``lockstep_speed_physics_none``; the goal is
>= 20, printed beside it, not asserted), ``lockstep_speed_pybullet`` (the same with PyBullet;
also under its older name ``lockstep_sim_s_per_wall_s``), ``camera_fps_160x120`` and
``camera_fps_320x240``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

# Run as a script, this file's folder is first on sys.path, and benchmarks/protocol.py would
# shadow the ``protocol`` package.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import json
import math
import statistics
import time

import pybullet as p

from hubotd.drivers.base import ControlMode, JointConfig, JointLimits
from hubotd.drivers.cansimple import ODriveBus
from hubotd.drivers.dynamixel import DynamixelBus, DynamixelBusConfig
from hubotd.sim_backend.physics import ManualClock
from hubotd.sim_backend.robot import HUBOT_SERVOS, HUBOT_WHEELS, build_robot
from hubotd.sim_backend.world import HubotWorld

PERIOD = 0.01
#: The goal set for ``lockstep_speed`` (``physics="none"``), printed beside the figure.
GOAL_LOCKSTEP_SPEED = 20.0


def lockstep(sim_seconds: float, physics: str = "pybullet") -> tuple[float, float]:
    """(simulated seconds per wall second, wall seconds per control cycle) with ``physics``
    (``"pybullet"`` or ``"none"``, as :func:`hubotd.sim_backend.robot.build_robot` takes it)."""
    robot = build_robot(link="memory", physics=physics, clock="lockstep", period=PERIOD)
    robot.start()
    limits = JointLimits(-0.8, 2.4, velocity_max=3.0)
    dxl = DynamixelBus(
        "dxl",
        [JointConfig(n, i, limits=limits) for n, i in HUBOT_SERVOS.items()],
        DynamixelBusConfig(port="memory"),
        port=robot.serial_port,
    )
    wheels = ODriveBus(
        "can",
        [
            JointConfig(n, i, mode=ControlMode.VELOCITY, limits=JointLimits(velocity_max=20.0))
            for n, i in HUBOT_WHEELS.items()
        ],
        can_kwargs=robot.can_kwargs,
    )
    try:
        if not (dxl.configure() and dxl.activate()):
            raise SystemExit(f"dxl: {dxl.last_error}")
        if not (wheels.configure() and wheels.activate()):
            raise SystemExit(f"wheels: {wheels.last_error}")
        cycles = round(sim_seconds / PERIOD)
        t0 = time.perf_counter()
        for k in range(cycles):
            dxl.read()
            dxl.write({"r_shoulder_pitch": 0.6 * math.sin(0.02 * k), "r_elbow": 0.8})
            wheels.read()
            wheels.write({"wheel_left": 3.0, "wheel_right": 3.0})
        wall = time.perf_counter() - t0
        return cycles * PERIOD / wall, wall / cycles
    finally:
        wheels.shutdown()
        dxl.shutdown()
        robot.stop()


def raw_physics(sim_seconds: float) -> float:
    """Baseline: the same world stepped by PyBullet alone (simulated s per wall s)."""
    clock = ManualClock()
    world = HubotWorld(clock)
    try:
        for name in (*HUBOT_SERVOS, *HUBOT_WHEELS):
            world.actuator(name)
        t0 = time.perf_counter()
        for _ in range(round(sim_seconds / PERIOD)):
            clock.advance(PERIOD)
            world.sync()
        return sim_seconds / (time.perf_counter() - t0)
    finally:
        world.close()


def camera_fps(width: int, height: int, frames: int) -> float:
    """Frames per second of the head camera at ``width``×``height``, a person in view."""
    from hubotd.sim_backend.camera import HeadCamera
    from hubotd.sim_backend.people import SimulatedPerson

    clock = ManualClock()
    world = HubotWorld(clock)
    try:
        SimulatedPerson(world, distance=0.9)
        camera = HeadCamera(world, width=width, height=height)
        camera.render()  # warm-up
        times = []
        for _ in range(frames):
            t0 = time.perf_counter()
            camera.render()
            times.append(time.perf_counter() - t0)
        return 1.0 / statistics.median(times)
    finally:
        world.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seconds", type=float, default=5.0, help="lockstep run length")
    parser.add_argument("--frames", type=int, default=40, help="camera frames per size")
    args = parser.parse_args()

    none_rate, none_cycle_s = lockstep(args.sim_seconds, physics="none")
    rate, cycle_s = lockstep(args.sim_seconds, physics="pybullet")
    baseline = raw_physics(args.sim_seconds)
    out = {
        "control_period_s": PERIOD,
        "lockstep_speed": round(none_rate, 2),
        "lockstep_speed_physics_none": round(none_rate, 2),
        "lockstep_cycle_ms_physics_none": round(none_cycle_s * 1e3, 3),
        "lockstep_speed_pybullet": round(rate, 2),
        "lockstep_sim_s_per_wall_s": round(rate, 2),  # the older name of the PyBullet figure
        "lockstep_cycle_ms": round(cycle_s * 1e3, 3),
        "goal_lockstep_speed": GOAL_LOCKSTEP_SPEED,
        "baseline_physics_only_sim_s_per_wall_s": round(baseline, 2),
        "protocol_stack_cost_ratio": round(baseline / rate, 2),
        "camera_fps_160x120": round(camera_fps(160, 120, args.frames), 1),
        "camera_fps_320x240": round(camera_fps(320, 240, args.frames), 1),
        "pybullet_api_version": p.getAPIVersion(),
    }
    speed = "sim s / wall s"
    goal = f"{speed} (goal >= {GOAL_LOCKSTEP_SPEED:g})"
    rows = (
        ("lockstep, physics none:", out["lockstep_speed"], goal),
        ("lockstep, physics pybullet:", out["lockstep_speed_pybullet"], speed),
        ("baseline, pybullet only:", out["baseline_physics_only_sim_s_per_wall_s"], speed),
        ("camera 160×120:", out["camera_fps_160x120"], "fps"),
        ("camera 320×240:", out["camera_fps_320x240"], "fps"),
    )
    for label, value, unit in rows:
        print(f"{label:<29}{value:>8} {unit}".rstrip())
    print(json.dumps(out))


if __name__ == "__main__":
    main()
