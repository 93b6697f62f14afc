"""A dataset's aggregate files: ``manifest.json`` (docs/format.md), ``CameraKinect.npy`` and the
annotation files, rebuilt from the per-frame files so that they always describe the whole folder.
Nothing written depends on time, the machine or the order frames were made in."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np

from gfie.annotations import annotation_text, rows_from_extras
from gfie.atomic import atomic_write, npy_bytes
from gfie.errors import DatasetError, OutputError
from gfie.extras import encode_json, read_extras
from gfie.layout import (
    CAMERA_FILE,
    FORMAT_VERSION,
    MANIFEST_FILE,
    PREVIEW_FILE,
    SPLITS,
    annotation_file,
    scan_frames,
)

log = logging.getLogger(__name__)


def write_aggregates(out: Path, identity: dict[str, Any], intrinsics: np.ndarray,
                     versions: dict[str, str]) -> dict[str, dict[str, int]]:
    """Rebuild the annotation files, CameraKinect.npy and manifest.json from the per-frame files
    (durably: each file is flushed to disk before its rename).

    identity: :meth:`GeneratorConfig.identity`; intrinsics: (4,) [fx, fy, cx, cy] px;
    versions: package versions. Returns the counts ``{split: {"frames": int, "rows": int}}``.
    A frame whose extras JSON cannot be read (only a frame outside the run's ``--n``, which
    the run did not verify, can be one) is left out of the files and counts, with a warning.
    """
    out = Path(out)
    rows_by_split: dict[str, list[dict[str, Any]]] = {s: [] for s in SPLITS}
    frames_by_split = {s: 0 for s in SPLITS}
    unreadable = []
    for rec in scan_frames(out):
        try:
            rows = rows_from_extras(read_extras(rec.extras))
        except (DatasetError, KeyError, TypeError, ValueError) as e:
            unreadable.append(f"{rec.extras}: {e}")
            continue
        rows.sort(key=lambda r: r["person_index"])
        rows_by_split[rec.split].extend(rows)
        frames_by_split[rec.split] += 1
    if unreadable:
        log.warning("left %d frame(s) with a broken extras JSON out of the annotation files (they lie "
                    "beyond this run's --n; a run with a larger --n makes them again), e.g. %s",
                    len(unreadable), unreadable[0])
    for split in SPLITS:
        atomic_write(out / annotation_file(split), annotation_text(rows_by_split[split]).encode("utf-8"),
                     durable=True)
    write_camera(out, intrinsics)
    counts = {s: {"frames": frames_by_split[s], "rows": len(rows_by_split[s])} for s in SPLITS}
    write_manifest(out, identity, intrinsics, versions, counts)
    return counts


def write_camera(out: Path, intrinsics: np.ndarray) -> None:
    """CameraKinect.npy: float64 (4,) [fx, fy, cx, cy] in pixels (durable write)."""
    k = np.asarray(intrinsics, dtype=np.float64).reshape(-1)
    if k.shape != (4,):
        raise ValueError(f"intrinsics must be 4 numbers [fx, fy, cx, cy], got shape {k.shape}")
    atomic_write(Path(out) / CAMERA_FILE, npy_bytes(k), durable=True)


def manifest_dict(identity: dict[str, Any], intrinsics: np.ndarray, versions: dict[str, str],
                  counts: dict[str, dict[str, int]] | None) -> dict[str, Any]:
    """The content of manifest.json (docs/format.md). counts None = not finalised yet."""
    return {
        "generator": "synthgaze",
        "format_version": FORMAT_VERSION,
        "config": identity,
        "intrinsics": [float(x) for x in np.asarray(intrinsics, dtype=np.float64).reshape(-1)],
        "versions": dict(sorted(versions.items())),
        "counts": counts,
        "files": {
            "annotations": [annotation_file(s) for s in SPLITS],
            "camera": CAMERA_FILE,
            "preview": PREVIEW_FILE,
        },
    }


def write_manifest(out: Path, identity: dict[str, Any], intrinsics: np.ndarray, versions: dict[str, str],
                   counts: dict[str, dict[str, int]] | None) -> None:
    """manifest.json (:func:`manifest_dict`), durable: a power loss cannot leave it empty."""
    atomic_write(Path(out) / MANIFEST_FILE, encode_json(manifest_dict(identity, intrinsics, versions, counts),
                                                         indent=2), durable=True)


def read_manifest(out: Path) -> dict[str, Any] | None:
    """manifest.json of ``out`` as a dict, None if there is none. Raises OutputError if unreadable."""
    p = Path(out) / MANIFEST_FILE
    if not p.exists():
        return None
    try:
        with open(p, encoding="utf-8") as f:
            m = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise OutputError(f"{p} is not a readable synthgaze manifest ({e}); pass --overwrite to replace "
                          "the dataset") from None
    if not isinstance(m, dict) or m.get("generator") != "synthgaze" or "config" not in m:
        raise OutputError(f"{p} is not a synthgaze manifest; choose another --out")
    return m
