"""The camera convention: OpenCV <-> OpenGL poses, project / unproject, world <-> camera, intrinsics."""

from __future__ import annotations

import numpy as np
import pytest

from gfie.camera import (
    KINECT_1080P,
    Intrinsics,
    camera_to_world,
    depth_to_points,
    look_at,
    opencv_to_opengl_pose,
    opengl_to_opencv_pose,
    project,
    unproject,
    world_to_camera,
)

K = Intrinsics(fx=500.0, fy=480.0, cx=319.3, cy=181.7, width=640, height=360)


def test_opencv_opengl_pose_round_trip() -> None:
    rng = np.random.default_rng(0)
    pose = look_at(rng.normal(size=3), rng.normal(size=3) + 5.0)
    gl = opencv_to_opengl_pose(pose)
    np.testing.assert_allclose(opencv_to_opengl_pose(gl), pose, atol=1e-12)
    np.testing.assert_allclose(opengl_to_opencv_pose(gl), pose, atol=1e-12)
    # A point 2 m in front of the OpenCV camera is at z = -2 in the OpenGL camera (which looks down -z),
    # and a point below the image centre (OpenCV +y) is at OpenGL -y.
    p_world = pose[:3, :3] @ np.array([0.0, 0.5, 2.0]) + pose[:3, 3]
    p_gl = np.linalg.inv(gl) @ np.append(p_world, 1.0)
    np.testing.assert_allclose(p_gl[:3], [0.0, -0.5, -2.0], atol=1e-9)
    np.testing.assert_array_equal(gl[:3, 3], pose[:3, 3])  # the same camera centre
    with pytest.raises(ValueError, match=r"\(4, 4\)"):
        opencv_to_opengl_pose(np.eye(3))


def test_project_known_values_and_points_behind() -> None:
    uv = project(np.array([[0.0, 0.0, 2.0], [1.0, -0.5, 2.0], [0.3, 0.2, -1.0], [0.0, 0.0, 0.0]]), K)
    np.testing.assert_allclose(uv[0], [K.cx, K.cy])  # the optical axis hits the principal point
    np.testing.assert_allclose(uv[1], [K.cx + 250.0, K.cy - 120.0])  # x right, y down
    assert np.all(np.isnan(uv[2:]))  # behind the camera or at its centre: NaN
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        project(np.zeros((4, 2)), K)


def test_project_unproject_round_trip() -> None:
    rng = np.random.default_rng(1)
    p = np.stack([rng.uniform(-2, 2, 200), rng.uniform(-1, 1, 200), rng.uniform(0.3, 8.0, 200)], axis=1)
    uv = project(p, K)
    np.testing.assert_allclose(unproject(uv, p[:, 2], K), p, atol=1e-12)
    uv2 = rng.uniform(0, 640, (5, 7, 2))
    z = rng.uniform(0.5, 5.0, (5, 7))
    np.testing.assert_allclose(project(unproject(uv2, z, K), K), uv2, atol=1e-9)  # any leading shape
    with pytest.raises(ValueError, match="unproject expects"):
        unproject(uv2, z[:, :3], K)


def test_depth_to_points_samples_pixel_centres() -> None:
    depth = np.full((360, 640), 2.0)
    depth[10, 20] = np.nan
    pts = depth_to_points(depth, K)
    assert pts.shape == (360, 640, 3)
    np.testing.assert_allclose(pts[100, 300], [(300 - K.cx) / K.fx * 2.0, (100 - K.cy) / K.fy * 2.0, 2.0])
    np.testing.assert_allclose(project(pts[100, 300], K), [300.0, 100.0])  # pixel [r, c] is (u, v) = (c, r)
    assert np.all(np.isnan(pts[10, 20]))
    with pytest.raises(ValueError, match=r"\(H, W\)"):
        depth_to_points(np.zeros(5), K)


def test_world_camera_round_trip_and_look_at() -> None:
    eye, target = np.array([1.0, -3.0, 1.5]), np.array([2.0, 4.0, 0.5])
    pose = look_at(eye, target)
    R = pose[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    c = world_to_camera(target, pose)
    assert c[0] == pytest.approx(0.0, abs=1e-12) and c[1] == pytest.approx(0.0, abs=1e-12)
    assert c[2] == pytest.approx(np.linalg.norm(target - eye))  # straight ahead, at its distance
    below = world_to_camera(target + [0.0, 0.0, -0.5], pose)
    assert below[1] > 0  # world-down is image-down (+y)
    rng = np.random.default_rng(2)
    p = rng.normal(size=(50, 3))
    np.testing.assert_allclose(camera_to_world(world_to_camera(p, pose), pose), p, atol=1e-12)
    with pytest.raises(ValueError, match="coincide"):
        look_at(eye, eye)
    straight_down = look_at(np.zeros(3), np.array([0.0, 0.0, -1.0]))
    np.testing.assert_allclose(straight_down[:3, 2], [0.0, 0.0, -1.0])


def test_intrinsics_kinect_and_gfie_round_trip() -> None:
    full = Intrinsics.kinect(1920, 1080)
    assert (full.fx, full.fy, full.cx, full.cy, full.width, full.height) == KINECT_1080P
    small = Intrinsics.kinect(640, 360)
    assert small.fx == pytest.approx(913.0 / 3) and small.cy == pytest.approx(180.0)
    assert small.yfov == pytest.approx(full.yfov)  # scaling keeps the field of view
    assert small.yfov == pytest.approx(2 * np.arctan(540.0 / 913.0))
    np.testing.assert_array_equal(small.matrix, [[small.fx, 0, small.cx], [0, small.fy, small.cy], [0, 0, 1]])
    back = Intrinsics.from_gfie(small.as_gfie(), 640, 360)
    assert back == small
    for bad in ([1.0, 2.0, 3.0], [0.0, 1.0, 2.0, 3.0], [np.nan, 1.0, 2.0, 3.0]):
        with pytest.raises(ValueError, match="CameraKinect.npy"):
            Intrinsics.from_gfie(np.array(bad), 640, 360)
