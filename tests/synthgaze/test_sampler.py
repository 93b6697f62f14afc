"""The sampler: purity, what is shared by an identity / a split, and the validity of every
sampled person and target (checked independently)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

from gfie.camera import Intrinsics, project, world_to_camera
from gfie.skeleton import COCO17
from synthgaze.make import persons, sampler
from synthgaze.people.kinematics import PARTS
from synthgaze.scenes.frame import Frame
from synthgaze.scenes.layout import IMAGE_MARGIN_PX, MIN_EYE_DEPTH, scene_layout
from synthgaze.scenes.occlusion import Occluder, OccluderSet
from synthgaze.scenes.spec import load_scene_spec, parse_scene_spec, scene_names
from synthgaze.seeding import SPLITS, Slot, split_schedule

K = Intrinsics.kinect(640, 360)
SEED = 11


def _slot(index: int, split: str = "train", scene_id: int = 0, frame_id: int = 0) -> Slot:
    return Slot(index, split, index, scene_id // 3, scene_id, frame_id)


@pytest.fixture(scope="module")
def frames() -> list[tuple[str, Frame]]:
    """A dozen frames of every built-in family, 1-3 persons, all splits."""
    out = []
    for fam_i, name in enumerate(scene_names()):
        spec = load_scene_spec(name)
        for j, slot in enumerate(split_schedule(60, frames_per_scene=5)[fam_i::5][:12]):
            out.append((name, sampler.sample_frame(spec, slot, SEED, j % 2, (1, 3), K)))
    return out


# --------------------------------------------------------------------------- purity & sharing


def _frame_arrays(f: Frame) -> list[np.ndarray]:
    arrs = [f.camera.world_from_cam]
    for o in f.objects:
        arrs += [np.asarray(o.mesh.vertices), np.asarray(o.mesh.faces), np.asarray(o.mesh.visual.face_colors)]
    for p in f.persons:
        arrs += [p.joints, p.eye, p.gaze, p.target, p.head_points, p.face_points]
    for lt in f.lights:
        arrs += [lt.position, lt.direction, np.array(lt.color), np.array([lt.intensity])]
    return arrs


def test_same_arguments_give_an_identical_frame() -> None:
    spec = load_scene_spec("office")
    a = sampler.sample_frame(spec, _slot(5, scene_id=3, frame_id=5), SEED, 0, (1, 3), K)
    scene_layout.cache_clear()  # rebuilt from scratch: still identical
    b = sampler.sample_frame(spec, _slot(5, scene_id=3, frame_id=5), SEED, 0, (1, 3), K)
    assert json.dumps(a.factors, sort_keys=True) == json.dumps(b.factors, sort_keys=True)
    assert [o.name for o in a.objects] == [o.name for o in b.objects]
    assert [p.factors for p in a.persons] == [p.factors for p in b.persons]
    for x, y in zip(_frame_arrays(a), _frame_arrays(b), strict=True):
        assert np.array_equal(x, y)
    c = sampler.sample_frame(spec, _slot(5, scene_id=3, frame_id=5), SEED, 1, (1, 3), K)  # another attempt
    assert c.factors["attempt"] == 1 and a.factors["attempt"] == 0
    assert not np.array_equal(a.persons[0].joints, c.persons[0].joints)


def test_identities_are_disjoint_across_splits(frames: list[tuple[str, Frame]]) -> None:
    seen: dict[str, set[int]] = {s: set() for s in SPLITS}
    for _, f in frames:
        for p in f.persons:
            assert p.person_id % 3 == SPLITS.index(f.split)  # identity_pool's numbering
            seen[f.split].add(p.person_id)
    assert all(seen[s] for s in SPLITS)
    assert not (seen["train"] & seen["valid"]) and not (seen["train"] & seen["test"])
    # the same identity looks the same in every frame: its body factors come from its own rng
    bodies: dict[int, dict] = {}
    for _, f in frames:
        for p in f.persons:
            assert bodies.setdefault(p.person_id, p.factors["body"]) == p.factors["body"]


# --------------------------------------------------------------------------- validity


def _occluders_of(frame: Frame) -> OccluderSet:
    """Fresh occluders built from the frame's own meshes (not the sampler's cached proxies)."""
    return OccluderSet([Occluder(o.name, o.mesh.vertices, o.mesh.faces) for o in frame.objects])


def _in_image(uv: np.ndarray, margin: float) -> bool:
    return bool(
        np.all(np.isfinite(uv))
        and np.all((uv >= margin) & (uv <= [K.width - 1 - margin, K.height - 1 - margin]))
    )


def test_every_target_is_valid(frames: list[tuple[str, Frame]]) -> None:
    for name, f in frames:
        occ = _occluders_of(f)
        objs = {o.name: o for o in f.objects}
        cam = f.camera.world_from_cam[:3, 3]
        for p, person in enumerate(f.persons):
            where = f"{name} frame {f.index} person {p} ({person.activity})"
            obj = objs[person.target_object]
            assert obj.target_candidate and obj.category != "person", where
            # the target lies on its object's surface
            tri = np.asarray(obj.mesh.triangles)
            closest = trimesh.triangles.closest_point(tri, np.tile(person.target, (len(tri), 1)))
            assert np.min(np.linalg.norm(closest - person.target, axis=1)) < 1e-6, where
            # inside the image, in front of the camera
            c = world_to_camera(person.target, f.camera.world_from_cam)
            assert c[2] > 0.1 and _in_image(project(c, K), IMAGE_MARGIN_PX - 1e-6), where
            # visible from the camera (nothing in between, persons included)
            assert not occ.blocked(cam[None], person.target[None], eps_end=0.002)[0], where
            # seen by the person: nothing but their own head (and the acting hand) on the way
            skip = {
                f"person{p}/head",
                f"person{p}/hand_left",
                f"person{p}/hand_right",
                f"person{p}/forearm_left",
                f"person{p}/forearm_right",
            }
            assert not occ.blocked(person.eye[None], person.target[None], frozenset(skip), eps_end=0.03)[0], (
                where
            )
            # the gaze label is the unit vector from the eye to the target
            dist = np.linalg.norm(person.target - person.eye)
            assert np.allclose(person.gaze, (person.target - person.eye) / dist, atol=1e-12), where
            near = person.factors["target_kind"] == "held" or person.activity == "touching"
            assert dist >= (persons.MIN_HELD_DISTANCE if near else persons.MIN_TARGET_DISTANCE), where


def test_every_person_is_valid(frames: list[tuple[str, Frame]]) -> None:
    for name, f in frames:
        W, D, Hc = f.factors["room_width"], f.factors["room_depth"], f.factors["room_height"]
        roots = []
        for p, person in enumerate(f.persons):
            where = f"{name} frame {f.index} person {p}"
            c = world_to_camera(np.vstack([person.eye[None], person.head_points]), f.camera.world_from_cam)
            assert c[0, 2] >= MIN_EYE_DEPTH and np.all(c[:, 2] > 0), where
            assert _in_image(project(c, K), IMAGE_MARGIN_PX - 1e-6), where
            assert person.joints.shape == (17, 3) and len(COCO17) == 17
            xy = np.array(person.factors["position"])
            assert 0.0 < xy[0] < W and 0.0 < xy[1] < D, where
            assert np.all(person.joints[:, 2] > 0.0) and np.all(person.joints[:, 2] < Hc), where
            roots.append(xy)
            parts = [o for o in f.objects if o.person_index == p]
            assert [o.part for o in parts] == [n for n, _ in PARTS], where
            assert all(o.category == "person" and o.name == f"person{p}/{o.part}" for o in parts)
            head = next(o for o in parts if o.part == "head")
            lo, hi = head.mesh.bounds
            assert np.all(person.eye >= lo - 1e-9) and np.all(person.eye <= hi + 1e-9)
            assert np.allclose(np.min(person.head_points, 0), lo, atol=0.02)
        for i in range(len(roots)):
            for j in range(i):
                assert np.linalg.norm(roots[i] - roots[j]) >= 2 * persons.PERSON_RADIUS, f"{name} frame {f.index}"


def test_frame_contents(frames: list[tuple[str, Frame]]) -> None:
    activities, kinds = set(), set()
    for name, f in frames:
        assert f.scene_family == name
        ids = [o.instance_id for o in f.objects]
        assert min(ids) > 0 and len(set(ids)) == len(ids)
        assert len({o.name for o in f.objects}) == len(f.objects)
        cats = {o.category for o in f.objects}
        assert {"structure", "furniture", "person"} <= cats
        assert {"floor", "wall_back", "wall_left", "wall_right"} <= {o.name for o in f.objects}
        assert f.lights[0].kind == "directional" and f.lights[0].direction[2] < 0
        assert 1 <= sum(lt.kind == "point" for lt in f.lights) <= 3
        R = f.camera.world_from_cam[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3))
        spec = load_scene_spec(name)
        assert spec.camera.height[0] - 1e-9 <= f.camera.world_from_cam[2, 3] <= spec.camera.height[1] + 1e-9
        assert (
            spec.camera.tilt_deg[0] - 1e-9 <= f.factors["camera_tilt_deg"] <= spec.camera.tilt_deg[1] + 1e-9
        )
        forward = R[:, 2]  # the optical axis looks down by the recorded tilt
        assert np.degrees(np.arcsin(-forward[2])) == pytest.approx(f.factors["camera_tilt_deg"], abs=1e-3)
        assert 0 < f.factors["n_faces"] < 30000
        json.dumps(f.factors)
        assert "attempt" in f.factors and f.factors["n_persons"] == len(f.persons)
        for p in f.persons:
            json.dumps(p.factors)
            activities.add(p.activity)
            kinds.add(p.factors["target_kind"])
    assert len(activities) >= 4 and {"object", "structure"} <= kinds | {"structure"}


def test_target_distances_are_varied(frames: list[tuple[str, Frame]]) -> None:
    d = np.array([p.factors["target_distance"] for _, f in frames for p in f.persons])
    assert d.min() < 1.0 and d.max() > 3.0
    assert 1.2 < d.mean() < 3.2  # GFIE: about 2 m on average


@pytest.mark.parametrize("name", scene_names())
def test_every_builtin_spec_samples_at_a_small_size(name: str) -> None:
    small = Intrinsics.kinect(160, 90)
    spec = load_scene_spec(name)
    for i, slot in enumerate(split_schedule(12, frames_per_scene=4)[:6]):
        f = sampler.sample_frame(spec, slot, SEED, 0, (1, 2), small)
        assert 1 <= len(f.persons) <= 2 and f.camera.intrinsics == small


# --------------------------------------------------------------------------- bad input


def test_bad_arguments() -> None:
    spec = load_scene_spec("office")
    with pytest.raises(ValueError, match="persons must be"):
        sampler.sample_frame(spec, _slot(0), SEED, 0, (0, 2), K)
    with pytest.raises(ValueError, match="pool"):
        sampler.sample_frame(
            dataclasses.replace(spec, persons=dataclasses.replace(spec.persons, pool_size=(2, 1, 1))),
            _slot(0),
            SEED,
            0,
            (3, 3),
            K,
        )
    with pytest.raises(ValueError, match="attempt"):
        sampler.sample_frame(spec, _slot(0), SEED, -1, (1, 1), K)


def test_impossible_scene_raises_sampling_error() -> None:
    """A camera on the floor looking steeply down at a tiny room: no head fits in the image."""
    doc = {
        "name": "impossible",
        "room": {
            "width": 2.5,
            "depth": 3.0,
            "height": 2.2,
            "wall_colors": [[0.8, 0.8, 0.8]],
            "floor_colors": [[0.5, 0.5, 0.5]],
        },
        "camera": {"height": 0.3, "tilt_deg": 60, "distance": 0.8, "yaw_deg": 0, "wall_gap": 0.1},
        "persons": {"area_width": 0.2, "area_depth": 0.2},
        "furniture": [{"kind": "cabinet", "count": 1, "where": ["back"]}],
    }
    spec = parse_scene_spec(doc, "impossible.yaml")
    with pytest.raises(sampler.SamplingError, match=r"no valid placement.*most frequent rejections"):
        sampler.sample_frame(spec, _slot(0), SEED, 0, (1, 1), K)
