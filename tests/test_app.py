"""The one assembly (hubotd.app): built in order, closed in reverse, the only daemon builder."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from support import free_port

from hubotd.app import App, AppConfig, RecordingError, TwinOptions, offer_point, posture
from hubotd.config import load_config, sim_config_path
from hubotd.drivers.base import LifecycleState
from hubotd.recording.reader import iter_files, read_recording
from hubotd.service.daemon import DaemonState

REPO = Path(__file__).resolve().parents[1]
#: Where product code lives (tests build daemons of their own to test the daemon itself).
PRODUCT = ("hubotd", "protocol", "drivers", "knowledge", "sim_backend", "benchmarks")


def test_only_the_assembly_constructs_the_daemon() -> None:
    builders = []
    for top in PRODUCT:
        for f in sorted((REPO / top).rglob("*.py")):
            for node in ast.walk(ast.parse(f.read_text(), str(f))):
                if isinstance(node, ast.Call):
                    fn = node.func
                    name = fn.id if isinstance(fn, ast.Name) else getattr(fn, "attr", "")
                    if name == "Daemon":
                        builders.append(str(f.relative_to(REPO)))
    assert builders == ["hubotd/app.py"], builders


def _torque_off_ids(data: bytes) -> list[int] | None:
    """The ids of a Sync Write of Torque_Enable (address 64) = 0 to every listed servo."""
    if len(data) < 12 or data[7] != 0x83 or data[8:10] != bytes([64, 0]):
        return None
    size = data[10] | data[11] << 8
    body = data[12:-2]
    items = [body[i : i + 1 + size] for i in range(0, len(body), 1 + size)]
    if size != 1 or any(item[1] != 0 for item in items):
        return None
    return [item[0] for item in items]


def test_an_error_inside_closes_in_reverse_and_the_recorder_last(tmp_path: Path) -> None:
    config = load_config(sim_config_path()).override(
        record=tmp_path / "rec", zenoh_listen=[f"tcp/127.0.0.1:{free_port()}"]
    )
    spec = AppConfig(config, twin=TwinOptions(physics="none"), paced=False)
    with pytest.raises(RuntimeError, match="the command failed"), App(spec) as app:
        app.start_buses()
        api = app.open_api()
        api.start()
        app.daemon_.on_cycle = api.publish
        for _ in range(20):
            app.daemon_.cycle()
        raise RuntimeError("the command failed")
    assert app.daemon is not None and app.daemon.state is DaemonState.STOPPED
    assert all(b.state is not LifecycleState.ACTIVE for b in app.daemon.buses)
    files = list(iter_files(tmp_path / "rec"))
    assert len(files) == 1
    rec = read_recording(files[0])
    assert not rec.truncated and rec.of("state/joints"), rec.topics()
    # The shutdown turned the torque off after the API had closed, and the file holds it: the
    # recorder was the last to close.
    writes = [bytes.fromhex(m.json()["data"]) for m in rec.of("raw/dxl") if m.json()["dir"] == "tx"]
    off = [ids for ids in map(_torque_off_ids, writes) if ids]
    assert off and sorted(off[-1]) == list(range(1, 13)), off
    last_state = max(m.log_time_ns for m in rec.of("state/joints"))
    last_off = max(
        m.log_time_ns
        for m in rec.of("raw/dxl")
        if m.json()["dir"] == "tx" and _torque_off_ids(bytes.fromhex(m.json()["data"]))
    )
    assert last_off > last_state


def test_a_recorder_that_cannot_start_closes_what_was_built(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    config = load_config(sim_config_path()).override(record=blocker / "rec")
    app = App(AppConfig(config, twin=TwinOptions(physics="none"), paced=False))
    with pytest.raises(RecordingError):
        app.open()
    assert app.daemon is not None and app.daemon.state is DaemonState.STOPPED
    app.close()  # twice is harmless


def test_a_stage_before_open_is_refused() -> None:
    app = App(AppConfig(load_config(sim_config_path())))
    with pytest.raises(RuntimeError, match="not open"):
        app.start_buses()


def test_person_and_offer_parsing() -> None:
    assert posture(None) is None and posture("none") is None and posture("seated") == "seated"
    with pytest.raises(ValueError, match="expected standing, seated or none"):
        posture("lying")
    assert offer_point("0.3,-0.2,1") == (0.3, -0.2, 1.0)
    with pytest.raises(ValueError, match="expected X,Y,Z"):
        offer_point("0.3,nan,1")
