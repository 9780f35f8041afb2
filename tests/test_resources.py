"""The files read at run time come from the package (hubotd.resources), never the source tree."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

from hubotd import resources
from hubotd.cli.hubotd import main

REPO = Path(__file__).resolve().parents[1]
PACKAGE_DIRS = ("hubotd", "protocol", "drivers", "knowledge", "sim_backend")


def test_every_resource_is_found_and_is_the_repositorys_file() -> None:
    assert resources.urdf().read_bytes() == (REPO / "sim_backend/models/hubot.urdf").read_bytes()
    assert (resources.config_dir() / "sim.toml").read_bytes() == (
        REPO / "config/sim.toml"
    ).read_bytes()
    assert resources.person_file("path-follower").name == "path-follower.toml"
    assert (
        resources.foxglove_layout().read_bytes()
        == (REPO / "docs/foxglove-layout.json").read_bytes()
    )


def test_a_missing_resource_is_named() -> None:
    with pytest.raises(FileNotFoundError, match=r"no-such\.toml: not in this installation"):
        resources.path("config/no-such.toml")


def test_no_module_finds_data_through_its_own_location() -> None:
    """``Path(__file__)`` in the package points into site-packages once installed: refused."""
    offenders = []
    for top in PACKAGE_DIRS:
        for f in sorted((REPO / top).rglob("*.py")):
            tree = ast.parse(f.read_text(), str(f))
            for node in ast.walk(tree):
                if isinstance(node, ast.Name) and node.id == "__file__":
                    offenders.append(f"{f.relative_to(REPO)}:{node.lineno}")
    assert offenders == [], f"use hubotd.resources instead of __file__ in {offenders}"


@pytest.mark.parametrize(
    ("flag", "name"),
    [([], "hubot.toml"), (["--sim"], "sim.toml"), (["--remote"], "hubot-remote.toml")],
)
def test_config_example_prints_the_shipped_file(
    flag: list[str], name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["config", "example", *flag]) == 0
    assert capsys.readouterr().out == (REPO / "config" / name).read_text()


def test_config_example_passes_check_config_from_another_directory(tmp_path: Path) -> None:
    for flag in ([], ["--sim"]):
        out = subprocess.run(
            [sys.executable, "-m", "hubotd.cli.hubotd", "config", "example", *flag],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        (tmp_path / "robot.toml").write_text(out)
        done = subprocess.run(
            [sys.executable, "-m", "hubotd.cli.hubotd", "check-config", "robot.toml"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr
