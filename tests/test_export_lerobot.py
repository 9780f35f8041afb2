"""``hubotd export lerobot``: a real experiment's recording as a LeRobotDataset (v3.0).

One ``hubotd experiment handover --record`` run (4 trials, a few seconds) is shared by the module.
The dataset is exported by the real command and read back with pyarrow alone; each frame is
checked against the recording, read here independently with the MCAP library, and the scores
against the experiment's own ``trials.csv``. Bad sources and outputs are refused in one line,
with nothing left behind. Where a LeRobot installation is at hand (``LEROBOT_PYTHON``, a venv
apart from the project's), LeRobot itself loads the dataset.
"""

from __future__ import annotations

import csv
import itertools
import json
import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from mcap.reader import make_reader
from support import HUBOTD

from hubotd.export.episodes import ARM_JOINTS
from hubotd.export.lerobot import POSTURES, TASK
from hubotd.recording.recorder import Recorder, RecordSettings

FPS = 30
#: A separate venv with lerobot 0.4.4 (not the project's): the format's reference reader.
LEROBOT_PYTHON = Path("/work/lerobot-venv/bin/python")
#: An upper bound for a loaded machine, never a measured figure.
TIMEOUT = 600


def hubotd(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The real command; with ``cwd``, its state directory there too (never the user's)."""
    env = {**os.environ, **({"XDG_STATE_HOME": str(cwd)} if cwd is not None else {})}
    return subprocess.run(
        [HUBOTD, *args], capture_output=True, text=True, timeout=TIMEOUT, env=env, cwd=cwd
    )


def export(source: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return hubotd("export", "lerobot", "--from", str(source), "--out", str(out), *extra)


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The output directory of a 4-trial handover experiment with its recording."""
    tmp = tmp_path_factory.mktemp("experiment")
    out = tmp / "out"
    done = hubotd(
        "experiment", "handover", "--trials", "4", "--seed", "3", "--record", "--quiet",
        "--no-plots", "--out", str(out), cwd=tmp,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert len(list((out / "recording").glob("*.mcap"))) == 1
    return out


@pytest.fixture(scope="module")
def dataset(experiment: Path) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """The experiment exported by the command line (default: per candidate, 30 fps)."""
    out = experiment.parent / "ds"
    return out, export(experiment, out)


def csv_rows(experiment: Path) -> list[dict[str, str]]:
    with (experiment / "trials.csv").open(newline="") as f:
        return list(csv.DictReader(f))


@dataclass
class Parquet:
    """A dataset read back with pyarrow: info.json, the episodes and the frames."""

    info: dict[str, Any]
    episodes: list[dict[str, Any]]
    data: pa.Table

    def column(self, key: str) -> np.ndarray:
        col = self.data.column(key).combine_chunks()
        if pa.types.is_fixed_size_list(col.type):
            return np.asarray(col.flatten().to_numpy()).reshape(len(col), col.type.list_size)
        return np.asarray(col.to_numpy(zero_copy_only=False))


def read_dataset(root: Path) -> Parquet:
    info = json.loads((root / "meta" / "info.json").read_text())
    (episodes_file,) = (root / "meta" / "episodes").rglob("*.parquet")
    (data_file,) = (root / "data").rglob("*.parquet")
    return Parquet(info, pq.read_table(episodes_file).to_pylist(), pq.read_table(data_file))


@dataclass
class Recorded:
    """The experiment's recording, read here with the MCAP library: the state/joints samples
    (log time, loop time, cycle, positions and goals of the arm's joints), the MoveJoints
    commands (log time, cycle) and the trial events (log time, event)."""

    at: np.ndarray
    t: np.ndarray
    cycle: np.ndarray
    position: np.ndarray
    goal: np.ndarray
    moves: list[tuple[int, int]]
    events: list[tuple[int, dict[str, Any]]]

    def event(self, trial: int, kind: str, h: int | None = None) -> int:
        """The log time of one event."""
        (at,) = [
            a for a, e in self.events
            if e["trial"] == trial and e["event"] == kind and (h is None or e.get("h") == h)
        ]  # fmt: skip
        return at

    def window(self, first: int, last: int, from_cycle: int = 0) -> np.ndarray:
        """The samples recorded from log time ``first`` to ``last`` of cycle >= ``from_cycle``."""
        return np.flatnonzero((self.at >= first) & (self.at <= last) & (self.cycle >= from_cycle))

    def display(self, trial: int, h: int) -> np.ndarray:
        """A candidate's samples: from the cycle of the last MoveJoints before its candidate
        event (its display) to that event."""
        shown = self.event(trial, "candidate", h)
        move_at, cycle = [m for m in self.moves if m[0] <= shown][-1]
        return self.window(move_at, shown, cycle)


def read_recording(experiment: Path) -> Recorded:
    (path,) = (experiment / "recording").glob("*.mcap")
    at, t, cycle, position, goal = [], [], [], [], []
    moves, events = [], []
    with path.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            data = json.loads(message.data)
            if channel.topic == "state/joints":
                joints = [data["joints"][name] for name in ARM_JOINTS]
                at.append(message.log_time)
                t.append(data["t"])
                cycle.append(data["cycle"])
                position.append([j["position"] for j in joints])
                # A joint the loop sent nothing has no goal: its position is the action.
                goal.append([j["position"] if j["goal"] is None else j["goal"] for j in joints])
            elif channel.topic == "daemon/commands" and data["command"] == "MoveJoints":
                moves.append((message.log_time, data["cycle"]))
            elif channel.topic == "trial/events":
                events.append((message.log_time, data))
    return Recorded(np.array(at), np.array(t), np.array(cycle), np.array(position),
                    np.array(goal), moves, events)  # fmt: skip


def nothing_left(out: Path) -> None:
    assert not out.exists(), sorted(p.name for p in out.iterdir())
    assert not list(out.parent.glob(f".{out.name}.tmp-*"))


def one_line(done: subprocess.CompletedProcess[str], *words: str) -> None:
    """Exit 2 and one line on stderr, from the command, saying ``words``."""
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 2, done.stdout + done.stderr
    assert len(lines) == 1 and lines[0].startswith("hubotd export lerobot: "), done.stderr
    for word in words:
        assert word in lines[0], (word, lines[0])


def arrow_type(feature: dict[str, Any]) -> pa.DataType:
    scalar = {"float32": pa.float32(), "int64": pa.int64(), "bool": pa.bool_(),
              "string": pa.string()}[feature["dtype"]]  # fmt: skip
    shape = feature["shape"]
    return scalar if shape == [1] else pa.list_(scalar, shape[0])


def test_export_writes_a_v3_dataset_of_the_scored_candidates(
    experiment: Path, dataset: tuple[Path, subprocess.CompletedProcess[str]]
) -> None:
    root, done = dataset
    assert done.returncode == 0, done.stderr
    rows = [r for r in csv_rows(experiment) if r["score"] != ""]
    ds = read_dataset(root)
    info, episodes, data = ds.info, ds.episodes, ds.data
    n, m = len(rows), data.num_rows
    assert n > 4  # several candidates a trial
    assert info["codebase_version"] == "v3.0" and info["fps"] == FPS
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (n, m, 1)
    assert done.stdout.startswith(f"{n} episodes, {m} frames"), done.stdout

    # The features: what the columns are, and each one's shape and dtype in the file.
    features = info["features"]
    arm = {"shape": [4], "names": list(ARM_JOINTS)}
    assert features["observation.state"] == {"dtype": "float32", **arm}
    assert features["action"] == {"dtype": "float32", **arm}
    assert features["observation.target"] == {"dtype": "float32", "shape": [3],
                                              "names": ["x", "y", "z"]}  # fmt: skip
    scalars = {
        "observation.posture": "int64", "evaluation.score": "int64",
        "evaluation.rater": "string", "next.reward": "float32", "next.done": "bool",
        "timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
        "index": "int64", "task_index": "int64",
    }  # fmt: skip
    for key, dtype in scalars.items():
        assert (features[key]["dtype"], features[key]["shape"]) == (dtype, [1]), key
    assert set(data.column_names) == set(features)
    for key, feature in features.items():
        assert data.schema.field(key).type == arrow_type(feature), key

    # The episodes: LeRobot's index columns, contiguous, and the evaluation from trials.csv.
    assert [e["episode_index"] for e in episodes] == list(range(n))
    assert episodes[0]["dataset_from_index"] == 0
    for e, nxt in itertools.pairwise(episodes):
        assert nxt["dataset_from_index"] == e["dataset_to_index"]
    for e in episodes:
        assert e["dataset_to_index"] - e["dataset_from_index"] == e["length"] >= 2
        assert (e["data/chunk_index"], e["data/file_index"]) == (0, 0)
        assert e["tasks"] == [TASK]
    assert sum(e["length"] for e in episodes) == m
    assert [(e["hubotd/trial"], e["hubotd/candidate"]) for e in episodes] == [
        (int(r["trial"]), int(r["h"])) for r in rows
    ]
    assert [e["hubotd/score"] for e in episodes] == [int(r["score"]) for r in rows]
    assert [e["hubotd/posture"] for e in episodes] == [r["posture"] for r in rows]
    targets = np.array([e["hubotd/target"] for e in episodes])
    written = np.array([[float(r[f"target_{c}"]) for c in "xyz"] for r in rows])
    np.testing.assert_allclose(targets, written, rtol=0, atol=5e-5 + 1e-9)  # 4 decimals in csv
    assert {e["hubotd/rater"] for e in episodes} == {"synthetic:comfort-field"}

    # The frames.
    np.testing.assert_array_equal(ds.column("index"), np.arange(m))
    frame_index, episode_index = ds.column("frame_index"), ds.column("episode_index")
    timestamp, score = ds.column("timestamp"), ds.column("evaluation.score")
    reward, done_ = ds.column("next.reward"), ds.column("next.done")
    target, posture = ds.column("observation.target"), ds.column("observation.posture")
    rater = ds.column("evaluation.rater")
    for i, e in enumerate(episodes):
        sl = slice(e["dataset_from_index"], e["dataset_to_index"])
        length = e["length"]
        np.testing.assert_array_equal(frame_index[sl], np.arange(length))
        np.testing.assert_array_equal(episode_index[sl], i)
        np.testing.assert_allclose(timestamp[sl], np.arange(length) / FPS, rtol=0, atol=1e-6)
        np.testing.assert_array_equal(score[sl], e["hubotd/score"])
        expected = np.zeros(length, dtype=np.float32)
        expected[-1] = (9 - e["hubotd/score"]) / 9
        np.testing.assert_array_equal(reward[sl], expected)
        np.testing.assert_array_equal(done_[sl], np.arange(length) == length - 1)
        offered = np.broadcast_to(np.float32(e["hubotd/target"]), (length, 3))
        np.testing.assert_array_equal(target[sl], offered)
        np.testing.assert_array_equal(posture[sl], POSTURES[e["hubotd/posture"]])
        assert set(rater[sl]) == {e["hubotd/rater"]}
    np.testing.assert_array_equal(ds.column("task_index"), 0)

    # meta/tasks.parquet: the task text, task 0 (pandas' index column, as LeRobot reads it).
    tasks = pq.read_table(root / "meta" / "tasks.parquet")
    columns = tasks.to_pydict()
    assert columns["task_index"] == [0]
    assert [TASK] in [v for k, v in columns.items() if k != "task_index"]
    pandas = json.loads(tasks.schema.metadata[b"pandas"])
    (index,) = pandas["index_columns"]
    assert columns[index] == [TASK]

    # meta/stats.json: every numeric feature's statistics over all frames.
    stats = json.loads((root / "meta" / "stats.json").read_text())
    assert set(stats) == {k for k, f in features.items() if f["dtype"] != "string"}
    for key, s in stats.items():
        values = ds.column(key).astype(np.float64).reshape(m, -1)
        np.testing.assert_allclose(s["mean"], values.mean(axis=0), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(s["min"], values.min(axis=0), rtol=0, atol=0)
        np.testing.assert_allclose(s["max"], values.max(axis=0), rtol=0, atol=0)
        assert s["count"] == [m], key


def test_every_frame_is_the_recording_interpolated_at_the_dataset_clock(
    experiment: Path, dataset: tuple[Path, subprocess.CompletedProcess[str]]
) -> None:
    root, done = dataset
    assert done.returncode == 0, done.stderr
    ds, rec = read_dataset(root), read_recording(experiment)
    scored = [(e["trial"], e["h"]) for _, e in rec.events if e["event"] == "scored"]
    assert [(e["hubotd/trial"], e["hubotd/candidate"]) for e in ds.episodes] == scored
    state, action = ds.column("observation.state"), ds.column("action")
    for e in ds.episodes:
        trial, h = e["hubotd/trial"], e["hubotd/candidate"]
        started = next(d for _, d in rec.events if d["trial"] == trial and d["event"] == "started")
        assert e["hubotd/target"] == started["target"]
        assert e["hubotd/posture"] == started["posture"]
        samples = rec.display(trial, h)
        t = rec.t[samples] - rec.t[samples[0]]
        grid = np.arange(e["length"]) / FPS
        # One frame every 1/fps s from the first sample to the last.
        assert grid[-1] <= t[-1] + 1e-9 < grid[-1] + 1 / FPS, (trial, h, t[-1], e["length"])
        sl = slice(e["dataset_from_index"], e["dataset_to_index"])
        for j in range(len(ARM_JOINTS)):
            measured = np.interp(grid, t, rec.position[samples, j])
            commanded = np.interp(grid, t, rec.goal[samples, j])
            np.testing.assert_allclose(state[sl, j], measured, rtol=0, atol=1e-6)
            np.testing.assert_allclose(action[sl, j], commanded, rtol=0, atol=1e-6)
        # A real motion: the arm moved during the display, and lagged behind its goals.
        assert np.ptp(state[sl], axis=0).max() > 0.05
        assert np.abs(state[sl] - action[sl]).max() > 1e-4


def test_per_trial_gives_one_episode_per_finished_trial_scored_by_its_best(
    experiment: Path,
) -> None:
    out = experiment.parent / "ds-per-trial"
    done = export(experiment, out, "--per", "trial")
    assert done.returncode == 0, done.stderr
    ds, rec = read_dataset(out), read_recording(experiment)
    last_row: dict[int, dict[str, str]] = {}
    for r in csv_rows(experiment):
        last_row[int(r["trial"])] = r
    finished = [d["trial"] for _, d in rec.events if d["event"] == "finished"]
    assert finished == sorted(last_row) and len(finished) == 4
    assert ds.info["total_episodes"] == len(ds.episodes) == len(finished)
    assert [e["hubotd/trial"] for e in ds.episodes] == finished
    assert {e["hubotd/candidate"] for e in ds.episodes} == {0}
    best = [int(last_row[trial]["best_so_far"]) for trial in finished]
    assert [e["hubotd/score"] for e in ds.episodes] == best
    score, reward = ds.column("evaluation.score"), ds.column("next.reward")
    for e, b in zip(ds.episodes, best, strict=True):
        sl = slice(e["dataset_from_index"], e["dataset_to_index"])
        np.testing.assert_array_equal(score[sl], b)
        assert reward[sl][-1] == np.float32((9 - b) / 9) and not reward[sl][:-1].any()
        # From the trial's started event to its finished event.
        trial = e["hubotd/trial"]
        samples = rec.window(rec.event(trial, "started"), rec.event(trial, "finished"))
        duration = rec.t[samples[-1]] - rec.t[samples[0]]
        assert (e["length"] - 1) / FPS <= duration + 1e-9 < e["length"] / FPS
    assert ds.info["hubotd"]["per"] == "trial"


def test_a_recording_without_any_trial_is_refused(tmp_path: Path) -> None:
    rec_dir = tmp_path / "rec"
    recorder = Recorder(
        RecordSettings(rec_dir, raw=False, candump=False), prefix="idle",
        metadata={"robot_id": "hubot"},
    ).start()  # fmt: skip
    for cycle in range(50):
        joints = {name: {"position": 0.01 * cycle, "goal": 0.0} for name in ARM_JOINTS}
        recorder.record_object("state/joints", {"t": cycle / 100, "cycle": cycle, "joints": joints})
    recorder.close()
    assert len(list(rec_dir.glob("idle-*.mcap"))) == 1
    out = tmp_path / "ds"
    one_line(export(rec_dir, out), str(rec_dir), "no hand-to-hand trial", "nothing to export")
    nothing_left(out)


def cut_point(path: Path) -> int:
    """Half the file, or past the first chunk that holds a score when that chunk ends later
    (on a fast machine the writer may put half the run in its first chunk): a file cut there
    keeps at least one scored candidate."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        scored = next(m.log_time for _, _, m in reader.iter_messages(topics=["trial/events"])
                      if json.loads(m.data)["event"] == "scored")  # fmt: skip
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    holding = next(c for c in chunks if c.message_end_time >= scored)
    return max(path.stat().st_size // 2, holding.chunk_start_offset + holding.chunk_length + 1)


def test_a_file_cut_short_is_refused_unless_allowed(
    tmp_path: Path, experiment: Path, dataset: tuple[Path, subprocess.CompletedProcess[str]]
) -> None:
    (source,) = (experiment / "recording").glob("*.mcap")
    cut = tmp_path / "cut" / source.name
    cut.parent.mkdir()
    data = source.read_bytes()
    cut.write_bytes(data[: cut_point(source)])
    out = tmp_path / "ds"
    one_line(export(cut.parent, out), str(cut), "cut short", "--allow-truncated")
    nothing_left(out)

    done = export(cut.parent, out, "--allow-truncated")
    assert done.returncode == 0, done.stderr
    whole, part = read_dataset(dataset[0]), read_dataset(out)
    assert 1 <= len(part.episodes) <= len(whole.episodes)
    # What the file holds up to its last whole chunk: the first episodes, the same ones.
    keys = ("hubotd/trial", "hubotd/candidate", "hubotd/score", "length")
    assert [[e[k] for k in keys] for e in part.episodes] == [
        [e[k] for k in keys] for e in whole.episodes[: len(part.episodes)]
    ]
    m = part.data.num_rows
    np.testing.assert_array_equal(
        part.column("observation.state"), whole.column("observation.state")[:m]
    )


def test_an_output_directory_that_is_not_empty_is_left_untouched(
    tmp_path: Path, experiment: Path
) -> None:
    out = tmp_path / "ds"
    (out / "meta").mkdir(parents=True)
    (out / "notes.txt").write_text("mine\n")
    (out / "meta" / "info.json").write_text("{}\n")
    before = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    one_line(export(experiment, out), str(out), "not empty")
    after = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == [
        Path("meta"),
        Path("meta/info.json"),
        Path("notes.txt"),
    ]
    assert not list(tmp_path.glob(".ds.tmp-*"))


def test_a_source_that_does_not_exist_is_refused(tmp_path: Path) -> None:
    source, out = tmp_path / "nowhere", tmp_path / "ds"
    one_line(export(source, out), str(source), "no such file or directory")
    nothing_left(out)


def test_fps_0_is_refused_by_the_parser(tmp_path: Path, experiment: Path) -> None:
    out = tmp_path / "ds"
    done = export(experiment, out, "--fps", "0")
    assert done.returncode == 2, done.stderr
    # argparse's usage, then its one error line.
    last = done.stderr.strip().splitlines()[-1]
    assert last.startswith("hubotd export lerobot: error: argument --fps: '0': expected "), last
    assert "whole number of frames per second" in last
    nothing_left(out)


LOAD = """
import json, sys
from lerobot.datasets.lerobot_dataset import LeRobotDataset
ds = LeRobotDataset("local/hubotd", root=sys.argv[1])
first, last = ds[0], ds[len(ds) - 1]
print(json.dumps({
    "len": len(ds), "num_episodes": ds.num_episodes, "fps": ds.fps,
    "last_reward": float(last["next.reward"]), "last_done": bool(last["next.done"]),
    "last_episode": int(last["episode_index"]),
    "first_state": [float(x) for x in first["observation.state"]],
    "first_action": [float(x) for x in first["action"]],
}))
"""


def lerobot_unavailable_reason() -> str | None:
    if not LEROBOT_PYTHON.exists():
        return f"no {LEROBOT_PYTHON} (a venv with lerobot 0.4.4, apart from the project's)"
    probe = subprocess.run(
        [str(LEROBOT_PYTHON), "-c", "import lerobot.datasets.lerobot_dataset"],
        capture_output=True, text=True, timeout=TIMEOUT,
    )  # fmt: skip
    if probe.returncode != 0:
        why = (probe.stderr.strip().splitlines() or ["?"])[-1]
        return f"{LEROBOT_PYTHON} cannot import lerobot.datasets ({why})"
    return None


def test_lerobot_loads_the_export(dataset: tuple[Path, subprocess.CompletedProcess[str]]) -> None:
    reason = lerobot_unavailable_reason()
    if reason:
        pytest.skip(f"lerobot is not installed here: {reason}")
    root, done = dataset
    assert done.returncode == 0, done.stderr
    env = {**os.environ, "HF_HUB_OFFLINE": "1", "HF_HOME": str(root.parent / "hf-home")}
    loaded = subprocess.run(
        [str(LEROBOT_PYTHON), "-c", LOAD, str(root)],
        capture_output=True, text=True, timeout=TIMEOUT, env=env, cwd=root.parent,
    )  # fmt: skip
    assert loaded.returncode == 0, loaded.stderr[-4000:]
    seen = json.loads(loaded.stdout.strip().splitlines()[-1])
    ds = read_dataset(root)
    last = ds.episodes[-1]
    assert seen["len"] == ds.data.num_rows
    assert seen["num_episodes"] == len(ds.episodes)
    assert seen["fps"] == FPS
    assert seen["last_episode"] == len(ds.episodes) - 1
    assert seen["last_done"] is True
    assert seen["last_reward"] == pytest.approx(float(ds.column("next.reward")[-1]), abs=1e-7)
    assert seen["last_reward"] == pytest.approx((9 - last["hubotd/score"]) / 9, abs=1e-6)
    np.testing.assert_allclose(seen["first_state"], ds.column("observation.state")[0], atol=1e-7)
    np.testing.assert_allclose(seen["first_action"], ds.column("action")[0], atol=1e-7)
