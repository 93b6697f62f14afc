"""Pictures of the mannequins of two synthgaze folders side by side (e.g. capsule and skinned
bodies of the same seed): the whole frame at its resolution and a close-up of each person.

``python scripts/mannequin_pictures.py OLD NEW --frames train/scene0/0003 ... --out docs/x``
writes ``X_frames.jpg`` (OLD above NEW, one column per frame) and ``X_closeup.jpg`` (each
frame's first person, its box from its 2D key points enlarged, OLD left of NEW, three pairs a
row).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np


def _frame(root: Path, key: str) -> tuple[np.ndarray, dict]:
    split, scene, frame = key.split("/")
    image = cv2.imread(str(root / "rgb" / split / scene / f"{frame}.jpg"))
    if image is None:
        raise SystemExit(f"error: no image {key} in {root}")
    extras = json.loads((root / "extras" / split / scene / f"{frame}.json").read_text())
    return image, extras


def _closeup(image: np.ndarray, extras: dict, size: tuple[int, int] = (270, 360)) -> np.ndarray:
    """The first person's box (its key points and head box, padded) with the aspect ratio of
    ``size`` (width, height), resized to it."""
    p = extras["persons"][0]
    kp = np.asarray(p["keypoints_2d"], dtype=np.float64)[:, :2]
    hb = np.asarray(p["head_box"], dtype=np.float64).reshape(2, 2)
    pts = np.vstack([kp, hb])
    (x0, y0), (x1, y1) = pts.min(0), pts.max(0)
    h = max(y1 - y0, 1.0) * 1.15
    cx, cy = 0.5 * (x0 + x1), 0.5 * (y0 + y1)
    w = h * size[0] / size[1]
    x0, x1, y0, y1 = (round(v) for v in (cx - w / 2, cx + w / 2, cy - h / 2, cy + h / 2))
    pad = cv2.copyMakeBorder(image, 400, 400, 400, 400, cv2.BORDER_CONSTANT, value=(40, 40, 40))
    crop = pad[y0 + 400:y1 + 400, x0 + 400:x1 + 400]
    return cv2.resize(crop, size, interpolation=cv2.INTER_CUBIC)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("old", type=Path)
    p.add_argument("new", type=Path)
    p.add_argument("--frames", nargs="+", required=True, help="split/scene/frame keys, e.g. train/scene0/0003")
    p.add_argument("--out", required=True, help="path prefix of the two pictures")
    a = p.parse_args(argv)
    tops, bottoms, closeups = [], [], []
    for key in a.frames:
        (io, eo), (inew, enew) = _frame(a.old, key), _frame(a.new, key)
        tops.append(io)
        bottoms.append(inew)
        closeups.append(np.hstack([_closeup(io, eo), _closeup(inew, enew)]))
    grid = np.vstack([np.hstack(tops), np.hstack(bottoms)])
    cv2.imwrite(f"{a.out}_frames.jpg", grid, [cv2.IMWRITE_JPEG_QUALITY, 80])
    rows = [np.hstack(closeups[i:i + 3]) for i in range(0, len(closeups), 3)]
    rows = [np.pad(r, ((0, 0), (0, rows[0].shape[1] - r.shape[1]), (0, 0))) for r in rows]
    cv2.imwrite(f"{a.out}_closeup.jpg", np.vstack(rows), [cv2.IMWRITE_JPEG_QUALITY, 85])
    return 0


if __name__ == "__main__":
    sys.exit(main())
