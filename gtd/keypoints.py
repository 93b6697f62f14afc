"""COCO-17 for gtd: the joint names and indices, the left-right mirror, the bones, and the one
way key points are written to JSON (the extras' ``keypoints_2d_detected``, predict's output).

The names and bones are the format's (:data:`gfie.skeleton.COCO17`); see docs/format.md.
"""

from __future__ import annotations

import numpy as np

from gfie.skeleton import COCO17, COCO17_BONES

COCO17_NAMES: tuple[str, ...] = tuple(COCO17)
NUM_JOINTS = len(COCO17_NAMES)  # 17
_INDEX = {name: i for i, name in enumerate(COCO17_NAMES)}
NOSE, LEFT_EYE, RIGHT_EYE, LEFT_EAR, RIGHT_EAR = (_INDEX[n] for n in COCO17_NAMES[:5])
LEFT_SHOULDER, RIGHT_SHOULDER = _INDEX["left_shoulder"], _INDEX["right_shoulder"]
FACE = (NOSE, LEFT_EYE, RIGHT_EYE, LEFT_EAR, RIGHT_EAR)
# index of each joint's mirror image (left <-> right); the nose maps to itself
COCO17_FLIP = tuple(_INDEX[n.replace("left_", "\0").replace("right_", "left_").replace("\0", "right_")]
                    for n in COCO17_NAMES)
# the bones below the face (shoulders, arms, hips, legs), for drawing a body
BODY_BONES = tuple(b for b in COCO17_BONES if min(b) >= LEFT_SHOULDER)


def keypoints_json(kp: np.ndarray) -> list[list[float | None]]:
    """(17, 3) ``[u, v, conf]`` -> JSON lists: u, v to 0.001 px, conf to 1e-4; a joint not found
    (NaN u or v) has ``null`` u and v, and a NaN confidence is written 0.0 (docs/format.md: a
    missed joint is ``[null, null, 0.0]``)."""
    out = []
    for u, v, c in np.asarray(kp, dtype=np.float64):
        ok = np.isfinite(u) and np.isfinite(v)
        out.append([round(float(u), 3) if ok else None, round(float(v), 3) if ok else None,
                    round(float(c), 4) if np.isfinite(c) else 0.0])
    return out
