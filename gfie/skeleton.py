"""The COCO-17 skeleton every label file uses: joint names in order, the upper body, the bones."""

from __future__ import annotations

# COCO-17 keypoint order, as every label file uses it.
COCO17 = (
    "nose", "left_eye", "right_eye", "left_ear", "right_ear",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_hip", "right_hip",
    "left_knee", "right_knee", "left_ankle", "right_ankle",
)
# The 13 upper-body joints of the paper (hips upward): the first 13 of COCO-17.
UPPER_BODY = COCO17[:13]
# Bones for drawing (pairs of COCO-17 indices).
COCO17_BONES = (
    (0, 1), (0, 2), (1, 3), (2, 4), (5, 6), (5, 7), (7, 9), (6, 8), (8, 10),
    (5, 11), (6, 12), (11, 12), (11, 13), (13, 15), (12, 14), (14, 16),
)
