"""Realism profiles: the twin's wires as rough as hardware's, from a TOML file.

The format and its refusals (one line naming the key); the shipped profiles; the knobs acting on
a real emulator (a Dynamixel bus over an in-memory link served on its own thread, an ODrive axis
on the lockstep CAN link on simulated time) and the same seed giving the same run; and the
command lines refusing a bad profile with exit 2 before anything starts.
"""

from __future__ import annotations

import itertools
import math
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import can
import numpy as np
import pytest
from support import HUBOTD

from hubotd.config import CONFIG_DIR, ConfigFileError, load_config
from hubotd.drivers.cansimple import message_to_frame
from hubotd.drivers.dynamixel import DynamixelBusConfig, DynamixelTransport
from hubotd.perception.sources import TwinCameraSource
from hubotd.protocol import cansimple as cs
from hubotd.sim_backend.camera import CameraFrame, FrameDelay, HeadCamera
from hubotd.sim_backend.can_lockstep import LockstepCanLink
from hubotd.sim_backend.odrive import EmulatedODriveAxis
from hubotd.sim_backend.people import SimulatedPerson
from hubotd.sim_backend.physics import FirstOrderActuator, ManualClock
from hubotd.sim_backend.realism import (
    NAMES,
    CameraRealism,
    CanRealism,
    Realism,
    RealismError,
    SerialRealism,
    load,
    parse,
)
from hubotd.sim_backend.robot import build_robot
from hubotd.sim_backend.world import HubotWorld


def test_the_shipped_profiles_load_and_order_from_ideal_to_rough() -> None:
    profiles = {name: load(name) for name in NAMES}
    assert profiles["ideal"].ideal and profiles["ideal"] == Realism(name="ideal")
    bench, rough = profiles["bench"], profiles["rough"]
    assert not bench.ideal and not rough.ideal
    assert bench.serial.latency_timer_ms == 1.0 and rough.serial.latency_timer_ms == 16.0
    assert rough.serial.crc_error_rate == 0.005 and rough.serial.lost_reply_rate == 0.002
    for knob in ("crc_error_rate", "lost_reply_rate", "garbage_rate"):
        assert getattr(bench.serial, knob) <= getattr(rough.serial, knob)
    assert bench.can.heartbeat_jitter_ms < rough.can.heartbeat_jitter_ms


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"serial": {"latency_ms": 3}}, "realism.serial.latency_ms: unknown key"),
        (
            {"serial": {"crc_error_rate": 1.5}},
            "realism.serial.crc_error_rate = 1.5: expected 0 .. 1",
        ),
        ({"can": {"heartbeat_jitter_ms": -1}}, "realism.can.heartbeat_jitter_ms = -1: expected 0"),
        ({"serial": {"lost_reply_rate": "often"}}, "lost_reply_rate = 'often': expected a number"),
        ({"hand": {}}, "realism: unknown key 'hand'"),
        ({"seed": -3}, "realism.seed = -3: expected an integer >= 0"),
        ({"serial": 3}, "realism.serial: expected a table"),
    ],
)
def test_a_bad_profile_is_one_line_naming_the_key(data: dict[str, object], message: str) -> None:
    with pytest.raises(RealismError) as info:
        parse(data, "bad")
    assert message in str(info.value) and "\n" not in str(info.value)


def test_a_profile_file_and_a_missing_one(tmp_path: Path) -> None:
    path = tmp_path / "mine.toml"
    path.write_text("seed = 7\n[serial]\nlatency_timer_ms = 4\n")
    mine = load(path)
    assert (mine.name, mine.seed, mine.serial.latency_timer_ms) == ("mine", 7, 4.0)
    assert mine.can == CanRealism()
    with pytest.raises(RealismError, match="expected one of ideal, bench, rough or a TOML file"):
        load(tmp_path / "nowhere.toml")
    (tmp_path / "broken.toml").write_text("[serial\n")
    with pytest.raises(RealismError, match="not valid TOML"):
        load(tmp_path / "broken.toml")


def _pings(realism: Realism, count: int) -> tuple[dict[str, int], float]:
    """``count`` pings of servo 1 through the real transport on a threaded in-memory twin with
    ``realism``: the transport's counters and the shortest round trip, s."""
    robot = build_robot(link="memory", physics="none", clock="realtime").start()
    try:
        robot.apply_realism(realism)
        config = DynamixelBusConfig(port="twin", setup_retries=0, setup_timeout=0.05)
        transport = DynamixelTransport("dxl", config, port=robot.serial_port)
        transport.open()
        shortest = float("inf")
        try:
            for _ in range(count):
                t0 = time.monotonic()
                if transport.ping(1):  # [] for a lost or a corrupted reply
                    shortest = min(shortest, time.monotonic() - t0)
            return transport.counters(), shortest
        finally:
            transport.close()
    finally:
        robot.stop()


def test_serial_knobs_act_on_the_wire_and_a_seed_repeats_the_run() -> None:
    rough = Realism(
        name="test",
        seed=5,
        serial=SerialRealism(latency_timer_ms=4.0, crc_error_rate=0.2, lost_reply_rate=0.1),
    )
    counters, shortest = _pings(rough, 100)
    # Every reply waited in the "adapter" at least its latency timer.
    assert shortest >= 0.004
    assert counters.get("crc_errors", 0) > 0 and counters.get("timeouts", 0) > 0
    again, _ = _pings(rough, 100)
    assert (again.get("crc_errors"), again.get("timeouts")) == (
        counters.get("crc_errors"),
        counters.get("timeouts"),
    )
    clean, _ = _pings(Realism(), 50)
    assert clean.get("crc_errors", 0) == 0 and clean.get("timeouts", 0) == 0


def _heartbeats(realism: CanRealism, seconds: float = 3.0) -> tuple[list[float], int]:
    """Heartbeat times (simulated s) and error frames an axis sends over ``seconds`` of
    simulated time on the lockstep link, ticked every millisecond."""
    clock = ManualClock()
    link = LockstepCanLink.open()
    axis = EmulatedODriveAxis(0, link.end(), FirstOrderActuator(clock), clock)
    axis.heartbeat_jitter_s = realism.heartbeat_jitter_ms / 1000.0
    axis.error_frame_rate = realism.error_frame_rate
    axis.seed_realism(3)
    listener = link.end()
    beats: list[float] = []
    errors = [0]

    def on(msg: can.Message) -> None:
        if msg.is_error_frame:
            errors[0] += 1
            return
        _, message = cs.decode(message_to_frame(msg))
        if isinstance(message, cs.Heartbeat):
            beats.append(clock.now())

    listener.serve_inline(on)
    axis.start()
    try:
        for _ in range(int(seconds * 1000)):
            clock.advance(0.001)
            axis.tick()
    finally:
        axis.stop()
        link.close()
    return beats, errors[0]


def test_can_knobs_jitter_heartbeats_and_add_error_frames() -> None:
    steady, none = _heartbeats(CanRealism())
    gaps = [b - a for a, b in itertools.pairwise(steady)]
    assert none == 0 and max(gaps) - min(gaps) < 0.0025  # every 100 ms, to a tick
    jittered, errors = _heartbeats(CanRealism(heartbeat_jitter_ms=30.0, error_frame_rate=0.05))
    gaps = [b - a for a, b in itertools.pairwise(jittered)]
    assert max(gaps) - min(gaps) > 0.01 and all(0.07 <= g <= 0.131 for g in gaps)
    assert errors > 0
    assert _heartbeats(CanRealism(heartbeat_jitter_ms=30.0, error_frame_rate=0.05)) == (
        jittered,
        errors,
    )


def test_twin_table_in_the_config(tmp_path: Path) -> None:
    sim = (CONFIG_DIR / "sim.toml").read_text()
    path = tmp_path / "r.toml"
    path.write_text(sim + '\n[twin]\nrealism = "bench"\n')
    assert load_config(path).realism.name == "bench"
    assert load_config(CONFIG_DIR / "sim.toml").realism.ideal
    (tmp_path / "mine.toml").write_text("[serial]\ncrc_error_rate = 2\n")
    path.write_text(sim + '\n[twin]\nrealism = "mine.toml"\n')  # relative to the config file
    with pytest.raises(ConfigFileError) as info:
        load_config(path)
    assert len(info.value.problems) == 1
    assert "twin.realism" in info.value.problems[0] and "crc_error_rate" in info.value.problems[0]


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--sim", "--realism", "nowhere.toml"],
        ["run", "--realism", "rough"],  # needs --sim
        ["twin", "--endpoints", "e.json", "--realism", "bad.toml"],
    ],
)
def test_the_command_lines_refuse_a_bad_profile_before_starting(
    tmp_path: Path, argv: list[str]
) -> None:
    (tmp_path / "bad.toml").write_text("[serial]\nlost_reply_rate = -0.1\n")
    done = subprocess.run([HUBOTD, *argv], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.strip().splitlines()) == 1 and "realism" in done.stderr
    assert not (tmp_path / "e.json").exists()


# ---------------------------------------------------------------------------- the camera


@pytest.fixture
def world() -> Iterator[tuple[HubotWorld, ManualClock]]:
    clock = ManualClock()
    w = HubotWorld(clock)
    SimulatedPerson(w, distance=0.8, bearing=0.0, posture="standing")
    yield w, clock
    w.close()


def test_a_rough_camera_adds_noise_exposure_swings_and_depth_noise(
    world: tuple[HubotWorld, ManualClock],
) -> None:
    w, clock = world
    clean = HeadCamera(w).render()
    assert np.array_equal(HeadCamera(w, realism=CameraRealism()).render().rgb, clean.rgb)
    noisy = HeadCamera(w, realism=CameraRealism(noise_sigma=6.0), seed=1).render()
    diff = noisy.rgb.astype(np.float64) - clean.rgb.astype(np.float64)
    mid = (clean.rgb > 20) & (clean.rgb < 235)  # where clipping does not cut the noise
    assert 5.0 < float(diff[mid].std()) < 7.0
    assert np.array_equal(noisy.segmentation, clean.segmentation)  # the ground truth is kept
    again = HeadCamera(w, realism=CameraRealism(noise_sigma=6.0), seed=1).render()
    assert np.array_equal(again.rgb, noisy.rgb)  # the same seed, the same frame
    # Auto exposure hunting: the gain is 1 + swing · sin(2π t / period) at the frame's time.
    swing = CameraRealism(exposure_swing=0.3, exposure_period_s=8.0)
    clock.advance(2.0)
    bright = HeadCamera(w, realism=swing).render()
    clean = HeadCamera(w).render()  # the same moment of the world
    dark_region = clean.rgb < 150
    ratio = bright.rgb[dark_region].astype(np.float64).mean() / clean.rgb[dark_region].mean()
    gain = 1.0 + 0.3 * math.sin(2.0 * math.pi * bright.timestamp / 8.0)
    assert bright.timestamp > 0.1 and gain > 1.02
    assert ratio == pytest.approx(gain, abs=0.02)
    # Depth noise grows with the distance squared.
    rough = HeadCamera(w, realism=CameraRealism(depth_noise_mm_at_1m=10.0), seed=2).render()
    clean = HeadCamera(w).render()
    error = rough.depth.astype(np.float64) - clean.depth
    near = (clean.depth > 0.5) & (clean.depth < 1.2)
    far = (clean.depth > 2.0) & (clean.depth < 7.0)
    assert near.any() and far.any()
    assert float(error[far].std()) > 3 * float(error[near].std()) > 0.003


def _frame(t: float) -> CameraFrame:
    blank = np.zeros((2, 2, 3), np.uint8)
    return CameraFrame(
        rgb=blank,
        depth=np.zeros((2, 2), np.float32),
        segmentation=np.zeros((2, 2), np.int32),
        timestamp=t,
        view=np.eye(4),
        projection=np.eye(4),
    )


def test_the_delay_line_is_late_and_loses_frames() -> None:
    delay = FrameDelay(CameraRealism(latency_ms=90.0))
    out = [delay.push(_frame(k / 30)) for k in range(30)]  # 30 fps for a second
    assert out[:2] == [None, None]  # nothing 90 ms old yet
    for k, frame in enumerate(out):
        if frame is not None:
            assert k / 30 - frame.timestamp >= 0.09 - 1e-9
            assert k / 30 - frame.timestamp < 0.09 + 1 / 30
    assert sum(f is not None for f in out) >= 27
    lossy = [FrameDelay(CameraRealism(drop_rate=0.3), seed=4) for _ in range(2)]
    runs = [[d.push(_frame(k / 30)) is None for k in range(300)] for d in lossy]
    assert runs[0] == runs[1] and 60 < sum(runs[0]) < 120
    assert all(d.push(_frame(0.0)) is None for d in [FrameDelay(CameraRealism(drop_rate=1.0))])


def test_the_twin_camera_source_reads_through_the_delay_line(
    world: tuple[HubotWorld, ManualClock],
) -> None:
    w, clock = world
    source = TwinCameraSource(HeadCamera(w, realism=CameraRealism(latency_ms=100.0)))
    assert source.read() is None  # the first frame is not 100 ms old yet
    clock.advance(0.15)
    frame = source.read()
    assert frame is not None and frame.timestamp == pytest.approx(0.0)
