"""Sight lines: segment tests against meshes with known answers and against a brute-force test,
segment distances, rays through pixel centres."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from gfie.camera import Intrinsics, camera_to_world, look_at, project, world_to_camera
from synthgaze.scenes.occlusion import (
    Occluder,
    OccluderSet,
    check_segments,
    occluders,
    pixel_center_points,
    segment_distance,
)


def _brute_blocked(tri: np.ndarray, a: np.ndarray, b: np.ndarray) -> bool:
    """Segment a-b against triangles by plane intersection and barycentric coordinates."""
    d = b - a
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    den = n @ d
    ok = np.abs(den) > 1e-12
    t = np.einsum("ij,ij->i", n[ok], tri[ok, 0] - a) / den[ok]
    inside = np.all(trimesh.triangles.points_to_barycentric(tri[ok], a + t[:, None] * d) >= 0, axis=1)
    return bool(np.any(inside & (t > 1e-6) & (t < 1 - 1e-6)))


def test_occluders_known_box() -> None:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))  # centred at the origin
    occ = OccluderSet([Occluder("box", box.vertices, box.faces)])
    starts = np.array(
        [[-3.0, 0.2, 0.1], [-3.0, 0.2, 0.1], [-3.0, 0.7, 0.0], [0.0, 0.0, 3.0], [-3.0, 0.0, 0.0]]
    )
    ends = np.array([[3.0, 0.2, 0.1], [-0.6, 0.2, 0.1], [3.0, 0.7, 0.0], [0.0, 0.0, 0.5], [-0.5, 0.0, 0.0]])
    assert occ.blocked(starts, ends).tolist() == [True, False, False, False, False]
    # the last segment ends on the box's face: the end tolerance keeps it visible; without it, it hits
    assert occ.blocked(starts[4:], ends[4:], eps_end=0.0).tolist() == [False]
    assert occ.blocked(starts[4:], ends[4:] + [0.01, 0, 0]).tolist() == [True]
    assert occ.blocked(starts[:1], ends[:1], skip=frozenset({"box"})).tolist() == [False]
    assert occ.blocked(starts[:2], ends[:2], skip=[frozenset({"box"}), frozenset()]).tolist() == [
        False,
        False,
    ]
    with pytest.raises(ValueError, match="skip must be"):
        occ.blocked(starts, ends, skip=[frozenset()])
    with pytest.raises(ValueError, match=r"\(R, 3\)"):
        occ.blocked(starts, ends[:2])


def test_occluders_agree_with_a_brute_force_test() -> None:
    rng = np.random.default_rng(0)
    meshes = [
        trimesh.creation.icosphere(1, radius=rng.uniform(0.2, 0.6)).apply_translation(rng.uniform(-1, 1, 3))
        for _ in range(4)
    ]
    occ = OccluderSet(occluders([f"m{i}" for i in range(4)], [(m.vertices, m.faces) for m in meshes]))
    tri = np.concatenate([m.triangles for m in meshes])
    a, b = rng.uniform(-2.5, 2.5, (300, 3)), rng.uniform(-2.5, 2.5, (300, 3))
    got = occ.blocked(a, b, eps_start=0.0, eps_end=0.0)
    want = np.array([_brute_blocked(tri, x, y) for x, y in zip(a, b)])
    assert 30 < want.sum() < 270  # a meaningful mix
    assert (got == want).mean() > 0.99  # (rays grazing an edge may differ)


def test_segment_distance_known_answers() -> None:
    def dist(a0, a1, b0, b1) -> float:
        return segment_distance(*(np.array(x, dtype=np.float64) for x in (a0, a1, b0, b1)))

    assert dist([0, 0, 0], [2, 0, 0], [1, -1, 0.5], [1, 1, 0.5]) == pytest.approx(0.5)  # crossing
    assert dist([0, 0, 0], [2, 0, 0], [0.5, 0.3, 0], [1.5, 0.3, 0]) == pytest.approx(0.3)  # parallel
    assert dist([0, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]) == pytest.approx(1.0)  # end to end
    assert dist([0, 0, 0], [0, 0, 0], [0, 0, 2], [0, 0, 2]) == pytest.approx(2.0)  # two points


def test_check_segments_skips_and_end_tolerance() -> None:
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    occ = OccluderSet([Occluder("box", box.vertices, box.faces)])
    through = (np.array([-3.0, 0.0, 0.0]), np.array([3.0, 0.0, 0.0]))
    onto = (np.array([-3.0, 0.0, 0.0]), np.array([-0.5, 0.0, 0.0]))  # ends on the box's face
    assert not check_segments(occ, [(*through, frozenset(), 0.004)])
    assert check_segments(occ, [(*through, frozenset({"box"}), 0.004)])
    assert check_segments(occ, [(*onto, frozenset(), 0.004)])
    assert not check_segments(occ, [(onto[0], onto[1] + [0.01, 0, 0], frozenset(), 0.004)])
    assert check_segments(occ, [])


def test_pixel_center_points_lie_on_pixel_centre_rays_at_the_same_depth() -> None:
    K = Intrinsics(fx=300.0, fy=310.0, cx=159.6, cy=89.3, width=320, height=180)
    pose = look_at(np.array([0.5, -2.0, 1.4]), np.array([1.0, 3.0, 1.0]))
    rng = np.random.default_rng(3)
    local = np.stack([rng.uniform(-1, 1, 20), rng.uniform(-0.5, 0.5, 20), rng.uniform(1, 5, 20)], axis=1)
    pts = camera_to_world(local, pose)
    out = pixel_center_points(pts, pose, K)
    c_in, c_out = world_to_camera(pts, pose), world_to_camera(out, pose)
    np.testing.assert_allclose(c_out[:, 2], c_in[:, 2], atol=1e-12)  # same planar depth
    uv = project(c_out, K)
    np.testing.assert_allclose(uv, np.round(uv), atol=1e-9)  # on a pixel centre
    np.testing.assert_array_equal(np.round(uv), np.floor(project(c_in, K) + 0.5))  # the point's own pixel
