"""Vertex data: long triangles are split without cracks, keeping area, orientation and normals."""

from __future__ import annotations

import numpy as np
import trimesh

from synthgaze.render import vertices
from tests.synthgaze.render.scenes import obj


def test_tessellation_is_watertight_and_keeps_orientation() -> None:
    # Two triangles sharing a 2 m edge, one far larger than the other (different subdivision levels):
    # both cut the shared edge at bit-identical points; the pieces cover exactly the original area,
    # all facing the original way; the crease-free normal stays the face's.
    v = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.1, 0.0], [1.3, -3.1, 0.0]])
    mesh = trimesh.Trimesh(v, [[0, 1, 2], [1, 0, 3]], process=False)
    mesh.visual.face_colors = np.array([100, 120, 140, 255], dtype=np.uint8)
    data = vertices.prepare([obj("m", 1, mesh)], max_edge=0.4)
    tri = data.positions[data.indices.reshape(-1, 3).astype(int)]  # (T, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(cross[:, 2] >= 0.0)  # counter-clockwise (seen from +z) or degenerate
    np.testing.assert_allclose(cross[:, 2].sum() / 2, 0.5 * 2.0 * 0.1 + 0.5 * 2.0 * 3.1, rtol=1e-12)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=-1)
    assert edges[cross[:, 2] > 0].max() <= 2 * 0.4  # (snapping to a shorter edge's cuts can stretch)
    on_edge = data.positions[(data.positions[:, 1] == 0.0)]
    above = {tuple(p) for t, c in zip(tri, cross) if c[2] > 0 and t[:, 1].max() > 0 for p in t if p[1] == 0.0}
    below = {tuple(p) for t, c in zip(tri, cross) if c[2] > 0 and t[:, 1].min() < 0 for p in t if p[1] == 0.0}
    assert above == below and len(above) == 6  # 0, 0.4, ..., 2.0 m on both sides, bit for bit
    assert {tuple(p) for p in on_edge} == above
    np.testing.assert_allclose(data.normals, np.tile([0.0, 0.0, 1.0], (len(data.normals), 1)), atol=1e-6)
    assert sum(data.sizes) == len(data.positions)
