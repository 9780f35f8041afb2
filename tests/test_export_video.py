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


def test_a_daemon_on_the_twin_records_its_camera_on_a_thread_of_its_own(tmp_path: Path) -> None:
    """``[record] camera_fps``: while the loop runs, the feed films the twin's world at wall-clock
    rate, each frame stamped with the loop's time and cycle then, and stops before the file is
    closed."""
    import dataclasses
    import time

    from hubotd.app import App, AppConfig, TwinOptions
    from hubotd.config import load_config, sim_config_path
    from hubotd.recording.reader import iter_files, read_recording

    config = load_config(sim_config_path()).override(record=tmp_path / "rec")
    assert config.record is not None
    config = dataclasses.replace(config, record=dataclasses.replace(config.record, camera_fps=5))
    spec = AppConfig(config, twin=TwinOptions(physics="pybullet"), paced=False)
    with App(spec) as app:
        app.start_buses()
        end = time.monotonic() + 2.0  # wall time for the feed's thread to take a few frames
        while time.monotonic() < end:
            app.daemon_.cycle()
        cycles = app.daemon_.cycles
    rec = read_recording(next(iter_files(tmp_path / "rec")))
    frames = [m.json() for m in rec.of("camera/head")]
    assert len(frames) >= 2, rec.topics()
    assert rec.schemas["camera/head"] == "foxglove.CompressedImage"
    image = decode_frame(base64.b64decode(frames[0]["data"]))
    assert image.shape == (240, 320, 3) and image.std() > 0  # a picture, not a blank
    stamps = [(f["cycle"], f["t"]) for f in frames]
    assert stamps == sorted(stamps) and stamps[-1][0] <= cycles


def test_camera_fps_in_the_config_is_range_checked(tmp_path: Path) -> None:
    from hubotd.config import load_config, sim_config_path
    from hubotd.config.loader import ConfigFileError

    text = sim_config_path().read_text() + '\n[record]\ndirectory = "rec"\ncamera_fps = 40\n'
    path = tmp_path / "robot.toml"
    path.write_text(text)
    with pytest.raises(ConfigFileError, match=r"record.camera_fps = 40: expected frames per"):
        load_config(path)
    path.write_text(text.replace("camera_fps = 40", "camera_fps = 5"))
    assert load_config(path).record.camera_fps == 5  # type: ignore[union-attr]
