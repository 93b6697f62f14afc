"""Scene objects -> the renderer's vertex data: merged indexed triangles with normals, linear
colours, materials, long triangles split, the camera-frame copy, one interleaved buffer.

Normals are the mesh's vertex normals except across creases sharper than
:data:`CREASE_ANGLE_DEG`, where the face normal is used. With vertex shading, triangles
with an edge longer than :data:`TESSELLATE_EDGE_M` are split without cracks
(:func:`prepare`). Everything here is NumPy; nothing touches OpenGL.
"""

from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass

import numpy as np
from trimesh.visual import TextureVisuals

from synthgaze.render.shaders import STRIDE
from synthgaze.render.shading import CV_TO_GL_AXES, srgb_to_linear
from synthgaze.scenes.frame import SceneObject

CREASE_ANGLE_DEG = 30.0
# shading="vertex": triangles with an edge longer than this are split (in world metres) so that
# light computed at vertices follows point-light falloff across big surfaces (walls, floors).
TESSELLATE_EDGE_M = 0.4
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)


@dataclass(frozen=True)
class Prepared:
    """Indexed vertex data of one or more objects, world frame. A vertex belongs to one object.

    positions: (V, 3) float64 metres; normals: (V, 3) float32 unit; attrs: (V, 7) float32,
    linear albedo (3), roughness, metallic, texture u, v; indices: (3T,) uint32 counter-
    clockwise triangles; sizes: vertices per object, in the order prepared (vertices are
    grouped by object in that order, summing to V); image: (h, w, 4) uint8 RGBA texture or
    None (only for a single textured object); center: (3,) float64 mean vertex (draw order).
    """

    positions: np.ndarray
    normals: np.ndarray
    attrs: np.ndarray
    indices: np.ndarray
    sizes: tuple[int, ...]
    image: np.ndarray | None
    center: np.ndarray


def object_key(obj: SceneObject) -> bytes:
    """Content hash of what is drawn for ``obj`` (geometry, colours, material)."""
    m = obj.mesh
    h = hashlib.blake2b(digest_size=16)
    h.update(np.ascontiguousarray(m.vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(m.faces, dtype=np.int64).tobytes())
    visual = m.visual
    kind = visual.kind if visual is not None else None
    h.update(repr((kind, float(obj.roughness), float(obj.metallic))).encode())
    if kind == "face":
        h.update(np.ascontiguousarray(visual.face_colors).tobytes())
    elif kind == "vertex":
        h.update(np.ascontiguousarray(visual.vertex_colors).tobytes())
    elif kind == "texture":
        uv = getattr(visual, "uv", None)
        if uv is not None:
            h.update(np.ascontiguousarray(uv, dtype=np.float64).tobytes())
        image = getattr(visual.material, "image", None)
        if image is not None:
            h.update(np.asarray(image).tobytes())
        main = getattr(visual.material, "main_color", None)
        h.update(repr(None if main is None else np.asarray(main).tolist()).encode())
    return h.digest()


def _corner_normals(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-corner normals of a triangle mesh: ((F, 3, 3) float64 unit normals, (F, 3) bool
    True where the corner took the vertex normal).

    vertices: (V, 3); faces: (F, 3) counter-clockwise. A corner takes the area-weighted
    vertex normal unless that deviates from its face's normal by more than
    :data:`CREASE_ANGLE_DEG`, in which case it takes the face normal (so creases stay sharp).
    """
    tri = vertices[faces]  # (F, 3, 3)
    a, b = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cross = np.empty_like(a)  # (F, 3), length = 2 * area
    cross[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    cross[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    cross[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    flat_idx = faces.reshape(-1)
    weights = np.repeat(cross, 3, axis=0)  # (3F, 3): each corner gets its face's
    vn = np.stack([np.bincount(flat_idx, weights=weights[:, k], minlength=len(vertices)) for k in range(3)],
                  axis=1)  # (V, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        fn = cross / np.sqrt(np.einsum("fd,fd->f", cross, cross))[:, None]
        vn = vn / np.sqrt(np.einsum("vd,vd->v", vn, vn))[:, None]
    fn = np.nan_to_num(fn)
    vn = np.nan_to_num(vn)[faces]  # (F, 3, 3)
    smooth = np.einsum("fcd,fd->fc", vn, fn) >= np.cos(np.deg2rad(CREASE_ANGLE_DEG))  # (F, 3)
    return np.where(smooth[..., None], vn, fn[:, None, :]), smooth


def is_textured(obj: SceneObject) -> bool:
    """True when ``obj`` has a texture image and one UV pair per vertex."""
    visual = obj.mesh.visual
    if not isinstance(visual, TextureVisuals):  # (cheaper than ColorVisuals.kind, which hashes)
        return False
    uv = getattr(visual, "uv", None)
    return (uv is not None and len(uv) == len(obj.mesh.vertices)
            and getattr(visual.material, "image", None) is not None)


def _corner_colors(obj: SceneObject, faces: np.ndarray) -> np.ndarray:
    """(3F, 3) float32 sRGB colour in [0, 1] per triangle corner (white for textured objects)."""
    visual = obj.mesh.visual
    kind = visual.kind if visual is not None else None
    n = 3 * len(faces)
    if kind == "face":
        colors = np.repeat(np.asarray(visual.face_colors, dtype=np.float32) / 255.0, 3, axis=0)
    elif kind == "vertex":
        colors = (np.asarray(visual.vertex_colors, dtype=np.float32) / 255.0)[faces].reshape(n, -1)
    elif kind == "texture" and is_textured(obj):
        colors = np.ones((n, 3), dtype=np.float32)
    elif kind == "texture" and getattr(visual.material, "main_color", None) is not None:
        main = np.asarray(visual.material.main_color, dtype=np.float32).reshape(-1)[:4] / 255.0
        colors = np.broadcast_to(main, (n, len(main)))
    else:
        colors = np.broadcast_to(_DEFAULT_RGBA, (n, 4))
    if colors.shape[1] < 3:  # grey (+ alpha)
        colors = np.repeat(colors[:, :1], 3, axis=1)
    return np.ascontiguousarray(colors[:, :3], dtype=np.float32)




@functools.cache
def _subdivision(k: int) -> tuple[np.ndarray, np.ndarray]:
    """The regular subdivision of a triangle into k * k: (M, 3) int64 barycentric weights
    (w0, w1, w2), summing to k, of its points, and (k * k, 3) int64 triangles (indices into
    the points) with the orientation of corners 0, 1, 2."""
    weights, index = [], {}
    for a in range(k + 1):  # a = w1, b = w2
        for b in range(k + 1 - a):
            index[a, b] = len(weights)
            weights.append((k - a - b, a, b))
    tris = []
    for a in range(k):
        for b in range(k - a):
            tris.append((index[a, b], index[a + 1, b], index[a, b + 1]))
            if a + b < k - 1:
                tris.append((index[a + 1, b], index[a + 1, b + 1], index[a, b + 1]))
    return np.array(weights, dtype=np.int64), np.array(tris, dtype=np.int64)


def _lex_less(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(S,) bool: row a[s] < row b[s] lexicographically; a, b: (S, 3)."""
    return ((a[:, 0] < b[:, 0]) | ((a[:, 0] == b[:, 0]) & ((a[:, 1] < b[:, 1])
            | ((a[:, 1] == b[:, 1]) & (a[:, 2] < b[:, 2])))))


def _tessellate(pos: np.ndarray, nrm: np.ndarray, att: np.ndarray, segments: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Split triangles into smaller ones, without cracks between neighbours.

    pos: (S, 3, 3) float64 corners; nrm: (S, 3, 3) unit corner normals; att: (S, 3, A)
    corner attributes; segments: (S, 3) int, how many equal parts each edge (corners 0-1,
    1-2, 2-0) is cut into, a function of the edge alone (its length) so that neighbours
    agree. The cuts are computed from the edge's two end points in a fixed order (from the
    lexicographically smaller one), so two triangles sharing an edge cut it at bit-identical
    points and the surface stays watertight. A triangle's interior is the regular
    subdivision of its largest segment count k, with the points on its other edges snapped
    to those edges' cuts (some sub-triangles become degenerate: they draw nothing).
    Returns per-triangle points: positions (S, M, 3) float64, normals (S, M, 3) float64
    (interpolated, renormalised), attributes (S, M, A) float64, and the sub-triangles
    (S, T, 3) int64 indexing each triangle's own M points; all triangles need the same k.
    """
    k = int(segments.max())
    if np.any(segments.max(axis=1) != k):
        raise AssertionError("_tessellate needs triangles of one subdivision level")
    weights, tris = _subdivision(k)
    s_count = len(pos)
    bary = np.broadcast_to(weights / k, (s_count, *weights.shape)).copy()  # (S, M, 3)
    points = np.einsum("mc,scd->smd", weights.astype(np.float64), pos) / k  # (S, M, 3)
    for e, (c0, c1) in enumerate(((0, 1), (1, 2), (2, 0))):
        on = np.nonzero(weights[:, 3 - c0 - c1] == 0)[0]  # grid points on this edge, corners too
        n = segments[:, e][:, None]  # (S, 1)
        steps = (2 * weights[on, c1][None, :] * n + k) // (2 * k)  # (S, m) cuts from c0, rounded
        p0, p1 = pos[:, c0][:, None], pos[:, c1][:, None]  # (S, 1, 3)
        swap = _lex_less(pos[:, c1], pos[:, c0])[:, None, None]
        lo, hi = np.where(swap, p1, p0), np.where(swap, p0, p1)
        s = np.where(swap[..., 0], n - steps, steps)  # (S, m) steps from lo
        cut = ((n - s)[..., None] * lo + s[..., None] * hi) / n[..., None]
        points[:, on] = np.where((s == 0)[..., None], lo, np.where((s == n)[..., None], hi, cut))
        t = steps / n
        bary[:, on] = 0.0
        bary[:, on, c0] = 1.0 - t
        bary[:, on, c1] = t
    normals = np.einsum("smw,swd->smd", bary, nrm.astype(np.float64))
    normals /= np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-12)
    attrs = np.einsum("smw,swa->sma", bary, att.astype(np.float64))
    return points, normals, attrs, np.broadcast_to(tris, (s_count, *tris.shape))


def _split_long_edges(pos: np.ndarray, nrm: np.ndarray, att: np.ndarray, owner: np.ndarray,
                      idx: np.ndarray, max_edge: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Tessellate (:func:`_tessellate`) the triangles of an indexed mesh that have an edge
    longer than ``max_edge`` metres, every edge into ``ceil(length / max_edge)`` parts.
    pos (V, 3) float64, nrm (V, 3), att (V, A), owner (V,) object index of each vertex,
    idx (F, 3) int64 -> the same for the new mesh (the split triangles' old vertices left
    unreferenced)."""
    tri = pos[idx]  # (F, 3, 3)
    edges = tri[:, [1, 2, 0]] - tri  # (F, 3 edges: corners 0-1, 1-2, 2-0, 3)
    squared = np.einsum("fed,fed->fe", edges, edges)
    if not np.any(squared > max_edge * max_edge):
        return pos, nrm, att, owner, idx
    segments = np.clip(np.ceil(np.sqrt(squared) / max_edge), 1, 64).astype(np.int64)
    levels = segments.max(axis=1)
    parts_pos, parts_nrm, parts_att, parts_own, parts_idx = [pos], [nrm], [att], [owner], [idx[levels == 1]]
    count = len(pos)
    for k in np.unique(levels[levels > 1]):
        sel = np.nonzero(levels == k)[0]
        p, n, a, t = _tessellate(tri[sel], nrm[idx[sel]], att[idx[sel]], segments[sel])
        m = p.shape[1]
        parts_pos.append(p.reshape(-1, 3))
        parts_nrm.append(n.reshape(-1, 3).astype(nrm.dtype))
        parts_att.append(a.reshape(-1, a.shape[-1]).astype(att.dtype))
        parts_own.append(np.repeat(owner[idx[sel, 0]], m))
        parts_idx.append((t + count + m * np.arange(len(sel))[:, None, None]).reshape(-1, 3))
        count += len(sel) * m
    return (np.concatenate(parts_pos), np.concatenate(parts_nrm), np.concatenate(parts_att),
            np.concatenate(parts_own), np.concatenate(parts_idx))


def prepare(objs: list[SceneObject], max_edge: float | None = None) -> Prepared:
    """Indexed vertex data of several untextured objects merged, or of one (possibly textured)
    object. Triangle corners become one vertex where they share the mesh vertex, the colour
    and the normal (a corner on a crease keeps its face's normal); triangles with an edge
    longer than ``max_edge`` metres are split (:func:`_split_long_edges`; None: never).
    Normals are computed for the whole batch at once (objects share no vertices)."""
    verts, faces = [], []
    for obj in objs:
        f = np.asarray(obj.mesh.faces)
        v = np.asarray(obj.mesh.vertices, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"object {obj.name!r}: mesh needs (F, 3) triangle faces, got shape {f.shape}")
        verts.append(v)
        faces.append(f)
    starts = np.cumsum([0] + [len(v) for v in verts[:-1]])
    vertices = np.concatenate(verts)
    all_faces = np.concatenate([f + s0 for f, s0 in zip(faces, starts)]).astype(np.int64)
    nf, nv = len(all_faces), len(vertices)
    normals, smooth = _corner_normals(vertices, all_faces)  # (F, 3, 3), (F, 3)
    colors = np.concatenate([_corner_colors(obj, f) for obj, f in zip(objs, faces)])  # (3F, 3) sRGB
    # One vertex per distinct (mesh vertex, 8-bit colour, face if its normal is the face's).
    rgb = np.rint(colors * 255.0).astype(np.int64) @ np.array([1 << 16, 1 << 8, 1])
    flat = np.where(smooth.reshape(-1), 0, np.repeat(np.arange(1, nf + 1), 3))
    key = (flat * (1 << 24) + rgb) * nv + all_faces.reshape(-1)
    if (nf + 1) * (1 << 24) * nv < (1 << 62):
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
    else:  # too many for one int64 key
        columns = np.stack([flat, rgb, all_faces.reshape(-1)], axis=1)
        _, first, inverse = np.unique(columns, axis=0, return_index=True, return_inverse=True)
    idx = inverse.reshape(nf, 3).astype(np.int64)
    corner_vertex = all_faces.reshape(-1)[first]
    pos = vertices[corner_vertex]
    nrm = normals.reshape(-1, 3)[first].astype(np.float32)
    att = np.zeros((len(first), 7), dtype=np.float32)
    att[:, :3] = srgb_to_linear(colors[first])
    owner = np.searchsorted(starts, corner_vertex, side="right") - 1  # object of each vertex
    att[:, 3] = np.array([float(o.roughness) for o in objs])[owner]
    att[:, 4] = np.array([float(o.metallic) for o in objs])[owner]
    image = None
    if len(objs) == 1 and is_textured(objs[0]):
        visual = objs[0].mesh.visual
        att[:, 5:7] = np.asarray(visual.uv, dtype=np.float32)[corner_vertex]
        image = np.ascontiguousarray(np.asarray(visual.material.image.convert("RGBA")))
    elif any(is_textured(obj) for obj in objs):
        raise AssertionError("a textured object must be prepared alone")
    if max_edge is not None:
        pos, nrm, att, owner, idx = _split_long_edges(pos, nrm, att, owner, idx, max_edge)
    # Keep the referenced vertices only, grouped by object (stable, so deterministic).
    used = np.zeros(len(pos), dtype=bool)
    used[idx.reshape(-1)] = True
    keep = np.nonzero(used)[0]
    keep = keep[np.argsort(owner[keep], kind="stable")]
    remap = np.empty(len(pos), dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    sizes = np.bincount(owner[keep], minlength=len(objs))
    pos = pos[keep]
    return Prepared(pos, nrm[keep], att[keep], remap[idx].reshape(-1).astype(np.uint32),
                     tuple(int(s) for s in sizes), image, pos.mean(axis=0))


def _to_gl_camera(points: np.ndarray, world_from_cam: np.ndarray) -> np.ndarray:
    """(N, 3) float64 world points -> (N, 3) float32 OpenGL camera frame (OpenCV camera frame
    with y and z negated). Computed element by element (no matrix product, whose blocking
    can round rows differently), so equal points always give equal results."""
    t, rot = world_from_cam[:3, 3], world_from_cam[:3, :3]
    d = points - t
    out = np.empty((len(points), 3), dtype=np.float32)
    for k, sign in enumerate(CV_TO_GL_AXES):
        out[:, k] = sign * (d[:, 0] * rot[0, k] + d[:, 1] * rot[1, k] + d[:, 2] * rot[2, k])
    return out


def camera_block(data: Prepared, world_from_cam: np.ndarray) -> np.ndarray:
    """(V, 13) float32 vertex attributes of ``data`` for the camera at ``world_from_cam``:
    OpenGL camera-frame position (3) and normal (3), then ``data.attrs`` (7)."""
    rot = (world_from_cam[:3, :3] * CV_TO_GL_AXES).astype(np.float32)  # n_gl = n_world @ rot
    out = np.empty((len(data.positions), 13), dtype=np.float32)
    out[:, 0:3] = _to_gl_camera(data.positions, world_from_cam)
    out[:, 3:6] = data.normals @ rot
    out[:, 6:13] = data.attrs
    return out


@dataclass(frozen=True)
class Batch:
    """One vertex buffer's content: data (N, :data:`STRIDE`) float32 interleaved vertices
    (see :data:`SHADERS`); indices (3T,) uint32; draws: (first index, index count, texture
    key or None), in drawing order; images: texture key -> (h, w, 4) uint8 RGBA."""

    data: np.ndarray
    indices: np.ndarray
    draws: tuple[tuple[int, int, bytes | None], ...]
    images: dict[bytes, np.ndarray | None]


def batch(blocks: list[tuple[Prepared, np.ndarray, list[int], bytes | None]]) -> Batch:
    """Concatenate blocks (prepared data, its :func:`camera_block`, the instance id of each
    of its objects, texture key or None) into one buffer; untextured neighbours share a draw."""
    n = sum(len(b) for _, b, _, _ in blocks)
    data = np.empty((n, STRIDE), dtype=np.float32)
    indices, draws, images = [], [], {}
    first_vertex = first_index = 0
    for prep, block, ids, tex in blocks:
        nv, ni = len(block), len(prep.indices)
        data[first_vertex:first_vertex + nv, :13] = block
        data[first_vertex:first_vertex + nv, 13] = np.repeat(np.asarray(ids, dtype=np.float32), prep.sizes)
        indices.append(prep.indices + np.uint32(first_vertex))
        if tex is None and draws and draws[-1][2] is None:
            draws[-1] = (draws[-1][0], draws[-1][1] + ni, None)
        else:
            draws.append((first_index, ni, tex))
        if tex is not None:
            images[tex] = prep.image
        first_vertex += nv
        first_index += ni
    idx = np.concatenate(indices) if indices else np.zeros(0, dtype=np.uint32)
    return Batch(data, idx, tuple(draws), images)
