"""One frame's files: encoded (JPEG, .npy or png16 depth, mask PNG, sealed extras JSON), written
durably (staged under temporary names, then renamed, the extras JSON last), verified and removed.

The extras JSON is written last and records the size and SHA-256 of the frame's other files,
sealed by a checksum of its own (:func:`gfie.integrity.seal_json`): a frame is complete iff
:func:`verify_frame` finds its extras sealed and every file as recorded.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from gfie.atomic import TMP_SUFFIX, fsync_dir, npy_bytes, open_temporary, temporary_path
from gfie.depth import depth_to_png16
from gfie.errors import DatasetError
from gfie.extras import encode_json
from gfie.integrity import SEAL_KEY, digest, record_problem, seal_json, seal_problem
from gfie.layout import DATA_KINDS, FILES_KEY, FRAME_DIRS, FramePaths, frame_paths
from gfie.readers import parse_json

JPEG_QUALITY = 95


def encode_rgb(rgb: np.ndarray) -> bytes:
    """rgb: (H, W, 3) uint8 RGB -> JPEG bytes (quality 95, deterministic)."""
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    bgr = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR)  # ten times a [..., ::-1] copy's speed
    ok, buf = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise RuntimeError("OpenCV failed to encode a JPEG")
    return buf.tobytes()


def encode_depth(depth: np.ndarray, depth_format: str) -> bytes:
    """depth: (H, W) float32 metres, NaN invalid -> .npy bytes (float32) or 16-bit PNG bytes (mm)."""
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    if depth_format == "npy":
        return npy_bytes(np.ascontiguousarray(depth, dtype=np.float32))
    if depth_format == "png16":
        return _encode_png(depth_to_png16(depth))
    raise ValueError(f"depth_format must be 'npy' or 'png16', got {depth_format!r}")


def encode_mask(mask: np.ndarray) -> bytes:
    """mask: (H, W) uint8, 0 = no person, p + 1 = person p -> PNG bytes."""
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.dtype != np.uint8:
        raise ValueError(f"mask must be (H, W) uint8, got {mask.shape} {mask.dtype}")
    return _encode_png(mask, level=1, unfiltered=True)


def _encode_png(image: np.ndarray, level: int = 3, unfiltered: bool = False) -> bytes:
    # zlib's run-length strategy: on sensor-noisy depth as small as the default strategy and
    # about twice as fast; on masks (long runs of one value) half the size. unfiltered: no
    # PNG row filter (for masks: a few % larger, four times faster than choosing one per row).
    params = [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_RLE]
    if unfiltered:
        params += [cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_NONE]
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image), params)
    if not ok:
        raise RuntimeError("OpenCV failed to encode a PNG")
    return buf.tobytes()


@dataclass(frozen=True)
class EncodedFrame:
    """One frame, encoded. split/scene_id/frame_id: its place; rgb, depth, mask, extras: file bytes;
    depth_format: "npy" or "png16"; n_rows: persons (annotation rows) in the frame."""

    split: str
    scene_id: int
    frame_id: int
    depth_format: str
    rgb: bytes
    depth: bytes
    mask: bytes
    extras: bytes
    n_rows: int


def encode_frame(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, extras: dict[str, Any],
                 depth_format: str) -> EncodedFrame:
    """Encode one frame's files.

    rgb: (H, W, 3) uint8; depth: (H, W) float32 metres, NaN invalid (the sensed depth);
    mask: (H, W) uint8; extras: the per-frame JSON dict (docs/format.md), with at least
    ``split``, ``scene_id``, ``frame_id`` and ``persons``. The extras JSON written gets two
    last members: ``"files"``, the size and SHA-256 of the rgb, depth and mask bytes, and
    the seal ``"extras_sha256"`` (:func:`gfie.readers.seal_json`).
    """
    h, w = np.shape(depth)[:2]
    if np.shape(rgb)[:2] != (h, w) or np.shape(mask) != (h, w):
        raise ValueError(f"rgb {np.shape(rgb)}, depth {np.shape(depth)} and mask {np.shape(mask)} "
                         "must have the same height and width")
    for key in ("split", "scene_id", "frame_id", "persons"):
        if key not in extras:
            raise ValueError(f"frame extras lack the key {key!r}")
    for key in (FILES_KEY, SEAL_KEY):
        if key in extras:
            raise ValueError(f"frame extras must not hold {key!r}: the writer adds it")
    data = {"rgb": encode_rgb(rgb), "depth": encode_depth(depth, depth_format), "mask": encode_mask(mask)}
    record = {kind: digest(data[kind]) for kind in DATA_KINDS}
    return EncodedFrame(
        split=str(extras["split"]), scene_id=int(extras["scene_id"]), frame_id=int(extras["frame_id"]),
        depth_format=depth_format, rgb=data["rgb"], depth=data["depth"], mask=data["mask"],
        extras=seal_json(encode_json({**extras, FILES_KEY: record})), n_rows=len(extras["persons"]),
    )


@dataclass(frozen=True)
class StagedFrame:
    """A frame whose files are written under temporary names beside their destinations
    (:func:`gfie.readers.temporary_path`) but not yet in place. paths: the destinations;
    temporaries: the temporary files, in :meth:`FramePaths.all_files` order."""

    paths: FramePaths
    temporaries: tuple[Path, Path, Path, Path]


def stage_frame(out: Path, frame: EncodedFrame) -> StagedFrame:
    """Write one encoded frame's files under ``out`` as temporaries (no flush, no rename).

    The first half of :func:`write_frame` (the second, :func:`commit_frame`, flushes and
    renames). On an error no temporary is left behind.
    """
    paths = frame_paths(out, frame.split, frame.scene_id, frame.frame_id, frame.depth_format)
    written: list[Path] = []
    try:
        contents = (frame.rgb, frame.depth, frame.mask, frame.extras)
        for dst, data in zip(paths.all_files(), contents, strict=True):
            dst.parent.mkdir(parents=True, exist_ok=True)
            tmp = temporary_path(dst)
            written.append(tmp)
            with open_temporary(tmp) as f:
                f.write(data)
    except BaseException:
        for tmp in written:
            tmp.unlink(missing_ok=True)
        raise
    return StagedFrame(paths, tuple(written))


def commit_frame(staged: StagedFrame, durable: bool = True) -> FramePaths:
    """Rename a staged frame's files into place: rgb, depth and mask first, the extras JSON last.

    durable: flush each file to disk (``fsync``) before its rename and its folder after it,
    so that a power loss cannot leave a renamed file empty, and once the extras JSON is in
    place every file it records is on disk too. On an error the temporaries not yet renamed
    are removed (the frame stays incomplete: its extras JSON is missing).
    """
    pairs = list(zip(staged.temporaries, staged.paths.all_files(), strict=True))
    try:
        for k, (tmp, dst) in enumerate(pairs):
            if durable:
                fd = os.open(tmp, os.O_RDONLY)  # fsync flushes the file, whichever descriptor asks
                try:
                    os.fsync(fd)
                finally:
                    os.close(fd)
            os.replace(tmp, dst)
            if durable:
                fsync_dir(dst.parent)
    except BaseException:
        for tmp, _ in pairs[k:]:
            tmp.unlink(missing_ok=True)
        raise
    return staged.paths


def write_frame(out: Path, frame: EncodedFrame, durable: bool = True) -> FramePaths:
    """Write one encoded frame under ``out`` (:func:`stage_frame`, then :func:`commit_frame`)."""
    return commit_frame(stage_frame(out, frame), durable)


def extras_record(data: bytes) -> tuple[dict[str, Any] | None, str | None]:
    """(the parsed extras, None) of sealed extras JSON bytes, or (None, why they are broken)."""
    problem = seal_problem(data)
    if problem:
        return None, problem
    extras, why = json_problem(data)
    if why:
        return None, why
    files = extras.get(FILES_KEY) if isinstance(extras, dict) else None
    if not isinstance(files, dict) or any(k not in files for k in DATA_KINDS):
        return None, f"no {FILES_KEY!r} record of the frame's {', '.join(DATA_KINDS)} files"
    return extras, None


def verify_frame(paths: FramePaths) -> list[tuple[Path, str]]:
    """Why a frame on disk is not complete and intact: ``[(file, problem), ...]``, [] if it is.

    The extras JSON must be present and sealed, and each file it records must have the
    recorded size and SHA-256 (sizes are compared first; nothing is decoded). Reads each
    file once.
    """
    try:
        data = paths.extras.read_bytes()
    except FileNotFoundError:
        return [(paths.extras, "missing")]
    except OSError as e:
        return [(paths.extras, f"cannot read it: {e}")]
    extras, why = extras_record(data)
    if extras is None:
        return [(paths.extras, why)]
    problems = []
    for kind, path in zip(DATA_KINDS, paths.data_files(), strict=True):
        why = record_problem(path, extras[FILES_KEY][kind])
        if why:
            problems.append((path, why))
    return problems


def frame_complete(paths: FramePaths) -> bool:
    """True iff :func:`verify_frame` finds the frame complete and intact."""
    return not verify_frame(paths)


def remove_frame(paths: FramePaths) -> None:
    """Delete a frame's files (extras first, so a kill never leaves a 'complete' partial frame)."""
    paths.extras.unlink(missing_ok=True)
    for p in paths.data_files():
        p.unlink(missing_ok=True)


def remove_stale_temporaries(out: Path) -> int:
    """Delete temporary files left by a killed run; returns how many were removed."""
    out = Path(out)
    n = 0
    roots = [out / d for d in FRAME_DIRS if (out / d).is_dir()]
    candidates = [p for r in roots for p in r.rglob(f".*{TMP_SUFFIX}")]
    candidates += list(out.glob(f".*{TMP_SUFFIX}"))
    for p in candidates:
        if p.is_file() and re.fullmatch(rf"\..+\.\d+{re.escape(TMP_SUFFIX)}", p.name):
            p.unlink()
            n += 1
    return n


def json_problem(data: bytes) -> tuple[Any, str | None]:
    """(parsed JSON, None) or (None, why not), by the bounded reader :func:`gfie.readers.parse_json`."""
    try:
        return parse_json(data, "_"), None
    except DatasetError as e:
        return None, str(e).removeprefix("_: ")
