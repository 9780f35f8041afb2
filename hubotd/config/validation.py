"""The machinery that checks a parsed TOML document and words every problem of it, one per line.

It knows TOML values (tables, strings, numbers, lists) and nothing of robots: it imports nothing
of the project, so :mod:`~hubotd.config.loader` can describe Hubot's tables with it and anything
else could describe its own. Its one rule is the product's standard for configuration errors:
each problem names the file, the dotted key, the value as written (:func:`show`) and what was
expected, and none stops the reading, so that one :class:`Report` holds every problem of a file.

- :class:`Report` collects the problem lines (``bad``, ``missing``, ``unknown`` with the
  closest known key suggested, ``note``).
- :class:`Table` reads one TOML table: each getter records its key as known, checks type and
  range, reports what is wrong and returns None for it; :meth:`Table.finish` reports the keys
  nobody asked for.
- :func:`convert` checks a value against a dataclass field's type hint, for tables that
  override fields of a frozen dataclass by name.
"""

from __future__ import annotations

import difflib
import json
import math
import types
from collections.abc import Callable, Mapping, Sequence
from enum import Enum
from pathlib import Path
from typing import Any, Final, TypeVar, Union, get_args, get_origin

__all__ = [
    "REQUIRED",
    "Check",
    "Conversion",
    "Converter",
    "Report",
    "Required",
    "Table",
    "convert",
    "is_int",
    "is_number",
    "one_line",
    "resolve_path",
    "show",
]


class Required(Enum):
    """The default of a key that must be present (None already means "absent, no value")."""

    REQUIRED = "required"


REQUIRED: Final = Required.REQUIRED
T = TypeVar("T")
#: A test of a raw TOML value (its type) or of a converted one (its range).
Check = Callable[[Any], bool]


# ---------------------------------------------------------------------------- wording


def show(value: object, limit: int = 80) -> str:
    """A value as it would be written in TOML, shortened for one line of an error."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
    elif isinstance(value, int | float):
        text = repr(value)
    elif isinstance(value, list | tuple):
        text = "[" + ", ".join(show(v, limit) for v in value) + "]"
    elif isinstance(value, Mapping):
        text = "{" + ", ".join(f"{k} = {show(v, limit)}" for k, v in value.items()) + "}"
    else:
        text = str(value)
    return text if len(text) <= limit else text[: limit - 1] + "…"


def one_line(text: str, limit: int = 200) -> str:
    """A library's message (often several lines) flattened into one line of an error."""
    flat = " ".join(text.split())
    return flat if len(flat) <= limit else flat[: limit - 1] + "…"


class Report:
    """The problems found so far, each one line naming the file, the key, the value, the want."""

    def __init__(self, file: str) -> None:
        self.file = file
        self.problems: list[str] = []

    def bad(self, key: str, value: object, expected: str) -> None:
        self.problems.append(f"{self.file}: {key} = {show(value)}: expected {expected}")

    def missing(self, key: str, expected: str) -> None:
        self.problems.append(f"{self.file}: {key} is missing: expected {expected}")

    def unknown(self, key: str, value: object, known: Sequence[str]) -> None:
        leaf = key.rsplit(".", 1)[-1]
        hint = difflib.get_close_matches(leaf, known, n=1)
        expected = f"one of {', '.join(known)}" if known else "no keys here"
        if hint:
            expected = f"{hint[0]!r} ({expected})"
        self.problems.append(
            f"{self.file}: {key} = {show(value)}: unknown key; expected {expected}"
        )

    def note(self, key: str, message: str) -> None:
        self.problems.append(f"{self.file}: {key}: {message}")


# ---------------------------------------------------------------------------- reading tables


def is_number(v: object) -> bool:
    """A finite TOML integer or float (a bool is an int to Python, not to TOML)."""
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def is_int(v: object) -> bool:
    """A TOML integer (not a bool)."""
    return isinstance(v, int) and not isinstance(v, bool)


class Table:
    """One TOML table being read: each getter records its key as known and any problem."""

    def __init__(self, report: Report, key: str, data: Mapping[str, Any]) -> None:
        self.report = report
        self.key = key
        self.data = data
        self.known: list[str] = []

    def dotted(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def has(self, name: str) -> bool:
        return name in self.data

    def value(
        self,
        name: str,
        default: T | Required | None,
        is_type: Check,
        convert: Callable[[Any], T],
        expected: str,
        ok: Check | None = None,
    ) -> T | None:
        """The value of ``name`` (converted), its default when absent, None when unusable."""
        if name not in self.known:
            self.known.append(name)
        if name not in self.data:
            if default is REQUIRED:
                self.report.missing(self.dotted(name), expected)
                return None
            return default
        raw = self.data[name]
        if not is_type(raw):
            self.report.bad(self.dotted(name), raw, expected)
            return None
        converted = convert(raw)
        if ok is not None and not ok(converted):
            self.report.bad(self.dotted(name), raw, expected)
            return None
        return converted

    def number(
        self, name: str, default: float | Required | None, expected: str, ok: Check | None = None
    ) -> float | None:
        return self.value(name, default, is_number, float, expected, ok)

    def integer(
        self, name: str, default: int | Required | None, expected: str, ok: Check | None = None
    ) -> int | None:
        return self.value(name, default, is_int, int, expected, ok)

    def string(
        self, name: str, default: str | Required | None, expected: str, ok: Check | None = None
    ) -> str | None:
        return self.value(name, default, lambda v: isinstance(v, str), str, expected, ok)

    def choice(self, name: str, default: str | Required, choices: Sequence[str]) -> str | None:
        expected = " or ".join(json.dumps(c) for c in choices)
        return self.string(name, default, expected, lambda v: v in choices)

    def list_of(
        self,
        name: str,
        default: tuple[Any, ...],
        expected: str,
        item_ok: Check,
        item_expected: str,
    ) -> tuple[Any, ...]:
        """A list whose items are each checked: the good ones, each bad one reported by index.

        ``default`` also stands in for a value that is not a list, so that the checks that
        depend on this key go on with something sensible.
        """
        values = self.value(name, default, lambda v: isinstance(v, list | tuple), tuple, expected)
        if values is None:
            return default
        good = []
        for i, item in enumerate(values):
            if item_ok(item):
                good.append(item)
            else:
                self.report.bad(f"{self.dotted(name)}[{i}]", item, item_expected)
        return tuple(good)

    def table(self, name: str, *, required: bool = False) -> Table | None:
        """A sub-table (None when absent or not a table)."""
        if name not in self.known:
            self.known.append(name)
        if name not in self.data:
            if required:
                self.report.missing(self.dotted(name), f"a [{self.dotted(name)}] table")
            return None
        raw = self.data[name]
        if not isinstance(raw, dict):
            self.report.bad(self.dotted(name), raw, f"a table [{self.dotted(name)}]")
            return None
        return Table(self.report, self.dotted(name), raw)

    def finish(self) -> None:
        """Report every key nobody asked for."""
        for name, raw in self.data.items():
            if name not in self.known:
                self.report.unknown(self.dotted(name), raw, self.known)


def resolve_path(base_dir: Path, text: str) -> Path:
    """A path as written in a file: ``~`` expanded, relative to the file's directory."""
    path = Path(text).expanduser()
    return path if path.is_absolute() else base_dir / path


# ---------------------------------------------------------------------------- typed fields

#: (ok, converted, expectation): the outcome of checking one value against one type.
Conversion = tuple[bool, Any, str]
#: The conversion of a type :func:`convert` does not know itself (a caller's own class).
Converter = Callable[[Any], Conversion]

_NOUNS: Final[Mapping[Any, str]] = {bool: "boolean", int: "integer", float: "number", str: "string"}


def convert(value: Any, hint: Any, custom: Mapping[Any, Converter] | None = None) -> Conversion:
    """(ok, converted, expectation) of a TOML value for a dataclass field of type ``hint``.

    It knows bool, int, float, str, ``X | None`` and tuples of those; ``custom`` converts
    further types (looked up by the hint itself). Any other field cannot be set from a file.
    """
    origin, args = get_origin(hint), get_args(hint)
    if origin in (Union, types.UnionType) and type(None) in args:
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return convert(value, inner[0], custom)
    if hint is bool:
        return isinstance(value, bool), value, "true or false"
    if hint is int:
        return is_int(value), value, "an integer"
    if hint is float:
        return is_number(value), float(value) if is_number(value) else None, "a number"
    if hint is str:
        return isinstance(value, str), value, "a string"
    if origin is tuple and all(a in _NOUNS or a is Ellipsis for a in args):
        if len(args) == 2 and args[1] is Ellipsis:
            expected = f"a list of {_NOUNS[args[0]]}s"
            items = args[:1] * (len(value) if isinstance(value, list) else 0)
        else:
            nouns = "/".join(sorted({_NOUNS[a] for a in args}))
            expected = f"a list of {len(args)} {nouns}s"
            items = args
        if not isinstance(value, list) or len(value) != len(items):
            return False, None, expected
        converted = [convert(v, a, custom) for v, a in zip(value, items, strict=True)]
        if not all(ok for ok, _, _ in converted):
            return False, None, expected
        return True, tuple(c for _, c, _ in converted), expected
    for kind, converter in (custom or {}).items():
        if hint is kind:  # by identity, as a hint need not be hashable
            return converter(value)
    return False, None, "nothing: this field cannot be set from a file"
