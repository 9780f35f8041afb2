"""What both experiments share: exit codes, the control rate, a progress bar, seeds, JSON output.

Each experiment module imports this one and nothing of the other, so the two never form a circle.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any, TextIO

import numpy as np

EXIT_OK, EXIT_FAILED, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130

#: The experiments' control rate unless --rate-hz says otherwise (see the option's help).
DEFAULT_RATE_HZ = 50.0


class Progress:
    """A one-line progress bar on stderr (a line per 10 % when stderr is not a terminal)."""

    def __init__(self, total: int, stream: TextIO, enabled: bool) -> None:
        self.total, self.stream, self.enabled = total, stream, enabled
        self.tty = stream.isatty()
        self.start = time.monotonic()
        self._last_decile = -1

    def update(self, done: int, text: str) -> None:
        if not self.enabled or self.total <= 0:
            return
        frac = done / self.total
        elapsed = time.monotonic() - self.start
        eta = elapsed / done * (self.total - done) if done else 0.0
        bar = "#" * int(frac * 30)
        line = f"[{bar:<30}] {done}/{self.total} {text} {elapsed:.0f}s elapsed, ~{eta:.0f}s left"
        if self.tty:
            self.stream.write("\r" + line)
            if done == self.total:
                self.stream.write("\n")
        elif int(frac * 10) > self._last_decile:
            self._last_decile = int(frac * 10)
            self.stream.write(line + "\n")
        self.stream.flush()


def write_json_atomic(path: Path, data: Any) -> None:
    """Write ``data`` as indented JSON to ``path`` so that a reader sees the old or the new file."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=2)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


def write_timing(out: Path, wall_s: float, simulated_s: float) -> None:
    """``out/timing.json``: the run's wall-clock figures, kept apart from ``summary.json``.

    Everything else an experiment writes depends only on its arguments and seed, so that two
    runs compare byte for byte; how long a run took depends on the machine.
    """
    write_json_atomic(
        out / "timing.json",
        {
            "wall_s": round(wall_s, 2),
            "simulated_s": round(simulated_s, 2),
            "simulated_s_per_wall_s": round(simulated_s / wall_s, 2) if wall_s > 0 else None,
        },
    )


def derived_seed(*parts: int) -> int:
    """A seed for one random stream of a run, derived from the run's seed and the stream's ids."""
    return int(np.random.SeedSequence([abs(p) for p in parts]).generate_state(1)[0])
