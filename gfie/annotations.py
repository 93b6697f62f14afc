"""The annotation files (``{split}_annotation.txt``): read by column name, written deterministically,
and rebuilt from a frame's extras JSON."""

from __future__ import annotations

import csv
import logging
import os
import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from gfie.errors import DatasetError
from gfie.layout import ANNOTATION_COLUMNS, GFIE_COLUMNS, INTEGER_COLUMNS

log = logging.getLogger(__name__)


def _is_number(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True


def read_annotations(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a GFIE ``*_annotation.txt`` by column name.

    Comma-separated with a header row (a UTF-8 byte-order mark is allowed); any extra
    columns and any column order are allowed; a header without rows is an empty split. A
    file without a header row is accepted only with exactly GFIE's 16 columns, in GFIE's
    order. An unnamed column (a pandas index) is kept as ``column{j}``.

    Returns:
        ``{column: (N,) array}``: float64 for numbers, int64 for :data:`INTEGER_COLUMNS`,
        str for non-numeric extra columns.

    Raises:
        DatasetError: a missing, unreadable or empty file, ragged rows, missing GFIE columns
            (named), non-numeric or non-finite values in GFIE's columns, non-integers in the
            integer columns.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"annotation file {path} does not exist")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            lines = [row for row in csv.reader(f) if row and any(c.strip() for c in row)]
    except (OSError, UnicodeDecodeError, csv.Error) as e:
        raise DatasetError(f"cannot read annotation file {path}: {e}") from None
    if not lines:
        raise DatasetError(f"annotation file {path} is empty (expected a header row with GFIE's columns)")
    header = [c.strip() for c in lines[0]]
    if all(_is_number(c) for c in header):
        if len(header) != len(GFIE_COLUMNS):
            raise DatasetError(f"{path} has no header row and {len(header)} columns; a header naming the "
                               f"columns is required (GFIE's are: {', '.join(GFIE_COLUMNS)})")
        log.warning("%s has no header row: assuming GFIE's 16 columns in GFIE's order", path)
        header, body = list(GFIE_COLUMNS), lines
    else:
        body = lines[1:]
    missing = [c for c in GFIE_COLUMNS if c not in header]
    if missing:
        raise DatasetError(f"{path} lacks the GFIE column(s) {', '.join(missing)} "
                           f"(found: {', '.join(header)})")
    for k, row in enumerate(body):
        if len(row) != len(header):
            raise DatasetError(f"{path} line {k + 2}: {len(row)} fields, the header has {len(header)}")
    table = np.array(body, dtype=str).reshape(len(body), len(header))  # (N, C); N = 0: header only
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        name = name or f"column{j}"
        col = np.char.strip(table[:, j])
        try:
            values = col.astype(np.float64)
        except ValueError:
            if name in GFIE_COLUMNS or name in INTEGER_COLUMNS:
                bad = next(k for k, c in enumerate(col) if not _is_number(c))
                raise DatasetError(f"{path} line {bad + 2}: column {name} holds {col[bad]!r}, "
                                   f"not a number") from None
            out[name] = col
            continue
        if name in GFIE_COLUMNS and not np.all(np.isfinite(values)):
            bad = int(np.flatnonzero(~np.isfinite(values))[0])
            raise DatasetError(f"{path} line {bad + 2}: column {name} is not finite ({col[bad]!r})")
        if name in INTEGER_COLUMNS:
            if not np.all(np.isfinite(values)) or np.any(values != np.round(values)):
                raise DatasetError(f"{path}: column {name} must hold integers")
            values = values.astype(np.int64)
        out[name] = values
    return out


def annotation_rows(table: dict[str, np.ndarray]) -> list[dict[str, Any]]:
    """A table of :func:`read_annotations` as one dict per row (column -> Python scalar)."""
    names = list(table)
    cols = [table[n].tolist() for n in names]
    return [dict(zip(names, vals, strict=True)) for vals in zip(*cols, strict=True)]


def read_annotation(path: Path) -> tuple[list[str], list[dict[str, Any]]]:
    """Read any GFIE-style annotation file by column name (:func:`read_annotations`).

    Returns (columns, rows); each row maps column -> number. Unnamed columns (a pandas index)
    are dropped. Raises :class:`gfie.errors.DatasetError` (a ValueError) when the header
    lacks a GFIE column or a value is not a finite number.
    """
    table = read_annotations(path)
    keep = [c for c in table if not re.fullmatch(r"column\d+", c)]
    return keep, annotation_rows({c: table[c] for c in keep})


def rows_from_extras(extras: dict[str, Any]) -> list[dict[str, Any]]:
    """The annotation rows of one frame (one per person), rebuilt from its extras JSON.

    Keys are :data:`ANNOTATION_COLUMNS`; pixel values in px, 3D values in metres (camera frame).
    """
    rows = []
    for p in extras["persons"]:
        x0, y0, x1, y1 = p["head_box"]
        rows.append({
            "scene_id": int(extras["scene_id"]), "frame_id": int(extras["frame_id"]),
            "h_x_min": x0, "h_y_min": y0, "h_x_max": x1, "h_y_max": y1,
            "eye_u": p["eye_uv"][0], "eye_v": p["eye_uv"][1],
            "eye_X": p["eye_xyz"][0], "eye_Y": p["eye_xyz"][1], "eye_Z": p["eye_xyz"][2],
            "gaze_u": p["target_uv"][0], "gaze_v": p["target_uv"][1],
            "gaze_X": p["target_xyz"][0], "gaze_Y": p["target_xyz"][1], "gaze_Z": p["target_xyz"][2],
            "person_index": int(p["person_index"]), "person_id": int(p["person_id"]),
            "frame_index": int(extras["frame_index"]),
        })
    return rows


def format_value(value: Any) -> str:
    """Deterministic text of one annotation value: integers as integers, floats as the
    shortest text that reads back to the same float64 (``repr``)."""
    if isinstance(value, (bool, np.bool_)):
        return str(int(value))
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        f = float(value)
        if f.is_integer() and abs(f) < 2**53:
            return str(int(f))
        return repr(f)
    raise TypeError(f"annotation values must be numbers, got {type(value).__name__} {value!r}")


def annotation_text(rows: Sequence[dict[str, Any]], columns: Sequence[str] = ANNOTATION_COLUMNS) -> str:
    """CSV text (header + one line per row, ``\\n`` line ends) of annotation rows."""
    lines = [",".join(columns)]
    for r in rows:
        lines.append(",".join(format_value(r[c]) for c in columns))
    return "\n".join(lines) + "\n"
