"""Lines of sight against triangle meshes: exact segment-triangle tests behind box culling.

The sampler keeps a frame's labels checkable: the person sees the target, the camera sees
the target and the eye, and nothing stands in front of them along the rays through their
pixel centres (:func:`pixel_center_points`), which is where the label checks look. Each
test is a segment between two world points (metres), tested against the triangles of
named meshes (:class:`OccluderSet`): an axis-aligned box test for every (segment, mesh)
pair, then Moller-Trumbore where the box is crossed. A few millimetres at both ends are
not tested (:data:`EPS_SEGMENT`), so that a segment ending on a surface does not hit it.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from gfie.camera import Intrinsics, camera_to_world, project, world_to_camera

EPS_SEGMENT = 0.004  # metres trimmed from both ends of a visibility segment
PIXEL_RAY_EPS = 0.03  # the ray through a label's pixel centre must be clear up to this short of it

# A sight line that must stay clear: (start (3,), end (3,), names of meshes it may cross,
# metres at the end that are not tested).
Segment = tuple[np.ndarray, np.ndarray, frozenset[str], float]


class Occluder:
    """Triangles of one object for visibility tests: AABB ``lo``/``hi`` (3,); the triangle
    arrays ``v0``, ``e1``, ``e2`` (T, 3) are computed on first use (most objects' boxes are
    never crossed)."""

    __slots__ = ("_faces", "_tri", "_vertices", "hi", "lo", "name")

    def __init__(self, name: str, vertices: np.ndarray, faces: np.ndarray):
        self.name = name
        self._vertices = np.asarray(vertices, dtype=np.float64)
        self._faces = np.asarray(faces)
        used = self._vertices if len(self._vertices) else np.zeros((1, 3))
        self.lo, self.hi = used.min(axis=0) - 1e-6, used.max(axis=0) + 1e-6
        self._tri: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    @property
    def triangles(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(v0, e1, e2), each (T, 3): a corner and the two edge vectors from it."""
        if self._tri is None:
            tri = self._vertices[self._faces]
            self._tri = (tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        return self._tri


def occluders(names: list[str], meshes: list[tuple[np.ndarray, np.ndarray]]) -> list[Occluder]:
    """Occluders of several meshes ``[(vertices (V, 3), faces (F, 3))]``; every vertex must
    be used by some face (the box is that of the vertices)."""
    return [Occluder(n, v, f) for n, (v, f) in zip(names, meshes)]


def _segments_hit_triangles(
    s: np.ndarray, d: np.ndarray, t_lo: np.ndarray, t_hi: np.ndarray, occ: Occluder
) -> np.ndarray:
    """Moller-Trumbore: whether segments ``s + t d`` (R, 3), t in (t_lo, t_hi) (R,), hit any
    triangle of ``occ``. Returns (R,) bool."""
    v0, e1, e2 = occ.triangles
    p = np.cross(d[:, None, :], e2[None])  # (R, T, 3)
    det = np.einsum("rtk,tk->rt", p, e1)
    ok = np.abs(det) > 1e-14
    inv = 1.0 / np.where(ok, det, 1.0)
    sv = s[:, None, :] - v0[None]
    u = np.einsum("rtk,rtk->rt", sv, p) * inv
    q = np.cross(sv, e1[None])
    v = np.einsum("rk,rtk->rt", d, q) * inv
    t = np.einsum("tk,rtk->rt", e2, q) * inv
    hit = ok & (u >= 0.0) & (v >= 0.0) & (u + v <= 1.0) & (t > t_lo[:, None]) & (t < t_hi[:, None])
    return hit.any(axis=1)


class OccluderSet:
    """Meshes that can block a line of sight. :meth:`blocked` tests segments against them:
    an AABB slab test for every (segment, object) pair, then exact triangle tests where the
    box is crossed."""

    def __init__(self, occluders: list[Occluder]):
        self.occluders = list(occluders)
        self.names = [o.name for o in self.occluders]
        n = len(self.occluders)
        self.lo = np.array([o.lo for o in self.occluders]).reshape(n, 3)
        self.hi = np.array([o.hi for o in self.occluders]).reshape(n, 3)

    def blocked(
        self,
        starts: np.ndarray,
        ends: np.ndarray,
        skip: Any = frozenset(),
        eps_start: float = EPS_SEGMENT,
        eps_end: Any = EPS_SEGMENT,
    ) -> np.ndarray:
        """(R,) bool: whether each segment ``starts[i] -> ends[i]`` ((R, 3) world metres) is
        blocked by a mesh whose name is not in ``skip`` (one set of names for every segment,
        or a sequence of R sets). ``eps_start`` / ``eps_end`` (a number or (R,)) metres at
        the ends are not tested (the segment's own surfaces)."""
        s = np.atleast_2d(np.asarray(starts, dtype=np.float64))
        e = np.atleast_2d(np.asarray(ends, dtype=np.float64))
        if s.shape != e.shape or s.shape[-1] != 3:
            raise ValueError(f"starts and ends must both be (R, 3), got {s.shape} and {e.shape}")
        out = np.zeros(len(s), dtype=bool)
        if not self.occluders or len(s) == 0:
            return out
        skips = [skip] * len(s) if isinstance(skip, (set, frozenset)) else list(skip)
        if len(skips) != len(s):
            raise ValueError(f"skip must be one set or {len(s)} sets, got {len(skips)}")
        d = e - s
        length = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        t_lo = np.minimum(eps_start / length, 0.5)
        t_hi = np.maximum(1.0 - np.asarray(eps_end, dtype=np.float64) / length, 0.5)
        inv = 1.0 / np.where(np.abs(d) < 1e-12, 1e-12, d)
        t1 = (self.lo[None] - s[:, None]) * inv[:, None]
        t2 = (self.hi[None] - s[:, None]) * inv[:, None]
        tmin = np.minimum(t1, t2).max(axis=2)
        tmax = np.maximum(t1, t2).min(axis=2)
        cand = (tmax >= np.maximum(tmin, t_lo[:, None])) & (tmin <= t_hi[:, None])
        any_skip = any(skips)
        for j in np.flatnonzero(cand.any(axis=0)):
            name = self.names[j]
            rows = np.flatnonzero(cand[:, j] & ~out)
            if any_skip:
                rows = np.array([r for r in rows if name not in skips[r]], dtype=np.int64)
            if rows.size == 0:
                continue
            hit = _segments_hit_triangles(s[rows], d[rows], t_lo[rows], t_hi[rows], self.occluders[j])
            out[rows[hit]] = True
        return out


def segment_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    """Smallest distance (metres) between segments a0-a1 and b0-b1 ((3,) each)."""
    u, v, w = a1 - a0, b1 - b0, a0 - b0
    a, b, c, d, e = u @ u, u @ v, v @ v, u @ w, v @ w
    den = a * c - b * b
    s = np.clip((b * e - c * d) / den, 0.0, 1.0) if den > 1e-12 else 0.0
    t = np.clip((b * s + e) / c, 0.0, 1.0) if c > 1e-12 else 0.0
    s = np.clip((b * t - d) / a, 0.0, 1.0) if a > 1e-12 else 0.0
    return float(np.linalg.norm(w + s * u - t * v))


def check_segments(occ: OccluderSet, segments: list[Segment]) -> bool:
    """True when every (start, end, skip, eps_end) segment is unblocked by ``occ``."""
    if not segments:
        return True
    starts = np.array([sg[0] for sg in segments])
    ends = np.array([sg[1] for sg in segments])
    eps = np.array([sg[3] for sg in segments])
    return not occ.blocked(starts, ends, [sg[2] for sg in segments], eps_end=eps).any()


def pixel_center_points(points: np.ndarray, world_from_cam: np.ndarray, K: Intrinsics) -> np.ndarray:
    """(N, 3) world points on the rays through the centres of the pixels that world
    ``points`` (N, 3) project into, at the same planar depth: what the label checks sample."""
    c = world_to_camera(np.atleast_2d(points), world_from_cam)
    uv = np.floor(project(c, K) + 0.5)
    x = (uv[:, 0] - K.cx) / K.fx * c[:, 2]
    y = (uv[:, 1] - K.cy) / K.fy * c[:, 2]
    return camera_to_world(np.stack([x, y, c[:, 2]], axis=1), world_from_cam)
