"""A contact sheet of a few frames of any GFIE-layout folder, with their labels drawn.

Works from the files alone: the annotation files, RGB and depth, and, where they exist
(synthgaze datasets), the extras JSON. Each tile shows the RGB frame with, per person, the
head box (green), the eye -> gaze-target ray (yellow) with the target marked (red cross),
the exact COCO-17 skeleton (cyan; dimmed where occluded) and the detector-like keypoints
(magenta dots), plus a colourised depth inset (near = warm, invalid = black). On a real
GFIE folder (no extras) the annotation's head box, eye, target and ray are drawn.

``python -m synthgaze preview DIR [--out FILE] [--n K]``.
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gfie.annotations import read_annotation
from gfie.atomic import atomic_write, creatable_problem
from gfie.depth import read_depth
from gfie.errors import DatasetError
from gfie.extras import read_extras
from gfie.layout import PREVIEW_FILE, SPLITS, annotation_file, find_depth, frame_paths
from gfie.readers import read_rgb
from gfie.skeleton import COCO17_BONES

log = logging.getLogger(__name__)

TILE_WIDTH = 400
COLUMNS = 4
_GREEN, _YELLOW, _RED = (60, 220, 60), (40, 230, 255), (40, 40, 255)  # BGR
_CYAN, _DIM, _MAGENTA, _WHITE = (255, 220, 0), (140, 120, 60), (255, 60, 255), (255, 255, 255)


def pick_frames(frames: Sequence[tuple[str, int, int]], k: int) -> list[tuple[str, int, int]]:
    """``k`` frames spread over the splits and, within each split, evenly over its frames.

    frames: (split, scene_id, frame_id) in dataset order. Deterministic; every split present
    gets at least one tile when ``k`` allows.
    """
    by_split = {s: [f for f in frames if f[0] == s] for s in SPLITS}
    present = [s for s in SPLITS if by_split[s]]
    total = sum(len(by_split[s]) for s in present)
    k = min(k, total)
    quota = {s: 0 for s in present}
    for s in present[:k]:
        quota[s] = 1
    while sum(quota.values()) < k:  # then the largest deficit against each split's share
        open_ = [s for s in present if quota[s] < len(by_split[s])]
        s = max(open_, key=lambda s: (len(by_split[s]) / total * k - quota[s], -SPLITS.index(s)))
        quota[s] += 1
    chosen = []
    for s in present:
        items, q = by_split[s], quota[s]
        if q == 1:
            chosen.append(items[0])
        elif q > 1:  # q <= len(items): evenly spaced, distinct
            chosen.extend(items[round(i * (len(items) - 1) / (q - 1))] for i in range(q))
    return chosen


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    """depth: (H, W) metres, NaN invalid -> (H, W, 3) uint8 BGR (TURBO, near = red, invalid black)."""
    d = np.asarray(depth, dtype=np.float32)
    valid = np.isfinite(d) & (d > 0)
    out = np.zeros(d.shape + (3,), dtype=np.uint8)
    if valid.any():
        lo, hi = np.percentile(d[valid], [1, 99])
        t = np.clip((d - lo) / max(float(hi - lo), 1e-6), 0.0, 1.0)
        gray = np.where(valid, (255 * (1.0 - t)).round(), 0).astype(np.uint8)
        out = cv2.applyColorMap(gray, cv2.COLORMAP_TURBO)
        out[~valid] = 0
    return out


def _pt(uv: Sequence[float], s: float) -> tuple[int, int] | None:
    if uv is None or len(uv) < 2 or uv[0] is None or uv[1] is None:
        return None
    u, v = float(uv[0]), float(uv[1])
    if not (math.isfinite(u) and math.isfinite(v)):
        return None
    return round(u * s), round(v * s)


def _draw_person(img: np.ndarray, s: float, box: Sequence[float], eye: Sequence[float],
                 target: Sequence[float], person: dict[str, Any] | None) -> None:
    """Draw one person's labels on ``img`` (BGR, the frame scaled by ``s``); ``person``: extras or None."""
    if person is not None:
        kps = person.get("keypoints_2d") or []
        for a, b in COCO17_BONES:
            if a < len(kps) and b < len(kps) and kps[a][2] and kps[b][2]:
                pa, pb = _pt(kps[a], s), _pt(kps[b], s)
                if pa and pb:
                    color = _CYAN if kps[a][2] == 2 and kps[b][2] == 2 else _DIM
                    cv2.line(img, pa, pb, color, 2, cv2.LINE_AA)
        for kp in person.get("keypoints_2d_detected") or []:
            p = _pt(kp, s)
            if p and kp[2]:
                cv2.circle(img, p, 3, _MAGENTA, -1, cv2.LINE_AA)
    p0, p1 = _pt(box[:2], s), _pt(box[2:], s)
    if p0 and p1:
        cv2.rectangle(img, p0, p1, _GREEN, 2, cv2.LINE_AA)
    pe, pt = _pt(eye, s), _pt(target, s)
    if pe and pt:
        cv2.arrowedLine(img, pe, pt, _YELLOW, 2, cv2.LINE_AA, tipLength=0.04)
    if pe:
        cv2.circle(img, pe, 4, _YELLOW, -1, cv2.LINE_AA)
    if pt:
        cv2.drawMarker(img, pt, _RED, cv2.MARKER_TILTED_CROSS, 14, 3, cv2.LINE_AA)


def render_tile(root: Path, split: str, scene_id: int, frame_id: int, rows: Sequence[dict[str, float]],
                width: int = TILE_WIDTH) -> np.ndarray:
    """One labelled tile: (h, ``width``, 3) uint8 BGR.

    rows: the frame's annotation rows (column -> value); extras are used when they exist.
    """
    root = Path(root)
    paths = frame_paths(root, split, scene_id, frame_id)
    rgb = read_rgb(paths.rgb)
    h, w = rgb.shape[:2]
    s = width / w
    img = cv2.resize(np.ascontiguousarray(rgb[:, :, ::-1]), (width, max(1, round(h * s))),
                     interpolation=cv2.INTER_AREA)
    extras = read_extras(paths.extras) if paths.extras.exists() else None
    if extras is not None:
        for p in extras.get("persons", []):
            _draw_person(img, s, p["head_box"], p["eye_uv"], p["target_uv"], p)
    else:
        for r in rows:
            box = [r["h_x_min"], r["h_y_min"], r["h_x_max"], r["h_y_max"]]
            _draw_person(img, s, box, [r["eye_u"], r["eye_v"]], [r["gaze_u"], r["gaze_v"]], None)
    try:
        depth = read_depth(find_depth(root, split, scene_id, frame_id))
    except DatasetError:  # no or unreadable depth: the tile has no depth inset
        depth = None
    if depth is not None:
        ih, iw = img.shape[0] // 4, width // 4
        inset = cv2.resize(colorize_depth(depth), (iw, ih), interpolation=cv2.INTER_NEAREST)
        img[-ih - 2:, -iw - 2:] = _WHITE
        img[-ih:, -iw:] = inset
    caption = f"{split} scene{scene_id} {frame_id:04d}"
    if extras is not None and extras.get("scene_family"):
        caption += f" {extras['scene_family']}"
    # white text on a dark box (an outline drawn with a thicker stroke has other glyph
    # advances in some OpenCV builds, which garbles the caption)
    (tw, th), base = cv2.getTextSize(caption, cv2.FONT_HERSHEY_SIMPLEX, 0.5, 1)
    cv2.rectangle(img, (2, 18 - th - 4), (10 + tw, 18 + base), (0, 0, 0), -1)
    cv2.putText(img, caption, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, _WHITE, 1, cv2.LINE_AA)
    return img


def contact_sheet(tiles: Sequence[np.ndarray], columns: int = COLUMNS, gap: int = 4) -> np.ndarray:
    """Tiles (h_i, w, 3) uint8 -> one grid image (uint8 BGR), rows padded to the tallest tile."""
    if not tiles:
        raise ValueError("contact_sheet needs at least one tile")
    tw = tiles[0].shape[1]
    th = max(t.shape[0] for t in tiles)
    cols = min(columns, len(tiles))
    nrows = math.ceil(len(tiles) / cols)
    sheet = np.full((nrows * th + (nrows + 1) * gap, cols * tw + (cols + 1) * gap, 3), 32, dtype=np.uint8)
    for i, t in enumerate(tiles):
        r, c = divmod(i, cols)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y:y + t.shape[0], x:x + t.shape[1]] = t
    return sheet


# the contact sheet's formats, by the output's suffix (lower-cased): OpenCV's encoder parameters
IMAGE_FORMATS: dict[str, list[int]] = {
    ".png": [cv2.IMWRITE_PNG_COMPRESSION, 6],
    ".jpg": [cv2.IMWRITE_JPEG_QUALITY, 92],
    ".jpeg": [cv2.IMWRITE_JPEG_QUALITY, 92],
    ".webp": [cv2.IMWRITE_WEBP_QUALITY, 92],
    ".bmp": [],
    ".tif": [],
    ".tiff": [],
}


def image_format_problem(path: Path) -> str | None:
    """Why ``path`` cannot name a contact sheet (its suffix is no format of :data:`IMAGE_FORMATS`),
    or None."""
    suffix = Path(path).suffix.lower()
    if suffix in IMAGE_FORMATS:
        return None
    what = f"unknown image suffix {suffix!r}" if suffix else "no image suffix"
    return f"{path}: {what}; the format follows the suffix: {', '.join(IMAGE_FORMATS)}"


def write_preview(root: Path, path: Path | None = None, n: int = 8) -> Path | None:
    """Draw ``n`` frames of the GFIE-layout folder ``root`` into a contact sheet.

    path: output image (default ``root/preview.png``), in the format its suffix names (see
    :data:`IMAGE_FORMATS`; another suffix is a ValueError). Returns the path, or None when the
    folder has no annotated frame. Deterministic: the same folder gives the same bytes.
    """
    root = Path(root)
    path = Path(path) if path is not None else root / PREVIEW_FILE
    why = image_format_problem(path)
    if why:
        raise ValueError(why)
    if n < 1:
        raise ValueError(f"the preview needs at least one frame, got n={n}")
    why = output_problem(path)
    if why:
        raise ValueError(f"cannot write the preview to {path}: {why}")
    rows_by_frame: dict[tuple[str, int, int], list[dict[str, float]]] = {}
    for split in SPLITS:
        ann = root / annotation_file(split)
        if not ann.exists():
            continue
        _, rows = read_annotation(ann)
        for r in rows:
            rows_by_frame.setdefault((split, int(r["scene_id"]), int(r["frame_id"])), []).append(r)
    chosen = pick_frames(list(rows_by_frame), n)
    if not chosen:
        log.info("no annotated frames in %s: no preview", root)
        return None
    tiles = [render_tile(root, *key, rows_by_frame[key]) for key in chosen]
    suffix = path.suffix.lower()
    ok, buf = cv2.imencode(suffix, contact_sheet(tiles), IMAGE_FORMATS[suffix])
    if not ok:
        raise RuntimeError(f"OpenCV failed to encode the preview as {suffix}")
    try:
        atomic_write(path, buf.tobytes(), durable=True)
    except OSError as e:
        raise ValueError(f"cannot write the preview to {path}: {e.strerror or e}") from None
    return path


def output_problem(path: Path) -> str | None:
    """Why the preview cannot be written to ``path``, or None: it must be a file (not a folder)
    in a folder that exists or can be created, and that is writable (the file is written
    beside it, then renamed). Its suffix is checked by :func:`image_format_problem`."""
    if path.is_dir():
        return "it is a folder; give a file name such as sheet.png"
    if path.parent.is_dir():
        return None if os.access(path.parent, os.W_OK | os.X_OK) else f"{path.parent} is not writable"
    return creatable_problem(path)
