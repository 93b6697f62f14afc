"""Point clouds with gaze rays: unprojection, PLY round trips, the viewpoint and the off-screen view."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gfie.camera import Intrinsics, project, world_to_camera
from gtd.pointcloud_view import (
    PRED_RGB,
    TRUE_RGB,
    VIEW_YFOV_DEG,
    PointCloudViewer,
    depth_points,
    view_pose,
    view_stride,
    write_ply,
)

K = np.array([100.0, 100.0, 3.0, 2.0])  # fx, fy, cx, cy of a 6 x 4 depth map


def test_depth_points_of_a_plane():
    depth = np.full((4, 6), 2.0, dtype=np.float32)
    depth[1, 2] = np.nan
    depth[3, 5] = 0.0
    rgb = np.arange(4 * 6 * 3, dtype=np.uint8).reshape(4, 6, 3)
    pts, col = depth_points(depth, K, rgb)
    assert pts.shape == (22, 3) and col.shape == (22, 3)
    np.testing.assert_array_equal(pts[:, 2], 2.0)
    # row-major order of the valid pixels: the first is [0, 0], unprojected at integer pixel coordinates
    np.testing.assert_allclose(pts[0], [(0 - 3) / 100 * 2, (0 - 2) / 100 * 2, 2.0])
    np.testing.assert_array_equal(col[0], rgb[0, 0])
    assert not any(np.allclose(p, [(2 - 3) / 50, (1 - 2) / 50, 2.0]) for p in pts)  # the NaN pixel [1, 2]
    sub, _ = depth_points(depth, K, rgb, stride=2)
    assert len(sub) == 6  # rows 0, 2 x columns 0, 2, 4 (none of them invalid)
    with pytest.raises(ValueError, match="colors"):
        depth_points(depth, K, rgb[:2])


def test_view_stride():
    assert view_stride(360, 640) == 1
    assert view_stride(1080, 1920, max_points=500_000) == 2


def test_ply_files_hold_the_cloud_and_the_two_rays(tmp_path):
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (50, 3)) + [0, 0, 3]
    rgb = rng.integers(0, 256, (50, 3)).astype(np.uint8)
    eye, true, pred = np.array([0.1, -0.2, 2.5]), np.array([1.0, 0.3, 3.5]), np.array([-0.7, 0.4, 4.0])
    p_points, p_rays = write_ply(tmp_path / "s", pts, rgb, eye, true, pred)
    cloud = trimesh.load(p_points)
    assert isinstance(cloud, trimesh.PointCloud)
    np.testing.assert_allclose(cloud.vertices, pts, atol=1e-6)
    np.testing.assert_array_equal(cloud.colors[:, :3], rgb)
    rays = trimesh.load(p_rays, process=False)
    assert isinstance(rays, trimesh.path.Path3D) and len(rays.entities) == 2
    ends = [rays.vertices[e.points] for e in rays.entities]
    np.testing.assert_allclose(ends[0], [eye, true], atol=1e-6)  # edge 0: the true ray
    np.testing.assert_allclose(ends[1], [eye, pred], atol=1e-6)  # edge 1: the predicted ray
    # the colours, on the vertices (MeshLab) and on the edges (Open3D's read_line_set): true red,
    # predicted blue, read back from the file as a PLY reader does
    text = p_rays.read_text().splitlines()
    header = text[:text.index("end_header")]
    assert header[:2] == ["ply", "format ascii 1.0"]
    assert header[header.index("element vertex 4") + 1:][:6] == [
        f"property {t} {n}" for t, n in (("float", "x"), ("float", "y"), ("float", "z"), ("uchar", "red"),
                                         ("uchar", "green"), ("uchar", "blue"))]
    assert header[header.index("element edge 2") + 1:][:5] == [
        "property int vertex1", "property int vertex2", "property uchar red", "property uchar green",
        "property uchar blue"]
    body = [line.split() for line in text[len(header) + 1:]]
    vertices, edges = body[:4], body[4:]
    assert len(edges) == 2
    np.testing.assert_allclose([[float(v) for v in r[:3]] for r in vertices], [eye, true, eye, pred], atol=1e-6)
    assert [tuple(map(int, r[3:])) for r in vertices] == [TRUE_RGB, TRUE_RGB, PRED_RGB, PRED_RGB]
    assert [tuple(map(int, r)) for r in edges] == [(0, 1, *TRUE_RGB), (2, 3, *PRED_RGB)]
    assert TRUE_RGB[0] > 200 > TRUE_RGB[2] and PRED_RGB[2] > 200 > PRED_RGB[0]  # red and blue


def test_view_pose_looks_at_the_rays_from_the_side():
    # a gaze straight away from the camera: the camera's own view would see it as a dot
    eye, true, pred = np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 5.0]), np.array([0.3, 0.1, 5.0])
    pose, distance, _ = view_pose(eye, true, pred)
    forward, position = pose[:3, 2], pose[:3, 3]
    centre = (eye + true + pred) / 3
    np.testing.assert_allclose(position + distance * forward, centre, atol=1e-9)
    gaze = (true - eye) / np.linalg.norm(true - eye)
    assert abs(forward @ gaze) < np.cos(np.radians(30))  # well off the gaze axis
    assert (position - centre) @ -centre > 0  # on the depth camera's side of the scene
    assert position[1] < centre[1]  # above (y is down)
    h = 240
    fy = h / 2 / np.tan(np.radians(VIEW_YFOV_DEG) / 2)
    k = Intrinsics(fy, fy, 160.0, 120.0, 320, 240)
    uv = project(world_to_camera(np.array([eye, true, pred]), pose), k)
    assert np.all((uv > 0) & (uv < [320, 240])), uv  # all three in view


def test_viewer_shows_both_rays():
    # a grey wall behind a gaze pointing away from the camera
    u, v = np.meshgrid(np.linspace(-2, 2, 200), np.linspace(-1.5, 1.5, 150))
    wall = np.stack([u.ravel(), v.ravel(), np.full(u.size, 6.0)], axis=1)
    grey = np.full((len(wall), 3), 128, dtype=np.uint8)
    eye, true, pred = np.array([0.0, 0.0, 3.0]), np.array([0.0, 0.0, 5.5]), np.array([1.0, 0.2, 5.5])
    with PointCloudViewer(320, 240) as viewer:
        img = viewer.render(wall, grey, eye, true, pred)
    assert img.shape == (240, 320, 3) and img.dtype == np.uint8
    red = np.all(img == TRUE_RGB, axis=-1)
    blue = np.all(img == PRED_RGB, axis=-1)
    assert red.sum() > 100 and blue.sum() > 100, (red.sum(), blue.sum())
    rows, cols = np.nonzero(red)
    assert max(np.ptp(rows), np.ptp(cols)) > 60  # the red ray is seen along its length, not end-on
    assert np.any(np.all(img == 128, axis=-1))  # the wall's points are drawn with their colour
