"""The mannequins' skeleton and its kinematics: joints, poses, forward kinematics, posed meshes.

A mannequin is a kinematic tree of 17 joints (:data:`JOINTS`) with one rigid mesh part per
bone (:data:`PARTS`); :mod:`synthgaze.people.mannequin` builds the identities that ride on it.
Nothing here draws or imports a renderer.

Frames and conventions (world: metres, z up, floor at z = 0):

- The person frame: x = the person's right, y = forward (the facing direction), z = up.
  The person's own left is therefore -x: ``shoulder_left`` sits at negative x.
- Rest pose (every local rotation the identity): standing upright, arms hanging, head and
  eyes looking straight ahead (+y). Limbs hang along their joint frame's -z axis.
- Joint ``j``'s world transform: ``T[j] = T[parent] @ translate(offset[j]) @ R[j]``; the
  root is ``translate(root) @ Rz(yaw) @ R[pelvis]``. ``yaw`` = 0 faces world +y; a
  positive yaw turns the person to their left (counter-clockwise seen from above).
- Elementary rotations (:mod:`synthgaze.scenes.meshes`): ``Rx(+a)`` swings a hanging limb
  forward (hip/shoulder flexion) and tilts a forward-looking head up; ``Rz(+a)`` turns to
  the left.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from gfie.skeleton import COCO17
from synthgaze.scenes.meshes import rot_x, rot_z

if TYPE_CHECKING:
    from synthgaze.people.mannequin import Mannequin

# fmt: off
JOINTS = (
    "pelvis", "spine", "chest", "neck", "head",
    "shoulder_left", "elbow_left", "wrist_left",
    "shoulder_right", "elbow_right", "wrist_right",
    "hip_left", "knee_left", "ankle_left",
    "hip_right", "knee_right", "ankle_right",
)
PARENTS = (-1, 0, 1, 2, 3, 2, 5, 6, 2, 8, 9, 0, 11, 12, 0, 14, 15)  # index of each joint's parent
# fmt: on
JOINT_INDEX = {name: i for i, name in enumerate(JOINTS)}
N_JOINTS = len(JOINTS)

# Mesh parts and the joint each one rides on.
# fmt: off
PARTS = (
    ("head", "head"), ("neck", "neck"), ("torso", "chest"), ("abdomen", "spine"), ("pelvis", "pelvis"),
    ("upper_arm_left", "shoulder_left"), ("forearm_left", "elbow_left"), ("hand_left", "wrist_left"),
    ("upper_arm_right", "shoulder_right"), ("forearm_right", "elbow_right"), ("hand_right", "wrist_right"),
    ("thigh_left", "hip_left"), ("shin_left", "knee_left"), ("foot_left", "ankle_left"),
    ("thigh_right", "hip_right"), ("shin_right", "knee_right"), ("foot_right", "ankle_right"),
)
# fmt: on
HEAD_LANDMARKS = ("nose", "left_eye", "right_eye", "left_ear", "right_ear")
# COCO-17 joints that are skeleton joints (the rest are head landmarks).
_COCO_FROM_JOINT = {
    "left_shoulder": "shoulder_left",
    "right_shoulder": "shoulder_right",
    "left_elbow": "elbow_left",
    "right_elbow": "elbow_right",
    "left_wrist": "wrist_left",
    "right_wrist": "wrist_right",
    "left_hip": "hip_left",
    "right_hip": "hip_right",
    "left_knee": "knee_left",
    "right_knee": "knee_right",
    "left_ankle": "ankle_left",
    "right_ankle": "ankle_right",
}


def yaw_pitch_rotation(yaw: float, pitch: float) -> np.ndarray:
    """``Rz(yaw) @ Rx(pitch)``: turns the forward axis +y to the direction with that yaw
    (positive to the left) and pitch (positive up), without roll."""
    return rot_z(yaw) @ rot_x(pitch)


def yaw_pitch_of(direction: np.ndarray) -> tuple[float, float]:
    """Yaw (left positive) and pitch (up positive), radians, of a (3,) direction in a frame
    whose forward is +y and up +z; inverse of ``yaw_pitch_rotation(...) @ [0, 1, 0]``."""
    x, y, z = np.asarray(direction, dtype=np.float64)
    return float(np.arctan2(-x, y)), float(np.arctan2(z, np.hypot(x, y)))


@dataclass(frozen=True)
class Pose:
    """A mannequin's pose. root: (3,) world position of the pelvis joint, metres; yaw:
    heading about world z, radians (0 faces +y, positive turns left); rotations: (17, 3, 3)
    local joint rotations in :data:`JOINTS` order; eye_rotations: (2, 3, 3) left/right
    eyeball rotations in the head frame (identity looks straight ahead)."""

    root: np.ndarray
    yaw: float
    rotations: np.ndarray
    eye_rotations: np.ndarray

    @classmethod
    def rest(cls, root: np.ndarray, yaw: float = 0.0) -> Pose:
        """The rest pose (every rotation the identity) with the pelvis at ``root`` (3,) world
        metres, heading ``yaw`` radians."""
        return cls(
            np.asarray(root, dtype=np.float64),
            float(yaw),
            np.tile(np.eye(3), (N_JOINTS, 1, 1)),
            np.tile(np.eye(3), (2, 1, 1)),
        )

    def with_rotation(self, joint: str, R: np.ndarray) -> Pose:
        """A copy with the local rotation of ``joint`` replaced by ``R`` (3, 3)."""
        rots = self.rotations.copy()
        rots[JOINT_INDEX[joint]] = R
        return Pose(self.root, self.yaw, rots, self.eye_rotations)


def forward_kinematics(model: Mannequin, pose: Pose) -> np.ndarray:
    """World transforms of every joint: (17, 4, 4) float64, :data:`JOINTS` order."""
    rots = pose.rotations
    if rots.shape != (N_JOINTS, 3, 3):
        raise ValueError(f"pose.rotations must be ({N_JOINTS}, 3, 3), got {rots.shape}")
    R: list[np.ndarray] = [rot_z(pose.yaw) @ rots[0]] * N_JOINTS
    t: list[np.ndarray] = [np.asarray(pose.root, dtype=np.float64)] * N_JOINTS
    off = model.offsets
    for j in range(1, N_JOINTS):
        p = PARENTS[j]
        Rp = R[p]
        t[j] = t[p] + Rp @ off[j]
        R[j] = Rp @ rots[j]
    T = np.zeros((N_JOINTS, 4, 4))
    T[:, :3, :3] = R
    T[:, :3, 3] = t
    T[:, 3, 3] = 1.0
    return T


def chain_transform(model: Mannequin, pose: Pose, joint: str) -> np.ndarray:
    """(4, 4) world transform of one joint, computing only its chain from the root (cheaper
    than :func:`forward_kinematics` when one joint is needed)."""
    chain = []
    j = JOINT_INDEX[joint]
    while j >= 0:
        chain.append(j)
        j = PARENTS[j]
    R = rot_z(pose.yaw) @ pose.rotations[0]
    t = np.asarray(pose.root, dtype=np.float64)
    for j in reversed(chain[:-1]):
        t = t + R @ model.offsets[j]
        R = R @ pose.rotations[j]
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def head_point(T: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Head-frame point(s) (..., 3) -> world (..., 3), given FK transforms ``T`` (17, 4, 4)."""
    h = T[JOINT_INDEX["head"]]
    return np.asarray(local) @ h[:3, :3].T + h[:3, 3]


def coco17(model: Mannequin, T: np.ndarray) -> np.ndarray:
    """(17, 3) float64 world COCO-17 keypoints (:data:`gfie.skeleton.COCO17` order) from FK
    transforms ``T``; face keypoints are head landmarks, the others joint centres."""
    out = np.empty((17, 3))
    for i, name in enumerate(COCO17):
        if name in _COCO_FROM_JOINT:
            out[i] = T[JOINT_INDEX[_COCO_FROM_JOINT[name]], :3, 3]
        else:
            out[i] = head_point(T, model.landmarks[name])
    return out


def eye_centers_world(model: Mannequin, T: np.ndarray) -> np.ndarray:
    """(2, 3) world centres of the left and right eyeballs."""
    return head_point(T, model.eye_centers)
