"""The per-frame extras JSON (docs/format.md): deterministic JSON text, reading, its number and
key-point fields, and writing one back."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from pathlib import Path, PurePath
from typing import Any

import numpy as np

from gfie.atomic import atomic_write
from gfie.errors import DatasetError
from gfie.integrity import SEAL_KEY, seal_json
from gfie.readers import read_json, short

# The extras schema: which per-person key holds which 2D key points ([u, v, conf] x 17, px).
KEYPOINT_KEYS = {"detected": "keypoints_2d_detected", "exact": "keypoints_2d"}


def to_jsonable(value: Any) -> Any:
    """NumPy scalars/arrays, tuples and paths -> plain JSON types; non-finite floats -> None."""
    if type(value) is float:  # the common case first
        return value if math.isfinite(value) else None
    if isinstance(value, Mapping):
        return {str(k): to_jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist())
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if value is None or isinstance(value, str):
        return value
    if isinstance(value, PurePath):
        return value.as_posix()
    raise TypeError(f"cannot write {type(value).__name__} to JSON: {value!r}")


def encode_json(obj: Any, indent: int | None = None) -> bytes:
    """Deterministic UTF-8 JSON (keys in insertion order, shortest round-trip floats); NumPy
    values and non-finite floats are converted by :func:`to_jsonable` (NaN -> null)."""
    seps = (",", ":") if indent is None else (",", ": ")
    try:  # plain data (as labels.make_labels returns) needs no conversion pass
        text = json.dumps(obj, indent=indent, allow_nan=False, separators=seps)
    except (TypeError, ValueError):
        text = json.dumps(to_jsonable(obj), indent=indent, allow_nan=False, separators=seps)
    return (text + "\n").encode("utf-8")


def read_extras(path: str | os.PathLike) -> dict[str, Any]:
    """A per-frame extras JSON -> dict (docs/format.md).

    Raises:
        DatasetError: missing, unreadable or invalid JSON (:func:`read_json`'s limits), or not a
            JSON object.
    """
    path = Path(path)
    data = read_json(path, what="extras file")
    if not isinstance(data, dict):
        raise DatasetError(f"extras {path} must hold a JSON object")
    return data


def extras_numbers(value: Any, n: int, where: str, integer: bool = False) -> np.ndarray:
    """A JSON field that must hold ``n`` finite numbers (e.g. ``intrinsics``, ``image_size``,
    ``pose_box``) -> (n,) float64 (int64 with ``integer``, whose values must be whole).

    Raises:
        DatasetError: another type, count or a non-finite value (``where`` names the file and field).
    """
    ok = (isinstance(value, list) and len(value) == n
          and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value))
    v = np.asarray(value, dtype=np.float64) if ok else None
    if v is None or not np.all(np.isfinite(v)) or (integer and np.any(v != np.round(v))):
        kind = "integers" if integer else "finite numbers"
        raise DatasetError(f"{where} must be a list of {n} {kind}, got {short(json.dumps(value), 80)}")
    return v.astype(np.int64) if integer else v


def person_keypoints(extras: dict[str, Any], person_index: int, key: str, where: str = "extras") -> np.ndarray:
    """The 2D key points ``extras["persons"][person_index][key]`` -> (17, 3) float64 ``[u, v, conf]``.

    ``u, v`` in pixels of the full-resolution frame, COCO-17 order; JSON ``null`` -> NaN.

    Raises:
        DatasetError: no such person or key, or not 17 triples of numbers (``where`` names the file).
    """
    persons = extras.get("persons")
    k = int(person_index)
    if not isinstance(persons, list) or not 0 <= k < len(persons) or not isinstance(persons[k], dict):
        raise DatasetError(f"{where} has no persons[{k}]")
    if key not in persons[k]:
        raise DatasetError(f"{where} has no {key!r} for person {k}")
    try:
        kp = np.array([[np.nan if v is None else float(v) for v in j] for j in persons[k][key]],
                      dtype=np.float64)
    except (TypeError, ValueError):
        raise DatasetError(f"{where}: {key} of person {k} must be 17 [u, v, conf]") from None
    if kp.shape != (17, 3):
        raise DatasetError(f"{where}: {key} of person {k} must be 17 [u, v, conf], got shape {kp.shape}")
    return kp


def write_extras(path: str | os.PathLike, extras: dict[str, Any], reseal: bool = False) -> None:
    """Write a per-frame extras dict atomically as the generator does: compact UTF-8 JSON, keys
    in insertion order, a final newline (so an extras file read and written back unchanged
    keeps its bytes). ``extras`` must hold plain JSON data (no NaN: use None).

    A synthgaze extras (format 3 and later) ends with a seal (:data:`SEAL_KEY`) over its own bytes:
    written back changed, it no longer matches, and ``synthgaze check`` reports the file as
    changed (a generator rerun makes that frame again). ``reseal=True`` seals it again over
    the new content (:func:`seal_json`, the seal moved last), so that a deliberate change
    keeps the frame verifiable; its ``files`` record still describes the frame's other files,
    which this does not touch.

    Raises:
        ValueError: a NaN or infinite float. TypeError: a value JSON cannot hold.
    """
    if reseal and SEAL_KEY in extras:
        body = {k: v for k, v in extras.items() if k != SEAL_KEY}
        data = seal_json(json.dumps(body, allow_nan=False, separators=(",", ":")).encode("utf-8"))
    else:
        data = (json.dumps(extras, allow_nan=False, separators=(",", ":")) + "\n").encode("utf-8")
    atomic_write(path, data)
