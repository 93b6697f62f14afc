"""The GFIE layout: splits, annotation columns, file names, the format version and frame paths.

GFIE (Hu et al., CVPR 2023) stores one dataset as::

    rgb/{split}/scene{N}/{FFFF}.jpg        depth/{split}/scene{N}/{FFFF}.npy
    CameraKinect.npy                       {split}_annotation.txt

plus, in synthgaze folders (and for the real GFIE once a pose estimator has run),
``extras/{split}/scene{N}/{FFFF}.json``; synthgaze also writes ``mask/``, ``manifest.json``
and ``preview.png`` and may write depth as 16-bit PNG (``.png``, millimetres).
``docs/format.md`` documents every file, column and unit.

Conventions: OpenCV camera frame (x right, y down, z forward), metres, planar depth,
invalid depth = NaN once read; pixel coordinates with integer values at pixel centres.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

from gfie.errors import DatasetError

SPLITS = ("train", "valid", "test")
# GFIE's 16 annotation columns, in GFIE's order and spelling.
GFIE_COLUMNS = (
    "scene_id", "frame_id", "h_x_min", "h_y_min", "h_x_max", "h_y_max", "eye_u", "eye_v",
    "eye_X", "eye_Y", "eye_Z", "gaze_u", "gaze_v", "gaze_X", "gaze_Y", "gaze_Z",
)
EXTRA_COLUMNS = ("person_index", "person_id", "frame_index")
# GFIE's 16 annotation columns (GFIE's order and spelling), then synthgaze's extra columns.
ANNOTATION_COLUMNS = GFIE_COLUMNS + EXTRA_COLUMNS
# Columns read as int64 (GFIE's scene/frame ids and synthgaze's extra columns).
INTEGER_COLUMNS = ("scene_id", "frame_id", "person_index", "person_id", "frame_index")
CAMERA_FILE = "CameraKinect.npy"
DEPTH_EXTENSIONS = (".npy", ".png")  # float metres; png16 uint16 millimetres
MANIFEST_FILE = "manifest.json"
PREVIEW_FILE = "preview.png"
LOCK_FILE = ".synthgaze.lock"
FRAME_DIRS = ("rgb", "depth", "mask", "extras")
DATA_KINDS = ("rgb", "depth", "mask")  # the files an extras JSON records (its "files" member)
FILES_KEY = "files"
# The format written (docs/format.md, "Format versions"): 3 = the quantile-table sensor noise and
# unfiltered mask PNGs, with extras JSON that record their frame's files (sizes, SHA-256) and are sealed;
# 4 = skinned mannequin bodies, the balanced behaviour and the measured detector-like key points by
# default (each switchable back to format 3's: --bodies capsule --behaviour v3 --keypoints-model
# oracle; docs/bodies.md, docs/behaviour.md); 5 = skinned bodies with a front and a back (a shirt
# open down the front, shoes with toes) and faces in stronger contrast (docs/bodies.md), and the
# key-point table measured on them.
FORMAT_VERSION = 5
SEALED_FORMAT = 3  # the first format whose extras record and seal their frame's files (2 was never released)


def annotation_file(split: str) -> str:
    """``"train"`` -> ``"train_annotation.txt"``."""
    return f"{split}_annotation.txt"


def frame_file(root: str | os.PathLike, kind: str, split: str, scene_id: int, frame_id: int, ext: str) -> Path:
    """``root/kind/split/scene{N}/{FFFF}{ext}``: GFIE's scene number is not padded, the frame is (4 digits)."""
    return Path(root) / kind / split / f"scene{int(scene_id)}" / f"{int(frame_id):04d}{ext}"


def find_depth(root: str | os.PathLike, split: str, scene_id: int, frame_id: int) -> Path:
    """The depth file of a frame in whichever format exists (``.npy`` first).

    Raises:
        DatasetError: neither ``.npy`` nor ``.png`` exists.
    """
    for ext in DEPTH_EXTENSIONS:
        p = frame_file(root, "depth", split, scene_id, frame_id, ext)
        if p.is_file():
            return p
    base = frame_file(root, "depth", split, scene_id, frame_id, "")
    raise DatasetError(f"no depth file {base}.npy or {base}.png")


@dataclass(frozen=True)
class FramePaths:
    """Files of one frame. rgb: .jpg; depth: .npy or .png (depth format); mask: .png; extras: .json."""

    rgb: Path
    depth: Path
    mask: Path
    extras: Path

    def data_files(self) -> tuple[Path, Path, Path]:
        """The files written before the extras JSON (in :data:`DATA_KINDS` order)."""
        return self.rgb, self.depth, self.mask

    def all_files(self) -> tuple[Path, Path, Path, Path]:
        """Every file of the frame, the extras JSON last."""
        return self.rgb, self.depth, self.mask, self.extras


def frame_paths(out: Path, split: str, scene_id: int, frame_id: int, depth_format: str = "npy") -> FramePaths:
    """Paths of frame ``frame_id`` of GFIE scene ``scene_id`` in ``split`` under ``out``."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    rel = Path(split) / f"scene{int(scene_id)}"
    name = f"{int(frame_id):04d}"
    depth_ext = {"npy": ".npy", "png16": ".png"}.get(depth_format)
    if depth_ext is None:
        raise ValueError(f"depth_format must be 'npy' or 'png16', got {depth_format!r}")
    out = Path(out)
    return FramePaths(
        rgb=out / "rgb" / rel / f"{name}.jpg",
        depth=out / "depth" / rel / f"{name}{depth_ext}",
        mask=out / "mask" / rel / f"{name}.png",
        extras=out / "extras" / rel / f"{name}.json",
    )


def relative_path(path: Path, root: Path) -> str:
    """``path`` relative to ``root`` as posix text (``path`` itself when it lies elsewhere)."""
    try:
        return Path(path).relative_to(root).as_posix()
    except ValueError:
        return str(path)


@dataclass(frozen=True)
class FrameRecord:
    """A complete frame found on disk. split, scene_id, frame_id: its place; extras: its path."""

    split: str
    scene_id: int
    frame_id: int
    extras: Path


def scan_frames(out: Path) -> list[FrameRecord]:
    """All frames with an extras JSON under ``out``, ordered by split, scene, frame."""
    out = Path(out)
    found = []
    for split in SPLITS:
        root = out / "extras" / split
        if not root.is_dir():
            continue
        for scene_dir in root.iterdir():
            m = re.fullmatch(r"scene(\d+)", scene_dir.name)
            if not m or not scene_dir.is_dir():
                continue
            for f in scene_dir.glob("*.json"):
                fm = re.fullmatch(r"(\d{4,})\.json", f.name)
                if fm:
                    found.append(FrameRecord(split, int(m.group(1)), int(fm.group(1)), f))
    found.sort(key=lambda r: (SPLITS.index(r.split), r.scene_id, r.frame_id))
    return found
