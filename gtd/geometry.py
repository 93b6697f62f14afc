"""Geometry of the gaze-target pipeline: depth unprojection, field-of-view maps, pose normalisation.

Conventions: OpenCV camera frame (x right, y down, z forward), metres, planar depth
(see :mod:`gfie.camera`). Tensor functions are batch-first and check their input
shapes on entry.

- :func:`unproject_depth` and :func:`fov_maps` reproduce GFIE's field-of-view maps
  (Hu et al., CVPR 2023): a depth map resized to ``h x w`` is unprojected with its pixel
  grid scaled back to full resolution, ``u = x * W / w`` and ``v = y * H / h`` (no half-pixel
  offset), ``T = normalize(P - eye)``, ``V = ReLU(T . g)`` and ``V ** alpha`` (alpha = 3).
- :func:`normalize_pose` is the pose normalisation of the upper-body pose gaze module of
  the paper: key points relative to the neck (midpoint of the shoulders), scaled by the
  neck-hip distance, with documented fall-backs for incomplete skeletons.
"""

from __future__ import annotations

import warnings
from typing import overload

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

# COCO-17 indices used by the pose normalisation.
LEFT_SHOULDER, RIGHT_SHOULDER, LEFT_HIP, RIGHT_HIP = 5, 6, 11, 12
POSE_JOINTS = {"upper": 13, "full": 17}
# The one key-point validity rule, for every source (synthgaze's exact and detector-like key
# points, a real pose estimator's): a joint is valid when its coordinates are finite and its
# confidence is at least this. 0.3 is the usual cut of top-down COCO estimators (RTMPose's and
# MMPose's demos); on synthgaze's detector-like key points it drops the joints whose simulated
# error is beyond about 1.7 times their COCO keypoint sigma, or that are missed; on exact key
# points (confidence = visibility flag 0/1/2) it keeps every joint inside the image.
KEYPOINT_MIN_CONF = 0.3

# Fall-back scales of :func:`normalize_pose`, as multiples that approximate the neck-hip
# distance from average adult proportions (2D, frontal view): the shoulder keypoints are
# about 0.7 neck-hip distances apart, and the box around the hips-up keypoints is about
# 1.5 neck-hip distances on its longer side.
SHOULDER_WIDTH_PER_TORSO = 0.7
EXTENT_PER_TORSO = 1.5
# A neck-hip distance (or shoulder width) shorter than this fraction of the longer side of
# the box around the valid joints is treated as degenerate.
MIN_SCALE_FRACTION = 0.1


def _check_batch(name: str, t: Tensor, shape: tuple[int | None, ...]) -> None:
    """Raise a ValueError unless ``t`` is a tensor of ``shape`` (None = any size)."""
    if not isinstance(t, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    ok = t.ndim == len(shape) and all(s is None or s == d for s, d in zip(shape, t.shape, strict=True))
    if not ok:
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")


def unproject_depth(depth: Tensor, intrinsics: Tensor, full_size: Tensor) -> Tensor:
    """Unproject a (possibly resized) depth map into camera-frame points, GFIE's way.

    The ``h x w`` depth grid covers a full-resolution ``W x H`` image; grid cell ``(y, x)``
    is unprojected at the full-resolution pixel ``u = x * W / w``, ``v = y * H / h`` (no +0.5,
    as GFIE), so at ``h, w = H, W`` pixel ``[r, c]`` is sampled at ``(c, r)``, the convention
    of :func:`gfie.camera.depth_to_points`.

    Args:
        depth: (B, 1, h, w) float, planar depth in metres (0 = invalid; kept as is).
        intrinsics: (B, 4) ``[fx, fy, cx, cy]`` in pixels of the full-resolution image.
        full_size: (B, 2) ``[W, H]`` of the full-resolution image, pixels (int or float).

    Returns:
        (B, 3, h, w) points ``(X, Y, Z)`` in metres, dtype and device of ``depth``; a pixel of
        depth 0 gives the camera origin.
    """
    _check_batch("depth", depth, (None, 1, None, None))
    b, _, h, w = depth.shape
    _check_batch("intrinsics", intrinsics, (b, 4))
    _check_batch("full_size", full_size, (b, 2))
    k = intrinsics.to(dtype=depth.dtype, device=depth.device)
    size = full_size.to(dtype=depth.dtype, device=depth.device)
    fx, fy, cx, cy = (k[:, i].view(b, 1, 1) for i in range(4))
    xs = torch.arange(w, dtype=depth.dtype, device=depth.device).view(1, 1, w)
    ys = torch.arange(h, dtype=depth.dtype, device=depth.device).view(1, h, 1)
    u = xs * (size[:, 0].view(b, 1, 1) / w)  # (B, 1, w)
    v = ys * (size[:, 1].view(b, 1, 1) / h)  # (B, h, 1)
    z = depth[:, 0]  # (B, h, w)
    x = (u - cx) / fx * z
    y = (v - cy) / fy * z
    return torch.stack([x, y, z], dim=1)


def fov_maps(
    depth: Tensor,
    eye: Tensor,
    gaze: Tensor,
    intrinsics: Tensor,
    full_size: Tensor,
    alpha: float = 3.0,
) -> Tensor:
    """GFIE's field-of-view maps of a gaze direction over a depth map.

    ``P`` = :func:`unproject_depth`, ``T = normalize(P - eye)``, ``V = ReLU(T . normalize(g))``;
    returns ``[V, V ** alpha]``. Pixels of invalid depth (0, NaN, negative) get ``V = 0``: they
    have no 3D point. (GFIE does not mask them, so they unproject to the camera origin and
    get the value of the direction from the eye to the camera, which on speckled real depth
    puts spurious peaks along every gaze that points back at the camera.)
    Differentiable with respect to ``gaze`` (and ``eye``, ``depth``), so an end-to-end model
    trains its gaze module through these maps.

    Args:
        depth: (B, 1, h, w) float, metres (see :func:`unproject_depth`).
        eye: (B, 3) eye position, metres, camera frame.
        gaze: (B, 3) gaze direction, any non-zero length (normalised here).
        intrinsics: (B, 4) ``[fx, fy, cx, cy]`` of the full-resolution image.
        full_size: (B, 2) ``[W, H]`` of the full-resolution image.
        alpha: exponent of the sharpened map, >= 1 (GFIE and the paper use 3).

    Returns:
        (B, 2, h, w) ``[V, V ** alpha]``, values in [0, 1], dtype of ``depth``.
    """
    _check_batch("depth", depth, (None, 1, None, None))
    b = depth.shape[0]
    _check_batch("eye", eye, (b, 3))
    _check_batch("gaze", gaze, (b, 3))
    if not alpha >= 1.0:
        raise ValueError(f"alpha must be >= 1 (its gradient at V = 0 is undefined below 1), got {alpha}")
    valid = depth > 0  # (B, 1, h, w); False for NaN too
    depth = torch.where(valid, depth, torch.zeros((), dtype=depth.dtype, device=depth.device))
    points = unproject_depth(depth, intrinsics, full_size)  # (B, 3, h, w)
    e = eye.to(dtype=depth.dtype, device=depth.device).view(b, 3, 1, 1)
    t = F.normalize(points - e, dim=1)  # (B, 3, h, w); zero where P == eye
    g = F.normalize(gaze.to(dtype=depth.dtype, device=depth.device), dim=1).view(b, 3, 1, 1)
    v = torch.relu((t * g).sum(dim=1, keepdim=True)) * valid  # (B, 1, h, w)
    return torch.cat([v, v.pow(alpha)], dim=1)


def cone_heatmap(depth: np.ndarray, intrinsics: np.ndarray, eye: np.ndarray, gaze: np.ndarray,
                 size: int = 64, alpha: float = 3.0) -> np.ndarray:
    """The field-of-view cone used directly as a gaze-target heatmap (a geometric reference).

    ``V ** alpha`` (:func:`fov_maps`) of the full-resolution depth map, area-averaged to
    ``size x size``: every pixel scores how well the direction from the eye to its 3D point
    agrees with the gaze, invalid depth scores 0.

    Args:
        depth: (H, W) float metres, NaN/<= 0 invalid. intrinsics: (4,) ``[fx, fy, cx, cy]``.
        eye: (3,) metres. gaze: (3,) direction (any length > 0).

    Returns:
        (size, size) float32 in [0, 1].
    """
    d = torch.from_numpy(np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0,
                                       neginf=0.0))[None, None]
    h, w = d.shape[-2:]
    k = torch.as_tensor(np.asarray(intrinsics, dtype=np.float32)).view(1, 4)
    e = torch.as_tensor(np.asarray(eye, dtype=np.float32)).view(1, 3)
    g = torch.as_tensor(np.asarray(gaze, dtype=np.float32)).view(1, 3)
    v = fov_maps(d, e, g, k, torch.tensor([[float(w), float(h)]]), alpha=alpha)[:, 1:2]
    return F.interpolate(v, size=(size, size), mode="area")[0, 0].numpy()


def keypoint_valid(keypoints: np.ndarray, min_conf: float = KEYPOINT_MIN_CONF) -> np.ndarray:
    """The validity rule: (..., 17, 3) ``[u, v, conf]`` -> (..., 17) bool, finite ``u, v`` and
    ``conf >= min_conf`` (and > 0; NaN confidence = missing)."""
    kp = np.asarray(keypoints, dtype=np.float64)
    conf = np.nan_to_num(kp[..., 2], nan=0.0)
    return np.isfinite(kp[..., :2]).all(axis=-1) & (conf > 0.0) & (conf >= min_conf)


# Joints whose depth lies farther than this from the eye are taken to have hit the background
# (or a sensor artefact) and count as invalid in :func:`keypoints_3d`.
MAX_JOINT_DISTANCE_M = 2.0


def keypoints_3d(keypoints: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray, eye_xyz: np.ndarray,
                 joints: str = "upper", min_conf: float = KEYPOINT_MIN_CONF) -> tuple[np.ndarray, np.ndarray]:
    """The 2D key points lifted to 3D with the depth map, relative to the eye.

    Each valid joint (:func:`keypoint_valid`) takes the median of the valid depth in a
    window of ``(2r + 1)^2`` pixels around its pixel (``r = max(1, round(2 W / 640))``: 2 px
    at 640x360, 6 px at 1920x1080), is unprojected with the intrinsics and expressed relative
    to ``eye_xyz``. A joint without valid depth there, or farther than
    :data:`MAX_JOINT_DISTANCE_M` from the eye (the window hit the background), is invalid.

    Args:
        keypoints: (17, 3) ``[u, v, conf]`` px (COCO-17). depth: (H, W) metres, NaN/<= 0 invalid
            (a memory map is fine: only the windows are read). intrinsics: (4,) ``[fx, fy, cx, cy]``.
        eye_xyz: (3,) metres, camera frame.

    Returns:
        ``(offsets, valid)``: (J, 3) float32 metres (0 where invalid) and (J,) bool; J = 13 or 17.
    """
    n_j = POSE_JOINTS[joints]
    kp = np.asarray(keypoints, dtype=np.float64)[:n_j]
    h, w = depth.shape
    r = max(1, round(2 * w / 640))
    col = np.floor(np.nan_to_num(kp[:, 0], nan=-1.0) + 0.5).astype(np.int64)  # (J,)
    row = np.floor(np.nan_to_num(kp[:, 1], nan=-1.0) + 0.5).astype(np.int64)
    ok = keypoint_valid(kp, min_conf) & (col >= 0) & (col < w) & (row >= 0) & (row < h)
    off = np.arange(-r, r + 1)
    rr = np.clip(row[:, None, None] + off[None, :, None], 0, h - 1)  # (J, 2r+1, 1)
    cc = np.clip(col[:, None, None] + off[None, None, :], 0, w - 1)  # (J, 1, 2r+1)
    # clipping repeats border pixels; mark those repeats invalid so each pixel counts once
    inside = ((row[:, None, None] + off[None, :, None] >= 0) & (row[:, None, None] + off[None, :, None] < h)
              & (col[:, None, None] + off[None, None, :] >= 0) & (col[:, None, None] + off[None, None, :] < w))
    win = np.asarray(depth[rr, cc], dtype=np.float64).reshape(n_j, -1)  # (J, (2r+1)^2)
    good = (np.isfinite(win) & (win > 0) & inside.reshape(n_j, -1))
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN windows: handled below
        z = np.nanmedian(np.where(good, win, np.nan), axis=1)  # (J,)
    ok &= np.isfinite(z)
    fx, fy, cx, cy = (float(x) for x in np.asarray(intrinsics, dtype=np.float64).reshape(4))
    zz = np.where(ok, z, 0.0)
    p = np.stack([(kp[:, 0] - cx) / fx * zz, (kp[:, 1] - cy) / fy * zz, zz], axis=1)
    p = p - np.asarray(eye_xyz, dtype=np.float64).reshape(1, 3)
    ok &= np.linalg.norm(np.nan_to_num(p, nan=np.inf), axis=1) <= MAX_JOINT_DISTANCE_M
    return np.where(ok[:, None], p, 0.0).astype(np.float32), ok


def _pose_numpy(kp: np.ndarray, n_joints: int, min_conf: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`normalize_pose` on a float64 (N, 17, 3) array -> (N, J, 2) float32, (N, J) bool."""
    uv = kp[:, :, :2]
    valid_all = keypoint_valid(kp, min_conf)  # (N, 17)
    uv = np.where(valid_all[..., None], uv, 0.0)
    sel_uv, sel_valid = uv[:, :n_joints], valid_all[:, :n_joints]  # (N, J, 2), (N, J)
    n_valid = sel_valid.sum(axis=1)  # (N,)

    def mid(i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
        """Midpoint of joints i and j, or the one valid of them; (N, 2) and (N,) has-any."""
        vi, vj = valid_all[:, i, None], valid_all[:, j, None]
        count = vi.astype(np.float64) + vj
        total = uv[:, i] * vi + uv[:, j] * vj
        return total / np.maximum(count, 1.0), count[:, 0] > 0

    neck, has_neck = mid(LEFT_SHOULDER, RIGHT_SHOULDER)
    hip, has_hip = mid(LEFT_HIP, RIGHT_HIP)
    centroid = (sel_uv * sel_valid[..., None]).sum(axis=1) / np.maximum(n_valid, 1)[:, None]
    anchor = np.where(has_neck[:, None], neck, centroid)  # (N, 2)

    big = np.finfo(np.float64).max
    lo = np.where(sel_valid[..., None], sel_uv, big).min(axis=1)
    hi = np.where(sel_valid[..., None], sel_uv, -big).max(axis=1)
    any_valid = (n_valid > 0)[:, None]
    extent = (np.where(any_valid, hi, 0.0) - np.where(any_valid, lo, 0.0)).max(axis=1)  # (N,) box side
    floor = MIN_SCALE_FRACTION * extent

    torso = np.linalg.norm(hip - neck, axis=1)
    shoulder = np.linalg.norm(uv[:, LEFT_SHOULDER] - uv[:, RIGHT_SHOULDER], axis=1)
    both_shoulders = valid_all[:, LEFT_SHOULDER] & valid_all[:, RIGHT_SHOULDER]
    use_torso = has_neck & has_hip & (torso >= floor) & (torso > 0)
    use_shoulder = ~use_torso & both_shoulders & (shoulder >= floor) & (shoulder > 0)
    use_extent = ~use_torso & ~use_shoulder & (extent > 0)
    scale = np.ones_like(torso)  # valid joints all coincide: their coordinates are 0 whatever the scale
    scale = np.where(use_extent, extent / EXTENT_PER_TORSO, scale)
    scale = np.where(use_shoulder, shoulder / SHOULDER_WIDTH_PER_TORSO, scale)
    scale = np.where(use_torso, torso, scale)

    out = (sel_uv - anchor[:, None]) / scale[:, None, None]
    out = np.where(sel_valid[..., None], out, 0.0).astype(np.float32)
    return out, sel_valid


@overload
def normalize_pose(keypoints: Tensor, joints: str = ..., min_conf: float = ...) -> tuple[Tensor, Tensor]: ...


@overload
def normalize_pose(keypoints: np.ndarray, joints: str = ..., min_conf: float = ...
                   ) -> tuple[np.ndarray, np.ndarray]: ...


def normalize_pose(
    keypoints: np.ndarray | Tensor, joints: str = "upper", min_conf: float = KEYPOINT_MIN_CONF
) -> tuple[np.ndarray, np.ndarray] | tuple[Tensor, Tensor]:
    """Normalise 2D key points on the neck and the neck-hip distance (the paper's pose input).

    A joint is valid by :func:`keypoint_valid`: finite ``u`` and ``v`` and a confidence of at
    least ``min_conf`` (:data:`KEYPOINT_MIN_CONF` by default; NaN confidence = missing). With ``neck`` the midpoint of the shoulders and ``hip`` the
    midpoint of the hips, a valid joint ``p`` becomes ``(p - anchor) / scale``; a missing one
    becomes ``(0, 0)`` with ``valid = False``. The exact rule, per skeleton:

    - ``anchor``: the neck; with one shoulder missing, the visible shoulder; with both
      missing, the centroid of the valid selected joints.
    - ``box``: the longer side of the axis-aligned box around the valid selected joints.
    - ``scale``, the first that applies: (1) ``|neck - hip|`` when at least one shoulder and
      one hip are visible (a missing one replaced by its visible partner, as for the anchor)
      and that distance is at least ``MIN_SCALE_FRACTION * box``; (2) the shoulder width
      divided by ``SHOULDER_WIDTH_PER_TORSO`` when both shoulders are visible, with the same
      test; (3) ``box / EXTENT_PER_TORSO`` when the box is not empty; (4) 1 (all valid
      joints coincide, so their normalised coordinates are 0 anyway).
    - No valid joint: all zeros, all invalid.

    Every rule is invariant to a translation and a uniform scaling of the input, and the
    output is always finite. The fall-back constants approximate the neck-hip distance so
    that normalised coordinates keep a similar magnitude when a fall-back is used.

    Args:
        keypoints: (..., 17, 3) ``[u, v, conf]`` in pixels, COCO-17 order (numpy or torch;
            any float dtype). Missing joints: NaN coordinates or ``conf < min_conf``.
        min_conf: the confidence a joint needs to be valid.
        joints: ``"upper"`` for the 13 upper-body joints (the first 13 of COCO-17, hips
            upward, as the paper) or ``"full"`` for all 17.

    Returns:
        ``(normalised, valid)``: (..., J, 2) float32 and (..., J) bool, J = 13 or 17, of the
        input's type (a torch input gives tensors on its device; not differentiable, key
        points are data).
    """
    if joints not in POSE_JOINTS:
        raise ValueError(f"joints must be one of {sorted(POSE_JOINTS)}, got {joints!r}")
    n_joints = POSE_JOINTS[joints]
    is_torch = isinstance(keypoints, Tensor)
    arr = keypoints.detach().cpu().numpy() if is_torch else np.asarray(keypoints)
    if arr.ndim < 2 or arr.shape[-2:] != (17, 3):
        raise ValueError(f"keypoints must have shape (..., 17, 3) [u, v, conf] (COCO-17), got {arr.shape}")
    lead = arr.shape[:-2]
    out, valid = _pose_numpy(arr.reshape(-1, 17, 3).astype(np.float64), n_joints, min_conf)
    out, valid = out.reshape(*lead, n_joints, 2), valid.reshape(*lead, n_joints)
    if is_torch:
        return torch.from_numpy(out).to(keypoints.device), torch.from_numpy(valid).to(keypoints.device)
    return out, valid
