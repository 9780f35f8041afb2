"""The twin publishes its head camera over Zenoh and a daemon-side source reads it."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import free_port

from hubotd.api.camera import ZenohCameraSource

HUBOTD = str(Path(sys.executable).parent / "hubotd")


def test_twin_camera_frames_reach_a_zenoh_camera_source(tmp_path: Path) -> None:
    endpoints = tmp_path / "endpoints.json"
    listen = f"tcp/127.0.0.1:{free_port()}"
    with (tmp_path / "twin.log").open("w") as log:
        proc = subprocess.Popen(
            [
                HUBOTD, "twin", "--link", "pty", "--endpoints", str(endpoints),
                "--robot-id", "cam1", "--camera-listen", listen, "--camera-fps", "20",
                "--camera-size", "160x120", "--gesture", "wave",
            ],
            stdout=log,
            stderr=subprocess.STDOUT,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 30
        while not endpoints.exists():
            assert proc.poll() is None, (tmp_path / "twin.log").read_text()
            assert time.monotonic() < deadline, "no endpoints file"
            time.sleep(0.05)
        camera = json.loads(endpoints.read_text())["camera"]
        assert camera == {
            "zenoh": listen,
            "key": "hubot/cam1/sim/camera",
            "format": "jpeg",
            "width": 160,
            "height": 120,
            "fps": 20.0,
        }
        source = ZenohCameraSource(robot_id="cam1", endpoint=camera["zenoh"])
        try:
            first = source.read(timeout=5.0)
            assert first is not None, "no frame arrived"
            assert first.rgb.shape == (120, 160, 3) and first.rgb.dtype == np.uint8
            second = source.read(timeout=5.0)
            assert second is not None and second.timestamp > first.timestamp  # sim time moves
            # the blue glove of the person in front is in view
            rgb = second.rgb.astype(int)
            blue = (rgb[..., 2] > 150) & (rgb[..., 0] < 90) & (rgb[..., 1] < 120)
            assert blue.sum() > 10
        finally:
            source.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(15) == 0


def test_bad_camera_size_is_a_usage_error(tmp_path: Path) -> None:
    out = subprocess.run(
        [HUBOTD, "twin", "--endpoints", str(tmp_path / "e.json"), "--camera-size", "big"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert "--camera-size 'big'" in out.stderr
    assert not (tmp_path / "e.json").exists()


@pytest.mark.parametrize("robot_id", ["", "a/b", "x*"])
def test_robot_ids_that_would_break_the_key_space_are_refused(robot_id: str) -> None:
    from hubotd.api.camera import camera_key

    with pytest.raises(ValueError, match="robot id"):
        camera_key(robot_id)
