"""Meshes: elementary rotations, closed primitives with known volumes, the mesh builder."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from synthgaze.scenes import meshes


def test_elementary_rotations() -> None:
    assert np.allclose(meshes.rot_x(np.pi / 2) @ [0, 1, 0], [0, 0, 1])  # Rx(+) tilts forward up
    assert np.allclose(meshes.rot_x(np.pi / 2) @ [0, 0, -1], [0, 1, 0])  # and swings a hanging limb forward
    assert np.allclose(meshes.rot_z(np.pi / 2) @ [0, 1, 0], [-1, 0, 0])  # Rz(+) turns to the left (-x)
    assert np.allclose(meshes.rot_y(np.pi / 2) @ [0, 0, 1], [1, 0, 0])
    for R in (meshes.rot_x(0.3), meshes.rot_y(-1.1), meshes.rot_z(2.0)):
        assert np.allclose(R @ R.T, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def test_revolve_profile_checks() -> None:
    with pytest.raises(ValueError, match="equal-length"):
        meshes.revolve(np.zeros(3), np.zeros(2), 8)
    v, f, cells = meshes.revolve_cells(np.array([0.0, 0.0, 1.0, 1.0]), np.array([0.0, 1.0, 1.0, 0.0]), 8)
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.volume == pytest.approx(8 * 0.5 * np.sin(2 * np.pi / 8))  # octagonal prism
    assert cells.shape == (len(f), 2) and set(cells[:, 0]) == {0, 1, 2}


def test_primitives_are_closed_with_known_volumes() -> None:
    v, f = meshes.box((0.2, 0.4, 0.5), (1.0, 2.0, 3.0))
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.volume == pytest.approx(0.04)  # positive: wound outwards
    assert np.allclose(v.min(0), [0.9, 1.8, 2.75]) and np.allclose(v.max(0), [1.1, 2.2, 3.25])
    v, f = meshes.ellipsoid((0.1, 0.2, 0.3), rings=24, segments=48)
    m = trimesh.Trimesh(v, f, process=False)
    assert m.is_watertight and m.volume == pytest.approx(4 / 3 * np.pi * 0.006, rel=0.02)
    z, r = meshes.capsule_profile(0.5, 0.1, 0.05)
    assert z.max() == pytest.approx(0.1) and z.min() == pytest.approx(-0.55) and r.max() == pytest.approx(0.1)


def test_mesh_parts_merge_transform_and_colour() -> None:
    mp = meshes.MeshParts()
    meshes.add_box(mp, (1.0, 1.0, 1.0), (0.0, 0.0, 0.5), (1.0, 0.5, 0.0))
    meshes.add_cylinder(mp, 0.5, 2.0, (0.0, 0.0, 1.0), (3.0, 0.0, 0.0), segments=16, R=meshes.rot_x(-np.pi / 2))
    v, f, c = mp.arrays()
    assert f.max() == len(v) - 1 and c.shape == (len(f), 4) and c.dtype == np.uint8
    assert c[0].tolist() == [255, 128, 0, 255] and c[-1].tolist() == [0, 0, 255, 255]
    assert np.allclose(v[:8].min(0), [-0.5, -0.5, 0.0])
    cyl = v[8:]
    assert np.allclose([cyl[:, 1].min(), cyl[:, 1].max()], [0.0, 2.0])  # rotated: along +y from its base
    assert np.allclose(meshes.to_trimesh(v, f, c).visual.face_colors, c)
    assert meshes.MeshParts().arrays()[0].shape == (0, 3)
    assert meshes.rgba8((2.0, -1.0, 0.5)).tolist() == [255, 0, 128, 255]


def test_frame_between_and_grid_panel() -> None:
    R, length = meshes.frame_between(np.array([1.0, 1.0, 1.0]), np.array([1.0, 4.0, 5.0]))
    assert length == pytest.approx(5.0) and np.allclose(R @ [0, 0, 1], [0, 0.6, 0.8])
    assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)
    mp = meshes.MeshParts()
    colors = np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4)
    meshes.grid_panel(mp, np.zeros(3), np.array([3.0, 0, 0]), np.array([0, 2.0, 0]),
                 np.linspace(0, 1, 4), np.linspace(0, 1, 3), colors)
    v, f, c = mp.arrays()
    assert len(v) == 12 and len(f) == 12
    tri = v[f]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert np.all(normals[:, 2] > 0)  # wound so the normal is u x v
    assert 0.5 * np.linalg.norm(normals, axis=1).sum() == pytest.approx(6.0)
    cell = (tri.mean(1)[:, :2] // [1.0, 1.0]).astype(int)  # (column, row) of each triangle
    assert np.array_equal(c, colors[cell[:, 1], cell[:, 0]])
