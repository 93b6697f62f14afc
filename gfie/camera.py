"""The camera model: pinhole intrinsics (``CameraKinect.npy`` read, ``fx,fy,cx,cy`` parsed),
projection and the one OpenCV <-> OpenGL pose conversion.

Convention used everywhere in labels and files (the GFIE convention): OpenCV camera
coordinates, x right, y down, z forward, metres; depth is planar z (not ray length).
Pixel (u, v) = (column, row) with OpenCV's convention that integer coordinates are
pixel centres: the pixel at array index [r, c] is centred on (u, v) = (c, r), so a point
projecting to u = 10.7 is seen by column round(10.7) = 11. :func:`depth_to_points`
(and GFIE's own unprojection) sample pixel [r, c] at exactly (c, r). The renderer
shifts pyrender's principal point by +0.5 px so that its pixels follow this convention.

pyrender/OpenGL cameras look down -z with y up. :func:`opencv_to_opengl_pose` is the
only place that converts between the two; it is its own inverse.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gfie.errors import ConfigError, DatasetError
from gfie.layout import CAMERA_FILE
from gfie.readers import read_npy

# Azure Kinect colour camera at 1920x1080 (typical factory calibration, rounded).
KINECT_1080P = (913.0, 913.0, 960.0, 540.0, 1920, 1080)

# Flips y and z: OpenCV camera axes -> OpenGL camera axes (and back).
_CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole camera without distortion. fx, fy, cx, cy in pixels; width/height in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @classmethod
    def kinect(cls, width: int, height: int) -> Intrinsics:
        """Azure Kinect colour intrinsics scaled to ``width`` x ``height``.

        The 1080p calibration is scaled by ``width / 1920`` horizontally and
        ``height / 1080`` vertically (a 4:3 resolution therefore stretches the pixel
        aspect, as resizing a Kinect frame would).
        """
        fx, fy, cx, cy, w0, h0 = KINECT_1080P
        sx, sy = width / w0, height / h0
        return cls(fx * sx, fy * sy, cx * sx, cy * sy, int(width), int(height))

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) float64 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def fields_of_view(self) -> tuple[float, float]:
        """(horizontal, vertical) field of view in degrees: the angles from the optical axis to
        x = 0 and x = ``width`` (y = 0 and y = ``height``) added, wherever the principal point is."""
        h = math.degrees(math.atan2(self.cx, self.fx) + math.atan2(self.width - self.cx, self.fx))
        v = math.degrees(math.atan2(self.cy, self.fy) + math.atan2(self.height - self.cy, self.fy))
        return h, v

    def as_gfie(self) -> np.ndarray:
        """The 4 numbers GFIE stores in ``CameraKinect.npy``: ``[fx, fy, cx, cy]``."""
        return np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)

    @classmethod
    def from_gfie(cls, values: np.ndarray, width: int, height: int) -> Intrinsics:
        """Inverse of :meth:`as_gfie`: ``[fx, fy, cx, cy]`` (pixels) and the image size.
        Raises ValueError unless ``values`` are 4 finite numbers with positive focal lengths."""
        v = np.asarray(values, dtype=np.float64).reshape(-1)
        if v.size != 4 or not np.all(np.isfinite(v)) or v[0] <= 0 or v[1] <= 0:
            raise ValueError(
                f"CameraKinect.npy must hold 4 finite numbers [fx, fy, cx, cy], got {v.tolist()}")
        return cls(float(v[0]), float(v[1]), float(v[2]), float(v[3]), int(width), int(height))

    @property
    def yfov(self) -> float:
        """Vertical field of view in radians."""
        return float(2.0 * np.arctan2(self.height / 2.0, self.fy))


def project(points: np.ndarray, K: Intrinsics) -> np.ndarray:
    """Project camera-frame points to pixels.

    points: (..., 3) metres, OpenCV camera frame, z > 0 for points in front.
    returns: (..., 2) float64 pixel coordinates (u, v). Points with z <= 0 give NaN.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.shape[-1] != 3:
        raise ValueError(f"project expects (..., 3) points, got shape {p.shape}")
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = K.fx * p[..., 0] / z + K.cx
        v = K.fy * p[..., 1] / z + K.cy
    uv = np.stack([u, v], axis=-1)
    uv[z <= 0] = np.nan
    return uv


def unproject(uv: np.ndarray, depth: np.ndarray, K: Intrinsics) -> np.ndarray:
    """Inverse of :func:`project`.

    uv: (..., 2) pixel coordinates; depth: (...) planar z in metres.
    returns: (..., 3) float64 camera-frame points.
    """
    uv = np.asarray(uv, dtype=np.float64)
    z = np.asarray(depth, dtype=np.float64)
    if uv.shape[-1] != 2 or uv.shape[:-1] != z.shape:
        raise ValueError(f"unproject expects uv (..., 2) and depth (...), got {uv.shape} and {z.shape}")
    x = (uv[..., 0] - K.cx) / K.fx * z
    y = (uv[..., 1] - K.cy) / K.fy * z
    return np.stack([x, y, z], axis=-1)


def depth_to_points(depth: np.ndarray, K: Intrinsics) -> np.ndarray:
    """Unproject a whole depth map, sampling each pixel at its integer index (GFIE's way).

    depth: (H, W) metres (NaN stays NaN). returns (H, W, 3) float64 camera-frame points.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth_to_points expects an (H, W) map, got shape {d.shape}")
    h, w = d.shape
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    return unproject(np.stack([u, v], axis=-1), d, K)


def opencv_to_opengl_pose(pose: np.ndarray) -> np.ndarray:
    """Convert a 4x4 camera-to-world pose between the OpenCV and OpenGL camera conventions.

    ``world_from_cam_gl = opencv_to_opengl_pose(world_from_cam_cv)`` and vice versa
    (the conversion is an involution: right-multiplying by diag(1, -1, -1, 1)).
    """
    pose = np.asarray(pose, dtype=np.float64)
    if pose.shape != (4, 4):
        raise ValueError(f"expected a (4, 4) pose, got shape {pose.shape}")
    return pose @ _CV_TO_GL


opengl_to_opencv_pose = opencv_to_opengl_pose


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV-convention camera-to-world pose at ``eye`` looking at ``target``.

    World up defaults to +z (synthgaze's world frame is z-up, metres, floor at z = 0).
    The camera's +z axis points at the target and its +y axis (image down) points
    as close to world-down as possible.
    """
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    n = np.linalg.norm(fwd)
    if n < 1e-9:
        raise ValueError("look_at: eye and target coincide")
    z = fwd / n
    up = np.asarray(up, dtype=np.float64)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking straight up/down: pick any perpendicular
        x = np.cross(z, np.array([1.0, 0.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, eye
    return pose


def world_to_camera(points: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """(..., 3) world points -> (..., 3) OpenCV camera-frame points."""
    p = np.asarray(points, dtype=np.float64)
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    return (p - t) @ R


def camera_to_world(points: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """(..., 3) OpenCV camera-frame points -> (..., 3) world points."""
    p = np.asarray(points, dtype=np.float64)
    R, t = world_from_cam[:3, :3], world_from_cam[:3, 3]
    return p @ R.T + t


def read_intrinsics(path: str | os.PathLike) -> np.ndarray:
    """``CameraKinect.npy`` -> (4,) float64 ``[fx, fy, cx, cy]`` pixels (a 3x3 K is accepted too).

    Raises:
        DatasetError: missing or unreadable file, or not 4 finite numbers with fx, fy > 0.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"{path} does not exist: a GFIE folder holds the camera intrinsics "
                           f"[fx, fy, cx, cy] in {CAMERA_FILE}")
    v = np.asarray(read_npy(path), dtype=np.float64)
    if v.shape == (3, 3):
        v = np.array([v[0, 0], v[1, 1], v[0, 2], v[1, 2]])
    v = v.reshape(-1)
    if v.size != 4 or not np.all(np.isfinite(v)) or v[0] <= 0 or v[1] <= 0:
        raise DatasetError(f"{path} must hold 4 finite numbers [fx, fy, cx, cy] with fx, fy > 0, "
                           f"got {v.tolist()}")
    return v


def parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    """``"fx,fy,cx,cy"`` (pixels, at the output resolution) or the path of a
    ``CameraKinect.npy``-style file (4 numbers, or a 3x3 K) -> ``(fx, fy, cx, cy)``.
    Raises :class:`ConfigError`; the numbers are checked against the image size by
    :meth:`synthgaze.run.settings.GeneratorConfig.validate`."""
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) == 4:
        try:
            k = tuple(float(p) for p in parts)
        except ValueError:
            raise ConfigError(f"intrinsics must be fx,fy,cx,cy in pixels or a CameraKinect.npy file, "
                              f"got {text!r}") from None
        if not (all(math.isfinite(v) for v in k) and k[0] > 0 and k[1] > 0):
            raise ConfigError(f"intrinsics {text!r}: fx and fy must be > 0 and all four finite")
        return k[0], k[1], k[2], k[3]
    if not Path(text).is_file():
        raise ConfigError(f"intrinsics {text!r} are neither fx,fy,cx,cy (pixels) nor an existing .npy file")
    try:
        v = read_intrinsics(text)
    except DatasetError as e:
        raise ConfigError(f"intrinsics: {e}") from None
    return float(v[0]), float(v[1]), float(v[2]), float(v[3])
