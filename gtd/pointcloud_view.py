"""A sample's point cloud with its gaze rays: points from the depth map, PLY files, an off-screen view.

Everything is in the depth camera's OpenCV frame (x right, y down, z forward, metres), the
frame of GFIE's labels. The two rays run from the (ground-truth) eye to the true target
(red, :data:`TRUE_RGB`) and to the target retrieved by the protocol (blue,
:data:`PRED_RGB`), as in the paper's qualitative figure.

- :func:`depth_points`: valid depth pixels unprojected at their integer pixel coordinates
  (:func:`gfie.camera.depth_to_points`, GFIE's convention), with their colours.
- :func:`write_ply`: two PLY files. The points (``*_points.ply``, binary, RGBA per vertex,
  written with trimesh) and the rays (``*_rays.ply``, ASCII, written here: trimesh's PLY
  edges carry no colours): four vertices ``eye, true target, eye, predicted target``, each
  with ``red green blue`` (the true ray's red, the predicted ray's blue), and two ``edge``
  elements (edge 0 the true ray, edge 1 the predicted one) with the same colours on the edges.
  MeshLab shows the vertex colours, Open3D's ``read_line_set`` the edge colours. Open both
  files in MeshLab (File > Import Mesh, or drop both), or in Open3D with ``read_point_cloud``
  and ``read_line_set``.
- :class:`PointCloudViewer`: an off-screen pyrender view from :func:`view_pose`, a viewpoint
  beside and above the rays (the depth camera's own view would see a ray pointing away
  from it as a dot). The OpenGL platform (EGL or OSMesa) is chosen exactly as the generator
  chooses it (:func:`synthgaze.render.select_platform`); no platform gives a one-line
  :class:`~synthgaze.render.RenderBackendError`.
"""

from __future__ import annotations

import logging
import math
import os
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np

from gfie.camera import Intrinsics, depth_to_points, look_at, opencv_to_opengl_pose

log = logging.getLogger(__name__)

TRUE_RGB = (230, 30, 30)  # the ground-truth ray and target
PRED_RGB = (30, 90, 240)  # the predicted ray and target
EYE_RGB = (255, 220, 40)
BACKGROUND_RGB = (24, 24, 24)
# The viewer orbits the centre of the eye and the two targets: VIEW_YAW_DEG about the depth
# camera's vertical, away from the direction towards the depth camera (so that it looks at the
# side of surfaces the depth camera saw), to whichever side sees the true ray more side-on, and
# VIEW_ELEVATION_DEG up; far enough to frame a sphere of the rays' extent.
VIEW_YAW_DEG = 55.0
VIEW_ELEVATION_DEG = 30.0
VIEW_YFOV_DEG = 50.0
MIN_VIEW_RADIUS_M = 0.6
# Points nearer to the viewer than (distance to the centre - radius - this) are clipped, so
# that a wall or piece of furniture between the viewer and the rays does not hide them.
NEAR_MARGIN_M = 1.0
# Rays and markers grow with the viewing distance so that they stay a few pixels wide.
RAY_RADIUS_M = 0.012
EYE_RADIUS_M = 0.03
TARGET_RADIUS_M = 0.035
SIZE_PER_DISTANCE = 0.004  # ray radius per metre of viewing distance, at least RAY_RADIUS_M
# The predicted ray is dashed and a little thicker, so that the true ray shows between its
# dashes where the two coincide (an exact prediction).
PRED_RAY_WIDTH = 1.4
DASH_LENGTH_M = 0.1
MAX_VIEW_POINTS = 160_000  # the view subsamples the depth map to about this many points
POINT_SIZE_PX = 3.0
_UP = np.array([0.0, -1.0, 0.0])  # the depth camera's image up (y is down)


def depth_points(depth: np.ndarray, intrinsics: np.ndarray, colors: np.ndarray | None = None,
                 stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Unproject the valid pixels of a depth map into coloured camera-frame points.

    Args:
        depth: (H, W) planar depth, metres; NaN, inf or <= 0 = invalid (skipped).
        intrinsics: (4,) ``[fx, fy, cx, cy]``, pixels of ``depth``.
        colors: (H, W, 3) uint8 RGB of the same frame, or None (grey).
        stride: keep every ``stride``-th row and column.

    Returns:
        ``(points, rgb)``: (N, 3) float64 metres, pixel ``[r, c]`` at
        ``((c - cx) Z / fx, (r - cy) Z / fy, Z)``, in row-major order; (N, 3) uint8.
    """
    d = np.asarray(depth, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"depth must be an (H, W) map, got shape {d.shape}")
    if int(stride) < 1:
        raise ValueError(f"stride must be >= 1, got {stride}")
    h, w = d.shape
    if colors is not None and np.shape(colors) != (h, w, 3):
        raise ValueError(f"colors must be (H, W, 3) = ({h}, {w}, 3), got {np.shape(colors)}")
    k = Intrinsics.from_gfie(np.asarray(intrinsics, dtype=np.float64), w, h)
    pts = depth_to_points(d, k)[::stride, ::stride]  # (h', w', 3)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(d) & (d > 0)
    ok = ok[::stride, ::stride]
    rgb = (np.asarray(colors, dtype=np.uint8)[::stride, ::stride][ok] if colors is not None
           else np.full((int(ok.sum()), 3), 160, dtype=np.uint8))
    return pts[ok], rgb


def view_stride(height: int, width: int, max_points: int = MAX_VIEW_POINTS) -> int:
    """Pixel stride that keeps about ``max_points`` of an ``height x width`` depth map (>= 1)."""
    return max(1, round(math.sqrt(height * width / max_points)))


def write_ply(stem: str | os.PathLike, points: np.ndarray, colors: np.ndarray, eye: np.ndarray,
              true_target: np.ndarray, pred_target: np.ndarray) -> tuple[Path, Path]:
    """Write ``{stem}_points.ply`` (binary, coloured points) and ``{stem}_rays.ply`` (ASCII edges).

    points: (N, 3) metres; colors: (N, 3) uint8 RGB; eye, true_target, pred_target: (3,)
    metres. The rays file holds four vertices ``eye, true_target, eye, pred_target`` coloured
    :data:`TRUE_RGB`, :data:`TRUE_RGB`, :data:`PRED_RGB`, :data:`PRED_RGB`, and two edges
    ``(0, 1)`` (the true ray) and ``(2, 3)`` (the predicted ray), coloured alike. Returns both paths.
    """
    import trimesh

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    rgb = np.asarray(colors, dtype=np.uint8).reshape(-1, 3)
    if len(rgb) != len(pts):
        raise ValueError(f"{len(pts)} points but {len(rgb)} colours")
    rgba = np.concatenate([rgb, np.full((len(rgb), 1), 255, dtype=np.uint8)], axis=1)
    stem = Path(stem)
    points_path = stem.with_name(stem.name + "_points.ply")
    rays_path = stem.with_name(stem.name + "_rays.ply")
    trimesh.PointCloud(pts, colors=rgba).export(str(points_path), file_type="ply")
    ends = np.array([eye, true_target, eye, pred_target], dtype=np.float64).reshape(4, 3)
    rgbs = [TRUE_RGB, TRUE_RGB, PRED_RGB, PRED_RGB]
    comment = "comment gtd gaze rays: edge 0 eye -> true target (red), edge 1 eye -> predicted target (blue)"
    lines = ["ply", "format ascii 1.0", comment,
             "element vertex 4", "property float x", "property float y", "property float z",
             "property uchar red", "property uchar green", "property uchar blue",
             "element edge 2", "property int vertex1", "property int vertex2",
             "property uchar red", "property uchar green", "property uchar blue", "end_header"]
    lines += [" ".join([*(repr(float(v)) for v in p), *(str(int(c)) for c in rgb)])
              for p, rgb in zip(ends, rgbs, strict=True)]
    lines += [f"0 1 {' '.join(map(str, TRUE_RGB))}", f"2 3 {' '.join(map(str, PRED_RGB))}"]
    rays_path.write_text("\n".join(lines) + "\n", encoding="ascii")
    return points_path, rays_path


def _rotate(v: np.ndarray, axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues' rotation of ``v`` (3,) about the unit ``axis`` (3,) by ``angle`` radians."""
    c, s = math.cos(angle), math.sin(angle)
    return v * c + np.cross(axis, v) * s + axis * float(axis @ v) * (1.0 - c)


def view_pose(eye: np.ndarray, true_target: np.ndarray, pred_target: np.ndarray,
              yfov_deg: float = VIEW_YFOV_DEG) -> tuple[np.ndarray, float, float]:
    """The viewpoint of :class:`PointCloudViewer` (see the module constants).

    eye, true_target, pred_target: (3,) metres, depth-camera frame. Returns ``(pose, distance,
    radius)``: the (4, 4) OpenCV camera-to-world pose of the viewer in the depth camera's
    frame (looking at the centre of the three points, image up as close to the depth
    camera's up as possible), its distance to that centre and the radius it frames (metres).
    """
    pts = np.array([eye, true_target, pred_target], dtype=np.float64)
    if not np.all(np.isfinite(pts)):
        raise ValueError(f"eye and targets must be finite, got {pts.tolist()}")
    centre = pts.mean(axis=0)
    radius = max(float(np.linalg.norm(pts - centre, axis=1).max()), MIN_VIEW_RADIUS_M)
    to_cam = -centre - _UP * float(-centre @ _UP)  # horizontal part of centre -> depth camera
    n = np.linalg.norm(to_cam)
    w0 = to_cam / n if n > 1e-9 else np.array([0.0, 0.0, -1.0])
    g = pts[1] - pts[0]
    if np.linalg.norm(g) < 1e-9:
        g = pts[2] - pts[0]
    g = g / max(np.linalg.norm(g), 1e-12)
    el = math.radians(VIEW_ELEVATION_DEG)
    best = None
    for sign in (1.0, -1.0):
        w = _rotate(w0, _UP, sign * math.radians(VIEW_YAW_DEG))
        w = math.cos(el) * w + math.sin(el) * _UP
        score = abs(float(w @ g))  # 0 = the true ray seen side-on
        if best is None or score < best[0] - 1e-9:
            best = (score, w)
    w = best[1]
    distance = radius / math.tan(math.radians(yfov_deg) / 2.0)
    return look_at(centre + distance * w, centre, up=_UP), distance, radius


class PointCloudViewer:
    """Off-screen renderer of point clouds with gaze rays (a context manager; one GL context).

    width, height: pixels of the views. platform: ``"egl"``, ``"osmesa"``, ``"auto"`` or None
    (:func:`synthgaze.render.select_platform`). Raises RenderBackendError when no OpenGL
    platform works.
    """

    def __init__(self, width: int = 480, height: int = 360, platform: str | None = None) -> None:
        from synthgaze.render import RenderBackendError, select_platform

        self.width, self.height = int(width), int(height)
        self.platform = select_platform(platform)
        try:
            import pyrender

            self._renderer = pyrender.OffscreenRenderer(self.width, self.height, point_size=POINT_SIZE_PX)
        except Exception as e:  # any failure to create a context is a backend problem
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            raise RenderBackendError(f"could not create a {self.platform} OpenGL context for the "
                                     f"point-cloud view ({type(e).__name__}: {first})") from e
        self._pyrender = pyrender

    def close(self) -> None:
        """Free the GL context (idempotent)."""
        r, self._renderer = getattr(self, "_renderer", None), None
        if r is not None:
            r.delete()

    def __enter__(self) -> PointCloudViewer:  # noqa: PYI034 (typing.Self is 3.11+; we support 3.10)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def render(self, points: np.ndarray, colors: np.ndarray, eye: np.ndarray, true_target: np.ndarray,
               pred_target: np.ndarray) -> np.ndarray:
        """The view of :func:`view_pose`: (height, width, 3) uint8 RGB, unlit colours.

        points: (N, 3) metres, depth-camera frame; colors: (N, 3) uint8 RGB; eye,
        true_target, pred_target: (3,) metres. The true ray is a cylinder of radius
        :data:`RAY_RADIUS_M` (more for distant views, :data:`SIZE_PER_DISTANCE`), the
        predicted one dashed and :data:`PRED_RAY_WIDTH` times thicker; the eye (yellow) and
        the targets are spheres.
        """
        if self._renderer is None:
            raise RuntimeError("PointCloudViewer is closed")
        pr = self._pyrender
        pose, distance, radius = view_pose(eye, true_target, pred_target)
        scene = pr.Scene(bg_color=[c / 255.0 for c in BACKGROUND_RGB] + [1.0], ambient_light=[1.0, 1.0, 1.0])
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        if len(pts):
            rgba = np.concatenate([np.asarray(colors, dtype=np.float64).reshape(-1, 3) / 255.0,
                                   np.ones((len(pts), 1))], axis=1)
            scene.add(pr.Mesh.from_points(pts, colors=rgba))
        grow = max(1.0, SIZE_PER_DISTANCE * distance / RAY_RADIUS_M)
        meshes: list[Any] = [_sphere(eye, EYE_RADIUS_M * grow, EYE_RGB)]
        meshes += _ray(eye, true_target, RAY_RADIUS_M * grow, TRUE_RGB, dashed=False)
        meshes += _ray(eye, pred_target, PRED_RAY_WIDTH * RAY_RADIUS_M * grow, PRED_RGB, dashed=True)
        meshes.append(_sphere(true_target, TARGET_RADIUS_M * grow, TRUE_RGB))
        meshes.append(_sphere(pred_target, TARGET_RADIUS_M * grow, PRED_RGB))
        for m in meshes:
            scene.add(pr.Mesh.from_trimesh(m, smooth=False))
        near = max(0.05, distance - radius - NEAR_MARGIN_M)
        cam = pr.PerspectiveCamera(yfov=math.radians(VIEW_YFOV_DEG), znear=near, zfar=distance + 50.0,
                                   aspectRatio=self.width / self.height)
        scene.add(cam, pose=opencv_to_opengl_pose(pose))
        color, _ = self._renderer.render(scene, flags=pr.RenderFlags.FLAT)
        return np.ascontiguousarray(color[..., :3])


def _ray(start: np.ndarray, end: np.ndarray, radius: float, rgb: tuple[int, int, int], dashed: bool
         ) -> list[Any]:
    """Cylinders from ``start`` to ``end`` (3,) metres: one, or an odd number of dashes of about
    :data:`DASH_LENGTH_M` (starting and ending with a dash); none for a zero-length ray."""
    import trimesh

    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    length = float(np.linalg.norm(b - a))
    if length < 1e-6:
        return []
    k = int(np.clip(round(length / DASH_LENGTH_M), 3, 41)) | 1 if dashed else 1
    t = np.linspace(0.0, 1.0, k + 1)
    out = []
    for j in range(0, k, 2 if dashed else 1):
        seg = np.array([a + t[j] * (b - a), a + t[j + 1] * (b - a)])
        cyl = trimesh.creation.cylinder(radius=radius, sections=16, segment=seg)
        cyl.visual.face_colors = [*rgb, 255]
        out.append(cyl)
    return out


def _sphere(centre: np.ndarray, radius: float, rgb: tuple[int, int, int]) -> Any:
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=2, radius=radius)
    s.apply_translation(np.asarray(centre, dtype=np.float64))
    s.visual.face_colors = [*rgb, 255]
    return s
