"""The numpy kinematics parsed from the URDF agree with PyBullet on the same file."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
import pybullet as p
import pytest

from hubotd.planning.kinematics import URDF_PATH, arm, parse_joints

ARM_JOINTS = {
    "r": ["r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow"],
    "l": ["l_shoulder_pitch", "l_shoulder_roll", "l_shoulder_yaw", "l_elbow"],
}


@pytest.fixture(scope="module")
def robot() -> Iterator[tuple[int, int, dict[str, int], dict[str, int]]]:
    client = p.connect(p.DIRECT)
    body = p.loadURDF(str(URDF_PATH), useFixedBase=True, physicsClientId=client)
    joints, links = {}, {}
    for i in range(p.getNumJoints(body, physicsClientId=client)):
        info = p.getJointInfo(body, i, physicsClientId=client)
        joints[info[1].decode()] = i
        links[info[12].decode()] = i
    yield client, body, joints, links
    p.disconnect(client)


def test_urdf_loads_with_the_design_joint_names(
    robot: tuple[int, int, dict[str, int], dict[str, int]],
) -> None:
    _, _, joints, links = robot
    for name in (
        *ARM_JOINTS["r"], *ARM_JOINTS["l"], "r_gripper", "l_gripper", "head_pan", "head_tilt",
        "wheel_left", "wheel_right",
    ):  # fmt: skip
        assert name in joints
    assert "camera_link" in links


@pytest.mark.parametrize("side", ["r", "l"])
def test_fk_agrees_with_pybullet(
    robot: tuple[int, int, dict[str, int], dict[str, int]], side: str
) -> None:
    client, body, joints, links = robot
    chain = arm(side)
    assert chain.names == ARM_JOINTS[side]
    rng = np.random.default_rng(7)
    q = rng.uniform(chain.lower, chain.upper, size=(25, 4))
    ours = chain.positions(q)
    frames = chain.frames(q)
    hand = links[f"{side}_hand_link"]
    for k in range(len(q)):
        for name, value in zip(chain.names, q[k], strict=True):
            p.resetJointState(body, joints[name], value, physicsClientId=client)
        state = p.getLinkState(body, hand, computeForwardKinematics=True, physicsClientId=client)
        theirs = np.array(state[4])  # the link frame's world position
        np.testing.assert_allclose(ours[k], theirs, atol=1e-6)
        np.testing.assert_allclose(frames[k, -1, :3, 3], theirs, atol=1e-6)
        rot = np.array(p.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        np.testing.assert_allclose(frames[k, -1, :3, :3], rot, atol=1e-6)


def test_design_geometry() -> None:
    right = arm("r")
    hanging = right.positions(np.zeros((1, 4)))[0]
    shoulder = right.frames(np.zeros((1, 4)))[0, 0, :3, 3]
    assert shoulder[2] == pytest.approx(1.0)  # shoulder about 1.0 m above the floor
    assert np.linalg.norm(hanging - shoulder) == pytest.approx(0.5)  # 0.25 + 0.25
    forward = right.positions(np.array([[np.pi / 2, 0, 0, 0]]))[0]
    assert forward[0] == pytest.approx(0.5, abs=1e-9) and forward[2] == pytest.approx(1.0)
    out = right.positions(np.array([[0, 0.5, 0, 0]]))[0]
    assert out[1] < shoulder[1]  # positive roll moves the right arm outward (-y)
    out_l = arm("l").positions(np.array([[0, 0.5, 0, 0]]))[0]
    assert out_l[1] > 0.19


def test_joint_limits_come_from_the_urdf() -> None:
    joints = parse_joints()
    right = arm("r")
    assert right.lower[3] == joints["r_elbow"].lower == 0.0
    assert right.upper[0] == joints["r_shoulder_pitch"].upper
    assert np.all(right.clip(np.full(4, 10.0)) == right.upper)
    with pytest.raises(ValueError, match="expected 4"):
        right.positions(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="'x'"):
        arm("x")


def test_the_maps_start_box_is_the_arms_reach_in_front_of_the_body() -> None:
    """SOMParams' init_box comes from the robot (its reach, from the URDF), never from where the
    synthetic persons offer hands: recomputed here, it is the constant to the centimetre."""
    from hubotd.knowledge.params import HANDOVER_TARGETS
    from hubotd.planning.kinematics import arm, front_reach_box

    lower, upper = front_reach_box(arm("r"))
    assert np.round(lower, 2).tolist() == list(HANDOVER_TARGETS.lower)
    assert np.round(upper, 2).tolist() == list(HANDOVER_TARGETS.upper)
    # Every corner is within the arm's reach of the shoulder (0.5 m) along each axis.
    shoulder = np.array([0.0, -0.19, 1.0])
    assert np.all(np.abs(np.array([lower, upper]) - shoulder) <= 0.5)
