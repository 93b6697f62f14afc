"""Small functions for placing things: draws from ranges and weights, plan rectangles and
circles, headings, image bounds, and :class:`LayoutItem`, a placed mesh.

World frame: metres, z up, floor at z = 0; plan points are (x, y); a heading (yaw, radians)
of 0 faces +y and a positive one turns to the left (counter-clockwise seen from above).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from gfie.camera import Intrinsics
from synthgaze.scenes.frame import SceneObject
from synthgaze.scenes.meshes import rot_z, to_trimesh


def uniform_in(rng: np.random.Generator, r: tuple[float, float]) -> float:
    """A uniform draw from the range ``r`` = (min, max); ``min`` itself (no draw) when the range is empty."""
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def draw_weighted(
    rng: np.random.Generator, weights: tuple[tuple[str, float], ...], allowed: set[str] | None = None
) -> str | None:
    """One name of ``weights`` ((name, weight) pairs) drawn with probability proportional to its
    weight, among the ``allowed`` names (None: all); None when no allowed name has a positive weight."""
    names = [n for n, w in weights if w > 0 and (allowed is None or n in allowed)]
    if not names:
        return None
    w = np.array([dict(weights)[n] for n in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def in_image(uv: np.ndarray, K: Intrinsics, margin: float) -> np.ndarray:
    """(N,) bool: whether pixel points ``uv`` (N, 2) (or one (2,)) are finite and at least ``margin``
    pixels inside the image of ``K`` (pixel centres span [0, W-1] x [0, H-1])."""
    uv = np.atleast_2d(uv)
    return (
        np.all(np.isfinite(uv), axis=-1)
        & (uv[:, 0] >= margin)
        & (uv[:, 0] <= K.width - 1 - margin)
        & (uv[:, 1] >= margin)
        & (uv[:, 1] <= K.height - 1 - margin)
    )


def rect_of(xy: np.ndarray, yaw: float, w: float, d: float) -> np.ndarray:
    """Plan bounding rectangle [xmin, ymin, xmax, ymax] (metres) of a w x d footprint centred at
    ``xy`` (2,) and turned by ``yaw`` radians."""
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    hx, hy = 0.5 * (c * w + s * d), 0.5 * (s * w + c * d)
    return np.array([xy[0] - hx, xy[1] - hy, xy[0] + hx, xy[1] + hy])


def rects_overlap(a: np.ndarray, rects: np.ndarray, gap: float) -> bool:
    """Whether rectangle ``a`` (4,) comes closer than ``gap`` metres to any of ``rects`` (F, 4)."""
    if len(rects) == 0:
        return False
    r = np.asarray(rects)
    return bool(
        np.any(
            (a[0] < r[:, 2] + gap) & (a[2] > r[:, 0] - gap) & (a[1] < r[:, 3] + gap) & (a[3] > r[:, 1] - gap)
        )
    )


def circle_rect_distance(c: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """(F,) distance from plan point ``c`` (2,) to each rectangle (F, 4) (0 inside)."""
    dx = np.maximum(np.maximum(rects[:, 0] - c[0], 0.0), c[0] - rects[:, 2])
    dy = np.maximum(np.maximum(rects[:, 1] - c[1], 0.0), c[1] - rects[:, 3])
    return np.hypot(dx, dy)


def yaw_transform(yaw: float, pos: tuple[float, float, float]) -> np.ndarray:
    """(4, 4) transform: a turn of ``yaw`` radians about z, then a translation to ``pos`` (metres)."""
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw)
    T[:3, 3] = pos
    return T


def plan_dir(yaw: float) -> np.ndarray:
    """Horizontal unit vector of local +y after a yaw."""
    return np.array([-np.sin(yaw), np.cos(yaw)])


def facing_yaw(frm: np.ndarray, to: np.ndarray) -> float:
    """The heading (radians, 0 faces +y, positive turns left) that faces from plan point ``frm``
    towards ``to`` (their first two coordinates are used)."""
    d = np.asarray(to, dtype=np.float64)[:2] - np.asarray(frm, dtype=np.float64)[:2]
    return float(np.arctan2(-d[0], d[1]))


@dataclass
class LayoutItem:
    """A placed mesh (world frame, metres) before it becomes a :class:`~synthgaze.scenes.frame.SceneObject`.

    vertices (V, 3) float64, faces (F, 3) int64, colors (F, 4) uint8 face colours; category:
    one of ``synthgaze.scenes.frame.CATEGORIES``; target: gaze targets may lie on it; front: the
    plan direction it faces; edge_point: a plan point on the front edge of what it stands
    on (for objects) or of itself (furniture); proxy: simpler triangles (vertices, faces)
    standing in for it in visibility tests (a wall's plane for its patterned panels).
    """

    name: str
    category: str
    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    target: bool
    roughness: float = 0.8
    metallic: float = 0.0
    front: np.ndarray | None = None  # (2,) plan direction the item faces
    edge_point: np.ndarray | None = None  # (2,) a point on the front edge of what it stands on
    proxy: tuple[np.ndarray, np.ndarray] | None = None  # simpler triangles for visibility tests

    def scene_object(self, instance_id: int) -> SceneObject:
        """The item as a SceneObject with ``instance_id`` (its mesh a face-coloured Trimesh)."""
        return SceneObject(
            self.name,
            instance_id,
            self.category,
            to_trimesh(self.vertices, self.faces, self.colors),
            target_candidate=self.target,
            roughness=self.roughness,
            metallic=self.metallic,
        )
