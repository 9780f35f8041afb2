"""What the shipped plug-in persons of ``config/people/`` share; not a person (no file names it).

A plug-in loads it beside itself (``runpy``, since plug-ins are imported from their files and
not as a package)::

    kit = SimpleNamespace(**runpy.run_path(str(Path(__file__).with_name("person_kit.py"))))

- :func:`checked`: a ``[params]`` table against the person's schema, refused with a ValueError
  that names the parameter, its value and what was expected (an unknown key too);
- :func:`noisy_score`: an ideal score (0 … 9, real) with N(0, noise), rounded, clipped;
- :func:`child` and :func:`person`: a person file that a wrapper builds on (``base``,
  ``members``), seeded from the wrapper's seed, paths relative to the shipped folder.
"""

import sys
import types
from pathlib import Path
from typing import Any

import numpy as np

from hubotd.sim_backend.persons import load_person_file
from hubotd.sim_backend.synthetic_person import REST_HAND

#: Fewer samples than this are a plan's few positions (at nominal times), not a display (the
#: display is sampled once per control cycle, 50 a second or more).
SPARSE = 20

#: Where a wrapper's relative person files are looked up: this folder (the wrappers' TOMLs sit
#: here too, so "relative to the wrapper's TOML" and "relative to its module" agree).
HERE = Path(__file__).parent


class Num:
    """A number in [lo, hi] (an integer when ``integer``: a drawn float is rounded)."""

    def __init__(self, default: float, lo: float, hi: float, integer: bool = False) -> None:
        self.default, self.lo, self.hi, self.integer = default, lo, hi, integer

    def check(self, name: str, value: Any) -> float | int:
        ok = not isinstance(value, bool) and isinstance(value, int | float)
        if ok and np.isfinite(value) and self.lo <= value <= self.hi:
            return round(value) if self.integer else float(value)
        kind = "an integer" if self.integer else "a number"
        raise ValueError(f"param {name} = {value!r}: expected {kind} in [{self.lo:g}, {self.hi:g}]")


class Choice:
    """One of a few words."""

    def __init__(self, default: str, options: tuple[str, ...]) -> None:
        self.default, self.options = default, options

    def check(self, name: str, value: Any) -> str:
        if value in self.options:
            return str(value)
        raise ValueError(f"param {name} = {value!r}: expected one of {', '.join(self.options)}")


class Files:
    """Person files (``.toml``, relative to this folder or absolute): ``count`` = (lo, hi) of
    them in a list, or one name when ``count`` is None (and "" when ``optional``)."""

    def __init__(
        self, default: Any, count: tuple[int, int] | None = None, optional: bool = False
    ) -> None:
        self.default, self.count, self.optional = default, count, optional

    def check(self, name: str, value: Any) -> Any:
        many = self.count is not None
        names = value if many and isinstance(value, list) else [value]
        lo, hi = self.count or (1, 1)
        if many and (not isinstance(value, list) or not lo <= len(value) <= hi):
            raise ValueError(
                f"param {name} = {value!r}: expected a list of {lo} to {hi} person files"
            )
        for item in names:
            if self.optional and item == "":
                continue
            if not isinstance(item, str) or not item.endswith(".toml"):
                raise ValueError(f"param {name} = {item!r}: expected a person file's name (.toml)")
            if not (HERE / item).is_file():
                raise ValueError(
                    f"param {name} = {item!r}: expected an existing person file "
                    f"(there is no {HERE / item})"
                )
        return list(value) if many else value


def from_rest(hand: np.ndarray) -> np.ndarray:
    """``hand`` (k, 3); a plan's few positions with the rest (REST_HAND, where the robot's hand
    starts) before them when they leave it out (a display's first sample is where the hand was,
    and is kept as it is)."""
    if len(hand) < SPARSE and float(np.linalg.norm(hand[0] - REST_HAND)) > 1e-3:
        return np.vstack([REST_HAND, hand])
    return hand


def checked(params: dict[str, Any], schema: dict[str, Any], who: str) -> dict[str, Any]:
    """``params`` over the schema's defaults, each checked; ValueError names the first problem."""
    unknown = sorted(set(params) - set(schema))
    if unknown:
        raise ValueError(
            f"{who}: unknown param {', '.join(unknown)}; the params are {', '.join(schema)}"
        )
    out = {}
    for name, rule in schema.items():
        try:
            out[name] = rule.check(name, params.get(name, rule.default))
        except ValueError as exc:
            raise ValueError(f"{who}: {exc}") from None
    return out


def noisy_score(ideal: float, noise: float, rng: np.random.Generator) -> int:
    """The score said: ``ideal`` (0 … 9) + N(0, noise), rounded to an integer 0 … 9."""
    return int(np.clip(np.rint(ideal + rng.normal(0.0, noise)), 0, 9))


def child(seed: int, k: int) -> int:
    """The seed of the ``k``-th person a wrapper builds on: its own stream, from ``seed``."""
    return int(np.random.SeedSequence([seed, 0xC41D, k]).generate_state(1)[0])


def person(name: str, seed: int, k: int, draw: bool) -> Any:
    """The person file ``name`` (relative to this folder), built with the ``k``-th child seed
    (and its own ``[draw]`` when ``draw``): a checked :class:`hubotd.sim_backend.persons.Person`.

    A file that builds on itself (directly or through others) is refused, not recursed into."""
    path = (HERE / name).resolve()
    # The files being built, shared by every copy of this module (each plug-in runs its own).
    state = sys.modules.setdefault("hubotd_person_kit_building", types.ModuleType("building"))
    building: list[Path] = state.__dict__.setdefault("files", [])
    if path in building:
        chain = " -> ".join(p.name for p in [*building, path])
        raise ValueError(f"person file {name} builds on itself: {chain}")
    building.append(path)
    try:
        return load_person_file(path).build(child(seed, k), draw)
    finally:
        building.pop()


def has_cost(people: list[Any]) -> bool:
    """Whether every one of ``people`` can say a cost (what a wrapper's cost needs)."""
    return all(p.has_cost for p in people)
