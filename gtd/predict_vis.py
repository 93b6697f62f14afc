"""``gtd predict --vis``: the picture of a frame's predictions, made from a copy of the frame
blurred inside every head box found; nothing is drawn inside a head box."""

from __future__ import annotations

import math
from typing import Any

import cv2
import numpy as np

from gtd import transforms as T
from gtd.geometry import keypoint_valid
from gtd.keypoints import BODY_BONES
from gtd.person import PersonEstimate

# --vis: the blur covers the head box grown by this fraction of its size on each side.
VIS_BLUR_GROW = 0.1
VIS_JPEG_QUALITY = 90


# ---------------------------------------------------------------------------------------
# Pictures


def blur_head_boxes(image: np.ndarray, boxes: list[np.ndarray], grow: float = VIS_BLUR_GROW) -> np.ndarray:
    """Gaussian-blur each box (px, grown by ``grow`` of its size per side) of a (H, W, 3) uint8
    frame in place, sigma = :data:`gtd.transforms.HEAD_BLUR_SIGMA` times the grown box's longer
    side (the training blur's rule), reading a 3-sigma margin around the box."""
    h, w = image.shape[:2]
    for b in boxes:
        bw, bh = b[2] - b[0], b[3] - b[1]
        x0, y0, x1, y1 = b[0] - grow * bw, b[1] - grow * bh, b[2] + grow * bw, b[3] + grow * bh
        c0, r0 = max(math.floor(x0), 0), max(math.floor(y0), 0)
        c1, r1 = min(math.ceil(x1) + 1, w), min(math.ceil(y1) + 1, h)
        if c1 <= c0 or r1 <= r0:
            continue
        sigma = max(T.HEAD_BLUR_SIGMA * max(x1 - x0, y1 - y0), 1.0)
        rad = math.ceil(3 * sigma)
        pc0, pr0, pc1, pr1 = max(c0 - rad, 0), max(r0 - rad, 0), min(c1 + rad, w), min(r1 + rad, h)
        patch = cv2.GaussianBlur(image[pr0:pr1, pc0:pc1], (2 * rad + 1, 2 * rad + 1), sigma,
                                 borderType=cv2.BORDER_REFLECT_101)
        image[r0:r1, c0:c1] = patch[r0 - pr0:r1 - pr0, c0 - pc0:c1 - pc0]
    return image


def _outside(p: np.ndarray, q: np.ndarray, box: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The part of segment p -> q outside ``box`` that ends at q (None if q is inside the box)."""
    x0, y0, x1, y1 = box
    if x0 <= q[0] <= x1 and y0 <= q[1] <= y1:
        return None
    if not (x0 <= p[0] <= x1 and y0 <= p[1] <= y1):
        return p, q
    d = q - p
    t = 1.0
    for k, lo, hi in ((0, x0, x1), (1, y0, y1)):
        if d[k] > 0:
            t = min(t, (hi - p[k]) / d[k])
        elif d[k] < 0:
            t = min(t, (lo - p[k]) / d[k])
    return p + (t + 1e-3) * d, q


def draw_vis(bgr: np.ndarray, estimates: list[PersonEstimate], results: list[dict[str, Any] | None],
             min_conf: float) -> np.ndarray:
    """The ``--vis`` picture: a copy of the frame blurred inside every head box (grown by
    :data:`VIS_BLUR_GROW`), then body skeletons, head boxes, gaze rays (from the head box's
    edge to the retrieved target) and targets; nothing is drawn inside a head box."""
    img = blur_head_boxes(bgr.copy(), [e.head_box for e in estimates if e.head_box is not None])
    h, w = img.shape[:2]
    t = max(1, round(min(h, w) / 300))
    grown = []
    for e in estimates:
        if e.head_box is not None:
            b = e.head_box
            gw, gh = VIS_BLUR_GROW * (b[2] - b[0]), VIS_BLUR_GROW * (b[3] - b[1])
            grown.append(np.array([b[0] - gw, b[1] - gh, b[2] + gw, b[3] + gh]))
    for e, res in zip(estimates, results, strict=True):
        ok = keypoint_valid(e.keypoints, min_conf)
        color = (0, 200, 0) if res is not None else (0, 0, 200)
        for a, b in BODY_BONES:
            if ok[a] and ok[b]:
                cv2.line(img, tuple(round(v) for v in e.keypoints[a, :2]),
                         tuple(round(v) for v in e.keypoints[b, :2]), color, t, cv2.LINE_AA)
        for j in range(5, 17):
            if ok[j]:
                cv2.circle(img, tuple(round(v) for v in e.keypoints[j, :2]), t + 1, color, -1, cv2.LINE_AA)
        if e.head_box is not None:
            x0, y0, x1, y1 = (round(v) for v in e.head_box)
            cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), 1)
        if res is not None:
            seg = _outside(np.asarray(e.eye_uv, float), np.asarray(res["target_uv"], float), e.head_box)
            if seg is not None:
                p, q = (tuple(round(v) for v in s) for s in seg)
                cv2.line(img, p, q, (0, 255, 255), t + 1, cv2.LINE_AA)
                cv2.circle(img, q, 3 * t + 2, (0, 0, 255), -1, cv2.LINE_AA)
    # a privacy guard: whatever was drawn, the (grown) head boxes hold only the blurred frame
    blurred = blur_head_boxes(bgr.copy(), [e.head_box for e in estimates if e.head_box is not None])
    for b in grown:
        c0, r0 = max(math.floor(b[0]) + 1, 0), max(math.floor(b[1]) + 1, 0)
        c1, r1 = min(math.ceil(b[2]), w), min(math.ceil(b[3]), h)
        if c1 > c0 and r1 > r0:
            img[r0:r1, c0:c1] = blurred[r0:r1, c0:c1]
    for e in estimates:
        if e.head_box is not None:
            x0, y0, x1, y1 = (round(v) for v in e.head_box)
            cv2.rectangle(img, (x0, y0), (x1, y1), (255, 255, 255), 1)
    return img
