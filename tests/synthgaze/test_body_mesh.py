"""Skinned bodies (synthgaze.people.body_mesh): a closed, finite surface that follows the skeleton,
the same labels as the capsule bodies, and the switch recorded where a run is identified."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from synthgaze.people.bodies import mannequin_for, posed_parts
from synthgaze.people.body_mesh import skin_vertices
from synthgaze.people.kinematics import JOINT_INDEX, PARTS, Pose, coco17, forward_kinematics
from synthgaze.scenes.meshes import rgba8, rot_x, rot_z

EYES = np.tile(np.eye(3), (2, 1, 1))


def _bent_pose(model):
    """Standing, right arm raised forward and elbow bent, left knee bent, torso turned."""
    pose = Pose.rest(np.array([0.3, -0.2, model.root_height]), yaw=0.4)
    pose = pose.with_rotation("shoulder_right", rot_x(1.3))
    pose = pose.with_rotation("elbow_right", rot_x(1.2))
    pose = pose.with_rotation("hip_left", rot_x(1.1))
    pose = pose.with_rotation("knee_left", rot_x(-1.3))
    return pose.with_rotation("chest", rot_z(0.3))


@pytest.mark.parametrize("person_id", [0, 7, 23])
def test_skinned_surface_is_closed_but_for_the_hair_and_finite(person_id: int) -> None:
    model = mannequin_for(0, person_id, "skinned")
    skin = model.skin
    assert [p.name for p in skin.parts] == [name for name, _ in PARTS]
    assert all(len(p.faces) > 0 for p in skin.parts)
    assert np.allclose(skin.weights.sum(axis=1), 1.0) and np.all(skin.weights >= 0)
    faces = np.concatenate([p.vertex_ids[p.faces] for p in skin.parts])
    colors = np.concatenate([p.face_colors for p in skin.parts])
    edges = Counter(tuple(sorted(e)) for f in faces for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])))
    open_edges = {e for e, n in edges.items() if n != 2}
    hair = rgba8(model.body.hair)
    for f, c in zip(faces, colors):  # only the hair (a shell over the skull) has a rim
        if {tuple(sorted(e)) for e in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))} & open_edges:
            assert np.array_equal(c, hair), (f, c)
    T = forward_kinematics(model, _bent_pose(model))
    for name, v, f, c in posed_parts(model, T, EYES):
        assert np.all(np.isfinite(v)) and f.min() >= 0 and f.max() < len(v) and len(c) == len(f), name


def test_skinned_surface_follows_the_skeleton() -> None:
    model = mannequin_for(0, 3, "skinned")
    skin = model.skin
    pose = _bent_pose(model)
    T = forward_kinematics(model, pose)
    world = skin_vertices(skin, T)
    J = JOINT_INDEX
    # vertices bound to one bone alone move rigidly with it
    for joint in ("wrist_right", "elbow_right", "knee_left", "head"):
        j = J[joint]
        only = (skin.bones[:, 0] == j) & (skin.weights[:, 0] > 1 - 1e-12)
        assert only.sum() > 10, joint
        want = (skin.vertices[only] - skin.rest_joints[j]) @ T[j, :3, :3].T + T[j, :3, 3]
        assert np.allclose(world[only], want, atol=1e-12), joint
    # the surface stays around each posed joint: the nearest vertex is about a limb radius away
    for joint, radius in (("elbow_right", "elbow"), ("knee_left", "knee"), ("wrist_right", "wrist")):
        d = np.linalg.norm(world - T[J[joint], :3, 3], axis=1).min()
        assert 0.3 * model.radii[radius] < d < 1.6 * model.radii[radius], (joint, d)
    # the rest pose gives back the rest-pose parts, in their joints' frames
    T0 = forward_kinematics(model, Pose.rest(np.zeros(3)))
    for tpl, (name, v, f, _) in zip(model.parts, posed_parts(model, T0, EYES)):
        n = len(tpl.vertices)
        assert name == tpl.name and np.allclose(v[:n], tpl.vertices + T0[tpl.joint, :3, 3], atol=1e-12)


@pytest.mark.parametrize("person_id", [1, 5, 11])
def test_the_switch_keeps_skeleton_and_landmarks(person_id: int) -> None:
    cap, sk = mannequin_for(0, person_id, "capsule"), mannequin_for(0, person_id, "skinned")
    assert np.array_equal(cap.offsets, sk.offsets) and cap.root_height == sk.root_height
    assert cap.lengths == sk.lengths
    for key in cap.landmarks:
        assert np.allclose(cap.landmarks[key], sk.landmarks[key], atol=1e-12), key
    assert np.allclose(cap.eye_centers, sk.eye_centers, atol=1e-12)
    assert np.array_equal(cap.eyeball[0], sk.eyeball[0])
    pose = _bent_pose(cap)
    Tc, Ts = forward_kinematics(cap, pose), forward_kinematics(sk, pose)
    assert np.array_equal(Tc, Ts)
    assert np.allclose(coco17(cap, Tc), coco17(sk, Ts), atol=1e-12)
    # a bald identity is given short hair on the skinned body, and says so
    assert sk.body.hair_style == (cap.body.hair_style if cap.body.hair_style != "bald" else "short")


def test_the_switch_is_a_spec_field_recorded_in_the_run_identity(tmp_path) -> None:
    from gfie.layout import FORMAT_VERSION
    from synthgaze.run.settings import GeneratorConfig
    from synthgaze.scenes.spec import SpecError, load_scene_spec, resolve_specs

    assert FORMAT_VERSION == 5
    assert load_scene_spec("office").persons.bodies == "skinned"
    specs = GeneratorConfig(n=4, bodies="capsule").apply_to_specs(resolve_specs("office"))
    assert specs["office"].persons.bodies == "capsule"
    ident = GeneratorConfig(n=4).identity(specs)
    assert ident["bodies"] == {"office": "capsule"}
    assert ident != GeneratorConfig(n=4).identity(resolve_specs("office"))
    text = (load_scene_spec.__globals__["scenes_dir"]() / "office.yaml").read_text()
    bad = tmp_path / "bad.yaml"
    bad.write_text(text.replace("persons:\n", "persons:\n  bodies: wooden\n", 1))
    with pytest.raises(SpecError, match="bodies"):
        load_scene_spec(str(bad))
    good = tmp_path / "old.yaml"
    good.write_text(text.replace("persons:\n", "persons:\n  bodies: capsule\n", 1))
    assert load_scene_spec(str(good)).persons.bodies == "capsule"
    with pytest.raises(ValueError, match="bodies"):
        GeneratorConfig(n=4, bodies="wooden").validate()


def _rest_faces(model, part_names=None):
    """(centroids (F, 3), colours (F, 4)) of the rest-pose skin's faces, model space."""
    skin = model.skin
    cen, cols = [], []
    for p in skin.parts:
        if part_names is None or p.name in part_names:
            cen.append(skin.vertices[p.vertex_ids[p.faces]].mean(axis=1))
            cols.append(p.face_colors)
    return np.concatenate(cen), np.concatenate(cols)


@pytest.mark.parametrize("person_id", [0, 3, 4])  # plain tops: green, dark green, white
def test_the_shirt_has_a_front_its_back_lacks(person_id: int) -> None:
    from synthgaze.people.body_mesh import _inner_colour

    model = mannequin_for(0, person_id, "skinned")
    body = model.body
    J = JOINT_INDEX
    P = model.skin.rest_joints
    cen, cols = _rest_faces(model, {"torso", "abdomen"})
    mid = (cen[:, 2] > 0.5 * P[J["chest"], 2]) & (cen[:, 2] < P[J["chest"], 2] + 0.1) & (np.abs(cen[:, 0]) < 0.015)
    front, back = mid & (cen[:, 1] > 0.05), mid & (cen[:, 1] < -0.05)
    assert front.sum() >= 2 and back.sum() >= 2
    inner, top = rgba8(_inner_colour(body.top)), rgba8(body.top)
    assert (cols[front] == inner).all() and (cols[back] == top).all()
    lum = lambda c: 0.3 * c[0] + 0.59 * c[1] + 0.11 * c[2]
    assert abs(lum(_inner_colour(body.top)) - lum(body.top)) > 0.3  # the opening stands out
    # a V-neck of skin at the front, below the height where the back's collar ends
    cen, cols = _rest_faces(model, {"torso", "abdomen", "neck"})
    skin = np.all(cols == rgba8(body.skin), axis=1)
    front_skin = skin & (cen[:, 1] > 0.05) & (np.abs(cen[:, 0]) < 0.05)
    back_skin = skin & (cen[:, 1] < -0.05) & (np.abs(cen[:, 0]) < 0.05)
    assert cen[front_skin, 2].min() < cen[back_skin, 2].min() - 0.03


@pytest.mark.parametrize("person_id", [0, 7])
def test_shoes_point_forward_with_a_lower_toe(person_id: int) -> None:
    model = mannequin_for(0, person_id, "skinned")
    J = JOINT_INDEX
    ankle = model.skin.rest_joints[J["ankle_left"]]
    skin = model.skin
    part = next(p for p in skin.parts if p.name == "foot_left")
    v = skin.vertices[part.vertex_ids] - ankle
    shoe = v[v[:, 2] < -0.5 * model.lengths["ankle_height"]]
    assert shoe[:, 1].max() > 1.8 * -shoe[:, 1].min()  # the toes reach far forward, the heel a little back
    top = v[v[:, 2] > -0.5 * model.lengths["ankle_height"]]
    toe = v[(v[:, 1] > 0.9 * v[:, 1].max()) & (v[:, 2] > 0.014 - model.lengths["ankle_height"])]  # above the sole
    assert toe[:, 2].max() < top[:, 2].max() - 0.02  # the toe is lower than the heel's top
    assert np.ptp(toe[:, 0]) < 0.9 * np.ptp(v[:, 0])  # and narrower



@pytest.mark.parametrize("person_id", [0, 4, 9])
def test_the_face_features_stand_out_from_the_skin(person_id: int) -> None:
    """Dark eye sockets round each eyeball and dark brows above them: the face reads at a few
    pixels a feature."""
    model = mannequin_for(0, person_id, "skinned")
    J = JOINT_INDEX
    cen, cols = _rest_faces(model, {"head"})
    rel = cen - model.skin.rest_joints[J["head"]]
    skin = np.asarray(rgba8(model.body.skin)[:3], dtype=float)
    lum = cols[:, :3].astype(float) @ [0.3, 0.59, 0.11]
    skin_lum = skin @ [0.3, 0.59, 0.11]
    re = 0.0125 * model.body.head_scale
    for eye in model.eye_centers:
        near = (np.linalg.norm(rel - eye, axis=1) < 2.0 * re) & (rel[:, 1] > eye[1] - re)
        assert near.any() and lum[near].min() < 0.55 * skin_lum
        brow = (np.abs(rel[:, 0] - eye[0]) < 1.5 * re) & (rel[:, 2] > eye[2] + 1.2 * re) & (rel[:, 2] < eye[2] + 3.5 * re)
        brow &= rel[:, 1] > eye[1] - 2 * re
        assert brow.any() and lum[brow].min() < 0.5 * skin_lum
