"""Layouts: what a scene's frames share, the candidate targets, the cache."""

from __future__ import annotations

import numpy as np

from gfie.camera import Intrinsics, project, world_to_camera
from synthgaze.make import sampler
from synthgaze.scenes.layout import IMAGE_MARGIN_PX, MAX_TARGET_CAMERA_DEPTH, scene_layout
from synthgaze.scenes.occlusion import Occluder, OccluderSet
from synthgaze.scenes.spec import load_scene_spec
from synthgaze.seeding import Slot

K = Intrinsics.kinect(640, 360)
SEED = 11


def _slot(index: int, split: str = "train", scene_id: int = 0, frame_id: int = 0) -> Slot:
    return Slot(index, split, index, scene_id // 3, scene_id, frame_id)


def test_layout_is_shared_within_a_scene_and_differs_across_scenes() -> None:
    spec = load_scene_spec("living_room")
    f1 = sampler.sample_frame(spec, _slot(0, scene_id=6, frame_id=0), SEED, 0, (1, 2), K)
    f2 = sampler.sample_frame(spec, _slot(40, scene_id=6, frame_id=7), SEED, 0, (1, 2), K)
    other = sampler.sample_frame(spec, _slot(41, scene_id=9, frame_id=0), SEED, 0, (1, 2), K)
    assert np.array_equal(f1.camera.world_from_cam, f2.camera.world_from_cam)
    static1 = [o for o in f1.objects if o.category != "person" and "_p" not in o.name]
    static2 = [o for o in f2.objects if o.category != "person" and "_p" not in o.name]
    assert [o.name for o in static1] == [o.name for o in static2]
    assert all(np.array_equal(a.mesh.vertices, b.mesh.vertices) for a, b in zip(static1, static2))
    for k in ("room_width", "room_depth", "camera_height", "camera_tilt_deg", "furniture", "wall_color"):
        assert f1.factors[k] == f2.factors[k]
    assert not np.array_equal(f1.persons[0].joints, f2.persons[0].joints)  # per-frame draws differ
    assert not np.array_equal(f1.camera.world_from_cam, other.camera.world_from_cam)
    assert f1.factors["room_width"] != other.factors["room_width"]


def test_candidates_are_seen_by_the_camera_inside_the_image_and_range() -> None:
    spec = load_scene_spec("lab")
    layout = scene_layout(spec, SEED, 6, K)
    assert scene_layout(spec, SEED, 6, K) is layout  # cached per process
    c = layout.candidates
    assert len(c.names) == layout.factors["n_target_objects"] > 0
    assert len(c.points) == len(c.normals) == len(c.obj) == len(c.front) == len(c.edge)
    pose = layout.camera.world_from_cam
    cam = pose[:3, 3]
    pc = world_to_camera(c.points, pose)
    assert np.all(pc[:, 2] > 0.3) and np.all(pc[:, 2] < MAX_TARGET_CAMERA_DEPTH)
    uv = project(pc, K)
    m = IMAGE_MARGIN_PX
    assert np.all((uv >= m) & (uv <= [K.width - 1 - m, K.height - 1 - m]))
    to_cam = cam - c.points
    assert np.all(np.einsum("ij,ij->i", c.normals, to_cam) > 0)  # facing the camera
    # nothing of the layout's own meshes stands between the camera and a candidate
    occ = OccluderSet([Occluder(o.name, o.mesh.vertices, o.mesh.faces) for o in layout.objects])
    blocked = occ.blocked(np.tile(cam, (len(c.points), 1)), c.points, eps_end=0.002)
    assert blocked.mean() < 0.02  # (the walls' visibility proxies are their planes; panels sit on them)
    targets = {o.name for o in layout.objects if o.target_candidate}
    assert set(c.names) <= targets
