"""The hand-to-hand target from vision (issue 16, item 2): locate an offered hand in 3-D.

From the pure geometry (back-projection against PyBullet's own camera matrices, the two depth
estimates on known shapes) through the locator on the lockstep twin with a simulated person, to
``hubotd experiment handover --target-from vision`` and ``hubotd run --sim --offer`` in the
``handover`` mode, scored over Zenoh like a person would.
"""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hubotd.perception.locate import (
    CameraIntrinsics,
    HandTargetParams,
    back_project,
    depth_from_image,
    depth_from_size,
)
from hubotd.planning.kinematics import camera_pose, camera_to_base, look_angles

# Zenoh sessions here are built by hubotd.api.session.loopback_config: multicast and gossip
# scouting off, 127.0.0.1 endpoints only (the network rule).

BIN = Path(sys.executable).parent
REPO = Path(__file__).resolve().parents[1]


def hubotd(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "hubotd.cli", *args],
        capture_output=True, text=True, timeout=timeout, check=False,
    )  # fmt: skip


# ---------------------------------------------------------------------- pure geometry


def test_look_angles_put_the_point_on_the_optical_axis() -> None:
    for point in ([0.36, -0.25, 0.92], [0.8, 0.3, 1.4], [0.5, -0.6, 0.6]):
        pan, tilt = look_angles(point)
        pose = camera_pose(pan, tilt)
        local = pose[:3, :3].T @ (np.array(point) - pose[:3, 3])
        assert local[0] > 0  # in front of the eye
        assert abs(local[1]) < 1e-4 and abs(local[2]) < 1e-4, (point, local)
    # Down and to the right of the robot: the head turns right (negative pan) and looks down.
    pan, tilt = look_angles([0.36, -0.25, 0.92])
    assert pan < -0.3 and tilt > 0.3


def test_depth_from_a_depth_image_of_a_sphere_finds_its_centre() -> None:
    # An analytic depth image of a sphere of radius R whose centre is z_c along the axis
    # (orthographic: at 0.5 m a 4.5 cm glove spans 5°, close enough).
    r, z_c, px = 0.045, 0.62, 0.001  # 1 mm pixels
    n = 121
    ys, xs = np.mgrid[:n, :n]
    rho2 = ((xs - 60) * px) ** 2 + ((ys - 60) * px) ** 2
    inside = rho2 < r * r
    depth = np.full((n, n), np.nan)
    depth[inside] = z_c - np.sqrt(r * r - rho2[inside])
    assert depth_from_image(depth, inside, r) == pytest.approx(z_c, abs=0.002)
    assert depth_from_image(depth, np.zeros_like(inside), r) is None  # no glove pixel
    with pytest.raises(ValueError, match="one shape"):
        depth_from_image(depth, inside[:10], r)


def test_depth_from_the_gloves_apparent_size() -> None:
    camera = CameraIntrinsics(104.0, 79.5, 59.5)
    r = 0.045
    for d in (0.4, 0.7, 1.0):
        radius_px = camera.f * math.tan(math.asin(r / d))
        pixels = round(math.pi * radius_px**2)
        # On the axis the axial depth is the distance; the pixel count is rounded, so ~1 %.
        assert depth_from_size(pixels, camera.cx, camera.cy, camera, r) == pytest.approx(
            d, rel=0.02
        )
    assert depth_from_size(0, 80, 60, camera, r) is None


def test_the_params_refuse_what_cannot_work() -> None:
    with pytest.raises(ValueError, match="depth 'laser'"):
        HandTargetParams(depth="laser")
    with pytest.raises(ValueError, match="max_depth_m"):
        HandTargetParams(min_depth_m=1.0, max_depth_m=0.5)
    with pytest.raises(ValueError, match="look_at"):
        HandTargetParams(look_at=(0.3, float("nan"), 1.0))


def test_a_bad_hand_target_key_in_the_config_is_named(tmp_path: Path) -> None:
    from hubotd.config import load_config
    from hubotd.drivers.errors import ConfigError

    text = (REPO / "config" / "sim.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text + '\n[imitation.hand_target]\ndepth = "laser"\n')
    with pytest.raises(ConfigError, match="hand_target"):
        load_config(bad)


# ---------------------------------------------------------------------- on the twin


@pytest.fixture(scope="module")
def twin() -> Iterator[Any]:
    """The whole robot in PyBullet, lockstep, behind a daemon (as the experiments run it)."""
    from hubotd.app import App, AppConfig, TwinOptions
    from hubotd.behaviours.handover import LockstepWaiter
    from hubotd.config import load_config, sim_config_path

    config = load_config(sim_config_path())
    with App(AppConfig(config, twin=TwinOptions(), rate_hz=50, paced=False)) as app:
        assert app.robot is not None
        app.start_buses()
        yield config, app.robot, app.daemon_, LockstepWaiter(app.daemon_)


def test_back_projection_agrees_with_the_twins_own_camera(twin: Any) -> None:
    """Our URDF head kinematics and pinhole back-projection against PyBullet's view and
    projection matrices: the same world point, both ways."""
    from hubotd.perception.sources import TwinCameraSource
    from hubotd.service.daemon import MoveJoints
    from hubotd.sim_backend.camera import HeadCamera

    _config, robot, daemon, waiter = twin
    world = robot.world
    source = TwinCameraSource(HeadCamera(world, 160, 120))
    daemon.submit(MoveJoints(({"head_pan": -0.6, "head_tilt": 0.5},)))
    waiter.wait_until(
        lambda: (
            abs(daemon.positions["head_pan"] + 0.6) < 0.005
            and abs(daemon.positions["head_tilt"] - 0.5) < 0.005
        ),
        5.0,
    )
    frame = source.read()
    assert frame is not None and frame.intrinsics is not None and frame.depth is not None
    pan, tilt = daemon.positions["head_pan"], daemon.positions["head_tilt"]
    pose = camera_pose(pan, tilt)
    for point in ([0.4, -0.3, 0.9], [0.6, -0.2, 1.1], [0.35, -0.45, 0.8]):
        world_point = world.to_world_frame(point)
        u, v = source.camera.project(np.array([world_point]))[0]
        axial = float((pose[:3, :3].T @ (np.array(point) - pose[:3, 3]))[0])
        back = camera_to_base(back_project(u, v, axial, frame.intrinsics), pan, tilt)
        assert np.linalg.norm(back - np.array(point)) < 2e-3, (point, back)


def _locator(twin: Any, camera: Any = None, **params: Any) -> Any:
    from hubotd.behaviours.hand_target import HandLocator
    from hubotd.perception.sources import TwinCameraSource
    from hubotd.perception.ssga1 import HandDetector
    from hubotd.sim_backend.camera import HeadCamera

    config, robot, daemon, waiter = twin
    im = config.imitation
    return HandLocator(
        daemon, TwinCameraSource(HeadCamera(robot.world, 160, 120, realism=camera)), waiter,
        HandDetector(im.ssga1, np.random.default_rng(5)), params=HandTargetParams(**params),
        glove=im.glove,
    )  # fmt: skip


def _offered_and_located(
    world: Any, locator: Any, posture: str, point: list[float], seed: int
) -> tuple[Any, Any]:
    """A person who holds the hand out at ``point`` (base frame): what the locator found, and
    where the hand truly was."""
    from hubotd.sim_backend.people import SimulatedPerson, place_for_offer

    where = world.to_world_frame(point)
    distance, bearing = place_for_offer(world, where, posture)
    person = SimulatedPerson(world, distance=distance, bearing=bearing, posture=posture, seed=seed)
    try:
        person.offer_hand(where, 1.0)
        found = locator.locate()
        truth = np.array(world.to_base_frame(person.hand_position().tolist()))
    finally:
        person.remove()
    return found, truth


@pytest.mark.parametrize(
    ("depth", "bound_mm"),
    # The twin's depth image is exact, so what is left is the detection and the kinematics;
    # the glove's apparent size is a pixel-count estimate, some 2 cm at this distance.
    [("image", 10.0), ("glove-size", 45.0)],
)
def test_the_locator_finds_a_held_out_hand(twin: Any, depth: str, bound_mm: float) -> None:

    robot = twin[1]
    world = robot.world
    locator = _locator(twin, depth=depth)
    for k, (posture, point) in enumerate(
        [("standing", [0.34, -0.22, 1.05]), ("seated", [0.40, -0.30, 0.80])]
    ):
        found, truth = _offered_and_located(world, locator, posture, point, k)
        assert found is not None, (posture, point)
        assert found.depth_source == depth
        error_mm = 1000 * float(np.linalg.norm(np.array(found.target) - truth))
        assert error_mm < bound_mm, (posture, found, truth)
        # It waited for the hand to be held out: the offer takes 1 s of simulated time.
        assert found.time >= 1.0


def test_a_camera_that_drops_frames_still_finds_the_hand(twin: Any) -> None:
    # A real camera loses frames (a shared USB bus): each is waited past, never an error.
    from hubotd.sim_backend.realism import CameraRealism

    world = twin[1].world
    locator = _locator(twin, CameraRealism(drop_rate=0.3, latency_ms=50.0), depth="image")
    found, truth = _offered_and_located(world, locator, "standing", [0.34, -0.22, 1.05], 0)
    assert found is not None
    assert 1000 * float(np.linalg.norm(np.array(found.target) - truth)) < 10.0


def test_no_hand_held_out_is_none_after_the_timeout(twin: Any) -> None:
    daemon = twin[2]
    started = daemon.now()
    assert _locator(twin, timeout_s=3.0).locate() is None
    assert daemon.now() - started >= 3.0


# ---------------------------------------------------------------------- the experiment


def _rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_experiment_learns_on_detected_targets_and_reports_their_error(
    tmp_path: Path,
) -> None:
    args = ["--target-from", "vision", "--trials", "2", "--seed", "2", "--rate-hz", "50",
            "--quiet"]  # fmt: skip
    outputs = []
    for k in range(2):  # twice: the same seed gives the same bytes with vision too
        out = tmp_path / "run"
        done = hubotd("experiment", "handover", *args, "--out", str(out), "--no-plots")
        assert done.returncode == 0, done.stderr
        outputs.append({n: (out / n).read_bytes() for n in ("trials.csv", "summary.json")})
        out.rename(tmp_path / f"run-{k}")
    assert outputs[0] == outputs[1]
    summary = json.loads(outputs[0]["summary.json"])
    assert summary["parameters"]["target_from"] == "vision"
    assert summary["parameters"]["physics"] == "pybullet"  # the camera needs the world
    errors = summary["target_error_mm"]
    assert errors["offers"] == 2 and errors["located"] == 2
    assert errors["depth_source"] == ["image"]
    assert 0 < errors["median"] < 20.0
    rows = _rows(tmp_path / "run-0" / "trials.csv")
    assert {r["trial"] for r in rows} == {"1", "2"}
    for r in rows:  # the learner's target is the located one, the truth is kept beside it
        used = np.array([float(r[f"target_{a}"]) for a in "xyz"])
        true = np.array([float(r[f"true_{a}"]) for a in "xyz"])
        assert 0 < float(r["target_error_mm"]) < 20.0
        assert 1000 * np.linalg.norm(used - true) == pytest.approx(
            float(r["target_error_mm"]), abs=0.2
        )


def test_vision_without_the_world_is_refused_with_the_reason(tmp_path: Path) -> None:
    done = hubotd("experiment", "handover", "--target-from", "vision", "--physics", "none",
                  "--trials", "1", "--out", str(tmp_path / "o"))  # fmt: skip
    assert done.returncode == 2
    assert "--target-from vision needs --physics pybullet" in done.stderr


def test_a_truth_run_keeps_the_target_and_a_zero_error(tmp_path: Path) -> None:
    out = tmp_path / "t"
    done = hubotd("experiment", "handover", "--trials", "1", "--seed", "5", "--physics", "none",
                  "--rate-hz", "50", "--quiet", "--no-plots", "--out", str(out))  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert json.loads((out / "summary.json").read_text())["target_error_mm"] is None
    for r in _rows(out / "trials.csv"):
        assert [r[f"target_{a}"] for a in "xyz"] == [r[f"true_{a}"] for a in "xyz"]
        assert float(r["target_error_mm"]) == 0.0


# ---------------------------------------------------------------------- the daemon


def test_run_sim_hands_over_to_the_hand_it_sees_scored_over_zenoh(tmp_path: Path) -> None:
    """``hubotd run --sim --offer``: a person holds a hand out; in the handover mode the daemon
    finds it, runs a trial towards it with no typed target, and a client's scores land in the
    knowledge database."""
    from support import start_daemon, stop

    from hubotd.knowledge.store import KnowledgeStore

    offer = (0.36, -0.25, 1.0)
    config = tmp_path / "sim.toml"  # two candidates a trial keep the real-time test short
    config.write_text(
        (REPO / "config" / "sim.toml").read_text() + "\n[learning.iga]\nmax_human_evaluations = 2\n"
    )
    db = tmp_path / "k.db"
    deadline = time.monotonic() + 60  # for the daemon to come up and its API to answer
    daemon = start_daemon(
        tmp_path, robot_id="h1", config=config, db=db, wait=False,
        extra=["--offer", ",".join(map(str, offer))],
    )  # fmt: skip
    events: list[dict[str, Any]] = []
    arrived = threading.Condition()

    def on_event(sample: Any) -> None:
        with arrived:
            events.append(json.loads(sample.payload.to_bytes()))
            arrived.notify_all()

    def get(session: Any, key: str, payload: dict[str, Any]) -> dict[str, Any]:
        for reply in session.get(key, payload=json.dumps(payload).encode(), timeout=5.0):
            assert reply.ok is not None, reply.err.payload.to_bytes()
            return dict(json.loads(reply.ok.payload.to_bytes()))
        raise AssertionError(f"no reply on {key}")

    try:
        daemon.wait_alive(deadline - time.monotonic())
        with daemon.session() as session:
            sub = session.declare_subscriber("hubot/h1/trial/events", on_event)
            while True:  # the API answers once the daemon is up
                try:
                    assert get(session, "hubot/h1/cmd/mode", {"mode": "handover"})["ok"]
                    break
                except AssertionError:
                    assert time.monotonic() < deadline, "the daemon never answered"
                    time.sleep(0.5)
            scored: set[tuple[int, int]] = set()
            deadline = time.monotonic() + 150  # real time: a search, two displays, the returns
            finished = None
            while finished is None and time.monotonic() < deadline:
                with arrived:
                    arrived.wait(0.5)
                    pending = list(events)
                for e in pending:
                    key = (e.get("trial"), e.get("h"))
                    if e.get("event") == "candidate" and e["awaiting_score"] and key not in scored:
                        scored.add(key)  # type: ignore[arg-type]
                        score = {"trial": e["trial"], "h": e["h"], "score": 2 + e["h"]}
                        assert get(session, "hubot/h1/eval", score)["ok"]
                    if e.get("event") == "finished":
                        finished = e
            assert finished is not None, events
            started = next(e for e in events if e.get("event") == "started")
            error_mm = 1000 * float(np.linalg.norm(np.array(started["target"]) - offer))
            assert error_mm < 20.0, started  # the seen hand, not a typed target
            assert get(session, "hubot/h1/cmd/mode", {"mode": "manual"})["ok"]
            sub.undeclare()
        assert stop(daemon.proc) == 0
    finally:
        stop(daemon.proc, signal.SIGKILL)
    store = KnowledgeStore(db)
    try:
        trial = store.trial(finished["trial"])
        assert trial is not None and trial.status == "finished"
        assert [e.score for e in store.evaluations() if e.trial_id == trial.id] == [3, 4]
        assert np.linalg.norm(np.asarray(trial.target) - offer) < 0.02
    finally:
        store.close()
