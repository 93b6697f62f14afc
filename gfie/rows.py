"""Checks of one annotation row (synthgaze's or GFIE's) against its depth map and camera, and the
pixel helpers they share with the generator's own frame checks.

A 3D point projects to pixel ``(floor(u + 0.5), floor(v + 0.5))``. Problems are human-readable
strings; those starting with :data:`WARNING_PREFIX` are warnings (e.g. a sensor hole at the
target, which real Kinect data has too) and do not reject a frame; every other string is a failure.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from gfie.camera import Intrinsics, project
from gfie.layout import GFIE_COLUMNS

WARNING_PREFIX = "warning: "

# The generator's rule for a target's sensed depth (check_row's target_window): some valid
# sensed depth in the 3x3 neighbourhood of the target pixel lies within check_row's tol_m of
# gaze_Z. A target on an object's rim, where the sensor sees the background there (or only
# flying pixels), breaks it and is resampled; a hole (no valid depth in the 3x3) is kept, as
# real Kinect data has them, and recorded (target_depth_sensed null) and warned about.
GENERATED_TARGET_WINDOW = 1


def is_warning(problem: str) -> bool:
    """True for problems that are warnings (prefixed :data:`WARNING_PREFIX`)."""
    return str(problem).startswith(WARNING_PREFIX)


def pixel_of(uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(..., 2) (u, v) -> integer (col, row) of the pixel that sees it (NaN -> a huge index)."""
    uv = np.nan_to_num(np.asarray(uv, dtype=np.float64), nan=-1e9, posinf=-1e9, neginf=-1e9)
    uv = np.clip(uv, -1e9, 1e9)
    return np.floor(uv[..., 0] + 0.5).astype(np.int64), np.floor(uv[..., 1] + 0.5).astype(np.int64)


def inside_image(col: np.ndarray, row: np.ndarray, width: int, height: int) -> np.ndarray:
    return (col >= 0) & (col < width) & (row >= 0) & (row < height)


def neighbourhood(a: np.ndarray, col: int, row: int, r: int) -> np.ndarray:
    """The (<= 2r+1, <= 2r+1) neighbourhood of pixel (col, row), cut at the image border."""
    h, w = a.shape[:2]
    return a[max(row - r, 0):min(row + r + 1, h), max(col - r, 0):min(col + r + 1, w)]


def finite_problems(row: Mapping[str, Any], where: str) -> list[str]:
    missing = [c for c in GFIE_COLUMNS if c not in row]
    if missing:
        return [f"{where}: missing column(s) {', '.join(missing)}"]
    bad = []
    for c in GFIE_COLUMNS:
        try:
            ok = math.isfinite(float(row[c]))
        except (TypeError, ValueError):
            ok = False
        if not ok:
            bad.append(c)
    return [f"{where}: non-finite value(s) in {', '.join(bad)}"] if bad else []


def projection_problems(row: Mapping[str, Any], k: Intrinsics, tol_px: float, where: str) -> list[str]:
    out = []
    for name, u, v, xyz in (("eye", "eye_u", "eye_v", ("eye_X", "eye_Y", "eye_Z")),
                            ("target", "gaze_u", "gaze_v", ("gaze_X", "gaze_Y", "gaze_Z"))):
        p = np.array([float(row[c]) for c in xyz])
        if p[2] <= 0:
            out.append(f"{where}: {name} is behind the camera ({xyz[2]} = {p[2]:.3f} m)")
            continue
        err = float(np.hypot(*(project(p, k) - [float(row[u]), float(row[v])])))
        if err > tol_px:
            out.append(f"{where}: {name} ({', '.join(xyz)}) projects {err:.2f} px from ({u}, {v})")
    return out


def box_problems(row: Mapping[str, Any], width: int, height: int, slack: float, where: str) -> list[str]:
    x0, y0, x1, y1 = (float(row[c]) for c in ("h_x_min", "h_y_min", "h_x_max", "h_y_max"))
    out = []
    if x0 > x1 or y0 > y1:
        out.append(f"{where}: head box min > max ({x0:.1f}, {y0:.1f}, {x1:.1f}, {y1:.1f})")
    if x0 < -slack or y0 < -slack or x1 > width - 1 + slack or y1 > height - 1 + slack:
        out.append(f"{where}: head box ({x0:.1f}, {y0:.1f}, {x1:.1f}, {y1:.1f}) leaves the "
                   f"{width}x{height} image")
    eu, ev = float(row["eye_u"]), float(row["eye_v"])
    if not (x0 - slack <= eu <= x1 + slack and y0 - slack <= ev <= y1 + slack):
        out.append(f"{where}: head box ({x0:.1f}, {y0:.1f}, {x1:.1f}, {y1:.1f}) does not contain the "
                   f"eye ({eu:.1f}, {ev:.1f})")
    return out


def check_row(row: Mapping[str, Any], depth: np.ndarray, intrinsics: Intrinsics, tol_px: float = 3.0,
              tol_m: float = 0.15, tol_eye_m: float = 0.35, window: int = 2,
              target_window: int | None = None) -> list[str]:
    """Consistency checks of one WRITTEN annotation row with its depth map (synthgaze or GFIE).

    row: GFIE columns by name (values are numbers); depth: (H, W) metres, NaN/0 = invalid;
    intrinsics: the dataset's camera at the depth map's size.
    Checks: all 16 values finite; eye_XYZ and gaze_XYZ in front of the camera and
    projecting to eye_uv / gaze_uv within ``tol_px``; head box ordered, inside the image and
    containing the eye (``tol_px`` slack); the target pixel inside the image and some valid
    depth in the ``(2 target_window + 1)^2`` window around it (``target_window`` defaults to
    ``window``) within ``tol_m`` of gaze_Z; some valid depth in the ``(2 window + 1)^2`` window
    around the eye pixel between ``eye_Z - tol_eye_m`` (the back of the head, or hair, when
    facing away) and ``eye_Z + tol_m``.

    A window without any valid depth (a sensor hole) gives a warning, not a failure; so does
    a target whose 3x3 neighbourhood (:data:`GENERATED_TARGET_WINDOW`) is a hole, whatever the
    wider window sees around it (the generator keeps such targets, as real Kinect data has them).
    Defaults are loose enough for real GFIE's 1920x1080 annotations and Kinect noise
    (3 px is 0.16 % of the width; 0.15 m covers a target clicked a few pixels off a
    depth edge); synthgaze's own output is exact to rounding, and the generator demands
    ``target_window = GENERATED_TARGET_WINDOW`` (3x3) of its targets.
    Raises ValueError when depth is not 2D or does not match the intrinsics' size.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth must be (H, W), got shape {depth.shape}")
    h, w = depth.shape
    if (intrinsics.width, intrinsics.height) != (w, h):
        raise ValueError(f"intrinsics are for {intrinsics.width}x{intrinsics.height} but the depth map "
                         f"is {w}x{h}")
    where = f"scene{_int_or(row.get('scene_id'))}/{_int_or(row.get('frame_id'))}"
    bad = finite_problems(row, where)
    if bad:
        return bad
    problems = projection_problems(row, intrinsics, tol_px, where)
    problems += box_problems(row, w, h, tol_px, where)
    d = depth.astype(np.float64, copy=False)
    windows = {"target": window if target_window is None else target_window, "eye": window}
    for name, u, v, z in (("target", "gaze_u", "gaze_v", "gaze_Z"), ("eye", "eye_u", "eye_v", "eye_Z")):
        c, r = (int(x) for x in pixel_of(np.array([float(row[u]), float(row[v])])))
        if not inside_image(c, r, w, h):
            problems.append(f"{where}: {name} pixel ({c}, {r}) is outside the {w}x{h} image")
            continue
        vals = neighbourhood(d, c, r, windows[name])
        vals = vals[np.isfinite(vals) & (vals > 0)]
        if name == "target" and windows[name] > GENERATED_TARGET_WINDOW:
            inner = neighbourhood(d, c, r, GENERATED_TARGET_WINDOW)
            if not np.any(np.isfinite(inner) & (inner > 0)):  # a sensor hole at the target itself:
                vals = inner[:0]  # what the wider window sees is the background around it
        zz = float(row[z])
        if vals.size == 0:
            problems.append(f"{WARNING_PREFIX}{where}: no valid depth near the {name} pixel ({c}, {r})")
            continue
        lo = zz - (tol_m if name == "target" else tol_eye_m)
        hi = zz + tol_m
        if not np.any((vals >= lo) & (vals <= hi)):
            near = float(vals[np.argmin(np.abs(vals - zz))])
            problems.append(f"{where}: depth near the {name} pixel ({c}, {r}) is {near:.3f} m, "
                            f"{name}'s {z} is {zz:.3f} m")
    return problems


def _int_or(value: Any) -> str:
    try:
        return str(int(float(value)))
    except (TypeError, ValueError):
        return "?"
