"""GFIE's window retrieval of the 3D gaze target from a 2D heatmap, a depth map and a gaze direction.

The evaluation protocol of GFIE (Hu et al., CVPR 2023), used by the paper to report 3D
distance and angle error: the 2D argmax of the predicted heatmap is scaled to full
resolution, a window of ``0.1 W x 0.1 H`` pixels is taken around it (shifted to stay inside
the image), every window pixel is unprojected from the full-resolution depth map, and the
pixel whose direction from the (ground-truth) eye best agrees with the predicted gaze is
the 3D target. The direction there is the predicted gaze direction that the angle error
is measured on. Pure numpy, one sample per call (:func:`retrieve_targets` loops a batch).

The heatmap decoding it starts from (GFIE's argmax, :func:`argmax_cell`, :func:`argmax_2d`)
lives here too; :mod:`gtd.metrics` builds on this module, never the other way round.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def check_heatmap(heatmap: np.ndarray) -> np.ndarray:
    """``heatmap`` as an array, checked to be a non-empty, finite, real (h, w) map (ValueError if not)."""
    hm = np.asarray(heatmap)
    if hm.ndim != 2 or hm.size == 0:
        raise ValueError(f"heatmap must be a non-empty (h, w) array, got shape {hm.shape}")
    if not np.issubdtype(hm.dtype, np.floating) and not np.issubdtype(hm.dtype, np.integer):
        raise ValueError(f"heatmap must be a real-valued array, got dtype {hm.dtype}")
    if not np.all(np.isfinite(hm)):
        raise ValueError("heatmap contains NaN or inf values; the GFIE metrics are undefined for them")
    return hm


def argmax_cell(heatmap: np.ndarray) -> tuple[int, int]:
    """``(row, col)`` of the first maximum of an (h, w) heatmap in row-major order (GFIE's argmax)."""
    hm = check_heatmap(heatmap)
    row, col = np.unravel_index(int(np.argmax(hm)), hm.shape)
    return int(row), int(col)


def argmax_2d(heatmap: np.ndarray) -> np.ndarray:
    """GFIE's 2D prediction: the first row-major maximum of the heatmap, normalised.

    heatmap: (h, w) float. Returns (2,) float64 ``(col / w, row / h)`` in [0, 1), no half-cell
    offset (as GFIE).
    """
    row, col = argmax_cell(heatmap)
    h, w = np.shape(heatmap)
    return np.array([col / w, row / h], dtype=np.float64)


def _window_bounds(center: float, size: int, window: float) -> tuple[int, int]:
    """Half-open integer range ``[lo, hi)`` of the window along one axis (see retrieve_target)."""
    half = 0.5 * window * size
    lo, hi = center - half, center + half
    if lo < 0.0:
        lo, hi = 0.0, window * size
    elif hi > size:
        lo, hi = size - window * size, float(size)
    i0 = min(max(int(lo), 0), size - 1)
    i1 = min(max(int(hi), i0 + 1), size)
    return i0, i1


def retrieve_target(
    heatmap: np.ndarray,
    depth: np.ndarray,
    intrinsics: np.ndarray,
    eye_xyz: np.ndarray,
    gaze_pred: np.ndarray,
    window: float = 0.1,
) -> dict[str, np.ndarray]:
    """Retrieve the 3D gaze target and direction with GFIE's window strategy.

    Exact arithmetic (float64 throughout):

    1. ``(col, row)`` = first maximum of ``heatmap`` in row-major order; with ``(h, w)`` its
       shape and ``(H, W) = depth.shape``, ``u = col * W / w`` and ``v = row * H / h``.
    2. Along x: ``lo = u - window * W / 2``, ``hi = u + window * W / 2``; if ``lo < 0`` the
       window becomes ``[0, window * W]``, else if ``hi > W`` it becomes ``[W - window * W, W]``;
       the corners are truncated, ``x0 = int(lo)``, ``x1 = int(hi)``, and the window holds the
       columns ``x0 .. x1 - 1`` (a numpy slice ``[x0:x1]``, at least one column). The same
       along y with ``v`` and ``H``. At 1920 x 1080 and ``window = 0.1`` that is 192 x 108
       pixels.
    3. Every window pixel ``[r, c]`` is unprojected at its integer pixel coordinates,
       ``P = ((c - cx) Z / fx, (r - cy) Z / fy, Z)``; invalid depth (NaN, inf or <= 0) counts as
       0, as GFIE sets NaN to 0, so such a pixel gives ``P = 0``.
    4. ``T = normalize(P - eye)``, and ``T = 0`` where the depth is invalid (or ``P = eye``).
    5. The pixel with the largest ``T . normalize(gaze_pred)`` (first in row-major order on
       ties) is the target. As in GFIE, an invalid pixel (score 0) wins when every valid
       pixel of the window scores below 0; ``valid`` then reports False.

    Args:
        heatmap: (h, w) float, predicted 2D heatmap (e.g. 64 x 64).
        depth: (H, W) float, full-resolution depth in metres, NaN or 0 = invalid.
        intrinsics: (4,) ``[fx, fy, cx, cy]`` in pixels of the depth map.
        eye_xyz: (3,) eye position, metres, camera frame (the ground truth, in GFIE's protocol).
        gaze_pred: (3,) predicted gaze direction, any non-zero length.
        window: side of the window as a fraction of the image size, in (0, 1].

    Returns:
        ``point``: (3,) float64 retrieved target, metres; ``direction``: (3,) float64 unit
        vector ``T`` at that pixel (zero if ``valid`` is False); ``uv``: (2,) float64 pixel
        ``(c, r)`` of that pixel; ``argmax_uv_norm``: (2,) float64 ``(col / w, row / h)``;
        ``window``: (4,) int64 ``[x0, y0, x1, y1]`` (half-open); ``valid``: () bool, whether the
        retrieved pixel had valid depth.
    """
    hm = np.asarray(heatmap)
    d = np.asarray(depth, dtype=np.float64)
    k = np.asarray(intrinsics, dtype=np.float64).reshape(-1)
    eye = np.asarray(eye_xyz, dtype=np.float64).reshape(-1)
    g = np.asarray(gaze_pred, dtype=np.float64).reshape(-1)
    if d.ndim != 2 or d.size == 0:
        raise ValueError(f"depth must be a non-empty (H, W) map, got shape {d.shape}")
    if k.size != 4 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[1] <= 0:
        raise ValueError(
            f"intrinsics must be 4 finite numbers [fx, fy, cx, cy], fx, fy > 0, got {k.tolist()}"
        )
    if eye.size != 3 or not np.all(np.isfinite(eye)):
        raise ValueError(f"eye_xyz must be 3 finite numbers (metres), got {eye.tolist()}")
    g_norm = np.linalg.norm(g) if g.size == 3 else np.nan
    if not (np.isfinite(g_norm) and g_norm > 0):
        raise ValueError(f"gaze_pred must be a finite non-zero 3-vector, got {g.tolist()}")
    if not 0.0 < window <= 1.0:
        raise ValueError(f"window must be a fraction of the image size in (0, 1], got {window}")
    g = g / g_norm
    big_h, big_w = d.shape
    row, col = argmax_cell(hm)  # validates the heatmap
    h, w = hm.shape
    u, v = col * big_w / w, row * big_h / h
    x0, x1 = _window_bounds(u, big_w, window)
    y0, y1 = _window_bounds(v, big_h, window)

    z = d[y0:y1, x0:x1]  # (wh, ww)
    ok = np.isfinite(z) & (z > 0)
    z = np.where(ok, z, 0.0)
    cols = np.arange(x0, x1, dtype=np.float64)[None, :]
    rows = np.arange(y0, y1, dtype=np.float64)[:, None]
    fx, fy, cx, cy = k
    pts = np.stack(np.broadcast_arrays((cols - cx) / fx * z, (rows - cy) / fy * z, z), axis=-1)  # (wh, ww, 3)
    diff = pts - eye
    norm = np.linalg.norm(diff, axis=-1, keepdims=True)
    t = np.divide(diff, norm, out=np.zeros_like(diff), where=(norm > 0) & ok[..., None])
    score = t @ g  # (wh, ww)
    r, c = np.unravel_index(int(np.argmax(score)), score.shape)
    return {
        "point": pts[r, c].copy(),
        "direction": t[r, c].copy(),
        "uv": np.array([x0 + c, y0 + r], dtype=np.float64),
        "argmax_uv_norm": np.array([col / w, row / h], dtype=np.float64),
        "window": np.array([x0, y0, x1, y1], dtype=np.int64),
        "valid": np.array(bool(ok[r, c])),
    }


_EMPTY = {
    "point": ((3,), np.float64), "direction": ((3,), np.float64), "uv": ((2,), np.float64),
    "argmax_uv_norm": ((2,), np.float64), "window": ((4,), np.int64), "valid": ((), np.bool_),
}


def retrieve_targets(
    heatmaps: np.ndarray,
    depths: np.ndarray | Sequence[np.ndarray],
    intrinsics: np.ndarray,
    eye_xyz: np.ndarray,
    gaze_pred: np.ndarray,
    window: float = 0.1,
) -> dict[str, np.ndarray]:
    """:func:`retrieve_target` over a batch; the results stacked along a first axis of size B.

    Args:
        heatmaps: (B, h, w) predicted heatmaps.
        depths: (B, H, W) array, or a sequence of B (H_i, W_i) maps (sizes may differ), metres.
        intrinsics: (4,) shared by the batch, or (B, 4), ``[fx, fy, cx, cy]``.
        eye_xyz: (B, 3) metres. gaze_pred: (B, 3).
        window: see :func:`retrieve_target`.

    Returns:
        The keys of :func:`retrieve_target`, each with a leading batch axis: ``point`` (B, 3),
        ``direction`` (B, 3), ``uv`` (B, 2), ``argmax_uv_norm`` (B, 2), ``window`` (B, 4),
        ``valid`` (B,).
    """
    hms = np.asarray(heatmaps)
    if hms.ndim != 3:
        raise ValueError(f"heatmaps must have shape (B, h, w), got {hms.shape}")
    b = hms.shape[0]
    eyes = np.asarray(eye_xyz, dtype=np.float64)
    gazes = np.asarray(gaze_pred, dtype=np.float64)
    k = np.asarray(intrinsics, dtype=np.float64)
    k = np.broadcast_to(k, (b, 4)) if k.shape == (4,) else k
    if len(depths) != b or eyes.shape != (b, 3) or gazes.shape != (b, 3) or k.shape != (b, 4):
        raise ValueError(
            f"batch mismatch: heatmaps {hms.shape}, {len(depths)} depth maps, eye_xyz {eyes.shape}, "
            f"gaze_pred {gazes.shape}, intrinsics {k.shape}; expected B = {b} of each"
        )
    if b == 0:
        return {key: np.zeros((0, *shape), dtype=dt) for key, (shape, dt) in _EMPTY.items()}
    rows = [retrieve_target(hms[i], depths[i], k[i], eyes[i], gazes[i], window) for i in range(b)]
    return {key: np.stack([row[key] for row in rows]) for key in rows[0]}
