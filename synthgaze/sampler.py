"""(scene spec, slot, seed, attempt) -> :class:`synthgaze.frame.Frame`: pure data, no renderer.

:func:`sample_frame` builds one frame in three layers of randomness, each from its own
generator of :mod:`synthgaze.seeding`, so that the right things are shared:

- the **layout** (room size and surfaces, furniture, objects, camera placement, base
  lights, candidate gaze targets) from ``scene_rng(seed, scene_id)``: every frame of a
  scene shares it (cached per process, :func:`scene_layout`);
- each **mannequin identity** (body, colours) from ``identity_rng(seed, person_id)``, with
  identities drawn from the split's own pool (:func:`synthgaze.seeding.identity_pool`);
- the **frame** (who appears, where, posture, activity, target, pose, lighting jitter) from
  ``frame_rng(seed, index, attempt)``.

A frame is valid when every person's eye and head are inside the image and in front of
the camera, the person stands (or sits) in free floor space inside the room, and the gaze
target is a point on a target-candidate surface (not seen at a grazing angle) that lies
inside the image. Sight lines are exact segment-triangle tests (Moller-Trumbore, walls
simplified to their planes): the person sees the target (nothing but their own head, and
the hand they point or touch with, on the way); the camera sees the target and the eye
point (the face itself when the gaze comes towards the camera), and nothing stands in
front of them along the rays through their pixel centres, which is where the label
checks look. Invalid draws are redrawn a bounded number of times from the same
generator; :class:`SamplingError` reports a frame that cannot be made.

Targets are drawn by object with weight exp(-distance / :data:`TARGET_DISTANCE_SCALE`), so
that target distances spread from under 0.5 m (held objects) to several metres with a mean
near GFIE's ~2 m. Activities that need a place (typing: a chair at a desk; touching and
reaching: a reachable target) choose it first and put the person there.

World frame: metres, z up, floor at z = 0; the room spans ``[0, width] x [0, depth]``;
the camera stands near the front wall (y = 0) looking towards the back wall.
"""

from __future__ import annotations

import colorsys
import functools
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from synthgaze import behaviour
from synthgaze.camera import Intrinsics, camera_to_world, look_at, project, world_to_camera
from synthgaze.config import FURNITURE_KINDS, OBJECT_KINDS, ItemSpec, SceneSpec
from synthgaze.frame import Camera, Frame, Light, Person, SceneObject
from synthgaze.kinematics import (
    JOINT_INDEX,
    chain_transform,
    coco17,
    forward_kinematics,
    head_point,
    posed_parts,
)
from synthgaze.mannequin import Mannequin, mannequin_for
from synthgaze.meshes import MeshParts, box, ellipsoid, revolve, rot_x, rot_y, rot_z, to_trimesh
from synthgaze.seeding import Slot, frame_rng, identity_pool, scene_rng

log = logging.getLogger(__name__)

MAX_FRAME_TRIES = 6  # whole-frame redraws (new person count and identities)
MAX_PERSON_TRIES = 60  # draws per person before the frame is redrawn
IMAGE_MARGIN_PX = 3.0  # eye, head box and target stay this far inside the image
MIN_TARGET_DISTANCE = 0.5  # metres from the eye (held or touched objects: MIN_HELD_DISTANCE)
MIN_HELD_DISTANCE = 0.2
MAX_TARGET_DISTANCE = 12.0
MIN_EYE_DEPTH = 0.5  # metres in front of the camera
PERSON_RADIUS = 0.22  # plan footprint of a standing body, metres
PERSON_GAP = 0.08  # clearance between two people's footprints
ROOM_MARGIN = 0.05  # metres between a person's footprint circle and the walls
EPS_SEGMENT = 0.004  # metres trimmed from both ends of a visibility segment
FACING_COS = 0.4  # gaze within ~66 degrees of the direction to the camera: the face must be seen
# Gaze targets lie within the depth sensor's range (Azure Kinect NFOV binned: 0.5-5.46 m,
# synthgaze.sensor.KINECT_RANGE_M), with a margin for noise, so their depth is measurable.
MAX_TARGET_CAMERA_DEPTH = 5.2
MIN_FACING_COS = 0.25  # target surfaces face the camera at most ~75 degrees off (not grazing)
PIXEL_RAY_EPS = 0.03  # the ray through a label's pixel centre must be clear up to this short of it

_J = JOINT_INDEX


class SamplingError(RuntimeError):
    """No valid frame configuration was found within the bounded number of redraws."""


# =========================================================================== ray casting


class _Occluder:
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


def _occluder(name: str, vertices: np.ndarray, faces: np.ndarray) -> _Occluder:
    return _Occluder(name, vertices, faces)


def _occluders(names: list[str], meshes: list[tuple[np.ndarray, np.ndarray]]) -> list[_Occluder]:
    """Occluders of several meshes ``[(vertices (V, 3), faces (F, 3))]``; every vertex must
    be used by some face (the box is that of the vertices)."""
    return [_Occluder(n, v, f) for n, (v, f) in zip(names, meshes)]


def _segments_hit_triangles(
    s: np.ndarray, d: np.ndarray, t_lo: np.ndarray, t_hi: np.ndarray, occ: _Occluder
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

    def __init__(self, occluders: list[_Occluder]):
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


# =========================================================================== colours


def _rgb(
    rng: np.random.Generator, palette: tuple[tuple[float, float, float], ...], jitter: float
) -> tuple[float, float, float]:
    c = np.asarray(palette[int(rng.integers(len(palette)))], dtype=np.float64)
    c = np.clip(c * (1.0 + jitter * rng.standard_normal(3)), 0.0, 1.0)
    return (float(c[0]), float(c[1]), float(c[2]))


def _bright(rng: np.random.Generator) -> tuple[float, float, float]:
    r, g, b = colorsys.hsv_to_rgb(rng.random(), rng.uniform(0.35, 0.9), rng.uniform(0.35, 0.95))
    return (float(r), float(g), float(b))


def _shade(c: tuple[float, ...], k: float) -> tuple[float, float, float]:
    return tuple(float(np.clip(x * k, 0.0, 1.0)) for x in c[:3])  # type: ignore[return-value]


def _u8(c: tuple[float, ...]) -> np.ndarray:
    return np.array([*(round(255 * float(np.clip(x, 0, 1))) for x in c[:3]), 255], dtype=np.uint8)


def kelvin_to_rgb(kelvin: float) -> tuple[float, float, float]:
    """Approximate linear RGB (max component 1) of a black body at ``kelvin`` (1000-40000 K),
    from the usual fit to the CIE colour-matching data (T. Helland)."""
    t = float(np.clip(kelvin, 1000.0, 40000.0)) / 100.0
    r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
    g = 99.4708025861 * np.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
    b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * np.log(t - 10) - 305.0447927307)
    c = np.clip(np.array([r, g, b]) / 255.0, 0.0, 1.0)
    c = c / c.max()
    return (float(c[0]), float(c[1]), float(c[2]))


WOOD = ((0.55, 0.38, 0.22), (0.70, 0.55, 0.38), (0.40, 0.27, 0.16), (0.85, 0.75, 0.60), (0.30, 0.20, 0.13))
OFFICE = ((0.92, 0.92, 0.90), (0.62, 0.62, 0.64), (0.25, 0.25, 0.27), (0.75, 0.70, 0.62))
FABRIC = (
    (0.30, 0.35, 0.50),
    (0.55, 0.20, 0.20),
    (0.40, 0.45, 0.30),
    (0.62, 0.57, 0.50),
    (0.20, 0.20, 0.22),
    (0.70, 0.62, 0.45),
)
METAL = ((0.72, 0.72, 0.74), (0.32, 0.32, 0.34), (0.55, 0.57, 0.60))
DEFAULT_PALETTES = {
    "desk": WOOD + OFFICE,
    "bench": OFFICE + METAL,
    "table": WOOD,
    "coffee_table": WOOD,
    "shelf": WOOD + OFFICE,
    "cabinet": WOOD + OFFICE,
    "sofa": FABRIC,
    "armchair": FABRIC,
    "chair": FABRIC + METAL,
    "plant": ((0.55, 0.35, 0.25), (0.85, 0.85, 0.82), (0.2, 0.2, 0.22)),
    "floor_lamp": METAL + OFFICE,
    "monitor": ((0.08, 0.08, 0.09), (0.2, 0.2, 0.22), (0.85, 0.85, 0.85)),
    "laptop": METAL,
    "keyboard": ((0.1, 0.1, 0.1), (0.9, 0.9, 0.9)),
    "tv": ((0.05, 0.05, 0.06),),
    "robot_arm": ((0.95, 0.55, 0.1), (0.9, 0.9, 0.9), (0.2, 0.45, 0.75)),
    "clock": ((0.9, 0.9, 0.9), (0.1, 0.1, 0.1)),
    "whiteboard": ((0.97, 0.97, 0.97),),
    "window": ((0.75, 0.85, 0.95),),
    "flask": ((0.75, 0.88, 0.92),),
}


# =========================================================================== props


@dataclass
class _Prop:
    """A piece of furniture or an object in its own frame: floor (or mounting point) at the
    origin, front towards +y, metres.

    size: (w, d, h) of its footprint box; surfaces: (kind, cx, cy, hx, hy, z, clearance) in
    the local frame; seats: (hip_x, hip_y, seat_z, recline_deg, kind); roughness/metallic:
    its material.
    """

    mesh: MeshParts
    size: tuple[float, float, float]
    surfaces: list[tuple[str, float, float, float, float, float, float]] = field(default_factory=list)
    seats: list[tuple[float, float, float, float, str]] = field(default_factory=list)
    roughness: float = 0.8
    metallic: float = 0.0


def _box(
    mp: MeshParts,
    extents: tuple[float, float, float],
    center: tuple[float, float, float],
    color: Any,
    R: np.ndarray | None = None,
) -> None:
    v, f = box(extents)
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = center
    mp.add(v, f, color, T)


def _cylinder(
    mp: MeshParts,
    radius: float,
    height: float,
    color: Any,
    center: tuple[float, float, float],
    segments: int = 12,
    R: np.ndarray | None = None,
    r_top: float | None = None,
) -> None:
    """Cylinder (or frustum with ``r_top``) of ``height`` along local z, base at ``center``."""
    rt = radius if r_top is None else r_top
    v, f = revolve(np.array([0.0, 0.0, height, height]), np.array([0.0, radius, rt, 0.0]), segments)
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = center
    mp.add(v, f, color, T)


def _between(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, float]:
    """Rotation taking +z to the direction p0 -> p1, and the distance."""
    d = np.asarray(p1, dtype=np.float64) - np.asarray(p0, dtype=np.float64)
    L = float(np.linalg.norm(d))
    z = d / L
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1), L


def _grid_panel(
    mp: MeshParts,
    origin: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    ub: np.ndarray,
    vb: np.ndarray,
    colors: np.ndarray,
) -> None:
    """A flat panel ``origin + a u + b v`` split at fractions ``ub`` (nu+1,) and ``vb`` (nv+1,)
    into cells coloured ``colors`` (nv, nu, 4) uint8; faces wound so the normal is u x v."""
    A, Bv = np.meshgrid(ub, vb)  # (nv+1, nu+1)
    P = origin + A[..., None] * u + Bv[..., None] * v
    nv, nu = len(vb) - 1, len(ub) - 1
    idx = np.arange((nv + 1) * (nu + 1)).reshape(nv + 1, nu + 1)
    p00, p10, p01, p11 = idx[:-1, :-1], idx[:-1, 1:], idx[1:, :-1], idx[1:, 1:]
    f = np.concatenate(
        [np.stack([p00, p10, p11], -1).reshape(-1, 3), np.stack([p00, p11, p01], -1).reshape(-1, 3)]
    )
    c = colors.reshape(-1, 4)
    mp.add(P.reshape(-1, 3), f, np.concatenate([c, c]))


def _blocks_image(
    rng: np.random.Generator, nu: int, nv: int, palette: list[tuple[float, float, float]]
) -> np.ndarray:
    """(nv, nu, 4) uint8 cells of a poster-like picture: a few colour blocks."""
    cols = np.array([_u8(c) for c in palette])
    img = np.empty((nv, nu, 4), dtype=np.uint8)
    img[:] = cols[0]
    for _ in range(int(rng.integers(2, 5))):
        i0, j0 = int(rng.integers(nv)), int(rng.integers(nu))
        img[i0 : i0 + int(rng.integers(1, nv + 1)), j0 : j0 + int(rng.integers(1, nu + 1))] = cols[
            int(rng.integers(len(cols)))
        ]
    return img


def _legs(mp: MeshParts, w: float, d: float, h: float, t: float, color: Any, inset: float = 0.03) -> None:
    for sx in (-1, 1):
        for sy in (-1, 1):
            _box(mp, (t, t, h), (sx * (w / 2 - inset - t / 2), sy * (d / 2 - inset - t / 2), h / 2), color)


def _p_desk(rng: np.random.Generator, color: Any) -> _Prop:
    w, d, h = rng.uniform(1.0, 1.6), rng.uniform(0.6, 0.8), rng.uniform(0.72, 0.77)
    mp = MeshParts()
    _box(mp, (w, d, 0.03), (0, 0, h - 0.015), color)
    leg = _shade(color, 0.6) if rng.random() < 0.5 else (0.3, 0.3, 0.32)
    _legs(mp, w, d, h - 0.03, 0.05, leg)
    if rng.random() < 0.5:  # modesty panel at the back
        _box(mp, (w - 0.1, 0.02, 0.35), (0, -d / 2 + 0.05, h - 0.25), _shade(color, 0.85))
    return _Prop(mp, (w, d, h), [("desk", 0.0, 0.0, w / 2 - 0.03, d / 2 - 0.03, h, 1.2)])


def _p_bench(rng: np.random.Generator, color: Any) -> _Prop:
    w, d, h = rng.uniform(1.2, 2.0), rng.uniform(0.65, 0.8), rng.uniform(0.86, 0.92)
    mp = MeshParts()
    top = (0.12, 0.12, 0.13) if rng.random() < 0.4 else color
    _box(mp, (w, d, 0.04), (0, 0, h - 0.02), top)
    _legs(mp, w, d, h - 0.04, 0.05, (0.55, 0.57, 0.6))
    cw = rng.uniform(0.4, 0.6) * w
    cx = (w - cw) / 2 * rng.choice([-1.0, 1.0])
    _box(mp, (cw - 0.04, d - 0.1, h - 0.15), (cx - 0.0, 0.0, (h - 0.15) / 2 + 0.05), _shade(color, 0.9))
    return _Prop(mp, (w, d, h), [("bench", 0.0, 0.0, w / 2 - 0.03, d / 2 - 0.03, h, 1.2)])


def _p_table(rng: np.random.Generator, color: Any, low: bool = False) -> _Prop:
    if low:
        w, d, h = rng.uniform(0.8, 1.2), rng.uniform(0.5, 0.7), rng.uniform(0.38, 0.46)
    else:
        w, d, h = rng.uniform(0.8, 1.5), rng.uniform(0.7, 1.0), rng.uniform(0.72, 0.76)
    mp = MeshParts()
    _box(mp, (w, d, 0.04), (0, 0, h - 0.02), color)
    _legs(mp, w, d, h - 0.04, 0.05 if not low else 0.04, _shade(color, 0.75))
    if low and rng.random() < 0.5:
        _box(mp, (w - 0.1, d - 0.1, 0.02), (0, 0, 0.12), _shade(color, 0.9))
    kind = "coffee_table" if low else "table"
    return _Prop(mp, (w, d, h), [(kind, 0.0, 0.0, w / 2 - 0.03, d / 2 - 0.03, h, 1.2)])


def _p_shelf(rng: np.random.Generator, color: Any) -> _Prop:
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.3, 0.4), rng.uniform(1.2, 2.0)
    n = int(rng.integers(3, 6))
    t = 0.02
    mp = MeshParts()
    for sx in (-1, 1):
        _box(mp, (t, d, h), (sx * (w / 2 - t / 2), 0, h / 2), color)
    _box(mp, (w, 0.01, h), (0, -d / 2 + 0.005, h / 2), _shade(color, 0.8))
    levels = np.linspace(0.05, h - t, n + 1)
    surfaces = []
    for i, z in enumerate(levels):
        _box(mp, (w - 2 * t, d - 0.01, t), (0, 0.005, z), color)
        clearance = (levels[i + 1] - z - t - 0.02) if i + 1 < len(levels) else 0.6
        surfaces.append(("shelf", 0.0, 0.005, w / 2 - t - 0.01, d / 2 - 0.02, z + t / 2, float(clearance)))
    return _Prop(mp, (w, d, h), surfaces)


def _p_cabinet(rng: np.random.Generator, color: Any) -> _Prop:
    w, d, h = rng.uniform(0.6, 1.2), rng.uniform(0.4, 0.55), rng.uniform(0.7, 1.05)
    mp = MeshParts()
    _box(mp, (w, d, h - 0.05), (0, 0, (h - 0.05) / 2 + 0.05), color)
    _box(mp, (w - 0.04, d - 0.04, 0.05), (0, 0, 0.025), _shade(color, 0.5))
    doors = int(rng.integers(1, 4))
    for i in range(1, doors):
        _box(
            mp,
            (0.006, 0.004, h - 0.12),
            (-w / 2 + i * w / doors, d / 2 + 0.002, h / 2 + 0.02),
            _shade(color, 0.6),
        )
    for i in range(doors):
        _box(
            mp,
            (0.015, 0.02, 0.12),
            (-w / 2 + (i + 0.5) * w / doors + 0.08 * (w / doors), d / 2 + 0.01, h * 0.6),
            (0.6, 0.6, 0.62),
        )
    return _Prop(mp, (w, d, h), [("cabinet", 0.0, 0.0, w / 2 - 0.02, d / 2 - 0.02, h, 1.5)])


def _p_sofa(rng: np.random.Generator, color: Any, single: bool = False) -> _Prop:
    w = rng.uniform(0.8, 0.95) if single else rng.uniform(1.6, 2.3)
    d, seat = rng.uniform(0.8, 0.95), rng.uniform(0.41, 0.46)
    arm = rng.uniform(0.12, 0.2)
    mp = MeshParts()
    _box(mp, (w, d, seat - 0.22), (0, 0, 0.08 + (seat - 0.22) / 2), _shade(color, 0.9))
    _box(mp, (w - 2 * arm, d - 0.22, 0.14), (0, 0.1, seat - 0.07), color)
    back_h = rng.uniform(0.8, 0.95)
    _box(mp, (w, 0.2, back_h - 0.08), (0, -d / 2 + 0.1, 0.08 + (back_h - 0.08) / 2), _shade(color, 0.95))
    for sx in (-1, 1):
        _box(mp, (arm, d, 0.62 - 0.08), (sx * (w / 2 - arm / 2), 0, 0.08 + 0.27), _shade(color, 0.95))
    _legs(mp, w, d, 0.08, 0.04, (0.2, 0.15, 0.1), 0.02)
    n = 1 if single else (2 if w < 1.9 else 3)
    inner = w - 2 * arm
    seats = [
        (
            float(-inner / 2 + (i + 0.5) * inner / n),
            float(-d / 2 + 0.2 + 0.13),
            float(seat),
            float(rng.uniform(4.0, 12.0)),
            "armchair" if single else "sofa",
        )
        for i in range(n)
    ]
    return _Prop(mp, (w, d, back_h), [], seats)


def _p_chair(rng: np.random.Generator, color: Any, seat: float | None = None) -> _Prop:
    s = 0.45
    h = seat if seat is not None else rng.uniform(0.44, 0.48)
    mp = MeshParts()
    _box(mp, (s, s, 0.05), (0, 0, h - 0.025), color)
    leg = (0.25, 0.25, 0.27) if rng.random() < 0.6 else _shade(color, 0.7)
    _legs(mp, s, s, h - 0.05, 0.03, leg, 0.02)
    back = rng.uniform(0.35, 0.5)
    _box(mp, (s, 0.04, back), (0, -s / 2 + 0.02, h + back / 2 + 0.03), color)
    return _Prop(mp, (s, s, h + back), [], [(0.0, -0.05, float(h), float(rng.uniform(-2.0, 5.0)), "chair")])


def _p_plant(rng: np.random.Generator, color: Any, small: bool = False) -> _Prop:
    k = 0.35 if small else 1.0
    r, hp = rng.uniform(0.14, 0.22) * k, rng.uniform(0.3, 0.45) * k
    mp = MeshParts()
    _cylinder(mp, r, hp, color, (0, 0, 0), 12, r_top=r * 1.15)
    green = _shade((0.2, 0.45, 0.18), rng.uniform(0.7, 1.3))
    top = hp
    for _ in range(int(rng.integers(2, 5))):
        rr = rng.uniform(0.15, 0.28) * k
        zc = hp + rng.uniform(0.1, 0.9) * k
        v, f = ellipsoid((rr, rr, rr * rng.uniform(0.8, 1.4)), 5, 8)
        mp.add(v + [rng.uniform(-0.08, 0.08) * k, rng.uniform(-0.08, 0.08) * k, zc], f, green)
        top = max(top, zc + rr * 1.4)
    w = 2 * max(r * 1.15, 0.3 * k)
    return _Prop(mp, (w, w, float(top)))


def _p_floor_lamp(rng: np.random.Generator, color: Any) -> _Prop:
    h = rng.uniform(1.4, 1.75)
    mp = MeshParts()
    _cylinder(mp, 0.15, 0.03, color, (0, 0, 0), 14)
    _cylinder(mp, 0.015, h - 0.25, color, (0, 0, 0.03), 8)
    shade = _shade((0.95, 0.9, 0.78), rng.uniform(0.85, 1.05))
    _cylinder(mp, rng.uniform(0.18, 0.24), 0.28, shade, (0, 0, h - 0.28), 16, r_top=rng.uniform(0.11, 0.15))
    return _Prop(mp, (0.4, 0.4, h))


def _p_monitor(rng: np.random.Generator, color: Any) -> _Prop:
    w, h, lift = rng.uniform(0.45, 0.65), rng.uniform(0.28, 0.4), rng.uniform(0.1, 0.18)
    mp = MeshParts()
    _box(mp, (0.22, 0.18, 0.015), (0, 0, 0.0075), color)
    _box(mp, (0.05, 0.03, lift + 0.05), (0, -0.03, lift / 2 + 0.015), color)
    _box(mp, (w, 0.03, h), (0, 0.0, lift + h / 2), color)
    screen = _bright(rng) if rng.random() < 0.7 else (0.03, 0.03, 0.04)
    _box(mp, (w - 0.025, 0.004, h - 0.025), (0, 0.016, lift + h / 2), screen)
    return _Prop(mp, (w, 0.2, lift + h), roughness=0.35)


def _p_laptop(rng: np.random.Generator, color: Any) -> _Prop:
    w, d = rng.uniform(0.3, 0.38), rng.uniform(0.21, 0.26)
    mp = MeshParts()
    _box(mp, (w, d, 0.02), (0, 0, 0.01), color)
    _box(mp, (w - 0.03, d * 0.45, 0.002), (0, d * 0.12, 0.021), (0.1, 0.1, 0.1))
    ang = np.deg2rad(rng.uniform(95.0, 120.0))
    R = rot_x(-(ang - np.pi / 2))  # the lid leans back from vertical
    hinge = np.array([0.0, -d / 2, 0.02])
    _box(mp, (w, 0.008, d), tuple(hinge + R @ [0, -0.004, d / 2]), color, R)
    _box(mp, (w - 0.03, 0.002, d - 0.03), tuple(hinge + R @ [0, 0.001, d / 2]), _bright(rng), R)
    return _Prop(mp, (w, d, d + 0.02), roughness=0.4, metallic=0.3)


def _p_keyboard(rng: np.random.Generator, color: Any) -> _Prop:
    w, d = rng.uniform(0.36, 0.46), rng.uniform(0.12, 0.16)
    mp = MeshParts()
    _box(mp, (w, d, 0.022), (0, 0, 0.011), color)
    keys = _shade(color, 0.6) if np.mean(color) > 0.5 else _shade(color, 2.5)
    _box(mp, (w - 0.03, d - 0.03, 0.004), (0, 0, 0.024), keys)
    return _Prop(mp, (w, d, 0.026))


def _p_mug(rng: np.random.Generator, color: Any) -> _Prop:
    r, h = rng.uniform(0.035, 0.045), rng.uniform(0.08, 0.11)
    mp = MeshParts()
    _cylinder(mp, r, h, color, (0, 0, 0), 12)
    _box(mp, (0.012, 0.03, h * 0.6), (r + 0.012, 0, h * 0.5), color)
    return _Prop(mp, (2 * r + 0.04, 2 * r, h), roughness=0.4)


def _p_bottle(rng: np.random.Generator, color: Any) -> _Prop:
    r, h = rng.uniform(0.03, 0.045), rng.uniform(0.16, 0.26)
    mp = MeshParts()
    v, f = revolve(np.array([0, 0, 0.7 * h, 0.82 * h, h, h]), np.array([0, r, r, 0.4 * r, 0.35 * r, 0]), 12)
    mp.add(v, f, color)
    _cylinder(mp, 0.4 * r, 0.025, _bright(rng), (0, 0, h - 0.005), 8)
    return _Prop(mp, (2 * r, 2 * r, h + 0.02), roughness=0.3)


def _p_book(rng: np.random.Generator, color: Any) -> _Prop:
    w, d, t = rng.uniform(0.15, 0.25), rng.uniform(0.2, 0.3), rng.uniform(0.02, 0.05)
    mp = MeshParts()
    _box(mp, (w, d, t), (0, 0, t / 2), color)
    _box(mp, (w - 0.01, d - 0.015, t - 0.006), (0.006, 0, t / 2), (0.95, 0.93, 0.88))
    return _Prop(mp, (w + 0.01, d, t))


def _p_books(rng: np.random.Generator, color: Any) -> _Prop:
    n = int(rng.integers(3, 9))
    widths = rng.uniform(0.02, 0.05, n)
    heights = rng.uniform(0.17, 0.3, n)
    depth = rng.uniform(0.15, 0.22)
    mp = MeshParts()
    x = -widths.sum() / 2
    for wi, hi in zip(widths, heights):
        c = _bright(rng) if rng.random() < 0.6 else _shade(color, rng.uniform(0.6, 1.2))
        _box(mp, (wi - 0.002, depth, hi), (x + wi / 2, 0, hi / 2), c)
        x += wi
    return _Prop(mp, (float(widths.sum()), depth, float(heights.max())))


def _p_box(rng: np.random.Generator, color: Any) -> _Prop:
    e = rng.uniform(0.12, 0.4, 3)
    e[2] = min(e[2], 0.35)
    mp = MeshParts()
    _box(mp, tuple(e), (0, 0, e[2] / 2), color)
    if rng.random() < 0.5:  # a label
        _box(mp, (e[0] * 0.5, 0.003, e[2] * 0.3), (0, e[1] / 2 + 0.0015, e[2] * 0.55), (0.95, 0.95, 0.92))
    return _Prop(mp, (float(e[0]), float(e[1]), float(e[2])))


def _p_vase(rng: np.random.Generator, color: Any) -> _Prop:
    r, h = rng.uniform(0.05, 0.09), rng.uniform(0.18, 0.35)
    mp = MeshParts()
    z = np.array([0, 0, 0.3, 0.75, 0.95, 1.0, 1.0]) * h
    rr = np.array([0, 0.7, 1.0, 0.55, 0.5, 0.6, 0]) * r
    v, f = revolve(z, rr, 14)
    mp.add(v, f, color)
    top = h
    if rng.random() < 0.6:
        for _ in range(int(rng.integers(2, 5))):
            v, f = ellipsoid((0.03, 0.03, 0.03), 4, 6)
            zc = h + rng.uniform(0.05, 0.18)
            mp.add(v + [rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), zc], f, _bright(rng))
            top = max(top, zc + 0.03)
    return _Prop(mp, (2 * r + 0.06, 2 * r + 0.06, float(top)), roughness=0.3)


def _p_desk_lamp(rng: np.random.Generator, color: Any) -> _Prop:
    mp = MeshParts()
    _cylinder(mp, 0.07, 0.02, color, (0, 0, 0), 12)
    a = np.deg2rad(rng.uniform(10.0, 30.0))
    R, _ = _between(np.zeros(3), np.array([0.0, np.sin(a), np.cos(a)]))
    _cylinder(mp, 0.01, 0.35, color, (0, 0, 0.02), 6, R)
    top = np.array([0.0, 0.35 * np.sin(a), 0.02 + 0.35 * np.cos(a)])
    _cylinder(
        mp,
        0.07,
        0.1,
        _shade(color, 1.1),
        tuple(top + [0, 0.02, -0.06]),
        12,
        rot_x(np.deg2rad(-120)),
        r_top=0.03,
    )
    return _Prop(mp, (0.16, 0.3, float(top[2] + 0.05)))


def _p_flask(rng: np.random.Generator, color: Any) -> _Prop:
    r, h = rng.uniform(0.045, 0.07), rng.uniform(0.14, 0.24)
    mp = MeshParts()
    z = np.array([0, 0, 0.05, 0.55, 0.7, 1.0, 1.0]) * h
    rr = np.array([0, r, r, 0.3 * r, 0.25 * r, 0.25 * r, 0])
    v, f = revolve(z, rr, 14)
    mp.add(v, f, color)
    if rng.random() < 0.7:  # liquid
        v, f = revolve(np.array([0.003, 0.003, 0.3 * h, 0.3 * h]), np.array([0, 0.95 * r, 0.75 * r, 0]), 14)
        mp.add(v, f, _bright(rng))
    return _Prop(mp, (2 * r, 2 * r, h), roughness=0.15)


def _p_tv(rng: np.random.Generator, color: Any, wall: bool = False) -> _Prop:
    w = rng.uniform(0.9, 1.4)
    h = w * 0.5625
    mp = MeshParts()
    screen = _bright(rng) if rng.random() < 0.5 else (0.02, 0.02, 0.03)
    if wall:
        _box(mp, (w, 0.05, h), (0, 0.025, 0), color)
        _box(mp, (w - 0.03, 0.004, h - 0.03), (0, 0.051, 0), screen)
        return _Prop(mp, (w, 0.06, h), roughness=0.3)
    _box(mp, (0.3, 0.2, 0.02), (0, 0, 0.01), color)
    _box(mp, (0.06, 0.04, 0.12), (0, -0.02, 0.07), color)
    _box(mp, (w, 0.05, h), (0, 0, 0.1 + h / 2), color)
    _box(mp, (w - 0.03, 0.004, h - 0.03), (0, 0.026, 0.1 + h / 2), screen)
    return _Prop(mp, (w, 0.22, 0.1 + h), roughness=0.3)


def _p_robot_arm(rng: np.random.Generator, color: Any) -> _Prop:
    """A 4-joint industrial arm: base, shoulder, elbow, wrist and a two-finger gripper, in a
    random configuration."""
    grey = (0.25, 0.25, 0.27)
    mp = MeshParts()
    _cylinder(mp, 0.11, 0.06, grey, (0, 0, 0), 16)
    _cylinder(mp, 0.075, 0.14, color, (0, 0, 0.06), 14)
    q1 = rng.uniform(-np.pi, np.pi)
    q2, q3, q4 = (
        np.deg2rad(rng.uniform(-40, 50)),
        np.deg2rad(rng.uniform(30, 120)),
        np.deg2rad(rng.uniform(-60, 60)),
    )
    Rb = rot_z(q1)
    shoulder = np.array([0.0, 0.0, 0.22])
    l1, l2, l3 = rng.uniform(0.28, 0.38), rng.uniform(0.24, 0.32), 0.08
    d1 = Rb @ (rot_x(-q2) @ np.array([0.0, 0.0, 1.0]))
    elbow = shoulder + l1 * d1
    d2 = Rb @ (rot_x(-(q2 + q3)) @ np.array([0.0, 0.0, 1.0]))
    wrist = elbow + l2 * d2
    d3 = Rb @ (rot_x(-(q2 + q3 + q4)) @ np.array([0.0, 0.0, 1.0]))
    tool = wrist + l3 * d3
    v, f = ellipsoid((0.07, 0.07, 0.07), 6, 10)
    mp.add(v + shoulder, f, grey)
    for a, b, rad in ((shoulder, elbow, 0.05), (elbow, wrist, 0.04), (wrist, tool, 0.035)):
        R, L = _between(a, b)
        _cylinder(mp, rad, L, color, tuple(a), 12, R)
    for p in (elbow, wrist):
        mp.add(ellipsoid((0.05, 0.05, 0.05), 5, 8)[0] + p, ellipsoid((0.05, 0.05, 0.05), 5, 8)[1], grey)
    R, _ = _between(wrist, tool)
    side = R[:, 0]
    for s in (-1.0, 1.0):
        _box(mp, (0.015, 0.03, 0.07), tuple(tool + s * 0.025 * side + 0.035 * d3), grey, R)
    top = float(max(shoulder[2], elbow[2], wrist[2], tool[2]) + 0.08)
    return _Prop(mp, (0.3, 0.3, top), roughness=0.4, metallic=0.4)


def _p_poster(rng: np.random.Generator, color: Any) -> _Prop:
    w, h = rng.uniform(0.4, 0.8), rng.uniform(0.5, 1.0)
    mp = MeshParts()
    nu, nv = int(rng.integers(2, 6)), int(rng.integers(2, 7))
    pal = [_bright(rng) for _ in range(3)] + [(0.95, 0.95, 0.92)]
    _grid_panel(
        mp,
        np.array([-w / 2, 0.006, -h / 2]),
        np.array([w, 0, 0]),
        np.array([0, 0, h]),
        np.linspace(0, 1, nu + 1),
        np.linspace(0, 1, nv + 1),
        _blocks_image(rng, nu, nv, pal),
    )
    _box(mp, (w, 0.005, h), (0, 0.0025, 0), pal[-1])
    return _Prop(mp, (w, 0.007, h))


def _p_picture(rng: np.random.Generator, color: Any) -> _Prop:
    w, h = rng.uniform(0.3, 0.9), rng.uniform(0.3, 0.7)
    fr = rng.uniform(0.02, 0.05)
    mp = MeshParts()
    frame_c = _rgb(rng, WOOD + ((0.1, 0.1, 0.1), (0.85, 0.8, 0.6)), 0.05)
    _box(mp, (w, 0.025, h), (0, 0.0125, 0), frame_c)
    nu, nv = int(rng.integers(2, 5)), int(rng.integers(2, 5))
    pal = [_bright(rng) for _ in range(3)] + [_rgb(rng, ((0.4, 0.55, 0.75), (0.3, 0.5, 0.25)), 0.1)]
    _grid_panel(
        mp,
        np.array([-w / 2 + fr, 0.026, -h / 2 + fr]),
        np.array([w - 2 * fr, 0, 0]),
        np.array([0, 0, h - 2 * fr]),
        np.linspace(0, 1, nu + 1),
        np.linspace(0, 1, nv + 1),
        _blocks_image(rng, nu, nv, pal),
    )
    return _Prop(mp, (w, 0.03, h))


def _p_clock(rng: np.random.Generator, color: Any) -> _Prop:
    r = rng.uniform(0.12, 0.18)
    mp = MeshParts()
    Ry = rot_x(-np.pi / 2)  # +z -> +y
    _cylinder(
        mp, r, 0.04, (0.15, 0.15, 0.15) if rng.random() < 0.5 else _rgb(rng, WOOD, 0.05), (0, 0, 0), 20, Ry
    )
    _cylinder(mp, r * 0.9, 0.003, color, (0, 0.04, 0), 20, Ry)
    for ang, L in ((rng.uniform(0, 2 * np.pi), 0.55 * r), (rng.uniform(0, 2 * np.pi), 0.8 * r)):
        R = rot_y(ang)
        _box(mp, (0.008, 0.003, L), tuple(R @ [0, 0, L / 2] + [0, 0.045, 0]), (0.05, 0.05, 0.05), R)
    return _Prop(mp, (2 * r, 0.05, 2 * r))


def _p_whiteboard(rng: np.random.Generator, color: Any) -> _Prop:
    w, h = rng.uniform(1.2, 1.9), rng.uniform(0.85, 1.2)
    mp = MeshParts()
    _box(mp, (w, 0.02, h), (0, 0.01, 0), (0.7, 0.7, 0.72))
    _box(mp, (w - 0.04, 0.004, h - 0.04), (0, 0.022, 0), color)
    for _ in range(int(rng.integers(2, 7))):  # marker strokes
        L = rng.uniform(0.1, 0.5)
        R = rot_y(rng.uniform(-0.3, 0.3))
        c = _rgb(rng, ((0.1, 0.1, 0.6), (0.7, 0.1, 0.1), (0.1, 0.1, 0.1), (0.1, 0.5, 0.1)), 0.05)
        _box(
            mp,
            (L, 0.002, 0.008),
            (rng.uniform(-w / 2 + 0.3, w / 2 - 0.3), 0.025, rng.uniform(-h / 2 + 0.1, h / 2 - 0.1)),
            c,
            R,
        )
    _box(mp, (w * 0.6, 0.06, 0.02), (0, 0.03, -h / 2 - 0.01), (0.7, 0.7, 0.72))
    return _Prop(mp, (w, 0.06, h + 0.02), roughness=0.3)


def _p_window(rng: np.random.Generator, color: Any) -> _Prop:
    w, h = rng.uniform(0.9, 1.6), rng.uniform(1.0, 1.4)
    mp = MeshParts()
    frame_c = _rgb(rng, ((0.95, 0.95, 0.95), (0.3, 0.3, 0.32), (0.55, 0.38, 0.22)), 0.03)
    _box(mp, (w, 0.04, h), (0, 0.005, 0), frame_c)
    sky = _shade(color, rng.uniform(0.9, 1.1))
    n = int(rng.integers(1, 3))
    pw = (w - 0.06 * (n + 1)) / n
    for i in range(n):
        _box(mp, (pw, 0.004, h - 0.12), (-w / 2 + 0.06 + pw / 2 + i * (pw + 0.06), 0.027, 0), sky)
    return _Prop(mp, (w, 0.05, h), roughness=0.1)


# name -> (builder, default palette, mounting) with mounting "floor", "surface" or "wall"
_BUILDERS: dict[str, Callable[[np.random.Generator, Any], _Prop]] = {
    "desk": _p_desk,
    "bench": _p_bench,
    "table": _p_table,
    "coffee_table": lambda r, c: _p_table(r, c, low=True),
    "shelf": _p_shelf,
    "cabinet": _p_cabinet,
    "sofa": _p_sofa,
    "armchair": lambda r, c: _p_sofa(r, c, single=True),
    "chair": _p_chair,
    "plant": _p_plant,
    "floor_lamp": _p_floor_lamp,
    "monitor": _p_monitor,
    "laptop": _p_laptop,
    "keyboard": _p_keyboard,
    "mug": _p_mug,
    "bottle": _p_bottle,
    "book": _p_book,
    "books": _p_books,
    "box": _p_box,
    "vase": _p_vase,
    "desk_lamp": _p_desk_lamp,
    "flask": _p_flask,
    "plant_small": lambda r, c: _p_plant(r, c, small=True),
    "tv": _p_tv,
    "tv_wall": lambda r, c: _p_tv(r, c, wall=True),
    "robot_arm": _p_robot_arm,
    "poster": _p_poster,
    "picture": _p_picture,
    "clock": _p_clock,
    "whiteboard": _p_whiteboard,
    "window": _p_window,
}
assert set(FURNITURE_KINDS) | set(OBJECT_KINDS) <= set(_BUILDERS), "a spec kind has no builder"
# Orientable objects face the front of their surface; the others get a random heading.
_ORIENTED = {"monitor", "laptop", "keyboard", "tv", "robot_arm", "books", "desk_lamp"}
# Centre heights (metres) of wall-mounted objects.
_WALL_Z = {
    "poster": (1.3, 1.8),
    "picture": (1.3, 1.8),
    "clock": (1.7, 2.1),
    "whiteboard": (1.3, 1.55),
    "window": (1.35, 1.6),
    "tv": (1.2, 1.6),
}


def _prop_palette(kind: str, item: ItemSpec) -> tuple[tuple[float, float, float], ...]:
    if item.colors:
        return item.colors
    return DEFAULT_PALETTES.get(kind, ())


# =========================================================================== layout


@dataclass(frozen=True)
class Seat:
    """A place to sit in a layout. name: the seat's furniture object; hip_xy: (2,) world plan
    point under the hip joints; yaw: the sitter's heading (radians, 0 faces +y); height: seat
    surface, metres; recline_deg: backrest lean; kind: "chair", "sofa", "armchair";
    desk: for a chair at a desk, (front_center (3,) top of the desk's front edge in front
    of the chair, into (3,) horizontal unit vector towards the desk, top_z); exclude: the
    furniture footprints a sitter may overlap (the seat, its desk)."""

    name: str
    hip_xy: np.ndarray
    yaw: float
    height: float
    recline_deg: float
    kind: str
    desk: tuple[np.ndarray, np.ndarray, float] | None
    exclude: frozenset[str]


@dataclass(frozen=True)
class Candidates:
    """Candidate gaze targets of a layout, all visible from the camera and inside the image.

    names: target-candidate object names; points / normals: (N, 3) world surface points and
    unit normals; obj: (N,) index into ``names``; front: (N, 2) horizontal unit direction
    from which a person approaches the point (its face normal, or the front of the
    furniture it stands on); edge: (N,) metres from the point to the furniture's front edge
    along ``front`` (0 for points on vertical faces).
    """

    names: tuple[str, ...]
    points: np.ndarray
    normals: np.ndarray
    obj: np.ndarray
    front: np.ndarray
    edge: np.ndarray


@dataclass(frozen=True)
class Layout:
    """Everything a scene's frames share (built from ``scene_rng`` only).

    room: (width, depth, height) metres; camera: the scene's camera; objects: structure,
    furniture and objects (instance ids 1..len); occluders: their visibility proxies;
    footprints: (F, 4) plan rectangles [xmin, ymin, xmax, ymax] of furniture, with
    footprint_names; area_center (2,), area_axes (2, 2) rows (lateral, forward) unit
    vectors, area_half (2,) metres: the persons' area; seats; candidates; sun: (direction
    (3,), intensity, kelvin); points: ((position (3,), intensity, kelvin), ...); ambient;
    factors: the layout's factor levels (JSON-serialisable).
    """

    spec_name: str
    room: tuple[float, float, float]
    camera: Camera
    objects: tuple[SceneObject, ...]
    occluders: OccluderSet
    footprints: np.ndarray
    footprint_names: tuple[str, ...]
    area_center: np.ndarray
    area_axes: np.ndarray
    area_half: np.ndarray
    seats: tuple[Seat, ...]
    candidates: Candidates
    sun: tuple[np.ndarray, float, float]
    points: tuple[tuple[np.ndarray, float, float], ...]
    ambient: float
    factors: dict[str, Any]

    @property
    def cam_pos(self) -> np.ndarray:
        return self.camera.world_from_cam[:3, 3]


def _uniform(rng: np.random.Generator, r: tuple[float, float]) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def _draw_weighted(
    rng: np.random.Generator, weights: tuple[tuple[str, float], ...], allowed: set[str] | None = None
) -> str | None:
    names = [n for n, w in weights if w > 0 and (allowed is None or n in allowed)]
    if not names:
        return None
    w = np.array([dict(weights)[n] for n in names], dtype=np.float64)
    return names[int(rng.choice(len(names), p=w / w.sum()))]


def _in_image(uv: np.ndarray, K: Intrinsics, margin: float) -> np.ndarray:
    uv = np.atleast_2d(uv)
    return (
        np.all(np.isfinite(uv), axis=-1)
        & (uv[:, 0] >= margin)
        & (uv[:, 0] <= K.width - 1 - margin)
        & (uv[:, 1] >= margin)
        & (uv[:, 1] <= K.height - 1 - margin)
    )


def _camera_pose(pos: np.ndarray, yaw: float, tilt: float) -> np.ndarray:
    f = np.array([np.sin(yaw), np.cos(yaw), 0.0])
    d = np.cos(tilt) * f + np.array([0.0, 0.0, -np.sin(tilt)])
    return look_at(pos, pos + d)


def _rect_of(xy: np.ndarray, yaw: float, w: float, d: float) -> np.ndarray:
    c, s = abs(np.cos(yaw)), abs(np.sin(yaw))
    hx, hy = 0.5 * (c * w + s * d), 0.5 * (s * w + c * d)
    return np.array([xy[0] - hx, xy[1] - hy, xy[0] + hx, xy[1] + hy])


def _rects_overlap(a: np.ndarray, rects: np.ndarray, gap: float) -> bool:
    if len(rects) == 0:
        return False
    r = np.asarray(rects)
    return bool(
        np.any(
            (a[0] < r[:, 2] + gap) & (a[2] > r[:, 0] - gap) & (a[1] < r[:, 3] + gap) & (a[3] > r[:, 1] - gap)
        )
    )


def _circle_rect_distance(c: np.ndarray, rects: np.ndarray) -> np.ndarray:
    """(F,) distance from plan point ``c`` (2,) to each rectangle (F, 4) (0 inside)."""
    dx = np.maximum(np.maximum(rects[:, 0] - c[0], 0.0), c[0] - rects[:, 2])
    dy = np.maximum(np.maximum(rects[:, 1] - c[1], 0.0), c[1] - rects[:, 3])
    return np.hypot(dx, dy)


def _transform(yaw: float, pos: tuple[float, float, float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot_z(yaw)
    T[:3, 3] = pos
    return T


def _plan_dir(yaw: float) -> np.ndarray:
    """Horizontal unit vector of local +y after a yaw."""
    return np.array([-np.sin(yaw), np.cos(yaw)])


@dataclass
class _Item:
    """A placed layout mesh before it becomes a SceneObject."""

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


@dataclass
class _Surf:
    kind: str
    owner: str
    T: np.ndarray  # (4, 4) surface frame: origin at the rectangle centre on the top
    half: tuple[float, float]
    clearance: float
    front: np.ndarray
    placed: list[tuple[float, float, float]] = field(default_factory=list)  # local (x, y, radius)


class _LayoutBuilder:
    """Mutable state while a layout is furnished (one use, inside :func:`_build_layout`)."""

    def __init__(
        self,
        spec: SceneSpec,
        rng: np.random.Generator,
        W: float,
        D: float,
        Hc: float,
        gap: float,
        area_center: np.ndarray,
    ):
        self.spec, self.rng = spec, rng
        self.W, self.D, self.Hc, self.gap = W, D, Hc, gap
        self.area_center = area_center
        self.items: list[_Item] = []
        self.rects: list[np.ndarray] = []
        self.rect_names: list[str] = []
        self.surfaces: list[_Surf] = []
        self.wall_rects: dict[str, list[tuple[float, float, float, float]]] = {
            "back": [],
            "left": [],
            "right": [],
        }
        self.seats: list[Seat] = []
        self.item_factors: list[dict[str, Any]] = []
        self.counts: dict[str, int] = {}
        self.side_min = gap + 1.3  # side-wall items start this far into the room

    def name(self, kind: str) -> str:
        k = self.counts.get(kind, 0)
        self.counts[kind] = k + 1
        return f"{kind}_{k}"

    def add_prop(
        self,
        kind: str,
        prop: _Prop,
        T: np.ndarray,
        category: str,
        target: bool,
        front: np.ndarray,
        edge_point: np.ndarray | None,
        color: Any = None,
    ) -> str:
        """Place ``prop`` with the (4, 4) transform ``T``; returns its object name and records
        its factor levels (position, heading, size, main colour)."""
        v, f, c = prop.mesh.arrays()
        name = self.name(kind)
        self.item_factors.append(
            {
                "name": name,
                "position": [round(float(x), 4) for x in T[:3, 3]],
                "yaw_deg": round(float(np.degrees(np.arctan2(T[1, 0], T[0, 0]))), 3),
                "size": [round(float(x), 4) for x in prop.size],
                "color": [round(float(x), 4) for x in color] if color is not None else None,
            }
        )
        self.items.append(
            _Item(
                name,
                category,
                v @ T[:3, :3].T + T[:3, 3],
                f,
                c,
                target,
                prop.roughness,
                prop.metallic,
                front,
                edge_point,
            )
        )
        return name

    # ----------------------------------------------------------------- furniture

    def _wall_slot(self, wall: str, w: float, d: float) -> tuple[float, float, float, float] | None:
        """(x, y, yaw, along) for an item of width w / depth d against ``wall``, or None."""
        rng = self.rng
        if wall == "back":
            lo, hi = w / 2 + 0.02, self.W - w / 2 - 0.02
            if lo > hi:
                return None
            a = rng.uniform(lo, hi)
            return a, self.D - d / 2 - 0.01, np.pi, a
        lo, hi = self.side_min + w / 2, self.D - w / 2 - 0.02
        if lo > hi:
            return None
        a = rng.uniform(lo, hi)
        if wall == "left":
            return d / 2 + 0.01, a, -np.pi / 2, a
        return self.W - d / 2 - 0.01, a, np.pi / 2, a

    def place_furniture(self, item: ItemSpec) -> None:
        rng = self.rng
        palette = _prop_palette(item.kind, item)
        color = _rgb(rng, palette, 0.06) if palette else _bright(rng)
        prop = _BUILDERS[item.kind](rng, color)
        w, d, h = prop.size
        for _ in range(20):
            where = item.where[int(rng.integers(len(item.where)))]
            if where == "floor":
                yaw = (
                    float(rng.uniform(-np.pi, np.pi))
                    if item.kind in ("chair", "armchair", "plant", "floor_lamp")
                    else float(rng.integers(4)) * np.pi / 2
                )
                probe = _rect_of(np.zeros(2), yaw, w, d)
                hx, hy = probe[2], probe[3]
                xlo, xhi = 0.3 + hx, self.W - 0.3 - hx
                ylo, yhi = self.gap + 1.2 + hy, self.D - 0.3 - hy
                if xlo > xhi or ylo > yhi:
                    continue
                xy = np.array([rng.uniform(xlo, xhi), rng.uniform(ylo, yhi)])
                rect = _rect_of(xy, yaw, w, d)
                if _circle_rect_distance(self.area_center, rect[None])[0] < 0.7:
                    continue
                wall, along = None, 0.0
            else:
                slot = self._wall_slot(where, w, d)
                if slot is None:
                    continue
                x, y, yaw, along = slot
                xy = np.array([x, y])
                rect = _rect_of(xy, yaw, w, d)
                wall = where
            if _rects_overlap(rect, np.array(self.rects).reshape(-1, 4), 0.05):
                continue
            if wall is not None and any(
                a0 < along + w / 2 and a1 > along - w / 2 and z0 < h
                for a0, a1, z0, z1 in self.wall_rects[wall]
            ):
                continue
            break
        else:
            log.debug("layout: no room for a %s", item.kind)
            return
        T = _transform(yaw, (xy[0], xy[1], 0.0))
        front = _plan_dir(yaw)
        edge = xy + front * d / 2
        name = self.add_prop(item.kind, prop, T, "furniture", item.target, front, edge, color)
        self.rects.append(rect)
        self.rect_names.append(name)
        if wall is not None:
            self.wall_rects[wall].append((along - w / 2, along + w / 2, 0.0, h))
        for kind, cx, cy, hx, hy, z, clearance in prop.surfaces:
            Ts = T @ _transform(0.0, (cx, cy, z))
            self.surfaces.append(_Surf(kind, name, Ts, (hx, hy), clearance, front))
        for hx_, hy_, sz, recline, skind in prop.seats:
            hip = (T @ [hx_, hy_, 0.0, 1.0])[:2]
            self.seats.append(Seat(name, hip, yaw, sz, recline, skind, None, frozenset({name})))
        if item.chair > 0 and rng.random() < item.chair:
            self._desk_chair(name, T, w, d, h, yaw)

    def _desk_chair(self, desk: str, T: np.ndarray, w: float, d: float, h: float, yaw: float) -> None:
        rng = self.rng
        u = rng.uniform(-(w / 2 - 0.3), w / 2 - 0.3) if w > 0.6 else 0.0
        local = np.array([u, d / 2 + rng.uniform(0.16, 0.24), 0.0, 1.0])
        xy = (T @ local)[:2]
        cyaw = yaw + np.pi + rng.uniform(-0.15, 0.15)
        seat_h = float(np.clip(h - rng.uniform(0.26, 0.3), 0.42, 0.62))
        color = _rgb(rng, DEFAULT_PALETTES["chair"], 0.06)
        prop = _p_chair(rng, color, seat_h)
        rect = _rect_of(xy, cyaw, 0.45, 0.45)
        others = [r for r, n in zip(self.rects, self.rect_names) if n != desk]  # it may tuck under its desk
        if _rects_overlap(rect, np.array(others).reshape(-1, 4), 0.02):
            return
        if not (
            0.25 < rect[0]
            and rect[2] < self.W - 0.25
            and rect[1] > self.gap + 0.8
            and rect[3] < self.D - 0.25
        ):
            return
        Tc = _transform(cyaw, (xy[0], xy[1], 0.0))
        name = self.add_prop("chair", prop, Tc, "furniture", False, _plan_dir(cyaw), None, color)
        self.rects.append(rect)
        self.rect_names.append(name)
        hx_, hy_, sz, recline, _ = prop.seats[0]
        hip = (Tc @ [hx_, hy_ - 0.03, 0.0, 1.0])[:2]
        front_center = (T @ np.array([u, d / 2, h, 1.0]))[:3]
        into = np.array([*(-_plan_dir(yaw)), 0.0])
        self.seats.append(
            Seat(
                name,
                hip,
                float(cyaw),
                sz,
                recline,
                "desk_chair",
                (front_center, into, float(h)),
                frozenset({name, desk}),
            )
        )

    # ----------------------------------------------------------------- objects

    def place_object(self, item: ItemSpec) -> None:
        rng = self.rng
        palette = _prop_palette(item.kind, item)
        color = _rgb(rng, palette, 0.06) if palette else _bright(rng)
        wall_ok = "wall" in item.where
        surf_kinds = [w for w in item.where if w != "wall"]
        surfaces = [s for s in self.surfaces if s.kind in surf_kinds]
        options = (["wall"] if wall_ok else []) + (["surface"] if surfaces else [])
        if not options:
            log.debug("layout: nowhere to put a %s", item.kind)
            return
        mode = options[int(rng.integers(len(options)))]
        if mode == "wall":
            self._place_on_wall(item, color)
        else:
            self._place_on_surface(item, color, surfaces)

    def _place_on_surface(self, item: ItemSpec, color: Any, surfaces: list[_Surf]) -> None:
        rng = self.rng
        prop = _BUILDERS[item.kind](rng, color)
        w, d, h = prop.size
        fits = [s for s in surfaces if s.clearance >= h]
        if not fits:
            return
        for _ in range(15):
            s = fits[int(rng.integers(len(fits)))]
            hx, hy = s.half
            oriented = item.kind in _ORIENTED
            if oriented:
                rel_yaw = float(rng.uniform(-0.25, 0.25))
                ex, ey = w / 2, d / 2
            else:
                rel_yaw = float(rng.uniform(-np.pi, np.pi))
                ex = ey = 0.5 * float(np.hypot(w, d))
            if ex > hx or ey > hy:
                continue
            x = rng.uniform(-hx + ex, hx - ex)
            if item.kind in ("monitor", "tv", "desk_lamp", "robot_arm"):
                y = rng.uniform(-hy + ey, -hy + ey + 0.4 * (2 * hy - 2 * ey))
            elif item.kind in ("keyboard", "laptop"):
                y = rng.uniform(hy - ey - 0.5 * (2 * hy - 2 * ey), hy - ey)
            else:
                y = rng.uniform(-hy + ey, hy - ey)
            r = 0.5 * float(np.hypot(w, d))
            if any(np.hypot(x - px, y - py) < r + pr + 0.01 for px, py, pr in s.placed):
                continue
            s.placed.append((x, y, r))
            T = s.T @ _transform(rel_yaw, (x, y, 0.0))
            owner_T = s.T
            edge = (owner_T @ np.array([0.0, hy, 0.0, 1.0]))[:2]
            self.add_prop(item.kind, prop, T, "object", item.target, s.front, edge, color)
            return

    def _place_on_wall(self, item: ItemSpec, color: Any) -> None:
        rng = self.rng
        kind = "tv_wall" if item.kind == "tv" else item.kind
        prop = _BUILDERS[kind](rng, color)
        w, _, h = prop.size
        zr = _WALL_Z.get(item.kind, (1.3, 1.8))
        side_len = max(self.D - self.side_min, 0.0)
        walls, lens = ["back", "left", "right"], np.array([self.W, side_len, side_len])
        if lens.sum() <= 0:
            return
        for _ in range(15):
            wall = walls[int(rng.choice(3, p=lens / lens.sum()))]
            zc = rng.uniform(*zr)
            zc = min(zc, self.Hc - 0.08 - h / 2)
            if wall == "back":
                lo, hi = w / 2 + 0.05, self.W - w / 2 - 0.05
            else:
                lo, hi = self.side_min + w / 2, self.D - w / 2 - 0.05
            if lo > hi:
                continue
            a = rng.uniform(lo, hi)
            z0, z1 = zc - h / 2, zc + h / 2
            if any(
                a0 < a + w / 2 + 0.05 and a1 > a - w / 2 - 0.05 and r0 < z1 + 0.05 and r1 > z0 - 0.05
                for a0, a1, r0, r1 in self.wall_rects[wall]
            ):
                continue
            if wall == "back":
                pos, yaw = (a, self.D - 0.002, zc), np.pi
            elif wall == "left":
                pos, yaw = (0.002, a, zc), -np.pi / 2
            else:
                pos, yaw = (self.W - 0.002, a, zc), np.pi / 2
            self.wall_rects[wall].append((a - w / 2, a + w / 2, z0, z1))
            front = _plan_dir(yaw)
            self.add_prop(
                item.kind, prop, _transform(yaw, pos), "object", item.target, front, np.array(pos[:2]), color
            )
            return

    # ----------------------------------------------------------------- room

    def structure(self) -> dict[str, Any]:
        """Floor, ceiling and four walls, coloured and patterned; returns their factors."""
        rng, room = self.rng, self.spec.room
        W, D, Hc = self.W, self.D, self.Hc
        wall_c = _rgb(rng, room.wall_colors, room.color_jitter)
        wall2 = (
            _shade(wall_c, rng.uniform(0.75, 0.9))
            if rng.random() < 0.6
            else _rgb(rng, room.wall_colors, room.color_jitter)
        )
        floor_c = _rgb(rng, room.floor_colors, room.color_jitter)
        floor2 = _shade(floor_c, rng.uniform(0.6, 0.85))
        ceil_c = _rgb(rng, room.ceiling_colors, room.color_jitter)
        wp = _draw_weighted(rng, room.wall_patterns) or "plain"
        fp = _draw_weighted(rng, room.floor_patterns) or "plain"
        stripe = float(rng.uniform(0.08, 0.3))
        wainscot = float(rng.uniform(0.8, 1.1))
        tile = float(rng.uniform(0.2, 0.4))
        ftile = float(rng.uniform(0.3, 0.6))
        plank = float(rng.uniform(0.1, 0.25))

        def wall_cells(length: float, height: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            if wp == "stripes":
                nu = max(1, round(length / stripe))
                ub, vb = np.linspace(0, 1, nu + 1), np.array([0.0, 1.0])
                cols = np.array([_u8(wall_c if i % 2 == 0 else wall2) for i in range(nu)])[None]
            elif wp == "panels":
                ub, vb = np.array([0.0, 1.0]), np.array([0.0, wainscot / height, 1.0])
                cols = np.array([[_u8(wall2)], [_u8(wall_c)]])
            elif wp == "tiles":
                nu, nv = max(1, round(length / tile)), max(1, round(height / tile))
                ub, vb = np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1)
                k = 1.0 + 0.04 * rng.standard_normal((nv, nu, 1))
                cols = np.concatenate(
                    [np.clip(np.array(wall_c) * k * 255, 0, 255), np.full((nv, nu, 1), 255)], -1
                )
                cols = cols.astype(np.uint8)
            else:
                ub, vb = np.array([0.0, 1.0]), np.array([0.0, 1.0])
                cols = np.array([[_u8(wall_c)]])
            return ub, vb, cols

        walls = {
            "wall_back": (np.array([0.0, D, 0.0]), np.array([W, 0.0, 0.0]), W, room.wall_targets),
            "wall_left": (np.array([0.0, 0.0, 0.0]), np.array([0.0, D, 0.0]), D, room.wall_targets),
            "wall_right": (np.array([W, D, 0.0]), np.array([0.0, -D, 0.0]), D, room.wall_targets),
            "wall_front": (np.array([W, 0.0, 0.0]), np.array([-W, 0.0, 0.0]), W, False),
        }
        up = np.array([0.0, 0.0, Hc])
        for name, (origin, u, length, target) in walls.items():
            mp = MeshParts()
            ub, vb, cols = wall_cells(length, Hc)
            _grid_panel(mp, origin, u, up, ub, vb, cols)
            v, f, c = mp.arrays()
            n = np.cross(u, up)
            n2 = n[:2] / np.linalg.norm(n[:2])
            proxy_v = np.array([origin, origin + u, origin + u + up, origin + up])
            self.items.append(
                _Item(
                    name,
                    "structure",
                    v,
                    f,
                    c,
                    target,
                    0.9,
                    0.0,
                    n2,
                    None,
                    (proxy_v, np.array([[0, 1, 2], [0, 2, 3]])),
                )
            )
        # floor
        mp = MeshParts()
        if fp == "checks":
            nu, nv = max(1, round(W / ftile)), max(1, round(D / ftile))
            cols = np.array(
                [[_u8(floor_c if (i + j) % 2 == 0 else floor2) for i in range(nu)] for j in range(nv)]
            )
        elif fp == "planks":
            nu, nv = max(1, round(W / plank)), max(1, round(D / rng.uniform(1.0, 2.0)))
            k = 1.0 + 0.08 * rng.standard_normal((nv, nu, 1))
            cols = np.concatenate(
                [np.clip(np.array(floor_c) * k * 255, 0, 255), np.full((nv, nu, 1), 255)], -1
            )
        elif fp == "carpet":
            nu, nv = max(1, round(W / 0.5)), max(1, round(D / 0.5))
            k = 1.0 + 0.03 * rng.standard_normal((nv, nu, 1))
            cols = np.concatenate(
                [np.clip(np.array(floor_c) * k * 255, 0, 255), np.full((nv, nu, 1), 255)], -1
            )
        else:
            nu = nv = 1
            cols = np.array([[_u8(floor_c)]])
        _grid_panel(
            mp,
            np.zeros(3),
            np.array([W, 0.0, 0.0]),
            np.array([0.0, D, 0.0]),
            np.linspace(0, 1, nu + 1),
            np.linspace(0, 1, nv + 1),
            cols.astype(np.uint8),
        )
        v, f, c = mp.arrays()
        fv = np.array([[0, 0, 0], [W, 0, 0], [W, D, 0], [0, D, 0]], dtype=np.float64)
        self.items.append(
            _Item(
                "floor",
                "structure",
                v,
                f,
                c,
                False,
                0.85,
                0.0,
                None,
                None,
                (fv, np.array([[0, 1, 2], [0, 2, 3]])),
            )
        )
        if room.ceiling:
            mp = MeshParts()
            _grid_panel(
                mp,
                np.array([0.0, 0.0, Hc]),
                np.array([0.0, D, 0.0]),
                np.array([W, 0.0, 0.0]),
                np.array([0.0, 1.0]),
                np.array([0.0, 1.0]),
                np.array([[_u8(ceil_c)]]),
            )
            v, f, c = mp.arrays()
            cv = fv + [0, 0, Hc]
            self.items.append(
                _Item(
                    "ceiling",
                    "structure",
                    v,
                    f,
                    c,
                    False,
                    0.9,
                    0.0,
                    None,
                    None,
                    (cv, np.array([[0, 2, 1], [0, 3, 2]])),
                )
            )
        return {
            "wall_pattern": wp,
            "floor_pattern": fp,
            "wall_color": [round(x, 4) for x in wall_c],
            "floor_color": [round(x, 4) for x in floor_c],
            "ceiling_color": [round(x, 4) for x in ceil_c],
        }


def pixel_center_points(points: np.ndarray, world_from_cam: np.ndarray, K: Intrinsics) -> np.ndarray:
    """(N, 3) world points on the rays through the centres of the pixels that world
    ``points`` (N, 3) project into, at the same planar depth: what the label checks sample."""
    c = world_to_camera(np.atleast_2d(points), world_from_cam)
    uv = np.floor(project(c, K) + 0.5)
    x = (uv[:, 0] - K.cx) / K.fx * c[:, 2]
    y = (uv[:, 1] - K.cy) / K.fy * c[:, 2]
    return camera_to_world(np.stack([x, y, c[:, 2]], axis=1), world_from_cam)


def _sample_candidates(
    items: list[_Item],
    occ: OccluderSet,
    cam: np.ndarray,
    world_from_cam: np.ndarray,
    K: Intrinsics,
    rng: np.random.Generator,
) -> Candidates:
    """Points on target-candidate items, facing and visible from the camera, inside the image."""
    names, pts, nrm, obj, fronts, edges = [], [], [], [], [], []
    for it in items:
        if not it.target:
            continue
        tri = it.vertices[it.faces]
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        good = area > 1e-8
        n = np.zeros_like(cr)
        n[good] = cr[good] / (2 * area[good, None])
        cen = tri.mean(axis=1)
        to_cam = cam - cen
        facing = good & (np.einsum("ij,ij->i", n, to_cam) > MIN_FACING_COS * np.linalg.norm(to_cam, axis=1))
        if not facing.any():
            continue
        a = np.where(facing, area, 0.0)
        k = int(np.clip(a.sum() * 60.0, 6, 40 if it.category == "structure" else 24))
        fi = rng.choice(len(a), size=k, p=a / a.sum())
        r1, r2 = rng.random(k), rng.random(k)
        s1 = np.sqrt(r1)
        bw = np.stack([1 - s1, s1 * (1 - r2), s1 * r2], 1)
        p = np.einsum("kj,kjd->kd", bw, tri[fi])
        uv = project(world_to_camera(p, world_from_cam), K)
        zc = world_to_camera(p, world_from_cam)[:, 2]
        keep = _in_image(uv, K, IMAGE_MARGIN_PX + 1.0) & (zc > 0.3) & (zc < MAX_TARGET_CAMERA_DEPTH)
        if keep.any():
            idx = np.flatnonzero(keep)
            starts = np.tile(cam, (2 * len(idx), 1))
            ends = np.concatenate([p[idx], pixel_center_points(p[idx], world_from_cam, K)])
            skips = [frozenset()] * len(idx) + [frozenset({it.name})] * len(idx)
            eps = np.r_[np.full(len(idx), 0.002), np.full(len(idx), PIXEL_RAY_EPS)]
            blocked = occ.blocked(starts, ends, skips, eps_end=eps)
            keep[idx[blocked[: len(idx)] | blocked[len(idx) :]]] = False
        if not keep.any():
            continue
        j = len(names)
        names.append(it.name)
        P, N = p[keep], n[fi[keep]]
        for q, nq in zip(P, N, strict=True):
            horiz = nq[:2]
            on_surface = it.category == "object" and it.front is not None and it.edge_point is not None
            if on_surface or (np.linalg.norm(horiz) <= 0.6 and it.front is not None):
                # approached from the front of what it stands on (objects) or from its own front
                # (the top of a piece of furniture): the edge is between the person and the point
                f2 = it.front
                e = float(max(0.0, (it.edge_point - q[:2]) @ f2)) if it.edge_point is not None else 0.0
            else:  # a vertical face of furniture or a wall: approached along its normal
                n_h = float(np.linalg.norm(horiz))
                f2 = horiz / n_h if n_h > 1e-6 else np.array([0.0, -1.0])
                e = 0.0
            fronts.append(f2)
            edges.append(e)
        pts.append(P)
        nrm.append(N)
        obj.append(np.full(len(P), j))
    if not names:
        z3 = np.zeros((0, 3))
        return Candidates((), z3, z3, np.zeros(0, dtype=np.int64), np.zeros((0, 2)), np.zeros(0))
    return Candidates(
        tuple(names),
        np.concatenate(pts),
        np.concatenate(nrm),
        np.concatenate(obj),
        np.array(fronts),
        np.array(edges),
    )


def _build_layout(spec: SceneSpec, seed: int, scene_id: int, K: Intrinsics) -> Layout:
    rng = scene_rng(seed, scene_id)
    room, cs, ps, ls = spec.room, spec.camera, spec.persons, spec.lighting
    W, D, Hc = _uniform(rng, room.width), _uniform(rng, room.depth), _uniform(rng, room.height)
    height, tilt = _uniform(rng, cs.height), _uniform(rng, cs.tilt_deg)
    dist, yaw, gap = (
        _uniform(rng, cs.distance),
        np.deg2rad(_uniform(rng, cs.yaw_deg)),
        _uniform(rng, cs.wall_gap),
    )
    aw, ad = _uniform(rng, ps.area_width), _uniform(rng, ps.area_depth)
    D = max(D, gap + dist * np.cos(yaw) + ad / 2 + 1.0)
    lo, hi = max(0.3, 0.9 - dist * np.sin(yaw)), min(W - 0.3, W - 0.9 - dist * np.sin(yaw))
    if lo > hi:
        yaw, lo, hi = 0.0, 0.9, W - 0.9
    cam_xy = np.array([rng.uniform(lo, hi), gap])
    fwd = np.array([np.sin(yaw), np.cos(yaw)])
    area_center = cam_xy + dist * fwd
    # tilt/height so that standing and seated heads in the persons' area are in view
    view_tries = 0
    for view_tries in range(1, 31):
        pose = _camera_pose(np.array([cam_xy[0], cam_xy[1], height]), yaw, np.deg2rad(tilt))
        probe = np.array([[*area_center, 1.8], [*area_center, 1.05], [*(area_center - fwd * ad / 2), 1.8]])
        uv = project(world_to_camera(probe, pose), K)
        if np.all(np.isfinite(uv)) and np.all((uv[:, 1] > 0.04 * K.height) & (uv[:, 1] < 0.96 * K.height)):
            break
        tilt = _uniform(rng, cs.tilt_deg)
        if view_tries % 2 == 0:
            height = _uniform(rng, cs.height)
    else:
        tilt = float(np.clip(np.degrees(np.arctan2(height - 1.4, dist)), *cs.tilt_deg))
        pose = _camera_pose(np.array([cam_xy[0], cam_xy[1], height]), yaw, np.deg2rad(tilt))
    cam = np.array([cam_xy[0], cam_xy[1], height])
    zfar = float(np.ceil(np.sqrt(W * W + D * D + Hc * Hc) + 1.0))
    camera = Camera(K, pose, cs.znear, max(zfar, 5.0))

    b = _LayoutBuilder(spec, rng, W, D, Hc, gap, area_center)
    struct = b.structure()
    for item in spec.furniture:
        for _ in range(int(rng.integers(item.count[0], item.count[1] + 1))):
            b.place_furniture(item)
    for item in spec.objects:
        for _ in range(int(rng.integers(item.count[0], item.count[1] + 1))):
            b.place_object(item)

    occ = OccluderSet(
        [
            _occluder(it.name, *(it.proxy if it.proxy is not None else (it.vertices, it.faces)))
            for it in b.items
        ]
    )
    objects = tuple(
        SceneObject(
            it.name,
            i + 1,
            it.category,
            to_trimesh(it.vertices, it.faces, it.colors),
            target_candidate=it.target,
            roughness=it.roughness,
            metallic=it.metallic,
        )
        for i, it in enumerate(b.items)
    )
    cands = _sample_candidates(b.items, occ, cam, pose, K, rng)
    # seats whose sitter's head would be in view
    seats = []
    for s in b.seats:
        head = np.array([s.hip_xy[0], s.hip_xy[1], s.height + 0.75])
        c = world_to_camera(head, pose)
        if c[2] > MIN_EYE_DEPTH and _in_image(project(c, K), K, 10.0)[0]:
            seats.append(s)
    # lights
    el, az = np.deg2rad(_uniform(rng, ls.sun_elevation_deg)), rng.uniform(-np.pi, np.pi)
    sun_dir = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    sun = (sun_dir, _uniform(rng, ls.sun_intensity), _uniform(rng, ls.temperature_k))
    n_pts = int(rng.integers(ls.point_count[0], ls.point_count[1] + 1))
    points = tuple(
        (
            np.array(
                [rng.uniform(0.4, W - 0.4), rng.uniform(gap + 0.3, D - 0.4), Hc - rng.uniform(0.35, 0.7)]
            ),
            _uniform(rng, ls.point_intensity),
            _uniform(rng, ls.temperature_k),
        )
        for _ in range(n_pts)
    )
    ambient = _uniform(rng, ls.ambient)
    rects = np.array(b.rects).reshape(-1, 4)
    lateral = np.array([fwd[1], -fwd[0]])
    kinds = sorted({it.name.rsplit("_", 1)[0] for it in b.items if it.category != "structure"})
    factors = {
        "room_width": round(W, 4),
        "room_depth": round(float(D), 4),
        "room_height": round(Hc, 4),
        "camera_height": round(float(height), 4),
        "camera_tilt_deg": round(float(tilt), 4),
        "camera_distance": round(dist, 4),
        "camera_yaw_deg": round(float(np.degrees(yaw)), 4),
        "camera_wall_gap": round(gap, 4),
        "camera_view_tries": int(view_tries),
        "area_width": round(aw, 4),
        "area_depth": round(ad, 4),
        **struct,
        "furniture": [it.name for it in b.items if it.category == "furniture"],
        "objects": [it.name for it in b.items if it.category == "object"],
        "kinds": kinds,
        "items": b.item_factors,
        "n_seats": len(seats),
        "n_target_objects": len(cands.names),
        "n_target_points": len(cands.points),
        "n_layout_faces": int(sum(len(it.faces) for it in b.items)),
    }
    return Layout(
        spec.name,
        (float(W), float(D), float(Hc)),
        camera,
        objects,
        occ,
        rects,
        tuple(b.rect_names),
        area_center,
        np.stack([lateral, fwd]),
        np.array([aw / 2, ad / 2]),
        tuple(seats),
        cands,
        sun,
        points,
        float(ambient),
        factors,
    )


@functools.lru_cache(maxsize=24)
def scene_layout(spec: SceneSpec, seed: int, scene_id: int, intrinsics: Intrinsics) -> Layout:
    """The layout of scene ``scene_id`` (cached per process; built from
    ``seeding.scene_rng(seed, scene_id)`` only, so every frame of the scene shares it).
    Treat it, and the meshes of its objects, as read-only."""
    return _build_layout(spec, seed, scene_id, intrinsics)


# =========================================================================== persons


_HELD_KINDS = ("book", "tablet", "phone", "mug", "box")


def _held_prop(kind: str, rng: np.random.Generator) -> MeshParts:
    """A hand-held object centred at its origin, its front face towards +y."""
    mp = MeshParts()
    if kind == "book":
        w, h, t = rng.uniform(0.13, 0.2), rng.uniform(0.18, 0.26), rng.uniform(0.02, 0.04)
        cover = _bright(rng)
        _box(mp, (w, t, h), (0, 0, 0), cover)
        _box(mp, (w * 0.8, 0.002, h * 0.25), (0, t / 2 + 0.001, h * 0.15), _bright(rng))
    elif kind in ("tablet", "phone"):
        w, h = (
            (rng.uniform(0.16, 0.2), rng.uniform(0.23, 0.27))
            if kind == "tablet"
            else (rng.uniform(0.065, 0.08), rng.uniform(0.13, 0.16))
        )
        t = rng.uniform(0.015, 0.022)
        _box(mp, (w, t, h), (0, 0, 0), _rgb(rng, METAL + ((0.1, 0.1, 0.1),), 0.05))
        _box(mp, (w - 0.012, 0.002, h - 0.02), (0, t / 2 + 0.001, 0), _bright(rng))
    elif kind == "mug":
        r, h = rng.uniform(0.035, 0.045), rng.uniform(0.08, 0.11)
        _cylinder(mp, r, h, _bright(rng), (0, 0, -h / 2), 12)
    else:
        e = rng.uniform(0.1, 0.2, 3)
        _box(mp, tuple(e), (0, 0, 0), _bright(rng))
    return mp


@dataclass
class _Placed:
    """An accepted person: the label record plus what later persons must respect.

    parts: posed meshes ``[(part, vertices, faces, face_colors)]``; occluders: its parts
    (named ``person{p}/{part}``) and its per-frame chair / held object; extras: those
    per-frame items; circles: plan footprint ``[(centre (2,), radius)]``; seat: the layout
    seat taken, if any; segments: (start, end, skip, eps_end) sight lines that must stay
    unblocked (eye -> target, camera -> target, camera -> head centre).
    """

    person: Person
    parts: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]
    occluders: list[_Occluder]
    extras: list[_Item]
    circles: list[tuple[np.ndarray, float]]
    seat: str | None
    segments: list[tuple[np.ndarray, np.ndarray, frozenset[str], float]]


class _Reject(Exception):
    """One person draw failed a check (the reason names which)."""


def _segment_distance(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    """Smallest distance (metres) between segments a0-a1 and b0-b1 ((3,) each)."""
    u, v, w = a1 - a0, b1 - b0, a0 - b0
    a, b, c, d, e = u @ u, u @ v, v @ v, u @ w, v @ w
    den = a * c - b * b
    s = np.clip((b * e - c * d) / den, 0.0, 1.0) if den > 1e-12 else 0.0
    t = np.clip((b * s + e) / c, 0.0, 1.0) if c > 1e-12 else 0.0
    s = np.clip((b * t - d) / a, 0.0, 1.0) if a > 1e-12 else 0.0
    return float(np.linalg.norm(w + s * u - t * v))


def _facing_yaw(frm: np.ndarray, to: np.ndarray) -> float:
    d = np.asarray(to, dtype=np.float64)[:2] - np.asarray(frm, dtype=np.float64)[:2]
    return float(np.arctan2(-d[0], d[1]))


def _check_segments(
    occ: OccluderSet, segments: list[tuple[np.ndarray, np.ndarray, frozenset[str], float]]
) -> bool:
    """True when every (start, end, skip, eps_end) segment is unblocked by ``occ``."""
    if not segments:
        return True
    starts = np.array([sg[0] for sg in segments])
    ends = np.array([sg[1] for sg in segments])
    eps = np.array([sg[3] for sg in segments])
    return not occ.blocked(starts, ends, [sg[2] for sg in segments], eps_end=eps).any()


TARGET_DISTANCE_SCALE = 2.2  # metres: target objects are drawn with weight exp(-distance / scale)


class _FrameSampler:
    """Draws the persons of one frame, in order, against one layout."""

    def __init__(self, spec: SceneSpec, layout: Layout, seed: int, rng: np.random.Generator, K: Intrinsics):
        self.spec, self.layout, self.seed, self.rng, self.K = spec, layout, seed, rng, K
        self.placed: list[_Placed] = []
        self.used_seats: set[str] = set()
        self.rejections: dict[str, int] = {}
        c = layout.candidates
        self.reachable = np.flatnonzero((c.edge <= 0.45) & (c.points[:, 2] > 0.6) & (c.points[:, 2] < 1.85))
        self.obj_points = [np.flatnonzero(c.obj == j) for j in range(len(c.names))]
        self.obj_centers = np.array([c.points[ix].mean(axis=0) for ix in self.obj_points]).reshape(-1, 3)

    # ------------------------------------------------------------------ helpers

    def _reject(self, reason: str) -> None:
        self.rejections[reason] = self.rejections.get(reason, 0) + 1
        raise _Reject(reason)

    def _free_seats(self, desk: bool | None = None) -> list[Seat]:
        return [
            s
            for s in self.layout.seats
            if s.name not in self.used_seats and (desk is None or (s.desk is not None) == desk)
        ]

    def _area_point(self) -> np.ndarray:
        L = self.layout
        a = self.rng.uniform(-1.0, 1.0, 2) * L.area_half
        return L.area_center + a[0] * L.area_axes[0] + a[1] * L.area_axes[1]

    def _check_footprint(self, circles: list[tuple[np.ndarray, float]], exclude: frozenset[str]) -> None:
        L = self.layout
        W, D, _ = L.room
        mask = np.array([n not in exclude for n in L.footprint_names], dtype=bool)
        rects = L.footprints[mask] if len(mask) else L.footprints
        for c, r in circles:
            m = r + ROOM_MARGIN
            if not (m <= c[0] <= W - m and L.cam_pos[1] + 0.3 <= c[1] <= D - m):
                self._reject("outside_room")
            if len(rects) and np.any(_circle_rect_distance(c, rects) < r):
                self._reject("furniture_overlap")
            for other in self.placed:
                for oc, orad in other.circles:
                    if np.hypot(*(c - oc)) < r + orad + PERSON_GAP:
                        self._reject("person_overlap")

    def _pick_target(self, eye: np.ndarray, min_dist: float) -> int:
        """A layout candidate point at least ``min_dist`` from ``eye``; target objects are
        weighted by exp(-distance / TARGET_DISTANCE_SCALE), then a point is uniform."""
        c = self.layout.candidates
        if len(c.names) == 0:
            self._reject("no_targets")
        d = np.linalg.norm(self.obj_centers - eye, axis=1)
        w = np.exp(-d / TARGET_DISTANCE_SCALE) * (d > 0.5 * min_dist)
        if w.sum() <= 0:
            self._reject("target_distance")
        for _ in range(4):
            j = int(self.rng.choice(len(w), p=w / w.sum()))
            idx = self.obj_points[j]
            k = int(idx[int(self.rng.integers(len(idx)))])
            if min_dist <= float(np.linalg.norm(c.points[k] - eye)) <= MAX_TARGET_DISTANCE:
                return k
        self._reject("target_distance")
        return -1

    def _activity(self) -> str:
        ps = self.spec.persons
        allowed = {"idle", "pointing", "holding"}
        if self._free_seats(desk=True):
            allowed.add("typing")
        if len(self.reachable):
            allowed |= {"touching", "reaching"}
        a = _draw_weighted(self.rng, ps.activity, allowed)
        return a if a is not None else "idle"

    # ------------------------------------------------------------------ one person

    def try_person(self, p: int, person_id: int) -> _Placed:
        rng, L, K, spec = self.rng, self.layout, self.K, self.spec
        ps = spec.persons
        model = mannequin_for(self.seed, person_id)
        params = behaviour.draw_gaze_params(
            rng, ps.head_eye_ratio[0], ps.head_eye_ratio[1], ps.eye_limit_deg, ps.torso_follow_deg
        )
        activity = self._activity()
        cand = L.candidates
        cam = L.cam_pos
        seat: Seat | None = None
        free_chair = False
        target_k = -1
        xy, yaw = np.zeros(2), 0.0
        if activity == "typing":
            seats = self._free_seats(desk=True)
            seat = seats[int(rng.integers(len(seats)))]
            posture = "sitting"
        elif activity in ("touching", "reaching"):
            posture = "standing"
            target_k = int(self.reachable[int(rng.integers(len(self.reachable)))])
            f = cand.front[target_k]
            gap = rng.uniform(0.3, 0.45) if activity == "touching" else rng.uniform(0.55, 0.8)
            side = np.array([f[1], -f[0]])
            xy = cand.points[target_k, :2] + f * (cand.edge[target_k] + gap) + side * rng.uniform(-0.15, 0.15)
            yaw = _facing_yaw(xy, cand.points[target_k]) + np.deg2rad(rng.normal(0.0, 10.0))
        else:
            posture = _draw_weighted(rng, ps.posture) or "standing"
            if posture == "sitting":
                seats = self._free_seats()
                if seats and rng.random() < 0.6:
                    seat = seats[int(rng.integers(len(seats)))]
                else:
                    free_chair = True
            if seat is None:
                xy = self._area_point()
                if activity == "holding":  # both the person and the camera must see the object
                    yaw = _facing_yaw(xy, cam) + np.deg2rad(rng.normal(0.0, 35.0))
                elif rng.random() < ps.facing_camera:
                    yaw = _facing_yaw(xy, cam) + np.deg2rad(rng.normal(0.0, 30.0))
                else:
                    yaw = float(rng.uniform(-np.pi, np.pi))
        exclude: frozenset[str] = frozenset()
        if seat is not None:
            xy, yaw, exclude = seat.hip_xy, seat.yaw, seat.exclude
        # cheap footprint check before any kinematics (knees estimated for sitters)
        circles = [(np.asarray(xy, dtype=np.float64).copy(), PERSON_RADIUS)]
        if posture == "sitting":
            circles.append((xy + _plan_dir(yaw) * 0.85 * model.lengths["thigh"], 0.16))
        if free_chair:
            circles.append((xy - _plan_dir(yaw) * 0.05, 0.3))
        self._check_footprint(circles, exclude)
        if seat is not None:
            pose, base = behaviour.sitting_pose(model, xy, yaw, seat.height, rng, seat.recline_deg)
            mode = "twist"
        elif posture == "sitting":
            pose, base = behaviour.sitting_pose(
                model, xy, yaw, float(rng.uniform(0.43, 0.5)), rng, rng.uniform(-2.0, 6.0)
            )
            mode = "body"
        else:
            pose, base = behaviour.standing_pose(model, xy, yaw, rng)
            mode = "body"
        # the target (a held object's comes after the arms)
        held: _Item | None = None
        held_kind = ""
        if activity == "holding":
            mode = "none"
        elif target_k < 0:
            H = chain_transform(model, pose, "head")
            eye0 = H[:3, :3] @ model.eye_local + H[:3, 3]
            target_k = self._pick_target(eye0, 1.2 if activity == "pointing" else MIN_TARGET_DISTANCE + 0.1)
        if target_k >= 0:
            target, normal = cand.points[target_k], cand.normals[target_k]
            target_name = cand.names[int(cand.obj[target_k])]
            pose, torso = behaviour.follow_torso(model, pose, target, params, mode)
        else:
            target, normal, target_name = None, None, ""
            torso = {"torso_turn_deg": 0.0, "spine_twist_deg": 0.0, "torso_lean_deg": 0.0}
        pose, arms = behaviour.set_arms(
            model, pose, activity, rng, target, normal, seat.desk if seat else None
        )
        if activity in ("touching", "typing") and not arms.get("reached", True):
            self._reject("unreachable")
        if activity == "holding":
            held_kind = _HELD_KINDS[int(rng.integers(len(_HELD_KINDS)))]
            held, target, normal = self._held(
                p, model, forward_kinematics(model, pose), arms["active_arm"], held_kind
            )
            target_name = held.name
        if posture == "sitting" and mode == "body" and abs(torso["torso_turn_deg"]) > 1.0:
            knees = np.array([chain_transform(model, pose, k)[:2, 3] for k in ("knee_left", "knee_right")])
            self._check_footprint([(knees.mean(axis=0), 0.16)], exclude)
        chair_item = self._free_chair(p, pose, model) if free_chair else None
        # early, approximate sight-line checks (the eye moves by a few cm when the head turns)
        H = chain_transform(model, pose, "head")
        eye_pre = H[:3, :3] @ model.eye_local + H[:3, 3]
        if held is None:
            if L.occluders.blocked(eye_pre[None], target[None], eps_end=0.03)[0]:
                self._reject("occluded_static")
            body_axis = (pose.root, chain_transform(model, pose, "neck")[:3, 3])
            if _segment_distance(cam, target, *body_axis) < 0.12:
                self._reject("occluded_by_self")
        # head and eyes
        res = behaviour.look_at(model, pose, target, params)
        if not res.within_limits:
            self._reject("eye_range")
        T, eye, gaze = res.transforms, res.eye, res.gaze
        dist = float(np.linalg.norm(target - eye))
        near_ok = held is not None or activity == "touching"  # what one holds or touches is close
        if dist < (MIN_HELD_DISTANCE if near_ok else MIN_TARGET_DISTANCE) or dist > MAX_TARGET_DISTANCE:
            self._reject("target_distance")
        pose_cam = L.camera.world_from_cam
        head_pts = head_point(T, model.head_points)
        pts_c = world_to_camera(np.vstack([eye[None], head_pts, target[None]]), pose_cam)
        if pts_c[0, 2] < MIN_EYE_DEPTH:
            self._reject("eye_behind_camera")
        if np.any(pts_c[:, 2] <= 0.1) or not np.all(_in_image(project(pts_c, K), K, IMAGE_MARGIN_PX)):
            self._reject("outside_image")
        if pts_c[-1, 2] > MAX_TARGET_CAMERA_DEPTH:
            self._reject("target_out_of_sensor_range")
        # sight lines: the person sees the target; the camera sees the target and the eye
        # point (through the back of the head when facing away; on the face, hidden by nothing
        # but the nose, when the gaze comes towards the camera)
        own_head = frozenset({f"person{p}/head"})
        hand = arms.get("active_arm", "")
        near_hand = activity in ("touching", "holding", "pointing", "reaching")  # eye, hand, target in line
        eye_skip = own_head | (
            {f"person{p}/hand_{hand}", f"person{p}/forearm_{hand}"} if near_hand else set()
        )
        to_cam = (cam - eye) / np.linalg.norm(cam - eye)
        facing = float(gaze @ to_cam) > FACING_COS
        t_px, e_px = pixel_center_points(np.stack([target, eye]), pose_cam, K)
        segments = [
            (eye, target, eye_skip, 0.03 if activity in ("touching", "holding") else EPS_SEGMENT),
            (cam, target, frozenset(), 0.002),
            (cam, eye, frozenset() if facing else own_head, 0.012 if facing else EPS_SEGMENT),
            (cam, t_px, frozenset({target_name}), PIXEL_RAY_EPS),
            (cam, e_px, own_head, PIXEL_RAY_EPS),
        ]
        # layout points are known to be visible from the camera
        static = segments if held is not None else [segments[0], segments[2], segments[4]]
        if not _check_segments(L.occluders, static):
            self._reject("occluded_static")
        parts = posed_parts(model, T, res.pose.eye_rotations)
        extras = [it for it in (chair_item, held) if it is not None]
        own = _occluders(
            [f"person{p}/{name}" for name, *_ in parts] + [it.name for it in extras],
            [(v, f) for _, v, f, _ in parts] + [(it.vertices, it.faces) for it in extras],
        )
        dynamic = OccluderSet([o for q in self.placed for o in q.occluders] + own)
        if not _check_segments(dynamic, segments):
            self._reject("occluded_by_person")
        if self.placed and not _check_segments(
            OccluderSet(own), [sg for q in self.placed for sg in q.segments]
        ):
            self._reject("occludes_other")
        # the label record
        if held is not None:
            target_kind = "held"
        else:
            target_kind = next((o.category for o in L.objects if o.name == target_name), "object")
        arm_f = {(k if k.startswith("arm") else f"arm_{k}"): v for k, v in arms.items()}
        factors: dict[str, Any] = {
            "person_id": int(person_id),
            "body": model.body.factors(),
            "posture": posture,
            "seat": seat.kind if seat is not None else ("free_chair" if free_chair else "none"),
            "position": [round(float(x), 4) for x in pose.root[:2]],
            "yaw_deg": round(float(np.degrees(np.angle(np.exp(1j * pose.yaw)))), 3),
            "activity": activity,
            **arm_f,
            **base,
            **torso,
            "head_eye_ratio": round(params.head_eye_ratio, 4),
            "eye_limit_deg": params.eye_limit_deg,
            "torso_follow_deg": params.torso_follow_deg,
            "head_yaw_deg": round(res.head_yaw_deg, 3),
            "head_pitch_deg": round(res.head_pitch_deg, 3),
            "eye_yaw_deg": round(res.eye_yaw_deg, 3),
            "eye_pitch_deg": round(res.eye_pitch_deg, 3),
            "target_kind": target_kind,
            "target_distance": round(dist, 4),
            "held_object": held_kind,
        }
        person = Person(
            int(person_id),
            coco17(model, T),
            eye,
            gaze,
            np.asarray(target, dtype=np.float64).copy(),
            target_name,
            head_pts,
            head_point(T, model.face_points),
            activity,
            factors,
        )
        circles = [(pose.root[:2].copy(), PERSON_RADIUS)]
        if posture == "sitting":
            circles.append((0.5 * (T[_J["knee_left"], :2, 3] + T[_J["knee_right"], :2, 3]), 0.16))
        if chair_item is not None:
            circles.append((chair_item.edge_point, 0.3))  # the chair's centre
        return _Placed(person, parts, own, extras, circles, seat.name if seat is not None else None, segments)

    def _held(
        self, p: int, model: Mannequin, T: np.ndarray, side: str, kind: str
    ) -> tuple[_Item, np.ndarray, np.ndarray]:
        rng, L, K = self.rng, self.layout, self.K
        W = T[_J[f"wrist_{side}"]]
        center = W[:3, 3] + W[:3, :3] @ np.array([0.0, 0.0, -0.6 * model.lengths["hand"]])
        eye = head_point(T, model.eye_local)
        cam = L.cam_pos
        to_eye = (eye - center) / np.linalg.norm(eye - center)
        to_cam = (cam - center) / np.linalg.norm(cam - center)
        # the front face between the eyes and the camera (the bisector, tilted a little), so that
        # the person looks at a face of the object that the camera sees too
        n = to_eye + to_cam
        if np.linalg.norm(n) < 0.2:
            self._reject("held_orientation")
        n = n / np.linalg.norm(n) + rng.normal(0.0, 0.12, 3)
        if np.linalg.norm(n) < 1e-3:
            self._reject("held_orientation")
        n = n / np.linalg.norm(n)
        up = np.array([0.0, 0.0, 1.0])
        z = up - (up @ n) * n
        z = z / np.linalg.norm(z) if np.linalg.norm(z) > 1e-3 else np.array([1.0, 0.0, 0.0])
        R = np.stack([np.cross(n, z), n, z], axis=1)
        v, f, c = _held_prop(kind, rng).arrays()
        v = v @ R.T + center
        tri = v[f]
        cr = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        area = 0.5 * np.linalg.norm(cr, axis=1)
        nrm = cr / np.maximum(2 * area[:, None], 1e-12)
        cen = tri.mean(1)
        ok = (
            (area > 1e-6)
            & (np.einsum("ij,ij->i", nrm, eye - cen) > 0.15 * np.linalg.norm(eye - cen, axis=1))
            & (np.einsum("ij,ij->i", nrm, cam - cen) > 0.08 * np.linalg.norm(cam - cen, axis=1))
        )
        if not ok.any():
            self._reject("held_not_visible")
        a = np.where(ok, area, 0.0)
        for _ in range(8):
            fi = int(rng.choice(len(a), p=a / a.sum()))
            r1, r2 = rng.random(), rng.random()
            s1 = np.sqrt(r1)
            q = (1 - s1) * tri[fi, 0] + s1 * (1 - r2) * tri[fi, 1] + s1 * r2 * tri[fi, 2]
            if _in_image(project(world_to_camera(q, L.camera.world_from_cam), K), K, IMAGE_MARGIN_PX)[0]:
                item = _Item(f"held_p{p}_{kind}", "object", v, f, c, True, 0.5, 0.0)
                return item, q, nrm[fi]
        self._reject("held_outside_image")
        raise AssertionError("unreachable")

    def _free_chair(self, p: int, pose: behaviour.Pose, model: Mannequin) -> _Item:
        """A chair under a person seated away from the layout's seats, turned with them."""
        rng = self.rng
        seat_z = pose.root[2] - model.lengths["hip_drop"] - 0.9 * model.radii["thigh"]
        prop = _p_chair(rng, _rgb(rng, DEFAULT_PALETTES["chair"], 0.06), float(seat_z))
        hx, hy = prop.seats[0][:2]
        Tc = _transform(pose.yaw, (0.0, 0.0, 0.0))
        origin = pose.root[:2] - (Tc[:2, :2] @ np.array([hx, hy]))
        Tc[:2, 3] = origin
        v, f, c = prop.mesh.arrays()
        item = _Item(
            f"chair_p{p}",
            "furniture",
            v @ Tc[:3, :3].T + Tc[:3, 3],
            f,
            c,
            False,
            0.8,
            0.0,
            _plan_dir(pose.yaw),
            origin.copy(),
        )
        L = self.layout
        if len(L.footprints) and np.any(_circle_rect_distance(origin, L.footprints) < 0.3):
            self._reject("furniture_overlap")
        W, D, _ = L.room
        if not (0.35 <= origin[0] <= W - 0.35 and 0.35 <= origin[1] <= D - 0.35):
            self._reject("outside_room")
        return item


def _frame_lights(
    layout: Layout, spec: SceneSpec, rng: np.random.Generator
) -> tuple[tuple[Light, ...], float, dict]:
    j = spec.lighting.jitter
    W, D, Hc = layout.room

    def jit(x: float) -> float:
        return float(x * max(0.2, 1.0 + j * rng.standard_normal()))

    sun_dir, sun_i, sun_k = layout.sun
    lights = [
        Light(
            "directional",
            np.array([W / 2, D / 2, Hc]),
            sun_dir.copy(),
            kelvin_to_rgb(sun_k + rng.normal(0.0, 150.0)),
            jit(sun_i),
        )
    ]
    for pos, inten, kel in layout.points:
        q = np.clip(pos + rng.normal(0.0, 0.1, 3) * [1, 1, 0], [0.2, 0.2, 0.0], [W - 0.2, D - 0.2, Hc])
        lights.append(
            Light(
                "point",
                q,
                np.array([0.0, 0.0, -1.0]),
                kelvin_to_rgb(kel + rng.normal(0.0, 150.0)),
                jit(inten),
            )
        )
    ambient = float(np.clip(jit(layout.ambient), 0.0, 1.0))
    factors = {
        "ambient": round(ambient, 4),
        "lights": [
            {
                "kind": lt.kind,
                "intensity": round(lt.intensity, 4),
                "color": [round(x, 4) for x in lt.color],
                "position": [round(float(x), 4) for x in lt.position],
                "direction": [round(float(x), 4) for x in lt.direction],
            }
            for lt in lights
        ],
    }
    return tuple(lights), ambient, factors


def sample_frame(
    spec: SceneSpec, slot: Slot, seed: int, attempt: int, persons: tuple[int, int], intrinsics: Intrinsics
) -> Frame:
    """Draw frame ``slot.index`` of a run with master ``seed``: a pure function of its
    arguments (the same arguments give an identical Frame).

    spec: the scene family; slot: where the frame goes (split, scene, frame number);
    attempt: 0 for the first draw, > 0 after the frame failed a later check (a fresh
    draw); persons: inclusive (min, max) number of people; intrinsics: the camera's.
    Raises :class:`SamplingError` when no valid configuration is found, ``ValueError``
    for impossible arguments.
    """
    lo, hi = int(persons[0]), int(persons[1])
    pool = identity_pool(slot.split, spec.pool_size(slot.split))
    if not 1 <= lo <= hi:
        raise ValueError(f"persons must be 1 <= min <= max, got {persons}")
    if hi > len(pool):
        raise ValueError(
            f"persons max {hi} exceeds the {slot.split} identity pool of scene spec "
            f"{spec.name!r} ({len(pool)}); raise persons.pool_size.{slot.split} in the spec"
        )
    if attempt < 0:
        raise ValueError(f"attempt must be >= 0, got {attempt}")
    layout = scene_layout(spec, int(seed), int(slot.scene_id), intrinsics)
    rng = frame_rng(seed, slot.index, attempt)
    rejections: dict[str, int] = {}
    person_tries: list[int] = []
    for frame_try in range(1, MAX_FRAME_TRIES + 1):
        n = int(rng.integers(lo, hi + 1))
        ids = rng.choice(np.asarray(pool), size=n, replace=False)
        fs = _FrameSampler(spec, layout, int(seed), rng, intrinsics)
        person_tries = []
        for p, pid in enumerate(ids):
            for t in range(1, MAX_PERSON_TRIES + 1):
                try:
                    placed = fs.try_person(p, int(pid))
                except _Reject:
                    continue
                fs.placed.append(placed)
                if placed.seat is not None:
                    fs.used_seats.add(placed.seat)
                person_tries.append(t)
                break
            else:
                break
        for k, v in fs.rejections.items():
            rejections[k] = rejections.get(k, 0) + v
        if len(fs.placed) == n:
            break
    else:
        worst = sorted(rejections.items(), key=lambda kv: -kv[1])[:3]
        raise SamplingError(
            f"scene {spec.name!r} scene{slot.scene_id}: no valid placement for the persons after "
            f"{MAX_FRAME_TRIES} redraws (most frequent rejections: "
            f"{', '.join(f'{k} x{v}' for k, v in worst) or 'none'}); try another attempt, "
            "fewer persons or a larger room / persons area in the spec"
        )
    lights, ambient, light_factors = _frame_lights(layout, spec, rng)
    objects = list(layout.objects)
    nid = len(objects) + 1
    for p, q in enumerate(fs.placed):
        for it in q.extras:
            objects.append(
                SceneObject(
                    it.name,
                    nid,
                    it.category,
                    to_trimesh(it.vertices, it.faces, it.colors),
                    target_candidate=it.target,
                    roughness=it.roughness,
                    metallic=it.metallic,
                )
            )
            nid += 1
        for name, v, f, c in q.parts:
            objects.append(
                SceneObject(
                    f"person{p}/{name}",
                    nid,
                    "person",
                    to_trimesh(v, f, c),
                    person_index=p,
                    part=name,
                    roughness=0.6 if name in ("head", "hand_left", "hand_right") else 0.85,
                )
            )
            nid += 1
    factors = {
        "attempt": int(attempt),
        "frame_tries": frame_try,
        "person_tries": person_tries,
        "n_persons": len(fs.placed),
        "person_ids": [int(q.person.person_id) for q in fs.placed],
        "rejections": dict(sorted(rejections.items())),
        **light_factors,
        **layout.factors,
        "n_faces": int(sum(len(o.mesh.faces) for o in objects)),
    }
    return Frame(
        index=int(slot.index),
        seed=int(seed),
        split=slot.split,
        scene_id=int(slot.scene_id),
        frame_id=int(slot.frame_id),
        scene_family=spec.name,
        camera=layout.camera,
        objects=tuple(objects),
        lights=lights,
        persons=tuple(q.person for q in fs.placed),
        ambient=ambient,
        factors=factors,
    )
