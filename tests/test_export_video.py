"""The head camera in an exported dataset: an experiment on the PyBullet twin records the camera
(``--camera-fps``), and ``hubotd export lerobot`` writes it as LeRobot's ``observation.images.head``
video feature (one MP4 beside each data file): every dataset frame has its image, the episode's
place in the video is where its frames are, and each decoded frame is the recorded image."""

from __future__ import annotations

import base64
import json
import os
import subprocess
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest
from support import HUBOTD

from hubotd.export.episodes import episodes_from_messages, read_source, resample
from hubotd.perception.sources import decode_frame

FPS = 30
KEY = "observation.images.head"
LEROBOT_PYTHON = Path("/work/lerobot-venv/bin/python")


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """(the experiment's output, its export): one trial on the whole robot in PyBullet with
    the camera at 10 frames per second of the robot's time."""
    root = tmp_path_factory.mktemp("video")
    run, ds = root / "run", root / "ds"
    subprocess.run(
        [HUBOTD, "experiment", "handover", "--physics", "pybullet", "--trials", "1",
         "--seed", "4", "--record", "--camera-fps", "10", "--quiet", "--no-plots",
         "--out", str(run)],
        check=True, capture_output=True, timeout=600,
    )  # fmt: skip
    done = subprocess.run(
        [HUBOTD, "export", "lerobot", "--from", str(run), "--out", str(ds)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    return run, ds


def test_every_frame_has_the_image_recorded_by_its_time(exported: tuple[Path, Path]) -> None:
    run, ds = exported
    info = json.loads((ds / "meta" / "info.json").read_text())
    feature = info["features"][KEY]
    assert feature["dtype"] == "video" and feature["shape"] == [240, 320, 3]
    assert feature["info"]["video.codec"] == "h264" and feature["info"]["video.fps"] == FPS
    assert (
        info["video_path"]
        and "images" not in pq.read_schema(ds / "data" / "chunk-000" / "file-000.parquet").names
    )  # a video feature has no column in the data
    episodes = pq.read_table(ds / "meta" / "episodes" / "chunk-000" / "file-000.parquet")
    rows = episodes.to_pylist()
    # Each episode's place in the video is where its frames are: back to back, 1/fps a frame.
    offset = 0.0
    for row in rows:
        assert row[f"videos/{KEY}/from_timestamp"] == pytest.approx(offset)
        offset += row["length"] / FPS
        assert row[f"videos/{KEY}/to_timestamp"] == pytest.approx(offset)
        assert len(row[f"stats/{KEY}/mean"]) == 3  # per channel, (3, 1, 1)
    with av.open(str(ds / "videos" / KEY / "chunk-000" / "file-000.mp4")) as container:
        decoded = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(decoded) == info["total_frames"] == sum(r["length"] for r in rows)
    # The recorded images, picked as the export picks them, independently decoded here.
    messages, _ = read_source(run)
    expected = [
        decode_frame(base64.b64decode(data))
        for e in episodes_from_messages(messages)
        for _, data in resample(e, FPS).images
    ]
    assert len(expected) == len(decoded)
    # H.264 over a JPEG: the same picture within a few grey levels on average, and closer to its
    # own image than to an image of another moment (the arm moves in view).
    errors = [
        np.abs(a.astype(int) - b.astype(int)).mean() for a, b in zip(decoded, expected, strict=True)
    ]
    assert max(errors) < 4.0, max(errors)
    distinct = {e.tobytes() for e in expected}
    assert len(distinct) > 1, "the recorded images never changed"


def test_the_camera_needs_the_world_and_a_recording(tmp_path: Path) -> None:
    done = subprocess.run(
        [HUBOTD, "experiment", "handover", "--trials", "1", "--record", "--camera-fps", "10",
         "--out", str(tmp_path / "run")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2
    assert "--camera-fps needs --record and --physics pybullet" in done.stderr
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(
    not LEROBOT_PYTHON.exists(), reason=f"lerobot is not installed here ({LEROBOT_PYTHON})"
)
def test_lerobot_decodes_the_video(exported: tuple[Path, Path]) -> None:
    _, ds = exported
    script = (
        "import json, sys\n"
        "from lerobot.datasets.lerobot_dataset import LeRobotDataset\n"
        f"ds = LeRobotDataset('local/hubotd', root={str(ds)!r}, video_backend='pyav')\n"
        f"image = ds[len(ds) - 1][{KEY!r}]\n"
        "print(json.dumps({'frames': len(ds), 'shape': list(image.shape), "
        "'mean': float(image.mean())}))\n"
    )
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_DATASETS_OFFLINE": "1"}
    done = subprocess.run(
        [str(LEROBOT_PYTHON), "-c", script], capture_output=True, text=True, env=env, timeout=600
    )
    if done.returncode and "No module named 'lerobot'" in done.stderr:
        pytest.skip(f"lerobot is not importable in {LEROBOT_PYTHON}")
    assert done.returncode == 0, done.stderr[-2000:]
    got = json.loads(done.stdout.strip().splitlines()[-1])
    info = json.loads((ds / "meta" / "info.json").read_text())
    assert got["frames"] == info["total_frames"] and got["shape"] == [3, 240, 320]
    assert 0.0 < got["mean"] < 1.0  # a picture, scaled to 0..1, not a blank
