"""Batched forward kinematics of Hubot's arms, parsed from the URDF (the one implementation).

The planners evaluate thousands of arm configurations per human evaluation, so FK here is a few
numpy matrix products over a batch: for a chain of fixed transforms and revolute joints,
``T = Π_i (T_origin_i · Rot(axis_i, q_i))``, evaluated for ``N`` configurations at once.

Geometry comes from ``sim_backend/models/hubot.urdf`` and nowhere else; a test checks these
results against PyBullet's link states on the same file to 1e-6 m. Frames are the URDF's, so
positions are in the ``base_link`` frame (REP-103: x forward, y left, z up, on the floor under
the robot's centre).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import numpy.typing as npt
from numpy.typing import NDArray

from hubotd import resources

FloatArray = NDArray[np.float64]

#: The URDF of Hubot, shipped with the twin (package data: found in the installed package).
URDF_PATH = resources.urdf()


@dataclass(frozen=True, slots=True)
class UrdfJoint:
    name: str
    kind: str  # revolute, continuous, prismatic, fixed
    parent: str
    child: str
    origin: FloatArray  # 4×4 transform parent link frame → joint frame
    axis: FloatArray  # unit 3-vector in the joint frame
    lower: float
    upper: float
    velocity: float
    effort: float

    @property
    def movable(self) -> bool:
        return self.kind != "fixed"


def _rpy_matrix(roll: float, pitch: float, yaw: float) -> FloatArray:
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    # URDF: R = Rz(yaw) · Ry(pitch) · Rx(roll)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _floats(text: str | None, n: int, default: float = 0.0) -> list[float]:
    if not text:
        return [default] * n
    values = [float(v) for v in text.split()]
    if len(values) != n:
        raise ValueError(f"URDF: expected {n} numbers, got {text!r}")
    return values


def parse_joints(path: Path = URDF_PATH) -> dict[str, UrdfJoint]:
    """Every joint of the URDF by name."""
    root = ET.parse(path).getroot()
    joints: dict[str, UrdfJoint] = {}
    for j in root.iter("joint"):
        origin = j.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, 3)
        rpy = _floats(origin.get("rpy") if origin is not None else None, 3)
        t = np.eye(4)
        t[:3, :3] = _rpy_matrix(*rpy)
        t[:3, 3] = xyz
        axis_el = j.find("axis")
        axis = np.array(_floats(axis_el.get("xyz") if axis_el is not None else None, 3, 0.0))
        if not axis.any():
            axis = np.array([1.0, 0.0, 0.0])  # the URDF default
        axis = axis / np.linalg.norm(axis)
        limit = j.find("limit")

        def lim(key: str, default: float, el: ET.Element | None = limit) -> float:
            return float(el.get(key, default)) if el is not None else default

        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise ValueError(f"URDF joint {j.get('name')!r} lacks a parent or child")
        name = j.get("name", "")
        joints[name] = UrdfJoint(
            name=name,
            kind=j.get("type", "fixed"),
            parent=parent.get("link", ""),
            child=child.get("link", ""),
            origin=t,
            axis=axis,
            lower=lim("lower", -math.inf),
            upper=lim("upper", math.inf),
            velocity=lim("velocity", math.inf),
            effort=lim("effort", math.inf),
        )
    return joints


def _chain(joints: dict[str, UrdfJoint], tip: str, root: str) -> list[UrdfJoint]:
    by_child = {j.child: j for j in joints.values()}
    chain: list[UrdfJoint] = []
    link = tip
    while link != root:
        joint = by_child.get(link)
        if joint is None:
            raise ValueError(f"URDF: link {tip!r} is not below {root!r}")
        chain.append(joint)
        link = joint.parent
    return chain[::-1]


def _rotations(axis: FloatArray, q: FloatArray) -> FloatArray:
    """(N, 4, 4) rotations about ``axis`` by each angle of ``q`` (Rodrigues)."""
    x, y, z = axis
    c, s = np.cos(q), np.sin(q)
    v = 1.0 - c
    r = np.zeros((q.shape[0], 4, 4))
    r[:, 0, 0] = c + x * x * v
    r[:, 0, 1] = x * y * v - z * s
    r[:, 0, 2] = x * z * v + y * s
    r[:, 1, 0] = y * x * v + z * s
    r[:, 1, 1] = c + y * y * v
    r[:, 1, 2] = y * z * v - x * s
    r[:, 2, 0] = z * x * v - y * s
    r[:, 2, 1] = z * y * v + x * s
    r[:, 2, 2] = c + z * z * v
    r[:, 3, 3] = 1.0
    return r


class KinematicChain:
    """A serial chain from ``root`` to ``tip`` link, its movable joints in order."""

    def __init__(self, tip: str, root: str = "base_link", path: Path = URDF_PATH) -> None:
        joints = parse_joints(path)
        self.tip = tip
        self.root = root
        self._chain = _chain(joints, tip, root)
        self.joints = [j for j in self._chain if j.movable]
        for j in self.joints:
            if j.kind not in ("revolute", "continuous"):
                raise ValueError(f"joint {j.name}: only revolute joints are supported here")
        self.names = [j.name for j in self.joints]
        self.lower = np.array([j.lower for j in self.joints])
        self.upper = np.array([j.upper for j in self.joints])
        self.velocity = np.array([j.velocity for j in self.joints])
        # Fold runs of fixed joints into the next joint's origin, once.
        self._steps: list[tuple[FloatArray, FloatArray | None]] = []
        pending = np.eye(4)
        for j in self._chain:
            pending = pending @ j.origin
            if j.movable:
                self._steps.append((pending, j.axis))
                pending = np.eye(4)
        self._tail = pending  # fixed transform from the last joint to the tip
        # For the hot path: Rodrigues, R(q) = I + sin q·K + (1 − cos q)·K², with the joint's
        # fixed origin rotation folded in: O·R(q) = O + sin q·(O·K) + (1 − cos q)·(O·K²).
        # positions() applies them from the tip back to the root on the position alone,
        # p = t1 + R1(t2 + R2(… + Rn·tail)), each step one (N, 3) @ (3, 9) product against the
        # three matrices stacked, so no (N, 3, 3) rotation is ever built (the last joint's
        # products with the fixed tail are constants): against carrying the rotations
        # forward, 1.4 times faster at N = 1, 2 times at N = 240 and 2.6 times at N = 1,000,
        # equal to 4e-16 m (measured on the arm).
        self._back: list[tuple[FloatArray, FloatArray]] = []
        for origin, axis in self._steps:
            assert axis is not None
            x, y, z = axis
            k = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
            o = origin[:3, :3]
            stacked = np.concatenate([o, o @ k, o @ k @ k]).T.copy()  # (3, 9): w @ stacked
            self._back.append((origin[:3, 3].copy(), stacked))
        self._back.reverse()
        self._tail_t = self._tail[:3, 3].copy()
        # The last joint turns the fixed tail: its three products are constants.
        self._tip_terms = (
            (self._back[0][0], self._tail_t @ self._back[0][1]) if self._back else None
        )

    @property
    def dof(self) -> int:
        return len(self.joints)

    def frames(self, q: FloatArray) -> FloatArray:
        """(N, dof + 1, 4, 4): the frame of every movable joint (after its rotation), then the
        tip's, in the root frame, for each configuration of ``q`` (N, dof)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[1] != self.dof:
            raise ValueError(
                f"{self.tip}: configurations have {q.shape[1]} joints, expected {self.dof}"
            )
        n = q.shape[0]
        out = np.empty((n, self.dof + 1, 4, 4))
        t = np.broadcast_to(np.eye(4), (n, 4, 4))
        for k, (origin, axis) in enumerate(self._steps):
            assert axis is not None
            t = (t @ origin) @ _rotations(axis, q[:, k])
            out[:, k] = t
        out[:, self.dof] = t @ self._tail
        return out

    def positions(self, q: FloatArray) -> FloatArray:
        """(N, 3) tip positions for configurations ``q`` (N, dof) — the planners' hot path."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        if q.shape[1] != self.dof:
            raise ValueError(
                f"{self.tip}: configurations have {q.shape[1]} joints, expected {self.dof}"
            )
        n, dof = q.shape
        if self._tip_terms is None:
            return np.tile(self._tail_t, (n, 1))
        s, v = np.sin(q), 1.0 - np.cos(q)
        t, c = self._tip_terms  # c: O·tail, (O·K)·tail, (O·K²)·tail
        k = dof - 1
        w = t + c[0:3] + s[:, k, None] * c[3:6] + v[:, k, None] * c[6:9]
        for t, stacked in self._back[1:]:
            k -= 1
            a = w @ stacked  # (N, 9): O·w, (O·K)·w, (O·K²)·w
            w = t + a[:, 0:3] + s[:, k, None] * a[:, 3:6] + v[:, k, None] * a[:, 6:9]
        out: FloatArray = w
        return out

    def clip(self, q: FloatArray) -> FloatArray:
        """``q`` clipped into the joint limits."""
        return np.clip(q, self.lower, self.upper)


@cache
def arm(side: str = "r") -> KinematicChain:
    """The 4-DOF arm (shoulder pitch, roll, yaw, elbow) of side ``r`` or ``l``, tip = hand."""
    if side not in ("r", "l"):
        raise ValueError(f"arm side {side!r}: expected 'r' or 'l'")
    return KinematicChain(f"{side}_hand_link")


#: The head's joints, base to camera: what points the head camera.
HEAD_JOINTS = ("head_pan", "head_tilt")


@cache
def camera_chain() -> KinematicChain:
    """base_link → camera_link through head_pan and head_tilt (the URDF)."""
    chain = KinematicChain("camera_link")
    if tuple(chain.names) != HEAD_JOINTS:
        raise ValueError(f"camera chain joints {chain.names}: expected {HEAD_JOINTS}")
    return chain


def camera_pose(pan: float, tilt: float) -> FloatArray:
    """The camera link's 4 × 4 frame in base_link at these head angles."""
    pose: FloatArray = camera_chain().frames(np.array([[pan, tilt]]))[0, -1]
    return pose


def camera_to_base(point_camera: npt.ArrayLike, pan: float, tilt: float) -> FloatArray:
    """A point in the camera link's frame, in base_link (m)."""
    pose = camera_pose(pan, tilt)
    out: FloatArray = pose[:3, :3] @ np.asarray(point_camera, dtype=np.float64) + pose[:3, 3]
    return out


def look_angles(point: npt.ArrayLike, pan: float = 0.0, tilt: float = 0.0) -> tuple[float, float]:
    """Head (pan, tilt) that put ``point`` (base frame) on the optical axis.

    The eye sits off both head axes (ahead of and above the tilt axis), so the angles are found
    by a few fixed-point steps from the given ones: each step aims from where the eye would be.
    Positive tilt looks down (the URDF's +y axis), positive pan to the left (REP-103).
    """
    target = np.asarray(point, dtype=np.float64).reshape(3)
    for _ in range(6):
        pose = camera_pose(pan, tilt)
        local = pose[:3, :3].T @ (target - pose[:3, 3])  # the point in the camera link
        d_pan = math.atan2(local[1], local[0])
        d_tilt = -math.atan2(local[2], math.hypot(local[0], local[1]))
        pan, tilt = pan + d_pan, tilt + d_tilt
        if abs(d_pan) < 1e-6 and abs(d_tilt) < 1e-6:
            break
    return pan, tilt


def front_reach_box(
    chain: KinematicChain,
    min_forward: float = 0.15,
    quantiles: tuple[float, float] = (5.0, 95.0),
    samples: int = 40_000,
    seed: int = 0,
) -> tuple[FloatArray, FloatArray]:
    """Where the arm's hand reaches in front of the robot: the (lower, upper) corners (m, base
    frame) of the box between the ``quantiles`` (per axis) of the hand positions of ``samples``
    configurations drawn uniformly within the joint limits, keeping those at least
    ``min_forward`` ahead of the base (Hubot's torso is 0.22 m deep: its front is at 0.11 m).

    What the hand-to-hand learner's map starts spread over (``SOMParams.init_box``): a box
    from the robot's own reach, so that nothing it starts from is set from where a person
    (real or synthetic) happens to offer hands. Deterministic for its ``seed``.
    """
    rng = np.random.default_rng(seed)
    q = rng.uniform(chain.lower, chain.upper, size=(samples, len(chain.lower)))
    hands = chain.positions(q)
    ahead = hands[hands[:, 0] >= min_forward]
    lower = np.percentile(ahead, quantiles[0], axis=0)
    upper = np.percentile(ahead, quantiles[1], axis=0)
    return lower, upper
