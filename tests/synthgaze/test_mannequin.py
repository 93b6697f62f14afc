"""Mannequins: closed outward meshes, eyes and pupils, the eye landmark on the face, identities."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from synthgaze.people import bodies, kinematics
from synthgaze.people.bodies import mannequin_for
from synthgaze.people.mannequin import Mannequin, sample_body


@pytest.fixture(scope="module")
def model() -> Mannequin:
    return mannequin_for(0, 3, "capsule")  # the rigid capsule parts built here (skinned: test_body_mesh)


def first_hit(triangles: np.ndarray, origin: np.ndarray, direction: np.ndarray) -> np.ndarray:
    """Nearest intersection of a ray with (T, 3, 3) triangles, by plane intersection and
    barycentric coordinates (independent of the sampler's Moller-Trumbore test)."""
    n = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    denom = n @ direction
    ok = np.abs(denom) > 1e-12
    t = np.full(len(triangles), np.inf)
    t[ok] = np.einsum("ij,ij->i", n[ok], triangles[ok, 0] - origin) / denom[ok]
    p = origin + t[ok, None] * direction
    bary = trimesh.triangles.points_to_barycentric(triangles[ok], p)
    inside = np.zeros(len(triangles), dtype=bool)
    inside[ok] = np.all(bary >= -1e-9, axis=1)
    t[~inside | (t <= 0)] = np.inf
    return origin + t.min() * direction


def test_meshes_are_closed_outward_and_modest(model: Mannequin) -> None:
    T = kinematics.forward_kinematics(model, kinematics.Pose.rest(np.zeros(3)))
    parts = bodies.posed_parts(model, T, np.tile(np.eye(3), (2, 1, 1)))
    assert [p[0] for p in parts] == [name for name, _ in kinematics.PARTS]
    for name, v, f, c in parts:
        assert v.shape[1] == 3 and f.shape[1] == 3 and c.shape == (len(f), 4) and c.dtype == np.uint8
        assert f.min() >= 0 and f.max() < len(v)
        if name != "head":  # the head carries open hair shells
            m = trimesh.Trimesh(v, f, process=False)
            assert m.is_watertight and m.volume > 0, name  # positive volume: faces wound outwards
    assert 1500 < model.n_faces < 4500  # "a few thousand triangles" per person


def test_the_face_shows_eyes_with_dark_pupils_that_turn(model: Mannequin) -> None:
    ev, ef, ec = model.eyeball
    dark = ec[:, :3].max(axis=1) < 20
    assert dark.any() and dark.mean() < 0.2
    pupil_local = ev[ef[dark]].mean(axis=(0, 1))
    assert pupil_local[1] > 0.9 * np.linalg.norm(pupil_local)  # the pupil looks along +y at rest
    # turn the left eye 30 degrees to the person's left: its pupil moves there
    R = kinematics.yaw_pitch_rotation(np.deg2rad(30), 0.0)
    T = kinematics.forward_kinematics(model, kinematics.Pose.rest(np.zeros(3)))
    head = bodies.posed_parts(model, T, np.stack([R, np.eye(3)]))[0]
    assert head[0] == "head"
    n_static = len(model.parts[0].vertices)
    left_eye = head[1][n_static : n_static + len(ev)]
    pupil = left_eye[np.unique(ef[dark])].mean(axis=0) - kinematics.head_point(T, model.eye_centers[0])
    assert np.degrees(np.arctan2(-pupil[0], pupil[1])) == pytest.approx(30.0, abs=2.0)


def test_bridge_is_on_the_face_between_the_eyes(model: Mannequin) -> None:
    lm = model.landmarks
    b = model.eye_local
    assert b[0] == 0.0
    assert lm["left_eye"][2] == pytest.approx(b[2]) and lm["left_eye"][0] < 0 < lm["right_eye"][0]
    # on the surface: a ray from the front stops at the bridge (within 2 mm)
    head = model.parts[0]
    origin = b + np.array([0.0, 0.5, 0.0])
    first = first_hit(head.vertices[head.faces], origin, np.array([0.0, -1.0, 0.0]))
    assert np.linalg.norm(first - b) < 0.004
    # head and face points: the face is part of the head, in front of its centre
    assert model.face_points[:, 1].mean() > lm["head_center"][1]
    hp = model.head_points
    assert np.all(model.face_points.min(0) >= hp.min(0) - 0.02) and np.all(
        model.face_points.max(0) <= hp.max(0) + 0.02
    )


def test_identities_are_deterministic_and_varied() -> None:
    from synthgaze.seeding import identity_rng

    a = sample_body(identity_rng(7, 4))
    assert a == sample_body(identity_rng(7, 4))
    bodies = [sample_body(identity_rng(7, i)) for i in range(30)]
    assert len({b.height for b in bodies}) == 30
    assert len({b.skin for b in bodies}) > 5 and len({b.top_pattern for b in bodies}) >= 3
    assert min(b.height for b in bodies) < 1.65 and max(b.height for b in bodies) > 1.8
    json.dumps(a.factors())
    assert mannequin_for(7, 4) is mannequin_for(7, 4)  # cached
