"""Depth maps: GFIE's ``.npy`` float metres and synthgaze's png16 (uint16 millimetres), read and converted."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from gfie.errors import DatasetError
from gfie.readers import MAX_IMAGE_PIXELS, npy_header, read_image, read_npy

PNG16_SCALE = 1000.0  # png16 depth: value = round(metres * 1000), 0 = invalid


def depth_to_png16(depth: np.ndarray) -> np.ndarray:
    """depth: (H, W) float metres, NaN/<=0 invalid -> (H, W) uint16 millimetres, 0 invalid.

    Values are rounded to the nearest millimetre; depth beyond 65.535 m is invalid (0).
    """
    mm = np.array(depth, dtype=np.float64)  # a copy, worked on in place
    if mm.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {mm.shape}")
    mm *= PNG16_SCALE
    np.rint(mm, out=mm)
    with np.errstate(invalid="ignore"):
        mm[~((mm > 0) & (mm <= np.iinfo(np.uint16).max))] = 0  # NaN compares False: invalid too
    return mm.astype(np.uint16)


def png16_to_depth(mm: np.ndarray) -> np.ndarray:
    """(H, W) uint16 millimetres, 0 invalid -> (H, W) float32 metres, NaN invalid."""
    mm = np.asarray(mm)
    if mm.ndim != 2 or mm.dtype != np.uint16:
        raise ValueError(f"png16 depth must be (H, W) uint16, got {mm.shape} {mm.dtype}")
    d = mm.astype(np.float32) / np.float32(PNG16_SCALE)
    d[mm == 0] = np.nan
    return d


def read_depth(path: str | os.PathLike, mmap: bool = False) -> np.ndarray:
    """Read one depth map: ``.npy`` float metres (GFIE) or png16 ``.png`` (uint16 millimetres).

    Returns:
        (H, W) metres with invalid pixels (NaN, inf, values <= 0; 0 in png16) as NaN, float32.
        With ``mmap=True`` and a ``.npy`` file: a read-only memory map in the file's dtype whose
        invalid values are left as they are (every consumer treats them as invalid), so that
        only the pixels used are read.

    Raises:
        DatasetError: a missing, empty, truncated or otherwise unreadable file, or not (H, W).
    """
    path = Path(path)
    if path.suffix == ".npy":
        try:
            shape, _, _ = npy_header(path)
            if len(shape) == 2 and shape[0] * shape[1] > MAX_IMAGE_PIXELS:
                raise DatasetError(f"{path} is {shape[1]}x{shape[0]}, more than {MAX_IMAGE_PIXELS} pixels")
            d = read_npy(path, mmap=mmap)
        except DatasetError as e:
            why = str(e).replace(f"cannot read {path}: ", "").replace(f"{path} ", "")
            raise DatasetError(f"cannot read depth {path}: {why}") from None
        if not isinstance(d, np.ndarray) or not np.issubdtype(d.dtype, np.number):
            raise DatasetError(f"depth {path} must hold a numeric (H, W) array")
        if d.ndim == 2 and not mmap:
            d = d.astype(np.float32, copy=True)
            with np.errstate(invalid="ignore"):
                d[~(np.isfinite(d) & (d > 0))] = np.nan
    elif path.suffix == ".png":
        mm = read_image(path, cv2.IMREAD_UNCHANGED, what="depth")
        if mm.ndim != 2 or mm.dtype != np.uint16:
            raise DatasetError(f"depth PNG {path} must be single-channel uint16 millimetres, got "
                               f"{mm.dtype} of shape {mm.shape}")
        d = png16_to_depth(mm)
    else:
        raise DatasetError(f"unknown depth file type {path.suffix!r} ({path}); expected .npy or .png")
    if d.ndim != 2:
        raise DatasetError(f"depth {path} must be an (H, W) map, got shape {d.shape}")
    return d
