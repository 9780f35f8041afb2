"""Every URDF joint's parent → child transform for given joint positions: what a viewer draws
the robot from (Foxglove's ``FrameTransforms``, ROS 2's ``tf``), pure arithmetic on tuples.

The joints come from :func:`hubotd.planning.kinematics.parse_joints`, the project's one URDF
parser; each joint's origin is turned into a quaternion once, so a message costs a few
products per joint (it is computed for every published joint sample).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hubotd.planning.kinematics import URDF_PATH, UrdfJoint, parse_joints

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]  # x, y, z, w (Foxglove's and ROS's order)


def quat_from_matrix(m: Any) -> Quat:
    """The unit quaternion of a 3×3 rotation matrix (Shepperd's method: stable for any angle)."""
    m00, m01, m02 = float(m[0][0]), float(m[0][1]), float(m[0][2])
    m10, m11, m12 = float(m[1][0]), float(m[1][1]), float(m[1][2])
    m20, m21, m22 = float(m[2][0]), float(m[2][1]), float(m[2][2])
    trace = m00 + m11 + m22
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = ((m21 - m12) / s, (m02 - m20) / s, (m10 - m01) / s, 0.25 * s)
    elif m00 > m11 and m00 > m22:
        s = 2.0 * math.sqrt(1.0 + m00 - m11 - m22)
        q = (0.25 * s, (m01 + m10) / s, (m02 + m20) / s, (m21 - m12) / s)
    elif m11 > m22:
        s = 2.0 * math.sqrt(1.0 + m11 - m00 - m22)
        q = ((m01 + m10) / s, 0.25 * s, (m12 + m21) / s, (m02 - m20) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m22 - m00 - m11)
        q = ((m02 + m20) / s, (m12 + m21) / s, 0.25 * s, (m10 - m01) / s)
    n = math.sqrt(sum(c * c for c in q))
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a·b (apply b, then a), both (x, y, z, w)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


@dataclass(frozen=True, slots=True)
class JointTransform:
    """One joint's parent link → child link transform, as Foxglove wants it."""

    joint: str
    parent: str
    child: str
    translation: Vec3
    rotation: Quat  # x, y, z, w


@dataclass(frozen=True, slots=True)
class _Joint:
    # Everything a message needs, computed once from the URDF: the hot path is a few products.
    name: str
    kind: str
    parent: str
    child: str
    translation: Vec3  # of the joint's origin, in the parent link frame
    rotation: Quat  # of the joint's origin
    axis: Vec3  # unit, in the joint frame
    axis_in_parent: Vec3  # the axis rotated into the parent frame (a prismatic joint's travel)


def _prepare(j: UrdfJoint) -> _Joint:
    r = j.origin[:3, :3]
    axis = (float(j.axis[0]), float(j.axis[1]), float(j.axis[2]))
    moved = r @ j.axis
    return _Joint(
        name=j.name,
        kind=j.kind,
        parent=j.parent,
        child=j.child,
        translation=(float(j.origin[0, 3]), float(j.origin[1, 3]), float(j.origin[2, 3])),
        rotation=quat_from_matrix(r),
        axis=axis,
        axis_in_parent=(float(moved[0]), float(moved[1]), float(moved[2])),
    )


class UrdfTransforms:
    """Every joint of a URDF and its transform for given joint positions (parsed once, with
    :func:`hubotd.planning.kinematics.parse_joints`, the project's one URDF parser)."""

    def __init__(self, path: Path = URDF_PATH) -> None:
        self.path = Path(path)
        self._joints = [_prepare(j) for j in parse_joints(self.path).values()]
        #: The joints whose transform depends on a position.
        self.movable = [j.name for j in self._joints if j.kind != "fixed"]

    def transforms(self, positions: Mapping[str, float]) -> list[JointTransform]:
        """Each joint's transform; a movable joint absent from ``positions`` is at 0 (where the
        URDF draws it). Revolute and continuous joints turn about their axis (rad), prismatic
        ones slide along it (m); fixed, floating and planar joints keep their origin."""
        out = []
        for j in self._joints:
            t, r = j.translation, j.rotation
            if j.kind in ("revolute", "continuous"):
                half = 0.5 * positions.get(j.name, 0.0)
                s = math.sin(half)
                ax, ay, az = j.axis
                r = quat_mul(r, (ax * s, ay * s, az * s, math.cos(half)))
            elif j.kind == "prismatic":
                d = positions.get(j.name, 0.0)
                px, py, pz = j.axis_in_parent
                t = (t[0] + px * d, t[1] + py * d, t[2] + pz * d)
            out.append(JointTransform(j.name, j.parent, j.child, t, r))
        return out
