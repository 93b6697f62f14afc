"""The raw RGB-D frames of ``gtd predict``: finding them (an image and its depth, a folder of such
pairs, or a GFIE/synthgaze folder), their intrinsics, and reading a depth in metres."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from gfie.camera import parse_intrinsics as synth_parse_intrinsics
from gfie.depth import read_depth
from gfie.errors import ConfigError, DatasetError
from gfie.layout import CAMERA_FILE, SPLITS, frame_file
from gfie.readers import image_size, npy_header, read_image, read_npy

# A float .npy depth is metres (GFIE); one whose valid values have a median above this is
# refused as not metres (millimetres, most likely: an indoor frame's median is 1-5 m).
MAX_MEDIAN_DEPTH_M = 20.0
IMAGE_EXTENSIONS = (".jpg", ".jpeg", ".png")


class PredictError(ValueError):
    """Bad input to ``gtd predict`` (the message says what is wrong and how to fix it)."""


# ---------------------------------------------------------------------------------------
# Inputs


@dataclass(frozen=True)
class FrameSpec:
    """One RGB-D frame to predict on.

    name: output path stem relative to ``--out`` (``NAME`` or ``{split}/scene{N}/{FFFF}``).
    rgb, depth: files. keypoints: the extras-layout key-point file (``--keypoints-from``) or None.
    """

    name: str
    rgb: Path
    depth: Path
    keypoints: Path | None = None


def parse_intrinsics(value: str) -> np.ndarray:
    """``"fx,fy,cx,cy"`` or a ``CameraKinect.npy``-style file -> (4,) float64 pixels (the
    generator's own parser, :func:`gfie.camera.parse_intrinsics`).

    Raises:
        PredictError: neither 4 numbers with fx, fy > 0 nor a readable intrinsics file.
    """
    try:
        return np.array(synth_parse_intrinsics(value), dtype=np.float64)
    except ConfigError as e:
        raise PredictError(f"--{e}") from None


def _depth_beside(image: Path) -> Path | None:
    stem = image.with_suffix("")
    for cand in (stem.with_suffix(".npy"), Path(f"{stem}_depth.npy"), Path(f"{stem}_depth.png")):
        if cand.is_file():
            return cand
    return None


def _is_gfie(root: Path) -> bool:
    return (root / "rgb").is_dir() and (root / "depth").is_dir()


def find_frames(input_path: str | os.PathLike, depth: str | os.PathLike | None = None,
                keypoints_from: str | os.PathLike | None = None, split: str | None = None
                ) -> tuple[list[FrameSpec], Path | None]:
    """The frames of ``input_path`` and the intrinsics file it brings (GFIE layout), if any.

    ``input_path`` is one of:

    - an RGB image (``.jpg``/``.jpeg``/``.png``) with ``depth`` or, beside it, ``NAME.npy``,
      ``NAME_depth.npy`` or ``NAME_depth.png`` (depth as ``.npy`` float metres, or integer units
      times ``depth_scale``: an integer ``.npy`` or a 16-bit PNG, see :func:`read_frame_depth`);
    - a folder of such pairs (matched by name; files named ``*_depth.*`` are depth maps);
    - a GFIE/synthgaze folder (``rgb/{split}/scene{N}/{FFFF}.jpg`` and ``depth/...``;
      annotations are not read): every split present, or ``split``.

    With ``keypoints_from``, each frame's key points are read from
    ``DIR/extras/{split}/scene{N}/{FFFF}.json`` (GFIE layout) or ``DIR/NAME.json`` (pairs).

    Raises:
        PredictError: no such input, an image without depth, no frame, a missing key-point file.
    """
    src = Path(input_path)
    kdir = Path(keypoints_from) if keypoints_from else None
    if kdir is not None and not kdir.is_dir():
        raise PredictError(f"--keypoints-from {kdir} is not a folder")
    frames: list[FrameSpec] = []
    camera: Path | None = None
    if src.is_file():
        if src.suffix.lower() not in IMAGE_EXTENSIONS:
            raise PredictError(f"--input {src}: expected an RGB image ({', '.join(IMAGE_EXTENSIONS)}) or a folder")
        d = Path(depth) if depth else _depth_beside(src)
        if d is None or not d.is_file():
            raise PredictError(f"no depth for {src}: pass --depth FILE or put {src.stem}.npy "
                               f"(or {src.stem}_depth.png) beside it")
        kp = kdir / f"{src.stem}.json" if kdir else None
        frames.append(FrameSpec(src.stem, src, d, kp))
    elif src.is_dir() and _is_gfie(src):
        splits = [split] if split else [s for s in SPLITS if (src / "rgb" / s).is_dir()]
        if split and split not in SPLITS:
            raise PredictError(f"--split must be one of {', '.join(SPLITS)}, got {split!r}")
        for s in splits:
            for scene_dir in sorted((src / "rgb" / s).glob("scene*"), key=lambda p: (len(p.name), p.name)):
                if not scene_dir.name[5:].isdigit():
                    continue
                n = int(scene_dir.name[5:])
                for img in sorted(scene_dir.glob("*.jpg")):
                    if not img.stem.isdigit():
                        continue
                    f = int(img.stem)
                    d = next((p for p in (frame_file(src, "depth", s, n, f, e) for e in (".npy", ".png"))
                              if p.is_file()), None)
                    if d is None:
                        raise PredictError(f"no depth for {img}: expected {frame_file(src, 'depth', s, n, f, '.npy')}")
                    kp = frame_file(kdir, "extras", s, n, f, ".json") if kdir else None
                    frames.append(FrameSpec(f"{s}/scene{n}/{f:04d}", img, d, kp))
        if (src / CAMERA_FILE).is_file():
            camera = src / CAMERA_FILE
    elif src.is_dir():
        if depth:
            raise PredictError("--depth goes with a single RGB image, not a folder")
        images = sorted(p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS
                        and not p.stem.endswith("_depth"))
        for img in images:
            d = _depth_beside(img)
            if d is None:
                raise PredictError(f"no depth for {img}: put {img.stem}.npy (float metres) or {img.stem}_depth.png "
                                   f"(16-bit) beside it")
            kp = kdir / f"{img.stem}.json" if kdir else None
            frames.append(FrameSpec(img.stem, img, d, kp))
    else:
        raise PredictError(f"--input {src} does not exist")
    if not frames:
        raise PredictError(f"--input {src} holds no RGB-D frame (see python -m gtd predict --help)")
    if kdir is not None:
        missing = [f.keypoints for f in frames if not f.keypoints.is_file()]
        if missing:
            raise PredictError(f"--keypoints-from {kdir} lacks {len(missing)} key-point file(s), e.g. {missing[0]} "
                               f"(write them with python -m gtd pose, or run the pose model: --pose-weights)")
    return frames, camera


def check_sizes(frames: list[FrameSpec]) -> None:
    """Every frame's RGB and depth have the same size (read from the file headers only).

    Raises:
        PredictError: an unreadable file or sizes that differ (the depth must be registered to
            the colour frame, pixel for pixel).
    """
    for fr in frames:
        try:
            rgb_wh = image_size(fr.rgb)
            if fr.depth.suffix.lower() == ".npy":
                shape = npy_header(fr.depth)[0]
                depth_wh = (shape[1], shape[0]) if len(shape) == 2 else None
            else:
                depth_wh = image_size(fr.depth, where=f"depth {fr.depth}")
        except DatasetError as e:
            raise PredictError(str(e)) from None
        if depth_wh is None:
            raise PredictError(f"depth {fr.depth} must be an (H, W) map")
        if rgb_wh != depth_wh:
            raise PredictError(f"{fr.rgb} is {rgb_wh[0]}x{rgb_wh[1]} but its depth {fr.depth} is "
                               f"{depth_wh[0]}x{depth_wh[1]}: register the depth to the colour frame first")


def read_frame_depth(path: Path, depth_scale: float) -> np.ndarray:
    """(H, W) float32 metres, NaN invalid.

    A float ``.npy`` is metres (GFIE's convention; refused when the median of its valid values
    exceeds :data:`MAX_MEDIAN_DEPTH_M`, as no metres); integer depth, a 16-bit PNG or an
    integer-dtype ``.npy``, is in sensor units (millimetres by default) times ``depth_scale``,
    0 invalid.

    Raises:
        PredictError: an unreadable file, or values implausible for their unit (one line).
    """
    try:
        if path.suffix.lower() == ".png":
            raw = read_image(path, cv2.IMREAD_UNCHANGED, what="depth")
            if raw.ndim != 2 or raw.dtype != np.uint16:
                raise PredictError(f"depth PNG {path} must be single-channel 16-bit, got {raw.dtype} {raw.shape}")
        else:
            _, dtype, _ = npy_header(path)
            if not np.issubdtype(dtype, np.integer):
                d = read_depth(path)
                valid = d[np.isfinite(d)]
                median = float(np.median(valid)) if valid.size else 0.0
                if median > MAX_MEDIAN_DEPTH_M:
                    raise PredictError(
                        f"depth {path} holds {dtype} values with median {median:.4g}, implausible for metres "
                        f"(a float .npy depth is metres): save sensor units (millimetres) as an integer .npy "
                        f"or 16-bit PNG, which --depth-scale (now {depth_scale:g} m per unit) converts")
                return d
            raw = read_npy(path)
            if raw.ndim != 2:
                raise PredictError(f"depth {path} must be an (H, W) map, got shape {raw.shape}")
    except DatasetError as e:
        raise PredictError(str(e)) from None
    d = raw.astype(np.float32) * np.float32(depth_scale)
    d[raw <= 0] = np.nan
    return d
