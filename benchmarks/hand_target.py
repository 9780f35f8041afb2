"""How well the robot locates a hand held out to it: 3-D error by camera distance and depth source.

The goal for the hand-to-hand target from vision is a median error of at most 20 mm for
hands 0.5–1.0 m from the camera. This runs the daemon's own locator
(:class:`hubotd.behaviours.hand_target.HandLocator`: SSGA-1 on the head camera, the depth, the
head's kinematics through the URDF) on the lockstep PyBullet twin, against a simulated person who
holds the glove out at seeded random points, in three bands of distance from the camera:

- ``handover``: the synthetic person's offers of ``hubotd experiment handover`` (0.3–0.6 m);
- ``near``: 0.5–0.75 m; ``far``: 0.75–1.0 m (points in front of the robot, 0.8–1.4 m high).

Each hand is located twice, once with each depth source: ``image`` (the twin's depth image, which
is exact, so its error is the detection's and the kinematics') and ``glove-size`` (the glove's
apparent size: what a plain camera on the robot gets). The baseline in the same run is the
glove-size estimate; ``image_to_glove_size_ratio`` is how much the depth image gains over it.

For the two far bands the head's first look is aimed at the band's middle (``look_at``), since
the locator's search pattern covers the handover region, not the whole room: this measures
locating, not searching.

``--realism ideal,bench,rough`` repeats the run with the head camera of each realism profile
(docs/twin.md, "Realism": sensor noise, exposure swings, blur, dropped and late frames, depth
noise), the same offers and seeds each time, so that ideal is the baseline in the same run.

The last line is a JSON object: per band and source, ``median_mm``, ``p95_mm``, ``max_mm``,
``located`` of ``offers``; ``goal_median_mm`` (20, printed beside the figures, not asserted);
``wall_s_per_locate``.
"""

# ruff: noqa: E402 - the sys.path fix below has to run before the project imports
from __future__ import annotations

import sys
from pathlib import Path

_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

import argparse
import json
import time
from typing import Any

import numpy as np

GOAL_MEDIAN_MM = 20.0
BANDS: dict[str, tuple[float, float]] = {"handover": (0.0, 9.0), "near": (0.5, 0.75),
                                         "far": (0.75, 1.0)}  # fmt: skip


def _points(band: str, n: int, rng: np.random.Generator) -> list[tuple[str, Any]]:
    """``n`` (posture, point in base frame) offers in ``band``."""
    from hubotd.planning.kinematics import camera_pose, look_angles
    from hubotd.sim_backend.synthetic_person import SyntheticPerson

    if band == "handover":
        person = SyntheticPerson(seed=int(rng.integers(1 << 31)))
        return [person.offer() for _ in range(n)]
    lo, hi = BANDS[band]
    out: list[tuple[str, Any]] = []
    while len(out) < n:
        point = rng.uniform((0.3, -0.5, 0.8), (1.1, 0.3, 1.4))
        eye = camera_pose(*look_angles(point))[:3, 3]  # where the eye is when it looks there
        if lo <= float(np.linalg.norm(point - eye)) <= hi:
            out.append(("standing", point))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0] if __doc__ else None)
    parser.add_argument("--offers", type=int, default=20, help="hands per band (default 20)")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument(
        "--realism",
        default="ideal",
        metavar="NAME[,NAME...]",
        help="the head camera's realism profiles, each a run over the same offers (default "
        "ideal; e.g. ideal,bench,rough: ideal is the baseline of the same run)",
    )
    args = parser.parse_args()
    from hubotd.sim_backend.realism import load as load_realism

    profiles = [load_realism(name) for name in args.realism.split(",")]
    results = {r.name: run(args, r) for r in profiles}
    if len(results) == 1:
        print(json.dumps(next(iter(results.values()))))
        return
    print(json.dumps({"offers_per_band": args.offers, "goal_median_mm": GOAL_MEDIAN_MM,
                      "realism": results}))  # fmt: skip


def run(args: argparse.Namespace, realism: Any) -> dict[str, Any]:
    """Every band's figures with the head camera of ``realism``."""

    from hubotd.app import App, AppConfig, TwinOptions
    from hubotd.behaviours.hand_target import HandLocator
    from hubotd.behaviours.handover import LockstepWaiter
    from hubotd.config import load_config, sim_config_path
    from hubotd.perception.locate import HandTargetParams
    from hubotd.perception.sources import TwinCameraSource
    from hubotd.perception.ssga1 import HandDetector
    from hubotd.sim_backend.camera import HeadCamera
    from hubotd.sim_backend.people import SimulatedPerson, place_for_offer

    config = load_config(sim_config_path())
    im = config.imitation
    app = App(AppConfig(config, twin=TwinOptions(), rate_hz=50, paced=False)).open()
    assert app.robot is not None
    world = app.robot.world
    assert world is not None
    daemon = app.daemon_
    app.start_buses()
    waiter = LockstepWaiter(daemon)
    source = TwinCameraSource(
        HeadCamera(world, 160, 120, realism=realism.camera, seed=realism.seed + args.seed)
    )
    rng = np.random.default_rng(args.seed)
    out: dict[str, Any] = {"offers_per_band": args.offers, "goal_median_mm": GOAL_MEDIAN_MM}
    wall, locates = 0.0, 0
    try:
        for band in BANDS:
            offers = _points(band, args.offers, rng)
            look = im.hand_target.look_at
            if band != "handover":
                x, y, z = np.mean([q for _, q in offers], axis=0)
                look = (float(x), float(y), float(z))
            errors: dict[str, list[float]] = {"image": [], "glove-size": []}
            distances = []
            for k, (posture, point) in enumerate(offers):
                where = world.to_world_frame([float(v) for v in point])
                distance, bearing = place_for_offer(world, where, posture)  # type: ignore[arg-type]
                person = SimulatedPerson(world, distance=distance, bearing=bearing,
                                         posture=posture, seed=k)  # type: ignore[arg-type]  # fmt: skip
                person.offer_hand(where, 1.0)
                try:
                    for depth in errors:
                        locator = HandLocator(
                            daemon, source, waiter,
                            HandDetector(im.ssga1, np.random.default_rng(k)),
                            params=HandTargetParams(depth=depth, look_at=look), glove=im.glove,
                        )  # fmt: skip
                        t0 = time.perf_counter()
                        found = locator.locate()
                        wall += time.perf_counter() - t0
                        locates += 1
                        truth = np.array(world.to_base_frame(person.hand_position().tolist()))
                        eye_now = np.array(world.to_base_frame(world.link_pose("camera_link")[0]))
                        if depth == "image":
                            distances.append(float(np.linalg.norm(truth - eye_now)))
                        if found is not None:
                            e = 1000 * float(np.linalg.norm(np.array(found.target) - truth))
                            errors[depth].append(e)
                finally:
                    person.remove()
            row: dict[str, Any] = {
                "camera_distance_m": [round(min(distances), 3), round(max(distances), 3)]
            }
            for depth, es in errors.items():
                row[depth] = {
                    "median_mm": round(float(np.median(es)), 2) if es else None,
                    "p95_mm": round(float(np.percentile(es, 95)), 2) if es else None,
                    "max_mm": round(max(es), 2) if es else None,
                    "located": len(es),
                    "offers": len(offers),
                }
            image, size = row["image"]["median_mm"], row["glove-size"]["median_mm"]
            row["image_to_glove_size_ratio"] = (
                round(image / size, 4) if image is not None and size else None
            )
            out[band] = row
            print(
                f"{realism.name:<6} {band:<9} "
                f"{row['camera_distance_m'][0]:.2f}-{row['camera_distance_m'][1]:.2f} m"
                f"  image median {image} mm p95 {row['image']['p95_mm']} mm"
                f"  glove-size median {size} mm p95 {row['glove-size']['p95_mm']} mm"
                f"  (goal median <= {GOAL_MEDIAN_MM:g} mm)"
            )
    finally:
        app.close()
    out["wall_s_per_locate"] = round(wall / max(locates, 1), 4)
    return out


if __name__ == "__main__":
    main()
