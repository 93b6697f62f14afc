"""Mesh building blocks: elementary rotations, primitive triangle meshes and a face-coloured mesh builder.

Plain NumPy (and trimesh for a unit box and the final :class:`trimesh.Trimesh`); nothing
here draws or imports a renderer. Meshes are ``(vertices (V, 3) float64 metres, faces
(F, 3) int64)`` pairs in their own local frame, wound counter-clockwise seen from outside
(closed meshes face outwards, as the renderer's back-face culling needs). Colours are
sRGB triples in [0, 1], stored per face as (F, 4) uint8 RGBA.

Used by the mannequins (:mod:`synthgaze.people.mannequin`), the prop builders
(:mod:`synthgaze.scenes.props`) and the room shell (:mod:`synthgaze.scenes.room`).
"""

from __future__ import annotations

import functools
import itertools
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import trimesh


def rot_x(a: float) -> np.ndarray:
    """(3, 3) rotation about x by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """(3, 3) rotation about y by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    """(3, 3) rotation about z by ``a`` radians."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])



def rgba8(color: tuple[float, ...]) -> np.ndarray:
    """(4,) uint8 RGBA of an sRGB colour in [0, 1] (components clipped, alpha 255)."""
    return np.array([*(round(255 * float(np.clip(c, 0, 1))) for c in color[:3]), 255], dtype=np.uint8)


def revolve(
    z: np.ndarray,
    r: np.ndarray,
    segments: int,
    sx: float = 1.0,
    sy: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Closed surface of revolution about the local z axis, faces wound outwards.

    z, r: (n,) profile (metres) from one end to the other; r = 0 closes a pole. sx, sy scale
    the x and y axes (elliptic cross-sections). Returns vertices (V, 3) float64 and faces
    (F, 3) int64 (see :func:`revolve_cells` for each face's ring and segment).
    """
    v, f, _ = revolve_cells(z, r, segments, sx, sy)
    return v, f


def revolve_cells(
    z: np.ndarray,
    r: np.ndarray,
    segments: int,
    sx: float = 1.0,
    sy: float = 1.0,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`revolve` plus (F, 2) int64 cells: for each face, the index of the profile
    interval it spans (counted from the lower end) and of its angular segment; the two
    triangles of a quad share a cell, so patterns drawn by cell follow the quads."""
    z = np.asarray(z, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    if z.ndim != 1 or z.shape != r.shape or z.size < 2:
        raise ValueError(
            f"revolve needs two equal-length 1-D profiles of >= 2 points, got {z.shape}, {r.shape}"
        )
    if z[-1] < z[0]:
        z, r = z[::-1], r[::-1]
    th = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    verts: list[np.ndarray] = []
    rings: list[np.ndarray] = []  # vertex indices of each profile point (1 for a pole)
    n = 0
    for zi, ri in zip(z, r):
        if ri <= 1e-9:
            verts.append(np.array([[0.0, 0.0, zi]]))
            rings.append(np.array([n]))
            n += 1
        else:
            verts.append(np.stack([sx * ri * np.cos(th), sy * ri * np.sin(th), np.full(segments, zi)], 1))
            rings.append(np.arange(n, n + segments))
            n += segments
    faces: list[np.ndarray] = []
    cells: list[np.ndarray] = []
    k = np.arange(segments)
    k1 = (k + 1) % segments
    for i, (a, b) in enumerate(itertools.pairwise(rings)):
        if a.size == 1 and b.size == 1:
            continue
        if a.size == 1:  # bottom pole fan
            faces.append(np.stack([np.full(segments, a[0]), b[k1], b[k]], 1))
            cells.append(np.stack([np.full(segments, i), k], 1))
        elif b.size == 1:  # top pole fan
            faces.append(np.stack([a[k], a[k1], np.full(segments, b[0])], 1))
            cells.append(np.stack([np.full(segments, i), k], 1))
        else:
            faces.append(np.stack([a[k], a[k1], b[k1]], 1))
            faces.append(np.stack([a[k], b[k1], b[k]], 1))
            cells += [np.stack([np.full(segments, i), k], 1)] * 2
    return (
        np.concatenate(verts),
        np.concatenate(faces).astype(np.int64),
        np.concatenate(cells).astype(np.int64),
    )


def ellipsoid(
    radii: tuple[float, float, float], rings: int = 8, segments: int = 12
) -> tuple[np.ndarray, np.ndarray]:
    """Ellipsoid centred at the origin with semi-axes ``radii`` (x, y, z) metres."""
    phi = np.linspace(np.pi, 0.0, rings + 1)
    v, f = revolve(radii[2] * np.cos(phi), np.sin(phi), segments, radii[0], radii[1])
    return v, f


def capsule_profile(
    length: float, r_top: float, r_bottom: float, cap_steps: int = 3, body_steps: int = 4
) -> tuple[np.ndarray, np.ndarray]:
    """Profile (z, r) of a tapered capsule hanging from z = 0 down to z = -length, with
    rounded ends of radius r_top (above z = 0) and r_bottom (below z = -length)."""
    a = np.linspace(0.0, np.pi / 2, cap_steps + 1)
    top_z, top_r = r_top * np.sin(a[::-1]), r_top * np.cos(a[::-1])
    mid = np.linspace(0.0, 1.0, body_steps + 1)[1:-1]
    mid_z, mid_r = -length * mid, r_top + (r_bottom - r_top) * mid
    bot_z, bot_r = -length - r_bottom * np.sin(a), r_bottom * np.cos(a)
    return np.concatenate([top_z, mid_z, bot_z]), np.concatenate([top_r, mid_r, bot_r])


def box(
    extents: tuple[float, float, float], center: tuple[float, float, float] = (0.0, 0.0, 0.0)
) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box with the given full extents (metres) around ``center``."""
    b = _unit_box()
    return b[0] * np.asarray(extents, dtype=np.float64) + np.asarray(center, dtype=np.float64), b[1]


@functools.lru_cache(maxsize=1)
def _unit_box() -> tuple[np.ndarray, np.ndarray]:
    m = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


@dataclass
class MeshParts:
    """Accumulates coloured pieces into one mesh: vertices (V, 3) float64 metres, faces
    (F, 3) int64, face colours (F, 4) uint8 RGBA."""

    vertices: list[np.ndarray] = field(default_factory=list)
    faces: list[np.ndarray] = field(default_factory=list)
    colors: list[np.ndarray] = field(default_factory=list)
    count: int = 0

    def add(self, v: np.ndarray, f: np.ndarray, color: Any, transform: np.ndarray | None = None) -> None:
        """Append vertices ``v`` (V, 3) / faces ``f`` (F, 3); ``color``: one sRGB triple in
        [0, 1] or (F, 4) uint8; ``transform``: optional (4, 4) applied to ``v``."""
        v = np.asarray(v, dtype=np.float64)
        if transform is not None:
            v = v @ transform[:3, :3].T + transform[:3, 3]
        c = np.asarray(color)
        if c.ndim == 1:
            c = np.tile(rgba8(tuple(c)), (len(f), 1))
        self.vertices.append(v)
        self.faces.append(np.asarray(f, dtype=np.int64) + self.count)
        self.colors.append(c.astype(np.uint8))
        self.count += len(v)

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pieces merged: (vertices (V, 3) float64, faces (F, 3) int64, colours (F, 4) uint8)."""
        if not self.vertices:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64), np.zeros((0, 4), dtype=np.uint8)
        return np.concatenate(self.vertices), np.concatenate(self.faces), np.concatenate(self.colors)


def to_trimesh(vertices: np.ndarray, faces: np.ndarray, face_colors: np.ndarray) -> trimesh.Trimesh:
    """A :class:`trimesh.Trimesh` with per-face colours, without trimesh's processing (the
    arrays are used as given)."""
    from trimesh.visual import ColorVisuals

    # (the same mesh as Trimesh(..., face_colors=...), in 60 % of its time: the sampler makes
    # one per body part per frame)
    mesh = trimesh.Trimesh(vertices=vertices, faces=faces, process=False, validate=False)
    mesh.visual = ColorVisuals(mesh=mesh, face_colors=face_colors)
    return mesh


def add_box(
    mp: MeshParts,
    extents: tuple[float, float, float],
    center: tuple[float, float, float],
    color: Any,
    R: np.ndarray | None = None,
) -> None:
    """Add to ``mp`` a box of full ``extents`` (metres), rotated by ``R`` (3, 3) about its
    centre (none: axis-aligned) and centred at ``center`` (``mp``'s frame)."""
    v, f = box(extents)
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = center
    mp.add(v, f, color, T)


def add_cylinder(
    mp: MeshParts,
    radius: float,
    height: float,
    color: Any,
    center: tuple[float, float, float],
    segments: int = 12,
    R: np.ndarray | None = None,
    r_top: float | None = None,
) -> None:
    """Add to ``mp`` a closed cylinder (or frustum, with ``r_top``) of ``height`` (metres) along
    the local z axis turned by ``R`` (3, 3; none: z stays up), its base centred at ``center``."""
    rt = radius if r_top is None else r_top
    v, f = revolve(np.array([0.0, 0.0, height, height]), np.array([0.0, radius, rt, 0.0]), segments)
    T = np.eye(4)
    if R is not None:
        T[:3, :3] = R
    T[:3, 3] = center
    mp.add(v, f, color, T)


def frame_between(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, float]:
    """The (3, 3) rotation taking +z to the direction ``p0 -> p1`` ((3,) points), and their
    distance in metres."""
    d = np.asarray(p1, dtype=np.float64) - np.asarray(p0, dtype=np.float64)
    L = float(np.linalg.norm(d))
    z = d / L
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(a, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1), L


def grid_panel(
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
