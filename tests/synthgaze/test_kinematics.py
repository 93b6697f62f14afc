"""Kinematics: forward kinematics with known answers, left/right, yaw, rigid head landmarks."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gfie.skeleton import COCO17
from synthgaze.people import bodies, kinematics
from synthgaze.people.bodies import mannequin_for
from synthgaze.people.mannequin import Mannequin
from synthgaze.scenes.meshes import rot_z

J = kinematics.JOINT_INDEX


@pytest.fixture(scope="module")
def model() -> Mannequin:
    return mannequin_for(0, 3)


def _random_pose(model: Mannequin, rng: np.random.Generator) -> kinematics.Pose:
    rots = Rotation.random(kinematics.N_JOINTS, random_state=int(rng.integers(1 << 31))).as_matrix()
    return kinematics.Pose(
        rng.uniform(-2, 2, 3),
        float(rng.uniform(-np.pi, np.pi)),
        rots,
        Rotation.random(2, random_state=int(rng.integers(1 << 31))).as_matrix(),
    )


def test_rest_pose_known_heights(model: Mannequin) -> None:
    L = model.lengths
    pose = kinematics.Pose.rest(np.array([0.0, 0.0, model.root_height]))
    T = kinematics.forward_kinematics(model, pose)
    z = T[:, 2, 3]
    assert z[J["pelvis"]] == pytest.approx(model.root_height)
    assert z[J["ankle_left"]] == pytest.approx(L["ankle_height"])
    assert z[J["ankle_right"]] == pytest.approx(L["ankle_height"])
    assert z[J["knee_left"]] == pytest.approx(L["ankle_height"] + L["shin"])
    assert z[J["hip_left"]] == pytest.approx(L["ankle_height"] + L["shin"] + L["thigh"])
    assert z[J["shoulder_right"]] == pytest.approx(
        model.root_height + L["spine"] + L["chest"] - L["shoulder_drop"]
    )
    assert z[J["wrist_left"]] == pytest.approx(z[J["shoulder_left"]] - L["upper_arm"] - L["forearm"])
    assert z[J["head"]] == pytest.approx(model.root_height + L["spine"] + L["chest"] + L["neck"])
    # every rest rotation is the identity: frames are world-aligned
    assert np.allclose(T[:, :3, :3], np.eye(3))
    # the body's height is its nominal stature within a few cm (hair on top)
    top = max(v[:, 2].max() for _, v, _, _ in bodies.posed_parts(model, T, pose.eye_rotations))
    assert model.body.height - 0.02 < top < model.body.height + 0.06


def test_left_is_the_persons_own_left(model: Mannequin) -> None:
    for yaw in (0.0, 0.7, np.pi / 2, -2.5):
        pose = kinematics.Pose.rest(np.array([1.0, 2.0, model.root_height]), yaw)
        k = kinematics.coco17(model, kinematics.forward_kinematics(model, pose))
        facing = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
        for left, right in (
            ("left_shoulder", "right_shoulder"),
            ("left_hip", "right_hip"),
            ("left_eye", "right_eye"),
            ("left_ear", "right_ear"),
            ("left_ankle", "right_ankle"),
        ):
            d = k[COCO17.index(left)] - k[COCO17.index(right)]
            # facing x (left - right) points up when left is on the person's left
            assert np.cross(facing, d)[2] > 0.05, (yaw, left)
        nose = k[0] - 0.5 * (k[COCO17.index("left_ear")] + k[COCO17.index("right_ear")])
        assert nose @ facing > 0.05  # the nose is in front


def test_bone_lengths_are_preserved_under_any_pose(model: Mannequin) -> None:
    rng = np.random.default_rng(0)
    rest = kinematics.forward_kinematics(model, kinematics.Pose.rest(np.zeros(3)))
    rest_k = kinematics.coco17(model, rest)
    pairs = [(c, p) for c, p in enumerate(kinematics.PARENTS) if p >= 0]
    for _ in range(20):
        T = kinematics.forward_kinematics(model, _random_pose(model, rng))
        for c, p in pairs:
            assert np.linalg.norm(T[c, :3, 3] - T[p, :3, 3]) == pytest.approx(
                np.linalg.norm(model.offsets[c])
            )
        assert np.allclose(np.einsum("jab,jcb->jac", T[:, :3, :3], T[:, :3, :3]), np.eye(3), atol=1e-12)
        k = kinematics.coco17(model, T)
        for a, b in ((1, 2), (0, 3), (3, 4)):  # face landmarks ride on the rigid head
            assert np.linalg.norm(k[a] - k[b]) == pytest.approx(np.linalg.norm(rest_k[a] - rest_k[b]))


def test_yaw_rotates_the_whole_body_about_the_root(model: Mannequin) -> None:
    rng = np.random.default_rng(1)
    pose = _random_pose(model, rng)
    T0 = kinematics.forward_kinematics(model, kinematics.Pose(pose.root, 0.0, pose.rotations, pose.eye_rotations))
    T1 = kinematics.forward_kinematics(model, kinematics.Pose(pose.root, 0.9, pose.rotations, pose.eye_rotations))
    Rz = rot_z(0.9)
    assert np.allclose(T1[:, :3, 3] - pose.root, (T0[:, :3, 3] - pose.root) @ Rz.T)
    assert np.allclose(T1[:, :3, :3], Rz @ T0[:, :3, :3])


def test_chain_transform_matches_full_fk(model: Mannequin) -> None:
    pose = _random_pose(model, np.random.default_rng(2))
    T = kinematics.forward_kinematics(model, pose)
    for name in ("pelvis", "head", "wrist_left", "ankle_right", "chest"):
        assert np.allclose(kinematics.chain_transform(model, pose, name), T[J[name]])


def test_yaw_pitch_round_trip() -> None:
    for yaw, pitch in ((0.3, -0.2), (-2.0, 0.9), (3.0, -1.2)):
        d = kinematics.yaw_pitch_rotation(yaw, pitch) @ [0.0, 1.0, 0.0]
        assert np.allclose(kinematics.yaw_pitch_of(d), (yaw, pitch))
    # yaw turns forward (+y) to the left (-x); pitch tilts it up
    assert np.allclose(kinematics.yaw_pitch_rotation(np.pi / 2, 0.0) @ [0, 1, 0], [-1, 0, 0])
    assert np.allclose(kinematics.yaw_pitch_rotation(0.0, np.pi / 2) @ [0, 1, 0], [0, 0, 1])
