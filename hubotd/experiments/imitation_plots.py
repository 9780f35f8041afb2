"""PNGs of the imitation experiment: the paper's Figs 10-11 (snapshot strips of the person's
motion and of the robot's imitation, rendered from the twin), the hand paths against the
robot's hand paths, and Fig. 12 (the behaviour modes over time).

Each ``plot_*`` function saves its PNG, closes its figure (a long run leaks none) and returns it,
closed: its axes and artists can still be read, e.g. by the tests; the callers may ignore it."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

_CASES = {"right-to-left": "fig10_case1_right_to_left.png",
          "top-to-bottom": "fig11_case2_top_to_bottom.png"}  # fmt: skip


def plot_strip(
    path: Path,
    kind: str,
    human: Sequence[tuple[float, np.ndarray]],
    robot: Sequence[tuple[float, np.ndarray]],
    human_path: np.ndarray,
) -> Figure:
    """Two rows: (1)-(4) the person's motion as the head camera saw it (with the detected
    hand path drawn), (5)-(8) the robot's imitation seen from in front of it, from its first
    configuration. Each frame is ``(seconds since the row's first frame, image)``, and its
    title says when it was taken."""
    n = max(len(human), len(robot), 1)
    fig, axes = plt.subplots(2, n, figsize=(2.6 * n, 4.8), squeeze=False)
    try:
        for k in range(n):
            for row, shots in enumerate((human, robot)):
                ax = axes[row][k]
                ax.axis("off")
                if k < len(shots):
                    t, image = shots[k]
                    ax.imshow(image)
                    ax.set_title(f"({row * n + k + 1}) t = {t:.2f} s", fontsize=9)
            ok = ~np.isnan(human_path).any(axis=1)
            if k < len(human):
                axes[0][k].plot(human_path[ok, 0], human_path[ok, 1], "-", color="yellow", lw=1)
        fig.suptitle(
            f"{kind}: the person (head camera, top) and the robot's imitation from its first "
            "configuration (bottom)"
        )
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return fig


def plot_paths(path: Path, rows: Sequence[Mapping[str, Any]]) -> Figure:
    """For the first learned gesture of each kind: the person's hand path mapped into the arm's
    workspace (mirror-like, the vertical plane in front of the shoulder) and the robot's hand
    path measured during the display, seen from in front of the robot (y, z)."""
    firsts: dict[str, Mapping[str, Any]] = {}
    for r in rows:
        if r.get("human_path") and r.get("robot_path") and r["kind"] not in firsts:
            firsts[r["kind"]] = r
    n = max(len(firsts), 1)
    fig, axes = plt.subplots(1, n, figsize=(3.4 * n, 3.6), squeeze=False)
    try:
        for ax, (kind, r) in zip(axes[0], firsts.items(), strict=False):
            h = np.asarray(r["human_path"])
            b = np.asarray(r["robot_path"])
            ax.plot(h[:, 1], h[:, 2], "o-", ms=3, label="person's hand (mapped)")
            ax.plot(b[:, 1], b[:, 2], "-", lw=2, label="robot's hand")
            ax.plot(h[0, 1], h[0, 2], "k^", ms=6, label="start of the gesture")
            # One square window around both paths, the same scale on both axes.
            both = np.vstack([h[:, 1:], b[:, 1:]])
            mid = 0.5 * (both.min(axis=0) + both.max(axis=0))
            half = 0.6 * max(float(np.ptp(both, axis=0).max()), 0.02)
            ax.set_xlim(mid[0] + half, mid[0] - half)  # seen from in front: its right (−y) right
            ax.set_ylim(mid[1] - half, mid[1] + half)
            ax.set_aspect("equal")
            ax.tick_params(labelsize=7)
            err = r.get("imitation_error")
            # The error's scale (docs/imitation.md): 0 the same shape, above 1 a different one.
            if err is None:  # no error measured: the kind alone
                ax.set_title(kind, fontsize=9)
            else:
                ax.set_title(f"{kind}\nimitation error {err:.2f} (0 same shape, >1 other)",
                             fontsize=9)  # fmt: skip
            ax.set_xlabel("y (m)")
            ax.set_ylabel("z (m)")
        axes[0][0].legend(fontsize=7, loc="best")
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return fig


_MODE_LANES = ("search", "imitation", "interaction")


def plot_timeline(path: Path, timeline: Sequence[Mapping[str, Any]]) -> Figure:
    """The 2004 paper's Fig. 12: the behaviour mode over (simulated) time, one lane per mode,
    each activity a bar coloured by the gesture's kind and labelled with how it ended (the
    person found, the gesture shown and imitated, recognised, then the next person searched
    for)."""
    kinds = sorted({str(s["kind"]) for s in timeline})
    colours = {k: plt.get_cmap("tab10")(i % 10) for i, k in enumerate(kinds)}
    fig, ax = plt.subplots(figsize=(12.0, 3.2))
    try:
        for span in timeline:
            lane = _MODE_LANES.index(span["mode"]) if span["mode"] in _MODE_LANES else -1
            t0, t1 = float(span["t0"]), float(span["t1"])
            ax.barh(lane, max(t1 - t0, 0.05), left=t0, height=0.6,
                    color=colours[str(span["kind"])], edgecolor="black", lw=0.5)  # fmt: skip
            label = span.get("label") or str(span["event"]).replace("_", " ")
            ax.text(t1, lane + 0.38, label, fontsize=6, ha="right", va="bottom")
        for kind in kinds:
            ax.barh(0, 0, color=colours[kind], label=kind)  # legend entries only
        ax.set_yticks(range(len(_MODE_LANES)))
        ax.set_yticklabels(_MODE_LANES)
        ax.set_ylim(-0.6, len(_MODE_LANES) - 0.1)
        ax.set_xlabel("simulated time (s)")
        ax.set_title("Behaviour modes over time (seed 2004, Fig. 12): search, imitative learning, "
                     "interaction, then the next person")  # fmt: skip
        ax.grid(True, axis="x", alpha=0.3)
        if kinds:
            ax.legend(fontsize=7, loc="upper left", ncols=len(kinds))
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    finally:
        plt.close(fig)
    return fig


def write_all(
    out: Path,
    strips: Mapping[str, Mapping[str, Any]],
    rows: Sequence[Mapping[str, Any]],
    timeline: Sequence[Mapping[str, Any]] = (),
) -> list[str]:
    written = []
    for kind, strip in strips.items():
        capture = strip["capture"]
        seen = [i for i in range(len(capture.frames)) if not np.isnan(capture.path_px[i, 0])]
        picks = [seen[int(k)] for k in np.linspace(0, len(seen) - 1, 4)] if seen else []
        name = _CASES.get(kind, f"strip_{kind}.png")
        t0 = capture.times[picks[0]] if picks else 0.0
        human = [(float(capture.times[i] - t0), capture.frames[i]) for i in picks]
        plot_strip(out / name, kind, human, strip.get("robot", []), capture.path_px)
        written.append(name)
    plot_paths(out / "hand_paths.png", rows)
    written.append("hand_paths.png")
    if timeline:
        plot_timeline(out / "fig12_modes.png", timeline)
        written.append("fig12_modes.png")
    return written
