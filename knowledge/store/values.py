"""Validation and codecs of the values the store keeps (the arrays' format: the package docstring).

Scores, indices, finite float64 arrays of a given shape, imitation errors, SOM grids; arrays to
little-endian float64 BLOBs with their shape as JSON, and back (:func:`_decode` refuses a row whose
length does not fit its shape); the timestamps and the code version the store records. Every write
method checks its arguments with these before it begins a transaction, so bad input is a
ValueError naming the argument and writes nothing.
"""

from __future__ import annotations

import contextlib
import importlib.metadata
import json
import math
from collections.abc import Sequence
from datetime import UTC, datetime

import numpy as np

from hubotd.knowledge.params import FloatArray
from hubotd.knowledge.store.errors import KnowledgeStoreError

#: Human scores (seed 2005 §2.5): 0 is excellent, 9 the worst.
SCORE_RANGE = (0, 9)


def _utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="microseconds")


def _default_code_version() -> str:
    try:
        return importlib.metadata.version("hubotd")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def check_score(score: object, what: str = "human score") -> int:
    """``score`` as an int if it is an integer 0–9, else a ValueError naming it and the range."""
    lo, hi = SCORE_RANGE
    # bool is an int subclass, and True is no score; 3.0 is refused too: scores are keys 0–9.
    if isinstance(score, bool) or not isinstance(score, int | np.integer) or not lo <= score <= hi:
        raise ValueError(f"{what} {score!r}: expected an integer {lo} (excellent) … {hi}")
    return int(score)


def _check_index(value: object, what: str, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < minimum:
        raise ValueError(f"{what} {value!r}: expected an integer >= {minimum}")
    return int(value)


def _float_array(value: object, what: str, shape: Sequence[int | None]) -> FloatArray:
    """``value`` as a finite float64 array whose shape matches ``shape`` (None: any length)."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not an array of numbers ({exc})") from None
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        expected = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{what}: shape {arr.shape}, expected {expected}")
    if arr.size == 0:
        raise ValueError(f"{what}: shape {arr.shape} is empty")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{what}: holds NaN or infinity")
    return arr


def _check_error(value: object, what: str) -> float:
    """An imitation error: a finite number >= 0, as a float (−0.0 becomes 0.0)."""
    number = None
    if not isinstance(value, bool) and isinstance(value, int | float | np.integer | np.floating):
        with contextlib.suppress(OverflowError):  # an int beyond float64's range
            number = float(value)
    if number is None or not math.isfinite(number) or number < 0:
        raise ValueError(f"{what} {value!r}: expected a finite number >= 0")
    return number + 0.0


def _square(value: object, what: str) -> FloatArray:
    """An (N, N) array: the SNN's weights, one per ordered pair of neurons."""
    arr = _float_array(value, what, (None, None))
    if arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{what}: shape {arr.shape}, expected (N, N), one weight per neuron pair")
    return arr


def _check_grid(value: object, what: str, units: int, reference: str) -> tuple[int, ...]:
    """A SOM grid shape (any number of dimensions, each >= 1) with ``units`` units."""
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ValueError(f"{what} {value!r}: expected a tuple of integers >= 1")
    grid = tuple(value)
    if not grid or any(
        isinstance(g, bool) or not isinstance(g, int | np.integer) or g < 1 for g in grid
    ):
        raise ValueError(f"{what} {value!r}: expected a non-empty tuple of integers >= 1")
    shape = tuple(int(g) for g in grid)
    if math.prod(shape) != units:
        raise ValueError(
            f"{what} {shape}: {math.prod(shape)} units, expected {units} "
            f"(one per row of {reference})"
        )
    return shape


def _encode(arr: FloatArray) -> tuple[bytes, str]:
    """BLOB and shape of an array: little-endian float64 whatever the machine (files move)."""
    return np.ascontiguousarray(arr, dtype="<f8").tobytes(), json.dumps(list(arr.shape))


def _decode(blob: bytes, shape_json: str, what: str) -> FloatArray:
    shape = tuple(int(n) for n in json.loads(shape_json))
    if len(blob) != 8 * math.prod(shape):
        raise KnowledgeStoreError(
            f"{what}: {len(blob)} bytes stored for shape {shape}; the row is damaged"
        )
    # astype copies into a native, writable array (frombuffer's is read-only).
    arr: FloatArray = np.frombuffer(blob, dtype="<f8").reshape(shape).astype(np.float64)
    return arr


def _vector(blob: bytes, what: str) -> FloatArray:
    """A 3-vector column (24-byte BLOB; its length is checked by the schema)."""
    return _decode(blob, "[3]", what)
