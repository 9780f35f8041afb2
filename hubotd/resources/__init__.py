"""The files hubotd reads at run time, found inside the installed package.

A robot installs hubotd with ``pip install .`` (not editable) and runs it from any directory, so
nothing the program reads may be looked up through the source tree. Everything is package data
of the wheel and found with :mod:`importlib.resources`:

- ``config/``: the shipped configurations (``hubot.toml``, the annotated example of a robot;
  ``sim.toml``, every bus on the in-process twin; ``hubot-remote.toml`` and the remote profile's
  ``zenoh-remote.json5``), ``config/people/``, the synthetic persons' files, and
  ``config/realism/``, the twin's realism profiles;
- ``foxglove-layout.json``: the Foxglove layout of the live view and the recordings;
- the URDF of Hubot, ``models/hubot.urdf`` of :mod:`hubotd.sim_backend` (the twin's model, and
  the one the kinematics and the configuration's limits are read from).

In the repository ``config`` and ``foxglove-layout.json`` here are symbolic links to the
top-level ``config/`` and ``docs/foxglove-layout.json``, where people look for them; a built
wheel holds copies. This module imports nothing of hubotd, so every layer may use it.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path

__all__ = ["config_dir", "foxglove_layout", "path", "person_file", "urdf"]


def path(name: str, package: str = __name__) -> Path:
    """The file or directory ``name`` (a ``/``-separated relative path) of ``package``.

    hubotd reads its data with the ordinary file API (PyBullet and ``tomllib`` take paths), so an
    installation must be a directory tree, as pip makes it; a zipped one is refused by name.
    """
    ref = resources.files(package).joinpath(*name.split("/"))
    if not isinstance(ref, Path):
        raise RuntimeError(
            f"{package}/{name}: hubotd is installed in a form that is not a directory ({ref!r}); "
            "expected a pip installation (site-packages/hubotd/...)"
        )
    if not ref.exists():
        raise FileNotFoundError(
            f"{ref}: not in this installation of hubotd (expected it in the package data; "
            "reinstall hubotd with `pip install .`)"
        )
    return ref


def config_dir() -> Path:
    """The shipped configurations' directory (``sim.toml``, ``hubot.toml``, ``people/``, ...)."""
    return path("config")


def person_file(name: str) -> Path:
    """A shipped synthetic person, ``config/people/<name>.toml`` (``comfort-field``, ...)."""
    return path(f"config/people/{name}.toml")


def urdf() -> Path:
    """Hubot's URDF (the twin's model, the kinematics' and the configuration's joint limits)."""
    return path("models/hubot.urdf", "hubotd.sim_backend")


def foxglove_layout() -> Path:
    """The Foxglove layout for the live view and recordings (the app's "Import from file")."""
    return path("foxglove-layout.json")
