"""Episodes as a LeRobotDataset (format v3.0) with the human scores: ``hubotd export lerobot``.

The layout is LeRobot's own (``lerobot/datasets/utils.py`` of lerobot 0.4: ``meta/info.json``,
``meta/stats.json``, ``meta/tasks.parquet``, ``meta/episodes/chunk-000/file-000.parquet``,
``data/chunk-000/file-000.parquet``, ``videos/<key>/chunk-000/file-000.mp4``), written with
pyarrow and PyAV alone, so a machine that exports needs neither torch nor LeRobot. Each frame
has:

- ``observation.state`` (float32, one per joint, rad): the measured joint positions;
- ``action`` (float32, one per joint, rad): the goals the control loop commanded;
- ``observation.target`` (float32 x, y, z, m, the robot's base frame): where the hand was offered;
- ``observation.posture`` (int64): 0 standing, 1 seated, -1 unknown (:data:`POSTURES`);
- ``evaluation.score`` (int64, 0 excellent .. 9) and ``evaluation.rater`` (string): the human
  evaluation of the episode, repeated on every frame;
- ``next.reward`` (float32) and ``next.done`` (bool): the score as a sparse reward, on the last
  frame only (:func:`reward`);
- LeRobot's own ``timestamp``, ``frame_index``, ``episode_index``, ``index``, ``task_index``;
- ``observation.images.head`` (video) when the recording has the head camera: one MP4 beside
  each data file, a frame per dataset frame.

The episodes' metadata carries the same evaluation (``hubotd/score``, ``hubotd/rater``) with the
trial, the candidate, the posture and the target, beside LeRobot's columns and each episode's
statistics. ``meta/info.json`` has a ``hubotd`` entry saying where the data came from and how
it was mapped. Nothing is half-written: the dataset is built in a temporary directory beside
``out`` and renamed into place once whole.
"""

from __future__ import annotations

import json
import math
import os
import shutil
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from hubotd import __version__
from hubotd.export.episodes import (
    ARM_JOINTS,
    Episode,
    SourceError,
    episodes_from_messages,
    read_source,
    resample,
)

__all__ = [
    "ARM_JOINTS",
    "CODEBASE_VERSION",
    "POSTURES",
    "TASK",
    "ExportError",
    "ExportResult",
    "export_lerobot",
    "export_recording",
    "reward",
]

#: The LeRobotDataset format written (lerobot 0.4's ``CODEBASE_VERSION``).
CODEBASE_VERSION: Final = "v3.0"
#: What every episode does, in words (its task).
TASK: Final = "hand the object to the person's right hand"
#: ``observation.posture``'s codes.
POSTURES: Final[Mapping[str, int]] = {"standing": 0, "seated": 1, "unknown": -1}
#: LeRobot's limits of one file (``DEFAULT_CHUNK_SIZE`` files per chunk directory, MB per file).
FILES_PER_CHUNK: Final = 1000
DATA_FILE_MB: Final = 100
#: The quantiles of LeRobot's statistics (``DEFAULT_QUANTILES``).
QUANTILES: Final = (0.01, 0.10, 0.50, 0.90, 0.99)
DATA_PATH: Final = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH: Final = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH: Final = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


def reward(score: int) -> float:
    """The score as a reward in [0, 1]: 1 for 0 (excellent), 0 for 9 (worst), linear between,
    ``(9 - score) / 9``. It is given on an episode's last frame; every other frame has 0, since
    the person judged the motion as a whole, once it was over."""
    if not 0 <= score <= 9:
        raise ValueError(f"score {score}: expected 0 .. 9")
    return (9 - score) / 9.0


class ExportError(ValueError):
    """An export that cannot be made, in one line naming what is wrong."""


@dataclass(frozen=True, slots=True)
class ExportResult:
    """What an export wrote."""

    out: Path
    episodes: int
    frames: int
    seconds: float  # the episodes' duration, s of the robot's time
    data_files: int


def _features(joints: Sequence[str]) -> dict[str, dict[str, Any]]:
    names = list(joints)
    return {
        "observation.state": {"dtype": "float32", "shape": [len(names)], "names": names},
        "action": {"dtype": "float32", "shape": [len(names)], "names": names},
        "observation.target": {"dtype": "float32", "shape": [3], "names": ["x", "y", "z"]},
        "observation.posture": {"dtype": "int64", "shape": [1], "names": None},
        "evaluation.score": {"dtype": "int64", "shape": [1], "names": None},
        "evaluation.rater": {"dtype": "string", "shape": [1], "names": None},
        "next.reward": {"dtype": "float32", "shape": [1], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


def _frames(episodes: Sequence[Episode], start: int) -> dict[str, np.ndarray]:
    """Every frame of ``episodes`` as columns; ``start`` is the first episode's index."""
    lengths = np.array([len(e.t) for e in episodes], dtype=np.int64)
    total = int(lengths.sum())
    episode_index = np.repeat(np.arange(start, start + len(episodes), dtype=np.int64), lengths)
    last = np.zeros(total, dtype=bool)
    last[np.cumsum(lengths) - 1] = True
    scores = np.repeat(np.array([e.score for e in episodes], dtype=np.int64), lengths)
    rewards = np.where(last, (9 - scores) / 9.0, 0.0).astype(np.float32)
    return {
        "observation.state": np.concatenate([e.state for e in episodes]).astype(np.float32),
        "action": np.concatenate([e.action for e in episodes]).astype(np.float32),
        "observation.target": np.repeat(
            np.array([e.target for e in episodes], dtype=np.float32), lengths, axis=0
        ),
        "observation.posture": np.repeat(
            np.array([POSTURES.get(e.posture, -1) for e in episodes], dtype=np.int64), lengths
        ),
        "evaluation.score": scores,
        "evaluation.rater": np.repeat(np.array([e.rater for e in episodes], dtype=object), lengths),
        "next.reward": rewards,
        "next.done": last,
        "timestamp": np.concatenate([e.t for e in episodes]).astype(np.float32),
        "frame_index": np.concatenate([np.arange(n, dtype=np.int64) for n in lengths]),
        "episode_index": episode_index,
        "task_index": np.zeros(total, dtype=np.int64),
    }


def _stats(values: np.ndarray) -> dict[str, list[Any]]:
    """LeRobot's statistics of one numeric feature over frames (axis 0): min, max, mean, std,
    count and the quantiles, each a list (one value per component)."""
    v = values.astype(np.float64).reshape(len(values), -1)
    out: dict[str, list[Any]] = {
        "min": v.min(axis=0).tolist(),
        "max": v.max(axis=0).tolist(),
        "mean": v.mean(axis=0).tolist(),
        "std": v.std(axis=0).tolist(),
        "count": [len(v)],
    }
    for q in QUANTILES:
        out[f"q{round(q * 100):02d}"] = np.quantile(v, q, axis=0).tolist()
    return out


def _numeric(features: Mapping[str, Mapping[str, Any]]) -> list[str]:
    return [k for k, f in features.items() if f["dtype"] not in ("string", "video")]


#: The head camera's feature, and how its video is encoded: H.264 (libx264, in PyAV's wheels;
#: LeRobot decodes it with its ``pyav`` backend), a keyframe every 2 frames as LeRobot's own
#: encoder has it (a frame is found without decoding far), yuv420p.
IMAGE_KEY: Final = "observation.images.head"
VIDEO_CODEC: Final = ("libx264", "h264")
VIDEO_OPTIONS: Final = {"g": "2", "crf": "23"}
#: The most frames one MP4 holds: LeRobot's 500 MB video files at the 1.2 kB a 320x240 H.264
#: frame took here (a 1,102-frame export: 1.35 MB), with room for busier pictures.
VIDEO_FRAMES_PER_FILE: Final = 200_000
#: Every this-many-th frame goes into an episode's image statistics (they are a sample anyway).
IMAGE_STATS_EVERY: Final = 5


def _image_feature(height: int, width: int, fps: int) -> dict[str, Any]:
    return {
        "dtype": "video",
        "shape": [height, width, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": height, "video.width": width, "video.codec": VIDEO_CODEC[1],
            "video.pix_fmt": "yuv420p", "video.is_depth_map": False, "video.fps": fps,
            "video.channels": 3, "has_audio": False,
        },
    }  # fmt: skip


def _decode(images: Sequence[tuple[float, str]]) -> list[np.ndarray]:
    """The JPEG frames (base64) as RGB arrays; an image that stands for several frames (the
    camera is slower than the dataset's clock) is decoded once."""
    import base64

    from hubotd.perception.sources import decode_frame

    seen: dict[str, np.ndarray] = {}
    out = []
    for _, data in images:
        if data not in seen:
            seen[data] = decode_frame(base64.b64decode(data))
        out.append(seen[data])
    return out


def _image_stats(rgb: Sequence[np.ndarray]) -> dict[str, list[Any]]:
    """LeRobot's statistics of an image feature: per channel, on values scaled to 0..1, each
    shaped (3, 1, 1) (``count`` is the frames)."""
    pixels = np.stack(rgb).reshape(-1, 3).astype(np.float64) / 255.0
    per_channel = _stats(pixels)
    out = {k: [[[v]] for v in values] for k, values in per_channel.items() if k != "count"}
    return {**out, "count": [len(rgb)]}


class _VideoWriter:
    """One MP4 of a data file's episodes, written episode by episode (a long dataset's frames
    never all sit in memory at once)."""

    def __init__(self, path: Path, width: int, height: int, fps: int) -> None:
        import av

        path.parent.mkdir(parents=True, exist_ok=True)
        self._av = av
        self._container = av.open(str(path), mode="w")
        self._stream = self._container.add_stream(
            VIDEO_CODEC[0], rate=fps, options=dict(VIDEO_OPTIONS)
        )
        self._stream.width, self._stream.height, self._stream.pix_fmt = width, height, "yuv420p"

    def add(self, frames: Sequence[np.ndarray]) -> None:
        for rgb in frames:
            frame = self._av.VideoFrame.from_ndarray(rgb, format="rgb24")
            for packet in self._stream.encode(frame):
                self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def _table(columns: Mapping[str, np.ndarray], features: Mapping[str, Mapping[str, Any]]) -> Any:
    import pyarrow as pa

    arrays, names = [], []
    for key, f in features.items():
        values = columns[key]
        if f["dtype"] == "string":
            array = pa.array(values.tolist(), type=pa.string())
        elif f["shape"] == [1]:
            array = pa.array(values)
        else:
            flat = pa.array(values.reshape(-1))
            array = pa.FixedSizeListArray.from_arrays(flat, int(f["shape"][0]))
        arrays.append(array)
        names.append(key)
    return pa.Table.from_arrays(arrays, names=names)


def _tasks_table() -> Any:
    """``meta/tasks.parquet`` as pandas writes it (LeRobot reads it with ``pd.read_parquet``):
    the task text is the index, ``task_index`` the column, and the schema's ``pandas``
    metadata says which is which."""
    import pyarrow as pa

    index = "__index_level_0__"
    pandas_meta = {
        "index_columns": [index],
        "column_indexes": [],
        "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
             "numpy_type": "int64", "metadata": None},
            {"name": None, "field_name": index, "pandas_type": "unicode",
             "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }  # fmt: skip
    table = pa.table({"task_index": pa.array([0], pa.int64()), index: pa.array([TASK])})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def _prepare(out: Path) -> Path:
    """A fresh temporary directory beside ``out``; ExportError when ``out`` is a file or a
    directory with anything in it (an export never mixes with or replaces other files)."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {out}: a file is in the way: expected a new directory")
    if out.is_dir() and any(out.iterdir()):
        raise ExportError(f"--out {out}: the directory is not empty: expected a new one")
    if not out.parent.is_dir():
        raise ExportError(f"--out {out}: {out.parent} does not exist")
    tmp = out.parent / f".{out.name}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    return tmp


def export_lerobot(
    episodes: Sequence[Episode],
    out: Path,
    *,
    joints: Sequence[str],
    fps: float = 30.0,
    repo_id: str = "local/hubotd",
    source: Mapping[str, Any] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> ExportResult:
    """Write ``episodes`` (resampled to ``fps``) as a LeRobotDataset in ``out`` (new, or an
    empty directory); ExportError when there is nothing to export or ``out`` is taken. The
    ``source`` mapping is kept in ``meta/info.json`` under ``hubotd``."""
    import pyarrow.parquet as pq

    if not episodes:
        raise ExportError("no scored episode in the source: nothing to export")
    if not (math.isfinite(fps) and fps == int(fps) and 1 <= fps <= 1000):
        raise ExportError(f"--fps {fps:g}: expected a whole number of frames per second, 1..1000")
    tmp = _prepare(out)
    try:
        frames = [resample(e, fps) for e in episodes]
        features = _features(joints)
        # The camera goes in when every episode has it (a dataset's frames all have a feature).
        video = all(e.images for e in frames)
        height = width = 0
        if video:
            height, width = _decode(frames[0].images[:1])[0].shape[:2]
            features[IMAGE_KEY] = _image_feature(height, width, int(fps))
        data_features = {
            k: f for k, f in features.items() if k != "index" and f["dtype"] != "video"
        }
        image_stats: list[dict[str, list[Any]]] = []
        bytes_per_frame = 4 * (2 * len(joints) + 3) + 8 * 7 + 16
        per_file = max(1, DATA_FILE_MB * 1_000_000 // bytes_per_frame)
        if video:  # and the MP4 beside it within LeRobot's 500 MB (1.2 kB a 320x240 frame here)
            per_file = min(per_file, VIDEO_FRAMES_PER_FILE)
        rows: list[dict[str, Any]] = []
        index = chunk = file = files = 0
        batch: list[Episode] = []
        numeric = _numeric(features)
        everything: dict[str, list[np.ndarray]] = {k: [] for k in numeric}

        def flush() -> None:
            nonlocal index, chunk, file, files
            if not batch:
                return
            first = len(rows)
            columns = _frames(batch, first)
            count = len(columns["timestamp"])
            columns["index"] = np.arange(index, index + count, dtype=np.int64)
            path = tmp / DATA_PATH.format(chunk_index=chunk, file_index=file)
            path.parent.mkdir(parents=True, exist_ok=True)
            ordered = {k: features[k] for k in (*data_features, "index")}
            pq.write_table(_table(columns, ordered), path, compression="snappy")
            for k in numeric:
                everything[k].append(columns[k])
            writer = None
            if video:  # the batch's frames as one MP4 beside its data file, episode after episode
                where = VIDEO_PATH.format(video_key=IMAGE_KEY, chunk_index=chunk, file_index=file)
                writer = _VideoWriter(tmp / where, width, height, int(fps))
            start = index
            for n, e in enumerate(batch):
                length = len(e.t)
                sl = slice(start - index, start - index + length)
                row: dict[str, Any] = {
                    "episode_index": first + n,
                    "tasks": [TASK],
                    "length": length,
                    "data/chunk_index": chunk,
                    "data/file_index": file,
                    "dataset_from_index": start,
                    "dataset_to_index": start + length,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                    "hubotd/trial": e.trial,
                    "hubotd/candidate": e.candidate,
                    "hubotd/score": e.score,
                    "hubotd/rater": e.rater,
                    "hubotd/posture": e.posture,
                    "hubotd/target": list(e.target),
                }
                for k in numeric:
                    for stat, value in _stats(columns[k][sl]).items():
                        row[f"stats/{k}/{stat}"] = value
                if writer is not None:
                    rgb = _decode(e.images)
                    writer.add(rgb)
                    offset = (start - index) / fps  # where the episode starts in its video
                    row |= {
                        f"videos/{IMAGE_KEY}/chunk_index": chunk,
                        f"videos/{IMAGE_KEY}/file_index": file,
                        f"videos/{IMAGE_KEY}/from_timestamp": offset,
                        f"videos/{IMAGE_KEY}/to_timestamp": offset + length / fps,
                    }
                    stats = _image_stats(rgb[::IMAGE_STATS_EVERY])
                    image_stats.append(stats)
                    for stat, value in stats.items():
                        row[f"stats/{IMAGE_KEY}/{stat}"] = value
                rows.append(row)
                start += length
            if writer is not None:
                writer.close()
            index += count
            batch.clear()
            files += 1
            file += 1
            if file == FILES_PER_CHUNK:
                chunk, file = chunk + 1, 0

        in_file = 0
        for n, e in enumerate(frames):
            if batch and in_file + len(e.t) > per_file:
                flush()
                in_file = 0
            batch.append(e)
            in_file += len(e.t)
            if progress is not None:
                progress(n + 1, len(frames))
        flush()
        import pyarrow as pa

        episodes_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        episodes_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(rows), episodes_path)
        pq.write_table(_tasks_table(), tmp / "meta" / "tasks.parquet")
        stats: dict[str, Any] = {k: _stats(np.concatenate(everything[k])) for k in numeric}
        if video:  # the episodes' statistics pooled, weighted by their frames (LeRobot's way)
            counts = np.array([s["count"][0] for s in image_stats], dtype=float)
            pooled: dict[str, Any] = {"count": [int(counts.sum())]}
            for stat in ("mean", *(f"q{round(q * 100):02d}" for q in QUANTILES)):
                values = np.array([s[stat] for s in image_stats], dtype=float)
                pooled[stat] = np.average(values, axis=0, weights=counts).tolist()
            pooled["min"] = np.min([s["min"] for s in image_stats], axis=0).tolist()
            pooled["max"] = np.max([s["max"] for s in image_stats], axis=0).tolist()
            means = np.array([s["mean"] for s in image_stats], dtype=float)
            spread = (
                np.array([s["std"] for s in image_stats], dtype=float) ** 2
                + (means - np.array(pooled["mean"])) ** 2
            )
            pooled["std"] = np.sqrt(np.average(spread, axis=0, weights=counts)).tolist()
            stats[IMAGE_KEY] = pooled
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=2) + "\n")
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": "hubot",
            "total_episodes": len(rows),
            "total_frames": index,
            "total_tasks": 1,
            "chunks_size": FILES_PER_CHUNK,
            "data_files_size_in_mb": DATA_FILE_MB,
            "video_files_size_in_mb": 500,
            "fps": int(fps),
            "splits": {"train": f"0:{len(rows)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if video else None,
            "features": features,
            "hubotd": {
                "version": __version__,
                "repo_id": repo_id,
                "joints": list(joints),
                "reward": "next.reward = (9 - score) / 9 on an episode's last frame, 0 before",
                "posture": dict(POSTURES),
                "resampling": "linear interpolation of the recording's samples at 1/fps s",
                **dict(source or {}),
            },
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
        if out.is_dir():
            out.rmdir()  # empty (checked): the whole dataset takes its place at once
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    seconds = float(sum(e.duration for e in episodes))
    return ExportResult(out, len(rows), index, seconds, files)


def export_recording(
    source: Path,
    out: Path,
    *,
    joints: Sequence[str] = ARM_JOINTS,
    per: str = "candidate",
    fps: float = 30.0,
    repo_id: str = "local/hubotd",
    allow_truncated: bool = False,
) -> ExportResult:
    """``hubotd export lerobot``: the recording (or experiment output) ``source`` as a dataset
    in ``out``. SourceError or ExportError, in one line, when it cannot be done; nothing is
    left in ``out`` then."""
    messages, metadata = read_source(source, allow_truncated=allow_truncated)
    trials = sum(1 for m in messages if m.topic == "trial/events" and b'"started"' in m.data)
    if trials == 0:
        raise SourceError(f"{source}: the recording has no hand-to-hand trial: nothing to export")
    episodes = episodes_from_messages(messages, joints, per)
    if not episodes:
        raise SourceError(
            f"{source}: {trials} trial(s) but no scored {per} with every joint of "
            f"{', '.join(joints)} in its samples: nothing to export"
        )
    # The recording's metadata but the configuration's whole text, which is not for info.json.
    recording = {k: v for k, v in metadata.items() if k != "config"}
    where = {"source": str(source.resolve()), "per": per, "recording": recording}
    return export_lerobot(episodes, out, joints=joints, fps=fps, repo_id=repo_id, source=where)
