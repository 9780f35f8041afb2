"""Synthetic persons of any kind, loaded from a person file: the built-in ones and plug-ins.

A person file (``config/people/*.toml``) names its ``kind``:

- ``path-follower`` or ``comfort-field``: the built-in models of
  :mod:`hubotd.sim_backend.synthetic_person`, their keys at the top level of the file;
- ``python``: a plug-in. ``module = "FILE.py"`` (relative to the person file) defines
  ``make_person(seed: int, params: dict)``, and ``[params]`` is the table it is given. The object
  it returns has ``score(trial) -> int | None`` (0 excellent … 9, or None to skip), and optionally
  ``cost(trial) -> float`` (lower is better; only a study's oracle arm uses it), its batch form
  ``cost_batch(posture, hands (N, m, 3), target) -> (N,)`` (faster for the oracle; None: not
  this time) and ``offer(posture) -> (posture, target)``; without ``offer`` the file's
  ``standing_box`` and ``seated_box`` (or the shipped defaults) are where hands are offered.

Every kind may carry a ``[draw]`` table, ``key = [low, high]``: with ``--person-draw`` each seed
draws those parameters uniformly from their ranges (the top-level keys of a built-in kind, the
``[params]`` of a plug-in), so that no result rests on one hand-picked parameter set.

``trial`` is a plain dict (docs/learning.md, "Persons as plug-ins"): ``posture``, ``target``
(numpy (3,), m, base frame), ``t`` (numpy (k,), s from the candidate's start), ``hand`` (numpy
(k, 3), the measured hand positions), ``joints`` (numpy (k, 4), the measured right-arm angles,
rad) and ``index`` (how many candidates this person has scored before).

What a person says is checked here, never trusted: :meth:`Person.score` turns an exception, a
non-integer, NaN or a value outside 0 … 9 into a skipped candidate with a logged error naming the
module and the value, and counts it (:attr:`Person.failures`). The learner never receives the
person object: only the scores it gives.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import numbers
import sys
import tomllib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from hubotd.sim_backend.synthetic_person import (
    PERSON_KINDS,
    PersonModel,
    SyntheticPerson,
    model_from_table,
)

log = logging.getLogger("hubotd.person")

#: The kinds a person file may name: the built-in models and ``python`` (a plug-in).
KINDS = (*PERSON_KINDS, "python")
#: The keys a plug-in's file may have besides its ``[params]`` and ``[draw]`` tables.
PLUGIN_KEYS = ("kind", "module", "params", "draw", "standing_box", "seated_box")
Box = tuple[tuple[float, float, float], tuple[float, float, float]]


#: Where hands are offered when a file does not say (the built-in models' defaults).
_DEFAULT = PersonModel()


class PersonFileError(ValueError):
    """A person file that cannot be used: the message names the file and every problem."""


@dataclass(frozen=True)
class PersonSpec:
    """A person file, read and checked: what :meth:`build` needs to make a seeded person."""

    path: Path
    kind: str
    #: The built-in kinds' model (None for a plug-in).
    model: PersonModel | None = None
    #: A plug-in's ``make_person`` and ``[params]``.
    make: Callable[[int, dict[str, Any]], Any] | None = None
    params: dict[str, Any] = field(default_factory=dict)
    #: ``[draw]``: parameter → (low, high), drawn per seed with ``draw=True``.
    draw: dict[str, tuple[float, float]] = field(default_factory=dict)
    #: A plug-in's module file, as the person file names it (how errors name the module).
    module: str | None = None
    standing_box: Box = _DEFAULT.standing_box
    seated_box: Box = _DEFAULT.seated_box

    @property
    def name(self) -> str:
        """The file's stem: how studies and summaries name the person."""
        return self.path.stem

    def drawn(self, seed: int) -> dict[str, Any]:
        """The parameters a seed uses with ``--person-draw``: each ``[draw]`` key uniform in its
        range (a generator of its own, so the draw does not move any other random stream)."""
        rng = np.random.default_rng([seed, 0x5EED])
        return {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in sorted(self.draw.items())}

    def parameters(self, seed: int, draw: bool) -> dict[str, Any]:
        """The parameters this person is made with (for summary.json): the file's, and the
        drawn ones over them when ``draw``."""
        base: dict[str, Any] = dict(self.params)
        if self.model is not None:
            base = {k: v for k, v in _model_dict(self.model).items()}
        if draw:
            base.update(self.drawn(seed))
        return base

    def build(self, seed: int, draw: bool = False) -> Person:
        """A person with its own random streams from ``seed`` (and drawn parameters)."""
        if self.model is not None:
            model = self.model
            if draw:
                model = replace(model, **self.drawn(seed))
            return Person(self, _BuiltIn(SyntheticPerson(model, seed=seed)), seed)
        assert self.make is not None
        params = self.parameters(seed, draw)
        try:
            obj = self.make(seed, params)
        except Exception as exc:
            raise PersonFileError(
                f"person file {self.path}: make_person(seed={seed}, params) raised "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        if not callable(getattr(obj, "score", None)):
            raise PersonFileError(
                f"person file {self.path}: make_person returned {type(obj).__name__}, which has "
                "no score(trial) method"
            )
        return Person(self, obj, seed)


class _BuiltIn:
    """The built-in models behind the plug-in interface (score and cost of a trial). Hands are
    offered by :class:`Person` from the model's boxes, on a random stream apart from the score
    noise's, so that every arm of a study sees the same targets however many candidates each
    trial shows."""

    def __init__(self, person: SyntheticPerson) -> None:
        self._person = person

    def score(self, trial: Mapping[str, Any]) -> int:
        return self._person.score(trial["posture"], trial["hand"], trial["target"])

    def noiseless_batch(self, posture: str, hands: np.ndarray, target: np.ndarray) -> np.ndarray:
        return self._person.noiseless_scores(posture, hands, target)  # type: ignore[arg-type]

    def cost(self, trial: Mapping[str, Any]) -> float:
        hand = np.asarray(trial["hand"], dtype=float)
        scores = self._person.noiseless_scores(trial["posture"], hand[None], trial["target"])
        return float(scores[0])


class Person:
    """A seeded person from a :class:`PersonSpec`: offers hands and scores trials, checked."""

    def __init__(self, spec: PersonSpec, obj: Any, seed: int) -> None:
        self.spec = spec
        self._obj = obj
        self._rng = np.random.default_rng([seed, 0x0FFE5])
        #: Candidates scored (or attempted) and those whose score was refused.
        self.asked = 0
        self.failures = 0

    @property
    def has_cost(self) -> bool:
        """Whether the person can say a cost (what an oracle arm needs)."""
        return callable(getattr(self._obj, "cost", None))

    def offer(self, posture: str | None = None) -> tuple[str, np.ndarray]:
        """A posture and the hand's target (3,), m: the person's own ``offer``, else drawn
        from the file's boxes (a random posture when not given) on a stream of their own, so
        the n-th offer is the same whatever was scored before it. A plug-in's ``offer`` should
        keep its own stream too: every arm of a study must see the same targets."""
        own = getattr(self._obj, "offer", None)
        if callable(own):
            got = own(posture)
            try:
                p, target = got
                where = np.asarray(target, dtype=float).reshape(3)
            except (TypeError, ValueError):
                raise PersonFileError(
                    f"{self._where()}: offer({posture!r}) gave {got!r}: expected (posture, "
                    "[x, y, z])"
                ) from None
            if p not in ("standing", "seated") or not np.all(np.isfinite(where)):
                raise PersonFileError(
                    f"{self._where()}: offer({posture!r}) gave ({p!r}, {where.tolist()}): expected "
                    '"standing" or "seated" and a finite point'
                )
            return str(p), where
        if posture is None:
            posture = "standing" if self._rng.random() < 0.5 else "seated"
        lo, hi = self.spec.standing_box if posture == "standing" else self.spec.seated_box
        return posture, self._rng.uniform(lo, hi)

    def score(self, trial: dict[str, Any]) -> int | None:
        """The person's score of ``trial``, or None: skipped by the person, or refused (an
        exception, a non-integer, NaN, a value outside 0 … 9: logged, counted in
        :attr:`failures`)."""
        self.asked += 1
        try:
            got = self._obj.score(trial)
        except Exception as exc:
            return self._refuse(f"raised {type(exc).__name__}: {exc}")
        if got is None:
            return None
        if isinstance(got, bool) or not isinstance(got, numbers.Integral):
            if isinstance(got, float) and math.isfinite(got) and got.is_integer():
                got = int(got)  # 3.0 is the score 3
            else:
                return self._refuse(f"gave {got!r}: expected an integer 0 … 9 or None")
        if not 0 <= int(got) <= 9:
            return self._refuse(f"gave {got!r}: expected an integer 0 … 9 or None")
        return int(got)

    def cost(self, trial: dict[str, Any]) -> float:
        """The person's cost of ``trial`` (lower is better); an oracle arm's value. NaN or an
        exception is an error: a bound that cannot be computed is not a bound."""
        if not self.has_cost:
            raise PersonFileError(f"{self._where()}: has no cost(trial)")
        value = float(self._obj.cost(trial))
        if not math.isfinite(value):
            raise PersonFileError(f"{self._where()}: cost(trial) gave {value!r}: expected a number")
        return value

    def noiseless_batch(
        self, posture: str, hands: np.ndarray, target: np.ndarray
    ) -> np.ndarray | None:
        """The noiseless scores of many paths ``(N, m, 3)`` at once (what an oracle plans with,
        fast): the built-in models', or a plug-in's optional ``cost_batch(posture, hands,
        target)``; None when there is neither, or it says None (ask :meth:`cost` path by
        path)."""
        if isinstance(self._obj, _BuiltIn):
            return self._obj.noiseless_batch(posture, hands, target)
        batch = getattr(self._obj, "cost_batch", None)
        if not callable(batch):
            return None
        got = batch(posture, hands, target)
        if got is None:
            return None
        values = np.asarray(got, dtype=float)
        if values.shape != (len(hands),) or not np.all(np.isfinite(values)):
            raise PersonFileError(
                f"{self._where()}: cost_batch gave shape {values.shape} (finite: "
                f"{bool(np.all(np.isfinite(values)))}): expected ({len(hands)},) finite costs"
            )
        return values

    def _where(self) -> str:
        return f"person {self.spec.name} ({self.spec.module or self.spec.kind})"

    def _refuse(self, why: str) -> int | None:
        self.failures += 1
        log.error("%s: score(trial) %s; the candidate is skipped", self._where(), why)
        return None


def _model_dict(model: PersonModel) -> dict[str, Any]:
    return {k: getattr(model, k) for k in model.__dataclass_fields__}


def _box(value: Any, key: str, problems: list[str]) -> Box | None:
    ok = (
        isinstance(value, list)
        and len(value) == 2
        and all(isinstance(c, list) and len(c) == 3 for c in value)
        and all(isinstance(v, int | float) and not isinstance(v, bool) for c in value for v in c)
    )
    if not ok or not all(lo < hi for lo, hi in zip(value[0], value[1], strict=True)):
        problems.append(f"{key} {value!r}: expected [[x, y, z], [x, y, z]] with low < high")
        return None
    lo, hi = value
    return (float(lo[0]), float(lo[1]), float(lo[2])), (float(hi[0]), float(hi[1]), float(hi[2]))


def _draw_table(
    value: Any, allowed: Mapping[str, Any] | None, problems: list[str]
) -> dict[str, tuple[float, float]]:
    """``[draw]``: each key a [low, high] of numbers, low ≤ high; for a built-in kind, a
    numeric key of the model."""
    out: dict[str, tuple[float, float]] = {}
    if not isinstance(value, dict):
        problems.append(f"draw {value!r}: expected a table of key = [low, high]")
        return out
    for key, rng in value.items():
        if allowed is not None and not isinstance(allowed.get(key), float):
            numeric = sorted(k for k, v in allowed.items() if isinstance(v, float))
            problems.append(f"draw.{key}: not a number of this kind; expected one of "
                            f"{', '.join(numeric)}")  # fmt: skip
            continue
        ok = (
            isinstance(rng, list)
            and len(rng) == 2
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in rng)
            and all(math.isfinite(v) for v in rng)
        )
        if not ok or rng[0] > rng[1]:
            problems.append(f"draw.{key} {rng!r}: expected [low, high] with low <= high")
            continue
        out[key] = (float(rng[0]), float(rng[1]))
    return out


def _import(path: Path, module: Any, problems: list[str]) -> ModuleType | None:
    if not isinstance(module, str) or not module.endswith(".py"):
        problems.append(f"module {module!r}: expected a .py file's name, beside the person file")
        return None
    file = (path.parent / module).resolve()
    if not file.is_file():
        problems.append(f"module {module}: no such file {file}")
        return None
    name = f"hubotd_person_{file.stem.replace('-', '_')}_{abs(hash(str(file))):x}"
    spec = importlib.util.spec_from_file_location(name, file)
    if spec is None or spec.loader is None:
        problems.append(f"module {module}: {file} cannot be imported as Python")
        return None
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod  # dataclasses and pickling look a module up by its name
    try:
        spec.loader.exec_module(mod)
    except Exception as exc:
        sys.modules.pop(name, None)
        problems.append(f"module {module}: importing {file} raised {type(exc).__name__}: {exc}")
        return None
    return mod


def load_person_file(path: Path) -> PersonSpec:
    """Read and check a person file of any kind (see the module docstring).

    Raises :class:`PersonFileError` naming the file and every problem: a file that cannot be
    read, an unknown kind or key, a missing module or one without ``make_person``, a malformed
    box or ``[draw]`` range. A plug-in's ``[params]`` are checked by its ``make_person``, which
    is called once here (seed 0) so that a refusal is said before a run starts.
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise PersonFileError(f"person file {path}: {exc}") from None
    kind = data.get("kind", "path-follower")
    if kind not in KINDS:
        raise PersonFileError(
            f"person file {path}: kind {kind!r}: expected one of {', '.join(map(repr, KINDS))}"
        )
    problems: list[str] = []
    if kind != "python":
        draw_value = data.pop("draw", {})
        try:
            model = model_from_table(data, str(path))
        except ValueError as exc:
            raise PersonFileError(str(exc)) from None
        draw = _draw_table(draw_value, _model_dict(model), problems)
        if problems:
            raise PersonFileError(f"person file {path}: " + "; ".join(problems))
        return PersonSpec(path, kind, model=model, draw=draw,
                          standing_box=model.standing_box, seated_box=model.seated_box)  # fmt: skip
    unknown = sorted(set(data) - set(PLUGIN_KEYS))
    if unknown:
        problems.append(f"unknown key {', '.join(unknown)}; a python person has "
                        f"{', '.join(PLUGIN_KEYS)}")  # fmt: skip
    boxes: dict[str, Any] = {}
    for key in ("standing_box", "seated_box"):
        if key in data:
            box = _box(data[key], key, problems)
            if box is not None:
                boxes[key] = box
    params = data.get("params", {})
    if not isinstance(params, dict):
        problems.append(f"params {params!r}: expected a table")
        params = {}
    draw = _draw_table(data.get("draw", {}), None, problems)
    if "module" not in data:
        problems.append('no module: a python person names its file, e.g. module = "mine.py"')
    mod = _import(path, data.get("module"), problems) if "module" in data else None
    make = getattr(mod, "make_person", None) if mod is not None else None
    if mod is not None and not callable(make):
        problems.append(f"module {data['module']}: defines no make_person(seed, params)")
    if problems:
        raise PersonFileError(f"person file {path}: " + "; ".join(problems))
    spec = PersonSpec(path, kind, make=make, params=dict(params), draw=draw,
                      module=str(data["module"]), **boxes)  # fmt: skip
    spec.build(0)  # make_person refuses bad [params] here, before anything runs
    if draw:
        spec.build(0, draw=True)
    return spec
